"""Suite-wide settings: one persistent XLA compilation cache, and xdist workers that run whole
test modules.

Most of the suite's time is XLA compiling the env step, and many tests compile the same program:
the command-line tests start ``train.py`` and ``eval.py`` in subprocesses with the same small
config, and the xdist workers compile the same functions side by side. JAX's persistent cache
(keyed by the program, the jax version, the backend and the XLA flags, so a changed program never
reads a stale entry) lets every later compile of a program load it instead. The cache lives
beside the project's other caches (``$OCTOVOX_CACHE``, default ``~/.cache/octovox_jax``); set
``JAX_COMPILATION_CACHE_DIR`` to use another folder, or to an empty string to switch it off.
The variables are exported, so subprocesses that tests start use the same cache. The folder is
not size-bounded (jax needs the ``filelock`` package for that): delete it to reclaim the space.

Under ``pytest -n N`` (xdist), a module's tests run on one worker: the modules share compiled envs
through module-scoped fixtures and cached helpers, which xdist's default ``load`` distribution
would split across workers, each compiling the same env again, at the same time (so the
persistent cache cannot help). The modules that take minutes are handed out first, so that
neither worker is left running one of them alone at the end. An explicit ``--dist`` wins.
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
import pytest  # noqa: E402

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


# The modules that take minutes on a 2-core CPU (mostly XLA compiling the env step), slowest first.
SLOW_MODULES = (
    "tests/rl/test_learning.py",
    "tests/env/test_env.py",
    "tests/experiments/test_experiments.py",
    "tests/env/test_rewards.py",
    "tests/interop/test_gym_vector.py",
    "tests/eval/test_rollout.py",
    "tests/rl/test_real_env_training.py",
)


@pytest.hookimpl(optionalhook=True)  # pytest without xdist does not know the hook
def pytest_xdist_make_scheduler(config, log):
    """One work unit per test module, the slow modules first (only for xdist's default mode)."""
    explicit = any(a == "-d" or a.startswith("--dist") for a in config.invocation_params.args)
    if config.getvalue("dist") != "load" or explicit:
        return None
    from xdist.scheduler import LoadScopeScheduling

    class ModuleScheduling(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return nodeid.split("::", 1)[0]

        def _assign_work_unit(self, node) -> None:
            slow = [m for m in SLOW_MODULES if m in self.workqueue]
            if slow:  # the next unit handed out is the slowest one left
                self.workqueue.move_to_end(slow[0], last=False)
            super()._assign_work_unit(node)

    return ModuleScheduling(config, log)
