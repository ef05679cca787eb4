"""``train.py`` end to end on the toy env: one-line errors before anything is built, the run's
files, ``--num-seeds``, extending a finished run, and Ctrl-C checkpointing (in a subprocess)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from octovox_jax.app import train
from octovox_jax.rl.checkpoint import list_checkpoints, load_checkpoint
from octovox_jax.rl.optim import linear_decay

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = 16 * 8  # envs x rollout of the toy runs below: env steps per update


def toy_argv(out: Path, updates: int = 4, *extra: str) -> list[str]:
    return [
        "--agent",
        train.TOY_AGENT,
        "--num-envs",
        "16",
        "--rollout-length",
        "8",
        "--minibatch-size",
        "64",
        "--num-epochs",
        "2",
        "--hidden-units",
        "16",
        "--num-layers",
        "1",
        "--total-steps",
        str(SAMPLES * updates),
        "--out",
        str(out),
        *extra,
    ]


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def leaves_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True)
    )


@pytest.fixture
def nothing_built(monkeypatch):
    """Fail the test if a trainer (hence a compile) or a scene bank is built."""
    import octovox_jax.env.env as env_mod

    def refuse(*a, **k):
        raise AssertionError("built something before the check failed")

    monkeypatch.setattr(train, "_trainer", refuse)
    monkeypatch.setattr(env_mod, "OctovoxEnv", refuse)
    train._octovox_env.cache_clear()


def one_line_error(capsys, argv) -> str:
    try:
        rc = train.main(argv)
    except SystemExit as e:  # argparse
        rc = e.code
    err = capsys.readouterr().err
    assert rc == train.EXIT_USAGE, err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--agent", "nope"], "unknown base in 'nope'; (the 29 bases: python -c"),
        (["--agent", "explorr-entropy-8"], "did you mean 'explorer-entropy-8'"),
        (["--agent", "voxel-nospeeed"], "did you mean '-nospeed'"),
        (["--agent", "voxel", "--scene", "nowhere"], "valid scenes: "),
        (["--agent", "voxel", "--scene", "nowhere/x.json"], "scene file nowhere/x.json not found"),
        (["--num-envs", "0"], "--num-envs must be in [1, 1,000,000]"),
        (["--num-envs", "-8"], "--num-envs must be in [1, 1,000,000]"),
        (["--num-envs", "2000000"], "--num-envs must be in [1, 1,000,000], got 2,000,000"),
        (["--num-envs", "many"], "invalid int value"),
        (["--total-steps", "0"], "--total-steps must be >= 1"),
        (["--total-steps", "-5"], "--total-steps must be >= 1"),
        (["--num-seeds", "0"], "--num-seeds must be in [1, 1024]"),
        (["--minibatch-size", "1000", "--num-envs", "16"], "must divide"),
        (["--agent", "random"], "evaluate it with `python eval.py --agent random`"),
        (["--agent", "random-agent"], "python eval.py --agent random-agent"),
        (["--agent", "voxel++100-sac", "--devices", "2"], "SAC trains on one device"),
        (["--agent", "voxel++100-sac", "--icm"], "the SAC trainer has no curiosity signal"),
        (["--agent", "voxel++100-sac", "--fuse-bodies"], "--fuse-bodies: PPO's actor and critic"),
        (["--agent", "voxel++100-sac", "--preset", "throughput"], "--preset throughput: PPO's"),
        (["--preset", "fast"], "invalid choice: 'fast' (choose from 'thesis', 'throughput')"),
        (["--env-override", "bogus=1", "--agent", "voxel"], "unknown env override(s) ['bogus']"),
        (["--reward-profile", "nope"], "invalid choice: 'nope' (choose from 'thesis', 'unity')"),
        (["--learning-rate", "0"], "--learning-rate must be in (0.0, 1.0]"),
        (["--gamma", "1.5"], "--gamma must be in [0, 1]"),
        (["--conv-impl", "cudnn"], "invalid choice: 'cudnn' (choose from 'auto', 'lax', 'matmul')"),
        (["--chunks-in-flight", "9"], "--chunks-in-flight must be in [0, 8]"),
    ],
)
def test_bad_input_is_one_line_before_anything_is_built(
    capsys, tmp_path, nothing_built, argv, expected
):
    line = one_line_error(capsys, [*argv, "--out", str(tmp_path / "run")])
    assert expected in line, line
    assert not (tmp_path / "run").exists()


def test_resume_without_a_usable_checkpoint_is_an_error(capsys, tmp_path, nothing_built):
    line = one_line_error(capsys, toy_argv(tmp_path / "none", 4, "--resume"))
    assert "no checkpoint under" in line and not (tmp_path / "none").exists()


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A toy run of 4 updates through ``main`` (TensorBoard on), and its console output."""
    out = tmp_path_factory.mktemp("runs") / "toy"
    lines = []
    rc = train.main(toy_argv(out, 4, "--checkpoint-every", "2"), log=lines.append)
    assert rc == 0
    return out, lines


