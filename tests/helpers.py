"""Helpers several test modules share (they use the library, unlike ``reference.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from dmlac_jax import train
from dmlac_jax.replay import Transition, example_transition


def linear_system_replay(agent, n: int = 200, seed: int = 0, obs_dim: int = 3, action_dim: int = 1):
    """``agent``'s replay buffer holding ``n`` transitions of the deterministic linear system
    ``s' = 0.9 s + 0.1 a`` with reward ``-s0^2`` (actions uniform in [-2, 2])."""
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, obs_dim)).astype(np.float32)
    a = rng.uniform(-2, 2, size=(n, action_dim)).astype(np.float32)
    s1 = (0.9 * s + 0.1 * a).astype(np.float32)
    r = (-s[:, 0] ** 2).astype(np.float32)
    buf = agent.replay_buffer
    state = buf.init(example_transition(obs_dim, action_dim))
    return buf.add_batch(state, Transition(s, a, r, s1, np.zeros(n, bool)))


def train_interrupted_after_first_checkpoint(config, checkpoint_dir: str, monkeypatch) -> None:
    """Train ``config`` into ``checkpoint_dir`` until its first checkpoint is written, then stop
    as an interruption would (the checkpoint stays)."""
    from dmlac_jax import checkpoint as ckpt

    real_save = ckpt.save

    def save_then_crash(*args, **kwargs):
        real_save(*args, **kwargs)
        raise KeyboardInterrupt("simulated interruption after the first chunk")

    with monkeypatch.context() as m:
        m.setattr(ckpt, "save", save_then_crash)
        with pytest.raises(KeyboardInterrupt):
            train(config, checkpoint_dir=checkpoint_dir)
    assert ckpt.exists(checkpoint_dir)
