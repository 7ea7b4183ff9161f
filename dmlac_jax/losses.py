"""Losses of DMLAC (thesis chapter 4) and DDPG (section 3.4), as pure functions.

Conventions
- Every loss takes the parameters it differentiates first, so ``jax.grad(loss)(params, ...)`` works,
  and the ``apply`` functions of the networks (``apply(params, *inputs)``) as keyword arguments.
- Batched inputs are ``[B, ...]``; ``weights`` are optional importance-sampling weights ``[B]``
  (prioritized replay, eq. 3.12); ``None`` means all ones. A loss is ``mean_i(w_i * l_i)``.
- Every loss returns ``(loss, per_sample)``: the per-sample error that prioritized replay uses as
  priority (squared error for the models, TD error for the critics) or, for the actors, the
  per-sample objective.
- Actor losses are *minimised*, so they are the negated objectives of eqs. 3.16 and 4.8.
- Parameters other than the ones being trained enter through ``jax.lax.stop_gradient``: a gradient
  taken with respect to all of them is zero outside the trained network.
"""

from __future__ import annotations

from typing import Callable

import chex
import jax
import jax.numpy as jnp

Apply = Callable[..., jax.Array]
Params = chex.ArrayTree

sg = jax.lax.stop_gradient


def weighted_mean(x: jax.Array, weights: jax.Array | None) -> jax.Array:
    """``mean_i(w_i x_i)`` over a ``[B]`` vector; plain mean when ``weights is None``."""
    if weights is None:
        return jnp.mean(x)
    chex.assert_equal_shape([x, weights])
    return jnp.mean(weights * x)


# --------------------------------------------------------------------------------------- models


def transition_model_loss(
    params: Params,
    obs: jax.Array,
    action: jax.Array,
    next_obs: jax.Array,
    weights: jax.Array | None = None,
    *,
    transition_apply: Apply,
) -> tuple[jax.Array, jax.Array]:
    """Eq. 4.2: ``L(phi) = mean_i w_i * 1/2 ||M_T(s_i, a_i) - s'_i||^2``.

    Shapes: ``obs, next_obs [B, S]``, ``action [B, A]``. Returns ``(loss, sq_err [B])`` with
    ``sq_err_i = ||M_T(s_i, a_i) - s'_i||^2`` (the model stream's priority, section 4.5).
    """
    chex.assert_rank([obs, action, next_obs], 2)
    chex.assert_equal_shape([obs, next_obs])
    pred = transition_apply(params, obs, action)
    sq_err = jnp.sum(jnp.square(pred - next_obs), axis=-1)
    return weighted_mean(0.5 * sq_err, weights), sq_err


def reward_model_loss(
    params: Params,
    obs: jax.Array,
    action: jax.Array,
    reward: jax.Array,
    weights: jax.Array | None = None,
    *,
    reward_apply: Apply,
) -> tuple[jax.Array, jax.Array]:
    """Eq. 4.1: ``L(psi) = mean_i w_i * 1/2 (M_r(s_i, a_i) - r_i)^2``.

    Shapes: ``obs [B, S]``, ``action [B, A]``, ``reward [B]``. Returns ``(loss, sq_err [B])``.
    """
    chex.assert_rank([obs, action, reward], [2, 2, 1])
    sq_err = jnp.square(reward_apply(params, obs, action) - reward)
    return weighted_mean(0.5 * sq_err, weights), sq_err


# ---------------------------------------------------------------------------------- DMLAC actor


def dmlac_policy_loss(
    policy_params: Params,
    transition_params: Params,
    reward_params: Params,
    value_params: Params,
    obs: jax.Array,
    discount: float | jax.Array,
    weights: jax.Array | None = None,
    *,
    policy_apply: Apply,
    transition_apply: Apply,
    reward_apply: Apply,
    value_apply: Apply,
) -> tuple[jax.Array, jax.Array]:
    """Negated eq. 4.8: ``-mean_i w_i [M_r(s_i, mu(s_i)) + gamma V(M_T(s_i, mu(s_i)))]``.

    The online models and the online value function (the original code's choice) are held fixed:
    only ``policy_params`` receive gradient. ``obs [B, S]``; returns ``(loss, objective [B])``.
    """
    chex.assert_rank(obs, 2)
    action = policy_apply(policy_params, obs)
    reward = reward_apply(sg(reward_params), obs, action)
    next_obs = transition_apply(sg(transition_params), obs, action)
    objective = reward + discount * value_apply(sg(value_params), next_obs)
    return -weighted_mean(objective, weights), objective