def test_run_directory_has_config_logs_and_checkpoints(finished_run):
    out, lines = finished_run
    config = json.loads((out / "config.json").read_text())
    assert config["args"]["agent"] == train.TOY_AGENT and config["seed"] == 0
    assert config["config"]["num_envs"] == 16 and config["config"]["rollout_length"] == 8
    assert config["hparams"]["learning_rate"] == pytest.approx(3e-4)
    assert config["env_class"] == "PointMassEnv" and config["env_config"]["max_steps"] == 50
    assert config["observation_size"] == {"state": [6]} and config["versions"]["jax"]
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [1, 2, 3, 4]
    assert [r["env_steps"] for r in rows] == [SAMPLES * u for u in (1, 2, 3, 4)]
    table = (out / "metrics.csv").read_text().splitlines()
    head = table[0].split(",")
    assert head[0] == "update" and {"losses/value", "episode/return", "time/steps_per_s"} <= set(
        head
    )
    assert [int(r.split(",")[0]) for r in table[1:]] == [1, 2, 3, 4]
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").iterdir())
    progress = json.loads((out / "progress.json").read_text())
    assert progress["status"] == "finished" and progress["update"] == 4
    assert progress["compile_s"] > 0 and progress["steps_per_s"] > 0
    assert progress["peak_rss_gb"] > 0.1
    assert [p.name for p in list_checkpoints(out)] == ["ckpt-0000000002", "ckpt-0000000004"]
    # Compile time is reported apart; each chunk prints steps, steps/s and the ETA.
    assert any(x.startswith("compiled: init") for x in lines)
    progress_lines = [x for x in lines if x.startswith("update ")]
    assert len(progress_lines) == 4
    assert all(
        "steps/s" in x and "ETA" in x and "steps 512/512" in progress_lines[-1]
        for x in progress_lines
    )


def test_existing_run_is_never_overwritten(capsys, finished_run, tmp_path):
    out, _ = finished_run
    before = {p: sha(p) for p in out.rglob("*") if p.is_file()}
    line = one_line_error(capsys, toy_argv(out, 4))
    assert "already holds checkpoints: pass --resume" in line
    assert {p: sha(p) for p in out.rglob("*") if p.is_file()} == before
    # Any non-empty folder counts (a run that crashed before its first checkpoint, say).
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("mine")
    assert "already holds files" in one_line_error(capsys, toy_argv(tmp_path / "notes", 4))


