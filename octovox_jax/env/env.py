"""The octovox environment: one unbatched Brax-API env per (agent, scene).

One ``step`` is one decision (0.1 s): 5 MJX physics substeps with collision checks against the
occupancy grid, then perception (scanner, coverage octree, linger, grid-sensor ray fan, simulated
detector and its temporal buffer), then the reward terms of thesis eq. 3.6 and the termination
rules.

The env's own typed state (``OctovoxState``) rides in Brax's ``State.pipeline_state``;
``State.info`` holds only what wrappers need (``truncation``, ``episode_metrics``).

Order of one decision, and why:
    1. ``transition``: physics, scanner (R_VOX), octree rays (R_OCT), linger, collision and
       termination, all reward terms. Terms that depend on the detector (curiosity, S_LIN, voxels in
       view, detection count) use the detections of the observation the agent acted on, i.e. the
       previous decision's: the reward never needs a second ray fan.
    2. ``observe``: the ray fan at the new pose, the detector and buffer, the stacked vector obs.
The auto-reset wrapper swaps a fresh episode's state in between 1 and 2 for envs that are done, so a
reset costs no extra ray fan and always draws a new layout and spawn pose from the scene bank.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from flax import struct

from octovox_jax.api import TRUNCATION, Outcome
from octovox_jax.env import observations as obs_lib
from octovox_jax.env.agents import AgentConfig, parse_agent
from octovox_jax.env.config import (
    DEFAULT_REWARD_PROFILE,
    F1_THESIS_OBJECTS,
    F1_THESIS_VOLUME,
    REWARD_TERMS,
    UNITY_STATS_INTERVAL,
    EnvParams,
    EpisodeConfig,
    RewardParams,
    reward_params,
    thesis_leaf_count,
)
from octovox_jax.env.rewards import RewardInputs, reward_terms
from octovox_jax.maps import octree as octree_lib
from octovox_jax.maps import unity_visits as visits_lib
from octovox_jax.maps.linger import (
    LingerConfig,
    LingerState,
    linger_init,
    linger_update,
    linger_value,
)
from octovox_jax.physics.config import DroneConfig, steady_speed
from octovox_jax.physics.drone import Contact, Drone, DroneState
from octovox_jax.scenes.bank import SceneBank
from octovox_jax.scenes.builder import build_bank
from octovox_jax.scenes.descriptor import list_scenes, load_scene, with_respawn
from octovox_jax.scenes.voxelize import bank_voxel_set, check_voxel_set
from octovox_jax.semantics import detector as det_lib
from octovox_jax.semantics import entropy as ent_lib
from octovox_jax.sensors import grid_sensor as grid_lib
from octovox_jax.sensors import scanner as scan_lib
from octovox_jax.sensors.raycast import RayAccel, RayConfig, build_ray_accel, cast_rays
from octovox_jax.sensors.visibility import bank_scannable


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static configuration of one env (hashable: it sets every array shape).

    Attributes:
        agent: the parsed thesis agent.
        scene: scene name.
        num_layouts: layouts in the scene bank (None: the descriptor's default, 256).
        bank_seed: seed of the scene bank's layouts.
        reward_profile: "unity" (the Unity code's constants, default) or "thesis" (the thesis
            text's); ``env.config.DEFAULT_REWARD_PROFILE``.
        episode: episode structure.
        drone: drone dynamics.
        ray: ray-caster budgets of the octree's 26 rays (the fan and the scanner have their own in
            ``grid`` and ``scanner``). 24 (ray, object) pairs: at 0.5-3 m from an object about one
            of the 26 rays meets an object box and none was left undecided in 512 such poses.
        grid: grid-sensor settings (range is filled in from the scene).
        scanner: scanner settings.
        detector: simulated-detector settings.
        entropy: temporal-buffer settings.
        ground_is_collision: touching the ground counts as a collision (default: the ground only
            pushes back physically, like the Unity island floor).
        compute_fan: cast the grid-sensor fan even for agents that neither see the grid nor use the
            detector (keeps the detection metrics of blind agents; off saves most of a blind
            agent's step time).
        voxel_set: which voxels of an object count: "unity" (default: the thesis' voxelizer,
            Unity's VoxelizerDemo, keeps only the ends of each run of the solid along the
            model's forward axis) or "shell" (every outer-shell voxel); either way only those
            some reachable pose sees; docs/completion.md.
        grid_sampling: how the grid sensor samples its cells: "projected" (every object voxel
            with an unoccluded part in a cell registers there) or "centre" (one ray through each
            cell centre); docs/grid-sensor.md. Ignored when ``grid`` is given.
        respawn: override of the scene's respawn setting (docs/respawn.md): None keeps the
            descriptor's (island-small and island-large: on), False builds the bank without
            reserve slots, True turns it on with the scene's reserve count, an int N with N.
    """

    agent: AgentConfig
    scene: str = "island-large"
    num_layouts: int | None = None
    bank_seed: int = 0
    reward_profile: str = DEFAULT_REWARD_PROFILE
    episode: EpisodeConfig = EpisodeConfig()
    drone: DroneConfig = DroneConfig()
    ray: RayConfig = RayConfig(pair_budget=24)
    grid: grid_lib.GridSensorConfig | None = None
    scanner: scan_lib.ScannerConfig | None = None
    detector: det_lib.DetectorConfig = det_lib.DetectorConfig()
    entropy: ent_lib.EntropyConfig = ent_lib.EntropyConfig()
    ground_is_collision: bool = False
    compute_fan: bool = True
    voxel_set: str = "unity"
    grid_sampling: str = "projected"
    respawn: bool | int | None = None


