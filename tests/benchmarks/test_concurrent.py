"""``benchmarks/bench_concurrent.py``: copies of ``bench_train.py`` time their updates together."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_concurrent.py"
TOY = ["--toy", "--toy-workloads", "toy", "--num-envs", "64", "--rollout", "16"]
TOY += ["--minibatch", "256", "--epochs", "1", "--hidden-units", "16", "--chunk", "10"]


def test_two_copies_time_the_same_window(tmp_path):
    out = tmp_path / "bc.json"
    cmd = [sys.executable, str(SCRIPT), "--copies", "2", "--out", str(out), "--", *TOY]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rec = json.loads(out.read_text())
    (row,) = rec["rows"]
    copies = [c["results"][0] for c in rec["copies"]["2"]]
    assert row["copies"] == 2 and len(copies) == 2
    # The copies compiled apart, then the barrier lined up their first timed calls.
    starts = [c["timed_window_unix_s"][0] for c in copies]
    ends = [c["timed_window_unix_s"][1] for c in copies]
    assert max(starts) - min(starts) < 0.5, starts
    assert all(c["barrier_wait_s"] is not None for c in copies)
    # The aggregate: every timed env step of both copies over the union of their windows.
    steps = sum(len(c["chunk_wall_s"]) * 10 * 64 * 16 for c in copies)
    assert row["timed_steps"] == steps
    assert row["aggregate_steps_per_s"] == pytest.approx(steps / (max(ends) - min(starts)), 1e-3)
    assert 0 <= row["overlap"] <= 1
    assert "--warmup 1" not in rec["argv"]  # added per copy, not to the summary's command
    assert all(len(c["chunk_wall_s"]) == 2 for c in copies)  # bench_train's default repeats


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--copies", "0"], "--copies must be >= 1 each"),
        (["--mem-fraction", "1.5"], "--mem-fraction must be in (0, 1]"),
        (["--", "--toy", "--out", "x.json"], "set by bench_concurrent itself"),
    ],
)
def test_bad_input_is_one_line(args, expected):
    proc = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True)
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert expected in last, proc.stderr
