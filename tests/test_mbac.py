"""The model-based agent (algo="mbac"): its losses against numpy and hand unrolls, the ensemble's
member independence and random-member step, the normaliser, the continuation mask, and runs
through every path (pure JAX with a checkpoint resume, the Gymnasium host loop)."""

import math
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax import Config, losses, train
from dmlac_jax.agents import MBAC, make_agent
from dmlac_jax.models import ModelEnsemble, Normalizer, RunningStats
from dmlac_jax.replay import Transition
from helpers import train_interrupted_after_first_checkpoint

TINY = dict(algo="mbac", env="pendulum", time_limit="standard", policy_hidden=(16,), embed_dim=16, sa_hidden=(16,),
            value_hidden=(16,), model_hidden=(16,), ensemble_size=3, horizon=2, n_step=2, batch_size=32,
            replay_capacity=512, updates_per_step=1, learning_starts=32, progress=False)


def test_gaussian_nll_and_its_gradient_against_numpy():
    rng = np.random.default_rng(0)
    m, v, t = (rng.normal(size=(4, 3)).astype(np.float32) for _ in range(3))
    expected = 0.5 * np.sum((t - m) ** 2 * np.exp(-v) + v + np.log(2 * np.pi), axis=-1)
    np.testing.assert_allclose(losses.gaussian_nll(m, v, t), expected, rtol=1e-5)
    # The same as -log of the density, from scipy's normal distribution with sigma = exp(v / 2).
    from scipy.stats import norm
    np.testing.assert_allclose(losses.gaussian_nll(m, v, t), -norm.logpdf(t, m, np.exp(0.5 * v)).sum(-1), rtol=1e-5)
    gm, gv = jax.grad(lambda m, v: losses.gaussian_nll(m, v, t).sum(), argnums=(0, 1))(m, v)
    np.testing.assert_allclose(gm, (m - t) * np.exp(-v), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(gv, 0.5 * (1 - (t - m) ** 2 * np.exp(-v)), rtol=1e-5, atol=1e-6)


def test_binary_cross_entropy_is_stable_and_matches_numpy():
    x = np.array([-50.0, -2.0, 0.0, 3.0, 50.0], np.float32)
    y = np.array([1.0, 0.0, 1.0, 1.0, 0.0], np.float32)
    x64 = x.astype(np.float64)  # log sigmoid(x) = -log(1 + e^-x), log(1 - sigmoid(x)) = -log(1 + e^x)
    expected = y * np.logaddexp(0, -x64) + (1 - y) * np.logaddexp(0, x64)
    np.testing.assert_allclose(losses.binary_cross_entropy(jnp.asarray(x), jnp.asarray(y)), expected, rtol=1e-5)


def test_running_stats_match_numpy():
    xs = np.random.default_rng(1).normal(3.0, 2.0, size=(50, 2)).astype(np.float32)
    stats = RunningStats.zeros(2)
    for x in xs:
        stats = stats.update(jnp.asarray(x))
    np.testing.assert_allclose(stats.mean, xs.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats.std, xs.std(0), rtol=1e-4)
    np.testing.assert_allclose(stats.standardize(jnp.asarray(xs[:3])), (xs[:3] - xs.mean(0)) / xs.std(0),
                               rtol=1e-4, atol=1e-5)
    assert float(RunningStats.zeros(2).update(jnp.ones(2)).std[0]) == 1.0  # one sample: no scale yet


def _ensemble(**kw):
    return ModelEnsemble(3, (-2.0,), (2.0,), **{"size": 4, "hidden": (8,), **kw})


def _normalizer(rng):
    n = Normalizer.zeros(3)
    for _ in range(20):
        s = jnp.asarray(rng.normal(size=3), jnp.float32)
        n = n.update(s, jnp.float32(rng.normal()), s + jnp.asarray(rng.normal(size=3) * 0.1, jnp.float32))
    return n


def test_model_targets_decode_back_to_next_state_and_reward():
    rng = np.random.default_rng(2)
    ens, norm = _ensemble(), _normalizer(rng)
    obs, nxt = jnp.asarray(rng.normal(size=(5, 3)), jnp.float32), jnp.asarray(rng.normal(size=(5, 3)), jnp.float32)
    r = jnp.asarray(rng.normal(size=5), jnp.float32)
    y = ens.targets(norm, obs, r, nxt)
    np.testing.assert_allclose(y[:, :3], (nxt - obs - norm.delta.mean) / norm.delta.std, rtol=1e-5, atol=1e-6)
    back_obs, back_r = ens.decode(norm, obs, y)
    np.testing.assert_allclose(back_obs, nxt, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(back_r, r, rtol=1e-5, atol=1e-5)


def test_ensemble_members_are_independent():
    ens = _ensemble()
    norm = _normalizer(np.random.default_rng(3))
    params = ens.init_params(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, 6, 3))
    act = jax.random.uniform(jax.random.PRNGKey(2), (4, 6, 1), minval=-2, maxval=2)
    targets = jax.random.normal(jax.random.PRNGKey(3), (4, 6, 4))
    continues = (jax.random.uniform(jax.random.PRNGKey(4), (4, 6)) > 0.3).astype(jnp.float32)
    member_apply = lambda p: ens.apply_members(p, norm, obs, act)  # noqa: E731

    def own_loss(p, i):  # member i's NLL and cross-entropy on its own minibatch, by hand
        mean, log_var, logit = member_apply(p)
        return (losses.gaussian_nll(mean[i], log_var[i], targets[i]).mean()
                + losses.binary_cross_entropy(logit[i], continues[i]).mean())

    own_grad = jax.jit(jax.grad(own_loss))  # member index traced: one compile for every member
    grad_1 = own_grad(params, 1)
    for leaf in jax.tree.leaves(grad_1):  # member 1's loss reaches member 1's parameters only
        assert all(float(jnp.abs(leaf[k]).sum()) == 0 for k in (0, 2, 3))
        assert float(jnp.abs(leaf[1]).sum()) > 0
    # The ensemble loss is the sum of the members' own losses, so its gradient for member k is
    # member k's own gradient.
    total = jax.jit(jax.grad(lambda p: losses.model_ensemble_loss(
        p, targets, continues, member_apply=member_apply, gaussian=True, learned_termination=True)[0]))(params)
    for k in range(4):
        own = own_grad(params, k)
        for a, b in zip(jax.tree.leaves(total), jax.tree.leaves(own)):
            np.testing.assert_allclose(a[k], b[k], rtol=1e-4, atol=1e-6)
    # Distinct members: different predictions for the same input.
    mean, _, _ = ens.apply_members(params, norm, jnp.broadcast_to(obs[0, :1], (4, 1, 3)),
                                   jnp.broadcast_to(act[0, :1], (4, 1, 1)))
    assert len(set(np.round(np.asarray(mean[:, 0, 0]), 5))) == 4


def test_random_member_step_gives_each_sample_one_whole_member():
    ens = _ensemble(gaussian=False)
    norm = _normalizer(np.random.default_rng(4))
    params = ens.init_params(jax.random.PRNGKey(0))
    b = 10  # not a multiple of the 4 members: padded
    obs = jax.random.normal(jax.random.PRNGKey(1), (b, 3))
    act = jax.random.uniform(jax.random.PRNGKey(2), (b, 1), minval=-2, maxval=2)
    step = jax.jit(ens.step)
    nxt, r, cont = step(params, norm, obs, act, jax.random.PRNGKey(5))
    tiled = lambda x: jnp.broadcast_to(x, (4,) + x.shape)  # noqa: E731
    mean, _, logit = jax.jit(ens.apply_members)(params, norm, tiled(obs), tiled(act))
    every_obs, every_r = ens.decode(norm, tiled(obs), mean)  # [4, b, 3], [4, b]
    chosen = []
    for i in range(b):
        match = [k for k in range(4) if np.allclose(every_obs[k, i], nxt[i], atol=1e-5)
                 and np.isclose(every_r[k, i], r[i], atol=1e-5)
                 and np.isclose(jax.nn.sigmoid(logit[k, i]), cont[i], atol=1e-6)]
        assert len(match) == 1, (i, match)
        chosen.append(match[0])
    assert len(set(chosen)) > 1  # not one member for the whole batch
    # The assignment is drawn from the key: some key moves sample 0 to another member.
    others = {int(np.argmin([np.abs(every_obs[k, 0] - step(params, norm, obs, act, jax.random.PRNGKey(s))[0][0]).sum()
                             for k in range(4)])) for s in range(6, 14)}
    assert len(others | {chosen[0]}) > 1
    # A batch smaller than the padding (2 samples, 4 members) still steps.
    assert ens.step(params, norm, obs[:2], act[:2], jax.random.PRNGKey(5))[0].shape == (2, 3)
    mean_next, _, _ = _ensemble(gaussian=False, member="mean").step(params, norm, obs, act, jax.random.PRNGKey(5))
    np.testing.assert_allclose(mean_next, every_obs.mean(0), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("gaussian", [False, True])
def test_disagreement_bonus_adds_the_members_spread_to_the_imagined_reward(gaussian):
    beta = 0.7
    plain = _ensemble(gaussian=gaussian)
    bonus = _ensemble(gaussian=gaussian, disagreement_bonus=beta)
    norm = _normalizer(np.random.default_rng(6))
    params = plain.init_params(jax.random.PRNGKey(3))
    b = 9
    obs = jax.random.normal(jax.random.PRNGKey(1), (b, 3))
    act = jax.random.uniform(jax.random.PRNGKey(2), (b, 1), minval=-2, maxval=2)
    tiled = lambda x: jnp.broadcast_to(x, (4,) + x.shape)  # noqa: E731
    mean, log_var, logit = plain.apply_members(params, norm, tiled(obs), tiled(act))
    key = jax.random.PRNGKey(5)
    eps = jax.random.normal(jax.random.split(key)[1], (b, 4)) if gaussian else jnp.zeros((b, 4))
    y = mean + jnp.exp(0.5 * log_var) * eps  # [4, b, 4]: every member's prediction with the step's noise
    every_obs, every_r = plain.decode(norm, tiled(obs), y)
    spread = np.mean(np.std(np.asarray(mean, np.float64)[..., :3], axis=0), axis=-1)  # [b]: population std
    nxt, r, cont = jax.jit(bonus.step)(params, norm, obs, act, key)
    chosen = []
    for i in range(b):  # each sample: one whole member's next state and continuation, its reward plus the bonus
        match = [k for k in range(4) if np.allclose(every_obs[k, i], nxt[i], atol=1e-5)
                 and np.isclose(every_r[k, i] + beta * spread[i], r[i], atol=1e-5)
                 and np.isclose(jax.nn.sigmoid(logit[k, i]), cont[i], atol=1e-6)]
        assert len(match) == 1, (i, match)
        chosen.append(match[0])
    assert len(set(chosen)) > 1 and spread.min() > 1e-3
    np.testing.assert_allclose(bonus.bonus(params, norm, obs, act), beta * spread, rtol=1e-5)
    # With the members' mixture the bonus is added to the mixture's reward.
    mixed = _ensemble(gaussian=gaussian, member="mean", disagreement_bonus=beta)
    _, r_mixed, _ = mixed.step(params, norm, obs, act, key)
    _, r_mixture, _ = _ensemble(gaussian=gaussian, member="mean").step(params, norm, obs, act, key)
    np.testing.assert_allclose(r_mixed, r_mixture + beta * spread, atol=1e-5)
    # Members that agree (every member a copy of member 0) give no bonus, and a finite gradient.
    same = jax.tree.map(lambda x: jnp.broadcast_to(x[:1], x.shape), params)
    _, r_same, _ = bonus.step(same, norm, obs, act, key)
    _, r_plain, _ = plain.step(same, norm, obs, act, key)
    np.testing.assert_allclose(r_same, r_plain, atol=1e-5)
    g_same = jax.grad(lambda a: bonus.bonus(same, norm, obs, a).sum())(act)
    assert np.all(np.isfinite(g_same))
    # The bonus is differentiable in the action (the policy's pathwise gradient can seek it out).
    g = jax.grad(lambda a: bonus.bonus(params, norm, obs, a).sum())(act)
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0


def test_disagreement_bonus_raises_the_q_targets_of_real_transitions_by_their_bonus():
    # n_step = 1: the Q target r + gamma (1 - d) Q'(s', a') imagines nothing, so the bonus enters
    # through the real reward: with the same key (same model update, batch and next actions) the
    # mean target moves by the mean bonus of the batch under the updated model.
    cfg = dict(TINY, n_step=1)
    plain = make_agent(Config(**cfg), 3, [-2.0], [2.0])
    bonus = make_agent(Config(**cfg, disagreement_bonus=2.0), 3, [-2.0], [2.0])
    state, replay = _fill(plain)
    key = jax.random.PRNGKey(1)
    new, _, m_plain = jax.jit(plain.update_once)(state, replay, key)
    _, _, m_bonus = jax.jit(bonus.update_once)(state, replay, key)
    batch = plain.replay_buffer.sample_uniform(replay, jax.random.split(key, 6)[1], cfg["batch_size"]).batch
    expected = bonus.model.bonus(new.model.params, new.model.normalizer, batch.obs, batch.action)
    assert float(jnp.mean(expected)) > 1e-3
    np.testing.assert_allclose(float(m_bonus["value_target"] - m_plain["value_target"]), float(jnp.mean(expected)),
                               rtol=1e-4, atol=1e-6)


def test_disagreement_bonus_is_validated_and_off_by_default():
    assert Config(algo="mbac").disagreement_bonus == 0.0
    assert make_agent(Config(**TINY), 3, [-2.0], [2.0]).model.disagreement_bonus == 0.0
    for kw, match in ((dict(algo="mbac", disagreement_bonus=-1.0), "must be a number >= 0"),
                      (dict(algo="mbac", disagreement_bonus=1.0, ensemble_size=1), "ensemble_size >= 2"),
                      (dict(algo="sac", disagreement_bonus=1.0), "algo='mbac' only")):
        with pytest.raises(ValueError, match=f"Config.disagreement_bonus=.*{match}"):
            Config(**kw)


def _linear_world():
    """A known 1-D world for hand unrolls: s' = s + a, r = -s^2 - 0.1 a^2, continuation c(s)."""
    def model_step(obs, action, key, cont=lambda s: jnp.ones(s.shape[:-1])):
        return obs + action, -obs[..., 0] ** 2 - 0.1 * action[..., 0] ** 2, cont(obs)
    policy = lambda w, obs, key: (w * obs, jnp.zeros(obs.shape[:-1]))  # noqa: E731
    return model_step, policy


def test_pathwise_objective_equals_a_hand_unroll_and_is_eq_4_8_at_h1():
    model_step, policy = _linear_world()
    v = lambda s: 2.0 * s[..., 0] - s[..., 0] ** 2  # noqa: E731
    s0 = jnp.array([[0.5], [-1.0]])
    w, gamma = jnp.float32(-0.3), 0.9

    def by_hand(w, h):
        s, total = s0[:, 0], 0.0
        for j in range(h):
            a = w * s
            total = total + gamma ** j * (-s ** 2 - 0.1 * a ** 2)
            s = s + a
        return total + gamma ** h * (2.0 * s - s ** 2)

    for h in (1, 3):
        loss, (objective, _) = losses.pathwise_actor_loss(
            w, s0, 0.0, gamma, h, jax.random.PRNGKey(0), policy_sample=policy, model_step=model_step,
            terminal_value=lambda s, a, lp: v(s))
        np.testing.assert_allclose(objective, by_hand(w, h), rtol=1e-5)
        g = jax.grad(lambda w: losses.pathwise_actor_loss(
            w, s0, 0.0, gamma, h, jax.random.PRNGKey(0), policy_sample=policy, model_step=model_step,
            terminal_value=lambda s, a, lp: v(s))[0])(w)
        np.testing.assert_allclose(g, jax.grad(lambda w: -jnp.mean(by_hand(w, h)))(w), rtol=1e-4)
    # H = 1 with the deterministic policy and V is eq. 4.8, as DMLAC's loss computes it.
    apply = dict(policy_apply=lambda w, s: w * s, transition_apply=lambda p, s, a: s + a,
                 reward_apply=lambda p, s, a: -s[..., 0] ** 2 - 0.1 * a[..., 0] ** 2,
                 value_apply=lambda p, s: v(s))
    dmlac_loss, dmlac_obj = losses.dmlac_policy_loss(w, None, None, None, s0, gamma, **apply)
    loss, (objective, _) = losses.pathwise_actor_loss(
        w, s0, 0.0, gamma, 1, jax.random.PRNGKey(0), policy_sample=policy, model_step=model_step,
        terminal_value=lambda s, a, lp: v(s))
    np.testing.assert_allclose(objective, dmlac_obj, rtol=1e-6)
    np.testing.assert_allclose(loss, dmlac_loss, rtol=1e-6)


def test_lambda_weighted_actor_objective_mixes_horizons():
    model_step, policy = _linear_world()
    v = lambda s: -3.0 * s[..., 0] ** 2  # noqa: E731
    s0, w = jnp.array([[0.7]]), jnp.float32(-0.5)
    common = dict(policy_sample=policy, model_step=model_step, terminal_value=lambda s, a, lp: v(s))
    h_step = [losses.pathwise_actor_loss(w, s0, 0.0, 0.9, h, jax.random.PRNGKey(0), **common)[1][0] for h in (1, 2, 3)]
    lam = 0.5
    _, (mixed, _) = losses.pathwise_actor_loss(w, s0, 0.0, 0.9, 3, jax.random.PRNGKey(0), lam, **common)
    np.testing.assert_allclose(mixed, (h_step[0] + lam * h_step[1] + lam ** 2 * h_step[2]) / (1 + lam + lam ** 2),
                               rtol=1e-5)


def test_continuation_mask_zeroes_everything_after_an_imagined_termination():
    # The world terminates (continuation 0) on the step leaving s >= 1; every reward and value after
    # it must vanish, whatever they are.
    model_step, policy = _linear_world()
    terminating = lambda o, a, k: model_step(o, a, k, cont=lambda s: (s[..., 0] < 1.0).astype(jnp.float32))  # noqa: E731
    s0 = jnp.array([[0.5]])
    w = jnp.float32(1.0)  # s: 0.5 -> 1 -> 2 -> 4: the second step (from s = 1) terminates
    common = dict(policy_sample=policy, model_step=terminating)
    obj = lambda v: losses.pathwise_actor_loss(w, s0, 0.0, 0.9, 4, jax.random.PRNGKey(0),  # noqa: E731
                                               terminal_value=lambda s, a, lp: v(s), **common)[1][0]
    a0 = 0.5
    first_two = -(0.5 ** 2) - 0.1 * a0 ** 2 + 0.9 * (-(1.0 ** 2) - 0.1 * 1.0 ** 2)
    np.testing.assert_allclose(obj(lambda s: 1e6 + s[..., 0]), first_two, rtol=1e-6)
    # The imagined value targets are masked the same way (lambda over horizons 1..3).
    common = dict(policy_sample=lambda o, k: policy(w, o, k), model_step=terminating)
    targets = losses.imagined_value_targets(s0, 3, 0.0, 0.0, 0.9, jax.random.PRNGKey(0),
                                            bootstrap_value=lambda s: 7.0 + 0 * s[..., 0], **common)
    np.testing.assert_allclose(targets, -(0.5 ** 2) - 0.1 * 0.25 + 0.9 * 7.0, rtol=1e-6)  # lam = 0: 1 step
    targets = losses.imagined_value_targets(s0, 3, 1.0, 0.0, 0.9, jax.random.PRNGKey(0),
                                            bootstrap_value=lambda s: 7.0 + 0 * s[..., 0], **common)
    r0, r1 = -(0.25) - 0.025, -1.0 - 0.1
    returns = [r0 + 0.9 * 7.0, r0 + 0.9 * r1, r0 + 0.9 * r1]  # after termination: nothing more
    np.testing.assert_allclose(targets, np.mean(returns), rtol=1e-6)
    targets = losses.imagined_value_targets(s0, 3, 1.0, 0.0, 0.9, jax.random.PRNGKey(0), truncated=True,
                                            bootstrap_value=lambda s: 7.0 + 0 * s[..., 0], **common)
    np.testing.assert_allclose(targets, returns[-1], rtol=1e-6)  # truncated, lam = 1: the 3-step return


def test_q_targets_by_hand_and_one_step_is_the_sac_target():
    model_step, _ = _linear_world()
    log_p = 0.3
    policy = lambda obs, key: (-0.5 * obs, jnp.full(obs.shape[:-1], log_p))  # noqa: E731
    q = lambda s, a: s[..., 0] + 2 * a[..., 0]  # noqa: E731
    r, s1, term = jnp.array([1.0, -1.0]), jnp.array([[0.4], [2.0]]), jnp.array([False, True])
    alpha, gamma = 0.2, 0.9
    y1 = losses.imagined_q_targets(r, s1, term, 1, 0.5, alpha, gamma, jax.random.PRNGKey(0),
                                   policy_sample=policy, model_step=model_step, bootstrap_q=q)
    sac = losses.sac_critic_targets(None, None, jnp.log(alpha), r, s1, term, gamma, jax.random.PRNGKey(0),
                                    policy_sample=lambda p, o, k: policy(o, k),
                                    q_apply=lambda p, s, a: q(s, a)[None])
    np.testing.assert_allclose(y1, sac, rtol=1e-6)
    # Two steps, lam = 0.5: G = (G0 + 0.5 G1) / 1.5 with G0 = soft Q(s'), G1 = soft r~ + gamma soft Q(s~_1).
    y2 = losses.imagined_q_targets(r, s1, term, 2, 0.5, alpha, gamma, jax.random.PRNGKey(0),
                                   policy_sample=policy, model_step=model_step, bootstrap_q=q)
    s = np.array([0.4, 2.0])
    a = -0.5 * s
    g0 = s + 2 * a - alpha * log_p
    s_1 = s + a
    g1 = (-s ** 2 - 0.1 * a ** 2 - alpha * log_p) + gamma * (s_1 + 2 * (-0.5 * s_1) - alpha * log_p)
    expected = np.array([1.0, -1.0]) + gamma * np.array([1.0, 0.0]) * (g0 + 0.5 * g1) / 1.5
    np.testing.assert_allclose(y2, expected, rtol=1e-5)
    # Truncated weights: G = 0.5 G0 + 0.5 G1 at lam = 0.5, and the 2-step return G1 at lam = 1.
    for lam, g in ((0.5, 0.5 * g0 + 0.5 * g1), (1.0, g1)):
        y_trunc = losses.imagined_q_targets(r, s1, term, 2, lam, alpha, gamma, jax.random.PRNGKey(0),
                                            policy_sample=policy, model_step=model_step, bootstrap_q=q,
                                            truncated=True)
        np.testing.assert_allclose(y_trunc, np.array([1.0, -1.0]) + gamma * np.array([1.0, 0.0]) * g, rtol=1e-5)
    # An imagined termination on the first model step (continuation 0) leaves only r~_0 in G1.
    ending = lambda o, a, k: (*model_step(o, a, k)[:2], jnp.zeros(o.shape[:-1]))  # noqa: E731
    y_end = losses.imagined_q_targets(r, s1, term, 2, 0.5, alpha, gamma, jax.random.PRNGKey(0),
                                      policy_sample=policy, model_step=ending, bootstrap_q=q)
    g1_end = -s ** 2 - 0.1 * a ** 2 - alpha * log_p
    np.testing.assert_allclose(y_end, np.array([1.0, -1.0]) + gamma * np.array([1.0, 0.0]) * (g0 + 0.5 * g1_end) / 1.5,
                               rtol=1e-5)


def test_bad_settings_name_the_field():
    for field, value in (("ensemble_size", 0), ("horizon", 0), ("model_kind", "flow"), ("value_kind", "a"),
                         ("actor_lambda", 2.0), ("grad_clip", 0.0), ("reset_every", 0), ("matmul_precision", "x"),
                         ("lambda_weights", "mean")):
        with pytest.raises(ValueError, match=f"Config.{field}="):
            Config(algo="mbac", **{field: value})
    with pytest.raises(ValueError, match="Config.replay="):
        Config(algo="mbac", replay="prioritized")
    with pytest.raises(ValueError, match="Config.model_log_var_bounds="):  # Gaussian-only option
        Config(algo="mbac", model_kind="deterministic", model_log_var_bounds=(-5.0, 0.0))
    with pytest.raises(ValueError, match="Config.target_entropy="):
        Config(algo="mbac", policy_kind="deterministic", target_entropy=-1.0)
    with pytest.raises(ValueError, match="Config.reset_every="):
        Config(algo="sac", reset_every=10)
    with pytest.raises(ValueError, match="Config.lambda_weights='truncated': applies to algo='mbac' only"):
        Config(algo="sac", lambda_weights="truncated")
    assert Config(algo="mbac").effective_replay == "uniform" and Config().effective_replay == "prioritized"


def test_temperature_moves_towards_the_target_entropy():
    # One agent (target entropy -A = -1), two policies: log_std 0 (entropy near its maximum, about
    # log 4 on [-2, 2], above the target: alpha must fall) and log_std at its lower bound (entropy
    # far below: alpha must rise), through MBAC's own update, compiled once.
    agent = make_agent(Config(**TINY), 3, [-2.0], [2.0])
    assert isinstance(agent, MBAC) and agent.target_entropy == -1.0
    state, replay = _fill(agent)
    update = jax.jit(agent.update_once)
    lo, hi = agent.config.log_std_bounds
    for log_std, direction in ((0.0, -1), (lo, 1)):
        raw = np.arctanh(np.clip(2 * (log_std - lo) / (hi - lo) - 1, -1 + 1e-6, 1 - 1e-6))
        params = jax.tree.map(lambda x: x, state.policy.params)
        out = params["params"]["mlp"][f"Dense_{len(TINY['policy_hidden'])}"]
        out["kernel"] = out["kernel"].at[:, 1].set(0.0)  # the output's second half is log_std's raw value
        out["bias"] = out["bias"].at[1].set(raw)
        start = state.replace(policy=state.policy.replace(params=params))
        new, _, metrics = update(start, replay, jax.random.PRNGKey(1))
        assert np.sign(float(metrics["entropy"]) - agent.target_entropy) == -direction, float(metrics["entropy"])
        change = float(new.temperature.params["log_alpha"] - state.temperature.params["log_alpha"])
        assert np.sign(change) == direction, (log_std, change)


def _fill(agent, n=64, seed=0, reward=None):
    """``n`` random transitions of a linear world (reward ``-|s|^2``, or the constant ``reward``)."""
    rng = np.random.default_rng(seed)
    state = agent.init(jax.random.PRNGKey(seed))
    buf = agent.replay_buffer
    replay = buf.init(Transition(jnp.zeros(3), jnp.zeros(1), jnp.zeros(()), jnp.zeros(3), jnp.zeros((), bool)))
    store = jax.jit(lambda st, rp, tr: (agent.observe(st, tr), buf.add(rp, tr)))  # one compile, n calls
    for _ in range(n):
        s = rng.normal(size=3).astype(np.float32)
        a = rng.uniform(-2, 2, size=1).astype(np.float32)
        r = -np.sum(s ** 2) if reward is None else reward
        tr = Transition(jnp.asarray(s), jnp.asarray(a), jnp.float32(r), jnp.asarray(s * 0.9 + a[0] * 0.1),
                        jnp.bool_(False))
        state, replay = store(state, replay, tr)
    return state, replay


@pytest.mark.parametrize("overrides", [dict(), dict(value_kind="v", policy_kind="deterministic",
                                                    model_kind="deterministic", model_member="mean",
                                                    termination="none", actor_lambda=0.7, grad_clip=1.0),
                                       dict(disagreement_bonus=0.5), dict(model_dropout=0.01),
                                       dict(model_updates=2), dict(normalize_actor_critic=True),
                                       dict(lambda_weights="truncated", lam=1.0), dict(critic_path_states=1)])
def test_update_changes_every_learner_and_is_finite(overrides):
    agent = make_agent(Config(**{**TINY, **overrides}), 3, [-2.0], [2.0])
    state, replay = _fill(agent)
    new, _, metrics = jax.jit(agent.update_once)(state, replay, jax.random.PRNGKey(1))
    assert all(np.isfinite(float(v)) for v in metrics.values()), metrics
    for name in ("policy", "critic"):
        before, after = jax.tree.leaves(getattr(state, name).params), jax.tree.leaves(getattr(new, name).params)
        assert any(not np.array_equal(a, b) for a, b in zip(before, after)), name
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(state.model.params),
                                                        jax.tree.leaves(new.model.params)))
    assert int(new.updates) == 1
    moved = not np.array_equal(state.temperature.params["log_alpha"], new.temperature.params["log_alpha"])
    assert moved == (agent.config.policy_kind == "gaussian")  # a deterministic policy has no temperature


