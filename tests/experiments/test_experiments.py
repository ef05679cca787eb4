"""The experiment runner, its statistics and the report."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest
from scipy import stats as sp_stats

from octovox_jax.experiments import report, rows, runner, stats
from octovox_jax.experiments.__main__ import main

REPO = Path(__file__).resolve().parents[2]


def test_mean_ci_matches_scipy_t_interval():
    x = [1.9, 2.4, 1.2, 2.0]
    got = stats.mean_ci(x)
    lo, hi = sp_stats.t.interval(0.95, len(x) - 1, loc=np.mean(x), scale=sp_stats.sem(x))
    assert got["n"] == 4 and got["mean"] == pytest.approx(np.mean(x))
    assert (got["lo"], got["hi"]) == pytest.approx((lo, hi))
    one = stats.mean_ci([3.0])
    assert one["mean"] == 3.0 and one["lo"] is None and one["n"] == 1
    assert stats.mean_ci([])["mean"] is None


def test_diff_ci_matches_scipy_welch():
    a, b = [2.1, 1.8, 2.6, 2.2], [0.3, 0.4, 0.2]
    got = stats.diff_ci(a, b)
    ci = sp_stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert got["diff"] == pytest.approx(np.mean(a) - np.mean(b))
    assert (got["lo"], got["hi"]) == pytest.approx((ci.low, ci.high))
    assert stats.verdict(got) == "held"
    assert stats.verdict(stats.diff_ci(b, a)) == "not held"
    assert stats.verdict(stats.diff_ci([1.0, 2.0], [1.5, 1.4])) == "undecided"
    assert stats.verdict(stats.diff_ci([1.0], [0.5])) == "undecided (one seed)"


def test_rows_resolve_to_agents():
    import octovox_jax as ov
    from octovox_jax.env.agents import parse_agent

    for r in rows.ROWS.values():
        parse_agent(r.agent)
        assert r.scene in ov.list_scenes()
        assert r.ablation_of is None or r.ablation_of in rows.ROWS
    with pytest.raises(ValueError, match="valid: explorer-entropy-8"):
        rows.get_row("no-such-row")


def test_unknown_row_is_one_line(capsys):
    assert main(["run", "no-such-row"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown experiment row" in err[0]


@pytest.mark.parametrize(
    "folder, committed",
    [("results", "REPORT.md"), ("results-unity", "results-unity/REPORT.md")],
)
def test_committed_report_is_regenerated_exactly(folder, committed):
    """The matrix's report, and the Unity-profile matrix's beside it, are what ``report`` makes
    of the committed result files."""
    results = REPO / "experiments" / folder
    files = sorted(results.glob("*.json"))
    assert files, f"experiments/{folder} holds no result file"
    assert (REPO / "experiments" / committed).read_text() == report.render(results)


def test_random_row_end_to_end(tmp_path, capsys):
    """A baseline row runs, writes its result, is skipped the second time and reaches the
    report; the result's per-seed means agree with its per-episode numbers."""
    res = tmp_path / "results"
    argv = [
        "run",
        "random",
        "--scene",
        "island-small",
        "--episodes",
        "3",
        "--results",
        str(res),
        "--runs",
        str(tmp_path / "runs"),
    ]
    # A short episode keeps this test cheap: the row evaluates at 1000 decisions by default.
    row = rows.ROWS["random"]
    small = {"eval_steps": (40,), "env_overrides": (("num_layouts", 4),)}
    rows.ROWS["random"] = type(row)(**{**row.__dict__, **small})
    try:
        assert main(argv) == 0
        r = json.loads((res / "random.json").read_text())
        assert r["row"] == "random" and r["eval"]["40"]["episodes"] == 3
        # A baseline's seeds are independent groups of episodes, each summarized apart.
        per_ep = np.asarray(r["eval"]["40"]["per_episode"]["leaves_visited"])
        assert r["seeds"] == row.seeds == 3 and per_ep.shape == (3, 3)
        for s, seed in enumerate(r["eval"]["40"]["per_seed"]):
            assert seed["leaves_visited"] == pytest.approx(per_ep[s].mean())
            assert seed["length"] <= 40
        assert len({tuple(x) for x in per_ep}) > 1  # not one group of episodes three times
        capsys.readouterr()
        assert main(argv) == 0
        assert "done (result file exists)" in capsys.readouterr().out
        text = report.render(res)
        assert "`random`" in text and "## Thesis Table 4.4" in text
    finally:
        rows.ROWS["random"] = row
    assert runner.estimate_seconds(rows.ROWS["explorer-entropy-8"], res) != 0


