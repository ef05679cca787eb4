"""The experiment rows: each a declarative training run (or a baseline) and the thesis' numbers.

A row is what one line of a thesis result table needs: the agent (a thesis run name), the scene,
the budget (the thesis trained every agent for 30M env steps, thesis Appendix A.6.3), the number
of seeds, any setting that differs from the defaults (an ablation switches one mechanism), and the
numbers the thesis published for that line (``thesis``, ``darpa_thesis``), so the report can put
ours beside them. A row with ``same_as`` is another row's agent and setup under a second thesis
name: it is never trained. docs/agents.md lists the rows by thesis table and names the thesis'
columns.
"""

from __future__ import annotations

import dataclasses
from typing import Any

THESIS_BUDGET = 30_000_000
# The reward profile every row of the matrix trains (and the baseline is scored) with. train.py's
# default became the Unity code's profile once three seeds of explorer-entropy-8 had measured it
# (row ee8-unity-profile, docs/rewards.md); the matrix's results so far were trained with the
# thesis text's profile, so its rows name that one until they are retrained together.
MATRIX_REWARD_PROFILE = "thesis"


@dataclasses.dataclass(frozen=True)
class Row:
    """One experiment.

    Attributes:
        name: the row's id (file name of its result, ``experiments/results/<name>.json``).
        agent: thesis run name trained (or the baseline's setup agent).
        table: the thesis table(s) the row belongs to, e.g. "4.5".
        scene: scene name.
        total_steps: training budget in env steps (summed over envs, per seed).
        seeds: seeds trained together (``train.py --num-seeds``).
        num_envs: envs per seed.
        baseline: "random" for an untrained baseline (no training), else None.
        train_args: extra ``train.py`` arguments (e.g. ("--buffer-size", "10240")).
        env_overrides: extra env overrides (key, value) for training and evaluation.
        eval_steps: episode lengths (decisions) the trained policy is evaluated at.
        episodes: evaluation episodes per seed and episode length.
        thesis: the thesis' published numbers for this line (column -> value).
        thesis_by_table: the row's line in one of its tables where it differs from ``thesis``
            (table -> columns), for a line the thesis prints twice with other values (the
            random agent: 89 % episode length in Table 4.2, 100 % in Table 4.4).
        ablation_of: the row this one changes one mechanism of, if any.
        note: what the row tests.
        darpa: DARPA tests ("obj-goal", "env-goal") the trained seeds also take, right after
            the in-depth evaluation (``darpa_episodes`` episodes of 8000 decisions per seed).
        darpa_thesis: the thesis' DARPA numbers per test (test -> ((column, value), ...)).
        darpa_episodes: DARPA episodes per seed and test.
        darpa_steps: decisions per DARPA episode (the thesis' 40,000 timesteps: 8000).
        same_as: the row whose result this one shows (same agent and setup), if any.
        first_seed: the first training seed (``train.py --seed``); a row's seeds are
            ``first_seed`` ... ``first_seed + seeds - 1``. Only a seed slice (``slice_of``) of a
            row starts past 0.
        slice_of: for a seed slice, the full row's seed count; its result is one part of the
            row's, merged into ``<name>.json`` once the slices cover every seed.
    """

    name: str
    agent: str
    table: str
    scene: str = "island-large"
    total_steps: int = THESIS_BUDGET
    seeds: int = 3
    num_envs: int = 2048
    baseline: str | None = None
    train_args: tuple[str, ...] = ()
    env_overrides: tuple[tuple[str, Any], ...] = ()
    eval_steps: tuple[int, ...] = (1000,)
    episodes: int = 100
    thesis: tuple[tuple[str, float], ...] = ()
    thesis_by_table: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    ablation_of: str | None = None
    note: str = ""
    darpa: tuple[str, ...] = ()
    darpa_thesis: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    darpa_episodes: int = 20
    darpa_steps: int = 8000
    same_as: str | None = None
    first_seed: int = 0
    slice_of: int | None = None

    @property
    def result_name(self) -> str:
        """File stem of this row's result (and its run folder): ``<name>``, or for a seed slice
        ``<name>.seeds-<first>-<end>`` (end exclusive)."""
        if self.slice_of is None:
            return self.name
        return f"{self.name}.seeds-{self.first_seed}-{self.first_seed + self.seeds}"

    def seed_slice(self, start: int, stop: int) -> Row:
        """The row restricted to its seeds ``start`` ... ``stop - 1`` (trained and evaluated on
        their own, merged with the other slices later).

        Raises:
            ValueError: the slice is empty or outside ``0 ... seeds``.
        """
        if self.baseline is not None:
            raise ValueError(f"row {self.name} is an untrained baseline: it has no seeds to slice")
        if not 0 <= start < stop <= self.seeds:
            raise ValueError(
                f"seed slice {start}:{stop} of row {self.name} is not within its {self.seeds} "
                f"seed(s); valid: A:B with 0 <= A < B <= {self.seeds}"
            )
        if (start, stop) == (0, self.seeds):
            return self
        return dataclasses.replace(self, seeds=stop - start, first_seed=start, slice_of=self.seeds)

    @property
    def thesis_numbers(self) -> dict[str, float]:
        return dict(self.thesis)

    def thesis_for(self, table: str) -> dict[str, float]:
        """The thesis' numbers for this row as printed in ``table`` (``thesis_by_table``'s line
        of that table where it has one, else ``thesis``)."""
        own = dict(self.thesis_by_table).get(table)
        return dict(own) if own is not None else self.thesis_numbers

    @property
    def darpa_thesis_numbers(self) -> dict[str, dict[str, float]]:
        return {test: dict(cols) for test, cols in self.darpa_thesis}

    @property
    def tables(self) -> tuple[str, ...]:
        """The thesis tables this row is a line of ("4.9/4.10" is both 4.9 and 4.10)."""
        own = tuple(self.table.split("/"))
        extra = {"obj-goal": "4.7", "env-goal": "4.8"}
        return own + tuple(extra[t] for t in self.darpa if extra[t] not in own)


