"""The rollout buffer's compact image storage and the truncation bootstrap from ``final_obs``."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.rl.gae import compute_gae
from octovox_jax.rl.networks import NetworkConfig
from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer
from octovox_jax.rl.storage import decode_obs, encode_obs, quantize_obs
from octovox_jax.rl.testing import PointMassConfig, PointMassEnv


def grid_like(key, shape=(5, 27, 60, 4)):
    """Values like the grid sensor's: distance codes in [0, 1] and one-hot 0/1 flags."""
    k1, k2 = jax.random.split(key)
    codes = jax.random.uniform(k1, shape[:-1] + (2,))
    codes = codes.at[0, 0, :3, 0].set(jnp.array([0.0, 1.0, 0.5]))
    flags = (jax.random.uniform(k2, shape[:-1] + (2,)) < 0.3).astype(jnp.float32)
    return jnp.concatenate([codes, flags], axis=-1)


def test_uint8_storage_keeps_flags_exact_and_codes_to_half_a_step():
    obs = {"grid": grid_like(jax.random.PRNGKey(0)), "state": jnp.linspace(-5, 5, 40).reshape(5, 8)}
    stored = encode_obs(obs, "uint8")
    assert stored["grid"].dtype == jnp.uint8 and stored["state"].dtype == jnp.float32
    assert stored["grid"].nbytes * 4 == obs["grid"].nbytes
    back = decode_obs(stored)
    g, b = np.asarray(obs["grid"]), np.asarray(back["grid"])
    np.testing.assert_array_equal(b[..., 2:], g[..., 2:])  # one-hot flags: exact
    # 0 and 1 come back exactly; 0.5 rounds to 128 / 255.
    np.testing.assert_array_equal(b[0, 0, :3, 0], np.float32([0.0, 1.0, 128 / 255]))
    assert np.max(np.abs(b - g)) <= 0.5 / 255 + 1e-7
    # The same as an independent round(255 x) / 255.
    np.testing.assert_allclose(b, np.round(g * 255) / 255, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(back["state"]), np.asarray(obs["state"]))
    # Decoding what was decoded once changes nothing: the policy and the learner agree.
    again = quantize_obs(back, "uint8")
    np.testing.assert_array_equal(np.asarray(again["grid"]), b)


def test_bfloat16_and_float32_storage():
    g = grid_like(jax.random.PRNGKey(1))
    bf = decode_obs(encode_obs({"grid": g}, "bfloat16"))["grid"]
    assert encode_obs({"grid": g}, "bfloat16")["grid"].dtype == jnp.bfloat16
    np.testing.assert_allclose(np.asarray(bf), np.asarray(g), rtol=2**-8, atol=0)
    f32 = decode_obs(encode_obs({"grid": g}, "float32"))["grid"]
    np.testing.assert_array_equal(np.asarray(f32), np.asarray(g))


def test_the_behaviour_policy_acts_on_the_stored_grid():
    """The log-probs recorded in the rollout are the learner's on the stored observations."""
    env = PointMassEnv(PointMassConfig(grid=True))
    cfg = PPOConfig(
        num_envs=4,
        rollout_length=3,
        minibatch_size=12,
        num_epochs=1,
        total_steps=12,
        network=NetworkConfig(8, 1),
    )
    trainer = PPOTrainer(env, cfg)
    runner = trainer.init_fn(jax.random.PRNGKey(0))
    _, ro, _ = jax.jit(trainer._rollout)(runner.params, runner.env_state, jax.random.PRNGKey(1))
    assert ro.obs["grid"].dtype == jnp.uint8 and ro.obs["grid"].shape == (4, 4, 20, 20, 4)
    obs = decode_obs(jax.tree_util.tree_map(lambda x: x[:-1].reshape((12,) + x.shape[2:]), ro.obs))
    mean, log_std = trainer.ac.policy(runner.params, obs)
    from octovox_jax.rl.losses import gaussian_log_prob

    lp = gaussian_log_prob(ro.actions.reshape(12, 4), mean, log_std)
    np.testing.assert_allclose(np.asarray(lp), np.asarray(ro.log_probs.reshape(12, 4)), atol=1e-5)


def test_truncations_bootstrap_from_the_final_observation_when_the_env_gives_it():
    base = PointMassConfig(max_steps=3, reach_radius=0.0)  # every episode is truncated at 3
    cfg = PPOConfig(
        num_envs=4,
        rollout_length=7,
        minibatch_size=28,
        num_epochs=1,
        total_steps=28,
        network=NetworkConfig(8, 1),
    )
    key = jax.random.PRNGKey(2)
    outs = {}
    for final in (False, True):
        trainer = PPOTrainer(PointMassEnv(dataclasses.replace(base, final_obs=final)), cfg)
        runner = trainer.init_fn(key)
        rollout = jax.jit(trainer._rollout)(runner.params, runner.env_state, key)
        outs[final] = (trainer, runner, rollout)
    (_, _, (_, ro_stand, _)), (trainer, runner, (_, ro, _)) = outs[False], outs[True]
    assert ro_stand.final_values is None and ro.final_values.shape == (7, 4, 1)
    np.testing.assert_array_equal(np.asarray(ro.actions), np.asarray(ro_stand.actions))
    trunc = np.asarray(ro.truncations * ro.dones) > 0
    assert trunc[2].all() and trunc[5].all() and trunc.sum() == 8
    # The bootstrap value is V(s_T) of the pre-reset observation: recompute it from the env.
    env = PointMassEnv(dataclasses.replace(base, final_obs=True))
    state, finals = runner.env_state, []
    for t in range(7):
        state = env.step(state, jnp.clip(ro.actions[t], -3, 3) / 3)
        finals.append(trainer.ac.value(runner.params, state.info["final_obs"]))
    np.testing.assert_allclose(
        np.asarray(ro.final_values), np.asarray(jnp.stack(finals)), rtol=1e-5, atol=1e-6
    )
    # ... and it differs from the stand-in V(s_{T-1}) that GAE uses without it.
    last_obs = decode_obs(jax.tree_util.tree_map(lambda x: x[-1], ro.obs))
    last = trainer.ac.value(runner.params, last_obs)[:, 0]
    args = (ro.rewards, ro.values[..., 0], ro.dones, ro.truncations, last, 0.99, 0.95)
    with_final = compute_gae(*args, truncation_values=ro.final_values[..., 0])[0]
    stand_in = compute_gae(*args)[0]
    assert not np.allclose(np.asarray(with_final), np.asarray(stand_in))
    # A whole update runs with it (the bootstrap goes into GAE).
    runner2, m = trainer.step_fn(runner, PPOHParams())
    assert np.isfinite(float(m["losses/value"])) and int(runner2.update_step) == 1
