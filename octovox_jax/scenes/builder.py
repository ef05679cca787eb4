"""Sampling and rasterizing L randomized layouts of a scene into a ``SceneBank`` (host-only NumPy).

Per layout: the drone spawn, then the obstacles (rejection-sampled, vectorized over layouts), their
rasterization and the boundary walls, then the objects slot by slot (and the respawn reserves under
the same rules). Rasterization is an exact separating-axis test of each yawed asset voxel against
the world cells, for all layouts at once. docs/scenes.md gives the order and the placement rules.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import zlib
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from octovox_jax.scenes import assets, voxelize
from octovox_jax.scenes.bank import BOUNDARY, OBJECT0, OBSTACLE, SceneBank, SceneInfo
from octovox_jax.scenes.descriptor import SceneDescriptor, load_scene, with_respawn

# Bump when the bank's content for the same inputs changes, so old cache files are not reused.
BANK_FORMAT_VERSION = 5
# Rejection-sampling rounds per instance before giving up on a crowded scene.
MAX_TRIES = 400
# Shell voxel counts are padded up to a multiple of this (SceneInfo.max_voxels).
VOXEL_PAD = 64


@dataclasses.dataclass(frozen=True, eq=False)
class _Asset:
    """An asset's solid voxels as vertical runs (local frame, scale 1), ready to rasterize.

    A run is a maximal stack of solid voxels in one column of the asset grid: a box with a square
    xy cross-section of half-edge ``half`` spanning [z0, z1].
    """

    xy: np.ndarray  # float64[R, 2] column centre of each run
    z0: np.ndarray  # float64[R] bottom of each run
    z1: np.ndarray  # float64[R] top of each run
    columns: np.ndarray  # float64[M, 2] distinct column centres (the footprint)
    half: float  # half the voxel edge
    radius: float  # max xy distance of any solid point from the local origin


def _prepare(vox: voxelize.AssetVoxels) -> _Asset:
    solid = vox.solid
    pad = np.zeros(solid.shape[:2] + (1,), bool)
    edge = np.diff(np.concatenate([pad, solid, pad], axis=2).astype(np.int8), axis=2)
    a0, b0, start = np.nonzero(edge == 1)  # runs cover [start, end) along z, in C order
    _, _, end = np.nonzero(edge == -1)
    xy = vox.origin[:2] + (np.stack([a0, b0], -1) + 0.5) * vox.pitch
    cols = vox.origin[:2] + (np.argwhere(solid.any(axis=2)) + 0.5) * vox.pitch
    radius = float(np.linalg.norm(cols, axis=1).max() + vox.pitch / math.sqrt(2.0))
    return _Asset(
        xy=xy,
        z0=vox.origin[2] + start * vox.pitch,
        z1=vox.origin[2] + end * vox.pitch,
        columns=cols,
        half=vox.pitch / 2,
        radius=radius,
    )


def _rotate_xy(pts: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Rotate local points about +z by per-layout yaws: pts [P, D>=2], yaw [N] -> [N, P, D]."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    out = np.broadcast_to(pts, (len(yaw),) + pts.shape).copy()
    out[..., 0] = c * pts[None, :, 0] - s * pts[None, :, 1]
    out[..., 1] = s * pts[None, :, 0] + c * pts[None, :, 1]
    return out


def _raster_xy(
    xy: np.ndarray, half: float, yaw: np.ndarray, pos: np.ndarray, scale: np.ndarray, pitch: float
) -> tuple[np.ndarray, np.ndarray]:
    """World columns overlapped by yawed, scaled squares.

    A square of half-edge ``scale * half`` centred at ``pos + Rz(yaw) (scale * xy)`` overlaps a cell
    when no separating axis exists among the world x, y axes and the square's two yawed axes.
    Touching without overlap does not count.

    Args:
        xy: float[C, 2] local square centres.
        half: local half-edge.
        yaw: float[N] yaw per instance.
        pos: float[N, 2] position of each instance's local origin.
        scale: float[N] uniform scale per instance.
        pitch: world cell edge.

    Returns:
        (idx int64[N, C, W, 2], hit bool[N, C, W]): the candidate cells of each square's bounding
        box (possibly outside the grid) and which of them it overlaps.
    """
    c, s = np.cos(yaw)[:, None, None], np.sin(yaw)[:, None, None]
    hs = (scale * half)[:, None, None]  # [N, 1, 1]
    wc = _rotate_xy(xy, yaw) * scale[:, None, None] + pos[:, None, :]  # [N, C, 2]
    ext = hs * (np.abs(c) + np.abs(s))  # half-extent of a yawed square's bounding box
    tol = 1e-9 * pitch
    w = int(math.ceil(2 * float(ext.max()) / pitch - 1e-9)) + 1
    off = np.stack(np.meshgrid(np.arange(w), np.arange(w), indexing="ij"), -1).reshape(-1, 2)
    lo = np.floor((wc - ext) / pitch).astype(np.int64)
    idx = lo[:, :, None, :] + off  # [N, C, W, 2]
    d = (idx + 0.5) * pitch - wc[:, :, None, :]  # cell centre relative to the square centre
    hit = np.all(np.abs(d) < pitch / 2 + ext[..., None] - tol, axis=-1)
    r_cell = pitch / 2 * (np.abs(c) + np.abs(s))  # a cell's radius along a yawed axis
    du = d[..., 0] * c + d[..., 1] * s
    dv = -d[..., 0] * s + d[..., 1] * c
    hit &= (np.abs(du) < hs + r_cell - tol) & (np.abs(dv) < hs + r_cell - tol)
    return idx, hit


def _raster(
    prep: _Asset,
    yaw: np.ndarray,
    pos: np.ndarray,
    scale: np.ndarray,
    pitch: float,
    grid: tuple[int, int, int],
) -> tuple[np.ndarray, np.ndarray]:
    """World cells overlapped by an asset's solid runs, for N instances.

    The xy test is ``_raster_xy``; z is never rotated, so a run [z0, z1] overlaps the cells whose z
    interval it crosses, and a cell is overlapped when both hold.

    Args:
        prep: the asset's runs.
        yaw: float[N]; pos: float[N, 3] world position of the local origin; scale: float[N].
        pitch: world cell edge.
        grid: world grid shape; cells outside it are dropped.

    Returns:
        (rows int64[H], cells int64[H, 3]): instance index and world cell of every overlap.
    """
    idx, hit = _raster_xy(prep.xy, prep.half, yaw, pos[:, :2], scale, pitch)
    tol = 1e-9 * pitch
    zlo = pos[:, 2:] + scale[:, None] * prep.z0  # [N, R]
    zhi = pos[:, 2:] + scale[:, None] * prep.z1
    w_z = int(math.ceil(float((zhi - zlo).max()) / pitch - 1e-9)) + 1
    iz = np.floor(zlo / pitch).astype(np.int64)[..., None] + np.arange(w_z)  # [N, R, Wz]
    hit_z = (iz * pitch < zhi[..., None] - tol) & ((iz + 1) * pitch > zlo[..., None] + tol)
    hit_z &= (iz >= 0) & (iz < grid[2])
    hit &= np.all((idx >= 0) & (idx < np.asarray(grid[:2])), axis=-1)
    n_i, r_i, w_i, z_i = np.nonzero(hit[..., None] & hit_z[:, :, None, :])
    cells = np.concatenate([idx[n_i, r_i, w_i], iz[n_i, r_i, z_i][:, None]], axis=1)
    return n_i, cells


def _paint_walls(occ: np.ndarray) -> None:
    """Boundary walls: the outer ring of cells in x and y, over the whole height (every layout)."""
    occ[:, [0, -1], :, :] = BOUNDARY
    occ[:, :, [0, -1], :] = BOUNDARY


def _dilate_xy(mask: np.ndarray, cells: int) -> np.ndarray:
    """Grow a bool[L, NX, NY] mask by ``cells`` in x and y (a square neighbourhood), per layout."""
    out = mask.copy()
    for axis in (1, 2):
        src = out.copy()
        n = src.shape[axis]
        for d in range(1, min(cells, n - 1) + 1):
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[axis], hi[axis] = slice(0, n - d), slice(d, n)
            out[tuple(lo)] |= src[tuple(hi)]
            out[tuple(hi)] |= src[tuple(lo)]
    return out


def _check_rules(desc: SceneDescriptor) -> None:
    """Spawn rules that make a free capsule guaranteed by construction."""
    sp = desc.spawn
    if sp.clearance <= sp.capsule_radius:
        raise ValueError(
            f"scene {desc.name}: spawn.clearance {sp.clearance} m must exceed the capsule "
            f"radius {sp.capsule_radius} m"
        )
    (x0, y0), (x1, y1) = sp.region
    (ix0, iy0), (ix1, iy1) = desc.interior
    r = sp.capsule_radius
    if x0 - r < ix0 or y0 - r < iy0 or x1 + r > ix1 or y1 + r > iy1:
        raise ValueError(
            f"scene {desc.name}: spawn.region {sp.region} must keep the capsule "
            f"inside the walls (interior {desc.interior})"
        )
    if (
        sp.height[0] - sp.capsule_height / 2 < 0
        or sp.height[1] + sp.capsule_height / 2 > desc.size[2]
    ):
        raise ValueError(
            f"scene {desc.name}: spawn.height {sp.height} puts the capsule outside "
            f"0 <= z <= {desc.size[2]}"
        )


def _place_obstacles(
    desc: SceneDescriptor, rng: np.random.Generator, spawn_xy: np.ndarray, prepared: list[_Asset]
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Positions of every obstacle instance in every layout.

    Returns:
        One entry per instance: (group index, xy float[L, 2], yaw float[L], scale float[L]).
    """
    n_layouts = len(spawn_xy)
    # A cell an obstacle overlaps reaches at most a cell diagonal beyond its footprint circle.
    spawn_keep = desc.spawn.clearance + math.sqrt(2.0) * desc.pitch
    placed_xy, placed_r, out = [], [], []
    for gi, g in enumerate(desc.obstacles):
        (x0, y0), (x1, y1) = g.region or desc.interior
        base_r = prepared[gi].radius
        for inst in range(g.count):
            xy = np.zeros((n_layouts, 2))
            scale = np.zeros(n_layouts)
            pending = np.arange(n_layouts)
            for _ in range(MAX_TRIES):
                n = len(pending)
                s = rng.uniform(g.scale[0], g.scale[1], n)
                r = s * base_r
                if np.any(x1 - x0 < 2 * r) or np.any(y1 - y0 < 2 * r):
                    raise ValueError(f"scene {desc.name}: region of {g.asset} is smaller than it")
                cand = np.stack([rng.uniform(x0 + r, x1 - r), rng.uniform(y0 + r, y1 - r)], -1)
                ok = np.linalg.norm(cand - spawn_xy[pending], axis=1) >= spawn_keep + r
                for pxy, pr in zip(placed_xy, placed_r, strict=True):
                    dist = np.linalg.norm(cand - pxy[pending], axis=1)
                    ok &= dist >= r + pr[pending] + desc.obstacle_gap
                xy[pending[ok]], scale[pending[ok]] = cand[ok], s[ok]
                pending = pending[~ok]
                if len(pending) == 0:
                    break
            else:
                raise ValueError(
                    f"scene {desc.name}: could not place {g.asset} #{inst} in {len(pending)} "
                    f"layouts after {MAX_TRIES} tries; lower its count or scale, or obstacle_gap"
                )
            placed_xy.append(xy)
            placed_r.append(scale * base_r)
            out.append((gi, xy, rng.uniform(-np.pi, np.pi, n_layouts), scale))
    return out


