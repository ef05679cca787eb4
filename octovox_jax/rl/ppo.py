"""Pure-JAX PPO with ML-Agents' settings: rollout, GAE and minibatch epochs under one jit.

B batched envs step in lockstep, so one update collects a ``[T, B]`` rollout: every column is one
ML-Agents trajectory chunk of ``rollout_length`` T (``time_horizon``, 64), cut by episode ends and
bootstrapped at its end; the update buffer holds T x B samples and is split into minibatches of
``minibatch_size`` (``batch_size``, 1024) for ``num_epochs`` (3) passes. docs/ml-agents.md maps
every ML-Agents setting to these fields (buffer size, decays, action clipping, truncation).

Image observations are stored as ``image_dtype`` (uint8 by default, a quarter of float32's
memory); the policy acts on the decoded stored image, so the behaviour policy and the learner see
the same input and the first epoch's ratio is exactly 1.

Phases (banner comments below): ROLLOUT (scan over T env steps) -> REWARDS AND GAE (curiosity
reward, per-signal GAE, advantage mean over signals and standardization) -> EPOCHS (scan) ->
MINIBATCHES (scan). ``PPOTrainer.update`` is one such cycle; ``run`` scans it; ``train`` is
``init`` + ``run`` over the whole budget. All are pure and can be jitted and vmapped over seeds and
traced hyperparameters (``PPOHParams``); ``seeds_chunk_fn`` is the compiled seed-vmapped form the
command line uses for ``--num-seeds``. With a ``mesh`` the env batch is split across the devices
of its ``data`` axis (``shard_map``), parameters are replicated and gradients averaged (``pmean``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from octovox_jax.api import step_report
from octovox_jax.hoist import hoisted_jit
from octovox_jax.rl import acting
from octovox_jax.rl.gae import compute_gae, normalize_advantages
from octovox_jax.rl.icm import ICM, ICMConfig, icm_loss, intrinsic_rewards
from octovox_jax.rl.losses import (
    clipped_surrogate_loss,
    clipped_value_loss,
    gaussian_entropy,
    gaussian_log_prob,
)
from octovox_jax.rl.networks import ActorCritic, NetworkConfig, example_obs
from octovox_jax.rl.optim import (
    SCHEDULES,
    AdamConfig,
    AdamState,
    adam_init,
    adam_update,
    clip_by_global_norm,
    linear_decay,
)
from octovox_jax.rl.storage import (
    IMAGE_DTYPES,
    as_obs_dict,
    decode_obs,
    encode_obs,
    quantize_obs,
)

Metrics = dict[str, jax.Array]


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static PPO settings (everything that sets a shape or a code path).

    Defaults are the thesis' (run63++100.yaml, thesis Appendix A.6.3); docs/ml-agents.md maps
    them to ML-Agents' settings.
    """

    num_envs: int = 2048  # B: envs stepped in lockstep (over all devices)
    rollout_length: int = 64  # T: env steps per env per update (ML-Agents time_horizon)
    minibatch_size: int = 1024  # samples per gradient step (ML-Agents batch_size)
    num_epochs: int = 3  # passes over each update buffer (ML-Agents num_epoch)
    total_steps: int = 30_000_000  # env steps summed over envs (ML-Agents max_steps)
    schedule: str = "linear"  # lr, beta and epsilon schedule: "linear" or "constant"
    network: NetworkConfig = NetworkConfig()
    use_icm: bool = False  # add the curiosity reward signal (agents with "pathak")
    icm: ICMConfig = ICMConfig()
    per_dim_ratio: bool = True  # ML-Agents' per-action-dimension ratio clipping
    action_clip: float = 3.0  # env action = clip(a, -c, c) / c (ML-Agents: 3)
    normalize_advantages: bool = True  # ML-Agents standardizes over the update buffer
    adam: AdamConfig = AdamConfig()
    # Rollout-buffer dtype of image observations (uint8 needs values in [0, 1]; see the module
    # docstring); vector observations stay float32.
    image_dtype: str = "uint8"

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ValueError(f"unknown schedule {self.schedule!r}; valid: {', '.join(SCHEDULES)}")
        if self.image_dtype not in IMAGE_DTYPES:
            valid = ", ".join(IMAGE_DTYPES)
            raise ValueError(f"unknown image_dtype {self.image_dtype!r}; valid: {valid}")
        for name in ("num_envs", "rollout_length", "minibatch_size", "num_epochs", "total_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.samples_per_update % self.minibatch_size:
            raise ValueError(
                f"minibatch_size {self.minibatch_size} must divide rollout_length x num_envs = "
                f"{self.samples_per_update}"
            )

    @property
    def samples_per_update(self) -> int:
        """T x B experiences per update (ML-Agents' buffer)."""
        return self.rollout_length * self.num_envs

    @property
    def num_minibatches(self) -> int:
        return self.samples_per_update // self.minibatch_size

    @property
    def num_updates(self) -> int:
        """Updates that fit into ``total_steps`` (at least one)."""
        return max(1, self.total_steps // self.samples_per_update)

    @property
    def num_value_heads(self) -> int:
        return 2 if self.use_icm else 1


def rollout_length_for_buffer(buffer_size: int, num_envs: int) -> int:
    """The rollout length that keeps ML-Agents' ``buffer_size`` experiences per update."""
    return max(1, round(buffer_size / num_envs))


@struct.dataclass
class PPOHParams:
    """Traced hyperparameters (each a f32[] leaf; stack them to vmap over settings)."""

    learning_rate: Any = 3e-4
    learning_rate_final: Any = 1e-10  # ML-Agents' decay floor
    entropy_coef: Any = 0.01  # beta (thesis; ML-Agents' default is 5e-3)
    entropy_coef_final: Any = 1e-5
    clip_eps: Any = 0.2  # epsilon, policy and value clip
    clip_eps_final: Any = 0.1
    gamma: Any = 0.99  # extrinsic reward signal
    gae_lambda: Any = 0.95
    value_coef: Any = 0.5
    max_grad_norm: Any = float("inf")  # ML-Agents' PPO does not clip gradients
    icm_strength: Any = 0.02
    icm_learning_rate: Any = 3e-4
    icm_gamma: Any = 0.99
    extrinsic_strength: Any = 1.0  # ML-Agents' reward_signals.extrinsic.strength

    def as_arrays(self) -> PPOHParams:
        """Every leaf as a f32 array (one dtype for every call, so one compilation)."""
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), self)


