#!/usr/bin/env python
"""How much of a standard-protocol evaluation is the evaluation itself: the final policies of
finished runs over many episodes, and the spread that the protocol's few episodes per seed give
their IQM.

Usage::

    python benchmarks/standard/spread.py TASK [--algos mbac,sac] [--episodes 300] [--protocol-episodes 10]
                                         [--target -155] [--reps 2000] [--par-steps 2000,10000]
                                         [--out-root docs/standard]

For every algorithm (``--algos``, default all) of ``TASK`` with finished groups under ``--out-root`` (``run.py``), each seed's
final (checkpointed) deterministic policy plays ``--episodes`` episodes of the task's Gymnasium env
(env seeds 900,000 + i, disjoint from the protocol's). Each seed's returns stand for its policy's
return distribution over start states: drawing ``--protocol-episodes`` of them per seed, as one
evaluation of the protocol does, and taking rliable's IQM over the seeds, ``--reps`` times, gives
the IQM's spread that comes from the evaluation's start states alone, with the policies fixed;
with ``--target``, the probability that one evaluation reaches it and that every evaluation of the
protocol (from its target step on) does. With ``--par-steps``, every final policy of every
algorithm also plays the very episodes of the protocol's evaluations at those steps (the seed at
place ``p`` meets env seed 10,000 + t + p at step t): the IQM over those sets of the median policy and
of the best policy per set is what the start states of that evaluation allow. Prints a line per
algorithm (and step) and writes (or updates) ``<task>/spread.json``.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(os.path.dirname(_HERE))
DEFAULT_OUT = os.path.join(_ROOT, "docs", "standard")
SPREAD_SEED = 900_000


def finished_results(task_dir: str, algo: str) -> list:
    """The :class:`TrainResult` of every finished group of ``algo`` (from its checkpoint)."""
    from dmlac_jax import load_result

    out = []
    for path in sorted(glob.glob(os.path.join(task_dir, algo, "seeds-*", "evals.json"))):
        result = load_result(os.path.join(os.path.dirname(path), "checkpoint"))
        if result.rewards.shape[1] < result.config.total_steps:
            raise SystemExit(f"{path}: the group's checkpoint is unfinished ({result.rewards.shape[1]} steps)")
        out.append(result)
    if not out:
        raise SystemExit(f"no finished groups of {algo!r} under {task_dir}")
    return out


def evaluation_par(results: list, step: int, episodes: int) -> np.ndarray:
    """``[policies, sets]``: every final policy of ``results`` on each of the evaluation at
    ``step``'s episode sets, ``episodes`` episodes each. The sets are the places the groups'
    seeds held (set ``p``: env seed ``EVAL_SEED_BASE + step + p``, what the seed at place ``p``
    met there; seed ``i`` of a group sits at place ``eval_seed_offset + i``), in order."""
    import jax

    from dmlac_jax.config import eval_env_id
    from dmlac_jax.evaluation import evaluate_policy
    from dmlac_jax.training.recorder import EVAL_SEED_BASE

    places = sorted({r.config.eval_seed_offset + i for r in results for i in range(r.config.num_seeds)})
    rows = []
    for r in results:
        for p in range(r.config.num_seeds):
            same = jax.tree.map(lambda x: np.repeat(np.asarray(x)[p:p + 1], len(places), axis=0), r.agent)
            rows.append(evaluate_policy(r.config, same, r.obs_dim, r.action_low, eval_env_id(r.config), episodes,
                                        seed=EVAL_SEED_BASE + step, seed_offsets=places))
    return np.array(rows)


def final_returns(task_dir: str, algo: str, episodes: int) -> tuple[list[int], np.ndarray]:
    """``(training seeds, returns [seeds, episodes])`` of every finished group of ``algo``."""
    from dmlac_jax.config import eval_env_id
    from dmlac_jax.evaluation import episode_returns

    results = finished_results(task_dir, algo)
    seeds = [r.config.seed + i for r in results for i in range(r.config.num_seeds)]
    rows = [episode_returns(r.config, r.agent, r.obs_dim, r.action_low, eval_env_id(r.config), episodes,
                            seed=SPREAD_SEED) for r in results]
    return seeds, np.concatenate(rows)


def protocol_iqms(returns: np.ndarray, protocol_episodes: int, reps: int, seed: int = 0) -> np.ndarray:
    """``[reps]``: rliable's IQM over seeds of the means of ``protocol_episodes`` returns drawn
    (with replacement) from each seed's ``returns [seeds, episodes]``."""
    from rliable import metrics

    rng = np.random.default_rng(seed)
    n, m = returns.shape
    idx = rng.integers(0, m, size=(reps, n, protocol_episodes))
    means = np.take_along_axis(returns[None], idx.reshape(reps, n, -1), axis=2).mean(axis=2)  # [reps, n]
    return np.array([metrics.aggregate_iqm(means[r][:, None]) for r in range(reps)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("task")
    ap.add_argument("--algos", default=None, help="comma-separated (default: every algorithm run)")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--protocol-episodes", type=int, default=10)
    ap.add_argument("--target", type=float, default=None)
    ap.add_argument("--reps", type=int, default=2000)
    ap.add_argument("--out-root", default=DEFAULT_OUT)
    ap.add_argument("--par-steps", default="", help="comma-separated evaluation steps: every final policy of "
                    "every algorithm on that evaluation's own episode sets (the par of those start states)")
    args = ap.parse_args(argv)
    sys.path.insert(0, _ROOT)

    task_dir = os.path.join(args.out_root, args.task)
    algos = (args.algos.split(",") if args.algos else
             sorted(os.path.basename(p) for p in glob.glob(os.path.join(task_dir, "*")) if os.path.isdir(p)))
    summary = {"task": args.task, "episodes": args.episodes, "protocol_episodes": args.protocol_episodes,
               "target": args.target, "env_seed": SPREAD_SEED, "algos": {}}
    evaluations = None
    for algo in algos:
        seeds, returns = final_returns(task_dir, algo, args.episodes)
        iqms = protocol_iqms(returns, args.protocol_episodes, args.reps)
        row = {"seeds": seeds, "per_seed_mean": returns.mean(axis=1).round(2).tolist(),
               "mean": float(returns.mean()), "episode_std": float(returns.std()),
               "protocol_iqm_mean": float(iqms.mean()), "protocol_iqm_sd": float(iqms.std()),
               "protocol_iqm_5_95": np.percentile(iqms, [5, 95]).round(1).tolist()}
        if args.target is not None:
            with open(sorted(glob.glob(os.path.join(task_dir, algo, "seeds-*", "evals.json")))[0]) as f:
                evaluations = evaluations or len(json.load(f)["step"])
            p = float(np.mean(iqms >= args.target))
            row["p_one_evaluation"] = p
            row["p_all_evaluations"] = {str(k): p ** k for k in range(1, evaluations + 1)}
        summary["algos"][algo] = row
        line = (f"{algo:6s} final policies, {args.episodes} episodes per seed: mean {row['mean']:.1f} "
                f"(per-episode sd {row['episode_std']:.1f}); one protocol evaluation's IQM "
                f"{row['protocol_iqm_mean']:.1f} +- {row['protocol_iqm_sd']:.1f} "
                f"(5-95%: {row['protocol_iqm_5_95']})")
        if args.target is not None:
            line += f"; P(IQM >= {args.target:g}) {p:.2f} at one evaluation"
        print(line, flush=True)
    if args.par_steps:
        from rliable import metrics

        results = [r for algo in algos for r in finished_results(task_dir, algo)]
        with open(sorted(glob.glob(os.path.join(task_dir, algos[0], "seeds-*", "evals.json")))[0]) as f:
            episodes = json.load(f)["config"]["eval_episodes"]
        summary["par"] = {}
        for step in (int(x) for x in args.par_steps.split(",")):
            table = evaluation_par(results, step, episodes)  # [policies, sets]
            median, best = np.median(table, axis=0), table.max(axis=0)
            summary["par"][str(step)] = {"policies": len(table), "median_policy_per_set": median.round(1).tolist(),
                                         "best_policy_per_set": best.round(1).tolist(),
                                         "iqm_median_policy": float(metrics.aggregate_iqm(median[:, None])),
                                         "iqm_best_policy": float(metrics.aggregate_iqm(best[:, None]))}
            row = summary["par"][str(step)]
            print(f"evaluation at {step}: {len(table)} final policies on its {table.shape[1]} episode sets: IQM over "
                  f"the sets of the median policy {row['iqm_median_policy']:.1f}, of the best policy per set "
                  f"{row['iqm_best_policy']:.1f}", flush=True)
    path = os.path.join(task_dir, "spread.json")
    if os.path.isfile(path):  # keep the algorithms this call did not measure
        with open(path) as f:
            earlier = json.load(f)
        same = all(earlier.get(k) == summary[k] for k in ("episodes", "protocol_episodes", "target", "env_seed"))
        if same:
            summary["algos"] = {**earlier.get("algos", {}), **summary["algos"]}
    with open(path, "w") as f:
        json.dump(summary, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
