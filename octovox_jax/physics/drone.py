"""The MJX drone: Unity-equivalent actuation, MJX contacts with ground and walls, grid collisions.

World: metres, z up; the body frame is the world frame turned by the yaw about +z (no roll or
pitch): body +x forward, +y left, +z up. The action is (forward, lateral, vertical, turn) in
[-1, 1]^4; positive lateral moves left, positive turn raises the yaw (counter-clockwise from above).

Each physics step reproduces Unity's PhysX update (thesis eq. 3.2-3.3): a body-frame velocity
change, first-order damping ``max(0, 1 - c dt)``, the speed clamps, then the contact solve and a
semi-implicit position update. In MJX the target velocity u is imposed through ``qfrc_applied =
M (u - qvel) / dt`` on a model without damping or gravity, so MuJoCo's Euler step gives u exactly
in free flight and adds the ground/wall contacts. The kinematic mode (thesis eq. 3.4-3.5) uses
u = the commanded velocity. Obstacles and objects are checked against the occupancy grid every
physics step (``collision.py``). docs/physics.md derives the update from PhysX's sources and
converts between Unity's left-handed frame and ours.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from mujoco import mjx

from octovox_jax.physics import collision
from octovox_jax.physics.config import KINEMATIC, DroneConfig, DroneParams
from octovox_jax.physics.model import build_model, model_info
from octovox_jax.scenes.bank import SceneBank


@struct.dataclass
class DroneState:
    """Drone state between decisions (unbatched; vmap adds a leading env axis).

    MuJoCo rebuilds every derived quantity from these each step, so the full mjx.Data is not kept.
    """

    qpos: jax.Array  # f32[4] (x, y, z, yaw): capsule centre in world metres, yaw in rad [-pi, pi)
    qvel: jax.Array  # f32[4] world linear velocity (m/s) and yaw rate (rad/s)
    qacc_warmstart: jax.Array  # f32[4] last joint accelerations (constraint-solver warm start)

    @property
    def pos(self) -> jax.Array:
        """f32[3] capsule centre, world metres."""
        return self.qpos[..., :3]

    @property
    def yaw(self) -> jax.Array:
        """f32[] heading about +z in radians; body +x points at (cos yaw, sin yaw, 0)."""
        return self.qpos[..., 3]

    @property
    def quat(self) -> jax.Array:
        """f32[4] orientation quaternion (w, x, y, z), MuJoCo order."""
        half = 0.5 * self.yaw
        zero = jnp.zeros_like(half)
        return jnp.stack([jnp.cos(half), zero, zero, jnp.sin(half)], axis=-1)

    @property
    def lin_vel(self) -> jax.Array:
        """f32[3] linear velocity in the world frame, m/s."""
        return self.qvel[..., :3]

    @property
    def lin_vel_body(self) -> jax.Array:
        """f32[3] linear velocity in the body frame (forward, left, up), m/s."""
        return world_to_body(self.lin_vel, self.yaw)

    @property
    def ang_vel(self) -> jax.Array:
        """f32[3] angular velocity (body frame = world frame for yaw-only motion), rad/s."""
        w = self.qvel[..., 3]
        zero = jnp.zeros_like(w)
        return jnp.stack([zero, zero, w], axis=-1)


@struct.dataclass
class Contact:
    """What the drone touched during one decision (OR over its physics steps)."""

    hit_ground: jax.Array  # bool[] MJX contact with the ground plane
    hit_boundary: jax.Array  # bool[] MJX contact with a wall (or ceiling), or a boundary cell
    hit_obstacle: jax.Array  # bool[] an obstacle cell (material 2)
    hit_object: jax.Array  # i32[] slot of the first object touched, -1 for none
    outside: jax.Array  # bool[] capsule centre outside the scene box [0, size) after the decision
    any: jax.Array  # bool[] any of the hits above (outside excluded)


def body_to_world(v: jax.Array, yaw: jax.Array) -> jax.Array:
    """Rotate body-frame vectors f32[..., 3] to the world frame by yaw f32[...]."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


def world_to_body(v: jax.Array, yaw: jax.Array) -> jax.Array:
    """Rotate world-frame vectors f32[..., 3] into the body frame of yaw f32[...]."""
    return body_to_world(v, -yaw)


