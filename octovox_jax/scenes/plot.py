"""Top-down PNG map of one layout of a scene bank (host-only, matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from octovox_jax.scenes.bank import (  # noqa: E402
    BOUNDARY,
    OBJECT0,
    OBSTACLE,
    VOC_CLASSES,
    SceneBank,
)


def plot_layout(bank: SceneBank, layout: int = 0, out: str | Path | None = None) -> Path:
    """Draw one layout seen from above and save it as a PNG.

    Walls are black, obstacles are shaded by their top height (max over each column), every object's
    shell voxels are dotted in their own colour and labelled with its number (slot + 1, as on the
    evaluation's ``map.png``) and class, and the spawn pose is an arrow along the drone's yaw.

    Args:
        bank: a scene bank.
        layout: layout index in [0, L).
        out: PNG path; ``<scene>-layout<layout>.png`` in the working directory by default.

    Returns:
        The path written.
    """
    info = bank.info
    if not 0 <= layout < info.num_layouts:
        raise ValueError(f"layout {layout} not in [0, {info.num_layouts})")
    out = Path(out) if out is not None else Path(f"{info.name}-layout{layout}.png")
    occ = np.asarray(bank.occ[layout])
    p = info.pitch
    nx, ny, nz = occ.shape
    extent = (0, nx * p, 0, ny * p)
    # Top height of obstacles per column: (k + 1) * pitch of the highest obstacle cell.
    obstacle = occ == OBSTACLE
    top = np.where(obstacle.any(axis=2), (nz - np.argmax(obstacle[:, :, ::-1], axis=2)) * p, np.nan)
    walls = (occ == BOUNDARY).any(axis=2)

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    ax.set_facecolor("#eef2e6")
    im = ax.imshow(
        top.T,
        origin="lower",
        extent=extent,
        cmap="YlOrBr",
        vmin=0,
        vmax=max(float(np.nanmax(top, initial=p)), p),
        interpolation="nearest",
    )
    ax.imshow(
        np.where(walls, 1.0, np.nan).T,
        origin="lower",
        extent=extent,
        cmap="gray_r",
        vmin=0,
        vmax=1,
        interpolation="nearest",
    )
    fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02, label="obstacle top height (m)")

    colors = plt.get_cmap("tab10")
    cls = np.asarray(bank.obj_class[layout])
    vox = np.asarray(bank.vox_pos[layout])
    valid = np.asarray(bank.vox_valid[layout])
    pos = np.asarray(bank.obj_pos[layout])
    near = 0.06 * max(nx, ny) * p  # labels of objects closer than this stack in rows
    placed: list[tuple[np.ndarray, int]] = []
    for k in np.flatnonzero(cls >= 0):
        c = colors(k % 10)
        # The object's world cells (any height), faint, under its shell voxels.
        cells = (occ == OBJECT0 + k).any(axis=2)
        rgba = np.zeros(cells.shape + (4,))
        rgba[cells] = (*c[:3], 0.35)
        ax.imshow(rgba.transpose(1, 0, 2), origin="lower", extent=extent, interpolation="nearest")
        v = vox[k][valid[k]]
        ax.scatter(v[:, 0], v[:, 1], s=1, color=c, marker="s", linewidths=0)
        taken = {r for q, r in placed if np.linalg.norm(q - pos[k, :2]) < near}
        row = min(set(range(len(placed) + 1)) - taken)
        placed.append((pos[k, :2], row))
        ax.annotate(
            f"{k + 1}: {VOC_CLASSES[cls[k]]}",
            pos[k, :2],
            xytext=(6, 6 - 13 * row),
            textcoords="offset points",
            color=c,
            fontsize=9,
            weight="bold",
        )

    s = np.asarray(bank.spawn_pos[layout])
    yaw = float(bank.spawn_yaw[layout])
    arrow = 0.04 * max(nx, ny) * p
    ax.annotate(
        "",
        xy=(s[0] + arrow * np.cos(yaw), s[1] + arrow * np.sin(yaw)),
        xytext=s[:2],
        arrowprops=dict(arrowstyle="-|>", color="red", lw=2),
    )
    ax.plot(s[0], s[1], "o", color="red", ms=4)
    ax.annotate(
        f"spawn z={s[2]:.1f} m",
        s[:2],
        xytext=(-8, -14),
        textcoords="offset points",
        color="red",
        fontsize=8,
        ha="right",
    )
    ax.set_xlim(0, nx * p)
    ax.set_ylim(0, ny * p)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{info.name}: layout {layout} of {info.num_layouts} (seed {info.seed}), pitch {p:g} m"
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