def _paint(occ: np.ndarray, rows: np.ndarray, overlap: tuple[np.ndarray, np.ndarray], code: int):
    """Write ``code`` into the cells of ``_raster``'s overlaps; ``rows`` maps instance -> layout."""
    n_i, cells = overlap
    occ[rows[n_i], cells[:, 0], cells[:, 1], cells[:, 2]] = code


def _box_distance(cells: np.ndarray, point: np.ndarray, pitch: float) -> np.ndarray:
    """xy distance from a point [N, 2] to cell boxes (cells int[N, Q, 2]) -> float[N, Q]."""
    lo = cells * pitch
    d = np.clip(point[:, None, :], lo, lo + pitch) - point[:, None, :]
    return np.linalg.norm(d, axis=-1)


def _capsule_cells(
    spawn: np.ndarray, radius: float, height: float, pitch: float, grid: tuple[int, int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Cells whose box is within ``radius`` of a vertical capsule's axis segment.

    Args:
        spawn: float[L, 3] capsule centres.

    Returns:
        (idx int[L, C, 3], hit bool[L, C]): a fixed window of candidate cells and the mask of those
        the capsule overlaps.
    """
    half = max(height / 2 - radius, 0.0)  # half-length of the axis segment
    lo = np.floor((spawn - [radius, radius, half + radius]) / pitch).astype(np.int64)
    w = int(math.ceil(2 * radius / pitch)) + 1
    wz = int(math.ceil((2 * half + 2 * radius) / pitch)) + 1
    off = np.stack(np.meshgrid(np.arange(w), np.arange(w), np.arange(wz), indexing="ij"), -1)
    idx = lo[:, None, :] + off.reshape(1, -1, 3)
    box_lo, box_hi = idx * pitch, (idx + 1) * pitch
    # Distance from each box to the segment {(sx, sy, z): |z - sz| <= half}.
    c = spawn[:, None, :]
    dxy = np.clip(c[..., :2], box_lo[..., :2], box_hi[..., :2]) - c[..., :2]
    seg_lo, seg_hi = c[..., 2] - half, c[..., 2] + half
    dz = np.maximum(0.0, np.maximum(box_lo[..., 2] - seg_hi, seg_lo - box_hi[..., 2]))
    hit = (dxy**2).sum(-1) + dz**2 <= radius**2
    inside = np.all((idx >= 0) & (idx < np.asarray(grid)), axis=-1)
    return np.clip(idx, 0, np.asarray(grid) - 1), hit & inside


def _sample_spawn(
    desc: SceneDescriptor, rng: np.random.Generator, n_layouts: int
) -> tuple[np.ndarray, np.ndarray]:
    """Drone spawn of every layout: capsule centre uniform in the spawn region and height range.

    Returns:
        (spawn float64[L, 3] capsule centres, spawn_yaw float64[L] yaws uniform in [-pi, pi)).
    """
    sp = desc.spawn
    (sx0, sy0), (sx1, sy1) = sp.region
    spawn = np.stack(
        [
            rng.uniform(sx0, sx1, n_layouts),
            rng.uniform(sy0, sy1, n_layouts),
            rng.uniform(sp.height[0], sp.height[1], n_layouts),
        ],
        -1,
    )
    return spawn, rng.uniform(-np.pi, np.pi, n_layouts)


def _obstacle_occupancy(
    desc: SceneDescriptor,
    rng: np.random.Generator,
    spawn: np.ndarray,
    manifest: dict[str, assets.AssetInfo],
    mesh_dir: Path | None,
) -> np.ndarray:
    """Occupancy of every layout with its obstacles (code 2) and the boundary walls (code 1).

    Args:
        spawn: float[L, 3] drone spawn positions (obstacles keep clear of them).

    Returns:
        uint8[L, NX, NY, NZ] material codes.
    """
    n_layouts, pitch, grid = len(spawn), desc.pitch, desc.grid_shape
    prepared = []
    for g in desc.obstacles:
        # Obstacles only fill cells, so their voxels follow the world pitch (half a world cell at
        # the largest scale), not the 16-cell object default.
        longest = max(manifest[g.asset].size)
        res = int(np.clip(math.ceil(longest * g.scale[1] / (pitch / 2)), 4, 32))
        vox = voxelize.voxelize_asset(g.asset, voxelize.VoxelSettings(resolution=res), mesh_dir)
        prepared.append(_prepare(vox))
    occ = np.zeros((n_layouts,) + grid, np.uint8)
    all_layouts = np.arange(n_layouts)
    for gi, xy, yaw, scale in _place_obstacles(desc, rng, spawn[:, :2], prepared):
        pos = np.concatenate([xy, np.zeros((n_layouts, 1))], axis=1)
        _paint(occ, all_layouts, _raster(prepared[gi], yaw, pos, scale, pitch, grid), OBSTACLE)
    _paint_walls(occ)
    return occ


def _object_voxels(
    desc: SceneDescriptor, voxel_resolution: int, mesh_dir: Path | None
) -> list[voxelize.AssetVoxels]:
    """The voxels of each object asset of the scene, in ``objects.assets`` order."""
    settings = voxelize.VoxelSettings(resolution=voxel_resolution)
    obj_vox = [voxelize.voxelize_asset(a, settings, mesh_dir) for a in desc.objects.assets]
    n_vox = [int(v.shell.sum()) for v in obj_vox]
    if any(n == 0 for n in n_vox):
        raise ValueError(f"scene {desc.name}: an object asset has no voxels: {n_vox}")
    return obj_vox


@dataclasses.dataclass(frozen=True, eq=False)
class _Objects:
    """The objects of interest of every layout, filled slot by slot in place (NumPy)."""

    slot_asset: np.ndarray  # int[L, K] asset index of each slot (kept for empty slots too)
    obj_pos: np.ndarray  # float64[L, K, 3] world position of the object's local origin
    obj_yaw: np.ndarray  # float64[L, K] yaw about +z (radians)
    vox_pos: np.ndarray  # float64[L, K, V, 3] world centres of the shell voxels
    vox_valid: np.ndarray  # bool[L, K, V] true for real (non-padding) voxels
    obj_class: np.ndarray  # int32[L, K] VOC class id, -1 for an empty slot


def _slot_assets(
    desc: SceneDescriptor,
    n_layouts: int,
    k_slots: int,
    rng: np.random.Generator,
    rng_reserve: np.random.Generator,
) -> np.ndarray:
    """Asset index of every slot of every layout -> int[L, K].

    With ``pick == "cycle"`` (or a single asset) slot k gets asset k mod the asset count; otherwise
    each slot draws one uniformly, the regular slots from ``rng`` and the reserves from
    ``rng_reserve``.
    """
    ob = desc.objects
    if ob.pick == "cycle" or len(ob.assets) <= 1:
        return np.broadcast_to(
            np.arange(k_slots) % max(len(ob.assets), 1), (n_layouts, k_slots)
        ).copy()
    slot_asset = rng.integers(0, len(ob.assets), size=(n_layouts, max(ob.count, 1)))
    n_res = k_slots - slot_asset.shape[1]
    res = rng_reserve.integers(0, len(ob.assets), size=(n_layouts, n_res))
    return np.concatenate([slot_asset, res], axis=1)


def _place_slot(
    desc: SceneDescriptor,
    rng: np.random.Generator,
    prep: _Asset,
    rows: np.ndarray,
    spawn_xy: np.ndarray,
    blocked: np.ndarray,
    k: int,
    asset: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Rejection-sample slot ``k`` of the layouts ``rows``, all of which hold the same asset.

    A candidate is accepted when every footprint cell it overlaps lies inside the objects' region,
    on an open column of ``blocked`` and ``spawn.clearance`` from the spawn.

    Args:
        rows: int[N] the layouts to place.
        spawn_xy: float[L, 2] drone spawn positions of every layout.
        blocked: bool[L, NX, NY] columns closed to objects.
        k, asset: slot index and asset name, for the error message.

    Returns:
        (xy float64[N, 2], yaw float64[N]): the accepted object origins and yaws, per row.
    """
    ob, pitch, sp = desc.objects, desc.pitch, desc.spawn
    (rx0, ry0), (rx1, ry1) = ob.region or desc.interior
    tol = 1e-9 * pitch
    grid_xy = np.asarray(desc.grid_shape[:2])
    xy_out, yaw_out = np.zeros((len(rows), 2)), np.zeros(len(rows))
    pending = np.arange(len(rows))  # indices into ``rows``
    for _ in range(MAX_TRIES):
        n = len(pending)
        d = rng.uniform(ob.distance[0], ob.distance[1], n)
        theta = rng.uniform(-np.pi, np.pi, n)
        yaw = rng.uniform(-np.pi, np.pi, n)
        layouts = rows[pending]
        pos = spawn_xy[layouts] + d[:, None] * np.stack([np.cos(theta), np.sin(theta)], -1)
        idx, hit = _raster_xy(prep.columns, prep.half, yaw, pos, np.ones(n), pitch)
        idx, hit = idx.reshape(n, -1, 2), hit.reshape(n, -1)
        lo, hi = idx * pitch, (idx + 1) * pitch
        inside = (lo[..., 0] >= rx0 - tol) & (lo[..., 1] >= ry0 - tol)
        inside &= (hi[..., 0] <= rx1 + tol) & (hi[..., 1] <= ry1 + tol)
        cl = np.clip(idx, 0, grid_xy - 1)
        free = ~blocked[layouts[:, None], cl[..., 0], cl[..., 1]]
        clear = _box_distance(idx, spawn_xy[layouts], pitch) >= sp.clearance
        ok = np.all(~hit | (inside & free & clear), axis=1)
        xy_out[pending[ok]], yaw_out[pending[ok]] = pos[ok], yaw[ok]
        pending = pending[~ok]
        if len(pending) == 0:
            return xy_out, yaw_out
    raise ValueError(
        f"scene {desc.name}: could not place object slot {k} ({asset}) in "
        f"{len(pending)} layouts after {MAX_TRIES} tries; widen objects.distance or "
        f"the region, or lower the object, reserve or obstacle counts"
    )


def _paint_slot(
    desc: SceneDescriptor,
    occ: np.ndarray,
    objs: _Objects,
    k: int,
    obj_vox: list[voxelize.AssetVoxels],
    obj_prep: list[_Asset],
    class_ids: list[int],
) -> np.ndarray:
    """Rasterize slot ``k`` of every layout (code 3 + k, grouped by asset) and fill its voxels.

    Args:
        occ: uint8[L, NX, NY, NZ] occupancy, painted in place.
        objs: the objects, slot ``k`` placed; its voxel and class fields are written here.
        obj_vox, obj_prep, class_ids: per object asset, its voxels, runs and VOC class id.

    Returns:
        bool[L, NX, NY]: the columns the slot's objects overlap.
    """
    n_layouts, pitch, grid = len(occ), desc.pitch, desc.grid_shape
    mask2d = np.zeros((n_layouts,) + grid[:2], bool)
    for a, prep in enumerate(obj_prep):
        rows = np.flatnonzero(objs.slot_asset[:, k] == a)
        if len(rows) == 0:
            continue
        yaw, pos = objs.obj_yaw[rows, k], objs.obj_pos[rows, k]
        n_i, cells = _raster(prep, yaw, pos, np.ones(len(rows)), pitch, grid)
        _paint(occ, rows, (n_i, cells), OBJECT0 + k)
        mask2d[rows[n_i], cells[:, 0], cells[:, 1]] = True
        n_vox = int(obj_vox[a].shell.sum())
        objs.vox_pos[rows, k, :n_vox] = _rotate_xy(obj_vox[a].points, yaw) + pos[:, None, :]
        objs.vox_valid[rows, k, :n_vox] = True
        objs.obj_class[rows, k] = class_ids[a]
    return mask2d


def _place_objects(
    desc: SceneDescriptor,
    rng: np.random.Generator,
    rng_reserve: np.random.Generator,
    spawn: np.ndarray,
    occ: np.ndarray,
    obj_vox: list[voxelize.AssetVoxels],
    manifest: dict[str, assets.AssetInfo],
) -> _Objects:
    """Place and rasterize the objects of interest, slot by slot, the reserves last.

    Each slot is placed in every layout, then painted into ``occ`` (in place) and its columns,
    grown by ``objects.gap``, closed to the later slots.

    Args:
        rng, rng_reserve: the streams of the regular slots and of the respawn reserves.
        spawn: float[L, 3] drone spawn positions.
        occ: uint8[L, NX, NY, NZ] occupancy with the obstacles and walls.
        obj_vox: voxels of each object asset (``_object_voxels``).
    """
    ob, pitch = desc.objects, desc.pitch
    n_layouts = len(spawn)
    n_slots = ob.count + (desc.respawn.reserve if desc.respawn.on else 0)
    k_slots = max(n_slots, 1)
    obj_prep = [_prepare(v) for v in obj_vox]
    class_ids = [manifest[a].class_id for a in ob.assets]
    n_vox = [int(v.shell.sum()) for v in obj_vox]
    v_max = VOXEL_PAD * max(1, math.ceil(max(n_vox, default=1) / VOXEL_PAD))
    objs = _Objects(
        slot_asset=_slot_assets(desc, n_layouts, k_slots, rng, rng_reserve),
        obj_pos=np.zeros((n_layouts, k_slots, 3)),
        obj_yaw=np.zeros((n_layouts, k_slots)),
        vox_pos=np.zeros((n_layouts, k_slots, v_max, 3)),
        vox_valid=np.zeros((n_layouts, k_slots, v_max), bool),
        obj_class=np.full((n_layouts, k_slots), -1, np.int32),
    )
    # Columns within ``gap`` (rounded up to cells) of anything occupied are closed to objects.
    g_cells = int(math.ceil(ob.gap / pitch - 1e-9))
    blocked = _dilate_xy((occ != 0).any(axis=3), g_cells)
    for k in range(n_slots):
        r_k = rng if k < ob.count else rng_reserve
        for a, prep in enumerate(obj_prep):
            rows = np.flatnonzero(objs.slot_asset[:, k] == a)
            if len(rows) == 0:
                continue
            xy, yaw = _place_slot(desc, r_k, prep, rows, spawn[:, :2], blocked, k, ob.assets[a])
            objs.obj_pos[rows, k, :2], objs.obj_yaw[rows, k] = xy, yaw
        mask2d = _paint_slot(desc, occ, objs, k, obj_vox, obj_prep, class_ids)
        blocked |= _dilate_xy(mask2d, g_cells)
    return objs


def _check_spawn_free(desc: SceneDescriptor, spawn: np.ndarray, occ: np.ndarray) -> None:
    """Spawn capsule must be free: guaranteed by the clearance rules, checked here."""
    sp = desc.spawn
    cidx, chit = _capsule_cells(
        spawn, sp.capsule_radius, sp.capsule_height, desc.pitch, desc.grid_shape
    )
    cocc = occ[np.arange(len(spawn))[:, None], cidx[..., 0], cidx[..., 1], cidx[..., 2]]
    bad = np.any(chit & (cocc != 0), axis=1)
    if np.any(bad):
        layouts = np.flatnonzero(bad)[:10]
        raise RuntimeError(f"scene {desc.name}: spawn capsule blocked in layouts {layouts}")


def _asset_tables(
    obj_vox: list[voxelize.AssetVoxels], voxel_resolution: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(asset_grid int[A, G, G, G], asset_origin float[A, 3], asset_pitch float[A]).

    One dummy, all-empty asset when the scene has no objects.
    """
    if not obj_vox:
        g = voxel_resolution
        return np.full((1, g, g, g), -1, np.int32), np.zeros((1, 3)), np.ones(1)
    return (
        np.stack([v.index_grid() for v in obj_vox]),
        np.stack([v.origin for v in obj_vox]),
        np.array([v.pitch for v in obj_vox]),
    )


def sample_layouts(
    desc: SceneDescriptor,
    num_layouts: int,
    seed: int = 0,
    voxel_resolution: int = 16,
    mesh_dir: Path | None = None,
) -> dict[str, np.ndarray]:
    """Sample and rasterize the layouts of a scene.

    Args:
        desc: the scene descriptor.
        num_layouts: L.
        seed: sampling seed (mixed with the scene name).
        voxel_resolution: cells along an object asset's longest axis.
        mesh_dir: mesh folder, ``scenes/meshes`` by default.

    Returns:
        NumPy arrays named and shaped as the ``SceneBank`` fields.
    """
    _check_rules(desc)
    manifest = assets.load_manifest(mesh_dir)
    name_crc = zlib.crc32(desc.name.encode())
    # The phases draw from ``rng`` in this order: spawn, obstacles, slot assets, object slots. The
    # reserves draw from their own stream, so that the layout at the start of an episode is the
    # same bank with and without respawn.
    rng = np.random.default_rng(np.random.SeedSequence([seed, name_crc]))
    rng_reserve = np.random.default_rng(np.random.SeedSequence([seed, name_crc, 1]))

    spawn, spawn_yaw = _sample_spawn(desc, rng, num_layouts)
    occ = _obstacle_occupancy(desc, rng, spawn, manifest, mesh_dir)
    obj_vox = _object_voxels(desc, voxel_resolution, mesh_dir)
    objs = _place_objects(desc, rng, rng_reserve, spawn, occ, obj_vox, manifest)
    _check_spawn_free(desc, spawn, occ)
    asset_grid, asset_origin, asset_pitch = _asset_tables(obj_vox, voxel_resolution)
    obj_asset = np.where(objs.obj_class >= 0, objs.slot_asset, 0)
    return {
        "occ": occ,
        "obj_class": objs.obj_class,
        "obj_asset": obj_asset.astype(np.int32),
        "obj_pos": objs.obj_pos.astype(np.float32),
        "obj_yaw": objs.obj_yaw.astype(np.float32),
        "vox_pos": objs.vox_pos.astype(np.float32),
        "vox_valid": objs.vox_valid,
        "spawn_pos": spawn.astype(np.float32),
        "spawn_yaw": spawn_yaw.astype(np.float32),
        "asset_grid": asset_grid.astype(np.int32),
        "asset_origin": asset_origin.astype(np.float32),
        "asset_pitch": asset_pitch.astype(np.float32),
    }


def scene_info(desc: SceneDescriptor, arrays: dict[str, np.ndarray], seed: int) -> SceneInfo:
    """The static facts of a bank built from ``desc``."""
    return SceneInfo(
        name=desc.name,
        size=tuple(float(s) for s in desc.size),
        pitch=float(desc.pitch),
        grid_shape=tuple(int(n) for n in arrays["occ"].shape[1:]),
        num_layouts=int(arrays["occ"].shape[0]),
        max_objects=int(arrays["obj_class"].shape[1]),
        max_voxels=int(arrays["vox_pos"].shape[2]),
        asset_grid_size=int(arrays["asset_grid"].shape[1]),
        sensor_radius=float(desc.sensor_radius),
        mode=desc.mode,
        seed=int(seed),
        reserve_objects=int(desc.respawn.reserve if desc.respawn.on else 0),
        respawn_min_distance=float(desc.respawn.min_distance),
        respawn_destroy_s=float(desc.respawn.destroy_after_s),
    )


FIELDS = (
    "occ",
    "obj_class",
    "obj_asset",
    "obj_pos",
    "obj_yaw",
    "vox_pos",
    "vox_valid",
    "spawn_pos",
    "spawn_yaw",
    "asset_grid",
    "asset_origin",
    "asset_pitch",
)


def bank_cache_path(
    desc: SceneDescriptor,
    num_layouts: int,
    seed: int,
    voxel_resolution: int,
    mesh_dir: Path | None = None,
) -> Path:
    """Cache file of a bank: keyed by descriptor, L, seed, resolution and every used mesh."""
    names = sorted({g.asset for g in desc.obstacles} | set(desc.objects.assets))
    key = json.dumps(
        {
            "v": BANK_FORMAT_VERSION,
            "voxelizer": voxelize.VOXELIZER_VERSION,
            "desc": desc.digest(),
            "L": num_layouts,
            "seed": seed,
            "res": voxel_resolution,
            "meshes": {n: assets.mesh_hash(n, mesh_dir) for n in names},
        },
        sort_keys=True,
    )
    digest = hashlib.sha256(key.encode()).hexdigest()[:32]
    return voxelize.cache_dir() / "banks" / f"{desc.name}-L{num_layouts}-s{seed}-{digest}.npz"


def _save_bank_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Cache format: ``occ`` as its non-wall, non-empty cells (flat index + code), which are a few
    percent of the grid; the walls are repainted on load. Uncompressed, so writing is fast."""
    occ = arrays["occ"]
    inner = occ.copy()
    inner[:, [0, -1], :, :] = 0
    inner[:, :, [0, -1], :] = 0
    flat = np.flatnonzero(inner)
    rest = {f: arrays[f] for f in FIELDS if f != "occ"}
    voxelize.atomic_save_npz(
        path,
        compress=False,
        occ_shape=np.asarray(occ.shape, np.int64),
        occ_index=flat.astype(np.int64 if occ.size >= 2**31 else np.int32),
        occ_code=inner.reshape(-1)[flat],
        **rest,
    )


def _load_bank_npz(path: Path, desc: SceneDescriptor, num_layouts: int) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        arrays = {f: z[f] for f in FIELDS if f != "occ"}
        shape = tuple(int(n) for n in z["occ_shape"])
        if shape != (num_layouts,) + desc.grid_shape:
            raise ValueError("bank cache shape mismatch")
        occ = np.zeros(shape, np.uint8)
        occ.reshape(-1)[z["occ_index"]] = z["occ_code"]
    _paint_walls(occ)
    arrays["occ"] = occ
    return arrays


def build_bank(
    scene: str | SceneDescriptor,
    num_layouts: int | None = None,
    seed: int = 0,
    voxel_resolution: int = 16,
    use_cache: bool = True,
    mesh_dir: Path | None = None,
    respawn: bool | int | None = None,
) -> SceneBank:
    """Build (or load from the on-disk cache) the scene bank of a scene.

    Args:
        scene: scene name (``scenes/<name>.json``, see ``list_scenes()``) or a descriptor.
        num_layouts: L; the descriptor's ``num_layouts`` (256) when None.
        seed: layout sampling seed; the same seed gives the same bank.
        voxel_resolution: cells along an object asset's longest axis (16: the thesis voxelizer).
        use_cache: read / write ``<cache>/banks/*.npz`` (cache root ``$OCTOVOX_CACHE`` or
            ``~/.cache/octovox_jax``).
        mesh_dir: mesh folder, ``scenes/meshes`` by default.
        respawn: override of the scene's respawn setting (``descriptor.with_respawn``); it is
            part of the descriptor and so of the cache key.

    Returns:
        The bank, its arrays on the default JAX device (held once, shared by every env).
    """
    desc = load_scene(scene) if isinstance(scene, str) else scene
    desc = with_respawn(desc, respawn)
    n_layouts = int(num_layouts if num_layouts is not None else desc.num_layouts)
    if n_layouts < 1:
        raise ValueError(f"num_layouts must be >= 1, got {n_layouts}")
    arrays = None
    path = bank_cache_path(desc, n_layouts, seed, voxel_resolution, mesh_dir) if use_cache else None
    if path is not None and path.exists():
        try:
            arrays = _load_bank_npz(path, desc, n_layouts)
        except voxelize.CACHE_ERRORS:
            arrays = None  # corrupt: rebuild and overwrite
    if arrays is None:
        arrays = sample_layouts(desc, n_layouts, seed, voxel_resolution, mesh_dir)
        if path is not None:
            _save_bank_npz(path, arrays)
    info = scene_info(desc, arrays, seed)
    return SceneBank(**{f: jnp.asarray(arrays[f]) for f in FIELDS}, info=info)
