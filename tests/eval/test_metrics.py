"""DARPA bookkeeping on synthetic per-decision logs whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octovox_jax.eval import metrics as M

DT = 0.1


def straight_flight(goals_xy, speed, dt=DT, linger=(0, 0, 0), tail=20):
    """A drone flying straight from the origin to each goal in turn at ``speed`` m/s.

    Each goal counts as reached (objects_done += 1) ``linger[i]`` decisions after arrival (scanning
    time, hovering in place). Returns (pos[T, 3], objects[T]) with row t = after decision t + 1,
    and the decision at which each goal was reached.
    """
    pos, objects, reached_at = [], [], []
    here = np.zeros(3)
    done = 0
    step = speed * dt
    for g, wait in zip(goals_xy, linger, strict=True):
        g = np.array([g[0], g[1], 0.0])
        d = np.linalg.norm(g - here)
        n = int(round(d / step))
        assert abs(n * step - d) < 1e-9, "choose goals a whole number of steps away"
        for i in range(1, n + 1):
            pos.append(here + (g - here) * i / n)
            objects.append(done)
        here = g
        for _ in range(wait):
            pos.append(here.copy())
            objects.append(done)
        done += 1
        objects[-1] = done  # the goal completes with the last decision at it
        reached_at.append(len(pos))
    for _ in range(tail):
        pos.append(here.copy())
        objects.append(done)
    return np.array(pos), np.array(objects), reached_at


def test_straight_flight_times_and_seconds_per_metre():
    # 30 m, then 40 m, then 50 m at 2 m/s (0.2 m per decision): 150, 200, 250 decisions.
    goals = [(30.0, 0.0), (30.0, 40.0), (0.0, 0.0)]
    pos, objs, reached_at = straight_flight(goals, speed=2.0)
    assert reached_at == [150, 350, 600]
    path = M.path_length(pos, start=np.zeros(3))
    # Unity's collectionMeters: each goal's distance from the start (the origin): 30, 50, 0 m.
    meters = np.array([[30.0, 50.0, 0.0]])
    per = M.obj_goal_episodes(objs[:, None], path[:, None], DT, goal_meters=meters)
    np.testing.assert_array_equal(per["goal_step"][0], [150, 350, 600])
    np.testing.assert_allclose(per["time_to_goal"][0], [15.0, 20.0, 25.0])
    np.testing.assert_allclose(per["time_at_goal"][0], [15.0, 35.0, 60.0])
    np.testing.assert_allclose(per["path_to_goal"][0], [30.0, 40.0, 50.0], atol=1e-9)
    np.testing.assert_allclose(per["s_per_m_path"][0], [0.5, 0.5, 0.5])
    assert per["total_time"][0] == pytest.approx(60.0)
    assert per["avg_time_to_goal"][0] == pytest.approx(20.0)  # Table 4.7: mean of intervals
    assert per["avg_s_per_m_path"][0] == pytest.approx(0.5)
    assert per["total_s_per_m_path"][0] == pytest.approx(0.5)
    assert per["goals_reached"][0] == 3
    # Over the spawn distance: 15 / 30, 20 / 50, and none for the goal at the start (0 m).
    np.testing.assert_allclose(per["s_per_m"][0, :2], [0.5, 0.4])
    assert np.isnan(per["s_per_m"][0, 2])
    assert per["avg_s_per_m"][0] == pytest.approx(0.45)
    assert per["total_s_per_m"][0] == pytest.approx(60.0 / 80.0)
    # Without spawn distances the Unity-style numbers are missing, never the path's.
    bare = M.obj_goal_episodes(objs[:, None], path[:, None], DT)
    assert np.isnan(bare["s_per_m"]).all() and np.isnan(bare["avg_s_per_m"][0])
    assert M.obj_goal_summary(bare)["avg_s_per_m"]["mean"] is None


def test_goal_spawn_distance_follows_the_completion_order():
    start = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]])
    centres = np.array(
        [
            [[4.0, 6.0, 0.0], [1.0, 2.0, 10.0], [1.0, 2.0, 0.5], [0.0, 0.0, 0.0]],
            [[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [6.0, 8.0, 0.0], [9.0, 9.0, 9.0]],
        ]
    )
    # Episode 0 completed slot 2 first (decision 5), then slot 0 (decision 9); slot 1 never.
    # Episode 1 completed slots 3, 1 and 2 (decisions 1, 7, 7: a tie keeps the slot order).
    times = np.array([[9.0, -1.0, 5.0, -1.0], [-1.0, 7.0, 7.0, 1.0]])
    got = M.goal_spawn_distance(times, centres, start, num_goals=3)
    np.testing.assert_allclose(got[0, :2], [0.5, 5.0])
    assert np.isnan(got[0, 2])
    np.testing.assert_allclose(got[1], [math.sqrt(3 * 81.0), 1.0, 10.0])


def test_scanning_time_counts_in_the_interval_but_not_in_the_path():
    # 10 m at 5 m/s = 20 decisions, then 30 decisions hovering while scanning.
    pos, objs, reached_at = straight_flight(
        [(10.0, 0.0), (10.0, 5.0), (10.0, 10.0)], 5.0, linger=(30, 0, 10)
    )
    assert reached_at == [50, 60, 80]
    path = M.path_length(pos, start=np.zeros(3))
    per = M.obj_goal_episodes(objs[:, None], path[:, None], DT)
    np.testing.assert_allclose(per["time_to_goal"][0], [5.0, 1.0, 2.0])
    np.testing.assert_allclose(per["s_per_m_path"][0], [0.5, 0.2, 0.4])
    assert per["avg_s_per_m_path"][0] == pytest.approx((0.5 + 0.2 + 0.4) / 3)
    assert per["total_s_per_m_path"][0] == pytest.approx(8.0 / 20.0)


def test_goal_never_reached_is_missing_not_zero():
    # Episode 0 reaches all three goals, episode 1 only the first, episode 2 none.
    t_len = 100
    objs = np.zeros((t_len, 3), int)
    objs[9:, 0] = 1
    objs[29:, 0] = 2
    objs[59:, 0] = 3
    objs[19:, 1] = 1
    path = np.cumsum(np.full((t_len, 3), 0.5), axis=0)  # 0.5 m per decision (5 m/s)
    per = M.obj_goal_episodes(objs, path, DT)
    np.testing.assert_array_equal(per["goal_step"], [[10, 30, 60], [20, -1, -1], [-1, -1, -1]])
    assert np.isnan(per["time_to_goal"][1, 1]) and np.isnan(per["time_to_goal"][2]).all()
    assert np.isnan(per["total_time"][1:]).all() and np.isnan(per["avg_time_to_goal"][1:]).all()
    np.testing.assert_allclose(per["s_per_m_path"][:2, 0], [0.2, 0.2])
    assert np.isnan(per["avg_s_per_m_path"][2])
    summary = M.obj_goal_summary(per)
    # Goal 1: the mean over the two episodes that reached it; goal 3: only episode 0.
    assert summary["time_to_goal_1"]["mean"] == pytest.approx(1.5)
    assert summary["time_to_goal_1"]["n"] == 2 and summary["time_to_goal_1"]["of"] == 3
    assert summary["time_to_goal_3"]["mean"] == pytest.approx(3.0)
    assert summary["total_time"]["mean"] == pytest.approx(6.0)
    assert summary["reached_goal_2"]["mean"] == pytest.approx(1 / 3)
    # Nobody reached a fourth goal: missing (None), not zero.
    per4 = M.obj_goal_episodes(objs, path, DT, num_goals=4)
    s4 = M.obj_goal_summary(per4)
    assert s4["time_to_goal_4"] == {
        "mean": None,
        "std": None,
        "min": None,
        "max": None,
        "n": 0,
        "of": 3,
    }
    assert s4["avg_time_to_goal"]["mean"] is None


def test_rows_after_the_end_do_not_count():
    # The episode ended at decision 5; a later row (not alive) must not reach a goal.
    objs = np.array([[0], [0], [0], [0], [0], [1], [1]])
    alive = np.array([[1], [1], [1], [1], [1], [0], [0]], bool)
    per = M.obj_goal_episodes(objs, np.arange(7.0)[:, None], DT, num_goals=1, alive=alive)
    assert per["goal_step"][0, 0] == -1
    per = M.obj_goal_episodes(objs, np.arange(7.0)[:, None], DT, num_goals=1)
    assert per["goal_step"][0, 0] == 6


def test_two_goals_in_one_decision():
    objs = np.array([[0], [2], [3]])
    path = np.array([[1.0], [2.0], [3.0]])
    per = M.obj_goal_episodes(objs, path, DT)
    np.testing.assert_array_equal(per["goal_step"][0], [2, 2, 3])
    np.testing.assert_allclose(per["time_to_goal"][0], [0.2, 0.0, 0.1])
    assert np.isnan(per["s_per_m_path"][0, 1])  # zero time over zero metres has no s/m


def test_env_goal_time_to_coverage():
    # Coverage grows by 1 % per decision up to 55 % and stays there: 10 % at decision 10, ...
    t_len = 200
    cov = np.minimum(np.arange(1, t_len + 1) * 0.01, 0.55)[:, None]
    per = M.env_goal_episodes(cov, DT)
    np.testing.assert_array_equal(per["ttc_step"][0], [10, 20, 30, 40, 50, -1, -1, -1, -1, -1])
    np.testing.assert_allclose(per["ttc"][0, :5], [1.0, 2.0, 3.0, 4.0, 5.0])
    assert np.isnan(per["ttc"][0, 5:]).all()
    assert per["final_coverage"][0] == pytest.approx(0.55)
    summary = M.env_goal_summary(per)
    assert summary["ttc_50"]["mean"] == pytest.approx(5.0)
    assert summary["ttc_60"]["mean"] is None and summary["ttc_100"]["n"] == 0
    assert summary["final_coverage_pct"]["mean"] == pytest.approx(55.0)


def test_full_coverage_within_float_tolerance():
    # A float sum of the leaf volumes can land one ulp under 1.0: it still counts as 100 %.
    cov = np.array([[0.5], [0.9], [np.float32(1.0) - np.finfo(np.float32).eps]], np.float32)
    per = M.env_goal_episodes(cov, DT)
    assert per["ttc_step"][0, -1] == 3
    per = M.env_goal_episodes(cov, DT, tol=0.0)
    assert per["ttc_step"][0, -1] == -1


def test_first_reach_initial_and_levels():
    vals = np.array([[0.0, 0.3], [0.2, 0.3], [0.4, 0.9]])
    out = M.first_reach(vals, [0.1, 0.3, 1.0], initial=np.array([0.0, 0.3]))
    # Episode 1 starts at 0.3: both lower levels are met at the reset (decision 0).
    np.testing.assert_array_equal(out, [[2, 3, -1], [0, 0, -1]])


def test_coverage_timeline_is_monotone_and_starts_at_zero():
    rng = np.random.default_rng(0)
    cov = np.cumsum(rng.uniform(0, 0.01, (300, 4)), axis=0)
    tl = M.coverage_timeline(cov)
    assert tl[0] == 0.0 and len(tl) == 301
    assert np.all(np.diff(tl) >= 0)
    assert tl[-1] == pytest.approx(cov[-1].mean())


def test_path_length_by_hand():
    pos = np.array([[3.0, 4.0, 0.0], [3.0, 4.0, 2.0], [0.0, 0.0, 2.0]])
    np.testing.assert_allclose(M.path_length(pos, start=np.zeros(3)), [5.0, 7.0, 12.0])
    np.testing.assert_allclose(M.path_length(pos), [0.0, 2.0, 7.0])


def test_summarize_ignores_missing():
    s = M.summarize(np.array([1.0, np.nan, 3.0]))
    assert s == {"mean": 2.0, "std": 1.0, "min": 1.0, "max": 3.0, "n": 2, "of": 3}


def test_f1_by_hand():
    # 2 of 6 objects and 1000 of 4000 m^3: harmonic mean of 1/3 and 1/4 = 2/7.
    f1 = M.f1_score([2.0, 0.0, 3.0], [6.0, 6.0, 0.0], [1000.0, 0.0, 400.0], 4000.0)
    np.testing.assert_allclose(f1, [2 / 7, 0.0, 0.0])
    assert math.isclose(f1[0], 2 * (1 / 3) * (1 / 4) / (1 / 3 + 1 / 4))


# ---- thesis-comparable in-depth metrics ----------------------------------------------------------

# The thesis' Table 4.5 (mixed-focus agents): objects scanned, F1, visited volume (m^3).
TABLE_4_5 = (
    ("explorer-entropy-4", 0.54, 0.21, 310),
    ("explorer-entropy-4-nolinger-noTrainEntropy", 0.17, 0.08, 281),
    ("explorer-entropy-4-noTrainEntropy", 0.00, 0.00, 358),
    ("explorer-entropy-8", 1.96, 0.30, 151),
    ("explorer-entropy-8-nolinger", 1.77, 0.24, 117),
    ("explorer-entropy-8-nolinger-noTrainEntropy", 1.83, 0.25, 120),
    ("explorer-entropy-8-noTrainEntropy", 1.65, 0.27, 139),
    ("explorer-entropy-16", 0.22, 0.05, 31),
    ("explorer-entropy-16-nolinger", 0.78, 0.14, 74),
    ("explorer-entropy-16-nolinger-noTrainEntropy", 1.18, 0.16, 79),
    ("explorer-entropy-16-noTrainEntropy", 0.23, 0.05, 32),
)


def test_f1_thesis_reproduces_table_4_5():
    objs = np.array([r[1] for r in TABLE_4_5])
    vol = np.array([r[3] for r in TABLE_4_5], float)
    f1 = M.f1_thesis(objs, vol)
    # Rounded to two decimals as the table prints it (half a unit of the last digit of slack).
    np.testing.assert_allclose(f1, [r[2] for r in TABLE_4_5], atol=0.01 + 0.005)
    # Hand value for explorer-entropy-8: 2 / (3.6 / 1.96 + 724 / 151).
    assert f1[3] == pytest.approx(2.0 / (3.6 / 1.96 + 724.0 / 151.0))
    assert f1[3] == pytest.approx(0.3016, abs=1e-4)
    # Zero when either part is zero (no division by zero).
    np.testing.assert_array_equal(M.f1_thesis([0.0, 1.0, 0.0], [100.0, 0.0, 0.0]), [0, 0, 0])


# The thesis' Tables 4.3 / 4.4 (large environment): leaf edge, leaves visited, leaves visited %.
TABLE_4_3 = (
    ("octree-4", 4, 87.16, 2.18),
    ("octree-8", 8, 22.90, 4.58),
    ("octree-16", 16, 1.69, 2.71),
    ("octree-16-constrained", 16, 12.70, 20.32),
    ("pathak-8", 8, 30.48, 6.10),
    ("pathak-4", 4, 79.74, 1.99),
)


def test_leaves_visited_pct_reproduces_tables_4_3_and_4_4():
    for name, leaf, visited, pct in TABLE_4_3:
        got = M.leaves_visited_pct_thesis(visited, (160.0, 160.0, 20.0), leaf)
        assert got == pytest.approx(pct, abs=0.01), name
    # The small environment: 8 / 4 / 2 leaves on each horizontal axis, 4 / 2 / 1 vertically.
    for leaf, count in ((4, 256), (8, 32), (16, 4)):
        assert M.leaves_visited_pct_thesis(count / 2, (32.0, 32.0, 16.0), leaf) == 50.0
    with pytest.raises(ValueError, match="leaf"):
        M.leaves_visited_pct_thesis(1.0, (32.0, 32.0, 16.0), 0.0)


def test_own_f1_caps_the_object_fraction_at_one():
    # 8 objects completed of 6 placed (respawns): the object part is 1, not 4/3.
    got = M.f1_score([8.0, 3.0], [6.0, 6.0], [500.0, 500.0], 1000.0)
    np.testing.assert_allclose(got, [2 * 1.0 * 0.5 / 1.5, 2 * 0.5 * 0.5 / 1.0])
