"""cast_rays against trimesh's exact ray caster on the same geometry, and its building blocks."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.scenes.bank import BOUNDARY, OBJECT0
from octovox_jax.sensors.grid_sensor import GridSensorConfig
from octovox_jax.sensors.raycast import RayConfig, build_ray_accel, cast_rays, compact, prefix_sum
from octovox_jax.sensors.testing import free_poses, make_synthetic_bank, object_view_poses

from .reference import trimesh_cast, trimesh_scene

FAN = GridSensorConfig()
# Budgets large enough that nothing is left undecided in these small scenes.
EXACT = RayConfig(coarse_iters=8, tail_iters=40, tail_budget=256, pair_budget=1024, fine_iters=32)


_COMPILED = {}
BATCH = 6  # every fan call uses this many envs, so each bank and config compiles once


def _pad(n, *arrays):
    """Repeats the first entry of each array up to BATCH envs."""
    return [np.concatenate([a, np.repeat(a[:1], BATCH - n, 0)]) for a in arrays]


def _fan_cast(bank, accel, cfg=EXACT, max_dist=8.0):
    """vmapped, jitted fan cast for a bank (cached: compiles dominate the test time)."""
    key = (id(bank), cfg, max_dist)
    if key not in _COMPILED:
        body = jnp.asarray(FAN.body_dirs())

        def one(layout, pos, yaw, active):
            return cast_rays(bank, accel, layout, pos, body, max_dist, active, cfg, yaw=yaw)

        _COMPILED[key] = (bank, jax.jit(jax.vmap(one)))  # holding bank keeps its id unique
    return _COMPILED[key][1]


_cast = jax.jit(cast_rays, static_argnames=("cfg",))


def _world_fan(yaw: float) -> np.ndarray:
    body = FAN.body_dirs().astype(np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [c * body[:, 0] - s * body[:, 1], s * body[:, 0] + c * body[:, 1], body[:, 2]], -1
    )


def _on_voxel_surface(bank, layout, obj, vox, point, tol=2e-3):
    """Whether a world point lies on the cube of voxel vox of object slot obj (within tol)."""
    a = int(bank.obj_asset[layout, obj])
    cell = np.argwhere(np.asarray(bank.asset_grid[a]) == vox)[0]
    yaw = float(bank.obj_yaw[layout, obj])
    rel = point - np.asarray(bank.obj_pos[layout, obj], np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]])
    g = (local - np.asarray(bank.asset_origin[a])) / float(bank.asset_pitch[a])
    return bool(np.all(g >= cell - tol) and np.all(g <= cell + 1 + tol))


def _compare_fan(bank_np, hit, layout, pos, yaw, active, max_dist):
    """Asserts one env's fan equals trimesh's first hits; returns the codes seen."""
    dirs = _world_fan(float(yaw))
    scene = trimesh_scene(bank_np, int(layout), np.asarray(active), near=(pos, max_dist + 1.0))
    ref_d, ref_c, ref_o, _ = trimesh_cast(scene, np.asarray(pos, np.float64), dirs, max_dist)
    dist, code = np.asarray(hit.dist, np.float64), np.asarray(hit.code)
    assert np.asarray(hit.resolved).all()
    np.testing.assert_allclose(dist, ref_d, atol=2e-3, rtol=0)
    # Classes agree except for rays through an edge shared by two materials at the same distance.
    assert np.mean(code == ref_c) > 0.995, np.flatnonzero(code != ref_c)
    for r in np.flatnonzero((code >= OBJECT0) & (code == ref_c)):
        point = pos + dist[r] * dirs[r]
        assert _on_voxel_surface(bank_np, int(layout), int(hit.obj[r]), int(hit.vox[r]), point)
    return code


def test_fan_matches_trimesh_random_poses(synth):
    bank_np, bank, accel = synth
    n = 6
    lay, pos, yaw = free_poses(bank_np, n // 2, seed=5, z_range=(0.5, 5.0))
    lay2, pos2, yaw2 = object_view_poses(bank_np, n - n // 2, seed=6, standoff=(0.5, 4.0))
    lay, pos, yaw = (
        np.concatenate([lay, lay2]),
        np.concatenate([pos, pos2]),
        np.concatenate([yaw, yaw2]),
    )
    active = np.ones((n, bank_np.obj_class.shape[1]), bool)
    hits = _fan_cast(bank, accel)(lay, pos, yaw, active)
    seen = []
    for e in range(n):
        hit = jax.tree.map(lambda x, e=e: x[e], hits)
        seen.append(_compare_fan(bank_np, hit, lay[e], pos[e], yaw[e], active[e], 8.0))
    seen = np.concatenate(seen)
    # The poses exercise every material: nothing, walls/ground, stones and objects.
    assert {0, 1, 2} <= set(seen) and (seen >= OBJECT0).sum() > 50


def test_occluded_object_rays_stop_at_the_stone(synth):
    """Rays aimed at an object's voxels from behind a stone hit the stone (trimesh agrees)."""
    bank_np, bank, accel = synth
    occ = np.asarray(bank_np.occ)
    found = 0
    rng = np.random.default_rng(0)
    for lay in range(bank_np.info.num_layouts):
        stones = np.argwhere(occ[lay] == 2)
        for k in range(bank_np.obj_class.shape[1]):
            vox = bank_np.vox_pos[lay, k][bank_np.vox_valid[lay, k]]
            for c in stones[rng.permutation(len(stones))[:40]]:
                stone = (c + 0.5) * bank_np.info.pitch
                target = vox[rng.integers(len(vox))]
                back = stone + (stone - target) / np.linalg.norm(stone - target) * 1.5
                cell = np.floor(back).astype(int)
                if np.any(back < 1.5) or np.any(back > np.array(bank_np.info.size) - 1.5):
                    continue
                if occ[lay][tuple(cell)] != 0:
                    continue
                dirs = target - back
                d = dirs / np.linalg.norm(dirs)
                two = np.stack([d, -d]).astype(np.float32)  # the [2]-ray shape of the faces test
                hit = _cast(
                    bank,
                    accel,
                    lay,
                    back.astype(np.float32),
                    two,
                    30.0,
                    np.ones(3, bool),
                    cfg=EXACT,
                )
                scene = trimesh_scene(bank_np, lay, np.ones(3, bool))
                ref = trimesh_cast(scene, back, d[None], 30.0)
                assert int(hit.code[0]) == ref[1][0]
                np.testing.assert_allclose(float(hit.dist[0]), ref[0][0], atol=2e-3)
                found += int(ref[1][0] == 2)
                break
    assert found >= 2


