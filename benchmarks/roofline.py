#!/usr/bin/env python
"""How close one DMLAC / DDPG update comes to this machine's dense-matmul speed.

    python benchmarks/roofline.py                        # thesis sizes, all parts, one seed
    python benchmarks/roofline.py --seeds 5 --json results/roofline.json   # 5 seeds on 5 CPU devices
    python benchmarks/roofline.py --seeds 5 --devices 1    # 5 seeds vmapped on one device
    python benchmarks/roofline.py --variants mbac --skip-replay   # the model-based agent (pendulum-v1)
    python benchmarks/roofline.py --variants dmlac1 --calls 3 --set batch_size=32 \
        --set 'policy_hidden=[32,32]' --set 'value_hidden=[32,32]' --set embed_dim=32 \
        --set 'sa_hidden=[32]' --set replay_capacity=1000     # a tiny smoke run

Parts:
(a) the analytic FLOPs of one update per term (``flops.update_flops``) and a cross-check against
    XLA: ``cost_analysis()["flops"]`` of ``jax.jit(agent.update)`` and a trip-count-aware count of
    the ``dot`` instructions in the optimised HLO (``flops.hlo_stats``);
(b) the matmul rate this machine reaches on exactly the matrix products of one update: every
    distinct shape timed alone on operands that stay in cache (batched over seeds, as ``vmap``
    makes it, and sharded over the same devices as the update), summed over the update's
    products; a 1024^3 matmul for reference;
(c) the measured time of ``jax.jit(agent.update)`` (U updates, ``--seeds`` vmapped seeds sharded
    over ``--devices`` CPU devices as ``dmlac-jax train`` shards them (default ``cpu_devices_for(seeds)``), a
    filled 100,000 replay, buffers donated as in training), timed interleaved with (b), and what it
    implies: achieved GFLOP/s, the roofline fraction, and the thesis' 5-seed Pendulum protocol;
    plus variants (uniform vs prioritized replay, n_step 1 vs 5), a replay-only (sum-tree)
    micro-benchmark and a trip-weighted HLO op count.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from functools import partial
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as C  # noqa: E402
from flops import (hlo_matmuls, hlo_stats, matmul_flops, matmuls, param_counts, update_flops,  # noqa: E402,F401
                   xla_cost_flops)

# The thesis' 5-seed Pendulum protocol: 2,500 steps, learning starts at 256, U = 10.
PROTOCOL = {"total_steps": 2_500, "learning_starts": 256, "updates_per_step": 10, "seeds": 5}
# DMLAC's updates start at t = learning_starts (t >= 256), so 2,500 - 256 = 2,244 updating steps.
PROTOCOL_UPDATES = (PROTOCOL["total_steps"] - PROTOCOL["learning_starts"]) * PROTOCOL["updates_per_step"] * PROTOCOL["seeds"]

DEFAULT_VARIANTS = ("dmlac1", "dmlac1-uniform", "dmlac5", "dmlac5-uniform", "ddpg", "ddpg-uniform")
ENV_DIMS = {"pendulum": (3, 1), "reacher": (11, 2), "mountaincar": (2, 1)}


def variant_config(name: str, overrides: dict[str, Any]):
    """``<algo key>[-uniform]`` at the thesis sizes, plus ``overrides``."""
    key, _, replay = name.partition("-")
    fields = dict(overrides)
    if replay:
        if replay not in ("uniform", "prioritized"):
            raise ValueError(f"variant {name!r}: the suffix must be -uniform or -prioritized")
        fields["replay"] = replay
    return C.thesis_config(key, **fields)


# ------------------------------------------------------------------------------ (a) analytic


def analytic_table(config, obs_dim: int, action_dim: int) -> tuple[str, dict[str, int]]:
    terms = update_flops(config, obs_dim, action_dim)
    total = sum(terms.values())
    rows = [[k, f"{v:,}", f"{v / 1e6:.3f}", f"{100 * v / total:.1f}"] for k, v in terms.items()]
    rows.append(["TOTAL", f"{total:,}", f"{total / 1e6:.3f}", "100.0"])
    return C.format_table(["term", "FLOPs", "MFLOP", "%"], rows), terms


# --------------------------------------------------------------------------- (b) matmul rates


def _rand(seed: int, shape):
    """Standard-normal float32 operands, drawn with numpy (an eager ``jax.random`` draw would
    compile a program for every new shape)."""
    import jax.numpy as jnp
    import numpy as np

    return jnp.asarray(np.random.default_rng(seed).standard_normal(shape, dtype=np.float32))


def hot_product_fn(m: int, k: int, n: int, seeds: int = 1, reps: int = 20, devices: int = 1):
    """A blocking callable that runs ``reps`` times one ``[m, k] x [k, n]`` product (batched
    ``[seeds, m, k] x [seeds, k, n]``, as ``vmap`` over seeds makes it, when ``seeds > 1``, and
    sharded over ``devices`` devices as the update's seeds are) on the same operands, which stay
    in cache: the fastest this machine computes that shape. An ``optimization_barrier`` on the
    operands in every iteration keeps XLA from hoisting the loop-invariant product out of the
    loop."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    seed = m * 7919 + k * 31 + n
    a, b = _rand(2 * seed, (seeds, m, k)), _rand(2 * seed + 1, (seeds, k, n))
    c = jnp.asarray(np.zeros((seeds, m, n), np.float32))
    sharding = C.seed_sharding(devices)
    if sharding is not None:
        a, b, c = jax.device_put((a, b, c), sharding)

    @partial(jax.jit, in_shardings=sharding, out_shardings=sharding)
    def f(a, b, c):
        def body(_, state):
            a, b, _ = state
            a, b = jax.lax.optimization_barrier((a, b))
            return a, b, jnp.einsum("smk,skn->smn", a, b)

        return jax.lax.fori_loop(0, reps, body, (a, b, c))[2]

    run = lambda: jax.block_until_ready(f(a, b, c))  # noqa: E731
    run()  # compile
    return run


class SameShapesRoofline:
    """The matrix products of one update (``flops.matmuls``), grouped by shape; :meth:`sample`
    times every shape once (:func:`hot_product_fn`), :meth:`summary` sums the medians over the
    update: the time one update's products take at the best rate this machine reaches on them."""

    def __init__(self, records, seeds: int = 1, reps: int = 20, devices: int = 1):
        counts: Counter = Counter()
        for r in records:
            counts[(r.m, r.k, r.n)] += r.count
        self.seeds, self.reps, self.devices = seeds, reps, devices
        self.shapes = sorted(counts.items(), key=lambda kv: -kv[0][0] * kv[0][1] * kv[0][2] * kv[1])
        self.runs = [hot_product_fn(m, k, n, seeds, reps, devices) for (m, k, n), _ in self.shapes]
        self.times: list[list[float]] = [[] for _ in self.shapes]

    def sample(self) -> None:
        for run, times in zip(self.runs, self.times):
            t = time.perf_counter()
            run()
            times.append((time.perf_counter() - t) / self.reps / self.seeds)

    def summary(self) -> dict[str, Any]:
        per_shape, total_s, flops = [], 0.0, 0
        for ((m, k, n), count), times in zip(self.shapes, self.times):
            t = C.median(times)
            per_shape.append({"m": m, "k": k, "n": n, "count_per_update": count, "seconds_per_matmul": t,
                              "gflops": 2 * m * k * n / t / 1e9})
            total_s += count * t
            flops += count * 2 * m * k * n
        return {"seeds": self.seeds, "devices": self.devices, "matmuls": sum(c for _, c in self.shapes), "flops": flops,
                "median_s": total_s, "gflops": flops / total_s / 1e9, "samples": len(self.times[0]),
                "per_shape": per_shape}


def reference_matmul(calls: int, size: int = 1024) -> dict[str, Any]:
    import jax
    import jax.numpy as jnp

    a, b = _rand(1, (size, size)), _rand(2, (size, size))
    f = jax.jit(jnp.dot)
    times = C.time_calls(lambda: jax.block_until_ready(f(a, b)), calls, warmup=2)
    t = C.median(times)
    return {"size": size, "median_s": t, "gflops": 2 * size ** 3 / t / 1e9, "times_s": times}


# ------------------------------------------------------------------------- (c) update timing


def build_update(config, obs_dim: int, action_dim: int, seeds: int = 1, devices: int = 1):
    """The agent, a compiled ``jax.jit(agent.update)`` (``jax.vmap``-ed over ``seeds`` when
    ``seeds > 1``, sharded over ``devices``; state and replay donated, as inside the training scan)
    and its inputs: fresh agents and replay buffers filled to capacity."""
    import jax

    from dmlac_jax.agents import make_agent
    from dmlac_jax.training.compile import compiler_options

    low = [-1.0] * action_dim
    high = [1.0] * action_dim
    if obs_dim == 3 and action_dim == 1:  # Pendulum's torque range
        low, high = [-2.0], [2.0]
    agent = make_agent(config, obs_dim, low, high)
    t = time.perf_counter()
    if seeds == 1:
        replay = C.filled_replay(agent)
        t = time.perf_counter()
        state, key = agent.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1)
        update = jax.jit(agent.update, donate_argnums=(0, 1))
        compiled = update.lower(state, replay, key).compile(compiler_options=compiler_options(config))
    else:  # the compile time then includes filling the replay (~0.1 s)
        compiled, state, replay, key = C.vmapped_update(agent, seeds, devices=devices)
    compile_s = time.perf_counter() - t
    return agent, compiled, state, replay, compile_s


