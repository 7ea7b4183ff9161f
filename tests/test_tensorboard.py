"""TensorBoard logs (Config.log_dir, --tensorboard): the event files, read back with an
independent TFRecord reader, hold every scalar of the run at its step, one run per seed."""

import glob
import os
import struct

import numpy as np
import pytest

from dmlac_jax import Config, train

pytest.importorskip("tensorboardX")


def read_scalars(run_dir: str) -> dict[str, list[tuple[int, float]]]:
    """``{tag: [(step, value), ...]}`` from the TFRecord event files in ``run_dir`` (framing: u64
    length, u32 crc, payload, u32 crc; payloads are ``Event`` protobufs)."""
    from tensorboardX.proto import event_pb2

    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(glob.glob(os.path.join(run_dir, "events.out.tfevents.*"))):
        with open(path, "rb") as f:
            data = f.read()
        pos = 0
        while pos < len(data):
            (length,) = struct.unpack("<Q", data[pos:pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12:pos + 12 + length])
            pos += 12 + length + 4
            for v in event.summary.value:
                if v.HasField("simple_value"):
                    out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory):
    log_dir = str(tmp_path_factory.mktemp("tb"))
    config = Config.preset("pendulum", algo="ddpg", policy_hidden=(16,), value_hidden=(16,), embed_dim=16,
                           sa_hidden=(16,), batch_size=16, updates_per_step=1, learning_starts=150,
                           replay_capacity=1_000, progress=False, time_limit="standard", total_steps=250,
                           chunk_size=125, eval_every=125, eval_episodes=1, num_seeds=2, seed=7, log_dir=log_dir)
    return train(config), log_dir


def test_every_scalar_of_the_run_is_in_its_seeds_event_file(logged_run):
    result, log_dir = logged_run
    assert sorted(os.listdir(log_dir)) == ["seed-7", "seed-8"]
    for i, name in enumerate(["seed-7", "seed-8"]):
        scalars = read_scalars(os.path.join(log_dir, name))
        steps, rewards = zip(*scalars["train/reward"])
        assert list(steps) == list(range(1, 251))
        np.testing.assert_allclose(rewards, result.rewards[i], rtol=1e-6)
        # One episode ends at the 200-step time limit.
        assert [s for s, _ in scalars["train/episode_return"]] == [200]
        np.testing.assert_allclose(scalars["train/episode_return"][0][1], result.episode_returns[i][0], rtol=1e-6)
        assert scalars["train/episode_length"] == [(200, 200.0)]
        # Losses and metrics at the steps that ran updates (from learning_starts on), and nowhere else.
        for metric, tag in (("critic_loss", "loss/critic_loss"), ("policy_loss", "loss/policy_loss"),
                            ("q_target", "metric/q_target")):
            logged = dict(scalars[tag])
            expected = {t + 1: v for t, v in enumerate(result.metrics[metric][i]) if np.isfinite(v)}
            assert sorted(logged) == sorted(expected) == list(range(151, 251))
            np.testing.assert_allclose([logged[t] for t in sorted(logged)], [expected[t] for t in sorted(expected)],
                                       rtol=1e-5)
        assert [s for s, _ in scalars["eval/return"]] == [125, 250]
        np.testing.assert_allclose([v for _, v in scalars["eval/return"]], result.evaluations["returns"][i], rtol=1e-6)
        perf = scalars["perf/steps_per_second"]
        assert [s for s, _ in perf] == [125, 250] and all(v > 0 for _, v in perf)


def test_log_dir_is_checked_and_may_change_on_resume():
    with pytest.raises(ValueError, match="log_dir"):
        Config(log_dir="")
    from dmlac_jax import checkpoint as ckpt

    assert ckpt.config_differences(Config(), Config(log_dir="elsewhere")) == []
