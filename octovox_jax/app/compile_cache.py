"""JAX's persistent compilation cache for the command lines (``train.py``, ``eval.py`` and
``python -m octovox_jax.experiments``).

Compiling the update takes one to two minutes and the evaluation rollout about one (an H100
host: 102 s and 74 s for ``explorer-entropy-8``), and the programs do not change between the seeds
of a row, a run and its ``--resume``, or two evaluations of one agent. JAX's own cache, keyed by
the program, the jax version, the backend and the XLA flags (a changed program never reads a stale
entry), loads them instead: on the 2-core CPU a small ``explorer-entropy-8`` update compiled in
57 s the first time and 11 s (tracing, lowering and loading) for the next seed.

The folder is ``$JAX_COMPILATION_CACHE_DIR`` where that is set (empty switches the cache off),
else ``$OCTOVOX_CACHE/xla`` (default ``~/.cache/octovox_jax/xla``), the test suite's folder. It is
not size-bounded: delete it to reclaim the space (a few MB per program).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV_VAR = "JAX_COMPILATION_CACHE_DIR"

_hits = 0
_listening = False


def cache_dir() -> str | None:
    """The cache folder the command lines use, or None when ``$JAX_COMPILATION_CACHE_DIR`` is
    set to an empty string."""
    if ENV_VAR in os.environ:
        return os.environ[ENV_VAR] or None
    root = os.environ.get("OCTOVOX_CACHE") or Path.home() / ".cache" / "octovox_jax"
    return str(Path(root) / "xla")


def _on_event(event: str, **kwargs) -> None:
    global _hits
    if event == "/jax/compilation_cache/cache_hits":
        _hits += 1


def _writable(d: str) -> bool:
    """Whether ``d`` exists (made if missing) and can be written; if not, one note on stderr (an
    unwritable folder would otherwise cost a jax warning per compiled program)."""
    try:
        os.makedirs(d, exist_ok=True)
        if not os.access(d, os.W_OK):
            raise PermissionError(f"no write permission for {d}")
    except OSError as e:
        print(
            f"note: compilation cache off ({e}); set {ENV_VAR} to a writable folder",
            file=sys.stderr,
        )
        return False
    return True


def enable() -> str | None:
    """Point jax at ``cache_dir()`` (programs that compile in under a second are not stored, unless
    jax's own variables say otherwise) and count the programs loaded from it. Returns the folder,
    or None when switched off or when the folder cannot be written (one note on stderr then)."""
    global _listening
    import jax

    d = cache_dir()
    if d is None or not _writable(d):
        jax.config.update("jax_compilation_cache_dir", None)  # jax may have read the variable
        return None
    jax.config.update("jax_compilation_cache_dir", d)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES" not in os.environ:
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    if not _listening:
        jax.monitoring.register_event_listener(_on_event)
        _listening = True
    return d


def hits() -> int:
    """Programs this process has loaded from the persistent cache so far."""
    return _hits
