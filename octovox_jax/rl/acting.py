"""Acting: policies that turn observations into env actions, and one unroll over a Brax env.

Everything that steps an env under a policy goes through here: the PPO rollout, the SAC
collection, the evaluation rollout (``eval.rollout``) and the benchmarks. The pieces:

- policy objects with ``act(params, obs, key) -> f32[N, A]`` env actions: ``GaussianPolicy``
  (PPO; the env receives ``clip(a, -c, c) / c``, ``clip_action``, the one place that mapping is
  written), ``SquashedGaussianPolicy`` (SAC; ``tanh``) and ``UniformPolicy`` (actions uniform in
  [-1, 1], the random baseline and the benchmarks' load);
- ``actor_step``: one step of a batched env under a policy function ``(obs, key) -> (action,
  extras)``, as a ``Transition``;
- ``unroll``: ``length`` such steps under ``lax.scan``, one key per step
  (``jax.random.split(key, length)``), with a caller's ``observe`` hook inside the scan (what to
  keep of each step, an accumulator such as a replay buffer);
- ``step_stats`` and ``rollout_metrics``: what an auto-resetting env reports about the episodes
  that ended (``octovox_jax.api.StepReport``) turned into the trainers' ``episode/*`` and
  ``env/*`` metrics.

Only the Brax env API is assumed (``state.obs``, ``reward``, ``done``, ``metrics``, ``info``); the
env is batched (leaves ``[B, ...]``) and, for the trainers, auto-resetting.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct

from octovox_jax.api import step_report
from octovox_jax.rl.losses import gaussian_log_prob
from octovox_jax.rl.storage import as_obs_dict

Metrics = dict[str, jax.Array]
# policy_fn(obs, key) -> (env action f32[B, A], extras): what actor_step calls.
PolicyFn = Callable[[Any, jax.Array], tuple[jax.Array, Any]]


def clip_action(action: jax.Array, clip: float) -> jax.Array:
    """The Gaussian policy's env action ``clip(a, -c, c) / c`` in [-1, 1] (ML-Agents'
    ``AgentAction.to_action_tuple(clip=True)`` at c = 3)."""
    return jnp.clip(action, -clip, clip) / clip


def squashed_sample(
    mean: jax.Array, log_std: jax.Array, noise: jax.Array, eps: float
) -> tuple[jax.Array, jax.Array]:
    """``a = tanh(mean + std noise)`` and its log-density summed over dimensions.

    Args:
        mean, log_std, noise: f32[N, A].
        eps: the tanh correction's epsilon.

    Returns:
        ``(a f32[N, A], log_prob f32[N])``.
    """
    u = mean + jnp.exp(log_std) * noise
    a = jnp.tanh(u)
    log_n = -0.5 * jnp.square(noise) - log_std - 0.5 * math.log(2.0 * math.pi)
    return a, jnp.sum(log_n - jnp.log(1.0 - jnp.square(a) + eps), axis=-1)


# ----------------------------------------------------------------------------------------------
# Policies
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GaussianPolicy:
    """PPO's policy: a Gaussian over raw actions, the env receiving ``clip_action`` of a sample.

    Attributes:
        actor: a module ``actor(obs) -> (mean f32[N, A], log_std f32[A] or f32[N, A])``
            (``rl.networks.Actor``); ``params`` below are its parameters.
        action_clip: c of ``clip(a, -c, c) / c``.
    """

    actor: nn.Module
    action_clip: float = 3.0

    def distribution(self, params: Any, obs: Any) -> tuple[jax.Array, jax.Array]:
        """``(mean f32[N, A], log_std)`` of the Gaussian at ``obs`` (a dict of ``[N, ...]``)."""
        return self.actor.apply({"params": params}, obs)

    def sample(
        self, params: Any, obs: Any, noise: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """A sample from standard-normal ``noise`` f32[N, A].

        Returns:
            ``(env action f32[N, A], raw action f32[N, A], per-dimension log-prob f32[N, A])``;
            the log-prob is of the unclipped raw action.
        """
        return self.sample_from(*self.distribution(params, obs), noise)

    def sample_from(
        self, mean: jax.Array, log_std: jax.Array, noise: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``sample`` of the Gaussian ``(mean, log_std)`` already computed at the observations."""
        action = mean + jnp.exp(log_std) * noise
        log_prob = gaussian_log_prob(action, mean, log_std)
        return clip_action(action, self.action_clip), action, log_prob

    def env_action(
        self, mean: jax.Array, log_std: jax.Array, noise: jax.Array | None = None
    ) -> jax.Array:
        """The env action of ``mean + exp(log_std) noise`` (of ``mean`` without ``noise``)."""
        a = mean if noise is None else mean + jnp.exp(log_std) * noise
        return clip_action(a, self.action_clip)

    def act(self, params: Any, obs: Any, key: jax.Array, deterministic: bool = False) -> jax.Array:
        """Env actions f32[N, A] in [-1, 1]: of a sample, or of the mean when ``deterministic``."""
        mean, log_std = self.distribution(params, obs)
        noise = None if deterministic else jax.random.normal(key, mean.shape, mean.dtype)
        return self.env_action(mean, log_std, noise)


