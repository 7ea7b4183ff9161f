#!/usr/bin/env python
"""The Gymnasium host loop with its seeds on one CPU device or split over several: environment
steps per second of a standard preset's training, per algorithm, at the same work.

    python benchmarks/host_devices.py                       # reacher-v5, mbac/sac/ddpg, 5 seeds, 1 vs 5 devices
    python benchmarks/host_devices.py --tasks halfcheetah-v5 --algos mbac --steps 200 --repeats 2
    python benchmarks/host_devices.py --json docs/perf/host_devices.json

Each measurement is ``train(Config.preset(task, algo=..., num_seeds=seeds))`` in its own process
(a process's CPU device count is fixed when JAX starts), learning from the first step
(``learning_starts=1``), no evaluations, ``--steps`` environment steps; its ``run_seconds``
excludes compilation. The device counts alternate in order from one repeat to the next, and
the ratio is the median of the per-repeat ratios against the first count.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as C  # noqa: E402


def measure(task: str, algo: str, seeds: int, steps: int) -> dict:
    """One run in this process (its CPU devices already set)."""
    from dmlac_jax import Config, train

    config = Config.preset(task, algo=algo, num_seeds=seeds, seed=0, total_steps=steps, learning_starts=1,
                           eval_every=None, chunk_size=steps, progress=False)
    result = train(config)
    return {"steps_per_second": result.steps_run / result.run_seconds,
            "updates_per_second_per_seed": result.update_steps * config.updates_per_step / result.run_seconds,
            "run_seconds": result.run_seconds, "compile_seconds": result.compile_seconds,
            "steps": result.steps_run, "devices": result.devices}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="reacher-v5", help="standard presets with a Gymnasium env")
    p.add_argument("--algos", default="mbac,sac,ddpg")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--devices", default="1,5", help="CPU device counts, comma-separated (each divides --seeds)")
    p.add_argument("--steps", type=int, default=300, help="timed environment steps per measurement")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--json")
    p.add_argument("--child", nargs=4, metavar=("TASK", "ALGO", "DEVICES", "STEPS"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        task, algo, devices, steps = args.child
        from dmlac_jax import use_cpu_devices

        use_cpu_devices(int(devices))
        C.disable_persistent_cache()
        print(json.dumps(measure(task, algo, args.seeds, int(steps))))
        return 0

    counts = [int(x) for x in args.devices.split(",")]
    bad = [n for n in counts if n < 1 or args.seeds % n]
    if bad:
        p.error(f"--devices {bad} must be counts >= 1 that divide --seeds {args.seeds}")
    record = {"command": C.command_line("benchmarks/host_devices.py", argv),
              "machine": C.machine_info(), "seeds": args.seeds, "runs": {}}
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    for task in args.tasks.split(","):
        for algo in args.algos.split(","):
            rows = []
            for rep in range(args.repeats):
                row = {}
                for n in (counts if rep % 2 == 0 else counts[::-1]):
                    cmd = [sys.executable, os.path.abspath(__file__), "--seeds", str(args.seeds),
                           "--child", task, algo, str(n), str(args.steps)]
                    out = subprocess.run(cmd, capture_output=True, text=True, cwd=C.REPO_ROOT, env=env)
                    if out.returncode:
                        sys.exit(f"{task} {algo} on {n} device(s) failed:\n{out.stderr[-3000:]}")
                    row[str(n)] = json.loads(out.stdout.strip().splitlines()[-1])
                    print(f"{task} {algo} {n} device(s), repeat {rep + 1}: {row[str(n)]['steps_per_second']:.2f} "
                          f"steps/s", flush=True)
                rows.append(row)
            record["runs"][f"{task}/{algo}"] = rows
            base = str(counts[0])
            line = f"{task} {algo}:"
            for n in map(str, counts):
                med = C.median(r[n]["steps_per_second"] for r in rows)
                ratio = C.median_ratio(rows, n, base)
                line += f" {n} device(s) {med:.2f} steps/s ({ratio:.2f}x);"
            print(line, flush=True)
    if args.json:
        C.write_json(args.json, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
