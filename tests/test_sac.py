"""SAC: the tanh-Gaussian distribution against a numpy change of variables, the losses against
hand computation, critic members independent, the temperature moving towards its target, and a
bandit probe whose critic and policy must reach their analytic values."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax import Config, distributions, losses, train
from dmlac_jax.agents import SAC, make_agent
from dmlac_jax.networks import CriticEnsemble
from dmlac_jax.replay import Transition, example_transition

LOW, HIGH = np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32)
TINY = dict(algo="sac", policy_hidden=(16,), embed_dim=16, sa_hidden=(16,), batch_size=32, replay="uniform",
            replay_capacity=256, updates_per_step=1, learning_starts=1)


def test_tanh_gaussian_log_prob_is_the_change_of_variables():
    rng = np.random.default_rng(0)
    mean, log_std = rng.normal(size=(5, 2)), rng.normal(scale=0.5, size=(5, 2))
    u = mean + np.exp(log_std) * rng.normal(size=(5, 2)) * 3  # far tails too
    a = LOW + (np.tanh(u) + 1) * (HIGH - LOW) / 2
    gauss = -0.5 * ((u - mean) / np.exp(log_std)) ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    # da/du = (1 - tanh(u)^2) (high - low) / 2 per dimension
    expected = np.sum(gauss - np.log((1 - np.tanh(u) ** 2) * (HIGH - LOW) / 2), axis=-1)
    got = distributions.log_prob_of_presquash(jnp.asarray(u, jnp.float32), jnp.asarray(mean, jnp.float32),
                                              jnp.asarray(log_std, jnp.float32), LOW, HIGH)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(distributions.squash(jnp.asarray(u, jnp.float32), LOW, HIGH), a, rtol=1e-5, atol=1e-6)


def test_tanh_gaussian_density_integrates_to_one_and_samples_follow_it():
    low, high = jnp.array([-2.0]), jnp.array([2.0])
    mean, log_std = jnp.array([0.7]), jnp.array([-0.3])
    a = np.linspace(-2, 2, 200_001)[1:-1]
    u = np.arctanh((a - -2.0) / 2.0 - 1.0)  # invert the squash
    density = np.exp(np.asarray(distributions.log_prob_of_presquash(jnp.asarray(u[:, None], jnp.float32),
                                                                     mean, log_std, low, high)))
    assert abs(np.sum(density) * (a[1] - a[0]) - 1.0) < 2e-3
    actions, log_prob = distributions.sample(jax.random.PRNGKey(0), jnp.broadcast_to(mean, (100_000, 1)),
                                             jnp.broadcast_to(log_std, (100_000, 1)), low, high)
    # The sampled actions' mean matches the density's; log_prob is the density at the sample.
    assert abs(float(actions.mean()) - float(np.sum(a * density) * (a[1] - a[0]))) < 0.01
    u_s = np.arctanh(np.clip(np.asarray(actions[:5, 0]) / 2.0, -1 + 1e-6, 1 - 1e-6))
    expected = distributions.log_prob_of_presquash(jnp.asarray(u_s[:, None], jnp.float32), mean, log_std, low, high)
    np.testing.assert_allclose(log_prob[:5], expected, rtol=1e-3, atol=1e-3)


def test_sample_is_reparameterised():
    def mean_action(mean):
        a, _ = distributions.sample(jax.random.PRNGKey(1), jnp.broadcast_to(mean, (1000, 1)),
                                    jnp.full((1000, 1), -3.0), jnp.array([-1.0]), jnp.array([1.0]))
        return a.mean()
    # With a narrow std, E[a] ~ tanh(mean): its derivative is 1 - tanh^2.
    np.testing.assert_allclose(jax.grad(mean_action)(jnp.array([0.3])), 1 - np.tanh(0.3) ** 2, rtol=0.02)


def test_critic_members_are_independent_and_evaluated_together():
    net = CriticEnsemble(num=3, embed_dim=8, hidden=(8,))
    s, a = jnp.ones((4, 3)), jnp.ones((4, 1))
    params = net.init(jax.random.PRNGKey(0), s[0], a[0])
    q = net.apply(params, s, a)
    assert q.shape == (3, 4) and len(set(np.round(np.asarray(q[:, 0]), 5))) == 3  # distinct members
    grads = jax.grad(lambda p: net.apply(p, s, a)[1].sum())(params)
    for leaf in jax.tree.leaves(grads):  # member 1's output reaches member 1's parameters only
        assert float(jnp.abs(leaf[0]).sum()) == 0 and float(jnp.abs(leaf[2]).sum()) == 0
        assert float(jnp.abs(leaf[1]).sum()) > 0


def test_critic_targets_and_losses_by_hand():
    q_values = jnp.array([[1.0, 2.0], [0.5, 3.0]])  # [N=2, B=2]
    q_apply = lambda p, s, a: q_values * p  # noqa: E731
    policy_sample = lambda p, s, k: (jnp.zeros((2, 1)), jnp.array([-1.0, 0.5]))  # noqa: E731
    log_alpha = jnp.log(0.2)
    y = losses.sac_critic_targets(None, 1.0, log_alpha, jnp.array([1.0, -1.0]), jnp.zeros((2, 3)),
                                  jnp.array([False, True]), 0.9, jax.random.PRNGKey(0),
                                  policy_sample=policy_sample, q_apply=q_apply)
    # seed 0: 1 + 0.9 (min(1, 0.5) - 0.2 * -1) = 1.63; seed 1 terminated: -1
    np.testing.assert_allclose(y, [1.63, -1.0], rtol=1e-6)
    loss, td = losses.sac_critic_loss(1.0, jnp.zeros((2, 3)), jnp.zeros((2, 1)), y, q_apply=q_apply)
    errors = np.asarray(y)[None] - np.asarray(q_values)
    np.testing.assert_allclose(loss, np.sum(np.mean(0.5 * errors ** 2, axis=1)), rtol=1e-6)
    np.testing.assert_allclose(td, errors.mean(0), rtol=1e-6)
    actor, log_prob = losses.sac_actor_loss(None, 1.0, log_alpha, jnp.zeros((2, 3)), jax.random.PRNGKey(0),
                                            policy_sample=policy_sample, q_apply=q_apply)
    np.testing.assert_allclose(actor, np.mean(0.2 * np.array([-1.0, 0.5]) - np.array([0.5, 2.0])), rtol=1e-6)


@pytest.mark.parametrize("log_prob, direction", [(3.0, +1), (0.5, -1), (-3.0, -1)])
def test_temperature_moves_towards_the_target_entropy(log_prob, direction):
    """Target entropy -1: an entropy -log_prob below it (-3) raises alpha, above it (-0.5, 3) lowers it."""
    grad = jax.grad(lambda la: losses.sac_temperature_loss(la, jnp.full((8,), log_prob), -1.0)[0])(0.0)
    assert np.sign(-float(grad)) == direction  # a descent step moves log(alpha) this way


def test_sac_config_checks_name_the_field():
    with pytest.raises(ValueError, match="num_critics"):
        Config(algo="sac", num_critics=0)
    with pytest.raises(ValueError, match="log_std_bounds"):
        Config(algo="sac", log_std_bounds=(2.0, -5.0))
    with pytest.raises(ValueError, match="bounding"):
        Config(algo="sac", bounding="tanh")
    assert Config(algo="sac").effective_exploration == "none"
    assert Config(algo="ddpg").effective_exploration == "epsilon_greedy"


def _bandit_replay(agent, n=256, seed=0):
    """One state, actions uniform in [-1, 1], r(a) = 1 - (a - 0.5)^2, every episode one step."""
    rng = np.random.default_rng(seed)
    s = np.tile(np.array([[0.3, -0.2, 0.5]], np.float32), (n, 1))
    a = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
    r = (1 - (a[:, 0] - 0.5) ** 2).astype(np.float32)
    state = agent.replay_buffer.init(example_transition(3, 1))
    return agent.replay_buffer.add_batch(state, Transition(s, a, r, s, np.ones(n, bool)))


def test_sac_bandit_probe_critic_reaches_the_reward_and_the_policy_its_optimum():
    """A terminal bandit: Q(s, a) = r(a) for every critic whatever alpha; the policy's mode is
    near the optimum a* = 0.5 (the entropy bonus moves it by little); the temperature is tuned."""
    config = Config(**{**TINY, "policy_hidden": (32,), "embed_dim": 32, "sa_hidden": (32,), "batch_size": 64,
                       "policy_lr": 3e-3, "critic_lr": 3e-3, "alpha_lr": 3e-3, "updates_per_step": 600,
                       "init_temperature": 0.1})
    agent = make_agent(config, 3, [-1.0], [1.0])
    assert isinstance(agent, SAC)
    state = agent.init(jax.random.PRNGKey(0))
    replay = _bandit_replay(agent)
    state, replay, metrics = jax.jit(agent.update)(state, replay, jax.random.PRNGKey(1))
    s = jnp.tile(jnp.array([[0.3, -0.2, 0.5]]), (7, 1))
    grid = jnp.linspace(-0.75, 0.75, 7)[:, None]
    q = agent.networks["q"].apply(state.q.params, s, grid)  # [2, 7]
    np.testing.assert_allclose(q, np.broadcast_to(1 - (np.asarray(grid[:, 0]) - 0.5) ** 2, (2, 7)), atol=0.1)
    assert abs(float(agent.act(state, s[0])[0]) - 0.5) < 0.15
    assert all(np.isfinite(float(v)) for v in metrics.values())
    assert float(metrics["alpha"]) != pytest.approx(0.1)  # the temperature was tuned


def test_sac_trains_in_the_jitted_loop_and_evaluates():
    config = Config.preset("pendulum", **{**TINY, "batch_size": 16, "replay_capacity": 1_000, "total_steps": 80,
                                          "chunk_size": 40, "learning_starts": 20, "updates_per_step": 2,
                                          "exploration": "auto", "progress": False})
    r = train(config)
    assert set(r.metrics) == {"alpha", "critic_loss", "entropy", "policy_loss", "q_target"}
    assert np.isfinite(r.metrics["critic_loss"][:, 20:]).all()
    # Before learning starts the warm-up is uniform; after it the policy samples (not its mode).
    actions = np.asarray(r.state.replay.data.action)[0, :80, 0]
    assert np.all(np.abs(actions) <= 2.0) and np.std(actions[20:]) > 0.05
    from dmlac_jax import evaluate

    scores = evaluate(r, "Pendulum-v1", episodes=1)
    assert scores.shape == (1,) and -16.3 * 200 < scores[0] < 0
    chex.assert_trees_all_equal_shapes(r.agent.q.params, r.agent.q.target_params)
    assert math.isfinite(float(r.agent.temperature.params["log_alpha"][0]))
