"""Networks against numpy forward passes; inverting gradients at, inside and past the bounds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference as ref
from dmlac_jax.networks import (
    MLP, Policy, ScalarStateActionNet, TransitionModel, ValueNet, invert_gradients, make_networks)

S, A, B = 3, 2, 5
LOW, HIGH = np.array([-2.0, -1.0], np.float32), np.array([2.0, 1.0], np.float32)


def _inputs(seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(B, S)).astype(np.float32), rng.normal(size=(B, A)).astype(np.float32)


def test_mlp_matches_numpy_and_has_requested_widths():
    s, _ = _inputs()
    net = MLP((7, 4), 3)
    params = net.init(jax.random.PRNGKey(0), s)
    shapes = [params["params"][f"Dense_{i}"]["kernel"].shape for i in range(3)]
    assert shapes == [(S, 7), (7, 4), (4, 3)]
    np.testing.assert_allclose(net.apply(params, s), ref.mlp([params["params"][f"Dense_{i}"] for i in range(3)], s),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("embedding", [True, False])
def test_state_action_nets_match_numpy(embedding):
    s, a = _inputs(1)
    q = ScalarStateActionNet(embed_dim=6, hidden=(5,), embedding=embedding)
    params = q.init(jax.random.PRNGKey(1), s, a)
    out = q.apply(params, s, a)
    assert out.shape == (B,)
    np.testing.assert_allclose(out, ref.scalar_sa(params, s, a, embedding), rtol=1e-5, atol=1e-6)
    if embedding:  # section 5.2: state and action each get their own first layer of the same width
        net = params["params"]["net"]
        assert net["state_embed"]["kernel"].shape == (S, 6)
        assert net["action_embed"]["kernel"].shape == (A, 6)
        assert net["Dense_0"]["kernel"].shape == (12, 5)


@pytest.mark.parametrize("predict_delta", [False, True])
def test_transition_model_predicts_next_state(predict_delta):
    s, a = _inputs(2)
    m = TransitionModel(S, embed_dim=6, hidden=(5,), predict_delta=predict_delta)
    params = m.init(jax.random.PRNGKey(2), s, a)
    np.testing.assert_allclose(m.apply(params, s, a), ref.transition(params, s, a, True, predict_delta),
                               rtol=1e-5, atol=1e-5)


def test_value_and_policy_shapes_and_numpy():
    s, _ = _inputs(3)
    v = ValueNet((6, 4))
    pv = v.init(jax.random.PRNGKey(3), s)
    np.testing.assert_allclose(v.apply(pv, s), ref.value(pv, s), rtol=1e-5, atol=1e-6)
    pol = Policy((6, 4), tuple(LOW), tuple(HIGH), "tanh")
    pp = pol.init(jax.random.PRNGKey(4), s)
    out = pol.apply(pp, s * 100)  # saturating inputs stay inside the box
    assert out.shape == (B, A)
    assert np.all(out >= LOW) and np.all(out <= HIGH)
    np.testing.assert_allclose(pol.apply(pp, s), ref.policy(pp, s, LOW, HIGH, "tanh"), rtol=1e-5, atol=1e-6)


def test_make_networks_thesis_sizes():
    nets = make_networks(3, [-2.0], [2.0])
    s, a = jnp.zeros(3), jnp.zeros(1)
    p = nets["policy"].init(jax.random.PRNGKey(0), s)["params"]["mlp"]
    assert [p[f"Dense_{i}"]["kernel"].shape for i in range(3)] == [(3, 256), (256, 128), (128, 1)]
    q = nets["q"].init(jax.random.PRNGKey(0), s, a)["params"]["net"]
    assert q["state_embed"]["kernel"].shape == (3, 128) and q["action_embed"]["kernel"].shape == (1, 128)
    assert q["Dense_0"]["kernel"].shape == (256, 128) and q["Dense_1"]["kernel"].shape == (128, 1)
    with pytest.raises(ValueError, match="bounding"):
        make_networks(3, [-1.0], [1.0], bounding="sigmoid")


# ------------------------------------------------------------------------- inverting gradients


def _cotangent_through_bound(a, g):
    """The gradient that reaches the pre-bound action when the loss has gradient ``g`` w.r.t. the output."""
    low, high = jnp.asarray(LOW), jnp.asarray(HIGH)
    return jax.grad(lambda x: jnp.sum(invert_gradients(x, low, high) * g))(jnp.asarray(a))


def test_invert_gradients_forward_is_identity():
    a = jnp.array([3.0, -5.0])
    np.testing.assert_array_equal(invert_gradients(a, jnp.asarray(LOW), jnp.asarray(HIGH)), a)


@pytest.mark.parametrize(
    "a, g, expected",
    [
        # past the upper bound, a descent step (-g) would raise a further: flipped
        ([2.5, 1.5], [-1.0, -3.0], [1.0, 3.0]),
        # past the upper bound, descent would lower a: unchanged
        ([2.5, 1.5], [1.0, 3.0], [1.0, 3.0]),
        # past the lower bound, descent would lower a further: flipped
        ([-2.5, -1.5], [2.0, 0.5], [-2.0, -0.5]),
        # past the lower bound, descent would raise a: unchanged
        ([-2.5, -1.5], [-2.0, -0.5], [-2.0, -0.5]),
        # exactly at the bounds: not past them, unchanged
        ([2.0, -1.0], [-1.0, 1.0], [-1.0, 1.0]),
        # inside: unchanged
        ([0.3, -0.2], [-4.0, 4.0], [-4.0, 4.0]),
        # mixed dimensions: only the offending one flips
        ([2.5, 0.0], [-1.0, -1.0], [1.0, -1.0]),
    ],
)
def test_invert_gradients_backward(a, g, expected):
    np.testing.assert_array_equal(_cotangent_through_bound(a, jnp.asarray(g)), np.asarray(expected))


def test_invert_gradients_bounds_get_no_gradient():
    grads = jax.grad(lambda lo, hi: jnp.sum(invert_gradients(jnp.array([3.0, -3.0]), lo, hi)), argnums=(0, 1))(
        jnp.asarray(LOW), jnp.asarray(HIGH))
    np.testing.assert_array_equal(grads[0], 0.0)
    np.testing.assert_array_equal(grads[1], 0.0)


def test_invert_gradients_pulls_policy_back_inside():
    """A critic preferring ever larger actions drives a bias-only policy up to the bound and then
    back down: descent on -a with inverting gradients oscillates around ``high``, never runs away."""
    low, high = jnp.array([-1.0]), jnp.array([1.0])
    loss = lambda b: -jnp.sum(invert_gradients(b, low, high))  # maximise a
    b = jnp.array([0.0])
    trajectory = []
    for _ in range(40):
        b = b - 0.1 * jax.grad(loss)(b)
        trajectory.append(float(b[0]))
    assert max(trajectory) <= 1.0 + 0.1 + 1e-6
    assert trajectory[-1] > 0.85


def test_bias_init_option():
    s = jnp.zeros(S)
    for bias_init, expected_std in (("zeros", 0.0), ("normal", 1.0)):
        nets = make_networks(S, LOW, HIGH, bias_init=bias_init)
        bias = nets["value"].init(jax.random.PRNGKey(0), s)["params"]["mlp"]["Dense_0"]["bias"]
        assert bias.shape == (256,)
        np.testing.assert_allclose(float(jnp.std(bias)), expected_std, atol=0.15)
    with pytest.raises(ValueError, match="bias_init"):
        make_networks(S, LOW, HIGH, bias_init="ones")


def test_elu_matches_numpy_value_and_derivative_including_extremes():
    from dmlac_jax.networks import elu

    x = np.array([-200.0, -30.0, -5.0, -1.0, -1e-3, -1e-8, 0.0, 1e-8, 1e-3, 0.7, 3.0, 90.0, 1e30], np.float32)
    xd = x.astype(np.float64)
    expected = np.where(xd > 0, xd, np.expm1(np.minimum(xd, 0.0)))
    np.testing.assert_allclose(np.asarray(elu(jnp.asarray(x))), expected, rtol=1e-6, atol=2e-7)
    # derivative: 1 for x > 0, exp(x) otherwise (1 at 0, as jax.nn.elu); finite everywhere
    grad = np.asarray(jax.vmap(jax.grad(elu))(jnp.asarray(x)))
    np.testing.assert_allclose(grad, np.where(xd > 0, 1.0, np.exp(np.minimum(xd, 0.0))), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(grad, np.asarray(jax.vmap(jax.grad(jax.nn.elu))(jnp.asarray(x))), rtol=1e-6, atol=1e-7)
    # second derivative (through the custom JVP): 0 for x > 0, exp(x) for x < 0
    xs = jnp.asarray([-2.0, -0.5, 0.5, 2.0], jnp.float32)
    np.testing.assert_allclose(np.asarray(jax.vmap(jax.grad(jax.grad(elu)))(xs)),
                               [np.exp(-2.0), np.exp(-0.5), 0.0, 0.0], rtol=1e-6)


@pytest.mark.parametrize("x_shape,kernel_shape", [((7, 3), (3, 5)), ((2, 7, 4), (4, 3)), ((6,), (6, 1))])
def test_dense_product_value_and_gradients_match_numpy(x_shape, kernel_shape):
    """The custom VJP's kernel gradient x^T g (leading dimensions flattened) and input gradient
    g W^T against float64 numpy, for a loss sum(c * (x @ W)) whose cotangent is c."""
    from dmlac_jax.networks import dense_product

    rng = np.random.default_rng(3)
    x = rng.normal(size=x_shape).astype(np.float32)
    w = rng.normal(size=kernel_shape).astype(np.float32)
    c = rng.normal(size=x_shape[:-1] + kernel_shape[1:]).astype(np.float32)
    out, (dx, dw) = jax.value_and_grad(lambda x, w: jnp.sum(c * dense_product(x, w)), argnums=(0, 1))(x, w)
    x64, w64, c64 = (v.astype(np.float64) for v in (x, w, c))
    np.testing.assert_allclose(out, np.sum(c64 * (x64 @ w64)), rtol=1e-5)
    np.testing.assert_allclose(dx, c64 @ w64.T, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(dw, x64.reshape(-1, kernel_shape[0]).T @ c64.reshape(-1, kernel_shape[1]),
                               rtol=1e-5, atol=1e-5)
    assert dw.shape == kernel_shape and dx.shape == x_shape


def test_dense_layers_use_dense_product_and_match_plain_autodiff():
    """Every dense layer goes through dense_dot_general: a network's parameter gradients (vmapped
    over seeds, as in training) equal those of the same network on nn.Dense's own product, and
    the second derivative (grad of grad) still works through the custom VJP."""
    from dmlac_jax import networks

    s, a = _inputs(4)
    net = TransitionModel(S, embed_dim=6, hidden=(5,))
    params = jax.vmap(lambda k: net.init(k, s, a))(jax.random.split(jax.random.PRNGKey(0), 2))
    loss = lambda p: jnp.sum(net.apply(p, s, a) ** 2)  # noqa: E731
    one = jax.tree.map(lambda x: x[0], params)
    # a new function each time: make_jaxpr caches traces by function
    primitives = lambda: [e.primitive.name for e in jax.make_jaxpr(lambda p: loss(p))(one).jaxpr.eqns]  # noqa: E731
    assert primitives().count("custom_vjp_call") == 4  # state and action embeddings, hidden, output
    grads = jax.jit(jax.vmap(jax.grad(loss)))(params)  # jitted: one compile, not one per eager op
    original = networks.dense_dot_general
    try:
        networks.dense_dot_general = jax.lax.dot_general  # what nn.Dense uses by default
        assert "custom_vjp_call" not in primitives()
        plain = jax.jit(jax.vmap(jax.grad(loss)))(params)  # a new function: traced afresh
    finally:
        networks.dense_dot_general = original
    for g, p in zip(jax.tree.leaves(grads), jax.tree.leaves(plain)):
        np.testing.assert_allclose(g, p, rtol=1e-5, atol=1e-6)
    # d/dx of (d/dW of sum(elu(x W)))
    w = jnp.asarray(np.random.default_rng(5).normal(size=(S, 4)), jnp.float32)
    f = lambda x, w: jnp.sum(networks.elu(networks.dense_product(x, w)))  # noqa: E731
    g_of_g = jax.jit(jax.grad(lambda x: jnp.sum(jax.grad(f, argnums=1)(x, w) ** 2)))(jnp.asarray(s))
    h = lambda x, w: jnp.sum(networks.elu(x @ w))  # noqa: E731
    np.testing.assert_allclose(g_of_g, jax.jit(jax.grad(lambda x: jnp.sum(jax.grad(h, argnums=1)(x, w) ** 2)))(
        jnp.asarray(s)), rtol=1e-5, atol=1e-5)


def test_dense_dot_general_rejects_other_products():
    from dmlac_jax.networks import dense_dot_general

    x, w = jnp.ones((4, 3)), jnp.ones((4, 5))
    with pytest.raises(ValueError, match="dense_dot_general serves"):
        dense_dot_general(x, w, (((0,), (0,)), ((), ())))
    with pytest.raises(ValueError, match="precision"):
        dense_dot_general(jnp.ones((4, 3)), jnp.ones((3, 5)), (((1,), (0,)), ((), ())),
                          precision=jax.lax.Precision.HIGHEST)
