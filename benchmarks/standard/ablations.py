#!/usr/bin/env python
"""One task's ablations against its preset run, on the same training seeds and evaluation episodes.

Usage::

    python benchmarks/standard/ablations.py pendulum-v1 --variants pendulum-v1-u10,pendulum-v1-h1 \
        [--algo mbac] [--seeds 100,101] [--ablations docs/ablations] [--baseline docs/standard] \
        [--ceiling docs/standard/pendulum-v1/optimal.json] [--preset-seeds 100,101,102,103,104] \
        [--reps 2000] [--json out.json]

A variant is a directory ``<ablations>/<variant>/<task>/<algo>/seeds-*/evals.json`` written by
``run.py --out-root`` (each ``evals.json`` holds its group's configuration and command). The
preset's stored run (``<baseline>/<task>/<algo>``) is cut down to the variant's training seeds;
a seed must hold the same place in both (seed ``i`` of a group meets env seed 10,000 + t + i at
step t, plus its group's ``eval_seed_offset``), so every row met the same evaluation episodes; a
variant run for fewer steps (``run.py --steps``) meets the preset's curve up to its last step.
For each row, with rliable: the IQM over seeds and its stratified-bootstrap 95% CI at every
evaluation, the task's
target checked on the row's own curves (``report.TARGETS``; on fewer seeds than the protocol's
it says how the curves compare, it is no verdict), the probability that the variant improves on
the preset per evaluation, and the wall time and updates/s of its groups. With ``--ceiling``
(``pendulum_optimal.py``'s output), the near-optimal controller's IQM over the same episode sets
and each row's mean gap to it from 3,000 steps on. Prints Markdown tables and writes ``--json``.

With ``--preset-seeds`` the preset's row is taken over those of its seeds instead of the
variants' (say, all five of a task where a variant ran two): the seeds the two share still hold
the same places, the others met other evaluation episodes, so this suits a task whose returns
depend little on the evaluation's start states (HalfCheetah), and it keeps a probe on two seeds
from being measured against the preset's two best or worst. It cannot be combined with
``--ceiling``, whose episode sets are the variants'.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(os.path.dirname(_HERE))
sys.path[:0] = [_HERE, os.path.dirname(_HERE)]  # this folder's scripts and benchmarks/_common.py
import _common  # noqa: E402
from _siblings import load as sibling  # noqa: E402

PRESET = "preset"


def load_rows(task: str, variants: list[str], algo: str, ablations: str, baseline: str,
              seeds: list[int] | None = None, preset_seeds: list[int] | None = None) -> dict[str, dict]:
    """``{PRESET: run, variant: run, ...}``, every run a ``report.load_task`` entry on the seeds
    the variants ran (all the same; or only ``seeds``), the preset's cut down to them (or to
    ``preset_seeds``)."""
    report = sibling("report")
    rows = {}
    for name in variants:
        runs = report.load_task(os.path.join(ablations, name, task))
        if algo not in runs:
            raise SystemExit(f"{os.path.join(ablations, name, task)} holds no {algo!r} run "
                             f"(it has {sorted(runs) or 'none'})")
        rows[name] = runs[algo] if seeds is None else report.only_seeds(runs[algo], sorted(seeds), name)
    seeds = {tuple(r["seeds"]) for r in rows.values()}
    if len(seeds) != 1:
        raise SystemExit(f"the variants ran different training seeds: {sorted(seeds)}")
    seeds = list(next(iter(seeds)))
    steps = {tuple(r["step"]) for r in rows.values()}
    if len(steps) != 1:
        raise SystemExit(f"the variants were evaluated at different steps: {sorted(steps)}")
    steps = list(next(iter(steps)))
    preset = report.load_task(os.path.join(baseline, task)).get(algo)
    if preset is None:
        raise SystemExit(f"{os.path.join(baseline, task)} holds no {algo!r} run to compare with")
    if preset["step"][:len(steps)] != steps:
        raise SystemExit(f"the variants evaluated at steps {steps}, the preset at {preset['step']}")
    preset = report.only_seeds(preset, seeds if preset_seeds is None else sorted(preset_seeds), "the preset run")
    # a shorter variant meets the preset's curve up to its own last step
    preset = {**preset, "step": steps, "returns": preset["returns"][:, :len(steps)], "budget": preset["step"][-1]}
    places = report.seed_places(preset)
    for name, run in rows.items():
        theirs = report.seed_places(run)
        moved = [s for s in seeds if s in places and theirs[s] != places[s]]
        if moved:
            raise SystemExit(f"{name}: seeds {moved} hold other places in their groups than in the "
                             f"preset's, so they met other evaluation episodes")
    return {PRESET: preset, **rows}


def ceiling_rows(ceiling: dict, places: list[int], steps: list[int]) -> dict:
    """The controller's IQM over the episode sets ``places`` at every step, and its per-set means
    ``[len(places), len(steps)]``."""
    from rliable import metrics

    per_set = np.array([[ceiling["evaluations"][str(s)]["per_set_mean"][p] for s in steps] for p in places])
    iqm = [float(metrics.aggregate_iqm(per_set[:, k][:, None])) for k in range(len(steps))]
    return {"iqm": iqm, "per_set": per_set}


def compare(rows: dict[str, dict], reps: int, ceiling: dict | None, task: str, seed: int = 0) -> dict:
    """The statistics of every row (see the module docstring)."""
    report = sibling("report")
    stats = report.statistics(rows, reps, seed)
    steps = rows[PRESET]["step"]
    seeds = next(r["seeds"] for name, r in rows.items() if name != PRESET)
    out = {"step": steps, "seeds": seeds, "rows": {}}
    if rows[PRESET]["seeds"] != seeds:
        if ceiling is not None:
            raise SystemExit("--ceiling needs the preset on the variants' own seeds (its episode sets are "
                             "theirs); leave out --preset-seeds")
        out["preset_seeds"] = rows[PRESET]["seeds"]
    np.random.seed(seed)  # rliable's bootstrap draws from numpy's global generator
    places = [report.seed_places(rows[PRESET])[s] for s in seeds]
    cap = ceiling_rows(ceiling, places, steps) if ceiling else None
    late = np.asarray(steps) >= 3000
    for name, run in rows.items():
        row = {"iqm": stats["iqm"][name], "iqm_ci": stats["iqm_ci"][name], "min": stats["min"][name],
               "wall_seconds": sum(g["wall_seconds"] for g in run["groups"]),
               "updates_per_second": [g["updates_per_second"] for g in run["groups"]],
               "commands": run["commands"], "budget": run.get("budget", run["step"][-1])}
        if task in report.TARGETS:
            row["target_met"], row["target"] = report.TARGETS[task][1](steps, run["returns"], np.asarray(row["iqm"]))
        row["final_per_seed"] = run["returns"][:, -1].tolist()
        if run["seeds"] != seeds:
            row["seeds"] = run["seeds"]
        if name != PRESET:
            row["probability_of_improvement_over_preset"] = report.probability_of_improvement(
                run["returns"], rows[PRESET]["returns"], reps)
        if cap is not None:
            gap = np.asarray(cap["iqm"]) - np.asarray(row["iqm"])
            row["gap_to_ceiling"] = gap.tolist()
            row["mean_gap_to_ceiling_from_3000"] = float(gap[late].mean()) if late.any() else None
        out["rows"][name] = row
    if cap is not None:
        out["ceiling_iqm"] = cap["iqm"]
        out["ceiling_final_per_set"] = cap["per_set"][:, -1].tolist()
    return out


def markdown(summary: dict) -> str:
    number = sibling("report").format_return
    steps = summary["step"]

    def budget(row: dict) -> str:  # the wall time of a run longer than the rows compared
        return "" if row["budget"] == steps[-1] else f" (for {row['budget']:,} steps)"

    scale = max(abs(v) for r in summary["rows"].values() for v in r["iqm"])
    ceiling = "ceiling_iqm" in summary
    lines = ["| variant | " + " | ".join(f"{s:,}" for s in steps)
             + (" | mean gap to the controller from 3,000" if ceiling else "") + " | wall time | updates/s per seed |",
             "|" + "---|" * (len(steps) + 3 + ceiling)]
    if ceiling:
        lines.append("| controller | " + " | ".join(f"{v:.1f}" for v in summary["ceiling_iqm"]) + " | 0 | | |")
    for name, row in summary["rows"].items():
        cells = [f"{number(m, scale)} [{number(lo, scale)}, {number(hi, scale)}]"
                 for m, (lo, hi) in zip(row["iqm"], row["iqm_ci"])]
        gap = row.get("mean_gap_to_ceiling_from_3000")
        ups = ", ".join(f"{u:.1f}" for u in row["updates_per_second"] if u)
        lines.append(f"| {name} | " + " | ".join(cells) + (f" | {'-' if gap is None else f'{gap:.1f}'}" if ceiling else "")
                     + f" | {row['wall_seconds'] / 60:.1f} min{budget(row)} | {ups} |")
    poi = [(n, r["probability_of_improvement_over_preset"]) for n, r in summary["rows"].items()
           if "probability_of_improvement_over_preset" in r]
    lines += ["", "P(variant > preset) per evaluation [95% CI]:", "",
              "| variant | " + " | ".join(f"{s:,}" for s in steps) + " |", "|" + "---|" * (len(steps) + 1)]
    for name, per_k in poi:
        lines.append(f"| {name} | " + " | ".join(f"{p:.2f} [{lo:.2f}, {hi:.2f}]" for p, lo, hi in per_k) + " |")
    seeds = sorted({s for r in summary["rows"].values() for s in r.get("seeds", summary["seeds"])})
    if "preset_seeds" in summary:
        lines += ["", f"The preset over its seeds {summary['preset_seeds']}, the variants over "
                  f"{summary['seeds']}; seeds not in both met other evaluation episodes."]
    lines += ["", "Final evaluation return of each seed:", "",
              "| variant | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|" + "---|" * (len(seeds) + 1)]
    if "ceiling_final_per_set" in summary:
        lines.append("| controller (same episodes) | " + " | ".join(f"{v:.1f}" for v in summary["ceiling_final_per_set"]) + " |")
    for name, row in summary["rows"].items():
        final = dict(zip(row.get("seeds", summary["seeds"]), row["final_per_seed"]))
        lines.append(f"| {name} | " + " | ".join(number(final[s], scale) if s in final else "" for s in seeds) + " |")
    targets = [(n, r) for n, r in summary["rows"].items() if "target" in r]
    if targets:
        lines += ["", "| variant | the target's check on these seeds |", "|---|---|"]
        lines += [f"| {n} | {'met' if r['target_met'] else 'missed'}: {r['target']} |" for n, r in targets]
    return "\n".join(lines)


def seed_list(text: str | None, flag: str) -> list[int] | None:
    """``"100,101"`` as ``[100, 101]``; None stays None."""
    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",") if x]
    except ValueError:
        raise SystemExit(f"{flag} must be comma-separated integers, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("task")
    p.add_argument("--variants", required=True, help="comma-separated directories under --ablations")
    p.add_argument("--algo", default="mbac")
    p.add_argument("--ablations", default=os.path.join(_ROOT, "docs", "ablations"))
    p.add_argument("--baseline", default=os.path.join(_ROOT, "docs", "standard"))
    p.add_argument("--ceiling", default=None, help="pendulum_optimal.py's json: the controller beside")
    p.add_argument("--seeds", default=None, help="comma-separated training seeds to compare (default: the variants')")
    p.add_argument("--preset-seeds", default=None,
                   help="comma-separated training seeds of the preset's row (default: the variants'); see above")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    if not variants:
        raise SystemExit("--variants names no directory")
    seeds, preset_seeds = (seed_list(args.seeds, "--seeds"), seed_list(args.preset_seeds, "--preset-seeds"))
    rows = load_rows(args.task, variants, args.algo, args.ablations, args.baseline, seeds, preset_seeds)
    ceiling = None
    if args.ceiling:
        with open(args.ceiling) as f:
            ceiling = json.load(f)
    summary = compare(rows, args.reps, ceiling, args.task)
    summary["command"] = _common.command_line("benchmarks/standard/ablations.py", argv)
    print(markdown(summary))
    if args.json:
        _common.write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
