"""The agents: :class:`DMLAC`, :class:`DDPG`, :class:`SAC` and :class:`MBAC`, and :func:`make_agent` choosing by ``config.algo``."""

from __future__ import annotations

import numpy as np

from dmlac_jax.agents.common import NetState
from dmlac_jax.agents.ddpg import DDPG, DDPGState
from dmlac_jax.agents.dmlac import DMLAC, DMLACState
from dmlac_jax.agents.mbac import MBAC, MBACState
from dmlac_jax.agents.sac import SAC, SACState
from dmlac_jax.config import Config


def make_agent(config: Config, obs_dim: int, action_low, action_high) -> DMLAC | DDPG | SAC | MBAC:
    """The agent of ``config.algo`` for an ``obs_dim`` observation and the box ``[low, high]``."""
    low = tuple(float(x) for x in np.asarray(action_low, np.float32).reshape(-1))
    high = tuple(float(x) for x in np.asarray(action_high, np.float32).reshape(-1))
    cls = {"dmlac": DMLAC, "ddpg": DDPG, "sac": SAC, "mbac": MBAC}[config.algo]
    return cls(obs_dim=int(obs_dim), action_low=low, action_high=high, config=config)


__all__ = ["DDPG", "DDPGState", "DMLAC", "DMLACState", "MBAC", "MBACState", "NetState", "SAC", "SACState",
           "make_agent"]
