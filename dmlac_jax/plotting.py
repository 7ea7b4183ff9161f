"""Figures in the style of the thesis (figures 6.2-6.9): per run, the mean over seeds as a line and
the min-max over seeds as a shaded band. Uses matplotlib's Agg backend, so no display is needed.

Every function takes ``runs``, a list of ``(label, array)`` pairs, and writes a PNG to ``path``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")  # before pyplot is imported anywhere; we only ever write files

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
import numpy as np  # noqa: E402

DPI = 120
FIGSIZE = (8.0, 5.0)


def _new_axes(title: str | None, xlabel: str, ylabel: str):
    fig, ax = plt.subplots(figsize=FIGSIZE, constrained_layout=True)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _save(fig, ax, path: str, legend: bool = True) -> str:
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", frameon=True)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _as_2d(values) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2:
        raise ValueError(f"expected an array [num_seeds, T], got shape {a.shape}")
    return a


def plot_curves(runs: Sequence[tuple[str, np.ndarray]], path: str, *, title: str | None = None,
                xlabel: str = "environment step", ylabel: str = "value", x_start: int = 1,
                band: bool = True, xs: Sequence[np.ndarray] | None = None) -> str:
    """Mean over seeds (line) and min-max over seeds (band) of each ``[num_seeds, T]`` array.

    ``x`` runs from ``x_start`` to ``x_start + T - 1``, or is ``xs[i]`` (``[T]``) for run ``i``
    (e.g. a downsampled curve's steps). NaNs (e.g. losses before learning starts) are ignored per
    step; steps where every seed is NaN are left blank.
    """
    if xs is not None and len(xs) != len(runs):
        raise ValueError(f"xs has {len(xs)} entries for {len(runs)} runs")
    fig, ax = _new_axes(title, xlabel, ylabel)
    for i, (label, values) in enumerate(runs):
        a = _as_2d(values)
        x = np.arange(x_start, x_start + a.shape[1]) if xs is None else np.asarray(xs[i])
        if x.shape != (a.shape[1],):
            raise ValueError(f"run {label!r}: x has shape {x.shape} for {a.shape[1]} values per seed")
        color = f"C{i % 10}"
        with warnings.catch_warnings():  # 'All-NaN slice' where no seed has a value yet
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, low, high = np.nanmean(a, 0), np.nanmin(a, 0), np.nanmax(a, 0)
        n = a.shape[0]
        ax.plot(x, mean, color=color, lw=1.8, label=f"{label} ({n} seeds)" if n > 1 else label)
        if band and n > 1:
            ax.fill_between(x, low, high, color=color, alpha=0.18, lw=0)
            for edge in (low, high):  # thin edges keep overlapping bands apart
                ax.plot(x, edge, color=color, lw=0.6, alpha=0.6)
    return _save(fig, ax, path)


def plot_cumulative(runs: Sequence[tuple[str, np.ndarray]], path: str, title: str | None = None) -> str:
    """Cumulative reward vs environment step: mean over seeds and min-max band, one colour per run.

    ``runs``: ``(label, cumulative_rewards [num_seeds, T])`` pairs (e.g. ``TrainResult.cumulative_rewards``).
    """
    return plot_curves(runs, path, title=title, xlabel="environment step", ylabel="cumulative reward")


def plot_episode_returns(runs: Sequence[tuple[str, Sequence[Sequence[float]]]], path: str,
                         title: str | None = None) -> str:
    """Return of each episode vs episode index; ``runs``: ``(label, returns per seed)`` pairs.

    Seeds may finish different numbers of episodes: each seed is drawn as a thin line and the mean
    over seeds as a thick one, over the episodes every seed finished (the common prefix).
    """
    fig, ax = _new_axes(title, "episode", "return")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    for i, (label, per_seed) in enumerate(runs):
        color = f"C{i % 10}"
        per_seed = [np.asarray(r, dtype=float) for r in per_seed]
        for r in per_seed:
            if r.size:
                ax.plot(np.arange(1, r.size + 1), r, color=color, lw=0.7, alpha=0.35)
        common = min((r.size for r in per_seed), default=0)
        if common:
            mean = np.mean([r[:common] for r in per_seed], axis=0)
            ax.plot(np.arange(1, common + 1), mean, color=color, lw=2.0, marker="o" if common < 30 else None,
                    ms=3, label=f"{label} (mean of {len(per_seed)} seeds)")
        elif any(r.size for r in per_seed):
            ax.plot([], [], color=color, lw=0.7, label=f"{label} (per seed)")
        else:
            ax.plot([], [], color=color, lw=0.7, label=f"{label} (no finished episodes)")
    return _save(fig, ax, path)