def time_update(compiled, state, replay, calls: int, seeds: int = 1,
                roofline: SameShapesRoofline | None = None, devices: int = 1) -> dict[str, Any]:
    """Wall time of ``calls`` calls of the compiled U-update (after two warm-up calls). With a
    ``roofline``, every update call is followed by one :meth:`SameShapesRoofline.sample`, so that
    the roofline and the update are measured interleaved, in the same state of a noisy machine."""
    import jax

    key = jax.random.PRNGKey(2)
    times = []
    for i in range(calls + 2):  # two warm-up calls
        key, k = jax.random.split(key)
        if seeds > 1:
            k = jax.random.split(k, seeds)
            if devices > 1:
                k = jax.device_put(k, C.seed_sharding(devices))
        t = time.perf_counter()
        state, replay, metrics = compiled(state, replay, k)
        jax.block_until_ready((state, replay, metrics))
        if i >= 2:
            times.append(time.perf_counter() - t)
        if roofline is not None and i >= 2:
            roofline.sample()
    finite = all(bool(jax.numpy.all(jax.numpy.isfinite(v))) for v in metrics.values())
    return {"times_s": times, "median_s": C.median(times), "metrics_finite": finite}


def time_replay_only(agent, calls: int, seeds: int = 1, devices: int = 1) -> dict[str, Any]:
    """The replay work of U updates alone (vmapped over ``seeds``): per update, each stream draws a
    minibatch (sum-tree descent + gather) and writes back B new priorities (sum-tree refresh);
    uniform replay draws one minibatch (DMLAC shares it) and writes nothing."""
    import jax
    import jax.numpy as jnp

    from dmlac_jax.agents.common import draw

    c = agent.config
    buffer = agent.replay_buffer
    streams = list(range(buffer.num_streams)) if agent.prioritized else [None]

    def one(replay, key):
        total = jnp.zeros(())
        for stream, k in zip(streams, jax.random.split(key, len(streams))):
            sample = draw(buffer, replay, k, c.batch_size, stream, c.per_beta)
            errors = jnp.sum(sample.batch.obs, -1) + sample.batch.reward  # consume the gathered batch
            total = total + jnp.sum(errors * sample.weights)
            if stream is not None:
                replay = buffer.update_priorities(replay, stream, sample.indices, errors)
        return replay, total

    def scan(replay, key):
        return jax.lax.scan(one, replay, jax.random.split(key, c.updates_per_step))

    sharding = C.seed_sharding(devices)
    replay = C.stack_seeds(C.filled_replay(agent), seeds)
    if sharding is not None:
        replay = jax.device_put(replay, sharding)

    def keys(k):
        k = jax.random.split(k, seeds)
        return k if sharding is None else jax.device_put(k, sharding)

    f = jax.jit(jax.vmap(scan), donate_argnums=(0,), in_shardings=sharding, out_shardings=sharding)
    f = f.lower(replay, keys(jax.random.PRNGKey(0))).compile()
    key = jax.random.PRNGKey(3)
    times = []
    for i in range(calls + 2):
        key, k = jax.random.split(key)
        t = time.perf_counter()
        replay, total = f(replay, keys(k))
        jax.block_until_ready((replay, total))
        if i >= 2:
            times.append((time.perf_counter() - t) / seeds)
    return {"times_s": times, "median_s": C.median(times), "streams": len(streams) if agent.prioritized else 0}


