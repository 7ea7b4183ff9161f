"""benchmarks/thesis: the rliable-style statistics against hand-computed values; the pipeline of
``run.py`` (run directories, summaries, figures) and ``report.py`` (tables, and every figure
redrawn from the compact files alone) with ``train`` replaced by a fake that returns random
rewards in milliseconds (real training of run directories is tested by tests/test_cli.py and
tests/test_train.py); the configs; one smoke test of each helper script."""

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


def fake_train(config, init=None, *, checkpoint_dir=None, resume=True, **_):
    """A TrainResult of random rewards in [-1, 0), with 20-step episodes on episodic tasks,
    NaN losses before learning starts and, with eval_every, evaluations where train() makes them."""
    import zlib

    from dmlac_jax import TrainResult

    s, t = config.num_seeds, config.total_steps
    rng = np.random.default_rng(zlib.crc32(config.to_json().encode()))
    rewards = -rng.random((s, t)).astype(np.float32)
    episodic = config.env != "pendulum" or config.time_limit == "standard"
    returns = [[float(rewards[i, k:k + 20].sum()) for k in range(0, t - 19, 20)] if episodic else []
               for i in range(s)]
    loss = rng.random((s, t))
    loss[:, :config.learning_starts] = np.nan
    evaluations = {}
    if config.eval_every:
        steps = np.arange(config.eval_every, t + 1, config.eval_every)
        evaluations = {"step": steps, "returns": -rng.random((s, len(steps))) * 1000}
    return TrainResult(config=config, rewards=rewards, terminated=np.zeros((s, t), bool),
                       truncated=np.zeros((s, t), bool), episode_returns=returns,
                       episode_lengths=[[20] * len(r) for r in returns], metrics={"critic_loss": loss},
                       agent=None, state=None, compile_seconds=0.01, run_seconds=0.02, steps_run=t, obs_dim=3,
                       action_low=np.array([-2.0]), action_high=np.array([2.0]), evaluations=evaluations)


@pytest.fixture(scope="module")
def fake_training():
    import dmlac_jax.training

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dmlac_jax.training, "train", fake_train)
        yield


@pytest.fixture(scope="module")
def pendulum_out(tmp_path_factory, fake_training):
    run = thesis_run
    root = str(tmp_path_factory.mktemp("thesis"))
    argv = ["pendulum", "--quick", "--seeds", str(SEEDS), "--steps", str(STEPS), "--out-root", root, "--no-progress"]
    assert run.main(argv) == 0
    return run, root, argv


def _assert_png(path):
    assert os.path.getsize(path) > 1000
    with open(path, "rb") as f:
        assert f.read(8) == PNG_MAGIC


def _csv_rows(path):
    import gzip

    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt", newline="") as f:
        return list(csv.DictReader(f))


def test_quick_pendulum_writes_run_dirs_summary_and_figure(pendulum_out):
    from dmlac_jax.results_io import COMPACT_FILES, PER_STEP_FILES, load_run

    run, root, _ = pendulum_out
    exp_dir = os.path.join(root, "pendulum")
    keys = [v.key for v in spec.EXPERIMENTS["pendulum"].variants]
    assert keys == ["dmlac-1step", "dmlac-1step-uniform", "ddpg", "dmlac-1step-original",
                    "dmlac-1step-thesis-seeding", "dmlac-1step-original-thesis-seeding", "ddpg-code",
                    "ddpg-code-original"]
    for key in keys:
        d = os.path.join(exp_dir, key)
        assert sorted(os.listdir(d)) == sorted([*COMPACT_FILES, *PER_STEP_FILES, "runner.json"])
        meta = json.load(open(os.path.join(d, "runner.json")))
        assert meta["status"] == "complete" and meta["wall_seconds"] > 0 and len(meta["sessions"]) == 1
        assert meta["config"]["total_steps"] == STEPS and meta["config"]["num_seeds"] == SEEDS
        # The compact curve: every 10th step of the per-step cumulative reward, exactly.
        steps = [r for r in _csv_rows(os.path.join(d, "rewards.csv.gz")) if r["seed"] == "1"]
        curve = _csv_rows(os.path.join(d, "cumulative_reward.csv"))
        assert [int(r["step"]) for r in curve] == list(range(10, STEPS + 1, 10))
        assert [r["seed_1"] for r in curve] == [steps[t - 1]["cumulative_reward"] for t in range(10, STEPS + 1, 10)]
        summary = json.load(open(os.path.join(d, "summary.json")))
        assert summary["figure_title"].startswith("Pendulum: ") and "--quick" in summary["figure_title"]
        full, compact = load_run(d), load_run(d, per_step=False)
        assert full.has_steps and not compact.has_steps and full.rewards.shape == (SEEDS, STEPS)
        np.testing.assert_array_equal(compact.final_cumulative_reward, full.rewards.sum(axis=1))
        np.testing.assert_array_equal(compact.cumulative_at(30), full.cumulative_rewards[:, 29])
        with pytest.raises(ValueError, match="no per-step rewards"):
            compact.rewards
        _assert_png(os.path.join(d, "cumulative_reward.png"))
    _assert_png(os.path.join(exp_dir, "cumulative_reward.png"))

    rows = _csv_rows(os.path.join(exp_dir, "summary.csv"))
    assert [r["variant"] for r in rows] == keys
    exp = json.load(open(os.path.join(exp_dir, "experiment.json")))
    for r in rows:
        values = [float(v) for v in r["values"].split()]
        assert len(values) == SEEDS and int(r["total_steps"]) == STEPS
        assert float(r["mean"]) == pytest.approx(np.mean(values))
        assert float(r["ci_low"]) <= float(r["mean"]) <= float(r["ci_high"])
        summary = json.load(open(os.path.join(exp_dir, r["variant"], "summary.json")))
        assert values == summary["final_cumulative_reward"]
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


