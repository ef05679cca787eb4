"""Train and evaluate experiment rows, one result file per row, resumable at row granularity.

For a row (``rows.Row``) the runner

1. trains its seeds together with ``train.py --num-seeds`` into ``<runs>/<row>/`` (resuming a
   row whose training was cut off: its checkpoints are there), streaming the trainer's console;
2. evaluates every seed's final policy over ``row.episodes`` episodes at each of
   ``row.eval_steps`` episode lengths (``experiments.evaluate``: one compile for all seeds);
3. writes ``<results>/<row>.json``: the row, the exact commands, the device, each seed's training
   timing and learning curve (from ``metrics.jsonl``), each seed's evaluation means and SDs, the
   per-episode numbers of the main metrics, and the mean with its 95 % interval over seeds of
   every metric, beside the thesis' published numbers.

A row with a result file is done and never trained again unless ``force``; where the row's setup
changed since (``setup_differs``: e.g. its reward profile), ``run`` and ``status`` say how, and
the file stays until ``force``. ``max_minutes`` stops
the runner cleanly: a row is not started when the time left is shorter than its estimate (from
the steps/s measured on this device by earlier rows), and a training still running at the deadline
gets SIGINT, which checkpoints its last update (the next ``run`` resumes it).

A row too long for one call runs in seed slices (``Row.seed_slice``: seeds A ... B-1 trained and
evaluated on their own, into ``<row>.seeds-A-B.json``); ``merge_slices`` writes ``<row>.json``
once the slices cover every seed.
"""

from __future__ import annotations

import glob
import json
import math
import os
import platform
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from octovox_jax.experiments import rows, stats
from octovox_jax.experiments.rows import Row

REPO = Path(__file__).resolve().parents[2]
DEFAULT_RESULTS = REPO / "experiments" / "results"
DEFAULT_RUNS = Path("runs") / "experiments"
# Learning-curve metrics kept from metrics.jsonl (at most CURVE_POINTS rows, evenly spaced).
CURVE_KEYS = (
    "episode/return",
    "episode/objects_scanned",
    "episode/voxels_scanned",
    "episode/leaves_visited",
    "episode/collisions",
    "episode/length",
)
CURVE_POINTS = 60


def result_path(row: Row, results_dir: Path) -> Path:
    return Path(results_dir) / f"{row.result_name}.json"


def setup_differs(row: Row, results_dir: Path) -> list[str]:
    """How ``row``'s result file differs from the row's training setup (``_SLICE_SAME``: agent,
    scene, budget, env count, train.py arguments, env overrides), as ``"key: file -> row"``
    lines; empty when they agree or there is no readable result. A row whose definition changed
    after it ran (e.g. another reward profile) keeps its old result until ``run --force``."""
    try:
        r = json.loads(result_path(row, results_dir).read_text())
    except (OSError, json.JSONDecodeError):
        return []
    want = {
        "agent": row.agent,
        "scene": row.scene,
        "total_steps": row.total_steps,
        "num_envs": row.num_envs,
        "train_args": list(row.train_args),
        "env_overrides": dict(row.env_overrides),
    }
    return [f"{k}: {r.get(k)!r} -> {want[k]!r}" for k in _SLICE_SAME if r.get(k) != want[k]]


def is_default_results(results_dir: str | Path) -> bool:
    """``results_dir`` is the matrix's own folder, ``experiments/results``."""
    return Path(results_dir).resolve() == DEFAULT_RESULTS.resolve()


def repo_relative(path: str | Path) -> str:
    """``path`` relative to the repository where it is inside it (as results name files), else
    as given."""
    try:
        return Path(path).resolve().relative_to(REPO).as_posix()
    except ValueError:
        return str(path)


def same_setup(a: Row, b: Row) -> bool:
    """``a`` and ``b`` train the same thing (``_SLICE_SAME``, the seeds, the baseline), whatever
    their names; their evaluations may differ (``missing_evaluations`` then names what to add)."""
    keys = (*_SLICE_SAME, "seeds", "first_seed", "slice_of", "baseline")
    return all(getattr(a, k) == getattr(b, k) for k in keys)


def equal_result(
    row: Row, registered: dict[str, Row], source_dir: Path = DEFAULT_RESULTS
) -> Path | None:
    """A complete result in ``source_dir`` of another registered row with ``row``'s setup
    (``same_setup``; e.g. ``ee8-unity-profile`` is ``explorer-entropy-8`` under ``--reward-profile
    unity``), or None."""
    for other in registered.values():
        if other.name != row.name and not other.same_as and same_setup(other, row):
            if is_done(other, source_dir) and not setup_differs(other, source_dir):
                return result_path(other, source_dir)
    return None


