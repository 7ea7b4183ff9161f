"""Functional experience replay: a ring buffer in JAX arrays with sum-tree priority streams.

A :class:`ReplayBuffer` is a frozen, hashable description (capacity, number of priority streams,
``alpha``, ``eps``) whose methods are pure functions over a :class:`ReplayState` pytree:
``init``, ``add``, ``add_batch``, ``sample_uniform``, ``sample_prioritized``,
``update_priorities``. Everything is jittable, has no host round trip and works under ``vmap``
(over seeds).

Priorities live in a *wide sum tree*: ``depth`` levels of fan-out ``fanout`` (8, the fastest of
4-64 in ``docs/PERFORMANCE.md``), the last level holding the leaves ``p^alpha``. A draw descends one
level per step, choosing among the ``fanout`` children by a prefix sum computed as a tiny matmul,
so sampling and updating a minibatch are ``depth`` (6 for 100,000 slots) vectorised gathers of
``fanout`` contiguous floats instead of the 17 sequential steps of a binary tree. The levels are
only as long as the capacity needs (each rounded up to a multiple of ``fanout``), so the tree
takes about ``capacity * fanout / (fanout - 1)`` floats per stream.

Prioritized replay (section 3.3): ``P(i) = p_i^alpha / sum_j p_j^alpha`` with ``p_i = |delta_i| + eps``;
a new transition gets the stream's running maximum priority; importance weights
``w_i = (1/N * 1/P(i))^beta``, normalised by their maximum over the sampled batch.

With ``track_scoring`` the state also records, per stream, when each entry's priority was last set
(inserted or re-scored), so that :meth:`ReplayBuffer.least_recently_scored` can re-score the entries
scored longest ago, as the original code's rotation of its buffers did.

Several *priority streams* share one storage (the model-based variant of section 4.5): DMLAC keeps
one stream for the transition model (squared error), one for the reward model (squared error) and
one for the value function and the policy (|TD error|). ``num_streams=0`` is plain uniform replay.
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
from flax import struct


class Transition(NamedTuple):
    """One environment transition ``(s_t, a_t, r_{t+1}, s_{t+1}, terminated_{t+1})``.

    Unbatched leaves: ``obs [S] f32``, ``action [A] f32``, ``reward [] f32``, ``next_obs [S] f32``,
    ``terminated [] bool`` (a true terminal state: no bootstrapping; time-limit truncation is not
    stored, as it does not change the target).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


def example_transition(obs_dim: int, action_dim: int) -> Transition:
    """A zero :class:`Transition` with the right shapes and dtypes (for :meth:`ReplayBuffer.init`)."""
    return Transition(
        obs=jnp.zeros((obs_dim,), jnp.float32),
        action=jnp.zeros((action_dim,), jnp.float32),
        reward=jnp.zeros((), jnp.float32),
        next_obs=jnp.zeros((obs_dim,), jnp.float32),
        terminated=jnp.zeros((), jnp.bool_),
    )


@struct.dataclass
class ReplayState:
    """The buffer's contents.

    ``data``: a :class:`Transition` whose leaves are ``[capacity, ...]``.
    ``tree``: one sum tree per priority stream, each a tuple of ``depth`` levels of sizes
    :attr:`ReplayBuffer.level_sizes` (``f32``, the root's children first); node ``i`` of a level is
    the sum of nodes ``i*fanout .. i*fanout+fanout-1`` of the level below; the last level holds the
    masses ``p^alpha`` of slots ``0..capacity-1`` (the rest, at every level, is zero padding).
    Separate arrays per stream and level let XLA update them in place.
    ``max_priority``: ``[num_streams] f32`` running maximum of the raw priorities ``p``.
    ``position``: ``[] i32`` next slot to write; ``size``: ``[] i32`` number of filled slots.
    ``scored_at`` (only with ``track_scoring``, else ``None``): ``[num_streams, capacity] i32``, the
    stamp of each entry's last priority write in each stream (:data:`NEVER_SCORED` where the slot
    is empty or not in the stream); ``next_stamp``: ``[] i32``, the next stamp to give.
    """

    data: Transition
    tree: tuple[tuple[jax.Array, ...], ...]
    max_priority: jax.Array
    position: jax.Array
    size: jax.Array
    scored_at: jax.Array | None = None
    next_stamp: jax.Array | None = None


NEVER_SCORED = jnp.iinfo(jnp.int32).max
_COARSE_SLACK = 256  # see ReplayBuffer.least_recently_scored


