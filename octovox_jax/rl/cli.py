"""The training command line behind ``train.py``: arguments, checks, run directories, host loop.

``python train.py --agent explorer-entropy-8 --scene island-large --num-envs 2048`` builds the env
(``octovox_jax.make`` + ``env.wrappers.wrap_for_training``), compiles one PPO update chunk
(``PPOTrainer.chunk_fn``; compile time is reported apart from training time) and calls it from the
host until ``--total-steps`` env steps (summed over envs) are done.

Checks first, compiles later: every bad input (unknown agent, with a "did you mean", scene or
override; ``--num-envs`` outside [1, 1,000,000] or not divisible by the devices; a non-positive
budget; a ``--resume`` without a usable checkpoint; a run directory that already holds a run,
without ``--resume``; an ``--out`` that cannot be written; too little free space for a checkpoint
and the logs) is a one-line ``error: ...`` on stderr and exit status 2 before anything is
compiled. A write that fails during training (a full disk) stops it with one line naming the
checkpoint kept (exit status 1); the newest checkpoint is only removed once a newer one is
complete. ``--scene`` also takes a path to a descriptor ``.json``. Agents without a
learned policy (``random``, scripted) point to ``eval.py --agent``; ``-sac`` agents train with
``rl.sac``.

Run directory (``--out``, default ``runs/<agent>-<scene>-s<seed>``)::

    config.json        arguments, observation sizes, PPO config and hyperparameters, the env's
                       full static config and reward constants, versions (rewritten per start;
                       strict JSON: an infinite float is the string "inf")
    metrics.jsonl      one JSON object per update (``update``, ``env_steps``, every metric)
    metrics.csv        the same as a table (empty cells where an update finished no episode)
    progress.json      the latest progress: steps, steps/s, ETA, compile and training seconds,
                       peak RSS, pid, status (compiling, running, finished, stopped,
                       interrupted, failed)
    tb/                TensorBoard scalars (x axis: env steps, as ML-Agents)
    checkpoints/       ckpt-<update>/{state.npz, meta.json}, the newest ``--keep-checkpoints``

``--num-seeds N`` trains seeds ``seed .. seed + N - 1`` in one vmapped program
(``PPOTrainer.seeds_chunk_fn``; all seeds share the hyperparameters). Each seed gets its own run
directory ``<out>/seed-<s>/`` laid out as above, so ``eval.py --checkpoint <out>/seed-<s>`` and
every other tool read it like a single run; the console line shows the mean over seeds. A vmapped
seed's numbers match its single-seed run only to float rounding (batched matmuls sum in another
order), not bitwise.

Resume (``--resume``): the arguments come from the run's ``config.json`` (``train.py --out RUN
--resume`` alone continues it); given ones in ``RESUME_MAY_CHANGE`` (the budget, checkpointing,
devices, hyperparameters) replace the saved ones and are printed, others that differ are refused.
The newest intact checkpoint (with several seeds, the newest update that every seed directory holds
intact; a corrupt newer one is skipped with a note) is checked (files, checksum, structure) before
compiling and training goes on from it; a run with a ``config.json`` but no checkpoint yet starts
over from update 0; ``metrics.jsonl``/``metrics.csv`` are cut back to that update so nothing is
logged twice (TensorBoard event files cannot be cut: a crash between a log and the next checkpoint
shows those updates twice there). The static config must match the checkpoint's except for
``total_steps``: resuming with a larger ``--total-steps`` extends a finished run. The linear
schedules (lr, beta, epsilon) are functions of the env-step count and the *current* budget, as
ML-Agents' ``DecayedValue`` with a raised ``max_steps``: on extension the learning rate jumps from
its floor back to ``lr0 x (1 - steps_done / new_total)`` and decays linearly to the floor at the new
budget. Hyperparameters (traced) may change on resume; the change is printed. Stopping a run
(``--stop-after-updates`` or Ctrl-C) and resuming it with the same arguments ends with bitwise the
same parameters as the uninterrupted run.

Ctrl-C (SIGINT) or SIGTERM (a scheduler's pre-emption): the loop stops waiting for the running
chunk, writes a checkpoint of the last completed update, marks ``progress.json`` ``interrupted``,
closes the logs and exits with status 130 (SIGINT) or 143 (SIGTERM); the abandoned chunk's work is
lost (with ``--chunk-updates 1``, the default, at most one update). A second one aborts at once.
After a SIGKILL, the next start removes the temporary checkpoint folders and a torn last log line
it left and says that the previous run ended without closing. Phases are printed while waiting
("building env", "compiling the update"); on a terminal a rewritten line shows how long the
running update has taken.

``--agent toy-pointmass`` trains the trainer's own toy env. ``python -m octovox_jax.rl.cli`` runs
this file directly.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import functools
import json
import math
import os
import platform
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
import typing
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from octovox_jax.rl import ppo
from octovox_jax.rl.checkpoint import (
    CheckpointError,
    list_checkpoints,
    load_checkpoint,
    read_metadata,
    remove_orphans,
    save_checkpoint,
    state_nbytes,
    strict_json,
    verify_checkpoint,
)
from octovox_jax.rl.icm import ICMConfig
from octovox_jax.rl.logger import (
    COLUMNS_LEGEND,
    LogError,
    MetricsLogger,
    format_duration,
    per_update_rows,
    progress_line,
)
from octovox_jax.rl.networks import ENCODER_TYPES, NetworkConfig
from octovox_jax.rl.parallel import init_distributed, make_data_mesh
from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer, RunnerState
from octovox_jax.rl.sac import SACConfig, SACHParams, SACTrainer
from octovox_jax.rl.storage import IMAGE_DTYPES

TOY_AGENT = "toy-pointmass"
MAX_NUM_ENVS = 1_000_000  # more is a typo, not a run (32768 envs already fill an 80 GB GPU)
MAX_NUM_SEEDS = 1024
REWARD_PROFILES = ("thesis", "unity")  # env.config.REWARD_PROFILES (checked by the env as well)
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's convention
EXIT_TERMINATED = 143  # 128 + SIGTERM (a scheduler's pre-emption), after the same checkpoint
EXIT_WRITE_ERROR = 1  # a write failed during training (disk full, ...); what was kept is said
LOG_BYTES_PER_UPDATE = 16_384  # free space kept for each update's log rows (JSON, CSV, TensorBoard)
TRAINERS = ("ppo", "sac")  # the algorithms this command line trains (env.agents.TRAINERS)
POLL_S = 0.05  # how often the host loop looks for a finished chunk or a Ctrl-C


class UsageError(ValueError):
    """A bad command line (one line, printed as ``error: ...``, exit status 2)."""


def _arg(default, help: str, **kw):
    return dataclasses.field(default=default, metadata={"help": help, **kw})


@dataclasses.dataclass
class TrainArgs:
    """Arguments of ``train.py`` (each field is a ``--flag``; its help is the text below)."""

    agent: str = _arg(
        "explorer-entropy-8",
        f"thesis run name (a -sac modifier trains with SAC), or '{TOY_AGENT}[-sac]' for "
        "the toy env",
    )
    scene: str = _arg("island-large", "scene name")
    reward_profile: str | None = _arg(
        None,
        "reward constants: the thesis text's (default) or the Unity code's",
        choices=REWARD_PROFILES,
    )
    env_override: list[str] | None = _arg(
        None,
        "env config override KEY=VALUE (JSON value, else a string), repeatable, e.g. "
        "num_layouts=64 or max_steps=500",
        action="append",
    )
    num_envs: int = _arg(2048, f"envs stepped in lockstep, over all devices (<= {MAX_NUM_ENVS:,})")
    total_steps: int = _arg(
        30_000_000, "training budget in env steps summed over envs (ML-Agents max_steps)"
    )
    seed: int = _arg(0, "seed of parameters, envs and sampling")
    num_seeds: int = _arg(
        1, "train seeds seed..seed+N-1 in one vmapped program, one run dir <out>/seed-<s> each"
    )
    out: str | None = _arg(None, "run directory (default runs/<agent>-<scene>-s<seed>)")
    resume: bool = _arg(False, "continue from the newest checkpoint in --out")
    stop_after_updates: int | None = _arg(
        None, "stop after this many updates in this invocation (resume later)"
    )
    rollout_length: int = _arg(64, "T, env steps per env per update (ML-Agents time_horizon)")
    buffer_size: int | None = _arg(
        None,
        "keep ML-Agents' buffer_size samples per update instead: T = buffer_size / num_envs",
    )
    minibatch_size: int = _arg(1024, "samples per gradient step (ML-Agents batch_size)")
    num_epochs: int = _arg(3, "passes over each update's samples (ML-Agents num_epoch)")
    schedule: str | None = _arg(
        None, "decay of lr, beta and epsilon (default: PPO linear, SAC constant)",
        choices=ppo.SCHEDULES,
    )  # fmt: skip
    learning_rate: float = _arg(3e-4, "Adam learning rate (decays to 1e-10)")
    beta: float = _arg(0.01, "entropy coefficient (decays to 1e-5)")
    epsilon: float = _arg(0.2, "policy and value clip (decays to 0.1)")
    lambd: float = _arg(0.95, "GAE lambda")
    gamma: float = _arg(0.99, "discount of the extrinsic reward")
    extrinsic_strength: float = _arg(
        1.0, "scale of the env's reward (ML-Agents reward_signals.extrinsic.strength)"
    )
    max_grad_norm: float = _arg(math.inf, "global-norm gradient clip (ML-Agents: none)")
    hidden_units: int = _arg(256, "units per hidden layer")
    num_layers: int = _arg(2, "hidden layers")
    vis_encode_type: str = _arg("simple", "grid encoder", choices=ENCODER_TYPES)
    image_dtype: str = _arg(
        "uint8", "rollout-buffer dtype of the grid observation (rl.storage)", choices=IMAGE_DTYPES
    )
    icm: bool | None = _arg(None, "curiosity (Pathak ICM) signal; default: the agent's setting")
    icm_strength: float = _arg(0.02, "curiosity reward strength")
    icm_encoding_size: int = _arg(256, "curiosity encoder width")
    sac_buffer_size: int = _arg(50_000, "SAC: replay buffer transitions (ML-Agents buffer_size)")
    sac_batch_size: int = _arg(128, "SAC: transitions per gradient step (ML-Agents batch_size)")
    steps_per_update: float = _arg(10.0, "SAC: env steps (all envs) per gradient step")
    tau: float = _arg(0.005, "SAC: soft update rate of the target value network")
    init_entcoef: float = _arg(0.5, "SAC: initial entropy coefficient alpha")
    buffer_init_steps: int = _arg(0, "SAC: transitions collected before learning starts")
    chunk_updates: int = _arg(
        1, "updates per compiled call (the next call is queued while one is logged)"
    )
    checkpoint_every: int = _arg(50, "checkpoint every this many updates (and at the end)")
    checkpoint_minutes: float = _arg(10.0, "... or when this many minutes passed since the last")
    keep_checkpoints: int = _arg(5, "checkpoints kept (ML-Agents keep_checkpoints)")
    devices: int = _arg(0, "data-parallel devices (0: all local devices)")
    tensorboard: bool = _arg(True, "also write TensorBoard scalars")


class _Parser(argparse.ArgumentParser):
    """``argparse`` with a one-line error (``error: ...``, exit status 2) like every other check."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(EXIT_USAGE, f"error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """An ``argparse`` parser from ``TrainArgs``; the epilog is the ML-Agents mapping."""
    mapping = ppo.__doc__.split("ML-Agents -> octovox_jax mapping", 1)[1].split("Phases", 1)[0]
    parser = _Parser(
        prog="train.py",
        description=(
            "Train an octovox agent with PPO (or SAC for -sac agents), ML-Agents' settings, all "
            "under jit. Checks run before anything compiles; Ctrl-C writes a checkpoint."
        ),
        epilog="ML-Agents -> octovox_jax mapping" + mapping.rstrip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    hints = typing.get_type_hints(TrainArgs)
    for f in dataclasses.fields(TrainArgs):
        flag = "--" + f.name.replace("_", "-")
        kind = hints[f.name]
        help_text = f.metadata["help"]
        if kind is bool or kind == (bool | None):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default, help=help_text
            )
            continue
        if "action" in f.metadata:
            parser.add_argument(flag, action=f.metadata["action"], default=None, help=help_text)
            continue
        base = (
            next(t for t in typing.get_args(kind) if t is not type(None))
            if (typing.get_origin(kind) is not None)
            else kind
        )
        extra = {"choices": f.metadata["choices"]} if "choices" in f.metadata else {}
        if f.default is not None:
            help_text = f"{help_text} (default: {f.default})"
        parser.add_argument(flag, type=base, default=f.default, help=help_text, **extra)
    return parser


