"""``hoisted_jit``: ``jax.jit`` with the large arrays a function closes over passed as arguments.

An env closes over its scene bank (the layouts' occupancy grids, distance fields and voxel
tables: about 330 MB on ``island-large``, 160 MB on ``island-small``). ``jax.jit`` embeds
closed-over arrays in the program as constants, so every compiled env step, training update and
evaluation rollout carried its own copy: 650 MB of StableHLO text for one env step on
``island-large``, XLA spending time on constants it only reads, and persistent-cache entries of
hundreds of MB. ``hoisted_jit`` traces the function once per input signature with
``jax.make_jaxpr``, keeps the closed-over arrays of at least ``min_bytes`` aside and compiles
the jaxpr with them as ordinary arguments, which it passes on each call. The program computes
the same numbers bit for bit (``tests/test_hoist.py``); only where the arrays live changes.

``OCTOVOX_HOIST=0`` in the environment embeds them again, for the whole process (to compare;
``benchmarks/bench_hoist.py`` does).

JAX's own switch for this (``jax_use_simplified_jaxpr_constants``) is not on by default in the
JAX we pin, and with it our env step still embedded its bank, more than once.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.extend import core as jcore

# Arrays smaller than this stay constants (XLA may fold them; copying them costs nothing).
DEFAULT_MIN_BYTES = 1 << 20

_SWITCH = "OCTOVOX_HOIST"
if os.environ.get(_SWITCH, "1") not in ("0", "1"):
    raise ValueError(f"{_SWITCH} must be 0 (off) or 1 (on), got {os.environ[_SWITCH]!r}")
ENABLED = os.environ.get(_SWITCH, "1") == "1"


def _signature(x: Any) -> tuple:
    aval = jax.api_util.shaped_abstractify(x)
    return (aval.shape, str(aval.dtype), getattr(aval, "weak_type", False))


class _Entry:
    """One traced signature: the jitted jaxpr and the hoisted arrays it takes first."""

    def __init__(self, fun: Callable, args: tuple, min_bytes: int, jit_kwargs: dict):
        closed, out_shape = jax.make_jaxpr(fun, return_shape=True)(*args)
        consts = list(closed.consts)
        self.index = [
            i
            for i, c in enumerate(consts)
            if ENABLED and isinstance(c, (jax.Array, np.ndarray)) and c.nbytes >= min_bytes
        ]
        self.hoisted = [consts[i] for i in self.index]
        self.hoisted_bytes = sum(int(c.nbytes) for c in self.hoisted)
        out_tree = jax.tree_util.tree_structure(out_shape)
        jaxpr, index = closed.jaxpr, self.index

        def run(hoisted, *call_args):
            cs = list(consts)
            for i, v in zip(index, hoisted, strict=True):
                cs[i] = v
            out = jcore.jaxpr_as_fun(jcore.ClosedJaxpr(jaxpr, cs))(
                *jax.tree_util.tree_leaves(call_args)
            )
            return jax.tree_util.tree_unflatten(out_tree, out)

        # Named after the function, as jax.jit would name the program (cache files, profiles).
        inner = getattr(fun, "func", fun)  # functools.partial
        run.__name__ = run.__qualname__ = getattr(inner, "__name__", "hoisted")
        self.jitted = jax.jit(run, **jit_kwargs)


class _Compiled:
    """A compiled hoisted program: call it with the function's own arguments."""

    def __init__(self, compiled, hoisted: list):
        self._compiled, self._hoisted = compiled, hoisted

    def __call__(self, *args):
        return self._compiled(self._hoisted, *args)

    def __getattr__(self, name: str):  # cost_analysis, memory_analysis, as_text, ...
        return getattr(self._compiled, name)


class _Lowered:
    def __init__(self, lowered, hoisted: list):
        self._lowered, self._hoisted = lowered, hoisted

    def compile(self, *args, **kwargs) -> _Compiled:
        return _Compiled(self._lowered.compile(*args, **kwargs), self._hoisted)

    def __getattr__(self, name: str):  # as_text, cost_analysis, ...
        return getattr(self._lowered, name)


class hoisted_jit:  # noqa: N801  (used like jax.jit)
    """``jax.jit(fun)`` whose closed-over arrays of at least ``min_bytes`` are arguments.

    Call it as the jitted function, or ``.lower(*args).compile()`` ahead of time. Positional
    arguments only (pass static values by closing over them, e.g. ``functools.partial``); each
    new input signature (tree structure, shapes, dtypes) is traced once. ``jit_kwargs`` go to
    ``jax.jit`` (not ``static_argnums``/``donate_argnums``: the hoisted arrays come first).
    """

    def __init__(self, fun: Callable, *, min_bytes: int = DEFAULT_MIN_BYTES, **jit_kwargs):
        for k in ("static_argnums", "static_argnames", "donate_argnums", "donate_argnames"):
            if k in jit_kwargs:
                raise ValueError(f"hoisted_jit does not take {k}; valid: other jax.jit options")
        self.fun = fun
        self.min_bytes = int(min_bytes)
        self.jit_kwargs = jit_kwargs
        self._entries: dict[tuple, _Entry] = {}

    def entry(self, *args) -> _Entry:
        """The traced program for these arguments' signature (traced on first use)."""
        leaves, tree = jax.tree_util.tree_flatten(args)
        key = (tree, tuple(_signature(x) for x in leaves))
        e = self._entries.get(key)
        if e is None:
            e = self._entries[key] = _Entry(self.fun, args, self.min_bytes, self.jit_kwargs)
        return e

    def __call__(self, *args):
        e = self.entry(*args)
        return e.jitted(e.hoisted, *args)

    def lower(self, *args) -> _Lowered:
        e = self.entry(*args)
        return _Lowered(e.jitted.lower(e.hoisted, *args), e.hoisted)
