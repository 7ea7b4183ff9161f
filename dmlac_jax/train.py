"""Training: ``train(config)`` for pure-JAX/Brax environments (one jitted scan) and Gymnasium ones
(a host loop), both calling the same jitted agent functions.

Data flows one way per environment step::

    obs -> act (policy + exploration) -> env.step -> store in replay (+ absorbing transitions)
        -> U fused updates (once t >= learning_starts) -> logs

For JAX environments a chunk of ``chunk_size`` steps is one ``lax.scan``, ``vmap``-ed over seeds
and jitted once; the host loop between chunks advances the progress bar, checks for divergence
and writes checkpoints. Seed ``i`` of a run uses ``PRNGKey(config.seed + i)``, so it trains exactly
as a one-seed run with ``seed = config.seed + i`` would.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from dmlac_jax.agents import make_agent
from dmlac_jax.config import Config
from dmlac_jax.envs import GymnasiumEnv, JaxEnv, is_gymnasium_id, make_env
from dmlac_jax.exploration import Exploration, ExplorationState
from dmlac_jax.replay import ReplayState, Transition, example_transition


class TrainingDiverged(RuntimeError):
    """A loss or a parameter became NaN/inf; the last good checkpoint (if any) is kept."""


@struct.dataclass
class Learner:
    """Per-seed state of everything but the environment: agent, replay, exploration, RNG."""

    agent: Any
    replay: ReplayState
    explore: ExplorationState
    key: jax.Array


@struct.dataclass
class LoopState:
    """Per-seed state of the jitted loop: the learner, the environment and the running episode."""

    learner: Learner
    env_state: Any
    obs: jax.Array  # [S]
    episode_return: jax.Array  # []
    episode_length: jax.Array  # [] i32


class StepLog(NamedTuple):
    """What one environment step reports (per seed)."""

    reward: jax.Array  # [] raw environment reward r_{t+1}
    terminated: jax.Array  # [] bool
    truncated: jax.Array  # [] bool
    episode_return: jax.Array  # [] return of the episode that ended at this step (0 if none)
    episode_length: jax.Array  # [] i32
    updated: jax.Array  # [] bool: the U updates ran at this step
    metrics: dict[str, jax.Array]  # losses averaged over the U updates (0 when not updated)


@dataclasses.dataclass
class TrainResult:
    """What :func:`train` returns. Arrays are numpy, leading axis ``num_seeds``."""

    config: Config
    rewards: np.ndarray  # [num_seeds, total_steps]
    terminated: np.ndarray  # [num_seeds, total_steps] bool
    truncated: np.ndarray  # [num_seeds, total_steps] bool
    episode_returns: list[list[float]]  # per seed, in order
    episode_lengths: list[list[int]]
    metrics: dict[str, np.ndarray]  # [num_seeds, total_steps], NaN before learning starts
    agent: Any  # final agent state, leaves [num_seeds, ...]
    state: Any  # final per-seed Learner (replay, exploration, keys) — for checkpoints / resuming
    compile_seconds: float  # of this call (0 when the program was already compiled in this process)
    run_seconds: float  # of the steps run by this call (a resumed run excludes earlier processes)
    steps_run: int  # environment steps run by this call
    obs_dim: int
    action_low: np.ndarray
    action_high: np.ndarray

    evaluations: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    # with eval_every: {"step": [K], "returns": [num_seeds, K]} mean greedy return in eval_env
    devices: int = 1  # devices the seeds were sharded over (seed_sharding)

    @property
    def cumulative_rewards(self) -> np.ndarray:
        """``[num_seeds, total_steps]`` running sum of rewards from t = 0 (the thesis' measure)."""
        return np.cumsum(self.rewards, axis=1)

    @property
    def steps_per_second(self) -> float:
        """Environment steps per second of this call, all seeds together counting as one step."""
        return self.steps_run / self.run_seconds if self.run_seconds > 0 else float("nan")


# ------------------------------------------------------------------------------- construction


def build_env(config: Config) -> JaxEnv:
    return make_env(config.env, time_limit=config.time_limit, obs_scale=config.obs_scale,
                    reacher_target=config.reacher_target, brax_backend=config.brax_backend)


def build_gym_env(config: Config, seed: int, time_limit: str | None = None) -> GymnasiumEnv:
    return GymnasiumEnv(config.env, seed=seed, time_limit=time_limit or config.time_limit,
                        obs_scale=config.obs_scale, reacher_target=config.reacher_target)


def build_exploration(config: Config, action_low, action_high) -> Exploration:
    return Exploration(
        action_low=tuple(float(x) for x in np.asarray(action_low).reshape(-1)),
        action_high=tuple(float(x) for x in np.asarray(action_high).reshape(-1)),
        kind=config.exploration, warmup_steps=config.learning_starts, warmup=config.warmup,
        warmup_episodes=config.warmup_episodes,
        epsilon_horizon=config.schedule_horizon, epsilon_degree=config.epsilon_degree,
        step_offset=config.step_offset, ou_theta=config.ou_theta, ou_sigma=config.ou_sigma,
        gaussian_sigma=config.gaussian_sigma)


class Components(NamedTuple):
    """The static, hashable pieces a run is made of."""

    config: Config
    agent: Any
    exploration: Exploration


# ------------------------------------------------------------------------- the per-step pieces


def init_learner(parts: Components, seed_key: jax.Array, agent_state: Any | None = None) -> Learner:
    """A fresh learner for one seed; ``agent_state`` (transfer) keeps networks, Adam and targets."""
    k_agent, key = jax.random.split(seed_key)
    agent = parts.agent
    if agent_state is None:
        agent_state = agent.init(k_agent)
    replay = agent.replay_buffer.init(example_transition(agent.obs_dim, len(agent.action_low)))
    return Learner(agent=agent_state, replay=replay, explore=parts.exploration.init(), key=key)


def act_step(parts: Components, learner: Learner, obs: jax.Array,
             t: jax.Array) -> tuple[jax.Array, Learner]:
    """The executed action ``[A]`` for ``obs [S]`` at step ``t`` (greedy policy, then exploration)."""
    key, k_act = jax.random.split(learner.key)
    greedy = parts.agent.act(learner.agent, obs)
    action, explore = parts.exploration.select(learner.explore, k_act, greedy, t)
    return action, learner.replace(explore=explore, key=key)


def store_transition(parts: Components, agent_state: Any, replay: ReplayState, transition: Transition,
                     key: jax.Array) -> ReplayState:
    """Add the transition (at the priorities of ``config.new_priority``); after a terminal state
    DMLAC also stores K absorbing transitions ``(s_T, random a, s_T, r=0)`` (sections 2.2, 4.3) in
    its model and reward streams.

    The transition and its K absorbing rows go in as one ``add_batch`` of K + 1 rows (the absorbing
    rows valid only after a terminal state): one write per stream's sum tree per step instead of
    two, which also spares XLA a copy of every leaf array between the writes."""
    agent, config = parts.agent, parts.config
    buffer = agent.replay_buffer
    own = agent.new_priorities(agent_state, replay, transition)
    k = config.absorbing_transitions
    if not agent.stores_absorbing or k == 0:
        return buffer.add(replay, transition, own)
    low = jnp.asarray(agent.action_low, jnp.float32)
    high = jnp.asarray(agent.action_high, jnp.float32)
    absorbing = Transition(
        obs=jnp.broadcast_to(transition.next_obs, (k,) + transition.next_obs.shape),
        action=jax.random.uniform(key, (k,) + low.shape, jnp.float32, low, high),
        reward=jnp.zeros((k,), jnp.float32),
        next_obs=jnp.broadcast_to(transition.next_obs, (k,) + transition.next_obs.shape),
        terminated=jnp.ones((k,), jnp.bool_),
    )
    rows = jax.tree.map(lambda x, a: jnp.concatenate([jnp.asarray(x, a.dtype)[None], a]), transition, absorbing)
    valid = jnp.concatenate([jnp.ones((1,), jnp.bool_), jnp.broadcast_to(transition.terminated, (k,))])
    priorities = None
    if buffer.num_streams:
        # A new transition at the running maximum leaves that maximum unchanged, so the absorbing
        # rows see the same maxima as when they were stored after it.
        first = replay.max_priority if own is None else own
        priorities = jnp.concatenate(
            [first[None], jnp.broadcast_to(agent.absorbing_priorities(replay), (k, buffer.num_streams))])
    return buffer.add_batch(replay, rows, valid=valid, priorities=priorities)


def learn_step(parts: Components, learner: Learner, transition: Transition, done: jax.Array,
               t: jax.Array) -> tuple[Learner, jax.Array, dict[str, jax.Array]]:
    """Store ``transition``, run the U fused updates once ``t >= learning_starts`` (then rescore
    ``rescore_per_step`` entries' priorities), and restart the exploration noise if the episode
    ended (``done``).

    ``t`` must not be batched (it is shared by all seeds) so the ``lax.cond`` stays a real branch
    under ``vmap`` and no update is computed before learning starts.
    """
    agent = parts.agent
    key, k_store, k_update = jax.random.split(learner.key, 3)
    replay = store_transition(parts, learner.agent, learner.replay, transition, k_store)
    metric_shapes = jax.eval_shape(agent.update, learner.agent, replay, k_update)[2]

    def run_updates(operands):
        agent_state, replay_state, metrics = agent.update(*operands)
        return agent_state, agent.rescore(agent_state, replay_state, t), metrics

    def skip(operands):
        agent_state, replay_state, _ = operands
        return agent_state, replay_state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)

    updated = t >= parts.config.learning_starts
    agent_state, replay, metrics = jax.lax.cond(updated, run_updates, skip,
                                                (learner.agent, replay, k_update))
    explore = parts.exploration.reset(learner.explore, done)
    return learner.replace(agent=agent_state, replay=replay, explore=explore, key=key), updated, metrics


