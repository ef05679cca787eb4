"""Checkpoints of any pytree (the trainer's ``RunnerState``): ``.npz`` arrays + JSON metadata.

Layout: ``<run_dir>/checkpoints/ckpt-<step:010d>/{state.npz, meta.json}``. A checkpoint is written
into a temporary folder next to it and renamed into place, so a crash leaves either the old set or
the new checkpoint, never half of one; the newest ``keep`` (5, ML-Agents' ``keep_checkpoints``) are
kept, the older ones removed only once the new one is complete. ``meta.json`` holds the step, the
leaf paths, shapes and dtypes, the SHA-256 of ``state.npz`` and free-form metadata (config,
hyperparameters), in strict JSON (an infinite float is the string ``"inf"``). Temporary folders
left by a killed writer are removed by the next save (``remove_orphans``).

Loading checks all of it against a *target* pytree of the expected structure (e.g. a freshly
initialized runner state, or its ``jax.eval_shape``) and raises ``CheckpointError`` with a one-line
message for a missing, corrupt or mismatched checkpoint; it never falls back to a fresh start.
``latest_intact_checkpoint`` skips corrupt newest checkpoints for an older intact one and says so.
Leaves come back with the target's sharding when it has one, so a data-parallel run resumes onto
its devices. In a multi-host run every process must call ``save_checkpoint`` (arrays are gathered
collectively) and process 0 writes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import sys
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

PyTree = Any
_NAME = re.compile(r"^ckpt-(\d{10})$")
_ORPHAN = re.compile(r"^(\.tmp|\.stale)-\d{10}-(?:(\d+)-)?\d+$")
_STATE = "state.npz"
_META = "meta.json"
FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, corrupt or does not fit the expected state."""


def checkpoint_dir(run_dir: str | os.PathLike) -> Path:
    return Path(run_dir) / "checkpoints"


def list_checkpoints(run_dir: str | os.PathLike) -> list[Path]:
    """Complete checkpoints of a run, oldest first."""
    root = checkpoint_dir(run_dir)
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and _NAME.match(p.name)]
    return sorted(found, key=lambda p: int(_NAME.match(p.name).group(1)))


def latest_checkpoint(
    run_dir: str | os.PathLike, notice: Callable[[str], None] | None = None
) -> Path:
    """The newest intact checkpoint of ``run_dir`` (``latest_intact_checkpoint``)."""
    return latest_intact_checkpoint(run_dir, notice)


def latest_intact_checkpoint(
    run_dir: str | os.PathLike, notice: Callable[[str], None] | None = None
) -> Path:
    """The newest checkpoint of ``run_dir`` that passes ``verify_checkpoint``.

    Corrupt newer ones are skipped (and reported through ``notice``, default stderr).

    Raises:
        CheckpointError: no checkpoint, or none intact (the newest one's error, naming them all).
    """
    found = list_checkpoints(run_dir)
    if not found:
        raise CheckpointError(f"no checkpoint under {checkpoint_dir(run_dir)}")
    errors = []
    for path in reversed(found):
        try:
            verify_checkpoint(path)
        except CheckpointError as e:
            errors.append(str(e))
            continue
        if errors:
            say = notice or (lambda m: print(m, file=sys.stderr))
            say(f"note: skipped {len(errors)} corrupt checkpoint(s) ({errors[0]}); using {path}")
        return path
    raise CheckpointError(
        f"{errors[0]}; no older checkpoint under {checkpoint_dir(run_dir)} is intact either"
    )


