"""Env steps/s of a full agent, with each subsystem alone, so the table shows where time goes.

The suite's own workloads (``suite/workloads.py``) on one agent, without the suite's plan: for each
env count and respawn setting, the batched auto-resetting training env under uniform random
actions (``workloads.env_steps``: compile apart, the median of repeated timed calls), the
bare-drone physics ceiling (``workloads.physics`` without a bank) and each subsystem alone at the
same env count, called as the env calls it (``workloads.subsystems``: physics with occupancy
collisions, the grid-sensor fan, the scanner, the octree rays + update, the detector). Peak
memory: RSS on the CPU, ``memory_stats()`` on a GPU (the env's own peak is taken before the
subsystem programs compile).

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
import time
from pathlib import Path

import jax
from suite import workloads

import octovox_jax as ov
from octovox_jax.env.wrappers import wrap_for_training

RESULTS = Path(__file__).resolve().parent / "results"


def _peak_memory_mb() -> float:
    dev = jax.devices()[0]
    stats = dev.memory_stats() if dev.platform != "cpu" else None
    if stats and "peak_bytes_in_use" in stats:
        return stats["peak_bytes_in_use"] / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench(
    agent: str, scene: str, num_envs: int, budget: workloads.Budget, layouts: int, respawn=None
) -> dict:
    """One agent at one env count: the env, its physics ceiling and its subsystems."""
    env = ov.make(agent, scene=scene, num_layouts=layouts, respawn=respawn)
    env_row = workloads.env_steps(wrap_for_training(env), num_envs, budget)
    row = {
        "agent": agent,
        "scene": scene,
        "num_envs": num_envs,
        "respawn": respawn,
        "object_slots": env.scene_info.max_objects,
        "compile_s": env_row["compile_s"],
        "env_steps_per_s": env_row["rate_median"],
        "env_steps_per_cpu_s": env_row["rate_per_cpu_s"],
        "env": env_row,
        # Peak RSS of the process once the env ran (compiles of earlier env counts included),
        # before the subsystem programs below compile: the env's own peak when one count is given.
        "env_peak_memory_mb": round(_peak_memory_mb(), 1),
    }
    row["physics_ceiling"] = workloads.physics(env.drone, None, num_envs, budget)
    subsystems = workloads.subsystems(env, num_envs, budget)
    row["subsystems"] = subsystems
    row["subsystems_calls_per_s"] = {r["subsystem"]: r["rate_median"] for r in subsystems}
    row["peak_memory_mb"] = round(_peak_memory_mb(), 1)
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agent", default="explorer-entropy-8")
    p.add_argument("--scene", default="island-large")
    p.add_argument("--num-envs", type=int, nargs="+", default=[256, 2048])
    p.add_argument("--steps", type=int, default=10, help="most decisions (or calls) per timed call")
    p.add_argument("--target-s", type=float, default=1.0, help="seconds one timed call aims at")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--num-layouts", type=int, default=256)
    p.add_argument("--out", default=None, help="result file name under benchmarks/results/")
    p.add_argument(
        "--respawn",
        nargs="+",
        default=["scene"],
        help="respawn settings to compare in one run: scene (the descriptor's), off, "
        "or N reserve slots (docs/respawn.md)",
    )
    args = p.parse_args()
    respawns = [None if r == "scene" else False if r == "off" else int(r) for r in args.respawn]
    budget = workloads.Budget(repeats=args.repeats, target_s=args.target_s, max_units=args.steps)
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
        },
        "rows": [],
    }
    for n, respawn in [(n, r) for n in args.num_envs for r in respawns]:
        row = bench(args.agent, args.scene, n, budget, args.num_layouts, respawn)
        out["rows"].append(row)
        subs = ", ".join(f"{k} {v:,.0f}/s" for k, v in row["subsystems_calls_per_s"].items())
        print(
            f"{args.agent} {args.scene} respawn={respawn} K={row['object_slots']} envs={n}: "
            f"compile {row['compile_s']} s, "
            f"{row['env_steps_per_s']:,.0f} env steps/s, env peak {row['env_peak_memory_mb']} MB "
            f"(all parts {row['peak_memory_mb']} MB) | "
            f"{subs}",
            flush=True,
        )
    out["machine"]["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / (args.out or f"bench_env-{dev.platform}.json")
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
