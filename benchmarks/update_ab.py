#!/usr/bin/env python
"""How much faster (or slower) is one update with a setting changed? Two compiled updates of one
seed, A (the preset as it is) and B (``--set`` applied), called alternately in one process from
the same fresh state on the same keys, so that a noisy machine slows both alike.

Usage::

    python benchmarks/update_ab.py halfcheetah-v5 --set unroll_imagination=true [--calls 30]
                                   [--profile 5] [--json out.json]

Prints each one's compile time and median update time, the median of the per-pair ratios A / B,
and how far B's state has drifted from A's after all the calls (the largest absolute difference
of any parameter: 0 when B computes the same bits). With ``--profile N``, N more calls of each
run under JAX's profiler and the trace's operations are summed by kind (XLA's names without
their numbers; thread time, so parallel operations add up, and a loop's own entry, ``while``,
spans its body's operations, which are counted too): where each update spends its time.
A standard preset's observation and action sizes are its Gymnasium env's.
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
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

ENV_DIMS = {"pendulum-v1": (3, 1), "mountaincar-v0": (2, 1), "reacher-v5": (10, 2), "halfcheetah-v5": (17, 6)}


def profile_by_kind(compiled, state_replay: list, key, calls: int) -> dict[str, dict[str, float]]:
    """``{kind: {"ms_per_update", "count_per_update"}}`` over ``calls`` traced calls (thread time)."""
    import jax

    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for _ in range(calls):
                key, k = jax.random.split(key)
                state, replay, _ = compiled(*state_replay, k)
                jax.block_until_ready(state)
                state_replay[:] = [state, replay]
        with gzip.open(glob.glob(os.path.join(d, "**", "perfetto_trace.json.gz"), recursive=True)[0]) as f:
            trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    total, count = collections.defaultdict(float), collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or name.startswith(("ThunkExecutor", "$", "PjitFunction", "end: ")):
            continue
        kind = re.sub(r"[.\d]+$", "", name)
        total[kind] += e.get("dur", 0.0) / 1e3 / calls
        count[kind] += 1
    return {k: {"ms_per_update": total[k], "count_per_update": count[k] / calls}
            for k in sorted(total, key=total.get, reverse=True)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("preset", choices=sorted(ENV_DIMS))
    p.add_argument("--set", action="append", required=True, metavar="FIELD=VALUE", help="B's change (repeatable)")
    p.add_argument("--calls", type=int, default=30, help="timed calls of each (after 2 warm-up calls)")
    p.add_argument("--profile", type=int, default=0, metavar="N", help="trace N more calls of each")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.calls < 1:
        p.error("--calls must be >= 1")
    if args.profile < 0:
        p.error("--profile must be >= 0")
    changes = C.parse_set(args.set)

    import jax

    from dmlac_jax import Config
    from roofline import build_update

    C.disable_persistent_cache()
    obs_dim, action_dim = ENV_DIMS[args.preset]
    configs = {"A": Config.preset(args.preset), "B": Config.preset(args.preset, **changes)}
    built = {name: build_update(config, obs_dim, action_dim) for name, config in configs.items()}
    states = {name: [b[2], b[3]] for name, b in built.items()}
    times: dict[str, list[float]] = {"A": [], "B": []}
    key = jax.random.PRNGKey(2)
    for i in range(args.calls + 2):
        key, k = jax.random.split(key)
        order = ("A", "B") if i % 2 == 0 else ("B", "A")
        for name in order:
            t = time.perf_counter()
            state, replay, _ = built[name][1](*states[name], k)
            jax.block_until_ready(state)
            if i >= 2:
                times[name].append(time.perf_counter() - t)
            states[name] = [state, replay]
    drift = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
                for a, b in zip(jax.tree.leaves(states["A"][0]), jax.tree.leaves(states["B"][0])))
    ratios = [a / b for a, b in zip(times["A"], times["B"])]
    out = {"preset": args.preset, "changes": changes, "calls": args.calls,
           "compile_seconds": {n: b[4] for n, b in built.items()},
           "update_seconds": times, "median_ms": {n: 1e3 * C.median(t) for n, t in times.items()},
           "median_ratio_a_over_b": C.median(ratios), "max_parameter_difference": drift,
           "machine": C.machine_info()}
    print(f"{args.preset}, B = {changes}: update A {out['median_ms']['A']:.2f} ms, B {out['median_ms']['B']:.2f} ms "
          f"(medians of {args.calls}); A / B {out['median_ratio_a_over_b']:.2f}x; compile A "
          f"{out['compile_seconds']['A']:.1f} s, B {out['compile_seconds']['B']:.1f} s; largest parameter "
          f"difference after {args.calls + 2} updates {drift:.3g}")
    if args.profile:
        out["profile"] = {}
        for name in ("A", "B"):
            kinds = profile_by_kind(built[name][1], states[name], jax.random.PRNGKey(3), args.profile)
            out["profile"][name] = kinds
            print(f"{name}: thread time per update by kind of operation ({args.profile} traced calls), top 8:")
            for kind, v in list(kinds.items())[:8]:
                print(f"  {v['ms_per_update']:8.2f} ms  {v['count_per_update']:7.0f} per update  {kind}")
    if args.json:
        C.write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
