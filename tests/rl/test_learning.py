"""A short PPO run on the real env learns to scan voxels; a zero-reward control does not.

``voxel++100`` (voxel vision, R_VOX at 100 %) on ``island-small`` with a small scene bank, short
episodes and a small network. Per seed two runs start from the same initial parameters and envs:
the thesis rewards (``extrinsic_strength`` 1) and a negative control whose every reward is zeroed
(``extrinsic_strength`` 0, ML-Agents' extrinsic signal strength). The final policies and the
thesis' random agent (uniform actions in [-1, 1], ``eval.rollout``'s ``random_policy``) then fly
the same evaluation episodes (same keys, layouts and spawns) and are scored on voxels scanned per
finished episode.

Seeds 0, 1 and 2 train side by side (six members of one vmapped program: rewarded and zero-reward
per seed) for 32 updates of 32 envs x 32 steps, with the thesis text's reward profile. Measured
on the 2-core EPYC on 2026-12-25 (voxels per finished episode, Unity voxel set): rewarded 207,
200, 254 (mean 220); zero-reward 53, 98, 111 (mean 88); random agent on the same envs 90, 80, 113
(mean 95). With the rewards zeroed, PPO's normalized advantages are noise and a control policy
drifts at random, so a single zero-reward seed can scan as much as a rewarded one by chance: the
claims are about the three seeds together. With the Unity profile (the default) the same 32
updates give rewarded 89, 108, 144, no more than the random agent (there its linger penalty's
spread over episodes is 3.5 times the voxel reward's, experiments/reward-scale/), so this test
pins the thesis profile; at the thesis' 30M steps on island-large the
Unity profile is the one with which explorer-entropy-8 scans more (docs/rewards.md). About 3
minutes of CPU time on 2 cores (compiling about 1 minute of it).
"""

from __future__ import annotations

import concurrent.futures
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from octovox_jax.rl.networks import NetworkConfig
from octovox_jax.rl.ppo import PPOConfig, PPOHParams, PPOTrainer, stack_hparams
from octovox_jax.rl.storage import quantize_obs

AGENT = "voxel++100"
SCENE = "island-small"
# Respawn off: this tests PPO, and 200-decision episodes rarely complete an object; the 12 reserve
# slots island-small has for respawn would double the per-object ray and projection work.
# The thesis text's reward profile: the margins below and the numbers above were measured with it.
ENV_OVERRIDES = dict(num_layouts=8, max_steps=200, respawn=False, reward_profile="thesis")
NUM_ENVS = 32
ROLLOUT = 32
NUM_UPDATES = 32
HPARAMS = dict(learning_rate=1e-3, entropy_coef=0.01)
# "Clearly better": the rewarded runs scan this many times the random agent's voxels per episode
# on average (the zero-reward runs stay below it), and every seed at least SEED_MARGIN times.
MARGIN = 1.5
SEED_MARGIN = 1.2
# The rewarded runs' mean over the zero-reward runs' mean. With rewards zeroed PPO's normalized
# advantages are noise, so a control policy drifts at random and one seed alone can land on a
# policy that flies far and scans a lot by chance: the control is judged over several seeds.
CONTROL_MARGIN = 1.25
SEEDS = (0, 1, 2)


def make_env():
    import octovox_jax
    from octovox_jax.env.wrappers import wrap_for_training

    return wrap_for_training(octovox_jax.make(AGENT, scene=SCENE, **ENV_OVERRIDES))


def ppo_config() -> PPOConfig:
    return PPOConfig(
        num_envs=NUM_ENVS,
        rollout_length=ROLLOUT,
        minibatch_size=256,
        num_epochs=3,
        total_steps=NUM_ENVS * ROLLOUT * NUM_UPDATES,
        schedule="constant",
        network=NetworkConfig(hidden_units=64, num_layers=1),
    )


def evaluate_fn(trainer: PPOTrainer, steps: int):
    """``f(params[M], random[M], env_state[M], key) -> (voxel sums f32[M], episodes f32[M])``.

    Member m flies its batch of envs from ``env_state[m]`` for ``steps`` decisions with the policy
    ``params[m]`` (sampled actions, as in training) or, where ``random[m]``, the thesis' random
    agent (uniform actions in [-1, 1]); every member draws the same keys.
    """
    env, cfg, ac = trainer.env, trainer.cfg, trainer.ac

    def member(params, random, state, key):
        def step(state, k):
            obs = quantize_obs(state.obs, cfg.image_dtype)
            mean, log_std = ac.policy(params, obs)
            noise = jax.random.normal(k, mean.shape)
            learned = jnp.clip(mean + jnp.exp(log_std) * noise, -cfg.action_clip, cfg.action_clip)
            uniform = jax.random.uniform(k, mean.shape, minval=-1.0, maxval=1.0)
            action = jnp.where(random, uniform, learned / cfg.action_clip)
            nxt = env.step(state, action)
            vox = nxt.info["episode_metrics"]["voxels_scanned"]
            return nxt, (jnp.sum(vox * nxt.done), jnp.sum(nxt.done))

        _, (vox, eps) = jax.lax.scan(step, state, jax.random.split(key, steps))
        return jnp.sum(vox), jnp.sum(eps)

    return jax.jit(jax.vmap(member, in_axes=(0, 0, 0, None)))


