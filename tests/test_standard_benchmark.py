"""The standard-protocol benchmark: the presets, a tiny run of ``benchmarks/standard/run.py``
(resumable: a second call skips the finished group) and ``report.py``'s rliable figures checked
against an independent numpy IQM and a hand-computed probability of improvement."""

import json
import os
import shutil
import sys

import numpy as np
import pytest
from scipy import stats

from dmlac_jax import Config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(ROOT, "benchmarks", "standard")
sys.path[:0] = [_BENCH, os.path.dirname(_BENCH)]  # for _siblings.py and benchmarks/_common.py
from _siblings import load as _load  # noqa: E402  (by path: benchmarks/thesis has scripts of the same names)


report, standard_run, spread = _load("report"), _load("run"), _load("spread")
pendulum_optimal, ablations, pendulum_gap = _load("pendulum_optimal"), _load("ablations"), _load("pendulum_gap")
peer, peer_sbx, peer_rejax = _load("_peer"), _load("peer_sbx"), _load("peer_rejax")
plan_compare = _load("plan_compare")


@pytest.mark.parametrize("name", ["pendulum-v1", "mountaincar-v0", "reacher-v5", "halfcheetah-v5"])
def test_standard_presets_are_mbac_and_take_sac_and_ddpg_as_they_are(name):
    c = Config.preset(name)
    assert c.algo == "mbac" and c.effective_time_limit == "standard" and c.discount == 0.99
    assert c.eval_every == 1000 and c.eval_episodes == 10 and c.effective_replay == "uniform"
    for algo in ("sac", "ddpg"):
        other = Config.preset(name, algo=algo)
        assert other.algo == algo and other.effective_replay == "uniform"
    assert Config.preset(name, num_seeds=5, seed=7, total_steps=5000).num_seeds == 5


def test_a_presets_mbac_only_settings_are_dropped_under_sac_and_ddpg_but_an_explicit_one_is_refused():
    """MountainCar's preset sets the disagreement bonus for mbac; sac and ddpg take the rest of the
    preset (the warm-up until the goal) without it, and asking them for the bonus is an error."""
    mbac = Config.preset("mountaincar-v0")
    assert mbac.disagreement_bonus == 1.0 and mbac.warmup_terminations == 1
    for algo in ("sac", "ddpg"):
        other = Config.preset("mountaincar-v0", algo=algo)
        assert other.disagreement_bonus == 0.0 and other.warmup_terminations == 1
        assert other.replace(algo="mbac", disagreement_bonus=1.0) == mbac
        with pytest.raises(ValueError, match="disagreement_bonus.*algo='mbac' only"):
            Config.preset("mountaincar-v0", algo=algo, disagreement_bonus=0.5)
    assert Config.preset("mountaincar-v0", disagreement_bonus=0.0).disagreement_bonus == 0.0


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_halfcheetahs_value_expansion_is_mbacs_alone_and_the_stored_baselines_are_the_presets(algo):
    mbac = Config.preset("halfcheetah-v5")
    assert (mbac.n_step, mbac.lam, mbac.unroll_imagination) == (6, 1.0, True)
    other = Config.preset("halfcheetah-v5", algo=algo)
    assert (other.n_step, other.lam, other.unroll_imagination) == (1, 0.95, False)
    # The baselines' stored groups were run by the preset as it is for them.
    with open(os.path.join(ROOT, "docs", "standard", "halfcheetah-v5", algo, "seeds-100-104", "evals.json")) as f:
        stored = Config.from_dict(json.load(f)["config"])
    assert stored == Config.preset("halfcheetah-v5", algo=algo, seed=100, num_seeds=5, progress=False)


def _fake_group(root, algo, seeds, returns, devices=1, eval_seed_offset=None, step=(1000, 2000), earlier=None):
    d = os.path.join(root, "pendulum-v1", algo, f"seeds-{seeds[0]}-{seeds[-1]}")
    os.makedirs(d, exist_ok=True)
    group = {"task": "pendulum-v1", "algo": algo, "seeds": seeds, "step": list(step), "returns": returns,
             "wall_seconds": 60.0, "updates_per_second": 10.0, "devices": devices, "command": f"run {algo}"}
    if eval_seed_offset is not None:
        group["config"] = {"eval_seed_offset": eval_seed_offset}
    if earlier is not None:
        group["earlier_commands"] = earlier
    with open(os.path.join(d, "evals.json"), "w") as f:
        json.dump(group, f)


def test_the_commands_of_extended_groups_are_listed_in_an_order_that_redoes_them(tmp_path):
    # Seed 100 probed alone, then seeds 100-101 probed (100 skipped as finished), then both extended.
    _fake_group(tmp_path, "mbac", [100], [[1.0, 2.0]], earlier=["probe 100"])
    _fake_group(tmp_path, "mbac", [101], [[1.0, 2.0]], earlier=["probe 100-101"])
    _fake_group(tmp_path, "sac", [100, 101], [[1.0, 2.0], [3.0, 4.0]])
    runs = report.load_task(str(tmp_path / "pendulum-v1"))
    assert runs["mbac"]["commands"] == ["probe 100", "probe 100-101", "run mbac"]
    assert runs["sac"]["commands"] == ["run sac"] and set(runs["mbac"]) == set(runs["sac"])


def test_report_statistics_match_an_independent_computation(tmp_path):
    rng = np.random.default_rng(0)
    new = rng.normal([-400, -150], 30, size=(8, 2))
    base = rng.normal([-900, -300], 60, size=(8, 2))
    _fake_group(tmp_path, "mbac", list(range(0, 4)), new[:4].tolist(), devices=3)
    _fake_group(tmp_path, "mbac", list(range(4, 8)), new[4:].tolist())
    _fake_group(tmp_path, "sac", list(range(0, 8)), base.tolist())
    _fake_group(tmp_path, "sac", list(range(20, 24)), base[:4].tolist())  # seeds no other algo ran
    _fake_group(tmp_path, "ddpg", list(range(2, 10)), rng.normal(-500, 50, size=(8, 2)).tolist())
    runs = report.common_seeds(report.load_task(str(tmp_path / "pendulum-v1")))
    assert runs["mbac"]["seeds"] == list(range(2, 8)) == runs["ddpg"]["seeds"]  # seeds all ran
    s = report.statistics(runs, reps=200)
    for algo in runs:  # IQM: scipy's 25 % trimmed mean of the seeds at each checkpoint
        np.testing.assert_allclose(s["iqm"][algo], stats.trim_mean(runs[algo]["returns"], 0.25, axis=0), rtol=1e-9)
        lo, hi = np.asarray(s["iqm_ci"][algo]).T
        assert np.all(lo <= np.asarray(s["iqm"][algo]) + 1e-9) and np.all(np.asarray(s["iqm"][algo]) <= hi + 1e-9)
    # P(mbac > sac) by hand: the fraction of (i, j) pairs with x_i > y_j (ties count half).
    x, y = runs["mbac"]["returns"], runs["sac"]["returns"]
    for k in range(2):
        by_hand = np.mean((x[:, k, None] > y[None, :, k]) + 0.5 * (x[:, k, None] == y[None, :, k]))
        assert s["probability_of_improvement"]["sac"][k][0] == pytest.approx(by_hand)
    # The performance profile at tau: the fraction of runs scoring above it.
    tau = np.asarray(s["profile"]["tau"])
    np.testing.assert_allclose(s["profile"]["sac"], [(y[:, -1] > t).mean() for t in tau])
    doc = tmp_path / "STANDARD.md"
    doc.write_text("intro\n<!-- tables: benchmarks/standard/report.py -->\nold tables\n")
    assert report.main(["--out-root", str(tmp_path), "--doc", str(doc), "--reps", "100"]) == 0
    text = doc.read_text()
    assert text.startswith("intro") and "old tables" not in text and "| mbac | 6 |" in text
    assert "Target: IQM ≥ -155 at every evaluation from 2,000 on" in text and "| sac | no |" in text
    # Wall time of the groups that ran the compared seeds (60 s each): mbac's two, sac's first only.
    assert "| mbac | 2.0 min | 10, 10 | 3, 1 | 2-7 |" in text and "| sac | 1.0 min | 10 | 1 | 2-7 |" in text
    assert (tmp_path / "pendulum-v1.png").exists() and (tmp_path / "pendulum-v1-profile.png").exists()
    # The report's own command, with its arguments, closes the section's commands.
    assert f"python benchmarks/standard/report.py --out-root {tmp_path} --doc {doc} --reps 100\n```" in text


