"""train(config): short real runs per environment and algorithm, seeds, determinism, resuming,
transfer, divergence, and bad input."""

import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmlac_jax import Config, TrainingDiverged, evaluate, train
from dmlac_jax import checkpoint as ckpt
from dmlac_jax.replay import Transition
from dmlac_jax.training.setup import make_components
from dmlac_jax.training.step import store_transition
from helpers import train_interrupted_after_first_checkpoint

TINY = dict(policy_hidden=(16,), value_hidden=(16,), embed_dim=16, sa_hidden=(16,), batch_size=16,
            updates_per_step=2, learning_starts=20, replay_capacity=1_000, progress=False)


def tiny(preset="pendulum", **kw):
    return Config.preset(preset, **{**TINY, "total_steps": 80, "chunk_size": 40, **kw})


@pytest.fixture(scope="module")
def pendulum_two_seeds():
    return train(tiny(num_seeds=2, seed=3))


def test_pendulum_dmlac_run_shapes_and_logs(pendulum_two_seeds):
    r = pendulum_two_seeds
    assert r.rewards.shape == (2, 80) and r.cumulative_rewards.shape == (2, 80)
    np.testing.assert_allclose(r.cumulative_rewards, np.cumsum(r.rewards, 1), rtol=1e-6)
    # Pendulum-v1 rewards lie in [-(pi^2 + 0.1 * 8^2 + 0.001 * 2^2), 0].
    assert np.all(r.rewards <= 0) and np.all(r.rewards >= -16.3)
    # Continuing task (no time limit): no episode ends.
    assert r.episode_returns == [[], []] and not r.truncated.any()
    # Updates start at learning_starts: metrics NaN before, finite after.
    assert np.isnan(r.metrics["model_loss"][:, :20]).all() and np.isfinite(r.metrics["model_loss"][:, 20:]).all()
    assert r.compile_seconds > 0 and r.run_seconds > 0
    assert int(np.asarray(r.state.replay.size)[0]) == 80


def test_updates_are_counted_and_the_repr_is_short(pendulum_two_seeds):
    r = pendulum_two_seeds
    assert r.update_steps == 60 and r.updates == 120  # steps 20..79, U = 2
    text = repr(r)
    assert len(text) < 400 and "\n" not in text
    assert "algo='dmlac'" in text and "seeds=2" in text and "steps=80" in text and "updates=120" in text
    final = r.cumulative_rewards[:, -1]
    assert f"{final[0]:.6g}" in text and f"{final[1]:.6g}" in text


def test_vmapped_seed_equals_seed_trained_alone(pendulum_two_seeds):
    alone = train(tiny(num_seeds=1, seed=4))
    np.testing.assert_allclose(pendulum_two_seeds.rewards[1], alone.rewards[0], rtol=1e-4, atol=1e-4)
    chex.assert_trees_all_close(jax.tree.map(lambda x: x[1], pendulum_two_seeds.agent),
                                jax.tree.map(lambda x: x[0], alone.agent), rtol=1e-3, atol=1e-4)


def test_same_seed_same_result(pendulum_two_seeds):
    again = train(tiny(num_seeds=2, seed=3))
    np.testing.assert_array_equal(again.rewards, pendulum_two_seeds.rewards)
    chex.assert_trees_all_equal(again.agent, pendulum_two_seeds.agent)


@pytest.mark.slow
def test_cpu_vector_width_is_a_compile_option_that_keeps_the_results(pendulum_two_seeds):
    """``cpu_vector_width`` only changes how XLA:CPU vectorises the loop: XLA's default width
    (0) gives the same run up to float rounding (vectorised reductions may sum in another order)."""
    from dmlac_jax.training.compile import compiler_options

    on_cpu = jax.default_backend() == "cpu"
    assert compiler_options(tiny()) == ({"xla_cpu_prefer_vector_width": 512} if on_cpu else None)
    assert compiler_options(tiny(cpu_vector_width=0)) is None
    default_width = train(tiny(num_seeds=2, seed=3, cpu_vector_width=0))
    np.testing.assert_allclose(default_width.rewards, pendulum_two_seeds.rewards, rtol=1e-4, atol=1e-4)
    chex.assert_trees_all_close(default_width.agent, pendulum_two_seeds.agent, rtol=1e-3, atol=1e-4)


