"""One fast smoke test per benchmark script behind docs/PERFORMANCE.md: ``flops.py`` (the
analytic count against a hand count and the HLO parser against a known loop), ``roofline.py``
(a tiny interleaved run whose fraction is recomputed from its own parts) and ``throughput.py``
(one tiny configuration through the worker). ``benchmarks/`` is not a package, so it is put on
``sys.path``."""

import json
import os
import sys

import jax
import jax.numpy as jnp
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))

import flops  # noqa: E402
from dmlac_jax import Config  # noqa: E402

S, A = 3, 1  # Pendulum
TINY = {"batch_size": 8, "policy_hidden": (8,), "value_hidden": (8,), "embed_dim": 8, "sa_hidden": (8,),
        "replay_capacity": 64, "updates_per_step": 2}


@pytest.fixture(autouse=True)
def _keep_compilation_cache():
    """``roofline.main`` and ``throughput.worker`` turn JAX's persistent compilation cache off (so
    their compile times are real); the rest of the test session keeps its setting."""
    before = jax.config.jax_enable_compilation_cache
    yield
    jax.config.update("jax_enable_compilation_cache", before)


def test_median_ratio_is_the_median_of_the_per_repeat_ratios_not_a_ratio_of_medians():
    import _common

    rows = [{"a": {"v": 2.0}, "b": {"v": 1.0}}, {"a": {"v": 3.0}, "b": {"v": 3.0}},
            {"a": {"v": 12.0}, "b": {"v": 4.0}}]  # ratios 2, 1, 3; medians 3 / 3 = 1
    assert _common.median_ratio(rows, "a", "b", key="v") == 2.0
    assert _common.median_ratio(rows, "b", "a", key="v") == 0.5


def test_flops_hand_count_and_hlo_trip_counts():
    # One hidden layer of width 4 everywhere; B = 2 (so FLOPs = 2 * B * MACs = 4 * MACs), n = 2.
    c = Config.preset("pendulum", policy_hidden=(4,), value_hidden=(4,), embed_dim=4, sa_hidden=(4,),
                      batch_size=2, n_step=2, replay_capacity=16)
    t = flops.update_flops(c, S, A)
    # MACs per example: policy 3*4 + 4*1 = 16; value 16; transition 3*4 + 1*4 + (4+4)*4 + 4*3 = 60;
    # reward 12 + 4 + 32 + 4*1 = 52.
    assert t["model.transition.fwd"] == 4 * 60
    # Weight grads of all layers (60) + input grads of the layers after the concatenation (32 + 12).
    assert t["model.transition.bwd"] == 4 * (60 + 32 + 12)
    assert t["policy.fwd"] == 4 * (16 + 52 + 60 + 16)
    # Frozen nets, input grads only: V all layers (16); M_T and M_r all but the state embedding.
    assert t["policy.bwd_frozen"] == 4 * (16 + (4 + 32 + 12) + (4 + 32 + 4))
    assert t["target.imagine"] == 2 * 4 * (16 + 52 + 60)  # n = 2 steps of mu' + M_r + M_T on B rows
    assert t["target.bootstrap"] == 2 * (2 * 2) * 16  # V' on n * B = 4 rows
    # Parameters: policy 21, value 21, transition 75, reward 65.
    assert t["adam"] == flops.ADAM_FLOPS_PER_PARAM * (21 + 21 + 75 + 65)
    d = flops.update_flops(c.replace(algo="ddpg"), S, A)
    assert d["critic.bwd"] == 4 * (52 + 32 + 4) and d["actor.bwd_policy"] == 4 * (16 + 4)

    # The HLO parser weights a loop body by its trip count; cost_analysis sees it once.
    m, k, n, trips = 8, 16, 4, 7

    def f(x, w1, w2):
        return jax.lax.scan(lambda h, _: (jnp.tanh(h @ w2), None), x @ w1, None, length=trips)[0]

    compiled = jax.jit(f).lower(jnp.ones((m, k)), jnp.ones((k, n)), jnp.ones((n, n))).compile()
    hs = flops.hlo_stats(compiled.as_text())
    assert hs["dot_flops"] == 2 * m * k * n + trips * 2 * m * n * n
    assert hs["dot_flops_once"] == 2 * m * k * n + 2 * m * n * n
    assert hs["unknown_trip_counts"] == 0
    assert flops.xla_cost_flops(compiled) < hs["dot_flops"]


