"""Respawn (docs/respawn.md): a completed object activates one reserve slot, more than
``min_distance`` from it when possible, and disappears ``destroy_after_s`` later (rays pass through
it, the drone flies through it); the sequential darpa-obj mode is untouched.

Completion is driven through the public state: a slot's valid voxels are marked scanned and one
decision is stepped, so the env's own completion rule (every scannable voxel scanned) fires. The
activation rule is checked against a plain NumPy re-statement of it, the removal against the
ground plane (a ray straight down through a removed object must reach z = 0) and the capsule
collision against the occupancy grid.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import octovox_jax as ov
from octovox_jax.env.env import make_config
from octovox_jax.sensors.raycast import cast_rays

T = 400


@pytest.fixture(scope="module")
def env():
    return ov.make("random", scene="island-small", num_layouts=4, max_steps=T, compute_fan=False)


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="module")
def reset(env):
    return jax.jit(env.reset)


def _mark(env, state, slots):
    """The state with every valid voxel of ``slots`` (bool[K]) marked scanned."""
    core = state.pipeline_state
    valid = env.bank.vox_valid[core.layout]
    scanned = core.scanned | (valid & slots[:, None])
    return state.replace(pipeline_state=core.replace(scanned=scanned))


def _hover(env, state):
    """Zero the drone's velocity so that a zero action keeps it away from everything."""
    core = state.pipeline_state
    d = core.drone.replace(qvel=jnp.zeros_like(core.drone.qvel))
    return state.replace(pipeline_state=core.replace(drone=d))


def _expected_pick(xy, reserve, active, done, j, min_d):
    """NumPy statement of the rule: first unused reserve farther than min_d (xy), else first."""
    unused = np.flatnonzero(reserve & ~active & ~done)
    if len(unused) == 0:
        return None
    far = [k for k in unused if np.linalg.norm(xy[k] - xy[j]) > min_d]
    return int(far[0] if far else unused[0])


ZERO = jnp.zeros(4)


def test_respawn_activates_one_reserve_then_removes_the_completed(env, step, reset):
    info = env.scene_info
    k_slots, n_res = info.max_objects, info.reserve_objects
    assert info.mode == "objects" and n_res >= 1 and k_slots == 6 + n_res
    reserve = np.arange(k_slots) >= k_slots - n_res
    picks_far = 0
    down = jnp.array([[0.0, 0.0, -1.0]])
    cast = jax.jit(
        lambda lay, o, act: cast_rays(env.bank, env.accel, lay, o, down, 30.0, act, env.config.ray)
    )
    for seed in range(4):
        state = _hover(env, reset(jax.random.PRNGKey(seed)))
        core = state.pipeline_state
        layout = int(core.layout)
        np.testing.assert_array_equal(np.asarray(core.active), ~reserve)
        xy = np.asarray(env.bank.obj_pos[layout, :, :2])
        j = seed % 6
        before = np.asarray(core.active)
        state = step(_mark(env, state, jnp.arange(k_slots) == j), ZERO)
        core = state.pipeline_state
        active = np.asarray(core.active)
        assert float(state.done) == 0.0 and float(core.sums.collisions) == 0.0
        assert bool(core.done_objects[j]) and float(core.goal_times[j]) == 1.0
        new = np.flatnonzero(active & ~before)
        want = _expected_pick(
            xy, reserve, before, np.zeros(k_slots, bool), j, info.respawn_min_distance
        )
        assert new.tolist() == [want]  # exactly one, the rule's choice
        picks_far += np.linalg.norm(xy[want] - xy[j]) > info.respawn_min_distance
        assert active[j]  # still there until destroy_after_s has passed
        m = state.metrics
        assert (float(m["objects_scanned"]), float(m["objects_present"])) == (1.0, 6.0)
        assert float(m["objects_respawned"]) == 1.0

        # Decision 1 completed it: visible through decision 50, gone from decision 51 (5 s).
        assert env.destroy_steps == round(info.respawn_destroy_s / 0.1) == 50
        for t in range(2, env.destroy_steps + 2):
            state = step(_hover(env, state), ZERO)
            assert bool(state.pipeline_state.active[j]) == (t < 1 + env.destroy_steps), t
        core = state.pipeline_state
        assert float(state.done) == 0.0 and np.asarray(core.active)[want]
        assert float(state.metrics["objects_scanned"]) == 1.0  # still counted once removed

        # A ray straight down through the removed object's centre reaches the ground plane; with
        # the object shown it stops on the object.
        c = env.obj_centre[layout, j]
        z = jnp.where(env.bank.vox_valid[layout, j], env.bank.vox_pos[layout, j, :, 2], 0.0)
        top = float(jnp.max(z))
        origin = jnp.array([c[0], c[1], top + 2.0])
        for shown in (True, False):
            act = core.active.at[j].set(shown)
            hit = cast(core.layout, origin, act)
            if shown:
                assert int(hit.obj[0]) == j and float(hit.dist[0]) < top + 2.0 - 1e-3
            else:
                assert int(hit.obj[0]) == -1 and abs(float(hit.dist[0]) - (top + 2.0)) < 1e-3

        # The drone can fly into where it stood: no collision, no episode end. Shown, the same
        # pose collides (so the check can fail).
        inside = jnp.array([c[0], c[1], env.drone.config.half_height + 0.05])
        for shown in (False, True):
            d = core.drone.replace(
                qpos=core.drone.qpos.at[:3].set(inside), qvel=jnp.zeros_like(core.drone.qvel)
            )
            probe = state.replace(
                pipeline_state=core.replace(drone=d, active=core.active.at[j].set(shown))
            )
            out = step(probe, ZERO)
            assert float(out.pipeline_state.sums.collisions - core.sums.collisions) == float(shown)
            assert float(out.done) == float(shown)
    # Island-small's reserves are spread enough that the rule rarely needs its fallback.
    assert picks_far >= 3


