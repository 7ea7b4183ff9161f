#!/usr/bin/env python
"""Training throughput of a peer JAX library's off-policy agent (rejax) beside ours, at the same
batch size, updates per environment step and network sizes, in one run: compile time, environment
steps/s, gradient updates/s and ms per update, for 1 and 5 seeds, each configuration in its own
subprocess.

    .venv-peer/bin/python benchmarks/peer_compare.py --json results/peer_compare.json
    .venv-peer/bin/python benchmarks/peer_compare.py --agents rejax-ddpg,ddpg --seeds 1 --steps 20 --repeats 1
    .venv-peer/bin/python benchmarks/peer_compare.py --agents rejax-ddpg,ddpg,dmlac1 --seeds 5 --devices 5

``--devices N`` gives every worker process N CPU devices and shards the seeds of both libraries
over them (each configuration over the largest count that divides its seeds): ours as
``train()`` shards them, rejax's vmapped train function by ``jax.jit`` with the same seed
sharding on its state. Both sides then run the layout that ``dmlac-jax train`` uses by default.

rejax needs gymnax, which conflicts with the gymnasium of the project's own venv, so the peer runs
in a separate venv (``.venv-peer``, see benchmarks/README.md for the exact commands) that also
holds this package and the same JAX version. Agents:

``rejax-ddpg``  rejax's TD3 machinery with 1 critic, ``policy_delay=1`` and a one-critic DDPG critic
                loss without target smoothing (rejax 0.1.3 ships no DDPG class; its TD3 loss
                requires exactly 2 critics), networks (256, 128)
``rejax-ddpg-wr`` the same with rejax's replay draw (without replacement, a top-k over the whole
                capacity) replaced by uniform draws with replacement, as ours draws: isolates that cost
``rejax-td3``   rejax's TD3 unmodified (2 critics, target smoothing), ``policy_delay=1``
``ddpg``        ours, ``Config.preset("pendulum", algo="ddpg", replay="uniform")``
``dmlac<n>``    ours, DMLAC with ``n_step=n`` (``dmlac1`` for context)

Every difference that remains between the two libraries is printed under the table (``NOTES``)
and written to the JSON.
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
import flops as F  # noqa: E402

RESULT_TAG = "PEER_COMPARE_RESULT "
PEER_AGENTS = ("rejax-ddpg", "rejax-ddpg-wr", "rejax-td3")
DEFAULT_AGENTS = ("rejax-ddpg", "rejax-ddpg-wr", "rejax-td3", "ddpg", "dmlac1")
DEFAULT_SEEDS = (1, 5)
DEFAULT_PEER_VENV = os.path.join(C.REPO_ROOT, ".venv-peer")
OBS_DIM, ACTION_DIM = 3, 1  # Pendulum-v1, both libraries

# The thesis Pendulum sizes (Config.preset("pendulum"); tests check they still agree) that both
# libraries get. `hidden` is the policy's hidden widths and the critic's: rejax's critic is
# (s || a) -> hidden -> 1; ours embeds s and a in hidden[0] / 2 each, concatenates, then
# hidden[1:] -> 1, which has the same layer widths.
THESIS = {"batch_size": 256, "updates_per_step": 10, "hidden": (256, 128), "replay_capacity": 100_000,
          "discount": 0.9, "tau": 0.01, "critic_lr": 1e-3}


def default_steps(num_seeds: int) -> int:
    """Environment steps per timed run: 100 for one seed (990 updates), 20 for five (950 seed-
    updates), i.e. 2-7 s per run at 2-7 ms per update. With one warm-up and 3 timed runs per
    configuration, 5-15 s of compilation and ~10 s of process start (imports, init), the default
    10 configurations take roughly 6-9 min on 2 quiet CPU cores."""
    return max(20, 100 // num_seeds)


def library(agent: str) -> str:
    if agent in PEER_AGENTS:
        return "rejax"
    C.algo_fields(agent)  # raises ValueError for an unknown key
    return "dmlac_jax"


def agent_label(agent: str) -> str:
    if agent == "rejax-ddpg":
        return "rejax DDPG (TD3, 1 critic)"
    if agent == "rejax-ddpg-wr":
        return "rejax DDPG, draws w/ repl."
    if agent == "rejax-td3":
        return "rejax TD3 (2 critics)"
    if agent == "ddpg":
        return "ours DDPG"
    return f"ours DMLAC n={C.algo_fields(agent)['n_step']}"


# ------------------------------------------------------------------------------- FLOPs


def rejax_critic_layers(obs_dim: int, action_dim: int, hidden) -> list[F.Layer]:
    """rejax ``QNetwork``: ``concat(s, a) -> hidden (Dense + activation) -> Dense(1)``."""
    layers, prev, source = [], obs_dim + action_dim, F._STATE_ACTION
    for i, width in enumerate(hidden):
        layers.append(F.Layer(f"Dense_{i}", prev, width, source))
        prev, source = width, F._HIDDEN
    layers.append(F.Layer(f"Dense_{len(layers)}", prev, 1, source))
    return layers


def rejax_update_flops(obs_dim: int, action_dim: int, hidden, batch_size: int, num_critics: int = 1,
                       updates_per_step: int = 10) -> dict[str, int]:
    """Analytic FLOPs of one rejax TD3/DDPG gradient update (one critic step + one actor step, with
    ``policy_delay=1``), counted as :func:`flops.update_flops` counts ours (dense layers, Adam
    15/parameter, soft update 3/parameter; no activations, target noise, losses or replay work),
    with the same term names as our DDPG.

    The ``num_critics`` critics are vmapped: the target, the critic loss and the actor loss all
    evaluate every critic. rejax soft-updates its targets once per environment step (per
    ``train_iteration``), not once per update, so ``soft_update`` is 1 / ``updates_per_step`` of it.
    """
    pi = F.mlp_layers(obs_dim, hidden, action_dim)
    q = rejax_critic_layers(obs_dim, action_dim, hidden)
    b, c = batch_size, num_critics

    def times(mms, k):
        return [F.Matmul(m.term, m.net, m.layer, m.kind, m.m, m.k, m.n, m.count * k) for m in mms]

    mm: list[F.Matmul] = []
    mm += F.forward_matmuls("critic.target", "policy", pi, b)
    mm += times(F.forward_matmuls("critic.target", "q", q, b), c)
    mm += times(F.forward_matmuls("critic.fwd", "q", q, b), c)
    mm += times(F.backward_matmuls("critic.bwd", "q", q, b, "weights"), c)
    mm += F.forward_matmuls("actor.fwd", "policy", pi, b)
    mm += times(F.forward_matmuls("actor.fwd", "q", q, b), c)
    mm += times(F.backward_matmuls("actor.bwd_frozen", "q", q, b, "action"), c)
    mm += F.backward_matmuls("actor.bwd_policy", "policy", pi, b, "weights")
    terms: dict[str, int] = {}
    for m in mm:
        terms[m.term] = terms.get(m.term, 0) + m.flops
    params = sum(l.params for l in pi) + c * sum(l.params for l in q)
    terms["adam"] = F.ADAM_FLOPS_PER_PARAM * params
    terms["soft_update"] = round(F.SOFT_UPDATE_FLOPS_PER_PARAM * params / updates_per_step)
    return terms


# ------------------------------------------------------------------------------- the workers


def _versions(*names: str) -> dict[str, str]:
    from importlib import metadata

    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = "not installed"
    return out


def _draw_seconds(draw, state, calls: int = 20) -> float:
    """Seconds per replay draw: ``calls`` draws inside one jitted ``fori_loop`` (so dispatch is
    amortised), median of 5 such calls."""
    import jax
    import jax.numpy as jnp

    def loop(state, key):
        def body(i, acc):
            return acc + jnp.sum(draw(state, jax.random.fold_in(key, i)))
        return jax.lax.fori_loop(0, calls, body, jnp.float32(0))

    f = jax.jit(loop)
    key = jax.random.PRNGKey(0)
    return C.median(C.time_calls(lambda: jax.block_until_ready(f(state, key)), repeats=5)) / calls


def _ours_config(spec: dict[str, Any]):
    from dmlac_jax import Config

    h = tuple(spec["hidden"])
    return Config.preset(
        "pendulum", **C.algo_fields(spec["agent"]), replay="uniform", progress=False,
        num_seeds=spec["num_seeds"], learning_starts=1, total_steps=spec["steps"], chunk_size=spec["steps"],
        batch_size=spec["batch_size"], updates_per_step=spec["updates_per_step"],
        replay_capacity=spec["replay_capacity"], policy_hidden=h, value_hidden=h, embed_dim=h[0] // 2,
        sa_hidden=h[1:])


def _worker_ours(spec: dict[str, Any]) -> dict[str, Any]:
    import numpy as np

    from dmlac_jax import train
    from dmlac_jax.training.setup import build_env, make_components

    config = _ours_config(spec)
    first = train(config)  # compiles; its run is the untimed warm-up
    if first.devices != spec["devices"]:
        raise RuntimeError(f"train() sharded {config.num_seeds} seeds over {first.devices} devices, "
                           f"expected {spec['devices']}")
    run_s, recompile_s, updating_steps, finite = [], [], [], True
    for _ in range(spec["repeats"]):
        res = train(config)  # the same compiled program (cached in the process), from a fresh state
        run_s.append(res.run_seconds)
        recompile_s.append(res.compile_seconds)
        loss = res.metrics["critic_loss" if config.algo == "ddpg" else "value_loss"]
        updating_steps.append(int(np.isfinite(loss).sum(axis=1).min()))
        finite &= all(bool(np.isfinite(v[:, config.learning_starts:]).all()) for v in res.metrics.values())

    env = build_env(config)
    parts = make_components(config, env.spec.obs_dim, env.spec.action_low, env.spec.action_high)
    buffer = parts.agent.replay_buffer
    draw_s = _draw_seconds(lambda s, k: buffer.sample_uniform(s, k, config.batch_size).batch.obs,
                           C.filled_replay(parts.agent))
    obs_dim, act_dim = first.obs_dim, int(first.action_low.shape[0])
    terms = F.update_flops(config, obs_dim, act_dim)
    return {
        "library": "dmlac_jax", "compile_s": first.compile_seconds, "warmup_run_s": first.run_seconds,
        "run_s": run_s, "recompile_s": recompile_s, "updating_steps": min(updating_steps),
        "expected_updating_steps": spec["steps"] - config.learning_starts,
        "metrics_finite": finite, "replay_draw_ms": 1000 * draw_s, "flops_terms": terms,
        "flops_per_update": sum(terms.values()), "obs_dim": obs_dim, "action_dim": act_dim,
        "config": config.to_dict(),
        "versions": _versions("jax", "jaxlib", "flax", "optax", "chex", "numpy", "dmlac-jax"),
    }


def _rejax_algo(spec: dict[str, Any]):
    """The rejax algorithm object of ``spec`` (rejax is imported only here, in the peer venv)."""
    from functools import partial

    import jax
    import jax.numpy as jnp
    import numpy as np
    from flax import linen as nn
    from rejax import TD3
    from rejax.algos.algorithm import register_init
    from rejax.buffers import ReplayBuffer
    from rejax.networks import DeterministicPolicy, QNetwork

    class DDPG(TD3):
        """rejax TD3 with a one-critic DDPG critic loss (mean squared TD error against
        ``r + gamma (1 - done) Q'(s', mu'(s'))``, no target smoothing); rejax's own TD3 loss
        unpacks exactly two critics. Everything else is rejax's code."""

        def update_critic(self, ts, mb):
            q_next = self.vmap_critic(ts.critic_target_params, mb.next_obs,
                                      self.actor.apply(ts.actor_target_params, mb.next_obs))[0]
            target = jax.lax.stop_gradient(mb.reward + self.gamma * (1.0 - mb.done) * q_next)

            def loss(params):
                return jnp.mean(jnp.square(self.vmap_critic(params, mb.obs, mb.action)[0] - target))

            grads = jax.grad(loss)(ts.critic_ts.params)
            return ts.replace(critic_ts=ts.critic_ts.apply_gradients(grads=grads))

    class UniformDraws(ReplayBuffer):
        """rejax's replay buffer with its draw replaced by uniform draws WITH replacement over the
        filled slots (randint + gather, as ours draws), for ``rejax-ddpg-wr`` only."""

        @partial(jax.jit, static_argnames=("num",))
        def sample(self, num, rng):
            idx = jax.random.randint(rng, (num,), 0, jnp.maximum(self.num_entries, 1))
            return jax.tree.map(lambda arr: arr[idx], self.data)

    class DDPGUniformDraws(DDPG):
        @register_init
        def initialize_replay_buffer(self, rng):
            return {"replay_buffer": UniformDraws.empty(self.buffer_size, self.obs_space, self.action_space)}

    ddpg = spec["agent"] in ("rejax-ddpg", "rejax-ddpg-wr")
    fields = dict(
        env="Pendulum-v1", num_envs=1, batch_size=spec["batch_size"], buffer_size=spec["replay_capacity"],
        num_epochs=spec["updates_per_step"], policy_delay=1, num_critics=1 if ddpg else 2,
        fill_buffer=0,  # updates from the 2nd env step on, like our learning_starts=1
        total_timesteps=spec["steps"], eval_freq=spec["steps"], skip_initial_evaluation=True,
        gamma=THESIS["discount"], polyak=1.0 - THESIS["tau"], learning_rate=THESIS["critic_lr"])
    if ddpg:
        fields.update(target_noise=0.0, target_noise_clip=0.0)
    cls = {"rejax-ddpg": DDPG, "rejax-ddpg-wr": DDPGUniformDraws, "rejax-td3": TD3}[spec["agent"]]
    algo = cls.create(**fields)
    # TD3.create hard-codes hidden_layer_sizes=(64, 64): put rejax's own modules at our sizes in.
    space = algo.env.action_space(algo.env_params)
    hidden = tuple(spec["hidden"])
    algo = algo.replace(
        actor=DeterministicPolicy(int(np.prod(space.shape)), (space.low, space.high),
                                  hidden_layer_sizes=hidden, activation=nn.elu),
        critic=QNetwork(hidden_layer_sizes=hidden, activation=nn.elu),
        eval_callback=lambda algo, ts, rng: (),  # no evaluation episodes inside the timed loop
    )
    return algo


