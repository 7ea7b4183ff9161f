"""Fast checks of the benchmark scripts' pieces: the analytic FLOP count against a hand
computation and against XLA's own counts, the HLO parser, and the throughput helpers.
``benchmarks/`` is not a package, so it is put on ``sys.path``."""

import os
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))

import _common  # noqa: E402
import flops  # noqa: E402
import throughput  # noqa: E402
from dmlac_jax import Config  # noqa: E402
from dmlac_jax.agents import make_agent  # noqa: E402
from dmlac_jax.replay import example_transition  # noqa: E402

S, A = 3, 1  # Pendulum


def _config(algo="dmlac", **kw):
    return Config.preset("pendulum", algo=algo, **kw)


# ----------------------------------------------------------------- analytic count by hand


def test_analytic_flops_match_a_hand_count_of_a_width_4_network():
    # One hidden layer of width 4 everywhere; B = 2 (so FLOPs = 2 * B * MACs = 4 * MACs), n = 2.
    c = _config(policy_hidden=(4,), value_hidden=(4,), embed_dim=4, sa_hidden=(4,), batch_size=2,
                n_step=2, replay_capacity=16)
    t = flops.update_flops(c, S, A)
    # MACs per example:  policy 3*4 + 4*1 = 16;  value 3*4 + 4*1 = 16;
    # transition: s-embed 3*4 + a-embed 1*4 + (4+4)*4 + 4*3 = 12 + 4 + 32 + 12 = 60;
    # reward: 12 + 4 + 32 + 4*1 = 52.
    assert t["model.transition.fwd"] == 4 * 60
    # weight grads of all layers (60) + input grads of the layers after the concatenation (32 + 12).
    assert t["model.transition.bwd"] == 4 * (60 + 32 + 12)
    assert t["model.reward.bwd"] == 4 * (52 + 32 + 4)
    assert t["policy.fwd"] == 4 * (16 + 52 + 60 + 16)
    # Frozen nets, input grads only: V all layers (16); M_T and M_r all but the state embedding.
    assert t["policy.bwd_frozen"] == 4 * (16 + (4 + 32 + 12) + (4 + 32 + 4))
    # Policy trained: weight grads (16) + input grad of its second layer (4).
    assert t["policy.bwd_policy"] == 4 * (16 + 4)
    assert t["value.fwd"] == 4 * 16 and t["value.bwd"] == 4 * (16 + 4)
    # n = 2 imagined steps of mu' + M_r + M_T on B rows; V' on n * B = 4 rows.
    assert t["target.imagine"] == 2 * 4 * (16 + 52 + 60)
    assert t["target.bootstrap"] == 2 * (2 * 2) * 16
    # Parameters: policy 12+4 + 4+1 = 21, value 21, transition 16 + 8 + 36 + 15 = 75, reward 65.
    assert t["adam"] == flops.ADAM_FLOPS_PER_PARAM * (21 + 21 + 75 + 65)
    assert t["soft_update"] == flops.SOFT_UPDATE_FLOPS_PER_PARAM * (21 + 21)

    d = flops.update_flops(c.replace(algo="ddpg"), S, A)
    q = 52  # Q has the reward model's shape
    assert d["critic.target"] == 4 * (16 + q)
    assert d["critic.bwd"] == 4 * (q + 32 + 4)
    assert d["actor.bwd_frozen"] == 4 * (4 + 32 + 4)
    assert d["actor.bwd_policy"] == 4 * (16 + 4)


