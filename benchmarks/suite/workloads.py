"""The measured workloads: env stepping, each subsystem alone, the physics ceiling, PPO, Brax PPO.

Units. One env step is one decision (0.1 s simulated, 5 physics substeps); rates are env
steps (decisions) per second summed over the batch, as ML-Agents and Brax count them. Training
rates count the env steps that went into the update (T x B samples) per second of the whole
rollout-GAE-update cycle.

What runs:
* ``env_steps``: the batched, auto-resetting training env (``wrap_for_training``) stepped under
  uniform random actions in [-1, 1]^4 by a compiled ``fori_loop`` whose trip count is an argument,
  so one compilation serves every call length; the state is donated from call to call. Episodes
  end and auto-reset inside the loop as they do in training.
* ``physics_ceiling``: MJX stepping the bare drone (ground and wall contacts, no occupancy checks)
  of the same env, ``bench_physics.bench_case`` with no bank: what the env could reach if
  perception, maps and rewards were free.
* ``subsystems``: each part of one decision alone, vmapped over the same envs and called exactly as
  the env calls it (``env.py``): MJX physics with the occupancy collisions
  (``bench_physics.bench_case`` with the bank), the grid-sensor ray fan, the scanner, the octree's
  26 rays + update + observation + linger, and the detector + temporal buffer.
* ``ppo_ours``: ``octovox_jax.rl.ppo.PPOTrainer`` with the trainer's own defaults, the thesis
  settings ``train.py`` trains with, one compiled update per timed call.
* ``ppo_brax``: Brax's own trainer, ``brax.training.agents.ppo.train``, training the same unbatched
  env (Brax wraps it with ``envs.training.wrap``) with the same env count, rollout length,
  minibatch size, epochs and hidden layers, its rate read from Brax's own ``training/sps``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import octovox_jax._mjx_import  # noqa: F401  (before Brax: drops MJX's notice that Warp is absent)

# isort: split
from brax.envs.base import Env

from octovox_jax.rl import acting

_BENCH_DIR = str(Path(__file__).resolve().parents[1])
if _BENCH_DIR not in sys.path:  # the other engineers' bench_*.py scripts live beside the suite
    sys.path.insert(0, _BENCH_DIR)

import bench_physics  # noqa: E402

from suite.timing import (  # noqa: E402
    Measurement,
    calls_for,
    compile_program,
    compiled_memory,
    memory_snapshot,
    time_calls,
    tree_mib,
)


@dataclasses.dataclass(frozen=True)
class Budget:
    """How long and how often to time.

    Attributes:
        repeats: timed calls per measurement (the median and spread are over these).
        target_s: seconds one timed call should last; short workloads repeat their unit of work
            inside the call (more env steps, more back-to-back calls) to reach it.
        max_units: cap on the units (env steps, calls) packed into one timed call.
    """

    repeats: int = 5
    target_s: float = 1.0
    max_units: int = 256


# ---------------------------------------------------------------------------- env steps


def batched_reset(reset: Callable, keys: jax.Array, chunk: int) -> Any:
    """``reset(keys)`` for a batch of keys, computed ``chunk`` envs at a time.

    A batched reset is a vmap of a per-env pure function, so its chunks concatenated are the same
    state as one batched call; chunking lets every env count reuse one compiled reset (the reset
    is not what is timed).

    Args:
        reset: the batched env's (jitted) ``reset``.
        keys: u32[B, 2] one key per env.
        chunk: envs per call; B is reset in one call when it is not a multiple of ``chunk``.
    """
    n = keys.shape[0]
    if chunk >= n or n % chunk:
        return reset(keys)
    parts = [reset(keys[i : i + chunk]) for i in range(0, n, chunk)]
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *parts)


def _rollout_program(env: Env) -> Callable:
    """``run(state, key, steps) -> (state, key)``: ``steps`` (traced) env steps under uniform
    random actions, each one ``rl.acting.actor_step`` as the trainers and the evaluation take."""
    uniform = acting.policy_fn(acting.UniformPolicy(env.action_size), None)

    def run(state, key, steps):
        def body(_, carry):
            s, k = carry
            k, k_act = jax.random.split(k)
            return acting.actor_step(env, s, uniform, k_act)[0], k

        return jax.lax.fori_loop(0, steps, body, (state, key))

    return run


def env_steps(
    env: Env,
    num_envs: int,
    budget: Budget,
    reset: Callable | None = None,
    chunk: int = 256,
    seed: int = 0,
) -> dict:
    """Env steps/s of a batched, auto-resetting Brax-API env under random actions.

    Args:
        env: batched env (``reset(keys[B])``, ``step(state, action[B, A])``).
        num_envs: B.
        budget: timing budget.
        reset: the jitted ``env.reset`` to share between env counts (built when None).
        chunk: envs per reset call (``batched_reset``).
        seed: PRNG seed of the resets and actions.

    Returns:
        The ``Measurement`` summary plus the reset time (with the reset's compile on its first
        use), the env steps per timed call, the batched state's size and a memory snapshot.
    """
    reset = jax.jit(env.reset) if reset is None else reset
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    t0 = time.perf_counter()
    state = jax.block_until_ready(batched_reset(reset, keys, chunk))
    reset_s = time.perf_counter() - t0
    key = jax.random.PRNGKey(seed + 1)
    one = jnp.asarray(1, jnp.int32)
    compiled, compile_s = compile_program(_rollout_program(env), state, key, one, donate=(0,))
    # Two warm-up steps: the first call of a program pays one-time costs.
    for _ in range(2):
        t0 = time.perf_counter()
        state, key = jax.block_until_ready(compiled(state, key, one))
        step_s = time.perf_counter() - t0
    steps = calls_for(step_s, budget.target_s, budget.max_units)
    n = jnp.asarray(steps, jnp.int32)
    _, wall, cpu = time_calls(lambda c: compiled(c[0], c[1], n), (state, key), budget.repeats, 0)
    m = Measurement(num_envs * steps, wall, cpu, compile_s, compiled_memory(compiled))
    return {
        "num_envs": num_envs,
        "steps_per_call": steps,
        "reset_s": round(reset_s, 3),
        "state_mib": tree_mib(state),
        **m.summary(),
        "memory": memory_snapshot(),
    }


# ---------------------------------------------------------------------------- physics


def _decisions_for(num_envs: int, budget: Budget) -> int:
    """Decisions per timed physics call: about 16k env-decisions, 5 .. 200 per call."""
    return int(min(200, max(5, math.ceil(16384 / num_envs))))


def physics(drone: Any, bank: Any, num_envs: int, budget: Budget) -> dict:
    """Decisions/s of the batched MJX drone (5 substeps each), ``bench_physics.bench_case``.

    Args:
        drone: the env's ``physics.Drone``.
        bank: the scene bank for the occupancy collisions, or None for the bare drone (MJX
            ground and wall contacts only: the physics ceiling).
        num_envs: B.
        budget: timing budget (``repeats``).
    """
    decisions = _decisions_for(num_envs, budget)
    row = bench_physics.bench_case(drone, bank, num_envs, decisions, budget.repeats)
    m = Measurement(num_envs * decisions, row["run_s_all"], [row["cpu_s_median"]], row["compile_s"])
    return {
        "num_envs": num_envs,
        "case": row["case"],
        "steps_per_call": decisions,
        "physics_steps_per_decision": drone.config.substeps,
        **m.summary(),
    }


# ---------------------------------------------------------------------------- subsystems


def _stateless(fn: Callable, args: tuple, units_per_call: int, budget: Budget) -> dict:
    """Time a pure function of fixed arguments; short calls are repeated back to back."""
    compiled, compile_s = compile_program(fn, *args)
    jax.block_until_ready(compiled(*args))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    inner = calls_for(time.perf_counter() - t0, budget.target_s, budget.max_units)

    def call(_):
        out = None
        for _ in range(inner):
            out = compiled(*args)
        return out

    _, wall, cpu = time_calls(call, None, budget.repeats, warmup=0)
    m = Measurement(units_per_call * inner, wall, cpu, compile_s, compiled_memory(compiled))
    return {"calls_per_timing": inner, **m.summary()}


def subsystems(env: Env, num_envs: int, budget: Budget, seed: int = 0) -> list[dict]:
    """Each part of one decision alone, at ``num_envs`` envs, called as ``env.py`` calls it.

    Poses: random free poses of the bank's layouts (``sensors.testing.free_poses``); the scanner
    gets poses 1-3 m beside an object, facing it (``object_view_poses``), so it has voxels to test
    (its cost is set by its static candidate budget either way). The detector reads the ray fan's
    hits at the free poses.

    Args:
        env: an unbatched ``OctovoxEnv`` (its bank, ray accelerator and configs are used).
        num_envs: B.
        budget: timing budget.
        seed: pose and PRNG seed.

    Returns:
        One row per subsystem: name, what it includes, and the ``Measurement`` summary in
        decisions (env-decisions) per second.
    """
    from octovox_jax.maps import linger as linger_lib
    from octovox_jax.maps import octree as octree_lib
    from octovox_jax.semantics import detector as det_lib
    from octovox_jax.semantics import entropy as ent_lib
    from octovox_jax.sensors.grid_sensor import grid_sensor
    from octovox_jax.sensors.raycast import cast_rays
    from octovox_jax.sensors.scanner import scan
    from octovox_jax.sensors.testing import free_poses, object_view_poses

    bank, accel, cfg = env.bank, env.accel, env.config
    info = bank.info
    lay, pos, yaw = (jnp.asarray(x) for x in free_poses(bank, num_envs, seed=seed))
    present = bank.obj_class[lay] >= 0  # bool[B, K]
    scanned = jnp.zeros((num_envs, info.max_objects, info.max_voxels), bool)
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    rows = []

    def add(name: str, includes: str, result: dict) -> None:
        rows.append({"subsystem": name, "includes": includes, "num_envs": num_envs, **result})

    add(
        "physics",
        f"MJX drone, {env.drone.config.substeps} substeps, occupancy collisions",
        physics(env.drone, bank, num_envs, budget),
    )

    def fan(lay, pos, yaw, scanned, active):
        return jax.vmap(
            lambda l_, p, y, s, a: grid_sensor(bank, accel, l_, p, y, s, a, env.grid_cfg)
        )(lay, pos, yaw, scanned, active)

    g = env.grid_cfg
    add(
        "grid_fan",
        f"{g.n_lat} x {g.n_lon} rays to {float(info.sensor_radius):g} m, 4 channels",
        _stateless(fan, (lay, pos, yaw, scanned, present), num_envs, budget),
    )

    s_lay, s_pos, s_yaw = (jnp.asarray(x) for x in object_view_poses(bank, num_envs, seed=seed))
    s_active = bank.obj_class[s_lay] >= 0

    def scanner(lay, pos, yaw, scanned, active, keys):
        return jax.vmap(
            lambda l_, p, y, s, a, k: scan(bank, accel, l_, p, y, s, a, k, env.scanner_cfg)
        )(lay, pos, yaw, scanned, active, keys)

    sc = env.scanner_cfg
    add(
        "scanner",
        f"{sc.variant}, {sc.max_candidates} line-of-sight rays, p = {sc.success_prob}",
        _stateless(scanner, (s_lay, s_pos, s_yaw, scanned, s_active, keys), num_envs, budget),
    )

    ocfg, lcfg, dirs = env.octree_cfg, env.linger_cfg, env.octree_dirs
    octrees = jax.vmap(lambda _: octree_lib.octree_init(ocfg))(jnp.arange(num_envs))
    lingers = jax.vmap(lambda p: linger_lib.linger_init(p, lcfg))(pos)

    def octree(lay, pos, yaw, active, octrees, lingers):
        def one(l_, p, y, a, o, lin):
            hit = cast_rays(bank, accel, l_, p, dirs, ocfg.look_radius, a, cfg.ray)
            o, n_new = octree_lib.octree_update(
                o, p, dirs, hit.dist, hit.code > 0, ocfg.look_radius, ocfg
            )
            lin = linger_lib.linger_update(lin, p, lcfg)
            obs = octree_lib.octree_obs(o, p, y, ocfg)
            return o, lin, n_new, obs, linger_lib.linger_value(lin, lcfg)

        return jax.vmap(one)(lay, pos, yaw, active, octrees, lingers)

    add(
        "octree",
        f"{ocfg.num_rays} rays to {ocfg.look_radius:g} m, update, 17 obs, linger "
        f"(leaf {ocfg.leaf:g} m)",
        _stateless(octree, (lay, pos, yaw, present, octrees, lingers), num_envs, budget),
    )

    reading = jax.jit(fan)(lay, pos, yaw, scanned, present)
    buffers = jax.vmap(lambda _: ent_lib.buffer_init(cfg.entropy))(jnp.arange(num_envs))
    classes = bank.obj_class[lay]

    def detector(obj, dist, classes, keys, buffers):
        def one(o, d, c, k, b):
            dets = det_lib.detect(o, d, env.fan_lon, env.fan_lat, c, k, cfg.detector)
            b = ent_lib.buffer_update(b, dets.label, dets.detected, cfg.entropy)
            e = ent_lib.class_density(b)
            return b, dets.count, e, ent_lib.s_lin(e), ent_lib.shannon_entropy(b)

        return jax.vmap(one)(obj, dist, classes, keys, buffers)

    add(
        "detector",
        f"frustum over the fan, {cfg.entropy.buffer_len}-decision buffer, e, S_LIN, Shannon",
        _stateless(detector, (reading.obj, reading.dist, classes, keys, buffers), num_envs, budget),
    )
    return rows


# ---------------------------------------------------------------------------- training


def ppo_ours(
    env: Env,
    num_envs: int,
    use_icm: bool,
    budget: Budget,
    rollout: int = 64,
    minibatch: int = 1024,
    seed: int = 0,
) -> dict:
    """Training env steps/s of our PPO (thesis settings), one compiled update per timed call.

    Args:
        env: batched, auto-resetting env (``wrap_for_training``).
        num_envs: B.
        use_icm: add the ICM curiosity signal (the agent's own setting).
        budget: timing budget (``repeats``).
        rollout: T, env steps per env per update (ML-Agents time_horizon).
        minibatch: samples per gradient step (ML-Agents batch_size).
        seed: training seed.
    """
    from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer

    # Everything not set here is PPOConfig's default: the thesis' settings (epochs, network,
    # encoder, ICM, optimizer, buffer dtypes) as train.py uses them.
    cfg = PPOConfig(
        num_envs=num_envs,
        rollout_length=rollout,
        minibatch_size=min(minibatch, num_envs * rollout),
        use_icm=use_icm,
    )
    trainer = PPOTrainer(env, cfg)
    hp = PPOHParams()
    t0 = time.perf_counter()
    runner = jax.block_until_ready(trainer.init_fn(jax.random.PRNGKey(seed)))
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = trainer.chunk_fn(1).lower(runner, hp).compile()
    compile_s = time.perf_counter() - t0
    _, wall, cpu = time_calls(lambda r: compiled(r, hp)[0], runner, budget.repeats, warmup=1)
    m = Measurement(cfg.samples_per_update, wall, cpu, compile_s, compiled_memory(compiled))
    return {
        "trainer": "octovox_jax.rl.ppo",
        "num_envs": num_envs,
        "settings": _settings(
            cfg.rollout_length,
            cfg.minibatch_size,
            cfg.num_epochs,
            cfg.network.hidden_units,
            cfg.network.num_layers,
        ),
        "icm": cfg.use_icm,
        "vis_encode_type": cfg.network.vis_encode_type,
        "image_dtype": getattr(cfg, "image_dtype", "float32"),
        "init_s": round(init_s, 3),
        **m.summary(),
        "memory": memory_snapshot(),
    }


def _settings(rollout, minibatch, epochs, hidden, layers) -> dict:
    return {
        "rollout_length": rollout,
        "minibatch_size": minibatch,
        "num_epochs": epochs,
        "hidden_layers": [hidden] * layers,
    }


def _device_put_replicated(x: Any, devices) -> Any:
    """``jax.device_put_replicated`` (removed in jax 0.10) from ``jax.device_put``: x stacked
    along a new leading axis, one slice per device (the migration guide's drop-in)."""
    mesh = jax.sharding.Mesh(np.array(devices), ("replica",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replica"))
    return jax.tree_util.tree_map(
        lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x
    )


@contextlib.contextmanager
def _brax_compat():
    """brax 0.14.2's trainers call ``jax.device_put_replicated``; provide it where jax lacks it."""
    try:
        jax.device_put_replicated  # noqa: B018
        missing = False
    except AttributeError:
        missing = True
    if missing:
        jax.device_put_replicated = _device_put_replicated
    try:
        yield missing
    finally:
        if missing:
            del jax.device_put_replicated


def ppo_brax(
    env: Env,
    num_envs: int,
    episode_length: int,
    budget: Budget,
    rollout: int = 64,
    minibatch: int = 1024,
    epochs: int = 3,
    hidden: int = 256,
    layers: int = 2,
    seed: int = 0,
) -> dict:
    """Training env steps/s of Brax's own PPO (``brax.training.agents.ppo.train``) on ``env``.

    Brax wraps the unbatched env itself (``envs.training.wrap``: vmap, episode length, its
    auto-reset). The settings match ``ppo_ours``: B envs, unroll T = ``rollout``, minibatches of
    ``minibatch`` samples (Brax's ``batch_size`` counts unrolls: minibatch / T), ``epochs`` passes
    (``num_updates_per_batch``), ``layers`` x ``hidden`` MLPs for the policy and the value, no
    observation normalization; one update per Brax epoch, no evaluation runs, one device.

    Brax compiles its training epoch on the first call and again on the second (the state's
    sharding changes after the first), so the first two epochs are warm-up; the timed epochs are
    the ``budget.repeats`` after them and their rate is Brax's own ``training/sps``.

    Raises:
        ValueError: an env whose observation has keys other than "state" (Brax's MLP networks
            read one flat vector), or settings Brax cannot split into minibatches.
    """
    from brax.training.agents.ppo import networks as brax_networks
    from brax.training.agents.ppo import train as brax_train

    obs_size = env.observation_size
    keys = {}
    if isinstance(obs_size, Mapping):
        if set(obs_size) != {"state"}:
            raise ValueError(
                f"Brax's MLP PPO reads one flat observation; this env observes {sorted(obs_size)}"
            )
        keys = {"policy_obs_key": "state", "value_obs_key": "state"}
    samples = num_envs * rollout
    if minibatch % rollout or samples % minibatch:
        raise ValueError(
            f"minibatch {minibatch} must be a multiple of T = {rollout} and divide "
            f"T x B = {samples}"
        )
    factory = functools.partial(
        brax_networks.make_ppo_networks,
        policy_hidden_layer_sizes=(hidden,) * layers,
        value_hidden_layer_sizes=(hidden,) * layers,
        **keys,
    )
    warmup = 2
    epochs_run = warmup + budget.repeats
    marks: list[tuple[float, float, int, float]] = []

    def progress(step: int, metrics: Mapping[str, Any]) -> None:
        marks.append(
            (time.perf_counter(), time.process_time(), int(step), float(metrics["training/sps"]))
        )

    t0, c0 = time.perf_counter(), time.process_time()
    with _brax_compat() as shimmed:
        brax_train.train(
            environment=env,
            num_timesteps=samples * epochs_run,
            num_envs=num_envs,
            episode_length=episode_length,
            unroll_length=rollout,
            batch_size=minibatch // rollout,
            num_minibatches=samples // minibatch,
            num_updates_per_batch=epochs,
            learning_rate=3e-4,
            entropy_cost=0.01,
            discounting=0.99,
            gae_lambda=0.95,
            clipping_epsilon=0.2,
            normalize_observations=False,
            network_factory=factory,
            num_evals=epochs_run + 1,  # epochs_run training epochs, each ending in a callback
            run_evals=False,
            num_eval_envs=1,
            max_devices_per_host=1,
            seed=seed,
            progress_fn=progress,
        )
    total_s = time.perf_counter() - t0
    if len(marks) != epochs_run:
        raise RuntimeError(f"Brax ran {len(marks)} epochs, expected {epochs_run}")
    walls = [samples / sps for *_, sps in marks]
    cpu_marks = [c0] + [c for _, c, _, _ in marks]
    cpus = [b - a for a, b in zip(cpu_marks[:-1], cpu_marks[1:], strict=True)]
    timed = walls[warmup:]
    m = Measurement(samples, timed, cpus[warmup:], None)
    summary = m.summary()
    summary["compile_s"] = round(sum(walls[:warmup]) - warmup * float(np.median(timed)), 3)
    return {
        "trainer": "brax.training.agents.ppo.train",
        "num_envs": num_envs,
        "settings": _settings(rollout, minibatch, epochs, hidden, layers),
        "episode_length": episode_length,
        "warmup_epochs_s": [round(w, 3) for w in walls[:warmup]],
        "total_s": round(total_s, 3),
        "setup_s": round(total_s - sum(walls), 3),
        "device_put_replicated_shim": shimmed,
        **summary,
        "memory": memory_snapshot(),
    }
