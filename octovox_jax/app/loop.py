"""The host loop of ``train.py``: compiled update chunks called from Python, with the next chunk
queued while the host logs the last one, Ctrl-C/SIGTERM, and the run's files while it trains.

The loop polls every ``POLL_S`` for a finished chunk or a stop signal; a stop abandons the running
chunk (its work is lost: at most ``--chunk-updates`` updates), checkpoints the last finished update
and returns. Checkpoints are written every ``--checkpoint-every`` updates or
``--checkpoint-minutes``, and at the end. A write that fails (a full disk) stops the loop with a
``RunWriteError`` that names the checkpoint kept.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import platform
import resource
import signal
import sys
import threading
import time
import typing
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import numpy as np

from octovox_jax.app import compile_cache
from octovox_jax.app.args import TrainArgs, UsageError
from octovox_jax.app.rundir import note_previous, write_config
from octovox_jax.rl.checkpoint import (
    CheckpointError,
    list_checkpoints,
    save_checkpoint,
    strict_json,
)
from octovox_jax.rl.logger import (
    COLUMNS_LEGEND,
    LogError,
    MetricsLogger,
    format_duration,
    per_update_rows,
    progress_line,
)

POLL_S = 0.05  # how often the host loop looks for a finished chunk or a Ctrl-C
# Update chunks queued at once: the next one waits on the device, not on the host's polling and
# logging. Two trained 1.03-1.08x faster than one on the 2-core CPU (explorer-entropy-8, 256
# envs, interleaved); a stopped run still exits at once (it does not wait for the queued chunk).
IN_FLIGHT = 2
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

if TYPE_CHECKING:
    from brax.envs.base import Env


# ---------------------------------------------------------------------------------- signals


class StopFlag:
    """Set by the first SIGINT or SIGTERM (the loop then checkpoints the last finished update and
    returns); a second one aborts. ``signum`` is the first signal's number.

    A signal that comes again within ``DUPLICATE_S`` of the first is the same request delivered
    twice, not a second one: GNU ``timeout`` sends its SIGTERM to the process and to its process
    group, and when Python runs the handler between the two deliveries the copy would otherwise
    abort the run before its checkpoint.
    """

    DUPLICATE_S = 1.0

    def __init__(self):
        self.event = threading.Event()
        self.signum: int | None = None
        self._first_at = 0.0
        self._previous: dict[int, typing.Any] = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc):
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handle(self, signum, frame):
        if self.event.is_set():
            if signum == self.signum and time.monotonic() - self._first_at < self.DUPLICATE_S:
                return
            raise KeyboardInterrupt
        self.signum = signum
        self._first_at = time.monotonic()
        self.event.set()
        if signum == signal.SIGINT:
            print("\ninterrupted: writing a checkpoint (Ctrl-C again to abort)", file=sys.stderr)
        else:
            print(
                f"\n{signal.Signals(signum).name} received: writing a checkpoint of the last "
                "finished update",
                file=sys.stderr,
            )

    def is_set(self) -> bool:
        return self.event.is_set()


class AbortOnSignal:
    """Until training starts, SIGTERM aborts as Ctrl-C does (there is nothing to checkpoint)."""

    def __enter__(self):
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGTERM, self._handle)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)

    @staticmethod
    def _handle(signum, frame):
        raise KeyboardInterrupt


# ----------------------------------------------------------------------- the run's files


class RunWriteError(RuntimeError):
    """Writing a run's files failed during training (one line saying what was kept)."""