def test_resets_restore_fresh_learners_and_keep_the_model():
    agent = make_agent(Config(**{**TINY, "reset_every": 2}), 3, [-2.0], [2.0])
    state, replay = _fill(agent)
    update = jax.jit(agent.update_once)
    once, _, _ = update(state, replay, jax.random.PRNGKey(1))
    twice, _, _ = update(once, replay, jax.random.PRNGKey(2))
    fresh = agent._init_learners(jax.random.fold_in(jax.random.split(jax.random.PRNGKey(2), 6)[5], 2))
    for got, want in zip(jax.tree.leaves(twice.policy.params), jax.tree.leaves(fresh[0].params)):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)  # jitted vs eager initialisation
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(once.model.params),
                                                        jax.tree.leaves(twice.model.params)))  # model trained on
    assert not np.array_equal(jax.tree.leaves(once.policy.params)[0], jax.tree.leaves(twice.policy.params)[0])


def test_trains_resumes_bit_exactly_and_evaluates(tmp_path, monkeypatch):
    from dmlac_jax.evaluation import evaluate

    c = Config(**TINY, total_steps=120, num_seeds=2, chunk_size=60)
    full = train(c)
    assert math.isfinite(float(full.rewards.sum())) and set(full.metrics) >= {"model_loss", "policy_loss", "alpha"}
    train_interrupted_after_first_checkpoint(c, str(tmp_path), monkeypatch)
    resumed = train(c, checkpoint_dir=str(tmp_path))
    np.testing.assert_array_equal(resumed.rewards, full.rewards)
    for a, b in zip(jax.tree.leaves(resumed.agent), jax.tree.leaves(full.agent)):
        np.testing.assert_array_equal(a, b)
    # The normaliser saw every transition of each seed.
    np.testing.assert_array_equal(np.asarray(full.agent.model.normalizer.obs.count), [120.0, 120.0])
    returns = evaluate(full, "Pendulum-v1", episodes=1)
    assert np.asarray(returns).shape[0] == 2 and np.all(np.asarray(returns) < 0)


