"""Run configuration: one frozen :class:`Config`, the presets, and up-front validation.

Every field is checked when a ``Config`` is built, so a bad value fails with a ``ValueError`` that
names the field before anything is compiled. Environment-dependent checks (action space, shapes)
happen when :func:`dmlac_jax.train` builds the environment, still before compilation.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
from typing import Any

import numpy as np

ALGOS = ("dmlac", "ddpg", "sac", "mbac")
MODEL_KINDS = ("gaussian", "deterministic")
MODEL_MEMBERS = ("random", "mean")
TERMINATIONS = ("learned", "known", "none")
POLICY_KINDS = ("gaussian", "deterministic")
VALUE_KINDS = ("q", "v")
CRITIC_TARGETS = ("min", "mean")
CRITIC_SCALES = ("none", "reward")
LAMBDA_WEIGHTS = ("normalized", "truncated")
MODEL_FITS = ("every_update", "every_step")
MATMUL_PRECISIONS = ("default", "high", "highest")
REPLAYS = ("auto", "prioritized", "uniform", "original")
NEW_PRIORITIES = ("max", "error")
TD_PRIORITIES = ("abs", "clipped", "clipped_at_insertion")
PRIORITY_TDS = ("update", "original")
PER_DRAWS = ("stratified", "iid")
RESCORE_ORDERS = ("window", "oldest")
SEEDINGS = ("independent", "thesis")

# What replay="original" sets: the prioritized replay of the thesis' original code
# (experiencereplay.py, replaybuffer.py; docs/RESULTS.md, "The original code's prioritized replay").
# Its cap of a new priority at 25x the stream's average is not reproduced: the average it divides
# by grows with every re-scored entry (get_average_priority), so the cap is effectively off.
ORIGINAL_REPLAY: dict[str, Any] = dict(
    per_alpha=1.0, per_beta=0.0, per_eps=0.0, new_priority="error", td_priority="clipped_at_insertion",
    priority_td="original", rewrite_sampled=False, rescore_per_step=100, rescore_order="oldest", per_draw="iid")
TIME_LIMITS = ("auto", "none", "standard")


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything that defines a training run. Defaults are the thesis' common settings (chapter 6)."""

    # What to train, where, how long.
    env: str = "pendulum"
    algo: str = "dmlac"
    total_steps: int = 2_500
    num_seeds: int = 1
    seed: int = 0
    # "standard": the env's own episode limit (Gymnasium's, e.g. Pendulum 200, MountainCar 999,
    # Reacher 50); "none": one continuing trajectory (the thesis presets); "auto" = "standard".
    time_limit: str = "auto"

    # Learning (Algorithm 1).
    batch_size: int = 256
    updates_per_step: int = 10  # U
    learning_starts: int = 256  # environment steps of warm-up actions before the first update
    discount: float = 0.9
    n_step: int = 1
    lam: float = 0.5
    tau: float = 0.01
    policy_lr: float = 1e-4
    critic_lr: float = 1e-3  # V (DMLAC, mbac) or Q (DDPG, SAC, mbac)

    # Replay (sections 3.2, 3.3, 4.5).
    # "prioritized", "uniform", "auto" (uniform for mbac, else prioritized), or "original": prioritized
    # as the thesis' original code ran it (sets the fields of ORIGINAL_REPLAY, including those given
    # at their defaults, which it cannot tell from unset ones; any other value of one of them is a
    # ValueError).
    replay: str = "auto"
    replay_capacity: int = 100_000
    per_alpha: float = 0.6
    per_beta: float = 0.4
    per_eps: float = 1e-6
    new_priority: str = "max"  # a new transition's priority: "max" (section 3.3) or "error" (its own)
    # TD-error priorities (DMLAC's value stream, DDPG's critic stream): "abs" |delta| + eps (section
    # 3.3); "clipped" max(delta, 0) + eps everywhere; "clipped_at_insertion" max(delta, 0) + eps for a
    # new transition and |delta| + eps when re-scored or rewritten (the original code).
    td_priority: str = "abs"
    # The TD error priorities are measured by: "update", the agent's own value update (its target
    # networks, n-step lambda-return); "original", as the original code: DMLAC's one-step model TD
    # error r~(s, mu'(s)) + gamma V(M_T(s, mu'(s))) - V(s) with the online V, DDPG's
    # r + gamma Q'(s', mu'(s')) - Q'(s, a) with the target Q in both terms.
    priority_td: str = "update"
    rewrite_sampled: bool = True  # rewrite a sampled minibatch's priorities after its update
    per_draw: str = "stratified"  # "stratified": one draw per mass slice; "iid": independent draws
    rescore_per_step: int = 0  # entries whose priorities are recomputed after each step's updates
    # Which entries are re-scored: "window", a window moving through the buffer by rescore_per_step
    # slots per step; "oldest", each stream's entries scored (inserted or re-scored) longest ago.
    rescore_order: str = "window"
    absorbing_transitions: int = 10  # K absorbing transitions stored per terminal state (DMLAC)

    # Exploration.
    # epsilon_greedy | ou | gaussian | none, or "auto": epsilon_greedy for DMLAC and DDPG, none
    # for SAC (whose policy samples its own actions).
    exploration: str = "auto"
    warmup: str = "uniform"  # actions before learning_starts: uniform | ou
    # The warm-up actions also continue until this many episodes have ended (learning still starts
    # at learning_starts): MountainCar's "OU noise for one episode" (thesis section 6.2.2) is 1.
    warmup_episodes: int = 0
    # ... and until this many episodes have ended in a terminal state (truncations do not count):
    # MountainCar's goal, which an OU warm-up episode reaches within Gymnasium's 999 steps in about
    # one seed of three (docs/STANDARD.md).
    warmup_terminations: int = 0
    epsilon_degree: float = 4.0
    epsilon_horizon: int | None = None  # T of eps_t = ((T - t)/T)^degree; None: total_steps + step_offset
    step_offset: int = 0  # global step of this run's first step (continuing a schedule)
    # "independent": every seed's environment and exploration draw their own random numbers;
    # "thesis": they are the same for every seed (section 6.1: one warm-up trajectory and one
    # exploration sequence), while initialisation, minibatches and the rest still vary per seed.
    seeding: str = "independent"
    ou_theta: float = 0.15
    ou_sigma: float = 0.2
    gaussian_sigma: float = 0.1

    # Networks (sections 5.2, 6.1).
    policy_hidden: tuple[int, ...] = (256, 128)
    value_hidden: tuple[int, ...] = (256, 128)
    embed_dim: int = 128
    sa_hidden: tuple[int, ...] = (128,)
    embedding: bool = True
    activation: str = "elu"
    policy_activation: str | None = None  # None: same as activation
    bounding: str = "invert"  # invert | tanh | none
    predict_delta: bool = False
    bias_init: str = "zeros"  # "zeros", or "normal": N(0, 1) as the original code

    # Environment options.
    obs_scale: tuple[float, ...] | None = None
    reacher_target: tuple[float, float] | None = None
    brax_backend: str | None = None

    # SAC (algo="sac"): twin critics, tanh-Gaussian policy, entropy temperature tuned towards a
    # target entropy (Haarnoja et al. 2018).
    num_critics: int = 2  # Q networks; targets use the minimum over them
    alpha_lr: float = 3e-4  # Adam on log(alpha)
    init_temperature: float = 1.0  # alpha at the start
    target_entropy: float | None = None  # None: -(action dimensions)
    log_std_bounds: tuple[float, float] = (-5.0, 2.0)

    # The model-based agent (algo="mbac", docs/MBAC.md): DMLAC generalised to an ensemble of
    # (Gaussian) models, a stochastic policy trained through the model over `horizon` steps, and an
    # ensemble of V or Q with targets imagined in the model. The critic ensemble has `num_critics`
    # members; `n_step` and `lam` set its imagined lambda-return targets.
    ensemble_size: int = 5  # K model members, each trained on its own minibatch
    model_kind: str = "gaussian"  # "gaussian" (NLL, bounded log-variance) or "deterministic" (MSE)
    model_hidden: tuple[int, ...] = (200, 200, 200)
    model_activation: str = "silu"
    model_lr: float = 1e-3  # transition and reward models (DMLAC), the ensemble (mbac)
    model_member: str = "random"  # per imagined step and sample: a "random" member, or the "mean"
    model_log_var_bounds: tuple[float, float] = (-10.0, 0.5)
    normalize: bool = True  # model inputs and targets (state changes, rewards) by running statistics
    # The policy and critics see the states normalised by the same running state statistics, in the
    # real and the imagined steps alike (mbac; DHMBPO's normalised policy-optimisation inputs). Off:
    # they see the raw states.
    normalize_actor_critic: bool = False
    # Fitting the ensemble (mbac): model_updates gradient steps per update, each on fresh [K, B]
    # draws; model_dropout, the rate of dropout on every member's hidden layers while it is fitted
    # (DHMBPO's regulariser; imagination and planning use the full networks). 1 and 0: off.
    model_updates: int = 1
    # When the ensemble is fitted (mbac): "every_update", its model_updates steps in each of the
    # updates_per_step updates; "every_step", once per environment step, before the updates of the
    # policy, critics and temperature, so the update ratio scales those alone (MBPO and DHMBPO fit
    # their models on their own schedule, apart from their policy updates per step).
    model_fit: str = "every_update"
    model_dropout: float = 0.0
    termination: str = "learned"  # "learned": a continuation model masks imagined steps; "known": the
    # env's own rule (dmlac_jax.envs.termination.KNOWN_TERMINATIONS) does; "none": no masking
    policy_kind: str = "gaussian"  # "gaussian" (tanh-Gaussian, tuned temperature) or "deterministic"
    horizon: int = 5  # H of the pathwise actor objective (eq. 4.8 is H = 1)
    actor_lambda: float | None = None  # None: the H-step objective; a number: lam-weighted over 1..H
    value_kind: str = "q"  # "q" or "v" (the thesis)
    critic_target: str = "min"  # of a random pair of target critics: "min" or "mean"
    # How the critics' targets mix their i-step returns (mbac): "normalized", eq. 4.10's weights
    # lam^(i-1) / sum (lam = 1: the mean of the returns); "truncated", the truncated lambda-return
    # (1 - lam) lam^(i-1), the rest lam^(n-1) on the longest (lam = 1: the n-step return).
    lambda_weights: str = "normalized"
    # Value expansion along the imagined path (mbac, value_kind="q"; MVE's TD-k, Feinberg et al.
    # 2018; DHMBPO's critics): the critics also regress Q at the first k imagined pairs of their
    # targets' rollout from s', each towards its own lambda-return from there within the rollout,
    # weighted by the probability of reaching it; k <= n_step - 1. 0: the real rows alone.
    critic_path_states: int = 0
    # The critics' output scale: "none", or "reward": every critic's value is mu_r / (1 - gamma) +
    # sigma_r / (1 - gamma) * (its network's output), mu_r and sigma_r the running mean and std of
    # the rewards seen, so the networks' outputs stay of order one while the values grow to hundreds
    # (which Adam's bounded steps on the output layer reach only slowly). After DHMBPO's scaled
    # critic, whose center and width come from smoothed 1% and 99% quantiles of the soft rewards.
    critic_scale: str = "none"
    # Optimism: every imagined reward, and every real reward in the Q targets, gains beta times the
    # model members' spread (the mean over state dimensions of the std over members of their
    # normalised predicted changes), so the policy seeks out what the data does not yet pin down
    # (sparse rewards). 0: off.
    disagreement_bonus: float = 0.0
    # Branched imagination (MBPO, Janner et al. 2019; DHMBPO): the actor's start states, and the
    # imagined rows of the critics' minibatch, are drawn from `branch_steps`-step rollouts of the
    # current policy in the model from replay states (0: the replay states themselves).
    # critic_imagined_fraction: the share of the critics' minibatch that is imagined transitions
    # (a policy sample at a branched state; next state, reward, continuation from the model).
    branch_steps: int = 0
    critic_imagined_fraction: float = 0.0
    # Acting by rollouts through the model (mbac; dmlac_jax/planning.py): with plan_horizon H > 0 the
    # deterministic (evaluation) action is the best of plan_candidates first actions (the policy's
    # and uniform draws from the action box), each scored by the return of taking it and then
    # following the policy for H - 1 steps through every model member's mean prediction, plus the
    # critics' value at the end, averaged over the members. 0: the policy acts. plan_hold m: each
    # candidate action is held for the rollout's first m steps before the policy takes over (the
    # policy's own candidate follows the policy throughout). plan_bounds: two of the uniform draws
    # are replaced by the box's corners, action_low and action_high (bang-bang actions).
    plan_horizon: int = 0
    plan_candidates: int = 32
    plan_hold: int = 1
    plan_bounds: bool = False
    # Unroll the imagined rollouts' lax.scan (mbac): the same computation without the scan's
    # stacked activations (faster on CPU at halfcheetah-v5's sizes: docs/PERFORMANCE.md); sums are
    # then taken in another order, so results differ from the rolled scan's in the last bits.
    unroll_imagination: bool = False

    # Stabilisers. layer_norm: LayerNorm before every hidden activation of the critics (SAC, mbac)
    # and models (mbac). grad_clip: clip every gradient to this global norm. reset_every: re-initialise
    # the policy, critics and temperature every this many updates (mbac; Nikishin et al. 2022).
    layer_norm: bool = False
    grad_clip: float | None = None
    reset_every: int | None = None
    # jax_default_matmul_precision of the training programs ("highest": full float32 products on
    # accelerators, where pathwise gradients through the model can otherwise lose precision).
    matmul_precision: str = "default"

    # Periodic evaluation of the greedy policy in a Gymnasium env (beyond the thesis protocol).
    eval_every: int | None = None  # environment steps between evaluations; None: never
    eval_env: str | None = None  # Gymnasium id; None: the counterpart of env (see GYMNASIUM_COUNTERPARTS)
    eval_episodes: int = 10
    # Seed i of the run is evaluated on the episodes of Gymnasium seed EVAL_SEED_BASE + t + i +
    # eval_seed_offset at step t: a group run alone meets the episodes it would meet at its place
    # in a larger group (benchmarks/standard/run.py --eval-group).
    eval_seed_offset: int = 0

    # Host loop and devices.
    # Devices to shard seeds over: the largest count of jax.devices(), at most num_devices (None: all
    # of them), that divides num_seeds (num_devices=4 with 5 seeds runs on 1 device).
    num_devices: int | None = None
    chunk_size: int = 250  # environment steps per jitted chunk (progress, checkpoints, NaN checks)
    progress: bool = True
    log_dir: str | None = None  # TensorBoard logs (tensorboardX), one run per seed: <log_dir>/seed-<seed>
    # XLA:CPU's preferred vector width (bits) for the compiled training loop: 512 lets LLVM use
    # AVX-512 where the CPU has it (exp-heavy ELU kernels run faster; docs/PERFORMANCE.md), and is
    # capped at what the CPU supports; 0 keeps XLA's default (256). Ignored on GPU/TPU.
    cpu_vector_width: int = 512

    def __post_init__(self):
        for f in dataclasses.fields(self):  # numpy scalars (common in sweeps) become Python ones
            value = getattr(self, f.name)
            if isinstance(value, np.generic):
                object.__setattr__(self, f.name, value.item())
        # Tuples survive JSON round trips and CLI parsing as lists; normalise them.
        for name in ("policy_hidden", "value_hidden", "sa_hidden", "obs_scale", "reacher_target", "log_std_bounds",
                     "model_hidden", "model_log_var_bounds"):
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                object.__setattr__(self, name, tuple(x.item() if isinstance(x, np.generic) else x for x in value))
        if self.replay == "original":
            _apply_original_replay(self)
        validate(self)

    # ------------------------------------------------------------------------------ helpers

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "Config":
        """A preset (see :data:`PRESETS`: the thesis experiments and the standard-protocol tasks) with
        ``overrides`` applied; for ``algo="mbac"`` with its :data:`MBAC_PRESET_SETTINGS` on top, for
        another algo without the preset's mbac-only settings (:data:`MBAC_ONLY_REFUSED`)."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
        base = dict(PRESETS[name])
        if overrides.get("algo", base.get("algo", cls.algo)) == "mbac":
            base.update(MBAC_PRESET_SETTINGS.get(name, {}))
        else:  # the preset's mbac-only settings do not apply
            for field in MBAC_ONLY_REFUSED:
                base.pop(field, None)
        fields = {**base, **overrides}
        _check_field_names(fields)
        return cls(**fields)

    def replace(self, **changes: Any) -> "Config":
        _check_field_names(changes)
        return dataclasses.replace(self, **changes)

    @property
    def effective_exploration(self) -> str:
        """What ``exploration`` means. ``"auto"``: ``"none"`` for SAC and mbac's Gaussian policy
        (they explore by sampling), ``"gaussian"`` for mbac's deterministic policy, else ``"epsilon_greedy"``."""
        if self.exploration != "auto":
            return self.exploration
        if self.algo == "mbac":
            return "none" if self.policy_kind == "gaussian" else "gaussian"
        return "none" if self.algo == "sac" else "epsilon_greedy"

    @property
    def effective_replay(self) -> str:
        """``"prioritized"`` or ``"uniform"``: what ``replay`` means (``"auto"``: uniform for mbac)."""
        if self.replay == "original":
            return "prioritized"
        if self.replay != "auto":
            return self.replay
        return "uniform" if self.algo == "mbac" else "prioritized"

    @property
    def effective_time_limit(self) -> str:
        """``"none"`` or ``"standard"``: what ``time_limit`` means (``"auto"`` is ``"standard"``)."""
        return "standard" if self.time_limit == "auto" else self.time_limit

    @property
    def schedule_horizon(self) -> int:
        return self.epsilon_horizon or (self.total_steps + self.step_offset)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Config":
        _check_field_names(d)
        return cls(**d)


