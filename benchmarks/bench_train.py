"""Training throughput end to end: env steps per second including the PPO update, compile apart.

Default workload: the real env, as ``python train.py --num-envs 2048`` trains it: a thesis agent
(``explorer-entropy-8``, with its Pathak ICM) on ``island-large`` with the default scene bank (256
layouts), the thesis' PPO (T = 64, minibatch 1024, 3 epochs, 2 x 256 units, "simple" encoder) and
the uint8 grid buffer. ``--toy`` runs the trainer's point-mass env instead (vector and grid
observations, with and without the ICM).

A training step is one env step of one env, counted over all envs as ML-Agents counts, with the
rollout, GAE and the epochs of minibatch updates included. Per env count it records: the scene
bank's build time, ``init`` (compile + run), the update chunk's compile time (``lower +
compile``) and XLA's memory analysis of it (argument, output and temporary bytes), the wall and
process-CPU time of each timed chunk (the machine may be shared: CPU time is the steadier number),
steps/s and steps per CPU-second, the peak RSS of the process after training, the bare env's
steps/s under random actions (``--env-only``) and, from the measured rate, how long 10 minutes
buys and how long the thesis' 30M-step budget takes. Results are printed and saved as JSON.

    JAX_PLATFORMS=cpu python benchmarks/bench_train.py                  # 2048 envs on this CPU
    python benchmarks/bench_train.py --num-envs 8192 32768 --repeats 3   # on a GPU
    python benchmarks/bench_train.py --toy --num-envs 64 256             # the toy workloads
    python benchmarks/bench_train.py --image-dtype float32 --memory-only # float32 buffer's bytes
    python benchmarks/bench_train.py --split                            # where an update goes

``--split`` also times the phases of one update, each compiled as a program of its own from the
trainer's own functions, on the state the timed updates left: the rollout (env steps, the policy
acting, the critic's values), the advantages (the ICM's intrinsic rewards, GAE), the epochs of
minibatch steps (the learner), and the learner again without the ICM's gradient steps; with
``--env-only`` the bare env's share of the rollout. Their sum is compared with the fused update
(XLA may overlap or fuse across the phases, so the sum can differ from it).

Saved to ``benchmarks/results/bench_train_<workload>_<backend>.json`` (``--out`` to change); the
command line is stored in the JSON (``argv``).
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import os
import platform
import resource
import sys
import time

import jax
import numpy as np
from suite import machine, profile, timing, workloads

from octovox_jax.app.args import PRESETS
from octovox_jax.rl.icm import ICMConfig
from octovox_jax.rl.networks import CONV_IMPLS, NetworkConfig, resolve_conv_impl
from octovox_jax.rl.optim import adam_init
from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer
from octovox_jax.rl.testing import PointMassConfig, PointMassEnv

RESULTS = os.path.join(os.path.dirname(__file__), "results")
THESIS_BUDGET = 30_000_000  # env steps of the thesis' runs
# The jax.named_scope labels of an update (rl/ppo.py, env/env.py, env/wrappers.py) a profile
# groups device time by.
PROFILE_SCOPES = (
    "rollout",
    "policy",
    "physics",
    "scanner",
    "octree",
    "reward",
    "metrics",
    "fan",
    "detector",
    "auto_reset",
    "advantages",
    "icm",
    "learner",
    "ppo",
)


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # Linux: kilobytes


def env_only_steps_per_s(env, num_envs: int, steps: int, repeats: int) -> dict:
    """Steps per second of the bare batched env under uniform random actions (no policy): the
    suite's ``workloads.env_steps`` at up to ``steps`` decisions per timed call."""
    budget = workloads.Budget(repeats=repeats, max_units=steps)
    row = workloads.env_steps(env, num_envs, budget)
    return {
        "env_only_compile_s": round(row["compile_s"], 2),
        "env_only_wall_s": [round(w, 3) for w in row["wall_s"]],
        "env_only_steps_per_s": round(row["rate_median"], 1),
        "env_only_steps_per_call": row["steps_per_call"],
    }


