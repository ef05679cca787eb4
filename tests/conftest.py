"""Suite-wide setting: one persistent XLA compilation cache for the whole test run.

Most of the suite's time is XLA compiling the env step, and many tests compile the same program:
the command-line tests start ``train.py`` and ``eval.py`` in subprocesses with the same small
config, and the xdist workers compile the same functions side by side. JAX's persistent cache
(keyed by the program, the jax version, the backend and the XLA flags, so a changed program never
reads a stale entry) lets every later compile of a program load it instead. The cache lives
beside the project's other caches (``$OCTOVOX_CACHE``, default ``~/.cache/octovox_jax``); set
``JAX_COMPILATION_CACHE_DIR`` to use another folder, or to an empty string to switch it off.
The variables are exported, so subprocesses that tests start use the same cache. The folder is
not size-bounded (jax needs the ``filelock`` package for that): delete it to reclaim the space.
"""

from __future__ import annotations

import os
from pathlib import Path

_root = Path(os.environ.get("OCTOVOX_CACHE") or Path.home() / ".cache" / "octovox_jax")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_root / "xla"))
# Programs that compile in under a second are cheaper to compile again than to store.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax  # noqa: E402  (after the variables: jax reads them when its config is created)

# A plugin may have imported jax before this file ran; the config then holds the old defaults.
if os.environ["JAX_COMPILATION_CACHE_DIR"]:
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update(
        "jax_persistent_cache_min_compile_time_secs",
        float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
    )
    jax.config.update(
        "jax_persistent_cache_min_entry_size_bytes",
        int(os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"]),
    )
