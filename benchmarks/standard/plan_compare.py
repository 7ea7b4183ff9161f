#!/usr/bin/env python
"""What acting by rollouts (``plan_horizon``) buys and costs: the same final policies of a finished
group of ``run.py``, on the same evaluation episodes, acting by the policy and by rollouts through
their own models at several horizons.

Usage::

    python benchmarks/standard/plan_compare.py GROUP_DIR [--horizons 0,10,30,50] [--holds 1,5]
                                               [--candidates 16] [--steps 2000,7000,10000] [--episodes 10]
                                               [--lanes N] [--exact-model | --members M] [--bounds]
                                               [--controller OPTIMAL_JSON] [--json OUT]

``GROUP_DIR`` is a ``<task>/mbac/seeds-*`` directory with its checkpoint. Seed ``i`` of the group
plays, at each of ``--steps``, the protocol's evaluation episodes of that step (its place ``p``
meets env seed 10,000 + t + p, as ``run.py``'s evaluation at step ``t``), once per horizon (0: the
policy acts) and hold (``plan_hold``, each up to its horizon; results keyed ``"H"`` for hold 1,
``"H-holdM"`` for the others). Prints, for each, the IQM over the seeds (rliable) and the mean at
every step, and the seconds the evaluations took (one ``evaluate_policy`` call per step, its compile
included); ``--json`` writes them.

``--exact-model`` (a ``pendulum-v1`` group only) steps the rollouts through Pendulum-v1's own
dynamics and reward (the pure-JAX port; every member the same world) in place of the learned
members, with the same policy, critics and candidates: what a perfect model would buy the planner.
Its results are keyed ``"exact-H"`` and ``"exact-H-holdM"``. ``--members M`` lets only the first
``M`` of the ensemble's members carry the rollouts (the planner's row ``k`` of ``K`` steps through
member ``k mod M``: the same work, fewer worlds); keyed ``"membersM-H..."``. ``--bounds`` sets
``plan_bounds`` (two of the candidates the action box's corners); keyed ``"bounds-H..."``.

``--controller`` takes a ``pendulum_optimal.py`` output holding the same steps (its ``--sets`` at
least the group's places): every episode's return is set beside the near-optimal controller's on
the same episode, and the episodes more than ``BEHIND`` behind it are listed (place, episode, gap)
with their share of the gap. The JSON keeps every episode's return (``per_episode``, ``[steps,
seeds, episodes]``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time

import numpy as np

BEHIND = 20.0  # an episode this far behind the controller is listed by --controller

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(os.path.dirname(_HERE))
sys.path.insert(0, os.path.dirname(_HERE))  # benchmarks/_common.py
import _common  # noqa: E402


def exact_pendulum_members() -> contextlib.AbstractContextManager:
    """A context in which every model member's mean prediction is Pendulum-v1's own step
    (``ModelEnsemble.member_step`` patched): next observation and reward from the pure-JAX port,
    the state recovered from the observation ``[cos th, sin th, thdot]``; continuation 1."""
    from unittest import mock

    import jax
    import jax.numpy as jnp

    from dmlac_jax.envs.pendulum import Pendulum, PendulumState
    from dmlac_jax.models import ModelEnsemble

    env = Pendulum()

    def one(obs, action):
        _, ts = env.step(PendulumState(jnp.arctan2(obs[1], obs[0]), obs[2]), action, None)
        return ts.obs, ts.reward

    def member_step(self, params, normalizer, obs, action):  # [K, N, S], [K, N, A]
        next_obs, reward = jax.vmap(jax.vmap(one))(obs, action)
        return next_obs, reward, jnp.ones_like(reward)

    return mock.patch.object(ModelEnsemble, "member_step", member_step)


def first_members(m: int) -> contextlib.AbstractContextManager:
    """A context in which row ``k`` of ``ModelEnsemble.member_step`` steps through member ``k mod
    m``: the planner's rollouts through the first ``m`` members only."""
    from unittest import mock

    import jax
    import jax.numpy as jnp

    from dmlac_jax.models import ModelEnsemble

    learned_step = ModelEnsemble.member_step

    def member_step(self, params, normalizer, obs, action):  # [K, N, S], [K, N, A]
        rows = jnp.arange(obs.shape[0]) % m
        return learned_step(self, jax.tree_util.tree_map(lambda x: x[rows], params), normalizer, obs, action)

    return mock.patch.object(ModelEnsemble, "member_step", member_step)


