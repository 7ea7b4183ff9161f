#!/usr/bin/env python
"""Run the thesis experiments (Kuna 2017, chapter 6) and write their results.

Usage::

    python benchmarks/thesis/run.py EXPERIMENT [--seeds N] [--steps N] [--quick] [--force]
                                    [--out-root DIR] [--variants a,b] [--seed S] [--eval-episodes K]
                                    [--no-progress] [--dry-run] [--xla-cache DIR]

EXPERIMENT is one of ``pendulum``, ``pendulum-episodic``, ``mountaincar``, ``reacher``,
``reacher-transfer``, ``gym-protocol`` or ``all`` (every one of them, in that order).

Every variant of an experiment (DMLAC 1-step, multi-step DMLAC, DDPG) is one ``train`` call with
``num_seeds`` seeds vmapped together, checkpointed to ``<run dir>/checkpoint`` after every chunk.
Rerunning the same command resumes an interrupted variant and skips a finished one (``--force``
deletes the experiment's selected run directories and starts them afresh). Output, under
``--out-root`` (default ``docs/results``)::

    <experiment>/
        <variant>/            one run directory per variant (dmlac_jax.results_io.save_run: compact
                              files plus the per-step rewards.csv.gz / metrics.csv.gz, which stay out
                              of git), plus runner.json (status, the config, wall time of every
                              invocation) and checkpoint/ (out of git)
        summary.csv           per variant and metric: mean / IQM / bootstrap 95% CI / min / max over seeds
        experiment.json       the same with per-seed values, extras, the command, figure names
        *.png                 the experiment's figures (figures.py), drawn from the run directories'
                              compact files, so ``report.py`` redraws them from what git holds

``reacher-transfer`` writes ``<variant>-phase1`` (preset ``reacher-transfer``), ``<variant>-phase2``
(``train(phase2_config, init=phase1_result)``; phase 1's agent is restored from its finished
checkpoint when an earlier invocation trained it) and ``scratch-<variant>`` (the second target
learnt from scratch) unless the ``reacher`` experiment's finished runs can stand in for it.
``gym-protocol`` trains with ``Config.eval_every``, so ``train`` itself evaluates the greedy policy in
the real Gymnasium ``Pendulum-v1`` every 1,000 steps; the evaluations also go to ``evals.json``.

``--steps N`` replaces the experiment's length (per phase for reacher-transfer) and scales every
phase's ``total_steps`` (and the transfer's step offset and epsilon horizon, and gym-protocol's
evaluation interval) by ``N / length``. ``--quick`` swaps in tiny networks (16 units), B = 16,
U = 1, a 5,000-transition replay and a learning start of at most a quarter of the run: a smoke
test of the pipeline, whose numbers mean nothing. ``python benchmarks/thesis/report.py`` turns the
results into ``docs/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import shlex
import shutil
import sys
import threading
import time
from typing import Any

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))


# benchmarks/thesis is not a package: its scripts import their siblings from their own folder.
sys.path.insert(0, _HERE)
import spec  # noqa: E402
import stats  # noqa: E402

REPO_ROOT = os.path.dirname(os.path.dirname(_HERE))
DEFAULT_OUT_ROOT = os.path.join(REPO_ROOT, "docs", "results")
RUNNER_FILE = "runner.json"
EXPERIMENT_FILE = "experiment.json"
SUMMARY_CSV = "summary.csv"
EVALS_FILE = "evals.json"

# --quick: a smoke test of the whole pipeline in seconds. Learning starts early enough to update.
QUICK = dict(policy_hidden=(16, 16), value_hidden=(16, 16), embed_dim=16, sa_hidden=(16,), batch_size=16,
             updates_per_step=1, replay_capacity=5_000)


class RunnerError(RuntimeError):
    """A run directory holds something this command cannot continue (a different config, ...)."""


@dataclasses.dataclass
class Options:
    seeds: int = 5
    steps: int | None = None
    quick: bool = False
    force: bool = False
    out_root: str = DEFAULT_OUT_ROOT
    progress: bool = True
    variants: tuple[str, ...] | None = None
    seed: int = 0
    eval_episodes: int | None = None  # gym-protocol; None: spec.GYM_EVAL_EPISODES (2 with --quick)
    dry_run: bool = False


# ------------------------------------------------------------------------------------ helpers


def _git_commit() -> str | None:
    """The library's commit (with "+dirty" for uncommitted changes), to tell runs of versions apart."""
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=_HERE, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", ":/dmlac_jax"], cwd=_HERE,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return (head + ("+dirty" if dirty else "")) or None


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _read_json(path: str) -> Any:
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def _write_json(path: str, obj: Any) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, ensure_ascii=False)
        f.write("\n")
    os.replace(tmp, path)


