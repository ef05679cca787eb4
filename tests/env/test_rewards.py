"""Every reward term of eq. 3.6 on a situation built in the real env.

The drone is placed (its qpos/qvel replaced in a reset state) next to a wall, in front of an object,
high above the ground, ... and stepped through the real ``env.step``; each term is compared with a
value derived by hand from ``reward_params`` and from the env's own arrays before and
after the step (octree leaves, scanned-voxel masks, the linger counter, the detector's buffer).

Two agents cover the terms and both kinds of wall: ``explorer-entropy-8`` (R_VOX at 100 %, R_OCT
with 8 m leaves, R_LIN scaled by S_LIN(e), walls end the episode) and ``voxel++050-constrained``
(R_VOX at 50 %, R_LIN unscaled, the min-speed penalty off while voxels are in view, walls do not end
the episode). The reward constants are an argument of the compiled step, so the thesis and unity
profiles run through the same compiled function (one compile per agent). The unity profile pays the
forward bonus, the min-speed penalty, R_OCT and R_LIN on each of the 5 physics steps of a decision
(``*_repeat`` = 5) and everything else once.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.env import observations as obs_lib
from octovox_jax.env.config import REWARD_TERMS, reward_params
from octovox_jax.env.env import OctovoxEnv, make_config
from octovox_jax.env.rewards import RewardInputs, shortest_path
from octovox_jax.maps.linger import linger_init
from octovox_jax.scenes.bank import EMPTY, OBJECT0

SCENE = "island-small"
EXPLORER = "explorer-entropy-8"
VOXEL = "voxel++050-constrained"
THESIS, UNITY = reward_params("thesis"), reward_params("unity")
REPEAT = 5.0  # Unity's DecisionPeriod: physics steps per decision
PER_STEP = ("forward", "min_speed", "octree", "linger")
HOVER = np.zeros(4, np.float32)
FORWARD = np.array([1.0, 0.0, 0.0, 0.0], np.float32)


class Sim:
    """One agent's env with its reset and a step compiled once, the reward constants traced."""

    def __init__(self, agent: str, bank=None):
        self.env = OctovoxEnv(make_config(agent, SCENE, num_layouts=1), bank=bank)
        self.agent = self.env.config.agent
        self.reset = jax.jit(self.env.reset)

        def step(rp, state, action):  # the same env with other reward constants (a pytree)
            return self.env.step(state, action, self.env.default_params.replace(reward=rp))

        self._step = jax.jit(step)

    def step(self, state, action, rp=THESIS):
        out = self._step(rp, state, jnp.asarray(action, jnp.float32))
        check_sum(self, out)
        return out


@functools.cache
def sim(agent: str) -> Sim:
    first = None if agent == EXPLORER else sim(EXPLORER).env.bank
    return Sim(agent, bank=first)


def check_sum(s: Sim, state) -> None:
    """state.reward is the sum of the agent's active terms; every other term reports zero."""
    terms = {t: float(state.metrics[f"reward/{t}"]) for t in REWARD_TERMS}
    on = set(s.agent.reward_terms())
    for t in REWARD_TERMS:
        if t not in on:
            assert terms[t] == 0.0, t
    assert float(state.reward) == pytest.approx(sum(terms[t] for t in on), abs=1e-6)


def term(state, name: str) -> float:
    return float(state.metrics[f"reward/{name}"])


def place(s: Sim, state, pos, yaw: float, vel=(0.0, 0.0, 0.0)):
    """The state with the drone at ``pos`` (capsule centre), heading ``yaw``, moving at ``vel``
    (world m/s), its linger counter restarted in the leaf it is now in."""
    core = state.pipeline_state
    pos = jnp.asarray(pos, jnp.float32)
    drone = core.drone.replace(
        qpos=jnp.concatenate([pos, jnp.asarray([yaw], jnp.float32)]),
        qvel=jnp.concatenate([jnp.asarray(vel, jnp.float32), jnp.zeros(1)]),
        qacc_warmstart=jnp.zeros(4),
    )
    core = core.replace(drone=drone, linger=linger_init(pos, s.env.linger_cfg))
    return state.replace(pipeline_state=core)


