"""The Unity voxel set (``voxelize.unity_selection``) against a literal transcription of the Unity
code and an independent parity voxelization with trimesh's ray caster.

The Unity voxelizer (``MeshVoxelizer.Voxelize``) fills each column along the model's forward axis
between the entry and exit cells of a parity ray; ``VoxelizerDemo.CreateMesh`` then puts a voxel
where a filled cell has an empty (or no) neighbour after or before it along that axis. The
reference here redoes both with trimesh's ray caster, one ray through the centre of each column,
per connected part of the mesh (our meshes are unions of overlapping closed parts: a parity count
over the whole union would toggle inside overlaps) and OR-ed.
"""

import numpy as np
import pytest
import trimesh

from octovox_jax.scenes import assets, voxelize

ASSETS = ("car", "cow", "person", "chair", "bottle")


def _rule_loop(vox: np.ndarray, axis: int) -> np.ndarray:
    """Literal transcription of VoxelizerDemo.CreateMesh's two tests, with ``axis`` as z."""
    v = np.moveaxis(vox, axis, -1)
    nx, ny, nz = v.shape
    out = np.zeros(v.shape, bool)
    for x in range(nx):
        for y in range(ny):
            for z in range(nz):
                if not v[x, y, z]:
                    continue
                if z == nz - 1 or not v[x, y, z + 1]:  # front quad / voxel
                    out[x, y, z] = True
                if z == 0 or not v[x, y, z - 1]:  # back quad / voxel
                    out[x, y, z] = True
    return np.moveaxis(out, -1, axis)


def _parity_solid(mesh, vox: voxelize.AssetVoxels) -> np.ndarray:
    """MeshVoxelizer's parity fill along +x on the asset grid, with trimesh's ray caster."""
    g = vox.shape[0]
    solid = np.zeros(vox.shape, bool)
    jj, kk = (a.ravel() for a in np.meshgrid(np.arange(g), np.arange(g), indexing="ij"))
    yz = vox.origin[1:] + (np.stack([jj, kk], 1) + 0.5) * vox.pitch
    origins = np.column_stack([np.full(len(yz), vox.origin[0] - vox.pitch), yz])
    dirs = np.tile([1.0, 0.0, 0.0], (len(yz), 1))
    for part in mesh.split(only_watertight=False):
        loc, ray, _ = part.ray.intersects_location(origins, dirs, multiple_hits=True)
        for r in np.unique(ray):
            xs = np.sort(loc[ray == r, 0])
            xs = xs[np.concatenate([[True], np.diff(xs) > 1e-9])]  # a hit on a shared edge twice
            cells = np.floor((xs - vox.origin[0]) / vox.pitch).astype(int)
            for a, b in zip(cells[0::2], cells[1::2], strict=False):
                solid[max(a, 0) : min(b, g - 1) + 1, jj[r], kk[r]] = True
    return solid


@pytest.fixture(scope="module", params=ASSETS)
def asset(request):
    vox = voxelize.voxelize_asset(request.param)
    return request.param, vox, _parity_solid(assets.load_mesh(request.param), vox)


def test_rule_matches_the_unity_loops(asset):
    _, vox, parity = asset
    for solid in (vox.solid, parity):
        for axis in range(3):
            np.testing.assert_array_equal(
                voxelize.unity_selection(solid, axis), _rule_loop(solid, axis)
            )


def test_selection_agrees_with_parity_voxelization(asset):
    name, vox, parity = asset
    ours = voxelize.unity_selection(vox.solid)
    ref = _rule_loop(parity, voxelize.UNITY_FORWARD_AXIS)
    assert parity.sum() > 0
    # Every cell a centre ray finds inside is in our solid (ours counts any cell the surface
    # touches, a superset), and every column with reference voxels has ours.
    assert not np.any(parity & ~vox.solid), name
    assert not np.any(ref.any(0) & ~ours.any(0)), name
    # Where the fills differ, ours holds cells the surface passes through (within half a cell
    # diagonal of the centre, by trimesh's closest-point query): a run of ours extends a
    # reference run, or makes a new one, only by cells the mesh touches, so each of our ends is a
    # reference end or a cell on the surface.
    extra = np.argwhere(vox.solid & ~parity)
    centres = vox.origin + (extra + 0.5) * vox.pitch
    _, dist, _ = trimesh.proximity.closest_point(assets.load_mesh(name), centres)
    assert np.all(dist <= np.sqrt(3) / 2 * vox.pitch * (1 + 1e-6)), name


def test_selection_is_a_subset_of_the_shell_and_indexed():
    for name in ASSETS:
        vox = voxelize.voxelize_asset(name)
        sel = voxelize.unity_selection(vox.solid)
        assert not np.any(sel & ~vox.shell), name  # every Unity voxel is in the bank's list
        grid = vox.index_grid()
        (keep,) = voxelize.asset_voxel_set(grid[None], "unity")
        np.testing.assert_array_equal(np.sort(grid[sel]), np.flatnonzero(keep))
        # Fewer voxels than the shell: tops, bottoms and sides between the two ends are left out.
        assert 0 < keep.sum() < vox.shell.sum(), name
        (all_,) = voxelize.asset_voxel_set(grid[None], "shell")
        assert all_.all() and all_.size == vox.shell.sum()


def test_hand_built_column():
    # One column along x: two runs (cells 1-3 and 6) -> ends 1, 3 and 6 (6 is both ends).
    solid = np.zeros((8, 1, 1), bool)
    solid[[1, 2, 3, 6], 0, 0] = True
    sel = voxelize.unity_selection(solid)
    assert np.flatnonzero(sel[:, 0, 0]).tolist() == [1, 3, 6]


def test_unknown_voxel_set():
    with pytest.raises(ValueError, match="valid: shell, unity"):
        voxelize.check_voxel_set("front")
    with pytest.raises(ValueError, match="valid: shell, unity"):
        voxelize.asset_voxel_set(np.full((1, 2, 2, 2), -1, np.int32), "all")


def test_forward_axis_is_the_vehicles_and_animals_length():
    # Unity's z is the model's forward; assets.py puts every asset's nose on +x, so a car's, a
    # bus's and a cow's length (their longest horizontal extent) lies along the chosen axis.
    info = assets.load_manifest()
    for name in ("car", "bus", "cow", "horse", "bicycle"):
        size = info[name].size
        assert size[voxelize.UNITY_FORWARD_AXIS] == max(size[0], size[1]), name
