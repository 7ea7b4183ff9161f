"""The ``dmlac-jax`` command line.

Examples::

    dmlac-jax presets
    dmlac-jax train --preset pendulum --algo dmlac --seeds 5 --out runs/pendulum-dmlac
    dmlac-jax train --preset pendulum --set n_step=3 --set lam=0.5 --out runs/pendulum-dmlac-n3
    dmlac-jax train --preset pendulum --algo ddpg --set policy_hidden=400,300 --out runs/pendulum-ddpg
    dmlac-jax plot runs/pendulum-dmlac runs/pendulum-dmlac-n3 runs/pendulum-ddpg --out pendulum.png
    dmlac-jax evaluate runs/pendulum-dmlac --env-id Pendulum-v1 --episodes 10

``--set field=value`` overrides any :class:`~dmlac_jax.config.Config` field; the value is parsed by
the field's type: ints, floats, bools (true/false/yes/no/on/off/1/0), strings, tuples written
``256,128``, ``(256,128)`` or ``[256, 128]`` (``()`` for an empty tuple), and ``none`` for the
fields that may be None. Training writes a run directory (see :mod:`dmlac_jax.results_io`) and
checkpoints to ``OUT/checkpoint``; rerunning the same command resumes from there.

Exit codes: 0 success, 1 training diverged, 2 bad arguments or config (a one-line ``error: ...``;
set ``DMLAC_JAX_DEBUG=1`` for the traceback), 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import types
import typing
from collections.abc import Sequence
from typing import Any

from dmlac_jax.config import MBAC_PRESET_SETTINGS, PRESETS, Config


class OverrideError(ValueError):
    """A ``--set`` pair that names no Config field or whose value does not parse."""


# ------------------------------------------------------------------------------ --set parsing

_TRUE = {"true", "yes", "on", "1", "t", "y"}
_FALSE = {"false", "no", "off", "0", "f", "n"}
_NONE = {"none", "null"}


def _field_types() -> dict[str, Any]:
    return typing.get_type_hints(Config)


def _parse_int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        x = float(text)  # "1e5", "2500.0"
    except ValueError:
        x = None
    if x is None or not x.is_integer():
        raise ValueError(f"{text!r} is not an integer")
    return int(x)


def _parse_bool(text: str) -> bool:
    t = text.lower()
    if t in _TRUE:
        return True
    if t in _FALSE:
        return False
    raise ValueError(f"{text!r} is not a bool (use true/false)")


def _parse_typed(tp: Any, text: str) -> Any:
    text = text.strip()
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and text.lower() in _NONE:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for a in options:
            try:
                return _parse_typed(a, text)
            except ValueError as e:
                errors.append(str(e))
        raise ValueError("; ".join(errors))
    if origin is tuple:
        inner = text
        if inner[:1] in "([" and inner[-1:] in ")]":
            inner = inner[1:-1]
        items = [s.strip() for s in inner.split(",")]
        if items and items[-1] == "":  # "(256,)"
            items = items[:-1]
        if any(s == "" for s in items):
            raise ValueError(f"{text!r} has an empty element")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_parse_typed(args[0], s) for s in items)
        if len(items) != len(args):
            raise ValueError(f"{text!r} needs exactly {len(args)} comma-separated values")
        return tuple(_parse_typed(a, s) for a, s in zip(args, items))
    if tp is bool:
        return _parse_bool(text)
    if tp is int:
        return _parse_int(text)
    if tp is float:
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"{text!r} is not a number") from None
    if tp is str:
        return text
    raise ValueError(f"cannot parse values of type {tp}")


def _type_name(tp: Any) -> str:
    return str(tp).replace("typing.", "") if not isinstance(tp, type) else tp.__name__


def parse_value(field: str, text: str) -> Any:
    """Parse ``text`` as a value of Config field ``field``; :class:`OverrideError` if it cannot."""
    types_ = _field_types()
    if field not in types_:
        raise OverrideError(f"unknown Config field {field!r}; run `dmlac-jax presets --fields` for the list")
    try:
        return _parse_typed(types_[field], text)
    except ValueError as e:
        raise OverrideError(f"--set {field}={text}: expected {_type_name(types_[field])}: {e}") from None


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["batch_size=64", "policy_hidden=256,128"]`` -> ``{"batch_size": 64, "policy_hidden": (256, 128)}``.
    A later pair for the same field wins."""
    out: dict[str, Any] = {}
    for pair in pairs:
        field, sep, text = pair.partition("=")
        field = field.strip()
        if not sep or not field:
            raise OverrideError(f"--set expects field=value, got {pair!r}")
        out[field] = parse_value(field, text)
    return out


