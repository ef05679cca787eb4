"""Drone configuration: static (shape- and model-setting) config and traced dynamics parameters.

``DroneConfig`` is frozen and hashable: it decides the MuJoCo model (timestep, capsule, mass,
contact and solver settings), the number of substeps, the collision sampling (which sets array
shapes) and the defaults of the traced parameters. ``DroneParams`` holds the dynamics constants that
may be traced, vmapped or randomized (drags, gains, speeds, noise level); ``DroneConfig.params()``
gives the defaults.

All defaults are the thesis' Unity rigidbody and eq. 3.2-3.5.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from flax import struct

PHYSICS = "physics"
KINEMATIC = "kinematic"
MODES = (PHYSICS, KINEMATIC)


@struct.dataclass
class DroneParams:
    """Traced dynamics constants (all float32 scalars).

    Attributes:
        linear_drag: PhysX linear damping c_lin in 1/s (Unity Rigidbody.drag).
        angular_drag: PhysX angular damping c_ang in 1/s (Unity Rigidbody.angularDrag).
        eta1: eq. 3.2 gain on the translation inputs.
        eta2: eq. 3.3 gain on the turn input, in rad/s of yaw-rate change per physics step.
        move_speed: Unity move speed; the body-frame velocity change per physics step is
            eta1 * move_speed * a (m/s).
        turn_gain: beta of eq. 3.3/3.5, applied before the turn input is clipped to [-1, 1].
        max_linear_velocity: PhysX maxLinearVelocity clamp in m/s (applied after damping).
        max_angular_velocity: PhysX/Unity maxAngularVelocity clamp in rad/s (Unity default 7).
        kinematic_speed: eq. 3.4 translation speed in m/s at full input (kinematic mode).
        kinematic_turn_rate: eq. 3.5 yaw rate in rad/s at full turn input (kinematic mode).
        motor_noise: standard deviation of the Gaussian noise added to each action component every
            physics step (only used when DroneConfig.motor_noise > 0 compiled the noise in).
    """

    linear_drag: jnp.ndarray  # f32[]
    angular_drag: jnp.ndarray  # f32[]
    eta1: jnp.ndarray  # f32[]
    eta2: jnp.ndarray  # f32[]
    move_speed: jnp.ndarray  # f32[]
    turn_gain: jnp.ndarray  # f32[]
    max_linear_velocity: jnp.ndarray  # f32[]
    max_angular_velocity: jnp.ndarray  # f32[]
    kinematic_speed: jnp.ndarray  # f32[]
    kinematic_turn_rate: jnp.ndarray  # f32[]
    motor_noise: jnp.ndarray  # f32[]


@dataclasses.dataclass(frozen=True)
class DroneConfig:
    """Static drone configuration (hashable).

    Model (baked into the MjModel):
        timestep: physics step in seconds (Unity fixedDeltaTime).
        substeps: physics steps per decision (ML-Agents DecisionPeriod).
        mass: kg. With VelocityChange inputs the mass only matters for contact response.
        radius: capsule radius in metres.
        height: capsule total height in metres, caps included (Unity CapsuleCollider.height).
        friction: sliding friction against ground and walls (Unity's default PhysicMaterial 0.6),
            used only with condim 3.
        condim: MuJoCo contact dimensionality for ground/walls. 1 (default): frictionless, the
            drone slides along a wall it bumps into; one Newton iteration converges (MJX matches
            the C engine to ~3e-5 m over 300 steps) and it is ~30% cheaper per step. 3: pyramidal
            friction; it needs solver_iterations >= 4 to converge (with 1 iteration MJX and C drift
            apart by ~0.1 m and friction torques the yaw).
        solver_iterations: MJX/MuJoCo constraint-solver iterations (Newton). With 1, MJX runs the
            iteration unconditionally (no while loop), the cheapest setting.
        ls_iterations: line-search iterations of the solver.
        ceiling: add a collision plane at the top of the scene volume.
        wall_inset: metres by which the boundary planes sit inside the scene box (0: at the box
            faces x = 0, x = sx, y = 0, y = sy).

    Actuation:
        mode: "physics" (eq. 3.2-3.3, default) or "kinematic" (eq. 3.4-3.5).
        motor_noise: default std of the per-step action noise; 0 compiles the noise out.

    Occupancy collisions (shape-setting):
        sweep_samples: capsule poses checked per physics step, at fractions k / sweep_samples of the
            step's motion (k = 1..sweep_samples; k = 0 is the previous step's last pose).
        sample_spacing: the largest motion in metres between two checked poses. A step that moves
            further than sweep_samples * sample_spacing is truncated to that length (a speed guard
            that only acts above sweep_samples * sample_spacing / timestep = 10 m/s by default, well
            above the 4.8 m/s per axis the dynamics reach), so no motion is ever left unchecked.
        stop_on_collision: move the drone back to its last free checked pose and zero its linear
            velocity when it touches an obstacle or object cell (it can never enter one).
        stop_on_boundary: treat boundary cells (material 1) like obstacles. Off by default: the MJX
            walls push the drone back and boundary cells only raise ``hit_boundary``.
        contact_margin: a MuJoCo contact counts as a hit when its distance is <= this (metres).

    Traced-parameter defaults: see ``DroneParams``.
    """

    timestep: float = 0.02
    substeps: int = 5
    mass: float = 10.0
    radius: float = 0.4
    height: float = 1.5
    friction: float = 0.6
    condim: int = 1
    solver_iterations: int = 1
    ls_iterations: int = 4
    ceiling: bool = False
    wall_inset: float = 0.0
    mode: str = PHYSICS
    motor_noise: float = 0.0
    sweep_samples: int = 2
    sample_spacing: float = 0.1
    stop_on_collision: bool = True
    stop_on_boundary: bool = False
    contact_margin: float = 0.0
    # defaults of the traced DroneParams
    linear_drag: float = 2.0
    angular_drag: float = 0.5
    eta1: float = 0.1
    eta2: float = 0.05
    move_speed: float = 2.0
    turn_gain: float = 1.0
    max_linear_velocity: float = 10.0
    max_angular_velocity: float = 7.0
    kinematic_speed: float = 5.0
    kinematic_turn_rate: float = 5.0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"unknown drone mode {self.mode!r}; valid: {', '.join(MODES)}")
        if self.condim not in (1, 3):
            raise ValueError(f"condim must be 1 or 3, got {self.condim}")
        if self.height < 2 * self.radius:
            raise ValueError(f"capsule height {self.height} < 2 * radius {self.radius}")
        if self.substeps < 1 or self.sweep_samples < 1 or self.sample_spacing <= 0:
            raise ValueError("substeps and sweep_samples must be >= 1, sample_spacing > 0")
        if self.motor_noise < 0:
            raise ValueError(f"motor_noise must be >= 0, got {self.motor_noise}")

    @property
    def half_height(self) -> float:
        """Half the capsule's total height (centre to the tip of a cap), metres."""
        return 0.5 * self.height

    @property
    def half_segment(self) -> float:
        """Half-length of the capsule's inner segment (MuJoCo capsule size[1]), metres."""
        return 0.5 * self.height - self.radius

    @property
    def decision_dt(self) -> float:
        """Simulated seconds per decision."""
        return self.timestep * self.substeps

    @property
    def max_step_motion(self) -> float:
        """Longest motion of one physics step that the occupancy check covers, metres."""
        return self.sweep_samples * self.sample_spacing

    def params(self) -> DroneParams:
        """The traced dynamics parameters with this config's defaults."""
        f = lambda x: jnp.asarray(x, jnp.float32)
        return DroneParams(
            linear_drag=f(self.linear_drag),
            angular_drag=f(self.angular_drag),
            eta1=f(self.eta1),
            eta2=f(self.eta2),
            move_speed=f(self.move_speed),
            turn_gain=f(self.turn_gain),
            max_linear_velocity=f(self.max_linear_velocity),
            max_angular_velocity=f(self.max_angular_velocity),
            kinematic_speed=f(self.kinematic_speed),
            kinematic_turn_rate=f(self.kinematic_turn_rate),
            motor_noise=f(self.motor_noise),
        )


def steady_speed(linear_drag: float, timestep: float, dv: float) -> float:
    """Top speed along one axis under a constant per-step velocity change ``dv`` (host helper).

    PhysX step: v <- (v + dv) * (1 - c * dt). The fixed point v* = dv * (1 - c dt) / (c dt) is the
    speed a reader sees after each step (Unity's Rigidbody.velocity); right after the impulse it
    peaks at v* + dv = dv / (c dt). Defaults: dv = 0.2, c = 2, dt = 0.02 -> 4.8 m/s (peak 5.0 m/s).
    """
    cdt = linear_drag * timestep
    return dv * (1.0 - cdt) / cdt
