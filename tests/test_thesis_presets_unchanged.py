"""The thesis presets keep giving the same numbers: short runs of the presets (their network
sizes, replay, exploration and schedules; only ``total_steps`` shortened to the warm-up and six
steps of U = 10 updates) against figures stored in ``tests/data/thesis_presets.json``. A change
that alters what a preset computes (an option that is not off by default, a reordered random
draw, another loss) moves these figures by far more than the tolerance.

The figures depend on the CPU's vector unit: where the CPU has fused multiply-adds XLA contracts
``a*b + c`` into one rounding, and a replay draw or an Adam step on a near-zero gradient turns such
a rounding difference into another path (seed 1 of the 3-step Pendulum run ends 4% apart in its
parameters between SSE and AVX2 code on one CPU). So on x86 each run goes in a fresh process with
XLA's code limited to SSE4.2 (``--xla_cpu_max_isa``, no fused multiply-adds), which every x86-64
CPU in use has; the tolerance absorbs what remains on one CPU.
The runs stop after 60 updates because longer ones amplify even that through the replay's draws.
The pinned ISA still does not make the runs the same on every CPU: on an AVX-512 AMD EPYC, the code
unchanged, seed 0 of the 3-step Pendulum run ends 2% apart in its parameters from the CPU that
first wrote the file, and the MountainCar run 0.05% (a rounding that a replay draw or an Adam
step turns into another path). The MountainCar figure stays within 1e-8 (relative) of that with XLA's
XNNPACK, oneDNN, fusion emitters, fast math or 128-bit vectors switched off, and on 1 or 2
cores; the matrix-product library, which sizes its blocks by the CPU's caches, is the likely
source. So each run stores the fingerprints of the CPUs it has been computed on, and a
run passes when it matches one of them.

Regenerate the file only for an intended change of the presets' numbers:
``python tests/test_thesis_presets_unchanged.py --write``. On a CPU whose fingerprints are not yet
stored, with the code unchanged since the file last passed, ``--add-this-cpu`` appends this CPU's
fingerprint to each run that matches none."""

import json
import os
import platform
import subprocess
import sys

import jax
import numpy as np
import pytest

from dmlac_jax import Config, train

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "thesis_presets.json")

RUNS = {
    # DMLAC n = 3 (lambda-returns), prioritized replay as the original code, epsilon-greedy.
    "pendulum-dmlac-3step": dict(preset="pendulum", n_step=3, total_steps=262, num_seeds=2),
    # DDPG on the same preset.
    "pendulum-ddpg": dict(preset="pendulum", algo="ddpg", total_steps=262),
    # OU warm-up for the first episode, observation scale, termination with absorbing transitions.
    "mountaincar-dmlac": dict(preset="mountaincar", total_steps=106, learning_starts=100),
}


def fingerprint(name: str) -> dict:
    spec = dict(RUNS[name])
    r = train(Config.preset(spec.pop("preset"), progress=False, **spec))
    return {
        "warmup_rewards_sum": [float(x) for x in r.rewards[:, : r.config.learning_starts].sum(1)],
        "cumulative_reward": [float(x) for x in r.cumulative_rewards[:, -1]],
        "abs_param_sum": [float(sum(np.abs(np.asarray(leaf[i], np.float64)).sum()
                                    for leaf in jax.tree.leaves(r.agent)))
                          for i in range(r.config.num_seeds)],
        "episodes": [len(e) for e in r.episode_returns],
    }


# The vector ISA XLA may use for the guarded runs, where the CPU has a choice (x86).
PINNED_ISA = "SSE4_2" if platform.machine().lower() in ("x86_64", "amd64") else None