def test_resume_equals_uninterrupted(tmp_path, monkeypatch, pendulum_two_seeds):
    config = tiny(num_seeds=2, seed=3)
    train_interrupted_after_first_checkpoint(config, str(tmp_path), monkeypatch)
    resumed = train(config, checkpoint_dir=str(tmp_path))
    np.testing.assert_array_equal(resumed.rewards, pendulum_two_seeds.rewards)
    chex.assert_trees_all_equal(resumed.agent, pendulum_two_seeds.agent)
    # A checkpoint written by another config is refused, naming the differing field.
    with pytest.raises(ValueError, match="discount"):
        train(config.replace(discount=0.5), checkpoint_dir=str(tmp_path))


def test_a_finished_run_resumed_with_more_steps_is_extended_bit_exactly(tmp_path):
    # Epsilon decays over epsilon_horizon; fixed, the first 40 steps do not depend on the total.
    config = tiny(num_seeds=2, seed=3, epsilon_horizon=80)
    straight = train(config)
    short = train(config.replace(total_steps=40), checkpoint_dir=str(tmp_path))
    assert short.rewards.shape == (2, 40)
    extended = train(config, checkpoint_dir=str(tmp_path))
    np.testing.assert_array_equal(extended.rewards, straight.rewards)
    np.testing.assert_array_equal(extended.metrics["model_loss"], straight.metrics["model_loss"])
    chex.assert_trees_all_equal(extended.agent, straight.agent)
    # A run is never cut: fewer steps than the checkpoint holds are refused, naming the field.
    with pytest.raises(ValueError, match="holds 80 environment steps, more than total_steps=60"):
        train(config.replace(total_steps=60), checkpoint_dir=str(tmp_path))
    # With epsilon decaying over the run's own length, the steps done depend on it: refused.
    decaying = tiny(seed=3, total_steps=40)
    train(decaying, checkpoint_dir=str(tmp_path / "decaying"))
    with pytest.raises(ValueError, match=r"differing fields: \['total_steps'\]"):
        train(decaying.replace(total_steps=80), checkpoint_dir=str(tmp_path / "decaying"))


def test_an_extension_from_between_two_chunk_ends_keeps_the_evaluation_steps(tmp_path):
    # 50 steps in chunks of 40 stop 10 steps into a chunk; extended to 120, a first chunk runs to
    # step 80, so the evaluations due at 80 and 120 still fall on chunk ends.
    config = tiny(seed=3, epsilon_horizon=120, total_steps=120, chunk_size=40, eval_every=40, eval_episodes=1)
    straight = train(config)
    train(config.replace(total_steps=50), checkpoint_dir=str(tmp_path))
    extended = train(config, checkpoint_dir=str(tmp_path))
    assert extended.evaluations["step"].tolist() == [40, 80, 120]
    np.testing.assert_array_equal(extended.evaluations["returns"], straight.evaluations["returns"])
    np.testing.assert_array_equal(extended.rewards, straight.rewards)
    chex.assert_trees_all_equal(extended.agent, straight.agent)


def test_which_total_steps_changes_a_resume_accepts():
    sac = Config.preset("pendulum-v1", algo="sac")
    assert sac.effective_exploration == "none"
    assert ckpt.config_differences(sac, sac.replace(total_steps=50_000)) == []
    thesis = Config.preset("pendulum")
    assert thesis.effective_exploration == "epsilon_greedy" and thesis.epsilon_horizon is None
    assert ckpt.config_differences(thesis, thesis.replace(total_steps=5_000)) == ["total_steps"]
    fixed = thesis.replace(epsilon_horizon=2_500)
    assert ckpt.config_differences(fixed, fixed.replace(total_steps=5_000)) == []
    # Another exploration is still another config.
    assert ckpt.config_differences(thesis, thesis.replace(exploration="none")) == ["exploration"]


@pytest.mark.slow
def test_ddpg_pendulum_runs_and_logs_its_losses():
    r = train(tiny(algo="ddpg", total_steps=60, chunk_size=30))
    assert r.rewards.shape == (1, 60)
    assert np.isfinite(r.metrics["critic_loss"][:, 20:]).all()
    assert set(r.metrics) == {"critic_loss", "policy_loss", "q_target"}


