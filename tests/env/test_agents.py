"""The agent registry: every thesis run name resolves; switches follow Tables A.2/A.3."""

from __future__ import annotations

import dataclasses
import functools
import pathlib
import textwrap

import pytest

from octovox_jax.env import agents
from octovox_jax.env.agents import AgentConfig, list_agents, list_modifiers, parse_agent

NAMES_FILE = pathlib.Path(__file__).with_name("thesis_run_names.txt")

# The tables whose rows must all resolve.
THESIS_TABLES = [f"4.{i}" for i in range(1, 13)] + ["5.1"] + [f"A.{i}" for i in range(4, 9)]

# The thesis' base list, written out by hand.
THESIS_BASES = (
    ["random", "octree-4", "octree-8", "octree-16", "blind-octree-explorer"]
    + ["pathak-4", "pathak-8", "pathak-16", "voxel"]
    + ["voxel++025", "voxel++050", "voxel++075", "voxel++100", "blind-agent-voxel"]
    + ["shortest-path", "shortest-path+vision", "object-detector", "object-detector-pure"]
    + ["object-detector-pure-vision", "semantic-curiosity", "semantic-entropy"]
    + ["voxel-entropy++050", "voxel-entropy++100"]
    + ["explorer-entropy-4", "explorer-entropy-8", "explorer-entropy-16"]
    + ["explorer-4", "explorer-8", "explorer-16"]
)
THESIS_MODIFIERS = ["-nospeed", "-nolinger", "-constrained", "-pigeon", "-pathak", "-oracle", "-4"]
THESIS_MODIFIERS += ["-8", "-16", "-noTrainEntropy", "-sac", "ev_smallcam.", "ev_bigscanner."]


def _thesis_names() -> dict[str, list[str]]:
    """{table: [run names]} from the data file ("# Table X.Y ..." starts a block)."""
    tables: dict[str, list[str]] = {}
    current = None
    for line in NAMES_FILE.read_text().splitlines():
        if line.startswith("# Table "):
            current = line.split()[2]
            tables[current] = []
        elif line.strip() and not line.startswith("#"):
            assert current is not None, f"run name {line!r} before any table header"
            tables[current].append(line.strip())
    return tables


def _switches(cfg: AgentConfig) -> dict:
    """Every field but the names."""
    d = dataclasses.asdict(cfg)
    del d["name"], d["base"]
    return d


def test_names_file_covers_every_table():
    tables = _thesis_names()
    assert list(tables) == THESIS_TABLES
    # Row counts as printed in the thesis (Table 4.1 has 11 rows, A.5 has 28, ...).
    counts = [11, 8, 8, 9, 11, 15, 10, 14, 15, 15, 4, 6, 10, 14, 28, 16, 12, 15]
    assert [len(tables[t]) for t in THESIS_TABLES] == counts


@pytest.mark.parametrize("table", THESIS_TABLES)
def test_every_thesis_run_name_resolves(table):
    for name in _thesis_names()[table]:
        cfg = parse_agent(name)  # raises ValueError if the registry lacks the name
        assert cfg.base in list_agents()
        assert parse_agent(cfg.name) == cfg, name


def test_list_agents_is_spec_base_list():
    assert list_agents() == THESIS_BASES
    for base in list_agents():
        assert parse_agent(base).name == base


def test_list_modifiers_has_spec_modifiers():
    mods = list_modifiers()
    assert set(THESIS_MODIFIERS) <= set(mods)
    assert len(mods) == len(set(mods))


