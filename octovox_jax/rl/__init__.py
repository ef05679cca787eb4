"""Reinforcement learning: networks, losses, GAE, hand-written Adam, PPO, ICM, checkpoints.

The trainer knows only the env API (a batched, auto-resetting Brax ``Env``), never its insides.
"""

import octovox_jax._mjx_import  # noqa: F401  (first: it drops MJX's notice that Warp is absent)
from octovox_jax.rl.ppo import (
    PPOConfig,
    PPOHParams,
    PPOTrainer,
    RunnerState,
    make_train,
    make_trainer,
    stack_hparams,
)

__all__ = [
    "PPOConfig",
    "PPOHParams",
    "PPOTrainer",
    "RunnerState",
    "make_train",
    "make_trainer",
    "stack_hparams",
]
