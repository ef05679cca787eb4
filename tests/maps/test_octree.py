"""The dense octree against a slow, obviously-correct NumPy reference (tiny-step ray walks)."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.maps import octree as oc

# ---- NumPy reference -----------------------------------------------------------------------------


def _inside(p, size):
    return bool(np.all(p >= 0.0) and np.all(p < size))


def ref_update(leaf, hits, scan, pos, dirs, dist, hit, max_dist, cfg, step):
    """Walk each ray in steps of ``step`` metres, mark every leaf a sample falls in."""
    leaf, hits, scan = leaf.copy(), hits.copy(), scan.copy()
    size = np.asarray(cfg.size, np.float64)
    old_known = leaf != oc.UNKNOWN
    for d, dd, h in zip(dirs.astype(np.float64), dist, hit, strict=True):
        length = min(dd + cfg.hit_offset if h else max_dist, cfg.max_ray_length)
        ts = np.append(np.arange(0.0, length, step), length)
        pts = pos[None] + ts[:, None] * d[None]
        ok = np.all((pts >= 0.0) & (pts < size), axis=1)
        # The volume is convex: once a sample leaves it, the ray never comes back.
        n_in = len(ok) if ok.all() else int(np.argmin(ok))
        crossed = []
        for c in map(tuple, np.floor(pts[:n_in] / cfg.leaf).astype(int)):
            if not crossed or crossed[-1] != c:
                assert c not in crossed  # a straight ray enters a box once
                crossed.append(c)
        for c in crossed:
            leaf[c] = max(leaf[c], oc.EMPTY)
            hits[c] += 1
        end = pos + length * d
        if _inside(end, size):
            c = tuple(np.floor(end / cfg.leaf).astype(int))
            leaf[c] = max(leaf[c], oc.SCAN_POINT if h else oc.OUT_OF_RANGE)
            if c not in crossed:
                hits[c] += 1
            scan[c] |= bool(h)
    if _inside(pos, size):
        c = tuple(np.floor(pos / cfg.leaf).astype(int))
        leaf[c] = oc.VISITED
    n_new = int(np.sum(~old_known & (leaf != oc.UNKNOWN)))
    return leaf, hits, scan, n_new


def chord(pos, d, length, lo, hi):
    """Length of the segment pos + t d, t in [0, length], inside the box [lo, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - pos) / d
        t2 = (hi - pos) / d
    t1 = np.where(d == 0, np.where((pos >= lo) & (pos <= hi), -np.inf, np.inf), t1)
    t2 = np.where(d == 0, np.where((pos >= lo) & (pos <= hi), np.inf, -np.inf), t2)
    t_in = max(0.0, np.max(np.minimum(t1, t2)))
    t_out = min(length, np.min(np.maximum(t1, t2)))
    return max(0.0, t_out - t_in)


def ambiguous(cell, pos, dirs, dist, hit, max_dist, cfg, tol):
    """A leaf where float rounding may decide membership: a ray grazes it or ends on its face."""
    lo = np.asarray(cell, np.float64) * cfg.leaf
    hi = lo + cfg.leaf
    for d, dd, h in zip(dirs.astype(np.float64), dist, hit, strict=True):
        length = min(dd + cfg.hit_offset if h else max_dist, cfg.max_ray_length)
        c = chord(pos, d, length, lo, hi)
        if 0.0 < c < tol:
            return True
        end = pos + length * d
        if (
            np.all(end >= lo - tol)
            and np.all(end <= hi + tol)
            and (np.any(np.abs(end - lo) < tol) or np.any(np.abs(end - hi) < tol))
        ):
            return True
        if c == 0.0 and np.all(end >= lo - tol) and np.all(end <= hi + tol):
            return True
    return False


