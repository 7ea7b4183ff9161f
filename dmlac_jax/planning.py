"""Acting by rollouts through the learned model (``Config.plan_horizon > 0``): one step of policy
improvement at the state being acted in (the rollout algorithm, Bertsekas 1997; Tesauro and
Galperin 1996), with the model ensemble's members as the rollouts' worlds (PETS' trajectory
sampling, Chua et al. 2018, with each member's mean prediction).

At ``s``, each of ``N`` candidate first actions ``a^i`` (the policy's own action and ``N - 1`` others)
is scored, in each member ``k`` of the ensemble, by the return of taking it for the first ``m``
steps (``m = 1``: the first step only) and then following the policy up to step ``H`` through that
member, bootstrapped by the critics:

    G_k(a^i) = r_0 + sum_{1<=j<H} gamma^j C_j r_j + gamma^H C_H v(s_H),
    a_j = a^i (j < m),   a_j = pi(s_j) (m <= j < H),   the policy's own candidate a_j = pi(s_j) throughout,

with ``(s_{j+1}, r_j, c_j)`` member ``k``'s mean prediction and ``C_j = prod_{l<j} c_l``. The action
taken is the candidate of the highest ``mean_k G_k``; the policy's action is a candidate, so by
the model's and the critics' own estimate the choice is never worse than the policy's.
"""

from __future__ import annotations

from functools import partial
from typing import Callable

import chex
import jax
import jax.numpy as jnp


def rollout_values(first_actions: jax.Array, obs: jax.Array, horizon: int, discount: float, members: int, *,
                   policy: Callable, member_step: Callable, terminal_value: Callable, hold: int = 1) -> jax.Array:
    """``[N]``: ``mean_k G_k(a^i)`` (module docstring) for ``first_actions [N, A]`` held ``hold``
    steps from ``obs [S]``; row 0 is the policy's own action, whose rollout follows the policy
    from the first step whatever the hold.

    ``member_step(states [K, N, S], actions [K, N, A]) -> (next [K, N, S], reward [K, N],
    continuation [K, N])`` steps member ``k`` on row ``k``; ``policy`` and ``terminal_value``
    (``[K, N, S] -> [K, N]``) act on any leading shape."""
    chex.assert_rank([first_actions, obs], [2, 1])
    if not 1 <= hold <= horizon:
        raise ValueError(f"hold={hold} must be in [1, horizon={horizon}]")
    n = first_actions.shape[0]
    held = jnp.broadcast_to(first_actions, (members,) + first_actions.shape)
    states = jnp.broadcast_to(obs, (members, n) + obs.shape)

    def step(action_of, carry, _):
        states, weight, total = carry
        next_states, reward, continuation = member_step(states, action_of(states))
        return (next_states, weight * discount * continuation, total + weight * reward), None

    def held_or_own(states):  # row 0, the policy's own candidate, follows the policy from the start
        return held.at[:, 0].set(policy(states[:, 0])) if hold > 1 else held

    carry = (states, jnp.ones(held.shape[:2], obs.dtype), jnp.zeros(held.shape[:2], obs.dtype))
    carry, _ = jax.lax.scan(partial(step, held_or_own), carry, None, length=hold)
    (last, weight, total), _ = jax.lax.scan(partial(step, policy), carry, None, length=horizon - hold)
    return jnp.mean(total + weight * terminal_value(last), axis=0)


def rollout_action(obs: jax.Array, key: jax.Array, low: jax.Array, high: jax.Array, *, horizon: int,
                   candidates: int, discount: float, members: int, policy: Callable, member_step: Callable,
                   terminal_value: Callable, hold: int = 1, bounds: bool = False) -> jax.Array:
    """``[A]``: the best of ``candidates`` first actions at ``obs [S]`` by :func:`rollout_values`
    (each held ``hold`` steps): the policy's action (first in ``first_actions``) and
    ``candidates - 1`` draws from ``key``, uniform in the box ``[low, high]``; with ``bounds`` the
    last two of those are the box's corners ``low`` and ``high`` (the extreme, bang-bang actions,
    which uniform draws all but never reach)."""
    chex.assert_rank(obs, 1)
    if bounds and candidates < 3:
        raise ValueError(f"bounds needs candidates >= 3 (the policy's action, low and high); got {candidates}")
    own = policy(obs[None])
    others = jax.random.uniform(key, (candidates - 1,) + low.shape, low.dtype, low, high)
    if bounds:
        others = others.at[-2].set(low).at[-1].set(high)
    first_actions = jnp.concatenate([own, others])
    values = rollout_values(first_actions, obs, horizon, discount, members, policy=policy,
                            member_step=member_step, terminal_value=terminal_value, hold=hold)
    return first_actions[jnp.argmax(values)]
