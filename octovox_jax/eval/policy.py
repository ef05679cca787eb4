"""Trained runs as evaluation policies: find a run, read its config, load its policy parameters.

A training run directory (``runs/<name>/`` by default) holds checkpoints written by
``octovox_jax.rl.checkpoint.save_checkpoint``: ``checkpoints/ckpt-<step>/{state.npz, meta.json}``,
where ``state.npz`` is the whole trainer ``RunnerState`` and ``meta.json`` lists every leaf's
path (``jax.tree_util.keystr``), shape and dtype plus free-form ``metadata``.

Only the actor's parameters are needed here, so they are read straight from the leaves whose path
starts with ``.params['actor']`` (no batched env state has to be rebuilt to load them), and their
tree is rebuilt from those paths. They are then checked against a fresh ``ActorCritic`` actor for
the *test* env's observation layout, so a run trained for another layout fails with one line.

The run's settings come from, in order: ``<run>/config.json`` (``app.train.run_training`` writes
``{"args": TrainArgs + env_overrides, "observation_size", "config": PPOConfig, "hparams"}``), then
the latest checkpoint's ``metadata`` (``{"config", "hparams", "update", "env_steps"}``). Keys read
(dotted = nested; the first found wins):
    agent: ``args.agent`` | ``agent``
    scene: ``args.scene`` | ``scene`` (default island-large)
    env overrides: ``args.env_overrides`` | ``env_overrides`` (the test replaces the scene-bank
        and episode-length ones, ``TEST_OWNED_OVERRIDES``)
    network: ``config.network`` | ``network`` (fields of ``rl.networks.NetworkConfig``)
    action clip: ``config.action_clip`` | ``action_clip`` (default 3, ML-Agents)
    observation size: ``observation_size`` | ``args.observation_size`` (checked when present)
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.env.env import OctovoxEnv, OctovoxState
from octovox_jax.eval.rollout import Policy
from octovox_jax.rl import checkpoint as ckpt_lib
from octovox_jax.rl.networks import Actor, NetworkConfig, example_obs

DEFAULT_RUNS_DIR = "runs"
RUN_CONFIG_FILE = "config.json"
ACTOR_PREFIX = ".params['actor']"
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
        action_clip: env action = clip(a, -c, c) / c (ML-Agents: 3).
        actor_params: the actor's parameter tree.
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


def _keys(path: str) -> list[str]:
    """``"['actor']['Dense_0']['kernel']"`` -> ``["actor", "Dense_0", "kernel"]``."""
    return re.findall(r"\['([^']*)'\]", path)


def _actor_from_npz(ckpt: Path, meta: dict) -> dict:
    """The actor's parameter tree from a checkpoint's leaves under ``.params['actor']``."""
    state = ckpt / "state.npz"
    if not state.is_file():
        raise RunError(f"checkpoint {ckpt} has no state.npz")
    tree: dict = {}
    try:
        with np.load(state, allow_pickle=False) as npz:
            for i, leaf in enumerate(meta["leaves"]):
                path = leaf["path"]
                if not path.startswith(ACTOR_PREFIX):
                    continue
                node = tree
                keys = _keys(path[len(ACTOR_PREFIX) :])
                for k in keys[:-1]:
                    node = node.setdefault(k, {})
                node[keys[-1]] = jnp.asarray(npz[f"leaf_{i:05d}"])
    except (OSError, ValueError, KeyError) as e:
        raise RunError(f"checkpoint {ckpt}: unreadable state.npz ({e})") from e
    if not tree:
        raise RunError(f"checkpoint {ckpt} holds no actor parameters ({ACTOR_PREFIX}...)")
    return tree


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
    return LoadedRun(
        path=path, name=path.name, agent=str(agent), scene=str(scene), env_overrides=overrides,
        network=network, action_clip=clip, actor_params=_actor_from_npz(ckpt, meta),
        checkpoint=ckpt, step=int(meta.get("step", 0)),
        observation_size=_get(merged, "observation_size", "args.observation_size"),
    )  # fmt: skip


def test_overrides(run: LoadedRun) -> dict:
    """The run's env overrides minus those the test sets itself (scene bank, episode length)."""
    return {k: v for k, v in run.env_overrides.items() if k not in TEST_OWNED_OVERRIDES}


def check_compatible(run: LoadedRun, env: OctovoxEnv, test: str) -> None:
    """Raise a one-line ``RunError`` when the run's actor cannot read the test env's observations.

    Args:
        run: the loaded run.
        env: the test env (built with the run's agent and overrides).
        test: the test's name, for the message.
    """
    want = {k: tuple(v) for k, v in env.observation_size.items()}
    if run.observation_size is not None:
        have = {k: tuple(v) if not isinstance(v, int) else (v,) for k, v in
                run.observation_size.items()}  # fmt: skip
        if have != want:
            raise RunError(
                f"run {run.name} was trained for observations {have}, the {test} test gives "
                f"{want} (agent {run.agent}): it cannot be evaluated there"
            )
    actor = Actor(run.network, env.action_size)
    expected = jax.eval_shape(lambda: actor.init(jax.random.PRNGKey(0), example_obs(want, 1)))
    exp_flat = {jax.tree_util.keystr(p): v.shape for p, v in
                jax.tree_util.tree_flatten_with_path(expected["params"])[0]}  # fmt: skip
    got_flat = {jax.tree_util.keystr(p): np.shape(v) for p, v in
                jax.tree_util.tree_flatten_with_path(run.actor_params)[0]}  # fmt: skip
    if exp_flat != got_flat:
        diff = sorted(k for k in exp_flat.keys() | got_flat.keys()
                      if exp_flat.get(k) != got_flat.get(k))  # fmt: skip
        k = diff[0]
        raise RunError(
            f"run {run.name} (agent {run.agent}) does not fit the {test} test's observations "
            f"{want}: actor parameter {k} is {got_flat.get(k)}, the layout needs {exp_flat.get(k)}"
        )


def network_policy(run: LoadedRun, env: OctovoxEnv, deterministic: bool = False) -> Policy:
    """The run's actor as a batched policy.

    Args:
        run: the loaded run.
        env: the test env.
        deterministic: act with the Gaussian's mean; by default actions are sampled, as
            ML-Agents' inference does unless "deterministic inference" is set.

    Returns:
        ``policy(obs, core, key) -> f32[E, 4]``: ``clip(a, -c, c) / c`` of the (sampled) action,
        the trainer's own action mapping.
    """
    actor = Actor(run.network, env.action_size)
    params = run.actor_params
    clip = run.action_clip
    keys = tuple(env.observation_size)

    def act(obs: dict, core: OctovoxState, key: jax.Array) -> jax.Array:
        del core
        mean, log_std = actor.apply({"params": params}, {k: obs[k] for k in keys})
        a = mean
        if not deterministic:
            a = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
        return jnp.clip(a, -clip, clip) / clip

    return act
