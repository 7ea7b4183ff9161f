"""Run directories: what :func:`save_run` writes for a :class:`~dmlac_jax.TrainResult` and
:func:`load_run` reads back.

Layout of ``out_dir``. The compact files (a few kB to ~100 kB) are what a reader, a report or a
figure needs, and what a results directory keeps under version control; the per-step files
(``*.csv.gz``) hold every step and are meant to stay out of it::

    config.json            Config.to_json() of the run
    summary.json           final cumulative reward per seed / mean / min / max / std, episode
                           counts, compile_seconds, run_seconds, steps_per_second, label, the
                           figure's title, the curve's stride, and (with Config.eval_every) the
                           evaluations: {"step": [K], "returns": [K][num_seeds]}
    episodes.csv           seed,episode,return,length — every finished episode (episode: 1, 2, ...
                           per seed); only a header for continuing tasks (time_limit="none")
    cumulative_reward.csv  step,seed_0,...,seed_<n-1>: the cumulative reward of every seed after
                           steps 10, 20, 30, ... and after the last step T (CURVE_STRIDE); the
                           figure is drawn from it
    cumulative_reward.png  mean over seeds and min-max band, drawn from cumulative_reward.csv
    rewards.csv.gz         per step, gzip-compressed CSV, long format, one row per (seed, step):
                               seed,step,reward,cumulative_reward
                           seed: 0..num_seeds-1 (seed i used PRNGKey(config.seed + i));
                           step: 1..T, the number of environment steps taken, so ``reward`` is the
                           reward received on that step and ``cumulative_reward`` the sum of the
                           rewards of steps 1..step (the thesis' measure; computed in float64)
    metrics.csv.gz         per step, gzip-compressed: seed,step,<one column per loss metric>;
                           empty cells before learning starts
    checkpoint/            written by train() itself when the CLI passes checkpoint_dir

Every float is written as the shortest text that reads back as the same float64. ``load_run``
also reads run directories written before the per-step files were compressed (``rewards.csv``,
``metrics.csv``), and directories that hold only the compact files (then ``RunData.rewards`` is
not available, but ``curve``, ``final_cumulative_reward`` and ``cumulative_at`` are).
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import io
import json
import os
from typing import Any

import numpy as np

from dmlac_jax.config import Config

CONFIG_FILE = "config.json"
SUMMARY_FILE = "summary.json"
EPISODES_FILE = "episodes.csv"
CURVE_FILE = "cumulative_reward.csv"
FIGURE_FILE = "cumulative_reward.png"
REWARDS_FILE = "rewards.csv.gz"
METRICS_FILE = "metrics.csv.gz"
CHECKPOINT_DIR = "checkpoint"
# Uncompressed per-step files of run directories written by earlier versions; load_run reads them.
LEGACY_REWARDS_FILE = "rewards.csv"
LEGACY_METRICS_FILE = "metrics.csv"

# Files that hold every step (kept out of version control) and the compact ones.
PER_STEP_FILES = (REWARDS_FILE, METRICS_FILE)
COMPACT_FILES = (CONFIG_FILE, SUMMARY_FILE, EPISODES_FILE, CURVE_FILE, FIGURE_FILE)

CURVE_STRIDE = 10  # cumulative_reward.csv holds every CURVE_STRIDE-th step and the last one

REWARDS_COLUMNS = ("seed", "step", "reward", "cumulative_reward")
EPISODES_COLUMNS = ("seed", "episode", "return", "length")


def run_label(config: Config | dict[str, Any]) -> str:
    """A legend label from a config: "DDPG", "DMLAC 1-step", "DMLAC 3-step λ=0.5", with ", uniform"
    appended when the run used uniform replay (the presets use prioritized replay, as the thesis did),
    ", original replay" for ``replay="original"``, ", thesis seeding" for ``seeding="thesis"``, and
    "DDPG, original code's rates" for DDPG at the original code's swapped rates (actor 1e-3, critic 1e-4)."""
    c = config.to_dict() if isinstance(config, Config) else dict(config)
    algo = str(c.get("algo", "?"))
    suffix = {"uniform": ", uniform", "original": ", original replay"}.get(c.get("replay"), "")
    if c.get("seeding") == "thesis":
        suffix += ", thesis seeding"
    if algo == "ddpg" and (c.get("policy_lr"), c.get("critic_lr")) == (1e-3, 1e-4):
        suffix = ", original code's rates" + suffix
    if algo != "dmlac":
        return algo.upper() + suffix
    n = int(c.get("n_step", 1))
    if n == 1:
        return "DMLAC 1-step" + suffix
    return f"DMLAC {n}-step λ={float(c.get('lam', 0.5)):g}" + suffix


