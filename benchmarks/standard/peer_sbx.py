#!/usr/bin/env python
"""A peer beside the standard-protocol benchmark: sbx's SAC (Stable Baselines Jax) on the same task,
training seeds, budget, hyperparameters and evaluation as ``run.py``'s ``algo="sac"``, written
where ``report.py`` picks it up as the algorithm ``sbx-sac``.

Usage (sbx lives in its own venv, ``.venv-sbx``: benchmarks/README.md)::

    .venv-sbx/bin/python benchmarks/standard/peer_sbx.py pendulum-v1 --seeds 10 --seed 100 --group 10
    .venv-sbx/bin/python benchmarks/standard/peer_sbx.py reacher-v5 --seeds 10 --seed 100 --group 5

Settings: this library's ``Config.preset(task, algo="sac")`` translated to sbx's arguments
(``_peer.SAC_SETTINGS``, checked against the preset by ``tests/test_standard_benchmark.py``). For
``pendulum-v1``: policy and critics 128-128 ReLU, Adam 3e-4 for both and for the temperature (sbx's
``ent_coef="auto"``, initial 1, target entropy -dim A), two critics, B = 128, 5 updates per
environment step, uniform random actions and no updates for the first 256 steps, replay 10,000,
tau = 0.005, gamma = 0.99, a soft target update after every gradient step, Gymnasium's time limit
(sbx bootstraps truncations, not terminations). ``reacher-v5``: 128-128, Adam 1e-3, B = 256, one
update per step, replay 20,000; sbx trains its temperature at its actor's rate, 1e-3, where the
preset's is 3e-4. ``halfcheetah-v5``: 256-256 with LayerNorm in the critics, Adam 3e-4, B = 256,
one update per step, replay 50,000. What stays sbx's own: it clips the log-std to (-20, 2) where
this library squashes it into (-5, 2); flax's default kernel initialisation (``lecun_normal``)
where this library uses a fan-in variance scaling; its seeding of the env, numpy and its PRNG
from the training seed. (Its critics' LayerNorm sits where this library's does, between each
hidden layer's product and its activation.)

Evaluation, as ``run.py``'s: every ``eval_every`` steps the deterministic policy plays 10 episodes
of the Gymnasium env, the env of the seed with index ``i`` in its group (``--group``, as in
``run.py``) first reset with seed 10,000 + t + i at step t, later episodes continuing its RNG.

The seeds train one after another; each finished seed is kept in ``seed-<s>.json`` beside the
group's ``evals.json``, so an interrupted run resumes at the first unfinished seed. This script
imports only gymnasium, numpy, sbx and ``_peer.py``: it runs without this library installed.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _peer import (EVAL_SEED_BASE, SAC_SETTINGS, command_line, evaluate, make_parser,  # noqa: E402
                   group_dir, groups, same_settings, settings, updates_per_seed, write_group, write_json)

ALGO = "sbx-sac"


def train_seed(task: str, seed: int, index: int, s: dict) -> dict:
    """One training seed (``index``: its place in its group): its evaluation returns at every
    ``eval_every`` steps and its training time (evaluations excluded)."""
    import gymnasium as gym
    from sbx import SAC

    env = gym.make(s["env_id"])
    model = SAC("MlpPolicy", env, learning_rate=s["learning_rate"], qf_learning_rate=s.get("qf_learning_rate"),
                buffer_size=s["buffer_size"], learning_starts=s["learning_starts"], batch_size=s["batch_size"],
                tau=s["tau"], gamma=s["gamma"], train_freq=1, gradient_steps=s["gradient_steps"], ent_coef="auto",
                target_entropy="auto", seed=seed, verbose=0,
                policy_kwargs=dict(net_arch=list(s["net_arch"]), layer_norm=s.get("layer_norm", False)))
    steps, returns, train_seconds = [], [], 0.0
    for t in range(s["eval_every"], s["total_steps"] + 1, s["eval_every"]):
        t0 = time.perf_counter()
        model.learn(s["eval_every"], reset_num_timesteps=t == s["eval_every"], progress_bar=False)
        train_seconds += time.perf_counter() - t0
        steps.append(t)
        act = lambda obs: model.predict(obs, deterministic=True)[0]  # noqa: E731
        returns.append(evaluate(act, s["env_id"], s["eval_episodes"], EVAL_SEED_BASE + t + index))
        print(f"[{ALGO}] {task} seed {seed}: step {t}, evaluation {returns[-1]:.1f}", flush=True)
    env.close()
    return {"seed": seed, "step": steps, "returns": returns, "train_seconds": train_seconds}


def main(argv: list[str] | None = None) -> int:
    args = make_parser(__doc__, SAC_SETTINGS).parse_args(argv)
    s = settings(args.task, args.steps)
    try:  # the versions the group's evals.json records; sbx missing stops here, before any training
        versions = {pkg: importlib.metadata.version(pkg) for pkg in ("sbx-rl", "gymnasium", "mujoco")}
    except importlib.metadata.PackageNotFoundError as e:
        raise SystemExit(f"{e.name} is not installed in this Python; the sbx venv: benchmarks/README.md") from e
    command = command_line("peer_sbx.py", argv if argv is not None else sys.argv[1:])
    for seeds in groups(args.seed, args.seeds, args.group):
        run_dir = group_dir(args.out_root, args.task, ALGO, seeds)
        done = []
        for index, seed in enumerate(seeds):
            path = os.path.join(run_dir, f"seed-{seed}.json")
            if os.path.exists(path):
                with open(path) as f:
                    record = json.load(f)
                if not same_settings(record["settings"], s):
                    raise SystemExit(f"{path} holds a run of other settings; delete it or use another --out-root")
            else:
                t0 = time.perf_counter()
                record = {**train_seed(args.task, seed, index, s), "settings": s}
                record["wall_seconds"] = time.perf_counter() - t0
                write_json(path, record)
            done.append(record)
        updates = updates_per_seed(s)
        payload = {
            "task": args.task, "algo": ALGO, "seeds": seeds, "step": done[0]["step"],
            "returns": [r["returns"] for r in done],
            "wall_seconds": sum(r["wall_seconds"] for r in done),
            "run_seconds": sum(r["train_seconds"] for r in done), "compile_seconds": None,
            "updates": updates, "updates_per_second": float(np.median([updates / r["train_seconds"] for r in done])),
            "config": {**s, **versions}, "command": command,
        }
        write_group(run_dir, payload)
        finals = ", ".join(f"{r['returns'][-1]:.0f}" for r in done)
        print(f"{run_dir}: {payload['wall_seconds']:.0f} s, final returns {finals}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
