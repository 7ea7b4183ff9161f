"""Neural networks of DMLAC and DDPG (thesis sections 5.2 and 6.1).

All networks are flax ``linen`` modules applied to a single example or a batch:
the leading dimensions are free, the last one is the feature dimension.

- :class:`MLP` — ELU hidden layers, linear output (policy ``256 → 128`` and value ``256 → 128``).
- :class:`StateActionMLP` — a function of ``(s, a)``: Q, transition model ``M_T`` and reward model
  ``M_r``. With *state-action embedding* (section 5.2, Fig. 5.1) the state and the action are first
  processed by separate layers of the same width (``s → 128``, ``a → 128``), concatenated, then
  ``→ 128 → linear``; the plain option concatenates ``(s, a)`` at the input.
- :class:`Policy` — an MLP followed by a *bounding layer* for a box action space: ``"invert"``
  (inverting gradients, :func:`invert_gradients`) or ``"tanh"`` (squashing into the box) or
  ``"none"``.
"""

from __future__ import annotations

from functools import partial
from typing import Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

Activation = Callable[[jax.Array], jax.Array]


@jax.custom_jvp
def elu(x: jax.Array) -> jax.Array:
    """ELU (alpha = 1): ``x`` for ``x > 0``, ``exp(x) - 1`` otherwise; the derivative
    ``min(elu(x), 0) + 1`` (``1`` for ``x > 0``, ``exp(x)`` otherwise).

    The same function as ``jax.nn.elu`` to float32 rounding, cheaper forward and backward on CPU:
    ``exp`` is cheaper than ``expm1``, and the derivative is a function of the output alone, so the
    backward pass neither recomputes an exponential nor keeps the input."""
    return jnp.where(x > 0, x, jnp.exp(jnp.minimum(x, 0.0)) - 1.0)


@elu.defjvp
def _elu_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    y = elu(x)
    return y, dx * (jnp.minimum(y, 0.0) + 1.0)


