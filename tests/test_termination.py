"""Known termination rules (Config.termination="known"): each rule against its env's own
``terminated`` flags, the model ensemble's continuation from the rule, and the Config errors."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax import Config
from dmlac_jax.agents import make_agent
from dmlac_jax.envs import MountainCarContinuous
from dmlac_jax.envs.termination import KNOWN_TERMINATIONS, known_termination
from dmlac_jax.models import Normalizer

MUJOCO_RULES = [k for k in KNOWN_TERMINATIONS if k not in ("mountaincar", "MountainCarContinuous-v0")]


def _rollout_flags(env, steps, rng, perturb=None):
    """``(next_obs [T, S], terminated [T])`` of random actions, resetting after every episode end."""
    obs_list, flags = [], []
    env.reset(seed=int(rng.integers(1 << 30)))
    if perturb is not None:
        perturb(env.unwrapped)
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        obs_list.append(obs)
        flags.append(terminated)
        if terminated or truncated:
            env.reset()
            if perturb is not None:
                perturb(env.unwrapped)
    return np.asarray(obs_list, np.float64), np.asarray(flags)


def _lift_every_other(u):
    """Raise the body above its healthy height (Ant: z > 1) at every other reset, so that half of
    the episodes end at their first step (random actions rarely end an Ant episode)."""
    u.lifts = getattr(u, "lifts", 0) + 1
    if u.lifts % 2:
        qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
        qpos[2] = 1.5
        u.set_state(qpos, qvel)


@pytest.mark.parametrize("env_id", MUJOCO_RULES)
def test_mujoco_rule_matches_the_env_on_random_rollouts(env_id):
    env = gym.make(env_id)
    env.action_space.seed(0)
    rng = np.random.default_rng(0)
    obs, flags = _rollout_flags(env, 600, rng, perturb=_lift_every_other if env_id == "Ant-v5" else None)
    env.close()
    rule = np.asarray(jax.jit(known_termination(env_id))(jnp.asarray(obs, jnp.float32)))
    assert flags.any() and not flags.all(), "the rollouts must hold both outcomes to test the rule"
    np.testing.assert_array_equal(rule, flags)


def test_mountain_car_rule_matches_the_port_and_gymnasium_at_the_goal():
    # States around the goal (position 0.45, velocity 0) through both envs' own steps.
    positions = np.linspace(0.43, 0.47, 9)
    velocities = np.linspace(-0.004, 0.004, 9)
    port = MountainCarContinuous()
    gym_env = gym.make("MountainCarContinuous-v0").unwrapped
    gym_env.reset(seed=0)
    rule = known_termination("MountainCarContinuous-v0")
    seen = set()
    for p in positions:
        for v in velocities:
            for a in (-1.0, 0.0, 1.0):
                state = type(port.reset(jax.random.PRNGKey(0))[0])(jnp.float32(p), jnp.float32(v))
                _, ts = port.step(state, jnp.array([a], jnp.float32), jax.random.PRNGKey(0))
                assert bool(rule(ts.obs)) == bool(ts.terminated)
                gym_env.state = np.array([p, v])
                obs, _, terminated, _, _ = gym_env.step(np.array([a], np.float32))
                assert bool(rule(jnp.asarray(obs))) == terminated
                seen.add(terminated)
    assert seen == {True, False}


def test_rule_on_scaled_observations_undoes_the_scale():
    scaled = known_termination("mountaincar", obs_scale=(1.0, 10.0))
    obs = jnp.array([[0.46, 0.01], [0.46, -0.01], [0.40, 0.05]])  # raw units
    np.testing.assert_array_equal(scaled(obs * jnp.array([1.0, 10.0])), [True, False, False])


def test_model_continuation_is_one_minus_the_known_rule():
    config = Config(algo="mbac", env="mountaincar", termination="known", ensemble_size=3, model_hidden=(16,),
                    obs_scale=(1.0, 10.0))
    agent = make_agent(config, 2, np.array([-1.0], np.float32), np.array([1.0], np.float32))
    ensemble = agent.model
    params = ensemble.init_params(jax.random.PRNGKey(0))
    normalizer = Normalizer.zeros(2)
    # Scaled observations next to the goal: the members' random changes cross it either way.
    obs = jnp.stack([jnp.linspace(0.3, 0.6, 64), jnp.linspace(-0.5, 0.5, 64)], axis=-1)
    action = jnp.zeros((64, 1))
    next_obs, _, continuation = ensemble.step(params, normalizer, obs, action, jax.random.PRNGKey(1))
    raw = np.asarray(next_obs) / np.array([1.0, 10.0])
    expected = 1.0 - ((raw[:, 0] >= 0.45) & (raw[:, 1] >= 0.0))
    np.testing.assert_array_equal(np.asarray(continuation), expected)
    assert 0.0 < expected.mean() < 1.0


def test_known_termination_needs_an_env_with_a_rule():
    with pytest.raises(ValueError, match="termination.*known.*'pendulum'"):
        Config(algo="mbac", env="pendulum", termination="known")
    with pytest.raises(ValueError, match="no known termination rule for env 'HalfCheetah-v5'"):
        known_termination("HalfCheetah-v5")


def test_mbac_update_with_the_known_rule_leaves_the_continuation_head_untrained():
    from dmlac_jax.replay import Transition

    config = Config(algo="mbac", env="mountaincar", termination="known", policy_hidden=(16,), embed_dim=16,
                    sa_hidden=(16,), model_hidden=(16,), ensemble_size=2, horizon=2, batch_size=16,
                    replay_capacity=64)
    agent = make_agent(config, 2, np.array([-1.0], np.float32), np.array([1.0], np.float32))
    state = agent.init(jax.random.PRNGKey(0))
    replay = agent.replay_buffer.init(Transition(jnp.zeros(2), jnp.zeros(1), jnp.zeros(()), jnp.zeros(2),
                                                 jnp.zeros((), bool)))
    rng = np.random.default_rng(0)
    for _ in range(32):
        s = np.array([rng.uniform(0.3, 0.5), rng.uniform(-0.01, 0.01)], np.float32)
        nxt = s + np.array([s[1], 0.001], np.float32)
        tr = Transition(jnp.asarray(s), jnp.zeros(1), jnp.float32(0.0), jnp.asarray(nxt),
                        jnp.bool_(bool(MountainCarContinuous().terminated(jnp.asarray(nxt)))))
        state, replay = agent.observe(state, tr), agent.replay_buffer.add(replay, tr)
    new, _, metrics = jax.jit(agent.update_once)(state, replay, jax.random.PRNGKey(1))
    assert all(np.isfinite(float(v)) for v in metrics.values()), metrics
    # The continuation logit is the output layer's last column; no cross-entropy reaches it, so
    # Adam leaves it exactly as it was while the change and reward columns move.
    before, after = (m.params["params"]["mlp"]["Dense_1"] for m in (state.model, new.model))
    for name in ("kernel", "bias"):
        np.testing.assert_array_equal(after[name][..., -1], before[name][..., -1])
        assert np.all(np.any(np.asarray(after[name][..., :-1] != before[name][..., :-1]).reshape(2, -1), axis=1))