def test_corrupt_or_foreign_checkpoints_are_one_line_errors(capsys, finished_run, tmp_path):
    import shutil

    out, _ = finished_run
    run = tmp_path / "copy"
    shutil.copytree(out, run)
    line = one_line_error(capsys, toy_argv(run, 6, "--resume", "--num-epochs", "1"))
    assert "--resume: --num-epochs 1 (the run has 2): these cannot change on resume" in line

    def corrupt(ckpt):
        data = bytearray((ckpt / "state.npz").read_bytes())
        data[len(data) // 2] ^= 0xFF
        (ckpt / "state.npz").write_bytes(bytes(data))

    # A corrupt newest checkpoint: resume falls back to the older intact one and says so.
    corrupt(list_checkpoints(run)[-1])
    lines = []
    assert train.main(["--out", str(run), "--resume"], log=lines.append) == 0
    assert any("skipped 1 corrupt checkpoint(s)" in x and "ckpt-0000000002" in x for x in lines)
    assert any(x.startswith("resumed") and "at update 2" in x for x in lines)
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [1, 2, 3, 4]
    for ckpt in list_checkpoints(run):
        corrupt(ckpt)
    assert "corrupt (checksum mismatch)" in one_line_error(capsys, toy_argv(run, 6, "--resume"))
    (list_checkpoints(run)[-1] / "meta.json").write_text("{")
    assert "unreadable meta.json" in one_line_error(capsys, toy_argv(run, 6, "--resume"))


def test_resume_with_a_larger_budget_extends_the_run_and_its_schedule(finished_run, tmp_path):
    import shutil

    out, _ = finished_run
    run = tmp_path / "extended"
    shutil.copytree(out, run)
    lines = []
    assert train.main(toy_argv(run, 6, "--resume"), log=lines.append) == 0
    assert any(x.startswith("resumed") and "at update 4" in x for x in lines)
    assert f"resume: --total-steps {4 * SAMPLES} -> {6 * SAMPLES}" in "\n".join(lines)
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [1, 2, 3, 4, 5, 6]
    lr = {r["update"]: r["policy/learning_rate"] for r in rows}
    # The first run decayed to the floor at its budget; the extension restarts from the
    # schedule of the new budget at the steps done.
    assert lr[4] == pytest.approx(1e-10, rel=1e-3)
    for u in (5, 6):
        want = float(linear_decay(3e-4, 1e-10, u * SAMPLES, 6 * SAMPLES))
        assert lr[u] == pytest.approx(want, rel=1e-6)
    assert lr[5] == pytest.approx(3e-4 / 6, rel=1e-4)
    assert json.loads((run / "config.json").read_text())["resumed_from_update"] == 4
    assert list_checkpoints(run)[-1].name == "ckpt-0000000006"


def test_seeds_train_in_one_program_with_a_run_dir_each(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    assert train.main(toy_argv(full, 4, "--num-seeds", "2", "--seed", "3")) == 0
    assert (
        train.main(
            toy_argv(part, 4, "--num-seeds", "2", "--seed", "3", "--stop-after-updates", "2")
        )
        == 0
    )
    assert train.main(toy_argv(part, 4, "--num-seeds", "2", "--seed", "3", "--resume")) == 0
    assert sorted(p.name for p in full.iterdir()) == ["seed-3", "seed-4"]
    states = {}
    for run in (full, part):
        for s in (3, 4):
            d = run / f"seed-{s}"
            assert json.loads((d / "config.json").read_text())["seed"] == s
            assert len((d / "metrics.jsonl").read_text().splitlines()) == 4
            ckpt = list_checkpoints(d)[-1]
            assert ckpt.name == "ckpt-0000000004"
            with np.load(ckpt / "state.npz") as npz:
                states[run.name, s] = [npz[k] for k in sorted(npz.files)]
    # Stopped and resumed == uninterrupted, bitwise, for every seed; the seeds differ.
    for s in (3, 4):
        assert all(
            np.array_equal(a, b) for a, b in zip(states["full", s], states["part", s], strict=True)
        )
    assert not all(
        np.array_equal(a, b) for a, b in zip(states["full", 3], states["full", 4], strict=True)
    )


def test_a_vmapped_seed_matches_its_single_seed_run(tmp_path):
    assert train.main(toy_argv(tmp_path / "pair", 4, "--num-seeds", "2", "--seed", "3")) == 0
    assert train.main(toy_argv(tmp_path / "one", 4, "--seed", "4")) == 0
    pair = list_checkpoints(tmp_path / "pair" / "seed-4")[-1]
    one = list_checkpoints(tmp_path / "one")[-1]
    from octovox_jax.app.train import _toy_env, build_config, parse_args
    from octovox_jax.rl.ppo import PPOTrainer

    trainer = PPOTrainer(_toy_env(), build_config(parse_args(toy_argv(tmp_path, 4)))[0])
    target = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    a, _ = load_checkpoint(pair, target)
    b, _ = load_checkpoint(one, target)
    pairs = zip(
        jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params), strict=True
    )
    for x, y in pairs:
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)


