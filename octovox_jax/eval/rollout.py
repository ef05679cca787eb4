"""The evaluation rollout: E episodes side by side, one ``lax.scan`` over decisions, under ``jit``.

Each of the E episodes starts from ``env.reset`` with its own key (one fixed seed for the whole
evaluation) and runs until its first ``done`` or ``max_steps``; after that its state is *frozen*
(the env keeps stepping in lockstep, but the result is discarded), so every per-decision log holds
the episode's final value from its end on. There is no auto-reset: an evaluation episode is a test.

What is recorded per decision is compact (all the in-depth metrics need): five scalars per episode
(``StepLog``: alive, objects completed, lower-half coverage, cumulative path length, reward) plus
the full pose of one episode (``trace``) for the top-down map and the video. The scan runs in chunks
of ``chunk`` decisions, one compiled function for all of them; between chunks the host shows the
progress and stops early once every episode has ended.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from brax.envs.wrappers.training import VmapWrapper
from flax import struct

from octovox_jax.env.env import OctovoxEnv, OctovoxState
from octovox_jax.hoist import hoisted_jit
from octovox_jax.maps import octree as octree_lib
from octovox_jax.rl import acting

# policy(obs, core, key) -> f32[E, 4] actions in [-1, 1]: obs is the batched observation pytree,
# core the batched OctovoxState (privileged: only the scripted baseline reads it).
Policy = Callable[[dict, OctovoxState, jax.Array], jax.Array]
Progress = Callable[[dict], None]


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static rollout settings (they set the scan and batch shapes).

    Attributes:
        num_episodes: E, episodes evaluated side by side (vmapped).
        seed: the evaluation seed; episode e resets with ``split(PRNGKey(seed), E)[e]``.
        chunk: decisions per compiled scan call (progress and early-stop granularity).
        trace_episode: the episode whose full trajectory is logged.
        stop_at_full_coverage: end an episode once the lower half is fully covered (env-goal: the
            thesis' test ends at 100 % coverage; the env itself does not end there).
        coverage_tol: coverage counts as full at ``>= 1 - coverage_tol``.
    """

    num_episodes: int = 16
    seed: int = 0
    chunk: int = 500
    trace_episode: int = 0
    stop_at_full_coverage: bool = False
    coverage_tol: float = 1e-6

    def __post_init__(self):
        if self.num_episodes < 1 or self.chunk < 1:
            raise ValueError("num_episodes and chunk must be >= 1")
        if not 0 <= self.trace_episode < self.num_episodes:
            raise ValueError(f"trace_episode must be in [0, {self.num_episodes})")


@struct.dataclass
class StepLog:
    """Per-decision log of one chunk (T decisions, E episodes); row t is after decision t + 1."""

    alive: jax.Array  # bool[T, E] the decision was taken inside the episode
    objects: jax.Array  # i32[T, E] objects completed so far
    coverage: jax.Array  # f32[T, E] lower-half coverage fraction (octree known leaves)
    path: jax.Array  # f32[T, E] metres flown so far (between decision poses)
    reward: jax.Array  # f32[T, E] reward of the decision (0 once the episode has ended)
    trace_pos: jax.Array  # f32[T, 3] position of the trace episode
    trace_yaw: jax.Array  # f32[T] yaw of the trace episode (radians)


@struct.dataclass
class Carry:
    """What the scan carries between decisions."""

    state: State  # batched env state, leaves [E, ...]
    alive: jax.Array  # bool[E] the episode has not ended
    path: jax.Array  # f32[E] metres flown
    coverage: jax.Array  # f32[E] lower-half coverage fraction
    scan_step: jax.Array  # i32[K, V] trace episode: decision each voxel was scanned at, -1 never
    key: jax.Array  # PRNG key of the policy


@dataclasses.dataclass
class RolloutResult:
    """Host-side (NumPy) result of ``run_rollout``.

    Attributes:
        log: the concatenated ``StepLog`` as NumPy arrays, T = decisions run (<= max_steps).
        start_pos: f32[E, 3] spawn positions.
        start_yaw: f32[E] spawn yaws (radians).
        metrics: in-depth metrics at each episode's end (``env.episode_metrics``), f32[E] each.
        goal_times: f32[E, K] env's decision of completion per object slot (-1: never).
        goal_centres: f32[E, K, 3] centre of each object slot of the episode's layout (metres).
        length: i32[E] decisions of each episode.
        trace: the final state of the trace episode (NumPy pytree of an ``OctovoxState``).
        trace_episode: which episode ``trace`` and ``log.trace_pos`` follow.
        trace_scan_step: i32[K, V] decision at which each voxel of the trace episode was scanned
            (-1: never), for the video.
        decisions: decisions run per episode slot (T).
        seconds: wall-clock seconds of the rollout (compile included).
        compile_seconds: wall-clock seconds of the first chunk call (mostly compilation).
        rate: steady decisions per second over all episodes, the first chunk (which compiles)
            left out; None when only one chunk ran.
    """

    log: StepLog
    start_pos: np.ndarray
    start_yaw: np.ndarray
    metrics: dict[str, np.ndarray]
    goal_times: np.ndarray
    goal_centres: np.ndarray
    length: np.ndarray
    trace: Any
    trace_episode: int
    trace_scan_step: np.ndarray
    decisions: int
    seconds: float
    compile_seconds: float
    rate: float | None