def with_linger_count(state, count: int):
    core = state.pipeline_state
    linger = core.linger.replace(count=jnp.asarray(count, jnp.int32))
    return state.replace(pipeline_state=core.replace(linger=linger))


def class_density(state) -> float:
    """e of the detector's buffer, from its raw counts: mean over the N buffered decisions of the
    number of distinct classes reported."""
    counts = np.asarray(state.pipeline_state.buffer.counts)  # [N, C]
    return float(np.mean((counts > 0).sum(axis=1)))


# ---- host-side geometry of layout 0 --------------------------------------------------------------


def _occ(s: Sim) -> np.ndarray:
    return np.asarray(s.env.bank.occ[0])


def _capsule_free(s: Sim, pos, margin: float = 0.3) -> bool:
    """No occupied cell within the capsule's bounding box grown by ``margin``."""
    d = s.env.config.drone
    pitch = s.env.scene_info.pitch
    half = np.array([d.radius, d.radius, 0.5 * d.height]) + margin
    lo = np.floor((np.asarray(pos) - half) / pitch).astype(int)
    hi = np.floor((np.asarray(pos) + half) / pitch).astype(int) + 1
    occ = _occ(s)
    if np.any(lo < 0) or np.any(hi > occ.shape):
        return False
    return bool(np.all(occ[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] == EMPTY))


def _segment_clear(s: Sim, a, b, slot: int) -> bool:
    """The segment a -> b crosses no occupied cell other than those of object ``slot``."""
    occ, pitch = _occ(s), s.env.scene_info.pitch
    for f in np.linspace(0.0, 1.0, 200):
        c = np.floor((np.asarray(a) + f * (np.asarray(b) - np.asarray(a))) / pitch).astype(int)
        m = occ[tuple(c)]
        if m not in (EMPTY, OBJECT0 + slot):
            return False
    return True


def object_spot(s: Sim, gap: float):
    """A free pose ``gap`` metres (horizontally) from the voxels of an object, facing its centre.

    Returns:
        (slot, position f32[3], yaw, distance in metres from the drone axis to the centre).
    """
    bank = s.env.bank
    classes = np.asarray(bank.obj_class[0])
    counts = np.asarray(s.env.vox_count[0])
    vox, valid = np.asarray(bank.vox_pos[0]), np.asarray(bank.vox_valid[0])
    for k in np.argsort(-counts):
        if classes[k] < 0:
            continue
        pts = vox[k][valid[k]]
        c = pts.mean(axis=0)  # from the bank's voxels (not env.obj_centre: the oracle's target)
        reach = np.max(np.linalg.norm(pts[:, :2] - c[:2], axis=1))
        z = max(float(c[2]), s.env.config.drone.half_height + 0.4)
        for phi in np.deg2rad(np.arange(0, 360, 20)):
            u = np.array([math.cos(phi), math.sin(phi), 0.0])
            r = reach + s.env.config.drone.radius + gap
            pos = np.array([c[0], c[1], z]) + r * u
            if _capsule_free(s, pos) and _segment_clear(s, pos, [c[0], c[1], z], int(k)):
                return int(k), pos.astype(np.float32), float(phi + math.pi), r
    raise AssertionError("no free spot in front of an object in layout 0")


def wall_spot(s: Sim, gap: float):
    """A free position whose capsule is ``gap`` metres from the inner face of the x = 0 wall."""
    d, pitch = s.env.config.drone, s.env.scene_info.pitch
    x = pitch + d.radius + gap
    for y in np.arange(4.0, 28.0, 1.0):
        pos = np.array([x, y, 4.0])
        if _capsule_free(s, pos) and all(_capsule_free(s, pos + [dx, 0, 0]) for dx in (1, 2, 3)):
            return pos.astype(np.float32)
    raise AssertionError("no free spot at the x = 0 wall")


