"""Shared fixtures of the evaluation tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cli():
    """``eval.py`` loaded as a module (it is a script, not a package module)."""
    spec = importlib.util.spec_from_file_location("octovox_eval_cli", ROOT / "eval.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
