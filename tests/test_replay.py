"""Tests for dmlac_jax.replay: ring buffer, uniform and prioritized (sum-tree) sampling, streams.

Expected values are computed independently in numpy (a small reference ring buffer with per-stream
priority arrays) or by hand. Buffers are tiny and the jitted helpers are module-level so that each
(buffer, shape) pair compiles once for the whole file.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax.replay import ReplayBuffer, ReplayState, Sample, Transition, example_transition

OBS, ACT = 3, 2
EPS = 1e-3
BUF = ReplayBuffer(capacity=10, num_streams=3, alpha=0.6, eps=EPS, fanout=4)  # 2 levels (4, 12): padded
BUF_A1 = dataclasses.replace(BUF, alpha=1.0)
UNI = ReplayBuffer(capacity=10)  # num_streams=0: plain uniform replay
EX = example_transition(OBS, ACT)

N_DRAWS, BATCH = 200, 256  # statistical tests: 51,200 samples each

# Chi-square critical values at p = 1e-6 (scipy.stats.chi2.ppf(1 - 1e-6, df)), hardcoded.
CHI2_CRIT = {6: 38.258, 7: 40.522, 9: 44.811}


# ------------------------------------------------------------------------------ helpers


def make_tr(i) -> Transition:
    """A transition whose every field encodes the id ``i`` (so a slot's content identifies it)."""
    i = float(i)
    return Transition(  # numpy leaves: building test data runs no (compiling) JAX ops
        obs=np.array([i, i + 0.1, i + 0.2], np.float32),
        action=np.array([-i, 2.0 * i], np.float32),
        reward=np.array(10.0 * i, np.float32),
        next_obs=np.array([i + 1.0, i + 1.1, i + 1.2], np.float32),
        terminated=np.array(int(i) % 3 == 0),
    )


def make_batch(ids) -> Transition:
    trs = [make_tr(i) for i in ids]
    return jax.tree.map(lambda *xs: np.stack(xs), *trs)


def stored_ids(state: ReplayState) -> np.ndarray:
    """The ids held by the filled slots ``0 .. size-1`` (recovered from ``obs[:, 0]``), after
    checking that every field of those slots matches ``make_tr(id)`` and empty slots are zero."""
    size = int(state.size)
    ids = np.asarray(state.data.obs)[:size, 0]
    expected = make_batch(ids)
    for name in Transition._fields:
        stored = np.asarray(getattr(state.data, name))
        np.testing.assert_array_equal(stored[:size], np.asarray(getattr(expected, name)), err_msg=name)
        assert not np.any(stored[size:]), name
    return ids


def assert_batch_is(batch: Transition, ids) -> None:
    """``batch`` holds exactly the transitions ``ids`` (field by field)."""
    expected = make_batch(np.asarray(ids))
    for name in Transition._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(batch, name)), np.asarray(getattr(expected, name)), err_msg=name
        )


def assert_tree_consistent(buf: ReplayBuffer, state: ReplayState) -> None:
    """Every internal node equals the (f32) sum of its children; padding leaves are zero."""
    assert len(state.tree) == buf.num_streams
    for levels in state.tree:
        levels = [np.asarray(level) for level in levels]
        assert [level.shape for level in levels] == [(n,) for n in buf.level_sizes]
        assert all(level.dtype == np.float32 for level in levels)
        for parent, child in zip(levels[:-1], levels[1:]):
            sums = child.reshape(-1, buf.fanout).sum(axis=1)
            np.testing.assert_allclose(parent[:len(sums)], sums, rtol=1e-6, atol=0)
            np.testing.assert_array_equal(parent[len(sums):], 0.0)
        np.testing.assert_array_equal(levels[-1][buf.capacity:], 0.0)
        np.testing.assert_allclose(levels[0].sum(), levels[-1].astype(np.float64).sum(), rtol=1e-5, atol=1e-7)


def leaves(buf: ReplayBuffer, state: ReplayState) -> np.ndarray:
    """``[num_streams, capacity]`` leaf masses ``p^alpha``."""
    return np.stack([np.asarray(levels[-1])[:buf.capacity] for levels in state.tree])


class RefBuffer:
    """Independent numpy model: ring of ids, per-stream raw priorities, running max."""

    def __init__(self, buf: ReplayBuffer):
        self.cap, self.S, self.alpha, self.eps = buf.capacity, buf.num_streams, buf.alpha, buf.eps
        self.ids = np.zeros(self.cap)
        self.prio = np.zeros((self.S, self.cap))
        self.maxp = np.ones(self.S)
        self.pos = 0
        self.size = 0

    def add(self, i, prio=None):
        p = self.maxp.copy() if prio is None else np.asarray(prio, np.float64)
        self.ids[self.pos] = i
        self.prio[:, self.pos] = p
        self.maxp = np.maximum(self.maxp, p)
        self.pos = (self.pos + 1) % self.cap
        self.size = min(self.size + 1, self.cap)

    def add_batch(self, ids, valid, prio=None):
        start_max = self.maxp.copy()  # a batch without priorities gets the max before the batch
        for r, i in enumerate(ids):
            if valid[r]:
                self.add(i, start_max if prio is None else prio[r])

    def update(self, stream, idx, err):
        p = np.abs(np.asarray(err, np.float64)) + self.eps
        self.prio[stream, idx] = p
        self.maxp[stream] = max(self.maxp[stream], p.max())

    def masses(self):
        return self.prio ** self.alpha

    def probs(self, stream):
        m = self.masses()[stream]
        return m / m.sum()


