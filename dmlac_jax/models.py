"""The learned model of the model-based agent: an ensemble of ``K`` dynamics networks
(:class:`~dmlac_jax.networks.DynamicsNet`) over normalised inputs and targets.

Each member maps ``(s_n, a_n)`` — the state normalised by running statistics, the action scaled
from its box to ``[-1, 1]`` — to a (Gaussian or deterministic) prediction of the normalised
change ``(s' - s - mu_d) / sigma_d`` and reward ``(r - mu_r) / sigma_r``, and a continuation logit
(``P(not terminated)``). The members' parameters are stacked on a leading ``[K]`` axis and always
evaluated together by one ``vmap`` (never a loop over members).

An imagined step gives every sample of a batch a member drawn at random: the batch (padded to a
multiple of ``K``) is cut into ``K`` equal groups and group ``g`` goes through member
``(g + shift) mod K`` with a random ``shift`` per step. The batch's samples are i.i.d. draws from
the replay, so which group a sample falls in is itself random, and each sample meets a uniformly
random member at every step. This costs one member's evaluation per sample, not ``K``;
``member="mean"`` instead evaluates all members on every sample and averages their means.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from dmlac_jax.envs.termination import known_termination
from dmlac_jax.networks import DynamicsNet


@struct.dataclass
class RunningStats:
    """Running mean and variance (Welford) of ``[D]`` vectors: ``count``, ``mean``, ``m2``."""

    count: jax.Array  # [] f32
    mean: jax.Array  # [D]
    m2: jax.Array  # [D] sum of squared deviations

    @classmethod
    def zeros(cls, dim: int) -> "RunningStats":
        return cls(count=jnp.zeros((), jnp.float32), mean=jnp.zeros((dim,), jnp.float32),
                   m2=jnp.zeros((dim,), jnp.float32))

    def update(self, x: jax.Array) -> "RunningStats":
        """Add one sample ``x [D]``."""
        count = self.count + 1.0
        delta = x - self.mean
        mean = self.mean + delta / count
        return RunningStats(count=count, mean=mean, m2=self.m2 + delta * (x - mean))

    @property
    def std(self) -> jax.Array:
        """``[D]``: the population standard deviation, floored at 1e-4 (and 1 before two samples)."""
        var = self.m2 / jnp.maximum(self.count, 1.0)
        return jnp.where(self.count >= 2, jnp.sqrt(jnp.maximum(var, 1e-8)), 1.0)

    def standardize(self, x: jax.Array) -> jax.Array:
        """``(x - mean) / std`` for ``x [..., D]``."""
        return (x - self.mean) / self.std


@struct.dataclass
class Normalizer:
    """The statistics the model's inputs and targets are normalised by: states ``[S]``,
    state changes ``[S]`` and rewards ``[1]``."""

    obs: RunningStats
    delta: RunningStats
    reward: RunningStats

    @classmethod
    def zeros(cls, obs_dim: int) -> "Normalizer":
        return cls(RunningStats.zeros(obs_dim), RunningStats.zeros(obs_dim), RunningStats.zeros(1))

    def update(self, obs: jax.Array, reward: jax.Array, next_obs: jax.Array) -> "Normalizer":
        """Add one transition (unbatched)."""
        return Normalizer(self.obs.update(obs), self.delta.update(next_obs - obs),
                          self.reward.update(jnp.reshape(reward, (1,))))


@struct.dataclass
class ModelState:
    """The ensemble's stacked parameters ``[K, ...]``, their optimiser state and the normaliser."""

    params: Any
    opt_state: Any
    normalizer: Normalizer


