"""Functional wrappers: `TimeLimit`, `ObservationScale`, `EpisodicPendulum`.

Each wrapper is itself a frozen (hashable) `JaxEnv`; stateful wrappers wrap the
inner state in their own NamedTuple (`.inner` holds the wrapped env's state).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax.envs.base import EnvSpec, EnvState, TimeStep, Wrapper

# Velocity of MountainCar is ~100x smaller than position; x10 brings it to a
# comparable range for the networks.
MOUNTAIN_CAR_OBS_SCALE: tuple[float, float] = (1.0, 10.0)


class TimeLimitState(NamedTuple):
    """inner: wrapped env state; t: [] int32 steps taken in this episode."""

    inner: EnvState
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class TimeLimit(Wrapper):
    """Truncates episodes after `max_steps` steps.

    `truncated` becomes True on the step that brings the episode length to
    `max_steps` (and on any later step if the caller keeps going). Termination
    takes precedence: `truncated` is never True together with `terminated`
    (unlike Gymnasium, where both can be set), so exactly one end reason is set.
    The counter restarts on `reset`.
    """

    max_steps: int

    def __post_init__(self) -> None:
        if int(self.max_steps) < 1:
            raise ValueError(f"TimeLimit: max_steps must be >= 1, got {self.max_steps}")

    def reset(self, key: jax.Array) -> tuple[TimeLimitState, jax.Array]:
        inner, obs = self.env.reset(key)
        return TimeLimitState(inner, jnp.zeros((), jnp.int32)), obs

    def step(self, state: TimeLimitState, action: jax.Array, key: jax.Array) -> tuple[TimeLimitState, TimeStep]:
        inner, ts = self.env.step(state.inner, action, key)
        t = state.t + 1
        truncated = (ts.truncated | (t >= self.max_steps)) & ~ts.terminated
        return TimeLimitState(inner, t), ts._replace(truncated=truncated)


@dataclasses.dataclass(frozen=True)
class ObservationScale(Wrapper):
    """Multiplies observations elementwise by a fixed vector `scale` [obs_dim]."""

    scale: tuple[float, ...]

    def __post_init__(self) -> None:
        # Stored as a tuple of floats so the wrapper stays hashable.
        scale = tuple(float(s) for s in np.asarray(self.scale, dtype=np.float64).reshape(-1))
        if len(scale) != self.env.spec.obs_dim:
            raise ValueError(
                f"ObservationScale: scale has {len(scale)} entries but {self.env.spec.name} has obs_dim {self.env.spec.obs_dim}"
            )
        object.__setattr__(self, "scale", scale)

    def _scale(self, obs: jax.Array) -> jax.Array:
        return obs * jnp.asarray(self.scale, jnp.float32)

    def reset(self, key: jax.Array) -> tuple[EnvState, jax.Array]:
        state, obs = self.env.reset(key)
        return state, self._scale(obs)

    def step(self, state: EnvState, action: jax.Array, key: jax.Array) -> tuple[EnvState, TimeStep]:
        state, ts = self.env.step(state, action, key)
        return state, ts._replace(obs=self._scale(ts.obs))


def episodic_terminate(window_sum: Any, steps_before: Any, window: int, threshold: float, min_steps: int) -> Any:
    """The episodic-Pendulum end rule, shared by the JAX wrapper and the host adapter.

    `window_sum` is the sum of the last `window` rewards *before* the current step
    (missing entries count as 0; the window is cleared only at reset) and
    `steps_before` the number of steps taken before the current one. Works on
    numpy and jax values alike.
    """
    # mean > threshold, written as sum > threshold * window: XLA may turn x / window
    # into x * (1 / window), which rounds differently and could flip exact ties
    # between the device and the host versions.
    return (window_sum > threshold * window) & (steps_before >= min_steps)


class EpisodicState(NamedTuple):
    """inner: wrapped state; rewards: [window] f32 ring buffer of recent rewards; t: [] int32 steps so far."""

    inner: EnvState
    rewards: jax.Array
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class EpisodicPendulum(Wrapper):
    """Thesis' episodic Pendulum: terminate once the pendulum has been held up.

    On each step, before the current reward is added, the episode terminates if
    mean(last `window` rewards) = sum/window > `threshold` and at least `min_steps`
    steps have already been taken. With the defaults the shortest episode is
    therefore 101 steps. The inner env's own `terminated` is kept (OR-ed).
    """

    window: int = 100
    threshold: float = -0.1
    min_steps: int = 100

    def __post_init__(self) -> None:
        if int(self.window) < 1:
            raise ValueError(f"EpisodicPendulum: window must be >= 1, got {self.window}")

    @property
    def spec(self) -> EnvSpec:
        inner = self.env.spec
        return inner._replace(name=f"{inner.name}-episodic")

    def reset(self, key: jax.Array) -> tuple[EpisodicState, jax.Array]:
        inner, obs = self.env.reset(key)
        return EpisodicState(inner, jnp.zeros((self.window,), jnp.float32), jnp.zeros((), jnp.int32)), obs

    def step(self, state: EpisodicState, action: jax.Array, key: jax.Array) -> tuple[EpisodicState, TimeStep]:
        inner, ts = self.env.step(state.inner, action, key)
        done = episodic_terminate(jnp.sum(state.rewards), state.t, self.window, self.threshold, self.min_steps)
        rewards = state.rewards.at[state.t % self.window].set(ts.reward.astype(jnp.float32))
        terminated = ts.terminated | done
        # Keep the TimeStep invariant that terminated and truncated are exclusive.
        ts = ts._replace(terminated=terminated, truncated=ts.truncated & ~terminated)
        return EpisodicState(inner, rewards, state.t + 1), ts


class HostEpisodicRule:
    """Numpy twin of `EpisodicPendulum`'s bookkeeping for host-side (Gymnasium) envs."""

    def __init__(self, window: int = 100, threshold: float = -0.1, min_steps: int = 100) -> None:
        self.window, self.threshold, self.min_steps = int(window), float(threshold), int(min_steps)
        self.reset()

    def reset(self) -> None:
        self.rewards = np.zeros((self.window,), np.float32)
        self.t = 0

    def step(self, reward: float) -> bool:
        """Records `reward` for the current step; returns whether the episode terminates here."""
        done = bool(episodic_terminate(self.rewards.sum(dtype=np.float32), self.t, self.window, self.threshold, self.min_steps))
        self.rewards[self.t % self.window] = reward
        self.t += 1
        return done