def filled_state(buf: ReplayBuffer, n: int, start_id: int = 0) -> ReplayState:
    """``n`` transitions ``start_id ..`` in slots ``0 .. n-1`` (one padded, masked batch of 10 so
    that every fill level shares one compiled function)."""
    state = buf.init(EX)
    ids = np.arange(start_id, start_id + 10)
    return _add_batch(buf, state, make_batch(ids), np.arange(10) < n, None)


def upd(buf: ReplayBuffer, state: ReplayState, stream: int, idx, err) -> ReplayState:
    """``update_priorities`` padded to 8 entries by repeating the first (index, error) pair,
    which sets the same value again (one compiled shape for all tests)."""
    idx, err = np.asarray(idx, np.int32), np.asarray(err, np.float32)
    pad = 8 - idx.size
    idx = np.concatenate([idx, np.full(pad, idx[0], np.int32)])
    err = np.concatenate([err, np.full(pad, err[0], np.float32)])
    return _update(buf, state, stream, np.asarray(idx), np.asarray(err))


# ------------------------------------------------------------------------------ jitted helpers
# Module-level so every test reuses the same compiled executables.


@functools.partial(jax.jit, static_argnums=0)
def _add(buf, state, tr, prio):
    return buf.add(state, tr, prio)


@functools.partial(jax.jit, static_argnums=0)
def _add_batch(buf, state, batch, valid, prio):
    return buf.add_batch(state, batch, valid=valid, priorities=prio)


@functools.partial(jax.jit, static_argnums=(0, 2))
def _update(buf, state, stream, idx, err):
    return buf.update_priorities(state, stream, idx, err)


@functools.partial(jax.jit, static_argnums=(0, 3))
def _sample_u(buf, state, key, batch_size):
    return buf.sample_uniform(state, key, batch_size)


@functools.partial(jax.jit, static_argnums=(0, 3, 4))
def _sample_p(buf, state, key, batch_size, stream, beta):
    return buf.sample_prioritized(state, key, batch_size, stream, beta)


@functools.partial(jax.jit, static_argnums=0)
def _many_indices_u(buf, state, seed):
    keys = jax.random.split(jax.random.PRNGKey(seed), N_DRAWS)
    return jax.vmap(lambda k: buf.sample_uniform(state, k, BATCH).indices)(keys).reshape(-1)


@functools.partial(jax.jit, static_argnums=(0, 2))
def _many_indices_p(buf, state, stream, seed):
    keys = jax.random.split(jax.random.PRNGKey(seed), N_DRAWS)
    return jax.vmap(
        lambda k: buf.sample_prioritized(state, k, BATCH, stream, 0.4).indices
    )(keys).reshape(-1)


def frequencies(indices, n) -> np.ndarray:
    indices = np.asarray(indices)
    return np.bincount(indices, minlength=n) / indices.size


def chi2_stat(counts, probs) -> float:
    counts = np.asarray(counts, np.float64)
    expected = counts.sum() * np.asarray(probs, np.float64)
    mask = expected > 0
    assert np.all(counts[~mask] == 0)
    return float(np.sum((counts[mask] - expected[mask]) ** 2 / expected[mask]))


# ------------------------------------------------------------------------------ construction


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(capacity=0),
        dict(capacity=-3),
        dict(capacity=8, num_streams=-1),
        dict(capacity=8, num_streams=1, alpha=-0.1),
        dict(capacity=8, num_streams=1, alpha=float("nan")),
        dict(capacity=8, num_streams=1, eps=-1e-6),
    ],
)
def test_bad_constructor_args_raise(kwargs):
    with pytest.raises(ValueError):
        ReplayBuffer(**kwargs)


@pytest.mark.parametrize("capacity,fanout,level_sizes",
                         [(1, 4, (4,)), (4, 4, (4,)), (5, 4, (4, 8)), (16, 4, (4, 16)), (17, 4, (4, 8, 20)),
                          (65, 4, (4, 8, 20, 68)), (100_000, 16, (16, 32, 400, 6_256, 100_000)),
                          (100_000, 64, (64, 1_600, 100_032))])
def test_tree_level_sizes(capacity, fanout, level_sizes):
    """Each level is capacity-sized (rounded up to a multiple of the fanout), by hand; the depth
    is the smallest ``D`` with ``fanout^D >= capacity``."""
    buf = ReplayBuffer(capacity=capacity, num_streams=1, fanout=fanout)
    assert buf.level_sizes == level_sizes
    assert buf.tree_capacity == level_sizes[-1]
    depth = next(d for d in range(1, 20) if fanout ** d >= capacity)
    assert buf.depth == depth
    state = buf.init(example_transition(OBS, ACT))
    assert [x.shape for x in state.tree[0]] == [(n,) for n in level_sizes]


def test_buffer_is_hashable_static_description():
    assert hash(BUF) == hash(ReplayBuffer(capacity=10, num_streams=3, alpha=0.6, eps=EPS, fanout=4))
    assert BUF != BUF_A1


def test_init_empty_state():
    for state in (BUF.init(EX), jax.jit(BUF.init)(EX)):
        assert int(state.position) == 0 and int(state.size) == 0
        assert state.position.dtype == np.int32 and state.size.dtype == np.int32
        assert state.data.obs.shape == (10, OBS) and state.data.obs.dtype == np.float32
        assert state.data.action.shape == (10, ACT) and state.data.action.dtype == np.float32
        assert state.data.reward.shape == (10,) and state.data.reward.dtype == np.float32
        assert state.data.next_obs.shape == (10, OBS)
        assert state.data.terminated.shape == (10,) and state.data.terminated.dtype == np.bool_
        for leaf in jax.tree.leaves(state.data):
            assert not np.any(np.asarray(leaf))
        assert len(state.tree) == 3
        for levels in state.tree:
            assert [np.asarray(level).tolist() for level in levels] == [[0.0] * 4, [0.0] * 12]
        np.testing.assert_array_equal(np.asarray(state.max_priority), np.ones(3, np.float32))
    uni = UNI.init(EX)
    assert uni.tree == () and uni.max_priority.shape == (0,)