# ------------------------------------------------------------------------------------- main


def analyse_variant(name: str, overrides: dict[str, Any], obs_dim: int, action_dim: int,
                    args) -> dict[str, Any]:
    config = variant_config(name, overrides)
    u, seeds = config.updates_per_step, args.seeds
    terms = update_flops(config, obs_dim, action_dim)
    total = sum(terms.values())
    mm = matmul_flops(config, obs_dim, action_dim)
    devices = C.devices_for(args.devices, seeds)
    agent, compiled, state, replay, compile_s = build_update(config, obs_dim, action_dim, seeds, devices)
    # A sharded program's HLO and cost analysis are one device's: seeds / devices seeds.
    xla = xla_cost_flops(compiled) * devices
    hs = hlo_stats(compiled.as_text())
    hs = {k: v * devices if k in ("dot_flops", "network_dot_flops", "dot_flops_once") else v
          for k, v in hs.items()}
    for key in ("dot_flops_by_category", "dot_flops_once_by_category"):
        hs[key] = {k: v * devices for k, v in hs[key].items()}
    roof = None if args.skip_matmul else SameShapesRoofline(matmuls(config, obs_dim, action_dim), seeds,
                                                            devices=devices)
    timing = time_update(compiled, state, replay, args.calls, seeds, roof, devices)
    per_update = timing["median_s"] / u / seeds  # per update per seed
    out = {
        "variant": name, "seeds": seeds, "devices": devices, "config": config.to_dict(), "obs_dim": obs_dim,
        "action_dim": action_dim, "params": param_counts(config, obs_dim, action_dim), "terms": terms,
        "analytic_total": total, "analytic_matmul": mm, "compile_s": compile_s,
        "xla": {  # FLOPs per seed (a vmapped program computes all seeds' products)
            "cost_analysis_flops": xla / seeds,
            "cost_analysis_flops_div_U": xla / u / seeds,
            "hlo_dot_flops_per_update": hs["dot_flops"] / u / seeds,
            "hlo_network_dot_flops_per_update": hs["network_dot_flops"] / u / seeds,
            "hlo_dot_flops_loop_bodies_once": hs["dot_flops_once"] / seeds,
            "hlo_non_dot_flops_once": (xla - hs["dot_flops_once"]) / seeds,
            "hlo_dots": hs["dots"],
            "hlo_dot_flops_by_category_per_update": {k: v / u / seeds for k, v in hs["dot_flops_by_category"].items()},
            "unknown_trip_counts": hs["unknown_trip_counts"],
        },
        "hlo_ops_per_update": {k: v / u for k, v in hs["executed_ops"].items()},
        "hlo_ops_per_update_total": hs["executed_ops_total"] / u,
        "hlo_copy_bytes_per_update": hs["copy_bytes"] / u,
        "hlo_largest_copies": hs["largest_copies"],
        "while_loops": hs["while_loops"],
        "timing": {**timing, "per_update_s": per_update,
                   "achieved_gflops": total / per_update / 1e9},
    }
    if not args.skip_replay:
        out["replay_only"] = time_replay_only(agent, args.calls, seeds, devices)
        out["replay_only"]["per_update_s"] = out["replay_only"]["median_s"] / u
    if not args.skip_matmul:
        rates = roof.summary()
        out["matmul_rates"] = rates
        rate = mm / rates["median_s"]  # FLOP/s on this update's shapes
        out["roofline"] = {
            "same_shapes_gflops": rate / 1e9,
            "matmul_time_per_update_s": rates["median_s"],
            "roofline_fraction": (total / per_update) / rate,
            "matmul_share_of_update_time": rates["median_s"] / per_update,
        }
    return out


