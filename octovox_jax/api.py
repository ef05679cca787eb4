"""The contract between an env and the trainers, below both in the layer stack.

An env speaks the Brax API (``reset(rng) -> State``, ``step(state, action) -> State``). A
*training* env also resets ended episodes by itself and reports, per step, what a trainer needs to
handle those resets: ``StepReport``. It rides in ``State.info`` under Brax's own key names
(``truncation`` is the key Brax's wrappers and trainers use), so Brax tools keep working; trainers
read it with ``step_report(state)`` and envs write it with ``with_report(state, report)``, never by
key.

``AutoResetEnv`` is what ``env.wrappers.AutoResetWrapper`` needs from an env to reset it without
a second observation: a decision split into ``transition`` (dynamics, rewards, termination) and
``observe`` (the observation of a state), with ``initial`` (a fresh episode's state, unobserved)
swapped in between for the envs that are done.

Both ``octovox_jax.env`` and ``octovox_jax.rl`` import this module; it imports neither.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax
from brax.envs.base import State
from flax import struct

# Keys of ``State.info`` that hold the ``StepReport`` fields (Brax's names).
TRUNCATION = "truncation"
EPISODE_METRICS = "episode_metrics"
FINAL_OBS = "final_obs"


@struct.dataclass
class StepReport:
    """What an auto-resetting training env reports with every step. Shapes for one env; a
    batched env adds its leading env axis B to every leaf.

    After a step that ended an episode (``State.done == 1``), ``State.obs`` is already the next
    episode's first observation, while ``State.reward`` and ``State.done`` belong to the finished
    transition; this report says how it ended and what the finished episode achieved.
    """

    truncation: jax.Array  # f32[] 1 where the episode hit its step limit (not a terminal state)
    episode_metrics: dict[str, jax.Array]  # f32[] each: the finished episode's metrics, valid
    # where done (elsewhere: the running episode's so far)
    final_obs: Any = None  # the observation before the auto-reset (a pytree like State.obs), or
    # None where the env does not provide it (a trainer then bootstraps truncations otherwise)


def step_report(state: State) -> StepReport:
    """The ``StepReport`` of a training env's state (from ``reset`` or ``step``).

    Raises:
        KeyError: for a state whose env does not report (not an auto-resetting training env).
    """
    info = state.info
    return StepReport(
        truncation=info[TRUNCATION],
        episode_metrics=info[EPISODE_METRICS],
        final_obs=info.get(FINAL_OBS),
    )


def with_report(state: State, report: StepReport) -> State:
    """``state`` with ``report`` written into its ``info`` (other info entries are kept)."""
    info = {**state.info, TRUNCATION: report.truncation, EPISODE_METRICS: report.episode_metrics}
    if report.final_obs is not None:
        info[FINAL_OBS] = report.final_obs
    return state.replace(info=info)


@struct.dataclass
class Outcome:
    """One decision's outcome before its observation (one env, no batch axis).

    ``core`` is the env's own state pytree after the decision; it carries the env's PRNG key as
    ``core.key``, so that the auto-reset wrapper can split a reset key from it.
    """

    core: Any  # the env's state after the decision
    reward: jax.Array  # f32[]
    done: jax.Array  # f32[] 1 where the episode ended (terminal or truncated)
    truncation: jax.Array  # f32[] 1 where it ended at the step limit only
    metrics: dict[str, jax.Array]  # f32[] each: per-step metrics (an empty dict: compute them)


@runtime_checkable
class AutoResetEnv(Protocol):
    """The env methods that ``AutoResetWrapper`` uses (``env.OctovoxEnv`` implements them).

    ``params`` is the env's traced parameter pytree (``default_params`` unless a caller passes
    other values); ``core`` is the env's own state pytree (``State.pipeline_state``).
    """

    default_params: Any

    def initial(self, rng: jax.Array, params: Any) -> Any:
        """A fresh episode's core state, not yet observed (no sensor cost)."""
        ...

    def transition(self, core: Any, action: jax.Array, params: Any) -> Outcome:
        """One decision from ``core`` with ``action``: everything except the new observation."""
        ...

    def observe(self, step: Outcome, params: Any, info: dict[str, Any] | None = None) -> State:
        """The Brax ``State`` of ``step.core``: its observation, with ``step``'s reward and done;
        ``info`` entries of outer wrappers are kept."""
        ...

    def episode_metrics(self, core: Any) -> dict[str, jax.Array]:
        """The episode's metrics so far (f32[] each)."""
        ...