def env_step(parts: Components, env: JaxEnv, state: LoopState, t: jax.Array) -> tuple[LoopState, StepLog]:
    """One step of the pure-JAX loop for one seed (act, step, learn, reset on episode end)."""
    learner = state.learner
    action, learner = act_step(parts, learner, state.obs, t)
    key, k_env, k_reset = jax.random.split(learner.key, 3)
    env_state, ts = env.step(state.env_state, action, k_env)
    transition = Transition(state.obs, action, ts.reward, ts.obs, ts.terminated)
    done = ts.terminated | ts.truncated
    learner, updated, metrics = learn_step(parts, learner.replace(key=key), transition, done, t)

    reset_state, reset_obs = env.reset(k_reset)
    env_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, env_state)
    episode_return = state.episode_return + ts.reward
    episode_length = state.episode_length + 1
    log = StepLog(ts.reward, ts.terminated, ts.truncated, jnp.where(done, episode_return, 0.0),
                  episode_length, updated, metrics)
    new_state = LoopState(
        learner=learner, env_state=env_state, obs=jnp.where(done, reset_obs, ts.obs),
        episode_return=jnp.where(done, 0.0, episode_return),
        episode_length=jnp.where(done, 0, episode_length))
    return new_state, log


def run_chunk(parts: Components, env: JaxEnv, total_steps: int, chunk_size: int,
              states: LoopState, t0: jax.Array) -> tuple[LoopState, StepLog]:
    """``chunk_size`` steps from step ``t0`` for all seeds: ``vmap`` over seeds of a ``lax.scan``.

    Steps at or past ``total_steps`` are skipped by a branch, so every chunk has one shape (one
    compilation) even when ``chunk_size`` does not divide ``total_steps``.
    """
    ts = t0 + jnp.arange(chunk_size, dtype=jnp.int32)

    def one_seed(state: LoopState) -> tuple[LoopState, StepLog]:
        def body(s, t):
            return jax.lax.cond(t < total_steps, lambda s: env_step(parts, env, s, t),
                                lambda s: (s, _empty_log(parts, env, s, t)), s)

        return jax.lax.scan(body, state, ts)

    return jax.vmap(one_seed)(states)