def parse_args(argv: Sequence[str] | None = None) -> TrainArgs:
    return TrainArgs(**vars(build_parser().parse_args(argv)))


# What ``--resume`` may change from the run's ``config.json``: the budget, when to stop and to
# checkpoint, the devices and the traced hyperparameters (each change is printed). Everything else
# sets the shapes of the state or the env and is refused with both values named.
RESUME_MAY_CHANGE = (
    "total_steps", "stop_after_updates", "checkpoint_every", "checkpoint_minutes",
    "keep_checkpoints", "chunk_updates", "devices", "tensorboard", "learning_rate", "beta",
    "epsilon", "lambd", "gamma", "extrinsic_strength", "max_grad_norm", "icm_strength", "tau",
    "init_entcoef",
)  # fmt: skip


def given_args(argv: Sequence[str] | None = None) -> dict:
    """The arguments given on the command line (not their defaults), parsed."""
    parser = build_parser()
    for action in parser._actions:
        if action.dest != "help":
            action.default = argparse.SUPPRESS
    return vars(parser.parse_args(argv))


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


def env_overrides(args: TrainArgs) -> dict:
    """``--env-override KEY=VALUE`` pairs (JSON values where they parse) plus the reward profile.

    Raises:
        UsageError: a malformed pair, or a ``reward_profile`` override that contradicts
            ``--reward-profile``.
    """
    out = {}
    for item in args.env_override or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--env-override expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    given = args.reward_profile
    if given is not None and out.get("reward_profile", given) != given:
        raise UsageError(
            f"--env-override reward_profile={out['reward_profile']} contradicts "
            f"--reward-profile {given}; give one of them"
        )
    out.setdefault("reward_profile", given or REWARD_PROFILES[0])
    return out