def _log(msg: str) -> None:
    print(f"[thesis] {msg}", file=sys.stderr, flush=True)


HEARTBEAT_SECONDS = 30.0


def _session_total(meta: dict[str, Any], key: str = "wall_seconds") -> float:
    """``key`` summed over every recorded invocation of a run dir."""
    return sum(float(s.get(key, 0.0) or 0.0) for s in meta["sessions"])


class _SessionClock:
    """Keeps an invocation's wall time in runner.json while it trains: the session is written
    with ``outcome="running"`` when it starts and its ``wall_seconds`` rewritten every
    ``HEARTBEAT_SECONDS``, so a process killed without a chance to clean up (SIGKILL, a machine
    going away) loses at most that much of its time. ``stop()`` ends the rewriting."""

    def __init__(self, path: str, meta: dict[str, Any], session: dict[str, Any]):
        self.path, self.meta, self.session = path, meta, session
        self.t0 = time.perf_counter()
        self._done = threading.Event()
        self._lock = threading.Lock()
        session.update(outcome="running", wall_seconds=0.0)
        meta["sessions"].append(session)
        self.write()
        self._thread = threading.Thread(target=self._beat, daemon=True)
        self._thread.start()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def write(self) -> None:
        with self._lock:
            self.session["wall_seconds"] = self.elapsed()
            self.meta["wall_seconds"] = _session_total(self.meta)
            _write_json(self.path, self.meta)

    def _beat(self) -> None:
        while not self._done.wait(HEARTBEAT_SECONDS):
            self.write()

    def stop(self) -> float:
        self._done.set()
        self._thread.join()
        return self.elapsed()


def _close_stale_sessions(meta: dict[str, Any]) -> None:
    """A session still marked running belongs to a process that was killed: it ended at its
    last recorded wall time."""
    for s in meta.get("sessions", []):
        if s.get("outcome") == "running":
            s["outcome"] = "killed"


def scale_factor(exp, opts: Options) -> float:
    return 1.0 if opts.steps is None else opts.steps / exp.steps


def scaled(n: int, factor: float) -> int:
    return max(1, int(round(n * factor)))


def command_for(name: str, opts: Options) -> str:
    """The canonical command that (re)produces experiment ``name`` with these options."""
    parts = ["python", "benchmarks/thesis/run.py", name, "--seeds", str(opts.seeds)]
    if opts.steps is not None:
        parts += ["--steps", str(opts.steps)]
    if opts.quick:
        parts.append("--quick")
    if opts.seed:
        parts += ["--seed", str(opts.seed)]
    if opts.eval_episodes is not None and name == "gym-protocol":
        parts += ["--eval-episodes", str(opts.eval_episodes)]
    if os.path.abspath(opts.out_root) != os.path.abspath(DEFAULT_OUT_ROOT):
        root = os.path.relpath(opts.out_root, REPO_ROOT) if os.path.abspath(opts.out_root).startswith(REPO_ROOT) \
            else opts.out_root
        parts += ["--out-root", root]
    return shlex.join(parts)


# ---------------------------------------------------------------------------------- configs


