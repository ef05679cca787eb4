"""Gymnasium: the registered ids (``gymnasium.make`` / ``make_vec`` with the agent as a keyword),
the checker on agents with other observation layouts, and the vector env against the single env.

The vector env steps the batched JAX env (vmapped, auto-resetting); the single env steps the
unbatched env with no auto-reset. They share no stepping code, so env ``i`` of the vector env
seeded with ``seed[i]`` must replay the single env's episode for that seed until it ends, and then
start a new episode in the same step (``AutoresetMode.SAME_STEP``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402

import octovox_jax as ov  # noqa: E402
from octovox_jax.env.gym import OctovoxGymEnv, OctovoxVectorEnv  # noqa: E402

AGENT = "blind-octree-explorer"  # no grid sensor: the cheapest env to compile
MAX_STEPS = 3
N = 3
KW = {"agent": AGENT, "num_layouts": 4, "max_steps": MAX_STEPS}


@pytest.fixture(scope="module")
def single():
    env = gymnasium.make("octovox/island-small-v0", **KW)
    yield env
    env.close()


@pytest.fixture(scope="module")
def vec():
    env = gymnasium.make_vec("octovox/island-small-v0", num_envs=N, **KW)
    yield env
    env.close()


def _checked(env) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # As in tests/env/test_gymnasium.py: only the hint about the vector part's declared
    # infinite bounds is expected.
    unbounded = ("minimum value is -infinity", "maximum value is infinity")
    from_gym = [str(w.message) for w in caught if "gymnasium" in w.filename]
    assert not [m for m in from_gym if not any(u in m for u in unbounded)], from_gym


def test_every_scene_is_registered_and_made_with_the_agent_keyword(single, vec):
    for scene in ov.list_scenes():
        spec = gymnasium.spec(f"octovox/{scene}-v0")
        assert spec.kwargs == {"scene": scene} and spec.vector_entry_point is not None
    assert isinstance(single.unwrapped, OctovoxGymEnv)
    inner = single.unwrapped.octovox
    assert inner.config.agent.name == AGENT and inner.scene_info.name == "island-small"
    assert set(single.observation_space.spaces) == {"state"}  # blind: no grid
    assert isinstance(vec, OctovoxVectorEnv) and vec.num_envs == N
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space
    assert vec.observation_space["state"].shape == (N, *single.observation_space["state"].shape)
    assert vec.action_space.shape == (N, 4)


def test_module_prefixed_id_registers_on_the_way():
    # A fresh interpreter that never imported octovox_jax: "module:id" imports the module, which
    # registers the ids.
    code = (
        "import gymnasium\n"
        "env = gymnasium.make('octovox_jax.env.gym:octovox/island-small-v0', "
        "agent='blind-octree-explorer', num_layouts=4)\n"
        "print(type(env.unwrapped).__name__, env.unwrapped.octovox.scene_info.name)\n"
    )
    run = {**os.environ, "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=run)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["OctovoxGymEnv", "island-small"]


def test_env_checker_passes_for_a_blind_agent(single):
    _checked(single.unwrapped)


def test_vector_env_replays_the_single_env_and_resets_in_the_same_step(single, vec):
    seeds = [7, 8, 9]
    obs, info = vec.reset(seed=seeds)
    assert vec.observation_space.contains(obs) and info["length"].shape == (N,)
    assert np.all(info["_length"])
    firsts = [single.reset(seed=s)[0] for s in seeds]
    for i, first in enumerate(firsts):
        np.testing.assert_allclose(obs["state"][i], first["state"], rtol=1e-5, atol=1e-5)

    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.3, 0.3, (MAX_STEPS + 1, N, 4)).astype(np.float32)
    steps = []
    for i, seed in enumerate(seeds):  # the single env, one episode per seed
        single.reset(seed=seed)
        rows = []
        for t in range(MAX_STEPS):
            o, r, term, trunc, inf = single.step(actions[t, i])
            rows.append((o, r, term, trunc, inf))
            if term or trunc:
                break
        steps.append(rows)

    stack = single.unwrapped.octovox.config.episode.stack
    for t in range(MAX_STEPS):
        obs, reward, term, trunc, info = vec.step(actions[t])
        assert reward.dtype == np.float64 and term.dtype == trunc.dtype == np.bool_
        assert vec.observation_space.contains(obs)
        for i in range(N):
            o, r, s_term, s_trunc, s_info = steps[i][t]
            assert (term[i], trunc[i]) == (s_term, s_trunc)
            assert reward[i] == pytest.approx(r, rel=1e-5, abs=1e-6)
            assert info["length"][i] == s_info["length"] == t + 1
            rows = obs["state"][i].reshape(stack, -1)
            if not (s_term or s_trunc):
                np.testing.assert_allclose(obs["state"][i], o["state"], rtol=1e-5, atol=1e-5)
            else:
                # Reset in the same step: the new episode's first observation (one decision in
                # the stack), while reward, flags and metrics are the finished transition's.
                assert np.count_nonzero(np.abs(rows).sum(-1)) == 1
                assert info["_final_info"][i] and info["final_info"]["_length"][i]
                assert info["final_info"]["length"][i] == t + 1
    assert np.all(term | trunc)  # every episode ends by MAX_STEPS
    _, _, term, trunc, info = vec.step(actions[MAX_STEPS])
    assert not np.any(term | trunc) and np.all(info["length"] == 1) and "final_info" not in info


def test_vector_env_errors(vec):
    with pytest.raises(ValueError, match="seed list"):
        vec.reset(seed=[1, 2])
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((N + 1, 4), np.float32))
    fresh = OctovoxVectorEnv(2, env=vec.octovox)
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros((2, 4), np.float32))
    with pytest.raises(ValueError, match="num_envs"):
        OctovoxVectorEnv(0, env=vec.octovox)