def high_spot(s: Sim):
    """A free position more than the grid-sensor radius away from every object voxel."""
    vox = np.asarray(s.env.bank.vox_pos[0])[np.asarray(s.env.bank.vox_valid[0])]
    radius = s.env.scene_info.sensor_radius
    top = s.env.scene_info.size[2] - s.env.config.drone.half_height - 1.5
    for x in np.arange(4.0, 28.0, 2.0):
        for y in np.arange(4.0, 28.0, 2.0):
            # Off the 8 m leaf boundaries, so that hovering stays in one leaf.
            pos = np.array([x + 0.3, y + 0.3, top])
            far = np.min(np.linalg.norm(vox - pos, axis=1)) > radius + 1.0
            if far and _capsule_free(s, pos):
                return pos.astype(np.float32)
    raise AssertionError("no spot out of sensor range of every object")


# ---- tests ---------------------------------------------------------------------------------------


def test_first_step_octree_term_is_new_leaves_times_the_profile_scale():
    s = sim(EXPLORER)
    state = s.reset(jax.random.PRNGKey(0))
    before = np.asarray(state.pipeline_state.octree.leaf)
    assert np.all(before == 0), "a fresh episode knows no leaf"
    for rp, per_leaf in ((THESIS, 0.01), (UNITY, REPEAT * 0.1 / s.env.scene_info.sensor_radius)):
        out = s.step(state, HOVER, rp)
        after = np.asarray(out.pipeline_state.octree.leaf)
        new = int(np.sum((after != 0) & (before == 0)))
        assert new >= 1  # at least the drone's own leaf
        assert term(out, "octree") == pytest.approx(new * per_leaf, rel=1e-6)
        assert float(out.metrics["leaves_known"]) == new
    # Hovering on: the same 26 rays from the same pose find nothing new.
    again = s.step(out, HOVER)
    assert np.array_equal(np.asarray(again.pipeline_state.octree.leaf), after)
    assert term(again, "octree") == 0.0


def test_hovering_before_an_object_scans_voxels_times_the_configured_scale():
    for agent, strength in ((EXPLORER, 1.0), (VOXEL, 0.5)):
        s = sim(agent)
        slot, pos, yaw, _ = object_spot(s, gap=1.5)
        state = place(s, s.reset(jax.random.PRNGKey(1)), pos, yaw)
        total_new = 0
        for _ in range(4):
            before = np.asarray(state.pipeline_state.scanned)
            for rp, per_voxel in ((UNITY, 0.05), (THESIS, 0.01)):
                out = s.step(state, HOVER, rp)  # same key: the same voxels pass the 80 % draw
                after = np.asarray(out.pipeline_state.scanned)
                assert np.all(after >= before), "a scanned voxel stays scanned"
                new = int(after.sum() - before.sum())
                expected = new * per_voxel * strength
                assert term(out, "voxel") == pytest.approx(expected, rel=1e-6, abs=1e-9)
            assert out.done == 0.0
            total_new += new
            state = out
        assert total_new > 0, f"{agent}: nothing scanned 1.5 m in front of object {slot}"
        assert float(state.metrics["voxels_scanned"]) == total_new


@pytest.mark.parametrize("agent", [EXPLORER, VOXEL])
def test_flying_into_an_object_is_a_terminal_collision(agent):
    s = sim(agent)
    slot, pos, yaw, _ = object_spot(s, gap=1.0)
    v = 4.0 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
    for rp, penalty in ((THESIS, -1.0), (UNITY, -5.0)):
        state = place(s, s.reset(jax.random.PRNGKey(2)), pos, yaw, vel=v)
        for i in range(10):
            state = s.step(state, FORWARD, rp)
            if state.done:
                break
            assert term(state, "collision") == 0.0, i
        assert state.done == 1.0 and float(state.info["truncation"]) == 0.0
        assert term(state, "collision") == penalty
        assert float(state.metrics["collisions"]) == 1.0
        assert float(state.metrics["episode_reward/collision"]) == penalty


