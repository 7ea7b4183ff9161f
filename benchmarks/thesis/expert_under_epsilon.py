#!/usr/bin/env python
"""How much cumulative reward does the Pendulum preset's exploration schedule cost by itself?

A hand-written expert controller (energy-pumping swing-up, PD balance near the top; no learning)
acts on the library's continuing Pendulum port through the preset's own exploration (the
library's ``Exploration``): uniform random actions before step 256, then with probability
``eps_t = ((T - t) / T)^4`` (T = 2,500) a uniform action in [-2, 2], otherwise the expert's. That is the best a learner can do under the thesis' exploration, up to how
good the expert is, so it bounds every agent's cumulative reward on the thesis' Pendulum protocol.
Also printed: the expert without exploration, and uniform random actions throughout. With
``--preset pendulum-episodic`` (T = 4,000; an episode ends once the pendulum has been held up for
100 steps, then the env resets) it also prints the step at which the first episode ends.

    python benchmarks/thesis/expert_under_epsilon.py --seeds 100 \
        --runs docs/results/pendulum/dmlac-1step-uniform docs/results/pendulum/ddpg
    python benchmarks/thesis/expert_under_epsilon.py --seeds 100 --preset pendulum-episodic
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax import Config
from dmlac_jax.envs import make_env
from dmlac_jax.envs.pendulum import angle_normalize
from dmlac_jax.results_io import load_run
from dmlac_jax.training.setup import build_exploration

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


def _pendulum_state(env_state):
    """The innermost ``PendulumState`` of a (wrapped) Pendulum env state."""
    while hasattr(env_state, "inner"):
        env_state = env_state.inner
    return env_state


def rollouts(mode: str, config: Config, seeds: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``[seeds, config.total_steps]`` cumulative rewards and ``[seeds]`` steps to the first
    episode's end (-1: none) on ``config.env``. ``mode``: "expert" (no exploration), "random"
    (uniform actions throughout) or "expert+epsilon": the expert as the greedy action of the
    library's own exploration for ``config`` (``train.build_exploration``: uniform random actions
    before ``learning_starts``, then the epsilon-greedy schedule). A terminated episode resets the env."""
    env = make_env(config.env)
    low, high = env.spec.action_low, env.spec.action_high
    explore = build_exploration(config, low, high)

    def one(key):
        k_reset, k_run = jax.random.split(key)
        env_state, _ = env.reset(k_reset)

        def body(carry, inp):
            env_state, explore_state, total, first_end = carry
            t, k = inp
            k_explore, k_uniform, k_env, k_reset = jax.random.split(k, 4)
            pendulum = _pendulum_state(env_state)
            expert = expert_action(pendulum.th, pendulum.thdot)[None]
            if mode == "random":
                action = jax.random.uniform(k_uniform, (1,), jnp.float32, -MAX_TORQUE, MAX_TORQUE)
            elif mode == "expert":
                action = expert
            else:
                action, explore_state = explore.select(explore_state, k_explore, expert, t)
            env_state, ts = env.step(env_state, action, k_env)
            total = total + ts.reward
            first_end = jnp.where((first_end < 0) & ts.terminated, t + 1, first_end)
            fresh, _ = env.reset(k_reset)
            env_state = jax.tree.map(lambda new, old: jnp.where(ts.terminated, new, old), fresh, env_state)
            explore_state = explore.reset(explore_state, ts.terminated)
            return (env_state, explore_state, total, first_end), total

        steps = config.total_steps
        init = (env_state, explore.init(), jnp.float32(0.0), jnp.int32(-1))
        (_, _, _, first_end), totals = jax.lax.scan(body, init, (jnp.arange(steps), jax.random.split(k_run, steps)))
        return totals, first_end

    keys = jax.random.split(jax.random.PRNGKey(seed), seeds)
    totals, first_end = jax.jit(jax.vmap(one))(keys)
    return np.asarray(totals), np.asarray(first_end)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", choices=("pendulum", "pendulum-episodic"), default="pendulum")
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--steps", type=int, default=None, help="default: the preset's length")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", nargs="*", default=[], metavar="RUN_DIR",
                    help="training run directories (save_run's) to print beside the expert, e.g. "
                         "docs/results/pendulum/ddpg")
    args = ap.parse_args(argv)
    c = Config.preset(args.preset)
    c = c.replace(total_steps=args.steps or c.total_steps)
    steps, horizon, degree = c.total_steps, c.schedule_horizon, c.epsilon_degree
    print(f"{args.preset}, {args.seeds} seeds x {steps} steps; random actions for t < {c.learning_starts}, "
          f"then epsilon = ((T - t) / T)^{degree:g}, T = {horizon}")
    checkpoints = [s for s in range(500, steps, 500)] + [steps]
    print("cumulative reward, mean over seeds, at step " + ", ".join(f"{s:,}" for s in checkpoints))
    for mode in ("expert", "expert+epsilon", "random"):
        totals, first_end = rollouts(mode, c, args.seeds, args.seed)
        cells = [f"{totals[:, s - 1].mean():,.0f}" for s in checkpoints]
        final = totals[:, -1]
        line = f"  {mode:15s} " + "  ".join(cells) + f"   (final min {final.min():,.0f}, max {final.max():,.0f})"
        if args.preset == "pendulum-episodic":
            ended = first_end[first_end > 0]
            line += (f"; first episode ended in {len(ended)}/{args.seeds} seeds"
                     + (f", median step {np.median(ended):,.0f} (min {ended.min():,}, max {ended.max():,})" if len(ended) else ""))
        print(line)
    for run_dir in args.runs:
        # The checkpoints are on the run's compact curve (every 10th step); the step at which the
        # pendulum is held up needs the per-step rewards (rewards.csv.gz, kept out of git).
        run = load_run(run_dir)
        cells = [f"{run.cumulative_at(s).mean():,.0f}" for s in checkpoints]
        held = (", ".join(str(x) for x in held_up_step(run.cumulative_rewards[:, :steps])) if run.has_steps
                else "unknown (no per-step rewards in the run directory)")
        print(f"  {run.label} ({run_dir}, {run.num_seeds} seeds) " + "  ".join(cells) + "; held up from step " + held)
    return 0


def held_up_step(cumulative: np.ndarray, window: int = 100, threshold: float = -0.1) -> list[int]:
    """Per seed, the first step at which the mean reward of the last ``window`` steps is above
    ``threshold`` (the episodic task's criterion), from ``[seeds, steps]`` cumulative rewards; -1: never."""
    padded = np.concatenate([np.zeros((cumulative.shape[0], 1)), cumulative], axis=1)
    window_mean = (padded[:, window:] - padded[:, :-window]) / window  # steps window .. T
    return [int(np.argmax(row > threshold)) + window if np.any(row > threshold) else -1 for row in window_mean]


if __name__ == "__main__":
    raise SystemExit(main())
