"""Pure-JAX port of Gymnasium's `MountainCarContinuous-v0`."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from dmlac_jax.envs.base import EnvSpec, JaxEnv, TimeStep, make_spec


class MountainCarState(NamedTuple):
    """position: [] f32 in [min_position, max_position]; velocity: [] f32 in [-max_speed, max_speed]."""

    position: jax.Array
    velocity: jax.Array


@dataclasses.dataclass(frozen=True)
class MountainCarContinuous(JaxEnv):
    """Gymnasium `MountainCarContinuous-v0` in float32.

    State: `MountainCarState`; obs [2] = [position, velocity]; action [1] force in
    [-1, 1]. Terminates (reward +100) when the goal is reached. As in Gymnasium the
    dynamics use the clipped force but the -0.1*a^2 penalty uses the action as given
    (identical for in-bounds actions). Standard time limit 999.
    """

    goal_velocity: float = 0.0
    min_position: float = -1.2
    max_position: float = 0.6
    max_speed: float = 0.07
    goal_position: float = 0.45
    power: float = 0.0015

    @functools.cached_property
    def spec(self) -> EnvSpec:
        return make_spec("mountaincar", 2, [-1.0], [1.0], 999)

    def reset(self, key: jax.Array) -> tuple[MountainCarState, jax.Array]:
        position = jax.random.uniform(key, (), jnp.float32, minval=-0.6, maxval=-0.4)
        state = MountainCarState(position, jnp.zeros((), jnp.float32))
        return state, self._obs(state)

    def step(self, state: MountainCarState, action: jax.Array, key: jax.Array) -> tuple[MountainCarState, TimeStep]:
        del key
        a = jnp.asarray(action, jnp.float32).reshape((1,))[0]
        force = jnp.clip(a, -1.0, 1.0)
        position, velocity = state
        velocity = velocity + force * self.power - 0.0025 * jnp.cos(3 * position)
        velocity = jnp.clip(velocity, -self.max_speed, self.max_speed)
        position = jnp.clip(position + velocity, self.min_position, self.max_position)
        # Inelastic left wall: the car stops instead of pushing into it.
        velocity = jnp.where((position == self.min_position) & (velocity < 0), 0.0, velocity)
        terminated = self.terminated(jnp.stack([position, velocity]))
        reward = jnp.where(terminated, 100.0, 0.0) - a**2 * 0.1
        new_state = MountainCarState(position.astype(jnp.float32), velocity.astype(jnp.float32))
        ts = TimeStep(
            obs=self._obs(new_state),
            reward=reward.astype(jnp.float32),
            terminated=terminated,
            truncated=jnp.zeros((), jnp.bool_),
        )
        return new_state, ts

    def terminated(self, obs: jax.Array) -> jax.Array:
        """``[...]`` bool: the goal reached, from ``obs [..., 2]`` (position and velocity)."""
        return (obs[..., 0] >= self.goal_position) & (obs[..., 1] >= self.goal_velocity)

    @staticmethod
    def _obs(state: MountainCarState) -> jax.Array:
        return jnp.stack([state.position, state.velocity]).astype(jnp.float32)