def test_boundary_wall_ends_the_episode_unless_constrained():
    size = np.asarray(sim(EXPLORER).env.scene_info.size)
    for agent in (EXPLORER, VOXEL):
        s = sim(agent)
        pos = wall_spot(s, gap=0.6)
        state = place(s, s.reset(jax.random.PRNGKey(3)), pos, math.pi, vel=(-4.0, 0.0, 0.0))
        hits = []
        for _ in range(12):
            state = s.step(state, FORWARD)
            hits.append(term(state, "collision"))
            p = np.asarray(state.pipeline_state.drone.pos)
            assert np.all(p >= 0.0) and np.all(p < size), "the drone never leaves the scene"
            if state.done:
                break
        hits = np.asarray(hits)
        assert set(hits) <= {0.0, -1.0} and hits.min() == -1.0
        assert float(state.metrics["collisions"]) == np.sum(hits == -1.0)
        if s.agent.constrained:
            # Penalized once per contact (Unity's OnCollisionEnter) however long it presses on.
            assert state.done == 0.0 and len(hits) == 12
            assert np.sum(hits == -1.0) == 1
            assert bool(state.pipeline_state.wall_contact), "still pressing on the wall"
            # Away from the wall the contact ends; flying back into it is a new contact.
            state = place(s, state, pos + np.array([3.0, 0, 0], np.float32), 0.0)
            state = s.step(state, HOVER)
            assert term(state, "collision") == 0.0
            assert not bool(state.pipeline_state.wall_contact)
            state = place(s, state, pos, math.pi, vel=(-4.0, 0.0, 0.0))
            again = []
            for _ in range(6):
                state = s.step(state, FORWARD)
                again.append(term(state, "collision"))
            assert again.count(-1.0) == 1, again
        else:
            assert state.done == 1.0 and hits[-1] == -1.0 and np.sum(hits == -1.0) == 1


def test_linger_grows_by_t_n_and_is_capped_and_reset_per_leaf():
    s = sim(VOXEL)  # R_LIN = -t_n * r_l (no S_LIN), leaf 4 m
    r_l = 0.001
    pos = high_spot(s)
    state = place(s, s.reset(jax.random.PRNGKey(4)), pos, 0.0)
    values = []
    for k in range(1, 13):
        state = s.step(state, HOVER)
        assert int(state.pipeline_state.linger.count) == k
        assert term(state, "linger") == pytest.approx(-0.01 * k * r_l, rel=1e-5)
        values.append(term(state, "linger"))
    assert np.all(np.diff(values) < 0), "the penalty grows while the drone stays in its leaf"
    # t_n is clipped to [0, 2]: 200 decisions in one leaf reach the cap, more stay there.
    state = with_linger_count(state, 199)
    for _ in range(2):
        state = s.step(state, HOVER)
        assert term(state, "linger") == pytest.approx(-2.0 * r_l, rel=1e-6)
    # Entering a new leaf restarts t_n: 3 cm before the 4 m leaf boundary, full forward.
    leaf = s.env.linger_cfg.leaf
    edge = np.array([leaf * math.ceil(pos[0] / leaf) - 0.03, pos[1], pos[2]], np.float32)
    state = with_linger_count(place(s, state, edge, 0.0), 50)
    state = s.step(state, FORWARD)
    assert np.floor(float(state.pipeline_state.drone.pos[0]) / leaf) == np.floor(edge[0] / leaf) + 1
    assert int(state.pipeline_state.linger.count) == 0
    assert term(state, "linger") == 0.0