_COMPILED: dict = {}  # compiled chunk programs of this process, oldest first
_MAX_COMPILED = 8


def seed_sharding(config: Config) -> NamedSharding | None:
    """Shard the seed axis over devices: ``config.num_devices`` (default: all devices; across hosts
    after ``jax.distributed.initialize``), reduced to the largest count that divides ``num_seeds``.
    ``None`` (no sharding) on a single device. Seeds are independent, so the partitioned program
    has no communication inside the loop. On a CPU, :func:`dmlac_jax.use_cpu_devices` splits the
    host into several devices, which runs several seeds faster than one device does."""
    return sharding_over_seeds(seed_device_count(config.num_seeds, config.num_devices))


def seed_device_count(num_seeds: int, limit: int | None = None) -> int:
    """The largest count of ``jax.devices()`` (at most ``limit``) that divides ``num_seeds``."""
    n = min(limit or len(jax.devices()), len(jax.devices()))
    while num_seeds % n:
        n -= 1
    return n


def sharding_over_seeds(n: int) -> NamedSharding | None:
    """The leading (seed) axis sharded over the first ``n`` devices; ``None`` for one device."""
    if n <= 1:
        return None
    return NamedSharding(Mesh(np.asarray(jax.devices()[:n]), ("seeds",)), PartitionSpec("seeds"))


