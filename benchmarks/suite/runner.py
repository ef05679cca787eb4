"""The suite's plan (what to measure, defaults by platform) and its run (sections in order).

Sections, in the order they run:
    env         env steps/s of each agent at each env count (the headline table and the plot);
    ceiling     MJX stepping the bare drone at the same env counts (the physics ceiling);
    subsystems  each part of one decision alone at one env count (where the time goes);
    ppo         our PPO's training steps/s (thesis settings) for each training agent at each
                training env count;
    brax        Brax's own PPO trainer training the same env at the same env counts.

A measurement that fails (out of memory at a large env count, say) is recorded with its error and
the run goes on; the result is saved after every section, so a run stopped by a time limit still
leaves its finished sections on disk. ``max_minutes`` skips what would start after that much time.
"""

from __future__ import annotations

import dataclasses
import json
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from suite import SCHEMA
from suite.machine import describe_machine, host_kind, load_average
from suite.timing import memory_snapshot
from suite.workloads import Budget, env_steps, physics, ppo_brax, ppo_ours, subsystems

SECTIONS = ("env", "ceiling", "subsystems", "ppo", "brax")
AGENTS = ("blind-agent-voxel", "voxel++100", "explorer-entropy-8")
# Thesis §6 (conclusion): PPO took 3.2 h per million timesteps on an i7-8700K with Unity ML-Agents.
UNITY_HOURS_PER_MILLION = 3.2
UNITY_STEPS_PER_S = 1e6 / (UNITY_HOURS_PER_MILLION * 3600.0)


@dataclasses.dataclass(frozen=True)
class Plan:
    """Everything a run measures (hashable; saved with the result).

    Attributes:
        mode: "full", "quick" or "custom" (a label for the result file).
        scene: scene of every workload.
        num_layouts: scene-bank layouts (None: the scene's default, 256).
        agents: agents of the env section.
        num_envs: env counts of the env and ceiling sections.
        subsystem_agent: the agent whose env the subsystems are taken from.
        subsystem_envs: env count of the subsystem section.
        train_agents: agents trained by our PPO.
        brax_agent: the agent Brax's PPO trains (observations must be "state" only).
        train_envs: env counts of both trainers (training steps/s against env count).
        rollout: T, env steps per env per update, both trainers.
        minibatch: samples per gradient step, both trainers.
        repeats: timed calls per env/ceiling/subsystem measurement.
        train_repeats: timed updates per trainer.
        target_s: seconds a timed env/subsystem call should last.
        sections: sections to run (``SECTIONS`` order is kept).
        seed: seed of resets, actions, poses and training.
        max_minutes: skip measurements that would start after this many minutes (None: no limit).
        env_overrides: env config overrides for every agent, as (key, value) pairs.
    """

    mode: str = "full"
    scene: str = "island-large"
    num_layouts: int | None = None
    agents: tuple[str, ...] = AGENTS
    num_envs: tuple[int, ...] = (64, 1024, 8192)
    subsystem_agent: str = "explorer-entropy-8"
    subsystem_envs: int = 1024
    train_agents: tuple[str, ...] = ("blind-agent-voxel", "explorer-entropy-8")
    brax_agent: str = "blind-agent-voxel"
    train_envs: tuple[int, ...] = (256,)
    rollout: int = 64
    minibatch: int = 1024
    repeats: int = 5
    train_repeats: int = 3
    target_s: float = 1.0
    sections: tuple[str, ...] = SECTIONS
    seed: int = 0
    max_minutes: float | None = None
    env_overrides: tuple[tuple[str, Any], ...] = ()


def default_plan(platform: str, quick: bool = False) -> Plan:
    """The defaults for a backend ("cpu", "gpu", "tpu", ...).

    CPU: 64, 1024 and 8192 envs (most of a full run is XLA compiling: one program per agent and
    env count); quick: 256 envs, 3 repeats, 64 training envs, only the blind agent trained.
    Accelerators: 2048, 8192 and 32768 envs, both trainers at 2048 envs (``train.py``'s
    default) and 8192; quick: 4096 envs, training at 1024.
    """
    if platform == "cpu":
        if quick:
            return Plan(
                mode="quick",
                num_envs=(256,),
                subsystem_envs=256,
                train_envs=(64,),
                train_agents=("blind-agent-voxel",),
                repeats=3,
                train_repeats=3,
                target_s=0.5,
            )
        return Plan(mode="full")
    if quick:
        return Plan(
            mode="quick",
            num_envs=(4096,),
            subsystem_envs=4096,
            train_envs=(1024,),
            train_agents=("blind-agent-voxel",),
            repeats=3,
            train_repeats=3,
            target_s=0.2,
        )
    return Plan(
        mode="full",
        num_envs=(2048, 8192, 32768),
        subsystem_envs=8192,
        train_envs=(2048, 8192),
        repeats=5,
        train_repeats=3,
        target_s=0.3,
    )