@dataclasses.dataclass(frozen=True)
class ModelEnsemble:
    """``K`` dynamics members for observations ``[obs_dim]`` and actions in ``[action_low, action_high]``.

    ``normalize=False`` feeds raw states and fits raw changes and rewards (the statistics are still
    kept; actions are always scaled to [-1, 1]). ``member``: ``"random"`` (a random member per sample
    and step) or ``"mean"`` (the members' mixture: the mean of their means, their mean variance plus
    the variance of their means, the mean of their continuation probabilities).
    ``termination_env``: the env whose known termination rule
    (:func:`~dmlac_jax.envs.termination.known_termination`, on observations scaled by ``obs_scale``)
    gives an imagined step's continuation ``1 - terminated(next_obs)``; None: the learned
    continuation (``learned_termination``) or 1. ``disagreement_bonus`` (beta > 0): every imagined
    reward gains ``beta * mean_i std_k mu_ki``, the members' spread of their predicted changes
    (:meth:`disagreement`; optimism where the data is thin); every member is then evaluated on
    every sample and the random member drawn per sample from their outputs. ``dropout``: the rate
    of dropout on every member's hidden layers while it is fitted (:meth:`apply_members` with a
    ``dropout_key``, DHMBPO's regulariser); imagination and planning use the full networks."""

    obs_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    size: int = 5
    hidden: tuple[int, ...] = (200, 200, 200)
    activation: str = "silu"
    layer_norm: bool = False
    gaussian: bool = True
    log_var_bounds: tuple[float, float] = (-10.0, 0.5)
    normalize: bool = True
    member: str = "random"
    learned_termination: bool = True
    termination_env: str | None = None
    obs_scale: tuple[float, ...] | None = None
    disagreement_bonus: float = 0.0
    dropout: float = 0.0

    @property
    def net(self) -> DynamicsNet:
        return DynamicsNet(self.obs_dim, tuple(self.hidden), self.activation, self.layer_norm, self.gaussian,
                           tuple(self.log_var_bounds), self.dropout)

    def init_params(self, key: chex.PRNGKey) -> Any:
        """``[K, ...]`` parameters, each member from its own key."""
        s = jnp.zeros((self.obs_dim,), jnp.float32)
        a = jnp.zeros((len(self.action_low),), jnp.float32)
        return jax.vmap(lambda k: self.net.init(k, s, a))(jax.random.split(key, self.size))

    # ------------------------------------------------------------------ normalisation

    def inputs(self, normalizer: Normalizer, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The network's inputs for ``obs [..., S]`` and ``action [..., A]``."""
        low = jnp.asarray(self.action_low, jnp.float32)
        high = jnp.asarray(self.action_high, jnp.float32)
        a_n = (action - 0.5 * (high + low)) / (0.5 * (high - low))
        if not self.normalize:
            return obs, a_n
        return normalizer.obs.standardize(obs), a_n

    def targets(self, normalizer: Normalizer, obs: jax.Array, reward: jax.Array,
                next_obs: jax.Array) -> jax.Array:
        """``[..., S + 1]``: the (normalised) change ``s' - s`` and reward the members fit."""
        delta, r = next_obs - obs, reward[..., None]
        if self.normalize:
            delta = normalizer.delta.standardize(delta)
            r = normalizer.reward.standardize(r)
        return jnp.concatenate([delta, r], axis=-1)

    def decode(self, normalizer: Normalizer, obs: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(next_obs [..., S], reward [...])`` from a prediction ``y [..., S + 1]`` of :meth:`targets`."""
        delta, r = y[..., :-1], y[..., -1]
        if self.normalize:
            delta = delta * normalizer.delta.std + normalizer.delta.mean
            r = r * normalizer.reward.std[0] + normalizer.reward.mean[0]
        return obs + delta, r

    # ------------------------------------------------------------------ evaluation

    def apply_members(self, params: Any, normalizer: Normalizer, obs: jax.Array, action: jax.Array,
                      dropout_key: chex.PRNGKey | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Member ``k`` on its own inputs ``obs [K, N, S]``, ``action [K, N, A]``:
        ``(mean [K, N, S+1], log_var [K, N, S+1], logit [K, N])`` in normalised units. With a
        ``dropout_key`` (and ``dropout > 0``) each member drops units with its own masks, drawn
        anew for every sample."""
        chex.assert_rank([obs, action], 3)
        s_n, a_n = self.inputs(normalizer, obs, action)
        if dropout_key is None or not self.dropout:
            return jax.vmap(self.net.apply)(params, s_n, a_n)
        dropped = lambda p, s, a, k: self.net.apply(p, s, a, False, rngs={"dropout": k})  # noqa: E731
        return jax.vmap(dropped)(params, s_n, a_n, jax.random.split(dropout_key, self.size))

    def apply_every_member(self, params: Any, normalizer: Normalizer, obs: jax.Array,
                           action: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Every member on the same batch ``obs [N, S]``, ``action [N, A]``: :meth:`apply_members`'
        ``(mean [K, N, S+1], log_var [K, N, S+1], logit [K, N])``."""
        tiled = lambda x: jnp.broadcast_to(x, (self.size,) + x.shape)  # noqa: E731
        return self.apply_members(params, normalizer, tiled(obs), tiled(action))

    def step(self, params: Any, normalizer: Normalizer, obs: jax.Array, action: jax.Array,
             key: chex.PRNGKey) -> tuple[jax.Array, jax.Array, jax.Array]:
        """One imagined step for a batch ``obs [B, S]``, ``action [B, A]``:
        ``(next_obs [B, S], reward [B], continuation [B])``. A Gaussian member's prediction is a
        reparameterised sample ``mean + exp(log_var / 2) eps``, so gradients flow through it;
        ``continuation`` is the predicted ``P(not terminated)``, ``1 - terminated(next_obs)`` by a
        known rule, or 1 (``termination="none"``)."""
        chex.assert_rank([obs, action], 2)
        k_member, k_noise = jax.random.split(key)
        if self.member == "mean" or self.disagreement_bonus:
            means, log_vars, logits = self.apply_every_member(params, normalizer, obs, action)
        if self.member == "mean":  # the members' mixture: its mean, variance and continuation
            mean = jnp.mean(means, axis=0)
            var = jnp.mean(jnp.exp(log_vars), axis=0) + jnp.var(means, axis=0)
            log_var, p_continue = jnp.log(var), jnp.mean(jax.nn.sigmoid(logits), axis=0)
        elif self.disagreement_bonus:  # one random member per sample, from the members' outputs
            member = jax.random.randint(k_member, obs.shape[:1], 0, self.size)
            pick = lambda x: jnp.take_along_axis(x, member.reshape((1, -1) + (1,) * (x.ndim - 2)), 0)[0]  # noqa: E731
            mean, log_var, p_continue = pick(means), pick(log_vars), jax.nn.sigmoid(pick(logits))
        else:
            mean, log_var, logit = self._random_members(params, normalizer, obs, action, k_member)
            p_continue = jax.nn.sigmoid(logit)
        y = mean + jnp.exp(0.5 * log_var) * jax.random.normal(k_noise, mean.shape) if self.gaussian else mean
        next_obs, reward = self.decode(normalizer, obs, y)
        if self.disagreement_bonus:
            reward = reward + self.disagreement_bonus * self.disagreement(means)
        return next_obs, reward, self.continuation(next_obs, p_continue)

    def member_step(self, params: Any, normalizer: Normalizer, obs: jax.Array,
                    action: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Member ``k``'s mean prediction on its own rows ``obs [K, N, S]``, ``action [K, N, A]``,
        without noise or optimism bonus: ``(next_obs [K, N, S], reward [K, N], continuation
        [K, N])``, the continuation its own ``P(not terminated)`` (or the known rule, or 1)."""
        means, _, logits = self.apply_members(params, normalizer, obs, action)
        next_obs, reward = self.decode(normalizer, obs, means)
        return next_obs, reward, self.continuation(next_obs, jax.nn.sigmoid(logits))

    def continuation(self, next_obs: jax.Array, p_continue: jax.Array) -> jax.Array:
        """``[...]``: ``1 - terminated(next_obs)`` by the known rule (``termination="known"``), the
        predicted ``p_continue`` (``"learned"``), or 1 (``"none"``)."""
        if self.termination_env is not None:
            terminated = known_termination(self.termination_env, self.obs_scale)(next_obs)
            return 1.0 - terminated.astype(next_obs.dtype)
        return p_continue if self.learned_termination else jnp.ones_like(p_continue)

    @staticmethod
    def disagreement(means: jax.Array) -> jax.Array:
        """``[N]``: the members' spread ``mean_i std_k mu_ki`` of their predicted changes ``means
        [K, N, S+1]`` in the model's units (normalised with ``normalize``; the reward column left
        out). The std is ``sqrt(var + 1e-12)``: finite gradients where the members agree."""
        return jnp.mean(jnp.sqrt(jnp.var(means[..., :-1], axis=0) + 1e-12), axis=-1)

    def bonus(self, params: Any, normalizer: Normalizer, obs: jax.Array, action: jax.Array) -> jax.Array:
        """``[B]``: ``disagreement_bonus`` times the members' :meth:`disagreement` at ``obs [B, S]``,
        ``action [B, A]`` (every member on every sample): the optimism a real transition's reward
        gains in the critics' targets, as :meth:`step` adds it to imagined rewards."""
        means, _, _ = self.apply_every_member(params, normalizer, obs, action)
        return self.disagreement_bonus * self.disagreement(means)

    def _random_members(self, params, normalizer, obs, action, key):
        b, k = obs.shape[0], self.size
        per_member = math.ceil(b / k)
        pad = per_member * k - b
        x = jnp.concatenate([obs, action], axis=-1)
        x = jnp.concatenate([x, jnp.resize(x, (pad, x.shape[-1]))], axis=0) if pad else x  # wraps if pad > b
        # Group g of the batch goes through member (g + shift) mod K: the groups are cut from
        # i.i.d. replay draws, so a random shift per step gives each sample a random member.
        shift = jax.random.randint(key, (), 0, k)
        grouped = jnp.roll(x.reshape(k, per_member, -1), shift, axis=0)
        s, a = grouped[..., :self.obs_dim], grouped[..., self.obs_dim:]
        outs = self.apply_members(params, normalizer, s, a)
        return tuple(jnp.roll(o, -shift, axis=0).reshape((per_member * k,) + o.shape[2:])[:b] for o in outs)
