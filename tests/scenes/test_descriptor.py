"""Scene descriptors: the named scenes, validation errors, the OCTOVOX_SCENES override."""

import json
import os
import shutil

import pytest

from octovox_jax.scenes import assets, descriptor
from octovox_jax.scenes.builder import build_bank

ALL = [
    "city-fire",
    "darpa-env",
    "darpa-obj",
    "dreamscape",
    "forest-accident",
    "island-large",
    "island-small",
    "stable",
]


def test_every_scene_exists_and_loads():
    assert descriptor.list_scenes() == ALL
    for name in ALL:
        d = descriptor.load_scene(name)
        assert d.name == name and d.num_layouts >= 256
        hash(d)  # frozen, hashable


def test_spec_table():
    small = descriptor.load_scene("island-small")
    assert small.size == (32, 32, 16) and small.sensor_radius == 8 and small.pitch == 0.5
    assert small.objects.count == 6 and 0 < sum(g.count for g in small.obstacles) <= 10
    large = descriptor.load_scene("island-large")
    assert large.size == (160, 160, 20) and large.sensor_radius == 16 and large.pitch == 1.0
    assert large.grid_shape == (160, 160, 20)
    assert sum(g.count for g in large.obstacles) == 40
    assert all(g.asset.startswith("stone-") for g in large.obstacles)
    assert large.objects.count == 6 and large.objects.distance == (5, 50)
    obj = descriptor.load_scene("darpa-obj")
    assert obj.mode == "sequential" and obj.objects.count == 3 and obj.objects.distance == (30, 50)
    assert obj.size == large.size
    env = descriptor.load_scene("darpa-env")
    assert env.mode == "coverage" and env.objects.count == 0 and env.size == large.size
    for name in ("stable", "forest-accident", "city-fire", "dreamscape"):
        d = descriptor.load_scene(name)
        assert 80 <= d.size[0] <= 120 and 80 <= d.size[1] <= 120 and d.sensor_radius == 16
    assert descriptor.load_scene("stable").objects.assets == ("cow",)
    assert "bus" in descriptor.load_scene("forest-accident").objects.assets


def test_unknown_scene_lists_the_valid_ones():
    with pytest.raises(ValueError, match="unknown scene 'atlantis'.*island-large"):
        descriptor.load_scene("atlantis")
    with pytest.raises(ValueError, match="unknown scene"):
        build_bank("atlantis")


def _raw(name="island-small"):
    return json.loads(descriptor.scene_path(name).read_text())


@pytest.mark.parametrize(
    "patch,match",
    [
        (lambda d: d.update(colour="red"), "unknown keys"),
        (lambda d: d["spawn"].update(hight=[1, 2]), "unknown keys"),
        (lambda d: d["obstacles"][0].update(cnt=3), "unknown keys"),
        (lambda d: d.update(mode="race"), "mode"),
        (lambda d: d["objects"].update(pick="best"), "pick"),
        (lambda d: d.update(mode="coverage"), "coverage"),
        (lambda d: d["objects"].update(assets=["house"]), "obstacle, not an object"),
        (lambda d: d["objects"].update(assets=["unicorn"]), "unknown object asset"),
        (lambda d: d["obstacles"][0].update(asset="unicorn"), "unknown obstacle asset"),
        (lambda d: d["objects"].update(distance=[9, 3]), "min <= max"),
        (lambda d: d["spawn"].update(region=[[5, 5], [1, 1]]), "empty region"),
    ],
)
def test_bad_descriptors_are_clear_errors(patch, match):
    raw = _raw()
    patch(raw)
    with pytest.raises(ValueError, match=match):
        descriptor.parse_descriptor(raw, assets.load_manifest())


def test_digest_changes_with_content():
    a = descriptor.parse_descriptor(_raw())
    raw = _raw()
    raw["objects"]["count"] = 5
    b = descriptor.parse_descriptor(raw)
    assert a.digest() == descriptor.parse_descriptor(_raw()).digest() != b.digest()


def test_scenes_folder_override(tmp_path, monkeypatch):
    shutil.copytree(assets.meshes_dir(), tmp_path / "meshes")
    raw = _raw()
    raw.update(name="pocket", size=[12, 12, 6], num_layouts=4)
    raw["obstacles"] = [{"asset": "barrel", "count": 2}]
    raw["objects"] = {"assets": ["chair"], "count": 2, "distance": [2, 4], "gap": 0.5}
    raw["spawn"] = {"region": [[5, 5], [7, 7]], "height": [1.0, 2.0], "clearance": 1.0}
    raw.pop("respawn")  # a 12 m room has no space for island-small's reserve objects
    (tmp_path / "pocket.json").write_text(json.dumps(raw))
    monkeypatch.setenv("OCTOVOX_SCENES", str(tmp_path))
    assert descriptor.list_scenes() == ["pocket"]
    assert assets.scenes_root() == tmp_path.resolve()
    bank = build_bank("pocket", use_cache=False)
    assert bank.info.grid_shape == (24, 24, 12) and bank.info.num_layouts == 4
    assert os.environ["OCTOVOX_SCENES"] == str(tmp_path)


def test_overcrowded_scene_fails_clearly():
    raw = _raw()
    raw["obstacles"] = [{"asset": "house", "count": 30}]
    with pytest.raises(ValueError, match="could not place house"):
        build_bank(descriptor.parse_descriptor(raw, assets.load_manifest()), 2, use_cache=False)
    raw = _raw()
    raw["spawn"]["clearance"] = 0.3
    with pytest.raises(ValueError, match="clearance"):
        build_bank(descriptor.parse_descriptor(raw), 2, use_cache=False)
