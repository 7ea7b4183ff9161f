"""Evaluation of trained policies in real Gymnasium environments: the deterministic policy
(greedy action, clipped to the bounds), every seed's episodes stepping in lockstep."""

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

MAX_LANES = 10  # episodes per seed played at once by default (the protocol's 10 at a time)


def evaluate(result, env_id: str, episodes: int = 10, *, seed: int = 10_000,
             video_dir: str | None = None) -> np.ndarray:
    """Per-seed mean return ``[num_seeds]`` of the deterministic (greedy, clipped) policy over
    ``episodes`` episodes of the Gymnasium environment ``env_id`` with its standard time limit.

    Episode ``j`` starts from the ``(j+1)``-th reset of the env seeded ``seed + i`` (the start
    states of playing them one after another, for envs whose steps draw no random numbers;
    :func:`episode_returns`). The run's observation scaling and fixed Reacher target are applied
    as in training. With ``video_dir``, seed ``i``'s episodes are also rendered (``rgb_array``)
    into ``<video_dir>/seed-<i>.mp4``: the frame after every reset and after every step; the
    episodes are then played one after another, and the returns equal those without a video up
    to float rounding.
    """
    return evaluate_policy(result.config, result.agent, result.obs_dim, result.action_low, env_id,
                           episodes, seed=seed, video_dir=video_dir)


def evaluate_policy(config: Config, agent_states: Any, obs_dim: int, action_low: np.ndarray,
                    env_id: str, episodes: int = 10, *, seed: int = 10_000,
                    video_dir: str | None = None, seed_offsets: Sequence[int] | None = None,
                    lanes: int | None = None) -> np.ndarray:
    """:func:`evaluate` for seed-batched agent states (leaves ``[num_seeds, ...]``): the mean over
    episodes of :func:`episode_returns`."""
    return episode_returns(config, agent_states, obs_dim, action_low, env_id, episodes, seed=seed,
                           video_dir=video_dir, seed_offsets=seed_offsets, lanes=lanes).mean(axis=1)


def video_path(video_dir: str, seed_index: int) -> str:
    """Where :func:`evaluate` writes seed ``seed_index``'s video."""
    return os.path.join(video_dir, f"seed-{seed_index}.mp4")


def episode_returns(config: Config, agent_states: Any, obs_dim: int, action_low: np.ndarray,
                    env_id: str, episodes: int = 10, *, seed: int = 10_000,
                    video_dir: str | None = None, seed_offsets: Sequence[int] | None = None,
                    lanes: int | None = None) -> np.ndarray:
    """``[num_seeds, episodes]`` returns of the deterministic policy of every seed of
    ``agent_states`` (leaves ``[num_seeds, ...]``).

    Seed ``i``'s episode ``j`` starts from the ``(j+1)``-th reset of a Gymnasium env seeded ``seed + i``
    (or ``seed + seed_offsets[i]``: a sweep's members share their point's seeds): the start states
    of playing the episodes one after another in that env where, as in every task here, its steps
    draw no random numbers. ``lanes`` episodes per seed (default ``min(episodes, MAX_LANES)``) are
    played at once, each in its own env, every seed's lanes stepping in lockstep with one vmapped
    policy call ``[num_seeds, lanes, S]`` per step, so the returns are those of playing them one
    after another up to the float rounding of the batched products. With ``video_dir``
    (:func:`evaluate`) each seed plays its episodes one after another in one env (one lane), as
    the video shows them."""
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if lanes is None:
        lanes = 1 if video_dir is not None else min(episodes, MAX_LANES)
    if not (isinstance(lanes, int) and 1 <= lanes <= episodes) or (video_dir is not None and lanes != 1):
        raise ValueError(f"lanes must be an integer in [1, episodes={episodes}] (1 with a video), got {lanes!r}")
    num_seeds = jax.tree.leaves(agent_states)[0].shape[0]
    offsets = range(num_seeds) if seed_offsets is None else [int(i) for i in seed_offsets]
    target = config.reacher_target if "Reacher" in env_id else None

    def make_env(i: int) -> GymnasiumEnv:
        return GymnasiumEnv(env_id, seed=seed + i, time_limit="standard", obs_scale=config.obs_scale,
                            reacher_target=target, render=video_dir is not None)

    envs: list[list[GymnasiumEnv]] = [[] for _ in offsets]  # [seeds][lanes]
    videos: list[VideoWriter] = []
    try:
        envs[0].append(make_env(offsets[0]))
        spec = envs[0][0].spec
        if spec.obs_dim != obs_dim:
            raise ValueError(f"{env_id!r} has observations of size {spec.obs_dim}, but the policy was "
                             f"trained on size {obs_dim} (env {config.env!r})")
        if spec.action_dim != np.asarray(action_low).shape[0]:
            raise ValueError(f"{env_id!r} has actions of size {spec.action_dim}, the policy "
                             f"{np.asarray(action_low).shape[0]}")
        for row, i in zip(envs, offsets):
            while len(row) < lanes:
                row.append(make_env(i))
        agent = make_agent(config, obs_dim, spec.action_low, spec.action_high)
        act = jax.jit(jax.vmap(lambda s, o: jnp.clip(agent.act(s, o), spec.action_low, spec.action_high)))

        def start(env: GymnasiumEnv, resets: int) -> np.ndarray:
            for _ in range(resets - 1):
                env.reset()
            return env.reset()

        # Lane l plays episodes l, l + lanes, ...: episode j begins at the env's (j+1)-th reset.
        returns = np.zeros((num_seeds, episodes))
        episode = np.tile(np.arange(lanes), (num_seeds, 1))  # [seeds, lanes]: the episode each lane plays
        obs = np.stack([np.stack([start(env, l + 1) for l, env in enumerate(row)]) for row in envs])
        if video_dir is not None:
            fps = envs[0][0].env.metadata.get("render_fps", 30)
            videos = [VideoWriter(video_path(video_dir, i), fps) for i in range(num_seeds)]
        record = (lambda i: videos[i].append(envs[i][0].render())) if videos else (lambda i: None)
        for i in range(num_seeds):
            record(i)
        while (episode < episodes).any():
            actions = np.asarray(act(agent_states, obs))
            for i, row in enumerate(envs):
                for l, env in enumerate(row):
                    if episode[i, l] >= episodes:
                        continue
                    ts = env.step(actions[i, l])
                    returns[i, episode[i, l]] += float(ts.reward)
                    obs[i, l] = ts.obs
                    record(i)
                    if ts.terminated or ts.truncated:
                        episode[i, l] += lanes
                        if episode[i, l] < episodes:
                            obs[i, l] = start(env, lanes)
                            record(i)
        return returns
    finally:
        for video in videos:
            video.close()
        for row in envs:
            for env in row:
                env.close()
