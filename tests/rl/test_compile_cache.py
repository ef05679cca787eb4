"""The command lines' persistent compilation cache (``octovox_jax.app.compile_cache``): where it
lives, and that a second process loads what the first compiled (jax's own cache does the work)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from octovox_jax.app import compile_cache

_PROBE = """
import jax, jax.numpy as jnp
from octovox_jax.app import compile_cache
print("dir", compile_cache.enable())
f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 1.0)
f(jnp.ones((8, 8))).block_until_ready()
print("hits", compile_cache.hits())
"""


def _probe(env: dict) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    return dict(line.split(" ", 1) for line in out.stdout.splitlines())


def test_cache_dir_follows_the_variables(monkeypatch, tmp_path):
    monkeypatch.delenv(compile_cache.ENV_VAR, raising=False)
    monkeypatch.setenv("OCTOVOX_CACHE", str(tmp_path))
    assert compile_cache.cache_dir() == str(tmp_path / "xla")
    monkeypatch.setenv(compile_cache.ENV_VAR, str(tmp_path / "elsewhere"))
    assert compile_cache.cache_dir() == str(tmp_path / "elsewhere")
    monkeypatch.setenv(compile_cache.ENV_VAR, "")
    assert compile_cache.cache_dir() is None


def test_second_process_loads_the_program(tmp_path):
    env = {
        **os.environ,
        "OCTOVOX_CACHE": str(tmp_path),
        "JAX_PLATFORMS": "cpu",
        # store even this quick program (the command lines keep those of 1 s and more)
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }
    env.pop(compile_cache.ENV_VAR, None)
    first = _probe(env)
    assert first == {"dir": str(tmp_path / "xla"), "hits": "0"}
    assert any(Path(first["dir"]).iterdir())
    assert int(_probe(env)["hits"]) >= 1  # the jitted function (and jnp.ones) loaded
    env[compile_cache.ENV_VAR] = ""
    assert _probe(env) == {"dir": "None", "hits": "0"}


def test_unwritable_folder_switches_the_cache_off_with_one_note(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", compile_cache.ENV_VAR: str(blocker / "xla")}
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert dict(line.split(" ", 1) for line in out.stdout.splitlines()) == {
        "dir": "None",
        "hits": "0",
    }
    notes = [line for line in out.stderr.splitlines() if "compilation cache" in line]
    assert len(notes) == 1 and notes[0].startswith("note: compilation cache off")