class Sample(NamedTuple):
    """A minibatch: ``batch`` leaves ``[B, ...]``, slot ``indices [B] i32``, IS ``weights [B] f32``."""

    batch: Transition
    indices: jax.Array
    weights: jax.Array


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


@dataclasses.dataclass(frozen=True)
class ReplayBuffer:
    """Static description of a replay buffer; its methods are pure functions of a ReplayState."""

    capacity: int
    num_streams: int = 0
    alpha: float = 0.6
    eps: float = 1e-6
    track_scoring: bool = False  # keep ReplayState.scored_at (for least_recently_scored)

    def __post_init__(self):
        if int(self.capacity) < 1:
            raise ValueError(f"replay capacity must be >= 1, got {self.capacity}")
        if int(self.num_streams) < 0:
            raise ValueError(f"num_streams must be >= 0, got {self.num_streams}")
        # alpha and eps may be traced (a hyperparameter sweep, dmlac_jax.sweep): checked when numbers.
        if isinstance(self.alpha, numbers.Real) and not self.alpha >= 0:
            raise ValueError(f"PER alpha must be >= 0, got {self.alpha}")
        if isinstance(self.eps, numbers.Real) and not self.eps >= 0:
            raise ValueError(f"PER eps must be >= 0, got {self.eps}")
        if self.track_scoring and int(self.num_streams) == 0:
            raise ValueError("track_scoring needs priority streams (num_streams >= 1)")
        if int(self.fanout) < 2:
            raise ValueError(f"sum-tree fanout must be >= 2, got {self.fanout}")

    fanout: int = 8

    @property
    def level_sizes(self) -> tuple[int, ...]:
        """Nodes per sum-tree level, the root's children first: the leaves are ``capacity`` rounded
        up to a multiple of ``fanout``; each level above has one node per ``fanout`` nodes below it,
        again rounded up to a multiple of ``fanout``, up to a first level of ``fanout`` nodes."""
        f = self.fanout
        sizes = [-(-int(self.capacity) // f) * f]
        while sizes[0] > f:
            sizes.insert(0, -(-sizes[0] // (f * f)) * f)
        return tuple(sizes)

    @property
    def depth(self) -> int:
        """Levels of the sum tree: the smallest ``D >= 1`` with ``fanout^D >= capacity``."""
        return len(self.level_sizes)

    @property
    def tree_capacity(self) -> int:
        """Leaves of the sum tree: ``capacity`` rounded up to a multiple of ``fanout``."""
        return self.level_sizes[-1]

    # ------------------------------------------------------------------------------ writing

    def init(self, example: Transition) -> ReplayState:
        """An empty buffer whose slots have ``example``'s shapes and dtypes."""
        data = jax.tree.map(
            lambda x: jnp.zeros((self.capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example
        )
        return ReplayState(
            data=data,
            tree=tuple(tuple(jnp.zeros((size,), jnp.float32) for size in self.level_sizes)
                       for _ in range(self.num_streams)),
            max_priority=jnp.ones((self.num_streams,), jnp.float32),
            position=jnp.zeros((), jnp.int32),
            size=jnp.zeros((), jnp.int32),
            scored_at=(jnp.full((self.num_streams, self.capacity), NEVER_SCORED, jnp.int32)
                       if self.track_scoring else None),
            next_stamp=jnp.zeros((), jnp.int32) if self.track_scoring else None,
        )

    def add(self, state: ReplayState, transition: Transition,
            priorities: jax.Array | None = None) -> ReplayState:
        """Add one unbatched transition (``priorities``: optional ``[num_streams]`` raw ``p``)."""
        batch = jax.tree.map(lambda x: jnp.asarray(x)[None], transition)
        return self.add_batch(state, batch, priorities=None if priorities is None else priorities[None])

    def add_batch(
        self,
        state: ReplayState,
        batch: Transition,
        valid: jax.Array | None = None,
        priorities: jax.Array | None = None,
        in_stream: jax.Array | None = None,
    ) -> ReplayState:
        """Add ``k`` transitions (leaves ``[k, ...]``) to the ring buffer, oldest overwritten first.

        ``valid [k] bool``: only these are written, in order (a fixed-shape way to add a variable
        number under ``jit``). ``priorities [k, num_streams]``: raw priorities ``p`` per stream
        (``None``: each stream's current maximum, the usual rule for new samples; ``0`` keeps an
        entry from being drawn). ``in_stream [k, num_streams] bool`` (with ``track_scoring``;
        default all): whether a row belongs to a stream at all, i.e. is ever re-scored there (a
        row at priority 0 that belongs to a stream is drawn once it is re-scored above 0).
        """
        k = jax.tree.leaves(batch)[0].shape[0]
        if k > self.capacity:
            raise ValueError(f"cannot add {k} transitions at once to a buffer of capacity {self.capacity}")
        chex.assert_trees_all_equal_shapes_and_dtypes(
            jax.tree.map(lambda x: x[0], batch), jax.tree.map(lambda x: x[0], state.data),
            custom_message="transition shapes/dtypes differ from the buffer's",
        )
        valid = jnp.ones((k,), jnp.bool_) if valid is None else jnp.asarray(valid, jnp.bool_)
        chex.assert_shape(valid, (k,))
        offsets = jnp.cumsum(valid.astype(jnp.int32)) - 1
        slots = (state.position + offsets) % self.capacity
        # Invalid rows are scattered out of range and dropped.
        write_at = jnp.where(valid, slots, self.capacity)
        data = jax.tree.map(lambda buf, x: buf.at[write_at].set(x, mode="drop"), state.data, batch)
        n_valid = jnp.sum(valid.astype(jnp.int32))
        new_state = state.replace(
            data=data,
            position=(state.position + n_valid) % self.capacity,
            size=jnp.minimum(state.size + n_valid, self.capacity),
        )
        if self.num_streams == 0:
            return new_state
        if priorities is None:
            priorities = jnp.broadcast_to(state.max_priority, (k, self.num_streams))
        chex.assert_shape(priorities, (k, self.num_streams))
        new_state = self._set_priorities(new_state, slots, priorities, valid)
        if not self.track_scoring:
            return new_state
        members = jnp.ones((k, self.num_streams), jnp.bool_) if in_stream is None else jnp.asarray(in_stream, jnp.bool_)
        chex.assert_shape(members, (k, self.num_streams))
        # Rows are stamped in the order they are written; a row outside a stream is NEVER_SCORED there.
        stamps = jnp.where(members.T, state.next_stamp + offsets, NEVER_SCORED)  # [num_streams, k]
        scored_at = new_state.scored_at.at[:, write_at].set(stamps, mode="drop")
        return new_state.replace(scored_at=scored_at, next_stamp=state.next_stamp + n_valid)

    def _set_priorities(self, state: ReplayState, slots: jax.Array, priorities: jax.Array,
                        valid: jax.Array) -> ReplayState:
        """Set raw priorities ``[k, num_streams]`` of ``slots [k]`` in every stream."""
        write_at = jnp.where(valid, slots, self.tree_capacity)  # out of range: dropped
        mass = self._mass(priorities)
        tree = tuple(
            self._set_leaves(levels, write_at, slots, mass[:, k]) for k, levels in enumerate(state.tree)
        )
        max_p = jnp.max(jnp.where(valid[:, None], priorities, 0.0), axis=0)
        return state.replace(tree=tree, max_priority=jnp.maximum(state.max_priority, max_p))

    def _mass(self, p: jax.Array) -> jax.Array:
        """Sum-tree mass ``p^alpha`` of raw priorities; ``p = 0`` is always mass 0 (out of the
        stream), also for ``alpha = 0`` where ``0^0`` would be 1."""
        p = jnp.asarray(p, jnp.float32)
        return jnp.where(p > 0, jnp.power(p, self.alpha), 0.0).astype(jnp.float32)

    def _set_leaves(self, levels: tuple[jax.Array, ...], write_at: jax.Array, slots: jax.Array,
                    mass: jax.Array) -> tuple[jax.Array, ...]:
        """Write leaf masses at ``write_at`` (out-of-range entries dropped), then recompute the
        ancestors of ``slots`` from their children, level by level (idempotent, so duplicate and
        stale indices are harmless and no rounding error accumulates)."""
        levels = list(levels)
        levels[-1] = levels[-1].at[write_at].set(mass, mode="drop")
        node = slots
        for level in range(self.depth - 2, -1, -1):
            node = node // self.fanout
            children = levels[level + 1].reshape(-1, self.fanout)[node]
            levels[level] = levels[level].at[node].set(jnp.sum(children, axis=-1))
        return tuple(levels)

    def update_priorities(self, state: ReplayState, stream: int, indices: jax.Array,
                          errors: jax.Array, valid: jax.Array | None = None) -> ReplayState:
        """Set stream ``stream``'s priorities of slots ``indices [B]`` to ``p = |errors| + eps``
        (only where ``valid [B]``, if given)."""
        self._check_stream(stream)
        chex.assert_equal_shape([indices, errors])
        p = jnp.abs(errors).astype(jnp.float32) + self.eps
        write_at = indices if valid is None else jnp.where(valid, indices, self.tree_capacity)
        tree = list(state.tree)
        tree[stream] = self._set_leaves(tree[stream], write_at, indices, self._mass(p))
        p_max = jnp.max(p if valid is None else jnp.where(valid, p, 0.0))
        state = state.replace(tree=tuple(tree), max_priority=state.max_priority.at[stream].max(p_max))
        if not self.track_scoring:
            return state
        # Stamped in the order given (least_recently_scored gives the oldest first, so the
        # re-scored entries keep their order among themselves, as the original's rotation did).
        n = indices.shape[0]
        ok = jnp.ones((n,), jnp.bool_) if valid is None else jnp.asarray(valid, jnp.bool_)
        offsets = jnp.cumsum(ok.astype(jnp.int32)) - 1
        stamp_at = jnp.where(ok, indices, self.capacity)
        scored_at = state.scored_at.at[stream, stamp_at].set(state.next_stamp + offsets, mode="drop")
        return state.replace(scored_at=scored_at, next_stamp=state.next_stamp + jnp.sum(ok.astype(jnp.int32)))

    def least_recently_scored(self, state: ReplayState, stream: int, k: int) -> tuple[jax.Array, jax.Array]:
        """The ``k`` entries of stream ``stream`` whose priorities were set longest ago (inserted or
        re-scored), oldest first: ``(indices [k] i32, valid [k] bool)``; ``valid`` is false for
        picks beyond the stream's entries. Needs ``track_scoring``. Re-scoring these ``k`` each step
        is the original code's ``update_oldest_priorities`` (which moved the first ``k`` entries of
        its buffer list, the ones scored longest ago, to its end)."""
        self._check_stream(stream)
        if not self.track_scoring:
            raise ValueError("least_recently_scored needs a ReplayBuffer with track_scoring=True")
        if not 1 <= k <= self.capacity:
            raise ValueError(f"cannot pick k={k} entries of a buffer of capacity {self.capacity} (need 1 <= k <= capacity)")
        stamps = state.scored_at[stream]
        # XLA:CPU's top_k is much faster on float32 keys than on int32 ones (docs/PERFORMANCE.md),
        # but float32 is exact only below 2^24. So: the k + 256 smallest by a float32 key (stamp
        # minus the stream's smallest, which keeps their order and rounds at most 129 stamps onto
        # one float below 2^31, as a stream's stamps are distinct: each write takes the next one),
        # then the k smallest of those by the exact int32 stamp; the k-th smallest is among them.
        coarse = jnp.where(stamps != NEVER_SCORED, (stamps - jnp.min(stamps)).astype(jnp.float32), jnp.inf)
        _, candidates = jax.lax.top_k(-coarse, min(k + _COARSE_SLACK, self.capacity))
        indices = candidates[jnp.argsort(stamps[candidates], stable=True)[:k]].astype(jnp.int32)
        return indices, stamps[indices] != NEVER_SCORED

    # ------------------------------------------------------------------------------ reading

    def _check_nonempty(self, state: ReplayState) -> None:
        if _is_concrete(state.size) and jnp.ndim(state.size) == 0 and int(state.size) == 0:
            raise ValueError("cannot sample from an empty replay buffer (size 0): add transitions first")

    def _check_stream(self, stream: int) -> None:
        if not 0 <= int(stream) < self.num_streams:
            raise ValueError(f"priority stream {stream} does not exist; this buffer has "
                             f"{self.num_streams} stream(s)")

    def _gather(self, state: ReplayState, indices: jax.Array) -> Transition:
        batch = jax.tree.map(lambda x: x[indices], state.data)
        # Under jit an empty buffer cannot raise: its samples are NaN so that any loss is NaN
        # (which the training loop reports) instead of silently training on zeros.
        empty = state.size == 0
        return jax.tree.map(
            lambda x: jnp.where(empty, jnp.nan, x) if jnp.issubdtype(x.dtype, jnp.floating) else x,
            batch,
        )

    def sample_uniform(self, state: ReplayState, key: chex.PRNGKey, batch_size: int | tuple[int, ...]) -> Sample:
        """``batch_size`` slots drawn uniformly with replacement (a shape such as ``(K, B)``
        draws ``K`` minibatches at once: leaves ``[K, B, ...]``); weights are ones."""
        self._check_nonempty(state)
        shape = (batch_size,) if isinstance(batch_size, int) else tuple(batch_size)
        indices = jax.random.randint(key, shape, 0, jnp.maximum(state.size, 1))
        weights = jnp.where(state.size == 0, jnp.nan, jnp.ones(shape, jnp.float32))
        return Sample(self._gather(state, indices), indices, weights)

    def probabilities(self, state: ReplayState, stream: int) -> jax.Array:
        """``P(i) [capacity]`` of stream ``stream`` (eq. 3.11)."""
        self._check_stream(stream)
        levels = state.tree[stream]
        return levels[-1][:self.capacity] / jnp.sum(levels[0])

    def sample_prioritized(self, state: ReplayState, key: chex.PRNGKey, batch_size: int,
                           stream: int = 0, beta: float | jax.Array = 0.4, stratified: bool = True) -> Sample:
        """``batch_size`` slots drawn with ``P(i) ∝ p_i^alpha`` from stream ``stream``.

        ``stratified``: one uniform draw in each of ``batch_size`` equal slices of the total mass;
        else ``batch_size`` independent draws from the whole mass (i.i.d., the original code).
        Then a descent of the sum tree (one vectorised step per level). IS weights
        ``(N P(i))^-beta / max_batch (N P(j))^-beta``. A stream whose total mass is 0 is drawn
        uniformly over the filled slots (with ``track_scoring``, over the stream's members), weights 1.
        """
        self._check_nonempty(state)
        self._check_stream(stream)
        f = self.fanout
        # Inclusive prefix sums over `fanout` children as a matmul: exact enough and far faster
        # on CPU than a cumulative-sum primitive.
        upper = jnp.triu(jnp.ones((f, f), jnp.float32))
        levels = state.tree[stream]
        total = jnp.sum(levels[0])
        if stratified:
            frac = (jnp.arange(batch_size) + jax.random.uniform(key, (batch_size,))) / batch_size
        else:
            frac = jax.random.uniform(key, (batch_size,))
        u = frac * total
        node = jnp.zeros((batch_size,), jnp.int32)
        for level in levels:
            children = level.reshape(-1, f)[node]  # [B, fanout]
            inclusive = children @ upper
            child = jnp.sum(inclusive <= u[:, None], axis=-1)
            # Only ever step onto a child with mass, so rounding cannot pick an empty slot.
            positive = children > 0
            first = jnp.argmax(positive, axis=-1)
            last = f - 1 - jnp.argmax(positive[:, ::-1], axis=-1)
            child = jnp.clip(child, first, last)
            u = u - jnp.take_along_axis(inclusive - children, child[:, None], axis=-1)[:, 0]
            mass = jnp.take_along_axis(children, child[:, None], axis=-1)[:, 0]
            node = node * f + child.astype(jnp.int32)
        # Only a stream without mass can end outside the filled slots.
        indices = jnp.clip(node, 0, jnp.maximum(state.size - 1, 0))
        n = jnp.maximum(state.size, 1).astype(jnp.float32)
        # A stream with no mass at all (possible with eps = 0, e.g. the original code's clipped TD
        # errors when every stored one is negative) is drawn uniformly until a re-score gives it
        # mass; the original code drew its middle entry for every sample then.
        no_mass = total <= 0
        if self.track_scoring:  # uniform over the stream's members (not rows kept out of it)
            members = (state.scored_at[stream] != NEVER_SCORED).astype(jnp.int32)
            count = jnp.maximum(jnp.sum(members), 1)
            rank = jnp.minimum((frac * count).astype(jnp.int32), count - 1)
            uniform = jnp.searchsorted(jnp.cumsum(members), rank, side="right").astype(jnp.int32)
            uniform_prob = 1.0 / count.astype(jnp.float32)
        else:
            uniform = (frac * n).astype(jnp.int32)
            uniform_prob = 1.0 / n
        indices = jnp.where(no_mass, jnp.minimum(uniform, jnp.maximum(state.size - 1, 0)), indices)
        # The leaf mass read during the descent, not re-read from the leaves: a later read could be
        # scheduled after a priority write and force XLA to copy the whole leaf array.
        prob = jnp.where(no_mass, uniform_prob, mass / total)
        log_w = -beta * jnp.log(jnp.maximum(n * prob, 1e-30))
        weights = jnp.exp(log_w - jnp.max(log_w))
        weights = jnp.where(state.size == 0, jnp.nan, weights)
        return Sample(self._gather(state, indices), indices, weights)
