"""The command line: --set parsing, one tiny end-to-end training run, plotting, errors.

Only the module-scoped ``run_dir`` fixture trains (the JAX compile dominates the file's runtime).
"""

from __future__ import annotations

import csv
import gzip
import json
import os

import jax
import numpy as np
import pytest

from dmlac_jax.cli import OverrideError, main, parse_overrides, parse_value
from dmlac_jax.config import PRESETS, Config
from dmlac_jax.results_io import load_run, run_label

# The in-process CLI runs here meet a started JAX, as any caller after its first computation does
# (``--cpu-devices auto`` then keeps its devices, and an explicit other count is refused).
jax.devices()

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
STEPS, SEEDS = 60, 2
TINY = ["--set", "learning_starts=20", "--set", "batch_size=8", "--set", "updates_per_step=1",
        "--set", "policy_hidden=16,16", "--set", "value_hidden=16,16", "--set", "embed_dim=16",
        "--set", "sa_hidden=16", "--set", "chunk_size=30", "--no-progress"]


def assert_png(path):
    assert os.path.getsize(path) > 1000
    with open(path, "rb") as f:
        assert f.read(8) == PNG_MAGIC


# ------------------------------------------------------------------------------ --set parsing


@pytest.mark.parametrize("field, text, expected", [
    ("batch_size", "64", 64),
    ("total_steps", "1e4", 10_000),
    ("discount", "0.99", 0.99),
    ("per_eps", "1e-6", 1e-6),
    ("embedding", "false", False),
    ("predict_delta", "True", True),
    ("progress", "0", False),
    ("algo", "ddpg", "ddpg"),
    ("time_limit", "none", "none"),  # a plain str field keeps the string "none"
    ("policy_hidden", "256,128", (256, 128)),
    ("policy_hidden", "(256, 128)", (256, 128)),
    ("value_hidden", "[64]", (64,)),
    ("sa_hidden", "128", (128,)),
    ("sa_hidden", "(128,)", (128,)),
    ("obs_scale", "1,10", (1.0, 10.0)),
    ("obs_scale", "none", None),
    ("reacher_target", "(-0.159,0.069)", (-0.159, 0.069)),
    ("reacher_target", "None", None),
    ("epsilon_horizon", "10000", 10_000),
    ("epsilon_horizon", "none", None),
    ("policy_activation", "null", None),
    ("policy_activation", "tanh", "tanh"),
])
def test_parse_value(field, text, expected):
    value = parse_value(field, text)
    assert value == expected and type(value) is type(expected)


@pytest.mark.parametrize("field, text", [
    ("batch_size", "abc"), ("batch_size", "1.5"), ("batch_size", "none"), ("discount", "x"),
    ("embedding", "maybe"), ("policy_hidden", "256,,128"), ("policy_hidden", "a,b"),
    ("reacher_target", "1,2,3"), ("obs_scale", "1,x"),
])
def test_parse_value_rejects(field, text):
    with pytest.raises(OverrideError, match=field):
        parse_value(field, text)


def test_parse_overrides_and_config():
    overrides = parse_overrides(["n_step=3", "lam=0.7", "policy_hidden=32,32", "n_step=4"])
    assert overrides == {"n_step": 4, "lam": 0.7, "policy_hidden": (32, 32)}  # the last n_step wins
    config = Config.preset("pendulum", **overrides)
    assert run_label(config) == "DMLAC 4-step λ=0.7"
    assert run_label(config.replace(n_step=1)) == "DMLAC 1-step" and run_label(config.replace(algo="ddpg")) == "DDPG"
    assert run_label(config.replace(replay="uniform")) == "DMLAC 4-step λ=0.7, uniform"
    assert run_label(config.replace(algo="ddpg", replay="uniform")) == "DDPG, uniform"
    with pytest.raises(OverrideError, match="no_such_field"):
        parse_overrides(["no_such_field=1"])
    with pytest.raises(OverrideError, match="field=value"):
        parse_overrides(["batch_size"])