@struct.dataclass
class EpisodeSums:
    """Per-episode accumulators (sums over decisions), read out as the in-depth metrics."""

    reward: jax.Array  # f32[] episode return so far
    terms: jax.Array  # f32[T] per-term sums, T = len(REWARD_TERMS)
    detections: jax.Array  # f32[] sum of detections
    class_density: jax.Array  # f32[] sum of e
    shannon: jax.Array  # f32[] sum of the buffer's Shannon entropy
    s_lin: jax.Array  # f32[] sum of S_LIN
    lingered: jax.Array  # f32[] decisions with t_n > 0 (the linger count)
    walk_err: jax.Array  # f32[] sum of walk errors to the nearest target (degrees)
    look_err: jax.Array  # f32[] sum of look errors to the nearest target (degrees)
    target_steps: jax.Array  # f32[] decisions that had a target (normalizes the errors)
    collisions: jax.Array  # f32[] penalized collisions
    invalid_actions: jax.Array  # f32[] decisions whose action had NaN/inf or was out of [-1, 1]
    height: jax.Array  # f32[] sum of the drone's height above the ground (m)
    # The running counts as the thesis' Unity agents logged them: sampled every
    # UNITY_STATS_INTERVAL decisions (at decisions 0, 60, 120, ...).
    logged_samples: jax.Array  # f32[] samples taken
    logged_objects: jax.Array  # f32[] sum of the sampled objects-scanned counts
    logged_voxels: jax.Array  # f32[] sum of the sampled voxels-scanned counts
    logged_leaves: jax.Array  # f32[] sum of the sampled leaves-visited counts (Unity's count)


@struct.dataclass
class OctovoxState:
    """Everything one env carries between decisions. K object slots, V voxels, D vector obs."""

    drone: DroneState
    layout: jax.Array  # i32[] this episode's layout in the scene bank
    steps: jax.Array  # i32[] decisions taken in this episode
    spawn: jax.Array  # f32[3] spawn position
    active: jax.Array  # bool[K] visible object slots (sequential mode shows one at a time)
    scanned: jax.Array  # bool[K, V] scanned voxels
    done_objects: jax.Array  # bool[K] objects scanned to the threshold
    octree: octree_lib.OctreeState
    unity_visits: visits_lib.UnityVisits  # leaves visited as Unity counted them
    linger: LingerState
    buffer: ent_lib.SemanticBuffer  # the detector's temporal buffer (last N decisions)
    detections: jax.Array  # i32[] detections of the latest observation
    voxels_in_view: jax.Array  # bool[] the latest grid showed unscanned voxels
    speed_hist: jax.Array  # f32[W] speeds of the last W decisions (ring buffer)
    stack: jax.Array  # f32[S, D] the last S vector observations, newest last
    goal_times: jax.Array  # f32[K] decision at which each slot was completed, -1 if not yet
    wall_contact: jax.Array  # bool[] the previous decision ended touching a boundary wall
    sums: EpisodeSums
    key: jax.Array  # PRNG key