def test_proposed_method_explorer_entropy_8():
    c = parse_agent("explorer-entropy-8")
    # Thesis A.6.7 / §5.1.5: voxel-entropy-nospeed-octree-pigeon-pathak with leaf 8.
    assert (c.policy, c.leaf_size, c.trainer) == ("learned", 8, "ppo")
    assert c.grid_obs and c.voxel_vision and c.octree_obs and c.linger_obs and c.pigeon_obs
    assert c.entropy_obs and c.train_entropy and c.linger_entropy
    assert c.r_vox and c.vox_strength == 1.0 and not c.vox_normalized
    assert c.r_oct and c.r_linger and c.icm and not c.r_min_speed
    assert not (c.oracle_obs or c.detector_obs or c.curiosity_obs or c.r_curiosity)
    assert not (c.constrained or c.r_shortest_path or c.r_detection)
    assert (c.grid_variant, c.scanner_variant) == ("panoramic", "sphere")
    assert c.obs_parts() == ("own", "octree", "linger", "pigeon", "entropy")
    assert c.reward_terms() == (
        "voxel",
        "octree",
        "collision",
        "linger",
        "time",
        "forward",
        "icm",
    )


# Representative agents: (name, {field: expected}) from thesis Tables A.2/A.3 and docs/agents.md.
REPRESENTATIVE = [
    ("random-agent", dict(policy="random", grid_obs=False, r_vox=False, r_oct=False, icm=False)),
    (
        "octree-4",
        dict(
            octree_obs=True,
            linger_obs=True,
            r_oct=True,
            r_vox=False,
            grid_obs=True,
            voxel_vision=False,
            pigeon_obs=False,
            r_min_speed=True,
            leaf_size=4,
        ),
    ),
    (
        "octree-16-constrained-pigeon-pathak",
        dict(constrained=True, pigeon_obs=True, icm=True, leaf_size=16, r_oct=True),
    ),
    (
        "blind-octree-explorer-nospeed",
        dict(
            grid_obs=False,
            octree_obs=False,
            linger_obs=False,
            pigeon_obs=False,
            r_oct=True,
            r_min_speed=False,
        ),
    ),
    (
        "pathak-16-constr-nospeed-nolinger",
        dict(
            icm=True,
            r_oct=True,
            octree_obs=False,
            constrained=True,
            r_min_speed=False,
            r_linger=False,
            leaf_size=16,
            grid_obs=True,
        ),
    ),
    (
        "voxel",
        dict(
            voxel_vision=True,
            r_vox=True,
            vox_normalized=True,
            speed_off_in_fov=True,
            r_oct=False,
            octree_obs=False,
        ),
    ),
    (
        "voxel++025",
        dict(
            vox_strength=0.25,
            vox_normalized=False,
            voxel_vision=True,
            r_min_speed=True,
            r_linger=True,
        ),
    ),
    (
        "voxel++100-nospeed-nolinger-oracle-8",
        dict(
            vox_strength=1.0,
            r_min_speed=False,
            r_linger=False,
            oracle_obs=True,
            r_shortest_path=False,
            leaf_size=8,
        ),
    ),
    ("blind-agent-voxel", dict(grid_obs=False, voxel_vision=False, r_vox=True, r_min_speed=True)),
    (
        "shortest-path",
        dict(
            oracle_obs=True,
            r_shortest_path=True,
            voxel_vision=False,
            r_vox=True,
            speed_off_in_fov=True,
        ),
    ),
    (
        "shortest-path+vision-nospeed",
        dict(oracle_obs=True, r_shortest_path=True, voxel_vision=True, r_min_speed=False),
    ),
    (
        "object-detector",
        dict(
            detector_obs=True,
            r_detection=True,
            detection_normalized=True,
            r_min_speed=True,
            voxel_vision=False,
            r_vox=True,
        ),
    ),
    (
        "object-detector-pure-vision",
        dict(detector_obs=True, r_detection=True, r_min_speed=False, voxel_vision=True),
    ),
    (
        "semantic-curiosity",
        dict(
            curiosity_obs=True, r_curiosity=True, entropy_obs=False, voxel_vision=False, r_vox=True
        ),
    ),
    (
        "semantic-entropy",
        dict(
            entropy_obs=True,
            train_entropy=True,
            curiosity_obs=False,
            r_curiosity=False,
            r_vox=True,
            voxel_vision=False,
        ),
    ),
    (
        "voxel-entropy++050",
        dict(
            entropy_obs=True,
            train_entropy=True,
            voxel_vision=True,
            vox_strength=0.5,
            octree_obs=False,
        ),
    ),
    ("voxel-entropy-normalized", dict(entropy_obs=True, vox_normalized=True, voxel_vision=True)),
    (
        "explorer-entropy-4-nolinger-noTrainEntropy",
        dict(entropy_obs=True, train_entropy=False, r_linger=False, linger_obs=False, leaf_size=4),
    ),
    ("explorer-entropy-16-constrained", dict(constrained=True, leaf_size=16, train_entropy=True)),
    (
        "voxel++100-nospeed-semantic-entropy",
        dict(entropy_obs=True, train_entropy=False, r_curiosity=False),
    ),
    ("voxel++100-nospeed-semantic-curiosity", dict(curiosity_obs=True, r_curiosity=False)),
    ("voxel++100-nospeed-object-detector", dict(detector_obs=True, r_detection=False)),
    (
        "ev_smallcam.explorer-8",
        dict(grid_variant="smallcam", scanner_variant="sphere", leaf_size=8),
    ),
    (
        "ev_bigscanner.explorer-16",
        dict(scanner_variant="bigscanner", grid_variant="panoramic", leaf_size=16),
    ),
    ("octree-16-constrained-pigeon-sac", dict(trainer="sac", constrained=True, pigeon_obs=True)),
    ("evsac explorer - entropy - 8", dict(trainer="sac", leaf_size=8, entropy_obs=True)),
]