def sanitize_action(action: jax.Array) -> jax.Array:
    """NaN -> 0, +-inf -> +-1, then clip to [-1, 1]. f32[4] -> f32[4]."""
    a = jnp.asarray(action, jnp.float32)
    return jnp.clip(jnp.nan_to_num(a, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)


def _clamp_norm(v: jax.Array, limit: jax.Array) -> jax.Array:
    n2 = jnp.sum(jnp.square(v), axis=-1, keepdims=True)
    scale = jnp.where(n2 > limit * limit, limit * jax.lax.rsqrt(jnp.maximum(n2, 1e-30)), 1.0)
    return v * scale


def target_velocity(
    qvel: jax.Array, yaw: jax.Array, action: jax.Array, params: DroneParams, config: DroneConfig
) -> jax.Array:
    """The velocity PhysX (or the kinematic mode) reaches this physics step before contacts.

    Args:
        qvel: f32[4] current world linear velocity and yaw rate.
        yaw: f32[] current yaw (the body frame the inputs act in, as Unity's transform at
            FixedUpdate time).
        action: f32[4] sanitized action (forward, lateral, vertical, turn).
        params: traced dynamics constants.
        config: static config (mode, timestep).

    Returns:
        f32[4] target world linear velocity and yaw rate.
    """
    dt = config.timestep
    turn = jnp.clip(params.turn_gain * action[3], -1.0, 1.0)
    if config.mode == KINEMATIC:
        lin = body_to_world(action[:3] * params.kinematic_speed, yaw)
        return jnp.concatenate([lin, (turn * params.kinematic_turn_rate)[None]])
    dv = body_to_world(action[:3] * (params.eta1 * params.move_speed), yaw)
    lin = (qvel[:3] + dv) * jnp.maximum(1.0 - params.linear_drag * dt, 0.0)
    ang = (qvel[3] + turn * params.eta2) * jnp.maximum(1.0 - params.angular_drag * dt, 0.0)
    lin = _clamp_norm(lin, params.max_linear_velocity)
    ang = jnp.clip(ang, -params.max_angular_velocity, params.max_angular_velocity)
    return jnp.concatenate([lin, ang[None]])


class Drone:
    """The drone of one scene size: builds the MuJoCo/MJX models once; pure step functions.

    Usage::

        drone = Drone(DroneConfig(), scene_size=(sx, sy, sz))
        ds = drone.reset(pos, yaw)
        ds, contact = drone.step(ds, action, bank, layout, key)   # one decision

    ``step`` works on one env and is meant to be vmapped (per-env ``layout``, shared ``bank``).
    """

    def __init__(
        self,
        config: DroneConfig | None = None,
        scene_size: tuple[float, float, float] = (32.0, 32.0, 16.0),
    ):
        config = DroneConfig() if config is None else config
        self.config = config
        self.scene_size = tuple(float(s) for s in scene_size)
        self.mj_model: mujoco.MjModel = build_model(config, self.scene_size)
        self.info = model_info(self.mj_model, config)
        self.mjx_model = mjx.put_model(self.mj_model)
        self._data0 = mjx.make_data(self.mj_model)
        self.params: DroneParams = config.params()

    # ------------------------------------------------------------------ state
    def reset(self, pos: jax.Array, yaw: jax.Array) -> DroneState:
        """A drone at rest at ``pos`` f32[3] (capsule centre) with heading ``yaw`` f32[]."""
        pos = jnp.asarray(pos, jnp.float32)
        yaw = jnp.asarray(yaw, jnp.float32)
        zeros = jnp.zeros(4, jnp.float32)
        return DroneState(
            qpos=jnp.concatenate([pos, _wrap_angle(yaw)[None]]), qvel=zeros, qacc_warmstart=zeros
        )

    # ------------------------------------------------------------- one substep
    def applied_force(
        self, ds: DroneState, action: jax.Array, params: DroneParams | None = None
    ) -> jax.Array:
        """qfrc_applied f32[4] with which the Euler step reaches ``target_velocity``."""
        params = self.params if params is None else params
        u = target_velocity(ds.qvel, ds.yaw, action, params, self.config)
        m = jnp.asarray(self.info.mass_diag, jnp.float32)
        return m * (u - ds.qvel) / self.config.timestep

    def physics_step(
        self, ds: DroneState, action: jax.Array, params: DroneParams | None = None
    ) -> tuple[DroneState, jax.Array, jax.Array]:
        """One MJX physics step (no grid check, no truncation) for a sanitized action f32[4].

        Returns:
            (state, hit_ground bool[], hit_wall bool[]) from MJX's contacts of this step.
        """
        qfrc = self.applied_force(ds, action, params)
        d = self._data0.replace(
            qpos=ds.qpos, qvel=ds.qvel, qacc_warmstart=ds.qacc_warmstart, qfrc_applied=qfrc
        )
        d = mjx.step(self.mjx_model, d)
        con = d._impl.contact
        touching = con.dist <= self.config.contact_margin  # bool[ncon]
        g = con.geom  # i32[ncon, 2]
        on = lambda gid: jnp.any(touching & ((g[:, 0] == gid) | (g[:, 1] == gid)))
        hit_ground = on(self.info.ground_geom)
        hit_wall = jnp.any(jnp.stack([on(w) for w in self.info.wall_geoms]))
        new = DroneState(qpos=d.qpos, qvel=d.qvel, qacc_warmstart=d.qacc_warmstart)
        return new, hit_ground, hit_wall

    # --------------------------------------------------------------- decision
    def step(
        self,
        ds: DroneState,
        action: jax.Array,
        bank: SceneBank | None = None,
        layout: jax.Array | None = None,
        key: jax.Array | None = None,
        params: DroneParams | None = None,
        active: jax.Array | None = None,
    ) -> tuple[DroneState, Contact]:
        """One decision: ``config.substeps`` physics steps with the same action.

        Args:
            ds: current state.
            action: f32[4] (forward, lateral, vertical, turn); NaN -> 0, clipped to [-1, 1].
            bank: scene bank for obstacle/object collisions, or None for the bare drone (MJX
                ground/wall contacts only).
            layout: i32[] this env's layout in ``bank`` (required with a bank).
            key: PRNG key, required when motor noise is compiled in (config.motor_noise > 0).
            params: traced dynamics constants (default: the config's).
            active: bool[K] object slots that exist now (inactive objects' cells are empty for
                the collision test); None: every slot.

        Returns:
            (new state, Contact of this decision).
        """
        cfg = self.config
        params = self.params if params is None else params
        action = sanitize_action(action)
        self._check_step_args(bank, layout, key)
        noisy = cfg.motor_noise > 0
        keys = jax.random.split(key, cfg.substeps) if noisy else jnp.zeros((cfg.substeps, 0))

        def substep(carry, sub_key):
            ds, ground, boundary, obstacle, obj = carry
            a = action
            if noisy:
                a = jnp.clip(a + params.motor_noise * jax.random.normal(sub_key, (4,)), -1.0, 1.0)
            new, hit_ground, hit_wall = self.physics_step(ds, a, params)
            p0 = ds.qpos[:3]
            disp = self._guard_motion(p0, new.qpos[:3])
            qpos = new.qpos.at[:3].set(p0 + disp)
            qvel = new.qvel
            if bank is not None:
                sweep = self._sweep(bank, layout, active, p0, disp)
                hit_wall = hit_wall | sweep.boundary
                obstacle = obstacle | sweep.obstacle
                obj = jnp.where(obj >= 0, obj, sweep.slot)
                if cfg.stop_on_collision:
                    qpos = jnp.where(sweep.stopped, qpos.at[:3].set(sweep.p_stop), qpos)
                    qvel = jnp.where(sweep.stopped, qvel.at[:3].set(0.0), qvel)
            ds = DroneState(qpos=qpos, qvel=qvel, qacc_warmstart=new.qacc_warmstart)
            return (ds, ground | hit_ground, boundary | hit_wall, obstacle, obj), None

        false = jnp.zeros((), bool)
        init = (ds, false, false, false, jnp.asarray(collision.NO_OBJECT, jnp.int32))
        (ds, ground, boundary, obstacle, obj), _ = jax.lax.scan(substep, init, keys)
        ds = ds.replace(qpos=ds.qpos.at[3].set(_wrap_angle(ds.qpos[3])))
        return ds, self._contact(ds, ground, boundary, obstacle, obj)

    def _check_step_args(
        self, bank: SceneBank | None, layout: jax.Array | None, key: jax.Array | None
    ) -> None:
        """Trace-time checks of ``step``'s optional arguments."""
        if bank is not None:
            if layout is None:
                raise ValueError("step with a bank needs the env's layout index")
            if tuple(float(x) for x in bank.info.size) != self.scene_size:
                raise ValueError(
                    f"bank scene size {bank.info.size} != drone scene size {self.scene_size}"
                )
        if self.config.motor_noise > 0 and key is None:
            raise ValueError("motor noise is on (config.motor_noise > 0): pass a PRNG key")

    def _guard_motion(self, p0: jax.Array, p1: jax.Array) -> jax.Array:
        """Speed guard: the motion f32[3] from ``p0`` toward ``p1``, never longer than the grid
        check covers (``config.max_step_motion``)."""
        disp = p1 - p0
        dist = jnp.sqrt(jnp.sum(jnp.square(disp)))
        return disp * jnp.minimum(1.0, self.config.max_step_motion / jnp.maximum(dist, 1e-12))

    def _sweep(
        self,
        bank: SceneBank,
        layout: jax.Array,
        active: jax.Array | None,
        p0: jax.Array,
        disp: jax.Array,
    ) -> _Sweep:
        """The occupancy-grid check of one physics step's motion ``disp`` f32[3] from ``p0``
        f32[3], at ``sweep_samples`` capsule poses along it; only the first touching pose
        counts (the drone never gets past it)."""
        cfg = self.config
        samples = cfg.sweep_samples
        fractions = jnp.arange(1, samples + 1, dtype=jnp.float32) / samples  # f32[S]
        centers = p0[None] + fractions[:, None] * disp[None]  # f32[S, 3]
        hits = collision.capsule_hits(
            bank.occ,
            layout,
            centers,
            pitch=bank.info.pitch,
            radius=cfg.radius,
            half_segment=cfg.half_segment,
            span=cfg.max_step_motion * (samples - 1) / samples,
            active=active,
        )
        stop = hits.solid | (hits.boundary if cfg.stop_on_boundary else False)
        first = jnp.argmax(stop)  # first pose that touches; 0 when none
        stopped = jnp.any(stop)
        upto = jnp.arange(samples) <= jnp.where(stopped, first, samples - 1)
        boundary = jnp.any(hits.boundary & upto)
        obstacle = jnp.any(hits.obstacle & upto)
        slot = jnp.where(stopped, hits.object_slot[first], collision.NO_OBJECT)
        # The last free checked pose (the step's start when the first pose already touches).
        free = jnp.where(first > 0, fractions[jnp.maximum(first - 1, 0)], 0.0)
        return _Sweep(
            stopped=stopped,
            p_stop=p0 + free * disp,
            boundary=boundary,
            obstacle=obstacle,
            slot=slot,
        )

    def _contact(
        self,
        ds: DroneState,
        ground: jax.Array,
        boundary: jax.Array,
        obstacle: jax.Array,
        obj: jax.Array,
    ) -> Contact:
        """The decision's ``Contact`` from its substeps' hits and the final state."""
        size = jnp.asarray(self.scene_size, jnp.float32)
        outside = jnp.any((ds.pos < 0.0) | (ds.pos >= size))
        return Contact(
            hit_ground=ground,
            hit_boundary=boundary,
            hit_obstacle=obstacle,
            hit_object=obj,
            outside=outside,
            any=ground | boundary | obstacle | (obj >= 0),
        )


class _Sweep(NamedTuple):
    """One physics step's occupancy-grid check (``Drone._sweep``)."""

    stopped: jax.Array  # bool[] some checked pose touches an obstacle or object cell
    p_stop: jax.Array  # f32[3] the last free checked pose
    boundary: jax.Array  # bool[] a boundary cell is touched up to the first touching pose
    obstacle: jax.Array  # bool[] an obstacle cell is touched up to it
    slot: jax.Array  # i32[] the object slot of the first touching pose, NO_OBJECT for none


def _wrap_angle(a: jax.Array) -> jax.Array:
    """Angle to [-pi, pi)."""
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi
