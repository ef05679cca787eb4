"""Mean per-decision magnitude of every reward term under random actions, both reward profiles.

Used for the table in docs/rewards.md::

    python -m octovox_jax.eval.reward_terms --agent explorer-entropy-8 --scene island-small \
        --envs 4 --decisions 300

The reward constants are an argument of the compiled rollout (``RewardParams`` is a pytree), so
both profiles run through one compilation on the same actions and the same episodes' keys.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.env.config import REWARD_PROFILES, REWARD_TERMS, reward_params
from octovox_jax.env.env import make_env
from octovox_jax.env.wrappers import AutoResetWrapper
from octovox_jax.hoist import hoisted_jit


def term_magnitudes(
    agent: str, scene: str, envs: int, decisions: int, seed: int = 0, num_layouts: int = 4
) -> dict[str, dict[str, float]]:
    """Mean |term| per decision over ``envs`` x ``decisions`` random-action decisions.

    Actions are uniform in [-1, 1]^4; episodes that end are auto-reset (a new layout), so every
    decision counts.

    Returns:
        {profile: {term: mean |value| per decision}}.
    """
    base = make_env(agent, scene, num_layouts=num_layouts)
    wrapped = AutoResetWrapper(base)

    def rollout(rp, key):
        params = base.default_params.replace(reward=rp)  # the same env, other reward constants
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(lambda k: wrapped.reset(k, params))(jax.random.split(k_reset, envs))

        def one(state, k):
            action = jax.random.uniform(k, (envs, 4), minval=-1.0, maxval=1.0)
            state = jax.vmap(lambda s, a: wrapped.step(s, a, params))(state, action)
            terms = jnp.stack([state.metrics[f"reward/{t}"] for t in REWARD_TERMS], -1)
            return state, jnp.abs(terms)  # [E, T]

        _, mags = jax.lax.scan(one, state, jax.random.split(k_act, decisions))
        return mags.mean(axis=(0, 1))  # [T]

    run = hoisted_jit(rollout)
    key = jax.random.PRNGKey(seed)
    out = {}
    for profile in REWARD_PROFILES:
        mags = np.asarray(run(reward_params(profile), key))
        out[profile] = {t: float(v) for t, v in zip(REWARD_TERMS, mags, strict=True)}
    return out


def markdown(mags: dict[str, dict[str, float]]) -> str:
    profiles = list(mags)
    lines = ["| term | " + " | ".join(profiles) + " |", "|---|" + "---|" * len(profiles)]
    for t in REWARD_TERMS:
        lines.append(f"| {t} | " + " | ".join(f"{mags[p][t]:.3g}" for p in profiles) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="explorer-entropy-8")
    ap.add_argument("--scene", default="island-small")
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--decisions", type=int, default=300)
    ap.add_argument("--layouts", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    if a.envs < 1 or a.decisions < 1 or a.layouts < 1:
        raise ValueError("--envs, --decisions and --layouts must be >= 1")
    print(markdown(term_magnitudes(a.agent, a.scene, a.envs, a.decisions, a.seed, a.layouts)))


if __name__ == "__main__":
    main()