@pytest.mark.slow
def test_trained_row_end_to_end(tmp_path, capsys):
    """A trained row on the CPU at a toy budget: two seeds train in one program (train.py),
    are evaluated in depth and in the DARPA obj-goal test, the result reaches the report, its
    claims table and plot, and the row is skipped the next time; `evaluate` adds a longer
    episode and a DARPA test from the exported policies."""
    res, runs = tmp_path / "results", tmp_path / "runs"
    base = rows.ROWS["explorer-entropy-8"]
    toy = dataclasses.replace(
        base,
        name="toy-ee8",
        scene="island-small",
        seeds=2,
        num_envs=8,
        total_steps=8 * 8 * 2,
        train_args=(
            "--rollout-length",
            "8",
            "--minibatch-size",
            "32",
            "--hidden-units",
            "16",
            "--num-layers",
            "1",
        ),
        env_overrides=(("num_layouts", 4),),
        eval_steps=(20,),
        episodes=2,
        darpa=("obj-goal",),
        darpa_episodes=2,
        darpa_steps=20,
    )
    rows.ROWS["toy-ee8"] = toy
    try:
        argv = ["run", "toy-ee8", "--results", str(res), "--runs", str(runs)]
        assert main([*argv, "--export-policies", str(tmp_path / "policies")]) == 0
        r = json.loads((res / "toy-ee8.json").read_text())
        # The exported policies load as runs, with the trained actor's very parameters.
        from octovox_jax.eval import policy as policy_lib

        for s in range(2):
            full = policy_lib.load_run(runs / "toy-ee8" / f"seed-{s}")
            cut = policy_lib.load_run(tmp_path / "policies" / "toy-ee8" / f"seed-{s}")
            assert cut.agent == full.agent and cut.step == full.step
            assert all(
                np.array_equal(a, b)
                for a, b in zip(
                    jax.tree_util.tree_leaves(full.actor_params),
                    jax.tree_util.tree_leaves(cut.actor_params),
                    strict=True,
                )
            )
            big = (runs / "toy-ee8" / f"seed-{s}" / "checkpoints").rglob("state.npz")
            small = (tmp_path / "policies" / "toy-ee8" / f"seed-{s}").rglob("state.npz")
            assert next(small).stat().st_size < max(p.stat().st_size for p in big)
        assert [t["env_steps"] for t in r["train"]] == [128, 128]
        assert len(r["eval"]["20"]["per_seed"]) == 2
        assert r["eval"]["20"]["compile_cached"] in (True, False)
        d = r["darpa"]["obj-goal"]
        assert len(d["per_seed"]) == 2 and d["max_steps"] == 20 and d["episodes"] == 2
        # 20 decisions cannot reach a goal 30-50 m away: missing, never zero.
        assert d["summary"]["time_to_goal_1"]["mean"] is None
        assert d["summary"]["goals_reached"]["mean"] == 0.0
        assert r["darpa_thesis"]["obj-goal"]["avg_time_to_goal"] == 89
        capsys.readouterr()
        assert main(argv) == 0
        assert "done (result file exists)" in capsys.readouterr().out
        # A longer episode is added from the exported policies; the rest of the record stays.
        before = json.loads((res / "toy-ee8.json").read_text())
        pol = ["--results", str(res), "--runs", str(tmp_path / "policies")]
        assert main(["evaluate", "toy-ee8", "--eval-steps", "20", "30", *pol]) == 0
        after = json.loads((res / "toy-ee8.json").read_text())
        assert "already evaluated at 20 decisions" in capsys.readouterr().out
        assert after["eval"]["20"] == before["eval"]["20"] and after["train"] == before["train"]
        assert after["eval"]["30"]["max_steps"] == 30
        assert after["eval"]["30"]["checkpoint_steps"] == before["eval"]["20"]["checkpoint_steps"]
        assert len(after["eval"]["30"]["per_seed"]) == 2 and "30" in after["summary"]
        assert after["commands"][:-1] == before["commands"]
        assert "evaluate toy-ee8" in after["commands"][-1]
        # A DARPA test the row has is skipped; --force runs it again from the exported policies,
        # which gives the training run's very numbers (same actors, same episodes).
        assert main(["evaluate", "toy-ee8", "--darpa", "obj-goal", *pol]) == 0
        assert "already has DARPA obj-goal" in capsys.readouterr().out
        assert main(["evaluate", "toy-ee8", "--darpa", "obj-goal", "--force", *pol]) == 0
        after = json.loads((res / "toy-ee8.json").read_text())
        again, first = after["darpa"]["obj-goal"], before["darpa"]["obj-goal"]
        assert again["per_seed"] == first["per_seed"] and again["summary"] == first["summary"]
        assert "--darpa obj-goal" in after["commands"][-1]
        assert main(["evaluate", "toy-ee8", "--darpa", "fire", *pol]) == 2
        assert "unknown DARPA test 'fire'" in capsys.readouterr().err
        # Policies that are not the evaluated checkpoints are refused, and nothing is written.
        wrong = dict(after)
        wrong["eval"] = {k: {**v, "checkpoint_steps": [1, 1]} for k, v in after["eval"].items()}
        (res / "toy-ee8.json").write_text(json.dumps(wrong))
        kept = (res / "toy-ee8.json").read_bytes()
        assert main(["evaluate", "toy-ee8", "--eval-steps", "40", *pol]) == 2
        assert "not the same checkpoints" in capsys.readouterr().err
        assert (res / "toy-ee8.json").read_bytes() == kept
        (res / "toy-ee8.json").write_text(json.dumps(after))
        out = report.write_report(res, tmp_path / "REPORT.md")
        text = out.read_text()
        assert "`toy-ee8`" in text and "## Thesis Table 4.7" in text
        assert (tmp_path / "plots" / "table-4.5.png").stat().st_size > 1000
    finally:
        del rows.ROWS["toy-ee8"]