@pytest.mark.parametrize("name,expected", REPRESENTATIVE, ids=[n for n, _ in REPRESENTATIVE])
def test_representative_switches(name, expected):
    cfg = parse_agent(name)
    got = {k: getattr(cfg, k) for k in expected}
    assert got == expected


def test_modifiers_turn_single_switches():
    base = parse_agent("voxel++100")
    for mod, field, value in [
        ("-nospeed", "r_min_speed", False),
        ("-constrained", "constrained", True),
        ("-pigeon", "pigeon_obs", True),
        ("-pathak", "icm", True),
        ("-oracle", "oracle_obs", True),
        ("-16", "leaf_size", 16),
        ("-sac", "trainer", "sac"),
    ]:
        cfg = parse_agent("voxel++100" + mod)
        diff = {k for k, v in _switches(cfg).items() if v != _switches(base)[k]}
        assert diff == {field}, mod
        assert getattr(cfg, field) == value
    nolinger = parse_agent("octree-8-nolinger")
    assert not nolinger.r_linger and not nolinger.linger_obs
    assert parse_agent("ev_smallcam.voxel++100").grid_variant == "smallcam"


def test_no_train_entropy_keeps_observation_drops_modulation():
    full = parse_agent("explorer-entropy-8")
    no = parse_agent("explorer-entropy-8-noTrainEntropy")
    assert no.entropy_obs and not no.train_entropy and not no.linger_entropy and no.r_linger
    assert full.linger_entropy
    diff = {k for k, v in _switches(no).items() if v != _switches(full)[k]}
    assert diff == {"train_entropy"}