@jax.custom_vjp
def dense_product(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """``x [..., I] @ kernel [I, O] -> [..., O]``, the product of every dense layer.

    The forward is ``lax.dot_general``. The custom VJP only changes how the kernel's gradient
    is computed: as one ``x^T g`` product ``[I, O]`` that contracts the flattened leading
    dimensions. JAX's own transpose rule gives ``g^T x``, an ``[O, I]`` product, then a
    transpose. Both are the same sums (up to float rounding). XLA:CPU keeps JAX's order under
    ``vmap`` and runs it slowly when ``I`` is narrow: the layers with a 3-wide input (the first
    layers of the policy and of V, the models' state embeddings), whose ``[O, 3]`` product has a
    3-wide minor dimension. The gradient of ``x`` is ``g kernel^T``, as in JAX. Timings are in
    docs/PERFORMANCE.md ("Kernel gradients as one x^T g product")."""
    return jax.lax.dot_general(x, kernel, (((x.ndim - 1,), (0,)), ((), ())))


def _dense_product_fwd(x, kernel):
    return dense_product(x, kernel), (x, kernel)


def _dense_product_bwd(residual, g):
    x, kernel = residual
    d_in, d_out = kernel.shape
    dx = jax.lax.dot_general(g, kernel, (((g.ndim - 1,), (1,)), ((), ())))
    dk = jax.lax.dot_general(x.reshape(-1, d_in), g.reshape(-1, d_out), (((0,), (0,)), ((), ())))
    return dx, dk


dense_product.defvjp(_dense_product_fwd, _dense_product_bwd)


def dense_dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
    """``nn.Dense``'s ``dot_general`` hook, routed to :func:`dense_product`. Only the product
    ``nn.Dense`` makes (last axis of ``lhs`` with axis 0 of a 2-D ``rhs``) at default precision
    is accepted."""
    (contract_l, contract_r), (batch_l, batch_r) = dimension_numbers
    if (tuple(contract_l), tuple(contract_r)) != ((lhs.ndim - 1,), (0,)) or batch_l or batch_r \
            or rhs.ndim != 2 or precision is not None or preferred_element_type is not None:
        raise ValueError("dense_dot_general serves nn.Dense's [..., I] x [I, O] product at default precision; "
                         f"got dimension_numbers={dimension_numbers}, precision={precision}")
    return dense_product(lhs, rhs)


ACTIVATIONS: dict[str, Activation] = {
    "elu": elu,
    "relu": nn.relu,
    "tanh": jnp.tanh,
    "silu": nn.silu,
}

BOUNDINGS = ("invert", "tanh", "none")

# Weights ~ N(0, 1/fan_in) (the original code's scheme); biases zero, or N(0, 1) as the original.
_kernel_init = nn.initializers.variance_scaling(1.0, "fan_in", "normal")
BIAS_INITS = {"zeros": nn.initializers.zeros, "normal": nn.initializers.normal(stddev=1.0)}


class MLP(nn.Module):
    """``x [..., d_in] -> [..., out_dim]``: hidden layers with ``activation``, a linear output."""

    hidden: Sequence[int]
    out_dim: int
    activation: str = "elu"
    bias_init: str = "zeros"
    layer_norm: bool = False  # LayerNorm between each hidden layer's product and its activation
    dropout: float = 0.0  # the rate of dropout on every hidden layer's output (0: none)

    @nn.compact
    def __call__(self, x: jax.Array, deterministic: bool = True) -> jax.Array:
        """``deterministic=False`` applies the dropout (its mask from the ``"dropout"`` rng)."""
        act = ACTIVATIONS[self.activation]
        dense = partial(nn.Dense, kernel_init=_kernel_init, bias_init=BIAS_INITS[self.bias_init],
                        dot_general=dense_dot_general)
        for width in self.hidden:
            x = dense(width)(x)
            x = act(nn.LayerNorm()(x) if self.layer_norm else x)
            if self.dropout:
                x = nn.Dropout(self.dropout, deterministic=deterministic)(x)
        return dense(self.out_dim)(x)


class StateActionMLP(nn.Module):
    """``(s [..., S], a [..., A]) -> [..., out_dim]`` with optional state-action embedding.

    ``embedding=True``: ``act(W_s s) ‖ act(W_a a)`` (each ``embed_dim`` wide) then ``hidden`` then linear.
    ``embedding=False``: ``s ‖ a`` then ``(embed_dim, *hidden)`` then linear — the same depth.
    ``layer_norm`` puts a LayerNorm before every hidden activation.
    """

    out_dim: int
    embed_dim: int = 128
    hidden: Sequence[int] = (128,)
    embedding: bool = True
    activation: str = "elu"
    bias_init: str = "zeros"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, state: jax.Array, action: jax.Array) -> jax.Array:
        dense = partial(nn.Dense, kernel_init=_kernel_init, bias_init=BIAS_INITS[self.bias_init],
                        dot_general=dense_dot_general)

        def act(x):
            return ACTIVATIONS[self.activation](nn.LayerNorm()(x) if self.layer_norm else x)

        if self.embedding:
            hs = act(dense(self.embed_dim, name="state_embed")(state))
            ha = act(dense(self.embed_dim, name="action_embed")(action))
            x = jnp.concatenate([hs, ha], axis=-1)
        else:
            x = jnp.concatenate([state, action], axis=-1)
            x = act(dense(self.embed_dim)(x))
        for width in self.hidden:
            x = act(dense(width)(x))
        return dense(self.out_dim)(x)


