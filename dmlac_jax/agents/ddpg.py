"""DDPG, the model-free baseline (thesis section 3.4)."""

from __future__ import annotations

import dataclasses
from functools import partial

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from dmlac_jax import losses
from dmlac_jax.agents.common import AgentBase, NetState, adam, gradient_step, init_net, soft_update
from dmlac_jax.replay import ReplayState, Transition

CRITIC_STREAM = 0


@struct.dataclass
class DDPGState:
    """Actor ``mu`` and critic ``Q``, each with a target net."""

    policy: NetState
    q: NetState


@dataclasses.dataclass(frozen=True)
class DDPG(AgentBase):
    """DDPG for a box action space. One update: the critic towards ``r + gamma Q'(s', mu'(s'))``
    (eq. 3.14), the actor by ascent of ``Q(s, mu(s))`` through the updated critic (3.16), then both
    targets (3.13). Prioritized replay uses one stream, ``|TD error|``. The learning rates follow the
    thesis text (``policy_lr`` for the actor, ``critic_lr`` for Q); the original code swapped them."""

    num_streams = 1
    td_stream = CRITIC_STREAM

    @property
    def optimizers(self) -> dict[str, optax.GradientTransformation]:
        return {"policy": adam(self.config.policy_lr, self.config.grad_clip), "q": adam(self.config.critic_lr, self.config.grad_clip)}

    def init(self, key: chex.PRNGKey) -> DDPGState:
        nets, opts = self.networks, self.optimizers
        s, a = self._example_inputs()
        k_pi, k_q = jax.random.split(key)
        return DDPGState(policy=init_net(nets["policy"], k_pi, opts["policy"], s, target=True),
                         q=init_net(nets["q"], k_q, opts["q"], s, a, target=True))

    stores_absorbing = False  # its critic target masks terminal states instead

    def transition_errors(self, state: DDPGState, transition: Transition) -> jax.Array:
        """``[1]``: the TD error ``y - Q(s, a)`` of one unbatched transition (eq. 3.14), or with
        ``priority_td="original"`` the original code's ``r + gamma Q'(s', mu'(s')) - Q'(s, a)``
        (the target Q in both terms, and no terminal mask)."""
        nets = self.networks
        original = self.config.priority_td == "original"
        b = jax.tree.map(lambda x: jnp.asarray(x)[None], transition)
        terminated = jnp.zeros_like(b.terminated) if original else b.terminated
        targets = losses.ddpg_critic_targets(
            state.policy.target_params, state.q.target_params, b.reward, b.next_obs, terminated,
            self.config.discount, policy_apply=nets["policy"].apply, q_apply=nets["q"].apply)
        _, td_error = losses.ddpg_critic_loss(state.q.target_params if original else state.q.params,
                                              b.obs, b.action, targets, q_apply=nets["q"].apply)
        return td_error

    def update_once(self, state: DDPGState, replay_state: ReplayState,
                    key: chex.PRNGKey) -> tuple[DDPGState, ReplayState, dict[str, jax.Array]]:
        c, nets, opts = self.config, self.networks, self.optimizers
        policy_apply, q_apply = nets["policy"].apply, nets["q"].apply
        sample = self._draw(replay_state, key, CRITIC_STREAM)
        b = sample.batch

        targets = losses.ddpg_critic_targets(
            state.policy.target_params, state.q.target_params, b.reward, b.next_obs, b.terminated,
            c.discount, policy_apply=policy_apply, q_apply=q_apply)
        (critic_loss, td_error), grads = jax.value_and_grad(
            partial(losses.ddpg_critic_loss, q_apply=q_apply), has_aux=True
        )(state.q.params, b.obs, b.action, targets, sample.weights)
        q = gradient_step(state.q, grads, opts["q"])

        (actor_loss, _), grads = jax.value_and_grad(
            partial(losses.ddpg_actor_loss, policy_apply=policy_apply, q_apply=q_apply), has_aux=True
        )(state.policy.params, q.params, b.obs, sample.weights)
        policy = gradient_step(state.policy, grads, opts["policy"])

        replay_state = self._write_priorities(replay_state, CRITIC_STREAM, sample.indices, td_error)
        new_state = DDPGState(policy=soft_update(policy, c.tau), q=soft_update(q, c.tau))
        metrics = {"critic_loss": critic_loss, "policy_loss": actor_loss, "q_target": jnp.mean(targets)}
        return new_state, replay_state, metrics
