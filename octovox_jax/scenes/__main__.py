"""Command line: ``python -m octovox_jax.scenes {build-assets,list,show}``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SHOW_DIR = "runs/scenes"  # where ``show`` writes without --out (ignored by git, like runs/)


def main(argv: list[str] | None = None) -> int:
    """Run the scenes command line; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m octovox_jax.scenes", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build-assets", help="generate every mesh into scenes/meshes/")
    b.add_argument("--out", default=None, help="target folder (default scenes/meshes)")
    sub.add_parser("list", help="list the scenes")
    s = sub.add_parser("show", help="write a top-down PNG of one layout")
    s.add_argument("scene", help="scene name, or a path to a descriptor .json")
    s.add_argument("--layout", type=int, default=0)
    s.add_argument("--num-layouts", type=int, default=None, help="L (default: the scene's)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--out", default=None, help=f"PNG path (default {SHOW_DIR}/<scene>-layout<N>.png)"
    )
    args = parser.parse_args(argv)

    if args.cmd == "build-assets":
        from octovox_jax.scenes import assets

        for info in assets.build_assets(args.out):
            print(f"{info.name:14s} {info.cls:12s} {info.role:9s} {info.size}")
        return 0
    if args.cmd == "list":
        from octovox_jax.scenes.descriptor import list_scenes, load_scene

        for name in list_scenes():
            d = load_scene(name)
            sx, sy, sz = d.size
            print(
                f"{name:16s} {sx:g} x {sy:g} x {sz:g} m  pitch {d.pitch:g} m  "
                f"radius {d.sensor_radius:g} m  {d.mode:10s} objects {d.objects.count}  "
                f"obstacles {sum(g.count for g in d.obstacles)}"
            )
        return 0
    from octovox_jax.scenes.builder import build_bank
    from octovox_jax.scenes.descriptor import is_scene_file, register_scene_file
    from octovox_jax.scenes.plot import plot_layout

    try:
        if is_scene_file(args.scene):
            register_scene_file(args.scene)
        bank = build_bank(args.scene, num_layouts=args.num_layouts, seed=args.seed)
        out = args.out or Path(SHOW_DIR) / f"{bank.info.name}-layout{args.layout}.png"
        path = plot_layout(bank, args.layout, out)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
