"""Wrappers: batching over envs and an auto-reset that draws a new layout.

Brax's own ``AutoResetWrapper`` replays the cached first state of each env, which would show an
agent the same layout forever; ours draws a fresh layout and spawn pose from the scene bank at every
reset, and costs no second ray fan (the env's decision is split into ``transition`` and
``observe``, the ``api.AutoResetEnv`` methods, and the fresh state is swapped in between them).
Stack them as ``VmapWrapper(AutoResetWrapper(env))`` (``wrap_for_training`` does that).

Both take the env's traced parameters as an optional last argument (``EnvParams``; None: the
env's ``default_params``), so a batched training env can run with other constants too.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

from octovox_jax.api import EPISODE_METRICS, TRUNCATION, AutoResetEnv, StepReport, with_report


class AutoResetWrapper(Wrapper):
    """Resets an env whose episode ended, with a new layout and spawn pose (unbatched).

    After a done step, ``state.obs`` is the new episode's first observation, ``state.reward`` and
    ``state.done`` belong to the finished transition, and the state's ``api.StepReport``
    (``api.step_report(state)``) holds the truncation flag and the finished episode's in-depth
    metrics (valid where ``state.done == 1``).
    """

    def __init__(self, env: Env):
        super().__init__(env)
        if not isinstance(env.unwrapped, AutoResetEnv):
            raise TypeError(
                "AutoResetWrapper wraps an env with the api.AutoResetEnv methods (an OctovoxEnv)"
            )

    def reset(self, rng: jax.Array, params: Any = None) -> State:
        env: AutoResetEnv = self.env.unwrapped
        params = env.default_params if params is None else params
        state = env.reset(rng, params)
        metrics = env.episode_metrics(state.pipeline_state)
        return with_report(state, StepReport(state.info[TRUNCATION], metrics))

    def step(self, state: State, action: jax.Array, params: Any = None) -> State:
        env: AutoResetEnv = self.env.unwrapped
        params = env.default_params if params is None else params
        step = env.transition(state.pipeline_state, action, params)
        k_reset, k_keep = jax.random.split(step.core.key)
        with jax.named_scope("auto_reset"):
            fresh = env.initial(k_reset, params)
            core = step.core.replace(key=k_keep)
            core = jax.tree_util.tree_map(lambda f, c: jnp.where(step.done > 0, f, c), fresh, core)
        out = env.observe(step.replace(core=core), params, state.info)
        finished = {k: step.metrics[k] for k in out.info[EPISODE_METRICS]}
        return with_report(out, StepReport(out.info[TRUNCATION], finished))


class VmapWrapper(Wrapper):
    """Batches ``reset``/``step`` over a leading env axis (the scene bank and the parameters stay
    shared)."""

    def reset(self, rng: jax.Array, params: Any = None) -> State:
        """rng: a batch of keys key[B] (or u32[B, 2])."""
        if params is None:
            return jax.vmap(self.env.reset)(rng)
        return jax.vmap(lambda k: self.env.reset(k, params))(rng)

    def step(self, state: State, action: jax.Array, params: Any = None) -> State:
        """action: f32[B, 4]."""
        if params is None:
            return jax.vmap(self.env.step)(state, action)
        return jax.vmap(lambda s, a: self.env.step(s, a, params))(state, action)


def wrap_for_training(env: Env) -> VmapWrapper:
    """The batched, auto-resetting env the trainers use."""
    return VmapWrapper(AutoResetWrapper(env))
