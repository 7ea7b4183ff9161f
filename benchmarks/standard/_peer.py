"""What the standard protocol's peer runs (``peer_sbx.py``, ``peer_rejax.py``) share: the preset's
SAC settings per task, the evaluation protocol of ``run.py`` and the group files ``report.py``
reads. Imports only numpy and gymnasium, so it runs in the peers' own venvs."""

from __future__ import annotations

import argparse
import json
import os
import shlex

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_OUT = os.path.join(os.path.dirname(os.path.dirname(_HERE)), "docs", "standard")
EVAL_SEED_BASE = 10_000  # dmlac_jax.training.recorder.EVAL_SEED_BASE
DEFAULT_GROUP = 5  # run.py's --group: seed i of a group is evaluated on EVAL_SEED_BASE + t + i

# Per task: the Gymnasium env, the budget and ``Config.preset(task, algo="sac")``'s settings
# (tests/test_standard_benchmark.py checks them against the preset).
SAC_SETTINGS = {
    "pendulum-v1": dict(env_id="Pendulum-v1", total_steps=10_000, eval_every=1_000, eval_episodes=10,
                        net_arch=(128, 128), learning_rate=3e-4, buffer_size=10_000, learning_starts=256,
                        batch_size=128, tau=0.005, gamma=0.99, gradient_steps=5),
    # sbx's one learning_rate also drives its temperature: 1e-3 here, where the preset's is 3e-4.
    "reacher-v5": dict(env_id="Reacher-v5", total_steps=20_000, eval_every=1_000, eval_episodes=10,
                       net_arch=(128, 128), learning_rate=1e-3, qf_learning_rate=1e-3, buffer_size=20_000,
                       learning_starts=256, batch_size=256, tau=0.005, gamma=0.99, gradient_steps=1,
                       layer_norm=False),
    "halfcheetah-v5": dict(env_id="HalfCheetah-v5", total_steps=50_000, eval_every=1_000, eval_episodes=10,
                           net_arch=(256, 256), learning_rate=3e-4, qf_learning_rate=3e-4, buffer_size=50_000,
                           learning_starts=256, batch_size=256, tau=0.005, gamma=0.99, gradient_steps=1,
                           layer_norm=True),
}
# Tasks whose preset trains the SAC temperature at another rate than sbx's one learning_rate.
TEMPERATURE_RATE_DIFFERS = {"reacher-v5"}


def evaluate(act, env_id: str, episodes: int, seed: int) -> float:
    """Mean return of the policy ``act(obs [S]) -> action [A]`` over ``episodes`` episodes of the
    Gymnasium env ``env_id`` (its standard time limit), the first reset seeded with ``seed`` and
    later resets continuing its RNG, as ``run.py``'s evaluation does."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        returns = []
        obs, _ = env.reset(seed=seed)
        while len(returns) < episodes:
            total, done = 0.0, False
            while not done:
                action = np.clip(np.asarray(act(obs), np.float32), env.action_space.low, env.action_space.high)
                obs, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
            if len(returns) < episodes:
                obs, _ = env.reset()
        return float(np.mean(returns))
    finally:
        env.close()


def make_parser(doc: str, tasks) -> argparse.ArgumentParser:
    """The peers' shared options: the task, ``--seeds``, ``--seed``, ``--group``, ``--steps``, ``--out-root``."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("task", choices=sorted(tasks))
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="first training seed")
    p.add_argument("--group", type=int, default=DEFAULT_GROUP,
                   help="seeds per group, as run.py's --group (a seed's index in its group picks its evaluation seeds)")
    p.add_argument("--steps", type=int, help="total environment steps (default: the preset's)")
    p.add_argument("--out-root", default=DEFAULT_OUT)
    return p


def group_dir(out_root: str, task: str, algo: str, seeds: list[int]) -> str:
    return os.path.join(out_root, task, algo, f"seeds-{seeds[0]}-{seeds[-1]}")


def groups(first: int, count: int, group: int) -> list[list[int]]:
    """The training seeds ``first .. first + count - 1`` cut into groups of ``group``, as ``run.py``
    cuts them (a seed's index in its group picks its evaluation seeds)."""
    if count < 1 or group < 1:
        raise SystemExit(f"--seeds and --group must be positive, got {count} and {group}")
    return [list(range(g, min(g + group, first + count))) for g in range(first, first + count, group)]


def updates_per_seed(s: dict) -> int:
    """Gradient updates of one seed: ``gradient_steps`` per environment step after the warm-up."""
    return (s["total_steps"] - s["learning_starts"]) * s["gradient_steps"]


def settings(task: str, steps: int | None) -> dict:
    """The task's settings, ``steps`` replacing the budget."""
    s = dict(SAC_SETTINGS[task])
    if steps is not None:
        if steps < s["eval_every"]:
            raise SystemExit(f"--steps must be at least the evaluation interval {s['eval_every']}, got {steps}")
        s["total_steps"] = steps
    return s


def same_settings(a: dict, b: dict) -> bool:
    """Equal once both are JSON (tuples read back as lists)."""
    return json.loads(json.dumps(a)) == json.loads(json.dumps(b))


def command_line(script: str, argv: list[str]) -> str:
    """The command as run from the repository root, with the interpreter of the peer's venv."""
    import sys

    root = os.path.dirname(os.path.dirname(_HERE))
    python = os.path.relpath(sys.executable, root) if sys.executable.startswith(root + os.sep) else "python"
    return shlex.join([python, f"benchmarks/standard/{script}", *argv])


def write_json(path: str, payload: dict) -> None:
    """Write ``payload`` to ``path`` atomically (a killed process leaves the old file or none)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(payload, f, indent=1)
    os.replace(path + ".tmp", path)


def write_group(run_dir: str, payload: dict) -> None:
    """``evals.json`` with ``run.py``'s fields: ``task``, ``algo``, ``seeds``, ``step``, ``returns``
    ``[seeds, evaluations]``, ``wall_seconds`` (the group's, evaluations included), ``run_seconds``,
    ``compile_seconds``, ``updates`` and ``updates_per_second`` (of each seed), ``config``, ``command``."""
    write_json(os.path.join(run_dir, "evals.json"), payload)
