#!/usr/bin/env python
"""Write ``docs/RESULTS.md`` from the experiment directories ``benchmarks/thesis/run.py`` wrote,
and redraw every figure of them, from the files the results directories keep in git.

Usage::

    python benchmarks/thesis/report.py [--results-root docs/results] [--out docs/RESULTS.md]
                                       [--diagnostics-root docs/results-diagnostics] [--no-figures]

One section per experiment (in the order of ``spec.ORDER``): the command that produced it, a
table of the headline metric over seeds (mean, IQM, bootstrap 95% CI of the mean, min, max) with
the thesis' reference figure and the wall time, the experiment's extra measurements and its
figures. An experiment or variant without results says "not run"; no number is ever filled in.

The tables come from each experiment's ``experiment.json``; the figures are redrawn
(``figures.py``) from ``experiment.json`` and the run directories' compact files
(``cumulative_reward.csv``, ``episodes.csv``, ``summary.json``): the experiments' figures, every
run directory's ``cumulative_reward.png``, and those of the run directories under
``--diagnostics-root`` (default ``docs/results-diagnostics`` with the default ``--results-root``,
none otherwise). The per-step files (``rewards.csv.gz``, ``metrics.csv.gz``) are not needed.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
from typing import Any

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))


# benchmarks/thesis is not a package: its scripts import their siblings from their own folder.
sys.path.insert(0, _HERE)
import spec  # noqa: E402
import stats  # noqa: E402

REPO_ROOT = os.path.dirname(os.path.dirname(_HERE))
DEFAULT_RESULTS_ROOT = os.path.join(REPO_ROOT, "docs", "results")
DEFAULT_OUT = os.path.join(REPO_ROOT, "docs", "RESULTS.md")
DEFAULT_DIAGNOSTICS_ROOT = os.path.join(REPO_ROOT, "docs", "results-diagnostics")
NOT_RUN = "not run"


def fmt(x: float | None, digits: int | None = None) -> str:
    """``-5,812`` for large magnitudes, ``-36.4`` / ``0.123`` for small ones; "—" for None."""
    if x is None:
        return "—"
    x = float(x)
    if digits is not None:
        return f"{x:,.{digits}f}"
    a = abs(x)
    if a >= 1000:
        return f"{x:,.0f}"
    if a >= 100:
        return f"{x:.0f}"
    if a >= 1:
        return f"{x:.1f}"
    return f"{x:.3g}"


def fmt_seconds(s: float | None) -> str:
    if s is None:
        return "—"
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.2f} h"


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [_row(header), _row(["---"] * len(header)), *(_row(r) for r in rows)]


def _default_command(name: str) -> str:
    return f"python benchmarks/thesis/run.py {name} --seeds 5"


def _metric_cells(m: dict[str, Any] | None) -> list[str]:
    if not m:
        return [NOT_RUN, "", "", "", ""]
    return [fmt(m["mean"]), fmt(m["iqm"]), f"[{fmt(m['ci_low'])}, {fmt(m['ci_high'])}]", fmt(m["min"]),
            fmt(m["max"])]


def _reference(exp, key: str) -> str:
    if not exp.reference or key not in exp.reference:
        return "—"
    return f"≈ {fmt(exp.reference[key])}"


def _load_experiment(results_root: str, name: str) -> dict[str, Any] | None:
    path = os.path.join(results_root, name, "experiment.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def _settings_warning(data: dict[str, Any]) -> str | None:
    bits = []
    if data.get("quick"):
        bits.append("`--quick` (tiny networks, few updates: a smoke test)")
    if data.get("steps_option") is not None:
        bits.append(f"`--steps {data['steps_option']}` (shortened)")
    if data.get("num_seeds") not in (None, 5):
        bits.append(f"{data['num_seeds']} seed(s) instead of 5")
    if not bits:
        return None
    return ("**Not the thesis protocol:** run with " + ", ".join(bits)
            + "; these numbers are not comparable with the thesis'.")


def _main_table(exp, data: dict[str, Any] | None) -> list[str]:
    header = ["variant", "seeds × steps", "mean", "IQM", "95% CI (mean)", "min", "max", "thesis (mean of 5)",
              "wall time"]
    rows = []
    for v in exp.variants:
        e = (data or {}).get("variants", {}).get(v.key) or {}
        metric = (e.get("metrics") or {}).get(e.get("headline_metric", ""))
        if metric:
            size = f"{metric['n']} × {e.get('total_steps', '?'):,}"
            rows.append([v.label, size, *_metric_cells(metric), _reference(exp, v.key),
                         fmt_seconds(e.get("wall_seconds"))])
        else:
            status = e.get("status") or NOT_RUN
            status = NOT_RUN if status in ("not run", None) else status
            rows.append([v.label, "—", status, "", "", "", "", _reference(exp, v.key), "—"])
    return _table(header, rows)


def _extra_episodic(data: dict[str, Any]) -> list[str]:
    rows = []
    for key, e in data["variants"].items():
        if "first_episode_steps" not in e:
            continue
        per_seed = ", ".join("not finished" if x is None else str(x) for x in e["first_episode_steps"])
        rows.append([e["label"], f"{e['first_episode_finished']}/{len(e['first_episode_steps'])}",
                     fmt(e.get("first_episode_steps_mean")), per_seed])
    if not rows:
        return []
    lines = ["", "Steps to finish the first episode (mean over the seeds that finished one):", "",
             *_table(["variant", "seeds that finished", "mean steps", "per seed"], rows)]
    diff = data.get("first_episode_ddpg_minus_dmlac")
    if diff is not None:
        lines += ["", f"DDPG needed {fmt(diff)} more steps than DMLAC on average (thesis: about 400)."]
    return lines


def _extra_mountaincar(data: dict[str, Any]) -> list[str]:
    rows = []
    for key, e in data["variants"].items():
        if "seeds_reaching_goal" not in e:
            continue
        firsts = ", ".join("never" if x is None else str(x) for x in e["first_goal_step"])
        medians = ", ".join("—" if x is None else f"{x:g}" for x in e.get("median_episode_length_after_first", []))
        rows.append([e["label"], f"{e['seeds_reaching_goal']}/{len(e['first_goal_step'])}",
                     ", ".join(str(n) for n in e["num_episodes"]), firsts, medians or "—"])
    if not rows:
        return []
    return ["", "Reaching the goal (a terminated episode):", "",
            *_table(["variant", "seeds reaching the goal", "episodes per seed", "step of the first goal per seed",
                     "median episode length after the first, per seed"], rows)]


def _extra_transfer(data: dict[str, Any]) -> list[str]:
    rows = []
    for key, e in data["variants"].items():
        m = e.get("metrics") or {}
        t, s = m.get("phase2_cumulative_reward"), m.get("scratch_cumulative_reward")
        if not t and not s:
            continue
        p1 = m.get("phase1_cumulative_reward")
        gain = fmt(t["mean"] - s["mean"]) if t and s else "—"
        rows.append([e["label"], fmt(p1["mean"]) if p1 else "—",
                     f"{fmt(t['mean'])} (IQM {fmt(t['iqm'])})" if t else NOT_RUN,
                     f"{fmt(s['mean'])} (IQM {fmt(s['iqm'])}) [{fmt(s['ci_low'])}, {fmt(s['ci_high'])}]"
                     if s else NOT_RUN, gain,
                     " + ".join(fmt_seconds(x) for x in e.get("phase_wall_seconds", [])) or "—"])
    if not rows:
        return []
    return ["", "Second target, transfer against learning it from scratch for as many steps (mean over seeds):", "",
            *_table(["variant", "phase 1 cumulative", "phase 2 (transfer)", "from scratch, 95% CI",
                     "transfer − scratch", "wall time (phase 1 + 2)"], rows)]


def _extra_gym(data: dict[str, Any]) -> list[str]:
    lines = []
    rows = []
    for key, e in data["variants"].items():
        ev = e.get("eval")
        if not ev or not ev.get("steps"):
            continue
        curve = ", ".join(f"{s:,}: {fmt(sum(r) / len(r))}" for s, r in zip(ev["steps"], ev["returns"]))
        train = (e.get("metrics") or {}).get("final_cumulative_reward")
        rows.append([e["label"], curve, fmt(train["mean"]) if train else "—"])
    if rows:
        lines += ["", "Deterministic evaluation during training (mean return over seeds at each step), and the "
                      "cumulative training reward:", "",
                  *_table(["variant", "step: mean evaluation return", "cumulative training reward"], rows)]
    return lines


def gym_protocol_note(data: dict[str, Any] | None) -> str:
    every, episodes, steps = spec.GYM_EVAL_EVERY, spec.GYM_EVAL_EPISODES, spec.EXPERIMENTS["gym-protocol"].steps
    for e in (data or {}).get("variants", {}).values():
        if e.get("eval", {}).get("steps"):
            every, episodes, steps = e["eval"]["every"], e["eval"]["episodes"], e["total_steps"]
            break
    return (
        "Protocol: the pure-JAX port of `Pendulum-v1` with Gymnasium's 200-step time limit "
        "(`time_limit=\"standard\"`; truncation bootstraps), one run of "
        f"{steps:,} steps per variant with the thesis' Pendulum settings (ε-greedy decaying over the whole run, "
        f"B = 256, U = 10, γ = 0.9). Every {every:,} steps `train` itself (`Config.eval_every`) evaluates the "
        f"greedy, clipped policy of each seed for {episodes} episodes of the real Gymnasium `Pendulum-v1` "
        "(env seeds 10,000 + step + seed); the table's headline is the last evaluation. The wall time "
        "includes these evaluations.")


EXTRAS = {"pendulum-episodic": _extra_episodic, "mountaincar": _extra_mountaincar,
          "reacher-transfer": _extra_transfer, "gym-protocol": _extra_gym}


NOTES_FILE = "NOTES.md"
FIDELITY_REPS = 2_000  # rliable bootstrap resamples of the fidelity tables


def _checkpoint_returns(results_root: str, exp, steps: tuple[int, ...]) -> dict[str, tuple[np.ndarray, tuple]]:
    """``{variant key: ([seeds, len(steps)] cumulative rewards at steps, (seed, num_seeds, seeding))}``
    of every finished run directory of ``exp`` that reaches the last of them (from the compact
    curve files)."""
    from dmlac_jax.results_io import load_run

    out = {}
    for v in exp.variants:
        d = os.path.join(results_root, exp.name, v.key)
        if not os.path.isfile(os.path.join(d, "summary.json")):
            continue
        run = load_run(d, per_step=False)
        if run.total_steps < steps[-1]:
            continue
        c = run.config
        seeds = (c.get("seed", 0), c.get("num_seeds"), c.get("seeding", "independent"))
        out[v.key] = (np.stack([run.cumulative_at(t) for t in steps], axis=1), seeds)
    return out


def _first_episode_effects(exp, data: dict[str, Any], found: dict[str, tuple]) -> list[str]:
    """Episodic Pendulum: DDPG's minus DMLAC's mean steps to finish the first episode, for the
    pairs of ``spec.FIRST_EPISODE_PAIRS`` whose seeds all finished one, with a bootstrap CI."""
    labels = {v.key: v.label for v in exp.variants}
    rows = []
    for ddpg, dmlac, what in spec.FIRST_EPISODE_PAIRS:
        a, b = ((data["variants"].get(k) or {}).get("first_episode_steps") for k in (ddpg, dmlac))
        if not a or not b or None in a or None in b or ddpg not in found or dmlac not in found:
            continue
        paired = found[ddpg][1] == found[dmlac][1]
        d, low, high = stats.difference_ci(np.asarray(a, float), np.asarray(b, float), paired=paired)
        rows.append([what, f"{labels[ddpg]} − {labels[dmlac]}", f"{fmt(d)} [{fmt(low)}, {fmt(high)}]",
                     "paired" if paired else "unpaired"])
    if not rows:
        return []
    return ["", "Steps to finish the first episode, DDPG's mean minus DMLAC's [95% percentile-bootstrap CI; "
                "paired and unpaired as below] (thesis: about 400):", "",
            *_table(["comparison", "variants", "Δ mean steps", "bootstrap"], rows)]


def _fidelity(exp, results_root: str, data: dict[str, Any] | None = None) -> list[str]:
    """The fidelity tables of ``exp``: rliable's IQM [95% stratified-bootstrap CI] of the cumulative
    reward at the checkpoints beside the thesis' curve, and each setting's effect on the final one."""
    steps = spec.FIDELITY_CHECKPOINTS.get(exp.name)
    found = _checkpoint_returns(results_root, exp, steps) if steps else {}
    if not found:
        return []
    runs = {k: r for k, (r, _) in found.items()}
    from rliable import library as rly
    from rliable import metrics

    np.random.seed(0)  # rliable's bootstrap draws from numpy's global generator
    scores = {k: r[:, None, :] for k, r in runs.items()}  # [seeds, tasks = 1, checkpoints]
    point, ci = rly.get_interval_estimates(
        scores, lambda x: np.array([metrics.aggregate_iqm(x[..., j]) for j in range(x.shape[-1])]),
        reps=FIDELITY_REPS)
    labels = {v.key: v.label for v in exp.variants}
    rows = [[labels[k], str(r.shape[0]), *(f"{fmt(point[k][j])} [{fmt(ci[k][0][j])}, {fmt(ci[k][1][j])}]"
                                           for j in range(len(steps)))] for k, r in runs.items()]
    lines = ["", "Cumulative reward at the checkpoints: IQM over the seeds [95% stratified-bootstrap CI] "
                 f"(rliable, {FIDELITY_REPS:,} resamples)" + (", beside the thesis' figure 6.2 (5-run means; "
                                                              "its last reading is at step 2,450)"
                                                              if exp.name == "pendulum" else "") + ":", ""]
    if exp.name == "pendulum":
        rows += [[f"thesis figure 6.2, {algo}", "5", *(f"≈ {fmt(curve[t])}" if t in curve else "—" for t in steps)]
                 for algo, curve in spec.FIGURE_6_2.items()]
    lines += _table(["variant", "seeds", *(f"{t:,}" for t in steps)], rows)
    if exp.name == "pendulum-episodic" and data is not None:
        lines += _first_episode_effects(exp, data, found)
    effects = []
    for a, b, what in spec.FIDELITY_EFFECTS:
        if a in runs and b in runs:
            # The same seeds under the same seeding share their initialisation and warm-up: paired.
            paired = found[a][1] == found[b][1]
            d, low, high = stats.difference_ci(runs[a][:, -1], runs[b][:, -1], paired=paired)
            pair = {"p": (runs[a][:, None, -1], runs[b][:, None, -1])}
            p, p_ci = rly.get_interval_estimates(pair, metrics.probability_of_improvement, reps=FIDELITY_REPS)
            p_low, p_high = np.ravel(p_ci["p"])
            effects.append([what, f"{labels[a]} − {labels[b]}", f"{fmt(d)} [{fmt(low)}, {fmt(high)}]",
                            "paired" if paired else "unpaired", f"{float(p['p']):.2f} [{p_low:.2f}, {p_high:.2f}]"])
    if effects:
        lines += ["", f"Effects on the final cumulative reward (step {steps[-1]:,}): the difference of the means "
                      "[95% percentile-bootstrap CI; paired: the per-seed differences resampled, where both "
                      "variants ran the same seeds under the same seeding and so share each seed's warm-up (and, "
                      "for one algorithm, its initialisation); unpaired: each variant's seeds resampled on their own], and the probability "
                      "that a seed of the first variant beats one of the second (rliable) [95% CI]. Under the "
                      "thesis' seeding every seed shares one environment and exploration sequence, so its "
                      "intervals hold for that sequence only:",
                  "", *_table(["setting", "variants", "Δ mean", "bootstrap", "P(first > second)"], effects)]
    return lines


def render(results_root: str = DEFAULT_RESULTS_ROOT, out_path: str = DEFAULT_OUT) -> str:
    """The Markdown text of the results file (links relative to ``out_path``'s directory)."""
    out_dir = os.path.dirname(os.path.abspath(out_path))
    lines = [
        "# Results: the thesis' experiments",
        "",
        f"Generated by `python benchmarks/thesis/report.py` from `{_display_path(results_root)}/*/experiment.json` "
        "(written by `benchmarks/thesis/run.py`); do not edit by hand. It also redraws every figure from the "
        "run directories' compact files (`cumulative_reward.csv`: each seed's cumulative reward every 10 steps; "
        "`episodes.csv`; `summary.json`), which git keeps; the per-step logs stay out of it.",
        "",
        "The measure is the thesis' (section 6.2): the cumulative reward, the sum of every reward received from "
        "the first step, at the end of the run, for each seed. Over the seeds we report the mean, the "
        "interquartile mean (IQM: the mean of the middle 50 %, `floor(n/4)` values cut at each end, as "
        "rliable does; for 5 seeds the mean of the middle three) and a 95% percentile-bootstrap confidence "
        "interval of the mean (10,000 resamples of the seeds, fixed RNG seed; with 5 seeds it only shows the "
        "spread). The thesis' numbers are the 5-run means read off its figures, so they are approximate. "
        "Wall time is the time spent in `train` over every invocation (compilation included) on the machine "
        "that ran it.",
        "",
        "| experiment | thesis figure | status | updated |",
        "| --- | --- | --- | --- |",
    ]
    sections = []
    for name in spec.ORDER:
        exp = spec.EXPERIMENTS[name]
        data = _load_experiment(results_root, name)
        if data is None:
            status = NOT_RUN
        else:
            states = [(data["variants"].get(v.key) or {}).get("status", NOT_RUN) for v in exp.variants]
            status = "complete" if all(s == "complete" for s in states) else \
                "partial (" + ", ".join(f"{v.key}: {s}" for v, s in zip(exp.variants, states)) + ")"
            if data.get("quick") or data.get("steps_option") is not None:
                status += " — shortened/quick settings"
        lines.append(_row([f"[{exp.title}](#{_anchor(exp.title)})", exp.thesis_figure or "—", status,
                           (data or {}).get("updated", "—")]))

        sec = ["", f"## {exp.title}", ""]
        command = (data or {}).get("command") or _default_command(name)
        sec += [("Command: " if data else "Command (not run yet): ") + f"`{command}`", ""]
        if data:
            warn = _settings_warning(data)
            if warn:
                sec += [warn, ""]
        if name == "gym-protocol":
            sec += [gym_protocol_note(data), ""]
        sec += [f"Headline: {exp.headline}" + (f" (thesis figure {exp.thesis_figure})." if exp.thesis_figure
                                                else "."), ""]
        sec += _main_table(exp, data)
        if exp.reference_note:
            sec += ["", exp.reference_note[0].upper() + exp.reference_note[1:] + "."]
        if data:
            sec += EXTRAS.get(name, lambda d: [])(data)
            sec += _fidelity(exp, results_root, data)
            for note in data.get("notes", []):
                sec += ["", f"Note: {note}."]
            for failure in data.get("failures", []):
                sec += ["", f"**Failed:** {failure}"]
            figures = data.get("figures", {})
            if figures:
                sec += ["", "Figures (from the runs of the command above, drawn by "
                            "`python benchmarks/thesis/report.py`):", ""]
                for key, fname in figures.items():
                    rel = os.path.relpath(os.path.join(results_root, name, fname), out_dir)
                    sec += [f"![{name}: {key.replace('_', ' ')}]({rel})", ""]
        sections += sec
    lines += sections
    notes = os.path.join(results_root, NOTES_FILE)
    if os.path.isfile(notes):  # the hand-written analysis that goes with the generated tables
        with open(notes) as f:
            lines += ["", f.read().rstrip()]
    return "\n".join(lines).rstrip() + "\n"


def _display_path(path: str) -> str:
    path = os.path.abspath(path)
    return os.path.relpath(path, REPO_ROOT) if path.startswith(REPO_ROOT + os.sep) else path


def _anchor(title: str) -> str:
    """GitHub's heading anchor: lower case, punctuation dropped, spaces to hyphens."""
    keep = [c for c in title.lower() if c.isalnum() or c in " -_"]
    return "".join(keep).replace(" ", "-")


def write(results_root: str = DEFAULT_RESULTS_ROOT, out_path: str = DEFAULT_OUT) -> str:
    text = render(results_root, out_path)
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    tmp = out_path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, out_path)
    return out_path


