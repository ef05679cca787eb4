"""SAC: the squashed Gaussian's density, each loss reaching only its own parameters, the soft
target update and the replay ring, learning the toy env, and the command line (stop/resume)."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.app import train as cli
from octovox_jax.rl.acting import squashed_sample
from octovox_jax.rl.checkpoint import list_checkpoints
from octovox_jax.rl.networks import NetworkConfig
from octovox_jax.rl.sac import SACConfig, SACHParams, SACTrainer
from octovox_jax.rl.storage import encode_obs
from octovox_jax.rl.testing import PointMassEnv


def test_squashed_gaussian_log_prob_is_the_change_of_variables():
    rng = np.random.default_rng(0)
    mean, log_std, noise = (rng.normal(size=(5, 4)).astype(np.float32) for _ in range(3))
    a, lp = squashed_sample(jnp.asarray(mean), jnp.asarray(log_std), jnp.asarray(noise), 1e-6)
    u = mean.astype(np.float64) + np.exp(log_std) * noise
    std = np.exp(log_std.astype(np.float64))
    gauss = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * math.log(2 * math.pi)
    want = np.sum(gauss - np.log(1 - np.tanh(u) ** 2 + 1e-6), axis=-1)
    np.testing.assert_allclose(np.asarray(a), np.tanh(u), rtol=1e-5)
    # float32's 1 - tanh(u)^2 loses digits where tanh saturates (as ML-Agents' torch does).
    np.testing.assert_allclose(np.asarray(lp), want, rtol=1e-3, atol=1e-4)


@pytest.fixture(scope="module")
def small():
    env = PointMassEnv()
    cfg = SACConfig(
        num_envs=8,
        rollout_length=4,
        buffer_size=256,
        batch_size=16,
        steps_per_update=8.0,
        total_steps=8 * 4 * 30,
        network=NetworkConfig(16, 1),
    )
    trainer = SACTrainer(env, cfg)
    runner, _ = trainer.step_fn(trainer.init_fn(jax.random.PRNGKey(0)), SACHParams())
    return trainer, runner


def test_one_cycle_fills_the_ring_and_keeps_the_newest_observation(small):
    trainer, runner = small
    buf, cfg = runner.buffer, trainer.cfg
    assert cfg.capacity == 32 and cfg.gradient_steps == 4
    assert int(buf.head) == 4 and int(buf.size) == 4  # T transitions, each with its next obs
    newest = encode_obs(runner.env_state.obs, cfg.image_dtype)["state"]
    np.testing.assert_array_equal(np.asarray(buf.obs["state"][4]), np.asarray(newest))
    assert np.all(np.abs(np.asarray(buf.actions[:4])) <= 1.0)  # squashed env actions
    assert not np.any(np.asarray(buf.actions[5:]))


def test_each_loss_reaches_only_its_own_parameters(small):
    trainer, runner = small
    hp = SACHParams().as_arrays()
    batch = trainer._sample(runner.buffer, jax.random.PRNGKey(1))
    p = runner.params
    trained = (p["actor"], {k: p[k] for k in ("q1", "q2", "value")}, jnp.log(0.5))
    key = jax.random.PRNGKey(2)

    def part(names):
        def f(t):
            m = trainer.losses(t, p, runner.target_value, batch, key, hp)[1]
            return sum(m[n] for n in names)

        return jax.grad(f)(trained)

    full = jax.grad(lambda t: trainer.losses(t, p, runner.target_value, batch, key, hp)[0])(trained)
    policy = part(["losses/policy"])
    critic = part(["losses/q1", "losses/q2", "losses/value"])
    entropy = part(["losses/entropy_coef_loss"])

    def same(a, b):
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-7)

    same(full[0], policy[0])  # the actor learns from the policy loss alone
    same(full[1], critic[1])  # Q and V from their regressions alone
    same(full[2], entropy[2])  # alpha from the entropy loss alone
    zeros = jax.tree_util.tree_map(jnp.zeros_like, trained)
    same(policy[1], zeros[1])  # the policy loss does not move the critics ...
    same(critic[0], zeros[0])  # ... the regressions do not move the actor
    # alpha's loss: -log(alpha) (log pi + target) -> d/dlog_alpha = -(log pi + target) mean.
    m = trainer.losses(trained, p, runner.target_value, batch, key, hp)[1]
    want = m["policy/entropy"] + (-trainer.action_size) * -1.0
    np.testing.assert_allclose(float(entropy[2]), float(want), rtol=1e-5)


def test_target_value_network_is_soft_updated(small):
    trainer, runner = small
    hp = SACHParams(tau=0.25).as_arrays()
    new, m = jax.jit(lambda r, k: trainer._gradient_step(r, k, hp.learning_rate, hp))(
        runner, jax.random.PRNGKey(3)
    )
    assert float(m["sac/learning"]) == 1.0  # 4 slots x 8 envs >= a batch of 16
    leaves = jax.tree_util.tree_leaves
    for t_new, t_old, v in zip(
        leaves(new.target_value),
        leaves(runner.target_value),
        leaves(new.params["value"]),
        strict=True,
    ):
        want = 0.75 * np.asarray(t_old) + 0.25 * np.asarray(v)
        np.testing.assert_allclose(np.asarray(t_new), want, rtol=1e-6, atol=1e-7)
    assert not np.allclose(
        np.asarray(new.params["value"]["v"]["kernel"]),
        np.asarray(runner.params["value"]["v"]["kernel"]),
    )


def test_sac_learns_the_toy_env():
    env = PointMassEnv()
    cfg = SACConfig(
        num_envs=16,
        rollout_length=8,
        buffer_size=4096,
        batch_size=64,
        steps_per_update=2.0,
        total_steps=16 * 8 * 20,
        network=NetworkConfig(64, 2),
    )
    # The toy's rewards are ~0.1 per step: ML-Agents' alpha of 0.5 would drown them (SAC's
    # reward-scale sensitivity), so the run starts from a small one.
    _, m = SACTrainer(env, cfg).train_fn(
        jax.random.PRNGKey(0), SACHParams(learning_rate=1e-3, init_entcoef=0.02)
    )
    count = np.asarray(m["episode/count"])
    reached = np.asarray(m["episode/reached"]) * count
    # Random actions reach the target in about 1 episode in 10 (the first cycles here).
    last = reached[-8:].sum() / count[-8:].sum()
    assert last > 0.9 and count[-8:].sum() > 100, (last, count)


SAC_ARGV = [
    "--agent",
    f"{cli.TOY_AGENT}-sac",
    "--num-envs",
    "8",
    "--rollout-length",
    "4",
    "--hidden-units",
    "16",
    "--num-layers",
    "1",
    "--sac-batch-size",
    "16",
    "--steps-per-update",
    "8",
    "--total-steps",
    str(8 * 4 * 4),
    "--no-tensorboard",
]


def test_sac_through_the_command_line_stops_and_resumes_bitwise(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    lines = []
    assert cli.main([*SAC_ARGV, "--out", str(full)], log=lines.append) == 0
    assert cli.main([*SAC_ARGV, "--out", str(part), "--stop-after-updates", "2"]) == 0
    assert cli.main([*SAC_ARGV, "--out", str(part), "--resume"]) == 0
    assert any("(SAC)" in x and "4 gradient steps of 16" in x for x in lines)
    config = json.loads((full / "config.json").read_text())
    assert config["algorithm"] == "sac" and config["config"]["steps_per_update"] == 8.0
    arrays = {}
    for run in (full, part):
        ckpt = list_checkpoints(run)[-1]
        assert ckpt.name == "ckpt-0000000004"
        with np.load(ckpt / "state.npz") as npz:
            arrays[run.name] = [npz[k] for k in sorted(npz.files)]
    assert all(np.array_equal(a, b) for a, b in zip(arrays["full"], arrays["part"], strict=True))
