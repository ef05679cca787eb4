"""Sensors: what the drone can see of the scene bank.

``raycast`` casts rays against the bank (exact first hits on voxel geometry, empty space skipped);
``grid_sensor`` is the spherical grid sensor and ``scanner`` the voxel scanner, both built on it,
per env (unbatched) and jit-safe; the env vmaps. ``visibility`` is a host-side precompute on the
scanner's rule: which object voxels some reachable drone pose can ever see. ``testing`` builds
hand-made banks for the sensor tests and benchmarks.
"""