def test_objects_scanned_counts_past_the_six_placed(env, step, reset):
    info = env.scene_info
    k_slots, n_res = info.max_objects, info.reserve_objects
    reserve = np.arange(k_slots) >= k_slots - n_res
    state = _hover(env, reset(jax.random.PRNGKey(7)))
    xy = np.asarray(env.bank.obj_pos[int(state.pipeline_state.layout), :, :2])
    done = np.zeros(k_slots, bool)
    rounds = 0
    while not done.all():
        core = state.pipeline_state
        active = np.asarray(core.active)
        open_ = active & ~done
        assert open_.any()
        # Several completions in one decision: one reserve each, in slot order.
        want = active.copy()
        for j in np.flatnonzero(open_):
            k = _expected_pick(xy, reserve, want, done | open_, j, info.respawn_min_distance)
            if k is not None:
                want[k] = True
        state = step(_hover(env, _mark(env, state, jnp.asarray(open_))), ZERO)
        done |= open_
        rounds += 1
        got = np.asarray(state.pipeline_state.active)
        np.testing.assert_array_equal(got | done, want | done)
        m = state.metrics
        assert float(m["objects_scanned"]) == done.sum()
        assert float(m["objects_present"]) == 6.0
        assert float(m["objects_respawned"]) == (want & reserve).sum()
        assert float(state.done) == float(done.all())
    # Every slot, reserves included, completed: the episode ends as "all objects scanned".
    assert float(state.metrics["objects_scanned"]) == k_slots > 6 and rounds >= 2
    assert float(state.info["truncation"]) == 0.0


def test_respawn_off_and_sequential_unchanged(env):
    off = ov.make(
        "random", scene="island-small", num_layouts=4, max_steps=T, compute_fan=False, respawn=False
    )
    assert off.scene_info.max_objects == 6 and off.scene_info.reserve_objects == 0
    assert not off.respawn_on
    # The respawn-off bank is the respawn bank's first 6 slots (tests/scenes/test_bank.py).
    np.testing.assert_array_equal(off.bank.obj_pos, env.bank.obj_pos[:, :6])

    # darpa-obj: one goal at a time, the next shown when it is scanned, nothing removed; the
    # episode ends when the third is scanned.
    seq = ov.make("random", scene="darpa-obj", num_layouts=2, max_steps=T, compute_fan=False)
    assert seq.scene_info.mode == "sequential" and seq.scene_info.reserve_objects == 0
    assert not seq.respawn_on
    step = jax.jit(seq.step)
    state = _hover(seq, jax.jit(seq.reset)(jax.random.PRNGKey(0)))
    assert np.asarray(state.pipeline_state.active).tolist() == [True, False, False]
    for n in (1, 2, 3):
        state = step(_hover(seq, _mark(seq, state, jnp.arange(3) == n - 1)), ZERO)
        assert np.asarray(state.pipeline_state.active).tolist() == [k <= n for k in range(3)]
        assert float(state.done) == float(n == 3)
        for _ in range(60 if n == 1 else 0):  # nothing is removed in this mode
            state = step(_hover(seq, state), ZERO)
            assert bool(state.pipeline_state.active[0]) and float(state.done) == 0.0
        assert float(state.metrics["objects_scanned"]) == n
        assert float(state.metrics["objects_present"]) == 3.0
    assert float(state.done) == 1.0


def test_respawn_override_is_validated():
    assert make_config("random", "island-small", respawn=4).respawn == 4
    for bad in (-2, 2.5, "yes"):
        with pytest.raises(ValueError, match="respawn must be"):
            make_config("random", "island-small", respawn=bad)
    with pytest.raises(ValueError, match="respawn.on needs mode 'objects'"):
        make_config("random", "darpa-obj", respawn=2)