@pytest.mark.slow
def test_hlo_matmuls_recover_the_analytic_products_and_time_mbac(tmp_path, capsys):
    """The products read off a compiled DDPG update's HLO (what the mbac roofline uses) carry the
    analytic count's FLOPs; a tiny mbac run's fraction is its products' same-shapes time over the
    update's time."""
    import roofline

    config = Config.preset("pendulum", algo="ddpg", replay="uniform", **TINY)  # no sum-tree products
    _, compiled, *_ = roofline.build_update(config, S, A)
    records = flops.hlo_matmuls(compiled.as_text(), per=config.updates_per_step)
    assert sum(r.flops for r in records) == pytest.approx(flops.matmul_flops(config, S, A), rel=0.05)
    out = tmp_path / "roofline.json"
    tiny = dict(TINY, model_hidden=(8,), ensemble_size=2, horizon=2)
    sets = [a for k, v in tiny.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    assert roofline.main(["--variants", "mbac", "--calls", "2", "--skip-replay", "--json", str(out), *sets]) == 0
    assert "roofline fraction" in capsys.readouterr().out
    r = json.loads(out.read_text())["results"][0]
    assert r["roofline"]["roofline_fraction"] == pytest.approx(
        r["matmul_rates"]["median_s"] / r["timing"]["per_update_s"])
    assert r["matmul_rates"]["flops"] == pytest.approx(r["hlo_dot_flops_per_update"])


@pytest.mark.slow
def test_roofline_tiny_run_sums_the_update_products_and_recomputes_its_fraction(tmp_path, capsys):
    """2 vmapped DDPG seeds at width 8: the same-shapes set holds exactly the analytic products,
    XLA's network dot FLOPs match the analytic count, every timed update call got one roofline
    sample (interleaved), and the fraction is achieved / same-shapes rate."""
    import roofline

    out = tmp_path / "roofline.json"
    sets = [a for k, v in TINY.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    assert roofline.main(["--variants", "ddpg", "--calls", "2", "--seeds", "2", "--skip-replay",
                          "--json", str(out), *sets]) == 0
    assert "2 seed(s)" in capsys.readouterr().out
    r = json.loads(out.read_text())["results"][0]
    config = Config.from_dict(r["config"])
    rates = r["matmul_rates"]
    assert rates["flops"] == r["analytic_matmul"] == flops.matmul_flops(config, S, A)
    assert rates["matmuls"] == sum(m.count for m in flops.matmuls(config, S, A))
    assert rates["median_s"] == pytest.approx(sum(s["count_per_update"] * s["seconds_per_matmul"]
                                                  for s in rates["per_shape"]))
    assert r["seeds"] == 2 and rates["samples"] == 2 and len(r["timing"]["times_s"]) == 2
    assert r["xla"]["hlo_network_dot_flops_per_update"] == pytest.approx(r["analytic_matmul"], rel=0.05)
    per_update = r["timing"]["median_s"] / config.updates_per_step / 2
    assert r["timing"]["per_update_s"] == pytest.approx(per_update)
    achieved, roof = r["analytic_total"] / per_update, r["analytic_matmul"] / rates["median_s"]
    assert r["roofline"]["roofline_fraction"] == pytest.approx(achieved / roof)
    assert r["timing"]["metrics_finite"]


@pytest.mark.slow
def test_throughput_worker_times_a_tiny_configuration():
    """One tiny DDPG configuration through the worker, in this process: every timed step ran its
    U updates, the rates are consistent with each other, and the table prints the row."""
    import throughput

    steps, repeats = 3, 2
    spec = {"algo": "ddpg", "env": "pendulum", "num_seeds": 1, "steps": steps, "repeats": repeats,
            "replay": "uniform", "devices": "auto", "overrides": TINY}
    r = throughput.worker(spec)
    assert r["mode"] == "jax-scan" and r["devices"] == 1
    assert r["every_step_updated"] and r["metrics_finite"] and len(r["chunk_s"]) == repeats
    assert r["env_steps_per_s"] == pytest.approx(steps / r["median_chunk_s"])
    assert r["updates_per_s"] == pytest.approx(r["seed_steps_per_s"] * TINY["updates_per_step"])
    assert r["ms_per_update_per_seed"] == pytest.approx(1000 / r["updates_per_s"])
    text = throughput.table([r, {**spec, "error": "x"}])
    assert "ddpg" in text.splitlines()[2] and "ERROR" in text.splitlines()[3]
    assert [throughput.default_steps(n) for n in (1, 5, 32)] == [50, 10, 3]


@pytest.mark.slow
def test_sweep_benchmark_measures_both_variants(tmp_path):
    import subprocess

    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "sweep.py")
    out = tmp_path / "sweep.json"
    subprocess.run([sys.executable, script, "--steps", "300", "--seeds", "1", "--values", "1e-4,1e-3",
                    "--repeats", "1", "--json", str(out)], check=True, capture_output=True, text=True, timeout=900)
    record = json.loads(out.read_text())
    (run,) = record["runs"]
    for variant in ("sweep", "separate"):
        assert run[variant]["compile_seconds"] > 0 and run[variant]["run_seconds"] > 0
        assert len(run[variant]["final_cumulative_reward_mean_per_point"]) == 2
    # The sweep's points train as their configs alone (to float rounding), so the finals agree.
    assert run["sweep"]["final_cumulative_reward_mean_per_point"] == pytest.approx(
        run["separate"]["final_cumulative_reward_mean_per_point"], rel=1e-3)
    m = record["medians"]["compile_seconds"]
    assert m["ratio"] == pytest.approx(m["separate"] / m["sweep"])


@pytest.mark.slow
def test_host_loop_benchmark_times_our_loop_and_the_env(tmp_path):
    import subprocess

    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "host_loop.py")
    out = tmp_path / "host_loop.json"
    done = subprocess.run([sys.executable, script, "--no-sbx", "--updates", "2", "--steps", "60", "--repeats", "1",
                           "--json", str(out)], check=True, capture_output=True, text=True, timeout=900)
    record = json.loads(out.read_text())
    (row,) = record["runs"]["2"]
    assert set(row) == {"ours"} and row["ours"]["steps"] == 60
    assert row["ours"]["steps_per_second"] == pytest.approx(row["ours"]["steps"] / row["ours"]["run_seconds"])
    assert 1 < record["env_only"]["microseconds_per_step"] < 10_000
    assert "U=2: ours" in done.stdout


