#!/usr/bin/env python
"""What a near-optimal controller scores on the standard protocol's own `Pendulum-v1` evaluation
episodes: the ceiling of the task's IQM target at each evaluation.

Usage::

    python benchmarks/standard/pendulum_optimal.py [--grid 720x641] [--actions 41] [--lookahead 401]
                                                   [--steps 1000,2000,...] [--out docs/standard/pendulum-v1/optimal.json]

Finite-horizon dynamic programming on Gymnasium's `Pendulum-v1` dynamics (g = 10, dt = 0.05, speed
clipped to [-8, 8], torque to [-2, 2], reward ``-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)``, 200
steps): values ``V_t`` for ``t = 200, ..., 0`` on a periodic theta by theta_dot grid (``--grid``),
bilinear interpolation, the best of ``--actions`` torques per state,

    V_t(s) = max_u [ r(s, u) + V_{t+1}(f(s, u)) ],    V_200 = 0.

The controller then plays the real Gymnasium env with the greedy torque of a one-step lookahead
over ``--lookahead`` torques on the env's exact state. It meets the protocol's episodes: at
evaluation step ``t`` seed ``i`` of a group meets env seed 10,000 + t + i and its next episodes
(the protocol's ``eval_episodes``); the controller plays sets ``i = 0 .. --sets - 1``. The IQM
over those sets (rliable) is what the start states of that evaluation give a controller close to
optimal; the DP's own values at the start states are the grid's estimate of the optimal returns
(an estimate, not a bound: interpolation errs both ways), and a finer grid agreeing tells how
close it is. ``dynamics`` is written out here, not imported from ``dmlac_jax.envs``, so that it
is checked against Gymnasium's own step on its own (``tests/test_standard_benchmark.py``).
Prints a line per evaluation and writes ``--out``; with ``--compare``, the stored runs' IQMs beside
it and each seed's gap to the controller on its own episode set; with ``--final-episodes``, the
stored final policies (from their checkpoints) and the controller on the same episodes.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(os.path.dirname(_HERE))
DEFAULT_OUT = os.path.join(_ROOT, "docs", "standard", "pendulum-v1", "optimal.json")

sys.path[:0] = [_HERE, os.path.dirname(_HERE)]  # this folder's scripts and benchmarks/_common.py
import _common  # noqa: E402
from _siblings import load as sibling  # noqa: E402

MAX_SPEED, MAX_TORQUE, DT, G, EPISODE = 8.0, 2.0, 0.05, 10.0, 200


def angle_normalize(theta):
    """Angles in [-pi, pi), as Gymnasium's Pendulum."""
    return ((theta + np.pi) % (2 * np.pi)) - np.pi


def dynamics(xp, theta, speed, u):
    """``(reward, theta', speed')`` of Gymnasium's `Pendulum-v1` step (m = l = 1) in array module
    ``xp``; broadcasts."""
    reward = -(angle_normalize(theta) ** 2 + 0.1 * speed ** 2 + 0.001 * u ** 2)
    new_speed = xp.clip(speed + (3 * G / 2 * xp.sin(theta) + 3.0 * u) * DT, -MAX_SPEED, MAX_SPEED)
    return reward, theta + new_speed * DT, new_speed


class Grid:
    """A periodic ``n_theta`` grid on [-pi, pi) by an ``n_speed`` grid on [-8, 8] (endpoints on it)."""

    def __init__(self, n_theta: int, n_speed: int):
        if n_theta < 4 or n_speed < 3:
            raise ValueError(f"the grid needs at least 4 x 3 points, got {n_theta} x {n_speed}")
        self.n_theta, self.n_speed = n_theta, n_speed
        self.h_theta, self.h_speed = 2 * np.pi / n_theta, 2 * MAX_SPEED / (n_speed - 1)
        self.theta = -np.pi + self.h_theta * np.arange(n_theta)
        self.speed = -MAX_SPEED + self.h_speed * np.arange(n_speed)

    def interp(self, values, theta, speed):
        """Bilinear interpolation of ``values [n_theta, n_speed]`` at ``theta``, ``speed`` (any
        shape; theta wraps around, speed is clipped to [-8, 8]). jax.numpy."""
        import jax.numpy as jnp

        x = (angle_normalize(theta) + np.pi) / self.h_theta
        y = jnp.clip((speed + MAX_SPEED) / self.h_speed, 0.0, self.n_speed - 1)
        i0 = jnp.floor(x).astype(jnp.int32)
        j0 = jnp.minimum(jnp.floor(y).astype(jnp.int32), self.n_speed - 2)  # speed 8: the top cell, fy = 1
        fx, fy = x - i0, y - j0
        i0, i1 = i0 % self.n_theta, (i0 + 1) % self.n_theta
        j1 = j0 + 1
        return ((1 - fx) * (1 - fy) * values[i0, j0] + fx * (1 - fy) * values[i1, j0]
                + (1 - fx) * fy * values[i0, j1] + fx * fy * values[i1, j1])


