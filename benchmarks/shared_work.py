#!/usr/bin/env python
"""Does one DMLAC update evaluate a network twice on the same inputs?

Within an update the policy loss (eq. 4.8) and the value targets (eqs. 4.9-4.10) both run the
freshly updated transition and reward models on the same start states, with different actions
(the online policy's and the target policy's). With state-action embedding the models' state
branches therefore see the same parameters and the same states in both. This script compiles the
two parts apart and together at the thesis Pendulum sizes and counts the matrix products in
XLA's optimised HLO: if the together count is below the sum of the parts, XLA computes the shared
products once (common-subexpression elimination), so the library need not share them by hand.

    python benchmarks/shared_work.py
"""

from __future__ import annotations

import argparse
import re

import jax
import jax.numpy as jnp

from dmlac_jax import Config, losses
from dmlac_jax.agents import make_agent


def dot_count(fn, *args) -> int:
    """Matrix products (``dot`` ops, fused or not) in the optimised HLO of ``jax.jit(fn)(*args)``."""
    return len(re.findall(r" dot\(", jax.jit(fn).lower(*args).compile().as_text()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch-size", type=int, default=256)
    args = ap.parse_args(argv)
    for n_step in (1, 5):
        c = Config.preset("pendulum", n_step=n_step, lam=0.5, batch_size=args.batch_size)
        agent = make_agent(c, 3, (-2.0,), (2.0,))  # Pendulum: obs [cos, sin, thdot], torque in [-2, 2]
        state = agent.init(jax.random.PRNGKey(0))
        apply = {k: net.apply for k, net in agent.networks.items()}
        nets = dict(policy_apply=apply["policy"], transition_apply=apply["transition"],
                    reward_apply=apply["reward"], value_apply=apply["value"])
        obs = jnp.zeros((c.batch_size, agent.obs_dim), jnp.float32)

        def policy_loss(s, o):
            return losses.dmlac_policy_loss(s.policy.params, s.transition.params, s.reward.params,
                                            s.value.params, o, c.discount, **nets)[0]

        def value_targets(s, o):
            return losses.dmlac_value_targets(s.policy.target_params, s.transition.params, s.reward.params,
                                              s.value.target_params, o, c.discount, c.lam, c.n_step, **nets)

        def both(s, o):
            return policy_loss(s, o), value_targets(s, o)

        p, t, b = dot_count(policy_loss, state, obs), dot_count(value_targets, state, obs), dot_count(both, state, obs)
        print(f"DMLAC n={n_step}, B={c.batch_size}: policy loss {p} dots, value targets {t}, both in one "
              f"program {b} ({p + t - b} computed once for both)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
