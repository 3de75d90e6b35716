"""meshae.network: Eqs. 1-3 against a dense numpy reference, the training order against the plain one, the PCA
start, and the loss of Eq. 8 term by term."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerance import EPS32, MAX_DEGREE, sum_error

import data_gen
from meshae import acap, conv, geodesic, network
from meshae.course.selfcheck import network_tolerance


def dense_mean(faces, n_verts):
    """The 1-ring mean matrix M = D^-1 A by a loop over faces (independent of meshae.mesh/conv)."""
    rings = [set() for _ in range(n_verts)]
    for f in faces:
        for u in f:
            rings[u].update(int(v) for v in f if v != u)
    m = np.zeros((n_verts, n_verts))
    for i, ring in enumerate(rings):
        m[i, sorted(ring)] = 1.0 / len(ring)
    return m


def reference_network(params, M, X):
    """Eqs. 1-3 in float64 numpy with a dense M: returns (Z, X_hat)."""
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    x = np.asarray(X, np.float64)
    layers = p["conv"]
    for depth, layer in enumerate(layers):
        y = x @ layer["w_point"].T + np.einsum("ij,bjc->bic", M, x) @ layer["w_neighbour"].T + layer["b"]
        x = y if (len(layers) >= 2 and depth == len(layers) - 1) else np.tanh(y)
    f = x.reshape(len(x), -1)
    Z = f @ p["C"].T
    y = (Z @ p["C"]).reshape(x.shape)
    for layer, b in reversed(list(zip(layers, p["dec_b"]))):
        y = np.tanh(y @ layer["w_point"] + np.einsum("ij,bjc->bic", M, y) @ layer["w_neighbour"] + b)
    return Z, y


def scaled_features(seq):
    feats = acap.features(seq.rest, seq.frames, seq.faces)
    return np.asarray(acap.FeatureScaler().fit(feats).transform(feats), np.float32)


@pytest.fixture(scope="module")
def bar():
    return data_gen.twisting_bar(n_verts=150, n_frames=8)


def network_atol(params, Z):
    """:func:`meshae.course.selfcheck.network_tolerance` on the test bar (degrees at most MAX_DEGREE)."""
    return network_tolerance(params, Z, MAX_DEGREE)


@pytest.mark.parametrize("layers", [1, 2])
def test_network_matches_dense_reference(bar, layers):
    X = scaled_features(bar)
    params = network.init_params(jax.random.PRNGKey(1), bar.n_verts, 5, layers, std=0.3)
    params["dec_b"] = [jnp.linspace(-0.2, 0.3, 9) * (d + 1) for d in range(layers)]
    params["conv"][0]["b"] = jnp.linspace(0.1, -0.1, 9)
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    Z_ref, X_ref = reference_network(params, dense_mean(bar.faces, bar.n_verts), X)
    Z = network.encode_scaled(params, op, X)
    z_atol, x_atol = network_atol(params, Z_ref)
    np.testing.assert_allclose(Z, Z_ref, rtol=0, atol=z_atol)
    np.testing.assert_allclose(network.decode_scaled(params, op, jnp.asarray(Z_ref, jnp.float32)), X_ref, rtol=0,
                               atol=x_atol)


@pytest.mark.parametrize("layers", [1, 3])
def test_training_order_gives_the_same_loss_and_gradient(bar, layers):
    """training_terms (the input's mean precomputed, the decoder's first layer applied to C) equals loss_terms."""
    X = jnp.asarray(scaled_features(bar))
    params = network.init_params(jax.random.PRNGKey(3), bar.n_verts, 4, layers, std=0.3)
    params["dec_b"] = [jnp.full(9, 0.1 * (d + 1)) for d in range(layers)]
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    lam = jnp.asarray(np.clip((geodesic.distances(bar.rest, bar.faces) - 0.2) / 0.2, 0, 1))
    XX = network.stacked_input(op, X)
    plain = network.loss_terms(params, op, lam, X, theta=0.5)
    fast = network.training_terms(params, op, lam, X, XX, theta=0.5)
    # the two orders round differently: the squared errors are a sum of m = B V 9 non-negative terms (each order
    # within m eps of the exact sum), Omega is computed alike in both, the hinge is 1-Lipschitz in Z
    m = X.size
    z_atol = network_atol(params, network.encode_scaled(params, op, X))[0]
    for k in ("reconstruction", "total"):
        np.testing.assert_allclose(float(fast[k]), float(plain[k]), rtol=2 * m * EPS32, atol=2 * z_atol)
    np.testing.assert_allclose(float(fast["omega"]), float(plain["omega"]), rtol=0, atol=0)
    np.testing.assert_allclose(float(fast["z_penalty"]), float(plain["z_penalty"]), rtol=0, atol=2 * z_atol)
    g_plain = jax.grad(lambda p: network.loss_terms(p, op, lam, X, theta=0.5)["total"])(params)
    g_fast = jax.grad(lambda p: network.training_terms(p, op, lam, X, XX, theta=0.5)["total"])(params)
    for a, b in zip(jax.tree_util.tree_leaves(g_fast), jax.tree_util.tree_leaves(g_plain)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * float(jnp.abs(b).max()))


def test_pca_init_is_the_linear_solution(bar):
    """init="pca" starts where the network outputs tanh(P_K X), P_K the projector onto the K leading uncentred
    principal directions of the scaled training features (independent numpy SVD, dense network reference)."""
    X = scaled_features(bar)
    n, K, a = len(X), 3, network.PCA_INIT_SLOPE
    params = network.init_params_pca(jax.random.PRNGKey(0), X, K)
    _, X_hat = reference_network(params, dense_mean(bar.faces, bar.n_verts), X)
    F = np.tanh(a * np.asarray(X, np.float64)).reshape(n, -1)
    vt = np.linalg.svd(F, full_matrices=False)[2][:K]
    # exactly (float32 rounding only): the decoder's pre-activation is P_K F / a
    np.testing.assert_allclose(X_hat.reshape(n, -1), np.tanh(F @ vt.T @ vt / a), atol=2e-6)
    # and F / a = X to tanh's cubic term, (0.95 a)^2 / 3 relative: the network is PCA of X, squashed once
    A = np.asarray(X, np.float64).reshape(n, -1)
    vx = np.linalg.svd(A, full_matrices=False)[2][:K]
    pca = np.tanh(A @ vx.T @ vx)
    bound = 0.95 * (0.95 * a) ** 2 / 3
    assert np.abs(X_hat.reshape(n, -1) - pca).max() < bound
    assert np.abs(X_hat.reshape(n, -1) - np.tanh(A)).max() > 10 * bound     # K = 3 < N: the projection bites
    # more components than shapes: the first N rows are the basis (over a), the rest drawn like init_params
    many = np.asarray(network.init_params_pca(jax.random.PRNGKey(0), X, n + 4, std=0.02)["C"], np.float64)
    # float32 rows of norm 1 / a: each product sums 9 V terms of at most 1 / a^2 in all (Cauchy-Schwarz)
    np.testing.assert_allclose(many[:n] @ many[:n].T, np.eye(n) / a ** 2, rtol=0,
                               atol=sum_error(many.shape[1], 1 / a ** 2))
    assert 0.01 < many[n:].std() < 0.03


def test_last_encoder_layer_is_linear_only_with_two_layers(bar):
    """A wrong activation rule changes the codes: tanh bounds |f| by 1, a linear last layer does not."""
    X = 3.0 * scaled_features(bar)
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    for layers, bounded in [(1, True), (2, False)]:
        params = network.init_params(jax.random.PRNGKey(0), bar.n_verts, 2, layers, std=2.0)
        params["C"] = jnp.eye(2, 9 * bar.n_verts)          # z = the first two entries of f
        Z = np.asarray(network.encode_scaled(params, op, X))
        assert (np.abs(Z).max() <= 1.0) == bounded


def test_loss_terms_are_eq8(bar):
    X = scaled_features(bar)
    params = network.init_params(jax.random.PRNGKey(2), bar.n_verts, 3, 1, std=0.3)
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    d = geodesic.distances(bar.rest, bar.faces)
    lam = np.clip((d.astype(np.float64) - 0.2) / 0.2, 0, 1)                  # Eq. 5
    Z, X_hat = reference_network(params, dense_mean(bar.faces, bar.n_verts), X)
    rec = np.sum((X_hat - X) ** 2) / len(X)
    Cs = np.asarray(params["C"], np.float64).reshape(3, bar.n_verts, 9)
    norms = np.linalg.norm(Cs, axis=2)
    centres = norms.argmax(axis=1)                                           # Eq. 6
    om = np.mean([lam[:, c] @ n for c, n in zip(centres, norms)])            # Eq. 4
    zp = np.mean(np.maximum(np.abs(Z).max(axis=0) - 0.25, 0))                # hinge, theta = 0.25 so it bites
    assert zp > 0
    terms = network.loss_terms(params, op, jnp.asarray(lam, jnp.float32), X, theta=0.25, lambda1=0.3, lambda2=0.7)
    np.testing.assert_allclose(float(terms["reconstruction"]), rec, rtol=1e-5)
    np.testing.assert_allclose(float(terms["omega"]), om, rtol=1e-5)
    np.testing.assert_allclose(float(terms["z_penalty"]), zp, rtol=1e-4)
    np.testing.assert_allclose(float(terms["total"]), rec + 0.3 * om + 0.7 * zp, rtol=1e-5)


def test_decoded_spread_is_the_mean_deviation_across_shapes(bar):
    X = scaled_features(bar)
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    params = network.init_params(jax.random.PRNGKey(4), bar.n_verts, 4, 1, std=0.3)
    X_hat = np.asarray(network.decode_scaled(params, op, network.encode_scaled(params, op, jnp.asarray(X))),
                       np.float64)
    expected = X_hat.std(axis=0).mean() / X.astype(np.float64).std(axis=0).mean()     # over shapes, per entry
    assert network.decoded_spread(params, op, X) == pytest.approx(expected, rel=1e-5)