def _fetch(tree: Any) -> Any:
    """Bring a (possibly multi-host, seed-sharded) pytree to the host as numpy."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


def compiler_options(config: Config) -> dict[str, Any] | None:
    """XLA options the training loop's programs are compiled with (``Config.cpu_vector_width`` on
    the CPU backend); ``None``: XLA's defaults. Per program, so the rest of the process keeps its
    own settings."""
    if jax.default_backend() != "cpu" or not config.cpu_vector_width:
        return None
    return {"xla_cpu_prefer_vector_width": config.cpu_vector_width}


def compiled_chunk_runner(parts: Components, env: JaxEnv, total_steps: int, chunk_size: int,
                          states: LoopState, sharding: NamedSharding | None = None):
    """The compiled :func:`run_chunk` for these static pieces, state shapes and seed sharding,
    compiled once per process (a second ``train`` of the same configuration, e.g. a resume,
    reuses it)."""
    signature = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), jnp.asarray(x).dtype, sharding=sharding), states)
    key = (parts, env, total_steps, chunk_size, sharding, jax.tree.structure(signature),
           tuple((s.shape, str(s.dtype)) for s in jax.tree.leaves(signature)))
    if key not in _COMPILED:
        if len(_COMPILED) >= _MAX_COMPILED:  # a sweep in one process keeps only recent programs
            _COMPILED.pop(next(iter(_COMPILED)))
        run = jax.jit(partial(run_chunk, parts, env, total_steps, chunk_size), donate_argnums=(0,))
        t0 = jax.ShapeDtypeStruct((), jnp.int32, sharding=None if sharding is None else
                                  NamedSharding(sharding.mesh, PartitionSpec()))
        _COMPILED[key] = run.lower(signature, t0).compile(compiler_options=compiler_options(parts.config))
    return _COMPILED[key]


def _empty_log(parts: Components, env: JaxEnv, state: LoopState, t: jax.Array) -> StepLog:
    shapes = jax.eval_shape(lambda s: env_step(parts, env, s, t)[1], state)
    return jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)


# ------------------------------------------------------------------------------- validation


def _validate_env_spec(config: Config, obs_dim: int, low: np.ndarray, high: np.ndarray,
                       init: "TrainResult | None") -> None:
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"env {config.env!r}: the action space must be bounded, got low={low}, high={high}")
    if init is not None:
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
        init_arch = {f: getattr(init.config, f) for f in _ARCH_FIELDS}
        arch = {f: getattr(config, f) for f in _ARCH_FIELDS}
        if init_arch != arch:
            raise ValueError(f"init= networks differ from config's: {init_arch} vs {arch}")


_ARCH_FIELDS = ("policy_hidden", "value_hidden", "embed_dim", "sa_hidden", "embedding", "activation",
                "policy_activation", "bounding", "predict_delta")  # bias_init only matters at init


@jax.jit
def _all_finite(tree: Any) -> jax.Array:
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else jnp.bool_(True)


def check_finite(tree: Any) -> bool:
    """Whether every float leaf of ``tree`` is finite (reduced on device, one scalar comes back)."""
    return bool(_all_finite(tree))


# -------------------------------------------------------------------------------- the entry


def train(config: Config, init: TrainResult | None = None, *, checkpoint_dir: str | None = None,
          resume: bool = True) -> TrainResult:
    """Train ``config.algo`` on ``config.env`` for ``config.total_steps`` steps, ``num_seeds`` seeds.

    ``init``: continue from an earlier result (transfer learning): networks, optimisers and targets
    are kept; replay, exploration and environment start afresh. ``checkpoint_dir``: write the full
    state there after every chunk (atomically) and, with ``resume=True``, continue from a checkpoint
    found there. Raises ``ValueError`` for bad input before compiling and :class:`TrainingDiverged`
    when a loss or parameter becomes non-finite.

    The seeds are sharded over ``jax.devices()`` (:func:`seed_sharding`). On a CPU, call
    ``dmlac_jax.use_cpu_devices(dmlac_jax.cpu_devices_for(config.num_seeds))`` before JAX's first
    computation, as ``dmlac-jax train`` does: on a 2-core machine 5 seeds on 5 CPU devices ran in
    0.71x the time of one device (``docs/PERFORMANCE.md``).
    """
    if not isinstance(config, Config):
        raise ValueError(f"train() needs a dmlac_jax.Config, got {type(config).__name__}")
    if config.learning_starts >= config.total_steps:
        warnings.warn(f"learning_starts={config.learning_starts} >= total_steps={config.total_steps}: "
                      "no update will run, only warm-up actions", stacklevel=2)
    if is_gymnasium_id(config.env):
        from dmlac_jax.host_loop import train_gymnasium

        return train_gymnasium(config, init, checkpoint_dir=checkpoint_dir, resume=resume)
    return _train_jax(config, init, checkpoint_dir=checkpoint_dir, resume=resume)


def _progress(config: Config, total: int, initial: int = 0):
    if not config.progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=f"{config.algo} {config.env}", unit="step",
                leave=False)


class _Logs:
    """Host-side accumulation of chunk logs ``[num_seeds, chunk]``."""

    def __init__(self, num_seeds: int):
        self.chunks: list[dict[str, np.ndarray]] = []
        self.num_seeds = num_seeds

    def append(self, log: dict[str, np.ndarray], n_valid: int) -> None:
        self.chunks.append({k: v[:, :n_valid] for k, v in log.items()})

    def stacked(self) -> dict[str, np.ndarray]:
        if not self.chunks:
            return {}
        return {k: np.concatenate([c[k] for c in self.chunks], axis=1) for k in self.chunks[0]}


def finish_chunk(parts: Components, logs: "_Logs", log: dict[str, np.ndarray], n_valid: int, t_end: int,
                 agent_states: Any, snapshot, checkpoint_dir: str | None, bar) -> None:
    """End-of-chunk bookkeeping of both loops, for the chunk that ends at step ``t_end``: stop with
    :class:`TrainingDiverged` on a non-finite loss or parameter, run a due evaluation, keep the
    logs, write the checkpoint (``snapshot()`` gives the state), advance the progress bar."""
    from dmlac_jax import checkpoint as ckpt

    config = parts.config
    metrics_ok = all(np.isfinite(v[:, :n_valid]).all() for k, v in log.items() if k.startswith("metric/"))
    if not (metrics_ok and check_finite(agent_states)):
        raise TrainingDiverged(_diverged_message(config, t_end - n_valid, t_end, log))
    record_evaluation(config, log, n_valid, t_end, lambda: _fetch(agent_states), parts.agent.obs_dim,
                      parts.exploration.action_low)
    logs.append(log, n_valid)
    if checkpoint_dir is not None:
        state = snapshot()
        if jax.process_index() == 0:
            ckpt.save(checkpoint_dir, config, state, t_end, logs.stacked())
    if bar is not None:
        bar.update(n_valid)


def record_evaluation(config: Config, log: dict[str, np.ndarray], n_valid: int, t_done: int,
                      agent_states, obs_dim: int, action_low) -> None:
    """Write ``log["eval_return"] [num_seeds, chunk]``: NaN, except at the chunk's last step when
    ``t_done`` is a multiple of ``eval_every``, where it holds each seed's mean evaluation return
    (``agent_states`` is called only then)."""
    if not config.eval_every:
        return
    action_low = np.asarray(action_low, np.float32)
    column = np.full(log["reward"].shape, np.nan)
    if t_done % config.eval_every == 0:
        from dmlac_jax.config import eval_env_id
        from dmlac_jax.evaluation import evaluate_policy

        column[:, n_valid - 1] = evaluate_policy(config, agent_states(), obs_dim, action_low,
                                                 eval_env_id(config), config.eval_episodes,
                                                 seed=10_000 + t_done)
    log["eval_return"] = column


def _flatten_log(log: StepLog) -> dict[str, np.ndarray]:
    out = {"reward": log.reward, "terminated": log.terminated, "truncated": log.truncated,
           "episode_return": log.episode_return, "episode_length": log.episode_length,
           "updated": log.updated}
    out.update({f"metric/{k}": v for k, v in log.metrics.items()})
    return {k: np.asarray(v) for k, v in out.items()}


def assemble_result(config: Config, parts: Components, logs: dict[str, np.ndarray], learner: Learner,
                    compile_seconds: float, run_seconds: float, action_low, action_high,
                    steps_run: int, devices: int = 1) -> TrainResult:
    done = logs["terminated"] | logs["truncated"]
    episode_returns = [logs["episode_return"][i][done[i]].astype(float).tolist()
                       for i in range(config.num_seeds)]
    episode_lengths = [logs["episode_length"][i][done[i]].astype(int).tolist()
                       for i in range(config.num_seeds)]
    updated = logs["updated"].astype(bool)
    metrics = {k.split("/", 1)[1]: np.where(updated, v, np.nan) for k, v in logs.items()
               if k.startswith("metric/")}
    evaluations = {}
    if "eval_return" in logs:
        steps = np.flatnonzero(np.isfinite(logs["eval_return"][0]))
        evaluations = {"step": steps + 1, "returns": logs["eval_return"][:, steps]}
    return TrainResult(
        config=config, rewards=logs["reward"].astype(np.float32), terminated=logs["terminated"],
        truncated=logs["truncated"], episode_returns=episode_returns, episode_lengths=episode_lengths,
        metrics=metrics, agent=_fetch(learner.agent), state=learner,
        compile_seconds=compile_seconds, run_seconds=run_seconds, steps_run=steps_run,
        obs_dim=parts.agent.obs_dim, evaluations=evaluations, devices=devices,
        action_low=np.asarray(action_low, np.float32), action_high=np.asarray(action_high, np.float32))


def _seed_keys(config: Config) -> jax.Array:
    """``[num_seeds]`` keys: ``PRNGKey(seed + i)``, folded with ``step_offset`` when a run continues
    a schedule (a transfer phase), so a second phase never replays the first one's random numbers."""
    keys = [jax.random.PRNGKey(config.seed + i) for i in range(config.num_seeds)]
    if config.step_offset:
        keys = [jax.random.fold_in(k, config.step_offset) for k in keys]
    return jnp.stack(keys)


