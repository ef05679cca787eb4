"""Stable-Baselines3's PPO trains on the Gymnasium adapter (runs where the ``sb3`` extra is
installed; CI's ``test`` extra leaves it out, torch is too heavy)."""

from __future__ import annotations

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

import octovox_jax as ov  # noqa: E402

STEPS = 2048


def test_sb3_ppo_trains_on_the_single_env():
    from stable_baselines3.common.env_checker import check_env

    torch.set_num_threads(1)
    env = ov.OctovoxGymEnv("explorer-entropy-8", scene="island-small", num_layouts=4, max_steps=128)
    check_env(env, warn=True, skip_render_check=True)  # SB3's own checker
    model = sb3.PPO(
        "MultiInputPolicy",
        env,
        n_steps=512,
        batch_size=128,
        n_epochs=2,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
        verbose=0,
    )
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=STEPS)
    assert model.num_timesteps >= STEPS
    after = list(model.policy.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    # Episodes of 128 decisions end (truncated, or terminated by a collision) and are counted.
    episodes = list(model.ep_info_buffer)
    assert len(episodes) >= STEPS // 128 - 1
    assert all(1 <= e["l"] <= 128 and np.isfinite(e["r"]) for e in episodes)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
