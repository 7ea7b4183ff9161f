"""Every loss against numpy on tiny fixed networks; gradients; the lambda-return by brute force."""

from functools import partial

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference as ref
from dmlac_jax import losses
from dmlac_jax.networks import Policy, ScalarStateActionNet, TransitionModel, ValueNet

S, A, B = 3, 2, 6
GAMMA = 0.9
LOW, HIGH = (-1.0, -1.0), (1.0, 1.0)

policy_net = Policy((5,), LOW, HIGH, "none")
value_net = ValueNet((5,))
q_net = ScalarStateActionNet(embed_dim=4, hidden=(4,))
model_net = TransitionModel(S, embed_dim=4, hidden=(4,))
reward_net = ScalarStateActionNet(embed_dim=4, hidden=(4,))

APPLY = dict(policy_apply=policy_net.apply, transition_apply=model_net.apply,
             reward_apply=reward_net.apply, value_apply=value_net.apply)


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(B, S)).astype(np.float32)
    a = rng.uniform(-1, 1, size=(B, A)).astype(np.float32)
    r = rng.normal(size=(B,)).astype(np.float32)
    s1 = rng.normal(size=(B, S)).astype(np.float32)
    w = rng.uniform(0.1, 1.0, size=(B,)).astype(np.float32)
    term = np.array([False, True, False, False, True, False])
    ks = jax.random.split(jax.random.PRNGKey(0), 6)
    params = dict(
        policy=policy_net.init(ks[0], s), policy_target=policy_net.init(ks[1], s),
        value=value_net.init(ks[2], s), value_target=value_net.init(ks[3], s),
        transition=model_net.init(ks[4], s, a), reward=reward_net.init(ks[5], s, a),
        q=q_net.init(ks[0], s, a), q_target=q_net.init(ks[1], s, a),
    )
    return dict(s=s, a=a, r=r, s1=s1, w=w, term=term, p=params)


def _close(x, y, rtol=1e-5, atol=1e-5):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


@pytest.mark.parametrize("weighted", [False, True])
def test_transition_model_loss(setup, weighted):
    d = setup
    w = d["w"] if weighted else None
    loss, sq = losses.transition_model_loss(d["p"]["transition"], d["s"], d["a"], d["s1"], w,
                                            transition_apply=model_net.apply)
    pred = ref.transition(d["p"]["transition"], d["s"], d["a"])
    sq_np = np.sum((pred - d["s1"]) ** 2, axis=-1)
    _close(sq, sq_np)
    _close(loss, np.mean((d["w"] if weighted else 1.0) * 0.5 * sq_np))


@pytest.mark.parametrize("weighted", [False, True])
def test_reward_model_loss(setup, weighted):
    d = setup
    w = d["w"] if weighted else None
    loss, sq = losses.reward_model_loss(d["p"]["reward"], d["s"], d["a"], d["r"], w,
                                        reward_apply=reward_net.apply)
    sq_np = (ref.scalar_sa(d["p"]["reward"], d["s"], d["a"]) - d["r"]) ** 2
    _close(sq, sq_np)
    _close(loss, np.mean((d["w"] if weighted else 1.0) * 0.5 * sq_np))


def _policy_loss_args(d):
    p = d["p"]
    return (p["policy"], p["transition"], p["reward"], p["value"], d["s"], GAMMA, d["w"])


def test_dmlac_policy_objective_matches_eq_4_8(setup):
    d, p = setup, setup["p"]
    loss, objective = losses.dmlac_policy_loss(*_policy_loss_args(d), **APPLY)
    mu = ref.policy(p["policy"], d["s"])
    expected = ref.scalar_sa(p["reward"], d["s"], mu) + GAMMA * ref.value(p["value"], ref.transition(p["transition"], d["s"], mu))
    _close(objective, expected)
    _close(loss, -np.mean(d["w"] * expected))


def test_dmlac_policy_gradient_reaches_only_policy(setup):
    d = setup
    grads = jax.grad(lambda *a: losses.dmlac_policy_loss(*a, **APPLY)[0], argnums=(0, 1, 2, 3))(
        *_policy_loss_args(d))
    policy_g, *others = grads
    assert any(float(jnp.max(jnp.abs(g))) > 1e-6 for g in jax.tree.leaves(policy_g))
    for g in others:
        for leaf in jax.tree.leaves(g):
            np.testing.assert_array_equal(leaf, 0.0)