def controller_episodes(path: str, steps: list[int], offsets: list[int], episodes: int) -> np.ndarray:
    """``[steps, seeds, episodes]``: the controller's return on each episode a seed of the group meets
    (its place's set), from a ``pendulum_optimal.py`` output."""
    with open(path) as f:
        evaluations = json.load(f)["evaluations"]
    missing = [t for t in steps if "per_episode" not in evaluations.get(str(t), {})]
    if missing:
        raise SystemExit(f"--controller {path}: no per-episode returns at steps {missing} "
                         f"(run pendulum_optimal.py --steps {','.join(map(str, steps))})")
    table = np.array([evaluations[str(t)]["per_episode"] for t in steps])  # [steps, sets, episodes]
    if max(offsets) >= table.shape[1] or episodes > table.shape[2]:
        raise SystemExit(f"--controller {path}: {table.shape[1]} sets of {table.shape[2]} episodes; the group "
                         f"needs places up to {max(offsets)} and {episodes} episodes")
    return table[:, offsets, :episodes]


def beside_controller(episodes: np.ndarray, ceiling: np.ndarray, steps: list[int], offsets: list[int]) -> dict:
    """Each step's gap to the controller (its return minus the planner's, ``[steps, seeds,
    episodes]``), summarised and printed: the mean gap per seed, and the episodes more than
    ``BEHIND`` behind (place, episode index, gap) with their share of the whole gap."""
    gaps = ceiling - episodes
    out = {}
    for i, t in enumerate(steps):
        g = gaps[i]
        behind = [(offsets[s], e, round(float(g[s, e]), 1)) for s, e in zip(*np.nonzero(g > BEHIND))]
        share = float(g[g > BEHIND].sum() / g.sum()) if g.sum() > 0 else None
        out[str(t)] = {"gap_per_seed": g.mean(axis=1).round(2).tolist(), "gap_mean": round(float(g.mean()), 2),
                       "behind": behind, "share_of_gap_from_them": share and round(share, 3)}
        listed = ", ".join(f"place {p} episode {e}: {v}" for p, e, v in behind) or "none"
        print(f"  {t}: {g.mean():.2f} behind the controller per episode; more than {BEHIND:g} behind: {listed}"
              + (f" ({share:.0%} of the gap)" if share else ""), flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("group_dir")
    ap.add_argument("--horizons", default="0,10,30,50")
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--holds", default="1", help="plan_hold values (steps each candidate action is held)")
    ap.add_argument("--steps", default="10000")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--lanes", type=int, default=None,
                    help="episodes per seed played at once (default: the evaluation's, all 10; 1: one after another)")
    ap.add_argument("--exact-model", action="store_true",
                    help="pendulum-v1 only: rollouts through the env's own dynamics in place of the learned members")
    ap.add_argument("--members", type=int, default=None,
                    help="the rollouts through the first M members only (row k through member k mod M)")
    ap.add_argument("--bounds", action="store_true",
                    help="plan_bounds: the action box's corners among the candidates")
    ap.add_argument("--controller", default=None,
                    help="a pendulum_optimal.py JSON with the same steps: each episode beside the controller's")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    sys.path.insert(0, _ROOT)
    from rliable import metrics

    from dmlac_jax import load_result
    from dmlac_jax.config import eval_env_id
    from dmlac_jax.evaluation import episode_returns
    from dmlac_jax.training.recorder import EVAL_SEED_BASE

    checkpoint_dir = os.path.join(args.group_dir, "checkpoint")
    if not os.path.isdir(checkpoint_dir):
        raise SystemExit(f"{args.group_dir}: no checkpoint directory (a finished group of run.py has one)")
    result = load_result(checkpoint_dir)
    if result.config.algo != "mbac":
        raise SystemExit(f"{args.group_dir}: algo {result.config.algo!r}; acting by rollouts is mbac's")
    if args.exact_model and (result.config.env != "pendulum" or result.config.obs_scale is not None):
        raise SystemExit(f"--exact-model: needs a pendulum-v1 group with unscaled observations (got env "
                         f"{result.config.env!r}, obs_scale {result.config.obs_scale})")
    if args.members is not None and (args.exact_model or not 1 <= args.members <= result.config.ensemble_size):
        raise SystemExit(f"--members {args.members}: must be in [1, ensemble_size={result.config.ensemble_size}]"
                         + (" and without --exact-model" if args.exact_model else ""))
    horizons = [int(h) for h in args.horizons.split(",")]
    holds = sorted({int(m) for m in args.holds.split(",")})
    if holds[0] < 1:
        raise SystemExit(f"--holds {args.holds}: every hold must be >= 1")
    steps = [int(t) for t in args.steps.split(",")]
    offsets = [result.config.eval_seed_offset + i for i in range(result.config.num_seeds)]
    ceiling = None if args.controller is None else controller_episodes(args.controller, steps, offsets, args.episodes)
    env_id = eval_env_id(result.config)
    out = {"group_dir": os.path.relpath(args.group_dir, _ROOT), "trained_steps": int(result.rewards.shape[1]),
           "seeds": [result.config.seed + i for i in range(result.config.num_seeds)],
           "candidates": args.candidates, "episodes": args.episodes, "lanes": args.lanes, "steps": steps,
           "exact_model": args.exact_model, "members": args.members, "bounds": args.bounds,
           "controller": args.controller and os.path.relpath(args.controller, _ROOT),
           "command": _common.command_line("benchmarks/standard/plan_compare.py", argv),
           "horizons": {}}
    if args.exact_model:
        world, prefix = exact_pendulum_members(), "exact-"
    elif args.members is not None:
        world, prefix = first_members(args.members), f"members{args.members}-"
    else:
        world, prefix = contextlib.nullcontext(), ""
    prefix += "bounds-" if args.bounds else ""
    for h in horizons:
        for m in ([1] if h == 0 else [m for m in holds if m <= h]):
            config = dataclasses.replace(result.config, plan_horizon=h, plan_candidates=args.candidates, plan_hold=m,
                                         plan_bounds=args.bounds and h > 0)
            rows, seconds = [], []
            for t in steps:
                start = time.perf_counter()
                with world:  # the policy alone (h = 0) makes no model step
                    rows.append(episode_returns(config, result.agent, result.obs_dim, result.action_low, env_id,
                                                args.episodes, seed=EVAL_SEED_BASE + t, seed_offsets=offsets,
                                                lanes=args.lanes))
                seconds.append(time.perf_counter() - start)
            episodes = np.array(rows)  # [steps, seeds, episodes]
            returns = episodes.mean(axis=2)
            iqm = [float(metrics.aggregate_iqm(r)) for r in returns]
            name = "0" if h == 0 else prefix + (str(h) if m == 1 else f"{h}-hold{m}")
            out["horizons"][name] = {
                "iqm": np.round(iqm, 2).tolist(), "mean": returns.mean(axis=1).round(2).tolist(),
                "per_seed": returns.round(2).tolist(), "per_episode": episodes.round(2).tolist(),
                "seconds": np.round(seconds, 1).tolist()}
            print(f"{prefix if h else ''}horizon {h:3d}, hold {m:2d}: IQM " + ", ".join(f"{t}: {v:.1f}" for t, v in zip(steps, iqm))
                  + f"; {np.median(seconds):.1f} s per evaluation (median)", flush=True)
            if ceiling is not None:
                out["horizons"][name]["controller"] = beside_controller(episodes, ceiling, steps, offsets)
    if args.json:
        _common.write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