@pytest.mark.slow
def test_gymnasium_host_loop_runs_the_same_agent():
    r = train(Config(**{**TINY, "env": "Pendulum-v1"}, total_steps=64, num_seeds=2))
    assert r.rewards.shape == (2, 64) and np.isfinite(r.metrics["critic_loss"][:, -1]).all()


def test_gradient_clipping_is_member_by_member():
    from dmlac_jax.agents.common import clip_members

    grads = {"w": jnp.array([[3.0, 4.0], [0.3, 0.4], [30.0, 40.0]])}  # member norms 5, 0.5, 50
    clipped = clip_members(grads, 1.0)["w"]
    np.testing.assert_allclose(clipped, [[0.6, 0.8], [0.3, 0.4], [0.6, 0.8]], rtol=1e-6)  # member 1 untouched
    assert clip_members(grads, None) is grads


def test_branched_states_draw_uniformly_from_the_rollout_before_its_termination():
    # s' = s + 1 (the policy acts 0): a k-step rollout from s holds s, s+1, ..., s+k; every pick
    # is one of them, each about equally often. A continuation of 0.3 after the first imagined
    # step leaves s~_0 and s~_1 eligible (prod c = 1, then 0.3 < 0.5).
    policy = lambda obs, key: (jnp.zeros(obs.shape[:-1] + (1,)), jnp.zeros(obs.shape[:-1]))  # noqa: E731
    start = jnp.tile(jnp.arange(4.0)[:, None] * 10.0, (1000, 2))[:4000]  # [4000, 2]: rows 0, 10, 20, 30

    def model_step(cont):
        return lambda obs, action, key: (obs + 1.0, jnp.zeros(obs.shape[:1]), cont(obs))

    always = model_step(lambda s: jnp.ones(s.shape[:1]))
    picked = losses.branched_states(start, 3, jax.random.PRNGKey(0), policy_sample=policy, model_step=always)
    offset = np.asarray(picked - start)
    assert np.all(offset[:, 0] == offset[:, 1]) and set(np.unique(offset[:, 0])) == {0.0, 1.0, 2.0, 3.0}
    counts = np.bincount(offset[:, 0].astype(int), minlength=4)
    np.testing.assert_allclose(counts / len(offset), 0.25, atol=0.03)  # 4000 draws: sd 0.007
    # Continuation 1 from s~_0 (rows at 0 and 20: even tens), 0.3 from s~_1 on: only s~_0, s~_1.
    first_only = model_step(lambda s: jnp.where(s[:, 0] % 10 == 0, 1.0, 0.3))
    picked = losses.branched_states(start, 3, jax.random.PRNGKey(1), policy_sample=policy, model_step=first_only)
    offset = np.asarray(picked - start)[:, 0]
    assert set(np.unique(offset)) == {0.0, 1.0}
    np.testing.assert_allclose(np.mean(offset), 0.5, atol=0.03)
    # An imagined termination at the first step leaves the replay state alone.
    ends = model_step(lambda s: jnp.zeros(s.shape[:1]))
    picked = losses.branched_states(start, 3, jax.random.PRNGKey(2), policy_sample=policy, model_step=ends)
    np.testing.assert_array_equal(picked, start)


