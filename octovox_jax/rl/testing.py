"""A tiny, fast env with the octovox env contract, for the trainer's tests and benchmarks.

``PointMassEnv`` is batched and auto-resetting exactly like the real env is: ``reset(keys[B])``,
``step(state, action[B, 4])``, observations ``{"state": f32[B, 6]}`` or, with ``grid=True``,
``{"state": f32[B, 6], "grid": f32[B, H, W, 4]}``; ``reward``/``done`` f32[B]; an
``api.StepReport`` (``api.step_report(state)``) with ``truncation`` f32[B] and
``episode_metrics`` (a dict of f32[B], valid where ``done``) and, with ``final_obs=True``,
``final_obs`` (the observation before an auto-reset);
``metrics`` holding the per-step reward terms as ``reward/<term>``.

A point in the cube [-1, 1]^3 moves with velocity ``speed * action[:3]`` (the fourth action, the
drone's yaw, is ignored) and must reach a random target: a reward for the distance gained, a bonus
and a terminal end on reaching it, a small time penalty, truncation at ``max_steps``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct

from octovox_jax.api import StepReport, with_report


@dataclasses.dataclass(frozen=True)
class PointMassConfig:
    """Static toy-env constants."""

    grid: bool = False  # add a {"grid": [H, W, 4]} top-down image observation
    grid_size: tuple[int, int] = (20, 20)  # (H, W); 20 is the "simple" encoder's minimum side
    grid_blob_width: float = 0.15  # Gaussian blob width in cube units
    max_steps: int = 50  # truncation limit, env steps
    dt: float = 0.1  # seconds per step
    speed: float = 2.0  # cube units per second at |action| = 1
    reach_radius: float = 0.2
    progress_scale: float = 1.0  # reward per unit of distance gained
    reach_bonus: float = 1.0
    time_penalty: float = 0.01
    final_obs: bool = False  # report the pre-reset observation (StepReport.final_obs, see rl.ppo)


@struct.dataclass
class PointMassState:
    """Per-env toy state (all leaves lead with the env batch axis B)."""

    pos: jax.Array  # f32[B, 3] position in the cube
    target: jax.Array  # f32[B, 3] target position
    t: jax.Array  # i32[B] steps since the episode began
    ep_return: jax.Array  # f32[B] return so far
    rng: jax.Array  # u32[B, 2] per-env key for the next reset


class PointMassEnv(Env):
    """Batched auto-resetting point-mass reaching task (see the module docstring)."""

    def __init__(self, cfg: PointMassConfig = PointMassConfig()):
        self.cfg = cfg

    # -- Brax Env API ---------------------------------------------------------------------------

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        sizes = {"state": (6,)}
        if self.cfg.grid:
            sizes["grid"] = (*self.cfg.grid_size, 4)
        return sizes

    @property
    def action_size(self) -> int:
        return 4

    @property
    def backend(self) -> str:
        return "toy"

    def reset(self, rng: jax.Array) -> State:
        """Start B episodes; ``rng`` is u32[B, 2] (one key per env)."""
        ps = jax.vmap(self._fresh)(rng)
        zeros = jnp.zeros(ps.t.shape, jnp.float32)
        report = StepReport(
            truncation=zeros,
            episode_metrics=self._episode_metrics(ps, zeros),
            final_obs=self._obs(ps) if self.cfg.final_obs else None,
        )
        state = State(
            pipeline_state=ps,
            obs=self._obs(ps),
            reward=zeros,
            done=zeros,
            metrics=self._reward_metrics(zeros, zeros, zeros),
        )
        return with_report(state, report)

    def step(self, state: State, action: jax.Array) -> State:
        """Advance every env by one step; ``action`` f32[B, 4] in [-1, 1]."""
        cfg = self.cfg
        ps: PointMassState = state.pipeline_state
        action = jnp.clip(action, -1.0, 1.0)
        old_dist = jnp.linalg.norm(ps.target - ps.pos, axis=-1)
        pos = jnp.clip(ps.pos + cfg.speed * cfg.dt * action[:, :3], -1.0, 1.0)
        dist = jnp.linalg.norm(ps.target - pos, axis=-1)
        reached = (dist < cfg.reach_radius).astype(jnp.float32)
        r_progress = cfg.progress_scale * (old_dist - dist)
        r_reach = cfg.reach_bonus * reached
        r_time = -cfg.time_penalty * jnp.ones_like(dist)
        reward = r_progress + r_reach + r_time
        t = ps.t + 1
        truncation = (t >= cfg.max_steps).astype(jnp.float32) * (1.0 - reached)
        done = jnp.maximum(reached, truncation)
        ended = PointMassState(
            pos=pos, target=ps.target, t=t, ep_return=ps.ep_return + reward, rng=ps.rng
        )
        ep_metrics = self._episode_metrics(ended, reached)
        # Auto-reset: a new random episode (new target) where done.
        split = jax.vmap(jax.random.split)(ps.rng)
        fresh = jax.vmap(self._fresh)(split[:, 0])
        fresh = fresh.replace(rng=split[:, 1])

        def pick(new, old):
            mask = done.reshape(done.shape + (1,) * (old.ndim - 1)) > 0
            return jnp.where(mask, new, old)

        nxt = jax.tree_util.tree_map(pick, fresh, ended)
        report = StepReport(
            truncation=truncation,
            episode_metrics=ep_metrics,
            final_obs=self._obs(ended) if cfg.final_obs else None,
        )
        state = State(
            pipeline_state=nxt,
            obs=self._obs(nxt),
            reward=reward,
            done=done,
            metrics=self._reward_metrics(r_progress, r_reach, r_time),
        )
        return with_report(state, report)

    # -- internals ------------------------------------------------------------------------------

    def _fresh(self, key: jax.Array) -> PointMassState:
        k_pos, k_target, k_next = jax.random.split(key, 3)
        return PointMassState(
            pos=jax.random.uniform(k_pos, (3,), minval=-1.0, maxval=1.0),
            target=jax.random.uniform(k_target, (3,), minval=-1.0, maxval=1.0),
            t=jnp.zeros((), jnp.int32),
            ep_return=jnp.zeros((), jnp.float32),
            rng=k_next,
        )

    def _obs(self, ps: PointMassState) -> dict[str, jax.Array]:
        obs = {"state": jnp.concatenate([ps.pos, ps.target - ps.pos], axis=-1)}
        if self.cfg.grid:
            obs["grid"] = self._grid(ps)
        return obs

    def _grid(self, ps: PointMassState) -> jax.Array:
        """Top-down image f32[B, H, W, 4]: target blob, agent blob, target height, agent height."""
        h, w = self.cfg.grid_size
        ys = jnp.linspace(-1.0, 1.0, h)[:, None]
        xs = jnp.linspace(-1.0, 1.0, w)[None, :]
        inv = 1.0 / (2.0 * self.cfg.grid_blob_width**2)

        def blob(p):  # p f32[B, 3] -> f32[B, H, W]
            d2 = (xs[None] - p[:, 0, None, None]) ** 2 + (ys[None] - p[:, 1, None, None]) ** 2
            return jnp.exp(-d2 * inv)

        tb, ab = blob(ps.target), blob(ps.pos)
        tz = tb * (0.5 + 0.5 * ps.target[:, 2, None, None])
        az = ab * (0.5 + 0.5 * ps.pos[:, 2, None, None])
        return jnp.stack([tb, ab, tz, az], axis=-1)

    @staticmethod
    def _episode_metrics(ps: PointMassState, reached: jax.Array) -> dict[str, jax.Array]:
        return {
            "return": ps.ep_return,
            "length": ps.t.astype(jnp.float32),
            "reached": reached,
        }

    @staticmethod
    def _reward_metrics(progress, reach, time) -> dict[str, jax.Array]:
        return {"reward/progress": progress, "reward/reach": reach, "reward/time": time}
