"""Env steps/s with and without skipping idle envs (``octovox_jax.sensors.batching``), interleaved.

Both programs are the batched, auto-resetting training env under uniform random actions, as
``bench_env.py`` runs it (``workloads.env_steps``' rollout program, the state donated from call to
call): one traced as usual, where the grid sensor's projection and the scanner skip the envs with
no object near on XLA CPU, one traced inside ``batching.disabled()``, where every env computes them.
The timed calls alternate between the two (A B A B ...), so the shared machine's load drifts
into both alike, and the figure to read is the ratio of the medians, wall and CPU time. On a GPU
both programs are the plain vmap (the skip is CPU-only), so the ratio there is noise.

The share of busy envs under random actions is not that of a trained agent, which flies near
objects more: ``--subsystems`` times the skipped parts alone at free poses and at poses 1-3 m from
an object, where every env is busy (the worst case for the skip). ``--train`` times one PPO
update of ``train.py``'s trainer (thesis settings) both ways, alternately.

    JAX_PLATFORMS=cpu python benchmarks/bench_skip.py --num-envs 256 2048
    JAX_PLATFORMS=cpu python benchmarks/bench_skip.py --num-envs 1024 --subsystems
    JAX_PLATFORMS=cpu python benchmarks/bench_skip.py --num-envs 2048 --train --no-env --repeats 2

Saved to ``benchmarks/results/bench_skip-<backend>.json`` (``--out`` to change), with the command
line (``argv``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from suite import timing, workloads
from suite.machine import describe_machine

import octovox_jax as ov
from octovox_jax.env.wrappers import wrap_for_training
from octovox_jax.sensors import batching
from octovox_jax.sensors import grid_sensor as grid_lib
from octovox_jax.sensors import scanner as scan_lib
from octovox_jax.sensors.testing import free_poses, object_view_poses

RESULTS = os.path.join(os.path.dirname(__file__), "results")


def _summary(units: int, wall: list[float], cpu: list[float]) -> dict:
    return {
        "rate_median": round(units / float(np.median(wall)), 1),
        "rate_per_cpu_s": round(units / float(np.median(cpu)), 1),
        "wall_s": [round(w, 4) for w in wall],
        "cpu_s": [round(c, 4) for c in cpu],
    }


def _interleaved(programs: dict, repeats: int) -> dict:
    """Times ``programs`` {name: (call, carry, units)} alternately, ``repeats`` calls each."""
    carries = {k: c for k, (_, c, _) in programs.items()}
    wall = {k: [] for k in programs}
    cpu = {k: [] for k in programs}
    for _ in range(repeats):
        for name, (call, _, _) in programs.items():
            carries[name], w, c = timing.time_calls(call, carries[name], 1, warmup=0)
            wall[name] += w
            cpu[name] += c
    return {k: _summary(programs[k][2], wall[k], cpu[k]) for k in programs}


def _tracing(name: str):
    """The context a program of variant ``name`` ("skip" or "every_env") is traced in."""
    return batching.disabled() if name == "every_env" else contextlib.nullcontext()


def _ratios(rates: dict) -> dict:
    """Skip over every-env rates, wall and CPU time."""
    skip, every = rates["skip"], rates["every_env"]
    return {
        "speedup_wall": round(skip["rate_median"] / every["rate_median"], 3),
        "speedup_cpu": round(skip["rate_per_cpu_s"] / every["rate_per_cpu_s"], 3),
    }


def env_pair(agent: str, scene: str, num_envs: int, layouts: int, target_s: float, repeats: int):
    """The training env's rollout with and without the skip, timed alternately."""
    env = wrap_for_training(ov.make(agent, scene=scene, num_layouts=layouts))
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    state = jax.block_until_ready(workloads.batched_reset(jax.jit(env.reset), keys, 256))
    key, one = jax.random.PRNGKey(1), jnp.asarray(1, jnp.int32)
    compiled, compile_s = {}, {}
    for name in ("skip", "every_env"):
        with _tracing(name):
            compiled[name], compile_s[name] = timing.compile_program(
                workloads._rollout_program(env), state, key, one, donate=(0,)
            )
    copies = {k: jax.tree.map(jnp.copy, state) for k in compiled}
    step_s = []
    for name, fn in compiled.items():
        for _ in range(2):  # warm-up; the second call times one step
            t0 = time.perf_counter()
            copies[name], _ = jax.block_until_ready(fn(copies[name], key, one))
            step_s.append(time.perf_counter() - t0)
    steps = timing.calls_for(max(step_s), target_s, 256)
    n = jnp.asarray(steps, jnp.int32)
    programs = {
        k: ((lambda c, f=f: f(c[0], c[1], n)), (copies[k], key), num_envs * steps)
        for k, f in compiled.items()
    }
    rates = _interleaved(programs, repeats)
    return {
        "workload": "env",
        "agent": agent,
        "scene": scene,
        "num_envs": num_envs,
        "steps_per_call": steps,
        "compile_s": {k: round(v, 2) for k, v in compile_s.items()},
        **rates,
        **_ratios(rates),
    }