def test_imagined_rows_replace_the_first_share_of_the_critics_batch():
    agent = make_agent(Config(**TINY, critic_imagined_fraction=0.25), 3, [-2.0], [2.0])
    state, replay = _fill(agent)
    batch = agent.replay_buffer.sample_uniform(replay, jax.random.PRNGKey(3), 32).batch
    starts = batch.obs[::-1] + 5.0  # any states
    model_step = agent.model_step(state.model)
    policy = partial(agent.policy_sample, state.model.normalizer, state.policy.params)
    key = jax.random.PRNGKey(4)
    mixed = agent.with_imagined_rows(batch, starts, model_step, policy, key)
    k_pi, k_model = jax.random.split(key)
    action, _ = policy(starts[:8], k_pi)
    next_obs, reward, cont = model_step(starts[:8], action, k_model)
    for got, want in ((mixed.obs[:8], starts[:8]), (mixed.action[:8], action), (mixed.next_obs[:8], next_obs),
                      (mixed.reward[:8], reward), (mixed.terminated[:8], 1.0 - cont)):
        np.testing.assert_allclose(got, want, rtol=1e-6)
    for got, want in zip(mixed, batch):
        np.testing.assert_array_equal(got[8:], np.asarray(want[8:], np.float32))
    assert mixed.terminated.dtype == jnp.float32 and np.all((mixed.terminated[:8] > 0) & (mixed.terminated[:8] < 1))


