"""Evaluation bookkeeping on logged per-decision trajectories (host-only NumPy).

Everything here reads the compact per-decision log of ``rollout.run_rollout`` (or a synthetic one in
the tests) and never touches the env, so it can be checked against hand-computed answers.

Conventions:
    * Log row ``t`` (0-based) holds the values *after* decision ``t + 1``; decision 0 is the reset,
      before anything was flown or scanned. A quantity "reached at decision d" was first true in row
      ``d - 1``. Simulated time is ``d * dt`` with ``dt`` = 0.1 s per decision.
    * Path length is the sum of the distances between the drone's positions at consecutive
      decisions (metres), cumulative per episode.
    * A goal or coverage level that was never reached is *missing*: ``-1`` as a decision index,
      ``NaN`` as a time in the per-episode arrays, ``None`` in summaries, never zero.

DARPA obj-goal: goal ``i`` is reached when the completed-object count first reaches ``i``; "time to
goal i" runs from goal ``i - 1`` (the spawn for i = 1). DARPA env-goal: the time to each 10 % level
of lower-half coverage ("TTC"). docs/evaluation.md gives both tests' definitions with the thesis'
tables they reproduce.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from octovox_jax.env.config import F1_THESIS_OBJECTS, F1_THESIS_VOLUME, thesis_leaf_count

COVERAGE_LEVELS = tuple(round(0.1 * i, 1) for i in range(1, 11))  # 10 %, 20 %, ..., 100 %
NUM_GOALS = 3  # darpa-obj shows three objects, one after the other


def path_length(pos: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Cumulative path length of a logged trajectory.

    Args:
        pos: f[T, ..., 3] positions after each decision (metres).
        start: f[..., 3] position at the reset (decision 0); when None the first row is taken as
            the start, so row 0 of the result is 0.

    Returns:
        f64[T, ...] metres flown up to and including each decision.
    """
    pos = np.asarray(pos, np.float64)
    prev = np.concatenate([pos[:1] if start is None else np.asarray(start)[None], pos[:-1]], 0)
    return np.cumsum(np.linalg.norm(pos - prev, axis=-1), axis=0)


def first_reach(
    values: np.ndarray,
    levels: Sequence[float],
    alive: np.ndarray | None = None,
    initial: np.ndarray | float | None = None,
    tol: float = 0.0,
) -> np.ndarray:
    """First decision at which a logged quantity reaches each level.

    Args:
        values: f[T, E] quantity after each decision (row t = decision t + 1).
        levels: M levels; level m is reached where ``value >= levels[m] - tol``.
        alive: bool[T, E] rows that belong to the episode (a row after the episode's end never
            counts); None: every row.
        initial: f[E] (or scalar) value at decision 0; a level already met there gives 0.
        tol: tolerance subtracted from every level.

    Returns:
        i64[E, M] decision index (1..T, or 0 for ``initial``), -1 where never reached.
    """
    values = np.asarray(values, np.float64)
    t_len, n_ep = values.shape
    lv = np.asarray(levels, np.float64)[None, None, :] - tol  # [1, 1, M]
    hit = values[:, :, None] >= lv  # [T, E, M]
    if alive is not None:
        hit &= np.asarray(alive, bool)[:, :, None]
    any_hit = hit.any(axis=0)
    out = np.where(any_hit, hit.argmax(axis=0) + 1, -1).astype(np.int64)  # [E, M]
    if initial is not None:
        init = np.broadcast_to(np.asarray(initial, np.float64), (n_ep,))
        out = np.where(init[:, None] >= lv[0], 0, out)
    return out


def _at(series: np.ndarray, decision: np.ndarray, initial: np.ndarray | float = 0.0) -> np.ndarray:
    """series[T, E] read at decision[E, M] (0 -> ``initial``, -1 -> NaN)."""
    t_len, n_ep = series.shape
    idx = np.clip(decision - 1, 0, t_len - 1)
    vals = np.take_along_axis(np.asarray(series, np.float64).T, idx, axis=1)  # [E, M]
    init = np.broadcast_to(np.asarray(initial, np.float64), (n_ep,))[:, None]
    vals = np.where(decision == 0, init, vals)
    return np.where(decision < 0, np.nan, vals)