def memory_analysis(compiled) -> dict:
    """XLA's byte counts of a compiled program (what the device must hold to run it)."""
    try:
        m = compiled.memory_analysis()
    except (AttributeError, NotImplementedError, RuntimeError):
        return {}
    if m is None:
        return {}
    fields = (
        "argument_size_in_bytes",
        "output_size_in_bytes",
        "temp_size_in_bytes",
        "alias_size_in_bytes",
        "generated_code_size_in_bytes",
    )
    out = {f.replace("_size_in_bytes", "_gb"): round(getattr(m, f, 0) / 1e9, 3) for f in fields}
    out["total_gb"] = round(
        out["argument_gb"] + out["output_gb"] + out["temp_gb"] - out["alias_gb"], 3
    )
    return out


# train.py's field names -> this script's flags (the values of ``--preset``).
PRESET_FLAGS = {
    "num_envs": "num_envs",
    "rollout_length": "rollout",
    "minibatch_size": "minibatch",
    "conv_impl": "conv_impl",
    "fuse_bodies": "fuse_bodies",
}


def bench(name: str, env, cfg: PPOConfig, args, extra: dict) -> dict:
    trainer = PPOTrainer(env, cfg)
    hp = PPOHParams().as_arrays()
    out = {
        "workload": name,
        **extra,
        "num_envs": cfg.num_envs,
        "rollout_length": cfg.rollout_length,
        "samples_per_update": cfg.samples_per_update,
        "minibatch_size": cfg.minibatch_size,
        "num_epochs": cfg.num_epochs,
        "hidden_units": cfg.network.hidden_units,
        "conv_impl": resolve_conv_impl(cfg.network.conv_impl),
        "fuse_bodies": cfg.network.fuse_bodies,
        "num_layers": cfg.network.num_layers,
        "vis_encode_type": cfg.network.vis_encode_type,
        "icm": cfg.use_icm,
        "image_dtype": cfg.image_dtype,
        "observation_size": {k: list(v) for k, v in env.observation_size.items()},
        "updates_per_chunk": args.chunk,
        "preset": args.preset,
    }
    out["num_seeds"] = args.num_seeds
    t0 = time.perf_counter()
    if args.num_seeds > 1:  # seeds vmapped in one program, as train.py --num-seeds
        keys = jax.random.split(jax.random.PRNGKey(args.seed), args.num_seeds)
        runner = jax.block_until_ready(trainer.seeds_init_fn(keys))
        chunk = trainer.seeds_chunk_fn(args.chunk)
    else:
        runner = jax.block_until_ready(trainer.init_fn(jax.random.PRNGKey(args.seed)))
        chunk = trainer.chunk_fn(args.chunk)
    out["init_compile_and_run_s"] = round(time.perf_counter() - t0, 2)
    t0, c0 = time.perf_counter(), time.process_time()
    compiled = chunk.lower(runner, hp).compile()
    out["chunk_compile_s"] = round(time.perf_counter() - t0, 2)
    out["chunk_compile_cpu_s"] = round(time.process_time() - c0, 2)
    out["memory_analysis"] = memory_analysis(compiled)
    print(
        f"{name} B={cfg.num_envs}: compiled in {out['chunk_compile_s']:.1f} s; memory "
        f"{out['memory_analysis']}",
        flush=True,
    )
    if args.memory_only:
        return out
    wall, cpu = [], []
    for i in range(args.warmup + args.repeats):
        if i == args.warmup:  # timed calls start here, together with the other copies
            out["barrier_wait_s"] = barrier(args.barrier, args.barrier_count)
            out["timed_window_unix_s"] = [time.time()]
        t0, c0 = time.perf_counter(), time.process_time()
        runner, metrics = compiled(runner, hp)
        jax.block_until_ready((runner, metrics))
        if i >= args.warmup:
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        print(f"  call {i}: {time.perf_counter() - t0:.1f} s", flush=True)
    out["timed_window_unix_s"].append(time.time())
    steps = args.chunk * cfg.samples_per_update * args.num_seeds
    w, c = float(np.median(wall)), float(np.median(cpu))
    rate = steps / w
    out.update(
        chunk_wall_s=[round(x, 3) for x in wall],
        chunk_cpu_s=[round(x, 3) for x in cpu],
        train_steps_per_s=round(rate, 1),
        train_steps_per_cpu_s=round(steps / c, 1),
        peak_rss_gb_after_training=round(peak_rss_gb(), 3),
        last_episode_return=float(np.mean(np.asarray(metrics["episode/return"])[..., -1])),
        steps_in_10_min=int(rate * 600),
        thesis_budget_hours=round(THESIS_BUDGET / rate / 3600, 2),
    )
    if args.profile:
        out["profile"] = profile_update(compiled, runner, hp, steps, cfg.num_envs, args)
    if args.env_only:
        out.update(env_only_steps_per_s(env, cfg.num_envs, cfg.rollout_length, args.repeats))
    if args.split and args.num_seeds > 1:
        print("  --split times one seed's phases: skipped with --num-seeds > 1", flush=True)
    elif args.split:
        out["split"] = update_split(trainer, runner, hp, args)
        if args.env_only:
            env_s = cfg.samples_per_update / out["env_only_steps_per_s"]
            out["split"]["env_s"] = round(env_s, 4)
            out["split"]["acting_s"] = round(out["split"]["rollout_s"] - env_s, 4)
        out["split"]["update_s"] = round(w / args.chunk, 4)
        print_split(out["split"])
    print(
        f"{name:>8} B={cfg.num_envs:6d} T={cfg.rollout_length:3d} icm={cfg.use_icm!s:5} "
        f"compile {out['chunk_compile_s']:7.1f}s  {rate:>10,.0f} steps/s (per CPU-s "
        f"{out['train_steps_per_cpu_s']:,.0f})  peak RSS {out['peak_rss_gb_after_training']:.2f}"
        f" GB  30M steps: {out['thesis_budget_hours']:.2f} h",
        flush=True,
    )
    return out