@pytest.mark.slow
def test_default_time_limit_truncates_pendulum_at_200():
    r = train(tiny(total_steps=420, chunk_size=210, time_limit="auto", updates_per_step=1))
    assert r.episode_lengths == [[200, 200]]
    assert r.truncated[0].nonzero()[0].tolist() == [199, 399] and not r.terminated.any()
    np.testing.assert_allclose(r.episode_returns[0][0], r.rewards[0, :200].sum(), rtol=1e-5)


@pytest.mark.slow
def test_mountaincar_dmlac_with_ou_warmup_and_obs_scale():
    r = train(tiny("mountaincar", total_steps=60, chunk_size=60))
    assert r.rewards.shape == (1, 60) and not r.terminated.any()
    data = jax.tree.map(lambda x: np.asarray(x)[0, :60], r.state.replay.data)
    # Observation scale (1, 10): MountainCar moves position by the unscaled new velocity.
    np.testing.assert_allclose(data.next_obs[:, 0] - data.obs[:, 0], data.next_obs[:, 1] / 10.0, atol=1e-6)
    # Warm-up actions (t < 20) are OU noise: strongly correlated step to step, unlike uniform draws.
    warm = data.action[:20, 0]
    assert np.corrcoef(warm[:-1], warm[1:])[0, 1] > 0.5


def test_absorbing_transitions_are_stored_after_a_terminal_state():
    config = Config(**{**TINY, "absorbing_transitions": 4})
    parts = make_components(config, 2, np.array([-1.0]), np.array([1.0]))
    replay = parts.agent.replay_buffer.init(
        Transition(jnp.zeros(2), jnp.zeros(1), jnp.zeros(()), jnp.zeros(2), jnp.zeros((), bool)))
    s, s_T = jnp.array([0.1, 0.2]), jnp.array([0.5, 0.0])
    not_done = Transition(s, jnp.array([0.3]), jnp.array(-1.0), s_T, jnp.array(False))
    done = not_done._replace(terminated=jnp.array(True), reward=jnp.array(100.0))
    agent_state = parts.agent.init(jax.random.PRNGKey(2))
    replay = store_transition(parts, agent_state, replay, not_done, jax.random.PRNGKey(0))
    assert int(replay.size) == 1
    replay = store_transition(parts, agent_state, replay, done, jax.random.PRNGKey(1))
    assert int(replay.size) == 1 + 1 + 4
    absorbing = jax.tree.map(lambda x: np.asarray(x[2:6]), replay.data)
    np.testing.assert_array_equal(absorbing.obs, np.tile(s_T, (4, 1)))
    np.testing.assert_array_equal(absorbing.next_obs, np.tile(s_T, (4, 1)))
    np.testing.assert_array_equal(absorbing.reward, 0.0)
    assert np.all(np.abs(absorbing.action) <= 1.0) and len(np.unique(absorbing.action)) == 4
    # They train the model and reward streams only.
    buf = parts.agent.replay_buffer
    probs = [np.asarray(buf.probabilities(replay, k))[2:6] for k in range(3)]
    assert probs[0].min() > 0 and probs[1].min() > 0 and np.all(probs[2] == 0)


@pytest.mark.slow
def test_episodic_pendulum_and_transfer_keep_networks_and_empty_replay():
    first = train(tiny("pendulum-episodic", total_steps=40, chunk_size=40))
    second_config = tiny("pendulum-episodic", total_steps=40, chunk_size=40, learning_starts=10, step_offset=40,
                         epsilon_horizon=80)
    # With zero updates in phase 2 the networks must come out exactly as they went in.
    with pytest.warns(UserWarning, match="no update"):
        frozen = train(second_config.replace(learning_starts=40), init=first)
    chex.assert_trees_all_equal(frozen.agent, first.agent)
    assert int(np.asarray(frozen.state.replay.size)[0]) == 40  # replay started empty
    with pytest.raises(ValueError, match="seeds"):
        train(second_config.replace(num_seeds=2), init=first)
    with pytest.raises(ValueError, match="networks"):
        train(second_config.replace(policy_hidden=(8,)), init=first)