class OctovoxEnv(Env):
    """A thesis agent on a scene (Brax ``Env``: ``reset(rng)``, ``step(state, action)``).

    Its traced constants are an ``EnvParams`` pytree: ``reset(rng, params)`` and
    ``step(state, action, params)`` take one (vmap over it for a sweep); without it they use
    ``default_params``, the values the static config names. The decision is also public in its
    two parts (``api.AutoResetEnv``: ``initial``, ``transition``, ``observe``), which the
    auto-reset wrapper calls.
    """

    def __init__(self, config: EnvConfig, bank: SceneBank | None = None):
        self.config = config
        agent = config.agent
        if bank is None:
            bank = build_bank(
                config.scene,
                num_layouts=config.num_layouts,
                seed=config.bank_seed,
                respawn=config.respawn,
            )
        elif config.respawn is not None and bool(config.respawn) != (bank.info.reserve_objects > 0):
            raise ValueError(
                f"respawn={config.respawn!r} disagrees with the given bank's "
                f"{bank.info.reserve_objects} reserve slots; pass a bank built with it"
            )
        self.bank = bank
        info = bank.info
        self.scene_info = info
        self.accel: RayAccel = build_ray_accel(bank)
        # The bank's boundary walls are its outer ring of cells: the MJX wall planes sit on their
        # inner faces so that "-constrained" agents are pushed back where the walls are drawn.
        drone_cfg = config.drone
        if drone_cfg.wall_inset == 0.0:
            drone_cfg = dataclasses.replace(drone_cfg, wall_inset=info.pitch)
        self.drone = Drone(drone_cfg, scene_size=info.size)
        d = config.drone
        self.top_speed = steady_speed(d.linear_drag, d.timestep, d.eta1 * d.move_speed)
        self.grid_cfg = config.grid or grid_lib.GridSensorConfig(
            max_range=info.sensor_radius,
            variant=agent.grid_variant,
            voxel_channel=agent.voxel_vision,
            ray=config.ray,
            sampling=config.grid_sampling,
        )
        lat, lon = self.grid_cfg.cell_angles()
        self.fan_lat = jnp.asarray(np.deg2rad(lat), jnp.float32)
        self.fan_lon = jnp.asarray(np.deg2rad(lon), jnp.float32)
        self.scanner_cfg = config.scanner or scan_lib.ScannerConfig(variant=agent.scanner_variant)
        self.octree_cfg = octree_lib.OctreeConfig.for_scene(info, leaf=float(agent.leaf_size))
        self.linger_cfg = LingerConfig(leaf=float(agent.leaf_size))
        self.octree_dirs = octree_lib.fibonacci_directions(self.octree_cfg.num_rays)
        self.fan_needed = bool(
            agent.grid_obs
            or agent.detector_obs
            or agent.curiosity_obs
            or agent.entropy_obs
            or agent.r_curiosity
            or agent.r_detection
            or agent.linger_entropy
            or agent.speed_off_in_fov
            or config.compute_fan
        )
        # Object centres (f32[L, K, 3]) and voxel counts (i32[L, K]) for the oracle and the scoring.
        valid = np.asarray(bank.vox_valid)
        vox = np.asarray(bank.vox_pos)
        # Voxels that no line of sight reaches (pockets) start out scanned, so that "every voxel
        # scanned" is reachable; they are excluded from every count (sensors/visibility.py).
        scannable = bank_scannable(
            np.asarray(bank.asset_grid),
            np.asarray(bank.asset_origin),
            np.asarray(bank.asset_pitch),
            np.asarray(bank.obj_asset),
            valid,
            min_height=drone_cfg.half_height,
            scanner=self.scanner_cfg,
            drone=drone_cfg,
            world_pitch=info.pitch,
        )
        # Voxels outside the chosen voxel set are handled like the unreachable ones: pre-scanned,
        # out of every count and of the voxel channel (docs/completion.md).
        scannable = scannable & bank_voxel_set(
            np.asarray(bank.asset_grid), np.asarray(bank.obj_asset), valid, config.voxel_set
        )
        self.unreachable = jnp.asarray(valid & ~scannable)  # bool[L, K, V]
        self.pre_scanned = jnp.asarray((valid & ~scannable).sum(-1), jnp.int32)  # i32[L, K]
        counts = scannable.sum(-1)
        # The centre of all the object's voxels (the pre-scanned ones included).
        centre = (vox * valid[..., None]).sum(-2) / np.maximum(valid.sum(-1), 1)[..., None]
        self.obj_centre = jnp.asarray(centre, jnp.float32)
        self.vox_count = jnp.asarray(counts, jnp.int32)
        # Respawn (docs/respawn.md): the bank's last R slots are reserves, shown one per
        # completion; a completed object is removed ``respawn_destroy_s`` after its completion.
        k_slots, n_reserve = info.max_objects, info.reserve_objects
        self.reserve = jnp.arange(k_slots) >= k_slots - n_reserve  # bool[K]
        self.respawn_on = n_reserve > 0 and info.mode == "objects"
        self.destroy_steps = int(round(info.respawn_destroy_s / drone_cfg.decision_dt))
        self.obs_layout = obs_lib.ObsLayout.for_agent(agent)
        self._obs_size = {"state": (config.episode.stack * self.obs_layout.size,)}
        if agent.grid_obs:
            self._obs_size["grid"] = (self.grid_cfg.n_lat, self.grid_cfg.n_lon, 4)
        self.default_params = EnvParams(
            reward=reward_params(config.reward_profile),
            drone=self.drone.params,
            scanner_success_prob=jnp.asarray(self.scanner_cfg.success_prob, jnp.float32),
            detector_p_near=jnp.asarray(config.detector.p_near, jnp.float32),
            target_speed=jnp.asarray(config.episode.target_speed, jnp.float32),
        )

    # ------------------------------------------------------------------------------ Brax API
    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        return dict(self._obs_size)

    @property
    def action_size(self) -> int:
        return 4

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def reward_params(self) -> RewardParams:
        """The default reward constants (``default_params.reward``)."""
        return self.default_params.reward

    def reset(self, rng: jax.Array, params: EnvParams | None = None) -> State:
        """A new episode: a random layout of the bank and its spawn pose.

        Args:
            rng: PRNG key.
            params: traced constants (None: ``default_params``).
        """
        params = self.default_params if params is None else params
        core = self.initial(rng, params)
        zero = jnp.zeros(())
        return self.observe(Outcome(core, zero, zero, zero, {}), params)

    def step(self, state: State, action: jax.Array, params: EnvParams | None = None) -> State:
        """One decision (no auto-reset: see ``wrappers.AutoResetWrapper``).

        Args:
            state: the previous ``reset`` or ``step`` output.
            action: f32[4] (forward, lateral, vertical, yaw) in [-1, 1].
            params: traced constants (None: ``default_params``).

        Raises:
            ValueError: at trace time, for an action that is not one env's f32[4].
        """
        shape = tuple(jnp.shape(action))
        if shape != (self.action_size,):
            batch = " (for a batch, jax.vmap(env.step))" if len(shape) > 1 else ""
            raise ValueError(
                f"action must have shape ({self.action_size},) (forward, lateral, vertical, yaw "
                f"in [-1, 1]), got {shape}{batch}"
            )
        params = self.default_params if params is None else params
        step = self.transition(state.pipeline_state, action, params)
        return self.observe(step, params, state.info)

    # ------------------------------------------------------------------------------ decision
    def initial(self, rng: jax.Array, params: EnvParams) -> OctovoxState:
        """Fresh episode state without its observation (no ray fan).

        Args:
            rng: PRNG key; the state keeps a key split from it.
            params: traced constants.
        """
        k_layout, k_yaw, k_next = jax.random.split(rng, 3)
        info, bank = self.scene_info, self.bank
        layout = jax.random.randint(k_layout, (), 0, info.num_layouts)
        spawn = bank.spawn_pos[layout]
        del k_yaw  # the spawn yaw is part of the layout (randomized per layout by the bank)
        present = bank.obj_class[layout] >= 0
        if info.mode == "sequential":
            active = present & (jnp.arange(info.max_objects) == 0)
        else:
            # Respawn reserves (the last R slots) wait until an object is completed.
            active = present & ~self.reserve
        k = info.max_objects
        ep = self.config.episode
        return OctovoxState(
            drone=self.drone.reset(spawn, bank.spawn_yaw[layout]),
            layout=layout.astype(jnp.int32),
            steps=jnp.zeros((), jnp.int32),
            spawn=spawn,
            active=active,
            scanned=self.unreachable[layout],
            done_objects=~present,
            octree=octree_lib.octree_init(self.octree_cfg),
            unity_visits=visits_lib.visits_init(spawn, self.octree_cfg.size, self.octree_cfg.leaf),
            linger=linger_init(spawn, self.linger_cfg),
            buffer=ent_lib.buffer_init(self.config.entropy),
            detections=jnp.zeros((), jnp.int32),
            voxels_in_view=jnp.zeros((), bool),
            speed_hist=jnp.full((ep.speed_window,), params.target_speed, jnp.float32),
            stack=jnp.zeros((ep.stack, self.obs_layout.size), jnp.float32),
            goal_times=jnp.full((k,), -1.0, jnp.float32),
            wall_contact=jnp.zeros((), bool),
            sums=EpisodeSums(
                reward=jnp.zeros(()),
                terms=jnp.zeros((len(REWARD_TERMS),)),
                **{
                    f: jnp.zeros(())
                    for f in (
                        "detections",
                        "class_density",
                        "shannon",
                        "s_lin",
                        "lingered",
                        "walk_err",
                        "look_err",
                        "target_steps",
                        "collisions",
                        "invalid_actions",
                        "height",
                        "logged_samples",
                        "logged_objects",
                        "logged_voxels",
                        "logged_leaves",
                    )
                },
            ),
            key=k_next,
        )

    def _target(self, core: OctovoxState) -> tuple[jax.Array, jax.Array]:
        """Nearest active, not yet scanned object: (centre f32[3], exists bool[])."""
        centres = self.obj_centre[core.layout]  # f32[K, 3]
        open_ = core.active & ~core.done_objects
        d = jnp.linalg.norm(centres - core.drone.pos, axis=-1)
        i = jnp.argmin(jnp.where(open_, d, jnp.inf))
        return centres[i], jnp.any(open_)

    def _respawn(self, layout, active, done_objects, newly_done, goal_times, steps) -> jax.Array:
        """Unity's RespawnOnCollection on the reserve slots (docs/respawn.md).

        Each object completed in this decision activates one unused reserve: the first whose
        origin is more than ``respawn_min_distance`` (xy) from the completed object's, else the
        first unused one (Unity also spawns after its tries fail), else none (reserves used up).
        A completed object is removed ``destroy_steps`` decisions after its completion.

        Args:
            layout: i32[] the episode's layout.
            active: bool[K] active slots before this decision's changes.
            done_objects: bool[K] completed slots (this decision's completions included).
            newly_done: bool[K] slots completed in this decision.
            goal_times: f32[K] decision of each slot's completion (-1: not completed).
            steps: i32[] decisions taken, this one included.

        Returns:
            bool[K] the new active mask.
        """
        k_slots = self.scene_info.max_objects
        xy = self.bank.obj_pos[layout, :, :2]  # f32[K, 2]
        present = self.bank.obj_class[layout] >= 0
        min_d2 = self.scene_info.respawn_min_distance**2
        slots = jnp.arange(k_slots)

        def one(act, j):
            unused = self.reserve & present & ~act & ~done_objects
            far = unused & (jnp.sum(jnp.square(xy - xy[j]), -1) > min_d2)
            pick = jnp.where(jnp.any(far), jnp.argmax(far), jnp.argmax(unused))
            on = newly_done[j] & jnp.any(unused)
            return act | (on & (slots == pick)), None

        # Slot order, one reserve per completion (several can complete in one decision).
        active, _ = jax.lax.scan(one, active, slots)
        expired = done_objects & (steps.astype(jnp.float32) - goal_times >= self.destroy_steps)
        return active & ~expired

    def _target_angles(self, core: OctovoxState) -> TargetAngles:
        """Signed horizontal walk and look angles to the nearest unscanned object.

        As Unity's ShortestPathAgentTrain: the direction to the target is projected on the
        horizontal plane; the look angle is the signed angle from the heading to it, the walk angle
        from the horizontal velocity (the heading while hovering), positive counter-clockwise
        (target to the left), in (-pi, pi].
        """
        target, has = self._target(core)
        delta = target - core.drone.pos
        dist = jnp.linalg.norm(delta)
        d2 = delta[:2]
        d2_unit = d2 / (jnp.linalg.norm(d2) + 1e-9)
        heading = jnp.stack([jnp.cos(core.drone.yaw), jnp.sin(core.drone.yaw)])
        vel = core.drone.lin_vel[:2]
        moving = jnp.linalg.norm(vel) > 1e-3
        walk_dir = jnp.where(moving, vel, heading)

        def signed(u):  # angle from u to the target direction, counter-clockwise positive
            return jnp.arctan2(u[0] * d2[1] - u[1] * d2[0], jnp.dot(u, d2))

        return TargetAngles(
            walk=signed(walk_dir),
            look=signed(heading),
            dist=dist,
            speed_to_target=jnp.dot(vel, d2_unit),
            has_target=has,
            delta=delta,
        )

    def transition(self, core: OctovoxState, action: jax.Array, params: EnvParams) -> Outcome:
        """One decision without its observation: physics, scanner, maps, collisions, rewards and
        termination (in that order; the phases are the methods below).

        Args:
            core: the state the agent acted on.
            action: f32[4] in [-1, 1]; NaN and infinities are mapped into it and counted in the
                ``invalid_actions`` metric.
            params: traced constants.

        Returns:
            The ``Outcome``: the new core state, reward, done and truncation (f32[] each) and
            the per-step metrics (``reward/<term>`` and the episode metrics so far).
        """
        raw = jnp.asarray(action, jnp.float32)
        invalid = ~jnp.all(jnp.isfinite(raw)) | jnp.any(jnp.abs(jnp.nan_to_num(raw)) > 1.0)
        action = jnp.clip(jnp.nan_to_num(raw, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)
        key, k_phys, k_scan = jax.random.split(core.key, 3)
        with jax.named_scope("physics"):
            drone, contact = self.drone.step(
                core.drone,
                action,
                self.bank,
                core.layout,
                k_phys,
                params=params.drone,
                active=core.active,
            )
        scan = self._scan_phase(core, drone, k_scan, params)
        maps = self._maps_phase(core, drone.pos, scan.active)
        hits = self._collision_phase(core, contact)
        with jax.named_scope("reward"):
            paid = self._reward_phase(core, drone, action, scan, maps, hits, params)
        steps, done, trunc = self._termination_phase(core, scan, hits)
        sums = self._accumulate(core, paid, maps, hits, invalid)
        core = core.replace(
            drone=drone,
            steps=steps,
            active=scan.active,
            scanned=scan.scanned,
            done_objects=scan.done_objects,
            octree=maps.octree,
            unity_visits=maps.unity_visits,
            linger=maps.linger,
            speed_hist=paid.speed_hist,
            goal_times=scan.goal_times,
            wall_contact=hits.wall,
            sums=sums,
            key=key,
        )
        metrics = {f"reward/{t}": v for t, v in paid.terms.items()}
        with jax.named_scope("metrics"):
            core = core.replace(sums=self._sample_state(core))
            metrics.update(self.episode_metrics(core))
        return Outcome(
            core=core,
            reward=paid.reward,
            done=done.astype(jnp.float32),
            truncation=trunc.astype(jnp.float32),
            metrics=metrics,
        )

    def _scan_phase(
        self, core: OctovoxState, drone: DroneState, key: jax.Array, params: EnvParams
    ) -> _Scanning:
        """The scanner at the new pose and the objects it completes (only active objects can be
        scanned); the sequential reveal and respawn update the active slots."""
        info, bank = self.scene_info, self.bank
        with jax.named_scope("scanner"):
            scanned, newly = scan_lib.scan(
                bank,
                self.accel,
                core.layout,
                drone.pos,
                drone.yaw,
                core.scanned,
                core.active,
                key,
                self.scanner_cfg,
                success_prob=params.scanner_success_prob,
            )
        n_scanned = jnp.sum(scanned, axis=-1) - self.pre_scanned[core.layout]  # i32[K]
        counts = self.vox_count[core.layout]
        thresh = self.config.episode.object_scanned_threshold
        complete = (n_scanned >= jnp.ceil(thresh * counts)) & (counts > 0)
        present = bank.obj_class[core.layout] >= 0
        done_objects = core.done_objects | complete
        newly_done = done_objects & ~core.done_objects
        goal_times = jnp.where(newly_done, (core.steps + 1).astype(jnp.float32), core.goal_times)
        active = core.active
        if info.mode == "sequential":
            # The next slot appears once every earlier slot is scanned.
            first_open = jnp.min(
                jnp.where(present & ~done_objects, jnp.arange(info.max_objects), info.max_objects)
            )
            active = present & (jnp.arange(info.max_objects) <= first_open)
        elif self.respawn_on:
            active = self._respawn(
                core.layout, active, done_objects, newly_done, goal_times, core.steps + 1
            )
        return _Scanning(
            scanned=scanned,
            newly=newly,
            n_scanned=n_scanned,
            counts=counts,
            present=present,
            done_objects=done_objects,
            goal_times=goal_times,
            active=active,
        )

    def _maps_phase(self, core: OctovoxState, pos: jax.Array, active: jax.Array) -> _Maps:
        """The coverage octree (26 Fibonacci rays from the drone) and the linger counter."""
        with jax.named_scope("octree"):
            hit = cast_rays(
                self.bank,
                self.accel,
                core.layout,
                pos,
                self.octree_dirs,
                self.octree_cfg.look_radius,
                active,
                self.config.ray,
            )
            octree, new_leaves = octree_lib.octree_update(
                core.octree,
                pos,
                self.octree_dirs,
                hit.dist,
                hit.code > 0,
                self.octree_cfg.look_radius,
                self.octree_cfg,
            )
            visits = visits_lib.visits_update(
                core.unity_visits, pos, core.spawn, self.octree_cfg.size, self.octree_cfg.leaf
            )
        linger = linger_update(core.linger, pos, self.linger_cfg)
        t_n = linger_value(linger, self.linger_cfg)
        return _Maps(
            octree=octree, unity_visits=visits, new_leaves=new_leaves, linger=linger, linger_t=t_n
        )

    def _collision_phase(self, core: OctovoxState, contact: Contact) -> _Collisions:
        """Which contacts are penalized and which end the episode: boundary walls end it unless
        the agent is "-constrained"."""
        agent = self.config.agent
        solid = contact.hit_obstacle | (contact.hit_object >= 0)
        if self.config.ground_is_collision:
            solid = solid | contact.hit_ground
        wall = contact.hit_boundary | contact.outside
        ends_episode = solid | (wall & (not agent.constrained))
        if agent.constrained:
            # Unity's OnCollisionEnter: a wall the drone keeps pressing on is paid once per contact.
            collided = solid | (wall & ~core.wall_contact)
        else:
            collided = solid | wall
        return _Collisions(collided=collided, ends_episode=ends_episode, wall=wall)

    def _reward_phase(
        self,
        core: OctovoxState,
        drone: DroneState,
        action: jax.Array,
        scan: _Scanning,
        maps: _Maps,
        hits: _Collisions,
        params: EnvParams,
    ) -> _Rewards:
        """Every reward term of the decision. The target of the oracle terms is chosen from the
        slots as they were when the agent acted; the detector terms use the detections of the
        observation it acted on."""
        agent = self.config.agent
        speed = jnp.linalg.norm(drone.lin_vel)
        speed_hist = jnp.roll(core.speed_hist, -1).at[-1].set(speed)
        angles = self._target_angles(core.replace(drone=drone))
        e = ent_lib.class_density(core.buffer)
        s_lin = ent_lib.s_lin(e) if agent.linger_entropy else jnp.ones(())
        x = RewardInputs(
            new_voxels=jnp.sum(scan.newly),
            new_leaves=maps.new_leaves,
            look_radius=jnp.asarray(self.octree_cfg.look_radius, jnp.float32),
            collided=hits.collided,
            linger_t=maps.linger_t,
            s_lin=s_lin,
            class_density=e,
            forward_input=action[0],
            speed_mean=jnp.mean(speed_hist),
            target_speed=params.target_speed,
            voxels_in_view=core.voxels_in_view,
            walk_angle=angles.walk,
            look_angle=angles.look,
            target_dist=angles.dist,
            speed_to_target=angles.speed_to_target,
            has_target=angles.has_target,
            detections=core.detections,
        )
        terms = reward_terms(x, params.reward, agent)
        reward = sum(terms.values())
        return _Rewards(
            speed_hist=speed_hist,
            angles=angles,
            class_density=e,
            s_lin=s_lin,
            terms=terms,
            reward=reward,
        )

    def _termination_phase(
        self, core: OctovoxState, scan: _Scanning, hits: _Collisions
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """The episode ends on a collision that ends it, when every object (or the configured
        fraction of all voxels) is scanned, or at the step limit (a truncation).

        Returns:
            (steps i32[] decisions taken, done bool[], truncated bool[]).
        """
        ep = self.config.episode
        steps = core.steps + 1
        all_done = jnp.all(scan.done_objects | ~scan.present) & jnp.any(scan.present)
        total = jnp.sum(scan.counts)
        frac = jnp.sum(scan.n_scanned) / jnp.maximum(total, 1)
        all_scanned = all_done | ((frac >= ep.scanned_fraction_done) & (total > 0))
        terminal = hits.ends_episode | all_scanned
        trunc = (steps >= ep.max_steps) & ~terminal
        done = terminal | trunc
        return steps, done, trunc

    def _accumulate(
        self,
        core: OctovoxState,
        paid: _Rewards,
        maps: _Maps,
        hits: _Collisions,
        invalid: jax.Array,
    ) -> EpisodeSums:
        """The episode accumulators with this decision added."""
        deg = 180.0 / math.pi
        s = core.sums
        angles = paid.angles
        has_target = angles.has_target
        # height and the logged counts: _sample_state, from the new state
        return s.replace(
            reward=s.reward + paid.reward,
            terms=s.terms + jnp.stack([paid.terms[t] for t in REWARD_TERMS]),
            detections=s.detections + core.detections,
            class_density=s.class_density + paid.class_density,
            shannon=s.shannon + ent_lib.shannon_entropy(core.buffer),
            s_lin=s.s_lin + paid.s_lin,
            lingered=s.lingered + (maps.linger_t > 0),
            walk_err=s.walk_err + jnp.where(has_target, jnp.abs(angles.walk) * deg, 0.0),
            look_err=s.look_err + jnp.where(has_target, jnp.abs(angles.look) * deg, 0.0),
            target_steps=s.target_steps + has_target,
            collisions=s.collisions + hits.collided,
            invalid_actions=s.invalid_actions + invalid,
        )

    def _running_counts(self, core: OctovoxState) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(objects scanned, voxels scanned, leaves visited)`` so far, f32[] each (the leaves
        ours: the drone's leaf at every decision)."""
        present = self.bank.obj_class[core.layout] >= 0
        objects = jnp.sum(core.done_objects & present).astype(jnp.float32)
        voxels = (jnp.sum(core.scanned) - jnp.sum(self.pre_scanned[core.layout])).astype(
            jnp.float32
        )
        leaves = octree_lib.leaves_visited(core.octree).astype(jnp.float32)
        return objects, voxels, leaves

    def _sample_state(self, core: OctovoxState) -> EpisodeSums:
        """The sums with the new state's height added and, if this decision is a logging one
        (its index in the episode, from 0, a multiple of UNITY_STATS_INTERVAL), its running
        counts."""
        take = ((core.steps - 1) % UNITY_STATS_INTERVAL == 0).astype(jnp.float32)
        objects, voxels, _ = self._running_counts(core)
        leaves = core.unity_visits.count.astype(jnp.float32)  # Unity's "Leaf Nodes Visited"
        s = core.sums
        return s.replace(
            height=s.height + core.drone.pos[2],
            logged_samples=s.logged_samples + take,
            logged_objects=s.logged_objects + take * objects,
            logged_voxels=s.logged_voxels + take * voxels,
            logged_leaves=s.logged_leaves + take * leaves,
        )

    def episode_metrics(self, core: OctovoxState) -> dict[str, jax.Array]:
        """The in-depth metrics for the episode so far (f32[] each).

        Two F1 scores (docs/rewards.md):
            ``f1``: the harmonic mean of objects scanned / objects placed (capped at 1: with
                respawning objects more than were placed can be completed) and the visited share
                of the scene's true volume;
            ``f1_thesis``: ``2 / (3.6 / objects + 724 / visited_volume_thesis)``, 0 when either is
                0. This is a fit that reproduces the F1 values of the thesis' Table 4.5 within
                +-0.01 over its rows (0.012 at worst against the two-decimal printed values of
                its 11 rows), not a formula the thesis states; it makes our numbers comparable
                with the thesis' tables.
        ``leaves_visited_pct_thesis`` is leaves visited over the leaf count of the thesis
        environment of this scene's size (``config.thesis_leaf_count``).

        ``objects_scanned_logged``, ``voxels_scanned_logged``, ``leaves_visited_logged`` and
        ``visited_volume_logged`` are the running counts as the thesis' Unity agents logged
        them: sampled every ``UNITY_STATS_INTERVAL`` decisions and averaged over the samples
        (``logged_samples`` of them), the statistic behind the thesis' tables. Over several
        episodes pool them weighted by ``logged_samples``, as ML-Agents' StatsRecorder does
        (``eval.metrics.pooled_logged``). ``height_mean`` is the drone's mean height (m).
        """
        present = self.bank.obj_class[core.layout] >= 0
        counts = self.vox_count[core.layout]
        # Objects placed at the start; respawn reserves count once shown (docs/respawn.md).
        n_present = jnp.sum(present & ~self.reserve).astype(jnp.float32)
        shown = present & (~self.reserve | core.active | core.done_objects)
        respawned = jnp.sum(shown & self.reserve).astype(jnp.float32)
        objects, vox_scanned, leaves_visited = self._running_counts(core)
        vol_true, vol_thesis = octree_lib.visited_volume(core.octree, self.octree_cfg)
        explorable = float(np.prod(self.scene_info.size))
        steps = jnp.maximum(core.steps, 1).astype(jnp.float32)
        s = core.sums
        obj_frac = jnp.where(
            n_present > 0, jnp.minimum(objects / jnp.maximum(n_present, 1.0), 1.0), 0.0
        )
        vol_frac = vol_true / explorable
        f1 = jnp.where(
            obj_frac + vol_frac > 0,
            2 * obj_frac * vol_frac / jnp.maximum(obj_frac + vol_frac, 1e-12),
            0.0,
        )
        ok = (objects > 0) & (vol_thesis > 0)
        inv = F1_THESIS_OBJECTS / jnp.where(ok, objects, 1.0) + F1_THESIS_VOLUME / jnp.where(
            ok, vol_thesis, 1.0
        )
        f1_thesis = jnp.where(ok, 2.0 / inv, 0.0)
        samples = jnp.maximum(s.logged_samples, 1.0)
        thesis_leaves = thesis_leaf_count(self.scene_info.size, self.octree_cfg.leaf)
        tsteps = jnp.maximum(s.target_steps, 1.0)
        out = {
            "return": s.reward,
            "length": core.steps.astype(jnp.float32),
            "sim_seconds": core.steps.astype(jnp.float32) * self.config.drone.decision_dt,
            "episode_length_pct": 100.0 * core.steps / self.config.episode.max_steps,
            "objects_scanned": objects,
            "objects_present": n_present,
            "objects_respawned": respawned,
            "voxels_scanned": vox_scanned,
            "voxels_total": jnp.sum(counts * shown).astype(jnp.float32),
            "leaves_visited": leaves_visited,
            "leaves_visited_pct_thesis": 100.0 * leaves_visited / thesis_leaves,
            "leaves_known": octree_lib.leaves_known(core.octree).astype(jnp.float32),
            "explored_pct": 100.0 * octree_lib.explored_fraction(core.octree),
            "visited_pct": 100.0 * octree_lib.visited_fraction(core.octree),
            "scan_leaves": octree_lib.scan_leaves(core.octree).astype(jnp.float32),
            "visited_volume_m3": vol_true,
            "visited_volume_thesis": vol_thesis,
            "lower_half_coverage_pct": 100.0
            * octree_lib.lower_half_coverage(core.octree, self.octree_cfg),
            "walk_error_deg": s.walk_err / tsteps,
            "look_error_deg": s.look_err / tsteps,
            "detections": s.detections,
            "class_density": s.class_density / steps,
            "shannon_entropy": s.shannon / steps,
            "linger_count": s.lingered,
            "linger_strength": s.s_lin / steps,
            "f1": f1,
            "f1_thesis": f1_thesis,
            "collisions": s.collisions,
            "invalid_actions": s.invalid_actions,
            "height_mean": s.height / steps,
            "leaves_visited_unity": core.unity_visits.count.astype(jnp.float32),
            "visited_volume_unity": core.unity_visits.count * self.octree_cfg.leaf,
            "logged_samples": s.logged_samples,
            "objects_scanned_logged": s.logged_objects / samples,
            "voxels_scanned_logged": s.logged_voxels / samples,
            "leaves_visited_logged": s.logged_leaves / samples,
            "visited_volume_logged": s.logged_leaves / samples * self.octree_cfg.leaf,
        }
        for t, v in zip(REWARD_TERMS, s.terms, strict=True):
            out[f"episode_reward/{t}"] = v
        return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}

    def observe(
        self, step: Outcome, params: EnvParams, info: dict[str, Any] | None = None
    ) -> State:
        """Ray fan, detector, buffer and the stacked observation of ``step.core``'s pose.

        Args:
            step: the decision (or, from ``reset``, a fresh state with zero reward and done);
                empty ``step.metrics`` are filled with zero reward terms and the episode metrics.
            params: traced constants.
            info: ``State.info`` of outer wrappers, kept; ``truncation`` is set from ``step``.
        """
        cfg, agent = self.config, self.config.agent
        core = step.core
        drone = core.drone
        key, k_det = jax.random.split(core.key)
        obs: dict[str, jax.Array] = {}
        buffer, detections, in_view = core.buffer, core.detections, core.voxels_in_view
        if self.fan_needed:
            with jax.named_scope("fan"):
                reading = grid_lib.grid_sensor(
                    self.bank,
                    self.accel,
                    core.layout,
                    drone.pos,
                    drone.yaw,
                    core.scanned,
                    core.active,
                    self.grid_cfg,
                )
            if agent.grid_obs:
                obs["grid"] = reading.grid
            with jax.named_scope("detector"):
                dets = det_lib.detect(
                    reading.obj,
                    reading.dist,
                    self.fan_lon,
                    self.fan_lat,
                    self.bank.obj_class[core.layout],
                    k_det,
                    cfg.detector,
                    p_near=params.detector_p_near,
                )
                buffer = ent_lib.buffer_update(core.buffer, dets.label, dets.detected, cfg.entropy)
            detections = dets.count
            in_view = jnp.any(reading.vox >= 0)
        e = ent_lib.class_density(buffer)
        angles = self._target_angles(core)
        vec = obs_lib.vector_obs(
            self.obs_layout,
            drone=drone,
            spawn=core.spawn,
            size=jnp.asarray(self.scene_info.size, jnp.float32),
            target_speed=params.target_speed / self.top_speed,
            octree=(
                lambda: octree_lib.octree_obs(core.octree, drone.pos, drone.yaw, self.octree_cfg)
            ),
            linger=linger_value(core.linger, self.linger_cfg),
            walk_angle=angles.walk,
            look_angle=angles.look,
            detections=detections,
            class_density=e,
            s_lin=ent_lib.s_lin(e),
        )
        stack = jnp.roll(core.stack, -1, axis=0).at[-1].set(vec)
        obs["state"] = stack.reshape(-1)
        core = core.replace(
            buffer=buffer, detections=detections, voxels_in_view=in_view, stack=stack, key=key
        )
        metrics = step.metrics
        if not metrics:
            metrics = {f"reward/{t}": jnp.zeros(()) for t in REWARD_TERMS}
            metrics.update(self.episode_metrics(core))
        # Keep what outer wrappers (Brax's EpisodeWrapper, ours) keep in info; own only truncation
        # (under Brax's key, so that Brax's wrappers and trainers read it too).
        info = {**(info or {}), TRUNCATION: jnp.asarray(step.truncation, jnp.float32)}
        return State(
            pipeline_state=core,
            obs=obs,
            reward=jnp.asarray(step.reward, jnp.float32),
            done=jnp.asarray(step.done, jnp.float32),
            metrics=metrics,
            info=info,
        )


class TargetAngles(NamedTuple):
    """Where the nearest active, unscanned object lies (``OctovoxEnv._target_angles``)."""

    walk: jax.Array  # f32[] rad, signed angle from the horizontal velocity (or heading) to it
    look: jax.Array  # f32[] rad, signed angle from the heading to it
    dist: jax.Array  # f32[] m, distance to its centre
    speed_to_target: jax.Array  # f32[] m/s, horizontal velocity along the direction to it
    has_target: jax.Array  # bool[] such an object exists
    delta: jax.Array  # f32[3] its centre minus the drone's position


class _Scanning(NamedTuple):
    """The scanner phase of a decision (K object slots, V voxels)."""

    scanned: jax.Array  # bool[K, V] scanned voxels after the decision
    newly: jax.Array  # i32[K] voxels scanned in this decision
    n_scanned: jax.Array  # i32[K] scanned voxels that count (the pre-scanned excluded)
    counts: jax.Array  # i32[K] voxels that count per slot
    present: jax.Array  # bool[K] slots holding an object in this layout
    done_objects: jax.Array  # bool[K] completed slots
    goal_times: jax.Array  # f32[K] decision of each completion, -1 if none
    active: jax.Array  # bool[K] visible slots after the sequential reveal or respawn


class _Maps(NamedTuple):
    """The map phase of a decision."""

    octree: octree_lib.OctreeState
    unity_visits: visits_lib.UnityVisits
    new_leaves: jax.Array  # i32[] octree leaves that became known
    linger: LingerState
    linger_t: jax.Array  # f32[] t_n in [0, 2]


class _Collisions(NamedTuple):
    """The collision phase of a decision."""

    collided: jax.Array  # bool[] a penalized collision
    ends_episode: jax.Array  # bool[] a collision that ends the episode
    wall: jax.Array  # bool[] touching a boundary wall (or outside the box) after the decision


class _Rewards(NamedTuple):
    """The reward phase of a decision."""

    speed_hist: jax.Array  # f32[W] the speed ring buffer with this decision's speed
    angles: TargetAngles  # to the target chosen from the slots the agent acted on
    class_density: jax.Array  # f32[] e of the buffer the agent acted on
    s_lin: jax.Array  # f32[] S_LIN(e) (1 when the agent does not modulate R_LIN)
    terms: dict[str, jax.Array]  # f32[] per term of REWARD_TERMS
    reward: jax.Array  # f32[] their sum


# ---------------------------------------------------------------------------------- factory
_ENV_FIELDS = {f.name for f in dataclasses.fields(EnvConfig)} - {"agent", "scene"}
_EPISODE_FIELDS = {f.name for f in dataclasses.fields(EpisodeConfig)}


def make_config(
    agent: str | AgentConfig, scene: str = "island-large", **overrides: Any
) -> EnvConfig:
    """Validates names and overrides and returns the static env config.

    Overrides may name any ``EnvConfig`` field (e.g. ``num_layouts=16``, ``reward_profile="unity"``)
    or any ``EpisodeConfig`` field (e.g. ``max_steps=8000``).

    Raises:
        ValueError: unknown agent, scene, override or reward profile (listing the valid ones).
    """
    agent_cfg = agent if isinstance(agent, AgentConfig) else parse_agent(agent)
    scenes = list_scenes()
    if scene not in scenes:
        raise ValueError(f"unknown scene {scene!r}; valid scenes: {', '.join(scenes)}")
    env_kw = {k: v for k, v in overrides.items() if k in _ENV_FIELDS}
    ep_kw = {k: v for k, v in overrides.items() if k in _EPISODE_FIELDS}
    unknown = set(overrides) - set(env_kw) - set(ep_kw)
    if unknown:
        valid = ", ".join(sorted(_ENV_FIELDS | _EPISODE_FIELDS))
        raise ValueError(f"unknown env override(s) {sorted(unknown)}; valid: {valid}")
    if "reward_profile" in env_kw:
        reward_params(env_kw["reward_profile"])  # validates the name
    if "voxel_set" in env_kw:
        check_voxel_set(env_kw["voxel_set"])
    episode = dataclasses.replace(env_kw.pop("episode", EpisodeConfig()), **ep_kw)
    if episode.max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {episode.max_steps}")
    if env_kw.get("num_layouts") is not None and int(env_kw["num_layouts"]) < 1:
        raise ValueError(f"num_layouts must be >= 1, got {env_kw['num_layouts']}")
    # A malformed descriptor or respawn value fails here with its own message.
    with_respawn(load_scene(scene), env_kw.get("respawn"))
    return EnvConfig(agent=agent_cfg, scene=scene, episode=episode, **env_kw)


def make_env(
    agent: str | AgentConfig = "explorer-entropy-8", scene: str = "island-large", **overrides: Any
) -> OctovoxEnv:
    """``octovox_jax.make``: an unbatched Brax-API env (see ``make_config`` for overrides)."""
    return OctovoxEnv(make_config(agent, scene, **overrides))