def adopt_result(row: Row, source: Path, results_dir: Path, log=print) -> Path:
    """Copy the result ``source`` (of a row with ``row``'s setup) as ``row``'s result, renamed,
    with ``"adopted_from"`` naming the file: the same training is not run twice."""
    record = json.loads(Path(source).read_text())
    origin = repo_relative(source)
    record.update(
        row=row.name,
        table=row.table,
        ablation_of=row.ablation_of,
        note=row.note,
        thesis=row.thesis_numbers,
        adopted_from=origin,
    )
    out = result_path(row, results_dir)
    write_json(out, record)
    log(f"{row.name}: same setup as {origin}: copied it to {out}")
    return out


def is_done(row: Row, results_dir: Path) -> bool:
    """The row has a complete (not partial) result file."""
    p = result_path(row, results_dir)
    if not p.is_file():
        return False
    try:
        return not json.loads(p.read_text()).get("partial", False)
    except json.JSONDecodeError:
        return False


def missing_evaluations(row: Row, result: dict) -> list[str]:
    """What a row defines but its result lacks: episode lengths (``"5000 decisions"``) and DARPA
    tests (``"DARPA obj-goal"``), e.g. after ``run --eval-steps 1000 --darpa none``; ``evaluate``
    adds them from the row's policies."""
    steps = [f"{n} decisions" for n in row.eval_steps if str(n) not in result.get("eval", {})]
    darpa = [] if row.baseline else [t for t in row.darpa if t not in result.get("darpa", {})]
    return steps + [f"DARPA {t}" for t in darpa]


def device_name() -> str:
    """The accelerator (or CPU) the runner's JAX sees, in words."""
    import jax

    d = jax.devices()[0]
    if d.platform == "cpu":
        return f"cpu ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
    return f"{d.platform}: {d.device_kind}"


def write_json(out: Path, record: dict) -> None:
    """Write a result file whole or not at all: a temporary file of this process, then a rename
    (runners of other slices of the row may be merging into the same file at the same time)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record, indent=1, allow_nan=False, default=_json_default))
    os.replace(tmp, out)


def train_command(row: Row, run_dir: Path, resume: bool) -> list[str]:
    """The ``train.py`` command line of a row."""
    cmd = [
        sys.executable,
        str(REPO / "train.py"),
        "--agent",
        row.agent,
        "--scene",
        row.scene,
        "--num-envs",
        str(row.num_envs),
        "--total-steps",
        str(row.total_steps),
        "--seed",
        str(row.first_seed),
        "--num-seeds",
        str(row.seeds),
        "--out",
        str(run_dir),
        "--no-tensorboard",
        *row.train_args,
    ]
    for k, v in row.env_overrides:
        cmd += ["--env-override", f"{k}={json.dumps(v)}"]
    if resume:
        cmd.append("--resume")
    return cmd


def seed_dirs(row: Row, run_dir: Path) -> list[Path]:
    return [run_dir] if row.seeds == 1 else [run_dir / f"seed-{s}" for s in range(row.seeds)]


def _has_checkpoint(d: Path) -> bool:
    return any((d / "checkpoints").glob("ckpt-*")) if (d / "checkpoints").is_dir() else False


def _progress(d: Path) -> dict:
    p = d / "progress.json"
    try:
        return json.loads(p.read_text()) if p.is_file() else {}
    except json.JSONDecodeError:
        return {}


def _resumed_from(d: Path) -> int | None:
    """The update a run's last invocation resumed from (``config.json``), None if it started
    fresh: its ``progress.json`` times that invocation alone."""
    try:
        cfg = json.loads((d / "config.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return cfg.get("resumed_from_update")


def _alive(progress: dict) -> bool | None:
    """Whether the trainer that wrote ``progress`` still runs (None: it ran on another host)."""
    if progress.get("host") != platform.node():
        return None
    try:
        os.kill(int(progress["pid"]), 0)
    except (KeyError, TypeError, ValueError, ProcessLookupError):
        return False
    except PermissionError:  # a process of another user holds that pid
        return True
    return True


def training_state(row: Row, runs_dir: Path) -> list[str]:
    """What ``runs_dir`` holds of a row's training: one line per run folder (the row's own and
    one per seed slice), e.g. ``explorer-entropy-8.seeds-0-1: stopped at update 214/228,
    resumable from its checkpoint``; a trainer whose process is gone is reported as killed."""
    runs_dir = Path(runs_dir)
    folders = [runs_dir / row.name, *sorted(runs_dir.glob(f"{glob.escape(row.name)}.seeds-*"))]
    lines = []
    for f in folders:
        seeds = sorted(f.glob("seed-*")) if f.is_dir() else []
        dirs = seeds or [f]
        p = _progress(dirs[0])
        if not p:
            continue
        status = p.get("status", "?")
        if status in ("compiling", "running"):
            alive = _alive(p)
            if alive is None:
                status = f"{status} on {p.get('host')}"
            elif not alive:
                status = "killed"
        line = f"{f.name}: {status} at update {p.get('update')}/{p.get('num_updates')}"
        if status != "finished" and all(_has_checkpoint(d) for d in dirs):
            line += ", resumable from its checkpoint"
        lines.append(line)
    return lines


def _records(d: Path) -> list[dict]:
    """The rows of a run's ``metrics.jsonl`` (a torn last line of a killed run is skipped)."""
    p = d / "metrics.jsonl"
    if not p.is_file():
        return []
    recs = []
    for line in p.read_text().splitlines():
        try:
            recs.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return recs


