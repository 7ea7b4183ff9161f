"""The thesis experiments' figures, drawn from the compact files of the run directories (each
run's ``cumulative_reward.csv``, ``episodes.csv`` and ``summary.json``) and the experiment's
``experiment.json``, never from the per-step files, so ``report.py`` redraws every figure from
what the results directory keeps in version control. ``run.py`` draws them with the same code.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from dmlac_jax import plotting
from dmlac_jax.results_io import FIGURE_FILE, CURVE_FILE, load_run, plot_cumulative_curves, plot_run

import matplotlib.pyplot as plt  # noqa: E402  (after dmlac_jax.plotting chose the Agg backend)


def title(exp, what: str = "", *, quick: bool = False, steps: int | None = None, seeds: int = 5) -> str:
    """``"<short name>: <what>"``, and a second line naming non-thesis settings."""
    tags = []
    if quick:
        tags.append("--quick smoke test")
    if steps is not None:
        tags.append(f"--steps {steps}")
    if seeds != 5:
        tags.append(f"{seeds} seed{'s' if seeds != 1 else ''}")
    t = exp.short if not what else f"{exp.short}: {what}"
    return t + (f"\n[{', '.join(tags)}]" if tags else "")


def _title(exp, data: dict[str, Any], what: str) -> str:
    return title(exp, what, quick=bool(data.get("quick")), steps=data.get("steps_option"),
                 seeds=int(data.get("num_seeds") or 5))


def draw_experiment(exp, exp_dir: str, data: dict[str, Any]) -> dict[str, str]:
    """Draw the experiment's figures into ``exp_dir`` from its run directories and ``data`` (the
    experiment.json dict); returns ``{figure key: file name}``. Variants without a loaded run
    (``total_steps`` missing from their entry) are left out."""
    variants = data.get("variants", {})
    entries = [(v, variants[v.key]) for v in exp.variants if "total_steps" in variants.get(v.key, {})]
    if exp.name == "reacher-transfer":
        return _draw_transfer(exp, exp_dir, data, entries)
    figures: dict[str, str] = {}
    runs = [(v, e, load_run(os.path.join(exp_dir, e.get("run_dir", v.key)), per_step=False)) for v, e in entries]
    if runs:
        figures["cumulative_reward"] = "cumulative_reward.png"
        plot_cumulative_curves([(v.label, r.curve_steps, r.curve) for v, _, r in runs],
                               os.path.join(exp_dir, "cumulative_reward.png"),
                               title=_title(exp, data, "cumulative reward (mean, min-max band)"))
    if exp.name in ("pendulum-episodic", "gym-protocol") and runs:
        name = "episode_returns" if exp.name == "pendulum-episodic" else "training_episode_returns"
        figures[name] = f"{name}.png"
        plotting.plot_episode_returns([(v.label, r.episode_returns) for v, _, r in runs],
                                      os.path.join(exp_dir, f"{name}.png"),
                                      title=_title(exp, data, "return per episode during training"))
    if exp.name == "gym-protocol":
        series = [(e["label"], e["eval"]) for _, e in entries if e.get("eval", {}).get("steps")]
        if series:
            _plot_evals(series, os.path.join(exp_dir, "eval_return.png"),
                        _title(exp, data, f"greedy policy in {series[0][1]['env_id']} (mean, min-max)"))
            figures["eval_return"] = "eval_return.png"
    return figures


def _draw_transfer(exp, exp_dir: str, data: dict[str, Any], entries) -> dict[str, str]:
    figures: dict[str, str] = {}
    phase2, compare, full = [], [], []
    offset = 0
    for v, e in entries:
        run2 = load_run(os.path.join(exp_dir, f"{v.key}-phase2"), per_step=False)
        offset = int(e.get("step_offset", 0))
        phase2.append((v.label, offset + run2.curve_steps, run2.curve))
        compare.append((v.label, "transfer", run2.curve_steps, run2.curve))
        p1_dir = os.path.join(exp_dir, f"{v.key}-phase1")
        if "phase1_cumulative_reward" in (e.get("metrics") or {}) and os.path.isfile(os.path.join(p1_dir, CURVE_FILE)):
            run1 = load_run(p1_dir, per_step=False)
            end1 = run1.curve[:, -1:]
            full.append((v.label, np.concatenate([run1.curve_steps, run1.total_steps + run2.curve_steps]),
                         np.concatenate([run1.curve, end1 + run2.curve], axis=1)))
        if e.get("scratch_source"):
            scratch = load_run(os.path.normpath(os.path.join(exp_dir, e["scratch_source"])), per_step=False)
            keep = scratch.curve_steps <= int(e["total_steps"])
            compare.append((v.label, "from scratch", scratch.curve_steps[keep], scratch.curve[:, keep]))
    if phase2:
        figures["phase2_cumulative_reward"] = "phase2_cumulative_reward.png"
        plot_cumulative_curves(phase2, os.path.join(exp_dir, "phase2_cumulative_reward.png"),
                               title=_title(exp, data, "second phase, cumulative reward (mean, min-max band)"),
                               xlabel="environment step (global)", ylabel="cumulative reward since the target moved",
                               x_start=offset)
    if compare:
        figures["transfer_vs_scratch"] = "transfer_vs_scratch.png"
        _plot_transfer_vs_scratch(compare, os.path.join(exp_dir, "transfer_vs_scratch.png"),
                                  _title(exp, data, "second target, transfer vs from scratch"))
    if full:
        figures["full_cumulative_reward"] = "full_cumulative_reward.png"
        plot_cumulative_curves(full, os.path.join(exp_dir, "full_cumulative_reward.png"),
                               title=_title(exp, data, "both phases, cumulative reward"),
                               xlabel="environment step (global)", ylabel="cumulative reward")
    return figures


def _plot_transfer_vs_scratch(curves, path: str, title: str) -> None:
    """Mean cumulative reward over seeds: one colour per variant, solid for transfer (phase 2),
    dashed for learning the same target from scratch."""
    fig, ax = plt.subplots(figsize=plotting.FIGSIZE, constrained_layout=True)
    labels = list(dict.fromkeys(label for label, _, _, _ in curves))
    for label, how, steps, values in curves:
        x = np.concatenate([[0.0], np.asarray(steps, dtype=float)])
        values = np.asarray(values, dtype=float)
        n = values.shape[0]
        ax.plot(x, np.concatenate([[0.0], values.mean(0)]), color=f"C{labels.index(label) % 10}", lw=1.8,
                ls="-" if how == "transfer" else "--",
                label=f"{label}, {how} ({n} seed{'s' if n != 1 else ''})")
    ax.set_xlabel("steps on the second target")
    ax.set_ylabel("cumulative reward (mean over seeds)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    fig.savefig(path, dpi=plotting.DPI)
    plt.close(fig)


def _plot_evals(series, path: str, title: str) -> None:
    """The greedy policy's evaluation return against the training step: mean and min-max over seeds."""
    fig, ax = plt.subplots(figsize=plotting.FIGSIZE, constrained_layout=True)
    for i, (label, ev) in enumerate(series):
        x = np.asarray(ev["steps"])
        r = np.asarray(ev["returns"], dtype=float)  # [evals, seeds]
        color = f"C{i % 10}"
        n = r.shape[1]
        ax.plot(x, r.mean(1), color=color, lw=1.8, marker="o", ms=4, label=f"{label} ({n} seed{'s' if n != 1 else ''})")
        if r.shape[1] > 1:
            ax.fill_between(x, r.min(1), r.max(1), color=color, alpha=0.18, lw=0)
    ax.set_xlabel("environment step")
    ax.set_ylabel(f"return of the greedy policy (mean of {series[0][1]['episodes']} episodes)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    fig.savefig(path, dpi=plotting.DPI)
    plt.close(fig)


def run_dirs(root: str) -> list[str]:
    """Every run directory (one holding a ``cumulative_reward.csv``) under ``root``, sorted."""
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d != "checkpoint")
        if CURVE_FILE in filenames:
            found.append(dirpath)
    return sorted(found)


def draw_run_dirs(root: str) -> list[str]:
    """Redraw the ``cumulative_reward.png`` of every run directory under ``root`` from its curve."""
    out = []
    for d in run_dirs(root):
        out.append(plot_run(load_run(d, per_step=False), os.path.join(d, FIGURE_FILE)))
    return out
