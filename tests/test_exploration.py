"""Tests for dmlac_jax.exploration: polynomial epsilon, epsilon-greedy, OU / Gaussian noise, warm-up.

Statistical checks use fixed seeds, 20,000 draws and tolerances of about 5 standard errors, and
each asserts that a plausible wrong answer would fall outside its tolerance.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np
import pytest

from dmlac_jax.exploration import KINDS, WARMUPS, Exploration, ExplorationState, ou_step, polynomial_epsilon

LOW = (-1.0, 0.0)
HIGH = (1.0, 4.0)  # asymmetric box: ranges 2 and 4, centre (0, 2)
LOW_NP, HIGH_NP = np.array(LOW, np.float32), np.array(HIGH, np.float32)
GREEDY_IN = np.array([0.3, 1.7], np.float32)
N = 20_000


def expl(**kwargs) -> Exploration:
    return Exploration(action_low=LOW, action_high=HIGH, **kwargs)


# ------------------------------------------------------------------------------ jitted helpers


@functools.partial(jax.jit, static_argnums=0)
def _select(e, state, key, greedy, t):
    return e.select(state, key, greedy, t)


@functools.partial(jax.jit, static_argnums=0)
def _select_many(e, ou, greedy, t, seed):
    """``N`` independent one-step draws from the same state ``ou``: (actions [N, A], new ou [N, A])."""
    keys = jax.random.split(jax.random.PRNGKey(seed), N)
    state = ExplorationState(ou=ou, episodes=np.int32(0))
    actions, states = jax.vmap(lambda k: e.select(state, k, greedy, t))(keys)
    return actions, states.ou


def select_many(e, greedy, t, seed=0, ou=None):
    ou = e.init().ou if ou is None else np.asarray(ou, np.float32)
    a, o = _select_many(e, ou, np.asarray(greedy, np.float32), np.int32(t), seed)
    return np.asarray(a), np.asarray(o)


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3, 4, 5))
def _ou_chains(theta, sigma, mu, dt, steps, chains, x0, seed):
    """Final values of ``chains`` independent OU chains run ``steps`` steps from ``x0``."""
    keys = jax.random.split(jax.random.PRNGKey(seed), steps)

    def body(x, k):
        return ou_step(x, k, theta, sigma, mu, dt), None

    x, _ = jax.lax.scan(body, jax.numpy.full((chains,), x0, jax.numpy.float32), keys)
    return x


def assert_uniform_in_box(actions, low=LOW_NP, high=HIGH_NP, bins=10):
    """Each column is uniform on [low, high): in the box, right mean / variance, flat histogram."""
    n = actions.shape[0]
    assert np.all(actions >= low) and np.all(actions <= high)
    for d in range(actions.shape[1]):
        x = actions[:, d].astype(np.float64)
        width = high[d] - low[d]
        assert abs(x.mean() - (low[d] + high[d]) / 2) < 5 * width / np.sqrt(12 * n)
        np.testing.assert_allclose(x.var(), width ** 2 / 12, rtol=0.05)
        counts, _ = np.histogram(x, bins=bins, range=(low[d], high[d]))
        expected = n / bins
        chi2 = np.sum((counts - expected) ** 2 / expected)
        assert chi2 < 33.7  # chi-square df=9 at p = 1e-4


# ------------------------------------------------------------------------------ epsilon schedule


@pytest.mark.parametrize(
    "t,horizon,degree,expected",
    [
        (-50, 100, 4.0, 1.0),  # clipped to [0, 1] below t = 0 too
        (0, 100, 4.0, 1.0),
        (25, 100, 4.0, 0.31640625),  # 0.75^4
        (50, 100, 4.0, 0.0625),  # 0.5^4
        (99, 100, 4.0, 1e-8),  # 0.01^4
        (100, 100, 4.0, 0.0),
        (150, 100, 4.0, 0.0),
        (3, 10, 2.0, 0.49),  # 0.7^2
        (5, 10, 1.0, 0.5),
        (1, 4, 0.5, np.sqrt(0.75)),
        (0, 1, 4.0, 1.0),
        (1, 1, 4.0, 0.0),
        (7, 1, 4.0, 0.0),
    ],
)
def test_polynomial_epsilon_by_hand(t, horizon, degree, expected):
    got = float(polynomial_epsilon(t, horizon, degree))
    assert got == pytest.approx(expected, rel=1e-5, abs=1e-12)
    assert 0.0 <= got <= 1.0


def test_polynomial_epsilon_vectorised_and_jitted():
    t = np.array([0, 10, 20, 40, 60, 80, 100, 120], np.int32)
    expected = np.clip((80.0 - t) / 80.0, 0.0, 1.0) ** 3
    np.testing.assert_allclose(np.asarray(polynomial_epsilon(t, 80, 3.0)), expected, rtol=1e-6, atol=1e-12)
    jitted = jax.jit(polynomial_epsilon, static_argnums=(1, 2))(t, 80, 3.0)
    np.testing.assert_allclose(np.asarray(jitted), expected, rtol=1e-6, atol=1e-12)
    # Monotone non-increasing in t.
    assert np.all(np.diff(np.asarray(jitted)) <= 0)


def test_exploration_epsilon_uses_step_offset():
    e = expl(epsilon_horizon=100, epsilon_degree=2.0, step_offset=20)
    assert float(e.epsilon(0)) == pytest.approx(0.64)  # ((100-20)/100)^2
    assert float(e.epsilon(30)) == pytest.approx(0.25)  # ((100-50)/100)^2
    assert float(e.epsilon(80)) == 0.0
    assert float(e.epsilon(200)) == 0.0
    assert float(expl(epsilon_horizon=100, epsilon_degree=2.0).epsilon(30)) == pytest.approx(0.49)


# ------------------------------------------------------------------------------ epsilon-greedy

EG = expl(kind="epsilon_greedy", epsilon_horizon=10, epsilon_degree=2.0)


def test_epsilon_greedy_random_fraction_matches_epsilon():
    actions, _ = select_many(EG, GREEDY_IN, 3)  # eps = 0.7^2 = 0.49
    is_greedy = np.all(actions == GREEDY_IN, axis=1)
    frac_random = 1.0 - is_greedy.mean()
    assert abs(frac_random - 0.49) < 0.02  # ~5.7 standard errors
    assert abs(frac_random - 0.7 ** 4) > 0.2 and abs(frac_random - 0.7) > 0.2  # wrong degrees fail
    # The greedy actions are exactly the greedy action; the random ones are uniform in the box.
    assert_uniform_in_box(actions[~is_greedy])
    # A different seed gives a different but equally distributed sample.
    actions2, _ = select_many(EG, GREEDY_IN, 3, seed=1)
    assert not np.array_equal(actions, actions2)
    assert abs((1.0 - np.all(actions2 == GREEDY_IN, axis=1).mean()) - 0.49) < 0.02


def test_epsilon_greedy_extremes_of_the_schedule():
    actions, _ = select_many(EG, GREEDY_IN, 0)  # eps = 1: always random
    assert not np.any(np.all(actions == GREEDY_IN, axis=1))
    assert_uniform_in_box(actions)
    for t in (10, 25):  # eps = 0 from the horizon on: always greedy
        actions, _ = select_many(EG, GREEDY_IN, t)
        np.testing.assert_array_equal(actions, np.broadcast_to(GREEDY_IN, actions.shape))


def test_epsilon_greedy_step_offset_shifts_schedule():
    e = dataclasses.replace(EG, step_offset=5)  # t=3 -> global step 8: eps = 0.2^2 = 0.04
    actions, _ = select_many(e, GREEDY_IN, 3)
    frac_random = 1.0 - np.all(actions == GREEDY_IN, axis=1).mean()
    assert abs(frac_random - 0.04) < 0.008  # standard error 0.0014
    e = dataclasses.replace(EG, step_offset=10)
    np.testing.assert_array_equal(select_many(e, GREEDY_IN, 0)[0], np.broadcast_to(GREEDY_IN, (N, 2)))


def test_epsilon_greedy_clips_greedy_action():
    greedy = np.array([5.0, -3.0], np.float32)
    clipped = np.array([1.0, 0.0], np.float32)
    actions, _ = select_many(EG, greedy, 3)
    is_greedy = np.all(actions == clipped, axis=1)
    assert abs((1.0 - is_greedy.mean()) - 0.49) < 0.02
    assert not np.any(np.all(actions == greedy, axis=1))
    assert_uniform_in_box(actions[~is_greedy])


# ------------------------------------------------------------------------------ Ornstein-Uhlenbeck


@pytest.mark.parametrize("theta,sigma,mu,dt", [(0.15, 0.2, 0.0, 1.0), (0.3, 0.5, 0.4, 0.25)])
def test_ou_step_matches_formula(theta, sigma, mu, dt):
    x = np.array([0.5, -1.0, 2.0], np.float32)
    key = jax.random.PRNGKey(3)
    noise = np.asarray(jax.random.normal(key, (3,), np.float32), np.float64)
    expected = x + theta * (mu - x) * dt + sigma * np.sqrt(dt) * noise
    got = np.asarray(ou_step(x, key, theta, sigma, mu, dt))
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7)
    # Same key, same step; no noise without sigma: pure mean reversion.
    np.testing.assert_array_equal(np.asarray(ou_step(x, key, theta, sigma, mu, dt)), got)
    np.testing.assert_allclose(np.asarray(ou_step(x, key, theta, 0.0, mu, dt)),
                               x + theta * (mu - x) * dt, rtol=1e-6)


def test_ou_long_run_mean_and_variance():
    """dt = 1: x' = (1-theta) x + theta mu + sigma eps, an AR(1) with variance sigma^2 / (1-(1-theta)^2)."""
    theta, sigma, mu = 0.5, 0.3, 0.7
    x = np.asarray(_ou_chains(theta, sigma, mu, 1.0, 120, 8000, mu + 2.0, 0), np.float64)
    var_exact = sigma ** 2 / (1.0 - (1.0 - theta) ** 2)  # = sigma^2 / (2 theta - theta^2) = 0.12
    assert var_exact == pytest.approx(sigma ** 2 / (2 * theta - theta ** 2))
    assert abs(x.mean() - mu) < 5 * np.sqrt(var_exact / x.size)  # started 2 away, reverted to mu
    np.testing.assert_allclose(x.var(), var_exact, rtol=0.08)  # standard error ~1.6%
    # The continuous-time variance sigma^2 / (2 theta) is 25% off and must not pass.
    assert abs(x.var() / (sigma ** 2 / (2 * theta)) - 1.0) > 0.12


