"""SPLOCS (Neumann et al. 2013), lib/meshae/_splocs.py: optimisation steps, recovery of planted parts, API."""

from __future__ import annotations

import numpy as np
import pytest

import data_gen
from meshae import MeshError, geodesic
from meshae import _splocs as S


@pytest.fixture(scope="module")
def bumps():
    return data_gen.bumps(n_verts=600, n_frames=40, seed=0)


@pytest.fixture(scope="module")
def fitted(bumps):
    """Signed weights with K = 6 (one component per bump) and the reference's non-negative weights with K = 12
    (a bump moves both out and in, so non-negative weights need one component per sign)."""
    return {"signed": S.splocs(bumps.frames, bumps.rest, bumps.faces, 6, nonnegative=False),
            "nonnegative": S.splocs(bumps.frames, bumps.rest, bumps.faces, 12)}


def _mass_inside(model, parts):
    """(K, P): fraction of component k's norm mass sum_i ||C_k^i|| that lies inside part p."""
    norms = np.linalg.norm(model["components"], axis=2)
    return norms @ parts.T.astype(float) / norms.sum(axis=1, keepdims=True)


def _support_inside(model, parts):
    """(K, P): fraction of component k's support (||C_k^i|| > 1% of its max) that lies inside part p."""
    norms = np.linalg.norm(model["components"], axis=2)
    support = norms > 0.01 * norms.max(axis=1, keepdims=True)
    return support.astype(float) @ parts.T.astype(float) / support.sum(axis=1, keepdims=True)


# ------------------------------------------------------------------------------------------ the pieces

def test_project_weights_is_the_euclidean_projection():
    """Against brute force: the nearest point of a fine sampling of the constraint set {w >= 0, max w = 1}."""
    rng = np.random.default_rng(0)
    grid = np.linspace(0, 1, 101)
    a, b = np.meshgrid(grid, grid, indexing="ij")
    pts = [np.stack([np.ones_like(a), a, b], -1).reshape(-1, 3)]
    pts = np.concatenate([np.roll(pts[0], j, axis=1) for j in range(3)])      # w_j = 1, others in [0, 1]
    for _ in range(50):
        x = rng.normal(0.5, 1.0, 3)
        best = pts[np.argmin(((pts - x) ** 2).sum(1))]
        np.testing.assert_allclose(S.project_weights(x), best, atol=0.01)     # the grid's spacing
    # signed set {max |w| = 1}: clip to [-1, 1], the largest |entry| to its sign
    np.testing.assert_array_equal(S.project_weights(np.array([0.3, -2.0, 1.5, -0.2]), nonnegative=False),
                                  [0.3, -1.0, 1.0, -0.2])
    np.testing.assert_array_equal(S.project_weights(np.array([-3.0, -1.0])), [0.0, 1.0])   # 13 < 17 away
    # and the signed set against brute force: the union over j and s = +-1 of {w_j = s, |w_i| <= 1}
    grid = np.linspace(-1, 1, 201)
    a, b = (g.ravel() for g in np.meshgrid(grid, grid, indexing="ij"))
    face = np.stack([np.ones_like(a), a, b], -1)
    pts = np.concatenate([np.roll(sign * face, j, axis=1) for j in range(3) for sign in (1.0, -1.0)])
    for _ in range(50):
        x = rng.normal(0.0, 1.0, 3)
        best = pts[np.argmin(((pts - x) ** 2).sum(1))]
        np.testing.assert_allclose(S.project_weights(x, nonnegative=False), best, atol=0.01)
    np.testing.assert_array_equal(S.project_weights(np.array([-0.8, 0.3]), nonnegative=False), [-1.0, 0.3])


