"""Reward terms of thesis eq. 3.6 as a dict of named terms.

Each term is a pure function of one decision's quantities times a configured scale, switched on or
off by the agent (``AgentConfig.reward_terms()``); the env sums the active terms and reports every
term as the metric ``reward/<term>``, so ablations are config changes. The reported value is the
decision's total: a term that the profile pays on every physics step (``<term>_repeat``) is its
per-step value times the repeat factor (docs/rewards.md).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from octovox_jax.env.agents import AgentConfig
from octovox_jax.env.config import REWARD_TERMS, RewardParams


@struct.dataclass
class RewardInputs:
    """What one decision produced, as the reward terms need it (all per env, scalars unless
    noted)."""

    new_voxels: jnp.ndarray  # i32[] voxels scanned this decision
    new_leaves: jnp.ndarray  # i32[] octree leaves that became known this decision
    look_radius: jnp.ndarray  # f32[] the octree's look radius in metres (unity R_OCT divides by it)
    collided: jnp.ndarray  # bool[] a penalized collision this decision
    linger_t: jnp.ndarray  # f32[] t_n in [0, 2]
    s_lin: jnp.ndarray  # f32[] lingering penalty strength S_LIN(e) (1 when not modulated)
    class_density: jnp.ndarray  # f32[] rationalized class density e
    forward_input: jnp.ndarray  # f32[] the forward action in [-1, 1]
    speed_mean: jnp.ndarray  # f32[] mean speed over the last speed_window decisions (m/s)
    target_speed: jnp.ndarray  # f32[] m/s
    voxels_in_view: jnp.ndarray  # bool[] the grid sensor shows unscanned voxels
    walk_angle: jnp.ndarray  # f32[] signed horizontal walk angle to the nearest target (rad)
    look_angle: jnp.ndarray  # f32[] signed horizontal look angle to the nearest target (rad)
    target_dist: jnp.ndarray  # f32[] distance to that target (m)
    speed_to_target: jnp.ndarray  # f32[] horizontal velocity along the direction to it (m/s)
    has_target: jnp.ndarray  # bool[] an unscanned object exists
    detections: jnp.ndarray  # i32[] detections this decision


def reward_terms(x: RewardInputs, p: RewardParams, agent: AgentConfig) -> dict[str, jnp.ndarray]:
    """Every reward term of ``REWARD_TERMS`` for one decision (zero where the agent has it off).

    The ICM term is the trainer's (an intrinsic reward computed from the policy's encoder); the env
    reports it as zero and the trainer adds it.

    Returns:
        dict term -> f32[].
    """
    f = lambda b: jnp.asarray(b, jnp.float32)
    n = x.new_voxels.astype(jnp.float32)
    vox = jnp.where(agent.vox_normalized, n / (2.0 + n), n * p.voxel_per_voxel * agent.vox_strength)
    leaves = x.new_leaves.astype(jnp.float32)
    oct_scale = jnp.where(
        p.octree_by_look_radius > 0,
        p.octree_per_leaf / jnp.maximum(x.look_radius, 1e-6),
        p.octree_per_leaf,
    )
    err = jnp.maximum(x.target_speed - x.speed_mean, 0.0)
    min_speed = -p.min_speed * err / (2.0 + err)
    if agent.speed_off_in_fov:
        min_speed = jnp.where(x.voxels_in_view, 0.0, min_speed)
    sp = jnp.where(x.has_target, shortest_path(x, p, agent), 0.0)
    c = x.detections.astype(jnp.float32)
    det = p.detection * jnp.where(agent.detection_normalized, c / (2.0 + c), c)
    terms = {
        "voxel": vox,
        "octree": p.octree_repeat * leaves * oct_scale,
        "collision": f(x.collided) * p.collision,
        "linger": -p.linger_repeat * x.linger_t * x.s_lin * p.linger_weight,
        "curiosity": p.curiosity * x.class_density,
        "time": p.time,
        "forward": p.forward_repeat
        * jnp.where(x.forward_input > p.forward_threshold, 1.0, 0.0)
        * p.forward,
        "min_speed": p.min_speed_repeat * min_speed,
        "shortest_path": sp,
        "detection": det,
        "icm": jnp.zeros(()),
    }
    on = set(agent.reward_terms())
    return {t: jnp.where(t in on, f(terms[t]), 0.0) for t in REWARD_TERMS}


def shortest_path(x: RewardInputs, p: RewardParams, agent: AgentConfig) -> jnp.ndarray:
    """The shortest-path reward of Unity's ShortestPathAgentTrain (f32[], per decision).

    ``walk = (1 - s |walk| / 180)^8 * 0.01`` and ``look = (1 - s |look| / 180)^8 * 0.01`` (angles in
    degrees) with the error strength ``s = |d / (2 + d)|``, ``d = distance - 1``: a reward that is
    largest when the drone flies and looks at the target and whose angle sensitivity fades near
    it; plus the directional-speed penalty ``-strength * e / (2 + e)``,
    ``e = |min(v_along - target_speed, 0)|``, off while voxels are in view for agents with speed
    sensitivity to the FOV. Scales, exponent and speed strength come from ``p``.
    """
    d = x.target_dist - 1.0
    s = jnp.abs(d / (2.0 + d))
    base = lambda a: jnp.clip(1.0 - s * jnp.abs(a) / jnp.pi, 0.0, 1.0) ** p.shortest_path_power
    e = jnp.abs(jnp.minimum(x.speed_to_target - x.target_speed, 0.0))
    speed = -p.shortest_path_speed * e / (2.0 + e)
    if agent.speed_off_in_fov:
        speed = jnp.where(x.voxels_in_view, 0.0, speed)
    walk = p.shortest_path_walk * base(x.walk_angle)
    return walk + p.shortest_path_look * base(x.look_angle) + speed
