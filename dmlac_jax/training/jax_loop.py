"""The pure-JAX/Brax path of :func:`~dmlac_jax.train`: a chunk of ``chunk_size`` steps is one
jitted ``lax.scan``, ``vmap``-ed over seeds and sharded over devices; the host only records
between chunks."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from dmlac_jax import checkpoint as ckpt
from dmlac_jax.config import Config
from dmlac_jax.sweep import Sweep
from dmlac_jax.training.compile import compiled_chunk_runner
from dmlac_jax.training.recorder import Recorder, flatten_log
from dmlac_jax.training.setup import (
    build_env, check_eval_env, init_loop_state, make_components, seed_keys, validate_env_spec)
from dmlac_jax.training.sharding import devices_of, fetch, seed_sharding
from dmlac_jax.training.state import TrainResult


def chunk_length(config: Config) -> int:
    """Steps per compiled chunk: ``chunk_size``, at most ``total_steps`` and ``eval_every``."""
    return min(config.chunk_size, config.total_steps, config.eval_every or config.chunk_size)


def chunk_end(config: Config, t_done: int, chunk: int) -> int:
    """Where the chunk that starts after ``t_done`` steps ends: at the next multiple of ``chunk``,
    cut short at the next evaluation (a multiple of ``eval_every``) and at ``total_steps``. A
    chunk cut short skips its remaining steps (:func:`~dmlac_jax.training.step.run_chunk`), so
    every chunk keeps one compiled shape, whatever ``eval_every`` is."""
    end = min(config.total_steps, t_done - t_done % chunk + chunk)
    if config.eval_every:
        end = min(end, t_done - t_done % config.eval_every + config.eval_every)
    return end


def train_jax(config: Config, init: TrainResult | None, *, checkpoint_dir: str | None,
              resume: bool, sweep: Sweep | None = None) -> TrainResult:
    """Train on the pure-JAX or Brax env ``config.env`` (see :func:`dmlac_jax.train`); with
    ``sweep``, ``config`` is the sweep's :meth:`~dmlac_jax.sweep.Sweep.run_config` and its seeds
    are the sweep's members."""
    env = build_env(config)
    spec = env.spec
    validate_env_spec(config, spec.obs_dim, spec.action_low, spec.action_high, init)
    check_eval_env(config, spec.obs_dim, spec.action_dim)
    parts = make_components(config, spec.obs_dim, spec.action_low, spec.action_high)

    keys = seed_keys(config, sweep)
    hypers = sweep.member_hypers(sweep.seeds_per_point(config.num_seeds)) if sweep else {}
    sharding = seed_sharding(config)
    t_init = time.perf_counter()  # the initial-state program compiles env.reset and agent.init
    if init is None:
        states = jax.jit(jax.vmap(lambda k, h: init_loop_state(parts, env, k, hypers=h)),
                         out_shardings=sharding)(keys, hypers)
    else:
        states = jax.jit(jax.vmap(lambda k, a: init_loop_state(parts, env, k, a)),
                         out_shardings=sharding)(keys, init.agent)
    jax.block_until_ready(states)
    init_seconds = time.perf_counter() - t_init

    chunk = chunk_length(config)
    t_done, saved_logs = 0, None
    if checkpoint_dir is not None and resume and ckpt.exists(checkpoint_dir):
        states, t_done, saved_logs = ckpt.load(checkpoint_dir, config, states, sweep)
        states = jax.device_put(states, sharding) if sharding is not None else states

    t_resumed = t_done
    t_compile = time.perf_counter()
    if t_done < config.total_steps:  # a finished checkpoint only restores the result
        compiled = compiled_chunk_runner(parts, env, chunk, states, sharding)
    compile_seconds = init_seconds + time.perf_counter() - t_compile

    run_seconds = 0.0
    with Recorder(parts, checkpoint_dir, t_done, saved_logs, sweep) as recorder:
        while t_done < config.total_steps:
            # Chunks end at multiples of the chunk length and where evaluations are due; a run
            # resumed between two (extended from a total that is no multiple of it, or resumed with
            # another chunk_size) first runs to the next one.
            end = chunk_end(config, t_done, chunk)
            t_start = time.perf_counter()
            new_states, log = compiled(states, jnp.int32(t_done), jnp.int32(end))
            log = flatten_log(fetch(log))
            run_seconds += time.perf_counter() - t_start
            n_valid = end - t_done
            recorder.record(log, n_valid, t_done + n_valid, new_states.learner.agent,
                            lambda: fetch(new_states))
            states, t_done = new_states, t_done + n_valid
    return recorder.result(states.learner, compile_seconds, run_seconds, spec.action_low, spec.action_high,
                           steps_run=t_done - t_resumed, devices=devices_of(sharding))
