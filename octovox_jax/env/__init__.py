"""The env: agent registry, observations, rewards, the Brax ``Env`` (``env.py``), batching and
auto-reset wrappers, the scripted controller, the scannable-voxel rule and the Gymnasium adapter.
"""

import octovox_jax._mjx_import  # noqa: F401  (first: it drops MJX's notice that Warp is absent)