# The Gymnasium environments whose dynamics the pure-JAX ports reproduce exactly.
GYMNASIUM_COUNTERPARTS = {"pendulum": "Pendulum-v1", "pendulum-episodic": "Pendulum-v1",
                          "mountaincar": "MountainCarContinuous-v0"}


def eval_env_id(c: Config) -> str | None:
    """The Gymnasium id that periodic evaluation uses (``eval_env`` or ``env``'s counterpart)."""
    if c.eval_env is not None:
        return c.eval_env
    if "-v" in c.env and c.env.rsplit("-v", 1)[1].isdigit():
        return c.env
    return GYMNASIUM_COUNTERPARTS.get(c.env)


def _check_field_names(fields: dict[str, Any]) -> None:
    known = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(f"unknown Config field(s) {unknown}; known fields: {sorted(known)}")


def _apply_original_replay(c: Config) -> None:
    """Set the fields of :data:`ORIGINAL_REPLAY` on ``c`` (``replay="original"``); a field the
    caller set to another value than its default or the original's is a ``ValueError``."""
    defaults = {f.name: f.default for f in dataclasses.fields(Config)}
    for name, value in ORIGINAL_REPLAY.items():
        current = getattr(c, name)
        if current == value:
            continue
        _require(current == defaults[name], name, current,
                 f"replay='original' sets it to {value!r} (the original code's scheme); use "
                 "replay='prioritized' to choose it yourself")
        object.__setattr__(c, name, value)


