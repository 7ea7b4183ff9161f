"""Exploration: epsilon-greedy with polynomial decay, Ornstein-Uhlenbeck and Gaussian noise.

An :class:`Exploration` is a frozen, hashable description; ``init`` and ``select`` are pure
functions of an :class:`ExplorationState` (the OU process value), so they run inside the jitted
training scan and under ``vmap`` over seeds. Executed actions are always clipped to the bounds.

Before ``warmup_steps`` the agent does not act: actions are uniform random in the box (the thesis'
"random actions before learning starts") or, with ``warmup="ou"``, the OU noise itself. With
``warmup_episodes = N`` the warm-up actions continue until N episodes have ended, however long
that takes (MountainCar: "OU noise for one episode", thesis section 6.2.2); with
``warmup_terminations = N`` until N episodes have ended in a terminal state (MountainCar: reached
the goal), truncations not counting.
"""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

KINDS = ("epsilon_greedy", "ou", "gaussian", "none")
WARMUPS = ("uniform", "ou")


@struct.dataclass
class ExplorationState:
    """``ou [A] f32``: the Ornstein-Uhlenbeck process value (starts at ``mu``); ``episodes [] i32``:
    how many episodes have ended (for ``warmup_episodes``); ``key``: the exploration's own key
    chain when every seed explores with the same random numbers (``Config.seeding="thesis"``),
    else ``None`` (exploration then draws from the learner's key); ``terminations``: how many
    episodes have ended in a terminal state (only with ``warmup_terminations``, else ``None``)."""

    ou: jax.Array
    episodes: jax.Array
    key: jax.Array | None = None
    terminations: jax.Array | None = None  # [] i32 episodes ended by termination (warmup_terminations > 0)


def polynomial_epsilon(t: jax.Array, horizon: int | jax.Array, degree: float) -> jax.Array:
    """``eps_t = ((T - t) / T)^degree``, clipped to ``[0, 1]`` (1 at ``t = 0``, 0 from ``t = T``)."""
    frac = jnp.clip((horizon - jnp.asarray(t, jnp.float32)) / horizon, 0.0, 1.0)
    return frac ** degree


def ou_step(x: jax.Array, key: chex.PRNGKey, theta: float, sigma: float, mu: float,
            dt: float) -> jax.Array:
    """One Euler step of ``dx = theta (mu - x) dt + sigma dW``: ``x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1)``."""
    noise = jax.random.normal(key, x.shape, x.dtype)
    return x + theta * (mu - x) * dt + sigma * np.sqrt(dt) * noise


@dataclasses.dataclass(frozen=True)
class Exploration:
    """How executed actions are chosen from the greedy action ``mu(s)`` at step ``t``."""

    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    kind: str = "epsilon_greedy"
    warmup_steps: int = 0
    warmup_episodes: int = 0  # the warm-up also lasts until this many episodes have ended
    warmup_terminations: int = 0  # ... and until this many have ended in a terminal state
    warmup: str = "uniform"
    epsilon_horizon: int = 1
    epsilon_degree: float = 4.0
    step_offset: int = 0  # the schedule's global step is t + step_offset (warm-up uses t)
    ou_theta: float = 0.15
    ou_sigma: float = 0.2
    ou_mu: float = 0.0
    ou_dt: float = 1.0
    gaussian_sigma: float = 0.1

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown exploration {self.kind!r}; expected one of {KINDS}")
        if self.warmup not in WARMUPS:
            raise ValueError(f"unknown warmup {self.warmup!r}; expected one of {WARMUPS}")
        if self.warmup_episodes < 0:
            raise ValueError(f"warmup_episodes must be >= 0, got {self.warmup_episodes}")
        if self.warmup_terminations < 0:
            raise ValueError(f"warmup_terminations must be >= 0, got {self.warmup_terminations}")
        if self.epsilon_horizon < 1:
            raise ValueError(f"epsilon_horizon must be >= 1, got {self.epsilon_horizon}")

    @property
    def _low(self) -> jax.Array:
        return jnp.asarray(self.action_low, jnp.float32)

    @property
    def _high(self) -> jax.Array:
        return jnp.asarray(self.action_high, jnp.float32)

    def init(self) -> ExplorationState:
        return ExplorationState(ou=jnp.full((len(self.action_low),), self.ou_mu, jnp.float32),
                                episodes=jnp.zeros((), jnp.int32),
                                terminations=jnp.zeros((), jnp.int32) if self.warmup_terminations else None)

    def reset(self, state: ExplorationState, done: jax.Array,
              terminated: jax.Array | None = None) -> ExplorationState:
        """Restart the OU process at ``mu`` where an episode ended (``done [] bool``) and count it
        (and, with ``warmup_terminations``, count a ``terminated [] bool`` ending, which is
        also ``done``, separately)."""
        state = state.replace(ou=jnp.where(done, self.ou_mu, state.ou),
                              episodes=state.episodes + jnp.asarray(done, jnp.int32))
        if state.terminations is not None and terminated is not None:
            state = state.replace(terminations=state.terminations + jnp.asarray(terminated, jnp.int32))
        return state

    def epsilon(self, t: jax.Array) -> jax.Array:
        return polynomial_epsilon(t + self.step_offset, self.epsilon_horizon, self.epsilon_degree)

    def select(self, state: ExplorationState, key: chex.PRNGKey, greedy_action: jax.Array,
               t: jax.Array) -> tuple[jax.Array, ExplorationState]:
        """The executed action ``[A]`` (clipped to the box) at step ``t``, and the new state."""
        chex.assert_shape(greedy_action, (len(self.action_low),))
        k_ou, k_uniform, k_coin, k_gauss = jax.random.split(key, 4)
        low, high = self._low, self._high
        ou = ou_step(state.ou, k_ou, self.ou_theta, self.ou_sigma, self.ou_mu, self.ou_dt)
        uniform = jax.random.uniform(k_uniform, low.shape, jnp.float32, low, high)

        if self.kind == "epsilon_greedy":
            explore = jax.random.uniform(k_coin) < self.epsilon(t)
            action = jnp.where(explore, uniform, greedy_action)
        elif self.kind == "ou":
            action = greedy_action + ou
        elif self.kind == "gaussian":
            scale = 0.5 * (high - low) * self.gaussian_sigma
            action = greedy_action + scale * jax.random.normal(k_gauss, low.shape)
        else:
            action = greedy_action

        warmup_action = ou if self.warmup == "ou" else uniform
        warming_up = (t < self.warmup_steps) | (state.episodes < self.warmup_episodes)
        if state.terminations is not None:
            warming_up = warming_up | (state.terminations < self.warmup_terminations)
        action = jnp.where(warming_up, warmup_action, action)
        return jnp.clip(action, low, high), state.replace(ou=ou)
