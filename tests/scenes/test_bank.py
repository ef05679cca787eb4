"""The scene bank: the data contract, determinism, placement rules and rasterization, checked
against the meshes themselves (trimesh samples), a brute-force polygon-clipping rasterizer and
an independent capsule sampling."""

import jax
import numpy as np
import pytest

from octovox_jax.scenes import assets, builder, descriptor, voxelize
from octovox_jax.scenes.bank import (
    BOUNDARY,
    OBJECT0,
    OBSTACLE,
    VOC_CLASSES,
    SceneBank,
)
from octovox_jax.scenes.builder import build_bank

L = 8


@pytest.fixture(scope="module")
def small() -> SceneBank:
    return build_bank("island-small", num_layouts=L, seed=0, use_cache=False)


def _np(bank: SceneBank) -> dict:
    return {k: np.asarray(v) for k, v in vars(bank).items() if k != "info"}


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def check_contract(bank: SceneBank, desc: descriptor.SceneDescriptor) -> None:
    info = bank.info
    n, k, v, g = info.num_layouts, info.max_objects, info.max_voxels, info.asset_grid_size
    a = bank.asset_grid.shape[0]
    shapes = {
        "occ": ((n,) + info.grid_shape, np.uint8),
        "obj_class": ((n, k), np.int32),
        "obj_asset": ((n, k), np.int32),
        "obj_pos": ((n, k, 3), np.float32),
        "obj_yaw": ((n, k), np.float32),
        "vox_pos": ((n, k, v, 3), np.float32),
        "vox_valid": ((n, k, v), np.bool_),
        "spawn_pos": ((n, 3), np.float32),
        "spawn_yaw": ((n,), np.float32),
        "asset_grid": ((a, g, g, g), np.int32),
        "asset_origin": ((a, 3), np.float32),
        "asset_pitch": ((a,), np.float32),
    }
    for field, (shape, dtype) in shapes.items():
        x = getattr(bank, field)
        assert isinstance(x, jax.Array), field
        assert x.shape == shape and x.dtype == dtype, (field, x.shape, x.dtype)
    assert v % 64 == 0
    assert info.grid_shape == desc.grid_shape and info.pitch == desc.pitch
    assert info.sensor_radius == desc.sensor_radius and info.mode == desc.mode
    assert info.size == desc.size
    hash(info)
    assert bank.nbytes == sum(np.asarray(x).nbytes for x in _np(bank).values())


def test_contract_island_small(small):
    desc = descriptor.load_scene("island-small")
    check_contract(small, desc)
    # 6 objects placed at the start and the respawn reserves after them (docs/respawn.md).
    assert desc.objects.count == 6 and desc.respawn.on and desc.respawn.reserve >= 1
    assert small.info.max_objects == 6 + desc.respawn.reserve and small.info.asset_grid_size == 16
    assert small.info.reserve_objects == desc.respawn.reserve


def test_same_seed_same_bank_other_seed_differs(small):
    again = _np(build_bank("island-small", num_layouts=L, seed=0, use_cache=False))
    for f, x in _np(small).items():
        assert np.array_equal(x, again[f]), f
    other = _np(build_bank("island-small", num_layouts=L, seed=1, use_cache=False))
    assert not np.array_equal(other["occ"], again["occ"])
    assert not np.allclose(other["spawn_pos"], again["spawn_pos"])
    # Layouts within one bank differ from each other too.
    occ = again["occ"]
    assert all(not np.array_equal(occ[0], occ[i]) for i in range(1, L))


def test_walls_are_the_outer_ring(small):
    occ = np.asarray(small.occ)
    ring = np.zeros(occ.shape[1:], bool)
    ring[[0, -1]] = True
    ring[:, [0, -1]] = True
    assert np.all(occ[:, ring] == BOUNDARY)
    assert not np.any(occ[:, ~ring] == BOUNDARY)
    assert np.all((occ[:, ~ring] == OBSTACLE).sum(axis=1) > 0)  # every layout has obstacles


def _object_mesh_points(bank, desc, layout, k, n=1500):
    mesh = assets.load_mesh(desc.objects.assets[int(bank.obj_asset[layout, k])])
    pts = np.concatenate([mesh.sample(n, seed=k), mesh.vertices])
    return pts @ _rz(float(bank.obj_yaw[layout, k])).T + np.asarray(bank.obj_pos[layout, k])


