"""dmlac-jax: DMLAC (Kuna, 2017), its model-based generalisation (mbac), DDPG and SAC as pure, jitted JAX functions.

Public API: :class:`Config` (with presets), :func:`train`, :func:`evaluate`,
:class:`TrainResult`, :func:`use_cpu_devices` (several seeds on a CPU run fastest on
several CPU devices); the building blocks live in ``networks``, ``losses``, ``replay``,
``exploration``, ``agents`` and ``envs``.
"""

from dmlac_jax.config import PRESETS, Config
from dmlac_jax.devices import cpu_devices_for, use_cpu_devices
from dmlac_jax.evaluation import episode_returns, evaluate, evaluate_policy
from dmlac_jax.training import EnvironmentFailed, TrainingDiverged, TrainResult, load_result, train

__all__ = ["Config", "EnvironmentFailed", "PRESETS", "TrainResult", "TrainingDiverged", "cpu_devices_for", "evaluate",
           "episode_returns", "evaluate_policy", "load_result", "train", "use_cpu_devices"]
__version__ = "0.1.0"
