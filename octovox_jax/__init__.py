"""octovox_jax: a vectorized JAX simulator and trainer for active-vision exploration drones.

Public API::

    import octovox_jax as ov
    ov.list_agents(); ov.list_scenes()
    env = ov.make("explorer-entropy-8", scene="island-large")
    state = env.reset(jax.random.PRNGKey(0))
    state = env.step(state, action)
    gym_env = ov.OctovoxGymEnv("explorer-entropy-8", scene="island-small")  # needs gymnasium
    vec_env = ov.OctovoxVectorEnv(64, "explorer-entropy-8", scene="island-small")
    # importing either registers the Gymnasium ids octovox/<scene>-v0
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["list_agents", "list_scenes", "make"]
# Lazy (module ``__getattr__``): importing octovox_jax must not import gymnasium, an optional
# dependency. Left out of ``__all__`` so that ``from octovox_jax import *`` does not need it either.
_LAZY = {"OctovoxGymEnv": "octovox_jax.env.gym", "OctovoxVectorEnv": "octovox_jax.env.gym"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'octovox_jax' has no attribute {name!r}")


def list_scenes() -> list[str]:
    """Names of every scene shipped under ``scenes/``."""
    from octovox_jax.scenes.descriptor import list_scenes as _list

    return _list()


def list_agents() -> list[str]:
    """Names of the registered base agents (modifiers combine with them, see ``env.agents``)."""
    from octovox_jax.env.agents import list_agents as _list

    return _list()


def make(agent: str = "explorer-entropy-8", scene: str = "island-large", **overrides):
    """Build an unbatched Brax-API environment for a thesis agent on a scene.

    Args:
        agent: a thesis run name, e.g. "explorer-entropy-8" or "pathak-16-constr-nospeed".
        scene: a scene name from ``list_scenes()``.
        **overrides: fields of the environment config to replace (e.g. ``num_layouts=64``).

    Raises:
        ValueError: for an unknown agent, modifier, scene or override, listing the valid ones.
    """
    from octovox_jax.env.env import make_env

    return make_env(agent, scene=scene, **overrides)
