"""Hand-made scene banks for the sensor tests and benchmarks (host-only NumPy).

They follow the bank contract of ``octovox_jax.scenes.bank`` exactly but need nothing from the
scene builder: boundary walls round the volume, random box stones (code 2), and objects of interest
made of analytic voxel shells (a hollow box and a hollow ellipsoid), with random positions and yaws.
"""

from __future__ import annotations

import numpy as np

from octovox_jax.scenes.bank import BOUNDARY, OBJECT0, OBSTACLE, SceneBank, SceneInfo


def _shell(solid: np.ndarray) -> np.ndarray:
    """Cells of a solid that have an empty (or out-of-grid) 6-neighbour: its surface shell."""
    pad = np.pad(solid, 1)
    inner = solid.copy()
    for axis in range(3):
        for step in (-1, 1):
            inner &= np.roll(pad, step, axis=axis)[1:-1, 1:-1, 1:-1]
    return solid & ~inner


def make_assets(grid_size: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two shell assets, 16 voxels along the longest axis.

    Asset 0 is a hollow 4 x 2 x 1.5 m box (a car's bounding shape), asset 1 a hollow ellipsoid with
    radii 1.5, 1.0, 1.0 m. Local origin: bottom centre of the asset.

    Returns:
        (asset_grid int32[A, G, G, G] voxel index or -1, asset_origin float32[A, 3],
        asset_pitch float32[A]).
    """
    g = grid_size
    idx = np.indices((g, g, g)).transpose(1, 2, 3, 0) + 0.5  # cell centres in cell units
    solids, origins, pitches = [], [], []

    pitch = 4.0 / 16
    size = np.array([4.0, 2.0, 1.5])
    n = np.round(size / pitch).astype(int)
    solid = np.zeros((g, g, g), bool)
    solid[: n[0], : n[1], : n[2]] = True
    solids.append(solid)
    origins.append([-size[0] / 2, -size[1] / 2, 0.0])
    pitches.append(pitch)

    pitch = 3.0 / 16
    radii = np.array([1.5, 1.0, 1.0])
    centre = radii  # local position of the ellipsoid centre relative to the grid corner
    rel = (idx * pitch - centre) / radii
    solids.append(np.sum(rel * rel, axis=-1) <= 1.0)
    origins.append([-radii[0], -radii[1], 0.0])
    pitches.append(pitch)

    grids = []
    for solid in solids:
        shell = _shell(solid)
        grid = np.full((g, g, g), -1, np.int32)
        grid[shell] = np.arange(int(shell.sum()), dtype=np.int32)
        grids.append(grid)
    return (
        np.stack(grids),
        np.asarray(origins, np.float32),
        np.asarray(pitches, np.float32),
    )


def _local_to_world(local: np.ndarray, pos: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = local[..., 0], local[..., 1]
    return np.stack([c * x - s * y, s * x + c * y, local[..., 2]], -1) + pos


def make_synthetic_bank(
    grid_shape: tuple[int, int, int] = (32, 32, 16),
    pitch: float = 1.0,
    num_layouts: int = 4,
    num_stones: int = 6,
    num_objects: int = 3,
    max_objects: int | None = None,
    stone_size: tuple[int, int] = (1, 4),
    stone_height: tuple[int, int] = (1, 5),
    sensor_radius: float = 8.0,
    seed: int = 0,
    name: str = "synthetic",
) -> SceneBank:
    """A random bank of box stones and shell objects inside boundary walls.

    Args:
        grid_shape: (NX, NY, NZ) world cells.
        pitch: world cell edge in metres.
        num_layouts: L.
        num_stones: box stones per layout (code 2), footprint ``stone_size`` cells, height
            ``stone_height`` cells (inclusive ranges).
        num_objects: objects placed per layout (alternating the two assets).
        max_objects: K slots (>= num_objects; extra slots stay empty, class -1).
        stone_size: (min, max) stone footprint edge in cells.
        stone_height: (min, max) stone height in cells.
        sensor_radius: grid-sensor range for SceneInfo.
        seed: NumPy seed.
        name: SceneInfo name.

    Returns:
        SceneBank with NumPy arrays.
    """
    rng = np.random.default_rng(seed)
    nx, ny, nz = grid_shape
    k_slots = max_objects or num_objects
    asset_grid, asset_origin, asset_pitch = make_assets()
    g = asset_grid.shape[1]
    n_vox = [int((asset_grid[a] >= 0).sum()) for a in range(len(asset_grid))]
    v_max = max(n_vox)
    size = np.array(grid_shape, np.float64) * pitch

    occ = np.zeros((num_layouts, nx, ny, nz), np.uint8)
    obj_class = np.full((num_layouts, k_slots), -1, np.int32)
    obj_asset = np.zeros((num_layouts, k_slots), np.int32)
    obj_pos = np.zeros((num_layouts, k_slots, 3), np.float32)
    obj_yaw = np.zeros((num_layouts, k_slots), np.float32)
    vox_pos = np.zeros((num_layouts, k_slots, v_max, 3), np.float32)
    vox_valid = np.zeros((num_layouts, k_slots, v_max), bool)
    spawn_pos = np.zeros((num_layouts, 3), np.float32)
    spawn_yaw = np.zeros(num_layouts, np.float32)
    classes = (6, 9)  # car, cow (VOC ids)

    for lay in range(num_layouts):
        grid = occ[lay]
        grid[0, :, :] = grid[-1, :, :] = grid[:, 0, :] = grid[:, -1, :] = BOUNDARY
        footprints = []
        for k in range(num_objects):
            a = k % len(asset_grid)
            for _ in range(100):
                pos = np.array(
                    [
                        rng.uniform(4 * pitch, size[0] - 4 * pitch),
                        rng.uniform(4 * pitch, size[1] - 4 * pitch),
                        rng.uniform(0.0, 1.0) * pitch,
                    ],
                )
                if all(np.linalg.norm(pos[:2] - q) > 5.0 for q in footprints):
                    break
            footprints.append(pos[:2])
            yaw = rng.uniform(-np.pi, np.pi)
            obj_class[lay, k], obj_asset[lay, k] = classes[a], a
            obj_pos[lay, k], obj_yaw[lay, k] = pos, yaw
            cells = np.argwhere(asset_grid[a] >= 0)
            order = asset_grid[a][tuple(cells.T)]
            centres = asset_origin[a] + (cells + 0.5) * asset_pitch[a]
            vox_pos[lay, k, order] = _local_to_world(centres, pos, yaw)
            vox_valid[lay, k, order] = True
            # Cells holding any part of the object's solid (shell plus its hollow inside): every
            # world cell touched by the axis-aligned box of a rotated voxel cube (cube < one cell).
            solid = np.argwhere(_fill(asset_grid[a] >= 0))
            centres = _local_to_world(asset_origin[a] + (solid + 0.5) * asset_pitch[a], pos, yaw)
            half = asset_pitch[a] * (abs(np.cos(yaw)) + abs(np.sin(yaw))) / 2
            half = np.array([half, half, asset_pitch[a] / 2]) * (1 - 1e-6)
            for sx in (-1, 1):
                for sy in (-1, 1):
                    for sz in (-1, 1):
                        p = centres + np.array([sx, sy, sz]) * half
                        ijk = np.clip(np.floor(p / pitch).astype(int), 0, np.array(grid_shape) - 1)
                        grid[tuple(ijk.T)] = OBJECT0 + k
        for _ in range(num_stones):
            for _ in range(100):
                w = rng.integers(stone_size[0], stone_size[1] + 1, size=2)
                h = rng.integers(stone_height[0], stone_height[1] + 1)
                i = rng.integers(1, nx - 1 - w[0])
                j = rng.integers(1, ny - 1 - w[1])
                block = grid[i : i + w[0], j : j + w[1], :h]
                if not (block >= OBJECT0).any():
                    block[...] = OBSTACLE
                    break
        for _ in range(1000):
            p = rng.uniform([1, 1, 1], [nx - 1, ny - 1, min(nz - 1, 6)]) * pitch
            if grid[tuple(np.floor(p / pitch).astype(int))] == 0:
                break
        spawn_pos[lay], spawn_yaw[lay] = p, rng.uniform(-np.pi, np.pi)

    info = SceneInfo(
        name=name,
        size=tuple(float(x) for x in size),
        pitch=float(pitch),
        grid_shape=tuple(int(x) for x in grid_shape),
        num_layouts=num_layouts,
        max_objects=k_slots,
        max_voxels=v_max,
        asset_grid_size=g,
        sensor_radius=float(sensor_radius),
        seed=seed,
    )
    return SceneBank(
        occ=occ,
        obj_class=obj_class,
        obj_asset=obj_asset,
        obj_pos=obj_pos,
        obj_yaw=obj_yaw,
        vox_pos=vox_pos,
        vox_valid=vox_valid,
        spawn_pos=spawn_pos,
        spawn_yaw=spawn_yaw,
        asset_grid=asset_grid,
        asset_origin=asset_origin,
        asset_pitch=asset_pitch,
        info=info,
    )


def _fill(shell: np.ndarray) -> np.ndarray:
    """The shell plus the cells it encloses (those not 6-connected to the grid's outside)."""
    from scipy import ndimage

    outside = ~shell
    labels, _ = ndimage.label(np.pad(outside, 1, constant_values=True))
    outer = labels[1:-1, 1:-1, 1:-1] == labels[0, 0, 0]
    return ~outer


def free_poses(
    bank: SceneBank, num: int, seed: int = 0, z_range: tuple[float, float] = (1.0, 8.0)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random drone poses in free cells (at least one cell from anything), for tests and benchmarks.

    Returns:
        (layout int32[num], pos float32[num, 3], yaw float32[num]).
    """
    rng = np.random.default_rng(seed)
    info = bank.info
    occ = np.asarray(bank.occ)
    hi = np.array(info.size) - info.pitch
    z_hi = min(z_range[1], hi[2])
    layouts = np.zeros(num, np.int32)
    pos = np.zeros((num, 3), np.float32)
    for n in range(num):
        lay = rng.integers(info.num_layouts)
        while True:
            p = rng.uniform([info.pitch, info.pitch, z_range[0]], [hi[0], hi[1], z_hi])
            c = np.floor(p / info.pitch).astype(int)
            lo, up = np.maximum(c - 1, 0), c + 2
            if not occ[lay, lo[0] : up[0], lo[1] : up[1], lo[2] : up[2]].any():
                break
        layouts[n], pos[n] = lay, p
    return layouts, pos, rng.uniform(-np.pi, np.pi, num).astype(np.float32)


def object_view_poses(
    bank: SceneBank, num: int, seed: int = 0, standoff: tuple[float, float] = (1.0, 3.0)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random drone poses near a random object, facing it, in free cells (scanner tests/benchmarks).

    The drone stands ``standoff`` metres (uniform) beyond the object's horizontal radius from its
    centre, at a height within the object's extent (at least 1 m), yawed toward the centre.

    Returns:
        (layout int32[num], pos float32[num, 3], yaw float32[num]).
    """
    rng = np.random.default_rng(seed)
    info = bank.info
    occ = np.asarray(bank.occ)
    cls = np.asarray(bank.obj_class)
    vox = np.asarray(bank.vox_pos)
    valid = np.asarray(bank.vox_valid)
    hi = np.array(info.size) - 1.5 * info.pitch
    layouts = np.zeros(num, np.int32)
    pos = np.zeros((num, 3), np.float32)
    yaw = np.zeros(num, np.float32)
    n = 0
    while n < num:
        lay = rng.integers(info.num_layouts)
        k = rng.choice(np.flatnonzero(cls[lay] >= 0))
        pts = vox[lay, k][valid[lay, k]]
        centre = pts.mean(0)
        radius = np.linalg.norm(pts[:, :2] - centre[:2], axis=1).max()
        ang = rng.uniform(-np.pi, np.pi)
        dist = radius + rng.uniform(*standoff)
        z = rng.uniform(max(1.0, pts[:, 2].min()), max(1.0, pts[:, 2].max()) + 0.5)
        p = np.array([centre[0] + dist * np.cos(ang), centre[1] + dist * np.sin(ang), z])
        if np.any(p < 1.5 * info.pitch) or np.any(p > hi):
            continue
        c = np.floor(p / info.pitch).astype(int)
        if occ[lay, c[0] - 1 : c[0] + 2, c[1] - 1 : c[1] + 2, c[2] - 1 : c[2] + 2].any():
            continue
        layouts[n], pos[n], yaw[n] = lay, p, ang + np.pi
        n += 1
    return layouts, pos, yaw
