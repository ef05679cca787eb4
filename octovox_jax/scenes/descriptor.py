"""Scene descriptors: the JSON files ``scenes/<name>.json`` and their frozen dataclasses.

A descriptor says what a scene is made of (size, pitch, sensor radius, mode, obstacle groups,
objects of interest, spawn region, optional respawn) and how its layouts are randomized;
``build_bank`` turns it into dense arrays. docs/scenes.md gives the format, key by key. Unknown keys
are an error, so a typo never silently falls back to a default; every error is one line naming the
file and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

from octovox_jax.scenes import assets

MODES = ("objects", "sequential", "coverage")
PICKS = ("random", "cycle")

Region = tuple[tuple[float, float], tuple[float, float]]


@dataclasses.dataclass(frozen=True)
class ObstacleGroup:
    """``count`` copies of one obstacle asset, each with a uniform scale in ``scale``.

    Attributes:
        asset: manifest asset name.
        count: number of instances per layout.
        scale: (min, max) uniform scale factor.
        region: xy box ((x0, y0), (x1, y1)) the footprint must lie in; None = the interior.
    """

    asset: str
    count: int
    scale: tuple[float, float] = (1.0, 1.0)
    region: Region | None = None


@dataclasses.dataclass(frozen=True)
class ObjectRules:
    """How objects of interest are drawn and placed (unscaled: an asset has one voxel pitch).

    Attributes:
        assets: object asset names (VOC classes).
        count: K, number of object slots per layout.
        pick: "random" (each slot draws an asset uniformly) or "cycle" (slot k gets assets[k % n]).
        distance: (min, max) xy distance from the spawn to the object's origin, metres.
        gap: free metres around each object's footprint (to obstacles, walls and other objects).
        region: xy box the object's footprint must lie in; None = the interior.
    """

    assets: tuple[str, ...] = ()
    count: int = 0
    pick: str = "random"
    distance: tuple[float, float] = (0.0, 1e9)
    gap: float = 1.0
    region: Region | None = None


@dataclasses.dataclass(frozen=True)
class SpawnRules:
    """Drone spawn: a capsule centre uniform in ``region`` x ``height``, yaw uniform.

    Attributes:
        region: xy box of the spawn position.
        height: (min, max) height of the capsule centre.
        clearance: xy radius around the spawn kept free of obstacles and objects.
        capsule_radius: the drone collider's radius (0.4 m).
        capsule_height: the collider's total height, caps included (1.5 m).
    """

    region: Region
    height: tuple[float, float] = (1.5, 3.0)
    clearance: float = 3.0
    capsule_radius: float = 0.4
    capsule_height: float = 1.5


@dataclasses.dataclass(frozen=True)
class RespawnRules:
    """Unity's ``RespawnOnCollection`` (TrainingAreaController3D; docs/respawn.md).

    Attributes:
        on: when an object is fully scanned, a reserve slot becomes active.
        reserve: reserve slots per layout, placed after the ``objects.count`` slots with the same
            rules (distance from the spawn, gap, region); 0 when ``on`` is false.
        min_distance: xy metres a respawned object keeps from the one just completed when a
            reserve that far exists (Unity: ``minRespawnDistanceFromLastCollected`` = 5 m).
        destroy_after_s: a completed object is removed (no occlusion, collision or scan) this many
            seconds after its completion (Unity: ``TimeBeforeDestroy`` = 5 s).
    """

    on: bool = False
    reserve: int = 0
    min_distance: float = 5.0
    destroy_after_s: float = 5.0


@dataclasses.dataclass(frozen=True)
class SceneDescriptor:
    """A scene: volume, grid, obstacles, objects of interest and spawn rules (docs/scenes.md).

    Attributes:
        name: scene name (the file stem).
        description: free text.
        size: (sx, sy, sz) scene volume in metres.
        pitch: world cell edge in metres.
        sensor_radius: grid-sensor range in metres.
        mode: "objects", "sequential" or "coverage" (see ``SceneInfo.mode``).
        num_layouts: default number of layouts L.
        obstacle_gap: free metres between obstacle footprint circles.
        obstacles: obstacle groups.
        objects: object rules.
        spawn: spawn rules.
        respawn: respawn rules (off by default).
    """

    name: str
    size: tuple[float, float, float]
    pitch: float
    sensor_radius: float
    spawn: SpawnRules
    description: str = ""
    mode: str = "objects"
    num_layouts: int = 256
    obstacle_gap: float = 0.5
    obstacles: tuple[ObstacleGroup, ...] = ()
    objects: ObjectRules = ObjectRules()
    respawn: RespawnRules = RespawnRules()

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """(NX, NY, NZ) = ceil(size / pitch)."""
        return tuple(int(math.ceil(s / self.pitch - 1e-9)) for s in self.size)

    @property
    def interior(self) -> Region:
        """The xy box inside the one-cell boundary walls."""
        p = self.pitch
        nx, ny, _ = self.grid_shape
        return ((p, p), ((nx - 1) * p, (ny - 1) * p))

    def digest(self) -> str:
        """sha256 of the descriptor's canonical JSON (used in bank cache keys)."""
        text = json.dumps(dataclasses.asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


# --------------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------------


def _check_keys(d: dict[str, Any], cls: type, where: str) -> None:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
    allowed = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; allowed: {sorted(allowed)}")


def _is_num(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _pair(x: Any, where: str) -> tuple[float, float]:
    if _is_num(x):
        return (float(x), float(x))
    if (
        not isinstance(x, list | tuple)
        or len(x) != 2
        or not all(_is_num(v) for v in x)
        or float(x[0]) > float(x[1])
    ):
        raise ValueError(f"{where}: expected [min, max] (numbers, min <= max), got {x!r}")
    return (float(x[0]), float(x[1]))


def _region(x: Any, where: str) -> Region | None:
    if x is None:
        return None
    if (
        not isinstance(x, list | tuple)
        or len(x) != 2
        or any(
            not isinstance(c, list | tuple) or len(c) != 2 or not all(map(_is_num, c)) for c in x
        )
    ):
        raise ValueError(f"{where}: expected [[x0, y0], [x1, y1]] (numbers), got {x!r}")
    (x0, y0), (x1, y1) = x
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"{where}: empty region {x}")
    return ((float(x0), float(y0)), (float(x1), float(y1)))


def parse_descriptor(data: dict[str, Any], manifest: dict | None = None) -> SceneDescriptor:
    """Build and validate a descriptor from its JSON object.

    Args:
        data: the parsed JSON.
        manifest: asset manifest to check asset names and roles against (None: not checked).

    Raises:
        ValueError: on unknown keys, bad values or unknown / wrong-role assets.
    """
    if not isinstance(data, dict):
        raise ValueError(f"scene: expected a JSON object, got {type(data).__name__}")
    name = data.get("name", "<unnamed>")
    top = f"scene {name}"
    _check_keys(data, SceneDescriptor, top)
    for key in ("size", "pitch", "sensor_radius", "spawn"):
        if key not in data:
            raise ValueError(
                f"{top}: missing required key {key!r} (required: size, pitch, sensor_radius, spawn)"
            )
    sp = data["spawn"]
    _check_keys(sp, SpawnRules, f"{top}: spawn")
    if "region" not in sp:
        raise ValueError(f"{top}: spawn: missing required key 'region' ([[x0, y0], [x1, y1]])")
    spawn = SpawnRules(
        region=_region(sp["region"], f"{top}: spawn.region"),
        height=_pair(sp.get("height", (1.5, 3.0)), f"{top}: spawn.height"),
        **{
            k: _num(sp[k], f"{top}: spawn.{k}", 0.0)
            for k in ("clearance", "capsule_radius", "capsule_height")
            if k in sp
        },
    )
    groups = []
    obstacles = data.get("obstacles", [])
    if not isinstance(obstacles, list):
        raise ValueError(f"{top}: obstacles: expected a list, got {type(obstacles).__name__}")
    for i, g in enumerate(obstacles):
        where = f"{top}: obstacles[{i}]"
        _check_keys(g, ObstacleGroup, where)
        for key in ("asset", "count"):
            if key not in g:
                raise ValueError(f"{where}: missing required key {key!r}")
        groups.append(
            ObstacleGroup(
                asset=str(g["asset"]),
                count=_int(g["count"], where + ".count", 0),
                scale=_pair(g.get("scale", 1.0), where + ".scale"),
                region=_region(g.get("region"), where + ".region"),
            )
        )
    ob = data.get("objects", {})
    _check_keys(ob, ObjectRules, f"{top}: objects")
    assets_ = ob.get("assets", ())
    if not isinstance(assets_, list | tuple):
        raise ValueError(f"{top}: objects.assets: expected a list of asset names, got {assets_!r}")
    objects = ObjectRules(
        assets=tuple(str(a) for a in assets_),
        count=_int(ob.get("count", 0), f"{top}: objects.count", 0),
        pick=str(ob.get("pick", "random")),
        distance=_pair(ob.get("distance", (0.0, 1e9)), f"{top}: objects.distance"),
        gap=_num(ob.get("gap", 1.0), f"{top}: objects.gap", 0.0),
        region=_region(ob.get("region"), f"{top}: objects.region"),
    )
    rs = data.get("respawn", {})
    _check_keys(rs, RespawnRules, f"{top}: respawn")
    on = rs.get("on", False)
    if not isinstance(on, bool):
        raise ValueError(f"{top}: respawn.on: expected true or false, got {on!r}")
    respawn = RespawnRules(
        on=on,
        reserve=_int(rs.get("reserve", 0), f"{top}: respawn.reserve", 0),
        min_distance=_num(rs.get("min_distance", 5.0), f"{top}: respawn.min_distance", 0.0),
        destroy_after_s=_num(
            rs.get("destroy_after_s", 5.0), f"{top}: respawn.destroy_after_s", 0.0
        ),
    )
    size = data["size"]
    if not isinstance(size, list | tuple) or len(size) != 3:
        raise ValueError(f"{top}: size: expected [sx, sy, sz] in metres, got {size!r}")
    desc = SceneDescriptor(
        name=str(name),
        description=str(data.get("description", "")),
        size=tuple(_num(v, f"{top}: size[{i}]", 0.0, strict=True) for i, v in enumerate(size)),
        pitch=_num(data["pitch"], f"{top}: pitch", 0.0, strict=True),
        sensor_radius=_num(data["sensor_radius"], f"{top}: sensor_radius", 0.0, strict=True),
        mode=str(data.get("mode", "objects")),
        num_layouts=_int(data.get("num_layouts", 256), f"{top}: num_layouts", 1),
        obstacle_gap=_num(data.get("obstacle_gap", 0.5), f"{top}: obstacle_gap", 0.0),
        obstacles=tuple(groups),
        objects=objects,
        spawn=spawn,
        respawn=respawn,
    )
    _validate(desc, manifest)
    return desc


def _num(x: Any, where: str, low: float, strict: bool = False) -> float:
    """A finite JSON number >= ``low`` (> ``low`` when ``strict``)."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise ValueError(f"{where}: expected a number, got {x!r}")
    if x < low or (strict and x == low):
        raise ValueError(f"{where}: must be {'>' if strict else '>='} {low:g}, got {x!r}")
    return float(x)


def _int(x: Any, where: str, low: int) -> int:
    """A JSON integer >= ``low``."""
    if isinstance(x, bool) or not isinstance(x, int | float) or x != int(x):
        raise ValueError(f"{where}: expected an integer, got {x!r}")
    if x < low:
        raise ValueError(f"{where}: must be >= {low}, got {x!r}")
    return int(x)


def _validate(d: SceneDescriptor, manifest: dict | None) -> None:
    where = f"scene {d.name}"
    if len(d.size) != 3 or min(d.size) <= 0 or d.pitch <= 0:
        raise ValueError(f"{where}: size must be 3 positive numbers and pitch > 0")
    if d.mode not in MODES:
        raise ValueError(f"{where}: mode {d.mode!r} not in {MODES}")
    if d.objects.pick not in PICKS:
        raise ValueError(f"{where}: objects.pick {d.objects.pick!r} not in {PICKS}")
    if d.mode == "coverage" and d.objects.count:
        raise ValueError(f"{where}: mode 'coverage' has no objects of interest")
    if d.mode != "coverage" and (d.objects.count < 1 or not d.objects.assets):
        raise ValueError(f"{where}: mode {d.mode!r} needs objects.count >= 1 and assets")
    if d.num_layouts < 1 or any(g.count < 0 for g in d.obstacles):
        raise ValueError(f"{where}: num_layouts must be >= 1 and counts >= 0")
    r = d.respawn
    if r.on and (d.mode != "objects" or r.reserve < 1):
        raise ValueError(f"{where}: respawn.on needs mode 'objects' and respawn.reserve >= 1")
    if not r.on and r.reserve:
        raise ValueError(f"{where}: respawn.reserve must be 0 when respawn.on is false")
    if r.reserve < 0 or r.min_distance < 0 or r.destroy_after_s < 0:
        raise ValueError(f"{where}: respawn.reserve, min_distance and destroy_after_s must be >= 0")
    if min(d.grid_shape) < 3:
        raise ValueError(f"{where}: grid {d.grid_shape} too small for boundary walls")
    if manifest is None:
        return
    for g in d.obstacles:
        if g.asset not in manifest:
            raise ValueError(
                f"{where}: unknown obstacle asset {g.asset!r}; valid: {', '.join(sorted(manifest))}"
            )
    for a in d.objects.assets:
        if a not in manifest:
            raise ValueError(
                f"{where}: unknown object asset {a!r}; valid: {', '.join(sorted(manifest))}"
            )
        if manifest[a].role != assets.ROLE_OBJECT:
            raise ValueError(f"{where}: asset {a!r} is an obstacle, not an object of interest")


def with_respawn(desc: SceneDescriptor, respawn: bool | int | None) -> SceneDescriptor:
    """The descriptor with its respawn setting overridden (the env's ``respawn=`` override).

    Args:
        desc: the scene descriptor.
        respawn: None keeps the scene's setting; False turns respawn off (no reserve slots);
            True turns it on with the scene's reserve count; an int N >= 1 turns it on with N
            reserve slots (0 is the same as False).

    Raises:
        ValueError: for another value, or True on a scene without a reserve count.
    """
    if respawn is None:
        return desc
    if isinstance(respawn, bool):
        if not respawn:
            return dataclasses.replace(
                desc,
                respawn=RespawnRules(
                    min_distance=desc.respawn.min_distance,
                    destroy_after_s=desc.respawn.destroy_after_s,
                ),
            )
        if desc.respawn.reserve < 1:
            raise ValueError(
                f"scene {desc.name} has no respawn.reserve; pass respawn=N (reserve slots)"
            )
        out = dataclasses.replace(desc, respawn=dataclasses.replace(desc.respawn, on=True))
    elif isinstance(respawn, int) and respawn >= 0:
        if respawn == 0:
            return with_respawn(desc, False)
        out = dataclasses.replace(
            desc, respawn=dataclasses.replace(desc.respawn, on=True, reserve=int(respawn))
        )
    else:
        raise ValueError(
            "respawn must be None (the scene's setting), True, False or an int >= 0, "
            f"got {respawn!r}"
        )
    _validate(out, None)
    return out


# Scene files given by path (``--scene path/to/scene.json``), registered in this process.
_FILES: dict[str, Path] = {}


def is_scene_file(scene: str) -> bool:
    """Whether ``scene`` names a descriptor file (ends in ``.json`` or holds a path separator)
    rather than a scene of the scenes folder."""
    return scene.endswith(".json") or "/" in scene or os.sep in scene


def register_scene_file(path: str | os.PathLike) -> str:
    """Make a descriptor file usable as a scene name (``list_scenes``, ``load_scene``, the env).

    The name is the path as given, so a run's ``config.json`` records where the scene came from.

    Raises:
        ValueError: no such file, or a bad descriptor (the message names the file and the key).
    """
    key = str(path)
    file = Path(path).expanduser()
    if not file.is_file():
        raise ValueError(
            f"scene file {key} not found (a scene is a name from `python -m "
            "octovox_jax.scenes list` or a path to a descriptor .json)"
        )
    _FILES[key] = file.resolve()
    try:
        load_scene(key)  # the descriptor's errors now, naming the file
    except ValueError:
        del _FILES[key]
        raise
    return key


def scene_path(name: str) -> Path:
    """Path of ``scenes/<name>.json``, or of a registered scene file (the file need not exist)."""
    if name in _FILES:
        return _FILES[name]
    return assets.scenes_root() / f"{name}.json"


def list_scenes() -> list[str]:
    """Names of every scene descriptor in the scenes folder, sorted, then registered files."""
    root = assets.scenes_root()
    names = sorted(p.stem for p in root.glob("*.json")) if root.is_dir() else []
    return names + [k for k in _FILES if k not in names]


def load_scene(name: str) -> SceneDescriptor:
    """Load and validate ``scenes/<name>.json`` or a registered scene file.

    Raises:
        ValueError: for an unknown scene (the message lists the valid ones) or a bad descriptor
            (the message names the file and the key).
    """
    path = scene_path(name)
    if not path.is_file():
        if is_scene_file(name):
            raise ValueError(f"scene file {name} not found")
        raise ValueError(f"unknown scene {name!r}; valid scenes: {', '.join(list_scenes())}")
    try:
        data = json.loads(path.read_text())
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a text file ({e})") from e
    except json.JSONDecodeError as e:
        raise ValueError(
            f"{path}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})"
        ) from e
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
    stem = path.stem
    if name not in _FILES and data.get("name", name) != name:
        raise ValueError(f"{path}: 'name' is {data['name']!r}, expected {name!r}")
    data.setdefault("name", stem if name in _FILES else name)
    try:
        return parse_descriptor(data, assets.load_manifest())
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e
