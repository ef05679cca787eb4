"""Evaluation reports: JSON and CSV with every number, markdown tables in the thesis' layout.

Files of one evaluation (``write_result``), in its output folder:
    ``result.json``    settings, timing, every summary and every per-episode number
    ``summary.csv``    one row per summarized number: section, name, mean, std, min, max, n, of
    ``episodes.csv``   one row per episode, one column per per-episode number
    ``table.md``       the test's table (Table 4.7 / 4.8 layout, or the in-depth table) and the
                       list of every in-depth metric
    ``coverage.png``, ``map.png``  (``plots``)
A missing number (a goal never reached) is ``null`` in JSON, an empty field in CSV and ``-`` in
markdown, as in the thesis' tables; it is never written as zero.

Several evaluations of one test (``write_comparison``): ``comparison.{json,csv,md}`` with one row
per run.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from octovox_jax.eval.metrics import COVERAGE_LEVELS, NUM_GOALS


def to_jsonable(x: Any) -> Any:
    """NumPy/JAX values to JSON types; NaN and inf become None (missing). Keys starting with "_"
    (raw objects for the plots) are dropped."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items() if not str(k).startswith("_")}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if hasattr(x, "__array__") and not isinstance(x, (str, bytes)):
        a = np.asarray(x)
        if a.ndim == 0:
            return to_jsonable(a.item())
        return [to_jsonable(v) for v in a.tolist()]
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (np.floating,)):
        return to_jsonable(float(x))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def _fmt(v: float | None, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


def _mean(summary: dict, key: str) -> float | None:
    s = summary.get(key)
    return None if s is None else s["mean"]


def _pm(summary: dict, key: str, digits: int = 2) -> str:
    s = summary.get(key)
    if s is None or s["mean"] is None:
        return "-"
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f}"


# ------------------------------------------------------------------------------------ tables

OBJ_COLUMNS = (
    "Method",
    "Avg. Time to Goal #1",
    "Avg. Time to Goal #2",
    "Avg. Time to Goal #3",
    "Avg. Time to Goal",
    "Avg. Total Time",
    "Avg. s/m btw. Goals",
    "Avg. s/m (path flown)",
    "Reached #1/#2/#3",
    "Episodes",
)
ENV_COLUMNS = (
    ("Method",)
    + tuple(f"TTC {int(round(100 * lv))}%" for lv in COVERAGE_LEVELS)
    + ("Final Coverage %", "Episodes")
)
INDEPTH = (
    # (column, metric key, digits). The thesis' Tables 4.3-4.5 columns first, in their order
    # (episode length %, objects scanned, F1, leaf nodes visited and %, visited volume), then ours.
    ("Episode Length %", "episode_length_pct", 0),
    ("Total Objects Scanned", "objects_scanned", 2),
    ("F1-score (thesis fit)", "f1_thesis", 2),
    ("F1-score (ours)", "f1", 2),
    ("Octree Leaf Nodes Visited", "leaves_visited", 2),
    ("Octree Leaf Nodes Visited %", "leaves_visited_pct_thesis", 2),
    ("Visited Volume (m^3)", "visited_volume_thesis", 0),
    ("Visited Volume (true m^3)", "visited_volume_m3", 0),
    ("% Explored", "explored_pct", 1),
    ("Voxels Scanned", "voxels_scanned", 0),
    ("Return", "return", 2),
)


def table_row(result: dict) -> list[str]:
    """One row of the test's table (columns ``table_columns(result["test"])``)."""
    s = result["summary"]
    test = result["test"]
    n = result["episodes"]
    if test == "obj-goal":
        steps = np.asarray(result["per_episode"]["goal_step"])
        reached = "/".join(str(int((steps[:, i] >= 0).sum())) for i in range(steps.shape[1]))
        return [
            result["label"],
            *[_fmt(_mean(s, f"time_to_goal_{i}")) for i in range(1, NUM_GOALS + 1)],
            _fmt(_mean(s, "avg_time_to_goal")),
            _fmt(_mean(s, "total_time")),
            _fmt(_mean(s, "avg_s_per_m"), 2),
            _fmt(_mean(s, "avg_s_per_m_path"), 2),
            reached,
            str(n),
        ]
    if test == "env-goal":
        return [
            result["label"],
            *[_fmt(_mean(s, f"ttc_{int(round(100 * lv))}")) for lv in COVERAGE_LEVELS],
            _fmt(_mean(s, "final_coverage_pct")),
            str(n),
        ]
    m = result["metrics"]
    return [result["label"], *[_pm(m, key, d) for _, key, d in INDEPTH], str(n)]


def table_columns(test: str) -> tuple[str, ...]:
    if test == "obj-goal":
        return OBJ_COLUMNS
    if test == "env-goal":
        return ENV_COLUMNS
    return ("Method",) + tuple(c for c, _, _ in INDEPTH) + ("Episodes",)


