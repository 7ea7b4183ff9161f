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
    return lambda_weighted(i_step_returns(rewards, bootstrap_values, discount), lam)


def i_step_returns(rewards: jax.Array, bootstrap_values: jax.Array, discount: float | jax.Array) -> jax.Array:
    """``[n, ...]``: every ``i``-step return of eq. 4.9, ``R~^i = sum_{k<=i} (prod_{j<k} gamma_j) r~_k
    + (prod_{j<=i} gamma_j) V'(s~_i)`` for ``i = 1..n``, with per-step discounts ``gamma_k`` (a
    scalar, or broadcastable to ``rewards [n, ...]``: a continuation probability times gamma)."""
    rewards = jnp.asarray(rewards)
    bootstrap_values = jnp.asarray(bootstrap_values)
    chex.assert_equal_shape([rewards, bootstrap_values])
    discount = jnp.broadcast_to(jnp.asarray(discount, rewards.dtype), rewards.shape)
    # Pi_{k<=i} gamma_k multiplies V'(s~_i); Pi_{k<i} gamma_k multiplies r~_i.
    discount_through = jnp.cumprod(discount, axis=0)
    discount_before = jnp.concatenate([jnp.ones_like(discount[:1]), discount_through[:-1]], axis=0)
    return jnp.cumsum(discount_before * rewards, axis=0) + discount_through * bootstrap_values


def lambda_weighted(returns: jax.Array, lam: float | jax.Array, truncated: bool = False) -> jax.Array:
    """The lambda-mix of ``returns [n, ...]`` over the leading axis, ``-> [...]``.

    Normalised (eq. 4.10): ``sum_i lam^i returns[i] / sum_i lam^i`` (``lam = 0``: ``returns[0]``;
    ``lam = 1``: their mean). ``truncated``: the truncated lambda-return (Sutton and Barto 2018,
    eq. 12.9), weights ``(1 - lam) lam^i`` for ``i < n - 1`` and the rest, ``lam^(n-1)``, on the
    last (``lam = 0``: ``returns[0]``; ``lam = 1``: ``returns[-1]``, the longest return)."""
    n = returns.shape[0]
    # lam^i by a running product, so lam = 0 (0^0 = 1) has a finite gradient as well.
    lam = jnp.asarray(lam, returns.dtype)
    lam_powers = jnp.concatenate([jnp.ones((1,), returns.dtype), jnp.cumprod(jnp.full((n - 1,), lam))])
    if truncated:
        lam_weights = jnp.concatenate([(1.0 - lam) * lam_powers[:-1], lam_powers[-1:]])
    else:
        lam_weights = lam_powers / jnp.sum(lam_powers)
    lam_weights = lam_weights.reshape((n,) + (1,) * (returns.ndim - 1))
    return jnp.sum(lam_weights * returns, axis=0)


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
    return ensemble_regression_loss(params, lambda p: q_apply(p, obs, action), targets, weights)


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


# ------------------------------------------------------------------- model-based agent (mbac)
# The generalisation of DMLAC (dmlac_jax.agents.mbac): an ensemble of (Gaussian) models with a
# continuation head, a policy (deterministic or tanh-Gaussian) trained through the model over H
# steps, and an ensemble of V or Q. ``policy_sample(obs [B, S], key) -> (action [B, A], log_prob [B])``
# (log_prob 0 for a deterministic policy) and ``model_step(obs, action, key) -> (next_obs [B, S],
# reward [B], continuation [B])`` are closures over their (fixed) parameters.


def gaussian_nll(mean: jax.Array, log_var: jax.Array, target: jax.Array) -> jax.Array:
    """``[...]``: ``-log N(target; mean, exp(log_var))`` summed over the last axis,
    ``1/2 sum_d [(t_d - m_d)^2 exp(-v_d) + v_d + log(2 pi)]``."""
    chex.assert_equal_shape([mean, log_var, target])
    return 0.5 * jnp.sum(jnp.square(target - mean) * jnp.exp(-log_var) + log_var + jnp.log(2.0 * jnp.pi), axis=-1)


