"""Scenes (host-only): mesh assets, scene descriptors, voxelization and the scene bank.

Typical use::

    from octovox_jax.scenes import build_bank, list_scenes
    bank = build_bank("island-large", num_layouts=256, seed=0)
"""

from octovox_jax.scenes.bank import (
    BOUNDARY,
    EMPTY,
    OBJECT0,
    OBSTACLE,
    VOC_CLASSES,
    SceneBank,
    SceneInfo,
)
from octovox_jax.scenes.builder import build_bank
from octovox_jax.scenes.descriptor import SceneDescriptor, list_scenes, load_scene

__all__ = [
    "BOUNDARY",
    "EMPTY",
    "OBJECT0",
    "OBSTACLE",
    "VOC_CLASSES",
    "SceneBank",
    "SceneDescriptor",
    "SceneInfo",
    "build_bank",
    "list_scenes",
    "load_scene",
]