def _curve(recs: list[dict]) -> list[dict]:
    """Evenly spaced records with the curve metrics (None where missing)."""
    if not recs:
        return []
    idx = np.unique(np.linspace(0, len(recs) - 1, min(CURVE_POINTS, len(recs))).astype(int))
    return [
        {"env_steps": recs[i].get("env_steps"), **{k: recs[i].get(k) for k in CURVE_KEYS}}
        for i in idx
    ]


# The thesis' tables are its training runs' TensorBoard averages of running counts sampled every
# 60 decisions (env.config.UNITY_STATS_INTERVAL). The trainer's ``env/<metric>`` is the same
# running count averaged over every decision of every env of an update; a row records its mean
# over the last LOGGED_UPDATES updates (655k env steps at 2048 envs: ML-Agents' summary period
# of the thesis' runs is 30,000 steps, shorter than one update).
# Leaves and volume by Unity's count (``maps/unity_visits.py``); runs older than that metric
# fall back to ours (``leaves_counted_by`` says which).
LOGGED_UPDATES = 5
TRAINING_LOGGED = (
    ("objects_scanned_logged", ("env/objects_scanned",)),
    ("voxels_scanned_logged", ("env/voxels_scanned",)),
    ("leaves_visited_logged", ("env/leaves_visited_unity", "env/leaves_visited")),
    ("visited_volume_logged", ("env/visited_volume_unity", "env/visited_volume_thesis")),
)


def training_logged(recs: list[dict]) -> dict[str, Any]:
    """The running counts as the thesis logged them, over a run's last ``LOGGED_UPDATES``
    updates (``TRAINING_LOGGED``: the first of its keys the run logged), and the thesis' F1 of
    the objects and volume."""
    from octovox_jax.eval.metrics import f1_thesis

    out: dict[str, Any] = {}
    for name, keys in TRAINING_LOGGED:
        key = next((k for k in keys if any(k in r for r in recs)), keys[-1])
        out[name] = _last_mean(recs, key, LOGGED_UPDATES)
    unity = any("env/leaves_visited_unity" in r for r in recs)
    out["leaves_counted_by"] = "unity" if unity else "ours"
    o, v = out["objects_scanned_logged"], out["visited_volume_logged"]
    out["f1_thesis_logged"] = None if o is None or v is None else float(f1_thesis(o, v))
    return out


def _last_mean(recs: list[dict], key: str, last: int = 10) -> float | None:
    """Mean of ``key`` over the last ``last`` records that logged it."""
    vals = [float(r[key]) for r in recs if r.get(key) is not None]
    return float(np.mean(vals[-last:])) if vals else None


def train_row(row: Row, run_dir: Path, deadline: float | None, log=print) -> str:
    """Train (or resume) a row's seeds. Returns "finished" or "interrupted"."""
    dirs = seed_dirs(row, run_dir)
    if all(_progress(d).get("status") == "finished" for d in dirs):
        return "finished"
    resume = all(_has_checkpoint(d) for d in dirs)
    cmd = train_command(row, run_dir, resume)
    log("$ " + shlex.join(cmd))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    interrupted = False

    def pump() -> None:  # the trainer's console, line by line, while the main thread keeps time
        assert proc.stdout is not None
        for line in proc.stdout:
            log(f"  [{row.name}] {line.rstrip()}")

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    while proc.poll() is None:
        if deadline is not None and time.time() > deadline and not interrupted:
            log(f"  [{row.name}] deadline reached: interrupting (the trainer checkpoints)")
            proc.send_signal(signal.SIGINT)
            interrupted = True
        time.sleep(0.5)
    reader.join(timeout=10)
    if proc.returncode == 130 or interrupted:
        return "interrupted"
    if proc.returncode != 0:
        raise RuntimeError(f"training of row {row.name} failed with exit status {proc.returncode}")
    return "finished"


