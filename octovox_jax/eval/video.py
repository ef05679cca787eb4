"""A short video of an evaluation episode (host-only), written as an animated GIF (Pillow).

3-D view: the drone's MJCF model (``physics.model.build_spec``: ground and boundary walls) is
extended with visual-only geoms for the episode's layout: one box per occupancy column of
obstacles (from the ground up to the column's top), and one small cube per object voxel,
recoloured each frame from the trace episode's ``scan_step`` (red: unscanned, green: scanned;
objects not shown yet are hidden). The drone's pose is replayed from the logged trajectory and
seen by a chase camera, rendered offscreen by MuJoCo.

That needs an OpenGL library. Without a display, MuJoCo renders through EGL or OSMesa; the
context is opened here (whatever ``MUJOCO_GL`` said when mujoco was imported): ``MUJOCO_GL``'s
backend when it names one, else EGL, else OSMesa, whichever library is installed (PyOpenGL binds
one platform per process, so only the first one found is tried). On a bare Debian or Ubuntu
machine ``apt-get install -y libegl1 libgl1-mesa-dri`` gives Mesa's EGL (software rendering on a
CPU), ``libosmesa6`` gives OSMesa.

Without either, ``try_render`` falls back to an animated top-down map drawn with Pillow: the
obstacle and wall columns, the object voxels (red, green once scanned, hidden before their object
shows), the trajectory so far and the drone with its heading, one frame per decision sampled at
``fps``.
"""

from __future__ import annotations

import ctypes.util
import importlib
import math
import os
from pathlib import Path

import numpy as np

from octovox_jax.scenes.bank import BOUNDARY, OBSTACLE

UNSCANNED_RGBA = (0.84, 0.15, 0.16, 1.0)
SCANNED_RGBA = (0.17, 0.63, 0.17, 1.0)
HIDDEN_RGBA = (0.0, 0.0, 0.0, 0.0)
GL_BACKENDS = ("egl", "osmesa")  # tried in this order when MUJOCO_GL names none
GL_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}
GL_INSTALL = "apt-get install -y libegl1 libgl1-mesa-dri"
MAP_SIDE = 480  # pixels of the map's longer side


def build_video_model(env, trace):
    """The drone model plus the trace episode's obstacles and object voxels (visual only).

    Returns:
        (model, voxel_geom_ids i64[K, V] (-1 for padding), voxel object slot per geom).
    """
    import mujoco

    from octovox_jax.physics.model import build_spec

    info, bank = env.scene_info, env.bank
    layout = int(trace.layout)
    spec = build_spec(env.config.drone, info.size)
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    # A brighter headlight and a sun: the model's default lighting leaves the scene dark.
    spec.visual.headlight.ambient = [0.45, 0.45, 0.45]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    world = spec.worldbody
    sun = world.add_light()
    sun.pos = [info.size[0] / 2, info.size[1] / 2, 4 * info.size[2]]
    sun.dir = [0.3, 0.2, -1.0]
    sun.diffuse = [0.6, 0.6, 0.55]
    sun.castshadow = False
    occ = np.asarray(bank.occ[layout])
    p = info.pitch
    obst = occ == OBSTACLE
    cols = np.argwhere(obst.any(axis=2))
    nz = occ.shape[2]
    for i, j in cols:
        top = (nz - np.argmax(obst[i, j, ::-1])) * p
        g = world.add_geom()
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [p / 2, p / 2, top / 2]
        g.pos = [(i + 0.5) * p, (j + 0.5) * p, top / 2]
        g.rgba = [0.45, 0.4, 0.35, 1.0]
        g.contype = 0
        g.conaffinity = 0
    vox = np.asarray(bank.vox_pos[layout])
    valid = np.asarray(bank.vox_valid[layout])
    pitch = np.asarray(bank.asset_pitch)[np.asarray(bank.obj_asset[layout])]
    k_slots, v_max = valid.shape
    names = np.full((k_slots, v_max), "", dtype=object)
    for k in range(k_slots):
        for v in np.flatnonzero(valid[k]):
            g = world.add_geom()
            g.name = f"vox_{k}_{v}"
            g.type = mujoco.mjtGeom.mjGEOM_BOX
            half = 0.45 * float(pitch[k])
            g.size = [half, half, half]
            g.pos = vox[k, v].tolist()
            g.rgba = list(UNSCANNED_RGBA)
            g.contype = 0
            g.conaffinity = 0
            names[k, v] = g.name
    # A nose on the drone so its heading shows.
    body = spec.body("drone")
    nose = body.add_geom()
    nose.type = mujoco.mjtGeom.mjGEOM_BOX
    nose.size = [0.25, 0.08, 0.08]
    nose.pos = [0.55, 0.0, 0.0]
    nose.rgba = [1.0, 0.5, 0.05, 1.0]
    nose.contype = 0
    nose.conaffinity = 0
    nose.mass = 1e-6
    model = spec.compile()
    ids = np.full((k_slots, v_max), -1, np.int64)
    for k in range(k_slots):
        for v in np.flatnonzero(valid[k]):
            ids[k, v] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, names[k, v])
    return model, ids