def test_inactive_objects_are_invisible(synth):
    bank_np, bank, accel = synth
    lay, pos, yaw = object_view_poses(bank_np, 2, seed=11)
    k = bank_np.obj_class.shape[1]
    active = np.ones((2, k), bool)
    fan = _fan_cast(bank, accel)
    lay, pos, yaw, active = _pad(2, lay, pos, yaw, active)
    full = fan(lay, pos, yaw, active)
    # Hide every object the fan sees in env 0 and the first slot in env 1.
    seen = np.unique(np.asarray(full.obj[0]))
    active[0, seen[seen >= 0]] = False
    active[1, 0] = False
    part = fan(lay, pos, yaw, active)
    for e in range(2):
        hidden = np.flatnonzero(~active[e])
        assert not np.isin(np.asarray(part.obj[e]), hidden).any()
        hit = jax.tree.map(lambda x, e=e: x[e], part)
        _compare_fan(bank_np, hit, lay[e], pos[e], yaw[e], active[e], 8.0)
    assert (np.asarray(full.code[0]) >= OBJECT0).any()


def test_volume_faces_and_range(synth):
    bank_np, bank, accel = synth
    lay, pos, _ = free_poses(bank_np, 1, seed=2, z_range=(2.0, 3.0))
    dirs = np.array([[0, 0, -1.0], [0, 0, 1.0]], np.float32)
    occ = np.asarray(bank_np.occ[lay[0]])
    c = np.floor(pos[0]).astype(int)
    above_free = not occ[c[0], c[1], c[2] :].any()
    below_free = not occ[c[0], c[1], : c[2] + 1].any()
    hit = _cast(bank, accel, lay[0], pos[0], dirs, 100.0, np.ones(3, bool), cfg=EXACT)
    if below_free:  # straight down onto the ground plane: floor code, exact height
        assert int(hit.code[0]) == BOUNDARY
        np.testing.assert_allclose(float(hit.dist[0]), pos[0, 2], atol=1e-4)
    if above_free:  # straight up: open sky, nothing within range
        assert int(hit.code[1]) == 0 and float(hit.dist[1]) == pytest.approx(100.0)
    short = _cast(bank, accel, lay[0], pos[0], dirs, 0.5, np.ones(3, bool), cfg=EXACT)
    np.testing.assert_array_equal(np.asarray(short.code), 0)
    np.testing.assert_allclose(np.asarray(short.dist), 0.5)
    assert above_free or below_free