def train_pair(agent: str, scene: str, num_envs: int, layouts: int, repeats: int) -> dict:
    """One PPO update (the trainer's defaults, as ``train.py`` trains) with and without the skip,
    timed alternately."""
    from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer

    base = ov.make(agent, scene=scene, num_layouts=layouts)
    env = wrap_for_training(base)
    cfg = PPOConfig(num_envs=num_envs, use_icm=bool(base.config.agent.icm))
    hp = PPOHParams().as_arrays()
    programs, compile_s, texts = {}, {}, {}
    for name in ("skip", "every_env"):
        trainer = PPOTrainer(env, cfg)
        runner = jax.block_until_ready(trainer.init_fn(jax.random.PRNGKey(0)))
        t0 = time.perf_counter()
        with _tracing(name):
            lowered = trainer.chunk_fn(1).lower(runner, hp)
        texts[name] = lowered.as_text()
        compiled = lowered.compile()
        compile_s[name] = round(time.perf_counter() - t0, 2)
        programs[name] = ((lambda c, f=compiled: f(c, hp)[0]), runner, cfg.samples_per_update)
    if texts["skip"] == texts["every_env"]:
        raise RuntimeError("the two training programs are the same: the switch did not act")
    rates = _interleaved(programs, repeats)
    return {
        "workload": "train",
        "agent": agent,
        "scene": scene,
        "num_envs": num_envs,
        "samples_per_update": cfg.samples_per_update,
        "compile_s": compile_s,
        **rates,
        **_ratios(rates),
    }


def subsystem_pairs(agent: str, scene: str, num_envs: int, layouts: int, repeats: int) -> list:
    """The projection and the scanner alone, with and without the skip, at free poses and at
    poses facing an object (every env busy)."""
    env = ov.make(agent, scene=scene, num_layouts=layouts)
    bank, accel, g, sc = env.bank, env.accel, env.grid_cfg, env.scanner_cfg
    info = bank.info
    radius = float(info.sensor_radius)
    scanned = jnp.zeros((num_envs, info.max_objects, info.max_voxels), bool)
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    ray_dist = jnp.full((num_envs, g.n_lat * g.n_lon), radius, jnp.float32)
    rows = []
    for poses, sampler in (("free", free_poses), ("object", object_view_poses)):
        lay, pos, yaw = (jnp.asarray(x) for x in sampler(bank, num_envs, seed=0))
        active = bank.obj_class[lay] >= 0
        cases = {
            "projection": (
                lambda *a: grid_lib.project_voxels(bank, accel, *a, radius, g),
                (lay, pos, yaw, scanned, active, ray_dist),
            ),
            "scanner": (
                lambda *a: scan_lib.scan(bank, accel, *a, sc),
                (lay, pos, yaw, scanned, active, keys),
            ),
        }
        for part, (fn, args) in cases.items():
            # A fresh vmap per program: jit reuses the trace of a function it has seen, and the
            # switch only acts while tracing.
            compiled = {}
            for name in ("skip", "every_env"):
                with _tracing(name):
                    compiled[name] = timing.compile_program(jax.vmap(fn), *args)[0]
            for f in compiled.values():
                jax.block_until_ready(f(*args))
            t0 = time.perf_counter()
            jax.block_until_ready(compiled["every_env"](*args))
            inner = timing.calls_for(time.perf_counter() - t0, 0.5, 50)

            def call(_, f, args=args, inner=inner):
                out = None
                for _ in range(inner):
                    out = f(*args)
                return out

            programs = {
                k: ((lambda c, f=f: call(c, f)), None, num_envs * inner)
                for k, f in compiled.items()
            }
            rates = _interleaved(programs, repeats)
            row = {"workload": part, "poses": poses, "num_envs": num_envs, **rates}
            rows.append({**row, **_ratios(rates)})
    return rows


def _line(row: dict) -> str:
    what = row["workload"] + (f" ({row['poses']} poses)" if "poses" in row else "")
    return (
        f"{what}, {row['num_envs']} envs: every env {row['every_env']['rate_median']:,.0f}/s, "
        f"skip {row['skip']['rate_median']:,.0f}/s (x{row['speedup_wall']} wall, "
        f"x{row['speedup_cpu']} CPU time)"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agent", default="explorer-entropy-8")
    p.add_argument("--scene", default="island-large")
    p.add_argument("--num-envs", type=int, nargs="+", default=[256, 2048])
    p.add_argument("--num-layouts", type=int, default=64)
    p.add_argument("--target-s", type=float, default=2.0, help="seconds one timed call aims at")
    p.add_argument("--repeats", type=int, default=5, help="timed calls of each program")
    p.add_argument("--subsystems", action="store_true", help="also the skipped parts alone")
    p.add_argument("--train", action="store_true", help="also one PPO update (train.py's)")
    p.add_argument("--no-env", action="store_true", help="skip the env rows")
    p.add_argument("--out", default=None, help="result file name under benchmarks/results/")
    args = p.parse_args()
    for n in args.num_envs:
        if n < 1:
            p.error(f"--num-envs must be >= 1, got {n}")
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    rows = []
    for n in args.num_envs:
        if not args.no_env:
            row = env_pair(args.agent, args.scene, n, args.num_layouts, args.target_s, args.repeats)
            print(_line(row), flush=True)
            rows.append(row)
        if args.train:
            row = train_pair(args.agent, args.scene, n, args.num_layouts, args.repeats)
            print(_line(row), flush=True)
            rows.append(row)
        if args.subsystems:
            for r in subsystem_pairs(args.agent, args.scene, n, args.num_layouts, args.repeats):
                print(_line(r), flush=True)
                rows.append(r)
    out = {
        "argv": sys.argv,
        "machine": describe_machine(),
        "load_avg_end": [round(x, 2) for x in os.getloadavg()],
        "date": time.strftime("%Y-%m-%d"),
        "rows": rows,
    }
    name = args.out or f"bench_skip-{jax.default_backend()}.json"
    path = name if os.path.isabs(name) else os.path.join(RESULTS, name)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
