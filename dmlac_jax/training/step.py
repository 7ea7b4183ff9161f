"""The pure data path of one environment step, for one seed::

    obs -> act (policy + exploration) -> env.step -> store in replay (+ absorbing transitions)
        -> U fused updates (once t >= learning_starts) -> log

:func:`act_step` and :func:`learn_step` are what both loops call (the Gymnasium path steps its
environment on the host in between, calling them fused as :func:`learn_then_act`);
:func:`env_step` chains them around a pure-JAX environment and :func:`run_chunk` scans it over a
chunk of steps, ``vmap``-ed over seeds."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from dmlac_jax.envs import JaxEnv
from dmlac_jax.replay import ReplayState, Transition
from dmlac_jax.training.setup import Components, shared_env_reset_key, shared_env_step_key, with_hypers
from dmlac_jax.training.state import Learner, LoopState, StepLog


def act_step(parts: Components, learner: Learner, obs: jax.Array,
             t: jax.Array) -> tuple[jax.Array, Learner]:
    """The executed action ``[A]`` for ``obs [S]`` at step ``t`` (the agent's behaviour action:
    greedy, or a sample of a stochastic policy; then exploration)."""
    parts = with_hypers(parts, learner.hypers)
    shared = learner.explore.key is not None  # seeding="thesis": the same draws for every seed
    key, k_act = jax.random.split(learner.explore.key if shared else learner.key)
    behaviour = parts.agent.behaviour_action(learner.agent, obs, k_act)
    action, explore = parts.exploration.select(learner.explore, k_act, behaviour, t)
    if shared:
        return action, learner.replace(explore=explore.replace(key=key))
    return action, learner.replace(explore=explore, key=key)


def store_transition(parts: Components, agent_state: Any, replay: ReplayState, transition: Transition,
                     key: jax.Array) -> ReplayState:
    """Add the transition (at the priorities of ``config.new_priority``); after a terminal state
    DMLAC also stores K absorbing transitions ``(s_T, random a, s_T, r=0)`` (sections 2.2, 4.3) in
    its model and reward streams.

    The transition and its K absorbing rows go in as one ``add_batch`` of K + 1 rows (the absorbing
    rows valid only after a terminal state): one write per stream's sum tree per step."""
    agent, config = parts.agent, parts.config
    buffer = agent.replay_buffer
    own = agent.new_priorities(agent_state, replay, transition)
    k = config.absorbing_transitions
    if not agent.stores_absorbing or k == 0:
        return buffer.add(replay, transition, own)
    low = jnp.asarray(agent.action_low, jnp.float32)
    high = jnp.asarray(agent.action_high, jnp.float32)
    absorbing = Transition(
        obs=jnp.broadcast_to(transition.next_obs, (k,) + transition.next_obs.shape),
        action=jax.random.uniform(key, (k,) + low.shape, jnp.float32, low, high),
        reward=jnp.zeros((k,), jnp.float32),
        next_obs=jnp.broadcast_to(transition.next_obs, (k,) + transition.next_obs.shape),
        terminated=jnp.ones((k,), jnp.bool_),
    )
    rows = jax.tree.map(lambda x, a: jnp.concatenate([jnp.asarray(x, a.dtype)[None], a]), transition, absorbing)
    valid = jnp.concatenate([jnp.ones((1,), jnp.bool_), jnp.broadcast_to(transition.terminated, (k,))])
    priorities = None
    if buffer.num_streams:
        # A new transition at the running maximum leaves that maximum unchanged, so the absorbing
        # rows see the same maxima as when they were stored after it.
        first = replay.max_priority if own is None else own
        absorbing_p = agent.absorbing_priorities(replay)
        priorities = jnp.concatenate([first[None], jnp.broadcast_to(absorbing_p, (k, buffer.num_streams))])
        # Absorbing rows stay out of the streams they enter at priority 0 (DMLAC's value stream).
        in_stream = jnp.concatenate([jnp.ones((1, buffer.num_streams), jnp.bool_),
                                     jnp.broadcast_to(absorbing_p > 0, (k, buffer.num_streams))])
        return buffer.add_batch(replay, rows, valid=valid, priorities=priorities, in_stream=in_stream)
    return buffer.add_batch(replay, rows, valid=valid, priorities=priorities)


