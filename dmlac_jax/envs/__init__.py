"""Environments: functional pure-JAX / Brax envs (`make_env`) and a host Gymnasium adapter.

`make_env(name)` builds a `JaxEnv` for one of `JAX_ENV_NAMES` or `"brax:<env>"`;
Gymnasium ids such as "Pendulum-v1" (see `is_gymnasium_id`) go to `GymnasiumEnv`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from dmlac_jax.envs.base import EnvSpec, EnvState, JaxEnv, TimeStep, Wrapper
from dmlac_jax.envs.brax_env import BraxEnv, FixedTargetReacher
from dmlac_jax.envs.gym_env import TIME_LIMIT_CHOICES, GymnasiumEnv
from dmlac_jax.envs.mountain_car import MountainCarContinuous
from dmlac_jax.envs.pendulum import Pendulum
from dmlac_jax.envs.wrappers import (
    MOUNTAIN_CAR_OBS_SCALE,
    EpisodicPendulum,
    ObservationScale,
    TimeLimit,
)

JAX_ENV_NAMES: tuple[str, ...] = ("pendulum", "pendulum-episodic", "mountaincar", "reacher")
BRAX_PREFIX = "brax:"

_GYM_ID = re.compile(r"^(?:[\w.\-]+/)?[\w.\-:]+-v\d+$")


def is_gymnasium_id(name: str) -> bool:
    """True for Gymnasium-style ids ending in `-v<digits>` (e.g. "Pendulum-v1", "ale_py:Foo-v5")."""
    return bool(_GYM_ID.match(name)) and not name.startswith(BRAX_PREFIX)


def make_env(
    name: str,
    *,
    time_limit: str = "none",
    obs_scale: Sequence[float] | None = None,
    reacher_target: Sequence[float] | None = None,
    brax_backend: str | None = None,
) -> JaxEnv:
    """Builds a pure-JAX/Brax env by name.

    name: one of `JAX_ENV_NAMES` or "brax:<brax env name>".
    time_limit: "none" (no wrapper) or "standard" (`TimeLimit(spec.standard_time_limit)`).
    obs_scale: elementwise observation scale, e.g. `MOUNTAIN_CAR_OBS_SCALE`.
    reacher_target: (x, y) fixed target, only for "reacher" / "brax:reacher".
    brax_backend: Brax physics backend (None: `DEFAULT_BRAX_BACKENDS` / Brax default).
    """
    if time_limit not in TIME_LIMIT_CHOICES:
        raise ValueError(f"time_limit must be one of {TIME_LIMIT_CHOICES}, got {time_limit!r}")

    brax_name: str | None = None
    if name == "reacher":
        brax_name = "reacher"
    elif name.startswith(BRAX_PREFIX):
        brax_name = name[len(BRAX_PREFIX):]

    if reacher_target is not None and brax_name != "reacher":
        raise ValueError(f"reacher_target is only valid for 'reacher' / 'brax:reacher', not {name!r}")
    if brax_backend is not None and brax_name is None:
        raise ValueError(f"brax_backend is only valid for Brax envs, not {name!r}")

    env: JaxEnv
    if name == "pendulum":
        env = Pendulum()
    elif name == "pendulum-episodic":
        env = EpisodicPendulum(Pendulum())
    elif name == "mountaincar":
        env = MountainCarContinuous()
    elif brax_name is not None:
        if reacher_target is not None:
            env = FixedTargetReacher(tuple(reacher_target), backend=brax_backend)
        else:
            env = BraxEnv(brax_name, backend=brax_backend)
    elif is_gymnasium_id(name):
        raise ValueError(f"{name!r} is a Gymnasium id: run it on the host with GymnasiumEnv({name!r}, seed), not make_env")
    else:
        raise ValueError(
            f"unknown env name {name!r}; valid names: {', '.join(JAX_ENV_NAMES)}, or 'brax:<env>' for any Brax env; "
            "Gymnasium ids like 'Pendulum-v1' are also accepted (run on the host via GymnasiumEnv)"
        )

    if obs_scale is not None:
        env = ObservationScale(env, tuple(obs_scale))
    if time_limit == "standard":
        limit = env.spec.standard_time_limit
        if limit is not None:
            env = TimeLimit(env, limit)
    return env


__all__ = [
    "BRAX_PREFIX",
    "JAX_ENV_NAMES",
    "MOUNTAIN_CAR_OBS_SCALE",
    "TIME_LIMIT_CHOICES",
    "BraxEnv",
    "EnvSpec",
    "EnvState",
    "EpisodicPendulum",
    "FixedTargetReacher",
    "GymnasiumEnv",
    "JaxEnv",
    "MountainCarContinuous",
    "ObservationScale",
    "Pendulum",
    "TimeLimit",
    "TimeStep",
    "Wrapper",
    "is_gymnasium_id",
    "make_env",
]
