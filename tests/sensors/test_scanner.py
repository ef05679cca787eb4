"""The scanner against a brute-force NumPy reference, occlusion, the 80% rate and its variants."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.scenes.bank import OBSTACLE
from octovox_jax.sensors.raycast import RayConfig, build_ray_accel
from octovox_jax.sensors.scanner import ScannerConfig, in_volume, scan
from octovox_jax.sensors.testing import make_synthetic_bank, object_view_poses

from .reference import scan_reference

# Probability 1, no candidate cap and budgets that decide every line of sight: the exact set.
EXACT_RAYS = RayConfig(coarse_iters=8, tail_iters=40, tail_budget=256, fine_iters=32)
SURE = ScannerConfig(success_prob=1.0, max_candidates=2048, ray=EXACT_RAYS)
OPEN = ScannerConfig(max_candidates=2048)  # the 80% scanner, with no budget effects
WALL_ENVS = 64  # every call on the wall scene uses this many envs (one compile per config)


@functools.partial(jax.jit, static_argnames=("cfg",))
def _scan(bank, accel, layout, pos, yaw, scanned, active, keys, cfg):
    """vmapped scan; the bank is an argument, so banks of one shape share a compile."""

    def one(lay, p, y, s, a, k):
        return scan(bank, accel, lay, p, y, s, a, k, cfg)

    return jax.vmap(one)(layout, pos, yaw, scanned, active, keys)


def _scan_batch(bank, accel, cfg):
    return functools.partial(_scan, bank, accel, cfg=cfg)


def _wall_envs(pos, yaw, n=WALL_ENVS):
    return np.zeros(n, np.int32), np.tile(pos, (n, 1)), np.full(n, yaw)


def test_bigscanner_matches_bruteforce_reference(synth):
    """(The sphere variant is checked on island-small below.)"""
    bank_np, bank, accel = synth
    cfg = dataclasses.replace(SURE, variant="bigscanner")
    n = 6
    lay, pos, yaw = object_view_poses(bank_np, n, seed=21, standoff=(0.5, 3.0))
    k, v = bank_np.vox_valid.shape[1:]
    rng = np.random.default_rng(0)
    scanned = rng.random((n, k, v)) < 0.3  # some voxels already scanned
    active = np.ones((n, k), bool)
    active[0, :] = [True, False, True]
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    new, newly = _scan_batch(bank, accel, cfg)(lay, pos, yaw, scanned, active, keys)
    new, newly = np.asarray(new), np.asarray(newly)
    total = 0
    for e in range(n):
        ref = scan_reference(bank_np, lay[e], pos[e], float(yaw[e]), scanned[e], active[e], cfg)
        got = new[e] & ~scanned[e]
        assert (new[e] | ~scanned[e]).all()  # scanned voxels stay scanned
        # Exact agreement but for voxels whose line of sight grazes an edge (rounding).
        assert (got != ref).sum() <= max(1, ref.sum() // 100), (e, (got != ref).sum(), ref.sum())
        np.testing.assert_array_equal(newly[e], got.sum(1))
        total += ref.sum()
    assert total > 100


def test_scan_matches_bruteforce_reference_on_island_small(island_small):
    bank_np, bank, accel = island_small
    lay, pos, yaw = object_view_poses(bank_np, 3, seed=5, standoff=(0.5, 2.0))
    k, v = bank_np.vox_valid.shape[1:]
    none, act = np.zeros((3, k, v), bool), np.ones((3, k), bool)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    # Env 0 with some voxels already scanned and one object switched off.
    done = none.copy()
    done[0] = np.random.default_rng(1).random((k, v)) < 0.3
    act0 = act.copy()
    act0[0, 5] = False
    new, newly = _scan_batch(bank, accel, SURE)(lay, pos, yaw, done, act0, keys)
    new0 = np.asarray(new[0])
    assert (new0 | ~done[0]).all() and not (new0 & ~done[0])[5].any()
    ref0 = scan_reference(bank_np, lay[0], pos[0], float(yaw[0]), done[0], act0[0], SURE)
    assert ((new0 & ~done[0]) != ref0).sum() <= max(1, ref0.sum() // 100)
    np.testing.assert_array_equal(np.asarray(newly[0]), (new0 & ~done[0]).sum(1))
    new, newly = _scan_batch(bank, accel, SURE)(lay, pos, yaw, none, act, keys)
    # The default budgets (160 candidates, short marches) find most of it (close up, more voxels
    # face the drone than the budget holds: the rest come in later decisions) and nothing else.
    cheap = ScannerConfig(success_prob=1.0)
    part = np.asarray(_scan_batch(bank, accel, cheap)(lay, pos, yaw, none, act, keys)[0])
    total = found = 0
    for e in range(3):
        ref = scan_reference(bank_np, lay[e], pos[e], float(yaw[e]), none[e], act[e], SURE)
        got = np.asarray(new[e])
        assert (got != ref).sum() <= max(1, ref.sum() // 100), (e, (got != ref).sum(), ref.sum())
        assert (part[e] & ~ref).sum() <= max(1, ref.sum() // 100)
        total += ref.sum()
        found += (part[e] & ref).sum()
    assert total > 50 and found >= 0.6 * total, (found, total)


def _wall_scene():
    """One box object (asset 0: 4 x 2 x 1.5 m) at (16, 16, 0), yaw 0, no stones; the drone at
    (16, 11.5, 0.75) faces +y. An obstacle slab at y in [13, 14) covers x < 16."""
    bank = make_synthetic_bank(
        grid_shape=(32, 32, 8), num_layouts=1, num_stones=0, num_objects=1, seed=0
    )
    bank = dataclasses.replace(
        bank,
        obj_pos=np.array([[[16.0, 16.0, 0.0]]], np.float32),
        obj_yaw=np.zeros((1, 1), np.float32),
        obj_asset=np.zeros((1, 1), np.int32),
    )
    a = 0
    cells = np.argwhere(bank.asset_grid[a] >= 0)
    order = bank.asset_grid[a][tuple(cells.T)]
    vox = np.zeros_like(bank.vox_pos)
    vox[0, 0, order] = bank.asset_origin[a] + (cells + 0.5) * bank.asset_pitch[a] + [16, 16, 0]
    valid = np.zeros_like(bank.vox_valid)
    valid[0, 0, order] = True
    occ = bank.occ.copy()
    occ[occ >= 3] = 0
    occ[0, 14:18, 15:17, 0:2] = 3  # the object's world cells (contract; unused by the rays)
    occ[0, 12:16, 13, 0:4] = OBSTACLE
    bank = dataclasses.replace(bank, occ=occ, vox_pos=vox, vox_valid=valid)
    pos = np.array([16.0, 11.5, 0.75], np.float32)
    return bank, pos, np.float32(np.pi / 2)


def test_occluded_and_far_side_voxels_are_never_scanned():
    bank_np, pos, yaw = _wall_scene()
    bank, accel = jax.tree.map(jnp.asarray, bank_np), build_ray_accel(bank_np)
    k, v = bank_np.vox_valid.shape[1:]
    keys = jax.random.split(jax.random.PRNGKey(1), WALL_ENVS)
    none, act = np.zeros((WALL_ENVS, k, v), bool), np.ones((WALL_ENVS, k), bool)
    new, _ = _scan_batch(bank, accel, OPEN)(*_wall_envs(pos, yaw), none, act, keys)
    ever = np.asarray(new).any(0)[0]
    vox = bank_np.vox_pos[0, 0]
    valid = bank_np.vox_valid[0, 0]
    assert ever.sum() > 20  # the unshadowed part of the near face is scanned
    assert not (ever & (vox[:, 0] < 16.0)).any()  # shadow of the slab (x < 16)
    assert not (ever & (vox[:, 1] > 16.5)).any()  # the far side of the box
    assert (vox[valid & (vox[:, 0] < 16) & (vox[:, 1] < 15.2), 0]).size > 10


def _open_scene():
    bank_np, pos, yaw = _wall_scene()
    bank_np.occ[0, 12:16, 13, 0:4] = 0  # no wall
    bank, accel = jax.tree.map(jnp.asarray, bank_np), build_ray_accel(bank_np)
    k, v = bank_np.vox_valid.shape[1:]
    none, act = np.zeros((WALL_ENVS, k, v), bool), np.ones((WALL_ENVS, k), bool)
    keys = jax.random.split(jax.random.PRNGKey(0), WALL_ENVS)
    visible = np.asarray(_scan_batch(bank, accel, SURE)(*_wall_envs(pos, yaw), none, act, keys)[0])
    assert (visible == visible[:1]).all()  # deterministic with p = 1
    return bank, accel, pos, yaw, none, act, visible[0]


def test_open_voxels_are_scanned_at_the_success_rate():
    bank, accel, pos, yaw, none, act, visible = _open_scene()
    n_vis = int(visible.sum())
    assert n_vis > 20
    new, newly = [], []
    for seed in range(3):
        keys = jax.random.split(jax.random.PRNGKey(10 + seed), WALL_ENVS)
        out = _scan_batch(bank, accel, OPEN)(*_wall_envs(pos, yaw), none, act, keys)
        new.append(np.asarray(out[0]))
        newly.append(np.asarray(out[1]))
    new, newly = np.concatenate(new), np.concatenate(newly)
    assert not (new & ~visible[None]).any()  # only visible voxels are ever scanned
    trials = len(new) * n_vis
    rate = new.sum() / trials
    sigma = np.sqrt(0.8 * 0.2 / trials)
    assert abs(rate - 0.8) < 4 * sigma, (rate, sigma)
    np.testing.assert_array_equal(newly.sum(-1), new.sum((1, 2)))


def test_inactive_objects_are_not_scanned(synth):
    bank_np, bank, accel = synth
    lay, pos, yaw = object_view_poses(bank_np, 6, seed=9)
    k, v = bank_np.vox_valid.shape[1:]
    active = np.zeros((6, k), bool)
    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    new, newly = _scan_batch(bank, accel, SURE)(
        lay, pos, yaw, np.zeros((6, k, v), bool), active, keys
    )
    assert not np.asarray(new).any() and not np.asarray(newly).any()


def test_small_budget_scans_everything_over_decisions():
    """A budget of 8 candidates per decision (random start) still reaches every visible voxel."""
    bank, accel, pos, yaw, none, act, visible = _open_scene()
    small = _scan_batch(bank, accel, dataclasses.replace(SURE, max_candidates=8))
    # Candidates are the unscanned voxels in the sphere, visible or not: each decision tests 8 of
    # them from a random start, so a visible voxel waits about n_in / 8 decisions (every env of
    # the batch is an independent run).
    n_in = int(np.asarray(in_volume(bank.vox_pos[0], pos, yaw, SURE)).sum())
    scanned, key = none, jax.random.PRNGKey(3)
    for _ in range(20 * n_in // 8):
        key, sub = jax.random.split(key)
        scanned, newly = small(
            *_wall_envs(pos, yaw), scanned, act, jax.random.split(sub, WALL_ENVS)
        )
        assert int(np.asarray(newly).sum(-1).max()) <= 8
        if (np.asarray(scanned) == visible[None]).all():
            break
    np.testing.assert_array_equal(np.asarray(scanned), np.broadcast_to(visible, scanned.shape))


def test_scanner_volumes():
    pos = jnp.array([10.0, 10.0, 2.0])
    yaw = jnp.float32(np.pi / 2)  # facing +y
    pts = jnp.array(
        [
            [10.0, 13.0, 2.0],
            [10.0, 15.9, 2.0],
            [10.0, 16.1, 2.0],
            [10.0, 7.0, 2.0],
            [12.9, 13.0, 2.0],
            [10.0, 13.0, 4.9],
            [10.0, 13.0, 5.1],
        ]
    )
    np.testing.assert_array_equal(
        np.asarray(in_volume(pts, pos, yaw, ScannerConfig())), [1, 1, 0, 0, 1, 1, 0]
    )
    big = ScannerConfig(variant="bigscanner", big_range=6.0, big_half_lat=30.0)
    pts = jnp.array(
        [
            [10.0, 7.0, 2.0],
            [15.9, 10.0, 2.0],
            [16.1, 10.0, 2.0],
            [13.0, 10.0, 3.7],
            [13.0, 10.0, 3.8],
            [7.0, 10.0, 0.3],
        ]
    )
    # tan(30 deg) * 3 m = 1.73 m of height at 3 m horizontal distance.
    np.testing.assert_array_equal(np.asarray(in_volume(pts, pos, yaw, big)), [1, 1, 0, 1, 0, 1])
    with pytest.raises(ValueError):
        ScannerConfig(variant="cone")
