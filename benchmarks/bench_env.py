"""Env steps/s of a full agent, with each subsystem alone, so the table shows where time goes.

Measures, on whatever machine it runs (``jax.devices()[0]``), for each env count: compile time of
the batched auto-resetting step (separately), then the median of repeated timed calls of
``--steps`` decisions under one ``lax.scan``; beside it the bare-drone physics ceiling, and physics
with occupancy collisions, the grid-sensor fan, the scanner, the octree rays + update, the detector
alone at the same env count (one call each). Peak memory: RSS on the CPU, ``memory_stats()`` on a
GPU (the env's own peak is taken before the subsystem programs compile).

    python benchmarks/bench_env.py --num-envs 256 2048            # this CPU
    python benchmarks/bench_env.py --num-envs 8192 32768          # GPU machine

Results: ``benchmarks/results/bench_env-<platform>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import octovox_jax as ov
from octovox_jax.env.wrappers import wrap_for_training
from octovox_jax.maps import octree as octree_lib
from octovox_jax.semantics import detector as det_lib
from octovox_jax.sensors import grid_sensor as grid_lib
from octovox_jax.sensors import scanner as scan_lib
from octovox_jax.sensors.raycast import cast_rays

RESULTS = Path(__file__).resolve().parent / "results"


def _peak_memory_mb() -> float:
    dev = jax.devices()[0]
    stats = dev.memory_stats() if dev.platform != "cpu" else None
    if stats and "peak_bytes_in_use" in stats:
        return stats["peak_bytes_in_use"] / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _time(fn, *args, repeats: int) -> tuple[float, float, list[float]]:
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t)
    return compile_s, statistics.median(runs), runs


def _sensed(env, core):
    """The leading arguments every sensor takes: bank, accel, layout, position, yaw."""
    return env.bank, env.accel, core.layout, core.drone.pos, core.drone.yaw


def bench(
    agent: str, scene: str, num_envs: int, steps: int, repeats: int, layouts: int, respawn=None
) -> dict:
    env = ov.make(agent, scene=scene, num_layouts=layouts, respawn=respawn)
    benv = wrap_for_training(env)
    b = num_envs

    @jax.jit
    def rollout(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (b, 4), minval=-1.0, maxval=1.0)
            return benv.step(s, a), ()

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    state = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), b))
    cpu0 = time.process_time()
    c, med, runs = _time(rollout, state, jax.random.PRNGKey(1), repeats=repeats)
    cpu_s = time.process_time() - cpu0
    row = {
        "agent": agent, "scene": scene, "num_envs": b, "steps_per_call": steps,
        "respawn": respawn, "object_slots": env.scene_info.max_objects,
        "compile_s": round(c, 2), "env_steps_per_s": b * steps / med,
        "spread": [b * steps / r for r in runs],
        # Process CPU seconds of the compile call and the timed calls, all threads: the timed calls
        # are roughly the total minus the compile, so this underestimates steps per CPU second.
        "env_steps_per_cpu_s_lower_bound": b * steps * (repeats + 1) / cpu_s,
        # Peak RSS of the process once the env ran (compiles of earlier env counts included), before
        # the subsystem programs below compile: the env's own peak when one count is given.
        "env_peak_memory_mb": round(_peak_memory_mb(), 1),
    }  # fmt: skip
    core = jax.jit(rollout)(state, jax.random.PRNGKey(2)).pipeline_state
    act = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.3]), (b, 1))
    v = jax.vmap
    parts = {
        "physics_bare": lambda c, a: v(lambda d, x: env.drone.step(d, x))(c.drone, a),
        "physics_collisions": lambda c, a: v(
            lambda d, x, lay, k: env.drone.step(d, x, env.bank, lay, k)
        )(c.drone, a, c.layout, c.key),
        "grid_fan": lambda c, a: v(
            lambda x: grid_lib.grid_sensor(*_sensed(env, x), x.scanned, x.active, env.grid_cfg)
        )(c),
        "scanner": lambda c, a: v(
            lambda x: scan_lib.scan(*_sensed(env, x), x.scanned, x.active, x.key, env.scanner_cfg)
        )(c),
        "octree_rays_update": lambda c, a: v(
            lambda x: octree_lib.octree_update(
                x.octree,
                x.drone.pos,
                env.octree_dirs,
                *(lambda h: (h.dist, h.code > 0))(
                    cast_rays(
                        env.bank,
                        env.accel,
                        x.layout,
                        x.drone.pos,
                        env.octree_dirs,
                        env.octree_cfg.look_radius,
                        x.active,
                    )
                ),
                env.octree_cfg.look_radius,
                env.octree_cfg,
            )  # fmt: skip
        )(c),
    }
    reading = jax.jit(parts["grid_fan"])(core, act)
    row["subsystems_calls_per_s"] = {}
    for name, fn in parts.items():
        _, m, _ = _time(jax.jit(fn), core, act, repeats=repeats)
        row["subsystems_calls_per_s"][name] = b / m
    det = jax.jit(
        v(lambda r, x: det_lib.detect(r.obj, r.dist, env.fan_lon, env.fan_lat,
                                      env.bank.obj_class[x.layout], x.key, env.config.detector))
    )  # fmt: skip
    _, m, _ = _time(det, reading, core, repeats=repeats)
    row["subsystems_calls_per_s"]["detector"] = b / m
    row["peak_memory_mb"] = round(_peak_memory_mb(), 1)
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agent", default="explorer-entropy-8")
    p.add_argument("--scene", default="island-large")
    p.add_argument("--num-envs", type=int, nargs="+", default=[256, 2048])
    p.add_argument("--steps", type=int, default=10, help="decisions per timed call")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--num-layouts", type=int, default=256)
    p.add_argument("--out", default=None, help="result file name under benchmarks/results/")
    p.add_argument("--respawn", nargs="+", default=["scene"],
                   help="respawn settings to compare in one run: scene (the descriptor's), off, "
                        "or N reserve slots (docs/respawn.md)")  # fmt: skip
    args = p.parse_args()
    respawns = [None if r == "scene" else False if r == "off" else int(r) for r in args.respawn]
    dev = jax.devices()[0]
    out = {
        "machine": {
            "platform": dev.platform,
            "device": dev.device_kind,
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "load_avg_start": [round(x, 2) for x in os.getloadavg()],
            "jax": jax.__version__,
            "date": time.strftime("%Y-%m-%d"),
        },  # fmt: skip
        "rows": [],
    }
    for n, respawn in [(n, r) for n in args.num_envs for r in respawns]:
        row = bench(args.agent, args.scene, n, args.steps, args.repeats, args.num_layouts, respawn)
        out["rows"].append(row)
        subs = ", ".join(f"{k} {v:,.0f}/s" for k, v in row["subsystems_calls_per_s"].items())
        print(f"{args.agent} {args.scene} respawn={respawn} K={row['object_slots']} envs={n}: "
              f"compile {row['compile_s']} s, "
              f"{row['env_steps_per_s']:,.0f} env steps/s, env peak {row['env_peak_memory_mb']} MB "
              f"(all parts {row['peak_memory_mb']} MB) | "
              f"{subs}", flush=True)  # fmt: skip
    out["machine"]["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / (args.out or f"bench_env-{dev.platform}.json")
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
