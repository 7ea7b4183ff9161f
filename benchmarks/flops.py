"""FLOP accounting for one DMLAC / DDPG update: an analytic count from the network shapes, and a
count read from XLA's optimised HLO (``compiled.as_text()``) that weights loop bodies by their
trip counts.

Analytic count (:func:`update_flops`, :func:`matmuls`)
======================================================

Only dense layers are counted as matrix products (2 FLOPs per multiply-add, ``2 * rows * in * out``
for a layer of fan-in ``in`` and fan-out ``out`` applied to ``rows`` examples); biases, activations
and losses are elementwise work and are left out (XLA's ``cost_analysis`` does count them, see
below). Per network and pass:

``fwd``
    forward pass, ``2 * rows * in * out`` per layer.
``wgrad``
    weight gradient ``x^T g`` of a layer whose parameters are trained: the same FLOPs as its forward.
``igrad``
    input gradient ``g W^T``: the same FLOPs again, for every layer whose input depends on what is
    differentiated. For a *trained* network that excludes the layers reading raw data (the first
    MLP layer; the state and action embeddings, or the first layer on ``s || a`` without embedding),
    so backward = 2x forward minus the first layer(s). For a network backpropagated through only to
    reach the policy (the frozen models and value function in DMLAC's policy loss, the critic in
    DDPG's actor loss) there are no weight gradients, only input gradients: 1x forward, minus the
    state embedding when only the action input depends on the policy (``M_r(s, mu(s))``,
    ``M_T(s, mu(s))``, ``Q(s, mu(s))``); all layers for ``V(M_T(s, mu(s)))``. The layer after the
    embedding concatenation gets its full ``2E``-wide input gradient (JAX computes it and then
    slices; confirmed in the HLO).

Networks (``networks.py``): policy and value MLPs ``S -> policy_hidden/value_hidden -> A / 1``;
state-action nets (transition ``-> S``, reward / Q ``-> 1``) ``s -> E``, ``a -> E``, concatenated,
``-> sa_hidden -> out`` (``embedding=False``: ``S + A -> E -> sa_hidden -> out``).

DMLAC update (``agents/dmlac.py``), ``B = batch_size``, ``n = n_step``; the terms of
:func:`update_flops`:

=========================  ================================================================
``model.transition.fwd``   ``M_T`` forward on ``B`` (eq. 4.2)
``model.transition.bwd``   ``M_T`` weight grads (all layers) + input grads (layers after concat)
``model.reward.fwd``       ``M_r`` forward on ``B`` (eq. 4.1)
``model.reward.bwd``       ``M_r`` backward, as for ``M_T``
``policy.fwd``             ``mu``, ``M_r``, ``M_T``, ``V`` forward on ``B`` (eq. 4.8)
``policy.bwd_frozen``      input grads only: ``V`` (all layers), ``M_T`` and ``M_r`` (not ``s``-embed)
``policy.bwd_policy``      ``mu`` weight grads + input grads of its layers 2..k
``target.imagine``         ``n`` steps x (target ``mu'`` + ``M_r`` + ``M_T``) forward on ``B`` rows
``target.bootstrap``       target ``V'`` forward on the ``n * B`` imagined states
``value.fwd``              ``V`` forward on ``B`` (eq. 4.11)
``value.bwd``              ``V`` weight grads + input grads of layers 2..k
``adam``                   ``ADAM_FLOPS_PER_PARAM`` per parameter of all four networks
``soft_update``            ``SOFT_UPDATE_FLOPS_PER_PARAM`` per parameter of ``mu`` and ``V``
=========================  ================================================================

DDPG update (``agents/ddpg.py``):

=========================  ================================================================
``critic.target``          target ``mu'`` and ``Q'`` forward on ``B`` next states (eq. 3.14)
``critic.fwd``             ``Q`` forward on ``B``
``critic.bwd``             ``Q`` weight grads + input grads of layers after concat
``actor.fwd``              ``mu`` and ``Q`` forward on ``B`` (eq. 3.16)
``actor.bwd_frozen``       ``Q`` input grads (not the state embedding)
``actor.bwd_policy``       ``mu`` weight grads + input grads of its layers 2..k
``adam``                   per parameter of ``mu`` and ``Q``
``soft_update``            per parameter of ``mu`` and ``Q``
=========================  ================================================================

Adam (optax): ``m = b1 m + (1-b1) g`` (3), ``v = b2 v + (1-b2) g^2`` (4), two bias corrections (2),
``m^ / (sqrt(v^ + eps_root) + eps)`` (4), ``* -lr`` (1), ``params + update`` (1): 15 per parameter.
Soft update ``tau p + (1 - tau) p'``: 3 per parameter.

HLO count (:func:`hlo_stats`)
=============================

XLA's ``compiled.cost_analysis()["flops"]`` counts every instruction (dots, elementwise, reductions,
the replay's gathers/scatter arithmetic) but counts the body of a ``while`` loop ONCE, whatever its
trip count. ``agent.update`` is a ``lax.scan`` over the U updates and the n-step imagination is a
``lax.scan`` too, so ``cost_analysis`` of ``jax.jit(agent.update)`` is about the FLOPs of ONE update
(not U of them), with the imagination counted as one step. :func:`hlo_stats` parses the optimised
HLO text instead, counts ``dot`` FLOPs (``2 * prod(out) * prod(contracted)``) and multiplies each
computation by how often it runs (``known_trip_count`` of enclosing ``while`` loops), which gives
the true matmul FLOPs of all U updates. Dots are attributed to networks by JAX's ``op_name``
metadata; the prioritized replay's sum tree also uses small matmuls (prefix sums over 64 children,
``replay.py``), which land in ``other/*`` and are not part of the analytic count. XLA rewrites a
product with a contraction dimension of 1 (e.g. the ``A = 1`` action embedding of Pendulum, or
the input gradient of a 1-wide output layer) as a broadcast multiply, so the HLO network-dot
count is slightly (~1-2 % at width 32, less at the thesis widths) below the analytic count.
"""

