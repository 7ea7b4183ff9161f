#!/usr/bin/env python
"""Run the standard-protocol benchmark: a preset's task for each algorithm over many seeds, with
the deterministic policy evaluated in the real Gymnasium environment every ``eval_every`` steps.

Usage::

    python benchmarks/standard/run.py TASK [--algos mbac,sac,ddpg] [--seeds 10] [--seed 0]
                                      [--group 5] [--eval-group N] [--steps N] [--eval-every N]
                                      [--eval-episodes 10] [--set field=value ...] [--out-root DIR]
                                      [--force]

``TASK`` is a standard preset: ``pendulum-v1``, ``mountaincar-v0``, ``reacher-v5`` or
``halfcheetah-v5``. Every algorithm runs on the same training seeds ``seed .. seed + seeds - 1``,
``--group`` seeds per ``train`` call (vmapped, and sharded over ``cpu_devices_for(group)`` CPU
devices as ``dmlac-jax train`` shards them), and is evaluated on the same evaluation seeds
(Gymnasium seed 10,000 + t + the seed's place at step t: its index in its group, or with
``--eval-group N`` its index in a group of N, so ``--group 1 --eval-group 5`` runs one seed per
call, each small enough to finish in one sitting, on the episodes a group of 5 meets).
Each group is checkpointed after every chunk; rerunning the command resumes an interrupted group
and skips a finished one (``--force`` starts the selected ones afresh); rerunning it with a larger
``--steps`` extends a finished group from its checkpoint (the Gymnasium environments restart an
episode there, as on any resume). A process claims a group while it trains it (an ``flock`` on
``group.lock`` in its directory, dropped when the process ends however it ends), so the same
command started twice at once on one machine shares the groups out: each process skips the ones
the other is training (and under ``--force``, the ones the other finished since it started),
which fills a CPU that one run of ``--group 1`` leaves partly idle. Output under
``--out-root`` (default ``docs/standard``)::

    <task>/<algo>/seeds-<first>-<last>/
        evals.json      steps, per-seed returns at every evaluation, training seeds, wall time,
                        updates/s, the config and the command (and ``earlier_commands``, those
                        of the attempts before it, where they differ)
        checkpoint/     (out of git)
        group.lock      the lock a process holds while it trains the group (out of git)

``python benchmarks/standard/report.py`` turns every ``evals.json`` into IQM curves with
stratified-bootstrap CIs (rliable), probabilities of improvement and a table in docs/STANDARD.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(os.path.dirname(_HERE))
sys.path.insert(0, os.path.dirname(_HERE))

TASKS = ("pendulum-v1", "mountaincar-v0", "reacher-v5", "halfcheetah-v5")
DEFAULT_OUT = os.path.join(_ROOT, "docs", "standard")


def group_dir(out_root: str, task: str, algo: str, first: int, last: int) -> str:
    return os.path.join(out_root, task, algo, f"seeds-{first}-{last}")


def eval_place(first: int, args) -> int:
    """The place of the group starting at training seed ``first`` in a group of ``--eval-group``
    seeds (the group's ``eval_seed_offset``): 0 unless ``--eval-group`` exceeds ``--group``."""
    return (first - args.seed) % (args.eval_group or args.group)


def build_config(task: str, algo: str, first: int, count: int, args):
    from _common import parse_set
    from dmlac_jax import Config

    overrides = dict(algo=algo, seed=first, num_seeds=count, progress=not args.no_progress,
                     eval_seed_offset=eval_place(first, args))
    if args.steps:
        overrides["total_steps"] = args.steps
    if args.eval_every:
        overrides["eval_every"] = args.eval_every
    if args.eval_episodes:
        overrides["eval_episodes"] = args.eval_episodes
    overrides.update(parse_set(args.set or []))
    return Config.preset(task, **overrides)


def _attempts(checkpoint_dir: str, now: float, command: str) -> list[dict]:
    """The earlier attempts at a group (``{"start", "end", "command"}``: wall-clock seconds and the
    command line) from the ledger in its checkpoint directory, an unfinished one closed at its last
    checkpoint (what came after that is redone and counted by the next attempt), and a new one
    started ``now`` by ``command``."""
    from dmlac_jax import checkpoint

    ledger = os.path.join(checkpoint_dir, "attempts.json")
    attempts = []
    if os.path.exists(ledger):
        with open(ledger) as f:
            attempts = json.load(f)
    if attempts and attempts[-1].get("end") is None:
        saved = os.path.getmtime(checkpoint.path(checkpoint_dir)) if checkpoint.exists(checkpoint_dir) else 0.0
        attempts[-1]["end"] = max(attempts[-1]["start"], saved)
    attempts.append({"start": now, "end": None, "command": command})
    os.makedirs(checkpoint_dir, exist_ok=True)
    with open(ledger, "w") as f:
        json.dump(attempts, f)
    return attempts


LOCK_NAME = "group.lock"


def claim_group(run_dir: str):
    """Claim group ``run_dir`` for this process: an exclusive ``flock`` on its lock file, held
    until :func:`release_group` (the kernel drops it when the process dies, however it dies).
    Returns ``(handle, None)``, or ``(None, why)`` while another process holds it; the file names
    its holder (``{"pid", "host"}``). Several ``run.py`` processes given the same command thus
    share its groups out between them (on one machine: ``flock`` is not shared across hosts on
    every network file system)."""
    import fcntl
    import socket

    os.makedirs(run_dir, exist_ok=True)
    handle = open(os.path.join(run_dir, LOCK_NAME), "a+")
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        try:
            holder = json.loads(handle.read())
            who = f"process {holder['pid']} on {holder['host']}"
        except (ValueError, KeyError, TypeError):  # the holder has not written its name yet
            who = "another process"
        handle.close()
        return None, f"is being trained by {who}"
    handle.seek(0)
    handle.truncate()
    handle.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname()}))
    handle.flush()
    return handle, None


