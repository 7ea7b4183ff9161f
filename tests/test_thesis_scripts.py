"""benchmarks/thesis: the rliable-style statistics against hand-computed values, and one tiny
end-to-end run of the ``pendulum`` experiment (``--quick``, 2 seeds, 60 steps) into a temporary
directory, read back by ``report.py``."""

from __future__ import annotations

import csv
import json
import os
import sys

import numpy as np
import pytest

THESIS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "thesis")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


sys.path.insert(0, THESIS)  # the scripts import their siblings (spec, stats) from there
import report  # noqa: E402
import run as thesis_run  # noqa: E402
import spec  # noqa: E402
import stats  # noqa: E402




# ------------------------------------------------------------------------------- statistics


@pytest.mark.parametrize("values, expected", [
    ([1, 2, 3, 4, 5, 6, 7, 8], 4.5),  # floor(8/4) = 2 cut at each end: mean(3, 4, 5, 6)
    ([100, 1, 3, 2, 4], 3.0),  # 5 seeds: mean of the middle three (2, 3, 4), the outlier is cut
    ([-5800, -5200, -6650, -5900, -5500], (-5800 - 5900 - 5500) / 3),
    ([3, 1, 2], 2.0),  # n < 4: nothing is cut, the plain mean
    ([7.5], 7.5),
    ([1, 2, 3, 4], 2.5),  # floor(4/4) = 1: mean(2, 3)
])
def test_iqm_hand_computed(values, expected):
    assert stats.iqm(values) == pytest.approx(expected)


def test_iqm_matches_scipy_trim_mean_and_works_along_an_axis():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(1)
    for n in range(1, 13):
        x = rng.normal(size=n)
        assert stats.iqm(x) == pytest.approx(scipy_stats.trim_mean(x, 0.25))
    batch = rng.normal(size=(6, 5))
    np.testing.assert_allclose(stats.iqm(batch, axis=-1), [stats.iqm(row) for row in batch])


def test_bootstrap_ci_of_two_values_is_their_range():
    # Resampled means of [0, 1] are 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4, so the 2.5% and
    # 97.5% quantiles are 0 and 1.
    assert stats.bootstrap_ci([0.0, 1.0]) == (0.0, 1.0)


def test_bootstrap_ci_contains_the_mean_is_reproducible_and_narrows_with_confidence():
    x = np.array([-5800.0, -5200.0, -6650.0, -5900.0, -5500.0])
    low, high = stats.bootstrap_ci(x)
    assert x.min() <= low < x.mean() < high <= x.max()
    assert stats.bootstrap_ci(x) == (low, high)  # fixed RNG seed
    low50, high50 = stats.bootstrap_ci(x, confidence=0.5)
    assert low <= low50 < high50 <= high
    low_iqm, high_iqm = stats.bootstrap_ci(x, "iqm")
    assert low_iqm <= stats.iqm(x) <= high_iqm


@pytest.mark.parametrize("x", [[3.25] * 5, [-1234.5], [0.1] * 7])
def test_bootstrap_ci_of_a_constant_array_is_a_point(x):
    assert stats.bootstrap_ci(x) == (x[0], x[0])
    assert stats.bootstrap_ci(x, "iqm") == (x[0], x[0])


def test_summarize_and_bad_input():
    s = stats.summarize([1.0, 2.0, 3.0, 4.0, 10.0])
    assert s["n"] == 5 and s["mean"] == 4.0 and s["iqm"] == 3.0 and s["min"] == 1.0 and s["max"] == 10.0
    assert s["ci_low"] <= s["mean"] <= s["ci_high"]
    with pytest.raises(ValueError):
        stats.summarize([])
    with pytest.raises(ValueError):
        stats.bootstrap_ci([1.0, float("nan")])
    with pytest.raises(ValueError):
        stats.bootstrap_ci([1.0, 2.0], confidence=1.0)


# ------------------------------------------------------------------------- end to end


STEPS, SEEDS = 60, 2


@pytest.fixture(scope="module")
def pendulum_out(tmp_path_factory):
    run = thesis_run
    root = str(tmp_path_factory.mktemp("thesis"))
    argv = ["pendulum", "--quick", "--seeds", str(SEEDS), "--steps", str(STEPS), "--out-root", root, "--no-progress"]
    assert run.main(argv) == 0
    return run, root, argv


def _assert_png(path):
    assert os.path.getsize(path) > 1000
    with open(path, "rb") as f:
        assert f.read(8) == PNG_MAGIC


