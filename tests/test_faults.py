"""Faults as a user meets them: a damaged checkpoint, an environment that raises or returns
NaN, a run with no update, the default time limit, and a short ``repr`` of a result."""

import dataclasses

import gymnasium
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax import Config, EnvironmentFailed, train
from dmlac_jax import checkpoint as ckpt
from dmlac_jax.cli import main
from dmlac_jax.envs import Wrapper, make_env
from dmlac_jax.envs.base import TimeStep

TINY = dict(policy_hidden=(16,), value_hidden=(16,), embed_dim=16, sa_hidden=(16,), batch_size=16,
            updates_per_step=2, learning_starts=20, replay_capacity=1_000, progress=False)


class _FaultyPendulum(gymnasium.Wrapper):
    """Gymnasium's Pendulum that, from its ``fault_at``-th step on, raises or returns ``nan``."""

    def __init__(self, fault="raise", fault_at=30):
        super().__init__(gymnasium.make("Pendulum-v1", max_episode_steps=-1))
        self.fault, self.fault_at, self.steps = fault, fault_at, 0

    def step(self, action):
        self.steps += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.steps >= self.fault_at:
            if self.fault == "raise":
                raise RuntimeError("the simulator exploded")
            obs = obs.copy()
            obs[1] = np.nan
        return obs, reward, terminated, truncated, info


for _fault in ("raise", "nan"):
    gymnasium.register(f"FaultyPendulum{_fault.title()}-v0", entry_point=_FaultyPendulum,
                       kwargs={"fault": _fault})


@pytest.mark.parametrize("fault, words", [("raise", "raised at step 29 of seed 0.*exploded"),
                                          ("nan", "non-finite observation or reward at step 29 of seed 0")])
def test_gymnasium_env_fault_stops_with_one_line_and_keeps_the_last_checkpoint(tmp_path, fault, words):
    config = Config(env=f"FaultyPendulum{fault.title()}-v0", **{**TINY, "total_steps": 50, "chunk_size": 25,
                                                                "num_seeds": 2})
    with pytest.raises(EnvironmentFailed, match=words):
        train(config, checkpoint_dir=str(tmp_path))
    assert ckpt.read_header(str(tmp_path))[1] == 25  # the chunk before the fault


@dataclasses.dataclass(frozen=True)
class _NanRewardAfter(Wrapper):
    """A pure-JAX env whose reward becomes NaN once its state's step count reaches ``at``."""

    at: int = 0

    def reset(self, key):
        state, obs = self.env.reset(key)
        return (state, jnp.int32(0)), obs

    def step(self, state, action, key):
        inner, count = state
        inner, ts = self.env.step(inner, action, key)
        reward = jnp.where(count + 1 >= self.at, jnp.nan, ts.reward)
        return (inner, count + 1), TimeStep(ts.obs, reward, ts.terminated, ts.truncated)


@pytest.mark.slow
def test_jax_env_returning_nan_names_the_step_and_seed(monkeypatch, tmp_path):
    import dmlac_jax.training.setup as setup

    monkeypatch.setattr(setup, "make_env", lambda *a, **k: _NanRewardAfter(make_env(*a, **k), 55))
    config = Config.preset("pendulum", **{**TINY, "total_steps": 80, "chunk_size": 40, "num_seeds": 2})
    with pytest.raises(EnvironmentFailed, match="at step 54 of seed 0"):
        train(config, checkpoint_dir=str(tmp_path))
    assert ckpt.read_header(str(tmp_path))[1] == 40


@pytest.mark.slow
def test_damaged_checkpoint_is_named_and_the_fix_offered(tmp_path):
    settings = {**TINY, "total_steps": 80, "chunk_size": 40}
    config = Config.preset("pendulum", **settings)
    args = ["train", "--preset", "pendulum", "--out", str(tmp_path), "--no-progress",
            *[f"--set={k}={','.join(map(str, v)) if isinstance(v, tuple) else v}"
              for k, v in settings.items() if k != "progress"]]
    assert main(args) == 0
    file = tmp_path / "checkpoint" / ckpt.FILENAME
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
    with pytest.raises(ckpt.CheckpointDamaged, match=r"checkpoint\.msgpack.*damaged.*--no-resume"):
        train(config, checkpoint_dir=str(tmp_path / "checkpoint"))
    # The CLI says the same in one line and exits 2; --no-resume starts afresh.
    assert main(args) == 2
    assert main(args + ["--no-resume"]) == 0 and ckpt.read_header(str(tmp_path / "checkpoint"))[1] == 80


@pytest.mark.slow
def test_run_without_updates_warns_and_reports_zero_updates():
    config = Config.preset("pendulum", **{**TINY, "total_steps": 40, "chunk_size": 40, "learning_starts": 40})
    with pytest.warns(UserWarning, match="no update will run"):
        r = train(config)
    assert r.updates == 0 and r.update_steps == 0 and np.isnan(r.metrics["model_loss"]).all()


def test_default_time_limit_is_the_envs_own_and_presets_keep_none():
    from dmlac_jax.training.setup import build_gym_env

    assert Config().time_limit == "auto" and Config(env="Reacher-v5").effective_time_limit == "standard"
    for name in ("pendulum", "pendulum-episodic", "mountaincar", "reacher", "reacher-transfer"):
        assert Config.preset(name).effective_time_limit == "none"
    env = build_gym_env(Config(env="Pendulum-v1"), seed=0)
    env.reset()
    truncated = [env.step(np.zeros(1, np.float32)).truncated for _ in range(200)]
    env.close()
    assert truncated == [False] * 199 + [True]