def test_gymnasium_host_loop_runs_same_agent_and_evaluate():
    config = Config(env="Pendulum-v1", **{**TINY, "total_steps": 50, "chunk_size": 25, "num_seeds": 2})
    r = train(config)
    assert r.rewards.shape == (2, 50) and np.all(r.rewards <= 0)
    assert np.isfinite(r.metrics["value_loss"][:, 20:]).all()
    scores = evaluate(r, "Pendulum-v1", episodes=1)
    assert scores.shape == (2,) and np.all(scores < 0) and np.all(scores > -16.3 * 200)
    with pytest.raises(ValueError, match="size"):
        evaluate(r, "MountainCarContinuous-v0", episodes=1)


def test_divergence_stops_with_a_clear_error_and_keeps_last_checkpoint(tmp_path):
    config = tiny(total_steps=80, chunk_size=40, learning_starts=45, critic_lr=1e30, model_lr=1e30)
    with pytest.raises(TrainingDiverged, match="diverged"):
        train(config, checkpoint_dir=str(tmp_path))
    assert ckpt.exists(str(tmp_path))
    import flax.serialization as ser

    with open(ckpt.path(str(tmp_path)), "rb") as f:
        payload = ser.msgpack_restore(f.read())
    assert payload["step"] == 40 and payload["logs"]["reward"].shape == (1, 40)


# ----------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("overrides, field", [
    (dict(algo="ppo"), "algo"), (dict(total_steps=0), "total_steps"), (dict(batch_size=-1), "batch_size"),
    (dict(policy_lr=0.0), "policy_lr"), (dict(n_step=0), "n_step"), (dict(lam=1.5), "lam"),
    (dict(discount=-0.1), "discount"), (dict(tau=2.0), "tau"), (dict(batch_size=512, replay_capacity=256), "batch_size"),
    (dict(replay="fifo"), "replay"), (dict(time_limit="forever"), "time_limit"), (dict(exploration="boltzmann"), "exploration"),
    (dict(critic_lr=float("nan")), "critic_lr"), (dict(policy_hidden=(0,)), "policy_hidden"), (dict(num_seeds=0), "num_seeds"),
    (dict(td_priority="signed"), "td_priority"), (dict(rescore_per_step=-1), "rescore_per_step"),
    (dict(rescore_per_step=300, replay_capacity=256, batch_size=16), "rescore_per_step"),
    (dict(cpu_vector_width=384), "cpu_vector_width"), (dict(cpu_vector_width=True), "cpu_vector_width"),
    (dict(rescore_per_step="5", rescore_order="oldest"), "rescore_per_step"),
    (dict(tau=0.0), "tau"), (dict(obs_scale=(1.0, 0.0, 1.0)), "obs_scale"),
    (dict(obs_scale=(1.0, float("inf"), 1.0)), "obs_scale"),
    (dict(seed=2**32 - 1, num_seeds=2), "seed"), (dict(step_offset=2**31 - 10, total_steps=10), "step_offset"),
    (dict(warmup_terminations=1), "warmup_terminations"),  # env="pendulum" never terminates
    (dict(env="HalfCheetah-v5", warmup_terminations=1), "warmup_terminations"),
    (dict(warmup_episodes=1, time_limit="none"), "warmup_episodes"),  # ... and without a limit never ends
    (dict(discount=1.0), "discount"), (dict(env="HalfCheetah-v5", discount=1.0), "discount"),
])
def test_bad_config_values_name_the_field(overrides, field):
    with pytest.raises(ValueError, match=f"^Config.{field}="):
        Config(**overrides)


def test_edges_of_the_new_ranges_are_accepted():
    Config(tau=1.0)
    Config(seed=2**32 - 2, num_seeds=2)  # its last seed is 2**32 - 1, the largest distinct PRNGKey
    Config(step_offset=2**31 - 11, total_steps=10)
    Config(env="mountaincar", warmup_terminations=1)  # reaching the goal terminates
    Config(warmup_episodes=1, time_limit="standard")
    Config(env="mountaincar", discount=1.0)  # its episodes end at the goal


def test_numpy_scalars_inside_tuples_become_python_numbers_and_the_config_saves():
    c = Config(policy_hidden=tuple(np.array([64, 32])), obs_scale=(np.float32(1.0), np.float32(0.5), 1.0))
    assert c.policy_hidden == (64, 32) and all(type(w) is int for w in c.policy_hidden)
    assert all(type(x) is float for x in c.obs_scale)
    assert Config.from_dict(json.loads(c.to_json())) == c