@pytest.mark.parametrize("scene", ["island-small", "city-fire"])
def test_object_cells_cover_the_mesh_and_nothing_else(scene, small):
    desc = descriptor.load_scene(scene)
    bank = small if scene == "island-small" else build_bank(scene, L, seed=2, use_cache=False)
    occ = np.asarray(bank.occ)
    p = bank.info.pitch
    for layout in range(L):
        for k in range(bank.info.max_objects):
            assert bank.obj_class[layout, k] >= 0
            pts = _object_mesh_points(bank, desc, layout, k)
            idx = np.floor(pts / p).astype(int)
            idx[:, 2] = np.maximum(idx[:, 2], 0)  # the bottom face lies on the ground plane
            # Every point of the object's surface is in a cell of its own code: objects never
            # overlap obstacles, walls or each other.
            assert np.all(occ[layout, idx[:, 0], idx[:, 1], idx[:, 2]] == OBJECT0 + k)


def test_objects_keep_their_gap_and_distance(small):
    # Every slot, the respawn reserves included: same distance, ground height, gap and clearance.
    desc = descriptor.load_scene("island-small")
    occ = np.asarray(small.occ)
    g = int(np.ceil(desc.objects.gap / desc.pitch))
    spawn = np.asarray(small.spawn_pos)
    p = desc.pitch
    for layout in range(L):
        for k in range(small.info.max_objects):
            cols = np.argwhere((occ[layout] == OBJECT0 + k).any(axis=2))
            assert len(cols)
            for i, j in cols:
                around = occ[layout, i - g : i + g + 1, j - g : j + g + 1]
                other = (around != 0) & (around != OBJECT0 + k)
                assert not other.any(), (layout, k, i, j)
            d = np.linalg.norm(np.asarray(small.obj_pos[layout, k, :2]) - spawn[layout, :2])
            assert desc.objects.distance[0] - 1e-4 <= d <= desc.objects.distance[1] + 1e-4
            assert float(small.obj_pos[layout, k, 2]) == 0.0
            # No cell of the object comes closer to the spawn than the clearance (box distance).
            near = np.clip(spawn[layout, :2], cols * p, (cols + 1) * p) - spawn[layout, :2]
            assert np.linalg.norm(near, axis=1).min() >= desc.spawn.clearance - 1e-6


def test_voxels_every_object_its_cells_and_the_asset_grid(small):
    desc = descriptor.load_scene("island-small")
    b = _np(small)
    p = small.info.pitch
    for layout in range(L):
        for k in range(6):
            name = desc.objects.assets[b["obj_asset"][layout, k]]
            vox = voxelize.voxelize_asset(name)
            n = int(vox.shell.sum())
            assert n > 0 and b["vox_valid"][layout, k].sum() == n
            assert b["vox_valid"][layout, k, :n].all()
            assert VOC_CLASSES[b["obj_class"][layout, k]] == assets.load_manifest()[name].cls
            v = b["vox_pos"][layout, k, :n]
            # Cells coded 3 + k contain object k's voxel centres.
            idx = np.floor(v / p).astype(int)
            assert np.all(b["occ"][layout, idx[:, 0], idx[:, 1], idx[:, 2]] == OBJECT0 + k)
            # What a ray hitting the object does: back into the object frame, index the grid.
            a = b["obj_asset"][layout, k]
            local = (v - b["obj_pos"][layout, k]) @ _rz(float(b["obj_yaw"][layout, k]))
            cell = np.floor((local - b["asset_origin"][a]) / b["asset_pitch"][a]).astype(int)
            assert np.array_equal(b["asset_grid"][a][tuple(cell.T)], np.arange(n))
            # The voxel centres are the mesh's surface, moved into the layout.
            centres = vox.points @ _rz(float(b["obj_yaw"][layout, k])).T + b["obj_pos"][layout, k]
            assert np.allclose(v, centres, atol=1e-4)


def _capsule_points(centre, radius, height, n=4000, seed=0):
    rng = np.random.default_rng(seed)
    half = height / 2 - radius
    pts = rng.uniform(-1, 1, size=(n * 4, 3)) * [radius, radius, height / 2]
    seg = np.clip(pts[:, 2], -half, half)
    inside = np.linalg.norm(pts - np.stack([0 * seg, 0 * seg, seg], -1), axis=1) <= radius
    return centre + pts[inside][:n]


