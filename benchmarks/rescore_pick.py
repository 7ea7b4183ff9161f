"""How long does the original replay's per-step pick of the least recently scored entries take?

``replay="original"`` re-scores, after every step, the ``k`` entries of each priority stream whose
priorities were set longest ago (``ReplayBuffer.least_recently_scored``). This times that pick
beside a plain ``jax.lax.top_k`` over the int32 stamps (what it replaced), for ``--seeds`` seeds x
``--streams`` streams of ``--capacity`` stamps, vmapped, alternating the two, and checks that both
pick the same entries. Prints the median ms per call of each and their ratio.

    python benchmarks/rescore_pick.py                         # 10 seeds x 3 streams x 100,000, k = 100
    python benchmarks/rescore_pick.py --seeds 1 --json out.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import disable_persistent_cache, machine_info, median, write_json  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--streams", type=int, default=3)
    p.add_argument("--capacity", type=int, default=100_000)
    p.add_argument("-k", type=int, default=100)
    p.add_argument("--rounds", type=int, default=30)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    disable_persistent_cache()
    import jax
    import jax.numpy as jnp

    from dmlac_jax.replay import ReplayBuffer, example_transition

    buf = ReplayBuffer(args.capacity, num_streams=args.streams, alpha=1.0, eps=0.0, track_scoring=True)
    state = buf.init(example_transition(3, 1))
    # Distinct stamps per stream in a random order (a buffer after many rotations), above 2^30,
    # where float32 rounds up to 129 of them onto one value: the case the pick must get exact.
    keys = jax.random.split(jax.random.PRNGKey(0), args.seeds * args.streams)
    stamps = jax.vmap(lambda key: jax.random.permutation(key, args.capacity).astype(jnp.int32))(keys)
    stamps = stamps.reshape(args.seeds, args.streams, args.capacity) * 7 + 2**30
    states = jax.vmap(lambda s: state.replace(scored_at=s))(stamps)

    def library(states):
        return jax.vmap(lambda st: jnp.stack([buf.least_recently_scored(st, j, args.k)[0]
                                              for j in range(args.streams)]))(states)

    def int32_top_k(states):
        return jax.lax.top_k(-states.scored_at, args.k)[1]

    fns = {"least_recently_scored": jax.jit(library), "int32 top_k": jax.jit(int32_top_k)}
    picks = {name: jax.block_until_ready(fn(states)) for name, fn in fns.items()}
    same = bool(jnp.all(picks["least_recently_scored"] == picks["int32 top_k"]))
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(args.rounds):
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn(states))
            times[name].append(time.perf_counter() - t)
    med = {name: 1e3 * median(ts) for name, ts in times.items()}
    for name, ms in med.items():
        print(f"{name:>22}: {ms:8.2f} ms per call (median of {args.rounds})")
    print(f"{'ratio':>22}: {med['least_recently_scored'] / med['int32 top_k']:.3f}; same picks: {same}")
    if args.json:
        write_json(args.json, {"machine": machine_info(), "args": vars(args), "same_picks": same,
                               "median_ms": med, "times_s": times})
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
