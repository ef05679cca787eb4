"""The jitted evaluation rollout against an independent host loop over the real env.

The reference steps the same env one decision at a time from Python, stops each episode at its
first ``done`` by hand and recomputes every logged quantity with NumPy (path length from the
positions, lower-half coverage from the octree leaves with its own volume weights, visited leaves
from the trajectory), so the scan, the freezing of ended episodes and the bookkeeping are all
checked against code that shares none of them.
"""

from __future__ import annotations

import json

import jax
import matplotlib.pyplot as plt
import numpy as np
import pytest

import octovox_jax
from octovox_jax.eval import darpa, report
from octovox_jax.eval import metrics as M
from octovox_jax.eval.baselines import ScriptedController, scripted_policy
from octovox_jax.eval.rollout import RolloutConfig, run_rollout
from octovox_jax.maps.octree import UNKNOWN, VISITED

E = 3
LIMIT = 100  # the env's episode limit (decisions)
STEPS = 150  # the rollout's limit; every episode ends by LIMIT, so it stops after its 3rd chunk
CHUNK = 40  # the 3rd chunk runs 20 decisions past LIMIT: 120 decisions logged
RUN = 120


@pytest.fixture(scope="module")
def env():
    # The random agent's setup without the grid-sensor fan: the cheapest env on the same code path;
    # objects count as scanned at a quarter of their voxels, so the scripted controller completes
    # some within LIMIT decisions.
    return octovox_jax.make(
        "random",
        scene="island-small",
        num_layouts=4,
        max_steps=LIMIT,
        compute_fan=False,
        object_scanned_threshold=0.25,
    )


@pytest.fixture(scope="module")
def rolled(env):
    cfg = RolloutConfig(num_episodes=E, seed=3, chunk=CHUNK)
    return run_rollout(env, scripted_policy(env), cfg, max_steps=STEPS)


def lower_half_weights(leaf_edge, size, shape):
    """Volume of each leaf below z = size_z / 2, from the leaf boxes (NumPy reference)."""
    w = np.zeros(shape)
    for i in range(shape[0]):
        for j in range(shape[1]):
            for k in range(shape[2]):
                lo = np.array([i, j, k]) * leaf_edge
                hi = np.minimum(lo + leaf_edge, [size[0], size[1], size[2] / 2])
                w[i, j, k] = np.prod(np.clip(hi - lo, 0, None))
    return w


@pytest.fixture(scope="module")
def reference(env):
    """Host loop: one jitted batched step per decision, episodes stopped by hand at their end."""
    k_env, _ = jax.random.split(jax.random.PRNGKey(3))  # the rollout's key split (documented)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(k_env, E))
    step = jax.jit(jax.vmap(env.step))
    act = jax.jit(jax.vmap(ScriptedController(env)))
    present = np.asarray(env.bank.obj_class) >= 0
    cfg = env.octree_cfg
    w = lower_half_weights(cfg.leaf, cfg.size, cfg.grid_shape)
    start = np.asarray(state.pipeline_state.drone.pos)
    prev = start
    ended = np.zeros(E, bool)
    out = {k: [] for k in ("alive", "objects", "coverage", "pos", "reward")}
    visited = [set() for _ in range(E)]
    final = [None] * E
    for _ in range(RUN):
        new = step(state, act(state.pipeline_state))
        alive = ~ended
        for e in np.flatnonzero(alive):
            final[e] = jax.tree_util.tree_map(lambda x, e=e: np.asarray(x[e]), new.pipeline_state)
            p = final[e].drone.pos
            if np.all(p >= 0) and np.all(p < np.asarray(cfg.size)):
                visited[e].add(tuple(np.floor(p / cfg.leaf).astype(int)))
        prev = np.where(alive[:, None], np.asarray(new.pipeline_state.drone.pos), prev)
        out["alive"].append(alive)
        out["objects"].append([np.sum(f.done_objects & present[int(f.layout)]) for f in final])
        out["coverage"].append(
            [np.sum(np.where(f.octree.leaf != UNKNOWN, w, 0.0)) / w.sum() for f in final]
        )
        out["pos"].append(prev)
        out["reward"].append(np.where(alive, np.asarray(new.reward), 0.0))
        ended = ended | (np.asarray(new.done) > 0)
        state = new
    ref = {k: np.array(v) for k, v in out.items()}
    ref.update(start=start, visited=visited, final=final)
    return ref