def _objects(length, objects, sd) -> tuple[tuple[str, float], ...]:
    """The thesis' object columns (Tables 4.1, 4.2)."""
    return (
        ("episode_length_pct", length),
        ("objects_scanned", objects),
        ("objects_scanned_sd", sd),
    )


def _octree(length, leaves, pct, volume) -> tuple[tuple[str, float], ...]:
    """The thesis' octree columns (Tables 4.3, 4.4)."""
    return (
        ("episode_length_pct", length),
        ("leaves_visited", leaves),
        ("leaves_visited_pct", pct),
        ("visited_volume", volume),
    )


def _mixed(length, objects, f1, volume) -> tuple[tuple[str, float], ...]:
    """The thesis' mixed columns (Tables 4.5, 4.11; Table 4.12 has no F1)."""
    cols = (
        ("episode_length_pct", length),
        ("objects_scanned", objects),
        ("f1", f1),
        ("visited_volume", volume),
    )
    return tuple(c for c in cols if c[1] is not None)


def _small(objects, sd, leaves, volume) -> tuple[tuple[str, float], ...]:
    """The thesis' small-island columns (Table 4.9: objects and SD; Table 4.10: leaves, volume)."""
    return (
        ("objects_scanned", objects),
        ("objects_scanned_sd", sd),
        ("leaves_visited", leaves),
        ("visited_volume", volume),
    )


def _obj_goal(t1, t2, t3, avg, spm) -> tuple[str, tuple[tuple[str, float], ...]]:
    cols = (
        ("time_to_goal_1", t1),
        ("time_to_goal_2", t2),
        ("time_to_goal_3", t3),
        ("avg_time_to_goal", avg),
        ("avg_s_per_m", spm),
    )
    return ("obj-goal", tuple(c for c in cols if c[1] is not None))


def _env_goal(t10, t20, t30, t100) -> tuple[str, tuple[tuple[str, float], ...]]:
    cols = (("ttc_10", t10), ("ttc_20", t20), ("ttc_30", t30), ("ttc_100", t100))
    return ("env-goal", tuple(c for c in cols if c[1] is not None))