def _freeze(alive: jax.Array, new, old):
    """Keep ``old`` where the episode has ended (alive[E] broadcast over each leaf)."""

    def pick(n, o):
        a = alive.reshape(alive.shape + (1,) * (n.ndim - 1))
        return jnp.where(a, n, o)

    return jax.tree_util.tree_map(pick, new, old)


class Evaluator:
    """Compiled reset and chunk functions of one (env, policy, config); reuse it across calls."""

    def __init__(self, env: OctovoxEnv, policy: Policy, cfg: RolloutConfig, max_steps: int):
        self.env = env
        self.policy = policy
        self.cfg = cfg
        self.max_steps = int(max_steps)
        self.chunk = min(cfg.chunk, self.max_steps)
        # The episodes side by side, without auto-reset (an episode that ends is frozen).
        self.batched_env = VmapWrapper(env)
        # Every array the policy and the env close over (the scene bank, the actors' parameters)
        # goes in as an argument, not a program constant (hoist.hoisted_jit): the program is then
        # the same for every checkpoint of an agent, so a persistent compile cache serves them all.
        self._reset = hoisted_jit(self._reset_fn, min_bytes=1)
        self._chunk = hoisted_jit(self._chunk_fn, min_bytes=1)

    def _reset_fn(self, key: jax.Array) -> Carry:
        k_env, k_pol = jax.random.split(key)
        state = jax.vmap(self.env.reset)(jax.random.split(k_env, self.cfg.num_episodes))
        e = self.cfg.num_episodes
        return Carry(
            state=state,
            alive=jnp.ones((e,), bool),
            path=jnp.zeros((e,)),
            coverage=self._coverage(state.pipeline_state),
            scan_step=jnp.full(state.pipeline_state.scanned.shape[1:], -1, jnp.int32),
            key=k_pol,
        )

    def _coverage(self, core: OctovoxState) -> jax.Array:
        cov = lambda o: octree_lib.lower_half_coverage(o, self.env.octree_cfg)
        return jax.vmap(cov)(core.octree)

    def _decision(self, carry: Carry, _) -> tuple[Carry, StepLog]:
        env, cfg = self.env, self.cfg
        key, k_act = jax.random.split(carry.key)
        state = carry.state
        core = state.pipeline_state

        def act(obs, k):
            return self.policy(obs, core, k), {}

        new, _ = acting.actor_step(self.batched_env, state, act, k_act)
        # Evaluation bookkeeping on top of the shared step: coverage, path, frozen episodes.
        ncore = new.pipeline_state
        coverage = self._coverage(ncore)
        done = new.done > 0
        if cfg.stop_at_full_coverage:
            done = done | (coverage >= 1.0 - cfg.coverage_tol)
        step_len = jnp.linalg.norm(ncore.drone.pos - core.drone.pos, axis=-1)
        alive = carry.alive
        path = carry.path + jnp.where(alive, step_len, 0.0)
        coverage = jnp.where(alive, coverage, carry.coverage)
        state = _freeze(alive, new, state)
        fcore = state.pipeline_state
        present = env.bank.obj_class[fcore.layout] >= 0  # [E, K] (bank row per episode)
        objects = jnp.sum(fcore.done_objects & present, axis=-1).astype(jnp.int32)
        log = StepLog(
            alive=alive,
            objects=objects,
            coverage=coverage,
            path=path,
            reward=jnp.where(alive, new.reward, 0.0),
            trace_pos=fcore.drone.pos[cfg.trace_episode],
            trace_yaw=fcore.drone.yaw[cfg.trace_episode],
        )
        tr = cfg.trace_episode
        fresh = fcore.scanned[tr] & (carry.scan_step < 0)
        scan_step = jnp.where(fresh, fcore.steps[tr], carry.scan_step)
        nxt = Carry(
            state=state,
            alive=alive & ~done,
            path=path,
            coverage=coverage,
            scan_step=scan_step,
            key=key,
        )
        return nxt, log

    def _chunk_fn(self, carry: Carry) -> tuple[Carry, StepLog]:
        return jax.lax.scan(self._decision, carry, None, length=self.chunk)

    def run(self, progress: Progress | None = None) -> RolloutResult:
        """Run every episode to its end (or ``max_steps``) and gather the log on the host."""
        env, cfg = self.env, self.cfg
        t0 = time.perf_counter()
        carry = self._reset(jax.random.PRNGKey(cfg.seed))
        start_pos = np.asarray(carry.state.pipeline_state.drone.pos)
        start_yaw = np.asarray(carry.state.pipeline_state.drone.yaw)
        logs = []
        done_dec = 0
        compile_s = 0.0
        while done_dec < self.max_steps:
            t_chunk = time.perf_counter()
            carry, log = self._chunk(carry)
            logs.append(jax.device_get(log))
            alive = np.asarray(carry.alive)
            if not compile_s:
                compile_s = time.perf_counter() - t_chunk
            done_dec += self.chunk
            el = time.perf_counter() - t0
            rate = self._rate(done_dec, el, compile_s)
            if progress is not None:
                progress(
                    {
                        "decisions": min(done_dec, self.max_steps),
                        "max_steps": self.max_steps,
                        "episodes_done": int((~alive).sum()),
                        "episodes": cfg.num_episodes,
                        "elapsed": el,
                        "rate": rate,
                    }
                )
            if not alive.any():
                break
        seconds = time.perf_counter() - t0
        rate = self._rate(done_dec, seconds, compile_s)
        t_len = min(done_dec, self.max_steps)
        log = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, 0)[:t_len], *logs)
        core = carry.state.pipeline_state
        metrics = jax.device_get(hoisted_jit(jax.vmap(env.episode_metrics))(core))
        trace = jax.device_get(jax.tree_util.tree_map(lambda x: x[cfg.trace_episode], core))
        return RolloutResult(
            log=log,
            start_pos=start_pos,
            start_yaw=start_yaw,
            metrics={k: np.asarray(v) for k, v in metrics.items()},
            goal_times=np.asarray(core.goal_times),
            goal_centres=np.asarray(env.obj_centre[np.asarray(core.layout)]),
            length=np.asarray(core.steps),
            trace=trace,
            trace_episode=cfg.trace_episode,
            trace_scan_step=np.asarray(carry.scan_step),
            decisions=t_len,
            seconds=seconds,
            compile_seconds=compile_s,
            rate=rate,
        )

    def _rate(self, decisions: int, elapsed: float, compile_s: float) -> float | None:
        """Decisions per second over all episodes, leaving out the first (compiling) chunk."""
        if decisions > self.chunk and elapsed > compile_s:
            return (decisions - self.chunk) * self.cfg.num_episodes / (elapsed - compile_s)
        return None