def pinned_fingerprint(name: str) -> dict:
    """``fingerprint(name)`` computed in a fresh process whose XLA emits ``PINNED_ISA`` code
    (XLA reads its flags once, at start-up, so the process that runs the tests cannot)."""
    env = dict(os.environ)
    if PINNED_ISA is not None:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_cpu_max_isa={PINNED_ISA}").strip()
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--fingerprint", name],
                         env=env, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"the fingerprint run of {name} failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_pinned_isa_has_no_fused_multiply_add():
    """A process given the pinned flag rounds ``a*b + c`` twice, as numpy does, on all 4,096
    entries (fused, a quarter of them would round otherwise), so the flag reaches XLA."""
    if PINNED_ISA is None:
        pytest.skip("no ISA choice on this architecture")
    code = ("import numpy as np, jax\n"
            "a, b, c = np.random.default_rng(0).standard_normal((3, 4096)).astype(np.float32)\n"
            "got = np.asarray(jax.jit(lambda a, b, c: a * b + c)(a, b, c))\n"
            "print(int((got == (a * b) + c).sum()), int((got == (a.astype(np.float64) * b + c)"
            ".astype(np.float32)).sum()))")
    env = {**os.environ, "XLA_FLAGS": f"--xla_cpu_max_isa={PINNED_ISA}"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    twice, fused = map(int, out.stdout.split())
    assert twice == 4096
    assert fused < 4096  # the inputs tell the two roundings apart


def mismatch(got: dict, expected: dict) -> str | None:
    """Why ``got`` differs from the stored fingerprint ``expected`` (None when it matches)."""
    if got["episodes"] != expected["episodes"]:
        return f"episodes {got['episodes']} != {expected['episodes']}"
    for key, rtol in (("warmup_rewards_sum", 1e-6), ("cumulative_reward", 1e-5), ("abs_param_sum", 1e-5)):
        if not np.allclose(got[key], expected[key], rtol=rtol, atol=0.0):
            return f"{key} {got[key]} != {expected[key]} (rtol {rtol})"
    return None


def this_cpu() -> str:
    """The CPU's model name and the machine, to label a stored fingerprint."""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        model = ""
    return f"{model or platform.processor() or 'unknown CPU'} ({platform.machine()})"


def test_a_fingerprint_matches_only_within_the_tolerances():
    stored = {"episodes": [0], "warmup_rewards_sum": [-2.0], "cumulative_reward": [-3.0], "abs_param_sum": [1e4]}
    assert mismatch(dict(stored), stored) is None
    assert mismatch({**stored, "abs_param_sum": [1e4 * (1 + 5e-6)]}, stored) is None
    assert "abs_param_sum" in mismatch({**stored, "abs_param_sum": [1e4 * (1 + 2e-5)]}, stored)
    assert "episodes" in mismatch({**stored, "episodes": [1]}, stored)
    assert "warmup_rewards_sum" in mismatch({**stored, "warmup_rewards_sum": [-2.0 * (1 + 2e-6)]}, stored)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_thesis_preset_gives_the_stored_numbers(name):
    with open(DATA) as f:
        stored = json.load(f)[name]
    got = pinned_fingerprint(name)
    why = [mismatch(got, expected) for expected in stored]
    assert None in why, f"{name} matches none of the stored CPUs' fingerprints:\n" + "\n".join(
        f"  {expected.get('cpu', '?')}: {w}" for expected, w in zip(stored, why))


if __name__ == "__main__" and "--fingerprint" in sys.argv:
    print(json.dumps(fingerprint(sys.argv[sys.argv.index("--fingerprint") + 1])))
elif __name__ == "__main__" and ("--write" in sys.argv or "--add-this-cpu" in sys.argv):
    if "--write" in sys.argv:
        values = {}
    else:
        with open(DATA) as f:
            values = json.load(f)
    for name in sorted(RUNS):
        got = {"cpu": this_cpu(), **pinned_fingerprint(name)}
        if all(mismatch(got, expected) is not None for expected in values.get(name, [])):
            values.setdefault(name, []).append(got)
    with open(DATA, "w") as f:
        json.dump(values, f, indent=1)
    print(json.dumps(values, indent=1))
