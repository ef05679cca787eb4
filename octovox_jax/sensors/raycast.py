"""Ray casting against the scene bank: exact first hits on voxel geometry, skipping empty space.

Static geometry (walls, obstacles) is the bank's occupancy grid; objects of interest are their own
voxel grids placed by ``obj_pos`` / ``obj_yaw``, so a hit reports the exact voxel. Rays march in
free-cube steps over a precomputed Chebyshev distance grid (``build_ray_accel``): first through the
static grid, then through the voxel grids of the objects they enter. All iteration counts and
budgets are static; a ray they cannot decide comes back with ``resolved = False`` and the best
answer found. docs/sensors.md describes the algorithm and why its loop is shaped for XLA CPU.
"""

from __future__ import annotations

import dataclasses
import hashlib

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy import ndimage

from octovox_jax.scenes import voxelize
from octovox_jax.scenes.bank import BOUNDARY, EMPTY, OBJECT0, OBSTACLE, SceneBank

# A finite stand-in for 1 / 0 in slab tests: finite so that 0 * _HUGE stays 0 (no NaN).
_HUGE = 1e30
# Chebyshev distances are stored as uint8 and clipped here.
_FAR = 255
# Bump when ``_static_dist`` computes something else: it is part of the on-disk cache key.
STATIC_DIST_VERSION = 1
# Longest block of the matmul prefix sum (``prefix_sum``).
_SCAN_BLOCK = 64


@dataclasses.dataclass(frozen=True)
class RayConfig:
    """Static settings of the ray caster (iteration counts and budgets set array shapes).

    Attributes:
        coarse_iters: free-cube steps every ray takes through the static grid.
        tail_iters: further steps for the rays still undecided after ``coarse_iters``.
        tail_budget: how many undecided rays per call get the tail steps (clamped to the ray count).
        pair_budget: (ray, object) pairs per call refined in the objects' voxel grids.
        fine_iters: free-cube steps per pair inside one object's voxel grid.
        floor_code: material reported for the ground plane z = 0.
        side_code: material reported for the volume's four side faces.
        ceiling_code: material reported for the volume's top face (0: nothing hit).
        eps: metres a sample is pushed past a face so that floor() lands in the next cell.
    """

    coarse_iters: int = 6
    tail_iters: int = 24
    tail_budget: int = 128
    pair_budget: int = 128
    fine_iters: int = 16
    floor_code: int = BOUNDARY
    side_code: int = BOUNDARY
    ceiling_code: int = EMPTY
    eps: float = 1e-3


@struct.dataclass
class RayAccel:
    """Data derived from a bank at load time (built once, shared by all envs, never per env).

    The distance grids drive the marches (``static_dist`` has the bytes of ``occ``); the tight
    asset bounds bound each object's slab test and fine march; the local voxel centres and outward
    normals let the scanner test voxels in objects' frames and try those facing the drone first.

    ``open_lo`` / ``open_hi`` bound the open box of the world grid: the slabs outside it are solid
    boundary wall in every layout (the builder's one-cell outer ring), so rays end on the box's
    faces analytically and the walls stay out of the distance grid (a ray grazing a wall would
    otherwise creep along it one cell per step).
    """

    static_dist: jax.Array  # uint8[L, NX, NY, NZ] Chebyshev distance (cells) to a code 1/2 cell
    asset_dist: jax.Array  # uint8[A, G, G, G] Chebyshev distance (asset cells) to a voxel
    asset_lo: jax.Array  # float32[A, 3] tight voxel bounds of each asset (asset cells, inclusive)
    asset_hi: jax.Array  # float32[A, 3] ... exclusive upper bounds
    asset_centre: jax.Array  # float32[A, V, 3] voxel centres in the object's local frame
    asset_normal: jax.Array  # float32[A, V, 3] outward unit normal per voxel (local frame; 0: none)
    # Every layout's real voxels packed (the grid sensor's projection reads these instead of the
    # padded [K, V] slots, about 45 % of which are padding), in increasing slot * V + voxel order;
    # N = the most real voxels of any layout; pad entries have index -1. Empty (N = 0): unpacked.
    # Component-major ([L, 3, N]) and with the voxel's own asset pitch: the projection then reads
    # contiguous rows of the env's layout inside its fused loops, where an [L, N, 3] table and a
    # per-slot pitch lookup were gathered into per-env copies first (a third of its time).
    pack_index: jax.Array  # int32[L, N] slot * V + voxel, -1 for padding
    pack_pos: jax.Array  # float32[L, 3, N] world centre (x, y, z rows)
    pack_normal: jax.Array  # float32[L, 3, N] world outward normal (0: none)
    pack_pitch: jax.Array  # float32[L, N] voxel edge of the voxel's asset (metres; 0 for padding)
    open_lo: tuple[int, int, int] = struct.field(pytree_node=False, default=(0, 0, 0))
    open_hi: tuple[int, int, int] = struct.field(pytree_node=False, default=(1, 1, 1))