def binary_cross_entropy(logit: jax.Array, label: jax.Array) -> jax.Array:
    """``[...]``: ``-[y log sigmoid(x) + (1 - y) log(1 - sigmoid(x))]``, stable for large ``|x|``."""
    label = label.astype(logit.dtype)
    return jax.nn.softplus(logit) - label * logit


def model_ensemble_loss(
    params: Params,
    targets: jax.Array,
    continues: jax.Array,
    *,
    member_apply: Callable,
    gaussian: bool,
    learned_termination: bool,
) -> tuple[jax.Array, jax.Array]:
    """``sum_k mean_b [l(k, b)]`` over the ``K`` members, each on its own minibatch, with
    ``l = gaussian_nll`` (or ``1/2 ||y - m||^2`` for a deterministic model) of the normalised
    targets ``[K, B, D]``, plus the continuation head's binary cross-entropy against
    ``continues [K, B]`` (``1 - terminated``) when termination is learned.

    ``member_apply(params) -> (mean, log_var [K, B, D], logit [K, B])``. A member's loss depends on
    its own parameters only, so its gradient reaches that member alone. Returns
    ``(loss, mse [K])``: each member's mean squared error of the means (normalised units)."""
    chex.assert_rank([targets, continues], [3, 2])
    mean, log_var, logit = member_apply(params)
    chex.assert_equal_shape([mean, targets])
    fit = gaussian_nll(mean, log_var, targets) if gaussian else 0.5 * jnp.sum(jnp.square(targets - mean), axis=-1)
    per_sample = fit + (binary_cross_entropy(logit, continues) if learned_termination else 0.0)
    mse = jnp.mean(jnp.square(targets - mean), axis=(1, 2))
    return jnp.sum(jnp.mean(per_sample, axis=1)), mse


def imagine_batch(
    start_obs: jax.Array,
    horizon: int,
    key: jax.Array,
    *,
    policy_sample: Callable,
    model_step: Callable,
    unroll: bool = False,
) -> dict[str, jax.Array]:
    """``horizon`` imagined steps from ``start_obs [B, S]`` (a ``lax.scan`` over steps, fully
    unrolled with ``unroll``; the batch stepped together so that
    :meth:`~dmlac_jax.models.ModelEnsemble.step` can give each sample its own member).
    ``a~_j ~ pi(s~_j)``, ``(s~_{j+1}, r~_j, c_j) = model(s~_j, a~_j)``; one more action is drawn at
    ``s~_H``. Returns time-major ``states [H+1, B, S]`` (``s~_0..s~_H``),
    ``actions [H+1, B, A]``, ``log_probs [H+1, B]``, ``rewards [H, B]``, ``continuations [H, B]``."""
    chex.assert_rank(start_obs, 2)

    def step(obs, k):
        k_pi, k_model = jax.random.split(k)
        action, log_prob = policy_sample(obs, k_pi)
        next_obs, reward, cont = model_step(obs, action, k_model)
        return next_obs, (obs, action, log_prob, reward, cont)

    keys = jax.random.split(key, horizon + 1)
    last_obs, (states, actions, log_probs, rewards, conts) = jax.lax.scan(
        step, start_obs, keys[:horizon], unroll=unroll)
    last_action, last_log_prob = policy_sample(last_obs, keys[horizon])
    return {"states": jnp.concatenate([states, last_obs[None]]),
            "actions": jnp.concatenate([actions, last_action[None]]),
            "log_probs": jnp.concatenate([log_probs, last_log_prob[None]]),
            "rewards": rewards, "continuations": conts}


