"""The scene bank: many randomized layouts of one scene as dense device arrays.

The contract between the host-side builder (``scenes.builder.build_bank``, NumPy) and everything
on the step path (collisions, ray fan, scanner, octree, detector). The arrays are shared by every
env and never copied per env: an env carries only the integer index of its layout.

Metres, z up, the scene is the box ``[0, size)`` over the ground plane z = 0; occupancy cell
(i, j, k) spans ``[i, i + 1) * pitch`` along x (likewise y, z). ``occ`` codes: 0 empty, 1 boundary
wall (the outer ring of cells in x and y), 2 obstacle, 3 + k object slot k (with respawn the last
``SceneInfo.reserve_objects`` slots are reserves, docs/respawn.md). Objects keep their own voxel
grids: ``asset_grid`` maps a local cell to its index in the asset's shell-voxel list (-1 for empty
and buried cells), ``world = obj_pos + Rz(obj_yaw) @ local``. docs/scenes.md has the full layout.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from flax import struct

# Material codes (see module docstring).
EMPTY = 0
BOUNDARY = 1
OBSTACLE = 2
OBJECT0 = 3

# The 20 Pascal VOC classes, in the usual order; class ids index this tuple.
VOC_CLASSES = (
    "aeroplane",
    "bicycle",
    "bird",
    "boat",
    "bottle",
    "bus",
    "car",
    "cat",
    "chair",
    "cow",
    "diningtable",
    "dog",
    "horse",
    "motorbike",
    "person",
    "pottedplant",
    "sheep",
    "sofa",
    "train",
    "tvmonitor",
)


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """Static (hashable) facts about a built bank: everything that sets an array shape.

    Attributes:
        name: scene name, e.g. "island-large".
        size: (sx, sy, sz) extent of the scene volume in metres.
        pitch: world occupancy cell edge in metres.
        grid_shape: (NX, NY, NZ) = ceil(size / pitch).
        num_layouts: L, number of layouts in the bank.
        max_objects: K, object slots per layout (padded; unused slots have class -1).
        max_voxels: V, voxels per object slot (padded).
        asset_grid_size: G, edge of every asset's local voxel index grid (cells).
        sensor_radius: grid-sensor range in metres.
        mode: "objects" (all objects present), "sequential" (darpa-obj: one at a time, next
            appears when the current is scanned) or "coverage" (darpa-env: no objects, coverage
            scored on the lower half of the volume).
        seed: the seed the bank was sampled with.
        reserve_objects: R, the last R of the K slots are respawn reserves: inactive at the start,
            one becomes active each time an object is fully scanned (0: no respawn;
            docs/respawn.md).
        respawn_min_distance: xy metres a respawned object keeps from the completed one when a
            reserve that far is left.
        respawn_destroy_s: a completed object is removed this many seconds after its completion
            (only with reserves).
    """

    name: str
    size: tuple[float, float, float]
    pitch: float
    grid_shape: tuple[int, int, int]
    num_layouts: int
    max_objects: int
    max_voxels: int
    asset_grid_size: int
    sensor_radius: float
    mode: str = "objects"
    seed: int = 0
    reserve_objects: int = 0
    respawn_min_distance: float = 5.0
    respawn_destroy_s: float = 5.0


@struct.dataclass
class SceneBank:
    """Dense arrays of L layouts. Shapes use L layouts, K object slots, V voxels per object,
    A object assets, G asset-grid edge, NX x NY x NZ world cells.

    Every field is a device (or NumPy) array; ``info`` is static metadata.
    """

    occ: jax.Array  # uint8[L, NX, NY, NZ] material codes (module docstring)
    obj_class: jax.Array  # int32[L, K] VOC class id per slot, -1 for an empty slot
    obj_asset: jax.Array  # int32[L, K] asset index per slot (0 for an empty slot)
    obj_pos: jax.Array  # float32[L, K, 3] world position of the object's local origin
    obj_yaw: jax.Array  # float32[L, K] yaw of the object about +z (radians)
    vox_pos: jax.Array  # float32[L, K, V, 3] world centres of the object's surface voxels
    vox_valid: jax.Array  # bool[L, K, V] true for real (non-padding) voxels
    spawn_pos: jax.Array  # float32[L, 3] drone spawn position (capsule centre)
    spawn_yaw: jax.Array  # float32[L] drone spawn yaw (radians)
    asset_grid: jax.Array  # int32[A, G, G, G] voxel index at each local cell, -1 where empty
    asset_origin: jax.Array  # float32[A, 3] local-frame position of asset_grid's corner (0, 0, 0)
    asset_pitch: jax.Array  # float32[A] asset voxel edge in metres
    info: SceneInfo = struct.field(pytree_node=False)

    @property
    def nbytes(self) -> int:
        """Total bytes of the bank's arrays."""
        return int(sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(self)))
