"""Adapter from raw Brax environments to `JaxEnv`, plus a fixed-target Brax reacher.

Brax is imported lazily (inside the constructors) so `import dmlac_jax.envs`
stays light, and quietly (`dmlac_jax.envs.quiet`): no MJX warp-import lines, no Brax/JAXopt
maintenance warnings, no `MUJOCO_LOG.TXT` in the working directory.

Default backend for `reacher` -- measured on this 2-core CPU (brax 0.14.2, jax
0.10.2; /tmp bench scripts, `jax.jit` of `env.reset`/`env.step` and of a
`lax.scan` over random actions in [-1, 1]):

    backend      step compile  scan, 1 env     vmap(16) x scan(200)
    generalized  2.7 s         11.6k steps/s   12.4k env-steps/s
    positional   3.8 s         17.6k steps/s   16.8k env-steps/s
    spring       2.4 s         36.7k steps/s   79.0k env-steps/s

All three stay finite, respect the elbow limit (|q1| <= 3) and barely drift
under zero action. `spring` and `positional` use Brax's own reacher tuning
(timestep 0.005 x 4 frames, gear 25) and agree with each other over the first
~25 steps of a constant action; `generalized` keeps the MJCF gear 200 and tracks
MuJoCo/Gymnasium `Reacher-v5` closely (it spins ~8x faster under full torque).
`spring` is the fastest sane choice, hence the default; pass
`backend="generalized"` for Gymnasium-like dynamics.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax.envs.quiet import import_brax_envs, quiet_brax
from dmlac_jax.envs.base import EnvSpec, JaxEnv, TimeStep, make_spec

DEFAULT_BRAX_BACKENDS: dict[str, str] = {"reacher": "spring"}
# Brax's raw envs have no time limit; these match Gymnasium's defaults where one
# exists, else Brax's customary 1000-step episodes.
BRAX_STANDARD_TIME_LIMITS: dict[str, int] = {"reacher": 50}
DEFAULT_BRAX_TIME_LIMIT = 1000


def brax_env_names() -> tuple[str, ...]:
    """Names in Brax's environment registry (imports brax)."""
    brax_envs = import_brax_envs()
    return tuple(sorted(brax_envs._envs))  # noqa: SLF001 - Brax exposes no public listing


def _action_bounds(env: Any) -> tuple[np.ndarray, np.ndarray]:
    """The actuator ctrl range when Brax exposes a finite one, else [-1, 1]."""
    n = int(env.action_size)
    default = (-np.ones(n, np.float32), np.ones(n, np.float32))
    try:
        ctrl = np.asarray(env.sys.actuator.ctrl_range, np.float32)
    except AttributeError:
        return default
    if ctrl.shape != (n, 2) or not np.all(np.isfinite(ctrl)) or np.any(ctrl[:, 0] >= ctrl[:, 1]):
        return default
    return ctrl[:, 0].copy(), ctrl[:, 1].copy()


_OBS_SIZES: dict[tuple[str, str | None], int] = {}


def _observation_size(name: str, backend: str | None, env: Any) -> int:
    """Brax's observation size from an abstract trace of `reset` (~1 s), cached per (env, backend).

    Brax's own `env.observation_size` runs `reset` eagerly, op by op, which costs 20-40 s of
    small XLA compiles on a 2-core CPU for the reacher before training has even started.
    """
    key = (name, backend)
    if key not in _OBS_SIZES:
        with quiet_brax():
            obs = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs
        _OBS_SIZES[key] = int(obs.shape[-1])
    return _OBS_SIZES[key]


