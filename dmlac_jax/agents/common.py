"""Pieces both agents share: per-network train state, gradient steps, soft target updates, sampling."""

from __future__ import annotations

from typing import Any, Callable

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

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


def gradient_step(net: NetState, grads: Any, optimizer: optax.GradientTransformation) -> NetState:
    updates, opt_state = optimizer.update(grads, net.opt_state, net.params)
    return net.replace(params=optax.apply_updates(net.params, updates), opt_state=opt_state)


def soft_update(net: NetState, tau: float) -> NetState:
    """Eq. 3.13: ``theta' <- tau theta + (1 - tau) theta'``."""
    return net.replace(target_params=optax.incremental_update(net.params, net.target_params, tau))


def draw(buffer: ReplayBuffer, replay_state: ReplayState, key: chex.PRNGKey, batch_size: int,
         stream: int | None, beta: float) -> Sample:
    """A minibatch from ``stream`` (prioritized) or uniformly when ``stream is None``."""
    if stream is None:
        return buffer.sample_uniform(replay_state, key, batch_size)
    return buffer.sample_prioritized(replay_state, key, batch_size, stream=stream, beta=beta)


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


class AgentBase:
    """What DDPG and DMLAC share. Subclasses are frozen dataclasses with fields ``obs_dim``,
    ``action_low``, ``action_high`` (tuples) and ``config``, and define ``init``, ``update_once``,
    ``transition_errors`` (per-stream errors of one transition), ``num_streams`` and
    ``stores_absorbing`` (with ``absorbing_priorities`` when true)."""

    num_streams: int  # priority streams the agent's replay buffer needs when prioritized
    stores_absorbing: bool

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
        return self.config.replay == "prioritized"

    @property
    def replay_buffer(self) -> ReplayBuffer:
        c = self.config
        return ReplayBuffer(c.replay_capacity, self.num_streams if self.prioritized else 0,
                            c.per_alpha, c.per_eps)

    def _example_inputs(self) -> tuple[jax.Array, jax.Array]:
        return jnp.zeros((self.obs_dim,), jnp.float32), jnp.zeros((len(self.action_low),), jnp.float32)

    def act(self, state: Any, obs: jax.Array) -> jax.Array:
        """The greedy action ``mu(s)`` (``[..., S] -> [..., A]``), before exploration and clipping."""
        return self.networks["policy"].apply(state.policy.params, obs)

    def update(self, state: Any, replay_state: ReplayState,
               key: chex.PRNGKey) -> tuple[Any, ReplayState, dict[str, jax.Array]]:
        """``updates_per_step`` fused updates (Algorithm 1's inner loop) in one ``lax.scan``."""
        return scan_updates(self.update_once, state, replay_state, key, self.config.updates_per_step)

    def new_priorities(self, state: Any, replay_state: ReplayState, transition: Any) -> jax.Array | None:
        """Raw priorities ``[num_streams]`` of a transition about to be stored: ``None`` (each
        stream's running maximum, section 3.3) with ``new_priority="max"``, or ``|error| + eps``
        of the transition itself with ``"error"`` (the original code)."""
        if not self.prioritized or self.config.new_priority == "max":
            return None
        return jnp.abs(self.transition_errors(state, transition)) + self.config.per_eps

    def _draw(self, replay_state: ReplayState, key: chex.PRNGKey, stream: int) -> Sample:
        return draw(self.replay_buffer, replay_state, key, self.config.batch_size,
                    stream if self.prioritized else None, self.config.per_beta)

    def _write_priorities(self, replay_state: ReplayState, stream: int, indices: jax.Array,
                          errors: jax.Array) -> ReplayState:
        if not self.prioritized:
            return replay_state
        return self.replay_buffer.update_priorities(replay_state, stream, indices, errors)