def stack_hparams(hps: list[PPOHParams]) -> PPOHParams:
    """Stack settings along a new leading axis, for ``jax.vmap(trainer.train)``."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[h.as_arrays() for h in hps])


@struct.dataclass
class RunnerState:
    """Everything the training loop carries; enough to continue a run exactly."""

    params: dict  # {"actor", "critic"} parameter trees
    opt_state: AdamState  # policy/critic Adam moments
    icm_params: dict  # ICM parameters ({} without ICM)
    icm_opt_state: AdamState  # ICM Adam moments
    env_state: State  # batched env state, leaves [B_local, ...]
    rng: jax.Array  # u32[2]
    update_step: jax.Array  # i32[] updates done so far


@struct.dataclass
class Rollout:
    """One update's experiences."""

    obs: dict  # [T + 1, B, ...] per key (images as image_dtype); [T]: after the last step
    actions: jax.Array  # f32[T, B, A] unclipped Gaussian samples
    log_probs: jax.Array  # f32[T, B, A] per-dimension log-probs of the behaviour policy
    values: jax.Array  # f32[T, B, S] value estimates (S heads)
    rewards: jax.Array  # f32[T, B] the env's rewards (extrinsic_strength is applied in GAE)
    dones: jax.Array  # f32[T, B]
    truncations: jax.Array  # f32[T, B]
    final_values: jax.Array | None  # f32[T, B, S] value of a truncated episode's final obs


@struct.dataclass
class Batch:
    """Flattened training samples (N = T x B, or a minibatch of them)."""

    obs: dict  # [N, ...] (stored dtypes in the whole buffer, f32 in a minibatch)
    next_obs: dict  # f32[N, ...] (ICM only)
    actions: jax.Array  # f32[N, A]
    log_probs: jax.Array  # f32[N, A]
    values: jax.Array  # f32[N, S]
    returns: jax.Array  # f32[N, S]
    advantages: jax.Array  # f32[N]
    valid: jax.Array  # f32[N] 1 where next_obs follows obs within an episode


