"""A Gymnasium adapter: one octovox env as a ``gymnasium.Env`` (NumPy in, NumPy out).

For tools that speak the Gymnasium API (Stable-Baselines3, ``gymnasium.utils.env_checker``), not
for training at scale: every call moves one decision's arrays between host and device. Actions
``Box([-1, 1]^4, float32)``; observations ``Dict({"state": f32[D], "grid": f32[27, 60, 4]})``
(blind agents have no "grid"); ``terminated`` is any terminal state, ``truncated`` the step limit;
``info`` holds the env's metrics as floats. ``reset(seed=s)`` draws the episode's JAX key from
``np_random``, so it replays the same episode for the same actions.

``OctovoxVectorEnv`` is the batched JAX env behind ``gymnasium.vector.VectorEnv``, resetting an
ended episode within the same step (``AutoresetMode.SAME_STEP``; the finished episode's metrics in
``info["final_info"]``, no ``final_obs``). Importing this module registers ``octovox/<scene>-v0``
for every scene, with the agent and env overrides as keywords. The README's "Gymnasium" section
has examples. gymnasium is an optional dependency (the ``test`` extra).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
    from gymnasium.utils import seeding
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as err:  # pragma: no cover - exercised in a subprocess by the tests
    raise ImportError(
        "octovox_jax.env.gym needs gymnasium, which is not installed: "
        "pip install gymnasium (or the package's [test] extra)"
    ) from err

from octovox_jax.api import TRUNCATION, step_report
from octovox_jax.env.env import OctovoxEnv, make_env
from octovox_jax.env.wrappers import wrap_for_training
from octovox_jax.hoist import hoisted_jit

ID_PREFIX = "octovox/"
ID_VERSION = "-v0"


def _spaces(env: OctovoxEnv) -> tuple[spaces.Box, spaces.Dict]:
    """One env's action and observation spaces."""
    action = spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
    parts = {}
    for name, shape in env.observation_size.items():
        # The grid's channels are one-hot or distance-coded in [0, 1]; the vector part holds
        # unbounded quantities (speeds, angles, counts) and is left unbounded.
        low, high = (0.0, 1.0) if name == "grid" else (-np.inf, np.inf)
        parts[name] = spaces.Box(low, high, shape, np.float32)
    return action, spaces.Dict(parts)


def _episode_key(rng: np.random.Generator) -> np.ndarray:
    """An episode's JAX key (u32[2]) drawn from a Gymnasium ``np_random``."""
    return rng.integers(0, 2**32, size=2, dtype=np.uint32)


