"""Evaluate the seeds of one row together: one compiled rollout for all of them.

Every seed's actor is stacked along a leading axis and applied with ``vmap`` inside one
``eval.rollout`` program of ``seeds x episodes`` episodes, so a row of three seeds compiles once,
not three times (compiling dominates a GPU evaluation). Episodes are drawn as ``eval.py`` draws
them (``split(PRNGKey(seed), E)``, a new layout and spawn each) and act with sampled actions, as
ML-Agents' inference does.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import octovox_jax
from octovox_jax.app import compile_cache
from octovox_jax.eval import policy as policy_lib
from octovox_jax.eval.baselines import random_policy
from octovox_jax.eval.metrics import pooled_logged
from octovox_jax.eval.rollout import RolloutConfig, run_rollout


def stacked_policy(runs: Sequence[policy_lib.LoadedRun], env, episodes: int):
    """A batched policy over ``len(runs) * episodes`` episodes: rows ``s * episodes ...`` act with
    run ``s``'s actor (PPO or SAC, as the runs were trained). Returns ``policy(obs, core, key) ->
    f32[S * E, 4]``."""
    pol = policy_lib.acting_policy(runs[0], env.action_size)
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[r.actor_params for r in runs])
    n = len(runs)
    keys = tuple(env.observation_size)

    def act(obs: dict, core, key: jax.Array) -> jax.Array:
        del core
        o = {k: obs[k].reshape(n, episodes, *obs[k].shape[1:]) for k in keys}
        mean, log_std = jax.vmap(pol.distribution)(params, o)
        if log_std.ndim < mean.ndim:  # a state-independent log std: [S, A] -> [S, 1, A]
            log_std = log_std[:, None]
        noise = jax.random.normal(key, mean.shape, mean.dtype)
        return pol.env_action(mean, log_std, noise).reshape(n * episodes, -1)

    return act


def evaluate_row(
    run_dirs: Sequence[str | Path] | None,
    *,
    agent: str,
    scene: str,
    episodes: int,
    max_steps: int,
    overrides: dict[str, Any] | None = None,
    seed: int = 0,
    chunk: int = 500,
    baseline: str | None = None,
    baseline_seeds: int = 1,
) -> dict[str, Any]:
    """In-depth metrics of every seed of a row (or of a baseline).

    Args:
        run_dirs: the seeds' run directories (None for a baseline).
        agent: the agent the env is built for (a run's own agent is checked against it).
        scene: evaluation scene.
        episodes: episodes per seed.
        max_steps: decisions per episode.
        overrides: env overrides (the row's; the episode length is set here).
        seed: evaluation seed.
        chunk: decisions per compiled scan call.
        baseline: "random" to evaluate uniform random actions instead of runs.
        baseline_seeds: a baseline's seeds: that many groups of ``episodes`` episodes, drawn
            independently, each summarized as a seed (so a baseline has a spread over seeds).

    Returns:
        ``{"per_seed": [{metric: mean}], "per_episode": {metric: f[S][E]}, "seconds",
        "compile_seconds", "compile_cached", "decisions_per_second", "device"}``.
    """
    ov = dict(overrides or {})
    ov["max_steps"] = int(max_steps)
    if baseline is None:
        if not run_dirs:
            raise ValueError("evaluate_row needs run directories or a baseline")
        runs = [policy_lib.load_run(d) for d in run_dirs]
        for r in runs:
            if r.agent != runs[0].agent:
                raise ValueError(f"runs of one row must share their agent: {r.agent} != {agent}")
        env = octovox_jax.make(
            runs[0].agent, scene=scene, **{**policy_lib.test_overrides(runs[0]), **ov}
        )
        for r in runs:
            policy_lib.check_compatible(r, env, f"in-depth ({scene})")
        n_seeds = len(runs)
        policy = stacked_policy(runs, env, episodes)
        steps = [r.step for r in runs]
    elif baseline == "random":
        if baseline_seeds < 1:
            raise ValueError(f"baseline_seeds must be >= 1, got {baseline_seeds}")
        env = octovox_jax.make(agent, scene=scene, **ov)
        n_seeds = int(baseline_seeds)
        policy = random_policy(env.action_size)
        steps = [0] * n_seeds
    else:
        raise ValueError(f"unknown baseline {baseline!r}; valid: random")
    cfg = RolloutConfig(num_episodes=n_seeds * episodes, seed=seed, chunk=min(chunk, max_steps))
    t0 = time.perf_counter()
    hits = compile_cache.hits()
    roll = run_rollout(env, policy, cfg, max_steps=max_steps)
    cached = compile_cache.hits() > hits
    per_ep = {
        k: np.asarray(v, np.float64).reshape(n_seeds, episodes) for k, v in roll.metrics.items()
    }
    per_seed = [{k: float(v[s].mean()) for k, v in per_ep.items()} for s in range(n_seeds)]
    if "logged_samples" in per_ep:  # pooled over the seed's episodes, as ML-Agents logs them
        for s in range(n_seeds):
            per_seed[s].update(pooled_logged({k: v[s] for k, v in per_ep.items()}))
    return {
        "per_seed": per_seed,
        "per_seed_sd": [{k: float(v[s].std()) for k, v in per_ep.items()} for s in range(n_seeds)],
        "per_episode": {k: v.round(4).tolist() for k, v in per_ep.items() if k in EPISODE_KEYS},
        "checkpoint_steps": steps,
        "episodes": episodes,
        "max_steps": int(max_steps),
        "seconds": time.perf_counter() - t0,
        "compile_seconds": roll.compile_seconds,
        "compile_cached": cached,  # the rollout was loaded from the persistent cache
        "decisions_per_second": roll.rate,
        "device": str(jax.devices()[0]),
    }


# Metrics kept per episode in the result files (the rest only as per-seed means and SDs).
EPISODE_KEYS = ("objects_scanned", "voxels_scanned", "leaves_visited", "episode_length_pct")


# The DARPA numbers kept per seed (means over that seed's episodes; missing ones left out).
DARPA_KEYS = {
    "obj-goal": (
        "time_to_goal_1",
        "time_to_goal_2",
        "time_to_goal_3",
        "avg_time_to_goal",
        "avg_s_per_m",
        "total_time",
        "goals_reached",
        "reached_goal_1",
        "reached_goal_2",
        "reached_goal_3",
    ),
    "env-goal": (
        "ttc_10",
        "ttc_20",
        "ttc_30",
        "ttc_50",
        "ttc_100",
        "final_coverage_pct",
        "reached_10",
        "reached_20",
        "reached_30",
        "reached_100",
    ),
}


def evaluate_darpa(
    run_dirs: Sequence[str | Path],
    test: str,
    *,
    episodes: int,
    max_steps: int | None = None,
    seed: int = 0,
    chunk: int = 500,
) -> dict[str, Any]:
    """One DARPA test (``eval.darpa``) of every seed of a row, in one compiled rollout.

    The test env is ``eval.darpa.prepare``'s (the test scene, ``max_steps`` decisions: 8000 by
    default); all seeds' actors
    act side by side as in ``evaluate_row``. Each seed's numbers are the test's summaries over its
    own episodes: a time is the mean over the episodes that reached it, and ``reached_*`` says in
    what fraction of episodes that was.

    Returns:
        ``{"per_seed": [{key: mean or None}], "episodes", "max_steps", "seconds", "device"}``.
    """
    from octovox_jax.eval import darpa
    from octovox_jax.eval import metrics as M

    runs = [policy_lib.load_run(d) for d in run_dirs]
    prep = darpa.prepare(darpa.EvalSpec(test=test, run_dir=str(run_dirs[0]), max_steps=max_steps))
    for r in runs:
        policy_lib.check_compatible(r, prep.env, test)
    n = len(runs)
    policy = stacked_policy(runs, prep.env, episodes)
    cfg = RolloutConfig(
        num_episodes=n * episodes,
        seed=seed,
        chunk=min(chunk, prep.max_steps),
        stop_at_full_coverage=test == "env-goal",
    )
    t0 = time.perf_counter()
    roll = run_rollout(prep.env, policy, cfg, max_steps=prep.max_steps)
    book = darpa.bookkeeping(test, roll, float(prep.env.config.drone.decision_dt))
    summarize = M.obj_goal_summary if test == "obj-goal" else M.env_goal_summary
    per_seed = []
    for s in range(n):
        part = {
            k: np.asarray(v)[s * episodes : (s + 1) * episodes]
            for k, v in book["per_episode"].items()
        }
        summ = summarize(part)
        per_seed.append({k: summ[k]["mean"] for k in DARPA_KEYS[test] if k in summ})
    return {
        "per_seed": per_seed,
        "checkpoint_steps": [r.step for r in runs],
        "episodes": episodes,
        "max_steps": int(prep.max_steps),
        "seconds": time.perf_counter() - t0,
        "device": str(jax.devices()[0]),
    }
