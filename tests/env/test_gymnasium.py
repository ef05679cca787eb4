"""The Gymnasium adapter, checked by Gymnasium's own env checker; seeding; the episode-end split."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import octovox_jax as ov  # noqa: E402
from octovox_jax.env.config import DEFAULT_REWARD_PROFILE, reward_params  # noqa: E402

MAX_STEPS = 6


@pytest.fixture(scope="module")
def gym_env():
    # One adapter (one compile of reset and step) for every test of this module.
    env = ov.OctovoxGymEnv(
        "explorer-entropy-8", scene="island-small", num_layouts=4, max_steps=MAX_STEPS
    )
    yield env
    env.close()


def test_gymnasium_env_checker_passes(gym_env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym_env, skip_render_check=True)
    # The checker reports most problems as warnings, not errors: there must be none, except its
    # hint about the vector part's infinite bounds. Those are declared on purpose: it holds octree
    # densities, counts and positions that leave [0, 1] outside the scene, with no finite bound.
    unbounded = ("minimum value is -infinity", "maximum value is infinity")
    from_gym = [str(w.message) for w in caught if "gymnasium" in w.filename]
    assert not [m for m in from_gym if not any(u in m for u in unbounded)], from_gym


def test_spaces_match_the_env(gym_env):
    sizes = gym_env.octovox.observation_size
    space = gym_env.observation_space
    assert set(space.spaces) == {"state", "grid"} == set(sizes)
    for name, box in space.spaces.items():
        assert box.shape == tuple(sizes[name]) and box.dtype == np.float32
    assert space["grid"].shape == (27, 60, 4)
    assert gym_env.action_space.shape == (4,)
    assert np.all(gym_env.action_space.low == -1.0) and np.all(gym_env.action_space.high == 1.0)
    obs, info = gym_env.reset(seed=0)
    assert space.contains(obs)
    assert info["reward/voxel"] == 0.0 and info["length"] == 0.0


def _episode(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


def _equal(a, b) -> bool:
    import jax

    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(x, y) for x, y in zip(la, lb, strict=True))


def test_same_seed_same_episode_other_seeds_differ(gym_env):
    actions = np.random.default_rng(0).uniform(-1, 1, (4, 4)).astype(np.float32)
    first = _episode(gym_env, 11, actions)
    _episode(gym_env, 5, actions)  # something else in between
    again = _episode(gym_env, 11, actions)
    assert _equal(first, again)
    spawns = set()
    for seed in range(6):
        obs, _ = gym_env.reset(seed=seed)
        spawns.add(tuple(np.asarray(gym_env.state.pipeline_state.spawn).round(3)))
    assert len(spawns) > 1, "seeds draw different layouts from the bank"
    # Unseeded resets continue the seeded stream: the same sequence after the same seed.
    gym_env.reset(seed=3)
    a = [gym_env.reset()[0] for _ in range(2)]
    gym_env.reset(seed=3)
    b = [gym_env.reset()[0] for _ in range(2)]
    assert _equal(a, b)


def test_step_limit_truncates_and_a_collision_terminates(gym_env):
    # Hovering: no collision, the episode reaches max_steps and is truncated, not terminated.
    gym_env.reset(seed=1)
    for i in range(1, MAX_STEPS + 1):
        _, _, terminated, truncated, info = gym_env.step(np.zeros(4, np.float32))
        assert not terminated
        assert truncated == (i == MAX_STEPS)
        assert info["length"] == i
    # Flying into the x = 0 wall at 5 m/s ends the episode: terminated, not truncated, and counted
    # in the env's collision metric.
    gym_env.reset(seed=1)
    s = gym_env.state
    core = s.pipeline_state
    qpos = core.drone.qpos.at[0].set(1.2).at[3].set(np.pi)
    qvel = core.drone.qvel.at[0].set(-5.0)
    gym_env.state = s.replace(
        pipeline_state=core.replace(drone=core.drone.replace(qpos=qpos, qvel=qvel))
    )
    _, reward, terminated, truncated, info = gym_env.step(np.array([1, 0, 0, 0], np.float32))
    assert terminated and not truncated
    # The default (Unity) profile's collision reward, paid once.
    assert info["collisions"] == 1.0
    collision = float(reward_params(DEFAULT_REWARD_PROFILE).collision)
    assert info["reward/collision"] == collision == -5.0
    assert isinstance(reward, float)


def test_action_shape_and_order_errors(gym_env):
    fresh = ov.OctovoxGymEnv(env=gym_env.octovox)
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros(4, np.float32))
    gym_env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        gym_env.step(np.zeros(3, np.float32))


def test_import_does_not_need_gymnasium_and_its_absence_is_one_clear_error():
    code = (
        "import sys; sys.modules['gymnasium'] = None\n"
        "import octovox_jax as ov, octovox_jax.env.env\n"
        "assert ov.list_agents()\n"
        "try:\n"
        "    ov.OctovoxGymEnv\n"
        "except ImportError as e:\n"
        "    print('ERR', e)\n"
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("ERR")]
    assert len(lines) == 1 and "pip install gymnasium" in lines[0]
    code = "import sys, octovox_jax, octovox_jax.env.env; print('gymnasium' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stderr