def validate_args(args: TrainArgs, num_devices: int) -> None:
    """Every check of the numbers on the command line (before anything is built or compiled).

    Args:
        args: parsed arguments.
        num_devices: devices the envs are split over.

    Raises:
        UsageError: with a one-line message naming the valid range.
    """

    def need(ok: bool, message: str) -> None:
        if not ok:
            raise UsageError(message)

    need(
        1 <= args.num_envs <= MAX_NUM_ENVS,
        f"--num-envs must be in [1, {MAX_NUM_ENVS:,}], got {args.num_envs:,}",
    )
    need(
        args.num_envs % num_devices == 0,
        f"--num-envs {args.num_envs} must be divisible by the {num_devices} devices "
        f"(e.g. {num_devices * max(1, args.num_envs // num_devices)})",
    )
    need(args.total_steps >= 1, f"--total-steps must be >= 1, got {args.total_steps}")
    need(
        1 <= args.num_seeds <= MAX_NUM_SEEDS,
        f"--num-seeds must be in [1, {MAX_NUM_SEEDS}], got {args.num_seeds}",
    )
    need(args.seed >= 0, f"--seed must be >= 0, got {args.seed}")
    for name in ("rollout_length", "minibatch_size", "num_epochs", "hidden_units", "num_layers",
                 "chunk_updates", "checkpoint_every", "keep_checkpoints"):  # fmt: skip
        value = getattr(args, name)
        need(value >= 1, f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.buffer_size is not None:
        need(args.buffer_size >= 1, f"--buffer-size must be >= 1, got {args.buffer_size}")
    if args.stop_after_updates is not None:
        need(args.stop_after_updates >= 1, "--stop-after-updates must be >= 1")
    need(args.checkpoint_minutes > 0, "--checkpoint-minutes must be > 0")
    need(args.devices >= 0, f"--devices must be >= 0, got {args.devices}")
    need(
        args.minibatch_size % num_devices == 0,
        f"--minibatch-size {args.minibatch_size} must be divisible by the {num_devices} devices",
    )
    for name, lo, hi in (("learning_rate", 0.0, 1.0), ("epsilon", 0.0, 1.0),
                         ("icm_strength", 0.0, math.inf)):  # fmt: skip
        value = getattr(args, name)
        need(lo < value <= hi, f"--{name.replace('_', '-')} must be in ({lo}, {hi}], got {value}")
    for name in ("lambd", "gamma"):
        value = getattr(args, name)
        need(0.0 <= value <= 1.0, f"--{name} must be in [0, 1], got {value}")
    need(args.beta >= 0, f"--beta must be >= 0, got {args.beta}")
    need(args.extrinsic_strength >= 0, "--extrinsic-strength must be >= 0")
    need(args.max_grad_norm > 0, f"--max-grad-norm must be > 0, got {args.max_grad_norm}")
    need(args.sac_buffer_size >= 1 and args.sac_batch_size >= 1,
         "--sac-buffer-size and --sac-batch-size must be >= 1")  # fmt: skip
    need(args.steps_per_update > 0, f"--steps-per-update must be > 0, got {args.steps_per_update}")
    need(0 < args.tau <= 1, f"--tau must be in (0, 1], got {args.tau}")
    need(args.init_entcoef > 0, f"--init-entcoef must be > 0, got {args.init_entcoef}")
    need(args.buffer_init_steps >= 0, "--buffer-init-steps must be >= 0")


def build_config(
    args: TrainArgs, use_icm: bool = False, algorithm: str = "ppo"
) -> tuple[PPOConfig | SACConfig, PPOHParams | SACHParams]:
    """The static config and traced hyperparameters of a run.

    Args:
        args: parsed arguments.
        use_icm: the agent's curiosity setting, used unless ``--icm``/``--no-icm`` is given.
        algorithm: "ppo" or "sac" (the agent's trainer).

    Raises:
        ValueError: a config the trainer rejects (e.g. a minibatch that does not divide the
            update buffer), with its one-line message.
    """
    network = NetworkConfig(args.hidden_units, args.num_layers, args.vis_encode_type)
    if algorithm == "sac":
        if args.icm:
            raise UsageError("--icm: the SAC trainer has no curiosity signal (PPO has)")
        cfg = SACConfig(
            num_envs=args.num_envs, rollout_length=args.rollout_length,
            buffer_size=args.sac_buffer_size, batch_size=args.sac_batch_size,
            steps_per_update=args.steps_per_update, buffer_init_steps=args.buffer_init_steps,
            total_steps=args.total_steps, schedule=args.schedule or "constant", network=network,
            image_dtype=args.image_dtype,
        )  # fmt: skip
        hp = SACHParams(
            learning_rate=args.learning_rate, gamma=args.gamma, tau=args.tau,
            init_entcoef=args.init_entcoef, extrinsic_strength=args.extrinsic_strength,
        )  # fmt: skip
        return cfg, hp
    rollout = args.rollout_length
    if args.buffer_size is not None:
        rollout = ppo.rollout_length_for_buffer(args.buffer_size, args.num_envs)
    cfg = PPOConfig(
        num_envs=args.num_envs,
        rollout_length=rollout,
        minibatch_size=args.minibatch_size,
        num_epochs=args.num_epochs,
        total_steps=args.total_steps,
        schedule=args.schedule or "linear",
        network=network,
        use_icm=use_icm if args.icm is None else args.icm,
        icm=ICMConfig(encoding_size=args.icm_encoding_size),
        image_dtype=args.image_dtype,
    )
    hp = PPOHParams(
        learning_rate=args.learning_rate,
        entropy_coef=args.beta,
        clip_eps=args.epsilon,
        gamma=args.gamma,
        gae_lambda=args.lambd,
        max_grad_norm=args.max_grad_norm,
        icm_strength=args.icm_strength,
        extrinsic_strength=args.extrinsic_strength,
    )
    return cfg, hp


def _host(x):
    """A replicated array's value on this host (one local copy: works on several hosts too)."""
    return np.asarray(x.addressable_data(0)) if isinstance(x, jax.Array) else np.asarray(x)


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


def _describe(cfg: PPOConfig, hp: PPOHParams) -> dict:
    return {
        "config": dataclasses.asdict(cfg),
        "hparams": {k: float(v) for k, v in dataclasses.asdict(hp).items()},
    }


def _jsonable(x):
    return json.loads(json.dumps(x, default=str))


_RESUME_ARGS = ("agent", "scene", "env_overrides", "num_seeds", "seed")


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


def _starts_over(args: TrainArgs) -> bool:
    """``--resume`` of a run that wrote its config but no checkpoint yet (killed early): it starts
    over from update 0."""
    dirs = run_dirs_for(args)
    return not any(list_checkpoints(d) for d in dirs) and all(
        (d / "config.json").is_file() for d in dirs
    )


def find_resume_checkpoints(
    args: TrainArgs, description: dict, notice: Callable[[str], None] = print
) -> list[Path]:
    """The checkpoint of every seed directory to resume from, checked without loading arrays.

    With several seeds this is the newest update that every seed directory holds intact (a
    corrupt newer one is skipped, and ``notice`` says so). Empty for a run that has a
    ``config.json`` but no checkpoint yet: it starts over.

    Raises:
        CheckpointError: no checkpoint, a corrupt one, or one of another configuration or run.
    """
    dirs = run_dirs_for(args)
    if _starts_over(args):
        return []
    steps = None
    for d in dirs:
        found = {int(p.name.split("-")[1]) for p in list_checkpoints(d)}
        if not found:
            raise CheckpointError(f"--resume: no checkpoint under {d / 'checkpoints'}")
        steps = found if steps is None else steps & found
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
        raise CheckpointError(errors[0] + ("; no older checkpoint is intact either"
                                           if len(errors) > 1 else ""))  # fmt: skip
    if errors:
        notice(f"note: skipped {len(errors)} corrupt checkpoint(s) ({errors[0]}); resuming from "
               f"{paths[0].name}")  # fmt: skip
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


def check_fresh_run_dirs(args: TrainArgs) -> None:
    """A new run must not write into a folder that already holds something.

    Raises:
        FileExistsError: ``--out`` (or a seed directory in it) exists and is not empty.
    """
    root = run_dir_for(args)
    for d in [root, *run_dirs_for(args)]:
        if d.exists() and (not d.is_dir() or any(d.iterdir())):
            break
    else:
        return
    if any(list_checkpoints(x) for x in run_dirs_for(args)):
        raise FileExistsError(
            f"{d} already holds checkpoints: pass --resume to continue it, or a new --out"
        )
    if _starts_over(args):
        raise FileExistsError(
            f"{d} holds a run without a checkpoint (stopped before its first one): pass --resume "
            "to start it over from update 0, or a new --out"
        )
    raise FileExistsError(f"{d} already holds files: pass --resume to continue it, or a new --out")


@functools.lru_cache(maxsize=4)
def _trainer(env: Env, cfg: PPOConfig | SACConfig, num_devices: int) -> PPOTrainer | SACTrainer:
    # Cached so that a resumed run in the same process reuses the compiled programs.
    if isinstance(cfg, SACConfig):
        if num_devices > 1:
            raise UsageError(f"SAC trains on one device: pass --devices 1 (not {num_devices})")
        return SACTrainer(env, cfg)
    mesh = make_data_mesh(num_devices) if num_devices > 1 else None
    return PPOTrainer(env, cfg, mesh)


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
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).resolve().parent,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _write_config(path: Path, args: TrainArgs, seed: int, env: Env, description: dict,
                  extra: dict) -> None:  # fmt: skip
    """``config.json``: everything needed to rebuild the run (see the module docstring)."""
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
        },  # fmt: skip
        "devices": [str(d) for d in jax.devices()],
        **extra,
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(strict_json(_jsonable(record)), indent=1, allow_nan=False))
    os.replace(tmp, path)