def release_group(handle) -> None:
    """Let go of a group claimed by :func:`claim_group` (the file stays; only its lock is held)."""
    import fcntl

    fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
    handle.close()


def finished_run_status(stored, config, checkpoint_dir: str) -> tuple[str, str]:
    """What to do with a group whose finished run had config ``stored`` (its checkpoint in
    ``checkpoint_dir``) when ``config`` is asked for: ``("skip", "")`` when it is that run,
    ``("extend", "")`` when ``config`` is the same run with more steps and the steps done did not
    depend on the total (:func:`dmlac_jax.checkpoint.config_differences`), else ``("refuse", why)``."""
    from dmlac_jax import checkpoint

    diff = checkpoint.config_differences(stored, config)
    if diff == ["total_steps"]:
        return "refuse", (f"holds a run of {stored.total_steps} steps whose epsilon-greedy exploration "
                          "decayed over them, so it cannot be extended")
    if diff:
        return "refuse", f"holds a run of another config (differing fields: {diff})"
    if config.total_steps == stored.total_steps:
        return "skip", ""
    if config.total_steps < stored.total_steps:
        return "refuse", f"holds a run of {stored.total_steps} steps, more than --steps {config.total_steps}"
    if not checkpoint.exists(checkpoint_dir):
        return "refuse", (f"holds a finished run of {stored.total_steps} steps but no checkpoint to extend "
                          "it from (checkpoints stay out of git)")
    return "extend", ""


def _stored_commands(evals_file: str) -> list[str]:
    """The commands recorded in an earlier ``evals.json`` of the group (one being extended)."""
    if not os.path.exists(evals_file):
        return []
    with open(evals_file) as f:
        stored = json.load(f)
    return list(stored.get("earlier_commands", [])) + [stored["command"]]


def updates_this_call(result) -> int:
    """Gradient updates per seed run by this ``train`` call (a resumed one ran the run's last
    ``steps_run`` steps; the updates run at the last ``update_steps`` steps of the whole run)."""
    total = result.config.total_steps
    earlier_update_steps = max(0, (total - result.steps_run) - (total - result.update_steps))
    return (result.update_steps - earlier_update_steps) * result.config.updates_per_step