def test_an_all_imagined_critic_batch_ignores_the_replay_rewards():
    # critic_imagined_fraction=1: every critic row is imagined, so the critics' update cannot
    # depend on the stored rewards (the model's update, which fits them, is held fixed by a
    # learning rate of 1e-30, far below a float32 step of its weights); at the default it does.
    def critic_after(fraction, reward_shift):
        agent = make_agent(Config(**TINY, model_lr=1e-30, critic_imagined_fraction=fraction, branch_steps=2),
                           3, [-2.0], [2.0])
        state, replay = _fill(agent)
        replay = replay.replace(data=replay.data._replace(reward=replay.data.reward + reward_shift))
        new, _, _ = jax.jit(agent.update_once)(state, replay, jax.random.PRNGKey(1))
        return jax.tree.leaves(new.critic.params)

    for a, b in zip(critic_after(1.0, 0.0), critic_after(1.0, 3.0)):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(critic_after(0.0, 0.0), critic_after(0.0, 3.0)))


def test_branching_is_validated_and_off_by_default():
    c = Config(algo="mbac")
    assert c.branch_steps == 0 and c.critic_imagined_fraction == 0.0
    for kw, match in ((dict(branch_steps=-1), "integer >= 0"), (dict(branch_steps=1.5), "integer >= 0"),
                      (dict(critic_imagined_fraction=1.5), r"in \[0, 1\]"),
                      (dict(critic_imagined_fraction=0.001, batch_size=64), "no imagined row")):
        field = next(iter(kw))
        with pytest.raises(ValueError, match=f"Config.{field}=.*{match}"):
            Config(algo="mbac", **kw)
    with pytest.raises(ValueError, match="Config.branch_steps=.*algo='mbac' only"):
        Config(algo="sac", branch_steps=3)
    assert Config.preset("pendulum-v1", algo="sac").branch_steps == 0


