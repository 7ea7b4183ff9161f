"""Pieces both agents share: per-network train state, gradient steps, soft target updates, sampling."""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, Callable, ClassVar

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from dmlac_jax.config import Config
from dmlac_jax.replay import ReplayBuffer, ReplayState, Sample


@struct.dataclass
class NetState:
    """One network's online ``params``, its ``target_params`` (``None`` if it has no target net)
    and its optimiser state."""

    params: Any
    target_params: Any
    opt_state: Any


def init_net(module: nn.Module, key: chex.PRNGKey, optimizer: optax.GradientTransformation,
             *example_inputs: jax.Array, target: bool) -> NetState:
    """Initialise ``module`` on unbatched ``example_inputs``; the target starts as a copy (sec. 3.4.1)."""
    params = module.init(key, *example_inputs)
    # A distinct copy, so that donating the state never donates one buffer twice.
    target_params = jax.tree.map(lambda x: jnp.array(x, copy=True), params) if target else None
    return NetState(params=params, target_params=target_params,
                    opt_state=optimizer.init(params))


def adam(learning_rate: float, grad_clip: float | None = None) -> optax.GradientTransformation:
    """Adam, after clipping the gradient to the global norm ``grad_clip`` when it is given."""
    if grad_clip is None:
        return optax.adam(learning_rate)
    return optax.chain(optax.clip_by_global_norm(grad_clip), optax.adam(learning_rate))


def clip_members(grads: Any, max_norm: float | None) -> Any:
    """Each ensemble member's gradient (leaves ``[K, ...]``, members on the leading axis) clipped
    to the global norm ``max_norm`` on its own, so one member's large gradient leaves the others'
    steps alone; unchanged when ``max_norm`` is ``None``."""
    if max_norm is None:
        return grads
    clip = optax.clip_by_global_norm(max_norm)
    return jax.vmap(lambda g: clip.update(g, clip.init(g))[0])(grads)


def gradient_step(net: NetState, grads: Any, optimizer: optax.GradientTransformation) -> NetState:
    updates, opt_state = optimizer.update(grads, net.opt_state, net.params)
    return net.replace(params=optax.apply_updates(net.params, updates), opt_state=opt_state)


def soft_update(net: NetState, tau: float) -> NetState:
    """Eq. 3.13: ``theta' <- tau theta + (1 - tau) theta'``."""
    return net.replace(target_params=optax.incremental_update(net.params, net.target_params, tau))


def scan_updates(update_once: Callable, agent_state: Any, replay_state: ReplayState,
                 key: chex.PRNGKey, num_updates: int) -> tuple[Any, ReplayState, dict[str, jax.Array]]:
    """``num_updates`` (U) calls of ``update_once(agent, replay, key) -> (agent, replay, metrics)``
    fused in one ``lax.scan``; metrics are averaged over the U updates."""

    def body(carry, k):
        agent, replay = carry
        agent, replay, metrics = update_once(agent, replay, k)
        return (agent, replay), metrics

    (agent_state, replay_state), metrics = jax.lax.scan(
        body, (agent_state, replay_state), jax.random.split(key, num_updates)
    )
    return agent_state, replay_state, jax.tree.map(jnp.mean, metrics)


