"""Soft Actor-Critic with ML-Agents' settings, replay buffer on device, all under jit.

A tanh-squashed Gaussian policy, twin Q critics and a state-value network with a soft-updated
target copy, and a learned entropy coefficient, after ML-Agents' ``trainers/sac``; each update
steps the B envs ``rollout_length`` times into a device ring buffer, then takes
``T x B / steps_per_update`` gradient steps on minibatches drawn from it. A truncation bootstraps
with ``V'`` of the step's own observation, as PPO does (``rl.gae``). docs/ml-agents.md maps every
ML-Agents setting to a field here and gives the losses.

``SACTrainer`` has the entry points of ``ppo.PPOTrainer`` (``init``, ``update``, ``run``,
``train``; compiled ``init_fn``, ``chunk_fn(n)``, ``seeds_init_fn``, ``seeds_chunk_fn(n)``), so
one host loop, logging, checkpoints, ``--num-seeds`` and ``--resume`` serve both. It runs on one
device (no mesh).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct

from octovox_jax.api import step_report
from octovox_jax.hoist import hoisted_jit
from octovox_jax.rl import acting
from octovox_jax.rl.acting import squashed_sample
from octovox_jax.rl.networks import NetworkBody, NetworkConfig, dense, example_obs
from octovox_jax.rl.optim import (
    SCHEDULES,
    AdamConfig,
    AdamState,
    adam_init,
    adam_update,
    linear_decay,
)
from octovox_jax.rl.storage import IMAGE_DTYPES, as_obs_dict, decode_obs, encode_obs

Metrics = dict[str, jax.Array]
ACTION_KEY = "~action"  # the Q networks' action input, sorted after every observation key


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Static SAC settings (docs/ml-agents.md maps them to ML-Agents')."""

    num_envs: int = 2048
    rollout_length: int = 64  # env steps per env between two series of gradient steps
    buffer_size: int = 50_000  # transitions in the replay buffer (ML-Agents buffer_size)
    batch_size: int = 128  # transitions per gradient step (ML-Agents SAC batch_size)
    steps_per_update: float = 10.0  # agent steps per gradient step
    buffer_init_steps: int = 0  # transitions collected before learning starts
    total_steps: int = 30_000_000
    schedule: str = "constant"  # learning-rate schedule (ML-Agents' SAC default)
    network: NetworkConfig = NetworkConfig()
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    tanh_eps: float = 1e-6  # ML-Agents' EPSILON in the tanh log-prob correction
    target_entropy_scale: float = 1.0  # target entropy = -scale x action size
    image_dtype: str = "uint8"
    adam: AdamConfig = AdamConfig()

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ValueError(f"unknown schedule {self.schedule!r}; valid: {', '.join(SCHEDULES)}")
        if self.image_dtype not in IMAGE_DTYPES:
            raise ValueError(f"unknown image_dtype {self.image_dtype!r}: {IMAGE_DTYPES}")
        for name in ("num_envs", "rollout_length", "buffer_size", "batch_size", "total_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.steps_per_update <= 0:
            raise ValueError(f"steps_per_update must be > 0, got {self.steps_per_update}")

    @property
    def samples_per_update(self) -> int:
        """Env steps per update cycle (T x B)."""
        return self.rollout_length * self.num_envs

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // self.samples_per_update)

    @property
    def gradient_steps(self) -> int:
        """Gradient steps per update cycle, ``T x B / steps_per_update`` (at least 1)."""
        return max(1, round(self.samples_per_update / self.steps_per_update))

    @property
    def capacity(self) -> int:
        """Time slots of the ring buffer (each holds one step of every env)."""
        return max(self.buffer_size // self.num_envs, self.rollout_length + 1)

    @property
    def num_minibatches(self) -> int:  # for the command line's summary line
        return self.gradient_steps

    @property
    def num_epochs(self) -> int:
        return 1


@struct.dataclass
class SACHParams:
    """Traced SAC hyperparameters."""

    learning_rate: Any = 3e-4
    learning_rate_final: Any = 1e-10
    gamma: Any = 0.99
    tau: Any = 0.005
    init_entcoef: Any = 0.5
    extrinsic_strength: Any = 1.0

    def as_arrays(self) -> SACHParams:
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), self)