def test_rows_select_by_table_and_name():
    names = [r.name for r in rows.select(["4.11"])]
    # explorer-8 shows explorer-entropy-8's result, so selecting it brings that row.
    assert names == ["explorer-entropy-8", "ev_smallcam.explorer-8", "ev_bigscanner.explorer-8"]
    assert [r.name for r in rows.select(["random", "4.2"])][0] == "random"
    assert all(r.ablation_of for r in rows.select(["ablations"]))
    with pytest.raises(ValueError, match="tables: 4.1, 4.2"):
        rows.select(["4.99"])


def test_claims_verdicts_from_results():
    """A claim is held / not held / undecided from per-seed numbers (Welch interval)."""
    from octovox_jax.experiments import claims

    def res(name, objs):
        return {"row": name, "eval": {"1000": {"per_seed": [{"objects_scanned": o} for o in objs]}}}

    results = {
        "voxel++100-nospeed": res("voxel++100-nospeed", [1.5, 1.6, 1.4]),
        "voxel++100": res("voxel++100", [0.2, 0.3, 0.25]),
    }
    c7 = next(c for c in claims.CLAIMS if c.key == "C7")
    assert claims.compare(results, c7.comparisons[0])["verdict"] == "held"
    results["voxel++100"] = res("voxel++100", [2.5, 2.6, 2.4])
    assert claims.compare(results, c7.comparisons[0])["verdict"] == "not held"
    results["voxel++100"] = res("voxel++100", [0.5, 2.6, 1.4])
    assert claims.compare(results, c7.comparisons[0])["verdict"] == "undecided"
    assert claims.combine(["held", "not yet tested"]) == "not yet tested"
    assert claims.combine(["held", "undecided"]) == "undecided"
    assert claims.combine(["held", "not held"]) == "not held"
    results["voxel++100"] = {**res("voxel++100", [0.1, 0.1, 0.1]), "partial": True}
    assert claims.compare(results, c7.comparisons[0])["verdict"] == "not yet tested"


def test_estimate_counts_a_row_without_its_rate_as_one_seed_slices(tmp_path):
    """The committed explorer-entropy-8 slices measured one seed per program: a three-seed row has
    no rate of its own, and status counts it as three such slices."""
    import shutil

    for p in (REPO / "experiments" / "results").glob("explorer-entropy-8.seeds-*.json"):
        shutil.copy(p, tmp_path / p.name)
    row = rows.ROWS["voxel-entropy++100-nospeed"]
    assert row.seeds == 3
    assert np.isnan(runner.estimate_seconds(row, tmp_path))
    one = runner.estimate_seconds(row.seed_slice(0, 1), tmp_path)
    assert 60 < one < 3600
    assert runner.estimate_seconds(row, tmp_path, as_slices=True) == pytest.approx(3 * one)
    assert np.isnan(runner.estimate_seconds(row, tmp_path / "empty", as_slices=True))


