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

# The original code's prioritized replay (replay="original": no rewrite of sampled priorities, the 100
# least recently scored entries of each stream re-scored per step, max(delta, 0) at insertion, no eps,
# the online V in the priority TD error, i.i.d. draws), the thesis' seeding protocol (one
# environment and exploration sequence shared by every seed), both together, and DDPG at the rates the
# original code passed its optimisers (actor 1e-3, critic 1e-4; the thesis text says the opposite).
DMLAC_1_ORIGINAL = Variant("dmlac-1step-original", {"algo": "dmlac", "n_step": 1, "replay": "original"},
                           "DMLAC 1-step, original replay")
DMLAC_1_THESIS_SEEDING = Variant("dmlac-1step-thesis-seeding", {"algo": "dmlac", "n_step": 1, "seeding": "thesis"},
                                 "DMLAC 1-step, thesis seeding")
DMLAC_1_ORIGINAL_THESIS_SEEDING = Variant(
    "dmlac-1step-original-thesis-seeding", {"algo": "dmlac", "n_step": 1, "replay": "original", "seeding": "thesis"},
    "DMLAC 1-step, original replay, thesis seeding")
DDPG_CODE = Variant("ddpg-code", {"algo": "ddpg", "policy_lr": 1e-3, "critic_lr": 1e-4}, "DDPG, original code's rates")
DDPG_CODE_ORIGINAL = Variant("ddpg-code-original",
                             {"algo": "ddpg", "policy_lr": 1e-3, "critic_lr": 1e-4, "replay": "original"},
                             "DDPG, original code's rates, original replay")
