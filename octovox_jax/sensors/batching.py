"""Skipping a sensor's work in the envs where it has nothing to do, on XLA CPU.

Several parts of a decision only have work when an object is near: the grid sensor's voxel
projection (objects within sensor range) and the scanner (objects meeting its volume). Under
``jax.vmap`` a ``lax.cond`` becomes a ``select`` that computes both branches for every env, so
a batched env pays for that work in every env at every step; on a random pose of ``island-large``
fewer than a quarter of the envs have an object within 16 m, and fewer still one in the scanner's
volume.

``skip_idle(fn, busy, idle)`` returns a function equal to ``fn`` whose batching rule depends on
the platform it is compiled for:

* XLA CPU: ``busy`` and ``idle`` for every item (vectorized), then ``fn`` vmapped over chunks of
  ``chunk`` busy items, gathered busy-first by a stable sort, in a loop whose trip count is the
  number of busy chunks. Idle items cost only ``busy`` and ``idle``; busy ones cost what the plain
  vmap costs per item (a chunk of 64 envs vectorizes as well as the whole batch on the CPU).
* every other platform (GPU): the plain ``jax.vmap(fn)``, as if ``skip_idle`` were not there (a
  loop of dynamic length costs a GPU a host round trip per trip).

The contract, which the tests check against ``fn`` itself: wherever ``busy(*args)`` is false,
``idle(*args)`` returns exactly what ``fn(*args)`` returns (same dtypes, shapes and values), so
the platform choice only changes speed. ``busy`` may be conservative (true with nothing to do):
the last chunk is filled up with further items, busy or not, which ``fn`` computes exactly.
Unbatched, the function is a ``lax.cond`` on the CPU and ``fn`` elsewhere; under nested vmaps
(seeds x envs) the inner rule runs once per outer item (the outer vmap batches its loop).
``disabled()`` turns it off for the functions traced inside it, and ``OCTOVOX_SKIP_IDLE=0`` in
the environment for the whole process (``train.py``, ``eval.py``, the benchmarks).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator

import jax
import jax.numpy as jnp
from jax import custom_batching

__all__ = ["disabled", "skip_idle"]

# Items vmapped together per trip on the CPU (docs/sensors.md has the measurements).
CHUNK = 64

_SWITCH = "OCTOVOX_SKIP_IDLE"
if os.environ.get(_SWITCH, "1") not in ("0", "1"):
    raise ValueError(f"{_SWITCH} must be 0 (off) or 1 (on), got {os.environ[_SWITCH]!r}")
_enabled = os.environ.get(_SWITCH, "1") == "1"


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Within this context, ``skip_idle`` returns the plain ``fn`` on every platform (for
    benchmarks that compare both, and for debugging); results are the same either way. It acts
    while tracing: a function jitted earlier keeps the program it was traced into."""
    global _enabled
    before, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = before


def skip_idle(fn: Callable, busy: Callable, idle: Callable, chunk: int = CHUNK) -> Callable:
    """``fn`` that skips the batch items where ``busy`` is false, on XLA CPU (module docstring).

    Args:
        fn: the work, ``fn(*args) -> outputs`` for one item (arrays or pytrees of arrays; every
            value that may be batched must be an argument, not a closed-over tracer).
        busy: ``busy(*args) -> bool[]``, false only where ``fn`` would return ``idle(*args)``.
        idle: ``idle(*args) -> outputs``, cheap, equal to ``fn(*args)`` wherever ``busy`` is false.
        chunk: busy items computed together per trip of the CPU loop.

    Returns:
        A function of the same arguments and outputs as ``fn`` (``fn`` itself inside
        ``disabled()``).
    """
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1 item, got {chunk}")
    if not _enabled:
        return fn

    def gated(*args):
        return jax.lax.cond(busy(*args), fn, idle, *args)

    @custom_batching.custom_vmap
    def skipping(*args):
        return jax.lax.platform_dependent(*args, cpu=gated, default=fn)

    @skipping.def_vmap
    def _rule(axis_size, in_batched, *args):
        axes = jax.tree.map(lambda b: 0 if b else None, tuple(in_batched))
        size = min(chunk, axis_size)

        def vectorized(*args):
            return jax.vmap(fn, in_axes=axes, axis_size=axis_size)(*args)

        def compacted(*args):
            is_busy = jax.vmap(busy, in_axes=axes, axis_size=axis_size)(*args)
            out = jax.vmap(idle, in_axes=axes, axis_size=axis_size)(*args)
            order = jnp.argsort(~is_busy, stable=True).astype(jnp.int32)  # busy items first
            trips = (jnp.sum(is_busy, dtype=jnp.int32) + size - 1) // size

            def trip(i, out):
                # The last trip's window ends at the batch's end: it recomputes some items.
                start = jnp.minimum(i * size, axis_size - size)
                idx = jax.lax.dynamic_slice(order, (start,), (size,))
                sub = jax.tree.map(lambda x, b: x[idx] if b else x, args, tuple(in_batched))
                res = jax.vmap(fn, in_axes=axes, axis_size=size)(*sub)
                return jax.tree.map(lambda o, r: o.at[idx].set(r), out, res)

            return jax.lax.fori_loop(0, trips, trip, out)

        out = jax.lax.platform_dependent(*args, cpu=compacted, default=vectorized)
        return out, jax.tree.map(lambda _: True, out)

    return skipping