@jax.custom_vjp
def invert_gradients(action: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """Bounding layer of section 5.2: the identity forward.

    Backward, for a loss that is *minimised*: the cotangent ``g = dL/da`` is sign-flipped on the
    dimensions where ``a > high`` and a descent step (``-g``) would raise ``a`` further (``g < 0``),
    or ``a < low`` and it would lower ``a`` further (``g > 0``). At or inside the bounds the gradient
    passes unchanged. ``low``/``high`` receive zero gradient.
    """
    return action


def _invert_fwd(action, low, high):
    return action, (action, low, high)


def _invert_bwd(residual, g):
    action, low, high = residual
    pushes_up_past = (action > high) & (g < 0)
    pushes_down_past = (action < low) & (g > 0)
    g = jnp.where(pushes_up_past | pushes_down_past, -g, g)
    return g, jnp.zeros_like(low), jnp.zeros_like(high)


invert_gradients.defvjp(_invert_fwd, _invert_bwd)


class Policy(nn.Module):
    """Deterministic policy ``mu(s) [..., S] -> [..., A]`` for the box ``[low, high]``.

    ``bounding="invert"``: unbounded output with inverting gradients (the thesis; executed actions are
    clipped by the caller); ``"tanh"``: ``low + (tanh(y) + 1) (high - low) / 2``; ``"none"``: raw output.
    """

    hidden: Sequence[int]
    action_low: Sequence[float]
    action_high: Sequence[float]
    bounding: str = "invert"
    activation: str = "elu"
    bias_init: str = "zeros"

    @nn.compact
    def __call__(self, state: jax.Array) -> jax.Array:
        low = jnp.asarray(self.action_low, jnp.float32)
        high = jnp.asarray(self.action_high, jnp.float32)
        y = MLP(self.hidden, low.shape[0], self.activation, self.bias_init, name="mlp")(state)
        if self.bounding == "invert":
            return invert_gradients(y, low, high)
        if self.bounding == "tanh":
            return low + (jnp.tanh(y) + 1.0) * 0.5 * (high - low)
        if self.bounding == "none":
            return y
        raise ValueError(f"unknown policy bounding {self.bounding!r}; expected one of {BOUNDINGS}")


class GaussianPolicy(nn.Module):
    """``s [..., S] -> (mean [..., A], log_std [..., A])`` of a tanh-squashed Gaussian policy
    (:mod:`dmlac_jax.distributions`); ``log_std`` is squashed into ``log_std_bounds``."""

    hidden: Sequence[int]
    action_dim: int
    log_std_bounds: tuple[float, float] = (-5.0, 2.0)
    activation: str = "elu"
    bias_init: str = "zeros"

    @nn.compact
    def __call__(self, state: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = MLP(self.hidden, 2 * self.action_dim, self.activation, self.bias_init, name="mlp")(state)
        mean, raw = jnp.split(out, 2, axis=-1)
        lo, hi = self.log_std_bounds
        return mean, lo + 0.5 * (hi - lo) * (jnp.tanh(raw) + 1.0)


class CriticEnsemble(nn.Module):
    """``(s [..., S], a [..., A]) -> [num, ...]``: ``num`` independent Q networks, their parameters
    stacked on a leading axis and evaluated together in one vmapped call (never a loop)."""

    num: int = 2
    embed_dim: int = 128
    hidden: Sequence[int] = (128,)
    embedding: bool = True
    activation: str = "elu"
    bias_init: str = "zeros"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, state: jax.Array, action: jax.Array) -> jax.Array:
        members = nn.vmap(ScalarStateActionNet, variable_axes={"params": 0}, split_rngs={"params": True},
                          in_axes=None, out_axes=0, axis_size=self.num)
        return members(self.embed_dim, self.hidden, self.embedding, self.activation, self.bias_init,
                       self.layer_norm, name="members")(state, action)


class ValueEnsemble(nn.Module):
    """``s [..., S] -> [num, ...]``: ``num`` independent V networks evaluated in one vmapped call."""

    num: int = 2
    hidden: Sequence[int] = (256, 128)
    activation: str = "elu"
    bias_init: str = "zeros"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, state: jax.Array) -> jax.Array:
        members = nn.vmap(ValueNet, variable_axes={"params": 0}, split_rngs={"params": True},
                          in_axes=None, out_axes=0, axis_size=self.num)
        return members(self.hidden, self.activation, self.bias_init, self.layer_norm, name="members")(state)


class DynamicsNet(nn.Module):
    """One member of a model ensemble: ``(s_n [..., S], a_n [..., A]) -> (mean [..., D],
    log_var [..., D], continuation logit [...])`` for normalised inputs and ``D = S + 1``
    normalised targets (the state change and the reward). ``gaussian=False`` returns
    ``log_var = 0`` (a deterministic model); ``log_var`` is softly bounded into ``log_var_bounds``."""

    obs_dim: int
    hidden: Sequence[int] = (200, 200, 200)
    activation: str = "silu"
    layer_norm: bool = True
    gaussian: bool = True
    log_var_bounds: tuple[float, float] = (-10.0, 0.5)
    dropout: float = 0.0  # on every hidden layer while the model is fitted (``deterministic=False``)

    @nn.compact
    def __call__(self, state: jax.Array, action: jax.Array,
                 deterministic: bool = True) -> tuple[jax.Array, jax.Array, jax.Array]:
        d = self.obs_dim + 1
        width = 2 * d + 1 if self.gaussian else d + 1
        out = MLP(self.hidden, width, self.activation, "zeros", self.layer_norm, self.dropout, name="mlp")(
            jnp.concatenate([state, action], axis=-1), deterministic)
        mean, logit = out[..., :d], out[..., -1]
        if not self.gaussian:
            return mean, jnp.zeros_like(mean), logit
        lo, hi = self.log_var_bounds
        raw = out[..., d:2 * d]
        log_var = hi - nn.softplus(hi - raw)
        return mean, lo + nn.softplus(log_var - lo), logit