def test_min_speed_penalty_hand_values_and_off_while_voxels_in_view():
    s = sim(VOXEL)
    state = place(s, s.reset(jax.random.PRNGKey(5)), high_spot(s), 0.0)
    # The speed window starts full of the target speed (2 m/s); k decisions at rest leave a mean of
    # 2 (30 - k) / 30, so err = 2k / 30 and the penalty -(err / (2 + err)) = -k / (30 + k).
    for k in range(1, 7):
        in_view = bool(state.pipeline_state.voxels_in_view)
        state = s.step(state, HOVER)
        if k > 1:  # the first decision acts on the spawn's observation
            assert not in_view, "no object voxel is within the sensor's range here"
        if not in_view:
            assert term(state, "min_speed") == pytest.approx(-k / (30 + k), rel=1e-5)
    # Facing an object: its unscanned voxels are in view, the penalty is off (speed_off_in_fov).
    slot, pos, yaw, _ = object_spot(s, gap=1.5)
    state = s.step(place(s, state, pos, yaw), HOVER)
    assert bool(state.pipeline_state.voxels_in_view)
    state = s.step(state, HOVER)
    assert term(state, "min_speed") == 0.0
    assert float(jnp.mean(state.pipeline_state.speed_hist)) < 2.0  # it would be penalized


def test_time_and_forward_terms():
    s = sim(VOXEL)
    state = place(s, s.reset(jax.random.PRNGKey(6)), high_spot(s), 0.0)
    for a, bonus in ((0.05, 0.0), (0.1, 0.0), (0.2, 0.001), (1.0, 0.001), (-1.0, 0.0)):
        state = s.step(state, np.array([a, 0.0, 0.0, 0.0], np.float32))
        assert term(state, "time") == pytest.approx(-0.001)
        assert term(state, "forward") == pytest.approx(bonus)


def _two_class_buffer(state):
    """The state with a detector buffer that reported two classes at each of its N decisions, so
    e = 2 and S_LIN = 1 / (1 + 4) = 0.2 (eq. 3.8)."""
    buf = state.pipeline_state.buffer
    counts = jnp.zeros_like(buf.counts).at[:, 5].set(1).at[:, 9].set(2)
    buf = buf.replace(presence=counts > 0, counts=counts)
    return state.replace(pipeline_state=state.pipeline_state.replace(buffer=buf))


def test_entropy_modulates_linger_only_for_entropy_agents():
    r_l = {"thesis": 0.001, "unity": REPEAT * 0.1}
    for agent in (EXPLORER, VOXEL):
        s = sim(agent)
        assert s.agent.linger_entropy == (agent == EXPLORER)
        state = place(s, s.reset(jax.random.PRNGKey(7)), high_spot(s), 0.0)
        state = with_linger_count(state, 49)  # t_n = 0.5 after the next decision
        state = _two_class_buffer(state)
        assert class_density(state) == 2.0
        strength = 0.2 if s.agent.linger_entropy else 1.0
        for rp, profile in ((THESIS, "thesis"), (UNITY, "unity")):
            out = s.step(state, HOVER, rp)
            assert term(out, "linger") == pytest.approx(-0.5 * strength * r_l[profile], rel=1e-5)

    # A real buffer: hovering in front of an object fills it with detections.
    for agent in (EXPLORER, VOXEL):
        s = sim(agent)
        slot, pos, yaw, _ = object_spot(s, gap=1.5)
        state = place(s, s.reset(jax.random.PRNGKey(8)), pos, yaw)
        es = []
        for k in range(1, 8):
            e = class_density(state)
            es.append(e)
            state = s.step(state, HOVER)
            strength = 1.0 / (1.0 + e * e) if s.agent.linger_entropy else 1.0
            assert term(state, "linger") == pytest.approx(-0.01 * k * strength * 0.001, rel=1e-5)
        assert max(es) > 0.0, f"{agent}: nothing detected 1.5 m in front of object {slot}"


