"""The simulated object detector (thesis §3.3.4), in place of the thesis' YOLO on a forward camera.

Works on the grid sensor's ray fan: a forward camera frustum (60 x 45 degrees by default) selects
fan cells; an object is detected when at least ``min_cells`` of its cells are visible in it. The
reported class is right with probability
``p = clip(p_near - dist_slope * max(0, d - d_near) - hidden_slope * h, p_floor, 1)`` (d the mean
distance of the visible cells, h the hidden fraction), otherwise a confusable VOC class from a fixed
confusion table, which gives the label flicker semantic curiosity and entropy feed on. The hidden
fraction counts cells outside the frustum exactly and estimates occluded ones from the object's
occlusion border: ``hidden = (n_total - n_visible + n_occluded) / (n_total + n_occluded)``.
docs/semantics.md explains the estimate.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from octovox_jax.scenes.bank import VOC_CLASSES

# Confusable classes per VOC class, with relative weights (rows are normalized). Groups follow
# appearance: large vehicles, farm animals, pets, two-wheelers, furniture, thin upright things.
VOC_CONFUSION: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = (
    ("aeroplane", (("bird", 0.6), ("boat", 0.4))),
    ("bicycle", (("motorbike", 1.0),)),
    ("bird", (("aeroplane", 0.7), ("cat", 0.3))),
    ("boat", (("car", 0.5), ("aeroplane", 0.5))),
    ("bottle", (("pottedplant", 0.5), ("tvmonitor", 0.5))),
    ("bus", (("car", 0.6), ("train", 0.4))),
    ("car", (("bus", 0.6), ("train", 0.4))),
    ("cat", (("dog", 1.0),)),
    ("chair", (("sofa", 0.6), ("diningtable", 0.4))),
    ("cow", (("horse", 0.5), ("sheep", 0.5))),
    ("diningtable", (("chair", 0.6), ("sofa", 0.4))),
    ("dog", (("cat", 0.6), ("sheep", 0.4))),
    ("horse", (("cow", 0.6), ("sheep", 0.4))),
    ("motorbike", (("bicycle", 1.0),)),
    ("person", (("pottedplant", 0.5), ("bottle", 0.25), ("chair", 0.25))),
    ("pottedplant", (("bottle", 0.5), ("person", 0.5))),
    ("sheep", (("cow", 0.5), ("horse", 0.3), ("dog", 0.2))),
    ("sofa", (("chair", 0.6), ("diningtable", 0.4))),
    ("train", (("bus", 0.6), ("car", 0.4))),
    ("tvmonitor", (("diningtable", 0.5), ("chair", 0.5))),
)


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """Simulated detector settings.

    Attributes:
        fov_h_deg: horizontal camera field of view (degrees), centred on the heading.
        fov_v_deg: vertical camera field of view (degrees), centred on the horizon.
        max_range: metres; fan cells farther than this are not seen by the camera.
        min_cells: visible fan cells an object needs to be detected.
        confusion: if False the detector is perfect: every object in view is reported with its
            true class.
        p_near: probability of the right label for an unhidden object at ``d_near`` or closer.
        d_near: metres within which distance does not lower the probability.
        dist_slope: probability lost per metre beyond ``d_near``.
        hidden_slope: probability lost for a fully hidden object (times the hidden fraction).
        p_floor: lowest probability of the right label.
        occluder_margin: metres a neighbour's hit must be nearer than the object's cell to count
            as an occluder (so the object's own curved surface is not taken for one).
        wrap_lon: the fan covers 360 degrees of longitude (the first and last columns are
            neighbours). False for a camera-only fan such as ``smallcam``.
        table: confusable classes and weights per class (``VOC_CONFUSION``).
    """

    fov_h_deg: float = 60.0
    fov_v_deg: float = 45.0
    max_range: float = math.inf
    min_cells: int = 2
    confusion: bool = True
    p_near: float = 0.95
    d_near: float = 2.0
    dist_slope: float = 0.04
    hidden_slope: float = 0.5
    p_floor: float = 0.1
    occluder_margin: float = 0.5
    wrap_lon: bool = True
    table: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = VOC_CONFUSION

    def __post_init__(self):
        if not (0 < self.fov_h_deg <= 360 and 0 < self.fov_v_deg <= 180):
            raise ValueError(f"bad field of view {self.fov_h_deg} x {self.fov_v_deg}")
        if self.min_cells < 1:
            raise ValueError(f"min_cells must be >= 1, got {self.min_cells}")
        if not 0.0 <= self.p_floor <= self.p_near <= 1.0:
            raise ValueError("need 0 <= p_floor <= p_near <= 1")
        names = set(VOC_CLASSES)
        for cls, row in self.table:
            bad = {cls} - names | {c for c, _ in row} - names
            if bad:
                raise ValueError(f"unknown VOC classes in the confusion table: {sorted(bad)}")
            if any(w < 0 for _, w in row) or any(c == cls for c, _ in row):
                raise ValueError(f"confusion row of {cls!r}: weights >= 0, no self-confusion")


def confusion_matrix(cfg: DetectorConfig) -> np.ndarray:
    """Row-stochastic confusion table (host NumPy): P(reported = j | true = i, label wrong).

    Returns:
        f32[20, 20], zero diagonal; a class without a row has an all-zero row (never mislabelled).
    """
    c = len(VOC_CLASSES)
    m = np.zeros((c, c), np.float64)
    for cls, row in cfg.table:
        i = VOC_CLASSES.index(cls)
        for other, w in row:
            m[i, VOC_CLASSES.index(other)] += w
    s = m.sum(axis=1, keepdims=True)
    return np.divide(m, s, out=np.zeros_like(m), where=s > 0).astype(np.float32)


@struct.dataclass
class Detections:
    """One decision's detections, per object slot (K slots)."""

    detected: jax.Array  # bool[K] the object is detected this decision
    label: jax.Array  # int32[K] reported VOC class id, -1 where not detected
    count: jax.Array  # int32[] number of detections


@struct.dataclass
class Visibility:
    """How much of each object slot the camera sees (K slots)."""

    visible: jax.Array  # int32[K] fan cells of the object inside the frustum and range
    total: jax.Array  # int32[K] fan cells of the object anywhere in the fan
    occluded: jax.Array  # int32[K] occlusion-border pairs (estimated cells behind occluders)
    hidden: jax.Array  # float32[K] hidden fraction in [0, 1] (1 for an unseen object)
    dist: jax.Array  # float32[K] mean distance of the visible cells (metres; 0 if none)


def _wrap(a: jax.Array) -> jax.Array:
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def _neighbours(a: jax.Array, fill, wrap_lon: bool) -> list[tuple[jax.Array, jax.Array]]:
    """The 4-neighbour values of every cell of a [n_lat, n_lon] grid, with an 'exists' mask."""
    out = []
    n_lat, n_lon = a.shape
    ones = jnp.ones(a.shape, bool)
    for axis, step in ((0, 1), (0, -1), (1, 1), (1, -1)):
        if axis == 1 and wrap_lon:
            out.append((jnp.roll(a, step, axis=1), ones))
            continue
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 0) if step == 1 else (0, 1)
        sl = [slice(None), slice(None)]
        n = a.shape[axis]
        sl[axis] = slice(0, n) if step == 1 else slice(1, n + 1)
        vals = jnp.pad(a, pad, constant_values=fill)[tuple(sl)]
        exists = jnp.pad(ones, pad, constant_values=False)[tuple(sl)]
        out.append((vals, exists))
    return out


