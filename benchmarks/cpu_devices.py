#!/usr/bin/env python
"""The seed-vmapped update with its seeds sharded over 1..N CPU devices (``dmlac_jax.use_cpu_devices``,
what ``dmlac-jax train --cpu-devices`` sets), each device count in its own process.

    python benchmarks/cpu_devices.py --devices 1,5 --seeds 5 --algos dmlac1,dmlac5,ddpg
    python benchmarks/cpu_devices.py --devices 1,2,5,10 --seeds 10 --process-rounds 2
    python benchmarks/cpu_devices.py --devices 1,5 --same-process    # the biased in-process comparison

Why processes: a process whose CPU backend has several devices runs a one-device program slower
than a process with one device does, so timing 1 against 5 devices inside one 5-device process
flatters the split (``--same-process`` does exactly that, to show it). Each worker process gets exactly its device count, compiles the
update as ``train()`` does (``_common.vmapped_update``: thesis sizes, U = 10, prioritized replay
filled to capacity, state donated), and times ``--rounds`` calls after ``--warmup``; the device
counts are alternated process by process for ``--process-rounds`` rounds, so the machine's drift
is spread over all of them. Reported: the median over rounds of the per-process medians, in ms
per update per seed, and the ratio to the first count.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as C  # noqa: E402

RESULT_TAG = "CPU_DEVICES_RESULT "


def worker(spec: dict) -> dict:
    """``{algo: {str(count): timing}}`` in a process with ``spec["devices"]`` CPU devices, the
    seeds sharded over each of ``spec["counts"]`` (timed interleaved, call by call)."""
    import jax

    C.setup_devices(spec["devices"], spec["seeds"])
    C.disable_persistent_cache()
    from dmlac_jax.agents import make_agent

    assert len(jax.devices()) == spec["devices"], jax.devices()
    out = {}
    for algo in spec["algos"]:
        config = C.thesis_config(algo, **spec["overrides"])
        agent = make_agent(config, 3, [-2.0], [2.0])
        variants, compile_s = {}, {}
        for d in spec["counts"]:
            t = time.perf_counter()
            variants[d] = list(C.vmapped_update(agent, spec["seeds"], devices=d))
            compile_s[d] = time.perf_counter() - t
        times = C.time_interleaved(variants, spec["rounds"], spec["warmup"])
        out[algo] = {
            str(d): {"ms_per_update_per_seed": C.median(times[d]) / config.updates_per_step / spec["seeds"] * 1e3,
                     "compile_s": compile_s[d], "call_times_s": times[d], "peak_rss_mib": C.peak_rss_mib(),
                     "process_devices": len(jax.devices()),
                     "state_devices": len(jax.tree.leaves(variants[d][1])[0].sharding.device_set)}
            for d in variants}
    return out


def run_worker(spec: dict, timeout: float) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", json.dumps(spec)]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # the worker sets its own count
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=C.REPO_ROOT, env=env)
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG):])
    tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
    raise RuntimeError(f"worker with {spec['devices']} device(s) exited with {proc.returncode}:\n{tail}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--devices", default="1,5", help="CPU device counts, each dividing --seeds (default %(default)s)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--algos", default="dmlac1,ddpg", help="comma list of ddpg | dmlac<n> (default %(default)s)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a Config field (JSON values), e.g. --set batch_size=64")
    ap.add_argument("--rounds", type=int, default=15, help="timed calls per process (default %(default)s)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--process-rounds", type=int, default=3, help="alternations of the device counts")
    ap.add_argument("--same-process", action="store_true",
                    help="time every count in one process with the largest count of devices, interleaved "
                         "call by call (shows the bias of comparing inside one process)")
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per worker process")
    ap.add_argument("--json", default=None)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        print(RESULT_TAG + json.dumps(worker(json.loads(args.worker))), flush=True)
        return 0
    counts = [int(x) for x in args.devices.split(",") if x.strip()]
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    for a in algos:
        C.algo_fields(a)  # fail fast on a bad key
    if not counts or any(d < 1 or args.seeds % d for d in counts):
        ap.error(f"every --devices count must be >= 1 and divide --seeds={args.seeds}")
    if min(args.seeds, args.rounds, args.process_rounds) < 1 or args.warmup < 0:
        ap.error("--seeds, --rounds and --process-rounds must be >= 1, --warmup >= 0")

    t0 = time.perf_counter()
    runs: dict[int, list[dict]] = {d: [] for d in counts}
    base = {"seeds": args.seeds, "algos": algos, "overrides": C.parse_set(args.set), "rounds": args.rounds,
            "warmup": args.warmup}
    for r in range(args.process_rounds):
        processes = [(max(counts), counts)] if args.same_process else [(d, [d]) for d in counts]
        for devices, shard_counts in processes:
            res = run_worker({**base, "devices": devices, "counts": shard_counts}, args.timeout)
            for d in shard_counts:
                runs[d].append({a: res[a][str(d)] for a in algos})
                print(f"round {r + 1}, {d} device(s) in a {devices}-device process: " + ", ".join(
                    f"{a} {res[a][str(d)]['ms_per_update_per_seed']:.3f} ms" for a in algos), flush=True)
    rows, results = [], []
    for a in algos:
        per = {d: C.median([x[a]["ms_per_update_per_seed"] for x in runs[d]]) for d in counts}
        first = per[counts[0]]
        for d in counts:
            rounds = [x[a]["ms_per_update_per_seed"] for x in runs[d]]
            rows.append([a, args.seeds, d, f"{per[d]:.3f}", " ".join(f"{x:.3f}" for x in rounds),
                         f"{per[d] / first:.3f}"])
            results.append({"algo": a, "seeds": args.seeds, "devices": d, "ms_per_update_per_seed": per[d],
                            "rounds_ms": rounds, "ratio_to_first": per[d] / first,
                            "compile_s": [x[a]["compile_s"] for x in runs[d]]})
    print(C.format_table(["algo", "seeds", "devices", "ms/update/seed", "per process round", "ratio"], rows))
    if args.json:
        C.write_json(args.json, {"benchmark": "cpu_devices", "machine": C.machine_info(), "args": vars(args),
                                 "command": "python benchmarks/cpu_devices.py " + " ".join(sys.argv[1:]),
                                 "total_wall_s": time.perf_counter() - t0, "results": results,
                                 "runs": {str(d): v for d, v in runs.items()}})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