class PPOTrainer:
    """PPO over a batched auto-resetting Brax-API env (see the module docstring).

    Pure entry points (jit/vmap them yourself): ``init(rng)``, ``update(runner, hp)``,
    ``run(runner, hp, n)``, ``train(rng, hp)``. Compiled entry points, sharded over ``mesh`` when
    one is given: ``init_fn``, ``step_fn`` (one update), ``chunk_fn(n)`` (n updates), ``train_fn``;
    over a leading seed axis (S runs in one program, shared hyperparameters): ``seeds_init_fn``
    (keys u32[S, 2]) and ``seeds_chunk_fn(n)`` (metrics f32[S, n]).
    """

    def __init__(self, env: Env, cfg: PPOConfig, mesh: Mesh | None = None, axis_name: str = "data"):
        self.env = env
        self.cfg = cfg
        self.mesh = mesh
        self.axis_name = axis_name if mesh is not None else None
        self.num_devices = 1 if mesh is None else mesh.shape[axis_name]
        if cfg.num_envs % self.num_devices or cfg.minibatch_size % self.num_devices:
            raise ValueError(
                f"num_envs {cfg.num_envs} and minibatch_size {cfg.minibatch_size} must be "
                f"divisible by the {self.num_devices} devices of the mesh"
            )
        self.local_envs = cfg.num_envs // self.num_devices
        self.local_minibatch = cfg.minibatch_size // self.num_devices
        self.action_size = int(env.action_size)
        self.ac = ActorCritic(cfg.network, self.action_size, cfg.num_value_heads)
        self.icm = ICM(cfg.icm, self.action_size) if cfg.use_icm else None
        self._chunk_cache: dict[tuple[int, bool], Any] = {}
        spec = self._runner_spec()
        self.init_fn = self._jit(self._sharded(self.init, (P(),), spec))
        self.seeds_init_fn = self._jit(
            self._sharded(jax.vmap(self.init), (P(),), self._runner_spec(seeds=True))
        )
        self.step_fn = self._jit(self._sharded(self.update, (spec, P()), (spec, P())))
        self.train_fn = self._jit(self._sharded(self.train, (P(), P()), (spec, P())))

    # ------------------------------------------------------------------------------------------
    # Device plumbing
    # ------------------------------------------------------------------------------------------

    def _runner_spec(self, seeds: bool = False) -> RunnerState:
        """Partition specs (a prefix tree): envs split over the data axis, the rest replicated.

        With ``seeds`` every leaf leads with a seed axis, so the env axis is the second one.
        """
        data = P() if self.mesh is None else P(None, self.axis_name) if seeds else P(self.axis_name)
        return RunnerState(
            params=P(),
            opt_state=P(),
            icm_params=P(),
            icm_opt_state=P(),
            env_state=data,
            rng=P(),
            update_step=P(),
        )

    def _jit(self, fn):
        """On one device, jit with the env's scene bank as arguments, not program constants
        (``hoist.hoisted_jit``); over a mesh, plain jit (the bank is then replicated as a
        constant of the sharded program)."""
        return hoisted_jit(fn) if self.mesh is None else jax.jit(fn)

    def _sharded(self, fn, in_specs, out_specs):
        if self.mesh is None:
            return fn
        return jax.shard_map(
            fn, mesh=self.mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False
        )

    def chunk_fn(self, num_updates: int):
        """Compiled ``run(runner, hp, num_updates)``: one call per chunk of a host loop."""
        return self._chunk(num_updates, seeds=False)

    def seeds_chunk_fn(self, num_updates: int):
        """Compiled ``run`` vmapped over the runner's leading seed axis (one ``hp`` for all)."""
        return self._chunk(num_updates, seeds=True)

    def _chunk(self, num_updates: int, seeds: bool):
        if (num_updates, seeds) not in self._chunk_cache:
            fn = functools.partial(self.run, num_updates=num_updates)
            if seeds:
                fn = jax.vmap(fn, in_axes=(0, None))
            spec = self._runner_spec(seeds)
            self._chunk_cache[num_updates, seeds] = self._jit(
                self._sharded(fn, (spec, P()), (spec, P()))
            )
        return self._chunk_cache[num_updates, seeds]

    def _pmean(self, x):
        return x if self.axis_name is None else jax.lax.pmean(x, self.axis_name)

    def _psum(self, x):
        return x if self.axis_name is None else jax.lax.psum(x, self.axis_name)

    def _device_index(self) -> jax.Array:
        if self.axis_name is None:
            return jnp.zeros((), jnp.int32)
        return jax.lax.axis_index(self.axis_name)

    def _local_slice(self, x: jax.Array) -> jax.Array:
        """This device's rows of an array computed for all ``num_envs`` envs."""
        if self.axis_name is None:
            return x
        start = self._device_index() * self.local_envs
        return jax.lax.dynamic_slice_in_dim(x, start, self.local_envs, axis=0)

    # ------------------------------------------------------------------------------------------
    # Init
    # ------------------------------------------------------------------------------------------

    def init(self, rng: jax.Array) -> RunnerState:
        """Fresh parameters, optimizer states and envs from one key (u32[2])."""
        k_params, k_icm, k_env, k_run = jax.random.split(rng, 4)
        obs0 = example_obs(self.env.observation_size, 1)
        params = self.ac.init(k_params, obs0)
        icm_params = {}
        if self.icm is not None:
            a0 = jnp.zeros((1, self.action_size), jnp.float32)
            icm_params = self.icm.init(k_icm, obs0, obs0, a0)["params"]
        # One key per env over the whole batch, so a sharded run resets the same envs.
        env_keys = self._local_slice(jax.random.split(k_env, self.cfg.num_envs))
        env_state = self.env.reset(env_keys)
        return RunnerState(
            params=params,
            opt_state=adam_init(params),
            icm_params=icm_params,
            icm_opt_state=adam_init(icm_params),
            env_state=env_state,
            rng=k_run,
            update_step=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------------------------------
    # One update: ROLLOUT -> REWARDS AND GAE -> EPOCHS -> MINIBATCHES -> metrics
    # ------------------------------------------------------------------------------------------

    @property
    def policy(self) -> acting.GaussianPolicy:
        """The acting policy (its parameters are ``params["actor"]``)."""
        return acting.GaussianPolicy(self.ac.actor, self.cfg.action_clip)

    def _rollout(
        self, params: dict, env_state: State, key: jax.Array
    ) -> tuple[State, Rollout, Metrics]:
        cfg, ac, policy = self.cfg, self.ac, self.policy

        def act(obs, step_key):
            with jax.named_scope("policy"):
                stored = encode_obs(as_obs_dict(obs), cfg.image_dtype)
                seen = decode_obs(stored)  # the policy acts on what the buffer keeps
                noise = self._local_slice(
                    jax.random.normal(step_key, (cfg.num_envs, self.action_size), jnp.float32)
                )
                if ac.cfg.fuse_bodies:
                    mean, log_std, value = ac.policy_and_value(params, seen)
                    env_action, action, log_prob = policy.sample_from(mean, log_std, noise)
                    return env_action, (stored, action, log_prob, value)
                env_action, action, log_prob = policy.sample(params["actor"], seen, noise)
                return env_action, (stored, action, log_prob, ac.value(params, seen))

        def observe(carry, tr: acting.Transition):
            nxt = tr.next_state
            end = step_report(nxt)
            final_value = None
            if end.final_obs is not None:
                # The truncation bootstrap V(s_T) from the env's pre-reset observation.
                final_value = ac.value(params, quantize_obs(end.final_obs, cfg.image_dtype))
            stored, action, log_prob, value = tr.extras
            out = (
                stored,
                action,
                log_prob,
                value,
                nxt.reward,
                nxt.done,
                end.truncation,
                final_value,
            )
            return carry, (out, acting.step_stats(nxt))

        # ================================ ROLLOUT ================================
        env_state, _, (out, stats) = acting.unroll(
            self.env, env_state, act, key, cfg.rollout_length, observe
        )
        obs, actions, log_probs, values, rewards, dones, truncations, final_values = out
        last_obs = encode_obs(as_obs_dict(env_state.obs), cfg.image_dtype)
        obs_seq = jax.tree_util.tree_map(
            lambda seq, last: jnp.concatenate([seq, last[None]], axis=0), obs, last_obs
        )
        rollout = Rollout(
            obs_seq, actions, log_probs, values, rewards, dones, truncations, final_values
        )
        metrics = acting.rollout_metrics(stats, rewards, self._psum, self._pmean)
        return env_state, rollout, metrics

    def _schedules(self, update_step: jax.Array, hp: PPOHParams):
        """``(env_steps, lr, beta, clip_eps)`` at the env-step count after this update's rollout
        (ML-Agents' get_current_step)."""
        cfg = self.cfg
        env_steps = (update_step + 1).astype(jnp.float32) * cfg.samples_per_update
        if cfg.schedule == "linear":
            lr = linear_decay(hp.learning_rate, hp.learning_rate_final, env_steps, cfg.total_steps)
            beta = linear_decay(hp.entropy_coef, hp.entropy_coef_final, env_steps, cfg.total_steps)
            clip_eps = linear_decay(hp.clip_eps, hp.clip_eps_final, env_steps, cfg.total_steps)
        else:
            lr, beta, clip_eps = hp.learning_rate, hp.entropy_coef, hp.clip_eps
        return env_steps, lr, beta, clip_eps

    def _advantages(
        self, runner: RunnerState, ro: Rollout, hp: PPOHParams, metrics: Metrics
    ) -> tuple[jax.Array, jax.Array]:
        """Per-signal GAE (extrinsic, and curiosity with the ICM), their mean, standardized.

        Returns:
            ``(advantage f32[T, B], returns f32[T, B, S])``; adds ``icm/reward_mean`` to
            ``metrics`` with the ICM.
        """
        cfg, ac = self.cfg, self.ac
        # =========================== REWARDS AND GAE ===========================
        last_obs = decode_obs(jax.tree_util.tree_map(lambda x: x[-1], ro.obs))
        last_values = ac.value(runner.params, last_obs)  # [B, S]
        final = ro.final_values  # None: V(s_{T-1}) stands in for V(s_T) (rl.gae)
        adv, ret = compute_gae(
            ro.rewards * hp.extrinsic_strength,
            ro.values[..., 0],
            ro.dones,
            ro.truncations,
            last_values[:, 0],
            hp.gamma,
            hp.gae_lambda,
            truncation_values=None if final is None else final[..., 0],
        )
        advantages, returns = [adv], [ret]
        if self.icm is not None:
            # No curiosity before the ICM has been trained once (ML-Agents' _has_updated_once),
            # none across an auto-reset.
            trained = (runner.update_step > 0).astype(jnp.float32)
            with jax.named_scope("icm"):
                r_int = intrinsic_rewards(
                    self.icm, runner.icm_params, ro.obs, ro.actions, hp.icm_strength
                )
            r_int = r_int * (1.0 - ro.dones) * trained
            # ignore_done: every episode end bootstraps the curiosity value like a truncation.
            adv_i, ret_i = compute_gae(
                r_int,
                ro.values[..., 1],
                ro.dones,
                jnp.ones_like(ro.dones),
                last_values[:, 1],
                hp.icm_gamma,
                hp.gae_lambda,
                truncation_values=None if final is None else final[..., 1],
            )
            advantages.append(adv_i)
            returns.append(ret_i)
            metrics["icm/reward_mean"] = self._pmean(jnp.mean(r_int))
        # ML-Agents' global advantage: the mean over reward signals.
        advantage = jnp.mean(jnp.stack(advantages), axis=0)
        if cfg.normalize_advantages:
            advantage = normalize_advantages(advantage, self.axis_name)
        return advantage, jnp.stack(returns, axis=-1)

    def _batch(self, ro: Rollout, advantage: jax.Array, returns: jax.Array) -> Batch:
        """The update buffer, flattened to N = T x B_local samples."""
        n_local = self.cfg.rollout_length * self.local_envs

        def flat(x):
            return x.reshape((n_local,) + x.shape[2:])

        return Batch(
            # [(T + 1) * B, ...]: sample i's observation, and at i + B the one after its action.
            obs=jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), ro.obs),
            next_obs={},  # gathered from obs at i + B
            actions=flat(ro.actions),
            log_probs=flat(ro.log_probs),
            values=flat(ro.values),
            returns=flat(returns),
            advantages=flat(advantage),
            valid=flat(1.0 - ro.dones),
        )

    def _gather(self, data: Batch, idx: jax.Array) -> Batch:
        """Minibatch ``idx`` i32[M] of the update buffer, observations decoded to f32."""

        def take(x, i):
            return jnp.take(x, i, axis=0)

        return Batch(
            obs=decode_obs(jax.tree_util.tree_map(lambda x: take(x, idx), data.obs)),
            next_obs=decode_obs(
                jax.tree_util.tree_map(lambda x: take(x, idx + self.local_envs), data.obs)
            )
            if self.icm is not None
            else {},
            actions=take(data.actions, idx),
            log_probs=take(data.log_probs, idx),
            values=take(data.values, idx),
            returns=take(data.returns, idx),
            advantages=take(data.advantages, idx),
            valid=take(data.valid, idx),
        )

    def _minibatch_step(self, carry, mb: Batch, lr, beta, clip_eps, hp: PPOHParams):
        """One gradient step of the policy and critic (and of the ICM) on minibatch ``mb``."""
        cfg = self.cfg
        params, opt_state, icm_params, icm_opt_state = carry
        with jax.named_scope("ppo"):
            (_, aux), grads = jax.value_and_grad(self._ppo_loss, has_aux=True)(
                params, mb, beta, clip_eps, hp
            )
            grads = self._pmean(grads)
            grads, grad_norm = clip_by_global_norm(grads, hp.max_grad_norm)
            params, opt_state = adam_update(grads, opt_state, params, lr, cfg.adam)
        aux["losses/grad_norm"] = grad_norm
        if self.icm is not None:
            with jax.named_scope("icm"):
                count = self._pmean(jnp.sum(mb.valid))
                (_, (fwd, inv)), icm_grads = jax.value_and_grad(
                    functools.partial(icm_loss, self.icm), has_aux=True
                )(icm_params, mb.obs, mb.next_obs, mb.actions, mb.valid, count)
                icm_grads = self._pmean(icm_grads)
                icm_params, icm_opt_state = adam_update(
                    icm_grads, icm_opt_state, icm_params, hp.icm_learning_rate, cfg.adam
                )
                aux["icm/forward_loss"] = fwd
                aux["icm/inverse_loss"] = inv
        return (params, opt_state, icm_params, icm_opt_state), aux

    def _learn(
        self, runner: RunnerState, data: Batch, key: jax.Array, lr, beta, clip_eps, hp: PPOHParams
    ):
        """``num_epochs`` shuffled passes of minibatch steps over the update buffer ``data``.

        Returns:
            ``((params, opt_state, icm_params, icm_opt_state), aux)``, aux stacked to
            f32[num_epochs, num_minibatches] per metric.
        """
        cfg = self.cfg
        n_local = cfg.rollout_length * self.local_envs

        def minibatch(carry, idx):
            return self._minibatch_step(carry, self._gather(data, idx), lr, beta, clip_eps, hp)

        # ================================ EPOCHS ================================
        def epoch(carry, epoch_key):
            # Each device shuffles its own shard; the minibatch is the union over devices.
            k = jax.random.fold_in(epoch_key, self._device_index())
            perm = jax.random.permutation(k, n_local)
            idx = perm.reshape(cfg.num_minibatches, self.local_minibatch)
            # ============================= MINIBATCHES =============================
            return jax.lax.scan(minibatch, carry, idx)

        carry = (runner.params, runner.opt_state, runner.icm_params, runner.icm_opt_state)
        return jax.lax.scan(epoch, carry, jax.random.split(key, cfg.num_epochs))

    def _ppo_loss(self, params, batch: Batch, beta, clip_eps, hp: PPOHParams):
        if self.ac.cfg.fuse_bodies:
            mean, log_std, values = self.ac.policy_and_value(params, batch.obs)
        else:  # the value after the surrogate, in the order that trained the committed runs
            (mean, log_std), values = self.ac.policy(params, batch.obs), None
        log_probs = gaussian_log_prob(batch.actions, mean, log_std)
        policy_loss, approx_kl, clip_frac = clipped_surrogate_loss(
            log_probs, batch.log_probs, batch.advantages, clip_eps, self.cfg.per_dim_ratio
        )
        if values is None:
            values = self.ac.value(params, batch.obs)
        value_loss = clipped_value_loss(values, batch.values, batch.returns, clip_eps)
        entropy = jnp.mean(gaussian_entropy(log_std))
        loss = policy_loss + hp.value_coef * value_loss - beta * entropy
        aux = {
            "losses/policy": policy_loss,
            "losses/value": value_loss,
            "losses/entropy": entropy,
            "losses/approx_kl": approx_kl,
            "losses/clip_fraction": clip_frac,
        }
        return loss, aux

    def update(self, runner: RunnerState, hp: PPOHParams) -> tuple[RunnerState, Metrics]:
        """One PPO update: rollout, rewards and GAE, epochs of minibatch steps."""
        hp = hp.as_arrays()
        rng, k_rollout, k_learn = jax.random.split(runner.rng, 3)
        # Named scopes: a profile (benchmarks/bench_train.py --profile) groups device time by them.
        with jax.named_scope("rollout"):
            env_state, ro, metrics = self._rollout(runner.params, runner.env_state, k_rollout)
        env_steps, lr, beta, clip_eps = self._schedules(runner.update_step, hp)
        with jax.named_scope("advantages"):
            advantage, returns = self._advantages(runner, ro, hp, metrics)
            data = self._batch(ro, advantage, returns)
        with jax.named_scope("learner"):
            carry, aux = self._learn(runner, data, k_learn, lr, beta, clip_eps, hp)
        params, opt_state, icm_params, icm_opt_state = carry

        metrics.update({k: self._pmean(jnp.mean(v)) for k, v in aux.items()})
        metrics["policy/learning_rate"] = lr
        metrics["policy/beta"] = beta
        metrics["policy/epsilon"] = clip_eps
        metrics["policy/std"] = jnp.mean(jnp.exp(params["actor"]["log_std"]))
        metrics["policy/value_estimate"] = self._pmean(jnp.mean(ro.values[..., 0]))
        metrics["env_steps"] = env_steps
        new_runner = RunnerState(
            params=params,
            opt_state=opt_state,
            icm_params=icm_params,
            icm_opt_state=icm_opt_state,
            env_state=env_state,
            rng=rng,
            update_step=runner.update_step + 1,
        )
        return new_runner, metrics

    # ------------------------------------------------------------------------------------------
    # Many updates
    # ------------------------------------------------------------------------------------------

    def run(
        self, runner: RunnerState, hp: PPOHParams, num_updates: int
    ) -> tuple[RunnerState, Metrics]:
        """``num_updates`` updates in one scan; metrics stacked to f32[num_updates]."""
        return jax.lax.scan(lambda r, _: self.update(r, hp), runner, None, length=num_updates)

    def train(self, rng: jax.Array, hp: PPOHParams) -> tuple[RunnerState, Metrics]:
        """The whole run: ``init`` then ``cfg.num_updates`` updates, all in one traceable call."""
        return self.run(self.init(rng), hp, self.cfg.num_updates)


def make_trainer(env: Env, cfg: PPOConfig, mesh: Mesh | None = None) -> PPOTrainer:
    """Build a ``PPOTrainer`` (optionally data-parallel over ``mesh``'s ``data`` axis)."""
    return PPOTrainer(env, cfg, mesh)


def make_train(env: Env, cfg: PPOConfig):
    """PureJaxRL-style entry point: ``train(rng, hparams) -> (runner_state, metrics)``.

    The returned function is pure: ``jax.jit(train)`` compiles the whole run into one program and
    ``jax.vmap(train)(rngs, stack_hparams([...]))`` trains several seeds or settings at once.
    """
    return PPOTrainer(env, cfg).train