def test_quick_pendulum_writes_run_dirs_summary_and_figure(pendulum_out):
    run, root, _ = pendulum_out
    exp_dir = os.path.join(root, "pendulum")
    keys = [v.key for v in spec.EXPERIMENTS["pendulum"].variants]
    assert keys == ["dmlac-1step", "dmlac-1step-uniform", "ddpg"]
    for key in keys:
        d = os.path.join(exp_dir, key)
        for f in ("config.json", "rewards.csv", "episodes.csv", "summary.json", "runner.json",
                  "checkpoint/checkpoint.msgpack"):
            assert os.path.isfile(os.path.join(d, f)), f
        meta = json.load(open(os.path.join(d, "runner.json")))
        assert meta["status"] == "complete" and meta["wall_seconds"] > 0 and len(meta["sessions"]) == 1
        assert meta["config"]["total_steps"] == STEPS and meta["config"]["num_seeds"] == SEEDS
    _assert_png(os.path.join(exp_dir, "cumulative_reward.png"))

    with open(os.path.join(exp_dir, "summary.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["variant"] for r in rows] == keys
    exp = json.load(open(os.path.join(exp_dir, "experiment.json")))
    for r in rows:
        values = [float(v) for v in r["values"].split()]
        assert len(values) == SEEDS and int(r["total_steps"]) == STEPS
        assert float(r["mean"]) == pytest.approx(np.mean(values))
        assert float(r["ci_low"]) <= float(r["mean"]) <= float(r["ci_high"])
        summary = json.load(open(os.path.join(exp_dir, r["variant"], "summary.json")))
        np.testing.assert_allclose(values, summary["final_cumulative_reward"], rtol=1e-6)
    assert exp["quick"] and exp["command"].startswith("python benchmarks/thesis/run.py pendulum --seeds 2")
    assert exp["figures"] == {"cumulative_reward": "cumulative_reward.png"}


def test_rerun_skips_finished_variants_and_a_different_config_is_refused(pendulum_out, capsys):
    run, root, argv = pendulum_out
    assert run.main(argv) == 0
    assert "finished, skipped" in capsys.readouterr().err
    meta = json.load(open(os.path.join(root, "pendulum", "ddpg", "runner.json")))
    assert len(meta["sessions"]) == 1
    # Full-size networks into the same directory: refused (exit 2) instead of mixing results.
    assert run.main([a for a in argv if a != "--quick"]) == 2
    assert "different config" in capsys.readouterr().err


def test_report_renders_a_table_from_the_run(pendulum_out, tmp_path):
    _, root, _ = pendulum_out
    out = str(tmp_path / "RESULTS.md")
    assert report.main(["--results-root", root, "--out", out]) == 0
    text = open(out).read()
    assert "| DMLAC 1-step | 2 × 60 |" in text and "| DDPG | 2 × 60 |" in text
    assert "≈ -5,800" in text and "≈ -8,000" in text  # the thesis' references beside ours
    assert "Not the thesis protocol" in text
    link = os.path.relpath(os.path.join(root, "pendulum", "cumulative_reward.png"), str(tmp_path))
    assert f"]({link})" in text
    # Experiments without results say so and show no numbers of ours.
    section = text.split("## MountainCarContinuous")[1].split("\n## ")[0]
    assert section.count("| not run |") == len(spec.EXPERIMENTS["mountaincar"].variants) == 5
    assert "Command (not run yet)" in section and "DMLAC 3-step λ=0.5, uniform" in section


# ---------------------------------------------------------------------- experiment configs


def test_transfer_and_gym_protocol_configs():
    run = thesis_run
    from dmlac_jax.config import REACHER_TARGET_BOTTOM_RIGHT, REACHER_TARGET_UPPER_LEFT

    exp = spec.EXPERIMENTS["reacher-transfer"]
    p1, p2, scratch = run.transfer_configs(exp, spec.DMLAC_5, run.Options())
    assert (p1.total_steps, p1.epsilon_horizon, p1.reacher_target) == (5000, 10_000, REACHER_TARGET_BOTTOM_RIGHT)
    assert (p2.total_steps, p2.step_offset, p2.epsilon_horizon, p2.learning_starts) == (5000, 5000, 10_000, 100)
    assert p2.reacher_target == REACHER_TARGET_UPPER_LEFT and (p2.n_step, p2.lam) == (5, 0.5)
    assert p2.batch_size == 64 and p1.num_seeds == 5
    assert (scratch.env, scratch.total_steps, scratch.reacher_target) == ("reacher", 5000, REACHER_TARGET_UPPER_LEFT)
    # --steps scales every phase, the offset and the horizon together.
    p1, p2, _ = run.transfer_configs(exp, spec.DDPG, run.Options(steps=500))
    assert (p1.total_steps, p2.total_steps, p2.step_offset, p2.epsilon_horizon) == (500, 500, 500, 1000)

    g = run.gym_config(spec.EXPERIMENTS["gym-protocol"], spec.DMLAC_1, run.Options())
    assert (g.env, g.time_limit, g.total_steps, g.eval_every, g.eval_env, g.eval_episodes) == \
        ("pendulum", "standard", 10_000, 1000, "Pendulum-v1", 10)

    m = run.standard_config(spec.EXPERIMENTS["mountaincar"], spec.DMLAC_3, run.Options(steps=800, quick=True))
    assert (m.total_steps, m.n_step, m.policy_hidden, m.learning_starts) == (800, 3, (16, 16), 200)
    # The uniform-replay variants change the replay and nothing else.
    u = run.standard_config(spec.EXPERIMENTS["mountaincar"], spec.DMLAC_3_UNIFORM, run.Options(steps=800, quick=True))
    assert u.replay == "uniform" and m.replay == "prioritized" and u.replace(replay="prioritized") == m


def test_config_comparison_fills_in_fields_added_since():
    run = thesis_run
    from dmlac_jax import Config

    c = Config.preset("pendulum", num_seeds=5)
    saved = json.loads(c.to_json())
    saved.pop("eval_episodes", None)  # written before the field existed: the default applies
    saved["progress"] = False  # allowed to differ on resume
    assert run._config_diff(saved, c) == []
    saved["batch_size"] = 64
    assert run._config_diff(saved, c) == ["batch_size"]


def test_ou_first_episode_counts_steps_to_the_goal():
    import ou_first_episode  # in THESIS, on sys.path

    short = ou_first_episode.first_goal_steps(3, 50)  # 50 steps cannot climb the hill
    assert short.shape == (3,) and np.all(short == -1)
    long = ou_first_episode.first_goal_steps(2, 20_000)
    assert np.all(long > 50) and np.all(long <= 20_000)


def test_expert_under_epsilon_bounds_the_pendulum_protocol():
    import expert_under_epsilon as ex  # in THESIS, on sys.path

    from dmlac_jax import Config

    steps = 400
    short = Config.preset("pendulum", total_steps=steps)  # random actions for t < 256, then epsilon
    expert = ex.rollouts("expert", short, 4)[0]
    noisy = ex.rollouts("expert+epsilon", short, 4)[0]
    random = ex.rollouts("random", short, 4)[0]
    assert expert.shape == noisy.shape == random.shape == (4, steps)
    # The expert swings up and then holds the pendulum: the last 100 steps cost almost nothing.
    assert np.all(expert[:, -1] - expert[:, -101] > -1.0)
    # Exploration costs the expert reward, and random actions cost far more (means over 4 seeds).
    assert random[:, -1].mean() < noisy[:, -1].mean() < expert[:, -1].mean()
    # Episodic Pendulum: the expert holds it up for 100 steps early; random actions never do.
    episodic = Config.preset("pendulum-episodic", total_steps=300)
    _, first_end = ex.rollouts("expert", episodic, 3)
    assert np.all((first_end >= 101) & (first_end <= 300))
    _, first_end = ex.rollouts("random", episodic, 3)
    assert np.all(first_end == -1)
    # Held up from the first step whose last-100-step mean reward is above -0.1: reward -1 for 150
    # steps, then 0: after step 241 the window (steps 142-241) holds 9 rewards of -1, mean -0.09;
    # a run never held up gives -1.
    rewards = np.concatenate([-np.ones((1, 150)), np.zeros((1, 200))], axis=1)
    assert ex.held_up_step(np.cumsum(np.concatenate([rewards, -np.ones((1, 350))]), axis=1)) == [241, -1]
    # Energy pumping from rest at the bottom: the pump never leaves the torque at 0 there.
    assert float(ex.expert_action(np.float32(np.pi), np.float32(0.0))) == ex.MAX_TORQUE


def test_every_variant_label_is_the_one_its_config_gets():
    from dmlac_jax import Config
    from dmlac_jax.results_io import run_label

    for exp in spec.EXPERIMENTS.values():
        for v in exp.variants:
            assert run_label(Config.preset(exp.preset, **v.overrides)) == v.label, (exp.name, v.key)
            assert exp.reference is None or v.key in exp.reference, (exp.name, v.key)


def test_mountaincar_extras_show_goals_and_median_trip_lengths():
    data = {"variants": {
        "ddpg": {"label": "DDPG", "seeds_reaching_goal": 1, "first_goal_step": [1303, None],
                 "num_episodes": [3, 0], "median_episode_length_after_first": [73.5, None]},
        "old": {"label": "DMLAC 1-step", "seeds_reaching_goal": 1, "first_goal_step": [900],
                "num_episodes": [1]},  # an experiment.json written before the column existed
    }}
    lines = report._extra_mountaincar(data)
    assert "| DDPG | 1/2 | 3, 0 | 1303, never | 73.5, — |" in lines
    assert "| DMLAC 1-step | 1/1 | 1 | 900 | — |" in lines
