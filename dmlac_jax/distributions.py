"""The tanh-squashed Gaussian policy distribution on a box ``[low, high]``.

An action is ``a = low + (tanh(u) + 1) (high - low) / 2`` with ``u ~ N(mean, std^2)`` (per
dimension, independent). By the change of variables its log-density is

    log pi(a|s) = sum_i [ log N(u_i; mean_i, std_i) - log(1 - tanh(u_i)^2) - log((high_i - low_i) / 2) ]

with ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` (stable for large ``|u|``). Samples are
reparameterised (``u = mean + std * eps``), so gradients flow from the action and its
log-probability into ``mean`` and ``log_std`` (Haarnoja et al. 2018, appendix C)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def squash(u: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """``[..., A]`` pre-squash values to actions in ``[low, high]``."""
    return low + (jnp.tanh(u) + 1.0) * 0.5 * (high - low)


def log_prob_of_presquash(u: jax.Array, mean: jax.Array, log_std: jax.Array, low: jax.Array,
                          high: jax.Array) -> jax.Array:
    """``[...]``: ``log pi(squash(u))`` for pre-squash values ``u [..., A]`` (the module docstring)."""
    z = (u - mean) * jnp.exp(-log_std)
    gaussian = -0.5 * jnp.square(z) - log_std - 0.5 * math.log(2.0 * math.pi)
    log_det_tanh = 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    log_scale = jnp.log(0.5 * (high - low))
    return jnp.sum(gaussian - log_det_tanh - log_scale, axis=-1)


def sample(key: jax.Array, mean: jax.Array, log_std: jax.Array, low: jax.Array,
           high: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A reparameterised sample: ``(action [..., A], log pi(action) [...])``."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return squash(u, low, high), log_prob_of_presquash(u, mean, log_std, low, high)


def mode(mean: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """The deterministic (evaluation) action: ``squash(mean)``."""
    return squash(mean, low, high)
