"""EnvParams: a sweep over traced env constants is one ``jax.vmap`` over ``params``, compiles once,
and gives per element what a separate env built with those constants gives."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.env.env import OctovoxEnv, make_config
from octovox_jax.env.wrappers import AutoResetWrapper
from octovox_jax.scenes.bank import EMPTY
from octovox_jax.sensors.scanner import ScannerConfig

SCENE = "island-small"
# A blind voxel agent without the grid-sensor fan: the scanner and the reward terms are the code
# under test, and the env is the cheapest to compile that scans.
AGENT = "blind-agent-voxel"
STEPS = 4
SLOW = np.array([0.2, 0.0, 0.0, 0.0], np.float32)  # a slow approach: the min-speed penalty is paid


def _env(bank=None, **overrides) -> OctovoxEnv:
    cfg = make_config(AGENT, SCENE, num_layouts=1, max_steps=50, compute_fan=False, **overrides)
    return OctovoxEnv(cfg, bank=bank)


def _spot(env: OctovoxEnv) -> tuple[np.ndarray, float]:
    """A free pose 1.5 m from the largest object of layout 0, facing its centre (host NumPy)."""
    bank, d = env.bank, env.config.drone
    occ, pitch = np.asarray(bank.occ[0]), env.scene_info.pitch
    vox, valid = np.asarray(bank.vox_pos[0]), np.asarray(bank.vox_valid[0])
    half = np.array([d.radius, d.radius, d.half_height]) + 0.3

    def free(p):
        lo = np.floor((p - half) / pitch).astype(int)
        hi = np.floor((p + half) / pitch).astype(int) + 1
        return (
            np.all(lo >= 0)
            and np.all(hi <= occ.shape)
            and np.all(occ[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] == EMPTY)
        )

    k = int(np.argmax(np.asarray(env.vox_count[0])))
    pts = vox[k][valid[k]]
    c = pts.mean(axis=0)
    z = max(float(c[2]), d.half_height + 0.4)
    r = np.max(np.linalg.norm(pts[:, :2] - c[:2], axis=1)) + d.radius + 1.5
    for phi in np.deg2rad(np.arange(0, 360, 20)):
        pos = np.array([c[0] + r * math.cos(phi), c[1] + r * math.sin(phi), z])
        if free(pos):
            return pos.astype(np.float32), float(phi + math.pi)
    raise AssertionError("no free spot next to an object in layout 0")


def _rollout_fn(env: OctovoxEnv, pos: np.ndarray, yaw: float, traces: list):
    """reset, the drone moved to ``pos`` facing ``yaw``, then STEPS slow decisions of the
    auto-resetting env (the parameters go through the wrapper); per decision (reward,
    reward/voxel, reward/min_speed, voxels_scanned, the vector observation)."""
    env = AutoResetWrapper(env)

    def run(key, params=None):
        traces.append(1)  # runs once per trace
        state = env.reset(key, params)
        core = state.pipeline_state
        drone = core.drone.replace(qpos=jnp.asarray([*pos, yaw], jnp.float32))
        state = state.replace(pipeline_state=core.replace(drone=drone))

        def body(s, _):
            s = env.step(s, jnp.asarray(SLOW), params)
            m = s.metrics
            return s, (
                s.reward,
                m["reward/voxel"],
                m["reward/min_speed"],
                m["voxels_scanned"],
                s.obs["state"],
            )

        return jax.lax.scan(body, state, None, length=STEPS)[1]

    return run


def test_a_sweep_over_reward_and_scanner_constants_is_one_vmap_that_compiles_once():
    base = _env(reward_profile="thesis")
    # Built with other constants: the unity reward profile and a worse scanner.
    other = _env(base.bank, reward_profile="unity", scanner=ScannerConfig(success_prob=0.25))
    assert float(other.default_params.scanner_success_prob) == 0.25
    pos, yaw = _spot(base)
    key = jax.random.PRNGKey(5)

    traces: list = []
    swept = jax.jit(jax.vmap(_rollout_fn(base, pos, yaw, traces), in_axes=(None, 0)))
    stack = lambda *ps: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ps)
    got = swept(key, stack(base.default_params, other.default_params))
    flipped = swept(key, stack(other.default_params, base.default_params))
    assert len(traces) == 1, "the sweep retraced for new parameter values"

    want = [jax.jit(_rollout_fn(e, pos, yaw, []))(key) for e in (base, other)]
    for i, w in enumerate(want):
        for name, a, b, c in zip(
            ("reward", "voxel", "min_speed", "scanned", "obs"), got, flipped, w, strict=True
        ):
            np.testing.assert_array_equal(
                np.asarray(a[i]), np.asarray(c), err_msg=f"element {i} vs its own env: {name}"
            )
            np.testing.assert_array_equal(np.asarray(b[1 - i]), np.asarray(a[i]), err_msg=name)

    # The constants took effect: unity pays the min-speed penalty on every physics step (5x) and
    # a voxel 5x more (0.05 vs 0.01 per voxel); its scanner succeeds less often.
    _, voxel, min_speed, scanned, _ = (np.asarray(x) for x in got)
    assert np.all(min_speed[0] < 0)
    np.testing.assert_allclose(min_speed[1], 5.0 * min_speed[0], rtol=1e-5)
    newly = np.diff(scanned, axis=1, prepend=0.0)  # voxels scanned per decision
    assert newly[0, 0] > 2 * newly[1, 0] > 0, newly[:, 0]
    np.testing.assert_allclose(voxel, newly * np.array([[0.01], [0.05]]), rtol=1e-5)
