"""Smoke tests of the benchmark suite's plumbing (``benchmarks/run.py``) at tiny sizes.

The real env's stepping program takes about a minute to compile on a 2-core CPU, so these tests
drive the suite's workloads with toy envs of the same contract (a batched one for the env and PPO
workloads, an unbatched one with a dict observation for Brax's PPO) and check the numbers against
hand-computed ones; the real env runs in ``python benchmarks/run.py --quick``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import run as run_cli  # noqa: E402
from suite import SCHEMA, machine, report, runner, timing, workloads  # noqa: E402

from octovox_jax.rl.testing import PointMassEnv  # noqa: E402


class CounterEnv(Env):
    """Batched toy env whose state counts the steps taken (for exact step counts)."""

    @property
    def observation_size(self):
        return {"state": (1,)}

    @property
    def action_size(self) -> int:
        return 4

    @property
    def backend(self) -> str:
        return "toy"

    def reset(self, rng):
        n = rng.shape[0]
        zeros = jnp.zeros((n,), jnp.float32)
        return State(
            pipeline_state=jnp.zeros((n,), jnp.int32),
            obs={"state": zeros[:, None]},
            reward=zeros,
            done=zeros,
            metrics={},
            info={},
        )

    def step(self, state, action):
        count = state.pipeline_state + 1
        return state.replace(pipeline_state=count, reward=jnp.sum(action, -1))


class DictPointEnv(Env):
    """Unbatched toy env with a dict observation {"state": f32[3]} (Brax wraps it itself)."""

    @property
    def observation_size(self):
        return {"state": (3,)}

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "toy"

    def reset(self, rng):
        pos = jax.random.uniform(rng, (2,), minval=-1.0, maxval=1.0)
        return State(
            pipeline_state=pos,
            obs=self._obs(pos, 0.0),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics={"dist": jnp.linalg.norm(pos)},
            info={},
        )

    def step(self, state, action):
        pos = jnp.clip(state.pipeline_state + 0.1 * action, -1.0, 1.0)
        dist = jnp.linalg.norm(pos)
        return state.replace(
            pipeline_state=pos, obs=self._obs(pos, dist), reward=-dist, metrics={"dist": dist}
        )

    @staticmethod
    def _obs(pos, dist):
        return {"state": jnp.concatenate([pos, jnp.asarray(dist, jnp.float32)[None]])}


def test_measurement_summary_hand_computed():
    m = timing.Measurement(
        units=100, wall_s=[1.0, 2.0, 4.0, 0.5, 1.0], cpu_s=[2.0, 2.0, 4.0, 1.0, 3.0], compile_s=3.25
    )
    s = m.summary()
    # Sorted walls 0.5 1 1 2 4: median 1, quartiles 1 and 2 (linear interpolation).
    assert s["wall_s_median"] == 1.0
    assert s["rate_median"] == 100.0
    assert s["rate_min"] == 25.0 and s["rate_max"] == 200.0
    assert s["rate_q25"] == 50.0 and s["rate_q75"] == 100.0
    assert s["spread_pct"] == 100.0
    assert s["cpu_s_median"] == 2.0 and s["rate_per_cpu_s"] == 50.0
    assert s["compile_s"] == 3.25 and s["calls"] == 5


def test_time_calls_and_calls_for():
    seen = []

    def call(c):
        seen.append(c)
        time.sleep(0.01)
        return c + 1

    carry, wall, cpu = timing.time_calls(call, 0, repeats=3, warmup=2)
    assert carry == 5 and seen == [0, 1, 2, 3, 4]
    assert len(wall) == len(cpu) == 3 and min(wall) >= 0.01
    assert max(cpu) < min(wall)  # sleeping costs no CPU time
    assert timing.calls_for(0.1, 1.0, 64) == 10
    assert timing.calls_for(0.3, 1.0, 64) == 4
    assert timing.calls_for(5.0, 1.0, 64) == 1
    assert timing.calls_for(1e-6, 1.0, 64) == 64
    assert timing.calls_for(0.0, 1.0, 8) == 8


def test_machine_description_and_memory():
    desc = machine.describe_machine()
    assert desc["versions"]["jax"] == jax.__version__
    assert desc["backend"] == jax.default_backend()
    assert desc["device_count"] == len(jax.devices()) and desc["cpu_count"] >= 1
    kind = machine.host_kind(desc)
    assert kind.startswith(desc["backend"]) and kind == kind.lower() and " " not in kind
    snap = timing.memory_snapshot()
    # The kernel updates the high-water mark lazily: allow it to trail the current RSS a little.
    assert snap["rss_peak_mib"] >= 0.95 * snap["rss_now_mib"] > 0
    assert timing.tree_mib({"a": jnp.zeros((2**18,), jnp.float32)}) == 1.0


def test_rollout_program_steps_exactly_and_compiles_once():
    env = CounterEnv()
    state = env.reset(jax.random.split(jax.random.PRNGKey(0), 5))
    compiled, _ = timing.compile_program(
        workloads._rollout_program(env), state, jax.random.PRNGKey(1), jnp.int32(1)
    )
    for steps in (1, 7, 3):  # the trip count is an argument of one compiled program
        before = np.asarray(state.pipeline_state)
        state, _ = compiled(state, jax.random.PRNGKey(steps), jnp.int32(steps))
        np.testing.assert_array_equal(np.asarray(state.pipeline_state), before + steps)
    # Actions are uniform in [-1, 1]^4: their sum lies in [-4, 4].
    assert np.all(np.abs(np.asarray(state.reward)) <= 4.0)


def test_env_steps_row_counts_the_work():
    budget = workloads.Budget(repeats=3, target_s=0.02, max_units=16)
    row = workloads.env_steps(CounterEnv(), 32, budget, chunk=8)
    assert row["num_envs"] == 32 and 1 <= row["steps_per_call"] <= 16
    assert row["units_per_call"] == 32 * row["steps_per_call"]
    assert row["calls"] == 3 and row["rate_min"] <= row["rate_median"] <= row["rate_max"]
    assert row["rate_median"] == pytest.approx(
        row["units_per_call"] / row["wall_s_median"], rel=1e-3
    )
    assert row["compile_s"] > 0 and "rss_peak_mib" in row["memory"]


def test_chunked_reset_equals_one_batched_reset():
    env = PointMassEnv()
    keys = jax.random.split(jax.random.PRNGKey(3), 12)
    reset = jax.jit(env.reset)
    one = reset(keys)
    sizes = []  # the batch size of every reset call

    def counted(k):
        sizes.append(k.shape[0])
        return reset(k)

    for chunk in (4, 6, 3):  # each divides 12: 3, 2 and 4 calls of `chunk` envs
        sizes.clear()
        parts = workloads.batched_reset(counted, keys, chunk)
        assert sizes == [chunk] * (12 // chunk)
        for a, b in zip(
            jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(parts), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for chunk in (12, 5, 16):  # the whole batch, no divisor, more than the batch: one call
        sizes.clear()
        workloads.batched_reset(counted, keys, chunk)
        assert sizes == [12]


@pytest.fixture(scope="module")
def training_rows():
    budget = workloads.Budget(repeats=2)
    ours = workloads.ppo_ours(PointMassEnv(), 8, False, budget, rollout=8, minibatch=32)
    brax = workloads.ppo_brax(
        DictPointEnv(),
        8,
        episode_length=20,
        budget=budget,
        rollout=8,
        minibatch=32,
        epochs=1,
        hidden=16,
        layers=2,
    )
    return ours, brax


def test_ppo_rows(training_rows):
    ours, brax = training_rows
    for row in (ours, brax):
        assert row["num_envs"] == 8 and row["units_per_call"] == 64  # T x B samples per update
        assert row["calls"] == 2 and row["rate_median"] > 0
    assert ours["settings"]["minibatch_size"] == 32 and ours["compile_s"] > 0
    assert brax["settings"] == {
        "rollout_length": 8,
        "minibatch_size": 32,
        "num_epochs": 1,
        "hidden_layers": [16, 16],
    }
    # Brax's own training/sps gives the epoch times; the two warm-up epochs carry the compile.
    assert len(brax["warmup_epochs_s"]) == 2
    assert brax["rate_median"] == pytest.approx(64 / brax["wall_s_median"], rel=1e-3)
    assert brax["device_put_replicated_shim"] == (not hasattr(jax, "device_put_replicated"))


def test_brax_rejects_image_observations():
    class GridEnv(DictPointEnv):
        @property
        def observation_size(self):
            return {"state": (3,), "grid": (4, 4, 1)}

    with pytest.raises(ValueError, match="grid"):
        workloads.ppo_brax(GridEnv(), 8, 20, workloads.Budget(repeats=1), rollout=8, minibatch=32)


def _fake_result(ours: dict, brax: dict) -> dict:
    def env_row(agent, n, rate):
        return {
            "agent": agent,
            "num_envs": n,
            "rate_median": rate,
            "rate_min": rate / 2,
            "rate_max": rate * 1.5,
            "compile_s": 1.0,
            "rate_per_cpu_s": rate,
            "spread_pct": 5.0,
            "state_mib": 1.0,
            "memory": {"rss_peak_mib": 10.0},
        }

    res = {
        "suite": SCHEMA,
        "mode": "quick",
        "host_kind": "cpu-test",
        "machine": {**machine.describe_machine(), "date": "2030-01-02T03:04:05+00:00"},
        "plan": {"scene": "toy", "num_layouts": 4, "repeats": 3, "train_repeats": 2},
        "unity_baseline": {"steps_per_s": runner.UNITY_STEPS_PER_S},
        "env": [
            env_row("a", 8, 1000.0),
            env_row("a", 16, 1500.0),
            env_row("b", 8, 400.0),
            {"agent": "b", "num_envs": 16, "error": "MemoryError: too big"},
        ],
        "ceiling": [env_row("", 8, 4000.0), env_row("", 16, 3000.0)],
        "subsystems": [
            {
                "agent": "a",
                "subsystem": "physics",
                "includes": "x",
                "num_envs": 8,
                "rate_median": 4000.0,
                "rate_min": 3000.0,
                "rate_max": 5000.0,
                "compile_s": 2.0,
            }
        ],
        # Two training env counts: our PPO at both, Brax's at the first only.
        "ppo": [
            {**ours, "agent": "a"},
            {**ours, "agent": "a", "num_envs": 16, "rate_median": 3 * ours["rate_median"]},
        ],
        "brax": [{**brax, "agent": "a"}],
    }
    for r in res["ceiling"]:
        r.pop("agent")
    res["derived"] = runner.derived(res)
    return res


def test_derived_ratios_and_render(training_rows, tmp_path):
    ours, brax = training_rows
    res = _fake_result(ours, brax)
    d = res["derived"]
    assert d["env_vs_ceiling"]["a"] == {"8": 0.25, "16": 0.5}
    assert d["env_vs_ceiling"]["b"] == {"8": 0.1}
    assert d["best"]["a"] == {"num_envs": 16, "rate_median": 1500.0}
    # Ours against Brax's only at the env count both trained at.
    assert list(d["ours_vs_brax"]["a"]) == ["8"]
    assert d["ours_vs_brax"]["a"]["8"] == pytest.approx(
        ours["rate_median"] / brax["rate_median"], abs=1e-3
    )
    assert d["vs_unity"]["ours:a@8"] == pytest.approx(ours["rate_median"] / 86.8, rel=1e-2)
    assert d["vs_unity"]["ours:a@16"] == pytest.approx(3 * ours["rate_median"] / 86.8, rel=1e-2)
    assert d["vs_unity"]["brax:a@8"] == pytest.approx(brax["rate_median"] / 86.8, rel=1e-2)

    results = tmp_path / "results"
    results.mkdir()
    (results / "cpu-test-2030-01-02-quick.json").write_text(json.dumps(res))
    (results / "bench_other.json").write_text(json.dumps({"results": []}))  # not a suite file
    readme = tmp_path / "README.md"
    readme.write_text(f"# Bench\n\nintro\n\n{report.BEGIN}\nold\n{report.END}\n\ntail\n")
    done = report.render(results, readme)
    assert [p.name for p in done] == ["cpu-test-2030-01-02-quick.json"]
    text = readme.read_text()
    assert text.startswith("# Bench\n\nintro") and text.rstrip().endswith("tail")
    assert "old" not in text and text.count(report.BEGIN) == 1
    assert "1,500 [750–2,250]" in text  # median [min–max] of agent a at 16 envs
    assert "failed: MemoryError" in text
    assert "25.0 %" in text and "50.0 %" in text  # share of the physics ceiling
    assert "Unity ML-Agents PPO" in text and "86.8" in text
    # The training table has a row per trainer and env count; the render redid the ratios.
    training = text[text.index("#### Training") :]
    assert training.count("| ours (") == 2 and training.count("| Brax PPO (") == 1
    png = results / "cpu-test-2030-01-02-quick.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_time_limit_skips_and_resume_measures_only_the_rest(tmp_path):
    out = tmp_path / "r.json"
    plan = runner.Plan(mode="quick", num_envs=(8, 16), max_minutes=5.0)
    first = runner.Suite(plan, out=out, log=lambda s: None)
    first._measure("env", {"agent": "a", "num_envs": 8}, lambda: {"rate_median": 1.0})
    first.clock.max_s = -1.0  # the time limit has passed
    calls = []
    first._measure("env", {"agent": "a", "num_envs": 16}, lambda: calls.append(1))
    assert calls == [] and first.missing() == [("env", {"agent": "a", "num_envs": 16})]
    first.save()

    again = runner.Suite(
        runner.Plan(mode="quick", num_envs=(8, 16)), out=out, log=lambda s: None, resume=True
    )
    assert [r["num_envs"] for r in again.result["env"]] == [8] and not again.missing()
    measured = []
    for n in (8, 16):
        again._measure(
            "env",
            {"agent": "a", "num_envs": n},
            lambda n=n: measured.append(n) or {"rate_median": 2.0},
        )
    assert measured == [16] and len(again.result["runs"]) == 2
    assert json.loads(out.read_text())["env"][1] == {
        "agent": "a",
        "num_envs": 16,
        "rate_median": 2.0,
        "section_s": 0.0,
    }
    with pytest.raises(ValueError, match="another plan"):
        runner.Suite(runner.Plan(mode="quick", num_envs=(8,)), out=out, resume=True)


def test_cli_plans():
    parser = run_cli.build_parser()
    quick = run_cli.plan_from_args(parser.parse_args(["--quick"]), "cpu")
    assert quick.mode == "quick" and quick.num_envs == (256,) and quick.repeats == 3
    full = run_cli.plan_from_args(parser.parse_args([]), "cpu")
    assert full.num_envs == (64, 1024, 8192) and full.agents == runner.AGENTS
    gpu = run_cli.plan_from_args(parser.parse_args([]), "gpu")
    assert max(gpu.num_envs) == 32768
    custom = run_cli.plan_from_args(
        parser.parse_args(
            [
                "--num-envs",
                "8",
                "16",
                "--sections",
                "brax",
                "env",
                "--env-override",
                "max_steps=50",
                "--scene",
                "island-small",
            ]
        ),
        "cpu",
    )
    assert custom.num_envs == (8, 16) and custom.sections == ("env", "brax")
    assert custom.mode == "custom" and full.mode == "full" and quick.mode == "quick"
    limited = run_cli.plan_from_args(parser.parse_args(["--quick", "--max-minutes", "5"]), "gpu")
    assert limited.mode == "quick" and limited.max_minutes == 5
    assert custom.env_overrides == (("max_steps", 50),) and custom.scene == "island-small"
    assert full.train_envs == (256,) and gpu.train_envs == (2048, 8192)
    trains = run_cli.plan_from_args(parser.parse_args(["--train-envs", "64", "512"]), "cpu")
    assert trains.train_envs == (64, 512)
    with pytest.raises(SystemExit):
        run_cli.plan_from_args(parser.parse_args(["--env-override", "oops"]), "cpu")


def test_update_split_phases_compose_to_one_fused_update():
    """``bench_train --split`` times the update's phases as programs of their own: run one after
    the other they must compute the update ``PPOTrainer.update`` computes (the grid toy env with
    the ICM, so every phase is there)."""
    import bench_train

    from octovox_jax.rl.icm import ICMConfig
    from octovox_jax.rl.networks import NetworkConfig
    from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer
    from octovox_jax.rl.testing import PointMassConfig

    env = PointMassEnv(PointMassConfig(grid=True))
    cfg = PPOConfig(
        num_envs=8,
        rollout_length=8,
        minibatch_size=32,
        num_epochs=2,
        total_steps=8 * 8 * 4,
        network=NetworkConfig(hidden_units=16, num_layers=1),
        use_icm=True,
        icm=ICMConfig(encoding_size=16),
    )
    trainer = PPOTrainer(env, cfg)
    hp = PPOHParams().as_arrays()
    runner = trainer.init_fn(jax.random.PRNGKey(3))
    fused, _ = jax.jit(trainer.update)(runner, hp)

    phases = bench_train.update_phases(trainer, hp, runner.rng)
    env_state, ro, _ = jax.jit(phases["rollout"])(runner.params, runner.env_state)
    data = jax.jit(phases["advantages"])(runner, ro)
    (params, _, icm_params, _), _ = jax.jit(phases["learn"])(runner, data)

    for got, want in ((params, fused.params), (icm_params, fused.icm_params)):
        for g, w in zip(
            jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True
        ):
            np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(env_state.obs["state"]), fused.env_state.obs["state"])
    # The ICM really trains in the learn phase (its parameters moved).
    moved = [
        not np.allclose(np.asarray(a), np.asarray(b))
        for a, b in zip(
            jax.tree_util.tree_leaves(icm_params),
            jax.tree_util.tree_leaves(runner.icm_params),
            strict=True,
        )
    ]
    assert any(moved)


def test_bench_train_maps_every_preset_setting_to_its_own_flag():
    """``bench_train.py --preset`` times what ``train.py --preset`` trains: each setting of each
    preset has a flag there (a preset that gains a setting must gain it in the bench too)."""
    import dataclasses

    import bench_train

    from octovox_jax.app.args import PRESETS, TrainArgs

    fields = {f.name for f in dataclasses.fields(TrainArgs)}
    for name, settings in PRESETS.items():
        assert set(settings) <= set(bench_train.PRESET_FLAGS), name
        assert set(settings) <= fields, name