def branched_states(
    start_obs: jax.Array,
    steps: int,
    key: jax.Array,
    *,
    policy_sample: Callable,
    model_step: Callable,
    unroll: bool = False,
) -> jax.Array:
    """``[B, S]``: for every sample, one state drawn uniformly from ``s~_0..s~_k`` of a ``k = steps``
    step :func:`imagine_batch` rollout from ``start_obs [B, S]`` (MBPO's branched rollouts; DHMBPO
    starts its pathwise horizon from such states). Only the states before the imagined
    termination count: ``s~_j`` is eligible while ``prod_{i<j} c_i >= 0.5`` (``s~_0`` always is).
    Constant (no gradient flows through the draw)."""
    chex.assert_rank(start_obs, 2)
    k_roll, k_pick = jax.random.split(key)
    rollout = imagine_batch(start_obs, steps, k_roll, policy_sample=policy_sample, model_step=model_step,
                            unroll=unroll)
    # [k, B], s~_1..s~_k: a product of continuations in [0, 1] only falls, so this is a prefix.
    alive = jnp.cumprod(rollout["continuations"], axis=0) >= 0.5
    eligible = 1 + jnp.sum(alive, axis=0)  # [B]: s~_0..s~_{n-1} are eligible
    pick = jnp.floor(jax.random.uniform(k_pick, eligible.shape) * eligible).astype(jnp.int32)
    pick = jnp.minimum(pick, eligible - 1)
    states = jnp.take_along_axis(rollout["states"], pick[None, :, None], axis=0)[0]
    return sg(states)


def soft_i_step_returns(rollout: dict[str, jax.Array], bootstrap: jax.Array, alpha: float | jax.Array,
                        discount: float | jax.Array) -> jax.Array:
    """``[H, B]``: the ``i``-step returns (``i = 1..H``) of an :func:`imagine_batch` rollout with the
    soft rewards ``r~_j - alpha log pi(a~_j|s~_j)``, per-step discounts ``gamma c_j`` (so nothing
    after an imagined termination counts) and ``bootstrap [H, B]`` the values of ``s~_1..s~_H``."""
    soft_rewards = rollout["rewards"] - alpha * rollout["log_probs"][:-1]
    return i_step_returns(soft_rewards, bootstrap, discount * rollout["continuations"])


def pathwise_actor_loss(
    policy_params: Params,
    start_obs: jax.Array,
    alpha: float | jax.Array,
    discount: float | jax.Array,
    horizon: int,
    key: jax.Array,
    lam: float | None = None,
    *,
    policy_sample: Callable,
    model_step: Callable,
    terminal_value: Callable,
    unroll: bool = False,
) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """The H-step pathwise objective through the model, negated for descent:

        J(s_0) = sum_{j<H} gamma^j C_j (r~_j - alpha log pi(a~_j|s~_j)) + gamma^H C_H v(s~_H, a~_H)

    with ``C_j = prod_{k<j} c_k`` the imagined continuation and ``v`` = ``terminal_value(states,
    actions, log_probs) [H, B]`` (``V(s)``, or ``Q(s, a) - alpha log pi(a|s)``) at ``s~_1..s~_H``.
    ``lam=None`` takes the H-step objective alone; a number ``lam`` weights the ``h``-step
    objectives ``h = 1..H`` by ``lam^(h-1)`` (normalised). At H = 1 with a deterministic policy and
    V this is eq. 4.8. Gradients reach ``policy_params`` only (``policy_sample(params, obs, key)``;
    the model and the values are fixed closures). Returns ``(loss, (objective [B], log_prob_0 [B]))``."""
    chex.assert_rank(start_obs, 2)
    rollout = imagine_batch(start_obs, horizon, key, policy_sample=lambda o, k: policy_sample(policy_params, o, k),
                            model_step=model_step, unroll=unroll)
    if lam is None:  # only s~_H is bootstrapped: the value of the earlier states is not computed
        soft_rewards = rollout["rewards"] - alpha * rollout["log_probs"][:-1]
        discounts = discount * rollout["continuations"]
        before = jnp.concatenate([jnp.ones_like(discounts[:1]), jnp.cumprod(discounts, axis=0)[:-1]])
        tail = terminal_value(rollout["states"][-1:], rollout["actions"][-1:], rollout["log_probs"][-1:])[0]
        objective = jnp.sum(before * soft_rewards, axis=0) + jnp.prod(discounts, axis=0) * tail
    else:
        values = terminal_value(rollout["states"][1:], rollout["actions"][1:], rollout["log_probs"][1:])
        objective = lambda_weighted(soft_i_step_returns(rollout, values, alpha, discount), lam)
    return -jnp.mean(objective), (objective, rollout["log_probs"][0])


