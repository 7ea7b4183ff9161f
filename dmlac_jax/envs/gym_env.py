"""Host-side (numpy) adapter for any Gymnasium env id with a continuous Box action space."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import sys

import numpy as np

from dmlac_jax.envs.base import EnvSpec, TimeStep, make_spec
from dmlac_jax.envs.quiet import mujoco_compiler_warnings_once, no_mujoco_log_file
from dmlac_jax.envs.wrappers import HostEpisodicRule

TIME_LIMIT_CHOICES = ("none", "standard")


def _check_time_limit(time_limit: str) -> None:
    if time_limit not in TIME_LIMIT_CHOICES:
        raise ValueError(f"time_limit must be one of {TIME_LIMIT_CHOICES}, got {time_limit!r}")


class GymnasiumEnv:
    """A Gymnasium env behind the same reset/step vocabulary as `JaxEnv`, on the host.

    `reset() -> obs` float32 [obs_dim]; `step(action) -> TimeStep` of numpy values
    (obs [obs_dim] f32, reward f32, terminated/truncated bool; never both True).
    The first reset is seeded with `seed`; later resets continue the env's RNG.
    Actions are clipped to the Box bounds before stepping.

    time_limit: "none" builds the env without Gymnasium's TimeLimit (never
    truncates); "standard" keeps the registered `max_episode_steps`.
    obs_scale: optional elementwise observation multiplier [obs_dim].
    episodic_pendulum: apply the `EpisodicPendulum` termination rule (defaults
    window=100, threshold=-0.1, min_steps=100) on the host.
    reacher_target: (x, y) to pin a Reacher env's goal after every reset.
    render: build the env with ``render_mode="rgb_array"`` for :meth:`render`.
    """

    def __init__(
        self,
        env_id: str,
        seed: int = 0,
        time_limit: str = "none",
        obs_scale: Sequence[float] | None = None,
        episodic_pendulum: bool = False,
        reacher_target: Sequence[float] | None = None,
        render: bool = False,
    ) -> None:
        import gymnasium

        _check_time_limit(time_limit)
        self.env_id = env_id
        self._seed: int | None = int(seed)
        try:
            registered = gymnasium.spec(env_id)
            if "mujoco" in str(registered.entry_point):  # before the build, whose compiler may warn
                no_mujoco_log_file()
            # max_episode_steps=-1 tells gymnasium.make to skip the TimeLimit wrapper.
            kwargs: dict[str, Any] = {"max_episode_steps": -1} if time_limit == "none" else {}
            if render:
                kwargs["render_mode"] = "rgb_array"
            with mujoco_compiler_warnings_once(env_id):  # an evaluation builds 10 envs per seed
                env = gymnasium.make(env_id, **kwargs)
            if "mujoco" in sys.modules:  # MuJoCo warnings to the console only, no MUJOCO_LOG.TXT in the cwd
                # (an env of another package may load MuJoCo too)
                no_mujoco_log_file()
        except gymnasium.error.UnregisteredEnv as e:
            raise ValueError(f"unknown Gymnasium env id {env_id!r}: {e}") from e
        except gymnasium.error.Error as e:
            raise ValueError(f"could not make Gymnasium env {env_id!r}: {e}") from e

        try:
            self._validate(env)
        except ValueError:
            env.close()
            raise
        self.env = env

        act = env.action_space
        obs_dim = int(env.observation_space.shape[0])
        self._low = np.asarray(act.low, np.float32)
        self._high = np.asarray(act.high, np.float32)
        self._spec = make_spec(env_id, obs_dim, self._low, self._high, registered.max_episode_steps)

        self._obs_scale: np.ndarray | None = None
        if obs_scale is not None:
            scale = np.asarray(obs_scale, np.float32).reshape(-1)
            if scale.shape != (obs_dim,):
                raise ValueError(f"{env_id}: obs_scale has {scale.size} entries but obs_dim is {obs_dim}")
            self._obs_scale = scale

        self._episodic = HostEpisodicRule() if episodic_pendulum else None

        self._target: np.ndarray | None = None
        if reacher_target is not None:
            target = np.asarray(reacher_target, np.float64).reshape(-1)
            if target.shape != (2,) or not np.all(np.isfinite(target)):
                raise ValueError(f"{env_id}: reacher_target must be a finite (x, y) pair, got {reacher_target!r}")
            u = env.unwrapped
            try:
                joints = [u.model.joint(n) for n in ("target_x", "target_y")]
                self._target_qpos = [int(j.qposadr[0]) for j in joints]
                self._target_qvel = [int(j.dofadr[0]) for j in joints]
            except (AttributeError, KeyError) as e:
                raise ValueError(
                    f"{env_id}: reacher_target is only supported for MuJoCo Reacher envs (e.g. Reacher-v5), "
                    "which have target_x/target_y joints"
                ) from e
            self._target = target

    def render(self) -> np.ndarray:
        """The current frame ``[H, W, 3]`` uint8 (the env was built with ``render=True``); a
        ``RuntimeError`` that says why where this machine cannot render the env."""
        if self.env.render_mode != "rgb_array":
            raise ValueError(f"{self.env_id}: built without render=True, so it has no frames")
        try:
            frame = self.env.render()
        except Exception as e:  # noqa: BLE001 — no display / GL context: one clear line
            raise RuntimeError(
                f"{self.env_id} cannot render on this machine ({type(e).__name__}: {e}); MuJoCo envs render "
                "offscreen with MUJOCO_GL=egl (a GPU driver) or MUJOCO_GL=osmesa (software)") from e
        return np.asarray(frame, np.uint8)

    def _validate(self, env: Any) -> None:
        from gymnasium import spaces

        eid, act, obs = self.env_id, env.action_space, env.observation_space
        if isinstance(act, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
            raise ValueError(
                f"{eid}: discrete action space {act}; DMLAC/DDPG need a continuous Box action space"
            )
        if not isinstance(act, spaces.Box):
            raise ValueError(f"{eid}: action space {act} is not a Box; DMLAC/DDPG need a continuous Box action space")
        if len(act.shape) != 1:
            raise ValueError(f"{eid}: action Box must be 1-D, got shape {act.shape}")
        if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
            raise ValueError(
                f"{eid}: action Box is unbounded (low={act.low}, high={act.high}); finite bounds are required"
            )
        if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
            raise ValueError(f"{eid}: observation space {obs} is not a flat (1-D) Box")

    @property
    def spec(self) -> EnvSpec:
        return self._spec

    def _obs(self, obs: Any) -> np.ndarray:
        obs = np.asarray(obs, np.float32).reshape(-1)
        return obs * self._obs_scale if self._obs_scale is not None else obs

    def _pin_target(self) -> np.ndarray:
        # Same as Gymnasium's reset_model but with our goal instead of a sampled one.
        u = self.env.unwrapped
        qpos = np.array(u.data.qpos, np.float64).reshape(-1)
        qvel = np.array(u.data.qvel, np.float64).reshape(-1)
        qpos[self._target_qpos] = self._target
        qvel[self._target_qvel] = 0.0
        u.set_state(qpos, qvel)
        u.goal = self._target.copy()  # keep Gymnasium's own record consistent
        return u._get_obs()  # noqa: SLF001

    def reset(self) -> np.ndarray:
        """Starts an episode; returns obs float32 [obs_dim]."""
        if self._seed is not None:
            obs, _ = self.env.reset(seed=self._seed)
            self._seed = None
        else:
            obs, _ = self.env.reset()
        if self._target is not None:
            obs = self._pin_target()
        if self._episodic is not None:
            self._episodic.reset()
        return self._obs(obs)

    def step(self, action: np.ndarray) -> TimeStep:
        """Steps with `action` [action_dim] (clipped to bounds); returns numpy `TimeStep`."""
        a = np.clip(np.asarray(action, np.float32).reshape(self._low.shape), self._low, self._high)
        obs, reward, terminated, truncated, _ = self.env.step(a)
        terminated = bool(terminated)
        if self._episodic is not None:
            terminated = self._episodic.step(float(reward)) or terminated
        return TimeStep(
            obs=self._obs(obs),
            reward=np.float32(reward),
            terminated=np.bool_(terminated),
            truncated=np.bool_(bool(truncated) and not terminated),
        )

    def close(self) -> None:
        self.env.close()
