"""The ``*_logged`` metrics (the running counts sampled every 60 decisions, as the thesis' Unity
agents logged them), Unity's count of visited leaves and ``height_mean``, against NumPy
references built from the per-decision running counts and positions of the same episode (for the
leaves: mbaske's ``IsNewGridPosition`` rule replayed in Python)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import octovox_jax as ov
from octovox_jax.env.config import UNITY_STATS_INTERVAL

DECISIONS = 130  # samples at decisions 0, 60 and 120


def _episode():
    env = ov.make("explorer-entropy-8", scene="island-small", num_layouts=2, max_steps=400)

    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = env.reset(k_reset)

        def body(s, k):
            # Slow forward flight, turning, with some noise: it scans, visits leaves and
            # rarely collides on the small island.
            a = jnp.array([0.35, 0.0, 0.25, 0.05]) + 0.2 * jax.random.normal(k, (4,))
            s = env.step(s, jnp.clip(a, -1.0, 1.0))
            m = s.metrics
            counts = jnp.stack(
                [m["objects_scanned"], m["voxels_scanned"], m["leaves_visited_unity"]]
            )
            return s, (counts, s.pipeline_state.drone.pos, s.done, m)

        final, out = jax.lax.scan(body, state, jax.random.split(k_act, DECISIONS))
        return state.pipeline_state.drone.pos, final, out

    return env, jax.jit(run)(jax.random.PRNGKey(3))


def _unity_leaf_counts(start: np.ndarray, pos: np.ndarray, leaf: float) -> np.ndarray:
    """mbaske's rule, one decision at a time: when round(p / leaf) changes, the position goes
    into an octree centred on the start (root 16 m, leaves at start - 8 + k * leaf); the count is
    the distinct leaves holding such positions."""
    prev = tuple(np.round(start / leaf).astype(int))
    leaves, out = set(), []
    for p in pos:
        cell = tuple(np.round(p / leaf).astype(int))
        if cell != prev:
            leaves.add(tuple(np.floor((p - start + 8.0) / leaf).astype(int)))
            prev = cell
        out.append(len(leaves))
    return np.asarray(out, float)


def test_logged_counts_are_the_mean_of_the_counts_every_60_decisions():
    env, (start, _, (counts, pos, done, metrics)) = _episode()
    counts, pos, done = np.asarray(counts), np.asarray(pos, np.float64), np.asarray(done)
    z = pos[:, 2]
    # The episode's last decision: the first done one, or the last one run.
    end = int(np.argmax(done > 0)) if done.any() else DECISIONS - 1
    taken = np.arange(end + 1)
    taken = taken[taken % UNITY_STATS_INTERVAL == 0]
    ref = counts[taken].mean(axis=0)
    got = {k: float(np.asarray(v)[end]) for k, v in metrics.items()}
    assert got["logged_samples"] == len(taken)
    np.testing.assert_allclose(got["objects_scanned_logged"], ref[0], rtol=1e-6)
    np.testing.assert_allclose(got["voxels_scanned_logged"], ref[1], rtol=1e-6)
    np.testing.assert_allclose(got["leaves_visited_logged"], ref[2], rtol=1e-6)
    np.testing.assert_allclose(
        got["visited_volume_logged"], ref[2] * env.octree_cfg.leaf, rtol=1e-6
    )
    np.testing.assert_allclose(got["height_mean"], z[: end + 1].mean(), rtol=1e-5)
    # The flight must exercise the statistic: more than one sample, counts that grow.
    assert len(taken) >= 2, f"episode ended at decision {end}"
    assert counts[end, 2] > counts[0, 2]
    # A running count's average lies below its final value when it grows.
    assert got["leaves_visited_logged"] < got["leaves_visited_unity"]
    # Unity's leaf count, decision by decision, against the rule replayed in Python; it counts
    # no more leaves than ours (a leaf is counted only where the rounded cell changes).
    unity = _unity_leaf_counts(np.asarray(start, np.float64), pos[: end + 1], env.octree_cfg.leaf)
    np.testing.assert_array_equal(counts[: end + 1, 2], unity)
    assert 0 < got["leaves_visited_unity"] <= got["leaves_visited"]
