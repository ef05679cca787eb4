"""Grid sensor: geometry, mbaske's distance coding, channels, yaw rotation, smallcam, visibility."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from octovox_jax.scenes.bank import OBJECT0
from octovox_jax.sensors.grid_sensor import GridSensorConfig, grid_sensor, proximity
from octovox_jax.sensors.raycast import RayConfig
from octovox_jax.sensors.testing import object_view_poses

RAY = RayConfig(tail_budget=256, pair_budget=1024, fine_iters=32, tail_iters=40)
# The bare ray fan: these tests check how rays become channels (projected sampling, which adds
# object voxels between the rays, is checked against an oracle in test_grid_visibility.py).
PANO = GridSensorConfig(ray=RAY, sampling="centre")
PROJ = dataclasses.replace(PANO, sampling="projected")
_COMPILED = {}


def _read(bank, accel, cfg):
    key = (id(bank), cfg)
    if key not in _COMPILED:

        def one(layout, pos, yaw, scanned, active):
            return grid_sensor(bank, accel, layout, pos, yaw, scanned, active, cfg)

        _COMPILED[key] = (bank, jax.jit(jax.vmap(one)))
    return _COMPILED[key][1]


def _poses(bank_np, seed, n=3):
    """Three poses facing objects: every call uses 3 envs, so each config compiles once."""
    lay, pos, yaw = object_view_poses(bank_np, n, seed=seed, standoff=(1.0, 4.0))
    k, v = bank_np.vox_valid.shape[1:]
    return lay, pos, yaw, np.zeros((n, k, v), bool), np.ones((n, k), bool)


def test_geometry_follows_mbaske():
    assert PANO.shape == (27, 60, 4)
    small = GridSensorConfig(variant="smallcam")
    assert small.shape == (27, 10, 4)  # ceil(55 / 6) cells, padded to 60 degrees
    lat, lon = PANO.cell_angles()
    np.testing.assert_allclose(lat[[0, 13, 26]], [78.0, 0.0, -78.0])
    np.testing.assert_allclose(lon[[0, 29, 30, 59]], [-177.0, -3.0, 3.0, 177.0])
    np.testing.assert_allclose(small.cell_angles()[1][[0, 9]], [-27.0, 27.0])
    d = PANO.body_dirs().reshape(27, 60, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-6)
    # Row 13 is the horizon; column 45 (lon +93 deg) points right of forward (-y), 15 left (+y).
    assert abs(d[13, 45, 2]) < 1e-6 and d[13, 45, 1] < -0.99 and d[13, 15, 1] > 0.99
    assert d[0, 0, 2] > 0.97  # row 0 is north (up)
    with pytest.raises(ValueError):
        GridSensorConfig(variant="fisheye")


def test_proximity_is_mbaskes_weighted_curve():
    d = np.array([0.0, 1.0, 2.875, 4.75, 8.5, 16.0, 20.0], np.float32)  # min 1 m, max 16 m
    n = np.array([0.0, 0.0, 0.125, 0.25, 0.5, 1.0, 1.0])
    w = 0.75
    want = 1 - n / (w + n) * (w + 1)  # Sigmoid(norm, weight) of DistanceNormalization.cs
    np.testing.assert_allclose(np.asarray(proximity(d, 1.0, 16.0, w)), want, atol=1e-6)
    np.testing.assert_allclose(np.asarray(proximity(d, 1.0, 16.0, w))[[4]], [0.3], atol=1e-6)
    np.testing.assert_allclose(np.asarray(proximity(d, 1.0, 16.0, 1.0)), 1 - n, atol=1e-6)


def test_channels_encode_the_rays(synth):
    bank_np, bank, accel = synth
    lay, pos, yaw, none, act = _poses(bank_np, seed=1)
    r = _read(bank, accel, PANO)(lay, pos, yaw, none, act)
    grid, code, dist = np.asarray(r.grid), np.asarray(r.code), np.asarray(r.dist)
    prox = np.asarray(proximity(dist, 1.0, 8.0, 0.75))
    np.testing.assert_allclose(grid[..., 0], np.where(code == 1, prox, 0), atol=1e-6)
    np.testing.assert_allclose(grid[..., 1], np.where(code == 2, prox, 0), atol=1e-6)
    np.testing.assert_array_equal(grid[..., 3], code >= OBJECT0)
    np.testing.assert_array_equal(grid[..., 2], code >= OBJECT0)  # nothing scanned yet
    assert (code == 1).any() and (code == 2).any() and (code >= OBJECT0).sum() > 30
    np.testing.assert_array_equal(np.asarray(r.obj) >= 0, code >= OBJECT0)
    # Scanned voxels leave the voxel channel but stay objects; without voxel vision it is empty.
    seen = np.zeros_like(none)
    for e in range(3):
        hit = code[e] >= OBJECT0
        seen[e, np.asarray(r.obj)[e][hit][::2], np.asarray(r.vox)[e][hit][::2]] = True
    r2 = _read(bank, accel, PANO)(lay, pos, yaw, seen, act)
    g2 = np.asarray(r2.grid)
    np.testing.assert_array_equal(g2[..., 3], grid[..., 3])
    was_seen = seen[np.arange(3)[:, None, None], np.maximum(r.obj, 0), np.maximum(r.vox, 0)]
    np.testing.assert_array_equal(g2[..., 2], (code >= OBJECT0) & ~was_seen)
    assert 0 < g2[..., 2].sum() < grid[..., 2].sum()
    blind = dataclasses.replace(PANO, voxel_channel=False)
    g3 = np.asarray(_read(bank, accel, blind)(lay, pos, yaw, none, act).grid)
    assert not g3[..., 2].any()
    np.testing.assert_array_equal(g3[..., [0, 1, 3]], grid[..., [0, 1, 3]])


def test_yaw_rotates_the_grid(synth):
    bank_np, bank, accel = synth
    lay, pos, yaw, none, act = _poses(bank_np, seed=2)
    read = _read(bank, accel, PANO)
    base = read(lay, pos, yaw, none, act)
    for m in (1, 7, -13):
        turned = read(lay, pos, yaw + np.deg2rad(6.0 * m), none, act)
        # Turning left by m cells moves what column j saw to column j + m.
        rolled = np.roll(np.asarray(base.code), m, axis=2)
        assert np.mean(np.asarray(turned.code) == rolled) > 0.99
        close = np.abs(np.asarray(turned.dist) - np.roll(np.asarray(base.dist), m, axis=2))
        assert np.mean(close < 1e-3) > 0.99


def test_smallcam_sees_only_forward(synth):
    bank_np, bank, accel = synth
    lay, pos, yaw, none, act = _poses(bank_np, seed=3)
    small = dataclasses.replace(PANO, variant="smallcam")
    pano = _read(bank, accel, PANO)(lay, pos, yaw, none, act)
    cam = _read(bank, accel, small)(lay, pos, yaw, none, act)
    # The camera's 10 columns are the panorama's columns 25..34 (lon -27 .. +27 degrees).
    np.testing.assert_allclose(np.asarray(cam.grid), np.asarray(pano.grid)[:, :, 25:35], atol=1e-6)
    # Facing away from the object it was looking at, the camera loses it; the panorama does not.
    k = np.array(
        [
            np.bincount(np.asarray(pano.obj)[e][np.asarray(pano.obj)[e] >= 0]).argmax()
            for e in range(3)
        ]
    )
    back = yaw + np.pi
    pano_b = _read(bank, accel, PANO)(lay, pos, back, none, act)
    cam_b = _read(bank, accel, small)(lay, pos, back, none, act)
    for e in range(3):
        assert (np.asarray(pano_b.obj)[e] == k[e]).any()
        assert not (np.asarray(cam_b.obj)[e] == k[e]).any()


@pytest.mark.parametrize("cfg", [PANO, PROJ], ids=["centre", "projected"])
def test_inactive_objects_are_invisible_in_the_grid(synth, cfg):
    bank_np, bank, accel = synth
    lay, pos, yaw, none, act = _poses(bank_np, seed=4)
    read = _read(bank, accel, cfg)
    full = read(lay, pos, yaw, none, act)
    hide = act.copy()
    hide[:, :] = False
    off = read(lay, pos, yaw, none, hide)
    assert np.asarray(full.grid)[..., 3].sum() > 10
    assert not np.asarray(off.grid)[..., 2:].any()
    assert (np.asarray(off.obj) == -1).all()


def test_projected_sampling_adds_objects_without_changing_ray_hits(synth):
    bank_np, bank, accel = synth
    lay, pos, yaw, none, act = _poses(bank_np, seed=5)
    centre = _read(bank, accel, PANO)(lay, pos, yaw, none, act)
    proj = _read(bank, accel, PROJ)(lay, pos, yaw, none, act)
    c_obj, p_obj = np.asarray(centre.obj), np.asarray(proj.obj)
    hit = c_obj >= 0
    # Cells whose ray hit an object keep that hit exactly; the others may gain an object slot
    # at the distance of its registered voxel, never nearer than the ray's own hit allows.
    np.testing.assert_array_equal(p_obj[hit], c_obj[hit])
    np.testing.assert_array_equal(np.asarray(proj.vox)[hit], np.asarray(centre.vox)[hit])
    np.testing.assert_allclose(np.asarray(proj.dist)[hit], np.asarray(centre.dist)[hit])
    gained = (p_obj >= 0) & ~hit
    assert gained.any()
    np.testing.assert_array_equal(np.asarray(proj.code)[gained], OBJECT0 + p_obj[gained])
    np.testing.assert_array_equal(np.asarray(proj.grid)[..., 3], p_obj >= 0)
    # Boundary and obstacle channels stay the rays'.
    np.testing.assert_allclose(np.asarray(proj.grid)[..., :2], np.asarray(centre.grid)[..., :2])
    # The voxel distance: that voxel's centre, within range.
    e, i, j = np.nonzero(gained)
    vp = bank_np.vox_pos[lay[e], p_obj[e, i, j], np.asarray(proj.vox)[e, i, j]]
    np.testing.assert_allclose(
        np.linalg.norm(vp - pos[e], axis=1), np.asarray(proj.dist)[e, i, j], rtol=1e-5
    )


def test_bad_sampling_is_a_clear_error():
    with pytest.raises(ValueError, match="centre, projected"):
        GridSensorConfig(sampling="subrays")


def test_packed_projection_equals_the_padded_slots(island_large):
    """The projection over each layout's packed real voxels (RayAccel.pack_*) reads exactly what
    the padded [K, V] slots give: same cells, objects, voxels, distances, channels, for random
    scanned masks and active subsets."""
    from octovox_jax.sensors.raycast import unpacked

    host, bank, accel = island_large
    lay, pos, yaw, _, _ = _poses(host, seed=11, n=8)
    rng = np.random.default_rng(4)
    k, v = host.vox_valid.shape[1:]
    scanned = rng.random((8, k, v)) < 0.4
    active = rng.random((8, k)) < 0.7
    assert accel.pack_index.shape[1] < k * v  # the padding is really dropped
    cfg = dataclasses.replace(PROJ, ray=RayConfig())

    def read(acc):
        fn = jax.jit(jax.vmap(lambda *a: grid_sensor(bank, acc, *a, cfg)))
        return fn(lay, pos, yaw, scanned, active)

    a, b = read(accel), read(unpacked(accel))
    for name in ("grid", "dist", "code", "obj", "vox"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))
    assert np.asarray(a.grid)[..., 3].sum() > 0  # objects are in view
