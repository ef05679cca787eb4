"""``eval.py``: evaluate trained runs and baselines (DARPA obj-goal / env-goal tests, in-depth
metrics) and write each result where no earlier evaluation is overwritten.

Without ``--out`` the files go to ``RUN_DIR/eval/<test>``; when that folder already holds an
evaluation, to the first free ``<test>-2``, ``<test>-3``, ... An explicit ``--out`` that holds one
is refused unless ``--force`` is given. Errors are one line (``error: ...``, exit status 2).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

from octovox_jax.app.args import (
    EXIT_USAGE,
    TRY_OUT,
    EvalArgs,
    UsageError,
    eval_override,
    parse_eval_args,
    validate_eval_args,
)

EXIT_INTERRUPTED = 130


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return EXIT_USAGE


def _holds_result(folder: Path) -> bool:
    return (folder / "result.json").is_file()


def free_folder(default: Path) -> Path:
    """``default``, or the first ``<default>-N`` (N = 2, 3, ...) that holds no evaluation yet."""
    if not _holds_result(default):
        return default
    n = 2
    while _holds_result(default.with_name(f"{default.name}-{n}")):
        n += 1
    return default.with_name(f"{default.name}-{n}")


def _register_scene_files(scenes: list[str | None]) -> None:
    """Make scenes given as descriptor files (``--scene path.json``) usable by name."""
    from octovox_jax.scenes.descriptor import is_scene_file, register_scene_file

    for scene in scenes:
        if scene and is_scene_file(scene):
            register_scene_file(scene)


def _run_scene(run_dir: str) -> str | None:
    try:
        return json.loads((Path(run_dir) / "config.json").read_text())["args"]["scene"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments and evaluate. Returns the exit status (0, 2 for a bad input, 130 for
    Ctrl-C)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print(
            "aborted (nothing written by this evaluation after the last 'wrote' line)",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED


def _out_folder(args: EvalArgs, spec, label: str, several: bool, test_dir: str) -> Path:
    """Where one evaluation is written.

    Raises:
        UsageError: an explicit ``--out`` that holds an evaluation, without ``--force``.
    """
    if args.out is not None:
        out = Path(args.out) / label if several else Path(args.out)
        if _holds_result(out) and not args.force:
            raise UsageError(
                f"--out {out} already holds an evaluation: pass --force to overwrite it, or "
                "leave --out out to get a new numbered folder"
            )
        return out
    if spec.run_dir is not None:
        return free_folder(Path(spec.run_dir) / "eval" / test_dir)
    return free_folder(Path(args.runs_dir) / "baselines" / label / "eval" / test_dir)


def _main(argv: Sequence[str] | None = None) -> int:
    args = parse_eval_args(argv)
    try:
        validate_eval_args(args)
    except UsageError as e:
        return _fail(str(e))

    from octovox_jax.app import compile_cache
    from octovox_jax.eval import darpa, report
    from octovox_jax.eval.policy import RunError, latest_run
    from octovox_jax.eval.rollout import ProgressPrinter
    from octovox_jax.rl.checkpoint import CheckpointError

    compile_cache.enable()
    runs = list(args.checkpoint or [])
    baselines = list(args.agent or [])
    if not runs and not baselines:
        found = latest_run(args.runs_dir)
        if found is None:
            return _fail(
                f"no trained run under {args.runs_dir}/: try `{TRY_OUT}` first (four updates, "
                f"minutes on a CPU; the README gives the full run), or evaluate a baseline with "
                f"`--agent random` (or `--agent scripted`)"
            )
        print(f"evaluating the most recent run: {found}", file=sys.stderr)
        runs = [str(found)]
    for r in runs:
        if not Path(r).is_dir():
            return _fail(f"checkpoint {r}: no such run directory")

    try:
        overrides = tuple(eval_override(o) for o in args.env_override)
        _register_scene_files([args.scene, *(_run_scene(r) for r in runs)])
    except ValueError as e:
        return _fail(str(e))

    test = args.darpa
    test_dir = test or "in-depth"
    base = dict(
        test=test,
        setup_agent=args.setup_agent,
        scene=args.scene,
        num_episodes=args.episodes,
        max_steps=args.max_steps,
        seed=args.seed,
        num_layouts=args.num_layouts,
        bank_seed=args.bank_seed,
        chunk=args.chunk,
        deterministic=args.deterministic,
        overrides=overrides,
    )
    specs = [darpa.EvalSpec(run_dir=r, **base) for r in runs]
    specs += [darpa.EvalSpec(baseline=b, **base) for b in baselines]
    several = len(specs) > 1
    results = []
    for spec in specs:
        try:
            prepared = darpa.prepare(spec)
            out = _out_folder(args, spec, prepared.label, several, test_dir)
        except (RunError, CheckpointError, ValueError) as e:
            return _fail(str(e))
        label = prepared.label
        progress = None if args.quiet else ProgressPrinter(f"{label} {test_dir}")
        result = darpa.evaluate(spec, progress=progress, prepared=prepared)
        if progress is not None:
            progress.close()
        written = report.write_result(result, out, plots=not args.no_plots)
        if args.video:
            from octovox_jax.eval import video

            msg = video.try_render(result, out / "episode.gif", seconds=args.video_seconds)
            print(msg, file=sys.stderr)
        print(f"{label}: wrote {', '.join(str(p) for p in written)}", file=sys.stderr)
        results.append(result)

    print(report.comparison_markdown(results))
    if several:
        out = Path(args.out) if args.out else Path(args.runs_dir) / "comparisons" / test_dir
        paths = report.write_comparison(results, out)
        print(f"comparison: wrote {', '.join(str(p) for p in paths)}", file=sys.stderr)
    return 0