def test_ou_small_dt_variance():
    """General dt: x' = (1 - theta dt) x + ... + sigma sqrt(dt) eps, var = sigma^2 dt / (1 - (1 - theta dt)^2)."""
    theta, sigma, mu, dt = 1.0, 0.4, -0.3, 0.25
    x = np.asarray(_ou_chains(theta, sigma, mu, dt, 120, 8000, mu - 1.0, 1), np.float64)
    var_exact = sigma ** 2 * dt / (1.0 - (1.0 - theta * dt) ** 2)
    assert abs(x.mean() - mu) < 5 * np.sqrt(var_exact / x.size)
    np.testing.assert_allclose(x.var(), var_exact, rtol=0.08)


def test_ou_state_starts_at_mu_and_resets_only_where_done():
    e = expl(kind="ou", ou_mu=0.25)
    s0 = e.init()
    assert isinstance(s0, ExplorationState)
    np.testing.assert_array_equal(np.asarray(s0.ou), [0.25, 0.25])
    assert s0.ou.dtype == np.float32
    s = ExplorationState(ou=np.array([0.9, -0.4], np.float32), episodes=np.int32(0))
    np.testing.assert_array_equal(np.asarray(e.reset(s, np.bool_(True)).ou), [0.25, 0.25])
    np.testing.assert_array_equal(np.asarray(e.reset(s, np.bool_(False)).ou), s.ou)
    # Batched over seeds: only the finished episodes restart.
    batch = ExplorationState(ou=np.array([[0.9, -0.4], [0.1, 0.2], [-1.0, 3.0]], np.float32), episodes=np.zeros(3, np.int32))
    out = np.asarray(jax.jit(jax.vmap(e.reset))(batch, np.array([True, False, True])).ou)
    np.testing.assert_array_equal(out[[0, 2]], 0.25)
    np.testing.assert_array_equal(out[1], batch.ou[1])


