"""The thesis' statistic over several episodes (pooled as ML-Agents' StatsRecorder pools it) and
over a run's last training updates, and the report's table of it."""

from __future__ import annotations

import numpy as np
import pytest

from octovox_jax.eval.metrics import f1_thesis, pooled_logged
from octovox_jax.experiments import runner
from octovox_jax.experiments.report import logged_table


def _episodes(means, samples):
    keys = ("objects_scanned_logged", "voxels_scanned_logged", "leaves_visited_logged")
    out = {k: np.asarray(means, float) for k in keys}
    out["visited_volume_logged"] = 8.0 * np.asarray(means, float)
    out["logged_samples"] = np.asarray(samples, float)
    return out


def test_pooling_weights_each_episode_by_its_samples():
    # An episode of 17 samples averaging 1 and one of 1 sample (a crash at once) averaging 4:
    # the StatsRecorder's mean of all 18 samples, not the mean of the two episodes (2.5).
    got = pooled_logged(_episodes([1.0, 4.0], [17, 1]))
    assert got["objects_scanned_logged"] == pytest.approx(21.0 / 18.0)
    assert got["visited_volume_logged"] == pytest.approx(8.0 * 21.0 / 18.0)
    assert got["f1_thesis_logged"] == pytest.approx(float(f1_thesis(21 / 18, 8 * 21 / 18)))
    with pytest.raises(ValueError, match="logged sample"):
        pooled_logged(_episodes([1.0], [0]))


def test_training_statistic_is_the_mean_of_the_last_updates():
    recs = [
        {
            "env/objects_scanned": float(u),
            "env/voxels_scanned": 10.0 * u,
            "env/leaves_visited": 2.0 * u,
            "env/visited_volume_thesis": 16.0 * u,
        }
        for u in range(1, 21)
    ]
    got = runner.training_logged(recs)
    last = np.arange(21 - runner.LOGGED_UPDATES, 21, dtype=float)
    assert got["objects_scanned_logged"] == pytest.approx(last.mean())
    assert got["visited_volume_logged"] == pytest.approx(16.0 * last.mean())
    assert got["f1_thesis_logged"] == pytest.approx(float(f1_thesis(last.mean(), 16 * last.mean())))
    assert runner.training_logged([])["f1_thesis_logged"] is None


def test_report_shows_the_statistic_beside_the_thesis():
    cell = {"mean": 1.5, "sd": 0.2, "lo": 1.0, "hi": 2.0, "n": 3}
    r = {
        "row": "explorer-entropy-8",
        "seeds": 3,
        "thesis": {"objects_scanned": 1.96, "visited_volume": 151, "f1": 0.3},
        "summary": {"1000": {}, "logged_in_training": {"objects_scanned_logged": cell}},
    }
    text = logged_table([r])
    assert "| `explorer-entropy-8` | 3 | - | 1.50 [1.00, 2.00] | 1.96 |" in text
    assert logged_table([{**r, "summary": {"1000": {}}}]) is None