class SACActor(nn.Module):
    """Squashed-Gaussian policy: ``(mean f32[N, A], log_std f32[N, A])`` of the pre-tanh action."""

    cfg: NetworkConfig
    action_size: int

    @nn.compact
    def __call__(self, obs) -> tuple[jax.Array, jax.Array]:
        h = NetworkBody(self.cfg)(obs)
        mean = dense(self.action_size, 0.2, name="mu")(h)
        log_std = dense(self.action_size, 0.2, name="log_sigma")(h)
        return mean, log_std


class QNetwork(nn.Module):
    """Q(s, a): the observation encoders, the action concatenated before the hidden layers."""

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, obs, action: jax.Array) -> jax.Array:
        h = NetworkBody(self.cfg)({**obs, ACTION_KEY: action})
        return nn.Dense(1, kernel_init=nn.initializers.glorot_uniform(), name="q")(h)[:, 0]


class VNetwork(nn.Module):
    """V(s)."""

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, obs) -> jax.Array:
        h = NetworkBody(self.cfg)(obs)
        return nn.Dense(1, kernel_init=nn.initializers.glorot_uniform(), name="v")(h)[:, 0]


@struct.dataclass
class ReplayBuffer:
    """A ring of C time slots of all B envs; slot ``t``'s next observation is slot ``t + 1``'s."""

    obs: dict  # [C, B, ...] per key (images as image_dtype)
    actions: jax.Array  # f32[C, B, A] the squashed actions sent to the env
    rewards: jax.Array  # f32[C, B]
    dones: jax.Array  # f32[C, B]
    truncations: jax.Array  # f32[C, B]
    head: jax.Array  # i32[] the next slot to write
    size: jax.Array  # i32[] filled slots (<= C)


@struct.dataclass
class SACRunner:
    """Everything the SAC loop carries."""

    params: dict  # {"actor", "q1", "q2", "value"}
    target_value: dict  # the target V network's parameters
    log_ent_coef: jax.Array  # f32[] log alpha
    opt_policy: AdamState
    opt_critic: AdamState  # q1, q2 and value together
    opt_entropy: AdamState
    buffer: ReplayBuffer
    env_state: State  # batched, leaves [B, ...]
    rng: jax.Array  # u32[2]
    update_step: jax.Array  # i32[]