# ------------------------------------------------------------------------------ ring buffer


def test_add_single_fills_then_wraps_overwriting_oldest():
    state = BUF.init(EX)
    for i in range(13):
        state = _add(BUF, state, make_tr(i), None)
        assert int(state.position) == (i + 1) % 10
        assert int(state.size) == min(i + 1, 10)
        if i == 4:  # partially filled: slots 0..4 hold 0..4, the rest still zero
            np.testing.assert_array_equal(stored_ids(state)[:5], np.arange(5))
            np.testing.assert_array_equal(np.asarray(state.data.obs[5:]), 0.0)
    # 10, 11, 12 replaced the oldest three (0, 1, 2), in order.
    np.testing.assert_array_equal(stored_ids(state), [10, 11, 12, 3, 4, 5, 6, 7, 8, 9])
    assert_tree_consistent(BUF, state)


def test_add_eager_matches_jit():
    eager = BUF.add(BUF.init(EX), make_tr(7))
    jitted = _add(BUF, BUF.init(EX), make_tr(7), None)
    jax.tree.map(np.testing.assert_array_equal, eager, jitted)
    assert int(eager.size) == 1 and int(eager.position) == 1


def test_add_batch_and_wraparound():
    state = BUF.init(EX)
    state = _add_batch(BUF, state, make_batch(range(7)), np.ones(7, bool), None)
    assert (int(state.position), int(state.size)) == (7, 7)
    np.testing.assert_array_equal(stored_ids(state)[:7], np.arange(7))
    # Next 7 go to slots 7, 8, 9, 0, 1, 2, 3.
    state = _add_batch(BUF, state, make_batch(range(7, 14)), np.ones(7, bool), None)
    assert (int(state.position), int(state.size)) == (4, 10)
    np.testing.assert_array_equal(stored_ids(state), [10, 11, 12, 13, 4, 5, 6, 7, 8, 9])
    # A full-capacity batch replaces everything, starting at the current position.
    state = BUF.add_batch(state, make_batch(range(100, 110)))  # valid=None (eager path)
    assert (int(state.position), int(state.size)) == (4, 10)
    np.testing.assert_array_equal(stored_ids(state), [106, 107, 108, 109, 100, 101, 102, 103, 104, 105])
    assert_tree_consistent(BUF, state)