def test_ou_kind_adds_the_new_ou_value_and_advances_the_state():
    e = expl(kind="ou", ou_theta=0.2, ou_sigma=0.3, ou_mu=0.1, ou_dt=1.0)
    ou0 = np.array([0.4, -0.2], np.float32)
    greedy = np.array([0.0, 2.0], np.float32)
    actions, new_ou = select_many(e, greedy, 0, ou=ou0)
    np.testing.assert_allclose(actions, np.clip(greedy + new_ou, LOW_NP, HIGH_NP), rtol=1e-6, atol=1e-7)
    # new = old + theta (mu - old) + sigma eps, eps ~ N(0, 1) independent per dimension.
    eps = (new_ou.astype(np.float64) - ou0 - 0.2 * (0.1 - ou0)) / 0.3
    assert np.all(np.abs(eps.mean(axis=0)) < 5 / np.sqrt(N))
    np.testing.assert_allclose(eps.std(axis=0), 1.0, rtol=0.03)
    assert abs(np.corrcoef(eps.T)[0, 1]) < 5 / np.sqrt(N)


def test_ou_state_threads_through_select_in_a_scan():
    e = expl(kind="ou", ou_theta=0.5, ou_sigma=0.3, ou_mu=0.0)
    keys = jax.random.split(jax.random.PRNGKey(11), 6)

    def body(state, k):
        a, state = e.select(state, k, np.zeros(2, np.float32), np.int32(0))
        return state, (a, state.ou)

    _, (actions, ous) = jax.jit(lambda s: jax.lax.scan(body, s, keys))(e.init())
    actions, ous = np.asarray(actions), np.asarray(ous)
    np.testing.assert_allclose(actions, np.clip(ous, LOW_NP, HIGH_NP), rtol=1e-6)
    assert len({tuple(r) for r in ous}) == 6  # the process moves every step
    # Stepping by hand with the jitted select reproduces the scan (state carried correctly).
    s = e.init()
    for i in range(6):
        _, s = _select(e, s, keys[i], np.zeros(2, np.float32), np.int32(0))
        np.testing.assert_allclose(np.asarray(s.ou), ous[i], rtol=1e-6)


