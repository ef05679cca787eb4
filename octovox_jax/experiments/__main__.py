"""``python -m octovox_jax.experiments run|status|report``: the reproduction experiments.

    python -m octovox_jax.experiments run explorer-entropy-8 random --max-minutes 9
    python -m octovox_jax.experiments run 4.1 4.2 --num-seeds 5   # the rows of thesis tables
    python -m octovox_jax.experiments status
    python -m octovox_jax.experiments run 4.1 --reward-profile unity --results DIR  # other profile
    python -m octovox_jax.experiments report          # experiments/REPORT.md from the results

``run`` trains and evaluates the named rows or the rows of the named thesis tables (``list``
shows them; ``ablations`` and ``all`` too) in order, skipping rows that already have a result file
(``--force`` redoes them); see ``experiments.runner``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from octovox_jax.app.args import REWARD_PROFILES
from octovox_jax.experiments import rows as rows_lib
from octovox_jax.experiments import runner

DEFAULT_REPORT = runner.REPO / "experiments" / "REPORT.md"


def _stale(row: rows_lib.Row, results_dir: Path) -> str:
    """``"; trained with another setup (...): run --force retrains it"`` for a result that no
    longer matches its row's definition, else ``""``."""
    diff = runner.setup_differs(row, results_dir)
    if not diff:
        return ""
    return f"; trained with another setup ({'; '.join(diff)}): run --force retrains it"


def _profile_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--reward-profile",
        choices=REWARD_PROFILES,
        default=None,
        help=f"train every row with this reward profile instead of the matrix's "
        f"({rows_lib.MATRIX_REWARD_PROFILE}); its results need their own --results folder",
    )


def _profile_rows(args: argparse.Namespace) -> dict[str, rows_lib.Row] | None:
    """The registered rows under ``--reward-profile`` (None with a one-line error when that
    would mix profiles in the default results folder)."""
    p = args.reward_profile
    if p is None or p == rows_lib.MATRIX_REWARD_PROFILE:
        return dict(rows_lib.ROWS)
    if runner.is_default_results(args.results):
        print(
            f"error: --reward-profile {p} differs from the matrix's "
            f"({rows_lib.MATRIX_REWARD_PROFILE}): give its results their own folder with "
            "--results DIR",
            file=sys.stderr,
        )
        return None
    return {n: rows_lib.with_reward_profile(r, p) for n, r in rows_lib.ROWS.items()}