_barriers_passed = [0]  # barrier() calls so far in this process (one per timed workload)


def barrier(folder: str | None, count: int, timeout_s: float = 1800.0) -> float | None:
    """Wait until ``count`` processes (this one included) have reached this point: each writes
    ``folder/<pid>.<k>.ready`` for its k-th barrier and polls the folder (``bench_concurrent.py``
    starts the copies; each timed workload has its own barrier). Returns the seconds waited, None
    without a folder."""
    if folder is None:
        return None
    k = _barriers_passed[0]
    _barriers_passed[0] += 1
    t0 = time.perf_counter()
    mark = os.path.join(folder, f"{os.getpid()}.{k}.ready")
    with open(mark + ".tmp", "w") as f:
        f.write(str(time.time()))
    os.replace(mark + ".tmp", mark)
    while sum(n.endswith(f".{k}.ready") for n in os.listdir(folder)) < count:
        if time.perf_counter() - t0 > timeout_s:
            sys.exit(
                f"error: --barrier {folder}: fewer than {count} copies ready after "
                f"{timeout_s:.0f} s"
            )
        time.sleep(0.01)
    return round(time.perf_counter() - t0, 2)


def profile_update(compiled, runner, hp, steps: int, num_envs: int, args) -> dict:
    """Device time of ``args.profile_calls`` update chunks per named scope (``suite.profile``);
    the trace is kept under ``args.profile``."""
    trace_dir = os.path.join(args.profile, f"B{num_envs}-S{args.num_seeds}")
    _, walls = profile.profile_calls(
        lambda r: compiled(r, hp)[0], runner, args.profile_calls, trace_dir
    )
    hlo = compiled.as_text()
    with gzip.open(os.path.join(trace_dir, "update.hlo.txt.gz"), "wt") as f:
        f.write(hlo)  # the op names behind the trace, for another look at it later
    out = profile.scope_times(trace_dir, hlo, PROFILE_SCOPES)
    out["trace_dir"] = trace_dir
    out["traced_call_wall_s"] = [round(w, 4) for w in walls]
    out["traced_steps_per_s"] = round(steps / float(np.median(walls)), 1)
    out["shares_top_level"] = profile.rollup(out["scopes"], 1)
    out["shares_two_levels"] = profile.rollup(out["scopes"], 2)
    print(f"  profile ({out['events']} device events, {out['device_s']:.3f} s):", flush=True)
    for name, share in out["shares_two_levels"].items():
        print(f"    {name:<28} {100 * share:5.1f} %", flush=True)
    return out


def update_phases(trainer: PPOTrainer, hp, rng) -> dict:
    """The phases of ``trainer.update`` as pure functions, with the keys ``update`` draws from
    ``rng`` (the runner's key), so that together they compute exactly one update:
    ``rollout(params, env_state) -> (env_state, rollout, metrics)``, ``advantages(runner,
    rollout) -> batch``, ``learn(runner, batch) -> ((params, opt_state, icm_params,
    icm_opt_state), aux)``; ``learn_with(other_trainer)`` is ``learn`` of another trainer."""
    _, k_rollout, k_learn = jax.random.split(rng, 3)

    def rollout(params, env_state):
        return trainer._rollout(params, env_state, k_rollout)

    def advantages(runner, ro):
        adv, ret = trainer._advantages(runner, ro, hp, {})
        return trainer._batch(ro, adv, ret)

    def learn_with(tr):
        def learn(runner, data):
            _, lr, beta, clip_eps = tr._schedules(runner.update_step, hp)
            return tr._learn(runner, data, k_learn, lr, beta, clip_eps, hp)

        return learn

    return dict(
        rollout=rollout, advantages=advantages, learn=learn_with(trainer), learn_with=learn_with
    )