def test_unity_profile_pays_per_step_terms_five_times_and_the_rest_once():
    """The same decision under the thesis constants and under the thesis constants with Unity's
    repeat factors: the four per-physics-step terms are 5x, every other term is unchanged."""
    assert all(float(getattr(UNITY, f"{t}_repeat")) == REPEAT for t in PER_STEP)
    assert all(float(getattr(THESIS, f"{t}_repeat")) == 1.0 for t in PER_STEP)
    # Strongly typed f32 like reward_params' fields: the compiled step is reused, not retraced.
    repeated = THESIS.replace(**{f"{t}_repeat": jnp.asarray(REPEAT, jnp.float32) for t in PER_STEP})
    seen = set()
    # explorer in front of an object: R_OCT, R_LIN, the forward bonus and R_VOX (once); voxel agent
    # out of sight of every voxel: the min-speed penalty (off for the explorer, whose target speed
    # is 0, and while voxels are in view).
    for agent in (EXPLORER, VOXEL):
        s = sim(agent)
        if agent == EXPLORER:
            slot, pos, yaw, _ = object_spot(s, gap=1.5)
        else:
            pos, yaw = high_spot(s), 0.0
        state = place(s, s.reset(jax.random.PRNGKey(9)), pos, yaw)
        state = with_linger_count(state, 29)
        for _ in range(2):
            once = s.step(state, FORWARD * 0.5, THESIS)
            five = s.step(state, FORWARD * 0.5, repeated)  # same key: same scan, same physics
            for t in REWARD_TERMS:
                a, b = term(once, t), term(five, t)
                want = REPEAT * a if t in PER_STEP else a
                assert b == pytest.approx(want, rel=1e-5, abs=1e-9), (agent, t)
                if a != 0.0:
                    seen.add(t)
            state = once
    assert set(PER_STEP) <= seen, f"not every per-step term was exercised: {seen}"
    assert {"voxel", "time"} <= seen


def test_shortest_path_reward_is_unitys_rule():
    """Hand values of Unity's ShortestPathAgentTrain reward for the explorer's switches."""
    agent = sim(VOXEL).agent  # speed sensitivity to the FOV on

    def inputs(walk_deg, look_deg, dist, along, in_view=False):
        f = lambda v: jnp.asarray(v, jnp.float32)
        return RewardInputs(
            new_voxels=jnp.zeros((), jnp.int32),
            new_leaves=jnp.zeros((), jnp.int32),
            look_radius=f(8.0),
            collided=jnp.zeros((), bool),
            linger_t=f(0.0),
            s_lin=f(1.0),
            class_density=f(0.0),
            forward_input=f(0.0),
            speed_mean=f(2.0),
            target_speed=f(2.0),
            voxels_in_view=jnp.asarray(in_view),
            walk_angle=f(math.radians(walk_deg)),
            look_angle=f(math.radians(look_deg)),
            target_dist=f(dist),
            speed_to_target=f(along),
            has_target=jnp.ones((), bool),
            detections=jnp.zeros((), jnp.int32),
        )

    # d = 11 - 1 = 10, strength 10 / 12; walk 90 deg, look -45 deg; 0.5 m/s towards the target
    # against a target speed of 2: e = 1.5.
    p = 10.0 / 12.0
    want = 0.01 * (1 - p * 90 / 180) ** 8 + 0.01 * (1 - p * 45 / 180) ** 8 - 1.5 / 3.5
    for rp in (THESIS, UNITY):
        assert float(shortest_path(inputs(90, -45, 11.0, 0.5), rp, agent)) == pytest.approx(
            want, rel=1e-5
        )
        # Facing and flying at the target at the target speed: the full 0.02, no penalty.
        assert float(shortest_path(inputs(0, 0, 11.0, 2.0), rp, agent)) == pytest.approx(0.02)
        # Left and right are paid alike; voxels in view switch the speed penalty off.
        left = float(shortest_path(inputs(30, 60, 4.0, 2.5), rp, agent))
        right = float(shortest_path(inputs(-30, -60, 4.0, 2.5), rp, agent))
        assert left == pytest.approx(right)
        in_view = float(shortest_path(inputs(90, -45, 11.0, 0.5, True), rp, agent))
        assert in_view == pytest.approx(want + 1.5 / 3.5, rel=1e-5)
    # 1 m from the target (d = 0) the angles cost nothing.
    assert float(shortest_path(inputs(180, 180, 1.0, 2.0), THESIS, agent)) == pytest.approx(0.02)


