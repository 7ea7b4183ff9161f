"""The model-based actor-critic (``algo="mbac"``): DMLAC generalised where the thesis' conclusion
points — stochastic models and policies — with the ingredients of its descendants (SAC-SVG(H),
MAAC, DHMBPO): an ensemble of Gaussian models over normalised inputs and deltas with a learned
continuation, a tanh-Gaussian (or deterministic) policy trained by the H-step pathwise objective
through the model, and an ensemble of V or Q (optionally with LayerNorm) whose targets are
lambda-returns imagined in the model. With ``ensemble_size=1``, a deterministic model and policy,
``termination="none"``, ``horizon=1`` and ``value_kind="v"`` its actor objective is eq. 4.8
(``tests/test_mbac.py``)."""

from __future__ import annotations

import dataclasses
from functools import partial

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from dmlac_jax import distributions, losses, planning
from dmlac_jax.agents.common import (AgentBase, NetState, adam, clip_members, gradient_step, init_net, scan_updates,
                                     soft_update)
from dmlac_jax.models import ModelEnsemble, ModelState, Normalizer
from dmlac_jax.networks import CriticEnsemble, GaussianPolicy, Policy, ValueEnsemble
from dmlac_jax.replay import ReplayState, Transition


@struct.dataclass
class MBACState:
    """Policy (no target), the critic ensemble (with targets), ``log(alpha)``, the model ensemble
    (with its normalisation statistics) and the count of updates so far (for resets)."""

    policy: NetState
    critic: NetState
    temperature: NetState  # params: {"log_alpha": []}
    model: ModelState
    updates: jax.Array  # [] i32


