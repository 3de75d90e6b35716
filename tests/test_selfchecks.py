"""The notebooks' library comparisons can fail: each runs the library in float64 (``selfcheck.float64``) against a
float64 formula at :func:`assert_matches_library`'s default tolerances, as notebooks 04-06 and 10 do. The correct
formula passes; each wrong variant (a transposed weight, a neighbour off by one, a dropped bias or tanh, a
forgotten lambda, a centre off by one, the solve in place of its adjoint) fails."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

import data_gen
from meshae import acap, control, conv, mesh, sparsity
from meshae import network as net
from meshae.course.selfcheck import assert_matches_library, float64

K = 3


@pytest.fixture(scope="module")
def bar():
    return data_gen.twisting_bar(n_verts=120, n_frames=4, seed=0)


@pytest.fixture(scope="module")
def op64(bar):
    with jax.enable_x64():
        return conv.neighbour_mean_operator(bar.faces, bar.n_verts)


def mean_matrix(faces, n, shift=0, by_max=False):
    """M = D^-1 A (float64); ``shift`` moves every neighbour index by that much (mod V), ``by_max`` divides by
    the largest degree."""
    A = mesh.adjacency(faces, n).tocoo()
    A = sp.csr_matrix((A.data, (A.row, (A.col + shift) % n)), shape=(n, n))
    degree = np.asarray(A.sum(axis=1)).ravel()
    return sp.diags(1.0 / (np.full(n, degree.max()) if by_max else degree)) @ A


def eq1(M, p, x, transpose=False, bias=True):
    wp, wn, b = (np.asarray(p[k], np.float64) for k in ("w_point", "w_neighbour", "b"))
    wp = wp if transpose else wp.T
    mean = np.stack([M @ xb for xb in np.asarray(x, np.float64)])
    return x @ wp + mean @ wn.T + (b if bias else 0.0)


def expect_fail(mine, library, *args, **kwargs):
    with pytest.raises(AssertionError):
        assert_matches_library(mine, library, *args, **kwargs)


def test_the_convolution_comparison_catches_a_wrong_layer(bar, op64):
    key = jax.random.PRNGKey(0)
    p = conv.init_conv(key, 9, 9, std=0.5)
    p["b"] = jnp.linspace(-1.0, 1.0, 9)
    x = np.asarray(jax.random.normal(jax.random.fold_in(key, 1), (2, bar.n_verts, 9)), np.float64)
    library = float64(lambda p, x: conv.conv(p, op64, x))
    M = mean_matrix(bar.faces, bar.n_verts)
    assert_matches_library(lambda p, x: eq1(M, p, x), library, p, x)
    expect_fail(lambda p, x: eq1(M, p, x, transpose=True), library, p, x)
    expect_fail(lambda p, x: eq1(mean_matrix(bar.faces, bar.n_verts, shift=1), p, x), library, p, x)
    expect_fail(lambda p, x: eq1(mean_matrix(bar.faces, bar.n_verts, by_max=True), p, x), library, p, x)
    expect_fail(lambda p, x: eq1(M, p, x, bias=False), library, p, x)
    # the float32 library misses the float64 formula by rounding alone, which these tolerances do not cover: so
    # the comparison needs float64, and a float32 tolerance wide enough to pass it is what hid wrong variants
    expect_fail(lambda p, x: eq1(M, p, x), lambda p, x: np.asarray(conv.conv(p, conv.neighbour_mean_operator(
        bar.faces, bar.n_verts), jnp.asarray(x, jnp.float32))), p, x)


def encode(M, params, X, tanh=True):
    layer = params["conv"][0]
    x = np.tanh(eq1(M, layer, X)) if tanh else eq1(M, layer, X)
    return x.reshape(len(x), -1) @ np.asarray(params["C"], np.float64).T


def decode(M, params, Z, tied=True):
    layer, b = params["conv"][0], params["dec_b"][0]
    C = np.asarray(params["C"], np.float64)
    y = (Z @ C).reshape(len(Z), -1, 9)
    # the decoder layer: the encoder's weights transposed, the same M, its own bias
    tied_layer = {"w_point": np.asarray(layer["w_point"]).T if tied else layer["w_point"],
                  "w_neighbour": np.asarray(layer["w_neighbour"]).T if tied else layer["w_neighbour"], "b": b}
    return np.tanh(eq1(M, tied_layer, y))


@pytest.fixture(scope="module")
def network_inputs(bar):
    params = net.init_params(jax.random.PRNGKey(0), bar.n_verts, K, 1, std=0.3)
    X = np.random.default_rng(0).uniform(-0.95, 0.95, (bar.n_frames, bar.n_verts, 9))
    lam = np.asarray(sparsity.support_weights(np.random.default_rng(1).random((bar.n_verts, bar.n_verts))))
    return params, X, (lam + lam.T) / 2


def test_the_network_comparisons_catch_a_missing_tanh_and_untied_weights(bar, op64, network_inputs):
    params, X, _ = network_inputs
    M = mean_matrix(bar.faces, bar.n_verts)
    Z = assert_matches_library(lambda p, o, X: encode(M, p, X), float64(net.encode_scaled), params, op64, X)
    expect_fail(lambda p, o, X: encode(M, p, X, tanh=False), float64(net.encode_scaled), params, op64, X)
    assert_matches_library(lambda p, o, Z: decode(M, p, Z), float64(net.decode_scaled), params, op64, Z)
    expect_fail(lambda p, o, Z: decode(M, p, Z, tied=False), float64(net.decode_scaled), params, op64, Z)


def omega(C, lam, offset=0, reduce=np.mean):
    C, lam = np.asarray(C, np.float64), np.asarray(lam, np.float64)
    norms = np.linalg.norm(C.reshape(len(C), lam.shape[0], -1), axis=2)
    centre = (np.argmax(norms, axis=1) + offset) % lam.shape[0]
    return float(reduce(np.sum(lam[centre] * norms, axis=1)))


def test_the_loss_and_omega_comparisons_catch_a_forgotten_lambda_and_a_centre_off_by_one(bar, op64,
                                                                                        network_inputs):
    params, X, lam = network_inputs
    M = mean_matrix(bar.faces, bar.n_verts)

    def loss(p, o, lam, X, lambda1=0.5, lambda2=0.5, theta=0.5, forget=False):
        Z = encode(M, p, X)
        rec = np.sum((decode(M, p, Z) - X) ** 2) / len(X)
        om, zp = omega(p["C"], lam), np.mean(np.maximum(np.abs(Z).max(axis=0) - theta, 0.0))
        return {"total": rec + (1.0 if forget else lambda1) * om + lambda2 * zp, "reconstruction": rec,
                "omega": om, "z_penalty": zp}

    library = float64(net.loss_terms)
    assert_matches_library(loss, library, params, op64, lam, X, theta=0.5)
    expect_fail(lambda *a, **k: loss(*a, **k, forget=True), library, params, op64, lam, X, theta=0.5)
    C = params["C"]
    assert_matches_library(omega, float64(sparsity.omega), C, lam)
    expect_fail(lambda C, lam: omega(C, lam, offset=1), float64(sparsity.omega), C, lam)
    expect_fail(lambda C, lam: omega(C, lam, reduce=np.sum), float64(sparsity.omega), C, lam)


def test_the_gradient_check_of_notebook_10_catches_the_solve_in_place_of_its_adjoint(bar):
    """Notebook 10's check: the directional derivative through b = M T and the solve against a central
    difference, within the difference's own truncation (seen at 2h) plus rounding."""
    solver = acap.reconstruction_solver(bar.rest, bar.faces)
    q = acap.features(bar.rest, bar.frames, bar.faces)[2]
    rng = np.random.default_rng(0)
    weights, direction = rng.normal(size=(bar.n_verts, 3)), rng.normal(size=q.shape)

    def central_difference(h):
        f = [np.sum(solver(q + s * h * direction)[0] * weights) for s in (1, -1)]
        return (f[0] - f[1]) / (2 * h)

    h = 1e-4
    fd, fd_2h = central_difference(h), central_difference(2 * h)
    rounding = 3 * bar.n_verts * np.finfo(np.float64).eps * float(np.sum(np.abs(solver(q)[0] * weights))) / h
    c = solver.solve(np.zeros((1, bar.n_verts, 3)))[0]

    def passes(back):
        with jax.enable_x64():
            _, pullback = jax.vjp(control.rhs_function(solver.geometry), jnp.asarray(q))
            grad = np.asarray(pullback(jnp.asarray(back(weights)))[0])
        return abs(float(np.sum(grad * direction)) - fd) <= abs(fd_2h - fd) + rounding

    assert passes(lambda w: solver.adjoint(w[None])[0])
    assert not passes(lambda w: solver.solve(w[None])[0] - c)          # S, not S^T
