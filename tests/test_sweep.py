"""Hyperparameter sweeps (train(config, sweep=...), --sweep): the grid, its errors, and each point
of a one-program sweep against the same config trained alone, on the pure-JAX and Gymnasium paths."""

import dataclasses
import json
import os

import jax
import numpy as np
import pytest

from dmlac_jax import Config, TrainingDiverged, train
from dmlac_jax import checkpoint as ckpt
from dmlac_jax.cli import main
from dmlac_jax.sweep import SWEEPABLE, Sweep, parse_sweep, specialise
from dmlac_jax.training import load_result

TINY = dict(policy_hidden=(16,), value_hidden=(16,), embed_dim=16, sa_hidden=(16,), batch_size=16,
            updates_per_step=1, learning_starts=40, replay_capacity=1_000, progress=False,
            eval_episodes=1)


def sac(**kw):
    return Config.preset("pendulum-v1", algo="sac", **{**TINY, "total_steps": 100, "chunk_size": 50,
                                                       "eval_every": 50, **kw})


# ------------------------------------------------------------------------------- the grid

def test_grid_is_row_major_in_dict_order_with_each_points_values():
    grid = Sweep.build(sac(), {"policy_lr": [1e-4, 3e-4, 1e-3], "tau": [0.005, 0.01]})
    assert grid.num_points == 6
    assert grid.points[:3] == ((1e-4, 0.005), (1e-4, 0.01), (3e-4, 0.005))
    assert grid.label(1) == "policy_lr=0.0001,tau=0.01"
    c = grid.point_config(sac(num_seeds=2), 5)
    assert (c.policy_lr, c.tau, c.num_seeds) == (1e-3, 0.01, 2)
    run = grid.run_config(sac(num_seeds=2))
    assert run.num_seeds == 12 and (run.policy_lr, run.tau) == (1e-4, 0.005)
    hypers = grid.member_hypers(2)  # member p*S + i is point p
    np.testing.assert_array_equal(hypers["tau"], np.float32([0.005, 0.005, 0.01, 0.01] * 3))
    np.testing.assert_array_equal(hypers["policy_lr"], np.float32([1e-4] * 4 + [3e-4] * 4 + [1e-3] * 4))
    assert json.loads(grid.to_json()) == {"fields": ["policy_lr", "tau"], "points": [list(p) for p in grid.points]}


