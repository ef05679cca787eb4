"""``experiments/REPORT.md`` from the committed result files alone (no GPU, no training).

One table per thesis table: for each row, our mean and 95 % interval over seeds beside the
thesis' number, in the thesis' columns; then the ablations of the proposed method, each as the
difference of its mean from the full method's. Regenerating from the same result files gives the
same text byte for byte (no clock, no randomness).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from octovox_jax.experiments import stats
from octovox_jax.experiments.claims import claims_section
from octovox_jax.experiments.rows import ROWS, profile_named, tables
from octovox_jax.experiments.runner import (
    LOGGED_UPDATES,
    is_default_results,
    missing_evaluations,
    repo_relative,
)

# (column title, our metric key, thesis key, digits)
COLUMNS = {
    "length": ("Episode Length %", "episode_length_pct", "episode_length_pct", 0),
    "objects": ("Objects Scanned", "objects_scanned", "objects_scanned", 2),
    "sd": ("SD (episodes)", "objects_scanned_sd", "objects_scanned_sd", 2),
    "leaves": ("Leaf Nodes Visited", "leaves_visited", "leaves_visited", 1),
    "leaves_pct": ("Leaf Nodes Visited %", "leaves_visited_pct_thesis", "leaves_visited_pct", 2),
    "volume": ("Visited Volume (thesis m^3)", "visited_volume_thesis", "visited_volume", 0),
    "f1_thesis": ("F1 (thesis fit)", "f1_thesis", "f1", 2),
    "f1": ("F1 (ours)", "f1", None, 2),
    "collisions": ("Collisions", "collisions", None, 2),
}
# The columns each thesis table reports (ours beside them; collisions are always shown).
_OBJECTS = ("length", "objects", "sd", "leaves", "collisions")
_OCTREE = ("length", "leaves", "leaves_pct", "volume", "collisions")
_MIXED = ("length", "objects", "f1_thesis", "f1", "volume", "collisions")
TABLE_COLUMNS = {
    "4.1": _OBJECTS,
    "4.2": _OBJECTS,
    "4.3": _OCTREE,
    "4.4": _OCTREE,
    "4.5": _MIXED,
    "4.9": ("objects", "sd", "leaves", "volume", "collisions"),
    "4.11": _MIXED,
    "4.12": _MIXED,
}
# DARPA columns: (title, key, digits) per test.
DARPA_COLUMNS = {
    "obj-goal": (
        ("Time to Goal #1", "time_to_goal_1", 0),
        ("#2", "time_to_goal_2", 0),
        ("#3", "time_to_goal_3", 0),
        ("Avg. Time to Goal", "avg_time_to_goal", 0),
        ("Avg. s/m", "avg_s_per_m", 1),
        ("Goals Reached", "goals_reached", 2),
    ),
    "env-goal": (
        ("TTC 10%", "ttc_10", 0),
        ("TTC 20%", "ttc_20", 0),
        ("TTC 30%", "ttc_30", 0),
        ("TTC 100%", "ttc_100", 0),
        ("Final Coverage %", "final_coverage_pct", 1),
    ),
}
DARPA_TABLES = {"4.7": "obj-goal", "4.8": "env-goal"}
# The metric each table's plot shows: (our key, thesis key, axis label).
PLOT_METRIC = {
    "4.1": ("objects_scanned", "objects_scanned", "objects scanned per episode"),
    "4.2": ("objects_scanned", "objects_scanned", "objects scanned per episode"),
    "4.3": ("leaves_visited", "leaves_visited", "octree leaves visited per episode"),
    "4.4": ("leaves_visited", "leaves_visited", "octree leaves visited per episode"),
    "4.5": ("f1_thesis", "f1", "F1 (thesis fit)"),
    "4.9": ("objects_scanned", "objects_scanned", "objects scanned per episode"),
    "4.10": ("leaves_visited", "leaves_visited", "octree leaves visited per episode"),
    "4.11": ("objects_scanned", "objects_scanned", "objects scanned per episode"),
    "4.12": ("objects_scanned", "objects_scanned", "objects scanned per episode"),
    "4.7": ("avg_time_to_goal", "avg_time_to_goal", "avg. time to goal (s)"),
    "4.8": ("ttc_30", "ttc_30", "time to 30 % coverage (s)"),
}


def load_results(results_dir: str | Path) -> dict[str, dict]:
    """Every ``<row>.json`` under ``results_dir``, by row name (sorted). Seed slices
    (``<row>.seeds-A-B.json``) are parts of a row: a row whose slices are not all done yet is
    shown from the slices it has, marked incomplete (``runner.slices_so_far``)."""
    from octovox_jax.experiments.runner import slices_so_far

    out = {}
    for p in sorted(Path(results_dir).glob("*.json")):
        if ".seeds-" not in p.stem:
            out[p.stem] = json.loads(p.read_text())
    for name in sorted({p.name.split(".seeds-")[0] for p in Path(results_dir).glob("*.seeds-*")}):
        if name in ROWS and name not in out:
            r = slices_so_far(ROWS[name], Path(results_dir))
            if r is not None:
                out[name] = r
    return dict(sorted(out.items()))


def status_note(r: dict) -> str:
    """What keeps a result from counting, for its label: training cut off, seeds not yet run."""
    notes = []
    inc = r.get("incomplete")
    if inc:
        for p in inc["partial_seeds"]:
            notes.append(
                f"seed {p['seed']} cut off at {p['env_steps'] / 1e6:.1f}M of "
                f"{r['total_steps'] / 1e6:.0f}M steps"
            )
        if inc["missing_seeds"]:
            missing = ", ".join(map(str, inc["missing_seeds"]))
            notes.append(f"{r['seeds']} of {inc['of_seeds']} seeds: seed(s) {missing} not run yet")
    elif r.get("partial"):
        steps_done = min((t.get("env_steps") or 0) for t in r["train"]) if r["train"] else 0
        notes.append(f"partial: {steps_done / 1e6:.1f}M of {r['total_steps'] / 1e6:.0f}M steps")
    return f" ({'; '.join(notes)})" if notes else ""


def _cell(s: dict | None, digits: int) -> str:
    if not s or s.get("mean") is None:
        return "-"
    m = f"{s['mean']:.{digits}f}"
    if s.get("lo") is None:
        return f"{m} (n={s.get('n', 1)})"
    return f"{m} [{s['lo']:.{digits}f}, {s['hi']:.{digits}f}]"


def _thesis(v: Any, digits: int) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def row_table(results: list[dict], steps: str = "1000", columns=tuple(COLUMNS)) -> str:
    """A markdown table: per row and column, ours (mean [95 % CI], n seeds) | thesis."""
    cols = [COLUMNS[c] for c in columns]
    head = ["Row", "Seeds"]
    for title, _, tkey, _ in cols:
        head.append(title)
        if tkey is not None:
            head.append("thesis")
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in results:
        summ = r["summary"].get(steps)
        label = r.get("label", f"`{r['row']}`")
        if summ is None and steps == "1000" and r["eval"]:
            # A row evaluated at other lengths only: its first, marked.
            first = next(iter(r["eval"]))
            summ, label = r["summary"][first], f"{label} ({first} decisions)"
        if summ is None:
            continue
        label += status_note(r)
        cells = [label, str(r["seeds"])]
        for _, key, tkey, digits in cols:
            cells.append(_cell(summ.get(key), digits))
            if tkey is not None:
                cells.append(_thesis(r["thesis"].get(tkey), digits))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# The thesis' statistic (the running counts as its Unity agents logged them, averaged):
# (title, our key, thesis key, digits). Ours twice: in the evaluation and in the last updates
# of training (the thesis' tables come from its training runs' logs).
LOGGED_COLUMNS = (
    ("Objects Scanned", "objects_scanned_logged", "objects_scanned", 2),
    ("Leaf Nodes Visited", "leaves_visited_logged", "leaves_visited", 1),
    ("Visited Volume (thesis m^3)", "visited_volume_logged", "visited_volume", 0),
    ("F1 (thesis fit)", "f1_thesis_logged", "f1", 2),
)


# Logged columns that count leaves (Unity's count; * marks training values of runs that logged
# only ours).
LEAF_KEYS = ("leaves_visited_logged", "visited_volume_logged", "f1_thesis_logged")


def logged_table(results: list[dict], steps: str = "1000") -> str | None:
    """Per row, the thesis' statistic of objects, leaves, volume and F1: ours in the evaluation,
    ours over the last updates of training, the thesis'. None if no row has it."""
    head = ["Row", "Seeds"]
    for title, _, _, _ in LOGGED_COLUMNS:
        head += [f"{title}: eval", "training", "thesis"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    shown = 0
    for r in results:
        ev = r["summary"].get(steps) or {}
        tr = r["summary"].get("logged_in_training") or {}
        if not any(k in ev or k in tr for _, k, _, _ in LOGGED_COLUMNS):
            continue
        shown += 1
        cells = [r.get("label", f"`{r['row']}`") + status_note(r), str(r["seeds"])]
        ours_count = "ours" in tr.get("leaves_counted_by", [])
        for _, key, tkey, digits in LOGGED_COLUMNS:
            train_cell = _cell(tr.get(key), digits)
            if ours_count and key in LEAF_KEYS and train_cell != "-":
                train_cell += " *"
            cells += [
                _cell(ev.get(key), digits),
                train_cell,
                _thesis(r["thesis"].get(tkey), digits),
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) if shown else None


def darpa_table(entries: list[dict], test: str) -> str:
    """Ours (mean over seeds [95 % CI]) | thesis for each DARPA column of ``test``."""
    head = ["Row", "Seeds"]
    for title, _, _ in DARPA_COLUMNS[test]:
        head += [title, "thesis"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for e in entries:
        d = e["darpa"][test]
        thesis = e["darpa_thesis"].get(test, {})
        cells = [e["label"], str(len(d["per_seed"]))]
        for _, key, digits in DARPA_COLUMNS[test]:
            cells += [_cell(d["summary"].get(key), digits), _thesis(thesis.get(key), digits)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _per_seed(r: dict, key: str, steps: str = "1000") -> list[float]:
    ev = r["eval"].get(steps)
    return [] if ev is None else [s[key] for s in ev["per_seed"] if key in s]


def ablation_table(results: dict[str, dict]) -> str:
    """Each ablation's objects scanned and visited volume beside its base row's: the base's value
    per seed (one seed's ablation is only a measured effect outside that spread) and the
    difference of means with Welch's 95 % interval over seeds."""
    lines = [
        "| Ablation | what it changes | Objects Scanned | base per seed | vs base "
        "| Visited Volume | base per seed | vs base |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        base = r.get("ablation_of")
        if not base or base not in results:
            continue
        b = results[base]
        cells = [f"`{name}`", r.get("note", "")]
        for key, digits in (("objects_scanned", 2), ("visited_volume_thesis", 0)):
            cells.append(_cell(r["summary"]["1000"].get(key), digits))
            seeds = [t["seed"] for t in b.get("train", [])]
            cells.append(
                ", ".join(
                    f"{v:.{digits}f} (seed {s})"
                    for v, s in zip(_per_seed(b, key), seeds, strict=False)
                )
                or "-"
            )
            d = stats.diff_ci(_per_seed(r, key), _per_seed(b, key))
            if d["diff"] is None:
                cells.append("-")
            elif d["lo"] is None:
                cells.append(f"{d['diff']:+.{digits}f}")
            else:
                cells.append(
                    f"{d['diff']:+.{digits}f} [{d['lo']:+.{digits}f}, {d['hi']:+.{digits}f}]"
                )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_entries(results: dict[str, dict], table: str) -> list[dict]:
    """The result of each row of a thesis table that has one, labelled by the row and carrying
    the row's current thesis numbers as that table prints them (a ``same_as`` row shows its
    source row's result)."""
    out = []
    for row in ROWS.values():
        if row.ablation_of or table not in row.tables:
            continue
        r = results.get(row.same_as or row.name)
        if r is None:
            continue
        label = f"`{row.name}`" + (f" (= `{row.same_as}`)" if row.same_as else "")
        out.append(
            {
                **r,
                "label": label,
                "thesis": row.thesis_for(table),
                "darpa_thesis": row.darpa_thesis_numbers,
            }
        )
    return out


def table_groups() -> list[tuple[str, ...]]:
    """The thesis tables in order, those with the very same rows (4.9 and 4.10) merged."""
    groups: list[tuple[str, ...]] = []
    members = {
        t: [r.name for r in ROWS.values() if not r.ablation_of and t in r.tables] for t in tables()
    }
    for t in tables():
        if groups and members[groups[-1][-1]] == members[t]:
            groups[-1] = groups[-1] + (t,)
        else:
            groups.append((t,))
    return groups


def _profile(record: dict) -> str:
    """The reward profile a result trained (or, for a baseline, was scored) with."""
    named = profile_named(record.get("train_args") or (), record.get("env_overrides") or {})
    return named or "not recorded"


def profiles_line(results: dict[str, dict]) -> str:
    """One sentence: which reward profile the results trained with (rows named where a profile
    has three or fewer); ``docs/rewards.md`` says why train.py's default is ``unity``."""
    by: dict[str, list[str]] = {}
    for name in sorted(results):
        by.setdefault(_profile(results[name]), []).append(name)
    if not by:
        return "No row has a result yet."
    parts = [
        f"`{p}` ({len(names)} row{'s' if len(names) != 1 else ''}"
        + (": " + ", ".join(f"`{n}`" for n in names) if len(names) <= 3 else "")
        + ")"
        for p, names in sorted(by.items(), key=lambda kv: -len(kv[1]))
    ]
    return (
        "Reward profile of the results (`train.py --reward-profile`, `docs/rewards.md`): "
        + ", ".join(parts)
        + "."
    )


def _results_flag(results_dir: str | Path) -> str:
    """`` --results DIR`` for a folder other than the matrix's, else ``""``."""
    return "" if is_default_results(results_dir) else f" --results {repo_relative(results_dir)}"


def render(results_dir: str | Path, plots: bool = True) -> str:
    """The whole REPORT.md text (with links to the plots ``plot_tables`` writes for it)."""
    results = load_results(results_dir)
    parts = [
        "# Reproduction report",
        "",
        f"Generated by `python -m octovox_jax.experiments report{_results_flag(results_dir)}` "
        f"from `{repo_relative(results_dir)}/*.json` alone; every number below is in those files, "
        "with the command and the device that "
        "produced it. Ours: mean over seeds [95 % Student-t interval over seeds] (n = seeds); "
        "each seed is evaluated over its row's episodes (100 unless the file says otherwise), "
        "episodes of 1000 decisions (100 s) unless marked. The SD column is the mean over seeds "
        "of the SD over episodes, as the thesis' SD is over episodes. DARPA times are seconds of "
        "simulated time, each seed's mean over the episodes that reached the goal or level "
        "(Goals Reached: the mean count of the three). Rows without a result file have not been "
        "run yet.",
        "",
        profiles_line(results),
        "",
        "## The thesis' claims",
        "",
        "A claim is held when every comparison's 95 % interval excludes 0 in the claimed "
        "direction, not held when one excludes 0 the other way, undecided otherwise (one seed "
        "gives no interval); partial rows (training cut off) and rows with seeds not yet run "
        "do not count.",
        "",
        claims_section(results),
        "",
    ]
    for group in table_groups():
        entries = table_entries(results, group[0])
        title = " and ".join(group)
        parts += [f"## Thesis Table{'s' if len(group) > 1 else ''} {title}", ""]
        if plots and _bars(results, group[0]):
            parts += [f"![Table {title}]({plot_path(group)})", ""]
        test = DARPA_TABLES.get(group[0])
        if test is not None:
            entries = [e for e in entries if test in (e.get("darpa") or {})]
            parts += [darpa_table(entries, test) if entries else "(no result yet)", ""]
            continue
        if not entries:
            parts += ["(no result yet)", ""]
            continue
        parts += [row_table(entries, columns=TABLE_COLUMNS.get(group[0], tuple(COLUMNS))), ""]
        logged = logged_table(entries)
        if logged is not None:
            parts += [
                "The thesis' statistic: its tables average the running counts its Unity agents "
                "logged every 60 decisions of training, not the counts at the end of an episode "
                "(`docs/reproduction.md`). Ours the same way, in the evaluation (every 60th "
                f"decision) and over the last {LOGGED_UPDATES} updates of training (every "
                "decision). Leaves are counted as Unity counted them (a leaf counts where the "
                "drone's rounded cell changes, `maps/unity_visits.py`); * marks training values "
                "of runs that logged only our count (the drone's leaf at every decision, about "
                "a third more on straight flights):",
                "",
                logged,
                "",
            ]
        long = [e for e in entries if "5000" in e["summary"]]
        if long:
            parts += [
                'Episodes of 5000 decisions (the other reading of the thesis\' "5,000 timesteps"):',
                "",
                row_table(long, "5000", TABLE_COLUMNS.get(group[0], tuple(COLUMNS))),
                "",
            ]
    if any(r.get("ablation_of") for r in results.values()):
        parts += [
            "## Ablations of the proposed method (one seed each unless stated)",
            "",
            ablation_table(results),
            "",
        ]
    missing = [n for n, r in ROWS.items() if not r.same_as and n not in results]
    if missing:
        parts += ["## Not run yet", "", ", ".join(f"`{n}`" for n in missing), ""]
    lacking = {
        n: missing_evaluations(ROWS[n], r)
        for n, r in results.items()
        if n in ROWS and not ROWS[n].same_as
    }
    lacking = {n: v for n, v in lacking.items() if v}
    if lacking:
        parts += [
            "## Evaluations not run yet",
            "",
            "Rows with a result that lacks some of the evaluations the row defines "
            "(`python -m octovox_jax.experiments evaluate` adds them from the row's policies):",
            "",
            *(f"- `{n}`: {', '.join(v)}" for n, v in lacking.items()),
            "",
        ]
    parts += ["## Where each number comes from", ""]
    for name, r in results.items():
        dev = r.get("device", "?")
        objs = _per_seed(r, "objects_scanned")
        seeds = [t.get("seed") for t in r.get("train", [])]
        if len(seeds) != len(objs) or None in seeds:
            seeds = list(range(r.get("first_seed", 0), r.get("first_seed", 0) + len(objs)))
        per_seed = (
            "; objects scanned per seed: "
            + ", ".join(f"{o:.2f} (seed {s})" for s, o in zip(seeds, objs, strict=True))
            if len(objs) > 1
            else ""
        )
        parts.append(
            f"- `{name}`{status_note(r)}: {dev}, finished {r.get('finished', '?')}{per_seed}; "
            + "; ".join(f"`{c}`" for c in r.get("commands", []))
        )
    return "\n".join(parts) + "\n"


def _bars(results: dict[str, dict], table: str) -> list[tuple[str, dict, float | None]]:
    """(row, our summary of the table's plot metric, thesis value) per row that has one."""
    key, tkey, _ = PLOT_METRIC.get(table, PLOT_METRIC["4.1"])
    test = DARPA_TABLES.get(table)
    bars = []
    for e in table_entries(results, table):
        if test is not None:
            d = (e.get("darpa") or {}).get(test)
            s, thesis = (d or {}).get("summary", {}).get(key), e["darpa_thesis"].get(test, {})
        else:
            # At 1000 decisions, or (as in the tables) the row's first evaluated length.
            length = "1000" if "1000" in e["summary"] else next(iter(e.get("eval") or {}), "")
            s, thesis = e["summary"].get(length, {}).get(key), e["thesis"]
        if s and s.get("mean") is not None:
            name = e["label"].strip("`").split("` (")[0]
            if status_note(e):  # seeds not yet run or training cut off: see the table
                name += " *"
            bars.append((name, s, thesis.get(tkey)))
    return bars


def plot_path(group: tuple[str, ...]) -> str:
    """A table group's plot, relative to the report."""
    return f"plots/table-{'-'.join(group)}.png"


def plot_tables(results_dir: str | Path, out_dir: str | Path) -> dict[str, Path]:
    """One bar plot per thesis table with results: our mean per row with its 95 % interval,
    the thesis' value marked. Returns table -> PNG path (deterministic files: no timestamps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = load_results(results_dir)
    out_dir = Path(out_dir)
    written = {}
    for group in table_groups():
        table = group[0]
        _, _, label = PLOT_METRIC.get(table, PLOT_METRIC["4.1"])
        bars = _bars(results, table)
        if not bars:
            continue
        fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(bars), 3.6), dpi=100)
        xs = range(len(bars))
        means = [b[1]["mean"] for b in bars]
        lows = [b[1]["lo"] if b[1].get("lo") is not None else b[1]["mean"] for b in bars]
        highs = [b[1]["hi"] if b[1].get("hi") is not None else b[1]["mean"] for b in bars]
        err = [
            [m - lo for m, lo in zip(means, lows, strict=True)],
            [hi - m for m, hi in zip(means, highs, strict=True)],
        ]
        ax.bar(xs, means, yerr=err, capsize=3, color="tab:blue", label="ours (95 % CI)")
        tx = [x for x in xs if bars[x][2] is not None]
        if tx:
            ax.scatter(
                tx, [bars[x][2] for x in tx], marker="D", color="tab:red", zorder=3, label="thesis"
            )
        ax.set_xticks(list(xs), [b[0] for b in bars], rotation=30, ha="right", fontsize=7)
        ax.set_ylabel(label)
        ax.set_title(f"Table {' and '.join(group)}")
        # Headroom above the tallest bar, error bar or thesis mark keeps the legend off them.
        # A narrow plot stacks the legend's two entries (more headroom), a wide one sets them
        # side by side.
        ncol = 2 if len(bars) >= 3 else 1
        top = max([*highs, *(bars[x][2] for x in tx), 0.0])
        if top > 0:
            ax.set_ylim(top=(1.35 if ncol == 2 else 1.6) * top)
        ax.legend(fontsize=7, loc="upper left", ncol=ncol)
        if any(b[0].endswith(" *") for b in bars):
            ax.set_xlabel("* incomplete (see the table)", fontsize=7)
        fig.tight_layout()
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / Path(plot_path(group)).name
        fig.savefig(path, metadata={"Software": None})
        plt.close(fig)
        written[table] = path
    return written


def write_report(results_dir: str | Path, out: str | Path) -> Path:
    """REPORT.md and its plots (``plots/`` beside it) from the result files."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_tables(results_dir, out.parent / "plots")
    out.write_text(render(results_dir))
    return out
