"""Device time per named scope: a ``jax.profiler`` trace of a compiled program, grouped by the
``jax.named_scope`` labels its operations carry.

The profiler's Perfetto export (``perfetto_trace.json.gz``) holds one event per executed
operation or GPU kernel, with the HLO instruction it ran (``args.hlo_op``). The compiled
program's optimized HLO text maps each instruction to the JAX operation it came from
(``metadata={op_name="jit(run)/while/body/rollout/.../physics/..."}``). A fused kernel carries the
op name of its root, and a fusion without one gets the most common scope of the instructions it
calls. The scope of an event is the sequence of known scope labels in that op name
(``rollout/physics``, ``learner/icm``); transformation wrappers (``jvp(...)``,
``transpose(...)``, ``vmap(...)``) are stripped, so a gradient's kernels count under the scope of
the forward code they differentiate.

On a GPU the events of the device's streams are counted; on the CPU, the thunks the executor
ran. Kernel times are summed, so streams that overlap count twice: the shares say where device
time goes, the traced calls' wall time what a call costs.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import jax

_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_CALLS = re.compile(r"calls=%?([\w.\-]+)")
_COMPUTATION = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_CONTROL = re.compile(r"=\s.*?\s(?:while|conditional|call)\(")
_WRAPPER = re.compile(r"^[\w\-]+\((.*)\)$")


def _label(token: str) -> str:
    """``transpose(jvp(ppo))`` -> ``ppo``."""
    while True:
        m = _WRAPPER.match(token)
        if m is None:
            return token
        token = m.group(1)


def scope_of(op_name: str, scopes: Iterable[str]) -> str:
    """The known scope labels in ``op_name``, outermost first, joined by ``/`` ("other" if none)."""
    known = set(scopes)
    path = []
    for token in op_name.split("/"):
        label = _label(token)
        if label in known and (not path or path[-1] != label):
            path.append(label)
    return "/".join(path) or "other"


def hlo_scopes(hlo_text: str, scopes: Iterable[str]) -> tuple[dict[str, str], set[str]]:
    """From a compiled program's optimized HLO text: instruction name -> scope, and the names of
    its control-flow instructions (``while``, ``conditional``, ``call``: on the CPU their events
    enclose their bodies' events, so they are not counted).

    An instruction without an op name (a copy XLA inserted) takes the most common scope of the
    computation it calls (a fusion's), else of the computation it is in."""
    scopes = tuple(scopes)
    own: dict[str, str] = {}
    calls: dict[str, str] = {}
    home: dict[str, str] = {}
    control: set[str] = set()
    members: dict[str, list[str]] = collections.defaultdict(list)
    computation = None
    for line in hlo_text.splitlines():
        m = _INSTR.match(line)
        if m is None:
            c = _COMPUTATION.match(line)
            if c is not None:
                computation = c.group(1)
            continue
        name = m.group(1)
        if computation is not None:
            home[name] = computation
        if _CONTROL.search(line):
            control.add(name)
        op = _OP_NAME.search(line)
        if op is not None:
            own[name] = scope_of(op.group(1), scopes)
            if computation is not None and own[name] != "other":
                members[computation].append(own[name])
        call = _CALLS.search(line)
        if call is not None:
            calls[name] = call.group(1)
    majority = {c: collections.Counter(v).most_common(1)[0][0] for c, v in members.items()}
    out = {}
    for name, comp in home.items():
        scope = own.get(name, "other")
        if scope == "other":
            scope = majority.get(calls.get(name, ""), majority.get(comp, "other"))
        out[name] = scope
    return out, control


def _device_events(events: list[dict]) -> tuple[list[dict], dict[str, float]]:
    """The trace's operation events, and the seconds on each of the trace's threads.

    On a GPU: the events of its stream threads ("Stream #..."), not the derived "XLA Ops" /
    "XLA Modules" lines that repeat them; on the CPU: every event that names an HLO instruction
    (the executor's thunks)."""
    procs = {
        e["pid"]: e.get("args", {}).get("name", "")
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    threads = {
        (e["pid"], e.get("tid")): e.get("args", {}).get("name", "")
        for e in events
        if e.get("ph") == "M" and e.get("name") == "thread_name"
    }
    ops = [
        e
        for e in events
        if e.get("ph") == "X" and "dur" in e and not str(e.get("name", "")).startswith("end: ")
    ]
    per_thread: dict[str, float] = collections.defaultdict(float)
    for e in ops:
        thread = threads.get((e["pid"], e.get("tid")), e.get("tid"))
        key = f"{procs.get(e['pid'], e['pid'])} | {thread}"
        per_thread[key] += e["dur"] * 1e-6
    gpu = {pid for pid, n in procs.items() if "GPU" in n or "gpu" in n}
    if gpu:
        streams = {k for k, n in threads.items() if k[0] in gpu and "Stream" in n}
        if streams:
            chosen = [e for e in ops if (e["pid"], e.get("tid")) in streams]
        else:
            skip = {k for k, n in threads.items() if "XLA Modules" in n or "Steps" in n}
            chosen = [e for e in ops if e["pid"] in gpu and (e["pid"], e.get("tid")) not in skip]
    else:
        chosen = [e for e in ops if "hlo_op" in e.get("args", {})]
    top = dict(sorted(per_thread.items(), key=lambda kv: -kv[1])[:20])
    return chosen, {k: round(v, 6) for k, v in top.items()}


def scope_times(trace_dir: str, hlo_text: str, scopes: Sequence[str]) -> dict[str, Any]:
    """Summed device seconds per scope in the newest Perfetto trace under ``trace_dir``."""
    files = sorted(
        glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True),
        key=os.path.getmtime,
    )
    if not files:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {trace_dir}")
    with gzip.open(files[-1], "rt") as f:
        data = json.load(f)
    events = data["traceEvents"] if isinstance(data, dict) else data
    by_instr, control = hlo_scopes(hlo_text, scopes)
    per_scope: dict[str, float] = collections.defaultdict(float)
    kernels: dict[str, float] = collections.defaultdict(float)
    unmatched: dict[str, float] = collections.defaultdict(float)
    chosen, per_thread = _device_events(events)
    ops = [
        e for e in chosen if (e.get("args", {}).get("hlo_op") or e.get("name", "")) not in control
    ]
    for e in ops:
        instr = e.get("args", {}).get("hlo_op") or e.get("name", "")
        scope = by_instr.get(instr)
        if scope is None:
            unmatched[instr] += e["dur"] * 1e-6
            scope = "other"
        per_scope[scope] += e["dur"] * 1e-6
        kernels[f"{scope} | {e.get('name', '')}"] += e["dur"] * 1e-6
    total = sum(per_scope.values())
    ranked = sorted(per_scope.items(), key=lambda kv: -kv[1])
    top = sorted(kernels.items(), key=lambda kv: -kv[1])[:25]
    return {
        "trace_file": os.path.relpath(files[-1], trace_dir),
        "events": len(ops),
        "instructions_not_in_hlo": len(unmatched),
        "top_unmatched": sorted(unmatched.items(), key=lambda kv: -kv[1])[:10],
        "device_s": round(total, 6),
        "seconds_per_trace_thread": per_thread,
        "scopes": {k: {"s": round(v, 6), "share": round(v / total, 4)} for k, v in ranked},
        "top_kernels": [{"kernel": k, "s": round(v, 6)} for k, v in top],
    }


def profile_calls(
    call: Callable[[Any], Any], state: Any, calls: int, trace_dir: str
) -> tuple[Any, list[float]]:
    """Run ``state = call(state)`` ``calls`` times under the profiler; the wall time of each."""
    walls = []
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
        for _ in range(calls):
            t0 = time.perf_counter()
            state = jax.block_until_ready(call(state))
            walls.append(time.perf_counter() - t0)
    return state, walls


def rollup(scopes: dict[str, dict], depth: int) -> dict[str, float]:
    """Shares summed over the first ``depth`` labels of each scope path."""
    out: dict[str, float] = collections.defaultdict(float)
    for path, v in scopes.items():
        out["/".join(path.split("/")[:depth])] += v["share"]
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))
