#!/usr/bin/env python
"""How the stored HalfCheetah policies run: the body's pitch and forward speed over evaluation
episodes of each seed's final policy, to tell a seed that plateaus in a poor gait (running with
the torso tilted far up or down) from one that runs level but slowly.

Usage::

    python benchmarks/standard/halfcheetah_gait.py [--task-dir docs/standard/halfcheetah-v5]
                                                   [--algos mbac,sac] [--episodes 3] [--json OUT]

For every finished group with a checkpoint under ``<task-dir>/<algo>/``, each seed's
deterministic policy plays the first ``--episodes`` episodes of its final evaluation (Gymnasium's
``HalfCheetah-v5`` seeded 10,000 + total steps + its place, one after another; with
``--episodes`` as the evaluation's, the mean return is the stored final evaluation's up to the float
rounding that MuJoCo's dynamics grow over an episode, the evaluation batching its episodes). Per seed it prints the mean return, the mean pitch of the torso (``qpos[2]``, radians,
positive nose down), the share of steps tilted by more than ``--tilt`` radians either way, and
the mean forward speed (``x_velocity``). Checkpoints stay out of git, so this reads the groups
trained on this machine. With ``--json OUT`` the groups measured replace their rows in ``OUT``
and the rows it already holds for other groups are kept (it must have been written with the same
``--episodes`` and ``--tilt``), so a file measured on another machine is extended, not overwritten.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Callable

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(_HERE))

ENV_ID = "HalfCheetah-v5"
PITCH = 2  # qpos index of the torso's rotation about y ("rooty")


def gait_summary(rewards: np.ndarray, pitch: np.ndarray, speed: np.ndarray, tilt: float) -> dict:
    """Per-episode arrays ``[episodes, steps]`` to ``{return, pitch, tilted, speed}``: the mean
    episode return, the mean pitch (rad), the share of steps with ``|pitch| > tilt`` and the mean
    forward speed."""
    rewards, pitch, speed = (np.asarray(a, np.float64) for a in (rewards, pitch, speed))
    if not rewards.shape == pitch.shape == speed.shape or rewards.ndim != 2:
        raise ValueError(f"rewards, pitch and speed must share one [episodes, steps] shape, got "
                         f"{rewards.shape}, {pitch.shape}, {speed.shape}")
    return {"return": float(rewards.sum(axis=1).mean()), "pitch": float(pitch.mean()),
            "tilted": float((np.abs(pitch) > tilt).mean()), "speed": float(speed.mean())}


def play(policy: Callable[[np.ndarray], np.ndarray], seed: int, episodes: int,
         tilt: float) -> dict:
    """:func:`gait_summary` of ``policy`` (observation ``[17]`` to action ``[6]``) over
    ``episodes`` whole episodes of one ``HalfCheetah-v5`` env seeded ``seed`` at its first reset,
    as the evaluation plays them (``GymnasiumEnv``, standard time limit)."""
    from dmlac_jax.envs import GymnasiumEnv

    rewards, pitch, speed = [], [], []
    env = GymnasiumEnv(ENV_ID, seed=seed, time_limit="standard")  # seeded at its first reset
    try:
        for _ in range(episodes):
            obs, done, r, p, v = env.reset(), False, [], [], []
            while not done:
                obs, reward, terminated, truncated, info = env.env.step(np.asarray(policy(obs)))
                r.append(reward)
                p.append(float(env.env.unwrapped.data.qpos[PITCH]))
                v.append(float(info["x_velocity"]))
                done = terminated or truncated
            rewards.append(r), pitch.append(p), speed.append(v)
    finally:
        env.close()
    return gait_summary(np.asarray(rewards), np.asarray(pitch), np.asarray(speed), tilt)


def group_gaits(run_dir: str, episodes: int, tilt: float) -> list[dict]:
    """:func:`play` for every seed of the finished group in ``run_dir`` (its ``evals.json`` and
    ``checkpoint/``) on the episodes of its final evaluation, with the stored mean return of that
    evaluation beside it (``stored``)."""
    import jax
    import jax.numpy as jnp

    from dmlac_jax.agents import make_agent
    from dmlac_jax.training import load_result
    from dmlac_jax.training.recorder import EVAL_SEED_BASE

    with open(os.path.join(run_dir, "evals.json")) as f:
        stored = json.load(f)
    result = load_result(os.path.join(run_dir, "checkpoint"))
    config = result.config
    low, high = np.asarray(result.action_low, np.float32), np.asarray(result.action_high, np.float32)
    agent = make_agent(config, result.obs_dim, low, high)
    act = jax.jit(lambda state, obs: jnp.clip(agent.act(state, obs), low, high))
    rows = []
    for i, seed in enumerate(stored["seeds"]):
        state = jax.tree.map(lambda x: x[i], result.agent)
        first = EVAL_SEED_BASE + config.total_steps + config.eval_seed_offset + i
        gait = play(lambda obs: act(state, jnp.asarray(obs, jnp.float32)), first, episodes, tilt)
        rows.append({"seed": seed, "eval_seed": first, "stored": stored["returns"][i][-1], **gait})
    return rows


def earlier_rows(path: str, episodes: int, tilt: float) -> dict:
    """The ``groups`` of an earlier ``--json`` output at ``path`` ({} if there is none), refused
    (``SystemExit`` naming the setting) when it was measured with other ``episodes`` or ``tilt``."""
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        earlier = json.load(f)
    for name, value in (("episodes", episodes), ("tilt", tilt)):
        if earlier.get(name) != value:
            raise SystemExit(f"{path} holds rows measured with --{name} {earlier.get(name)}, not {value}: "
                             "pass the same setting or another --json path")
    return earlier.get("groups", {})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task-dir", default=os.path.join(os.path.dirname(os.path.dirname(_HERE)),
                                                      "docs", "standard", "halfcheetah-v5"))
    p.add_argument("--algos", default="mbac,sac")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--tilt", type=float, default=0.5, help="radians of pitch counted as tilted")
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be a positive integer, got {args.episodes}")
    out = {"command": " ".join(["python", "benchmarks/standard/halfcheetah_gait.py", *(argv or sys.argv[1:])]),
           "tilt": args.tilt, "episodes": args.episodes,
           "groups": earlier_rows(args.json, args.episodes, args.tilt) if args.json else {}}
    print(f"{'algo':6s} {'seed':>5s} {'return':>8s} {'stored':>8s} {'pitch':>7s} {'tilted':>7s} {'speed':>6s}")
    for algo in args.algos.split(","):
        algo_dir = os.path.join(args.task_dir, algo)
        if not os.path.isdir(algo_dir):
            raise SystemExit(f"no {algo_dir}")
        for group in sorted(os.listdir(algo_dir)):
            run_dir = os.path.join(algo_dir, group)
            if not (os.path.exists(os.path.join(run_dir, "evals.json"))
                    and os.path.isdir(os.path.join(run_dir, "checkpoint"))):
                kept = f", its rows kept from {args.json}" if f"{algo}/{group}" in out["groups"] else ""
                print(f"{run_dir}: not finished here (no evals.json or checkpoint), skipped{kept}")
                continue
            rows = group_gaits(run_dir, args.episodes, args.tilt)
            out["groups"][f"{algo}/{group}"] = rows
            for r in rows:
                print(f"{algo:6s} {r['seed']:5d} {r['return']:8.0f} {r['stored']:8.0f} {r['pitch']:7.2f} {r['tilted']:7.2f} {r['speed']:6.2f}")
    if args.json:
        out["groups"] = dict(sorted(out["groups"].items()))
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
