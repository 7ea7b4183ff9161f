"""The Gymnasium path of :func:`~dmlac_jax.train`: environments step on the host, and the same
jitted, seed-vmapped agent functions as the pure-JAX loop (``act_step``, ``learn_step``) run on
the device: one fused call per environment step (learn from it, act for the next), and an
extra act call after every chunk end."""

from __future__ import annotations

import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax import checkpoint as ckpt
from dmlac_jax.config import Config
from dmlac_jax.replay import Transition
from dmlac_jax.sweep import Sweep, describe_member
from dmlac_jax.training.compile import compiler_options, matmul_precision
from dmlac_jax.training.recorder import Recorder, nonfinite_env_message
from dmlac_jax.training.sharding import devices_of, fetch, seed_placement, seed_sharding
from dmlac_jax.training.setup import (
    build_gym_env, check_eval_env, gym_env_seeds, init_learner, learner_keys, make_components, validate_env_spec)
from dmlac_jax.training.state import EnvironmentFailed, TrainResult
from dmlac_jax.training.step import act_step, learn_then_act


def train_gymnasium(config: Config, init: TrainResult | None, *, checkpoint_dir: str | None,
                    resume: bool, sweep: Sweep | None = None) -> TrainResult:
    """Train on the Gymnasium env ``config.env``; seed ``i`` steps env ``i`` seeded ``seed + i``
    (a sweep's member ``i``: ``seed + i % seeds_per_point``; every env ``seed`` under
    ``seeding="thesis"``).

    A resumed run restores the learners (agent, replay, exploration, RNG) and the logs; the
    Gymnasium environments themselves are restarted from a new episode.
    """
    envs = [build_gym_env(config, seed=s) for s in gym_env_seeds(config, sweep)]
    try:
        return _train(config, init, envs, checkpoint_dir, resume, sweep)
    finally:
        for env in envs:
            env.close()


