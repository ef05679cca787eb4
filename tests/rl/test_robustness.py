"""``train.py`` when the process or the disk fails: SIGTERM, SIGKILL, a full or read-only disk,
torn logs, orphaned temporaries, Ctrl-C while importing; and resuming with ``--resume`` alone
ends bitwise equal to the uninterrupted run. Processes are really killed; the disk is a small
tmpfs where this machine lets us mount one, else a fault-injecting writer."""

from __future__ import annotations

import contextlib
import errno
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from octovox_jax.app import loop, rundir, train
from octovox_jax.rl import checkpoint as ckpt_lib
from octovox_jax.rl.checkpoint import list_checkpoints, verify_checkpoint
from octovox_jax.rl.logger import LogError, read_jsonl

sys.path.insert(0, str(Path(__file__).parent))
from test_train_cli import ROOT, one_line_error, toy_argv  # noqa: E402

ENV = {**os.environ, "JAX_PLATFORMS": "cpu"}
BIG = 100_000  # updates: a budget no test reaches, so the schedule is the same in every run


def states(run: Path, update: int) -> list[np.ndarray]:
    with np.load(run / "checkpoints" / f"ckpt-{update:010d}" / "state.npz") as npz:
        return [npz[k] for k in sorted(npz.files)]


def bitwise_equal(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def start_and_wait(out: Path, updates: int, *extra: str) -> subprocess.Popen:
    """``train.py`` of the toy run in a subprocess, once it has logged ``updates`` updates."""
    argv = toy_argv(out, BIG, "--checkpoint-every", "100000", "--no-tensorboard", *extra)
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *argv],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    log = out / "metrics.jsonl"
    while not (log.is_file() and len(log.read_text().splitlines()) >= updates):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(proc.communicate())
        time.sleep(0.05)
    return proc


def test_a_signal_delivered_twice_is_one_request_and_a_later_one_aborts(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(loop.time, "monotonic", lambda: clock[0])
    stop = loop.StopFlag()
    stop._handle(signal.SIGTERM, None)
    assert stop.is_set() and stop.signum == signal.SIGTERM
    clock[0] += 0.01
    stop._handle(signal.SIGTERM, None)  # the copy: no abort
    with pytest.raises(KeyboardInterrupt):  # another signal, even at once
        stop._handle(signal.SIGINT, None)
    clock[0] += loop.StopFlag.DUPLICATE_S
    with pytest.raises(KeyboardInterrupt):  # the same signal again, later
        stop._handle(signal.SIGTERM, None)


def test_sigterm_checkpoints_and_resume_alone_matches_the_uninterrupted_run(tmp_path):
    out = tmp_path / "term"
    proc = start_and_wait(out, 2)
    try:
        # Twice at once, as GNU timeout delivers it (to the process and to its group).
        proc.send_signal(signal.SIGTERM)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == train.EXIT_TERMINATED, stderr[-2000:]
    assert "SIGTERM received: writing a checkpoint" in stderr and "Traceback" not in stderr
    assert json.loads((out / "progress.json").read_text())["status"] == "interrupted"
    stopped = int(list_checkpoints(out)[-1].name.split("-")[1])
    rows, _ = read_jsonl(out / "metrics.jsonl")
    assert [r["update"] for r in rows] == list(range(1, stopped + 1))
    # `--out RUN --resume` alone: every argument comes from the run's config.json.
    lines = []
    assert (
        train.main(["--out", str(out), "--resume", "--stop-after-updates", "2"], log=lines.append)
        == 0
    )
    assert any(x.startswith("resumed") and f"at update {stopped}" in x for x in lines)
    assert any("--stop-after-updates none -> 2" in x for x in lines)
    config = json.loads((out / "config.json").read_text())
    assert config["args"]["total_steps"] == 16 * 8 * BIG  # not the 30M default
    # The same budget, uninterrupted, stopped at the same update: bitwise the same state.
    full = tmp_path / "full"
    assert (
        train.main(
            toy_argv(
                full,
                BIG,
                "--no-tensorboard",
                "--checkpoint-every",
                "100000",
                "--stop-after-updates",
                str(stopped + 2),
            )
        )
        == 0
    )
    assert bitwise_equal(states(out, stopped + 2), states(full, stopped + 2))


def test_a_run_killed_before_its_first_checkpoint_starts_over(tmp_path, capsys):
    out = tmp_path / "kill"
    proc = start_and_wait(out, 2)
    proc.kill()  # SIGKILL: nothing can be written
    proc.communicate(timeout=60)
    assert not list_checkpoints(out)
    assert json.loads((out / "progress.json").read_text())["status"] == "running"
    # What a kill leaves: a torn last log line and a temporary checkpoint folder.
    with open(out / "metrics.jsonl", "a") as f:
        f.write('{"update": 99, "env_steps"')
    orphan = out / "checkpoints" / ".tmp-0000000003-999999999-1"
    orphan.mkdir(parents=True)
    (orphan / "state.npz").write_bytes(b"half")
    line = one_line_error(capsys, toy_argv(out, BIG))
    assert "holds a run without a checkpoint" in line and "--resume to start it over" in line
    lines = []
    assert (
        train.main(["--out", str(out), "--resume", "--stop-after-updates", "2"], log=lines.append)
        == 0
    )
    said = "\n".join(lines)
    assert "has no checkpoint yet: starting it over from update 0" in said
    assert "without closing (killed?)" in said and "removed 1 unfinished checkpoint" in said
    assert "dropped the torn last line" in said
    assert not orphan.exists()
    rows, torn = read_jsonl(out / "metrics.jsonl")
    assert not torn and [r["update"] for r in rows] == [1, 2]
    assert [p.name for p in list_checkpoints(out)] == ["ckpt-0000000002"]
    assert json.loads((out / "progress.json").read_text())["status"] == "stopped"


def test_ctrl_c_while_importing_is_one_line(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), "--out", str(tmp_path / "r")],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Past the interpreter's own start-up (site hooks run before train.py's first line),
        # well before jax and the env have loaded.
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()  # never leave a full training running behind a failed test
    assert "Traceback" not in stderr, stderr
    assert proc.returncode in (train.EXIT_INTERRUPTED, -signal.SIGINT), stderr


