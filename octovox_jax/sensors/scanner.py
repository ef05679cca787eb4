"""The voxel scanner (thesis §3.7.1): scans unscanned voxels in its volume that the drone can see.

Volume: "sphere", a ball of ``diameter`` metres centred ``ahead`` metres in front of the drone, or
"bigscanner", a 360-degree latitude band out to ``big_range`` metres. A voxel is visible when the
ray from the drone's centre toward it first hits the same object within ``los_tolerance`` voxel
pitches of it; each visible voxel is scanned with probability ``success_prob`` per decision. The
cost is static: at most ``max_objects`` objects and ``max_candidates`` line-of-sight rays per
decision, drone-facing voxels first. docs/sensors.md says how the budget is shared and what it
misses.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.scenes.bank import SceneBank
from octovox_jax.sensors.batching import skip_idle
from octovox_jax.sensors.raycast import RayAccel, RayConfig, cast_rays, materialize, prefix_sum


@dataclasses.dataclass(frozen=True)
class ScannerConfig:
    """Static scanner settings (defaults).

    Attributes:
        variant: "sphere" or "bigscanner".
        diameter: sphere diameter in metres.
        ahead: metres from the drone to the sphere's centre, along its heading.
        success_prob: probability that a visible voxel is scanned in one decision.
        big_range: bigscanner reach in metres (the sphere's far edge: ahead + diameter / 2).
        big_half_lat: bigscanner latitude half-band in degrees.
        max_candidates: voxels tested per decision (static budget M).
        max_objects: objects examined per decision: those whose bounding sphere meets the volume,
            nearest first (objects stand at least a metre apart, so rarely more than two meet a
            6 m sphere).
        los_tolerance: voxel pitches between the first hit and the voxel centre that still count as
            seeing the voxel.
        los_pair_factor: the line-of-sight casts get at least this many object pairs per ray
            (every ray enters its own object's box; the rest is for objects in between).
        ray: ray-caster settings for the M line-of-sight rays (at most ``ahead + diameter / 2`` or
            ``big_range`` long); a ray that a budget leaves undecided counts as not visible.
    """

    variant: str = "sphere"
    diameter: float = 6.0
    ahead: float = 3.0
    success_prob: float = 0.8
    big_range: float = 6.0
    big_half_lat: float = 30.0
    max_candidates: int = 160
    max_objects: int = 2
    los_tolerance: float = 1.5
    los_pair_factor: float = 1.5
    ray: RayConfig = RayConfig(coarse_iters=4, tail_iters=16, tail_budget=32, fine_iters=8)

    def __post_init__(self):
        if self.variant not in ("sphere", "bigscanner"):
            raise ValueError(f"unknown scanner variant {self.variant!r}: sphere, bigscanner")


def in_volume(points: jax.Array, pos: jax.Array, yaw: jax.Array, cfg: ScannerConfig) -> jax.Array:
    """Whether world points lie inside the scanner volume of a drone at pos with heading yaw.

    Args:
        points: float32[..., 3].
        pos: float32[3].
        yaw: float32[].
        cfg: scanner settings.

    Returns:
        bool[...].
    """
    # Component-wise sums: a reduction over the small last axis is slow on XLA CPU.
    x, y, z = points[..., 0] - pos[0], points[..., 1] - pos[1], points[..., 2] - pos[2]
    if cfg.variant == "sphere":
        cx, cy = cfg.ahead * jnp.cos(yaw), cfg.ahead * jnp.sin(yaw)
        return (x - cx) ** 2 + (y - cy) ** 2 + z**2 <= (cfg.diameter / 2) ** 2
    horiz2 = x * x + y * y
    slope2 = float(np.tan(np.deg2rad(cfg.big_half_lat))) ** 2
    return (horiz2 + z * z <= cfg.big_range**2) & (z * z <= slope2 * horiz2)


def _two_tier(first: jax.Array, second: jax.Array, budget: int, start: jax.Array):
    """Up to ``budget`` indices of true entries: all of ``first`` before any of ``second``, each
    list in circular order from ``start`` (fair over successive calls). One prefix sum over both
    masks, so their (costly) producer has a single consumer and is never written out.

    Args:
        first, second: bool[..., P] disjoint masks (flattened).
        budget: M slots.
        start: int32[] in [0, P).

    Returns:
        (idx int32[M] in [0, P), valid bool[M]).
    """
    n = first.size
    csum = prefix_sum(jnp.concatenate([first.reshape(-1), second.reshape(-1)]))
    n_1 = csum[n - 1]
    n_2 = csum[-1] - n_1
    before = jnp.where(start > 0, csum[jnp.maximum(start - 1, 0)], 0)
    before_1, before_2 = (
        before,
        jnp.where(start > 0, csum[n + jnp.maximum(start - 1, 0)], n_1) - n_1,
    )
    slot = jnp.arange(budget, dtype=jnp.int32)
    rank = jnp.where(
        slot < n_1,
        (before_1 + slot) % jnp.maximum(n_1, 1),
        n_1 + (before_2 + slot - n_1) % jnp.maximum(n_2, 1),
    )
    idx = jnp.searchsorted(csum, rank + 1, side="left", method="scan_unrolled")
    return (jnp.minimum(idx, 2 * n - 1) % n).astype(jnp.int32), slot < n_1 + n_2


def scan(
    bank: SceneBank,
    accel: RayAccel,
    layout: jax.Array,
    pos: jax.Array,
    yaw: jax.Array,
    scanned: jax.Array,
    active: jax.Array,
    key: jax.Array,
    cfg: ScannerConfig = ScannerConfig(),
    success_prob: jax.Array | float | None = None,
) -> tuple[jax.Array, jax.Array]:
    """One scanner decision for one drone (vmap over envs).

    Args:
        bank: shared scene bank.
        accel: ``raycast.build_ray_accel(bank)``.
        layout: int32[] layout index.
        pos: float32[3] drone centre (the scanner's eye).
        yaw: float32[] drone yaw (radians about +z).
        scanned: bool[K, V] voxels already scanned.
        active: bool[K] object slots present (inactive ones are neither scanned nor occluding).
        key: PRNG key.
        cfg: static scanner settings.
        success_prob: f32[] probability that a visible voxel is scanned (may be traced); None:
            ``cfg.success_prob``.

    Returns:
        (scanned bool[K, V] updated mask, newly int32[K] voxels scanned this decision per slot).
    """
    n_obj, n_vox = scanned.shape
    if n_obj == 0 or n_vox == 0:  # nothing to scan
        return scanned, jnp.zeros(n_obj, jnp.int32)
    p = cfg.success_prob if success_prob is None else success_prob
    p = jnp.asarray(p, jnp.float32)

    def work(bank, accel, layout, pos, yaw, scanned, active, key, p):
        return _scan(bank, accel, layout, pos, yaw, scanned, active, key, p, cfg)

    def busy(bank, accel, layout, pos, yaw, scanned, active, key, p):
        live = active & (bank.obj_class[layout] >= 0)
        _, centre, reach = _local_volume(bank, layout, pos, yaw, cfg)
        return jnp.any(_near_objects(bank, accel, layout, live, centre, reach, cfg)[1])

    def idle(bank, accel, layout, pos, yaw, scanned, active, key, p):
        return scanned, jnp.zeros(n_obj, jnp.int32)

    # Batched on XLA CPU, the envs whose scanner volume meets no object skip the scan (their
    # result is the idle one exactly); elsewhere every env computes it (batching.skip_idle).
    return skip_idle(work, busy, idle)(bank, accel, layout, pos, yaw, scanned, active, key, p)


def _scan(bank, accel, layout, pos, yaw, scanned, active, key, p, cfg):
    """``scan`` for one drone, computed whether or not an object meets the volume."""
    n_obj, n_vox = scanned.shape
    live = active & (bank.obj_class[layout] >= 0)
    p_loc, centre, reach = _local_volume(bank, layout, pos, yaw, cfg)
    sel, sel_ok = _near_objects(bank, accel, layout, live, centre, reach, cfg)
    tier = _candidate_tiers(bank, accel, layout, scanned, sel, sel_ok, p_loc, centre, reach, cfg)

    k_start, k_scan = jax.random.split(key)
    n_near = sel.shape[0]
    pool = n_near * n_vox
    start = jax.random.randint(k_start, (), 0, pool)
    budget = min(cfg.max_candidates, pool)
    j_idx, ok = _two_tier(tier == 1, tier == 2, budget, start)
    k_i = sel[j_idx // n_vox]
    idx = k_i * n_vox + j_idx % n_vox  # flat (slot, voxel) index

    seen = ok & _line_of_sight(bank, accel, layout, pos, active, k_i, idx, budget, cfg)
    success = seen & jax.random.bernoulli(k_scan, p, (budget,))

    flat = jnp.where(success, idx, n_obj * n_vox)  # out of range: dropped
    new_scanned = scanned.reshape(-1).at[flat].set(True, mode="drop").reshape(n_obj, n_vox)
    newly = jnp.zeros(n_obj, jnp.int32).at[k_i].add(success.astype(jnp.int32))
    return new_scanned, newly


def _local_volume(
    bank: SceneBank, layout: jax.Array, pos: jax.Array, yaw: jax.Array, cfg: ScannerConfig
) -> tuple[jax.Array, jax.Array, float]:
    """The drone and the scanner volume in every object's local frame.

    Returns:
        (drone position f32[K, 3], volume centre f32[K, 3], volume reach in metres), local frames.
    """
    o_yaw = bank.obj_yaw[layout]
    c, s = jnp.cos(o_yaw), jnp.sin(o_yaw)
    rel = pos[None, :] - bank.obj_pos[layout]  # [K, 3] drone relative to each object's origin
    # The drone in each object's local frame (rotation by -yaw about z).
    p_loc = jnp.stack(
        [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1
    )
    # The volume's centre and reach in each local frame: the sphere's centre lies ahead along the
    # drone's heading turned into the object's frame; the bigscanner is centred on the drone.
    if cfg.variant == "sphere":
        heading = yaw - o_yaw
        centre = p_loc + cfg.ahead * jnp.stack(
            [jnp.cos(heading), jnp.sin(heading), jnp.zeros_like(heading)], -1
        )
        reach = cfg.diameter / 2
    else:
        centre, reach = p_loc, cfg.big_range
    return p_loc, centre, reach


def _near_objects(
    bank: SceneBank,
    accel: RayAccel,
    layout: jax.Array,
    live: jax.Array,
    centre: jax.Array,
    reach: float,
    cfg: ScannerConfig,
) -> tuple[jax.Array, jax.Array]:
    """The objects whose bounding sphere meets the volume, nearest first.

    Args:
        live: bool[K] slots that exist and are active.
        centre: f32[K, 3] the volume's centre in each object's frame.

    Returns:
        (slots int32[J], J = min(max_objects, K); meets bool[J] the slot meets the volume).
    """
    asset = bank.obj_asset[layout]
    pitch_k = bank.asset_pitch[asset]
    box_lo, box_hi = accel.asset_lo[asset], accel.asset_hi[asset]
    b_centre = bank.asset_origin[asset] + 0.5 * (box_lo + box_hi) * pitch_k[:, None]
    b_radius = 0.5 * pitch_k * jnp.sqrt(jnp.sum((box_hi - box_lo) ** 2, -1))
    gap = jnp.sqrt(jnp.sum((b_centre - centre) ** 2, -1)) - b_radius
    near = live & (gap <= reach)
    n_near = min(cfg.max_objects, live.shape[0])
    sel = jnp.argsort(jnp.where(near, gap, jnp.inf))[:n_near].astype(jnp.int32)  # [J] slots
    return sel, near[sel]


def _candidate_tiers(
    bank: SceneBank,
    accel: RayAccel,
    layout: jax.Array,
    scanned: jax.Array,
    sel: jax.Array,
    sel_ok: jax.Array,
    p_loc: jax.Array,
    centre: jax.Array,
    reach: float,
    cfg: ScannerConfig,
) -> jax.Array:
    """Which voxels of the selected objects are candidates, and in which tier.

    Everything per voxel is computed in the objects' local frames from the small shared asset
    tables (cache-resident): no per-env [K, V, 3] copy of the bank's voxel positions is made.

    Returns:
        u8[J, V]: 0 not a candidate (scanned, invalid or outside the volume), 1 an unscanned voxel
        inside the volume facing the drone, 2 any other unscanned voxel inside it.
    """
    a_sel = bank.obj_asset[layout][sel]
    v = accel.asset_centre[a_sel]  # [J, V, 3] local
    n = accel.asset_normal[a_sel]
    p_sel, c_sel = p_loc[sel], centre[sel]
    dx, dy, dz = (v[..., a] - p_sel[:, a, None] for a in range(3))  # drone -> voxel
    ox, oy, oz = (v[..., a] - c_sel[:, a, None] for a in range(3))  # volume centre -> voxel
    dist2 = ox * ox + oy * oy + oz * oz
    if cfg.variant == "sphere":
        inside = dist2 <= reach**2
    else:
        slope2 = float(np.tan(np.deg2rad(cfg.big_half_lat))) ** 2
        inside = (dist2 <= reach**2) & (dz * dz <= slope2 * (dx * dx + dy * dy))
    want = bank.vox_valid[layout, sel] & sel_ok[:, None] & ~scanned[sel] & inside

    # Candidates facing the drone (outward normal toward it) come first: nearly all visible voxels
    # are among them, while about two thirds of the voxels inside the sphere are hidden (far
    # side, occluded) and would otherwise use up the budget.
    toward = -(n[..., 0] * dx + n[..., 1] * dy + n[..., 2] * dz)
    front = (toward > 0) | ((n[..., 0] == 0) & (n[..., 1] == 0) & (n[..., 2] == 0))
    # One pass over the (object, voxel) pairs writes a byte per voxel (0 skip, 1 front, 2 other);
    # without the materialization XLA recomputes (or writes out as floats) the per-voxel geometry
    # in each consumer.
    return materialize(jnp.where(want, jnp.where(front, 1, 2), 0).astype(jnp.uint8))


def _line_of_sight(
    bank: SceneBank,
    accel: RayAccel,
    layout: jax.Array,
    pos: jax.Array,
    active: jax.Array,
    k_i: jax.Array,
    idx: jax.Array,
    budget: int,
    cfg: ScannerConfig,
) -> jax.Array:
    """Whether the ray from the drone to each candidate voxel's centre first hits that voxel's
    object within ``los_tolerance`` pitches of the centre.

    Args:
        k_i: int32[M] each candidate's object slot.
        idx: int32[M] each candidate's flat (slot, voxel) index.
        budget: M.

    Returns:
        bool[M].
    """
    target = bank.vox_pos[layout].reshape(-1, 3)[idx]  # [M, 3]: M entries read in place
    ray = target - pos
    dist = jnp.maximum(jnp.sqrt(ray[:, 0] ** 2 + ray[:, 1] ** 2 + ray[:, 2] ** 2), 1e-6)
    pitch = bank.asset_pitch[bank.obj_asset[layout, k_i]]
    # Every line-of-sight ray enters its own object's box: at least one object pair per ray.
    pairs = max(cfg.ray.pair_budget, int(budget * cfg.los_pair_factor))
    ray_cfg = dataclasses.replace(cfg.ray, pair_budget=pairs)
    hit = cast_rays(bank, accel, layout, pos, ray / dist[:, None], dist + pitch, active, ray_cfg)
    miss = hit.point - target
    near = miss[:, 0] ** 2 + miss[:, 1] ** 2 + miss[:, 2] ** 2 <= (cfg.los_tolerance * pitch) ** 2
    return (hit.obj == k_i) & near
