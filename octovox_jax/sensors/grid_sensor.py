"""The spherical grid sensor (thesis §3.3.2, mbaske's 3D grid sensor) as a vmapped ray fan.

Cells of ``cell_arc`` degrees over a longitude and latitude range, one ray through each cell
centre, turned by the drone's yaw only. Image f32[H, W, 4]: row 0 is the northernmost latitude,
column 0 the leftmost longitude (longitude grows clockwise seen from above); channels 0 boundary,
1 obstacle (distance coded: near 1, far 0), 2 unscanned object voxel (zero without voxel vision),
3 object. ``sampling="projected"`` (the default) also projects every active object's voxels into
their cells, so objects narrower than a cell stay visible; ``"centre"`` is the bare fan.
docs/sensors.md gives the geometry, docs/grid-sensor.md the projection's design and measurements.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from octovox_jax.scenes.bank import BOUNDARY, OBJECT0, OBSTACLE, SceneBank
from octovox_jax.sensors.batching import skip_idle
from octovox_jax.sensors.raycast import RayAccel, RayConfig, cast_rays, materialize

CHANNELS = ("boundary", "obstacle", "voxel", "object")
SAMPLING = ("centre", "projected")


@dataclasses.dataclass(frozen=True)
class GridSensorConfig:
    """Static grid-sensor settings (defaults).

    Attributes:
        variant: "panoramic" (360 x +-81 deg) or "smallcam" (a forward camera ``smallcam_fov`` wide,
            same latitudes and cell arc).
        cell_arc: degrees per cell.
        lat_north: degrees above the horizon covered.
        lat_south: degrees below the horizon covered.
        smallcam_fov: horizontal field of view of the smallcam variant in degrees.
        min_range: metres; hits nearer than this read as fully near (proximity 1).
        max_range: metres; None means the scene's ``sensor_radius``.
        distance_weight: mbaske's normalization curvature (< 1 weighted, 1 linear).
        voxel_channel: whether the agent sees unscanned voxels (voxel channel all zero otherwise).
        sampling: "projected" (centre rays plus every object voxel projected into its cell, so
            objects and voxels smaller than a cell register; docs/grid-sensor.md) or "centre" (one
            ray per cell only, kept for ablations).
        depth_tolerance: projected sampling only: how far (in the object's voxel edges) a voxel
            centre may lie behind its cell ray's first hit and still register. A voxel centre
            lies 0.5 to 0.87 edges behind the face a ray enters, and neighbours on a surface
            seen obliquely lie further; 2.0 (with ``backface_cos`` 0) was the best trade in the
            trimesh-oracle sweep of docs/grid-sensor.md.
        backface_cos: projected sampling only: a voxel does not register when the cosine between
            its outward normal (``RayAccel.asset_normal``, the mean direction to its empty
            neighbours) and the view ray exceeds this: its own object hides it. None turns the test
            off; 0 (normal facing away at all) from the oracle sweep in docs/grid-sensor.md.
        ray: ray-caster settings for the fan.
    """

    variant: str = "panoramic"
    cell_arc: float = 6.0
    lat_north: float = 81.0
    lat_south: float = 81.0
    smallcam_fov: float = 55.0
    min_range: float = 1.0
    max_range: float | None = None
    distance_weight: float = 0.75
    voxel_channel: bool = True
    sampling: str = "projected"
    depth_tolerance: float = 2.0
    backface_cos: float | None = 0.0
    ray: RayConfig = RayConfig()

    def __post_init__(self):
        if self.variant not in ("panoramic", "smallcam"):
            raise ValueError(f"unknown grid-sensor variant {self.variant!r}: panoramic, smallcam")
        if self.sampling not in SAMPLING:
            raise ValueError(f"unknown grid-sensor sampling {self.sampling!r}: centre, projected")
        if not self.depth_tolerance >= 0:
            raise ValueError(f"depth_tolerance must be >= 0 voxel edges: {self.depth_tolerance}")

    @property
    def lon_angle(self) -> float:
        """Half the horizontal field of view in degrees."""
        return 180.0 if self.variant == "panoramic" else self.smallcam_fov / 2

    @property
    def n_lon(self) -> int:
        """Number of longitude cells (columns)."""
        return max(1, math.ceil(2 * self.lon_angle / self.cell_arc - 1e-9))

    @property
    def n_lat(self) -> int:
        """Number of latitude cells (rows)."""
        return max(1, math.ceil((self.lat_north + self.lat_south) / self.cell_arc - 1e-9))

    @property
    def shape(self) -> tuple[int, int, int]:
        """(n_lat, n_lon, 4) of the grid observation."""
        return (self.n_lat, self.n_lon, len(CHANNELS))

    def cell_angles(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre latitudes (north first) and longitudes in degrees.

        Returns:
            (lat float64[n_lat], lon float64[n_lon]).
        """
        lon_pad = (self.n_lon * self.cell_arc - 2 * self.lon_angle) / 2
        lat_pad = (self.n_lat * self.cell_arc - self.lat_north - self.lat_south) / 2
        lon = -self.lon_angle - lon_pad + self.cell_arc * (np.arange(self.n_lon) + 0.5)
        lat = self.lat_north + lat_pad - self.cell_arc * (np.arange(self.n_lat) + 0.5)
        return lat, lon

    def body_dirs(self) -> np.ndarray:
        """Unit ray directions in the drone's yaw frame (x forward, y left, z up).

        Returns:
            float32[n_lat * n_lon, 3], row-major over (lat, lon).
        """
        lat, lon = np.deg2rad(self.cell_angles()[0]), np.deg2rad(self.cell_angles()[1])
        la, lo = np.meshgrid(lat, lon, indexing="ij")
        # Longitude grows clockwise (to the right), i.e. toward -y in the z-up right-handed frame.
        dirs = np.stack([np.cos(la) * np.cos(lo), -np.cos(la) * np.sin(lo), np.sin(la)], -1)
        return dirs.reshape(-1, 3).astype(np.float32)


@struct.dataclass
class GridReading:
    """One grid-sensor reading."""

    grid: jax.Array  # float32[n_lat, n_lon, 4] channels (boundary, obstacle, voxel, object)
    dist: jax.Array  # float32[n_lat, n_lon] metres to the first hit (max range: nothing)
    code: jax.Array  # int32[n_lat, n_lon] material codes (raycast.RayHit.code)
    obj: jax.Array  # int32[n_lat, n_lon] object slot hit, -1 otherwise
    vox: jax.Array  # int32[n_lat, n_lon] object voxel hit, -1 otherwise


def proximity(dist: jax.Array, min_range: float, max_range, weight: float) -> jax.Array:
    """mbaske's distance coding: 1 near, 0 far.

    Normalized distance n = clamp01((dist - min) / (max - min)) (``DetectionConstraint3D``), then
    with weight w < 1 the curve 1 - n / (w + |n|) * (w + 1) (``DistanceNormalization.Sigmoid``,
    mbaske/grid-sensor Assets/Scripts/Sensors/Grid/Basic/Encoding/DistanceNormalization.cs), else
    the linear 1 - n.

    Args:
        dist: float32[...] metres.
        min_range: metres.
        max_range: metres (float or traced scalar).
        weight: curvature w.

    Returns:
        float32[...] proximity in [0, 1].
    """
    n = jnp.clip((dist - min_range) / (max_range - min_range), 0.0, 1.0)
    if weight < 1:
        return 1.0 - n / (weight + jnp.abs(n)) * (weight + 1.0)
    return 1.0 - n


def fan_dirs(yaw: jax.Array, cfg: GridSensorConfig) -> jax.Array:
    """World directions of the fan for a drone yaw (radians about +z).

    Returns:
        float32[n_lat * n_lon, 3].
    """
    body = jnp.asarray(cfg.body_dirs())
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, y = body[:, 0], body[:, 1]
    return jnp.stack([c * x - s * y, s * x + c * y, body[:, 2]], -1)


# Largest int32: the key of a voxel that does not register (projected sampling).
_NO_KEY = 2**31 - 1
# Bit of a projected key that marks a voxel outside the voxel channel (scanned, or no vision), so
# that a cell's minimum key is an unscanned voxel whenever one registers there.
_SEEN_BIT = 30


# Abramowitz & Stegun 4.4.49: atan(a) = a * P(a^2) on [0, 1], |error| <= 2e-8 rad.
_ATAN_COEF = (
    0.9999993329,
    -0.3332985605,
    0.1994653599,
    -0.1390853351,
    0.0964200441,
    -0.0559098861,
    0.0218612288,
    -0.0040540580,
)


def _atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """arctan2 from a polynomial: XLA CPU calls libm per element for jnp.arctan2 (several times
    slower than these vectorized multiply-adds); 1e-7 rad is far below a 6-degree cell."""
    ax, ay = jnp.abs(x), jnp.abs(y)
    a = jnp.minimum(ax, ay) / jnp.maximum(jnp.maximum(ax, ay), 1e-30)
    s = a * a
    p = _ATAN_COEF[-1]
    for c in _ATAN_COEF[-2::-1]:
        p = p * s + c
    r = a * p
    r = jnp.where(ay > ax, math.pi / 2 - r, r)
    r = jnp.where(x < 0, math.pi - r, r)
    return jnp.where(y < 0, -r, r)


def _cell_of(rel_x, rel_y, rel_z, dist, cos, sin, cfg: GridSensorConfig):
    """Grid cell (row-major over (lat, lon)) of world offsets from the sensor; -1 off the grid.

    Args:
        rel_x, rel_y, rel_z: float32[...] world offsets of points from the sensor.
        dist: float32[...] their lengths.
        cos, sin: cosine and sine of the drone yaw.
        cfg: static sensor settings.

    Returns:
        int32[...] cell index in [0, n_lat * n_lon), or -1 outside the covered angles.
    """
    # Into the yaw frame (x forward, y left), the inverse of fan_dirs' rotation.
    x = cos * rel_x + sin * rel_y
    y = cos * rel_y - sin * rel_x
    lon = jnp.degrees(_atan2(-y, x))  # grows to the right, as the fan's longitudes
    lat_c, lon_c = cfg.cell_angles()
    lon0 = float(lon_c[0]) - cfg.cell_arc / 2  # left edge of column 0
    col = jnp.floor((lon - lon0) / cfg.cell_arc).astype(jnp.int32)
    if cfg.n_lon * cfg.cell_arc >= 360.0:  # a full circle: lon = +180 is column 0's left edge
        col = jnp.clip(col, 0, cfg.n_lon - 1)
    # The row counts the row bottoms above the point, compared as sines of latitude: a few
    # vectorized compares, where an arctangent of (z, horizontal distance) measured 5x slower.
    sin_lat = rel_z / jnp.maximum(dist, 1e-9)
    bottoms = np.sin(np.deg2rad(lat_c - cfg.cell_arc / 2))
    top = float(np.sin(np.deg2rad(min(lat_c[0] + cfg.cell_arc / 2, 90.0))))
    row = jnp.zeros(sin_lat.shape, jnp.int32)
    for edge in bottoms[:-1]:
        row = row + (sin_lat < float(edge)).astype(jnp.int32)
    inside = (col >= 0) & (col < cfg.n_lon) & (sin_lat <= top) & (sin_lat >= float(bottoms[-1]))
    return jnp.where(inside, row * cfg.n_lon + col, -1)


def project_voxels(
    bank: SceneBank,
    accel: RayAccel,
    layout: jax.Array,
    pos: jax.Array,
    yaw: jax.Array,
    scanned: jax.Array,
    active: jax.Array,
    ray_dist: jax.Array,
    max_range,
    cfg: GridSensorConfig,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """The nearest registering object voxel of every cell (projected sampling).

    A voxel registers in the cell its centre projects into when its object slot is active, it is
    a real voxel, it lies within ``max_range`` and at most ``cfg.depth_tolerance`` voxel edges
    behind the cell ray's first hit. Each voxel gets one int32 key (seen flag, quantized distance,
    slot-voxel index) and one scatter-min per env picks, per cell, the nearest unscanned voxel if
    any registers, else the nearest voxel: one scatter over K * V updates, the cheapest reduction
    over cells on XLA CPU (docs/grid-sensor.md). Batched on XLA CPU, the envs with no live voxel
    within range skip the projection (``batching.skip_idle``); elsewhere every env computes it.

    Args:
        bank: shared scene bank.
        accel: ``raycast.build_ray_accel(bank)`` (voxel normals for the back-face test).
        layout: int32[] layout index.
        pos: float32[3] sensor position.
        yaw: float32[] drone yaw.
        scanned: bool[K, V] voxels already scanned.
        active: bool[K] visible object slots.
        ray_dist: float32[R] first-hit distance of each cell's centre ray (R = n_lat * n_lon).
        max_range: metres (a Python number, or an unbatched traced scalar).
        cfg: static sensor settings.

    Returns:
        (registered bool[R], unscanned bool[R] an unscanned voxel registered (and voxel vision is
        on), obj int32[R] slot, vox int32[R] voxel, dist float32[R] metres to that voxel's
        centre); where nothing registers obj and vox are -1 and dist 0.
    """
    _key_levels(scanned.size)

    def work(bank, accel, layout, pos, yaw, scanned, active, ray_dist):
        return _project(bank, accel, layout, pos, yaw, scanned, active, ray_dist, max_range, cfg)

    def busy(bank, accel, layout, pos, yaw, scanned, active, ray_dist):
        rows = _voxel_rows(bank, accel, layout, pos, scanned, active)
        return jnp.any(rows.real & (rows.d <= max_range))

    def idle(bank, accel, layout, pos, yaw, scanned, active, ray_dist):
        none = jnp.zeros(ray_dist.shape, bool)
        minus = jnp.full(ray_dist.shape, -1, jnp.int32)
        return none, none, minus, minus, jnp.zeros(ray_dist.shape, jnp.float32)

    return skip_idle(work, busy, idle)(bank, accel, layout, pos, yaw, scanned, active, ray_dist)


def _key_levels(n_key: int) -> int:
    """Distance levels of a projected key for K * V = ``n_key`` voxel slots (at least 1024)."""
    levels = (1 << _SEEN_BIT) // n_key
    if levels < 1024:
        limit = (1 << _SEEN_BIT) // 1024
        raise ValueError(f"projected sampling needs K * V <= {limit}, got {n_key}")
    return levels


@struct.dataclass
class _VoxelRows:
    """The voxels one projection examines, packed or padded (``RayAccel.pack_*``)."""

    flat: jax.Array | None  # int32[N] slot * V + voxel, -1 for padding (packed only)
    real: jax.Array  # bool[N] or bool[K, V]: a real voxel of a live slot
    tol: jax.Array  # metres of depth tolerance (per voxel, or [K, 1])
    seen: jax.Array  # bool: already scanned
    rel: tuple[jax.Array, jax.Array, jax.Array]  # offsets of the voxel centres from the sensor
    d: jax.Array  # their lengths


def _voxel_rows(bank, accel, layout, pos, scanned, active, tolerance: float = 0.0) -> _VoxelRows:
    """The examined voxels' flags and offsets from the sensor at ``pos``."""
    n_vox = scanned.shape[1]
    live = active & (bank.obj_class[layout] >= 0)  # [K]
    if accel.pack_index.shape[-1] > 0:
        # The layout's real voxels only (RayAccel.pack_*), in flat (slot, voxel) order.
        flat = accel.pack_index[layout]  # [N], -1: padding
        safe = jnp.maximum(flat, 0)
        real = (flat >= 0) & live[safe // n_vox]
        tol = tolerance * accel.pack_pitch[layout]  # [N] metres
        seen = scanned.reshape(-1)[safe]
        vx, vy, vz = (accel.pack_pos[layout, a] for a in range(3))  # [N] each
    else:
        flat = None
        vox = bank.vox_pos[layout]  # [K, V, 3]
        real = bank.vox_valid[layout] & live[:, None]
        tol = tolerance * bank.asset_pitch[bank.obj_asset[layout]][:, None]  # [K, 1] metres
        seen = scanned
        vx, vy, vz = vox[..., 0], vox[..., 1], vox[..., 2]
    rx, ry, rz = vx - pos[0], vy - pos[1], vz - pos[2]
    d = jnp.sqrt(rx * rx + ry * ry + rz * rz)
    return _VoxelRows(flat=flat, real=real, tol=tol, seen=seen, rel=(rx, ry, rz), d=d)


def _project(bank, accel, layout, pos, yaw, scanned, active, ray_dist, max_range, cfg):
    """``project_voxels`` for one env, computed whatever its distance to the objects."""
    n_obj, n_vox = scanned.shape
    n_key = n_obj * n_vox
    levels = _key_levels(n_key)
    rows = _voxel_rows(bank, accel, layout, pos, scanned, active, cfg.depth_tolerance)
    packed = rows.flat is not None
    (rx, ry, rz), d = rows.rel, rows.d
    cell = _cell_of(rx, ry, rz, d, jnp.cos(yaw), jnp.sin(yaw), cfg)
    if cfg.backface_cos is not None:
        # A voxel whose outward normal faces away is behind its own object's surface; the centre
        # ray cannot tell when it misses a sub-cell object (docs/grid-sensor.md).
        if packed:
            nx, ny, nz = (accel.pack_normal[layout, a] for a in range(3))  # [N] world frame
            facing = nx * rx + ny * ry + nz * rz
        else:
            asset = bank.obj_asset[layout]
            nrm = accel.asset_normal[asset]  # [K, V, 3] local frame
            yaw_k = bank.obj_yaw[layout][:, None]
            c_k, s_k = jnp.cos(yaw_k), jnp.sin(yaw_k)
            facing = (
                (c_k * nrm[..., 0] - s_k * nrm[..., 1]) * rx
                + (s_k * nrm[..., 0] + c_k * nrm[..., 1]) * ry
                + nrm[..., 2] * rz
            )
        # rel points from the sensor to the voxel: a voxel facing the sensor has facing < 0.
        front = facing <= cfg.backface_cos * d
    else:
        front = True
    # Everything but the depth test written out once, so that the per-voxel geometry (the angle
    # polynomials, the layout's voxel rows) has a single consumer: XLA CPU would otherwise redo
    # it, or copy the rows out per env, for each consumer.
    cell, d, near = materialize((cell, d, front & (cell >= 0) & rows.real & (d <= max_range)))
    ok = near & (d <= ray_dist[jnp.maximum(cell, 0)] + rows.tol)
    seen = rows.seen | (not cfg.voxel_channel)
    dq = jnp.minimum(jnp.floor(d * (levels / max_range)).astype(jnp.int32), levels - 1)
    # Ties in distance go to the lower flat index in both layouts (the packed order is the flat
    # order), so the packed and padded projections pick the same voxel.
    index = jnp.arange(d.size, dtype=jnp.int32).reshape(d.shape)
    key = (seen.astype(jnp.int32) << _SEEN_BIT) | (dq * n_key + index)
    key = jnp.where(ok, key, _NO_KEY).reshape(-1)
    n_cells = ray_dist.shape[0]
    dst = jnp.where(ok, cell, n_cells).reshape(-1)
    best = jnp.full(n_cells, _NO_KEY, jnp.int32).at[dst].min(key, mode="drop")
    registered = best < _NO_KEY
    unscanned = best < (1 << _SEEN_BIT)
    at = jnp.where(registered, (best & ((1 << _SEEN_BIT) - 1)) % n_key, 0)
    dist = jnp.where(registered, d.reshape(-1)[at], 0.0)
    idx = jnp.maximum(rows.flat[at], 0) if packed else at
    obj = jnp.where(registered, idx // n_vox, -1)
    vox = jnp.where(registered, idx % n_vox, -1)
    return registered, unscanned, obj, vox, dist


def grid_sensor(
    bank: SceneBank,
    accel: RayAccel,
    layout: jax.Array,
    pos: jax.Array,
    yaw: jax.Array,
    scanned: jax.Array,
    active: jax.Array,
    cfg: GridSensorConfig = GridSensorConfig(),
) -> GridReading:
    """Reads the grid sensor of one drone (vmap over envs).

    Args:
        bank: shared scene bank.
        accel: ``raycast.build_ray_accel(bank)``.
        layout: int32[] layout index.
        pos: float32[3] sensor position (the drone's centre).
        yaw: float32[] drone yaw (radians about +z).
        scanned: bool[K, V] voxels already scanned.
        active: bool[K] visible object slots.
        cfg: static sensor settings.

    Returns:
        GridReading with grid float32[n_lat, n_lon, 4].
    """
    max_range = bank.info.sensor_radius if cfg.max_range is None else cfg.max_range
    body = jnp.asarray(cfg.body_dirs())  # a constant table; cast_rays turns it by yaw in its loops
    hit = cast_rays(bank, accel, layout, pos, body, max_range, active, cfg.ray, yaw=yaw)
    shape = (cfg.n_lat, cfg.n_lon)
    prox = proximity(hit.dist, cfg.min_range, max_range, cfg.distance_weight)
    ray_obj = hit.code >= OBJECT0
    if cfg.voxel_channel:
        n_vox = scanned.shape[1]
        seen = scanned.reshape(-1)[jnp.maximum(hit.obj, 0) * n_vox + jnp.maximum(hit.vox, 0)]
        voxel = ray_obj & ~seen
    else:
        voxel = jnp.zeros_like(ray_obj)
    dist, code, obj, vox = hit.dist, hit.code, hit.obj, hit.vox
    if cfg.sampling == "projected" and scanned.shape[0] > 0:
        reg, unscanned, p_obj, p_vox, p_dist = project_voxels(
            bank, accel, layout, pos, yaw, scanned, active, hit.dist, max_range, cfg
        )
        # The ray's own object hit is exact and wins; elsewhere a registered voxel makes the cell
        # that object at the voxel's distance. Boundary/obstacle channels stay the ray's.
        take = reg & ~ray_obj
        dist = jnp.where(take, p_dist, dist)
        code = jnp.where(take, OBJECT0 + p_obj, code)
        obj = jnp.where(take, p_obj, obj)
        vox = jnp.where(take, p_vox, vox)
        voxel = voxel | unscanned
    is_obj = code >= OBJECT0
    # Channel-major stack then one transpose: cheaper on XLA CPU than interleaving 4 channels.
    grid = jnp.stack(
        [
            jnp.where(hit.code == BOUNDARY, prox, 0.0),
            jnp.where(hit.code == OBSTACLE, prox, 0.0),
            voxel.astype(jnp.float32),
            is_obj.astype(jnp.float32),
        ]
    ).T
    return GridReading(
        grid=grid.reshape(*shape, len(CHANNELS)),
        dist=dist.reshape(shape),
        code=code.reshape(shape),
        obj=obj.reshape(shape),
        vox=vox.reshape(shape),
    )
