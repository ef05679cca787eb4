"""Where ``eval.py`` writes: earlier evaluations are kept (a new numbered folder), an explicit
``--out`` holding one needs ``--force``; its help names each default once."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_a_default_folder_that_holds_an_evaluation_gets_a_numbered_sibling(cli, tmp_path):
    base = tmp_path / "run" / "eval" / "env-goal"
    assert cli.free_folder(base) == base
    base.mkdir(parents=True)
    assert cli.free_folder(base) == base  # an empty folder holds no evaluation
    (base / "result.json").write_text("{}")
    assert cli.free_folder(base) == base.with_name("env-goal-2")
    (base.with_name("env-goal-2")).mkdir()
    (base.with_name("env-goal-2") / "result.json").write_text("{}")
    assert cli.free_folder(base) == base.with_name("env-goal-3")


def test_help_names_each_default_once_and_errors_are_one_line(cli, capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    text = capsys.readouterr().out
    assert text.count("(default: 16)") == 1 and "(default: None)" not in text
    assert "--force" in text
    with pytest.raises(SystemExit) as e:
        cli.build_parser().parse_args(["--episodes", "many"])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and err[0].startswith("error: "), err


def test_no_run_suggests_the_cpu_try_out(cli, tmp_path, capsys):
    assert cli.main(["--runs-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "python train.py --total-steps 524288" in err