@pytest.mark.parametrize("argv, names", [
    (["--set", "discount=1.5"], "discount"),
    (["--set", "bogus=1"], "bogus"),
    (["--set", "batch_size=big"], "batch_size"),
    (["--algo", "ppo"], "algo"),
    (["--seeds", "0"], "num_seeds"),
    (["--cpu-devices", "0"], "--cpu-devices"),
    (["--cpu-devices", "many"], "--cpu-devices"),
    # JAX has started in this process with one CPU device: another count cannot be had.
    (["--cpu-devices", "3", "--seeds", "3"], "before the first JAX computation"),
])
def test_bad_train_arguments_exit_2(argv, names, tmp_path, capsys):
    assert main(["train", "--preset", "pendulum", "--out", str(tmp_path / "r"), *argv]) == 2
    err = capsys.readouterr().err
    assert names in err and "Traceback" not in err
    assert err.strip().startswith("error:") and len(err.strip().splitlines()) == 1


def test_presets_lists_every_preset(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    listed = [line.split()[0] for line in out.splitlines() if line.strip() and not line.startswith("`")]
    assert listed == list(PRESETS) and {"pendulum", "reacher-transfer", "pendulum-v1", "halfcheetah-v5"} <= set(listed)
    assert main(["presets", "mountaincar"]) == 0
    assert Config.from_dict(json.loads(capsys.readouterr().out)) == Config.preset("mountaincar")


# ------------------------------------------------------------------------------ end to end


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("cli") / "pendulum-dmlac")
    argv = ["train", "--preset", "pendulum", "--steps", str(STEPS), "--seeds", str(SEEDS), *TINY, "--out", out]
    assert main(argv) == 0
    return out


