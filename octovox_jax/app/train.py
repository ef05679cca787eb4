"""``train.py``: arguments -> checks -> env -> trainer -> host loop, and the exit status.

``main`` checks everything that needs neither the env nor a compile (``precheck``) before it
builds anything; a bad input is one ``error: ...`` line and exit status 2. ``run_training`` is the
same run from Python, given an env.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from octovox_jax.app import compile_cache
from octovox_jax.app.args import (
    EXIT_USAGE,
    TOY_AGENT,
    TrainArgs,
    UsageError,
    env_overrides,
    parse_args,
    validate_args,
)
from octovox_jax.app.loop import (
    AbortOnSignal,
    Cadence,
    HostLoop,
    RunFiles,
    RunWriteError,
    StopFlag,
    Timing,
    chunk_size,
    host_value,
    peak_rss_gb,
)
from octovox_jax.app.rundir import (
    check_free_space,
    check_run_dirs,
    check_writable,
    describe,
    find_resume_checkpoints,
    resume_args,
    run_dir_for,
    run_dirs_for,
    seeds_of,
)
from octovox_jax.rl import ppo
from octovox_jax.rl.checkpoint import (
    CheckpointError,
    load_checkpoint,
    read_metadata,
    state_nbytes,
)
from octovox_jax.rl.icm import ICMConfig
from octovox_jax.rl.networks import NetworkConfig
from octovox_jax.rl.parallel import init_distributed, make_data_mesh
from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer, RunnerState
from octovox_jax.rl.sac import SACConfig, SACHParams, SACTrainer

EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's convention
EXIT_TERMINATED = 143  # 128 + SIGTERM (a scheduler's pre-emption), after the same checkpoint
EXIT_WRITE_ERROR = 1  # a write failed during training (disk full, ...); what was kept is said
TRAINERS = ("ppo", "sac")  # the algorithms this command line trains (env.agents.TRAINERS)

if TYPE_CHECKING:
    from brax.envs.base import Env


# ----------------------------------------------------------------------------- the agent


def algorithm_of(args: TrainArgs) -> str:
    """The agent's trainer ("ppo", or "sac" for ``-sac`` agents) from its name alone."""
    if args.agent.startswith(TOY_AGENT):
        return "sac" if args.agent == f"{TOY_AGENT}-sac" else "ppo"
    from octovox_jax.env.agents import parse_agent

    try:
        return parse_agent(args.agent).trainer
    except ValueError:
        return "ppo"  # the name's own error comes from prepare_env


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


# ------------------------------------------------------------------------ config and checks


def num_devices_for(args: TrainArgs, algorithm: str) -> int:
    """``--devices``, or by default every local device for PPO and one for SAC."""
    return args.devices or (1 if algorithm == "sac" else len(jax.devices()))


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
    network = NetworkConfig(
        args.hidden_units,
        args.num_layers,
        args.vis_encode_type,
        conv_impl=args.conv_impl,
        fuse_bodies=args.fuse_bodies,
    )
    if algorithm == "sac":
        if args.icm:
            raise UsageError("--icm: the SAC trainer has no curiosity signal (PPO has)")
        if args.preset != "thesis":
            raise UsageError(
                f"--preset {args.preset}: PPO's settings (SAC agents train with --preset thesis)"
            )
        if args.fuse_bodies:
            raise UsageError("--fuse-bodies: PPO's actor and critic only (SAC's networks differ)")
        cfg = SACConfig(
            num_envs=args.num_envs,
            rollout_length=args.rollout_length,
            buffer_size=args.sac_buffer_size,
            batch_size=args.sac_batch_size,
            steps_per_update=args.steps_per_update,
            buffer_init_steps=args.buffer_init_steps,
            total_steps=args.total_steps,
            schedule=args.schedule or "constant",
            network=network,
            image_dtype=args.image_dtype,
        )
        hp = SACHParams(
            learning_rate=args.learning_rate,
            gamma=args.gamma,
            tau=args.tau,
            init_entcoef=args.init_entcoef,
            extrinsic_strength=args.extrinsic_strength,
        )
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
        icm=ICMConfig(encoding_size=args.icm_encoding_size, fuse_encodings=args.fuse_bodies),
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


