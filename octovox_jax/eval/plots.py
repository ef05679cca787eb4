"""Evaluation plots (host-only, matplotlib Agg): coverage over time and a top-down trajectory map.

``coverage.png``: the lower-half coverage of every episode (thin) and their mean (thick) over
simulated seconds, with the 10 % levels drawn and the mean curve's first crossing of each level
marked; for obj-goal a second panel shows the objects completed over time.

``map.png``: one episode (the rollout's trace episode) seen from above: the octree's leaf columns
coloured by the best state any leaf in the column reached (unknown, seen, scan point, visited), the
obstacles and walls, the objects' scanned (green) and unscanned (red) voxels, never-shown objects in
grey, and the trajectory coloured by time from the spawn (star). Voxels that can never be scanned
(the env marks them scanned from the start: pockets no line of sight reaches, voxels outside the
voxel set) are drawn pale and left out of the percentages, as the env leaves them out of
``voxels_scanned`` (``map_objects`` gives the numbers drawn).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from octovox_jax.eval.metrics import COVERAGE_LEVELS  # noqa: E402
from octovox_jax.maps import octree as octree_lib  # noqa: E402
from octovox_jax.scenes.bank import BOUNDARY, OBSTACLE, VOC_CLASSES  # noqa: E402

# Leaf-state colours, indexed by octree code (UNKNOWN .. VISITED).
LEAF_COLORS = ("#ffffff", "#cfe3f5", "#b4c8e6", "#f3d9a4", "#a6dba0")
LEAF_NAMES = ("unknown", "seen empty", "out of range", "scan point", "visited")


def plot_coverage(result: dict, path: str | Path) -> Path:
    """Coverage over time (see module docstring) as a PNG at ``path``."""
    roll = result["_rollout"]
    dt = result["decision_seconds"]
    cov = 100.0 * np.asarray(roll.log.coverage, np.float64)  # [T, E]
    t_len = cov.shape[0]
    t = np.arange(t_len + 1) * dt
    cov = np.concatenate([np.zeros((1, cov.shape[1])), cov], 0)
    mean = cov.mean(axis=1)
    obj = result["test"] == "obj-goal"
    fig, axes = plt.subplots(
        2 if obj else 1, 1, figsize=(9, 7 if obj else 5), dpi=110, squeeze=False, sharex=True
    )
    ax = axes[0, 0]
    ax.plot(t, cov, color="#9ecae1", lw=0.7, alpha=0.7)
    ax.plot(t, mean, color="#08519c", lw=2.2, label=f"mean of {cov.shape[1]} episodes")
    for lv in COVERAGE_LEVELS:
        pct = 100 * lv
        ax.axhline(pct, color="#bbbbbb", lw=0.6, ls="--", zorder=0)
        hit = np.flatnonzero(mean >= pct - 1e-4)
        if hit.size:
            ax.plot(t[hit[0]], pct, "o", color="#e6550d", ms=5, zorder=3)
            ax.annotate(
                f"{pct:.0f}%: {t[hit[0]]:.0f} s",
                (t[hit[0]], pct),
                xytext=(4, -10),
                textcoords="offset points",
                fontsize=7,
                color="#a63603",
            )
    ax.set_ylim(0, 102)
    ax.set_ylabel("lower-half coverage (%)")
    ax.set_title(
        f"{result['label']}: {result['test']} on {result['scene']} (agent {result['agent']})"
    )
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.2)
    if obj:
        ax2 = axes[1, 0]
        objs = np.concatenate([np.zeros((1, cov.shape[1])), np.asarray(roll.log.objects)], 0)
        ax2.plot(t, objs, color="#c7e9c0", lw=0.7, alpha=0.8)
        ax2.plot(t, objs.mean(axis=1), color="#006d2c", lw=2.2, label="mean objects completed")
        ax2.set_ylabel("objects completed")
        ax2.set_yticks(range(int(objs.max()) + 2))
        ax2.legend(loc="upper left", fontsize=8)
        ax2.grid(alpha=0.2)
    axes[-1, 0].set_xlabel("simulated time (s)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def map_objects(result: dict) -> list[dict]:
    """The objects of the trace episode as ``map.png`` draws them: per object slot with a class,
    ``number`` (slot + 1), ``label``, ``shown``, ``scanned`` and ``total`` (scannable voxels
    only) and ``pct``."""
    roll, env = result["_rollout"], result["_env"]
    trace = roll.trace
    layout = int(trace.layout)
    bank = env.bank
    cls = np.asarray(bank.obj_class[layout])
    valid = np.asarray(bank.vox_valid[layout])
    pre = np.asarray(env.unreachable[layout])
    scanned = np.asarray(trace.scanned)
    active = np.asarray(trace.active)
    done = np.asarray(trace.done_objects)
    reserve = np.asarray(env.reserve)
    out = []
    for k in np.flatnonzero(cls >= 0):
        can = valid[k] & ~pre[k]
        n_scanned, total = int((scanned[k] & can).sum()), int(can.sum())
        pct = 100.0 * n_scanned / total if total else 0.0
        out.append(
            {
                "slot": int(k),
                "number": int(k) + 1,
                "label": VOC_CLASSES[cls[k]],
                "shown": bool(active[k] or done[k] or not reserve[k]),
                "scanned": n_scanned,
                "total": total,
                "pct": pct,
            }
        )
    return out


def plot_map(result: dict, path: str | Path) -> Path:
    """Top-down map of the trace episode (see module docstring) as a PNG at ``path``."""
    fig = map_figure(result)
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def map_figure(result: dict) -> plt.Figure:
    """The figure of ``plot_map`` (not saved)."""
    roll, env = result["_rollout"], result["_env"]
    trace = roll.trace
    info = env.scene_info
    bank = env.bank
    layout = int(trace.layout)
    sx, sy, _ = info.size
    extent = (0, sx, 0, sy)
    fig, ax = plt.subplots(figsize=(8.5, 8), dpi=110)

    # Octree leaf columns: the best state reached by any leaf of the column (codes are ordered).
    leaf = np.asarray(trace.octree.leaf)
    cols = leaf.max(axis=2)
    lx, ly = leaf.shape[0] * env.octree_cfg.leaf, leaf.shape[1] * env.octree_cfg.leaf
    ax.imshow(
        cols.T,
        origin="lower",
        extent=(0, lx, 0, ly),
        cmap=ListedColormap(LEAF_COLORS),
        vmin=-0.5,
        vmax=len(LEAF_COLORS) - 0.5,
        interpolation="nearest",
    )
    # Leaf grid lines.
    edge = env.octree_cfg.leaf
    for x in np.arange(0, lx + 1e-6, edge):
        ax.axvline(x, color="#e6e6e6", lw=0.3, zorder=1)
    for y in np.arange(0, ly + 1e-6, edge):
        ax.axhline(y, color="#e6e6e6", lw=0.3, zorder=1)

    # Obstacles and walls from the layout's occupancy columns (one bank row, read on the host).
    occ = np.asarray(bank.occ[layout])
    p = info.pitch
    nx, ny, _ = occ.shape
    obst = (occ == OBSTACLE).any(axis=2)
    walls = (occ == BOUNDARY).any(axis=2)
    rgba = np.zeros((nx, ny, 4))
    rgba[obst] = (0.35, 0.3, 0.25, 0.85)
    rgba[walls] = (0.0, 0.0, 0.0, 1.0)
    ax.imshow(
        rgba.transpose(1, 0, 2),
        origin="lower",
        extent=(0, nx * p, 0, ny * p),
        interpolation="nearest",
        zorder=2,
    )

    # Objects: scanned voxels green, unscanned red, never-scannable ones pale, objects that never
    # appeared grey; the percentage is over the scannable voxels, as the env counts them.
    vox = np.asarray(bank.vox_pos[layout])
    valid = np.asarray(bank.vox_valid[layout])
    pre = np.asarray(env.unreachable[layout])
    scanned = np.asarray(trace.scanned)
    active = np.asarray(trace.active)
    centre = np.asarray(env.obj_centre[layout])
    ms = float(np.clip(2400.0 / sx, 2.0, 40.0))  # marker area (pt^2): bigger in smaller scenes
    for obj in map_objects(result):
        k = obj["slot"]
        can = valid[k] & ~pre[k]
        v, sc = vox[k][can], scanned[k][can]
        never = vox[k][valid[k] & pre[k]]
        ax.scatter(never[:, 0], never[:, 1], s=ms, color="#e5d8c8", marker="s", lw=0, zorder=3)
        if not active[k]:
            ax.scatter(v[:, 0], v[:, 1], s=ms, color="#999999", marker="s", lw=0, zorder=3)
        else:
            ax.scatter(v[~sc, 0], v[~sc, 1], s=ms, color="#d62728", marker="s", lw=0, zorder=3)
            ax.scatter(v[sc, 0], v[sc, 1], s=ms, color="#2ca02c", marker="s", lw=0, zorder=4)
        ax.annotate(
            f"{obj['number']}: {obj['label']} {obj['pct']:.0f}%",
            centre[k, :2],
            xytext=(7, 7),
            textcoords="offset points",
            fontsize=8,
            weight="bold",
            zorder=6,
        )

    # Trajectory (decision poses), coloured by simulated time.
    n = int(trace.steps)
    start = roll.start_pos[roll.trace_episode]
    pos = np.concatenate([start[None], np.asarray(roll.log.trace_pos)[:n]], 0)
    dt = result["decision_seconds"]
    if len(pos) > 1:
        seg = np.stack([pos[:-1, :2], pos[1:, :2]], axis=1)
        lc = LineCollection(seg, cmap="viridis", lw=1.4, zorder=5)
        lc.set_array(np.arange(len(seg)) * dt)
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, fraction=0.04, pad=0.02, label="simulated time (s)")
    ax.plot(*start[:2], marker="*", color="#ff7f0e", ms=14, mec="k", zorder=7)
    ax.plot(*pos[-1, :2], marker="X", color="#9467bd", ms=9, mec="k", zorder=7)

    known = 100.0 * float((leaf != octree_lib.UNKNOWN).mean())
    handles = [
        Patch(facecolor=c, edgecolor="#999999", label=nm)
        for c, nm in zip(LEAF_COLORS, LEAF_NAMES, strict=True)
    ]
    handles += [
        Patch(color="#2ca02c", label="scanned voxels"),
        Patch(color="#d62728", label="unscanned voxels"),
        Patch(color="#e5d8c8", label="voxels never scannable"),
        Patch(color="#999999", label="object never shown"),
        Patch(color=(0.35, 0.3, 0.25), label="obstacles"),
    ]
    ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.85)
    ax.set_xlim(*extent[:2])
    ax.set_ylim(*extent[2:])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{result['label']} on {result['scene']}, episode {roll.trace_episode} (layout {layout}): "
        f"{n} decisions ({n * dt:.0f} s), {known:.0f}% of leaves known",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


def plot_result(result: dict, out_dir: str | Path) -> list[Path]:
    """Both plots of one evaluation into ``out_dir``."""
    out = Path(out_dir)
    return [plot_coverage(result, out / "coverage.png"), plot_map(result, out / "map.png")]
