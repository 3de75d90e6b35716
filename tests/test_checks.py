"""meshae.course.checks: every exercise check passes on the library's reference and fails on a wrong implementation.

The same checks grade students (each notebook's graded test cell, scored by ``nbgrader autograde``); these tests
prove that they accept correct code, that each of them can reject wrong code, and that the feedback says why.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components

from meshae import acap, conv, mesh, sparsity
from meshae import network as net
from meshae.course import checks

# --- deliberately wrong implementations, each with the notebook's signature --------------------------------


def _dg_uniform(rest, frames, faces, normal_weight=1.0, **_):
    return acap.deformation_gradients(rest, frames, faces, weights="uniform", normal_weight=normal_weight)


def _dg_ignores_normal_weight(rest, frames, faces, normal_weight=1.0, **_):
    return acap.deformation_gradients(rest, frames, faces)


def _dg_transposed(rest, frames, faces, normal_weight=1.0, **_):
    return np.swapaxes(acap.deformation_gradients(rest, frames, faces, normal_weight=normal_weight), -1, -2)


def _dg_ignores_deformed_length(rest, frames, faces, normal_weight=1.0, deformed_length=True):
    return acap.deformation_gradients(rest, frames, faces, normal_weight=normal_weight)   # always the deformed length


def _dg_frames_only_stacked(rest, frames, faces, normal_weight=1.0, deformed_length=True):
    T = acap.deformation_gradients(rest, frames, faces, normal_weight=normal_weight)
    return T[0] if np.ndim(frames) == 2 else T                  # (V, 3, 3) for one frame


def _polar_no_det_fix(T):
    U, sigma, Vt = np.linalg.svd(T)
    return U @ Vt, np.swapaxes(Vt, -1, -2) @ (sigma[..., :, None] * Vt)


def _polar_flat_only(T):
    return acap.polar(np.reshape(T, (-1, 3, 3)))


def _propagate_never_sequence(w, theta, free, graph, root=0, sequence=True):
    return acap.propagate(w, theta, free, graph, root=root, sequence=False)


def _propagate_root_zero(w, theta, free, graph, root=0, sequence=True):
    return acap.propagate(w, theta, free, graph, root=0, sequence=sequence)


def _propagate_one_component(w, theta, free, graph, root=0, sequence=True):
    r = acap.propagate(w, theta, free, graph, root=root, sequence=sequence)
    _, labels = connected_components(graph, directed=False)
    other = labels != labels[root]
    r[:, other] = (w * theta[..., None])[:, other]          # the other component left principal
    return r


def _features_principal(T, faces):
    R, S = acap.polar(T)
    rows, cols = np.array(acap.S_INDEX).T
    return np.concatenate([acap.rotation_log(R), S[..., rows, cols]], axis=-1)


def _features_diagonal_first(T, faces):
    R, S = acap.polar(T)
    rows, cols = np.array([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]).T
    return np.concatenate([acap.consistent_rotation_vectors(R, faces), S[..., rows, cols]], axis=-1)


def _features_consistent(T, faces, **consistency):
    """The feature with ``consistency`` passed to consistent_rotation_vectors: refine=False skips the refinement,
    sequence=False leaves the root principal in every frame (poses, not an animation)."""
    R, S = acap.polar(T)
    rows, cols = np.array(acap.S_INDEX).T
    return np.concatenate([acap.consistent_rotation_vectors(R, faces, **consistency), S[..., rows, cols]], axis=-1)


def _rhs_own_T_only(geom, T):
    return np.einsum("nvab,vb->nva", T, geom.a)              # sum_j c_ij T_i e_ij: T_i instead of the average


def _rhs_uniform(geom, T):
    C = (geom.W != 0).astype(float).tocoo()
    i, j = C.row, C.col
    e = geom.rest[i] - geom.rest[j]
    b = np.zeros((len(T), len(geom.rest), 3))
    np.add.at(b, (slice(None), i), np.einsum("npab,pb->npa", 0.5 * (T[:, i] + T[:, j]), e))
    return b


def _conv_max_degree(params, faces, x):
    A = mesh.adjacency(faces, x.shape[1])
    D = np.asarray(A.sum(axis=1)).ravel()
    mean = np.stack([A @ xb for xb in x]) / D.max()
    p = {k: np.asarray(v, float) for k, v in params.items()}
    return x @ p["w_point"].T + mean @ p["w_neighbour"].T + p["b"]


def _conv_with_self(params, faces, x):
    A = mesh.adjacency(faces, x.shape[1]) + np.eye(x.shape[1])
    A = np.asarray(A)
    mean = np.einsum("ij,bjd->bid", A / A.sum(axis=1, keepdims=True), x)
    p = {k: np.asarray(v, float) for k, v in params.items()}
    return x @ p["w_point"].T + mean @ p["w_neighbour"].T + p["b"]


def _lambda_wrong_ramp(d, d_min=0.2, d_max=0.4):
    return np.clip((np.asarray(d, float) - d_min) / d_max, 0, 1)


def _lambda_fixed_range(d, d_min=0.2, d_max=0.4):
    return np.asarray(sparsity.support_weights(d))


def _omega_sum(C, lam):
    return len(C) * float(sparsity.omega(C, lam))


def _omega_squared(C, lam):
    C, lam = np.asarray(C, float), np.asarray(lam, float)
    V = len(lam)
    sq = np.sum(C.reshape(len(C), V, -1) ** 2, axis=2)
    return float(np.mean(np.sum(lam[np.argmax(sq, axis=1)] * sq, axis=1)))


def _components(model, codes, reference, farther=True, centre_from_rows=False):
    """Sec. 5 as notebook 07 writes it, with switches that break it."""
    K = model.n_components
    z_r = codes[reference]
    rows = np.repeat(z_r[None], 2 * K + 1, axis=0)
    rows[1 + np.arange(K), np.arange(K)] = codes.min(axis=0)
    rows[1 + K + np.arange(K), np.arange(K)] = codes.max(axis=0)
    X = model.scaler.transform(model.decode_features(rows))
    delta = np.linalg.norm(X[1:] - X[0], axis=-1).reshape(2, K, -1)
    dist = np.linalg.norm(delta, axis=-1)
    pick = (dist[1] > dist[0]).astype(int) if farther else np.ones(K, int)
    order = np.argsort(-dist[pick, np.arange(K)], kind="stable")
    latent = rows[1 + pick * K + np.arange(K)][order]
    C = model.components
    centers = (np.argmax(np.linalg.norm(C, axis=1), axis=1) if centre_from_rows
               else np.argmax(np.linalg.norm(C, axis=-1), axis=1))
    return {"index": order, "latent": latent, "strength": delta[pick, np.arange(K)][order],
            "distance": dist[pick, np.arange(K)][order], "center": centers[order], "positions": model.decode(latent)}


def _eq9_forgets_reference(comps, weights):
    by_index = {c.index: c for c in comps}
    z = comps[0].reference_latent.copy()
    for i, w in weights.items():
        z[i] = by_index[i].latent[i] * w
    return z


def _eq9_first_weight_only(comps, weights):
    by_index = {c.index: c for c in comps}
    z = comps[0].reference_latent.copy()
    for i, w in list(weights.items())[:1]:
        z[i] = z[i] + (by_index[i].latent[i] - z[i]) * w
    return z


def _eq9_by_rank(comps, weights):
    z = comps[0].reference_latent.copy()
    for i, w in weights.items():
        z[i] = z[i] + (comps[i].latent[i] - z[i]) * w
    return z


def _loss_mean_error(params, op, lam, X, *, lambda1=0.5, lambda2=0.5, theta=5.0):
    terms = dict(net.loss_terms(params, op, lam, X, lambda1=lambda1, lambda2=lambda2, theta=theta))
    terms["reconstruction"] = terms["reconstruction"] / (X.shape[1] * X.shape[2])      # mean, not sum
    terms["total"] = terms["reconstruction"] + lambda1 * terms["omega"] + lambda2 * terms["z_penalty"]
    return terms


def _loss_fixed_lambdas(params, op, lam, X, *, lambda1=0.5, lambda2=0.5, theta=5.0):
    return net.loss_terms(params, op, lam, X, theta=theta)


WRONG = {
    "deformation_gradients": [_dg_uniform, _dg_ignores_normal_weight, _dg_transposed, _dg_ignores_deformed_length,
                              _dg_frames_only_stacked],
    "polar": [_polar_no_det_fix, _polar_flat_only],
    "propagate": [_propagate_never_sequence, _propagate_root_zero, _propagate_one_component],
    "features": [_features_principal, _features_diagonal_first,
                 lambda T, faces: _features_consistent(T, faces, refine=False),
                 lambda T, faces: _features_consistent(T, faces, sequence=False)],
    "reconstruction_rhs": [_rhs_own_T_only, _rhs_uniform],
    "convolution": [_conv_max_degree, _conv_with_self],
    "support_weights": [_lambda_wrong_ramp, _lambda_fixed_range],
    "omega": [_omega_sum, _omega_squared],
    "loss": [_loss_mean_error, _loss_fixed_lambdas],
    "components": [lambda m, c, r: _components(m, c, r, farther=False),
                   lambda m, c, r: _components(m, c, r, centre_from_rows=True)],
    "synthesis_code": [_eq9_forgets_reference, _eq9_first_weight_only, _eq9_by_rank],
}


def test_every_exercise_has_wrong_implementations():
    assert set(WRONG) == set(checks.EXERCISES)


@pytest.mark.parametrize("name", sorted(checks.EXERCISES))
def test_checks_pass_on_the_library_reference(name):
    report = checks.run_exercise(name, checks.EXERCISES[name].reference)
    failed = [(c["check"], c["message"], c["expected"], c["obtained"]) for c in report["checks"] if not c["passed"]]
    assert report["passed"] and report["status"] == "passed", failed


@pytest.mark.parametrize("name", sorted(checks.EXERCISES))
def test_each_check_fails_on_some_wrong_implementation(name):
    ex = checks.EXERCISES[name]
    caught = set()
    for wrong in WRONG[name]:
        report = checks.run_exercise(name, wrong)
        assert not report["passed"], f"{name}: {wrong} passed every check"
        for c in report["checks"]:
            if not c["passed"]:
                caught.add(c["check"])
                assert c["message"], c
    assert caught == {c.name for c in ex.checks}, f"{name}: checks never failing: " \
        f"{sorted({c.name for c in ex.checks} - caught)}"


def _poisoned(reference):
    """The reference's answer with every float replaced by NaN (integers, e.g. indices, kept)."""
    def nan_like(x):
        if isinstance(x, dict):
            return {k: nan_like(v) for k, v in x.items()}
        if isinstance(x, (tuple, list)):
            return type(x)(nan_like(v) for v in x)
        a = np.asarray(x)
        return np.full(a.shape, np.nan) if np.issubdtype(a.dtype, np.floating) else x
    return lambda *args, **kw: nan_like(reference(*args, **kw))


