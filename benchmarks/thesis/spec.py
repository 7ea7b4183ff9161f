"""What the thesis experiments are: their order, length, variants, figures and the thesis' reference
numbers. Shared by ``run.py`` (which trains them) and ``report.py`` (which tabulates them).

Reference numbers are the 5-run means of the cumulative reward at the horizon read off the thesis'
figures 6.2-6.9 (see ``shared/reference/original-implementation-notes.md``); they are approximate.
"""

from __future__ import annotations

import dataclasses
from typing import Any


@dataclasses.dataclass(frozen=True)
class Variant:
    key: str  # run directory name
    overrides: dict[str, Any]  # Config fields on top of the preset
    label: str  # as dmlac_jax.results_io.run_label writes it


DMLAC_1 = Variant("dmlac-1step", {"algo": "dmlac", "n_step": 1}, "DMLAC 1-step")
DMLAC_3 = Variant("dmlac-3step", {"algo": "dmlac", "n_step": 3, "lam": 0.5}, "DMLAC 3-step λ=0.5")
DMLAC_5 = Variant("dmlac-5step", {"algo": "dmlac", "n_step": 5, "lam": 0.5}, "DMLAC 5-step λ=0.5")
DDPG = Variant("ddpg", {"algo": "ddpg"}, "DDPG")
# DMLAC with uniform replay (one minibatch for all four updates, Algorithm 1) in place of the presets'
# prioritized replay (the thesis' setting). The presets' PER (alpha = 1, no importance weights) is
# what kept our DMLAC below the thesis on Pendulum, MountainCar and Reacher (docs/results/NOTES.md).
DMLAC_1_UNIFORM = Variant("dmlac-1step-uniform", {"algo": "dmlac", "n_step": 1, "replay": "uniform"},
                          "DMLAC 1-step, uniform")
DMLAC_3_UNIFORM = Variant("dmlac-3step-uniform", {"algo": "dmlac", "n_step": 3, "lam": 0.5, "replay": "uniform"},
                          "DMLAC 3-step λ=0.5, uniform")
DMLAC_5_UNIFORM = Variant("dmlac-5step-uniform", {"algo": "dmlac", "n_step": 5, "lam": 0.5, "replay": "uniform"},
                          "DMLAC 5-step λ=0.5, uniform")


@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    short: str  # for figure titles
    preset: str
    steps: int  # the length --steps replaces (per phase for reacher-transfer)
    variants: tuple[Variant, ...]
    thesis_figure: str | None
    # variant key -> the thesis' 5-run mean of the headline metric (None: no reference)
    reference: dict[str, float] | None
    reference_note: str = ""
    headline: str = "final cumulative reward"


EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (
    Experiment("pendulum", "Pendulum (continuing, 2,500 steps)", "Pendulum", "pendulum", 2_500, (DMLAC_1, DMLAC_1_UNIFORM, DDPG),
               "6.2", {"dmlac-1step": -5_800.0, "dmlac-1step-uniform": -5_800.0, "ddpg": -8_000.0},
               "thesis: DMLAC best ≈ −5,200, worst ≈ −6,650; DDPG ≈ −6,900 … −9,600"),
    Experiment("pendulum-episodic", "Episodic Pendulum (4,000 steps)", "Episodic Pendulum",
               "pendulum-episodic", 4_000,
               (DMLAC_1, DMLAC_1_UNIFORM, DDPG), "6.3, 6.4",
               {"dmlac-1step": -10_150.0, "dmlac-1step-uniform": -10_150.0, "ddpg": -12_800.0},
               "thesis: DMLAC needed on average about 400 fewer steps than DDPG to finish the first episode"),
    Experiment("mountaincar", "MountainCarContinuous (8,000 steps)", "MountainCarContinuous",
               "mountaincar", 8_000,
               (DMLAC_1, DMLAC_3, DMLAC_1_UNIFORM, DMLAC_3_UNIFORM, DDPG), "6.6",
               {"dmlac-1step": 6_700.0, "dmlac-3step": 6_650.0, "dmlac-1step-uniform": 6_700.0,
                "dmlac-3step-uniform": 6_650.0, "ddpg": 5_500.0}),
    Experiment("reacher", "Reacher (8,000 steps)", "Reacher", "reacher", 8_000,
               (DMLAC_1, DMLAC_5, DMLAC_1_UNIFORM, DMLAC_5_UNIFORM, DDPG), "6.8",
               {"dmlac-1step": -1_700.0, "dmlac-5step": -1_645.0, "dmlac-1step-uniform": -1_700.0,
                "dmlac-5step-uniform": -1_645.0, "ddpg": -2_100.0}),
    Experiment("reacher-transfer", "Reacher transfer (5,000 + 5,000 steps)", "Reacher transfer",
               "reacher-transfer", 5_000,
               (DMLAC_1, DMLAC_5, DDPG), "6.9",
               {"dmlac-1step": -470.0, "dmlac-5step": -455.0, "ddpg": -1_030.0},
               "thesis: cumulative reward over the second phase (t = 5,000 … 10,000)",
               headline="cumulative reward over the second phase"),
    Experiment("gym-protocol", "Pendulum-v1, Gymnasium protocol (200-step episodes, 10,000 steps)",
               "Gymnasium protocol",
               "pendulum", 10_000, (DMLAC_1_UNIFORM, DDPG), None, None,
               "beyond the thesis: no reference numbers",
               headline="the last deterministic evaluation return in Pendulum-v1 (mean over the evaluation episodes)"),
)}

ORDER: tuple[str, ...] = tuple(EXPERIMENTS)

# reacher-transfer, phase 2 (the original notebooks): the target moves to the upper left, the
# epsilon schedule continues over the whole 10,000 steps, and 100 warm-up steps (epsilon = 1 for
# t = 5001 ... 5099) precede learning in the second phase.
TRANSFER_PHASE2_LEARNING_STARTS = 100

# gym-protocol: train() evaluates (Config.eval_every) every GYM_EVAL_EVERY environment steps (scaled
# with --steps) for GYM_EVAL_EPISODES episodes of GYM_EVAL_ENV.
GYM_EVAL_ENV = "Pendulum-v1"
GYM_EVAL_EVERY = 1_000
GYM_EVAL_EPISODES = 10