def build_config(preset: str | None, overrides: dict[str, Any]) -> Config:
    """``Config.preset(preset, **overrides)``, or ``Config(**overrides)`` without a preset.
    Raises ``ValueError`` (from Config's validation) naming a bad field."""
    if preset is None:
        return Config().replace(**overrides)
    return Config.preset(preset, **overrides)


# ------------------------------------------------------------------------------- subcommands


def _config_from_args(args) -> Config:
    overrides: dict[str, Any] = {}
    for flag, field in (("algo", "algo"), ("env", "env"), ("seeds", "num_seeds"),
                        ("steps", "total_steps"), ("seed", "seed")):
        value = getattr(args, flag)
        if value is not None:
            overrides[field] = value
    if args.no_progress:
        overrides["progress"] = False
    if args.tensorboard:
        overrides["log_dir"] = args.tensorboard
    overrides.update(parse_overrides(args.set or []))  # --set wins over the convenience flags
    return build_config(args.preset, overrides)


def _resume_step(checkpoint_dir: str, config: Config) -> int:
    """Steps already done in ``checkpoint_dir``; a ``ValueError`` right away (before train() builds
    and compiles anything) if the checkpoint was written by a different config."""
    from dmlac_jax import checkpoint as ckpt

    if not ckpt.exists(checkpoint_dir):
        return 0
    saved, step = ckpt.read_header(checkpoint_dir)
    diff = ckpt.config_differences(saved, config)
    if diff:
        raise ValueError(f"checkpoint in {checkpoint_dir!r} was written by a different config; differing "
                         f"fields: {diff}{ckpt.explain_differences(diff)}. Pass --no-resume to start afresh "
                         "(overwriting it), or another --out.")
    ckpt.check_steps(checkpoint_dir, step, config)
    return step


def _fmt_num(x: float) -> str:
    return f"{x:.6g}"


def cmd_train(args) -> int:
    config = _config_from_args(args)
    from dmlac_jax.devices import configure_cpu_devices, parse_cpu_devices
    from dmlac_jax.sweep import Sweep, parse_sweep

    values = parse_sweep(args.sweep) if args.sweep else None
    grid = Sweep.build(config, values) if values else None
    members = config.num_seeds * (grid.num_points if grid else 1)
    try:  # before JAX's first computation
        devices = parse_cpu_devices(args.cpu_devices)
        configure_cpu_devices(devices, members)
    except (ValueError, RuntimeError) as e:
        raise ValueError(f"--cpu-devices {args.cpu_devices}: {e}") from None
    if grid is not None:
        return _train_sweep(args, config, grid, values)
    from dmlac_jax.results_io import CHECKPOINT_DIR, save_run
    from dmlac_jax.training import train

    out = args.out
    checkpoint_dir = os.path.join(out, CHECKPOINT_DIR)
    resume = not args.no_resume
    start = _resume_step(checkpoint_dir, config) if resume else 0
    if start:
        print(f"resuming from {checkpoint_dir} at step {start}/{config.total_steps}", file=sys.stderr)
    result, code = _training(lambda: train(config, checkpoint_dir=checkpoint_dir, resume=resume), checkpoint_dir)
    if code is not None:
        return code
    paths = save_run(result, out, steps_run=config.total_steps - min(start, config.total_steps))
    with open(paths["summary"]) as f:
        s = json.load(f)
    sps = s["steps_per_second"]
    print(f"{s['label']} on {config.env}: {s['num_seeds']} seed(s) x {s['total_steps']} steps")
    final = result.cumulative_rewards[:, -1]
    print("final cumulative reward per seed: " + "  ".join(_fmt_num(x) for x in final)
          + (f"  (mean {_fmt_num(final.mean())})" if len(final) > 1 else ""))
    if result.config.eval_every and len(result.evaluations.get("step", ())):
        last = result.evaluations["returns"][:, -1]
        print(f"last evaluation (step {int(result.evaluations['step'][-1])}) per seed: "
              + "  ".join(_fmt_num(x) for x in last))
    print(f"updates: {result.updates} per seed (U={config.updates_per_step} at each of "
          f"{result.update_steps} steps from learning_starts={config.learning_starts})"
          + ("  -- no update ran: total_steps <= learning_starts" if result.updates == 0 else ""))
    print(f"compile {s['compile_seconds']:.1f} s, run {s['run_seconds']:.1f} s"
          + (f", {sps:.0f} steps/s ({s['seed_steps_per_second']:.0f} seed-steps/s)" if sps else "")
          + f", seeds on {s['devices']} device(s)")
    print(f"run directory: {out}")
    print(f"figure: {paths['figure']}")
    if config.log_dir:
        print(f"TensorBoard logs: {config.log_dir} (tensorboard --logdir {config.log_dir})")
    return 0