@pytest.mark.filterwarnings("ignore:invalid value encountered")
@pytest.mark.parametrize("name", sorted(checks.EXERCISES))
def test_an_answer_of_nans_fails(name):
    """NaN compares false with everything, so a tolerance test alone would let it through."""
    report = checks.run_exercise(name, _poisoned(checks.EXERCISES[name].reference))
    assert not report["passed"] and any("non-finite" in c["message"] for c in report["checks"]), report
    with pytest.raises(checks.CheckFailed, match="non-finite value at index"):
        checks.assert_close([1.0, np.nan], [1.0, 2.0], "x", rtol=1.0, atol=1.0)


def _one_check_fails(name, candidate, check_name):
    report = checks.run_exercise(name, candidate)
    by_name = {c["check"]: c for c in report["checks"]}
    assert not report["passed"] and not by_name[check_name]["passed"], (check_name, by_name[check_name])


def _loss_omega_and_hinge_swapped(params, op, lam, X, *, lambda1=0.5, lambda2=0.5, theta=5.0):
    terms = dict(net.loss_terms(params, op, lam, X, lambda1=lambda1, lambda2=lambda2, theta=theta))
    terms["omega"], terms["z_penalty"] = terms["z_penalty"], terms["omega"]     # the total is still right
    return terms