def test_an_unrolled_imagination_computes_the_rolled_scans_update():
    """unroll_imagination=True runs the same update as one program per imagined step: every
    learner after an update (with branching and imagined rows too) equals the rolled scan's to
    float32 rounding; a rollout of horizon 0 (n_step=1's Q target) too."""
    def after(unroll, **kw):
        agent = make_agent(Config(**{**TINY, "unroll_imagination": unroll, **kw}), 3, [-2.0], [2.0])
        state, replay = _fill(agent)
        new, _, metrics = jax.jit(agent.update_once)(state, replay, jax.random.PRNGKey(1))
        return new, metrics

    kw = dict(horizon=3, branch_steps=2, critic_imagined_fraction=0.5)
    for unroll in (False, True):  # the setting reaches the actor's scan over its 3 steps
        agent = make_agent(Config(**{**TINY, "unroll_imagination": unroll, **kw}), 3, [-2.0], [2.0])
        state, replay = _fill(agent, 40)
        jaxpr = str(jax.make_jaxpr(agent.update_once)(state, replay, jax.random.PRNGKey(1)))
        assert ("unroll=3" in jaxpr) == unroll and "unroll=1" in jaxpr  # n_step=2: a 1-step scan
    (rolled, m_rolled), (unrolled, m_unrolled) = after(False, **kw), after(True, **kw)
    for a, b in zip(jax.tree.leaves(rolled), jax.tree.leaves(unrolled)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-5, atol=2e-6)
    for k in m_rolled:
        np.testing.assert_allclose(float(m_rolled[k]), float(m_unrolled[k]), rtol=2e-5, atol=2e-6)
    policy = lambda o, k: (jnp.tanh(o[:, :1]), jnp.zeros(o.shape[0]))  # noqa: E731
    model = lambda o, a, k: (0.9 * o + 0.1 * a, jnp.sum(o, -1), jnp.ones(o.shape[0]))  # noqa: E731
    start = jnp.arange(12.0).reshape(4, 3) / 10
    for horizon in (0, 1, 3):
        rolled, unrolled = (losses.imagine_batch(start, horizon, jax.random.PRNGKey(0), policy_sample=policy,
                                                 model_step=model, unroll=u) for u in (False, True))
        for k in rolled:
            np.testing.assert_allclose(rolled[k], unrolled[k], rtol=1e-6)
    jaxpr = str(jax.make_jaxpr(lambda o: losses.imagine_batch(o, 3, jax.random.PRNGKey(0), policy_sample=policy,
                                                               model_step=model, unroll=True))(start))
    assert "unroll=3" in jaxpr
    with pytest.raises(ValueError, match="Config.unroll_imagination=.*True or False"):
        Config(algo="mbac", unroll_imagination=1)
    with pytest.raises(ValueError, match="Config.unroll_imagination=.*algo='mbac' only"):
        Config(algo="sac", unroll_imagination=True)


def test_a_scaled_critic_maps_its_outputs_by_the_rewards_running_statistics():
    agent = make_agent(Config(**{**TINY, "critic_scale": "reward", "discount": 0.9}), 3, [-2.0], [2.0])
    state, replay = _fill(agent)
    rewards = np.asarray(replay.data.reward[:64], np.float64)
    center, width = agent.value_scale(state.model.normalizer)
    assert float(center) == pytest.approx(rewards.mean() / 0.1, rel=1e-5)
    assert float(width) == pytest.approx(rewards.std() / 0.1, rel=1e-4)  # population std
    obs, action = jnp.ones((4, 3)), jnp.zeros((4, 1))
    plain = make_agent(Config(**{**TINY, "discount": 0.9}), 3, [-2.0], [2.0])
    raw = plain.critic_values(state.critic.params, state.model.normalizer, obs, action)
    np.testing.assert_allclose(agent.critic_values(state.critic.params, state.model.normalizer, obs, action),
                               center + width * raw, rtol=1e-6)
    assert plain.value_scale(state.model.normalizer) is None  # off


def test_a_scaled_critic_starts_at_the_value_of_a_constant_reward():
    # Every reward is c = -3: Q = c / (1 - gamma) = -30 everywhere. Critics whose networks output 0
    # are exactly that when scaled, so the update's targets (imagined rewards, scaled bootstraps)
    # meet their predictions; unscaled, the predictions are 0 and the targets a short return.
    losses_by_scale = {}
    for scale in ("reward", "none"):
        config = Config(**{**TINY, "critic_scale": scale, "discount": 0.9, "lam": 0.5,
                           "policy_kind": "deterministic", "termination": "none"})
        agent = make_agent(config, 3, [-2.0], [2.0])
        state, replay = _fill(agent, reward=-3.0)
        zero = jax.tree.map(jnp.zeros_like, state.critic.params)
        state = state.replace(critic=state.critic.replace(params=zero, target_params=zero))
        _, _, metrics = jax.jit(agent.update_once)(state, replay, jax.random.PRNGKey(1))
        losses_by_scale[scale] = float(metrics["critic_loss"])
        # The actor's objective over H = 2 imagined steps, c + gamma c + gamma^2 Q: -30 when scaled
        # (Q = -30); unscaled, Q is near 0 (one critic step from 0) and the objective -5.7.
        assert float(metrics["policy_loss"]) == pytest.approx(30.0 if scale == "reward" else 5.7, abs=0.1)
        target = float(metrics["value_target"])
        # Unscaled: r + gamma G(s'), G the lam-weighted mean (lam = 0.5) of the bootstrap Q = 0
        # and the 2-step return c + gamma 0: weights 1/1.5 and 0.5/1.5.
        unscaled = -3.0 + 0.9 * (0.5 / 1.5) * -3.0
        assert target == pytest.approx(-30.0 if scale == "reward" else unscaled, abs=1e-2)
    assert losses_by_scale["reward"] < 1e-6, losses_by_scale
    # Two critics, each 1/2 (target - 0)^2.
    assert losses_by_scale["none"] == pytest.approx(2 * 0.5 * unscaled ** 2, rel=1e-4), losses_by_scale


def test_critic_scale_is_validated_and_mbacs_alone():
    with pytest.raises(ValueError, match="Config.critic_scale='quantile': must be one of"):
        Config(algo="mbac", critic_scale="quantile")
    with pytest.raises(ValueError, match="Config.critic_scale='reward': applies to algo='mbac' only"):
        Config(algo="sac", critic_scale="reward")
    with pytest.raises(ValueError, match="Config.critic_scale=.*needs discount < 1"):
        Config(algo="mbac", env="mountaincar", critic_scale="reward", discount=1.0)
    assert Config().critic_scale == "none"


def _mbac_md_defaults() -> dict[str, str]:
    """``{field: default text}`` from docs/MBAC.md's table: every "`field` (default)" in its last
    column, the default cut at a ':' or ';' that explains it ("None: -dim A", "0: off")."""
    import os
    import re
    path = os.path.join(os.path.dirname(__file__), os.pardir, "docs", "MBAC.md")
    rows = [line for line in open(path) if line.startswith("| ") and line.count("|") >= 4]
    found = {}
    for row in rows:
        cell = row.rstrip().rstrip("|").rsplit("|", 1)[-1]
        for m in re.finditer(r"`(\w+)` \(", cell):
            depth, i = 1, m.end()
            while depth:
                depth += {"(": 1, ")": -1}.get(cell[i], 0)
                i += 1
            found[m.group(1)] = re.split(r"[:;]", cell[m.end():i - 1])[0].strip()
    return found


def test_the_docs_table_gives_each_fields_true_default():
    """docs/MBAC.md's table of mbac's fields states each default as Config has it."""
    import ast
    documented = _mbac_md_defaults()
    assert {"ensemble_size", "model_lr", "alpha_lr", "init_temperature", "log_std_bounds", "n_step",
            "lam", "tau", "critic_scale", "matmul_precision"} <= set(documented)
    for field, text in documented.items():
        assert hasattr(Config, field), field
        assert ast.literal_eval(text) == getattr(Config, field), (field, text, getattr(Config, field))