def _require(ok: bool, field: str, value: Any, why: str) -> None:
    if not ok:
        raise ValueError(f"Config.{field}={value!r}: {why}")


def validate(c: Config) -> None:
    """Raise ``ValueError`` naming the first invalid field of ``c``."""
    from dmlac_jax.exploration import KINDS, WARMUPS
    from dmlac_jax.networks import ACTIVATIONS, BIAS_INITS, BOUNDINGS

    def is_int(x):
        return isinstance(x, numbers.Integral) and not isinstance(x, (bool, np.bool_))

    def is_num(x):
        return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_)) and math.isfinite(x)

    _require(isinstance(c.env, str) and c.env != "", "env", c.env, "must be a non-empty string")
    _require(c.algo in ALGOS, "algo", c.algo, f"must be one of {ALGOS}")
    for name in ("total_steps", "num_seeds", "batch_size", "updates_per_step", "replay_capacity",
                 "n_step", "chunk_size", "embed_dim"):
        v = getattr(c, name)
        _require(is_int(v) and v >= 1, name, v, "must be a positive integer")
    _require(c.eval_every is None or (is_int(c.eval_every) and c.eval_every >= 1), "eval_every",
             c.eval_every, "must be None or a positive integer")
    _require(is_int(c.eval_episodes) and c.eval_episodes >= 1, "eval_episodes", c.eval_episodes,
             "must be a positive integer")
    _require(is_int(c.eval_seed_offset) and c.eval_seed_offset >= 0, "eval_seed_offset", c.eval_seed_offset,
             "must be a non-negative integer")
    _require(c.eval_every is None or eval_env_id(c) is not None, "eval_env", c.eval_env,
             f"is needed with eval_every for env {c.env!r} (no Gymnasium counterpart is known)")
    for name in ("seed", "learning_starts", "absorbing_transitions", "step_offset", "warmup_episodes",
                 "warmup_terminations"):
        v = getattr(c, name)
        _require(is_int(v) and v >= 0, name, v, "must be a non-negative integer")
    _require(c.learning_starts >= 1, "learning_starts", c.learning_starts,
             "must be >= 1 (the first update needs at least one stored transition)")
    _require(c.batch_size <= c.replay_capacity, "batch_size", c.batch_size,
             f"is larger than replay_capacity={c.replay_capacity}")
    _require(c.absorbing_transitions <= c.replay_capacity, "absorbing_transitions",
             c.absorbing_transitions, f"is larger than replay_capacity={c.replay_capacity}")
    _require(c.seed + c.num_seeds - 1 < 2**32, "seed", c.seed,
             f"with num_seeds={c.num_seeds} must keep seed + num_seeds - 1 below 2**32 (a PRNGKey keeps "
             "32 bits of its seed, so larger seeds would repeat smaller ones)")
    _require(c.step_offset + c.total_steps < 2**31, "step_offset", c.step_offset,
             f"plus total_steps={c.total_steps} must stay below 2**31 (steps are counted in int32)")
    from dmlac_jax.envs.termination import NEVER_TERMINATES

    _require(c.warmup_terminations == 0 or c.env not in NEVER_TERMINATES, "warmup_terminations",
             c.warmup_terminations, f"waits for terminal states, and env {c.env!r} never terminates "
             "(its warm-up would last the whole run); use learning_starts, or warmup_episodes with a time limit")
    _require(c.warmup_episodes == 0 or c.env not in NEVER_TERMINATES or c.time_limit != "none",
             "warmup_episodes", c.warmup_episodes, f"waits for episodes to end, and on env {c.env!r} with "
             "time_limit='none' none ever does (its warm-up would last the whole run)")
    for name in ("discount", "lam"):
        v = getattr(c, name)
        _require(is_num(v) and 0.0 <= v <= 1.0, name, v, "must be a number in [0, 1]")
    _require(c.discount < 1 or c.env not in NEVER_TERMINATES, "discount", c.discount,
             f"must be < 1 on env {c.env!r}, which never terminates: at 1 every value target bootstraps on and the "
             "values grow without bound")
    _require(is_num(c.tau) and 0.0 < c.tau <= 1.0, "tau", c.tau,
             "must be a number in (0, 1] (at 0 the target networks never move)")
    for name in ("policy_lr", "critic_lr", "model_lr", "ou_sigma", "gaussian_sigma", "epsilon_degree"):
        v = getattr(c, name)
        _require(is_num(v) and v > 0, name, v, "must be a positive number")
    _require(is_num(c.ou_theta) and c.ou_theta >= 0, "ou_theta", c.ou_theta, "must be >= 0")
    _require(c.replay in REPLAYS, "replay", c.replay, f"must be one of {REPLAYS}")
    _require(c.new_priority in NEW_PRIORITIES, "new_priority", c.new_priority, f"must be one of {NEW_PRIORITIES}")
    _require(c.td_priority in TD_PRIORITIES, "td_priority", c.td_priority, f"must be one of {TD_PRIORITIES}")
    for name, options in (("priority_td", PRIORITY_TDS), ("per_draw", PER_DRAWS),
                          ("rescore_order", RESCORE_ORDERS), ("seeding", SEEDINGS)):
        _require(getattr(c, name) in options, name, getattr(c, name), f"must be one of {options}")
    _require(isinstance(c.rewrite_sampled, bool), "rewrite_sampled", c.rewrite_sampled, "must be a bool")
    _require(c.replay != "original" or c.algo in ("dmlac", "ddpg"), "replay", c.replay,
             f"'original' is the thesis code's replay of DMLAC and DDPG; algo={c.algo!r} has none")
    _require(c.priority_td == "update" or c.algo in ("dmlac", "ddpg"), "priority_td", c.priority_td,
             f"'original' is the thesis code's TD error of DMLAC and DDPG; algo={c.algo!r} has none")
    _require(is_int(c.rescore_per_step) and 0 <= c.rescore_per_step <= c.replay_capacity, "rescore_per_step",
             c.rescore_per_step, f"must be an integer in [0, replay_capacity={c.replay_capacity}]")
    # Without scoring stamps the window tells a stream's members by their mass, so an entry that a
    # clipped TD error put at priority exactly 0 (per_eps=0) would never be re-scored.
    _require(not (c.rescore_per_step and c.rescore_order == "window" and c.per_eps == 0
                  and c.td_priority != "abs"), "rescore_order", c.rescore_order,
             "'window' cannot re-score entries at priority 0 (per_eps=0 with a clipped td_priority); use 'oldest'")
    if c.rescore_per_step and c.rescore_order == "oldest":
        # Upper bound of the scoring stamps a run gives out (int32): per step the stored rows, each
        # stream's re-scored entries and, when rewritten, every update's minibatch in each stream.
        per_step = (1 + c.absorbing_transitions + 3 * c.rescore_per_step
                    + (3 * c.batch_size * c.updates_per_step if c.rewrite_sampled else 0))
        _require(per_step * c.total_steps < 2**31 - 1, "rescore_order", c.rescore_order,
                 f"'oldest' stamps every priority write with an int32, and {c.total_steps} steps of up to "
                 f"{per_step} writes each would overflow it; use rewrite_sampled=False or fewer steps")
    _require(is_num(c.per_alpha) and c.per_alpha >= 0, "per_alpha", c.per_alpha, "must be >= 0")
    _require(is_num(c.per_beta) and 0 <= c.per_beta <= 1, "per_beta", c.per_beta, "must be in [0, 1]")
    _require(is_num(c.per_eps) and c.per_eps >= 0, "per_eps", c.per_eps, "must be >= 0")
    _require(c.exploration in KINDS + ("auto",), "exploration", c.exploration, f"must be 'auto' or one of {KINDS}")
    _require(is_int(c.num_critics) and c.num_critics >= 1, "num_critics", c.num_critics, "must be a positive integer")
    for name in ("alpha_lr", "init_temperature"):
        v = getattr(c, name)
        _require(is_num(v) and v > 0, name, v, "must be a positive number")
    _require(c.target_entropy is None or is_num(c.target_entropy), "target_entropy", c.target_entropy,
             "must be None or a number")
    _require(isinstance(c.log_std_bounds, tuple) and len(c.log_std_bounds) == 2
             and all(is_num(x) for x in c.log_std_bounds) and c.log_std_bounds[0] < c.log_std_bounds[1],
             "log_std_bounds", c.log_std_bounds, "must be a (low, high) pair with low < high")
    _require(c.algo != "sac" or c.bounding == "invert", "bounding", c.bounding,
             "does not apply to SAC (its tanh-Gaussian policy bounds its actions itself); leave the default")
    _validate_mbac(c, is_int, is_num)
    _require(c.log_dir is None or (isinstance(c.log_dir, str) and c.log_dir != ""), "log_dir", c.log_dir,
             "must be None or a directory path")
    _require(c.warmup in WARMUPS, "warmup", c.warmup, f"must be one of {WARMUPS}")
    _require(c.num_devices is None or (is_int(c.num_devices) and c.num_devices >= 1), "num_devices",
             c.num_devices, "must be None or a positive integer")
    _require(is_int(c.cpu_vector_width) and c.cpu_vector_width in (0, 128, 256, 512), "cpu_vector_width",
             c.cpu_vector_width, "must be 0 (XLA's default), 128, 256 or 512")
    _require(c.epsilon_horizon is None or (is_int(c.epsilon_horizon) and c.epsilon_horizon >= 1),
             "epsilon_horizon", c.epsilon_horizon, "must be None or a positive integer")
    _require(c.time_limit in TIME_LIMITS, "time_limit", c.time_limit, f"must be one of {TIME_LIMITS}")
    for name in ("policy_hidden", "value_hidden", "sa_hidden"):
        v = getattr(c, name)
        _require(isinstance(v, tuple) and all(is_int(w) and w >= 1 for w in v), name, v,
                 "must be a tuple of positive layer widths")
    _require(len(c.policy_hidden) >= 1 and len(c.value_hidden) >= 1, "policy_hidden/value_hidden",
             (c.policy_hidden, c.value_hidden), "need at least one hidden layer")
    _require(c.activation in ACTIVATIONS, "activation", c.activation, f"must be one of {sorted(ACTIVATIONS)}")
    _require(c.policy_activation is None or c.policy_activation in ACTIVATIONS, "policy_activation",
             c.policy_activation, f"must be None or one of {sorted(ACTIVATIONS)}")
    _require(c.bounding in BOUNDINGS, "bounding", c.bounding, f"must be one of {BOUNDINGS}")
    _require(c.bias_init in BIAS_INITS, "bias_init", c.bias_init, f"must be one of {sorted(BIAS_INITS)}")
    _require(isinstance(c.embedding, bool), "embedding", c.embedding, "must be a bool")
    _require(isinstance(c.predict_delta, bool), "predict_delta", c.predict_delta, "must be a bool")
    _require(c.obs_scale is None or (isinstance(c.obs_scale, tuple)
                                     and all(is_num(x) and x != 0 for x in c.obs_scale)),
             "obs_scale", c.obs_scale, "must be None or a tuple of finite non-zero numbers")
    _require(c.reacher_target is None or (isinstance(c.reacher_target, tuple) and len(c.reacher_target) == 2
                                          and all(is_num(x) for x in c.reacher_target)),
             "reacher_target", c.reacher_target, "must be None or an (x, y) pair")


