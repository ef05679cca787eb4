"""``map.png`` draws the numbers that ``episodes.csv`` and ``result.json`` report: the voxels it
shows scanned are the env's ``voxels_scanned``, never the voxels the env pre-marks as scanned
(pockets no line of sight reaches, voxels outside the voxel set)."""

from __future__ import annotations

import csv
import json
import types

import jax
import numpy as np
import pytest

import octovox_jax
from octovox_jax.eval import metrics as M
from octovox_jax.eval import plots, report


@pytest.fixture(scope="module")
def result():
    """An episode's end state with a random third of the voxels of every shown object scanned, and
    the result dict the evaluation builds around it (the env computes the numbers)."""
    env = octovox_jax.make("random", scene="island-small", num_layouts=4, compute_fan=False)
    core = jax.jit(env.reset)(jax.random.PRNGKey(3)).pipeline_state
    layout = int(core.layout)
    rng = np.random.default_rng(0)
    valid = np.asarray(env.bank.vox_valid[layout])
    active = np.asarray(core.active)[:, None]  # reserve slots are not shown yet, never scanned
    scanned = np.asarray(core.scanned) | (valid & active & (rng.random(valid.shape) < 1 / 3))
    core = core.replace(scanned=jax.numpy.asarray(scanned))
    per = {k: np.asarray(v)[None] for k, v in jax.jit(env.episode_metrics)(core).items()}
    trace = jax.device_get(core)
    start = np.asarray(trace.drone.pos)
    roll = types.SimpleNamespace(
        trace=trace,
        trace_episode=0,
        start_pos=start[None],
        log=types.SimpleNamespace(
            trace_pos=np.repeat(start[None], 5, 0), coverage=np.zeros((5, 1))
        ),
    )
    return {
        "label": "synthetic",
        "agent": "random",
        "scene": "island-small",
        "test": None,
        "episodes": 1,
        "max_steps": 5,
        "decision_seconds": 0.1,
        "seed": 0,
        "num_layouts": 4,
        "device": "cpu",
        "run_dir": None,
        "timing": {"decisions_per_second": None},
        "per_episode": {},
        "summary": {},
        "metrics_per_episode": per,
        "metrics": M.metrics_summary(per),
        "_rollout": roll,
        "_env": env,
    }


def test_the_map_draws_the_reported_voxel_counts(result, tmp_path):
    roll, env = result["_rollout"], result["_env"]
    layout = int(roll.trace.layout)
    objects = plots.map_objects(result)
    shown = [o for o in objects if o["shown"]]
    per_episode = result["metrics_per_episode"]
    assert sum(o["scanned"] for o in shown) == per_episode["voxels_scanned"][0] > 0
    assert sum(o["total"] for o in shown) == per_episode["voxels_total"][0]
    # The layout has voxels the env marks scanned from the start: counting them (as the map once
    # did, a bus "12 % scanned" that no scan had touched) disagrees with the numbers.
    pre = np.asarray(env.unreachable[layout]) & np.asarray(env.bank.vox_valid[layout])
    assert pre.any()
    assert int(np.asarray(roll.trace.scanned).sum()) > per_episode["voxels_scanned"][0]
    # The figure's labels are these numbers, objects numbered from 1.
    fig = plots.map_figure(result)
    texts = {t.get_text() for t in fig.axes[0].texts}
    for o in objects:
        assert f"{o['number']}: {o['label']} {o['pct']:.0f}%" in texts
    assert min(o["number"] for o in objects) == 1
    # ... and the files say the same.
    written = {p.name for p in report.write_result(result, tmp_path)}
    assert "map.png" in written
    with open(tmp_path / "episodes.csv") as f:
        row = next(csv.DictReader(f))
    assert float(row["metric/voxels_scanned"]) == sum(o["scanned"] for o in shown)
    data = json.loads((tmp_path / "result.json").read_text())
    assert data["metrics_per_episode"]["voxels_scanned"][0] == sum(o["scanned"] for o in shown)


def test_an_unscanned_episode_draws_zero_percent(result):
    roll = result["_rollout"]
    env = result["_env"]
    layout = int(roll.trace.layout)
    fresh = roll.trace.replace(scanned=np.asarray(env.unreachable[layout]))
    blank = {**result, "_rollout": types.SimpleNamespace(**{**vars(roll), "trace": fresh})}
    assert all(o["scanned"] == 0 and o["pct"] == 0.0 for o in plots.map_objects(blank))