def check_eval_env(config: Config, obs_dim: int, action_dim: int) -> None:
    """With ``eval_every``, build the evaluation env once before compiling and check its spaces,
    so a bad ``eval_env`` fails now rather than at the first evaluation."""
    if not config.eval_every:
        return
    from dmlac_jax.config import eval_env_id

    env_id = eval_env_id(config)
    probe = GymnasiumEnv(env_id, seed=0, time_limit="standard", obs_scale=config.obs_scale,
                         reacher_target=config.reacher_target if "Reacher" in env_id else None)
    spec = probe.spec
    probe.close()
    if spec.obs_dim != obs_dim or spec.action_dim != action_dim:
        raise ValueError(f"Config.eval_env={env_id!r} has observations/actions of size "
                         f"{spec.obs_dim}/{spec.action_dim}, but env {config.env!r} has {obs_dim}/{action_dim}")


def make_components(config: Config, obs_dim: int, low, high) -> Components:
    agent = make_agent(config, obs_dim, low, high)
    return Components(config=config, agent=agent, exploration=build_exploration(config, low, high))


def _diverged_message(config: Config, t_start: int, t_end: int, logs: dict[str, np.ndarray]) -> str:
    bad = [k.split("/", 1)[1] for k, v in logs.items() if k.startswith("metric/") and
           not np.isfinite(v).all()]
    return (f"training diverged between steps {t_start} and {t_end} of {config.algo} on {config.env}: "
            f"non-finite {', '.join(bad) or 'parameters'}. The last good checkpoint (if a checkpoint_dir "
            f"was given) is kept; try lower learning rates or a smaller discount.")


