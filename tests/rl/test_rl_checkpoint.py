"""Checkpoints: round trip, pruning, clear errors, and bitwise resume through the training CLI."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octovox_jax.app import train as cli
from octovox_jax.rl.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    read_metadata,
    restore_latest,
    save_checkpoint,
)
from octovox_jax.rl.testing import PointMassEnv


def example_state():
    return {
        "params": {"w": jnp.arange(6.0).reshape(2, 3), "b": jnp.ones(3, jnp.float32)},
        "step": jnp.asarray(7, jnp.int32),
        "raw_key": jax.random.PRNGKey(3),
        "typed_key": jax.random.key(5),
        "empty": {},
    }


def assert_same(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_round_trip(tmp_path):
    state = example_state()
    path = save_checkpoint(tmp_path, state, step=3, metadata={"note": "hi"})
    restored, meta = load_checkpoint(path, state)
    assert_same(restored, state)
    assert meta["step"] == 3 and meta["metadata"] == {"note": "hi"}
    # Typed keys come back typed and usable.
    np.testing.assert_array_equal(
        np.asarray(jax.random.normal(restored["typed_key"], (2,))),
        np.asarray(jax.random.normal(state["typed_key"], (2,))),
    )
    # A shape-only target works too.
    restored2, _ = load_checkpoint(path, jax.eval_shape(lambda: state))
    assert_same(restored2, state)


def test_keeps_the_newest_five_and_leaves_no_temporaries(tmp_path):
    state = example_state()
    for step in range(1, 9):
        save_checkpoint(tmp_path, state, step=step)
    names = [p.name for p in list_checkpoints(tmp_path)]
    assert names == [f"ckpt-{s:010d}" for s in range(4, 9)]
    assert latest_checkpoint(tmp_path).name == "ckpt-0000000008"
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == names
    save_checkpoint(tmp_path, state, step=8)  # re-saving a step replaces it
    assert [p.name for p in list_checkpoints(tmp_path)] == names


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint under"):
        restore_latest(tmp_path, example_state())
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "checkpoints" / "ckpt-0000000001", example_state())


def test_corrupt_checkpoints_are_clear_errors(tmp_path):
    state = example_state()
    path = save_checkpoint(tmp_path, state, step=1)
    data = bytearray((path / "state.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (path / "state.npz").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(path, state)

    path = save_checkpoint(tmp_path, state, step=2)
    (path / "meta.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="unreadable meta.json"):
        read_metadata(path)

    path = save_checkpoint(tmp_path, state, step=3)
    (path / "state.npz").unlink()
    with pytest.raises(CheckpointError, match="has no state.npz"):
        load_checkpoint(path, state)

    path = save_checkpoint(tmp_path, state, step=4)
    other = dict(state, params={"w": jnp.zeros((3, 3)), "b": jnp.ones(3)})
    with pytest.raises(CheckpointError, match="does not match"):
        load_checkpoint(path, other)
    with pytest.raises(CheckpointError, match="holds 5 arrays"):
        load_checkpoint(path, {"only": jnp.zeros(1)})


# One env instance for every CLI test: the CLI caches its trainer (and compiled programs) per env.
ENV = PointMassEnv()


def toy_args(tmp_path, **kw):
    base = dict(
        agent=cli.TOY_AGENT,
        num_envs=16,
        total_steps=16 * 8 * 6,
        rollout_length=8,
        minibatch_size=64,
        num_epochs=2,
        hidden_units=16,
        num_layers=1,
        chunk_updates=2,
        checkpoint_every=2,
        tensorboard=False,
        devices=1,
    )
    base.update(kw)
    return cli.TrainArgs(**base)


def test_resume_is_bitwise_identical_to_an_uninterrupted_run(tmp_path):
    env = ENV
    logs = []
    full = cli.run_training(toy_args(tmp_path, out=str(tmp_path / "full")), env, log=logs.append)
    part = toy_args(tmp_path, out=str(tmp_path / "part"), stop_after_updates=4)
    cli.run_training(part, env, log=logs.append)
    assert [p.name for p in list_checkpoints(tmp_path / "part")][-1] == "ckpt-0000000004"
    resumed = cli.run_training(
        toy_args(tmp_path, out=str(tmp_path / "part"), resume=True), env, log=logs.append
    )
    assert int(resumed.runner.update_step) == int(full.runner.update_step) == 6
    assert_same(resumed.runner, full.runner)
    assert any(line.startswith("resumed") for line in logs)
    lines = (tmp_path / "part" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["update"] for x in lines] == list(range(1, 7))


def test_cli_refuses_to_overwrite_or_resume_wrongly(tmp_path):
    env = ENV
    with pytest.raises(CheckpointError, match="no checkpoint"):
        cli.run_training(toy_args(tmp_path, out=str(tmp_path / "r"), resume=True), env, log=print)
    cli.run_training(toy_args(tmp_path, out=str(tmp_path / "r"), stop_after_updates=2), env)
    with pytest.raises(FileExistsError, match="--resume"):
        cli.run_training(toy_args(tmp_path, out=str(tmp_path / "r")), env)
    with pytest.raises(CheckpointError, match="another config"):
        cli.run_training(
            toy_args(
                tmp_path, out=str(tmp_path / "r"), resume=True, learning_rate=1.0, num_epochs=1
            ),
            env,
        )