def _rows() -> dict[str, Row]:
    both = ("obj-goal", "env-goal")
    rows = [
        # Table 4.5 (mixed-focus agents) and the DARPA finalist tests of Tables 4.7 and 4.8.
        Row(
            "explorer-entropy-8",
            "explorer-entropy-8",
            "4.5",
            eval_steps=(1000, 5000),
            thesis=_mixed(88, 1.96, 0.30, 151),
            darpa=both,
            darpa_thesis=(_obj_goal(82, 106, 80, 89, 1), _env_goal(122, 332, 622, None)),
            note="the proposed method",
        ),
        Row("explorer-entropy-4", "explorer-entropy-4", "4.5", thesis=_mixed(97, 0.54, 0.21, 310)),
        Row("explorer-entropy-16", "explorer-entropy-16", "4.5", thesis=_mixed(95, 0.22, 0.05, 31)),
        Row(
            "explorer-entropy-8-nolinger",
            "explorer-entropy-8-nolinger",
            "4.5",
            thesis=_mixed(96, 1.77, 0.24, 117),
        ),
        # Table 4.1 (voxel-aware object-focused agents).
        Row(
            "voxel-entropy++100-nospeed",
            "voxel-entropy++100-nospeed",
            "4.1",
            eval_steps=(1000, 5000),
            thesis=_objects(97, 2.10, 0.20),
            darpa=both,
            darpa_thesis=(_obj_goal(105, 128, 81, 105, 2), _env_goal(None, None, None, None)),
            note="best object-focused agent of Table 4.1",
        ),
        Row(
            "voxel++100-nospeed",
            "voxel++100-nospeed",
            "4.1",
            thesis=_objects(98, 1.52, 0.24),
            darpa=("obj-goal",),
            darpa_thesis=(_obj_goal(145, 187, 63, 132, 2),),
        ),
        Row(
            "voxel++100-nospeed-nolinger",
            "voxel++100-nospeed-nolinger",
            "4.1/4.12",
            thesis=_objects(97, 1.73, 0.20),
            note="Table 4.12 gives this PPO run 97 % length, 1.62 objects, 138.43 m^3",
        ),
        Row("voxel++025", "voxel++025", "4.1", thesis=_objects(94, 1.56, 0.22)),
        Row(
            "voxel++100",
            "voxel++100",
            "4.1",
            note="with the min-speed penalty: the -nospeed claim's other arm (not in Table 4.1)",
        ),
        # Table 4.2 (rewarded for voxels, no voxel vision).
        Row(
            "blind-agent-voxel",
            "blind-agent-voxel",
            "4.2",
            thesis=_objects(99, 0.33, 0.10),
            note="rewarded for voxels, sees nothing",
        ),
        Row("object-detector-pure", "object-detector-pure", "4.2", thesis=_objects(93, 0.94, 0.25)),
        Row("shortest-path", "shortest-path", "4.2", thesis=_objects(97, 0.06, 0.04)),
        # Table 4.3 (octree-aware) and Table 4.4 (exploration without octree knowledge).
        Row(
            "octree-4",
            "octree-4",
            "4.3",
            thesis=_octree(92, 87.16, 2.18, 348),
            darpa=("env-goal",),
            darpa_thesis=(_env_goal(287, 690, None, None),),
        ),
        Row(
            "octree-16-constrained",
            "octree-16-constrained",
            "4.3",
            thesis=_octree(100, 12.70, 20.32, 203),
            darpa=("env-goal",),
            darpa_thesis=(_env_goal(83, 387, 793, None),),
        ),
        Row(
            "octree-16-constrained-pigeon",
            "octree-16-constrained-pigeon",
            "4.3/4.12",
            thesis=_octree(100, 20.35, 32.56, 325),
            note="Table 4.12 gives this PPO run 100 % length, 0.00 objects, 325.61 m^3",
        ),
        Row(
            "blind-octree-explorer",
            "blind-octree-explorer",
            "4.4",
            thesis=_octree(91, 86.40, 2.16, 345),
        ),
        Row(
            "blind-octree-explorer-nospeed",
            "blind-octree-explorer-nospeed",
            "4.4",
            thesis=_octree(95, 91.82, 2.30, 367),
        ),
        Row("pathak-4", "pathak-4", "4.4", thesis=_octree(90, 79.74, 1.99, 318)),
        Row(
            "random",
            "random",
            "4.2/4.4",
            baseline="random",
            total_steps=0,
            thesis=(
                ("episode_length_pct", 89),
                ("objects_scanned", 0.14),
                ("objects_scanned_sd", 0.15),
            ),
            # Table 4.2's line has no leaves; Table 4.4's (0.01 leaves) is its own.
            thesis_by_table=(("4.4", _octree(100, 0.01, 0, 0)),),
            note="uniform random actions (Tables 4.2 and 4.4 give 89 % and 100 % length)",
        ),
        # Tables 4.9 and 4.10: the small island (its grid sensor reaches 8 m).
        Row(
            "small-voxel++100",
            "voxel++100",
            "4.9/4.10",
            scene="island-small",
            thesis=_small(9.42, 0.88, 30.42, 121),
        ),
        Row(
            "small-voxel-entropy++100",
            "voxel-entropy++100",
            "4.9/4.10",
            scene="island-small",
            thesis=_small(9.04, 0.41, 32.36, 129),
        ),
        Row(
            "small-voxel",
            "voxel",
            "4.9/4.10",
            scene="island-small",
            thesis=_small(3.03, 0.39, 35.58, 142),
        ),
        Row(
            "small-octree-4",
            "octree-4",
            "4.9/4.10",
            scene="island-small",
            thesis=_small(0.00, 0.00, 71.27, 285),
        ),
        # Table 4.11: vision setups. The panoramic explorer-8 is explorer-entropy-8.
        Row(
            "explorer-8",
            "explorer-8",
            "4.11/4.12",
            same_as="explorer-entropy-8",
            thesis=_mixed(100, 1.96, 0.35, 151.04),
            note="the same agent as explorer-entropy-8 (Table 4.12 gives it 86 % length)",
        ),
        Row(
            "ev_smallcam.explorer-8",
            "ev_smallcam.explorer-8",
            "4.11",
            thesis=_mixed(81, 0.00, 0.00, 278.32),
            note="a 55-degree camera instead of 360",
        ),
        Row(
            "ev_bigscanner.explorer-8",
            "ev_bigscanner.explorer-8",
            "4.11",
            thesis=_mixed(94, 0.92, 0.28, 184.64),
            note="a 360 x +-30 degree voxel scanner",
        ),
        # Table 4.12: the same agents trained with SAC at the same env-step budget.
        Row("explorer-8-sac", "explorer-8-sac", "4.12", thesis=_mixed(63, 0.74, None, 104.04)),
        Row(
            "voxel++100-nospeed-nolinger-sac",
            "voxel++100-nospeed-nolinger-sac",
            "4.12",
            thesis=_mixed(94, 0.09, None, 23.81),
        ),
        Row(
            "octree-16-constrained-pigeon-sac",
            "octree-16-constrained-pigeon-sac",
            "4.12",
            thesis=_mixed(100, 0.01, None, 123.23),
        ),
    ]
    return {r.name: with_reward_profile(r, MATRIX_REWARD_PROFILE) for r in rows}


