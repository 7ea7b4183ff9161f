"""DMLAC and DDPG updates on random data: what changes, by how much, under jit and vmap."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from dmlac_jax import Config
from dmlac_jax.agents import DMLAC, DDPG, make_agent
from helpers import linear_system_replay

S, A, N = 3, 1, 200
TINY = dict(policy_hidden=(16,), value_hidden=(16,), embed_dim=16, sa_hidden=(16,), batch_size=32,
            replay_capacity=256, updates_per_step=3, learning_starts=1)


def _agent(algo, replay="prioritized", **kw):
    return make_agent(Config(algo=algo, replay=replay, **{**TINY, **kw}), S, [-2.0], [2.0])


def _filled_replay(agent, seed=0):
    return linear_system_replay(agent, N, seed, S, A)


def _max_abs_diff(a, b):
    return max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.fixture(scope="module")
def dmlac_update():
    agent = _agent("dmlac")
    return agent, jax.jit(agent.update)


def _model_losses_on_buffer(agent, state, replay):
    """The models' losses over the whole buffer (the prioritized minibatches are biased to hard ones)."""
    from dmlac_jax import losses

    nets, d = agent.networks, replay.data
    model, _ = losses.transition_model_loss(state.transition.params, d.obs[:N], d.action[:N], d.next_obs[:N],
                                            transition_apply=nets["transition"].apply)
    reward, _ = losses.reward_model_loss(state.reward.params, d.obs[:N], d.action[:N], d.reward[:N],
                                         reward_apply=nets["reward"].apply)
    return float(model), float(reward)


def test_dmlac_update_lowers_model_losses(dmlac_update):
    agent, update = dmlac_update
    state = agent.init(jax.random.PRNGKey(0))
    replay = _filled_replay(agent)
    model0, reward0 = _model_losses_on_buffer(agent, state, replay)
    for i in range(60):
        state, replay, m = update(state, replay, jax.random.PRNGKey(i))
    model1, reward1 = _model_losses_on_buffer(agent, state, replay)
    assert model1 < 0.2 * model0
    assert reward1 < 0.5 * reward0
    assert all(np.isfinite(float(v)) for v in m.values())


def test_dmlac_update_changes_every_network_and_tracks_targets():
    agent = _agent("dmlac", updates_per_step=1)
    state = agent.init(jax.random.PRNGKey(1))
    replay = _filled_replay(agent)
    new, new_replay, _ = jax.jit(agent.update)(state, replay, jax.random.PRNGKey(2))
    for name in ("policy", "value", "transition", "reward"):
        assert _max_abs_diff(getattr(state, name).params, getattr(new, name).params) > 0, name
    # Soft update (eq. 3.13) from the initial copy: theta' = tau * theta_new + (1 - tau) * theta_old.
    for name in ("policy", "value"):
        expected = optax.incremental_update(getattr(new, name).params, getattr(state, name).target_params, 0.01)
        chex.assert_trees_all_close(getattr(new, name).target_params, expected, rtol=1e-6, atol=1e-7)
    assert new.transition.target_params is None
    # Prioritized replay: each of the three streams had its sampled priorities rewritten.
    changed = [bool(np.any(np.asarray(a[-1]) != np.asarray(b[-1]))) for a, b in zip(new_replay.tree, replay.tree)]
    assert changed == [True, True, True]


def test_ddpg_update_changes_actor_critic_and_targets():
    agent = _agent("ddpg", updates_per_step=1)
    state = agent.init(jax.random.PRNGKey(3))
    replay = _filled_replay(agent)
    new, new_replay, m = jax.jit(agent.update)(state, replay, jax.random.PRNGKey(4))
    assert set(m) == {"critic_loss", "policy_loss", "q_target"}
    for name in ("policy", "q"):
        assert _max_abs_diff(getattr(state, name).params, getattr(new, name).params) > 0
        expected = optax.incremental_update(getattr(new, name).params, getattr(state, name).target_params, 0.01)
        chex.assert_trees_all_close(getattr(new, name).target_params, expected, rtol=1e-6, atol=1e-7)
    assert bool(np.any(np.asarray(new_replay.tree[0][-1]) != np.asarray(replay.tree[0][-1])))


def test_ddpg_critic_learns_the_reward_with_zero_discount():
    agent = _agent("ddpg", replay="uniform", discount=0.0, critic_lr=3e-3)
    state = agent.init(jax.random.PRNGKey(5))
    replay = _filled_replay(agent)
    update = jax.jit(agent.update)
    losses = []
    for i in range(80):
        state, replay, m = update(state, replay, jax.random.PRNGKey(i))
        losses.append(float(m["critic_loss"]))
    assert losses[-1] < 0.2 * losses[0]