def test_analytic_flops_without_embedding_and_deeper_nets():
    c = _config(policy_hidden=(4, 2), value_hidden=(4,), embed_dim=4, sa_hidden=(), embedding=False,
                batch_size=1, replay_capacity=16)
    t = flops.update_flops(c, S, A)
    # transition: (3+1)*4 + 4*3 = 28 MACs; trained: weight grads 28 + input grad of its last layer 12.
    assert t["model.transition.fwd"] == 2 * 28
    assert t["model.transition.bwd"] == 2 * (28 + 12)
    # Frozen w.r.t. the action: without embedding the first layer reads s || a, so all layers.
    assert t["policy.bwd_frozen"] == 2 * (16 + 28 + (16 + 4))
    # policy 3*4 + 4*2 + 2*1 = 22 MACs; input grads of layers 2 and 3: 8 + 2.
    assert t["policy.bwd_policy"] == 2 * (22 + 10)


# ------------------------------------------------------------------------ the HLO parser


def test_hlo_stats_weights_loop_bodies_by_trip_count():
    m, k, n, trips = 8, 16, 4, 7

    def f(x, w1, w2):
        return jax.lax.scan(lambda c, _: (jnp.tanh(c @ w2), None), x @ w1, None, length=trips)[0]

    compiled = jax.jit(f).lower(jnp.ones((m, k)), jnp.ones((k, n)), jnp.ones((n, n))).compile()
    hs = flops.hlo_stats(compiled.as_text())
    assert hs["dot_flops"] == 2 * m * k * n + trips * 2 * m * n * n
    assert hs["dot_flops_once"] == 2 * m * k * n + 2 * m * n * n
    assert hs["unknown_trip_counts"] == 0
    # cost_analysis sees the loop body once, too.
    assert flops.xla_cost_flops(compiled) < hs["dot_flops"]


# ---------------------------------------------------------------- against XLA's own counts

SMALL = dict(batch_size=32, policy_hidden=(32, 32), value_hidden=(32, 32), embed_dim=32, sa_hidden=(32,),
             replay_capacity=256)


def _compiled_update(config):
    agent = make_agent(config, S, [-2.0], [2.0])
    state = agent.init(jax.random.PRNGKey(0))
    replay = agent.replay_buffer.init(example_transition(S, A))
    return jax.jit(agent.update).lower(state, replay, jax.random.PRNGKey(1)).compile()


@pytest.mark.parametrize("algo", ["dmlac", "ddpg"])
def test_analytic_count_agrees_with_xla(algo):
    """Uniform replay, U = 1, n_step = 1: no loop whose body XLA's cost_analysis would count once
    instead of trip-count times, and no sum-tree matmuls. cost_analysis also counts elementwise
    work (activations, biases, losses, Adam), so it lies a little above the analytic count (~10 %
    at width 32; ~3-8 % at the thesis widths); the trip-weighted HLO dot count matches the analytic
    matmul count to ~1 % (XLA turns products with a size-1 contraction into multiplies)."""
    c = _config(algo, replay="uniform", updates_per_step=1, n_step=1, **SMALL)
    compiled = _compiled_update(c)
    analytic = sum(flops.update_flops(c, S, A).values())
    xla = flops.xla_cost_flops(compiled)
    assert 0.85 <= xla / analytic <= 1.15, (xla, analytic)
    assert xla >= flops.matmul_flops(c, S, A)
    hs = flops.hlo_stats(compiled.as_text())
    assert hs["network_dot_flops"] == pytest.approx(flops.matmul_flops(c, S, A), rel=0.03)


def test_xla_cost_analysis_counts_loop_bodies_once():
    """The documented systematic difference: with U = 2 fused updates and an n = 3 imagination scan,
    cost_analysis is ~ONE update with ONE imagined step (dividing it by U would be wrong), while the
    trip-weighted HLO count sees all U updates and all n steps."""
    n, u = 3, 2
    c = _config("dmlac", n_step=n, updates_per_step=u, replay="uniform", **SMALL)
    compiled = _compiled_update(c)
    terms = flops.update_flops(c, S, A)
    hs = flops.hlo_stats(compiled.as_text())
    assert hs["network_dot_flops"] / u == pytest.approx(flops.matmul_flops(c, S, A), rel=0.03)
    once = sum(terms.values()) - terms["target.imagine"] * (n - 1) / n
    assert 0.85 <= flops.xla_cost_flops(compiled) / once <= 1.15, (flops.xla_cost_flops(compiled), once)


