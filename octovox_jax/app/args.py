"""The command lines' typed arguments: ``TrainArgs`` (``train.py``) and ``EvalArgs``
(``eval.py``), their parsers and the checks of the training flags.

Each dataclass field is one ``--flag``; its metadata holds the ``--help`` text and any
``argparse`` extras (``choices``, ``action``, ``nargs``, ``metavar``). Importing this module
imports no jax, so ``eval.py --help`` and its argument errors are instant. A bad command line is one
``error: ...`` line and exit status 2.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import math
import typing
from collections.abc import Sequence

TOY_AGENT = "toy-pointmass"
MAX_NUM_ENVS = 1_000_000  # more is a typo, not a run (32768 envs already fill an 80 GB GPU)
MAX_NUM_SEEDS = 1024
REWARD_PROFILES = ("thesis", "unity")  # env.config.REWARD_PROFILES (checked by the env as well)
DEFAULT_REWARD_PROFILE = "unity"  # env.config.DEFAULT_REWARD_PROFILE
EXIT_USAGE = 2
# Named settings of ``train.py --preset``: each fills in the flags not given on the command line.
# "thesis" is ML-Agents' settings of the thesis (the defaults of the fields below). "throughput"
# is the fastest setup measured on one H100 (benchmarks/README.md: 1.87x the thesis' settings for
# explorer-entropy-8); its minibatch of 4096 takes a quarter of the thesis' gradient steps per env
# step, so it is another training, not the thesis' one, and it learns worse (3 seeds: 1.14 objects
# an episode against 3.85, docs/ml-agents.md).
PRESETS: dict[str, dict[str, object]] = {
    "thesis": {},
    "throughput": {
        "num_envs": 8192,
        "rollout_length": 16,
        "minibatch_size": 4096,
        "conv_impl": "matmul",
        "fuse_bodies": True,
    },
}


def preset_flags(name: str) -> str:
    """The ``train.py`` flags that ``--preset NAME`` stands for, e.g. ``--num-envs 8192 ...``."""
    return " ".join(
        f"--{k.replace('_', '-')}" + ("" if v is True else f" {v}")
        for k, v in PRESETS[name].items()
    )


# What to train first when there is no run to evaluate: the CPU try-out (four updates, minutes).
TRY_OUT = "python train.py --total-steps 524288 --out runs/try-out"


class UsageError(ValueError):
    """A bad command line (one line, printed as ``error: ...``, exit status 2)."""


def _arg(default, help: str, **kw):
    return dataclasses.field(default=default, metadata={"help": help, **kw})


# The trainers' choices, read when a parser is built: importing this module (as ``eval.py`` does)
# must not import jax.
def _schedules() -> tuple[str, ...]:
    from octovox_jax.rl.ppo import SCHEDULES

    return SCHEDULES


def _encoder_types() -> tuple[str, ...]:
    from octovox_jax.rl.networks import ENCODER_TYPES

    return ENCODER_TYPES


def _conv_impls() -> tuple[str, ...]:
    from octovox_jax.rl.networks import CONV_IMPLS

    return CONV_IMPLS


def _image_dtypes() -> tuple[str, ...]:
    from octovox_jax.rl.storage import IMAGE_DTYPES

    return IMAGE_DTYPES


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
        "reward constants: the Unity code's, paid per physics step as Unity did (default), or "
        "the thesis text's, paid per decision",
        choices=REWARD_PROFILES,
    )
    env_override: list[str] | None = _arg(
        None,
        "env config override KEY=VALUE (true/false, a JSON or Python literal, else a string), "
        "repeatable, e.g. num_layouts=64 or respawn=false",
        action="append",
    )
    preset: str = _arg(
        "thesis",
        "named settings for the flags not given: thesis (ML-Agents' settings of the thesis) or "
        f"throughput ({preset_flags('throughput')}: 1.87x on one H100, a quarter of the "
        "gradient steps per env step)",
        choices=lambda: tuple(PRESETS),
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
        None,
        "decay of lr, beta and epsilon (default: PPO linear, SAC constant)",
        choices=_schedules,
    )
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
    vis_encode_type: str = _arg("simple", "grid encoder", choices=_encoder_types)
    conv_impl: str = _arg(
        "auto",
        "the encoders' convolutions: XLA's (lax), patches @ kernel (matmul), or auto (matmul on "
        "the CPU, lax elsewhere); the same function and parameters either way",
        choices=_conv_impls,
    )
    fuse_bodies: bool = _arg(
        False,
        "PPO: run the actor's and the critic's bodies as one vmapped program over their stacked "
        "parameters, and the ICM's s and s' as one batch (the same function and parameters)",
    )
    image_dtype: str = _arg(
        "uint8", "rollout-buffer dtype of the grid observation (rl.storage)", choices=_image_dtypes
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
    chunks_in_flight: int = _arg(0, "compiled chunks queued at once (0: the default, 2)")
    checkpoint_every: int = _arg(50, "checkpoint every this many updates (and at the end)")
    checkpoint_minutes: float = _arg(10.0, "... or when this many minutes passed since the last")
    keep_checkpoints: int = _arg(5, "checkpoints kept (ML-Agents keep_checkpoints)")
    devices: int = _arg(0, "data-parallel devices (0: all local devices)")
    tensorboard: bool = _arg(True, "also write TensorBoard scalars")


# The epilog of ``train.py --help``: how the flags map onto ML-Agents' trainer settings.
MLAGENTS_MAPPING = """\
ML-Agents -> octovox_jax mapping
--------------------------------
ML-Agents cuts each agent's experience into chunks of at most time_horizon (64) steps, computes
GAE per chunk, and once buffer_size (10240) experiences are in, runs num_epoch (3) passes of
minibatches of batch_size (1024). Here B = --num-envs envs step in lockstep and one update
collects a [T, B] rollout:

