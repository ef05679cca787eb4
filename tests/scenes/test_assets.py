"""Shipped meshes: manifest, realistic sizes, the cow's teats, deterministic regeneration."""

import numpy as np
import pytest

from octovox_jax.scenes import assets
from octovox_jax.scenes.bank import VOC_CLASSES

REQUIRED = [
    "stone-1",
    "stone-2",
    "stone-3",
    "stone-4",
    "tree",
    "bus",
    "car",
    "house",
    "cow",
    "bicycle",
    "person",
    "barrel",
    "chair",
    "bottle",
    "pottedplant",
    "horse",
    "sheep",
    "fantasy-tree",
    "mushroom",
]


def test_manifest_lists_every_asset_with_files_and_classes():
    man = assets.load_manifest()
    assert set(REQUIRED) <= set(man)
    assert set(man) == set(assets.ASSETS)
    for name, info in man.items():
        assert (assets.meshes_dir() / info.file).is_file()
        assert info.role in (assets.ROLE_OBJECT, assets.ROLE_OBSTACLE)
        if info.role == assets.ROLE_OBJECT:
            assert info.cls in VOC_CLASSES and info.class_id == VOC_CLASSES.index(info.cls)
        else:
            assert info.cls == "obstacle" and info.class_id == -1
        mesh = assets.load_mesh(name)
        assert np.allclose(mesh.extents, info.size, atol=1e-3)
        # Asset frame: standing on z = 0, centred in xy.
        lo, hi = mesh.bounds
        assert abs(lo[2]) < 1e-6
        assert np.allclose((lo[:2] + hi[:2]) / 2, 0, atol=1e-6)
    for name in ("stone-1", "tree", "house", "barrel", "fantasy-tree", "mushroom"):
        assert man[name].role == assets.ROLE_OBSTACLE


@pytest.mark.parametrize(
    "name,lo,hi",
    [
        ("bus", (10.5, 2.3, 2.8), (11.5, 2.7, 3.4)),
        ("car", (4.2, 1.6, 1.3), (4.8, 2.0, 1.7)),
        ("cow", (2.1, 0.7, 1.3), (2.6, 1.0, 1.7)),
        ("horse", (2.1, 0.5, 1.5), (2.7, 0.9, 1.9)),
        ("person", (0.2, 0.4, 1.6), (0.6, 0.7, 1.95)),
        ("bicycle", (1.5, 0.4, 0.9), (1.9, 0.7, 1.2)),
        ("chair", (0.35, 0.35, 0.8), (0.6, 0.6, 1.05)),
        ("bottle", (0.05, 0.05, 0.25), (0.12, 0.12, 0.35)),
        ("house", (7.0, 5.0, 5.0), (12.0, 9.0, 8.0)),
    ],
)
def test_realistic_sizes(name, lo, hi):
    size = np.array(assets.load_manifest()[name].size)
    assert np.all(size >= lo) and np.all(size <= hi), size


def test_cow_has_udder_and_four_teats():
    cow = assets.load_mesh("cow")
    parts = cow.split(only_watertight=False)
    teats = [
        p
        for p in parts
        if max(p.extents[:2]) < 0.06
        and 0.08 < p.extents[2] < 0.16
        and p.bounds[0, 2] > 0.4
        and p.bounds[1, 2] < 0.7
    ]
    assert len(teats) == 4
    centres = np.array([p.bounds.mean(axis=0) for p in teats])
    # Two front and two rear teats, left and right, under the rear half of the body.
    assert len(np.unique(np.sign(centres[:, 1]))) == 2
    assert np.all(centres[:, 0] < 0)
    udder = [p for p in parts if 0.3 < p.extents[0] < 0.5 and 0.55 < p.bounds.mean(axis=0)[2] < 0.8]
    assert len(udder) == 1


def test_build_assets_is_deterministic_and_committed(tmp_path):
    infos = assets.build_assets(tmp_path)
    assert [i.name for i in infos] == list(assets.ASSETS)
    for f in sorted(p.name for p in assets.meshes_dir().iterdir()):
        assert (tmp_path / f).read_bytes() == (assets.meshes_dir() / f).read_bytes(), f
    again = tmp_path / "again"
    assets.build_assets(again)
    for f in tmp_path.glob("*.ply"):
        assert f.read_bytes() == (again / f.name).read_bytes()


def test_unknown_asset_is_a_clear_error():
    with pytest.raises(ValueError, match="valid assets: .*cow"):
        assets.build_asset("unicorn")
    with pytest.raises(ValueError, match="unknown asset"):
        assets.mesh_bytes("unicorn")
