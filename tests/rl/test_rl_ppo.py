"""PPO on the toy env: it learns, chunked == one-shot bitwise, vmap over seeds/settings, ICM."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.rl.icm import ICMConfig, icm_loss
from octovox_jax.rl.networks import NetworkConfig
from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer, stack_hparams
from octovox_jax.rl.testing import PointMassConfig, PointMassEnv

NUM_UPDATES = 40
CHUNK = 10


def leaves_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True)
    )


@pytest.fixture(scope="module")
def base():
    env = PointMassEnv()
    cfg = PPOConfig(
        num_envs=32,
        rollout_length=16,
        minibatch_size=128,
        num_epochs=3,
        total_steps=32 * 16 * NUM_UPDATES,
        network=NetworkConfig(hidden_units=64, num_layers=2),
    )
    trainer = PPOTrainer(env, cfg)
    hp = PPOHParams(learning_rate=3e-3)
    key = jax.random.PRNGKey(0)
    oneshot, oneshot_metrics = trainer.train_fn(key, hp)
    runner = trainer.init_fn(key)
    chunks, chunk_metrics = [], []
    for _ in range(NUM_UPDATES // CHUNK):
        runner, m = trainer.chunk_fn(CHUNK)(runner, hp)
        chunks.append(runner)
        chunk_metrics.append(m)
    return dict(
        env=env,
        cfg=cfg,
        trainer=trainer,
        hp=hp,
        key=key,
        oneshot=oneshot,
        oneshot_metrics=oneshot_metrics,
        chunks=chunks,
        chunk_metrics=chunk_metrics,
    )


def test_chunked_training_equals_one_shot_bitwise(base):
    assert int(base["oneshot"].update_step) == NUM_UPDATES
    assert leaves_equal(base["chunks"][-1], base["oneshot"])
    stacked = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *base["chunk_metrics"])
    assert leaves_equal(stacked, base["oneshot_metrics"])


def test_single_update_steps_equal_a_chunk_bitwise(base):
    trainer = base["trainer"]
    runner = trainer.init_fn(base["key"])
    for _ in range(CHUNK):
        runner, _ = trainer.step_fn(runner, base["hp"])
    assert leaves_equal(runner, base["chunks"][0])


def random_policy_return(env: PointMassEnv, num_envs: int, steps: int) -> float:
    """Mean return of finished episodes under uniform random actions in [-1, 1]."""

    @jax.jit
    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = env.reset(jax.random.split(k_reset, num_envs))

        def step(state, k):
            a = jax.random.uniform(k, (num_envs, 4), minval=-1.0, maxval=1.0)
            nxt = env.step(state, a)
            ret = nxt.info["episode_metrics"]["return"]
            return nxt, (jnp.sum(ret * nxt.done), jnp.sum(nxt.done))

        _, (ret_sum, count) = jax.lax.scan(step, state, jax.random.split(k_act, steps))
        return jnp.sum(ret_sum) / jnp.maximum(jnp.sum(count), 1.0)

    return float(run(jax.random.PRNGKey(7)))


def test_toy_env_learns(base):
    cfg = base["cfg"]
    m = base["oneshot_metrics"]
    first = float(m["episode/return"][0])
    last = np.asarray(m["episode/return"][-CHUNK:])
    last_reached = float(np.mean(np.asarray(m["episode/reached"][-CHUNK:])))
    baseline = random_policy_return(base["env"], cfg.num_envs, 10 * base["env"].cfg.max_steps)
    assert np.mean(last) > baseline + 1.0, (np.mean(last), baseline, first)
    assert last_reached > 0.9
    # The schedule decayed the learning rate to ML-Agents' floor by the end of the budget.
    np.testing.assert_allclose(float(m["policy/learning_rate"][-1]), 1e-10, rtol=1e-2)


def test_vmap_over_seeds_and_hparams(base):
    trainer = base["trainer"]
    keys = jnp.stack([base["key"], jax.random.PRNGKey(1)])
    hps = stack_hparams([base["hp"], PPOHParams(learning_rate=1e-3, entropy_coef=0.0)])
    runners, metrics = jax.jit(jax.vmap(trainer.train))(keys, hps)
    single, single_metrics = trainer.train_fn(
        jax.random.PRNGKey(1), PPOHParams(learning_rate=1e-3, entropy_coef=0.0)
    )
    for i, (ref, ref_m) in enumerate(
        [(base["oneshot"], base["oneshot_metrics"]), (single, single_metrics)]
    ):
        member = jax.tree_util.tree_map(lambda x, i=i: x[i], runners)
        for got, want in zip(
            jax.tree_util.tree_leaves(member.params),
            jax.tree_util.tree_leaves(ref.params),
            strict=True,
        ):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-3, atol=1e-5)
        np.testing.assert_allclose(
            np.asarray(metrics["losses/entropy"][i]), np.asarray(ref_m["losses/entropy"]), rtol=1e-4
        )
    # Different seeds and settings give different runs.
    assert not np.allclose(
        np.asarray(runners.params["actor"]["mu"]["kernel"][0]),
        np.asarray(runners.params["actor"]["mu"]["kernel"][1]),
    )


def test_icm_with_grid_observations():
    env = PointMassEnv(PointMassConfig(grid=True))
    cfg = PPOConfig(
        num_envs=8,
        rollout_length=8,
        minibatch_size=32,
        num_epochs=2,
        total_steps=8 * 8 * 4,
        network=NetworkConfig(hidden_units=16, num_layers=1),
        use_icm=True,
        # The thesis' conv encoder for the policy, the one-layer one for the ICM: it halves the
        # compile time, and the conv code is the same as the policy's.
        icm=ICMConfig(
            encoding_size=16, num_layers=1, model_hidden=16, vis_encode_type="fully_connected"
        ),
    )
    trainer = PPOTrainer(env, cfg)
    initial = trainer.init_fn(jax.random.PRNGKey(0))
    runner, m = trainer.chunk_fn(4)(initial, PPOHParams(icm_learning_rate=1e-2))
    assert runner.params["critic"]["value_head_1"]["kernel"].shape == (16, 1)
    assert "encoder_grid" in runner.icm_params["encoder"]
    reward = np.asarray(m["icm/reward_mean"])
    assert reward[0] == 0.0  # no curiosity before the ICM's first update
    assert np.all(reward[1:] > 0.0) and np.all(reward <= 1.0)
    fwd, inv = np.asarray(m["icm/forward_loss"]), np.asarray(m["icm/inverse_loss"])
    assert np.all(np.isfinite(fwd)) and np.all(np.isfinite(inv))
    assert int(runner.icm_opt_state.count) == 4 * cfg.num_epochs * cfg.num_minibatches

    # The ICM learned alongside PPO: on fresh transitions of the same kind (the near-initial
    # policy's Gaussian actions), its loss is lower than with its initial parameters.
    k_reset, k_act = jax.random.split(jax.random.PRNGKey(5))
    actions = jax.random.normal(k_act, (64, 4))
    state = jax.jit(env.reset)(jax.random.split(k_reset, 64))
    nxt = jax.jit(env.step)(state, jnp.clip(actions, -3, 3) / 3)
    valid = 1.0 - nxt.done

    @jax.jit
    def loss(params):
        return icm_loss(trainer.icm, params, state.obs, nxt.obs, actions, valid)[0]

    assert float(loss(runner.icm_params)) < float(loss(initial.icm_params))


def test_fused_bodies_train_as_the_separate_ones():
    """``fuse_bodies`` changes how the actor and critic bodies run, not what they compute: the
    same seed trains to the same parameters and metrics (up to float rounding)."""
    env = PointMassEnv(PointMassConfig(grid=True))
    out = {}
    for fuse in (False, True):
        cfg = PPOConfig(
            num_envs=8,
            rollout_length=8,
            minibatch_size=32,
            num_epochs=2,
            total_steps=8 * 8 * 3,
            network=NetworkConfig(hidden_units=16, num_layers=1, fuse_bodies=fuse),
        )
        trainer = PPOTrainer(env, cfg)
        out[fuse] = trainer.chunk_fn(3)(trainer.init_fn(jax.random.PRNGKey(0)), PPOHParams())
    (r0, m0), (r1, m1) = out[False], out[True]
    for a, b in zip(jax.tree.leaves(r1.params), jax.tree.leaves(r0.params), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    for k in ("losses/policy", "losses/value", "policy/value_estimate"):
        np.testing.assert_allclose(np.asarray(m1[k]), np.asarray(m0[k]), rtol=1e-3, atol=1e-5)


def test_config_errors_are_clear():
    with pytest.raises(ValueError, match="must divide"):
        PPOConfig(num_envs=10, rollout_length=3, minibatch_size=7)
    with pytest.raises(ValueError, match="valid: linear, constant"):
        PPOConfig(schedule="cosine")