def _worker_rejax(spec: dict[str, Any]) -> dict[str, Any]:
    import jax
    import numpy as np

    algo = _rejax_algo(spec)
    n, steps, u = spec["num_seeds"], spec["steps"], spec["updates_per_step"]

    def run(ts):
        return algo.train(train_state=ts)[0]

    keys = jax.random.split(jax.random.PRNGKey(0), n)
    if n == 1:  # rejax's single-seed use: jit(algo.train)
        init = jax.jit(lambda k: algo.init_state(k[0]))
        train_fn = jax.jit(run, donate_argnums=0)
    elif spec["devices"] == 1:  # its README's multi-seed use: vmap of the train function over seeds
        init = jax.jit(jax.vmap(algo.init_state))
        train_fn = jax.jit(jax.vmap(run), donate_argnums=0)
    else:  # the same, its seed axis sharded over the devices as our train() shards ours
        sharding = C.seed_sharding(spec["devices"])
        keys = jax.device_put(keys, sharding)
        init = jax.jit(jax.vmap(algo.init_state), in_shardings=sharding, out_shardings=sharding)
        train_fn = jax.jit(jax.vmap(run), donate_argnums=0, in_shardings=sharding, out_shardings=sharding)

    t = time.perf_counter()
    ts = jax.block_until_ready(init(keys))
    init_s = time.perf_counter() - t
    buffer_cls = type(ts.replay_buffer)
    t = time.perf_counter()
    # Compiled with the XLA options our train() compiles its loop with, so both sides get the same compiler.
    from dmlac_jax import Config
    from dmlac_jax.training.compile import compiler_options

    compiled = train_fn.lower(ts).compile(compiler_options=compiler_options(Config()))
    compile_s = time.perf_counter() - t

    def counts(ts):
        return (np.asarray(ts.critic_ts.step).reshape(-1).copy(), np.asarray(ts.actor_ts.step).reshape(-1).copy())

    # The untimed warm-up run starts from the fresh state: its first env step updates nothing (and
    # runs rejax's actor updates on placeholder batches). The timed runs continue from where the
    # previous one ended (the state is donated and fed back), so every one of their steps updates.
    t = time.perf_counter()
    ts = jax.block_until_ready(compiled(ts))
    warmup_run_s = time.perf_counter() - t
    run_s, updating_steps, actor_updates, finite = [], [], [], True
    for _ in range(spec["repeats"]):
        critic0, actor0 = counts(ts)
        t = time.perf_counter()
        ts = jax.block_until_ready(compiled(ts))
        run_s.append(time.perf_counter() - t)
        critic1, actor1 = counts(ts)
        updating_steps.append(int((critic1 - critic0).min()) // u)
        actor_updates.append(int((actor1 - actor0).min()))
        finite &= all(bool(np.isfinite(np.asarray(x)).all())
                      for x in jax.tree.leaves((ts.critic_ts.params, ts.actor_ts.params)))

    buf = buffer_cls.empty(spec["replay_capacity"], algo.obs_space, algo.action_space).replace(full=True)
    draw_s = _draw_seconds(lambda b, k: b.sample(spec["batch_size"], k).obs, buf)
    num_critics = algo.num_critics
    terms = rejax_update_flops(OBS_DIM, ACTION_DIM, spec["hidden"], spec["batch_size"], num_critics, u)
    return {
        "library": "rejax", "init_s": init_s, "compile_s": compile_s, "warmup_run_s": warmup_run_s,
        "run_s": run_s, "updating_steps": min(updating_steps), "expected_updating_steps": steps,
        "actor_updates_per_run_per_seed": min(actor_updates),
        "metrics_finite": finite, "replay_draw_ms": 1000 * draw_s, "flops_terms": terms,
        "flops_per_update": sum(terms.values()), "obs_dim": OBS_DIM, "action_dim": ACTION_DIM,
        "replay_buffer": buffer_cls.__name__,
        "rejax_config": {k: (v if isinstance(v, (int, float, bool, str, type(None))) else repr(v))
                         for k, v in _rejax_fields(algo).items()},
        "versions": _versions("jax", "jaxlib", "flax", "optax", "chex", "numpy", "rejax", "gymnax",
                              "distrax", "dmlac-jax"),
    }


def _rejax_fields(algo) -> dict[str, Any]:
    import dataclasses

    skip = {"env", "env_params", "eval_callback"}
    out = {f.name: getattr(algo, f.name) for f in dataclasses.fields(algo) if f.name not in skip}
    for k in ("actor", "critic"):
        m = out[k]
        out[k] = f"{type(m).__name__}(hidden_layer_sizes={tuple(m.hidden_layer_sizes)}, " \
                 f"activation={getattr(m.activation, '__name__', m.activation)})"
    out["critic_loss"] = ("one-critic DDPG loss (peer_compare.py)" if algo.num_critics == 1 else "rejax TD3")
    return {k: (float(v) if hasattr(v, "dtype") and getattr(v, "shape", None) == () else v)
            for k, v in out.items()}


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    if spec["devices"] > 1:
        C.setup_devices(spec["devices"], spec["num_seeds"])  # before JAX's first computation
    import jax

    C.disable_persistent_cache()
    out = _worker_rejax(spec) if spec["library"] == "rejax" else _worker_ours(spec)
    n, u, steps = spec["num_seeds"], spec["updates_per_step"], spec["steps"]
    med = C.median(out["run_s"])
    out["median_run_s"] = med
    out["env_steps_per_s"] = steps / med
    out["seed_steps_per_s"] = out["env_steps_per_s"] * n
    out["updates_per_run"] = out["updating_steps"] * u * n  # all seeds
    out["all_expected_steps_updated"] = out["updating_steps"] == out["expected_updating_steps"]
    out["updates_per_s"] = out["updates_per_run"] / med
    out["ms_per_update_per_seed"] = 1000.0 / out["updates_per_s"]
    out["achieved_gflops"] = out["flops_per_update"] * out["updates_per_s"] / 1e9
    out["peak_rss_mib"] = C.peak_rss_mib()
    out["jax_backend"] = jax.default_backend()
    out["python"] = sys.executable
    return {**spec, **out}


# ------------------------------------------------------------------------------- the driver


def spec_devices(num_seeds: int, devices: int) -> int:
    """The largest device count up to ``devices`` that divides ``num_seeds``."""
    return max(d for d in range(1, min(devices, num_seeds) + 1) if num_seeds % d == 0)


def make_specs(agents, seeds, steps: int | None, repeats: int, sizes: dict[str, Any],
               devices: int = 1) -> list[dict[str, Any]]:
    return [{"agent": a, "library": library(a), "num_seeds": n, "devices": spec_devices(n, devices),
             "steps": steps or default_steps(n), "repeats": repeats, **sizes}
            for n in seeds for a in agents]


def run_one(spec: dict[str, Any], python: str, timeout: float | None) -> dict[str, Any]:
    cmd = [python, os.path.abspath(__file__), "--worker", json.dumps(spec)]
    t = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=C.REPO_ROOT)
    except subprocess.TimeoutExpired:
        return {**spec, "error": f"timed out after {timeout} s"}
    except OSError as e:
        return {**spec, "error": f"cannot start {python}: {e}"}
    wall = time.perf_counter() - t
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RESULT_TAG):
            return {**json.loads(line[len(RESULT_TAG):]), "subprocess_wall_s": wall}
    tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
    return {**spec, "error": f"worker exited with {proc.returncode}:\n{tail}", "subprocess_wall_s": wall}


