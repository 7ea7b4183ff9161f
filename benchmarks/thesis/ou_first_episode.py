#!/usr/bin/env python
"""How long does MountainCarContinuous take to reach the goal under the MountainCar preset's OU
warm-up actions alone (theta 0.15, sigma 0.2, dt 1, from mu = 0), i.e. how long is the first
episode of the thesis' protocol ("OU noise for one episode", section 6.2.2)? Pure JAX: the
library's own MountainCar port and the preset's exploration, ``--seeds`` independent chains.

    python benchmarks/thesis/ou_first_episode.py --seeds 30 --steps 20000
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax import Config
from dmlac_jax.envs import make_env
from dmlac_jax.training.setup import build_exploration


def first_goal_steps(seeds: int, steps: int, seed: int = 0) -> np.ndarray:
    """Steps until the first termination per seed (-1 if none within ``steps``), acting through
    the MountainCar preset's own exploration (``train.build_exploration``: OU actions until the
    first episode ends)."""
    c = Config.preset("mountaincar")
    env = make_env("mountaincar")
    explore = build_exploration(c, env.spec.action_low, env.spec.action_high)
    no_policy = jnp.zeros(env.spec.action_low.shape, jnp.float32)  # never used before the goal

    def one(key):
        k_reset, k_run = jax.random.split(key)
        env_state, _ = env.reset(k_reset)

        def body(carry, inp):
            env_state, explore_state, done_at = carry
            t, k = inp
            k_explore, k_env = jax.random.split(k)
            action, explore_state = explore.select(explore_state, k_explore, no_policy, t)
            env_state, ts = env.step(env_state, action, k_env)
            done_at = jnp.where((done_at < 0) & ts.terminated, t + 1, done_at)
            return (env_state, explore.reset(explore_state, ts.terminated), done_at), None

        init = (env_state, explore.init(), jnp.int32(-1))
        (_, _, done_at), _ = jax.lax.scan(body, init, (jnp.arange(steps), jax.random.split(k_run, steps)))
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
              f"within 8,000: {(reached <= 8000).sum()}, within Gymnasium's 999-step episode limit: "
              f"{(reached <= 999).sum()} ({(reached <= 999).sum() / args.seeds:.1%} of the seeds)")
    print("per seed:", steps.tolist())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