def test_a_killed_invocation_keeps_its_wall_time_up_to_its_last_heartbeat(tmp_path, monkeypatch):
    """runner.json holds a training invocation's session while it runs, its wall time rewritten
    every heartbeat; what a killed process leaves behind (that file as it was mid-run) is marked
    killed by the next invocation, which counts its time. Other exceptions are recorded."""
    import time

    import dmlac_jax.training as training
    from dmlac_jax import Config

    monkeypatch.setattr(thesis_run, "HEARTBEAT_SECONDS", 0.02)
    run_dir = str(tmp_path / "variant")
    runner = os.path.join(run_dir, "runner.json")
    config = Config.preset("pendulum", algo="ddpg", total_steps=20, num_seeds=1)
    mid_run = []

    def interrupted_after(seconds, error=KeyboardInterrupt):
        def fake_train(config, init=None, checkpoint_dir=None, resume=True):
            time.sleep(seconds)
            mid_run.append(open(runner).read())
            raise error
        return fake_train

    monkeypatch.setattr(training, "train", interrupted_after(0.3))
    with pytest.raises(KeyboardInterrupt):
        thesis_run.run_variant(run_dir, config, thesis_run.Options())
    on_disk = json.loads(mid_run[0])
    (session,) = on_disk["sessions"]
    assert session["outcome"] == "running" and 0.1 < session["wall_seconds"] < 0.3 + 0.5
    assert on_disk["wall_seconds"] == session["wall_seconds"]

    with open(runner, "w") as f:  # as a killed process would have left it
        f.write(mid_run[0])
    monkeypatch.setattr(training, "train", interrupted_after(0.1))
    with pytest.raises(KeyboardInterrupt):
        thesis_run.run_variant(run_dir, config, thesis_run.Options())
    meta = json.load(open(runner))
    assert [s["outcome"] for s in meta["sessions"]] == ["killed", "interrupted"]
    assert meta["sessions"][0]["wall_seconds"] == session["wall_seconds"] and meta["sessions"][1]["wall_seconds"] >= 0.1
    assert meta["wall_seconds"] == pytest.approx(sum(s["wall_seconds"] for s in meta["sessions"]))
    assert meta["status"] == "interrupted"

    monkeypatch.setattr(training, "train", interrupted_after(0.0, RuntimeError("boom")))
    with pytest.raises(RuntimeError):
        thesis_run.run_variant(run_dir, config, thesis_run.Options())
    meta = json.load(open(runner))
    assert meta["status"] == "failed" and meta["sessions"][-1]["outcome"] == "failed"
    assert "boom" in meta["sessions"][-1]["error"] and "boom" in meta["error"]


def test_report_renders_a_table_from_the_run(pendulum_out, tmp_path):
    _, root, _ = pendulum_out
    out = str(tmp_path / "RESULTS.md")
    assert report.main(["--results-root", root, "--out", out, "--no-figures"]) == 0
    text = open(out).read()
    assert "| DMLAC 1-step | 2 × 60 |" in text and "| DDPG | 2 × 60 |" in text
    assert "≈ -5,800" in text and "≈ -8,000" in text  # the thesis' references beside ours
    assert "Not the thesis protocol" in text
    link = os.path.relpath(os.path.join(root, "pendulum", "cumulative_reward.png"), str(tmp_path))
    assert f"]({link})" in text
    # Experiments without results say so and show no numbers of ours.
    section = text.split("## MountainCarContinuous")[1].split("\n## ")[0]
    assert section.count("| not run |") == len(spec.EXPERIMENTS["mountaincar"].variants) == 6
    assert "Command (not run yet)" in section and "DMLAC 3-step λ=0.5, uniform" in section


