"""The entry points: :func:`train` and :func:`load_result`."""

from __future__ import annotations

import warnings

import jax
import numpy as np

from dmlac_jax import checkpoint as ckpt
from dmlac_jax.config import Config
from dmlac_jax.envs import is_gymnasium_id
from dmlac_jax.training.host_loop import train_gymnasium
from dmlac_jax.training.jax_loop import train_jax
from dmlac_jax.training.recorder import assemble_result
from dmlac_jax.training.setup import build_env, build_gym_env, init_learner, init_loop_state, make_components, seed_keys
from dmlac_jax.training.state import Learner, TrainResult


def train(config: Config, init: TrainResult | None = None, *, checkpoint_dir: str | None = None,
          resume: bool = True) -> TrainResult:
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
    """
    if not isinstance(config, Config):
        raise ValueError(f"train() needs a dmlac_jax.Config, got {type(config).__name__}")
    if config.learning_starts >= config.total_steps:
        warnings.warn(f"learning_starts={config.learning_starts} >= total_steps={config.total_steps}: "
                      "no update will run, only warm-up actions", stacklevel=2)
    loop = train_gymnasium if is_gymnasium_id(config.env) else train_jax
    return loop(config, init, checkpoint_dir=checkpoint_dir, resume=resume)


def load_result(checkpoint_dir: str) -> TrainResult:
    """The :class:`TrainResult` stored in a checkpoint (finished or not), without compiling the
    training program: for evaluating, plotting or continuing from a saved run."""
    config = ckpt.read_config(checkpoint_dir).replace(progress=False)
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