def analyse_hlo_variant(name: str, overrides: dict[str, Any], args) -> dict[str, Any]:
    """``mbac[-<preset>]`` (default preset ``pendulum-v1``), one seed: an agent without an analytic
    FLOP count. Its matrix products are read off the compiled update's optimised HLO
    (``flops.hlo_matmuls``, loop trip counts included), timed shape by shape as in (b), and
    interleaved with the update as in (c). The fraction is the products' time at those rates over
    the update's measured time."""
    from dmlac_jax import Config

    _, _, preset = name.partition("-")
    config = Config.preset(preset or "pendulum-v1", **overrides)
    spec = C.env_spec(config)
    obs_dim, action_dim = spec.obs_dim, spec.action_dim
    u = config.updates_per_step
    _, compiled, state, replay, compile_s = build_update(config, obs_dim, action_dim, 1, 1)
    records = hlo_matmuls(compiled.as_text(), per=u)
    roof = SameShapesRoofline(records, 1, devices=1)
    timing = time_update(compiled, state, replay, args.calls, 1, roof, 1)
    per_update = timing["median_s"] / u
    rates = roof.summary()
    mm = sum(r.flops for r in records)
    return {"variant": name, "kind": "hlo", "config": config.to_dict(), "compile_s": compile_s,
            "hlo_dot_flops_per_update": mm, "products_per_update": sum(r.count for r in records),
            "timing": {**timing, "per_update_s": per_update, "achieved_gflops": mm / per_update / 1e9},
            "matmul_rates": rates,
            "roofline": {"same_shapes_gflops": mm / rates["median_s"] / 1e9,
                         "matmul_time_per_update_s": rates["median_s"],
                         "roofline_fraction": rates["median_s"] / per_update}}


