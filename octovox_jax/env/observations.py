"""The vector observation: its parts, their sizes and how each is computed.

The vector part is one flat f32[D] per decision, the concatenation of the agent's parts in
``OBS_PARTS`` order; the env stacks the last 10 of them (ML-Agents NumStackedVectorObservations 10).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from octovox_jax.env.agents import OBS_PARTS, AgentConfig
from octovox_jax.physics.drone import DroneState, world_to_body

# Values per part (the grid image is separate).
PART_SIZES = {
    # own: target speed, body vel (3), ang vel (3), quaternion (4), position (3), outside flag,
    # distance to the spawn
    "own": 16,
    "octree": 17,  # look radius + 8 octants x (node density, intersect ratio)
    "linger": 1,  # t_n
    "pigeon": 6,  # unit vectors to north and to the sun, body frame
    # signed horizontal walk and look angles to the nearest unscanned object, / 180 degrees
    # (positive: the target is to the left, as Unity's signed angles)
    "oracle": 2,
    "detector": 1,  # detections this decision
    "curiosity": 1,  # class density e
    "entropy": 1,  # S_LIN(e)
}
SUN_HEIGHT_FACTOR = 2.0  # the sun sits above the scene centre at this multiple of the scene height


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """Which parts an agent's vector observation holds, in order."""

    parts: tuple[str, ...]

    @classmethod
    def for_agent(cls, agent: AgentConfig) -> ObsLayout:
        return cls(parts=agent.obs_parts())

    @property
    def size(self) -> int:
        """D, values per decision."""
        return sum(PART_SIZES[p] for p in self.parts)

    def slices(self) -> dict[str, slice]:
        """Where each part sits in the per-decision vector."""
        out, i = {}, 0
        for p in self.parts:
            out[p] = slice(i, i + PART_SIZES[p])
            i += PART_SIZES[p]
        return out


def squash(v: jax.Array) -> jax.Array:
    """v / (1 + |v|) elementwise: bounded velocities as the thesis' drone observes them."""
    return v / (1.0 + jnp.abs(v))


def own_obs(drone: DroneState, spawn: jax.Array, size: jax.Array, target_speed: float) -> jax.Array:
    """The 16 own values (position normalized by the scene size, spawn distance by its diagonal)."""
    pos = drone.pos
    outside = jnp.any((pos < 0.0) | (pos >= size))
    diag = jnp.linalg.norm(size)
    return jnp.concatenate(
        [
            jnp.full((1,), target_speed, jnp.float32),
            squash(drone.lin_vel_body),
            squash(drone.ang_vel),
            drone.quat,
            pos / size,
            outside.astype(jnp.float32)[None],
            (jnp.linalg.norm(pos - spawn) / diag)[None],
        ]
    )


def pigeon_obs(drone: DroneState, size: jax.Array) -> jax.Array:
    """Unit vectors to north (+y) and to a sun above the scene centre, in the body frame (6)."""
    north = world_to_body(jnp.array([0.0, 1.0, 0.0]), drone.yaw)
    sun = jnp.array([size[0] / 2, size[1] / 2, SUN_HEIGHT_FACTOR * size[2]]) - drone.pos
    sun = world_to_body(sun / (jnp.linalg.norm(sun) + 1e-9), drone.yaw)
    return jnp.concatenate([north, sun])


def vector_obs(
    layout: ObsLayout,
    *,
    drone: DroneState,
    spawn: jax.Array,
    size: jax.Array,
    target_speed: float,
    octree: Callable[[], jax.Array],
    linger: jax.Array,
    walk_angle: jax.Array,
    look_angle: jax.Array,
    detections: jax.Array,
    class_density: jax.Array,
    s_lin: jax.Array,
) -> jax.Array:
    """The per-decision vector f32[D] of ``layout``'s parts (signed angles in radians, in
    (-pi, pi], reported / 180 deg so that the agent can tell a target on its left from one on its
    right).

    ``octree`` is a thunk so agents without octree observations never compute them.
    """
    pi = jnp.pi
    make = {
        "own": lambda: own_obs(drone, spawn, size, target_speed),
        "octree": octree,
        "linger": lambda: jnp.reshape(linger, (1,)),
        "pigeon": lambda: pigeon_obs(drone, size),
        "oracle": lambda: jnp.stack([walk_angle / pi, look_angle / pi]),
        "detector": lambda: jnp.reshape(detections, (1,)),
        "curiosity": lambda: jnp.reshape(class_density, (1,)),
        "entropy": lambda: jnp.reshape(s_lin, (1,)),
    }
    parts = [jnp.asarray(make[p](), jnp.float32).reshape(-1) for p in layout.parts]
    assert all(x.shape[0] == PART_SIZES[p] for x, p in zip(parts, layout.parts, strict=True))
    return jnp.concatenate(parts)


assert set(PART_SIZES) == set(OBS_PARTS), "observation parts out of sync with env.agents"