# ------------------------------------------------------------------------------ warm-up


def test_uniform_warmup_ignores_greedy_action():
    e = expl(kind="none", warmup_steps=10, warmup="uniform")
    for t in (0, 9):
        actions, _ = select_many(e, GREEDY_IN, t)
        assert not np.any(np.all(actions == GREEDY_IN, axis=1))
        assert_uniform_in_box(actions)
    actions, _ = select_many(e, GREEDY_IN, 10)  # warm-up over: the (clipped) greedy action
    np.testing.assert_array_equal(actions, np.broadcast_to(GREEDY_IN, actions.shape))


def test_uniform_warmup_with_epsilon_greedy_after_it():
    e = dataclasses.replace(EG, warmup_steps=5, step_offset=100)  # eps(t + 100) = 0 throughout
    actions, _ = select_many(e, GREEDY_IN, 4)  # warm-up is on t itself, not t + step_offset
    assert_uniform_in_box(actions)
    np.testing.assert_array_equal(select_many(e, GREEDY_IN, 5)[0], np.broadcast_to(GREEDY_IN, (N, 2)))


@pytest.mark.parametrize("kind", ["none", "epsilon_greedy", "gaussian", "ou"])
def test_ou_warmup_action_is_the_ou_noise(kind):
    e = expl(kind=kind, warmup_steps=256, warmup="ou", ou_theta=0.15, ou_sigma=0.6, ou_mu=0.0,
             epsilon_horizon=10)
    ou0 = np.array([0.5, 0.5], np.float32)
    for greedy in (GREEDY_IN, np.array([-7.0, 9.0], np.float32)):
        actions, new_ou = select_many(e, greedy, 100, ou=ou0)
        np.testing.assert_array_equal(actions, np.clip(new_ou, LOW_NP, HIGH_NP))
    # The OU noise itself, not greedy + noise: identical for every greedy action.
    a1, _ = select_many(e, GREEDY_IN, 100, seed=2, ou=ou0)
    a2, _ = select_many(e, np.array([-7.0, 9.0], np.float32), 100, seed=2, ou=ou0)
    np.testing.assert_array_equal(a1, a2)
    # After the warm-up the greedy action matters again.
    a3, _ = select_many(e, GREEDY_IN, 256, seed=2, ou=ou0)
    a4, _ = select_many(e, np.array([-7.0, 9.0], np.float32), 256, seed=2, ou=ou0)
    assert not np.array_equal(a3, a4)