def ref_obs(leaf, hits, pos, yaw, cfg):
    """mbaske's DroneData.StepUpdate over the whole leaf grid, in float64."""
    r = cfg.look_radius
    hd2 = 3 * (cfg.leaf / 2) ** 2
    counts = np.zeros(8)
    inter = np.zeros(8)
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    for cell in zip(*np.nonzero(leaf), strict=True):
        c = (np.asarray(cell) + 0.5) * cfg.leaf
        off = c - pos
        if off @ off - hd2 > r * r:
            continue
        o = int(off @ right > 0) + 2 * int(off[2] > 0) + 4 * int(off @ fwd > 0)
        counts[o] += 1
        inter[o] += hits[cell]
    dens = counts * cfg.leaf**3 / ((4 / 3) * math.pi * r**3 / 8) * 2 - 1
    ratio = np.zeros(8)
    for o in range(8):
        if counts[o] > 0:
            q = counts[o] / max(1.0, inter[o])
            ratio[o] = q - 1 if q < 1 else (1 - 1 / q) ** 2
    look = min(1.0, 2 * r / cfg.look_radius_norm_max - 1)
    return np.concatenate([[look], dens, ratio])


# ---- helpers -------------------------------------------------------------------------------------


@functools.cache
def _jitted(cfg):
    up = jax.jit(lambda s, p, d, dist, h, m: oc.octree_update(s, p, d, dist, h, m, cfg))
    obs = jax.jit(lambda s, p, y: oc.octree_obs(s, p, y, cfg))
    return up, obs


def random_rays(rng, n):
    d = rng.normal(size=(n, 3))
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


CONFIGS = [
    oc.OctreeConfig(leaf=4.0, size=(32.0, 32.0, 16.0), look_radius=8.0),
    oc.OctreeConfig(leaf=8.0, size=(40.0, 36.0, 20.0), look_radius=16.0),  # partial top leaves
    oc.OctreeConfig(leaf=16.0, size=(64.0, 64.0, 20.0), look_radius=16.0),
]


# ---- tests ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: f"leaf{int(c.leaf)}")
def test_update_and_obs_match_reference(cfg):
    rng = np.random.default_rng(int(cfg.leaf))
    update, obs = _jitted(cfg)
    size = np.asarray(cfg.size)
    step = cfg.leaf / 2000.0
    tol = 4 * step
    for _trial in range(3):
        state = oc.octree_init(cfg)
        leaf = np.zeros(cfg.grid_shape, np.uint8)
        hits = np.zeros(cfg.grid_shape, np.int64)
        scan = np.zeros(cfg.grid_shape, bool)
        pos = rng.uniform(0.05, 0.95, 3) * size
        total_new = 0
        for _step in range(4):
            pos = np.clip(pos + rng.normal(0, cfg.leaf / 2, 3), 0.5, size - 0.5).astype(np.float32)
            dirs = random_rays(rng, cfg.num_rays)
            dist = rng.uniform(0.2, cfg.look_radius, cfg.num_rays).astype(np.float32)
            hit = rng.random(cfg.num_rays) < 0.5
            state, n_new = update(state, pos, dirs, dist, hit, cfg.look_radius)
            p64 = pos.astype(np.float64)
            leaf, hits, scan, n_ref = ref_update(
                leaf,
                hits,
                scan,
                p64,
                dirs,
                dist.astype(np.float64),
                hit,
                cfg.look_radius,
                cfg,
                step,
            )
            got_leaf, got_hits = np.asarray(state.leaf), np.asarray(state.hits)
            got_scan = np.asarray(state.scan)
            diff = (got_leaf != leaf) | (got_hits != hits) | (got_scan != scan)
            cells = zip(*np.nonzero(diff), strict=True)
            args = (p64, dirs, dist, hit, cfg.look_radius, cfg, tol)
            bad = [c for c in cells if not ambiguous(c, *args)]
            assert not bad, f"leaves disagree with the reference walk: {bad}"
            assert diff.sum() <= 2
            assert abs(int(n_new) - n_ref) <= int(diff.sum())
            if diff.sum() == 0:
                assert int(n_new) == n_ref
            total_new += int(n_new)
            # Resync the reference on any (explained) rounding difference, then compare obs.
            leaf, hits, scan = got_leaf.copy(), got_hits.astype(np.int64), got_scan.copy()
            yaw = float(rng.uniform(-math.pi, math.pi))
            got = np.asarray(obs(state, pos, jnp.float32(yaw)))
            want = ref_obs(leaf, hits, p64, yaw, cfg)
            np.testing.assert_allclose(got, want, atol=2e-5, rtol=1e-5)
        # The tree starts unknown and a leaf becomes known once, so the step counts add up to the
        # known leaves: a count that took in leaves known before, or missed some, would not.
        assert total_new == int((np.asarray(state.leaf) != oc.UNKNOWN).sum())


