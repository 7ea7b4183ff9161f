"""Compiling the training loop's programs: the XLA options they are compiled with, and the
compiled chunk program, cached per process (a resume or a second ``train`` of the same
configuration reuses it)."""

from __future__ import annotations

import contextlib
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding

from dmlac_jax.config import Config
from dmlac_jax.envs import JaxEnv
from dmlac_jax.training.setup import Components
from dmlac_jax.training.sharding import replicated, seed_placement
from dmlac_jax.training.state import LoopState
from dmlac_jax.training.step import run_chunk

_COMPILED: dict = {}  # compiled chunk programs of this process, oldest first
_MAX_COMPILED = 8


def compiler_options(config: Config) -> dict[str, Any] | None:
    """XLA options the training loop's programs are compiled with (``Config.cpu_vector_width`` on
    the CPU backend); ``None``: XLA's defaults. Per program, so the rest of the process keeps its
    own settings."""
    if jax.default_backend() != "cpu" or not config.cpu_vector_width:
        return None
    return {"xla_cpu_prefer_vector_width": config.cpu_vector_width}


def matmul_precision(config: Config) -> contextlib.AbstractContextManager:
    """The scope to trace the training programs in: ``jax.default_matmul_precision`` of
    ``Config.matmul_precision`` (``"default"``: JAX's own)."""
    if config.matmul_precision == "default":
        return contextlib.nullcontext()
    return jax.default_matmul_precision(config.matmul_precision)


def compiled_chunk_runner(parts: Components, env: JaxEnv, chunk_size: int,
                          states: LoopState, sharding: NamedSharding | None = None):
    """The compiled :func:`~dmlac_jax.training.step.run_chunk` for these static pieces, state
    shapes and seed sharding: ``(states, t0, end) -> (states, logs [num_seeds, chunk_size])``,
    with ``states`` donated. Compiled once per process."""
    signature = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), jnp.asarray(x).dtype, sharding=sharding), states)
    key = (parts, env, chunk_size, sharding, jax.tree.structure(signature),
           tuple((s.shape, str(s.dtype)) for s in jax.tree.leaves(signature)))
    if key not in _COMPILED:
        if len(_COMPILED) >= _MAX_COMPILED:  # a sweep in one process keeps only recent programs
            _COMPILED.pop(next(iter(_COMPILED)))
        run = jax.jit(partial(run_chunk, parts, env, chunk_size), donate_argnums=(0,),
                      **seed_placement(sharding))
        t0 = jax.ShapeDtypeStruct((), jnp.int32, sharding=replicated(sharding))
        with matmul_precision(parts.config):
            lowered = run.lower(signature, t0, t0)
        _COMPILED[key] = lowered.compile(compiler_options=compiler_options(parts.config))
    return _COMPILED[key]
