"""Host-side bookkeeping between chunks, shared by both loops: the logs so far, the progress bar,
due evaluations, checkpoints, TensorBoard logs, the stop on a faulty environment or a diverged learner, and the
assembly of the :class:`~dmlac_jax.training.state.TrainResult`."""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from dmlac_jax import checkpoint as ckpt
from dmlac_jax.config import Config, eval_env_id
from dmlac_jax.evaluation import evaluate_policy
from dmlac_jax.sweep import Sweep, describe_member
from dmlac_jax.training.setup import Components, seed_offsets
from dmlac_jax.training.sharding import fetch
from dmlac_jax.training.state import EnvironmentFailed, Learner, StepLog, TrainingDiverged, TrainResult
from dmlac_jax.training.tensorboard import TensorBoardLog

# The evaluation after step t seeds seed i's episodes from EVAL_SEED_BASE + t + i + eval_seed_offset.
EVAL_SEED_BASE = 10_000


class Recorder:
    """The logs of a run (``{name: [num_seeds, steps]}``), kept chunk by chunk.

    ``record(...)`` ends a chunk: it stops with :class:`EnvironmentFailed` or
    :class:`TrainingDiverged`, runs a due evaluation, keeps the logs, writes the checkpoint and
    advances the progress bar. Use it as a context manager so the bar is closed."""

    def __init__(self, parts: Components, checkpoint_dir: str | None, start_step: int = 0,
                 saved_logs: dict[str, np.ndarray] | None = None, sweep: Sweep | None = None):
        self.parts = parts
        self.config = parts.config
        self.checkpoint_dir = checkpoint_dir
        self.sweep = sweep
        self.seed_offsets = seed_offsets(self.config, sweep)
        self.chunks: list[dict[str, np.ndarray]] = [saved_logs] if saved_logs else []
        self.bar = _progress_bar(self.config, start_step)
        self.tensorboard = None
        if self.config.log_dir and jax.process_index() == 0:
            groups = texts = None
            if sweep:
                s = sweep.seeds_per_point(self.config.num_seeds)
                groups = [sweep.label(m // s) for m in range(self.config.num_seeds)]
                texts = [sweep.point_config(self.config, m // s).replace(num_seeds=s).to_json()
                         for m in range(self.config.num_seeds)]
            self.tensorboard = TensorBoardLog(self.config, self.seed_offsets, groups, texts)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.tensorboard is not None:
            self.tensorboard.close()

    def logs(self) -> dict[str, np.ndarray]:
        """Every log so far, ``[num_seeds, steps]`` each."""
        if not self.chunks:
            return {}
        return {k: np.concatenate([c[k] for c in self.chunks], axis=1) for k in self.chunks[0]}

    def record(self, log: dict[str, np.ndarray], n_valid: int, t_end: int, agent_states: Any,
               snapshot: Callable[[], Any]) -> None:
        """End the chunk of ``n_valid`` steps that ends at step ``t_end`` (``log [num_seeds, >= n_valid]``;
        ``agent_states`` on device, ``snapshot()`` the whole state to checkpoint)."""
        config, t_start = self.config, t_end - n_valid
        log = {k: v[:, :n_valid] for k, v in log.items()}
        env_finite = log.pop("env_finite", None)
        if env_finite is not None and not env_finite.all():
            bad = np.argwhere(~env_finite)  # rows (seed, step in chunk)
            seed, index = bad[np.argmin(bad[:, 1])]
            raise EnvironmentFailed(nonfinite_env_message(config, t_start + int(index), int(seed), self.sweep))
        metrics_ok = all(np.isfinite(v).all() for k, v in log.items() if k.startswith("metric/"))
        if not (metrics_ok and check_finite(agent_states)):
            raise TrainingDiverged(_diverged_message(config, t_start, t_end, log, self.sweep))
        if config.eval_every:
            log["eval_return"] = self._evaluation_column(log, t_end, agent_states)
        self.chunks.append(log)
        if self.tensorboard is not None:
            self.tensorboard.write(log, t_start)
        if self.checkpoint_dir is not None:
            state = snapshot()
            if jax.process_index() == 0:
                ckpt.save(self.checkpoint_dir, config, state, t_end, self.logs(), self.sweep)
        if self.bar is not None:
            self.bar.update(n_valid)
        if self.tensorboard is not None:
            self.tensorboard.restart_clock()

    def _evaluation_column(self, log: dict[str, np.ndarray], t_end: int, agent_states: Any) -> np.ndarray:
        """``[num_seeds, chunk]``: NaN, except at the chunk's last step when ``t_end`` is a multiple
        of ``eval_every``, where it holds each seed's mean greedy return in the evaluation env."""
        config = self.config
        column = np.full(log["reward"].shape, np.nan)
        if t_end % config.eval_every == 0:
            column[:, -1] = evaluate_policy(config, fetch(agent_states), self.parts.agent.obs_dim,
                                            np.asarray(self.parts.exploration.action_low, np.float32),
                                            eval_env_id(config), config.eval_episodes,
                                            seed=EVAL_SEED_BASE + t_end + config.eval_seed_offset,
                                            seed_offsets=self.seed_offsets)
        return column

    def result(self, learner: Learner, compile_seconds: float, run_seconds: float, action_low,
               action_high, steps_run: int, devices: int = 1) -> TrainResult:
        return assemble_result(self.parts, self.logs(), learner, compile_seconds, run_seconds,
                               action_low, action_high, steps_run, devices)


def flatten_log(log: StepLog) -> dict[str, np.ndarray]:
    """A chunk's :class:`StepLog` as ``{name: [num_seeds, chunk]}`` numpy arrays (metrics as ``metric/<name>``)."""
    out = {"reward": log.reward, "terminated": log.terminated, "truncated": log.truncated,
           "episode_return": log.episode_return, "episode_length": log.episode_length,
           "updated": log.updated, "env_finite": log.env_finite}
    out.update({f"metric/{k}": v for k, v in log.metrics.items()})
    return {k: np.asarray(v) for k, v in out.items()}


def assemble_result(parts: Components, logs: dict[str, np.ndarray], learner: Learner,
                    compile_seconds: float, run_seconds: float, action_low, action_high,
                    steps_run: int, devices: int = 1) -> TrainResult:
    """The :class:`TrainResult` of ``logs`` (a whole run's) and the final ``learner``."""
    config = parts.config
    done = logs["terminated"] | logs["truncated"]
    episode_returns = [logs["episode_return"][i][done[i]].astype(float).tolist()
                       for i in range(config.num_seeds)]
    episode_lengths = [logs["episode_length"][i][done[i]].astype(int).tolist()
                       for i in range(config.num_seeds)]
    updated = logs["updated"].astype(bool)
    metrics = {k.split("/", 1)[1]: np.where(updated, v, np.nan) for k, v in logs.items()
               if k.startswith("metric/")}
    evaluations = {}
    if "eval_return" in logs:
        steps = np.flatnonzero(np.isfinite(logs["eval_return"][0]))
        evaluations = {"step": steps + 1, "returns": logs["eval_return"][:, steps]}
    return TrainResult(
        config=config, rewards=logs["reward"].astype(np.float32), terminated=logs["terminated"],
        truncated=logs["truncated"], episode_returns=episode_returns, episode_lengths=episode_lengths,
        metrics=metrics, agent=fetch(learner.agent), state=learner,
        compile_seconds=compile_seconds, run_seconds=run_seconds, steps_run=steps_run,
        obs_dim=parts.agent.obs_dim, evaluations=evaluations, devices=devices,
        update_steps=int(updated[0].sum()) if updated.size else 0,
        action_low=np.asarray(action_low, np.float32), action_high=np.asarray(action_high, np.float32))


@jax.jit
def _all_finite(tree: Any) -> jax.Array:
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else jnp.bool_(True)


def check_finite(tree: Any) -> bool:
    """Whether every float leaf of ``tree`` is finite (reduced on device, one scalar comes back)."""
    return bool(_all_finite(tree))


def nonfinite_env_message(config: Config, step: int, seed: int, sweep: Sweep | None = None) -> str:
    """The one line that stops a run whose environment returned a NaN/inf observation or reward."""
    return (f"environment {config.env!r} returned a non-finite observation or reward at step {step} "
            f"of {describe_member(config, seed, sweep)}; the run stopped there and the last good "
            "checkpoint (if a checkpoint_dir was given) is kept")


def _diverged_message(config: Config, t_start: int, t_end: int, logs: dict[str, np.ndarray],
                      sweep: Sweep | None = None) -> str:
    metrics = {k.split("/", 1)[1]: v for k, v in logs.items() if k.startswith("metric/")}
    bad = [k for k, v in metrics.items() if not np.isfinite(v).all()]
    members = sorted({int(m) for v in metrics.values() for m in np.flatnonzero(~np.isfinite(v).all(axis=1))})
    where = ""
    if members:
        shown = "; ".join(describe_member(config, m, sweep) for m in members[:4])
        where = f" in {shown}" + (f" and {len(members) - 4} more" if len(members) > 4 else "")
    return (f"training diverged between steps {t_start} and {t_end} of {config.algo} on {config.env}{where}: "
            f"non-finite {', '.join(bad) or 'parameters'}. The last good checkpoint (if a checkpoint_dir "
            f"was given) is kept; try lower learning rates or a smaller discount.")


def _progress_bar(config: Config, initial: int):
    if not config.progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=config.total_steps, initial=initial, desc=f"{config.algo} {config.env}",
                unit="step", leave=False)
