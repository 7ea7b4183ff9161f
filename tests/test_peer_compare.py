"""A smoke test of benchmarks/peer_compare.py for the parts that run without rejax (which lives in
a separate venv, ``.venv-peer``): the sizes both libraries get, rejax's FLOP count against a hand
count and against ours, the configurations it plans, and the table with its ratios and notes."""

import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))

import flops  # noqa: E402
import peer_compare as P  # noqa: E402
from dmlac_jax import Config  # noqa: E402


def _row(agent, n, ms):
    lib = P.library(agent)
    return {"agent": agent, "library": lib, "num_seeds": n, "steps": 20, "compile_s": 4.0,
            "env_steps_per_s": 1000 / ms / 10 / n, "seed_steps_per_s": 1000 / ms / 10,
            "updates_per_s": 1000 / ms, "ms_per_update_per_seed": ms, "flops_per_update": 172e6,
            "achieved_gflops": 172e6 * 1000 / ms / 1e9, "replay_draw_ms": 0.05, "peak_rss_mib": 600.0,
            "python": f"/venv-{lib}/bin/python", "versions": {"jax": "0.10.2", "jaxlib": "0.10.2"}}


def test_peer_compare_sizes_flops_plan_and_table_without_rejax():
    # Both libraries get the thesis Pendulum sizes, and our rows are the DDPG preset at them.
    pre, t = Config.preset("pendulum"), P.THESIS
    assert (t["batch_size"], t["updates_per_step"], t["replay_capacity"], t["discount"], t["tau"]) == (
        pre.batch_size, pre.updates_per_step, pre.replay_capacity, pre.discount, pre.tau)
    sizes = P.sizes_of(P.parse_args([]))
    ours = P._ours_config(P.make_specs(["ddpg"], [5], None, 3, sizes)[0])
    ddpg = Config.preset("pendulum", algo="ddpg")
    for f in ("policy_hidden", "value_hidden", "embed_dim", "sa_hidden", "batch_size", "updates_per_step",
              "replay_capacity", "embedding"):
        assert getattr(ours, f) == getattr(ddpg, f), f
    assert (ours.replay, ours.learning_starts, ours.num_seeds, ours.total_steps) == ("uniform", 1, 5, 20)

    # rejax's FLOPs by hand: policy 3 -> 4 -> 2 -> 1 (22 MACs/row), one critic concat(3 + 1) -> 4 -> 2 -> 1
    # (26 MACs/row); B = 2, so FLOPs = 4 * MACs. The soft update runs once per env step, not per update.
    r = P.rejax_update_flops(3, 1, (4, 2), 2, num_critics=1, updates_per_step=10)
    assert r["critic.target"] == 4 * (22 + 26) and r["critic.bwd"] == 4 * (26 + 8 + 2)
    assert r["actor.bwd_frozen"] == 4 * 26 and r["actor.bwd_policy"] == 4 * (22 + 8 + 2)
    params = (12 + 4) + (8 + 2) + (2 + 1) + (16 + 4) + (8 + 2) + (2 + 1)
    assert r["adam"] == 15 * params and r["soft_update"] == round(3 * params / 10)
    # At the thesis sizes rejax's DDPG differs from ours only in the critic's first layer.
    mine = flops.update_flops(ddpg, 3, 1)
    peer = P.rejax_update_flops(3, 1, (256, 128), 256, num_critics=1, updates_per_step=10)
    assert peer["critic.fwd"] - mine["critic.fwd"] == 2 * 256 * (4 * 256 - (3 * 128 + 1 * 128))
    assert 1.0 < sum(peer.values()) / sum(mine.values()) < 1.02

    # The plan: each configuration its own process, seeds sharded over the largest dividing count.
    specs = P.make_specs(["rejax-ddpg", "ddpg"], [1, 4, 5], None, 2, sizes, devices=5)
    assert [(s["agent"], s["library"], s["num_seeds"], s["steps"], s["devices"]) for s in specs] == [
        ("rejax-ddpg", "rejax", 1, 100, 1), ("ddpg", "dmlac_jax", 1, 100, 1),
        ("rejax-ddpg", "rejax", 4, 25, 4), ("ddpg", "dmlac_jax", 4, 25, 4),
        ("rejax-ddpg", "rejax", 5, 20, 5), ("ddpg", "dmlac_jax", 5, 20, 5)]
    for bad in (["--agents", "sac"], ["--seeds", "0"], ["--hidden", "256"], ["--devices", "0"]):
        with pytest.raises(SystemExit):
            P.parse_args(bad)

    # The table, the rejax / our-DDPG ratio, the version check and the notes.
    results = [_row("rejax-ddpg", 1, 5.0), _row("ddpg", 1, 2.5), _row("dmlac1", 1, 6.0),
               {"agent": "rejax-td3", "library": "rejax", "num_seeds": 5, "steps": 20, "error": "boom"}]
    lines = P.table(results).splitlines()
    assert lines[0].split()[:3] == ["agent", "seeds", "devices"] and len(lines) == 2 + len(results)
    assert "rejax DDPG (TD3, 1 critic)" in lines[2] and "ours DMLAC n=1" in lines[4] and "ERROR" in lines[5]
    (ratio,) = P.ratios(results)
    assert "2.00x our DDPG's time per update" in ratio
    assert not P.version_lines(results)[1]
    notes = " ".join(P.notes(sizes))
    for phrase in ("no DDPG class", "WITHOUT replacement", "ONE soft target update", "gymnax"):
        assert phrase in notes
