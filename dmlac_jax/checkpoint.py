"""Atomic checkpoints of a whole run: agent, optimisers, replay with priorities, exploration, RNG
keys, environment state, step and logs, in one msgpack file written by rename."""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any

import jax
import numpy as np
from flax import serialization

from dmlac_jax.config import Config

FILENAME = "checkpoint.msgpack"
# Fields that may differ between the run that wrote a checkpoint and the one resuming it.
_RESUMABLE_DIFFERENCES = {"progress", "chunk_size", "num_devices", "cpu_vector_width", "log_dir"}


def path(directory: str) -> str:
    return os.path.join(directory, FILENAME)


def exists(directory: str) -> bool:
    return os.path.isfile(path(directory))


def save(directory: str, config: Config, state: Any, step: int, logs: dict[str, np.ndarray],
         sweep: Any = None) -> str:
    """Write ``state`` (any pytree of arrays) after ``step`` environment steps, with the logs so far
    (and, for a hyperparameter sweep, its grid: ``sweep.to_dict()``)."""
    os.makedirs(directory, exist_ok=True)
    payload = {
        "config": config.to_json(),
        "sweep": None if sweep is None else sweep.to_json(),
        "step": int(step),
        "state": serialization.to_state_dict(jax.device_get(state)),
        "logs": {k: np.asarray(v) for k, v in logs.items()},
    }
    data = serialization.msgpack_serialize(payload)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".checkpoint-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path(directory))  # atomic: a reader sees the old or the new file, never half
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path(directory)


class CheckpointDamaged(ValueError):
    """The checkpoint file cannot be read (truncated or corrupt)."""


def _read(directory: str) -> dict:
    file = path(directory)
    with open(file, "rb") as f:
        data = f.read()
    try:
        payload = serialization.msgpack_restore(data)
        if not isinstance(payload, dict) or not {"config", "step", "state"} <= set(payload):
            raise ValueError("not a dmlac_jax checkpoint")
        return payload
    except Exception as e:  # noqa: BLE001 — msgpack raises several types for damaged data
        raise CheckpointDamaged(
            f"checkpoint file {file!r} is damaged ({type(e).__name__}: {e}; {len(data)} bytes); start afresh "
            "with --no-resume (resume=False in Python), which overwrites it, or use another directory") from None


def read_config(directory: str) -> Config:
    """The config that wrote the checkpoint in ``directory``."""
    return Config.from_dict(json.loads(_read(directory)["config"]))


def read_header(directory: str) -> tuple[Config, int]:
    """``(config, environment steps done)`` of the checkpoint in ``directory``."""
    payload = _read(directory)
    return Config.from_dict(json.loads(payload["config"])), int(payload["step"])


def config_differences(saved: Config, config: Config) -> list[str]:
    """Fields in which ``config`` differs from the checkpoint's ``saved`` one and that a resume
    may not change (everything but progress display, chunking, device count, CPU vector width and
    TensorBoard directory). ``total_steps`` may change where the steps already done did not depend
    on it (no epsilon-greedy exploration, or the same ``schedule_horizon`` for its epsilon decay):
    a run resumed with more steps is extended."""
    mine, theirs = config.to_dict(), saved.to_dict()
    allowed = set(_RESUMABLE_DIFFERENCES)
    if "epsilon_greedy" not in (saved.effective_exploration, config.effective_exploration) \
            or saved.schedule_horizon == config.schedule_horizon:
        allowed.add("total_steps")
    return sorted(k for k in mine if mine[k] != theirs[k] and k not in allowed)


def explain_differences(diff: list[str]) -> str:
    """Why the fields ``diff`` (from :func:`config_differences`) stop a resume, where a reason is
    not obvious: ``""`` or a sentence to add to the message."""
    if "total_steps" not in diff:
        return ""
    return (" (total_steps: epsilon-greedy exploration decays over the run's length, so the steps "
            "done depend on it; a run with epsilon_horizon set may be extended)")


def check_steps(directory: str, step: int, config: Config) -> None:
    """``ValueError`` if the checkpoint in ``directory``, ``step`` environment steps in, holds more
    steps than ``config.total_steps`` (a run is extended by a resume, never cut)."""
    if step > config.total_steps:
        raise ValueError(f"checkpoint in {directory!r} holds {step} environment steps, more than "
                         f"total_steps={config.total_steps} (--steps); ask for at least {step}, or start "
                         "afresh elsewhere")


