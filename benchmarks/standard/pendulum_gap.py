#!/usr/bin/env python
"""Where stored final `Pendulum-v1` policies lose against the near-optimal controller, step by step.

Usage::

    python benchmarks/standard/pendulum_gap.py [--algos mbac,sac] [--task-dir docs/standard/pendulum-v1]
                                               [--grid 720x641] [--episodes 10]
                                               [--out docs/standard/pendulum-v1/gap.json]

Every finished group's final policies (from their checkpoints) play ``--episodes`` episodes in the
real Gymnasium env, seed ``i`` on env seed 900,000 + i (the episodes ``pendulum_optimal.py
--final-episodes`` uses). At every step the DP of ``pendulum_optimal.py`` scores the policy's
torque by its advantage loss

    l_t = max_u Q_t(s_t, u) - Q_t(s_t, pi(s_t)),    Q_t(s, u) = r(s, u) + V_{t+1}(f(s, u)),

over 401 torques, on the env's exact state. Along the policy's own trajectory the losses add up to
the controller's value at the start state minus the policy's return (performance difference; up
to the grid's interpolation). The losses are split by phase (upright: |theta| < 0.3, else
swinging) and by whether the policy pushes against the controller's torque (opposite sign, the
controller's torque above 0.5 in size). Where the agent has Q critics (``sac``; ``mbac`` with
``value_kind="q"``), every swinging step that pushes the wrong way and loses more than 0.05 is
also put to the critics: does the mean of the critics rate the controller's torque above the
policy's? Prints a paragraph per algorithm and writes ``--out``.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(os.path.dirname(_HERE))
sys.path[:0] = [_HERE, os.path.dirname(_HERE)]  # this folder's scripts and benchmarks/_common.py
import _common  # noqa: E402
from _siblings import load as sibling  # noqa: E402

UPRIGHT = 0.3  # |theta| below which a step counts as balancing
AGAINST = 0.5  # the controller's torque at least this large for an opposite sign to count
LOSS_FLOOR = 0.05  # the wrong-way steps put to the critics lose more than this
TORQUES = 401


def advantage_loss(grid, values):
    """``loss(t, theta [n], speed [n], u [n]) -> (loss [n], best_u [n])`` of the finite-horizon DP
    ``values [201, n_theta, n_speed]`` over ``TORQUES`` torques spanning [-2, 2]."""
    import jax
    import jax.numpy as jnp

    po = sibling("pendulum_optimal")
    torques = jnp.linspace(-po.MAX_TORQUE, po.MAX_TORQUE, TORQUES)
    table = jnp.asarray(values)

    @jax.jit
    def loss(t, theta, speed, u):
        v_next = table[jnp.minimum(t + 1, len(table) - 1)]

        def q(us):
            r, th2, sp2 = po.dynamics(jnp, theta[:, None], speed[:, None], us)
            return r + grid.interp(v_next, th2, sp2)

        best = q(torques[None])
        return jnp.max(best, axis=1) - q(u[:, None])[:, 0], torques[jnp.argmax(best, axis=1)]

    return lambda t, theta, speed, u: tuple(np.asarray(x) for x in loss(
        t, jnp.asarray(theta, jnp.float32), jnp.asarray(speed, jnp.float32), jnp.asarray(u, jnp.float32)))


def play_scored(act, loss, seeds: list[int], episodes: int) -> dict[str, np.ndarray]:
    """``act(obs [n, 3]) -> u [n]`` on one `Pendulum-v1` per seed (the first reset seeded, later
    ones continuing its RNG), scored by ``loss`` at every step: ``{"theta", "speed", "u", "best_u",
    "loss": [n, episodes, 200], "returns": [n, episodes]}``."""
    import gymnasium as gym

    po = sibling("pendulum_optimal")
    envs = [gym.make("Pendulum-v1") for _ in seeds]
    shape = (len(seeds), episodes, po.EPISODE)
    out = {k: np.zeros(shape) for k in ("theta", "speed", "u", "best_u", "loss")}
    out["returns"] = np.zeros(shape[:2])
    for e in range(episodes):
        obs = np.stack([env.reset(seed=s if e == 0 else None)[0] for env, s in zip(envs, seeds)])
        for t in range(po.EPISODE):
            state = np.array([env.unwrapped.state for env in envs], np.float64)
            u = np.clip(np.asarray(act(obs), np.float64).reshape(len(seeds)), -po.MAX_TORQUE, po.MAX_TORQUE)
            lost, best = loss(t, state[:, 0], state[:, 1], u)
            for key, value in (("theta", state[:, 0]), ("speed", state[:, 1]), ("u", u), ("best_u", best),
                               ("loss", lost)):
                out[key][:, e, t] = value
            for i, env in enumerate(envs):
                obs[i], reward, *_ = env.step(np.array([u[i]], np.float32))
                out["returns"][i, e] += reward
    for env in envs:
        env.close()
    return out


def _phases(scored: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(upright, against)`` masks of :func:`play_scored`'s steps: balancing (``|theta| <
    UPRIGHT``), and pushing against the controller's torque (opposite sign, it above ``AGAINST``)."""
    po = sibling("pendulum_optimal")
    upright = np.abs(po.angle_normalize(scored["theta"])) < UPRIGHT
    against = (np.sign(scored["u"]) != np.sign(scored["best_u"])) & (np.abs(scored["best_u"]) > AGAINST)
    return upright, against


