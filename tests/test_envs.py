"""Tests for dmlac_jax.envs: ports vs Gymnasium, wrappers, vmap, Brax adapter, host adapter."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax.envs import (
    JAX_ENV_NAMES,
    EnvSpec,
    EpisodicPendulum,
    GymnasiumEnv,
    JaxEnv,
    MountainCarContinuous,
    ObservationScale,
    Pendulum,
    TimeLimit,
    TimeStep,
    is_gymnasium_id,
    make_env,
)
from dmlac_jax.envs.base import make_spec
from dmlac_jax.envs.mountain_car import MountainCarState
from dmlac_jax.envs.wrappers import HostEpisodicRule

KEY = jax.random.PRNGKey(0)


def _rollout_fn(env: JaxEnv, n: int, jit: bool = True):
    """(key, actions [n, A]) -> (reset obs, states before each step, TimeSteps), from `env.reset(key)`."""

    def rollout(key, actions):
        state, obs0 = env.reset(key)

        def body(s, a):
            s2, ts = env.step(s, a, key)
            return s2, (s, ts)

        _, (states, ts) = jax.lax.scan(body, state, actions)
        return obs0, states, ts

    return jax.jit(rollout) if jit else rollout


# --------------------------------------------------------------------------- Pendulum


@pytest.fixture(scope="module")
def pendulum_rollout():
    n = 300
    actions = np.random.default_rng(0).uniform(-3.0, 3.0, size=(n, 1)).astype(np.float32)  # beyond [-2, 2] too
    obs0, states, ts = _rollout_fn(Pendulum(), n)(jax.random.PRNGKey(7), jnp.asarray(actions))
    return actions, np.asarray(obs0), jax.tree.map(np.asarray, states), jax.tree.map(np.asarray, ts)


def test_pendulum_matches_gymnasium_stepwise(pendulum_rollout):
    # Gymnasium integrates in float64, we in float32: re-sync Gymnasium to our state
    # before every step so per-step errors are float32 rounding only (~1e-6).
    actions, _, states, ts = pendulum_rollout
    genv = gym.make("Pendulum-v1", max_episode_steps=-1).unwrapped
    genv.reset(seed=0)
    for t in range(len(actions)):
        genv.state = np.array([states.th[t], states.thdot[t]], dtype=np.float64)
        gobs, grew, gterm, gtrunc, _ = genv.step(actions[t])
        np.testing.assert_allclose(ts.obs[t], gobs, atol=1e-5, rtol=1e-6)
        np.testing.assert_allclose(ts.reward[t], grew, atol=1e-5, rtol=1e-5)
        assert not ts.terminated[t] and not ts.truncated[t] and not gterm and not gtrunc
    assert ts.obs.dtype == np.float32 and ts.reward.dtype == np.float32


def test_pendulum_matches_gymnasium_free_running(pendulum_rollout):
    # Free-running from the same initial state: identical up to float32-vs-float64
    # drift, which the dynamics amplify from ~1e-7 per step to ~1e-4..1e-3 after
    # 300 steps; the first 20 steps stay within 1e-5.
    actions, obs0, states, ts = pendulum_rollout
    genv = gym.make("Pendulum-v1", max_episode_steps=-1).unwrapped
    genv.reset(seed=0)
    genv.state = np.array([states.th[0], states.thdot[0]], dtype=np.float64)
    np.testing.assert_allclose(obs0, genv._get_obs(), atol=1e-6)
    gobs, grew = [], []
    for a in actions:
        o, r, *_ = genv.step(a)
        gobs.append(o)
        grew.append(r)
    gobs, grew = np.array(gobs), np.array(grew)
    np.testing.assert_allclose(ts.obs[:20], gobs[:20], atol=1e-5)
    np.testing.assert_allclose(ts.reward[:20], grew[:20], atol=1e-5, rtol=1e-5)
    print("free-running max |obs diff|", np.abs(ts.obs - gobs).max(), "max |reward diff|", np.abs(ts.reward - grew).max())
    np.testing.assert_allclose(ts.obs, gobs, atol=1e-2)
    np.testing.assert_allclose(ts.reward, grew, atol=5e-2)


def test_pendulum_reset_distribution():
    states, obs = jax.jit(jax.vmap(Pendulum().reset))(jax.random.split(KEY, 2000))
    th, thdot = np.asarray(states.th), np.asarray(states.thdot)
    assert th.dtype == np.float32 and obs.shape == (2000, 3) and obs.dtype == jnp.float32
    assert th.min() >= -np.pi and th.max() <= np.pi and th.min() < -0.95 * np.pi and th.max() > 0.95 * np.pi
    assert thdot.min() >= -1 and thdot.max() <= 1 and thdot.min() < -0.95 and thdot.max() > 0.95
    np.testing.assert_allclose(np.asarray(obs), np.stack([np.cos(th), np.sin(th), thdot], -1), atol=1e-6)


# --------------------------------------------------------------------------- MountainCar


@pytest.fixture(scope="module")
def mountain_car_rollout_fn():
    env = MountainCarContinuous()

    @jax.jit
    def rollout(key, actions, bang_bang):
        state, _ = env.reset(key)

        def body(s, a):
            # Bang-bang energy pumping (push along the velocity) reaches the goal;
            # scaled by 1.3 so the force clipping is exercised too.
            bb = jnp.where(s.velocity >= 0, 1.3, -1.3).reshape((1,))
            a = jnp.where(bang_bang, bb, a)
            s2, ts = env.step(s, a, key)
            return s2, (s, a, ts)

        _, out = jax.lax.scan(body, state, actions)
        return out

    return lambda key, actions, bb: jax.tree.map(np.asarray, rollout(key, jnp.asarray(actions), bb))


def _check_mountain_car_against_gym(states, actions, ts):
    genv = gym.make("MountainCarContinuous-v0", max_episode_steps=-1).unwrapped
    genv.reset(seed=0)
    for t in range(len(actions)):
        genv.state = np.array([states.position[t], states.velocity[t]], dtype=np.float32)
        gobs, grew, gterm, _, _ = genv.step(actions[t])
        np.testing.assert_allclose(ts.obs[t], gobs, atol=1e-6)
        np.testing.assert_allclose(ts.reward[t], grew, atol=1e-5, rtol=1e-6)
        assert bool(ts.terminated[t]) == gterm, t


def test_mountain_car_matches_gymnasium_random(mountain_car_rollout_fn):
    actions = np.random.default_rng(1).uniform(-1.5, 1.5, size=(400, 1)).astype(np.float32)
    states, acts, ts = mountain_car_rollout_fn(jax.random.PRNGKey(3), actions, False)
    np.testing.assert_array_equal(acts, actions)
    _check_mountain_car_against_gym(states, acts, ts)


def test_mountain_car_reaches_goal_and_terminates(mountain_car_rollout_fn):
    states, acts, ts = mountain_car_rollout_fn(jax.random.PRNGKey(4), np.zeros((400, 1), np.float32), True)
    assert ts.terminated.any()
    t_goal = int(np.argmax(ts.terminated))
    assert ts.obs[t_goal, 0] >= 0.45 and ts.obs[t_goal, 1] >= 0
    assert not ts.terminated[:t_goal].any()
    np.testing.assert_allclose(ts.reward[t_goal], 100.0 - 0.1 * 1.3**2, rtol=1e-6)
    _check_mountain_car_against_gym(states, acts, ts)


def test_mountain_car_left_wall_and_reset():
    env = MountainCarContinuous()
    state = MountainCarState(jnp.float32(-1.15), jnp.float32(-0.06))
    new_state, ts = env.step(state, jnp.array([-1.0]), KEY)
    assert float(new_state.position) == np.float32(-1.2) and float(new_state.velocity) == 0.0
    genv = gym.make("MountainCarContinuous-v0", max_episode_steps=-1).unwrapped
    genv.reset(seed=0)
    genv.state = np.array([-1.15, -0.06], dtype=np.float32)
    gobs, *_ = genv.step(np.array([-1.0], np.float32))
    np.testing.assert_allclose(np.asarray(ts.obs), gobs, atol=1e-7)

    states, obs = jax.vmap(env.reset)(jax.random.split(KEY, 500))
    pos = np.asarray(states.position)
    assert pos.min() >= -0.6 and pos.max() <= -0.4 and np.all(np.asarray(states.velocity) == 0)
    assert env.spec.standard_time_limit == 999 and env.spec.obs_dim == 2


# --------------------------------------------------------------------------- Wrappers


class _FakeState(NamedTuple):
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class ScriptedEnv(JaxEnv):
    """Fake env: obs [1] = step count, reward = rewards[t] (last entry repeated), terminates at step `term_at`."""

    rewards: tuple[float, ...] = (0.0,)
    term_at: int = -1

    @functools.cached_property
    def spec(self) -> EnvSpec:
        return make_spec("scripted", 1, [-1.0], [1.0], None)

    def reset(self, key):
        return _FakeState(jnp.zeros((), jnp.int32)), jnp.zeros((1,), jnp.float32)

    def step(self, state, action, key):
        r = jnp.asarray(self.rewards, jnp.float32)[jnp.minimum(state.t, len(self.rewards) - 1)]
        t = state.t + 1
        return _FakeState(t), TimeStep(t.astype(jnp.float32)[None], r, t == self.term_at, jnp.zeros((), bool))


def _flags(env: JaxEnv, n: int):
    _, _, ts = _rollout_fn(env, n)(KEY, jnp.zeros((n, 1)))
    return np.asarray(ts.terminated), np.asarray(ts.truncated)


def test_time_limit_truncates_at_max_steps_and_resets():
    env = TimeLimit(Pendulum(), 5)
    state, _ = env.reset(KEY)
    trunc = []
    for _ in range(7):
        state, ts = env.step(state, jnp.zeros(1), KEY)
        trunc.append(bool(ts.truncated))
    assert trunc == [False] * 4 + [True] * 3
    assert int(env.reset(KEY)[0].t) == 0
    # Termination takes precedence: never both flags.
    term, trunc = _flags(TimeLimit(ScriptedEnv(term_at=3), 3), 4)
    assert term.tolist() == [False, False, True, False] and trunc.tolist() == [False, False, False, True]
    with pytest.raises(ValueError):
        TimeLimit(Pendulum(), 0)


def test_observation_scale():
    base, scaled = MountainCarContinuous(), ObservationScale(MountainCarContinuous(), (1.0, 10.0))
    s0, o0 = base.reset(KEY)
    s1, o1 = scaled.reset(KEY)
    np.testing.assert_allclose(np.asarray(o1), np.asarray(o0) * [1, 10], rtol=1e-6)
    _, t0 = base.step(s0, jnp.ones(1), KEY)
    _, t1 = scaled.step(s1, jnp.ones(1), KEY)
    np.testing.assert_allclose(np.asarray(t1.obs), np.asarray(t0.obs) * [1, 10], rtol=1e-6)
    assert float(t1.obs[1]) != 0.0
    with pytest.raises(ValueError, match="obs_dim"):
        ObservationScale(base, (1.0, 2.0, 3.0))


def test_episodic_pendulum_shortest_episode_is_101_steps():
    # Reward 0 always: the mean condition holds from the start, so only min_steps binds.
    term, _ = _flags(EpisodicPendulum(ScriptedEnv((0.0,))), 150)
    assert int(np.argmax(term)) + 1 == 101 and not term[:100].any()


def test_episodic_pendulum_window_semantics_match_host_rule():
    # 100 steps of -1, then 0: the window (checked before adding the current
    # reward) holds 200-j entries of -1 at 0-based step j, so mean > -0.1 first at
    # j = 191, i.e. the episode lasts 192 steps (at j = 190 the mean is exactly
    # -0.1, not above the threshold).
    rewards = (-1.0,) * 100 + (0.0,)
    term, _ = _flags(EpisodicPendulum(ScriptedEnv(rewards)), 250)
    assert int(np.argmax(term)) + 1 == 192
    rule = HostEpisodicRule()
    host = [rule.step(rewards[min(t, len(rewards) - 1)]) for t in range(250)]
    assert host.index(True) + 1 == 192
    # The window is cleared on reset.
    rule.reset()
    assert rule.t == 0 and not rule.rewards.any()
    # A pendulum that keeps falling (large costs) never terminates.
    term, _ = _flags(EpisodicPendulum(Pendulum()), 150)
    assert not term.any()


def test_vmap_over_seeds_matches_single():
    env = make_env("pendulum-episodic", time_limit="standard")
    keys = jax.random.split(KEY, 3)
    actions = jnp.array([[0.5], [-3.0], [1.7]])
    vs, vo = jax.jit(jax.vmap(env.reset))(keys)
    vs2, vts = jax.jit(jax.vmap(env.step))(vs, actions, keys)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    for i in range(3):
        s, o = reset(keys[i])
        s2, ts = step(s, actions[i], keys[i])
        np.testing.assert_allclose(np.asarray(vo[i]), np.asarray(o), rtol=1e-6)
        for a, b in zip(jax.tree.leaves(jax.tree.map(lambda x: x[i], vts)), jax.tree.leaves(ts)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)
        for a, b in zip(jax.tree.leaves(jax.tree.map(lambda x: x[i], vs2)), jax.tree.leaves(s2)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)


def test_envs_hashable_and_equal_by_config():
    a, b = make_env("mountaincar", time_limit="standard", obs_scale=(1, 10)), make_env(
        "mountaincar", time_limit="standard", obs_scale=(1.0, 10.0)
    )
    assert a == b and hash(a) == hash(b) and a != make_env("mountaincar")
    assert hash(a.spec) == hash(b.spec) and a.spec == b.spec
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.max_steps = 3  # type: ignore[misc]
    # Usable as a static jit argument.
    f = jax.jit(lambda env, k: env.reset(k)[1], static_argnums=0)
    np.testing.assert_allclose(np.asarray(f(a, KEY)), np.asarray(f(b, KEY)))


# --------------------------------------------------------------------------- Registry


def test_make_env_registry_and_errors():
    assert set(JAX_ENV_NAMES) >= {"pendulum", "pendulum-episodic", "mountaincar", "reacher"}
    assert isinstance(make_env("pendulum"), Pendulum)
    tl = make_env("pendulum", time_limit="standard")
    assert isinstance(tl, TimeLimit) and tl.max_steps == 200
    assert make_env("mountaincar", time_limit="standard").max_steps == 999
    assert make_env("pendulum-episodic").spec.name == "pendulum-episodic"
    with pytest.raises(ValueError, match="pendulum.*Pendulum-v1"):
        make_env("cartpole")
    with pytest.raises(ValueError, match="time_limit"):
        make_env("pendulum", time_limit="gym")
    with pytest.raises(ValueError, match="GymnasiumEnv"):
        make_env("Pendulum-v1")
    with pytest.raises(ValueError, match="reacher_target"):
        make_env("pendulum", reacher_target=(0.1, 0.1))
    with pytest.raises(ValueError, match="Brax envs are"):
        make_env("brax:nope")


def test_is_gymnasium_id():
    for n in ("Pendulum-v1", "Reacher-v5", "MountainCarContinuous-v0", "ale_py:Pong-v5"):
        assert is_gymnasium_id(n), n
    for n in ("pendulum", "reacher", "brax:reacher", "Pendulum", "Pendulum-v", "pendulum-episodic"):
        assert not is_gymnasium_id(n), n


def test_import_does_not_import_brax():
    import subprocess
    import sys

    code = "import sys, dmlac_jax.envs; assert 'brax' not in sys.modules, 'brax imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


# --------------------------------------------------------------------------- Brax

BRAX_TARGET = (0.12, -0.07)


@pytest.fixture(scope="module")
def brax_reacher():
    """One standard-time-limit Brax reacher and one fixed-target one, each compiled once."""
    env = make_env("reacher", time_limit="standard")
    fixed = make_env("reacher", reacher_target=BRAX_TARGET)
    n = 4
    actions = jnp.asarray(np.random.default_rng(0).uniform(-2, 2, size=(n, 2)), jnp.float32)
    plain = jax.tree.map(np.asarray, _rollout_fn(env, n)(KEY, actions))
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    fixed_out = jax.tree.map(np.asarray, jax.jit(jax.vmap(_rollout_fn(fixed, n, jit=False), (0, None)))(keys, actions))
    return env, fixed, plain, fixed_out


@pytest.mark.slow
def test_brax_reacher_steps(brax_reacher):
    env, _, (obs0, _, ts), _ = brax_reacher
    spec = env.spec
    assert spec.obs_dim == 11 and spec.action_dim == 2 and spec.standard_time_limit == 50
    np.testing.assert_array_equal(spec.action_low, [-1, -1])
    np.testing.assert_array_equal(spec.action_high, [1, 1])
    assert obs0.shape == (11,) and ts.obs.shape == (4, 11) and ts.reward.shape == (4,)
    assert ts.obs.dtype == np.float32 and ts.reward.dtype == np.float32 and ts.terminated.dtype == np.bool_
    assert np.all(np.isfinite(ts.obs)) and np.all(np.isfinite(ts.reward))
    assert np.all(ts.reward <= 0) and not ts.terminated.any() and not ts.truncated.any()
    assert np.abs(ts.obs[:, :4]).max() <= 1.0 + 1e-6  # cos/sin of the joint angles
    assert np.linalg.norm(obs0[4:6]) <= 0.2 + 1e-6  # Brax's random target


@pytest.mark.slow
def test_brax_fixed_target_reacher(brax_reacher):
    _, fixed, _, (obs0, _, ts) = brax_reacher
    np.testing.assert_allclose(obs0[:, 4:6], np.broadcast_to(BRAX_TARGET, (3, 2)), atol=1e-6)
    np.testing.assert_allclose(ts.obs[:, -1, 4:6], np.broadcast_to(BRAX_TARGET, (3, 2)), atol=1e-5)
    assert np.ptp(obs0[:, 0]) > 1e-4  # arm init still random across keys
    assert np.all(np.isfinite(ts.obs))
    assert fixed.target == BRAX_TARGET


# --------------------------------------------------------------------------- Gymnasium host adapter


def test_gymnasium_pendulum_time_limits():
    env = GymnasiumEnv("Pendulum-v1", seed=0, time_limit="none")
    assert env.spec.standard_time_limit == 200 and env.spec.obs_dim == 3 and env.spec.action_dim == 1
    obs = env.reset()
    assert obs.dtype == np.float32 and obs.shape == (3,)
    for _ in range(250):
        ts = env.step(np.array([5.0]))  # clipped to 2
        assert not ts.truncated and not ts.terminated
    assert ts.obs.dtype == np.float32 and isinstance(ts.reward, np.float32)

    env = GymnasiumEnv("Pendulum-v1", seed=0, time_limit="standard")
    env.reset()
    trunc = [bool(env.step(np.zeros(1)).truncated) for _ in range(200)]
    assert trunc.index(True) == 199 and sum(trunc) == 1
    with pytest.raises(ValueError, match="time_limit"):
        GymnasiumEnv("Pendulum-v1", seed=0, time_limit="forever")


def test_gymnasium_seeding_and_obs_scale():
    a = GymnasiumEnv("MountainCarContinuous-v0", seed=3, obs_scale=(1.0, 10.0))
    b = GymnasiumEnv("MountainCarContinuous-v0", seed=3)
    oa, ob = a.reset(), b.reset()
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(a.reset(), oa)  # second reset continues the RNG
    b.reset()
    ta, tb = a.step(np.ones(1)), b.step(np.ones(1))
    np.testing.assert_allclose(ta.obs, tb.obs * [1, 10], rtol=1e-6)


def test_gymnasium_validation_errors():
    with pytest.raises(ValueError, match="CartPole-v1.*discrete.*continuous Box"):
        GymnasiumEnv("CartPole-v1", seed=0)
    with pytest.raises(ValueError, match="NoSuchEnv-v0"):
        GymnasiumEnv("NoSuchEnv-v0", seed=0)
    with pytest.raises(ValueError, match="unbounded"):
        GymnasiumEnv("DmlacTestUnbounded-v0", seed=0)
    with pytest.raises(ValueError, match="flat"):
        GymnasiumEnv("DmlacTestImageObs-v0", seed=0)
    with pytest.raises(ValueError, match="Reacher"):
        GymnasiumEnv("Pendulum-v1", seed=0, reacher_target=(0.1, 0.1))


class _ToyEnv(gym.Env):
    def __init__(self, act_high: float = 1.0, obs_shape: tuple[int, ...] = (2,)):
        self.action_space = gym.spaces.Box(-act_high, act_high, (1,), np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, obs_shape, np.float32)


gym.register("DmlacTestUnbounded-v0", entry_point=_ToyEnv, kwargs={"act_high": np.inf})
gym.register("DmlacTestImageObs-v0", entry_point=_ToyEnv, kwargs={"obs_shape": (4, 4)})


def test_gymnasium_reacher_fixed_target():
    target = (0.1, -0.12)
    env = GymnasiumEnv("Reacher-v5", seed=1, time_limit="standard", reacher_target=target)
    assert env.spec.standard_time_limit == 50 and env.spec.obs_dim == 10
    u = env.env.unwrapped
    arms = []
    for _ in range(2):
        obs = env.reset()
        arms.append(obs[:4])
        np.testing.assert_allclose(obs[4:6], target, atol=1e-6)
        np.testing.assert_allclose(u.get_body_com("target")[:2], target, atol=1e-6)
        np.testing.assert_allclose(obs[8:10], (u.get_body_com("fingertip") - u.get_body_com("target"))[:2], atol=1e-6)
        for _ in range(5):
            ts = env.step(np.random.default_rng(0).uniform(-1, 1, 2))
        np.testing.assert_allclose(ts.obs[4:6], target, atol=1e-6)
        assert ts.obs.dtype == np.float32
    assert not np.allclose(arms[0], arms[1])


def test_gymnasium_episodic_pendulum_option():
    env = GymnasiumEnv("Pendulum-v1", seed=0, episodic_pendulum=True)
    env.reset()
    # Held near the bottom the costs are large: the rule must never fire.
    assert not any(bool(env.step(np.zeros(1)).terminated) for _ in range(150))
    assert env._episodic is not None and env._episodic.t == 150
    env.reset()
    assert env._episodic.t == 0


def test_a_machine_that_cannot_render_gets_one_clear_error(monkeypatch):
    env = GymnasiumEnv("Pendulum-v1", render=True, time_limit="standard")
    env.reset()
    assert env.render().shape == (500, 500, 3)  # classic control renders in software

    def no_gl():
        raise OSError("no OpenGL context")

    monkeypatch.setattr(env.env, "render", no_gl)
    with pytest.raises(RuntimeError, match="Pendulum-v1 cannot render on this machine .*no OpenGL context.*MUJOCO_GL"):
        env.render()
    with pytest.raises(ValueError, match="render=True"):
        GymnasiumEnv("Pendulum-v1").render()
    env.close()
