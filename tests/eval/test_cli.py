"""``eval.py``'s one-line errors (the happy paths run in test_rollout through the same code)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    return err[0]


def test_no_run_says_how_to_train_or_use_a_baseline(cli, tmp_path, capsys):
    assert cli.main(["--darpa", "obj-goal", "--runs-dir", str(tmp_path / "runs")]) == 2
    msg = one_line_error(capsys)
    assert "python train.py" in msg and "--agent random" in msg


def test_missing_checkpoint(cli, tmp_path, capsys):
    assert cli.main(["--darpa", "env-goal", "--checkpoint", str(tmp_path / "nope")]) == 2
    assert "no such run directory" in one_line_error(capsys)
    (tmp_path / "empty").mkdir()
    assert cli.main(["--darpa", "env-goal", "--checkpoint", str(tmp_path / "empty")]) == 2
    assert "no checkpoint" in one_line_error(capsys)


def test_bad_override_and_unknown_setup_agent(cli, capsys):
    assert cli.main(["--agent", "random", "--env-override", "max_steps"]) == 2
    assert "KEY=VALUE" in one_line_error(capsys)
    assert cli.main(["--agent", "scripted", "--setup-agent", "no-such-agent"]) == 2
    assert "no-such-agent" in one_line_error(capsys)


def test_override_parsing(cli):
    assert cli.parse_override("object_scanned_threshold=0.5") == ("object_scanned_threshold", 0.5)
    assert cli.parse_override("reward_profile=unity") == ("reward_profile", "unity")
    assert cli.parse_override("compute_fan=False") == ("compute_fan", False)
    assert cli.parse_override("respawn=false") == ("respawn", False)
    assert cli.parse_override("respawn= TRUE") == ("respawn", True)
    assert cli.parse_override("respawn=3") == ("respawn", 3)
    assert cli.parse_override("respawn=null") == ("respawn", None)
    assert cli.parse_override("respawn=None") == ("respawn", None)


def test_train_and_eval_parse_overrides_alike():
    """``train.py`` and ``eval.py`` read an ``--env-override`` value the same way."""
    from octovox_jax.app import args

    items = ["respawn=false", "compute_fan=False", "object_scanned_threshold=0.9", "x=[1, 2]"]
    got = args.env_overrides(args.TrainArgs(env_override=items))
    assert got["respawn"] is False and got["compute_fan"] is False
    assert got["object_scanned_threshold"] == 0.9 and got["x"] == [1, 2]
    assert all(got[k] == args.eval_override(i)[1] for i in items for k in [i.split("=")[0]])


def test_progress_line():
    import io

    from octovox_jax.eval.rollout import ProgressPrinter

    buf = io.StringIO()
    show = ProgressPrinter("random obj-goal", stream=buf)
    base = {"max_steps": 8000, "episodes_done": 0, "episodes": 16, "elapsed": 30.0}
    show({**base, "decisions": 500, "rate": None})
    show({**base, "decisions": 1000, "episodes_done": 3, "elapsed": 40.0, "rate": 800.0})
    first, second = buf.getvalue().splitlines()
    assert "decisions 500/8000 (6%)" in first and "first chunk compiled" in first
    # 7000 decisions left x 16 episodes at 800 decisions/s: at most 140 s.
    assert "episodes done 3/16, 800 decisions/s" in second and "<= 140 s left" in second


def test_the_command_lines_arguments_import_no_jax():
    # eval.py --help and its argument errors answer at once: jax loads only once there is work.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import octovox_jax.app.evaluate\n"
        "from octovox_jax.app import args\n"
        "args.build_eval_parser().format_help()\n"
        "sys.exit('jax' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0
