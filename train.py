#!/usr/bin/env python
"""Train a thesis agent with the pure-JAX PPO: ``python train.py --num-envs 2048``.

    python train.py --agent explorer-entropy-8 --scene island-large --num-envs 2048 \
        --total-steps 30000000 --seed 0 --out runs/ee8   # Ctrl-C or SIGTERM checkpoints
    python train.py --out runs/ee8 --resume               # goes on with the run's own arguments

See ``python train.py --help`` for every option; the logic lives in ``octovox_jax/app/``
(``train.py`` there; docs/training.md describes the run directory and the resume rules).
"""

import os
import signal
import sys


def _abort_while_importing(signum, frame):
    # A KeyboardInterrupt raised here could land in a garbage-collector callback of jax's
    # import, which swallows it; nothing is written yet, so leave at once.
    print("aborted while starting (nothing written)", file=sys.stderr, flush=True)
    os._exit(130)


signal.signal(signal.SIGINT, _abort_while_importing)
from octovox_jax.app.train import exit_process, main  # noqa: E402

signal.signal(signal.SIGINT, signal.default_int_handler)

if __name__ == "__main__":
    exit_process(main())
