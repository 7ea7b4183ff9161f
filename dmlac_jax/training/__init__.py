"""Training runs, as a package whose imports run one way::

    state -> setup -> step -> compile -> recorder -> jax_loop, host_loop -> api

``state``: the types; ``setup``: building env, agent, exploration, keys and initial states, and
validation; ``step``: the pure data path of one step; ``sharding``: the seed axis over devices;
``compile``: the compiled chunk program; ``recorder``: host bookkeeping between chunks;
``jax_loop`` / ``host_loop``: the pure-JAX and Gymnasium loops; ``api``: :func:`train` and
:func:`load_result`.
"""

from dmlac_jax.training.api import load_result, train
from dmlac_jax.training.state import EnvironmentFailed, TrainingDiverged, TrainResult

__all__ = ["EnvironmentFailed", "TrainResult", "TrainingDiverged", "load_result", "train"]
