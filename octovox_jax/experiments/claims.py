"""The thesis' claims, each tested on the committed results with a statistic over seeds.

A claim is one or more comparisons. A comparison takes one metric of two rows, one number per
seed each, and forms the difference of means with Welch's 95 % interval (``stats.diff_ci``); it
is *held* when the interval excludes 0 in the claimed direction, *not held* when it excludes 0 the
other way, *undecided* otherwise (and with one seed, where no interval exists), *not yet tested*
while either row lacks a result. A claim is held when all its comparisons are, not held when any
is not held, not yet tested while any is untested, else undecided. "Best of a group" claims compare
the row with every other row of the group.

The training rate (claim C6's second part) is measured once per row, not per seed: that comparison
is a ratio of rates on the same kind of device, held when the claimed row is faster.
"""

from __future__ import annotations

import dataclasses

from octovox_jax.experiments import stats
from octovox_jax.experiments.rows import ROWS


@dataclasses.dataclass(frozen=True)
class Comparison:
    """``row`` beats ``other`` on ``metric`` (larger, or smaller with ``lower_is_better``).

    ``source`` is "eval" (in-depth metrics at 1000 decisions), "darpa:obj-goal",
    "darpa:env-goal" or "rate" (training env steps per second).
    """

    row: str
    other: str
    metric: str
    source: str = "eval"
    lower_is_better: bool = False


@dataclasses.dataclass(frozen=True)
class Claim:
    key: str
    text: str
    tables: str
    comparisons: tuple[Comparison, ...]


def _best(row: str, others: tuple[str, ...], metric: str, **kw) -> tuple[Comparison, ...]:
    return tuple(Comparison(row, o, metric, **kw) for o in others)


CLAIMS = (
    Claim(
        "C1",
        "voxel-aware agents scan far more objects than blind ones",
        "4.1 vs 4.2",
        (
            Comparison("voxel-entropy++100-nospeed", "blind-agent-voxel", "objects_scanned"),
            Comparison("voxel++100-nospeed", "blind-agent-voxel", "objects_scanned"),
        ),
    ),
    Claim(
        "C2",
        "octree rewards make agents explore",
        "4.3 vs 4.4",
        (Comparison("octree-4", "random", "leaves_visited"),),
    ),
    Claim(
        "C3",
        "the entropy-modulated linger penalty helps: voxel-entropy++100-nospeed is the "
        "best of Table 4.1",
        "4.1",
        _best(
            "voxel-entropy++100-nospeed",
            ("voxel++100-nospeed", "voxel++100-nospeed-nolinger", "voxel++025"),
            "objects_scanned",
        ),
    ),
    Claim(
        "C4",
        "explorer-entropy-8 has the best F1 of the mixed agents and is the fastest in "
        "DARPA obj-goal",
        "4.5, 4.7",
        _best(
            "explorer-entropy-8",
            ("explorer-entropy-4", "explorer-entropy-16", "explorer-entropy-8-nolinger"),
            "f1_thesis",
        )
        + _best(
            "explorer-entropy-8",
            ("voxel-entropy++100-nospeed", "voxel++100-nospeed"),
            "avg_time_to_goal",
            source="darpa:obj-goal",
            lower_is_better=True,
        ),
    ),
    Claim(
        "C5",
        "the panoramic sensor beats the 55-degree camera",
        "4.11",
        (
            Comparison("explorer-8", "ev_smallcam.explorer-8", "objects_scanned"),
            Comparison("explorer-8", "ev_smallcam.explorer-8", "f1_thesis"),
        ),
    ),
    Claim(
        "C6",
        "PPO beats SAC at equal env steps and trains faster per step",
        "4.12",
        (
            Comparison("explorer-8", "explorer-8-sac", "objects_scanned"),
            Comparison(
                "voxel++100-nospeed-nolinger", "voxel++100-nospeed-nolinger-sac", "objects_scanned"
            ),
            Comparison(
                "octree-16-constrained-pigeon",
                "octree-16-constrained-pigeon-sac",
                "visited_volume_thesis",
            ),
            Comparison("explorer-8", "explorer-8-sac", "steps_per_s", source="rate"),
        ),
    ),
    Claim(
        "C7",
        "removing the min-speed penalty (-nospeed) helps",
        "4.1",
        (Comparison("voxel++100-nospeed", "voxel++100", "objects_scanned"),),
    ),
)