@pytest.mark.parametrize("field,values,message", [
    ("batch_size", [16, 32], "Config.batch_size cannot be swept"),
    ("policy_hidden", [(16,), (32,)], "Config.policy_hidden cannot be swept"),
    ("n_step", [1, 2], "Config.n_step cannot be swept"),
    ("ensemble_size", [3, 5], "Config.ensemble_size cannot be swept"),
    ("updates_per_step", [1, 2], "Config.updates_per_step cannot be swept"),
    ("horizon", [1, 5], "Config.horizon cannot be swept"),
    ("learning_rate", [1e-3], "unknown Config field 'learning_rate'"),
    ("lam", [0.5, 0.9], "Config.lam has no effect on this run"),  # SAC has no lambda-returns
    ("per_beta", [0.4, 1.0], "Config.per_beta has no effect"),  # uniform replay
    ("discount", [0.9, 1.5], "Config.discount=1.5"),  # Config's own validation, naming the point
    ("policy_lr", [], "needs a non-empty list"),
    ("policy_lr", "1e-3", "needs a non-empty list"),
    ("policy_lr", [1e-3, None], "values must be numbers"),
    ("policy_lr", [1e-3, 1e-3], "lists a value twice"),
    ("policy_lr", [1e-3, 1.0000001e-3], "lists a value twice"),  # the same run directory name
])
def test_bad_sweeps_name_the_field(field, values, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        train(sac(), sweep={field: values})


def test_points_can_be_listed_instead_of_a_grid():
    grid = Sweep.build(sac(), [{"policy_lr": 1e-4, "tau": 0.01}, {"tau": 0.005, "policy_lr": 3e-4}])
    assert grid.fields == ("policy_lr", "tau") and grid.points == ((1e-4, 0.01), (3e-4, 0.005))
    with pytest.raises(ValueError, match="every point needs the same fields"):
        Sweep.build(sac(), [{"policy_lr": 1e-4}, {"tau": 0.005}])
    with pytest.raises(ValueError, match="two points are the same"):
        Sweep.build(sac(), [{"policy_lr": 1e-4}, {"policy_lr": 1e-4}])
    with pytest.raises(ValueError, match="Config.batch_size cannot be swept"):
        Sweep.build(sac(), [{"batch_size": 32}])


def test_lambdas_without_several_returns_to_weigh_have_no_effect():
    dmlac = Config.preset("pendulum", n_step=1)
    with pytest.raises(ValueError, match="Config.lam has no effect on this run .*n_step=1"):
        Sweep.build(dmlac, {"lam": [0.5, 0.9]})
    assert Sweep.build(dmlac.replace(n_step=3), {"lam": [0.5, 0.9]}).num_points == 2
    mbac = Config.preset("pendulum-v1", horizon=1, actor_lambda=0.5)
    with pytest.raises(ValueError, match="Config.actor_lambda has no effect on this run .*horizon=1"):
        Sweep.build(mbac, {"actor_lambda": [0.5, 0.9]})


def test_a_diverging_point_is_named():
    config = Config.preset("pendulum", algo="ddpg", **{**TINY, "total_steps": 60, "chunk_size": 30,
                                                      "learning_starts": 35, "num_seeds": 2, "seed": 3, "replay": "uniform"})
    with pytest.raises(TrainingDiverged, match=r"in seed 0 of sweep point critic_lr=1e\+30 \(seed value 3\); "
                                               r"seed 1 of sweep point critic_lr=1e\+30 \(seed value 4\): non-finite"):
        train(config, sweep={"critic_lr": [1e-3, 1e30]})


def test_sweep_needs_a_dict_and_no_init():
    with pytest.raises(ValueError, match="non-empty grid"):
        train(sac(), sweep={})
    with pytest.raises(ValueError, match="non-empty grid"):
        train(sac(), sweep=[])
    with pytest.raises(ValueError, match="init= .* cannot be combined with sweep="):
        train(sac(), init=object(), sweep={"tau": [0.01]})


def test_every_sweepable_field_is_a_number_field_and_specialise_only_replaces_those():
    numbers = {f.name for f in dataclasses.fields(Config) if f.type in ("float", "float | None")}
    assert set(SWEEPABLE) <= numbers
    c = sac()
    assert specialise(c, {}) is c
    s = specialise(c, {"tau": "traced"})
    assert s.tau == "traced" and c.tau == 0.005 and s.policy_lr == c.policy_lr


def test_cli_sweep_parsing():
    assert parse_sweep(["policy_lr=1e-4,3e-4", "tau=0.01"]) == {"policy_lr": [1e-4, 3e-4], "tau": [0.01]}
    for bad, message in ((["policy_lr"], "field=v1,v2"), (["policy_lr=a,b"], "must be numbers"),
                         (["tau=0.1", "tau=0.2"], "names 'tau' twice")):
        with pytest.raises(ValueError, match=message):
            parse_sweep(bad)


# ------------------------------------------------------------------------------- one program

def _assert_point_equals_alone(point, alone):
    assert point.config.replace(log_dir=None) == alone.config.replace(log_dir=None)
    np.testing.assert_allclose(point.rewards, alone.rewards, atol=2e-3)
    np.testing.assert_allclose(point.evaluations["returns"], alone.evaluations["returns"], atol=0.05)
    np.testing.assert_array_equal(point.evaluations["step"], alone.evaluations["step"])
    for a, b in zip(jax.tree.leaves(point.agent), jax.tree.leaves(alone.agent)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-3)


@pytest.fixture(scope="module")
def jax_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    config = sac(num_seeds=2, seed=7, log_dir=str(root / "tb"))
    grid = {"policy_lr": [3e-4, 3e-3], "discount": [0.95]}
    results = train(config, sweep=grid, checkpoint_dir=str(root / "ckpt"))
    return config, grid, results, root


def test_a_sweep_point_trains_as_its_config_alone(jax_sweep):
    config, grid, results, _ = jax_sweep
    assert [r.config.policy_lr for r in results] == [3e-4, 3e-3]
    assert all(r.config.discount == 0.95 and r.config.num_seeds == 2 for r in results)
    alone = train(config.replace(policy_lr=3e-3, discount=0.95, log_dir=None))
    _assert_point_equals_alone(results[1], alone)
    # The swept value matters (the points differ) and the seeds within a point differ.
    assert np.abs(results[0].rewards - results[1].rewards).max() > 0.05
    assert np.abs(results[0].rewards[0] - results[0].rewards[1]).max() > 0.05
    # Each point's seeds are the config's: point 0 seed 1 equals point 1 seed 1 in the warm-up.
    np.testing.assert_array_equal(results[0].rewards[1, :40], results[1].rewards[1, :40])
    assert results[0].state.hypers == {}


def test_a_sweep_resumes_from_its_checkpoint_and_refuses_another(jax_sweep):
    config, grid, results, root = jax_sweep
    again = train(config, sweep=grid, checkpoint_dir=str(root / "ckpt"))  # finished: restored, not trained
    assert again[1].steps_run == 0
    np.testing.assert_array_equal(again[1].rewards, results[1].rewards)
    np.testing.assert_array_equal(again[0].evaluations["returns"], results[0].evaluations["returns"])
    with pytest.raises(ValueError, match="was written by a sweep over .* not a sweep over"):
        train(config, sweep={"policy_lr": [3e-4, 1e-3], "discount": [0.95]}, checkpoint_dir=str(root / "ckpt"))
    with pytest.raises(ValueError, match=r"different config; differing fields: .*'num_seeds'"):
        train(config, checkpoint_dir=str(root / "ckpt"))
    with pytest.raises(ValueError, match="holds a hyperparameter sweep"):
        load_result(str(root / "ckpt"))


def test_a_sweep_writes_tensorboard_runs_per_point_and_seed(jax_sweep):
    _, _, _, root = jax_sweep
    for label in ("policy_lr=0.0003,discount=0.95", "policy_lr=0.003,discount=0.95"):
        for seed in (7, 8):
            d = root / "tb" / label / f"seed-{seed}"
            assert d.is_dir() and any(f.name.startswith("events.out.tfevents") for f in d.iterdir())


def test_a_sweep_on_the_gymnasium_host_loop_equals_its_points_alone():
    config = Config.preset("pendulum-v1", algo="ddpg", env="Pendulum-v1",
                           **{**TINY, "total_steps": 90, "chunk_size": 45, "eval_every": 45, "num_seeds": 2,
                              "seed": 3, "replay": "prioritized"})
    results = train(config, sweep={"critic_lr": [1e-4, 1e-2], "per_alpha": [0.6]})
    alone = train(config.replace(critic_lr=1e-2))
    _assert_point_equals_alone(results[1], alone)
    assert np.abs(results[0].rewards - results[1].rewards).max() > 0.05


def test_cli_sweep_writes_a_run_directory_per_point_a_table_and_a_figure(tmp_path, capsys):
    out = tmp_path / "sw"
    args = ["train", "--preset", "pendulum-v1", "--algo", "sac", "--steps", "100", "--seeds", "2", "--seed", "7",
            "--set", "policy_hidden=[16]", "--set", "value_hidden=[16]", "--set", "embed_dim=16",
            "--set", "sa_hidden=[16]", "--set", "batch_size=16", "--set", "updates_per_step=1",
            "--set", "learning_starts=40", "--set", "replay_capacity=1000", "--set", "eval_episodes=1",
            "--set", "chunk_size=50", "--set", "eval_every=50", "--no-progress",
            "--sweep", "policy_lr=3e-4,3e-3", "--sweep", "discount=0.95", "--out", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "sweep of 2 point(s) x 2 seed(s)" in text
    table = (out / "sweep.csv").read_text().splitlines()
    assert table[0].startswith("point,policy_lr,discount,seeds,final_cumulative_reward_mean")
    assert len(table) == 3 and table[2].startswith('"policy_lr=0.003,discount=0.95",0.003,0.95,2,')
    assert (out / "sweep.png").stat().st_size > 10_000
    point = out / "policy_lr=0.003,discount=0.95"
    assert json.loads((point / "config.json").read_text())["policy_lr"] == 0.003
    # The point's own checkpoint restores as an ordinary finished run.
    restored = load_result(str(point / "checkpoint"))
    assert restored.config.num_seeds == 2 and restored.config.policy_lr == 0.003
    assert ckpt.read_sweep(str(point / "checkpoint")) is None
    last = float(table[2].split(",")[-3])
    np.testing.assert_allclose(restored.evaluations["returns"][:, -1].mean(), last, rtol=1e-9)
    assert os.path.isdir(out / "checkpoint")


ALGO_CONFIGS = {  # every algorithm with the options that make each of its sweepable fields count
    "dmlac": dict(replay="prioritized", exploration="ou", grad_clip=1.0, n_step=3),
    "ddpg": dict(replay="prioritized", exploration="epsilon_greedy", grad_clip=1.0),
    "sac": dict(replay="prioritized", warmup="ou", grad_clip=1.0),
    "mbac": dict(exploration="gaussian", grad_clip=1.0, actor_lambda=0.9, n_step=2, model_hidden=(16,), ensemble_size=2,
                 horizon=2),
}


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(ALGO_CONFIGS))
def test_every_sweepable_field_traces_and_a_point_equals_its_config_alone(algo):
    """Each algorithm with every field it reads swept at once (two values of one of them): the
    program compiles with every one traced, and point 1 trains as its config alone."""
    config = Config.preset("pendulum-v1", algo=algo, **{**TINY, "total_steps": 80, "chunk_size": 40, "eval_every": 40,
                                                        "seed": 5, **ALGO_CONFIGS[algo]})
    fields = {}
    for field in SWEEPABLE:
        value = getattr(config, field)
        value = {"target_entropy": -1.0}.get(field, value) if value is None else value
        try:
            Sweep.build(config, {field: [value]})
        except ValueError:  # a field this run does not read
            continue
        fields[field] = value
    assert len(fields) == {"dmlac": 12, "ddpg": 9, "sac": 13, "mbac": 12}[algo], sorted(fields)
    assert set(PERTURBED) == set(SWEEPABLE)
    changed = {f: PERTURBED[f](v) for f, v in fields.items()}
    results = train(config, sweep=[fields, changed])
    alone = train(config.replace(**changed))
    _assert_point_equals_alone(results[1], alone)
    assert np.abs(results[0].rewards - results[1].rewards).max() > 0.05


PERTURBED = {  # a second value of every sweepable field, far enough from the first to matter
    "discount": lambda v: 0.9, "tau": lambda v: 0.05, "policy_lr": lambda v: 3 * v, "critic_lr": lambda v: 3 * v,
    "grad_clip": lambda v: 0.1, "lam": lambda v: 0.3, "model_lr": lambda v: 3 * v, "alpha_lr": lambda v: 3 * v,
    "init_temperature": lambda v: 0.2, "target_entropy": lambda v: -3.0, "actor_lambda": lambda v: 0.5,
    "per_alpha": lambda v: 0.3, "per_beta": lambda v: 0.9, "per_eps": lambda v: 0.01, "epsilon_degree": lambda v: 1.0,
    "ou_theta": lambda v: 0.5, "ou_sigma": lambda v: 0.6, "gaussian_sigma": lambda v: 0.4,
}

