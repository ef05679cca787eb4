"""Independent references for the sensor tests: trimesh's exact ray caster and brute-force NumPy.

The trimesh scene is built from the same data the JAX sensors read, but as triangles: the exposed
faces of every static (code 1/2) cell, the ground plane, and the exposed faces of every active
object's voxel cubes (rotated into the world). Each triangle carries its material, object slot and
voxel index, so a trimesh first hit gives the expected code/obj/vox of a ray.
"""

from __future__ import annotations

import numpy as np
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from octovox_jax.scenes.bank import BOUNDARY, OBJECT0, OBSTACLE, SceneBank

# Unit-cube face quads per (axis, side): four corners in cell units, counter-clockwise seen from
# outside.
_QUADS = {
    (0, 0): [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)],
    (0, 1): [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)],
    (1, 0): [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)],
    (1, 1): [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)],
    (2, 0): [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)],
    (2, 1): [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)],
}


def exposed_faces(mask: np.ndarray, open_border: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Quads of the faces between a true cell and a false neighbour.

    Args:
        mask: bool[X, Y, Z].
        open_border: whether faces toward outside the grid count (true for an object's voxel grid;
            false for the world grid, whose outside no ray reaches).

    Returns:
        (quads float64[F, 4, 3] corners in cell units, cells int64[F, 3] the owning cell).
    """
    quads, cells = [], []
    shape = np.array(mask.shape)
    for (axis, side), corners in _QUADS.items():
        c = np.argwhere(mask)
        n = c.copy()
        n[:, axis] += 1 if side else -1
        inside = np.all((n >= 0) & (n < shape), axis=1)
        keep = np.ones(len(c), bool) if open_border else inside
        keep[inside] &= ~mask[tuple(n[inside].T)]
        c = c[keep]
        quads.append(c[:, None, :] + np.asarray(corners, np.float64)[None])
        cells.append(c)
    return np.concatenate(quads), np.concatenate(cells)


def _triangles(quads: np.ndarray) -> np.ndarray:
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def _add(tris, codes, objs, voxs, t, c, o, v):
    tris.append(t)
    codes.append(c)
    objs.append(o)
    voxs.append(v)


def trimesh_scene(
    bank: SceneBank, layout: int, active: np.ndarray, floor_code: int = BOUNDARY, near=None
):
    """The layout as one triangle mesh plus per-triangle labels.

    Args:
        bank, layout, active: the scene.
        floor_code: the ground plane's material.
        near: optional (origin, radius): keep only triangles within radius of origin (faster
            casting; rays no longer than radius see the same first hits).

    Returns:
        (intersector, code int[T], obj int[T], vox int[T]).
    """
    info = bank.info
    occ = np.asarray(bank.occ[layout])
    tris, codes, objs, voxs = [], [], [], []

    static = (occ == BOUNDARY) | (occ == OBSTACLE)
    quads, cells = exposed_faces(static)
    t = _triangles(quads) * info.pitch
    c = np.tile(occ[tuple(cells.T)], 2)
    _add(tris, codes, objs, voxs, t, c, -np.ones(len(t), int), -np.ones(len(t), int))

    sx, sy, _ = info.size
    ground = np.array([[[0, 0, 0], [sx, 0, 0], [sx, sy, 0]], [[0, 0, 0], [sx, sy, 0], [0, sy, 0]]])
    _add(
        tris, codes, objs, voxs, ground, np.full(2, floor_code), -np.ones(2, int), -np.ones(2, int)
    )

    for k in range(bank.obj_class.shape[1]):
        if not active[k] or bank.obj_class[layout, k] < 0:
            continue
        a = int(bank.obj_asset[layout, k])
        grid = np.asarray(bank.asset_grid[a])
        quads, cells = exposed_faces(grid >= 0, open_border=True)
        local = np.asarray(bank.asset_origin[a]) + quads * float(bank.asset_pitch[a])
        yaw = float(bank.obj_yaw[layout, k])
        cs, sn = np.cos(yaw), np.sin(yaw)
        world = np.stack(
            [
                cs * local[..., 0] - sn * local[..., 1],
                sn * local[..., 0] + cs * local[..., 1],
                local[..., 2],
            ],
            -1,
        ) + np.asarray(bank.obj_pos[layout, k])
        t = _triangles(world)
        v = np.tile(grid[tuple(cells.T)], 2)
        _add(tris, codes, objs, voxs, t, np.full(len(t), OBJECT0 + k), np.full(len(t), k), v)

    tris, codes = np.concatenate(tris), np.concatenate(codes)
    objs, voxs = np.concatenate(objs), np.concatenate(voxs)
    if near is not None:
        origin, radius = np.asarray(near[0], np.float64), float(near[1])
        # Distance from origin to each triangle's bounding box (a lower bound on the true one).
        gap = np.maximum(np.maximum(tris.min(1) - origin, origin - tris.max(1)), 0)
        keep = np.linalg.norm(gap, axis=1) <= radius
        tris, codes, objs, voxs = tris[keep], codes[keep], objs[keep], voxs[keep]
    mesh = trimesh.Trimesh(
        vertices=tris.reshape(-1, 3), faces=np.arange(len(tris) * 3).reshape(-1, 3), process=False
    )
    return RayMeshIntersector(mesh), codes, objs, voxs


def trimesh_cast(scene, origin: np.ndarray, dirs: np.ndarray, max_dist: float):
    """First hits by trimesh; rays with no hit within max_dist get code 0, dist max_dist.

    Returns:
        (dist float64[R], code int[R], obj int[R], vox int[R]).
    """
    inter, codes, objs, voxs = scene
    n = len(dirs)
    tri, ray, loc = inter.intersects_id(
        np.repeat(origin[None].astype(np.float64), n, 0),
        dirs.astype(np.float64),
        multiple_hits=False,
        return_locations=True,
    )
    dist = np.full(n, np.inf)
    dist[ray] = np.linalg.norm(loc - origin[None], axis=1)
    code = np.zeros(n, int)
    obj = -np.ones(n, int)
    vox = -np.ones(n, int)
    code[ray], obj[ray], vox[ray] = codes[tri], objs[tri], voxs[tri]
    far = dist > max_dist
    dist[far], code[far], obj[far], vox[far] = max_dist, 0, -1, -1
    return dist, code, obj, vox


def _slab_np(o, d, lo, hi):
    """Entry/exit distances of rays o + t d (arrays [..., 3]) through boxes [lo, hi) ([..., 3])."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(d == 0, 1e-300, d)
        t0, t1 = (lo - o) * inv, (hi - o) * inv
    return np.max(np.minimum(t0, t1), -1), np.min(np.maximum(t0, t1), -1)


def first_hits_bruteforce(bank: SceneBank, layout: int, origin, dirs, length, active):
    """Brute-force first hit of segments against every static cell box, the ground and every
    active object's voxel cubes (slab tests, float64).

    Returns:
        (t float64[M] (inf: none), obj int[M] (-1: static or none), vox int[M]).
    """
    info = bank.info
    origin = np.asarray(origin, np.float64)
    dirs = np.asarray(dirs, np.float64)
    m = len(dirs)
    occ = np.asarray(bank.occ[layout])
    cells = np.argwhere((occ == BOUNDARY) | (occ == OBSTACLE)).astype(np.float64)
    # Only cells near the segments matter (all segments start at origin).
    reach = float(np.max(length)) + 2 * info.pitch
    near = np.all(np.abs((cells + 0.5) * info.pitch - origin) <= reach, axis=1)
    cells = cells[near] * info.pitch
    t_in, t_out = _slab_np(origin[None, None], dirs[:, None], cells[None], cells[None] + info.pitch)
    ok = (t_in <= t_out) & (t_out >= 0)
    best = np.where(ok, np.maximum(t_in, 0), np.inf).min(1) if len(cells) else np.full(m, np.inf)
    with np.errstate(divide="ignore"):
        ground = np.where(dirs[:, 2] < 0, -origin[2] / dirs[:, 2], np.inf)
    best = np.minimum(best, ground)
    obj = -np.ones(m, int)
    vox = -np.ones(m, int)
    for k in range(bank.obj_class.shape[1]):
        if not active[k] or bank.obj_class[layout, k] < 0:
            continue
        a = int(bank.obj_asset[layout, k])
        grid = np.asarray(bank.asset_grid[a])
        vc = np.argwhere(grid >= 0).astype(np.float64)
        ids = grid[tuple(vc.astype(int).T)]
        yaw = float(bank.obj_yaw[layout, k])
        c, s = np.cos(yaw), np.sin(yaw)
        pitch = float(bank.asset_pitch[a])
        rel = origin - np.asarray(bank.obj_pos[layout, k], np.float64)
        o_l = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]])
        o_g = (o_l - np.asarray(bank.asset_origin[a], np.float64)) / pitch
        d_g = (
            np.stack(
                [c * dirs[:, 0] + s * dirs[:, 1], -s * dirs[:, 0] + c * dirs[:, 1], dirs[:, 2]], -1
            )
            / pitch
        )
        t_in, t_out = _slab_np(o_g[None, None], d_g[:, None], vc[None], vc[None] + 1.0)
        ok = (t_in <= t_out) & (t_out >= 0)
        t_k = np.where(ok, np.maximum(t_in, 0), np.inf)
        j = np.argmin(t_k, 1)
        tk = t_k[np.arange(m), j]
        closer = tk < best
        best = np.where(closer, tk, best)
        obj = np.where(closer, k, obj)
        vox = np.where(closer, ids[j], vox)
    best = np.where(best <= length, best, np.inf)
    obj = np.where(np.isfinite(best), obj, -1)
    vox = np.where(np.isfinite(best), vox, -1)
    return best, obj, vox