def breakdown(scored: dict[str, np.ndarray]) -> dict:
    """Where the losses of :func:`play_scored` lie (per episode: sums over its steps, averaged)."""
    n_episodes = scored["returns"].size
    loss = scored["loss"]
    upright, against = _phases(scored)
    per_episode = loss.sum(axis=2).ravel()
    top = np.sort(per_episode)[::-1][:max(1, n_episodes // 20)]
    return {
        "episodes": int(n_episodes), "mean_return": float(scored["returns"].mean()),
        "loss_per_episode": float(per_episode.mean()),
        "upright_share_of_steps": float(upright.mean()),
        "loss_upright": float(loss[upright].sum() / n_episodes),
        "loss_swinging": float(loss[~upright].sum() / n_episodes),
        "loss_swinging_against": float(loss[~upright & against].sum() / n_episodes),
        "loss_first_20_steps": float(loss[..., :20].sum() / n_episodes),
        "swinging_against_share_of_swinging_steps": float(against[~upright].mean()) if (~upright).any() else 0.0,
        "episode_loss_quantiles_10_25_50_75_90_100": np.percentile(per_episode, [10, 25, 50, 75, 90, 100]).round(2).tolist(),
        "share_of_loss_in_worst_5pct_episodes": float(top.sum() / per_episode.sum()) if per_episode.sum() > 0 else 0.0,
    }


def critic_ranking(critic_mean, scored: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """At the swinging wrong-way steps losing more than ``LOSS_FLOOR`` (``[m]`` each, seed by
    seed): their ``loss``, whether ``critic_mean(seed, obs [m_i, 3], u [m_i]) -> [m_i]`` rates the
    controller's torque above the policy's (``prefers_controller``), the critics' ``margin`` (the
    policy's torque's value minus the controller's) and their ``value`` of the policy's torque."""
    upright, against = _phases(scored)
    pick = ~upright & against & (scored["loss"] > LOSS_FLOOR)
    parts: dict[str, list] = {"loss": [], "prefers_controller": [], "margin": [], "value": []}
    for i in range(pick.shape[0]):
        m = pick[i]
        th, sp = scored["theta"][i][m], scored["speed"][i][m]
        obs = np.stack([np.cos(th), np.sin(th), sp], axis=-1)
        best, own = ((critic_mean(i, obs, scored[k][i][m]) if m.any() else np.zeros(0)) for k in ("best_u", "u"))
        parts["loss"].append(scored["loss"][i][m])
        parts["prefers_controller"].append(best > own)
        parts["margin"].append(own - best)
        parts["value"].append(own)
    return {k: np.concatenate(v) for k, v in parts.items()}


def critic_summary(ranking: dict[str, np.ndarray], episodes: int) -> dict:
    """:func:`critic_ranking`'s steps summed up (losses per episode of ``episodes``)."""
    steps = len(ranking["loss"])
    prefers = ranking["prefers_controller"]
    return {"steps": steps,
            "critic_prefers_controller": float(prefers.mean()) if steps else None,
            "loss_of_those_steps": float(ranking["loss"].sum() / episodes),
            "loss_where_critic_prefers_controller": float(ranking["loss"][prefers].sum() / episodes),
            "median_loss": float(np.median(ranking["loss"])) if steps else None,
            "median_abs_critic_margin": float(np.median(np.abs(ranking["margin"]))) if steps else None,
            "median_abs_critic_value": float(np.median(np.abs(ranking["value"]))) if steps else None}


def _agent_functions(result):
    """``(act(obs) -> u [n], critic_mean or None)`` of a seed-batched result."""
    import jax
    import jax.numpy as jnp

    from dmlac_jax.agents import make_agent

    agent = make_agent(result.config, result.obs_dim, result.action_low, result.action_high)
    policy = jax.jit(jax.vmap(agent.act))
    act = lambda obs: np.asarray(policy(result.agent, jnp.asarray(obs, jnp.float32)))[:, 0]  # noqa: E731
    if result.config.algo == "sac":
        values = jax.jit(lambda s, o, u: agent.networks["q"].apply(s.q.params, o, u).mean(axis=0))
    elif result.config.algo == "mbac" and result.config.value_kind == "q":
        values = jax.jit(lambda s, o, u: agent.critic_values(s.critic.params, s.model.normalizer, o, u).mean(axis=0))
    else:
        return act, None

    def critic_mean(i, obs, u):
        state = jax.tree.map(lambda x: x[i], result.agent)
        return np.asarray(values(state, jnp.asarray(obs, jnp.float32), jnp.asarray(u, jnp.float32)[:, None]))

    return act, critic_mean


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algos", default="mbac,sac")
    ap.add_argument("--task-dir", default=os.path.join(_ROOT, "docs", "standard", "pendulum-v1"))
    ap.add_argument("--grid", default="720x641", help="theta points x theta_dot points of the DP")
    ap.add_argument("--episodes", type=int, default=10, help="episodes per seed")
    ap.add_argument("--out", default=os.path.join(_ROOT, "docs", "standard", "pendulum-v1", "gap.json"))
    args = ap.parse_args(argv)
    sys.path.insert(0, _ROOT)
    po, spread = sibling("pendulum_optimal"), sibling("spread")
    try:
        n_theta, n_speed = (int(x) for x in args.grid.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--grid must read like 720x641, got {args.grid!r}") from None
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be at least 1, got {args.episodes}")
    grid = po.Grid(n_theta, n_speed)
    loss = advantage_loss(grid, po.solve(grid, 41))
    summary = {"grid": [n_theta, n_speed], "episodes_per_seed": args.episodes, "algos": {},
               "command": _common.command_line("benchmarks/standard/pendulum_gap.py", argv)}
    for algo in [a for a in args.algos.split(",") if a]:
        parts, ranks = [], []
        for result in spread.finished_results(args.task_dir, algo):
            act, critic_mean = _agent_functions(result)
            seeds = [spread.SPREAD_SEED + i for i in range(result.config.num_seeds)]
            scored = play_scored(act, loss, seeds, args.episodes)
            parts.append(scored)
            if critic_mean is not None:
                ranks.append(critic_ranking(critic_mean, scored))
        scored = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        row = breakdown(scored)
        if ranks:
            ranking = {k: np.concatenate([r[k] for r in ranks]) for k in ranks[0]}
            row["critics"] = critic_summary(ranking, scored["returns"].size)
        summary["algos"][algo] = row
        line = (f"{algo}: {row['episodes']} episodes, mean return {row['mean_return']:.1f}, advantage loss "
                f"{row['loss_per_episode']:.2f} per episode: upright {row['loss_upright']:.2f} "
                f"({row['upright_share_of_steps']:.0%} of steps), swinging {row['loss_swinging']:.2f}, of it "
                f"{row['loss_swinging_against']:.2f} pushing against the controller "
                f"({row['swinging_against_share_of_swinging_steps']:.0%} of swinging steps); "
                f"{row['loss_first_20_steps']:.2f} in the first 20 steps; the worst 5% of "
                f"episodes hold {row['share_of_loss_in_worst_5pct_episodes']:.0%} of the loss")
        if "critics" in row and row["critics"]["steps"]:
            c = row["critics"]
            line += (f"; at {c['steps']} wrong-way steps losing over {LOSS_FLOOR} (median loss "
                     f"{c['median_loss']:.2f}) the critics rate the controller's torque higher at "
                     f"{c['critic_prefers_controller']:.0%} (median margin {c['median_abs_critic_margin']:.2f} "
                     f"on values of median size {c['median_abs_critic_value']:.0f})")
        print(line, flush=True)
    _common.write_json(args.out, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
