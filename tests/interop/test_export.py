"""ONNX export: onnxruntime runs the exported graph and matches the JAX policies on real env
observations, for PPO and SAC run directories and for every visual encoder.

The run directories hold what the trainers write: the trainer's own ``init`` of the real batched
env (the grid agent ``voxel`` on ``island-small``), saved by the checkpoint writer with the
command line's metadata and ``config.json`` keys. Training is stood in for by moving every actor
parameter off its initial value (zero biases, zero log std) and pushing two mean actions past
PPO's clip, so every term of the graph counts.
"""

from __future__ import annotations

import dataclasses
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

import octovox_jax as ov  # noqa: E402
from octovox_jax import export  # noqa: E402
from octovox_jax.env.wrappers import wrap_for_training  # noqa: E402
from octovox_jax.eval.policy import load_run, network_policy  # noqa: E402
from octovox_jax.rl.checkpoint import save_checkpoint  # noqa: E402
from octovox_jax.rl.networks import ENCODER_TYPES, Actor, NetworkConfig, example_obs  # noqa: E402
from octovox_jax.rl.ppo import PPOConfig, PPOTrainer  # noqa: E402
from octovox_jax.rl.sac import SACActor, SACConfig, SACTrainer  # noqa: E402

AGENT = "voxel"  # the grid sensor and the drone's own vector, no curiosity module
OVERRIDES = {"num_layouts": 4, "max_steps": 6}
NET = NetworkConfig(hidden_units=16, num_layers=2)
ENVS = 4


def _perturb(params, key, scale=0.05):
    leaves, tree = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(key, len(leaves))
    moved = [
        x + scale * (1 + jnp.abs(x)) * jax.random.normal(k, x.shape)
        for x, k in zip(leaves, keys, strict=True)
    ]
    return jax.tree_util.tree_unflatten(tree, moved)


def _trained(actor: dict, key) -> dict:
    actor = _perturb(actor, key)
    bias = actor["mu"]["bias"] + jnp.array([5.0, -5.0, 0.0, 0.0])  # two means beyond clip 3
    return {**actor, "mu": {**actor["mu"], "bias": bias}}


def _write_run(path, runner, cfg, algorithm, env):
    """A run directory as ``train.py`` lays it out (the keys the loaders read)."""
    record = {
        "algorithm": algorithm,
        "args": {
            "agent": AGENT + ("-sac" if algorithm == "sac" else ""),
            "scene": "island-small",
            "env_overrides": OVERRIDES,
        },
        "observation_size": {k: list(v) for k, v in env.observation_size.items()},
        "config": dataclasses.asdict(cfg),
    }
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps(record, default=str))
    meta = {"algorithm": algorithm, "config": record["config"], "update": 3, "env_steps": 48}
    save_checkpoint(path, runner, 3, meta)


class _ResetTo:
    """The batched env, but ``reset`` returns a state already computed (saves a compile)."""

    def __init__(self, env, state):
        self._env, self._state = env, state

    def __getattr__(self, name):
        return getattr(self._env, name)

    def reset(self, rng):
        return self._state


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    env = ov.make(AGENT, scene="island-small", **OVERRIDES)
    batched = wrap_for_training(env)
    cfg = PPOConfig(num_envs=ENVS, rollout_length=4, minibatch_size=16, network=NET)
    ppo = PPOTrainer(batched, cfg)
    runner = ppo.init_fn(jax.random.PRNGKey(0))
    params = {**runner.params, "actor": _trained(runner.params["actor"], jax.random.PRNGKey(1))}
    runner = runner.replace(params=params)
    _write_run(root / "ppo", runner, cfg, "ppo", env)

    sac_cfg = SACConfig(num_envs=ENVS, rollout_length=4, buffer_size=64, batch_size=8, network=NET)
    sac = SACTrainer(_ResetTo(batched, runner.env_state), sac_cfg)
    sac_runner = sac.init_fn(jax.random.PRNGKey(2))
    sac_params = {
        **sac_runner.params,
        "actor": _trained(sac_runner.params["actor"], jax.random.PRNGKey(3)),
    }
    sac_runner = sac_runner.replace(params=sac_params)
    _write_run(root / "sac", sac_runner, sac_cfg, "sac", env)

    # Real observations (the reset envs' first decision: 4 layouts and spawns), and as many
    # random ones: a first decision's stacked vector is mostly zeros, the random rows reach every
    # input weight.
    obs = jax.device_get(runner.env_state.obs)
    rng = np.random.default_rng(0)
    noise = {
        "state": rng.normal(size=obs["state"].shape),
        "grid": rng.uniform(size=obs["grid"].shape),
    }
    obs = {k: np.concatenate([obs[k], noise[k]]).astype(np.float32) for k in obs}
    return {"root": root, "env": env, "obs": obs, "ppo": (ppo, runner), "sac": (sac, sac_runner)}


def _session(model):
    model = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(model, providers=["CPUExecutionProvider"])