class _Clock:
    def __init__(self, max_minutes: float | None):
        self.t0 = time.perf_counter()
        self.max_s = None if max_minutes is None else 60.0 * max_minutes

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def over(self) -> bool:
        return self.max_s is not None and self.elapsed() > self.max_s


class Suite:
    """Runs a ``Plan``: builds each agent's env once (one shared scene bank) and measures.

    With ``resume``, an existing result at ``out`` of the same plan is continued: what it holds
    (measured or failed) is kept and not measured again; what a time limit skipped is measured.

    Args:
        plan: what to measure.
        out: JSON path, written after every section (None: not written).
        log: progress printer.
        resume: continue the result at ``out`` if there is one.

    Raises:
        ValueError: ``resume`` onto a result of another plan, machine or suite version.
    """

    def __init__(
        self,
        plan: Plan,
        out: Path | None = None,
        log: Callable[[str], None] = print,
        resume: bool = False,
    ):
        self.plan = plan
        self.out = out
        self.log = log
        self.clock = _Clock(plan.max_minutes)
        self._bank = None
        self._envs: dict[str, Any] = {}
        self._batched: dict[str, Any] = {}
        self._previous_s = 0.0
        machine = describe_machine()
        self.result: dict[str, Any] = {
            "suite": SCHEMA,
            "mode": plan.mode,
            "host_kind": host_kind(machine),
            "machine": machine,
            "plan": dataclasses.asdict(plan),
            "load_average_start": load_average(),
            "units": "env steps (decisions, 0.1 s simulated each) per second, summed over envs",
            "unity_baseline": {
                "steps_per_s": round(UNITY_STEPS_PER_S, 1),
                "source": "thesis conclusion: PPO 3.2 h per 1M steps, Unity ML-Agents, "
                "Intel i7-8700K (training, env and update together)",
            },
        }
        for name in SECTIONS:
            self.result[name] = []
        self.result["runs"] = [{"date": machine["date"], "load_average_start": load_average()}]
        if resume and out is not None and Path(out).exists():
            self._resume(json.loads(Path(out).read_text()))

    def _resume(self, old: dict) -> None:
        """Continue ``old``: keep its measured and failed rows, retry its skipped ones."""
        mine = {k: v for k, v in self.result["plan"].items() if k != "max_minutes"}
        theirs = {k: v for k, v in old.get("plan", {}).items() if k != "max_minutes"}
        if old.get("suite") != SCHEMA or json.loads(json.dumps(mine)) != theirs:
            raise ValueError(f"{self.out} holds another plan or suite version; use a new --out")
        if old.get("host_kind") != self.result["host_kind"]:
            raise ValueError(
                f"{self.out} was measured on {old.get('host_kind')}, this machine is "
                f"{self.result['host_kind']}; use a new --out"
            )
        runs = old.get("runs", []) + self.result["runs"]
        self.result.update({k: v for k, v in old.items() if k not in SECTIONS})
        self.result["runs"] = runs
        for name in SECTIONS:
            self.result[name] = [r for r in old.get(name, []) if "skipped" not in r]
        self._previous_s = float(old.get("total_s") or 0.0)
        kept = sum(len(self.result[name]) for name in SECTIONS)
        self.log(f"resuming {self.out}: {kept} rows kept; what was skipped is measured now")

    def _done(self, section: str, label: dict) -> bool:
        """Whether ``result[section]`` already has a (measured or failed) row with ``label``."""
        return any(
            "skipped" not in r and all(r.get(k) == v for k, v in label.items())
            for r in self.result[section]
        )

    def missing(self) -> list[tuple[str, dict]]:
        """(section, label) of every measurement a time limit skipped."""
        return [
            (name, {k: v for k, v in r.items() if k != "skipped"})
            for name in SECTIONS
            for r in self.result[name]
            if "skipped" in r
        ]

    # ------------------------------------------------------------------------------ envs
    def env(self, agent: str):
        """The unbatched env of ``agent`` on the plan's scene (built once, bank shared)."""
        if agent not in self._envs:
            from octovox_jax.env.env import OctovoxEnv, make_config
            from octovox_jax.scenes.builder import build_bank

            cfg = make_config(
                agent,
                self.plan.scene,
                num_layouts=self.plan.num_layouts,
                **dict(self.plan.env_overrides),
            )
            t0 = time.perf_counter()
            if self._bank is None:
                self._bank = build_bank(cfg.scene, num_layouts=cfg.num_layouts, seed=cfg.bank_seed)
            self._envs[agent] = OctovoxEnv(cfg, bank=self._bank)
            info = self._bank.info
            self.log(
                f"  built {agent} on {cfg.scene} ({info.num_layouts} layouts, grid "
                f"{info.grid_shape}) in {time.perf_counter() - t0:.1f} s"
            )
        return self._envs[agent]

    # ------------------------------------------------------------------------------ running
    def _measure(self, section: str, label: dict, fn: Callable[[], Any]) -> None:
        """Run one measurement into ``result[section]`` (a dict or a list of dicts)."""
        if self._done(section, label):
            self.log(f"  done earlier: {label}")
            return
        if self.clock.over():
            self.result[section].append({**label, "skipped": f"past {self.plan.max_minutes} min"})
            self.log(f"  skipped {label} (time limit)")
            return
        t0 = time.perf_counter()
        try:
            out = fn()
        except Exception as err:  # recorded, and the run goes on (e.g. out of memory)
            self.result[section].append(
                {
                    **label,
                    "error": f"{type(err).__name__}: {err}"[:2000],
                    "traceback": traceback.format_exc(limit=6)[-4000:],
                }
            )
            self.log(f"  FAILED {label}: {type(err).__name__}: {str(err)[:300]}")
            return
        rows = out if isinstance(out, list) else [out]
        for row in rows:
            row = {**label, **row, "section_s": round(time.perf_counter() - t0, 1)}
            self.result[section].append(row)
            self.log("  " + _line(row))
        self.save()  # after every measurement: a run killed by a time limit keeps what it did

    def run(self) -> dict:
        """Every section of the plan; returns (and saves) the result."""
        p = self.plan
        for section in SECTIONS:
            if section not in p.sections:
                continue
            self.log(f"[{self.clock.elapsed() / 60:5.1f} min] {section}")
            getattr(self, f"_section_{section}")()
            self.save()
        self.result["derived"] = derived(self.result)
        self.result["load_average_end"] = load_average()
        self.result["runs"][-1].update(
            load_average_end=self.result["load_average_end"], seconds=round(self.clock.elapsed(), 1)
        )
        self.result["total_s"] = round(self._previous_s + self.clock.elapsed(), 1)
        self.result["complete"] = not self.missing()
        self.result["memory_end"] = memory_snapshot()
        self.save()
        return self.result

    def save(self) -> None:
        if self.out is None:
            return
        self.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.result, indent=1, default=_json_default))
        tmp.replace(self.out)

    # ------------------------------------------------------------------------------ sections
    def _budget(self) -> Budget:
        return Budget(repeats=self.plan.repeats, target_s=self.plan.target_s)

    def _section_env(self) -> None:
        from octovox_jax.env.wrappers import wrap_for_training

        p = self.plan
        chunk = min(p.num_envs)

        def batched(agent: str):
            if agent not in self._batched:  # built on first use: a resumed run may need none
                env = wrap_for_training(self.env(agent))
                self._batched[agent] = (env, jax.jit(env.reset))
            return self._batched[agent]

        # Env counts outside, agents inside: a run cut short by a time limit has every agent at
        # the smaller counts rather than one agent at all of them.
        for n in p.num_envs:
            for agent in p.agents:
                self._measure(
                    "env",
                    {"agent": agent, "num_envs": n},
                    lambda a=agent, n=n: env_steps(
                        batched(a)[0], n, self._budget(), batched(a)[1], chunk, p.seed
                    ),
                )

    def _section_ceiling(self) -> None:
        p = self.plan
        agent = p.agents[0] if p.agents else p.subsystem_agent  # every agent has the same drone
        for n in p.num_envs:
            self._measure(
                "ceiling",
                {"num_envs": n},
                lambda n=n: physics(self.env(agent).drone, None, n, self._budget()),
            )

    def _section_subsystems(self) -> None:
        from octovox_jax.env.wrappers import wrap_for_training

        p = self.plan
        self._measure(
            "subsystems",
            {"agent": p.subsystem_agent},
            lambda: subsystems(
                self.env(p.subsystem_agent), p.subsystem_envs, self._budget(), p.seed
            ),
        )
        # The whole decision at the same env count, for the shares (measured already if the env
        # sweep has that count).
        self._measure(
            "env",
            {"agent": p.subsystem_agent, "num_envs": p.subsystem_envs},
            lambda: env_steps(
                wrap_for_training(self.env(p.subsystem_agent)),
                p.subsystem_envs,
                self._budget(),
                seed=p.seed,
            ),
        )

    def _section_ppo(self) -> None:
        from octovox_jax.env.wrappers import wrap_for_training

        p = self.plan
        budget = Budget(repeats=p.train_repeats)
        for agent in p.train_agents:
            for n in p.train_envs:
                self._measure(
                    "ppo",
                    {"agent": agent, "num_envs": n},
                    lambda a=agent, n=n: ppo_ours(
                        wrap_for_training(self.env(a)),
                        n,
                        bool(self.env(a).config.agent.icm),
                        budget,
                        p.rollout,
                        p.minibatch,
                        p.seed,
                    ),
                )

    def _section_brax(self) -> None:
        p = self.plan
        budget = Budget(repeats=p.train_repeats)

        def run(n):
            base = self.env(p.brax_agent)
            return ppo_brax(
                base,
                n,
                base.config.episode.max_steps,
                budget,
                p.rollout,
                p.minibatch,
                seed=p.seed,
            )

        for n in p.train_envs:
            self._measure("brax", {"agent": p.brax_agent, "num_envs": n}, lambda n=n: run(n))