@pytest.mark.slow
def test_host_devices_benchmark_runs_each_device_count_in_its_own_process(tmp_path):
    import subprocess

    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "host_devices.py")
    out = tmp_path / "host_devices.json"
    done = subprocess.run([sys.executable, script, "--algos", "ddpg", "--seeds", "2", "--devices", "1,2",
                           "--steps", "20", "--repeats", "2", "--json", str(out)],
                          check=True, capture_output=True, text=True, timeout=900)
    rows = json.loads(out.read_text())["runs"]["reacher-v5/ddpg"]
    assert len(rows) == 2 and all(set(r) == {"1", "2"} for r in rows)
    for r in rows:
        for n, m in r.items():
            assert m["devices"] == int(n) and m["steps"] == 20
            assert m["updates_per_second_per_seed"] <= m["steps_per_second"] * 1.0001  # U = 1, no update before step 1
    # The printed speed-up is the median of the per-repeat ratios of the stored rows.
    import _common

    assert f"({_common.median_ratio(rows, '2', '1'):.2f}x)" in done.stdout
    assert "reacher-v5 ddpg: 1 device(s)" in done.stdout
    bad = subprocess.run([sys.executable, script, "--seeds", "5", "--devices", "1,2"], capture_output=True, text=True)
    assert bad.returncode != 0 and "--devices [2] must be counts >= 1 that divide --seeds 5" in bad.stderr