def test_warmup_lasts_until_the_given_number_of_episodes_has_ended():
    """warmup_episodes=1 (MountainCar): OU actions past warmup_steps until the first episode ends."""
    e = expl(kind="none", warmup_steps=5, warmup="ou", warmup_episodes=1, ou_sigma=0.6)
    s = e.init()
    assert int(s.episodes) == 0
    key = jax.random.PRNGKey(0)
    greedy = np.array([0.3, -0.2], np.float32)
    a, s1 = _select(e, s, key, greedy, np.int32(5000))  # long after warmup_steps, no episode ended
    np.testing.assert_allclose(np.asarray(a), np.clip(np.asarray(s1.ou), LOW_NP, HIGH_NP), rtol=1e-6)
    s2 = e.reset(s1, np.bool_(False))
    assert int(s2.episodes) == 0
    s3 = e.reset(s2, np.bool_(True))  # the first episode ends: OU restarts at mu, the count is 1
    assert int(s3.episodes) == 1 and np.all(np.asarray(s3.ou) == 0.0)
    a, _ = _select(e, s3, key, greedy, np.int32(5001))
    np.testing.assert_array_equal(np.asarray(a), np.clip(greedy, LOW_NP, HIGH_NP))  # greedy from now on
    # Without warmup_episodes the warm-up ends at warmup_steps whatever the episodes.
    a, _ = _select(expl(kind="none", warmup_steps=5, warmup="ou"), s, key, greedy, np.int32(5))
    np.testing.assert_array_equal(np.asarray(a), np.clip(greedy, LOW_NP, HIGH_NP))
    # Episodes are counted per seed under vmap.
    batch = jax.vmap(lambda _: e.init())(np.arange(3))
    out = jax.jit(jax.vmap(e.reset))(batch, np.array([True, False, True]))
    np.testing.assert_array_equal(np.asarray(out.episodes), [1, 0, 1])



def test_warmup_terminations_lasts_until_an_episode_ends_in_a_terminal_state():
    """warmup_terminations=1: a truncated episode does not end the warm-up, a terminated one does;
    off (0), the state carries no counter."""
    e = expl(kind="none", warmup_steps=5, warmup="ou", warmup_episodes=1, warmup_terminations=1, ou_sigma=0.6)
    s = e.init()
    key = jax.random.PRNGKey(1)
    greedy = np.array([0.3, -0.2], np.float32)
    s = e.reset(s, np.bool_(True), np.bool_(False))  # truncated: one episode, no termination
    assert int(s.episodes) == 1 and int(s.terminations) == 0
    a, s1 = _select(e, s, key, greedy, np.int32(5000))
    np.testing.assert_allclose(np.asarray(a), np.clip(np.asarray(s1.ou), LOW_NP, HIGH_NP), rtol=1e-6)
    s2 = e.reset(s1, np.bool_(False), np.bool_(False))
    assert int(s2.terminations) == 0
    s3 = e.reset(s2, np.bool_(True), np.bool_(True))  # the goal: the warm-up is over
    assert int(s3.terminations) == 1
    a, _ = _select(e, s3, key, greedy, np.int32(5001))
    np.testing.assert_array_equal(np.asarray(a), np.clip(greedy, LOW_NP, HIGH_NP))
    assert expl(kind="none").init().terminations is None
    with pytest.raises(ValueError, match="warmup_terminations"):
        expl(warmup_terminations=-1)


# ------------------------------------------------------------------------------ gaussian / none


def test_gaussian_noise_has_half_range_times_sigma_scale():
    e = expl(kind="gaussian", gaussian_sigma=0.1)
    centre = np.array([0.0, 2.0], np.float32)
    actions, _ = select_many(e, centre, 0)
    noise = actions.astype(np.float64) - centre
    scale = 0.5 * (HIGH_NP - LOW_NP) * 0.1  # [0.1, 0.2]: 10 std from the bounds, no clipping
    assert np.all(np.abs(noise.mean(axis=0)) < 5 * scale / np.sqrt(N))
    np.testing.assert_allclose(noise.std(axis=0), scale, rtol=0.03)
    assert abs(np.corrcoef(noise.T)[0, 1]) < 5 / np.sqrt(N)
    # Gaussian shape: about 68.3% within one standard deviation.
    assert np.all(np.abs(np.mean(np.abs(noise) < scale, axis=0) - 0.6827) < 0.02)
    # Larger sigma -> proportionally larger noise.
    actions, _ = select_many(dataclasses.replace(e, gaussian_sigma=0.2), centre, 0)
    np.testing.assert_allclose((actions - centre).std(axis=0), 2 * scale, rtol=0.03)