@dataclasses.dataclass(frozen=True)
class BraxEnv(JaxEnv):
    """A raw Brax env (no Brax training wrappers) as a `JaxEnv`.

    State: the Brax `State` pytree. obs [observation_size] f32; reward = Brax reward;
    `terminated = state.done`; `truncated` is always False (wrap in `TimeLimit`).
    `backend=None` uses `DEFAULT_BRAX_BACKENDS` for the env, else Brax's default.
    """

    name: str
    backend: str | None = None

    def __post_init__(self) -> None:
        brax_envs = import_brax_envs()
        if self.name not in brax_envs._envs:  # noqa: SLF001
            raise ValueError(f"unknown Brax env {self.name!r}; Brax envs are: {', '.join(brax_env_names())}")
        backend = self.backend if self.backend is not None else DEFAULT_BRAX_BACKENDS.get(self.name)
        kwargs = {} if backend is None else {"backend": backend}
        try:
            with quiet_brax():
                env = brax_envs.get_environment(self.name, **kwargs)
        except (ValueError, KeyError, NotImplementedError) as e:
            raise ValueError(f"could not build Brax env {self.name!r} with backend {backend!r}: {e}") from e
        # Not a dataclass field: eq/hash stay by (name, backend).
        object.__setattr__(self, "_brax_env", env)
        object.__setattr__(self, "_resolved_backend", backend)

    @property
    def brax_env(self) -> Any:
        """The underlying Brax env object."""
        return self._brax_env

    @functools.cached_property
    def spec(self) -> EnvSpec:
        low, high = _action_bounds(self._brax_env)
        limit = BRAX_STANDARD_TIME_LIMITS.get(self.name, DEFAULT_BRAX_TIME_LIMIT)
        obs_dim = _observation_size(self.name, self._resolved_backend, self._brax_env)
        return make_spec(f"brax:{self.name}", obs_dim, low, high, limit)

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]:
        with quiet_brax():
            state = self._brax_env.reset(key)
        return state, state.obs.astype(jnp.float32)

    def _clip(self, action: jax.Array) -> jax.Array:
        spec = self.spec
        a = jnp.asarray(action, jnp.float32).reshape((spec.action_dim,))
        return jnp.clip(a, jnp.asarray(spec.action_low), jnp.asarray(spec.action_high))

    def step(self, state: Any, action: jax.Array, key: jax.Array) -> tuple[Any, TimeStep]:
        del key  # Brax dynamics are deterministic.
        with quiet_brax():
            state = self._brax_env.step(state, self._clip(action))
        ts = TimeStep(
            obs=state.obs.astype(jnp.float32),
            reward=jnp.asarray(state.reward, jnp.float32),
            terminated=jnp.asarray(state.done) > 0.5,
            truncated=jnp.zeros((), jnp.bool_),
        )
        return state, ts


@dataclasses.dataclass(frozen=True)
class FixedTargetReacher(JaxEnv):
    """Brax reacher whose target is always at `target` = (x, y) instead of random.

    The arm is initialised exactly as Brax does it; only the target slide joints
    (q[2:]) are overwritten (velocity zeroed) and the pipeline re-initialised. The
    target appears in obs[4:6]. State/obs/action as `BraxEnv("reacher")`.
    """

    target: tuple[float, float]
    backend: str | None = None

    def __post_init__(self) -> None:
        target = tuple(float(v) for v in np.asarray(self.target, np.float64).reshape(-1))
        if len(target) != 2 or not all(np.isfinite(target)):
            raise ValueError(f"FixedTargetReacher: target must be a finite (x, y) pair, got {self.target!r}")
        object.__setattr__(self, "target", target)
        object.__setattr__(self, "_inner", BraxEnv("reacher", self.backend))

    @property
    def brax_env(self) -> Any:
        return self._inner.brax_env

    @functools.cached_property
    def spec(self) -> EnvSpec:
        return self._inner.spec

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]:
        env = self._inner.brax_env
        with quiet_brax():
            state = env.reset(key)
            ps = state.pipeline_state
            q = ps.q.at[2:].set(jnp.asarray(self.target, ps.q.dtype))
            qd = ps.qd.at[2:].set(0.0)
            ps = env.pipeline_init(q, qd)
        obs = env._get_obs(ps)  # noqa: SLF001 - reuse Brax's observation code
        state = state.replace(pipeline_state=ps, obs=obs)
        return state, obs.astype(jnp.float32)

    def step(self, state: Any, action: jax.Array, key: jax.Array) -> tuple[Any, TimeStep]:
        return self._inner.step(state, action, key)