def _slice_arg(row: Row) -> str:
    """`` --seed-slice A:B`` for a seed slice of a row, and `` --reward-profile P`` for a row run
    under another profile than its registered one (``run --reward-profile``), else nothing (for
    the recorded commands)."""
    out = ""
    if row.slice_of is not None:
        out = f" --seed-slice {row.first_seed}:{row.first_seed + row.seeds}"
    registered = rows.ROWS.get(row.name)
    p = rows.reward_profile_of(row)
    if registered is not None and p is not None and p != rows.reward_profile_of(registered):
        out += f" --reward-profile {p}"
    return out


def _evaluate_length(row: Row, dirs: list[Path] | None, steps: int, label: str, log) -> dict:
    """The in-depth evaluation of a row's seeds (``dirs``; None for a baseline) at one episode
    length, logged under ``label``."""
    from octovox_jax.experiments.evaluate import evaluate_row

    log(
        f"  [{label}] evaluating {row.seeds} seed(s) x {row.episodes} episodes of {steps} decisions"
    )
    ev = evaluate_row(
        dirs,
        agent=row.agent,
        scene=row.scene,
        episodes=row.episodes,
        max_steps=steps,
        overrides=dict(row.env_overrides),
        baseline=row.baseline,
        baseline_seeds=row.seeds,
    )
    objs = ", ".join(f"{s['objects_scanned']:.2f}" for s in ev["per_seed"])
    log(f"  [{label}] {steps} decisions: objects scanned per seed {objs} ({ev['seconds']:.0f} s)")
    return ev


def _evaluate_darpa_test(row: Row, dirs: list[Path], test: str, label: str, log) -> dict:
    """One DARPA test of a row's seeds with the row's episodes and length, summarized."""
    from octovox_jax.experiments.evaluate import evaluate_darpa

    log(f"  [{label}] DARPA {test}: {row.seeds} seed(s) x {row.darpa_episodes} episodes")
    res = evaluate_darpa(dirs, test, episodes=row.darpa_episodes, max_steps=row.darpa_steps)
    res["summary"] = darpa_summary(res["per_seed"])
    log(f"  [{label}] DARPA {test} done ({res['seconds']:.0f} s)")
    return res


def add_evaluations(
    row: Row,
    results_dir: Path,
    runs_dir: Path,
    eval_steps: Sequence[int],
    force: bool = False,
    log=print,
    darpa: Sequence[str] = (),
) -> list[int | str]:
    """Evaluate a done row's seeds at more episode lengths (and in DARPA tests) and add them to
    its result file.

    The policies come from ``runs_dir/<row>/`` (the training's run folders or
    ``run --export-policies``); they must be the checkpoints the result was evaluated with, so
    nothing else of the record changes: its training, its other evaluations and its device stay,
    the summary gains the new lengths and ``commands`` this call. A slice's file is evaluated
    (``row`` a ``seed_slice``) and the merged file is rebuilt from the slices by the caller.

    Args:
        darpa: DARPA tests to add (``obj-goal``, ``env-goal``), ``row.darpa_episodes`` episodes
            of ``row.darpa_steps`` decisions per seed, as ``run`` evaluates them.

    Returns:
        The episode lengths and DARPA tests evaluated (those the result already had are skipped
        unless ``force``).

    Raises:
        ValueError: no result, a partial or merged result, a DARPA test of a baseline, or
            policies that are not the result's (nothing is written then).
    """
    from octovox_jax.eval import policy as policy_lib

    out = result_path(row, results_dir)
    if not out.is_file():
        raise ValueError(f"{row.result_name} has no result in {results_dir}: run it first")
    r = json.loads(out.read_text())
    if r.get("slices"):
        raise ValueError(
            f"{row.name} is merged from seed slices {', '.join(r['slices'])}: evaluate each "
            "with --seed-slice A:B (the merged file is rebuilt from them)"
        )
    if r.get("partial"):
        raise ValueError(f"{row.result_name}'s training was cut off: run the row to its end first")
    if darpa and row.baseline is not None:
        raise ValueError(f"{row.name} is a baseline: DARPA tests evaluate trained policies only")
    todo = [int(s) for s in eval_steps if force or str(int(s)) not in r["eval"]]
    for s in eval_steps:
        if int(s) not in todo:
            log(f"  [{row.result_name}] already evaluated at {s} decisions (--force redoes it)")
    tests = [t for t in darpa if force or t not in r.get("darpa", {})]
    for t in darpa:
        if t not in tests:
            log(f"  [{row.result_name}] already has DARPA {t} (--force redoes it)")
    if not todo and not tests:
        return []
    dirs = None
    if row.baseline is None:
        dirs = seed_dirs(row, Path(runs_dir) / row.result_name)
        try:
            steps = [policy_lib.load_run(d).step for d in dirs]
        except policy_lib.RunError as e:
            raise ValueError(f"{row.result_name}: {e}") from e
        known = next(iter(r["eval"].values()), {}).get("checkpoint_steps")
        if known is not None and list(known) != steps:
            raise ValueError(
                f"the policies in {Path(runs_dir) / row.result_name} are of env step(s) {steps}, "
                f"the result's evaluations of {list(known)}: not the same checkpoints"
            )
    for steps_n in todo:
        r["eval"][str(steps_n)] = _evaluate_length(row, dirs, steps_n, row.result_name, log)
    for test in tests:
        r.setdefault("darpa", {})[test] = _evaluate_darpa_test(
            row, dirs, test, row.result_name, log
        )
        r["darpa_thesis"] = row.darpa_thesis_numbers
    what = (f" --eval-steps {' '.join(map(str, todo))}" if todo else "") + (
        f" --darpa {' '.join(tests)}" if tests else ""
    )
    r["commands"].append(
        f"python -m octovox_jax.experiments evaluate {row.name}{_slice_arg(row)} --runs {runs_dir}"
        f"{what}"
        f"  # {row.episodes} episodes per seed"
        + (f", DARPA {row.darpa_episodes} of {row.darpa_steps} decisions" if tests else "")
        + f", on {device_name()}"
    )
    r["summary"] = summarize_row(row, r["eval"], r["train"])
    write_json(out, r)
    added = [f"{n} decisions" for n in todo] + [f"DARPA {t}" for t in tests]
    log(f"  [{row.result_name}] added {', '.join(added)} to {out}")
    return [*todo, *tests]