def test_oracle_angles_are_signed_left_positive_and_errors_absolute():
    s = sim(EXPLORER)
    slot, pos, yaw, r = object_spot(s, gap=2.0)
    state = s.reset(jax.random.PRNGKey(10))
    core = state.pipeline_state
    target = np.asarray(s.env.obj_centre[core.layout])[slot]
    phi = math.atan2(target[1] - pos[1], target[0] - pos[0])  # the horizontal bearing to it
    layout = obs_lib.ObsLayout(parts=("oracle",))
    errs = []
    for turn in (30.0, -30.0):
        # Heading turned `turn` degrees clockwise from the bearing: the target is `turn` degrees
        # to the left (counter-clockwise positive). Drifting 1 m/s at the bearing + 60 deg.
        drift = phi + math.radians(60.0)
        placed = place(
            s, state, pos, phi - math.radians(turn), vel=(math.cos(drift), math.sin(drift), 0.0)
        )
        c = placed.pipeline_state
        angles = s.env._target_angles(c)
        walk, look, along = angles.walk, angles.look, angles.speed_to_target
        assert bool(angles.has_target) and float(angles.dist) > 0.0
        assert math.degrees(float(look)) == pytest.approx(turn, abs=1e-3)
        assert math.degrees(float(walk)) == pytest.approx(-60.0, abs=1e-3)
        assert float(along) == pytest.approx(math.cos(math.radians(60.0)), abs=1e-5)
        vec = obs_lib.vector_obs(
            layout,
            drone=c.drone,
            spawn=c.spawn,
            size=jnp.ones(3),
            target_speed=0.0,
            octree=lambda: None,
            linger=0.0,
            walk_angle=walk,
            look_angle=look,
            detections=0,
            class_density=0.0,
            s_lin=1.0,
        )
        np.testing.assert_allclose(np.asarray(vec), [-60.0 / 180.0, turn / 180.0], atol=1e-5)
        # The metric is the absolute error, whichever side the target is on.
        out = s.step(placed, HOVER)
        errs.append(float(out.metrics["look_error_deg"]))
    # Both about 30 degrees (the drift moves the bearing a little, to opposite sides).
    assert all(20.0 < e < 40.0 for e in errs), errs
    assert errs[0] + errs[1] == pytest.approx(60.0, abs=2.0)


def test_thesis_metrics_in_the_env_match_the_host_formulas():
    from octovox_jax.eval import metrics as M

    s = sim(EXPLORER)
    state = s.reset(jax.random.PRNGKey(11))
    for _ in range(3):
        state = s.step(state, FORWARD)
    m = {k: float(v) for k, v in state.metrics.items()}
    assert m["leaves_visited"] >= 1
    # island-small (32 x 32 x 16 m) with 8 m leaves: the thesis' small environment has 32 leaves.
    assert m["leaves_visited_pct_thesis"] == pytest.approx(100.0 * m["leaves_visited"] / 32.0)
    assert m["visited_volume_thesis"] == pytest.approx(8.0 * m["leaves_visited"])
    want = float(M.f1_thesis(m["objects_scanned"], m["visited_volume_thesis"]))
    assert m["f1_thesis"] == pytest.approx(want, abs=1e-7)
    if m["objects_scanned"] == 0:
        assert m["f1_thesis"] == 0.0 and m["f1"] == 0.0