def test_prox_group_l1_is_the_proximal_map():
    """prox minimises beta lam ||z|| + 1/2 ||z - x||^2 per group: compare with a brute-force radial search."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 5, 3))
    lam = rng.uniform(0, 2, size=(2, 5))
    z = S.prox_group_l1(x, lam, 0.7)
    t = np.linspace(0, 1, 100001)          # the minimiser lies on the segment from 0 to x
    for k in range(2):
        for i in range(5):
            nx = np.linalg.norm(x[k, i])
            f = 0.7 * lam[k, i] * t * nx + 0.5 * ((1 - t) * nx) ** 2
            np.testing.assert_allclose(np.linalg.norm(z[k, i]), t[np.argmin(f)] * nx, atol=2e-5 * nx)
    np.testing.assert_array_equal(S.prox_group_l1(np.zeros((1, 2, 3)), np.ones((1, 2)), 1.0), 0.0)


def test_weight_step_is_an_exact_block_minimiser():
    """After a sweep, no column can be improved: it is the projection of its own unconstrained optimum."""
    rng = np.random.default_rng(2)
    X = rng.normal(size=(20, 30, 3))
    C = rng.normal(size=(4, 30, 3))
    W = S.update_weights(X, S.project_weights(rng.uniform(size=(20, 4))), C)
    R = X - np.tensordot(W, C, axes=(1, 0))
    # the last column was updated with every other column final, so it is an exact fixed point
    ck = C[3].ravel()
    opt = W[:, 3] + R.reshape(20, -1) @ ck / (ck @ ck)
    np.testing.assert_allclose(W[:, 3], S.project_weights(opt), atol=1e-12)
    assert not np.allclose(W[:, 3], np.clip(opt, 0, 1))            # the constraint is active
    # one more sweep from a block minimiser of the last column cannot raise the data term
    lam = np.zeros((4, 30))
    assert sum(S.objective(X, S.update_weights(X, W, C), C, lam)) <= sum(S.objective(X, W, C, lam)) + 1e-9


def test_admm_converges_to_the_group_lasso_optimum():
    """With many iterations the C step solves min 1/2||X - W C||^2 + sum lam ||C_k^i||: the optimality
    condition of the group lasso is the proximal-gradient fixed point C = prox_{t Omega}(C - t grad)."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(15, 25, 3))
    W = rng.uniform(size=(15, 4))
    lam = rng.uniform(0, 3, size=(4, 25))
    C, _ = S.update_components(X, W, np.zeros((4, 25, 3)), lam, np.zeros((4, 25, 3)), 10.0, 3000)
    grad = -np.tensordot(W, X - np.tensordot(W, C, axes=(1, 0)), axes=(0, 0))
    step = 1.0 / np.linalg.eigvalsh(W.T @ W).max()
    np.testing.assert_allclose(S.prox_group_l1(C - step * grad, lam, step), C, atol=1e-8)
    assert (np.linalg.norm(C, axis=2) == 0).any()     # the penalty really zeroes groups


# ------------------------------------------------------------------------------------------ the method

def test_objective_decreases_monotonically(fitted, bumps):
    for model in fitted.values():
        E = model["objective"]
        assert len(E) == 11
        assert np.all(np.diff(E) <= 0)
        assert E[-1] < 0.6 * E[0]                 # and it really optimises (measured 0.53 and 0.18)
        np.testing.assert_allclose(E, model["data_term"] + model["penalty_term"])
    # the last value is the objective of what is returned, recomputed here from the returned arrays
    model = fitted["signed"]
    D = (bumps.frames - bumps.rest) * model["scale"]
    C = model["components"] * model["scale"]
    R = D - np.einsum("nk,kvc->nvc", model["weights"], C)
    E = 0.5 * np.sum(R ** 2) + np.sum(2.0 * model["support"] * np.linalg.norm(C, axis=2))
    np.testing.assert_allclose(model["objective"][-1], E, rtol=1e-12)


def test_safeguard_keeps_the_objective_monotone_where_admm_overshoots():
    """A small rho and 2 ADMM iterations: the first ADMM results raise E (the prox of a barely constrained
    least-squares step zeroes too much) and are rejected; later ones, with the dual U warmed up, are accepted."""
    seq = data_gen.bumps(n_verts=300, n_frames=20, seed=4)
    model = S.splocs(seq.frames, seq.rest, seq.faces, 8, n_admm=2, n_iter=8, rho=0.1)
    assert model["rejected"][0] and not model["rejected"][-1]      # measured: 3 rejected, then 5 accepted
    assert np.all(np.diff(model["objective"]) <= 0)
    assert model["objective"][-1] < 0.5 * model["objective"][0]
    accepted = np.flatnonzero(~model["rejected"]) + 1
    assert np.all(model["objective"][accepted] < model["objective"][accepted - 1])


