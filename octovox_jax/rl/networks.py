"""Actor and critic networks after ML-Agents' torch ones (``torch_entities/``), in flax.linen.

Observation pytree: a dict of arrays with a leading batch axis. A leaf of rank 2 (``[N, D]``, the
stacked vector observation ``"state"``) passes through unchanged (no normalization); a leaf of rank
4 (``[N, H, W, C]``, the grid sensor ``"grid"``, channels last) goes through the visual encoder of
``vis_encode_type``, zero-padded at the bottom and right up to that encoder's minimum side. The
encodings are concatenated and passed through ``num_layers`` Swish layers of ``hidden_units``.
The actor has a state-independent log standard deviation; the critic has its own body and one
value head per reward signal. Initializers, the encoders' minimum sides and why ``conv_impl``
defaults to matmul convolutions on the CPU: docs/ml-agents.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

Obs = Mapping[str, jax.Array]

CONV_IMPLS: tuple[str, ...] = ("auto", "lax", "matmul")
ENCODER_TYPES: tuple[str, ...] = ("simple", "nature_cnn", "resnet", "match3", "fully_connected")
MIN_RESOLUTION: dict[str, int] = {
    "fully_connected": 1,
    "match3": 5,
    "simple": 20,
    "nature_cnn": 36,
    "resnet": 15,
}


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Static network shape (ML-Agents ``network_settings``; thesis values as defaults)."""

    hidden_units: int = 256  # thesis run63++100.yaml: hidden_units 256
    num_layers: int = 2  # num_layers 2
    vis_encode_type: str = "simple"  # vis_encode_type simple
    conv_impl: str = "auto"  # convolutions as XLA convs ("lax") or patches @ kernel ("matmul")
    # PPO's actor and critic bodies as one program vmapped over their stacked parameters (one
    # set of twice-as-wide kernels instead of two); the same function and parameters either way.
    fuse_bodies: bool = False

    def __post_init__(self):
        if self.conv_impl not in CONV_IMPLS:
            valid = ", ".join(CONV_IMPLS)
            raise ValueError(f"unknown conv_impl {self.conv_impl!r}; valid: {valid}")
        if self.vis_encode_type not in ENCODER_TYPES:
            valid = ", ".join(ENCODER_TYPES)
            raise ValueError(f"unknown vis_encode_type {self.vis_encode_type!r}; valid: {valid}")
        if self.num_layers < 1 or self.hidden_units < 1:
            raise ValueError("num_layers and hidden_units must be >= 1")


# ----------------------------------------------------------------------------------------------
# Initializers (torch semantics)
# ----------------------------------------------------------------------------------------------


# The initializers draw a flat vector and reshape it: XLA:CPU compiles a 4-D random draw (a conv
# kernel) several times slower than a 1-D one, and init compiles once per trainer.
# fan_in = prod(shape[:-1]) for dense (in, out) and conv (kh, kw, in, out) kernels alike.


def kaiming_normal(gain: float = 1.0) -> Callable:
    """torch ``kaiming_normal_(nonlinearity="linear")`` times ``gain``: N(0, gain^2 / fan_in)."""

    def init(key, shape, dtype=jnp.float32):
        std = gain / math.sqrt(math.prod(shape[:-1]))
        return std * jax.random.normal(key, (math.prod(shape),), dtype).reshape(shape)

    return init


def _uniform(bound: float) -> Callable:
    def init(key, shape, dtype=jnp.float32):
        flat = jax.random.uniform(key, (math.prod(shape),), dtype, -bound, bound)
        return flat.reshape(shape)

    return init


def torch_default_kernel(key, shape, dtype=jnp.float32):
    """torch's default Conv2d weight init, kaiming_uniform(a=sqrt(5)): U(+-1/sqrt(fan_in))."""
    return _uniform(1.0 / math.sqrt(math.prod(shape[:-1])))(key, shape, dtype)


def torch_default_bias(fan_in: int) -> Callable:
    """torch's default Conv2d bias init U(+-1/sqrt(fan_in))."""
    return _uniform(1.0 / math.sqrt(fan_in))