def summarize_row(row: Row, evals: dict[str, dict], train: list[dict]) -> dict[str, Any]:
    """Mean and 95 % interval over seeds of every evaluated metric, per episode length.

    Only metrics that every seed's evaluation has are summarized: seeds merged from slices that
    were evaluated by different versions of the evaluator keep their extra metrics per seed, but
    an interval over fewer seeds than the row has would read as the row's.
    """
    out: dict[str, Any] = {}
    for steps, ev in evals.items():
        keys = sorted(set.intersection(*(set(s) for s in ev["per_seed"])))
        out[steps] = {k: stats.mean_ci([s[k] for s in ev["per_seed"]]) for k in keys}
        # The thesis' SD column is over episodes; ours: the mean over seeds of each seed's SD.
        sds = [s["objects_scanned"] for s in ev["per_seed_sd"]]
        out[steps]["objects_scanned_sd"] = stats.mean_ci(sds)
    rates = [t["steps_per_s"] for t in train if t.get("steps_per_s")]
    out["train_steps_per_s"] = stats.mean_ci(rates) if rates else None
    logged = [t["logged_in_training"] for t in train if t.get("logged_in_training")]
    if logged:
        out["logged_in_training"] = {
            k: stats.mean_ci([x[k] for x in logged if x.get(k) is not None])
            for k in logged[0]
            if k != "leaves_counted_by"
        }
        out["logged_in_training"]["leaves_counted_by"] = sorted(
            {x.get("leaves_counted_by", "ours") for x in logged}
        )
    return out


def darpa_summary(per_seed: list[dict]) -> dict[str, Any]:
    """Mean and 95 % interval over seeds of each DARPA metric (seeds without a value, e.g. no
    goal reached, are left out)."""
    return {k: stats.mean_ci([s[k] for s in per_seed if s.get(k) is not None]) for k in per_seed[0]}