def test_estimate_prefers_the_rows_own_agent(tmp_path):
    """A slice of a row whose first slice has run is estimated from that agent's rate on that
    scene, not from the slowest agent's; a row of an agent with no result there falls back to the
    slowest rate."""
    import shutil

    res = REPO / "experiments" / "results"
    for name in ("explorer-entropy-8.seeds-0-1.json", "blind-agent-voxel.seeds-0-1.json"):
        shutil.copy(res / name, tmp_path / name)
    rate = {
        n: json.loads((res / f"{n}.seeds-0-1.json").read_text())["summary"]["train_steps_per_s"][
            "mean"
        ]
        for n in ("explorer-entropy-8", "blind-agent-voxel")
    }
    assert rate["blind-agent-voxel"] > 2 * rate["explorer-entropy-8"]
    blind = runner.estimate_seconds(rows.ROWS["blind-agent-voxel"].seed_slice(1, 2), tmp_path)
    other = runner.estimate_seconds(rows.ROWS["octree-4"].seed_slice(1, 2), tmp_path)
    steps = rows.ROWS["blind-agent-voxel"].total_steps
    blind_over = json.loads((res / "blind-agent-voxel.seeds-0-1.json").read_text())
    over = blind_over["row_seconds"] - runner.row_train_seconds(blind_over)
    assert blind == pytest.approx(steps / rate["blind-agent-voxel"] + over)
    assert other > steps / rate["explorer-entropy-8"] > blind - over
    small = dataclasses.replace(rows.ROWS["blind-agent-voxel"], scene="island-small")
    assert runner.estimate_seconds(small.seed_slice(1, 2), tmp_path) == pytest.approx(other)


def test_status_shows_what_the_runs_folder_holds(tmp_path, capsys):
    """`status --runs` reports each training folder of a missing row: live, killed (its process is
    gone), on another host, and whether a checkpoint lets `run` resume it."""
    import os
    import platform
    import subprocess
    import sys

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    runs = tmp_path / "runs"

    def progress(d: Path, status: str, pid: int, host: str, ckpt: bool) -> None:
        d.mkdir(parents=True)
        rec = {"update": 7, "num_updates": 228, "status": status, "pid": pid, "host": host}
        (d / "progress.json").write_text(json.dumps(rec))
        if ckpt:
            (d / "checkpoints" / "ckpt-0000917504").mkdir(parents=True)

    me = platform.node()
    progress(runs / "voxel++100" / "seed-0", "running", os.getpid(), me, False)
    progress(runs / "voxel++100" / "seed-1", "running", os.getpid(), me, False)
    progress(runs / "voxel++025.seeds-0-1", "running", dead.pid, me, True)
    progress(runs / "voxel++025.seeds-1-2", "compiling", 1, "elsewhere", False)
    progress(runs / "octree-4.seeds-2-3", "stopped", dead.pid, me, True)
    assert runner.training_state(rows.ROWS["voxel++100"], runs) == [
        "voxel++100: running at update 7/228"
    ]
    assert runner.training_state(rows.ROWS["voxel++025"], runs) == [
        "voxel++025.seeds-0-1: killed at update 7/228, resumable from its checkpoint",
        "voxel++025.seeds-1-2: compiling on elsewhere at update 7/228",
    ]
    assert runner.training_state(rows.ROWS["voxel++100-nospeed"], runs) == []
    assert main(["status", "--results", str(tmp_path / "res"), "--runs", str(runs)]) == 0
    out = capsys.readouterr().out.splitlines()
    i = next(k for k, line in enumerate(out) if line.startswith("octree-4 "))
    assert (
        out[i + 1].split()
        == "octree-4.seeds-2-3: stopped at update 7/228, resumable from its checkpoint".split()
    )