class SACTrainer:
    """SAC over a batched auto-resetting Brax-API env (see the module docstring)."""

    mesh = None
    num_devices = 1

    def __init__(self, env: Env, cfg: SACConfig):
        self.env = env
        self.cfg = cfg
        self.action_size = int(env.action_size)
        self.actor = SACActor(cfg.network, self.action_size)
        self.q = QNetwork(cfg.network)
        self.v = VNetwork(cfg.network)
        self._chunk_cache: dict[tuple[int, bool], Any] = {}
        # The env's scene bank goes in as arguments, not program constants (hoist.hoisted_jit).
        self.init_fn = hoisted_jit(self.init)
        self.seeds_init_fn = hoisted_jit(jax.vmap(self.init))
        self.step_fn = hoisted_jit(self.update)
        self.train_fn = hoisted_jit(self.train)

    # ------------------------------------------------------------------------------------------
    # Init
    # ------------------------------------------------------------------------------------------

    def init(self, rng: jax.Array) -> SACRunner:
        """Fresh networks, optimizers, an empty buffer and reset envs from one key (u32[2])."""
        cfg = self.cfg
        k_a, k_q1, k_q2, k_v, k_env, k_run = jax.random.split(rng, 6)
        obs0 = example_obs(self.env.observation_size, 1)
        a0 = jnp.zeros((1, self.action_size), jnp.float32)
        params = {
            "actor": self.actor.init(k_a, obs0)["params"],
            "q1": self.q.init(k_q1, obs0, a0)["params"],
            "q2": self.q.init(k_q2, obs0, a0)["params"],
            "value": self.v.init(k_v, obs0)["params"],
        }
        env_state = self.env.reset(jax.random.split(k_env, cfg.num_envs))
        c, b = cfg.capacity, cfg.num_envs
        stored = encode_obs(as_obs_dict(env_state.obs), cfg.image_dtype)
        buffer = ReplayBuffer(
            obs=jax.tree_util.tree_map(lambda x: jnp.zeros((c, *x.shape), x.dtype), stored),
            actions=jnp.zeros((c, b, self.action_size), jnp.float32),
            rewards=jnp.zeros((c, b), jnp.float32),
            dones=jnp.zeros((c, b), jnp.float32),
            truncations=jnp.zeros((c, b), jnp.float32),
            head=jnp.zeros((), jnp.int32),
            size=jnp.zeros((), jnp.int32),
        )
        critic = {k: params[k] for k in ("q1", "q2", "value")}
        return SACRunner(
            params=params,
            target_value=params["value"],
            log_ent_coef=jnp.zeros((), jnp.float32),  # set from hp.init_entcoef at update 0
            opt_policy=adam_init(params["actor"]),
            opt_critic=adam_init(critic),
            opt_entropy=adam_init(jnp.zeros((), jnp.float32)),
            buffer=buffer,
            env_state=env_state,
            rng=k_run,
            update_step=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------------------------------
    # One update cycle
    # ------------------------------------------------------------------------------------------

    @property
    def policy(self) -> acting.SquashedGaussianPolicy:
        """The acting policy (its parameters are ``params["actor"]``)."""
        cfg = self.cfg
        return acting.SquashedGaussianPolicy(
            self.actor, cfg.log_std_min, cfg.log_std_max, cfg.tanh_eps
        )

    def _collect(self, params, env_state, buffer, key) -> tuple[State, ReplayBuffer, Metrics]:
        cfg, policy = self.cfg, self.policy

        def act(obs, step_key):
            stored = encode_obs(as_obs_dict(obs), cfg.image_dtype)
            noise = jax.random.normal(step_key, (cfg.num_envs, self.action_size), jnp.float32)
            action, _ = policy.sample(params["actor"], decode_obs(stored), noise)
            return action, stored

        def observe(buf: ReplayBuffer, tr: acting.Transition):
            nxt = tr.next_state
            i = buf.head
            buf = buf.replace(
                obs=jax.tree_util.tree_map(lambda b, x: b.at[i].set(x), buf.obs, tr.extras),
                actions=buf.actions.at[i].set(tr.action),
                rewards=buf.rewards.at[i].set(nxt.reward),
                dones=buf.dones.at[i].set(nxt.done),
                truncations=buf.truncations.at[i].set(step_report(nxt).truncation),
                head=(i + 1) % cfg.capacity,
                size=jnp.minimum(buf.size + 1, cfg.capacity),
            )
            return buf, (acting.step_stats(nxt), nxt.reward)

        # ================================ ROLLOUT ================================
        env_state, buffer, (stats, rewards) = acting.unroll(
            self.env, env_state, act, key, cfg.rollout_length, observe, buffer
        )
        # The newest observation goes into the head slot so the last transition has its next
        # observation; the slot's own transition is written (and becomes sampleable) next cycle.
        stored = encode_obs(as_obs_dict(env_state.obs), cfg.image_dtype)
        buffer = buffer.replace(
            obs=jax.tree_util.tree_map(lambda b, x: b.at[buffer.head].set(x), buffer.obs, stored)
        )
        return env_state, buffer, acting.rollout_metrics(stats, rewards)

    def _sample(self, buffer: ReplayBuffer, key: jax.Array):
        """A minibatch of transitions: slot t and env b uniform over the filled slots that
        already have their next observation."""
        cfg = self.cfg
        k_t, k_b = jax.random.split(key)
        usable = jnp.maximum(buffer.size - 1, 1)
        oldest = (buffer.head - buffer.size) % cfg.capacity
        t = (oldest + jax.random.randint(k_t, (cfg.batch_size,), 0, usable)) % cfg.capacity
        b = jax.random.randint(k_b, (cfg.batch_size,), 0, cfg.num_envs)
        nt = (t + 1) % cfg.capacity
        obs = decode_obs({k: v[t, b] for k, v in buffer.obs.items()})
        next_obs = decode_obs({k: v[nt, b] for k, v in buffer.obs.items()})
        return (
            obs,
            buffer.actions[t, b],
            buffer.rewards[t, b],
            buffer.dones[t, b],
            buffer.truncations[t, b],
            next_obs,
        )

    def losses(self, trained, params, target_value, batch, key, hp):
        """ML-Agents' SAC losses of one minibatch, summed so that one gradient serves all three.

        Args:
            trained: ``(actor, critic, log_alpha)``, the parameters the gradient is taken for
                (critic = ``{"q1", "q2", "value"}``).
            params: all network parameters (read where a loss must not move them).
            target_value: the target V network's parameters.
            batch: ``_sample``'s tuple.
            key: the policy's sampling key.
            hp: hyperparameters.

        Returns:
            ``(policy + critic + entropy loss, metrics)``. Every loss reaches only its own
            parameters: the policy loss reads the Q networks through ``stop_gradient``ed
            parameters, the value target and the entropy loss read ``log pi`` stopped.
        """
        cfg, sg = self.cfg, jax.lax.stop_gradient
        actor, critic, log_alpha = trained
        obs, actions, rewards, dones, truncs, next_obs = batch
        alpha = sg(jnp.exp(log_alpha))
        mean, log_std = self.policy.distribution(actor, obs)
        noise = jax.random.normal(key, mean.shape, jnp.float32)
        pi_action, log_pi = squashed_sample(mean, log_std, noise, cfg.tanh_eps)

        # ---- Q: 0.5 (Q_i(s, a) - (r + gamma (1 - d) V'(s')))^2, truncations bootstrap V'(s).
        q1 = self.q.apply({"params": critic["q1"]}, obs, actions)
        q2 = self.q.apply({"params": critic["q2"]}, obs, actions)
        v_next = self.v.apply({"params": target_value}, next_obs)
        v_self = self.v.apply({"params": target_value}, obs)
        trunc = dones * truncs
        bootstrap = jnp.where(trunc > 0, v_self, v_next) * (1.0 - dones + trunc)
        target = sg(rewards * hp.extrinsic_strength + hp.gamma * bootstrap)
        q1_loss = 0.5 * jnp.mean(jnp.square(q1 - target))
        q2_loss = 0.5 * jnp.mean(jnp.square(q2 - target))

        # ---- V: 0.5 (V(s) - (min_i Q_i(s, a~pi) - alpha log pi))^2.
        q1_pi = self.q.apply({"params": sg(params["q1"])}, obs, pi_action)
        q2_pi = self.q.apply({"params": sg(params["q2"])}, obs, pi_action)
        v = self.v.apply({"params": critic["value"]}, obs)
        v_loss = 0.5 * jnp.mean(jnp.square(v - sg(jnp.minimum(q1_pi, q2_pi) - alpha * log_pi)))

        # ---- policy: alpha log pi - Q_1(s, a~pi); entropy coefficient towards -A.
        policy_loss = jnp.mean(alpha * log_pi - q1_pi)
        target_entropy = -cfg.target_entropy_scale * self.action_size
        ent_loss = -jnp.mean(log_alpha * sg(log_pi + target_entropy))
        metrics = {
            "losses/q1": q1_loss,
            "losses/q2": q2_loss,
            "losses/value": v_loss,
            "losses/policy": policy_loss,
            "losses/entropy_coef_loss": ent_loss,
            "policy/entropy_coef": alpha,
            "policy/entropy": -jnp.mean(log_pi),
            "policy/q_mean": jnp.mean(q1),
        }
        return policy_loss + q1_loss + q2_loss + v_loss + ent_loss, metrics

    def _gradient_step(self, runner: SACRunner, key: jax.Array, lr, hp) -> tuple[SACRunner, dict]:
        cfg = self.cfg
        k_batch, k_pi = jax.random.split(key)
        batch = self._sample(runner.buffer, k_batch)
        p = runner.params
        critic = {k: p[k] for k in ("q1", "q2", "value")}
        trained = (p["actor"], critic, runner.log_ent_coef)
        (g_actor, g_critic, g_alpha), metrics = jax.grad(self.losses, has_aux=True)(
            trained, p, runner.target_value, batch, k_pi, hp
        )
        actor, opt_policy = adam_update(g_actor, runner.opt_policy, p["actor"], lr, cfg.adam)
        critic, opt_critic = adam_update(g_critic, runner.opt_critic, critic, lr, cfg.adam)
        log_alpha, opt_entropy = adam_update(
            g_alpha, runner.opt_entropy, runner.log_ent_coef, lr, cfg.adam
        )
        target = jax.tree_util.tree_map(
            lambda t, s: (1.0 - hp.tau) * t + hp.tau * s, runner.target_value, critic["value"]
        )
        # Learning waits until the buffer holds enough transitions (ML-Agents' buffer_init_steps
        # and its "buffer larger than a batch" rule). Only the learned fields are selected: the
        # buffer and the envs are left alone (a select over them would copy them every step).
        stored = (runner.buffer.size - 1) * cfg.num_envs
        ready = stored >= max(cfg.batch_size, cfg.buffer_init_steps)
        new = ({"actor": actor, **critic}, target, log_alpha, opt_policy, opt_critic, opt_entropy)
        old = (
            p,
            runner.target_value,
            runner.log_ent_coef,
            runner.opt_policy,
            runner.opt_critic,
            runner.opt_entropy,
        )
        new = jax.tree_util.tree_map(lambda n, o: jnp.where(ready, n, o), new, old)
        metrics["sac/learning"] = ready.astype(jnp.float32)
        params, target, log_alpha, opt_policy, opt_critic, opt_entropy = new
        return runner.replace(
            params=params,
            target_value=target,
            log_ent_coef=log_alpha,
            opt_policy=opt_policy,
            opt_critic=opt_critic,
            opt_entropy=opt_entropy,
        ), metrics

    def update(self, runner: SACRunner, hp: SACHParams) -> tuple[SACRunner, Metrics]:
        """One cycle: T env steps into the buffer, then ``cfg.gradient_steps`` gradient steps."""
        cfg = self.cfg
        hp = hp.as_arrays()
        # alpha starts at init_entcoef: the first update sets it (a traced hyperparameter).
        log_alpha = jnp.where(
            runner.update_step == 0, jnp.log(hp.init_entcoef), runner.log_ent_coef
        )
        runner = runner.replace(log_ent_coef=log_alpha)
        rng, k_collect, k_learn = jax.random.split(runner.rng, 3)
        env_state, buffer, metrics = self._collect(
            runner.params, runner.env_state, runner.buffer, k_collect
        )
        runner = runner.replace(env_state=env_state, buffer=buffer)
        env_steps = (runner.update_step + 1).astype(jnp.float32) * cfg.samples_per_update
        if cfg.schedule == "linear":
            lr = linear_decay(hp.learning_rate, hp.learning_rate_final, env_steps, cfg.total_steps)
        else:
            lr = hp.learning_rate

        # ============================ GRADIENT STEPS ============================
        runner, aux = jax.lax.scan(
            lambda r, k: self._gradient_step(r, k, lr, hp),
            runner,
            jax.random.split(k_learn, cfg.gradient_steps),
        )
        metrics.update({k: jnp.mean(v) for k, v in aux.items()})
        metrics["policy/learning_rate"] = lr
        metrics["env_steps"] = env_steps
        metrics["sac/buffer_transitions"] = (runner.buffer.size * cfg.num_envs).astype(jnp.float32)
        return runner.replace(rng=rng, update_step=runner.update_step + 1), metrics

    # ------------------------------------------------------------------------------------------
    # Many updates and the compiled entry points
    # ------------------------------------------------------------------------------------------

    def run(self, runner: SACRunner, hp: SACHParams, num_updates: int):
        return jax.lax.scan(lambda r, _: self.update(r, hp), runner, None, length=num_updates)

    def train(self, rng: jax.Array, hp: SACHParams):
        return self.run(self.init(rng), hp, self.cfg.num_updates)

    def chunk_fn(self, num_updates: int):
        return self._chunk(num_updates, seeds=False)

    def seeds_chunk_fn(self, num_updates: int):
        return self._chunk(num_updates, seeds=True)

    def _chunk(self, num_updates: int, seeds: bool):
        if (num_updates, seeds) not in self._chunk_cache:
            fn = functools.partial(self.run, num_updates=num_updates)
            if seeds:
                fn = jax.vmap(fn, in_axes=(0, None))
            self._chunk_cache[num_updates, seeds] = hoisted_jit(fn)
        return self._chunk_cache[num_updates, seeds]

    def policy_action(self, params: dict, obs) -> jax.Array:
        """The deterministic env action ``tanh(mean)`` of a batch of observations (evaluation)."""
        return self.policy.act(params["actor"], as_obs_dict(obs), None, deterministic=True)