def test_hand_case_one_axis_ray():
    cfg = oc.OctreeConfig(leaf=8.0, size=(32.0, 32.0, 16.0), num_rays=2, look_radius=16.0)
    update = jax.jit(oc.octree_update, static_argnums=6)
    state = oc.octree_init(cfg)
    pos = jnp.array([4.0, 4.0, 4.0])
    dirs = jnp.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    dist = jnp.array([10.0, 3.0])
    hit = jnp.array([True, False])  # the -x ray leaves the volume at x = 0: no end mark
    state, n_new = update(state, pos, dirs, dist, hit, 16.0, cfg)
    assert int(n_new) == 2
    leaf = np.asarray(state.leaf)
    assert leaf[0, 0, 0] == oc.VISITED and leaf[1, 0, 0] == oc.SCAN_POINT
    assert (leaf != 0).sum() == 2
    hits = np.asarray(state.hits)
    assert hits[0, 0, 0] == 2 and hits[1, 0, 0] == 1 and hits.sum() == 3
    assert bool(state.scan[1, 0, 0]) and int(oc.scan_leaves(state)) == 1
    # Again from the same spot: nothing new; out of range along +y ends in leaf (0, 2, 0).
    dirs2 = jnp.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    state, n_new = update(
        state, pos, dirs2, jnp.array([0.0, 10.0]), jnp.array([False, True]), 16.0, cfg
    )
    leaf = np.asarray(state.leaf)
    assert int(n_new) == 2  # (0, 1, 0) crossed and (0, 2, 0) out of range
    assert leaf[0, 1, 0] == oc.EMPTY and leaf[0, 2, 0] == oc.OUT_OF_RANGE
    # Precedence: flying into the scan-point leaf makes it VISITED; the scan flag stays.
    state, n_new = update(
        state,
        jnp.array([12.0, 4.0, 4.0]),
        dirs,
        jnp.array([1.0, 1.0]),
        jnp.array([False, False]),
        0.5,
        cfg,
    )
    assert int(n_new) == 0
    assert int(state.leaf[1, 0, 0]) == oc.VISITED and bool(state.scan[1, 0, 0])
    assert int(oc.leaves_visited(state)) == 2 and int(oc.scan_leaves(state)) == 1
    true_m3, thesis = oc.visited_volume(state, cfg)
    assert float(true_m3) == 2 * 512.0 and float(thesis) == 2 * 8.0
    assert float(oc.explored_fraction(state)) == pytest.approx(4 / 32)


def test_drone_outside_the_volume_marks_nothing():
    cfg = oc.OctreeConfig(leaf=8.0, size=(32.0, 32.0, 16.0), num_rays=3, look_radius=16.0)
    dirs = jnp.eye(3)  # +x, +y, +z
    for pos in ([-1.0, 4.0, 4.0], [4.0, 4.0, 17.0], [32.0, 4.0, 4.0]):
        state, n_new = jax.jit(oc.octree_update, static_argnums=6)(
            oc.octree_init(cfg),
            jnp.array(pos),
            dirs,
            jnp.full(3, 5.0),
            jnp.ones(3, bool),
            16.0,
            cfg,
        )
        assert int(n_new) == 0 and int(state.hits.sum()) == 0 and not bool(state.scan.any())


