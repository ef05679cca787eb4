#!/usr/bin/env python
"""The octovox benchmark suite: env steps/s, subsystems, physics ceiling, PPO vs Brax PPO.

    python benchmarks/run.py                 # full run, defaults by platform (CPU: 64 1024 8192)
    python benchmarks/run.py --quick         # a few minutes: one env count, fewer repeats
    python benchmarks/run.py --num-envs 1024 8192 32768 --sections env ceiling
    python benchmarks/run.py --render        # only redraw the PNGs and the README tables

Saves ``benchmarks/results/<hostkind>-<date>[-quick].json`` (with the machine description),
draws ``<same name>.png`` and regenerates the results part of ``benchmarks/README.md`` from every
result JSON there. See the README for what each figure is and what bounds it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

RESULTS = HERE / "results"
README = HERE / "README.md"


def build_parser() -> argparse.ArgumentParser:
    from suite.runner import SECTIONS

    p = argparse.ArgumentParser(
        prog="benchmarks/run.py",
        description=__doc__.split("\n\n")[0].strip(),
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--quick", action="store_true", help="fewer env counts and repeats")
    p.add_argument(
        "--render",
        action="store_true",
        help="only regenerate the README tables and PNGs from the result JSONs",
    )
    p.add_argument("--num-envs", type=int, nargs="+", help="env counts of the env sweep")
    p.add_argument("--agents", nargs="+", help="agents of the env sweep")
    p.add_argument("--scene", help="scene (default island-large)")
    p.add_argument("--num-layouts", type=int, help="scene-bank layouts (default: the scene's)")
    p.add_argument("--subsystem-envs", type=int, help="env count of the subsystem table")
    p.add_argument("--subsystem-agent", help="agent whose env the subsystems come from")
    p.add_argument("--train-envs", type=int, nargs="+", help="env counts of both PPO trainers")
    p.add_argument("--train-agents", nargs="+", help="agents our PPO trains")
    p.add_argument("--brax-agent", help="agent Brax's PPO trains (vector observations only)")
    p.add_argument("--rollout", type=int, help="T, env steps per env per update (default 64)")
    p.add_argument("--minibatch", type=int, help="samples per gradient step (default 1024)")
    p.add_argument("--repeats", type=int, help="timed calls per figure")
    p.add_argument("--train-repeats", type=int, help="timed updates per trainer")
    p.add_argument("--target-s", type=float, help="seconds one timed env/subsystem call lasts")
    p.add_argument("--sections", nargs="+", choices=SECTIONS, help="sections to run (default all)")
    p.add_argument(
        "--max-minutes",
        type=float,
        help="skip measurements that would start after this many minutes",
    )
    p.add_argument(
        "--env-override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="env config override for every agent (JSON value), repeatable",
    )
    p.add_argument("--seed", type=int, help="seed of resets, actions, poses and training")
    p.add_argument("--out", type=Path, help="result JSON (default results/<hostkind>-<date>.json)")
    p.add_argument("--no-render", action="store_true", help="do not touch the README and PNGs")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the result at --out (default: this machine's newest incomplete result of "
        "the same mode), measuring only what a time limit skipped",
    )
    return p


def plan_from_args(args: argparse.Namespace, backend: str):
    """The platform's default plan with the command line's replacements."""
    import dataclasses

    from suite.runner import SECTIONS, default_plan

    plan = default_plan(backend, args.quick)
    repl = {}
    for name in (
        "scene",
        "num_layouts",
        "subsystem_envs",
        "subsystem_agent",
        "brax_agent",
        "rollout",
        "minibatch",
        "repeats",
        "train_repeats",
        "target_s",
        "seed",
        "max_minutes",
    ):
        value = getattr(args, name)
        if value is not None:
            repl[name] = value
    for name in ("num_envs", "agents", "train_agents", "train_envs"):
        value = getattr(args, name)
        if value:
            repl[name] = tuple(value)
    if args.sections:
        repl["sections"] = tuple(s for s in SECTIONS if s in args.sections)
    overrides = []
    for item in args.env_override:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--env-override expects KEY=VALUE, got {item!r}")
        try:
            overrides.append((key, json.loads(value)))
        except json.JSONDecodeError:
            overrides.append((key, value))
    if overrides:
        repl["env_overrides"] = tuple(overrides)
    # A plan changed in what it measures is labelled "custom" (its file too); a time limit or a
    # seed leaves the platform's plan as it is.
    if set(repl) - {"max_minutes", "seed"}:
        repl["mode"] = "custom"
    return dataclasses.replace(plan, **repl)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from suite.report import render

    if args.render:
        done = render(RESULTS, README)
        print(f"rendered {len(done)} result(s) into {README}")
        return 0

    import jax
    from suite.machine import describe_machine, host_kind
    from suite.runner import Suite

    plan = plan_from_args(args, jax.default_backend())
    date = datetime.date.today().isoformat()
    suffix = "" if plan.mode == "full" else f"-{plan.mode}"
    host = host_kind(describe_machine())
    out = args.out
    if out is None and args.resume:
        out = _incomplete_result(host, suffix)
    if out is None:
        out = RESULTS / f"{host}-{date}{suffix}.json"
    print(
        f"octovox benchmark suite, {plan.mode} plan on {jax.default_backend()} "
        f"({jax.devices()[0].device_kind}): {plan}",
        flush=True,
    )
    suite = Suite(plan, out=out, log=lambda s: print(s, flush=True), resume=args.resume)
    result = suite.run()
    print(f"saved {out} ({result['total_s'] / 60:.1f} min)")
    if not args.no_render and out.parent.resolve() == RESULTS.resolve():
        render(RESULTS, README)
        print(f"rendered {README} and {out.with_suffix('.png').name}")
    missing = suite.missing()
    if missing:
        print(
            f"incomplete: {len(missing)} measurement(s) skipped by --max-minutes; run the same "
            "command with --resume to measure them"
        )
        return 3
    print("complete: every measurement of the plan is in the result")
    errors = [
        r
        for s in ("env", "ceiling", "subsystems", "ppo", "brax")
        for r in result[s]
        if "error" in r
    ]
    return 1 if errors else 0


def _incomplete_result(host: str, suffix: str) -> Path | None:
    """This machine's newest result of the mode that a time limit left incomplete, if any."""
    found = []
    for path in RESULTS.glob(f"{host}-*.json"):
        stem = path.stem[len(host) + 1 :]
        if stem.endswith(suffix) if suffix else stem.count("-") == 2:  # date[-mode]
            try:
                data = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            if not data.get("complete", False):
                found.append((data.get("machine", {}).get("date", ""), path))
    return max(found)[1] if found else None


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
