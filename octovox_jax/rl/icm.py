"""Intrinsic curiosity module (Pathak et al. 2017) as ML-Agents' ``curiosity`` reward signal.

Following ``CuriosityRewardProvider`` / ``CuriosityNetwork`` of ML-Agents' torch trainer:

- state encoder phi: a ``NetworkBody`` of its own (the observation encoders plus ``num_layers``
  dense Swish layers of ``encoding_size``; ML-Agents takes these from the signal's
  ``network_settings``, the thesis sets ``hidden_units: 256``);
- inverse model: ``[phi(s), phi(s')] -> dense 256 + Swish -> linear -> a`` (continuous actions,
  squared error summed over action dimensions);
- forward model: ``[phi(s), a] -> dense 256 + Swish -> linear -> phi(s')``; its error
  ``0.5 * sum (phi(s') - f(phi(s), a))^2`` is both the forward loss and the intrinsic reward;
  the target ``phi(s')`` is not stopped, as in ML-Agents;
- loss ``10 * (0.2 * forward + 0.8 * inverse)``, its own Adam at lr 3e-4 (constant), updated on
  every PPO minibatch;
- reward ``min(r, 1 / strength) * strength`` (strength 0.02) and 0 before the first update
  (``_has_updated_once``); its value head bootstraps through episode ends (``ignore_done``).

Transitions that cross an auto-reset (``done`` steps: the stored next observation already belongs to
the next episode) are masked out of the losses and get no intrinsic reward.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from octovox_jax.rl.networks import NetworkBody, NetworkConfig, Obs, kaiming_normal
from octovox_jax.rl.storage import decode_obs


@dataclasses.dataclass(frozen=True)
class ICMConfig:
    """Static ICM shape and loss weights (ML-Agents curiosity defaults, thesis encoding 256)."""

    encoding_size: int = 256  # thesis: curiosity network_settings hidden_units 256
    num_layers: int = 2  # ML-Agents NetworkSettings default num_layers
    vis_encode_type: str = "simple"  # NetworkSettings default
    model_hidden: int = 256  # ML-Agents' fixed width of the forward and inverse models
    forward_weight: float = 0.2  # CuriosityRewardProvider.beta
    loss_multiplier: float = 10.0  # CuriosityRewardProvider.loss_multiplier
    # Encode s and s' of the loss as one batch of 2N (the same per-sample arithmetic in half as
    # many, twice as large kernels; train.py --fuse-bodies).
    fuse_encodings: bool = False

    @property
    def body(self) -> NetworkConfig:
        return NetworkConfig(self.encoding_size, self.num_layers, self.vis_encode_type)


def _glorot_dense(features: int) -> nn.Dense:
    # ML-Agents' linear_layer default: Xavier-uniform kernel, zero bias.
    return nn.Dense(
        features, kernel_init=nn.initializers.glorot_uniform(), bias_init=nn.initializers.zeros
    )


class ICM(nn.Module):
    """State encoder with forward and inverse models; call ``init`` through ``__call__``."""

    cfg: ICMConfig
    action_size: int

    def setup(self):
        self.encoder = NetworkBody(self.cfg.body)
        # LinearEncoder(., 1, 256): one Kaiming-normal dense layer with Swish.
        self.inverse_hidden = nn.Dense(
            self.cfg.model_hidden, kernel_init=kaiming_normal(), bias_init=nn.initializers.zeros
        )
        self.inverse_out = _glorot_dense(self.action_size)
        self.forward_hidden = nn.Dense(
            self.cfg.model_hidden, kernel_init=kaiming_normal(), bias_init=nn.initializers.zeros
        )
        self.forward_out = _glorot_dense(self.cfg.encoding_size)

    def encode(self, obs: Obs) -> jax.Array:
        """phi(s), f32[N, encoding_size]."""
        return self.encoder(obs)

    def predict_next(self, phi: jax.Array, actions: jax.Array) -> jax.Array:
        """Forward model f32[N, E] from phi(s) f32[N, E] and actions f32[N, A]."""
        h = nn.swish(self.forward_hidden(jnp.concatenate([phi, actions], axis=-1)))
        return self.forward_out(h)

    def predict_action(self, phi: jax.Array, phi_next: jax.Array) -> jax.Array:
        """Inverse model f32[N, A] from phi(s), phi(s') f32[N, E]."""
        h = nn.swish(self.inverse_hidden(jnp.concatenate([phi, phi_next], axis=-1)))
        return self.inverse_out(h)

    def __call__(
        self, obs: Obs, next_obs: Obs, actions: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Returns ``(predicted phi(s') [N, E], phi(s') [N, E], predicted action [N, A])``.

        With ``cfg.fuse_encodings`` s and s' go through the encoder as one batch of 2N.
        """
        if self.cfg.fuse_encodings:
            n = jax.tree.leaves(obs)[0].shape[0]
            both = jax.tree.map(lambda a, b: jnp.concatenate([a, b], axis=0), obs, next_obs)
            phi_both = self.encode(both)
            phi, phi_next = phi_both[:n], phi_both[n:]
        else:
            phi, phi_next = self.encode(obs), self.encode(next_obs)
        return self.predict_next(phi, actions), phi_next, self.predict_action(phi, phi_next)


def forward_error(predicted_next: jax.Array, phi_next: jax.Array) -> jax.Array:
    """ML-Agents' ``compute_reward``: ``0.5 * sum_d (phi' - f)^2``, f32[N]."""
    return jnp.sum(0.5 * jnp.square(phi_next - predicted_next), axis=-1)


def icm_loss(
    icm: ICM,
    params: dict,
    obs: Obs,
    next_obs: Obs,
    actions: jax.Array,
    mask: jax.Array,
    count: jax.Array | None = None,
) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """ML-Agents' curiosity loss on a minibatch.

    Args:
        icm: the module.
        params: its parameters.
        obs: observations f32[N, ...].
        next_obs: the observations after the actions f32[N, ...].
        actions: the (unclipped) sampled actions f32[N, A].
        mask: f32[N] 1 for valid transitions (0 where the next observation is a reset one).
        count: the divisor of the masked means; defaults to ``sum(mask)``. Data-parallel callers
            pass the mean count per device, so that averaging the devices' gradients gives the
            exact masked mean over the whole minibatch.

    Returns:
        ``(loss, (forward_loss, inverse_loss))``, each f32[];
        ``loss = 10 * (0.2 * forward + 0.8 * inverse)``.
    """
    pred_next, phi_next, pred_action = icm.apply({"params": params}, obs, next_obs, actions)
    count = jnp.maximum(jnp.sum(mask) if count is None else count, 1.0)
    fwd = jnp.sum(forward_error(pred_next, phi_next) * mask) / count
    inv = jnp.sum(jnp.sum(jnp.square(actions - pred_action), axis=-1) * mask) / count
    w = icm.cfg.forward_weight
    loss = icm.cfg.loss_multiplier * (w * fwd + (1.0 - w) * inv)
    return loss, (fwd, inv)


def intrinsic_rewards(
    icm: ICM,
    params: dict,
    obs_seq: Obs,
    actions: jax.Array,
    strength: jax.Array | float,
) -> jax.Array:
    """Scaled curiosity rewards of a rollout, ``min(err, 1/strength) * strength`` (<= 1 per step).

    Each observation is encoded once; the time axis is mapped sequentially so that the encoder's
    activations never exist for the whole rollout at once.

    Args:
        icm: the module.
        params: its parameters.
        obs_seq: [T + 1, B, ...] the rollout's observations followed by the one after its last
            step (``obs_seq[t + 1]`` is the observation after the action at ``t``), as stored by
            ``rl.storage.encode_obs`` (decoded one time step at a time) or float32.
        actions: f32[T, B, A] unclipped sampled actions.
        strength: ML-Agents' curiosity strength (0.02 in the thesis).

    Returns:
        f32[T, B] intrinsic rewards (not yet masked at episode ends).
    """
    phi = jax.lax.map(
        lambda o: icm.apply({"params": params}, decode_obs(o), method=ICM.encode), obs_seq
    )

    def step(xs):
        phi_t, phi_next, a = xs
        pred = icm.apply({"params": params}, phi_t, a, method=ICM.predict_next)
        return forward_error(pred, phi_next)

    err = jax.lax.map(step, (phi[:-1], phi[1:], actions))
    return jnp.minimum(err, 1.0 / strength) * strength
