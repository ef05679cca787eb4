"""``hoisted_jit`` computes what ``jax.jit`` computes, with the large closed-over arrays passed
as arguments instead of embedded in the program."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import octovox_jax as ov
from octovox_jax.hoist import hoisted_jit

BIG = 1 << 12  # the tests' min_bytes


def _embedded_bytes(text: str) -> int:
    """Bytes of the dense hex constants in a lowered program's text."""
    return sum(len(b) // 2 for b in re.findall(r'dense<"0x([0-9A-Fa-f]+)">', text))


def test_matches_jit_and_keeps_large_arrays_out_of_the_program():
    rng = np.random.default_rng(0)
    table = jnp.asarray(rng.normal(size=(64, 64)).astype(np.float32))  # 16 KiB: hoisted
    small = np.arange(8, dtype=np.float32)  # 32 bytes: stays a constant

    def f(x, i):
        return {"y": jnp.tanh(table[i] @ table) * x + small.sum(), "i": i + 1}

    x, i = jnp.float32(0.5), jnp.int32(3)
    want = jax.jit(f)(x, i)
    h = hoisted_jit(f, min_bytes=BIG)
    got = h(x, i)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for a, b in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    entry = h.entry(x, i)
    assert [c.shape for c in entry.hoisted] == [(64, 64)] and entry.hoisted_bytes == table.nbytes
    assert _embedded_bytes(jax.jit(f).lower(x, i).as_text()) >= table.nbytes
    assert _embedded_bytes(h.lower(x, i).as_text()) < table.nbytes
    # Ahead of time: the compiled program takes the function's own arguments.
    compiled = h.lower(x, i).compile()
    np.testing.assert_array_equal(np.asarray(compiled(x, i)["y"]), np.asarray(want["y"]))
    # A new signature is traced once more; the same one is not.
    h(jnp.float32(2.0), jnp.int32(1))
    h(jnp.ones((64,), jnp.float32), jnp.int32(1))
    assert len(h._entries) == 2


def test_bad_options_are_one_line():
    with pytest.raises(ValueError, match="valid: other jax.jit options") as e:
        hoisted_jit(lambda x: x, static_argnums=0)
    assert "\n" not in str(e.value)


def test_env_steps_bit_for_bit_with_the_bank_as_arguments():
    env = ov.make("explorer-entropy-8", scene="island-small", num_layouts=4, max_steps=40)
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    actions = jax.random.uniform(jax.random.PRNGKey(2), (6, 4, env.action_size), minval=-1.0)

    def rollout(keys, actions):
        state = jax.vmap(env.reset)(keys)

        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.reward, s.obs)

        return jax.lax.scan(body, state, actions)

    want = jax.jit(rollout)(keys, actions)
    h = hoisted_jit(rollout, min_bytes=1 << 16)  # four layouts: arrays under the default 1 MiB
    got = h(keys, actions)
    for a, b in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The bank (occupancy, distance field, voxel and ray tables) went in as arguments.
    bank = env.bank.occ.nbytes + env.accel.static_dist.nbytes + env.bank.vox_pos.nbytes
    assert h.entry(keys, actions).hoisted_bytes >= bank
    assert _embedded_bytes(h.lower(keys, actions).as_text()) < 1 << 20