def run_rollout(
    env: OctovoxEnv,
    policy: Policy,
    cfg: RolloutConfig = RolloutConfig(),
    max_steps: int | None = None,
    progress: Progress | None = None,
) -> RolloutResult:
    """Evaluate ``policy`` on ``cfg.num_episodes`` episodes of ``env`` (see the module docstring).

    Args:
        env: the unbatched env (its ``episode.max_steps`` ends the episodes).
        policy: batched ``policy(obs, core, key) -> f32[E, 4]``.
        cfg: rollout settings.
        max_steps: decisions to run at most (default: the env's episode limit).
        progress: called on the host after each chunk with a dict (decisions, max_steps,
            episodes_done, episodes, elapsed, rate in decisions per second over all episodes
            after the first chunk, None during it).
    """
    limit = env.config.episode.max_steps if max_steps is None else max_steps
    return Evaluator(env, policy, cfg, limit).run(progress)


class ProgressPrinter:
    """A one-line progress display on stderr (rewritten in place on a terminal)."""

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, p: dict) -> None:
        frac = p["decisions"] / max(p["max_steps"], 1)
        if p["rate"] is None:
            rate, left = "first chunk compiled", ""
        else:
            # An upper bound: episodes that end early stop the rollout sooner.
            eta = (p["max_steps"] - p["decisions"]) * p["episodes"] / max(p["rate"], 1e-9)
            rate, left = f"{p['rate']:.0f} decisions/s", f", <= {eta:.0f} s left"
        line = (
            f"{self.label}: decisions {p['decisions']}/{p['max_steps']} ({100 * frac:.0f}%), "
            f"episodes done {p['episodes_done']}/{p['episodes']}, {rate}, "
            f"{p['elapsed']:.0f} s elapsed{left}"
        )
        end = "" if self.tty else "\n"
        prefix = "\r\033[K" if self.tty else ""
        self.stream.write(prefix + line + end)
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