def report_hlo(r: dict[str, Any]) -> str:
    t, roof = r["timing"], r["roofline"]
    return (f"{r['variant']}: one update {1e3 * t['per_update_s']:.2f} ms (median of {len(t['times_s'])} calls), "
            f"{r['hlo_dot_flops_per_update'] / 1e9:.3f} GFLOP of matrix products ({r['products_per_update']:.0f} "
            f"products) -> {t['achieved_gflops']:.1f} GFLOP/s; the same shapes alone run at "
            f"{roof['same_shapes_gflops']:.1f} GFLOP/s ({1e3 * roof['matmul_time_per_update_s']:.2f} ms): "
            f"roofline fraction {roof['roofline_fraction']:.2f}")


def report(results: list[dict[str, Any]], reference: dict[str, Any] | None) -> str:
    lines, seen = [], set()
    for r in results:
        c = r["config"]
        key = (c["algo"], c["n_step"])
        if key in seen:  # the analytic count does not depend on the replay kind
            continue
        seen.add(key)
        lines.append(f"\n=== analytic FLOPs of one update: {c['algo']} n_step={c['n_step']} (B={c['batch_size']}, "
                     f"obs={r['obs_dim']}, act={r['action_dim']}, params={sum(r['params'].values()):,}) ===")
        lines.append(analytic_table(_cfg(r), r["obs_dim"], r["action_dim"])[0])
    lines.append("\n--- (a) analytic vs XLA, FLOPs per update ---")
    rows = []
    for r in results:
        x = r["xla"]
        net = x["hlo_network_dot_flops_per_update"]
        rows.append([r["variant"], C.fmt(r["analytic_total"] / 1e6), C.fmt(r["analytic_matmul"] / 1e6),
                     C.fmt(net / 1e6), f"{net / r['analytic_matmul']:.3f}",
                     C.fmt((x["hlo_dot_flops_per_update"] - net) / 1e6),
                     C.fmt(x["cost_analysis_flops"] / 1e6), C.fmt(x["cost_analysis_flops_div_U"] / 1e6),
                     f"{x['cost_analysis_flops'] / r['analytic_total']:.3f}"])
    lines.append(C.format_table(["variant", "analytic MF", "analytic matmul MF", "HLO net dots/U MF",
                                 "net dots/matmul", "HLO replay dots/U MF", "cost_analysis MF",
                                 "cost_analysis/U MF", "cost_analysis/analytic"], rows))
    lines.append("HLO dots: trip-count-weighted dot FLOPs of the optimised HLO / U (net = network layers; replay ="
                 "\nthe sum tree's prefix-sum matmuls, not in the analytic count). cost_analysis counts each"
                 "\nwhile-loop body ONCE (the U-update scan, the n-step imagination scan, ...), so it is ~one update,"
                 "\nnot U (dividing by U is wrong), with the imagination counted as one step; beyond that it adds"
                 "\nelementwise work (activations, biases, losses, replay arithmetic).")

    lines.append("\n--- (b) matmul rates on this machine ---")
    if reference:
        lines.append(f"reference {reference['size']}^3 f32 matmul: {reference['gflops']:.1f} GFLOP/s "
                     f"({reference['median_s'] * 1e3:.2f} ms)")
    rows = []
    for r in results:
        m = r.get("matmul_rates")
        if m:
            rows.append([r["variant"], m["matmuls"], C.fmt(m["gflops"]), C.fmt(m["median_s"] * 1e3), m["samples"]])
    if rows:
        lines.append(C.format_table(["variant", "matmuls", "same-shapes GF/s", "matmul ms/update", "samples"], rows))
        lines.append("same shapes: every distinct product of one update timed alone on operands that stay in cache\n"
                     "(the fastest this machine computes it; batched over seeds as vmap makes it), summed over\n"
                     "the update; timed interleaved with the update (one sample after every update call).")
        r = next(r for r in results if r.get("matmul_rates"))
        lines.append(f"\nper-shape rates ({r['variant']}; sorted by FLOPs per update; per seed):")
        rows = [[f"[{s['m']},{s['k']}]x[{s['k']},{s['n']}]", s["count_per_update"],
                 C.fmt(s["seconds_per_matmul"] * 1e6), C.fmt(s["gflops"])] for s in r["matmul_rates"]["per_shape"]]
        lines.append(C.format_table(["shape", "per update", "us each", "GF/s"], rows))

    seeds = results[0]["seeds"] if results else 1
    devices = results[0]["devices"] if results else 1
    lines.append(f"\n--- (c) measured jax.jit(agent.update), {seeds} seed(s) on {devices} device(s) (times per "
                 "seed), filled replay, "
                 "donated buffers; the same-shapes matmul set timed interleaved with it ---")
    rows = []
    for r in results:
        t, rf = r["timing"], r.get("roofline", {})
        ro = r.get("replay_only")
        rows.append([r["variant"], C.fmt(r["compile_s"]), C.fmt(r["analytic_total"] / 1e6),
                     C.fmt(t["per_update_s"] * 1e3), C.fmt(t["achieved_gflops"]),
                     C.fmt(rf.get("same_shapes_gflops")), f"{rf['roofline_fraction']:.3f}" if rf else "-",
                     C.fmt(rf["matmul_time_per_update_s"] * 1e3) if rf else "-",
                     C.fmt(ro["per_update_s"] * 1e3) if ro else "-",
                     C.fmt(r["hlo_ops_per_update_total"])])
    lines.append(C.format_table(["variant", "compile s", "MFLOP/update", "ms/update", "achieved GF/s",
                                 "same-shapes GF/s", "roofline frac", "matmul-only ms", "replay-only ms",
                                 "HLO ops/update"], rows))

    lines.append("\n--- where the time of one update goes (ms) ---")
    rows = []
    for r in results:
        per = r["timing"]["per_update_s"] * 1e3
        mm = r["roofline"]["matmul_time_per_update_s"] * 1e3 if "roofline" in r else None
        rp = r["replay_only"]["per_update_s"] * 1e3 if "replay_only" in r else None
        rest = per - mm - rp if mm is not None and rp is not None else None
        rows.append([r["variant"], C.fmt(per), C.fmt(mm), C.fmt(rp), C.fmt(rest)])
    lines.append(C.format_table(["variant", "measured", "matmuls (same shapes)", "replay (sum tree, gathers)",
                                 "rest (elementwise, Adam, dispatch)"], rows))
    by_name = {r["variant"]: r for r in results}
    for a, b, what in (("dmlac1", "dmlac1-uniform", "prioritized - uniform (DMLAC n=1)"),
                       ("dmlac5", "dmlac5-uniform", "prioritized - uniform (DMLAC n=5)"),
                       ("ddpg", "ddpg-uniform", "prioritized - uniform (DDPG)"),
                       ("dmlac5", "dmlac1", "n_step 5 - n_step 1 (prioritized)")):
        if a in by_name and b in by_name:
            d = (by_name[a]["timing"]["per_update_s"] - by_name[b]["timing"]["per_update_s"]) * 1e3
            lines.append(f"{what}: {d:+.3f} ms/update")
    lines.append("\nHLO op counts (trip-weighted top-level instructions = kernels the CPU runtime launches):")
    for r in results:
        top = list(r["hlo_ops_per_update"].items())[:8]
        big = [c for c in r["hlo_largest_copies"] if c["bytes_total"] >= 1e5][:3]
        lines.append(f"  {r['variant']}: {r['hlo_ops_per_update_total']:.0f} ops/update ("
                     + ", ".join(f"{k} {v:.0f}" for k, v in top)
                     + f"); copies write {r['hlo_copy_bytes_per_update'] / 1e6:.2f} MB/update"
                     + ("; largest: " + ", ".join(f"{c['instructions']}x {c['shape']} x{c['runs']:.0f} runs"
                                                  for c in big) if big else ""))

    lines.append(f"\n--- thesis protocol: {PROTOCOL['seeds']} seeds x ({PROTOCOL['total_steps']} - "
                 f"{PROTOCOL['learning_starts']}) steps x U={PROTOCOL['updates_per_step']} = {PROTOCOL_UPDATES:,} updates ---")
    rows = []
    for r in results:
        flops = r["analytic_total"] * PROTOCOL_UPDATES
        measured = r["timing"]["per_update_s"] * PROTOCOL_UPDATES
        roof = flops / (r["roofline"]["same_shapes_gflops"] * 1e9) if "roofline" in r else None
        peak = flops / (reference["gflops"] * 1e9) if reference else None
        rows.append([r["variant"], C.fmt(flops / 1e12), C.fmt(measured), C.fmt(roof),
                     f"{measured / roof:.2f}x" if roof else "-", C.fmt(peak)])
    lines.append(C.format_table(["variant", "TFLOP", f"measured s ({seeds}-seed rate)", "roofline s (same shapes)",
                                 "measured / roofline", "s at 1024^3 rate"], rows))
    lines.append(f"measured = updates x the {seeds}-seed time per update per seed (updates only: no env steps, "
                 "acting or storing).")
    return "\n".join(lines)


