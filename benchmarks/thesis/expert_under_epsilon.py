#!/usr/bin/env python
"""How much cumulative reward does the Pendulum preset's exploration schedule cost by itself?

A hand-written expert controller (energy-pumping swing-up, PD balance near the top; no learning)
acts on the library's continuing Pendulum port under the preset's epsilon-greedy schedule: with
probability ``eps_t = ((T - t) / T)^4`` (T = 2,500) the executed action is uniform in [-2, 2],
otherwise the expert's. That is the best a learner can do under the thesis' exploration, up to how
good the expert is, so it bounds every agent's cumulative reward on the thesis' Pendulum protocol.
Also printed: the expert without exploration, and uniform random actions throughout.

    python benchmarks/thesis/expert_under_epsilon.py --seeds 100
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax import Config
from dmlac_jax.envs import make_env
from dmlac_jax.envs.pendulum import angle_normalize
from dmlac_jax.exploration import polynomial_epsilon

MAX_TORQUE = 2.0
GRAVITY_TERM = 15.0  # 3 g / (2 l) of Pendulum-v1: thdot' = 15 sin th + 3 u


def expert_action(th: jax.Array, thdot: jax.Array) -> jax.Array:
    """PD balance within 0.6 rad of upright; elsewhere pump the energy
    ``E = thdot^2 / 2 + 15 (cos th - 1)`` (0 upright at rest) towards 0, since ``dE/dt = 3 u thdot``."""
    angle = angle_normalize(th)
    energy = 0.5 * thdot**2 + GRAVITY_TERM * (jnp.cos(th) - 1.0)
    pump = jnp.clip(-2.0 * energy * thdot, -MAX_TORQUE, MAX_TORQUE)
    # Pump hard from rest at the bottom, where thdot = 0 would give no torque.
    pump = jnp.where(jnp.abs(thdot) < 1e-3, MAX_TORQUE, pump)
    balance = jnp.clip(-(10.0 * angle + 2.0 * thdot), -MAX_TORQUE, MAX_TORQUE)
    return jnp.where(jnp.abs(angle) < 0.6, balance, pump)


def cumulative_rewards(mode: str, seeds: int, steps: int, horizon: int, degree: float, seed: int = 0) -> np.ndarray:
    """``[seeds, steps]`` cumulative rewards; ``mode`` is "expert", "expert+epsilon" or "random"."""
    env = make_env("pendulum")

    def one(key):
        k_reset, k_run = jax.random.split(key)
        env_state, _ = env.reset(k_reset)

        def body(carry, inp):
            env_state, total = carry
            t, k = inp
            k_coin, k_uniform, k_env = jax.random.split(k, 3)
            uniform = jax.random.uniform(k_uniform, (), jnp.float32, -MAX_TORQUE, MAX_TORQUE)
            expert = expert_action(env_state.th, env_state.thdot)
            if mode == "random":
                action = uniform
            elif mode == "expert":
                action = expert
            else:
                explore = jax.random.uniform(k_coin) < polynomial_epsilon(t, horizon, degree)
                action = jnp.where(explore, uniform, expert)
            env_state, ts = env.step(env_state, action[None], k_env)
            total = total + ts.reward
            return (env_state, total), total

        ts_ = jnp.arange(steps)
        _, totals = jax.lax.scan(body, (env_state, jnp.float32(0.0)), (ts_, jax.random.split(k_run, steps)))
        return totals

    keys = jax.random.split(jax.random.PRNGKey(seed), seeds)
    return np.asarray(jax.jit(jax.vmap(one))(keys))


def main(argv=None) -> int:
    c = Config.preset("pendulum")
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--steps", type=int, default=c.total_steps)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    horizon, degree = c.schedule_horizon, c.epsilon_degree
    print(f"Pendulum, {args.seeds} seeds x {args.steps} steps; epsilon = ((T - t) / T)^{degree:g}, T = {horizon}")
    checkpoints = [s for s in (500, 1000, 1500, 2000) if s < args.steps] + [args.steps]
    print("cumulative reward, mean over seeds [min, max], at step " + ", ".join(f"{s:,}" for s in checkpoints))
    for mode in ("expert", "expert+epsilon", "random"):
        totals = cumulative_rewards(mode, args.seeds, args.steps, horizon, degree, args.seed)
        cells = [f"{totals[:, s - 1].mean():,.0f}" for s in checkpoints]
        final = totals[:, -1]
        print(f"  {mode:15s} " + "  ".join(cells) + f"   (final min {final.min():,.0f}, max {final.max():,.0f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
