"""Start-up cost of a training run and of an evaluation with the scene bank as program arguments
(``octovox_jax.hoist``, the default) and embedded as constants (``OCTOVOX_HOIST=0``).

Each variant runs as its own process, alternately (A B A B ...), so the shared machine's load
drifts into both alike: ``train.py`` for ``--updates`` updates (its ``progress.json`` gives the
env build, compile and training times and the peak RSS), then one evaluation of that run
(``experiments.evaluate.evaluate_row``: its compile and rollout times). The trained numbers are
compared between the variants: they must be the same, bit for bit.

    JAX_PLATFORMS=cpu python benchmarks/bench_hoist.py                       # 64 envs, 2 updates
    python benchmarks/bench_hoist.py --num-envs 2048 --rollout-length 64 --minibatch-size 1024 \\
        --eval-episodes 100 --eval-steps 1000 --repeats 1                    # a GPU row's sizes

Saved to ``benchmarks/results/bench_hoist-<backend>.json`` (``--out`` to change), with the
command line (``argv``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from suite.machine import describe_machine

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "benchmarks", "results")

EVAL = """
import json, sys
from octovox_jax.experiments.evaluate import evaluate_row
r = evaluate_row([sys.argv[1]], agent=sys.argv[2], scene=sys.argv[3], episodes=int(sys.argv[4]),
                 max_steps=int(sys.argv[5]))
print("EVAL " + json.dumps({"compile_s": r["compile_seconds"], "seconds": r["seconds"],
                            "objects": [s["objects_scanned"] for s in r["per_seed"]],
                            "voxels": [s["voxels_scanned"] for s in r["per_seed"]]}))
"""


def one_run(args, hoist: str, out_dir: str) -> dict:
    """Train and evaluate once in fresh processes with ``OCTOVOX_HOIST=hoist``."""
    env = {**os.environ, "OCTOVOX_HOIST": hoist, "PYTHONUNBUFFERED": "1"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # a compile must compile
    steps = args.updates * args.num_envs * args.rollout_length
    cmd = [
        sys.executable,
        os.path.join(ROOT, "train.py"),
        "--agent", args.agent, "--scene", args.scene,
        "--num-envs", str(args.num_envs), "--total-steps", str(steps),
        "--rollout-length", str(args.rollout_length),
        "--minibatch-size", str(args.minibatch_size),
        "--out", out_dir, "--no-tensorboard",
    ]  # fmt: skip
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    wall = time.perf_counter() - t0
    with open(os.path.join(out_dir, "progress.json")) as f:
        prog = json.load(f)
    with open(os.path.join(out_dir, "metrics.jsonl")) as f:
        metrics = [json.loads(line) for line in f]
    t0 = time.perf_counter()
    ev = subprocess.run(
        [sys.executable, "-c", EVAL, out_dir, args.agent, args.scene,
         str(args.eval_episodes), str(args.eval_steps)],
        env=env, check=True, capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    eval_wall = time.perf_counter() - t0
    line = next(x for x in ev.stdout.splitlines() if x.startswith("EVAL "))
    return {
        "train_wall_s": round(wall, 2),
        "init_s": prog["init_s"],
        "compile_s": prog["compile_s"],
        "train_s": prog["train_s"],
        "peak_rss_gb": prog["peak_rss_gb"],
        "eval_wall_s": round(eval_wall, 2),
        "eval": json.loads(line[5:]),
        "_losses": [{k: v for k, v in m.items() if not k.startswith("time/")} for m in metrics],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", default="explorer-entropy-8")
    p.add_argument("--scene", default="island-large")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--rollout-length", type=int, default=16)
    p.add_argument("--minibatch-size", type=int, default=256)
    p.add_argument("--updates", type=int, default=2)
    p.add_argument("--eval-episodes", type=int, default=8)
    p.add_argument("--eval-steps", type=int, default=50)
    p.add_argument("--repeats", type=int, default=2, help="runs of each variant, alternately")
    p.add_argument("--out", help="JSON path (default benchmarks/results/bench_hoist-<backend>)")
    args = p.parse_args()
    rows: dict[str, list[dict]] = {"hoisted": [], "embedded": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for name, flag in (("hoisted", "1"), ("embedded", "0")):
                row = one_run(args, flag, os.path.join(tmp, f"{name}-{r}"))
                rows[name].append(row)
                print(
                    f"{name:9s} run {r}: build {row['init_s']:.1f} s, "
                    f"compile {row['compile_s']:.1f} s, peak RSS {row['peak_rss_gb']:.2f} GB, "
                    f"train wall {row['train_wall_s']:.1f} s; "
                    f"eval compile {row['eval']['compile_s']:.1f} s, "
                    f"eval wall {row['eval_wall_s']:.1f} s",
                    flush=True,
                )
    same = all(
        a["_losses"] == b["_losses"] and a["eval"]["objects"] == b["eval"]["objects"]
        and a["eval"]["voxels"] == b["eval"]["voxels"]
        for a in rows["hoisted"] for b in rows["embedded"]
    )  # fmt: skip
    print(f"same training metrics and evaluation in both variants: {same}")
    keys = ("init_s", "compile_s", "peak_rss_gb", "train_wall_s", "eval_wall_s")
    summary = {
        name: {k: float(np.median([r[k] for r in rs])) for k in keys}
        | {"eval_compile_s": float(np.median([r["eval"]["compile_s"] for r in rs]))}
        for name, rs in rows.items()
    }
    for k in summary["hoisted"]:
        a, b = summary["hoisted"][k], summary["embedded"][k]
        print(f"  {k:14s} hoisted {a:8.2f}   embedded {b:8.2f}   ratio {a / b:.2f}")
    import jax

    backend = jax.default_backend()
    out = args.out or os.path.join(RESULTS, f"bench_hoist-{backend}.json")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    for rs in rows.values():
        for r in rs:
            del r["_losses"]
    with open(out, "w") as f:
        json.dump(
            {
                "argv": sys.argv,
                "machine": describe_machine(),
                "args": vars(args),
                "same_results": same,
                "summary": summary,
                "runs": rows,
            },
            f,
            indent=1,
        )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
