"""Devices for the seed axis: splitting a CPU host into several XLA devices.

``train`` shards its seeds over ``jax.devices()`` (:func:`dmlac_jax.training.sharding.seed_sharding`). On a
GPU each seed shard gets its own accelerator. On a CPU, JAX shows one device by default, and one
program runs every seed vmapped. The same host split into several CPU devices
(``jax_num_cpu_devices``) runs one program per device concurrently, which is faster for several
seeds; ``docs/PERFORMANCE.md`` has the measurements. The results are the same to float rounding,
which a long run amplifies like any other change of summation order.

JAX fixes its devices when it initialises its backends, at the first computation, so
:func:`use_cpu_devices` must run before that: right after the imports, as the command line does.
"""

from __future__ import annotations

import os
import re

import jax

# Devices per core that cpu_devices_for aims at. On a 2-core host it picks the fastest count measured
# for 5 and 10 seeds and one close to it for 32 (docs/PERFORMANCE.md, "Seeds on CPU devices").
DEVICES_PER_CORE = 2

_XLA_FLAG = re.compile(r"--xla_force_host_platform_device_count=(\d+)")


def host_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def cpu_devices_for(num_seeds: int, cores: int | None = None) -> int:
    """The CPU device count for ``num_seeds`` seeds on ``cores`` cores (default: this host's): the
    smallest divisor of ``num_seeds`` (``train`` shards the seeds evenly) that is at least
    ``DEVICES_PER_CORE * cores``, or ``num_seeds`` itself when it has fewer seeds than that."""
    if isinstance(num_seeds, bool) or not isinstance(num_seeds, int) or num_seeds < 1:
        raise ValueError(f"num_seeds must be an int >= 1, got {num_seeds!r}")
    target = min(num_seeds, DEVICES_PER_CORE * (host_cores() if cores is None else int(cores)))
    return next(d for d in range(target, num_seeds + 1) if num_seeds % d == 0)


def use_cpu_devices(n: int) -> int:
    """Split this process's CPU backend into ``n`` XLA devices, so that ``train`` runs ``n`` seed
    shards concurrently; returns the CPU device count now in force.

    Call it before JAX's first computation. A count already set by the user through
    ``XLA_FLAGS=--xla_force_host_platform_device_count=K`` is kept (and returned). Afterwards the
    count cannot change: asking for another one raises a ``RuntimeError`` that says so, and asking
    for the count in force is a no-op. Only the CPU backend is affected; on a GPU host ``train``
    still shards over the GPUs.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"the number of CPU devices must be an int >= 1, got {n!r}")
    flag = _XLA_FLAG.search(os.environ.get("XLA_FLAGS", ""))
    if flag is not None:
        return int(flag.group(1))
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # JAX's backends are already initialised
        have = len(jax.devices("cpu"))
        if have != n:
            raise RuntimeError(
                f"cannot split the CPU into {n} devices: JAX already runs with {have} CPU device(s); "
                "call dmlac_jax.use_cpu_devices() before the first JAX computation (right after "
                "the imports)") from None
    return n


def parse_cpu_devices(text: str) -> str | int:
    """A ``--cpu-devices`` value: ``"auto"`` or an int >= 1 (``ValueError`` otherwise)."""
    if text == "auto":
        return text
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"expected 'auto' or an int >= 1, got {text!r}")
    return n


def cpu_devices_argument(text: str) -> str | int:
    """:func:`parse_cpu_devices` as an ``argparse`` type (its message in the usage error)."""
    import argparse

    try:
        return parse_cpu_devices(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def configure_cpu_devices(spec: str | int, num_seeds: int) -> int:
    """What the command lines' ``--cpu-devices`` does: ``spec`` devices, or with ``"auto"``
    :func:`cpu_devices_for` ``(num_seeds)`` (the same rule for the pure-JAX loop and the Gymnasium
    host loop). ``"auto"`` in a process where JAX has already started keeps its devices; an
    explicit count that cannot be had raises :func:`use_cpu_devices`' ``RuntimeError``. Returns the
    CPU device count in force."""
    if spec != "auto":
        return use_cpu_devices(spec)
    try:
        return use_cpu_devices(cpu_devices_for(num_seeds))
    except RuntimeError:
        return len(jax.devices("cpu"))