def imagined_value_targets(
    start_obs: jax.Array,
    n_step: int,
    lam: float | jax.Array,
    alpha: float | jax.Array,
    discount: float | jax.Array,
    key: jax.Array,
    *,
    policy_sample: Callable,
    model_step: Callable,
    bootstrap_value: Callable,
    unroll: bool = False,
    truncated: bool = False,
) -> jax.Array:
    """``[B]`` targets of V: eqs. 4.9-4.10 generalised. From real ``start_obs`` imagine ``n_step``
    steps with the (current) policy and the model; the ``i``-step returns use soft rewards, the
    continuation-masked discounts ``gamma c_j`` and ``bootstrap_value(states [n, B, S]) [n, B]``
    (the target V of ``s~_1..s~_n``); their lambda-return (:func:`lambda_weighted`, normalised or
    ``truncated``). Constant."""
    rollout = imagine_batch(start_obs, n_step, key, policy_sample=policy_sample, model_step=model_step,
                            unroll=unroll)
    returns = soft_i_step_returns(rollout, bootstrap_value(rollout["states"][1:]), alpha, discount)
    return sg(lambda_weighted(returns, lam, truncated))


def imagined_q_targets(
    reward: jax.Array,
    next_obs: jax.Array,
    terminated: jax.Array,
    n_step: int,
    lam: float | jax.Array,
    alpha: float | jax.Array,
    discount: float | jax.Array,
    key: jax.Array,
    *,
    policy_sample: Callable,
    model_step: Callable,
    bootstrap_q: Callable,
    unroll: bool = False,
    truncated: bool = False,
) -> jax.Array:
    """``[B]`` targets of Q for real transitions: ``y = r + gamma (1 - terminated) G(s')`` where
    ``G(s')`` is the lambda-return (:func:`lambda_weighted`: normalised weights ``lam^i``, or
    ``truncated``, ``i = 0..n-1``) of the ``i``-step soft returns imagined from ``s'`` over
    ``n - 1`` model steps, each bootstrapped with ``bootstrap_q(states, actions) - alpha log pi``.
    ``n_step = 1`` is SAC's target ``r + gamma (1 - d) (Q'(s', a') - alpha log pi(a'|s'))``;
    ``truncated`` with ``lam = 1`` is the ``n``-step return. Constant."""
    chex.assert_rank([reward, next_obs, terminated], [1, 2, 1])
    rollout, soft_q = _soft_q_rollout(next_obs, n_step, alpha, key, policy_sample, model_step, bootstrap_q, unroll)
    return _q_target(reward, terminated, rollout, soft_q, lam, alpha, discount, truncated)


def _soft_q_rollout(next_obs: jax.Array, n_step: int, alpha: float | jax.Array, key: jax.Array,
                    policy_sample: Callable, model_step: Callable, bootstrap_q: Callable,
                    unroll: bool) -> tuple[dict[str, jax.Array], jax.Array]:
    """The :func:`imagine_batch` rollout of ``n_step - 1`` steps from ``next_obs`` and the soft
    values ``Q'(s~_j, a~_j) - alpha log pi(a~_j|s~_j) [n, B]`` of its states."""
    rollout = imagine_batch(next_obs, n_step - 1, key, policy_sample=policy_sample, model_step=model_step,
                            unroll=unroll)
    return rollout, bootstrap_q(rollout["states"], rollout["actions"]) - alpha * rollout["log_probs"]


