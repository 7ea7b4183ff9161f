#!/usr/bin/env python
"""The Gymnasium host loop's speed beside sbx (Stable-Baselines-Jax) at the same work: DDPG on a
Gymnasium env, one seed, B = 256, actor and critic hidden (256, 128) ReLU, U gradient steps per
environment step, uniform replay, Gaussian action noise; and how much of a step is the env.

    python benchmarks/host_loop.py                                # HalfCheetah-v5, U = 1 and 10
    python benchmarks/host_loop.py --updates 1 --steps 1000 --no-sbx
    python benchmarks/host_loop.py --sbx-python .venv-sbx/bin/python --json docs/perf/host_loop.json

Each measurement runs in its own process, back to back, the order alternating per repeat. Ours:
``train(config)`` and its ``run_seconds`` (compilation excluded) over ``--steps`` steps, learning
from the first step. sbx (learning from step 256): ``DDPG.learn`` for 512 steps first (its JIT compilation and warm-up), then
``--steps`` more steps timed. ``--sbx-python`` is a Python with ``sbx-rl`` and
``gymnasium[mujoco]`` installed (its own venv: sbx pins its own jax and flax). The env's own cost
is ``env.step`` of random actions alone (plus a reset at each episode end), per step.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as C  # noqa: E402

HIDDEN = (256, 128)
LEARNING_STARTS = 256


def ours(env_id: str, updates: int, steps: int) -> dict:
    from dmlac_jax import Config, train

    # Learning from the first step, so every timed step runs its U updates, as sbx's timed steps
    # (after its own warm-up) do; uniform draws cost the same from a small buffer.
    config = Config(algo="ddpg", env=env_id, num_seeds=1, seed=0, total_steps=steps,
                    learning_starts=1, batch_size=256, updates_per_step=updates,
                    replay="uniform", replay_capacity=100_000, discount=0.99, tau=0.005, policy_lr=1e-3,
                    critic_lr=1e-3, policy_hidden=HIDDEN, embedding=False, embed_dim=HIDDEN[0],
                    sa_hidden=HIDDEN[1:], activation="relu", bounding="tanh", exploration="gaussian",
                    gaussian_sigma=0.1, time_limit="standard", chunk_size=500, progress=False)
    result = train(config)
    return {"steps_per_second": result.steps_run / result.run_seconds, "run_seconds": result.run_seconds,
            "compile_seconds": result.compile_seconds, "steps": result.steps_run}


SBX_SCRIPT = r"""
import json, sys, time
import gymnasium as gym
import numpy as np
from sbx import DDPG
from stable_baselines3.common.noise import NormalActionNoise
env_id, updates, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
env = gym.make(env_id)
n = env.action_space.shape[0]
model = DDPG("MlpPolicy", env, learning_starts=%d, batch_size=256, train_freq=1, gradient_steps=updates,
             buffer_size=100_000, learning_rate=1e-3, tau=0.005, gamma=0.99,
             policy_kwargs=dict(net_arch=[256, 128]), action_noise=NormalActionNoise(np.zeros(n), 0.1 * np.ones(n)),
             seed=0, verbose=0)
t = time.perf_counter(); model.learn(512); warm = time.perf_counter() - t
t = time.perf_counter(); model.learn(steps, reset_num_timesteps=False); run = time.perf_counter() - t
print(json.dumps({"steps_per_second": steps / run, "run_seconds": run, "warmup_seconds": warm, "steps": steps}))
""" % LEARNING_STARTS


def env_only(env_id: str, steps: int) -> dict:
    import gymnasium as gym
    import numpy as np

    env = gym.make(env_id)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(env.action_space.low, env.action_space.high,
                                               (steps,) + env.action_space.shape).astype(np.float32)
    t = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    seconds = time.perf_counter() - t
    return {"microseconds_per_step": 1e6 * seconds / steps}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--updates", default="1,10", help="U values, comma-separated")
    p.add_argument("--steps", type=int, default=3000, help="timed environment steps per measurement")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--sbx-python", default=os.path.join(C.REPO_ROOT, ".venv-sbx", "bin", "python"))
    p.add_argument("--no-sbx", action="store_true")
    p.add_argument("--json")
    p.add_argument("--child", nargs=2, metavar=("U", "STEPS"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        C.disable_persistent_cache()
        print(json.dumps(ours(args.env, int(args.child[0]), int(args.child[1]))))
        return 0

    env = env_only(args.env, 5000)
    print(f"{args.env}: env.step alone {env['microseconds_per_step']:.0f} us per step", flush=True)
    record = {"command": C.command_line("benchmarks/host_loop.py", argv),
              "machine": C.machine_info(), "env_only": env, "runs": {}}
    for u in (int(x) for x in args.updates.split(",")):
        rows = []
        for rep in range(args.repeats):
            order = ("ours", "sbx") if rep % 2 == 0 else ("sbx", "ours")
            row = {}
            for who in order:
                if who == "sbx" and args.no_sbx:
                    continue
                if who == "ours":
                    cmd = [sys.executable, __file__, "--env", args.env, "--child", str(u), str(args.steps)]
                else:
                    cmd = [args.sbx_python, "-c", SBX_SCRIPT, args.env, str(u), str(args.steps)]
                out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=C.REPO_ROOT)
                row[who] = json.loads(out.stdout.strip().splitlines()[-1])
                print(f"U={u} repeat {rep + 1} {who}: {row[who]['steps_per_second']:.1f} steps/s", flush=True)
            rows.append(row)
        record["runs"][str(u)] = rows
        med = {who: statistics.median(r[who]["steps_per_second"] for r in rows) for who in rows[0]}
        line = f"U={u}: ours {med['ours']:.1f} steps/s"
        share = env["microseconds_per_step"] * 1e-6 * med["ours"]
        line += f" (the env's own step is {100 * share:.0f}% of ours)"
        if "sbx" in med:
            ratio = C.median_ratio(rows, "ours", "sbx")
            line += f", sbx {med['sbx']:.1f} steps/s; ours / sbx {ratio:.2f}x"
        print(line, flush=True)
    if args.json:
        C.write_json(args.json, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