class TransitionModel(nn.Module):
    """``M_T(s, a) [..., S]``: the predicted next state (eq. 2.25).

    With ``predict_delta`` the network's output is the change ``s' - s`` and ``s`` is added back, so
    callers always receive the next state.
    """

    obs_dim: int
    embed_dim: int = 128
    hidden: Sequence[int] = (128,)
    embedding: bool = True
    activation: str = "elu"
    predict_delta: bool = False
    bias_init: str = "zeros"

    @nn.compact
    def __call__(self, state: jax.Array, action: jax.Array) -> jax.Array:
        out = StateActionMLP(
            self.obs_dim, self.embed_dim, self.hidden, self.embedding, self.activation, self.bias_init,
            name="net")(state, action)
        return state + out if self.predict_delta else out


class ScalarStateActionNet(nn.Module):
    """``f(s, a) [...]``: a scalar function of state and action (Q, or the reward model ``M_r``)."""

    embed_dim: int = 128
    hidden: Sequence[int] = (128,)
    embedding: bool = True
    activation: str = "elu"
    bias_init: str = "zeros"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, state: jax.Array, action: jax.Array) -> jax.Array:
        return StateActionMLP(
            1, self.embed_dim, self.hidden, self.embedding, self.activation, self.bias_init, self.layer_norm,
            name="net")(state, action)[..., 0]


class ValueNet(nn.Module):
    """``V(s) [...]``: the state-value function."""

    hidden: Sequence[int] = (256, 128)
    activation: str = "elu"
    bias_init: str = "zeros"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, state: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1, self.activation, self.bias_init, self.layer_norm, name="mlp")(state)[..., 0]


class NetworkSizes(NamedTuple):
    """Layer widths (section 6.1 defaults)."""

    policy_hidden: tuple[int, ...] = (256, 128)
    value_hidden: tuple[int, ...] = (256, 128)
    embed_dim: int = 128
    sa_hidden: tuple[int, ...] = (128,)


def make_networks(
    obs_dim: int,
    action_low: np.ndarray,
    action_high: np.ndarray,
    sizes: NetworkSizes = NetworkSizes(),
    *,
    embedding: bool = True,
    activation: str = "elu",
    policy_activation: str | None = None,
    bounding: str = "invert",
    predict_delta: bool = False,
    bias_init: str = "zeros",
) -> dict[str, nn.Module]:
    """The modules of both agents, keyed ``policy``, ``value``, ``q``, ``transition``, ``reward``."""
    low = tuple(float(x) for x in np.asarray(action_low).reshape(-1))
    high = tuple(float(x) for x in np.asarray(action_high).reshape(-1))
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; expected one of {sorted(ACTIVATIONS)}")
    if bounding not in BOUNDINGS:
        raise ValueError(f"unknown policy bounding {bounding!r}; expected one of {BOUNDINGS}")
    if bias_init not in BIAS_INITS:
        raise ValueError(f"unknown bias_init {bias_init!r}; expected one of {sorted(BIAS_INITS)}")
    sa = dict(embed_dim=sizes.embed_dim, hidden=tuple(sizes.sa_hidden), embedding=embedding,
              activation=activation, bias_init=bias_init)
    return {
        "policy": Policy(tuple(sizes.policy_hidden), low, high, bounding,
                         policy_activation or activation, bias_init),
        "value": ValueNet(tuple(sizes.value_hidden), activation, bias_init),
        "q": ScalarStateActionNet(**sa),
        "transition": TransitionModel(obs_dim, predict_delta=predict_delta, **sa),
        "reward": ScalarStateActionNet(**sa),
    }