def peak_rss_gb() -> float:
    """This process's peak resident memory in GB (Linux reports kilobytes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


@dataclasses.dataclass
class Timing:
    """Seconds spent in this invocation (``progress.json`` and the final console line)."""

    init_s: float = 0.0  # init or restore of the runner state
    compile_s: float = 0.0  # compilation of the update chunk
    compile_cached: bool = False  # the chunk was loaded from the persistent compilation cache
    train_s: float = 0.0  # wall time of the update chunks


def seed_slice(tree, i: int | None):
    """Seed ``i`` of a tree whose leaves lead with a seed axis (``None``: the tree itself)."""
    return tree if i is None else jax.tree_util.tree_map(lambda x: x[i], tree)


class RunFiles:
    """What a run writes while it trains, in each seed's run directory: ``config.json``, the
    metric logs, ``progress.json`` and checkpoints. Only the lead process writes logs and
    progress."""

    def __init__(
        self,
        root: Path,
        dirs: list[Path],
        seeds: list[int],
        cfg,
        description: dict,
        keep: int,
        timing: Timing,
    ):
        self.root, self.dirs, self.seeds, self.cfg = root, dirs, seeds, cfg
        self.description, self.keep, self.timing = description, keep, timing
        self.lead = jax.process_index() == 0
        self.loggers: list[MetricsLogger] = []

    def open(self, args: TrainArgs, env: Env, start: int, log: Callable[[str], None]) -> None:
        """Create the run directories, write ``config.json`` and open the logs (cut back to
        ``start`` on resume).

        Raises:
            UsageError: a run directory cannot be written.
            CheckpointError: a resumed run's ``metrics.jsonl`` is unreadable.
        """
        try:
            for d, s in zip(self.dirs, self.seeds, strict=True):
                d.mkdir(parents=True, exist_ok=True)
                if not self.lead:
                    continue
                note_previous(d, log)
                extra = {
                    "num_seeds": args.num_seeds,
                    "seeds": self.seeds,
                    "resumed_from_update": start if args.resume else None,
                }
                write_config(d / "config.json", args, s, env, self.description, extra)
                logger = MetricsLogger(d, tensorboard=args.tensorboard)
                self.loggers.append(logger)
                if args.resume and logger.truncate(start):
                    log(
                        f"note: dropped the torn last line of {d / 'metrics.jsonl'} (a killed "
                        "write)"
                    )
        except OSError as e:
            for logger in self.loggers:
                logger.close()
            raise UsageError(
                f"cannot write the run's files in {self.root} ({e.strerror or e}): choose a "
                "writable --out with free space"
            ) from e
        except LogError as e:
            for logger in self.loggers:
                logger.close()
            raise CheckpointError(f"--resume: {e}") from e

    def checkpoint(self, state, update: int) -> None:
        multi = len(self.dirs) > 1
        for i, (d, s) in enumerate(zip(self.dirs, self.seeds, strict=True)):
            meta = {
                **self.description,
                "update": update,
                "seed": s,
                "env_steps": update * self.cfg.samples_per_update,
            }
            save_checkpoint(
                d, seed_slice(state, i if multi else None), update, meta, keep=self.keep
            )

    def progress(self, update: int, status: str, rate: float, eta: float | None) -> None:
        """Rewrite ``progress.json`` (status: compiling, running, finished, stopped, interrupted,
        failed)."""
        if not self.lead:
            return
        t, cfg = self.timing, self.cfg
        record = {
            "update": update,
            "num_updates": cfg.num_updates,
            "env_steps": update * cfg.samples_per_update,
            "total_steps": cfg.total_steps,
            "steps_per_s": rate,
            "eta_s": eta,
            "init_s": round(t.init_s, 3),
            "compile_s": round(t.compile_s, 3),
            "compile_cached": t.compile_cached,
            "train_s": round(t.train_s, 3),
            "peak_rss_gb": round(peak_rss_gb(), 3),
            "status": status,
            "time": time.time(),
            "pid": os.getpid(),
            "host": platform.node(),
        }
        text = json.dumps(strict_json(record), indent=1, allow_nan=False)
        for d in self.dirs:
            tmp = d / "progress.json.tmp"
            tmp.write_text(text)
            os.replace(tmp, d / "progress.json")

    def log_rows(
        self, first_update: int, rows: list[list[dict]], columns: list[str], steps_per_s: float
    ) -> None:
        """One metrics row per update and seed, from update ``first_update`` on."""
        for logger, seed_rows in zip(self.loggers, rows, strict=self.lead):
            for j, row in enumerate(seed_rows):
                logger.log(
                    first_update + j, {**row, "time/steps_per_s": steps_per_s}, columns=columns
                )
            logger.flush()

    def write_failure(self, e: OSError, what: str, update: int) -> RunWriteError:
        """The error that stops a run whose ``what`` could not be written, naming what was kept."""
        kept = [list_checkpoints(d) for d in self.dirs]
        if all(kept):
            step = min(int(k[-1].name.split("-")[1]) for k in kept)
            saved = f"kept: the checkpoint of update {step} in {self.dirs[0] / 'checkpoints'}"
            saved += (
                f" (continue with --resume once the problem is fixed; updates after {step} lost)"
            )
        else:
            saved = "no checkpoint was kept: the run starts over with --resume"
        reason = e.strerror or str(e)
        where = f" ({e.filename})" if e.filename else ""
        return RunWriteError(f"could not write {what} at update {update}: {reason}{where}; {saved}")

    def close(self) -> None:
        """Close the logs; a failing close is ignored (the run's error, if any, is reported)."""
        for logger in self.loggers:
            try:
                logger.close()
            except OSError:
                pass


# ------------------------------------------------------------------------------ the loop


class _Ticker:
    """On a terminal, a rewritten line with the running update's elapsed time; nowhere else."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._shown = False
        self._last = 0.0

    def show(self, text: str) -> None:
        if not self.enabled or time.monotonic() - self._last < 1.0:
            return
        self._last = time.monotonic()
        sys.stdout.write("\r\033[K" + text)
        sys.stdout.flush()
        self._shown = True

    def clear(self) -> None:
        if self._shown:
            sys.stdout.write("\r\033[K")
            sys.stdout.flush()
            self._shown = False
            self._last = 0.0


def host_value(x) -> np.ndarray:
    """A replicated array's value on this host (one local copy: works on several hosts too)."""
    return np.asarray(x.addressable_data(0)) if isinstance(x, jax.Array) else np.asarray(x)


def chunk_size(remaining: int, wanted: int) -> int:
    """The largest divisor of ``remaining`` not above ``wanted``: one compiled chunk size only."""
    for n in range(min(wanted, remaining), 0, -1):
        if remaining % n == 0:
            return n
    return 1


def _ready(tree) -> bool:
    return all(x.is_ready() for x in jax.tree_util.tree_leaves(tree) if isinstance(x, jax.Array))


def display_row(rows: list[list[dict[str, float]]], last_episode: dict) -> dict[str, float]:
    """The console's numbers for a chunk: the newest update's metrics, and the episode metrics
    of every episode finished in the chunk (the previous chunk's when none finished), averaged
    over seeds.

    Args:
        rows: per seed, the chunk's per-update rows.
        last_episode: the episode metrics shown last (updated in place).
    """
    per_seed = []
    for seed_rows in rows:
        out = {k: v for k, v in seed_rows[-1].items() if not k.startswith("episode/")}
        with_eps = [r for r in seed_rows if r.get("episode/count", 0.0) > 0]
        total = sum(r["episode/count"] for r in with_eps)
        for k in {k for r in with_eps for k in r if k.startswith("episode/")} - {"episode/count"}:
            out[k] = sum(r[k] * r["episode/count"] for r in with_eps if k in r) / total
        per_seed.append(out)
    keys = {k for r in per_seed for k in r}
    mean = {k: float(np.mean([r[k] for r in per_seed if k in r])) for k in keys}
    episode = {k: v for k, v in mean.items() if k.startswith("episode/")}
    if episode:
        last_episode.clear()
        last_episode.update(episode)
    return {**mean, **last_episode}


@dataclasses.dataclass
class Cadence:
    """When the loop stops and checkpoints."""

    end: int  # the update this invocation stops at
    chunk: int  # updates per compiled call
    checkpoint_every: int  # updates
    checkpoint_minutes: float


class HostLoop:
    """Calls a compiled chunk of ``cadence.chunk`` updates until ``cadence.end`` or a stop, and
    logs, checkpoints and reports progress after each chunk.

    Args:
        chunk: the jitted ``(runner, hp) -> (runner, metrics)`` of ``cadence.chunk`` updates
            (metrics f32[n] per key, f32[S, n] with a seed axis).
        files: the run's files.
        cadence: when to stop and checkpoint.
        stop: set (by ``StopFlag``) to checkpoint the last finished update and return.
        log: where the console lines go.
        in_flight: chunks queued at once (default ``IN_FLIGHT``).
    """

    def __init__(
        self,
        chunk,
        files: RunFiles,
        cadence: Cadence,
        stop: StopFlag | threading.Event,
        log: Callable[[str], None],
        in_flight: int | None = None,
    ):
        self.chunk, self.files, self.cadence, self.stop, self.log = chunk, files, cadence, stop, log
        self.cfg = files.cfg
        self.timing = files.timing
        self.samples = self.cfg.samples_per_update * len(files.seeds)  # all seeds, per update
        self.ticker = _Ticker(log is print and sys.stdout.isatty())
        self.shown: dict[str, float] = {}  # the episode metrics on the console (kept until new)
        self.rate = 0.0  # env steps per second of training so far (all seeds)
        self.interrupted = False
        self.last_ckpt, self.last_ckpt_time = 0, 0.0  # update and monotonic time of the newest
        self.in_flight = in_flight or IN_FLIGHT

    def run(self, runner, hp, done: int):
        """Train from update ``done`` on; returns ``(runner, updates done)``.

        Raises:
            RunWriteError: a log, progress or checkpoint write failed (what was kept is named).
        """
        self.last_ckpt, self.last_ckpt_time = done, time.monotonic()
        try:
            self.files.progress(done, "compiling", 0.0, None)
            failure = None
            if done < self.cadence.end:
                compiled = self._compile(runner, hp)
                runner, done, failure = self._train(compiled, runner, hp, done)
            self.ticker.clear()
            self._finish(runner, done, failure)
        finally:
            self.ticker.clear()
            self.files.close()
        return runner, done

    def _finish(self, runner, done: int, failure: RunWriteError | None) -> None:
        """The last checkpoint (unless the newest one is of this update) and the final status."""
        if failure is None and (done != self.last_ckpt or not list_checkpoints(self.files.dirs[0])):
            try:
                self.files.checkpoint(runner, done)
                self.last_ckpt = done
            except OSError as e:
                failure = self.files.write_failure(e, "the last checkpoint", done)
        if failure is not None:
            try:
                self.files.progress(done, "failed", self.rate, None)
            except OSError:
                pass
            raise failure
        status = (
            "interrupted"
            if self.interrupted
            else ("finished" if done >= self.cfg.num_updates else "stopped")
        )
        self.files.progress(done, status, self.rate, 0.0)
        if self.interrupted:
            self.log(
                f"interrupted: checkpoint of update {done} written to {self.files.root}; "
                "continue with --resume"
            )

    def _compile(self, runner, hp):
        n = self.cadence.chunk
        self.log(f"compiling the update ({n} update(s) per call; about a minute on a CPU)...")
        t0 = time.perf_counter()
        hits = compile_cache.hits()
        compiled = self.chunk.lower(runner, hp).compile()
        self.timing.compile_s = time.perf_counter() - t0
        self.timing.compile_cached = compile_cache.hits() > hits
        self.log(
            f"compiled: init {self.timing.init_s:.1f} s, update chunk ({n} update(s)) "
            f"{self.timing.compile_s:.1f} s"
            + (
                " (loaded from the persistent compilation cache)"
                if self.timing.compile_cached
                else ""
            )
        )
        self.log(COLUMNS_LEGEND)
        return compiled

    def _wait(self, pending, done: int, t_sent: float, last_chunk_s: float | None) -> bool:
        """Poll until ``pending`` is ready (True) or a stop signal came first (False)."""
        while not _ready(pending):
            if self.stop.is_set():
                break
            waited = time.perf_counter() - t_sent
            self.ticker.show(
                f"update {done + 1}/{self.cfg.num_updates} running: {format_duration(waited)}"
                + (f" of ~{format_duration(last_chunk_s)}" if last_chunk_s else "")
            )
            time.sleep(POLL_S)
        self.ticker.clear()
        return not (self.stop.is_set() and not _ready(pending))

    def _train(self, compiled, runner, hp, done: int):
        """The chunks; returns ``(runner, updates done, write failure or None)``.

        Two chunks are in flight (``IN_FLIGHT``): the next one is queued on the outputs of the
        one before it (not computed yet) before the host waits for, reads and logs the first, so
        the device does not sit idle while the host notices a finished chunk and dispatches the
        next. A stop or a write failure abandons the queued chunk; the last finished update is
        what is kept.
        """
        n, end = self.cadence.chunk, self.cadence.end
        start = done
        t_start = time.perf_counter()
        queue = collections.deque([compiled(runner, hp)])
        queued = done + n  # the update the newest queued chunk ends at
        t_sent = t_start
        last_chunk_s = None

        def refill(finished):
            """Queue chunks up to ``in_flight``, each on the newest queued (else ``finished``)."""
            nonlocal queued
            while len(queue) < self.in_flight and queued < end and not self.stop.is_set():
                queue.append(compiled(queue[-1][0] if queue else finished, hp))
                queued += n

        refill(runner)
        while queue:
            if not self._wait(queue[0], done, t_sent, last_chunk_s):
                self.interrupted = True
                break
            new_runner, metrics = queue.popleft()
            t_done = time.perf_counter()
            done += n
            # Queue the next chunk before the host reads and logs this one.
            refill(new_runner)
            chunk_s, t_sent = t_done - t_sent, t_done
            last_chunk_s = chunk_s
            self.timing.train_s = t_done - t_start
            runner = new_runner
            failure = self._report(metrics, done, start, chunk_s)
            if failure is None:
                failure = self._maybe_checkpoint(runner, done)
            if failure is not None:
                return runner, done, failure
            if self.stop.is_set():
                self.interrupted = True
                break
        return runner, done, None

    def _report(self, metrics, done: int, start: int, chunk_s: float) -> RunWriteError | None:
        """Log a finished chunk's rows, ``progress.json`` and the console line."""
        n, end, cfg = self.cadence.chunk, self.cadence.end, self.cfg
        metrics = jax.tree_util.tree_map(host_value, metrics)
        multi = len(self.files.dirs) > 1
        rows = [
            per_update_rows(seed_slice(metrics, i if multi else None))
            for i in range(len(self.files.dirs))
        ]
        chunk_rate = n * self.samples / max(chunk_s, 1e-9)
        self.rate = (done - start) * self.samples / self.timing.train_s
        eta = (end - done) * self.samples / max(self.rate, 1e-9)
        try:
            self.files.log_rows(done - n + 1, rows, sorted(metrics), chunk_rate)
            self.files.progress(done, "running", self.rate, eta)
        except OSError as e:
            return self.files.write_failure(e, "the logs", done)
        self.log(
            progress_line(
                done,
                cfg.num_updates,
                done * cfg.samples_per_update,
                cfg.total_steps,
                chunk_rate,
                display_row(rows, self.shown),
                eta_s=eta,
            )
        )
        return None

    def _maybe_checkpoint(self, runner, done: int) -> RunWriteError | None:
        due = done - self.last_ckpt >= self.cadence.checkpoint_every or (
            time.monotonic() - self.last_ckpt_time >= 60 * self.cadence.checkpoint_minutes
        )
        if due or self.stop.is_set():
            try:
                self.files.checkpoint(runner, done)
            except OSError as e:
                return self.files.write_failure(e, "a checkpoint", done)
            self.last_ckpt, self.last_ckpt_time = done, time.monotonic()
        return None
