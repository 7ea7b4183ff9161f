"""Learning probes: tiny problems with analytic answers that DDPG's critic and DMLAC's value and
models must reach in a few hundred updates (``UPDATES``), so that a broken loss, target, discount or terminal
mask fails a test rather than only bending a learning curve.

Each probe fills a uniform replay buffer directly with transitions of a known problem (no
environment loop), then, for each of ``SEEDS`` seeds, runs ``UPDATES`` updates as one
``agent.update`` call (its ``lax.scan``) and compares the networks with the analytic values.

- Bandit: one state ``s``, action ``a`` in ``[-1, 1]``, reward ``r(a) = 1 - (a - A_STAR)^2``; the
  episode terminates after the one step. Optimal action ``A_STAR``, optimal value ``max r = 1``.
- Chain: ``s0 -> s1 -> terminal`` whatever the action, rewards ``R1`` then ``R2`` (independent of
  the action), so every policy has ``V(s0) = R1 + gamma R2``, ``V(s1) = R2``, ``V(terminal) = 0``.
- Trade-off: from ``s0`` the action ``a`` costs ``a^2`` and moves to ``(0, a)``; there a bandit
  pays ``y + 1 - (b - A_STAR)^2`` and the episode ends. So ``V*((0, y)) = y + 1`` (at ``b = A_STAR``),
  ``Q*(s0, a) = -a^2 + gamma (a + 1)``, the optimal first action is ``gamma / 2`` and
  ``V*(s0) = gamma + gamma^2 / 4``: the value reaches ``s0`` only through the greedy action at the
  next state, and the first action is right only if the policy looks past its immediate reward.

DDPG's terminal transitions carry ``terminated=True``, which its critic target masks. DMLAC's target
has no mask: as the training loop does (thesis sections 2.2, 4.3), each terminal transition is
followed in the buffer by ``absorbing_transitions`` rows ``(s_T, random a, s_T, r = 0)``, from
which the models learn that the terminal state is absorbing and so has value 0.

All probes of one algorithm share a configuration and shapes, so each algorithm compiles one program
(training and evaluation of a seed) for the whole file.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax import Config
from dmlac_jax.agents import make_agent
from dmlac_jax.replay import Transition, example_transition

SEEDS = 3
BASE_SEED = 0
UPDATES = 900
CAPACITY = 1200
GAMMA = 0.8
A_STAR = 0.5
R1, R2 = 0.5, 2.0
K_ABSORBING = 1

OBS_DIM, LOW, HIGH = 2, (-1.0,), (1.0,)
S0, S1, S_TERMINAL = (1.0, 0.0), (0.0, 1.0), (-1.0, -1.0)
S_BANDIT = S0
Y_PROBES = (-0.5, 0.5)  # trade-off states (0, y) where the networks are checked
PROBE_OBS = (S0, S1, S_TERMINAL) + tuple((0.0, y) for y in Y_PROBES)  # every network is evaluated here
# Where the fits are checked: inside the box, away from its edges (one-sided data, the largest fit errors).
ACTION_GRID = np.linspace(-0.75, 0.75, 7, dtype=np.float32)[:, None]

# Small networks, uniform replay, a fast target (tau) so that a few hundred updates converge.
# n_step = 2 makes DMLAC's targets mix a 1- and a 2-step imagined return (lambda = 0.5); DDPG ignores it.
PROBE_CONFIG = dict(
    replay="uniform", replay_capacity=CAPACITY, batch_size=64, updates_per_step=UPDATES,
    learning_starts=1, discount=GAMMA, n_step=2, lam=0.5, tau=0.1, absorbing_transitions=K_ABSORBING,
    policy_hidden=(32,), value_hidden=(32, 32), embed_dim=32, sa_hidden=(32,),
    policy_lr=5e-3, critic_lr=3e-3, model_lr=3e-3,
)


def bandit_reward(action):
    return 1.0 - np.square(np.asarray(action, np.float32)[..., 0] - A_STAR)


def trade_off_q0(action):
    """``Q*(s0, a) = -a^2 + gamma V*((0, a))`` with ``V*((0, y)) = y + 1``."""
    a = np.asarray(action, np.float32)[..., 0]
    return -np.square(a) + GAMMA * (a + 1.0)


def _fixed(obs, reward, next_obs, terminated):
    """A step between fixed states; ``reward(action [n, 1]) -> [n]``."""
    return lambda prev_action, a: (obs, reward(a), next_obs, terminated)


def _constant(value):
    return lambda a: np.full(len(a), value, np.float32)


def _trade_off_first(prev_action, a):
    return S0, -np.square(a[:, 0]), np.concatenate([np.zeros_like(a), a], axis=1), False


def _trade_off_second(prev_action, b):
    y = prev_action  # the state (0, y) the first action led to
    return np.concatenate([np.zeros_like(y), y], axis=1), y[:, 0] + bandit_reward(b), S_TERMINAL, True


# Episodes as lists of steps: step(previous action [n, 1] or None, action [n, 1]) ->
# (obs, reward [n], next_obs, terminated); states are [S] (fixed) or [n, S].
# DDPG's bandit ends where it started: only `terminated` stops the bootstrap from r(a) + gamma max Q.
BANDIT = {"ddpg": [_fixed(S_BANDIT, bandit_reward, S_BANDIT, True)],
          "dmlac": [_fixed(S_BANDIT, bandit_reward, S_TERMINAL, True)]}
CHAIN = [_fixed(S0, _constant(R1), S1, False), _fixed(S1, _constant(R2), S_TERMINAL, True)]
TRADE_OFF = [_trade_off_first, _trade_off_second]


def _agent(algo):
    return make_agent(Config(algo=algo, **PROBE_CONFIG), OBS_DIM, LOW, HIGH)


def _rows(obs, action, reward, next_obs, terminated):
    n = len(action)
    tile = lambda x: np.broadcast_to(np.asarray(x, np.float32), (n, OBS_DIM))  # [S] or [n, S]
    return Transition(tile(obs), action, np.asarray(reward, np.float32), tile(next_obs), np.full((n,), terminated))


def _buffer(agent, algo, steps, rng):
    """A uniform buffer filled with ``CAPACITY // rows_per_episode`` episodes of ``steps`` (whose last
    step terminates), each step with a uniform random action; for DMLAC each terminal step is followed
    by ``K_ABSORBING`` absorbing rows ``(s_T, random a, s_T, 0)``, as the training loop stores them."""
    absorbing = K_ABSORBING if algo == "dmlac" else 0
    n = CAPACITY // (len(steps) + absorbing)
    uniform_actions = lambda: rng.uniform(LOW[0], HIGH[0], size=(n, 1)).astype(np.float32)
    parts, prev = [], None
    for step in steps:
        a = uniform_actions()
        obs, reward, next_obs, terminated = step(prev, a)
        parts.append(_rows(obs, a, reward, next_obs, terminated))
        for _ in range(absorbing if terminated else 0):
            parts.append(_rows(next_obs, uniform_actions(), np.zeros(n), next_obs, True))
        prev = a
    rows = jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
    buffer = agent.replay_buffer
    return buffer.add_batch(buffer.init(example_transition(OBS_DIM, 1)), rows)


def _evaluate(agent, state):
    """The networks at the P states of ``PROBE_OBS``: ``mu [P]``; ``v [P]`` (DMLAC); ``q``, ``reward
    [P, G]`` and ``next_obs [P, G, S]`` at the G actions of ``ACTION_GRID``."""
    nets = agent.networks
    obs = jnp.asarray(PROBE_OBS, jnp.float32)
    grid_obs = jnp.broadcast_to(obs[:, None], (len(PROBE_OBS), len(ACTION_GRID), OBS_DIM))
    grid_act = jnp.broadcast_to(jnp.asarray(ACTION_GRID), (len(PROBE_OBS),) + ACTION_GRID.shape)
    out = {"mu": agent.act(state, obs)[:, 0]}
    if hasattr(state, "q"):
        out["q"] = nets["q"].apply(state.q.params, grid_obs, grid_act)
    else:
        out["v"] = nets["value"].apply(state.value.params, obs)
        out["reward"] = nets["reward"].apply(state.reward.params, grid_obs, grid_act)
        out["next_obs"] = nets["transition"].apply(state.transition.params, grid_obs, grid_act)
    return out


@partial(jax.jit, static_argnums=0)
def _train_and_evaluate(agent, replay, key):
    """One seed: init, ``UPDATES`` updates (one ``agent.update``), then :func:`_evaluate`; and the
    metrics averaged over the updates."""
    k_init, k_update = jax.random.split(key)
    state, _, metrics = agent.update(agent.init(k_init), replay, k_update)
    return _evaluate(agent, state), metrics


def _learn(algo, steps):
    """Train SEEDS seeds on the probe; the evaluations of every seed, stacked: ``{name: [SEEDS, ...]}``."""
    agent = _agent(algo)
    replay = _buffer(agent, algo, steps, np.random.default_rng(BASE_SEED))
    results = []
    for key in jax.random.split(jax.random.PRNGKey(BASE_SEED), SEEDS):
        out, metrics = _train_and_evaluate(agent, replay, key)
        for name, value in metrics.items():
            assert np.isfinite(value), name
        results.append(out)
    return {name: np.stack([np.asarray(r[name]) for r in results]) for name in results[0]}


def _close(actual, expected, atol, what):
    actual = np.asarray(actual)
    expected = np.broadcast_to(np.asarray(expected, np.float32), actual.shape)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=atol, err_msg=what)


def test_ddpg_bandit_critic_and_actor():
    """Q(s, a) = r(a) = 1 - (a - 0.5)^2 for a in [-0.75, 0.75] (within 0.1) and mu(s) = 0.5 (within
    0.15, a regret under 0.0225), over 3 seeds. The next observation is s itself, so a critic that
    bootstrapped from the terminal transition would have Q = r(a) + gamma / (1 - gamma) = r(a) + 4."""
    out = _learn("ddpg", BANDIT["ddpg"])
    _close(out["q"][:, 0], bandit_reward(ACTION_GRID), 0.1, "Q(s, a) vs r(a)")
    _close(out["mu"][:, 0], A_STAR, 0.15, "mu(s) vs the optimal action")


def test_dmlac_bandit_models_value_and_policy():
    """M_r(s, a) = r(a) = 1 - (a - 0.5)^2 for a in [-0.75, 0.75] (within 0.1); M_T(s, a) = s_T (within
    0.05); mu(s) = 0.5 (within 0.15); V(s) = max_a r(a) = 1 and V(s_T) = 0 (within 0.15), over 3 seeds."""
    out = _learn("dmlac", BANDIT["dmlac"])
    _close(out["reward"][:, 0], bandit_reward(ACTION_GRID), 0.1, "M_r(s, a) vs r(a)")
    _close(out["next_obs"][:, 0], S_TERMINAL, 0.05, "M_T(s, a) vs s_T")
    _close(out["mu"][:, 0], A_STAR, 0.15, "mu(s) vs the optimal action")
    _close(out["v"][:, [0, 2]], [1.0, 0.0], 0.15, "[V(s), V(s_T)] vs [1, 0]")


def test_ddpg_chain_critic():
    """Q(s0, a) = R1 + gamma R2 = 0.5 + 0.8 * 2 = 2.1 and Q(s1, a) = R2 = 2 for every a in [-0.75, 0.75]
    (within 0.05), over 3 seeds. (A discount of 1, 0, 1 - gamma or gamma^2 moves Q(s0) by >= 0.32.)"""
    out = _learn("ddpg", CHAIN)
    _close(out["q"][:, 0], R1 + GAMMA * R2, 0.05, "Q(s0, a) vs R1 + gamma R2")
    _close(out["q"][:, 1], R2, 0.05, "Q(s1, a) vs R2")


def test_dmlac_chain_value_and_models():
    """V(s0) = R1 + gamma R2 = 2.1, V(s1) = R2 = 2, V(s_T) = 0 (within 0.15: the policy's argmax over
    the reward model's small errors at the absorbing s_T biases V up by up to ~0.1); M_T(s0, a) = s1,
    M_T(s1, a) = s_T (within 0.05); M_r(s0, a) = R1, M_r(s1, a) = R2 (within 0.05), for every a in
    [-0.75, 0.75], over 3 seeds. (A discount of 1, 0, 1 - gamma or gamma^2 moves V(s0) by >= 0.32.)"""
    out = _learn("dmlac", CHAIN)
    _close(out["v"][:, :3], [R1 + GAMMA * R2, R2, 0.0], 0.15, "[V(s0), V(s1), V(s_T)] vs [R1 + gamma R2, R2, 0]")
    _close(out["next_obs"][:, 0], S1, 0.05, "M_T(s0, a) vs s1")
    _close(out["next_obs"][:, 1], S_TERMINAL, 0.05, "M_T(s1, a) vs s_T")
    _close(out["reward"][:, 0], R1, 0.05, "M_r(s0, a) vs R1")
    _close(out["reward"][:, 1], R2, 0.05, "M_r(s1, a) vs R2")


def test_ddpg_trade_off_critic_and_actor():
    """Q(s0, a) = -a^2 + gamma (a + 1) and Q((0, y), b) = y + 1 - (b - 0.5)^2 for y in {-0.5, 0.5}, a and b
    in [-0.75, 0.75] (within 0.1); mu(s0) = gamma / 2 = 0.4 and mu((0, y)) = 0.5 (within 0.15), over 3
    seeds. (A critic that bootstrapped at a = 0 instead of mu'(s') would be off by gamma 0.5^2 = 0.2 at s0.)"""
    out = _learn("ddpg", TRADE_OFF)
    _close(out["q"][:, 0], trade_off_q0(ACTION_GRID), 0.1, "Q(s0, a) vs -a^2 + gamma (a + 1)")
    for i, y in enumerate(Y_PROBES, start=3):
        _close(out["q"][:, i], y + bandit_reward(ACTION_GRID), 0.1, f"Q((0, {y}), b) vs y + r(b)")
    _close(out["mu"][:, 0], GAMMA / 2, 0.15, "mu(s0) vs gamma / 2")
    _close(out["mu"][:, 3:], A_STAR, 0.15, "mu((0, y)) vs the bandit's optimal action")


def test_dmlac_trade_off_value_models_and_policy():
    """V(s0) = gamma + gamma^2 / 4 = 0.96 and V((0, y)) = y + 1 for y in {-0.5, 0.5} (within 0.15);
    M_T(s0, a) = (0, a) (within 0.05); mu(s0) = gamma / 2 = 0.4 and mu((0, y)) = 0.5 (within 0.15), over
    3 seeds. (A policy that maximised only M_r would choose mu(s0) = 0.)"""
    out = _learn("dmlac", TRADE_OFF)
    _close(out["v"][:, [0, 3, 4]], [GAMMA + GAMMA**2 / 4] + [y + 1 for y in Y_PROBES], 0.15,
           "[V(s0), V((0, y))] vs [gamma + gamma^2 / 4, y + 1]")
    _close(out["next_obs"][:, 0], np.concatenate([np.zeros_like(ACTION_GRID), ACTION_GRID], 1), 0.05,
           "M_T(s0, a) vs (0, a)")
    _close(out["mu"][:, 0], GAMMA / 2, 0.15, "mu(s0) vs gamma / 2")
    _close(out["mu"][:, 3:], A_STAR, 0.15, "mu((0, y)) vs the bandit's optimal action")