@pytest.mark.parametrize("scene", ["island-small", "island-large", "forest-accident"])
def test_spawn_capsule_is_free(scene, small):
    desc = descriptor.load_scene(scene)
    bank = small if scene == "island-small" else build_bank(scene, L, seed=4, use_cache=False)
    occ = np.asarray(bank.occ)
    sp = desc.spawn
    (x0, y0), (x1, y1) = sp.region
    for layout in range(L):
        s = np.asarray(bank.spawn_pos[layout], np.float64)
        assert x0 <= s[0] <= x1 and y0 <= s[1] <= y1 and sp.height[0] <= s[2] <= sp.height[1]
        assert -np.pi <= float(bank.spawn_yaw[layout]) <= np.pi
        pts = _capsule_points(s, sp.capsule_radius, sp.capsule_height, seed=layout)
        idx = np.floor(pts / desc.pitch).astype(int)
        assert np.all(occ[layout, idx[:, 0], idx[:, 1], idx[:, 2]] == 0)
        # The clearance: no occupied column within spawn.clearance (xy) of the spawn.
        cols = np.argwhere((occ[layout] != 0).any(axis=2))
        lo = cols * desc.pitch
        d = np.linalg.norm(np.clip(s[:2], lo, lo + desc.pitch) - s[:2], axis=1)
        assert d.min() >= sp.clearance - 1e-6