def _equal_elsewhere(row: rows_lib.Row, args: argparse.Namespace) -> Path | None:
    """Under ``--reward-profile`` into another folder: the matrix's result of a row that trained
    exactly ``row`` (e.g. ``ee8-unity-profile`` for ``explorer-entropy-8`` under ``unity``)."""
    if args.reward_profile is None or runner.is_default_results(args.results):
        return None
    return runner.equal_result(row, rows_lib.ROWS, runner.DEFAULT_RESULTS)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m octovox_jax.experiments",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and evaluate rows")
    r.add_argument(
        "rows", nargs="+", help="row names, thesis tables (e.g. 4.5), 'ablations' or 'all'"
    )
    r.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="stop cleanly before this many minutes have passed",
    )
    r.add_argument("--force", action="store_true", help="redo rows that have a result")
    r.add_argument(
        "--eval-reserve",
        type=float,
        default=90.0,
        help="seconds kept free before --max-minutes per evaluated episode length "
        "(training is cut off then, and its checkpoint evaluated as partial)",
    )
    r.add_argument("--results", type=Path, default=runner.DEFAULT_RESULTS)
    r.add_argument("--runs", type=Path, default=runner.DEFAULT_RUNS)
    r.add_argument(
        "--seeds",
        "--num-seeds",
        dest="seeds",
        type=int,
        default=None,
        help="override the rows' seed count (trained together in one program)",
    )
    r.add_argument(
        "--seed-slice",
        default=None,
        metavar="A:B",
        help="train and evaluate only the rows' seeds A ... B-1 (after --seeds), into "
        "<row>.seeds-A-B.json; the row's result is merged once its slices cover every seed "
        "(for rows longer than one call)",
    )
    r.add_argument("--episodes", type=int, default=None, help="override the rows' episodes")
    _profile_arg(r)
    r.add_argument(
        "--total-steps",
        type=int,
        default=None,
        help="override the rows' budget (for CPU-scale checks)",
    )
    r.add_argument("--num-envs", type=int, default=None, help="override the rows' env count")
    r.add_argument("--scene", default=None, help="override the rows' scene")
    r.add_argument(
        "--eval-steps",
        type=int,
        nargs="+",
        default=None,
        help="override the rows' evaluation episode lengths (decisions)",
    )
    r.add_argument(
        "--darpa",
        nargs="+",
        default=None,
        metavar="TEST",
        help="override the rows' DARPA tests (obj-goal, env-goal, or none)",
    )
    r.add_argument(
        "--export-policies",
        type=Path,
        default=None,
        metavar="DIR",
        help="also copy each trained seed's policy (actor only) and logs to DIR/<row>/ "
        "(`evaluate ROW --runs DIR` adds evaluations from them without training)",
    )
    r.add_argument(
        "--shared-device",
        action="store_true",
        help="say that other programs use the device meanwhile (recorded in the result; status "
        "then leaves its rates out of its estimates)",
    )
    ev = sub.add_parser(
        "evaluate",
        help="add evaluations at more episode lengths to done rows, from their policies",
    )
    ev.add_argument("rows", nargs="+", help="row names or table numbers")
    ev.add_argument(
        "--eval-steps",
        type=int,
        nargs="+",
        default=[],
        help="episode lengths (decisions) to add, e.g. 5000",
    )
    ev.add_argument(
        "--darpa",
        nargs="+",
        default=[],
        metavar="TEST",
        help="DARPA tests to add (obj-goal, env-goal), with the rows' episodes and length",
    )
    ev.add_argument(
        "--seed-slice",
        default=None,
        metavar="A:B",
        help="the seed slice whose <row>.seeds-A-B.json gains them (the merged file is rebuilt)",
    )
    ev.add_argument("--results", type=Path, default=runner.DEFAULT_RESULTS)
    ev.add_argument(
        "--runs",
        type=Path,
        default=runner.DEFAULT_RUNS,
        help="where the rows' policies are: their training's --runs, or run --export-policies",
    )
    ev.add_argument(
        "--force", action="store_true", help="evaluate again a length the result already has"
    )
    s = sub.add_parser("status", help="what is done, missing, and the time the rest needs")
    s.add_argument("--results", type=Path, default=runner.DEFAULT_RESULTS)
    s.add_argument(
        "--runs", type=Path, default=runner.DEFAULT_RUNS, help="where rows train (run --runs)"
    )
    _profile_arg(s)
    rp = sub.add_parser("report", help="regenerate REPORT.md from the result files")
    rp.add_argument("--results", type=Path, default=runner.DEFAULT_RESULTS)
    rp.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the report to write (default: experiments/REPORT.md for the matrix's results, "
        "else REPORT.md in the --results folder), its plots in plots/ beside it",
    )
    sub.add_parser("list", help="the registered rows")
    return p


DARPA_TESTS = ("obj-goal", "env-goal")


def _bad_darpa(tests, also_valid: str = "") -> bool:
    """Print the one-line error for the first unknown DARPA test in ``tests``; True if any."""
    bad = [t for t in tests if t not in DARPA_TESTS]
    if bad:
        print(
            f"error: unknown DARPA test {bad[0]!r}; valid: {', '.join(DARPA_TESTS)}{also_valid}",
            file=sys.stderr,
        )
    return bool(bad)


def _log(line: str) -> None:
    print(line, flush=True)