def _same_pad(x: jax.Array, kernel: int, stride: int) -> jax.Array:
    """XLA's "SAME" padding of f32[N, H, W, C] made explicit (extra row/column at the end)."""
    pads = []
    for size in x.shape[1:3]:
        total = max((-(-size // stride) - 1) * stride + kernel - size, 0)
        pads.append((total // 2, total - total // 2))
    return jnp.pad(x, ((0, 0), *pads, (0, 0)))


def _conv_as_matmul(x: jax.Array, kernel: jax.Array, stride: int) -> jax.Array:
    """A VALID convolution as patches @ kernel (im2col from strided slices).

    XLA:CPU runs convolution gradients inside ``while`` loops (the epochs and minibatch scans)
    several times slower than outside them (jax-ml/jax#12868); patches and a matmul do not have
    that problem. Same arithmetic as the convolution up to the order of the sums.
    """
    kh, kw, cin, cout = kernel.shape
    oh = (x.shape[1] - kh) // stride + 1
    ow = (x.shape[2] - kw) // stride + 1
    cols = [
        x[:, i : i + stride * (oh - 1) + 1 : stride, j : j + stride * (ow - 1) + 1 : stride, :]
        for i in range(kh)
        for j in range(kw)
    ]
    # Channel order (kh, kw, cin) matches kernel.reshape(kh * kw * cin, cout).
    return jnp.concatenate(cols, axis=-1) @ kernel.reshape(kh * kw * cin, cout)


def resolve_conv_impl(impl: str) -> str:
    """``"auto"`` -> ``"matmul"`` on the CPU backend, ``"lax"`` (XLA's convolution) elsewhere."""
    if impl == "auto":
        return "matmul" if jax.default_backend() == "cpu" else "lax"
    return impl


class Conv(nn.Module):
    """2-D convolution, channels last, torch's default initialization (``nn.Conv2d``)."""

    features: int
    kernel: int
    stride: int
    padding: str = "VALID"  # or "SAME"
    impl: str = "auto"  # CONV_IMPLS

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        k, cin = self.kernel, x.shape[-1]
        kernel = self.param("kernel", torch_default_kernel, (k, k, cin, self.features))
        bias = self.param("bias", torch_default_bias(k * k * cin), (self.features,))
        if self.padding == "SAME":
            x = _same_pad(x, k, self.stride)
        if resolve_conv_impl(self.impl) == "matmul":
            y = _conv_as_matmul(x, kernel, self.stride)
        else:
            y = jax.lax.conv_general_dilated(
                x,
                kernel,
                (self.stride, self.stride),
                "VALID",
                dimension_numbers=("NHWC", "HWIO", "NHWC"),
            )
        return y + bias


def dense(features: int, gain: float = 1.0, name: str | None = None) -> nn.Dense:
    return nn.Dense(
        features, kernel_init=kaiming_normal(gain), bias_init=nn.initializers.zeros, name=name
    )


def _pad_to(x: jax.Array, min_side: int) -> jax.Array:
    """Zero-pad f32[N, H, W, C] at the bottom/right so that H, W >= ``min_side``."""
    pad_h = max(0, min_side - x.shape[1])
    pad_w = max(0, min_side - x.shape[2])
    if pad_h == 0 and pad_w == 0:
        return x
    return jnp.pad(x, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)))


# ----------------------------------------------------------------------------------------------
# Visual encoders: f32[N, H, W, C] -> f32[N, output_size]
# ----------------------------------------------------------------------------------------------


class SimpleVisualEncoder(nn.Module):
    """Conv 8x8/4 -> 16, conv 4x4/2 -> 32, dense; LeakyReLU after each (ML-Agents ``simple``)."""

    output_size: int
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = nn.leaky_relu(Conv(16, 8, 4, impl=self.conv_impl)(x))
        x = nn.leaky_relu(Conv(32, 4, 2, impl=self.conv_impl)(x))
        x = x.reshape(x.shape[0], -1)
        return nn.leaky_relu(dense(self.output_size, 1.41)(x))


class NatureVisualEncoder(nn.Module):
    """Mnih et al.'s DQN torso: 32 8x8/4, 64 4x4/2, 64 3x3/1, dense (ML-Agents ``nature_cnn``)."""

    output_size: int
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = nn.leaky_relu(Conv(32, 8, 4, impl=self.conv_impl)(x))
        x = nn.leaky_relu(Conv(64, 4, 2, impl=self.conv_impl)(x))
        x = nn.leaky_relu(Conv(64, 3, 1, impl=self.conv_impl)(x))
        x = x.reshape(x.shape[0], -1)
        return nn.leaky_relu(dense(self.output_size, 1.41)(x))


class _ResNetBlock(nn.Module):
    channels: int
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        h = Conv(self.channels, 3, 1, "SAME", impl=self.conv_impl)(nn.swish(x))
        h = Conv(self.channels, 3, 1, "SAME", impl=self.conv_impl)(nn.swish(h))
        return x + h


class ResNetVisualEncoder(nn.Module):
    """IMPALA ResNet: stacks of 16, 32, 32 channels, each conv 3x3, max-pool 3x3/2, 2 blocks."""

    output_size: int
    conv_impl: str = "auto"
    channels: Sequence[int] = (16, 32, 32)
    blocks_per_stack: int = 2

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for ch in self.channels:
            x = Conv(ch, 3, 1, "SAME", impl=self.conv_impl)(x)
            x = nn.max_pool(x, (3, 3), (2, 2), padding="VALID")
            for _ in range(self.blocks_per_stack):
                x = _ResNetBlock(ch, self.conv_impl)(x)
        x = nn.swish(x).reshape(x.shape[0], -1)
        return nn.relu(dense(self.output_size, 1.41)(x))


class SmallVisualEncoder(nn.Module):
    """King's Candy-Crush CNN: 35 3x3/1, 144 3x3/1, dense (ML-Agents ``match3``)."""

    output_size: int
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = nn.leaky_relu(Conv(35, 3, 1, impl=self.conv_impl)(x))
        x = nn.leaky_relu(Conv(144, 3, 1, impl=self.conv_impl)(x))
        x = x.reshape(x.shape[0], -1)
        return nn.leaky_relu(dense(self.output_size, 1.41)(x))


class FullyConnectedVisualEncoder(nn.Module):
    """Flatten, one dense layer with LeakyReLU (ML-Agents ``fully_connected``)."""

    output_size: int
    conv_impl: str = "auto"  # no convolutions; kept for a uniform signature

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = x.reshape(x.shape[0], -1)
        return nn.leaky_relu(dense(self.output_size, 1.41)(x))


VISUAL_ENCODERS: dict[str, type[nn.Module]] = {
    "simple": SimpleVisualEncoder,
    "nature_cnn": NatureVisualEncoder,
    "resnet": ResNetVisualEncoder,
    "match3": SmallVisualEncoder,
    "fully_connected": FullyConnectedVisualEncoder,
}


# ----------------------------------------------------------------------------------------------
# Body, actor, critic
# ----------------------------------------------------------------------------------------------


class LinearEncoder(nn.Module):
    """``num_layers`` x (dense ``hidden_units``, Swish), Kaiming-normal gain 1, zero biases."""

    hidden_units: int
    num_layers: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for _ in range(self.num_layers):
            x = nn.swish(dense(self.hidden_units)(x))
        return x


class NetworkBody(nn.Module):
    """Encode an observation dict (vectors as they are, grids by the visual encoder), then MLP."""

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, obs: Obs) -> jax.Array:
        """Encode ``obs``.

        Args:
            obs: dict of f32[N, D] vectors and f32[N, H, W, C] grids (sorted by key for a fixed
                concatenation order).

        Returns:
            f32[N, hidden_units].
        """
        encoder_cls = VISUAL_ENCODERS[self.cfg.vis_encode_type]
        min_side = MIN_RESOLUTION[self.cfg.vis_encode_type]
        parts = []
        for key in sorted(obs):
            x = obs[key]
            if x.ndim == 2:
                parts.append(x)
            elif x.ndim == 4:
                enc = encoder_cls(
                    self.cfg.hidden_units, conv_impl=self.cfg.conv_impl, name=f"encoder_{key}"
                )
                parts.append(enc(_pad_to(x, min_side)))
            else:
                raise ValueError(
                    f"observation {key!r} has shape {x.shape}: expected [N, D] or [N, H, W, C]"
                )
        return LinearEncoder(self.cfg.hidden_units, self.cfg.num_layers)(
            jnp.concatenate(parts, axis=-1)
        )


class Actor(nn.Module):
    """Gaussian policy: mean from the body, state-independent log std (init 0)."""

    cfg: NetworkConfig
    action_size: int

    @nn.compact
    def __call__(self, obs: Obs) -> tuple[jax.Array, jax.Array]:
        """Returns ``(mean f32[N, A], log_std f32[A])``."""
        h = NetworkBody(self.cfg)(obs)
        mean = dense(self.action_size, 0.2, name="mu")(h)
        log_std = self.param("log_std", nn.initializers.zeros, (self.action_size,))
        return mean, log_std


class Critic(nn.Module):
    """Value network with its own body and one linear head per reward signal."""

    cfg: NetworkConfig
    num_heads: int = 1

    @nn.compact
    def __call__(self, obs: Obs) -> jax.Array:
        """Returns f32[N, num_heads] value estimates (column 0: extrinsic, 1: curiosity)."""
        h = NetworkBody(self.cfg)(obs)
        heads = [
            nn.Dense(
                1,
                kernel_init=nn.initializers.glorot_uniform(),
                bias_init=nn.initializers.zeros,
                name=f"value_head_{i}",
            )(h)
            for i in range(self.num_heads)
        ]
        return jnp.concatenate(heads, axis=-1)


@dataclasses.dataclass(frozen=True)
class ActorCritic:
    """The separate actor and critic of ML-Agents' PPO; params are ``{"actor", "critic"}``."""

    cfg: NetworkConfig
    action_size: int
    num_value_heads: int = 1

    @property
    def actor(self) -> Actor:
        return Actor(self.cfg, self.action_size)

    @property
    def critic(self) -> Critic:
        return Critic(self.cfg, self.num_value_heads)

    def init(self, rng: jax.Array, obs: Obs) -> dict:
        """Initialize both networks from an example observation batch ``obs`` ([N, ...])."""
        k_actor, k_critic = jax.random.split(rng)
        return {
            "actor": self.actor.init(k_actor, obs)["params"],
            "critic": self.critic.init(k_critic, obs)["params"],
        }

    def policy(self, params: dict, obs: Obs) -> tuple[jax.Array, jax.Array]:
        """``(mean f32[N, A], log_std f32[A])`` of the Gaussian policy."""
        return self.actor.apply({"params": params["actor"]}, obs)

    def value(self, params: dict, obs: Obs) -> jax.Array:
        """f32[N, num_value_heads] value estimates."""
        return self.critic.apply({"params": params["critic"]}, obs)

    def policy_and_value(self, params: dict, obs: Obs) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(mean f32[N, A], log_std f32[A], values f32[N, num_value_heads])`` at ``obs``.

        With ``cfg.fuse_bodies`` the two bodies (same architecture, own parameters) run as one
        ``vmap`` over their stacked parameters, so each layer is one kernel for both networks;
        the heads are the modules' own dense layers. Otherwise ``policy`` and ``value``.
        """
        if not self.cfg.fuse_bodies:
            mean, log_std = self.policy(params, obs)
            return mean, log_std, self.value(params, obs)
        pa, pc = params["actor"], params["critic"]
        stacked = jax.tree.map(
            lambda a, c: jnp.stack([a, c]), pa["NetworkBody_0"], pc["NetworkBody_0"]
        )
        body = NetworkBody(self.cfg)
        h = jax.vmap(lambda p: body.apply({"params": p}, obs))(stacked)  # [2, N, hidden]

        def linear(x, p):
            return x @ p["kernel"] + p["bias"]

        mean = linear(h[0], pa["mu"])
        heads = [linear(h[1], pc[f"value_head_{i}"]) for i in range(self.num_value_heads)]
        return mean, pa["log_std"], jnp.concatenate(heads, axis=-1)


def example_obs(observation_size: Mapping[str, tuple[int, ...] | int], batch: int = 1) -> dict:
    """Zero observation batch f32[batch, ...] from an env's ``observation_size`` dict."""
    out = {}
    for key, shape in observation_size.items():
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        out[key] = jnp.zeros((batch, *shape), jnp.float32)
    return out