def scan_reference(bank: SceneBank, layout: int, pos, yaw: float, scanned, active, cfg):
    """The voxels a scanner with success probability 1 scans, by brute force.

    Same volume and visibility rule as ``octovox_jax.sensors.scanner`` (module docstring), with
    the first hits from ``first_hits_bruteforce`` instead of the accelerated march.

    Returns:
        bool[K, V] newly visible (scanned) voxels.
    """
    pos = np.asarray(pos, np.float64)
    vox = np.asarray(bank.vox_pos[layout], np.float64)
    live = np.asarray(active) & (np.asarray(bank.obj_class[layout]) >= 0)
    want = np.asarray(bank.vox_valid[layout]) & live[:, None] & ~np.asarray(scanned)
    rel = vox - pos
    if cfg.variant == "sphere":
        centre = cfg.ahead * np.array([np.cos(yaw), np.sin(yaw), 0.0])
        inside = np.sum((rel - centre) ** 2, -1) <= (cfg.diameter / 2) ** 2
    else:
        horiz = np.hypot(rel[..., 0], rel[..., 1])
        inside = (np.sum(rel**2, -1) <= cfg.big_range**2) & (
            np.abs(rel[..., 2]) <= np.tan(np.deg2rad(cfg.big_half_lat)) * horiz
        )
    want &= inside
    out = np.zeros_like(want)
    ks, vs = np.nonzero(want)
    if len(ks) == 0:
        return out
    target = vox[ks, vs]
    ray = target - pos
    dist = np.linalg.norm(ray, axis=1)
    pitch = np.asarray(bank.asset_pitch)[np.asarray(bank.obj_asset[layout])[ks]]
    t, obj, _ = first_hits_bruteforce(bank, layout, pos, ray / dist[:, None], dist + pitch, active)
    point = pos + np.where(np.isfinite(t), t, 0)[:, None] * ray / dist[:, None]
    seen = (obj == ks) & (np.linalg.norm(point - target, axis=1) <= cfg.los_tolerance * pitch)
    out[ks[seen], vs[seen]] = True
    return out