def derived(result: dict) -> dict:
    """The ratios the report leads with (computed from the rows, so ``--render`` can redo it).

    * ``env_vs_ceiling``: env steps/s / bare-MJX decisions/s, per agent and env count;
    * ``ours_vs_brax``: our PPO's training steps/s / Brax PPO's, per agent and env count;
    * ``vs_unity``: training steps/s / the thesis' Unity figure (86.8 steps/s), keyed
      ``"ours:<agent>@<envs>"`` and ``"brax:<agent>@<envs>"``;
    * ``best``: each agent's best env steps/s over the env counts.
    """
    ok = lambda rows: [r for r in rows if r.get("rate_median")]  # noqa: E731
    ceiling = {r["num_envs"]: r["rate_median"] for r in ok(result.get("ceiling", []))}
    out: dict[str, Any] = {"env_vs_ceiling": {}, "best": {}, "ours_vs_brax": {}, "vs_unity": {}}
    for r in ok(result.get("env", [])):
        if r["num_envs"] in ceiling:
            out["env_vs_ceiling"].setdefault(r["agent"], {})[str(r["num_envs"])] = round(
                r["rate_median"] / ceiling[r["num_envs"]], 4
            )
        best = out["best"].get(r["agent"])
        if best is None or r["rate_median"] > best["rate_median"]:
            out["best"][r["agent"]] = {"num_envs": r["num_envs"], "rate_median": r["rate_median"]}
    unity = result.get("unity_baseline", {}).get("steps_per_s", UNITY_STEPS_PER_S)
    brax = {(r["agent"], r["num_envs"]): r for r in ok(result.get("brax", []))}
    for r in ok(result.get("ppo", [])):
        n = r["num_envs"]
        out["vs_unity"][f"ours:{r['agent']}@{n}"] = round(r["rate_median"] / unity, 1)
        b = brax.get((r["agent"], n))
        if b is not None:
            out["ours_vs_brax"].setdefault(r["agent"], {})[str(n)] = round(
                r["rate_median"] / b["rate_median"], 3
            )
    for (agent, n), r in brax.items():
        out["vs_unity"][f"brax:{agent}@{n}"] = round(r["rate_median"] / unity, 1)
    return out


def _line(row: dict) -> str:
    """One progress line for a measured row."""
    name = row.get("subsystem") or row.get("trainer") or row.get("agent") or row.get("case", "")
    if "rate_median" not in row:
        return f"{name}: {row}"
    f = lambda k: "?" if row.get(k) is None else f"{row[k]:,.0f}"  # noqa: E731
    compile_s = row.get("compile_s")
    return (
        f"{name:<24} envs {row.get('num_envs', '?'):>6}  {f('rate_median'):>12} /s "
        f"[{f('rate_min')} .. {f('rate_max')}]  compile "
        f"{'?' if compile_s is None else f'{compile_s:.1f}'} s  cpu-rate {f('rate_per_cpu_s')} /s"
    )


def _json_default(x):
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, tuple):
        return list(x)
    return str(x)
