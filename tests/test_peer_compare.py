"""Checks of benchmarks/peer_compare.py that run without rejax (which lives in a separate venv):
the sizes it gives both libraries, the FLOP count of rejax's networks by hand, argument parsing,
the table and notes, our side's worker at tiny sizes, and the error row when rejax is missing."""

import importlib.util
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))

import flops  # noqa: E402
import peer_compare as P  # noqa: E402
from dmlac_jax import Config  # noqa: E402

TINY = ["--hidden", "4,4", "--batch-size", "4", "--replay-capacity", "16", "--updates-per-step", "1"]


def test_thesis_sizes_are_the_preset_and_our_rows_use_them():
    pre = Config.preset("pendulum")
    t = P.THESIS
    assert (t["batch_size"], t["updates_per_step"], t["replay_capacity"]) == (
        pre.batch_size, pre.updates_per_step, pre.replay_capacity)
    assert (t["discount"], t["tau"], t["critic_lr"]) == (pre.discount, pre.tau, pre.critic_lr)
    args = P.parse_args([])
    spec = P.make_specs(["ddpg"], [5], None, 3, P.sizes_of(args))[0]
    c = P._ours_config(spec)
    ddpg = Config.preset("pendulum", algo="ddpg")
    for f in ("policy_hidden", "value_hidden", "embed_dim", "sa_hidden", "batch_size", "updates_per_step",
              "replay_capacity", "embedding"):
        assert getattr(c, f) == getattr(ddpg, f), f
    assert (c.replay, c.learning_starts, c.num_seeds, c.total_steps, c.chunk_size) == ("uniform", 1, 5, 20, 20)
    assert P._ours_config({**spec, "agent": "dmlac1"}).algo == "dmlac"


@pytest.mark.parametrize("critics", [1, 2])
def test_rejax_flops_match_a_hand_count(critics):
    # policy 3 -> 4 -> 2 -> 1: 12 + 8 + 2 = 22 MACs/row; critic concat(3 + 1) -> 4 -> 2 -> 1: 16 + 8 + 2 = 26.
    # B = 2, so FLOPs = 2 * B * MACs = 4 * MACs.
    c, t = critics, P.rejax_update_flops(3, 1, (4, 2), 2, num_critics=critics, updates_per_step=10)
    assert t["critic.target"] == 4 * (22 + 26 * c)
    assert t["critic.fwd"] == 4 * 26 * c
    assert t["critic.bwd"] == 4 * (26 + 8 + 2) * c  # weight grads + input grads of the hidden-fed layers
    assert t["actor.fwd"] == 4 * (22 + 26 * c)
    assert t["actor.bwd_frozen"] == 4 * 26 * c  # to the action: every layer, the first reads (s, a)
    assert t["actor.bwd_policy"] == 4 * (22 + 8 + 2)
    params = (12 + 4) + (8 + 2) + (2 + 1) + c * ((16 + 4) + (8 + 2) + (2 + 1))
    assert t["adam"] == 15 * params
    assert t["soft_update"] == round(3 * params / 10)  # once per env step, not per update


def test_rejax_ddpg_flops_differ_from_ours_only_where_the_networks_do():
    ours = flops.update_flops(Config.preset("pendulum", algo="ddpg"), 3, 1)
    peer = P.rejax_update_flops(3, 1, (256, 128), 256, num_critics=1, updates_per_step=10)
    assert set(ours) == set(peer)
    assert peer["actor.bwd_policy"] == ours["actor.bwd_policy"]  # same policy
    # The critic's first layer: dense 4 -> 256 (1,024 MACs/row) against our two embeddings (512).
    assert peer["critic.fwd"] - ours["critic.fwd"] == 2 * 256 * (4 * 256 - (3 * 128 + 1 * 128))
    assert 1.0 < sum(peer.values()) / sum(ours.values()) < 1.02


