"""The dense coverage octree (thesis §3.3.3), mbaske's pointer octree rebuilt on dense arrays.

The state is the leaf grid over ``[0, size)`` (``ceil(size / leaf)`` leaves per axis); coarser
levels are max-pooled from it on demand (``octree_levels``). Per leaf: a uint8 ``state``, the
highest mark it ever received, so an update is an order-independent scatter-max::

    UNKNOWN (0) < EMPTY (1) < OUT_OF_RANGE (2) < SCAN_POINT (3) < VISITED (4)

an int32 ``hits`` count (scan rays whose segment crossed the leaf, mbaske's IntersectCount) and a
bool ``scan`` flag (the leaf holds a scan point). A leaf is *known* when its state is not UNKNOWN.
Each decision the env casts 26 Fibonacci-sphere rays and calls ``octree_update``. Per env
(unbatched), jit-safe, static shapes. docs/octree.md says what each mark means and why the states
are ranked so.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# Leaf states; a larger code takes precedence (module docstring).
UNKNOWN = 0
EMPTY = 1
OUT_OF_RANGE = 2
SCAN_POINT = 3
VISITED = 4

NUM_OCTANTS = 8
OBS_SIZE = 1 + 2 * NUM_OCTANTS  # look radius, 8 node densities, 8 intersect ratios


@dataclasses.dataclass(frozen=True)
class OctreeConfig:
    """Static octree settings (everything here sets a shape or is a fixed constant).

    Attributes:
        leaf: leaf edge in metres (the thesis' agents use 4, 8 or 16).
        size: (sx, sy, sz) extent of the scene volume ``[0, size)`` in metres.
        num_rays: rays cast per decision (26, a Fibonacci sphere).
        look_radius: mbaske's ``LookRadius`` in metres: the range of the rays (a ray that hits
            nothing ends here) and the radius of the sphere the octant observations are gathered
            in. Default: the grid-sensor radius of island-large.
        look_radius_norm_max: the look radius observation is mbaske's linear
            ``NormalizeDistance``, ``min(1, 2 r / max - 1)``; mbaske uses max = 10 for a default
            radius of 5, we keep the same ratio for the default 16 m radius.
        hit_offset: metres added along the ray past a hit so the scan point lies inside the
            surface that was hit, not on a cell boundary (mbaske ``Drone.Scan``: ``+ 0.01f``).
        clip_obs: clip the node densities to [-1, 1]. mbaske does not clip; a density can exceed 1
            because a leaf counts when its centre is within ``sqrt(r^2 + halfdiag^2)`` and, for big
            leaves, one leaf is larger than an eighth of the look sphere.
    """

    leaf: float = 8.0
    size: tuple[float, float, float] = (160.0, 160.0, 20.0)
    num_rays: int = 26
    look_radius: float = 16.0
    look_radius_norm_max: float = 32.0
    hit_offset: float = 0.01
    clip_obs: bool = False

    def __post_init__(self):
        if not self.leaf > 0:
            raise ValueError(f"leaf must be positive, got {self.leaf}")
        if len(self.size) != 3 or not all(s > 0 for s in self.size):
            raise ValueError(f"size must be three positive extents, got {self.size}")
        if self.num_rays < 1:
            raise ValueError(f"num_rays must be >= 1, got {self.num_rays}")
        if not self.look_radius > 0 or not self.look_radius_norm_max > 0:
            raise ValueError("look_radius and look_radius_norm_max must be positive")
        if self.hit_offset < 0:
            raise ValueError(f"hit_offset must be >= 0, got {self.hit_offset}")

    @classmethod
    def for_scene(cls, info, leaf: float = 8.0, **overrides) -> OctreeConfig:
        """The octree of a built scene bank: its volume and its grid-sensor radius.

        Args:
            info: a ``scenes.bank.SceneInfo``.
            leaf: leaf edge in metres.
            **overrides: other fields to replace.
        """
        kw = dict(
            leaf=float(leaf),
            size=tuple(float(s) for s in info.size),
            look_radius=float(info.sensor_radius),
        )
        kw.update(overrides)
        return cls(**kw)

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """(NX, NY, NZ) leaves per axis, ``ceil(size / leaf)``; the top leaves may be partial."""
        return tuple(int(math.ceil(s / self.leaf - 1e-9)) for s in self.size)

    @property
    def num_leaves(self) -> int:
        """Total number of leaves NX * NY * NZ."""
        nx, ny, nz = self.grid_shape
        return nx * ny * nz

    @property
    def max_ray_length(self) -> float:
        """Longest segment a ray marks: the look radius plus the hit offset (metres)."""
        return self.look_radius + self.hit_offset

    @property
    def planes_per_axis(self) -> int:
        """Static bound on the leaf boundaries one ray crosses along one axis."""
        return int(math.ceil(self.max_ray_length / self.leaf)) + 1


@struct.dataclass
class OctreeState:
    """Per-env octree: the leaf grid, the ray intersection counts and the scan-point flags."""

    leaf: jax.Array  # uint8[NX, NY, NZ] leaf state (UNKNOWN .. VISITED, module docstring)
    hits: jax.Array  # int32[NX, NY, NZ] rays whose segment crossed the leaf (IntersectCount)
    scan: jax.Array  # bool[NX, NY, NZ] the leaf holds at least one scan point (a ray hit)


def octree_init(cfg: OctreeConfig) -> OctreeState:
    """An empty octree (every leaf UNKNOWN). The env marks the spawn leaf with its first update."""
    shape = cfg.grid_shape
    return OctreeState(
        leaf=jnp.zeros(shape, jnp.uint8),
        hits=jnp.zeros(shape, jnp.int32),
        scan=jnp.zeros(shape, jnp.bool_),
    )


def fibonacci_directions(n: int) -> jax.Array:
    """``n`` unit vectors spread evenly over the sphere (golden-angle spiral).

    Direction i has z = 1 - 2 (i + 0.5) / n and azimuth i * pi * (3 - sqrt(5)). Frame: whatever
    frame the caller casts in (the env uses the body frame rotated by the drone's yaw).

    Args:
        n: number of directions (static).

    Returns:
        f32[n, 3] unit vectors.
    """
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = (i - 0.5) * np.pi * (3.0 - np.sqrt(5.0))
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    return jnp.asarray(d / np.linalg.norm(d, axis=-1, keepdims=True), jnp.float32)


def leaf_index(pos: jax.Array, leaf: float) -> jax.Array:
    """Integer leaf coordinates of a world point: ``floor(pos / leaf)``.

    Args:
        pos: f32[..., 3] world position in metres.
        leaf: leaf edge in metres.

    Returns:
        i32[..., 3] leaf coordinates (not clipped to the grid).
    """
    return jnp.floor(pos / leaf).astype(jnp.int32)


def _inside(p: jax.Array, cfg: OctreeConfig) -> jax.Array:
    size = jnp.asarray(cfg.size, jnp.float32)
    return jnp.all((p >= 0.0) & (p < size), axis=-1)


def _flat(idx: jax.Array, cfg: OctreeConfig) -> jax.Array:
    _, ny, nz = cfg.grid_shape
    return (idx[..., 0] * ny + idx[..., 1]) * nz + idx[..., 2]


def _ray_leaves(pos: jax.Array, d: jax.Array, length: jax.Array, cfg: OctreeConfig):
    """The leaves one ray segment ``pos + t d, t in [0, length]`` crosses inside the volume.

    A grid traversal without a sequential loop or a sort: along each axis the segment crosses the
    leaf boundary planes ahead of it in order (at most ``planes_per_axis``, a static bound). The
    leaf entered at crossing (a, k), the k-th plane of axis a, is the start leaf moved k + 1 leaves
    along a and, along every other axis b, as many leaves as b-planes are crossed before it (ties,
    a ray through an edge, are broken by axis order). Crossings past the segment's end or the
    volume's exit are dropped. Each leaf appears once, so hits can be counted directly.

    Returns:
        idx: i32[S, 3] start leaf, then the leaf entered at each crossing, S = 3 P + 1.
        valid: bool[S] the leaf is on the segment and inside the volume.
        end_idx: i32[3] leaf of the end point ``pos + length d``.
        end_valid: bool[] the end point (and the start) lie inside the volume.
    """
    leaf = cfg.leaf
    size = jnp.asarray(cfg.size, jnp.float32)
    shape = jnp.asarray(cfg.grid_shape, jnp.int32)
    pos_dir = d > 0
    neg_dir = d < 0
    moving = pos_dir | neg_dir
    safe_d = jnp.where(moving, d, 1.0)
    # Where the ray leaves the box [0, size) (the drone is inside it).
    t_wall = jnp.where(pos_dir, (size - pos) / safe_d, jnp.where(neg_dir, -pos / safe_d, jnp.inf))
    seg = jnp.clip(jnp.minimum(length, jnp.min(t_wall)), 0.0, None)
    i0 = leaf_index(pos, leaf)  # [3]
    step = pos_dir.astype(jnp.int32) - neg_dir.astype(jnp.int32)  # [3]
    k = jnp.arange(cfg.planes_per_axis, dtype=jnp.float32)[None, :]  # [1, P]
    i0f = i0.astype(jnp.float32)[:, None]
    planes = jnp.where(pos_dir[:, None], (i0f + 1.0 + k) * leaf, (i0f - k) * leaf)  # [3, P]
    t = jnp.where(moving[:, None], (planes - pos[:, None]) / safe_d[:, None], jnp.inf)
    # before[a, k, b, k']: plane (b, k') is crossed no later than plane (a, k); an equal-t plane of
    # an axis b <= a counts, so along a itself the count is k + 1.
    ta = t[:, :, None, None]
    tb = t[None, None, :, :]
    axis_le = jnp.arange(3)[None, None, :, None] <= jnp.arange(3)[:, None, None, None]
    before = (tb < ta) | ((tb == ta) & axis_le)
    # Summed slice by slice: a reduction over this short last axis is written out as int32
    # arrays and reduced slowly on XLA CPU; P adds fuse into the consumer.
    n_crossed = before[..., 0].astype(jnp.int32)  # [3, P, 3]
    for j in range(1, before.shape[3]):
        n_crossed = n_crossed + before[..., j]
    idx = i0[None, None, :] + step[None, None, :] * n_crossed  # [3, P, 3]
    in_grid = jnp.all((idx >= 0) & (idx < shape), axis=-1)
    valid = (t < seg) & in_grid  # [3, P]
    idx = jnp.concatenate([i0[None], idx.reshape(-1, 3)], axis=0)
    # A drone outside the volume (the env keeps it inside) marks nothing.
    start_in = _inside(pos, cfg)
    valid = jnp.concatenate([(seg > 0)[None], valid.reshape(-1)]) & start_in
    end = pos + length * d
    end_idx = jnp.clip(leaf_index(end, leaf), 0, shape - 1)
    return idx, valid, end_idx, _inside(end, cfg) & start_in


def octree_update(
    state: OctreeState,
    pos: jax.Array,
    ray_dirs: jax.Array,
    ray_dist: jax.Array,
    ray_hit: jax.Array,
    max_dist: jax.Array | float,
    cfg: OctreeConfig,
) -> tuple[OctreeState, jax.Array]:
    """Add one decision's panoramic scan to the octree.

    Each ray marks the leaves its segment crosses as EMPTY and its end leaf as SCAN_POINT (it hit
    a surface at ``ray_dist``; the end point is pushed ``hit_offset`` into the surface) or
    OUT_OF_RANGE (no hit: it ends at ``max_dist``); the drone's own leaf becomes VISITED. States
    combine by precedence (a maximum). Every leaf a ray's segment touches, end leaf included, gets
    one more hit (mbaske ``OctreeNode.Intersect``). Parts of a ray outside the scene volume mark
    nothing, and a drone outside it marks nothing at all (the env keeps it inside). Segment
    lengths are clipped to ``cfg.max_ray_length``.

    Args:
        state: the env's octree.
        pos: f32[3] drone position (ray origin), metres.
        ray_dirs: f32[R, 3] unit ray directions in the world frame, R = cfg.num_rays.
        ray_dist: f32[R] distance to the first hit (ignored where ``ray_hit`` is false).
        ray_hit: bool[R] the ray hit something within range.
        max_dist: f32[] range of a ray that hit nothing (normally ``cfg.look_radius``).
        cfg: static octree config.

    Returns:
        (new state, n_new): n_new is i32[], the number of leaves that became known (left
        UNKNOWN) in this update; R_OCT counts them.
    """
    pos = jnp.asarray(pos, jnp.float32)
    ray_dirs = jnp.asarray(ray_dirs, jnp.float32)
    n_leaves = cfg.num_leaves
    length = jnp.where(ray_hit, ray_dist + cfg.hit_offset, max_dist)
    length = jnp.clip(length.astype(jnp.float32), 0.0, cfg.max_ray_length)

    idx, valid, end_idx, end_valid = jax.vmap(_ray_leaves, (None, 0, 0, None))(
        pos, ray_dirs, length, cfg
    )  # [R, S, 3], [R, S], [R, 3], [R]
    flat = _flat(idx, cfg)  # [R, S]
    end_flat = _flat(end_idx, cfg)  # [R]
    # The end leaf is normally the last crossed leaf; count its hit once.
    end_extra = end_valid & ~jnp.any(valid & (flat == end_flat[:, None]), axis=1)

    drone_in = _inside(pos, cfg)
    drone_flat = _flat(jnp.clip(leaf_index(pos, cfg.leaf), 0, np.array(cfg.grid_shape) - 1), cfg)

    end_code = jnp.where(ray_hit, SCAN_POINT, OUT_OF_RANGE)
    mark_idx = jnp.concatenate([flat.reshape(-1), end_flat, drone_flat[None]])
    mark_code = jnp.concatenate(
        [jnp.full((flat.size,), EMPTY), end_code, jnp.full((1,), VISITED)]
    ).astype(jnp.uint8)
    mark_ok = jnp.concatenate([valid.reshape(-1), end_valid, drone_in[None]])
    # Out-of-volume marks go to index n_leaves, which mode="drop" discards.
    mark_idx = jnp.where(mark_ok, mark_idx, n_leaves)

    old = state.leaf.reshape(-1)
    new = old.at[mark_idx].max(mark_code, mode="drop")

    hit_idx = jnp.concatenate([flat.reshape(-1), end_flat])
    hit_ok = jnp.concatenate([valid.reshape(-1), end_extra])
    hits = state.hits.reshape(-1).at[jnp.where(hit_ok, hit_idx, n_leaves)].add(1, mode="drop")

    scan_ok = end_valid & ray_hit
    scan = state.scan.reshape(-1).at[jnp.where(scan_ok, end_flat, n_leaves)].set(True, mode="drop")

    n_new = jnp.sum((old == UNKNOWN) & (new != UNKNOWN), dtype=jnp.int32)
    shape = cfg.grid_shape
    return (
        OctreeState(leaf=new.reshape(shape), hits=hits.reshape(shape), scan=scan.reshape(shape)),
        n_new,
    )


def _window(cfg: OctreeConfig) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """Static window (half width h, size W per axis) that holds every leaf the look sphere keeps.

    A leaf counts when ``|c - p|^2 - halfdiag^2 <= r^2`` (mbaske ``GetLeafNodesAt``). A leaf m
    leaves away from the drone's leaf along one axis has ``|c - p| >= (m - 1/2) leaf`` there, so
    ``m <= sqrt(r^2 + halfdiag^2) / leaf + 1/2`` bounds the leaves to look at.
    """
    reach = math.sqrt(cfg.look_radius**2 + 3.0 * (cfg.leaf / 2.0) ** 2)
    h = int(math.floor(reach / cfg.leaf + 0.5))
    size = tuple(min(n, 2 * h + 1) for n in cfg.grid_shape)
    return (h, h, h), size


def octree_obs(state: OctreeState, pos: jax.Array, yaw: jax.Array, cfg: OctreeConfig) -> jax.Array:
    """The 17 octree observations of mbaske's drone (``DroneData.StepUpdate``, ``DroneAgent``).

    Over the known leaves whose centre c satisfies ``|c - p|^2 - halfdiag^2 <= r^2`` (r = look
    radius, halfdiag = sqrt(3) leaf / 2; mbaske's "close enough" sphere test), grouped by the octant
    of ``c - p`` in the drone's yaw frame, per octant o:

    * node density: ``2 * n_o * leaf^3 / (4/3 pi r^3 / 8) - 1`` (leaf volume over 1/8 sphere);
    * intersect ratio: with ``q = n_o / max(1, hits_o)`` (leaves over accumulated ray hits),
      ``q - 1`` if q < 1 (more hits than leaves) else ``(1 - 1/q)^2``; 0 when ``n_o = 0``.

    Octant index, as mbaske's ``DroneData.GetOctant`` in Unity axes (x right, y up, z forward):
    ``(right > 0) + 2 (up > 0) + 4 (forward > 0)``, with forward = (cos yaw, sin yaw, 0),
    right = (sin yaw, -cos yaw, 0), up = +z.

    Args:
        state: the env's octree.
        pos: f32[3] drone position, metres.
        yaw: f32[] drone yaw about +z, radians.
        cfg: static octree config.

    Returns:
        f32[17]: [look radius (normalized), node density x 8, intersect ratio x 8].
    """
    pos = jnp.asarray(pos, jnp.float32)
    leaf = cfg.leaf
    r = cfg.look_radius
    half_diag2 = 3.0 * (leaf / 2.0) ** 2
    half, win = _window(cfg)
    grid = np.array(cfg.grid_shape)
    ip = jnp.clip(leaf_index(pos, leaf), 0, grid - 1)
    start = jnp.clip(ip - np.array(half), 0, grid - np.array(win))
    w_leaf = jax.lax.dynamic_slice(state.leaf, start, win)
    w_hits = jax.lax.dynamic_slice(state.hits, start, win)

    axes = [(start[a] + jnp.arange(win[a]) + 0.5) * leaf - pos[a] for a in range(3)]
    ox, oy, oz = jnp.meshgrid(*axes, indexing="ij")  # offsets leaf centre - drone, [Wx, Wy, Wz]
    keep = (ox * ox + oy * oy + oz * oz - half_diag2 <= r * r) & (w_leaf != UNKNOWN)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    forward = c * ox + s * oy
    right = s * ox - c * oy
    octant = (right > 0).astype(jnp.int32) + 2 * (oz > 0) + 4 * (forward > 0)
    sel = (octant[..., None] == jnp.arange(NUM_OCTANTS)) & keep[..., None]  # [Wx, Wy, Wz, 8]
    counts = jnp.sum(sel, axis=(0, 1, 2)).astype(jnp.float32)
    hits = jnp.sum(jnp.where(sel, w_hits[..., None], 0), axis=(0, 1, 2)).astype(jnp.float32)

    partial_volume = (4.0 / 3.0) * math.pi * r**3 / NUM_OCTANTS
    density = counts * (leaf**3) / partial_volume * 2.0 - 1.0
    if cfg.clip_obs:
        density = jnp.clip(density, -1.0, 1.0)
    q = counts / jnp.maximum(1.0, hits)
    q_safe = jnp.where(q > 0, q, 1.0)
    ratio = jnp.where(q < 1.0, q - 1.0, (1.0 - 1.0 / q_safe) ** 2)
    ratio = jnp.where(counts > 0, ratio, 0.0)
    look = min(1.0, 2.0 * r / cfg.look_radius_norm_max - 1.0)
    return jnp.concatenate([jnp.full((1,), look, jnp.float32), density, ratio]).astype(jnp.float32)


def octree_levels(leaf: jax.Array) -> tuple[jax.Array, ...]:
    """The coarser octree levels of a leaf grid, by max pooling by 2 (the region nodes).

    A region node's value is the highest-precedence state of the leaves under it, so ``> 0``
    means "some leaf below is known" (any pooling). Odd axes are padded with UNKNOWN.

    Args:
        leaf: uint8[NX, NY, NZ] leaf states.

    Returns:
        Levels from the first coarser one, ``uint8[ceil(NX/2), ceil(NY/2), ceil(NZ/2)]``, down to
        the root ``uint8[1, 1, 1]``. Empty when the leaf grid is already 1 x 1 x 1.
    """
    levels = []
    g = leaf
    while max(g.shape) > 1:
        pad = [(0, s % 2) for s in g.shape]
        g = jnp.pad(g, pad)
        nx, ny, nz = (s // 2 for s in g.shape)
        g = g.reshape(nx, 2, ny, 2, nz, 2).max(axis=(1, 3, 5))
        levels.append(g)
    return tuple(levels)


# ---- metrics (per env; the env vmaps) ------------------------------------------------------------


def leaves_known(state: OctreeState) -> jax.Array:
    """i32[] leaves not UNKNOWN."""
    return jnp.sum(state.leaf != UNKNOWN, dtype=jnp.int32)


def leaves_visited(state: OctreeState) -> jax.Array:
    """i32[] leaves the drone has been in."""
    return jnp.sum(state.leaf == VISITED, dtype=jnp.int32)


def scan_leaves(state: OctreeState) -> jax.Array:
    """i32[] leaves holding a scan point (a ray hit a surface there), visited or not."""
    return jnp.sum(state.scan, dtype=jnp.int32)


def explored_fraction(state: OctreeState) -> jax.Array:
    """f32[] known leaves / all leaves (x 100 for "% explored")."""
    return leaves_known(state).astype(jnp.float32) / state.leaf.size


def visited_fraction(state: OctreeState) -> jax.Array:
    """f32[] visited leaves / all leaves (x 100 for the thesis' "leaf nodes visited %")."""
    return leaves_visited(state).astype(jnp.float32) / state.leaf.size


def visited_volume(state: OctreeState, cfg: OctreeConfig) -> tuple[jax.Array, jax.Array]:
    """Visited volume two ways.

    Returns:
        (true_m3, thesis_figure): f32[] visited leaves x leaf^3 (cubic metres), and visited leaves
        x leaf edge, the figure the thesis' tables print as "Visited Volume (m^3)" (for example
        octree-4: 87.16 leaves -> 348).
    """
    n = leaves_visited(state).astype(jnp.float32)
    return n * cfg.leaf**3, n * cfg.leaf


def _lower_half_weights(cfg: OctreeConfig) -> np.ndarray:
    """f32[NX, NY, NZ] volume (m^3) of each leaf inside the lower half of the scene volume."""

    def overlap(n: int, hi: float) -> np.ndarray:
        lo_edge = np.arange(n) * cfg.leaf
        return np.clip(np.minimum(lo_edge + cfg.leaf, hi) - lo_edge, 0.0, None)

    sx, sy, sz = cfg.size
    nx, ny, nz = cfg.grid_shape
    w = np.einsum("i,j,k->ijk", overlap(nx, sx), overlap(ny, sy), overlap(nz, sz / 2.0))
    return w.astype(np.float32)


def lower_half_coverage(state: OctreeState, cfg: OctreeConfig, visited: bool = False) -> jax.Array:
    """Covered share of the lower half of the scene volume (z < sz / 2), by volume.

    Each leaf weighs the volume it shares with the lower half (a leaf straddling z = sz / 2 counts
    partly), so the result is the covered fraction of that volume at leaf resolution. DARPA
    env-goal scores this.

    Args:
        state: the env's octree.
        cfg: static octree config.
        visited: count only visited leaves instead of all known ones (static).

    Returns:
        f32[] in [0, 1].
    """
    w = jnp.asarray(_lower_half_weights(cfg))
    covered = (state.leaf == VISITED) if visited else (state.leaf != UNKNOWN)
    return jnp.sum(jnp.where(covered, w, 0.0)) / float(_lower_half_weights(cfg).sum())
