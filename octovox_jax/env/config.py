"""Environment configuration: static shape-setting config and traced parameters.

Two reward profiles ship: ``thesis`` (the default, the thesis text's constants) and
``unity`` (the constants of the thesis' Unity code). ``RewardParams`` and ``EnvParams`` (reward,
drone dynamics and noise constants together) are pytrees, so they can be vmapped or randomized
without recompiling; ``EnvConfig`` is frozen and hashable because it sets array shapes.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from flax import struct

from octovox_jax.physics.config import DroneParams

REWARD_PROFILES = ("thesis", "unity")
# The Unity code's constants and per-physics-step accounting are what trained the thesis' agents;
# three seeds of explorer-entropy-8 with them scan 3.85 objects an episode against 1.79 with the
# thesis text's (docs/rewards.md, "Which profile is the default").
DEFAULT_REWARD_PROFILE = "unity"
# Physics steps per decision in the thesis' Unity build (DecisionRequester DecisionPeriod 5,
# TakeActionsBetweenDecisions 1): the unity profile pays its per-step terms this many times.
UNITY_DECISION_PERIOD = 5.0

# Every reward term the env can emit; each is reported as the metric ``reward/<term>``.
REWARD_TERMS = (
    "voxel",
    "octree",
    "collision",
    "linger",
    "curiosity",
    "time",
    "forward",
    "min_speed",
    "shortest_path",
    "detection",
    "icm",
)


@struct.dataclass
class RewardParams:
    """Traced reward constants. Switches come from the agent; scales live here.

    Every scale is per payment; a term is paid ``<term>_repeat`` times per decision where such a
    field exists (once otherwise).

    The voxel reward per newly scanned voxel is ``voxel_per_voxel * strength`` where the strength is
    the agent's (25/50/75/100 %); normalized agents get ``n / (2 + n)`` instead.
    """

    voxel_per_voxel: jnp.ndarray  # f32[] R_VOX per newly scanned voxel at 100 % strength
    octree_per_leaf: jnp.ndarray  # f32[] R_OCT per leaf that becomes known
    octree_by_look_radius: jnp.ndarray  # f32[] 1: R_OCT is divided by the look radius (unity)
    collision: jnp.ndarray  # f32[] R_COL on a collision
    linger_weight: jnp.ndarray  # f32[] r_l in R_LIN = -t_n * S_LIN(e) * r_l (eq. 3.7)
    curiosity: jnp.ndarray  # f32[] lambda_SC: semantic curiosity reward = lambda_SC * e
    time: jnp.ndarray  # f32[] per-decision time penalty
    forward: jnp.ndarray  # f32[] bonus when the forward input exceeds forward_threshold
    forward_threshold: jnp.ndarray  # f32[] forward input above which the bonus is paid
    min_speed: jnp.ndarray  # f32[] scale of the min-speed penalty -(err / (2 + err))
    shortest_path_walk: jnp.ndarray  # f32[] walk reward scale: (1 - p * |walk| / 180)^8 * scale
    shortest_path_look: jnp.ndarray  # f32[] look reward scale: (1 - p * |look| / 180)^8 * scale
    shortest_path_speed: jnp.ndarray  # f32[] directional-speed penalty scale (SpeedErrStrength)
    shortest_path_power: jnp.ndarray  # f32[] exponent of the walk and look rewards (8)
    detection: jnp.ndarray  # f32[] reward per detection (or for c / (2 + c) when normalized)
    # How many times a term is paid per decision (docs/rewards.md). Unity pays these four on every
    # physics step (DecisionPeriod 5, actions repeated in between) with the decision's values;
    # the thesis text states its rewards per decision.
    forward_repeat: jnp.ndarray  # f32[] forward bonus
    min_speed_repeat: jnp.ndarray  # f32[] min-speed penalty
    octree_repeat: jnp.ndarray  # f32[] R_OCT
    linger_repeat: jnp.ndarray  # f32[] R_LIN


def reward_params(profile: str = DEFAULT_REWARD_PROFILE) -> RewardParams:
    """The constants of a reward profile.

    Args:
        profile: "unity" (the Unity code's constants and accounting, default) or "thesis" (the
            thesis text's constants, paid once per decision).

    Raises:
        ValueError: for an unknown profile.
    """
    if profile not in REWARD_PROFILES:
        raise ValueError(f"unknown reward profile {profile!r}; valid: {', '.join(REWARD_PROFILES)}")
    thesis = profile == "thesis"
    f = lambda x: jnp.asarray(x, jnp.float32)
    return RewardParams(
        voxel_per_voxel=f(0.01 if thesis else 0.05),
        octree_per_leaf=f(0.01 if thesis else 0.1),
        octree_by_look_radius=f(0.0 if thesis else 1.0),
        collision=f(-1.0 if thesis else -5.0),
        linger_weight=f(0.001 if thesis else 0.1),
        curiosity=f(2.5e-3 if thesis else 0.025),
        time=f(-0.001),
        forward=f(0.001),
        forward_threshold=f(0.1),
        min_speed=f(1.0),
        # The thesis text gives no shortest-path formula or constants: both profiles use Unity's
        # ShortestPathAgentTrain rule and constants (docs/rewards.md).
        shortest_path_walk=f(0.01),
        shortest_path_look=f(0.01),
        shortest_path_speed=f(1.0),
        shortest_path_power=f(8.0),
        detection=f(1.0),
        forward_repeat=f(1.0 if thesis else UNITY_DECISION_PERIOD),
        min_speed_repeat=f(1.0 if thesis else UNITY_DECISION_PERIOD),
        octree_repeat=f(1.0 if thesis else UNITY_DECISION_PERIOD),
        linger_repeat=f(1.0 if thesis else UNITY_DECISION_PERIOD),
    )


@struct.dataclass
class EnvParams:
    """Every traced constant of one env: what ``reset`` and ``step`` take as ``params``.

    ``OctovoxEnv.default_params`` holds the values its static config names (reward profile,
    ``DroneConfig``, ``ScannerConfig.success_prob``, ``DetectorConfig.p_near``,
    ``EpisodeConfig.target_speed``); other values can be passed, vmapped or randomized without a
    new compilation. Anything that sets an array shape stays in the static ``EnvConfig``.
    """

    reward: RewardParams
    drone: DroneParams
    scanner_success_prob: jnp.ndarray  # f32[] a visible voxel is scanned with this probability
    detector_p_near: jnp.ndarray  # f32[] right-label probability of a near, unhidden object
    target_speed: jnp.ndarray  # f32[] m/s: min-speed penalty's goal, the history's start, an obs


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
    """Episode structure. One env step = one decision = 5 physics steps = 0.1 s."""

    max_steps: int = 1000  # training episodes: 1000 decisions (100 s); DARPA tests use 8000
    stack: int = 10  # vector observations stacked over the last `stack` decisions
    speed_window: int = 30  # decisions averaged by the min-speed penalty
    target_speed: float = 2.0  # m/s, the speed the min-speed penalty asks for (EnvParams' default)
    scanned_fraction_done: float = 1.0  # episode ends when this fraction of all voxels is scanned
    object_scanned_threshold: float = 1.0  # an object counts as scanned at this voxel fraction


# ---- thesis-comparable metrics (docs/rewards.md) ------------------------------------------------
# The thesis' tables score against its two environments' leaf counts: the large one is 160 x 160 m
# with the height limited to 10 m (4000 / 500 / 62.5 leaves of 4 / 8 / 16 m), the small one 32 x 32
# x 16 m (8 / 4 / 2 leaves on each horizontal axis, 4 / 2 / 1 vertically: 256 / 32 / 4 leaves).
THESIS_SMALL_VOLUME = 32.0 * 32.0 * 16.0  # m^3
THESIS_LARGE_VOLUME = 160.0 * 160.0 * 10.0  # m^3
THESIS_SMALL_SIDE = 32.0  # m: scenes no wider than this count as the thesis' small environment
# f1_thesis = 2 / (F1_THESIS_OBJECTS / objects + F1_THESIS_VOLUME / visited_volume_thesis): a fit
# to the thesis' Table 4.5 (not a formula the thesis states), see ``f1_thesis``.
F1_THESIS_OBJECTS = 3.6
F1_THESIS_VOLUME = 724.0
# The thesis' Unity agents wrote their running counts (objects scanned, voxels scanned, leaves
# visited) to TensorBoard every 60 decisions (``m_TBStatsInterval``), and ML-Agents' StatsRecorder
# averages the values of a summary period: the thesis' "(Average) Total Objects Scanned" and leaf
# counts are these averages, not end-of-episode counts (the ``*_logged`` metrics, docs/rewards.md).
UNITY_STATS_INTERVAL = 60  # decisions


def thesis_leaf_count(size: tuple[float, float, float], leaf: float) -> float:
    """Leaf count of the thesis environment that a scene of ``size`` stands for.

    Args:
        size: the scene's (x, y, z) size in metres; its larger horizontal side picks the small
            (<= 32 m) or the large thesis environment.
        leaf: leaf edge in metres (4, 8, 16 in the thesis).

    Returns:
        The thesis' leaf count, e.g. 4000 / 500 / 62.5 (large) or 256 / 32 / 4 (small).

    Raises:
        ValueError: for a leaf edge or a size that is not positive.
    """
    if leaf <= 0 or min(size) <= 0:
        raise ValueError(f"leaf and size must be > 0, got leaf={leaf}, size={tuple(size)}")
    small = max(size[0], size[1]) <= THESIS_SMALL_SIDE
    return (THESIS_SMALL_VOLUME if small else THESIS_LARGE_VOLUME) / float(leaf) ** 3
