"""Training logs: JSON lines, CSV, TensorBoard scalars and a one-line console progress.

Metric names are namespaced (``losses/*``, ``policy/*``, ``episode/*``, ``env/*``, ``icm/*``,
``time/*``), as CleanRL and ML-Agents group them. ``episode/*`` means are only meaningful for
updates in which some episode finished (``episode/count > 0``); other updates skip them (empty CSV
cells, no TensorBoard point).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

JSONL = "metrics.jsonl"
CSV = "metrics.csv"

# Console labels of the headline metrics, in order (the in-depth metrics first). "ep ..." columns
# are means per finished episode (``episode/*``); ``env/*`` in metrics.jsonl are per env step.
PROGRESS_METRICS = (
    ("episode/return", "ep return"),
    ("episode/objects_scanned", "ep objects"),
    ("episode/voxels_scanned", "ep voxels"),
    ("episode/leaves_visited", "ep leaves"),
    ("episode/collisions", "ep collisions"),
    ("episode/length", "ep len"),
    ("episode/reached", "ep reached"),  # the toy env's
    ("losses/value", "v_loss"),
    ("losses/entropy", "entropy"),
    ("policy/learning_rate", "lr"),
)
COLUMNS_LEGEND = (
    "columns: 'ep ...' = mean over the episodes finished in the update (episode/* in "
    "metrics.jsonl; env/* there are per env step); v_loss, entropy, lr = the update's"
)


class LogError(ValueError):
    """A run's log file cannot be read back (one line naming the file and the line)."""


def read_jsonl(path: str | os.PathLike) -> tuple[list[dict], bool]:
    """The rows of a ``metrics.jsonl`` and whether a torn last line (a killed write) was dropped.

    Raises:
        LogError: a line other than the last does not parse.
    """
    path = Path(path)
    lines = path.read_text(errors="replace").splitlines()
    rows, torn = [], False
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            if not isinstance(row, dict):
                raise ValueError("not an object")
        except ValueError as e:
            if i == len(lines) - 1:
                torn = True
                break
            raise LogError(f"{path}, line {i + 1}: not a JSON object ({e})") from e
        rows.append(row)
    return rows, torn


def per_update_rows(metrics: Mapping[str, np.ndarray]) -> list[dict[str, float]]:
    """Split stacked metrics (each f32[n] from ``PPOTrainer.run``) into one dict per update."""
    arrays = {k: np.asarray(v) for k, v in metrics.items()}
    n = len(next(iter(arrays.values()))) if arrays else 0
    rows = []
    for i in range(n):
        row = {k: float(v[i]) for k, v in arrays.items()}
        if row.get("episode/count", 1.0) == 0.0:
            row = {k: v for k, v in row.items() if not k.startswith("episode/")} | {
                "episode/count": 0.0
            }
        rows.append(row)
    return rows