def test_finds_the_planted_bumps_one_component_each(fitted, bumps):
    """Signed weights, K = 6: components and bumps match one to one, each component inside its bump."""
    parts = np.array(list(bumps.parts.values()))
    mass = _mass_inside(fitted["signed"], parts)
    match = mass.argmax(axis=0)                     # the best component for each part
    assert len(set(match)) == len(parts)            # distinct components
    assert mass.max(axis=0).min() > 0.99            # measured: 1.000 (>= 0.9999)
    assert _support_inside(fitted["signed"], parts)[match, np.arange(len(parts))].min() > 0.95
    # the centre of each matched component lies in its bump
    assert all(parts[p, fitted["signed"]["centres"][k]] for p, k in enumerate(match))


def test_finds_the_planted_bumps_nonnegative(fitted, bumps):
    """The reference's non-negative weights, K = 12: every bump is found by a component lying inside it."""
    parts = np.array(list(bumps.parts.values()))
    mass = _mass_inside(fitted["nonnegative"], parts)
    match = mass.argmax(axis=0)
    assert len(set(match)) == len(parts)
    assert mass.max(axis=0).min() > 0.95            # measured: 0.98 (seed 0), 1.00 (seeds 1, 2)
    # the 1% support reaches a little further (measured: 0.78 of its vertices inside for the worst bump)
    assert _support_inside(fitted["nonnegative"], parts)[match, np.arange(len(parts))].min() > 0.7
    assert np.bincount(mass.argmax(axis=1), minlength=len(parts)).min() >= 1


def test_weights_satisfy_the_constraint(fitted):
    W = fitted["nonnegative"]["weights"]
    assert (W >= 0).all() and (W <= 1).all()
    np.testing.assert_array_equal(W.max(axis=0), 1.0)
    W = fitted["signed"]["weights"]
    np.testing.assert_array_equal(np.abs(W).max(axis=0), 1.0)


def test_training_reconstruction_improves_with_k(bumps):
    errors = []
    for K in (1, 2, 4, 6):
        model = S.splocs(bumps.frames, bumps.rest, bumps.faces, K, nonnegative=False, n_iter=5)
        errors.append(np.sqrt(np.mean((S.splocs_combine(model, model["weights"]) - bumps.frames) ** 2)))
    assert np.all(np.diff(errors) < 0), errors
    assert errors[-1] < 0.01 * errors[0]


def test_projection_of_unseen_frames(fitted, bumps):
    """Other frames of the same bumps (seed 0 geometry, new amplitudes) are reconstructed almost exactly."""
    longer = data_gen.bumps(n_verts=600, n_frames=80, seed=0)
    np.testing.assert_array_equal(longer.rest, bumps.rest)            # same mesh and bumps ...
    np.testing.assert_array_equal(longer.frames[:40], bumps.frames)   # ... and the training frames first
    new = longer.frames[40:]
    model = fitted["signed"]
    scale = np.abs(new - bumps.rest).max()
    err = np.abs(S.splocs_project(model, new) - new).max()
    assert err < 0.01 * scale, (err, scale)             # measured: 0.0027 of the largest displacement
    # least squares beats the training constraint: projecting the training frames is at least as good
    train_fit = np.sum((S.splocs_combine(model, model["weights"]) - bumps.frames) ** 2)
    assert np.sum((S.splocs_project(model, bumps.frames) - bumps.frames) ** 2) <= train_fit + 1e-12
    # a frame equal to rest + a combination of the components is reproduced exactly
    W = np.random.default_rng(5).normal(size=(3, 6))
    np.testing.assert_allclose(S.splocs_project(model, S.splocs_combine(model, W)),
                               S.splocs_combine(model, W), atol=1e-12)


def test_rest_defaults_to_the_first_frame(bumps):
    a = S.splocs(bumps.frames, None, bumps.faces, 3, n_iter=2)
    b = S.splocs(bumps.frames, bumps.frames[0], bumps.faces, 3, n_iter=2)
    np.testing.assert_array_equal(a["components"], b["components"])
    np.testing.assert_array_equal(a["rest"], bumps.frames[0])


