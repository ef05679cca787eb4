"""The application layer: the ``train.py`` and ``eval.py`` command lines.

``args`` (typed arguments, parsers, flag checks), ``rundir`` (run directories, config.json,
resume rules, disk checks), ``loop`` (the host loop, signals, the run's files while it trains),
``train`` (arguments -> env -> trainer -> loop), ``evaluate`` (``eval.py``). ``python -m
octovox_jax.app`` is ``train.py``. See docs/training.md.
"""