def _validate_mbac(c: Config, is_int, is_num) -> None:
    from dmlac_jax.networks import ACTIVATIONS

    _require(is_int(c.ensemble_size) and c.ensemble_size >= 1, "ensemble_size", c.ensemble_size,
             "must be a positive integer")
    _require(is_int(c.horizon) and c.horizon >= 1, "horizon", c.horizon, "must be a positive integer")
    _require(is_int(c.model_updates) and c.model_updates >= 1, "model_updates", c.model_updates,
             "must be a positive integer (the ensemble's gradient steps each time it is fitted)")
    _require(is_num(c.model_dropout) and 0 <= c.model_dropout < 1, "model_dropout", c.model_dropout,
             "must be a number in [0, 1) (the rate of dropout while the model is fitted; 0: none)")
    for name, options in (("model_kind", MODEL_KINDS), ("model_member", MODEL_MEMBERS),
                          ("termination", TERMINATIONS), ("policy_kind", POLICY_KINDS),
                          ("value_kind", VALUE_KINDS), ("critic_target", CRITIC_TARGETS),
                          ("critic_scale", CRITIC_SCALES), ("lambda_weights", LAMBDA_WEIGHTS), ("model_fit", MODEL_FITS),
                          ("matmul_precision", MATMUL_PRECISIONS)):
        _require(getattr(c, name) in options, name, getattr(c, name), f"must be one of {options}")
    _require(isinstance(c.model_hidden, tuple) and len(c.model_hidden) >= 1
             and all(is_int(w) and w >= 1 for w in c.model_hidden), "model_hidden", c.model_hidden,
             "must be a non-empty tuple of positive layer widths")
    _require(c.model_activation in ACTIVATIONS, "model_activation", c.model_activation,
             f"must be one of {sorted(ACTIVATIONS)}")
    b = c.model_log_var_bounds
    _require(isinstance(b, tuple) and len(b) == 2 and all(is_num(x) for x in b) and b[0] < b[1],
             "model_log_var_bounds", b, "must be a (low, high) pair with low < high")
    _require(c.actor_lambda is None or (is_num(c.actor_lambda) and 0 <= c.actor_lambda <= 1), "actor_lambda",
             c.actor_lambda, "must be None or a number in [0, 1]")
    _require(c.grad_clip is None or (is_num(c.grad_clip) and c.grad_clip > 0), "grad_clip", c.grad_clip,
             "must be None or a positive number")
    _require(c.reset_every is None or (is_int(c.reset_every) and c.reset_every >= 1), "reset_every",
             c.reset_every, "must be None or a positive integer (updates between resets)")
    for name in ("normalize", "normalize_actor_critic", "layer_norm"):
        _require(isinstance(getattr(c, name), bool), name, getattr(c, name), "must be a bool")
    if c.termination == "known":
        from dmlac_jax.envs.termination import KNOWN_TERMINATIONS

        _require(c.env in KNOWN_TERMINATIONS, "termination", c.termination,
                 f"needs an env whose termination rule is known ({sorted(KNOWN_TERMINATIONS)}), not {c.env!r}; "
                 "use 'learned', or 'none' for an env that never terminates")
    _require(c.critic_scale == "none" or c.discount < 1, "critic_scale", c.critic_scale,
             f"needs discount < 1 (its scale is 1 / (1 - discount); discount={c.discount})")
    _require(is_num(c.disagreement_bonus) and c.disagreement_bonus >= 0, "disagreement_bonus",
             c.disagreement_bonus, "must be a number >= 0")
    _require(is_int(c.branch_steps) and c.branch_steps >= 0, "branch_steps", c.branch_steps,
             "must be an integer >= 0 (model steps from the replay's states; 0: none)")
    _require(isinstance(c.unroll_imagination, bool), "unroll_imagination", c.unroll_imagination,
             "must be True or False")
    _require(is_int(c.plan_horizon) and c.plan_horizon >= 0, "plan_horizon", c.plan_horizon,
             "must be an integer >= 0 (model steps per rollout; 0: the policy acts)")
    _require(is_int(c.plan_candidates) and c.plan_candidates >= 2, "plan_candidates", c.plan_candidates,
             "must be an integer >= 2 (the policy's action and at least one other)")
    _require(is_int(c.plan_hold) and 1 <= c.plan_hold <= max(c.plan_horizon, 1), "plan_hold", c.plan_hold,
             f"must be an integer in [1, plan_horizon={c.plan_horizon}] (steps a candidate action is held)"
             if c.plan_horizon else "must be 1 without acting by rollouts (plan_horizon=0)")
    _require(isinstance(c.plan_bounds, bool), "plan_bounds", c.plan_bounds, "must be True or False")
    _require(not c.plan_bounds or c.plan_horizon > 0, "plan_bounds", c.plan_bounds,
             "applies to acting by rollouts only (plan_horizon > 0; got 0)")
    _require(not c.plan_bounds or c.plan_candidates >= 3, "plan_bounds", c.plan_bounds,
             f"needs plan_candidates >= 3 (the policy's action, action_low and action_high; got {c.plan_candidates})")
    k = c.critic_path_states
    _require(is_int(k) and k >= 0, "critic_path_states", k,
             "must be an integer >= 0 (imagined pairs of the targets' rollout the critics regress; 0: none)")
    _require(k == 0 or c.value_kind == "q", "critic_path_states", k,
             f"needs value_kind='q' (the pairs are state-action pairs; got {c.value_kind!r})")
    _require(k <= max(c.n_step - 1, 0), "critic_path_states", k,
             f"must be at most n_step - 1 = {c.n_step - 1} (the targets' rollout has that many imagined steps)")
    f = c.critic_imagined_fraction
    _require(is_num(f) and 0 <= f <= 1, "critic_imagined_fraction", f, "must be a number in [0, 1]")
    _require(f == 0 or round(f * c.batch_size) >= 1, "critic_imagined_fraction", f,
             f"gives no imagined row of a minibatch of batch_size={c.batch_size}; use 0 or a larger share")
    if c.algo != "mbac":
        for name in MBAC_ONLY_REFUSED:
            _require(getattr(c, name) == getattr(Config, name), name, getattr(c, name), "applies to algo='mbac' only")
        return
    _require(c.disagreement_bonus == 0 or c.ensemble_size >= 2, "disagreement_bonus", c.disagreement_bonus,
             f"needs an ensemble to disagree (ensemble_size >= 2, got {c.ensemble_size})")
    _require(c.effective_replay == "uniform", "replay", c.replay,
             "algo='mbac' draws uniform minibatches (each model member its own); set replay='uniform' or 'auto'")
    _require(c.bounding == "invert", "bounding", c.bounding,
             "does not apply to mbac (its policies are tanh-bounded); leave the default")
    _require(c.model_kind == "gaussian" or c.model_log_var_bounds == (-10.0, 0.5), "model_log_var_bounds",
             c.model_log_var_bounds, "applies to model_kind='gaussian' only")
    _require(c.policy_kind == "gaussian" or c.target_entropy is None, "target_entropy", c.target_entropy,
             "applies to policy_kind='gaussian' only (a deterministic policy has no entropy)")


