"""The environment: every registered agent runs, shapes, determinism, resets, NaN actions,
retracing."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import octovox_jax as ov
from octovox_jax.env.env import make_config
from octovox_jax.env.wrappers import AutoResetWrapper, wrap_for_training

SCENE = "island-small"
SMALL = dict(num_layouts=4, max_steps=40)


def _rollout_fn(env, steps: int, batch: int = 2):
    """reset + ``steps`` random decisions of the batched, auto-resetting env, as one function."""
    benv = wrap_for_training(env)

    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = benv.reset(jax.random.split(k_reset, batch))

        def body(s, k):
            a = jax.random.uniform(k, (batch, 4), minval=-1.0, maxval=1.0)
            s = benv.step(s, a)
            return s, (s.reward, s.done, s.obs, s.pipeline_state.layout)

        return jax.lax.scan(body, state, jax.random.split(k_act, steps))

    return run


# The proposed method's rollout also checks determinism and auto-reset's new layouts, so it runs
# 5-decision episodes over a 16-layout bank (the other agents: 40 decisions, 4 layouts).
OVERRIDES = {"explorer-entropy-8": dict(num_layouts=16, max_steps=5)}


@functools.cache
def _compiled_rollout(agent: str):
    """``(env, rollout)``: the agent's env and its jitted 50-decision rollout of 2 envs, compiled
    once per test process (two tests fly the proposed method's)."""
    env = ov.make(agent, scene=SCENE, **OVERRIDES.get(agent, SMALL))
    return env, jax.jit(_rollout_fn(env, 50))


# Compiled end to end (CI time: about a minute each on 2 cores): the no-sensor baseline, a blind
# agent, the two agents with their own reward terms (shortest-path angles, semantic map), the
# proposed method (grid, octree, linger, entropy) and the two sensor variants with 16 m leaves and
# constrained walls. Every other base agent (octree-only, ICM, detector, ...) is traced below
# through the same code paths, which checks its shapes and dtypes without compiling.
RUN_AGENTS = (
    "random",
    "blind-agent-voxel",
    "shortest-path+vision",
    "semantic-curiosity",
    "explorer-entropy-8",
    "ev_smallcam.explorer-16",
    "ev_bigscanner.voxel++050-constrained",
)


@pytest.mark.parametrize("agent", RUN_AGENTS)
def test_agent_runs_50_steps(agent):
    env, rollout = _compiled_rollout(agent)
    size = env.observation_size
    final, (reward, done, obs, layout) = rollout(jax.random.PRNGKey(0))
    assert obs["state"].shape == (50, 2, *size["state"])
    if env.config.agent.grid_obs:
        assert obs["grid"].shape == (50, 2, *size["grid"])
    else:
        assert "grid" not in obs and "grid" not in size
    for leaf in jax.tree_util.tree_leaves((reward, obs)):
        assert np.all(np.isfinite(np.asarray(leaf))), agent
    # max_steps of 40 (or 5) forces at least one reset within 50 decisions: reward/done stay
    # finite and the episode counter restarts.
    assert np.asarray(done).sum() >= 2


@pytest.mark.parametrize("agent", [a for a in ov.list_agents() if a not in RUN_AGENTS])
def test_every_agent_traces_with_declared_shapes(agent):
    env = ov.make(agent, scene=SCENE, **SMALL)
    out = jax.eval_shape(_rollout_fn(env, 50), jax.random.PRNGKey(0))
    _, (reward, done, obs, layout) = out
    size = env.observation_size
    assert obs["state"].shape == (50, 2, *size["state"])
    assert ("grid" in obs) == env.config.agent.grid_obs == ("grid" in size)
    assert reward.shape == (50, 2) and reward.dtype == jnp.float32


def test_same_seed_same_rollout_and_resets_draw_new_layouts():
    _, run = _compiled_rollout("explorer-entropy-8")
    a = run(jax.random.PRNGKey(3))
    b = run(jax.random.PRNGKey(3))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    layouts = np.asarray(a[1][3])  # [T, B]
    assert len(np.unique(layouts)) > 4, "auto-reset must draw new layouts from the bank"


@functools.cache
def _counted_step():
    """``(reset, step, traces)``: the auto-resetting single env's jitted reset and step, and the
    list the step's Python body appends to each time it is traced."""
    env = AutoResetWrapper(ov.make("octree-8", scene=SCENE, **SMALL))
    traces = []

    def step(s, a):
        traces.append(1)
        return env.step(s, a)

    return jax.jit(env.reset), jax.jit(step), traces


def test_nan_and_out_of_range_actions_are_sanitized_and_counted():
    reset, step, _ = _counted_step()
    state = reset(jax.random.PRNGKey(0))
    for a in ([jnp.nan, 0.0, 0.0, 0.0], [jnp.inf, -jnp.inf, 5.0, -7.0], [0.5, 0.0, 0.0, 0.0]):
        state = step(state, jnp.asarray(a, jnp.float32))
        for leaf in jax.tree_util.tree_leaves((state.obs, state.reward, state.pipeline_state)):
            leaf = np.asarray(leaf)
            if np.issubdtype(leaf.dtype, np.floating):
                assert np.all(np.isfinite(leaf))
    assert float(state.metrics["invalid_actions"]) == 2.0


def test_step_compiles_once():
    reset, step, traces = _counted_step()
    state = reset(jax.random.PRNGKey(0))
    for i in range(45):  # crosses an episode end (max_steps=40)
        state = step(state, jnp.full((4,), 0.1 * (i % 3), jnp.float32))
    assert len(traces) == 1


def test_unknown_names_and_overrides_are_clear_errors():
    with pytest.raises(ValueError, match="valid scenes"):
        ov.make("octree-8", scene="island-huge")
    with pytest.raises(ValueError, match="valid"):
        ov.make("octree-99", scene=SCENE)
    with pytest.raises(ValueError, match="unknown env override"):
        make_config("octree-8", SCENE, num_lay=3)
    with pytest.raises(ValueError, match="reward profile"):
        make_config("octree-8", SCENE, reward_profile="unreal")
    with pytest.raises(ValueError, match="num_layouts"):
        make_config("octree-8", SCENE, num_layouts=-2)


def test_brax_wrappers_accept_the_env():
    from brax.envs.wrappers import training

    env = training.wrap(ov.make("octree-8", scene=SCENE, **SMALL), episode_length=10)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    state = jax.jit(env.step)(state, jnp.zeros((2, 4)))
    assert state.reward.shape == (2,)


def test_object_centres_are_the_mean_of_all_their_voxels():
    """The oracle's target is each object's voxel centroid, pre-scanned (unreachable) voxels
    included: dividing by the scannable count alone pushed centres metres off their objects."""
    env = ov.make("random", scene="island-large", num_layouts=4, compute_fan=False)
    pos, valid = np.asarray(env.bank.vox_pos), np.asarray(env.bank.vox_valid)
    assert np.asarray(env.unreachable).any()  # the case that went wrong
    for lay in range(pos.shape[0]):
        for k in range(pos.shape[1]):
            if valid[lay, k].any():
                want = pos[lay, k][valid[lay, k]].mean(0)
                np.testing.assert_allclose(np.asarray(env.obj_centre[lay, k]), want, atol=1e-4)
