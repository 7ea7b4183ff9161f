#!/usr/bin/env python
"""Statistics, figures and docs/STANDARD.md from the standard-protocol runs (``run.py``).

Usage::

    python benchmarks/standard/report.py [--out-root docs/standard] [--doc docs/STANDARD.md] [--reps 2000]

For every task and algorithm the per-seed evaluation curves of all ``evals.json`` files are
stacked (``[seeds, checkpoints]``). With rliable (Agarwal et al. 2021, the library itself):
the IQM at every checkpoint with its stratified-bootstrap 95% CI (``rly.get_interval_estimates``),
the probability that ``mbac`` improves on each other algorithm at every checkpoint
(``metrics.probability_of_improvement``), and the performance profiles of the final evaluation
(``rly.create_performance_profile``). Only seeds that every algorithm of a task ran are compared;
an algorithm that has so far run fewer seeds (some of the others') is listed apart, seed by seed,
as under way.
Writes ``<task>/summary.json``, ``<task>.png`` (IQM curves with CI bands) and
``<task>-profile.png`` under the out root, and the tables of the doc page.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(os.path.dirname(_HERE))
DEFAULT_OUT = os.path.join(_ROOT, "docs", "standard")
NEW_AGENT = "mbac"
sys.path.insert(0, os.path.dirname(_HERE))  # benchmarks/_common.py
import _common  # noqa: E402


def load_task(task_dir: str) -> dict[str, dict]:
    """``{algo: {"seeds": [n], "step": [k], "returns": [n, k], "groups": [{"seeds", "places",
    "wall_seconds", "updates_per_second"}], "commands"}}`` (once each; every group's earlier
    commands, those of an extended group, before the groups' last ones) from every group's ``evals.json`` under
    ``task_dir`` (a seed's place is the episode set it met: env seed 10,000 + t + place at step t)."""
    out: dict[str, dict] = {}
    for path in sorted(glob.glob(os.path.join(task_dir, "*", "seeds-*", "evals.json"))):
        with open(path) as f:
            g = json.load(f)
        a = out.setdefault(g["algo"], {"seeds": [], "step": None, "returns": [], "groups": [], "earlier": [],
                                       "last": []})
        if a["step"] is not None and a["step"] != g["step"]:
            raise SystemExit(f"{path}: evaluation steps differ from the other groups of {g['algo']}")
        a["step"] = g["step"]
        a["seeds"] += g["seeds"]
        a["returns"] += g["returns"]
        offset = (g.get("config") or {}).get("eval_seed_offset", 0)  # seed i: env seed 10,000 + t + offset + i
        a["groups"].append({"seeds": g["seeds"], "places": [offset + i for i in range(len(g["seeds"]))],
                            "wall_seconds": g["wall_seconds"], "updates_per_second": g["updates_per_second"],
                            "devices": g.get("devices")})
        a["earlier"] += g.get("earlier_commands", [])  # an extended group's
        a["last"].append(g["command"])
    for a in out.values():  # run in this order, the commands redo what each group's did
        a["commands"] = list(dict.fromkeys(a.pop("earlier") + a.pop("last")))
        order = np.argsort(a["seeds"])
        a["seeds"] = [a["seeds"][i] for i in order]
        a["returns"] = np.asarray(a["returns"], np.float64)[order]
    return out


def split_under_way(runs: dict[str, dict]) -> tuple[dict[str, dict], dict[str, dict]]:
    """``(compared, under_way)``. An algorithm is under way while its seeds are a strict subset
    of the seeds every other compared algorithm ran (fewest seeds first): comparing on the common
    seeds would shrink everyone to its seeds, so it is left out and listed apart. Several can be:
    with seeds {100}, {100, 101} and 100-104, only the last is compared."""
    compared, under = dict(runs), {}
    for algo in sorted(runs, key=lambda k: len(runs[k]["seeds"])):
        others = [set(a["seeds"]) for k, a in compared.items() if k != algo]
        if others and set(runs[algo]["seeds"]) < set.intersection(*others):
            under[algo] = compared.pop(algo)
    return compared, under


def format_return(x: float, scale: float) -> str:
    """``x`` to whole units on a task whose returns reach hundreds, to tenths below."""
    return f"{x:.0f}" if scale >= 100 else f"{x:.1f}"


def seed_places(run: dict) -> dict[int, int]:
    """``{training seed: its place}`` of a :func:`load_task` run (the episode set it met)."""
    return {seed: p for g in run["groups"] for seed, p in zip(g["seeds"], g["places"])}


def only_seeds(run: dict, seeds: list[int], name: str = "the run") -> dict:
    """A :func:`load_task` run cut down to the training ``seeds`` (in that order) and the groups
    that ran them; ``name`` lacking one of them is an error."""
    missing = sorted(set(seeds) - set(run["seeds"]))
    if missing:
        raise SystemExit(f"{name} lacks the training seeds {missing}")
    keep = [run["seeds"].index(s) for s in seeds]
    groups = [g for g in run["groups"] if set(seeds) & set(g["seeds"])]
    return {**run, "seeds": list(seeds), "returns": run["returns"][keep], "groups": groups}


def under_way_lines(under_way: dict[str, dict], compared: dict[str, dict]) -> list[str]:
    """A table of each under-way algorithm's per-seed evaluation returns, beside the compared
    algorithms' returns on the same seeds; a row whose seed met other evaluation episodes (another
    place) than the under-way seed is marked."""
    if not under_way:
        return []
    steps = next(iter(compared.values()))["step"]
    scale = max(float(np.max(np.abs(a["returns"]))) for a in [*compared.values(), *under_way.values()])
    lines = ["Under way, so not in the comparison above (fewer seeds so far than the other algorithms): "
             "each seed's mean evaluation return, beside the compared algorithms' on the same seeds:", "",
             "| algorithm | seed | " + " | ".join(f"{s:,}" for s in steps) + " |", "|" + "---|" * (len(steps) + 2)]
    for algo, a in under_way.items():
        if a["step"] != steps:
            raise SystemExit(f"{algo} (under way) evaluated at steps {a['step']}, the compared algorithms at {steps}")
        place = seed_places(a)
        for i, seed in enumerate(a["seeds"]):
            rows = [(algo, a["returns"][i])]
            for other, c in compared.items():
                if seed in c["seeds"]:
                    moved = seed_places(c)[seed] != place[seed]
                    rows.append((other + (" (other episodes)" if moved else ""), c["returns"][c["seeds"].index(seed)]))
            for name, r in rows:
                lines.append(f"| {name} | {seed} | " + " | ".join(format_return(x, scale) for x in r) + " |")
    return ["", *lines]


def common_seeds(runs: dict[str, dict]) -> dict[str, dict]:
    """Every algorithm restricted to the training seeds all of them ran."""
    shared = sorted(set.intersection(*(set(a["seeds"]) for a in runs.values())))
    return {algo: only_seeds(a, shared) for algo, a in runs.items()}


def _pendulum_target(step, returns, iqm):
    after2k, after3k = np.asarray(step) >= 2000, np.asarray(step) >= 3000
    ok_iqm = np.asarray(iqm)[after2k] >= -155
    worst = returns[:, after3k].min() if after3k.any() else np.nan
    met = bool(after2k.any() and ok_iqm.all() and worst >= -250)
    return met, (f"IQM ≥ -155 at {int(ok_iqm.sum())} of {int(after2k.sum())} evaluations from 2,000 on; "
                 f"worst seed from 3,000 on {worst:.0f}")


def _mountaincar_target(step, returns, iqm):
    passed = returns >= 90
    reached = passed.any(axis=1)
    first = np.argmax(passed, axis=1)  # a seed's first evaluation at or above 90
    firsts = np.asarray(step)[first[reached]]
    relapses = int(sum((~passed[i, first[i]:]).sum() for i in np.flatnonzero(reached)))
    n = len(returns)
    text = (f"{int(reached.sum())} of {n} seeds ≥ 90 at some evaluation by {step[-1]:,}; "
            f"{int(passed[:, -1].sum())} of {n} ≥ 90 at {step[-1]:,}")
    if reached.any():
        text += (f"; first ≥ 90 at {firsts.min():,}-{firsts.max():,} (median {np.median(firsts):,.0f}); "
                 f"{relapses} evaluations below 90 after a seed's first")
    return bool(reached.all()), text


def _iqm_reaches(threshold):
    def check(step, returns, iqm):
        best = int(np.argmax(iqm))
        return bool(iqm[best] >= threshold), f"best IQM {iqm[best]:,.1f} (at {step[best]:,}); final {iqm[-1]:,.1f}"
    return check


# The targets of the standard protocol (docs/STANDARD.md): the text, and a check of the stored curves
# (``step [k]``, ``returns [seeds, k]``, ``iqm [k]``) giving ``(met, what was measured)``.
TARGETS = {
    "pendulum-v1": ("IQM ≥ -155 at every evaluation from 2,000 on; no seed below -250 from 3,000 on",
                    _pendulum_target),
    "mountaincar-v0": ("every seed ≥ 90 by 20,000", _mountaincar_target),
    "reacher-v5": ("IQM ≥ -4.5 by 20,000", _iqm_reaches(-4.5)),
    "halfcheetah-v5": ("IQM ≥ 7,000 by 50,000", _iqm_reaches(7000.0)),
}


def target_lines(task: str, runs: dict[str, dict], stats: dict) -> list[str]:
    """The task's target checked for every algorithm (none for a task without one)."""
    if task not in TARGETS:
        return []
    text, check = TARGETS[task]
    lines = [f"Target: {text}.", "", "| algorithm | met | measured |", "|---|---|---|"]
    for algo, a in runs.items():
        met, measured = check(a["step"], a["returns"], stats["iqm"][algo])
        lines.append(f"| {algo} | {'yes' if met else 'no'} | {measured} |")
    return lines


def probability_of_improvement(x: np.ndarray, y: np.ndarray, reps: int) -> list[list[float]]:
    """``[k][p, low, high]``: rliable's probability that a run of ``x [n, k]`` beats one of
    ``y [m, k]`` at each of the ``k`` checkpoints, with its stratified-bootstrap 95% CI."""
    from rliable import library as rly
    from rliable import metrics

    per_k = []
    for k in range(x.shape[1]):
        p, ci = rly.get_interval_estimates({"p": (x[:, None, k], y[:, None, k])},
                                           metrics.probability_of_improvement, reps=reps)
        per_k.append([float(p["p"]), *map(float, np.ravel(ci["p"]))])
    return per_k


def statistics(runs: dict[str, dict], reps: int, seed: int = 0) -> dict:
    """rliable's IQM (+ CI) per checkpoint, probability of improvement of the new agent, and the
    final performance profiles."""
    from rliable import library as rly
    from rliable import metrics

    np.random.seed(seed)  # rliable's bootstrap draws from numpy's global generator
    scores = {algo: a["returns"][:, None, :] for algo, a in runs.items()}  # [runs, tasks=1, checkpoints]

    def iqm_per_checkpoint(x):
        return np.array([metrics.aggregate_iqm(x[..., k]) for k in range(x.shape[-1])])

    point, ci = rly.get_interval_estimates(scores, iqm_per_checkpoint, reps=reps)
    out = {"iqm": {a: point[a].tolist() for a in runs}, "iqm_ci": {a: ci[a].T.tolist() for a in runs},
           "min": {a: runs[a]["returns"].min(axis=0).tolist() for a in runs}}
    if NEW_AGENT in runs:
        out["probability_of_improvement"] = {}
        for other in runs:
            if other != NEW_AGENT:
                out["probability_of_improvement"][other] = probability_of_improvement(
                    runs[NEW_AGENT]["returns"], runs[other]["returns"], reps)
    final = {a: s[..., -1] for a, s in scores.items()}
    lo = min(float(v.min()) for v in final.values())
    hi = max(float(v.max()) for v in final.values())
    taus = np.linspace(lo, hi, 101)
    profiles, profile_cis = rly.create_performance_profile(final, taus, reps=reps)
    out["profile"] = {"tau": taus.tolist(), **{a: np.asarray(profiles[a]).tolist() for a in runs}}
    out["profile_ci"] = {a: np.asarray(profile_cis[a]).tolist() for a in runs}
    return out


def _bands(path: str, title: str, xlabel: str, ylabel: str, curves: list[tuple]) -> str:
    """One figure of ``(label, x, y, low, high, marker)`` curves with shaded bands, saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, x, y, low, high, marker in curves:
        ax.plot(x, y, marker=marker, label=label)
        ax.fill_between(x, low, high, alpha=0.25)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_task(task: str, runs: dict[str, dict], stats: dict, out_root: str) -> list[str]:
    """``<task>.png`` (IQM curves with CI bands) and ``<task>-profile.png`` (final performance profiles)."""
    curves = []
    for algo, a in runs.items():
        ci = np.asarray(stats["iqm_ci"][algo])
        curves.append((f"{algo} ({len(a['seeds'])} seeds)", np.asarray(a["step"]), stats["iqm"][algo],
                       ci[:, 0], ci[:, 1], "o"))
    curve = _bands(os.path.join(out_root, f"{task}.png"), f"{task}: deterministic policy, real Gymnasium env",
                   "environment steps", "evaluation return (IQM, 95% CI)", curves)
    taus = np.asarray(stats["profile"]["tau"])
    curves = [(algo, taus, stats["profile"][algo], *np.asarray(stats["profile_ci"][algo]), None) for algo in runs]
    profile = _bands(os.path.join(out_root, f"{task}-profile.png"), f"{task}: performance profile at the final budget",
                     f"final return tau (step {runs[next(iter(runs))]['step'][-1]})",
                     "fraction of runs with return > tau", curves)
    return [curve, profile]


def task_section(task: str, runs: dict[str, dict], stats: dict, doc_dir: str, out_root: str,
                 under_way: dict[str, dict] | None = None,
                 command: str = "python benchmarks/standard/report.py") -> str:
    steps = runs[next(iter(runs))]["step"]
    lines = [f"## {task}", ""]
    rel = os.path.relpath(out_root, doc_dir)
    lines += [f"![{task}]({rel}/{task}.png) ![{task} profile]({rel}/{task}-profile.png)", ""]
    head = "| algorithm | seeds | " + " | ".join(f"{s:,}" for s in steps) + " |"
    lines += ["IQM of the per-seed mean evaluation return (10 episodes), [95% stratified-bootstrap CI], "
              "and the worst seed:", "", head, "|" + "---|" * (len(steps) + 2)]
    for algo, a in runs.items():
        cells = [f"{m:.0f} [{lo:.0f}, {hi:.0f}]<br>min {w:.0f}" for m, (lo, hi), w in
                 zip(stats["iqm"][algo], stats["iqm_ci"][algo], stats["min"][algo])]
        lines.append(f"| {algo} | {len(a['seeds'])} | " + " | ".join(cells) + " |")
    targets = target_lines(task, runs, stats)
    lines += ["", *targets] if targets else []
    if "probability_of_improvement" in stats:
        lines += ["", f"Probability of improvement of {NEW_AGENT} over each algorithm, per evaluation [95% CI]:",
                  "", "| over | " + " | ".join(f"{s:,}" for s in steps) + " |", "|" + "---|" * (len(steps) + 1)]
        for other, per_k in stats["probability_of_improvement"].items():
            lines.append(f"| {other} | " + " | ".join(f"{p:.2f} [{lo:.2f}, {hi:.2f}]" for p, lo, hi in per_k) + " |")
    lines += ["", "| algorithm | wall time (the groups of these seeds) | updates/s of each seed | CPU devices | "
              "training seeds |", "|---|---|---|---|---|"]
    for algo, a in runs.items():
        ups = ", ".join(f"{g['updates_per_second']:.0f}" for g in a["groups"] if g["updates_per_second"])
        devices = ", ".join(str(g["devices"] or "-") for g in a["groups"])  # peers: their own layout
        wall = sum(g["wall_seconds"] for g in a["groups"])
        lines.append(f"| {algo} | {wall / 60:.1f} min | {ups} | {devices} | {a['seeds'][0]}-{a['seeds'][-1]} |")
    lines += under_way_lines(under_way or {}, runs)
    everything = [*runs.values(), *(under_way or {}).values()]
    commands = dict.fromkeys(c for a in everything for c in a["commands"])  # once each, in order
    lines += ["", "Produced by:", "", "```", *commands, command, "```", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out-root", default=DEFAULT_OUT)
    p.add_argument("--doc", default=os.path.join(_ROOT, "docs", "STANDARD.md"))
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    args = p.parse_args(argv)
    sections = []
    for task_dir in sorted(glob.glob(os.path.join(args.out_root, "*", ""))):
        task = os.path.basename(os.path.dirname(task_dir))
        runs = load_task(task_dir)
        if not runs:
            continue
        runs, under_way = split_under_way(runs)
        runs = common_seeds(runs)
        stats = statistics(runs, args.reps)
        with open(os.path.join(task_dir, "summary.json"), "w") as f:
            json.dump({"seeds": {a: r["seeds"] for a, r in runs.items()},
                       "step": runs[next(iter(runs))]["step"], **stats,
                       "under_way": {a: {"seeds": r["seeds"], "returns": r["returns"].tolist()}
                                     for a, r in under_way.items()}}, f, indent=1)
        plot_task(task, runs, stats, args.out_root)
        sections.append(task_section(task, runs, stats, os.path.dirname(args.doc), args.out_root, under_way,
                                     _common.command_line("benchmarks/standard/report.py", argv)))
        print(f"{task}: " + ", ".join(f"{a} IQM@final {stats['iqm'][a][-1]:.1f}" for a in runs), flush=True)
    with open(args.doc) as f:
        doc = f.read()
    marker = "<!-- tables: benchmarks/standard/report.py -->"
    if marker not in doc:
        raise SystemExit(f"{args.doc} lacks the line {marker!r} under which the tables go")
    with open(args.doc, "w") as f:
        f.write(doc.split(marker)[0] + marker + "\n\n" + "\n".join(sections))
    return 0


if __name__ == "__main__":
    sys.exit(main())