def test_estimate_leaves_out_resumed_trainings(tmp_path):
    """A training resumed from a checkpoint times only its last invocation (ee8-ablate-sensor:
    the last 9 of 228 updates), and one that shared its device (`run --shared-device`) ran
    slower than the device runs one, so status does not estimate a row from their rates."""
    import shutil

    res = REPO / "experiments" / "results"
    shutil.copy(res / "explorer-entropy-8.seeds-0-1.json", tmp_path)
    row = rows.ROWS["ee8-unity-profile"].seed_slice(0, 1)
    alone = runner.estimate_seconds(row, tmp_path)
    resumed = json.loads((res / "ee8-ablate-sensor.json").read_text())
    assert resumed["train"][0]["resumed_from_update"] == 219
    (tmp_path / "ee8-ablate-sensor.json").write_text(json.dumps(resumed))
    assert runner.estimate_seconds(row, tmp_path) == pytest.approx(alone)
    resumed["train"][0]["resumed_from_update"] = None  # as if it had run in one invocation
    assert resumed["train"][0]["shared_device"]  # it also ran beside another training
    (tmp_path / "ee8-ablate-sensor.json").write_text(json.dumps(resumed))
    assert runner.estimate_seconds(row, tmp_path) == pytest.approx(alone)
    resumed["train"][0]["shared_device"] = False  # one invocation, the device its own
    (tmp_path / "ee8-ablate-sensor.json").write_text(json.dumps(resumed))
    assert runner.estimate_seconds(row, tmp_path) != pytest.approx(alone)
    config = tmp_path / "run"
    config.mkdir()
    (config / "config.json").write_text(json.dumps({"resumed_from_update": 219}))
    assert runner._resumed_from(config) == 219
    assert runner._resumed_from(tmp_path / "missing") is None


def test_ablation_table_shows_the_base_rows_seeds():
    """A one-seed ablation is shown beside each seed of its base row, and its difference is to
    the base's mean over seeds (computed here from the committed per-seed evaluations)."""
    res = REPO / "experiments" / "results"
    results = {
        n: json.loads((res / f"{n}.json").read_text())
        for n in ("explorer-entropy-8", "ee8-ablate-sensor")
    }
    base = [s["objects_scanned"] for s in results["explorer-entropy-8"]["eval"]["1000"]["per_seed"]]
    abl = results["ee8-ablate-sensor"]["eval"]["1000"]["per_seed"][0]["objects_scanned"]
    line = next(
        row for row in report.ablation_table(results).splitlines() if "`ee8-ablate-sensor`" in row
    )
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[3] == ", ".join(f"{v:.2f} (seed {s})" for s, v in enumerate(base))
    assert float(cells[4]) == pytest.approx(abl - float(np.mean(base)), abs=0.006)
    assert "explorer-entropy-8" not in report.ablation_table(
        {"ee8-ablate-sensor": results["ee8-ablate-sensor"]}
    )


def test_missing_evaluations_of_done_rows(capsys):
    """A row run with fewer evaluations than it defines (`--eval-steps 1000 --darpa none`) is
    done, and status and the report say which evaluations it lacks."""
    res = REPO / "experiments" / "results"
    ee8 = json.loads((res / "explorer-entropy-8.json").read_text())
    row = rows.ROWS["explorer-entropy-8"]
    assert row.eval_steps == (1000, 5000) and set(ee8["eval"]) == {"1000"}
    assert runner.missing_evaluations(row, ee8) == [
        f"DARPA {t}" if isinstance(t, str) else f"{t} decisions" for t in (5000, *row.darpa)
    ]
    blind = json.loads((res / "blind-agent-voxel.json").read_text())
    assert runner.missing_evaluations(rows.ROWS["blind-agent-voxel"], blind) == []
    random = json.loads((res / "random.json").read_text())
    assert (
        runner.missing_evaluations(
            dataclasses.replace(rows.ROWS["random"], darpa=("obj-goal",)), random
        )
        == []
    )
    assert main(["status", "--results", str(res)]) == 0
    line = next(
        x for x in capsys.readouterr().out.splitlines() if x.startswith("explorer-entropy-8 ")
    )
    assert "done; not evaluated yet: 5000 decisions, DARPA obj-goal, DARPA env-goal" in line
    text = (REPO / "experiments" / "REPORT.md").read_text()
    assert "- `explorer-entropy-8`: 5000 decisions, DARPA obj-goal, DARPA env-goal" in text