# ---------------------------------------------------------------------------------- DMLAC critic


def imagine(
    start_obs: jax.Array,
    n_step: int,
    *,
    policy: Callable[[jax.Array], jax.Array],
    transition: Callable[[jax.Array, jax.Array], jax.Array],
    reward: Callable[[jax.Array, jax.Array], jax.Array],
) -> tuple[jax.Array, jax.Array]:
    """An ``n_step`` interaction with the learned model from one start state (section 4.3).

    ``s~_0 = start_obs [S]``; for ``j = 1..n``: ``a~ = policy(s~_{j-1})``,
    ``r~_j = reward(s~_{j-1}, a~)``, ``s~_j = transition(s~_{j-1}, a~)``. A ``lax.scan`` over steps;
    ``vmap`` it over start states. Returns time-major ``(rewards [n], states [n, S])`` where
    ``rewards[i] = r~_{i+1}`` and ``states[i] = s~_{i+1}``.
    """
    chex.assert_rank(start_obs, 1)

    def step(obs_tm1, _):
        action_tm1 = policy(obs_tm1)
        r_t = reward(obs_tm1, action_tm1)
        obs_t = transition(obs_tm1, action_tm1)
        return obs_t, (r_t, obs_t)

    _, (rewards, states) = jax.lax.scan(step, start_obs, None, length=n_step)
    return rewards, states


def lambda_return(
    rewards: jax.Array,
    bootstrap_values: jax.Array,
    discount: float | jax.Array,
    lam: float | jax.Array,
) -> jax.Array:
    """The normalised lambda-return of eqs. 4.9-4.10 over ``n`` imagined steps.

    ``rewards[i] = r~_{i+1}`` and ``bootstrap_values[i] = V'(s~_{i+1})``, time-major ``[n, ...]``.
    ``discount`` is ``gamma`` (a scalar) or per-step discounts broadcastable to ``[n, ...]``
    (``discount[k]`` multiplies everything after step ``k+1``). With ``gamma_k`` constant:

        R~^i = sum_{k=1..i} gamma^{k-1} r~_k + gamma^i V'(s~_i)                          (4.9)
        R~^lam = (1 - lam) / (1 - lam^n) sum_{i=1..n} lam^{i-1} R~^i                     (4.10)

    computed as ``sum_i lam^{i-1} R~^i / sum_i lam^{i-1}``, which equals 4.10 for ``lam < 1`` and is
    its limit (the plain mean of the ``i``-step returns) at ``lam = 1``; ``lam = 0`` gives the
    1-step return. Returns ``[...]``.
    """
    rewards = jnp.asarray(rewards)
    bootstrap_values = jnp.asarray(bootstrap_values)
    chex.assert_equal_shape([rewards, bootstrap_values])
    n = rewards.shape[0]
    discount = jnp.broadcast_to(jnp.asarray(discount, rewards.dtype), rewards.shape)
    # Pi_{k<=i} gamma_k multiplies V'(s~_i); Pi_{k<i} gamma_k multiplies r~_i.
    discount_through = jnp.cumprod(discount, axis=0)
    discount_before = jnp.concatenate([jnp.ones_like(discount[:1]), discount_through[:-1]], axis=0)
    i_step_returns = jnp.cumsum(discount_before * rewards, axis=0) + discount_through * bootstrap_values
    # lam^{i-1} by a running product, so lam = 0 (0^0 = 1) has a finite gradient as well.
    lam = jnp.asarray(lam, rewards.dtype)
    lam_powers = jnp.concatenate([jnp.ones((1,), rewards.dtype), jnp.cumprod(jnp.full((n - 1,), lam))])
    lam_weights = (lam_powers / jnp.sum(lam_powers)).reshape((n,) + (1,) * (rewards.ndim - 1))
    return jnp.sum(lam_weights * i_step_returns, axis=0)