def _close(got, want):
    np.testing.assert_allclose(got, np.asarray(want), rtol=1e-4, atol=1e-5)


def test_ppo_run_exports_and_matches_the_jax_policy(runs, capsys):
    out = runs["root"] / "ppo.onnx"
    assert export.main([str(runs["root"] / "ppo"), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    obs = runs["obs"]
    real = {k: v[:ENVS] for k, v in obs.items()}
    assert real["grid"].max() > 0 and np.count_nonzero(real["state"]) > 0
    mean, action, log_std = _session(out).run(["mean", "action", "log_std"], obs)

    run = load_run(runs["root"] / "ppo")
    want_action = network_policy(run, runs["env"], deterministic=True)(obs, None, None)
    want_mean, want_log_std = Actor(NET, 4).apply({"params": run.actor_params}, obs)
    _close(mean, want_mean)
    _close(action, want_action)
    _close(log_std, np.broadcast_to(want_log_std, mean.shape))
    assert np.all(np.abs(action[:, :2]) == 1.0) and np.all(np.abs(action) <= 1.0)
    assert np.abs(action).min() > 0

    model = onnx.load(out)
    props = {p.key: p.value for p in model.metadata_props}
    assert props["algorithm"] == "ppo" and props["agent"] == AGENT
    assert float(props["action_clip"]) == 3.0 and props["step"] == "3"
    layout = json.loads(props["observation_layout"])
    grid, state = layout["inputs"]["grid"], layout["inputs"]["state"]
    assert grid["shape"] == ["N", 27, 60, 4] and grid["layout"] == "NHWC"
    assert grid["channels"] == ["boundary", "obstacle", "voxel", "object"]
    assert state["shape"] == ["N", obs["state"].shape[1]]
    assert state["stack"] * state["per_decision"] == obs["state"].shape[1]
    assert sum(p["size"] for p in state["parts"]) == state["per_decision"]
    assert [i.name for i in model.graph.input] == ["grid", "state"]


def test_sac_run_exports_and_matches_the_jax_policy(runs):
    assert export.main([str(runs["root"] / "sac")]) == 0
    path = runs["root"] / "sac" / "policy.onnx"  # the default --out
    obs = runs["obs"]
    mean, action, log_std = _session(path).run(["mean", "action", "log_std"], obs)
    sac, runner = runs["sac"]
    want_mean, want_log_std = SACActor(NET, 4).apply({"params": runner.params["actor"]}, obs)
    _close(mean, want_mean)
    _close(action, sac.policy_action(runner.params, obs))
    _close(log_std, jnp.clip(want_log_std, -20.0, 2.0))
    props = {p.key: p.value for p in onnx.load(path).metadata_props}
    assert props["algorithm"] == "sac" and props["agent"] == AGENT + "-sac"


@pytest.mark.parametrize("encoder", ENCODER_TYPES)
def test_every_visual_encoder_matches(encoder, runs):
    # Every encoder on the same observations (nature_cnn pads the 27 rows to 36, resnet pads its
    # SAME convolutions and pools), random parameters of the right shapes, XLA's convolutions as
    # the reference (the PPO and SAC runs above take the CPU's patches @ kernel form).
    net = NetworkConfig(hidden_units=8, num_layers=1, vis_encode_type=encoder, conv_impl="lax")
    sizes = runs["env"].observation_size
    actor = Actor(net, 4)
    shapes = jax.eval_shape(actor.init, jax.random.PRNGKey(0), example_obs(sizes))["params"]
    rng = np.random.default_rng(4)
    draw = lambda s: (
        rng.normal(size=s.shape) / np.sqrt(np.prod(s.shape[:-1]) if len(s.shape) > 1 else 4)
    )
    params = jax.tree_util.tree_map(lambda s: draw(s).astype(np.float32), shapes)
    params["mu"]["bias"] += np.array([5.0, -5.0, 0.0, 0.0], np.float32)
    model = export.build_model(params, sizes, net, "ppo", action_clip=2.0)
    obs = runs["obs"]
    mean, action, log_std = _session(model.SerializeToString()).run(None, obs)
    want, want_log_std = jax.jit(actor.apply)({"params": params}, obs)
    _close(mean, want)
    _close(action, jnp.clip(want, -2.0, 2.0) / 2.0)
    _close(log_std, np.broadcast_to(want_log_std, mean.shape))


def test_bad_run_dirs_are_one_line_errors(tmp_path, runs, capsys, monkeypatch):
    (tmp_path / "empty").mkdir()
    (tmp_path / "seeds" / "seed-0" / "checkpoints").mkdir(parents=True)
    for target, expected in (
        (tmp_path / "empty", "no checkpoint under"),
        (tmp_path / "missing", "no run directory"),
        (tmp_path / "seeds", "export one seed, e.g."),
    ):
        assert export.main([str(target)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and expected in err and "\n" not in err
    monkeypatch.setitem(sys.modules, "onnx", None)
    assert export.main([str(runs["root"] / "ppo")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and 'pip install -e ".[onnx]"' in err
