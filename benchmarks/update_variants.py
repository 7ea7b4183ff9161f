#!/usr/bin/env python
"""Interleaved timing, in one process, of the seed-vmapped agent update under implementation
variants that a config does not name: the sum tree's fan-out, XLA:CPU's vector width, Adam
per parameter leaf or over one flattened vector per network (``optax.flatten``), and the dense
layers' kernel gradient as ``x^T g`` (``networks.dense_product``) or by JAX's own transpose rule.

    python benchmarks/update_variants.py --fanouts 4,8,16,64              # DMLAC n=1 and DDPG, 5 seeds
    python benchmarks/update_variants.py --vector-widths 0,512 --algos dmlac1,dmlac5,ddpg
    python benchmarks/update_variants.py --fanouts 8,64 --seeds 1 --rounds 10 --json out.json
    python benchmarks/update_variants.py --optimizers per-leaf,flat --devices 5 --algos dmlac1,dmlac5,ddpg
    python benchmarks/update_variants.py --kernel-grads jax,xtg --devices 5 --algos dmlac1,dmlac5,ddpg

Every variant of an algorithm is compiled first (``jax.jit(jax.vmap(agent.update))``, U = 10,
thesis sizes, prioritized replay filled to capacity, state donated); then each round calls every
variant once, in turn, so the machine's drift is spread over all of them. Reported: the median
over rounds (after ``--warmup`` rounds) of ms per update per seed, and the ratio to the first
variant. Each sweep keeps the library's defaults for the others. ``--devices N`` gives the
process N CPU devices and shards every variant's seeds over them (all variants then are N-device
programs in an N-device process, so they compare fairly; ``benchmarks/cpu_devices.py`` compares
device counts).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as C  # noqa: E402


def _with_property(agent, name: str, suffix: str, change):
    """``agent`` as an instance of a subclass whose property ``name`` returns ``change`` of the
    original property's value (every field equal)."""
    cls = type(agent)
    original = getattr(cls, name).fget
    sub = type(f"{cls.__name__}{suffix}", (cls,), {name: property(lambda self: change(original(self)))})
    return sub(**{f.name: getattr(agent, f.name) for f in dataclasses.fields(agent)})


def with_fanout(agent, fanout: int):
    """``agent`` whose replay buffer's sum tree has fan-out ``fanout`` (everything else equal)."""
    return _with_property(agent, "replay_buffer", f"Fanout{fanout}",
                          lambda buffer: dataclasses.replace(buffer, fanout=fanout))


def with_flat_adam(agent):
    """``agent`` whose optimisers run over one flattened vector per network (``optax.flatten``:
    one fused Adam instead of one per parameter leaf; the same arithmetic, another state layout)."""
    import optax

    return _with_property(agent, "optimizers", "FlatAdam",
                          lambda optimizers: {k: optax.flatten(v) for k, v in optimizers.items()})


@contextlib.contextmanager
def kernel_gradients(kind: str):
    """While tracing inside this block, the dense layers compute their kernel gradient as
    ``x^T g`` (``"xtg"``, the library's ``networks.dense_product``) or with nn.Dense's own
    ``lax.dot_general`` and JAX's transpose rule (``"jax"``: ``g^T x``, then a transpose)."""
    import jax

    from dmlac_jax import networks

    original = networks.dense_dot_general
    if kind == "jax":
        networks.dense_dot_general = jax.lax.dot_general
    try:
        yield
    finally:
        networks.dense_dot_general = original