def _cfg(r):
    from dmlac_jax import Config

    return Config.from_dict(r["config"])


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                   help="comma list of <ddpg|dmlac<n>>[-uniform] or mbac[-<preset>] (default: %(default)s)")
    p.add_argument("--env", default="pendulum", choices=sorted(ENV_DIMS),
                   help="observation/action sizes to use (default: %(default)s = 3/1)")
    p.add_argument("--calls", type=int, default=20, help="timed calls per measurement (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=1,
                   help="seeds vmapped in one update, as in training (default: %(default)s); the "
                        "same-shapes matmuls are then batched over seeds too, and times are per seed")
    p.add_argument("--devices", type=C.devices_arg, default="auto", metavar="auto|N",
                   help="CPU devices to shard the seeds over, as `dmlac-jax train --cpu-devices` "
                        "(default auto: dmlac_jax.cpu_devices_for(seeds))")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a Config field (JSON values), e.g. --set batch_size=64")
    p.add_argument("--skip-matmul", action="store_true", help="skip part (b)")
    p.add_argument("--skip-replay", action="store_true", help="skip the replay-only micro-benchmark")
    p.add_argument("--json", default=None, help="write all raw results here")
    args = p.parse_args(argv)
    if args.calls < 1:
        p.error("--calls must be >= 1")
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)

    C.setup_devices(args.devices, args.seeds)  # before JAX's first computation
    C.disable_persistent_cache()

    overrides = C.parse_set(args.set)
    obs_dim, action_dim = ENV_DIMS[args.env]
    t0 = time.perf_counter()
    reference = None if args.skip_matmul else reference_matmul(args.calls)
    results = []
    hlo_results = []
    for name in [v.strip() for v in args.variants.split(",") if v.strip()]:
        print(f"... {name}", flush=True)
        if name.startswith("mbac"):
            hlo_results.append(analyse_hlo_variant(name, overrides, args))
        else:
            results.append(analyse_variant(name, overrides, obs_dim, action_dim, args))
    if results:
        print(report(results, reference))
    for r in hlo_results:
        print(report_hlo(r))
    results += hlo_results
    payload = {"benchmark": "roofline", "machine": C.machine_info(), "args": vars(args),
               "total_wall_s": time.perf_counter() - t0, "protocol": {**PROTOCOL, "updates": PROTOCOL_UPDATES},
               "reference_matmul": reference, "results": results}
    if args.json:
        C.write_json(args.json, payload)
    return 0


if __name__ == "__main__":
    sys.exit(main())