def _with_random(tree, n_seeds: int):
    """Members [learned x S, control x S] -> [learned x S, control x S, learned x S]: the last S
    act at random, from the learned runs' env states."""
    return jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x[:n_seeds]]), tree)


def learning_experiment(seeds=SEEDS, env=None, log=print) -> dict:
    """Train the rewarded and the zero-reward run of every seed (one vmapped program), evaluate
    them and the random agent.

    Returns:
        voxels scanned per finished evaluation episode of "learned", "control" and "random" (one
        entry per seed), the members' training curves and the wall times.
    """
    env = env or make_env()
    cfg = ppo_config()
    trainer = PPOTrainer(env, cfg)
    n = len(seeds)
    hps = stack_hparams(
        [PPOHParams(extrinsic_strength=s, **HPARAMS) for s in [1.0] * n + [0.0] * n]
    )  # learned x S, control x S
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds] * 2)
    init = jax.jit(jax.vmap(trainer.init))
    train = jax.jit(jax.vmap(functools.partial(trainer.run, num_updates=cfg.num_updates)))
    evaluate = evaluate_fn(trainer, ENV_OVERRIDES["max_steps"])
    flags = jnp.array([False] * (2 * n) + [True] * n)
    eval_key = jax.random.PRNGKey(1000 + seeds[0])

    t0 = time.perf_counter()
    shape = jax.eval_shape(init, keys)
    eval_args = jax.eval_shape(
        lambda s: (_with_random(s.params, n), flags, _with_random(s.env_state, n), eval_key), shape
    )
    # The programs are independent: compile them side by side (XLA releases the GIL).
    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        f_init = pool.submit(lambda: init.lower(keys).compile())
        f_train = pool.submit(lambda: train.lower(shape, hps).compile())
        f_eval = pool.submit(lambda: evaluate.lower(*eval_args).compile())
        init_c, train_c, eval_c = f_init.result(), f_train.result(), f_eval.result()
    t_compile = time.perf_counter() - t0

    t0 = time.perf_counter()
    initial = init_c(keys)
    runner, metrics = train_c(initial, hps)
    curves = np.asarray(metrics["episode/voxels_scanned"])  # [2S, updates]
    t_train = time.perf_counter() - t0

    # Every member flies from its seed's freshly reset envs (the runs' initial env states).
    t0 = time.perf_counter()
    vox, eps = jax.device_get(
        eval_c(_with_random(runner.params, n), flags, _with_random(initial.env_state, n), eval_key)
    )
    t_eval = time.perf_counter() - t0
    per_ep = vox / np.maximum(eps, 1.0)
    out = dict(
        seeds=list(seeds),
        learned=per_ep[:n].round(1).tolist(),
        control=per_ep[n : 2 * n].round(1).tolist(),
        random=per_ep[2 * n :].round(1).tolist(),
        episodes=eps.tolist(),
        curve_learned=curves[:n].round(1).tolist(),
        curve_control=curves[n:].round(1).tolist(),
        compile_s=round(t_compile, 1),
        train_s=round(t_train, 1),
        eval_s=round(t_eval, 1),
    )
    log(out)
    return out


def check(r: dict) -> list[str]:
    """The claims of the test; returns the ones that fail."""
    learned, control, random = (np.asarray(r[k]) for k in ("learned", "control", "random"))
    failed = []
    if not learned.mean() > MARGIN * random.mean():
        failed.append("the rewarded runs, on average, scan clearly more than the random agent")
    if not np.all(learned > SEED_MARGIN * random):
        failed.append("every rewarded seed scans more than the random agent on its envs")
    if not control.mean() < MARGIN * random.mean():
        failed.append("the zero-reward runs, on average, do not")
    if not learned.mean() > CONTROL_MARGIN * control.mean():
        failed.append("the rewarded runs scan clearly more than the zero-reward runs")
    return failed


def test_ppo_learns_to_scan_voxels_and_the_zero_reward_control_does_not():
    r = learning_experiment()
    assert not check(r), (check(r), r)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="the learning test over several seeds")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    ap.add_argument("--groups", type=int, default=1, help="consecutive seed groups to run")
    args = ap.parse_args()
    for g in range(args.groups):
        seeds = tuple(s + g * len(args.seeds) for s in args.seeds)
        print(seeds, check(learning_experiment(seeds, make_env())) or "passed")