class Replay:
    """The trace episode's poses and object states, decision by decision (both views)."""

    def __init__(self, result: dict, seconds: float, fps: int):
        roll, env = result["_rollout"], result["_env"]
        self.env, self.trace = env, roll.trace
        self.dt = result["decision_seconds"]
        n_dec = int(self.trace.steps)
        self.stride = max(1, int(round(1.0 / (fps * self.dt))))
        self.fps = fps
        self.last = min(n_dec, int(math.ceil(seconds / self.dt)))
        start = roll.start_pos[roll.trace_episode]
        self.pos = np.concatenate([start[None], np.asarray(roll.log.trace_pos)[:n_dec]], 0)
        yaw0 = roll.start_yaw[roll.trace_episode]
        self.yaw = np.concatenate([[yaw0], np.asarray(roll.log.trace_yaw)[:n_dec]])
        self.layout = int(self.trace.layout)
        self.scan_step = np.asarray(roll.trace_scan_step)
        self.goal_times = np.asarray(self.trace.goal_times)
        self.present = np.asarray(env.bank.obj_class[self.layout]) >= 0
        self.sequential = env.scene_info.mode == "sequential"

    @property
    def decisions(self) -> range:
        """The decisions shown, one per frame."""
        return range(0, self.last + 1, self.stride)

    def shown(self, k: int, d: int) -> bool:
        """Whether object slot ``k`` is on view at decision ``d``."""
        shown = bool(self.present[k])
        if self.sequential:
            # Slot k appears once every earlier slot was completed (env sequential mode).
            earlier = self.goal_times[:k][self.present[:k]]
            shown = shown and bool(np.all((earlier >= 0) & (earlier <= d)))
        return shown

    def scanned(self, k: int, d: int) -> np.ndarray:
        """bool[V] of slot ``k``: which voxels were scanned by decision ``d``."""
        return (self.scan_step[k] >= 0) & (self.scan_step[k] <= d)


def _has_library(backend: str) -> bool:
    return ctypes.util.find_library(GL_LIBRARIES[backend]) is not None


