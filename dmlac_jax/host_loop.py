"""The Gymnasium path of :func:`dmlac_jax.train`: environments step on the host, and the same
jitted, seed-vmapped agent functions as the pure-JAX loop (``act_step``, ``learn_step``) run on
the device, two calls per environment step."""

from __future__ import annotations

import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax.config import Config
from dmlac_jax.replay import Transition
from dmlac_jax.train import (
    TrainResult, _Logs, _progress, _seed_keys, _validate_env_spec, act_step, assemble_result, build_gym_env,
    check_eval_env, compiler_options, finish_chunk, init_learner, learn_step, make_components)


def train_gymnasium(config: Config, init: TrainResult | None, *, checkpoint_dir: str | None,
                    resume: bool) -> TrainResult:
    """Train on the Gymnasium env ``config.env``; seed ``i`` steps env ``i`` seeded ``seed + i``.

    A resumed run restores the learners (agent, replay, exploration, RNG) and the logs; the
    Gymnasium environments themselves are restarted from a new episode.
    """
    from dmlac_jax import checkpoint as ckpt

    envs = [build_gym_env(config, seed=config.seed + i) for i in range(config.num_seeds)]
    spec = envs[0].spec
    _validate_env_spec(config, spec.obs_dim, spec.action_low, spec.action_high, init)
    check_eval_env(config, spec.obs_dim, spec.action_dim)
    parts = make_components(config, spec.obs_dim, spec.action_low, spec.action_high)

    # The same key derivation as the pure-JAX loop: (learner key, environment key) per seed.
    learner_keys = jax.vmap(lambda k: jax.random.split(k)[0])(_seed_keys(config))
    if init is None:
        learners = jax.jit(jax.vmap(lambda k: init_learner(parts, k)))(learner_keys)
    else:
        learners = jax.jit(jax.vmap(lambda k, a: init_learner(parts, k, a)))(learner_keys, init.agent)

    t_done, logs = 0, _Logs(config.num_seeds)
    if checkpoint_dir is not None and resume and ckpt.exists(checkpoint_dir):
        learners, t_done, saved_logs = ckpt.load(checkpoint_dir, config, learners)
        logs.chunks = [saved_logs] if saved_logs else []
        # The environments restart an episode, so the exploration noise restarts too.
        learners = learners.replace(explore=jax.vmap(parts.exploration.reset, in_axes=(0, None))(
            learners.explore, jnp.bool_(True)))

    # Donated: act_step returns the whole learner, which must not be copied at every step.
    act = jax.jit(jax.vmap(partial(act_step, parts), in_axes=(0, 0, None)), donate_argnums=(0,))
    learn = jax.jit(jax.vmap(partial(learn_step, parts), in_axes=(0, 0, 0, None)), donate_argnums=(0,))

    obs = np.stack([env.reset() for env in envs])
    episode_return = np.zeros(config.num_seeds)
    episode_length = np.zeros(config.num_seeds, np.int64)

    t_compile = time.perf_counter()
    options = compiler_options(config)
    act_c = act.lower(learners, obs, jnp.int32(0)).compile(compiler_options=options)
    example = Transition(obs, np.zeros((config.num_seeds, spec.action_dim), np.float32),
                         np.zeros(config.num_seeds, np.float32), obs, np.zeros(config.num_seeds, bool))
    learn_c = learn.lower(learners, example, np.zeros(config.num_seeds, bool),
                          jnp.int32(0)).compile(compiler_options=options)
    compile_seconds = time.perf_counter() - t_compile

    bar = _progress(config, config.total_steps, t_done)
    run_seconds, chunk_start = 0.0, t_done
    pending: list = []
    t_start = time.perf_counter()
    try:
        for t in range(t_done, config.total_steps):
            actions, learners = act_c(learners, obs, jnp.int32(t))
            actions = np.asarray(actions)
            steps = [env.step(a) for env, a in zip(envs, actions)]
            next_obs = np.stack([s.obs for s in steps]).astype(np.float32)
            reward = np.array([s.reward for s in steps], np.float32)
            terminated = np.array([s.terminated for s in steps], bool)
            truncated = np.array([s.truncated for s in steps], bool)
            done = terminated | truncated
            transition = Transition(obs, actions, reward, next_obs, terminated)
            learners, updated, metrics = learn_c(learners, transition, done, jnp.int32(t))

            episode_return += reward
            episode_length += 1
            pending.append({"reward": reward, "terminated": terminated, "truncated": truncated,
                            "episode_return": np.where(done, episode_return, 0.0),
                            "episode_length": episode_length.copy(), "updated": updated,
                            **{f"metric/{k}": v for k, v in metrics.items()}})
            episode_return[done] = 0.0
            episode_length[done] = 0
            obs = next_obs.copy()
            for i in np.flatnonzero(done):
                obs[i] = envs[i].reset()

            last = t + 1 == config.total_steps
            due = (t + 1) % config.eval_every == 0 if config.eval_every else False
            if (t + 1 - chunk_start) == config.chunk_size or last or due:
                chunk = {k: np.stack([np.asarray(p[k]) for p in pending], axis=1) for k in pending[0]}
                run_seconds += time.perf_counter() - t_start
                finish_chunk(parts, logs, chunk, t + 1 - chunk_start, t + 1, learners.agent,
                             lambda: jax.device_get(learners), checkpoint_dir, bar)
                pending, chunk_start, t_start = [], t + 1, time.perf_counter()
    finally:
        if bar is not None:
            bar.close()
        for env in envs:
            env.close()
    return assemble_result(config, parts, logs.stacked(), learners, compile_seconds, run_seconds,
                           spec.action_low, spec.action_high, steps_run=config.total_steps - t_done)