# ------------------------------------------------------------------------------------ the disk


@contextlib.contextmanager
def tmpfs(path: Path, size: str, *options: str):
    """A tmpfs of ``size`` at ``path``; skips the test where mounting is not allowed."""
    path.mkdir(parents=True, exist_ok=True)
    opts = ",".join([f"size={size}", *options])
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
            capture_output=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        done = None
    if done is None or done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (the fault-injection tests cover this case)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=10)


def fill(folder: Path) -> Path:
    """Write a ballast file until the disk of ``folder`` is full."""
    ballast = folder / "ballast"
    with open(ballast, "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 65536)
        except OSError as e:
            assert e.errno == errno.ENOSPC
    return ballast


def test_too_little_free_space_is_refused_before_compiling(tmp_path, capsys, monkeypatch):
    compiled = []
    monkeypatch.setattr(train.PPOTrainer, "chunk_fn", lambda *a: compiled.append(1))
    with tmpfs(tmp_path / "small", "256k") as disk:
        line = one_line_error(capsys, toy_argv(disk / "run", 4))
    assert "MiB free; this run needs about" in line and "choose another --out" in line
    assert not compiled


def test_free_space_check_without_a_mount(tmp_path, capsys, monkeypatch):
    usage = rundir.shutil.disk_usage(tmp_path)._replace(free=100_000)
    monkeypatch.setattr(rundir.shutil, "disk_usage", lambda p: usage)
    line = one_line_error(capsys, toy_argv(tmp_path / "run", 4))
    assert "0.1 MiB free; this run needs about" in line


def test_a_disk_filling_during_training_keeps_the_last_checkpoint(tmp_path, capsys):
    with tmpfs(tmp_path / "disk", "4m") as disk:
        out = disk / "run"
        lines = []

        def log(line):
            lines.append(line)
            if line.startswith("update 3/"):
                fill(disk)

        rc = train.main(toy_argv(out, 8, "--checkpoint-every", "2", "--no-tensorboard"), log=log)
        err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
        assert rc == train.EXIT_WRITE_ERROR and len(err) == 1, err
        assert "No space left on device" in err[0]
        assert "kept: the checkpoint of update 2" in err[0] and "--resume" in err[0]
        verify_checkpoint(list_checkpoints(out)[-1])
        assert [p.name for p in list_checkpoints(out)] == ["ckpt-0000000002"]
        assert not [p for p in (out / "checkpoints").iterdir() if p.name.startswith(".")]
        (disk / "ballast").unlink()
        assert train.main(["--out", str(out), "--resume"], log=lines.append) == 0
        resumed = states(out, 8)
    full = tmp_path / "full"
    assert train.main(toy_argv(full, 8, "--checkpoint-every", "2", "--no-tensorboard")) == 0
    assert bitwise_equal(resumed, states(full, 8))


@pytest.mark.parametrize("where", ["logs", "checkpoint"])
def test_write_errors_are_one_line_saying_what_was_kept(tmp_path, capsys, monkeypatch, where):
    calls = []

    def failing(real):
        def wrapper(*a, **k):
            calls.append(1)
            if len(calls) > (2 if where == "checkpoint" else 5):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "injected")
            return real(*a, **k)

        return wrapper

    if where == "checkpoint":
        monkeypatch.setattr(loop, "save_checkpoint", failing(loop.save_checkpoint))
    else:
        monkeypatch.setattr(loop.MetricsLogger, "log", failing(loop.MetricsLogger.log))
    out = tmp_path / "run"
    rc = train.main(toy_argv(out, 8, "--checkpoint-every", "2", "--no-tensorboard"))
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert rc == train.EXIT_WRITE_ERROR and len(err) == 1, err
    kept = 4 if where == "checkpoint" else 4  # 2 checkpoints written; or logs of 5 updates
    assert f"kept: the checkpoint of update {kept}" in err[0] and "No space left" in err[0]
    assert json.loads((out / "progress.json").read_text())["status"] == "failed"