def goal_spawn_distance(
    goal_times: np.ndarray, centres: np.ndarray, start: np.ndarray, num_goals: int = NUM_GOALS
) -> np.ndarray:
    """Spawn distance of each goal in the order the goals were completed (Unity's
    ``collectionMeters``: the distance from the spawn pivot, the drone's start, to the goal).

    Args:
        goal_times: f[E, K] decision at which each object slot was completed (< 0: never).
        centres: f[E, K, 3] object centres (metres).
        start: f[E, 3] the drone's start position.
        num_goals: G.

    Returns:
        f64[E, G] metres; NaN for goals that were not completed.
    """
    goal_times = np.asarray(goal_times, np.float64)
    dist = np.linalg.norm(np.asarray(centres, np.float64) - np.asarray(start)[:, None], axis=-1)
    order = np.argsort(np.where(goal_times >= 0, goal_times, np.inf), axis=1, kind="stable")
    n_ep, k = goal_times.shape
    out = np.full((n_ep, num_goals), np.nan)
    for e in range(n_ep):
        done = [j for j in order[e] if goal_times[e, j] >= 0][:num_goals]
        out[e, : len(done)] = dist[e, done]
    return out


def obj_goal_episodes(
    objects_done: np.ndarray,
    path: np.ndarray,
    dt: float,
    num_goals: int = NUM_GOALS,
    alive: np.ndarray | None = None,
    goal_meters: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Per-episode DARPA obj-goal numbers from a per-decision log.

    Args:
        objects_done: [T, E] objects completed after each decision.
        path: f[T, E] cumulative path length (metres) after each decision.
        dt: simulated seconds per decision.
        num_goals: G, goals in the test.
        alive: bool[T, E] rows inside the episode (None: all).
        goal_meters: f[E, G] spawn distance of goal i (``goal_spawn_distance``), the denominator
            of the Unity-style s/m; None: those numbers are missing (NaN).

    Returns:
        Per-episode arrays (NaN = missing):
            ``goal_step`` i64[E, G] decision of goal i (-1: never reached);
            ``time_at_goal`` f[E, G] seconds from the spawn to goal i;
            ``time_to_goal`` f[E, G] seconds from goal i - 1 (the spawn for i = 1) to goal i;
            ``path_to_goal`` f[E, G] metres flown from goal i - 1 to goal i;
            ``goal_meters`` f[E, G] spawn distance of goal i;
            ``s_per_m`` f[E, G] time_to_goal / goal_meters (Unity's collectionMeters);
            ``s_per_m_path`` f[E, G] time_to_goal / path_to_goal;
            ``total_time`` f[E] time at the last goal (NaN unless all G were reached);
            ``avg_time_to_goal`` f[E] mean of the G intervals (NaN unless all were reached);
            ``avg_s_per_m``, ``avg_s_per_m_path`` f[E] mean s/m over the reached intervals (NaN
            if none);
            ``total_s_per_m`` f[E] time at the last reached goal / the reached goals' spawn
            distances; ``total_s_per_m_path`` the same time / path flown to that goal;
            ``goals_reached`` i64[E].
    """
    objects_done = np.asarray(objects_done)
    step = first_reach(objects_done, np.arange(1, num_goals + 1), alive=alive, tol=0.5)
    time_at = np.where(step >= 0, step * dt, np.nan)
    path_at = _at(path, step)
    prev_time = np.concatenate([np.zeros_like(time_at[:, :1]), time_at[:, :-1]], 1)
    prev_path = np.concatenate([np.zeros_like(path_at[:, :1]), path_at[:, :-1]], 1)
    interval = time_at - prev_time
    flown = path_at - prev_path
    s_per_m_path = _safe_ratio(interval, flown)
    n_ep = step.shape[0]
    if goal_meters is None:
        meters = np.full((n_ep, num_goals), np.nan)
    else:
        meters = np.where(step >= 0, np.asarray(goal_meters, np.float64), np.nan)
    s_per_m = _safe_ratio(interval, meters)
    reached = (step >= 0).sum(1)
    all_reached = reached == num_goals
    last = np.clip(reached - 1, 0, num_goals - 1)[:, None]
    t_last = np.take_along_axis(time_at, last, 1)[:, 0]
    p_last = np.take_along_axis(path_at, last, 1)[:, 0]
    total_spm_path = _safe_ratio(t_last, np.where(reached > 0, p_last, np.nan))
    m_sum = np.where(reached > 0, np.sum(np.where(step >= 0, meters, 0.0), axis=1), np.nan)
    total_spm = _safe_ratio(t_last, m_sum)
    return {
        "goal_step": step,
        "time_at_goal": time_at,
        "time_to_goal": interval,
        "path_to_goal": flown,
        "goal_meters": meters,
        "s_per_m": s_per_m,
        "s_per_m_path": s_per_m_path,
        "total_time": np.where(all_reached, time_at[:, -1], np.nan),
        "avg_time_to_goal": np.where(all_reached, interval.mean(axis=1), np.nan),
        "avg_s_per_m": _nanmean_rows(s_per_m),
        "avg_s_per_m_path": _nanmean_rows(s_per_m_path),
        "total_s_per_m": total_spm,
        "total_s_per_m_path": total_spm_path,
        "goals_reached": reached.astype(np.int64),
    }


def env_goal_episodes(
    coverage: np.ndarray,
    dt: float,
    levels: Sequence[float] = COVERAGE_LEVELS,
    alive: np.ndarray | None = None,
    tol: float = 1e-6,
) -> dict[str, np.ndarray]:
    """Per-episode DARPA env-goal numbers: time to each coverage level of the lower half.

    Args:
        coverage: f[T, E] lower-half coverage fraction in [0, 1] after each decision.
        dt: simulated seconds per decision.
        levels: M coverage fractions (default 0.1, 0.2, ..., 1.0).
        alive: bool[T, E] rows inside the episode (None: all).
        tol: a level counts as reached at ``coverage >= level - tol``.

    Returns:
        ``ttc_step`` i64[E, M] (-1: never), ``ttc`` f[E, M] seconds (NaN: never),
        ``final_coverage`` f[E] the last coverage of the episode.
    """
    coverage = np.asarray(coverage, np.float64)
    step = first_reach(coverage, levels, alive=alive, initial=0.0, tol=tol)
    final = coverage[-1] if alive is None else _last_alive(coverage, alive)
    return {
        "ttc_step": step,
        "ttc": np.where(step >= 0, step * dt, np.nan),
        "final_coverage": final,
    }


def _last_alive(series: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """series[T, E] at each episode's last alive row (row 0 when none was alive)."""
    alive = np.asarray(alive, bool)
    t_len = alive.shape[0]
    last = np.where(alive.any(0), t_len - 1 - alive[::-1].argmax(0), 0)
    return np.asarray(series)[last, np.arange(series.shape[1])]


def _safe_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den where den > 0, NaN elsewhere (a zero-length interval has no s/m)."""
    ok = np.asarray(den) > 0
    return np.where(ok, np.asarray(num) / np.where(ok, den, 1.0), np.nan)


def _nanmean_rows(x: np.ndarray) -> np.ndarray:
    n = np.sum(~np.isnan(x), axis=1)
    s = np.nansum(x, axis=1)
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def coverage_timeline(coverage: np.ndarray) -> np.ndarray:
    """Mean coverage over episodes per decision, with decision 0 (the reset, 0 coverage) first.

    Args:
        coverage: f[T, E] per-episode coverage (frozen after an episode ends).

    Returns:
        f64[T + 1] mean coverage at decisions 0..T (monotone when each episode's is).
    """
    c = np.asarray(coverage, np.float64)
    return np.concatenate([[0.0], c.mean(axis=1)])


# ---------------------------------------------------------------------------------- summaries


def summarize(values: np.ndarray) -> dict[str, float | int | None]:
    """Mean and spread of per-episode values, ignoring missing (NaN) ones.

    Args:
        values: f[E] one number per episode, NaN where missing.

    Returns:
        ``{"mean", "std", "min", "max", "n", "of"}``: ``n`` episodes had a value out of ``of``;
        the statistics are None when ``n`` is 0 (missing, not zero). ``std`` is the population
        standard deviation over the ``n`` values.
    """
    v = np.asarray(values, np.float64).reshape(-1)
    ok = v[~np.isnan(v)]
    if ok.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0, "of": int(v.size)}
    return {
        "mean": float(ok.mean()),
        "std": float(ok.std()),
        "min": float(ok.min()),
        "max": float(ok.max()),
        "n": int(ok.size),
        "of": int(v.size),
    }


def obj_goal_summary(per_episode: Mapping[str, np.ndarray]) -> dict[str, dict]:
    """Summaries (``summarize``) of every obj-goal number, one key per goal for the [E, G] ones.

    Keys: ``time_to_goal_{i}``, ``time_at_goal_{i}``, ``path_to_goal_{i}``, ``goal_meters_{i}``,
    ``s_per_m_{i}``, ``s_per_m_path_{i}`` (i = 1..G), ``total_time``, ``avg_time_to_goal``,
    ``avg_s_per_m``, ``avg_s_per_m_path``, ``total_s_per_m``, ``total_s_per_m_path``,
    ``goals_reached`` and ``reached_goal_{i}`` (the fraction of episodes that reached goal i).
    """
    out: dict[str, dict] = {}
    g = per_episode["goal_step"].shape[1]
    per_goal = (
        "time_to_goal",
        "time_at_goal",
        "path_to_goal",
        "goal_meters",
        "s_per_m",
        "s_per_m_path",
    )
    for name in per_goal:
        for i in range(g):
            out[f"{name}_{i + 1}"] = summarize(per_episode[name][:, i])
    for name in (
        "total_time",
        "avg_time_to_goal",
        "avg_s_per_m",
        "avg_s_per_m_path",
        "total_s_per_m",
        "total_s_per_m_path",
    ):
        out[name] = summarize(per_episode[name])
    out["goals_reached"] = summarize(per_episode["goals_reached"].astype(np.float64))
    for i in range(g):
        out[f"reached_goal_{i + 1}"] = summarize((per_episode["goal_step"][:, i] >= 0) * 1.0)
    return out


def env_goal_summary(
    per_episode: Mapping[str, np.ndarray], levels: Sequence[float] = COVERAGE_LEVELS
) -> dict[str, dict]:
    """Summaries of the env-goal numbers: ``ttc_{pct}`` per level, ``final_coverage_pct`` and
    ``reached_{pct}`` (the fraction of episodes that reached the level)."""
    out: dict[str, dict] = {}
    for m, lv in enumerate(levels):
        pct = int(round(100 * lv))
        out[f"ttc_{pct}"] = summarize(per_episode["ttc"][:, m])
    out["final_coverage_pct"] = summarize(100.0 * per_episode["final_coverage"])
    for m, lv in enumerate(levels):
        pct = int(round(100 * lv))
        out[f"reached_{pct}"] = summarize((per_episode["ttc_step"][:, m] >= 0) * 1.0)
    return out


def metrics_summary(per_episode: Mapping[str, np.ndarray]) -> dict[str, dict]:
    """``summarize`` of every in-depth metric (f[E] each, from ``env.episode_metrics``)."""
    return {k: summarize(v) for k, v in per_episode.items()}


def f1_score(objects_scanned, objects_present, visited_volume, explorable_volume) -> np.ndarray:
    """The thesis' F1: harmonic mean of objects scanned / present and visited / explorable volume.

    An independent host recomputation of the env's ``f1`` metric (0 where both parts are 0, and
    the object part is 0 in a scene without objects).

    Args:
        objects_scanned, objects_present: f[E] object counts.
        visited_volume: f[E] visited volume in m^3 (visited leaves x leaf^3).
        explorable_volume: the scene volume in m^3.
    """
    scanned = np.asarray(objects_scanned, np.float64)
    present = np.asarray(objects_present, np.float64)
    # Capped at 1: with respawning objects more than were placed can be completed.
    obj = np.where(present > 0, np.minimum(scanned / np.maximum(present, 1.0), 1.0), 0.0)
    vol = np.asarray(visited_volume, np.float64) / float(explorable_volume)
    s = obj + vol
    return np.where(s > 0, 2.0 * obj * vol / np.where(s > 0, s, 1.0), 0.0)


def f1_thesis(objects_scanned, visited_volume_thesis) -> np.ndarray:
    """The F1 of the thesis' tables, ``2 / (3.6 / objects + 724 / visited_volume_thesis)``.

    A fit that reproduces the F1 values of the thesis' Table 4.5 within +-0.01 over its rows (0.012
    at worst against the printed two-decimal values of its 11 rows), not a formula the thesis
    states (docs/rewards.md); 0 where either part is 0. A host recomputation
    of the env's ``f1_thesis`` metric.

    Args:
        objects_scanned: f[E] objects completed per episode.
        visited_volume_thesis: f[E] the thesis' "Visited Volume (m^3)" (visited leaves x leaf
            edge).
    """
    o = np.asarray(objects_scanned, np.float64)
    v = np.asarray(visited_volume_thesis, np.float64)
    ok = (o > 0) & (v > 0)
    inv = F1_THESIS_OBJECTS / np.where(ok, o, 1.0) + F1_THESIS_VOLUME / np.where(ok, v, 1.0)
    return np.where(ok, 2.0 / inv, 0.0)


def leaves_visited_pct_thesis(leaves_visited, size, leaf: float) -> np.ndarray:
    """Leaves visited as a percentage of the thesis environment's leaf count (Tables 4.3, 4.4).

    Args:
        leaves_visited: f[E] visited leaves per episode.
        size: the scene's (x, y, z) size in metres (picks the small or the large environment).
        leaf: leaf edge in metres.
    """
    count = thesis_leaf_count(tuple(float(x) for x in size), float(leaf))
    return 100.0 * np.asarray(leaves_visited, np.float64) / count


# The running counts the thesis' Unity agents logged (``env.episode_metrics``' ``*_logged``).
LOGGED_KEYS = (
    "objects_scanned_logged",
    "voxels_scanned_logged",
    "leaves_visited_logged",
    "visited_volume_logged",
)


def pooled_logged(per_episode: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The ``*_logged`` metrics of several episodes pooled as ML-Agents' StatsRecorder averages
    them: the mean of every sample of every episode (each episode's mean weighted by its
    ``logged_samples``), and ``f1_thesis_logged``, the thesis' F1 of the pooled objects and
    volume (the thesis computed its F1 from its tables' averages).

    Args:
        per_episode: f[E] per metric; needs ``logged_samples`` and the ``LOGGED_KEYS``.
    """
    n = np.asarray(per_episode["logged_samples"], np.float64)
    if n.sum() <= 0:
        raise ValueError("pooled_logged needs at least one logged sample")
    out = {
        k: float(np.sum(np.asarray(per_episode[k], np.float64) * n) / n.sum()) for k in LOGGED_KEYS
    }
    out["f1_thesis_logged"] = float(
        f1_thesis(out["objects_scanned_logged"], out["visited_volume_logged"])
    )
    return out