def test_parse_args_defaults_and_errors():
    a = P.parse_args([])
    assert a.agent_list == list(P.DEFAULT_AGENTS) and a.seed_list == [1, 5]
    assert a.steps is None and a.repeats == 3 and a.json is None
    assert P.sizes_of(a) == {"batch_size": 256, "updates_per_step": 10, "hidden": [256, 128],
                             "replay_capacity": 100_000}
    a = P.parse_args(["--agents", "ddpg,dmlac5,rejax-td3", "--seeds", "2", "--steps", "7"] + TINY)
    assert a.agent_list == ["ddpg", "dmlac5", "rejax-td3"] and a.hidden_sizes == (4, 4)
    for bad in (["--agents", "sac"], ["--agents", ""], ["--seeds", "0"], ["--seeds", "x"], ["--steps", "1"],
                ["--repeats", "0"], ["--hidden", "255,128"], ["--hidden", "256"], ["--batch-size", "0"]):
        with pytest.raises(SystemExit):
            P.parse_args(bad)
    assert P.default_steps(1) == 100 and P.default_steps(5) == 20 and P.default_steps(32) == 20
    specs = P.make_specs(["rejax-ddpg", "ddpg"], [1, 5], None, 2, P.sizes_of(P.parse_args([])))
    assert [(s["agent"], s["library"], s["num_seeds"], s["steps"]) for s in specs] == [
        ("rejax-ddpg", "rejax", 1, 100), ("ddpg", "dmlac_jax", 1, 100),
        ("rejax-ddpg", "rejax", 5, 20), ("ddpg", "dmlac_jax", 5, 20)]
    assert {s["devices"] for s in specs} == {1} and a.devices == 1
    # --devices: each configuration gets the largest count up to it that divides its seeds
    specs = P.make_specs(["ddpg"], [1, 4, 5, 6], None, 2, P.sizes_of(P.parse_args([])), devices=5)
    assert [(s["num_seeds"], s["devices"]) for s in specs] == [(1, 1), (4, 4), (5, 5), (6, 3)]
    with pytest.raises(SystemExit):
        P.parse_args(["--devices", "0"])


def _fake(agent, n, ms, jax_version="0.10.2"):
    lib = P.library(agent)
    return {"agent": agent, "library": lib, "num_seeds": n, "steps": 20, "compile_s": 4.0,
            "env_steps_per_s": 1000 / ms / 10 / n, "seed_steps_per_s": 1000 / ms / 10,
            "updates_per_s": 1000 / ms, "ms_per_update_per_seed": ms, "flops_per_update": 172e6,
            "achieved_gflops": 172e6 * 1000 / ms / 1e9, "replay_draw_ms": 0.05, "peak_rss_mib": 600.0,
            "python": f"/venv-{lib}/bin/python", "versions": {"jax": jax_version, "jaxlib": jax_version}}


def test_table_ratios_versions_and_notes():
    results = [_fake("rejax-ddpg", 1, 5.0), _fake("ddpg", 1, 2.5), _fake("dmlac1", 1, 6.0),
               {"agent": "rejax-td3", "library": "rejax", "num_seeds": 5, "steps": 20, "error": "boom"}]
    text = P.table(results)
    lines = text.splitlines()
    assert lines[0].split("  ")[0].strip() == "agent" and len(lines) == 2 + len(results)
    assert lines[0].split()[:3] == ["agent", "seeds", "devices"]
    assert "rejax DDPG (TD3, 1 critic)" in text and "ours DMLAC n=1" in text and "ERROR" in lines[-1]
    rat = P.ratios(results)
    assert len(rat) == 1 and "2.00x our DDPG's time per update" in rat[0]
    vlines, differs = P.version_lines(results)
    assert len(vlines) == 2 and not differs
    _, differs = P.version_lines(results + [{**_fake("rejax-ddpg", 5, 5.0, "0.9.0"), "library": "other"}])
    assert differs
    notes = " ".join(P.notes(P.sizes_of(P.parse_args([]))))
    for phrase in ("no DDPG class", "WITHOUT replacement", "ONE soft target update", "gymnax", "vmap",
                   "hard-codes hidden (64, 64)"):
        assert phrase in notes


def test_our_worker_at_tiny_sizes():
    spec = P.make_specs(["ddpg"], [2], 4, 1, P.sizes_of(P.parse_args(TINY)))[0]
    r = P.worker(spec)
    assert r["all_expected_steps_updated"] and r["metrics_finite"] and r["expected_updating_steps"] == 3
    assert r["updating_steps"] == 3 and r["updates_per_run"] == 3 * 1 * 2
    assert len(r["run_s"]) == 1 and r["recompile_s"][0] < 1.0  # the second train() reuses the program
    assert r["updates_per_s"] > 0 and r["ms_per_update_per_seed"] == pytest.approx(1000 / r["updates_per_s"])
    assert r["flops_per_update"] == sum(flops.update_flops(P._ours_config(spec), 3, 1).values())
    assert r["versions"]["jax"] and r["replay_draw_ms"] > 0


@pytest.mark.skipif(importlib.util.find_spec("rejax") is not None, reason="rejax is installed here")
def test_missing_rejax_gives_an_error_row_and_exit_code_1(capsys, tmp_path):
    out = tmp_path / "r.json"
    rc = P.main(["--agents", "rejax-ddpg", "--seeds", "1", "--steps", "2", "--repeats", "1",
                 "--peer-python", sys.executable, "--json", str(out)] + TINY)
    assert rc == 1
    text = capsys.readouterr()
    assert "ERROR" in text.out and "rejax" in text.err
    import json

    payload = json.loads(out.read_text())
    assert "error" in payload["results"][0] and payload["notes"]
