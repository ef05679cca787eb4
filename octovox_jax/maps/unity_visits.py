"""Leaves visited as the thesis' Unity agents counted them (their "Leaf Nodes Visited").

Our coverage octree (``maps/octree.py``) marks the drone's leaf on every decision. mbaske's
``OctreeAgentTrain`` adds the drone's position to its octree only when the *rounded* grid cell
``round(position / leaf)`` changes (``IsNewGridPosition``; the cell at the episode's start does not
count), and "Leaf Nodes Visited" is the number of distinct octree leaves holding such a position
(``LeafNodeInfo[DronePos].Count``). Its octree is centred on the drone's start
(``Octree(16, startPos, leaf)``, growing by doubling), so its leaves are the cells
``floor((position - start + 8) / leaf)`` of a lattice through the start's root node, not our
leaves aligned to the scene's corner. A leaf the drone crosses without a rounded-cell change
inside it is not counted, so this count is smaller than ours (about three quarters on straight
flights).

The state is a visited flag per lattice cell (enough cells for any position from any start in
the scene), the last rounded cell and the running count (kept so no step sums the flags); the
start is the env's spawn, passed in.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class UnityVisits:
    """Per-env state of the count."""

    cell: jax.Array  # i32[3] the rounded cell round(pos / leaf) at the last decision
    visited: jax.Array  # bool[GX, GY, GZ] lattice leaves holding a counted position
    count: jax.Array  # i32[] visited leaves


# Unity's octree starts as one 16 m node centred on the start (``Octree(16, ...)``) and grows by
# doubling, so leaf boundaries lie at start - 8 + k * leaf (for leaves of 4, 8 and 16 m).
ROOT_HALF = 8.0


def _bounds(size: tuple[float, float, float], leaf: float) -> tuple[list[int], list[int]]:
    """Lowest and highest lattice index per axis, over positions and starts in ``[0, size)``."""
    lo = [math.floor((ROOT_HALF - s) / leaf) for s in size]
    hi = [math.floor((s + ROOT_HALF) / leaf) for s in size]
    return lo, hi


def grid_shape(size: tuple[float, float, float], leaf: float) -> tuple[int, int, int]:
    """Lattice cells covering every position of the scene from any start inside it."""
    lo, hi = _bounds(size, leaf)
    return tuple(b - a + 1 for a, b in zip(lo, hi, strict=True))


def visits_init(start: jax.Array, size: tuple[float, float, float], leaf: float) -> UnityVisits:
    """The count at an episode's start: nothing counted, the start's rounded cell remembered."""
    start = jnp.asarray(start, jnp.float32)
    return UnityVisits(
        cell=jnp.round(start / leaf).astype(jnp.int32),
        visited=jnp.zeros(grid_shape(size, leaf), bool),
        count=jnp.zeros((), jnp.int32),
    )


def visits_update(
    state: UnityVisits,
    pos: jax.Array,
    start: jax.Array,
    size: tuple[float, float, float],
    leaf: float,
) -> UnityVisits:
    """One decision at position ``pos``: if the rounded cell changed, the leaf of the lattice
    through ``start`` (the episode's start) holding ``pos`` is counted (once)."""
    pos = jnp.asarray(pos, jnp.float32)
    cell = jnp.round(pos / leaf).astype(jnp.int32)
    moved = jnp.any(cell != state.cell)
    lo, _ = _bounds(size, leaf)
    shape = jnp.asarray(grid_shape(size, leaf), jnp.int32)
    idx = jnp.floor((pos - start + ROOT_HALF) / leaf).astype(jnp.int32)
    idx = jnp.clip(idx - jnp.asarray(lo, jnp.int32), 0, shape - 1)
    seen = state.visited[idx[0], idx[1], idx[2]]
    return UnityVisits(
        cell=cell,
        visited=state.visited.at[idx[0], idx[1], idx[2]].set(seen | moved),
        count=state.count + (moved & ~seen).astype(jnp.int32),
    )
