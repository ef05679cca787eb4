"""Drone physics throughput: decisions/s (5 physics steps each) of batched drones on this machine.

Measures the bare drone (MJX ground/wall contacts only) and the drone with the occupancy-grid
collision check, at several env counts. Compile time is reported apart from run time; the run time
is the median of repeated timed calls of a jitted, vmapped decision step (with a fori_loop over a
few decisions per call so dispatch overhead does not count). Results are printed and saved as JSON
under ``benchmarks/results/``.

    JAX_PLATFORMS=cpu python benchmarks/bench_physics.py [--envs 256 2048] [--repeats 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from suite import machine

from octovox_jax.physics import Drone, DroneConfig
from octovox_jax.scenes.bank import OBSTACLE, SceneBank, SceneInfo

RESULTS = os.path.join(os.path.dirname(__file__), "results")


def synthetic_bank(
    size=(160.0, 160.0, 20.0), pitch: float = 1.0, layouts: int = 16, seed: int = 0
) -> SceneBank:
    """An island-large-sized bank with random stone-like blocks (only ``occ`` matters here)."""
    rng = np.random.default_rng(seed)
    shape = tuple(int(np.ceil(s / pitch)) for s in size)
    occ = np.zeros((layouts, *shape), np.uint8)
    occ[:, 0, :, :] = occ[:, -1, :, :] = occ[:, :, 0, :] = occ[:, :, -1, :] = 1
    for lay in range(layouts):
        for _ in range(40):
            c = rng.integers(4, np.array(shape[:2]) - 4)
            r = rng.integers(1, 4)
            occ[lay, c[0] - r : c[0] + r, c[1] - r : c[1] + r, : 2 * r] = OBSTACLE
    L, K, V, A, G = layouts, 6, 8, 1, 4
    info = SceneInfo("bench", tuple(size), pitch, shape, L, K, V, G, 16.0)
    return SceneBank(
        occ=jnp.asarray(occ),
        obj_class=jnp.full((L, K), -1, jnp.int32),
        obj_asset=jnp.zeros((L, K), jnp.int32),
        obj_pos=jnp.zeros((L, K, 3)),
        obj_yaw=jnp.zeros((L, K)),
        vox_pos=jnp.zeros((L, K, V, 3)),
        vox_valid=jnp.zeros((L, K, V), bool),
        spawn_pos=jnp.zeros((L, 3)),
        spawn_yaw=jnp.zeros((L,)),
        asset_grid=jnp.full((A, G, G, G), -1, jnp.int32),
        asset_origin=jnp.zeros((A, 3)),
        asset_pitch=jnp.ones((A,)),
        info=info,
    )


def bench_case(
    drone: Drone, bank: SceneBank | None, num_envs: int, decisions: int, repeats: int
) -> dict:
    """Time ``decisions`` batched decision steps per call; returns the numbers as a dict."""
    size = np.asarray(drone.scene_size)
    rng = np.random.default_rng(1)
    pos = jnp.asarray(rng.uniform([2, 2, 1], size - [2, 2, 2], (num_envs, 3)), jnp.float32)
    yaw = jnp.asarray(rng.uniform(-np.pi, np.pi, num_envs), jnp.float32)
    layout = jnp.asarray(rng.integers(0, bank.info.num_layouts if bank else 1, num_envs), jnp.int32)
    actions = jnp.asarray(rng.uniform(-1, 1, (decisions, num_envs, 4)), jnp.float32)
    state = jax.vmap(drone.reset)(pos, yaw)

    def one_env(ds, a, lay):
        return drone.step(ds, a, bank, lay if bank is not None else None)

    batched = jax.vmap(one_env)

    @jax.jit
    def run(state, actions, layout):
        def body(i, carry):
            ds, hits = carry
            ds, contact = batched(ds, actions[i], layout)
            return ds, hits + jnp.sum(contact.any)

        return jax.lax.fori_loop(0, decisions, body, (state, jnp.zeros((), jnp.int32)))

    t0 = time.perf_counter()
    compiled = run.lower(state, actions, layout).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(state, actions, layout))  # warm-up
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(state, actions, layout))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    med = float(np.median(times))
    return {
        "case": "bare" if bank is None else "occupancy",
        "num_envs": num_envs,
        "decisions_per_call": decisions,
        "compile_s": round(compile_s, 3),
        "run_s_median": round(med, 5),
        "run_s_all": [round(t, 5) for t in times],
        "decisions_per_s": round(num_envs * decisions / med, 1),
        # CPU seconds of this process per call (all threads): less sensitive to other load
        "cpu_s_median": round(float(np.median(cpu)), 5),
        "physics_steps_per_s": round(num_envs * decisions * drone.config.substeps / med, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, nargs="+", default=[256, 2048])
    p.add_argument("--decisions", type=int, default=10, help="decisions per timed call")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--pitch", type=float, default=1.0, help="occupancy cell edge (m)")
    p.add_argument("--out", default=os.path.join(RESULTS, "bench_physics.json"))
    p.add_argument(
        "--set", nargs="*", default=[], metavar="FIELD=VALUE", help="DroneConfig overrides"
    )
    args = p.parse_args()

    overrides = {}
    fields = {f.name: f.type for f in dataclasses.fields(DroneConfig)}
    for item in args.set:
        name, value = item.split("=", 1)
        if name not in fields:
            raise SystemExit(f"unknown DroneConfig field {name!r}; valid: {', '.join(fields)}")
        default = getattr(DroneConfig(), name)
        overrides[name] = (
            (value.lower() in ("1", "true"))
            if isinstance(default, bool)
            else (type(default)(value))
        )
    config = DroneConfig(**overrides)
    bank = synthetic_bank(pitch=args.pitch)
    drone = Drone(config, bank.info.size)
    rows = []
    for case_bank in (None, bank):
        for n in args.envs:
            row = bench_case(drone, case_bank, n, args.decisions, args.repeats)
            rows.append(row)
            print(
                f"{row['case']:>9}  envs {n:5d}  {row['decisions_per_s']:10.0f} decisions/s  "
                f"({row['physics_steps_per_s']:.0f} physics steps/s)  "
                f"compile {row['compile_s']:.1f}s  run median {row['run_s_median'] * 1e3:.1f} ms",
                flush=True,
            )
    out = {
        "benchmark": "bench_physics",
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "jax_backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
            "jax": jax.__version__,
        },
        "host": machine.describe_machine(),
        "config": dataclasses.asdict(config),
        "scene": {
            "size": bank.info.size,
            "pitch": bank.info.pitch,
            "layouts": bank.info.num_layouts,
        },
        "results": rows,
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