def test_world_dirs_equal_yaw_frame_dirs(synth):
    bank_np, bank, accel = synth
    lay, pos, yaw = free_poses(bank_np, BATCH, seed=8)
    active = np.ones((BATCH, 3), bool)
    a = jax.tree.map(lambda x: x[0], _fan_cast(bank, accel)(lay, pos, yaw, active))
    world = _world_fan(float(yaw[0])).astype(np.float32)
    b = _cast(bank, accel, lay[0], pos[0], world, 8.0, np.ones(3, bool), cfg=EXACT)
    np.testing.assert_allclose(np.asarray(a.dist), np.asarray(b.dist), atol=1e-4)
    assert np.mean(np.asarray(a.code) == np.asarray(b.code)) > 0.995


def test_budgets_flag_undecided_rays_instead_of_guessing(synth):
    bank_np, bank, accel = synth
    lay, pos, yaw = object_view_poses(bank_np, BATCH, seed=4, standoff=(0.5, 1.5))
    active = np.ones((BATCH, bank_np.obj_class.shape[1]), bool)
    tight = dataclasses.replace(EXACT, coarse_iters=2, tail_budget=4, tail_iters=2, pair_budget=8)
    exact = _fan_cast(bank, accel)(lay, pos, yaw, active)
    cheap = _fan_cast(bank, accel, tight)(lay, pos, yaw, active)
    res = np.asarray(cheap.resolved)
    assert (~res).sum() > 100  # the tiny budgets really ran out
    for f in ("dist", "code", "obj", "vox"):  # decided rays are exact
        np.testing.assert_allclose(
            np.asarray(getattr(cheap, f))[res], np.asarray(getattr(exact, f))[res], atol=1e-5
        )
    # Undecided rays report a real surface no nearer than the true first hit, or nothing hit with a
    # distance that is known to be free (never past the true first hit).
    code, dist = np.asarray(cheap.code)[~res], np.asarray(cheap.dist)[~res]
    true = np.asarray(exact.dist)[~res]
    assert (dist[code > 0] >= true[code > 0] - 1e-4).all()
    assert (dist[code == 0] <= true[code == 0] + 1e-4).all()
    assert (code == 0).sum() > 20 and (code > 0).sum() > 20


@pytest.mark.parametrize("scene", ["island_small", "island_large"])
def test_real_banks_match_trimesh(scene, request):
    bank_np, bank, accel = request.getfixturevalue(scene)
    info = bank_np.info
    lay, pos, yaw = free_poses(bank_np, 1, seed=3, z_range=(0.5, 4.0))
    lay2, pos2, yaw2 = object_view_poses(bank_np, 1, seed=4, standoff=(0.5, 2.5))
    lay, pos, yaw = np.r_[lay, lay2], np.r_[pos, pos2], np.r_[yaw, yaw2]
    active = np.ones((2, bank_np.obj_class.shape[1]), bool)
    hits = _fan_cast(bank, accel, max_dist=info.sensor_radius)(lay, pos, yaw, active)
    codes = []
    for e in range(2):
        hit = jax.tree.map(lambda x, e=e: x[e], hits)
        r = info.sensor_radius
        codes.append(_compare_fan(bank_np, hit, lay[e], pos[e], yaw[e], active[e], r))
    assert (np.concatenate(codes) >= OBJECT0).sum() > 5