- --rollout-length T = time_horizon: each column of the rollout is one ML-Agents trajectory
  chunk, so GAE sees the thesis' horizon (lambda 0.95, gamma 0.99);
- --minibatch-size = batch_size, --num-epochs = num_epoch: the gradient steps per collected sample
  (3 / 1024) are the thesis' ones;
- the update buffer holds T x B samples: ML-Agents' 10240 at B = 160, more with more envs (131072
  at B = 2048) rather than a shorter GAE horizon. --buffer-size 10240 keeps ML-Agents' buffer
  instead (T = buffer_size / num_envs, a shorter horizon);
- --learning-rate, --beta and --epsilon decay linearly (ML-Agents' DecayedValue) over
  --total-steps env steps summed over envs (ML-Agents' max_steps);
- --extrinsic-strength is reward_signals.extrinsic.strength; --icm-strength that of curiosity."""


@dataclasses.dataclass
class EvalArgs:
    """Arguments of ``eval.py`` (each field is a ``--flag``; its help is the text below)."""

    darpa: str | None = _arg(
        None,
        "DARPA test; without it, the in-depth metrics on the run's own scene",
        choices=("obj-goal", "env-goal"),
    )
    checkpoint: list[str] | None = _arg(
        None,
        "training run directories (several: one comparison table)",
        nargs="+",
        metavar="RUN_DIR",
    )
    agent: list[str] | None = _arg(
        None, "baselines that need no checkpoint", nargs="+", choices=("random", "scripted")
    )
    setup_agent: str | None = _arg(
        None,
        "agent config (observations, rewards) the baselines run under "
        "(default: explorer-entropy-8 for scripted, random for random)",
    )
    scene: str | None = _arg(
        None, "scene of an in-depth evaluation (default: the run's; island-large)"
    )
    episodes: int = _arg(16, "episodes per evaluation")
    max_steps: int | None = _arg(
        None, "decisions per episode (default: 8000 for DARPA tests, else 1000)"
    )
    seed: int = _arg(0, "evaluation seed")
    num_layouts: int | None = _arg(None, "scene-bank layouts (default: the scene's, 256)")
    bank_seed: int = _arg(0, "scene-bank seed")
    chunk: int = _arg(500, "decisions per compiled scan call")
    env_override: list[str] = _arg(
        (),
        "extra env override (an EnvConfig or EpisodeConfig field), repeatable, "
        "e.g. object_scanned_threshold=0.9",
        action="append",
        metavar="KEY=VALUE",
    )
    deterministic: bool = _arg(
        False,
        "trained policies act with their mean (default: sampled, as ML-Agents)",
        action="store_true",
    )
    runs_dir: str = _arg("runs", "where training runs live")
    out: str | None = _arg(
        None,
        "output folder (default: RUN_DIR/eval/<test>, or runs/baselines/...; a numbered "
        "<test>-N when that already holds an evaluation)",
    )
    force: bool = _arg(False, "write into an --out that holds an evaluation", action="store_true")
    no_plots: bool = _arg(False, "skip the PNG plots", action="store_true")
    video: bool = _arg(
        False,
        "also write a GIF of episode 0: MuJoCo's 3-D view (needs EGL or OSMesa), else a "
        "top-down map",
        action="store_true",
    )
    video_seconds: float = _arg(60.0, "simulated seconds of the video")
    quiet: bool = _arg(False, "no progress display", action="store_true")


class _Parser(argparse.ArgumentParser):
    """``argparse`` with a one-line error (``error: ...``, exit status 2) like every other check."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(EXIT_USAGE, f"error: {message} (see {self.prog} --help)\n")


def _add_fields(parser: argparse.ArgumentParser, cls: type) -> None:
    """One ``--flag`` per field of the dataclass ``cls``; a non-``None`` default of a valued flag
    is appended to its help."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        kind = hints[f.name]
        meta = dict(f.metadata)
        help_text = meta.pop("help")
        if callable(meta.get("choices")):
            meta["choices"] = meta["choices"]()
        if "action" in meta:  # store_true, append: argparse supplies the type
            default = list(f.default) if isinstance(f.default, tuple) else f.default
            parser.add_argument(flag, default=default, help=help_text, **meta)
            continue
        if kind is bool or kind == (bool | None):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default, help=help_text
            )
            continue
        base = next((t for t in typing.get_args(kind) if t is not type(None)), kind)
        if typing.get_origin(base) is list:  # nargs: the element type
            base = typing.get_args(base)[0]
        if f.default is not None:
            help_text = f"{help_text} (default: {f.default})"
        parser.add_argument(flag, type=base, default=f.default, help=help_text, **meta)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``train.py``, from ``TrainArgs``; the epilog is the ML-Agents mapping."""
    parser = _Parser(
        prog="train.py",
        description=(
            "Train an octovox agent with PPO (or SAC for -sac agents), ML-Agents' settings, all "
            "under jit. Checks run before anything compiles; Ctrl-C writes a checkpoint."
        ),
        epilog=MLAGENTS_MAPPING,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_fields(parser, TrainArgs)
    return parser


def parse_args(argv: Sequence[str] | None = None) -> TrainArgs:
    """``train.py``'s arguments; ``--preset`` fills in the flags the command line does not give."""
    parsed = vars(build_parser().parse_args(argv))
    given = given_args(argv)
    return preset_args(parsed.pop("preset"), **{k: v for k, v in parsed.items() if k in given})


def preset_args(preset: str = "thesis", **fields) -> TrainArgs:
    """``TrainArgs`` of a named preset, ``fields`` overriding its settings (the Python form of
    ``train.py --preset NAME --flag value ...``).

    Raises:
        UsageError: an unknown preset (naming the valid ones).
    """
    if preset not in PRESETS:
        raise UsageError(f"preset {preset!r}: expected one of {', '.join(PRESETS)}")
    return TrainArgs(**{**PRESETS[preset], **fields, "preset": preset})


def check_preset(args: TrainArgs) -> None:
    """Refuse ``TrainArgs(preset=NAME)`` built without the preset's settings (built directly
    instead of by ``preset_args`` or ``parse_args``): none of them applied would train the
    defaults under the preset's name.

    Raises:
        UsageError: an unknown preset, or one whose settings are all at their field defaults.
    """
    if args.preset not in PRESETS:
        raise UsageError(f"--preset {args.preset!r}: expected one of {', '.join(PRESETS)}")
    settings = PRESETS[args.preset]
    defaults = {f.name: f.default for f in dataclasses.fields(TrainArgs)}
    if settings and all(getattr(args, k) == defaults[k] != v for k, v in settings.items()):
        raise UsageError(
            f"--preset {args.preset}: none of its settings is applied (all overridden, or the "
            f"arguments were built without them: use preset_args({args.preset!r}, ...))"
        )


def given_args(argv: Sequence[str] | None = None) -> dict:
    """The ``train.py`` arguments given on the command line (not their defaults), parsed."""
    parser = build_parser()
    for action in parser._actions:
        if action.dest != "help":
            action.default = argparse.SUPPRESS
    return vars(parser.parse_args(argv))


def build_eval_parser() -> argparse.ArgumentParser:
    """The parser of ``eval.py``, from ``EvalArgs``."""
    parser = _Parser(
        prog="eval.py",
        description="Evaluate octovox runs (DARPA tests of thesis §3.8.1, in-depth metrics).",
    )
    _add_fields(parser, EvalArgs)
    return parser


def parse_eval_args(argv: Sequence[str] | None = None) -> EvalArgs:
    return EvalArgs(**vars(build_eval_parser().parse_args(argv)))


def env_overrides(args: TrainArgs) -> dict:
    """``--env-override KEY=VALUE`` pairs (``override_value``) plus the reward profile.

    Raises:
        UsageError: a malformed pair, or a ``reward_profile`` override that contradicts
            ``--reward-profile``.
    """
    out = {}
    for item in args.env_override or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--env-override expects KEY=VALUE, got {item!r}")
        out[key] = override_value(value)
    given = args.reward_profile
    if given is not None and out.get("reward_profile", given) != given:
        raise UsageError(
            f"--env-override reward_profile={out['reward_profile']} contradicts "
            f"--reward-profile {given}; give one of them"
        )
    out.setdefault("reward_profile", given or DEFAULT_REWARD_PROFILE)
    return out


def validate_eval_args(args: EvalArgs) -> None:
    """The ``eval.py`` numbers that argparse cannot check.

    Raises:
        UsageError: with a one-line message.
    """
    if args.episodes < 1:
        raise UsageError("--episodes must be >= 1")


def eval_override(text: str) -> tuple[str, object]:
    """An ``eval.py --env-override``: ``KEY=VALUE`` (``override_value``).

    Raises:
        UsageError: not ``KEY=VALUE``.
    """
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise UsageError(f"--env-override {text!r}: expected KEY=VALUE")
    return key.strip(), override_value(value)


def override_value(text: str) -> object:
    """The value of an ``--env-override KEY=VALUE`` (``train.py`` and ``eval.py`` alike): ``true``
    and ``false`` in any case are the booleans, then a JSON or Python literal (``null``, ``None``,
    ``0.9``, ``[1, 2]``), else the text itself as a string."""
    value = text.strip()
    if value.lower() in ("true", "false"):
        return value.lower() == "true"
    try:
        return json.loads(value)
    except json.JSONDecodeError:
        pass
    try:
        return ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return value


def validate_args(args: TrainArgs, num_devices: int) -> None:
    """The range of every number on the ``train.py`` command line, each named by its flag.

    Relations between the numbers that the trainer's config states as its own invariants (a
    minibatch that divides the update buffer) are the config's to check; ``train.precheck`` builds
    it before anything else.

    Args:
        args: parsed arguments.
        num_devices: devices the envs are split over.

    Raises:
        UsageError: with a one-line message naming the valid range.
    """

    def need(ok: bool, message: str) -> None:
        if not ok:
            raise UsageError(message)

    check_preset(args)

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
    for name in (
        "rollout_length",
        "minibatch_size",
        "num_epochs",
        "hidden_units",
        "num_layers",
        "chunk_updates",
        "checkpoint_every",
        "keep_checkpoints",
    ):
        value = getattr(args, name)
        need(value >= 1, f"--{name.replace('_', '-')} must be >= 1, got {value}")
    need(
        0 <= args.chunks_in_flight <= 8,
        f"--chunks-in-flight must be in [0, 8] (0: the default), got {args.chunks_in_flight}",
    )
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
    for name, lo, hi in (
        ("learning_rate", 0.0, 1.0),
        ("epsilon", 0.0, 1.0),
        ("icm_strength", 0.0, math.inf),
    ):
        value = getattr(args, name)
        need(lo < value <= hi, f"--{name.replace('_', '-')} must be in ({lo}, {hi}], got {value}")
    for name in ("lambd", "gamma"):
        value = getattr(args, name)
        need(0.0 <= value <= 1.0, f"--{name} must be in [0, 1], got {value}")
    need(args.beta >= 0, f"--beta must be >= 0, got {args.beta}")
    need(args.extrinsic_strength >= 0, "--extrinsic-strength must be >= 0")
    need(args.max_grad_norm > 0, f"--max-grad-norm must be > 0, got {args.max_grad_norm}")
    need(
        args.sac_buffer_size >= 1 and args.sac_batch_size >= 1,
        "--sac-buffer-size and --sac-batch-size must be >= 1",
    )
    need(args.steps_per_update > 0, f"--steps-per-update must be > 0, got {args.steps_per_update}")
    need(0 < args.tau <= 1, f"--tau must be in (0, 1], got {args.tau}")
    need(args.init_entcoef > 0, f"--init-entcoef must be > 0, got {args.init_entcoef}")
    need(args.buffer_init_steps >= 0, "--buffer-init-steps must be >= 0")
