"""SAC, the modern model-free baseline (Haarnoja et al. 2018): a tanh-Gaussian policy, ``N``
critics with targets (the minimum over them in every target and in the actor's objective), and
an entropy temperature tuned towards a target entropy."""

from __future__ import annotations

import dataclasses
from functools import partial

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from dmlac_jax import distributions, losses
from dmlac_jax.agents.common import AgentBase, NetState, adam, gradient_step, init_net, soft_update
from dmlac_jax.networks import CriticEnsemble, GaussianPolicy
from dmlac_jax.replay import ReplayState, Transition

CRITIC_STREAM = 0


@struct.dataclass
class SACState:
    """The policy (no target), the critic ensemble (with targets) and ``log(alpha)``."""

    policy: NetState
    q: NetState
    temperature: NetState  # params: {"log_alpha": []}


@dataclasses.dataclass(frozen=True)
class SAC(AgentBase):
    """SAC for a box action space. One update (one minibatch): every critic towards
    ``r + gamma (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s'))``, ``a' ~ pi(s')``;
    the actor by descent of ``alpha log pi(a|s) - min_i Q_i(s, a)`` through the updated critics;
    ``log(alpha)`` by descent of ``-log(alpha) (log pi + H_target)``; then the critic targets
    (eq. 3.13). Prioritized replay uses one stream, the TD error against the mean of the critics."""

    num_streams = 1
    td_stream = CRITIC_STREAM
    stores_absorbing = False  # its critic target masks terminal states

    @property
    def networks(self) -> dict[str, nn.Module]:
        c = self.config
        return {
            "policy": GaussianPolicy(tuple(c.policy_hidden), len(self.action_low), tuple(c.log_std_bounds),
                                     c.policy_activation or c.activation, c.bias_init),
            "q": CriticEnsemble(c.num_critics, c.embed_dim, tuple(c.sa_hidden), c.embedding, c.activation,
                                c.bias_init, c.layer_norm),
        }

    @property
    def optimizers(self) -> dict[str, optax.GradientTransformation]:
        c = self.config
        return {"policy": adam(c.policy_lr, c.grad_clip), "q": adam(c.critic_lr, c.grad_clip),
                "temperature": adam(c.alpha_lr)}

    def policy_sample(self, params, obs: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(action [..., A], log pi(action|obs) [...])``, reparameterised."""
        mean, log_std = self.networks["policy"].apply(params, obs)
        return distributions.sample(key, mean, log_std, *self.action_bounds)

    def init(self, key: chex.PRNGKey) -> SACState:
        nets, opts = self.networks, self.optimizers
        s, a = self._example_inputs()
        k_pi, k_q = jax.random.split(key)
        log_alpha = {"log_alpha": self.initial_log_temperature}
        return SACState(
            policy=init_net(nets["policy"], k_pi, opts["policy"], s, target=False),
            q=init_net(nets["q"], k_q, opts["q"], s, a, target=True),
            temperature=NetState(params=log_alpha, target_params=None,
                                 opt_state=opts["temperature"].init(log_alpha)))

    def act(self, state: SACState, obs: jax.Array) -> jax.Array:
        """The deterministic (evaluation) action ``squash(mean(s))``."""
        mean, _ = self.networks["policy"].apply(state.policy.params, obs)
        return distributions.mode(mean, *self.action_bounds)

    def behaviour_action(self, state: SACState, obs: jax.Array, key: jax.Array) -> jax.Array:
        """A sample of the policy: SAC explores by its own stochasticity."""
        return self.policy_sample(state.policy.params, obs, jax.random.fold_in(key, 1))[0]

    def transition_errors(self, state: SACState, transition: Transition) -> jax.Array:
        """``[1]``: the TD error of one transition for its priority, with the policy's
        deterministic action at ``s'`` and no entropy term (no random draw)."""
        q_apply = self.networks["q"].apply
        b = jax.tree.map(lambda x: jnp.asarray(x)[None], transition)

        def mode_action(params, obs, key):  # the mode, at log-probability 0: no entropy term
            return self.act(state, obs), jnp.zeros(obs.shape[:-1], jnp.float32)

        targets = losses.sac_critic_targets(
            None, state.q.target_params, jnp.float32(0.0), b.reward, b.next_obs, b.terminated,
            self.config.discount, None, policy_sample=mode_action, q_apply=q_apply)
        _, td_error = losses.sac_critic_loss(state.q.params, b.obs, b.action, targets, q_apply=q_apply)
        return td_error

    def update_once(self, state: SACState, replay_state: ReplayState,
                    key: chex.PRNGKey) -> tuple[SACState, ReplayState, dict[str, jax.Array]]:
        c, opts = self.config, self.optimizers
        q_apply = self.networks["q"].apply
        k_draw, k_target, k_actor = jax.random.split(key, 3)
        sample = self._draw(replay_state, k_draw, CRITIC_STREAM)
        b = sample.batch
        log_alpha = state.temperature.params["log_alpha"]

        targets = losses.sac_critic_targets(
            state.policy.params, state.q.target_params, log_alpha, b.reward, b.next_obs, b.terminated,
            c.discount, k_target, policy_sample=self.policy_sample, q_apply=q_apply)
        (critic_loss, td_error), grads = jax.value_and_grad(
            partial(losses.sac_critic_loss, q_apply=q_apply), has_aux=True
        )(state.q.params, b.obs, b.action, targets, sample.weights)
        q = gradient_step(state.q, grads, opts["q"])

        (actor_loss, log_prob), grads = jax.value_and_grad(
            partial(losses.sac_actor_loss, policy_sample=self.policy_sample, q_apply=q_apply), has_aux=True
        )(state.policy.params, q.params, log_alpha, b.obs, k_actor, sample.weights)
        policy = gradient_step(state.policy, grads, opts["policy"])

        (_, alpha), grads = jax.value_and_grad(
            lambda p: losses.sac_temperature_loss(p["log_alpha"], log_prob, self.target_entropy), has_aux=True
        )(state.temperature.params)
        temperature = gradient_step(state.temperature, grads, opts["temperature"])

        replay_state = self._write_priorities(replay_state, CRITIC_STREAM, sample.indices, td_error)
        new_state = SACState(policy=policy, q=soft_update(q, c.tau), temperature=temperature)
        metrics = {"critic_loss": critic_loss, "policy_loss": actor_loss, "alpha": alpha,
                   "entropy": -jnp.mean(log_prob), "q_target": jnp.mean(targets)}
        return new_state, replay_state, metrics
