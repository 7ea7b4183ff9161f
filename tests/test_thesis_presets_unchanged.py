"""The thesis presets keep giving the same numbers: short runs of the presets (their network
sizes, replay, exploration and schedules; only ``total_steps`` shortened to the warm-up and six
steps of U = 10 updates) against figures stored in ``tests/data/thesis_presets.json``. A change
that alters what a preset computes (an option that is not off by default, a reordered random
draw, another loss) moves these figures by far more than the tolerance, which only absorbs float
rounding of another CPU's vector units: the runs stop after 60 updates because longer ones
amplify that rounding through the replay's draws (after 140 updates two x86 CPUs differed by up to 0.8%
in the parameters while 256- and 512-bit vectors on one CPU agree to 1e-8).

Regenerate the file only for an intended change of the presets' numbers:
``python tests/test_thesis_presets_unchanged.py --write``."""

import json
import os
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


@pytest.mark.parametrize("name", sorted(RUNS))
def test_thesis_preset_gives_the_stored_numbers(name):
    with open(DATA) as f:
        expected = json.load(f)[name]
    got = fingerprint(name)
    assert got["episodes"] == expected["episodes"]
    np.testing.assert_allclose(got["warmup_rewards_sum"], expected["warmup_rewards_sum"], rtol=1e-6)
    np.testing.assert_allclose(got["cumulative_reward"], expected["cumulative_reward"], rtol=1e-5)
    np.testing.assert_allclose(got["abs_param_sum"], expected["abs_param_sum"], rtol=1e-5)


if __name__ == "__main__" and "--write" in sys.argv:
    values = {name: fingerprint(name) for name in sorted(RUNS)}
    with open(DATA, "w") as f:
        json.dump(values, f, indent=1)
    print(json.dumps(values, indent=1))
