"""Known termination rules: ``terminated(obs [..., S]) -> bool [...]`` of an environment, as a
pure ``jnp`` function of the observation after a step (``Config.termination="known"``: the
model-based agent masks imagined steps with it instead of a learned continuation model).

Each rule is the env's own condition written on its observation at the default constructor
arguments (for the MuJoCo envs: positions exclude x (and y), the healthy ranges are the defaults);
``tests/test_termination.py`` checks each against the env's ``terminated`` flags.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

from dmlac_jax.envs.mountain_car import MountainCarContinuous

TerminationFn = Callable[[jax.Array], jax.Array]


def _hopper(obs: jax.Array) -> jax.Array:
    # healthy: every entry but z (qpos[2:], clipped qvel) in (-100, 100), z > 0.7, |angle| < 0.2
    z, angle = obs[..., 0], obs[..., 1]
    healthy = jnp.all(jnp.abs(obs[..., 1:]) < 100.0, axis=-1) & (z > 0.7) & (jnp.abs(angle) < 0.2)
    return ~healthy


def _walker2d(obs: jax.Array) -> jax.Array:
    z, angle = obs[..., 0], obs[..., 1]
    return ~((z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0))


def _ant(obs: jax.Array) -> jax.Array:
    z = obs[..., 0]
    return ~(jnp.all(jnp.isfinite(obs), axis=-1) & (z >= 0.2) & (z <= 1.0))


def _humanoid(obs: jax.Array) -> jax.Array:
    z = obs[..., 0]
    return ~((z > 1.0) & (z < 2.0))


def _inverted_pendulum(obs: jax.Array) -> jax.Array:
    return ~jnp.all(jnp.isfinite(obs), axis=-1) | (jnp.abs(obs[..., 1]) > 0.2)


KNOWN_TERMINATIONS: dict[str, TerminationFn] = {
    "mountaincar": MountainCarContinuous().terminated,
    "MountainCarContinuous-v0": MountainCarContinuous().terminated,
    "Hopper-v5": _hopper,
    "Walker2d-v5": _walker2d,
    "Ant-v5": _ant,
    "Humanoid-v5": _humanoid,
    "InvertedPendulum-v5": _inverted_pendulum,
}


# Envs whose episodes never end in a terminal state (only a time limit ends them): a warm-up that
# waits for terminations (``Config.warmup_terminations``) would never end there.
NEVER_TERMINATES = frozenset({"pendulum", "reacher", "brax:reacher", "brax:halfcheetah", "brax:swimmer",
                              "Pendulum-v1", "Reacher-v5", "HalfCheetah-v5", "Swimmer-v5", "Pusher-v5"})


def known_termination(env: str, obs_scale: Sequence[float] | None = None) -> TerminationFn:
    """The termination rule of ``env`` on the agent's observations (``obs * obs_scale`` when the
    run scales them). Raises ``ValueError`` for an env without a known rule."""
    if env not in KNOWN_TERMINATIONS:
        raise ValueError(f"no known termination rule for env {env!r}; known: {sorted(KNOWN_TERMINATIONS)} "
                         "(use termination='learned', or 'none' for an env that never terminates)")
    rule = KNOWN_TERMINATIONS[env]
    if obs_scale is None:
        return rule
    scale = jnp.asarray(obs_scale, jnp.float32)
    return lambda obs: rule(obs / scale)