def test_unknown_preset_env_and_field():
    with pytest.raises(ValueError, match="preset"):
        Config.preset("cartpole")
    with pytest.raises(ValueError, match="bogus"):
        Config.preset("pendulum", bogus=1)
    with pytest.raises(ValueError, match="not-an-env"):
        train(Config(env="not-an-env", progress=False))


def test_discrete_action_space_is_rejected_before_compiling():
    with pytest.raises(ValueError, match="(?i)box|continuous"):
        train(Config(env="CartPole-v1", progress=False))


def test_load_result_restores_a_checkpointed_run_without_training(tmp_path, pendulum_two_seeds):
    from dmlac_jax import load_result

    config = tiny(num_seeds=2, seed=3)
    train(config, checkpoint_dir=str(tmp_path))
    restored = load_result(str(tmp_path))
    assert restored.config == config.replace(progress=False)
    np.testing.assert_array_equal(restored.rewards, pendulum_two_seeds.rewards)
    chex.assert_trees_all_equal(restored.agent, pendulum_two_seeds.agent)
    assert restored.steps_run == 0


def test_checkpoint_written_before_a_state_field_existed_still_loads(tmp_path, pendulum_two_seeds):
    """A checkpoint without the exploration state's `episodes` field (added later) loads, the
    missing field taken fresh from the template; everything stored is restored as it was."""
    from flax import serialization as ser

    from dmlac_jax import load_result

    config = tiny(num_seeds=2, seed=3)
    train(config, checkpoint_dir=str(tmp_path))
    with open(ckpt.path(str(tmp_path)), "rb") as f:
        payload = ser.msgpack_restore(f.read())
    explore = payload["state"]["learner"]["explore"]
    assert "episodes" in explore
    del explore["episodes"]
    with open(ckpt.path(str(tmp_path)), "wb") as f:
        f.write(ser.msgpack_serialize(payload))
    restored = load_result(str(tmp_path))
    np.testing.assert_array_equal(np.asarray(restored.state.explore.episodes), [0, 0])
    np.testing.assert_array_equal(restored.rewards, pendulum_two_seeds.rewards)
    chex.assert_trees_all_equal(restored.agent, pendulum_two_seeds.agent)
    assert ckpt._fill_missing({"a": 1, "b": {"c": 2, "d": 3}}, {"b": {"c": 5}}) == {"a": 1, "b": {"c": 5, "d": 3}}


@pytest.mark.slow
def test_checkpoint_with_another_state_layout_is_refused_by_name(tmp_path):
    """A checkpoint whose sum tree has the levels of the older fan-out-64 layout (1,000 slots: 64
    and 4,096 nodes, where fan-out 8 has 8, 16, 128 and 1,000) must not load as silent garbage."""
    from flax import serialization as ser

    from dmlac_jax import load_result

    config = tiny(num_seeds=2, seed=3, total_steps=40)
    train(config, checkpoint_dir=str(tmp_path))
    with open(ckpt.path(str(tmp_path)), "rb") as f:
        payload = ser.msgpack_restore(f.read())
    tree = payload["state"]["learner"]["replay"]["tree"]
    assert [np.shape(tree["0"][k]) for k in sorted(tree["0"])] == [(2, 8), (2, 16), (2, 128), (2, 1000)]
    for stream in tree:
        tree[stream] = {"0": np.zeros((2, 64), np.float32), "1": np.zeros((2, 4096), np.float32)}
    with open(ckpt.path(str(tmp_path)), "wb") as f:
        f.write(ser.msgpack_serialize(payload))
    with pytest.raises(ValueError, match=r"replay.*tree.*\(2, 64\).*expects \(2, 8\)"):
        load_result(str(tmp_path))


@pytest.mark.slow
def test_periodic_evaluation_in_the_gymnasium_counterpart():
    r = train(tiny(total_steps=80, chunk_size=50, eval_every=40, eval_episodes=1))
    assert r.evaluations["step"].tolist() == [40, 80]
    returns = r.evaluations["returns"]
    assert returns.shape == (1, 2) and np.all(returns < 0) and np.all(returns > -16.3 * 200)
    # The evaluation at the end equals evaluate() of the final agent with the same seeding.
    from dmlac_jax.evaluation import evaluate_policy

    again = evaluate_policy(r.config, r.agent, r.obs_dim, r.action_low, "Pendulum-v1", 1, seed=10_000 + 80)
    np.testing.assert_allclose(returns[:, 1], again, rtol=1e-5)
    with pytest.raises(ValueError, match="eval_env"):
        Config(env="reacher", eval_every=100)