def update_split(trainer: PPOTrainer, runner, hp, args) -> dict:
    """Wall and CPU seconds of one update's phases, each its own compiled program (median of
    ``args.repeats`` calls after one warm-up call), on the state ``runner``."""
    cfg = trainer.cfg
    phases = update_phases(trainer, hp, runner.rng)

    def timed(name, fn, *xs):
        compiled, compile_s = timing.compile_program(fn, *xs)
        result, wall, cpu = timing.time_calls(lambda _: compiled(*xs), None, args.repeats)
        out[f"{name}_s"] = round(float(np.median(wall)), 4)
        out[f"{name}_cpu_s"] = round(float(np.median(cpu)), 4)
        out[f"{name}_compile_s"] = round(compile_s, 2)
        print(f"  {name}: {out[f'{name}_s']:.3f} s a call (compile {compile_s:.1f} s)", flush=True)
        return result

    out: dict = {}
    _, ro, _ = timed("rollout", phases["rollout"], runner.params, runner.env_state)
    data = timed("advantages", phases["advantages"], runner, ro)
    timed("learn", phases["learn"], runner, data)
    if trainer.icm is not None:
        plain = PPOTrainer(trainer.env, dataclasses.replace(cfg, use_icm=False))
        no_icm = runner.replace(icm_params={}, icm_opt_state=adam_init({}))
        timed("learn_without_icm", phases["learn_with"](plain), no_icm, data)
        out["icm_learn_s"] = round(out["learn_s"] - out["learn_without_icm_s"], 4)
    out["sum_of_phases_s"] = round(out["rollout_s"] + out["advantages_s"] + out["learn_s"], 4)
    return out


def print_split(split: dict) -> None:
    total = split["update_s"]

    def part(name: str) -> str:
        return f"{split[name + '_s']:.2f} s ({100 * split[name + '_s'] / total:.0f} %)"

    rollout = part("rollout")
    if "env_s" in split:
        rollout += f" [env {part('env')}, acting {part('acting')}]"
    learn = part("learn")
    if "icm_learn_s" in split:
        learn += f" [ICM {part('icm_learn')}]"
    print(
        f"  update {total:.2f} s: rollout {rollout}, advantages {part('advantages')}, "
        f"learn {learn}; the phases alone sum to {split['sum_of_phases_s']:.2f} s",
        flush=True,
    )