def test_near_misses_fail_the_check_that_aims_at_them():
    """Each check is tight where it claims to be: an answer off by a little, or wrong in one case only, fails the
    check that names that property (not only some other check)."""
    ref = {name: ex.reference for name, ex in checks.EXERCISES.items()}
    _one_check_fails("deformation_gradients", lambda *a, **k: ref["deformation_gradients"](*a, **k) * (1 + 1e-6),
                     "a similarity comes back exactly")
    def dg_wrong_at_zero(rest, frames, faces, normal_weight=1.0):            # wrong only at normal_weight = 0
        return ref["deformation_gradients"](rest, frames, faces, normal_weight=normal_weight or 0.25)
    _one_check_fails("deformation_gradients", dg_wrong_at_zero, "normal_weight is honoured")
    _one_check_fails("loss", _loss_omega_and_hinge_swapped, "every term, the authors' settings")

    def lambda_nan_at_inf(d, d_min=0.2, d_max=0.4):
        out = np.asarray(ref["support_weights"](d, d_min=d_min, d_max=d_max), float)
        return np.where(np.isinf(d), np.nan, out)
    _one_check_fails("support_weights", lambda_nan_at_inf, "breakpoints and inf")

    def positions_off(model, codes, reference):
        out = dict(ref["components"](model, codes, reference))
        out["positions"] = np.asarray(out["positions"]) + 1e-3          # a thousandth of a unit off
        return out
    _one_check_fails("components", positions_off, "strength, distance, centre, positions")