from __future__ import annotations

import dataclasses
import re
from collections import Counter, defaultdict
from typing import Any, Iterable

ADAM_FLOPS_PER_PARAM = 15
SOFT_UPDATE_FLOPS_PER_PARAM = 3

# Where a layer's input comes from: raw data ("state", "action", "state_action") or the previous
# layer ("hidden").
_HIDDEN, _STATE, _ACTION, _STATE_ACTION = "hidden", "state", "action", "state_action"


@dataclasses.dataclass(frozen=True)
class Layer:
    name: str
    fan_in: int
    fan_out: int
    source: str  # _HIDDEN | _STATE | _ACTION | _STATE_ACTION

    @property
    def params(self) -> int:
        return self.fan_in * self.fan_out + self.fan_out


@dataclasses.dataclass(frozen=True)
class Matmul:
    """One matrix product ``[m, k] x [k, n]`` executed ``count`` times per update."""

    term: str  # key of update_flops
    net: str
    layer: str
    kind: str  # fwd | wgrad | igrad
    m: int
    k: int
    n: int
    count: float = 1

    @property
    def flops(self) -> int:
        return 2 * self.m * self.k * self.n * self.count


def mlp_layers(in_dim: int, hidden: Iterable[int], out_dim: int) -> list[Layer]:
    """``MLP``: hidden Dense layers then a linear output (``networks.MLP``)."""
    layers, prev, source = [], in_dim, _STATE
    for i, width in enumerate(hidden):
        layers.append(Layer(f"Dense_{i}", prev, width, source))
        prev, source = width, _HIDDEN
    layers.append(Layer(f"Dense_{len(layers)}", prev, out_dim, source))
    return layers


def state_action_layers(obs_dim: int, action_dim: int, out_dim: int, embed_dim: int,
                        hidden: Iterable[int], embedding: bool) -> list[Layer]:
    """``StateActionMLP``: embeddings (or one layer on ``s || a``), ``hidden``, linear output."""
    if embedding:
        layers = [Layer("state_embed", obs_dim, embed_dim, _STATE),
                  Layer("action_embed", action_dim, embed_dim, _ACTION)]
        prev = 2 * embed_dim
    else:
        layers = [Layer("Dense_0", obs_dim + action_dim, embed_dim, _STATE_ACTION)]
        prev = embed_dim
    for width in hidden:
        layers.append(Layer(f"Dense_{len(layers) - (2 if embedding else 0)}", prev, width, _HIDDEN))
        prev = width
    layers.append(Layer(f"Dense_{len(layers) - (2 if embedding else 0)}", prev, out_dim, _HIDDEN))
    return layers