def bellman_backup(grid: Grid, n_actions: int, discount: float = 1.0):
    """``backup(v_next [n_theta, n_speed]) -> v``: ``v(s) = max_u [r(s, u) + discount
    v_next(f(s, u))]`` on the grid's nodes over ``n_actions`` torques spanning [-2, 2] (a
    ``lax.scan`` over the torques)."""
    import jax
    import jax.numpy as jnp

    theta, speed = jnp.meshgrid(jnp.asarray(grid.theta, jnp.float32), jnp.asarray(grid.speed, jnp.float32),
                                indexing="ij")
    torques = jnp.linspace(-MAX_TORQUE, MAX_TORQUE, n_actions)

    def backup(v_next):
        def one_torque(best, u):
            r, th2, sp2 = dynamics(jnp, theta, speed, u)
            return jnp.maximum(best, r + discount * grid.interp(v_next, th2, sp2)), None

        return jax.lax.scan(one_torque, jnp.full_like(v_next, -jnp.inf), torques)[0]

    return backup


def solve(grid: Grid, n_actions: int) -> np.ndarray:
    """``[EPISODE + 1, n_theta, n_speed]``: ``V_t`` on the grid for ``t = 0, ..., 200``
    (``V_200 = 0``; the jitted backward recursion by ``lax.scan``, float32)."""
    import jax
    import jax.numpy as jnp

    backup = bellman_backup(grid, n_actions)

    def step(v_next, _):
        v = backup(v_next)
        return v, v

    _, values = jax.jit(lambda v: jax.lax.scan(step, v, None, length=EPISODE))(
        jnp.zeros((grid.n_theta, grid.n_speed), jnp.float32))  # values[k] = V_{199 - k}
    return np.concatenate([np.asarray(values)[::-1], np.zeros((1, grid.n_theta, grid.n_speed), np.float32)])


def solve_discounted(grid: Grid, n_actions: int, discount: float, iterations: int) -> np.ndarray:
    """``[1, n_theta, n_speed]``: the stationary value of the discounted infinite-horizon task,
    ``V(s) = max_u [ r(s, u) + discount V(f(s, u)) ]``, by ``iterations`` jitted value iterations
    from ``V = 0`` (what an agent with that discount and bootstrapped truncations optimises)."""
    import jax
    import jax.numpy as jnp

    backup = bellman_backup(grid, n_actions, discount)
    v = jax.jit(lambda v: jax.lax.fori_loop(0, iterations, lambda _, v: backup(v), v))(
        jnp.zeros((grid.n_theta, grid.n_speed), jnp.float32))
    return np.asarray(v)[None]


def controller(grid: Grid, values: np.ndarray, n_lookahead: int, discount: float = 1.0):
    """``act(t, theta [n], speed [n]) -> u [n]``: the torque maximising ``r + discount V_{t+1}(f(s, u))``
    over ``n_lookahead`` torques (``values [EPISODE + 1, ...]``, or ``[1, ...]``: one stationary value)."""
    import jax
    import jax.numpy as jnp

    torques = jnp.linspace(-MAX_TORQUE, MAX_TORQUE, n_lookahead)
    table = jnp.asarray(values)

    @jax.jit
    def act(t, theta, speed):
        r, th2, sp2 = dynamics(jnp, theta[:, None], speed[:, None], torques[None])
        q = r + discount * grid.interp(table[jnp.minimum(t + 1, len(table) - 1)], th2, sp2)
        return torques[jnp.argmax(q, axis=1)]

    return lambda t, theta, speed: np.asarray(act(t, jnp.asarray(theta, jnp.float32), jnp.asarray(speed, jnp.float32)))