# Facts from the thesis and its notebooks (../shared/reference/original-implementation-notes.md).
# Prioritized replay follows the original code: alpha = 1, no importance weights (beta = 0), and a
# new transition enters at its own error (absorbing ones at 1) rather than at the running maximum,
# which with alpha = 1 and squared model errors would crowd every minibatch with the newest sample.
_COMMON = dict(replay="prioritized", per_alpha=1.0, per_beta=0.0, per_eps=1e-6, new_priority="error",
               replay_capacity=100_000,
               learning_starts=256, updates_per_step=10, tau=0.01, time_limit="none")

# mbac-only fields that other algos refuse unless at their default (off); ``Config.preset`` drops
# a preset's own setting of them under another algo.
MBAC_ONLY_REFUSED = ("reset_every", "disagreement_bonus", "branch_steps", "critic_imagined_fraction",
                     "unroll_imagination", "critic_scale", "plan_horizon", "plan_candidates",
                     "plan_hold", "plan_bounds", "model_updates", "model_dropout", "normalize_actor_critic",
                     "lambda_weights", "critic_path_states", "model_fit")

PRESETS: dict[str, dict[str, Any]] = {
    "pendulum": dict(_COMMON, env="pendulum", total_steps=2_500, batch_size=256, discount=0.9, n_step=1,
                     exploration="epsilon_greedy", epsilon_degree=4.0),
    "pendulum-episodic": dict(_COMMON, env="pendulum-episodic", total_steps=4_000, batch_size=256,
                              discount=0.9, n_step=1, exploration="epsilon_greedy", epsilon_degree=4.0,
                              absorbing_transitions=0),
    # OU noise is the action until the first episode ends (thesis 6.2.2: "explore ... with OU noise
    # for one episode. After that, there is no more exploration"); learning starts at step 256.
    "mountaincar": dict(_COMMON, env="mountaincar", total_steps=8_000, batch_size=64, discount=0.99,
                        n_step=1, exploration="none", warmup="ou", warmup_episodes=1, obs_scale=(1.0, 10.0),
                        absorbing_transitions=10),
    # Reacher on Brax's `generalized` pipeline: its arm (MJCF gear 200) tracks MuJoCo's Reacher,
    # which the thesis used; `spring` (the library default, 3x faster) has a gear-25 arm. The env
    # step is well under 1 % of a training step (docs/DESIGN.md), so fidelity costs nothing here.
    "reacher": dict(_COMMON, env="reacher", total_steps=8_000, batch_size=64, discount=0.9, n_step=1,
                    exploration="epsilon_greedy", epsilon_degree=4.0, reacher_target=(-0.159, 0.069),
                    brax_backend="generalized"),
    # Phase 1 of the transfer experiment; phase 2 is the same preset with
    # reacher_target=REACHER_TARGET_UPPER_LEFT, step_offset=5000, learning_starts=100 (see experiments).
    "reacher-transfer": dict(_COMMON, env="reacher", total_steps=5_000, batch_size=64, discount=0.9,
                             n_step=1, exploration="epsilon_greedy", epsilon_degree=4.0,
                             epsilon_horizon=10_000, reacher_target=(0.109, -0.179), brax_backend="generalized"),
}

