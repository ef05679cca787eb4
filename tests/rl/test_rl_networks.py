"""Network shapes against ML-Agents' conv arithmetic, initializer scales, blind agents."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.rl.networks import (
    ENCODER_TYPES,
    MIN_RESOLUTION,
    ActorCritic,
    Conv,
    NetworkConfig,
    example_obs,
)


def conv_out(hw, k, s):
    """ML-Agents' ``conv_output_shape`` (no padding, no dilation)."""
    return tuple(math.floor((x - k) / s + 1) for x in hw)


def shapes(tree):
    return jax.tree_util.tree_map(lambda x: x.shape, tree)


def test_simple_encoder_shapes_match_mlagents_arithmetic():
    h, w = conv_out(conv_out((27, 60), 8, 4), 4, 2)
    flat = h * w * 32
    ac = ActorCritic(NetworkConfig(hidden_units=24, num_layers=2), action_size=4)
    obs = example_obs({"state": (170,), "grid": (27, 60, 4)}, batch=3)
    params = jax.jit(ac.init)(jax.random.PRNGKey(0), obs)
    enc = shapes(params["actor"]["NetworkBody_0"]["encoder_grid"])
    assert enc["Conv_0"]["kernel"] == (8, 8, 4, 16)
    assert enc["Conv_1"]["kernel"] == (4, 4, 16, 32)
    assert enc["Dense_0"]["kernel"] == (flat, 24)
    body = shapes(params["actor"]["NetworkBody_0"]["LinearEncoder_0"])
    assert body["Dense_0"]["kernel"] == (170 + 24, 24)  # vector obs concatenated with the encoding
    assert body["Dense_1"]["kernel"] == (24, 24)
    mean, log_std = jax.jit(ac.policy)(params, obs)
    assert mean.shape == (3, 4) and log_std.shape == (4,)
    np.testing.assert_array_equal(np.asarray(log_std), 0.0)
    assert jax.eval_shape(ac.value, params, obs).shape == (3, 1)


@pytest.mark.parametrize("kind", ENCODER_TYPES)
def test_every_encoder_traces_on_panoramic_and_narrow_grids(kind):
    ac = ActorCritic(NetworkConfig(hidden_units=8, num_layers=1, vis_encode_type=kind), 4, 2)
    for hw in [(27, 60), (9, 9)]:
        obs = example_obs({"state": (5,), "grid": (*hw, 4)}, batch=2)
        params = jax.eval_shape(ac.init, jax.random.PRNGKey(1), obs)
        assert jax.eval_shape(ac.policy, params, obs)[0].shape == (2, 4)
        assert jax.eval_shape(ac.value, params, obs).shape == (2, 2)


def test_narrow_grid_forward_is_finite():
    ac = ActorCritic(NetworkConfig(hidden_units=8, num_layers=1), 4, 2)
    obs = example_obs({"state": (5,), "grid": (9, 9, 4)}, batch=2)
    obs["grid"] = jnp.ones_like(obs["grid"])

    @jax.jit
    def run(key):
        params = ac.init(key, obs)
        return ac.policy(params, obs)[0], ac.value(params, obs)

    mean, values = run(jax.random.PRNGKey(1))
    assert np.all(np.isfinite(np.asarray(mean))) and np.all(np.isfinite(np.asarray(values)))


def test_nature_cnn_pads_grid_to_its_minimum_side():
    side = MIN_RESOLUTION["nature_cnn"]
    hw = conv_out(conv_out(conv_out((max(27, side), 60), 8, 4), 4, 2), 3, 1)
    ac = ActorCritic(NetworkConfig(8, 1, "nature_cnn"), 4)
    params = jax.eval_shape(
        ac.init, jax.random.PRNGKey(0), example_obs({"s": (2,), "grid": (27, 60, 4)})
    )
    dense = params["actor"]["NetworkBody_0"]["encoder_grid"]["Dense_0"]["kernel"]
    assert dense.shape == (hw[0] * hw[1] * 64, 8)


def test_blind_agent_has_no_encoder():
    ac = ActorCritic(NetworkConfig(16, 2), 4)
    params = jax.eval_shape(ac.init, jax.random.PRNGKey(0), example_obs({"state": (30,)}))
    assert set(params["actor"]["NetworkBody_0"]) == {"LinearEncoder_0"}


def test_initializer_scales_follow_mlagents():
    # mu: Kaiming-normal (linear) x 0.2 -> std 0.2 / sqrt(fan_in); body: std 1 / sqrt(fan_in);
    # conv: torch default U(+-1/sqrt(fan_in)); value head: Xavier-uniform.
    ac = ActorCritic(NetworkConfig(512, 2), 4)
    obs = example_obs({"state": (100,), "grid": (20, 20, 4)})
    params = jax.jit(ac.init)(jax.random.PRNGKey(3), obs)
    mu = np.asarray(params["actor"]["mu"]["kernel"])
    assert abs(mu.std() / (0.2 / math.sqrt(512)) - 1) < 0.1
    dense0 = np.asarray(params["actor"]["NetworkBody_0"]["LinearEncoder_0"]["Dense_0"]["kernel"])
    assert abs(dense0.std() / (1 / math.sqrt(100 + 512)) - 1) < 0.05
    conv = np.asarray(params["actor"]["NetworkBody_0"]["encoder_grid"]["Conv_0"]["kernel"])
    bound = 1 / math.sqrt(8 * 8 * 4)
    assert conv.max() <= bound and conv.min() >= -bound and conv.max() > 0.9 * bound
    head = np.asarray(params["critic"]["value_head_0"]["kernel"])
    assert np.abs(head).max() <= math.sqrt(6 / (512 + 1))
    np.testing.assert_array_equal(np.asarray(params["actor"]["mu"]["bias"]), 0.0)