def _training(call, checkpoint_dir: str):
    """``(call(), None)``, or ``(None, exit code)`` for a run that stopped: 1 (diverged or the
    environment failed, with the error on stderr), 130 (interrupted; rerunning resumes)."""
    from dmlac_jax.training import EnvironmentFailed, TrainingDiverged

    try:
        return call(), None
    except (TrainingDiverged, EnvironmentFailed) as e:
        print(f"error: {e}", file=sys.stderr)
        return None, 1
    except KeyboardInterrupt:
        print(f"\ninterrupted; rerun the same command to resume from {checkpoint_dir}", file=sys.stderr)
        return None, 130


def _train_sweep(args, config: Config, grid, values: dict[str, list[float]]) -> int:
    """``train --sweep``: the grid's points x seeds as one program; one run directory per point
    (``OUT/<field=value,...>``, each with its own finished checkpoint), ``OUT/sweep.csv`` and
    ``OUT/sweep.png``; the sweep's own resumable checkpoint is ``OUT/checkpoint``."""
    from dmlac_jax import checkpoint as ckpt
    from dmlac_jax.results_io import CHECKPOINT_DIR, save_run, save_sweep_summary
    from dmlac_jax.training import train

    out = args.out
    checkpoint_dir = os.path.join(out, CHECKPOINT_DIR)
    resume = not args.no_resume
    start = _resume_step(checkpoint_dir, grid.run_config(config)) if resume else 0  # train() checks the grid
    if start:
        print(f"resuming the sweep from {checkpoint_dir} at step {start}/{config.total_steps}", file=sys.stderr)
    results, code = _training(lambda: train(config, checkpoint_dir=checkpoint_dir, resume=resume, sweep=values),
                              checkpoint_dir)
    if code is not None:
        return code
    point_dirs = [os.path.join(out, grid.label(p)) for p in range(grid.num_points)]
    steps_run = config.total_steps - min(start, config.total_steps)
    for result, d in zip(results, point_dirs):
        save_run(result, d, steps_run=steps_run)
    ckpt.split_sweep(checkpoint_dir, [os.path.join(d, CHECKPOINT_DIR) for d in point_dirs],
                     [r.config for r in results])
    paths = save_sweep_summary(results, [grid.label(p) for p in range(grid.num_points)], list(grid.fields), out)
    r0 = results[0]
    print(f"sweep of {grid.num_points} point(s) x {config.num_seeds} seed(s) x {config.total_steps} steps "
          f"as one program of {config.num_seeds * grid.num_points} members on {r0.devices} device(s): "
          f"compile {r0.compile_seconds:.1f} s, run {r0.run_seconds:.1f} s")
    with open(paths["table"]) as f:
        print(f.read().rstrip())
    print(f"run directories: {', '.join(point_dirs)}")
    print(f"table: {paths['table']}")
    print(f"figure: {paths['figure']}")
    if config.log_dir:
        print(f"TensorBoard logs: {config.log_dir} (tensorboard --logdir {config.log_dir})")
    return 0


def _unique_labels(labels: list[str], dirs: list[str]) -> list[str]:
    """Append the directory name to labels that occur more than once."""
    out = []
    for label, d in zip(labels, dirs):
        if labels.count(label) > 1:
            label = f"{label} ({os.path.basename(os.path.normpath(d))})"
        out.append(label)
    return out