def test_the_report_checks_each_tasks_target_on_the_stored_curves():
    step = [1000, 2000, 3000]
    _, pendulum = report.TARGETS["pendulum-v1"]
    good = np.array([[-900.0, -150, -140], [-800, -140, -200], [-700, -150, -150], [-600, -145, -150]])
    met, text = pendulum(step, good, [-750.0, -147.5, -150])
    assert met and "2 of 2" in text and "-200" in text
    assert not pendulum(step, good, [-750.0, -156, -150])[0]          # one IQM below -155
    assert not pendulum(step, good - [0, 0, 60], [-750.0, -147.5, -150])[0]  # a seed at -260 from 3,000
    _, mountaincar = report.TARGETS["mountaincar-v0"]
    curves = np.array([[0.0, 93, 80], [91, 92, 94], [0, 0, 90]])  # each seed ≥ 90 once; two at the end
    met, text = mountaincar(step, curves, None)
    assert met and text == ("3 of 3 seeds ≥ 90 at some evaluation by 3,000; 2 of 3 ≥ 90 at 3,000; "
                            "first ≥ 90 at 1,000-3,000 (median 2,000); 1 evaluations below 90 after a seed's first")
    assert not mountaincar(step, curves - [0, 0, 1], None)[0]
    _, reacher = report.TARGETS["reacher-v5"]
    assert reacher(step, None, [-9.0, -4.4, -4.6]) == (True, "best IQM -4.4 (at 2,000); final -4.6")
    assert not reacher(step, None, [-9.0, -4.6, -4.7])[0]


def test_a_finished_group_is_skipped_extended_or_refused_by_what_differs(tmp_path):
    ckpt = str(tmp_path)
    sac = Config.preset("pendulum-v1", algo="sac", progress=False)
    assert standard_run.finished_run_status(sac, sac.replace(progress=True), ckpt) == ("skip", "")
    status, why = standard_run.finished_run_status(sac, sac.replace(total_steps=20_000), ckpt)
    assert status == "refuse" and "no checkpoint" in why
    ddpg = Config.preset("pendulum-v1", algo="ddpg")  # epsilon-greedy over the run's length
    status, why = standard_run.finished_run_status(ddpg, ddpg.replace(total_steps=20_000), ckpt)
    assert status == "refuse" and "cannot be extended" in why


def test_a_resumed_groups_wall_time_adds_its_attempts_and_its_rate_counts_its_own_updates(tmp_path):
    from types import SimpleNamespace

    from dmlac_jax import checkpoint

    ckpt = str(tmp_path / "checkpoint")
    first = standard_run._attempts(ckpt, now=1000.0, command="a")
    assert first == [{"start": 1000.0, "end": None, "command": "a"}]
    os.makedirs(ckpt, exist_ok=True)
    with open(checkpoint.path(ckpt), "wb") as f:
        f.write(b"x")
    os.utime(checkpoint.path(ckpt), (1600.0, 1600.0))  # the stopped attempt's last checkpoint
    second = standard_run._attempts(ckpt, now=5000.0, command="b")
    assert second == [{"start": 1000.0, "end": 1600.0, "command": "a"}, {"start": 5000.0, "end": None, "command": "b"}]
    # A run of 1,000 steps updating (U = 2) from step 256 on, resumed for its last 300 steps: all of
    # them ran updates, 600 in this call; run whole, its 744 update steps are this call's.
    config = SimpleNamespace(total_steps=1000, updates_per_step=2)
    assert standard_run.updates_this_call(SimpleNamespace(config=config, steps_run=300, update_steps=744)) == 600
    assert standard_run.updates_this_call(SimpleNamespace(config=config, steps_run=1000, update_steps=744)) == 1488
    # Resumed before learning started: only the steps from 256 on update.
    assert standard_run.updates_this_call(SimpleNamespace(config=config, steps_run=900, update_steps=744)) == 1488


@pytest.mark.slow
def test_tiny_run_writes_evaluations_and_resumes_as_finished(tmp_path, capsys):
    args = ["pendulum-v1", "--algos", "sac", "--seeds", "2", "--group", "2", "--steps", "40", "--eval-every", "20",
            "--eval-episodes", "1", "--out-root", str(tmp_path), "--no-progress",
            "--set", "policy_hidden=[8]", "--set", "embed_dim=8", "--set", "sa_hidden=[8]", "--set", "batch_size=8",
            "--set", "learning_starts=10"]
    assert standard_run.main(args) == 0
    with open(tmp_path / "pendulum-v1" / "sac" / "seeds-0-1" / "evals.json") as f:
        g = json.load(f)
    assert g["step"] == [20, 40] and np.asarray(g["returns"]).shape == (2, 2) and g["seeds"] == [0, 1]
    assert standard_run.main(args) == 0
    assert "finished, skipped" in capsys.readouterr().out
    # Rerun with more steps, the finished group is extended from its checkpoint; its evaluations so
    # far stay, and it records the command that began it.
    longer = [a if a != "40" else "60" for a in args]
    assert standard_run.main(longer) == 0
    assert "extending its 40 steps to 60" in capsys.readouterr().out
    with open(tmp_path / "pendulum-v1" / "sac" / "seeds-0-1" / "evals.json") as f:
        extended = json.load(f)
    assert extended["step"] == [20, 40, 60] and np.asarray(extended["returns"])[:, :2].tolist() == g["returns"]
    assert extended["attempts"] == 2 and extended["earlier_commands"] == [g["command"]]
    assert "--steps 60" in extended["command"] and extended["wall_seconds"] > g["wall_seconds"]
    # Fewer steps, another field, or no checkpoint to extend from are refused, saying which.
    with pytest.raises(SystemExit, match="a run of 60 steps, more than --steps 20"):
        standard_run.main([a if a != "40" else "20" for a in args])
    with pytest.raises(SystemExit, match=r"another config \(differing fields: \['discount'\]\)"):
        standard_run.main(longer + ["--set", "discount=0.9"])
    # training_metrics reads the group's checkpoint: every logged metric and the return-to-go.
    out = tmp_path / "metrics.json"
    assert _load("training_metrics").main(["pendulum-v1", "--algo", "sac", "--task-dir", str(tmp_path), "--at",
                                           "20,40", "--window", "10", "--tail", "0", "--json", str(out)]) == 0
    with open(out) as f:
        m = json.load(f)
    assert m["step"] == [20, 40] and m["group"] == "seeds-0-1" and m["discount"] == 0.99
    assert {"q_target", "alpha", "return_to_go"} <= set(m["per_seed"])
    assert np.asarray(m["per_seed"]["return_to_go"]).shape == (2, 2)
    assert np.all(np.isfinite(m["per_seed"]["q_target"]))
    # Without its checkpoint (out of git) a finished group cannot be extended.
    shutil.rmtree(tmp_path / "pendulum-v1" / "sac" / "seeds-0-1" / "checkpoint")
    with pytest.raises(SystemExit, match="no checkpoint to extend it from"):
        standard_run.main([a if a != "40" else "80" for a in args])


def test_spread_draws_protocol_evaluations_and_takes_the_iqm_over_seeds():
    rng = np.random.default_rng(0)
    # Policies whose every episode returns the same: every drawn evaluation is the same IQM, that
    # of the per-seed returns (scipy's 25 % trimmed mean over 8 seeds).
    fixed = np.repeat(np.arange(8.0)[:, None] * -10.0, 50, axis=1)
    iqms = spread.protocol_iqms(fixed, 10, 30)
    np.testing.assert_allclose(iqms, stats.trim_mean(fixed[:, 0], 0.25))
    # Episode returns spread with sd 40: one evaluation's seed means have sd 40 / sqrt(10), and the
    # IQM of 8 such means has about that over sqrt(4) (the 4 middle seeds), centred on the mean.
    noisy = -150.0 + 40.0 * rng.standard_normal((8, 2000))
    iqms = spread.protocol_iqms(noisy, 10, 3000)
    assert abs(iqms.mean() + 150.0) < 0.5
    assert 40 / np.sqrt(10) / np.sqrt(8) < iqms.std() < 40 / np.sqrt(10) / np.sqrt(3)


