"""Building a run: its environment, agent and exploration (:class:`Components`), the per-seed
keys and initial states, and the checks that reject bad input before anything is compiled."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax.agents import make_agent
from dmlac_jax.config import Config, eval_env_id
from dmlac_jax.envs import GymnasiumEnv, JaxEnv, make_env
from dmlac_jax.exploration import Exploration
from dmlac_jax.replay import example_transition
from dmlac_jax.sweep import Sweep, specialise
from dmlac_jax.training.state import Learner, LoopState, TrainResult


class Components(NamedTuple):
    """The static, hashable pieces a run is made of."""

    config: Config
    agent: Any
    exploration: Exploration


def build_env(config: Config) -> JaxEnv:
    """The pure-JAX (or Brax) environment of ``config.env``."""
    return make_env(config.env, time_limit=config.effective_time_limit, obs_scale=config.obs_scale,
                    reacher_target=config.reacher_target, brax_backend=config.brax_backend)


def build_gym_env(config: Config, seed: int, time_limit: str | None = None) -> GymnasiumEnv:
    """The Gymnasium environment of ``config.env``, seeded ``seed``."""
    return GymnasiumEnv(config.env, seed=seed, time_limit=time_limit or config.effective_time_limit,
                        obs_scale=config.obs_scale, reacher_target=config.reacher_target)


def build_exploration(config: Config, action_low, action_high) -> Exploration:
    """The exploration of ``config`` for actions in ``[action_low, action_high]``."""
    return Exploration(
        action_low=tuple(float(x) for x in np.asarray(action_low).reshape(-1)),
        action_high=tuple(float(x) for x in np.asarray(action_high).reshape(-1)),
        kind=config.effective_exploration, warmup_steps=config.learning_starts, warmup=config.warmup,
        warmup_episodes=config.warmup_episodes, warmup_terminations=config.warmup_terminations,
        epsilon_horizon=config.schedule_horizon, epsilon_degree=config.epsilon_degree,
        step_offset=config.step_offset, ou_theta=config.ou_theta, ou_sigma=config.ou_sigma,
        gaussian_sigma=config.gaussian_sigma)


def make_components(config: Config, obs_dim: int, low, high) -> Components:
    """Agent and exploration of ``config`` for observations ``[obs_dim]`` and actions in ``[low, high]``."""
    agent = make_agent(config, obs_dim, low, high)
    return Components(config=config, agent=agent, exploration=build_exploration(config, low, high))


def with_hypers(parts: Components, hypers: dict[str, Any] | None) -> Components:
    """``parts`` for one member of a hyperparameter sweep: the config, agent and exploration
    rebuilt around the member's (traced) swept values; ``parts`` itself in an ordinary run."""
    if not hypers:
        return parts
    agent = parts.agent
    return make_components(specialise(parts.config, hypers), agent.obs_dim, agent.action_low, agent.action_high)


def seed_offsets(config: Config, sweep: Sweep | None = None) -> np.ndarray:
    """``[num_seeds]``: member ``i`` uses seed ``seed + offsets[i]``; ``i`` itself, except in a
    sweep (``config`` its run config), where it is ``i % seeds_per_point``."""
    members = np.arange(config.num_seeds)
    return members if sweep is None else members % sweep.seeds_per_point(config.num_seeds)


def gym_env_seeds(config: Config, sweep: Sweep | None = None) -> list[int]:
    """``[num_seeds]`` Gymnasium env seeds: ``seed + seed_offsets[i]``, or ``seed`` for every
    member under ``seeding="thesis"`` (every seed's env then draws the same start states)."""
    if config.seeding == "thesis":
        return [config.seed] * config.num_seeds
    return [config.seed + int(i) for i in seed_offsets(config, sweep)]


def seed_keys(config: Config, sweep: Sweep | None = None) -> jax.Array:
    """``[num_seeds]`` keys: ``PRNGKey(seed + i)``, folded with ``step_offset`` when a run continues
    a schedule (a transfer phase), so a second phase never replays the first one's random numbers.
    Seed ``i`` of a run therefore trains exactly as a one-seed run with ``seed = seed + i``
    (in a sweep, ``i`` is the member's :func:`seed_offsets`)."""
    keys = [jax.random.PRNGKey(config.seed + int(i)) for i in seed_offsets(config, sweep)]
    if config.step_offset:
        keys = [jax.random.fold_in(k, config.step_offset) for k in keys]
    return jnp.stack(keys)


_SHARED_BRANCH = 0x7E5  # fold_in tag of the shared keys (any constant no seed key uses)


def shared_keys(config: Config) -> tuple[jax.Array, jax.Array]:
    """``(env_key, explore_key)`` that every seed shares under ``seeding="thesis"``: from
    ``PRNGKey(seed)`` (folded with ``step_offset`` as :func:`seed_keys`), on a branch of its own,
    so they are no seed's initialisation or minibatch keys."""
    base = jax.random.PRNGKey(config.seed)
    if config.step_offset:
        base = jax.random.fold_in(base, config.step_offset)
    env_key, explore_key = jax.random.split(jax.random.fold_in(base, _SHARED_BRANCH))
    return env_key, explore_key


def shared_env_step_key(env_key: jax.Array, t: jax.Array) -> jax.Array:
    """Under ``seeding="thesis"``: the key of the environment's step ``t``, the same for every seed."""
    return jax.random.fold_in(jax.random.fold_in(env_key, 0), t)