def with_reward_profile(row: Row, profile: str) -> Row:
    """``row`` trained with the reward profile ``profile`` (``train.py --reward-profile``, in place
    of any the row names), or for a baseline scored with it (an env override)."""
    if row.baseline is not None:
        ov = tuple(kv for kv in row.env_overrides if kv[0] != "reward_profile")
        return dataclasses.replace(row, env_overrides=ov + (("reward_profile", profile),))
    args = _without_flag(row.train_args, "--reward-profile")
    return dataclasses.replace(row, train_args=("--reward-profile", profile) + args)


def reward_profile_of(row: Row) -> str | None:
    """The reward profile ``row`` names (its ``--reward-profile``, or a baseline's env override),
    or None where it leaves train.py's default."""
    return profile_named(row.train_args, dict(row.env_overrides))


def profile_named(train_args, env_overrides: dict) -> str | None:
    """The reward profile a row's (or a result file's) train.py arguments or env overrides name,
    or None."""
    args = list(train_args)
    if "--reward-profile" in args[:-1]:
        return args[args.index("--reward-profile") + 1]
    return env_overrides.get("reward_profile")


def _without_flag(args: tuple[str, ...], flag: str) -> tuple[str, ...]:
    """``args`` without ``flag`` and its value."""
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a == flag:
            skip = True
        else:
            out.append(a)
    return tuple(out)


ROWS: dict[str, Row] = _rows()


def add_ablation(
    base: str,
    name: str,
    note: str,
    train_args: tuple[str, ...] = (),
    env_overrides: tuple[tuple[str, Any], ...] = (),
    seeds: int = 1,
    num_envs: int | None = None,
    reward_profile: str | None = None,
) -> Row:
    """Register a row (one seed unless ``seeds``) that changes one mechanism of ``base`` (its
    ``reward_profile`` replacing the base's), or its env count, and returns it."""
    b = ROWS[base]
    if reward_profile is not None:
        b = with_reward_profile(b, reward_profile)
    row = dataclasses.replace(
        b,
        name=name,
        seeds=seeds,
        num_envs=b.num_envs if num_envs is None else num_envs,
        eval_steps=(1000,),
        train_args=b.train_args + train_args,
        env_overrides=b.env_overrides + env_overrides,
        ablation_of=base,
        note=note,
        thesis=(),
        darpa=(),
        darpa_thesis=(),
    )
    ROWS[name] = row
    return row


