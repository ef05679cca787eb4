"""Training throughput of several training processes sharing one machine (one GPU).

One training process at ``train.py``'s 2048 envs leaves a GPU partly idle. This benchmark starts
N copies of ``bench_train.py`` together, each with 1/N of the device memory
(``XLA_PYTHON_CLIENT_MEM_FRACTION``). Each copy builds its env and compiles on its own, then
waits at a barrier, so that all copies time their updates in the same window. The aggregate rate
is every copy's timed env steps over the union of their timed windows. This is conservative:
a copy that finishes early leaves the others running alone. The overlap says how much of the
union all copies were running together. Every copy count runs in turn, so the one-copy row is
the same call's baseline.

    python benchmarks/bench_concurrent.py --copies 1 2 3 -- --agent voxel++100-nospeed \\
        --num-envs 2048 --repeats 5 --warmup 1
    python benchmarks/bench_concurrent.py --copies 1 2 -- --toy --num-envs 64   # anywhere

Everything after ``--`` goes to ``bench_train.py`` (copy i also gets ``--seed i``, and every copy
``--warmup 1`` unless given: the window starts at the first timed call). Each copy
writes its own JSON and log under a temporary folder. The summary, with every copy's record, is
saved to ``--out`` (default ``benchmarks/results/bench_concurrent_<backend>.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
FORWARD_FORBIDDEN = ("--out", "--barrier", "--barrier-count", "--seed")


def run_copies(n: int, forwarded: list[str], mem_fraction: float, work: str) -> list[dict]:
    """Start ``n`` copies of bench_train.py with a shared barrier, wait for all of them and
    return their result records (in copy order)."""
    barrier = os.path.join(work, f"barrier-{n}")
    os.makedirs(barrier)
    env = dict(os.environ, XLA_PYTHON_CLIENT_MEM_FRACTION=f"{mem_fraction / n:.3f}")
    procs = []
    for i in range(n):
        out = os.path.join(work, f"copies-{n}-{i}.json")
        log = open(os.path.join(work, f"copies-{n}-{i}.log"), "w")  # noqa: SIM115 (closed below)
        cmd = [
            sys.executable,
            os.path.join(HERE, "bench_train.py"),
            *forwarded,
            "--seed",
            str(i),
            "--barrier",
            barrier,
            "--barrier-count",
            str(n),
            "--out",
            out,
        ]
        procs.append(
            (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env), log, out)
        )
    records = []
    for i, (proc, log, out) in enumerate(procs):
        rc = proc.wait()
        log.close()
        if rc != 0:
            for other, _, _ in procs:
                other.kill()
            with open(log.name) as f:
                tail = f.read().strip().splitlines()[-5:]
            sys.exit(f"error: copy {i} of {n} exited with {rc}: " + " | ".join(tail))
        with open(out) as f:
            records.append(json.load(f))
    return records


def summarize(n: int, records: list[dict]) -> list[dict]:
    """Per workload (bench_train's result rows, the same in every copy): each copy's rate, the
    aggregate over the union of the timed windows and the share of it all copies overlapped."""
    rows = []
    for j, first in enumerate(records[0]["results"]):
        results = [r["results"][j] for r in records]
        starts = [r["timed_window_unix_s"][0] for r in results]
        ends = [r["timed_window_unix_s"][1] for r in results]
        steps = [
            len(r["chunk_wall_s"])
            * r["updates_per_chunk"]
            * r["samples_per_update"]
            * r["num_seeds"]
            for r in results
        ]
        union = max(ends) - min(starts)
        together = max(min(ends) - max(starts), 0.0)
        rows.append(
            {
                "copies": n,
                "workload": first["workload"],
                "agent": first.get("agent"),
                "num_envs": first["num_envs"],
                "num_seeds": first["num_seeds"],
                "icm": first["icm"],
                "per_copy_steps_per_s": [r["train_steps_per_s"] for r in results],
                "per_copy_compile_s": [r["chunk_compile_s"] for r in results],
                "timed_steps": int(sum(steps)),
                "union_window_s": round(union, 3),
                "overlap": round(together / union, 3) if union > 0 else 1.0,
                "aggregate_steps_per_s": round(sum(steps) / union, 1) if union > 0 else None,
            }
        )
    return rows


def main() -> None:
    argv = sys.argv[1:]
    forwarded = []
    if "--" in argv:
        k = argv.index("--")
        argv, forwarded = argv[:k], argv[k + 1 :]
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--copies", type=int, nargs="+", default=[1, 2], help="copy counts to time")
    ap.add_argument(
        "--mem-fraction",
        type=float,
        default=0.9,
        help="device memory shared out between the copies (XLA_PYTHON_CLIENT_MEM_FRACTION / N)",
    )
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if any(c < 1 for c in args.copies):
        ap.error(f"--copies must be >= 1 each, got {args.copies}")
    if not 0 < args.mem_fraction <= 1:
        ap.error(f"--mem-fraction must be in (0, 1], got {args.mem_fraction}")
    bad = [a for a in forwarded if a.split("=")[0] in FORWARD_FORBIDDEN]
    if bad:
        ap.error(f"set by bench_concurrent itself, not after '--': {', '.join(bad)}")
    if not any(a.split("=")[0] == "--warmup" for a in forwarded):
        # The window starts at the first timed call: a warm-up call keeps first-call costs
        # (buffer allocation, the first transfer) out of it.
        forwarded += ["--warmup", "1"]

    rows, copies = [], {}
    with tempfile.TemporaryDirectory(prefix="bench_concurrent-") as work:
        for n in args.copies:
            t0 = time.perf_counter()
            records = run_copies(n, forwarded, args.mem_fraction, work)
            copies[str(n)] = records
            for row in summarize(n, records):
                row["call_s"] = round(time.perf_counter() - t0, 1)
                rows.append(row)
                print(
                    f"{n} cop{'y' if n == 1 else 'ies'} {row['workload']:>8} "
                    f"B={row['num_envs']}: per copy "
                    + ", ".join(f"{x:,.0f}" for x in row["per_copy_steps_per_s"])
                    + f" steps/s; together {row['aggregate_steps_per_s']:,.0f} steps/s "
                    f"(overlap {100 * row['overlap']:.0f} %)",
                    flush=True,
                )
    base = {(r["workload"], r["num_envs"]): r for r in rows if r["copies"] == 1}
    for r in rows:
        b = base.get((r["workload"], r["num_envs"]))
        if b is not None and b["aggregate_steps_per_s"]:
            r["speedup_vs_one_copy"] = round(
                r["aggregate_steps_per_s"] / b["aggregate_steps_per_s"], 3
            )
    first = next(iter(copies.values()))[0]
    record = {
        "benchmark": "bench_concurrent",
        "argv": " ".join(["python", "benchmarks/bench_concurrent.py", *sys.argv[1:]]),
        "machine": f"{platform.machine()} {os.cpu_count()} cpus, {platform.processor() or '?'}",
        "load_average_at_end": list(os.getloadavg()),
        "jax": first["jax"],
        "backend": first["backend"],
        "devices": first["devices"],
        "host": first.get("host"),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        "mem_fraction": args.mem_fraction,
        "rows": rows,
        "copies": copies,
    }
    out = args.out or os.path.join(RESULTS, f"bench_concurrent_{first['backend']}.json")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        json.dump(record, f, indent=1)
    print(f"saved {out}")


if __name__ == "__main__":
    main()
