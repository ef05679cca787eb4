"""The evaluation framework (thesis §3.8.1, §4.2): DARPA obj-goal, env-goal, in-depth.

Tests:
    ``obj-goal``  the ``darpa-obj`` scene (sequential: one object at a time 30-50 m from the spawn,
                  the next appears once it is scanned, three in all); time to goal 1, 2, 3, total
                  time, seconds per metre between goals.
    ``env-goal``  the ``darpa-env`` scene (no objects); time to 10 %, ..., 100 % coverage of the
                  lower half of the volume; an episode ends at full coverage, as the thesis' test.
    ``None``      the in-depth metrics (with the F1 score) on a scene of choice (a run's
                  own training scene by default).
DARPA episodes are 8000 decisions (800 simulated seconds, the thesis' 40,000 timesteps).
Coverage is the env's own octree, whose leaf edge is the agent's (4, 8 or 16 m, as each Unity
agent's octree): coarser leaves reach a coverage level sooner, so compare TTC between agents of
one leaf size, or read it with that in mind.

``evaluate`` builds the test env for a policy source (a trained run, the random baseline, or the
scripted controller), runs the jitted rollout and does the host-side bookkeeping of
``eval.metrics``. Its result is a plain dict (JSON-ready apart from the NumPy arrays, which
``report`` converts) plus the raw rollout for the plots.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import numpy as np

import octovox_jax
from octovox_jax.env.agents import parse_agent
from octovox_jax.env.env import OctovoxEnv
from octovox_jax.eval import metrics as M
from octovox_jax.eval import policy as policy_lib
from octovox_jax.eval.baselines import random_policy, scripted_policy
from octovox_jax.eval.rollout import Policy, RolloutConfig, RolloutResult, run_rollout

TESTS = {"obj-goal": "darpa-obj", "env-goal": "darpa-env"}
DARPA_MAX_STEPS = 8000  # decisions per DARPA test episode
BASELINES = ("random", "scripted")
SCRIPTED_SETUP_AGENT = "explorer-entropy-8"  # the scripted baseline's observation/reward setup


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """What to evaluate and how.

    Attributes:
        test: "obj-goal", "env-goal" or None (in-depth metrics on ``scene``).
        run_dir: a training run to evaluate (None for a baseline).
        baseline: "random" or "scripted" when ``run_dir`` is None.
        setup_agent: the agent config the scripted baseline runs under (observation and reward
            setup); the random baseline uses the "random" agent unless this is set.
        scene: scene of the in-depth evaluation (default: the run's scene, or island-large).
        num_episodes: episodes (side by side).
        max_steps: decisions per episode (default 8000 for DARPA tests, else the env's 1000).
        seed: evaluation seed.
        num_layouts: scene-bank layouts (None: the descriptor's default).
        bank_seed: scene-bank seed.
        chunk: decisions per compiled scan call.
        deterministic: a trained policy acts with its mean instead of sampling.
        overrides: extra env overrides.
    """

    test: str | None = "obj-goal"
    run_dir: str | None = None
    baseline: str | None = None
    setup_agent: str | None = None
    scene: str | None = None
    num_episodes: int = 16
    max_steps: int | None = None
    seed: int = 0
    num_layouts: int | None = None
    bank_seed: int = 0
    chunk: int = 500
    deterministic: bool = False
    overrides: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self):
        if self.test is not None and self.test not in TESTS:
            raise ValueError(f"unknown test {self.test!r}; valid: {', '.join(TESTS)}")
        if (self.run_dir is None) == (self.baseline is None):
            raise ValueError("give exactly one of run_dir and baseline")
        if self.baseline is not None and self.baseline not in BASELINES:
            raise ValueError(f"unknown baseline {self.baseline!r}; valid: {', '.join(BASELINES)}")


@dataclasses.dataclass
class Prepared:
    """A test env with its policy, ready to roll out."""

    env: OctovoxEnv
    policy: Policy
    label: str
    agent: str
    scene: str
    max_steps: int
    run: policy_lib.LoadedRun | None


def prepare(spec: EvalSpec) -> Prepared:
    """Build the test env and the policy of ``spec``.

    Raises:
        policy_lib.RunError: a missing run or checkpoint, or one that cannot serve the test.
        ValueError: an unknown agent, scene or override.
    """
    run = None
    if spec.run_dir is not None:
        run = policy_lib.load_run(spec.run_dir)
        agent = run.agent
        overrides = policy_lib.test_overrides(run)
        default_scene = run.scene
        label = run.name
    else:
        if spec.baseline == "scripted":
            agent = spec.setup_agent or SCRIPTED_SETUP_AGENT
        else:
            agent = spec.setup_agent or "random"
        overrides = {}
        default_scene = "island-large"
        label = spec.baseline if spec.setup_agent is None else f"{spec.baseline}({agent})"
    try:
        parse_agent(agent)
    except ValueError as e:
        if run is None:
            raise
        raise policy_lib.RunError(
            f"run {run.name} was trained as {agent!r}, which is not a thesis agent: it cannot be "
            f"evaluated on an octovox scene"
        ) from e
    scene = TESTS[spec.test] if spec.test is not None else (spec.scene or default_scene)
    max_steps = spec.max_steps or (DARPA_MAX_STEPS if spec.test is not None else None)
    overrides.update(dict(spec.overrides))
    overrides.update(num_layouts=spec.num_layouts, bank_seed=spec.bank_seed)
    if max_steps is not None:
        overrides["max_steps"] = int(max_steps)
    env = octovox_jax.make(agent, scene=scene, **overrides)
    test_name = spec.test or f"in-depth ({scene})"
    if run is not None:
        policy_lib.check_compatible(run, env, test_name)
        policy = policy_lib.network_policy(run, env, spec.deterministic)
    elif spec.baseline == "scripted":
        policy = scripted_policy(env)
    else:
        policy = random_policy(env.action_size)
    return Prepared(
        env=env,
        policy=policy,
        label=label,
        agent=agent,
        scene=scene,
        max_steps=env.config.episode.max_steps,
        run=run,
    )


def bookkeeping(test: str | None, roll: RolloutResult, dt: float) -> dict[str, Any]:
    """Per-episode numbers and their summaries for a test, from the rollout's log.

    Returns:
        ``{"per_episode": {name: array[E, ...]}, "summary": {name: summarize(...)},
        "metrics": {name: summarize(...)}, "metrics_per_episode": {name: f[E]}}``.
    """
    log = roll.log
    out: dict[str, Any] = {}
    if test == "obj-goal":
        meters = M.goal_spawn_distance(roll.goal_times, roll.goal_centres, roll.start_pos)
        per = M.obj_goal_episodes(log.objects, log.path, dt, alive=log.alive, goal_meters=meters)
        out["summary"] = M.obj_goal_summary(per)
    elif test == "env-goal":
        per = M.env_goal_episodes(log.coverage, dt, alive=log.alive)
        out["summary"] = M.env_goal_summary(per)
    else:
        per = {}
        out["summary"] = {}
    out["per_episode"] = per
    out["metrics_per_episode"] = roll.metrics
    out["metrics"] = M.metrics_summary(roll.metrics)
    return out


def evaluate(spec: EvalSpec, progress=None, prepared: Prepared | None = None) -> dict[str, Any]:
    """Run one evaluation.

    Args:
        spec: what to evaluate.
        progress: a rollout progress callback (e.g. ``rollout.ProgressPrinter``).
        prepared: a ``prepare(spec)`` result to reuse.

    Returns:
        A dict with ``label``, ``agent``, ``scene``, ``test``, the settings, ``timing``,
        ``summary``, ``per_episode``, ``metrics`` (in-depth summaries), ``metrics_per_episode``,
        ``coverage_timeline`` (mean lower-half coverage per decision, decision 0 first),
        ``objects_timeline`` (mean objects completed per decision) and, under ``"_rollout"`` and
        ``"_env"``, the raw rollout and env for the plots (not serialized).
    """
    p = prepared or prepare(spec)
    cfg = RolloutConfig(
        num_episodes=spec.num_episodes,
        seed=spec.seed,
        chunk=spec.chunk,
        stop_at_full_coverage=spec.test == "env-goal",
    )
    roll = run_rollout(p.env, p.policy, cfg, max_steps=p.max_steps, progress=progress)
    return make_result(spec, p, roll)


def make_result(spec: EvalSpec, p: Prepared, roll: RolloutResult) -> dict[str, Any]:
    """The result dict of ``evaluate`` from a finished rollout (see ``evaluate``)."""
    env = p.env
    dt = float(env.config.drone.decision_dt)
    book = bookkeeping(spec.test, roll, dt)
    n_ep = roll.log.alive.shape[1]
    return {
        "label": p.label,
        "agent": p.agent,
        "scene": p.scene,
        "test": spec.test or "in-depth",
        "run_dir": str(p.run.path) if p.run is not None else None,
        "checkpoint": str(p.run.checkpoint) if p.run is not None else None,
        "checkpoint_step": p.run.step if p.run is not None else None,
        "baseline": spec.baseline,
        "episodes": n_ep,
        "max_steps": p.max_steps,
        "decision_seconds": dt,
        "seed": spec.seed,
        "num_layouts": env.scene_info.num_layouts,
        "bank_seed": env.config.bank_seed,
        "deterministic": spec.deterministic,
        "device": str(jax.devices()[0]),
        "timing": {
            "wall_seconds": roll.seconds,
            "first_chunk_seconds": roll.compile_seconds,
            "decisions_in_episodes": int(roll.length.sum()),
            "decisions_stepped": roll.decisions * n_ep,
            "decisions_per_second": roll.rate,
            "finished": time.time(),
        },
        "coverage_timeline": M.coverage_timeline(roll.log.coverage),
        "objects_timeline": np.concatenate([[0.0], roll.log.objects.mean(axis=1)]),
        **book,
        "_rollout": roll,
        "_env": env,
    }