def _result(results: dict[str, dict], name: str) -> dict | None:
    row = ROWS.get(name)
    if row is not None and row.same_as:
        name = row.same_as
    r = results.get(name)
    return None if r is None or r.get("partial") or r.get("incomplete") else r


def per_seed(r: dict, metric: str, source: str = "eval") -> list[float]:
    """One value of ``metric`` per seed of a result (missing ones left out)."""
    if source == "eval":
        ev = r.get("eval", {}).get("1000")
        seeds = ev["per_seed"] if ev else []
    elif source.startswith("darpa:"):
        d = r.get("darpa", {}).get(source.split(":", 1)[1])
        seeds = d["per_seed"] if d else []
    elif source == "rate":
        s = (r.get("summary") or {}).get("train_steps_per_s") or {}
        return [] if s.get("mean") is None else [s["mean"]]
    else:
        raise ValueError(f"unknown comparison source {source!r}")
    return [s[metric] for s in seeds if s.get(metric) is not None]


def compare(results: dict[str, dict], c: Comparison) -> dict:
    """The comparison's difference (row minus other), interval and verdict."""
    a, b = _result(results, c.row), _result(results, c.other)
    if a is None or b is None:
        return {"diff": None, "lo": None, "hi": None, "verdict": "not yet tested"}
    if c.source == "rate":
        x, y = per_seed(a, c.metric, "rate"), per_seed(b, c.metric, "rate")
        if not x or not y:
            return {"diff": None, "lo": None, "hi": None, "verdict": "not yet tested"}
        ratio = x[0] / y[0]
        return {
            "diff": None,
            "ratio": ratio,
            "lo": None,
            "hi": None,
            "verdict": "held" if ratio > 1 else "not held",
        }
    d = stats.diff_ci(per_seed(a, c.metric, c.source), per_seed(b, c.metric, c.source))
    return {**d, "verdict": stats.verdict(d, expect_positive=not c.lower_is_better)}


def combine(verdicts: list[str]) -> str:
    """A claim's verdict from its comparisons' (module docstring)."""
    if any(v == "not held" for v in verdicts):
        return "not held"
    if any(v == "not yet tested" for v in verdicts):
        return "not yet tested"
    if all(v == "held" for v in verdicts):
        return "held"
    return "undecided"


def _fmt(x: dict) -> str:
    if x.get("ratio") is not None:
        return f"{x['ratio']:.2f}x the steps/s"
    if x.get("diff") is None:
        return "-"
    if x.get("lo") is None:
        return f"{x['diff']:+.3g} (one seed)"
    return f"{x['diff']:+.3g} [{x['lo']:+.3g}, {x['hi']:+.3g}]"


def claims_section(results: dict[str, dict]) -> str:
    """The report's claims table: one line per claim, its comparisons spelled out."""
    lines = [
        "| Claim | Tables | Verdict | Comparisons: row - other, difference of means "
        "[Welch 95 % interval] (verdict) |",
        "|---|---|---|---|",
    ]
    for claim in CLAIMS:
        parts, verdicts = [], []
        for c in claim.comparisons:
            x = compare(results, c)
            verdicts.append(x["verdict"])
            where = "" if c.source == "eval" else f" ({c.source.replace('darpa:', 'DARPA ')})"
            sign = ", lower is better" if c.lower_is_better else ""
            parts.append(
                f"`{c.row}` - `{c.other}` {c.metric}{where}{sign}: {_fmt(x)} ({x['verdict']})"
            )
        lines.append(
            f"| {claim.key}: {claim.text} | {claim.tables} | **{combine(verdicts)}** | "
            + "<br>".join(parts)
            + " |"
        )
    return "\n".join(lines)
