"""Evaluation of trained policies in real Gymnasium environments: the deterministic policy
(greedy action, clipped to the bounds), every seed's environment stepping in lockstep."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax.agents import make_agent
from dmlac_jax.config import Config
from dmlac_jax.envs import GymnasiumEnv


def evaluate(result, env_id: str, episodes: int = 10, *, seed: int = 10_000) -> np.ndarray:
    """Per-seed mean return ``[num_seeds]`` of the deterministic (greedy, clipped) policy over
    ``episodes`` episodes of the Gymnasium environment ``env_id`` with its standard time limit.

    The run's observation scaling and fixed Reacher target are applied as in training.
    """
    return evaluate_policy(result.config, result.agent, result.obs_dim, result.action_low, env_id,
                           episodes, seed=seed)


def evaluate_policy(config: Config, agent_states: Any, obs_dim: int, action_low: np.ndarray,
                    env_id: str, episodes: int = 10, *, seed: int = 10_000) -> np.ndarray:
    """:func:`evaluate` for seed-batched agent states (leaves ``[num_seeds, ...]``): every seed's
    Gymnasium env (seeded ``seed + i``) steps in lockstep, one vmapped policy call per step."""
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    num_seeds = jax.tree.leaves(agent_states)[0].shape[0]
    target = config.reacher_target if "Reacher" in env_id else None
    envs = [GymnasiumEnv(env_id, seed=seed + i, time_limit="standard", obs_scale=config.obs_scale,
                         reacher_target=target) for i in range(num_seeds)]
    try:
        spec = envs[0].spec
        if spec.obs_dim != obs_dim:
            raise ValueError(f"{env_id!r} has observations of size {spec.obs_dim}, but the policy was "
                             f"trained on size {obs_dim} (env {config.env!r})")
        if spec.action_dim != np.asarray(action_low).shape[0]:
            raise ValueError(f"{env_id!r} has actions of size {spec.action_dim}, the policy "
                             f"{np.asarray(action_low).shape[0]}")
        agent = make_agent(config, obs_dim, spec.action_low, spec.action_high)
        act = jax.jit(jax.vmap(lambda s, o: jnp.clip(agent.act(s, o), spec.action_low, spec.action_high)))
        returns = [[] for _ in range(num_seeds)]
        running = np.zeros(num_seeds)
        obs = np.stack([env.reset() for env in envs])
        while min(len(r) for r in returns) < episodes:
            actions = np.asarray(act(agent_states, obs))
            for i, env in enumerate(envs):
                if len(returns[i]) >= episodes:
                    continue
                ts = env.step(actions[i])
                running[i] += float(ts.reward)
                obs[i] = ts.obs
                if ts.terminated or ts.truncated:
                    returns[i].append(running[i])
                    running[i] = 0.0
                    obs[i] = env.reset()
        return np.array([np.mean(r) for r in returns])
    finally:
        for env in envs:
            env.close()
