"""XLA compile time of the env, whole and split into its subsystems.

Usage::

    JAX_ENABLE_COMPILATION_CACHE=false python benchmarks/bench_compile.py
    JAX_ENABLE_COMPILATION_CACHE=false python benchmarks/bench_compile.py \
        --agent blind-agent-voxel --parts rollout step reset

Every program is vmapped over ``--num-envs`` envs of ``--scene`` (``--num-layouts`` layouts,
``--max-steps`` decisions per episode) and compiled cold (run it with the persistent compilation
cache off). ``rollout`` is the program of a short training-style rollout: the batched auto-reset
env's reset, then a ``lax.scan`` of ``--steps`` random-action steps; ``step`` and ``reset`` are the
batched auto-reset env's step and reset alone; the rest are the parts of one decision called as
``env.py`` calls them (``initial`` is the fresh-episode state the auto-reset computes every step,
``metrics`` the in-depth episode metrics). Each row prints the trace, lower and XLA compile wall
seconds, the compile's process CPU seconds and the StableHLO size; ``--out`` saves them as JSON.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import jax
import jax.numpy as jnp

import octovox_jax as ov
from octovox_jax.env.wrappers import wrap_for_training
from octovox_jax.maps import linger as linger_lib
from octovox_jax.maps import octree as octree_lib
from octovox_jax.semantics import detector as det_lib
from octovox_jax.semantics import entropy as ent_lib
from octovox_jax.sensors import grid_sensor as grid_lib
from octovox_jax.sensors import scanner as scan_lib
from octovox_jax.sensors.raycast import cast_rays

PARTS = (
    "rollout",
    "step",
    "reset",
    "transition",
    "observe",
    "initial",
    "physics",
    "scanner",
    "octree",
    "fan",
    "detector",
    "metrics",
)


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _programs(env, n: int, steps: int) -> dict:
    """name -> (function, example arguments) for every part (all vmapped over n envs)."""
    benv = wrap_for_training(env)
    params = env.default_params
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    state = jax.eval_shape(benv.reset, keys)
    core = state.pipeline_state
    action = jnp.zeros((n, 4), jnp.float32)
    bank, accel = env.bank, env.accel

    def rollout(key):
        s = benv.reset(jax.random.split(key, n))

        def body(s, k):
            a = jax.random.uniform(k, (n, 4), minval=-1.0, maxval=1.0)
            s = benv.step(s, a)
            return s, s.reward

        return jax.lax.scan(body, s, jax.random.split(key, steps))

    def per_env(fn):
        return jax.vmap(fn)

    def physics(c, a):
        return env.drone.step(c.drone, a, bank, c.layout, c.key, params.drone, c.active)

    def scanner(c):
        return scan_lib.scan(
            bank,
            accel,
            c.layout,
            c.drone.pos,
            c.drone.yaw,
            c.scanned,
            c.active,
            c.key,
            env.scanner_cfg,
            success_prob=params.scanner_success_prob,
        )

    def octree(c):
        ocfg, pos = env.octree_cfg, c.drone.pos
        hit = cast_rays(
            bank, accel, c.layout, pos, env.octree_dirs, ocfg.look_radius, c.active, env.config.ray
        )
        o, n_new = octree_lib.octree_update(
            c.octree, pos, env.octree_dirs, hit.dist, hit.code > 0, ocfg.look_radius, ocfg
        )
        lin = linger_lib.linger_update(c.linger, pos, env.linger_cfg)
        obs = octree_lib.octree_obs(o, pos, c.drone.yaw, ocfg)
        return o, n_new, lin, obs

    def fan(c):
        return grid_lib.grid_sensor(
            bank, accel, c.layout, c.drone.pos, c.drone.yaw, c.scanned, c.active, env.grid_cfg
        )

    def detector(c, obj, dist):
        cfg = env.config
        dets = det_lib.detect(
            obj,
            dist,
            env.fan_lon,
            env.fan_lat,
            bank.obj_class[c.layout],
            c.key,
            cfg.detector,
            p_near=params.detector_p_near,
        )
        b = ent_lib.buffer_update(c.buffer, dets.label, dets.detected, cfg.entropy)
        return b, dets.count

    shape = (n, env.grid_cfg.n_lat, env.grid_cfg.n_lon)
    obj = jax.ShapeDtypeStruct(shape, jnp.int32)
    dist = jax.ShapeDtypeStruct(shape, jnp.float32)
    outcome = jax.eval_shape(per_env(lambda c, a: env.transition(c, a, params)), core, action)
    return {
        "rollout": (rollout, (jax.random.PRNGKey(0),)),
        "step": (benv.step, (state, action)),
        "reset": (benv.reset, (keys,)),
        "transition": (per_env(lambda c, a: env.transition(c, a, params)), (core, action)),
        "observe": (per_env(lambda o: env.observe(o, params)), (outcome,)),
        "initial": (per_env(lambda k: env.initial(k, params)), (keys,)),
        "physics": (per_env(physics), (core, action)),
        "scanner": (per_env(scanner), (core,)),
        "octree": (per_env(octree), (core,)),
        "fan": (per_env(fan), (core,)),
        "detector": (per_env(detector), (core, obj, dist)),
        "metrics": (per_env(env.episode_metrics), (core,)),
    }


def measure(fn, args) -> dict:
    """Trace, lower and compile ``fn`` at ``args`` (arrays or shape structs); seconds and sizes."""
    t0 = time.perf_counter()
    traced = jax.jit(fn).trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    text = lowered.as_text()
    c0, t3 = _cpu(), time.perf_counter()
    lowered.compile()
    return {
        "trace_s": round(t1 - t0, 2),
        "lower_s": round(t2 - t1, 2),
        "compile_s": round(time.perf_counter() - t3, 2),
        "compile_cpu_s": round(_cpu() - c0, 2),
        "stablehlo_lines": text.count("\n"),
        "stablehlo_mb": round(len(text) / 1e6, 2),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", default="explorer-entropy-8")
    p.add_argument("--scene", default="island-small")
    p.add_argument("--num-layouts", type=int, default=4)
    p.add_argument("--max-steps", type=int, default=40)
    p.add_argument("--num-envs", type=int, default=2)
    p.add_argument("--steps", type=int, default=50, help="scan length of the rollout program")
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    p.add_argument("--out", help="save the rows as JSON here")
    args = p.parse_args()
    env = ov.make(
        args.agent, scene=args.scene, num_layouts=args.num_layouts, max_steps=args.max_steps
    )
    programs = _programs(env, args.num_envs, args.steps)
    rows = []
    for name in args.parts:
        row = {"part": name, **measure(*programs[name])}
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        meta = {k: getattr(args, k) for k in ("agent", "scene", "num_layouts", "max_steps")}
        meta.update(num_envs=args.num_envs, steps=args.steps, jax=jax.__version__)
        with open(args.out, "w") as f:
            json.dump({**meta, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