# The standard Gymnasium protocol (beyond the thesis): Gymnasium's time limits, truncation
# bootstraps and termination does not, the deterministic policy evaluated in the real Gymnasium
# env every 1,000 steps (10 episodes). The default algo is the model-based agent; algo="sac" and
# algo="ddpg" take the same preset as it is (the mbac-only fields are ignored by them).
# Pendulum and MountainCar train on the pure-JAX ports of the Gymnasium envs (the same dynamics,
# vmapped seeds); Reacher and HalfCheetah on Gymnasium's MuJoCo envs through the host loop.
_STANDARD = dict(algo="mbac", time_limit="standard", replay="uniform", replay_capacity=1_000_000,
                 discount=0.99, tau=0.005, batch_size=256, learning_starts=256, updates_per_step=1,
                 policy_lr=3e-4, critic_lr=3e-4, model_lr=1e-3, alpha_lr=3e-4, activation="relu",
                 embedding=False, policy_hidden=(128, 128), embed_dim=128, sa_hidden=(128,),
                 value_hidden=(128, 128), model_hidden=(128, 128, 128), ensemble_size=5, horizon=5,
                 n_step=1, lam=0.95, eval_every=1_000, eval_episodes=10)

PRESETS.update({
    "pendulum-v1": dict(_STANDARD, env="pendulum", total_steps=10_000, replay_capacity=10_000, updates_per_step=5,
                        batch_size=128, model_hidden=(128, 128)),
    # The sparse goal: OU warm-up until an episode has reached it (warmup_terminations=1), and the
    # models' disagreement as an optimism bonus for mbac (dropped under algo="sac"/"ddpg").
    "mountaincar-v0": dict(_STANDARD, env="mountaincar", total_steps=20_000, replay_capacity=20_000,
                           warmup="ou", warmup_episodes=1, warmup_terminations=1, disagreement_bonus=1.0),
    # Adam 1e-3 for the policy and critics: at 3e-4 no algorithm reached IQM -4.5 by 20k steps
    # (docs/STANDARD.md, "Reacher-v5").
    "reacher-v5": dict(_STANDARD, env="Reacher-v5", total_steps=20_000, replay_capacity=20_000,
                       policy_lr=1e-3, critic_lr=1e-3),
    "halfcheetah-v5": dict(_STANDARD, env="HalfCheetah-v5", total_steps=50_000, replay_capacity=50_000,
                           policy_hidden=(256, 256), embed_dim=256, sa_hidden=(256,), value_hidden=(256, 256),
                           model_hidden=(200, 200, 200, 200), layer_norm=True),
})

# What a standard preset sets for algo="mbac" alone, on top of PRESETS: fields sac and ddpg do not
# read (the critics' value expansion), so their configs of the preset stay as they were run.
MBAC_PRESET_SETTINGS: dict[str, dict[str, Any]] = {
    # Value expansion through the model: the critics' targets are the mean (eq. 4.10 at lambda = 1)
    # of the returns of one real step and then 0 to 5 imagined ones; the imagination unrolled
    # (docs/STANDARD.md, "HalfCheetah-v5").
    "halfcheetah-v5": dict(n_step=6, lam=1.0, unroll_imagination=True),
}

REACHER_TARGET_BOTTOM_RIGHT = (0.109, -0.179)
REACHER_TARGET_UPPER_LEFT = (-0.159, 0.069)
