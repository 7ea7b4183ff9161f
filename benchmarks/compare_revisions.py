"""Before/after timing of one jitted agent update across git revisions, measured in one run.

    python benchmarks/compare_revisions.py REV [REV ...] [--rounds 3] [--seeds 1,5] [--json out.json]

Each revision is checked out into a temporary git worktree. Every round runs, for every revision
in turn, a fresh subprocess that times ``jax.jit(jax.vmap(agent.update))`` (U = 10, thesis sizes,
prioritized replay, a buffer of 20,000 transitions, state donated) for DMLAC n=1, DMLAC n=5 and
DDPG; interleaving the revisions round by round spreads the machine's noise over all of them.
Reported: the median over rounds of each subprocess's median ms per update per seed, and the ratio
of every revision to the first one.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

PROBE = r"""
import json, sys, time
import os
import jax, jax.numpy as jnp, numpy as np
import dmlac_jax.config
assert os.path.realpath(dmlac_jax.config.__file__).startswith(os.path.realpath(os.getcwd())), dmlac_jax.config.__file__
from dmlac_jax.config import Config
from dmlac_jax.agents import make_agent
from dmlac_jax.replay import Transition, example_transition
try:
    from dmlac_jax.train import compiler_options as options
except ImportError:  # revisions from before per-program compiler options
    options = lambda config: None

seeds_list = [int(s) for s in sys.argv[1].split(",")]
variants = {"dmlac1": dict(algo="dmlac"), "dmlac5": dict(algo="dmlac", n_step=5, lam=0.5), "ddpg": dict(algo="ddpg")}
out = {}
for name, kw in variants.items():
    agent = make_agent(Config.preset("pendulum", **kw), 3, [-2.0], [2.0])
    buf = agent.replay_buffer
    rng = np.random.default_rng(0)
    n = 20_000
    s = rng.normal(size=(n, 3)).astype(np.float32)
    a = rng.uniform(-2, 2, size=(n, 1)).astype(np.float32)
    replay = jax.jit(buf.add_batch)(buf.init(example_transition(3, 1)),
                                    Transition(s, a, -s[:, 0] ** 2, 0.9 * s + 0.1 * a, np.zeros(n, bool)))
    for seeds in seeds_list:
        keys = jax.random.split(jax.random.PRNGKey(0), seeds)
        copy = jax.jit(lambda t: jax.tree.map(lambda x: x + 0, t))  # distinct buffers, safe to donate
        state = copy(jax.vmap(agent.init)(keys))
        replays = copy(jax.tree.map(lambda x: jnp.stack([x] * seeds), replay))
        update = jax.jit(jax.vmap(agent.update), donate_argnums=(0, 1)).lower(state, replays, keys)
        update = update.compile(compiler_options=options(agent.config))  # as that revision's train() does
        state, replays, m = update(state, replays, keys)
        jax.block_until_ready(m)
        times = []
        for _ in range(7 if seeds == 1 else 3):
            t = time.perf_counter()
            state, replays, m = update(state, replays, keys)
            jax.block_until_ready(m)
            times.append(time.perf_counter() - t)
        out[f"{name}/seeds={seeds}"] = float(np.median(times)) / agent.config.updates_per_step / seeds * 1e3
print("RESULT " + json.dumps(out))
"""


def run_probe(worktree: str, seeds: str) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=worktree, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", PROBE, seeds], cwd=worktree, env=env,
                          capture_output=True, text=True, timeout=1800)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    raise RuntimeError(f"probe failed in {worktree}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("revisions", nargs="+")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seeds", default="1,5")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                          check=True).stdout.strip()
    tmp = tempfile.mkdtemp(prefix="dmlac-revs-")
    trees = {}
    try:
        for rev in args.revisions:
            path = os.path.join(tmp, rev.replace("/", "_"))
            subprocess.run(["git", "-C", root, "worktree", "add", "--detach", path, rev], check=True,
                           capture_output=True)
            trees[rev] = path
        samples: dict[str, dict[str, list[float]]] = {rev: {} for rev in args.revisions}
        for r in range(args.rounds):
            for rev in args.revisions:
                res = run_probe(trees[rev], args.seeds)
                for k, v in res.items():
                    samples[rev].setdefault(k, []).append(v)
                print(f"round {r + 1}/{args.rounds} {rev}: " + ", ".join(f"{k} {v:.2f}" for k, v in res.items()),
                      flush=True)
        medians = {rev: {k: float(np.median(v)) for k, v in s.items()} for rev, s in samples.items()}
        base = args.revisions[0]
        keys = list(medians[base])
        print("\nms per update per seed (median over rounds); ratio to " + base)
        print(f"{'revision':<12}" + "".join(f"{k:>22}" for k in keys))
        for rev in args.revisions:
            print(f"{rev:<12}" + "".join(f"{medians[rev][k]:>12.2f} ({medians[rev][k] / medians[base][k]:.2f}x)"
                                         for k in keys))
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"command": " ".join(sys.argv), "samples": samples, "medians": medians}, f, indent=2)
    finally:
        for path in trees.values():
            subprocess.run(["git", "-C", root, "worktree", "remove", "--force", path], capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
