"""The thesis' original code, made expressible: its prioritized replay (``replay="original"`` and the
switches it sets) and its seeding protocol (``seeding="thesis"``). Each switch is checked against an
independent computation: hand-built TD errors, a Python model of the original buffer's rotation,
multinomial draw statistics, identical warm-up trajectories."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax import Config, train
from dmlac_jax.agents import make_agent
from dmlac_jax.config import ORIGINAL_REPLAY
from dmlac_jax.replay import ReplayBuffer, Transition, example_transition
from dmlac_jax.training.setup import build_env, init_loop_state, make_components, seed_keys
from helpers import linear_system_replay, train_interrupted_after_first_checkpoint

S, A, N = 3, 1, 200
TINY = dict(policy_hidden=(16,), value_hidden=(16,), embed_dim=16, sa_hidden=(16,), batch_size=32,
            replay_capacity=256, updates_per_step=2, learning_starts=1)


def _agent(algo, **kw):
    return make_agent(Config(algo=algo, **{**TINY, **kw}), S, [-2.0], [2.0])


def _with_distinct_targets(state, names, seed=3):
    """``state`` whose target networks differ from the online ones (so a test can tell them apart)."""
    key = jax.random.PRNGKey(seed)
    out = {}
    for name in names:
        net = getattr(state, name)
        leaves, tree = jax.tree.flatten(net.params)
        keys = jax.random.split(key, len(leaves))
        noisy = [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
        out[name] = net.replace(target_params=jax.tree.unflatten(tree, noisy))
    return state.replace(**out)


# ------------------------------------------------------------------------------ configuration

def test_replay_original_sets_the_original_scheme_and_rejects_a_conflicting_field():
    c = Config(replay="original")
    for name, value in ORIGINAL_REPLAY.items():
        assert getattr(c, name) == value, name
    assert c.effective_replay == "prioritized"
    assert Config.from_dict(c.to_dict()) == c
    assert c.replace(tau=0.02).per_eps == 0.0
    assert Config(replay="original", per_alpha=1).per_alpha == 1  # the original's own value is fine
    with pytest.raises(ValueError, match=r"Config\.per_alpha=0\.5.*replay='original' sets it to 1\.0"):
        Config(replay="original", per_alpha=0.5)
    with pytest.raises(ValueError, match=r"Config\.rescore_per_step=50"):
        Config(replay="original", rescore_per_step=50)
    # The thesis presets keep their own scheme unless asked.
    assert Config.preset("pendulum").rewrite_sampled and Config.preset("pendulum").per_draw == "stratified"


@pytest.mark.parametrize("field, value", [("priority_td", "target"), ("per_draw", "sorted"),
                                          ("rescore_order", "newest"), ("seeding", "shared"),
                                          ("rewrite_sampled", 1), ("td_priority", "original")])
def test_bad_values_of_the_new_switches_name_the_field(field, value):
    with pytest.raises(ValueError, match=rf"Config\.{field}="):
        Config(**{field: value})


def test_original_priority_td_needs_an_agent_of_the_original_code():
    with pytest.raises(ValueError, match=r"Config\.priority_td='original'.*algo='sac'"):
        Config(algo="sac", priority_td="original")


# ------------------------------------------------------------------------------ draws

def test_iid_draws_are_proportional_with_multinomial_spread_and_stratified_ones_are_not():
    p = np.array([1.0, 2.0, 3.0, 4.0, 0.0, 6.0], np.float32)
    probs = p / p.sum()
    buf = ReplayBuffer(8, num_streams=1, alpha=1.0, eps=0.0)
    n = len(p)
    state = buf.add_batch(buf.init(example_transition(S, A)),
                          Transition(np.zeros((n, S), np.float32), np.zeros((n, A), np.float32),
                                     np.zeros(n, np.float32), np.zeros((n, S), np.float32), np.zeros(n, bool)),
                          priorities=p[:, None])
    batch, draws = 64, 400
    keys = jax.random.split(jax.random.PRNGKey(0), draws)

    def counts(stratified):
        idx = jax.vmap(lambda k: buf.sample_prioritized(state, k, batch, 0, 0.0, stratified=stratified).indices)(keys)
        return np.stack([np.bincount(np.asarray(row), minlength=n) for row in idx])  # [draws, n]

    iid, strat = counts(False), counts(True)
    assert iid[:, 4].sum() == 0 and strat[:, 4].sum() == 0  # a slot at priority 0 is never drawn
    # Frequencies: chi-square over the 5 drawn slots (4 dof; 99.9% quantile 18.5).
    total = draws * batch
    expected = total * probs
    chi2 = sum((iid[:, i].sum() - expected[i]) ** 2 / expected[i] for i in range(n) if probs[i] > 0)
    assert chi2 < 18.5, chi2
    # Spread per minibatch: binomial B p (1 - p) for i.i.d. draws; under 1 when stratified.
    binomial = batch * probs * (1 - probs)
    np.testing.assert_allclose(iid.var(axis=0)[probs > 0], binomial[probs > 0], rtol=0.25)
    assert np.all(strat.var(axis=0) < 0.3)


def test_a_stream_without_mass_is_drawn_uniformly_over_the_filled_slots():
    """eps = 0 and every priority 0 (the original scheme when every stored TD error is negative)."""
    buf = ReplayBuffer(64, num_streams=1, alpha=1.0, eps=0.0)
    n = 10
    state = buf.add_batch(buf.init(example_transition(S, A)),
                          Transition(np.zeros((n, S), np.float32), np.zeros((n, A), np.float32),
                                     np.zeros(n, np.float32), np.zeros((n, S), np.float32), np.zeros(n, bool)),
                          priorities=np.zeros((n, 1), np.float32))
    for stratified in (True, False):
        sample = jax.jit(lambda k: buf.sample_prioritized(state, k, 1000, 0, 0.4, stratified=stratified))(
            jax.random.PRNGKey(2))
        counts = np.bincount(np.asarray(sample.indices), minlength=64)
        assert counts[n:].sum() == 0 and np.all(counts[:n] > 60)
        np.testing.assert_array_equal(np.asarray(sample.weights), 1.0)


# ------------------------------------------------------------------------------ priority writes

@pytest.mark.parametrize("algo", ["dmlac", "ddpg"])
def test_without_rewriting_an_update_leaves_every_priority_as_it_was(algo):
    off = _agent(algo, replay="prioritized", rewrite_sampled=False)
    on = _agent(algo, replay="prioritized")
    state = off.init(jax.random.PRNGKey(0))
    replay = linear_system_replay(off)
    key = jax.random.PRNGKey(5)
    _, after_off, _ = jax.jit(off.update_once)(state, replay, key)
    _, after_on, _ = jax.jit(on.update_once)(state, replay, key)
    for before, kept, rewritten in zip(replay.tree, after_off.tree, after_on.tree):
        for b, k in zip(before, kept):
            np.testing.assert_array_equal(np.asarray(k), np.asarray(b))
        assert not np.array_equal(np.asarray(rewritten[-1]), np.asarray(before[-1]))
    np.testing.assert_array_equal(np.asarray(after_off.max_priority), np.asarray(replay.max_priority))


def _dmlac_original_td(agent, state, s):
    """``[B]`` by hand, as the original's create_model_based_td_error_network: target policy,
    online models, online V in both terms, one step."""
    nets, c = agent.networks, agent.config
    a = nets["policy"].apply(state.policy.target_params, s)
    r = nets["reward"].apply(state.reward.params, s, a).reshape(-1)
    s1 = nets["transition"].apply(state.transition.params, s, a)
    v = nets["value"].apply(state.value.params, s).reshape(-1)
    v1 = nets["value"].apply(state.value.params, s1).reshape(-1)
    return r + c.discount * v1 - v


def test_dmlac_original_priorities_clip_at_insertion_without_eps_and_rescore_by_magnitude():
    agent = _agent("dmlac", replay="original", n_step=3)  # the original's priority TD is one-step anyway
    state = _with_distinct_targets(agent.init(jax.random.PRNGKey(0)), ["value", "policy"])
    replay = linear_system_replay(agent)
    nets = agent.networks
    own = jax.jit(jax.vmap(lambda tr: agent.new_priorities(state, replay, tr)))(replay.data)
    own = np.asarray(own)[:N]
    deltas = np.asarray(jax.jit(lambda s: _dmlac_original_td(agent, state, s))(replay.data.obs[:N:10]))
    assert (deltas < 0).any() and (deltas > 0).any()
    np.testing.assert_allclose(own[::10, 2], np.maximum(deltas, 0.0), rtol=1e-5, atol=1e-6)
    assert np.sum(own[:, 2] == 0.0) > 0  # exactly 0: no eps
    # The model streams: the squared errors themselves (no eps).
    d = replay.data
    pred = jax.jit(nets["transition"].apply)(state.transition.params, d.obs[:N], d.action[:N])
    np.testing.assert_allclose(own[:, 0], np.sum((np.asarray(pred) - np.asarray(d.next_obs[:N])) ** 2, axis=1),
                               rtol=1e-5, atol=1e-7)
    # A re-score measures |delta|.
    errors = jax.jit(jax.vmap(lambda tr: agent.transition_errors(state, tr)))(jax.tree.map(lambda x: x[:N:10], d))
    np.testing.assert_allclose(np.asarray(agent.priority_errors(errors[:, 2], 2)), deltas, rtol=1e-5, atol=1e-6)
    # The update's own measure (priority_td="update") is another number: the target V bootstraps.
    update = _agent("dmlac", replay="prioritized", per_alpha=1.0, per_eps=0.0)
    theirs = jax.jit(update.transition_errors)(state, jax.tree.map(lambda x: x[0], d))
    assert not np.allclose(np.asarray(theirs)[2], deltas[0], atol=1e-3)


def test_ddpg_original_td_uses_the_target_q_in_both_terms():
    agent = _agent("ddpg", replay="original")
    state = _with_distinct_targets(agent.init(jax.random.PRNGKey(1)), ["q", "policy"])
    replay = linear_system_replay(agent)
    nets, c = agent.networks, agent.config
    d = jax.tree.map(lambda x: x[:N], replay.data)
    a1 = nets["policy"].apply(state.policy.target_params, d.next_obs)
    q1 = nets["q"].apply(state.q.target_params, d.next_obs, a1).reshape(-1)
    q = nets["q"].apply(state.q.target_params, d.obs, d.action).reshape(-1)
    deltas = np.asarray(d.reward + c.discount * q1 - q)
    own = np.asarray(jax.vmap(lambda tr: agent.new_priorities(state, replay, tr))(d))[:, 0]
    np.testing.assert_allclose(own, np.maximum(deltas, 0.0), rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------------------ re-scoring order

def test_least_recently_scored_follows_the_original_buffers_rotation():
    """A Python model of the original buffers (a list per stream: a new entry is appended, a
    re-score moves the first k to the end) against least_recently_scored, stream by stream; stream 1
    leaves some rows out (DMLAC's absorbing transitions in its value stream). Once the ring wraps,
    the model follows this library (an overwritten slot becomes the newest entry), not the
    original, which dropped the front of its list; the thesis' runs never filled their buffers."""
    cap, k = 40, 6
    buf = ReplayBuffer(cap, num_streams=2, alpha=1.0, eps=0.0, track_scoring=True)
    state = buf.init(example_transition(S, A))
    lists = [[], []]
    rng = np.random.default_rng(0)
    position = 0
    add = jax.jit(lambda st, rows, members: buf.add_batch(st, rows, priorities=jnp.ones((2, 2)), in_stream=members))
    pick = jax.jit(buf.least_recently_scored, static_argnums=(1, 2))
    rescore = jax.jit(buf.update_priorities, static_argnums=(1,))
    for step in range(60):
        members = np.array([[True, True], [True, bool(rng.random() < 0.5)]])
        rows = Transition(np.full((2, S), step, np.float32), np.zeros((2, A), np.float32), np.zeros(2, np.float32),
                          np.zeros((2, S), np.float32), np.zeros(2, bool))
        state = add(state, rows, members)
        for j in range(2):
            slot = (position + j) % cap
            for stream in range(2):
                if slot in lists[stream]:  # the ring overwrote it: it is the newest entry now
                    lists[stream].remove(slot)
                if members[j, stream]:
                    lists[stream].append(slot)
        position += 2
        for stream in range(2):
            idx, valid = pick(state, stream, k)
            idx, valid = np.asarray(idx), np.asarray(valid)
            expected = lists[stream][:k]
            assert list(idx[valid]) == expected, (step, stream)
            assert valid.sum() == min(k, len(lists[stream]))
            state = rescore(state, stream, jnp.asarray(idx), jnp.ones(k), jnp.asarray(valid))
            lists[stream] = lists[stream][len(expected):] + expected


@pytest.mark.parametrize("spread", [2**20, 2**30])
def test_least_recently_scored_is_exact_where_float32_cannot_tell_stamps_apart(spread):
    """A few old stamps, the rest crowded (consecutive stamps ``spread`` above them, which float32
    rounds onto shared values beyond 2^24), empty slots between them: the picks are numpy's k
    smallest, in order, also where the k-th shares its float32 value with stamps not picked."""
    cap, k, never = 5_000, 100, np.iinfo(np.int32).max
    buf = ReplayBuffer(cap, num_streams=1, alpha=1.0, eps=0.0, track_scoring=True)
    state = buf.init(example_transition(S, A))
    rng = np.random.default_rng(spread % 97)
    stamps = np.concatenate([np.arange(20), spread + np.arange(cap - 20)]).astype(np.int32)
    stamps = np.where(rng.random(cap) < 0.3, never, rng.permutation(stamps)).astype(np.int32)
    state = state.replace(scored_at=jnp.asarray(stamps)[None])
    idx, valid = jax.jit(buf.least_recently_scored, static_argnums=(1, 2))(state, 0, k)
    expected = np.argsort(stamps, kind="stable")[:k]
    np.testing.assert_array_equal(np.asarray(idx), expected)
    assert np.asarray(valid).all()
    coarse = (stamps - stamps.min()).astype(np.float32)
    kth_shares_its_float = np.sum((coarse == coarse[expected[-1]]) & (stamps != never)) > 1
    assert kth_shares_its_float == (spread > 2**24)
    with pytest.raises(ValueError, match="k=5001"):
        buf.least_recently_scored(state, 0, cap + 1)


def test_original_replay_trains_with_absorbing_transitions_and_rescores_every_stream():
    config = Config(env="pendulum-episodic", replay="original", total_steps=160, num_seeds=2, progress=False,
                    absorbing_transitions=3, **{**TINY, "learning_starts": 40, "replay_capacity": 1000})
    result = train(config)
    assert np.isfinite(result.rewards).all() and np.isfinite(result.metrics["value_loss"][:, 40:]).all()
    replay = result.state.replay
    never = np.iinfo(np.int32).max
    terminated = np.asarray(replay.data.terminated)
    for seed in range(2):
        stored = np.arange(int(replay.size[seed]))
        absorbing = stored[terminated[seed, stored] & (np.asarray(replay.data.reward)[seed, stored] == 0)
                           & np.all(np.asarray(replay.data.obs)[seed, stored] == np.asarray(replay.data.next_obs)[seed, stored], axis=1)]
        for stream in range(3):
            stamps = np.asarray(replay.scored_at)[seed, stream, stored]
            members = stored if stream < 2 else np.setdiff1d(stored, absorbing)
            # Absorbing rows are members of the model streams only; every member was re-scored
            # after learning started (100 per stream and step), well after it was stored.
            assert np.all(stamps[members] != never) and (stream < 2 or np.all(stamps[absorbing] == never))
            assert len(np.unique(stamps[members])) == len(members)
            assert int(np.min(stamps[members])) > int(replay.size[seed])


def test_absorbing_rows_stay_out_of_the_value_stream_and_a_massless_stream_draws_its_members_only():
    from dmlac_jax.training.step import store_transition

    config = Config(env="pendulum-episodic", replay="original", absorbing_transitions=3, **TINY)
    parts = make_components(config, S, np.array([-2.0]), np.array([2.0]))
    agent = parts.agent
    state = agent.init(jax.random.PRNGKey(0))
    replay = agent.replay_buffer.init(example_transition(S, A))
    never = np.iinfo(np.int32).max
    store = jax.jit(lambda r, tr, k: store_transition(parts, state, r, tr, k))
    for i, terminal in enumerate([False, True, False]):
        tr = Transition(jnp.full((S,), 0.1 * i), jnp.zeros((A,)), jnp.float32(-1.0), jnp.full((S,), 0.1 * i + 0.05),
                        jnp.bool_(terminal))
        replay = store(replay, tr, jax.random.PRNGKey(i))
    assert int(replay.size) == 6  # three transitions, three absorbing rows after the terminal one
    stamps = np.asarray(replay.scored_at)[:, :6]
    real, absorbing = [0, 1, 5], [2, 3, 4]
    assert np.all(stamps[:2] != never) and np.all(stamps[2, real] != never) and np.all(stamps[2, absorbing] == never)
    np.testing.assert_array_equal(np.argsort(stamps[0]), np.arange(6))  # stamped in the order stored
    for stream in (0, 1):  # the original stored absorbing rows at priority 1 in the model streams
        np.testing.assert_array_equal(np.asarray(replay.tree[stream][-1])[absorbing], 1.0)
    np.testing.assert_array_equal(np.asarray(replay.tree[2][-1])[absorbing], 0.0)
    # With every value-stream priority 0 the draw is uniform over the three real transitions.
    buf = agent.replay_buffer
    empty = buf.update_priorities(replay, 2, jnp.array(real), jnp.zeros(3))
    sample = jax.jit(lambda k: buf.sample_prioritized(empty, k, 300, 2, 0.0, stratified=False))(jax.random.PRNGKey(4))
    counts = np.bincount(np.asarray(sample.indices), minlength=6)
    assert counts[absorbing].sum() == 0 and np.all(counts[real] > 60)


# ------------------------------------------------------------------------------ seeding

def _initial_states(seeding):
    config = Config(env="pendulum", seeding=seeding, num_seeds=3, **TINY)
    env = build_env(config)
    parts = make_components(config, env.spec.obs_dim, env.spec.action_low, env.spec.action_high)
    return jax.vmap(lambda k: init_loop_state(parts, env, k))(seed_keys(config))


def test_thesis_seeding_shares_the_environment_and_exploration_keys_but_not_the_initialisation():
    shared, independent = _initial_states("thesis"), _initial_states("independent")
    for leaf in jax.tree.leaves((shared.env_state, shared.obs, shared.env_key, shared.learner.explore.key)):
        leaf = np.asarray(jax.random.key_data(leaf) if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key) else leaf)
        assert all(np.array_equal(leaf[0], leaf[i]) for i in (1, 2))
    assert not np.array_equal(np.asarray(independent.obs[0]), np.asarray(independent.obs[1]))
    for states in (shared, independent):
        w = np.asarray(max(jax.tree.leaves(states.learner.agent.policy.params), key=np.ndim))  # a kernel
        assert not np.array_equal(w[0], w[1]) and not np.array_equal(w[1], w[2])
        assert not np.array_equal(np.asarray(states.learner.key[0]), np.asarray(states.learner.key[1]))
    # The networks are initialised as an independent run initialises them.
    for a, b in zip(jax.tree.leaves(shared.learner.agent), jax.tree.leaves(independent.learner.agent)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Independent seeding keeps no extra keys (its state is what it always was).
    assert independent.env_key is None and independent.learner.explore.key is None


def test_thesis_seeding_starts_every_seeds_nth_episode_from_the_same_state_whenever_it_ends():
    """Two seeds whose first episodes end at different steps (their time-limit counters set apart)
    start their second episodes from the same state; a seed on its third episode does not."""
    from dmlac_jax.training.step import env_step

    config = Config(env="pendulum", seeding="thesis", time_limit="standard", num_seeds=3, **TINY)
    env = build_env(config)
    parts = make_components(config, env.spec.obs_dim, env.spec.action_low, env.spec.action_high)
    states = jax.vmap(lambda k: init_loop_state(parts, env, k))(seed_keys(config))
    limit = 200
    # Seed 0 ends its episode after 1 more step, seed 1 after 8 (7 steps later); seed 2 is on
    # its second episode already.
    states = states.replace(env_state=states.env_state._replace(t=jnp.array([limit - 1, limit - 8, limit - 1])))
    explore = states.learner.explore
    states = states.replace(learner=states.learner.replace(explore=explore.replace(episodes=jnp.array([0, 0, 1]))))
    step = jax.jit(lambda s, t: env_step(parts, env, s, t)[0])
    one = jax.tree.map(lambda x: x[0], states)
    after = []
    for i, steps in ((0, 1), (1, 8), (2, 1)):
        s = jax.tree.map(lambda x: x[i], states)
        for t in range(steps):
            s = step(s, jnp.int32(t))
        after.append(s)
    assert all(int(a.episode_length) == 0 for a in after)  # every one truncated and reset
    np.testing.assert_array_equal(np.asarray(after[0].obs), np.asarray(after[1].obs))
    assert not np.array_equal(np.asarray(after[0].obs), np.asarray(after[2].obs))
    assert not np.array_equal(np.asarray(after[0].obs), np.asarray(one.obs))


@pytest.mark.parametrize("env", ["pendulum", "Pendulum-v1"])
def test_thesis_seeding_gives_every_seed_one_warm_up_trajectory(env):
    """Both env paths: the seeds' warm-up steps (random actions, before learning starts) are
    identical, their learned behaviour afterwards is not; independent seeds differ from the start."""
    base = dict(env=env, num_seeds=2, total_steps=90, progress=False, **{**TINY, "learning_starts": 50})
    thesis = train(Config(seeding="thesis", **base))
    independent = train(Config(**base))
    np.testing.assert_array_equal(thesis.rewards[0, :50], thesis.rewards[1, :50])
    assert not np.array_equal(thesis.rewards[0, 60:], thesis.rewards[1, 60:])
    assert not np.array_equal(independent.rewards[0, :50], independent.rewards[1, :50])
    # Seed 0 of a thesis-seeded run is a one-seed thesis-seeded run.
    alone = train(Config(seeding="thesis", **{**base, "num_seeds": 1}))
    np.testing.assert_allclose(alone.rewards[0], thesis.rewards[0], rtol=1e-5, atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("env", ["pendulum-episodic", "Pendulum-v1"])
def test_original_replay_with_thesis_seeding_resumes_bit_exactly(env, tmp_path, monkeypatch):
    """The scoring stamps and the shared key chains are part of the checkpoint."""
    import chex

    config = Config(env=env, replay="original", seeding="thesis", num_seeds=2, total_steps=120, chunk_size=60,
                    progress=False, **{**TINY, "learning_starts": 30, "replay_capacity": 500})
    whole = train(config)
    train_interrupted_after_first_checkpoint(config, str(tmp_path), monkeypatch)
    resumed = train(config, checkpoint_dir=str(tmp_path))
    if env == "pendulum-episodic":
        np.testing.assert_array_equal(resumed.rewards, whole.rewards)
        chex.assert_trees_all_equal(resumed.state, whole.state)
    else:  # the Gymnasium env restarts an episode on resume, so its transitions differ after it;
        # the order of scoring and the exploration's key chain do not
        for get in (lambda s: s.replay.scored_at, lambda s: s.replay.next_stamp, lambda s: s.explore.key):
            np.testing.assert_array_equal(np.asarray(get(resumed.state)), np.asarray(get(whole.state)))
        assert not np.array_equal(resumed.rewards[:, 60:], whole.rewards[:, 60:])


def test_sweeping_a_field_the_original_replay_fixes_and_unsafe_rescoring_are_refused():
    from dmlac_jax.sweep import Sweep

    with pytest.raises(ValueError, match=r"Config\.per_eps is fixed by replay='original'"):
        Sweep.build(Config(replay="original", num_seeds=2), {"per_eps": [0.0, 1e-6]})
    with pytest.raises(ValueError, match=r"Config\.rescore_order='window'.*priority 0"):
        Config(replay="prioritized", per_eps=0.0, td_priority="clipped_at_insertion", rescore_per_step=10)
    with pytest.raises(ValueError, match=r"Config\.rescore_order='oldest'.*overflow"):
        Config(replay="prioritized", rescore_per_step=100, rescore_order="oldest", total_steps=1_000_000)
    with pytest.raises(ValueError, match=r"Config\.replay='original'.*algo='sac'"):
        Config(algo="sac", replay="original")