def test_evaluation_par_replays_the_protocols_own_episode_sets():
    """Policy i on episode set i is exactly the evaluation seed i of its run met at that step."""
    from dmlac_jax import train

    config = Config.preset("pendulum-v1", algo="sac", num_seeds=2, seed=11, total_steps=60, eval_every=60,
                           eval_episodes=2, learning_starts=30, batch_size=16, updates_per_step=1,
                           policy_hidden=(16,), sa_hidden=(16,), embed_dim=16, progress=False)
    result = train(config)
    table = spread.evaluation_par([result], 60, 2)  # [policies, sets]
    assert table.shape == (2, 2)
    np.testing.assert_allclose(np.diag(table), result.evaluations["returns"][:, -1], rtol=1e-9)
    assert table[0, 0] != table[0, 1]  # the sets differ


def test_plan_compare_replays_the_final_evaluation_and_plans_on_the_same_episodes(tmp_path, capsys):
    """Horizon 0 is the run's own final evaluation, number for number; a planning horizon plays
    the same episodes by rollouts (other returns); a directory without a checkpoint is refused."""
    from dmlac_jax import train

    config = Config.preset("pendulum-v1", num_seeds=2, seed=11, total_steps=60, eval_every=60, eval_episodes=2,
                           learning_starts=30, batch_size=16, updates_per_step=1, policy_hidden=(16,),
                           sa_hidden=(16,), embed_dim=16, model_hidden=(16,), ensemble_size=2, progress=False)
    group = tmp_path / "mbac" / "seeds-11-12"
    result = train(config, checkpoint_dir=str(group / "checkpoint"))
    out = tmp_path / "plan.json"
    assert plan_compare.main([str(group), "--horizons", "0,3", "--holds", "1,2,5", "--candidates", "4",
                              "--steps", "60", "--episodes", "2", "--json", str(out)]) == 0
    with open(out) as f:
        got = json.load(f)
    np.testing.assert_allclose(np.asarray(got["horizons"]["0"]["per_seed"])[0], result.evaluations["returns"][:, -1],
                               atol=0.01)  # stored to two decimals
    planned = np.asarray(got["horizons"]["3"]["per_seed"])
    assert planned.shape == (1, 2) and np.all(np.isfinite(planned))
    assert not np.allclose(planned[0], result.evaluations["returns"][:, -1])
    assert sorted(got["horizons"]) == ["0", "3", "3-hold2"]  # horizon 0 plans nothing; no hold beyond 3
    held = np.asarray(got["horizons"]["3-hold2"]["per_seed"])
    assert held.shape == (1, 2) and not np.allclose(held, planned)
    assert got["seeds"] == [11, 12] and "horizon   3, hold  2" in capsys.readouterr().out
    assert got["command"].startswith("python benchmarks/standard/plan_compare.py ") and str(out) in got["command"]
    with pytest.raises(SystemExit, match="no checkpoint directory"):
        plan_compare.main([str(tmp_path)])
    exact = tmp_path / "exact.json"
    assert plan_compare.main([str(group), "--horizons", "0,3", "--candidates", "4", "--steps", "60",
                              "--episodes", "2", "--exact-model", "--json", str(exact)]) == 0
    with open(exact) as f:
        got = json.load(f)
    assert sorted(got["horizons"]) == ["0", "exact-3"] and got["exact_model"] is True
    np.testing.assert_allclose(got["horizons"]["0"]["per_seed"], [result.evaluations["returns"][:, -1]], atol=0.01)
    assert np.all(np.isfinite(got["horizons"]["exact-3"]["per_seed"]))
    assert not np.allclose(got["horizons"]["exact-3"]["per_seed"], planned)  # another world than the members'
    for m in (1, 2):  # the first member alone: another planner; both members: the planner as it is
        path = tmp_path / f"members{m}.json"
        assert plan_compare.main([str(group), "--horizons", "3", "--candidates", "4", "--steps", "60",
                                  "--episodes", "2", "--members", str(m), "--json", str(path)]) == 0
        with open(path) as f:
            got = json.load(f)["horizons"]
        assert sorted(got) == [f"members{m}-3"]
        same = np.allclose(got[f"members{m}-3"]["per_seed"], planned, atol=0.01)
        assert same == (m == 2)
    with pytest.raises(SystemExit, match="must be in"):
        plan_compare.main([str(group), "--members", "3"])
    # --bounds: the box's corners among the candidates, another planner; --controller: each episode
    # beside the controller's on the same episode (here a made-up controller 25 ahead on one).
    episodes = np.asarray(json.loads(out.read_text())["horizons"]["3"]["per_episode"])  # [steps, seeds, episodes]
    np.testing.assert_allclose(episodes.mean(axis=2), planned, atol=0.01)
    ahead = np.array([[0.0, 25.0], [1.0, 2.0]])
    ceiling = tmp_path / "optimal.json"
    ceiling.write_text(json.dumps({"evaluations": {"60": {"per_episode": (episodes[0] + ahead).tolist()}}}))
    path = tmp_path / "bounds.json"
    assert plan_compare.main([str(group), "--horizons", "3", "--candidates", "4", "--steps", "60", "--episodes", "2",
                              "--controller", str(ceiling), "--json", str(path)]) == 0
    beside = json.loads(path.read_text())["horizons"]["3"]["controller"]["60"]
    assert beside["behind"] == [[0, 1, 25.0]] and beside["share_of_gap_from_them"] == pytest.approx(25 / 28, abs=1e-3)
    np.testing.assert_allclose(beside["gap_per_seed"], [12.5, 1.5], atol=0.01)
    assert "place 0 episode 1: 25.0 (89% of the gap)" in capsys.readouterr().out
    assert plan_compare.main([str(group), "--horizons", "3", "--candidates", "4", "--steps", "60", "--episodes", "2",
                              "--bounds", "--json", str(path)]) == 0
    got = json.loads(path.read_text())
    assert sorted(got["horizons"]) == ["bounds-3"] and got["bounds"] is True
    assert not np.allclose(got["horizons"]["bounds-3"]["per_seed"], planned, atol=0.01)
    with pytest.raises(SystemExit, match="no per-episode returns at steps"):
        plan_compare.main([str(group), "--horizons", "3", "--steps", "70", "--controller", str(ceiling)])


