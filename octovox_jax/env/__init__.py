"""The env: agent registry, observations, rewards, the Brax ``Env`` (``env.py``), batching and
auto-reset wrappers and the Gymnasium adapters (``gym.py``: one env, the batched env as a vector
env, and the ``octovox/<scene>-v0`` ids).
"""

import octovox_jax._mjx_import  # noqa: F401  (first: it drops MJX's notice that Warp is absent)
