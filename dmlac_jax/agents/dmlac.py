"""DMLAC, Deep Model Learning Actor-Critic (thesis chapter 4, Algorithm 1)."""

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

MODEL_STREAM, REWARD_STREAM, VALUE_STREAM = 0, 1, 2


@struct.dataclass
class DMLACState:
    """Policy ``mu`` and value ``V`` with target nets; transition ``M_T`` and reward ``M_r`` models."""

    policy: NetState
    value: NetState
    transition: NetState
    reward: NetState


@dataclasses.dataclass(frozen=True)
class DMLAC(AgentBase):
    """DMLAC for a box action space ``[action_low, action_high]`` and ``obs_dim`` observations.

    One update (Algorithm 1, in the original code's order): the transition model (eq. 4.2), the
    reward model (4.1), the policy by ascent of eq. 4.8, its target, the value function towards the
    imagined lambda-return (4.9-4.11), its target. With prioritized replay each of the model, reward
    and value/policy streams draws its own minibatch (section 4.5); with uniform replay one minibatch
    serves all four, as in Algorithm 1.
    """

    num_streams = 3
    td_stream = VALUE_STREAM

    @property
    def optimizers(self) -> dict[str, optax.GradientTransformation]:
        c = self.config
        return {"policy": adam(c.policy_lr, c.grad_clip), "value": adam(c.critic_lr, c.grad_clip),
                "transition": adam(c.model_lr, c.grad_clip), "reward": adam(c.model_lr, c.grad_clip)}

    def init(self, key: chex.PRNGKey) -> DMLACState:
        nets, opts = self.networks, self.optimizers
        s, a = self._example_inputs()
        k_pi, k_v, k_t, k_r = jax.random.split(key, 4)
        return DMLACState(
            policy=init_net(nets["policy"], k_pi, opts["policy"], s, target=True),
            value=init_net(nets["value"], k_v, opts["value"], s, target=True),
            transition=init_net(nets["transition"], k_t, opts["transition"], s, a, target=False),
            reward=init_net(nets["reward"], k_r, opts["reward"], s, a, target=False),
        )

    stores_absorbing = True  # K absorbing transitions after a terminal state (sections 2.2, 4.3)

    def absorbing_priorities(self, replay_state: ReplayState) -> jax.Array:
        """Stream priorities ``[num_streams]`` of absorbing transitions: 0 in the value stream (they
        train only the models); in the model and reward streams each stream's maximum
        (``new_priority="max"``) or 1 (``"error"``, the original code)."""
        models = replay_state.max_priority[:2] if self.config.new_priority == "max" else jnp.ones((2,))
        return jnp.concatenate([models, jnp.zeros((1,))])

    def transition_errors(self, state: DMLACState, transition: Transition) -> jax.Array:
        """``[num_streams]`` errors of one unbatched transition under the current networks, in the
        streams' own measures: ``||M_T(s,a) - s'||^2``, ``(M_r(s,a) - r)^2``, ``R~^lam - V(s)``
        (the value update's own target, eqs. 4.9-4.11, with the target V), or with
        ``priority_td="original"`` the original code's one-step ``M_r(s, mu'(s)) +
        gamma V(M_T(s, mu'(s))) - V(s)`` with the online V."""
        c, nets = self.config, self.networks
        apply = {name: net.apply for name, net in nets.items()}
        b = jax.tree.map(lambda x: jnp.asarray(x)[None], transition)
        _, model_err = losses.transition_model_loss(state.transition.params, b.obs, b.action, b.next_obs,
                                                    transition_apply=apply["transition"])
        _, reward_err = losses.reward_model_loss(state.reward.params, b.obs, b.action, b.reward,
                                                 reward_apply=apply["reward"])
        original = c.priority_td == "original"
        targets = losses.dmlac_value_targets(
            state.policy.target_params, state.transition.params, state.reward.params,
            state.value.params if original else state.value.target_params, b.obs, c.discount, c.lam,
            1 if original else c.n_step, policy_apply=apply["policy"],
            transition_apply=apply["transition"], reward_apply=apply["reward"], value_apply=apply["value"])
        _, td_error = losses.value_loss(state.value.params, b.obs, targets, value_apply=apply["value"])
        return jnp.stack([model_err[0], reward_err[0], td_error[0]])

    def update_once(self, state: DMLACState, replay_state: ReplayState,
                    key: chex.PRNGKey) -> tuple[DMLACState, ReplayState, dict[str, jax.Array]]:
        c, nets, opts = self.config, self.networks, self.optimizers
        apply = {name: net.apply for name, net in nets.items()}
        k_model, k_reward, k_value = jax.random.split(key, 3)
        # Each stream is drawn just before its use and rewritten right after it: the streams are
        # independent, and this order lets XLA update every sum tree in place.
        model_sample = self._draw(replay_state, k_model, MODEL_STREAM)

        # Transition model, eq. 4.2.
        b = model_sample.batch
        (model_loss, model_err), grads = jax.value_and_grad(
            partial(losses.transition_model_loss, transition_apply=apply["transition"]), has_aux=True
        )(state.transition.params, b.obs, b.action, b.next_obs, model_sample.weights)
        transition = gradient_step(state.transition, grads, opts["transition"])
        replay_state = self._write_priorities(replay_state, MODEL_STREAM, model_sample.indices, model_err)

        # Reward model, eq. 4.1 (with uniform replay, on Algorithm 1's single minibatch).
        reward_sample = self._draw(replay_state, k_reward, REWARD_STREAM) if self.prioritized else model_sample
        b = reward_sample.batch
        (reward_loss, reward_err), grads = jax.value_and_grad(
            partial(losses.reward_model_loss, reward_apply=apply["reward"]), has_aux=True
        )(state.reward.params, b.obs, b.action, b.reward, reward_sample.weights)
        reward = gradient_step(state.reward, grads, opts["reward"])
        replay_state = self._write_priorities(replay_state, REWARD_STREAM, reward_sample.indices, reward_err)

        value_sample = self._draw(replay_state, k_value, VALUE_STREAM) if self.prioritized else model_sample

        # Policy, ascent of eq. 4.8 through the updated models and the online value function.
        obs = value_sample.batch.obs
        (policy_loss, _), grads = jax.value_and_grad(
            partial(losses.dmlac_policy_loss, policy_apply=apply["policy"],
                    transition_apply=apply["transition"], reward_apply=apply["reward"],
                    value_apply=apply["value"]),
            has_aux=True,
        )(state.policy.params, transition.params, reward.params, state.value.params, obs, c.discount,
          value_sample.weights)
        policy = soft_update(gradient_step(state.policy, grads, opts["policy"]), c.tau)

        # Value, eqs. 4.9-4.11: lambda-returns imagined with the target policy and target value.
        targets = losses.dmlac_value_targets(
            policy.target_params, transition.params, reward.params, state.value.target_params, obs,
            c.discount, c.lam, c.n_step, policy_apply=apply["policy"],
            transition_apply=apply["transition"], reward_apply=apply["reward"],
            value_apply=apply["value"])
        (value_loss, td_error), grads = jax.value_and_grad(
            partial(losses.value_loss, value_apply=apply["value"]), has_aux=True
        )(state.value.params, obs, targets, value_sample.weights)
        value = soft_update(gradient_step(state.value, grads, opts["value"]), c.tau)

        replay_state = self._write_priorities(replay_state, VALUE_STREAM, value_sample.indices, td_error)

        new_state = DMLACState(policy=policy, value=value, transition=transition, reward=reward)
        metrics = {"model_loss": model_loss, "reward_loss": reward_loss, "policy_loss": policy_loss,
                   "value_loss": value_loss, "value_target": jnp.mean(targets)}
        return new_state, replay_state, metrics
