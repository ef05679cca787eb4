"""The evaluation baselines: uniform random actions and a scripted reference controller.

``random_policy`` is the thesis' random agent (actions uniform in [-1, 1]). ``scripted_policy``
runs ``ScriptedController``: fly to the next unscanned object and circle it facing it.

The controller is a sanity baseline with privileged information (the object centres, voxels and
the bank's occupancy grid): it proves the drone, the sensors, the scanner and the rewards fit
together, and it is the scripted baseline of ``eval.py``. It is a pure function of the env's
state, so it runs batched under ``jit`` like a policy.

How it travels, circles an object and keeps clear of obstacles (a control barrier on the
collision test's own geometry): docs/evaluation.md, "The scripted controller".
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.env.env import OctovoxEnv, OctovoxState
from octovox_jax.eval.rollout import Policy
from octovox_jax.physics.drone import world_to_body
from octovox_jax.rl.acting import UniformPolicy
from octovox_jax.scenes.bank import BOUNDARY, OBSTACLE, VOC_CLASSES


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains and geometry of the scripted controller (metres, m/s, radians, decisions).

    Attributes:
        standoff: horizontal metres kept between the drone and the object's closest voxel (the
            scanner's sphere reaches 6 m ahead, centred 3 m ahead).
        cruise_clearance: metres between the capsule's bottom and the layout's highest obstacle
            or object cell while travelling (the cruise height is at least ``cruise_height``).
        cruise_height: lowest cruise height.
        min_height: lowest flight height (the capsule's half height is 0.75 m).
        above: metres above the object's top the bobbing reaches (roofs seen at about 30
            degrees of elevation from the standoff; the line of sight accepts 20).
        bob_period: decisions per up-and-down cycle while circling; not a divisor of a lap
            (about 120 decisions round a 1 m object), so that a given side is passed at a
            different height every lap.
        low_height: height of the low pass round cars.
        low_standoff: standoff of the low pass round cars.
        near: metres from the object's footprint within which the drone stops cruising.
        timeout: decisions spent on objects since the last completion before the next nearest
            open object becomes the target (leftovers of hard objects do not stall the run).
        orbit_speed: sideways speed while circling.
        travel_speed: speed while cruising.
        near_speed: speed cap near the object.
        turn_gain: turn input per radian of heading error.
        approach_gain: speed towards the standoff per metre of distance error (1/s).
        climb_gain: vertical speed per metre of height error (1/s).
        margin: capsule-to-cell clearance (metres) below which the barrier pushes the drone away.
        barrier_gain: allowed approach speed per metre of clearance above ``margin`` (1/s).
        influence: clearance (metres) beyond which cells do not bound the velocity.
        velocity_gain: feed-forward on the velocity error (the action leads the set-point).
    """

    standoff: float = 2.5
    cruise_clearance: float = 1.5
    cruise_height: float = 5.0
    min_height: float = 0.9
    above: float = 2.0
    bob_period: int = 74
    low_height: float = 0.78
    low_standoff: float = 3.8
    near: float = 6.0
    timeout: int = 600
    orbit_speed: float = 2.4
    travel_speed: float = 3.0
    near_speed: float = 4.0
    turn_gain: float = 2.0
    approach_gain: float = 2.0
    climb_gain: float = 3.0
    margin: float = 0.35
    barrier_gain: float = 1.0
    influence: float = 2.0
    velocity_gain: float = 1.0


# Occupied cells gathered round the drone per axis (x, y, z): +-4 m sideways, +-3 m in height.
WINDOW = (9, 9, 7)
# The nearest cells whose barrier constraints are applied (two passes of projections).
BARRIERS = 12


