"""The entry points: :func:`train` and :func:`load_result`."""

from __future__ import annotations

import dataclasses
import warnings
from functools import partial
from typing import Mapping, Sequence

import jax
import numpy as np

from dmlac_jax import checkpoint as ckpt
from dmlac_jax.config import Config
from dmlac_jax.envs import is_gymnasium_id
from dmlac_jax.sweep import Sweep
from dmlac_jax.training.host_loop import train_gymnasium
from dmlac_jax.training.jax_loop import train_jax
from dmlac_jax.training.recorder import assemble_result
from dmlac_jax.training.setup import build_env, build_gym_env, init_learner, init_loop_state, make_components, seed_keys
from dmlac_jax.training.state import Learner, TrainResult


def train(config: Config, init: TrainResult | None = None, *, checkpoint_dir: str | None = None,
          resume: bool = True, sweep: Mapping[str, Sequence[float]] | Sequence[Mapping[str, float]] | None = None
          ) -> TrainResult | list[TrainResult]:
    """Train ``config.algo`` on ``config.env`` for ``config.total_steps`` steps, ``num_seeds`` seeds.

    ``init``: continue from an earlier result (transfer learning): networks, optimisers and targets
    are kept; replay, exploration and environment start afresh. ``checkpoint_dir``: write the full
    state there after every chunk (atomically) and, with ``resume=True``, continue from a checkpoint
    found there. Raises ``ValueError`` for bad input before compiling, :class:`TrainingDiverged`
    when a loss or parameter becomes non-finite, and :class:`EnvironmentFailed` when the
    environment raises or returns a non-finite observation or reward.

    The seeds are sharded over ``jax.devices()`` (:func:`~dmlac_jax.training.sharding.seed_sharding`).
    On a CPU, ``dmlac_jax.use_cpu_devices(dmlac_jax.cpu_devices_for(config.num_seeds))`` before
    JAX's first computation splits the CPU into several devices, as ``dmlac-jax train`` does.

    ``sweep``: a grid ``{field: [values]}`` over numeric fields that change no shape
    (:data:`dmlac_jax.sweep.SWEEPABLE`), e.g. ``{"policy_lr": [1e-4, 3e-4], "tau": [0.005, 0.01]}``,
    or a list of points ``[{"policy_lr": 1e-4, "tau": 0.01}, ...]``: its P points x ``num_seeds``
    seeds train as one vmapped program of P * num_seeds members, and ``train`` returns a list of P
    results (a grid's in row-major order of the dict: the last field varies fastest), each with
    its point's ``.config``; point ``p`` trains as ``config`` with that point's
    values trained alone (the same seeds, to float rounding). The members are sharded over the
    devices as seeds are; compile and run times are the whole program's, the same in every result.
    """
    if not isinstance(config, Config):
        raise ValueError(f"train() needs a dmlac_jax.Config, got {type(config).__name__}")
    if config.learning_starts >= config.total_steps:
        warnings.warn(f"learning_starts={config.learning_starts} >= total_steps={config.total_steps}: "
                      "no update will run, only warm-up actions", stacklevel=2)
    loop = train_gymnasium if is_gymnasium_id(config.env) else train_jax
    grid = None if sweep is None else Sweep.build(config, sweep)
    if grid is not None and init is not None:
        raise ValueError("train(): init= (continuing from a result) cannot be combined with sweep=; "
                         "train each point with its own train(point_config, init=...)")
    if grid is not None and checkpoint_dir is not None and resume and ckpt.exists(checkpoint_dir):
        ckpt.check_sweep(checkpoint_dir, grid)  # before anything is compiled (the load checks again)
    if grid is None:
        return loop(config, init, checkpoint_dir=checkpoint_dir, resume=resume)
    result = loop(grid.run_config(config), None, checkpoint_dir=checkpoint_dir, resume=resume, sweep=grid)
    return split_sweep(result, grid, config)


def split_sweep(result: TrainResult, sweep: Sweep, config: Config) -> list[TrainResult]:
    """The per-point results of a sweep's ``result`` (members ``[P * S]``): point ``p`` gets
    members ``p*S .. p*S + S - 1`` and the config :meth:`Sweep.point_config` ``(config, p)``."""
    s = config.num_seeds
    out = []
    for p in range(sweep.num_points):
        rows = slice(p * s, (p + 1) * s)
        take = partial(jax.tree.map, lambda x: x[rows])
        evaluations = dict(result.evaluations)
        if evaluations:
            evaluations["returns"] = evaluations["returns"][rows]
        out.append(dataclasses.replace(
            result, config=sweep.point_config(config, p), rewards=result.rewards[rows],
            terminated=result.terminated[rows], truncated=result.truncated[rows],
            episode_returns=result.episode_returns[rows], episode_lengths=result.episode_lengths[rows],
            metrics={k: v[rows] for k, v in result.metrics.items()}, agent=take(result.agent),
            state=take(result.state).replace(hypers={}),
            evaluations=evaluations))
    return out


def load_result(checkpoint_dir: str) -> TrainResult:
    """The :class:`TrainResult` stored in a checkpoint (finished or not), without compiling the
    training program: for evaluating, plotting or continuing from a saved run."""
    config = ckpt.read_config(checkpoint_dir).replace(progress=False)
    grid = ckpt.read_sweep(checkpoint_dir)
    if grid is not None:
        raise ValueError(f"checkpoint in {checkpoint_dir!r} holds a hyperparameter sweep over {grid['fields']} "
                         f"({len(grid['points'])} points): load one point's run directory (dmlac-jax train "
                         "--sweep writes one per point), or call train(config, sweep=..., checkpoint_dir=...), "
                         "which restores a finished sweep without training")
    if is_gymnasium_id(config.env):
        probe = build_gym_env(config, seed=config.seed)
        spec = probe.spec
        probe.close()
        parts = make_components(config, spec.obs_dim, spec.action_low, spec.action_high)
        template = jax.eval_shape(jax.vmap(lambda k: init_learner(parts, k)), seed_keys(config))
    else:
        env = build_env(config)
        spec = env.spec
        parts = make_components(config, spec.obs_dim, spec.action_low, spec.action_high)
        template = jax.eval_shape(jax.vmap(lambda k: init_loop_state(parts, env, k)), seed_keys(config))
    template = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), template)
    state, step, logs = ckpt.load(checkpoint_dir, config, template)
    learner = state if isinstance(state, Learner) else state.learner
    if step == 0 or not logs:
        raise ValueError(f"checkpoint in {checkpoint_dir!r} holds no steps")
    return assemble_result(parts, logs, learner, 0.0, 0.0, spec.action_low, spec.action_high, steps_run=0)
