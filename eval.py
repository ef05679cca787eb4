"""Evaluate trained runs and baselines: DARPA obj-goal / env-goal tests and in-depth metrics.

    python eval.py --darpa obj-goal --checkpoint runs/explorer-entropy-8-island-large-s0
    python eval.py --darpa env-goal --checkpoint RUN_A RUN_B RUN_C      # one comparison table
    python eval.py --darpa obj-goal                                     # the newest run in runs/
    python eval.py --darpa env-goal --agent random scripted             # baselines
    python eval.py --checkpoint RUN                                     # in-depth, run's scene

See ``python eval.py --help`` for every option; the command line lives in
``octovox_jax/app/evaluate.py``, the evaluation in ``octovox_jax/eval/`` (``darpa.py`` for the
tests, ``report.py`` for the files written).
"""

import sys

from octovox_jax.app.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