HEADERS = ["agent", "seeds", "devices", "steps/run", "compile s", "env steps/s", "seed-steps/s", "updates/s",
           "ms/update/seed", "MFLOP/update", "GFLOP/s", "draw ms", "peak RSS MiB"]


def table(results: list[dict[str, Any]]) -> str:
    rows = []
    for r in results:
        head = [agent_label(r["agent"]), r["num_seeds"], r.get("devices", 1), r["steps"]]
        if "error" in r:
            rows.append(head + ["ERROR"] + ["-"] * (len(HEADERS) - 5))
            continue
        rows.append(head + [C.fmt(r["compile_s"]), C.fmt(r["env_steps_per_s"]), C.fmt(r["seed_steps_per_s"]),
                            C.fmt(r["updates_per_s"]), C.fmt(r["ms_per_update_per_seed"]),
                            C.fmt(r["flops_per_update"] / 1e6), C.fmt(r["achieved_gflops"]),
                            C.fmt(r["replay_draw_ms"]), C.fmt(r["peak_rss_mib"])])
    return C.format_table(HEADERS, rows)


def ratios(results: list[dict[str, Any]]) -> list[str]:
    """``peer / ours`` ms per update per seed, for every peer row and our DDPG at the same seeds."""
    ok = {(r["agent"], r["num_seeds"]): r for r in results if "error" not in r}
    lines = []
    for (agent, n), r in sorted(ok.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        ours = ok.get(("ddpg", n))
        if agent in PEER_AGENTS and ours is not None:
            lines.append(f"{n} seed(s): {agent_label(agent)} takes "
                         f"{r['ms_per_update_per_seed'] / ours['ms_per_update_per_seed']:.2f}x our DDPG's "
                         f"time per update ({r['ms_per_update_per_seed']:.2f} vs "
                         f"{ours['ms_per_update_per_seed']:.2f} ms), "
                         f"{r['flops_per_update'] / ours['flops_per_update']:.2f}x its FLOPs; compile "
                         f"{r['compile_s']:.1f} vs {ours['compile_s']:.1f} s")
    return lines


def notes(sizes: dict[str, Any]) -> list[str]:
    """What still differs between the rows (static: read from both libraries' code)."""
    h = tuple(sizes["hidden"])
    return [
        "Same in every row: B=%d, %d gradient updates per env step, 1 env, replay capacity %d, "
        "float32, policy hidden %s, ELU, discount %.2f, target rate 0.01, Pendulum-v1 dynamics, the "
        "env stepped inside the same jitted loop as the updates; compile and init excluded from the "
        "run time; one untimed warm-up run, then the median of the timed runs of `steps` env steps. "
        "Ours: every run is a fresh train() (empty buffer, learning_starts=1: its first step only "
        "acts and stores, (steps-1) x U updates). rejax: fill_buffer=0; the timed runs continue the "
        "warm-up run's state, so all `steps` x U updates of a run happen."
        % (sizes["batch_size"], sizes["updates_per_step"], sizes["replay_capacity"], h, THESIS["discount"]),
        "rejax 0.1.3 has no DDPG class (only rejax 0.0.1, an older API, had one). 'rejax DDPG' is "
        "rejax's TD3 with num_critics=1, policy_delay=1 and its critic loss (update_critic) replaced "
        "by a one-critic DDPG loss without target smoothing, written in peer_compare.py (rejax's own "
        "TD3 loss unpacks exactly two critics). Acting, env stepping, replay, the actor update, Adam, "
        "target updates and the loop are rejax's code. 'rejax TD3' is rejax's TD3 unmodified "
        "(2 vmapped critics, target noise 0.2 clipped at 0.5), policy_delay=1 (stock: 2).",
        "Networks: TD3.create hard-codes hidden (64, 64), so rejax's own DeterministicPolicy and "
        "QNetwork modules at %s with ELU are put in with algo.replace(). Critic: rejax concat(s, a) "
        "-> %s -> 1; ours embeds s and a in %d each, concatenates (%d) -> %s -> 1: the same widths, "
        "our first layer block-diagonal (fewer MACs). Policy output: rejax tanh-scaled; ours linear "
        "with inverting gradients. FLOPs are counted for each library's own shapes."
        % (h, h, h[0] // 2, 2 * (h[0] // 2), h[1:]),
        "Update schedule: rejax runs its U critic updates (num_epochs=U), then U actor updates on the "
        "same U minibatches, then ONE soft target update per env step (polyak=0.99); ours interleaves "
        "U (critic, actor, soft update) updates: U soft updates per env step. rejax also runs U actor "
        "updates at its first env step, on placeholder batches (in the untimed warm-up run here).",
        "Replay: rejax draws WITHOUT replacement with jax.random.choice(p=...) over the whole "
        "capacity (a Gumbel top-k over all %d slots every draw, however full the buffer is); ours "
        "draws uniformly WITH replacement (randint + gather). 'draw ms' is one draw of B transitions "
        "alone (20 draws in one jitted loop, median of 5 calls). 'rejax DDPG, draws w/ repl.' "
        "(rejax-ddpg-wr) is rejax DDPG with its buffer's sample() replaced by uniform draws with "
        "replacement over the filled slots, to show what that draw costs inside the loop."
        % sizes["replay_capacity"],
        "Env: rejax steps gymnax Pendulum-v1 (auto-reset: a reset is computed every step, episodes of "
        "200 steps); ours steps its pure-JAX port of Gymnasium Pendulum-v1 as one continuing "
        "trajectory (time_limit='none'). Exploration: rejax Gaussian noise 0.3; ours epsilon-greedy "
        "(the preset). Optimiser: rejax optax.chain(clip(inf), adam(1e-3)) for both networks; ours "
        "Adam 1e-4 (policy) / 1e-3 (critic). None of these change the FLOPs of an update.",
        "Seeds: rejax 5 seeds = jax.vmap over its train function (as its README does); under vmap its "
        "lax.cond on the (batched) global step become selects, so both branches run. Ours: "
        "num_seeds=5 (seed-vmapped inside train(); its learning-starts cond stays a real cond). "
        "1 seed: rejax's train unvmapped, ours a vmap over one seed. With --devices N (the devices "
        "column) both sides' seed axes are sharded over N CPU devices: ours by train(), rejax's "
        "vmapped train function by jax.jit with the same NamedSharding on its state.",
        "Timing: ours = run_seconds of one dmlac_jax.train() call (one chunk; includes fetching the "
        "step logs), the first call's compile_seconds as compile s; rejax = one call of the program "
        "compiled by jax.jit(algo.train, donate).lower(state).compile(compiler_options=...) with the XLA "
        "options our train() uses (dmlac_jax.training.compile.compiler_options: xla_cpu_prefer_vector_width=512) "
        "(compile s) on the previous "
        "run's state (algo.train(train_state=...)), with block_until_ready. ms/update/seed = 1000 / "
        "updates/s, amortised over everything a step does.",
    ]


def version_lines(results: list[dict[str, Any]]) -> tuple[list[str], bool]:
    """One line per library with its worker's versions, and whether JAX differs between them."""
    seen: dict[str, dict[str, Any]] = {}
    for r in results:
        if "error" not in r and r["library"] not in seen:
            seen[r["library"]] = {"python": r["python"], **r["versions"]}
    lines = [f"{lib}: " + ", ".join(f"{k} {v}" for k, v in info.items()) for lib, info in seen.items()]
    jaxes = {(v.get("jax"), v.get("jaxlib")) for v in seen.values()}
    return lines, len(jaxes) > 1


def _csv(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def _default_peer_python() -> str:
    p = os.path.join(DEFAULT_PEER_VENV, "bin", "python")
    return p if os.path.exists(p) else sys.executable


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", default=",".join(DEFAULT_AGENTS),
                   help="comma list of rejax-ddpg | rejax-ddpg-wr | rejax-td3 | ddpg | dmlac<n> "
                        "(default: %(default)s)")
    p.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)),
                   help="comma list of seed counts (default: %(default)s)")
    p.add_argument("--steps", type=int, default=None,
                   help="environment steps per timed run (default: max(20, 100 // seeds))")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per configuration (default: 3)")
    p.add_argument("--devices", type=int, default=1,
                   help="CPU devices per worker; both libraries' seeds are sharded over them (default: 1)")
    p.add_argument("--json", default=None, help="write the results here")
    p.add_argument("--timeout", type=float, default=1200, help="seconds per configuration (default: 1200)")
    p.add_argument("--python", default=sys.executable,
                   help="interpreter for our rows (default: this one)")
    p.add_argument("--peer-python", default=None,
                   help="interpreter with rejax for the rejax rows (default: .venv-peer/bin/python if it "
                        "exists, else this one)")
    p.add_argument("--batch-size", type=int, default=THESIS["batch_size"],
                   help="both libraries (default: the thesis' %(default)s; smaller only for smoke runs)")
    p.add_argument("--updates-per-step", type=int, default=THESIS["updates_per_step"],
                   help="gradient updates per env step, both libraries (default: %(default)s)")
    p.add_argument("--hidden", default=",".join(map(str, THESIS["hidden"])),
                   help="policy and critic hidden widths, both libraries (default: %(default)s)")
    p.add_argument("--replay-capacity", type=int, default=THESIS["replay_capacity"],
                   help="replay capacity, both libraries (default: %(default)s)")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker is not None:
        return args
    try:
        args.agent_list = _csv(args.agents)
        for a in args.agent_list:
            library(a)
        args.seed_list = [int(s) for s in _csv(args.seeds)]
        args.hidden_sizes = tuple(int(x) for x in _csv(args.hidden))
    except ValueError as e:
        p.error(str(e))
    if not args.agent_list:
        p.error("--agents is empty")
    if not args.seed_list or any(s < 1 for s in args.seed_list):
        p.error("--seeds must be positive integers")
    if args.steps is not None and args.steps < 2:
        p.error("--steps must be >= 2 (the first step does not update)")
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    if args.devices < 1:
        p.error("--devices must be >= 1")
    if len(args.hidden_sizes) < 2 or args.hidden_sizes[0] % 2:
        p.error("--hidden needs >= 2 widths, the first even (our critic embeds s and a in half of it each)")
    if min(args.batch_size, args.updates_per_step, args.replay_capacity) < 1:
        p.error("sizes must be positive")
    if args.peer_python is None:
        args.peer_python = _default_peer_python()
    return args


