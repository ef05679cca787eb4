"""Drone collisions against the scene bank's occupancy grid (jit-safe, vmappable, static shapes).

Obstacles and objects are not MuJoCo geoms (every MJX contact pair costs solver work in every
env); every physics step the drone's upright capsule is tested exactly against the world cells it
could touch, at S poses along its motion spaced at most ``sample_spacing`` apart, so it can never
cross a cell, however thin the wall. The cells come from one static-size box around all S poses,
indexed as ``occ[layout, i, j, k]`` (no layout copied per env). docs/physics.md gives the
capsule-cell distance and the bound on what a sweep can miss.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from octovox_jax.scenes.bank import BOUNDARY, OBJECT0, OBSTACLE

NO_OBJECT = -1


@struct.dataclass
class PoseHits:
    """What each checked capsule pose touches. S = number of poses."""

    solid: jax.Array  # bool[S] touches an obstacle or object cell (material >= 2)
    boundary: jax.Array  # bool[S] touches a boundary cell (material 1)
    obstacle: jax.Array  # bool[S] touches an obstacle cell (material 2)
    object_slot: jax.Array  # int32[S] smallest object slot touched, -1 for none


def cells_per_axis(
    pitch: float, radius: float, half_segment: float, span: float
) -> tuple[int, int, int]:
    """Static number of cells per axis that bound S capsule poses spread over ``span`` metres.

    An interval of length w starting anywhere covers at most ceil(w / pitch) + 1 cells.
    """
    ext_xy = 2.0 * radius + span
    ext_z = 2.0 * (half_segment + radius) + span
    n_xy = int(math.ceil(ext_xy / pitch - 1e-9)) + 1
    n_z = int(math.ceil(ext_z / pitch - 1e-9)) + 1
    return n_xy, n_xy, n_z


def _axis_gap(c: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Gap between points (or intervals' ends) and cell intervals: [S, 1] vs [1, n] -> [S, n]."""
    return jnp.maximum(jnp.maximum(lo - c, 0.0), c - hi)


def capsule_hits(
    occ: jax.Array,
    layout: jax.Array,
    centers: jax.Array,
    *,
    pitch: float,
    radius: float,
    half_segment: float,
    span: float,
    active: jax.Array | None = None,
) -> PoseHits:
    """Occupancy materials touched by upright capsules at S poses.

    Args:
        occ: uint8[L, NX, NY, NZ] the bank's material grid (shared, never sliced per env).
        layout: int32[] this env's layout index.
        centers: f32[S, 3] capsule centres in world metres, all within ``span`` of each other
            per axis.
        pitch: world cell edge in metres (static).
        radius: capsule radius in metres (static).
        half_segment: half-length of the capsule's inner segment in metres (static).
        span: the largest per-axis spread of ``centers`` (static; sets the gather size).
        active: bool[K] object slots that exist (cells of inactive slots count as empty: a
            not-yet-shown or removed object is not there); None: every slot.

    Returns:
        PoseHits with per-pose flags.
    """
    grid = occ.shape[1:]
    n = cells_per_axis(pitch, radius, half_segment, span)
    ext = jnp.array([radius, radius, half_segment + radius], jnp.float32)
    lo_corner = jnp.min(centers, axis=0) - ext  # f32[3]
    base = jnp.floor(lo_corner / pitch).astype(jnp.int32)  # i32[3]

    idx = [base[a] + jnp.arange(n[a], dtype=jnp.int32) for a in range(3)]  # i32[n_a] each
    valid = [(i >= 0) & (i < grid[a]) for a, i in enumerate(idx)]
    clipped = [jnp.clip(i, 0, grid[a] - 1) for a, i in enumerate(idx)]
    codes = occ[
        layout, clipped[0][:, None, None], clipped[1][None, :, None], clipped[2][None, None, :]
    ].astype(jnp.int32)  # i32[nx, ny, nz]
    inside = valid[0][:, None, None] & valid[1][None, :, None] & valid[2][None, None, :]
    codes = jnp.where(inside, codes, 0)
    if active is not None:
        slot_of = jnp.clip(codes - OBJECT0, 0, active.shape[0] - 1)
        codes = jnp.where((codes >= OBJECT0) & ~active[slot_of], 0, codes)

    lows = [i.astype(jnp.float32) * pitch for i in idx]  # f32[n_a] cell lower faces
    highs = [lo + pitch for lo in lows]
    gx = _axis_gap(centers[:, 0:1], lows[0][None], highs[0][None])  # f32[S, nx]
    gy = _axis_gap(centers[:, 1:2], lows[1][None], highs[1][None])  # f32[S, ny]
    # z: gap between the segment's interval [cz - h, cz + h] and the cell's [lo, hi].
    cz = centers[:, 2:3]
    gz = jnp.maximum(
        jnp.maximum(lows[2][None] - (cz + half_segment), 0.0), (cz - half_segment) - highs[2][None]
    )  # f32[S, nz]
    d2 = (
        jnp.square(gx)[:, :, None, None]
        + jnp.square(gy)[:, None, :, None]
        + jnp.square(gz)[:, None, None, :]
    )  # f32[S, nx, ny, nz]
    touch = d2 < radius * radius

    def any_cells(mask):
        return jnp.any(touch & mask[None], axis=(1, 2, 3))

    slot = jnp.where(
        touch & (codes >= OBJECT0)[None], codes[None] - OBJECT0, jnp.iinfo(jnp.int32).max
    )
    slot = jnp.min(slot, axis=(1, 2, 3))
    return PoseHits(
        solid=any_cells(codes >= OBSTACLE),
        boundary=any_cells(codes == BOUNDARY),
        obstacle=any_cells(codes == OBSTACLE),
        object_slot=jnp.where(slot == jnp.iinfo(jnp.int32).max, NO_OBJECT, slot).astype(jnp.int32),
    )
