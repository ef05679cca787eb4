"""Voxelization of asset meshes: exact surface cells, filled solid and the visible outer shell.

Surface cells are those whose box intersects a triangle (a separating-axis triangle/box test);
flood-filling the outside gives the solid, and the shell is the solid's part that touches the
outside (the voxels a scanner can see). ``voxel_set`` "shell" counts every shell voxel, "unity" the
thesis' Unity selection (``unity_selection``). Results are cached on disk (``$OCTOVOX_CACHE`` or
``~/.cache/octovox_jax``) under a hash of the mesh bytes and the settings. docs/scenes.md explains
the grid placement; docs/completion.md why the voxel set matters.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage

from octovox_jax.scenes import assets

# Bump when the voxelizer's output changes, so that old cache entries are not reused.
VOXELIZER_VERSION = 2


@dataclasses.dataclass(frozen=True)
class VoxelSettings:
    """How an asset grid is laid over a mesh.

    Attributes:
        resolution: G, cells along the longest axis (and along every axis of the grid).
        pad: relative enlargement of the pitch beyond longest extent / G.
        shift: grid offset in pitches along every axis (breaks ties with axis-aligned faces).
        eps: tolerance of the overlap test in cell units (closed boxes, touching counts).
    """

    resolution: int = 16
    pad: float = 1e-3
    shift: float = 1.414e-4
    eps: float = 1e-6


@dataclasses.dataclass(frozen=True, eq=False)
class AssetVoxels:
    """An asset voxelized in its local frame.

    Attributes:
        pitch: voxel edge in metres.
        origin: float64[3] local position of the grid's corner (the min corner of cell (0, 0, 0)).
        surface: bool[G, G, G] cells whose box intersects a triangle (buried faces included).
        solid: bool[G, G, G] the filled solid (surface plus enclosed cells).
        shell: bool[G, G, G] solid cells touching the outside (26-neighbourhood): scannable.
    """

    pitch: float
    origin: np.ndarray
    surface: np.ndarray
    solid: np.ndarray
    shell: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid shape (G, G, G)."""
        return tuple(self.solid.shape)

    @property
    def indices(self) -> np.ndarray:
        """int64[N, 3] shell cell indices in C order: the asset's voxel list."""
        return np.argwhere(self.shell)

    @property
    def points(self) -> np.ndarray:
        """float64[N, 3] local-frame centres of the shell voxels, in ``indices`` order."""
        return self.origin + (self.indices + 0.5) * self.pitch

    def index_grid(self) -> np.ndarray:
        """int32[G, G, G]: index of each shell voxel in ``points``; -1 where empty or buried."""
        grid = np.full(self.shape, -1, np.int32)
        idx = self.indices
        grid[idx[:, 0], idx[:, 1], idx[:, 2]] = np.arange(len(idx), dtype=np.int32)
        return grid


# --------------------------------------------------------------------------------------------------
# Core geometry
# --------------------------------------------------------------------------------------------------