def test_chunks_queued_ahead_train_the_same_run(tmp_path):
    """With more chunks in flight (``--chunks-in-flight``) the run logs the same updates and ends
    at the same state, bitwise, as one chunk at a time; ``--stop-after-updates`` stops the
    queue at its update (at the default depth)."""
    from octovox_jax.app import loop
    from octovox_jax.app.train import _toy_env, build_config, parse_args
    from octovox_jax.rl.ppo import PPOTrainer

    out, ahead = tmp_path / "one", tmp_path / "ahead"
    assert train.main(toy_argv(out, 4, "--checkpoint-every", "2", "--chunks-in-flight", "1")) == 0
    assert train.main(toy_argv(ahead, 4, "--checkpoint-every", "2", "--chunks-in-flight", "3")) == 0
    assert loop.IN_FLIGHT == 2  # the stopped run below queues two
    trainer = PPOTrainer(_toy_env(), build_config(parse_args(toy_argv(tmp_path, 4)))[0])
    target = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    for name in ("ckpt-0000000002", "ckpt-0000000004"):
        a, _ = load_checkpoint(ahead / "checkpoints" / name, target)
        b, _ = load_checkpoint(out / "checkpoints" / name, target)
        assert leaves_equal(a, b), name

    def losses(run):
        rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        return [(r["update"], r["losses/policy"], r["losses/value"]) for r in rows]

    assert losses(ahead) == losses(out)
    stopped = tmp_path / "stopped"
    assert train.main(toy_argv(stopped, 4, "--stop-after-updates", "3")) == 0
    assert [u for u, _, _ in losses(stopped)] == [1, 2, 3]
    assert list_checkpoints(stopped)[-1].name == "ckpt-0000000003"


def test_ctrl_c_writes_a_checkpoint_and_the_run_resumes(tmp_path):
    out = tmp_path / "sigint"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    argv = toy_argv(out, 100_000, "--checkpoint-every", "100000", "--no-tensorboard")
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *argv],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 240
        log = out / "metrics.jsonl"
        while not (log.is_file() and len(log.read_text().splitlines()) >= 3):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no updates logged"
            time.sleep(0.2)
        assert not list_checkpoints(out)  # only the interrupt writes one
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == train.EXIT_INTERRUPTED, stderr[-2000:]
    assert "interrupted: writing a checkpoint" in stderr
    assert "continue with --resume" in stdout
    # MJX's import-time notice about its absent optional Warp backend is kept off the console.
    assert "Failed to import" not in stdout + stderr
    updates = [json.loads(x)["update"] for x in (out / "metrics.jsonl").read_text().splitlines()]
    ckpt = list_checkpoints(out)[-1]
    assert ckpt.name == f"ckpt-{updates[-1]:010d}" and updates == list(range(1, updates[-1] + 1))
    assert json.loads((out / "progress.json").read_text())["status"] == "interrupted"
    lines = []
    argv = toy_argv(
        out,
        100_000,
        "--checkpoint-every",
        "100000",
        "--no-tensorboard",
        "--resume",
        "--stop-after-updates",
        "1",
    )
    assert train.main(argv, log=lines.append) == 0
    assert any(f"at update {updates[-1]}" in x for x in lines)
    assert list_checkpoints(out)[-1].name == f"ckpt-{updates[-1] + 1:010d}"