@struct.dataclass
class RayHit:
    """First hit of each ray."""

    dist: jax.Array  # float32[R] metres to the hit; max_dist when nothing is hit within range
    code: jax.Array  # int32[R] 0 none in range, 1 boundary, 2 obstacle, 3 + k object slot k
    obj: jax.Array  # int32[R] object slot hit, -1 otherwise
    vox: jax.Array  # int32[R] voxel hit (index into vox_pos[layout, obj]), -1 otherwise
    point: jax.Array  # float32[R, 3] world hit point (origin + dist * dir)
    resolved: jax.Array  # bool[R] false when a budget ran out (module docstring)


def _chebyshev(occupied: np.ndarray) -> np.ndarray:
    """Chebyshev distance (cells) from every cell to the nearest occupied cell, clipped to uint8."""
    if not occupied.any():
        return np.full(occupied.shape, _FAR, np.uint8)
    dist = ndimage.distance_transform_cdt(~occupied, metric="chessboard")
    return np.minimum(dist, _FAR).astype(np.uint8)


def _wall_ring(occ: np.ndarray) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """The open box inside the outer slabs that are boundary wall in every layout.

    Args:
        occ: uint8[L, NX, NY, NZ].

    Returns:
        (lo, hi) cell bounds of the open box per axis.
    """
    wall = occ == BOUNDARY
    lo, hi = [], []
    for axis in range(3):
        n = occ.shape[axis + 1]
        full = wall.all(axis=tuple(a for a in range(4) if a != axis + 1))  # bool[n] solid slabs
        b0 = 0
        while b0 < n // 2 and full[b0]:
            b0 += 1
        b1 = n
        while b1 > n - n // 2 and full[b1 - 1]:
            b1 -= 1
        lo.append(b0)
        hi.append(b1)
    return tuple(lo), tuple(hi)


def _outward_normals(grid: np.ndarray, n_vox: int) -> np.ndarray:
    """Outward unit normal of each voxel of an asset grid: the mean direction to its 26
    neighbours that lie outside the object (not enclosed by its shell); zero where none or where
    they cancel (a one-voxel-thick sheet seen from both sides).

    Args:
        grid: int32[G, G, G] voxel index per cell, -1 where empty.
        n_vox: V, rows of the output.

    Returns:
        float32[V, 3].
    """
    shell = grid >= 0
    labels, _ = ndimage.label(np.pad(~shell, 1, constant_values=True))
    outside = labels == labels[0, 0, 0]  # padded grid: empty cells connected to the border
    cells = np.argwhere(shell)
    normal = np.zeros((len(cells), 3))
    for off in np.argwhere(np.ones((3, 3, 3), bool)) - 1:
        if not off.any():
            continue
        nb = cells + 1 + off  # padded coordinates
        normal += outside[tuple(nb.T)][:, None] * off / np.linalg.norm(off)
    norm = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(norm > 0.5, normal / np.maximum(norm, 1e-9), 0.0)
    out = np.zeros((n_vox, 3), np.float32)
    out[grid[tuple(cells.T)]] = normal
    return out