def run_group(run_dir: str, task: str, config, command: str) -> dict:
    """Train one group of seeds (resuming its checkpoint) and write ``evals.json``. Its wall time
    adds up every attempt's (a run stopped and resumed keeps a ledger in its checkpoint directory);
    its updates/s is of the last attempt's updates."""
    from dmlac_jax import train

    os.makedirs(run_dir, exist_ok=True)
    checkpoint_dir = os.path.join(run_dir, "checkpoint")
    stored_commands = _stored_commands(os.path.join(run_dir, "evals.json"))
    attempts = _attempts(checkpoint_dir, time.time(), command)
    result = train(config, checkpoint_dir=checkpoint_dir)
    attempts[-1]["end"] = time.time()
    with open(os.path.join(checkpoint_dir, "attempts.json"), "w") as f:
        json.dump(attempts, f)
    wall = sum(a["end"] - a["start"] for a in attempts)
    own_updates = updates_this_call(result)
    payload = {
        "task": task,
        "algo": config.algo,
        "seeds": list(range(config.seed, config.seed + config.num_seeds)),
        "step": [int(s) for s in result.evaluations["step"]],
        "returns": [[float(x) for x in row] for row in result.evaluations["returns"]],
        "wall_seconds": wall,
        "run_seconds": result.run_seconds,
        "compile_seconds": result.compile_seconds,
        "updates": result.updates,
        "updates_per_second": own_updates / result.run_seconds if result.run_seconds else None,
        "attempts": len(attempts),
        "devices": result.devices,
        "config": config.to_dict(),
        "command": command,
    }
    earlier = [c for c in stored_commands + [a.get("command") for a in attempts[:-1]] if c not in (None, command)]
    if earlier:  # the run was started (and perhaps extended) by other commands
        payload["earlier_commands"] = list(dict.fromkeys(earlier))
    with open(os.path.join(run_dir, "evals.json"), "w") as f:
        json.dump(payload, f, indent=1)
    return payload


def _run_or_skip(run_dir: str, args, config, command: str, started: float) -> dict | None:
    """Train the group claimed in ``run_dir``, or extend it, or (finished) skip it: its payload, or
    ``None`` when skipped. Under ``--force`` a group finished after ``started`` (this process's
    start: by another process of the same command) is skipped, not redone."""
    done = os.path.join(run_dir, "evals.json")
    if args.force and os.path.exists(done) and os.path.getmtime(done) >= started:
        print(f"{run_dir}: finished by another process since this one started, skipped", flush=True)
        return None
    if os.path.exists(done) and not args.force:
        with open(done) as f:
            stored = type(config).from_dict(json.load(f)["config"])  # JSON holds lists for tuples
        status, why = finished_run_status(stored, config, os.path.join(run_dir, "checkpoint"))
        if status == "skip":
            print(f"{run_dir}: finished, skipped", flush=True)
            return None
        if status == "refuse":
            raise SystemExit(f"{run_dir} {why}; use --force or another --out-root")
        print(f"{run_dir}: extending its {stored.total_steps} steps to {config.total_steps}", flush=True)
    if args.force:
        for name in os.listdir(run_dir):
            if name != LOCK_NAME:
                path = os.path.join(run_dir, name)
                shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
    return run_group(run_dir, args.task, config, command)


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("task", choices=TASKS)
    p.add_argument("--algos", default="mbac,sac", help="comma-separated algorithms (mbac, sac, ddpg, dmlac)")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="first training seed")
    p.add_argument("--group", type=int, default=5, help="seeds in one train call")
    p.add_argument("--eval-group", type=int, metavar="N",
                   help="evaluate every seed on the episodes it meets in groups of N seeds (a multiple "
                        "of --group; default --group): seed --seed + j meets set j %% N, so --seed must be "
                        "the first seed of the groups of N matched")
    p.add_argument("--steps", type=int, help="total environment steps (default: the preset's)")
    p.add_argument("--eval-every", type=int)
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="Config override (repeatable)")
    p.add_argument("--out-root", default=DEFAULT_OUT)
    p.add_argument("--force", action="store_true", help="rerun finished groups from scratch")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    if args.group < 1:
        parser.error(f"--group must be a positive integer, got {args.group}")
    if args.eval_group is not None and (args.eval_group < 1 or args.eval_group % args.group):
        parser.error(f"--eval-group must be a positive multiple of --group ({args.group}), got {args.eval_group}")
    from dmlac_jax.devices import configure_cpu_devices

    configure_cpu_devices("auto", args.group)  # seeds sharded over CPU devices as the CLI does
    from _common import command_line

    command = command_line("benchmarks/standard/run.py", argv)
    started = time.time()
    for algo in args.algos.split(","):
        for first in range(args.seed, args.seed + args.seeds, args.group):
            count = min(args.group, args.seed + args.seeds - first)
            run_dir = group_dir(args.out_root, args.task, algo, first, first + count - 1)
            config = build_config(args.task, algo, first, count, args)
            claim, busy = claim_group(run_dir)  # first, so that no other process finishes it meanwhile
            if busy:
                print(f"{run_dir}: {busy}, skipped", flush=True)
                continue
            try:
                payload = _run_or_skip(run_dir, args, config, command, started)
            finally:
                release_group(claim)
            if payload is None:
                continue
            finals = ", ".join(f"{r[-1]:.0f}" for r in payload["returns"])
            print(f"{run_dir}: {payload['wall_seconds']:.0f} s, final returns {finals}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
