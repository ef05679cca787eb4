"""The MJX drone: MJCF model, Unity-equivalent actuation, grid collisions.

``Drone(DroneConfig(), scene_size)`` builds the MuJoCo/MJX models once; ``drone.reset`` and
``drone.step`` are pure, jit-safe functions of one env (vmap them over envs).
"""

import octovox_jax._mjx_import  # noqa: F401  (first: it drops MJX's notice that Warp is absent)
from octovox_jax.physics.collision import PoseHits, capsule_hits, cells_per_axis
from octovox_jax.physics.config import KINEMATIC, PHYSICS, DroneConfig, DroneParams, steady_speed
from octovox_jax.physics.drone import (
    Contact,
    Drone,
    DroneState,
    body_to_world,
    sanitize_action,
    target_velocity,
    world_to_body,
)
from octovox_jax.physics.model import XML_PATH, ModelInfo, build_model, build_spec, model_info

__all__ = [
    "KINEMATIC",
    "PHYSICS",
    "XML_PATH",
    "Contact",
    "Drone",
    "DroneConfig",
    "DroneParams",
    "DroneState",
    "ModelInfo",
    "PoseHits",
    "body_to_world",
    "build_model",
    "build_spec",
    "capsule_hits",
    "cells_per_axis",
    "model_info",
    "sanitize_action",
    "steady_speed",
    "target_velocity",
    "world_to_body",
]
