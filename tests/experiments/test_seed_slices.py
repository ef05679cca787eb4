"""Seed slices: a row's seeds trained and evaluated in separate calls, merged into one result."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import pytest
from scipy import stats as sp_stats

from octovox_jax.experiments import report, rows, runner
from octovox_jax.experiments.__main__ import main

REPO = Path(__file__).resolve().parents[2]
ROW = "explorer-entropy-8"


def _slice_record(row: rows.Row, start: int, objects: list[float]) -> dict:
    """A slice's result as ``run_row`` writes it, from the committed random-baseline evaluation
    (a real record's structure) with one seed per value of ``objects``."""
    base = json.loads((REPO / "experiments" / "results" / "random.json").read_text())
    part = row.seed_slice(start, start + len(objects))
    ev = base["eval"]["1000"]
    seeds_ev = copy.deepcopy(ev)
    seeds_ev["per_seed"] = [{**ev["per_seed"][0], "objects_scanned": o} for o in objects]
    seeds_ev["per_seed_sd"] = [ev["per_seed_sd"][0] for _ in objects]
    seeds_ev["per_episode"] = {
        k: [[o] * len(v[0]) if k == "objects_scanned" else v[0] for o in objects]
        for k, v in ev["per_episode"].items()
    }
    seeds_ev["checkpoint_steps"] = [30_000_000] * len(objects)
    train = [
        {"seed": part.first_seed + i, "steps_per_s": 1e5, "train_s": 300.0}
        for i in range(part.seeds)
    ]
    return {
        **{k: base[k] for k in ("table", "thesis", "note", "finished", "row_seconds")},
        "row": row.name,
        "agent": row.agent,
        "scene": row.scene,
        "total_steps": row.total_steps,
        "num_envs": row.num_envs,
        "baseline": None,
        "train_args": list(row.train_args),
        "env_overrides": dict(row.env_overrides),
        "ablation_of": None,
        "partial": False,
        "seeds": part.seeds,
        "first_seed": part.first_seed,
        "slice_of": part.slice_of,
        "commands": [f"slice {start}"],
        "device": f"gpu: card {start}",
        "train": train,
        "eval": {"1000": seeds_ev},
        "summary": runner.summarize_row(part, {"1000": seeds_ev}, train),
        "darpa": {},
    }


def _write(results: Path, row: rows.Row, start: int, objects: list[float], **change) -> None:
    rec = {**_slice_record(row, start, objects), **change}
    name = row.seed_slice(start, start + len(objects)).result_name
    (results / f"{name}.json").write_text(json.dumps(rec))


def test_slice_validation_names_and_train_command():
    row = rows.get_row(ROW)
    assert row.seeds == 3
    part = row.seed_slice(1, 3)
    assert (part.seeds, part.first_seed, part.slice_of) == (2, 1, 3)
    assert part.result_name == f"{ROW}.seeds-1-3"
    assert row.seed_slice(0, 3) is row  # the whole row is not a slice
    cmd = runner.train_command(part, Path("/tmp/x"), resume=False)
    assert cmd[cmd.index("--seed") + 1] == "1" and cmd[cmd.index("--num-seeds") + 1] == "2"
    assert runner.seed_dirs(part, Path("/r")) == [Path("/r/seed-0"), Path("/r/seed-1")]
    for bad in ((2, 2), (-1, 1), (0, 4)):
        with pytest.raises(ValueError, match="valid: A:B with 0 <= A < B <= 3"):
            row.seed_slice(*bad)
    with pytest.raises(ValueError, match="baseline"):
        rows.get_row("random").seed_slice(0, 1)


def test_slices_merge_once_they_cover_every_seed(tmp_path, capsys):
    row = rows.get_row(ROW)
    _write(tmp_path, row, 0, [1.0], row_seconds=360.0)
    assert runner.merge_slices(row, tmp_path) is None
    assert not runner.is_done(row, tmp_path)
    assert main(["status", "--results", str(tmp_path)]) == 0
    # The other two seeds at the slice's own rate and overhead: 2 x (30M steps / 1e5 steps/s
    # + 360 s of the call - 300 s of training) = 720 s.
    assert "seed slices done: 0:1 of 3 seeds; the other 2 seed(s) need ~12.0 min" in (
        capsys.readouterr().out
    )
    # A slice trained with another budget is not part of this row's result.
    _write(tmp_path, row, 1, [2.0, 4.0], total_steps=1000)
    assert runner.merge_slices(row, tmp_path, log=lambda s: None) is None
    _write(tmp_path, row, 1, [2.0, 4.0])
    out = runner.merge_slices(row, tmp_path, log=lambda s: None)
    assert out == tmp_path / f"{ROW}.json" and runner.is_done(row, tmp_path)
    r = json.loads(out.read_text())
    assert r["seeds"] == 3 and r["slices"] == [f"{ROW}.seeds-0-1.json", f"{ROW}.seeds-1-3.json"]
    assert [t["seed"] for t in r["train"]] == [0, 1, 2]
    assert r["device"] == "gpu: card 0 + gpu: card 1"
    ev = r["eval"]["1000"]
    assert [s["objects_scanned"] for s in ev["per_seed"]] == [1.0, 2.0, 4.0]
    assert [e[0] for e in ev["per_episode"]["objects_scanned"]] == [1.0, 2.0, 4.0]
    s = r["summary"]["1000"]["objects_scanned"]
    lo, hi = sp_stats.t.interval(0.95, 2, loc=7 / 3, scale=sp_stats.sem([1.0, 2.0, 4.0]))
    assert s["n"] == 3 and math.isclose(s["mean"], 7 / 3)
    assert math.isclose(s["lo"], lo) and math.isclose(s["hi"], hi)
    # The report shows the merged row, never a slice as a row of its own.
    assert set(report.load_results(tmp_path)) == {ROW}


def test_merge_summarizes_only_metrics_every_seed_has(tmp_path):
    """A slice evaluated by a newer evaluator (one more metric) still merges with older ones; the
    row's summary covers the metrics all seeds have, the newer seed keeps its extra one."""
    row = rows.get_row(ROW)
    _write(tmp_path, row, 1, [2.0, 4.0])
    newer = _slice_record(row, 0, [1.0])  # seed 0 rerun after the evaluator gained a metric
    newer["eval"]["1000"]["per_seed"][0]["metric_added_later"] = 0.5
    newer["summary"] = runner.summarize_row(row, newer["eval"], newer["train"])
    assert "metric_added_later" in newer["summary"]["1000"]
    (tmp_path / f"{ROW}.seeds-0-1.json").write_text(json.dumps(newer))
    r = json.loads(runner.merge_slices(row, tmp_path, log=lambda s: None).read_text())
    assert "metric_added_later" not in r["summary"]["1000"]
    assert r["summary"]["1000"]["objects_scanned"]["n"] == 3
    assert [s.get("metric_added_later") for s in r["eval"]["1000"]["per_seed"]] == [0.5, None, None]


def test_bad_seed_slice_is_one_line(tmp_path, capsys):
    for bad, msg in (("x", "must be A:B"), ("2:9", "valid: A:B with 0 <= A < B <= 3")):
        code = main(["run", ROW, "--seed-slice", bad, "--results", str(tmp_path)])
        err = capsys.readouterr().err.strip()
        assert code == 2 and msg in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_report_shows_slices_before_they_cover_the_row(tmp_path):
    row = rows.get_row(ROW)
    _write(tmp_path, row, 2, [0.0])
    # Seed 0: a partial slice, then the complete rerun of the same seed; a slice of another
    # training budget is left out.
    cut = _slice_record(row, 0, [5.0])
    cut["partial"] = True
    cut["train"][0]["env_steps"] = 28_049_408
    (tmp_path / f"{ROW}.seeds-0-1.json").write_text(json.dumps(cut))
    _write(tmp_path, row, 1, [9.0], total_steps=1000)
    r = report.load_results(tmp_path)[ROW]
    assert r["incomplete"] == {
        "missing_seeds": [1],
        "partial_seeds": [{"seed": 0, "env_steps": 28_049_408}],
        "of_seeds": 3,
    }
    assert r["partial"] and r["seeds"] == 2 and [t["seed"] for t in r["train"]] == [0, 2]
    assert [s["objects_scanned"] for s in r["eval"]["1000"]["per_seed"]] == [5.0, 0.0]
    assert r["summary"]["1000"]["objects_scanned"]["mean"] == 2.5
    note = report.status_note(r)
    assert "seed 0 cut off at 28.0M of 30M steps" in note and "seed(s) 1 not run yet" in note
    text = report.render(tmp_path, plots=False)
    assert f"`{ROW}`{note} | 2 |" in text
    assert "5.00 (seed 0), 0.00 (seed 2)" in text
    # Its bar in the table's plot is marked incomplete.
    assert [b[0] for b in report._bars(report.load_results(tmp_path), "4.5")] == [f"{ROW} *"]
    assert runner.merge_slices(row, tmp_path, log=lambda s: None) is None
    # Claims never count it.
    from octovox_jax.experiments.claims import _result

    assert _result(report.load_results(tmp_path), ROW) is None
    # Once seeds 0 and 1 are complete the slices merge and the row is no longer incomplete.
    _write(tmp_path, row, 0, [4.0])
    _write(tmp_path, row, 1, [2.0])
    assert runner.merge_slices(row, tmp_path, log=lambda s: None) is not None
    r = report.load_results(tmp_path)[ROW]
    assert "incomplete" not in r and not r["partial"]
    assert [b[0] for b in report._bars(report.load_results(tmp_path), "4.5")] == [ROW]
    assert [s["objects_scanned"] for s in r["eval"]["1000"]["per_seed"]] == [4.0, 2.0, 0.0]
    assert _result(report.load_results(tmp_path), ROW) == r
