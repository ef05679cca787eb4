"""Skipping idle envs (sensors.batching): the same results as every env computing the work, and on
the CPU the work really runs only for the busy envs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.sensors import grid_sensor as grid_lib
from octovox_jax.sensors import scanner as scan_lib
from octovox_jax.sensors.batching import skip_idle
from octovox_jax.sensors.testing import free_poses, object_view_poses

cpu_only = pytest.mark.skipif(jax.default_backend() != "cpu", reason="the loop is the CPU rule")


def _recording(rows: list):
    """A toy (fn, busy, idle) on items x f32[5]: fn scales x by w and records on the host every
    item it computes (one row each, however the callback is batched)."""

    def fn(x, w):
        jax.debug.callback(lambda v: rows.extend(np.asarray(v).reshape(-1, 5).tolist()), x)
        return x * w, jnp.sum(x) * w

    def busy(x, w):
        return jnp.any(x != 0)

    def idle(x, w):
        return jnp.zeros_like(x * w), jnp.zeros((), jnp.result_type(x, w))

    return fn, busy, idle


@cpu_only
def test_only_busy_chunks_run_the_work():
    rows: list = []
    fn, busy, idle = _recording(rows)
    gated = skip_idle(fn, busy, idle, chunk=4)
    x = np.zeros((16, 5), np.float32)
    busy_items = [1, 4, 5, 9, 11]
    x[busy_items] = np.arange(25, dtype=np.float32).reshape(5, 5) + 1
    w = np.float32(3.0)

    out = jax.jit(jax.vmap(gated, in_axes=(0, None)))(x, w)
    jax.effects_barrier()
    # Two trips of 4 items: the 5 busy ones and 3 idle ones filling the last chunk, not all 16.
    assert len(rows) == 8
    assert all(x[i].tolist() in rows for i in busy_items)
    np.testing.assert_array_equal(out[0], x * w)
    np.testing.assert_array_equal(out[1], x.sum(1) * w)

    # Nothing busy: no trip at all.
    rows.clear()
    out = jax.jit(jax.vmap(gated, in_axes=(0, None)))(np.zeros_like(x), w)
    jax.effects_barrier()
    assert rows == []
    np.testing.assert_array_equal(out[0], np.zeros_like(x))

    # Nested vmaps (seeds x envs): each seed's envs in their own trips, same results.
    ws = np.array([2.0, -1.0], np.float32)
    nested = jax.jit(jax.vmap(jax.vmap(gated, in_axes=(0, None)), in_axes=(None, 0)))(x, ws)
    np.testing.assert_array_equal(nested[0], x[None] * ws[:, None, None])
    np.testing.assert_array_equal(nested[1], x.sum(1)[None] * ws[:, None])

    # One item: a cond; nothing to do, no call.
    rows.clear()
    single = jax.jit(gated)(x[0], w)
    jax.effects_barrier()
    assert rows == []
    np.testing.assert_array_equal(single[0], np.zeros(5, np.float32))


def test_bad_chunk_is_a_clear_error():
    fn, busy, idle = _recording([])
    with pytest.raises(ValueError, match="chunk must be >= 1"):
        skip_idle(fn, busy, idle, chunk=0)


def _mixed_envs(host, n, rng):
    """2n envs: n at free poses (mostly far from objects), n 1-3 m from an object facing it, with
    random scanned masks and active subsets drawn from ``rng``.

    Returns:
        (layout, pos, yaw, scanned, active), each with a leading axis of 2n.
    """
    a = free_poses(host, n, seed=5)
    b = object_view_poses(host, n, seed=6)
    lay, pos, yaw = (jnp.asarray(np.concatenate([u, v])) for u, v in zip(a, b, strict=True))
    k, v = host.vox_valid.shape[1:]
    scanned = jnp.asarray(rng.random((2 * n, k, v)) < 0.3)
    active = jnp.asarray(rng.random((2 * n, k)) < 0.8)
    return lay, pos, yaw, scanned, active


def test_projection_equals_every_env_projecting(island_large):
    """The projection with idle envs skipped gives bitwise what every env computing it gives,
    batched once or twice, with random scanned masks and active subsets."""
    host, bank, accel = island_large
    cfg = grid_lib.GridSensorConfig()
    rng = np.random.default_rng(0)
    lay, pos, yaw, scanned, active = _mixed_envs(host, 48, rng)
    n = lay.shape[0]
    ray_dist = jnp.asarray(rng.uniform(1.0, 16.0, (n, cfg.n_lat * cfg.n_lon)).astype(np.float32))
    args = (lay, pos, yaw, scanned, active, ray_dist)

    def gated(*a):
        return grid_lib.project_voxels(bank, accel, *a, 16.0, cfg)

    def every(*a):
        return grid_lib._project(bank, accel, *a, 16.0, cfg)

    got = jax.jit(jax.vmap(gated))(*args)
    want = jax.jit(jax.vmap(every))(*args)
    registered = np.asarray(want[0]).any(-1)
    assert 0.2 < registered.mean() < 0.9  # both idle and busy envs
    twice = jax.jit(jax.vmap(jax.vmap(gated)))(*(x.reshape(4, n // 4, *x.shape[1:]) for x in args))
    for g, t, w in zip(got, twice, want, strict=True):
        assert g.dtype == w.dtype
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
        np.testing.assert_array_equal(np.asarray(t).reshape(w.shape), np.asarray(w))
    # Nothing registered: obj and vox are -1 and dist 0.
    none = ~np.asarray(want[0])
    assert (np.asarray(want[2])[none] == -1).all() and (np.asarray(want[4])[none] == 0).all()


def test_scan_equals_every_env_scanning(island_small):
    """The scanner with idle envs skipped gives bitwise what every env scanning gives, with a
    traced per-env success probability."""
    host, bank, accel = island_small
    cfg = scan_lib.ScannerConfig()
    rng = np.random.default_rng(1)
    lay, pos, yaw, scanned, active = _mixed_envs(host, 48, rng)
    n = lay.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(2), n)
    prob = jnp.asarray(rng.uniform(0.3, 1.0, n).astype(np.float32))
    args = (lay, pos, yaw, scanned, active, keys, prob)

    def gated(la, p, y, s, a, key, q):
        return scan_lib.scan(bank, accel, la, p, y, s, a, key, cfg, success_prob=q)

    def every(la, p, y, s, a, key, q):
        return scan_lib._scan(bank, accel, la, p, y, s, a, key, q, cfg)

    got = jax.jit(jax.vmap(gated))(*args)
    want = jax.jit(jax.vmap(every))(*args)
    newly = np.asarray(want[1]).sum(-1)
    assert 0.2 < (newly > 0).mean() < 0.9  # both idle and busy envs
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_environment_switch():
    """OCTOVOX_SKIP_IDLE=0 turns the skip off for the process; any other value than 0 or 1 is a
    clear error at import."""
    import os
    import subprocess
    import sys

    code = (
        "from octovox_jax.sensors.batching import skip_idle\n"
        "fn = lambda x: x\n"
        "print(skip_idle(fn, fn, fn) is fn)\n"
    )

    def run(value):
        env = {**os.environ, "OCTOVOX_SKIP_IDLE": value}
        return subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
        )

    assert run("0").stdout.strip() == "True"
    assert run("1").stdout.strip() == "False"
    bad = run("off")
    assert bad.returncode != 0
    assert "OCTOVOX_SKIP_IDLE must be 0 (off) or 1 (on), got 'off'" in bad.stderr
