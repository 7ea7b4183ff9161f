#!/usr/bin/env python
"""End-to-end training throughput of DMLAC and DDPG: environment steps, gradient updates and
compile time per (algorithm, environment, number of seeds), each configuration in its own
subprocess so compile time and peak memory are its own.

    python benchmarks/throughput.py                               # the full default grid
    python benchmarks/throughput.py --algos dmlac1 --envs pendulum --seeds 1 --steps 3 --repeats 1
    python benchmarks/throughput.py --json results/throughput.json

Update sizes are the thesis' Pendulum preset for every environment (B=256, U=10, replay 100,000,
prioritized replay, policy/value 256-128, embeddings 128) with ``learning_starts=1``, so every
measured step runs the U updates. The seeds are sharded over CPU devices as ``dmlac-jax train``
shards them (``--devices auto``: ``cpu_devices_for(seeds)``, for the jitted loop and the
Gymnasium host loop alike). See benchmarks/README.md for what each column means.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as C  # noqa: E402

DEFAULT_SEEDS = (1, 5, 32)
DEFAULT_ENVS = ("pendulum", "reacher", "Pendulum-v1")
RESULT_TAG = "THROUGHPUT_RESULT "


def default_steps(num_seeds: int) -> int:
    """Environment steps per timed chunk: ~50 seed-steps (500 updates, ~4 s for DMLAC at ~8 ms per
    update per seed on a 2-core CPU), and at least 3 steps (32 seeds: 96 seed-steps, ~8 s). With
    4 chunks per configuration (1 warm-up + 3 timed) and 10-35 s of compilation, the default grid
    (27 configurations) takes ~15-20 minutes on 2 cores."""
    return max(3, 50 // num_seeds)


def is_gym(env: str) -> bool:
    from dmlac_jax.envs import is_gymnasium_id

    return is_gymnasium_id(env)


# ------------------------------------------------------------------------------- the worker


def _worker_jax(spec: dict[str, Any]) -> dict[str, Any]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from dmlac_jax.training.compile import compiled_chunk_runner
    from dmlac_jax.training.setup import build_env, init_loop_state, make_components, seed_keys
    from dmlac_jax.training.sharding import seed_sharding

    steps, repeats, n = spec["steps"], spec["repeats"], spec["num_seeds"]
    config = C.thesis_config(spec["algo"], spec["env"], num_seeds=n, learning_starts=1,
                             total_steps=steps * (repeats + 1), chunk_size=steps, replay=spec["replay"],
                             **spec.get("overrides", {}))
    env = build_env(config)
    es = env.spec
    parts = make_components(config, es.obs_dim, es.action_low, es.action_high)

    sharding = seed_sharding(config)  # as train() shards the seeds
    t = time.perf_counter()
    states = jax.jit(jax.vmap(lambda k: init_loop_state(parts, env, k)), out_shardings=sharding)(seed_keys(config))
    states = jax.block_until_ready(states)
    init_s = time.perf_counter() - t

    t = time.perf_counter()
    compiled = compiled_chunk_runner(parts, env, steps, states, sharding)
    compile_s = time.perf_counter() - t

    # Untimed warm-up chunk: fills the buffer with `steps` transitions (updates from step 1 on) and
    # runs the program once.
    t = time.perf_counter()
    states, logs = compiled(states, jnp.int32(0), jnp.int32(config.total_steps))
    jax.block_until_ready((states, logs))
    warm_s = time.perf_counter() - t

    chunk_s, all_updated, finite = [], True, True
    for r in range(repeats):
        t = time.perf_counter()
        states, logs = compiled(states, jnp.int32((r + 1) * steps), jnp.int32(config.total_steps))
        jax.block_until_ready((states, logs))
        chunk_s.append(time.perf_counter() - t)
        all_updated &= bool(np.asarray(logs.updated).all())
        finite &= all(bool(np.isfinite(np.asarray(v)).all()) for v in logs.metrics.values())
    med = C.median(chunk_s)
    return {
        "mode": "jax-scan", "devices": 1 if sharding is None else sharding.mesh.size, "init_s": init_s, "compile_s": compile_s, "warmup_chunk_s": warm_s,
        "chunk_s": chunk_s, "median_chunk_s": med, "env_steps_per_s": steps / med,
        "obs_dim": es.obs_dim, "action_dim": es.action_dim, "every_step_updated": all_updated,
        "metrics_finite": finite, "config": config.to_dict(),
    }


def _worker_gym(spec: dict[str, Any]) -> dict[str, Any]:
    from dmlac_jax import train

    steps, repeats, n = spec["steps"], spec["repeats"], spec["num_seeds"]
    config = C.thesis_config(spec["algo"], spec["env"], num_seeds=n, learning_starts=1,
                             total_steps=steps * repeats, chunk_size=steps, replay=spec["replay"],
                             **spec.get("overrides", {}))
    t = time.perf_counter()
    result = train(config)
    total_s = time.perf_counter() - t
    import numpy as np

    finite = all(bool(np.isfinite(v[:, 1:]).all()) for v in result.metrics.values())
    return {
        "mode": "gymnasium-host-loop", "devices": result.devices, "compile_s": result.compile_seconds, "run_s": result.run_seconds,
        "train_call_s": total_s, "steps_run": result.steps_run,
        "env_steps_per_s": result.steps_run / result.run_seconds,
        # Step 0 < learning_starts = 1 does not update.
        "updating_steps": result.steps_run - config.learning_starts, "obs_dim": result.obs_dim,
        "action_dim": int(result.action_low.shape[0]), "metrics_finite": finite,
        "note": "overall rate of train(): run_seconds over steps_run (no per-chunk median; includes "
                "the first step, which does not update, and the per-chunk NaN checks)",
        "config": config.to_dict(),
    }


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    import jax

    C.setup_devices(spec.get("devices", "auto"), spec["num_seeds"])
    C.disable_persistent_cache()

    out = _worker_gym(spec) if is_gym(spec["env"]) else _worker_jax(spec)
    u = out["config"]["updates_per_step"]
    n = spec["num_seeds"]
    out["seed_steps_per_s"] = out["env_steps_per_s"] * n
    if "updating_steps" in out:  # Gymnasium: the one non-updating step is inside the timed run
        out["updates_per_s"] = out["updating_steps"] * n * u / out["run_s"]
    else:  # pure JAX: every timed step updates
        out["updates_per_s"] = out["seed_steps_per_s"] * u
    out["ms_per_update_per_seed"] = 1000.0 / out["updates_per_s"]
    out["peak_rss_mib"] = C.peak_rss_mib()
    out["jax_backend"] = jax.default_backend()
    return {**spec, **out}


# ------------------------------------------------------------------------------- the driver


def run_one(spec: dict[str, Any], timeout: float | None) -> dict[str, Any]:
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", json.dumps(spec)]
    t = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=C.REPO_ROOT)
    except subprocess.TimeoutExpired:
        return {**spec, "error": f"timed out after {timeout} s"}
    wall = time.perf_counter() - t
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RESULT_TAG):
            return {**json.loads(line[len(RESULT_TAG):]), "subprocess_wall_s": wall}
    tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
    return {**spec, "error": f"worker exited with {proc.returncode}:\n{tail}", "subprocess_wall_s": wall}


def table(results: list[dict[str, Any]]) -> str:
    headers = ["algo", "env", "seeds", "devices", "steps/chunk", "compile s", "env steps/s", "seed-steps/s",
               "updates/s", "ms/update/seed", "peak RSS MiB"]
    rows = []
    for r in results:
        if "error" in r:
            rows.append([r["algo"], r["env"], r["num_seeds"], "-", r["steps"], "ERROR", "-", "-", "-", "-", "-"])
            continue
        rows.append([r["algo"], r["env"], r["num_seeds"], r["devices"], r["steps"], C.fmt(r["compile_s"]),
                     C.fmt(r["env_steps_per_s"]), C.fmt(r["seed_steps_per_s"]), C.fmt(r["updates_per_s"]),
                     C.fmt(r["ms_per_update_per_seed"]), C.fmt(r["peak_rss_mib"])])
    return C.format_table(headers, rows)


def _csv(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", default=",".join(C.DEFAULT_ALGOS),
                   help="comma list of ddpg | dmlac<n_step> (default: %(default)s)")
    p.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)),
                   help="comma list of seed counts (default: %(default)s)")
    p.add_argument("--envs", default=",".join(DEFAULT_ENVS),
                   help="comma list: pure-JAX/Brax names or Gymnasium ids (default: %(default)s)")
    p.add_argument("--steps", type=int, default=None,
                   help="environment steps per timed chunk (default: max(3, 50 // seeds))")
    p.add_argument("--repeats", type=int, default=3, help="timed chunks (default: %(default)s)")
    p.add_argument("--replay", default="prioritized", choices=("prioritized", "uniform", "original"))
    p.add_argument("--devices", type=C.devices_arg, default="auto", metavar="auto|N",
                   help="CPU devices per configuration, as `dmlac-jax train --cpu-devices` (default auto: "
                        "cpu_devices_for(seeds))")
    p.add_argument("--json", default=None, help="write all raw results here")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per configuration")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.steps is not None and args.steps < 1:
        p.error("--steps must be >= 1")
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker is not None:
        result = worker(json.loads(args.worker))
        print(RESULT_TAG + json.dumps(result, default=C.json_default), flush=True)
        return 0

    algos, envs = _csv(args.algos), _csv(args.envs)
    seeds = [int(s) for s in _csv(args.seeds)]
    for a in algos:
        C.algo_fields(a)  # fail fast on a bad key
    if any(s < 1 for s in seeds):
        raise SystemExit("--seeds must be positive")

    specs = [{"algo": a, "env": e, "num_seeds": n, "steps": args.steps or default_steps(n),
              "repeats": args.repeats, "replay": args.replay, "devices": args.devices}
             for a in algos for e in envs for n in seeds]
    results = []
    t0 = time.perf_counter()
    for i, spec in enumerate(specs, 1):
        print(f"[{i}/{len(specs)}] {spec['algo']} {spec['env']} seeds={spec['num_seeds']} "
              f"steps={spec['steps']} x {spec['repeats']} ...", end=" ", flush=True)
        r = run_one(spec, args.timeout)
        results.append(r)
        if "error" in r:
            print("ERROR")
            print(r["error"], file=sys.stderr)
        else:
            print(f"{r['seed_steps_per_s']:.1f} seed-steps/s (compile {r['compile_s']:.1f} s, "
                  f"{r['subprocess_wall_s']:.0f} s total)", flush=True)

    print()
    print(table(results))
    print("\nGymnasium rows: overall rate of one train() call (run_seconds / steps_run), not a median "
          "over chunks.")
    payload = {"benchmark": "throughput", "machine": C.machine_info(), "total_wall_s": time.perf_counter() - t0,
               "args": vars(args), "results": results}
    if args.json:
        C.write_json(args.json, payload)
    return 1 if any("error" in r for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