def _train(config: Config, init: TrainResult | None, envs: list, checkpoint_dir: str | None,
           resume: bool, sweep: Sweep | None) -> TrainResult:
    spec = envs[0].spec
    validate_env_spec(config, spec.obs_dim, spec.action_low, spec.action_high, init)
    check_eval_env(config, spec.obs_dim, spec.action_dim)
    parts = make_components(config, spec.obs_dim, spec.action_low, spec.action_high)

    keys = learner_keys(config, sweep)
    hypers = sweep.member_hypers(sweep.seeds_per_point(config.num_seeds)) if sweep else {}
    sharding = seed_sharding(config)
    t_init = time.perf_counter()  # the initial-learner program compiles agent.init
    if init is None:
        learners = jax.jit(jax.vmap(lambda k, h: init_learner(parts, k, hypers=h)),
                           **seed_placement(sharding))(keys, hypers)
    else:
        learners = jax.jit(jax.vmap(lambda k, a: init_learner(parts, k, a)),
                           **seed_placement(sharding))(keys, init.agent)
    jax.block_until_ready(learners)
    init_seconds = time.perf_counter() - t_init

    t_done, saved_logs = 0, None
    if checkpoint_dir is not None and resume and ckpt.exists(checkpoint_dir):
        learners, t_done, saved_logs = ckpt.load(checkpoint_dir, config, learners, sweep)
        learners = jax.device_put(learners, sharding) if sharding is not None else learners
        # The environments restart an episode, so the exploration noise restarts too.
        learners = learners.replace(explore=jax.vmap(parts.exploration.reset, in_axes=(0, None))(
            learners.explore, jnp.bool_(True)))

    # Donated: both return the whole learner, which must not be copied at every step. Between
    # chunk ends one fused call per step learns from the step and picks the next action. With
    # several devices the seeds' shards run concurrently.
    act = jax.jit(jax.vmap(partial(act_step, parts), in_axes=(0, 0, None)), donate_argnums=(0,),
                  **seed_placement(sharding, seeded_args=2))
    learn_act = jax.jit(jax.vmap(partial(learn_then_act, parts), in_axes=(0, 0, 0, 0, None)),
                        donate_argnums=(0,), **seed_placement(sharding, seeded_args=4))

    obs = np.stack([_checked(config, 0, i, env.reset, sweep) for i, env in enumerate(envs)])
    episode_return = np.zeros(config.num_seeds)
    episode_length = np.zeros(config.num_seeds, np.int64)

    t_compile = time.perf_counter()
    options = compiler_options(config)
    example = Transition(obs, np.zeros((config.num_seeds, spec.action_dim), np.float32),
                         np.zeros(config.num_seeds, np.float32), obs, np.zeros(config.num_seeds, bool))
    with matmul_precision(config):
        act_lowered = act.lower(learners, obs, jnp.int32(0))
        learn_act_lowered = learn_act.lower(learners, example, np.zeros(config.num_seeds, bool), obs,
                                            jnp.int32(0))
    act_c = act_lowered.compile(compiler_options=options)
    learn_act_c = learn_act_lowered.compile(compiler_options=options)
    compile_seconds = init_seconds + time.perf_counter() - t_compile

    run_seconds, chunk_start = 0.0, t_done
    pending: list = []
    actions = None  # the next step's actions, when the last call picked them
    t_start = time.perf_counter()
    with Recorder(parts, checkpoint_dir, t_done, saved_logs, sweep) as recorder:
        for t in range(t_done, config.total_steps):
            if actions is None:
                actions, learners = act_c(learners, obs, jnp.int32(t))
            actions = np.asarray(actions)
            steps = [_checked(config, t, i, lambda: env.step(a), sweep) for i, (env, a) in enumerate(zip(envs, actions))]
            next_obs = np.stack([s.obs for s in steps]).astype(np.float32)
            reward = np.array([s.reward for s in steps], np.float32)
            terminated = np.array([s.terminated for s in steps], bool)
            truncated = np.array([s.truncated for s in steps], bool)
            _check_finite_step(config, t, obs, actions, next_obs, reward, sweep)
            done = terminated | truncated
            transition = Transition(obs, actions, reward, next_obs, terminated)
            obs = next_obs.copy()
            for i in np.flatnonzero(done):
                obs[i] = _checked(config, t, i, envs[i].reset, sweep)

            learners, updated, metrics, actions, (explore, key) = learn_act_c(
                learners, transition, done, obs, jnp.int32(t))
            last = t + 1 == config.total_steps
            due = (t + 1) % config.eval_every == 0 if config.eval_every else False
            chunk_end = (t + 1 - chunk_start) == config.chunk_size or last or due
            if chunk_end:  # the checkpoint holds the learner after learning; the next step acts anew
                actions = None
            else:
                learners = learners.replace(explore=explore, key=key)

            episode_return += reward
            episode_length += 1
            pending.append({"reward": reward, "terminated": terminated, "truncated": truncated,
                            "episode_return": np.where(done, episode_return, 0.0),
                            "episode_length": episode_length.copy(), "updated": updated,
                            **{f"metric/{k}": v for k, v in metrics.items()}})
            episode_return[done] = 0.0
            episode_length[done] = 0

            if chunk_end:
                chunk = {k: np.stack([np.asarray(p[k]) for p in pending], axis=1) for k in pending[0]}
                run_seconds += time.perf_counter() - t_start
                recorder.record(chunk, t + 1 - chunk_start, t + 1, learners.agent, lambda: fetch(learners))
                pending, chunk_start, t_start = [], t + 1, time.perf_counter()
    return recorder.result(learners, compile_seconds, run_seconds, spec.action_low, spec.action_high,
                           steps_run=config.total_steps - t_done,
                           devices=devices_of(sharding))


def _checked(config: Config, t: int, seed: int, call, sweep: Sweep | None = None):
    """``call()`` (an env's reset or step); an exception from it becomes :class:`EnvironmentFailed`
    naming the step and the seed."""
    try:
        return call()
    except Exception as e:  # noqa: BLE001 — any env error stops the run with one clear line
        raise EnvironmentFailed(f"environment {config.env!r} raised at step {t} of "
                                f"{describe_member(config, seed, sweep)}: {type(e).__name__}: {e}; the last good "
                                "checkpoint (if a checkpoint_dir was given) is kept") from e


def _check_finite_step(config: Config, t: int, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray,
                       reward: np.ndarray, sweep: Sweep | None = None) -> None:
    """:class:`EnvironmentFailed` if a seed's env answered a finite observation and action with
    NaN/inf (a non-finite action is a diverged learner's, which the end of the chunk reports)."""
    finite_input = np.isfinite(actions).all(axis=1) & np.isfinite(obs).all(axis=1)
    ok = (np.isfinite(reward) & np.isfinite(next_obs).all(axis=1)) | ~finite_input
    if not ok.all():
        raise EnvironmentFailed(nonfinite_env_message(config, t, int(np.flatnonzero(~ok)[0]), sweep))