def _select(names: list[str]) -> list[rows_lib.Row]:
    return rows_lib.select(names)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.cmd == "list":
        for r in rows_lib.ROWS.values():
            what = (
                f"shows {r.same_as}'s result"
                if r.same_as
                else f"{r.agent} on {r.scene}, {r.seeds} seed(s), {r.total_steps:,} steps"
            )
            darpa = f", DARPA {'+'.join(r.darpa)}" if r.darpa else ""
            print(
                f"{r.name:34s} table {'/'.join(r.tables):12s} {what}{darpa}"
                f"{'  ' + r.note if r.note else ''}"
            )
        return 0
    if args.cmd == "report":
        out = args.out
        if out is None:
            default = runner.is_default_results(args.results)
            out = DEFAULT_REPORT if default else Path(args.results) / "REPORT.md"
        out = runner_report(args.results, out)
        print(f"wrote {out}")
        return 0
    if args.cmd == "status":
        registered = _profile_rows(args)
        if registered is None:
            return 2
        total = 0.0
        for r in registered.values():
            if r.same_as:
                print(f"{r.name:34s} shows {r.same_as}")
                continue
            done = runner.is_done(r, args.results)
            sliced = math.isnan(runner.estimate_seconds(r, args.results)) and r.seeds > 1
            parts = [] if done else runner.slice_results(r, args.results)
            training = [] if done else runner.training_state(r, args.runs)
            same = None if done or parts else _equal_elsewhere(r, args)
            if same is not None:
                print(
                    f"{r.name:34s} missing; the matrix's {same.stem} trained this setup "
                    "(run copies it)"
                )
                continue
            if parts:  # the seeds still missing, as one-seed slices
                rest = r.seeds - sum(p["seeds"] for p in parts)
                est = rest * runner.estimate_seconds(r.seed_slice(0, 1), args.results)
            else:
                est = runner.estimate_seconds(r, args.results, as_slices=True)
            if not done and not math.isnan(est):
                total += est
            if parts:
                seeds = ", ".join(
                    f"{p['first_seed']}:{p['first_seed'] + p['seeds']}" for p in parts
                )
                need = (
                    ""
                    if math.isnan(est)
                    else f"; the other {rest} seed(s) need ~{est / 60:.1f} min"
                )
                print(f"{r.name:34s} missing; seed slices done: {seeds} of {r.seeds} seeds{need}")
                for line in training:
                    print(f"{'':34s}   {line}")
                continue
            lacks = (
                runner.missing_evaluations(
                    r, json.loads(runner.result_path(r, args.results).read_text())
                )
                if done
                else []
            )
            when = (
                "done"
                + (f"; not evaluated yet: {', '.join(lacks)} (evaluate)" if lacks else "")
                + (_stale(r, args.results) if done else "")
                if done
                else (
                    "missing, needs ~?"
                    if math.isnan(est)
                    else f"missing, needs ~{est / 60:.1f} min"
                    + (f" as {r.seeds} one-seed slices" if sliced else "")
                )
            )
            print(f"{r.name:34s} {when}")
            for line in training:
                print(f"{'':34s}   {line}")
        print(
            f"rest: ~{total / 60:.1f} GPU minutes at the measured rates (a row of several seeds "
            f"with no rate at its seed count as one-seed slices; rows with no rate at all are "
            f"not counted)"
        )
        return 0
    try:
        selected = _select(args.rows)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.cmd == "evaluate":
        return _evaluate(args, selected)
    registered = _profile_rows(args)
    if registered is None:
        return 2
    selected = [registered[r.name] for r in selected]
    positive = (
        ("--seeds", args.seeds),
        ("--episodes", args.episodes),
        ("--total-steps", args.total_steps),
        ("--num-envs", args.num_envs),
        ("--max-minutes", args.max_minutes),
        *(("--eval-steps", v) for v in args.eval_steps or ()),
    )
    for name, v in positive:
        if v is not None and v <= 0:
            print(f"error: {name} must be positive, got {v}", file=sys.stderr)
            return 2
    import dataclasses

    changes = {
        k: v
        for k, v in (
            ("seeds", args.seeds),
            ("episodes", args.episodes),
            ("total_steps", args.total_steps),
            ("num_envs", args.num_envs),
            ("scene", args.scene),
            ("eval_steps", tuple(args.eval_steps or ()) or None),
        )
        if v is not None
    }
    if args.darpa is not None:
        tests = () if args.darpa == ["none"] else tuple(args.darpa)
        if _bad_darpa(tests, ", none"):
            return 2
        changes["darpa"] = tests
    seed_slice = None
    if args.seed_slice is not None:
        try:
            seed_slice = _parse_slice(args.seed_slice)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    t_start = time.time()
    deadline = None if args.max_minutes is None else t_start + 60 * args.max_minutes
    from octovox_jax.app import compile_cache

    compile_cache.enable()  # the evaluations run in this process; train.py enables its own
    if changes:
        selected = [
            dataclasses.replace(
                row,
                **{
                    k: v
                    for k, v in changes.items()
                    if not (k in ("total_steps", "seeds") and row.baseline)
                },
            )
            for row in selected
        ]
    # (full row, what this call runs of it), checked before anything runs.
    plan = []
    for row in selected:
        try:
            whole = seed_slice is None or row.baseline is not None  # a baseline has no seeds
            plan.append((row, row if whole else row.seed_slice(*seed_slice)))
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    for full, row in plan:
        if not runner.is_done(full, args.results) and not args.force:
            same = _equal_elsewhere(full, args)
            if same is not None:
                runner.adopt_result(full, same, args.results, log=_log)
                continue
        if runner.is_done(full, args.results) and not args.force:
            print(f"{full.name}: done (result file exists){_stale(full, args.results)}")
            continue
        if row is not full:
            if runner.is_done(row, args.results) and not args.force:
                print(f"{row.result_name}: done (result file exists){_stale(row, args.results)}")
                runner.merge_slices(full, args.results, log=_log)
                continue
        if deadline is not None:
            est = runner.estimate_seconds(row, args.results)
            left = deadline - time.time()
            if not math.isnan(est) and est > left:
                print(
                    f"{row.result_name}: not started, needs ~{est / 60:.1f} min, "
                    f"{left / 60:.1f} left"
                )
                continue
        print(
            f"{row.result_name}: running ({row.agent} on {row.scene}, {row.seeds} seed(s), "
            f"{row.total_steps:,} steps)",
            flush=True,
        )
        try:
            status = runner.run_row(
                row,
                args.results,
                args.runs,
                deadline,
                args.force,
                log=_log,
                eval_reserve_s=args.eval_reserve,
                export_dir=args.export_policies,
                shared_device=args.shared_device,
            )
        except RuntimeError as e:  # the trainer printed its own error above
            print(f"error: {e}", file=sys.stderr)
            return 1
        print(f"{row.result_name}: {status}", flush=True)
        if status == "done" and row is not full:
            runner.merge_slices(full, args.results, log=_log)
        if status in ("interrupted", "partial"):
            return 0
    return 0