def test_a_row_printed_twice_carries_each_tables_numbers():
    """The thesis prints the random agent in Table 4.2 (89 % episode length, 0.14 objects) and in
    Table 4.4 (100 %, 0.01 leaves, no volume): each table shows its own line."""
    res = REPO / "experiments" / "results"
    results = {"random": json.loads((res / "random.json").read_text())}
    (t42,) = report.table_entries(results, "4.2")
    (t44,) = report.table_entries(results, "4.4")
    assert t42["thesis"]["episode_length_pct"] == 89 and t42["thesis"]["objects_scanned"] == 0.14
    assert t44["thesis"] == {
        "episode_length_pct": 100,
        "leaves_visited": 0.01,
        "leaves_visited_pct": 0,
        "visited_volume": 0,
    }


def test_committed_results_name_the_profile_their_trainings_used():
    """Each committed result's training setup is its row's (so its recorded train.py commands
    repeat it under today's defaults), and the reward profile it names is the one in the saved
    config of the training itself (experiments/runs/<name>/config.json, written by train.py)."""
    from octovox_jax.app.args import DEFAULT_REWARD_PROFILE

    res = REPO / "experiments" / "results"
    checked = 0
    for p in sorted(res.glob("*.json")):
        r = json.loads(p.read_text())
        row = rows.ROWS[r["row"]]
        assert r["train_args"] == list(row.train_args), p.name
        assert r["env_overrides"] == dict(row.env_overrides), p.name
        for c in r["commands"]:
            if c.startswith("python train.py"):
                assert "--reward-profile" in c.split(), (p.name, c)
        cfg = REPO / "experiments" / "runs" / p.stem / "config.json"
        if cfg.is_file():
            args = r["train_args"]
            named = (
                args[args.index("--reward-profile") + 1]
                if "--reward-profile" in args
                else DEFAULT_REWARD_PROFILE
            )
            assert json.loads(cfg.read_text())["env_config"]["reward_profile"] == named, p.name
            checked += 1
    assert checked >= 20  # every seed slice trained on the GPU so far has its run folder


def test_report_names_each_results_reward_profile():
    """The report says which reward profile its results trained with: from a training's
    ``--reward-profile`` or a baseline's env override; rows are named where a profile has few."""
    results = {
        "a": {"train_args": ["--reward-profile", "thesis", "--buffer-size", "10240"]},
        "b": {"train_args": ["--reward-profile", "thesis"]},
        "random": {"train_args": [], "env_overrides": {"reward_profile": "thesis"}},
        "c": {"train_args": ["--preset", "throughput", "--reward-profile", "unity"]},
        "d": {"train_args": []},
        "e": {"train_args": ["--reward-profile", "thesis"]},
    }
    line = report.profiles_line(results)
    assert line.endswith(": `thesis` (4 rows), `unity` (1 row: `c`), `not recorded` (1 row: `d`).")


