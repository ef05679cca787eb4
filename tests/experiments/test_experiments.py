"""The experiment runner, its statistics and the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sp_stats

from octovox_jax.experiments import report, rows, runner, stats
from octovox_jax.experiments.__main__ import main

REPO = Path(__file__).resolve().parents[2]


def test_mean_ci_matches_scipy_t_interval():
    x = [1.9, 2.4, 1.2, 2.0]
    got = stats.mean_ci(x)
    lo, hi = sp_stats.t.interval(0.95, len(x) - 1, loc=np.mean(x), scale=sp_stats.sem(x))
    assert got["n"] == 4 and got["mean"] == pytest.approx(np.mean(x))
    assert (got["lo"], got["hi"]) == pytest.approx((lo, hi))
    one = stats.mean_ci([3.0])
    assert one["mean"] == 3.0 and one["lo"] is None and one["n"] == 1
    assert stats.mean_ci([])["mean"] is None


def test_diff_ci_matches_scipy_welch():
    a, b = [2.1, 1.8, 2.6, 2.2], [0.3, 0.4, 0.2]
    got = stats.diff_ci(a, b)
    ci = sp_stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert got["diff"] == pytest.approx(np.mean(a) - np.mean(b))
    assert (got["lo"], got["hi"]) == pytest.approx((ci.low, ci.high))
    assert stats.verdict(got) == "held"
    assert stats.verdict(stats.diff_ci(b, a)) == "not held"
    assert stats.verdict(stats.diff_ci([1.0, 2.0], [1.5, 1.4])) == "undecided"
    assert stats.verdict(stats.diff_ci([1.0], [0.5])) == "undecided (one seed)"


def test_rows_resolve_to_agents():
    import octovox_jax as ov
    from octovox_jax.env.agents import parse_agent

    for r in rows.ROWS.values():
        parse_agent(r.agent)
        assert r.scene in ov.list_scenes()
        assert r.ablation_of is None or r.ablation_of in rows.ROWS
    with pytest.raises(ValueError, match="valid: explorer-entropy-8"):
        rows.get_row("no-such-row")


def test_unknown_row_is_one_line(capsys):
    assert main(["run", "no-such-row"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown experiment row" in err[0]


def test_committed_report_is_regenerated_exactly():
    results = REPO / "experiments" / "results"
    committed = REPO / "experiments" / "REPORT.md"
    files = sorted(results.glob("*.json"))
    assert files, "experiments/results holds no result file"
    assert committed.read_text() == report.render(results)


def test_random_row_end_to_end(tmp_path, capsys):
    """A baseline row runs, writes its result, is skipped the second time and reaches the
    report; the result's per-seed means agree with its per-episode numbers."""
    res = tmp_path / "results"
    argv = ["run", "random", "--scene", "island-small", "--episodes", "3", "--results", str(res),
            "--runs", str(tmp_path / "runs")]  # fmt: skip
    # A short episode keeps this test cheap: the row evaluates at 1000 decisions by default.
    row = rows.ROWS["random"]
    small = {"eval_steps": (40,), "env_overrides": (("num_layouts", 4),)}
    rows.ROWS["random"] = type(row)(**{**row.__dict__, **small})
    try:
        assert main(argv) == 0
        r = json.loads((res / "random.json").read_text())
        assert r["row"] == "random" and r["eval"]["40"]["episodes"] == 3
        per_ep = np.asarray(r["eval"]["40"]["per_episode"]["objects_scanned"])
        assert per_ep.shape == (1, 3)
        assert r["eval"]["40"]["per_seed"][0]["objects_scanned"] == pytest.approx(per_ep.mean())
        assert r["eval"]["40"]["per_seed"][0]["length"] <= 40
        capsys.readouterr()
        assert main(argv) == 0
        assert "done (result file exists)" in capsys.readouterr().out
        text = report.render(res)
        assert "`random`" in text and "Table 4.2/4.4" in text
    finally:
        rows.ROWS["random"] = row
    assert runner.estimate_seconds(rows.ROWS["explorer-entropy-8"], res) != 0