def test_levels_match_bruteforce():
    rng = np.random.default_rng(0)
    g = rng.integers(0, 5, size=(5, 4, 3)).astype(np.uint8)
    g[rng.random(g.shape) < 0.6] = 0
    levels = oc.octree_levels(jnp.asarray(g))
    prev = g
    for lvl in levels:
        want = np.zeros(tuple((s + 1) // 2 for s in prev.shape), np.uint8)
        for i, j, k in np.ndindex(*want.shape):
            want[i, j, k] = prev[2 * i : 2 * i + 2, 2 * j : 2 * j + 2, 2 * k : 2 * k + 2].max()
        np.testing.assert_array_equal(np.asarray(lvl), want)
        prev = want
    assert levels[-1].shape == (1, 1, 1) and int(levels[-1][0, 0, 0]) == g.max()


def test_lower_half_coverage_hand_cases():
    cfg = oc.OctreeConfig(leaf=4.0, size=(8.0, 8.0, 20.0))  # z levels [0,4) .. [16,20)
    state = oc.octree_init(cfg)
    leaf = np.zeros(cfg.grid_shape, np.uint8)
    leaf[:, :, 2] = oc.EMPTY  # [8, 12): half of it below z = 10
    state = state.replace(leaf=jnp.asarray(leaf))
    assert float(oc.lower_half_coverage(state, cfg)) == pytest.approx(2.0 / 10.0)
    leaf[:, :, :2] = oc.VISITED
    leaf[0, 0, 4] = oc.VISITED  # upper half: does not count
    state = state.replace(leaf=jnp.asarray(leaf))
    assert float(oc.lower_half_coverage(state, cfg)) == pytest.approx(1.0)
    assert float(oc.lower_half_coverage(state, cfg, visited=True)) == pytest.approx(0.8)
    cfg16 = oc.OctreeConfig(leaf=16.0, size=(32.0, 32.0, 20.0))
    leaf16 = np.zeros(cfg16.grid_shape, np.uint8)
    leaf16[:, :, 1] = oc.EMPTY
    st16 = oc.octree_init(cfg16).replace(leaf=jnp.asarray(leaf16))
    assert float(oc.lower_half_coverage(st16, cfg16)) == 0.0


def test_fibonacci_directions():
    d = np.asarray(oc.fibonacci_directions(26))
    assert d.shape == (26, 3) and d.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    assert np.linalg.norm(d.mean(axis=0)) < 0.05  # balanced over the sphere
    cos = d @ d.T - 2 * np.eye(26)
    assert np.degrees(np.arccos(cos.max())) > 30.0  # no two rays bunch up
    assert np.all(np.abs(d[:, 2]) < 1.0)


def test_vmap_matches_per_env_and_compiles_once():
    cfg = CONFIGS[1]
    rng = np.random.default_rng(3)
    n = 3
    traces = []

    def step(s, p, d, dist, h):
        traces.append(1)
        s, k = oc.octree_update(s, p, d, dist, h, cfg.look_radius, cfg)
        return s, k, oc.octree_obs(s, p, jnp.float32(0.7), cfg)

    batched = jax.jit(jax.vmap(step))
    states = jax.vmap(lambda _: oc.octree_init(cfg))(jnp.arange(n))
    pos = (rng.uniform(0.1, 0.9, (n, 3)) * np.asarray(cfg.size)).astype(np.float32)
    dirs = np.stack([random_rays(rng, cfg.num_rays) for _ in range(n)])
    dist = rng.uniform(1, 16, (n, cfg.num_rays)).astype(np.float32)
    hit = rng.random((n, cfg.num_rays)) < 0.5
    for _ in range(2):
        states, k, ob = batched(states, pos, dirs, dist, hit)
    assert len(traces) == 1
    update, obs = _jitted(cfg)
    for e in range(n):
        s = oc.octree_init(cfg)
        for _ in range(2):
            s, ke = update(s, pos[e], dirs[e], dist[e], hit[e], cfg.look_radius)
        np.testing.assert_array_equal(np.asarray(states.leaf[e]), np.asarray(s.leaf))
        np.testing.assert_array_equal(np.asarray(states.hits[e]), np.asarray(s.hits))
        assert int(k[e]) == int(ke) == 0  # second identical update finds nothing new
        np.testing.assert_allclose(
            np.asarray(ob[e]),
            np.asarray(obs(s, pos[e], jnp.float32(0.7))),
            atol=1e-6,
        )


def test_config_validation_and_for_scene():
    with pytest.raises(ValueError):
        oc.OctreeConfig(leaf=0.0)
    with pytest.raises(ValueError):
        oc.OctreeConfig(size=(1.0, 2.0))

    class Info:
        size = (160.0, 160.0, 20.0)
        sensor_radius = 16.0

    cfg = oc.OctreeConfig.for_scene(Info(), leaf=4.0)
    assert cfg.grid_shape == (40, 40, 5) and cfg.look_radius == 16.0
    assert hash(cfg) == hash(oc.OctreeConfig.for_scene(Info(), leaf=4.0))
