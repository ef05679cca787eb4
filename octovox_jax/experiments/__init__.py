"""The thesis' experiments: declarative rows, a resumable train-and-evaluate runner, the report.

``rows`` lists the experiments (agent, scene, budget, seeds, the thesis' published numbers),
``runner`` trains and evaluates them into ``experiments/results/<row>.json``, ``report`` turns
those files into ``experiments/REPORT.md``; ``python -m octovox_jax.experiments --help``.
"""