def precheck(args: TrainArgs, algorithm: str) -> None:
    """Every check that needs neither the env nor a compile, once: the numbers, the trainer's
    config, the devices, the run directories and that ``--out`` can be written.

    Raises:
        UsageError, FileExistsError, CheckpointError: with a one-line message.
    """
    validate_args(args, num_devices_for(args, algorithm))
    env_overrides(args)
    if algorithm == "sac" and args.devices > 1:
        raise UsageError(f"SAC trains on one device: pass --devices 1 (not {args.devices})")
    build_config(args, algorithm=algorithm)  # the config's own checks (minibatch | buffer, ...)
    if args.devices > len(jax.devices()):
        raise UsageError(f"--devices {args.devices}: only {len(jax.devices())} available")
    check_run_dirs(args)
    check_writable(run_dir_for(args))


# ----------------------------------------------------------------------- trainer and state


@functools.lru_cache(maxsize=4)
def _trainer(env: Env, cfg: PPOConfig | SACConfig, num_devices: int) -> PPOTrainer | SACTrainer:
    # Cached so that a resumed run in the same process reuses the compiled programs.
    if isinstance(cfg, SACConfig):
        return SACTrainer(env, cfg)  # one device (``precheck``)
    mesh = make_data_mesh(num_devices) if num_devices > 1 else None
    return PPOTrainer(env, cfg, mesh)


def _placement(trainer: PPOTrainer, shapes: RunnerState, seeds: bool) -> RunnerState:
    """``shapes`` with the shardings a fresh ``init`` would give (for restoring onto a mesh)."""
    if trainer.mesh is None:
        return shapes
    spec = trainer._runner_spec(seeds)

    def place(sub_spec, sub):
        return jax.tree_util.tree_map(
            lambda s: jax.ShapeDtypeStruct(
                s.shape, s.dtype, sharding=NamedSharding(trainer.mesh, sub_spec)
            ),
            sub,
        )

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


def _start_state(
    trainer,
    args: TrainArgs,
    paths: list[Path] | None,
    description: dict,
    log: Callable[[str], None],
) -> RunnerState:
    """The runner state to train from: restored from ``paths`` on resume, else a fresh init
    (leaves lead with a seed axis when ``--num-seeds`` > 1)."""
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds_of(args)])
    if args.resume and paths:
        runner = _restore(trainer, paths, keys)
        saved_hp = read_metadata(paths[0]).get("metadata", {}).get("hparams", {})
        changed = [
            f"{k} {float(saved_hp[k]):g} -> {v:g}"
            for k, v in description["hparams"].items()
            if k in saved_hp and float(saved_hp[k]) != v
        ]
        log(
            f"resumed {run_dir_for(args)} at update {int(host_value(runner.update_step).max())}"
            + (f" (hyperparameters changed: {', '.join(changed)})" if changed else "")
        )
        return runner
    if args.resume:
        log(f"{run_dir_for(args)} has no checkpoint yet: starting it over from update 0")
    runner = trainer.seeds_init_fn(keys) if args.num_seeds > 1 else trainer.init_fn(keys[0])
    jax.block_until_ready(runner)
    return runner


# --------------------------------------------------------------------------------- training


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


def _summary(args: TrainArgs, algorithm: str, cfg, trainer) -> str:
    """The console line that says what this run trains."""
    if algorithm == "sac":
        learning = (
            f"{cfg.gradient_steps} gradient steps of {cfg.batch_size} per update, replay buffer "
            f"{cfg.capacity} x {cfg.num_envs}"
        )
    else:
        learning = f"{cfg.num_minibatches} minibatches x {cfg.num_epochs} epochs"
    return (
        f"{args.agent} on {args.scene} ({algorithm.upper()}): {cfg.num_envs} envs x "
        f"{cfg.rollout_length} steps = {cfg.samples_per_update} samples/update, {learning}, "
        f"{cfg.num_updates} updates"
        + (f", {args.num_seeds} seeds" if args.num_seeds > 1 else "")
        + f", {trainer.num_devices} device(s); run dir {run_dir_for(args)}"
    )


