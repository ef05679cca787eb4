"""Which surface voxels of an asset the scanner can ever see from a pose the drone can reach.

Some surface voxels sit where no line of sight from a reachable pose arrives (under a pot's rim,
between a sheep's legs): the env marks them as scanned at reset and leaves them out of every
count, so that "every voxel scanned" is reachable. The rule is the scanner's own visibility and
reach test over a lattice of drone poses per asset (placement-free collision clearance, ground
only; obstacles are not modelled), cast in rounds that only test the voxels not yet seen. Results
are cached on disk per asset. docs/sensors.md states the rule in full.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from octovox_jax.physics.config import DroneConfig
from octovox_jax.scenes import voxelize
from octovox_jax.scenes.bank import SceneBank, SceneInfo
from octovox_jax.sensors.raycast import RayConfig, build_ray_accel, cast_rays
from octovox_jax.sensors.scanner import ScannerConfig

# Bump when the rule's output changes for the same inputs, so old cache files are not reused.
VISIBILITY_VERSION = 1
# Pairs (pose, voxel) per kernel call: one compile, padding the last call of a round.
_BATCH = 8192


@dataclasses.dataclass(frozen=True)
class VisibilityConfig:
    """Settings of the rule (all enter the cache key).

    Attributes:
        spacing: pose lattice step in metres (x, y and z).
        min_height: lowest drone centre height in metres (the capsule's half height).
        radius: drone capsule radius in metres.
        half_segment: half-length of the capsule's inner segment in metres.
        world_pitch: the world occupancy pitch the collisions are tested against, metres (the
            clearance bound grows with it: 1.0 covers every shipped scene).
        variant, diameter, ahead, big_range, big_half_lat, los_tolerance: the scanner's settings.
        coarse_iters, fine_iters: the scanner ray caster's march steps (``ScannerConfig.ray``).
    """

    spacing: float = 0.25
    min_height: float = 0.75
    radius: float = 0.4
    half_segment: float = 0.35
    world_pitch: float = 1.0
    variant: str = "sphere"
    diameter: float = 6.0
    ahead: float = 3.0
    big_range: float = 6.0
    big_half_lat: float = 30.0
    los_tolerance: float = 1.5
    coarse_iters: int = 4
    fine_iters: int = 8

    @classmethod
    def make(cls, scanner=None, drone=None, **kw) -> VisibilityConfig:
        """From a ``ScannerConfig`` and a ``DroneConfig`` (defaults when None) plus overrides."""

        s = scanner or ScannerConfig()
        d = drone or DroneConfig()
        base = dict(
            min_height=d.half_height,
            radius=d.radius,
            half_segment=d.half_segment,
            variant=s.variant,
            diameter=s.diameter,
            ahead=s.ahead,
            big_range=s.big_range,
            big_half_lat=s.big_half_lat,
            los_tolerance=s.los_tolerance,
            coarse_iters=s.ray.coarse_iters,
            fine_iters=s.ray.fine_iters,
        )
        base.update(kw)
        return cls(**base)

    def max_reach(self) -> tuple[float, float]:
        """(horizontal, vertical) largest offsets from the drone to a point it can scan."""
        if self.variant == "sphere":
            return self.ahead + self.diameter / 2, self.diameter / 2
        return self.big_range, self.big_range * float(np.sin(np.deg2rad(self.big_half_lat)))


def in_reach(offset: np.ndarray, cfg: VisibilityConfig) -> np.ndarray:
    """Whether points at ``offset`` (voxel minus drone, float[..., 3]) are in the scanner volume
    for some yaw.

    Returns:
        bool[...].
    """
    dh = np.hypot(offset[..., 0], offset[..., 1])
    dz = offset[..., 2]
    if cfg.variant == "sphere":
        return (dh - cfg.ahead) ** 2 + dz**2 <= (cfg.diameter / 2) ** 2
    slope = float(np.tan(np.deg2rad(cfg.big_half_lat)))
    return (dh**2 + dz**2 <= cfg.big_range**2) & (np.abs(dz) <= slope * dh)


def _centres(grid: np.ndarray, origin: np.ndarray, pitch: float) -> np.ndarray:
    """float64[N, 3] local voxel centres in index order."""
    n = int(grid.max()) + 1
    cells = np.argwhere(grid >= 0)
    out = np.empty((n, 3))
    out[grid[tuple(cells.T)]] = origin + (cells + 0.5) * pitch
    return out


def _runs(grid: np.ndarray, origin: np.ndarray, pitch: float, world_pitch: float) -> np.ndarray:
    """The solid as vertical runs widened to whole world layers: float[R, 6] (x0, y0, x1, y1, z0,
    z1) local boxes. The solid is the shell with its enclosed cells filled (the voxelizer's)."""
    solid = ndimage.binary_fill_holes(grid >= 0)
    pad = np.zeros(solid.shape[:2] + (1,), bool)
    edge = np.diff(np.concatenate([pad, solid, pad], axis=2).astype(np.int8), axis=2)
    i, j, k0 = np.nonzero(edge == 1)
    k1 = np.nonzero(edge == -1)[2]  # same C order: the end of each start's run
    x0 = origin[0] + i * pitch
    y0 = origin[1] + j * pitch
    z0 = np.maximum(np.floor((origin[2] + k0 * pitch) / world_pitch + 1e-9), 0.0) * world_pitch
    z1 = np.ceil((origin[2] + k1 * pitch) / world_pitch - 1e-9) * world_pitch
    return np.stack([x0, y0, x0 + pitch, y0 + pitch, z0, z1], -1)


def collision_free(poses: np.ndarray, runs: np.ndarray, cfg: VisibilityConfig) -> np.ndarray:
    """Whether upright capsules at ``poses`` (float[P, 3] local) are clear of the object's world
    cells in every placement (docs/sensors.md): per run, the horizontal distance to its square
    less sqrt(2) world pitches and the vertical gap to its world layers, against the radius.

    Returns:
        bool[P].
    """
    slack = np.sqrt(2.0) * cfg.world_pitch
    free = np.ones(len(poses), bool)
    for s in range(0, len(poses), 4096):
        p = poses[s : s + 4096, None, :]
        gx = np.maximum(np.maximum(runs[:, 0] - p[..., 0], p[..., 0] - runs[:, 2]), 0.0)
        gy = np.maximum(np.maximum(runs[:, 1] - p[..., 1], p[..., 1] - runs[:, 3]), 0.0)
        gh = np.maximum(np.hypot(gx, gy) - slack, 0.0)
        lo, hi = p[..., 2] - cfg.half_segment, p[..., 2] + cfg.half_segment
        gz = np.maximum(np.maximum(runs[:, 4] - hi, lo - runs[:, 5]), 0.0)
        free[s : s + 4096] = np.all(gh**2 + gz**2 >= cfg.radius**2, axis=1)
    return free


def pose_lattice(
    grid: np.ndarray, origin: np.ndarray, pitch: float, cfg: VisibilityConfig
) -> np.ndarray:
    """Reachable drone poses around an asset (local frame): float[P, 3].

    The lattice spans the voxels' box widened by the scanner's reach, from ``min_height`` up;
    poses are kept when collision-free (``collision_free``) and 6-connected to the lattice's outer
    faces through free poses (no enclosed pocket).
    """
    cen = _centres(grid, origin, pitch)
    lo, hi = cen.min(0), cen.max(0)
    reach_h, reach_z = cfg.max_reach()
    s = cfg.spacing
    mid = 0.5 * (lo + hi)
    axes = []
    for a in range(2):
        n = int(np.ceil((0.5 * (hi[a] - lo[a]) + reach_h) / s))
        axes.append(mid[a] + s * np.arange(-n, n + 1))
    nz = int(np.floor((hi[2] + reach_z - cfg.min_height) / s)) + 1
    axes.append(cfg.min_height + s * np.arange(max(nz, 1)))
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    shape = pts.shape[:3]
    pts = pts.reshape(-1, 3)
    free = collision_free(pts, _runs(grid, origin, pitch, cfg.world_pitch), cfg).reshape(shape)
    labels, _ = ndimage.label(free)
    border = np.concatenate(
        [labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(), labels[:, :, -1].ravel()]
    )
    outer = np.isin(labels, border[border > 0])
    return pts[outer.reshape(-1)]


def _probe_bank(grids: np.ndarray, origins: np.ndarray, pitches: np.ndarray, cfg):
    """One layout per asset: the asset alone (slot 0, yaw 0) in an empty world with the ground.

    Returns:
        (bank, accel, offset float[3]): world = local + offset.
    """

    n_a, g = grids.shape[0], grids.shape[1]
    n_vox = max(int(grids.max()) + 1, 1)
    half = 0.0
    top = 0.0
    for a in range(n_a):
        cen = _centres(grids[a], origins[a], float(pitches[a]))
        half = max(half, float(np.abs(cen[:, :2]).max()) + float(pitches[a]))
        top = max(top, float(cen[:, 2].max()))
    reach_h, reach_z = cfg.max_reach()
    cell = 2.0  # empty world: the cell size only sets the volume's faces
    nxy = int(np.ceil(2 * (half + reach_h + 2 * cfg.spacing + 1.0) / cell))
    nz = int(np.ceil((top + reach_z + 2 * cfg.spacing + 2.0) / cell))
    offset = np.array([0.5 * nxy * cell, 0.5 * nxy * cell, 0.0])
    vox = np.zeros((n_a, 1, n_vox, 3), np.float32)
    valid = np.zeros((n_a, 1, n_vox), bool)
    for a in range(n_a):
        cen = _centres(grids[a], origins[a], float(pitches[a]))
        vox[a, 0, : len(cen)] = cen + offset
        valid[a, 0, : len(cen)] = True
    info = SceneInfo(
        name="visibility-probe",
        size=(nxy * cell, nxy * cell, nz * cell),
        pitch=cell,
        grid_shape=(nxy, nxy, nz),
        num_layouts=n_a,
        max_objects=1,
        max_voxels=n_vox,
        asset_grid_size=g,
        sensor_radius=1.0,
    )
    bank = SceneBank(
        occ=np.zeros((n_a, nxy, nxy, nz), np.uint8),
        obj_class=np.zeros((n_a, 1), np.int32),
        obj_asset=np.arange(n_a, dtype=np.int32)[:, None],
        obj_pos=np.tile(offset.astype(np.float32), (n_a, 1, 1)),
        obj_yaw=np.zeros((n_a, 1), np.float32),
        vox_pos=vox,
        vox_valid=valid,
        spawn_pos=np.tile(offset.astype(np.float32) + [0, 0, 10], (n_a, 1)),
        spawn_yaw=np.zeros(n_a, np.float32),
        asset_grid=grids.astype(np.int32),
        asset_origin=origins.astype(np.float32),
        asset_pitch=pitches.astype(np.float32),
        info=info,
    )
    bank = jax.tree_util.tree_map(jnp.asarray, bank)
    return bank, build_ray_accel(bank), offset


@functools.lru_cache(maxsize=4)
def _kernel(coarse_iters: int, fine_iters: int, tolerance: float):
    """jit(vmap) over (pose, voxel) pairs of the scanner's line-of-sight test.

    Returns:
        f(bank, accel, layout int32[B], origin f32[B, 3], target f32[B, 3]) -> (seen bool[B],
        resolved bool[B]).
    """

    # One ray per call: the budgets cover it; the empty world's static march ends in one step.
    ray_cfg = RayConfig(
        coarse_iters=coarse_iters, tail_iters=0, tail_budget=1, pair_budget=1, fine_iters=fine_iters
    )

    def one(bank, accel, layout, origin, target):
        ray = (target - origin)[None]
        dist = jnp.maximum(jnp.sqrt(ray[:, 0] ** 2 + ray[:, 1] ** 2 + ray[:, 2] ** 2), 1e-6)
        pitch = bank.asset_pitch[bank.obj_asset[layout, 0]]
        active = jnp.ones(1, bool)
        hit = cast_rays(
            bank, accel, layout, origin, ray / dist[:, None], dist + pitch, active, ray_cfg
        )
        miss = hit.point - target[None]
        near = miss[:, 0] ** 2 + miss[:, 1] ** 2 + miss[:, 2] ** 2 <= (tolerance * pitch) ** 2
        return (hit.obj == 0)[0] & near[0], hit.resolved[0]

    return jax.jit(jax.vmap(one, in_axes=(None, None, 0, 0, 0)))


class Prober:
    """The scanner's line-of-sight test for many (asset, pose, voxel) triples (local frames).

    Args:
        grids: int32[A, G, G, G]; origins: float[A, 3]; pitches: float[A] (``SceneBank`` tables).
        cfg: the rule's settings.
    """

    def __init__(self, grids, origins, pitches, cfg: VisibilityConfig):
        self.grids = np.asarray(grids, np.int32)
        self.origins = np.asarray(origins, np.float64)
        self.pitches = np.asarray(pitches, np.float64)
        self.cfg = cfg
        self.bank, self.accel, self.offset = _probe_bank(
            self.grids, self.origins, self.pitches, cfg
        )
        self.fn = _kernel(cfg.coarse_iters, cfg.fine_iters, cfg.los_tolerance)
        self.rays = 0

    def centres(self, a: int) -> np.ndarray:
        """float64[N, 3] local voxel centres of asset a."""
        return _centres(self.grids[a], self.origins[a], float(self.pitches[a]))

    def seen(self, a: int, poses: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, ...]:
        """(seen bool[B], resolved bool[B]) of rays from poses[b] to targets[b] (local, [B, 3])."""
        n = len(poses)
        out_s, out_r = np.zeros(n, bool), np.zeros(n, bool)
        for s in range(0, n, _BATCH):
            o = poses[s : s + _BATCH] + self.offset
            t = targets[s : s + _BATCH] + self.offset
            m = len(o)
            if m < _BATCH:
                o = np.concatenate([o, np.repeat(o[-1:], _BATCH - m, 0)])
                t = np.concatenate([t, np.repeat(t[-1:], _BATCH - m, 0)])
            lay = jnp.full(_BATCH, a, jnp.int32)
            sv, rv = self.fn(
                self.bank, self.accel, lay, jnp.asarray(o, jnp.float32), jnp.asarray(t, jnp.float32)
            )
            out_s[s : s + m] = np.asarray(sv)[:m]
            out_r[s : s + m] = np.asarray(rv)[:m]
            self.rays += _BATCH
        return out_s, out_r

    def scannable(self, a: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Voxels of asset a that some reachable lattice pose sees.

        Returns:
            (seen bool[N], witness float[N, 3]: a local pose that sees each seen voxel, NaN else).
        """
        cen = self.centres(a)
        n = len(cen)
        poses = pose_lattice(self.grids[a], self.origins[a], float(self.pitches[a]), self.cfg)
        poses = poses[np.random.default_rng(seed).permutation(len(poses))]
        seen = np.zeros(n, bool)
        witness = np.full((n, 3), np.nan)
        start, size = 0, 32
        while start < len(poses) and not seen.all():
            chunk = poses[start : start + size]
            todo = np.flatnonzero(~seen)
            pi, vi = np.nonzero(in_reach(cen[todo][None] - chunk[:, None], self.cfg))
            if len(pi):
                ok, _ = self.seen(a, chunk[pi], cen[todo[vi]])
                v_ok, first = np.unique(todo[vi[ok]], return_index=True)
                seen[v_ok] = True
                witness[v_ok] = chunk[pi[ok][first]]
            start += size
            size = min(2 * size, 4096)
        return seen, witness


def _key(grid: np.ndarray, origin: np.ndarray, pitch: float, cfg: VisibilityConfig) -> str:
    """Hash of the asset's grid bytes, origin, pitch, the rule's settings and its version."""
    meta = {"v": VISIBILITY_VERSION, "origin": [float(x) for x in origin], "pitch": float(pitch)}
    text = json.dumps({**meta, **dataclasses.asdict(cfg)}, sort_keys=True)
    data = np.ascontiguousarray(grid, np.int32).tobytes() + text.encode()
    return hashlib.sha256(data).hexdigest()


def asset_scannable(
    grids: np.ndarray,
    origins: np.ndarray,
    pitches: np.ndarray,
    cfg: VisibilityConfig,
    use_cache: bool = True,
) -> list[np.ndarray]:
    """Per asset, bool[N_a]: voxels some reachable pose sees (the rule), via the disk cache.

    Args:
        grids: int32[A, G, G, G]; origins: float[A, 3]; pitches: float[A].
        cfg: the rule's settings.
        use_cache: read / write ``<cache>/visibility/<key>.npz``.
    """

    grids = np.ascontiguousarray(grids, np.int32)
    out: list[np.ndarray | None] = [None] * grids.shape[0]
    paths = {}
    for a in range(grids.shape[0]):
        n = int(grids[a].max()) + 1
        if n <= 0:
            out[a] = np.zeros(0, bool)
            continue
        key = _key(grids[a], origins[a], float(pitches[a]), cfg)
        if key in _MEMORY:
            out[a] = _MEMORY[key]
            continue
        paths[a] = (key, voxelize.cache_dir() / "visibility" / f"{key[:32]}.npz")
        if use_cache and paths[a][1].exists():
            try:
                with np.load(paths[a][1]) as z:
                    seen = np.unpackbits(z["seen"], count=n).astype(bool)
                _MEMORY[key] = out[a] = seen
            except voxelize.CACHE_ERRORS:
                pass  # corrupt: recompute below
    missing = [a for a in range(grids.shape[0]) if out[a] is None]
    if missing:
        prober = Prober(grids, origins, pitches, cfg)
        for a in missing:
            seen, _ = prober.scannable(a)
            key, path = paths[a]
            _MEMORY[key] = out[a] = seen
            if use_cache:
                voxelize.atomic_save_npz(path, seen=np.packbits(seen))
    return out


# In-process results by cache key (envs built repeatedly in one process skip the disk).
_MEMORY: dict[str, np.ndarray] = {}


def bank_scannable(
    asset_grid: np.ndarray,
    asset_origin: np.ndarray,
    asset_pitch: np.ndarray,
    obj_asset: np.ndarray,
    vox_valid: np.ndarray,
    min_height: float = 0.75,
    scanner=None,
    drone=None,
    world_pitch: float = 1.0,
    spacing: float = 0.25,
    use_cache: bool = True,
) -> np.ndarray:
    """bool[L, K, V]: valid voxels of each layout's objects that some reachable pose sees.

    Args:
        asset_grid: int32[A, G, G, G]; asset_origin: f32[A, 3]; asset_pitch: f32[A];
        obj_asset: int32[L, K]; vox_valid: bool[L, K, V] (from a ``SceneBank``).
        min_height: lowest drone centre height in metres (the drone capsule's half height).
        scanner: ``ScannerConfig`` (variant, reach, tolerance, ray steps); the default when None.
        drone: ``DroneConfig`` (capsule radius and segment); the default when None.
        world_pitch: the bank's world pitch (``SceneInfo.pitch``) for the collision clearance;
            1.0 is safe for every shipped scene (a larger pitch only keeps the drone farther).
        spacing: pose lattice step in metres.
        use_cache: read / write the per-asset disk cache.
    """
    cfg = VisibilityConfig.make(
        scanner,
        drone,
        min_height=float(min_height),
        world_pitch=float(world_pitch),
        spacing=float(spacing),
    )
    per = asset_scannable(
        np.asarray(asset_grid),
        np.asarray(asset_origin, np.float64),
        np.asarray(asset_pitch, np.float64),
        cfg,
        use_cache,
    )
    v = vox_valid.shape[-1]
    table = np.zeros((len(per), v), bool)
    for a, s in enumerate(per):
        table[a, : s.size] = s
    return table[np.asarray(obj_asset)] & np.asarray(vox_valid)