def cmd_plot(args) -> int:
    from dmlac_jax.plotting import plot_episode_returns
    from dmlac_jax.results_io import load_run, plot_cumulative_curves

    runs = [load_run(d) for d in args.run_dirs]
    if args.labels is not None:
        if len(args.labels) != len(runs):
            raise ValueError(f"--labels got {len(args.labels)} label(s) for {len(runs)} run directories")
        labels = list(args.labels)
    else:
        labels = _unique_labels([r.label for r in runs], list(args.run_dirs))
    if args.what == "episodes":
        plot_episode_returns([(lab, r.episode_returns) for lab, r in zip(labels, runs)], args.out, title=args.title)
    else:
        plot_cumulative_curves([(lab, r.curve_steps, r.curve) for lab, r in zip(labels, runs)], args.out,
                               title=args.title)
    for lab, r in zip(labels, runs):
        final = r.final_cumulative_reward
        if len(final):
            print(f"{lab}: {r.num_seeds} seed(s), final cumulative reward mean {_fmt_num(final.mean())} "
                  f"[{_fmt_num(final.min())}, {_fmt_num(final.max())}]")
    print(f"figure: {args.out}")
    return 0


def cmd_evaluate(args) -> int:
    """Restore the final agent from the finished checkpoint (nothing is compiled for training),
    then run :func:`dmlac_jax.evaluate`."""
    import numpy as np

    from dmlac_jax.results_io import CHECKPOINT_DIR, CONFIG_FILE
    from dmlac_jax.evaluation import evaluate
    from dmlac_jax.training import load_result

    config_path = os.path.join(args.run_dir, CONFIG_FILE)
    checkpoint_dir = os.path.join(args.run_dir, CHECKPOINT_DIR)
    if not os.path.isfile(config_path):
        raise ValueError(f"{args.run_dir!r} is not a run directory (no {CONFIG_FILE})")
    with open(config_path) as f:
        config = Config.from_dict(json.load(f)).replace(progress=False)
    step = _resume_step(checkpoint_dir, config)
    if step < config.total_steps:
        raise ValueError(f"{checkpoint_dir!r} holds {step} of {config.total_steps} steps; "
                         "finish training first (rerun the train command)")
    result = load_result(checkpoint_dir)
    if args.video is None:
        means = evaluate(result, args.env_id, args.episodes, seed=args.eval_seed)
        videos = []
    else:
        means, videos = _evaluate_with_video(result, args)
    for i, m in enumerate(means):
        print(f"seed {i}: mean return {_fmt_num(m)} over {args.episodes} episode(s)")
    for path in videos:
        print(f"video: {path}")
    print(f"{args.env_id}: mean {_fmt_num(float(np.mean(means)))}  min {_fmt_num(float(np.min(means)))}  "
          f"max {_fmt_num(float(np.max(means)))}")
    return 0


def _evaluate_with_video(result, args):
    """:func:`evaluate` with videos: ``--video OUT.mp4`` for one seed, ``OUT-seed<i>.mp4`` for several."""
    import shutil
    import tempfile

    from dmlac_jax.evaluation import evaluate, video_path

    out = args.video
    root, ext = os.path.splitext(out)
    targets = [out] if result.config.num_seeds == 1 else [f"{root}-seed{i}{ext or '.mp4'}"
                                                          for i in range(result.config.num_seeds)]
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with tempfile.TemporaryDirectory(dir=os.path.dirname(os.path.abspath(out))) as tmp:
        means = evaluate(result, args.env_id, args.episodes, seed=args.eval_seed, video_dir=tmp)
        for i, target in enumerate(targets):
            shutil.move(video_path(tmp, i), target)
    return means, targets


_PRESET_KEYS = ("env", "total_steps", "batch_size", "discount", "n_step", "exploration", "warmup")