FIDELITY = (DMLAC_1_ORIGINAL, DMLAC_1_THESIS_SEEDING, DMLAC_1_ORIGINAL_THESIS_SEEDING, DDPG_CODE, DDPG_CODE_ORIGINAL)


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
    Experiment("pendulum", "Pendulum (continuing, 2,500 steps)", "Pendulum", "pendulum", 2_500,
               (DMLAC_1, DMLAC_1_UNIFORM, DDPG) + FIDELITY, "6.2",
               {"dmlac-1step": -5_800.0, "dmlac-1step-uniform": -5_800.0, "ddpg": -8_000.0,
                **{v.key: -5_800.0 for v in FIDELITY[:3]}, "ddpg-code": -8_000.0, "ddpg-code-original": -8_000.0},
               "thesis: DMLAC best ≈ −5,200, worst ≈ −6,650; DDPG ≈ −6,900 … −9,600"),
    Experiment("pendulum-episodic", "Episodic Pendulum (4,000 steps)", "Episodic Pendulum",
               "pendulum-episodic", 4_000,
               (DMLAC_1, DMLAC_1_UNIFORM, DDPG) + FIDELITY, "6.3, 6.4",
               {"dmlac-1step": -10_150.0, "dmlac-1step-uniform": -10_150.0, "ddpg": -12_800.0,
                **{v.key: -10_150.0 for v in FIDELITY[:3]}, "ddpg-code": -12_800.0,
                "ddpg-code-original": -12_800.0},
               "thesis: DMLAC needed on average about 400 fewer steps than DDPG to finish the first episode"),
    Experiment("mountaincar", "MountainCarContinuous (8,000 steps)", "MountainCarContinuous",
               "mountaincar", 8_000,
               (DMLAC_1, DMLAC_3, DMLAC_1_UNIFORM, DMLAC_3_UNIFORM, DDPG, DDPG_CODE), "6.6",
               {"dmlac-1step": 6_700.0, "dmlac-3step": 6_650.0, "dmlac-1step-uniform": 6_700.0,
                "dmlac-3step-uniform": 6_650.0, "ddpg": 5_500.0, "ddpg-code": 5_500.0}),
    Experiment("reacher", "Reacher (8,000 steps)", "Reacher", "reacher", 8_000,
               (DMLAC_1, DMLAC_5, DMLAC_1_UNIFORM, DMLAC_5_UNIFORM, DDPG, DDPG_CODE), "6.8",
               {"dmlac-1step": -1_700.0, "dmlac-5step": -1_645.0, "dmlac-1step-uniform": -1_700.0,
                "dmlac-5step-uniform": -1_645.0, "ddpg": -2_100.0, "ddpg-code": -2_100.0}),
    Experiment("reacher-transfer", "Reacher transfer (5,000 + 5,000 steps)", "Reacher transfer",
               "reacher-transfer", 5_000,
               (DMLAC_1, DMLAC_5, DDPG, DDPG_CODE), "6.9",
               {"dmlac-1step": -470.0, "dmlac-5step": -455.0, "ddpg": -1_030.0, "ddpg-code": -1_030.0},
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

# The fidelity comparison (the original code's replay, the thesis' seeding, both DDPGs): the
# cumulative reward at these steps, beside the thesis' figure 6.2 curves (5-run means read off the
# original repository's images/pendulum-reward.png; its last reading is at step 2,450), and the
# effect of each setting as the difference of the mean final cumulative reward between two variants.
FIDELITY_CHECKPOINTS: dict[str, tuple[int, ...]] = {"pendulum": (500, 1_000, 1_500, 2_500),
                                                   "pendulum-episodic": (500, 1_000, 2_000, 4_000)}
FIGURE_6_2: dict[str, dict[int, float]] = {
    "DMLAC": {500: -3_637.0, 1_000: -5_504.0, 1_500: -5_770.0, 2_500: -5_794.0},
    "DDPG": {500: -3_806.0, 1_000: -6_544.0, 1_500: -7_875.0, 2_500: -8_028.0},
}
FIDELITY_EFFECTS: tuple[tuple[str, str, str], ...] = (
    ("dmlac-1step-original", "dmlac-1step", "the original code's replay instead of the presets'"),
    ("dmlac-1step-thesis-seeding", "dmlac-1step", "the thesis' seeding (presets' replay)"),
    ("dmlac-1step-original-thesis-seeding", "dmlac-1step-original", "the thesis' seeding (original replay)"),
    ("dmlac-1step-original-thesis-seeding", "dmlac-1step", "both together"),
    ("dmlac-1step-original", "dmlac-1step-uniform", "the original code's replay instead of uniform replay"),
    ("ddpg-code", "ddpg", "DDPG at the original code's rates instead of the thesis text's"),
    ("dmlac-1step", "ddpg", "DMLAC over DDPG, the presets as they are"),
    ("dmlac-1step-uniform", "ddpg", "DMLAC with uniform replay over DDPG with the presets'"),
    ("dmlac-1step-original", "ddpg", "DMLAC with the original code's replay over DDPG as the thesis text describes it"),
    ("dmlac-1step-original", "ddpg-code",
     "DMLAC with the original code's replay over DDPG at the code's rates (the presets' replay)"),
    ("dmlac-1step-original-thesis-seeding", "ddpg-code",
     "DMLAC as the original code ran (original replay, thesis seeding) over DDPG at the code's rates (the presets' "
     "replay, independent seeding)"),
    ("ddpg-code-original", "ddpg-code", "the original code's replay for DDPG (the code's rates)"),
    ("dmlac-1step-original", "ddpg-code-original",
     "DMLAC over DDPG, both with the original code's replay (DDPG at the code's rates)"),
)

# Episodic Pendulum: the thesis' claim is that DMLAC finishes its first episode about 400 steps
# sooner than DDPG. (DDPG variant, DMLAC variant, what the pair compares): DDPG minus DMLAC.
FIRST_EPISODE_PAIRS: tuple[tuple[str, str, str], ...] = (
    ("ddpg", "dmlac-1step", "the presets as they are"),
    ("ddpg", "dmlac-1step-uniform", "DMLAC with uniform replay, DDPG with the presets'"),
    ("ddpg-code", "dmlac-1step-original",
     "as the thesis compared them: DMLAC with the original code's replay, DDPG at the code's rates"),
    ("ddpg-code-original", "dmlac-1step-original", "both with the original code's replay (DDPG at the code's rates)"),
)
