"""ICM losses and rewards against a NumPy forward pass of the same parameters."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.rl.icm import ICM, ICMConfig, icm_loss, intrinsic_rewards


def swish(x):
    return x / (1 + np.exp(-x))


def dense(p, x):
    return x @ np.asarray(p["kernel"], np.float64) + np.asarray(p["bias"], np.float64)


def numpy_icm(params, obs, next_obs, actions):
    """ML-Agents' CuriosityNetwork for vector observations, written out in NumPy."""
    enc = params["encoder"]["LinearEncoder_0"]

    def phi(x):
        return swish(dense(enc["Dense_1"], swish(dense(enc["Dense_0"], x))))

    p, pn = phi(obs), phi(next_obs)
    pred_next = dense(
        params["forward_out"],
        swish(dense(params["forward_hidden"], np.concatenate([p, actions], 1))),
    )
    pred_a = dense(
        params["inverse_out"], swish(dense(params["inverse_hidden"], np.concatenate([p, pn], 1)))
    )
    fwd = 0.5 * np.sum((pn - pred_next) ** 2, axis=1)
    inv = np.sum((actions - pred_a) ** 2, axis=1)
    return fwd, inv


def setup(n=6, d=5):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, d))
    next_obs = rng.normal(size=(n, d))
    actions = rng.normal(size=(n, 4))
    icm = ICM(ICMConfig(encoding_size=8, num_layers=2, model_hidden=7), action_size=4)
    o = {"state": jnp.asarray(obs, jnp.float32)}
    params = icm.init(jax.random.PRNGKey(0), o, o, jnp.asarray(actions, jnp.float32))["params"]
    return icm, params, obs, next_obs, actions


def test_icm_loss_matches_numpy():
    icm, params, obs, next_obs, actions = setup()
    mask = np.array([1, 1, 0, 1, 0, 1], np.float64)
    loss, (fwd, inv) = icm_loss(
        icm,
        params,
        {"state": jnp.asarray(obs, jnp.float32)},
        {"state": jnp.asarray(next_obs, jnp.float32)},
        jnp.asarray(actions, jnp.float32),
        jnp.asarray(mask, jnp.float32),
    )
    f, i = numpy_icm(params, obs, next_obs, actions)
    want_f = np.sum(f * mask) / mask.sum()
    want_i = np.sum(i * mask) / mask.sum()
    np.testing.assert_allclose(float(fwd), want_f, rtol=1e-4)
    np.testing.assert_allclose(float(inv), want_i, rtol=1e-4)
    np.testing.assert_allclose(float(loss), 10 * (0.2 * want_f + 0.8 * want_i), rtol=1e-4)


def test_intrinsic_rewards_match_numpy_and_are_capped():
    icm, params, obs, next_obs, actions = setup(n=6)
    # A rollout of T = 2 steps over B = 3 envs: obs_seq[t + 1] follows obs_seq[t].
    seq = np.stack([obs[:3], obs[3:], next_obs[:3]])  # [T + 1, B, D]
    acts = actions.reshape(2, 3, 4)
    got = intrinsic_rewards(
        icm, params, {"state": jnp.asarray(seq, jnp.float32)}, jnp.asarray(acts, jnp.float32), 0.02
    )
    f0, _ = numpy_icm(params, seq[0], seq[1], acts[0])
    f1, _ = numpy_icm(params, seq[1], seq[2], acts[1])
    want = np.minimum(np.stack([f0, f1]), 1 / 0.02) * 0.02
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4)
    # A large strength makes the cap bind: min(err, 1/s) * s = 1 wherever err >= 1/s.
    capped = np.asarray(
        intrinsic_rewards(
            icm,
            params,
            {"state": jnp.asarray(seq, jnp.float32)},
            jnp.asarray(acts, jnp.float32),
            1e4,
        )
    )
    np.testing.assert_allclose(capped, 1.0, rtol=1e-6)


def test_fused_encodings_match_two_encoder_calls_with_a_grid():
    """``fuse_encodings`` encodes s and s' as one batch; losses and gradients are those of
    encoding each apart (the default)."""
    rng = np.random.default_rng(1)
    n = 5
    grid = lambda: jnp.asarray(rng.integers(0, 2, size=(n, 27, 60, 4)), jnp.float32)  # noqa: E731
    obs = {"state": jnp.asarray(rng.normal(size=(n, 7)), jnp.float32), "grid": grid()}
    nxt = {"state": jnp.asarray(rng.normal(size=(n, 7)), jnp.float32), "grid": grid()}
    actions = jnp.asarray(rng.normal(size=(n, 4)), jnp.float32)
    mask = jnp.asarray([1, 0, 1, 1, 1], jnp.float32)
    cfg = ICMConfig(encoding_size=16, num_layers=1, model_hidden=8)
    icm = ICM(cfg, action_size=4)
    fused = ICM(dataclasses.replace(cfg, fuse_encodings=True), action_size=4)
    params = icm.init(jax.random.PRNGKey(3), obs, nxt, actions)["params"]

    def apart(p):
        enc = lambda o: icm.apply({"params": p}, o, method=ICM.encode)  # noqa: E731
        phi, phi_next = enc(obs), enc(nxt)
        pred_next = icm.apply({"params": p}, phi, actions, method=ICM.predict_next)
        pred_a = icm.apply({"params": p}, phi, phi_next, method=ICM.predict_action)
        fwd = jnp.sum(0.5 * jnp.sum((phi_next - pred_next) ** 2, -1) * mask) / mask.sum()
        inv = jnp.sum(jnp.sum((actions - pred_a) ** 2, -1) * mask) / mask.sum()
        return 10 * (0.2 * fwd + 0.8 * inv)

    def batched(p):
        return icm_loss(fused, p, obs, nxt, actions, mask)[0]

    l0, g0 = jax.value_and_grad(apart)(params)
    default = icm_loss(icm, params, obs, nxt, actions, mask)[0]
    np.testing.assert_allclose(float(default), float(l0), rtol=1e-6)
    l1, g1 = jax.value_and_grad(batched)(params)
    np.testing.assert_allclose(float(l1), float(l0), rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g0), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