def _train_checked(
    args: TrainArgs,
    env: Env,
    use_icm: bool,
    log: Callable[[str], None],
    stop: StopFlag | threading.Event,
    algorithm: str,
) -> TrainResult:
    """``run_training`` after ``precheck``: build, restore or init, open the files, loop."""
    num_devices = num_devices_for(args, algorithm)
    cfg, hp = build_config(args, use_icm, algorithm)
    description = describe(algorithm, cfg, hp)
    dirs = run_dirs_for(args)
    paths = find_resume_checkpoints(args, description, notice=log) if args.resume else None

    trainer = _trainer(env, cfg, num_devices)
    if jax.process_index() == 0:
        shapes = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
        check_free_space(dirs, state_nbytes(shapes), cfg.num_updates)
    hp = hp.as_arrays()
    timing = Timing()
    t0 = time.perf_counter()
    runner = _start_state(trainer, args, paths, description, log)
    timing.init_s = time.perf_counter() - t0
    done = int(host_value(runner.update_step).max())
    end = cfg.num_updates
    if args.stop_after_updates is not None:
        end = min(end, done + args.stop_after_updates)

    files = RunFiles(
        run_dir_for(args), dirs, seeds_of(args), cfg, description, args.keep_checkpoints, timing
    )
    files.open(args, env, done, log)
    log(_summary(args, algorithm, cfg, trainer))
    n = chunk_size(end - done, args.chunk_updates) if end > done else 1
    chunk = trainer.seeds_chunk_fn(n) if args.num_seeds > 1 else trainer.chunk_fn(n)
    cadence = Cadence(end, n, args.checkpoint_every, args.checkpoint_minutes)
    loop = HostLoop(chunk, files, cadence, stop, log, in_flight=args.chunks_in_flight or None)
    runner, updates = loop.run(runner, hp, done)
    return TrainResult(
        runner=runner,
        updates=updates,
        interrupted=loop.interrupted,
        compile_s=timing.compile_s,
        train_s=timing.train_s,
        steps_per_s=loop.rate,
        run_dirs=dirs,
        signum=getattr(stop, "signum", None),
    )


def run_training(
    args: TrainArgs,
    env: Env,
    use_icm: bool = False,
    log: Callable[[str], None] = print,
    stop: StopFlag | threading.Event | None = None,
    algorithm: str = "ppo",
) -> TrainResult:
    """Train (or resume) a run of ``args`` on ``env``, as ``train.py`` does.

    Args:
        args: the arguments.
        env: the batched, auto-resetting env.
        use_icm: the agent's curiosity setting.
        log: where progress lines go.
        stop: set it (SIGINT does, under ``main``) to checkpoint the last completed update and
            return early.
        algorithm: "ppo" or "sac".

    Raises:
        UsageError: bad numbers, an unwritable ``--out`` or too little free space.
        CheckpointError: ``--resume`` without a usable checkpoint, or one of another config.
        FileExistsError: the run directory already holds a run and ``--resume`` is not set.
        RunWriteError: a write failed during training (what was kept is named).
    """
    precheck(args, algorithm)
    return _train_checked(args, env, use_icm, log, stop or threading.Event(), algorithm)


# ---------------------------------------------------------------------------- the process


def main(argv: Sequence[str] | None = None, log: Callable[[str], None] = print) -> int:
    """Parse arguments, check them, build the env and train. Returns the exit status.

    Args:
        argv: the arguments (default ``sys.argv[1:]``).
        log: where the progress lines go (errors go to stderr).

    Returns:
        0: done (or stopped by ``--stop-after-updates``); 2: a bad command line, run directory
        or checkpoint (one line on stderr); 1: a write failed; 130 (SIGINT) or 143 (SIGTERM):
        interrupted after a checkpoint.
    """
    init_distributed()
    args = parse_args(argv)
    compile_cache.enable()
    try:
        with AbortOnSignal():
            if args.resume:
                args = resume_args(args, sys.argv[1:] if argv is None else argv, log)
            precheck(args, algorithm_of(args))
            log(f"building env: {args.agent} on {args.scene}, {args.num_envs} envs...")
            env, use_icm, algorithm = prepare_env(args)
        if algorithm == "sac" and use_icm:
            log(
                f"note: {args.agent} has a curiosity (ICM) signal; the SAC trainer has none, so "
                f"it trains on the env's rewards alone"
            )
            use_icm = False
        with StopFlag() as stop:
            result = _train_checked(args, env, use_icm, log, stop, algorithm)
    except (CheckpointError, FileExistsError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except RunWriteError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_WRITE_ERROR
    except OSError as e:
        print(
            f"error: {e.strerror or e}{f' ({e.filename})' if e.filename else ''}", file=sys.stderr
        )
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
