"""The scripted reference controller completes objects on island-large without colliding.

One compiled rollout serves both policies (a traced switch picks the controller or uniform random
actions from the same key), so the test pays for a single compile of the env step. Completion is
recomputed from the returned voxel masks (every valid voxel of the object scanned) and checked
against the env's own ``done_objects``; collisions are the env's episode sums and termination.
The safety filter's clearance is checked against the physics' own capsule test, and its barrier
against a hand-derived bound next to a wall.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import octovox_jax as ov
from octovox_jax.eval.baselines import ScriptedController
from octovox_jax.physics.collision import capsule_hits
from octovox_jax.scenes.bank import BOUNDARY

E = 16  # envs (layouts drawn from a 16-layout bank)
T = 800  # decisions


@pytest.fixture(scope="module")
def env():
    # The random agent without the grid-sensor fan: the scanner and the drone are the same code
    # path as every agent's, at a fraction of the step cost.
    return ov.make("random", scene="island-large", num_layouts=16, max_steps=T, compute_fan=False)


@pytest.fixture(scope="module")
def rollout(env):
    ctrl = jax.vmap(ScriptedController(env))
    step = jax.vmap(env.step)

    def run(key, scripted):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, E))

        def body(s, k):
            rand = jax.random.uniform(k, (E, 4), minval=-1.0, maxval=1.0)
            new = step(s, jnp.where(scripted, ctrl(s.pipeline_state), rand))
            ended = s.done > 0  # an ended episode (collision, limit) stays as it ended
            new = jax.tree_util.tree_map(
                lambda a, b: jnp.where(ended.reshape((-1,) + (1,) * (a.ndim - 1)), b, a), new, s
            )
            return new, None

        final, _ = jax.lax.scan(body, state, jax.random.split(k_act, T))
        return final.pipeline_state

    f = jax.jit(run)
    key = jax.random.PRNGKey(0)
    return {
        name: jax.device_get(f(key, jnp.asarray(name == "scripted")))
        for name in ("scripted", "random")
    }


def _complete(env, core) -> np.ndarray:
    """bool[E, K]: every valid voxel of the slot scanned (NumPy, from the masks alone)."""
    valid = np.asarray(env.bank.vox_valid)[core.layout]  # [E, K, V]
    present = np.asarray(env.bank.obj_class)[core.layout] >= 0
    return present & valid.any(-1) & np.all(core.scanned | ~valid, axis=-1)


def _new_voxels(env, core) -> int:
    pre = np.asarray(env.unreachable)[core.layout]
    return int(np.sum(core.scanned & ~pre))


def test_controller_completes_objects(env, rollout):
    core = rollout["scripted"]
    done = _complete(env, core)
    present = np.asarray(env.bank.obj_class)[core.layout] >= 0
    # The env's completion flag agrees with the masks (threshold 1.0: all voxels).
    np.testing.assert_array_equal(np.asarray(core.done_objects) & present, done)
    # 27 of the 96 objects in 800 decisions (78 in 3000); margin for other platforms' rounding.
    assert done.sum() >= 20, done.sum()
    goal = np.asarray(core.goal_times)[done]
    assert np.all((goal >= 1) & (goal <= T))


def test_controller_never_collides(env, rollout):
    core = rollout["scripted"]
    np.testing.assert_array_equal(np.asarray(core.sums.collisions), 0.0)
    # Every episode ran to the limit or ended with all its objects scanned (not by a contact).
    present = np.asarray(env.bank.obj_class)[core.layout] >= 0
    all_done = np.all(np.asarray(core.done_objects) | ~present, axis=-1)
    assert np.all((np.asarray(core.steps) == T) | all_done), core.steps
    # Random actions do collide within the same horizon, so the check can fail.
    assert np.asarray(rollout["random"].sums.collisions).sum() > 0


def test_controller_scans_far_more_than_random(env, rollout):
    scripted = _new_voxels(env, rollout["scripted"])
    random = _new_voxels(env, rollout["random"])
    assert _complete(env, rollout["random"]).sum() == 0
    assert scripted > 10 * max(random, 1), (scripted, random)


def _at(core, p):
    return core.replace(drone=core.drone.replace(qpos=core.drone.qpos.at[:3].set(p)))


def test_clearance_matches_the_capsule_collision_test(env):
    """Negative clearance to some cell <=> the physics' capsule test touches a solid cell."""
    ctrl = ScriptedController(env)
    core = env.reset(jax.random.PRNGKey(3)).pipeline_state
    d, pitch = env.config.drone, env.scene_info.pitch
    # Poses round the layout's objects, where cells of every kind are near.
    centres = np.asarray(env.obj_centre)[int(core.layout)]
    rng = np.random.default_rng(0)
    k = rng.integers(0, len(centres), 400)
    poses = centres[k] + rng.uniform([-3, -3, -0.5], [3, 3, 2.5], (400, 3))
    poses[:, 2] = np.maximum(poses[:, 2], d.half_height)
    poses = jnp.asarray(poses, jnp.float32)

    def both(p):
        clear, _ = ctrl.clearance(_at(core, p))
        hits = capsule_hits(
            env.bank.occ,
            core.layout,
            p[None],
            pitch=pitch,
            radius=d.radius,
            half_segment=d.half_segment,
            span=0.0,
        )
        return jnp.min(clear), hits.solid[0] | hits.boundary[0]

    clear, touch = jax.device_get(jax.jit(jax.vmap(both))(poses))
    assert touch.sum() >= 10 and (~touch).sum() >= 10  # both cases are exercised
    np.testing.assert_array_equal(clear < 0.0, touch)


def test_barrier_backs_off_from_a_wall(env):
    """Commanded into the boundary ring, the filter reverses to the barrier's bound."""
    ctrl = ScriptedController(env)
    cfg, d = ctrl.config, env.config.drone
    core = env.reset(jax.random.PRNGKey(0)).pipeline_state
    occ = np.asarray(env.bank.occ)[int(core.layout)]
    assert np.all(occ[0] == BOUNDARY)  # the ring's x = 0 face: the cells [0, 1) m
    y, z = 80.0, 10.0  # mid wall, far from objects and obstacles
    assert not np.any(occ[1:6, 76:85, 7:14] >= BOUNDARY)
    gap = 0.1  # capsule-to-wall clearance
    p = jnp.asarray([1.0 + d.radius + gap, y, z], jnp.float32)
    v = jax.device_get(ctrl.safe_velocity(_at(core, p), jnp.asarray([-2.0, 0.5, 0.0])))
    # Towards the wall at most barrier_gain * (gap - margin) m/s, i.e. away from it here; the
    # motion along the wall is left alone.
    np.testing.assert_allclose(v[0], -cfg.barrier_gain * (gap - cfg.margin), atol=1e-5)
    np.testing.assert_allclose(v[1:], [0.5, 0.0], atol=1e-6)
    # Far from everything the command passes unchanged.
    far = jnp.asarray([80.0, 80.0, 15.0], jnp.float32)
    assert not np.any(occ[75:86, 75:86, 11:19] >= BOUNDARY)
    w = jax.device_get(ctrl.safe_velocity(_at(core, far), jnp.asarray([1.0, -2.0, 0.5])))
    np.testing.assert_allclose(w, [1.0, -2.0, 0.5], atol=1e-6)
