"""dmlac-jax: DMLAC (Kuna, 2017) and DDPG as pure, jitted JAX functions.

Public API: :class:`Config` (with thesis presets), :func:`train`, :func:`evaluate`,
:class:`TrainResult`; the building blocks live in ``networks``, ``losses``, ``replay``,
``exploration``, ``agents`` and ``envs``.
"""

from dmlac_jax.config import PRESETS, Config
from dmlac_jax.evaluation import evaluate, evaluate_policy
from dmlac_jax.train import TrainingDiverged, TrainResult, load_result, train

__all__ = ["Config", "PRESETS", "TrainResult", "TrainingDiverged", "evaluate", "evaluate_policy", "load_result", "train"]
__version__ = "0.1.0"