def test_train_writes_run_directory(run_dir, capsys):
    assert sorted(os.listdir(run_dir)) == ["checkpoint", "config.json", "cumulative_reward.csv", "cumulative_reward.png",
                                           "episodes.csv", "metrics.csv.gz", "rewards.csv.gz", "summary.json"]
    assert os.path.isfile(os.path.join(run_dir, "checkpoint", "checkpoint.msgpack"))
    assert_png(os.path.join(run_dir, "cumulative_reward.png"))

    with open(os.path.join(run_dir, "config.json")) as f:
        config = Config.from_dict(json.load(f))
    assert (config.total_steps, config.num_seeds, config.policy_hidden, config.sa_hidden) == (STEPS, SEEDS, (16, 16), (16,))
    assert config.env == "pendulum" and not config.progress

    with gzip.open(os.path.join(run_dir, "rewards.csv.gz"), "rt", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == STEPS * SEEDS
    summary = json.load(open(os.path.join(run_dir, "summary.json")))
    for seed in range(SEEDS):
        mine = [r for r in rows if int(r["seed"]) == seed]
        assert [int(r["step"]) for r in mine] == list(range(1, STEPS + 1))
        reward = np.array([float(r["reward"]) for r in mine])
        cumulative = np.array([float(r["cumulative_reward"]) for r in mine])
        assert np.all(np.isfinite(reward)) and np.all(reward <= 0)  # pendulum costs
        np.testing.assert_allclose(cumulative, np.cumsum(reward), rtol=1e-9, atol=1e-9)
        assert summary["final_cumulative_reward"][seed] == pytest.approx(cumulative[-1], rel=1e-9)
    final = np.array(summary["final_cumulative_reward"])
    assert summary["final_cumulative_reward_mean"] == pytest.approx(final.mean())
    assert summary["final_cumulative_reward_min"] == pytest.approx(final.min())
    assert summary["final_cumulative_reward_max"] == pytest.approx(final.max())
    assert summary["num_seeds"] == SEEDS and summary["total_steps"] == STEPS
    assert summary["compile_seconds"] > 0 and summary["steps_per_second"] > 0
    assert summary["devices"] == 1  # --cpu-devices auto keeps the devices of a started JAX

    with open(os.path.join(run_dir, "episodes.csv"), newline="") as f:
        header = next(csv.reader(f))
    assert header == ["seed", "episode", "return", "length"]

    run = load_run(run_dir)
    assert run.label == "DMLAC 1-step" and run.cumulative_rewards.shape == (SEEDS, STEPS)
    np.testing.assert_allclose(run.cumulative_rewards[:, -1], final)
    assert run.episode_returns == [[] for _ in range(SEEDS)]  # pendulum is a continuing task


def test_plot_run_dirs(run_dir, tmp_path, capsys):
    out = str(tmp_path / "figure.png")
    assert main(["plot", run_dir, run_dir, "--out", out, "--title", "tiny pendulum"]) == 0
    assert_png(out)
    assert "figure:" in capsys.readouterr().out
    out2 = str(tmp_path / "sub" / "episodes.png")
    assert main(["plot", run_dir, "--what", "episodes", "--labels", "mine", "--out", out2]) == 0
    assert_png(out2)
    assert main(["plot", run_dir, "--labels", "a", "b", "--out", out]) == 2
    assert main(["plot", str(tmp_path), "--out", out]) == 2  # not a run directory
    assert "not a run directory" in capsys.readouterr().err


def test_resume_with_different_config_is_rejected(run_dir, capsys):
    argv = ["train", "--preset", "pendulum", "--steps", str(STEPS), "--seeds", str(SEEDS), *TINY,
            "--set", "n_step=2", "--out", run_dir]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "n_step" in err and "--no-resume" in err


def test_more_steps_are_refused_where_epsilon_decays_over_the_runs_length(run_dir, capsys):
    # The thesis Pendulum preset's epsilon decays over total_steps: its steps done depend on the
    # total, so a longer run is another run (one with epsilon_horizon set may be extended).
    argv = ["train", "--preset", "pendulum", "--steps", str(2 * STEPS), "--seeds", str(SEEDS), *TINY,
            "--out", run_dir]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "differing fields: ['total_steps']" in err and "epsilon_horizon" in err and "--no-resume" in err


def test_evaluate_finished_run(run_dir, capsys):
    assert main(["evaluate", run_dir, "--env-id", "Pendulum-v1", "--episodes", "1"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == [f"seed {i}" for i in range(SEEDS)] + ["Pendulum-v1"]
    means = [float(line.split("mean return ")[1].split()[0]) for line in lines[:SEEDS]]
    assert all(-3300 < m <= 0 for m in means)  # 200 steps of pendulum cost, each in [-16.3, 0]


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # imageio's reader starts ffmpeg
def test_evaluate_writes_a_video_of_every_seed_that_shows_motion(run_dir, tmp_path, capsys):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    out = str(tmp_path / "videos" / "pendulum.mp4")
    assert main(["evaluate", run_dir, "--env-id", "Pendulum-v1", "--episodes", "2", "--video", out]) == 0
    printed = capsys.readouterr().out
    plain_means = [float(line.split("mean return ")[1].split()[0]) for line in printed.splitlines()[:SEEDS]]
    for i in range(SEEDS):
        path = str(tmp_path / "videos" / f"pendulum-seed{i}.mp4")
        assert f"video: {path}" in printed
        reader = imageio.get_reader(path)
        frames = [np.asarray(f) for f in reader]
        reader.close()
        assert len(frames) == 2 * 201  # each episode: its first frame, then one per step of 200
        assert frames[0].ndim == 3 and frames[0].shape[2] == 3
        # The pendulum moves: frames a second apart differ, and so do the two episodes' starts.
        assert np.abs(frames[0].astype(int) - frames[30].astype(int)).mean() > 0.1
        assert np.abs(frames[0].astype(int) - frames[201].astype(int)).mean() > 0.1
    # Rendering changes nothing about the returns.
    assert main(["evaluate", run_dir, "--env-id", "Pendulum-v1", "--episodes", "2"]) == 0
    again = [float(line.split("mean return ")[1].split()[0]) for line in capsys.readouterr().out.splitlines()[:SEEDS]]
    assert again == plain_means