def run_row(
    row: Row,
    results_dir: Path = DEFAULT_RESULTS,
    runs_dir: Path = DEFAULT_RUNS,
    deadline: float | None = None,
    force: bool = False,
    log=print,
    eval_reserve_s: float = 0.0,
    export_dir: Path | None = None,
    shared_device: bool = False,
) -> str:
    """Train, evaluate and record one row.

    With a ``deadline``, training is interrupted ``eval_reserve_s`` seconds per evaluated episode
    length before it; the checkpoint it then writes is evaluated and recorded as a *partial*
    result (``"partial": true`` and the env steps reached), which ``run`` redoes next time.

    Returns:
        "done", "partial", "skipped" or "interrupted" (no checkpoint to evaluate).
    """

    if row.same_as:
        raise ValueError(f"row {row.name} shows row {row.same_as}'s result: run that row")
    out = result_path(row, results_dir)
    if is_done(row, results_dir) and not force:
        return "skipped"
    run_dir = Path(runs_dir) / row.result_name
    t0 = time.time()
    cmds = []
    train: list[dict] = []
    partial = False
    if row.baseline is None:
        train_deadline = None
        if deadline is not None:
            train_deadline = deadline - eval_reserve_s * (len(row.eval_steps) + len(row.darpa))
        status = train_row(row, run_dir, train_deadline, log)
        shown = ["python", "train.py", *train_command(row, run_dir, resume=False)[2:]]
        cmds.append(shlex.join(shown))
        if status != "finished":
            if not all(_has_checkpoint(d) for d in seed_dirs(row, run_dir)):
                return "interrupted"
            partial = True
        if export_dir is not None:
            try:
                for d in export_policies(row, run_dir, export_dir):
                    log(f"  [{row.name}] exported the policy to {d}")
            except (OSError, ValueError, KeyError) as e:  # the evaluation still runs
                log(f"  [{row.name}] policy export failed: {e}")
        for s, d in enumerate(seed_dirs(row, run_dir)):
            p = _progress(d)
            recs = _records(d)
            train.append(
                {
                    "seed": row.first_seed + s,
                    "env_steps": p.get("env_steps"),
                    "steps_per_s": p.get("steps_per_s"),
                    "compile_s": p.get("compile_s"),
                    "train_s": p.get("train_s"),
                    "init_s": p.get("init_s"),
                    "peak_rss_gb": p.get("peak_rss_gb"),
                    # steps_per_s, compile_s and train_s time the last invocation only
                    "resumed_from_update": _resumed_from(d),
                    # another program ran on the same device meanwhile (``run --shared-device``)
                    "shared_device": shared_device,
                    "final_objects_scanned": _last_mean(recs, "episode/objects_scanned"),
                    "final_return": _last_mean(recs, "episode/return"),
                    "logged_in_training": training_logged(recs),
                    "curve": _curve(recs),
                }
            )
    evals = {}
    for steps in row.eval_steps:
        evals[str(steps)] = _evaluate_length(
            row, None if row.baseline else seed_dirs(row, run_dir), steps, row.name, log
        )
    darpa_results = {}
    for test in row.darpa if row.baseline is None else ():
        darpa_results[test] = _evaluate_darpa_test(
            row, seed_dirs(row, run_dir), test, row.name, log
        )
    cmds.append(
        f"python -m octovox_jax.experiments run {row.name}{_slice_arg(row)}"
        + f"  # evaluation: {row.episodes} "
        f"episodes per seed at {', '.join(map(str, row.eval_steps))} decisions"
        + (
            f"; DARPA {', '.join(row.darpa)}: {row.darpa_episodes} episodes per seed of "
            f"{row.darpa_steps} decisions"
            if darpa_results
            else ""
        )
    )
    record = {
        "row": row.name,
        "agent": row.agent,
        "table": row.table,
        "scene": row.scene,
        "total_steps": row.total_steps,
        "seeds": row.seeds,
        "first_seed": row.first_seed,
        "slice_of": row.slice_of,
        "num_envs": row.num_envs,
        "baseline": row.baseline,
        "train_args": list(row.train_args),
        "env_overrides": dict(row.env_overrides),
        "ablation_of": row.ablation_of,
        "note": row.note,
        "partial": partial,
        "thesis": row.thesis_numbers,
        "commands": cmds,
        "device": device_name(),
        "finished": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "row_seconds": time.time() - t0,
        "train": train,
        "eval": evals,
        "summary": summarize_row(row, evals, train),
        "darpa": darpa_results,
        "darpa_thesis": row.darpa_thesis_numbers,
    }
    write_json(out, record)
    log(f"  [{row.name}] wrote {out}" + (" (partial: training was cut off)" if partial else ""))
    return "partial" if partial else "done"


def slice_results(row: Row, results_dir: Path, partial: bool = False) -> list[dict]:
    """The result records of ``row``'s seed slices, by first seed: the complete ones, and with
    ``partial`` also those whose training was cut off."""
    out = []
    for p in sorted(Path(results_dir).glob(f"{row.name}.seeds-*-*.json")):
        try:
            r = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if r.get("row") == row.name and r.get("slice_of") == row.seeds:
            if partial or not r.get("partial"):
                r["_file"] = p.name
                out.append(r)
    return sorted(out, key=lambda r: (r["first_seed"], bool(r.get("partial"))))


# What the slices of one row must share to be merged (the rest is per seed or per call).
_SLICE_SAME = ("agent", "scene", "total_steps", "num_envs", "train_args", "env_overrides")