def networks(config, obs_dim: int, action_dim: int) -> dict[str, list[Layer]]:
    """Layer lists of the networks of ``config.algo`` (``networks.make_networks``)."""
    c = config
    sa = dict(embed_dim=c.embed_dim, hidden=tuple(c.sa_hidden), embedding=c.embedding)
    nets = {"policy": mlp_layers(obs_dim, c.policy_hidden, action_dim)}
    if c.algo == "dmlac":
        nets["value"] = mlp_layers(obs_dim, c.value_hidden, 1)
        nets["transition"] = state_action_layers(obs_dim, action_dim, obs_dim, **sa)
        nets["reward"] = state_action_layers(obs_dim, action_dim, 1, **sa)
    elif c.algo == "ddpg":
        nets["q"] = state_action_layers(obs_dim, action_dim, 1, **sa)
    else:
        raise ValueError(f"unknown algo {c.algo!r}")
    return nets


def param_counts(config, obs_dim: int, action_dim: int) -> dict[str, int]:
    return {name: sum(l.params for l in layers) for name, layers in networks(config, obs_dim, action_dim).items()}


# Which layers get an input gradient, by what is differentiated.
_IGRAD_SOURCES = {
    "weights": {_HIDDEN},  # trained network: its data inputs need no gradient
    "action": {_HIDDEN, _ACTION, _STATE_ACTION},  # frozen net, gradient w.r.t. its action input
    "state": {_HIDDEN, _STATE, _STATE_ACTION},  # frozen net, gradient w.r.t. its state input
}


def forward_matmuls(term: str, net: str, layers: list[Layer], rows: int, count: int = 1) -> list[Matmul]:
    return [Matmul(term, net, l.name, "fwd", rows, l.fan_in, l.fan_out, count) for l in layers]


def backward_matmuls(term: str, net: str, layers: list[Layer], rows: int, wrt: str) -> list[Matmul]:
    """Backward matmuls: weight grads when ``wrt == "weights"``, input grads per ``_IGRAD_SOURCES``."""
    out = []
    for l in layers:
        if wrt == "weights":
            out.append(Matmul(term, net, l.name, "wgrad", l.fan_in, rows, l.fan_out))
        if l.source in _IGRAD_SOURCES[wrt]:
            out.append(Matmul(term, net, l.name, "igrad", rows, l.fan_out, l.fan_in))
    return out


def matmuls(config, obs_dim: int, action_dim: int) -> list[Matmul]:
    """Every dense-layer matrix product of ONE update of ``config.algo`` (see the module docstring)."""
    nets = networks(config, obs_dim, action_dim)
    b = config.batch_size
    mm: list[Matmul] = []
    if config.algo == "dmlac":
        pi, v, t, r = nets["policy"], nets["value"], nets["transition"], nets["reward"]
        n = config.n_step
        mm += forward_matmuls("model.transition.fwd", "transition", t, b)
        mm += backward_matmuls("model.transition.bwd", "transition", t, b, "weights")
        mm += forward_matmuls("model.reward.fwd", "reward", r, b)
        mm += backward_matmuls("model.reward.bwd", "reward", r, b, "weights")
        for name, layers in (("policy", pi), ("reward", r), ("transition", t), ("value", v)):
            mm += forward_matmuls("policy.fwd", name, layers, b)
        mm += backward_matmuls("policy.bwd_frozen", "value", v, b, "state")
        mm += backward_matmuls("policy.bwd_frozen", "transition", t, b, "action")
        mm += backward_matmuls("policy.bwd_frozen", "reward", r, b, "action")
        mm += backward_matmuls("policy.bwd_policy", "policy", pi, b, "weights")
        for name, layers in (("policy", pi), ("reward", r), ("transition", t)):
            mm += forward_matmuls("target.imagine", name, layers, b, count=n)
        mm += forward_matmuls("target.bootstrap", "value", v, n * b)
        mm += forward_matmuls("value.fwd", "value", v, b)
        mm += backward_matmuls("value.bwd", "value", v, b, "weights")
    else:
        pi, q = nets["policy"], nets["q"]
        mm += forward_matmuls("critic.target", "policy", pi, b)
        mm += forward_matmuls("critic.target", "q", q, b)
        mm += forward_matmuls("critic.fwd", "q", q, b)
        mm += backward_matmuls("critic.bwd", "q", q, b, "weights")
        mm += forward_matmuls("actor.fwd", "policy", pi, b)
        mm += forward_matmuls("actor.fwd", "q", q, b)
        mm += backward_matmuls("actor.bwd_frozen", "q", q, b, "action")
        mm += backward_matmuls("actor.bwd_policy", "policy", pi, b, "weights")
    return mm


