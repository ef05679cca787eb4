"""Linger t_n on scripted flights, against hand-computed values."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.maps import linger as lg


def run(positions, cfg):
    """Scan linger_update over a scripted path; returns t_n and counts per decision."""

    def body(state, pos):
        state = lg.linger_update(state, pos, cfg)
        return state, (lg.linger_value(state, cfg), lg.linger_count(state))

    positions = jnp.asarray(positions, jnp.float32)
    state = lg.linger_init(positions[0], cfg)
    _, (t, n) = jax.jit(lambda s, p: jax.lax.scan(body, s, p))(state, positions[1:])
    return np.asarray(t), np.asarray(n)


def test_scripted_sequence():
    cfg = lg.LingerConfig(leaf=8.0)
    # Spawn in leaf (0, 0, 0); hover 3 decisions, cross into x-leaf 1, stay 2, cross back.
    path = [
        [1, 1, 1],
        [2, 1, 1],
        [7.9, 1, 1],
        [3, 3, 3],
        [8.1, 1, 1],
        [15, 7, 7],
        [9, 2, 2],
        [4, 4, 4],
        [4, 4, 4],
    ]
    t, n = run(path, cfg)
    np.testing.assert_array_equal(n, [1, 2, 3, 0, 1, 2, 0, 1])
    np.testing.assert_allclose(t, [0.01, 0.02, 0.03, 0.0, 0.01, 0.02, 0.0, 0.01], atol=1e-7)


def test_clip_at_two_and_reset():
    cfg = lg.LingerConfig(leaf=4.0)
    hover = [[2.0, 2.0, 2.0]] * 251
    t, n = run(hover + [[6.0, 2.0, 2.0], [6.5, 2.0, 2.0]], cfg)
    assert cfg.max_count == 200
    np.testing.assert_array_equal(n[:250], np.minimum(np.arange(1, 251), 200))
    assert t[198] == pytest.approx(1.99) and t[199] == pytest.approx(2.0)
    assert np.all(t[199:250] == np.float32(2.0)) and t.max() <= 2.0 and t.min() >= 0.0
    assert n[250] == 0 and t[250] == 0.0 and n[251] == 1  # entered a new leaf, then lingered


def test_vertical_leaf_change_and_negative_coords_count_as_moves():
    cfg = lg.LingerConfig(leaf=8.0, rate=0.05, t_max=0.1)
    t, n = run([[1, 1, 7.9], [1, 1, 8.0], [1, 1, 8.5], [1, 1, 9], [1, 1, 9], [-0.5, 1, 9]], cfg)
    np.testing.assert_array_equal(n, [0, 1, 2, 2, 0])
    np.testing.assert_allclose(t, [0.0, 0.05, 0.1, 0.1, 0.0], atol=1e-7)