def test_spellings_and_order_give_equal_configs():
    same = [
        ("random-agent", "random"),
        ("pathak-16-constr-nospeed", "pathak-16-constrained-nospeed"),
        ("pathak-16-nospeed-constrained", "pathak-16-constrained-nospeed"),
        ("voxel++100-nospeed-oracle8-pigeon", "voxel++100-nospeed-oracle-8-pigeon"),
        ("voxel++100-pigeon-oracle-8-nospeed", "voxel++100-nospeed-oracle-8-pigeon"),
        ("voxel-entropy++100-oracle-nospeed", "voxel-entropy++100-nospeed-oracle"),
        ("voxel+entropy-normalized", "voxel-entropy-normalized"),
        ("voxel-entropy-normalized", "voxel-entropy++100-normalized"),
        ("voxel-agent++100", "voxel++100"),
        ("voxel-agent", "voxel"),
        ("blind-agent-explore-constrained-nospeed", "blind-octree-explorer-constrained-nospeed"),
        ("EXPLORER-ENTROPY-8-NOTRAINENTROPY", "explorer-entropy-8-noTrainEntropy"),
        ("  explorer - entropy - 8 ", "explorer-entropy-8"),
        ("evsac explorer - entropy - 8", "explorer-entropy-8-sac"),
        ("ev_sac.explorer-entropy-8", "explorer-entropy-8-sac"),
        ("ev_bigscanner.ev_smallcam.explorer-8", "ev_smallcam.ev_bigscanner.explorer-8"),
    ]
    for a, b in same:
        assert parse_agent(a) == parse_agent(b), (a, b)
    assert parse_agent("random-agent").name == "random"
    assert parse_agent("pathak-16-constr-nospeed").name == "pathak-16-constrained-nospeed"


def test_same_run_under_two_names_has_same_switches():
    # Thesis Tables 4.11/4.12 report explorer-8 with explorer-entropy-8's numbers; thesis §5.1.2
    # calls Table 4.2's object-detector-pure "object-detector-nospeed"; thesis Tables 4.6 and 4.8
    # name one run two ways.
    for a, b in [
        ("explorer-8", "explorer-entropy-8"),
        ("ev_bigscanner.explorer-16", "ev_bigscanner.explorer-entropy-16"),
        ("object-detector-pure", "object-detector-nospeed"),
        ("blind-agent-explore-constrained-nospeed", "blind-octree-explorer-constrained-nospeed"),
    ]:
        assert _switches(parse_agent(a)) == _switches(parse_agent(b)), (a, b)
    assert parse_agent("explorer-8") != parse_agent("explorer-entropy-8")  # different base names


def _assert_lists_valid(err: pytest.ExceptionInfo, culprit: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg
    assert culprit in msg
    for word in list_agents() + list_modifiers():
        assert word in msg, word


@pytest.mark.parametrize(
    "name,culprit",
    [
        ("voxel++090", "voxel++090"),  # no 90 % strength
        ("octree-32", "octree-32"),
        ("explorer", "explorer"),
        ("", "empty"),
        ("explorer-entropy-8-fast", "-fast"),
        ("voxel++100-nospeed-oracle-12", "-12"),
        ("explorer-entropy-8-", "-"),
        ("ev_tinycam.explorer-8", "ev_tinycam."),
    ],
)
def test_unknown_names_raise_listing_valid_ones(name, culprit):
    with pytest.raises(ValueError) as err:
        parse_agent(name)
    _assert_lists_valid(err, culprit)


@pytest.mark.parametrize(
    "name,culprit",
    [
        ("voxel++100-nospeed-nospeed", "repeated -nospeed"),
        ("pathak-16-constr-constrained", "repeated -constrained"),
        ("octree-4-8", "leaf size given twice"),
        ("voxel++100-oracle-4-8", "leaf size given twice"),
        ("voxel++100-noTrainEntropy", "-noTrainEntropy needs train_entropy=True"),
        ("octree-4-normalized", "-normalized needs r_vox=True"),
        ("voxel++025-normalized", "-normalized needs vox_strength=1.0"),
        ("ev_smallcam.blind-agent-voxel", "ev_smallcam. needs grid_obs=True"),
        ("random-sac", "-sac needs policy='learned'"),
    ],
)
def test_invalid_combinations_raise(name, culprit):
    with pytest.raises(ValueError) as err:
        parse_agent(name)
    _assert_lists_valid(err, culprit)


def test_agent_config_is_frozen_and_hashable():
    a = parse_agent("explorer-entropy-8")
    b = parse_agent("explorer-entropy-8")
    assert a == b and hash(a) == hash(b)
    assert len({a, b, parse_agent("explorer-entropy-16")}) == 2
    assert {a: 1}[b] == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.leaf_size = 16  # type: ignore[misc]


def _other_values(cfg: AgentConfig, field: str) -> list:
    """Values of ``field`` other than ``cfg``'s (valid on their own; combinations may not be)."""
    value = getattr(cfg, field)
    choices = {
        "policy": agents.POLICIES,
        "leaf_size": agents.LEAF_SIZES,
        "grid_variant": agents.GRID_VARIANTS,
        "scanner_variant": agents.SCANNER_VARIANTS,
        "trainer": agents.TRAINERS,
    }
    if field in choices:
        return [c for c in choices[field] if c != value]
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, float):
        return [value / 2]
    return [f"{value}-x"]  # name, base


