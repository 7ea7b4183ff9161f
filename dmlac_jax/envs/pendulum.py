"""Pure-JAX port of Gymnasium's `Pendulum-v1` (torque-limited swing-up)."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax.envs.base import EnvSpec, JaxEnv, TimeStep, make_spec


class PendulumState(NamedTuple):
    """th: [] f32 angle (rad, 0 = upright, not wrapped, as in Gymnasium); thdot: [] f32."""

    th: jax.Array
    thdot: jax.Array


def angle_normalize(x: jax.Array) -> jax.Array:
    """Wraps an angle to [-pi, pi) (floor-mod, same as Gymnasium's numpy version)."""
    return jnp.mod(x + jnp.pi, 2 * jnp.pi) - jnp.pi


@dataclasses.dataclass(frozen=True)
class Pendulum(JaxEnv):
    """Gymnasium `Pendulum-v1` dynamics and reward, computed in float32.

    State: `PendulumState`; obs [3] = [cos th, sin th, thdot]; action [1] torque in
    [-max_torque, max_torque]. Never terminates; Gymnasium's 200-step limit is
    `spec.standard_time_limit` (apply it with `TimeLimit`).
    """

    g: float = 10.0
    m: float = 1.0
    l: float = 1.0  # noqa: E741 - Gymnasium's name
    dt: float = 0.05
    max_speed: float = 8.0
    max_torque: float = 2.0

    @functools.cached_property
    def spec(self) -> EnvSpec:
        return make_spec("pendulum", 3, [-self.max_torque], [self.max_torque], 200)

    def reset(self, key: jax.Array) -> tuple[PendulumState, jax.Array]:
        high = jnp.array([np.pi, 1.0], dtype=jnp.float32)
        th, thdot = jax.random.uniform(key, (2,), jnp.float32, minval=-high, maxval=high)
        state = PendulumState(th, thdot)
        return state, self._obs(state)

    def step(self, state: PendulumState, action: jax.Array, key: jax.Array) -> tuple[PendulumState, TimeStep]:
        del key
        th, thdot = state
        u = jnp.clip(jnp.asarray(action, jnp.float32).reshape((1,)), -self.max_torque, self.max_torque)[0]
        # Cost uses the state *before* the update, as in Gymnasium.
        costs = angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2
        newthdot = thdot + (3 * self.g / (2 * self.l) * jnp.sin(th) + 3.0 / (self.m * self.l**2) * u) * self.dt
        newthdot = jnp.clip(newthdot, -self.max_speed, self.max_speed)
        newth = th + newthdot * self.dt
        new_state = PendulumState(newth, newthdot)
        ts = TimeStep(
            obs=self._obs(new_state),
            reward=(-costs).astype(jnp.float32),
            terminated=jnp.zeros((), jnp.bool_),
            truncated=jnp.zeros((), jnp.bool_),
        )
        return new_state, ts

    @staticmethod
    def _obs(state: PendulumState) -> jax.Array:
        return jnp.stack([jnp.cos(state.th), jnp.sin(state.th), state.thdot]).astype(jnp.float32)
