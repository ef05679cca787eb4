"""The simulated detector: exact cases against NumPy, and its confusion statistics."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.scenes.bank import VOC_CLASSES
from octovox_jax.semantics import detector as dt

# The default fan: 6 degree cells, 27 latitudes within +-81 degrees, 60 longitudes over 360 degrees.
LAT = np.radians(-78.0 + 6.0 * np.arange(27)).astype(np.float32)
LON = np.radians(-177.0 + 6.0 * np.arange(60)).astype(np.float32)
FAR = 100.0
COW, HORSE, SHEEP, BUS = (VOC_CLASSES.index(c) for c in ("cow", "horse", "sheep", "bus"))


def empty_fan():
    return np.full((27, 60), -1, np.int32), np.full((27, 60), FAR, np.float32)


def cell(lat_deg, lon_deg):
    """(row, col) of the fan cell whose centre is at (lat_deg, lon_deg)."""
    return int(round((lat_deg + 78.0) / 6.0)), int(round((lon_deg + 177.0) / 6.0))


def ref_in_view(obj, dist, obj_class, cfg):
    """Objects with at least min_cells cells in the frustum, by explicit loops."""
    k = len(obj_class)
    counts = np.zeros(k, int)
    for i, la in enumerate(LAT):
        for j, lo in enumerate(LON):
            s = obj[i, j]
            inside = abs(math.degrees(lo)) <= cfg.fov_h_deg / 2 + 1e-4
            inside &= abs(math.degrees(la)) <= cfg.fov_v_deg / 2 + 1e-4
            if s >= 0 and inside and dist[i, j] <= cfg.max_range:
                counts[s] += 1
    return (counts >= cfg.min_cells) & (np.asarray(obj_class) >= 0)


def test_confusion_off_reports_exactly_the_objects_in_view():
    cfg = dt.DetectorConfig(confusion=False, max_range=30.0, min_cells=2)
    rng = np.random.default_rng(0)
    det_fn = jax.jit(lambda o, d, c, k: dt.detect(o, d, LON, LAT, c, k, cfg))
    n_seen = 0
    for trial in range(20):
        obj, dist = empty_fan()
        k = 6
        for s in range(k):  # random rectangles, some in front, some behind, some straddling
            r0, c0 = rng.integers(8, 18), rng.integers(20, 38)
            h, w = rng.integers(1, 4), rng.integers(1, 5)
            cols = (c0 + np.arange(w)) % 60
            obj[r0 : r0 + h][:, cols] = s
            dist[r0 : r0 + h][:, cols] = rng.uniform(1.0, 40.0)
        obj_class = rng.integers(0, 20, k).astype(np.int32)
        obj_class[5] = -1  # an empty slot never reports, even if its id is in the fan
        det = det_fn(obj, dist, obj_class, jax.random.PRNGKey(trial))
        want = ref_in_view(obj, dist, obj_class, cfg)
        np.testing.assert_array_equal(np.asarray(det.detected), want)
        np.testing.assert_array_equal(np.asarray(det.label), np.where(want, obj_class, -1))
        assert int(det.count) == want.sum()
        n_seen += want.sum()
    assert 10 < n_seen < 100  # of 100 real objects: some in view, some not


def test_hidden_fraction_hand_cases():
    cfg = dt.DetectorConfig()
    obj, dist = empty_fan()
    # Object 0: 3 x 3 block straight ahead at 10 m; a stone column at 5 m on its left edge.
    rows = [cell(la, 0)[0] for la in (-6, 0, 6)]
    cols = [cell(0, lo)[1] for lo in (-3, 3, 9)]
    for r in rows:
        obj[r, cols] = 0
        dist[r, cols] = 10.0
        dist[r, cols[-1] + 1] = 5.0  # left neighbours (larger longitude = left) are nearer
    # Object 1: 2 x 4 block straddling the frustum's right edge (lon -39 .. -21 deg), 20 m.
    r1 = [cell(0, 0)[0], cell(6, 0)[0]]
    c1 = [cell(0, lo)[1] for lo in (-39, -33, -27, -21)]
    for r in r1:
        obj[r, c1] = 1
        dist[r, c1] = 20.0
    # Object 2: one cell above the frustum (lat 24 > 22.5).
    obj[cell(24, 0)] = 2
    dist[cell(24, 0)] = 3.0
    vis = jax.jit(lambda o, d, f=None: dt.object_visibility(o, d, LON, LAT, 3, cfg, f))
    v = vis(obj, dist)
    np.testing.assert_array_equal(np.asarray(v.visible), [9, 4, 0])
    np.testing.assert_array_equal(np.asarray(v.total), [9, 8, 1])
    np.testing.assert_array_equal(np.asarray(v.occluded), [3, 0, 0])
    np.testing.assert_allclose(np.asarray(v.hidden), [3 / 12, 4 / 8, 1.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(v.dist), [10.0, 20.0, 0.0], atol=1e-5)
    # A caller-supplied footprint replaces the estimate.
    v2 = vis(obj, dist, jnp.array([18.0, 8.0, 2.0]))
    np.testing.assert_allclose(np.asarray(v2.hidden), [0.5, 0.5, 1.0], atol=1e-6)
    det = jax.jit(dt.detect, static_argnums=6)(
        obj, dist, LON, LAT, jnp.array([COW, BUS, COW]), jax.random.PRNGKey(0), cfg
    )
    np.testing.assert_array_equal(np.asarray(det.detected), [True, True, False])


def test_p_correct_formula():
    cfg = dt.DetectorConfig()
    p = dt.p_correct(jnp.array([1.0, 2.0, 12.0, 12.0, 60.0]), jnp.array([0, 0, 0, 0.5, 1.0]), cfg)
    want = [0.95, 0.95, 0.95 - 0.4, 0.95 - 0.4 - 0.25, 0.1]
    np.testing.assert_allclose(np.asarray(p), want, atol=1e-6)
    off = dt.p_correct(jnp.array([50.0]), jnp.array([1.0]), dt.DetectorConfig(confusion=False))
    assert float(off[0]) == 1.0


def _block_fan(d, occluded):
    """A fully visible 3 x 3 object (slot 0) ahead at distance d, optionally with a near stone."""
    obj, dist = empty_fan()
    rows = [cell(la, 0)[0] for la in (-6, 0, 6)]
    cols = [cell(0, lo)[1] for lo in (-3, 3, 9)]
    for r in rows:
        obj[r, cols] = 0
        dist[r, cols] = d
        if occluded:
            dist[r, cols[-1] + 1] = 0.5 * d
    return obj, dist


@pytest.mark.parametrize("occluded", [False, True])
def test_confusion_rate_rises_with_distance_as_configured(occluded):
    cfg = dt.DetectorConfig()
    n = 4000
    obj_class = jnp.array([COW], jnp.int32)
    keys = jax.random.split(jax.random.PRNGKey(7 + occluded), n)
    hidden = 0.25 if occluded else 0.0
    run = jax.jit(
        jax.vmap(lambda k, o, di: dt.detect(o, di, LON, LAT, obj_class, k, cfg), (0, None, None))
    )
    rates = []
    for d in (2.0, 8.0, 14.0, 20.0):
        det = run(keys, *_block_fan(d, occluded))
        assert bool(jnp.all(det.detected[:, 0]))
        lab = np.asarray(det.label[:, 0])
        wrong = lab != COW
        p = 0.95 - 0.04 * (d - 2.0) - 0.5 * hidden
        sigma = math.sqrt(p * (1 - p) / n)
        assert abs(wrong.mean() - (1 - p)) < 4 * sigma + 1e-3, (d, wrong.mean(), 1 - p)
        # Wrong labels come from the cow's confusion row only, in its proportions (0.5 / 0.5).
        assert set(np.unique(lab[wrong])) <= {HORSE, SHEEP}
        if wrong.sum() > 200:
            share = (lab[wrong] == HORSE).mean()
            assert abs(share - 0.5) < 4 * math.sqrt(0.25 / wrong.sum())
        rates.append(wrong.mean())
    assert rates == sorted(rates) and rates[-1] > rates[0] + 0.5


def test_confusion_matrix_rows():
    m = dt.confusion_matrix(dt.DetectorConfig())
    assert m.shape == (20, 20)
    np.testing.assert_allclose(m.sum(axis=1), 1.0, atol=1e-6)
    assert np.all(np.diag(m) == 0)
    groups = [("bus", "car", "train"), ("cow", "horse", "sheep"), ("bicycle", "motorbike")]
    for g in groups:
        for a in g:
            for b in g:
                if a != b:
                    assert m[VOC_CLASSES.index(a), VOC_CLASSES.index(b)] > 0
    with pytest.raises(ValueError):
        dt.DetectorConfig(table=(("cow", (("unicorn", 1.0),)),))


def test_no_wrap_fan_edges_are_not_neighbours():
    cfg_wrap = dt.DetectorConfig(fov_h_deg=360.0)
    cfg_flat = dt.DetectorConfig(fov_h_deg=360.0, wrap_lon=False)
    obj, dist = empty_fan()
    r = cell(0, 0)[0]
    obj[r, 0] = 0  # first column; the last column holds a nearer stone
    dist[r, 0] = 10.0
    dist[r, 59] = 2.0
    occ_wrap = dt.object_visibility(obj, dist, LON, LAT, 1, cfg_wrap).occluded
    occ_flat = dt.object_visibility(obj, dist, LON, LAT, 1, cfg_flat).occluded
    assert int(occ_wrap[0]) == 1 and int(occ_flat[0]) == 0


def test_zero_distance_neighbour_is_no_occluder():
    cfg = dt.DetectorConfig()
    obj, dist = empty_fan()
    r, c = cell(0, 3)
    obj[r, c] = 0
    dist[r, c] = 10.0
    dist[r, c + 1] = 0.0  # "no reading"
    dist[r, c - 1] = 4.0  # a real occluder
    v = jax.jit(lambda o, d: dt.object_visibility(o, d, LON, LAT, 1, cfg))(obj, dist)
    assert int(v.occluded[0]) == 1 and float(v.hidden[0]) == pytest.approx(0.5)


def test_frustum_window_equals_the_whole_fan_computation():
    """Angles known at trace time take the frustum-window path; traced angles the whole-fan one."""
    rng = np.random.default_rng(7)
    cfg = dt.DetectorConfig()
    obj = rng.integers(-1, 4, (27, 60)).astype(np.int32)
    dist = rng.uniform(0.5, 20.0, (27, 60)).astype(np.float32)
    window = jax.jit(lambda o, d: dt.object_visibility(o, d, LON, LAT, 4, cfg))(obj, dist)
    whole = jax.jit(lambda o, d, lo, la: dt.object_visibility(o, d, lo, la, 4, cfg))(
        obj, dist, LON, LAT
    )
    assert int(np.sum(window.visible)) > 0 and int(np.sum(window.occluded)) > 0
    for a, b in zip(jax.tree.leaves(window), jax.tree.leaves(whole), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5)