def test_chunks_keep_their_length_and_end_at_evaluations():
    from dmlac_jax.training.jax_loop import chunk_end, chunk_length

    # eval_every sharing no divisor with chunk_size must not shrink every chunk to one step.
    c = tiny(total_steps=3000, chunk_size=250, eval_every=999, eval_episodes=1)
    assert chunk_length(c) == 250
    assert chunk_length(tiny(chunk_size=250, eval_every=50, eval_episodes=1)) == 50  # no longer than needed
    ends, t = [], 0
    while t < c.total_steps:
        t = chunk_end(c, t, chunk_length(c))
        ends.append(t)
    assert ends == [250, 500, 750, 999, 1000, 1250, 1500, 1750, 1998, 2000, 2250, 2500, 2750, 2997, 3000]
    assert chunk_end(tiny(total_steps=90, chunk_size=40), 80, 40) == 90  # no evaluation: the run's end
    assert chunk_end(tiny(total_steps=90, chunk_size=40), 45, 40) == 80  # resumed between two


@pytest.mark.slow
def test_evaluations_between_chunk_ends_leave_training_as_it_is(pendulum_two_seeds, monkeypatch):
    from dmlac_jax.training import jax_loop
    from dmlac_jax.training.recorder import Recorder

    compiled_lengths, chunks = [], []
    runner, record = jax_loop.compiled_chunk_runner, Recorder.record
    monkeypatch.setattr(jax_loop, "compiled_chunk_runner",
                        lambda parts, env, n, *a: compiled_lengths.append(n) or runner(parts, env, n, *a))
    monkeypatch.setattr(Recorder, "record", lambda self, log, n, *a: chunks.append(n) or record(self, log, n, *a))
    r = train(tiny(num_seeds=2, seed=3, chunk_size=40, eval_every=30, eval_episodes=1))
    assert compiled_lengths == [30] and chunks == [30, 30, 20]  # (gcd(40, 30) = 10 would be 8 chunks)
    assert r.evaluations["step"].tolist() == [30, 60]
    np.testing.assert_array_equal(r.rewards, pendulum_two_seeds.rewards)


@pytest.mark.slow
@pytest.mark.parametrize("env, algo", [
    ("pendulum-episodic", "ddpg"), ("mountaincar", "ddpg"), ("reacher", "dmlac"), ("reacher", "ddpg"),
    ("MountainCarContinuous-v0", "ddpg"), ("pendulum-episodic", "sac"), ("Pendulum-v1", "sac"),
    ("pendulum-episodic", "mbac"), ("reacher", "mbac"),
])
def test_short_run_for_every_env_and_algorithm(env, algo):
    """The combinations the tests above do not already train (pendulum x DMLAC/DDPG, episodic and
    mountaincar DMLAC, Pendulum-v1 DMLAC, pendulum SAC in test_sac.py, pendulum and Pendulum-v1
    mbac in test_mbac.py are covered there); SAC on an episodic task and on the Gymnasium host
    loop; mbac on an episodic task and on Brax."""
    preset = {"pendulum-episodic": "pendulum-episodic", "mountaincar": "mountaincar", "reacher": "reacher"}
    extra = dict(replay="uniform", model_hidden=(16,), ensemble_size=2, horizon=2) if algo == "mbac" else {}
    config = (tiny(preset[env], algo=algo, total_steps=30, chunk_size=30, **extra) if env in preset else
              Config(env=env, algo=algo, **{**TINY, "total_steps": 30, "chunk_size": 30,
                                            "obs_scale": (1.0, 10.0) if "MountainCar" in env else None}))
    r = train(config)
    assert r.rewards.shape == (1, 30) and np.isfinite(r.rewards).all()
    first_metric = sorted(r.metrics)[0]
    assert np.isfinite(r.metrics[first_metric][:, 20:]).all() and np.isnan(r.metrics[first_metric][:, :20]).all()
    if env == "reacher":  # Brax reacher reward: -distance - control cost, both bounded here
        assert np.all(r.rewards <= 0) and np.all(r.rewards > -3.0)


