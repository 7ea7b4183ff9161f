#!/usr/bin/env python
"""Where one agent update's time goes, by kernel kind: a ``jax.profiler`` trace of the compiled,
seed-vmapped ``agent.update`` (U updates) at the thesis sizes, summed per kernel family.

    python benchmarks/profile_update.py                       # DMLAC n=1, 5 seeds, B=256, prioritized
    python benchmarks/profile_update.py --algo dmlac5 --seeds 1 --batch-size 64 --replay uniform
    python benchmarks/profile_update.py --kernels 30     # also the 30 slowest kernels, with their HLO
    python benchmarks/profile_update.py --devices 1      # the 5 seeds vmapped on one device

Kernel families are the XLA CPU thunk names without their numeric suffix (``ynn_fusion`` =
YNNPACK-fused matmuls, ``dot`` = plain matmul kernels, ``*exponential*`` fusions = ELU, ...); the
profiler adds overhead, so read the shares, not the absolute microseconds. The seeds are sharded
over CPU devices as ``dmlac-jax train`` shards them (``--devices auto``); with several devices the
trace's time is the sum over all devices' kernels (CPU time, not wall time).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as C  # noqa: E402

_HOST_EVENTS = ("ThunkExecutor", "$", "Pjit", "Common", "PjRt", "TaskDispatcher", "ParseArguments")


def family(name: str) -> str:
    return re.sub(r"[._]\d+$", "", name)


def kernel_times(trace_dir: str, by=family) -> tuple[collections.Counter, collections.Counter]:
    """Total microseconds and counts per kernel family (``by``: the name's grouping; ``str`` for
    single kernels) in the trace written to ``trace_dir``."""
    files = glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True)
    if not files:
        raise RuntimeError(f"no profiler trace under {trace_dir}")
    events = json.load(gzip.open(files[0]))["traceEvents"]
    total, count = collections.Counter(), collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or " " in name or name.startswith(_HOST_EVENTS):
            continue
        total[by(name)] += e["dur"]
        count[by(name)] += 1
    return total, count


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", default="dmlac1", help="ddpg | dmlac<n_step> (default dmlac1)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--replay", choices=("prioritized", "uniform"), default="prioritized")
    ap.add_argument("--devices", type=C.devices_arg, default="auto", metavar="auto|N",
                    help="CPU devices to shard the seeds over (default auto: dmlac_jax.cpu_devices_for(seeds))")
    ap.add_argument("--calls", type=int, default=3, help="profiled calls of the U-update function")
    ap.add_argument("--top", type=int, default=16)
    ap.add_argument("--kernels", type=int, default=0,
                    help="also list this many single kernels, slowest first, with their HLO output shape and op")
    args = ap.parse_args(argv)

    import jax

    C.setup_devices(args.devices, args.seeds)  # before JAX's first computation
    from dmlac_jax.agents import make_agent

    config = C.thesis_config(args.algo, batch_size=args.batch_size, replay=args.replay)
    agent = make_agent(config, 3, [-2.0], [2.0])
    devices = C.devices_for(args.devices, args.seeds)
    # compiled as train() would
    update, states, replays, keys = C.vmapped_update(agent, args.seeds, devices=devices)
    for _ in range(2):  # warm-up
        states, replays, metrics = update(states, replays, keys)
    jax.block_until_ready(metrics)
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(args.calls):
                states, replays, metrics = update(states, replays, keys)
            jax.block_until_ready(metrics)
        total, count = kernel_times(d)
        single, _ = kernel_times(d, by=str) if args.kernels else (None, None)
    n = args.calls * config.updates_per_step
    whole = sum(total.values())
    print(f"{args.algo}, {args.seeds} seed(s) on {devices} device(s), B={args.batch_size}, {args.replay} replay: "
          f"kernels of one (vmapped) update, {whole / n / 1e3:.2f} ms in the trace (all devices)")
    rows = [[k, f"{t / n:.1f}", f"{count[k] / n:.1f}", f"{t / whole:.1%}"] for k, t in total.most_common(args.top)]
    print(C.format_table(["kernel family", "us/update", "kernels/update", "share"], rows))
    if args.kernels:
        hlo = hlo_instructions(update.as_text())
        rows = [[k, f"{t / n:.1f}", f"{t / whole:.1%}", *hlo.get(k, ("?", "?"))]
                for k, t in single.most_common(args.kernels)]
        print(C.format_table(["kernel", "us/update", "share", "output", "HLO op (operands)"], rows))
    return 0


def hlo_instructions(hlo_text: str) -> dict[str, tuple[str, str]]:
    """``name -> (output type, op and its operands)`` of every instruction in an optimised HLO text."""
    out = {}
    for line in hlo_text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%(\S+) = (\S+) (\w[\w-]*)\(([^)]*)\)", line)
        if m:
            out[m.group(1)] = (m.group(2), f"{m.group(3)}({m.group(4)[:80]})")
    return out


if __name__ == "__main__":
    raise SystemExit(main())