def markdown(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    head = "| " + " | ".join(columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join([head, sep, *body]) + "\n"


def _caption(test: str) -> str:
    if test == "obj-goal":
        return (
            "DARPA obj-goal (layout of the thesis' Table 4.7). Times in simulated seconds (0.1 s "
            "per decision): time to goal #i is measured from goal #i-1 (the spawn for #1), "
            "averaged over the episodes that reached it; Avg. Time to Goal is the mean of the "
            "three intervals and Avg. Total Time the time at goal #3 (both only over episodes "
            "that reached all three); s/m is the time to a goal over its spawn distance from the "
            "drone's start (Unity's collectionMeters), the path-flown column the same time over "
            "the path flown between goals. '-': never reached."
        )
    if test == "env-goal":
        return (
            "DARPA env-goal (layout of the thesis' Table 4.8). Time to coverage (TTC) of the "
            "lower half of the volume, simulated seconds, averaged over the episodes that "
            "reached the level. '-': never reached."
        )
    return (
        "In-depth metrics, mean ± std over episodes, in the layout of the thesis' Tables 4.3-4.5: "
        "F1 (thesis fit) is 2 / (3.6 / objects + 724 / visited volume), a fit to Table 4.5; F1 "
        "(ours) the harmonic mean of the object and the true volume fractions; leaf nodes "
        "visited % is over the thesis environment's leaf count (docs/rewards.md)."
    )


def comparison_markdown(results: Sequence[dict]) -> str:
    """One table for several evaluations of the same test, one row per run."""
    test = results[0]["test"]
    if any(r["test"] != test for r in results):
        raise ValueError("a comparison needs results of one test")
    rows = [table_row(r) for r in results]
    return f"{_caption(test)}\n\n" + markdown(table_columns(test), rows)


def metrics_markdown(result: dict) -> str:
    """Every in-depth metric of one evaluation: mean, std, min, max, n."""
    rows = []
    for k, s in sorted(result["metrics"].items()):
        rows.append(
            [
                k,
                _fmt(s["mean"], 3),
                _fmt(s["std"], 3),
                _fmt(s["min"], 3),
                _fmt(s["max"], 3),
                f"{s['n']}/{s['of']}",
            ]
        )
    return markdown(("metric", "mean", "std", "min", "max", "n"), rows)


def test_markdown(result: dict) -> str:
    """The test's summary: every summarized number of the test (mean, std, n)."""
    rows = []
    for k, s in result["summary"].items():
        rows.append([k, _fmt(s["mean"], 2), _fmt(s["std"], 2), f"{s['n']}/{s['of']}"])
    return markdown(("number", "mean", "std", "n"), rows)


# ------------------------------------------------------------------------------------- files


def _per_episode_columns(result: dict) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {}
    for k, v in result["per_episode"].items():
        a = np.asarray(v)
        if a.ndim == 1:
            cols[k] = a
        else:
            for j in range(a.shape[1]):
                suffix = (
                    f"{int(round(100 * COVERAGE_LEVELS[j]))}" if k.startswith("ttc") else f"{j + 1}"
                )
                cols[f"{k}_{suffix}"] = a[:, j]
    for k, v in result["metrics_per_episode"].items():
        cols[f"metric/{k}"] = np.asarray(v)
    return cols


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    f = float(v)
    if not math.isfinite(f):
        return ""
    if f == int(f) and abs(f) < 1e15:
        return str(int(f))
    return repr(f)


def write_result(result: dict, out_dir: str | Path, plots: bool = True) -> list[Path]:
    """Write one evaluation's files (module docstring) and return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    p = out / "result.json"
    p.write_text(json.dumps(to_jsonable(result), indent=1))
    written.append(p)

    p = out / "summary.csv"
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        stats = ("mean", "std", "min", "max", "n", "of")
        w.writerow(["section", "name", *stats])
        for section, block in (("test", result["summary"]), ("metrics", result["metrics"])):
            for name, s in block.items():
                w.writerow([section, name, *[_csv_value(s[k]) for k in stats]])
    written.append(p)

    p = out / "episodes.csv"
    cols = _per_episode_columns(result)
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", *cols])
        for e in range(result["episodes"]):
            w.writerow([e, *[_csv_value(c[e]) for c in cols.values()]])
    written.append(p)

    p = out / "table.md"
    test = result["test"]
    parts = [
        f"# {result['label']}: {test} on {result['scene']}\n",
        f"agent `{result['agent']}`, {result['episodes']} episodes of at most "
        f"{result['max_steps']} decisions ({result['max_steps'] * result['decision_seconds']:.0f}"
        f" s), seed {result['seed']}, {result['num_layouts']} layouts, device "
        f"{result['device']}; {_fmt(result['timing']['decisions_per_second'], 0)} decisions/s "
        f"(after compilation).\n",
        comparison_markdown([result]),
    ]
    if result["summary"]:
        parts += ["\n## Every number of the test\n", test_markdown(result)]
    parts += ["\n## In-depth metrics\n", metrics_markdown(result)]
    p.write_text("\n".join(parts))
    written.append(p)

    if plots:
        from octovox_jax.eval import plots as plots_lib

        written += plots_lib.plot_result(result, out)
    return written


def write_comparison(results: Sequence[dict], out_dir: str | Path) -> list[Path]:
    """One table over several evaluations of the same test (``comparison.{json,csv,md}``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    test = results[0]["test"]
    cols = table_columns(test)
    rows = [table_row(r) for r in results]
    paths = []
    p = out / "comparison.md"
    p.write_text(comparison_markdown(results))
    paths.append(p)
    p = out / "comparison.csv"
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if c == "-" else c for c in r])
    paths.append(p)
    p = out / "comparison.json"
    p.write_text(
        json.dumps(
            to_jsonable(
                {
                    "test": test,
                    "runs": [
                        {
                            k: r[k]
                            for k in (
                                "label",
                                "agent",
                                "scene",
                                "run_dir",
                                "episodes",
                                "summary",
                                "metrics",
                            )
                        }
                        for r in results
                    ],
                }
            ),
            indent=1,
        )
    )
    paths.append(p)
    return paths