def _static_window(lon, lat, shape, cfg: DetectorConfig):
    """The camera frustum's cells and their 4 neighbours as static flat indices, when the fan's
    angles are known at trace time (they are a fixed table in the env); None otherwise.

    Returns:
        (cells int[W], neighbours int[4, W], exists bool[4, W]) or None.
    """
    try:
        lon_np, lat_np = np.asarray(lon, np.float64), np.asarray(lat, np.float64)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    n_lat, n_lon = shape
    wrapped = (lon_np + np.pi) % (2 * np.pi) - np.pi
    in_fov = (np.abs(wrapped)[None, :] <= math.radians(cfg.fov_h_deg) / 2) & (
        np.abs(lat_np)[:, None] <= math.radians(cfg.fov_v_deg) / 2
    )
    rows, cols = np.nonzero(in_fov)
    nbs, exists = [], []
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        r, c = rows + dr, cols + dc
        ok = (r >= 0) & (r < n_lat)
        if cfg.wrap_lon:
            c = c % n_lon
        else:
            ok &= (c >= 0) & (c < n_lon)
        nbs.append(np.where(ok, np.clip(r, 0, n_lat - 1) * n_lon + np.clip(c, 0, n_lon - 1), 0))
        exists.append(ok)
    return rows * n_lon + cols, np.stack(nbs), np.stack(exists)