def _one_field_changes() -> dict[str, list[tuple[AgentConfig, AgentConfig]]]:
    """Per field: pairs (config, copy with that field alone changed), for every valid change."""
    out: dict[str, list[tuple[AgentConfig, AgentConfig]]] = {
        f.name: [] for f in dataclasses.fields(AgentConfig)
    }
    # octree-4 has no voxel vision, so it can drop the grid; explorer-entropy-8 covers the rest.
    for name in ("explorer-entropy-8", "octree-4"):
        cfg = parse_agent(name)
        for field, pairs in out.items():
            for value in _other_values(cfg, field):
                try:
                    pairs.append((cfg, dataclasses.replace(cfg, **{field: value})))
                except ValueError:
                    pass  # an invalid combination, e.g. voxel vision without the grid
    return out


def test_configs_differing_in_one_field_are_distinct_cache_keys():
    # The static config is a cache key (the env, its scene bank and the compiled programs are
    # reused per config), so every field must take part in equality and hashing: a field left
    # out would let two agents share one env.
    from octovox_jax.env.env import make_config

    changes = _one_field_changes()
    assert all(changes.values()), [f for f, pairs in changes.items() if not pairs]
    built: list[AgentConfig] = []

    @functools.cache
    def build(config) -> int:  # keyed as the env-building caches are: by the static config
        built.append(config.agent)
        return len(built) - 1

    for field, pairs in changes.items():
        for cfg, other in pairs:
            assert other != cfg and hash(other) != hash(cfg), field
            back = dataclasses.replace(other, **{field: getattr(cfg, field)})
            assert back == cfg and hash(back) == hash(cfg), field
            a, b = make_config(cfg, "island-small"), make_config(other, "island-small")
            assert a != b and hash(a) != hash(b), field
            assert built[build(b)] == other, field
            assert build(a) != build(b), field
            assert build(make_config(back, "island-small")) == build(a), field
    # One entry per distinct config: the two bases and every change.
    assert len(built) == 2 + sum(len(pairs) for pairs in changes.values())


def test_agent_config_validates_fields():
    with pytest.raises(ValueError, match="leaf_size"):
        AgentConfig(name="x", base="voxel", leaf_size=5)
    with pytest.raises(ValueError, match="trainer"):
        AgentConfig(name="x", base="voxel", trainer="dqn")
    with pytest.raises(ValueError, match="vox_strength"):
        AgentConfig(name="x", base="voxel", vox_strength=0.0)
    with pytest.raises(ValueError, match="need the grid"):
        AgentConfig(name="x", base="voxel", grid_obs=False, voxel_vision=True)


def test_docs_tables_match_registry():
    doc = (pathlib.Path(__file__).parents[2] / "docs" / "agents.md").read_text()
    obs_table, reward_table = agents.agent_table().split("\n\n")
    assert textwrap.indent(obs_table, "    ") in doc
    assert textwrap.indent(reward_table, "    ") in doc