def default_title(config: Config | dict[str, Any], num_seeds: int) -> str:
    """The figure title ``save_run`` uses when it is given none: ``"pendulum: DDPG, 5 seed(s)"``."""
    c = config.to_dict() if isinstance(config, Config) else dict(config)
    return f"{c.get('env', '?')}: {run_label(c)}, {num_seeds} seed(s)"


# ------------------------------------------------------------------------------- writing


def _write_csv(path: str, header: tuple[str, ...] | list[str], rows) -> None:
    """Write a CSV atomically; gzip-compressed (reproducibly: no name, no time stamp) when ``path``
    ends in ``.gz``."""
    tmp = path + ".tmp"
    if path.endswith(".gz"):
        with open(tmp, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0,
                                                   compresslevel=6) as gz, \
                io.TextIOWrapper(gz, encoding="utf-8", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(rows)
    else:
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


def curve_steps(total_steps: int, stride: int = CURVE_STRIDE) -> np.ndarray:
    """The steps ``cumulative_reward.csv`` holds: ``stride, 2 stride, ...`` and ``total_steps``."""
    steps = list(range(stride, total_steps + 1, stride))
    if total_steps > 0 and (not steps or steps[-1] != total_steps):
        steps.append(total_steps)
    return np.asarray(steps, dtype=np.int64)


def downsample(cumulative: np.ndarray, stride: int = CURVE_STRIDE) -> tuple[np.ndarray, np.ndarray]:
    """``(steps [K], values [num_seeds, K])`` of a ``[num_seeds, T]`` cumulative-reward array."""
    cumulative = np.asarray(cumulative, dtype=np.float64)
    steps = curve_steps(cumulative.shape[1], stride)
    return steps, cumulative[:, steps - 1]


def write_curve(path: str, steps: np.ndarray, values: np.ndarray) -> None:
    """``cumulative_reward.csv``: ``step,seed_0,...`` with one row per step of ``steps``."""
    values = np.asarray(values, dtype=np.float64)
    _write_csv(path, ["step", *(f"seed_{i}" for i in range(values.shape[0]))],
               ((int(s), *(_fmt(v) for v in values[:, k])) for k, s in enumerate(steps)))


def summarize(result, *, steps_run: int | None = None) -> dict[str, Any]:
    """The numbers ``summary.json`` holds. ``steps_run``: environment steps this process actually
    ran (less than T when training resumed from a checkpoint), for steps per second."""
    rewards = np.asarray(result.rewards, dtype=np.float64)
    num_seeds, total = rewards.shape
    final = rewards.sum(axis=1) if total else np.zeros(num_seeds)
    steps_run = total if steps_run is None else int(steps_run)
    run_seconds = float(result.run_seconds)
    sps = steps_run / run_seconds if run_seconds > 0 and steps_run > 0 else None
    summary = {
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
        # Gradient updates per seed over the whole run (U at each step from learning_starts on).
        "updates": int(getattr(result, "updates", 0)),
        "run_seconds": run_seconds,
        "steps_run": steps_run,
        # Environment steps per second of wall time; all seeds step together (vmap), so the number
        # of seed-steps per second is num_seeds times this.
        "steps_per_second": sps,
        "seed_steps_per_second": None if sps is None else sps * num_seeds,
        "curve_stride": CURVE_STRIDE,
    }
    ev = getattr(result, "evaluations", None) or {}
    if len(np.asarray(ev.get("step", []))):
        returns = np.asarray(ev["returns"], dtype=np.float64)  # [num_seeds, K]
        summary["evaluations"] = {"step": [int(s) for s in np.asarray(ev["step"])],
                                  "returns": [[float(x) for x in returns[:, k]] for k in range(returns.shape[1])]}
    return summary


def save_run(result, out_dir: str, *, steps_run: int | None = None, title: str | None = None) -> dict[str, str]:
    """Write ``result`` (a TrainResult) to ``out_dir``; returns ``{kind: path}`` of the files written:
    config, summary, episodes, curve, figure (compact) and rewards, metrics (per step, gzip)."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {k: os.path.join(out_dir, f) for k, f in (
        ("config", CONFIG_FILE), ("summary", SUMMARY_FILE), ("episodes", EPISODES_FILE), ("curve", CURVE_FILE),
        ("figure", FIGURE_FILE), ("rewards", REWARDS_FILE), ("metrics", METRICS_FILE))}

    _write_text(paths["config"], result.config.to_json() + "\n")

    rewards = np.asarray(result.rewards, dtype=np.float64)
    cumulative = np.cumsum(rewards, axis=1)
    num_seeds, total = rewards.shape
    _write_csv(paths["rewards"], REWARDS_COLUMNS,
               ((i, t + 1, _fmt(rewards[i, t]), _fmt(cumulative[i, t]))
                for i in range(num_seeds) for t in range(total)))

    names = sorted(result.metrics)
    metrics = [np.asarray(result.metrics[k], dtype=np.float64) for k in names]
    _write_csv(paths["metrics"], ["seed", "step", *names],
               ((i, t + 1, *("" if np.isnan(m[i, t]) else _fmt(m[i, t]) for m in metrics))
                for i in range(num_seeds) for t in range(total)))

    _write_csv(paths["episodes"], EPISODES_COLUMNS,
               ((i, k + 1, _fmt(ret), int(length))
                for i, (rets, lens) in enumerate(zip(result.episode_returns, result.episode_lengths))
                for k, (ret, length) in enumerate(zip(rets, lens))))

    steps, values = downsample(cumulative)
    write_curve(paths["curve"], steps, values)

    summary = summarize(result, steps_run=steps_run)
    summary["figure_title"] = title or default_title(result.config, num_seeds)
    _write_text(paths["summary"], json.dumps(summary, indent=2) + "\n")

    plot_cumulative_curves([(summary["label"], steps, values)], paths["figure"], title=summary["figure_title"])
    return paths


# ------------------------------------------------------------------------------- reading


@dataclasses.dataclass
class RunData:
    """A run directory read back by :func:`load_run`.

    The compact fields are always there; the per-step ``rewards`` / ``cumulative_rewards`` only
    when the directory holds its per-step file (``has_steps``)."""

    run_dir: str
    label: str
    config: dict[str, Any]  # config.json as a dict (see ``config_obj`` for a Config)
    summary: dict[str, Any]
    total_steps: int
    final_cumulative_reward: np.ndarray  # [num_seeds] float64, the sum of every seed's rewards
    curve_steps: np.ndarray  # [K] int: CURVE_STRIDE, 2 CURVE_STRIDE, ..., total_steps
    curve: np.ndarray  # [num_seeds, K] cumulative reward after each of curve_steps
    episode_returns: list[list[float]]
    episode_lengths: list[list[int]]
    step_rewards: np.ndarray | None = None  # [num_seeds, T] float64, None without the per-step file
    step_cumulative: np.ndarray | None = None  # [num_seeds, T], as written

    @property
    def config_obj(self) -> Config:
        return Config.from_dict(self.config)

    @property
    def num_seeds(self) -> int:
        return self.curve.shape[0]

    @property
    def has_steps(self) -> bool:
        return self.step_rewards is not None

    def _need_steps(self) -> None:
        if self.step_rewards is None:
            raise ValueError(f"{self.run_dir!r} holds no per-step rewards ({REWARDS_FILE}); its compact files "
                             f"give the cumulative reward every {CURVE_STRIDE} steps (RunData.curve)")

    @property
    def rewards(self) -> np.ndarray:
        """``[num_seeds, T]`` reward of every step (ValueError without the per-step file)."""
        self._need_steps()
        return self.step_rewards

    @property
    def cumulative_rewards(self) -> np.ndarray:
        """``[num_seeds, T]`` cumulative reward of every step (ValueError without the per-step file)."""
        self._need_steps()
        return self.step_cumulative

    def cumulative_at(self, step: int) -> np.ndarray:
        """``[num_seeds]`` sum of the rewards of steps 1..``step``: from the per-step rewards when
        present, otherwise from the curve (``step`` must be one of ``curve_steps``)."""
        step = int(step)
        if not 0 <= step <= self.total_steps:
            raise ValueError(f"{self.run_dir!r} has {self.total_steps} steps, not {step}")
        if self.step_rewards is not None:
            return self.step_rewards[:, :step].sum(axis=1)
        if step == self.total_steps:
            return self.final_cumulative_reward
        if step == 0:
            return np.zeros(self.num_seeds)
        hit = np.flatnonzero(self.curve_steps == step)
        if not hit.size:
            raise ValueError(f"{self.run_dir!r} holds no per-step rewards and its curve has no step {step} "
                             f"(every {CURVE_STRIDE}th step and the last)")
        return self.curve[:, hit[0]]


def _open_text(path: str):
    if path.endswith(".gz"):
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8", newline="")
    return open(path, newline="")


def _read_rewards(path: str) -> tuple[np.ndarray, np.ndarray]:
    with _open_text(path) as f:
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


def read_curve(path: str) -> tuple[np.ndarray, np.ndarray]:
    """``(steps [K], values [num_seeds, K])`` of a ``cumulative_reward.csv``."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if not header or header[0] != "step":
            raise ValueError(f"{path}: expected columns step,seed_0,..., got {header}")
        rows = [row for row in reader if row]
    steps = np.asarray([int(r[0]) for r in rows], dtype=np.int64)
    values = np.zeros((len(header) - 1, len(rows)))
    for k, r in enumerate(rows):
        values[:, k] = [float(x) for x in r[1:]]
    return steps, values


def read_metrics(run_dir: str) -> dict[str, np.ndarray]:
    """``{name: [num_seeds, T]}`` of a run directory's per-step metrics (NaN for empty cells);
    ``{}`` without a metrics file."""
    for name in (METRICS_FILE, LEGACY_METRICS_FILE):
        path = os.path.join(run_dir, name)
        if os.path.isfile(path):
            break
    else:
        return {}
    with _open_text(path) as f:
        reader = csv.reader(f)
        header = next(reader, None) or []
        rows = list(reader)
    names = header[2:]
    if not rows:
        return {k: np.zeros((0, 0)) for k in names}
    seeds = sorted({int(r[0]) for r in rows})
    steps = max(int(r[1]) for r in rows)
    out = {k: np.full((len(seeds), steps), np.nan) for k in names}
    index = {s: i for i, s in enumerate(seeds)}
    for r in rows:
        i, t = index[int(r[0])], int(r[1]) - 1
        for k, cell in zip(names, r[2:]):
            if cell != "":
                out[k][i, t] = float(cell)
    return out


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


def _read_json(path: str) -> dict[str, Any]:
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        return json.load(f)


def load_run(run_dir: str, *, per_step: bool = True) -> RunData:
    """Read a directory written by :func:`save_run` (or by an earlier version: uncompressed
    ``rewards.csv``; or one that holds only the compact files). ValueError if it is not one.
    ``per_step=False`` skips the per-step file (the compact fields are all a figure needs)."""
    def path(name: str) -> str:
        return os.path.join(run_dir, name)

    rewards_path = next((path(n) for n in (REWARDS_FILE, LEGACY_REWARDS_FILE) if os.path.isfile(path(n))), None)
    if rewards_path is None and not os.path.isfile(path(CURVE_FILE)):
        raise ValueError(f"{run_dir!r} is not a run directory (no {CURVE_FILE} or {REWARDS_FILE})")
    config = _read_json(path(CONFIG_FILE))
    summary = _read_json(path(SUMMARY_FILE))
    rewards = cumulative = None
    has_curve = os.path.isfile(path(CURVE_FILE))
    if rewards_path is not None and (per_step or not has_curve):
        rewards, cumulative = _read_rewards(rewards_path)
    if has_curve:
        steps, curve = read_curve(path(CURVE_FILE))
    else:
        steps, curve = downsample(cumulative)
    if rewards is not None:
        total = rewards.shape[1]
    else:
        total = int(summary.get("total_steps", steps[-1] if len(steps) else 0))
    if "final_cumulative_reward" in summary:
        final = np.asarray(summary["final_cumulative_reward"], dtype=np.float64)
    elif rewards is not None:
        final = rewards.sum(axis=1)
    else:
        final = curve[:, -1] if curve.shape[1] else np.zeros(curve.shape[0])
    returns, lengths = _read_episodes(path(EPISODES_FILE), curve.shape[0])
    label = run_label(config) if config else os.path.basename(os.path.normpath(run_dir))
    if not per_step:
        rewards = cumulative = None
    return RunData(run_dir=run_dir, label=label, config=config, summary=summary, total_steps=total,
                   final_cumulative_reward=final, curve_steps=steps, curve=curve, episode_returns=returns,
                   episode_lengths=lengths, step_rewards=rewards, step_cumulative=cumulative)


# ------------------------------------------------------------------------------- figures


def plot_cumulative_curves(runs, path: str, *, title: str | None = None, xlabel: str = "environment step",
                           ylabel: str = "cumulative reward", x_start: float = 0) -> str:
    """Mean over seeds (line) and min-max over seeds (band) of downsampled cumulative-reward
    curves, one colour per run, in the style of :func:`dmlac_jax.plotting.plot_curves`.

    ``runs``: ``(label, steps [K], values [num_seeds, K])`` triples, e.g. ``(run.label,
    run.curve_steps, run.curve)``. Every curve starts from 0 at ``x = x_start`` (the cumulative
    reward before the first step); pass ``steps`` shifted by the same offset for a run whose steps
    are counted from a later start."""
    from dmlac_jax.plotting import plot_curves

    curves = [(label, *_from_zero(steps, values, x_start)) for label, steps, values in runs]
    return plot_curves([(label, y) for label, _, y in curves], path, title=title, xlabel=xlabel,
                       ylabel=ylabel, xs=[x for _, x, _ in curves])


def _from_zero(steps, values, x_start: float = 0) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` and ``values [num_seeds, K]`` with the point ``(x_start, 0)`` in front."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        values = values[None, :]
    x = np.concatenate([[float(x_start)], np.asarray(steps, dtype=np.float64)])
    return x, np.concatenate([np.zeros((values.shape[0], 1)), values], axis=1)


def plot_run(run: RunData, path: str | None = None, title: str | None = None) -> str:
    """Draw a run directory's ``cumulative_reward.png`` from its curve, as :func:`save_run` does
    (``title``: by default the one ``summary.json`` recorded)."""
    title = title or run.summary.get("figure_title") or default_title(run.config, run.num_seeds)
    return plot_cumulative_curves([(run.label, run.curve_steps, run.curve)],
                                  path or os.path.join(run.run_dir, FIGURE_FILE), title=title)


SWEEP_TABLE_FILE = "sweep.csv"
SWEEP_FIGURE_FILE = "sweep.png"


def save_sweep_summary(results, labels: list[str], fields: list[str], out_dir: str) -> dict[str, str]:
    """A sweep's comparison of its points (``results``: one ``TrainResult`` per point, ``labels``
    their names, ``fields`` the swept fields): ``sweep.csv``, one row per point with its swept values, the final cumulative
    reward (mean, min, max over seeds) and, with ``eval_every``, the last evaluation's return
    (mean, min, max); ``sweep.png``, the evaluation curves of every point (mean and min-max band
    over seeds), or their cumulative rewards without evaluations."""
    from dmlac_jax.plotting import plot_curves

    if not results or len(results) != len(labels):
        raise ValueError(f"save_sweep_summary needs one label per result, got {len(labels)} for {len(results)}")
    os.makedirs(out_dir, exist_ok=True)
    paths = {"table": os.path.join(out_dir, SWEEP_TABLE_FILE), "figure": os.path.join(out_dir, SWEEP_FIGURE_FILE)}
    evaluated = all(len(r.evaluations.get("step", ())) for r in results)
    header = ["point", *fields, "seeds", "final_cumulative_reward_mean", "final_cumulative_reward_min",
              "final_cumulative_reward_max"]
    if evaluated:
        header += ["last_eval_step", "last_eval_return_mean", "last_eval_return_min", "last_eval_return_max"]
    rows = []
    for label, r in zip(labels, results):
        final = r.rewards.astype(np.float64).sum(axis=1)
        row = [label, *(_fmt(getattr(r.config, f)) for f in fields), r.config.num_seeds,
               _fmt(final.mean()), _fmt(final.min()), _fmt(final.max())]
        if evaluated:
            last = np.asarray(r.evaluations["returns"], np.float64)[:, -1]
            row += [int(r.evaluations["step"][-1]), _fmt(last.mean()), _fmt(last.min()), _fmt(last.max())]
        rows.append(row)
    _write_csv(paths["table"], header, rows)
    title = f"{results[0].config.env}: {run_label(results[0].config)} sweep, {results[0].config.num_seeds} seed(s) per point"
    if evaluated:
        plot_curves([(lab, np.asarray(r.evaluations["returns"], np.float64)) for lab, r in zip(labels, results)],
                    paths["figure"], title=title, ylabel="evaluation return",
                    xs=[np.asarray(r.evaluations["step"]) for r in results])
    else:
        plot_cumulative_curves([(lab, *downsample(r.cumulative_rewards)) for lab, r in zip(labels, results)],
                               paths["figure"], title=title)
    return paths