def _overwriting_its_input(reference):
    """The reference's (right) answer, but the call then writes into the first writable array of its arguments, as
    ``d[d < d_min] = 0`` or ``w *= theta`` on the caller's array would; ``wrote`` records whether there was one."""
    def writable(x, depth=0):
        if isinstance(x, np.ndarray):
            return [x] if x.flags.writeable and x.dtype.kind == "f" and x.size else []
        if depth > 3:
            return []
        if isinstance(x, dict):
            parts = list(x.values())
        elif isinstance(x, (list, tuple)):
            parts = list(x)
        elif dataclasses.is_dataclass(x) and not isinstance(x, type):
            parts = [getattr(x, f.name) for f in dataclasses.fields(x)]
        else:
            parts = [x.data] if hasattr(x, "tocsr") else []
        return [a for part in parts for a in writable(part, depth + 1)]

    def candidate(*args, **kwargs):
        out = reference(*args, **kwargs)
        found = [a for arg in args for a in writable(arg)]
        if found:
            found[0].flat[0] += 1.0
            candidate.wrote = True
        return out
    candidate.wrote = False
    return candidate


@pytest.mark.parametrize("name", sorted(checks.EXERCISES))
def test_a_right_answer_that_overwrites_its_input_fails(name):
    """The checks pass copies, so the returned values alone cannot show it; in a notebook the same call corrupts the
    caller's data (notebook 05's distance matrix D, notebook 02's axes w) and every later cell reading it."""
    candidate = _overwriting_its_input(checks.EXERCISES[name].reference)
    report = checks.run_exercise(name, candidate)
    if not candidate.wrote:   # nothing writable to overwrite (Eq. 9's components hold read-only arrays)
        assert report["passed"], report
        return
    messages = [c["message"] for c in report["checks"] if not c["passed"]]
    assert not report["passed"] and messages and all("in place" in m for m in messages), messages


