"""Code shared by the benchmark scripts (``benchmarks/`` is not a package: the scripts put this
folder on ``sys.path``)."""

from __future__ import annotations

import datetime
import json
import os
import platform
import re
import resource
import shlex
import statistics
import sys
import time
from typing import Any, Callable

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Algorithm keys of the benchmarks: "ddpg", or "dmlac<n>" (n-step DMLAC; lam from the preset, 0.5).
DEFAULT_ALGOS = ("dmlac1", "dmlac5", "ddpg")
REACHER_ENVS = ("reacher",)


def algo_fields(key: str) -> dict[str, Any]:
    """Config fields of an algorithm key: ``ddpg``, ``dmlac`` (= ``dmlac1``), ``dmlac<n>``."""
    if key == "ddpg":
        return {"algo": "ddpg"}
    m = re.fullmatch(r"dmlac(\d*)", key)
    if m is None:
        raise ValueError(f"unknown algorithm key {key!r}: expected 'ddpg', 'dmlac' or 'dmlac<n_step>'")
    n = int(m.group(1) or 1)
    if n < 1:
        raise ValueError(f"{key!r}: n_step must be >= 1")
    return {"algo": "dmlac", "n_step": n, "lam": 0.5}


def thesis_config(algo_key: str, env: str = "pendulum", **overrides: Any):
    """The thesis Pendulum sizes (``Config.preset("pendulum")``: B=256, U=10, replay 100,000,
    prioritized replay, networks 256-128 / embeddings 128) for ``algo_key`` on ``env``.

    On ``reacher`` the fixed target of the thesis' Reacher preset is used (its batch size is not:
    every benchmark runs the same update sizes)."""
    from dmlac_jax import Config

    fields: dict[str, Any] = {"env": env, "progress": False, **algo_fields(algo_key)}
    if env in REACHER_ENVS:
        fields["reacher_target"] = Config.preset("reacher").reacher_target
    fields.update(overrides)
    return Config.preset("pendulum", **fields)


def disable_persistent_cache() -> None:
    """Compile for real (a persistent XLA cache, e.g. from ``JAX_COMPILATION_CACHE_DIR``, would turn
    compile times into cache-load times)."""
    import jax

    try:
        jax.config.update("jax_enable_compilation_cache", False)
    except (AttributeError, KeyError):  # an option this JAX does not have
        pass


def median(xs) -> float:
    return float(statistics.median(xs))


def median_ratio(rows: list[dict], num: str, den: str, key: str = "steps_per_second") -> float:
    """The median over repeats of ``row[num][key] / row[den][key]`` (ratios measured together)."""
    return median(r[num][key] / r[den][key] for r in rows)


