"""Loading training runs: checkpoints (rl.checkpoint) and config.json as app.train writes it."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import octovox_jax
from octovox_jax.app import train as cli
from octovox_jax.eval import darpa
from octovox_jax.eval import policy as P
from octovox_jax.eval.rollout import RolloutConfig, run_rollout
from octovox_jax.rl.checkpoint import restore_latest, save_checkpoint
from octovox_jax.rl.networks import ActorCritic, NetworkConfig, example_obs
from octovox_jax.rl.optim import adam_init
from octovox_jax.rl.ppo import PPOConfig, PPOTrainer
from octovox_jax.rl.sac import SACConfig, SACTrainer
from octovox_jax.rl.testing import PointMassEnv

NET = NetworkConfig(hidden_units=16, num_layers=1)
AGENT = "blind-octree-explorer"  # no grid: a small actor


@pytest.fixture(scope="module")
def env():
    return octovox_jax.make(AGENT, scene="island-small", num_layouts=4)


@pytest.fixture(scope="module")
def toy_runner():
    """A real trainer RunnerState (of the toy env), whose params the tests replace."""
    cfg = PPOConfig(num_envs=4, rollout_length=8, minibatch_size=8, network=NET)
    return PPOTrainer(PointMassEnv(), cfg).init_fn(jax.random.PRNGKey(0)), cfg


def write_run(path, runner, cfg, agent, scene="island-small", step=7, observation_size=None):
    """A run directory as app.train.run_training leaves it: config.json plus checkpoints."""
    desc = {"config": dataclasses.asdict(cfg), "hparams": {"learning_rate": 3e-4}}
    path.mkdir(parents=True, exist_ok=True)
    args = {"agent": agent, "scene": scene, "hidden_units": NET.hidden_units}
    record = {"args": args, **desc}
    if observation_size is not None:
        record["observation_size"] = {k: list(v) for k, v in observation_size.items()}
    (path / "config.json").write_text(json.dumps(record))
    save_checkpoint(path, runner, step, {**desc, "update": step})
    return path


def runner_for(env, toy_runner, seed=1):
    runner, _ = toy_runner
    ac = ActorCritic(NET, env.action_size)
    params = ac.init(jax.random.PRNGKey(seed), example_obs(env.observation_size, 1))
    return runner.replace(params=params, opt_state=adam_init(params)), ac, params


def test_load_run_restores_the_actor(tmp_path, env, toy_runner):
    runner, ac, params = runner_for(env, toy_runner)
    run_dir = write_run(
        tmp_path / "r1", runner, toy_runner[1], AGENT, observation_size=env.observation_size
    )
    run = P.load_run(run_dir)
    assert run.agent == AGENT and run.scene == "island-small" and run.step == 7
    assert run.network == NET and run.action_clip == 3.0 and run.algorithm == "ppo"
    jax.tree_util.tree_map(np.testing.assert_array_equal, run.actor_params, params["actor"])
    P.check_compatible(run, env, "obj-goal")
    # The loaded policy acts exactly as the trainer's actor with the saved parameters.
    obs = {"state": jax.random.normal(jax.random.PRNGKey(3), (5, *env.observation_size["state"]))}
    pol = P.network_policy(run, env, deterministic=True)
    mean, log_std = ac.policy(params, obs)
    np.testing.assert_allclose(
        pol(obs, None, jax.random.PRNGKey(0)), np.clip(mean, -3, 3) / 3, rtol=1e-6, atol=1e-6
    )
    sampled = P.network_policy(run, env)(obs, None, jax.random.PRNGKey(0))
    noise = jax.random.normal(jax.random.PRNGKey(0), mean.shape)
    np.testing.assert_allclose(
        sampled, jnp.clip(mean + jnp.exp(log_std) * noise, -3, 3) / 3, rtol=1e-6, atol=1e-6
    )


def test_latest_run_picks_the_newest_checkpoint(tmp_path, env, toy_runner):
    runner, _, _ = runner_for(env, toy_runner)
    assert P.latest_run(tmp_path / "nothing") is None
    write_run(tmp_path / "a", runner, toy_runner[1], AGENT, observation_size=env.observation_size)
    write_run(tmp_path / "b", runner, toy_runner[1], AGENT, observation_size=env.observation_size)
    (tmp_path / "baselines").mkdir()  # eval output folders are not runs
    assert P.latest_run(tmp_path).name == "b"
    write_run(
        tmp_path / "a", runner, toy_runner[1], AGENT, step=8, observation_size=env.observation_size
    )
    assert P.latest_run(tmp_path).name == "a"


def test_other_observation_layout_is_a_one_line_error(tmp_path, env, toy_runner):
    # Parameters for the blind agent's 160 inputs, but the run says it was an explorer with a grid.
    runner, _, _ = runner_for(env, toy_runner)
    run_dir = write_run(
        tmp_path / "r2",
        runner,
        toy_runner[1],
        "explorer-entropy-8",
        observation_size=env.observation_size,
    )
    spec = darpa.EvalSpec(test="obj-goal", run_dir=str(run_dir), num_layouts=4)
    with pytest.raises(P.RunError) as e:
        darpa.prepare(spec)
    msg = str(e.value)
    assert "\n" not in msg and "the obj-goal test gives" in msg and "grid" in msg


def test_an_actor_that_does_not_fit_its_recorded_layout_is_refused(tmp_path, env, toy_runner):
    # The run records the explorer's layout (with a grid) but holds the blind agent's actor.
    runner, _, _ = runner_for(env, toy_runner)
    sizes = {"state": (410,), "grid": (27, 60, 4)}
    run_dir = write_run(
        tmp_path / "r4", runner, toy_runner[1], "explorer-entropy-8", observation_size=sizes
    )
    with pytest.raises(P.RunError) as e:
        P.load_run(run_dir)
    msg = str(e.value)
    assert "\n" not in msg and "does not hold the PPO actor" in msg


def test_without_a_record_the_layout_is_the_checkpointed_env_state_s(tmp_path, toy_runner):
    # A run without observation sizes in its config.json: the toy env's own observations.
    runner, cfg = toy_runner
    run = P.load_run(write_run(tmp_path / "toy", runner, cfg, "toy-pointmass"))
    assert run.observation_size == {k: tuple(v) for k, v in PointMassEnv().observation_size.items()}
    jax.tree_util.tree_map(np.testing.assert_array_equal, run.actor_params, runner.params["actor"])


def test_toy_run_and_missing_checkpoint_errors(tmp_path, toy_runner):
    runner, cfg = toy_runner
    run_dir = write_run(tmp_path / "toy", runner, cfg, "toy-pointmass")
    with pytest.raises(P.RunError, match="not a thesis agent"):
        darpa.prepare(darpa.EvalSpec(test="env-goal", run_dir=str(run_dir)))
    (tmp_path / "empty").mkdir()
    with pytest.raises(P.RunError, match="no checkpoint"):
        P.load_run(tmp_path / "empty")
    with pytest.raises(P.RunError, match="no run directory"):
        P.load_run(tmp_path / "missing")


def test_corrupt_checkpoint_is_refused(tmp_path, env, toy_runner):
    runner, _, _ = runner_for(env, toy_runner)
    run_dir = write_run(
        tmp_path / "bad", runner, toy_runner[1], AGENT, observation_size=env.observation_size
    )
    state = next((run_dir / "checkpoints").iterdir()) / "state.npz"
    data = bytearray(state.read_bytes())
    data[len(data) // 2] ^= 0xFF
    state.write_bytes(bytes(data))
    with pytest.raises(P.RunError, match="corrupt"):
        P.load_run(run_dir)


def test_recorded_observation_size_is_checked(tmp_path, env, toy_runner):
    # app.train writes the env's observation sizes next to the args; a different layout is refused.
    ac = ActorCritic(NET, env.action_size)
    small = {"state": (150,)}
    params = ac.init(jax.random.PRNGKey(1), example_obs(small, 1))
    other = toy_runner[0].replace(params=params, opt_state=adam_init(params))
    run = P.load_run(
        write_run(tmp_path / "r150", other, toy_runner[1], AGENT, observation_size=small)
    )
    with pytest.raises(P.RunError, match=r"trained for observations \{'state': \(150,\)\}"):
        P.check_compatible(run, env, "env-goal")
    runner, _, _ = runner_for(env, toy_runner)
    run_dir = write_run(
        tmp_path / "r3", runner, toy_runner[1], AGENT, observation_size=env.observation_size
    )
    cfg = json.loads((run_dir / "config.json").read_text())
    cfg["args"]["env_overrides"] = {"reward_profile": "unity", "num_layouts": 64}
    (run_dir / "config.json").write_text(json.dumps(cfg))
    run = P.load_run(run_dir)
    P.check_compatible(run, env, "env-goal")
    # The test sets the scene bank itself; the rest of the training overrides carry over.
    assert P.test_overrides(run) == {"reward_profile": "unity"}


def test_a_trained_sac_run_is_evaluated_as_a_ppo_run_is(tmp_path, env):
    # A tiny SAC run of the blind agent through the command line, then eval/policy + eval/rollout.
    run_dir = tmp_path / "sac"
    argv = [
        "--agent",
        f"{AGENT}-sac",
        "--scene",
        "island-small",
        "--env-override",
        "num_layouts=4",
        "--env-override",
        "max_steps=20",
        "--num-envs",
        "4",
        "--rollout-length",
        "4",
        "--hidden-units",
        "16",
        "--num-layers",
        "1",
        "--sac-batch-size",
        "8",
        "--steps-per-update",
        "8",
        "--total-steps",
        "32",
        "--no-tensorboard",
        "--out",
        str(run_dir),
    ]
    assert cli.main(argv) == 0
    run = P.load_run(run_dir)
    assert run.algorithm == "sac" and run.agent == f"{AGENT}-sac" and run.step == 2
    # The actor as the trainer saved it, read by structure from the whole runner checkpoint.
    runner = restore_latest(run_dir, jax.eval_shape(lambda: _sac_runner(run, env)))[0]
    jax.tree_util.tree_map(np.testing.assert_array_equal, run.actor_params, runner.params["actor"])
    P.check_compatible(run, env, "in-depth (island-small)")
    # The evaluation policy is the trainer's: tanh of the mean, or of a clamped-Gaussian sample.
    trainer = SACTrainer(env, SACConfig(network=run.network))
    obs = {"state": jax.random.normal(jax.random.PRNGKey(3), (5, *env.observation_size["state"]))}
    det = P.network_policy(run, env, deterministic=True)(obs, None, None)
    np.testing.assert_allclose(det, trainer.policy_action(runner.params, obs), rtol=1e-6)
    sampled = P.network_policy(run, env)(obs, None, jax.random.PRNGKey(0))
    mean, log_std = trainer.policy.distribution(run.actor_params, obs)
    noise = jax.random.normal(jax.random.PRNGKey(0), mean.shape)
    np.testing.assert_allclose(sampled, jnp.tanh(mean + jnp.exp(log_std) * noise), rtol=1e-6)
    assert np.abs(np.asarray(sampled)).max() <= 1.0
    # And the whole evaluation runs on it (darpa.prepare builds the same policy).
    spec = darpa.EvalSpec(
        test=None,
        run_dir=str(run_dir),
        scene="island-small",
        num_layouts=4,
        num_episodes=2,
        max_steps=6,
        chunk=6,
    )
    prep = darpa.prepare(spec)
    roll = run_rollout(prep.env, prep.policy, RolloutConfig(num_episodes=2, chunk=6), 6)
    assert roll.decisions == 6 and np.all(roll.log.path[-1] > 0)


def _sac_runner(run, env):
    """A fresh SAC runner state of the run's shapes (the target to restore its checkpoint into)."""
    from octovox_jax.env.wrappers import wrap_for_training

    cfg = json.loads((run.path / "config.json").read_text())["config"]
    names = {f.name for f in dataclasses.fields(SACConfig)} - {"network", "adam"}
    sac_cfg = SACConfig(**{k: v for k, v in cfg.items() if k in names}, network=run.network)
    return SACTrainer(wrap_for_training(env), sac_cfg).init(jax.random.PRNGKey(0))