def sizes_of(args: argparse.Namespace) -> dict[str, Any]:
    return {"batch_size": args.batch_size, "updates_per_step": args.updates_per_step,
            "hidden": list(args.hidden_sizes), "replay_capacity": args.replay_capacity}


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker is not None:
        result = worker(json.loads(args.worker))
        print(RESULT_TAG + json.dumps(result, default=C.json_default), flush=True)
        return 0

    sizes = sizes_of(args)
    specs = make_specs(args.agent_list, args.seed_list, args.steps, args.repeats, sizes, args.devices)
    print(f"ours: {args.python}\npeer: {args.peer_python}", flush=True)
    load_start = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    results = []
    t0 = time.perf_counter()
    for i, spec in enumerate(specs, 1):
        print(f"[{i}/{len(specs)}] {spec['agent']} seeds={spec['num_seeds']} devices={spec['devices']} "
              f"steps={spec['steps']} x "
              f"{spec['repeats']} ...", end=" ", flush=True)
        python = args.peer_python if spec["library"] == "rejax" else args.python
        r = run_one(spec, python, args.timeout)
        results.append(r)
        if "error" in r:
            print("ERROR")
            print(r["error"], file=sys.stderr)
            if spec["library"] == "rejax":
                print("(the rejax rows need a venv with rejax; see benchmarks/README.md, peer_compare.py)",
                      file=sys.stderr)
        else:
            print(f"{r['ms_per_update_per_seed']:.2f} ms/update/seed (compile {r['compile_s']:.1f} s, "
                  f"{r['subprocess_wall_s']:.0f} s total)", flush=True)
            if not r["all_expected_steps_updated"]:
                print(f"  WARNING: {r['updating_steps']} of {r['steps']} steps updated "
                      f"(expected {r['expected_updating_steps']})", flush=True)

    print()
    print(table(results))
    print()
    for line in ratios(results):
        print(line)
    vlines, jax_differs = version_lines(results)
    print("\nVERSIONS")
    for line in vlines:
        print("  " + line)
    if jax_differs:
        print("  WARNING: the two libraries ran on different JAX versions: not the same compiler.")
    print("\nNOTES")
    note_list = notes(sizes)
    for j, line in enumerate(note_list, 1):
        print(f"  {j}. {line}")
    payload = {"benchmark": "peer_compare", "machine": C.machine_info(), "loadavg_at_start": load_start,
               "total_wall_s": time.perf_counter() - t0,
               "args": {k: v for k, v in vars(args).items() if k != "worker"}, "sizes": sizes,
               "jax_versions_differ": jax_differs, "versions": vlines, "notes": note_list,
               "results": results}
    print(f"\ntotal {payload['total_wall_s']:.0f} s; load average at start {load_start}, at end "
          f"{payload['machine'].get('loadavg_1m_5m_15m')}")
    if args.json:
        C.write_json(args.json, payload)
    return 1 if any("error" in r for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
