"""Acting by rollouts through the model (``plan_horizon > 0``): the rollouts' values against a
numpy unroll (members, continuation, terminal value), the chosen action on a problem with a known
optimum, the policy's action kept where nothing beats it, each member's mean prediction, and the
planner as mbac's evaluation action."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax import Config, planning, train
from dmlac_jax.agents import make_agent
from test_mbac import TINY, _ensemble, _fill, _normalizer

GAMMA = 0.9
GAINS = np.array([0.5, 0.7], np.float32)  # member k's action gain: two worlds that disagree


def _two_worlds(states, actions):
    """Member ``k``: ``s' = 0.8 s + g_k (a, 0)`` on ``[K=2, N, 2]``, ``[K, N, 1]``; ``r = -|s'|^2``;
    terminated where ``s'_0 > 1``."""
    push = jnp.asarray(GAINS)[:, None, None] * actions * jnp.array([1.0, 0.0])
    next_states = 0.8 * states + push
    return next_states, -jnp.sum(next_states ** 2, axis=-1), (next_states[..., 0] <= 1.0).astype(jnp.float32)


def _pull_back(states):
    """A policy that pushes ``s_0`` halfway back to 0 (in ``[-1, 1]``)."""
    return jnp.clip(-0.8 * states[..., :1], -1.0, 1.0)


def test_rollout_values_equal_a_numpy_unroll_over_members():
    rng = np.random.default_rng(0)
    first = rng.uniform(-1, 1, size=(5, 1)).astype(np.float32)
    first[0] = 1.0  # s_0 = 0.8 * 0.5 + 0.7 > 1 in the second member: nothing after counts there
    obs = np.array([0.5, -0.3], np.float32)
    got = planning.rollout_values(jnp.asarray(first), jnp.asarray(obs), 4, GAMMA, 2, policy=_pull_back,
                                  member_step=_two_worlds, terminal_value=lambda s: 10.0 * s[..., 1])
    for n in range(5):
        per_member = []
        for gain in GAINS:
            s, weight, total, a = obs.astype(np.float64), 1.0, 0.0, first[n, 0]
            for _ in range(4):
                s = 0.8 * s + gain * np.array([a, 0.0])
                total += weight * -np.sum(s ** 2)
                weight *= GAMMA * float(s[0] <= 1.0)
                a = np.clip(-0.8 * s[0], -1.0, 1.0)
            per_member.append(total + weight * 10.0 * s[1])
        np.testing.assert_allclose(got[n], np.mean(per_member), rtol=1e-5)
    s1 = 0.8 * obs + GAINS[1] * np.array([1.0, 0.0])
    assert s1[0] > 1.0  # in member 1 candidate 0 ends at its first step


@pytest.mark.parametrize("hold", [2, 4])
def test_held_candidates_follow_the_policy_after_hold_steps_and_candidate_zero_throughout(hold):
    rng = np.random.default_rng(1)
    first = rng.uniform(-1, 1, size=(6, 1)).astype(np.float32)
    obs = np.array([0.4, -0.2], np.float32)
    first[0] = np.asarray(_pull_back(obs))  # the planner's candidate 0 is the policy's own action
    got = planning.rollout_values(jnp.asarray(first), jnp.asarray(obs), 5, GAMMA, 2, policy=_pull_back,
                                  member_step=_two_worlds, terminal_value=lambda s: 3.0 * s[..., 0], hold=hold)
    for n in range(6):
        per_member = []
        for gain in GAINS:
            s, weight, total = obs.astype(np.float64), 1.0, 0.0
            for j in range(5):
                a = first[n, 0] if (j < hold and n > 0) else np.clip(-0.8 * s[0], -1.0, 1.0)
                s = 0.8 * s + gain * np.array([a, 0.0])
                total += weight * -np.sum(s ** 2)
                weight *= GAMMA * float(s[0] <= 1.0)
            per_member.append(total + weight * 3.0 * s[0])
        np.testing.assert_allclose(got[n], np.mean(per_member), rtol=1e-5)
    once = planning.rollout_values(jnp.asarray(first), jnp.asarray(obs), 5, GAMMA, 2, policy=_pull_back,
                                   member_step=_two_worlds, terminal_value=lambda s: 3.0 * s[..., 0])
    np.testing.assert_allclose(once[0], got[0], rtol=1e-6)  # the policy's rollout whatever the hold
    assert not np.allclose(once[1:], got[1:], rtol=1e-3)
    with pytest.raises(ValueError, match="hold=6"):
        planning.rollout_values(jnp.asarray(first), jnp.asarray(obs), 5, GAMMA, 2, policy=_pull_back,
                                member_step=_two_worlds, terminal_value=lambda s: s[..., 0], hold=6)