def test_unknown_encoder_is_a_clear_error():
    with pytest.raises(ValueError, match="valid: simple"):
        NetworkConfig(vis_encode_type="transformer")


def numpy_conv(x, k, stride):
    """VALID cross-correlation, channels last, in plain loops (the obviously-correct reference)."""
    kh, kw, _, cout = k.shape
    oh = (x.shape[1] - kh) // stride + 1
    ow = (x.shape[2] - kw) // stride + 1
    out = np.zeros((x.shape[0], oh, ow, cout))
    for i in range(oh):
        for j in range(ow):
            patch = x[:, i * stride : i * stride + kh, j * stride : j * stride + kw, :]
            out[:, i, j, :] = np.tensordot(patch, k, axes=([1, 2, 3], [0, 1, 2]))
    return out


@pytest.mark.parametrize(
    "kernel,stride,padding,hw",
    [(8, 4, "VALID", (27, 60)), (4, 2, "VALID", (9, 14)), (3, 1, "SAME", (7, 6))],
)
def test_conv_implementations_match_a_numpy_convolution(kernel, stride, padding, hw):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, *hw, 3)).astype(np.float32)
    outs = {}
    for impl in ("lax", "matmul"):
        conv = Conv(5, kernel, stride, padding, impl=impl)
        params = conv.init(jax.random.PRNGKey(0), jnp.asarray(x))  # same key: same parameters
        outs[impl] = np.asarray(jax.jit(conv.apply)(params, jnp.asarray(x)))
    p = jax.tree_util.tree_map(np.asarray, params["params"])
    xp = x
    if padding == "SAME":  # stride 1: (k - 1) // 2 before, the rest after
        lo = (kernel - 1) // 2
        xp = np.pad(x, ((0, 0), (lo, kernel - 1 - lo), (lo, kernel - 1 - lo), (0, 0)))
    want = numpy_conv(xp.astype(np.float64), p["kernel"].astype(np.float64), stride) + p["bias"]
    assert outs["lax"].shape == want.shape
    np.testing.assert_allclose(outs["lax"], want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(outs["matmul"], want, rtol=1e-4, atol=1e-4)


def test_conv_implementations_agree_vmapped_over_seeds():
    """``train.py --num-seeds`` vmaps the networks over per-seed parameters: XLA's convolution
    then becomes a grouped one, the patches form a batched matmul. Both must still compute each
    seed's own convolution, outputs and kernel gradients alike (checked against NumPy per seed)."""
    rng = np.random.default_rng(1)
    seeds, x = 3, rng.normal(size=(3, 2, 27, 60, 4)).astype(np.float32)
    convs = {impl: Conv(16, 8, 4, impl=impl) for impl in ("lax", "matmul")}
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    params = jax.vmap(convs["lax"].init)(keys, jnp.asarray(x))

    def loss(impl, p, xs):
        return jnp.sum(convs[impl].apply(p, xs) ** 2)

    got = {}
    for impl in convs:
        f = jax.jit(jax.vmap(jax.value_and_grad(functools.partial(loss, impl))))
        got[impl] = f(params, jnp.asarray(x))
    k = np.asarray(params["params"]["kernel"], np.float64)
    b = np.asarray(params["params"]["bias"], np.float64)
    for s in range(seeds):
        xs = x[s].astype(np.float64)
        y = numpy_conv(xs, k[s], 4) + b[s]
        oh, ow = y.shape[1:3]
        grad = np.zeros_like(k[s])  # d sum(y^2) / d kernel, tap by tap
        for i in range(8):
            for j in range(8):
                patch = xs[:, i : i + 4 * (oh - 1) + 1 : 4, j : j + 4 * (ow - 1) + 1 : 4, :]
                grad[i, j] = np.tensordot(patch, 2 * y, axes=([0, 1, 2], [0, 1, 2]))
        for impl, (val, grads) in got.items():
            np.testing.assert_allclose(float(val[s]), np.sum(y**2), rtol=1e-4, err_msg=impl)
            g = np.asarray(grads["params"]["kernel"][s])
            np.testing.assert_allclose(g, grad, rtol=1e-3, atol=1e-3 * np.abs(grad).max())


@pytest.mark.parametrize("impl", ["lax", "matmul"])
def test_fused_bodies_compute_the_actor_and_critic_modules(impl):
    """``fuse_bodies`` vmaps one body over the stacked actor and critic parameters; its mean,
    log std and values, and their gradients, are the two modules' own."""
    rng = np.random.default_rng(2)
    obs = {
        "grid": jnp.asarray(rng.integers(0, 2, size=(4, 27, 60, 4)), jnp.float32),
        "state": jnp.asarray(rng.normal(size=(4, 9)), jnp.float32),
    }
    plain = ActorCritic(NetworkConfig(32, 2, conv_impl=impl), action_size=4, num_value_heads=2)
    fused = ActorCritic(
        NetworkConfig(32, 2, conv_impl=impl, fuse_bodies=True), action_size=4, num_value_heads=2
    )
    params = plain.init(jax.random.PRNGKey(5), obs)

    def loss(ac, p):
        mean, log_std, values = ac.policy_and_value(p, obs)
        return jnp.sum(mean**2) + jnp.sum(log_std) + jnp.sum(jnp.sin(values))

    mean, log_std = plain.policy(params, obs)
    want = (mean, log_std, plain.value(params, obs))
    for a, b in zip(fused.policy_and_value(params, obs), want, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    g_plain = jax.grad(functools.partial(loss, plain))(params)
    g_fused = jax.grad(functools.partial(loss, fused))(params)
    assert jax.tree.structure(g_fused) == jax.tree.structure(g_plain)
    for a, b in zip(jax.tree.leaves(g_fused), jax.tree.leaves(g_plain), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