def update_flops(config, obs_dim: int, action_dim: int) -> dict[str, int]:
    """Analytic FLOPs of ONE update (``agent.update_once``; ``agent.update`` does U of them), per term.

    Keys are described in the module docstring; ``sum(values)`` is the total. Only dense layers,
    Adam and the soft target updates are counted (no activations, biases, losses or replay work).
    """
    terms: dict[str, int] = defaultdict(int)
    for m in matmuls(config, obs_dim, action_dim):
        terms[m.term] += m.flops
    params = param_counts(config, obs_dim, action_dim)
    terms["adam"] = ADAM_FLOPS_PER_PARAM * sum(params.values())
    soft = ("policy", "value") if config.algo == "dmlac" else ("policy", "q")
    terms["soft_update"] = SOFT_UPDATE_FLOPS_PER_PARAM * sum(params[k] for k in soft)
    return dict(terms)


def matmul_flops(config, obs_dim: int, action_dim: int) -> int:
    """The dense-layer part of :func:`update_flops` (everything but Adam and soft updates)."""
    return sum(m.flops for m in matmuls(config, obs_dim, action_dim))


# ------------------------------------------------------------------------------ XLA's counts


def xla_cost_flops(compiled) -> float:
    """``compiled.cost_analysis()["flops"]`` (a dict, or a list of dicts in older JAX)."""
    ca = compiled.cost_analysis()
    if isinstance(ca, (list, tuple)):
        return float(sum(d.get("flops", 0.0) for d in ca))
    return float(ca.get("flops", 0.0))


_COMP_HEADER = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s*\(.*\)\s*->\s*.*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_SHAPE = re.compile(r"^[a-z]+\d*\[([\d,]*)\]")
_CALLS = re.compile(r"\b(calls|body|condition|to_apply|true_computation|false_computation)=%?([\w.\-]+)")
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")
_TRIP = re.compile(r'"known_trip_count":\{"n":"(\d+)"\}')
_OPNAME = re.compile(r'op_name="([^"]*)"')
_NOOPS = {"parameter", "constant", "tuple", "get-tuple-element", "bitcast"}


def _split_type(rest: str) -> tuple[str, str]:
    """``rest`` = ``TYPE opcode(...)...``: split off the (possibly tuple) type."""
    if rest.startswith("("):
        depth = 0
        for i, ch in enumerate(rest):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                return rest[: i + 1], rest[i + 1:].lstrip()
    i = rest.find(" ")
    return rest[:i], rest[i + 1:].lstrip()


def _dims(type_str: str) -> list[int] | None:
    m = _SHAPE.match(type_str)
    if m is None:
        return None
    return [int(d) for d in m.group(1).split(",") if d]


def _operands(s: str) -> tuple[list[str], str]:
    """``s`` starts after ``opcode(``: the top-level operand strings and the attribute text."""
    depth, cur, ops = 1, "", []
    for i, ch in enumerate(s):
        if ch in "({[":
            depth += 1
        elif ch in ")}]":
            depth -= 1
            if depth == 0:
                if cur.strip():
                    ops.append(cur.strip())
                return ops, s[i + 1:]
        if ch == "," and depth == 1:
            ops.append(cur.strip())
            cur = ""
        else:
            cur += ch
    return ops, ""


_DTYPE_BYTES = {"f32": 4, "s32": 4, "u32": 4, "f64": 8, "s64": 8, "u64": 8, "f16": 2, "bf16": 2,
                "s16": 2, "u16": 2, "s8": 1, "u8": 1, "pred": 1}