def _parse_slice(text: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise ValueError(f"--seed-slice must be A:B (two integers), got {text!r}") from None
    return a, b


def _evaluate(args, selected: list[rows_lib.Row]) -> int:
    """``evaluate``: each selected row's (or slice's) result gains the episode lengths asked."""
    bad = [v for v in args.eval_steps if v <= 0]
    if bad:
        print(f"error: --eval-steps must be positive, got {bad[0]}", file=sys.stderr)
        return 2
    if _bad_darpa(args.darpa):
        return 2
    if not args.eval_steps and not args.darpa:
        print("error: evaluate needs --eval-steps N... or --darpa TEST...", file=sys.stderr)
        return 2
    from octovox_jax.app import compile_cache

    compile_cache.enable()
    try:
        cut = None if args.seed_slice is None else _parse_slice(args.seed_slice)
        plan = [
            (row, row if cut is None or row.baseline else row.seed_slice(*cut))
            for row in selected
            if not row.same_as
        ]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for full, row in plan:
        try:
            runner.add_evaluations(
                row, args.results, args.runs, args.eval_steps, args.force, _log, args.darpa
            )
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if row is not full:
            runner.merge_slices(full, args.results, log=_log)
    return 0


def runner_report(results: Path, out: Path) -> Path:
    from octovox_jax.experiments.report import write_report

    return write_report(results, out)


if __name__ == "__main__":
    sys.exit(main())
