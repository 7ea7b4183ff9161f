"""The evaluation protocol: every episode of every seed played at once, each in its own env, gives
the returns of playing a seed's episodes one after another in one seeded env."""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium import spaces

from dmlac_jax import Config, train
from dmlac_jax.agents import make_agent
from dmlac_jax.envs import GymnasiumEnv
from dmlac_jax.evaluation import episode_returns

PROBE_ID = "DmlacEvaluationProbe-v0"
TINY = dict(policy_hidden=(8,), value_hidden=(8,), embed_dim=8, sa_hidden=(8,), batch_size=8, learning_starts=10,
            replay_capacity=64, progress=False)


class DriftProbe(gymnasium.Env):
    """``x`` starts uniform in [0, 1) and drifts by ``0.1 + 0.05 a`` a step; the episode terminates
    once ``x > 1`` (after a number of steps set by the start state and the actions) or is truncated
    after 6. Reward ``x - a^2``. Steps draw no random numbers."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(0.0, 1.0))
        return self._obs(), {}

    def _obs(self):
        return np.array([self.x, 1.0 - self.x], np.float32)

    def step(self, action):
        a = float(np.asarray(action).reshape(-1)[0])
        self.x += 0.1 + 0.05 * a
        return self._obs(), self.x - a * a, self.x > 1.0, False, {}


if PROBE_ID not in gymnasium.registry:
    gymnasium.register(PROBE_ID, entry_point=DriftProbe, max_episode_steps=6)


def one_env_after_another(config, agent_states, obs_dim, env_id, episodes, seed):
    """``[seeds, episodes]``: seed ``i``'s episodes played one after another in one env seeded
    ``seed + i``, one policy call per step (the protocol as a plain loop)."""
    spec = GymnasiumEnv(env_id).spec
    agent = make_agent(config, obs_dim, spec.action_low, spec.action_high)
    act = jax.jit(lambda s, o: jnp.clip(agent.act(s, o), spec.action_low, spec.action_high))
    out, lengths, truncated = [], [], 0
    for i in range(jax.tree.leaves(agent_states)[0].shape[0]):
        state = jax.tree.map(lambda x: x[i], agent_states)
        env = GymnasiumEnv(env_id, seed=seed + i, time_limit="standard")
        row = []
        for _ in range(episodes):
            obs, total, steps, done = env.reset(), 0.0, 0, False
            while not done:
                ts = env.step(np.asarray(act(state, obs)))
                total, obs, steps = total + float(ts.reward), ts.obs, steps + 1
                done = bool(ts.terminated or ts.truncated)
                truncated += bool(ts.truncated)
            row.append(total)
            lengths.append(steps)
        out.append(row)
        env.close()
    return np.array(out), lengths, truncated


@pytest.mark.parametrize("algo", ["ddpg", "sac", "mbac"])
def test_episodes_at_once_equal_episodes_one_after_another(algo):
    config = Config(env=PROBE_ID, algo=algo, num_seeds=2, total_steps=40, chunk_size=20, **TINY)
    r = train(config)
    expected, lengths, truncated = one_env_after_another(r.config, r.agent, r.obs_dim, PROBE_ID, 5, seed=70)
    assert len(set(lengths)) > 2 and 0 < truncated < len(lengths), lengths  # lanes end apart, both ways
    got = episode_returns(r.config, r.agent, r.obs_dim, r.action_low, PROBE_ID, 5, seed=70)
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    for lanes in (1, 2):  # two lanes: each plays episodes l, l + 2, ..., resetting twice between them
        np.testing.assert_allclose(episode_returns(r.config, r.agent, r.obs_dim, r.action_low, PROBE_ID, 5,
                                                   seed=70, lanes=lanes), expected, rtol=1e-6)
    with pytest.raises(ValueError, match="lanes must be an integer in"):
        episode_returns(r.config, r.agent, r.obs_dim, r.action_low, PROBE_ID, 5, seed=70, lanes=6)


def test_seed_offsets_pick_the_envs_seeds():
    config = Config(env=PROBE_ID, algo="ddpg", num_seeds=1, total_steps=20, chunk_size=20, **TINY)
    r = train(config)
    twice = jax.tree.map(lambda x: jnp.concatenate([x, x]), r.agent)
    expected, _, _ = one_env_after_another(r.config, twice, r.obs_dim, PROBE_ID, 3, seed=40)
    got = episode_returns(r.config, twice, r.obs_dim, r.action_low, PROBE_ID, 3, seed=39, seed_offsets=[1, 2])
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    assert not np.allclose(got[0], got[1])  # seeds 40 and 41 start elsewhere