def cmd_presets(args) -> int:
    if args.fields:
        hints = _field_types()
        defaults = Config()
        for f in dataclasses.fields(Config):
            print(f"{f.name:24s} {_type_name(hints[f.name]):28s} default {getattr(defaults, f.name)!r}")
        return 0
    if args.name:
        print(Config.preset(args.name).to_json())
        return 0
    defaults = Config().to_dict()
    for name in PRESETS:
        fields = dict(PRESETS[name])
        if fields.get("algo", Config.algo) == "mbac":  # the preset's own algo takes its mbac settings
            fields.update(MBAC_PRESET_SETTINGS.get(name, {}))
        key = " ".join(f"{k}={fields[k]}" for k in _PRESET_KEYS if k in fields)
        extra = " ".join(f"{k}={v}" for k, v in fields.items()
                         if k not in _PRESET_KEYS and v != defaults.get(k))
        print(f"{name:18s} {key}" + (f"  [{extra}]" if extra else ""))
    print("\n`dmlac-jax presets NAME` prints a preset's full config; `--fields` lists every field.")
    return 0


# ------------------------------------------------------------------------------------ parser


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dmlac-jax", description="DMLAC (Kuna, 2017), its model-based generalisation, DDPG and SAC in JAX.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    t = sub.add_parser("train", help="train and write a run directory",
                       description="Train num_seeds seeds of one config and write a run directory.")
    t.add_argument("--preset", choices=sorted(PRESETS), help="start from a preset: a thesis experiment or a standard-protocol task (default: Config())")
    t.add_argument("--algo", help="dmlac, ddpg, sac or mbac (the model-based agent)")
    t.add_argument("--env", help="pendulum, pendulum-episodic, mountaincar, reacher, brax:<name> or a Gymnasium id")
    t.add_argument("--seeds", type=int, help="number of seeds (num_seeds)")
    t.add_argument("--steps", type=int, help="environment steps (total_steps)")
    t.add_argument("--seed", type=int, help="first seed")
    t.add_argument("--set", action="append", metavar="FIELD=VALUE", default=[],
                   help="override any Config field (repeatable); applied after the flags above")
    t.add_argument("--out", required=True, help="run directory to write")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--tensorboard", metavar="DIR", help="write TensorBoard logs, one run per seed, under DIR (log_dir)")
    t.add_argument("--sweep", action="append", metavar="FIELD=V1,V2,...", default=[],
                   help="sweep a numeric field over these values (repeatable: the grid of all of them); the "
                        "points x seeds train as one program; OUT gets one run directory per point, "
                        "sweep.csv and sweep.png")
    t.add_argument("--no-resume", action="store_true", help="ignore a checkpoint in OUT/checkpoint")
    t.add_argument("--cpu-devices", default="auto", metavar="auto|N",
                   help="split a CPU backend into N XLA devices and shard the seeds over them "
                        "(default auto: dmlac_jax.cpu_devices_for(seeds); no effect on a GPU)")
    t.set_defaults(func=cmd_train)

    pl = sub.add_parser("plot", help="overlay the cumulative reward of run directories")
    pl.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    pl.add_argument("--out", required=True, help="PNG to write")
    pl.add_argument("--title")
    pl.add_argument("--labels", nargs="+", help="one legend label per run (default: from each config)")
    pl.add_argument("--what", choices=("cumulative", "episodes"), default="cumulative",
                    help="cumulative reward per step (default) or return per episode")
    pl.set_defaults(func=cmd_plot)

    e = sub.add_parser("evaluate", help="greedy-policy returns of a finished run on a Gymnasium env")
    e.add_argument("run_dir", metavar="RUN_DIR")
    e.add_argument("--env-id", required=True, help="Gymnasium id, e.g. Pendulum-v1")
    e.add_argument("--episodes", type=int, default=10)
    e.add_argument("--eval-seed", type=int, default=10_000)
    e.add_argument("--video", metavar="OUT.mp4", help="also render the episodes into OUT.mp4 (OUT-seed<i>.mp4 for several seeds)")
    e.set_defaults(func=cmd_evaluate)

    pr = sub.add_parser("presets", help="list the presets (thesis experiments, standard-protocol tasks)")
    pr.add_argument("name", nargs="?", choices=sorted(PRESETS), help="print this preset's full config")
    pr.add_argument("--fields", action="store_true", help="list every Config field with type and default")
    pr.set_defaults(func=cmd_presets)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (argparse's usage errors also return 2)."""
    parser = make_parser()
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except ValueError as e:  # OverrideError, Config validation, bad run directories, ...
        if os.environ.get("DMLAC_JAX_DEBUG"):
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