def test_a_read_only_out_is_one_line(tmp_path, capsys):
    if os.geteuid() == 0:
        ctx = tmpfs(tmp_path / "ro", "1m", "ro")
    else:
        (tmp_path / "ro").mkdir()
        (tmp_path / "ro").chmod(0o555)
        ctx = contextlib.nullcontext(tmp_path / "ro")
    with ctx as ro:
        line = one_line_error(capsys, toy_argv(ro / "run", 4))
    assert "cannot write into" in line and "choose a writable folder" in line


# ------------------------------------------------------------------ files and what they hold


def test_logs_and_configs_are_strict_json_and_torn_logs_are_named(tmp_path, capsys):
    out = tmp_path / "run"
    assert train.main(toy_argv(out, 2, "--no-tensorboard")) == 0

    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c}"))

    config = strict((out / "config.json").read_text())
    assert config["args"]["max_grad_norm"] == "inf" and config["hparams"]["max_grad_norm"] == "inf"
    strict((list_checkpoints(out)[-1] / "meta.json").read_text())
    strict((out / "progress.json").read_text())
    # A bad line in the middle of metrics.jsonl: a one-line error naming the file and line.
    lines = (out / "metrics.jsonl").read_text().splitlines()
    (out / "metrics.jsonl").write_text(lines[0][:-3] + "\n" + lines[1] + "\n")
    with pytest.raises(LogError, match=r"metrics.jsonl, line 1"):
        read_jsonl(out / "metrics.jsonl")
    line = one_line_error(capsys, ["--out", str(out), "--resume", "--total-steps", "512"])
    assert "metrics.jsonl, line 1: not a JSON object" in line


def test_orphans_are_removed_and_a_corrupt_newest_checkpoint_falls_back(tmp_path):
    state = {"w": np.arange(4.0)}
    for step in (1, 2):
        ckpt_lib.save_checkpoint(tmp_path, state, step)
    root = tmp_path / "checkpoints"
    dead = root / ".tmp-0000000003-999999999-5"
    live = root / f".tmp-0000000003-{os.getppid()}-5"  # a live writer's folder is left alone
    dead.mkdir()
    live.mkdir()
    assert ckpt_lib.remove_orphans(tmp_path) == [dead] and live.exists()
    live.rmdir()
    (root / "ckpt-0000000002" / "state.npz").write_bytes(b"torn")
    notes = []
    assert ckpt_lib.latest_checkpoint(tmp_path, notes.append).name == "ckpt-0000000001"
    assert "skipped 1 corrupt checkpoint(s)" in notes[0] and "ckpt-0000000001" in notes[0]
    (root / "ckpt-0000000001" / "state.npz").write_bytes(b"torn")
    with pytest.raises(ckpt_lib.CheckpointError, match="no older checkpoint .* intact"):
        ckpt_lib.latest_checkpoint(tmp_path)


# ----------------------------------------------------------------------------- the Python API


@functools.cache
def api_env():
    import octovox_jax

    return octovox_jax.make("random", scene="island-small", num_layouts=2, compute_fan=False)


@pytest.mark.parametrize("shape", [(2,), (3,), (5,), (8, 4), ()])
def test_an_action_of_the_wrong_shape_is_one_clear_error(shape):
    import jax.numpy as jnp

    with pytest.raises(ValueError) as e:
        api_env().step(None, jnp.zeros(shape))  # checked before the state is read
    message = str(e.value)
    assert message.startswith(
        f"action must have shape (4,) (forward, lateral, vertical, yaw in [-1, 1]), got {shape}"
    )
    assert ("jax.vmap(env.step)" in message) == (len(shape) > 1)