def _static_dist(occ: np.ndarray, lo: tuple[int, ...], hi: tuple[int, ...]) -> np.ndarray:
    """uint8[L, NX, NY, NZ]: each layout's Chebyshev distance to its walls and obstacles inside
    the open box ``lo:hi`` (the outer wall slabs, which every ray starts inside of, left out)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    static_dist = np.empty(occ.shape, np.uint8)
    for i in range(occ.shape[0]):
        static = (occ[i] == BOUNDARY) | (occ[i] == OBSTACLE)
        inner = np.zeros_like(static)
        inner[x0:x1, y0:y1, z0:z1] = static[x0:x1, y0:y1, z0:z1]
        static_dist[i] = _chebyshev(inner)
    return static_dist


def _cached_static_dist(
    occ: np.ndarray, lo: tuple[int, ...], hi: tuple[int, ...], use_cache: bool
) -> np.ndarray:
    """``_static_dist``, read from (or written to) ``<cache>/accel/`` under a hash of the grid:
    the distance transforms take ~14 ms a layout (3.5 s for island-large's 256), reading the
    file a few ms. An unusable or unwritable cache file is recomputed, never an error."""
    if not use_cache:
        return _static_dist(occ, lo, hi)
    h = hashlib.sha256(np.ascontiguousarray(occ).tobytes())
    h.update(repr((occ.shape, lo, hi, _FAR, STATIC_DIST_VERSION)).encode())
    path = voxelize.cache_dir() / "accel" / f"static-dist-{h.hexdigest()[:32]}.npz"
    try:
        with np.load(path) as z:
            dist = z["static_dist"]
        if dist.shape == occ.shape and dist.dtype == np.uint8:
            return dist
    except voxelize.CACHE_ERRORS:
        pass
    dist = _static_dist(occ, lo, hi)
    try:
        voxelize.atomic_save_npz(path, static_dist=dist)
    except OSError:
        pass  # a read-only or full cache only costs the recomputation next time
    return dist


def build_ray_accel(bank: SceneBank, use_cache: bool = True) -> RayAccel:
    """Builds the empty-space skipping data of a bank (host-only NumPy, ~15 ms per layout; the
    static distance grid is cached on disk, ``$OCTOVOX_CACHE/accel``).

    Args:
        bank: the scene bank.
        use_cache: read and write the static distance grid's cache file.

    Returns:
        RayAccel on device.
    """
    occ = np.asarray(bank.occ)
    open_lo, open_hi = _wall_ring(occ)
    static_dist = _cached_static_dist(occ, open_lo, open_hi, use_cache)
    grids = np.asarray(bank.asset_grid)
    asset_dist = np.stack([_chebyshev(grids[a] >= 0) for a in range(grids.shape[0])])
    lo = np.zeros((grids.shape[0], 3), np.float32)
    hi = np.zeros((grids.shape[0], 3), np.float32)
    for a in range(grids.shape[0]):
        cells = np.argwhere(grids[a] >= 0)
        if len(cells):
            lo[a], hi[a] = cells.min(0), cells.max(0) + 1
    n_vox = max(int(np.asarray(bank.vox_valid).shape[-1]), 1)
    normal = np.stack([_outward_normals(grids[a], n_vox) for a in range(grids.shape[0])])
    centre = np.zeros((grids.shape[0], n_vox, 3), np.float32)
    for a in range(grids.shape[0]):
        cells = np.argwhere(grids[a] >= 0)
        pitch = float(np.asarray(bank.asset_pitch)[a])
        centre[a, grids[a][tuple(cells.T)]] = (
            np.asarray(bank.asset_origin)[a] + (cells + 0.5) * pitch
        )
    _check_voxels(bank, centre)
    pack_index, pack_pos, pack_normal, pack_pitch = _pack_voxels(bank, normal)
    return RayAccel(
        static_dist=jnp.asarray(static_dist),
        asset_dist=jnp.asarray(asset_dist),
        asset_lo=jnp.asarray(lo),
        asset_hi=jnp.asarray(hi),
        asset_centre=jnp.asarray(centre),
        asset_normal=jnp.asarray(normal),
        pack_index=jnp.asarray(pack_index),
        pack_pos=jnp.asarray(pack_pos),
        pack_normal=jnp.asarray(pack_normal),
        pack_pitch=jnp.asarray(pack_pitch),
        open_lo=open_lo,
        open_hi=open_hi,
    )


def _pack_voxels(bank: SceneBank, normal: np.ndarray):
    """Each layout's real voxels (``vox_valid``) in slot-major order: flat index, world centre,
    world outward normal (the asset normal turned by the object's yaw) and asset pitch, padded to
    the largest layout's count with index -1; centres and normals component-major [L, 3, N]."""
    valid = np.asarray(bank.vox_valid)  # [L, K, V]
    n_lay, n_obj, n_vox = valid.shape
    flat_valid = valid.reshape(n_lay, -1)
    n = int(flat_valid.sum(1).max()) if flat_valid.size else 0
    index = np.full((n_lay, n), -1, np.int32)
    pos = np.zeros((n_lay, 3, n), np.float32)
    nrm = np.zeros((n_lay, 3, n), np.float32)
    pitch = np.zeros((n_lay, n), np.float32)
    vox_pos = np.asarray(bank.vox_pos).reshape(n_lay, -1, 3)
    asset = np.asarray(bank.obj_asset)
    asset_pitch = np.asarray(bank.asset_pitch, np.float32)
    yaw = np.asarray(bank.obj_yaw)
    for lay in range(n_lay):
        idx = np.flatnonzero(flat_valid[lay])
        k, v = idx // n_vox, idx % n_vox
        local = normal[np.maximum(asset[lay, k], 0), v]  # [n_l, 3]
        c, s_ = np.cos(yaw[lay, k]), np.sin(yaw[lay, k])
        index[lay, : idx.size] = idx
        pos[lay, :, : idx.size] = vox_pos[lay, idx].T
        nrm[lay, 0, : idx.size] = c * local[:, 0] - s_ * local[:, 1]
        nrm[lay, 1, : idx.size] = s_ * local[:, 0] + c * local[:, 1]
        nrm[lay, 2, : idx.size] = local[:, 2]
        pitch[lay, : idx.size] = asset_pitch[asset[lay, k]]
    return index, pos, nrm, pitch


def unpacked(accel: RayAccel) -> RayAccel:
    """``accel`` without the packed voxel tables (the grid sensor then projects the padded
    [K, V] slots; same result, for tests and benchmarks)."""
    n_lay = accel.pack_index.shape[0]
    return accel.replace(
        pack_index=jnp.zeros((n_lay, 0), jnp.int32),
        pack_pos=jnp.zeros((n_lay, 3, 0), jnp.float32),
        pack_normal=jnp.zeros((n_lay, 3, 0), jnp.float32),
        pack_pitch=jnp.zeros((n_lay, 0), jnp.float32),
    )


def _check_voxels(bank: SceneBank, centre: np.ndarray) -> None:
    """Raises if the bank's vox_pos are not its asset grids' cells placed by obj_pos / obj_yaw:
    the sensors work in objects' local frames and rely on that contract."""
    valid = np.asarray(bank.vox_valid)
    if not valid.any():
        return
    asset = np.asarray(bank.obj_asset)
    yaw = np.asarray(bank.obj_yaw)[..., None]
    local = centre[asset]  # [L, K, V, 3]
    c, s = np.cos(yaw), np.sin(yaw)
    world = (
        np.stack(
            [
                c * local[..., 0] - s * local[..., 1],
                s * local[..., 0] + c * local[..., 1],
                local[..., 2],
            ],
            -1,
        )
        + np.asarray(bank.obj_pos)[:, :, None, :]
    )
    err = np.abs(world - np.asarray(bank.vox_pos))[valid].max()
    if err > 1e-3:
        raise ValueError(
            f"bank vox_pos disagree with asset_grid placed by obj_pos/obj_yaw: {err} m"
        )


def materialize(tree):
    """Makes XLA write arrays out once instead of recomputing their producers in every consumer.

    XLA CPU fuses an elementwise producer (gathers included) into each of its consumers; for ray
    results that feed several channels and callers that multiplies the work (a 4-channel grid
    recomputed the whole ray post-processing 4 times). A loop is a fusion boundary: this one runs
    twice and rewrites one element of each array with itself plus a counter-derived zero, so the
    simplifier can neither drop it nor treat the arrays as loop-invariant, while the update is an
    in-place slice write (no pass over the data).

    Args:
        tree: pytree of arrays with at least one dimension.

    Returns:
        The same values.
    """

    def body(i, xs):
        zero = i // 2  # 0 on both trips, but not a constant to the compiler

        def touch(x):
            head = jax.lax.slice_in_dim(x, 0, 1)
            if x.dtype == jnp.bool_:
                head = head | (zero > 0)
            else:
                head = head + zero.astype(x.dtype)
            return jax.lax.dynamic_update_slice_in_dim(x, head, 0, axis=0)

        return jax.tree.map(touch, xs)

    return jax.lax.fori_loop(0, 2, body, tree)


def _inv(d: jax.Array) -> jax.Array:
    """1 / d with +_HUGE for zero components (paired with the + side bound: slab times are big)."""
    return jnp.where(d == 0, _HUGE, 1.0 / jnp.where(d == 0, 1.0, d))


def _march(lookup, origin, dir_fn, t0, t_max, lo, hi, n_iters: int, eps: float):
    """Free-cube steps through a grid; t in metres, positions in grid units.

    The carried state is one float per ray: t >= 0 while marching (or once t reached the end) and
    -(t + 1) once a hit was found at t.

    Args:
        lookup: (i, j, k) int32 arrays -> int32 Chebyshev distance of those cells (0 = occupied);
            indices may lie one cell outside the box near its faces (clip them).
        origin: (ox, oy, oz) origin in grid units (arrays broadcastable to the ray shape).
        dir_fn: z -> (dx, dy, dz) directions in grid units per metre; z is a float zero that depends
            on the loop counter: adding it keeps a cheap direction computation inside the loop
            body (XLA would otherwise hoist it into per-ray arrays that every step must read).
        t0: float32[...] start distances.
        t_max: float32 broadcastable stop distance; leaving the box [lo, hi) also ends the march.
        lo, hi: 3 box bounds each (floats or arrays broadcastable to the ray shape), grid units.
        n_iters: number of steps (static).
        eps: metres to push samples past faces.

    Returns:
        Encoded float32[...] (see above).
    """

    def body(i, ts):
        zero = i.astype(jnp.float32) * 0.0
        d = dir_fn(zero)
        inv = [_inv(x) for x in d]
        t = ts
        cell = [jnp.floor(origin[a] + (t + eps) * d[a]) for a in range(3)]
        free = lookup(*[c.astype(jnp.int32) for c in cell])
        freef = free.astype(jnp.float32) - 0.5
        t_next = None
        for a in range(3):
            # Free cube [c - (f - 1), c + f): exit at c + 1/2 -+ (f - 1/2) along the ray's sign.
            t_a = (cell[a] + 0.5 - origin[a]) * inv[a] + freef * jnp.abs(inv[a])
            t_next = t_a if t_next is None else jnp.minimum(t_next, t_a)
        t_end = _box_exit(origin, d, inv, lo, hi, t_max)
        moving = (ts >= 0) & (ts < t_end)
        step = jnp.where(free == 0, -t - 1.0, jnp.minimum(t_next, t_end))
        return jnp.where(moving, step, ts)

    return jax.lax.fori_loop(0, n_iters, body, t0)


def _decode(ts: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(t, hit) from the march encoding."""
    hit = ts < 0
    return jnp.where(hit, -ts - 1.0, ts), hit


def _face_times(origin, d, inv, lo, hi):
    """Distance along each axis to the box face the ray leaves through (list of 3 arrays)."""
    return [jnp.where(d[a] >= 0, hi[a] - origin[a], lo[a] - origin[a]) * inv[a] for a in range(3)]


def _cell_entry(origin, d, inv, cell, t):
    """Exact distance at which rays enter the given cells, at least t (a hit is detected from a
    sample eps past a face; the cell it lands in may be entered up to eps later, near an edge)."""
    for a in range(3):
        face = cell[a].astype(jnp.float32) + jnp.where(d[a] < 0, 1.0, 0.0)
        t = jnp.maximum(t, (face - origin[a]) * inv[a])
    return t


def _reached(t: jax.Array, t_end: jax.Array) -> jax.Array:
    """Whether a march stopped at its end. Outside the loop the end is recomputed in another
    fusion, where the compiler may contract multiply-adds differently: allow a few ulps."""
    return t >= t_end - 1e-5 * (1.0 + jnp.abs(t_end))


def _box_exit(origin, d, inv, lo, hi, t_max):
    """min(t_max, distance to the exit of the box [lo, hi))."""
    f = _face_times(origin, d, inv, lo, hi)
    return jnp.minimum(jnp.minimum(t_max, f[0]), jnp.minimum(f[1], f[2]))


def prefix_sum(x: jax.Array) -> jax.Array:
    """Inclusive prefix sum of a 1-D array of small non-negative ints or bools.

    Blockwise: a matmul with an upper-triangular block of ones, then a short cumsum over block
    totals; several times faster than ``jnp.cumsum`` on XLA CPU and exact (float32 sums of small
    integers, at full matmul precision so GPUs do not round through TF32).

    Args:
        x: int32[P] or bool[P].

    Returns:
        int32[P].
    """
    n = x.shape[0]
    # A block length that divides n avoids a pad, which XLA CPU would fuse with the (often costly)
    # producer of x into a slow unvectorized loop.
    b = max(d for d in range(1, min(_SCAN_BLOCK, n) + 1) if n % d == 0)
    if b < _SCAN_BLOCK // 2 and n > _SCAN_BLOCK:
        b = _SCAN_BLOCK
    rows = -(-n // b)
    xf = x.astype(jnp.float32)
    if rows * b != n:
        xf = jnp.pad(xf, (0, rows * b - n))
    blocks = xf.reshape(rows, b)
    upper = jnp.triu(jnp.ones((b, b), jnp.float32))
    inner = jnp.dot(blocks, upper, precision=jax.lax.Precision.HIGHEST)
    rows_total = inner[:, -1].astype(jnp.int32)
    offset = jnp.cumsum(rows_total) - rows_total
    return (inner.astype(jnp.int32) + offset[:, None]).reshape(-1)[:n]


def compact(mask: jax.Array, budget: int) -> tuple[jax.Array, jax.Array]:
    """Indices of the first ``budget`` true entries of a 1-D mask, in order (static-shaped).

    Args:
        mask: bool[P].
        budget: number of slots M (static).

    Returns:
        (idx int32[M] clipped to [0, P), valid bool[M]).
    """
    csum = prefix_sum(mask)
    want = jnp.arange(1, budget + 1, dtype=jnp.int32)
    idx = jnp.searchsorted(csum, want, side="left", method="scan_unrolled")
    valid = want <= csum[-1]
    return jnp.minimum(idx, mask.shape[0] - 1).astype(jnp.int32), valid


class _Rays:
    """Ray directions of one call: a table (per ray) optionally rotated by a yaw about +z."""

    def __init__(self, dirs: jax.Array, yaw: jax.Array | None):
        self.dirs = dirs
        self.cos = None if yaw is None else jnp.cos(yaw)
        self.sin = None if yaw is None else jnp.sin(yaw)

    def world(self, idx: jax.Array | None = None, zero=0.0):
        """World directions (dx, dy, dz) of all rays or of rays idx."""
        d = self.dirs if idx is None else self.dirs[idx]
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        if self.cos is None:
            return x + zero, y + zero, z + zero
        c, s = self.cos + zero, self.sin + zero
        return c * x - s * y, s * x + c * y, z


def _static_march(bank: SceneBank, accel: RayAccel, layout, origin, rays: _Rays, t_max, cfg):
    """Static-geometry first hit of every ray (objects ignored).

    Returns:
        (dist float32[R], code int32[R], done bool[R]); dist is the hit distance (a wall slab or
        volume face counts as a hit), t_max for a ray that hit nothing, or the free distance
        reached for an undecided ray.
    """
    info = bank.info
    nx, ny, nz = info.grid_shape
    n_rays = rays.dirs.shape[0]
    flat = accel.static_dist.reshape(-1)
    base = layout * (nx * ny * nz)
    inv_pitch = 1.0 / info.pitch
    o = [origin[a] * inv_pitch for a in range(3)]
    lo = tuple(float(x) for x in accel.open_lo)
    hi = tuple(float(x) for x in accel.open_hi)

    def lookup(i, j, k):
        i, j, k = jnp.clip(i, 0, nx - 1), jnp.clip(j, 0, ny - 1), jnp.clip(k, 0, nz - 1)
        return flat[base + (i * ny + j) * nz + k].astype(jnp.int32)

    def dir_fn(zero, idx=None):
        return tuple(x * inv_pitch for x in rays.world(idx, zero))

    def march(ts, t_end_max, n, fn=dir_fn):
        return _march(lookup, o, fn, ts, t_end_max, lo, hi, n, cfg.eps)

    t_max = jnp.broadcast_to(t_max, (n_rays,))
    ts = march(jnp.zeros(n_rays), t_max, cfg.coarse_iters)

    d = dir_fn(0.0)
    inv = [_inv(x) for x in d]
    t_end = _box_exit(o, d, inv, lo, hi, t_max)
    budget = min(cfg.tail_budget, n_rays)
    if cfg.tail_iters > 0 and budget > 0:
        if budget == n_rays:
            ts = march(ts, t_max, cfg.tail_iters)
        else:
            t, hit = _decode(ts)
            idx, valid = compact(~hit & ~_reached(t, t_end), budget)
            sub = march(ts[idx], t_max[idx], cfg.tail_iters, lambda z: dir_fn(z, idx))
            ts = ts.at[jnp.where(valid, idx, n_rays)].set(sub, mode="drop")

    t, hit = _decode(ts)
    done = hit | _reached(t, t_end)
    cell = [jnp.floor(o[a] + (t + cfg.eps) * d[a]).astype(jnp.int32) for a in range(3)]
    t = jnp.where(hit, _cell_entry(o, d, inv, cell, t), t)
    hit_code = bank.occ.reshape(-1)[
        base
        + (jnp.clip(cell[0], 0, nx - 1) * ny + jnp.clip(cell[1], 0, ny - 1)) * nz
        + jnp.clip(cell[2], 0, nz - 1)
    ].astype(jnp.int32)
    # The face of the open box a ray that hit nothing left through: a wall slab is boundary;
    # otherwise the volume's face (ground, side, sky).
    volume_code = ((cfg.side_code,) * 2, (cfg.side_code,) * 2, (cfg.floor_code, cfg.ceiling_code))
    face_code = []
    for a in range(3):
        low = BOUNDARY if accel.open_lo[a] > 0 else volume_code[a][0]
        high = BOUNDARY if accel.open_hi[a] < info.grid_shape[a] else volume_code[a][1]
        face_code.append(jnp.where(d[a] >= 0, high, low))
    f = _face_times(o, d, inv, lo, hi)
    face = jnp.where(
        f[0] <= jnp.minimum(f[1], f[2]),
        face_code[0],
        jnp.where(f[1] <= f[2], face_code[1], face_code[2]),
    )
    exits = done & ~hit & (jnp.minimum(jnp.minimum(f[0], f[1]), f[2]) <= t_max)
    code = jnp.where(hit, hit_code, jnp.where(exits, face, EMPTY)).astype(jnp.int32)
    # A ray out through an open face (the sky) can never hit anything: it reads as out of range.
    t = jnp.where(done & (code == EMPTY), t_max, t)
    return materialize((t, code, done))


def _slab(origin, d, lo, hi, t_max):
    """Entry and exit distances of rays through the box [lo, hi) (grid units), clipped to
    [0, t_max]; arrays broadcast. Returns (t_in, t_out): the ray crosses the box iff t_in < t_out.

    Two divisions per axis rather than one reciprocal used twice: XLA CPU will not fuse a divide
    into a consumer that reads it more than once, and would write the reciprocals out as arrays.
    """
    t_in, t_out = 0.0, t_max
    for a in range(3):
        da = jnp.where(d[a] == 0, 1.0 / _HUGE, d[a])
        pos = da > 0
        t_near = (jnp.where(pos, lo[a], hi[a]) - origin[a]) / da
        t_far = (jnp.where(pos, hi[a], lo[a]) - origin[a]) / da
        t_in = jnp.maximum(t_in, t_near)
        t_out = jnp.minimum(t_out, t_far)
    return t_in, t_out


def _object_march(
    bank: SceneBank, accel: RayAccel, layout, origin, rays: _Rays, t_limit, active, cfg: RayConfig
):
    """Nearest object-voxel hit per ray before t_limit.

    Returns:
        (dist float32[R] (inf: none), obj int32[R], vox int32[R], undecided bool[R]).
    """
    n_rays = rays.dirs.shape[0]
    n_obj = bank.obj_class.shape[1]
    if n_obj == 0:  # a bank without object slots
        none = jnp.full(n_rays, -1, jnp.int32)
        return jnp.full(n_rays, jnp.inf), none, none, jnp.zeros(n_rays, bool)
    if n_obj > 31:
        raise ValueError(f"at most 31 object slots per layout (an int32 bit mask), got {n_obj}")
    g = bank.asset_grid.shape[1]
    asset = bank.obj_asset[layout]  # [K]
    box_lo, box_hi = accel.asset_lo[asset], accel.asset_hi[asset]  # [K, 3] tight voxel bounds
    inv_p = 1.0 / bank.asset_pitch[asset]  # [K]
    yaw = bank.obj_yaw[layout]
    cos, sin = jnp.cos(yaw), jnp.sin(yaw)
    live = active & (bank.obj_class[layout] >= 0)

    # Object-local frame: rotate by -yaw about z; grid units: (local - asset_origin) / pitch.
    rel = origin[None, :] - bank.obj_pos[layout]  # [K, 3]
    loc = jnp.stack(
        [cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], -1
    )
    o_g = (loc - bank.asset_origin[asset]) * inv_p[:, None]  # [K, 3]

    def local_dirs(d, c, s, ip):
        return (c * d[0] + s * d[1]) * ip, (-s * d[0] + c * d[1]) * ip, d[2] * ip

    def wants(d_world, t_lim):
        """Per object k, whether rays with world directions d_world cross its box before t_lim."""
        out = []
        for k in range(n_obj):
            d = local_dirs(d_world, cos[k], sin[k], inv_p[k])
            t_in, t_out = _slab([o_g[k, a] for a in range(3)], d, box_lo[k], box_hi[k], t_lim)
            out.append(live[k] & (t_in < t_out))
        return out

    # Slab test of every (ray, object) pair, one object at a time over all rays: elementwise only
    # (XLA CPU does not vectorize an elementwise producer fused into a reduction). The wanted
    # objects of a ray are packed into one int32 bit mask, the slab tests' only consumer, written
    # out once (``materialize``): a slot then finds its object from the mask's bits instead of
    # repeating the K slab tests, and XLA keeps no K x 3 per-ray divisions as float arrays.
    masks = wants(rays.world(), t_limit)
    bits = masks[0].astype(jnp.int32)
    for j in range(1, n_obj):
        bits = bits | (masks[j].astype(jnp.int32) << j)
    bits = materialize(bits)  # int32[R]
    count = jnp.zeros(n_rays, jnp.int32)
    for j in range(n_obj):
        count = count + ((bits >> j) & 1)

    # Two-level compaction: rays by their pair counts, then the pairs of each ray in slot order.
    csum = prefix_sum(count)
    budget = min(cfg.pair_budget, n_rays * n_obj)
    slot = jnp.arange(budget, dtype=jnp.int32)
    r = jnp.minimum(
        jnp.searchsorted(csum, slot + 1, side="left", method="scan_unrolled"), n_rays - 1
    )
    r = r.astype(jnp.int32)
    valid = slot < csum[-1]
    before = jnp.where(r > 0, csum[jnp.maximum(r - 1, 0)], 0)
    rank = slot - before  # this slot holds the rank-th wanted pair of ray r
    world_m = rays.world(r)
    bits_m = bits[r]
    k = jnp.zeros(budget, jnp.int32)
    seen = jnp.zeros(budget, jnp.int32)
    for j in range(n_obj):
        seen = seen + ((bits_m >> j) & 1)
        k = k + (seen <= rank).astype(jnp.int32)
    k = jnp.minimum(k, n_obj - 1)

    a_m = asset[k]
    o_m = [o_g[k, a] for a in range(3)]
    c_m, s_m, ip_m = cos[k], sin[k], inv_p[k]
    d_m = local_dirs(world_m, c_m, s_m, ip_m)
    lo_m = [box_lo[k, a] for a in range(3)]
    hi_m = [box_hi[k, a] for a in range(3)]
    t_start, t_stop = _slab(o_m, d_m, lo_m, hi_m, t_limit[r])
    t_start = jnp.where(valid, t_start, 0.0)
    t_stop = jnp.where(valid, t_stop, 0.0)
    flat = accel.asset_dist.reshape(-1)
    base = a_m * (g * g * g)

    def lookup(i, j, kk):
        i, j, kk = jnp.clip(i, 0, g - 1), jnp.clip(j, 0, g - 1), jnp.clip(kk, 0, g - 1)
        return flat[base + (i * g + j) * g + kk].astype(jnp.int32)

    def dir_fn(zero):
        return local_dirs(world_m, c_m, s_m, ip_m + zero)

    ts = _march(lookup, o_m, dir_fn, t_start, t_stop, lo_m, hi_m, cfg.fine_iters, cfg.eps)
    t_m, hit_m = _decode(ts)
    hit_m = hit_m & valid
    t_exit = _box_exit(o_m, d_m, [_inv(x) for x in d_m], lo_m, hi_m, t_stop)
    open_m = valid & ~hit_m & ~_reached(t_m, t_exit)

    cell = [
        jnp.clip(jnp.floor(o_m[a] + (t_m + cfg.eps) * d_m[a]).astype(jnp.int32), 0, g - 1)
        for a in range(3)
    ]
    t_m = jnp.where(hit_m, _cell_entry(o_m, d_m, [_inv(x) for x in d_m], cell, t_m), t_m)
    vox_m = bank.asset_grid.reshape(-1)[base + (cell[0] * g + cell[1]) * g + cell[2]]

    dst = jnp.where(hit_m, r, n_rays)
    best = jnp.full(n_rays, jnp.inf, jnp.float32).at[dst].min(t_m, mode="drop")
    win = hit_m & (t_m <= best[r])
    cells = g * g * g
    key = k * cells + vox_m  # ties (a ray exactly through an edge) go to the larger key
    key_r = jnp.full(n_rays, -1, jnp.int32).at[jnp.where(win, r, n_rays)].max(key, mode="drop")
    obj = jnp.where(key_r >= 0, key_r // cells, -1)
    vox = jnp.where(key_r >= 0, key_r % cells, -1)

    # Undecided: a pair beyond the budget (csum > budget) or one still open after fine_iters.
    still_open = jnp.zeros(n_rays, bool).at[jnp.where(open_m, r, n_rays)].set(True, mode="drop")
    has_pair = csum > jnp.concatenate([jnp.zeros(1, jnp.int32), csum[:-1]])  # count > 0 via csum
    undecided = ((csum > budget) & has_pair) | still_open
    return best, obj.astype(jnp.int32), vox.astype(jnp.int32), undecided


def cast_rays(
    bank: SceneBank,
    accel: RayAccel,
    layout: jax.Array,
    origin: jax.Array,
    dirs: jax.Array,
    max_dist: jax.Array | float,
    active: jax.Array,
    cfg: RayConfig = RayConfig(),
    yaw: jax.Array | None = None,
) -> RayHit:
    """Casts R rays from one origin in one layout and returns their first hits.

    Jit-safe and static-shaped; vmap it over envs (layout, origin, active, yaw and possibly dirs
    batched; bank and accel shared and indexed in place, never copied per env).

    Args:
        bank: the shared scene bank.
        accel: ``build_ray_accel(bank)``.
        layout: int32[] layout index.
        origin: float32[3] world ray origin (inside the scene volume).
        dirs: float32[R, 3] unit ray directions: world directions, or, with ``yaw``, directions in
            the frame turned by yaw about +z (pass a fixed fan as a constant table plus the yaw:
            the rotation then happens inside the march loop, which is faster on CPU).
        max_dist: float or float32[] or float32[R] range in metres.
        active: bool[K] object slots that are visible (inactive objects are transparent).
        cfg: static ray-caster settings.
        yaw: optional float32[] yaw of the dirs frame (radians about +z).

    Returns:
        RayHit with fields of shape [R] (point [R, 3]); directions of ``point`` are world ones.
    """
    dirs = jnp.asarray(dirs, jnp.float32)
    origin = jnp.asarray(origin, jnp.float32)
    n_rays = dirs.shape[0]
    rays = _Rays(dirs, yaw)
    t_max = jnp.broadcast_to(jnp.asarray(max_dist, jnp.float32), (n_rays,))
    s_dist, s_code, s_done = _static_march(bank, accel, layout, origin, rays, t_max, cfg)
    # Objects count only before the static hit; an undecided static ray is free up to s_dist.
    o_dist, o_obj, o_vox, o_open = _object_march(
        bank, accel, layout, origin, rays, s_dist, active, cfg
    )
    obj_hit = o_dist < s_dist
    dist = jnp.where(obj_hit, o_dist, s_dist)
    code = jnp.where(obj_hit, OBJECT0 + o_obj, jnp.where(s_done, s_code, EMPTY))
    # An object hit before the static march stopped is real: the march proved the way there free.
    resolved = (s_done | obj_hit) & ~o_open
    # Nothing found, and an object pair left open: no distance is known to be free.
    dist = jnp.where(o_open & (code == EMPTY), 0.0, dist)
    dist, code, obj, vox, resolved = materialize(
        (
            dist,
            code.astype(jnp.int32),
            jnp.where(obj_hit, o_obj, -1),
            jnp.where(obj_hit, o_vox, -1),
            resolved,
        )
    )
    world = jnp.stack(rays.world(), -1)
    return RayHit(
        dist=dist,
        code=code,
        obj=obj,
        vox=vox,
        point=origin[None, :] + dist[:, None] * world,
        resolved=resolved,
    )
