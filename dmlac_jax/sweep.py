"""Hyperparameter sweeps in one compiled program.

A sweep is a grid over numeric :class:`~dmlac_jax.config.Config` fields that change neither a
shape nor the program's structure (learning rates, tau, gamma, lambda, exploration scales, PER
alpha/beta, the entropy target, ...). :func:`~dmlac_jax.train` runs the grid's P points x the
config's S seeds as P*S members of one vmapped (and device-sharded) program: member ``p*S + i``
is point ``p`` with seed ``seed + i``, so every point trains as the same config trained alone.

The swept values travel in the learner state (``Learner.hypers``, ``{field: []}`` per member);
inside the traced step :func:`specialise` puts them into a copy of the config, so every agent
reads its point's value exactly where it reads the field in an ordinary run.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import numbers
from typing import Any, Mapping, Sequence

import numpy as np

from dmlac_jax.config import ORIGINAL_REPLAY, Config

ALL_ALGOS = ("dmlac", "ddpg", "sac", "mbac")

# Field -> the algorithms whose update reads it. Any other field changes a shape or the program's
# structure (network sizes, n_step, batch size, U, ensemble size, horizon, ...) or is not numeric.
SWEEPABLE: dict[str, tuple[str, ...]] = {
    "discount": ALL_ALGOS, "tau": ALL_ALGOS, "policy_lr": ALL_ALGOS, "critic_lr": ALL_ALGOS,
    "grad_clip": ALL_ALGOS,
    "lam": ("dmlac", "mbac"), "model_lr": ("dmlac", "mbac"),
    "alpha_lr": ("sac", "mbac"), "init_temperature": ("sac", "mbac"), "target_entropy": ("sac", "mbac"),
    "actor_lambda": ("mbac",),
    "per_alpha": ALL_ALGOS, "per_beta": ALL_ALGOS, "per_eps": ALL_ALGOS,
    "epsilon_degree": ALL_ALGOS, "ou_theta": ALL_ALGOS, "ou_sigma": ALL_ALGOS, "gaussian_sigma": ALL_ALGOS,
}


def _reads(config: Config, field: str) -> bool:
    """Whether a run of ``config`` reads ``field`` at all (else sweeping it changes nothing)."""
    if config.algo not in SWEEPABLE[field]:
        return False
    if field in ("per_alpha", "per_beta", "per_eps"):
        return config.effective_replay == "prioritized"
    if field in ("alpha_lr", "init_temperature", "target_entropy") and config.algo == "mbac":
        return config.policy_kind == "gaussian"
    if field == "lam":  # a lambda-weighting of one n-step return is that return
        return config.n_step > 1
    if field == "actor_lambda":  # ... and of one horizon the H-step objective
        return config.horizon > 1
    exploration = config.effective_exploration
    if field == "epsilon_degree":
        return exploration == "epsilon_greedy"
    if field in ("ou_theta", "ou_sigma"):
        return exploration == "ou" or config.warmup == "ou"
    if field == "gaussian_sigma":
        return exploration == "gaussian"
    return True


def _check_values(config: Config, field: str, values: Any) -> None:
    known = {f.name for f in dataclasses.fields(Config)}
    if field not in known:
        raise ValueError(f"sweep: unknown Config field {field!r}")
    if field not in SWEEPABLE:
        raise ValueError(
            f"sweep: Config.{field} cannot be swept in one compiled program (it changes a shape or "
            f"the program's structure, or is not a number); sweepable fields: {sorted(SWEEPABLE)}. "
            f"Run one train() per value of {field} instead.")
    if config.replay == "original" and field in ORIGINAL_REPLAY:
        raise ValueError(f"sweep: Config.{field} is fixed by replay='original' (the original code's scheme); "
                         "sweep it with replay='prioritized'")
    if not _reads(config, field):
        raise ValueError(f"sweep: Config.{field} has no effect on this run (algo={config.algo!r}, "
                         f"n_step={config.n_step}, horizon={config.horizon}, replay={config.effective_replay!r}, "
                         f"exploration={config.effective_exploration!r})")
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or len(values) == 0:
        raise ValueError(f"sweep: Config.{field} needs a non-empty list of numbers, got {values!r}")
    for v in values:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
            raise ValueError(f"sweep: Config.{field} values must be numbers, got {v!r}")


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A grid: ``fields`` (in the order of the user's dict) and ``points`` (row-major: the last
    field varies fastest), each a tuple of floats, one per field."""

    fields: tuple[str, ...]
    points: tuple[tuple[float, ...], ...]

    @classmethod
    def build(cls, config: Config, sweep: Mapping[str, Sequence[float]] | Sequence[Mapping[str, float]]) -> "Sweep":
        """The sweep over ``config`` of a grid ``{field: [values]}`` (row-major: the last field
        varies fastest) or of a list of points ``[{field: value}, ...]`` (all with the same
        fields; e.g. a random search). ``ValueError`` naming the field for anything that cannot be
        swept in one program, and for any value ``Config`` rejects."""
        if isinstance(sweep, Mapping) and sweep:
            for field, values in sweep.items():
                _check_values(config, field, values)
                if len(set(f"{v:g}" for v in values)) != len(values):
                    raise ValueError(f"sweep: Config.{field} lists a value twice (to 6 significant digits): "
                                     f"{list(values)}")
            fields = tuple(sweep)
            return cls.of_points(config, fields, list(itertools.product(*(sweep[f] for f in fields))))
        if (isinstance(sweep, Sequence) and not isinstance(sweep, (str, bytes)) and sweep
                and all(isinstance(p, Mapping) and p for p in sweep)):
            fields = tuple(sweep[0])
            for p in sweep:
                if set(p) != set(fields):
                    raise ValueError(f"sweep: every point needs the same fields {list(fields)}, got {sorted(p)}")
            for field in fields:
                _check_values(config, field, [p[field] for p in sweep])
            return cls.of_points(config, fields, [tuple(p[f] for f in fields) for p in sweep])
        raise ValueError("sweep= needs a non-empty grid {field: [values]} or a non-empty list of points "
                         f"[{{field: value}}, ...], got {sweep!r}")

    @classmethod
    def of_points(cls, config: Config, fields: tuple[str, ...], points: Sequence[Sequence[float]]) -> "Sweep":
        """A sweep of explicitly listed ``points`` (each a value per field), e.g. a random search;
        every point is validated by ``Config`` (a ``ValueError`` naming the point and the field)."""
        sweep = cls(tuple(fields), tuple(tuple(float(v) for v in p) for p in points))
        if len(set(sweep.label(p) for p in range(sweep.num_points))) != sweep.num_points:
            raise ValueError(f"sweep: two points are the same (to 6 significant digits): {sweep.points}")
        for p in range(sweep.num_points):
            sweep.point_config(config, p)  # Config's own validation names a bad value
        return sweep

    @property
    def num_points(self) -> int:
        return len(self.points)

    def point_values(self, p: int) -> dict[str, float]:
        return dict(zip(self.fields, self.points[p]))

    def point_config(self, config: Config, p: int) -> Config:
        """The config of point ``p``: ``config`` with that point's values."""
        try:
            return config.replace(**self.point_values(p))
        except ValueError as e:
            raise ValueError(f"sweep point {self.label(p)}: {e}") from None

    def label(self, p: int) -> str:
        """``"policy_lr=0.0001,tau=0.005"``: point ``p`` as a name (run directories, TensorBoard runs)."""
        return ",".join(f"{f}={v:g}" for f, v in zip(self.fields, self.points[p]))

    def run_config(self, config: Config) -> Config:
        """The config of the whole program: point 0's values (every point has the same structure)
        and ``num_seeds * num_points`` members."""
        return self.point_config(config, 0).replace(num_seeds=config.num_seeds * self.num_points)

    def seeds_per_point(self, num_members: int) -> int:
        """S of a program of ``num_members`` = P * S members."""
        return num_members // self.num_points

    def member_hypers(self, seeds_per_point: int) -> dict[str, np.ndarray]:
        """``{field: [P*S] float32}``: each member's value (member ``p*S + i`` is point ``p``)."""
        values = np.asarray(self.points, np.float32)  # [P, F]
        return {f: np.repeat(values[:, j], seeds_per_point) for j, f in enumerate(self.fields)}

    def to_dict(self) -> dict[str, Any]:
        return {"fields": list(self.fields), "points": [list(p) for p in self.points]}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