def _q_target(reward: jax.Array, terminated: jax.Array, rollout: dict[str, jax.Array], soft_q: jax.Array,
              lam: float | jax.Array, alpha: float | jax.Array, discount: float | jax.Array,
              truncated: bool) -> jax.Array:
    """``[B]``: ``reward + gamma (1 - terminated) G(s~_0)``, ``G`` the lambda-mix of the soft
    returns of ``rollout`` (from ``s~_0``) bootstrapped by ``soft_q [n, B]`` at ``s~_0..s~_{n-1}``."""
    if soft_q.shape[0] > 1:
        later = soft_i_step_returns(rollout, soft_q[1:], alpha, discount)
        soft_q = jnp.concatenate([soft_q[:1], later])
    not_done = 1.0 - terminated.astype(reward.dtype)
    return sg(reward + discount * not_done * lambda_weighted(soft_q, lam, truncated))


def imagined_q_path_targets(
    reward: jax.Array,
    next_obs: jax.Array,
    terminated: jax.Array,
    n_step: int,
    path_states: int,
    lam: float | jax.Array,
    alpha: float | jax.Array,
    discount: float | jax.Array,
    key: jax.Array,
    *,
    policy_sample: Callable,
    model_step: Callable,
    bootstrap_q: Callable,
    unroll: bool = False,
    truncated: bool = False,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """:func:`imagined_q_targets` (the same targets ``[B]`` of the real transitions, from the same
    key) and targets for the first ``k = path_states`` imagined pairs ``(s~_j, a~_j)`` of the
    same rollout from ``s' = s~_0`` (model-based value expansion's TD-k, Feinberg et al. 2018;
    DHMBPO regresses its critics at every state of its imagined rollout):

        y_j = r~_j + gamma c_j G(s~_{j+1}),   j = 0..k-1,  k <= n - 1,

    ``G(s~_{j+1})`` the lambda-mix of the ``n - 1 - j`` soft returns from ``s~_{j+1}`` within the
    rollout (its last state the 0-step one, ``Q'(s~_{n-1}, a~_{n-1}) - alpha log pi``). A pair
    counts with the probability of reaching it, ``w_j = (1 - terminated) prod_{i<j} c_i`` (no
    imagined state follows a real termination). Returns ``(targets [B], path)`` with ``path``'s
    ``obs [k, B, S]``, ``action [k, B, A]``, ``target [k, B]`` and ``weight [k, B]``, all constant."""
    chex.assert_rank([reward, next_obs, terminated], [1, 2, 1])
    if not 1 <= path_states <= n_step - 1:
        raise ValueError(f"path_states must be in [1, n_step - 1 = {n_step - 1}], got {path_states}")
    rollout, soft_q = _soft_q_rollout(next_obs, n_step, alpha, key, policy_sample, model_step, bootstrap_q, unroll)
    targets = _q_target(reward, terminated, rollout, soft_q, lam, alpha, discount, truncated)
    path_targets = []
    for j in range(path_states):  # the suffix of the rollout from s~_{j+1}, and the pair before it
        suffix = {name: x[j + 1:] for name, x in rollout.items()}
        path_targets.append(_q_target(rollout["rewards"][j], 1.0 - rollout["continuations"][j], suffix,
                                      soft_q[j + 1:], lam, alpha, discount, truncated))
    not_done = 1.0 - terminated.astype(reward.dtype)
    reach = jnp.cumprod(jnp.concatenate([not_done[None], rollout["continuations"][:path_states - 1]]), axis=0)
    path = {"obs": rollout["states"][:path_states], "action": rollout["actions"][:path_states],
            "target": jnp.stack(path_targets), "weight": reach}
    return targets, jax.tree.map(sg, path)


def ensemble_regression_loss(
    params: Params,
    predict: Callable,
    targets: jax.Array,
    weights: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """``sum_i mean_b w_b 1/2 (y_b - f_i(x_b))^2`` over ``N`` members, ``predict(params) [N, B]``
    (V or Q). Returns ``(loss, td_error [B])`` against the members' mean."""
    chex.assert_rank(targets, 1)
    errors = sg(targets)[None] - predict(params)
    loss = jnp.sum(jax.vmap(lambda e: weighted_mean(0.5 * jnp.square(e), weights))(errors))
    return loss, jnp.mean(errors, axis=0)