def parse_list(text: str | None) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()] if text else []


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algos", default="dmlac1,ddpg", help="comma list of ddpg | dmlac<n> (default %(default)s)")
    ap.add_argument("--fanouts", default=None, help="sum-tree fan-outs to compare, e.g. 4,8,16,64")
    ap.add_argument("--vector-widths", default=None,
                    help="Config.cpu_vector_width values to compare, e.g. 0,512 (0: XLA's default)")
    ap.add_argument("--optimizers", default=None, help="per-leaf and/or flat (optax.flatten around each Adam)")
    ap.add_argument("--kernel-grads", default=None,
                    help="jax and/or xtg: the dense layers' kernel gradient by JAX's transpose rule or as x^T g")
    ap.add_argument("--devices", type=int, default=1, help="CPU devices to shard every variant's seeds over")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    fanouts, widths = parse_list(args.fanouts), parse_list(args.vector_widths)
    optimizers = [x.strip() for x in args.optimizers.split(",") if x.strip()] if args.optimizers else []
    grads = [x.strip() for x in args.kernel_grads.split(",") if x.strip()] if args.kernel_grads else []
    if sum(map(bool, (fanouts, widths, optimizers, grads))) != 1:
        ap.error("give exactly one of --fanouts, --vector-widths, --optimizers and --kernel-grads")
    if any(o not in ("per-leaf", "flat") for o in optimizers):
        ap.error("--optimizers takes per-leaf and/or flat")
    if any(g not in ("jax", "xtg") for g in grads):
        ap.error("--kernel-grads takes jax and/or xtg")
    if args.seeds < 1 or args.rounds < 1 or args.warmup < 0:
        ap.error("--seeds and --rounds must be >= 1, --warmup >= 0")
    if args.devices < 1 or args.seeds % args.devices:
        ap.error(f"--devices must be >= 1 and divide --seeds={args.seeds}")
    if args.devices > 1:
        C.setup_devices(args.devices, args.seeds)  # before JAX's first computation

    from dmlac_jax.agents import make_agent

    C.disable_persistent_cache()
    t0 = time.perf_counter()
    results = []
    for algo in [a.strip() for a in args.algos.split(",") if a.strip()]:
        base = C.thesis_config(algo, batch_size=args.batch_size)
        variants, labels = {}, {}
        for value in fanouts or widths or optimizers or grads:
            tracing = contextlib.nullcontext()
            if fanouts:
                agent = with_fanout(make_agent(base, 3, [-2.0], [2.0]), value)
                name = f"fanout {value} (depth {agent.replay_buffer.depth})"
            elif widths:
                agent = make_agent(base.replace(cpu_vector_width=value), 3, [-2.0], [2.0])
                name = f"vector width {value or 'XLA default'}"
            elif optimizers:
                agent = make_agent(base, 3, [-2.0], [2.0])
                agent = with_flat_adam(agent) if value == "flat" else agent
                name = f"Adam {value}"
            else:
                agent = make_agent(base, 3, [-2.0], [2.0])
                tracing = kernel_gradients(value)
                name = {"jax": "kernel grad by JAX's rule (g^T x)", "xtg": "kernel grad x^T g"}[value]
            print(f"... compiling {algo}, {name}", flush=True)
            with tracing:  # compiled as train() would
                variants[name] = list(C.vmapped_update(agent, args.seeds, devices=args.devices))
            labels[name] = value
        times = C.time_interleaved(variants, args.rounds, args.warmup)
        per = {name: C.median(ts) / base.updates_per_step / args.seeds * 1e3 for name, ts in times.items()}
        first = next(iter(per.values()))
        rows = [[algo, name, f"{ms:.3f}", f"{ms / first:.3f}"] for name, ms in per.items()]
        print(C.format_table(["algo", "variant", "ms/update/seed", "ratio"], rows), flush=True)
        results.append({"algo": algo, "seeds": args.seeds, "devices": args.devices, "config": base.to_dict(),
                        "variants": [{"name": n, "value": labels[n], "ms_per_update_per_seed": per[n],
                                      "ratio_to_first": per[n] / first,
                                      "call_times_s": times[n]} for n in per]})
    if args.json:
        C.write_json(args.json, {"benchmark": "update_variants", "machine": C.machine_info(), "args": vars(args),
                                 "command": "python benchmarks/update_variants.py " + " ".join(sys.argv[1:]),
                                 "total_wall_s": time.perf_counter() - t0, "results": results})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
