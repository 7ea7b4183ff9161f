"""Seeds sharded over 4 (fake CPU) devices give the results of one device."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from dmlac_jax import Config, train
    from dmlac_jax.train import seed_sharding
    c = Config.preset("pendulum", policy_hidden=(16,), value_hidden=(16,), embed_dim=16, sa_hidden=(16,),
                      batch_size=16, updates_per_step=2, learning_starts=10, replay_capacity=500,
                      total_steps=40, chunk_size=20, num_seeds=4, progress=False)
    assert seed_sharding(c) is not None and seed_sharding(c).mesh.size == 4
    assert seed_sharding(c.replace(num_seeds=6)).mesh.size == 3   # largest divisor of 6 that fits
    assert seed_sharding(c.replace(num_devices=1)) is None
    sharded = train(c)
    assert len(sharded.state.replay.size.sharding.device_set) == 4
    single = train(c.replace(num_devices=1))
    np.testing.assert_allclose(sharded.rewards, single.rewards, rtol=1e-5, atol=1e-5)
    for a, b in zip(jax.tree.leaves(sharded.agent), jax.tree.leaves(single.agent)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    print("SHARDING-OK")
""")


def test_seed_sharding_over_four_cpu_devices_matches_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "SHARDING-OK" in out.stdout
