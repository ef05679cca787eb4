"""``train.py`` on the real env: a run stopped after half its updates and resumed ends with bitwise
the same parameters (and optimizer, ICM and env states) as the uninterrupted run, and the console
shows the in-depth episode metrics.

The proposed method (``explorer-entropy-8``: grid with voxel vision, octree, linger, pigeon,
S_LIN, Pathak ICM) on ``island-small`` with 4 layouts, 6-decision episodes (every update finishes
episodes), 4 envs and a 16-unit network, all through the command line's own flags. The three runs
share one process, so they share the compiled programs (``app.train`` caches env and trainer).
"""

from __future__ import annotations

import json

import numpy as np

from octovox_jax.app import train as cli
from octovox_jax.rl.checkpoint import list_checkpoints

UPDATES = 4
ARGV = [
    "--agent",
    "explorer-entropy-8",
    "--scene",
    "island-small",
    "--env-override",
    "num_layouts=4",
    "--env-override",
    "max_steps=6",
    "--num-envs",
    "4",
    "--rollout-length",
    "8",
    "--minibatch-size",
    "16",
    "--num-epochs",
    "2",
    "--hidden-units",
    "16",
    "--num-layers",
    "1",
    "--icm-encoding-size",
    "16",
    "--total-steps",
    str(4 * 8 * UPDATES),
    "--no-tensorboard",
]


def final_arrays(run) -> list[np.ndarray]:
    ckpt = list_checkpoints(run)[-1]
    assert ckpt.name == f"ckpt-{UPDATES:010d}"
    with np.load(ckpt / "state.npz") as npz:
        return [npz[k] for k in sorted(npz.files)]


def test_stopped_and_resumed_run_equals_the_uninterrupted_one_bitwise(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    lines = []
    assert cli.main([*ARGV, "--out", str(full)], log=lines.append) == 0
    half = ["--stop-after-updates", str(UPDATES // 2)]
    assert cli.main([*ARGV, "--out", str(part), *half], log=lines.append) == 0
    assert list_checkpoints(part)[-1].name == f"ckpt-{UPDATES // 2:010d}"
    assert cli.main([*ARGV, "--out", str(part), "--resume"], log=lines.append) == 0

    a, b = final_arrays(full), final_arrays(part)
    assert len(a) == len(b) > 50  # params, Adam moments, ICM, the whole batched env state
    assert all(x.dtype == y.dtype and np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    rows = [json.loads(x) for x in (part / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == list(range(1, UPDATES + 1))
    full_rows = [json.loads(x) for x in (full / "metrics.jsonl").read_text().splitlines()]
    assert rows == [
        {**r, "time/steps_per_s": rows[i]["time/steps_per_s"]} for i, r in enumerate(full_rows)
    ]

    # The console line carries the in-depth metrics of the episodes finished in each update.
    progress = [x for x in lines if x.startswith("update ")]
    assert len(progress) == 2 * UPDATES
    for label in ("return", "objects", "voxels", "leaves", "collisions", "ETA", "steps/s"):
        assert all(label in x for x in progress), (label, progress[-1])
    # The grid's value set is what the uint8 rollout buffer assumes (rl.storage): distance codes
    # in [0, 1] (boundary, obstacle) and 0/1 flags (voxel, object).
    ckpt = list_checkpoints(full)[-1]
    paths = [leaf["path"] for leaf in json.loads((ckpt / "meta.json").read_text())["leaves"]]
    index = paths.index(".env_state.obs['grid']")
    with np.load(ckpt / "state.npz") as npz:
        grid = npz[f"leaf_{index:05d}"]
    assert grid.shape == (4, 27, 60, 4) and grid.dtype == np.float32
    assert grid.min() >= 0.0 and grid.max() <= 1.0
    assert set(np.unique(grid[..., 2:])) <= {0.0, 1.0}
    assert len(np.unique(grid[..., :2])) > 50  # continuous distance codes
    config = json.loads((full / "config.json").read_text())
    assert config["env_config"]["agent"]["name"] == "explorer-entropy-8"
    assert config["env_config"]["num_layouts"] == 4 and config["reward_params"]["voxel_per_voxel"]
    assert config["observation_size"]["grid"] == [27, 60, 4]