def play(act, seeds: list[int], episodes: int, values_at_start=None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(returns [sets, episodes], dp_values [sets, episodes] or None)``: the controller on the
    real Gymnasium env, env ``i`` seeded ``seeds[i]`` at its first reset (as the protocol's
    evaluation), the envs in lockstep; and ``values_at_start(theta, speed)`` (the DP's ``V_0``)
    at every episode's start state, where given."""
    import gymnasium as gym

    envs = [gym.make("Pendulum-v1") for _ in seeds]
    returns = np.zeros((len(seeds), episodes))
    predicted = None if values_at_start is None else np.zeros((len(seeds), episodes))
    for e in range(episodes):
        for i, env in enumerate(envs):
            env.reset(seed=seeds[i]) if e == 0 else env.reset()
        state = np.array([env.unwrapped.state for env in envs], np.float64)
        if predicted is not None:
            predicted[:, e] = values_at_start(state[:, 0], state[:, 1])
        for t in range(EPISODE):
            u = act(t, state[:, 0], state[:, 1])
            for i, env in enumerate(envs):
                _, r, terminated, truncated, _ = env.step(np.array([u[i]], np.float32))
                returns[i, e] += r
                assert not terminated and truncated == (t == EPISODE - 1)
            state = np.array([env.unwrapped.state for env in envs], np.float64)
    for env in envs:
        env.close()
    return returns, predicted


def stored_runs(task_dir: str) -> dict[str, dict]:
    """``{algo: {"offsets": [n], "returns": {step: [n]}}}`` over every stored group of seeds under
    ``task_dir`` (read by ``report.load_task``): each seed's place in its group (the episode set it
    met: env seed 10,000 + t + offset) and its evaluation returns."""
    out = {}
    report = sibling("report")
    for algo, run in report.load_task(task_dir).items():
        place = report.seed_places(run)
        out[algo] = {"offsets": [place[seed] for seed in run["seeds"]],
                     "returns": {str(step): run["returns"][:, k] for k, step in enumerate(run["step"])}}
    return out


def final_policy_gaps(task_dir: str, algo: str, act, episodes: int) -> np.ndarray:
    """``[seeds, episodes]``: the controller's return minus each stored final policy's of ``algo``
    on the same episodes (seed ``i``'s policy and the controller both on env seed 900,000 + i)."""
    spread = sibling("spread")
    from dmlac_jax.config import eval_env_id
    from dmlac_jax.evaluation import episode_returns

    gaps = []
    for r in spread.finished_results(task_dir, algo):
        n = r.config.num_seeds
        learned = episode_returns(r.config, r.agent, r.obs_dim, r.action_low, eval_env_id(r.config), episodes,
                                  seed=spread.SPREAD_SEED)
        best, _ = play(act, [spread.SPREAD_SEED + i for i in range(n)], episodes)
        gaps.append(best - learned)
    return np.concatenate(gaps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", default="720x641", help="theta points x theta_dot points")
    ap.add_argument("--actions", type=int, default=41, help="torques per state in the DP")
    ap.add_argument("--lookahead", type=int, default=401, help="torques in the controller's lookahead")
    ap.add_argument("--steps", default=",".join(str(1000 * k) for k in range(1, 11)))
    ap.add_argument("--sets", type=int, default=10, help="seeds of a group: episode sets per evaluation")
    ap.add_argument("--episodes", type=int, default=10, help="episodes per set (the protocol's eval_episodes)")
    ap.add_argument("--discount", type=float, default=1.0,
                    help="below 1: the controller optimal for that discount (stationary value iteration)")
    ap.add_argument("--iterations", type=int, default=2000, help="value iterations with --discount below 1")
    ap.add_argument("--target", type=float, default=-155.0)
    ap.add_argument("--compare", default=os.path.dirname(DEFAULT_OUT),
                    help="a task directory of run.py whose stored IQMs are printed beside ('' for none)")
    ap.add_argument("--final-episodes", type=int, default=0,
                    help="with --compare: every stored final policy against the controller on this many episodes")
    ap.add_argument("--out", default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    sys.path.insert(0, _ROOT)
    from rliable import metrics

    from dmlac_jax.training.recorder import EVAL_SEED_BASE

    try:
        n_theta, n_speed = (int(x) for x in args.grid.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--grid must read like 720x641, got {args.grid!r}") from None
    grid = Grid(n_theta, n_speed)
    start = time.perf_counter()
    if not 0.0 < args.discount <= 1.0:
        raise SystemExit(f"--discount must lie in (0, 1], got {args.discount}")
    values = (solve(grid, args.actions) if args.discount == 1.0
              else solve_discounted(grid, args.actions, args.discount, args.iterations))
    solve_seconds = time.perf_counter() - start
    act = controller(grid, values, args.lookahead, args.discount)
    # The DP's V_0 estimates the optimal return only for the undiscounted 200-step task.
    v0 = (lambda th, sp: np.asarray(grid.interp(values[0], th, sp))) if args.discount == 1.0 else None
    compare = stored_runs(args.compare) if args.compare else {}
    for algo, run in compare.items():
        if max(run["offsets"]) >= args.sets:
            raise SystemExit(f"{algo}'s seeds met episode sets up to place {max(run['offsets'])}, "
                             f"beyond --sets {args.sets}")
    summary = {"grid": [n_theta, n_speed], "actions": args.actions, "lookahead": args.lookahead,
               "discount": args.discount,
               "sets": args.sets, "episodes": args.episodes, "target": args.target,
               "solve_seconds": round(solve_seconds, 1), "evaluations": {},
               "command": _common.command_line("benchmarks/standard/pendulum_optimal.py", argv)}
    all_returns = []
    for step in (int(s) for s in args.steps.split(",")):
        returns, predicted = play(act, [EVAL_SEED_BASE + step + i for i in range(args.sets)], args.episodes, v0)
        all_returns.append(returns)
        iqm = float(metrics.aggregate_iqm(returns.mean(axis=1)[:, None]))
        row = {"iqm": round(iqm, 2), "per_set_mean": returns.mean(axis=1).round(2).tolist(),
               "per_episode": returns.round(2).tolist(),
               "dp_value_iqm": (None if predicted is None else
                                round(float(metrics.aggregate_iqm(predicted.mean(axis=1)[:, None])), 2)),
               "stored_iqm": {}, "stored_gap_per_seed": {}}
        for algo, run in compare.items():
            if str(step) in run["returns"]:
                stored = run["returns"][str(step)]
                row["stored_iqm"][algo] = round(float(metrics.aggregate_iqm(stored[:, None])), 2)
                row["stored_gap_per_seed"][algo] = (returns.mean(axis=1)[run["offsets"]] - stored).round(1).tolist()
        summary["evaluations"][str(step)] = row
        beside = ", ".join(f"{a} {v:.1f}" for a, v in row["stored_iqm"].items())
        dp = "" if row["dp_value_iqm"] is None else f" (DP values {row['dp_value_iqm']:.1f})"
        print(f"evaluation at {step}: controller IQM {iqm:.1f}{dp}, "
              f"{'meets' if iqm >= args.target else 'misses'} {args.target:g}" + (f"; stored runs: {beside}" if beside else ""),
              flush=True)
    if args.final_episodes and args.compare:
        summary["final_policies"] = {}
        for algo in compare:
            if not glob.glob(os.path.join(args.compare, algo, "seeds-*", "checkpoint")):
                continue  # a peer's groups: no checkpoint of this library to replay
            gaps = final_policy_gaps(args.compare, algo, act, args.final_episodes)
            q = np.percentile(gaps, [10, 25, 50, 75, 90, 99]).round(1).tolist()
            large = gaps > 20
            share = round(float(gaps[large].sum() / gaps.sum()), 3) if gaps.sum() > 0 else None
            summary["final_policies"][algo] = {
                "episodes_per_seed": args.final_episodes, "gap_per_seed": gaps.mean(axis=1).round(1).tolist(),
                "gap_mean": round(float(gaps.mean()), 2), "gap_quantiles_10_25_50_75_90_99": q,
                "share_of_episodes_gap_over_20": round(float(large.mean()), 3),
                "share_of_gap_from_them": share}
            print(f"{algo} final policies, {args.final_episodes} episodes per seed: the controller scores "
                  f"{gaps.mean():.1f} more per episode (quantiles 10-99%: {q}); {large.mean():.0%} of the "
                  f"episodes are more than 20 behind" + (f" and make {share:.0%} of the gap" if share else ""))
    every = np.concatenate(all_returns, axis=None)
    summary["episode_mean"], summary["episode_std"] = round(float(every.mean()), 2), round(float(every.std()), 2)
    print(f"all {every.size} episodes: mean {every.mean():.1f} (sd {every.std():.1f}); the DP took {solve_seconds:.1f} s")
    _common.write_json(args.out, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