def test_plan_compare_exact_model_is_pendulum_v1s_own_step():
    """Inside ``exact_pendulum_members`` every member steps as Gymnasium's Pendulum-v1 does from
    the state behind the observation; outside it the learned members' step is back."""
    import gymnasium
    import jax.numpy as jnp

    from dmlac_jax.models import ModelEnsemble

    learned_step = ModelEnsemble.member_step
    rng = np.random.default_rng(0)
    th, thdot = rng.uniform(-np.pi, np.pi, (2, 3)), rng.uniform(-8, 8, (2, 3))
    torque = rng.uniform(-2.5, 2.5, (2, 3, 1)).astype(np.float32)  # some beyond the bound: clipped
    obs = np.stack([np.cos(th), np.sin(th), thdot], -1).astype(np.float32)
    with plan_compare.exact_pendulum_members():
        next_obs, reward, continuation = ModelEnsemble.member_step(None, None, None, jnp.asarray(obs),
                                                                    jnp.asarray(torque))
    assert ModelEnsemble.member_step is learned_step
    env = gymnasium.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    for k in range(2):
        for n in range(3):
            env.state = np.array([th[k, n], thdot[k, n]])
            want_obs, want_reward, *_ = env.step(torque[k, n])
            np.testing.assert_allclose(next_obs[k, n], want_obs, atol=1e-5)
            np.testing.assert_allclose(reward[k, n], want_reward, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(continuation, np.ones((2, 3)))


def test_a_group_run_alone_meets_the_episodes_of_its_place_in_a_larger_group():
    """Seed 12 run alone with eval_seed_offset=1 trains and is evaluated exactly as seed 12 at
    place 1 of a group of two; at offset 0 its final policy meets other episodes."""
    from dmlac_jax import train
    from dmlac_jax.evaluation import evaluate_policy

    config = Config.preset("pendulum-v1", algo="sac", num_seeds=2, seed=11, total_steps=60, eval_every=30,
                           eval_episodes=2, learning_starts=30, batch_size=16, updates_per_step=1,
                           policy_hidden=(16,), sa_hidden=(16,), embed_dim=16, progress=False)
    pair = train(config)
    alone = train(config.replace(num_seeds=1, seed=12, eval_seed_offset=1))
    np.testing.assert_allclose(alone.evaluations["returns"][0], pair.evaluations["returns"][1], rtol=1e-6)
    at_place_0 = evaluate_policy(alone.config, alone.agent, alone.obs_dim, alone.action_low, "Pendulum-v1", 2,
                                 seed=10_000 + 60)
    assert abs(at_place_0[0] - alone.evaluations["returns"][0, -1]) > 1e-3
    with pytest.raises(ValueError, match="eval_seed_offset"):
        config.replace(eval_seed_offset=-1)


def test_run_places_one_seed_groups_as_in_a_group_of_eval_group(capsys):
    args = standard_run.make_parser().parse_args(["halfcheetah-v5", "--seed", "100", "--group", "1",
                                                  "--eval-group", "5"])
    assert [standard_run.eval_place(first, args) for first in range(100, 106)] == [0, 1, 2, 3, 4, 0]
    config = standard_run.build_config("halfcheetah-v5", "mbac", 103, 1, args)
    assert config.seed == 103 and config.num_seeds == 1 and config.eval_seed_offset == 3
    same = standard_run.make_parser().parse_args(["halfcheetah-v5", "--seed", "100", "--group", "5"])
    assert standard_run.eval_place(105, same) == 0  # default: a seed's place is its index in its group
    with pytest.raises(SystemExit):
        standard_run.main(["pendulum-v1", "--group", "2", "--eval-group", "5"])
    assert "--eval-group must be a positive multiple of --group (2), got 5" in capsys.readouterr().err


def test_the_optimal_controllers_dynamics_are_gymnasiums_pendulum_step():
    import gymnasium as gym

    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(50):
        theta, speed, u = rng.uniform(-4, 4), rng.uniform(-8, 8), rng.uniform(-2, 2)
        env.state = np.array([theta, speed])
        _, r, *_ = env.step(np.array([u], np.float32))
        mine = pendulum_optimal.dynamics(np, theta, speed, np.float32(u))
        np.testing.assert_allclose(mine, (r, *env.state), rtol=1e-5, atol=1e-6)


def test_the_optimal_controllers_grid_interpolates_bilinearly_and_wraps_theta():
    grid = pendulum_optimal.Grid(8, 5)  # theta step pi/4, speed step 4
    values = np.arange(40.0).reshape(8, 5)
    at = lambda th, sp: float(grid.interp(values, np.float32(th), np.float32(sp)))  # noqa: E731
    assert at(grid.theta[3], grid.speed[2]) == pytest.approx(values[3, 2])
    assert at(grid.theta[3], 2.0) == pytest.approx(0.5 * (values[3, 2] + values[3, 3]))  # half a speed step
    assert at(grid.theta[3] + np.pi / 8, -8.0) == pytest.approx(0.5 * (values[3, 0] + values[4, 0]))
    # theta = pi - pi/8 lies half-way between the last node (3 pi / 4) and the first (-pi = pi).
    assert at(np.pi - np.pi / 8, 8.0) == pytest.approx(0.5 * (values[7, 4] + values[0, 4]))
    assert at(grid.theta[1] + 2 * np.pi, 0.0) == pytest.approx(values[1, 2])


def test_the_optimal_controllers_last_two_backups_match_an_independent_numpy_scipy_recursion():
    """``V_200 = 0``, ``V_199 = max_u r`` and ``V_198`` recomputed with scipy's interpolator on a
    theta axis closed by hand (the node at pi repeats -pi): the time indexing and the wrap."""
    from scipy.interpolate import RegularGridInterpolator

    grid = pendulum_optimal.Grid(24, 17)
    values = pendulum_optimal.solve(grid, 9)
    theta, speed = np.meshgrid(grid.theta, grid.speed, indexing="ij")
    torques = np.linspace(-2, 2, 9)
    assert not values[200].any()
    np.testing.assert_allclose(values[199], -(pendulum_optimal.angle_normalize(theta) ** 2 + 0.1 * speed ** 2),
                               rtol=1e-5, atol=1e-5)  # u = 0 is among the torques
    closed = RegularGridInterpolator((np.append(grid.theta, np.pi), grid.speed),
                                     np.concatenate([values[199], values[199][:1]]).astype(np.float64))
    best = np.full(theta.shape, -np.inf)
    for u in torques:
        r = -(pendulum_optimal.angle_normalize(theta) ** 2 + 0.1 * speed ** 2 + 0.001 * u ** 2)
        sp2 = np.clip(speed + (15.0 * np.sin(theta) + 3.0 * u) * 0.05, -8, 8)
        th2 = pendulum_optimal.angle_normalize(theta + sp2 * 0.05)
        best = np.maximum(best, r + closed(np.stack([th2, sp2], axis=-1)))
    np.testing.assert_allclose(values[198], best, rtol=1e-4, atol=1e-4)
    assert np.all(values[:-1] <= values[1:] + 1e-4)  # more steps to go: more cost to come


def test_the_optimal_controller_plays_the_protocols_start_states():
    """``play``'s episodes for sets seeded s, s + 1 are the evaluation's: each env seeded at its
    first reset (as :func:`dmlac_jax.evaluation.episode_returns`), then reset unseeded."""
    from dmlac_jax.envs.gym_env import GymnasiumEnv

    starts = []

    def record(t, theta, speed):
        if t == 0:
            starts.append(np.stack([np.cos(theta), np.sin(theta), speed], axis=1))
        return np.zeros_like(theta)

    returns, _ = pendulum_optimal.play(record, [10_300, 10_301], 2)
    assert returns.shape == (2, 2)
    for i, seed in enumerate([10_300, 10_301]):
        env = GymnasiumEnv("Pendulum-v1", seed=seed, time_limit="standard")
        for e in range(2):
            np.testing.assert_allclose(starts[e][i], env.reset(), rtol=1e-6, atol=1e-6)


def test_the_optimal_controller_lines_up_stored_groups_by_their_seeds_place(tmp_path):
    """Two stored groups of 5: every seed keeps its place in its group (the episode set it met)."""
    for first in (100, 105):
        _fake_group(tmp_path, "mbac", list(range(first, first + 5)), (np.arange(10.0).reshape(5, 2) + first).tolist())
    runs = pendulum_optimal.stored_runs(str(tmp_path / "pendulum-v1"))
    assert runs["mbac"]["offsets"] == [0, 1, 2, 3, 4] * 2
    np.testing.assert_array_equal(runs["mbac"]["returns"]["2000"],
                                  np.concatenate([np.arange(1.0, 10, 2) + 100, np.arange(1.0, 10, 2) + 105]))


def test_ablations_compare_a_variant_with_the_preset_on_its_seeds_and_the_controller_on_their_sets(tmp_path):
    """The preset's group of 10 cut to the variant's 5 seeds (same places, so the same episode
    sets); IQMs as scipy's trimmed mean; P(variant > preset) by hand; the gap to the controller's
    IQM over sets 0-4; a variant whose seeds sit elsewhere in their groups is refused."""
    rng = np.random.default_rng(1)
    preset = rng.normal([-600, -160], 20, size=(10, 2))
    variant = rng.normal([-500, -150], 20, size=(5, 2))
    _fake_group(tmp_path / "standard", "mbac", list(range(100, 110)), preset.tolist())
    _fake_group(tmp_path / "abl" / "u10", "mbac", list(range(100, 105)), variant.tolist())
    rows = ablations.load_rows("pendulum-v1", ["u10"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"))
    assert rows["preset"]["seeds"] == list(range(100, 105))
    np.testing.assert_array_equal(rows["preset"]["returns"], preset[:5])
    ceiling = {"evaluations": {str(s): {"per_set_mean": list(np.arange(10.0) - off)} for s, off in
                               ((1000, 400), (2000, 140))}}
    out = ablations.compare(rows, reps=100, ceiling=ceiling, task="pendulum-v1")
    for name, x in (("preset", preset[:5]), ("u10", variant)):
        np.testing.assert_allclose(out["rows"][name]["iqm"], stats.trim_mean(x, 0.25, axis=0), rtol=1e-9)
    controller = stats.trim_mean(np.arange(5.0)[:, None] - np.array([400, 140]), 0.25, axis=0)
    np.testing.assert_allclose(out["ceiling_iqm"], controller)
    np.testing.assert_allclose(out["rows"]["u10"]["gap_to_ceiling"], controller - out["rows"]["u10"]["iqm"])
    for k in range(2):
        by_hand = np.mean(variant[:, k, None] > preset[None, :5, k])
        assert out["rows"]["u10"]["probability_of_improvement_over_preset"][k][0] == pytest.approx(by_hand)
    assert out["rows"]["u10"]["target_met"] is False  # -500 at 1,000 is fine, but the IQM at 2,000 is not >= -155
    assert out["rows"]["u10"]["final_per_seed"] == variant[:, -1].tolist()
    assert out["ceiling_final_per_set"] == (np.arange(5.0) - 140).tolist()  # sets 0-4 at the last step
    table = ablations.markdown(out)
    assert "| controller |" in table and "| u10 |" in table and "P(variant > preset)" in table
    assert "| controller (same episodes) | -140.0 | -139.0 | -138.0 | -137.0 | -136.0 |" in table
    _fake_group(tmp_path / "abl" / "moved", "mbac", list(range(99, 104)), variant.tolist())
    with pytest.raises(SystemExit, match="variants ran different training seeds"):
        ablations.load_rows("pendulum-v1", ["u10", "moved"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"))
    for seed in range(100, 105):  # one seed per group, each evaluated at its place in a group of 5
        _fake_group(tmp_path / "abl" / "alone", "mbac", [seed], variant[seed - 100:seed - 99].tolist(),
                    eval_seed_offset=seed - 100)
    alone = ablations.load_rows("pendulum-v1", ["alone"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"))
    np.testing.assert_array_equal(alone["alone"]["returns"], variant)
    (tmp_path / "abl" / "alone" / "pendulum-v1" / "mbac" / "seeds-101-101" / "evals.json").unlink()
    _fake_group(tmp_path / "abl" / "alone", "mbac", [101], variant[1:2].tolist())  # at place 0
    with pytest.raises(SystemExit, match=r"seeds \[101\] hold other places"):
        ablations.load_rows("pendulum-v1", ["alone"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"))
    _fake_group(tmp_path / "abl" / "short", "mbac", list(range(100, 105)), variant[:, :1].tolist(), step=(1000,))
    short = ablations.load_rows("pendulum-v1", ["short"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"))
    assert short["preset"]["step"] == [1000]  # the preset's curve up to the variant's last step
    table = ablations.markdown(ablations.compare(short, reps=50, ceiling=None, task="pendulum-v1"))
    assert "| 1.0 min (for 2,000 steps) |" in table and "| short |" in table
    np.testing.assert_array_equal(short["preset"]["returns"], preset[:5, :1])
    with pytest.raises(SystemExit, match="evaluated at different steps"):
        ablations.load_rows("pendulum-v1", ["u10", "short"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"))
    _fake_group(tmp_path / "abl" / "off", "mbac", list(range(100, 105)), variant[:, :1].tolist(), step=(1500,))
    with pytest.raises(SystemExit, match=r"variants evaluated at steps \[1500\], the preset at \[1000, 2000\]"):
        ablations.load_rows("pendulum-v1", ["off"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"))
    picked = ablations.load_rows("pendulum-v1", ["u10"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"),
                                 seeds=[101, 103])
    np.testing.assert_array_equal(picked["u10"]["returns"], variant[[1, 3]])
    np.testing.assert_array_equal(picked["preset"]["returns"], preset[[1, 3]])
    with pytest.raises(SystemExit, match=r"u10 lacks the training seeds \[120\]"):
        ablations.load_rows("pendulum-v1", ["u10"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"),
                            seeds=[101, 120])
    _fake_group(tmp_path / "standard2", "mbac", list(range(95, 105)), preset.tolist())
    with pytest.raises(SystemExit, match=r"seeds \[100, 101, 102, 103, 104\] hold other places"):
        ablations.load_rows("pendulum-v1", ["u10"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard2"))


def test_ablations_take_the_presets_row_over_its_own_seeds_when_asked(tmp_path):
    """``preset_seeds``: a two-seed variant against five of the preset's ten seeds; the IQMs as
    scipy's trimmed means, P(variant > preset) by hand over the 2 x 5 pairs, the final table with
    each row in its seeds' columns; the controller and a moved shared seed are refused."""
    rng = np.random.default_rng(2)
    preset = rng.normal([3000, 3500], 600, size=(10, 2))
    variant = rng.normal([3200, 3600], 600, size=(2, 2))
    _fake_group(tmp_path / "standard", "mbac", list(range(100, 110)), preset.tolist())
    _fake_group(tmp_path / "abl" / "probe", "mbac", [100, 101], variant.tolist(), eval_seed_offset=0)
    rows = ablations.load_rows("pendulum-v1", ["probe"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"),
                               preset_seeds=[104, 100, 101, 102, 103])
    assert rows["preset"]["seeds"] == [100, 101, 102, 103, 104] and rows["probe"]["seeds"] == [100, 101]
    out = ablations.compare(rows, reps=100, ceiling=None, task="pendulum-v1")
    assert out["seeds"] == [100, 101] and out["preset_seeds"] == [100, 101, 102, 103, 104]
    np.testing.assert_allclose(out["rows"]["preset"]["iqm"], stats.trim_mean(preset[:5], 0.25, axis=0), rtol=1e-9)
    np.testing.assert_allclose(out["rows"]["probe"]["iqm"], stats.trim_mean(variant, 0.25, axis=0), rtol=1e-9)
    for k in range(2):
        by_hand = np.mean(variant[:, k, None] > preset[None, :5, k])
        assert out["rows"]["probe"]["probability_of_improvement_over_preset"][k][0] == pytest.approx(by_hand)
    assert out["rows"]["preset"]["seeds"] == [100, 101, 102, 103, 104] and "seeds" not in out["rows"]["probe"]
    table = ablations.markdown(out)
    final = [f"{v:.0f}" for v in preset[:5, -1]]
    assert "| variant | seed 100 | seed 101 | seed 102 | seed 103 | seed 104 |" in table
    assert "| preset | " + " | ".join(final) + " |" in table
    assert f"| probe | {variant[0, -1]:.0f} | {variant[1, -1]:.0f} |  |  |  |" in table
    assert "seeds not in both met other evaluation episodes" in table
    with pytest.raises(SystemExit, match="--ceiling needs the preset on the variants' own seeds"):
        ablations.compare(rows, reps=10, ceiling={"evaluations": {}}, task="pendulum-v1")
    with pytest.raises(SystemExit, match=r"the preset run lacks the training seeds \[120\]"):
        ablations.load_rows("pendulum-v1", ["probe"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"),
                            preset_seeds=[100, 120])
    _fake_group(tmp_path / "abl" / "moved", "mbac", [100, 101], variant.tolist(), eval_seed_offset=3)
    with pytest.raises(SystemExit, match=r"seeds \[100, 101\] hold other places"):
        ablations.load_rows("pendulum-v1", ["moved"], "mbac", str(tmp_path / "abl"), str(tmp_path / "standard"),
                            preset_seeds=list(range(100, 105)))
    assert ablations.seed_list("100,101,", "--preset-seeds") == [100, 101] and ablations.seed_list(None, "x") is None
    with pytest.raises(SystemExit, match="--preset-seeds must be comma-separated integers"):
        ablations.seed_list("100;101", "--preset-seeds")


def test_the_optimal_controller_swings_up_from_rest_and_scores_its_dp_value():
    """From hanging at rest (theta = pi) the DP controller swings up and holds the pendulum upright
    in the real env, and its return is the DP's value there (coarse grid, a few per cent)."""
    grid = pendulum_optimal.Grid(120, 81)
    values = pendulum_optimal.solve(grid, 21)
    assert values.shape == (201, 120, 81) and not values[-1].any()
    act = pendulum_optimal.controller(grid, values, 101)
    predicted = float(grid.interp(values[0], np.float32(np.pi), np.float32(0.0)))
    state, total = np.array([np.pi]), np.array([0.0])
    speed = np.array([0.0])
    for t in range(pendulum_optimal.EPISODE):
        r, state, speed = pendulum_optimal.dynamics(np, state, speed, act(t, state, speed))
        total += r
    assert abs(pendulum_optimal.angle_normalize(state[0])) < 0.05 and abs(speed[0]) < 0.1
    assert -450 < total[0] < -200 and total[0] == pytest.approx(predicted, rel=0.01)
    # In the real env, from the start states of an evaluation's episode set (env seed 10,500 then
    # its next reset): the returns are the DP's values at those states.
    returns, dp = pendulum_optimal.play(act, [10_500], 2, lambda th, sp: np.asarray(grid.interp(values[0], th, sp)))
    assert returns.shape == dp.shape == (1, 2)
    np.testing.assert_allclose(returns, dp, rtol=0.05, atol=3.0)


@pytest.fixture(scope="module")
def coarse_dp():
    grid = pendulum_optimal.Grid(120, 81)
    return grid, pendulum_optimal.solve(grid, 21)


def test_the_gaps_advantage_loss_is_the_best_q_minus_the_policys_and_zero_for_the_controller(coarse_dp):
    """``loss = max_u Q_t(s, u) - Q_t(s, pi(s))`` over 401 torques, Q from numpy: the dynamics
    and the grid's interpolation of V_{t+1}; non-negative, zero at its own best torque."""
    grid, values = coarse_dp
    loss = pendulum_gap.advantage_loss(grid, values)
    rng = np.random.default_rng(3)
    theta, speed, u = rng.uniform(-np.pi, np.pi, 6), rng.uniform(-8, 8, 6), rng.uniform(-2, 2, 6)
    t = 150
    lost, best = loss(t, theta, speed, u)
    torques = np.linspace(-2, 2, 401)

    def q(us):
        r, th2, sp2 = pendulum_optimal.dynamics(np, theta[:, None], speed[:, None], us)
        return r + np.asarray(grid.interp(values[t + 1], th2, sp2))

    q_all = q(np.broadcast_to(torques, (6, 401)))
    np.testing.assert_allclose(lost, q_all.max(axis=1) - q(u[:, None])[:, 0], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(best, torques[q_all.argmax(axis=1)])
    assert np.all(lost >= -1e-5)
    np.testing.assert_allclose(loss(t, theta, speed, best)[0], 0.0, atol=1e-5)


def test_the_gap_scores_each_step_at_the_state_the_env_was_in(coarse_dp):
    """Along a played episode ``max_u Q_t(s_t, u) - loss_t = Q_t(s_t, u_t) = r_t + V_{t+1}(s_{t+1})``
    with the env's own reward and next state: the recorded states, torques and losses line up."""
    grid, values = coarse_dp
    loss = pendulum_gap.advantage_loss(grid, values)
    scored = pendulum_gap.play_scored(lambda obs: 0.7 * np.ones(len(obs)), loss, [123, 456], 1)
    assert scored["loss"].shape == (2, 1, 200) and scored["returns"].shape == (2, 1)
    th, sp, u = scored["theta"][:, 0], scored["speed"][:, 0], scored["u"][:, 0]
    np.testing.assert_allclose(u, 0.7)
    r, th2, sp2 = pendulum_optimal.dynamics(np, th, sp, u)  # the env's step, checked against Gymnasium's
    np.testing.assert_allclose(r.sum(axis=1), scored["returns"][:, 0], rtol=1e-5)
    np.testing.assert_allclose(pendulum_optimal.angle_normalize(th2[:, :-1] - th[:, 1:]), 0.0, atol=1e-5)
    np.testing.assert_allclose(sp2[:, :-1], sp[:, 1:], atol=1e-5)
    for t in (0, 57, 198):
        best_q = r[:, t] + np.asarray(grid.interp(values[t + 1], th2[:, t], sp2[:, t])) + scored["loss"][:, 0, t]
        lost, best = loss(t, th[:, t], sp[:, t], scored["best_u"][:, 0, t])
        np.testing.assert_allclose(lost, 0.0, atol=1e-5)  # best_u is the argmax at that very state
        r_best, th_b, sp_b = pendulum_optimal.dynamics(np, th[:, t], sp[:, t], best)
        np.testing.assert_allclose(best_q, r_best + np.asarray(grid.interp(values[t + 1], th_b, sp_b)), atol=1e-3)


def test_the_gap_breakdown_and_the_critics_verdict_by_hand():
    """Two episodes of two steps: the upright / swinging / against split and the worst episode's
    share by hand; a critic that agrees with the controller is right at every picked step."""
    scored = {"theta": np.array([[[0.1, 2.0]], [[3.0, 0.2]]]), "speed": np.zeros((2, 1, 2)),
              "u": np.array([[[0.5, -1.0]], [[2.0, 1.0]]]), "best_u": np.array([[[1.0, 2.0]], [[-2.0, 0.3]]]),
              "loss": np.array([[[0.5, 3.0]], [[1.0, 0.01]]]), "returns": np.array([[-100.0], [-200.0]])}
    b = pendulum_gap.breakdown(scored)
    assert b["loss_per_episode"] == pytest.approx((3.5 + 1.01) / 2)
    assert b["loss_upright"] == pytest.approx((0.5 + 0.01) / 2) and b["loss_swinging"] == pytest.approx(4.0 / 2)
    assert b["loss_swinging_against"] == pytest.approx(4.0 / 2)  # both swinging steps push the wrong way
    assert b["share_of_loss_in_worst_5pct_episodes"] == pytest.approx(3.5 / 4.51)
    assert b["loss_first_20_steps"] == pytest.approx(b["loss_per_episode"])  # two-step episodes
    # The picked steps: seed 0's second (controller +2, policy -1) and seed 1's first (-2 against 2).
    agree = pendulum_gap.critic_ranking(lambda i, obs, u: u if i == 0 else -u, scored)
    np.testing.assert_array_equal(agree["loss"], [3.0, 1.0])
    np.testing.assert_array_equal(agree["prefers_controller"], [True, True])
    np.testing.assert_array_equal(agree["margin"], [-1.0 - 2.0, -2.0 - 2.0])  # own value minus the controller's
    summary = pendulum_gap.critic_summary(agree, episodes=2)
    assert summary["steps"] == 2 and summary["critic_prefers_controller"] == 1.0
    assert summary["loss_of_those_steps"] == summary["loss_where_critic_prefers_controller"] == 2.0
    assert summary["median_loss"] == 2.0 and summary["median_abs_critic_margin"] == 3.5
    disagree = pendulum_gap.critic_summary(pendulum_gap.critic_ranking(lambda i, obs, u: -u if i == 0 else u, scored), 2)
    assert disagree["critic_prefers_controller"] == 0.0 and disagree["loss_where_critic_prefers_controller"] == 0.0


def test_the_peers_run_the_presets_sac_settings_and_evaluation():
    from dmlac_jax.envs import GymnasiumEnv
    from dmlac_jax.config import eval_env_id
    from dmlac_jax.training.recorder import EVAL_SEED_BASE

    assert set(peer.SAC_SETTINGS) == {"pendulum-v1", "reacher-v5", "halfcheetah-v5"}
    for task, s in peer.SAC_SETTINGS.items():
        c = Config.preset(task, algo="sac")
        assert (s["total_steps"], s["eval_every"], s["eval_episodes"]) == (c.total_steps, c.eval_every,
                                                                           c.eval_episodes)
        assert s["net_arch"] == c.policy_hidden == (c.embed_dim,) + c.sa_hidden and c.activation == "relu"
        assert not c.embedding and c.num_critics == 2 and c.init_temperature == 1.0 and c.target_entropy is None
        assert s["learning_rate"] == c.policy_lr == s.get("qf_learning_rate", s["learning_rate"]) == c.critic_lr
        assert (s["learning_rate"] == c.alpha_lr) == (task not in peer.TEMPERATURE_RATE_DIFFERS)
        assert (s["buffer_size"], s["learning_starts"], s["batch_size"], s["gradient_steps"]) == (
            c.replay_capacity, c.learning_starts, c.batch_size, c.updates_per_step)
        assert (s["tau"], s["gamma"], c.warmup) == (c.tau, c.discount, "uniform")
        assert (c.effective_replay, c.n_step, c.effective_time_limit, c.effective_exploration) == (
            "uniform", 1, "standard", "none")
        assert c.grad_clip is None and s.get("layer_norm", False) == c.layer_norm and eval_env_id(c) == s["env_id"]
    c, s = Config.preset("pendulum-v1", algo="sac"), peer.SAC_SETTINGS["pendulum-v1"]
    assert peer.EVAL_SEED_BASE == EVAL_SEED_BASE
    assert set(peer_rejax.GYMNAX_IDS) <= set(peer.SAC_SETTINGS) and peer_sbx.ALGO != peer_rejax.ALGO
    assert peer.DEFAULT_GROUP == standard_run.make_parser().parse_args(["pendulum-v1"]).group
    assert peer.groups(100, 5, 2) == [[100, 101], [102, 103], [104]]
    assert peer.updates_per_seed(s) == (c.total_steps - c.learning_starts) * c.updates_per_step
    assert peer.same_settings(json.loads(json.dumps(s)), s) and not peer.same_settings({**s, "tau": 0.01}, s)

    # The same start states as this library's evaluation: the first reset seeded, the rest continuing.
    env, returns, total = GymnasiumEnv("Pendulum-v1", seed=123, time_limit="standard"), [], 0.0
    env.reset()
    while len(returns) < 3:
        ts = env.step(np.array([0.5], np.float32))
        total += float(ts.reward)
        if ts.terminated or ts.truncated:
            returns.append(total)
            total = 0.0
            env.reset()
    assert len(set(np.round(returns, 3))) == 3  # distinct start states
    constant = lambda obs: np.array([0.5], np.float32)  # noqa: E731
    np.testing.assert_allclose(peer.evaluate(constant, "Pendulum-v1", 3, 123), np.mean(returns), rtol=1e-6)


def test_training_metrics_return_to_go_and_windows_against_a_direct_sum():
    from types import SimpleNamespace

    tm = _load("training_metrics")
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=(2, 30))
    ends = np.zeros((2, 30), bool)
    ends[0, [9, 19, 29]] = True  # three episodes of 10
    ends[1, [4, 29]] = True      # one of 5, one of 25
    g, left = tm.return_to_go(rewards, ends, 0.9)
    for seed in range(2):
        stops = np.flatnonzero(ends[seed])
        for s in range(30):
            stop = stops[stops >= s][0]
            assert left[seed, s] == stop - s
            np.testing.assert_allclose(g[seed, s], sum(0.9 ** k * rewards[seed, s + k] for k in range(stop - s + 1)))
    # Windows (t - w, t] of 1-based steps: indices t - w .. t - 1; a mask keeps some of them.
    means = tm.window_means(rewards, [10, 30], 5)
    np.testing.assert_allclose(means[:, 0], rewards[:, 5:10].mean(axis=1))
    np.testing.assert_allclose(means[:, 1], rewards[:, 25:30].mean(axis=1))
    masked = tm.window_means(rewards, [10], 5, left >= 3)  # seed 0: steps 5, 6 left >= 3; seed 1: 5..9
    np.testing.assert_allclose(masked[0, 0], rewards[0, 5:7].mean())
    np.testing.assert_allclose(masked[1, 0], rewards[1, 5:10].mean())
    assert np.isnan(tm.window_means(rewards, [10], 2, left >= 20)[0, 0])
    with pytest.raises(ValueError, match="outside the run"):
        tm.window_means(rewards, [31], 5)
    # summarise: every metric's window and the return-to-go where the episode had `tail` steps left.
    result = SimpleNamespace(rewards=rewards, terminated=np.zeros((2, 30), bool), truncated=ends,
                             metrics={"alpha": np.ones((2, 30))}, config=SimpleNamespace(discount=0.9))
    rows = tm.summarise(result, [20], 10, tail=3)
    np.testing.assert_allclose(rows["alpha"], 1.0)
    np.testing.assert_allclose(rows["return_to_go"][:, 0], [g[0, 10:17].mean(), g[1, 10:20].mean()])


def test_the_recorded_command_line_reads_back_as_the_arguments_it_ran_with():
    import shlex

    import _common

    argv = ["halfcheetah-v5", "--set", "model_hidden=(200, 200)", "--out-root", "/tmp/it's here"]
    line = _common.command_line("benchmarks/standard/run.py", argv)
    assert line.startswith("python benchmarks/standard/run.py halfcheetah-v5 --set ")
    assert shlex.split(line) == ["python", "benchmarks/standard/run.py", *argv]
    assert shlex.split(peer.command_line("peer_sbx.py", argv))[1:] == ["benchmarks/standard/peer_sbx.py", *argv]


def test_the_sbx_peer_without_sbx_stops_before_training_and_says_where_it_lives(tmp_path):
    import importlib.util

    if importlib.util.find_spec("sbx") is not None:
        pytest.skip("sbx is installed here")
    with pytest.raises(SystemExit, match="^sbx-rl is not installed in this Python; the sbx venv: benchmarks/README.md$"):
        peer_sbx.main(["halfcheetah-v5", "--seeds", "1", "--out-root", str(tmp_path)])
    assert not any(tmp_path.iterdir())  # nothing written


def test_an_algorithm_with_fewer_seeds_so_far_is_listed_apart_not_compared(tmp_path):
    """SAC and DDPG ran seeds 100-104, mbac only 100 so far: the comparison keeps the five seeds
    and mbac's seed is listed beside theirs; one seed of mbac outside the others' keeps the old
    rule (only the seeds every algorithm ran are compared)."""
    rng = np.random.default_rng(2)
    sac, ddpg = rng.normal(-300, 20, size=(5, 2)), rng.normal(-500, 20, size=(5, 2))
    _fake_group(tmp_path, "sac", list(range(100, 105)), sac.tolist())
    _fake_group(tmp_path, "ddpg", list(range(100, 105)), ddpg.tolist())
    _fake_group(tmp_path, "mbac", [100], [[-150.4, -120.6]], earlier=["begin mbac"])  # an extended run
    compared, under = report.split_under_way(report.load_task(str(tmp_path / "pendulum-v1")))
    assert sorted(compared) == ["ddpg", "sac"] and list(under) == ["mbac"]
    lines = report.under_way_lines(under, compared)
    assert "| mbac | 100 | -150 | -121 |" in lines
    assert f"| sac | 100 | {sac[0, 0]:.0f} | {sac[0, 1]:.0f} |" in lines
    doc = tmp_path / "STANDARD.md"
    doc.write_text("<!-- tables: benchmarks/standard/report.py -->\n")
    assert report.main(["--out-root", str(tmp_path), "--doc", str(doc), "--reps", "50"]) == 0
    text = doc.read_text()
    assert "| sac | 5 |" in text and "| mbac | 1 |" not in text and "Under way" in text
    assert "\nbegin mbac\nrun mbac\n" in text  # the commands that began and extended it, in order
    summary = json.loads((tmp_path / "pendulum-v1" / "summary.json").read_text())
    assert summary["under_way"]["mbac"] == {"seeds": [100], "returns": [[-150.4, -120.6]]}
    assert "mbac" not in summary["iqm"]
    moved = report.load_task(str(tmp_path / "pendulum-v1"))
    moved["mbac"]["groups"][0]["places"] = [3]  # as if seed 100 had run at place 3
    assert "| sac (other episodes) | 100 |" in " ".join(report.under_way_lines({"mbac": moved["mbac"]}, compared))
    with pytest.raises(SystemExit, match="mbac .under way. evaluated at steps"):
        report.under_way_lines({"mbac": {**under["mbac"], "step": [1000]}}, compared)
    _fake_group(tmp_path, "mbac", [99], [[-150.0, -120.0]])  # a seed the others lack: compared on seed 100
    compared, under = report.split_under_way(report.load_task(str(tmp_path / "pendulum-v1")))
    assert not under and report.common_seeds(compared)["sac"]["seeds"] == [100]


@pytest.mark.slow
def test_update_ab_times_both_sides_of_a_change_on_a_common_base(tmp_path):
    import update_ab  # benchmarks/ is on the path

    out = tmp_path / "ab.json"
    base = ["--base", "ensemble_size=2", "--base", "model_hidden=[16]", "--base", "batch_size=16"]
    assert update_ab.main(["pendulum-v1", *base, "--set", "unroll_imagination=true", "--calls", "2",
                           "--json", str(out)]) == 0
    ab = json.loads(out.read_text())
    assert ab["base"] == {"ensemble_size": 2, "model_hidden": [16], "batch_size": 16}  # JSON: lists
    assert ab["changes"] == {"unroll_imagination": True}
    assert len(ab["update_seconds"]["A"]) == len(ab["update_seconds"]["B"]) == 2
    assert 0 <= ab["max_parameter_difference"] < 1e-3  # the same computation, sums in another order


def test_update_ab_names_operation_kinds_and_refuses_states_it_cannot_compare():
    import update_ab  # benchmarks/ is on the path

    assert update_ab.operation_kind("copy.624") == "copy"
    assert update_ab.operation_kind("atan2.3") == "atan2" and update_ab.operation_kind("ynn_fusion") == "ynn_fusion"
    assert update_ab.operation_kind("ThunkExecutor::Execute") is None
    assert update_ab.operation_kind("$api.py:2479 block_until_ready") is None
    a = {"w": np.zeros((2, 3)), "b": np.ones(3)}
    assert update_ab.largest_difference(a, {"w": np.zeros((2, 3)) + 0.5, "b": np.ones(3) - 2.0}) == 2.0
    with pytest.raises(SystemExit, match="differ in shape"):
        update_ab.largest_difference(a, {"w": np.zeros((2, 4)), "b": np.ones(3)})
    with pytest.raises(SystemExit, match="differ in structure"):
        update_ab.largest_difference(a, {"w": np.zeros((2, 3))})


def test_a_group_is_claimed_by_one_live_process_and_free_again_when_it_ends(tmp_path, capsys):
    import subprocess

    run_dir = str(tmp_path / "g")
    claim, busy = standard_run.claim_group(run_dir)
    assert busy is None
    with open(os.path.join(run_dir, standard_run.LOCK_NAME)) as f:
        assert json.load(f)["pid"] == os.getpid()
    standard_run.release_group(claim)
    # Another process holds the lock: refused, naming it; run.py skips that group and goes on.
    holder = ("import fcntl, json, os, sys, time; f = open(sys.argv[1], 'a+'); fcntl.flock(f, fcntl.LOCK_EX); "
              "f.truncate(0); f.write(json.dumps({'pid': os.getpid(), 'host': 'here'})); f.flush(); "
              "print('held', flush=True); time.sleep(60)")
    group = tmp_path / "pendulum-v1" / "sac" / "seeds-0-0"
    os.makedirs(group)
    live = subprocess.Popen([sys.executable, "-c", holder, str(group / standard_run.LOCK_NAME)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert live.stdout.readline().strip() == "held"
        assert standard_run.claim_group(str(group)) == (None, f"is being trained by process {live.pid} on here")
        args = ["pendulum-v1", "--algos", "sac", "--seeds", "1", "--group", "1", "--steps", "40",
                "--out-root", str(tmp_path), "--no-progress"]
        assert standard_run.main(args) == 0
        assert f"is being trained by process {live.pid} on here, skipped" in capsys.readouterr().out
        assert not os.path.exists(group / "evals.json")
    finally:
        live.kill()
        live.wait()
    # Its process gone (killed: no clean-up of its own), the group is free; so is one whose lock
    # file a process left empty.
    claim, busy = standard_run.claim_group(str(group))
    assert busy is None
    standard_run.release_group(claim)
    open(os.path.join(run_dir, standard_run.LOCK_NAME), "w").close()
    claim, busy = standard_run.claim_group(run_dir)
    assert busy is None
    standard_run.release_group(claim)


def test_under_force_a_group_another_process_finished_meanwhile_is_not_redone(tmp_path, capsys):
    import time

    group = tmp_path / "pendulum-v1" / "sac" / "seeds-0-0"
    os.makedirs(group)
    with open(group / "evals.json", "w") as f:
        json.dump({"finished": "by the other process"}, f)
    later = time.time() + 60  # written after this process's start
    os.utime(group / "evals.json", (later, later))
    args = ["pendulum-v1", "--algos", "sac", "--seeds", "1", "--group", "1", "--steps", "40",
            "--out-root", str(tmp_path), "--no-progress", "--force"]
    assert standard_run.main(args) == 0
    assert "finished by another process since this one started, skipped" in capsys.readouterr().out
    with open(group / "evals.json") as f:
        assert json.load(f) == {"finished": "by the other process"}


def test_halfcheetah_gait_keeps_the_rows_of_groups_it_cannot_replay(tmp_path, capsys):
    gait = _load("halfcheetah_gait")
    task = tmp_path / "halfcheetah-v5"
    os.makedirs(task / "mbac" / "seeds-100-100")  # finished elsewhere: evals.json, no checkpoint
    with open(task / "mbac" / "seeds-100-100" / "evals.json", "w") as f:
        json.dump({}, f)
    os.makedirs(task / "mbac" / "seeds-101-101")  # never trained here, no earlier rows either
    out = tmp_path / "gait.json"
    earlier = {"mbac/seeds-100-100": [{"seed": 100, "pitch": 0.9}], "sac/seeds-100-100": [{"seed": 100}]}
    with open(out, "w") as f:
        json.dump({"command": "earlier", "tilt": 0.5, "episodes": 10, "groups": earlier}, f)
    assert gait.main(["--task-dir", str(task), "--algos", "mbac", "--episodes", "10", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"seeds-100-100: not finished here (no evals.json or checkpoint), skipped, its rows kept from {out}" in printed
    assert "seeds-101-101: not finished here (no evals.json or checkpoint), skipped\n" in printed
    with open(out) as f:
        written = json.load(f)
    assert written["groups"] == earlier and written["episodes"] == 10
    # Rows measured with other settings are not mixed in: the file is left as it is.
    with pytest.raises(SystemExit, match="holds rows measured with --episodes 10, not 3"):
        gait.main(["--task-dir", str(task), "--algos", "mbac", "--episodes", "3", "--json", str(out)])
    with pytest.raises(SystemExit, match="holds rows measured with --tilt 0.5, not 0.3"):
        gait.main(["--task-dir", str(task), "--algos", "mbac", "--episodes", "10", "--tilt", "0.3", "--json", str(out)])
    with open(out) as f:
        assert json.load(f) == written


def test_halfcheetah_gait_reads_the_torsos_pitch_and_speed_the_env_reports():
    gait = _load("halfcheetah_gait")
    by_hand = gait.gait_summary(np.array([[1.0, 2.0], [3.0, 6.0]]), np.array([[0.1, -0.7], [0.6, 0.0]]),
                                np.array([[1.0, 1.0], [2.0, 4.0]]), tilt=0.5)
    assert by_hand == pytest.approx({"return": 6.0, "pitch": 0.0, "tilted": 0.5, "speed": 2.0})
    with pytest.raises(ValueError, match="one \\[episodes, steps\\] shape"):
        gait.gait_summary(np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 3)), 0.5)
    # A policy that records what it sees: the observation after step t holds the pitch (obs[1], the
    # torso's angle) the tool read from the simulator at step t. With zero torques HalfCheetah's
    # reward is the forward speed alone.
    seen = []

    def still(obs):
        seen.append(np.asarray(obs, np.float64))
        return np.zeros(6, np.float32)

    summary = gait.play(still, seed=7, episodes=1, tilt=0.5)
    observed_pitch = np.array([o[1] for o in seen[1:]])  # after steps 0 .. 998
    assert len(seen) == 1000
    from dmlac_jax.envs import GymnasiumEnv  # replayed, for the last step's observation and the rewards
    env = GymnasiumEnv("HalfCheetah-v5", seed=7, time_limit="standard")
    env.reset()
    pitch, rewards, speed = [], [], []
    for _ in range(1000):
        obs, reward, _, _, info = env.env.step(np.zeros(6, np.float32))
        pitch.append(obs[1]), rewards.append(reward), speed.append(info["x_velocity"])
    env.close()
    np.testing.assert_allclose(pitch[:-1], observed_pitch, atol=1e-6)
    assert summary["pitch"] == pytest.approx(np.mean(pitch), abs=1e-6)
    assert summary["return"] == pytest.approx(np.sum(speed), rel=1e-9) == pytest.approx(np.sum(rewards))
    assert summary["speed"] == pytest.approx(np.mean(speed))