def _clip_area(poly: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Area of a convex polygon clipped to an axis-aligned box (Sutherland-Hodgman)."""
    pts = list(poly)
    for axis in (0, 1):
        for bound, sign in ((lo[axis], 1.0), (hi[axis], -1.0)):
            out = []
            for i, a in enumerate(pts):
                b = pts[(i + 1) % len(pts)]
                da, db = sign * (a[axis] - bound), sign * (b[axis] - bound)
                if da >= 0:
                    out.append(a)
                if (da >= 0) != (db >= 0):
                    out.append(a + (b - a) * (da / (da - db)))
            pts = out
            if len(pts) < 3:
                return 0.0
    x, y = np.array(pts).T
    return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))


def test_object_rasterization_matches_brute_force(small):
    """Slow reference: a world cell belongs to an object when one of its solid voxels (a yawed box)
    overlaps the cell with positive volume."""
    desc = descriptor.load_scene("island-small")
    occ = np.asarray(small.occ)
    p = small.info.pitch
    layout = 3
    for k in (0, 1):
        name = desc.objects.assets[int(small.obj_asset[layout, k])]
        vox = voxelize.voxelize_asset(name)
        rot = _rz(float(small.obj_yaw[layout, k]))
        pos = np.asarray(small.obj_pos[layout, k], np.float64)
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * vox.pitch / 2
        ref = np.zeros(occ.shape[1:], bool)
        for cell in np.argwhere(vox.solid):
            c = vox.origin + (cell + 0.5) * vox.pitch
            square = (corners + c[:2]) @ rot[:2, :2].T + (rot @ c)[:2] - rot[:2, :2] @ c[:2]
            square = square + pos[:2]
            z0, z1 = c[2] - vox.pitch / 2 + pos[2], c[2] + vox.pitch / 2 + pos[2]
            i0, j0 = np.floor(square.min(axis=0) / p).astype(int)
            i1, j1 = np.floor(square.max(axis=0) / p).astype(int)
            ks = [
                kk
                for kk in range(int(np.floor(z0 / p)), int(np.floor(z1 / p)) + 1)
                if 0 <= kk < occ.shape[3] and min(z1, (kk + 1) * p) - max(z0, kk * p) > 1e-9
            ]
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    lo = np.array([i, j]) * p
                    if _clip_area(square, lo, lo + p) > 1e-12:
                        ref[i, j, ks] = True
        assert np.array_equal(occ[layout] == OBJECT0 + k, ref), (k, name)


def test_modes_darpa_obj_and_env():
    obj = build_bank("darpa-obj", num_layouts=4, seed=0, use_cache=False)
    check_contract(obj, descriptor.load_scene("darpa-obj"))
    assert obj.info.mode == "sequential" and obj.info.max_objects == 3
    d = np.linalg.norm(np.asarray(obj.obj_pos[..., :2] - obj.spawn_pos[:, None, :2]), axis=-1)
    assert np.all((d >= 30 - 1e-4) & (d <= 50 + 1e-4))
    env = build_bank("darpa-env", num_layouts=4, seed=0, use_cache=False)
    check_contract(env, descriptor.load_scene("darpa-env"))
    assert env.info.mode == "coverage"
    assert np.all(np.asarray(env.obj_class) == -1) and not np.asarray(env.vox_valid).any()
    assert np.asarray(env.occ).max() == OBSTACLE
    assert np.all(np.asarray(env.asset_grid) == -1)


@pytest.mark.parametrize(
    "scene", ["island-large", "stable", "forest-accident", "city-fire", "dreamscape"]
)
def test_every_scene_builds(scene):
    desc = descriptor.load_scene(scene)
    bank = build_bank(scene, num_layouts=2, seed=0, use_cache=False)
    check_contract(bank, desc)
    occ = np.asarray(bank.occ)
    for k in range(desc.objects.count):
        assert np.all((occ == OBJECT0 + k).sum(axis=(1, 2, 3)) > 0)
    assert np.asarray(bank.vox_valid).sum(axis=-1).min() > 0


def test_bank_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("OCTOVOX_CACHE", str(tmp_path))
    a = _np(build_bank("island-small", num_layouts=3, seed=5))
    files = list((tmp_path / "banks").glob("island-small-*.npz"))
    assert len(files) == 1
    b = _np(build_bank("island-small", num_layouts=3, seed=5))
    for f in a:
        assert np.array_equal(a[f], b[f]), f
    files[0].write_bytes(files[0].read_bytes()[:100])  # truncated: rebuilt, not a crash
    c = _np(build_bank("island-small", num_layouts=3, seed=5))
    assert np.array_equal(a["occ"], c["occ"])
    build_bank("island-small", num_layouts=3, seed=6)
    build_bank("island-small", num_layouts=2, seed=5)
    assert len(list((tmp_path / "banks").glob("island-small-*.npz"))) == 3
    fresh = _np(build_bank("island-small", num_layouts=3, seed=5, use_cache=False))
    assert np.array_equal(fresh["vox_pos"], a["vox_pos"])


def test_respawn_reserves_follow_the_initial_objects():
    on = _np(build_bank("island-small", num_layouts=3, seed=4, use_cache=False))
    off_bank = build_bank("island-small", num_layouts=3, seed=4, use_cache=False, respawn=False)
    off = _np(off_bank)
    assert off_bank.info.max_objects == 6 and off_bank.info.reserve_objects == 0
    # The reserves are drawn after the 6 objects: the start of an episode is the same layout.
    for f in ("obj_class", "obj_asset", "obj_pos", "obj_yaw", "vox_pos", "vox_valid"):
        assert np.array_equal(on[f][:, :6], off[f]), f
    assert np.array_equal(np.where(on["occ"] < OBJECT0 + 6, on["occ"], 0), off["occ"])
    n = build_bank("island-small", num_layouts=3, seed=4, use_cache=False, respawn=3)
    assert n.info.max_objects == 9 and n.info.reserve_objects == 3
    assert np.array_equal(np.asarray(n.obj_pos)[:, :6], off["obj_pos"])


def test_respawn_descriptor_rules_and_cache_key():
    desc = descriptor.load_scene("island-small")
    keys = {
        builder.bank_cache_path(descriptor.with_respawn(desc, r), 4, 0, 16)
        for r in (None, False, 3, True)
    }
    assert len(keys) == 3  # None and True are the scene's own setting
    for bad in (-1, 1.5, "on"):
        with pytest.raises(ValueError, match="respawn must be"):
            descriptor.with_respawn(desc, bad)
    with pytest.raises(ValueError, match="respawn.on needs mode 'objects'"):
        descriptor.with_respawn(descriptor.load_scene("darpa-obj"), 2)
    data = {
        "name": "x",
        "size": [32, 32, 16],
        "pitch": 0.5,
        "sensor_radius": 8,
        "objects": {"assets": ["car"], "count": 1},
        "spawn": {"region": [[10, 10], [20, 20]]},
    }
    for rs, msg in (
        ({"on": True}, "reserve >= 1"),
        ({"reserve": 2}, "must be 0 when"),
        ({"on": True, "reserve": 2, "min_distance": -1}, ">= 0"),
        ({"on": True, "reserve": 2, "delay": 1}, "unknown keys"),
    ):
        with pytest.raises(ValueError, match=msg):
            descriptor.parse_descriptor({**data, "respawn": rs})
    ok = descriptor.parse_descriptor({**data, "respawn": {"on": True, "reserve": 2}})
    assert ok.respawn == descriptor.RespawnRules(True, 2, 5.0, 5.0)
