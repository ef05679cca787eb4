"""The experiment rows: each a declarative training run (or a baseline) and the thesis' numbers.

A row is what one line of a thesis result table needs: the agent (a thesis run name), the scene,
the budget (the thesis trained every agent for 30M env steps, Appendix A.6.3), the number of
seeds, any setting that differs from the defaults (an ablation switches one mechanism), and the
numbers the thesis published for that line, so the report can put ours beside them.

The thesis' columns, as named here (values are per episode):
    episode_length_pct        "Episode Length %"
    objects_scanned           "(Average) Total Objects Scanned"
    objects_scanned_sd        its "Standard Deviation"
    leaves_visited            "Octree Leaf Nodes Visited"
    leaves_visited_pct        "Octree Leaf Nodes Visited %" (over 4000 / 500 / 62.5 leaves)
    visited_volume            "Visited Volume (m^3)" (the thesis' figure: leaves x leaf edge)
    f1                        "F1-score" (Table 4.5)
"""

from __future__ import annotations

import dataclasses
from typing import Any

THESIS_BUDGET = 30_000_000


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
        ablation_of: the row this one changes one mechanism of, if any.
        note: what the row tests.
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
    ablation_of: str | None = None
    note: str = ""

    @property
    def thesis_numbers(self) -> dict[str, float]:
        return dict(self.thesis)


def _rows() -> dict[str, Row]:
    rows = [
        Row(
            "explorer-entropy-8",
            "explorer-entropy-8",
            "4.5",
            eval_steps=(1000, 5000),
            thesis=(
                ("episode_length_pct", 88),
                ("objects_scanned", 1.96),
                ("f1", 0.30),
                ("visited_volume", 151),
            ),
            note="the proposed method",
        ),
        Row(
            "voxel-entropy++100-nospeed",
            "voxel-entropy++100-nospeed",
            "4.1",
            eval_steps=(1000, 5000),
            thesis=(
                ("episode_length_pct", 97),
                ("objects_scanned", 2.10),
                ("objects_scanned_sd", 0.20),
            ),
            note="best object-focused agent of Table 4.1",
        ),
        Row(
            "voxel++100-nospeed",
            "voxel++100-nospeed",
            "4.1",
            thesis=(
                ("episode_length_pct", 98),
                ("objects_scanned", 1.52),
                ("objects_scanned_sd", 0.24),
            ),
        ),
        Row(
            "blind-agent-voxel",
            "blind-agent-voxel",
            "4.2",
            thesis=(
                ("episode_length_pct", 99),
                ("objects_scanned", 0.33),
                ("objects_scanned_sd", 0.10),
            ),
            note="rewarded for voxels, sees nothing (Table 4.2)",
        ),
        Row(
            "octree-4",
            "octree-4",
            "4.3",
            thesis=(
                ("episode_length_pct", 92),
                ("leaves_visited", 87.16),
                ("leaves_visited_pct", 2.18),
                ("visited_volume", 348),
            ),
        ),
        Row(
            "random",
            "random",
            "4.2/4.4",
            baseline="random",
            seeds=1,
            total_steps=0,
            thesis=(
                ("episode_length_pct", 89),
                ("objects_scanned", 0.14),
                ("objects_scanned_sd", 0.15),
                ("leaves_visited", 0.01),
            ),
            note="uniform random actions (Tables 4.2 and 4.4 give 89 % and 100 % length)",
        ),
    ]
    return {r.name: r for r in rows}


ROWS: dict[str, Row] = _rows()


def add_ablation(base: str, name: str, note: str, train_args: tuple[str, ...] = (),
                 env_overrides: tuple[tuple[str, Any], ...] = ()) -> Row:  # fmt: skip
    """Register a one-seed row that changes one mechanism of ``base`` (returns it)."""
    b = ROWS[base]
    row = dataclasses.replace(
        b, name=name, seeds=1, eval_steps=(1000,), train_args=b.train_args + train_args,
        env_overrides=b.env_overrides + env_overrides, ablation_of=base, note=note, thesis=(),
    )  # fmt: skip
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
    "the Unity code's reward constants, paid per physics step as Unity did",
    train_args=("--reward-profile", "unity"),
)
add_ablation(
    "explorer-entropy-8",
    "ee8-ablate-update-count",
    "ML-Agents' update count: a 10,240-sample buffer per update (2,930 updates in 30M steps)",
    train_args=("--buffer-size", "10240"),
)


def get_row(name: str) -> Row:
    """The registered row ``name``.

    Raises:
        ValueError: unknown row (listing the valid ones).
    """
    if name not in ROWS:
        raise ValueError(f"unknown experiment row {name!r}; valid: {', '.join(ROWS)}")
    return ROWS[name]