def test_prioritized_replay_matmuls_are_not_counted_as_network_work():
    """The sum tree's prefix sums are small matmuls too (replay.py); they land in ``other/*``."""
    c = _config("dmlac", n_step=1, updates_per_step=2, replay="prioritized", **SMALL)
    hs = flops.hlo_stats(_compiled_update(c).as_text())
    assert hs["network_dot_flops"] / 2 == pytest.approx(flops.matmul_flops(c, S, A), rel=0.03)
    assert hs["dot_flops"] >= hs["network_dot_flops"]


# ------------------------------------------------------------------- throughput helpers


def test_throughput_helpers():
    assert _common.algo_fields("dmlac5") == {"algo": "dmlac", "n_step": 5, "lam": 0.5}
    assert _common.algo_fields("ddpg") == {"algo": "ddpg"}
    with pytest.raises(ValueError):
        _common.algo_fields("sac")
    c = _common.thesis_config("dmlac1", "reacher", num_seeds=2)
    assert (c.batch_size, c.updates_per_step, c.replay_capacity, c.replay) == (256, 10, 100_000, "prioritized")
    assert c.reacher_target is not None and c.num_seeds == 2
    assert [throughput.default_steps(n) for n in (1, 5, 32)] == [50, 10, 3]
    assert throughput.is_gym("Pendulum-v1") and not throughput.is_gym("pendulum")
    text = throughput.table([{"algo": "ddpg", "env": "pendulum", "num_seeds": 1, "steps": 3, "error": "x"}])
    assert "ERROR" in text


def test_profile_update_groups_kernels_by_family_and_runs(capsys):
    import profile_update

    assert profile_update.family("ynn_fusion.45") == "ynn_fusion"
    assert profile_update.family("multiply_add_fusion") == "multiply_add_fusion"
    assert profile_update.family("copy.700") == "copy"
    assert profile_update.main(["--algo", "ddpg", "--seeds", "1", "--batch-size", "8", "--calls", "1",
                                "--top", "5", "--kernels", "3"]) == 0
    out = capsys.readouterr().out
    assert "ddpg, 1 seed(s) on 1 device(s), B=8" in out and "kernel family" in out
    families, kernels = re.split(r"\nkernel +us/update", out, maxsplit=1)
    shares = [float(line.split()[-1].rstrip("%")) for line in families.splitlines()[3:] if line.strip()]
    assert len(shares) == 5 and all(0 < x <= 100 for x in shares) and shares == sorted(shares, reverse=True)
    rows = [line.split() for line in kernels.splitlines()[2:] if line.strip()]
    assert len(rows) == 3 and all(r[1].replace(".", "").isdigit() for r in rows)
    hlo = profile_update.hlo_instructions(
        "  %dot.3 = f32[5,256,128]{2,1,0} dot(%a, %b), lhs_contracting_dims={1}\n"
        "  ROOT %ynn_fusion.7 = f32[8,4]{1,0} fusion(%x, %y), kind=kCustom")
    assert hlo == {"dot.3": ("f32[5,256,128]{2,1,0}", "dot(%a, %b)"),
                   "ynn_fusion.7": ("f32[8,4]{1,0}", "fusion(%x, %y)")}


