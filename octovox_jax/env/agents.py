"""The agent registry: every thesis run name resolves to an ``AgentConfig``.

A run name is ``[prefix.]base[-modifier...]``, e.g. ``explorer-entropy-8`` (the proposed method),
``pathak-16-constrained-nospeed`` or ``ev_bigscanner.explorer-16``. The base fixes what the agent
observes and is rewarded for; modifiers (``list_modifiers()``) switch single things on or off.
``parse_agent`` ignores case and modifier order and accepts the thesis tables' other spellings
(``ALIASES``); ``AgentConfig.name`` is the canonical spelling, so two spellings of one run give
equal configs. Every agent observes its own state (16 values) and has the collision penalty, the
time penalty and the forward bonus; reward constants belong to the env (``env.config``), not to the
name. Leaf size is 4 m unless the name says otherwise.

docs/agents.md explains each modifier, how the thesis' agent tables (thesis Tables A.2, A.3) were
read, which thesis table each experiment row comes from, and the tables of what each base agent
observes and is rewarded for (``agent_table()`` prints them; ``tests/env/test_agents.py`` checks the
page against the registry).
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

from octovox_jax.env.config import REWARD_TERMS

POLICIES = ("learned", "random", "scripted")
LEAF_SIZES = (4, 8, 16)
GRID_VARIANTS = ("panoramic", "smallcam")
SCANNER_VARIANTS = ("sphere", "bigscanner")
TRAINERS = ("ppo", "sac")

# Vector observation parts in the order the env concatenates them; "own" is always on.
OBS_PARTS = ("own", "octree", "linger", "pigeon", "oracle", "detector", "curiosity", "entropy")

# Reward terms, by env.config's names; "collision", "time" and "forward" apply to every agent with
# the corresponding switch (collision always).
REWARD_TERM_NAMES = REWARD_TERMS


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """What one agent observes, is rewarded for and is trained with. Static and hashable.

    Attributes:
        name: canonical run name, e.g. "explorer-entropy-8-constrained" (prefixes, base,
            modifiers in ``list_modifiers()`` order).
        base: registered base agent, one of ``list_agents()``.
        policy: "learned" (trained by ``trainer``), "random" (uniform actions in [-1, 1]^4) or
            "scripted" (a hand-written controller; no thesis run uses one).
        octree_obs: observe the 17 octree values (look radius, 8 octants x (density, intersect)).
        linger_obs: observe the linger counter t_n in [0, 2].
        pigeon_obs: observe unit vectors to north and to the sun above the scene centre (body
            frame).
        oracle_obs: observe walk and look angle to the nearest unscanned object (/180).
        detector_obs: observe the detector's detection count this decision.
        curiosity_obs: observe the rationalized class density e (eq. 3.9).
        entropy_obs: observe the lingering penalty strength S_LIN(e) (eq. 3.8).
        grid_obs: the observation has the grid-sensor image (False: own vector state only, "blind").
        voxel_vision: the grid's voxel channel shows unscanned voxels (False: the channel is zero).
        r_vox: reward newly scanned voxels (R_VOX).
        vox_strength: R_VOX strength in (0, 1] (the ``++025`` ... ``++100`` of the name).
        vox_normalized: R_VOX is n / (2 + n) for n voxels scanned this decision (strength unused).
        r_oct: reward octree leaves that become known (R_OCT).
        r_linger: linger penalty R_LIN = -t_n * S_LIN * r_l (eq. 3.7).
        r_curiosity: semantic curiosity reward lambda_SC * e (Chaplot et al.).
        r_min_speed: penalty for flying slower than the target speed ("speed" in Table A.3).
        speed_off_in_fov: the min-speed penalty is off while voxels are in view ("speed sensitivity
            to targets in FOV", Table A.2).
        r_shortest_path: walk/look alignment rewards and directional-speed penalty.
        r_detection: reward the detector's detection count.
        detection_normalized: the detection reward is c / (2 + c).
        icm: Pathak's intrinsic curiosity reward (ICM).
        r_forward: bonus for a forward input above the threshold.
        r_time: per-decision time penalty.
        leaf_size: octree leaf edge in metres (4, 8 or 16); sets R_OCT's and t_n's leaves.
        constrained: boundary-wall hits are penalized but do not end the episode.
        grid_variant: "panoramic" (60 x 27 rays, 360 degrees) or "smallcam" (forward 55 degrees).
        scanner_variant: "sphere" (6 m sphere 3 m ahead) or "bigscanner" (360-degree band).
        trainer: "ppo" or "sac".
        train_entropy: S_LIN(e) modulates R_LIN (eq. 3.8); ``-noTrainEntropy`` clears it (S_LIN is
            then 1 in R_LIN while ``entropy_obs`` stays on).
    """

    name: str
    base: str
    policy: str = "learned"
    # Observations (own state is always observed).
    octree_obs: bool = False
    linger_obs: bool = False
    pigeon_obs: bool = False
    oracle_obs: bool = False
    detector_obs: bool = False
    curiosity_obs: bool = False
    entropy_obs: bool = False
    grid_obs: bool = True
    voxel_vision: bool = False
    # Rewards.
    r_vox: bool = False
    vox_strength: float = 1.0
    vox_normalized: bool = False
    r_oct: bool = False
    r_linger: bool = True
    r_curiosity: bool = False
    r_min_speed: bool = True
    speed_off_in_fov: bool = False
    r_shortest_path: bool = False
    r_detection: bool = False
    detection_normalized: bool = False
    icm: bool = False
    r_forward: bool = True
    r_time: bool = True
    # Setup.
    leaf_size: int = 4
    constrained: bool = False
    grid_variant: str = "panoramic"
    scanner_variant: str = "sphere"
    trainer: str = "ppo"
    train_entropy: bool = False

    def __post_init__(self) -> None:
        checks = (
            ("policy", self.policy, POLICIES),
            ("leaf_size", self.leaf_size, LEAF_SIZES),
            ("grid_variant", self.grid_variant, GRID_VARIANTS),
            ("scanner_variant", self.scanner_variant, SCANNER_VARIANTS),
            ("trainer", self.trainer, TRAINERS),
        )
        for field, value, valid in checks:
            if value not in valid:
                raise ValueError(f"AgentConfig.{field}={value!r}; valid: {valid}")
        if not 0.0 < self.vox_strength <= 1.0:
            raise ValueError(f"AgentConfig.vox_strength={self.vox_strength} must be in (0, 1]")
        if (self.voxel_vision or self.grid_variant != "panoramic") and not self.grid_obs:
            raise ValueError(f"agent {self.name!r}: voxel vision and camera variants need the grid")

    @property
    def linger_entropy(self) -> bool:
        """R_LIN is scaled by S_LIN(e) = 1 / (1 + e^2) (eq. 3.8); otherwise S_LIN = 1."""
        return self.r_linger and self.train_entropy

    @property
    def learned(self) -> bool:
        """The agent has a trained policy (random and scripted agents have none)."""
        return self.policy == "learned"

    def obs_parts(self) -> tuple[str, ...]:
        """The vector observation's parts, in ``OBS_PARTS`` order (the grid is separate)."""
        on = {
            "own": True,
            "octree": self.octree_obs,
            "linger": self.linger_obs,
            "pigeon": self.pigeon_obs,
            "oracle": self.oracle_obs,
            "detector": self.detector_obs,
            "curiosity": self.curiosity_obs,
            "entropy": self.entropy_obs,
        }
        return tuple(p for p in OBS_PARTS if on[p])

    def reward_terms(self) -> tuple[str, ...]:
        """The active reward terms, in ``REWARD_TERM_NAMES`` order (names of env.config)."""
        on = {
            "voxel": self.r_vox,
            "octree": self.r_oct,
            "collision": True,
            "linger": self.r_linger,
            "curiosity": self.r_curiosity,
            "time": self.r_time,
            "forward": self.r_forward,
            "min_speed": self.r_min_speed,
            "shortest_path": self.r_shortest_path,
            "detection": self.r_detection,
            "icm": self.icm,
        }
        return tuple(t for t in REWARD_TERM_NAMES if on[t])


# ---------------------------------------------------------------------------------------------
# Base agents: field values that differ from AgentConfig's defaults (a learned agent with the grid,
# linger and min-speed penalties, forward bonus and time penalty, leaf 4).
# ---------------------------------------------------------------------------------------------

_VOXEL_AGENT = {"voxel_vision": True, "r_vox": True, "speed_off_in_fov": True}
_DETECTOR_AGENT = {
    "detector_obs": True,
    "r_vox": True,
    "r_detection": True,
    "detection_normalized": True,  # Unity A.6.3: NormalizeDetectionsReward: 1
    "speed_off_in_fov": True,
}
_ENTROPY = {"entropy_obs": True, "train_entropy": True}
_OCTREE_AWARE = {"octree_obs": True, "linger_obs": True}
# "voxel-entropy-nospeed-octree-pigeon-pathak" (A.6.7) on voxel-entropy++100 (A.2 "R_VOX str 1.0").
_EXPLORER = {
    **_VOXEL_AGENT,
    **_ENTROPY,
    "r_min_speed": False,
    **_OCTREE_AWARE,
    "r_oct": True,
    "pigeon_obs": True,
    "icm": True,
}

BASES: dict[str, dict[str, Any]] = {
    "random": {"policy": "random", "grid_obs": False},
    **{f"octree-{n}": {**_OCTREE_AWARE, "r_oct": True, "leaf_size": n} for n in LEAF_SIZES},
    "blind-octree-explorer": {"grid_obs": False, "r_oct": True},
    **{f"pathak-{n}": {"r_oct": True, "icm": True, "leaf_size": n} for n in LEAF_SIZES},
    "voxel": {**_VOXEL_AGENT, "vox_normalized": True},
    **{f"voxel++{s:03d}": {**_VOXEL_AGENT, "vox_strength": s / 100} for s in (25, 50, 75, 100)},
    "blind-agent-voxel": {"grid_obs": False, "r_vox": True},
    "shortest-path": {
        "oracle_obs": True,
        "r_vox": True,
        "r_shortest_path": True,
        "speed_off_in_fov": True,
    },
    "shortest-path+vision": {
        **_VOXEL_AGENT,
        "oracle_obs": True,
        "r_shortest_path": True,
    },
    "object-detector": _DETECTOR_AGENT,
    "object-detector-pure": {**_DETECTOR_AGENT, "r_min_speed": False},
    "object-detector-pure-vision": {**_DETECTOR_AGENT, "r_min_speed": False, "voxel_vision": True},
    "semantic-curiosity": {"curiosity_obs": True, "r_vox": True, "r_curiosity": True},
    "semantic-entropy": {**_ENTROPY, "r_vox": True},
    **{
        f"voxel-entropy++{s:03d}": {**_VOXEL_AGENT, **_ENTROPY, "vox_strength": s / 100}
        for s in (50, 100)
    },
    **{f"explorer-entropy-{n}": {**_EXPLORER, "leaf_size": n} for n in LEAF_SIZES},
    # Same agent as explorer-entropy-N (Tables 4.11/4.12 report explorer-entropy-8's numbers).
    **{f"explorer-{n}": {**_EXPLORER, "leaf_size": n} for n in LEAF_SIZES},
}


@dataclasses.dataclass(frozen=True)
class Modifier:
    """A name modifier: field overrides, applied if the agent meets ``requires`` (field, value)."""

    overrides: tuple[tuple[str, Any], ...]
    requires: tuple[tuple[str, Any], ...] = ()


# Canonical modifiers, in the order canonical names list them.
MODIFIERS: dict[str, Modifier] = {
    "-constrained": Modifier((("constrained", True),)),
    "-nospeed": Modifier((("r_min_speed", False),)),
    "-nolinger": Modifier((("r_linger", False), ("linger_obs", False))),
    "-pigeon": Modifier((("pigeon_obs", True),)),
    "-pathak": Modifier((("icm", True),)),
    "-oracle": Modifier((("oracle_obs", True),)),
    **{f"-{n}": Modifier((("leaf_size", n),)) for n in LEAF_SIZES},
    "-object-detector": Modifier((("detector_obs", True),)),
    "-semantic-curiosity": Modifier((("curiosity_obs", True),)),
    "-semantic-entropy": Modifier((("entropy_obs", True),)),
    "-normalized": Modifier((("vox_normalized", True),), (("r_vox", True), ("vox_strength", 1.0))),
    "-noTrainEntropy": Modifier((("train_entropy", False),), (("train_entropy", True),)),
    "-sac": Modifier((("trainer", "sac"),), (("policy", "learned"),)),
}

# Name prefixes (written "prefix." before the base), in canonical order.
PREFIXES: dict[str, Modifier] = {
    "ev_smallcam.": Modifier((("grid_variant", "smallcam"),), (("grid_obs", True),)),
    "ev_bigscanner.": Modifier((("scanner_variant", "bigscanner"),)),
}

# Spellings the thesis' tables use -> canonical spelling. A key starting with "-" replaces a
# modifier, a key ending with "." a prefix (its value may be modifiers), any other key the start of
# the base (matched when it is longer than every base that matches there).
ALIASES: dict[str, str] = {
    "random-agent": "random",  # Tables 4.2, 4.4
    "random-walk": "random",  # Tables A.2, A.3
    "blind-agent-explore": "blind-octree-explorer",  # Tables 4.8-4.10, A.8
    "blind-agent-explorer": "blind-octree-explorer",
    "voxel-agent": "voxel",  # "voxel-agent++100"
    "voxel-entropy": "voxel-entropy++100",  # A.6.7, Tables 4.9, 4.10
    "voxel+entropy": "voxel-entropy++100",  # Table A.8
    "-constr": "-constrained",  # Table 4.4
    "-oracle4": "-oracle-4",
    "-oracle8": "-oracle-8",  # Table 4.7
    "-oracle16": "-oracle-16",
    "ev_sac.": "-sac",
    "evsac.": "-sac",  # Table A.7 "evsac explorer - entropy - 8"
}

_LEAF_IN_NAME = re.compile(r"-(4|8|16)$")
_LEAF_MODIFIERS = tuple(f"-{n}" for n in LEAF_SIZES)


def list_agents() -> list[str]:
    """The registered base agent names, in registry order."""
    return list(BASES)


def list_modifiers() -> list[str]:
    """The canonical modifiers ("-nospeed", ...) followed by the name prefixes ("ev_smallcam.")."""
    return list(MODIFIERS) + list(PREFIXES)


def _error(name: str, problem: str) -> ValueError:
    return ValueError(
        f"agent {name!r}: {problem}; valid bases: {', '.join(BASES)}; "
        f"valid modifiers: {', '.join(list_modifiers())}"
    )


def _boundary(text: str, end: int, allowed: str) -> bool:
    return end == len(text) or text[end] in allowed


def _match_base(name: str, body: str) -> tuple[str, str]:
    """Split ``body`` into (base, rest of the name), resolving base aliases."""
    bases = [b for b in BASES if body.startswith(b) and _boundary(body, len(b), "-")]
    best = max(bases, key=len, default="")
    aliases = [
        a
        for a in ALIASES
        if not a.startswith("-")
        and not a.endswith(".")
        and body.startswith(a)
        and _boundary(body, len(a), "-+")
    ]
    alias = max(aliases, key=len, default="")
    if len(alias) > len(best):
        body = ALIASES[alias] + body[len(alias) :]
        bases = [b for b in BASES if body.startswith(b) and _boundary(body, len(b), "-")]
        best = max(bases, key=len, default="")
    if not best:
        raise _error(name, f"unknown base in {body!r}")
    return best, body[len(best) :]


def _split(name: str, rest: str, spellings: dict[str, tuple[str, ...]]) -> list[str]:
    """Split "-nospeed-oracle8" into canonical modifiers ["-nospeed", "-oracle", "-8"]."""
    out: list[str] = []
    pos = 0
    while pos < len(rest):
        hits = [
            s for s in spellings if rest.startswith(s, pos) and _boundary(rest, pos + len(s), "-")
        ]
        if not hits:
            raise _error(name, f"unknown modifier '-{rest[pos + 1 :].split('-')[0]}'")
        key = max(hits, key=len)
        out.extend(spellings[key])
        pos += len(key)
    return out


# Lower-case spelling -> canonical modifiers (aliases may stand for several, "-oracle8").
_CANONICAL_SPELLINGS = {m.lower(): (m,) for m in MODIFIERS}
_MODIFIER_SPELLINGS = {
    **_CANONICAL_SPELLINGS,
    **{
        a: tuple(_split(a, v.lower(), _CANONICAL_SPELLINGS))
        for a, v in ALIASES.items()
        if a.startswith("-") or (a.endswith(".") and v.startswith("-"))
    },
}


def _split_modifiers(name: str, rest: str) -> list[str]:
    return _split(name, rest, _MODIFIER_SPELLINGS)


def _apply(name: str, fields: dict[str, Any], label: str, mod: Modifier) -> None:
    for field, value in mod.requires:
        if fields[field] != value:
            raise _error(name, f"{label} needs {field}={value!r}")
    fields.update(mod.overrides)


def parse_agent(name: str) -> AgentConfig:
    """Resolve a thesis run name (any table spelling, modifiers in any order) to its config.

    Args:
        name: e.g. "explorer-entropy-8", "pathak-16-constr-nospeed", "ev_smallcam.explorer-8".

    Returns:
        The agent's static configuration; ``parse_agent(cfg.name) == cfg``.

    Raises:
        ValueError: for an unknown base, modifier or prefix, a repeated modifier, a second leaf
            size, or a modifier the base cannot take; the one-line message lists the valid bases and
            modifiers.
    """
    if not isinstance(name, str) or not name.strip():
        raise _error(str(name), "empty name")
    # Table spellings: "evsac explorer - entropy - 8" -> "evsac.explorer-entropy-8".
    text = re.sub(r"\s*-\s*", "-", name.strip().lower())
    text = re.sub(r"\s+", ".", text)
    *prefix_parts, body = text.split(".")
    prefixes: list[str] = []
    prefix_mods: list[str] = []
    canonical_prefixes = {p.lower(): p for p in PREFIXES}
    for part in prefix_parts:
        key = part + "."
        if key in _MODIFIER_SPELLINGS:  # a prefix spelling of a modifier: "evsac."
            prefix_mods.extend(_MODIFIER_SPELLINGS[key])
        elif key in canonical_prefixes:
            prefixes.append(canonical_prefixes[key])
        else:
            raise _error(name, f"unknown prefix {part + '.'!r}")
    base, rest = _match_base(name, body)
    mods = _split_modifiers(name, rest) + prefix_mods
    for seen in (prefixes, mods):
        dup = sorted({m for m in seen if seen.count(m) > 1})
        if dup:
            raise _error(name, f"repeated {', '.join(dup)}")
    leaves = [m for m in mods if m in _LEAF_MODIFIERS]
    if leaves and (len(leaves) > 1 or _LEAF_IN_NAME.search(base)):
        raise _error(name, f"leaf size given twice ({base} {' '.join(leaves)})")

    fields = {
        f.name: f.default for f in dataclasses.fields(AgentConfig) if f.name not in ("name", "base")
    }
    fields.update(BASES[base])
    prefixes = [p for p in PREFIXES if p in prefixes]
    mods = [m for m in MODIFIERS if m in mods]
    for p in prefixes:
        _apply(name, fields, p, PREFIXES[p])
    for m in mods:
        _apply(name, fields, m, MODIFIERS[m])
    canonical = "".join(prefixes) + base + "".join(mods)
    return AgentConfig(name=canonical, base=base, **fields)


def agent_table() -> str:
    """The two base-agent tables of this module's docstring, rendered from the registry."""
    mark = lambda on: "x" if on else "."
    obs_head = ("grid", "vox", "oct", "lin", "pig", "orc", "det", "cur", "ent")
    rew_head = ("vox", "oct", "lin", "slin", "spd", "fov", "sp", "det", "cur", "icm", "leaf")
    obs_rows = [f"{'base':<29}{'policy':<9}" + "".join(f"{h:<5}" for h in obs_head)]
    rew_rows = [f"{'base':<29}" + "".join(f"{h:<5}" for h in rew_head)]
    for base in BASES:
        c = parse_agent(base)
        obs = (
            c.grid_obs,
            c.voxel_vision,
            c.octree_obs,
            c.linger_obs,
            c.pigeon_obs,
            c.oracle_obs,
            c.detector_obs,
            c.curiosity_obs,
            c.entropy_obs,
        )
        obs_rows.append(f"{base:<29}{c.policy:<9}" + "".join(f"{mark(o):<5}" for o in obs))
        vox = ("norm" if c.vox_normalized else str(c.vox_strength)) if c.r_vox else "."
        det = ("norm" if c.detection_normalized else "x") if c.r_detection else "."
        rew = (
            vox,
            mark(c.r_oct),
            mark(c.r_linger),
            mark(c.linger_entropy),
            mark(c.r_min_speed),
            mark(c.speed_off_in_fov),
            mark(c.r_shortest_path),
            det,
            mark(c.r_curiosity),
            mark(c.icm),
            str(c.leaf_size),
        )
        rew_rows.append(f"{base:<29}" + "".join(f"{r:<5}" for r in rew))
    return (
        "\n".join(r.rstrip() for r in obs_rows) + "\n\n" + "\n".join(r.rstrip() for r in rew_rows)
    )