def test_log_matches_the_host_loop(rolled, reference):
    log = rolled.log
    assert rolled.decisions == RUN and log.alive.shape == (RUN, E)
    np.testing.assert_array_equal(log.alive, reference["alive"])
    np.testing.assert_array_equal(log.objects, reference["objects"])
    np.testing.assert_allclose(log.coverage, reference["coverage"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(log.reward, reference["reward"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(log.trace_pos, reference["pos"][:, 0], atol=1e-4)
    path = M.path_length(reference["pos"], start=reference["start"])
    np.testing.assert_allclose(log.path, path, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(rolled.start_pos, reference["start"], atol=1e-6)


def test_coverage_is_monotone_and_final_at_the_right_step(rolled, reference):
    cov = rolled.log.coverage
    assert np.all(np.diff(cov, axis=0) >= 0)
    length = rolled.length
    for e in range(E):
        n = int(length[e])
        # Frozen from the end on: the last alive row holds the final value.
        assert np.all(cov[n - 1 :, e] == cov[n - 1, e])
        final = rolled.metrics["lower_half_coverage_pct"][e] / 100.0
        assert cov[n - 1, e] == pytest.approx(final, abs=1e-6)
    tl = M.coverage_timeline(cov)
    assert tl[0] == 0.0 and np.all(np.diff(tl) >= 0) and tl[-1] == pytest.approx(cov[-1].mean())


def test_goal_bookkeeping_agrees_with_the_env(rolled, reference):
    log = rolled.log
    per = M.obj_goal_episodes(log.objects, log.path, 0.1, num_goals=6, alive=log.alive)
    path = M.path_length(reference["pos"], start=reference["start"])
    reached = 0
    for e in range(E):
        # The env's own record: the decision at which each object slot was completed.
        times = np.sort(rolled.goal_times[e][rolled.goal_times[e] >= 0]).astype(int)
        want = np.full(6, -1)
        want[: len(times)] = times
        np.testing.assert_array_equal(per["goal_step"][e], want)
        # Time and seconds per metre of each interval from the host loop's own path.
        prev_t, prev_p = 0, 0.0
        for i, d in enumerate(times):
            flown = path[d - 1, e] - prev_p
            assert per["time_to_goal"][e, i] == pytest.approx(0.1 * (d - prev_t))
            assert per["path_to_goal"][e, i] == pytest.approx(flown, rel=1e-4, abs=1e-3)
            if flown > 1e-3:
                spm = 0.1 * (d - prev_t) / flown
                assert per["s_per_m_path"][e, i] == pytest.approx(spm, rel=1e-3)
            prev_t, prev_p = d, path[d - 1, e]
        assert np.isnan(per["time_to_goal"][e, len(times) :]).all()
        reached += len(times)
    assert reached > 0  # the check above is not vacuous


def test_metrics_agree_with_a_recomputation(rolled, reference, env):
    m = rolled.metrics
    cfg = env.octree_cfg
    np.testing.assert_array_equal(m["length"], reference["alive"].sum(0))
    np.testing.assert_allclose(m["return"], reference["reward"].sum(0), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(m["objects_scanned"], reference["objects"][-1])
    for e in range(E):
        leaf = reference["final"][e].octree.leaf
        # Visited leaves are exactly the leaves of the logged decision poses.
        assert {tuple(i) for i in np.argwhere(leaf == VISITED)} == reference["visited"][e]
        assert m["leaves_visited"][e] == len(reference["visited"][e])
        assert m["leaves_known"][e] == np.sum(leaf != UNKNOWN)
        assert m["visited_volume_m3"][e] == pytest.approx(
            len(reference["visited"][e]) * cfg.leaf**3
        )
    f1 = M.f1_score(
        m["objects_scanned"],
        m["objects_present"],
        m["visited_volume_m3"],
        float(np.prod(env.scene_info.size)),
    )
    np.testing.assert_allclose(m["f1"], f1, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(
        m["f1_thesis"],
        M.f1_thesis(m["objects_scanned"], m["visited_volume_thesis"]),
        rtol=1e-5,
        atol=1e-7,
    )
    pct = M.leaves_visited_pct_thesis(m["leaves_visited"], env.scene_info.size, cfg.leaf)
    np.testing.assert_allclose(m["leaves_visited_pct_thesis"], pct, rtol=1e-5)


def test_ended_episodes_stay_frozen(rolled):
    # Every episode ended by decision LIMIT; the rows after its end hold its final values.
    log = rolled.log
    assert rolled.decisions == RUN and np.all(rolled.length <= LIMIT)
    for e in range(E):
        n = int(rolled.length[e])
        assert log.alive[:n, e].all() and not log.alive[n:, e].any()
        assert np.all(log.path[n:, e] == log.path[n - 1, e])
        assert np.all(log.objects[n:, e] == log.objects[n - 1, e])
        assert np.all(log.reward[n:, e] == 0.0)
    n0 = int(rolled.length[0])
    assert np.all(log.trace_pos[n0:] == log.trace_pos[n0 - 1])


def test_result_files_and_plots(rolled, env, tmp_path):
    spec = darpa.EvalSpec(test="obj-goal", baseline="scripted", num_episodes=E, seed=3)
    prepared = darpa.Prepared(
        env=env,
        policy=None,
        label="scripted",
        agent="random",
        scene="island-small",
        max_steps=LIMIT,
        run=None,
    )
    result = darpa.make_result(spec, prepared, rolled)
    written = {p.name for p in report.write_result(result, tmp_path)}
    assert {
        "result.json",
        "summary.csv",
        "episodes.csv",
        "table.md",
        "coverage.png",
        "map.png",
    } <= written
    for name in ("coverage.png", "map.png"):
        img = plt.imread(tmp_path / name)
        assert img.ndim == 3 and img.shape[0] > 300 and img.std() > 0.05  # a drawn, non-blank image
    data = json.loads((tmp_path / "result.json").read_text())
    per = M.obj_goal_episodes(rolled.log.objects, rolled.log.path, 0.1, alive=rolled.log.alive)
    want = np.nanmean(np.where(per["goal_step"][:, 0] >= 0, per["time_to_goal"][:, 0], np.nan))
    assert data["summary"]["time_to_goal_1"]["mean"] == pytest.approx(want)
    assert data["episodes"] == E and data["metrics"]["f1"]["n"] == E
    assert len(data["coverage_timeline"]) == RUN + 1


def _gif_frames(path) -> list[np.ndarray]:
    from PIL import Image, ImageSequence

    with Image.open(path) as gif:
        assert gif.format == "GIF"
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]


def _animated(path, n: int) -> None:
    frames = _gif_frames(path)
    assert len(frames) == n > 1
    assert all(f.shape == frames[0].shape and f.std() > 5 for f in frames)  # drawn, not blank
    # The drone moves: consecutive frames differ, and the first from the last.
    assert not np.array_equal(frames[0], frames[-1])
    assert sum(not np.array_equal(a, b) for a, b in zip(frames, frames[1:], strict=False)) >= n // 2


def test_video_3d_view_and_top_down_map_fallback(rolled, env, tmp_path, monkeypatch):
    from octovox_jax.eval import video

    spec = darpa.EvalSpec(test=None, baseline="scripted", num_episodes=E, seed=3)
    prepared = darpa.Prepared(
        env=env,
        policy=None,
        label="scripted",
        agent="random",
        scene="island-small",
        max_steps=LIMIT,
        run=None,
    )
    result = darpa.make_result(spec, prepared, rolled)
    model, ids = video.build_video_model(env, rolled.trace)
    valid = np.asarray(env.bank.vox_valid[int(rolled.trace.layout)])
    assert np.array_equal(ids >= 0, valid) and len(np.unique(ids[valid])) == valid.sum()
    n = 21  # 2 s at 10 frames/s of 0.1 s decisions, both ends included

    # The map alone (Pillow only): every machine draws it.
    msg = video.try_render(result, tmp_path / "map.gif", seconds=2.0, view="map")
    assert msg == f"video: wrote {tmp_path / 'map.gif'} ({n} frames, 2 s, top-down map)"
    _animated(tmp_path / "map.gif", n)

    # The 3-D view where an OpenGL library is installed (EGL or OSMesa), else the map.
    msg = video.try_render(result, tmp_path / "auto.gif", seconds=2.0)
    assert "\n" not in msg and msg.startswith(f"video: wrote {tmp_path / 'auto.gif'} ({n} frames")
    _animated(tmp_path / "auto.gif", n)
    if "3-D view" in msg:
        assert _gif_frames(tmp_path / "auto.gif")[0].shape == (360, 480, 3)

    # No OpenGL at all: the map, and the message says how to get the 3-D view.
    def no_gl(*_):
        raise RuntimeError("no OpenGL library for egl (libEGL), osmesa (libOSMesa)")

    monkeypatch.setattr(video, "gl_context", no_gl)
    msg = video.try_render(result, tmp_path / "fallback.gif", seconds=2.0)
    assert "top-down map: no OpenGL" in msg and "apt-get install -y libegl1" in msg
    _animated(tmp_path / "fallback.gif", n)
    msg = video.try_render(result, tmp_path / "none.gif", seconds=2.0, view="3d")
    assert msg.startswith("video skipped: no OpenGL backend") and "\n" not in msg
    assert not (tmp_path / "none.gif").exists()


def test_the_program_does_not_depend_on_the_policys_parameters(env):
    """Two policies that differ only in the values of the arrays they close over lower to the same
    program text, so one persistent-cache entry serves every checkpoint of an agent."""
    import jax.numpy as jnp

    from octovox_jax.eval.rollout import Evaluator

    def policy_with(seed: int):
        w = jnp.asarray(np.random.default_rng(seed).normal(size=(E, 4)).astype(np.float32))

        def policy(obs, core, key):
            return jnp.tanh(w + 0.1 * jax.random.normal(key, (E, 4)))

        return policy

    cfg = RolloutConfig(num_episodes=E, seed=0, chunk=4)
    texts, actions = [], []
    for seed in (0, 1):
        ev = Evaluator(env, policy_with(seed), cfg, max_steps=8)
        carry = ev._reset(jax.random.PRNGKey(0))
        texts.append(ev._chunk.lower(carry).as_text())
        actions.append(np.asarray(ev._chunk(carry)[0].state.pipeline_state.drone.pos))
    assert texts[0] == texts[1]
    assert not np.array_equal(actions[0], actions[1])  # the parameters still act
