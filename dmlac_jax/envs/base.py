"""Core environment interface: `EnvSpec`, `TimeStep` and the functional `JaxEnv` base.

A `JaxEnv` is an immutable, hashable description of an environment; all dynamics
live in the pure functions `reset(key)` and `step(state, action, key)`, so an env
can be closed over (or passed as a static argument) under `jax.jit`, vmapped over
seeds and run inside `lax.scan`. Envs never auto-reset: the caller resets when
`terminated | truncated`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import numpy as np

# Any pytree (NamedTuple, flax.struct dataclass, brax State, ...).
EnvState = Any


class EnvSpec(NamedTuple):
    """Static description of an environment.

    `action_low`/`action_high` are finite float32 arrays of shape [action_dim].
    `standard_time_limit` is Gymnasium's default `max_episode_steps` for the env
    (None if it has none).
    """

    name: str
    obs_dim: int
    action_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    standard_time_limit: int | None

    # NamedTuple's default eq/hash would compare/hash the ndarrays (ambiguous truth
    # value / unhashable); compare by value so specs can be jit static args too.
    def _key(self) -> tuple:
        return (
            self.name,
            self.obs_dim,
            self.action_dim,
            tuple(np.asarray(self.action_low).tolist()),
            tuple(np.asarray(self.action_high).tolist()),
            self.standard_time_limit,
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, EnvSpec) and self._key() == other._key()

    def __ne__(self, other: object) -> bool:
        return not self == other

    def __hash__(self) -> int:
        return hash(self._key())


def make_spec(
    name: str,
    obs_dim: int,
    low: Any,
    high: Any,
    standard_time_limit: int | None,
) -> EnvSpec:
    """Builds an `EnvSpec` with read-only float32 bound arrays (validated finite)."""
    low_arr = np.array(low, dtype=np.float32).reshape(-1)
    high_arr = np.array(high, dtype=np.float32).reshape(-1)
    if low_arr.shape != high_arr.shape:
        raise ValueError(f"{name}: action bounds have different shapes {low_arr.shape} vs {high_arr.shape}")
    if not (np.all(np.isfinite(low_arr)) and np.all(np.isfinite(high_arr))):
        raise ValueError(f"{name}: action bounds must be finite, got low={low_arr}, high={high_arr}")
    if np.any(low_arr > high_arr):
        raise ValueError(f"{name}: action_low > action_high ({low_arr} vs {high_arr})")
    low_arr.setflags(write=False)
    high_arr.setflags(write=False)
    return EnvSpec(
        name=name,
        obs_dim=int(obs_dim),
        action_dim=int(low_arr.shape[0]),
        action_low=low_arr,
        action_high=high_arr,
        standard_time_limit=standard_time_limit,
    )


class TimeStep(NamedTuple):
    """Result of one env step (per env; a leading batch axis under vmap).

    obs: [obs_dim] float32, the observation after the step (never a reset obs).
    reward: [] float32.
    terminated: [] bool, true terminal state (do not bootstrap).
    truncated: [] bool, cut off by a time limit (bootstrap).
    """

    obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


class JaxEnv:
    """Abstract functional environment.

    Subclasses are frozen dataclasses (immutable; eq/hash by configuration) and
    provide `spec`, `reset` and `step`. Both methods must be pure and jittable.
    """

    @property
    def spec(self) -> EnvSpec:
        raise NotImplementedError

    def reset(self, key: jax.Array) -> tuple[EnvState, jax.Array]:
        """Returns (state, obs [obs_dim] float32) for a fresh episode."""
        raise NotImplementedError

    def step(self, state: EnvState, action: jax.Array, key: jax.Array) -> tuple[EnvState, TimeStep]:
        """Advances one step; `action` [action_dim] is clipped to the bounds by the env."""
        raise NotImplementedError

    @property
    def unwrapped(self) -> JaxEnv:
        return self


@dataclasses.dataclass(frozen=True)
class Wrapper(JaxEnv):
    """Base for wrappers: delegates everything to `env` unless overridden."""

    env: JaxEnv

    @property
    def spec(self) -> EnvSpec:
        return self.env.spec

    def reset(self, key: jax.Array) -> tuple[EnvState, jax.Array]:
        return self.env.reset(key)

    def step(self, state: EnvState, action: jax.Array, key: jax.Array) -> tuple[EnvState, TimeStep]:
        return self.env.step(state, action, key)

    @property
    def unwrapped(self) -> JaxEnv:
        return self.env.unwrapped