def _train_jax(config: Config, init: TrainResult | None, *, checkpoint_dir: str | None,
               resume: bool) -> TrainResult:
    from dmlac_jax import checkpoint as ckpt

    env = build_env(config)
    spec = env.spec
    _validate_env_spec(config, spec.obs_dim, spec.action_low, spec.action_high, init)
    check_eval_env(config, spec.obs_dim, spec.action_dim)
    parts = make_components(config, spec.obs_dim, spec.action_low, spec.action_high)

    seed_keys = _seed_keys(config)
    sharding = seed_sharding(config)
    if init is None:
        states = jax.jit(jax.vmap(lambda k: init_loop_state(parts, env, k)), out_shardings=sharding)(seed_keys)
    else:
        states = jax.jit(jax.vmap(lambda k, a: init_loop_state(parts, env, k, a)),
                         out_shardings=sharding)(seed_keys, init.agent)

    chunk = min(config.chunk_size, config.total_steps)
    if config.eval_every:  # chunks end where evaluations are due
        chunk = math.gcd(chunk, config.eval_every)
    logs = _Logs(config.num_seeds)
    t_done = 0
    if checkpoint_dir is not None and resume and ckpt.exists(checkpoint_dir):
        states, t_done, saved_logs = ckpt.load(checkpoint_dir, config, states)
        states = jax.device_put(states, sharding) if sharding is not None else states
        logs.chunks = [saved_logs] if saved_logs else []
        if config.eval_every and t_done % math.gcd(min(config.chunk_size, config.total_steps),
                                                   config.eval_every):
            raise ValueError(f"cannot resume at step {t_done} with chunk_size={config.chunk_size} and "
                             f"eval_every={config.eval_every}: chunks would miss the evaluation steps; "
                             "resume with the chunk_size the run started with")

    t_resumed = t_done
    t_compile = time.perf_counter()
    if t_done < config.total_steps:  # a finished checkpoint only restores the result
        compiled = compiled_chunk_runner(parts, env, config.total_steps, chunk, states, sharding)
    compile_seconds = time.perf_counter() - t_compile

    bar = _progress(config, config.total_steps, t_done)
    run_seconds = 0.0
    try:
        while t_done < config.total_steps:
            t_start = time.perf_counter()
            new_states, log = compiled(states, jnp.int32(t_done))
            log = _flatten_log(_fetch(log))
            run_seconds += time.perf_counter() - t_start
            n_valid = min(chunk, config.total_steps - t_done)
            finish_chunk(parts, logs, log, n_valid, t_done + n_valid, new_states.learner.agent,
                         lambda: _fetch(new_states), checkpoint_dir, bar)
            states, t_done = new_states, t_done + n_valid
    finally:
        if bar is not None:
            bar.close()
    return assemble_result(config, parts, logs.stacked(), states.learner, compile_seconds, run_seconds,
                           spec.action_low, spec.action_high, steps_run=t_done - t_resumed,
                           devices=1 if sharding is None else sharding.mesh.size)


