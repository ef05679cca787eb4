"""Scene files given by path (``--scene path/to/scene.json``) and their one-line errors, each
naming the file and the key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from octovox_jax.scenes import descriptor as D
from octovox_jax.scenes.__main__ import main as scenes_main

SMALL = json.loads(D.scene_path("island-small").read_text())


@pytest.fixture(autouse=True)
def own_registry(monkeypatch):
    """Scene files registered here stay here (``list_scenes`` of other tests is the folder's)."""
    monkeypatch.setattr(D, "_FILES", {})


def write(tmp_path: Path, data, name="mine.json") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def without(key: str, sub: str | None = None) -> dict:
    data = json.loads(json.dumps(SMALL))
    del (data[sub] if sub else data)[key]
    return data


@pytest.mark.parametrize(
    "data, expected",
    [
        (without("size"), "missing required key 'size'"),
        (without("pitch"), "missing required key 'pitch'"),
        (without("spawn"), "missing required key 'spawn'"),
        (without("region", "spawn"), "spawn: missing required key 'region'"),
        ({**SMALL, "size": "160"}, "size: expected [sx, sy, sz] in metres, got '160'"),
        ({**SMALL, "size": [32, "32", 10]}, "size[1]: expected a number, got '32'"),
        ({**SMALL, "sensor_radius": -5}, "sensor_radius: must be > 0, got -5"),
        ({**SMALL, "pitch": 0}, "pitch: must be > 0, got 0"),
        ({**SMALL, "num_layouts": 2.5}, "num_layouts: expected an integer, got 2.5"),
        ({**SMALL, "spawn": {**SMALL["spawn"], "height": "high"}}, "spawn.height: expected"),
        ('{"size": [32, 32, 10],, }', "not valid JSON (Expecting property name"),
        ("[1, 2]", "expected a JSON object, got list"),
    ],
)
def test_a_bad_scene_file_is_one_line_naming_the_file_and_key(tmp_path, data, expected):
    path = write(tmp_path, data)
    with pytest.raises(ValueError) as e:
        D.register_scene_file(str(path))
    message = str(e.value)
    assert expected in message and str(path.resolve()) in message and "\n" not in message
    assert str(path) not in D.list_scenes()  # a bad file is not registered


def test_a_scene_file_works_as_a_scene_name(tmp_path, capsys):
    path = write(tmp_path, {k: v for k, v in SMALL.items() if k != "name"}, "my-island.json")
    key = D.register_scene_file(str(path))
    assert key in D.list_scenes() and D.load_scene(key).name == "my-island"
    from octovox_jax.env.env import make_config

    assert make_config("random", key).scene == key
    out = tmp_path / "show.png"
    assert scenes_main(["show", str(path), "--num-layouts", "2", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    with pytest.raises(ValueError, match="scene file .*nowhere.json not found"):
        D.register_scene_file(str(tmp_path / "nowhere.json"))


def test_show_writes_under_runs_by_default(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert scenes_main(["show", "island-small", "--num-layouts", "2"]) == 0
    written = Path(capsys.readouterr().out.strip())
    assert written == Path("runs/scenes/island-small-layout0.png") and written.is_file()
    assert not list(tmp_path.glob("*.png"))
