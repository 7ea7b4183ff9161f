"""Seeds sharded over CPU devices (``XLA_FLAGS`` or ``use_cpu_devices``) give the results of one device."""

import os
import subprocess
import sys
import textwrap

import jax
import pytest

from dmlac_jax.devices import DEVICES_PER_CORE, configure_cpu_devices, cpu_devices_for, use_cpu_devices

SCRIPT = textwrap.dedent("""
    import os, jax, numpy as np, pytest
    from dmlac_jax import Config, train, use_cpu_devices
    if os.environ.get("XLA_FLAGS"):         # the user's --xla_force_host_platform_device_count=4 is kept
        assert use_cpu_devices(2) == 4
    else:
        assert use_cpu_devices(4) == 4      # before JAX's first computation
    assert len(jax.devices()) == 4, jax.devices()
    assert use_cpu_devices(4) == 4          # the count in force: a no-op
    if not os.environ.get("XLA_FLAGS"):
        with pytest.raises(RuntimeError, match="already runs with 4 CPU device"):
            use_cpu_devices(2)
    from dmlac_jax.training.sharding import seed_sharding
    c = Config.preset("pendulum", policy_hidden=(16,), value_hidden=(16,), embed_dim=16, sa_hidden=(16,),
                      batch_size=16, updates_per_step=2, learning_starts=10, replay_capacity=500,
                      total_steps=40, chunk_size=20, num_seeds=4, progress=False)
    assert seed_sharding(c) is not None and seed_sharding(c).mesh.size == 4
    assert seed_sharding(c.replace(num_seeds=6)).mesh.size == 3   # largest divisor of 6 that fits
    assert seed_sharding(c.replace(num_devices=1)) is None
    sharded = train(c)
    assert sharded.devices == 4
    assert len(sharded.state.replay.size.sharding.device_set) == 4
    single = train(c.replace(num_devices=1))
    assert single.devices == 1
    np.testing.assert_allclose(sharded.rewards, single.rewards, rtol=1e-5, atol=1e-5)
    for a, b in zip(jax.tree.leaves(sharded.agent), jax.tree.leaves(single.agent)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    # Uniform replay (zero-size priority leaves) and the model-based agent, over several chunks.
    m = c.replace(algo="mbac", replay="uniform", model_hidden=(16,), ensemble_size=2, horizon=2, n_step=2)
    m_sharded, m_single = train(m), train(m.replace(num_devices=1))
    assert m_sharded.devices == 4
    np.testing.assert_allclose(m_sharded.rewards, m_single.rewards, rtol=1e-4, atol=1e-4)
    print("SHARDING-OK")
""")


@pytest.mark.slow
@pytest.mark.parametrize("xla_flags", ["", "--xla_force_host_platform_device_count=4"],
                         ids=["use_cpu_devices", "XLA_FLAGS"])
def test_seed_sharding_over_four_cpu_devices_matches_one_device(xla_flags):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    if xla_flags:
        env["XLA_FLAGS"] = xla_flags
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "SHARDING-OK" in out.stdout


HOST_LOOP_SCRIPT = textwrap.dedent("""
    import tempfile, jax, numpy as np, pytest
    from dmlac_jax import Config, checkpoint as ckpt, train, use_cpu_devices
    assert use_cpu_devices(4) == 4
    # The Gymnasium host loop shards its seeds as the pure-JAX loop does, across an interruption and
    # a resume (both device layouts interrupted alike: the resumed envs restart their episodes).
    g = Config(env="Pendulum-v1", algo="mbac", replay="uniform", policy_hidden=(16,), value_hidden=(16,),
               model_hidden=(16,), ensemble_size=2, horizon=2, n_step=2, batch_size=16, learning_starts=10,
               replay_capacity=500, total_steps=30, chunk_size=10, eval_every=10, eval_episodes=1,
               num_seeds=4, progress=False)
    real_save = ckpt.save
    def save_then_stop(*args, **kwargs):
        real_save(*args, **kwargs)
        raise KeyboardInterrupt
    def interrupted_then_resumed(config):
        with tempfile.TemporaryDirectory() as d:
            with pytest.MonkeyPatch.context() as patch:
                patch.setattr(ckpt, "save", save_then_stop)
                with pytest.raises(KeyboardInterrupt):
                    train(config, checkpoint_dir=d)
            return train(config, checkpoint_dir=d)
    sharded, single = interrupted_then_resumed(g), interrupted_then_resumed(g.replace(num_devices=1))
    assert sharded.devices == 4 and single.devices == 1
    assert len(sharded.state.replay.size.sharding.device_set) == 4
    assert sharded.rewards.shape == (4, 30) and sharded.evaluations["returns"].shape == (4, 3)
    np.testing.assert_allclose(sharded.rewards, single.rewards, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(sharded.evaluations["returns"], single.evaluations["returns"], rtol=1e-3, atol=1e-3)
    for a, b in zip(jax.tree.leaves(sharded.agent), jax.tree.leaves(single.agent)):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4)
    print("SHARDING-OK")
""")


@pytest.mark.slow
def test_host_loop_shards_its_seeds_over_four_cpu_devices_like_one_device():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", HOST_LOOP_SCRIPT], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "SHARDING-OK" in out.stdout