def dmlac_value_targets(
    target_policy_params: Params,
    transition_params: Params,
    reward_params: Params,
    target_value_params: Params,
    start_obs: jax.Array,
    discount: float | jax.Array,
    lam: float | jax.Array,
    n_step: int,
    *,
    policy_apply: Apply,
    transition_apply: Apply,
    reward_apply: Apply,
    value_apply: Apply,
) -> jax.Array:
    """Lambda-return targets ``R~^lam [B]`` imagined from start states ``[B, S]`` (Algorithm 1).

    Roll out with the target policy and the online models (:func:`imagine`, vmapped over the
    batch), bootstrap every ``i``-step return with the target value function, combine with
    :func:`lambda_return`. The result is a constant target (``stop_gradient``).
    """
    chex.assert_rank(start_obs, 2)
    rollout = jax.vmap(
        lambda s0: imagine(
            s0,
            n_step,
            policy=lambda s: policy_apply(target_policy_params, s),
            transition=lambda s, a: transition_apply(transition_params, s, a),
            reward=lambda s, a: reward_apply(reward_params, s, a),
        )
    )
    rewards, states = rollout(start_obs)  # [B, n], [B, n, S]
    bootstrap = value_apply(target_value_params, states)  # [B, n], one batched evaluation
    targets = lambda_return(rewards.T, bootstrap.T, discount, lam)
    return sg(targets)


def value_loss(
    params: Params,
    obs: jax.Array,
    targets: jax.Array,
    weights: jax.Array | None = None,
    *,
    value_apply: Apply,
) -> tuple[jax.Array, jax.Array]:
    """Eq. 4.11: ``L(Theta) = mean_i w_i (R~^lam_i - V(s_i))^2``.

    ``obs [B, S]``, ``targets [B]``. Returns ``(loss, td_error [B])``, ``td = R~^lam - V(s)``.
    """
    chex.assert_rank([obs, targets], [2, 1])
    td_error = sg(targets) - value_apply(params, obs)
    return weighted_mean(jnp.square(td_error), weights), td_error


# ------------------------------------------------------------------------------------------ DDPG


def ddpg_critic_targets(
    target_policy_params: Params,
    target_q_params: Params,
    reward: jax.Array,
    next_obs: jax.Array,
    terminated: jax.Array,
    discount: float | jax.Array,
    *,
    policy_apply: Apply,
    q_apply: Apply,
) -> jax.Array:
    """``y = r + gamma (1 - terminated) Q'(s', mu'(s'))`` (eq. 3.14; truncation still bootstraps).

    ``reward [B]``, ``next_obs [B, S]``, ``terminated [B]`` bool. Returns constant targets ``[B]``.
    """
    chex.assert_rank([reward, next_obs, terminated], [1, 2, 1])
    next_q = q_apply(target_q_params, next_obs, policy_apply(target_policy_params, next_obs))
    not_done = 1.0 - terminated.astype(reward.dtype)
    return sg(reward + discount * not_done * next_q)


def ddpg_critic_loss(
    params: Params,
    obs: jax.Array,
    action: jax.Array,
    targets: jax.Array,
    weights: jax.Array | None = None,
    *,
    q_apply: Apply,
) -> tuple[jax.Array, jax.Array]:
    """Eqs. 3.14 and 2.13: ``L(Theta) = mean_i w_i * 1/2 (y_i - Q(s_i, a_i))^2``.

    Returns ``(loss, td_error [B])`` with ``td = y - Q(s, a)``.
    """
    chex.assert_rank([obs, action, targets], [2, 2, 1])
    td_error = sg(targets) - q_apply(params, obs, action)
    return weighted_mean(0.5 * jnp.square(td_error), weights), td_error