def _occluders(obj_c, dist_c, nb_obj, nb_dist, nb_ok, cfg: DetectorConfig):
    """Per cell, how many 4-neighbours show something else nearer (an occlusion border)."""
    nearer = (nb_dist > 0.0) & (nb_dist < dist_c - cfg.occluder_margin)
    return jnp.sum(nb_ok & (nb_obj != obj_c) & nearer, axis=0, dtype=jnp.int32)


def _window_counts(obj, dist, num_slots: int, cfg: DetectorConfig, cells, nbs, exists):
    """Per-slot counts from the frustum's cells only (a few percent of the fan), with one-hot
    sums over the slots instead of scatters (XLA CPU runs a scatter serially per element); only
    the objects' total cells over the whole fan are one scatter-add."""
    flat_o, flat_d = obj.reshape(-1), dist.reshape(-1)
    o_w, d_w = flat_o[cells], flat_d[cells]
    vis = (o_w >= 0) & (o_w < num_slots) & (d_w <= cfg.max_range)
    occ = _occluders(o_w, d_w, flat_o[nbs], jnp.where(exists, flat_d[nbs], jnp.inf), exists, cfg)
    slots = jnp.arange(num_slots, dtype=jnp.int32)
    mine = vis[None, :] & (o_w[None, :] == slots[:, None])  # [K, W]
    visible = jnp.sum(mine, axis=1, dtype=jnp.int32)
    occluded = jnp.sum(jnp.where(mine, occ[None, :], 0), axis=1, dtype=jnp.int32)
    dsum = jnp.sum(jnp.where(mine, d_w[None, :], 0.0), axis=1)
    # The whole fan's cells per slot: here one scatter-add of ones beats the one-hot sum, which
    # XLA CPU writes out as an int32 [K, n_lat * n_lon] array before reducing it (3.5x the time).
    ids = jnp.where((flat_o >= 0) & (flat_o < num_slots), flat_o, num_slots)
    total = jnp.zeros(num_slots + 1, jnp.int32).at[ids].add(1)[:num_slots]
    return visible, total, occluded, dsum


def _full_counts(obj, dist, lon, lat, num_slots: int, cfg: DetectorConfig):
    """Per-slot counts over the whole fan (angles only known at run time)."""
    in_fov = (jnp.abs(_wrap(jnp.asarray(lon)))[None, :] <= math.radians(cfg.fov_h_deg) / 2) & (
        jnp.abs(jnp.asarray(lat))[:, None] <= math.radians(cfg.fov_v_deg) / 2
    )
    has = (obj >= 0) & (obj < num_slots)
    vis = in_fov & has & (dist <= cfg.max_range)
    pairs = list(
        zip(
            _neighbours(obj, -1, cfg.wrap_lon),
            _neighbours(dist, jnp.inf, cfg.wrap_lon),
            strict=True,
        )
    )
    occ = _occluders(
        obj,
        dist,
        jnp.stack([o for (o, _), _ in pairs]),
        jnp.stack([d for _, (d, _) in pairs]),
        jnp.stack([ok for (_, ok), _ in pairs]),
        cfg,
    )
    ids = jnp.where(has, obj, num_slots).reshape(-1)

    def per_slot(x):
        return jax.ops.segment_sum(x.reshape(-1), ids, num_segments=num_slots + 1)[:num_slots]

    visible = per_slot(vis.astype(jnp.int32))
    total = per_slot(has.astype(jnp.int32))
    occluded = per_slot(jnp.where(vis, occ, 0))
    dsum = per_slot(jnp.where(vis, dist, 0.0))
    return visible, total, occluded, dsum