class ScriptedController:
    """``action = controller(core)`` for one env (vmap it); docs/evaluation.md describes it."""

    def __init__(self, env: OctovoxEnv, config: ControllerConfig = ControllerConfig()):
        self.env = env
        self.config = config
        bank = env.bank
        pitch = float(bank.info.pitch)
        occ = np.asarray(bank.occ)
        # Cruise height per layout: above the highest obstacle or object cell.
        solid = occ >= OBSTACLE
        z_top = np.where(solid.any(axis=(1, 2)), np.arange(occ.shape[3]) + 1, 0).max(-1)
        cruise = z_top * pitch + config.cruise_clearance + env.config.drone.half_height
        self.cruise = jnp.asarray(np.maximum(cruise, config.cruise_height), jnp.float32)  # f32[L]
        self.is_car = jnp.asarray(np.asarray(bank.obj_class) == VOC_CLASSES.index("car"))

    def centres(self, core: OctovoxState) -> jax.Array:
        """f32[K, 3] mean of each object's voxel centres (its own: independent of the scoring's
        pre-scanned voxels)."""
        bank = self.env.bank
        valid = bank.vox_valid[core.layout]  # bool[K, V]
        total = jnp.sum(jnp.where(valid[..., None], bank.vox_pos[core.layout], 0.0), axis=1)
        return total / jnp.maximum(jnp.sum(valid, axis=1), 1)[:, None]

    def target(self, core: OctovoxState) -> tuple[jax.Array, jax.Array]:
        """(slot i32[], exists bool[]): the object the controller works on.

        The open object nearest to the spawn point, or, once ``timeout`` decisions have passed
        since the last completion (or the start), the next one, and so on round the open objects.
        """
        centres = self.centres(core)
        open_ = core.active & ~core.done_objects
        # Ranked from the spawn point, a fixed order: ranked from the drone, the order would flip
        # as soon as it left a timed-out object for the next one.
        d = jnp.linalg.norm(centres[:, :2] - core.spawn[:2], axis=-1)
        order = jnp.argsort(jnp.where(open_, d, jnp.inf))  # open slots first, nearest first
        n_open = jnp.sum(open_)
        since = core.steps - jnp.maximum(jnp.max(core.goal_times), 0.0).astype(jnp.int32)
        skip = (since // self.config.timeout) % jnp.maximum(n_open, 1)
        return order[skip], n_open > 0

    def clearance(self, core: OctovoxState) -> tuple[jax.Array, jax.Array]:
        """(clear f32[N], away f32[N, 3]) for the N cells of the window round the drone.

        ``clear``: distance from the drone's capsule to each cell minus the capsule radius (the
        collision test touches a cell when it is < 0), +inf for free cells. ``away``: unit vector
        from the cell's closest point towards the capsule's axis.
        """
        env = self.env
        bank, d = env.bank, env.config.drone
        pitch = float(bank.info.pitch)
        grid = bank.occ.shape[1:]
        pos = core.drone.pos
        base = jnp.floor(pos / pitch).astype(jnp.int32) - jnp.asarray(WINDOW) // 2
        idx = [base[a] + jnp.arange(WINDOW[a], dtype=jnp.int32) for a in range(3)]
        inside = [(i >= 0) & (i < grid[a]) for a, i in enumerate(idx)]
        clipped = [jnp.clip(i, 0, grid[a] - 1) for a, i in enumerate(idx)]
        codes = bank.occ[
            core.layout,
            clipped[0][:, None, None],
            clipped[1][None, :, None],
            clipped[2][None, None, :],
        ].astype(jnp.int32)
        # Beyond the grid's sides is outside the scene (solid); below it is the ground (MJX's),
        # above it open sky.
        out_xy = ~(inside[0][:, None, None] & inside[1][None, :, None])
        below = (idx[2] < 0)[None, None, :]
        above = (idx[2] >= grid[2])[None, None, :]
        occupied = ((codes >= BOUNDARY) | out_xy) & ~below & ~above
        lo = [i.astype(jnp.float32) * pitch for i in idx]
        # Signed gaps per axis from the capsule's axis segment to the cell box (cell minus drone).
        gx = jnp.maximum(lo[0] - pos[0], 0.0) - jnp.maximum(pos[0] - (lo[0] + pitch), 0.0)
        gy = jnp.maximum(lo[1] - pos[1], 0.0) - jnp.maximum(pos[1] - (lo[1] + pitch), 0.0)
        h = d.half_segment
        gz = jnp.maximum(lo[2] - (pos[2] + h), 0.0) - jnp.maximum(
            (pos[2] - h) - (lo[2] + pitch), 0.0
        )
        g = jnp.stack(
            jnp.broadcast_arrays(gx[:, None, None], gy[None, :, None], gz[None, None, :]), axis=-1
        ).reshape(-1, 3)
        dist = jnp.linalg.norm(g, axis=-1)
        clear = jnp.where(occupied.reshape(-1), dist - d.radius, jnp.inf)
        away = -g / jnp.maximum(dist, 1e-6)[:, None]
        return clear, away

    def safe_velocity(self, core: OctovoxState, v: jax.Array) -> jax.Array:
        """The wanted world velocity f32[3] bounded by the barriers of the cells round the drone."""
        cfg = self.config
        clear, away = self.clearance(core)
        neg, nearest = jax.lax.top_k(-clear, BARRIERS)
        clear, away = -neg, away[nearest]
        # Towards cell i (along -away_i) at most barrier_gain * (clear_i - margin) m/s; cells
        # beyond ``influence`` (and free ones, +inf) do not bound it.
        limit = cfg.barrier_gain * (clear - cfg.margin)
        active = clear < cfg.influence
        for _ in range(2):
            for i in range(BARRIERS):
                towards = -jnp.dot(v, away[i])
                excess = jnp.where(active[i], jnp.maximum(towards - limit[i], 0.0), 0.0)
                v = v + excess * away[i]
        return v

    def __call__(self, core: OctovoxState) -> jax.Array:
        """f32[4] action (forward, lateral, vertical, turn) for one env.

        Far away it climbs vertically to the cruise height, then flies level to the object. Near
        it, it keeps ``standoff`` metres from the object's closest voxel (so elongated objects
        such as a bus stay within the scanner's reach), faces the nearest unscanned voxel, slides
        sideways round the footprint towards that voxel's side and bobs in height. Every motion
        goes through the safety filter.
        """
        cfg, env = self.config, self.env
        bank = env.bank
        i, has = self.target(core)
        pos, yaw = core.drone.pos, core.drone.yaw
        vox = bank.vox_pos[core.layout, i]  # f32[V, 3]
        valid = bank.vox_valid[core.layout, i]
        todo = valid & ~core.scanned[i]
        horiz = jnp.linalg.norm(vox[:, :2] - pos[:2], axis=-1)
        surface = jnp.min(jnp.where(valid, horiz, jnp.inf))  # metres to the object's footprint
        j = jnp.argmin(jnp.where(todo, jnp.linalg.norm(vox - pos, axis=-1), jnp.inf))
        u = vox[j]
        centre = self.centres(core)[i]
        far = surface > cfg.near
        cruise = self.cruise[core.layout]

        # Height near the object: bob between the lowest height and well above the top (the
        # scanner looks horizontally; roofs need about 20 degrees of elevation). Round a car
        # every third cycle is a low, wide pass instead (a third, not every other one: the
        # passes would lock to the same half of the lap).
        top = jnp.max(jnp.where(valid, vox[:, 2], 0.0))
        phase = jnp.sin(2 * jnp.pi * core.steps / cfg.bob_period)
        lo, hi = cfg.min_height, top + cfg.above
        bob = 0.5 * (lo + hi) + 0.5 * (hi - lo) * phase
        low_pass = self.is_car[core.layout, i] & ((core.steps // cfg.bob_period) % 3 == 2)
        standoff = jnp.where(low_pass, cfg.low_standoff, cfg.standoff)
        bob = jnp.where(low_pass, cfg.low_height, bob)

        # Travel: climb on the spot to the cruise height, then fly level towards the object.
        to_centre = centre[:2] - pos[:2]
        dir_c = to_centre / jnp.maximum(jnp.linalg.norm(to_centre), 1e-6)
        climbing = pos[2] < cruise - 0.5
        travel_xy = jnp.where(climbing, 0.0, cfg.travel_speed) * dir_c
        v_travel = jnp.concatenate([travel_xy, cfg.climb_gain * (cruise - pos[2:])])

        # Near: radial speed towards the standoff, sideways round the object while facing the
        # nearest unscanned voxel (not while turning towards it), height to the bob.
        to_u = u[:2] - pos[:2]
        heading_err_u = _wrap(jnp.arctan2(to_u[1], to_u[0]) - yaw)
        turning = jnp.abs(heading_err_u) > 0.6
        radial = jnp.clip(cfg.approach_gain * (surface - standoff), -cfg.near_speed, cfg.near_speed)
        fwd = jnp.stack([jnp.cos(yaw), jnp.sin(yaw)])
        left = jnp.stack([-jnp.sin(yaw), jnp.cos(yaw)])
        side = jnp.where(turning, 0.0, cfg.orbit_speed)
        v_xy = radial * fwd + side * left
        v_near = jnp.concatenate([v_xy, cfg.climb_gain * (bob - pos[2:])])
        speed = jnp.linalg.norm(v_near)
        v_near = v_near * jnp.minimum(1.0, cfg.near_speed / jnp.maximum(speed, 1e-6))
        v_obj = jnp.where(far, v_travel, v_near)

        # Nothing left to scan: cruise ahead at the cruise height (explores instead of idling).
        v_idle = jnp.concatenate(
            [0.5 * cfg.travel_speed * fwd, cfg.climb_gain * (cruise - pos[2:])]
        )
        v = jnp.where(has, v_obj, v_idle)
        v = v.at[2].set(jnp.maximum(v[2], cfg.climb_gain * (cfg.low_height - pos[2])))
        v = self.safe_velocity(core, v)

        # Velocity set-point -> inputs (steady speed top_speed at full input), led by the error.
        cmd = v + cfg.velocity_gain * (v - core.drone.lin_vel)
        a = world_to_body(cmd, yaw) / env.top_speed
        a = a / jnp.maximum(1.0, jnp.max(jnp.abs(a)))
        look = jnp.where(far, centre[:2] - pos[:2], to_u)
        look = jnp.where(has, look, fwd)
        heading_err = _wrap(jnp.arctan2(look[1], look[0]) - yaw)
        turn = jnp.where(has, jnp.clip(cfg.turn_gain * heading_err, -1.0, 1.0), 0.1)
        return jnp.concatenate([a, turn[None]])


def _wrap(a: jax.Array) -> jax.Array:
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


# ----------------------------------------------------------------------------------------------
# The baselines as evaluation policies
# ----------------------------------------------------------------------------------------------


def random_policy(action_size: int = 4) -> Policy:
    """Uniform actions in [-1, 1] (the thesis' random agent)."""
    uniform = UniformPolicy(action_size)

    def act(obs: dict, core: OctovoxState, key: jax.Array) -> jax.Array:
        del core
        return uniform.act(None, obs, key)

    return act


def scripted_policy(env: OctovoxEnv) -> Policy:
    """The scripted controller (privileged: it reads the object centres), vmapped."""
    ctrl = jax.vmap(ScriptedController(env))

    def act(obs: dict, core: OctovoxState, key: jax.Array) -> jax.Array:
        del obs, key
        return ctrl(core)

    return act