def test_a_result_from_another_setup_is_named_and_kept(tmp_path, monkeypatch, capsys):
    """When a row's definition changes after it ran (here its reward profile), run and status
    say how its result differs and keep the file (only --force retrains it)."""
    import shutil

    res = REPO / "experiments" / "results"
    shutil.copy(res / "octree-4.json", tmp_path)
    row = rows.ROWS["octree-4"]
    assert runner.setup_differs(row, tmp_path) == []
    changed = dataclasses.replace(
        row, train_args=("--reward-profile", "unity"), env_overrides=(("respawn", False),)
    )
    assert runner.setup_differs(changed, tmp_path) == [
        "train_args: ['--reward-profile', 'thesis'] -> ['--reward-profile', 'unity']",
        "env_overrides: {} -> {'respawn': False}",
    ]
    before = (tmp_path / "octree-4.json").read_bytes()
    monkeypatch.setitem(rows.ROWS, "octree-4", changed)
    assert main(["run", "octree-4", "--results", str(tmp_path), "--runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "octree-4: done (result file exists); trained with another setup (train_args:" in out
    assert "run --force retrains it" in out
    assert main(["status", "--results", str(tmp_path), "--runs", str(tmp_path)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("octree-4 "))
    assert "trained with another setup" in line and "respawn" in line
    assert (tmp_path / "octree-4.json").read_bytes() == before


def test_run_under_another_reward_profile_keeps_its_own_results(tmp_path, monkeypatch, capsys):
    """``run --reward-profile`` scores (or trains) every row with that profile; into the default
    results folder it is refused (one line), since the matrix's rows there share one profile."""
    assert main(["run", "random", "--reward-profile", "unity"]) == 2
    assert "give its results their own folder with --results DIR" in capsys.readouterr().err
    res = tmp_path / "results"
    row = rows.ROWS["random"]
    small = dataclasses.replace(
        row,
        scene="island-small",
        episodes=2,
        eval_steps=(20,),
        env_overrides=(("num_layouts", 4),) + row.env_overrides,
    )
    monkeypatch.setitem(rows.ROWS, "random", small)
    argv = ["run", "random", "--results", str(res)]
    assert main([*argv, "--runs", str(tmp_path / "runs"), "--reward-profile", "unity"]) == 0
    r = json.loads((res / "random.json").read_text())
    assert r["env_overrides"] == {"num_layouts": 4, "reward_profile": "unity"}
    capsys.readouterr()
    # Its own profile: done; the matrix's rows (the thesis profile): done with another setup.
    main(["status", "--results", str(res), "--reward-profile", "unity"])
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("random "))
    assert "done" in line and "another setup" not in line
    main(["status", "--results", str(res)])
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("random "))
    assert "trained with another setup" in line and "'unity'" in line


def test_run_under_another_profile_copies_a_result_of_the_same_setup(tmp_path, capsys):
    """Under ``--reward-profile unity``, ``explorer-entropy-8`` trains exactly what the matrix's
    committed ``ee8-unity-profile`` trained: ``status`` says so and ``run`` copies that result,
    renamed, instead of training it again; a row with no such twin is not copied."""
    res = tmp_path / "results"
    unity_ee8 = rows.with_reward_profile(rows.ROWS["explorer-entropy-8"], "unity")
    assert runner.same_setup(unity_ee8, rows.ROWS["ee8-unity-profile"])
    assert not runner.same_setup(rows.ROWS["explorer-entropy-8"], rows.ROWS["ee8-unity-profile"])
    argv = ["--results", str(res), "--runs", str(tmp_path / "runs"), "--reward-profile", "unity"]
    assert main(["status", *argv]) == 0
    line = next(
        x for x in capsys.readouterr().out.splitlines() if x.startswith("explorer-entropy-8 ")
    )
    assert "ee8-unity-profile trained this setup" in line
    assert main(["run", "explorer-entropy-8", *argv]) == 0
    got = json.loads((res / "explorer-entropy-8.json").read_text())
    src = json.loads((runner.DEFAULT_RESULTS / "ee8-unity-profile.json").read_text())
    assert got["row"] == "explorer-entropy-8" and got["ablation_of"] is None
    assert got["adopted_from"] == "experiments/results/ee8-unity-profile.json"
    assert got["train_args"] == src["train_args"] == ["--reward-profile", "unity"]
    assert got["summary"] == src["summary"] and got["eval"] == src["eval"]
    assert got["thesis"] == rows.ROWS["explorer-entropy-8"].thesis_numbers
    assert not runner.setup_differs(unity_ee8, res)
    capsys.readouterr()
    assert main(["status", *argv]) == 0
    out = capsys.readouterr().out.splitlines()
    assert next(x for x in out if x.startswith("explorer-entropy-8 ")).split()[1].startswith("done")
    assert "trained this setup" not in next(x for x in out if x.startswith("octree-4 "))
    # The matrix's own profile into its own folder adopts nothing (rows there are its own).
    assert runner.equal_result(rows.ROWS["octree-4"], rows.ROWS) is None
    # Its report goes into the folder, and says which folder it was generated from.
    assert main(["report", "--results", str(res)]) == 0
    text = (res / "REPORT.md").read_text()
    assert f"report --results {res}` from `{res}/*.json` alone" in text
    assert "`unity` (1 row: `explorer-entropy-8`)" in text


def test_recorded_runner_command_names_another_reward_profile():
    """A result's recorded ``run`` command carries ``--reward-profile`` where the row ran under
    another profile than its registered one (``run --reward-profile``), so it repeats the run."""
    row = rows.ROWS["octree-4"]
    assert runner._slice_arg(row.seed_slice(0, 1)) == " --seed-slice 0:1"
    unity = rows.with_reward_profile(row, "unity")
    assert rows.reward_profile_of(row) == "thesis" and rows.reward_profile_of(unity) == "unity"
    assert runner._slice_arg(unity.seed_slice(1, 2)) == " --seed-slice 1:2 --reward-profile unity"
    assert runner._slice_arg(unity) == " --reward-profile unity"
    assert runner._slice_arg(rows.ROWS["ee8-unity-profile"]) == ""  # its own profile
