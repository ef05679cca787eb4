"""The env's ``voxel_set`` option: counts, pre-scanned voxels and completion use the chosen set.

The expected Unity set is recomputed per asset from the voxelizer's own solid (not the bank's
index grid) and ANDed with the shell env's scannable voxels; completion is exercised through the
env's step on constructed scan masks.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import octovox_jax as ov
from octovox_jax.scenes import voxelize
from octovox_jax.scenes.descriptor import load_scene

SCENE = "island-small"


@pytest.fixture(scope="module")
def envs():
    kw = dict(scene=SCENE, num_layouts=4, compute_fan=False, max_steps=20)
    return {s: ov.make("random", voxel_set=s, **kw) for s in ("shell", "unity")}


def _expected_unity(bank) -> np.ndarray:
    """bool[L, K, V]: valid voxels in the Unity selection of each slot's asset."""
    names = load_scene(SCENE).objects.assets
    table = np.zeros((len(names), bank.vox_valid.shape[-1]), bool)
    for a, name in enumerate(names):
        vox = voxelize.voxelize_asset(name)
        grid = vox.index_grid()
        table[a, grid[voxelize.unity_selection(vox.solid)]] = True
    return table[np.asarray(bank.obj_asset)] & np.asarray(bank.vox_valid)


def test_counts_use_the_chosen_set(envs):
    shell, unity = envs["shell"], envs["unity"]
    bank = shell.bank
    valid = np.asarray(bank.vox_valid)
    present = np.asarray(bank.obj_class) >= 0
    scannable = valid & ~np.asarray(shell.unreachable)
    want = scannable & _expected_unity(bank)
    np.testing.assert_array_equal(np.asarray(unity.unreachable), valid & ~want)
    np.testing.assert_array_equal(np.asarray(unity.vox_count), want.sum(-1))
    np.testing.assert_array_equal(np.asarray(unity.pre_scanned), (valid & ~want).sum(-1))
    np.testing.assert_array_equal(np.asarray(shell.vox_count), scannable.sum(-1))
    # Every object keeps some voxels, and fewer than the shell (tops, bottoms and sides go).
    u, s = np.asarray(unity.vox_count)[present], np.asarray(shell.vox_count)[present]
    assert np.all(u > 0) and np.all(u < s)
    # The reset's mask starts with everything outside the set scanned.
    state = unity.reset(jax.random.PRNGKey(0))
    lay = int(state.pipeline_state.layout)
    np.testing.assert_array_equal(np.asarray(state.pipeline_state.scanned), valid[lay] & ~want[lay])


def test_completion_with_the_unity_set(envs):
    env = envs["unity"]
    bank = env.bank
    state = env.reset(jax.random.PRNGKey(1))
    core = state.pipeline_state
    lay = int(core.layout)
    counted = np.asarray(bank.vox_valid[lay]) & ~np.asarray(env.unreachable[lay])
    # The slot farthest from the drone: the scanner (6 m reach) cannot add voxels to it this step.
    dist = np.linalg.norm(np.asarray(env.obj_centre[lay]) - np.asarray(core.drone.pos), axis=-1)
    present = np.asarray(bank.obj_class[lay]) >= 0
    k = int(np.argmax(np.where(present, dist, -1.0)))
    assert dist[k] > 8.0
    base = np.asarray(core.scanned).copy()
    full = base.copy()
    full[k] |= counted[k]  # every voxel of the Unity set scanned, the rest of the shell not
    short = full.copy()
    short[k, np.flatnonzero(counted[k])[0]] = False  # one voxel of the set missing
    shell_left = np.asarray(envs["shell"].vox_count[lay, k]) - counted[k].sum()
    assert shell_left > 0  # the shell would still ask for these
    states = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), state)
    states = states.replace(
        pipeline_state=states.pipeline_state.replace(scanned=jnp.asarray(np.stack([full, short])))
    )
    out = jax.jit(jax.vmap(env.step))(states, jnp.zeros((2, 4)))
    done = np.asarray(out.pipeline_state.done_objects)[:, k]
    assert done.tolist() == [True, False]
    assert float(np.asarray(out.pipeline_state.goal_times)[0, k]) == 1.0


def test_unknown_voxel_set_is_rejected():
    with pytest.raises(ValueError, match="valid: shell, unity"):
        ov.make("random", scene=SCENE, num_layouts=4, voxel_set="front")
