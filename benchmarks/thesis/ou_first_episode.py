#!/usr/bin/env python
"""How long does MountainCarContinuous take to reach the goal under the MountainCar preset's OU
warm-up actions alone (theta 0.15, sigma 0.2, dt 1, from mu = 0), i.e. how long is the first
episode of the thesis' protocol ("OU noise for one episode", section 6.2.2)? Pure JAX: the
library's own MountainCar port and OU step, ``--seeds`` independent chains.

    python benchmarks/thesis/ou_first_episode.py --seeds 30 --steps 20000
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax import Config
from dmlac_jax.envs import make_env
from dmlac_jax.exploration import ou_step


def first_goal_steps(seeds: int, steps: int, seed: int = 0) -> np.ndarray:
    """Steps until the first termination per seed (-1 if none within ``steps``)."""
    c = Config.preset("mountaincar")
    env = make_env("mountaincar")

    def one(key):
        k_reset, k_run = jax.random.split(key)
        env_state, _ = env.reset(k_reset)

        def body(carry, k):
            env_state, ou, done_at, t = carry
            k_ou, k_env = jax.random.split(k)
            ou = ou_step(ou, k_ou, c.ou_theta, c.ou_sigma, 0.0, 1.0)
            env_state, ts = env.step(env_state, jnp.clip(ou, -1.0, 1.0), k_env)
            done_at = jnp.where((done_at < 0) & ts.terminated, t + 1, done_at)
            return (env_state, ou, done_at, t + 1), None

        init = (env_state, jnp.zeros((1,), jnp.float32), jnp.int32(-1), jnp.int32(0))
        (_, _, done_at, _), _ = jax.lax.scan(body, init, jax.random.split(k_run, steps))
        return done_at

    keys = jax.random.split(jax.random.PRNGKey(seed), seeds)
    return np.asarray(jax.jit(jax.vmap(one))(keys))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    steps = first_goal_steps(args.seeds, args.steps, args.seed)
    reached = steps[steps > 0]
    print(f"OU actions alone, {args.seeds} seeds: {len(reached)} reached the goal within {args.steps} steps")
    if len(reached):
        print(f"steps to the goal: median {np.median(reached):.0f}, min {reached.min()}, max {reached.max()}, "
              f"within 8,000: {(reached <= 8000).sum()}")
    print("per seed:", steps.tolist())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
