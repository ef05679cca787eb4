"""``python -m octovox_jax.app``: ``train.py``."""

from octovox_jax.app.train import exit_process, main

exit_process(main())