def describe_member(config: Config, member: int, sweep: Sweep | None = None) -> str:
    """``"seed 1 (seed value 8)"``, or in a sweep ``"seed 1 of sweep point policy_lr=0.001 (seed
    value 8)"``: member ``member`` of a run of ``config`` (a sweep's :meth:`Sweep.run_config`)."""
    if sweep is None:
        return f"seed {member} (seed value {config.seed + member})"
    s = sweep.seeds_per_point(config.num_seeds)
    return f"seed {member % s} of sweep point {sweep.label(member // s)} (seed value {config.seed + member % s})"


def specialise(config: Config, hypers: Mapping[str, Any]) -> Config:
    """``config`` with the traced per-member values ``hypers`` (``{field: []}``) in place of its
    own, without validation (the values are tracers; every point was validated by
    :meth:`Sweep.build`). ``config`` itself when ``hypers`` is empty (an ordinary run)."""
    if not hypers:
        return config
    out = copy.copy(config)
    for field, value in hypers.items():
        object.__setattr__(out, field, value)
    return out


def parse_sweep(items: Sequence[str]) -> dict[str, list[float]]:
    """``["policy_lr=1e-4,3e-4", "tau=0.005"]`` (the CLI's ``--sweep``) as ``{field: [values]}``."""
    grid: dict[str, list[float]] = {}
    for item in items:
        field, sep, text = item.partition("=")
        field = field.strip()
        if not sep or not field or not text.strip():
            raise ValueError(f"--sweep expects field=v1,v2,..., got {item!r}")
        if field in grid:
            raise ValueError(f"--sweep names {field!r} twice")
        try:
            grid[field] = [float(v) for v in text.split(",")]
        except ValueError:
            raise ValueError(f"--sweep {field}: values must be numbers separated by commas, got {text!r}") from None
    return grid
