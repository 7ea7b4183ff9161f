"""Independent numpy references for the tests: the networks' forward passes and the thesis' returns,
written from the equations, sharing no code with the library."""

from __future__ import annotations

import numpy as np


def elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


def dense(p, x):
    return x @ np.asarray(p["kernel"], np.float64) + np.asarray(p["bias"], np.float64)


def mlp(layers: list[dict], x, act=elu):
    """Hidden layers with ``act``, linear last layer; ``layers`` in order."""
    for p in layers[:-1]:
        x = act(dense(p, x))
    return dense(layers[-1], x)


def _ordered_dense(tree: dict) -> list[dict]:
    names = sorted((k for k in tree if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    return [tree[k] for k in names]


def policy(params, s, low=None, high=None, bounding="none"):
    y = mlp(_ordered_dense(params["params"]["mlp"]), np.asarray(s, np.float64))
    if bounding == "tanh":
        return low + (np.tanh(y) + 1) * 0.5 * (high - low)
    return y


def value(params, s):
    return mlp(_ordered_dense(params["params"]["mlp"]), np.asarray(s, np.float64))[..., 0]


def state_action(net: dict, s, a, embedding=True):
    s = np.asarray(s, np.float64)
    a = np.asarray(a, np.float64)
    layers = _ordered_dense(net)
    if embedding:
        x = np.concatenate([elu(dense(net["state_embed"], s)), elu(dense(net["action_embed"], a))], -1)
        return mlp(layers, x)
    return mlp(layers, np.concatenate([s, a], -1))


def scalar_sa(params, s, a, embedding=True):
    return state_action(params["params"]["net"], s, a, embedding)[..., 0]


def transition(params, s, a, embedding=True, predict_delta=False):
    out = state_action(params["params"]["net"], s, a, embedding)
    return np.asarray(s, np.float64) + out if predict_delta else out


def lambda_return_brute_force(rewards, values, gamma, lam):
    """Eqs. 4.9-4.10 literally, for one trajectory: ``rewards[i] = r_{i+1}``, ``values[i] = V(s_{i+1})``."""
    n = len(rewards)
    i_step = []
    for i in range(1, n + 1):
        ret = sum(gamma ** (k - 1) * rewards[k - 1] for k in range(1, i + 1))
        i_step.append(ret + gamma ** i * values[i - 1])
    if lam == 1.0:
        return float(np.mean(i_step))
    norm = (1 - lam) / (1 - lam ** n)
    return float(norm * sum(lam ** (i - 1) * i_step[i - 1] for i in range(1, n + 1)))


def truncated_lambda_return_recursive(rewards, values, gamma, lam):
    """The truncated lambda-return ``G_0`` by its backward recursion (Sutton and Barto 2018, ch. 12;
    ``rewards[i] = r_{i+1}``, ``values[i] = V(s_{i+1})``): ``G_{n-1} = r_n + gamma V(s_n)`` and
    ``G_i = r_{i+1} + gamma ((1 - lam) V(s_{i+1}) + lam G_{i+1})``."""
    n = len(rewards)
    g = rewards[n - 1] + gamma * values[n - 1]
    for i in range(n - 2, -1, -1):
        g = rewards[i] + gamma * ((1 - lam) * values[i] + lam * g)
    return float(g)