@dataclasses.dataclass(frozen=True)
class SquashedGaussianPolicy:
    """SAC's policy: ``tanh`` of a Gaussian sample, the log std clamped.

    Attributes:
        actor: a module ``actor(obs) -> (mean f32[N, A], log_std f32[N, A])`` (``rl.sac.SACActor``).
        log_std_min, log_std_max: the clamp of the log standard deviation.
        eps: the tanh log-prob correction's epsilon.
    """

    actor: nn.Module
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    eps: float = 1e-6

    def distribution(self, params: Any, obs: Any) -> tuple[jax.Array, jax.Array]:
        """``(mean, clamped log_std)``, f32[N, A] each, of the pre-tanh Gaussian."""
        mean, log_std = self.actor.apply({"params": params}, obs)
        return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)

    def sample(self, params: Any, obs: Any, noise: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(env action f32[N, A], log_prob f32[N])`` from standard-normal ``noise``."""
        mean, log_std = self.distribution(params, obs)
        return squashed_sample(mean, log_std, noise, self.eps)

    def env_action(
        self, mean: jax.Array, log_std: jax.Array, noise: jax.Array | None = None
    ) -> jax.Array:
        """``tanh(mean + exp(log_std) noise)`` (``tanh(mean)`` without ``noise``)."""
        if noise is None:
            return jnp.tanh(mean)
        return squashed_sample(mean, log_std, noise, self.eps)[0]

    def act(self, params: Any, obs: Any, key: jax.Array, deterministic: bool = False) -> jax.Array:
        """Env actions f32[N, A] in [-1, 1]: ``tanh`` of a sample, or of the mean."""
        if deterministic:
            mean, _ = self.actor.apply({"params": params}, obs)
            return jnp.tanh(mean)
        mean, log_std = self.distribution(params, obs)
        return self.env_action(mean, log_std, jax.random.normal(key, mean.shape, mean.dtype))


@dataclasses.dataclass(frozen=True)
class UniformPolicy:
    """Actions uniform in [-1, 1]^A, independent of the observation (the thesis' random agent)."""

    action_size: int = 4

    def act(self, params: Any, obs: Any, key: jax.Array, deterministic: bool = False) -> jax.Array:
        """f32[N, A], N the observation's batch size (``params``, ``deterministic`` unused)."""
        del params, deterministic
        n = jax.tree_util.tree_leaves(obs)[0].shape[0]
        return jax.random.uniform(key, (n, self.action_size), minval=-1.0, maxval=1.0)


def policy_fn(policy: Any, params: Any, deterministic: bool = False) -> PolicyFn:
    """``actor_step``'s ``(obs, key) -> (action, {})`` of a policy object with its parameters."""

    def fn(obs: Any, key: jax.Array) -> tuple[jax.Array, dict]:
        return policy.act(params, as_obs_dict(obs), key, deterministic), {}

    return fn


# ----------------------------------------------------------------------------------------------
# One step, one unroll
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class Transition:
    """One step of a batch of B envs.

    ``next_state`` is the env's state after the step: for an auto-resetting env already the new
    episode's where one ended (``api.step_report`` reads what it reports about the ended one).
    """

    obs: Any  # the observation pytree the policy acted on, leaves [B, ...]
    action: jax.Array  # f32[B, A] the env action
    extras: Any  # what the policy function returned beside the action
    next_state: State  # leaves [B, ...]


def actor_step(
    env: Env, state: State, policy: PolicyFn, key: jax.Array
) -> tuple[State, Transition]:
    """Act on ``state.obs`` with ``policy(obs, key)`` and step the batched ``env`` once."""
    action, extras = policy(state.obs, key)
    nxt = env.step(state, action)
    return nxt, Transition(obs=state.obs, action=action, extras=extras, next_state=nxt)


def _keep(carry: Any, tr: Transition) -> tuple[Any, Transition]:
    return carry, tr


def unroll(
    env: Env,
    state: State,
    policy: PolicyFn,
    key: jax.Array,
    length: int,
    observe: Callable[[Any, Transition], tuple[Any, Any]] = _keep,
    carry: Any = None,
) -> tuple[State, Any, Any]:
    """``length`` ``actor_step``s under one ``lax.scan``, step t with ``split(key, length)[t]``.

    Args:
        env: a batched Brax-API env.
        state: its state, leaves [B, ...].
        policy: ``(obs, key) -> (action f32[B, A], extras)``.
        key: u32[2].
        length: T, the steps to take.
        observe: ``observe(carry, transition) -> (carry, out)``, inside the scan: what to keep of
            each step (``out``, stacked to [T, ...]) and an accumulator (``carry``, e.g. a
            replay buffer written in place). By default the whole transition is kept.
        carry: the accumulator's initial value.

    Returns:
        ``(final state, final carry, stacked outs)``.
    """

    def body(c, step_key):
        s, acc = c
        nxt, tr = actor_step(env, s, policy, step_key)
        acc, out = observe(acc, tr)
        return (nxt, acc), out

    (state, carry), outs = jax.lax.scan(body, (state, carry), jax.random.split(key, length))
    return state, carry, outs


# ----------------------------------------------------------------------------------------------
# What an auto-resetting env reports, and the trainers' rollout metrics
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class StepStats:
    """Per-step reductions over the batch, for ``rollout_metrics``."""

    episode_sums: dict  # {name: f32[]} sum over the envs whose episode ended of its metric
    episode_count: jax.Array  # f32[] episodes that ended
    env_means: dict  # {name: f32[]} batch mean of each of the env's step metrics


def step_stats(state: State) -> StepStats:
    """The reductions of one step's next state that ``rollout_metrics`` needs."""
    done = state.done
    ep = step_report(state).episode_metrics
    return StepStats(
        episode_sums={k: jnp.sum(v * done) for k, v in ep.items()},
        episode_count=jnp.sum(done),
        env_means={k: jnp.mean(v) for k, v in state.metrics.items()},
    )


def _identity(x):
    return x


def rollout_metrics(
    stats: StepStats,
    rewards: jax.Array,
    psum: Callable = _identity,
    pmean: Callable = _identity,
) -> Metrics:
    """``episode/<name>`` (mean over the episodes that ended), ``episode/count``, ``env/<name>``
    (mean over steps and envs) and ``env/reward_mean`` of an unroll.

    Args:
        stats: ``step_stats`` stacked over the T steps (leaves f32[T]).
        rewards: f32[T, B] the env's rewards.
        psum, pmean: reductions over the devices of a data-parallel run (identity on one).
    """
    count = psum(jnp.sum(stats.episode_count))
    metrics = {
        f"episode/{k}": psum(jnp.sum(v)) / jnp.maximum(count, 1.0)
        for k, v in stats.episode_sums.items()
    }
    metrics["episode/count"] = count
    metrics.update({f"env/{k}": pmean(jnp.mean(v)) for k, v in stats.env_means.items()})
    metrics["env/reward_mean"] = pmean(jnp.mean(rewards))
    return metrics