def test_model_dropout_is_unbiased_member_by_member_and_off_outside_fitting():
    """With a dropout key each member drops hidden units with its own masks, scaled so that the
    expected output is the full network's (one hidden layer: the output is linear in it); without
    a key, the same parameters give the network without dropout exactly."""
    rate = 0.25
    ens, plain = _ensemble(hidden=(32,), dropout=rate), _ensemble(hidden=(32,))
    norm = _normalizer(np.random.default_rng(5))
    params = plain.init_params(jax.random.PRNGKey(0))  # dropout has no parameters of its own
    assert jax.tree.structure(params) == jax.tree.structure(ens.init_params(jax.random.PRNGKey(0)))
    rows = 40_000
    obs = jnp.broadcast_to(jnp.array([0.3, -0.2, 0.5]), (4, rows, 3))
    act = jnp.full((4, rows, 1), 0.7)
    full = plain.apply_members(params, norm, obs[:, :1], act[:, :1])
    for got, want in zip(ens.apply_members(params, norm, obs[:, :1], act[:, :1]), full):
        np.testing.assert_array_equal(got, want)
    dropped, _, _ = ens.apply_members(params, norm, obs, act, jax.random.PRNGKey(7))
    mean, std = np.asarray(dropped.mean(axis=1)), np.asarray(dropped.std(axis=1))
    assert std.min() > 0  # the masks differ from sample to sample
    np.testing.assert_allclose(mean, np.asarray(full[0][:, 0]), atol=5 * std.max() / np.sqrt(rows))
    # Members with the same parameters and inputs still meet different masks.
    same = jax.tree.map(lambda x: jnp.broadcast_to(x[:1], x.shape), params)
    out, _, _ = ens.apply_members(same, norm, obs[:, :8], act[:, :8], jax.random.PRNGKey(8))
    assert not np.allclose(out[0], out[1])
    # A hidden unit's output is 0 (at the rate) or its full value over 1 - rate.
    def hidden(deterministic, **kw):
        member0 = jax.tree.map(lambda x: x[0], params)
        s_n, a_n = ens.inputs(norm, obs[0, :4000], act[0, :4000])
        _, state = ens.net.apply(member0, s_n, a_n, deterministic, **kw,
                                 capture_intermediates=lambda m, _: isinstance(m, nn.Dropout))
        return np.asarray(jax.tree.leaves(state["intermediates"])[0])

    kept, dropped_units = hidden(True), hidden(False, rngs={"dropout": jax.random.PRNGKey(9)})
    zero = dropped_units == 0
    assert zero.mean() == pytest.approx(rate, abs=0.01)
    np.testing.assert_allclose(dropped_units[~zero], kept[~zero] / (1 - rate), rtol=1e-5, atol=1e-7)


def test_model_updates_take_that_many_gradient_steps_on_fresh_draws():
    agent = make_agent(Config(**TINY), 3, [-2.0], [2.0])
    twice = make_agent(Config(**{**TINY, "model_updates": 2}), 3, [-2.0], [2.0])
    state, replay = _fill(agent)
    key = jax.random.PRNGKey(3)
    got, metrics = jax.jit(twice._model_update)(state.model, replay, key)
    k1, k2 = jax.random.split(key, 2)
    step = jax.jit(agent._model_gradient_step)
    want, want_metrics = step(step(state.model, replay, k1)[0], replay, k2)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(metrics["model_loss"], want_metrics["model_loss"], rtol=1e-5)
    once, _ = jax.jit(agent._model_update)(state.model, replay, key)  # the default: one step, the key as it is
    for a, b in zip(jax.tree.leaves(once), jax.tree.leaves(step(state.model, replay, key)[0])):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(jax.tree.leaves(once.params)[0], jax.tree.leaves(got.params)[0])


def test_model_fitting_options_are_validated_and_mbacs_alone():
    for field, bad in (("model_updates", 0), ("model_updates", 1.5), ("model_dropout", 1.0),
                       ("model_dropout", -0.1), ("model_dropout", True)):
        with pytest.raises(ValueError, match=f"Config.{field}="):
            Config(algo="mbac", **{field: bad})
    with pytest.raises(ValueError, match="Config.model_dropout=0.01: applies to algo='mbac' only"):
        Config(algo="sac", model_dropout=0.01)
    with pytest.raises(ValueError, match="Config.model_updates=2: applies to algo='mbac' only"):
        Config(algo="dmlac", model_updates=2)
    assert (Config().model_updates, Config().model_dropout) == (1, 0.0)
    with pytest.raises(ValueError, match="Config.model_fit='always': must be one of"):
        Config(algo="mbac", model_fit="always")
    with pytest.raises(ValueError, match="Config.model_fit='every_step': applies to algo='mbac' only"):
        Config(algo="sac", model_fit="every_step")
    assert Config().model_fit == "every_update"