def peak_rss_gb() -> float:
    """This process's peak resident memory in GB (Linux reports kilobytes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def _chunk_size(remaining: int, wanted: int) -> int:
    """The largest divisor of ``remaining`` not above ``wanted``: one compiled chunk size only."""
    for n in range(min(wanted, remaining), 0, -1):
        if remaining % n == 0:
            return n
    return 1


def _ready(tree) -> bool:
    return all(x.is_ready() for x in jax.tree_util.tree_leaves(tree) if isinstance(x, jax.Array))


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopFlag:
    """Set by the first SIGINT or SIGTERM (the loop then checkpoints the last finished update and
    returns); a second one aborts. ``signum`` is the first signal's number."""

    def __init__(self):
        self.event = threading.Event()
        self.signum: int | None = None
        self._previous: dict[int, typing.Any] = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc):
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handle(self, signum, frame):
        if self.event.is_set():
            raise KeyboardInterrupt
        self.signum = signum
        self.event.set()
        if signum == signal.SIGINT:
            print("\ninterrupted: writing a checkpoint (Ctrl-C again to abort)", file=sys.stderr)
        else:
            print(f"\n{signal.Signals(signum).name} received: writing a checkpoint of the last "
                  "finished update", file=sys.stderr)  # fmt: skip

    def is_set(self) -> bool:
        return self.event.is_set()