def _compact_copy(root, dest):
    """What git keeps of a results root: no per-step files, no checkpoints, no figures."""
    import shutil

    shutil.copytree(root, dest, ignore=shutil.ignore_patterns("*.csv.gz", "*.png", "checkpoint"))
    return dest


def test_report_redraws_every_figure_and_the_tables_from_the_compact_files(pendulum_out, tmp_path):
    _, root, _ = pendulum_out
    copy = _compact_copy(root, str(tmp_path / "results"))
    assert report.main(["--results-root", copy, "--out", str(tmp_path / "RESULTS.md"),
                        "--diagnostics-root", ""]) == 0
    pngs = sorted(os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs
                  if f.endswith(".png"))
    assert len(pngs) == 1 + len(spec.EXPERIMENTS["pendulum"].variants)  # the experiment's figure and one per variant
    for rel in pngs:  # the very figures run.py drew
        assert open(os.path.join(copy, rel), "rb").read() == open(os.path.join(root, rel), "rb").read(), rel
    # The summaries, too, come out the same from the compact files.
    old = json.load(open(os.path.join(root, "pendulum", "experiment.json")))
    opts = thesis_run.Options(seeds=SEEDS, steps=STEPS, quick=True, out_root=copy)
    new = thesis_run.summarize_experiment(spec.EXPERIMENTS["pendulum"], opts, [])
    assert new["variants"] == old["variants"] and new["figures"] == old["figures"]


def test_transfer_and_gym_protocol_pipelines(tmp_path, fake_training):
    root = str(tmp_path / "results")
    common = ["--quick", "--seeds", str(SEEDS), "--steps", str(STEPS), "--out-root", root, "--no-progress",
              "--variants", "ddpg"]
    assert thesis_run.main(["reacher-transfer", *common]) == 0
    assert thesis_run.main(["gym-protocol", *common]) == 0
    transfer = json.load(open(os.path.join(root, "reacher-transfer", "experiment.json")))
    assert sorted(transfer["figures"]) == ["full_cumulative_reward", "phase2_cumulative_reward",
                                           "transfer_vs_scratch"]
    ddpg = transfer["variants"]["ddpg"]
    assert ddpg["step_offset"] == STEPS and ddpg["scratch_source"] == "scratch-ddpg"
    scratch = json.load(open(os.path.join(root, "reacher-transfer", "scratch-ddpg", "summary.json")))
    assert ddpg["metrics"]["scratch_cumulative_reward"]["values"] == scratch["final_cumulative_reward"]
    gym = json.load(open(os.path.join(root, "gym-protocol", "experiment.json")))
    assert sorted(gym["figures"]) == ["cumulative_reward", "eval_return", "training_episode_returns"]
    ev = gym["variants"]["ddpg"]["eval"]
    assert ev["steps"] == list(range(6, STEPS + 1, 6))
    summary = json.load(open(os.path.join(root, "gym-protocol", "ddpg", "summary.json")))
    assert summary["evaluations"]["step"] == ev["steps"] and summary["evaluations"]["returns"] == ev["returns"]

    import figures as thesis_figures  # in THESIS, on sys.path

    copy = _compact_copy(root, str(tmp_path / "compact"))
    out = str(tmp_path / "RESULTS.md")
    assert report.main(["--results-root", copy, "--out", out, "--no-figures"]) == 0
    for name, data in (("reacher-transfer", transfer), ("gym-protocol", gym)):  # what report.redraw draws
        made = thesis_figures.draw_experiment(spec.EXPERIMENTS[name], os.path.join(copy, name), data)
        assert made == data["figures"]
        for fname in data["figures"].values():
            a, b = os.path.join(root, name, fname), os.path.join(copy, name, fname)
            assert open(a, "rb").read() == open(b, "rb").read(), (name, fname)
    text = open(out).read()
    assert "Second target, transfer against learning it from scratch" in text
    assert "Deterministic evaluation during training" in text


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
    # Another length is another variant, even where the library could extend the run (no epsilon
    # decay over the run's length: MountainCar's preset explores by OU warm-up only).
    mc = Config.preset("mountaincar")
    assert run._config_diff(json.loads(mc.to_json()), mc.replace(total_steps=16_000)) == ["total_steps"]


