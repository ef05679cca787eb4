"""The README's quick start is what a new user copies: its two commands must stay the ones the
project promises (the main job, ``python train.py --num-envs 2048`` on the default scene, and the
test command that ``.ci/run`` runs)."""

import re
import shlex
from pathlib import Path

from octovox_jax.app import args as cli

ROOT = Path(__file__).resolve().parents[1]


def quick_start_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return [block.strip() for block in re.findall(r"```bash\n(.*?)```", section, flags=re.S)]


def test_quick_start_has_the_two_commands():
    install_train, install_test = quick_start_commands()
    assert install_train == "pip install -e . && python train.py --num-envs 2048"
    assert install_test.startswith('pip install -e ".[test]" && python -m pytest')


def test_ci_runs_exactly_the_readme_test_command():
    _, install_test = quick_start_commands()
    lines = [
        line.strip()
        for line in (ROOT / ".ci/run").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert lines[-1] == install_test
    # Nothing but strict mode and the move to the repository root comes before it.
    assert lines[:-1] == ["set -euo pipefail", 'cd "$(dirname "$0")/.."']


def test_the_main_job_trains_the_default_agent_on_the_default_scene_for_the_thesis_budget():
    install_train, _ = quick_start_commands()
    argv = shlex.split(install_train.split("&&", 1)[1])
    assert argv[:2] == ["python", "train.py"]
    args = cli.parse_args(argv[2:])
    cli.validate_args(args, num_devices=1)
    assert (args.agent, args.scene, args.num_envs) == ("explorer-entropy-8", "island-large", 2048)
    assert args.total_steps == 30_000_000