def test_the_input_check_names_the_argument_and_the_first_change():
    def support_weights(d, d_min=0.2, d_max=0.4):
        lam = np.asarray(d)                       # no copy: the masks below write into the caller's array
        low, high = lam < d_min, lam > d_max
        lam[~low & ~high] = (lam[~low & ~high] - d_min) / (d_max - d_min)
        lam[high], lam[low] = 1.0, 0.0
        return lam

    report = checks.run_exercise("support_weights", support_weights)
    first = report["checks"][0]
    assert not first["passed"] and first["message"].startswith("support_weights changed its input d in place")
    assert first["expected"] == "d unchanged" and "at index (1,): 0.1 -> 0.0" in first["obtained"]
    # a function that writes into a scratch copy of its own is fine
    report = checks.run_exercise("support_weights", lambda d, d_min=0.2, d_max=0.4: support_weights(
        np.array(d, float), d_min, d_max))
    assert report["passed"], report


def test_the_rest_length_reference_matches_the_notebook_formula():
    """For deformed_length=False the checks derive T from the library's (which has no such option); compare with
    the normal equations written out, on a curved mesh and a flat one."""
    for verts, faces in (checks._icosphere(1), checks._sheet()):
        frames = checks._twist(verts, [0, 100, 250])
        geom = acap.rest_geometry(verts, faces, normal_weight=0.7)
        W = geom.W.tocoo()
        e, e_def = verts[W.row] - verts[W.col], frames[:, W.row] - frames[:, W.col]
        B = np.zeros((len(frames), len(verts), 3, 3))
        np.add.at(B, (slice(None), W.row), W.data[:, None, None] * e_def[..., :, None] * e[:, None, :])
        g = acap.NORMAL_LENGTH * geom.rest_ring[:, None] * geom.rest_normals
        g_def = acap.NORMAL_LENGTH * geom.rest_ring[:, None] * acap.vertex_normals(frames, faces)   # rest length
        B += geom.normal_row[:, None, None] * g_def[..., :, None] * g[:, None, :]
        np.testing.assert_allclose(checks._dg_reference(verts, frames, faces, normal_weight=0.7,
                                                        deformed_length=False), B @ geom.A_inv, rtol=0, atol=1e-12)


def test_an_exercise_without_checks_never_passes(monkeypatch):
    monkeypatch.setitem(checks.EXERCISES, "polar", dataclasses.replace(checks.EXERCISES["polar"], checks=()))
    report = checks.run_exercise("polar", checks.EXERCISES["polar"].reference)
    assert not report["passed"] and report["status"] != "passed"


def test_a_failure_states_expected_obtained_and_tolerance():
    report = checks.run_exercise("polar", _polar_no_det_fix)
    first = next(c for c in report["checks"] if not c["passed"])
    assert "det R" in first["message"]
    assert first["expected"] and first["obtained"] and "1.0e-12" in first["tolerance"]


def test_open_missing_and_crashing_candidates_are_reported_not_raised():
    def stub(T):
        raise NotImplementedError

    report = checks.run_exercise("polar", stub)
    assert report["status"] == "open" and "NotImplementedError" in report["message"]
    assert checks.run_exercise("polar", None)["status"] == "missing"

    def crash(T):
        return 1 / 0

    report = checks.run_exercise("polar", crash)
    assert report["status"] == "failed" and "ZeroDivisionError" in report["checks"][0]["message"]


def test_assert_close_reports_the_worst_entry():
    with pytest.raises(checks.CheckFailed) as info:
        checks.assert_close([1.0, 2.0, 3.5], [1.0, 2.0, 3.0], "v", rtol=0, atol=1e-9)
    assert "index (2,)" in info.value.message and info.value.expected.startswith("3.0")
    with pytest.raises(checks.CheckFailed, match="wrong shape"):
        checks.assert_close(np.zeros(2), np.zeros(3), "v", rtol=0, atol=0)