def test_shared_work_counts_products_and_finds_the_shared_state_branches(capsys):
    import shared_work

    assert shared_work.dot_count(lambda x: x @ x, jnp.ones((4, 4))) == 1
    assert shared_work.dot_count(lambda x: (x @ x, x @ x.T), jnp.ones((4, 4))) == 2
    assert shared_work.main(["--batch-size", "8"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    # n = 1: the models' state branches on the start states run once for the policy loss and the
    # value targets; n = 5: the first imagined step is inside the scan, so nothing is merged.
    assert lines[0].endswith("(2 computed once for both)") and lines[1].endswith("(0 computed once for both)")


def test_roofline_sums_every_product_of_the_update_and_times_vmapped_seeds(tmp_path, capsys):
    """A tiny roofline run over 2 vmapped seeds: the same-shapes set holds exactly the analytic
    products (FLOPs and count), the fraction is achieved / same-shapes rate, and the update and
    the roofline got one sample per timed call (interleaved)."""
    import json

    import roofline

    out = tmp_path / "roofline.json"
    tiny = ["--set", "batch_size=16", "--set", "policy_hidden=[16,16]", "--set", "value_hidden=[16,16]",
            "--set", "embed_dim=16", "--set", "sa_hidden=[16]", "--set", "replay_capacity=500"]
    assert roofline.main(["--variants", "dmlac1", "--calls", "2", "--seeds", "2", "--skip-replay",
                          "--json", str(out), *tiny]) == 0
    assert "2 seed(s)" in capsys.readouterr().out
    r = json.loads(out.read_text())["results"][0]
    config = Config.from_dict(r["config"])
    records = flops.matmuls(config, S, A)
    rates = r["matmul_rates"]
    assert rates["flops"] == r["analytic_matmul"] == flops.matmul_flops(config, S, A)
    assert rates["matmuls"] == sum(m.count for m in records)
    assert sum(s["count_per_update"] for s in rates["per_shape"]) == rates["matmuls"]
    assert rates["median_s"] == pytest.approx(sum(s["count_per_update"] * s["seconds_per_matmul"]
                                                  for s in rates["per_shape"]))
    assert r["seeds"] == 2 and rates["samples"] == 2 and len(r["timing"]["times_s"]) == 2
    # XLA's dot FLOPs of the 2-seed program are reported per seed, like everything else.
    assert r["xla"]["hlo_network_dot_flops_per_update"] == pytest.approx(r["analytic_matmul"], rel=0.05)
    per_update = r["timing"]["median_s"] / config.updates_per_step / 2
    assert r["timing"]["per_update_s"] == pytest.approx(per_update)
    achieved, roof = r["analytic_total"] / per_update, r["analytic_matmul"] / rates["median_s"]
    assert r["roofline"]["roofline_fraction"] == pytest.approx(achieved / roof)


def test_update_variants_swaps_the_fanout_only_and_times_every_variant(capsys):
    import update_variants

    agent = make_agent(_config("ddpg"), S, [-2.0], [2.0])
    four = update_variants.with_fanout(agent, 4)
    assert four.replay_buffer == agent.replay_buffer.__class__(**{**agent.replay_buffer.__dict__, "fanout": 4})
    assert (four.config, four.obs_dim, four.action_low) == (agent.config, agent.obs_dim, agent.action_low)
    assert update_variants.main(["--algos", "ddpg", "--fanouts", "4,8", "--seeds", "1", "--batch-size", "8",
                                 "--rounds", "1", "--warmup", "0"]) == 0
    out = capsys.readouterr().out
    assert "fanout 4 (depth 9)" in out and "fanout 8 (depth 6)" in out
    with pytest.raises(SystemExit):
        update_variants.main(["--fanouts", "4", "--vector-widths", "0"])


def test_update_variants_flat_adam_is_the_same_step_over_one_vector(capsys):
    """``with_flat_adam`` swaps only the optimisers (one flattened Adam per network): one gradient
    step from the same state gives the same parameters to float rounding; the sweep runs."""
    import update_variants

    config = _config("ddpg")
    agent = make_agent(config, S, [-2.0], [2.0])
    flat = update_variants.with_flat_adam(agent)
    assert (flat.config, flat.obs_dim) == (agent.config, agent.obs_dim)
    replay = _common.filled_replay(agent, 64)
    key = jax.random.PRNGKey(3)
    a, _, _ = jax.jit(agent.update_once)(agent.init(jax.random.PRNGKey(0)), replay, key)
    b, _, _ = jax.jit(flat.update_once)(flat.init(jax.random.PRNGKey(0)), replay, key)
    for x, y in zip(jax.tree.leaves(a.policy.params) + jax.tree.leaves(a.q.params),
                    jax.tree.leaves(b.policy.params) + jax.tree.leaves(b.q.params)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    assert jax.tree.leaves(b.policy.opt_state)[1].ndim == 1  # Adam's moments over one vector
    assert update_variants.main(["--algos", "ddpg", "--optimizers", "per-leaf,flat", "--seeds", "1",
                                 "--batch-size", "8", "--rounds", "1", "--warmup", "0"]) == 0
    out = capsys.readouterr().out
    assert "Adam per-leaf" in out and "Adam flat" in out


def test_update_variants_kernel_grads_swap_the_product_only(capsys):
    """``kernel_gradients("jax")`` puts nn.Dense's own product back while tracing (no custom VJP
    in the jaxpr) and restores the library's afterwards; both give the same update step to float
    rounding; the sweep runs."""
    import update_variants

    agent = make_agent(_config("ddpg"), S, [-2.0], [2.0])
    replay = _common.filled_replay(agent, 64)
    state, key = agent.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(3)

    def step_and_primitives():
        jaxpr = jax.make_jaxpr(lambda s, r, k: agent.update_once(s, r, k))(state, replay, key)
        return agent.update_once(state, replay, key)[0], str(jaxpr)

    ours, ours_text = step_and_primitives()
    with update_variants.kernel_gradients("jax"):
        plain, plain_text = step_and_primitives()
    assert "name=dense_product" in ours_text and "name=dense_product" not in plain_text
    assert step_and_primitives()[1] == ours_text  # restored
    for x, y in zip(jax.tree.leaves((ours.policy.params, ours.q.params)),
                    jax.tree.leaves((plain.policy.params, plain.q.params))):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    assert update_variants.main(["--algos", "ddpg", "--kernel-grads", "jax,xtg", "--seeds", "1",
                                 "--batch-size", "8", "--rounds", "1", "--warmup", "0"]) == 0
    out = capsys.readouterr().out
    assert "kernel grad by JAX's rule (g^T x)" in out and "kernel grad x^T g" in out


def test_cpu_devices_times_each_count_in_its_own_process(tmp_path, capsys):
    """Two worker processes (1 and 2 CPU devices, 2 seeds, a tiny DDPG): each has exactly its
    device count, the seeds' state is sharded over all of them, and the table has both."""
    import json

    import cpu_devices

    out = tmp_path / "cpu_devices.json"
    tiny = ["--set", "batch_size=8", "--set", "policy_hidden=[8]", "--set", "value_hidden=[8]",
            "--set", "embed_dim=8", "--set", "sa_hidden=[8]", "--set", "replay_capacity=200"]
    assert cpu_devices.main(["--devices", "1,2", "--seeds", "2", "--algos", "ddpg", "--rounds", "1",
                             "--warmup", "0", "--process-rounds", "1", "--json", str(out), *tiny]) == 0
    payload = json.loads(out.read_text())
    for d in (1, 2):
        (run,) = payload["runs"][str(d)]
        assert run["ddpg"]["process_devices"] == run["ddpg"]["state_devices"] == d
        assert run["ddpg"]["ms_per_update_per_seed"] > 0
    first, second = payload["results"]
    assert (first["devices"], second["devices"], first["ratio_to_first"]) == (1, 2, 1.0)
    assert second["ratio_to_first"] == pytest.approx(second["ms_per_update_per_seed"] / first["ms_per_update_per_seed"])
    assert "ms/update/seed" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # 3 devices cannot shard 2 seeds evenly
        cpu_devices.main(["--devices", "3", "--seeds", "2"])
