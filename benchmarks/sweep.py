#!/usr/bin/env python
"""A hyperparameter sweep as one program against one run per point: wall time, compile time and
run time of ``train(config, sweep={field: values})`` (P points x S seeds as P*S vmapped members)
and of P separate ``train(config.replace(field=value))`` calls, on the same machine, back to back.

    python benchmarks/sweep.py                                  # SAC, pendulum-v1, 4 points x 5 seeds
    python benchmarks/sweep.py --algo mbac --steps 1000 --repeats 1
    python benchmarks/sweep.py --json docs/sweep_benchmark.json

Each variant runs in its own subprocess (its own compile, no compilation cache), with the CPU
split into devices as ``dmlac-jax train`` splits it for its member count
(``cpu_devices_for(P*S)`` for the sweep, ``cpu_devices_for(S)`` for each separate run). The
config is the ``pendulum-v1`` preset (pure-JAX Pendulum, vmapped seeds) without evaluations, so
the figures are the training programs'. ``--repeats`` runs the pair that many times, alternating
the order; the table reports medians and the ratio separate / sweep per repeat.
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


def _config(args):
    from dmlac_jax import Config

    return Config.preset(args.preset, algo=args.algo, total_steps=args.steps, num_seeds=args.seeds,
                         eval_every=None, progress=False)


def _child(args) -> dict:
    """One variant in this process: the sweep, or every point alone in turn."""
    C.disable_persistent_cache()
    from dmlac_jax import cpu_devices_for, use_cpu_devices

    values = [float(v) for v in args.values.split(",")]
    members = args.seeds * (len(values) if args.variant == "sweep" else 1)
    use_cpu_devices(args.sweep_devices if args.variant == "sweep" and args.sweep_devices else cpu_devices_for(members))
    from dmlac_jax import train

    config = _config(args)
    t0 = time.perf_counter()
    if args.variant == "sweep":
        results = train(config, sweep={args.field: values})
        compile_s, run_s = results[0].compile_seconds, results[0].run_seconds
        finals = [float(r.rewards.sum(axis=1).mean()) for r in results]
    else:
        compile_s = run_s = 0.0
        finals = []
        for v in values:
            r = train(config.replace(**{args.field: v}))
            compile_s += r.compile_seconds
            run_s += r.run_seconds
            finals.append(float(r.rewards.sum(axis=1).mean()))
    wall = time.perf_counter() - t0
    return {"variant": args.variant, "wall_seconds": wall, "compile_seconds": compile_s, "run_seconds": run_s,
            "final_cumulative_reward_mean_per_point": finals}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="pendulum-v1")
    p.add_argument("--algo", default="sac")
    p.add_argument("--field", default="policy_lr")
    p.add_argument("--values", default="1e-4,3e-4,1e-3,3e-3")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--steps", type=int, default=2_000)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--sweep-devices", type=int, help="CPU devices of the sweep program (default: cpu_devices_for(P*S))")
    p.add_argument("--only", choices=("sweep", "separate"), help="run one variant only (no ratios)")
    p.add_argument("--json", help="write the measurements here")
    p.add_argument("--variant", choices=("sweep", "separate"), help=argparse.SUPPRESS)  # child process
    args = p.parse_args(argv)
    if args.variant:
        print(json.dumps(_child(args)))
        return 0

    common = ["--preset", args.preset, "--algo", args.algo, "--field", args.field, "--values", args.values,
              "--seeds", str(args.seeds), "--steps", str(args.steps)]
    if args.sweep_devices:
        common += ["--sweep-devices", str(args.sweep_devices)]
    runs = []
    for rep in range(args.repeats):
        order = ("sweep", "separate") if rep % 2 == 0 else ("separate", "sweep")
        if args.only:
            order = (args.only,)
        pair = {}
        for variant in order:
            out = subprocess.run([sys.executable, __file__, *common, "--variant", variant], check=True,
                                 capture_output=True, text=True, cwd=C.REPO_ROOT)
            pair[variant] = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"repeat {rep + 1} {variant}: wall {pair[variant]['wall_seconds']:.1f} s, compile "
                  f"{pair[variant]['compile_seconds']:.1f} s, run {pair[variant]['run_seconds']:.1f} s", flush=True)
        runs.append(pair)
    if args.only:
        return 0

    points = len(args.values.split(","))
    print(f"\n{args.algo} on {args.preset}, {args.field} in {{{args.values}}}: {points} points x {args.seeds} seeds x "
          f"{args.steps} steps; medians over {args.repeats} repeat(s)")
    print("| | one sweep program | separate runs | separate / sweep |\n|---|---|---|---|")
    summary = {}
    for key in ("wall_seconds", "compile_seconds", "run_seconds"):
        sweep = statistics.median(r["sweep"][key] for r in runs)
        separate = statistics.median(r["separate"][key] for r in runs)
        ratio = statistics.median(r["separate"][key] / r["sweep"][key] for r in runs)
        summary[key] = {"sweep": sweep, "separate": separate, "ratio": ratio}
        print(f"| {key.replace('_seconds', '')} (s) | {sweep:.1f} | {separate:.1f} | {ratio:.2f}x |")
    if args.json:
        record = {"command": C.command_line("benchmarks/sweep.py", argv),
                  "machine": C.machine_info(),
                  "settings": vars(args), "runs": runs, "medians": summary}
        C.write_json(args.json, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