def _nbytes(type_str: str) -> int:
    """Bytes of an array type like ``f32[256,128]{1,0}`` (0 for tuples / unknown types)."""
    m = re.match(r"^([a-z]+\d*)\[([\d,]*)\]", type_str)
    if m is None:
        return 0
    return _DTYPE_BYTES.get(m.group(1), 4) * _prod(int(d) for d in m.group(2).split(",") if d)


def _prod(xs: Iterable[int]) -> int:
    out = 1
    for x in xs:
        out *= x
    return out


_NETWORK_MODULES = (("TransitionModel", "transition"), ("ScalarStateActionNet", "reward_or_q"),
                    ("Policy", "policy"), ("ValueNet", "value"))


def _dot_category(op_name: str | None) -> str:
    """``network/fwd|bwd`` from JAX's op_name metadata (``transpose(jvp(...))`` marks a backward
    op); ``unlabelled`` for a dot XLA created without metadata (in these programs: network layers
    with an output or contraction of size 1 that XLA rewrote); ``other/...`` for a dot outside the
    networks (e.g. the replay's sum-tree prefix sums)."""
    if not op_name:
        return "unlabelled"
    net = "other"
    for key, label in _NETWORK_MODULES:
        if key in op_name:
            net = label
            break
    return f"{net}/{'bwd' if 'transpose(' in op_name else 'fwd'}"


