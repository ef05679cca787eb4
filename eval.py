"""Evaluate trained runs and baselines: DARPA obj-goal / env-goal tests and in-depth metrics.

    python eval.py --darpa obj-goal --checkpoint runs/explorer-entropy-8-island-large-s0
    python eval.py --darpa env-goal --checkpoint RUN_A RUN_B RUN_C      # one comparison table
    python eval.py --darpa obj-goal                                     # the newest run in runs/
    python eval.py --darpa env-goal --agent random scripted             # baselines
    python eval.py --checkpoint RUN                                     # in-depth, run's scene

See ``octovox_jax/eval/`` (``darpa.py`` for the tests, ``report.py`` for the files written).
Without ``--out`` the files go to ``RUN_DIR/eval/<test>``; when that folder already holds an
evaluation, to the first free ``<test>-2``, ``<test>-3``, ... (earlier evaluations are kept). An
explicit ``--out`` that holds one is refused unless ``--force`` is given. Errors are one line
(``error: ...``, exit status 2).
"""

from __future__ import annotations

import argparse
import json
import sys
import typing
from pathlib import Path

# What to train first when there is no run: the CPU try-out (four updates, minutes).
TRY_OUT = "python train.py --total-steps 524288 --out runs/try-out"


class _Parser(argparse.ArgumentParser):
    """``argparse`` with the one-line ``error: ...`` (exit status 2) that ``train.py`` prints."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="eval.py",
        description="Evaluate octovox runs (DARPA tests of thesis §3.8.1, in-depth metrics).",
    )
    p.add_argument(
        "--darpa",
        choices=("obj-goal", "env-goal"),
        default=None,
        help="DARPA test; without it, the in-depth metrics on the run's own scene",
    )
    p.add_argument(
        "--checkpoint",
        nargs="+",
        default=None,
        metavar="RUN_DIR",
        help="training run directories (several: one comparison table)",
    )
    p.add_argument(
        "--agent",
        nargs="+",
        default=None,
        choices=("random", "scripted"),
        help="baselines that need no checkpoint",
    )
    p.add_argument(
        "--setup-agent",
        default=None,
        help="agent config (observations, rewards) the baselines run under "
        "(default: explorer-entropy-8 for scripted, random for random)",
    )
    p.add_argument(
        "--scene",
        default=None,
        help="scene of an in-depth evaluation (default: the run's; island-large)",
    )
    p.add_argument("--episodes", type=int, default=16, help="episodes per evaluation (default: 16)")
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="decisions per episode (default: 8000 for DARPA tests, else 1000)",
    )
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default: 0)")
    p.add_argument(
        "--num-layouts",
        type=int,
        default=None,
        help="scene-bank layouts (default: the scene's, 256)",
    )
    p.add_argument("--bank-seed", type=int, default=0, help="scene-bank seed (default: 0)")
    p.add_argument(
        "--chunk", type=int, default=500, help="decisions per compiled scan call (default: 500)"
    )
    p.add_argument(
        "--env-override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra env override (an EnvConfig or EpisodeConfig field), repeatable, "
        "e.g. object_scanned_threshold=0.9",
    )
    p.add_argument(
        "--deterministic",
        action="store_true",
        help="trained policies act with their mean (default: sampled, as ML-Agents)",
    )
    p.add_argument("--runs-dir", default="runs", help="where training runs live (default: runs)")
    p.add_argument(
        "--out",
        default=None,
        help="output folder (default: RUN_DIR/eval/<test>, or runs/baselines/...; a numbered "
        "<test>-N when that already holds an evaluation)",
    )
    p.add_argument(
        "--force", action="store_true", help="write into an --out that holds an evaluation"
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument(
        "--video",
        action="store_true",
        help="also write a GIF of episode 0: MuJoCo's 3-D view (needs EGL or OSMesa), else a "
        "top-down map",
    )
    p.add_argument(
        "--video-seconds",
        type=float,
        default=60.0,
        help="simulated seconds of the video (default: 60)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress display")
    return p


def _parse_override(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` with VALUE a Python literal (a bare word stays a string)."""
    import ast

    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"--env-override {text!r}: expected KEY=VALUE")
    try:
        parsed = ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        parsed = value.strip()
    return key.strip(), parsed


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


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


def _register_scene_files(scenes: list[str]) -> None:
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


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("aborted (nothing written by this evaluation after the last 'wrote' line)",
              file=sys.stderr)  # fmt: skip
        return 130


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        return _fail("--episodes must be >= 1")

    from octovox_jax.eval import darpa, report
    from octovox_jax.eval.policy import RunError, latest_run
    from octovox_jax.eval.rollout import ProgressPrinter
    from octovox_jax.rl.checkpoint import CheckpointError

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
        overrides = tuple(_parse_override(o) for o in args.env_override)
        _register_scene_files([args.scene, *(_run_scene(r) for r in runs)])
    except ValueError as e:
        return _fail(str(e))

    test = args.darpa
    test_dir = test or "in-depth"
    base = dict(
        test=test, setup_agent=args.setup_agent, scene=args.scene, num_episodes=args.episodes,
        max_steps=args.max_steps, seed=args.seed, num_layouts=args.num_layouts,
        bank_seed=args.bank_seed, chunk=args.chunk, deterministic=args.deterministic,
        overrides=overrides,
    )  # fmt: skip
    specs = [darpa.EvalSpec(run_dir=r, **base) for r in runs]
    specs += [darpa.EvalSpec(baseline=b, **base) for b in baselines]
    several = len(specs) > 1
    results = []
    for spec in specs:
        try:
            prepared = darpa.prepare(spec)
        except (RunError, CheckpointError, ValueError) as e:
            return _fail(str(e))
        label = prepared.label
        if args.out is not None:
            out = Path(args.out) / label if several else Path(args.out)
            if _holds_result(out) and not args.force:
                return _fail(
                    f"--out {out} already holds an evaluation: pass --force to overwrite it, or "
                    "leave --out out to get a new numbered folder"
                )
        elif spec.run_dir is not None:
            out = free_folder(Path(spec.run_dir) / "eval" / test_dir)
        else:
            out = free_folder(Path(args.runs_dir) / "baselines" / label / "eval" / test_dir)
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


if __name__ == "__main__":
    sys.exit(main())