class MetricsLogger:
    """Append metrics to ``<run_dir>/metrics.jsonl``, ``metrics.csv`` and, if available,
    TensorBoard (``<run_dir>/tb``)."""

    def __init__(self, run_dir: str | os.PathLike, tensorboard: bool = True):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._jsonl = open(self.run_dir / JSONL, "a")
        self._csv_file = None
        self._csv = None
        self._columns: list[str] | None = None
        self._tb = None
        if tensorboard:
            try:
                from tensorboardX import SummaryWriter
            except ImportError:  # optional at runtime; the JSON and CSV logs are the record
                SummaryWriter = None
            if SummaryWriter is not None:
                self._tb = SummaryWriter(str(self.run_dir / "tb"))

    def truncate(self, last_update: int) -> bool:
        """Drop the rows of updates after ``last_update`` (a resumed run logs them again) and a
        torn last line left by a kill; returns whether one was dropped.

        Raises:
            LogError: a line before the last one is not JSON (the file and line are named).
        """
        path = self.run_dir / JSONL
        rows, torn = read_jsonl(path)
        self._jsonl.close()
        kept = [r for r in rows if r.get("update", 0) <= last_update]
        _replace(path, "".join(json.dumps(r) + "\n" for r in kept))
        self._jsonl = open(path, "a")
        csv_path = self.run_dir / CSV
        if csv_path.is_file():
            with open(csv_path, newline="", errors="replace") as f:
                table = list(csv.reader(f))
            if table:
                head, body = table[0], table[1:]
                body = [
                    r
                    for r in body
                    if len(r) == len(head) and r[0].isdigit() and int(r[0]) <= last_update
                ]
                with open(csv_path.with_suffix(".csv.tmp"), "w", newline="") as f:
                    csv.writer(f).writerows([head, *body])
                os.replace(csv_path.with_suffix(".csv.tmp"), csv_path)
        return torn

    def _csv_writer(self, columns: Sequence[str]) -> csv.writer:
        if self._csv is None:
            path = self.run_dir / CSV
            if path.is_file() and path.stat().st_size > 0:
                with open(path, newline="") as f:
                    self._columns = next(csv.reader(f))[1:]  # keep a resumed run's header
                self._csv_file = open(path, "a", newline="")
                self._csv = csv.writer(self._csv_file)
            else:
                self._columns = list(columns)
                self._csv_file = open(path, "w", newline="")
                self._csv = csv.writer(self._csv_file)
                self._csv.writerow(["update", *self._columns])
        return self._csv

    def log(
        self, update: int, row: Mapping[str, float], columns: Sequence[str] | None = None
    ) -> None:
        """Record one update's metrics; the x axis is ``env_steps`` (ML-Agents' step).

        Args:
            update: the update's number (1-based).
            row: metric name -> value.
            columns: every metric name the run can log (the CSV header; default: ``row``'s).
        """
        step = int(row.get("env_steps", update))
        clean = {k: (v if math.isfinite(v) else None) for k, v in row.items()}
        self._jsonl.write(json.dumps({"update": update, **clean}) + "\n")
        cols = sorted(set(columns or ()) | set(row))
        writer = self._csv_writer(cols)
        writer.writerow(
            [update, *("" if clean.get(c) is None else clean[c] for c in self._columns)]
        )
        if self._tb is not None:
            for k, v in row.items():
                if k != "env_steps" and math.isfinite(v):
                    self._tb.add_scalar(k, v, step)

    def flush(self) -> None:
        self._jsonl.flush()
        if self._csv_file is not None:
            self._csv_file.flush()
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        self.flush()
        self._jsonl.close()
        if self._csv_file is not None:
            self._csv_file.close()
        if self._tb is not None:
            self._tb.close()


def _replace(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def format_duration(seconds: float) -> str:
    """``3725`` -> ``"1h02m"``, ``95`` -> ``"1m35s"``, ``7`` -> ``"7s"``."""
    if not math.isfinite(seconds):
        return "?"
    s = int(round(max(seconds, 0.0)))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def format_count(n: float) -> str:
    """``768`` -> ``"768"``, ``131072`` -> ``"131k"``, ``30e6`` -> ``"30.0M"``."""
    if n >= 1e9:
        return f"{n / 1e9:.2f}G"
    if n >= 1e6:
        return f"{n / 1e6:.2f}M"
    if n >= 1e4:
        return f"{n / 1e3:.0f}k"
    return f"{n:.0f}"


def progress_line(
    update: int,
    num_updates: int,
    env_steps: float,
    total_steps: int,
    steps_per_sec: float,
    row: Mapping[str, float],
    eta_s: float | None = None,
) -> str:
    """One console line: progress, throughput, ETA and the headline ``PROGRESS_METRICS``."""
    parts = [
        f"update {update}/{num_updates}",
        f"steps {format_count(env_steps)}/{format_count(total_steps)}",
        f"{steps_per_sec:,.0f} steps/s",
    ]
    if eta_s is not None:
        parts.append(f"ETA {format_duration(eta_s)}")
    for key, label in PROGRESS_METRICS:
        if key in row:
            parts.append(f"{label} {row[key]:.4g}")
    return " | ".join(parts)