def shared_env_reset_key(env_key: jax.Array, episode: jax.Array) -> jax.Array:
    """Under ``seeding="thesis"``: the reset key of episode ``episode >= 1`` (the second episode
    on; :func:`init_loop_state` resets the first), the same for every seed, so every seed's n-th
    episode starts from the same state (as an env seeded once and reset in turn), whenever each
    seed gets there."""
    return jax.random.fold_in(jax.random.fold_in(env_key, 1), episode)


def init_learner(parts: Components, seed_key: jax.Array, agent_state: Any | None = None,
                 hypers: dict[str, jax.Array] | None = None) -> Learner:
    """A fresh learner for one seed; ``agent_state`` (transfer) keeps networks, Adam and targets;
    ``hypers``: a sweep member's swept values (``{field: []}``). Under ``seeding="thesis"`` its
    exploration gets the shared key chain (:func:`shared_keys`)."""
    k_agent, key = jax.random.split(seed_key)
    parts = with_hypers(parts, hypers)
    agent = parts.agent
    if agent_state is None:
        agent_state = agent.init(k_agent)
    replay = agent.replay_buffer.init(example_transition(agent.obs_dim, len(agent.action_low)))
    explore = parts.exploration.init()
    if parts.config.seeding == "thesis":
        explore = explore.replace(key=shared_keys(parts.config)[1])
    return Learner(agent=agent_state, replay=replay, explore=explore, key=key, hypers=dict(hypers or {}))


def init_loop_state(parts: Components, env: JaxEnv, key: jax.Array, agent_state: Any = None,
                    hypers: dict[str, jax.Array] | None = None) -> LoopState:
    """The initial per-seed loop state: a fresh learner and a reset environment (under
    ``seeding="thesis"`` reset, and later stepped, from the shared env key)."""
    k_learner, k_env = jax.random.split(key)
    learner = init_learner(parts, k_learner, agent_state, hypers)
    env_key = None
    if parts.config.seeding == "thesis":
        env_key, k_env = jax.random.split(shared_keys(parts.config)[0])
    env_state, obs = env.reset(k_env)
    return LoopState(learner, env_state, obs, jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32), env_key)


def learner_keys(config: Config, sweep: Sweep | None = None) -> jax.Array:
    """``[num_seeds]`` learner keys, split from :func:`seed_keys` as :func:`init_loop_state` does,
    so the Gymnasium path's learners start exactly as the pure-JAX path's."""
    return jax.vmap(lambda k: jax.random.split(k)[0])(seed_keys(config, sweep))


# ------------------------------------------------------------------------------- validation

# Fields that fix the networks' shapes: an ``init=`` result must agree with the config on them
# (bias_init only matters at initialisation).
ARCH_FIELDS = ("policy_hidden", "value_hidden", "embed_dim", "sa_hidden", "embedding", "activation",
               "policy_activation", "bounding", "predict_delta", "num_critics", "layer_norm", "ensemble_size",
               "model_kind", "model_hidden", "policy_kind", "value_kind")


def validate_env_spec(config: Config, obs_dim: int, low: np.ndarray, high: np.ndarray,
                      init: TrainResult | None) -> None:
    """``ValueError`` for an unbounded action space, or an ``init=`` result that does not fit."""
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"env {config.env!r}: the action space must be bounded, got low={low}, high={high}")
    if init is None:
        return
    if init.obs_dim != obs_dim:
        raise ValueError(f"init= was trained on observations of size {init.obs_dim}, but env "
                         f"{config.env!r} has size {obs_dim}")
    if init.action_low.shape != low.shape:
        raise ValueError(f"init= was trained on actions of size {init.action_low.shape[0]}, but env "
                         f"{config.env!r} has size {low.shape[0]}")
    if init.config.algo != config.algo:
        raise ValueError(f"init= is a {init.config.algo!r} result; config.algo is {config.algo!r}")
    n = jax.tree.leaves(init.agent)[0].shape[0]
    if n != config.num_seeds:
        raise ValueError(f"init= has {n} seeds but config.num_seeds={config.num_seeds}")
    init_arch = {f: getattr(init.config, f) for f in ARCH_FIELDS}
    arch = {f: getattr(config, f) for f in ARCH_FIELDS}
    if init_arch != arch:
        raise ValueError(f"init= networks differ from config's: {init_arch} vs {arch}")


def check_eval_env(config: Config, obs_dim: int, action_dim: int) -> None:
    """With ``eval_every``, build the evaluation env once before compiling and check its spaces,
    so a bad ``eval_env`` fails now rather than at the first evaluation."""
    if not config.eval_every:
        return
    env_id = eval_env_id(config)
    probe = GymnasiumEnv(env_id, seed=0, time_limit="standard", obs_scale=config.obs_scale,
                         reacher_target=config.reacher_target if "Reacher" in env_id else None)
    spec = probe.spec
    probe.close()
    if spec.obs_dim != obs_dim or spec.action_dim != action_dim:
        raise ValueError(f"Config.eval_env={env_id!r} has observations/actions of size "
                         f"{spec.obs_dim}/{spec.action_dim}, but env {config.env!r} has {obs_dim}/{action_dim}")