@pytest.mark.parametrize("seeds, cores, devices", [
    (1, 2, 1), (2, 2, 2), (3, 2, 3), (5, 2, 5), (10, 2, 5), (32, 2, 4), (9, 2, 9), (12, 2, 4),
    (7, 1, 7), (6, 1, 2), (32, 16, 32), (48, 16, 48), (64, 16, 32), (5, 16, 5),
])
def test_cpu_devices_for_is_the_smallest_divisor_of_the_seeds_at_two_per_core(seeds, cores, devices):
    assert DEVICES_PER_CORE == 2
    assert cpu_devices_for(seeds, cores=cores) == devices


def test_use_cpu_devices_rejects_bad_counts_and_late_changes(monkeypatch):
    for bad in (0, -1, True, 2.0, "4"):
        with pytest.raises(ValueError, match="int >= 1"):
            use_cpu_devices(bad)
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="num_seeds"):
            cpu_devices_for(bad)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    have = len(jax.devices("cpu"))  # JAX has started in this process
    assert use_cpu_devices(have) == have
    with pytest.raises(RuntimeError, match="before the first JAX computation"):
        use_cpu_devices(have + 1)
    with pytest.raises(RuntimeError, match="before the first JAX computation"):
        configure_cpu_devices(have + 1, 8)
    assert configure_cpu_devices("auto", 8) == have  # auto keeps the devices of a started JAX
    # A count the user set through XLA_FLAGS is kept, whatever is asked.
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_foo=1 --xla_force_host_platform_device_count=6")
    assert use_cpu_devices(3) == 6


@pytest.mark.slow
def test_command_line_splits_the_cpu_before_jax_starts(tmp_path):
    """``dmlac-jax train --seeds 2`` in a fresh process: ``--cpu-devices auto`` gives 2 CPU devices
    (``cpu_devices_for(2)`` on any machine), and the run records them."""
    import json

    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    argv = [sys.executable, "-m", "dmlac_jax.cli", "train", "--preset", "pendulum", "--steps", "30",
            "--seeds", "2", "--set", "learning_starts=10", "--set", "batch_size=8", "--set", "updates_per_step=1",
            "--set", "policy_hidden=8", "--set", "value_hidden=8", "--set", "embed_dim=8", "--set", "sa_hidden=8",
            "--set", "replay_capacity=100", "--no-progress", "--out", str(out)]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert cpu_devices_for(2) == 2
    assert "seeds on 2 device(s)" in proc.stdout
    assert json.loads((out / "summary.json").read_text())["devices"] == 2


MULTIPROCESS_SCRIPT = textwrap.dedent("""
    import sys, jax, numpy as np
    process, port, out, ckpt = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU collectives across processes
    jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=2, process_id=process)
    assert jax.process_count() == 2 and len(jax.devices()) == 2 and len(jax.local_devices()) == 1
    from dmlac_jax import Config, train
    c = Config.preset("pendulum", policy_hidden=(8,), value_hidden=(8,), embed_dim=8, sa_hidden=(8,),
                      batch_size=8, updates_per_step=2, learning_starts=6, replay_capacity=64,
                      total_steps=16, chunk_size=8, num_seeds=2, progress=False)
    r = train(c, checkpoint_dir=ckpt)
    assert r.devices == 2
    np.savez(out, rewards=r.rewards, value_loss=r.metrics["value_loss"],
             leaves=np.concatenate([np.ravel(x) for x in jax.tree.leaves(r.agent)]))
    print("PROCESS-OK", process)
""")


@pytest.mark.slow
def test_two_processes_after_distributed_initialize_match_one_process(tmp_path):
    """The multi-host path on one machine: two processes joined by ``jax.distributed.initialize``
    (one CPU device each, gloo collectives) shard 2 seeds over both devices; each process gets the
    whole result (logs and agent gathered across processes), equal to one process's run; the
    checkpoint the run writes (from process 0) resumes in a later one-process train()."""
    import socket

    import numpy as np

    from dmlac_jax import Config, train

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = str(s.getsockname()[1])
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    ckpt = tmp_path / "ckpt"
    procs = [subprocess.Popen([sys.executable, "-c", MULTIPROCESS_SCRIPT, str(i), port, str(tmp_path / f"p{i}.npz"),
                               str(ckpt)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for i, (p, (stdout, stderr)) in enumerate(zip(procs, outs)):
        assert p.returncode == 0 and f"PROCESS-OK {i}" in stdout, stdout[-3000:] + stderr[-3000:]
    p0, p1 = (np.load(tmp_path / f"p{i}.npz") for i in range(2))
    c = Config.preset("pendulum", policy_hidden=(8,), value_hidden=(8,), embed_dim=8, sa_hidden=(8,),
                      batch_size=8, updates_per_step=2, learning_starts=6, replay_capacity=64,
                      total_steps=16, chunk_size=8, num_seeds=2, progress=False)
    one = train(c.replace(num_devices=1))
    leaves = np.concatenate([np.ravel(x) for x in jax.tree.leaves(one.agent)])
    for r in (p0, p1):
        np.testing.assert_allclose(r["rewards"], one.rewards, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(r["value_loss"], one.metrics["value_loss"], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(r["leaves"], leaves, rtol=1e-4, atol=1e-5)
    assert np.isfinite(one.metrics["value_loss"][:, c.learning_starts:]).all()
    resumed = train(c.replace(num_devices=1), checkpoint_dir=str(ckpt))  # the 2-process run's checkpoint
    assert resumed.steps_run == 0
    np.testing.assert_allclose(resumed.rewards, p0["rewards"])