def init_loop_state(parts: Components, env: JaxEnv, key: jax.Array, agent_state: Any = None) -> LoopState:
    """The initial per-seed loop state: a fresh learner and a reset environment."""
    k_learner, k_env = jax.random.split(key)
    learner = init_learner(parts, k_learner, agent_state)
    env_state, obs = env.reset(k_env)
    return LoopState(learner, env_state, obs, jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32))


def load_result(checkpoint_dir: str) -> TrainResult:
    """The :class:`TrainResult` stored in a checkpoint (finished or not), without compiling the
    training program: for evaluating, plotting or continuing from a saved run."""
    from dmlac_jax import checkpoint as ckpt

    config = ckpt.read_config(checkpoint_dir).replace(progress=False)
    if is_gymnasium_id(config.env):
        probe = build_gym_env(config, seed=config.seed)
        spec = probe.spec
        probe.close()
        parts = make_components(config, spec.obs_dim, spec.action_low, spec.action_high)
        template = jax.eval_shape(jax.vmap(lambda k: init_learner(parts, k)), _seed_keys(config))
    else:
        env = build_env(config)
        spec = env.spec
        parts = make_components(config, spec.obs_dim, spec.action_low, spec.action_high)
        template = jax.eval_shape(jax.vmap(lambda k: init_loop_state(parts, env, k)), _seed_keys(config))
    template = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), template)
    state, step, logs = ckpt.load(checkpoint_dir, config, template)
    learner = state if isinstance(state, Learner) else state.learner
    if step == 0 or not logs:
        raise ValueError(f"checkpoint in {checkpoint_dir!r} holds no steps")
    return assemble_result(config, parts, logs, learner, 0.0, 0.0,
                           spec.action_low, spec.action_high, steps_run=0)
