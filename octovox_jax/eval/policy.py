"""Trained runs as evaluation policies: find a run, read its config, load its policy parameters.

A training run directory (``runs/<name>/`` by default) holds checkpoints written by
``octovox_jax.rl.checkpoint.save_checkpoint``: ``checkpoints/ckpt-<step>/{state.npz, meta.json}``,
where ``state.npz`` is the whole trainer ``RunnerState`` and ``meta.json`` lists every leaf's
path (``jax.tree_util.keystr``), shape and dtype plus free-form ``metadata``.

Only the actor's parameters are needed here. They are loaded by structure: the actor the run
trained (``rl.networks.Actor`` for PPO, ``rl.sac.SACActor`` for SAC, ``algorithm``) is built for the
run's network shape and observation layout, and its parameter tree is filled from the checkpoint's
leaves under ``.params['actor']`` (both trainers keep it there; ``rl.checkpoint.load_subtree``), so
no batched env state has to be rebuilt and a checkpoint cut down to the actor loads too. The run
then acts through the acting layer's policy object (``rl.acting``: PPO's clipped Gaussian, SAC's
``tanh``-squashed one), the trainer's own action mapping.

The run's settings come from, in order: ``<run>/config.json`` (``app.train.run_training`` writes
``{"args": TrainArgs + env_overrides, "observation_size", "config": PPOConfig, "hparams"}``), then
the latest checkpoint's ``metadata`` (``{"config", "hparams", "update", "env_steps"}``). Keys read
(dotted = nested; the first found wins):
    agent: ``args.agent`` | ``agent``
    scene: ``args.scene`` | ``scene`` (default island-large)
    env overrides: ``args.env_overrides`` | ``env_overrides`` (the test replaces the scene-bank
        and episode-length ones, ``TEST_OWNED_OVERRIDES``)
    network: ``config.network`` | ``network`` (fields of ``rl.networks.NetworkConfig``)
    algorithm: ``algorithm`` (default: "sac" for a checkpoint of ``rl.sac.SACRunner``, else "ppo")
    action clip: ``config.action_clip`` | ``action_clip`` (PPO; default 3, ML-Agents)
    SAC's log-std clamp and tanh epsilon: ``config.log_std_min``, ``config.log_std_max``,
        ``config.tanh_eps`` (``rl.sac.SACConfig``'s defaults)
    observation size: ``observation_size`` | ``args.observation_size`` (else the checkpointed
        env state's observation shapes, less the env axis)
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import jax
import numpy as np

from octovox_jax.env.env import OctovoxEnv, OctovoxState
from octovox_jax.eval.rollout import Policy
from octovox_jax.rl import acting
from octovox_jax.rl import checkpoint as ckpt_lib
from octovox_jax.rl.networks import Actor, NetworkConfig, example_obs
from octovox_jax.rl.sac import SACActor, SACConfig

DEFAULT_RUNS_DIR = "runs"
RUN_CONFIG_FILE = "config.json"
ACTOR_PREFIX = ".params['actor']"  # where both trainers' runner states keep the actor
OBS_PREFIX = ".env_state.obs"  # the checkpointed batched env state's observation, leaves [B, ...]
SAC_MARK = ".target_value"  # a field only rl.sac.SACRunner has
ALGORITHMS = ("ppo", "sac")
ACTION_SIZE = 4  # the drone's action (forward, lateral, vertical, yaw), OctovoxEnv.action_size
# Env overrides that belong to the training setup, not to the agent's observation layout: the
# evaluation replaces them (the test scene's own bank, the test episode length).
TEST_OWNED_OVERRIDES = ("num_layouts", "bank_seed", "max_steps", "scene")


class RunError(RuntimeError):
    """A run directory is missing, has no checkpoint, or cannot serve the requested test."""


@dataclass
class LoadedRun:
    """A training run ready to evaluate.

    Attributes:
        path: the run directory.
        name: its folder name.
        agent: the thesis agent name it was trained as.
        scene: the scene it was trained on.
        env_overrides: the env overrides it was trained with.
        network: the actor's network shape.
        action_clip: PPO's env action = clip(a, -c, c) / c (ML-Agents: 3).
        actor_params: the actor's parameter tree.
        algorithm: the trainer, "ppo" or "sac".
        config: the trainer config recorded with the run (SAC's log-std clamp is read from it).
        checkpoint: the checkpoint folder read.
        step: the checkpoint's step.
        observation_size: the observation sizes recorded with the run (None if not recorded).
    """

    path: Path
    name: str
    agent: str
    scene: str
    env_overrides: dict = field(default_factory=dict)
    network: NetworkConfig = NetworkConfig()
    action_clip: float = 3.0
    actor_params: Any = None
    checkpoint: Path | None = None
    step: int = 0
    observation_size: dict | None = None
    algorithm: str = "ppo"
    config: dict = field(default_factory=dict)


def actor_module(algorithm: str, network: NetworkConfig, action_size: int = ACTION_SIZE):
    """The actor network a run of ``algorithm`` trained (PPO's ``Actor``, SAC's ``SACActor``)."""
    if algorithm == "sac":
        return SACActor(network, action_size)
    return Actor(network, action_size)


def acting_policy(run: LoadedRun, action_size: int = ACTION_SIZE):
    """The run's policy object (``rl.acting``); act with ``.act(run.actor_params, obs, key)``."""
    actor = actor_module(run.algorithm, run.network, action_size)
    if run.algorithm == "sac":
        c = run.config
        return acting.SquashedGaussianPolicy(
            actor,
            float(c.get("log_std_min", SACConfig.log_std_min)),
            float(c.get("log_std_max", SACConfig.log_std_max)),
            float(c.get("tanh_eps", SACConfig.tanh_eps)),
        )
    return acting.GaussianPolicy(actor, run.action_clip)


def actor_shapes(
    algorithm: str, network: NetworkConfig, observation_size: dict, action_size: int = ACTION_SIZE
) -> Any:
    """The actor's parameter tree as ``jax.ShapeDtypeStruct``s for an observation layout."""
    actor = actor_module(algorithm, network, action_size)
    obs = example_obs(observation_size, 1)
    return jax.eval_shape(lambda: actor.init(jax.random.PRNGKey(0), obs))["params"]


def _layout(sizes: dict) -> dict[str, tuple[int, ...]]:
    return {k: (v,) if isinstance(v, int) else tuple(v) for k, v in sizes.items()}


def is_run_dir(path: str | os.PathLike) -> bool:
    """A folder with at least one complete checkpoint."""
    return bool(ckpt_lib.list_checkpoints(path))


def latest_run(runs_dir: str | os.PathLike = DEFAULT_RUNS_DIR) -> Path | None:
    """The run under ``runs_dir`` whose newest checkpoint is the most recent (None if none)."""
    root = Path(runs_dir)
    if not root.is_dir():
        return None
    best, best_t = None, -np.inf
    for d in sorted(root.iterdir()):
        if not d.is_dir() or not is_run_dir(d):
            continue
        newest = ckpt_lib.list_checkpoints(d)[-1]
        try:
            t = float(ckpt_lib.read_metadata(newest).get("time", newest.stat().st_mtime))
        except ckpt_lib.CheckpointError:
            t = newest.stat().st_mtime
        if t > best_t:
            best, best_t = d, t
    return best


def _get(d: dict, *paths: str) -> Any:
    for p in paths:
        cur: Any = d
        for part in p.split("."):
            if not isinstance(cur, dict) or part not in cur:
                cur = None
                break
            cur = cur[part]
        if cur is not None:
            return cur
    return None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _checkpoint_observation_size(meta: dict) -> dict | None:
    """The observation layout of the checkpointed env state (its leaves less the env axis)."""
    sizes = {}
    for leaf in meta["leaves"]:
        path = leaf["path"]
        if path == OBS_PREFIX:
            sizes["state"] = tuple(leaf["shape"][1:])  # a bare array (rl.storage.as_obs_dict)
        elif path.startswith(OBS_PREFIX + "['") and path.endswith("']"):
            sizes[path[len(OBS_PREFIX) + 2 : -2]] = tuple(leaf["shape"][1:])
    return sizes or None


def load_run(run_dir: str | os.PathLike) -> LoadedRun:
    """Read a run's settings and its latest checkpoint's actor parameters.

    Raises:
        RunError: missing folder or checkpoint, corrupt checkpoint, or no agent name recorded.
    """
    path = Path(run_dir)
    if not path.is_dir():
        raise RunError(f"no run directory {path}")
    try:
        ckpt = ckpt_lib.latest_checkpoint(path)
        meta = ckpt_lib.read_metadata(ckpt)
    except ckpt_lib.CheckpointError as e:
        raise RunError(f"run {path}: {e}") from e
    state = ckpt / "state.npz"
    if not state.is_file():
        raise RunError(f"checkpoint {ckpt} has no state.npz")
    if _sha256(state) != meta["sha256"]:
        raise RunError(f"checkpoint {ckpt}: state.npz is corrupt (checksum mismatch)")
    cfg: dict = {}
    cfg_file = path / RUN_CONFIG_FILE
    if cfg_file.is_file():
        try:
            cfg = json.loads(cfg_file.read_text())
        except json.JSONDecodeError as e:
            raise RunError(f"run {path}: unreadable {RUN_CONFIG_FILE} ({e})") from e
    extra = meta.get("metadata") or {}
    merged = {**extra, **cfg}
    agent = _get(merged, "args.agent", "agent")
    if not agent:
        raise RunError(f"run {path}: no agent name in {RUN_CONFIG_FILE} or checkpoint metadata")
    scene = _get(merged, "args.scene", "scene") or "island-large"
    overrides = dict(_get(merged, "args.env_overrides", "env_overrides") or {})
    net = _get(merged, "config.network", "network") or {}
    names = {f.name for f in fields(NetworkConfig)}
    network = NetworkConfig(**{k: v for k, v in net.items() if k in names})
    clip = float(_get(merged, "config.action_clip", "action_clip") or 3.0)
    algorithm = _get(merged, "algorithm")
    if algorithm is None:
        sac = any(leaf["path"].startswith(SAC_MARK) for leaf in meta["leaves"])
        algorithm = "sac" if sac else "ppo"
    if algorithm not in ALGORITHMS:
        raise RunError(f"run {path}: unknown algorithm {algorithm!r}; valid: {ALGORITHMS}")
    sizes = _get(merged, "observation_size", "args.observation_size")
    sizes = _checkpoint_observation_size(meta) if sizes is None else sizes
    if sizes is None:
        raise RunError(f"run {path}: no observation sizes recorded in {RUN_CONFIG_FILE} or {ckpt}")
    sizes = _layout(sizes)
    shapes = actor_shapes(algorithm, network, sizes)
    try:
        actor_params = ckpt_lib.load_subtree(ckpt, shapes, ACTOR_PREFIX)
    except ckpt_lib.CheckpointError as e:
        raise RunError(
            f"run {path} does not hold the {algorithm.upper()} actor of its network and "
            f"observations {sizes}: {e}"
        ) from e
    return LoadedRun(
        path=path,
        name=path.name,
        agent=str(agent),
        scene=str(scene),
        env_overrides=overrides,
        network=network,
        action_clip=clip,
        actor_params=actor_params,
        checkpoint=ckpt,
        step=int(meta.get("step", 0)),
        observation_size=sizes,
        algorithm=algorithm,
        config=dict(_get(merged, "config") or {}),
    )


def test_overrides(run: LoadedRun) -> dict:
    """The run's env overrides minus those the test sets itself (scene bank, episode length)."""
    return {k: v for k, v in run.env_overrides.items() if k not in TEST_OWNED_OVERRIDES}


def check_compatible(run: LoadedRun, env: OctovoxEnv, test: str) -> None:
    """Raise a one-line ``RunError`` when the run's actor cannot read the test env's observations.

    The actor was loaded for the run's observation layout (``load_run``), so the layouts must be
    equal.

    Args:
        run: the loaded run.
        env: the test env (built with the run's agent and overrides).
        test: the test's name, for the message.
    """
    want = _layout(env.observation_size)
    have = _layout(run.observation_size or {})
    if have != want:
        raise RunError(
            f"run {run.name} was trained for observations {have}, the {test} test gives "
            f"{want} (agent {run.agent}): it cannot be evaluated there"
        )


def network_policy(run: LoadedRun, env: OctovoxEnv, deterministic: bool = False) -> Policy:
    """The run's actor (PPO or SAC) as a batched evaluation policy.

    Args:
        run: the loaded run.
        env: the test env.
        deterministic: act with the Gaussian's mean; by default actions are sampled, as
            ML-Agents' inference does unless "deterministic inference" is set.

    Returns:
        ``policy(obs, core, key) -> f32[E, 4]``: the trainer's own action mapping of the
        (sampled) action (PPO ``clip(a, -c, c) / c``, SAC ``tanh``).
    """
    pol = acting_policy(run, env.action_size)
    params = run.actor_params
    keys = tuple(env.observation_size)

    def act(obs: dict, core: OctovoxState, key: jax.Array) -> jax.Array:
        del core
        return pol.act(params, {k: obs[k] for k in keys}, key, deterministic)

    return act
