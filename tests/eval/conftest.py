"""Shared fixtures of the evaluation tests."""

from __future__ import annotations

import types

import pytest


@pytest.fixture(scope="module")
def cli():
    """``eval.py``'s command line: its ``main``, its parser and its output-folder rule."""
    from octovox_jax.app import args, evaluate

    return types.SimpleNamespace(
        main=evaluate.main,
        build_parser=args.build_eval_parser,
        free_folder=evaluate.free_folder,
        parse_override=args.eval_override,
    )
