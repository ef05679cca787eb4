"""Env steps/s with and without respawn reserves, timed alternately in one process.

On a CPU shared with other jobs, separate runs are not comparable (the load changes between them),
so both settings are compiled first and then timed in alternating rounds; the medians and the steps
per process-CPU second are reported (docs/respawn.md).

    python benchmarks/bench_respawn.py --scene island-small --respawn off scene --rounds 8
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import jax

import octovox_jax as ov
from octovox_jax.env.wrappers import wrap_for_training


def _rollout(benv, num_envs: int, steps: int):
    @jax.jit
    def rollout(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (num_envs, 4), minval=-1.0, maxval=1.0)
            return benv.step(s, a), ()

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    return rollout


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agent", default="explorer-entropy-8")
    p.add_argument("--scene", default="island-small")
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=10, help="decisions per timed call")
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--num-layouts", type=int, default=256)
    p.add_argument(
        "--respawn",
        nargs="+",
        default=["off", "scene"],
        help="settings: scene (the descriptor's), off, or N reserve slots",
    )
    args = p.parse_args()
    settings = [None if r == "scene" else False if r == "off" else int(r) for r in args.respawn]
    n, steps = args.num_envs, args.steps
    runs = []
    for r in settings:
        env = ov.make(args.agent, scene=args.scene, num_layouts=args.num_layouts, respawn=r)
        benv = wrap_for_training(env)
        roll = _rollout(benv, n, steps)
        state = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), n))
        t = time.perf_counter()
        state = jax.block_until_ready(roll(state, jax.random.PRNGKey(1)))
        runs.append(
            {
                "respawn": r,
                "K": env.scene_info.max_objects,
                "roll": roll,
                "state": state,
                "compile_s": time.perf_counter() - t,
                "wall": [],
                "cpu": [],
            }
        )
    for i in range(args.rounds):
        for run in runs:
            t, c = time.perf_counter(), time.process_time()
            run["state"] = jax.block_until_ready(run["roll"](run["state"], jax.random.PRNGKey(i)))
            run["wall"].append(n * steps / (time.perf_counter() - t))
            run["cpu"].append(n * steps / (time.process_time() - c))
    out = {
        "scene": args.scene,
        "agent": args.agent,
        "num_envs": n,
        "steps_per_call": steps,
        "rounds": args.rounds,
        "load_avg_end": [round(x, 2) for x in os.getloadavg()],
        "rows": [
            {
                "respawn": run["respawn"],
                "object_slots": run["K"],
                "compile_s": round(run["compile_s"], 1),
                "env_steps_per_s_median": round(statistics.median(run["wall"])),
                "env_steps_per_cpu_s_median": round(statistics.median(run["cpu"])),
                "spread": [round(x) for x in run["wall"]],
            }
            for run in runs
        ],
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