def test_ou_first_episode_counts_steps_to_the_goal(capsys):
    import ou_first_episode  # in THESIS, on sys.path

    assert ou_first_episode.main(["--seeds", "2", "--steps", "20000"]) == 0
    out = capsys.readouterr().out
    assert "2 seeds: 2 reached the goal within 20000 steps" in out
    per_seed = json.loads(out.split("per seed:")[1])
    assert all(50 < x <= 20_000 for x in per_seed)  # OU actions need far more than 50 steps


def test_expert_under_epsilon_bounds_the_pendulum_protocol():
    import expert_under_epsilon as ex  # in THESIS, on sys.path

    from dmlac_jax import Config

    # Episodic Pendulum: the expert swings up and holds the pendulum up for 100 steps early.
    episodic = Config.preset("pendulum-episodic", total_steps=300)
    totals, first_end = ex.rollouts("expert", episodic, 3)
    assert totals.shape == (3, 300) and np.all(np.diff(totals, axis=1) <= 0)  # Pendulum costs
    assert np.all((first_end >= 101) & (first_end <= 300))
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


def test_fidelity_tables_give_rliable_iqms_at_the_checkpoints_and_the_effects(pendulum_out, monkeypatch):
    from scipy.stats import trim_mean

    from dmlac_jax.results_io import load_run

    _, root, _ = pendulum_out
    monkeypatch.setitem(spec.FIDELITY_CHECKPOINTS, "pendulum", (20, 40, 60))
    monkeypatch.setattr(report, "FIDELITY_REPS", 100)
    lines = report._fidelity(spec.EXPERIMENTS["pendulum"], root)
    text = "\n".join(lines)
    cum = {v.key: load_run(os.path.join(root, "pendulum", v.key)).cumulative_rewards
           for v in spec.EXPERIMENTS["pendulum"].variants}
    row = next(line for line in lines if line.startswith("| DMLAC 1-step, original replay |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == str(SEEDS)
    for j, t in enumerate((20, 40, 60)):
        assert cells[2 + j].split(" [")[0] == report.fmt(trim_mean(cum["dmlac-1step-original"][:, t - 1], 0.25))
        low, high = (float(x.replace(",", "")) for x in cells[2 + j].split(" [")[1].rstrip("]").split(", "))
        values = cum["dmlac-1step-original"][:, t - 1]
        assert values.min() - 0.5 <= low <= high <= values.max() + 0.5  # as printed (rounded)
    assert "| thesis figure 6.2, DMLAC | 5 | — | — | — |" in text  # the figure has no reading at 20-60
    effect = next(line for line in lines if "DDPG at the original code's rates" in line)
    d = cum["ddpg-code"][:, -1].mean() - cum["ddpg"][:, -1].mean()
    assert f"| {report.fmt(d)} [" in effect and "| paired |" in effect  # the same seeds, independent seeding
    # Runs shorter than the last checkpoint are left out.
    monkeypatch.setitem(spec.FIDELITY_CHECKPOINTS, "pendulum", (20, 61))
    assert report._fidelity(spec.EXPERIMENTS["pendulum"], root) == []


def test_first_episode_effects_are_ddpgs_mean_minus_dmlacs_paired_where_the_seeds_match():
    exp = spec.EXPERIMENTS["pendulum-episodic"]
    steps = {"ddpg": [1600, 1500, 1700], "dmlac-1step": [1400, 1450, 1300],
             "ddpg-code": [1800, 1900, 1700], "dmlac-1step-original": [1200, 1250, 1500, 1100],
             "dmlac-1step-uniform": [1500, None, 1600]}
    data = {"variants": {k: {"first_episode_steps": v} for k, v in steps.items()}}
    found = {k: (None, (0, len(v), "independent")) for k, v in steps.items()}
    lines = report._first_episode_effects(exp, data, found)
    text = "\n".join(lines)
    row = next(line for line in lines if line.startswith("| the presets as they are |"))
    assert f"| {report.fmt(np.mean(steps['ddpg']) - np.mean(steps['dmlac-1step']))} [" in row and "| paired |" in row
    row = next(line for line in lines if "as the thesis compared them" in line)
    assert f"| {report.fmt(1800 - 1262.5)} [" in row and "| unpaired |" in row  # 3 seeds against 4
    assert "uniform" not in text  # a seed that never finished its first episode: no comparison
    assert "both with the original" not in text  # a variant that has not run