def combine_slices(row: Row, chain: list[dict]) -> dict[str, Any]:
    """One record from seed-slice records in seed order (disjoint, sharing ``_SLICE_SAME``):
    per-seed training records, evaluations and DARPA results in seed order and the summaries
    over all their seeds. The episode lengths and DARPA tests kept are those every slice
    evaluated; ``partial`` is true when any slice's training was cut off."""
    steps_keys = [k for k in chain[0]["eval"] if all(k in r["eval"] for r in chain)]
    evals = {}
    for k in steps_keys:
        evs = [r["eval"][k] for r in chain]
        evals[k] = {
            "per_seed": [s for e in evs for s in e["per_seed"]],
            "per_seed_sd": [s for e in evs for s in e["per_seed_sd"]],
            "per_episode": {
                m: [row_ for e in evs for row_ in e["per_episode"][m]]
                for m in evs[0]["per_episode"]
                if all(m in e["per_episode"] for e in evs)
            },
            "checkpoint_steps": [c for e in evs for c in e["checkpoint_steps"]],
            "episodes": evs[0]["episodes"],
            "max_steps": evs[0]["max_steps"],
            "seconds": sum(e["seconds"] for e in evs),
            "device": " + ".join(dict.fromkeys(e["device"] for e in evs)),
        }
    darpa = {}
    for test in (
        t for t in chain[0].get("darpa", {}) if all(t in r.get("darpa", {}) for r in chain)
    ):
        ds = [r["darpa"][test] for r in chain]
        per_seed = [s for d in ds for s in d["per_seed"]]
        darpa[test] = {
            **{k: v for k, v in ds[0].items() if k not in ("per_seed", "summary", "seconds")},
            "per_seed": per_seed,
            "seconds": sum(d["seconds"] for d in ds),
            "summary": darpa_summary(per_seed),
        }
    train = [t for r in chain for t in r["train"]]
    return {
        **{k: v for k, v in chain[0].items() if k != "_file"},
        "seeds": sum(r["seeds"] for r in chain),
        "first_seed": chain[0]["first_seed"],
        "slice_of": None,
        "partial": any(r.get("partial") for r in chain),
        "slices": [r["_file"] for r in chain],
        "commands": [c for r in chain for c in r["commands"]],
        "device": " + ".join(dict.fromkeys(r["device"] for r in chain)),
        "finished": max(r["finished"] for r in chain),
        "row_seconds": sum(r["row_seconds"] for r in chain),
        "train": train,
        "eval": evals,
        "summary": summarize_row(row, evals, train),
        "darpa": darpa,
    }


def merge_slices(row: Row, results_dir: Path, log=print) -> Path | None:
    """Write ``<row>.json`` from seed-slice results once they cover every seed of ``row``.

    Slices (``run --seed-slice A:B``) train and evaluate some of a row's seeds in their own call,
    so a row longer than one device call can still be done. The merged record is what one call
    with every seed would have written (``combine_slices``); ``slices`` names the files it came
    from and ``device`` every device they ran on. Each slice evaluated its seeds over the same
    evaluation episodes (one call over all seeds gives each seed its own), so seeds' episodes may
    repeat across slices.

    Returns:
        The merged file, or None while the slices do not yet cover the row (or disagree on the
        training setup, which is logged).
    """
    parts = slice_results(row, results_dir)
    chain, nxt = [], 0
    for r in parts:
        if r["first_seed"] == nxt:
            chain.append(r)
            nxt += r["seeds"]
    if nxt != row.seeds or not chain:
        return None
    for k in _SLICE_SAME:
        if any(r.get(k) != chain[0].get(k) for r in chain):
            log(f"  [{row.name}] seed slices differ in {k}: not merged")
            return None
    record = {**combine_slices(row, chain), "first_seed": 0}
    out = result_path(row, results_dir)
    write_json(out, record)
    log(f"  [{row.name}] merged {len(chain)} seed slices into {out}")
    return out


