"""Wrappers: batching over envs and an auto-reset that draws a new layout.

Brax's own ``AutoResetWrapper`` replays the cached first state of each env, which would show an
agent the same layout forever; ours draws a fresh layout and spawn pose from the scene bank at every
reset, and costs no second ray fan (the env's decision is split into ``_transition`` and
``_observe``, and the fresh state is swapped in between them). Stack them as
``VmapWrapper(AutoResetWrapper(env))`` (``wrap_for_training`` does that).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper

from octovox_jax.env.env import OctovoxEnv


class AutoResetWrapper(Wrapper):
    """Resets an env whose episode ended, with a new layout and spawn pose (unbatched).

    After a done step, ``state.obs`` is the new episode's first observation, ``state.reward`` and
    ``state.done`` belong to the finished transition, and ``state.info["episode_metrics"]`` holds
    the finished episode's in-depth metrics (valid where ``state.done == 1``).
    """

    def __init__(self, env: OctovoxEnv):
        super().__init__(env)
        if not isinstance(env.unwrapped, OctovoxEnv):
            raise TypeError("AutoResetWrapper wraps an OctovoxEnv")

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        core = state.pipeline_state
        metrics = self.env.unwrapped.episode_metrics(core)
        return state.replace(info={**state.info, "episode_metrics": metrics})

    def step(self, state: State, action: jax.Array) -> State:
        env: OctovoxEnv = self.env.unwrapped
        core, reward, done, trunc, metrics = env._transition(state.pipeline_state, action)
        k_reset, k_keep = jax.random.split(core.key)
        with jax.named_scope("auto_reset"):
            fresh = env._initial(k_reset)
            core = core.replace(key=k_keep)
            core = jax.tree_util.tree_map(lambda f, c: jnp.where(done > 0, f, c), fresh, core)
        out = env._observe(core, reward, done, trunc, metrics, state.info)
        finished = {k: metrics[k] for k in out.info["episode_metrics"]}
        return out.replace(info={**out.info, "episode_metrics": finished})


class VmapWrapper(Wrapper):
    """Batches ``reset``/``step`` over a leading env axis (the scene bank stays shared)."""

    def reset(self, rng: jax.Array) -> State:
        """rng: a batch of keys key[B] (or u32[B, 2])."""
        return jax.vmap(self.env.reset)(rng)

    def step(self, state: State, action: jax.Array) -> State:
        """action: f32[B, 4]."""
        return jax.vmap(self.env.step)(state, action)


def wrap_for_training(env: OctovoxEnv) -> VmapWrapper:
    """The batched, auto-resetting env the trainers use."""
    return VmapWrapper(AutoResetWrapper(env))
