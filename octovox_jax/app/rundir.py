"""Run directories of ``train.py``: where a run lives, what ``config.json`` holds, when a run may
start fresh or be resumed, which checkpoints it resumes from, and whether the disk can hold it.

Layout of ``--out`` (default ``runs/<agent>-<scene>-s<seed>``; with ``--num-seeds`` one such
directory ``<out>/seed-<s>`` per seed)::

    config.json      arguments, observation sizes, trainer config and hyperparameters, the env's
                     static config and reward constants, versions (strict JSON: inf is "inf")
    metrics.jsonl    one JSON object per update (rl.logger, also metrics.csv and tb/)
    progress.json    the latest progress and status (loop.RunFiles)
    checkpoints/     ckpt-<update>/{state.npz, meta.json} (rl.checkpoint)
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import subprocess
import tempfile
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import numpy as np

from octovox_jax.app.args import TrainArgs, UsageError, env_overrides, given_args
from octovox_jax.rl.checkpoint import (
    CheckpointError,
    list_checkpoints,
    read_metadata,
    remove_orphans,
    strict_json,
    verify_checkpoint,
)

LOG_BYTES_PER_UPDATE = 16_384  # free space kept for each update's log rows (JSON, CSV, TensorBoard)
# What ``--resume`` may change from the run's ``config.json``: the budget, when to stop and to
# checkpoint, the devices and the traced hyperparameters (each change is printed). Everything else
# sets the shapes of the state or the env and is refused with both values named.
RESUME_MAY_CHANGE = (
    "total_steps",
    "stop_after_updates",
    "checkpoint_every",
    "checkpoint_minutes",
    "keep_checkpoints",
    "chunk_updates",
    "chunks_in_flight",
    "devices",
    "tensorboard",
    "learning_rate",
    "beta",
    "epsilon",
    "lambd",
    "gamma",
    "extrinsic_strength",
    "max_grad_norm",
    "icm_strength",
    "tau",
    "init_entcoef",
)
# Arguments a checkpoint's run must share with the resuming command (they are not in its config).
_RESUME_ARGS = ("agent", "scene", "env_overrides", "num_seeds", "seed")

if TYPE_CHECKING:
    from brax.envs.base import Env


# ------------------------------------------------------------------------------------ naming


def seeds_of(args: TrainArgs) -> list[int]:
    return list(range(args.seed, args.seed + args.num_seeds))


def run_dir_for(args: TrainArgs) -> Path:
    """The ``--out`` folder (with several seeds, the parent of the per-seed run directories)."""
    if args.out:
        return Path(args.out)
    scene = Path(args.scene).stem  # a scene given as a file: its name
    return Path("runs") / f"{args.agent}-{scene}-s{args.seed}"


def run_dirs_for(args: TrainArgs) -> list[Path]:
    """One run directory per seed: ``--out`` itself for one seed, ``<out>/seed-<s>`` for more."""
    root = run_dir_for(args)
    if args.num_seeds == 1:
        return [root]
    return [root / f"seed-{s}" for s in seeds_of(args)]


# ------------------------------------------------------------------------------- config.json


def _jsonable(x):
    return json.loads(json.dumps(x, default=str))


def describe(algorithm: str, cfg, hp) -> dict:
    """The trainer part of ``config.json`` and of every checkpoint's metadata."""
    return {
        "algorithm": algorithm,
        "config": dataclasses.asdict(cfg),
        "hparams": {k: float(v) for k, v in dataclasses.asdict(hp).items()},
    }


def _env_description(env: Env) -> dict:
    """The unwrapped env's static config and reward constants, for ``config.json``."""
    inner = env.unwrapped
    out = {"env_class": type(inner).__name__}
    config = getattr(inner, "config", None) or getattr(inner, "cfg", None)
    if dataclasses.is_dataclass(config):
        out["env_config"] = _jsonable(dataclasses.asdict(config))
    rewards = getattr(inner, "reward_params", None)
    if rewards is not None:
        out["reward_params"] = {
            k: float(np.asarray(v)) for k, v in dataclasses.asdict(rewards).items()
        }
    return out


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def write_config(
    path: Path, args: TrainArgs, seed: int, env: Env, description: dict, extra: dict
) -> None:
    """``config.json``: everything needed to rebuild the run (rewritten on every start)."""
    record = {
        "args": {**dataclasses.asdict(args), "env_overrides": env_overrides(args)},
        "seed": seed,
        "observation_size": {k: list(v) for k, v in env.observation_size.items()},
        **description,
        **_env_description(env),
        "versions": {
            "jax": jax.__version__,
            "python": platform.python_version(),
            "git_commit": _git_commit(),
        },
        "devices": [str(d) for d in jax.devices()],
        **extra,
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(strict_json(_jsonable(record)), indent=1, allow_nan=False))
    os.replace(tmp, path)


