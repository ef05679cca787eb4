"""Reports from synthetic bookkeeping: every number lands in JSON/CSV/markdown, missing stays
missing (null, empty, "-"), and comparisons take the thesis' table layouts."""

from __future__ import annotations

import csv
import json

import numpy as np

from octovox_jax.eval import metrics as M
from octovox_jax.eval import report

DT = 0.1


def fake_result(label, test, per, summary, n):
    m = {"f1": np.linspace(0.1, 0.2, n), "objects_scanned": np.arange(n, dtype=float)}
    return {
        "label": label,
        "agent": "explorer-entropy-8",
        "scene": "darpa-obj",
        "test": test,
        "episodes": n,
        "max_steps": 8000,
        "decision_seconds": DT,
        "seed": 0,
        "num_layouts": 8,
        "device": "cpu",
        "run_dir": None,
        "timing": {"decisions_per_second": 123.0},
        "per_episode": per,
        "summary": summary,
        "metrics_per_episode": m,
        "metrics": M.metrics_summary(m),
    }


def obj_result(label="run-a"):
    objs = np.zeros((100, 2), int)
    objs[9:, 0], objs[29:, 0], objs[59:, 0] = 1, 2, 3
    objs[19:, 1] = 1
    path = np.cumsum(np.full((100, 2), 0.5), axis=0)
    # Goals spawned 2, 4 and 5 m from the start (episode 1 reached only the first).
    meters = np.array([[2.0, 4.0, 5.0], [2.0, 4.0, 5.0]])
    per = M.obj_goal_episodes(objs, path, DT, goal_meters=meters)
    return fake_result(label, "obj-goal", per, M.obj_goal_summary(per), 2)


def env_result(label="run-b"):
    cov = np.minimum(np.arange(1, 301) * 0.002, 0.35)[:, None].repeat(3, 1)
    per = M.env_goal_episodes(cov, DT)
    return fake_result(label, "env-goal", per, M.env_goal_summary(per), 3)


def test_files_hold_every_number_and_missing_stays_missing(tmp_path):
    res = obj_result()
    paths = report.write_result(res, tmp_path, plots=False)
    assert {p.name for p in paths} == {"result.json", "summary.csv", "episodes.csv", "table.md"}
    data = json.loads((tmp_path / "result.json").read_text())
    assert data["summary"]["time_to_goal_1"]["mean"] == 1.5
    assert data["summary"]["time_to_goal_2"]["mean"] == 2.0
    assert data["per_episode"]["time_to_goal"][1] == [2.0, None, None]
    assert data["per_episode"]["goal_step"][1] == [20, -1, -1]
    with open(tmp_path / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[0]["time_to_goal_3"]) == 3.0 and rows[1]["time_to_goal_3"] == ""
    assert rows[1]["metric/objects_scanned"] == "1"
    with open(tmp_path / "summary.csv") as f:
        summ = {(r["section"], r["name"]): r for r in csv.DictReader(f)}
    assert summ[("test", "total_time")]["mean"] == "6" and summ[("test", "total_time")]["n"] == "1"
    assert summ[("metrics", "f1")]["of"] == "2"
    md = (tmp_path / "table.md").read_text()
    # s/m over the spawn distance: episode 0 (1 / 2 + 2 / 4 + 3 / 5) / 3, episode 1 2 / 2;
    # over the path flown 0.2 in both.
    spm = ((1 / 2 + 2 / 4 + 3 / 5) / 3 + 1.0) / 2
    assert f"| run-a | 1.5 | 2.0 | 3.0 | 2.0 | 6.0 | {spm:.2f} | 0.20 | 2/1/1 | 2 |" in md


def test_obj_goal_comparison_in_table_4_7_layout(tmp_path):
    a = obj_result("run-a")
    b = obj_result("run-b")
    # Run b never reaches anything: every column but the counts is "-".
    b["per_episode"] = M.obj_goal_episodes(np.zeros((50, 2), int), np.zeros((50, 2)), DT)
    b["summary"] = M.obj_goal_summary(b["per_episode"])
    md = report.comparison_markdown([a, b])
    header = md.splitlines()[2]
    assert header.startswith("| Method | Avg. Time to Goal #1 | Avg. Time to Goal #2 |")
    assert "| run-b | - | - | - | - | - | - | - | 0/0/0 | 2 |" in md
    paths = report.write_comparison([a, b], tmp_path)
    with open(tmp_path / "comparison.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0][0] == "Method" and rows[2][1] == ""  # missing -> empty field
    assert len(paths) == 3


def test_env_goal_comparison_in_table_4_8_layout():
    md = report.comparison_markdown([env_result("x"), env_result("y")])
    lines = md.splitlines()
    cols = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cols[:3] == ["Method", "TTC 10%", "TTC 20%"] and "TTC 100%" in cols
    row = [c.strip() for c in lines[4].strip("|").split("|")]
    # 0.2 % per decision: 10 % at decision 50 (5 s), 30 % at 15 s, 40 % never.
    assert row[:5] == ["x", "5.0", "10.0", "15.0", "-"] and row[-2] == "35.0"


def test_to_jsonable_missing_values():
    assert report.to_jsonable({"a": np.array([1.0, np.nan]), "_raw": object()}) == {
        "a": [1.0, None]
    }
    assert report.to_jsonable(np.float32(np.inf)) is None


def test_in_depth_table_in_the_thesis_layout():
    m = {
        "episode_length_pct": np.array([88.0, 90.0]),
        "objects_scanned": np.array([2.0, 1.0]),
        "f1_thesis": np.array([0.3, 0.2]),
        "f1": np.array([0.1, 0.06]),
        "leaves_visited": np.array([19.0, 21.0]),
        "leaves_visited_pct_thesis": np.array([3.8, 4.2]),
        "visited_volume_thesis": np.array([152.0, 168.0]),
    }
    res = fake_result("run-c", "in-depth", {}, {}, 2)
    res["metrics_per_episode"], res["metrics"] = m, M.metrics_summary(m)
    lines = report.comparison_markdown([res]).splitlines()
    cols = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cols[:8] == [
        "Method",
        "Episode Length %",
        "Total Objects Scanned",
        "F1-score (thesis fit)",
        "F1-score (ours)",
        "Octree Leaf Nodes Visited",
        "Octree Leaf Nodes Visited %",
        "Visited Volume (m^3)",
    ]
    row = [c.strip() for c in lines[4].strip("|").split("|")]
    # mean ± population SD over the two episodes; metrics the result lacks are "-".
    assert row[:8] == [
        "run-c",
        "89 ± 1",
        "1.50 ± 0.50",
        "0.25 ± 0.05",
        "0.08 ± 0.02",
        "20.00 ± 1.00",
        "4.00 ± 0.20",
        "160 ± 8",
    ]
    assert row[8] == "-"