def learn_step(parts: Components, learner: Learner, transition: Transition, done: jax.Array,
               t: jax.Array) -> tuple[Learner, jax.Array, dict[str, jax.Array]]:
    """Store ``transition``, run the U fused updates once ``t >= learning_starts`` (then rescore
    ``rescore_per_step`` entries' priorities), and restart the exploration noise if the episode
    ended (``done``).

    ``t`` must not be batched (it is shared by all seeds) so the ``lax.cond`` stays a real branch
    under ``vmap`` and no update is computed before learning starts.
    """
    parts = with_hypers(parts, learner.hypers)
    agent = parts.agent
    key, k_store, k_update = jax.random.split(learner.key, 3)
    agent_state = agent.observe(learner.agent, transition)
    replay = store_transition(parts, agent_state, learner.replay, transition, k_store)
    metric_shapes = jax.eval_shape(agent.update, agent_state, replay, k_update)[2]

    def run_updates(operands):
        agent_state, replay_state, metrics = agent.update(*operands)
        return agent_state, agent.rescore(agent_state, replay_state, t), metrics

    def skip(operands):
        agent_state, replay_state, _ = operands
        return agent_state, replay_state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)

    updated = t >= parts.config.learning_starts
    agent_state, replay, metrics = jax.lax.cond(updated, run_updates, skip, (agent_state, replay, k_update))
    explore = parts.exploration.reset(learner.explore, done, transition.terminated)
    return learner.replace(agent=agent_state, replay=replay, explore=explore, key=key), updated, metrics


def learn_then_act(parts: Components, learner: Learner, transition: Transition, done: jax.Array,
                   next_obs: jax.Array, t: jax.Array):
    """:func:`learn_step` at step ``t``, then :func:`act_step` for ``next_obs`` at step ``t + 1``:
    one call per environment step on the host loop. Returns ``(learner, updated, metrics,
    action, (explore, key))``: ``learner`` is the state after learning only, and the act's own
    changes (the exploration state and key) come apart, so the caller can keep or drop the action
    (at a checkpoint it drops it, and the saved learner is the one after learning)."""
    learner, updated, metrics = learn_step(parts, learner, transition, done, t)
    action, acted = act_step(parts, learner, next_obs, t + 1)
    return learner, updated, metrics, action, (acted.explore, acted.key)


def env_step(parts: Components, env: JaxEnv, state: LoopState, t: jax.Array) -> tuple[LoopState, StepLog]:
    """One step of the pure-JAX loop for one seed (act, step, learn, reset on episode end)."""
    learner = state.learner
    action, learner = act_step(parts, learner, state.obs, t)
    if state.env_key is None:
        key, k_env, k_reset = jax.random.split(learner.key, 3)
    else:  # seeding="thesis": the environment's own keys, the same for every seed
        key = learner.key
        k_env = shared_env_step_key(state.env_key, t)
        k_reset = shared_env_reset_key(state.env_key, learner.explore.episodes + 1)
    env_state, ts = env.step(state.env_state, action, k_env)
    transition = Transition(state.obs, action, ts.reward, ts.obs, ts.terminated)
    done = ts.terminated | ts.truncated
    learner, updated, metrics = learn_step(parts, learner.replace(key=key), transition, done, t)

    reset_state, reset_obs = env.reset(k_reset)
    env_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, env_state)
    episode_return = state.episode_return + ts.reward
    episode_length = state.episode_length + 1
    # The environment is at fault only where it answered a finite observation and action with
    # NaN/inf: a non-finite action (a diverged policy) and what follows from it are the learner's.
    finite_input = jnp.all(jnp.isfinite(action)) & jnp.all(jnp.isfinite(state.obs))
    env_finite = (jnp.isfinite(ts.reward) & jnp.all(jnp.isfinite(ts.obs))) | ~finite_input
    log = StepLog(ts.reward, ts.terminated, ts.truncated, jnp.where(done, episode_return, 0.0),
                  episode_length, updated, env_finite, metrics)
    new_state = LoopState(
        learner=learner, env_state=env_state, obs=jnp.where(done, reset_obs, ts.obs),
        episode_return=jnp.where(done, 0.0, episode_return),
        episode_length=jnp.where(done, 0, episode_length), env_key=state.env_key)
    return new_state, log


def _empty_log(parts: Components, env: JaxEnv, state: LoopState, t: jax.Array) -> StepLog:
    shapes = jax.eval_shape(lambda s: env_step(parts, env, s, t)[1], state)
    log = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
    return log._replace(env_finite=jnp.ones((), jnp.bool_))


def run_chunk(parts: Components, env: JaxEnv, chunk_size: int,
              states: LoopState, t0: jax.Array, end: jax.Array) -> tuple[LoopState, StepLog]:
    """``chunk_size`` steps from step ``t0`` for all seeds: ``vmap`` over seeds of a ``lax.scan``.

    Steps at or past ``end`` (an operand: the run's last step + 1, or an earlier chunk end) are
    skipped by a branch, so every chunk of a run has one shape and one compilation, whatever
    ``t0`` and ``end`` are.
    """
    ts = t0 + jnp.arange(chunk_size, dtype=jnp.int32)

    def one_seed(state: LoopState) -> tuple[LoopState, StepLog]:
        def body(s, t):
            return jax.lax.cond(t < end, lambda s: env_step(parts, env, s, t),
                                lambda s: (s, _empty_log(parts, env, s, t)), s)

        return jax.lax.scan(body, state, ts)

    return jax.vmap(one_seed)(states)