@dataclasses.dataclass(frozen=True)
class AgentBase:
    """What the agents share: a frozen dataclass of the observation size, the action box
    (tuples) and the ``config``. Subclasses define ``init``, ``update_once``, ``transition_errors``
    (per-stream errors of one transition), ``num_streams``, ``td_stream`` and
    ``stores_absorbing`` (with ``absorbing_priorities`` when true)."""

    obs_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    config: Config

    num_streams: ClassVar[int]  # priority streams the agent's replay buffer needs when prioritized
    td_stream: ClassVar[int]  # the stream prioritized by a TD error (DMLAC's value, DDPG's critic)
    stores_absorbing: ClassVar[bool]

    @property
    def networks(self) -> dict[str, nn.Module]:
        from dmlac_jax.networks import NetworkSizes, make_networks

        c = self.config
        sizes = NetworkSizes(c.policy_hidden, c.value_hidden, c.embed_dim, c.sa_hidden)
        return make_networks(self.obs_dim, self.action_low, self.action_high, sizes,
                             embedding=c.embedding, activation=c.activation,
                             policy_activation=c.policy_activation, bounding=c.bounding,
                             predict_delta=c.predict_delta, bias_init=c.bias_init)

    @property
    def prioritized(self) -> bool:
        return self.config.effective_replay == "prioritized"

    @property
    def replay_buffer(self) -> ReplayBuffer:
        c = self.config
        return ReplayBuffer(c.replay_capacity, self.num_streams if self.prioritized else 0,
                            c.per_alpha, c.per_eps,
                            track_scoring=self.prioritized and c.rescore_per_step > 0 and c.rescore_order == "oldest")

    @property
    def action_bounds(self) -> tuple[jax.Array, jax.Array]:
        """``(low [A], high [A])`` as float32 arrays."""
        return jnp.asarray(self.action_low, jnp.float32), jnp.asarray(self.action_high, jnp.float32)

    @property
    def target_entropy(self) -> float:
        """``H_target`` of a stochastic policy's temperature: ``config.target_entropy``, by default
        ``-(action dimensions)``."""
        t = self.config.target_entropy
        if t is None:
            return -float(len(self.action_low))
        return float(t) if isinstance(t, numbers.Real) else t  # traced in a sweep

    @property
    def initial_log_temperature(self) -> jax.Array:
        """``log(init_temperature)`` as a float32 scalar (the temperature's initial parameter)."""
        t = self.config.init_temperature
        return jnp.asarray(math.log(t) if isinstance(t, numbers.Real) else jnp.log(t), jnp.float32)

    def _example_inputs(self) -> tuple[jax.Array, jax.Array]:
        return jnp.zeros((self.obs_dim,), jnp.float32), jnp.zeros((len(self.action_low),), jnp.float32)

    def act(self, state: Any, obs: jax.Array) -> jax.Array:
        """The greedy action ``mu(s)`` (``[..., S] -> [..., A]``), before exploration and clipping."""
        return self.networks["policy"].apply(state.policy.params, obs)

    def behaviour_action(self, state: Any, obs: jax.Array, key: chex.PRNGKey) -> jax.Array:
        """The action the agent would take while training, before exploration and clipping:
        the greedy ``mu(s)`` (``key`` unused; a stochastic policy samples)."""
        return self.act(state, obs)

    def observe(self, state: Any, transition: Any) -> Any:
        """The agent state after seeing a new transition (before it is stored); by default
        unchanged (the model-based agent updates its normalisation statistics here)."""
        return state

    def update(self, state: Any, replay_state: ReplayState,
               key: chex.PRNGKey) -> tuple[Any, ReplayState, dict[str, jax.Array]]:
        """``updates_per_step`` fused updates (Algorithm 1's inner loop) in one ``lax.scan``."""
        return scan_updates(self.update_once, state, replay_state, key, self.config.updates_per_step)

    def new_priorities(self, state: Any, replay_state: ReplayState, transition: Any) -> jax.Array | None:
        """Raw priorities ``[num_streams]`` of a transition about to be stored: ``None`` (each
        stream's running maximum, section 3.3) with ``new_priority="max"``, or ``|error| + eps``
        of the transition itself with ``"error"`` (the original code; see :meth:`priority_errors`)."""
        if not self.prioritized or self.config.new_priority == "max":
            return None
        errors = self.priority_errors(self.transition_errors(state, transition), at_insertion=True)
        return jnp.abs(errors) + self.config.per_eps

    def priority_errors(self, errors: jax.Array, stream: int | None = None,
                        at_insertion: bool = False) -> jax.Array:
        """The errors whose magnitude (+ eps) becomes the priority: ``errors`` of ``stream``, or
        ``[..., num_streams]`` of every stream when ``stream is None``. With
        ``td_priority="clipped"`` a negative TD error ``R - V(s) < 0`` (an over-estimated state)
        counts as 0, so that state is drawn at priority eps until rescored; with
        ``"clipped_at_insertion"`` (the original code) only when the transition is stored
        (``at_insertion``), while a re-score uses ``|delta|``."""
        rule = self.config.td_priority
        if rule == "abs" or (rule == "clipped_at_insertion" and not at_insertion):
            return errors
        if stream is None:
            is_td = jnp.arange(self.num_streams) == self.td_stream
            return jnp.where(is_td, jnp.maximum(errors, 0.0), errors)
        return jnp.maximum(errors, 0.0) if stream == self.td_stream else errors

    def rescore(self, state: Any, replay_state: ReplayState, t: jax.Array) -> ReplayState:
        """Recompute the priorities of ``rescore_per_step`` stored entries in every stream under
        the current networks (the original code re-scored 100 entries per step). With
        ``rescore_order="window"`` the entries are taken in turn, a window moving through the
        filled buffer by K slots per step, ``(t K + [0, K)) mod size``, and an entry at mass 0 in a
        stream (absorbing transitions in DMLAC's value stream) stays out of it; with ``"oldest"``
        each stream re-scores its K least recently scored members (:meth:`_rescore_oldest`)."""
        k = self.config.rescore_per_step
        if not self.prioritized or k == 0:
            return replay_state
        buffer = self.replay_buffer
        if self.config.rescore_order == "oldest":
            return self._rescore_oldest(state, replay_state, k)
        size = jnp.maximum(replay_state.size, 1)
        indices = (jnp.asarray(t, jnp.int32) * k + jnp.arange(k, dtype=jnp.int32)) % size
        batch = jax.tree.map(lambda x: x[indices], replay_state.data)
        errors = jax.vmap(lambda tr: self.transition_errors(state, tr))(batch)  # [K, num_streams]
        for stream in range(self.num_streams):
            in_stream = replay_state.tree[stream][-1][indices] > 0
            replay_state = buffer.update_priorities(replay_state, stream, indices,
                                                    self.priority_errors(errors[:, stream], stream),
                                                    valid=in_stream)
        return replay_state

    def _rescore_oldest(self, state: Any, replay_state: ReplayState, k: int) -> ReplayState:
        """``rescore_order="oldest"``: in each stream, re-score the ``k`` entries whose priorities
        were set longest ago (:meth:`ReplayBuffer.least_recently_scored`), as the original code's
        ``update_oldest_priorities`` did for each of its buffers."""
        buffer = self.replay_buffer
        for stream in range(self.num_streams):
            indices, valid = buffer.least_recently_scored(replay_state, stream, k)
            batch = jax.tree.map(lambda x: x[indices], replay_state.data)
            errors = jax.vmap(lambda tr: self.transition_errors(state, tr))(batch)[:, stream]
            replay_state = buffer.update_priorities(replay_state, stream, indices,
                                                    self.priority_errors(errors, stream), valid=valid)
        return replay_state

    def _draw(self, replay_state: ReplayState, key: chex.PRNGKey, stream: int) -> Sample:
        """A minibatch from ``stream`` (prioritized replay), or drawn uniformly."""
        c = self.config
        if not self.prioritized:
            return self.replay_buffer.sample_uniform(replay_state, key, c.batch_size)
        return self.replay_buffer.sample_prioritized(replay_state, key, c.batch_size, stream=stream,
                                                     beta=c.per_beta, stratified=c.per_draw == "stratified")

    def _write_priorities(self, replay_state: ReplayState, stream: int, indices: jax.Array,
                          errors: jax.Array) -> ReplayState:
        """Rewrite a sampled minibatch's priorities from its update's errors (unless
        ``rewrite_sampled`` is off: the original code left them until re-scored)."""
        if not self.prioritized or not self.config.rewrite_sampled:
            return replay_state
        return self.replay_buffer.update_priorities(replay_state, stream, indices,
                                                    self.priority_errors(errors, stream))
