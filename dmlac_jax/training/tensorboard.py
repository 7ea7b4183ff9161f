"""TensorBoard logs of a run (``Config.log_dir``), written from the host between chunks with
tensorboardX (no TensorFlow): one run directory per seed, ``<log_dir>/seed-<seed value>``, and
in a hyperparameter sweep per point and seed, ``<log_dir>/<point label>/seed-<seed value>`` (a
point's label is ``field=value,...``, e.g. ``policy_lr=0.0003``).

Scalars, at the environment step they belong to:

- ``train/reward`` every step; ``train/episode_return`` and ``train/episode_length`` where an
  episode ends;
- ``loss/<name>`` and ``metric/<name>``: every loss and metric of ``TrainResult.metrics``, at the
  steps that ran updates;
- ``eval/return``: the periodic evaluation (``eval_every``);
- ``perf/steps_per_second``: the chunk's environment steps over its wall time (the host's
  bookkeeping between chunks excluded).
"""

from __future__ import annotations

import os
import time

import numpy as np

from dmlac_jax.config import Config


def _writer_class():
    try:
        from tensorboardX import SummaryWriter
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError("Config.log_dir writes TensorBoard logs with tensorboardX, which is not installed: "
                          "pip install 'dmlac-jax[tensorboard]' (or tensorboardX)") from e
    return SummaryWriter


def seed_log_dir(log_dir: str, seed_value: int, point: str | None = None) -> str:
    """The run directory of the seed with value ``seed_value`` (``Config.seed + i``), under the
    sweep point labelled ``point`` if one is given."""
    return os.path.join(log_dir, *([point] if point else []), f"seed-{seed_value}")


class TensorBoardLog:
    """One ``SummaryWriter`` per seed (member ``i`` has seed ``seed + seed_offsets[i]`` and, in a
    sweep, the point label ``points[i]`` and the point's config ``config_texts[i]``); :meth:`write`
    takes a finished chunk's logs."""

    def __init__(self, config: Config, seed_offsets=None, points: list[str] | None = None,
                 config_texts: list[str] | None = None):
        writer = _writer_class()
        offsets = range(config.num_seeds) if seed_offsets is None else [int(i) for i in seed_offsets]
        labels = points or [None] * config.num_seeds
        texts = config_texts or [config.to_json()] * config.num_seeds
        self.writers = [writer(seed_log_dir(config.log_dir, config.seed + i, p)) for i, p in zip(offsets, labels)]
        for w, p, text in zip(self.writers, labels, texts):
            w.add_text("config", f"```\n{text}\n```")
            if p:
                w.add_text("sweep point", p)
        self.clock = time.perf_counter()

    def write(self, log: dict[str, np.ndarray], t_start: int) -> None:
        """Write the chunk ``log`` (``{name: [num_seeds, n]}``, as the Recorder keeps it) whose first
        step is ``t_start`` (its values land at steps ``t_start + 1 .. t_start + n``)."""
        seconds = time.perf_counter() - self.clock
        n = log["reward"].shape[1]
        steps = np.arange(t_start + 1, t_start + n + 1)
        done = log["terminated"] | log["truncated"]
        updated = log["updated"].astype(bool)
        metric_names = [k for k in log if k.startswith("metric/")]
        for i, w in enumerate(self.writers):
            for j, t in enumerate(steps.tolist()):
                w.add_scalar("train/reward", float(log["reward"][i, j]), t)
                if done[i, j]:
                    w.add_scalar("train/episode_return", float(log["episode_return"][i, j]), t)
                    w.add_scalar("train/episode_length", int(log["episode_length"][i, j]), t)
                if updated[i, j]:
                    for k in metric_names:
                        name = k.split("/", 1)[1]
                        w.add_scalar(f"{'loss' if 'loss' in name else 'metric'}/{name}", float(log[k][i, j]), t)
            if "eval_return" in log:
                for j in np.flatnonzero(np.isfinite(log["eval_return"][i])):
                    w.add_scalar("eval/return", float(log["eval_return"][i, j]), int(steps[j]))
            if seconds > 0:
                w.add_scalar("perf/steps_per_second", n / seconds, int(steps[-1]))
            w.flush()

    def restart_clock(self) -> None:
        """Start timing the next chunk (after the host's bookkeeping of this one)."""
        self.clock = time.perf_counter()

    def close(self) -> None:
        for w in self.writers:
            w.close()