class AbortOnSignal:
    """Until training starts, SIGTERM aborts as Ctrl-C does (there is nothing to checkpoint)."""

    def __enter__(self):
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGTERM, self._handle)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)

    @staticmethod
    def _handle(signum, frame):
        raise KeyboardInterrupt


class RunWriteError(RuntimeError):
    """Writing a run's files failed during training (one line saying what was kept)."""


def _write_failure(e: OSError, what: str, update: int, dirs: list[Path]) -> RunWriteError:
    kept = [list_checkpoints(d) for d in dirs]
    if all(kept):
        step = min(int(k[-1].name.split("-")[1]) for k in kept)
        saved = f"kept: the checkpoint of update {step} in {dirs[0] / 'checkpoints'}"
        saved += f" (continue with --resume once the problem is fixed; updates after {step} lost)"
    else:
        saved = "no checkpoint was kept: the run starts over with --resume"
    reason = e.strerror or str(e)
    where = f" ({e.filename})" if e.filename else ""
    return RunWriteError(f"could not write {what} at update {update}: {reason}{where}; {saved}")


def check_writable(path: Path) -> None:
    """``path`` (or its nearest existing parent) accepts new files; a probe file is created and
    removed there.

    Raises:
        UsageError: it does not (read-only, no permission, not a folder).
    """
    probe_dir = path
    while not probe_dir.exists() and probe_dir != probe_dir.parent:
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir():
        raise UsageError(f"--out {path}: {probe_dir} is not a folder")
    import tempfile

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
    probe = dirs[0]
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if free < need:
        raise UsageError(
            f"{probe} has {free / 2**20:,.1f} MiB free; this run needs about {need / 2**20:,.1f} "
            f"MiB ({len(dirs)} x a {checkpoint_bytes / 2**20:,.1f} MiB checkpoint and logs): free "
            "space or choose another --out"
        )