def ppo_config(args, num_envs: int, use_icm: bool) -> PPOConfig:
    mb = min(args.minibatch, num_envs * args.rollout)
    return PPOConfig(
        num_envs=num_envs,
        rollout_length=args.rollout,
        minibatch_size=mb,
        num_epochs=args.epochs,
        total_steps=THESIS_BUDGET,
        network=NetworkConfig(
            hidden_units=args.hidden_units,
            num_layers=2,
            vis_encode_type="simple",
            conv_impl=args.conv_impl,
            fuse_bodies=args.fuse_bodies,
        ),
        use_icm=use_icm,
        icm=ICMConfig(fuse_encodings=args.fuse_bodies),
        image_dtype=args.image_dtype,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num-envs", type=int, nargs="+", default=[2048], help="env counts to time")
    ap.add_argument("--toy", action="store_true", help="the toy workloads instead of the real env")
    ap.add_argument(
        "--toy-workloads",
        nargs="+",
        default=["toy", "toy-grid", "toy-grid-icm"],
        choices=("toy", "toy-grid", "toy-grid-icm"),
        help="with --toy: which toy workloads (vector obs; grid obs; grid obs with the ICM)",
    )
    ap.add_argument("--agent", default="explorer-entropy-8")
    ap.add_argument("--scene", default="island-large")
    ap.add_argument("--num-layouts", type=int, default=None, help="scene bank size (default 256)")
    ap.add_argument("--rollout", type=int, default=64, help="T (ML-Agents time_horizon)")
    ap.add_argument("--minibatch", type=int, default=1024)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--hidden-units", type=int, default=256)
    ap.add_argument("--image-dtype", default="uint8", choices=("uint8", "bfloat16", "float32"))
    ap.add_argument(
        "--conv-impl",
        default="auto",
        choices=CONV_IMPLS,
        help="the encoders' convolutions: XLA convolutions (lax), patches @ kernel (matmul), or "
        "auto (matmul on the CPU, lax elsewhere)",
    )
    ap.add_argument(
        "--fuse-bodies",
        action="store_true",
        help="the actor's and critic's bodies as one vmapped program and the ICM's s and s' as one "
        "batch (train.py's --fuse-bodies)",
    )
    ap.add_argument("--chunk", type=int, default=1, help="updates per timed call")
    ap.add_argument("--warmup", type=int, default=0, help="untimed calls after compiling")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls")
    ap.add_argument("--env-only", action="store_true", help="also the bare env's steps/s")
    ap.add_argument("--memory-only", action="store_true", help="compile and analyse, no run")
    ap.add_argument(
        "--split",
        action="store_true",
        help="also time the update's phases as programs of their own",
    )
    ap.add_argument(
        "--num-seeds", type=int, default=1, help="seeds vmapped in one program (train.py's)"
    )
    ap.add_argument(
        "--profile",
        default=None,
        metavar="DIR",
        help="also trace --profile-calls chunks into DIR and report device time per named scope",
    )
    ap.add_argument("--profile-calls", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument(
        "--barrier",
        default=None,
        metavar="DIR",
        help="start the timed calls only once --barrier-count processes reached them "
        "(bench_concurrent.py)",
    )
    ap.add_argument("--barrier-count", type=int, default=1)
    ap.add_argument(
        "--preset",
        default="thesis",
        choices=tuple(PRESETS),
        help="train.py's --preset: its values become the defaults of the flags above",
    )
    preset = ap.parse_known_args()[0].preset
    ap.set_defaults(
        **{
            PRESET_FLAGS[name]: [value] if name == "num_envs" else value
            for name, value in PRESETS[preset].items()
        }
    )
    args = ap.parse_args()
    if args.barrier_count < 1:
        ap.error(f"--barrier-count must be >= 1, got {args.barrier_count}")
    if args.barrier is not None and not os.path.isdir(args.barrier):
        ap.error(f"--barrier {args.barrier}: not a folder")

    results = []
    if args.toy:
        grid_env = PointMassEnv(PointMassConfig(grid=True))
        toys = {
            "toy": (PointMassEnv(), False),
            "toy-grid": (grid_env, False),
            "toy-grid-icm": (grid_env, True),
        }
        for b in args.num_envs:
            for name in args.toy_workloads:
                env, icm = toys[name]
                results.append(
                    bench(name.removesuffix("-icm"), env, ppo_config(args, b, icm), args, {})
                )
    else:
        import octovox_jax
        from octovox_jax.env.wrappers import wrap_for_training

        overrides = {} if args.num_layouts is None else {"num_layouts": args.num_layouts}
        t0 = time.perf_counter()
        base = octovox_jax.make(args.agent, scene=args.scene, **overrides)
        t_bank = time.perf_counter() - t0
        env = wrap_for_training(base)
        extra = {
            "agent": args.agent,
            "scene": args.scene,
            "num_layouts": base.scene_info.num_layouts,
            "bank_build_s": round(t_bank, 2),
        }
        for b in args.num_envs:
            cfg = ppo_config(args, b, bool(base.config.agent.icm))
            results.append(bench("real", env, cfg, args, extra))

    backend = jax.default_backend()
    out = args.out or os.path.join(
        RESULTS, f"bench_train_{'toy' if args.toy else 'real'}_{backend}.json"
    )
    record = {
        "benchmark": "bench_train",
        "argv": " ".join(["python", "benchmarks/bench_train.py", *sys.argv[1:]]),
        "machine": f"{platform.machine()} {os.cpu_count()} cpus, {platform.processor() or '?'}",
        "load_average_at_end": list(os.getloadavg()),
        "jax": jax.__version__,
        "backend": backend,
        "devices": [str(d) for d in jax.devices()],
        "host": machine.describe_machine(),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        "results": results,
    }
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump(record, f, indent=1)
    print(f"saved {out}")


if __name__ == "__main__":
    main()