def triangle_cells(
    triangles: np.ndarray,
    origin: np.ndarray,
    pitch: float,
    shape: tuple[int, int, int],
    eps: float = 1e-6,
) -> np.ndarray:
    """Cells of a grid whose closed box intersects at least one triangle.

    Args:
        triangles: float[F, 3, 3] triangle vertices (metres).
        origin: float[3] position of the min corner of cell (0, 0, 0).
        pitch: cell edge in metres.
        shape: grid shape (NX, NY, NZ); parts of triangles outside the grid are ignored.
        eps: tolerance in cell units (boxes are grown by eps: touching counts as overlap).

    Returns:
        bool[NX, NY, NZ] occupancy.
    """
    shape_a = np.asarray(shape, np.int64)
    out = np.zeros(shape, bool)
    tri = (np.asarray(triangles, np.float64) - np.asarray(origin, np.float64)) / pitch
    tmin, tmax = tri.min(axis=1), tri.max(axis=1)
    keep = np.all(tmax >= -eps, axis=1) & np.all(tmin <= shape_a + eps, axis=1)
    tri, tmin, tmax = tri[keep], tmin[keep], tmax[keep]
    if len(tri) == 0:
        return out
    lo = np.clip(np.floor(tmin - eps).astype(np.int64), 0, shape_a - 1)
    hi = np.clip(np.floor(tmax + eps).astype(np.int64), 0, shape_a - 1)
    dims = hi - lo + 1
    counts = dims.prod(axis=1)
    # Enumerate every (triangle, cell in its bounding box) pair without a Python loop.
    tid = np.repeat(np.arange(len(tri)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    d = dims[tid]
    cz = local % d[:, 2]
    cy = (local // d[:, 2]) % d[:, 1]
    cx = local // (d[:, 2] * d[:, 1])
    cell = lo[tid] + np.stack([cx, cy, cz], axis=1)
    v = tri[tid] - (cell + 0.5)[:, None, :]  # triangle relative to the box centre, [P, 3, 3]
    h = 0.5 + eps
    edges = [v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]]
    # Plane of the triangle.
    n = np.cross(edges[0], edges[1])
    ok = np.abs(np.einsum("pi,pi->p", n, v[:, 0])) <= h * np.abs(n).sum(axis=1)
    # The 9 axes e_axis x edge; the 3 box-face axes are the bounding-box test done above.
    for axis in range(3):
        unit = np.zeros(3)
        unit[axis] = 1.0
        for e in edges:
            a = np.cross(unit, e)
            p = np.einsum("pvi,pi->pv", v, a)
            r = h * np.abs(a).sum(axis=1)
            ok &= (p.min(axis=1) <= r) & (p.max(axis=1) >= -r)
    hit = cell[ok]
    out[hit[:, 0], hit[:, 1], hit[:, 2]] = True
    return out


def fill_solid(surface: np.ndarray) -> np.ndarray:
    """Fill every cell that the surface encloses (not face-connected to the grid's outside).

    Args:
        surface: bool[NX, NY, NZ] surface cells of closed meshes.

    Returns:
        bool[NX, NY, NZ] solid (surface included).
    """
    return ndimage.binary_fill_holes(surface)


def outer_shell(solid: np.ndarray) -> np.ndarray:
    """Solid cells with an outside cell among their 26 neighbours (outside the grid counts).

    Args:
        solid: bool[NX, NY, NZ].

    Returns:
        bool[NX, NY, NZ] shell.
    """
    outside = np.pad(~solid, 1, constant_values=True)
    near = ndimage.binary_dilation(outside, structure=np.ones((3, 3, 3), bool))[1:-1, 1:-1, 1:-1]
    return solid & near


def voxelize_triangles(
    triangles: np.ndarray, settings: VoxelSettings = VoxelSettings()
) -> AssetVoxels:
    """Voxelize a triangle soup on its own asset grid (grid placement: docs/scenes.md).

    Args:
        triangles: float[F, 3, 3] vertices in the asset frame (metres).
        settings: grid settings.

    Returns:
        The asset's voxels.
    """
    tri = np.asarray(triangles, np.float64)
    lo, hi = tri.reshape(-1, 3).min(axis=0), tri.reshape(-1, 3).max(axis=0)
    g = settings.resolution
    pitch = float((hi - lo).max() * (1.0 + settings.pad) / g)
    origin = (lo + hi) / 2 - g * pitch / 2 + settings.shift * pitch
    # In z the grid starts at the bottom (less the same tiny margin as the longest axis), so the
    # voxels of an asset standing on the ground (z = 0) are all above it.
    origin[2] = lo[2] - (g * pitch - (hi - lo).max()) / 2 + settings.shift * pitch
    surface = triangle_cells(tri, origin, pitch, (g, g, g), settings.eps)
    solid = fill_solid(surface)
    return AssetVoxels(
        pitch=pitch, origin=origin, surface=surface, solid=solid, shell=outer_shell(solid)
    )


# --------------------------------------------------------------------------------------------------
# Voxel sets: which shell voxels count
# --------------------------------------------------------------------------------------------------

VOXEL_SETS = ("shell", "unity")
# The Unity model's forward axis (z in Unity) in the asset frame: +x is every asset's forward
# (assets.py), Unity's y (up) is our z.
UNITY_FORWARD_AXIS = 0


def check_voxel_set(voxel_set: str) -> str:
    """``voxel_set`` if valid, else a ValueError naming the valid values."""
    if voxel_set not in VOXEL_SETS:
        raise ValueError(f"unknown voxel_set {voxel_set!r}; valid: {', '.join(VOXEL_SETS)}")
    return voxel_set


def unity_selection(solid: np.ndarray, axis: int = UNITY_FORWARD_AXIS) -> np.ndarray:
    """The thesis' Unity voxel set: solid cells at either end of a run of the solid along ``axis``.

    The thesis' voxelizer (Appendix A.5; Unity code ``UnityProject/Scripts/Voxelizer/
    VoxelizerDemo.cs`` of its repository): ``CreateMesh`` puts a voxel on a filled cell where
    ``z == size - 1 || vox[x, y, z + 1] == 0`` (front) and another where
    ``z == 0 || vox[x, y, z - 1] == 0`` (back), z being the model's forward axis; a cell that is
    both gets two coincident voxels there, one here (one voxel per cell, as the bank's lists).

    Args:
        solid: bool[NX, NY, NZ] filled solid.
        axis: the column axis (the model's forward axis).

    Returns:
        bool[NX, NY, NZ] selected cells (a subset of the outer shell: an end cell has an empty
        face neighbour, and the filled solid has no enclosed empty cells).
    """
    s = np.moveaxis(np.asarray(solid, bool), axis, -1)
    pad = np.pad(s, [(0, 0), (0, 0), (1, 1)])
    ends = s & (~pad[..., 2:] | ~pad[..., :-2])  # empty (or the grid's end) after or before
    return np.moveaxis(ends, -1, axis)


def asset_voxel_set(asset_grid: np.ndarray, voxel_set: str) -> list[np.ndarray]:
    """Per asset, bool[N_a]: which of its voxels (the shell, in index order) are in the set.

    Args:
        asset_grid: int32[A, G, G, G] index grids (``SceneBank.asset_grid``: voxel index of each
            shell cell, -1 elsewhere).
        voxel_set: one of ``VOXEL_SETS``.
    """
    check_voxel_set(voxel_set)
    out = []
    for grid in np.asarray(asset_grid):
        n = int(grid.max()) + 1
        keep = np.ones(max(n, 0), bool)
        if voxel_set == "unity" and n > 0:
            # The shell with its enclosed cells filled is the voxelizer's solid.
            sel = unity_selection(ndimage.binary_fill_holes(grid >= 0))
            keep = np.zeros(n, bool)
            keep[grid[sel & (grid >= 0)]] = True
        out.append(keep)
    return out


def bank_voxel_set(
    asset_grid: np.ndarray, obj_asset: np.ndarray, vox_valid: np.ndarray, voxel_set: str
) -> np.ndarray:
    """bool[L, K, V]: valid voxels of each layout's objects that belong to ``voxel_set``.

    Args:
        asset_grid: int32[A, G, G, G]; obj_asset: int32[L, K]; vox_valid: bool[L, K, V]
            (from a ``SceneBank``).
        voxel_set: one of ``VOXEL_SETS``.
    """
    per = asset_voxel_set(asset_grid, voxel_set)
    table = np.zeros((len(per), vox_valid.shape[-1]), bool)
    for a, keep in enumerate(per):
        table[a, : keep.size] = keep
    return table[np.asarray(obj_asset)] & np.asarray(vox_valid)


# --------------------------------------------------------------------------------------------------
# Cached voxelization of shipped assets
# --------------------------------------------------------------------------------------------------


def cache_dir() -> Path:
    """Root of the on-disk cache: ``$OCTOVOX_CACHE`` or ``~/.cache/octovox_jax``."""
    env = os.environ.get("OCTOVOX_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "octovox_jax"


def atomic_save_npz(path: Path, compress: bool = True, **arrays: np.ndarray) -> None:
    """Write an ``.npz`` via a temporary file and a rename, so readers never see half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)
    os.replace(tmp, path)


# Errors that mean "this cache file is unusable": rebuild it.
CACHE_ERRORS = (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile)


def voxel_cache_key(mesh_data: bytes, settings: VoxelSettings) -> str:
    """Hash of the mesh bytes, the settings and the voxelizer version."""
    meta = json.dumps({"v": VOXELIZER_VERSION, **dataclasses.asdict(settings)}, sort_keys=True)
    return hashlib.sha256(mesh_data + meta.encode()).hexdigest()[:32]


def _load_cached(path: Path, g: int) -> AssetVoxels:
    with np.load(path) as z:
        shape = (g, g, g)
        n = g**3
        solid = np.unpackbits(z["solid"], count=n).astype(bool).reshape(shape)
        surface = np.unpackbits(z["surface"], count=n).astype(bool).reshape(shape)
        pitch, origin = float(z["pitch"]), np.asarray(z["origin"], np.float64)
    if origin.shape != (3,) or not np.isfinite(pitch) or pitch <= 0:
        raise ValueError("bad voxel cache entry")
    return AssetVoxels(
        pitch=pitch, origin=origin, surface=surface, solid=solid, shell=outer_shell(solid)
    )


def voxelize_mesh(mesh: trimesh.Trimesh, settings: VoxelSettings = VoxelSettings()) -> AssetVoxels:
    """Voxelize a trimesh mesh in its own frame (uncached)."""
    return voxelize_triangles(np.asarray(mesh.triangles), settings)


def voxelize_asset(
    name: str,
    settings: VoxelSettings = VoxelSettings(),
    mesh_dir: Path | None = None,
    use_cache: bool = True,
) -> AssetVoxels:
    """Voxelize a shipped asset, through the on-disk cache.

    Args:
        name: asset name from the manifest, e.g. "cow".
        settings: grid settings (resolution 16 by default).
        mesh_dir: mesh folder, ``scenes/meshes`` by default.
        use_cache: read and write the cache.

    Returns:
        The asset's voxels.
    """
    data = assets.mesh_bytes(name, mesh_dir)
    path = cache_dir() / "voxels" / f"{name}-{voxel_cache_key(data, settings)}.npz"
    if use_cache and path.exists():
        try:
            return _load_cached(path, settings.resolution)
        except CACHE_ERRORS:
            pass  # corrupt or stale: rebuild below and overwrite
    vox = voxelize_mesh(assets.load_mesh(name, mesh_dir), settings)
    if use_cache:
        atomic_save_npz(
            path,
            pitch=np.float64(vox.pitch),
            origin=vox.origin,
            solid=np.packbits(vox.solid),
            surface=np.packbits(vox.surface),
        )
    return vox