def test_prefix_sum_and_compact_match_numpy():
    rng = np.random.default_rng(0)
    for n in (1, 97, 1620):
        x = rng.integers(0, 7, n).astype(np.int32)
        np.testing.assert_array_equal(np.asarray(prefix_sum(jnp.asarray(x))), np.cumsum(x))
        mask = rng.random(n) < 0.3
        for budget in (1, n):
            idx, valid = compact(jnp.asarray(mask), budget)
            want = np.flatnonzero(mask)[:budget]
            assert int(np.asarray(valid).sum()) == len(want)
            np.testing.assert_array_equal(np.asarray(idx)[: len(want)], want)


def test_bank_without_object_slots():
    bank_np = make_synthetic_bank(
        grid_shape=(12, 12, 6), num_layouts=1, num_stones=2, num_objects=0
    )
    assert bank_np.obj_class.shape[1] == 0
    bank, accel = jax.tree.map(jnp.asarray, bank_np), build_ray_accel(bank_np)
    dirs = np.array([[1.0, 0, 0], [0, 0, -1.0]], np.float32)
    pos = np.array([6.0, 6.0, 3.0], np.float32)
    hit = _cast(bank, accel, 0, pos, dirs, 30.0, np.zeros(0, bool), cfg=EXACT)
    assert set(np.asarray(hit.code).tolist()) <= {1, 2} and np.asarray(hit.resolved).all()
    np.testing.assert_allclose(float(hit.dist[1]), 3.0, atol=1e-4)  # the ground


def test_static_distance_grid_is_chebyshev_and_cached(tmp_path, monkeypatch):
    """The free-cube marches' distance grid equals a brute-force Chebyshev distance to the walls
    and obstacles inside the open box; it is written to and read from the on-disk cache, and an
    unusable cache file is recomputed."""
    from octovox_jax.scenes.bank import OBSTACLE
    from octovox_jax.sensors import raycast

    monkeypatch.setenv("OCTOVOX_CACHE", str(tmp_path))
    bank = make_synthetic_bank(num_layouts=2, seed=3)
    occ = np.asarray(bank.occ)
    lo, hi = raycast._wall_ring(occ)
    for i in range(occ.shape[0]):
        static = np.zeros(occ.shape[1:], bool)
        box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
        static[box] = np.isin(occ[i][box], (BOUNDARY, OBSTACLE))
        solid = np.argwhere(static)
        cells = np.indices(static.shape).reshape(3, -1).T
        brute = np.full(len(cells), 255)
        for start in range(0, len(solid), 64):  # chunks keep the pairwise array small
            d = np.abs(cells[:, None, :] - solid[None, start : start + 64]).max(-1).min(1)
            brute = np.minimum(brute, d)
        got = np.asarray(build_ray_accel(bank, use_cache=False).static_dist[i])
        np.testing.assert_array_equal(got.reshape(-1), np.minimum(brute, 255))
    assert not (tmp_path / "accel").exists()  # use_cache=False writes nothing

    first = np.asarray(build_ray_accel(bank).static_dist)
    (path,) = (tmp_path / "accel").glob("static-dist-*.npz")

    def fail(*a):
        raise AssertionError("recomputed although the cache file is intact")

    with monkeypatch.context() as m:
        m.setattr(raycast, "_static_dist", fail)
        np.testing.assert_array_equal(np.asarray(build_ray_accel(bank).static_dist), first)
    path.write_bytes(b"not an npz")
    np.testing.assert_array_equal(np.asarray(build_ray_accel(bank).static_dist), first)
    with np.load(path) as z:  # rewritten whole
        np.testing.assert_array_equal(z["static_dist"], first)