def test_dmlac_policy_gradient_matches_finite_differences(setup):
    d = setup
    args = _policy_loss_args(d)
    f = lambda pp: losses.dmlac_policy_loss(pp, *args[1:], **APPLY)[0]
    g = jax.grad(f)(args[0])
    direction = jax.tree.map(lambda x: jax.random.normal(jax.random.PRNGKey(3), x.shape), args[0])
    eps = 1e-2
    plus = f(jax.tree.map(lambda x, v: x + eps * v, args[0], direction))
    minus = f(jax.tree.map(lambda x, v: x - eps * v, args[0], direction))
    numeric = (plus - minus) / (2 * eps)
    analytic = sum(jnp.sum(a * b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(direction)))
    np.testing.assert_allclose(float(analytic), float(numeric), rtol=2e-2, atol=1e-4)


def test_imagine_matches_loop(setup):
    p = setup["p"]
    s0 = setup["s"][0]
    rewards, states = losses.imagine(
        s0, 4, policy=lambda s: policy_net.apply(p["policy"], s),
        transition=lambda s, a: model_net.apply(p["transition"], s, a),
        reward=lambda s, a: reward_net.apply(p["reward"], s, a))
    chex.assert_shape([rewards, states], [(4,), (4, S)])
    s = s0.astype(np.float64)
    for j in range(4):
        a = ref.policy(p["policy"], s)
        _close(rewards[j], ref.scalar_sa(p["reward"], s, a), rtol=1e-4, atol=1e-4)
        s = ref.transition(p["transition"], s, a)
        _close(states[j], s, rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------------- lambda-return

LAMBDA_CASES = [(n, gamma, lam) for n in (1, 2, 5) for gamma in (0.0, 0.9, 1.0) for lam in (0.0, 0.5, 0.95, 1.0)]


@pytest.mark.parametrize("n, gamma, lam", LAMBDA_CASES)
def test_lambda_return_brute_force(n, gamma, lam):
    rng = np.random.default_rng(n * 100 + int(lam * 10))
    r = rng.normal(size=(n,))
    v = rng.normal(size=(n,))
    got = losses.lambda_return(jnp.asarray(r, jnp.float32), jnp.asarray(v, jnp.float32), gamma, lam)
    assert got.shape == ()
    np.testing.assert_allclose(float(got), ref.lambda_return_brute_force(r, v, gamma, lam), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("n, gamma, lam", LAMBDA_CASES)
def test_truncated_lambda_weights_equal_the_backward_recursion(n, gamma, lam):
    """``lambda_weighted(..., truncated=True)`` of the i-step returns equals the truncated
    lambda-return computed by its recursion; at lam = 1 it is the n-step return."""
    rng = np.random.default_rng(n * 100 + int(lam * 10) + 1)
    r = rng.normal(size=(n,))
    v = rng.normal(size=(n,))
    returns = losses.i_step_returns(jnp.asarray(r, jnp.float32), jnp.asarray(v, jnp.float32), gamma)
    got = losses.lambda_weighted(returns, lam, truncated=True)
    assert got.shape == ()
    np.testing.assert_allclose(float(got), ref.truncated_lambda_return_recursive(r, v, gamma, lam),
                               rtol=1e-5, atol=1e-5)
    if lam == 1.0:
        n_step = sum(gamma ** k * r[k] for k in range(n)) + gamma ** n * v[-1]
        np.testing.assert_allclose(float(got), n_step, rtol=1e-5, atol=1e-5)


def test_lambda_return_special_cases_by_hand():
    r = jnp.array([1.0, 2.0, 3.0])
    v = jnp.array([10.0, 20.0, 30.0])
    # lam = 0: the 1-step return r1 + gamma V1.
    np.testing.assert_allclose(losses.lambda_return(r, v, 0.5, 0.0), 1 + 0.5 * 10)
    # lam = 1: mean of R1 = 6, R2 = 1 + 1 + 5 = 7, R3 = 1 + 1 + 0.75 + 3.75 = 6.5.
    np.testing.assert_allclose(losses.lambda_return(r, v, 0.5, 1.0), (6 + 7 + 6.5) / 3, rtol=1e-6)
    # gamma = 0: every i-step return is r1.
    np.testing.assert_allclose(losses.lambda_return(r, v, 0.0, 0.7), 1.0)
    # n = 1: lam is irrelevant.
    for lam in (0.0, 0.3, 1.0):
        np.testing.assert_allclose(losses.lambda_return(r[:1], v[:1], 0.9, lam), 1 + 9.0, rtol=1e-6)


def test_lambda_return_batched_time_major_and_per_step_discounts():
    rng = np.random.default_rng(7)
    n, b = 4, 3
    r = rng.normal(size=(n, b)).astype(np.float32)
    v = rng.normal(size=(n, b)).astype(np.float32)
    got = losses.lambda_return(r, v, 0.9, 0.5)
    assert got.shape == (b,)
    expected = [ref.lambda_return_brute_force(r[:, j], v[:, j], 0.9, 0.5) for j in range(b)]
    np.testing.assert_allclose(got, expected, rtol=1e-5)
    # A per-step discount of 0 after step 2 (a termination) cuts every later reward and value.
    disc = np.array([0.9, 0.0, 0.9, 0.9], np.float32)[:, None] * np.ones((1, b), np.float32)
    got = losses.lambda_return(r, v, disc, 0.5)
    returns_i = np.stack([r[0] + 0.9 * v[0], r[0] + 0.9 * r[1]] + [r[0] + 0.9 * r[1]] * 2)
    w = np.array([1, 0.5, 0.25, 0.125])[:, None] / 1.875
    np.testing.assert_allclose(got, np.sum(w * returns_i, 0), rtol=1e-5)


def test_lambda_return_gradients_are_finite_at_the_limits():
    r, v = jnp.array([1.0, 2.0, 3.0]), jnp.array([1.0, 1.0, 1.0])
    for lam in (0.0, 1.0):
        g_lam = jax.grad(lambda l: losses.lambda_return(r, v, 0.9, l))(lam)
        g_v = jax.grad(lambda vv: losses.lambda_return(r, vv, 0.9, lam))(v)
        assert np.isfinite(float(g_lam)) and np.all(np.isfinite(g_v))


def test_lambda_return_jit_equals_eager():
    r, v = jnp.arange(5.0), jnp.ones(5)
    f = partial(losses.lambda_return, discount=0.9, lam=0.5)
    np.testing.assert_allclose(jax.jit(f)(r, v), f(r, v), rtol=1e-6)


# ------------------------------------------------------------------------------- value learning


@pytest.mark.parametrize("n_step, lam", [(1, 0.5), (3, 0.5), (3, 1.0)])
def test_dmlac_value_targets_match_numpy_rollout(setup, n_step, lam):
    d, p = setup, setup["p"]
    targets = losses.dmlac_value_targets(p["policy_target"], p["transition"], p["reward"], p["value_target"],
                                         d["s"], GAMMA, lam, n_step, **APPLY)
    expected = []
    for s in d["s"].astype(np.float64):
        rewards, values = [], []
        for _ in range(n_step):
            a = ref.policy(p["policy_target"], s)
            rewards.append(ref.scalar_sa(p["reward"], s, a))
            s = ref.transition(p["transition"], s, a)
            values.append(ref.value(p["value_target"], s))
        expected.append(ref.lambda_return_brute_force(rewards, values, GAMMA, lam))
    _close(targets, expected, rtol=1e-4, atol=1e-4)


def test_value_targets_are_constant(setup):
    d, p = setup, setup["p"]
    g = jax.grad(lambda tv: jnp.sum(losses.dmlac_value_targets(
        p["policy_target"], p["transition"], p["reward"], tv, d["s"], GAMMA, 0.5, 2, **APPLY)))(p["value_target"])
    for leaf in jax.tree.leaves(g):
        np.testing.assert_array_equal(leaf, 0.0)


@pytest.mark.parametrize("weighted", [False, True])
def test_value_loss_eq_4_11(setup, weighted):
    d = setup
    w = d["w"] if weighted else None
    targets = d["r"] * 3
    loss, td = losses.value_loss(d["p"]["value"], d["s"], targets, w, value_apply=value_net.apply)
    td_np = targets - ref.value(d["p"]["value"], d["s"])
    _close(td, td_np)
    _close(loss, np.mean((d["w"] if weighted else 1.0) * td_np ** 2))  # no 1/2 in eq. 4.11


# ------------------------------------------------------------------------------------------- DDPG


def test_ddpg_critic_targets_and_loss(setup):
    d, p = setup, setup["p"]
    y = losses.ddpg_critic_targets(p["policy_target"], p["q_target"], d["r"], d["s1"], jnp.asarray(d["term"]),
                                   GAMMA, policy_apply=policy_net.apply, q_apply=q_net.apply)
    next_q = ref.scalar_sa(p["q_target"], d["s1"], ref.policy(p["policy_target"], d["s1"]))
    y_np = d["r"] + GAMMA * (1 - d["term"]) * next_q
    _close(y, y_np)
    np.testing.assert_allclose(np.asarray(y)[d["term"]], d["r"][d["term"]], rtol=1e-6)  # no bootstrap at the end
    loss, td = losses.ddpg_critic_loss(p["q"], d["s"], d["a"], y, d["w"], q_apply=q_net.apply)
    td_np = y_np - ref.scalar_sa(p["q"], d["s"], d["a"])
    _close(td, td_np)
    _close(loss, np.mean(d["w"] * 0.5 * td_np ** 2))


def test_ddpg_actor_loss_eq_3_16_and_gradient_only_to_policy(setup):
    d, p = setup, setup["p"]
    f = partial(losses.ddpg_actor_loss, policy_apply=policy_net.apply, q_apply=q_net.apply)
    loss, q = f(p["policy"], p["q"], d["s"], None)
    q_np = ref.scalar_sa(p["q"], d["s"], ref.policy(p["policy"], d["s"]))
    _close(q, q_np)
    _close(loss, -np.mean(q_np))
    g_pi, g_q = jax.grad(lambda a, b: f(a, b, d["s"], None)[0], argnums=(0, 1))(p["policy"], p["q"])
    assert any(float(jnp.max(jnp.abs(x))) > 1e-6 for x in jax.tree.leaves(g_pi))
    for leaf in jax.tree.leaves(g_q):
        np.testing.assert_array_equal(leaf, 0.0)


def test_losses_jit_equals_eager(setup):
    d, p = setup, setup["p"]
    f = partial(losses.transition_model_loss, transition_apply=model_net.apply)
    eager = f(p["transition"], d["s"], d["a"], d["s1"], d["w"])
    jitted = jax.jit(f)(p["transition"], d["s"], d["a"], d["s1"], d["w"])
    chex.assert_trees_all_close(eager, jitted, rtol=1e-6)
    g = partial(losses.dmlac_policy_loss, **APPLY)
    chex.assert_trees_all_close(g(*_policy_loss_args(d)), jax.jit(g)(*_policy_loss_args(d)), rtol=1e-5)


def test_losses_reject_wrong_shapes(setup):
    d = setup
    with pytest.raises(AssertionError):
        losses.transition_model_loss(d["p"]["transition"], d["s"][0], d["a"][0], d["s1"][0],
                                     transition_apply=model_net.apply)
    with pytest.raises(AssertionError):
        losses.lambda_return(jnp.ones(3), jnp.ones(4), 0.9, 0.5)


def test_losses_vmap_over_seeds_equals_each_seed(setup):
    """Per-seed parameters and batches, vmapped, give each seed's own losses."""
    d = setup
    keys = jax.random.split(jax.random.PRNGKey(11), 3)
    params = jax.vmap(lambda k: model_net.init(k, d["s"], d["a"]))(keys)
    batch = [np.stack([np.roll(d[n], i, axis=0) for i in range(3)]) for n in ("s", "a", "s1", "w")]
    f = partial(losses.transition_model_loss, transition_apply=model_net.apply)
    v_loss, v_err = jax.vmap(f)(params, *batch)
    for i in range(3):
        loss_i, err_i = f(jax.tree.map(lambda x: x[i], params), *(b[i] for b in batch))
        _close(v_loss[i], loss_i)
        _close(v_err[i], err_i)
    lam = jax.vmap(losses.lambda_return, in_axes=(0, 0, None, 0))(
        jnp.ones((3, 4)), jnp.zeros((3, 4)), 0.5, jnp.array([0.0, 0.5, 1.0]))
    _close(lam, [1.0, ref.lambda_return_brute_force([1] * 4, [0] * 4, 0.5, 0.5),
                 ref.lambda_return_brute_force([1] * 4, [0] * 4, 0.5, 1.0)])
