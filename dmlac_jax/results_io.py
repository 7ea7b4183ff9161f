"""Run directories: what :func:`save_run` writes for a :class:`~dmlac_jax.train.TrainResult` and
:func:`load_run` reads back.

Layout of ``out_dir``::

    config.json            Config.to_json() of the run
    rewards.csv            long format, one row per (seed, step):
                               seed,step,reward,cumulative_reward
                           seed: 0..num_seeds-1 (seed i used PRNGKey(config.seed + i));
                           step: 1..T, the number of environment steps taken, so ``reward`` is the
                           reward received on that step and ``cumulative_reward`` the sum of the
                           rewards of steps 1..step (the thesis' measure; computed in float64)
    episodes.csv           seed,episode,return,length — every finished episode (episode: 1, 2, ...
                           per seed); only a header for continuing tasks (time_limit="none")
    metrics.csv            seed,step,<one column per loss metric>; empty before learning starts
    summary.json           final cumulative reward per seed / mean / min / max / std, episode
                           counts, compile_seconds, run_seconds, steps_per_second, label
    cumulative_reward.png  mean over seeds and min-max band (see dmlac_jax.plotting)
    checkpoint/            written by train() itself when the CLI passes checkpoint_dir
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from typing import Any

import numpy as np

from dmlac_jax.config import Config

CONFIG_FILE = "config.json"
REWARDS_FILE = "rewards.csv"
EPISODES_FILE = "episodes.csv"
METRICS_FILE = "metrics.csv"
SUMMARY_FILE = "summary.json"
FIGURE_FILE = "cumulative_reward.png"
CHECKPOINT_DIR = "checkpoint"

REWARDS_COLUMNS = ("seed", "step", "reward", "cumulative_reward")
EPISODES_COLUMNS = ("seed", "episode", "return", "length")


def run_label(config: Config | dict[str, Any]) -> str:
    """A legend label from a config: "DDPG", "DMLAC 1-step", "DMLAC 3-step λ=0.5", with ", uniform"
    appended when the run used uniform replay (the presets use prioritized replay, as the thesis did)."""
    c = config.to_dict() if isinstance(config, Config) else dict(config)
    algo = str(c.get("algo", "?"))
    suffix = ", uniform" if c.get("replay") == "uniform" else ""
    if algo != "dmlac":
        return algo.upper() + suffix
    n = int(c.get("n_step", 1))
    if n == 1:
        return "DMLAC 1-step" + suffix
    return f"DMLAC {n}-step λ={float(c.get('lam', 0.5)):g}" + suffix


def _write_csv(path: str, header: tuple[str, ...] | list[str], rows) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    os.replace(tmp, path)


def _write_text(path: str, text: str) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _fmt(x: float) -> str:
    """Shortest text that reads back as the same float64 ('nan' for NaN)."""
    return repr(float(x))


def summarize(result, *, steps_run: int | None = None) -> dict[str, Any]:
    """The numbers ``summary.json`` holds. ``steps_run``: environment steps this process actually
    ran (less than T when training resumed from a checkpoint), for steps per second."""
    rewards = np.asarray(result.rewards, dtype=np.float64)
    num_seeds, total = rewards.shape
    final = rewards.sum(axis=1) if total else np.zeros(num_seeds)
    steps_run = total if steps_run is None else int(steps_run)
    run_seconds = float(result.run_seconds)
    sps = steps_run / run_seconds if run_seconds > 0 and steps_run > 0 else None
    return {
        "label": run_label(result.config),
        "env": result.config.env,
        "algo": result.config.algo,
        "num_seeds": int(num_seeds),
        "total_steps": int(total),
        "final_cumulative_reward": [float(x) for x in final],
        "final_cumulative_reward_mean": float(final.mean()),
        "final_cumulative_reward_min": float(final.min()),
        "final_cumulative_reward_max": float(final.max()),
        "final_cumulative_reward_std": float(final.std()),
        "num_episodes": [len(r) for r in result.episode_returns],
        "compile_seconds": float(result.compile_seconds),
        "devices": int(result.devices),
        "run_seconds": run_seconds,
        "steps_run": steps_run,
        # Environment steps per second of wall time; all seeds step together (vmap), so the number
        # of seed-steps per second is num_seeds times this.
        "steps_per_second": sps,
        "seed_steps_per_second": None if sps is None else sps * num_seeds,
    }


def save_run(result, out_dir: str, *, steps_run: int | None = None, title: str | None = None) -> dict[str, str]:
    """Write ``result`` (a TrainResult) to ``out_dir``; returns ``{kind: path}`` of the files written."""
    from dmlac_jax.plotting import plot_cumulative

    os.makedirs(out_dir, exist_ok=True)
    paths = {k: os.path.join(out_dir, f) for k, f in (
        ("config", CONFIG_FILE), ("rewards", REWARDS_FILE), ("episodes", EPISODES_FILE),
        ("metrics", METRICS_FILE), ("summary", SUMMARY_FILE), ("figure", FIGURE_FILE))}

    _write_text(paths["config"], result.config.to_json() + "\n")

    rewards = np.asarray(result.rewards, dtype=np.float64)
    cumulative = np.cumsum(rewards, axis=1)
    num_seeds, total = rewards.shape
    _write_csv(paths["rewards"], REWARDS_COLUMNS,
               ((i, t + 1, _fmt(rewards[i, t]), _fmt(cumulative[i, t]))
                for i in range(num_seeds) for t in range(total)))

    _write_csv(paths["episodes"], EPISODES_COLUMNS,
               ((i, k + 1, _fmt(ret), int(length))
                for i, (rets, lens) in enumerate(zip(result.episode_returns, result.episode_lengths))
                for k, (ret, length) in enumerate(zip(rets, lens))))

    names = sorted(result.metrics)
    metrics = [np.asarray(result.metrics[k], dtype=np.float64) for k in names]
    _write_csv(paths["metrics"], ["seed", "step", *names],
               ((i, t + 1, *("" if np.isnan(m[i, t]) else _fmt(m[i, t]) for m in metrics))
                for i in range(num_seeds) for t in range(total)))

    summary = summarize(result, steps_run=steps_run)
    _write_text(paths["summary"], json.dumps(summary, indent=2) + "\n")

    c = result.config
    plot_cumulative([(summary["label"], cumulative)], paths["figure"],
                    title=title or f"{c.env}: {summary['label']}, {num_seeds} seed(s)")
    return paths


@dataclasses.dataclass
class RunData:
    """A run directory read back by :func:`load_run`."""

    run_dir: str
    label: str
    config: dict[str, Any]  # config.json as a dict (see ``config_obj`` for a Config)
    rewards: np.ndarray  # [num_seeds, T] float64
    cumulative_rewards: np.ndarray  # [num_seeds, T], as written
    episode_returns: list[list[float]]
    episode_lengths: list[list[int]]
    summary: dict[str, Any]

    @property
    def config_obj(self) -> Config:
        return Config.from_dict(self.config)

    @property
    def num_seeds(self) -> int:
        return self.rewards.shape[0]


def _read_rewards(path: str) -> tuple[np.ndarray, np.ndarray]:
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(header) != REWARDS_COLUMNS:
            raise ValueError(f"{path}: expected columns {list(REWARDS_COLUMNS)}, got {header}")
        rows = [(int(s), int(t), float(r), float(c)) for s, t, r, c in reader]
    if not rows:
        return np.zeros((0, 0)), np.zeros((0, 0))
    seeds = sorted({r[0] for r in rows})
    per_seed = {s: [] for s in seeds}
    for s, t, r, c in rows:
        per_seed[s].append((t, r, c))
    lengths = {len(v) for v in per_seed.values()}
    if len(lengths) != 1:
        raise ValueError(f"{path}: seeds have different numbers of steps {sorted(lengths)}")
    rewards = np.zeros((len(seeds), lengths.pop()))
    cumulative = np.zeros_like(rewards)
    for i, s in enumerate(seeds):
        ordered = sorted(per_seed[s])
        rewards[i] = [r for _, r, _ in ordered]
        cumulative[i] = [c for _, _, c in ordered]
    return rewards, cumulative


def _read_episodes(path: str, num_seeds: int) -> tuple[list[list[float]], list[list[int]]]:
    returns: list[list[float]] = [[] for _ in range(num_seeds)]
    lengths: list[list[int]] = [[] for _ in range(num_seeds)]
    if not os.path.exists(path):
        return returns, lengths
    with open(path, newline="") as f:
        rows = sorted((int(r["seed"]), int(r["episode"]), float(r["return"]), int(r["length"]))
                      for r in csv.DictReader(f))
    for s, _, ret, length in rows:
        while s >= len(returns):
            returns.append([])
            lengths.append([])
        returns[s].append(ret)
        lengths[s].append(length)
    return returns, lengths


def load_run(run_dir: str) -> RunData:
    """Read a directory written by :func:`save_run`. Raises ``ValueError`` if it is not one."""
    rewards_path = os.path.join(run_dir, REWARDS_FILE)
    if not os.path.isfile(rewards_path):
        raise ValueError(f"{run_dir!r} is not a run directory (no {REWARDS_FILE})")
    config: dict[str, Any] = {}
    config_path = os.path.join(run_dir, CONFIG_FILE)
    if os.path.isfile(config_path):
        with open(config_path) as f:
            config = json.load(f)
    summary: dict[str, Any] = {}
    summary_path = os.path.join(run_dir, SUMMARY_FILE)
    if os.path.isfile(summary_path):
        with open(summary_path) as f:
            summary = json.load(f)
    rewards, cumulative = _read_rewards(rewards_path)
    returns, lengths = _read_episodes(os.path.join(run_dir, EPISODES_FILE), rewards.shape[0])
    label = run_label(config) if config else os.path.basename(os.path.normpath(run_dir))
    return RunData(run_dir=run_dir, label=label, config=config, rewards=rewards,
                   cumulative_rewards=cumulative, episode_returns=returns, episode_lengths=lengths,
                   summary=summary)