def strict_json(x: Any) -> Any:
    """``x`` with every non-finite float as a string (``"inf"``, ``"-inf"``, ``"nan"``), so that
    ``json.dumps(..., allow_nan=False)`` writes strict JSON; ``float()`` reads them back."""
    if isinstance(x, dict):
        return {k: strict_json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [strict_json(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return repr(x)
    return x


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_orphans(run_dir: str | os.PathLike) -> list[Path]:
    """Remove the ``.tmp-*``/``.stale-*`` folders of writers that are no longer running (a killed
    save); returns the folders removed."""
    root = checkpoint_dir(run_dir)
    if not root.is_dir():
        return []
    removed = []
    for p in root.iterdir():
        m = _ORPHAN.match(p.name)
        if m is None:
            continue
        pid = int(m.group(2)) if m.group(2) else None
        if pid is not None and pid != os.getpid() and _pid_alive(pid):
            continue  # another live process is writing it
        if pid == os.getpid() and m.group(1) == ".tmp":
            continue  # ours, in progress
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def state_nbytes(state: PyTree) -> int:
    """Bytes of the arrays of ``state`` (arrays or ``jax.ShapeDtypeStruct``): a checkpoint's size
    on disk, less a few kilobytes of headers and metadata."""
    total = 0
    for leaf in jax.tree_util.tree_leaves(state):
        if _is_key(leaf):
            leaf = jax.eval_shape(jax.random.key_data, leaf)
        total += int(np.prod(leaf.shape, dtype=np.int64)) * np.dtype(leaf.dtype).itemsize
    return total


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_host(x: Any) -> np.ndarray:
    if _is_key(x):
        x = jax.random.key_data(x)
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        x = multihost_utils.process_allgather(x, tiled=True)
    return np.asarray(x)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_checkpoint(
    run_dir: str | os.PathLike,
    state: PyTree,
    step: int,
    metadata: dict | None = None,
    keep: int = 5,
) -> Path:
    """Write ``state`` as checkpoint ``step`` atomically and prune to the newest ``keep``.

    Args:
        run_dir: the run directory.
        state: any pytree of arrays (typed PRNG keys included).
        step: an increasing counter naming the checkpoint (e.g. updates done).
        metadata: JSON-serializable extras stored in ``meta.json`` under ``"metadata"``.
        keep: how many checkpoints to keep (oldest removed first).

    Returns:
        The checkpoint's folder.
    """
    leaves_with_paths = jax.tree_util.tree_flatten_with_path(state)[0]
    arrays = [_to_host(leaf) for _, leaf in leaves_with_paths]
    root = checkpoint_dir(run_dir)
    final = root / f"ckpt-{step:010d}"
    if jax.process_index() != 0:
        return final
    root.mkdir(parents=True, exist_ok=True)
    remove_orphans(run_dir)
    tmp = root / f".tmp-{step:010d}-{os.getpid()}-{time.time_ns()}"
    tmp.mkdir()
    try:
        with open(tmp / _STATE, "wb") as f:
            np.savez(f, **{f"leaf_{i:05d}": a for i, a in enumerate(arrays)})
            f.flush()
            os.fsync(f.fileno())
        meta = {
            "format_version": FORMAT_VERSION,
            "step": int(step),
            "time": time.time(),
            "sha256": _sha256(tmp / _STATE),
            "leaves": [
                {
                    "path": jax.tree_util.keystr(path),
                    "shape": list(a.shape),
                    "dtype": str(a.dtype),
                    "prng_impl": str(jax.random.key_impl(leaf)) if _is_key(leaf) else None,
                }
                for (path, leaf), a in zip(leaves_with_paths, arrays, strict=True)
            ],
            "metadata": strict_json(metadata or {}),
        }
        with open(tmp / _META, "w") as f:
            json.dump(meta, f, indent=1, allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        if final.exists():
            # Re-saving a step: move the old one aside first, a directory rename must not clobber.
            stale = root / f".stale-{step:010d}-{os.getpid()}-{time.time_ns()}"
            os.rename(final, stale)
            shutil.rmtree(stale)
        os.rename(tmp, final)
        _fsync_dir(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for old in list_checkpoints(run_dir)[:-keep] if keep > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
    return final


def read_metadata(path: str | os.PathLike) -> dict:
    """The ``meta.json`` of a checkpoint folder; ``CheckpointError`` if missing or unreadable."""
    path = Path(path)
    meta_path = path / _META
    if not path.is_dir():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except FileNotFoundError as e:
        raise CheckpointError(f"checkpoint {path} has no {_META}") from e
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as e:
        raise CheckpointError(f"checkpoint {path}: unreadable {_META} ({e})") from e
    if not isinstance(meta, dict) or "leaves" not in meta or "sha256" not in meta:
        raise CheckpointError(f"checkpoint {path}: {_META} lacks leaves/sha256")
    return meta


def verify_checkpoint(path: str | os.PathLike) -> dict:
    """Check a checkpoint's files and checksum without loading its arrays.

    Returns:
        Its ``meta.json`` contents.

    Raises:
        CheckpointError: missing folder or files, unreadable metadata, checksum mismatch.
    """
    path = Path(path)
    meta = read_metadata(path)
    state_path = path / _STATE
    if not state_path.is_file():
        raise CheckpointError(f"checkpoint {path} has no {_STATE}")
    if _sha256(state_path) != meta["sha256"]:
        raise CheckpointError(f"checkpoint {path}: {_STATE} is corrupt (checksum mismatch)")
    return meta


def load_checkpoint(path: str | os.PathLike, target: PyTree) -> tuple[PyTree, dict]:
    """Restore a checkpoint into the structure of ``target``.

    Args:
        path: a checkpoint folder (``latest_checkpoint(run_dir)``).
        target: a pytree with the expected structure, shapes and dtypes (arrays or
            ``jax.ShapeDtypeStruct``); leaves with a ``sharding`` are placed with it.

    Returns:
        ``(state, meta)``: the restored pytree and the checkpoint's ``meta.json`` contents.

    Raises:
        CheckpointError: missing files, checksum mismatch, unreadable arrays, or a structure,
            shape or dtype that does not match ``target``.
    """
    path = Path(path)
    meta = verify_checkpoint(path)
    state_path = path / _STATE
    target_leaves, treedef = jax.tree_util.tree_flatten_with_path(target)
    if len(target_leaves) != len(meta["leaves"]):
        raise CheckpointError(
            f"checkpoint {path} holds {len(meta['leaves'])} arrays, the state expects "
            f"{len(target_leaves)} (different config?)"
        )
    try:
        with np.load(state_path, allow_pickle=False) as npz:
            arrays = [npz[f"leaf_{i:05d}"] for i in range(len(target_leaves))]
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as e:
        raise CheckpointError(f"checkpoint {path}: unreadable {_STATE} ({e})") from e
    out = []
    for (tpath, tleaf), info, arr in zip(target_leaves, meta["leaves"], arrays, strict=True):
        name = jax.tree_util.keystr(tpath)
        want_key = _is_key(tleaf)
        # eval_shape reads a typed key's data shape from arrays and ShapeDtypeStructs alike.
        want = jax.eval_shape(jax.random.key_data, tleaf) if want_key else tleaf
        want_shape, want_dtype = tuple(want.shape), np.dtype(want.dtype)
        if (
            info["path"] != name
            or tuple(arr.shape) != want_shape
            or arr.dtype != want_dtype
            or want_key != (info.get("prng_impl") is not None)
        ):
            raise CheckpointError(
                f"checkpoint {path}: {info['path']} {tuple(arr.shape)} {arr.dtype} does not "
                f"match the expected {name} {want_shape} {want_dtype} (different config?)"
            )
        sharding = getattr(tleaf, "sharding", None)
        if want_key:
            value = jax.random.wrap_key_data(jnp.asarray(arr), impl=info["prng_impl"])
            value = jax.device_put(value, sharding) if sharding is not None else value
        elif sharding is not None:
            # Each device (of every process) takes its own block of the host array.
            value = jax.make_array_from_callback(arr.shape, sharding, lambda idx, a=arr: a[idx])
        else:
            value = jnp.asarray(arr)
        out.append(value)
    return jax.tree_util.tree_unflatten(treedef, out), meta


def load_subtree(path: str | os.PathLike, target: PyTree, prefix: str) -> PyTree:
    """Restore the part of a checkpoint under ``prefix`` into the structure of ``target``.

    The leaf of ``target`` at path ``p`` is the checkpoint's leaf named ``prefix + keystr(p)``
    (e.g. ``prefix=".params['actor']"`` and an actor's parameter tree), so only those arrays are
    read; a checkpoint cut down to them (``state.npz`` without the other leaves) loads too.

    Args:
        path: a checkpoint folder.
        target: the subtree's expected structure, shapes and dtypes (arrays or
            ``jax.ShapeDtypeStruct``).
        prefix: the subtree's path in the checkpointed state (``jax.tree_util.keystr`` form).

    Raises:
        CheckpointError: missing files, checksum mismatch, unreadable arrays, a leaf of ``target``
            the checkpoint lacks, or one of another shape or dtype.
    """
    path = Path(path)
    meta = verify_checkpoint(path)
    index = {info["path"]: i for i, info in enumerate(meta["leaves"])}
    target_leaves, treedef = jax.tree_util.tree_flatten_with_path(target)
    out = []
    try:
        with np.load(path / _STATE, allow_pickle=False) as npz:
            for tpath, tleaf in target_leaves:
                name = prefix + jax.tree_util.keystr(tpath)
                want = (tuple(tleaf.shape), np.dtype(tleaf.dtype))
                if name not in index:
                    raise CheckpointError(f"checkpoint {path} has no {name} {want[0]}")
                info = meta["leaves"][index[name]]
                have = (tuple(info["shape"]), np.dtype(info["dtype"]))
                if have != want:
                    raise CheckpointError(
                        f"checkpoint {path}: {name} is {have[0]} {have[1]}, expected "
                        f"{want[0]} {want[1]}"
                    )
                out.append(jnp.asarray(npz[f"leaf_{index[name]:05d}"]))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as e:
        raise CheckpointError(f"checkpoint {path}: unreadable {_STATE} ({e})") from e
    return jax.tree_util.tree_unflatten(treedef, out)


def restore_latest(run_dir: str | os.PathLike, target: PyTree) -> tuple[PyTree, dict]:
    """``load_checkpoint(latest_checkpoint(run_dir), target)``."""
    return load_checkpoint(latest_checkpoint(run_dir), target)