def object_visibility(
    obj: jax.Array,
    dist: jax.Array,
    lon: jax.Array,
    lat: jax.Array,
    num_slots: int,
    cfg: DetectorConfig,
    full_cells: jax.Array | None = None,
) -> Visibility:
    """Per-object visible cells, hidden fraction and distance in the camera frustum.

    Args:
        obj: i32[n_lat, n_lon] object slot hit by each fan ray, -1 for none.
        dist: f32[n_lat, n_lon] distance of each ray's first hit, metres. A ray that hit nothing
            must read at least the fan's range (or inf, or 0 for "no reading"): the occlusion
            estimate takes a nearer positive reading next to an object for an occluder.
        lon: f32[n_lon] ray longitudes relative to the heading (radians, 0 = forward, + = left).
        lat: f32[n_lat] ray latitudes (radians, 0 = horizon).
        num_slots: K, the number of object slots (static).
        cfg: detector config.
        full_cells: optional f32[K] unoccluded footprint of each object in fan cells; replaces
            the occlusion-border estimate: ``hidden = 1 - visible / max(full_cells, visible)``.

    Returns:
        A ``Visibility`` of K slots.
    """
    obj = jnp.asarray(obj, jnp.int32)
    dist = jnp.asarray(dist, jnp.float32)
    window = _static_window(lon, lat, obj.shape, cfg)
    if window is not None:
        visible, total, occluded, dsum = _window_counts(obj, dist, num_slots, cfg, *window)
    else:
        visible, total, occluded, dsum = _full_counts(obj, dist, lon, lat, num_slots, cfg)
    mean_d = dsum / jnp.maximum(visible, 1)
    if full_cells is None:
        denom = total + occluded
        hidden = jnp.where(denom > 0, (denom - visible) / jnp.maximum(denom, 1), 1.0)
    else:
        full = jnp.maximum(jnp.asarray(full_cells, jnp.float32), visible.astype(jnp.float32))
        hidden = jnp.where(full > 0, 1.0 - visible / jnp.maximum(full, 1e-9), 1.0)
    return Visibility(
        visible=visible,
        total=total,
        occluded=occluded,
        hidden=jnp.clip(hidden, 0.0, 1.0).astype(jnp.float32),
        dist=mean_d.astype(jnp.float32),
    )


def p_correct(
    dist: jax.Array,
    hidden: jax.Array,
    cfg: DetectorConfig,
    p_near: jax.Array | float | None = None,
) -> jax.Array:
    """Probability that the reported class is right (module docstring).

    Args:
        dist: f32[...] mean distance of the visible cells, metres.
        hidden: f32[...] hidden fraction in [0, 1].
        cfg: detector config.
        p_near: f32[] the probability near and unhidden (may be traced); None: ``cfg.p_near``.
    """
    if not cfg.confusion:
        return jnp.ones(jnp.shape(dist), jnp.float32)
    p_near = cfg.p_near if p_near is None else p_near
    p = p_near - cfg.dist_slope * jnp.maximum(0.0, dist - cfg.d_near)
    p = p - cfg.hidden_slope * hidden
    return jnp.clip(p, cfg.p_floor, 1.0).astype(jnp.float32)


def detect(
    obj: jax.Array,
    dist: jax.Array,
    lon: jax.Array,
    lat: jax.Array,
    obj_class: jax.Array,
    key: jax.Array,
    cfg: DetectorConfig,
    full_cells: jax.Array | None = None,
    p_near: jax.Array | float | None = None,
) -> Detections:
    """Run the simulated detector on one decision's grid-sensor fan.

    Args:
        obj: i32[n_lat, n_lon] object slot hit by each ray, -1 for none.
        dist: f32[n_lat, n_lon] first-hit distance of each ray, metres.
        lon: f32[n_lon] ray longitudes relative to the heading, radians.
        lat: f32[n_lat] ray latitudes, radians.
        obj_class: i32[K] true VOC class per slot, -1 for an empty slot.
        key: PRNG key for this decision.
        cfg: detector config.
        full_cells: optional f32[K] unoccluded footprints (``object_visibility``).
        p_near: f32[] ``p_correct``'s probability near and unhidden (may be traced); None:
            ``cfg.p_near``.

    Returns:
        ``Detections``: an object is detected when at least ``min_cells`` of its cells are
        visible; its label is its true class with probability ``p_correct``, otherwise a class
        drawn from its confusion row. With ``cfg.confusion`` off the labels are the true classes.
    """
    obj_class = jnp.asarray(obj_class, jnp.int32)
    k = obj_class.shape[0]
    v = object_visibility(obj, dist, lon, lat, k, cfg, full_cells)
    detected = (v.visible >= cfg.min_cells) & (obj_class >= 0)
    true = jnp.maximum(obj_class, 0)
    if cfg.confusion:
        conf = jnp.asarray(confusion_matrix(cfg))
        rows = conf[true]  # [K, 20]
        k_ok, k_lab = jax.random.split(key)
        right = jax.random.uniform(k_ok, (k,)) < p_correct(v.dist, v.hidden, cfg, p_near)
        logits = jnp.where(rows > 0, jnp.log(jnp.where(rows > 0, rows, 1.0)), -jnp.inf)
        other = jax.random.categorical(k_lab, logits, axis=-1).astype(jnp.int32)
        can_confuse = jnp.any(rows > 0, axis=-1)
        label = jnp.where(right | ~can_confuse, true, other)
    else:
        label = true
    label = jnp.where(detected, label, -1).astype(jnp.int32)
    return Detections(detected=detected, label=label, count=jnp.sum(detected, dtype=jnp.int32))
