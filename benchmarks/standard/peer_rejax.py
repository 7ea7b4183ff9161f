#!/usr/bin/env python
"""A peer beside the standard-protocol benchmark: rejax's SAC, trained on gymnax's ``Pendulum-v1``
(pure JAX, the seeds vmapped in one jitted program) at the preset's SAC settings, its policy
evaluated in the real Gymnasium env as ``run.py`` evaluates; ``report.py`` reads it as the
algorithm ``rejax-sac``.

Usage (rejax needs gymnax, which lives in its own venv, ``.venv-peer``: benchmarks/README.md)::

    .venv-peer/bin/python benchmarks/standard/peer_rejax.py pendulum-v1 --seeds 10 --seed 100 --group 10

Settings: ``_peer.SAC_SETTINGS`` (the preset's ``algo="sac"``) in rejax's terms: one env,
``num_epochs`` = 5 updates per environment step, B = 128, replay 10,000, no updates for the first
256 steps (``fill_buffer``), policy and critics 128-128 ReLU, Adam 3e-4, gamma = 0.99, two
critics, temperature from 1 towards -dim A. rejax moves its target critics once per environment
step, so ``polyak = (1 - tau) ** 5`` tracks as fast as the preset's five soft updates of tau.
What stays rejax's own: its warm-up acts with the (untrained) policy, not uniform actions; each
update steps the actor (against the critics before their step), then the critics, then the
temperature, whose loss is ``-alpha (log pi + H)`` (this library's and sbx's: ``-log alpha (...)``);
minibatches are drawn without replacement; it clips the log-std to (-10, 2) where this library
squashes it into (-5, 2); flax's default kernel initialisation; and gymnax's Pendulum ends every
episode after 200 steps with ``done``, so rejax does not bootstrap at the time limit (the preset
does). ``--tuned`` runs rejax's own tuned Pendulum settings instead (``TUNED``: Adam 1e-2, one update
per step, B = 256, 64-64 swish, ``polyak`` = 0.98, observation normalisation) as ``rejax-sac-tuned``.

Evaluation: rejax's training scan hands back the policy's parameters every ``eval_every`` steps
(its ``eval_callback``); after training, each snapshot plays 10 episodes of the Gymnasium env with
its deterministic action ``loc + scale tanh(mean)``, the seed with index ``i`` in its group
(``--group``, as ``run.py``'s) first reset with 10,000 + t + i at step t (``_peer.evaluate``): the
same episodes as every other algorithm. ``wall_seconds`` counts compilation, training and these
evaluations.
"""

from __future__ import annotations

import importlib.metadata
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _peer import (EVAL_SEED_BASE, command_line, evaluate, make_parser,  # noqa: E402
                   group_dir, groups, settings, write_group)

ALGO = "rejax-sac"
GYMNAX_IDS = {"pendulum-v1": "Pendulum-v1"}
# rejax's own tuned SAC settings for gymnax Pendulum-v1 (its repository's configs/gymnax/pendulum.yaml;
# hidden layers at rejax's default 64-64), run with --tuned as the algorithm "rejax-sac-tuned".
TUNED = {"pendulum-v1": dict(agent_kwargs=dict(activation="swish"), buffer_size=10_000, fill_buffer=256,
                             batch_size=256, learning_rate=0.01, num_epochs=1, gamma=0.99, polyak=0.98,
                             target_entropy_ratio=None, normalize_observations=True)}


def make_algo(task: str, s: dict, tuned: bool = False):
    """rejax's SAC at the settings ``s`` (or, ``tuned``, at rejax's own tuned settings over the same
    budget and evaluation interval), returning the policy's parameters and observation statistics
    at every evaluation."""
    from rejax import SAC

    common = dict(env=GYMNAX_IDS[task], num_envs=1, total_timesteps=s["total_steps"], eval_freq=s["eval_every"],
                  skip_initial_evaluation=True)
    if tuned:
        algo = SAC.create(**common, **TUNED[task])
    else:
        algo = SAC.create(**common, learning_rate=s["learning_rate"], gamma=s["gamma"], buffer_size=s["buffer_size"],
                          fill_buffer=s["learning_starts"], batch_size=s["batch_size"],
                          num_epochs=s["gradient_steps"], polyak=(1.0 - s["tau"]) ** s["gradient_steps"],
                          target_update_freq=1, hidden_layer_sizes=tuple(s["net_arch"]),
                          agent_kwargs=dict(activation="relu"))
    return algo.replace(eval_callback=lambda algo, ts, rng: (ts.actor_ts.params, ts.obs_rms_state))


def deterministic_act(algo):
    """``(params, obs_stats, obs [S]) -> action [A]``: the squashed mean ``loc + scale tanh(mean(s))``
    (of the normalised observation where the algorithm normalises them)."""
    import jax
    import jax.numpy as jnp

    actor = algo.actor

    def act(params, obs_stats, obs):
        if algo.normalize_observations:
            obs = algo.normalize_obs(obs_stats, obs)
        mean = actor.apply(params, obs[None], method="_action_dist").loc[0]
        return actor.action_loc + actor.action_scale * jnp.tanh(mean)

    return jax.jit(act)


def main(argv: list[str] | None = None) -> int:
    p = make_parser(__doc__, GYMNAX_IDS)
    p.add_argument("--tuned", action="store_true", help="rejax's own tuned settings (TUNED) instead of the preset's")
    args = p.parse_args(argv)
    import jax

    s = settings(args.task, args.steps)
    command = command_line("peer_rejax.py", argv if argv is not None else sys.argv[1:])
    algo = make_algo(args.task, s, args.tuned)
    name = ALGO + "-tuned" if args.tuned else ALGO
    act = deterministic_act(algo)
    steps = list(range(s["eval_every"], s["total_steps"] + 1, s["eval_every"]))
    for seeds in groups(args.seed, args.seeds, args.group):
        t_start = time.perf_counter()
        keys = jax.numpy.stack([jax.random.PRNGKey(seed) for seed in seeds])
        program = jax.jit(jax.vmap(algo.train)).lower(keys).compile()
        compile_seconds = time.perf_counter() - t_start
        t0 = time.perf_counter()
        _, snapshots = jax.block_until_ready(program(keys))  # leaves [seeds, evaluations, ...]
        run_seconds = time.perf_counter() - t0
        returns = []
        for i in range(len(seeds)):
            row = []
            for k, t in enumerate(steps):
                params, obs_stats = jax.tree.map(lambda x: x[i, k], snapshots)  # noqa: B023 (used at once)
                row.append(evaluate(lambda obs: np.asarray(act(params, obs_stats, obs)), s["env_id"],
                                    s["eval_episodes"], EVAL_SEED_BASE + t + i))
            returns.append(row)
        updates = (s["total_steps"] - algo.fill_buffer) * algo.num_epochs  # of each seed
        payload = {
            "task": args.task, "algo": name, "seeds": seeds, "step": steps, "returns": returns,
            "wall_seconds": time.perf_counter() - t_start, "run_seconds": run_seconds,
            "compile_seconds": compile_seconds, "updates": updates,
            "updates_per_second": updates / run_seconds,  # of each seed, the group's seeds vmapped together
            "config": {**(TUNED[args.task] if args.tuned else s), "rejax": importlib.metadata.version("rejax")},
            "command": command,
        }
        run_dir = group_dir(args.out_root, args.task, name, seeds)
        write_group(run_dir, payload)
        finals = ", ".join(f"{r[-1]:.0f}" for r in returns)
        print(f"{run_dir}: compile {compile_seconds:.0f} s, run {run_seconds:.0f} s, final returns {finals}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