def test_fitting_the_model_every_step_fits_it_once_before_the_updates():
    """``model_fit="every_step"`` at U = 3: the model takes one gradient step (on the first half of
    the key) and the three updates of the policy and critics that follow leave it as it is, each
    computing what ``update_once(fit_model=False)`` does; under the default every update fits it."""
    cfg = {**TINY, "updates_per_step": 3}
    agent = make_agent(Config(**{**cfg, "model_fit": "every_step"}), 3, [-2.0], [2.0])
    state, replay = _fill(agent)
    key = jax.random.PRNGKey(4)
    new, _, metrics = jax.jit(agent.update)(state, replay, key)
    k_model, k_updates = jax.random.split(key)
    model, model_metrics = jax.jit(agent._model_update)(state.model, replay, k_model)
    for a, b in zip(jax.tree.leaves(new.model), jax.tree.leaves(model)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(metrics["model_loss"], model_metrics["model_loss"])
    want = state.replace(model=model)
    once = jax.jit(partial(agent.update_once, fit_model=False))
    for k in jax.random.split(k_updates, 3):
        want = once(want, replay, k)[0]
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(want)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert int(new.updates) == 3
    default = make_agent(Config(**cfg), 3, [-2.0], [2.0])
    fitted_thrice = jax.jit(default.update)(state, replay, key)[0].model
    assert not np.allclose(jax.tree.leaves(fitted_thrice.params)[0], jax.tree.leaves(model.params)[0])


def test_normalized_actor_critic_inputs_are_the_states_standardised_by_the_seen_states():
    """With normalize_actor_critic the policy (acting, sampling) and critics see ``(s - mean) / std``
    of the states seen so far (numpy's); without it, the raw states. The update then differs."""
    agent = make_agent(Config(**{**TINY, "normalize_actor_critic": True}), 3, [-2.0], [2.0])
    plain = make_agent(Config(**TINY), 3, [-2.0], [2.0])
    state, replay = _fill(agent)
    seen = np.asarray(replay.data.obs[:64], np.float64)
    obs = jnp.asarray(np.random.default_rng(3).normal(2.0, 3.0, size=(5, 3)), jnp.float32)
    standardised = jnp.asarray((np.asarray(obs) - seen.mean(0)) / seen.std(0), jnp.float32)
    norm, key = state.model.normalizer, jax.random.PRNGKey(4)
    np.testing.assert_allclose(agent.network_inputs(norm, obs), standardised, rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(plain.network_inputs(norm, obs), obs)
    # Each network of the normalised agent is the plain one's applied to the standardised states.
    exact = agent.network_inputs(norm, obs)
    for got, want in zip(agent.policy_sample(norm, state.policy.params, obs, key),
                         plain.policy_sample(norm, state.policy.params, exact, key)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(agent.act(state, obs), plain.act(state, exact))
    np.testing.assert_array_equal(agent.behaviour_action(state, obs, key), plain.behaviour_action(state, exact, key))
    action = jnp.zeros((5, 1))
    np.testing.assert_array_equal(agent.critic_values(state.critic.params, norm, obs, action),
                                  plain.critic_values(state.critic.params, norm, exact, action))
    assert not np.allclose(agent.act(state, obs), plain.act(state, obs))
    new, _, _ = jax.jit(agent.update_once)(state, replay, key)
    new_plain, _, _ = jax.jit(plain.update_once)(state, replay, key)
    for name in ("policy", "critic"):  # (Adam's first step is about lr * sign(g): some signs differ)
        leaves = zip(jax.tree.leaves(getattr(new, name).params), jax.tree.leaves(getattr(new_plain, name).params))
        assert any(not np.array_equal(a, b) for a, b in leaves), name
    for a, b in zip(jax.tree.leaves(new.model), jax.tree.leaves(new_plain.model)):  # the model is not affected
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="Config.normalize_actor_critic=1: must be a bool"):
        Config(algo="mbac", normalize_actor_critic=1)
    with pytest.raises(ValueError, match="Config.normalize_actor_critic=True: applies to algo='mbac' only"):
        Config(algo="sac", normalize_actor_critic=True)
    assert Config().normalize_actor_critic is False


def test_truncated_lambda_weights_reach_the_critics_update():
    """The agent's update passes ``lambda_weights`` on to the critics' targets: at lam = 1 the
    truncated weights (the longest return) and the normalised ones (the mean of the returns) give
    other critics and so another policy, and the same model."""
    def updated(weights):
        agent = make_agent(Config(**{**TINY, "n_step": 3, "lam": 1.0, "lambda_weights": weights}), 3, [-2.0], [2.0])
        state, replay = _fill(agent)
        return jax.jit(agent.update_once)(state, replay, jax.random.PRNGKey(2))[0]

    new, plain = updated("truncated"), updated("normalized")
    for name in ("policy", "critic"):
        leaves = zip(jax.tree.leaves(getattr(new, name).params), jax.tree.leaves(getattr(plain, name).params))
        assert any(not np.array_equal(a, b) for a, b in leaves), name
    for a, b in zip(jax.tree.leaves(new.model), jax.tree.leaves(plain.model)):
        np.testing.assert_array_equal(a, b)


def test_path_targets_by_hand_and_the_real_rows_unchanged():
    """``imagined_q_path_targets``: the real rows' targets are :func:`imagined_q_targets`' exactly;
    the imagined pair ``(s~_j, a~_j)`` of the same rollout is regressed towards
    ``r~_j + gamma c_j G(s~_{j+1})`` and weighted by the chance of reaching it."""
    model_step, _ = _linear_world()
    cont = lambda s: jnp.where(s[..., 0] > 0.3, 0.9, 0.6)  # noqa: E731
    stepping = partial(model_step, cont=cont)
    log_p = 0.3
    policy = lambda obs, key: (-0.5 * obs, jnp.full(obs.shape[:-1], log_p))  # noqa: E731
    q = lambda s, a: s[..., 0] + 2 * a[..., 0]  # noqa: E731
    r, s1, term = jnp.array([1.0, -1.0]), jnp.array([[0.4], [2.0]]), jnp.array([False, True])
    alpha, gamma, lam = 0.2, 0.9, 0.5
    common = dict(policy_sample=policy, model_step=stepping, bootstrap_q=q)
    for truncated in (False, True):
        real = losses.imagined_q_targets(r, s1, term, 3, lam, alpha, gamma, jax.random.PRNGKey(0),
                                         truncated=truncated, **common)
        targets, path = losses.imagined_q_path_targets(r, s1, term, 3, 2, lam, alpha, gamma, jax.random.PRNGKey(0),
                                                       truncated=truncated, **common)
        np.testing.assert_array_equal(targets, real)
        # By hand: s~_0 = s', a~_j = -s~_j / 2, s~_{j+1} = s~_j / 2.
        s = [np.array([0.4, 2.0])]
        for _ in range(2):
            s.append(s[-1] / 2)
        a = [-0.5 * x for x in s]
        rew = [-x ** 2 - 0.1 * u ** 2 for x, u in zip(s, a)]
        c = [np.where(x > 0.3, 0.9, 0.6) for x in s]
        soft_q = [x + 2 * u - alpha * log_p for x, u in zip(s, a)]
        soft_r = [x - alpha * log_p for x in rew]
        g2 = soft_q[2]  # G(s~_2): its 0-step return alone
        returns_1 = [soft_q[1], soft_r[1] + gamma * c[1] * soft_q[2]]  # from s~_1
        weights = [0.5, 0.5] if truncated else [1 / 1.5, 0.5 / 1.5]
        g1 = weights[0] * returns_1[0] + weights[1] * returns_1[1]
        np.testing.assert_allclose(path["target"], [rew[0] + gamma * c[0] * g1, rew[1] + gamma * c[1] * g2],
                                   rtol=1e-5)
        np.testing.assert_allclose(path["weight"], [[1.0, 0.0], [c[0][0], 0.0]], rtol=1e-6)
        np.testing.assert_allclose(path["obs"][..., 0], [s[0], s[1]], rtol=1e-6)
        np.testing.assert_allclose(path["action"][..., 0], [a[0], a[1]], rtol=1e-6)
    with pytest.raises(ValueError, match="path_states must be in"):
        losses.imagined_q_path_targets(r, s1, term, 3, 3, lam, alpha, gamma, jax.random.PRNGKey(0), **common)


def test_critic_path_states_add_weighted_imagined_rows_to_the_critics_loss():
    """With ``critic_path_states`` the imagined pairs enter the critics' loss beside the real rows:
    the loss and the critics' step change, the real rows' targets and the model's step do not."""
    def updated(k):
        agent = make_agent(Config(**{**TINY, "n_step": 3, "critic_path_states": k}), 3, [-2.0], [2.0])
        state, replay = _fill(agent)
        return agent, state, replay, jax.jit(agent.update_once)(state, replay, jax.random.PRNGKey(2))

    agent, state, replay, (new, _, metrics) = updated(2)
    _, _, _, (plain, _, plain_metrics) = updated(0)
    for a, b in zip(jax.tree.leaves(new.model), jax.tree.leaves(plain.model)):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(new.critic.params),
                                                        jax.tree.leaves(plain.critic.params)))
    # The real rows' targets are the same: the update's mean target is over them alone.
    np.testing.assert_allclose(metrics["value_target"], plain_metrics["value_target"], rtol=1e-6)
    # 3 x 32 rows (the real ones and 2 imagined pairs each) enter the loss: more than the 32 alone.
    assert float(metrics["critic_loss"]) != float(plain_metrics["critic_loss"])


def test_critic_path_states_are_validated_and_off_by_default():
    assert Config().critic_path_states == 0
    with pytest.raises(ValueError, match="Config.critic_path_states=6: must be at most n_step - 1 = 5"):
        Config(algo="mbac", n_step=6, critic_path_states=6)
    with pytest.raises(ValueError, match="Config.critic_path_states=1: needs value_kind='q'"):
        Config(algo="mbac", n_step=2, value_kind="v", critic_path_states=1)
    with pytest.raises(ValueError, match="Config.critic_path_states=-1: must be an integer >= 0"):
        Config(algo="mbac", critic_path_states=-1)
    with pytest.raises(ValueError, match="Config.critic_path_states=1: applies to algo='mbac' only"):
        Config(algo="sac", n_step=2, critic_path_states=1)
