"""Evaluation of trained policies in real Gymnasium environments: the deterministic policy
(greedy action, clipped to the bounds), every seed's environment stepping in lockstep."""

from __future__ import annotations

import os
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax.agents import make_agent
from dmlac_jax.config import Config
from dmlac_jax.envs import GymnasiumEnv
from dmlac_jax.video import VideoWriter


def evaluate(result, env_id: str, episodes: int = 10, *, seed: int = 10_000,
             video_dir: str | None = None) -> np.ndarray:
    """Per-seed mean return ``[num_seeds]`` of the deterministic (greedy, clipped) policy over
    ``episodes`` episodes of the Gymnasium environment ``env_id`` with its standard time limit.

    The run's observation scaling and fixed Reacher target are applied as in training. With
    ``video_dir``, seed ``i``'s episodes are also rendered (``rgb_array``) into
    ``<video_dir>/seed-<i>.mp4``: the frame after every reset and after every step.
    """
    return evaluate_policy(result.config, result.agent, result.obs_dim, result.action_low, env_id,
                           episodes, seed=seed, video_dir=video_dir)


def evaluate_policy(config: Config, agent_states: Any, obs_dim: int, action_low: np.ndarray,
                    env_id: str, episodes: int = 10, *, seed: int = 10_000,
                    video_dir: str | None = None, seed_offsets: Sequence[int] | None = None) -> np.ndarray:
    """:func:`evaluate` for seed-batched agent states (leaves ``[num_seeds, ...]``): the mean over
    episodes of :func:`episode_returns`."""
    return episode_returns(config, agent_states, obs_dim, action_low, env_id, episodes, seed=seed,
                           video_dir=video_dir, seed_offsets=seed_offsets).mean(axis=1)


def video_path(video_dir: str, seed_index: int) -> str:
    """Where :func:`evaluate` writes seed ``seed_index``'s video."""
    return os.path.join(video_dir, f"seed-{seed_index}.mp4")


def episode_returns(config: Config, agent_states: Any, obs_dim: int, action_low: np.ndarray,
                    env_id: str, episodes: int = 10, *, seed: int = 10_000,
                    video_dir: str | None = None, seed_offsets: Sequence[int] | None = None) -> np.ndarray:
    """``[num_seeds, episodes]`` returns of the deterministic policy of every seed of
    ``agent_states`` (leaves ``[num_seeds, ...]``): every seed's Gymnasium env (seeded
    ``seed + i``, or ``seed + seed_offsets[i]``: a sweep's members share their point's seeds)
    steps in lockstep, one vmapped policy call per step (videos: :func:`evaluate`)."""
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    num_seeds = jax.tree.leaves(agent_states)[0].shape[0]
    offsets = range(num_seeds) if seed_offsets is None else [int(i) for i in seed_offsets]
    target = config.reacher_target if "Reacher" in env_id else None
    envs = [GymnasiumEnv(env_id, seed=seed + i, time_limit="standard", obs_scale=config.obs_scale,
                         reacher_target=target, render=video_dir is not None) for i in offsets]
    videos: list[VideoWriter] = []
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
        if video_dir is not None:
            fps = envs[0].env.metadata.get("render_fps", 30)
            videos = [VideoWriter(video_path(video_dir, i), fps) for i in range(num_seeds)]
        record = (lambda i: videos[i].append(envs[i].render())) if videos else (lambda i: None)
        for i in range(num_seeds):
            record(i)
        while min(len(r) for r in returns) < episodes:
            actions = np.asarray(act(agent_states, obs))
            for i, env in enumerate(envs):
                if len(returns[i]) >= episodes:
                    continue
                ts = env.step(actions[i])
                running[i] += float(ts.reward)
                obs[i] = ts.obs
                record(i)
                if ts.terminated or ts.truncated:
                    returns[i].append(running[i])
                    running[i] = 0.0
                    if len(returns[i]) < episodes:
                        obs[i] = env.reset()
                        record(i)
        return np.array(returns)
    finally:
        for video in videos:
            video.close()
        for env in envs:
            env.close()
