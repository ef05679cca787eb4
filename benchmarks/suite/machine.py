"""The machine description saved with every result: CPU, accelerators, versions, date, load.

The accelerator comes from ``jax.devices()`` (platform and ``device_kind``), never from the host's
own idea of it, so the same code describes a CPU box, a GPU node or a TPU host. The load average
is recorded at the start and the end of a run because the CPU machines are shared: a wall-clock
rate measured under load is a lower bound of the machine's own.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import re
import subprocess
from pathlib import Path

import jax

PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "numpy", "octovox_jax")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, ``platform`` elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _git_commit() -> str | None:
    return _git("rev-parse", "HEAD") or None


def _git_modified() -> list[str] | None:
    """Tracked files that differ from HEAD (the code measured is the working tree's)."""
    out = _git("diff", "--name-only", "HEAD")
    return None if out is None else [line for line in out.splitlines() if line]


def _mem_total_gib() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return round(int(line.split()[1]) / 2**20, 1)
    except (OSError, ValueError):
        pass
    return None


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def describe_machine() -> dict:
    """Everything that identifies where and with what a result was measured."""
    devices = jax.devices()
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "hostname": platform.node(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "mem_total_gib": _mem_total_gib(),
        "backend": jax.default_backend(),
        "device_count": len(devices),
        "device_kind": devices[0].device_kind,
        "devices": [str(d) for d in devices],
        "versions": {p: _version(p) for p in PACKAGES},
        "git_commit": _git_commit(),
        "git_modified": _git_modified(),
        "jax_compilation_cache_dir": jax.config.jax_compilation_cache_dir,
        "xla_flags": os.environ.get("XLA_FLAGS"),
    }


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def host_kind(desc: dict) -> str:
    """A short file-name key: ``cpu-2c-intel-xeon-processor``, ``gpu-1x-nvidia-h100-80gb-hbm3``."""
    if desc["backend"] == "cpu":
        return f"cpu-{desc['cpu_affinity']}c-{_slug(desc['cpu_model'])}"[:60].rstrip("-")
    return f"{desc['backend']}-{desc['device_count']}x-{_slug(desc['device_kind'])}"[:60].rstrip(
        "-"
    )