def saved_config_file(run_dir: Path) -> Path | None:
    """The ``config.json`` of a run (of its first seed directory for a multi-seed run)."""
    if (run_dir / "config.json").is_file():
        return run_dir / "config.json"
    seeds = sorted(run_dir.glob("seed-*/config.json"), key=lambda p: p.parent.name)
    return seeds[0] if seeds else None


def _read_json(path: Path, what: str) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{what}: unreadable {path} ({e})") from e
    if not isinstance(data, dict):
        raise CheckpointError(f"{what}: {path} does not hold a JSON object")
    return data


# ------------------------------------------------------------------------- fresh and resumed


def _coerce(value, kind):
    """A ``config.json`` value as the field's type (``"inf"`` -> ``inf`` for floats)."""
    if value is not None and (kind is float or kind == (float | None)):
        return float(value)
    return value


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _show(value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    return "none" if value is None else str(value)


def resume_args(
    args: TrainArgs, argv: Sequence[str] | None = None, log: Callable[[str], None] = print
) -> TrainArgs:
    """``--resume``: the run's arguments from its ``config.json``, with the ones given now.

    ``train.py --out RUN --resume`` alone continues the run as it was started. Given arguments
    in ``RESUME_MAY_CHANGE`` replace the saved ones (each change is printed); others that differ
    are refused. Without a ``config.json`` (a run of an older version) ``args`` are returned.

    Raises:
        UsageError: a given argument that cannot change on resume (both values named).
        CheckpointError: an unreadable ``config.json``.
    """
    root = run_dir_for(args)
    path = saved_config_file(root)
    if path is None:
        return args
    saved = _read_json(path, "--resume").get("args")
    if not isinstance(saved, dict):
        raise CheckpointError(f"--resume: {path} holds no 'args'")
    given = given_args(argv)
    hints = typing.get_type_hints(TrainArgs)
    merged = {}
    for f in dataclasses.fields(TrainArgs):
        merged[f.name] = _coerce(saved[f.name], hints[f.name]) if f.name in saved else f.default
    refused, changed = [], []
    for name, value in given.items():
        if name in ("resume", "out") or value == merged[name]:
            continue
        if name in RESUME_MAY_CHANGE:
            changed.append(f"{_flag(name)} {_show(merged[name])} -> {_show(value)}")
        else:
            refused.append(f"{_flag(name)} {_show(value)} (the run has {_show(merged[name])})")
        merged[name] = value
    if refused:
        raise UsageError(
            f"--resume: {'; '.join(refused)}: these cannot change on resume ({path} has the "
            f"run's); drop them to continue the run, or train into a new --out"
        )
    merged.update(resume=True, out=args.out)
    if changed:
        log(f"resume: {', '.join(changed)} (the rest as in {path})")
    return TrainArgs(**merged)


def starts_over(args: TrainArgs) -> bool:
    """``--resume`` of a run that wrote its config but no checkpoint yet (killed early): it starts
    over from update 0."""
    dirs = run_dirs_for(args)
    return not any(list_checkpoints(d) for d in dirs) and all(
        (d / "config.json").is_file() for d in dirs
    )


def check_run_dirs(args: TrainArgs) -> None:
    """A fresh run needs empty run directories; ``--resume`` needs a checkpoint in each (or a run
    that starts over).

    Raises:
        FileExistsError: a fresh run's ``--out`` (or a seed directory in it) holds something.
        CheckpointError: ``--resume`` without a checkpoint to continue from.
    """
    dirs = run_dirs_for(args)
    if args.resume:
        missing = [d for d in dirs if not list_checkpoints(d)]
        if missing and not starts_over(args):
            raise CheckpointError(f"--resume: no checkpoint under {missing[0] / 'checkpoints'}")
        return
    for d in [run_dir_for(args), *dirs]:
        if d.exists() and (not d.is_dir() or any(d.iterdir())):
            break
    else:
        return
    if any(list_checkpoints(x) for x in dirs):
        raise FileExistsError(
            f"{d} already holds checkpoints: pass --resume to continue it, or a new --out"
        )
    if starts_over(args):
        raise FileExistsError(
            f"{d} holds a run without a checkpoint (stopped before its first one): pass --resume "
            "to start it over from update 0, or a new --out"
        )
    raise FileExistsError(f"{d} already holds files: pass --resume to continue it, or a new --out")


def _config_diff(saved: dict, now: dict, ignore: tuple[str, ...] = ("total_steps",)) -> list[str]:
    """Dotted keys whose values differ between two nested dicts (``ignore``d keys skipped)."""
    out = []
    for key in sorted(set(saved) | set(now)):
        if key in ignore:
            continue
        a, b = saved.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{k}" for k in _config_diff(a, b, ignore)]
        elif a != b:
            out.append(key)
    return out


def find_resume_checkpoints(
    args: TrainArgs, description: dict, notice: Callable[[str], None] = print
) -> list[Path]:
    """The checkpoint of every seed directory to resume from, checked without loading arrays.

    With several seeds this is the newest update that every seed directory holds intact (a
    corrupt newer one is skipped, and ``notice`` says so). Empty for a run that has a
    ``config.json`` but no checkpoint yet: it starts over. ``check_run_dirs`` has made sure that
    every seed directory holds a checkpoint otherwise.

    Raises:
        CheckpointError: a corrupt checkpoint, or one of another configuration or run.
    """
    dirs = run_dirs_for(args)
    if starts_over(args):
        return []
    steps = set.intersection(
        *({int(p.name.split("-")[1]) for p in list_checkpoints(d)} for d in dirs)
    )
    if not steps:
        raise CheckpointError(
            f"--resume: the seed directories under {run_dir_for(args)} share no checkpoint update"
        )
    paths, errors = None, []
    for step in sorted(steps, reverse=True):  # the newest update intact in every seed directory
        candidate = [d / "checkpoints" / f"ckpt-{step:010d}" for d in dirs]
        try:
            for path in candidate:
                verify_checkpoint(path)
        except CheckpointError as e:
            errors.append(str(e))
            continue
        paths = candidate
        break
    if paths is None:
        raise CheckpointError(
            errors[0] + ("; no older checkpoint is intact either" if len(errors) > 1 else "")
        )
    if errors:
        notice(
            f"note: skipped {len(errors)} corrupt checkpoint(s) ({errors[0]}); resuming from "
            f"{paths[0].name}"
        )
    now = strict_json(_jsonable(description["config"]))
    for path in paths:
        saved = read_metadata(path).get("metadata", {})
        diff = _config_diff(strict_json(saved.get("config", {})), now)
        if diff:
            raise CheckpointError(
                f"checkpoint {path} was written with another config ({', '.join(diff[:6])} "
                f"differ; only --total-steps may change on resume): use a new --out"
            )
    saved_args = {}
    config_file = dirs[0] / "config.json"
    if config_file.is_file():
        saved_args = _read_json(config_file, "--resume").get("args", {})
    now_args = {**dataclasses.asdict(args), "env_overrides": env_overrides(args)}
    changed = [k for k in _RESUME_ARGS if k in saved_args and saved_args[k] != now_args[k]]
    if changed:
        was = ", ".join(f"--{k.replace('_', '-')} {saved_args[k]}" for k in changed)
        raise CheckpointError(f"{run_dir_for(args)} was trained with {was}: resume with the same")
    return paths


def note_previous(run_dir: Path, log: Callable[[str], None]) -> None:
    """Say when the previous invocation in ``run_dir`` ended without closing (killed), and remove
    the temporary checkpoint folders such a kill leaves."""
    removed = remove_orphans(run_dir)
    if removed:
        log(
            f"note: removed {len(removed)} unfinished checkpoint folder(s) of a killed run in "
            f"{run_dir / 'checkpoints'}"
        )
    path = run_dir / "progress.json"
    try:
        previous = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        previous = {}
    if isinstance(previous, dict) and previous.get("status") in ("running", "compiling"):
        log(
            f"note: the previous run in {run_dir} ended at update {previous.get('update', '?')} "
            "without closing (killed?); training goes on from its newest checkpoint"
        )


# ------------------------------------------------------------------------------------ the disk


def _existing_parent(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_writable(path: Path) -> None:
    """``path`` (or its nearest existing parent) accepts new files; a probe file is created and
    removed there.

    Raises:
        UsageError: it does not (read-only, no permission, not a folder).
    """
    probe_dir = _existing_parent(path)
    if not probe_dir.is_dir():
        raise UsageError(f"--out {path}: {probe_dir} is not a folder")
    try:
        fd, name = tempfile.mkstemp(prefix=".octovox-write-test-", dir=probe_dir)
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise UsageError(
            f"--out {path}: cannot write into {probe_dir} ({e.strerror or e}): choose a writable "
            "folder with --out"
        ) from e


def check_free_space(dirs: list[Path], checkpoint_bytes: int, updates: int) -> None:
    """Free space for one more checkpoint per run directory (the newest one is kept until the
    next is complete) and the remaining updates' log rows, before anything compiles.

    Raises:
        UsageError: less is free (both sizes named).
    """
    need = len(dirs) * (checkpoint_bytes + updates * LOG_BYTES_PER_UPDATE) + (1 << 20)
    probe = _existing_parent(dirs[0])
    free = shutil.disk_usage(probe).free
    if free < need:
        raise UsageError(
            f"{probe} has {free / 2**20:,.1f} MiB free; this run needs about {need / 2**20:,.1f} "
            f"MiB ({len(dirs)} x a {checkpoint_bytes / 2**20:,.1f} MiB checkpoint and logs): free "
            "space or choose another --out"
        )