def build_config(preset: str, variant, opts: Options, *, total_steps: int, **extra):
    """``Config.preset(preset)`` with the variant's fields, the options and ``extra`` applied."""
    from dmlac_jax import Config

    fields = dict(variant.overrides, num_seeds=opts.seeds, seed=opts.seed, total_steps=total_steps,
                  progress=opts.progress)
    fields.update(extra)
    if opts.quick:
        fields.update(QUICK)
    config = Config.preset(preset, **fields)
    if opts.quick:
        config = config.replace(learning_starts=max(4, min(config.learning_starts, config.total_steps // 4)))
    return config


def standard_config(exp, variant, opts: Options):
    return build_config(exp.preset, variant, opts, total_steps=scaled(exp.steps, scale_factor(exp, opts)))


def transfer_configs(exp, variant, opts: Options):
    """(phase 1, phase 2, from-scratch) configs of reacher-transfer."""
    from dmlac_jax.config import REACHER_TARGET_BOTTOM_RIGHT, REACHER_TARGET_UPPER_LEFT

    f = scale_factor(exp, opts)
    p = scaled(exp.steps, f)
    phase1 = build_config("reacher-transfer", variant, opts, total_steps=p, epsilon_horizon=2 * p,
                          reacher_target=REACHER_TARGET_BOTTOM_RIGHT)
    ls2 = spec.TRANSFER_PHASE2_LEARNING_STARTS
    if opts.quick:
        ls2 = max(4, min(ls2, p // 4))
    phase2 = phase1.replace(reacher_target=REACHER_TARGET_UPPER_LEFT, step_offset=p, epsilon_horizon=2 * p,
                            learning_starts=ls2, total_steps=p)
    scratch = build_config("reacher", variant, opts, total_steps=p, reacher_target=REACHER_TARGET_UPPER_LEFT)
    return phase1, phase2, scratch


def gym_eval_every(exp, opts: Options) -> int:
    return scaled(spec.GYM_EVAL_EVERY, scale_factor(exp, opts))


def gym_eval_episodes(opts: Options) -> int:
    return opts.eval_episodes or (2 if opts.quick else spec.GYM_EVAL_EPISODES)


def gym_config(exp, variant, opts: Options):
    """The pure-JAX Pendulum port with Gymnasium's 200-step limit, evaluated by ``train`` itself
    (``eval_every``) in the real ``Pendulum-v1`` every 1,000 steps (scaled with --steps)."""
    return build_config(exp.preset, variant, opts, total_steps=scaled(exp.steps, scale_factor(exp, opts)),
                        time_limit="standard", eval_every=gym_eval_every(exp, opts), eval_env=spec.GYM_EVAL_ENV,
                        eval_episodes=gym_eval_episodes(opts))


# ------------------------------------------------------------------------------ one variant


def _config_diff(saved: dict[str, Any], config) -> list[str]:
    """Fields a resume may not change in which ``config`` differs from the ``saved`` config dict
    (fields added to Config since it was written take their defaults, as when the library resumes).
    ``total_steps`` counts too: this runner's variants are runs of a fixed length, never extended."""
    from dmlac_jax import Config
    from dmlac_jax import checkpoint as ckpt

    saved_config = Config.from_dict(saved)
    diff = set(ckpt.config_differences(saved_config, config))
    if saved_config.total_steps != config.total_steps:
        diff.add("total_steps")
    return sorted(diff)


def variant_status(run_dir: str) -> str | None:
    meta = _read_json(os.path.join(run_dir, RUNNER_FILE))
    return None if meta is None else meta.get("status")


def _check_run_dir(run_dir: str, config) -> dict[str, Any] | None:
    """runner.json of ``run_dir`` if it was started by ``config``; RunnerError if by another one."""
    meta = _read_json(os.path.join(run_dir, RUNNER_FILE))
    saved = meta.get("config") if meta else None
    if saved is None:
        cfg = _read_json(os.path.join(run_dir, "config.json"))
        saved = cfg
    if saved is not None:
        diff = _config_diff(saved, config)
        if diff:
            raise RunnerError(f"{run_dir} was produced by a different config (differing fields: {diff}); "
                              "pass --force to delete it and start afresh, or use another --out-root")
    return meta


def run_variant(run_dir: str, config, opts: Options, *, init=None, title: str | None = None,
                after_train=None) -> tuple[dict[str, Any], Any]:
    """Train (or resume, or skip when finished) one variant into ``run_dir``.

    Returns ``(runner metadata, TrainResult or None when skipped)``. The wall time of every
    invocation (the ``train`` call: compilation, steps, checkpoints) is added to runner.json.
    """
    from dmlac_jax.results_io import CHECKPOINT_DIR, SUMMARY_FILE, save_run
    from dmlac_jax.training import EnvironmentFailed, TrainingDiverged, train

    meta = _check_run_dir(run_dir, config)
    runner_path = os.path.join(run_dir, RUNNER_FILE)
    if meta and meta.get("status") == "complete" and os.path.isfile(os.path.join(run_dir, SUMMARY_FILE)):
        _log(f"{run_dir}: finished, skipped (--force to redo)")
        return meta, None
    meta = meta or {"sessions": []}
    _close_stale_sessions(meta)
    meta.update(config=config.to_dict(), status="running")
    os.makedirs(run_dir, exist_ok=True)
    checkpoint_dir = os.path.join(run_dir, CHECKPOINT_DIR)
    session = {"started": _now(), "argv": sys.argv[:], "commit": _git_commit()}
    _log(f"{run_dir}: training {config.algo} (n={config.n_step}) on {config.env}, "
         f"{config.num_seeds} seed(s) x {config.total_steps} steps")
    clock = _SessionClock(runner_path, meta, session)
    try:
        result = train(config, init=init, checkpoint_dir=checkpoint_dir, resume=True)
        extra = after_train(result) if after_train is not None else {}
        wall = clock.elapsed()
        save_run(result, run_dir, steps_run=result.steps_run, title=title)
    except BaseException as e:  # recorded, then passed on
        outcome = ("diverged" if isinstance(e, TrainingDiverged) else
                   "environment failed" if isinstance(e, EnvironmentFailed) else
                   "interrupted" if isinstance(e, KeyboardInterrupt) else "failed")
        session.update(wall_seconds=clock.stop(), outcome=outcome, error=str(e) if outcome != "failed" else repr(e))
        meta["wall_seconds"] = _session_total(meta)
        meta["status"] = outcome
        if outcome == "interrupted":
            meta.pop("error", None)
        else:
            meta["error"] = session["error"]
        _write_json(runner_path, meta)
        raise
    clock.stop()
    session.update(wall_seconds=wall, compile_seconds=result.compile_seconds, run_seconds=result.run_seconds,
                   steps_run=result.steps_run, outcome="complete", **extra)
    for key in ("wall_seconds", "compile_seconds", "run_seconds"):
        meta[key] = _session_total(meta, key)
    meta["status"] = "complete"
    meta.pop("error", None)
    meta["finished"] = _now()
    _write_json(runner_path, meta)
    _log(f"{run_dir}: done, final cumulative reward mean {float(result.rewards.sum(1).mean()):.6g}; "
         f"this invocation {wall:.1f} s (compile {result.compile_seconds:.1f} s)")
    return meta, result


def restore_finished(run_dir: str, config):
    """The TrainResult (with ``.agent``) of a finished run, from its complete checkpoint, without training."""
    from dmlac_jax.results_io import CHECKPOINT_DIR
    from dmlac_jax.training import train

    checkpoint_dir = os.path.join(run_dir, CHECKPOINT_DIR)
    if not os.path.isdir(checkpoint_dir):
        raise RunnerError(f"{run_dir} is finished but its checkpoint/ is gone, so its agent cannot be restored; "
                          "pass --force to retrain it")
    _check_run_dir(run_dir, config)
    try:
        from dmlac_jax import load_result
    except ImportError:  # older library: resuming a finished checkpoint restores it without training
        load_result = None
    if load_result is not None:
        result = load_result(checkpoint_dir)
        if result.rewards.shape[1] != config.total_steps:
            raise RunnerError(f"{checkpoint_dir} holds {result.rewards.shape[1]} of {config.total_steps} steps")
        return result
    result = train(config, checkpoint_dir=checkpoint_dir, resume=True)
    if result.steps_run != 0:
        raise RunnerError(f"restoring {checkpoint_dir} unexpectedly trained {result.steps_run} steps")
    return result


# ------------------------------------------------------------------- gym-protocol evaluation


def write_evaluations(run_dir: str, result) -> dict[str, Any]:
    """``evals.json``: the periodic evaluations ``train`` made (``TrainResult.evaluations``)."""
    c = result.config
    ev = result.evaluations or {}
    steps = [int(x) for x in np.asarray(ev.get("step", []))]
    returns = np.asarray(ev.get("returns", np.zeros((c.num_seeds, 0))), dtype=float)  # [num_seeds, K]
    data = {"env_id": c.eval_env, "episodes": c.eval_episodes, "every": c.eval_every,
            "steps": {str(s): [float(x) for x in returns[:, k]] for k, s in enumerate(steps)}}
    _write_json(os.path.join(run_dir, EVALS_FILE), data)
    return data


# ------------------------------------------------------------------------------ experiments


def _selected(exp, opts: Options):
    if opts.variants is None:
        return list(exp.variants)
    keys = {v.key for v in exp.variants}
    unknown = sorted(set(opts.variants) - keys)
    if unknown:
        raise RunnerError(f"{exp.name} has no variant(s) {unknown}; its variants: {sorted(keys)}")
    return [v for v in exp.variants if v.key in opts.variants]


def _title(exp, opts: Options, what: str = "") -> str:
    """``"<short name>: <what>"``, and a second line naming non-thesis settings."""
    import figures  # sibling module; imports dmlac_jax and matplotlib

    return figures.title(exp, what, quick=opts.quick, steps=opts.steps, seeds=opts.seeds)


def _force_clean(dirs: list[str], opts: Options) -> None:
    if opts.force:
        for d in dirs:
            if os.path.isdir(d):
                _log(f"--force: removing {d}")
                shutil.rmtree(d)


def run_standard(exp, opts: Options) -> list[str]:
    exp_dir = os.path.join(opts.out_root, exp.name)
    variants = _selected(exp, opts)
    _force_clean([os.path.join(exp_dir, v.key) for v in variants], opts)
    failures = []
    for v in variants:
        config = standard_config(exp, v, opts)
        if opts.dry_run:
            _print_dry(exp.name, v.key, config)
            continue
        try:
            run_variant(os.path.join(exp_dir, v.key), config, opts, title=_title(exp, opts, v.label))
        except Exception as e:  # noqa: BLE001 — record and go on with the other variants
            if isinstance(e, RunnerError):
                raise
            _log(f"{exp.name}/{v.key} failed: {e}")
            failures.append(f"{exp.name}/{v.key}: {e}")
    return failures


def run_transfer(exp, opts: Options) -> list[str]:
    exp_dir = os.path.join(opts.out_root, exp.name)
    variants = _selected(exp, opts)
    dirs = []
    for v in variants:
        dirs += [os.path.join(exp_dir, f"{v.key}-phase1"), os.path.join(exp_dir, f"{v.key}-phase2"),
                 os.path.join(exp_dir, f"scratch-{v.key}")]
    _force_clean(dirs, opts)
    failures = []
    for v in variants:
        phase1_cfg, phase2_cfg, scratch_cfg = transfer_configs(exp, v, opts)
        if opts.dry_run:
            _print_dry(exp.name, f"{v.key}-phase1", phase1_cfg)
            _print_dry(exp.name, f"{v.key}-phase2", phase2_cfg)
            if _reacher_baseline(opts, v, scratch_cfg) is None:
                _print_dry(exp.name, f"scratch-{v.key}", scratch_cfg)
            continue
        d1, d2 = os.path.join(exp_dir, f"{v.key}-phase1"), os.path.join(exp_dir, f"{v.key}-phase2")
        try:
            if variant_status(d2) == "complete":
                run_variant(d2, phase2_cfg, opts)  # checks the config and logs the skip
            else:
                _, phase1 = run_variant(d1, phase1_cfg, opts, title=_title(exp, opts, f"{v.label}, phase 1"))
                if phase1 is None:
                    phase1 = restore_finished(d1, phase1_cfg)
                run_variant(d2, phase2_cfg, opts, init=phase1, title=_title(exp, opts, f"{v.label}, phase 2"))
            if _reacher_baseline(opts, v, scratch_cfg) is None:
                run_variant(os.path.join(exp_dir, f"scratch-{v.key}"), scratch_cfg, opts,
                            title=_title(exp, opts, f"{v.label}, from scratch"))
        except Exception as e:  # noqa: BLE001
            if isinstance(e, RunnerError):
                raise
            _log(f"{exp.name}/{v.key} failed: {e}")
            failures.append(f"{exp.name}/{v.key}: {e}")
    return failures


_SCRATCH_IGNORED = {"total_steps", "epsilon_horizon"}


def _reacher_baseline(opts: Options, variant, scratch_cfg) -> str | None:
    """The run dir of the ``reacher`` experiment's variant if it can stand in for learning the
    second target from scratch: finished, same settings apart from its length, at least as long."""
    run_dir = os.path.join(opts.out_root, "reacher", variant.key)
    meta = _read_json(os.path.join(run_dir, RUNNER_FILE))
    if not meta or meta.get("status") != "complete":
        return None
    diff = set(_config_diff(meta["config"], scratch_cfg)) - _SCRATCH_IGNORED
    if diff or meta["config"]["total_steps"] < scratch_cfg.total_steps:
        return None
    return run_dir


def run_gym(exp, opts: Options) -> list[str]:
    exp_dir = os.path.join(opts.out_root, exp.name)
    variants = _selected(exp, opts)
    _force_clean([os.path.join(exp_dir, v.key) for v in variants], opts)
    failures = []
    for v in variants:
        config = gym_config(exp, v, opts)
        if opts.dry_run:
            _print_dry(exp.name, v.key, config)
            continue
        run_dir = os.path.join(exp_dir, v.key)

        def after(result, run_dir=run_dir, config=config):
            data = write_evaluations(run_dir, result)
            wanted = range(config.eval_every, config.total_steps + 1, config.eval_every)  # as train() does
            missing = [t for t in wanted if str(t) not in data["steps"]]
            if missing:
                raise RuntimeError(f"train() returned no evaluation at steps {missing}")
            return {}

        try:
            run_variant(run_dir, config, opts, title=_title(exp, opts, v.label), after_train=after)
        except Exception as e:  # noqa: BLE001
            if isinstance(e, RunnerError):
                raise
            _log(f"{exp.name}/{v.key} failed: {e}")
            failures.append(f"{exp.name}/{v.key}: {e}")
    return failures


def _print_dry(exp_name: str, key: str, config, note: str = "") -> None:
    from dmlac_jax import Config

    base = Config().to_dict()
    diff = {k: v for k, v in config.to_dict().items() if base.get(k) != v and k != "progress"}
    updates = max(0, config.total_steps - config.learning_starts) * config.updates_per_step
    print(f"{exp_name}/{key}: {updates} updates per seed x {config.num_seeds} seeds; {diff}"
          + (f"; {note}" if note else ""))


# ------------------------------------------------------------------------------- summaries


def _load(run_dir: str, *, per_step: bool = False):
    """(RunData, runner.json) of a finished run directory; (None, runner.json or None) otherwise.
    The summaries read the compact files only, unless ``per_step``."""
    from dmlac_jax.results_io import load_run

    meta = _read_json(os.path.join(run_dir, RUNNER_FILE))
    if not meta or meta.get("status") != "complete":
        return None, meta
    return load_run(run_dir, per_step=per_step), meta


def _metric(values) -> dict[str, Any]:
    s = stats.summarize(values)
    s["values"] = [float(x) for x in np.asarray(values, dtype=float)]
    return s


def _timing(*metas) -> dict[str, float]:
    return {k: float(sum(float(m.get(k, 0.0) or 0.0) for m in metas if m))
            for k in ("wall_seconds", "compile_seconds", "run_seconds")}


def _first_episode_steps(run) -> list[int | None]:
    return [lens[0] if lens else None for lens in run.episode_lengths]


def summarize_experiment(exp, opts: Options, failures: list[str]) -> dict[str, Any]:
    """Read the experiment's run dirs (their compact files), write summary.csv, experiment.json
    and the figures (figures.draw_experiment, as report.py redraws them)."""
    import figures  # sibling module; imports dmlac_jax and matplotlib

    exp_dir = os.path.join(opts.out_root, exp.name)
    os.makedirs(exp_dir, exist_ok=True)
    out: dict[str, Any] = {
        "experiment": exp.name, "title": exp.title, "command": command_for(exp.name, opts),
        "argv": sys.argv[:], "updated": _now(), "quick": opts.quick, "steps_option": opts.steps,
        "num_seeds": opts.seeds, "headline": exp.headline, "thesis_figure": exp.thesis_figure,
        "variants": {}, "figures": {}, "notes": [], "failures": failures,
    }

    if exp.name == "reacher-transfer":
        _summarize_transfer(exp, opts, exp_dir, out)
    else:
        for v in exp.variants:
            run, meta = _load(os.path.join(exp_dir, v.key))
            entry: dict[str, Any] = {"label": v.label, "run_dir": v.key,
                                     "status": (meta or {}).get("status", "not run")}
            out["variants"][v.key] = entry
            if run is None:
                continue
            entry.update(num_seeds=run.num_seeds, total_steps=int(run.total_steps), **_timing(meta))
            entry["metrics"] = {"final_cumulative_reward": _metric(run.final_cumulative_reward)}
            entry["headline_metric"] = "final_cumulative_reward"
            if exp.name == "pendulum-episodic":
                firsts = _first_episode_steps(run)
                entry["first_episode_steps"] = firsts
                done = [x for x in firsts if x is not None]
                entry["first_episode_finished"] = len(done)
                entry["first_episode_steps_mean"] = float(np.mean(done)) if done else None
                entry["num_episodes"] = [len(r) for r in run.episode_returns]
            if exp.name == "mountaincar":
                reached = [len(r) > 0 for r in run.episode_returns]
                entry["seeds_reaching_goal"] = int(sum(reached))
                entry["first_goal_step"] = _first_episode_steps(run)
                entry["num_episodes"] = [len(r) for r in run.episode_returns]
                # How fast each seed drives to the goal once the OU first episode is over.
                entry["median_episode_length_after_first"] = [
                    float(np.median(lens[1:])) if len(lens) > 1 else None for lens in run.episode_lengths]
            if exp.name == "gym-protocol":
                _gym_entry(os.path.join(exp_dir, v.key), run, meta, entry)
        if exp.name == "pendulum-episodic":
            firsts = {k: e.get("first_episode_steps_mean") for k, e in out["variants"].items()}
            if firsts.get("dmlac-1step") is not None and firsts.get("ddpg") is not None:
                out["first_episode_ddpg_minus_dmlac"] = firsts["ddpg"] - firsts["dmlac-1step"]

    out["figures"] = figures.draw_experiment(exp, exp_dir, out)
    _write_summary_csv(os.path.join(exp_dir, SUMMARY_CSV), out)
    _write_json(os.path.join(exp_dir, EXPERIMENT_FILE), out)
    return out


def _summarize_transfer(exp, opts: Options, exp_dir: str, out: dict[str, Any]) -> None:
    scratch_sources = set()
    for v in exp.variants:
        run1, meta1 = _load(os.path.join(exp_dir, f"{v.key}-phase1"))
        run2, meta2 = _load(os.path.join(exp_dir, f"{v.key}-phase2"))
        status = (meta2 or meta1 or {}).get("status", "not run")
        if run2 is None and run1 is not None:
            status = "phase 1 only"
        entry: dict[str, Any] = {"label": v.label, "run_dir": f"{v.key}-phase2", "status": status}
        out["variants"][v.key] = entry
        if run2 is not None:
            offset = int(run2.config.get("step_offset", 0))
            entry.update(num_seeds=run2.num_seeds, total_steps=int(run2.total_steps), step_offset=offset,
                         **_timing(meta1, meta2))
            entry["phase_wall_seconds"] = [float((meta1 or {}).get("wall_seconds", 0.0)),
                                           float(meta2.get("wall_seconds", 0.0))]
            entry["metrics"] = {"phase2_cumulative_reward": _metric(run2.final_cumulative_reward)}
            entry["headline_metric"] = "phase2_cumulative_reward"
            if run1 is not None:
                entry["metrics"]["phase1_cumulative_reward"] = _metric(run1.final_cumulative_reward)
        # Learning the second target from scratch for as many steps as phase 2 has.
        _, _, scratch_cfg = transfer_configs(exp, v, opts)
        source = _reacher_baseline(opts, v, scratch_cfg)
        n = scratch_cfg.total_steps
        if source is None:
            source = os.path.join(exp_dir, f"scratch-{v.key}")
            how = f"a from-scratch run of {n} steps (reacher preset, epsilon over its {n} steps)"
        else:
            how = f"the first {n} steps of the reacher experiment's run (epsilon over its full length)"
        # The per-step rewards when the run dir still has them, else its curve (every 10th step).
        run_s, meta_s = _load(source, per_step=True)
        if run_s is not None and run_s.total_steps >= n:
            try:
                s = run_s.cumulative_at(n)
            except ValueError as e:
                out["notes"].append(f"{v.key}: no from-scratch comparison ({e})")
                continue
            entry.setdefault("metrics", {})["scratch_cumulative_reward"] = _metric(s)
            entry["scratch_source"] = os.path.relpath(source, exp_dir)
            entry["scratch_how"] = how
            if os.path.relpath(source, exp_dir).startswith("scratch-"):
                entry["scratch_wall_seconds"] = float(meta_s.get("wall_seconds", 0.0))
            scratch_sources.add(how)
    out["notes"] += [f"from-scratch comparison: {h}" for h in sorted(scratch_sources)]


def _gym_entry(run_dir: str, run, meta, entry: dict[str, Any]) -> None:
    evals = _read_json(os.path.join(run_dir, EVALS_FILE)) or {"steps": {}}
    steps = sorted(int(s) for s in evals["steps"])
    entry["eval"] = {"env_id": evals.get("env_id"), "episodes": evals.get("episodes"),
                     "every": evals.get("every"), "steps": steps,
                     "returns": [evals["steps"][str(s)] for s in steps]}
    if steps:
        entry["metrics"]["final_eval_return"] = _metric(evals["steps"][str(steps[-1])])
        entry["metrics"]["final_eval_return"]["step"] = steps[-1]
        entry["headline_metric"] = "final_eval_return"
    entry["num_episodes"] = [len(r) for r in run.episode_returns]


def _write_summary_csv(path: str, out: dict[str, Any]) -> None:
    import csv

    cols = ["variant", "label", "metric", "n", "mean", "iqm", "ci_low", "ci_high", "min", "max", "std",
            "wall_seconds", "total_steps", "values"]
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for key, e in out["variants"].items():
            for metric, s in (e.get("metrics") or {}).items():
                w.writerow([key, e["label"], metric, s["n"], *(repr(s[k]) for k in
                            ("mean", "iqm", "ci_low", "ci_high", "min", "max", "std")),
                            repr(e.get("wall_seconds")), e.get("total_steps"),
                            " ".join(repr(x) for x in s["values"])])
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------ main


RUNNERS = {"reacher-transfer": run_transfer, "gym-protocol": run_gym}


def run_experiment(name: str, opts: Options) -> list[str]:
    exp = spec.EXPERIMENTS[name]
    _log(f"=== {name}: {command_for(name, opts)}")
    failures = RUNNERS.get(name, run_standard)(exp, opts)
    if not opts.dry_run:
        summary = summarize_experiment(exp, opts, failures)
        for key, e in summary["variants"].items():
            m = (e.get("metrics") or {}).get(e.get("headline_metric", ""), None)
            if m:
                _log(f"{name}/{key}: {e['headline_metric']} mean {m['mean']:.6g}  IQM {m['iqm']:.6g}  "
                     f"95% CI [{m['ci_low']:.6g}, {m['ci_high']:.6g}]  wall {e.get('wall_seconds', 0):.0f} s")
            else:
                _log(f"{name}/{key}: {e['status']}")
        _log(f"wrote {os.path.join(opts.out_root, name)}")
    return failures


def make_parser() -> argparse.ArgumentParser:
    from dmlac_jax.devices import cpu_devices_argument

    p = argparse.ArgumentParser(prog="run.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", choices=[*spec.ORDER, "all"])
    p.add_argument("--seeds", type=int, default=5, help="seeds per variant, vmapped (default 5)")
    p.add_argument("--steps", type=int, help="replace the experiment's length (per phase for reacher-transfer); "
                                             "every phase is scaled by the same factor")
    p.add_argument("--quick", action="store_true", help="tiny networks and few updates: a smoke test")
    p.add_argument("--force", action="store_true", help="delete the selected variants' run dirs and retrain")
    p.add_argument("--out-root", default=DEFAULT_OUT_ROOT, help="where <experiment>/ dirs go (default docs/results)")
    p.add_argument("--variants", help="comma-separated variant keys to run (default: all of the experiment's)")
    p.add_argument("--seed", type=int, default=0, help="first seed (seed i uses PRNGKey(seed + i))")
    p.add_argument("--eval-episodes", type=int, help=f"gym-protocol: episodes per evaluation "
                                                     f"(default {spec.GYM_EVAL_EPISODES}, 2 with --quick)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--dry-run", action="store_true", help="print each variant's config and update count; train nothing")
    p.add_argument("--cpu-devices", type=cpu_devices_argument, default="auto", metavar="auto|N",
                   help="CPU devices to shard the seeds over (default auto: dmlac_jax.cpu_devices_for(seeds), as "
                        "`dmlac-jax train`; docs/PERFORMANCE.md)")
    p.add_argument("--xla-cache", help="persistent XLA compilation cache directory (speeds up reruns)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    if args.seeds < 1 or (args.steps is not None and args.steps < 1):
        print("error: --seeds and --steps must be positive", file=sys.stderr)
        return 2
    variants = tuple(s.strip() for s in args.variants.split(",") if s.strip()) if args.variants else None
    if variants and args.experiment == "all":
        print("error: --variants needs a single experiment", file=sys.stderr)
        return 2
    from dmlac_jax.devices import configure_cpu_devices

    try:  # before JAX's first computation, as `dmlac-jax train` does (auto: cpu_devices_for(seeds))
        configure_cpu_devices(args.cpu_devices, args.seeds)
    except RuntimeError as e:
        print(f"error: --cpu-devices {args.cpu_devices}: {e}", file=sys.stderr)
        return 2
    if args.xla_cache:
        import jax

        jax.config.update("jax_compilation_cache_dir", args.xla_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    opts = Options(seeds=args.seeds, steps=args.steps, quick=args.quick, force=args.force,
                   out_root=os.path.abspath(args.out_root), progress=not args.no_progress, variants=variants,
                   seed=args.seed, eval_episodes=args.eval_episodes, dry_run=args.dry_run)
    names = list(spec.ORDER) if args.experiment == "all" else [args.experiment]
    failures = []
    try:
        for name in names:
            failures += run_experiment(name, opts)
    except RunnerError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    if failures:
        print("failed:\n  " + "\n  ".join(failures), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