@pytest.mark.parametrize("algo", ["dmlac", "ddpg"])
def test_new_transitions_enter_at_their_own_error(algo):
    """new_priority="error" (the presets, as the original code): a stored transition's priority in
    every stream is |its own error| + eps; absorbing transitions enter the model streams at 1."""
    config = Config(**{**TINY, "algo": algo, "new_priority": "error", "absorbing_transitions": 2, "per_alpha": 1.0})
    parts = make_components(config, 2, np.array([-1.0]), np.array([1.0]))
    agent, buf = parts.agent, parts.agent.replay_buffer
    agent_state = agent.init(jax.random.PRNGKey(3))
    replay = buf.init(Transition(jnp.zeros(2), jnp.zeros(1), jnp.zeros(()), jnp.zeros(2), jnp.zeros((), bool)))
    tr = Transition(jnp.array([0.3, -0.2]), jnp.array([0.5]), jnp.array(-1.5), jnp.array([0.4, -0.1]), jnp.array(True))
    replay = store_transition(parts, agent_state, replay, tr, jax.random.PRNGKey(4))
    errors = np.abs(np.asarray(agent.transition_errors(agent_state, tr))) + config.per_eps
    leaves = np.stack([np.asarray(levels[-1]) for levels in replay.tree])  # alpha = 1: mass = p
    np.testing.assert_allclose(leaves[:, 0], errors, rtol=1e-6)
    if algo == "dmlac":
        assert int(replay.size) == 3
        np.testing.assert_allclose(leaves[:, 1:3].T, [[1.0, 1.0, 0.0]] * 2)
        # The errors are the losses' per-sample errors of that transition.
        from dmlac_jax import losses

        b = jax.tree.map(lambda x: x[None], tr)
        _, sq = losses.transition_model_loss(agent_state.transition.params, b.obs, b.action, b.next_obs,
                                             transition_apply=agent.networks["transition"].apply)
        np.testing.assert_allclose(errors[0], float(sq[0]) + config.per_eps, rtol=1e-6)
    else:
        assert int(replay.size) == 1  # DDPG masks terminal states and stores no absorbing transitions


def test_numpy_scalars_are_accepted_and_serialisable():
    c = Config(total_steps=np.int64(500), discount=np.float32(0.5), num_seeds=np.int32(2))
    assert c.total_steps == 500 and type(c.total_steps) is int and type(c.discount) is float
    assert Config.from_dict(__import__("json").loads(c.to_json())) == c


def test_transfer_phase_does_not_replay_the_first_phases_random_numbers():
    from dmlac_jax.training.setup import seed_keys

    first, second = tiny(), tiny(step_offset=5000)
    assert not np.array_equal(np.asarray(seed_keys(first)), np.asarray(seed_keys(second)))


def test_bad_eval_env_fails_before_training():
    with pytest.raises(ValueError, match="eval_env"):
        train(tiny(eval_every=40, eval_env="MountainCarContinuous-v0"))


@pytest.mark.slow
def test_training_rescores_priorities_after_each_steps_updates():
    """rescore_per_step is wired into the training step: with K = replay size every stored entry
    is re-scored after the last step's updates, so every value-stream priority equals
    max(delta, 0) + eps under the final networks (td_priority="clipped")."""
    config = tiny(total_steps=40, chunk_size=40, replay_capacity=40, rescore_per_step=40,
                  td_priority="clipped", per_alpha=1.0)
    r = train(config)
    parts = make_components(config, 3, np.array([-2.0]), np.array([2.0]))
    agent, replay = parts.agent, jax.tree.map(lambda x: x[0], r.state.replay)
    agent_state = jax.tree.map(lambda x: x[0], r.agent)
    assert int(replay.size) == 40
    errors = np.asarray(jax.vmap(lambda tr: agent.transition_errors(agent_state, tr))(replay.data))
    leaves = np.stack([np.asarray(levels[-1])[:40] for levels in replay.tree], axis=1)
    np.testing.assert_allclose(leaves[:, 2], np.maximum(errors[:, 2], 0.0) + config.per_eps, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(leaves[:, :2], np.abs(errors[:, :2]) + config.per_eps, rtol=1e-4, atol=1e-6)
    assert np.any(errors[:, 2] < 0)  # the clipping was exercised
