"""The types of a training run: per-seed state (:class:`Learner`, :class:`LoopState`), what one
step logs (:class:`StepLog`), what :func:`~dmlac_jax.train` returns (:class:`TrainResult`) and
the errors that stop a run."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import numpy as np
from flax import struct

from dmlac_jax.config import Config
from dmlac_jax.exploration import ExplorationState
from dmlac_jax.replay import ReplayState


class TrainingDiverged(RuntimeError):
    """A loss or a parameter became NaN/inf; the last good checkpoint (if any) is kept."""


class EnvironmentFailed(RuntimeError):
    """The environment raised, or returned a non-finite observation or reward; the message names
    the step and the seed, and the last good checkpoint (if any) is kept."""


@struct.dataclass
class Learner:
    """Per-seed state of everything but the environment: agent, replay, exploration, RNG, and in
    a hyperparameter sweep the member's swept values (``{field: []}``; empty otherwise)."""

    agent: Any
    replay: ReplayState
    explore: ExplorationState
    key: jax.Array
    hypers: dict[str, jax.Array] = struct.field(default_factory=dict)


@struct.dataclass
class LoopState:
    """Per-seed state of the jitted loop: the learner, the environment and the running episode."""

    learner: Learner
    env_state: Any
    obs: jax.Array  # [S]
    episode_return: jax.Array  # []
    episode_length: jax.Array  # [] i32
    # The environment's own key when every seed's environment draws the same random numbers
    # (Config.seeding="thesis"; setup.shared_env_step_key, shared_env_reset_key); None: the
    # environment draws from the learner's key.
    env_key: jax.Array | None = None


class StepLog(NamedTuple):
    """What one environment step reports (per seed)."""

    reward: jax.Array  # [] raw environment reward r_{t+1}
    terminated: jax.Array  # [] bool
    truncated: jax.Array  # [] bool
    episode_return: jax.Array  # [] return of the episode that ended at this step (0 if none)
    episode_length: jax.Array  # [] i32
    updated: jax.Array  # [] bool: the U updates ran at this step
    env_finite: jax.Array  # [] bool: not (finite obs and action in, NaN/inf out) (checked, not kept)
    metrics: dict[str, jax.Array]  # losses averaged over the U updates (0 when not updated)


@dataclasses.dataclass(repr=False)
class TrainResult:
    """What :func:`~dmlac_jax.train` returns. Arrays are numpy, leading axis ``num_seeds``."""

    config: Config
    rewards: np.ndarray  # [num_seeds, total_steps]
    terminated: np.ndarray  # [num_seeds, total_steps] bool
    truncated: np.ndarray  # [num_seeds, total_steps] bool
    episode_returns: list[list[float]]  # per seed, in order
    episode_lengths: list[list[int]]
    metrics: dict[str, np.ndarray]  # [num_seeds, total_steps], NaN before learning starts
    agent: Any  # final agent state, leaves [num_seeds, ...]
    state: Any  # final per-seed Learner (replay, exploration, keys) — for checkpoints / resuming
    compile_seconds: float  # of this call: the initial-state program and the training programs
    # (the latter ~0 when already compiled in this process)
    run_seconds: float  # of the steps run by this call (a resumed run excludes earlier processes)
    steps_run: int  # environment steps run by this call
    obs_dim: int
    action_low: np.ndarray
    action_high: np.ndarray

    evaluations: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    # with eval_every: {"step": [K], "returns": [num_seeds, K]} mean greedy return in eval_env
    devices: int = 1  # devices the seeds were sharded over (seed_sharding)
    update_steps: int = 0  # environment steps (of the whole run) at which the U updates ran

    @property
    def cumulative_rewards(self) -> np.ndarray:
        """``[num_seeds, total_steps]`` running sum of rewards from t = 0 (the thesis' measure)."""
        return np.cumsum(self.rewards, axis=1)

    @property
    def updates(self) -> int:
        """Gradient updates per seed over the whole run: ``update_steps * updates_per_step``."""
        return self.update_steps * self.config.updates_per_step

    @property
    def steps_per_second(self) -> float:
        """Environment steps per second of this call, all seeds together counting as one step."""
        return self.steps_run / self.run_seconds if self.run_seconds > 0 else float("nan")

    def __repr__(self) -> str:
        c = self.config
        steps = self.rewards.shape[1] if self.rewards.ndim == 2 else 0
        final = ", ".join(f"{x:.6g}" for x in self.cumulative_rewards[:, -1]) if steps else "—"
        return (f"TrainResult(algo={c.algo!r}, env={c.env!r}, seeds={c.num_seeds}, steps={steps}, "
                f"updates={self.updates}, final cumulative reward per seed=[{final}], "
                f"compile={self.compile_seconds:.1f}s, run={self.run_seconds:.1f}s, devices={self.devices})")