def test_none_returns_clipped_greedy():
    e = expl(kind="none")
    for greedy, expected in [(GREEDY_IN, GREEDY_IN), (np.array([-3.0, 9.0], np.float32), np.array([-1.0, 4.0]))]:
        for seed in range(3):
            a, _ = _select(e, e.init(), jax.random.PRNGKey(seed), greedy, np.int32(0))
            np.testing.assert_array_equal(np.asarray(a), expected)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(kind="epsilon_greedy", epsilon_horizon=10),
        dict(kind="ou", ou_sigma=5.0),
        dict(kind="gaussian", gaussian_sigma=5.0),
        dict(kind="none"),
        dict(kind="none", warmup_steps=5, warmup="ou", ou_sigma=5.0),
    ],
)
def test_executed_actions_always_within_bounds(kwargs):
    e = expl(**kwargs)
    for greedy in (np.array([100.0, -100.0], np.float32), np.array([-100.0, 100.0], np.float32)):
        actions, _ = select_many(e, greedy, 2)
        assert np.all(actions >= LOW_NP) and np.all(actions <= HIGH_NP)
        # The far-away greedy action was clipped onto the box's faces for some draws.
        assert np.any(actions == LOW_NP) and np.any(actions == HIGH_NP)


# ------------------------------------------------------------------------------ validation


@pytest.mark.parametrize(
    "kwargs",
    [dict(kind="boltzmann"), dict(kind=""), dict(warmup="gaussian"), dict(warmup="none"),
     dict(epsilon_horizon=0), dict(epsilon_horizon=-5), dict(warmup_episodes=-1)],
)
def test_invalid_configuration_raises(kwargs):
    with pytest.raises(ValueError):
        expl(**kwargs)


def test_valid_kinds_and_warmups_construct():
    assert set(KINDS) == {"epsilon_greedy", "ou", "gaussian", "none"}
    assert set(WARMUPS) == {"uniform", "ou"}
    for kind in KINDS:
        for warmup in WARMUPS:
            assert expl(kind=kind, warmup=warmup).kind == kind


def test_select_rejects_wrong_action_shape():
    e = expl(kind="none")
    with pytest.raises((AssertionError, ValueError)):
        e.select(e.init(), jax.random.PRNGKey(0), np.zeros(3, np.float32), 0)


# ------------------------------------------------------------------------------ jit and vmap


@pytest.mark.parametrize("kind", ["epsilon_greedy", "ou"])
def test_select_under_jit_and_vmap_over_seeds(kind):
    e = expl(kind=kind, epsilon_horizon=10, ou_sigma=0.5)
    n = 3
    states = ExplorationState(ou=np.array([[0.0, 0.0], [0.5, -0.5], [1.0, 2.0]], np.float32), episodes=np.zeros(3, np.int32))
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(5), n))
    greedy = np.array([[0.3, 1.7], [-0.2, 3.0], [0.9, 0.1]], np.float32)
    t = np.array([0, 3, 20], np.int32)
    actions, new = jax.jit(jax.vmap(e.select))(states, keys, greedy, t)
    actions, new_ou = np.asarray(actions), np.asarray(new.ou)
    assert actions.shape == (n, 2) and new_ou.shape == (n, 2)
    for b in range(n):
        s_b = ExplorationState(ou=states.ou[b], episodes=np.int32(0))
        a_j, s_j = _select(e, s_b, keys[b], greedy[b], t[b])
        np.testing.assert_allclose(actions[b], np.asarray(a_j), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(new_ou[b], np.asarray(s_j.ou), rtol=1e-6, atol=1e-7)
    # Seeds are independent: different keys give different OU states.
    assert len({tuple(r) for r in new_ou}) == n
    # Eager select agrees with jit.
    a_e, s_e = e.select(ExplorationState(ou=states.ou[1], episodes=np.int32(0)), keys[1], greedy[1], t[1])
    np.testing.assert_allclose(np.asarray(a_e), actions[1], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(s_e.ou), new_ou[1], rtol=1e-6, atol=1e-7)
    if kind == "epsilon_greedy":
        np.testing.assert_array_equal(actions[2], greedy[2])  # t = 20 >= horizon: greedy
