"""Evaluation: the jitted evaluation rollout, DARPA obj-goal / env-goal bookkeeping, in-depth
metrics, reports (JSON, CSV, markdown in the thesis' table layout), plots and videos.

``rollout`` runs the episodes (``lax.scan`` over decisions, ``vmap`` over episodes); ``metrics``
does the host-side bookkeeping on the logged trajectories; ``policy`` loads trained runs; ``darpa``
ties them into ``evaluate(EvalSpec)``; ``report``, ``plots`` and ``video`` write the results.
"""

import octovox_jax._mjx_import  # noqa: F401  (first: it drops MJX's notice that Warp is absent)