def ddpg_actor_loss(
    policy_params: Params,
    q_params: Params,
    obs: jax.Array,
    weights: jax.Array | None = None,
    *,
    policy_apply: Apply,
    q_apply: Apply,
) -> tuple[jax.Array, jax.Array]:
    """Negated eq. 3.16: ``-mean_i w_i Q(s_i, mu(s_i))`` through the online critic, held fixed.

    Returns ``(loss, q [B])``.
    """
    chex.assert_rank(obs, 2)
    q = q_apply(sg(q_params), obs, policy_apply(policy_params, obs))
    return -weighted_mean(q, weights), q


# ---------------------------------------------------------------------------------------- SAC
# Soft actor-critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications"): a
# tanh-Gaussian policy pi, ``N`` critics Q_i with targets Q'_i, and a temperature alpha. The
# ``policy_sample(params, obs, key) -> (action [B, A], log_prob [B])`` argument is the
# reparameterised sample of :func:`dmlac_jax.distributions.sample` behind the policy network.


def sac_critic_targets(
    policy_params: Params,
    target_q_params: Params,
    log_alpha: jax.Array,
    reward: jax.Array,
    next_obs: jax.Array,
    terminated: jax.Array,
    discount: float | jax.Array,
    key: jax.Array,
    *,
    policy_sample: Callable,
    q_apply: Apply,
) -> jax.Array:
    """``y = r + gamma (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s'))``, ``a' ~ pi(s')``.

    ``q_apply`` returns ``[N, B]``. Returns constant targets ``[B]``.
    """
    chex.assert_rank([reward, next_obs, terminated], [1, 2, 1])
    next_action, next_log_prob = policy_sample(policy_params, next_obs, key)
    next_q = jnp.min(q_apply(target_q_params, next_obs, next_action), axis=0)
    soft_value = next_q - jnp.exp(log_alpha) * next_log_prob
    not_done = 1.0 - terminated.astype(reward.dtype)
    return sg(reward + discount * not_done * soft_value)


def sac_critic_loss(
    params: Params,
    obs: jax.Array,
    action: jax.Array,
    targets: jax.Array,
    weights: jax.Array | None = None,
    *,
    q_apply: Apply,
) -> tuple[jax.Array, jax.Array]:
    """``L = sum_i mean_b w_b 1/2 (y_b - Q_i(s_b, a_b))^2`` over the ``N`` critics (each its own
    squared error, so member ``i``'s gradient reaches only member ``i``).

    Returns ``(loss, td_error [B])`` with ``td = y - mean_i Q_i(s, a)`` (for priorities).
    """
    chex.assert_rank([obs, action, targets], [2, 2, 1])
    q = q_apply(params, obs, action)  # [N, B]
    errors = sg(targets)[None] - q
    loss = jnp.sum(jax.vmap(lambda e: weighted_mean(0.5 * jnp.square(e), weights))(errors))
    return loss, jnp.mean(errors, axis=0)


def sac_actor_loss(
    policy_params: Params,
    q_params: Params,
    log_alpha: jax.Array,
    obs: jax.Array,
    key: jax.Array,
    weights: jax.Array | None = None,
    *,
    policy_sample: Callable,
    q_apply: Apply,
) -> tuple[jax.Array, jax.Array]:
    """``mean_b w_b (alpha log pi(a_b|s_b) - min_i Q_i(s_b, a_b))``, ``a_b ~ pi(s_b)`` reparameterised,
    critics and alpha held fixed. Returns ``(loss, log_prob [B])``."""
    chex.assert_rank(obs, 2)
    action, log_prob = policy_sample(policy_params, obs, key)
    q = jnp.min(q_apply(sg(q_params), obs, action), axis=0)
    return weighted_mean(sg(jnp.exp(log_alpha)) * log_prob - q, weights), log_prob


def sac_temperature_loss(log_alpha: jax.Array, log_prob: jax.Array,
                         target_entropy: float) -> tuple[jax.Array, jax.Array]:
    """``-log(alpha) mean_b (log pi(a_b|s_b) + H_target)``: descent raises alpha while the policy's
    entropy ``-E[log pi]`` is below the target and lowers it above. Returns ``(loss, alpha)``."""
    return -log_alpha * jnp.mean(sg(log_prob) + target_entropy), jnp.exp(log_alpha)