def gl_context(width: int, height: int):
    """A current offscreen OpenGL context for MuJoCo (see the module docstring).

    Raises:
        RuntimeError: no backend's library is installed, or the first one found failed.
    """
    want = os.environ.get("MUJOCO_GL", "").strip().lower()
    names = [want] if want in ("egl", "osmesa", "glfw") else []
    names += [n for n in GL_BACKENDS if n not in names]
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if platform:  # PyOpenGL is (or will be) bound to this one
        names = [n for n in names if n == platform]
    found = [n for n in names if n == "glfw" or _has_library(n)]
    if not found:
        tried = ", ".join(f"{n} (lib{GL_LIBRARIES.get(n, n)})" for n in names) or platform
        raise RuntimeError(f"no OpenGL library for {tried}")
    name = found[0]
    try:
        module = importlib.import_module(f"mujoco.{name}")
        ctx = module.GLContext(width, height)
        ctx.make_current()
    except Exception as e:  # noqa: BLE001 - any failure here means "this backend does not work"
        raise RuntimeError(f"{name}: {_first_line(e)}") from e
    return ctx


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def render_frames(result: dict, seconds: float = 60.0, fps: int = 10, size=(480, 360)):
    """MuJoCo frames (u8[N, H, W, 3]) of the trace episode's first ``seconds`` simulated seconds.

    Raises:
        RuntimeError: no OpenGL backend (see ``gl_context``).
    """
    import mujoco

    rp = Replay(result, seconds, fps)
    model, ids = build_video_model(rp.env, rp.trace)
    data = mujoco.MjData(model)
    width, height = size
    ctx = gl_context(width, height)
    con = None
    try:
        con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 100)
        opt, pert = mujoco.MjvOption(), mujoco.MjvPerturb()
        rect = mujoco.MjrRect(0, 0, width, height)
        cam = mujoco.MjvCamera()
        cam.distance = 10.0
        cam.elevation = -25.0
        rgb = np.empty((height, width, 3), np.uint8)
        frames = []
        for d in rp.decisions:
            data.qpos[:3] = rp.pos[d]
            data.qpos[3] = rp.yaw[d]
            mujoco.mj_forward(model, data)
            for k in range(ids.shape[0]):
                sel = ids[k] >= 0
                done = rp.scanned(k, d)[sel]
                rgba = np.where(done[:, None], SCANNED_RGBA, UNSCANNED_RGBA)
                model.geom_rgba[ids[k][sel]] = rgba if rp.shown(k, d) else HIDDEN_RGBA
            cam.lookat[:] = rp.pos[d]
            cam.azimuth = math.degrees(rp.yaw[d])
            mujoco.mjv_updateScene(model, data, opt, pert, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
            mujoco.mjr_render(rect, scene, con)
            mujoco.mjr_readPixels(rgb, None, rect, con)
            frames.append(np.flipud(rgb).copy())  # OpenGL's rows run bottom-up
    finally:
        if con is not None:
            con.free()
        ctx.free()
    return np.stack(frames), fps


def map_frames(result: dict, seconds: float = 60.0, fps: int = 10) -> tuple[np.ndarray, int]:
    """Top-down map frames (u8[N, H, W, 3], Pillow only) of the same replay as ``render_frames``."""
    from PIL import Image, ImageDraw

    rp = Replay(result, seconds, fps)
    env, bank = rp.env, rp.env.bank
    sx, sy = float(env.scene_info.size[0]), float(env.scene_info.size[1])
    scale = MAP_SIDE / max(sx, sy)  # pixels per metre
    width, height = max(1, round(sx * scale)), max(1, round(sy * scale))

    def px(x: float, y: float) -> tuple[float, float]:
        return x * scale, height - y * scale  # y up

    occ = np.asarray(bank.occ[rp.layout])
    p = env.scene_info.pitch
    rgb = np.full((occ.shape[1], occ.shape[0], 3), 255, np.uint8)  # rows: y, columns: x
    rgb[(occ == OBSTACLE).any(axis=2).T] = (115, 100, 85)
    rgb[(occ == BOUNDARY).any(axis=2).T] = (0, 0, 0)
    cells = Image.fromarray(rgb[::-1]).resize(
        (max(1, round(occ.shape[0] * p * scale)), max(1, round(occ.shape[1] * p * scale))),
        Image.NEAREST,
    )
    base = Image.new("RGB", (width, height), (255, 255, 255))
    base.paste(cells, (0, height - cells.size[1]))
    vox = np.asarray(bank.vox_pos[rp.layout])
    valid = np.asarray(bank.vox_valid[rp.layout])
    half = max(1.0, 0.5 * float(np.asarray(bank.asset_pitch).min()) * scale)
    red = tuple(round(255 * c) for c in UNSCANNED_RGBA[:3])
    green = tuple(round(255 * c) for c in SCANNED_RGBA[:3])
    trail = [px(x, y) for x, y in rp.pos[:, :2]]
    frames = []
    for d in rp.decisions:
        img = base.copy()
        draw = ImageDraw.Draw(img)
        for k in np.flatnonzero(rp.present):
            if not rp.shown(k, d):
                continue
            done = rp.scanned(k, d)
            for v in np.flatnonzero(valid[k]):
                cx, cy = px(*vox[k, v, :2])
                fill = green if done[v] else red
                draw.rectangle((cx - half, cy - half, cx + half, cy + half), fill=fill)
        if d > 0:
            draw.line(trail[: d + 1], fill=(31, 119, 180), width=2)
        cx, cy = trail[d]
        r = max(3.0, 0.6 * scale)
        nose = px(
            rp.pos[d, 0] + 2.0 * math.cos(rp.yaw[d]), rp.pos[d, 1] + 2.0 * math.sin(rp.yaw[d])
        )
        draw.line((cx, cy, *nose), fill=(255, 127, 14), width=3)
        draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=(255, 127, 14), outline=(0, 0, 0))
        draw.rectangle((10, 10, 84, 26), fill=(255, 255, 255))
        draw.text((14, 12), f"t = {d * rp.dt:5.1f} s", fill=(0, 0, 0))
        frames.append(np.asarray(img))
    return np.stack(frames), fps


def write_gif(frames: np.ndarray, fps: int, path: str | Path) -> Path:
    """``frames`` (u8[N, H, W, 3]) as an animated GIF that loops."""
    from PIL import Image

    path = Path(path)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def try_render(
    result: dict, path: str | Path, seconds: float = 60.0, fps: int = 10, view: str = "auto"
) -> str:
    """Write the episode's GIF to ``path``; returns a one-line message (what was written, or why
    nothing was).

    Args:
        result: an evaluation result (``darpa.evaluate``) with its rollout.
        path: the GIF file.
        seconds: simulated seconds shown.
        fps: frames per simulated second.
        view: "3d" (MuJoCo only), "map" (the top-down map only) or "auto" (3-D, else the map).
    """
    if view not in ("auto", "3d", "map"):
        raise ValueError(f"unknown view {view!r}: expected auto, 3d or map")
    why = None
    if view != "map":
        try:
            frames, fps = render_frames(result, seconds, fps)
            kind = "3-D view"
        except Exception as e:  # noqa: BLE001 - any GL failure means "no backend here"
            why = _first_line(e)
            if view == "3d":
                return (
                    f"video skipped: no OpenGL backend for MuJoCo's offscreen renderer "
                    f"({why}; {GL_INSTALL}, or MUJOCO_GL=osmesa with libosmesa6)"
                )
    if view == "map" or why is not None:
        try:
            frames, fps = map_frames(result, seconds, fps)
        except Exception as e:  # noqa: BLE001 - the map is the last resort: report, don't raise
            return f"video skipped: the top-down map failed ({_first_line(e)})"
        kind = "top-down map"
        if why is not None:
            kind += f": no OpenGL for MuJoCo's 3-D view ({why}; {GL_INSTALL} gives it)"
    path = write_gif(frames, fps, path)
    return f"video: wrote {path} ({len(frames)} frames, {len(frames) / fps:.0f} s, {kind})"
