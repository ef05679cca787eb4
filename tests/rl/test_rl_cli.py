"""The training command line: flags, the ML-Agents mapping in --help, config building."""

import math

import pytest

from octovox_jax.app import args as args_mod
from octovox_jax.app import loop, train
from octovox_jax.app.args import TOY_AGENT, build_parser, env_overrides, parse_args
from octovox_jax.rl.logger import per_update_rows, progress_line


def test_defaults_are_the_thesis_settings():
    args = parse_args([])
    cfg, hp = train.build_config(args)
    assert (cfg.rollout_length, cfg.minibatch_size, cfg.num_epochs) == (64, 1024, 3)
    assert (cfg.network.hidden_units, cfg.network.num_layers) == (256, 2)
    assert cfg.network.vis_encode_type == "simple" and cfg.schedule == "linear"
    assert (hp.learning_rate, hp.entropy_coef, hp.clip_eps) == (3e-4, 0.01, 0.2)
    assert (hp.gamma, hp.gae_lambda, hp.icm_strength) == (0.99, 0.95, 0.02)
    assert math.isinf(hp.max_grad_norm)
    assert not cfg.use_icm and train.build_config(args, use_icm=True)[0].use_icm
    assert not train.build_config(parse_args(["--no-icm"]), use_icm=True)[0].use_icm


def test_the_throughput_preset_fills_in_only_the_flags_not_given():
    cfg, _ = train.build_config(parse_args(["--preset", "throughput"]))
    assert (cfg.num_envs, cfg.rollout_length, cfg.minibatch_size) == (8192, 16, 4096)
    assert cfg.num_epochs == 3 and cfg.samples_per_update == 131072
    assert (cfg.network.conv_impl, cfg.network.fuse_bodies) == ("matmul", True)
    # An explicit flag wins over the preset's value, the rest comes from the preset.
    args = parse_args(["--preset", "throughput", "--num-envs", "4096", "--no-fuse-bodies"])
    assert (args.num_envs, args.rollout_length, args.minibatch_size) == (4096, 16, 4096)
    assert not args.fuse_bodies
    # "thesis" is the default settings exactly.
    assert parse_args(["--preset", "thesis"]) == parse_args([])
    # From Python: the same arguments, and a preset named without its settings is refused.
    assert args_mod.preset_args("throughput", num_envs=4096, fuse_bodies=False) == args
    with pytest.raises(args_mod.UsageError, match="none of its settings is applied"):
        args_mod.validate_args(args_mod.TrainArgs(preset="throughput"), num_devices=1)
    with pytest.raises(args_mod.UsageError, match="expected one of thesis, throughput"):
        args_mod.preset_args("fast")
    args_mod.validate_args(args_mod.preset_args("throughput"), num_devices=1)


def test_buffer_size_sets_the_rollout_length():
    args = parse_args(["--num-envs", "160", "--buffer-size", "10240"])
    cfg, _ = train.build_config(args)
    assert cfg.rollout_length == 64 and cfg.samples_per_update == 10240
    assert cfg.num_minibatches == 10  # ML-Agents: 10240 / 1024 minibatches per epoch


def test_help_explains_the_mlagents_mapping():
    text = build_parser().format_help()
    assert "ML-Agents -> octovox_jax mapping" in text
    assert "time_horizon" in text and "buffer_size" in text and "--rollout-length" in text
    # Every flag's help names its default once; a flag without one names none.
    assert text.count("(default: 0.95)") == 1 and "(default: None)" not in text


def test_env_overrides_parse_json_values():
    args = parse_args(
        ["--env-override", "num_layouts=16", "--env-override", "reward_profile=unity"]
    )
    assert env_overrides(args) == {"num_layouts": 16, "reward_profile": "unity"}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        env_overrides(parse_args(["--env-override", "oops"]))
    # --reward-profile is passed to the env; it must not contradict an override.
    # The command line's default is the env's (args.py imports no jax, so it keeps a copy).
    from octovox_jax.env.config import DEFAULT_REWARD_PROFILE, REWARD_PROFILES

    assert (args_mod.DEFAULT_REWARD_PROFILE, args_mod.REWARD_PROFILES) == (
        DEFAULT_REWARD_PROFILE,
        REWARD_PROFILES,
    )
    assert env_overrides(parse_args([]))["reward_profile"] == "unity"
    assert env_overrides(parse_args(["--reward-profile", "thesis"])) == {"reward_profile": "thesis"}
    with pytest.raises(ValueError, match="contradicts"):
        env_overrides(
            parse_args(["--reward-profile", "thesis", "--env-override", "reward_profile=unity"])
        )


def test_toy_agent_env():
    env, use_icm, algorithm = train.prepare_env(parse_args(["--agent", TOY_AGENT]))
    assert env.action_size == 4 and not use_icm and algorithm == "ppo"
    assert train.prepare_env(parse_args(["--agent", f"{TOY_AGENT}-sac"]))[2] == "sac"


def test_metric_rows_drop_episode_means_without_episodes():
    rows = per_update_rows(
        {"episode/return": [0.0, 2.0], "episode/count": [0.0, 3.0], "losses/value": [1.0, 0.5]}
    )
    assert rows[0] == {"episode/count": 0.0, "losses/value": 1.0}
    assert rows[1]["episode/return"] == 2.0
    line = progress_line(2, 10, 2e6, 10_000_000, 12345.0, rows[1], eta_s=125.0)
    assert "update 2/10" in line and "return 2" in line and "12,345 steps/s" in line
    assert "ETA 2m05s" in line


def test_console_shows_the_chunks_episodes_or_the_last_ones():
    shown = {}
    seed0 = [
        {"episode/count": 1.0, "episode/return": 1.0, "losses/value": 3.0},
        {"episode/count": 3.0, "episode/return": 3.0, "losses/value": 2.0},
    ]
    seed1 = [
        {"episode/count": 0.0, "losses/value": 1.0},
        {"episode/count": 2.0, "episode/return": 5.0, "losses/value": 0.0},
    ]
    row = loop.display_row([seed0, seed1], shown)
    # Count-weighted over the chunk per seed (2.5 and 5), then the mean over seeds; the newest
    # update's other metrics.
    assert row["episode/return"] == 3.75 and row["losses/value"] == 1.0
    row = loop.display_row([[{"episode/count": 0.0, "losses/value": 0.5}]], shown)
    assert row["episode/return"] == 3.75 and row["losses/value"] == 0.5
