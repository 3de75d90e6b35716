"""meshae.sparsity: Eqs. 4-7 against brute-force loops, numpy, finite differences and hand values."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerance import EPS32, sum_error

from meshae import MeshError, sparsity

K, V, MU = 4, 7, 3


def toy_lambda(n=V, seed=0):
    """A symmetric (V, V) Lambda with zero diagonal from random 'distances', including an inf pair."""
    rng = np.random.default_rng(seed)
    d = rng.random((n, n))
    d = (d + d.T) / 2
    np.fill_diagonal(d, 0)
    d[0, n - 1] = d[n - 1, 0] = np.inf
    return np.asarray(sparsity.support_weights(d), np.float64)


def toy_c(seed=1, zero_blocks=()):
    c = np.random.default_rng(seed).normal(size=(K, V, MU))
    for k, i in zero_blocks:
        c[k, i] = 0.0
    return c.reshape(K, V * MU)


def omega_loop(c, lam):
    """Eq. 4 and Eq. 6 literally, with Python loops and f = vec of a (V, mu) array, row by row."""
    total = 0.0
    for k in range(K):
        blocks = [c[k, i * MU:(i + 1) * MU] for i in range(V)]        # C_k^i
        norms = [np.sqrt(sum(x * x for x in b)) for b in blocks]
        centre = max(range(V), key=lambda i: norms[i])
        total += sum(lam[i, centre] * norms[i] for i in range(V))
    return total / K


def test_support_weights_piecewise_values():
    d = np.array([0.0, 0.1, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 1.0, np.inf])
    expect = np.array([0, 0, 0, 0.25, 0.5, 0.75, 1, 1, 1, 1])
    # float32: (d - d_min) / (d_max - d_min), three roundings of numbers <= 1
    np.testing.assert_allclose(sparsity.support_weights(d), expect, rtol=0, atol=3 * EPS32)
    np.testing.assert_allclose(sparsity.support_weights(d, d_min=0.1, d_max=0.5)[3], 0.375, rtol=0, atol=3 * EPS32)
    assert not np.isnan(np.asarray(sparsity.support_weights(np.full((3, 3), np.inf)))).any()
    with pytest.raises(ValueError):
        sparsity.support_weights(d, d_min=0.4, d_max=0.2)


def test_centres_match_numpy_argmax_of_vertex_blocks():
    c = toy_c()
    expect = np.argmax(np.linalg.norm(c.reshape(K, V, MU), axis=2), axis=1)
    got = np.asarray(sparsity.centres(jnp.asarray(c), V, MU))
    assert np.array_equal(got, expect)
    # the reshape convention: putting a large value in vertex 5's block of component 2 moves c_2 there
    c[2, 5 * MU + 1] = 100.0
    assert int(sparsity.centres(jnp.asarray(c), V, MU)[2]) == 5
    with pytest.raises(MeshError):
        sparsity.centres(jnp.asarray(c), V, MU + 1)


def test_centres_are_the_hosts_and_compiled_code_takes_them_as_an_argument():
    """Eq. 6 on the host: a traced C is refused with a message saying what to do; omega given the host's centres
    inside jax.jit is omega computed eagerly (the same centres, the same rows of Lambda); given other centres it
    is another number (the argument is used)."""
    c, lam = jnp.asarray(toy_c(seed=2), jnp.float32), jnp.asarray(toy_lambda(), jnp.float32)
    with pytest.raises(MeshError, match="pass them in"):
        jax.jit(lambda c: sparsity.centres(c, V, MU))(c)
    cent = sparsity.centres(c, V, MU)
    assert isinstance(cent, np.ndarray) and cent.dtype == np.int32
    jitted = jax.jit(sparsity.omega)
    # the same gather and the same sums, compiled or not: float32 rounding of V MU + V + K terms at most
    np.testing.assert_allclose(float(jitted(c, lam, cent)), float(sparsity.omega(c, lam)),
                               rtol=2 * sum_error(V * MU + V + K, 1.0))
    assert float(jitted(c, lam, (cent + 1) % V)) != pytest.approx(float(sparsity.omega(c, lam)), rel=1e-3)


def test_component_norms_match_numpy():
    c = toy_c(zero_blocks=[(0, 0)])
    np.testing.assert_allclose(sparsity.component_norms(jnp.asarray(c), V),
                               np.linalg.norm(c.reshape(K, V, MU), axis=2), rtol=sum_error(MU + 1, 1.0))


def test_omega_matches_a_brute_force_loop():
    lam = toy_lambda()
    for seed in range(3):
        c = toy_c(seed)
        # non-negative terms: V norms of MU squares each, weighted and summed, then K of those averaged
        np.testing.assert_allclose(float(sparsity.omega(jnp.asarray(c), jnp.asarray(lam))), omega_loop(c, lam),
                                   rtol=sum_error(V + MU + K + 2, 1.0))


def test_omega_by_hand():
    """One component, two vertices, mu = 1: centre at the larger entry, the other weighted by Lambda."""
    lam = np.array([[0.0, 0.5], [0.5, 0.0]])
    assert float(sparsity.omega(jnp.array([[3.0, -4.0]]), lam)) == pytest.approx(0.5 * 3.0)
    assert float(sparsity.omega(jnp.array([[3.0, -4.0], [0.0, 2.0]]), lam)) == pytest.approx((1.5 + 0.0) / 2)


def test_omega_gradient_matches_finite_differences():
    lam = toy_lambda()
    c = toy_c(seed=4)
    f32 = jax.jit(lambda c: sparsity.omega(c, lam))
    with jax.enable_x64(True):
        g = np.asarray(jax.grad(lambda c: sparsity.omega(c, jnp.asarray(lam)))(jnp.asarray(c)))
        eps = 1e-6
        fd = np.zeros_like(c)
        for idx in np.ndindex(c.shape):
            e = np.zeros_like(c)
            e[idx] = eps
            fd[idx] = (float(sparsity.omega(jnp.asarray(c + e), jnp.asarray(lam)))
                       - float(sparsity.omega(jnp.asarray(c - e), jnp.asarray(lam)))) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    # the gradient is the analytic one: Lambda_{i,c_k} C_k^i / ||C_k^i|| / K (the centre's block has Lambda 0)
    blocks = c.reshape(K, V, MU)
    norms = np.linalg.norm(blocks, axis=2)
    cent = norms.argmax(axis=1)
    analytic = lam[cent][:, :, None] * blocks / norms[:, :, None] / K
    np.testing.assert_allclose(g.reshape(K, V, MU), analytic, rtol=1e-10)
    assert np.isfinite(np.asarray(jax.grad(f32)(jnp.asarray(c, jnp.float32)))).all()


def test_omega_gradient_is_finite_with_zero_blocks():
    lam = toy_lambda()
    c = toy_c(seed=5, zero_blocks=[(0, 2), (1, 3), (3, 6)])
    g = np.asarray(jax.grad(lambda c: sparsity.omega(c, lam))(jnp.asarray(c, jnp.float32)))
    assert np.isfinite(g).all()
    blocks = g.reshape(K, V, MU)
    assert not blocks[0, 2].any() and not blocks[1, 3].any() and not blocks[3, 6].any()   # subgradient 0
    # a whole zero component: value 0, gradient 0, no NaN
    c0 = np.zeros((K, V * MU), np.float32)
    assert float(sparsity.omega(c0, lam)) == 0.0
    assert not np.asarray(jax.grad(lambda c: sparsity.omega(c, lam))(jnp.asarray(c0))).any()


def test_no_gradient_through_the_centre():
    """Moving the argmax does not show up in the gradient: d/dC of Lambda[c_k] is zero by construction."""
    lam = jnp.asarray(toy_lambda())
    c = jnp.asarray(toy_c(seed=6), jnp.float32)
    g_full = jax.grad(lambda c: sparsity.omega(c, lam))(c)
    cent = sparsity.centres(c, V, MU)
    fixed = jax.grad(lambda c: jnp.mean(jnp.sum(lam[cent] * sparsity.component_norms(c, V), axis=1)))(c)
    # the same few operations per entry (lam c / ||c||, the norm over MU channels) in two programs
    np.testing.assert_allclose(g_full, fixed, rtol=sum_error(MU + 3, 1.0))


def test_support_share_by_hand_and_against_a_loop():
    """Two vertices inside the support (Lambda < 1), one outside: the share of the squared norm inside."""
    lam = np.array([[0.0, 0.5, 1.0], [0.5, 0.0, 1.0], [1.0, 1.0, 0.0]])
    c = jnp.array([[3.0, 1.0, 2.0], [0.0, 0.0, 0.0], [0.0, 1.0, 4.0]])    # mu = 1; centres 0, (0), 2
    np.testing.assert_allclose(sparsity.support_share(c, lam), [10 / 14, 0.0, 16 / 17], rtol=sum_error(2 * 3 + 1, 1.0))
    lam = toy_lambda()
    for seed in range(3):
        c = toy_c(seed, zero_blocks=[(1, 2)])
        expect = []
        for k in range(K):
            sq = [float(np.sum(c[k, i * MU:(i + 1) * MU] ** 2)) for i in range(V)]
            centre = int(np.argmax(sq))
            expect.append(sum(s for i, s in enumerate(sq) if lam[i, centre] < 1) / sum(sq))
        # a ratio of two sums of at most V MU non-negative squares
        np.testing.assert_allclose(sparsity.support_share(jnp.asarray(c), lam), expect,
                                   rtol=sum_error(2 * V * MU + 1, 1.0))
    with pytest.raises(MeshError):
        sparsity.support_share(jnp.asarray(toy_c()), lam[:-1])


def test_z_penalty_values_by_hand():
    # N = 3 shapes, K = 2 components: max |Z| per component = 7 and 4
    z = jnp.array([[1.0, -4.0], [-7.0, 2.0], [3.0, 0.5]])
    assert float(sparsity.z_penalty(z)) == pytest.approx((2.0 + 0.0) / 2)
    assert float(sparsity.z_penalty(z, theta=3.0)) == pytest.approx((4.0 + 1.0) / 2)
    assert float(sparsity.z_penalty(z, theta=10.0)) == 0.0       # never negative (the printed Eq. 7 would be -4.5)


def test_z_penalty_gradient_is_zero_below_theta_and_one_over_k_above():
    z = jnp.array([[1.0, -4.0], [-7.0, 2.0], [3.0, 0.5]])
    g = np.asarray(jax.grad(sparsity.z_penalty)(z))
    expect = np.zeros((3, 2))
    expect[1, 0] = -0.5                                          # d/dZ of |Z| at -7, divided by K = 2
    np.testing.assert_allclose(g, expect)
    assert not np.asarray(jax.grad(sparsity.z_penalty)(0.9 * z / 7 * 5)).any()   # all below theta


def test_bad_shapes_are_mesh_errors():
    with pytest.raises(MeshError):
        sparsity.omega(jnp.zeros((K, V * MU + 1)), toy_lambda())
    with pytest.raises(MeshError):
        sparsity.omega(jnp.zeros((K, V * MU)), np.zeros((V, V + 1)))
    with pytest.raises(MeshError):
        sparsity.z_penalty(jnp.zeros(5))
