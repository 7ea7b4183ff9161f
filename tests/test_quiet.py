"""A Brax run prints no MJX warp-import failure or Brax/JAXopt maintenance warning, and MuJoCo
writes no MUJOCO_LOG.TXT into the working directory (its warnings still reach the console); a
Gymnasium MuJoCo env built many times prints its model's compiler warning once."""

import os
import subprocess
import sys
import tempfile

import pytest

# Builds and steps the Brax reacher, then makes MuJoCo itself warn (a huge joint velocity), the
# kind of warning MuJoCo would otherwise append to MUJOCO_LOG.TXT in the current directory.
_SCRIPT = """
import jax, jax.numpy as jnp
from dmlac_jax.envs import make_env

env = make_env("reacher", time_limit="standard")
state, obs = jax.jit(env.reset)(jax.random.PRNGKey(0))
state, ts = jax.jit(env.step)(state, jnp.ones(env.spec.action_dim), jax.random.PRNGKey(1))
assert obs.shape == (env.spec.obs_dim,) and bool(jnp.all(jnp.isfinite(ts.obs)))

import mujoco
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>")
d = mujoco.MjData(m)
d.qvel[:] = 1e20
mujoco.mj_step(m, d)
print("stepped", flush=True)
"""


def _cache_env() -> dict:
    cache = os.environ.get("DMLAC_TEST_JAX_CACHE") or os.path.join(tempfile.gettempdir(), "dmlac-jax-test-xla-cache")
    return {**os.environ, "JAX_COMPILATION_CACHE_DIR": cache, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5"}


@pytest.mark.slow
def test_brax_env_is_quiet_and_writes_no_mujoco_log(tmp_path):
    proc = subprocess.run([sys.executable, "-W", "default", "-c", _SCRIPT], cwd=tmp_path, env=_cache_env(),
                          capture_output=True, text=True, timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "stepped" in proc.stdout
    assert os.listdir(tmp_path) == [], f"files written into the working directory: {os.listdir(tmp_path)}"
    for noise in ("mujoco_warp", "Failed to import warp", "not actively being maintained", "JAXopt is no longer",
                  "Accessing `ncon`"):
        assert noise not in out, f"{noise!r} printed:\n{out}"
    assert "Nan, Inf or huge value in QVEL" in out, f"MuJoCo's own warning must still be shown:\n{out}"


# HalfCheetah-v5's XML carries the deprecated `settotalmass` compiler attribute: MuJoCo warns each
# time it compiles it. Then a warning while stepping, after the builds.
_GYM_SCRIPT = """
from dmlac_jax.envs.gym_env import GymnasiumEnv

envs = [GymnasiumEnv("HalfCheetah-v5", seed=i, time_limit="standard") for i in range(3)]
for env in envs:
    env.reset()
    env.close()

import mujoco
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>")
d = mujoco.MjData(m)
d.qvel[:] = 1e20
mujoco.mj_step(m, d)
print("stepped", flush=True)
"""


def test_gymnasium_mujoco_env_prints_its_compiler_warning_once(tmp_path):
    proc = subprocess.run([sys.executable, "-c", _GYM_SCRIPT], cwd=tmp_path, env=_cache_env(),
                          capture_output=True, text=True, timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "stepped" in proc.stdout
    assert out.count("'settotalmass' is deprecated") == 1, out
    assert "Nan, Inf or huge value in QVEL" in out, f"warnings after the builds must still be shown:\n{out}"
    assert os.listdir(tmp_path) == [], f"files written into the working directory: {os.listdir(tmp_path)}"