def hlo_stats(hlo_text: str) -> dict[str, Any]:
    """Trip-count-aware statistics of an optimised HLO module (``compiled.as_text()``).

    Returns ``dot_flops`` (all dots, each computation weighted by how often it runs: ``while``
    bodies by ``known_trip_count``, both branches of a ``conditional`` counted),
    ``network_dot_flops`` (the same without the ``other/*`` categories, i.e. what the analytic
    matmul count describes), ``dot_flops_once``
    (every computation once: what ``cost_analysis`` sees), ``dots`` (static dot instructions),
    ``dot_flops_by_category`` (``network/fwd|bwd`` from metadata; ``..._once_by_category`` without
    trip counts), ``executed_ops`` (trip-weighted
    histogram of top-level instructions, i.e. the kernels/thunks the CPU runtime runs; fusion
    bodies and reducer computations are not top level), ``copy_bytes`` and ``largest_copies``
    (trip-weighted bytes written by top-level ``copy`` instructions), ``while_loops`` (trip counts) and
    ``unknown_trip_counts``.
    """
    comps: dict[str, list[dict]] = {}
    order: list[str] = []
    entry = None
    cur: list[dict] | None = None
    for line in hlo_text.splitlines():
        h = _COMP_HEADER.match(line)
        if h and not line.startswith(" "):
            name = h.group(2)
            cur = comps.setdefault(name, [])
            order.append(name)
            if h.group(1):
                entry = name
            continue
        if line.startswith("}"):
            cur = None
            continue
        if cur is None:
            continue
        m = _INSTR.match(line)
        if not m:
            continue
        name, rest = m.group(1), m.group(2)
        type_str, rest = _split_type(rest)
        p = rest.find("(")
        if p < 0:
            continue
        opcode = rest[:p].strip()
        ops, attrs = _operands(rest[p + 1:])
        cur.append({"name": name, "type": type_str, "opcode": opcode, "operands": ops, "attrs": attrs,
                    "line": line})
    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text")

    # Callers precede callees in reverse text order (HLO prints callees first).
    weight: dict[str, float] = defaultdict(float)
    weight_once: dict[str, float] = defaultdict(float)
    weight[entry] = weight_once[entry] = 1.0
    nested: set[str] = set()  # fusion bodies and reducers: not separately executed
    whiles, unknown = [], 0
    for cname in reversed(order):
        w, w1 = weight[cname], weight_once[cname]
        for ins in comps[cname]:
            attrs = ins["attrs"]
            trip = 1
            if ins["opcode"] == "while":
                t = _TRIP.search(attrs)
                if t:
                    trip = int(t.group(1))
                else:
                    unknown += 1
                whiles.append({"name": ins["name"], "trip_count": trip if t else None,
                               "runs": w})
            for kind, callee in _CALLS.findall(attrs):
                mult = trip if kind in ("body", "condition") else 1
                weight[callee] += w * mult
                weight_once[callee] += w1
                if kind == "to_apply" or ins["opcode"] == "fusion":
                    nested.add(callee)
            b = _BRANCHES.search(attrs)
            if b:
                for callee in re.findall(r"%?([\w.\-]+)", b.group(1)):
                    weight[callee] += w
                    weight_once[callee] += w1

    dot_flops = dot_once = 0.0
    dots = 0
    dot_shapes: list[dict] = []
    by_cat: dict[str, float] = defaultdict(float)
    by_cat_once: dict[str, float] = defaultdict(float)
    executed: Counter = Counter()
    copies: Counter = Counter()  # (shape, runs) -> number of such copy instructions
    copy_bytes = 0.0
    for cname, instrs in comps.items():
        shapes = {ins["name"]: ins["type"] for ins in instrs}
        w, w1 = weight[cname], weight_once[cname]
        for ins in instrs:
            if cname not in nested and ins["opcode"] not in _NOOPS:
                executed[ins["opcode"]] += w
                if ins["opcode"] == "copy":
                    nbytes = _nbytes(ins["type"])
                    copy_bytes += nbytes * w
                    copies[(ins["type"].split("{")[0], w)] += 1
            if ins["opcode"] != "dot":
                continue
            out = _dims(ins["type"])
            lhs = ins["operands"][0]
            lhs_type = lhs.rsplit(" ", 1)[0] if " " in lhs else shapes.get(lhs.lstrip("%"), "")
            lhs_dims = _dims(lhs_type)
            cm = re.search(r"lhs_contracting_dims=\{([\d,]*)\}", ins["attrs"])
            if out is None or lhs_dims is None or cm is None:
                continue
            contract = [int(d) for d in cm.group(1).split(",") if d]
            f = 2.0 * _prod(out) * _prod(lhs_dims[d] for d in contract)
            bm = re.search(r"lhs_batch_dims=\{([\d,]*)\}", ins["attrs"])
            batch = [int(d) for d in bm.group(1).split(",") if d] if bm else []
            k = _prod(lhs_dims[d] for d in contract)
            m = _prod(lhs_dims[d] for d in range(len(lhs_dims)) if d not in contract and d not in batch)
            nb = _prod(lhs_dims[d] for d in batch)
            dot_shapes.append({"m": int(m), "k": int(k), "n": int(_prod(out) // max(nb * m, 1)),
                               "batch": int(nb), "runs": w})
            dots += 1
            dot_flops += f * w
            dot_once += f * w1
            op = _OPNAME.search(ins["attrs"])
            cat = _dot_category(op.group(1) if op else None)
            by_cat[cat] += f * w
            by_cat_once[cat] += f * w1
    return {
        "dot_flops": dot_flops,
        "network_dot_flops": sum(v for k, v in by_cat.items() if not k.startswith("other/")),
        "dot_flops_once": dot_once,
        "dots": dots,
        "dot_flops_by_category": dict(sorted(by_cat.items())),
        "dot_flops_once_by_category": dict(sorted(by_cat_once.items())),
        "executed_ops": dict(executed.most_common()),
        "executed_ops_total": float(sum(executed.values())),
        "copy_bytes": copy_bytes,
        "largest_copies": [{"shape": shape, "runs": runs, "instructions": n,
                            "bytes_total": n * runs * _nbytes(shape)}
                           for (shape, runs), n in sorted(copies.items(),
                                                          key=lambda kv: -kv[1] * kv[0][1] * _nbytes(kv[0][0]))[:8]],
        "while_loops": whiles,
        "unknown_trip_counts": unknown,
        "dot_shapes": dot_shapes,  # every dot: [m, k] x [k, n] (times `batch`), run `runs` times
    }


def hlo_matmuls(hlo_text: str, per: float = 1.0) -> list[Matmul]:
    """The matrix products of a compiled program read off its optimised HLO (:func:`hlo_stats`):
    one :class:`Matmul` ``[m, k] x [k, n]`` per dot, ``count = batch * runs / per`` (``per``: the
    calls the program makes, e.g. U updates). For agents without an analytic count (``mbac``)."""
    out = []
    for i, d in enumerate(hlo_stats(hlo_text)["dot_shapes"]):
        count = d["batch"] * d["runs"] / per
        if count > 0 and d["m"] * d["k"] * d["n"] > 0:
            out.append(Matmul("hlo", "hlo", f"dot{i}", "hlo", d["m"], d["k"], d["n"], count))
    return out
