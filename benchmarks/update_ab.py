#!/usr/bin/env python
"""How much faster (or slower) is one update with a setting changed? Two compiled updates of one
seed, A (the preset, with ``--base`` applied) and B (A with ``--set`` applied), called alternately
in one process from the same fresh state on the same keys, so that a noisy machine slows both alike.

Usage::

    python benchmarks/update_ab.py halfcheetah-v5 --set unroll_imagination=false [--base FIELD=VALUE ...]
                                   [--calls 30] [--profile 5] [--json out.json]

Prints each one's compile time and median update time, the median of the per-pair ratios A / B,
and how far B's state has drifted from A's after all the calls (the largest absolute difference
of any parameter: 0 when B computes the same bits). With ``--profile N``, N more calls of each
run under JAX's profiler and the trace's operations are summed by kind (XLA's names without
their numbers; thread time, so parallel operations add up, and a loop's own entry, ``while``,
spans its body's operations, which are counted too): where each update spends its time.
The observation and action sizes are the preset's env's.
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

HOST_EVENTS = ("ThunkExecutor", "$", "PjitFunction", "end: ", "CommonPjRtLoadedExecutable")


def operation_kind(name: str) -> str | None:
    """An XLA operation's kind, its trace name without the instance number (``copy.624`` ->
    ``copy``); ``None`` for the host's own events (dispatch, Python frames)."""
    if not name or name.startswith(HOST_EVENTS):
        return None
    return re.sub(r"\.\d+$", "", name)


def largest_difference(a, b) -> float:
    """The largest absolute difference between two states of the same structure and shapes."""
    import jax

    if jax.tree.structure(a) != jax.tree.structure(b):
        raise SystemExit("A's and B's states differ in structure (the --set changes the networks); "
                         "their drift cannot be compared")
    diffs = []
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape:
            raise SystemExit(f"A's and B's states differ in shape ({x.shape} vs {y.shape}); "
                             "their drift cannot be compared")
        diffs.append(float(np.max(np.abs(x - y))) if x.size else 0.0)
    return max(diffs)


def profile_by_kind(compiled, state_replay: list, key, calls: int) -> dict[str, dict[str, float]]:
    """``{kind: {"ms_per_update", "count_per_update"}}`` over ``calls`` traced calls (thread time)."""
    import jax

    keys = jax.block_until_ready(list(jax.random.split(key, calls)))  # split and sliced outside the trace
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for k in keys:
                state, replay, _ = compiled(*state_replay, k)
                jax.block_until_ready(state)
                state_replay[:] = [state, replay]
        found = glob.glob(os.path.join(d, "**", "perfetto_trace.json.gz"), recursive=True)
        if not found:
            raise SystemExit(f"JAX's profiler wrote no perfetto trace under {d}; run without --profile")
        with gzip.open(found[0]) as f:
            trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    total, count = collections.defaultdict(float), collections.Counter()
    for e in events:
        kind = operation_kind(e.get("name", "")) if e.get("ph") == "X" else None
        if kind is not None:
            total[kind] += e.get("dur", 0.0) / 1e3 / calls
            count[kind] += 1
    return {k: {"ms_per_update": total[k], "count_per_update": count[k] / calls}
            for k in sorted(total, key=total.get, reverse=True)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("preset")
    p.add_argument("--set", action="append", required=True, metavar="FIELD=VALUE", help="B's change (repeatable)")
    p.add_argument("--base", action="append", default=[], metavar="FIELD=VALUE",
                   help="a change to the preset that both A and B take (repeatable)")
    p.add_argument("--calls", type=int, default=30, help="timed calls of each (after 2 warm-up calls)")
    p.add_argument("--profile", type=int, default=0, metavar="N", help="trace N more calls of each")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.calls < 1:
        p.error("--calls must be >= 1")
    if args.profile < 0:
        p.error("--profile must be >= 0")
    changes, base = C.parse_set(args.set), C.parse_set(args.base)

    import jax

    from dmlac_jax import Config
    from roofline import build_update

    C.disable_persistent_cache()
    try:
        configs = {"A": Config.preset(args.preset, **base), "B": Config.preset(args.preset, **{**base, **changes})}
    except ValueError as e:
        raise SystemExit(str(e)) from None
    spec = C.env_spec(configs["A"])
    obs_dim, action_dim = spec.obs_dim, spec.action_dim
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
    drift = largest_difference(states["A"][0], states["B"][0])
    ratios = [a / b for a, b in zip(times["A"], times["B"])]
    out = {"preset": args.preset, "base": base, "changes": changes, "calls": args.calls,
           "command": C.command_line("benchmarks/update_ab.py", argv), "update_seconds": times,
           "median_ms": {n: 1e3 * C.median(t) for n, t in times.items()},
           "median_ratio_a_over_b": C.median(ratios), "max_parameter_difference": drift,
           "machine": C.machine_info()}
    print(f"{args.preset}, B = {changes}: update A {out['median_ms']['A']:.2f} ms, B {out['median_ms']['B']:.2f} ms "
          f"(medians of {args.calls}); A / B {out['median_ratio_a_over_b']:.2f}x; largest parameter "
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