def test_fused_updates_equal_sequential_update_once(dmlac_update):
    agent, update = dmlac_update
    state = agent.init(jax.random.PRNGKey(6))
    replay = _filled_replay(agent)
    key = jax.random.PRNGKey(7)
    fused_state, fused_replay, _ = update(state, replay, key)
    once = jax.jit(agent.update_once)
    s, r = state, replay
    for k in jax.random.split(key, agent.config.updates_per_step):
        s, r, _ = once(s, r, k)
    chex.assert_trees_all_close(fused_state, s, rtol=1e-5, atol=1e-6)
    chex.assert_trees_all_close(fused_replay.tree, r.tree, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("algo", ["dmlac", "ddpg"])
def test_update_vmapped_over_seeds_equals_each_seed(algo):
    agent = _agent(algo, replay="uniform", updates_per_step=2)
    keys = jax.random.split(jax.random.PRNGKey(8), 3)
    states = jax.vmap(agent.init)(keys)
    replays = jax.tree.map(lambda *x: jnp.stack(x), *[_filled_replay(agent, seed=i) for i in range(3)])
    upd_keys = jax.random.split(jax.random.PRNGKey(9), 3)
    v_states, _, v_metrics = jax.jit(jax.vmap(agent.update))(states, replays, upd_keys)
    update = jax.jit(agent.update)
    for i in range(3):
        s_i, _, m_i = update(jax.tree.map(lambda x: x[i], states), jax.tree.map(lambda x: x[i], replays), upd_keys[i])
        chex.assert_trees_all_close(jax.tree.map(lambda x: x[i], v_states), s_i, rtol=1e-4, atol=1e-5)
        chex.assert_trees_all_close(jax.tree.map(lambda x: x[i], v_metrics), m_i, rtol=1e-4, atol=1e-5)


def test_uniform_dmlac_uses_one_minibatch_and_act_shapes():
    agent = _agent("dmlac", replay="uniform")
    assert agent.replay_buffer.num_streams == 0
    state = agent.init(jax.random.PRNGKey(10))
    assert agent.act(state, jnp.zeros(S)).shape == (A,)
    assert agent.act(state, jnp.zeros((4, S))).shape == (4, A)


def test_absorbing_priorities_leave_the_value_stream():
    agent = _agent("dmlac")
    replay = _filled_replay(agent)
    p = agent.absorbing_priorities(replay)
    np.testing.assert_array_equal(np.asarray(p)[2], 0.0)
    np.testing.assert_array_equal(np.asarray(p)[:2], np.asarray(replay.max_priority)[:2])
    assert isinstance(agent, DMLAC) and isinstance(_agent("ddpg"), DDPG)


@pytest.mark.parametrize("algo", ["dmlac", "ddpg"])
def test_clipped_td_priority_zeroes_only_negative_td_errors_of_the_td_stream(algo):
    """td_priority="clipped" (the original code): p = max(delta, 0) + eps in the TD stream only."""
    agent = _agent(algo, td_priority="clipped", new_priority="error")
    abs_agent = _agent(algo, new_priority="error")
    errors = jnp.array([[-2.0, 0.5, -0.25], [1.5, -3.0, 0.75]])[:, :agent.num_streams]
    td = agent.td_stream
    clipped = np.asarray(agent.priority_errors(errors))
    expected = np.asarray(errors).copy()
    expected[:, td] = np.maximum(expected[:, td], 0.0)
    np.testing.assert_array_equal(clipped, expected)
    np.testing.assert_array_equal(np.asarray(abs_agent.priority_errors(errors)), np.asarray(errors))
    for stream in range(agent.num_streams):
        np.testing.assert_array_equal(np.asarray(agent.priority_errors(errors[:, stream], stream)),
                                      expected[:, stream])
    # A stored transition's own priorities go through the same rule.
    state = agent.init(jax.random.PRNGKey(0))
    replay = _filled_replay(agent)
    tr = jax.tree.map(lambda x: x[0], replay.data)
    own = np.array(agent.transition_errors(state, tr))
    own[td] = max(own[td], 0.0)
    np.testing.assert_allclose(np.asarray(agent.new_priorities(state, replay, tr)),
                               np.abs(own) + agent.config.per_eps, rtol=1e-6)


def test_rescore_recomputes_a_moving_window_and_keeps_absorbing_entries_out_of_the_value_stream():
    k = 40
    agent = _agent("dmlac", rescore_per_step=k, per_alpha=1.0, per_eps=0.0)
    buf = agent.replay_buffer
    state = agent.init(jax.random.PRNGKey(1))
    replay = _filled_replay(agent)  # N = 200 entries, priority 1 everywhere
    # Entry 7 is absorbing: out of the value stream.
    replay = buf.update_priorities(replay, 2, jnp.array([7]), jnp.array([0.0]))
    replay = replay.replace(tree=tuple(
        levels if s != 2 else agent.replay_buffer._set_leaves(levels, jnp.array([7]), jnp.array([7]), jnp.zeros(1))
        for s, levels in enumerate(replay.tree)))
    t = 6  # window (6 * 40 + [0, 40)) mod 200 = slots 40 ... 79; a second call at t = 0: 0 ... 39
    out = jax.jit(agent.rescore)(state, replay, jnp.int32(t))
    out = jax.jit(agent.rescore)(state, out, jnp.int32(0))
    errors = np.abs(np.asarray(jax.vmap(lambda tr: agent.transition_errors(state, tr))(
        jax.tree.map(lambda x: x[:N], replay.data))))  # [N, 3]
    leaves = np.stack([np.asarray(levels[-1])[:N] for levels in out.tree], axis=1)
    window = np.arange(80)
    expected = np.ones((N, 3), np.float32)
    expected[window] = errors[window]
    expected[7, 2] = 0.0
    np.testing.assert_allclose(leaves, expected, rtol=1e-5, atol=1e-7)
    # The ancestors are the sums of their leaves (the tree stays consistent).
    for levels in out.tree:
        np.testing.assert_allclose(float(levels[0].sum()), float(levels[-1].sum()), rtol=1e-5)
    # Off by default.
    assert _agent("dmlac").rescore(state, replay, jnp.int32(3)) is replay