def test_the_float64_eq1_of_the_checks_is_the_library_convolution():
    verts, faces = checks._icosphere(1)
    params = {k: np.asarray(v, np.float64) for k, v in conv.init_conv(__import__("jax").random.PRNGKey(0), 4, 3,
                                                                          std=0.5).items()}
    x = np.random.default_rng(0).normal(size=(2, len(verts), 4))
    np.testing.assert_allclose(checks._eq1_float64(params, faces, x), checks._conv_reference(params, faces, x),
                               rtol=1e-5, atol=1e-5)


def test_the_loss_check_names_the_wrong_term_not_only_the_total():
    def loss_terms(*args, **kwargs):
        terms = dict(net.loss_terms(*args, **kwargs))
        terms["reconstruction"] = terms["reconstruction"] / 100      # a mean where a sum is meant
        terms["total"] = terms["reconstruction"] + 0.5 * terms["omega"] + 0.5 * terms["z_penalty"]
        return terms

    report = checks.run_exercise("loss", loss_terms)
    assert not report["passed"] and report["checks"][0]["message"].startswith("reconstruction")


def test_a_write_into_a_sparse_matrix_inside_an_argument_fails():
    """reconstruction_rhs gets the RestGeometry, whose W holds the c_ij as a scipy CSR matrix: scaling
    ``geom.W.data`` in place (a right answer otherwise) corrupts the notebook's geometry for every later cell."""
    def scales_w_in_place(geom, T):
        out = acap.reconstruction_rhs(geom, T)
        geom.W.data *= 2.0
        return out

    report = checks.run_exercise("reconstruction_rhs", scales_w_in_place)
    first = report["checks"][0]
    assert not report["passed"] and first["message"].startswith("reconstruction_rhs changed its input geom.W.data "
                                                                "in place"), first

    def reorders_w_in_place(geom, T):     # the structure too: a swap of two stored column indices
        out = acap.reconstruction_rhs(geom, T)
        geom.W.indices[[0, 1]] = geom.W.indices[[1, 0]]
        return out

    first = checks.run_exercise("reconstruction_rhs", reorders_w_in_place)["checks"][0]
    assert first["message"].startswith("reconstruction_rhs changed its input geom.W.indices in place"), first


def test_a_gradient_right_only_for_a_batch_fails_the_single_frame_check():
    """Notebook 01 calls deformation_gradients with one (V, 3) frame; an answer that is right for (N, V, 3) but
    drops the batch axis of a single frame (shape (V, 3, 3)) fails that check, and only that one."""
    def no_batch_axis_for_one_frame(rest, frames, faces, normal_weight=1.0, deformed_length=True):
        T = checks._dg_reference(rest, frames, faces, normal_weight=normal_weight, deformed_length=deformed_length)
        return T[0] if np.ndim(frames) == 2 else T

    report = checks.run_exercise("deformation_gradients", no_batch_axis_for_one_frame)
    assert [c["check"] for c in report["checks"] if not c["passed"]] == ["one (V, 3) frame"], report


def test_grade_prints_the_feedback_and_raises_unless_every_check_passes(capsys):
    """The graded test cell's call: nbgrader scores a cell that raises as 0, so a wrong answer must raise, with
    the check, expected, obtained and tolerance in the message a student reads."""
    checks.grade("polar", checks.EXERCISES["polar"].reference)
    assert "all 3 checks passed" in capsys.readouterr().out
    with pytest.raises(checks.ExerciseFailed) as info:
        checks.grade("polar", _polar_no_det_fix)
    text = str(info.value)
    assert "FAILED" in text and "det R" in text and "expected:" in text and "obtained:" in text and "tolerance:" in text

    def stub(T):
        raise NotImplementedError()

    with pytest.raises(checks.ExerciseFailed, match="still raises NotImplementedError"):
        checks.grade("polar", stub)
    with pytest.raises(checks.ExerciseFailed, match="no function polar"):
        checks.grade("polar", None)


def test_one_exception_in_every_check_is_said_once():
    text = checks.format_feedback(checks.run_exercise("polar", lambda T: 1 / 0))
    assert text.count("ZeroDivisionError") == 1 and "the same error" in text
