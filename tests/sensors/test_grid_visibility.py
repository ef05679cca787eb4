"""The grid sensor registers every object and unscanned voxel with an unoccluded part in a cell.

Oracle: trimesh's ray caster over the layout's triangles (static cells, ground, every active
object's voxel cubes; ``reference.trimesh_scene``) at 8 x 8 rays per 6-degree cell (0.75 degrees),
cast through every cell near an object. An object is visible in the oracle when one of its fine
rays is the first hit; the sensor registers it when a cell's ``reading.obj`` is its slot. Scene
and poses differ from the other sensor tests: island-large, seed 5, random poses 4-16 m from
objects (docs/grid-sensor.md reports the per-class, per-distance figures this test prints).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from octovox_jax.sensors.grid_sensor import GridSensorConfig, grid_sensor
from octovox_jax.sensors.raycast import build_ray_accel

from .reference import trimesh_scene

SUB = 8  # fine rays per cell edge: 0.75 degrees, 8x finer than a cell
PROJ = GridSensorConfig()
CENTRE = dataclasses.replace(PROJ, sampling="centre")
BANDS = ((4.0, 8.0), (8.0, 12.0), (12.0, 16.0))


@pytest.fixture(scope="module")
def scene():
    from octovox_jax.scenes import build_bank

    host = jax.tree.map(np.asarray, build_bank("island-large", 2, seed=5))
    return host, jax.tree.map(jnp.asarray, host), build_ray_accel(host)


def _poses(bank, num, seed):
    """Random free poses 4-16 m (horizontal) from a random object's centre, 1.5-6 m up."""
    rng = np.random.default_rng(seed)
    occ, cls = bank.occ, bank.obj_class
    size = np.array(bank.info.size)
    out = []
    while len(out) < num:
        lay = int(rng.integers(bank.info.num_layouts))
        k = rng.choice(np.flatnonzero(cls[lay] >= 0))
        centre = bank.vox_pos[lay, k][bank.vox_valid[lay, k]].mean(0)
        ang, r = rng.uniform(-np.pi, np.pi), rng.uniform(4.0, 16.0)
        p = np.array(
            [centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang), rng.uniform(1.5, 6.0)]
        )
        c = np.floor(p / bank.info.pitch).astype(int)
        if np.any(c < 1) or np.any(c >= size / bank.info.pitch - 1):
            continue
        if occ[lay, c[0] - 1 : c[0] + 2, c[1] - 1 : c[1] + 2, c[2] - 1 : c[2] + 2].any():
            continue
        out.append((lay, p.astype(np.float32), np.float32(rng.uniform(-np.pi, np.pi))))
    lay, pos, yaw = zip(*out, strict=True)
    return np.array(lay, np.int32), np.stack(pos), np.array(yaw)


def _fine_dirs(cfg, cells, yaw):
    """World directions of SUB x SUB rays spread evenly over each listed cell, [C * SUB^2, 3]."""
    lat_c, lon_c = cfg.cell_angles()
    off = cfg.cell_arc * ((np.arange(SUB) + 0.5) / SUB - 0.5)
    lat = lat_c[cells // cfg.n_lon][:, None, None] + off[None, :, None] + 0 * off[None, None, :]
    lon = lon_c[cells % cfg.n_lon][:, None, None] + off[None, None, :] + 0 * lat
    lat, lon = np.deg2rad(lat).reshape(-1), np.deg2rad(lon).reshape(-1)
    bx, by, bz = np.cos(lat) * np.cos(lon), -np.cos(lat) * np.sin(lon), np.sin(lat)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * bx - s * by, s * bx + c * by, bz], -1)