def test_recentre_modes():
    """On a small articulated body the argmax of some components moves (on the bumps it never does)."""
    seq = data_gen.articulated(n_verts=500, n_frames=20, seed=0)
    run = {mode: S.splocs(seq.frames, None, seq.faces, 8, n_iter=4, recentre=mode) for mode in S.RECENTRE}
    init = S.splocs(seq.frames, None, seq.faces, 8, n_iter=0)
    np.testing.assert_array_equal(run["fixed"]["centres"], init["centres"])
    assert run["safeguarded"]["centre_moves_rejected"].sum() >= 1          # measured: 1 refused move
    assert run["reference"]["centre_moves_rejected"].sum() == 0
    assert not np.array_equal(run["reference"]["centres"], init["centres"])
    for mode in ("safeguarded", "fixed"):
        assert np.all(np.diff(run[mode]["objective"]) <= 0)
    with pytest.raises(ValueError, match="recentre"):
        S.splocs(seq.frames, None, seq.faces, 4, recentre="sometimes")


def test_safeguarded_recentring_moves_a_centre_exactly_when_its_penalty_does_not_rise():
    """Each outer step, rebuilt from the run one step shorter (runs are deterministic prefixes of each other):
    a component whose argmax ||C_k^i|| left its centre moves there iff sum_i phi(d(i, new)) ||C_k^i|| is at most
    the same sum around the old centre (phi on geodesics of the rest shape scaled into the unit cube)."""
    seq = data_gen.articulated(n_verts=500, n_frames=20, seed=0)
    rest, K = seq.frames[0], 8
    unit = np.ptp(rest, axis=0).max()
    runs = [S.splocs(seq.frames, None, seq.faces, K, n_iter=n) for n in range(4)]
    accepted = refused = 0
    for before, after in zip(runs, runs[1:]):
        norms = np.linalg.norm(before["components"] * before["scale"], axis=-1)   # C as the step saw it
        candidates = norms.argmax(axis=1)
        for k in range(K):
            old = before["centres"][k]
            if candidates[k] == old:
                assert after["centres"][k] == old
                continue
            phi = S.support_penalty(geodesic.from_sources(rest, seq.faces, [candidates[k]])[0] / unit, 0.1, 0.7)
            moves = np.sum(phi * norms[k]) <= np.sum(before["support"][k] * norms[k])
            assert after["centres"][k] == (candidates[k] if moves else old), k
            accepted, refused = accepted + moves, refused + (not moves)
        assert after["centre_moves_rejected"][-1] == np.sum(
            [after["centres"][k] != candidates[k] != before["centres"][k] for k in range(K)])
    assert accepted >= 1 and refused >= 1          # both branches of the rule were exercised


def test_deterministic(bumps):
    """SPLOCS has no randomness (a greedy start, deterministic updates): two runs agree bit for bit."""
    a = S.splocs(bumps.frames, bumps.rest, bumps.faces, 4, n_iter=3)
    b = S.splocs(bumps.frames, bumps.rest, bumps.faces, 4, n_iter=3)
    for key in ("components", "weights", "centres", "objective", "support"):
        np.testing.assert_array_equal(a[key], b[key])


def test_bad_input(bumps):
    for K in (0, -1, bumps.n_verts + 1, 2.5, True):
        with pytest.raises(ValueError, match="n_components"):
            S.splocs(bumps.frames, bumps.rest, bumps.faces, K)
    with pytest.raises(MeshError, match="no deformation"):
        S.splocs(np.repeat(bumps.rest[None], 3, 0), bumps.rest, bumps.faces, 2)
    bad = bumps.frames.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        S.splocs(bad, bumps.rest, bumps.faces, 2)
    with pytest.raises(MeshError, match="rest"):
        S.splocs(bumps.frames, bumps.rest[:-1], bumps.faces, 2)
    model = S.splocs(bumps.frames, bumps.rest, bumps.faces, 2, n_iter=1)
    with pytest.raises(MeshError, match="frames must be"):
        S.splocs_project(model, bumps.frames[:, :-1])
