"""Linger (thesis §3.5.3, eq. 3.7): how long the drone has stayed in one octree leaf.

As mbaske's ``DroneAgent.IsNewGridPosition``: an integer ``lingerCount`` goes up by one per
decision while the drone stays in the same coverage-octree leaf (capped at 200) and drops to 0 when
it enters a new one; ``t_n = lingerCount / 100`` in [0, 2]. The count itself is reported as
``linger_count``. docs/octree.md gives the sources and the thesis' reading.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from octovox_jax.maps.octree import leaf_index


@dataclasses.dataclass(frozen=True)
class LingerConfig:
    """Linger constants.

    Attributes:
        rate: t_n gained per decision in the same leaf (0.01).
        t_max: cap on t_n (2.0); t_n lives in [0, t_max].
        leaf: leaf edge in metres (the octree's).
    """

    rate: float = 0.01
    t_max: float = 2.0
    leaf: float = 8.0

    def __post_init__(self):
        if not self.rate > 0 or self.t_max < 0 or not self.leaf > 0:
            raise ValueError(f"invalid linger config {self}")

    @property
    def max_count(self) -> int:
        """Count at which t_n reaches t_max (200 by default)."""
        return int(math.ceil(self.t_max / self.rate - 1e-9))


@struct.dataclass
class LingerState:
    """Per-env linger counter."""

    cell: jax.Array  # int32[3] leaf coordinates the drone was in at the last decision
    count: jax.Array  # int32[] consecutive decisions in that leaf since entering it, <= max_count


def linger_init(pos: jax.Array, cfg: LingerConfig) -> LingerState:
    """Linger state at reset: the spawn leaf, count 0.

    Args:
        pos: f32[3] spawn position, metres.
        cfg: linger config.
    """
    return LingerState(
        cell=leaf_index(jnp.asarray(pos, jnp.float32), cfg.leaf), count=jnp.zeros((), jnp.int32)
    )


def linger_update(state: LingerState, pos: jax.Array, cfg: LingerConfig) -> LingerState:
    """Advance the linger counter by one decision.

    Args:
        state: linger state of the previous decision.
        pos: f32[3] drone position now, metres.
        cfg: linger config.

    Returns:
        The new state; ``linger_value`` of it is this decision's t_n.
    """
    cell = leaf_index(jnp.asarray(pos, jnp.float32), cfg.leaf)
    moved = jnp.any(cell != state.cell)
    count = jnp.where(moved, 0, jnp.minimum(state.count + 1, cfg.max_count)).astype(jnp.int32)
    return LingerState(cell=cell, count=count)


def linger_value(state: LingerState, cfg: LingerConfig) -> jax.Array:
    """f32[] t_n = min(t_max, rate x count), in [0, t_max]."""
    return jnp.minimum(cfg.t_max, cfg.rate * state.count.astype(jnp.float32))


def linger_count(state: LingerState) -> jax.Array:
    """i32[] the linger count metric (decisions spent in the current leaf, capped)."""
    return state.count
