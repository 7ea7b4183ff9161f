#!/usr/bin/env python
"""What a stored group's training logged, over windows of steps: the agent's per-update metrics
beside the discounted return its behaviour policy collected.

Usage::

    python benchmarks/standard/training_metrics.py halfcheetah-v5 --algo mbac [--group seeds-100-104]
        [--at 10000,20000,30000] [--window 1000] [--tail 300] [--task-dir docs/standard] [--json PATH]

Reads the group's checkpoint (``<task-dir>/<task>/<algo>/<group>/checkpoint``, kept beside its
``evals.json``, out of git). For every step ``t`` of ``--at`` it prints and stores, per seed, the
mean over the steps ``(t - window, t]`` of every metric the agent logged (``value_target``: the
mean target of the critics' minibatch; ``alpha``, ``entropy``, ``model_mse``, ...) and of the
discounted return-to-go ``G_s = sum_k gamma^k r_{s+k}`` that the behaviour policy collected inside
its episode, counted at the steps whose episode went on for at least ``--tail`` more steps (the
episode's end then cuts off at most ``gamma^tail`` of the discounted sum). ``G`` is the scale of
the values of the policy that collected the data: critics whose targets stay far below it lag
behind the policy they evaluate.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(os.path.dirname(_HERE))
sys.path[:0] = [_HERE, os.path.dirname(_HERE)]  # this folder's scripts and benchmarks/_common.py
import _common  # noqa: E402


def return_to_go(rewards: np.ndarray, episode_end: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """``(G [S, T], steps_left [S, T])``: the discounted sum of the rewards from step ``s`` to the
    end of its episode (``episode_end [S, T]``: the step's episode ended there, by termination or
    truncation; the run's last episode ends at ``T - 1``), and how many steps the episode had left
    after ``s``."""
    rewards = np.asarray(rewards, np.float64)
    ends = np.asarray(episode_end, bool)
    if rewards.shape != ends.shape or rewards.ndim != 2:
        raise ValueError(f"rewards {rewards.shape} and episode ends {ends.shape} must be the same [seeds, steps]")
    g, left = np.zeros_like(rewards), np.zeros(rewards.shape, np.int64)
    running, count = np.zeros(rewards.shape[0]), np.zeros(rewards.shape[0], np.int64)
    for s in range(rewards.shape[1] - 1, -1, -1):
        running = np.where(ends[:, s], 0.0, running)
        count = np.where(ends[:, s], 0, count)
        g[:, s] = running = rewards[:, s] + gamma * running
        left[:, s] = count
        count = count + 1
    return g, left


def window_means(values: np.ndarray, at: list[int], window: int, mask: np.ndarray | None = None) -> np.ndarray:
    """``[S, len(at)]``: per seed, the mean of ``values [S, T]`` over the steps ``(t - window, t]``
    (1-based environment steps, so indices ``t - window .. t - 1``) where ``mask`` holds; NaN
    where no step of the window does."""
    values = np.asarray(values, np.float64)
    mask = np.ones(values.shape, bool) if mask is None else np.asarray(mask, bool)
    out = np.full((values.shape[0], len(at)), np.nan)
    for j, t in enumerate(at):
        if not 0 < t <= values.shape[1] or not 0 < window <= t:
            raise ValueError(f"step {t} with window {window} is outside the run's {values.shape[1]} steps")
        v, m = values[:, t - window:t], mask[:, t - window:t]
        n = m.sum(axis=1)
        out[:, j] = np.where(n > 0, np.where(m, v, 0.0).sum(axis=1) / np.maximum(n, 1), np.nan)
    return out


def summarise(result, at: list[int], window: int, tail: int) -> dict:
    """The windows of ``result`` (a :class:`~dmlac_jax.TrainResult`): every logged metric's and the
    behaviour policy's return-to-go (where at least ``tail`` steps were left), ``[S, len(at)]`` each."""
    ends = np.asarray(result.terminated, bool) | np.asarray(result.truncated, bool)
    ends[:, -1] = True
    g, left = return_to_go(result.rewards, ends, result.config.discount)
    rows = {name: window_means(np.asarray(v), at, window) for name, v in sorted(result.metrics.items())}
    rows["return_to_go"] = window_means(g, at, window, left >= tail)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("task")
    p.add_argument("--algo", default="mbac")
    p.add_argument("--group", default=None, help="the group's directory (default: the task's only one)")
    p.add_argument("--task-dir", default=os.path.join(_ROOT, "docs", "standard"))
    p.add_argument("--at", default=None, help="comma-separated steps (default: every 10,000 and the last)")
    p.add_argument("--window", type=int, default=1000)
    p.add_argument("--tail", type=int, default=300)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    from dmlac_jax import load_result

    algo_dir = os.path.join(args.task_dir, args.task, args.algo)
    groups = sorted(g for g in os.listdir(algo_dir) if g.startswith("seeds-")) if os.path.isdir(algo_dir) else []
    group = args.group or (groups[0] if len(groups) == 1 else None)
    if group is None:
        raise SystemExit(f"{algo_dir}: name one of the groups {groups} with --group")
    checkpoint = os.path.join(algo_dir, group, "checkpoint")
    if not os.path.isdir(checkpoint):
        raise SystemExit(f"{checkpoint}: no checkpoint (run benchmarks/standard/run.py for this group first)")
    result = load_result(checkpoint)
    steps = result.rewards.shape[1]
    at = ([int(x) for x in args.at.split(",")] if args.at
          else sorted({*range(10_000, steps + 1, 10_000), steps}))
    rows = summarise(result, at, args.window, args.tail)

    print(f"{args.task} {args.algo} {group}: means over the {args.window} steps before each step, "
          f"median over {result.rewards.shape[0]} seeds [min, max]")
    for name, v in rows.items():
        cells = [f"{np.nanmedian(v[:, j]):.3g} [{np.nanmin(v[:, j]):.3g}, {np.nanmax(v[:, j]):.3g}]"
                 for j in range(len(at))]
        print(f"  {name:14s} " + " | ".join(f"{t}: {c}" for t, c in zip(at, cells)))
    if args.json:
        command = _common.command_line("benchmarks/standard/training_metrics.py", argv)
        _common.write_json(args.json, {
            "task": args.task, "algo": args.algo, "group": group, "discount": result.config.discount,
            "window": args.window, "tail": args.tail, "step": at,
            "per_seed": {name: v.tolist() for name, v in rows.items()}, "command": command})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