def _oracle(bank, tris, labels, voxs, lay, pos, yaw, cfg, radius):
    """Per object slot: {slot: (fine rays whose first hit is it, nearest voxel m, voxels hit)}.

    Only objects with a voxel within ``radius`` count. Per object, only the cells whose centre
    lies within the object's angular radius plus a cell diagonal are cast (no other cell can see
    it), against only the triangles inside that cone (no other triangle can be a first hit of
    those rays before the object): trimesh's ray caster is slow on long rays through big meshes.
    """
    body = cfg.body_dirs().astype(np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    centres = np.stack(
        [c * body[:, 0] - s * body[:, 1], s * body[:, 0] + c * body[:, 1], body[:, 2]], -1
    )
    # The ground is met analytically: its two scene-sized triangles would stretch trimesh's
    # candidate boxes over the whole scene.
    flat = np.all(np.abs(tris[:, :, 2]) < 1e-9, axis=1) & (np.ptp(tris[:, :, 0], axis=1) > 2)
    tris, labels, voxs = tris[~flat], labels[~flat], voxs[~flat]
    tri_mid = tris.mean(1) - pos
    tri_dist = np.linalg.norm(tri_mid, axis=1)
    tri_size = np.linalg.norm(tris - tris.mean(1, keepdims=True), axis=2).max(1)
    out = {}
    for k in np.flatnonzero(bank.obj_class[lay] >= 0):
        pts = bank.vox_pos[lay, k][bank.vox_valid[lay, k]].astype(np.float64)
        dist = np.linalg.norm(pts - pos, axis=1)
        if dist.min() > radius:
            continue
        mid = pts.mean(0)
        reach = np.linalg.norm(pts - mid, axis=1).max() + float(bank.asset_pitch.max())
        to_mid = np.linalg.norm(mid - pos)
        axis = (mid - pos) / to_mid
        half = np.pi if to_mid <= reach else np.arcsin(reach / to_mid)
        cone = half + np.deg2rad(cfg.cell_arc) * 0.75
        cells = np.flatnonzero(np.arccos(np.clip(centres @ axis, -1, 1)) <= cone)
        # Triangles that can meet the cone before the object's far side.
        t_ang = np.arccos(np.clip(tri_mid @ axis / np.maximum(tri_dist, 1e-9), -1, 1))
        t_half = np.arcsin(np.clip(tri_size / np.maximum(tri_dist, 1e-9), 0, 1))
        t_half = np.where(tri_dist <= tri_size, np.pi, t_half)
        keep = (t_ang - t_half <= cone) & (tri_dist - tri_size <= min(radius, to_mid + reach))
        mesh = trimesh.Trimesh(
            vertices=tris[keep].reshape(-1, 3),
            faces=np.arange(keep.sum() * 3).reshape(-1, 3),
            process=False,
        )
        dirs = _fine_dirs(cfg, cells, yaw)
        tri, ray, loc = RayMeshIntersector(mesh).intersects_id(
            np.repeat(pos[None], len(dirs), 0), dirs, multiple_hits=False, return_locations=True
        )
        t_hit = np.linalg.norm(loc - pos, axis=1)
        with np.errstate(divide="ignore"):
            t_ground = np.where(dirs[ray, 2] < 0, -pos[2] / dirs[ray, 2], np.inf)
        first = (t_hit <= radius) & (t_hit < t_ground)
        mine = labels[keep][tri[first]] == k
        out[int(k)] = (int(mine.sum()), float(dist.min()), set(voxs[keep][tri[first]][mine]))
    return out


_JIT = {}


def _read(bank, accel, cfg, lay, pos, yaw, scanned=None):
    n = len(lay)
    k, v = bank.vox_valid.shape[1:]
    scanned = np.zeros((n, k, v), bool) if scanned is None else scanned
    if cfg not in _JIT:  # one compile per config and batch size
        _JIT[cfg] = jax.jit(jax.vmap(lambda *a: grid_sensor(bank, accel, *a, cfg)))
    return _JIT[cfg](lay, pos, yaw, jnp.asarray(scanned), jnp.ones((n, k), bool))


@pytest.fixture(scope="module")
def views(scene):
    """Random poses and the oracle's view of every object 4-16 m away: (poses, rows)."""
    host = scene[0]
    lay, pos, yaw = _poses(host, 36, seed=11)
    rows, full = [], {}  # rows: (env, slot, class, band, fine rays, voxels hit)
    for e in range(len(lay)):
        la = int(lay[e])
        if la not in full:
            inter, _, objs, voxs = trimesh_scene(host, la, np.ones(host.obj_class.shape[1], bool))
            full[la] = (inter.mesh.triangles.copy(), objs, voxs)
        seen = _oracle(
            host,
            *full[la],
            la,
            pos[e].astype(np.float64),
            float(yaw[e]),
            PROJ,
            float(host.info.sensor_radius),
        )
        for k, (n_fine, d, hit) in seen.items():
            band = next((i for i, (lo, hi) in enumerate(BANDS) if lo <= d < hi), None)
            if band is not None:
                rows.append((e, k, int(host.obj_class[la, k]), band, n_fine, hit))
    return (lay, pos, yaw), rows


def test_projected_grid_registers_what_a_fine_oracle_sees(scene, views):
    host, bank, accel = scene
    (lay, pos, yaw), rows = views
    obj_p = np.asarray(_read(bank, accel, PROJ, lay, pos, yaw).obj)
    obj_c = np.asarray(_read(bank, accel, CENTRE, lay, pos, yaw).obj)
    env, slot, cls, band, n_fine = (np.array([r[i] for r in rows]) for i in range(5))
    proj = (obj_p[env] == slot[:, None, None]).any((1, 2))
    centre = (obj_c[env] == slot[:, None, None]).any((1, 2))
    oracle = n_fine > 0
    print(f"\n{len(rows)} object-pose pairs, oracle sees {oracle.sum()}")
    for b, (lo, hi) in enumerate(BANDS):
        for c in np.unique(cls[band == b]):
            m = (band == b) & (cls == c)
            print(
                f"  {lo:4.0f}-{hi:2.0f} m class {c:2d}: n={m.sum():3d} oracle "
                f"{oracle[m].mean():.2f} projected {proj[m].mean():.2f} "
                f"centre {centre[m].mean():.2f}"
            )
    agree_p, agree_c = np.mean(proj == oracle), np.mean(centre == oracle)
    print(
        f"agreement projected {agree_p:.3f} centre {agree_c:.3f}; missed (oracle >= 3 rays): "
        f"projected {np.sum(~proj & (n_fine >= 3))} centre {np.sum(~centre & (n_fine >= 3))}"
    )
    assert len(rows) >= 60 and oracle.sum() >= 30
    assert agree_p >= 0.95
    assert not np.any(~proj & (n_fine >= 3)), [
        rows[i][:5] for i in np.flatnonzero(~proj & (n_fine >= 3))
    ]
    # The centre rays alone miss a measurable share of what the oracle sees: the test can fail.
    assert np.mean(~centre[oracle]) >= 0.1


def test_last_unscanned_voxels_show_in_the_voxel_channel(scene, views):
    """A nearly finished object: all voxels scanned but 3 the oracle sees (the channel must
    light) or 3 it does not see (it should stay dark); every other object fully scanned."""
    host, bank, accel = scene
    (lay, pos, yaw), rows = views
    rng = np.random.default_rng(0)
    k_all, v_all = host.vox_valid.shape[1:]
    cases, want = [], []
    for e, k, _, _, n_fine, hit in rows:
        valid = np.flatnonzero(host.vox_valid[lay[e], k])
        hidden = np.setdiff1d(valid, list(hit))
        for keep, visible in ((sorted(hit), True), (hidden, False)):
            if len(keep) >= 3 and (not visible or n_fine >= 3):
                scanned = np.ones((k_all, v_all), bool)
                scanned[k, rng.choice(keep, 3, replace=False)] = False
                cases.append((e, scanned))
                want.append(visible)
    want = np.array(want)
    # At most 40 cases of each kind: one batch shape, so each config compiles once.
    pick = np.concatenate([np.flatnonzero(want)[:40], np.flatnonzero(~want)[:40]])
    env = np.array([cases[i][0] for i in pick])
    scanned = np.stack([cases[i][1] for i in pick])
    want = want[pick]
    lit = {}
    for name, cfg in (("projected", PROJ), ("centre", CENTRE)):
        grid = np.asarray(_read(bank, accel, cfg, lay[env], pos[env], yaw[env], scanned).grid)
        lit[name] = grid[..., 2].any((1, 2))
    print(
        f"\n{want.sum()} visible, {(~want).sum()} hidden cases; voxel channel lit: projected "
        f"{lit['projected'][want].mean():.2f} / {lit['projected'][~want].mean():.2f}, centre "
        f"{lit['centre'][want].mean():.2f} / {lit['centre'][~want].mean():.2f}"
    )
    assert want.sum() >= 30 and (~want).sum() >= 30
    assert lit["projected"][want].mean() >= 0.9
    # "Hidden" means no 0.75-degree oracle ray met them, which is weak evidence for voxels of a
    # few centimetres at 8-16 m (smaller than the oracle's ray spacing), so this bound is loose.
    assert lit["projected"][~want].mean() <= lit["projected"][want].mean() - 0.2
    assert lit["centre"][want].mean() <= lit["projected"][want].mean() - 0.5
    # All voxels scanned: the voxel channel stays dark everywhere.
    done = np.ones_like(scanned)
    grid = np.asarray(_read(bank, accel, PROJ, lay[env], pos[env], yaw[env], done).grid)
    assert not grid[..., 2].any()