class OctovoxGymEnv(gymnasium.Env):
    """One unbatched octovox env behind the Gymnasium API.

    Args:
        agent: a thesis run name (see ``octovox_jax.list_agents()``).
        scene: a scene name (see ``octovox_jax.list_scenes()``).
        env: an already built ``OctovoxEnv`` to wrap instead (``agent``, ``scene`` and
            ``overrides`` are then ignored).
        **overrides: env config overrides, as for ``octovox_jax.make`` (e.g. ``num_layouts=16``,
            ``max_steps=8000``).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        agent: str = "explorer-entropy-8",
        scene: str = "island-large",
        *,
        env: OctovoxEnv | None = None,
        **overrides: Any,
    ):
        self.octovox = env if env is not None else make_env(agent, scene, **overrides)
        self.action_space, self.observation_space = _spaces(self.octovox)
        self.max_episode_steps = self.octovox.config.episode.max_steps
        self._reset = hoisted_jit(self.octovox.reset)
        self._step = hoisted_jit(self.octovox.step)
        self.state = None  # the brax State of the current episode (device arrays)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, float]]:
        """A new episode: a layout and spawn pose drawn from the scene bank.

        Args:
            seed: reseeds ``np_random`` (and so every later episode) when given.
            options: unused (accepted for the Gymnasium API).

        Returns:
            (observation, info) of the first decision.
        """
        super().reset(seed=seed)
        self.state = self._reset(jnp.asarray(_episode_key(self.np_random)))
        obs, metrics = jax.device_get((self.state.obs, self.state.metrics))
        return self._obs(obs), self._info(metrics)

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, float]]:
        """One decision (0.1 s) with ``action`` f32[4] in [-1, 1].

        Returns:
            (observation, reward, terminated, truncated, info).

        Raises:
            RuntimeError: before the first ``reset``.
            ValueError: for an action that does not have 4 values.
        """
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        self.state = self._step(self.state, a)
        s = self.state
        obs, reward, done, trunc, metrics = jax.device_get(
            (s.obs, s.reward, s.done, s.info[TRUNCATION], s.metrics)
        )
        truncated = bool(trunc > 0)
        terminated = bool(done > 0) and not truncated
        return self._obs(obs), float(reward), terminated, truncated, self._info(metrics)

    def _obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        # Fresh, writable arrays: the caller may keep or modify them.
        return {k: np.array(obs[k], np.float32) for k in self.observation_space.spaces}

    @staticmethod
    def _info(metrics: dict[str, np.ndarray]) -> dict[str, float]:
        return {k: float(v) for k, v in metrics.items()}


class OctovoxVectorEnv(VectorEnv):
    """``num_envs`` octovox envs stepped together by the batched JAX env (see the module docstring).

    Args:
        num_envs: how many envs (the batch size of every array).
        agent: a thesis run name (see ``octovox_jax.list_agents()``).
        scene: a scene name (see ``octovox_jax.list_scenes()``).
        env: an already built ``OctovoxEnv`` to batch instead (``agent``, ``scene`` and
            ``overrides`` are then ignored).
        **overrides: env config overrides, as for ``octovox_jax.make``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        agent: str = "explorer-entropy-8",
        scene: str = "island-large",
        *,
        env: OctovoxEnv | None = None,
        **overrides: Any,
    ):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.octovox = env if env is not None else make_env(agent, scene, **overrides)
        self.batched = wrap_for_training(self.octovox)
        self.single_action_space, self.single_observation_space = _spaces(self.octovox)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.max_episode_steps = self.octovox.config.episode.max_steps
        self._reset = hoisted_jit(self.batched.reset)
        self._step = hoisted_jit(self.batched.step)
        self.state = None  # the batched brax State (device arrays, leaves [num_envs, ...])

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """New episodes in every env.

        Args:
            seed: an int reseeds ``np_random``, which draws every env's episode key; a list of
                ``num_envs`` ints gives env ``i`` the episode that ``OctovoxGymEnv.reset(seed=
                seed[i])`` gives.
            options: unused (accepted for the Gymnasium API).

        Returns:
            (observations, info) with leading axis ``num_envs``.

        Raises:
            ValueError: a seed list of the wrong length.
        """
        if isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != self.num_envs:
                raise ValueError(f"seed list has {len(seed)} entries, expected {self.num_envs}")
            super().reset(seed=int(seed[0]))  # later unseeded resets continue from here
            keys = np.stack([_episode_key(seeding.np_random(int(s))[0]) for s in seed])
        else:
            super().reset(seed=seed)
            keys = np.stack([_episode_key(self.np_random) for _ in range(self.num_envs)])
        self.state = self._reset(jnp.asarray(keys))
        obs, metrics = jax.device_get((self.state.obs, self.state.metrics))
        return self._obs(obs), self._info(metrics)

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One decision in every env with ``actions`` f32[num_envs, 4] in [-1, 1].

        Returns:
            (observations, rewards f64[n], terminated bool[n], truncated bool[n], info).

        Raises:
            RuntimeError: before the first ``reset``.
            ValueError: for actions of another shape.
        """
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {a.shape}")
        self.state = self._step(self.state, jnp.asarray(a))
        s, report = self.state, step_report(self.state)
        obs, reward, done, trunc, metrics, final = jax.device_get(
            (s.obs, s.reward, s.done, report.truncation, s.metrics, report.episode_metrics)
        )
        truncated = np.asarray(trunc) > 0
        terminated = (np.asarray(done) > 0) & ~truncated
        info = self._info(metrics)
        ended = terminated | truncated
        if ended.any():
            info["final_info"] = self._info(final, mask=ended)
            info["_final_info"] = ended
        return self._obs(obs), np.asarray(reward, np.float64), terminated, truncated, info

    def _obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: np.array(obs[k], np.float32) for k in self.single_observation_space.spaces}

    def _info(self, metrics: dict[str, np.ndarray], mask: np.ndarray | None = None) -> dict:
        # Gymnasium's vector info layout: an array per key and a bool mask "_<key>" of the envs
        # that hold it.
        mask = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, bool)
        out: dict[str, Any] = {}
        for k, v in metrics.items():
            out[k] = np.asarray(v, np.float64)
            out[f"_{k}"] = mask.copy()
        return out


def env_ids() -> list[str]:
    """The registered ids, one per scene: ``octovox/<scene>-v0``."""
    from octovox_jax.scenes.descriptor import list_scenes

    return [f"{ID_PREFIX}{scene}{ID_VERSION}" for scene in list_scenes()]


def register_envs() -> list[str]:
    """Register ``env_ids()`` with Gymnasium (done on import; repeating it is harmless)."""
    ids = env_ids()
    for env_id in ids:
        if env_id in gymnasium.registry:
            continue
        scene = env_id[len(ID_PREFIX) : -len(ID_VERSION)]
        gymnasium.register(
            env_id,
            entry_point=f"{__name__}:OctovoxGymEnv",
            vector_entry_point=f"{__name__}:OctovoxVectorEnv",
            kwargs={"scene": scene},
        )
    return ids


register_envs()