@dataclasses.dataclass(frozen=True)
class MBAC(AgentBase):
    """One update, on uniform minibatches (with ``branch_steps`` the actor starts from branched
    states, and with ``critic_imagined_fraction`` a share of the critics' rows is imagined from
    them, :meth:`with_imagined_rows`):

    1. every model member on its own minibatch (``[K, B]`` draws, ``model_updates`` times, with
       ``model_dropout`` on its hidden layers): the Gaussian NLL (or squared error) of the
       normalised change and reward, plus the continuation's cross-entropy (with
       ``model_fit="every_step"`` once per environment step instead, :meth:`update`);
    2. the critics towards targets imagined with the updated model (``n_step``, ``lam``): for Q,
       ``r + gamma (1 - d) G^lam(s')``; for V, ``R~^lam(s)`` (eqs. 4.9-4.10 with soft rewards and
       continuation), each bootstrapped by the min (or mean) of a random pair of target critics;
       with ``critic_path_states`` also at the first imagined pairs of the Q targets' rollout
       (:func:`~dmlac_jax.losses.imagined_q_path_targets`);
    3. the policy by descent of the negated H-step pathwise objective
       (:func:`~dmlac_jax.losses.pathwise_actor_loss`), bootstrapped by the mean of the critics;
    4. the temperature towards the target entropy (Gaussian policy); the critics' targets (eq. 3.13);
       every ``reset_every`` updates, fresh policy, critics and temperature (the model is kept).
    """

    num_streams = 1
    td_stream = 0
    stores_absorbing = False  # the continuation model masks imagined terminal states

    @property
    def model(self) -> ModelEnsemble:
        c = self.config
        return ModelEnsemble(self.obs_dim, self.action_low, self.action_high, size=c.ensemble_size,
                             hidden=tuple(c.model_hidden), activation=c.model_activation, layer_norm=c.layer_norm,
                             gaussian=c.model_kind == "gaussian", log_var_bounds=tuple(c.model_log_var_bounds),
                             normalize=c.normalize, member=c.model_member,
                             learned_termination=c.termination == "learned",
                             termination_env=c.env if c.termination == "known" else None, obs_scale=c.obs_scale,
                             disagreement_bonus=c.disagreement_bonus, dropout=c.model_dropout)

    @property
    def networks(self) -> dict[str, nn.Module]:
        c = self.config
        act = c.policy_activation or c.activation
        if c.policy_kind == "gaussian":
            policy = GaussianPolicy(tuple(c.policy_hidden), len(self.action_low), tuple(c.log_std_bounds), act,
                                    c.bias_init)
        else:
            policy = Policy(tuple(c.policy_hidden), self.action_low, self.action_high, "tanh", act, c.bias_init)
        if c.value_kind == "q":
            critic = CriticEnsemble(c.num_critics, c.embed_dim, tuple(c.sa_hidden), c.embedding, c.activation,
                                    c.bias_init, c.layer_norm)
        else:
            critic = ValueEnsemble(c.num_critics, tuple(c.value_hidden), c.activation, c.bias_init, c.layer_norm)
        return {"policy": policy, "critic": critic}

    @property
    def optimizers(self) -> dict[str, optax.GradientTransformation]:
        c = self.config
        # The ensembles' gradients are clipped member by member (clip_members) before Adam.
        return {"policy": adam(c.policy_lr, c.grad_clip), "critic": adam(c.critic_lr),
                "model": adam(c.model_lr), "temperature": adam(c.alpha_lr)}

    @property
    def stochastic(self) -> bool:
        return self.config.policy_kind == "gaussian"

    # ------------------------------------------------------------------ state

    def _init_learners(self, key: chex.PRNGKey) -> tuple[NetState, NetState, NetState]:
        nets, opts = self.networks, self.optimizers
        s, a = self._example_inputs()
        k_pi, k_critic = jax.random.split(key)
        critic_inputs = (s, a) if self.config.value_kind == "q" else (s,)
        log_alpha = {"log_alpha": self.initial_log_temperature}
        return (init_net(nets["policy"], k_pi, opts["policy"], s, target=False),
                init_net(nets["critic"], k_critic, opts["critic"], *critic_inputs, target=True),
                NetState(params=log_alpha, target_params=None, opt_state=opts["temperature"].init(log_alpha)))

    def init(self, key: chex.PRNGKey) -> MBACState:
        k_learners, k_model = jax.random.split(key)
        policy, critic, temperature = self._init_learners(k_learners)
        params = self.model.init_params(k_model)
        model = ModelState(params=params, opt_state=self.optimizers["model"].init(params),
                           normalizer=Normalizer.zeros(self.obs_dim))
        return MBACState(policy=policy, critic=critic, temperature=temperature, model=model,
                         updates=jnp.zeros((), jnp.int32))

    def observe(self, state: MBACState, transition: Transition) -> MBACState:
        """Add the new transition to the model's running statistics."""
        normalizer = state.model.normalizer.update(transition.obs, transition.reward, transition.next_obs)
        return state.replace(model=state.model.replace(normalizer=normalizer))

    # ------------------------------------------------------------------ acting

    def network_inputs(self, normalizer: Normalizer, obs: jax.Array) -> jax.Array:
        """``[..., S]``: the states as the policy and critics see them: ``(s - mean) / std`` by the
        model's running state statistics with ``normalize_actor_critic``, ``obs`` as it is without."""
        if not self.config.normalize_actor_critic:
            return obs
        return normalizer.obs.standardize(obs)

    def policy_sample(self, normalizer: Normalizer, params, obs: jax.Array,
                      key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(action [..., A], log pi(action|obs) [...])``: a reparameterised sample of the
        tanh-Gaussian policy, or the deterministic policy's action at log-probability 0."""
        obs = self.network_inputs(normalizer, obs)
        if not self.stochastic:
            action = self.networks["policy"].apply(params, obs)
            return action, jnp.zeros(action.shape[:-1], action.dtype)
        mean, log_std = self.networks["policy"].apply(params, obs)
        return distributions.sample(key, mean, log_std, *self.action_bounds)

    def act(self, state: MBACState, obs: jax.Array) -> jax.Array:
        """The deterministic (evaluation) action: the policy's (:meth:`policy_action`), or with
        ``plan_horizon > 0`` the planner's (:meth:`planned_action`)."""
        if self.config.plan_horizon:
            return self.planned_action(state, obs)
        return self.policy_action(state, obs)

    def policy_action(self, state: MBACState, obs: jax.Array) -> jax.Array:
        """The policy's deterministic action ``squash(mean(s))``, or ``mu(s)``, for ``obs [..., S]``."""
        obs = self.network_inputs(state.model.normalizer, obs)
        if not self.stochastic:
            return self.networks["policy"].apply(state.policy.params, obs)
        mean, _ = self.networks["policy"].apply(state.policy.params, obs)
        return distributions.mode(mean, *self.action_bounds)

    def planned_action(self, state: MBACState, obs: jax.Array) -> jax.Array:
        """``[..., A]``: the best of ``plan_candidates`` first actions, each held ``plan_hold`` steps and
        then followed by the policy for the rest of ``plan_horizon`` steps through every model
        member's mean prediction, bootstrapped by the mean of the critics
        (:func:`~dmlac_jax.planning.rollout_action`). The candidates besides
        the policy's action are drawn from a fixed key (with ``plan_bounds``, two of them are the
        action box's corners): the action is a deterministic function of
        ``obs``. Each of ``obs [..., S]`` is planned for on its own."""
        c = self.config
        params = jax.lax.stop_gradient(state.model.params)
        normalizer = state.model.normalizer
        policy = partial(self.policy_action, state)

        def terminal_value(states):
            actions = policy(states) if c.value_kind == "q" else None
            return jnp.mean(self.critic_values(state.critic.params, normalizer, states, actions), axis=0)

        low, high = self.action_bounds
        search = partial(planning.rollout_action, key=jax.random.key(c.seed), low=low, high=high,
                         horizon=c.plan_horizon, candidates=c.plan_candidates, discount=c.discount,
                         members=c.ensemble_size, hold=c.plan_hold, bounds=c.plan_bounds, policy=policy,
                         terminal_value=terminal_value,
                         member_step=partial(self.model.member_step, params, normalizer))
        flat = obs.reshape((-1, obs.shape[-1]))
        return jax.vmap(search)(flat).reshape(obs.shape[:-1] + (len(low),))

    def behaviour_action(self, state: MBACState, obs: jax.Array, key: jax.Array) -> jax.Array:
        """A sample of a Gaussian policy; the deterministic policy's action (then exploration)."""
        return self.policy_sample(state.model.normalizer, state.policy.params, obs, jax.random.fold_in(key, 1))[0]

    def transition_errors(self, state: MBACState, transition: Transition) -> jax.Array:
        raise NotImplementedError("mbac uses uniform replay (Config.replay), so it has no priorities")

    # ------------------------------------------------------------------ learning

    def value_scale(self, normalizer: Normalizer) -> tuple[jax.Array, jax.Array] | None:
        """``(center, width)`` the critics' network outputs are mapped by (``critic_scale="reward"``):
        ``mu_r / (1 - gamma)`` and ``sigma_r / (1 - gamma)`` from the running reward statistics;
        ``None`` (the outputs are the values) for ``"none"``."""
        if self.config.critic_scale == "none":
            return None
        horizon = 1.0 / (1.0 - self.config.discount)
        return normalizer.reward.mean[0] * horizon, normalizer.reward.std[0] * horizon

    def critic_values(self, params, normalizer: Normalizer, obs: jax.Array, action: jax.Array | None) -> jax.Array:
        """``[N, ...]``: every critic member's ``Q(s, a)`` or ``V(s)`` of the states ``obs [..., S]``
        (:meth:`network_inputs`): its network's output, or ``center + width * output`` by the
        :meth:`value_scale` of ``normalizer``."""
        apply, obs = self.networks["critic"].apply, self.network_inputs(normalizer, obs)
        out = apply(params, obs, action) if self.config.value_kind == "q" else apply(params, obs)
        scale = self.value_scale(normalizer)
        if scale is None:
            return out
        center, width = scale
        return center + width * out

    def pair_value(self, values: jax.Array, key: jax.Array) -> jax.Array:
        """The min (or mean, ``critic_target``) over a random pair of the members ``[N, ...]``."""
        n = values.shape[0]
        if n == 1:
            return values[0]
        pair = values[jax.random.permutation(key, n)[:2]]
        return jnp.min(pair, axis=0) if self.config.critic_target == "min" else jnp.mean(pair, axis=0)

    def model_step(self, model: ModelState):
        """``(obs, action, key) -> (next_obs, reward, continuation)`` through the (fixed) ensemble."""
        params = jax.lax.stop_gradient(model.params)
        return partial(self.model.step, params, model.normalizer)

    def with_imagined_rows(self, batch: Transition, starts: jax.Array, model_step, policy_sample,
                           key: jax.Array) -> Transition:
        """``batch [B]`` with its first ``m = round(critic_imagined_fraction * B)`` rows imagined:
        ``a~ ~ pi(s~)`` at ``starts[:m]``, ``(s~', r~, c~)`` from the model, ``terminated = 1 - c~``
        (a probability under a learned continuation). ``terminated`` becomes float32. Constant."""
        m = round(self.config.critic_imagined_fraction * batch.obs.shape[0])
        chex.assert_equal_shape([batch.obs, starts])
        k_pi, k_model = jax.random.split(key)
        obs = starts[:m]
        action, _ = policy_sample(obs, k_pi)
        next_obs, reward, continuation = model_step(obs, action, k_model)
        imagined = jax.lax.stop_gradient(Transition(obs, action, reward, next_obs, 1.0 - continuation))
        real = batch._replace(terminated=batch.terminated.astype(jnp.float32))
        return jax.tree.map(lambda x, y: jnp.concatenate([x, y[m:]]), imagined, real)

    def _model_update(self, model: ModelState, replay_state: ReplayState, key: jax.Array):
        """``model_updates`` gradient steps of the ensemble, each on fresh ``[K, B]`` draws; the
        metrics are the last step's."""
        if self.config.model_updates == 1:  # the key used as it is: runs without the option unchanged
            return self._model_gradient_step(model, replay_state, key)

        def step(model, k):
            return self._model_gradient_step(model, replay_state, k)

        model, metrics = jax.lax.scan(step, model, jax.random.split(key, self.config.model_updates))
        return model, jax.tree.map(lambda x: x[-1], metrics)

    def _model_gradient_step(self, model: ModelState, replay_state: ReplayState, key: jax.Array):
        c, ensemble = self.config, self.model
        k_dropout = None
        if c.model_dropout:  # only then is the key split: runs without dropout keep their draws
            key, k_dropout = jax.random.split(key)
        b = self.replay_buffer.sample_uniform(replay_state, key, (c.ensemble_size, c.batch_size)).batch  # [K, B, ...]
        targets = ensemble.targets(model.normalizer, b.obs, b.reward, b.next_obs)
        continues = 1.0 - b.terminated.astype(jnp.float32)
        member_apply = lambda p: ensemble.apply_members(p, model.normalizer, b.obs, b.action, k_dropout)  # noqa: E731
        (loss, mse), grads = jax.value_and_grad(
            partial(losses.model_ensemble_loss, member_apply=member_apply, gaussian=ensemble.gaussian,
                    learned_termination=ensemble.learned_termination), has_aux=True
        )(model.params, targets, continues)
        grads = clip_members(grads, c.grad_clip)
        updates, opt_state = self.optimizers["model"].update(grads, model.opt_state, model.params)
        model = model.replace(params=optax.apply_updates(model.params, updates), opt_state=opt_state)
        return model, {"model_loss": loss, "model_mse": jnp.mean(mse)}

    def update(self, state: MBACState, replay_state: ReplayState,
               key: chex.PRNGKey) -> tuple[MBACState, ReplayState, dict[str, jax.Array]]:
        """``updates_per_step`` (U) fused updates. With ``model_fit="every_step"`` the ensemble's
        ``model_updates`` gradient steps run once, before the U updates of the policy, critics and
        temperature (which then leave the model as it is), so U scales those alone."""
        if self.config.model_fit == "every_update":
            return super().update(state, replay_state, key)
        k_model, k_updates = jax.random.split(key)
        model, model_metrics = self._model_update(state.model, replay_state, k_model)
        state, replay_state, metrics = scan_updates(partial(self.update_once, fit_model=False), state.replace(model=model),
                                                    replay_state, k_updates, self.config.updates_per_step)
        return state, replay_state, {**model_metrics, **metrics}

    def update_once(self, state: MBACState, replay_state: ReplayState, key: chex.PRNGKey,
                    fit_model: bool = True) -> tuple[MBACState, ReplayState, dict[str, jax.Array]]:
        """One update (the class's docstring); ``fit_model=False`` skips step 1, the model as it is."""
        c, opts = self.config, self.optimizers
        k_model, k_draw, k_target, k_pair, k_actor, k_reset = jax.random.split(key, 6)
        if fit_model:
            model, metrics = self._model_update(state.model, replay_state, k_model)
        else:
            model, metrics = state.model, {}
        model_step = self.model_step(model)

        b = self.replay_buffer.sample_uniform(replay_state, k_draw, c.batch_size).batch
        log_alpha = state.temperature.params["log_alpha"]
        alpha = jnp.exp(log_alpha) if self.stochastic else jnp.float32(0.0)
        current_policy = partial(self.policy_sample, model.normalizer, state.policy.params)
        target_critic = partial(self.critic_values, state.critic.target_params, model.normalizer)
        # Off by default (branch_steps=0, critic_imagined_fraction=0): the replay's draws as they are,
        # and no extra key is drawn, so runs without them are unchanged.
        starts = b.obs  # the actor's start states
        if c.branch_steps:
            starts = losses.branched_states(b.obs, c.branch_steps, jax.random.fold_in(key, 7),
                                            policy_sample=current_policy, model_step=model_step,
                                            unroll=c.unroll_imagination)
        if c.value_kind == "q" and c.disagreement_bonus:
            # The real transitions' optimism, as the imagined rewards carry it.
            bonus = self.model.bonus(jax.lax.stop_gradient(model.params), model.normalizer, b.obs, b.action)
            b = b._replace(reward=b.reward + bonus)
        if c.critic_imagined_fraction:
            b = self.with_imagined_rows(b, starts, model_step, current_policy, jax.random.fold_in(key, 8))
        truncated = c.lambda_weights == "truncated"
        critic_rows = None  # (obs, actions, targets, weights) the critics regress; None: the batch's own
        if c.value_kind == "q" and c.critic_path_states:
            targets, path = losses.imagined_q_path_targets(
                b.reward, b.next_obs, b.terminated, c.n_step, c.critic_path_states, c.lam, alpha, c.discount,
                k_target, policy_sample=current_policy, model_step=model_step, unroll=c.unroll_imagination,
                bootstrap_q=lambda s, a: self.pair_value(target_critic(s, a), k_pair), truncated=truncated)
            # The critics regress the real rows and the imagined pairs of the targets' rollout alike.
            flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731  [k, B, ...] -> [k B, ...]
            critic_rows = (jnp.concatenate([b.obs, flat(path["obs"])]),
                           jnp.concatenate([b.action, flat(path["action"])]),
                           jnp.concatenate([targets, flat(path["target"])]),
                           jnp.concatenate([jnp.ones_like(targets), flat(path["weight"])]))
        elif c.value_kind == "q":
            targets = losses.imagined_q_targets(
                b.reward, b.next_obs, b.terminated, c.n_step, c.lam, alpha, c.discount, k_target,
                policy_sample=current_policy, model_step=model_step, unroll=c.unroll_imagination,
                bootstrap_q=lambda s, a: self.pair_value(target_critic(s, a), k_pair),
                truncated=truncated)
        else:
            targets = losses.imagined_value_targets(
                b.obs, c.n_step, c.lam, alpha, c.discount, k_target, policy_sample=current_policy,
                model_step=model_step, unroll=c.unroll_imagination,
                bootstrap_value=lambda s: self.pair_value(target_critic(s, None), k_pair),
                truncated=truncated)
        critic_obs, critic_actions, critic_targets, critic_weights = critic_rows or (b.obs, b.action, targets, None)
        (critic_loss, _), grads = jax.value_and_grad(losses.ensemble_regression_loss, has_aux=True)(
            state.critic.params, lambda p: self.critic_values(p, model.normalizer, critic_obs, critic_actions),
            critic_targets, critic_weights)
        critic = gradient_step(state.critic, clip_members(grads, c.grad_clip), opts["critic"])

        fixed_critic = jax.lax.stop_gradient(critic.params)

        def terminal_value(states, actions, log_probs):
            values = jnp.mean(self.critic_values(fixed_critic, model.normalizer, states, actions), axis=0)
            return values - alpha * log_probs if c.value_kind == "q" else values

        (policy_loss, (objective, log_prob)), grads = jax.value_and_grad(
            partial(losses.pathwise_actor_loss, policy_sample=partial(self.policy_sample, model.normalizer),
                    model_step=model_step,
                    terminal_value=terminal_value, unroll=c.unroll_imagination), has_aux=True
        )(state.policy.params, starts, jax.lax.stop_gradient(alpha), c.discount, c.horizon, k_actor, c.actor_lambda)
        policy = gradient_step(state.policy, grads, opts["policy"])

        temperature = state.temperature
        if self.stochastic:
            (_, alpha), grads = jax.value_and_grad(
                lambda p: losses.sac_temperature_loss(p["log_alpha"], log_prob, self.target_entropy), has_aux=True
            )(temperature.params)
            temperature = gradient_step(temperature, grads, opts["temperature"])
            metrics["entropy"] = -jnp.mean(log_prob)

        new_state = MBACState(policy=policy, critic=soft_update(critic, c.tau), temperature=temperature,
                              model=model, updates=state.updates + 1)
        if c.reset_every is not None:
            new_state = jax.lax.cond(new_state.updates % c.reset_every == 0,
                                     partial(self._reset, jax.random.fold_in(k_reset, new_state.updates)),
                                     lambda s: s, new_state)
        metrics.update(critic_loss=critic_loss, policy_loss=policy_loss, value_target=jnp.mean(targets),
                       alpha=alpha)
        return new_state, replay_state, metrics

    def _reset(self, key: jax.Array, state: MBACState) -> MBACState:
        """Fresh policy, critics (and targets) and temperature; the model and its statistics kept."""
        policy, critic, temperature = self._init_learners(key)
        return state.replace(policy=policy, critic=critic, temperature=temperature)