def time_calls(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> list[float]:
    """Wall times of ``repeats`` calls of ``fn`` (which must block on its result)."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def peak_rss_mib() -> float:
    """Peak resident set size of this process (``ru_maxrss`` is KiB on Linux, bytes on macOS)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / (1024 * 1024) if sys.platform == "darwin" else r / 1024


def machine_info() -> dict[str, Any]:
    import jax
    import jaxlib

    info = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    try:
        info["loadavg_1m_5m_15m"] = list(os.getloadavg())
    except OSError:
        pass
    return info


def env_spec(config):
    """The :class:`~dmlac_jax.envs.base.EnvSpec` of ``config.env`` (a pure-JAX, Brax or Gymnasium env)."""
    from dmlac_jax.envs import GymnasiumEnv, is_gymnasium_id, make_env

    if is_gymnasium_id(config.env):
        env = GymnasiumEnv(config.env, seed=0)
        try:
            return env.spec
        finally:
            env.close()
    return make_env(config.env, reacher_target=config.reacher_target).spec


def command_line(script: str, argv: list[str] | None = None) -> str:
    """The shell line that runs ``script`` (its path from the repository root) with ``argv``
    (``None``: this process's own arguments), as the scripts record it beside their output."""
    return shlex.join(["python", script, *(sys.argv[1:] if argv is None else argv)])


def write_json(path: str, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically (indented JSON) and say so."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=2, default=json_default)
        f.write("\n")
    os.replace(tmp, path)
    print(f"wrote {path}")


def json_default(x):
    try:
        import numpy as np

        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
    except ImportError:
        pass
    if isinstance(x, tuple):
        return list(x)
    return str(x)


def format_table(headers: list[str], rows: list[list[Any]]) -> str:
    """A plain aligned text table; floats are formatted by the caller."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = []
    for j, r in enumerate(cells):
        lines.append("  ".join(c.rjust(w) if j and _numeric(c) else c.ljust(w) for c, w in zip(r, widths)))
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _numeric(s: str) -> bool:
    return bool(re.fullmatch(r"[-+]?[\d,]*\.?\d+(e[-+]?\d+)?|nan|-", s))


def fmt(x: float | None, digits: int = 3) -> str:
    """Compact number formatting for tables (``-`` for missing)."""
    if x is None:
        return "-"
    if x != x:  # NaN
        return "nan"
    a = abs(x)
    if a >= 1e4:
        return f"{x:,.0f}"
    if a >= 100:
        return f"{x:.1f}"
    return f"{x:.{digits}g}"


def filled_replay(agent, size: int | None = None, seed: int = 0):
    """A replay state of ``agent``'s buffer holding ``size`` (default: capacity) random transitions,
    with random priorities in every stream (so the sum trees are not uniform)."""
    import jax
    import jax.numpy as jnp

    from dmlac_jax.replay import Transition, example_transition

    buffer = agent.replay_buffer
    obs_dim, act_dim = agent.obs_dim, len(agent.action_low)
    size = buffer.capacity if size is None else size
    low = jnp.asarray(agent.action_low, jnp.float32)
    high = jnp.asarray(agent.action_high, jnp.float32)

    def fill(key):  # one program: eager draws would compile one per shape
        ks = jax.random.split(key, 6)
        batch = Transition(
            obs=jax.random.normal(ks[0], (size, obs_dim), jnp.float32),
            action=jax.random.uniform(ks[1], (size, act_dim), jnp.float32, low, high),
            reward=jax.random.normal(ks[2], (size,), jnp.float32),
            next_obs=jax.random.normal(ks[3], (size, obs_dim), jnp.float32),
            terminated=jnp.zeros((size,), jnp.bool_),
        )
        priorities = None
        if buffer.num_streams:
            priorities = jax.random.uniform(ks[4], (size, buffer.num_streams), jnp.float32, 0.01, 1.0)
        return buffer.add_batch(buffer.init(example_transition(obs_dim, act_dim)), batch, priorities=priorities)

    return jax.block_until_ready(jax.jit(fill)(jax.random.PRNGKey(seed)))


def devices_arg(text: str) -> str | int:
    """``--devices``: ``dmlac_jax.devices.cpu_devices_argument``, imported when first used (so
    ``--help`` does not import JAX)."""
    from dmlac_jax.devices import cpu_devices_argument

    return cpu_devices_argument(text)


def setup_devices(devices: str | int, seeds: int) -> int:
    """Give this process its CPU devices before JAX starts, as ``dmlac-jax train --cpu-devices``
    does (``dmlac_jax.devices.configure_cpu_devices``). Returns the count in force."""
    from dmlac_jax.devices import configure_cpu_devices

    return configure_cpu_devices(devices, seeds)


def devices_for(devices: str | int, seeds: int) -> int:
    """The devices ``seeds`` seeds are sharded over: ``auto`` gives ``dmlac_jax.cpu_devices_for``,
    or as ``train()`` does, the largest count that divides ``seeds`` among the devices this process
    has (JAX may have started with fewer); an int must divide ``seeds`` and be at most those."""
    import jax

    from dmlac_jax.devices import cpu_devices_for
    from dmlac_jax.training.sharding import seed_device_count

    if devices == "auto":
        return seed_device_count(seeds, cpu_devices_for(seeds))
    n = int(devices)
    if seeds % n or n > len(jax.devices()):
        raise ValueError(f"{seeds} seeds cannot be sharded evenly over {n} devices "
                         f"(this process has {len(jax.devices())})")
    return n


def seed_sharding(devices: int):
    """The seed axis sharded over the first ``devices`` devices, as ``train()`` shards it
    (``dmlac_jax.training.sharding.sharding_over_seeds``); ``None`` for one device."""
    from dmlac_jax.training.sharding import sharding_over_seeds

    return sharding_over_seeds(devices)


def stack_seeds(tree, seeds: int):
    """``tree`` with a new leading seed axis: ``seeds`` copies of every leaf."""
    import jax
    import jax.numpy as jnp

    return jax.jit(lambda t: jax.tree.map(lambda x: jnp.stack([x] * seeds), t))(tree)


def vmapped_update(agent, seeds: int, devices: int = 1):
    """``(compiled, states, replays, keys)``: ``jax.jit(jax.vmap(agent.update))`` over ``seeds``
    fresh agents and copies of a replay filled to capacity (:func:`filled_replay`), state and
    replay donated as inside the training scan, the seeds sharded over ``devices`` devices
    (:func:`seed_sharding`), compiled with the XLA options ``train()`` compiles its loop with
    (``dmlac_jax.training.compile.compiler_options``)."""
    import jax

    from dmlac_jax.training.compile import compiler_options

    sharding = seed_sharding(devices)
    states = jax.jit(jax.vmap(agent.init))(jax.random.split(jax.random.PRNGKey(0), seeds))
    replays = stack_seeds(filled_replay(agent), seeds)
    keys = jax.random.split(jax.random.PRNGKey(1), seeds)
    if sharding is not None:
        states, replays, keys = jax.device_put((states, replays, keys), sharding)
    update = jax.jit(jax.vmap(agent.update), donate_argnums=(0, 1), in_shardings=sharding,
                     out_shardings=sharding)
    lowered = update.lower(states, replays, keys)
    compiled = lowered.compile(compiler_options=compiler_options(agent.config))
    return compiled, states, replays, keys


def parse_set(items: list[str]) -> dict[str, Any]:
    """``--set FIELD=VALUE`` pairs as Config overrides (JSON values; lists become tuples)."""
    out = {}
    for item in items:
        k, sep, v = item.partition("=")
        if not sep:
            raise SystemExit(f"--set expects key=value, got {item!r}")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
        if isinstance(out[k], list):
            out[k] = tuple(out[k])
    return out