def _search(policy, **kw):
    settings = dict(horizon=1, candidates=256, discount=GAMMA, members=2, policy=policy, member_step=_two_worlds,
                    terminal_value=lambda s: jnp.zeros(s.shape[:-1]))
    settings.update(kw)
    return jax.jit(lambda o, k: planning.rollout_action(o, k, jnp.array([-1.0]), jnp.array([1.0]), **settings))


def _numpy_return(a0, obs, horizon):
    """The members' mean return of first action ``a0`` then :func:`_pull_back`, plus the terminal
    value ``2 s_0``."""
    out = []
    for gain in GAINS:
        s, weight, total, a = obs.astype(np.float64), 1.0, 0.0, a0
        for _ in range(horizon):
            s = 0.8 * s + gain * np.array([a, 0.0])
            total += weight * -np.sum(s ** 2)
            weight *= GAMMA * float(s[0] <= 1.0)
            a = np.clip(-0.8 * s[0], -1.0, 1.0)
        out.append(total + weight * 2.0 * s[0])
    return np.mean(out)


@pytest.mark.parametrize("horizon", [1, 3])
def test_the_chosen_action_is_the_best_of_the_members_mean_return(horizon):
    # The best first action by brute force in numpy (what follows it is the policy's). Without the
    # terminal value the one-step optimum would be a = -0.8 s_0 mean(g) / mean(g^2); the terminal
    # value 2 s_0 pulls it up, and more so the fewer steps the policy has to undo it.
    obs = np.array([0.5, 0.7], np.float32)
    grid = np.linspace(-1, 1, 4001)
    best = grid[np.argmax([_numpy_return(a, obs, horizon) for a in grid])]
    assert best > -0.8 * 0.5 * GAINS.mean() / np.mean(GAINS ** 2) + 0.1
    search = _search(_pull_back, horizon=horizon, terminal_value=lambda s: 2.0 * s[..., 0])
    for k in range(4):
        assert abs(float(search(jnp.asarray(obs), jax.random.key(k))[0]) - best) < 0.03  # 256 draws in [-1, 1]
    chosen = float(search(jnp.asarray(obs), jax.random.key(0))[0])
    assert float(search(jnp.asarray(obs), jax.random.key(0))[0]) == chosen  # the same key, the same action
    assert _numpy_return(chosen, obs, horizon) > _numpy_return(float(_pull_back(obs)[0]), obs, horizon)


def test_the_policys_action_is_kept_where_nothing_beats_it():
    obs = jnp.array([0.25, 0.7])
    best = -0.8 * 0.25 * GAINS.mean() / np.mean(GAINS ** 2)
    optimal = lambda s: jnp.full(s.shape[:-1] + (1,), best / 0.25) * s[..., :1]  # noqa: E731
    for k in range(3):
        assert float(_search(optimal)(obs, jax.random.key(k))[0]) == pytest.approx(best, abs=1e-6)


@pytest.mark.parametrize("pull,corner", [(100.0, 1.0), (-100.0, -1.0)])
def test_bounds_put_the_box_corners_among_the_candidates(pull, corner):
    # A terminal value that rises steeply with s_0 (or falls): the best first action is the box's
    # corner, which with plan_bounds is a candidate and chosen exactly; uniform draws fall short.
    obs = jnp.array([0.1, 0.2])
    value = lambda s: pull * s[..., 0]  # noqa: E731
    for k in range(3):
        key = jax.random.key(k)
        with_bounds = float(_search(_pull_back, candidates=4, terminal_value=value, bounds=True)(obs, key)[0])
        without = float(_search(_pull_back, candidates=4, terminal_value=value)(obs, key)[0])
        assert with_bounds == corner and 0.0 < abs(without) < 1.0 and np.sign(without) == np.sign(corner)
    with pytest.raises(ValueError, match="bounds needs candidates >= 3"):
        _search(_pull_back, candidates=2, bounds=True)(obs, jax.random.key(0))