# Ablations of the proposed method: each switches one mechanism back to how it was before it was
# brought in line with the thesis' Unity implementation (docs/reproduction.md).
add_ablation(
    "explorer-entropy-8",
    "ee8-ablate-sensor",
    "grid sensor with one ray per cell centre (small objects vanish beyond ~8-12 m)",
    env_overrides=(("grid_sampling", "centre"),),
)
add_ablation(
    "explorer-entropy-8",
    "ee8-ablate-voxel-set",
    "every outer-shell voxel counts (not the Unity voxelizer's set)",
    env_overrides=(("voxel_set", "shell"),),
)
add_ablation(
    "explorer-entropy-8",
    "ee8-ablate-respawn",
    "no new goal when one is scanned (the 6 objects only)",
    env_overrides=(("respawn", False),),
)
add_ablation(
    "explorer-entropy-8",
    "ee8-unity-profile",
    "the Unity code's reward constants, paid per physics step as Unity did, 3 seeds",
    reward_profile="unity",
    seeds=3,
)
add_ablation(
    "explorer-entropy-8",
    "ee8-ablate-update-count",
    "ML-Agents' update count: a 10,240-sample buffer per update (2,930 updates in 30M steps)",
    train_args=("--buffer-size", "10240"),
)

# Not a mechanism but a training setup: train.py's "throughput" preset (8192 envs x T = 16,
# minibatch 4096, a quarter of the thesis' gradient steps per env step; 1.87x the thesis'
# settings on one H100, benchmarks/README.md). Three seeds, to set its learning at equal env
# steps beside the thesis' settings before anyone trains with it.
add_ablation(
    "explorer-entropy-8",
    "ee8-throughput",
    "train.py --preset throughput (8192 envs x 16 steps, minibatch 4096), 3 seeds",
    train_args=("--preset", "throughput"),
    seeds=3,
    num_envs=8192,
)

# The small island's voxel agent with all three mechanisms as they were before they followed the
# Unity code: the largest gap to the thesis (Table 4.9: 9.42 objects an episode) is there.
add_ablation(
    "small-voxel++100",
    "small-voxel++100-before",
    "centre-ray grid sensor, full-shell voxels and no respawn together (the earlier defaults)",
    env_overrides=(("grid_sampling", "centre"), ("voxel_set", "shell"), ("respawn", False)),
)


def tables() -> list[str]:
    """Every thesis table some row belongs to, in order."""
    found = {t for r in ROWS.values() if not r.ablation_of for t in r.tables}
    return sorted(found, key=lambda t: tuple(int(x) for x in t.split(".")))


def select(names: list[str]) -> list[Row]:
    """Rows by name or thesis table ("4.5": its rows; "ablations"; "all": every row), in the
    order given, each once. Rows that only show another row's result (``same_as``) bring that
    row instead.

    Raises:
        ValueError: an unknown name (listing the valid tables and rows).
    """
    out: dict[str, Row] = {}
    for name in names:
        if name == "all":
            picked = list(ROWS.values())
        elif name == "ablations":
            picked = [r for r in ROWS.values() if r.ablation_of]
        elif name in ROWS:
            picked = [ROWS[name]]
        elif name in tables():
            picked = [r for r in ROWS.values() if name in r.tables and not r.ablation_of]
        else:
            raise ValueError(
                f"unknown experiment row or table {name!r}; tables: {', '.join(tables())}, "
                f"'ablations', 'all'; rows: see `python -m octovox_jax.experiments list`"
            )
        for r in picked:
            r = ROWS[r.same_as] if r.same_as else r
            out.setdefault(r.name, r)
    return list(out.values())


def get_row(name: str) -> Row:
    """The registered row ``name``.

    Raises:
        ValueError: unknown row (listing the valid ones).
    """
    if name not in ROWS:
        raise ValueError(f"unknown experiment row {name!r}; valid: {', '.join(ROWS)}")
    return ROWS[name]
