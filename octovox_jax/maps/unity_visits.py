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

The state is a visited flag per lattice cell of the scene (indexed from the lattice leaf that
holds the scene's corner, so one grid fits any start), the last rounded cell and the running
count (kept so no step sums the flags); the start is the env's spawn, passed in.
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
# Lattice cells kept beyond the scene on each side, so a drone just outside the box (a
# "-constrained" run, which goes on past the walls) still counts distinct leaves.
MARGIN = 1


def grid_shape(size: tuple[float, float, float], leaf: float) -> tuple[int, int, int]:
    """Lattice cells covering the scene ``[0, size)`` (and ``MARGIN`` more on each side) for any
    start: the scene spans at most ``floor(size / leaf) + 2`` cells of a lattice of edge
    ``leaf``."""
    return tuple(math.floor(s / leaf) + 2 + 2 * MARGIN for s in size)


def _index(pos: jax.Array, start: jax.Array, leaf: float, shape: jax.Array) -> jax.Array:
    """i32[3] the grid index of the lattice leaf through ``start`` that holds ``pos``: its lattice
    index less that of the leaf holding the scene's corner (0, 0, 0), plus the margin."""
    k = jnp.floor((pos - start + ROOT_HALF) / leaf).astype(jnp.int32)
    corner = jnp.floor((ROOT_HALF - start) / leaf).astype(jnp.int32)
    return jnp.clip(k - corner + MARGIN, 0, shape - 1)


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
    idx = _index(pos, start, leaf, jnp.asarray(grid_shape(size, leaf), jnp.int32))
    seen = state.visited[idx[0], idx[1], idx[2]]
    return UnityVisits(
        cell=cell,
        visited=state.visited.at[idx[0], idx[1], idx[2]].set(seen | moved),
        count=state.count + (moved & ~seen).astype(jnp.int32),
    )
