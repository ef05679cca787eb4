"""Hand-written Adam, global-norm gradient clipping and ML-Agents' decay schedules (no optax).

ML-Agents' PPO uses ``torch.optim.Adam`` with its defaults (beta1 0.9, beta2 0.999, eps 1e-8, no
weight decay) and sets the learning rate of every update from ``ModelUtils.DecayedValue``: with the
``linear`` schedule the value falls linearly from its initial value to a floor at ``max_steps``
(learning rate -> 1e-10, epsilon -> 0.1, beta -> 1e-5; ``beta_schedule`` and ``epsilon_schedule``
default to the learning-rate schedule). ML-Agents' PPO does not clip gradients; the clip here is an
option whose default (``inf``) leaves the gradients untouched.

Every function is pure and jit-safe; the optimizer state is a pytree of the parameters' shape.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

PyTree = Any


@dataclasses.dataclass(frozen=True)
class AdamConfig:
    """Static Adam constants (torch.optim.Adam defaults, as ML-Agents uses them)."""

    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8


@struct.dataclass
class AdamState:
    """Adam moments and step count."""

    count: jax.Array  # i32[]: number of updates applied so far
    mu: PyTree  # first moments, same tree and shapes as the parameters
    nu: PyTree  # second moments, same tree and shapes as the parameters


def adam_init(params: PyTree) -> AdamState:
    """Zero moments for ``params``.

    Args:
        params: the parameter pytree.

    Returns:
        An ``AdamState`` with count 0 and zero moments shaped like ``params``.
    """
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    return AdamState(count=jnp.zeros((), jnp.int32), mu=zeros, nu=zeros)


def global_norm(tree: PyTree) -> jax.Array:
    """Euclidean norm of all leaves of ``tree`` taken together, f32[]."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in leaves))


def clip_by_global_norm(grads: PyTree, max_norm: jax.Array | float) -> tuple[PyTree, jax.Array]:
    """Rescale ``grads`` so that their global norm is at most ``max_norm``.

    Args:
        grads: gradient pytree.
        max_norm: f32[] threshold; ``inf`` disables the clip (the scale is then exactly 1).

    Returns:
        ``(clipped_grads, norm)`` where ``norm`` is the global norm before clipping, f32[].
    """
    norm = global_norm(grads)
    # where() keeps the scale exactly 1 below the threshold, so an inf threshold is a no-op.
    scale = jnp.where(norm > max_norm, max_norm / jnp.maximum(norm, 1e-30), 1.0)
    return jax.tree_util.tree_map(lambda g: g * scale.astype(g.dtype), grads), norm


def adam_update(
    grads: PyTree,
    state: AdamState,
    params: PyTree,
    learning_rate: jax.Array | float,
    cfg: AdamConfig = AdamConfig(),
) -> tuple[PyTree, AdamState]:
    """One bias-corrected Adam step (Kingma & Ba, Algorithm 1; torch.optim.Adam's arithmetic).

    ``p <- p - lr * m_hat / (sqrt(v_hat) + eps)`` with ``m_hat = m / (1 - b1^t)`` and
    ``v_hat = v / (1 - b2^t)``.

    Args:
        grads: gradient pytree, shaped like ``params``.
        state: the current ``AdamState``.
        params: parameter pytree.
        learning_rate: f32[] step size (traced, so a schedule can feed it).
        cfg: static Adam constants.

    Returns:
        ``(new_params, new_state)``.
    """
    count = state.count + 1
    t = count.astype(jnp.float32)
    mu = jax.tree_util.tree_map(lambda m, g: cfg.b1 * m + (1.0 - cfg.b1) * g, state.mu, grads)
    nu = jax.tree_util.tree_map(
        lambda v, g: cfg.b2 * v + (1.0 - cfg.b2) * jnp.square(g), state.nu, grads
    )
    bc1 = 1.0 - cfg.b1**t
    bc2 = 1.0 - cfg.b2**t

    def step(p, m, v):
        return p - learning_rate * (m / bc1) / (jnp.sqrt(v / bc2) + cfg.eps)

    new_params = jax.tree_util.tree_map(step, params, mu, nu)
    return new_params, AdamState(count=count, mu=mu, nu=nu)


# The decay schedules of learning rate, beta and epsilon: ML-Agents' linear DecayedValue, or none.
SCHEDULES = ("linear", "constant")


def linear_decay(
    initial: jax.Array | float,
    final: jax.Array | float,
    step: jax.Array | float,
    max_steps: jax.Array | float,
) -> jax.Array:
    """ML-Agents' linear ``polynomial_decay``: ``initial`` at step 0, ``final`` at ``max_steps``.

    Args:
        initial: value at step 0.
        final: floor reached at ``max_steps`` and kept afterwards.
        step: current env-step count (summed over envs, as ML-Agents counts).
        max_steps: the training budget in env steps.

    Returns:
        The decayed value, f32[].
    """
    # (max - step) / max rather than 1 - step / max: exactly 0 at the end of the budget even when
    # XLA turns the division into a multiplication by the reciprocal.
    frac = (max_steps - jnp.minimum(jnp.asarray(step, jnp.float32), max_steps)) / max_steps
    return (initial - final) * frac + final