def _fill_missing(template: Any, saved: Any) -> Any:
    """``saved`` with every key it lacks taken from ``template`` (state-dict nests of dicts), so a
    checkpoint written before a state field was added still loads; the new field starts fresh."""
    if not isinstance(template, dict) or not isinstance(saved, dict):
        return saved
    return {k: _fill_missing(v, saved[k]) if k in saved else v for k, v in template.items()}


def read_sweep(directory: str) -> dict[str, Any] | None:
    """The grid (``{"fields": [...], "points": [[...], ...]}``) of a sweep's checkpoint; ``None``
    for an ordinary run's."""
    saved = _read(directory).get("sweep")
    return None if saved is None else json.loads(saved)


def check_sweep(directory: str, sweep: Any = None) -> None:
    """``ValueError`` unless the checkpoint in ``directory`` was written by the sweep ``sweep``
    (``None``: by an ordinary run)."""
    _check_sweep(directory, _read(directory), sweep)


def _check_sweep(directory: str, payload: dict, sweep: Any) -> None:
    saved = None if payload.get("sweep") is None else json.loads(payload["sweep"])
    mine = None if sweep is None else sweep.to_dict()
    if saved != mine:
        raise ValueError(f"checkpoint in {directory!r} was written by {_describe(saved)}, not "
                         f"{_describe(mine)}. Use another directory, or start afresh (resume=False; --no-resume).")


def load(directory: str, config: Config, template: Any,
         sweep: Any = None) -> tuple[Any, int, dict[str, np.ndarray]]:
    """Read a checkpoint into the structure of ``template``; ``config`` (and ``sweep``, the grid
    of a hyperparameter sweep, or ``None``) must match the saved one."""
    payload = _read(directory)
    diff = config_differences(Config.from_dict(json.loads(payload["config"])), config)
    if diff:
        raise ValueError(f"checkpoint in {directory!r} was written by a different config; differing "
                         f"fields: {diff}{explain_differences(diff)}. Use another directory or resume=False.")
    _check_sweep(directory, payload, sweep)
    check_steps(directory, int(payload["step"]), config)
    saved = _fill_missing(serialization.to_state_dict(template), payload["state"])
    state = serialization.from_state_dict(template, saved)
    _check_shapes(directory, template, state)
    state = jax.tree.map(lambda t, x: np.asarray(x, dtype=np.asarray(t).dtype), template, state)
    return state, int(payload["step"]), dict(payload.get("logs") or {})


def _check_shapes(directory: str, template: Any, state: Any) -> None:
    """Every loaded array has its template's shape (a checkpoint from a version of the library
    with another state layout, e.g. the sum tree's levels before fan-out 8, must not load)."""
    for (path, t), x in zip(jax.tree_util.tree_flatten_with_path(template)[0], jax.tree.leaves(state)):
        if np.shape(x) != np.shape(t):
            raise ValueError(
                f"checkpoint in {directory!r} holds {jax.tree_util.keystr(path)} with shape {np.shape(x)}, "
                f"but this version of dmlac_jax expects {np.shape(t)} (a checkpoint written by a version "
                f"with another state layout). Use another directory or resume=False.")


def _describe(sweep: dict[str, Any] | None) -> str:
    if sweep is None:
        return "an ordinary run (no sweep)"
    return f"a sweep over {sweep['fields']} with points {sweep['points']}"


def split_sweep(directory: str, point_dirs: list[str], point_configs: list[Config]) -> list[str]:
    """Write one ordinary checkpoint per point of the sweep checkpoint in ``directory``: point
    ``p``'s members (``p*S .. p*S + S - 1``, S = ``point_configs[p].num_seeds``) of the state and
    the logs, under its own config, into ``point_dirs[p]``, so each point's run directory can be
    evaluated or plotted as a run of its own. Returns the paths written."""
    payload = _read(directory)
    if payload.get("sweep") is None:
        raise ValueError(f"checkpoint in {directory!r} does not hold a sweep")
    state, step, logs = payload["state"], int(payload["step"]), dict(payload.get("logs") or {})
    paths = []
    for p, (out, config) in enumerate(zip(point_dirs, point_configs)):
        rows = slice(p * config.num_seeds, (p + 1) * config.num_seeds)
        part = jax.tree.map(lambda x: np.asarray(x)[rows], state)
        learner = part["learner"] if "learner" in part else part  # LoopState or Learner
        learner["hypers"] = {}
        paths.append(save(out, config, part, step, {k: np.asarray(v)[rows] for k, v in logs.items()}))
    return paths
