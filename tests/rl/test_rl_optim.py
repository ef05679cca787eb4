"""The hand-written Adam against the textbook update in NumPy; clipping; decay schedules."""

import math
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np

from octovox_jax.rl.optim import (
    AdamConfig,
    adam_init,
    adam_update,
    clip_by_global_norm,
    global_norm,
    linear_decay,
)


def numpy_adam(params, grads_seq, lrs, b1=0.9, b2=0.999, eps=1e-8):
    """Kingma & Ba, Algorithm 1, in float64."""
    p = {k: v.astype(np.float64) for k, v in params.items()}
    m = {k: np.zeros_like(v) for k, v in p.items()}
    v = {k: np.zeros_like(x) for k, x in p.items()}
    for t, (g, lr) in enumerate(zip(grads_seq, lrs, strict=True), start=1):
        for k in p:
            m[k] = b1 * m[k] + (1 - b1) * g[k]
            v[k] = b2 * v[k] + (1 - b2) * g[k] ** 2
            m_hat = m[k] / (1 - b1**t)
            v_hat = v[k] / (1 - b2**t)
            p[k] = p[k] - lr * m_hat / (np.sqrt(v_hat) + eps)
    return p


def test_adam_matches_textbook():
    rng = np.random.default_rng(0)
    params = {"w": rng.normal(size=(3, 4)).astype(np.float32), "b": rng.normal(size=4)}
    params["b"] = params["b"].astype(np.float32)
    grads_seq = [
        {k: rng.normal(size=v.shape).astype(np.float32) * (i + 1) for k, v in params.items()}
        for i in range(6)
    ]
    lrs = [1e-2, 5e-3, 1e-2, 2e-3, 1e-3, 3e-2]
    state = adam_init(params)
    p = {k: jnp.asarray(v) for k, v in params.items()}
    for g, lr in zip(grads_seq, lrs, strict=True):
        p, state = adam_update({k: jnp.asarray(x) for k, x in g.items()}, state, p, lr)
    want = numpy_adam(params, grads_seq, lrs)
    for k in params:
        np.testing.assert_allclose(np.asarray(p[k]), want[k], rtol=1e-5, atol=1e-6)
    assert int(state.count) == 6


def test_adam_first_step_is_lr_times_sign():
    # With bias correction the first step is lr * g / (|g| + eps): the textbook sanity case.
    p = {"x": jnp.array([1.0, -2.0, 3.0])}
    g = {"x": jnp.array([0.5, -4.0, 1e-3])}
    new, _ = adam_update(g, adam_init(p), p, 0.1, AdamConfig(eps=0.0))
    np.testing.assert_allclose(np.asarray(new["x"]), [0.9, -1.9, 2.9], rtol=1e-6)


def test_clip_by_global_norm():
    g = {"a": jnp.array([3.0, 0.0]), "b": jnp.array([[4.0]])}  # global norm 5
    assert math.isclose(float(global_norm(g)), 5.0, rel_tol=1e-6)
    clipped, norm = clip_by_global_norm(g, 1.0)
    assert math.isclose(float(norm), 5.0, rel_tol=1e-6)
    np.testing.assert_allclose(np.asarray(clipped["a"]), [0.6, 0.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(clipped["b"]), [[0.8]], rtol=1e-6)
    same, _ = clip_by_global_norm(g, float("inf"))
    np.testing.assert_array_equal(np.asarray(same["a"]), np.asarray(g["a"]))
    under, _ = clip_by_global_norm(g, 10.0)
    np.testing.assert_array_equal(np.asarray(under["b"]), np.asarray(g["b"]))


def test_linear_decay_matches_mlagents_polynomial_decay():
    # ML-Agents: (initial - min) * (1 - min(step, max) / max) + min.
    for step, want in [(0, 3e-4), (250, 3e-4 * 0.75 + 1e-10 * 0.25), (1000, 1e-10), (5000, 1e-10)]:
        got = float(linear_decay(3e-4, 1e-10, step, 1000))
        assert math.isclose(got, want, rel_tol=1e-5), (step, got, want)
    assert math.isclose(float(linear_decay(0.2, 0.1, 500, 1000)), 0.15, rel_tol=1e-6)


def test_training_and_evaluation_never_import_optax():
    # The user asked for a hand-written optimizer: optax may be installed (flax and brax pull it
    # in), but nothing the trainers, the env or the evaluation import may load it.
    modules = "octovox_jax.app.train octovox_jax.rl.ppo octovox_jax.rl.sac octovox_jax.env.env"
    code = (
        "import importlib, sys\n"
        f"for m in {modules.split()!r}: importlib.import_module(m)\n"
        "import octovox_jax.eval.darpa\n"
        "sys.exit('optax' in sys.modules)"
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0