def slices_so_far(row: Row, results_dir: Path) -> dict[str, Any] | None:
    """What a row's seed slices add up to before they are merged: the slices that share the
    first slice's training setup, one per seed range (a complete slice before a partial one of
    the same seeds), combined, with ``incomplete`` listing the seeds not yet run and the seeds
    whose training was cut off. For the report only: such a record never counts for a claim.

    Returns:
        None when the row has no slice result, or is already merged.
    """
    if result_path(row, results_dir).exists():
        return None
    parts = slice_results(row, results_dir, partial=True)
    if not parts:
        return None
    chain: list[dict] = []
    covered: set[int] = set()
    for r in parts:
        seeds = set(range(r["first_seed"], r["first_seed"] + r["seeds"]))
        same = all(r.get(k) == parts[0].get(k) for k in _SLICE_SAME)
        if same and not seeds & covered:
            chain.append(r)
            covered |= seeds
    cut = [
        (t["seed"], t.get("env_steps") or 0) for r in chain if r.get("partial") for t in r["train"]
    ]
    record = combine_slices(row, chain)
    record["incomplete"] = {
        "missing_seeds": sorted(set(range(row.seeds)) - covered),
        "partial_seeds": [{"seed": s, "env_steps": n} for s, n in cut],
        "of_seeds": row.seeds,
    }
    return record


def export_policies(row: Row, run_dir: Path, dest: Path) -> list[Path]:
    """Copy each seed's run folder into ``dest/<row>/`` with only what evaluation needs: the
    run's JSON and metrics files and its newest checkpoint cut down to the actor's parameters
    (about 1.2 MB a seed, against the full runner state's tens of MB). ``run --runs dest`` then
    evaluates the row again without training it (its progress says finished).

    Returns:
        The exported seed folders.
    """
    import hashlib
    import shutil

    from octovox_jax.eval.policy import ACTOR_PREFIX
    from octovox_jax.rl import checkpoint as ckpt_lib

    out = []
    for d in seed_dirs(row, run_dir):
        target = Path(dest) / row.result_name / d.relative_to(run_dir)
        target.mkdir(parents=True, exist_ok=True)
        for f in d.iterdir():
            if f.is_file() and f.suffix in (".json", ".jsonl", ".csv"):
                shutil.copy2(f, target / f.name)
        ckpt = ckpt_lib.latest_checkpoint(d)
        meta = ckpt_lib.read_metadata(ckpt)
        keep = {
            f"leaf_{i:05d}"
            for i, leaf in enumerate(meta["leaves"])
            if leaf["path"].startswith(ACTOR_PREFIX)
        }
        c_out = target / "checkpoints" / ckpt.name
        c_out.mkdir(parents=True, exist_ok=True)
        with np.load(ckpt / "state.npz") as npz:
            np.savez(c_out / "state.npz", **{k: npz[k] for k in npz.files if k in keep})
        meta["sha256"] = hashlib.sha256((c_out / "state.npz").read_bytes()).hexdigest()
        meta.setdefault("metadata", {})["exported"] = "actor parameters only"
        (c_out / "meta.json").write_text(json.dumps(meta, indent=1))
        out.append(target)
    return out


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serializable: {type(x)}")


def estimate_seconds(row: Row, results_dir: Path, as_slices: bool = False) -> float:
    """GPU seconds a row needs, from the training rates earlier results measured at the same
    seed count, plus overhead: the rates of the row's own agent on its scene where some exist (its
    other slices, or another row of that agent and scene), else the slowest rate seen.

    With ``as_slices``, a row of several seeds with no measured rate at its seed count is
    estimated as that many one-seed slices (``--seed-slice``), each with its own overhead.
    """
    if row.baseline is not None:
        return 120.0
    if as_slices and row.seeds > 1:
        own = estimate_seconds(row, results_dir)
        if math.isnan(own):
            return row.seeds * estimate_seconds(row.seed_slice(0, 1), results_dir)
        return own
    measured = []  # ((agent, scene), rate, overhead)
    for p in Path(results_dir).glob("*.json"):
        try:
            r = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        # A merged row's rates come from its slices' programs, not from one of row.seeds seeds.
        if r.get("seeds") != row.seeds or not r.get("train") or r.get("slices"):
            continue
        # A resumed training's rate and overhead time its last few updates, not a row's run; a
        # training that shared its device ran slower than the device runs one.
        if any(t.get("resumed_from_update") or t.get("shared_device") for t in r["train"]):
            continue
        s = r["summary"].get("train_steps_per_s") or {}
        if s.get("mean"):
            overhead = max(0.0, r.get("row_seconds", 0.0) - row_train_seconds(r))
            measured.append(((r.get("agent"), r.get("scene")), s["mean"], overhead))
    own = [m for m in measured if m[0] == (row.agent, row.scene)]
    measured = own or measured
    if not measured:
        return float("nan")
    rates = [m[1] for m in measured]
    overhead = float(np.median([m[2] for m in measured]))
    # steps_per_s counts the env steps of all seeds together (train.py's rate).
    return row.total_steps * row.seeds / min(rates) + overhead


def row_train_seconds(r: dict) -> float:
    return max((t.get("train_s") or 0.0) for t in r["train"]) if r.get("train") else 0.0