def redraw(results_root: str = DEFAULT_RESULTS_ROOT, diagnostics_root: str | None = None) -> list[str]:
    """Redraw every figure under ``results_root`` (each experiment's figures and every run
    directory's ``cumulative_reward.png``) and under ``diagnostics_root``; returns their paths."""
    import figures as thesis_figures  # sibling module; imports dmlac_jax and matplotlib

    drawn: list[str] = []
    for name in spec.ORDER:
        data = _load_experiment(results_root, name)
        if data is None:
            continue
        exp_dir = os.path.join(results_root, name)
        made = thesis_figures.draw_experiment(spec.EXPERIMENTS[name], exp_dir, data)
        listed = data.get("figures", {})
        if made != listed:
            print(f"warning: {name}: experiment.json lists figures {sorted(listed)}, the run directories give "
                  f"{sorted(made)}", file=sys.stderr)
        drawn += [os.path.join(exp_dir, f) for f in made.values()]
        drawn += thesis_figures.draw_run_dirs(exp_dir)
    if diagnostics_root and os.path.isdir(diagnostics_root):
        drawn += thesis_figures.draw_run_dirs(diagnostics_root)
    return drawn


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="report.py", description="Write docs/RESULTS.md from docs/results/*/ "
                                                              "and redraw their figures.")
    p.add_argument("--results-root", default=DEFAULT_RESULTS_ROOT)
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--diagnostics-root", default=None,
                   help="run directories whose figures are redrawn too (default: docs/results-diagnostics "
                        "with the default --results-root, none otherwise; '' for none)")
    p.add_argument("--no-figures", action="store_true", help="write the Markdown only")
    args = p.parse_args(argv)
    results_root = os.path.abspath(args.results_root)
    if not args.no_figures:
        diagnostics = args.diagnostics_root
        if diagnostics is None:
            diagnostics = DEFAULT_DIAGNOSTICS_ROOT if results_root == os.path.abspath(DEFAULT_RESULTS_ROOT) else ""
        drawn = redraw(results_root, os.path.abspath(diagnostics) if diagnostics else None)
        print(f"drew {len(drawn)} figure(s)")
    path = write(results_root, os.path.abspath(args.out))
    print(f"wrote {path} ({datetime.datetime.now().astimezone().isoformat(timespec='seconds')})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