def test_add_batch_valid_mask_writes_only_valid_rows_in_order():
    state = filled_state(BUF, 8)  # ids 0..7 in slots 0..7, position 8
    before = leaves(BUF, state)
    valid = np.array([True, False, True, False, False, True, True])
    prio = np.tile(np.array([[2.0], [50.0], [3.0], [60.0], [70.0], [4.0], [5.0]]), (1, 3))
    prio = prio * np.array([1.0, 0.5, 0.0])  # stream 2 gets zeros
    state = _add_batch(BUF, state, make_batch(range(100, 107)), valid, prio)
    # Valid rows 100, 102, 105, 106 go to slots 8, 9, 0, 1; position advances by 4.
    assert (int(state.position), int(state.size)) == (2, 10)
    np.testing.assert_array_equal(stored_ids(state), [105, 106, 2, 3, 4, 5, 6, 7, 100, 102])
    lv = leaves(BUF, state)
    for slot, p in [(8, 2.0), (9, 3.0), (0, 4.0), (1, 5.0)]:
        np.testing.assert_allclose(lv[:, slot], [p ** 0.6, (0.5 * p) ** 0.6, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(lv[:, 2:8], before[:, 2:8])  # untouched slots keep theirs
    # The invalid rows' large priorities did not leak into the running maximum.
    np.testing.assert_allclose(np.asarray(state.max_priority), [5.0, 2.5, 1.0], rtol=1e-6)
    assert_tree_consistent(BUF, state)


def test_add_batch_all_invalid_is_a_no_op():
    state = filled_state(BUF, 3)
    new = _add_batch(BUF, state, make_batch(range(50, 57)), np.zeros(7, bool), None)
    jax.tree.map(np.testing.assert_array_equal, state, new)


def test_add_batch_valid_mask_wraps_partially_filled_buffer():
    state = filled_state(BUF, 7)  # position 7
    valid = np.array([True, True, True, True, False, True, True])
    state = _add_batch(BUF, state, make_batch(range(20, 27)), valid, None)
    # 6 valid rows: 20, 21, 22 -> slots 7, 8, 9; 23, 25, 26 -> slots 0, 1, 2.
    assert (int(state.position), int(state.size)) == (3, 10)
    np.testing.assert_array_equal(stored_ids(state), [23, 25, 26, 3, 4, 5, 6, 20, 21, 22])


def test_add_more_than_capacity_raises():
    state = BUF.init(EX)
    batch = make_batch(range(11))
    with pytest.raises(ValueError, match="capacity"):
        BUF.add_batch(state, batch)
    with pytest.raises(ValueError, match="capacity"):
        jax.jit(BUF.add_batch)(state, batch)


def test_add_shape_or_dtype_mismatch_is_an_error():
    state = BUF.init(EX)
    good = make_tr(1)
    bad_obs_shape = good._replace(obs=np.zeros((OBS + 1,), np.float32))
    bad_action_dtype = good._replace(action=np.zeros((ACT,), np.int32))
    bad_terminated_dtype = good._replace(terminated=np.zeros((), np.float32))
    bad_reward_shape = good._replace(reward=np.zeros((1,), np.float32))
    for bad in (bad_obs_shape, bad_action_dtype, bad_terminated_dtype, bad_reward_shape):
        with pytest.raises((AssertionError, ValueError, TypeError)):
            BUF.add(state, bad)
    batch = make_batch(range(4))
    with pytest.raises((AssertionError, ValueError, TypeError)):
        BUF.add_batch(state, batch, valid=np.ones((3,), bool))
    with pytest.raises((AssertionError, ValueError, TypeError)):
        BUF.add_batch(state, batch, priorities=np.ones((4, 2)))
    with pytest.raises((AssertionError, ValueError, TypeError)):
        BUF.update_priorities(filled_state(BUF, 4), 0, np.arange(3), np.ones(4))


def test_matches_numpy_reference_over_random_operations():
    """A random sequence of adds / masked batch adds / priority updates, checked after every op."""
    rng = np.random.default_rng(0)
    state, ref = BUF.init(EX), RefBuffer(BUF)
    next_id = 0
    for step in range(40):
        op = rng.choice(["add", "add_p", "batch", "batch_p", "update"])
        if op == "update" and ref.size < 4:
            op = "add"
        if op in ("add", "add_p"):
            prio = None
            if op == "add_p":
                prio = rng.uniform(0.0, 3.0, size=3).astype(np.float32)
                prio[rng.random(3) < 0.3] = 0.0
            state = _add(BUF, state, make_tr(next_id), None if prio is None else np.asarray(prio))
            ref.add(next_id, prio)
            next_id += 1
        elif op in ("batch", "batch_p"):
            ids = np.arange(next_id, next_id + 4)
            valid = rng.random(4) < 0.6
            prio = None
            if op == "batch_p":
                prio = rng.uniform(0.0, 3.0, size=(4, 3)).astype(np.float32)
            state = _add_batch(BUF, state, make_batch(ids), np.asarray(valid),
                               None if prio is None else np.asarray(prio))
            ref.add_batch(ids, valid, prio)
            next_id += 4
        else:
            stream = int(rng.integers(3))
            idx = rng.choice(ref.size, size=4, replace=False)
            err = rng.normal(0.0, 2.0, size=4).astype(np.float32)
            state = upd(BUF, state, stream, idx, err)
            ref.update(stream, idx, err)
        assert int(state.position) == ref.pos, step
        assert int(state.size) == ref.size, step
        np.testing.assert_array_equal(stored_ids(state)[: ref.size], ref.ids[: ref.size])
        np.testing.assert_allclose(np.asarray(state.max_priority), ref.maxp, rtol=1e-6)
        np.testing.assert_allclose(leaves(BUF, state), ref.masses(), rtol=1e-5, atol=1e-7)
        assert_tree_consistent(BUF, state)
        for s in range(3):
            if ref.masses()[s].sum() > 0:
                np.testing.assert_allclose(np.asarray(BUF.probabilities(state, s)), ref.probs(s),
                                           rtol=1e-5, atol=1e-7)
    assert next_id > 10  # the sequence did wrap around


def test_update_with_duplicate_indices_keeps_tree_consistent():
    state = filled_state(BUF, 8)
    idx = np.array([2, 2, 5, 2], np.int32)
    err = np.array([0.5, -3.0, 1.0, 0.7], np.float32)
    state = upd(BUF, state, 0, idx, err)
    assert_tree_consistent(BUF, state)
    lv = leaves(BUF, state)[0]
    candidates = (np.abs([0.5, -3.0, 0.7]) + EPS) ** 0.6
    assert np.any(np.isclose(lv[2], candidates, rtol=1e-6))
    np.testing.assert_allclose(lv[5], (1.0 + EPS) ** 0.6, rtol=1e-6)
    np.testing.assert_array_equal(lv[[0, 1, 3, 4, 6, 7]], 1.0)  # initial max priority 1
    np.testing.assert_array_equal(lv[8:], 0.0)
    np.testing.assert_allclose(float(np.asarray(state.max_priority)[0]), 3.0 + EPS, rtol=1e-6)
    # Duplicates carrying the same error (the usual case: one transition sampled twice) are exact.
    state = upd(BUF, state, 0, np.array([6, 6, 6, 1], np.int32), np.array([0.2, 0.2, 0.2, 0.3]))
    lv = leaves(BUF, state)[0]
    np.testing.assert_allclose(lv[[6, 1]], (np.array([0.2, 0.3]) + EPS) ** 0.6, rtol=1e-6)
    assert_tree_consistent(BUF, state)


def test_capacity_one_buffer():
    buf = ReplayBuffer(capacity=1, num_streams=1)
    state = _add(buf, buf.init(EX), make_tr(3), None)
    state = _add(buf, state, make_tr(4), None)
    assert (int(state.position), int(state.size)) == (0, 1)
    assert float(np.asarray(state.data.obs)[0, 0]) == 4.0
    s = _sample_p(buf, state, jax.random.PRNGKey(0), 64, 0, np.float32(1.0))
    np.testing.assert_array_equal(np.asarray(s.indices), 0)
    np.testing.assert_array_equal(np.asarray(s.weights), 1.0)
    assert_batch_is(s.batch, [4] * 64)
    assert_tree_consistent(buf, state)


# ------------------------------------------------------------------------------ uniform sampling


def test_uniform_sampling_returns_filled_slots_with_their_data():
    state = filled_state(BUF, 7, start_id=30)
    s = _sample_u(BUF, state, jax.random.PRNGKey(1), 64)
    assert isinstance(s, Sample)
    idx = np.asarray(s.indices)
    assert idx.shape == (64,) and idx.dtype == np.int32
    assert idx.min() >= 0 and idx.max() < 7
    assert_batch_is(s.batch, 30 + idx)
    np.testing.assert_array_equal(np.asarray(s.weights), np.ones(64, np.float32))
    # Eager call agrees with jit.
    e = BUF.sample_uniform(state, jax.random.PRNGKey(1), 64)
    np.testing.assert_array_equal(np.asarray(e.indices), idx)


def test_uniform_sampling_of_several_minibatches_at_once():
    state = filled_state(BUF, 7)
    s = BUF.sample_uniform(state, jax.random.PRNGKey(3), (3, 5))  # 3 minibatches of 5 (ensemble members)
    idx = np.asarray(s.indices)
    assert idx.shape == (3, 5) and idx.max() < 7 and s.batch.obs.shape[:2] == (3, 5)
    np.testing.assert_array_equal(np.asarray(s.batch.reward), np.asarray(state.data.reward)[idx])
    np.testing.assert_array_equal(np.asarray(s.weights), np.ones((3, 5), np.float32))
    assert len({tuple(row) for row in idx}) == 3  # each member its own draws


def test_uniform_sampling_frequencies_are_uniform_over_filled_slots():
    state = filled_state(BUF, 7)
    idx = np.asarray(_many_indices_u(BUF, state, 0))
    assert idx.max() < 7
    counts = np.bincount(idx, minlength=10)
    assert np.all(counts[7:] == 0)
    assert chi2_stat(counts[:7], np.full(7, 1 / 7)) < CHI2_CRIT[6]
    # The test discriminates: the same counts against a mildly skewed law are rejected.
    skew = np.array([2, 1, 1, 1, 1, 1, 1], float)
    assert chi2_stat(counts[:7], skew / skew.sum()) > CHI2_CRIT[6]


def test_uniform_sampling_full_wrapped_buffer_covers_all_slots():
    state = filled_state(BUF, 10)
    state = _add_batch(BUF, state, make_batch(range(10, 17)), np.ones(7, bool), None)
    idx = np.asarray(_many_indices_u(BUF, state, 1))
    counts = np.bincount(idx, minlength=10)
    assert counts.size == 10
    assert chi2_stat(counts, np.full(10, 0.1)) < CHI2_CRIT[9]
    s = _sample_u(BUF, state, jax.random.PRNGKey(5), 64)
    assert_batch_is(s.batch, stored_ids(state)[np.asarray(s.indices)])


def test_uniform_buffer_without_streams():
    state = UNI.add_batch(UNI.init(EX), make_batch(range(4)))
    state = UNI.add(state, make_tr(4))
    assert (int(state.position), int(state.size)) == (5, 5)
    s = _sample_u(UNI, state, jax.random.PRNGKey(0), 64)
    assert np.asarray(s.indices).max() < 5
    assert_batch_is(s.batch, np.asarray(s.indices))
    np.testing.assert_array_equal(np.asarray(s.weights), 1.0)


# ------------------------------------------------------------------------------ prioritized sampling

ERRORS = np.array([0.1, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 0.05], np.float32)  # slots 0..7; 8, 9 empty


def prioritized_state(buf: ReplayBuffer) -> ReplayState:
    state = filled_state(buf, 8)
    return _update(buf, state, 0, np.arange(8, dtype=np.int32), np.asarray(ERRORS))


def exact_probs(errors, alpha, eps=EPS, cap=10):
    m = (np.abs(np.asarray(errors, np.float64)) + eps) ** alpha
    out = np.zeros(cap)
    out[: m.size] = m / m.sum()
    return out


@pytest.mark.parametrize("buf", [BUF, BUF_A1], ids=["alpha0.6", "alpha1.0"])
def test_probabilities_equal_p_alpha_over_sum(buf):
    state = prioritized_state(buf)
    np.testing.assert_allclose(np.asarray(buf.probabilities(state, 0)), exact_probs(ERRORS, buf.alpha),
                               rtol=1e-5, atol=1e-8)
    # Streams 1 and 2 were never updated: the 8 filled slots carry the initial max priority 1.
    for s in (1, 2):
        np.testing.assert_allclose(np.asarray(buf.probabilities(state, s)),
                                   np.r_[np.full(8, 1 / 8), 0.0, 0.0], rtol=1e-6)


@pytest.mark.parametrize("buf,other_alpha", [(BUF, 1.0), (BUF_A1, 0.6)], ids=["alpha0.6", "alpha1.0"])
def test_prioritized_frequencies_follow_p_to_the_alpha(buf, other_alpha):
    state = prioritized_state(buf)
    idx = np.asarray(_many_indices_p(buf, state, 0, 0))
    assert idx.min() >= 0 and idx.max() < 8  # empty slots 8, 9 never drawn
    freq = frequencies(idx, 10)
    target = exact_probs(ERRORS, buf.alpha)
    wrong = exact_probs(ERRORS, other_alpha)
    np.testing.assert_allclose(freq, target, atol=0.01)
    assert np.max(np.abs(freq - wrong)) > 0.05  # a wrong alpha would fail the check above
    counts = np.bincount(idx, minlength=10)
    assert chi2_stat(counts, target) < CHI2_CRIT[7]
    assert chi2_stat(counts, wrong) > 100 * CHI2_CRIT[7]
    # The drawn batch holds the data of the drawn slots.
    s = _sample_p(buf, state, jax.random.PRNGKey(3), 64, 0, 0.4)
    assert_batch_is(s.batch, np.asarray(s.indices))


def test_deep_ragged_tree_descent_matches_numpy_searchsorted():
    """A 4-level tree whose levels are not powers of the fanout (capacity 65, fanout 4: levels of
    4, 8, 20 and 68 nodes). Each stratified draw must land where a float64 inverse CDF puts it:
    slot ``searchsorted(cumsum(p^alpha), u, 'right')`` for the draw's point ``u`` (the
    ``(i + U_i) / B * total`` of the docstring, reproduced from the same key)."""
    buf = ReplayBuffer(capacity=65, num_streams=1, alpha=1.0, eps=0.0, fanout=4)
    assert buf.level_sizes == (4, 8, 20, 68)
    rng = np.random.default_rng(5)
    ex = example_transition(1, 1)
    state = buf.add_batch(buf.init(ex), jax.tree.map(lambda x: jnp.zeros((65,) + x.shape, x.dtype), ex))
    prio = rng.uniform(0.0, 2.0, 65).astype(np.float32)
    prio[rng.random(65) < 0.2] = 0.0  # slots out of the stream are never drawn
    state = buf.update_priorities(state, 0, jnp.arange(65), jnp.asarray(prio))
    assert_tree_consistent(buf, state)
    cdf = np.cumsum(prio.astype(np.float64))
    key, batch = jax.random.PRNGKey(11), 512
    sample = jax.jit(lambda st, k: buf.sample_prioritized(st, k, batch, 0, 0.0))(state, key)
    u = (np.arange(batch) + np.asarray(jax.random.uniform(key, (batch,)), np.float64)) / batch * cdf[-1]
    expected = np.searchsorted(cdf, u, side="right")
    clear = np.min(np.abs(u[:, None] - cdf[None, :]), axis=1) > 1e-4 * cdf[-1]  # away from f32 ties
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(np.asarray(sample.indices)[clear], expected[clear])
    assert np.all(prio[np.asarray(sample.indices)] > 0)


@pytest.mark.parametrize("beta", [0.0, 0.4, 1.0])
def test_importance_weights(beta):
    state = filled_state(BUF, 7)  # N = size = 7 (not the capacity)
    err = np.array([0.3, 2.0, 0.05, 1.0, 4.0, 0.7, 1.5], np.float32)
    state = upd(BUF, state, 0, np.arange(7, dtype=np.int32), np.asarray(err))
    probs = exact_probs(err, 0.6)
    for seed in range(3):
        s = _sample_p(BUF, state, jax.random.PRNGKey(seed), 64, 0, np.float32(beta))
        idx = np.asarray(s.indices)
        w = (7 * probs[idx]) ** (-beta)
        w = w / w.max()
        np.testing.assert_allclose(np.asarray(s.weights), w, rtol=2e-5)
        assert float(np.max(s.weights)) == pytest.approx(1.0)
        if beta == 0.0:
            np.testing.assert_array_equal(np.asarray(s.weights), 1.0)
        else:
            assert len(np.unique(np.asarray(s.weights))) > 1
    # beta as a Python float (eager path) gives the same weights.
    e = BUF.sample_prioritized(state, jax.random.PRNGKey(0), 64, 0, beta)
    j = _sample_p(BUF, state, jax.random.PRNGKey(0), 64, 0, np.float32(beta))
    np.testing.assert_array_equal(np.asarray(e.indices), np.asarray(j.indices))
    np.testing.assert_allclose(np.asarray(e.weights), np.asarray(j.weights), rtol=1e-6)


def test_new_transitions_get_current_max_priority():
    state = filled_state(BUF, 3)
    np.testing.assert_array_equal(leaves(BUF, state)[:, :3], 1.0)  # initial max priority is 1
    state = upd(BUF, state, 0, np.array([0, 1], np.int32), np.array([-2.0, 0.3]))
    np.testing.assert_allclose(np.asarray(state.max_priority), [2.0 + EPS, 1.0, 1.0], rtol=1e-6)
    state = _add(BUF, state, make_tr(3), None)
    np.testing.assert_allclose(leaves(BUF, state)[:, 3], [(2.0 + EPS) ** 0.6, 1.0, 1.0], rtol=1e-6)
    # Lowering priorities does not lower the running maximum.
    state = upd(BUF, state, 0, np.array([0, 3], np.int32), np.array([0.1, 0.1]))
    np.testing.assert_allclose(float(np.asarray(state.max_priority)[0]), 2.0 + EPS, rtol=1e-6)
    state = _add(BUF, state, make_tr(4), None)
    np.testing.assert_allclose(leaves(BUF, state)[0, 4], (2.0 + EPS) ** 0.6, rtol=1e-6)
    # A larger error in stream 1 raises only stream 1's maximum; the next add uses both.
    state = upd(BUF, state, 1, np.array([2, 2], np.int32), np.array([5.0, 5.0]))
    np.testing.assert_allclose(np.asarray(state.max_priority), [2.0 + EPS, 5.0 + EPS, 1.0], rtol=1e-6)
    state = _add_batch(BUF, state, make_batch(range(5, 12)),
                       np.array([True, True, False, False, False, False, False]), None)
    np.testing.assert_allclose(leaves(BUF, state)[:, 5:7].T,
                               [[(2.0 + EPS) ** 0.6, (5.0 + EPS) ** 0.6, 1.0]] * 2, rtol=1e-6)
    assert_tree_consistent(BUF, state)


def test_explicit_add_priorities_raise_max_priority():
    state = _add(BUF, BUF.init(EX), make_tr(0), np.array([4.0, 0.5, 0.0]))
    np.testing.assert_allclose(np.asarray(state.max_priority), [4.0, 1.0, 1.0])
    np.testing.assert_allclose(leaves(BUF, state)[:, 0], [4.0 ** 0.6, 0.5 ** 0.6, 0.0], rtol=1e-6)


def test_zero_priority_keeps_transition_out_of_a_stream_only():
    """Absorbing-transition case: priorities [max, max, 0] exclude it from stream 2 alone."""
    state = filled_state(BUF, 6)
    state = upd(BUF, state, 0, np.arange(6, dtype=np.int32), np.asarray(ERRORS[:6]))
    m = np.asarray(state.max_priority)
    state = _add(BUF, state, make_tr(6), np.array([m[0], m[1], 0.0]))
    assert int(state.size) == 7
    p2 = np.asarray(BUF.probabilities(state, 2))
    assert p2[6] == 0.0
    np.testing.assert_allclose(p2[:6], 1 / 6, rtol=1e-6)
    idx2 = np.asarray(_many_indices_p(BUF, state, 2, 1))
    assert not np.any(idx2 == 6)
    assert set(np.unique(idx2)) == set(range(6))
    for stream in (0, 1):
        p = np.asarray(BUF.probabilities(state, stream))
        assert p[6] > 0.1
        freq = frequencies(np.asarray(_many_indices_p(BUF, state, stream, 2)), 10)
        np.testing.assert_allclose(freq, p, atol=0.01)
    # Raising the other streams' priorities later does not let it into stream 2.
    state = upd(BUF, state, 0, np.array([6, 6], np.int32), np.array([100.0, 100.0]))
    assert np.asarray(BUF.probabilities(state, 2))[6] == 0.0
    assert not np.any(np.asarray(_many_indices_p(BUF, state, 2, 3)) == 6)


def test_zero_priority_excluded_even_with_alpha_zero():
    """``priorities=0`` means "not in this stream" for every alpha, also alpha = 0 (where 0^0 = 1)."""
    buf = ReplayBuffer(capacity=4, num_streams=2, alpha=0.0, fanout=2)
    state = _add_batch(buf, buf.init(EX), make_batch(range(3)), np.ones(3, bool),
                       np.array([[1.0, 0.0], [2.0, 3.0], [1.0, 1.0]], np.float32))
    np.testing.assert_allclose(np.asarray(buf.probabilities(state, 0)), [1 / 3, 1 / 3, 1 / 3, 0.0])
    np.testing.assert_allclose(np.asarray(buf.probabilities(state, 1)), [0.0, 0.5, 0.5, 0.0])
    s = _sample_p(buf, state, jax.random.PRNGKey(0), 64, 1, np.float32(0.4))
    assert not np.any(np.asarray(s.indices) == 0)
    assert set(np.asarray(s.indices).tolist()) == {1, 2}
    # The same holds for a zero priority set by an update (eps = 0, error 0).
    buf0 = dataclasses.replace(buf, eps=0.0)
    state = _update(buf0, state, 0, np.array([1], np.int32), np.array([0.0], np.float32))
    np.testing.assert_allclose(np.asarray(buf0.probabilities(state, 0)), [0.5, 0.0, 0.5, 0.0])
    assert_tree_consistent(buf0, state)


def test_streams_are_independent():
    state = prioritized_state(BUF)
    state = upd(BUF, state, 2, np.arange(4, dtype=np.int32), np.array([9.0, 0.1, 0.1, 0.1]))
    p0, p2 = BUF.probabilities(state, 0), BUF.probabilities(state, 2)
    tree0, tree2, maxp = state.tree[0], state.tree[2], np.asarray(state.max_priority)
    new = upd(BUF, state, 1, np.arange(8, dtype=np.int32), np.asarray(ERRORS[::-1] * 3.0))
    jax.tree.map(np.testing.assert_array_equal, new.tree[0], tree0)
    jax.tree.map(np.testing.assert_array_equal, new.tree[2], tree2)
    np.testing.assert_array_equal(np.asarray(BUF.probabilities(new, 0)), np.asarray(p0))
    np.testing.assert_array_equal(np.asarray(BUF.probabilities(new, 2)), np.asarray(p2))
    assert float(np.asarray(new.max_priority)[0]) == float(maxp[0])
    assert float(np.asarray(new.max_priority)[2]) == float(maxp[2])
    np.testing.assert_allclose(np.asarray(BUF.probabilities(new, 1)),
                               exact_probs(ERRORS[::-1] * 3.0, 0.6), rtol=1e-5, atol=1e-8)
    # Each stream samples from its own distribution.
    freq1 = frequencies(np.asarray(_many_indices_p(BUF, new, 1, 4)), 10)
    np.testing.assert_allclose(freq1, exact_probs(ERRORS[::-1] * 3.0, 0.6), atol=0.01)
    freq0 = frequencies(np.asarray(_many_indices_p(BUF, new, 0, 4)), 10)
    np.testing.assert_allclose(freq0, np.asarray(p0), atol=0.01)


# ------------------------------------------------------------------------------ errors


def test_sampling_empty_buffer_raises():
    state = BUF.init(EX)
    with pytest.raises(ValueError, match="empty"):
        BUF.sample_uniform(state, jax.random.PRNGKey(0), 4)
    with pytest.raises(ValueError, match="empty"):
        BUF.sample_prioritized(state, jax.random.PRNGKey(0), 4)
    with pytest.raises(ValueError, match="empty"):
        UNI.sample_uniform(UNI.init(EX), jax.random.PRNGKey(0), 4)


@pytest.mark.parametrize("kind", ["uniform", "prioritized"])
def test_sampling_empty_buffer_under_jit_gives_nan(kind):
    state = BUF.init(EX)
    if kind == "uniform":
        s = _sample_u(BUF, state, jax.random.PRNGKey(0), 64)
    else:
        s = _sample_p(BUF, state, jax.random.PRNGKey(0), 64, 0, np.float32(0.4))
    for name in ("obs", "action", "reward", "next_obs"):
        assert np.all(np.isnan(np.asarray(getattr(s.batch, name)))), name
    assert np.all(np.isnan(np.asarray(s.weights)))
    assert s.batch.terminated.dtype == np.bool_
    idx = np.asarray(s.indices)
    assert np.all((idx >= 0) & (idx < BUF.capacity))


def test_invalid_stream_raises():
    state = prioritized_state(BUF)
    key = jax.random.PRNGKey(0)
    for stream in (3, -1):
        with pytest.raises(ValueError, match="stream"):
            BUF.update_priorities(state, stream, np.array([0]), np.array([1.0]))
        with pytest.raises(ValueError, match="stream"):
            BUF.probabilities(state, stream)
        with pytest.raises(ValueError, match="stream"):
            BUF.sample_prioritized(state, key, 4, stream=stream)
    with pytest.raises(ValueError, match="stream"):
        _sample_p(BUF, state, key, 4, 3, 0.4)  # under jit (stream is static)
    uni = UNI.add(UNI.init(EX), make_tr(0))
    with pytest.raises(ValueError, match="stream"):
        UNI.sample_prioritized(uni, key, 4)
    with pytest.raises(ValueError, match="stream"):
        UNI.update_priorities(uni, 0, np.array([0]), np.array([1.0]))


# ------------------------------------------------------------------------------ jit and vmap


def _pipeline(buf, state, key, tr, batch, valid, idx, err):
    """Every public function once: add, add_batch (masked), update, both samplers."""
    state = buf.add(state, tr)
    state = buf.add_batch(state, batch, valid=valid)
    state = buf.update_priorities(state, 1, idx, err)
    k1, k2 = jax.random.split(key)
    su = buf.sample_uniform(state, k1, 8)
    sp = buf.sample_prioritized(state, k2, 8, stream=1, beta=0.4)
    return state, su, sp


_pipeline_jit = jax.jit(functools.partial(_pipeline, BUF))
_pipeline_vmap_jit = jax.jit(jax.vmap(functools.partial(_pipeline, BUF)))
_add_batch_vmap = jax.jit(jax.vmap(lambda st, b, v: BUF.add_batch(st, b, valid=v)))


def _assert_trees_close(a, b):
    def check(x, y):
        x, y = np.asarray(x), np.asarray(y)
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
        else:
            np.testing.assert_array_equal(x, y)
    jax.tree.map(check, a, b)


def _at(tree, b):
    """Buffer ``b`` of a stacked pytree (numpy indexing: no eager JAX op to compile)."""
    return jax.tree.map(lambda x: np.asarray(x)[b], tree)


def test_jit_and_vmap_over_three_buffers_match_per_buffer_results():
    n = 3
    states = jax.vmap(lambda _: BUF.init(EX))(np.arange(n))  # vmap (no jit) of init
    assert states.data.obs.shape == (n, 10, OBS) and np.asarray(states.tree[2][-1]).shape == (n, 12)
    jax.tree.map(np.testing.assert_array_equal, _at(states, 1), BUF.init(EX))
    # Give the buffers different histories (different fill levels and priorities).
    first = jax.tree.map(lambda *x: np.stack(x), *[make_batch(range(10 * b, 10 * b + 7)) for b in range(n)])
    first_valid = np.array([[1] * 7, [1, 0, 1, 0, 1, 0, 1], [1, 1, 1, 1, 1, 0, 0]], bool)
    states = _add_batch_vmap(states, first, first_valid)
    np.testing.assert_array_equal(np.asarray(states.size), [7, 4, 5])
    for b in range(n):
        single = _add_batch(BUF, BUF.init(EX), _at(first, b), first_valid[b], None)
        _assert_trees_close(_at(states, b), single)

    keys = np.asarray(jax.random.split(jax.random.PRNGKey(42), n))
    trs = make_batch([100, 200, 300])
    batches = jax.tree.map(lambda *x: np.stack(x), *[make_batch(range(1000 * (b + 1), 1000 * (b + 1) + 4))
                                                      for b in range(n)])
    valid = np.array([[1, 1, 0, 1], [0, 0, 0, 1], [1, 0, 1, 0]], bool)
    idx = np.array([[0, 1, 2], [3, 0, 1], [4, 4, 2]], np.int32)
    err = np.array([[3.0, 0.1, 0.5], [0.2, 7.0, 0.1], [1.5, 1.5, 0.01]], np.float32)
    args = (states, keys, trs, batches, valid, idx, err)

    out_vj = _pipeline_vmap_jit(*args)
    for b in range(n):
        _assert_trees_close(_at(out_vj, b), _pipeline_jit(*_at(args, b)))
    state, su, sp = jax.tree.map(np.asarray, out_vj)
    np.testing.assert_array_equal(state.size, [10, 6, 8])
    # vmap without jit (the cheap sampler only: eager vmap of the whole pipeline is slow to run).
    keys2 = np.asarray(jax.random.split(jax.random.PRNGKey(7), n))
    su_eager = jax.vmap(lambda st, k: BUF.sample_uniform(st, k, 8))(state, keys2)
    for b in range(n):
        _assert_trees_close(_at(su_eager, b), _sample_u(BUF, _at(state, b), keys2[b], 8))
    for b in range(n):
        sb = _at(state, b)
        assert_tree_consistent(BUF, sb)
        size = int(sb.size)
        assert su.indices[b].max() < size and sp.indices[b].max() < size
        ids = stored_ids(sb)
        assert_batch_is(_at(su.batch, b), ids[su.indices[b]])
        assert_batch_is(_at(sp.batch, b), ids[sp.indices[b]])
        # Each buffer's IS weights come from its own probabilities and size.
        probs = np.asarray(BUF.probabilities(sb, 1), np.float64)
        w = (size * probs[sp.indices[b]]) ** -0.4
        np.testing.assert_allclose(sp.weights[b], w / w.max(), rtol=2e-5)