def test_member_step_is_each_members_mean_prediction():
    ens, norm = _ensemble(), _normalizer(np.random.default_rng(2))
    params = ens.init_params(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, 5, 3))
    act = jax.random.uniform(jax.random.PRNGKey(2), (4, 5, 1), minval=-2, maxval=2)
    nxt, r, cont = ens.member_step(params, norm, obs, act)
    for k in range(4):
        member = jax.tree.map(lambda p: p[k], params)
        s_n, a_n = ens.inputs(norm, obs[k], act[k])
        mean, _, logit = ens.net.apply(member, s_n, a_n)
        want_next, want_r = ens.decode(norm, obs[k], mean)
        np.testing.assert_allclose(nxt[k], want_next, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(r[k], want_r, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(cont[k], jax.nn.sigmoid(logit), rtol=1e-6)
    # No optimism bonus, and no continuation without a termination model.
    np.testing.assert_array_equal(_ensemble(disagreement_bonus=3.0).member_step(params, norm, obs, act)[1], r)
    assert np.all(_ensemble(learned_termination=False).member_step(params, norm, obs, act)[2] == 1.0)


def test_mbac_acts_by_planning_only_when_asked():
    plain = make_agent(Config(**TINY), 3, [-2.0], [2.0])
    planner = make_agent(Config(**TINY, plan_horizon=3, plan_candidates=16), 3, [-2.0], [2.0])
    state, _ = _fill(plain)
    obs = jax.random.normal(jax.random.PRNGKey(3), (4, 3))
    np.testing.assert_array_equal(plain.act(state, obs), plain.policy_action(state, obs))
    planned = jax.jit(planner.act)(state, obs)
    assert planned.shape == (4, 1) and np.all(np.abs(np.asarray(planned)) <= 2.0)
    assert not np.allclose(planned, plain.act(state, obs), atol=1e-3)
    # Each row is planned for on its own, and again gives the same action.
    for i in range(4):
        np.testing.assert_allclose(jax.jit(planner.act)(state, obs[i]), planned[i], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(jax.jit(planner.act)(state, obs), planned)


def test_plan_hold_reaches_the_planner(monkeypatch):
    seen = []
    search = planning.rollout_action

    def spy(*args, **kw):
        seen.append((kw["hold"], kw["bounds"]))
        return search(*args, **kw)

    monkeypatch.setattr(planning, "rollout_action", spy)
    held = make_agent(Config(**TINY, plan_horizon=3, plan_candidates=4, plan_hold=3), 3, [-2.0], [2.0])
    state, _ = _fill(held)
    assert held.act(state, jnp.zeros((2, 3))).shape == (2, 1) and seen == [(3, False)]
    cornered = make_agent(Config(**TINY, plan_horizon=3, plan_candidates=4, plan_bounds=True), 3, [-2.0], [2.0])
    assert cornered.act(state, jnp.zeros((2, 3))).shape == (2, 1) and seen[-1] == (1, True)


def test_a_planning_run_evaluates_with_the_planner():
    from dmlac_jax.evaluation import evaluate

    c = Config(**TINY, total_steps=64, num_seeds=2, plan_horizon=2, plan_candidates=4, eval_every=64,
               eval_episodes=1)
    result = train(c)
    returns = result.evaluations["returns"]
    assert returns.shape == (2, 1) and np.all(np.isfinite(returns)) and np.all(returns < 0)
    # The same as evaluate() of the run, which acts through the same planner.
    np.testing.assert_allclose(evaluate(result, "Pendulum-v1", episodes=1, seed=10_000 + 64), returns[:, 0],
                               rtol=1e-4)
    # Planning chooses the evaluation's actions only: the training is the plain agent's, bit for bit.
    plain = train(Config(**TINY, total_steps=64, num_seeds=2, eval_every=64, eval_episodes=1))
    np.testing.assert_array_equal(plain.rewards, result.rewards)
    for a, b in zip(jax.tree.leaves(plain.agent), jax.tree.leaves(result.agent)):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(plain.evaluations["returns"], returns)


@pytest.mark.parametrize("field,value,why", [
    ("plan_horizon", -1, "must be an integer >= 0"), ("plan_horizon", 2.5, "must be an integer >= 0"),
    ("plan_candidates", 1, "must be an integer >= 2"),
    ("plan_hold", 0, r"must be an integer in \[1, plan_horizon=5\]"),
    ("plan_hold", 6, r"must be an integer in \[1, plan_horizon=5\]"),
    ("plan_bounds", 1, "must be True or False"),
])
def test_planning_settings_name_the_field(field, value, why):
    with pytest.raises(ValueError, match=f"Config.{field}=.*{why}"):
        Config(algo="mbac", **{"plan_horizon": 5, field: value})


def test_planning_is_mbacs_alone_and_off_by_default():
    with pytest.raises(ValueError, match="Config.plan_horizon=5: applies to algo='mbac' only"):
        Config(algo="sac", plan_horizon=5)
    with pytest.raises(ValueError, match="Config.plan_hold=2: "):
        Config(algo="sac", plan_hold=2)
    with pytest.raises(ValueError, match=r"Config.plan_hold=2: must be 1 without acting by rollouts"):
        Config(algo="mbac", plan_hold=2)
    with pytest.raises(ValueError, match=r"Config.plan_bounds=True: applies to acting by rollouts only \(plan_horizon > 0; got 0\)"):
        Config(algo="mbac", plan_bounds=True)
    with pytest.raises(ValueError, match=r"Config.plan_bounds=True: needs plan_candidates >= 3 .*got 2"):
        Config(algo="mbac", plan_horizon=5, plan_candidates=2, plan_bounds=True)
    with pytest.raises(ValueError, match="Config.plan_bounds=True: "):
        Config(algo="sac", plan_bounds=True)
    assert Config().plan_horizon == 0