class _Ticker:
    """On a terminal, a rewritten line with the running update's elapsed time; nowhere else."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._shown = False
        self._last = 0.0

    def show(self, text: str) -> None:
        if not self.enabled or time.monotonic() - self._last < 1.0:
            return
        self._last = time.monotonic()
        sys.stdout.write("\r\033[K" + text)
        sys.stdout.flush()
        self._shown = True

    def clear(self) -> None:
        if self._shown:
            sys.stdout.write("\r\033[K")
            sys.stdout.flush()
            self._shown = False
            self._last = 0.0


@dataclasses.dataclass
class TrainResult:
    """What ``run_training`` returns."""

    runner: RunnerState  # leaves lead with a seed axis when num_seeds > 1
    updates: int  # updates done (all seeds together)
    interrupted: bool
    compile_s: float  # init + chunk compilation in this invocation
    train_s: float  # wall time of the update chunks in this invocation
    steps_per_s: float  # env steps per second of training (all seeds), compile excluded
    run_dirs: list[Path]
    signum: int | None = None  # the signal that stopped the run (SIGINT, SIGTERM), if any


def _placement(trainer: PPOTrainer, shapes: RunnerState, seeds: bool) -> RunnerState:
    """``shapes`` with the shardings a fresh ``init`` would give (for restoring onto a mesh)."""
    if trainer.mesh is None:
        return shapes
    spec = trainer._runner_spec(seeds)

    def place(sub_spec, sub):
        return jax.tree_util.tree_map(
            lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype,
                                           sharding=NamedSharding(trainer.mesh, sub_spec)), sub
        )  # fmt: skip

    return jax.tree_util.tree_map(place, spec, shapes, is_leaf=lambda x: isinstance(x, P))


def _restore(trainer: PPOTrainer, paths: list[Path], keys: jax.Array) -> RunnerState:
    """Load the checkpoints of ``paths`` (one per seed) into a runner state (seed axis if > 1)."""
    single = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    if len(paths) == 1:
        return load_checkpoint(paths[0], _placement(trainer, single, seeds=False))[0]
    parts = [jax.device_get(load_checkpoint(p, single)[0]) for p in paths]
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *parts)
    target = _placement(trainer, jax.eval_shape(trainer.seeds_init_fn, keys), seeds=True)

    def put(x, t):
        sharding = getattr(t, "sharding", None)
        if sharding is None:
            return jnp.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx, a=x: a[idx])

    return jax.tree_util.tree_map(put, stacked, target)


def _seed_slice(tree, i: int | None):
    return tree if i is None else jax.tree_util.tree_map(lambda x: x[i], tree)


def run_training(
    args: TrainArgs,
    env: Env,
    use_icm: bool = False,
    log: Callable[[str], None] = print,
    stop: StopFlag | threading.Event | None = None,
    algorithm: str = "ppo",
) -> TrainResult:
    """Train (or resume) a run; see the module docstring.

    Args:
        args: the arguments (checked with ``validate_args``).
        env: the batched, auto-resetting env.
        use_icm: the agent's curiosity setting.
        log: where progress lines go.
        algorithm: "ppo" or "sac".
        stop: set it (SIGINT does, under ``main``) to checkpoint the last completed update and
            return early.

    Raises:
        UsageError: bad numbers (``validate_args``).
        CheckpointError: ``--resume`` without a usable checkpoint, or one of another config.
        FileExistsError: the run directory already holds a run and ``--resume`` is not set.
    """
    num_devices = num_devices_for(args, algorithm)
    validate_args(args, num_devices)
    cfg, hp = build_config(args, use_icm, algorithm)
    description = {"algorithm": algorithm, **_describe(cfg, hp)}
    dirs = run_dirs_for(args)
    seeds = seeds_of(args)
    multi = args.num_seeds > 1
    if args.resume:
        paths = find_resume_checkpoints(args, description, notice=log)
    else:
        check_fresh_run_dirs(args)
    stop = stop or threading.Event()
    lead = jax.process_index() == 0  # one process writes the run's files

    trainer = _trainer(env, cfg, num_devices)
    if lead:
        shapes = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
        check_free_space(dirs, state_nbytes(shapes), cfg.num_updates)
    hp = hp.as_arrays()
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    t0 = time.perf_counter()
    if args.resume and paths:
        runner = _restore(trainer, paths, keys)
        saved_hp = read_metadata(paths[0]).get("metadata", {}).get("hparams", {})
        changed = [f"{k} {float(saved_hp[k]):g} -> {v:g}"
                   for k, v in description["hparams"].items()
                   if k in saved_hp and float(saved_hp[k]) != v]  # fmt: skip
        log(f"resumed {run_dir_for(args)} at update {int(_host(runner.update_step).max())}"
            + (f" (hyperparameters changed: {', '.join(changed)})" if changed else ""))  # fmt: skip
    else:
        if args.resume:
            log(f"{run_dir_for(args)} has no checkpoint yet: starting it over from update 0")
        runner = trainer.seeds_init_fn(keys) if multi else trainer.init_fn(keys[0])
        jax.block_until_ready(runner)
    t_init = time.perf_counter() - t0
    done = int(_host(runner.update_step).max())
    start = done
    end = cfg.num_updates
    if args.stop_after_updates is not None:
        end = min(end, done + args.stop_after_updates)

    loggers = []
    try:
        for d, s in zip(dirs, seeds, strict=True):
            d.mkdir(parents=True, exist_ok=True)
            if lead:
                _note_previous(d, log)
                extra = {"num_seeds": args.num_seeds, "seeds": seeds, "resumed_from_update":
                         start if args.resume else None}  # fmt: skip
                _write_config(d / "config.json", args, s, env, description, extra)
                logger = MetricsLogger(d, tensorboard=args.tensorboard)
                loggers.append(logger)
                if args.resume and logger.truncate(done):
                    log(f"note: dropped the torn last line of {d / 'metrics.jsonl'} (a killed "
                        "write)")  # fmt: skip
    except OSError as e:
        for logger in loggers:
            logger.close()
        raise UsageError(
            f"cannot write the run's files in {run_dir_for(args)} "
            f"({e.strerror or e}): choose a writable --out with free space"
        ) from e
    except LogError as e:
        for logger in loggers:
            logger.close()
        raise CheckpointError(f"--resume: {e}") from e
    if algorithm == "sac":
        learning = (
            f"{cfg.gradient_steps} gradient steps of {cfg.batch_size} per update, replay buffer "
            f"{cfg.capacity} x {cfg.num_envs}"
        )
    else:
        learning = f"{cfg.num_minibatches} minibatches x {cfg.num_epochs} epochs"
    log(
        f"{args.agent} on {args.scene} ({algorithm.upper()}): {cfg.num_envs} envs x "
        f"{cfg.rollout_length} steps = {cfg.samples_per_update} samples/update, {learning}, "
        f"{cfg.num_updates} updates"
        + (f", {args.num_seeds} seeds" if multi else "")
        + f", {trainer.num_devices} device(s); run dir {run_dir_for(args)}"
    )

    def checkpoint(state: RunnerState, update: int) -> None:
        for i, (d, s) in enumerate(zip(dirs, seeds, strict=True)):
            meta = {**description, "update": update, "seed": s,
                    "env_steps": update * cfg.samples_per_update}  # fmt: skip
            save_checkpoint(d, _seed_slice(state, i if multi else None), update, meta,
                            keep=args.keep_checkpoints)  # fmt: skip

    status = {"compile_s": 0.0, "train_s": 0.0}

    def write_progress(update: int, state: str, rate: float, eta: float) -> None:
        if not lead:
            return
        record = {
            "update": update, "num_updates": cfg.num_updates,
            "env_steps": update * cfg.samples_per_update, "total_steps": cfg.total_steps,
            "steps_per_s": rate, "eta_s": eta, "init_s": round(t_init, 3),
            "compile_s": round(status["compile_s"], 3), "train_s": round(status["train_s"], 3),
            "peak_rss_gb": round(peak_rss_gb(), 3), "status": state, "time": time.time(),
            "pid": os.getpid(), "host": platform.node(),
        }  # fmt: skip
        text = json.dumps(strict_json(record), indent=1, allow_nan=False)
        for d in dirs:
            tmp = d / "progress.json.tmp"
            tmp.write_text(text)
            os.replace(tmp, d / "progress.json")

    n = _chunk_size(end - done, args.chunk_updates) if end > done else 1
    chunk = trainer.seeds_chunk_fn(n) if multi else trainer.chunk_fn(n)
    interrupted = False
    failure: RunWriteError | None = None
    shown: dict[str, float] = {}  # the episode metrics on the console (kept until new ones)
    last_ckpt, last_ckpt_time = done, time.monotonic()
    rate = 0.0
    ticker = _Ticker(log is print and sys.stdout.isatty())
    try:
        write_progress(done, "compiling", 0.0, None)
        if done < end:
            log(f"compiling the update ({n} update(s) per call; about a minute on a CPU)...")
            t0 = time.perf_counter()
            compiled = chunk.lower(runner, hp).compile()
            status["compile_s"] = time.perf_counter() - t0
            log(f"compiled: init {t_init:.1f} s, update chunk ({n} update(s)) "
                f"{status['compile_s']:.1f} s")  # fmt: skip
            log(COLUMNS_LEGEND)
            t_start = time.perf_counter()
            pending = compiled(runner, hp)
            t_sent = t_start
            last_chunk_s = None
            while pending is not None:
                while not _ready(pending):
                    if stop.is_set():
                        break
                    waited = time.perf_counter() - t_sent
                    ticker.show(
                        f"update {done + 1}/{cfg.num_updates} running: {format_duration(waited)}"
                        + (f" of ~{format_duration(last_chunk_s)}" if last_chunk_s else "")
                    )
                    time.sleep(POLL_S)
                ticker.clear()
                if stop.is_set() and not _ready(pending):
                    interrupted = True
                    break
                new_runner, metrics = pending
                t_done = time.perf_counter()
                done += n
                # Queue the next chunk before the host reads and logs this one.
                pending = compiled(new_runner, hp) if done < end and not stop.is_set() else None
                chunk_s, t_sent = t_done - t_sent, t_done
                last_chunk_s = chunk_s
                status["train_s"] = t_done - t_start
                metrics = jax.tree_util.tree_map(_host, metrics)
                rows = [per_update_rows(_seed_slice(metrics, i if multi else None))
                        for i in range(len(dirs))]  # fmt: skip
                chunk_rate = n * cfg.samples_per_update * len(seeds) / max(chunk_s, 1e-9)
                rate = (done - start) * cfg.samples_per_update * len(seeds) / status["train_s"]
                eta = (end - done) * cfg.samples_per_update * len(seeds) / max(rate, 1e-9)
                runner = new_runner
                try:
                    for logger, seed_rows in zip(loggers, rows, strict=True):
                        for j, row in enumerate(seed_rows):
                            logger.log(done - n + j + 1, {**row, "time/steps_per_s": chunk_rate},
                                       columns=sorted(metrics))  # fmt: skip
                        logger.flush()
                    write_progress(done, "running", rate, eta)
                except OSError as e:
                    failure = _write_failure(e, "the logs", done, dirs)
                    break
                log(progress_line(done, cfg.num_updates, done * cfg.samples_per_update,
                                  cfg.total_steps, chunk_rate, _display_row(rows, shown),
                                  eta_s=eta))  # fmt: skip
                due = done - last_ckpt >= args.checkpoint_every or (
                    time.monotonic() - last_ckpt_time >= 60 * args.checkpoint_minutes
                )
                if due or stop.is_set():
                    try:
                        checkpoint(runner, done)
                    except OSError as e:
                        failure = _write_failure(e, "a checkpoint", done, dirs)
                        break
                    last_ckpt, last_ckpt_time = done, time.monotonic()
                if stop.is_set():
                    interrupted = True
                    pending = None
        ticker.clear()
        if failure is None and (done != last_ckpt or not list_checkpoints(dirs[0])):
            try:
                checkpoint(runner, done)
                last_ckpt = done
            except OSError as e:
                failure = _write_failure(e, "the last checkpoint", done, dirs)
        if failure is not None:
            try:
                write_progress(done, "failed", rate, None)
            except OSError:
                pass
            raise failure
        state = "interrupted" if interrupted else ("finished" if done >= cfg.num_updates
                                                    else "stopped")  # fmt: skip
        write_progress(done, state, rate, 0.0)
        if interrupted:
            log(f"interrupted: checkpoint of update {done} written to {run_dir_for(args)}; "
                f"continue with --resume")  # fmt: skip
    finally:
        ticker.clear()
        for logger in loggers:
            try:
                logger.close()
            except OSError:
                pass
    return TrainResult(
        runner=runner, updates=done, interrupted=interrupted, compile_s=status["compile_s"],
        train_s=status["train_s"], steps_per_s=rate, run_dirs=dirs,
        signum=getattr(stop, "signum", None),
    )  # fmt: skip


def _note_previous(run_dir: Path, log: Callable[[str], None]) -> None:
    """Say when the previous invocation in ``run_dir`` ended without closing (killed), and remove
    the temporary checkpoint folders such a kill leaves."""
    removed = remove_orphans(run_dir)
    if removed:
        log(f"note: removed {len(removed)} unfinished checkpoint folder(s) of a killed run in "
            f"{run_dir / 'checkpoints'}")  # fmt: skip
    path = run_dir / "progress.json"
    try:
        previous = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        previous = {}
    if isinstance(previous, dict) and previous.get("status") in ("running", "compiling"):
        log(f"note: the previous run in {run_dir} ended at update {previous.get('update', '?')} "
            "without closing (killed?); training goes on from its newest checkpoint")  # fmt: skip


def _display_row(rows: list[list[dict[str, float]]], last_episode: dict) -> dict[str, float]:
    """The console's numbers for a chunk: the newest update's metrics, and the episode metrics
    of every episode finished in the chunk (the previous chunk's when none finished), averaged
    over seeds.

    Args:
        rows: per seed, the chunk's per-update rows.
        last_episode: the episode metrics shown last (updated in place).
    """
    per_seed = []
    for seed_rows in rows:
        out = {k: v for k, v in seed_rows[-1].items() if not k.startswith("episode/")}
        with_eps = [r for r in seed_rows if r.get("episode/count", 0.0) > 0]
        total = sum(r["episode/count"] for r in with_eps)
        for k in {k for r in with_eps for k in r if k.startswith("episode/")} - {"episode/count"}:
            out[k] = sum(r[k] * r["episode/count"] for r in with_eps if k in r) / total
        per_seed.append(out)
    keys = {k for r in per_seed for k in r}
    mean = {k: float(np.mean([r[k] for r in per_seed if k in r])) for k in keys}
    episode = {k: v for k, v in mean.items() if k.startswith("episode/")}
    if episode:
        last_episode.clear()
        last_episode.update(episode)
    return {**mean, **last_episode}


def prepare_env(args: TrainArgs) -> tuple[Env, bool, str]:
    """Check the agent, scene and overrides, then build the batched auto-resetting env.

    Returns:
        ``(env, use_icm, trainer)``: the env, the agent's curiosity setting and its trainer
        ("ppo" or "sac").

    Raises:
        UsageError: an unknown agent, scene or override (the env's message, listing the valid
            ones), or an agent without a learned policy.
    """
    overrides = env_overrides(args)
    if args.agent in (TOY_AGENT, f"{TOY_AGENT}-sac"):
        return _toy_env(), False, "sac" if args.agent.endswith("-sac") else "ppo"
    from octovox_jax.env.env import make_config
    from octovox_jax.scenes.descriptor import is_scene_file, register_scene_file

    try:
        if is_scene_file(args.scene):
            register_scene_file(args.scene)
        config = make_config(args.agent, args.scene, **overrides)  # names only: no bank yet
    except (ValueError, TypeError) as e:
        raise UsageError(suggest(str(e))) from e
    agent = config.agent
    if agent.policy != "learned":
        raise UsageError(
            f"agent {args.agent!r} has no learned policy (its policy is {agent.policy}): "
            f"evaluate it with `python eval.py --agent {args.agent}`"
        )
    if agent.trainer not in TRAINERS:
        raise UsageError(
            f"agent {args.agent!r} is trained with {agent.trainer}, which this trainer does not "
            f"implement (available: {', '.join(TRAINERS)}): drop the -{agent.trainer} modifier"
        )
    return _octovox_env(config), bool(agent.icm), agent.trainer


def suggest(message: str) -> str:
    """An unknown agent's message with a "did you mean" instead of the list of every base and
    modifier (``octovox_jax.list_agents()`` gives them)."""
    import re

    m = re.match(r"agent '([^']*)': (.*?); valid bases: (.*?); valid modifiers: (.*)$", message)
    if m is None:
        return message
    name, what, bases, modifiers = m.groups()
    bases, modifiers = bases.split(", "), modifiers.rstrip(".").split(", ")
    bad = re.search(r"'([^']*)'", what)
    pool = modifiers if what.startswith("unknown modifier") else bases
    word = bad.group(1) if bad and what.startswith("unknown modifier") else name
    close = difflib.get_close_matches(word, pool, n=3, cutoff=0.6)
    hint = f"did you mean {' or '.join(repr(c) for c in close)}? " if close else ""
    return (
        f"agent {name!r}: {what}; {hint}(the {len(bases)} bases: python -c 'import "
        "octovox_jax as ov; print(ov.list_agents())'; modifiers: "
        f"{', '.join(modifiers)})"
    )


@functools.lru_cache(maxsize=1)
def _toy_env() -> Env:
    from octovox_jax.rl.testing import PointMassEnv

    return PointMassEnv()


@functools.lru_cache(maxsize=2)
def _octovox_env(config) -> Env:
    # One env per static config and process: a resumed or repeated run in the same process (tests,
    # notebooks) reuses the scene bank and, through ``_trainer``, the compiled programs.
    from octovox_jax.env.env import OctovoxEnv
    from octovox_jax.env.wrappers import wrap_for_training

    return wrap_for_training(OctovoxEnv(config))


def default_make_env(args: TrainArgs) -> tuple[Env, bool]:
    """The batched, auto-resetting env of ``args.agent`` and whether the agent uses curiosity.

    Raises:
        UsageError: as ``prepare_env``, and for agents trained with another algorithm than PPO.
    """
    env, use_icm, trainer = prepare_env(args)
    if trainer != "ppo":
        raise UsageError(f"agent {args.agent!r} is trained with {trainer}; this is PPO")
    return env, use_icm


def algorithm_of(args: TrainArgs) -> str:
    """The agent's trainer ("ppo", or "sac" for ``-sac`` agents) from its name alone."""
    if args.agent.startswith(TOY_AGENT):
        return "sac" if args.agent == f"{TOY_AGENT}-sac" else "ppo"
    from octovox_jax.env.agents import parse_agent

    try:
        return parse_agent(args.agent).trainer
    except ValueError:
        return "ppo"  # the name's own error comes from prepare_env


def num_devices_for(args: TrainArgs, algorithm: str) -> int:
    """``--devices``, or by default every local device for PPO and one for SAC."""
    return args.devices or (1 if algorithm == "sac" else len(jax.devices()))


def precheck(args: TrainArgs) -> None:
    """The checks that need neither the env nor a compile: numbers, run directories, checkpoint.

    Raises:
        UsageError, FileExistsError, CheckpointError: see ``run_training``.
    """
    algorithm = algorithm_of(args)
    validate_args(args, num_devices_for(args, algorithm))
    env_overrides(args)
    if algorithm == "sac" and args.devices > 1:
        raise UsageError(f"SAC trains on one device: pass --devices 1 (not {args.devices})")
    build_config(args, algorithm=algorithm)  # the trainer's own checks (minibatch | buffer, ...)
    if args.devices > len(jax.devices()):
        raise UsageError(f"--devices {args.devices}: only {len(jax.devices())} available")
    if not args.resume:
        check_fresh_run_dirs(args)
    elif not all(list_checkpoints(d) for d in run_dirs_for(args)) and not _starts_over(args):
        missing = next(d for d in run_dirs_for(args) if not list_checkpoints(d))
        raise CheckpointError(f"--resume: no checkpoint under {missing / 'checkpoints'}")
    check_writable(run_dir_for(args))


def main(
    argv: Sequence[str] | None = None,
    make_env: Callable[[TrainArgs], tuple[Env, bool]] | None = None,
    log: Callable[[str], None] = print,
) -> int:
    """Parse arguments, check them, build the env and train. Returns the exit status.

    Args:
        argv: the arguments (default ``sys.argv[1:]``).
        make_env: builds ``(env, use_icm)`` from the arguments (default: ``prepare_env``).
        log: where the progress lines go (errors go to stderr).

    Returns:
        0: done (or stopped by ``--stop-after-updates``); 2: a bad command line, run directory
        or checkpoint (one line on stderr); 130: interrupted by Ctrl-C after a checkpoint.
    """
    init_distributed()
    args = parse_args(argv)
    try:
        with AbortOnSignal():
            if args.resume:
                args = resume_args(args, sys.argv[1:] if argv is None else argv, log)
            precheck(args)
            log(f"building env: {args.agent} on {args.scene}, {args.num_envs} envs...")
            if make_env is None:
                env, use_icm, algorithm = prepare_env(args)
            else:
                (env, use_icm), algorithm = make_env(args), "ppo"
        if algorithm == "sac" and use_icm:
            log(f"note: {args.agent} has a curiosity (ICM) signal; the SAC trainer has none, so "
                f"it trains on the env's rewards alone")  # fmt: skip
            use_icm = False
        with StopFlag() as stop:
            result = run_training(args, env, use_icm, log=log, stop=stop, algorithm=algorithm)
    except (CheckpointError, FileExistsError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except RunWriteError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_WRITE_ERROR
    except OSError as e:
        print(f"error: {e.strerror or e}{f' ({e.filename})' if e.filename else ''}",
              file=sys.stderr)  # fmt: skip
        return EXIT_WRITE_ERROR
    except KeyboardInterrupt:
        print("aborted (no checkpoint written by this invocation)", file=sys.stderr)
        return EXIT_INTERRUPTED
    log(
        f"done: {result.updates} updates in {run_dir_for(args)} (compile {result.compile_s:.1f} "
        f"s, training {result.train_s:.1f} s, {result.steps_per_s:,.0f} steps/s, peak RSS "
        f"{peak_rss_gb():.2f} GB)"
    )
    if not result.interrupted:
        return 0
    return EXIT_TERMINATED if result.signum == signal.SIGTERM else EXIT_INTERRUPTED


def exit_process(code: int) -> None:
    """Leave the process with ``code``; after an interrupt without waiting for the abandoned
    chunk (the runtime would otherwise finish it before the interpreter exits)."""
    sys.stdout.flush()
    sys.stderr.flush()
    if code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    exit_process(main())
