"""The seed axis over devices: seeds are independent, so a run shards its leading (seed) axis
over as many devices as divide ``num_seeds``, and the partitioned program has no communication
inside the loop."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from dmlac_jax.config import Config


def seed_sharding(config: Config) -> NamedSharding | None:
    """Shard the seed axis over ``config.num_devices`` devices (default: all of ``jax.devices()``;
    across hosts after ``jax.distributed.initialize``), reduced to the largest count that divides
    ``num_seeds``. ``None`` (no sharding) on a single device. On a CPU,
    :func:`dmlac_jax.use_cpu_devices` splits the host into several devices."""
    return sharding_over_seeds(seed_device_count(config.num_seeds, config.num_devices))


def seed_device_count(num_seeds: int, limit: int | None = None) -> int:
    """The largest count of ``jax.devices()`` (at most ``limit``) that divides ``num_seeds``."""
    n = min(limit or len(jax.devices()), len(jax.devices()))
    while num_seeds % n:
        n -= 1
    return n


def sharding_over_seeds(n: int) -> NamedSharding | None:
    """The leading (seed) axis sharded over the first ``n`` devices; ``None`` for one device."""
    if n <= 1:
        return None
    return NamedSharding(Mesh(np.asarray(jax.devices()[:n]), ("seeds",)), PartitionSpec("seeds"))


def devices_of(sharding: NamedSharding | None) -> int:
    """How many devices ``sharding`` (from :func:`seed_sharding`) spreads the seeds over: 1 for none."""
    return 1 if sharding is None else sharding.mesh.size


def replicated(sharding: NamedSharding | None) -> NamedSharding | None:
    """A scalar's sharding beside seed-sharded state: replicated over the same mesh."""
    return None if sharding is None else NamedSharding(sharding.mesh, PartitionSpec())


def seed_placement(sharding: NamedSharding | None, seeded_args: int | None = None) -> dict:
    """``jax.jit`` placement for a program over seeds: every output on the seed sharding (left to
    XLA, a zero-size leaf such as uniform replay's ``[seeds, 0]`` priorities comes back replicated
    and would not fit the next call); with ``seeded_args``, that many leading arguments on it too
    (host arrays are split as they go in) and one last argument, the step index, replicated.
    Nothing on one device."""
    if sharding is None:
        return {}
    placement = {"out_shardings": sharding}
    if seeded_args is not None:
        placement["in_shardings"] = (sharding,) * seeded_args + (replicated(sharding),)
    return placement


def fetch(tree: Any) -> Any:
    """Bring a (possibly multi-host, seed-sharded) pytree to the host as numpy."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)
