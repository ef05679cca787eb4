"""Sensor throughput: env-fans/s of the full grid-sensor fan and scans/s of the scanner.

Usage::

    python benchmarks/bench_sensors.py                       # 2048 envs, island-large
    python benchmarks/bench_sensors.py --num-envs 8192 32768 # on a GPU
    python benchmarks/bench_sensors.py --naive --sweep       # also the fixed-step baseline and
                                                             # the ray-caster design variants
    python benchmarks/bench_sensors.py --sampling centre projected  # both grid samplings

Poses: the fan runs from random free poses (1-8 m up), the scanner from poses 1-3 m beside an
object, facing it. Compile time is reported apart from run time; the run time is the median of
``--repeats`` timed calls (each blocks on its result), with the process CPU time of the fastest
call beside it (on a shared machine CPU seconds / cores is the better throughput estimate). Results
are printed and saved as JSON under benchmarks/results/.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.scenes.bank import SceneBank
from octovox_jax.sensors.grid_sensor import GridSensorConfig, fan_dirs, grid_sensor
from octovox_jax.sensors.raycast import RayConfig, build_ray_accel, cast_rays
from octovox_jax.sensors.scanner import ScannerConfig, scan
from octovox_jax.sensors.testing import free_poses, make_synthetic_bank, object_view_poses

# Ray-caster variants of the design sweep (the default RayConfig is always measured too).
SWEEP = {
    "march48_exact": RayConfig(coarse_iters=48, tail_iters=0),  # plain march, always decided
    "coarse12_notail": RayConfig(coarse_iters=12, tail_iters=0),
    "coarse10_tail32": RayConfig(coarse_iters=10, tail_budget=32),
    "coarse8_tail64": RayConfig(coarse_iters=8, tail_budget=64),
    "pairs64": RayConfig(pair_budget=64),
    "pairs256": RayConfig(pair_budget=256),
}


def load_bank(scene: str, num_layouts: int, seed: int) -> tuple[SceneBank, str]:
    """The real bank when the scene builder is available, else a synthetic bank of the same size."""
    if scene != "synthetic":
        try:
            from octovox_jax.scenes import build_bank

            return build_bank(scene, num_layouts, seed), scene
        except Exception as err:  # the builder may be missing or broken; fall back loudly
            print(f"[bench_sensors] no real bank for {scene!r} ({err!r}); using a synthetic one")
    bank = make_synthetic_bank(
        grid_shape=(160, 160, 20),
        pitch=1.0,
        num_layouts=num_layouts,
        num_stones=40,
        num_objects=6,
        stone_size=(2, 6),
        stone_height=(1, 6),
        sensor_radius=16.0,
        seed=seed,
        name="synthetic-island-large",
    )
    return bank, "synthetic-island-large"


def naive_fan(bank: SceneBank, layout, pos, yaw, cfg: GridSensorConfig, step: float):
    """The baseline: fixed-step marching (``step`` metres) of the fan; first non-empty cell wins."""
    dirs = fan_dirs(yaw, cfg)
    max_range = bank.info.sensor_radius
    n = int(np.ceil(max_range / step))
    shape = jnp.asarray(bank.info.grid_shape)
    nx, ny, nz = bank.info.grid_shape
    flat = bank.occ.reshape(-1)

    def body(i, carry):
        dist, code = carry
        t = (i + 1) * step
        c = jnp.floor((pos + t * dirs) / bank.info.pitch).astype(jnp.int32)
        inside = jnp.all((c >= 0) & (c < shape), -1)
        c = jnp.clip(c, 0, shape - 1)
        v = jnp.where(inside, flat[((layout * nx + c[:, 0]) * ny + c[:, 1]) * nz + c[:, 2]], 1)
        new = (code == 0) & (v > 0)
        return jnp.where(new, t, dist), jnp.where(new, v.astype(jnp.int32), code)

    init = (jnp.full(dirs.shape[0], max_range), jnp.zeros(dirs.shape[0], jnp.int32))
    return jax.lax.fori_loop(0, n, body, init)


def timed(fn, args, repeats: int) -> dict:
    """Compile seconds, median run seconds and the CPU seconds of the fastest run of fn(*args)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    runs, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return {
        "compile_s": compile_s,
        "run_s": statistics.median(runs),
        "run_min_s": min(runs),
        "cpu_s": min(cpus),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[2048])
    parser.add_argument("--scene", default="island-large", help="scene name, or 'synthetic'")
    parser.add_argument("--num-layouts", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--naive", action="store_true", help="also time the fixed-step baseline")
    parser.add_argument("--naive-step", type=float, default=0.5, help="baseline step in metres")
    parser.add_argument("--sweep", action="store_true", help="also time ray-caster variants")
    parser.add_argument("--no-scanner", action="store_true")
    parser.add_argument(
        "--sampling",
        nargs="+",
        default=["projected"],
        choices=["centre", "projected"],
        help="grid-sensor sampling modes to time (GridSensorConfig.sampling; default: projected)",
    )
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/...)")
    args = parser.parse_args()

    t0 = time.perf_counter()
    bank, scene = load_bank(args.scene, args.num_layouts, args.seed)
    bank_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    accel = build_ray_accel(bank)
    accel_s = time.perf_counter() - t0
    host = jax.tree.map(np.asarray, bank)
    bank = jax.tree.map(jnp.asarray, bank)
    k, v = bank.vox_valid.shape[1:]
    cores = os.cpu_count()
    print(
        f"scene {scene}: grid {bank.info.grid_shape}, {bank.info.num_layouts} layouts, K={k}, "
        f"V={v}, bank {bank_s:.1f} s, accel {accel_s:.1f} s, {jax.devices()}, {cores} cores"
    )
    results = {
        "scene": scene,
        "grid_shape": bank.info.grid_shape,
        "num_layouts": bank.info.num_layouts,
        "accel_build_s": accel_s,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "machine": platform.machine(),
        "cpu_count": cores,
        "jax": jax.__version__,
        "load_avg": os.getloadavg(),
        "runs": [],
    }

    def record(rec):
        rec["per_s_cpu"] = rec["num_envs"] / (rec["cpu_s"] / cores)  # CPU seconds spread on cores
        print(json.dumps(rec), flush=True)
        results["runs"].append(rec)

    gcfg = GridSensorConfig()
    for n_envs in args.num_envs:
        lay, pos, yaw = (jnp.asarray(x) for x in free_poses(host, n_envs, seed=args.seed))
        scanned = jnp.zeros((n_envs, k, v), bool)
        active = jnp.ones((n_envs, k), bool)
        variants = {"default": gcfg.ray} | (SWEEP if args.sweep else {})
        runs = [(n, r, m) for m in args.sampling for n, r in variants.items()]
        for name, ray, sampling in runs:
            cfg = dataclasses.replace(gcfg, ray=ray, sampling=sampling)

            def fan(lay, pos, yaw, scanned, active, cfg=cfg):
                fn = jax.vmap(lambda *a: grid_sensor(bank, accel, *a, cfg).grid)
                return fn(lay, pos, yaw, scanned, active)

            def resolved(lay, pos, yaw, active, cfg=cfg):
                body = jnp.asarray(cfg.body_dirs())

                def one(la, p, y, a):
                    r = bank.info.sensor_radius
                    return cast_rays(bank, accel, la, p, body, r, a, cfg.ray, yaw=y).resolved

                return jax.vmap(one)(lay, pos, yaw, active)

            rec = {"what": "fan", "variant": name, "sampling": sampling, "num_envs": n_envs}
            rec |= timed(fan, (lay, pos, yaw, scanned, active), args.repeats)
            rec["env_fans_per_s"] = n_envs / rec["run_s"]
            ok = np.asarray(jax.jit(resolved)(lay, pos, yaw, active))
            rec["unresolved_frac"] = float(1 - ok.mean())  # budgets are static: what they cost
            record(rec)
        if args.naive:

            def base(lay, pos, yaw):
                def one(la, p, y):
                    return naive_fan(bank, la, p, y, gcfg, args.naive_step)

                return jax.vmap(one)(lay, pos, yaw)

            rec = {
                "what": "fan",
                "variant": f"naive_fixed_step_{args.naive_step}m",
                "num_envs": n_envs,
            }
            rec |= timed(base, (lay, pos, yaw), args.repeats)
            rec["env_fans_per_s"] = n_envs / rec["run_s"]
            record(rec)
        if not args.no_scanner:
            # Drones 1-3 m beside an object, facing it, so that the scanner sphere holds voxels.
            lay_s, pos_s, yaw_s = (
                jnp.asarray(x) for x in object_view_poses(host, n_envs, args.seed)
            )
            keys = jax.random.split(jax.random.PRNGKey(args.seed), n_envs)
            for variant in ("sphere", "bigscanner"):
                scfg = ScannerConfig(variant=variant)

                def scanner(lay, pos, yaw, scanned, active, keys, scfg=scfg):
                    fn = jax.vmap(lambda *a: scan(bank, accel, *a, scfg))
                    return fn(lay, pos, yaw, scanned, active, keys)

                sargs = (lay_s, pos_s, yaw_s, scanned, active, keys)
                rec = {"what": "scan", "variant": variant, "num_envs": n_envs}
                rec |= timed(scanner, sargs, args.repeats)
                rec["scans_per_s"] = n_envs / rec["run_s"]
                rec["mean_newly_scanned"] = float(
                    np.asarray(jax.jit(scanner)(*sargs)[1]).sum(-1).mean()
                )
                record(rec)

    out = args.out or os.path.join(
        os.path.dirname(os.path.abspath(__file__)),
        "results",
        f"sensors_{jax.default_backend()}_{scene}.json",
    )
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump(results, f, indent=1)
    print(f"saved {out}")


if __name__ == "__main__":
    main()
