"""The reference checks of the course's exercises: one definition, used by the autograder and the library's tests.

Each exercise of the course (a function in a notebook whose body sits between ``### BEGIN SOLUTION`` and
``### END SOLUTION``, in an nbgrader solution cell whose ``grade_id`` is the exercise's name, see
:mod:`meshae.course.assignments`) has an entry in :data:`EXERCISES`: the notebook it lives in, the name and
signature of the function, the library function it must agree with (:attr:`Exercise.reference`, wrapped to the
notebook's signature) and a few *checks*. A check takes a candidate function, calls it on small meshes built here
(no dataset, nothing from ``data_gen``), and raises :class:`CheckFailed` with the expected and obtained values and
the tolerance when the candidate is wrong.

- ``tests/test_checks.py`` runs every check against :attr:`Exercise.reference` (so each check passes on correct
  code) and against a deliberately wrong implementation (so each check can fail);
- the notebook's graded test cell (nbgrader ``grade: true``, right after the exercise) calls :func:`grade` on the
  student's function: it prints which check failed, with the expected and obtained values and the tolerance, and
  raises, so that ``nbgrader autograde`` gives the cell's points only when every check passes.

Tolerances are as tight as the arithmetic allows: about 1e-10 relative where the library computes in float64
the same formula in another order, about 1e-5 where the library runs in JAX's float32 (Eq. 1, Lambda, Omega, the
decoder), exact where nothing is computed (indices, codes copied from the training extremes).

Adding an exercise: write its checks here (a function ``candidate -> None`` raising :class:`CheckFailed`), add an
:class:`Exercise` to :data:`EXERCISES` whose ``name`` is the solution cell's ``grade_id``, and a wrong
implementation to ``tests/test_checks.py``.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import acap, analysis, control, conv, geodesic, mesh, metrics, sparsity, synthesis
from .. import model as mm
from .. import network as net


class CheckFailed(AssertionError):
    """A check's verdict on a wrong candidate: what was expected, what came back, within which tolerance."""

    def __init__(self, message: str, expected=None, obtained=None, tolerance: str | None = None):
        super().__init__(message)
        self.message = message
        self.expected = None if expected is None else str(expected)
        self.obtained = None if obtained is None else str(obtained)
        self.tolerance = tolerance

    def as_dict(self) -> dict:
        return {"message": self.message, "expected": self.expected, "obtained": self.obtained,
                "tolerance": self.tolerance}


@dataclass(frozen=True)
class Check:
    """One named check: ``run(candidate)`` returns None or raises :class:`CheckFailed`."""

    name: str
    run: Callable


@dataclass(frozen=True)
class Exercise:
    """An exercise: the tag name, the notebook (its number), the function a student writes, its checks."""

    name: str
    notebook: str
    function: str
    signature: str
    summary: str
    reference: Callable
    checks: tuple = field(default_factory=tuple)


# --- comparing -----------------------------------------------------------------------------------------------

def _fmt(value, limit: int = 160) -> str:
    """A short printable form of a value (arrays: rounded, truncated)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray) and value.dtype.kind in "fc" and value.size:
        text = np.array2string(value, precision=6, threshold=12, edgeitems=2, max_line_width=limit)
    else:
        text = repr(value.item() if isinstance(value, np.ndarray) and value.ndim == 0 else value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _array(obtained, what: str) -> np.ndarray:
    try:
        out = np.asarray(obtained, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise CheckFailed(f"{what}: the result is not an array of numbers ({err})",
                          expected="an array of numbers", obtained=_fmt(obtained)) from None
    return out


def assert_close(obtained, expected, what: str, rtol: float, atol: float) -> None:
    """Raise :class:`CheckFailed` unless ``|obtained - expected| <= atol + rtol |expected|`` everywhere."""
    expected = np.asarray(expected, dtype=np.float64)
    obtained = _array(obtained, what)
    tolerance = f"|obtained - expected| <= {atol:.1e} + {rtol:.1e} |expected|"
    if obtained.shape != expected.shape:
        raise CheckFailed(f"{what}: wrong shape", expected=f"shape {expected.shape}",
                          obtained=f"shape {obtained.shape}")
    if not expected.size:
        return
    if not np.isfinite(obtained).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(obtained))[0])
        raise CheckFailed(f"{what}: non-finite value at index {idx}", expected=_fmt(expected[idx]),
                          obtained=_fmt(obtained[idx]), tolerance=tolerance)
    excess = np.abs(obtained - expected) - (atol + rtol * np.abs(expected))
    if (excess > 0).any():
        idx = np.unravel_index(int(np.argmax(excess)), excess.shape)
        idx = tuple(int(i) for i in idx)
        n_bad = int((excess > 0).sum())
        raise CheckFailed(f"{what}: {n_bad} of {excess.size} entries differ; the worst at index {idx}",
                          expected=_fmt(expected[idx]) + (f"  (whole: {_fmt(expected)})" if expected.size > 1
                                                          else ""),
                          obtained=_fmt(obtained[idx]) + (f"  (whole: {_fmt(obtained)})" if obtained.size > 1
                                                          else ""),
                          tolerance=tolerance)


def assert_equal(obtained, expected, what: str) -> None:
    """Exact equality (indices, integer arrays)."""
    expected = np.asarray(expected)
    try:
        obtained = np.asarray(obtained)
    except (TypeError, ValueError):
        raise CheckFailed(f"{what}: not an array", expected=_fmt(expected), obtained=_fmt(obtained)) from None
    if obtained.shape != expected.shape or not np.array_equal(obtained, expected):
        raise CheckFailed(f"{what}: differs", expected=_fmt(expected), obtained=_fmt(obtained),
                          tolerance="exact")


def _pair(result, what: str):
    if not isinstance(result, (tuple, list)) or len(result) != 2:
        raise CheckFailed(f"{what}: must return a pair (R, S)", expected="(R, S)",
                          obtained=f"{type(result).__name__}" + (f" of length {len(result)}"
                                                                  if isinstance(result, (tuple, list)) else ""))
    return result


# --- small meshes (built here, nothing from data_gen) --------------------------------------------------------

def _sheet(nx: int = 7, ny: int = 6, jitter: float = 0.15, seed: int = 0):
    """A flat jittered grid in the z = 0 plane, (verts, faces), alternating diagonals."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, nx), np.linspace(0, 0.8, ny), indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    inner = ((x > 0) & (x < 1) & (y > 0) & (y < 0.8)).ravel()
    verts[inner, :2] += jitter * rng.uniform(-1, 1, (inner.sum(), 2)) / max(nx, ny)
    faces = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            a, b, c, d = i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1
            faces += [[a, b, c], [a, c, d]] if (i + j) % 2 else [[a, b, d], [b, c, d]]
    return verts, np.array(faces)


def _tube(n_around: int = 8, n_along: int = 9, radius: float = 0.15):
    """An open cylinder along x in [0, 1], (verts, faces)."""
    t = np.linspace(0, 1, n_along)
    phi = 2 * np.pi * np.arange(n_around) / n_around
    verts = np.array([[x, radius * np.cos(p + 0.3 * k), radius * np.sin(p + 0.3 * k)]
                      for k, x in enumerate(t) for p in phi])
    faces = []
    for k in range(n_along - 1):
        for j in range(n_around):
            a, b = k * n_around + j, k * n_around + (j + 1) % n_around
            c, d = a + n_around, b + n_around
            faces += [[a, b, d], [a, d, c]]
    return verts, np.array(faces)


def _icosphere(subdivisions: int = 1):
    """The unit icosphere (42 vertices at 1 subdivision), (verts, faces)."""
    phi = (1 + 5 ** 0.5) / 2
    v = [[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0], [0, -1, phi], [0, 1, phi], [0, -1, -phi],
         [0, 1, -phi], [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
         [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
         [8, 6, 7], [9, 8, 1]]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    faces = f
    for _ in range(subdivisions):
        cache, new = {}, []

        def mid(a, b, cache=cache):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new
    return np.array(verts), np.array(faces)


def _twist(verts, angles_deg, bend: float = 0.3):
    """Frames of ``verts`` twisted about x by angle(x) = a x (one frame per angle a, degrees), and bent."""
    out = []
    for a in np.radians(np.atleast_1d(angles_deg)):
        x = verts[:, 0]
        c, s = np.cos(a * x), np.sin(a * x)
        y = c * verts[:, 1] - s * verts[:, 2]
        z = s * verts[:, 1] + c * verts[:, 2]
        out.append(np.stack([x, y + bend * (a / np.pi) * x ** 2, z], axis=1))
    return np.array(out)


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# --- 01: deformation gradients --------------------------------------------------------------------------------

def _pair_sums(i, values, n):
    """Sum ``values`` (P, 3, 3) of the pairs (i, j) into their vertex i: (n, 3, 3), one bincount per entry."""
    return np.stack([np.bincount(i, values[:, p, q], minlength=n) for p in range(3) for q in range(3)],
                    axis=1).reshape(n, 3, 3)


def _edge_terms_reference(rest, frames, W):
    """A_i = sum_j c_ij e_ij e_ij^T (V, 3, 3) and B_{m,i} = sum_j c_ij e'_ij e_ij^T (N, V, 3, 3) over W's pairs."""
    C = W.tocoo()
    rest, frames = np.asarray(rest, float), np.asarray(frames, float)
    e = rest[C.row] - rest[C.col]
    A = _pair_sums(C.row, C.data[:, None, None] * e[:, :, None] * e[:, None, :], len(rest))
    B = np.stack([_pair_sums(C.row, C.data[:, None, None] * (f[C.row] - f[C.col])[:, :, None] * e[:, None, :],
                             len(rest)) for f in frames])
    return A, B


def _normal_row_reference(rest, frames, faces, W, normal_weight=1.0, deformed_length=True):
    """omega_i g_i g_i^T (V, 3, 3) and omega_i g'_{m,i} g_i^T (N, V, 3, 3): the normal row of notebook 01, with
    omega_i = nu sum_j |c_ij| / deg_i from W and the mesh degree, g = 0.3 h n (h: mean mesh-edge length at i)."""
    rest, frames = np.asarray(rest, float), np.asarray(frames, float)
    geom = acap.rest_geometry(rest, faces)                  # its ring operator, rest normals and rest lengths
    e = geom.edges
    omega = normal_weight * np.asarray(abs(W).sum(axis=1)).ravel() / np.bincount(e.ravel(), minlength=len(rest))
    g = acap.NORMAL_LENGTH * geom.rest_ring[:, None] * geom.rest_normals
    if deformed_length:
        h_def = (geom.ring @ np.linalg.norm(frames[:, e[:, 0]] - frames[:, e[:, 1]], axis=2).T).T     # (N, V)
    else:
        h_def = np.broadcast_to(geom.rest_ring, frames.shape[:2])
    g_def = acap.NORMAL_LENGTH * h_def[..., None] * acap.vertex_normals(frames, faces)
    return (omega[:, None, None] * g[:, :, None] * g[:, None, :],
            omega[None, :, None, None] * g_def[..., :, None] * g[None, :, None, :])


def _two_arrays(result, what: str, names: str, shapes) -> list:
    """The pair a candidate returns, as float arrays of the expected shapes."""
    if not isinstance(result, (tuple, list)) or len(result) != 2:
        raise CheckFailed(f"{what}: must return a pair {names}", expected=names,
                          obtained=f"{type(result).__name__}" + (f" of length {len(result)}"
                                                                  if isinstance(result, (tuple, list)) else ""))
    out = []
    for name, value, shape in zip(names.strip("()").split(", "), result, shapes):
        value = _array(value, name)
        if value.shape != tuple(shape):
            raise CheckFailed(f"{what}: {name} has the wrong shape", expected=f"shape {tuple(shape)}",
                              obtained=f"shape {value.shape}")
        out.append(value)
    return out


def _edge_call(candidate, verts, frames, W, label):
    n, N = len(verts), len(frames)
    return _two_arrays(candidate(verts.copy(), frames.copy(), W.copy()), f"edge_terms on the {label}", "(A, B)",
                       [(n, 3, 3), (N, n, 3, 3)])


def _edges_similarity(candidate):
    rng = np.random.default_rng(1)
    for label, (verts, faces) in (("icosphere", _icosphere(1)), ("flat sheet", _sheet())):
        Q, s, t = _random_rotation(rng), 1.7, np.array([0.3, -2.0, 0.5])
        A, B = _edge_call(candidate, verts, (s * verts @ Q.T + t)[None], acap.edge_weights(verts, faces), label)
        assert_close(B, (s * Q @ A)[None], f"B of a similarity s Q x + t on the {label} (every deformed edge is "
                     "s Q e_ij, so B_i must be s Q A_i, with your A_i)", rtol=0, atol=1e-12 * s * np.abs(A).max())


def _edges_matches(candidate):
    verts, faces = _tube()
    frames = _twist(verts, [0, 120, 250])
    A, B = _edge_call(candidate, verts, frames, acap.edge_weights(verts, faces), "twisted tube")
    assert_close(B @ np.linalg.inv(A), acap.deformation_gradients(verts, frames, faces, normal_weight=0.0),
                 "T = B A^-1 on a bent, twisted tube (3 frames) against meshae.acap.deformation_gradients with "
                 "normal_weight=0 (the edge terms alone)", rtol=1e-10, atol=1e-12)


def _edges_weights(candidate):
    verts, faces = _sheet()
    W = acap.edge_weights(verts, faces).tocoo()
    # other weights on the same pairs (symmetric, some negative): the sums must use W's values as given
    scale = np.random.default_rng(8).uniform(-0.5, 2.0, size=(len(verts), len(verts)))
    W.data = W.data * (scale + scale.T)[W.row, W.col]
    W = W.tocsr()
    frames = np.array([verts @ np.array([[1.3, 0.2, 0.1], [0.0, 0.8, 0.3], [0.1, -0.2, 1.1]]).T,
                       _twist(verts, [200], bend=0.5)[0]])
    A, B = _edge_call(candidate, verts, frames, W, "flat sheet")
    A_e, B_e = _edge_terms_reference(verts, frames, W)
    assert_close(A, A_e, "A on a flat sheet with other, partly negative, weights c_ij (every stored pair (i, j), "
                 "both directions, with its value in W)", rtol=1e-10, atol=1e-12)
    assert_close(B, B_e, "B on the same sheet and weights, 2 frames", rtol=1e-10, atol=1e-12)


def _normal_T(candidate, verts, frames, faces, label, **kw):
    """T = (B + dB)(A + dA)^-1 with the reference edge terms and the candidate's normal row."""
    W = acap.edge_weights(verts, faces)
    A, B = _edge_terms_reference(verts, frames, W)
    dA, dB = _two_arrays(candidate(verts.copy(), frames.copy(), faces.copy(), W.copy(), **kw),
                         f"normal_row on the {label}", "(dA, dB)", [A.shape, B.shape])
    return (B + dB) @ np.linalg.inv(A + dA)


def _row_similarity(candidate):
    rng = np.random.default_rng(1)
    for label, (verts, faces) in (("icosphere", _icosphere(1)), ("flat sheet", _sheet())):
        Q, s, t = _random_rotation(rng), 1.7, np.array([0.3, -2.0, 0.5])
        T = _normal_T(candidate, verts, (s * verts @ Q.T + t)[None], faces, label)
        assert_close(T, np.broadcast_to(s * Q, T.shape), f"T = (B + dB)(A + dA)^-1 of a similarity s Q x + t on "
                     f"the {label} (every T_i must be s Q)", rtol=0, atol=1e-10 * s)


def _row_flat(candidate):
    verts, faces = _sheet()
    M = np.array([[1.3, 0.2, 0.1], [0.0, 0.8, 0.3], [0.1, -0.2, 1.1]])
    frames = np.array([verts @ M.T, _twist(verts, [200], bend=0.5)[0]])
    assert_close(_normal_T(candidate, verts, frames, faces, "flat sheet"),
                 acap.deformation_gradients(verts, frames, faces),
                 "T on a flat sheet (planar 1-rings: only the normal row fixes T n) against "
                 "meshae.acap.deformation_gradients", rtol=1e-10, atol=1e-12)


def _row_degree(candidate):
    verts, faces = _sheet(jitter=0.4)
    verts[:, 2] = 0.3 * verts[:, 0] ** 2 - 0.2 * verts[:, 1] ** 2      # a saddle: W holds flipped pairs
    frames = (verts @ np.array([[1.3, 0.2, 0.1], [0.0, 0.8, 0.3], [0.1, -0.2, 1.1]]).T)[None]
    assert_close(_normal_T(candidate, verts, frames, faces, "saddle"), acap.deformation_gradients(verts, frames, faces),
                 "T of an affine map on a curved sheet whose W holds pairs that are not mesh edges (intrinsic "
                 "Delaunay flips: h_i and deg_i count the mesh edges at i, not W's nonzeros) against "
                 "meshae.acap.deformation_gradients", rtol=1e-10, atol=1e-12)


def _row_normal_weight(candidate):
    verts, faces = _icosphere(1)
    frames = (verts @ np.array([[1.3, 0.2, 0.1], [0.0, 0.8, 0.3], [0.1, -0.2, 1.1]]).T)[None]
    for nu in (0.25, 0.0):
        assert_close(_normal_T(candidate, verts, frames, faces, "icosphere", normal_weight=nu),
                     acap.deformation_gradients(verts, frames, faces, normal_weight=nu),
                     f"T of an affine map on the icosphere with normal_weight={nu}", rtol=1e-10, atol=1e-12)


def _row_rest_length(candidate):
    verts, faces = _sheet()
    Q, s, t = _random_rotation(np.random.default_rng(10)), 1.7, np.array([0.3, -2.0, 0.5])
    # The edges of the flat sheet (the z = 0 plane) fix T = s Q in the plane; with the rest length the normal row
    # asks T g = Q g (no scale), and A_i is block diagonal in (plane, normal): T = Q diag(s, s, 1) exactly.
    T = _normal_T(candidate, verts, (s * verts @ Q.T + t)[None], faces, "flat sheet", deformed_length=False)
    assert_close(T, np.broadcast_to(Q @ np.diag([s, s, 1.0]), T.shape),
                 "T of a similarity s Q x + t on the flat sheet with deformed_length=False (the rest length h_i in "
                 "g'_i: the normal direction loses the scale s)", rtol=0, atol=1e-10 * s)


# --- 01: polar, by Newton's iteration --------------------------------------------------------------------------

def _polar_inputs():
    """40 matrices with det > 0: near-identity ones, a stretch, and one with singular values 10, 1 and 0.1."""
    rng = np.random.default_rng(2)
    T = np.eye(3) + 0.4 * rng.normal(size=(40, 3, 3))
    T[np.linalg.det(T) < 0] = T[np.linalg.det(T) < 0] @ np.diag([1.0, -1.0, 1.0])
    T[0], T[1] = np.eye(3), np.diag([2.0, 0.5, 1.0])
    Q1, Q2 = _random_rotation(rng), _random_rotation(rng)
    T[2] = Q1 @ np.diag([10.0, 1.0, 0.1]) @ Q2
    return T


def _polar_properties(candidate):
    T = _polar_inputs()
    R, S = _pair(candidate(T.copy()), "polar_newton(T)")
    R, S = _array(R, "R"), _array(S, "S")
    assert_close(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), T.shape), "R^T R (R must be orthogonal: "
                 "iterate until X stops changing)", rtol=0, atol=1e-12)
    assert_close(np.linalg.det(R), np.ones(len(T)), "det R (a proper rotation where det T > 0)", rtol=0,
                 atol=1e-12)
    assert_close(S, np.swapaxes(S, -1, -2), "S against S^T (S = R^T T must be symmetric)", rtol=0, atol=1e-12)
    assert_close(R @ S, T, "R S (must give back T)", rtol=0, atol=1e-12)


def _polar_matches(candidate):
    T = _polar_inputs()
    R_e, S_e = acap.polar(T)
    R, S = _pair(candidate(T.copy()), "polar_newton(T)")
    assert_close(R, R_e, "R against meshae.acap.polar's SVD (40 matrices, one with singular values 10, 1, 0.1)",
                 rtol=1e-10, atol=1e-12)
    assert_close(S, S_e, "S against meshae.acap.polar's SVD", rtol=1e-10, atol=1e-12)


def _polar_batched(candidate):
    T = _polar_inputs()[:24].reshape(2, 4, 3, 3, 3)
    R_e, S_e = acap.polar(T)
    R, S = _pair(candidate(T.copy()), "polar_newton(T) for T of shape (2, 4, 3, 3, 3)")
    assert_close(R, R_e, "R for a (2, 4, 3, 3, 3) batch (any leading axes)", rtol=1e-10, atol=1e-12)
    assert_close(S, S_e, "S for a (2, 4, 3, 3, 3) batch", rtol=1e-10, atol=1e-12)


# --- 02: propagation ------------------------------------------------------------------------------------------

def _rotation_field(twist_deg=(0, 100, 200, 300), two_parts: bool = False):
    verts, faces = _tube(6, 10)
    if two_parts:
        verts = np.concatenate([verts, verts + [0, 1, 0]])
        faces = np.concatenate([faces, faces + len(verts) // 2])
    frames = _twist(verts, twist_deg, bend=0.0)
    T = acap.deformation_gradients(verts, frames, faces)
    R, _ = acap.polar(T)
    rng = np.random.default_rng(3)
    R = R @ acap.rotation_exp(rng.normal(scale=0.05, size=R.shape[:-1]))     # a little roughness
    R[0] = np.eye(3)                                                          # frame 0: identity, free axis
    w, theta, free = acap.axis_angle(acap.rotation_log(R))
    graph = mesh.adjacency(faces, len(verts))
    return w, theta, free, graph


def _propagate_case(candidate, label, two_parts=False, **kw):
    w, theta, free, graph = _rotation_field(two_parts=two_parts)
    expected = acap.propagate(w, theta, free, graph, **kw)
    obtained = candidate(w.copy(), theta.copy(), free.copy(), graph.copy(), **kw)
    assert_close(obtained, expected, f"rotation vectors {label} against meshae.acap.propagate", rtol=1e-10,
                 atol=1e-12)


def _propagate_sequence(candidate):
    _propagate_case(candidate, "of a tube twisted to 300 degrees (sequence=True: the root follows itself in "
                    "time), root at the free end", root=59, sequence=True)


def _propagate_unordered(candidate):
    _propagate_case(candidate, "with sequence=False (the root principal in every frame), root at the free end", root=57,
                    sequence=False)


def _propagate_components(candidate):
    _propagate_case(candidate, "on two separate tubes (one root per connected component)", two_parts=True,
                    root=3, sequence=True)


# --- 03: features, reconstruction -----------------------------------------------------------------------------

def _scaled_features_reference(R, S, faces):
    """The paper's X_{m,i}: q = {r, s} of (R, S) (consistent r, S00..S22), scaled by a FeatureScaler fit on q."""
    rows, cols = np.array(acap.S_INDEX).T
    q = np.concatenate([acap.consistent_rotation_vectors(R, faces), np.asarray(S, float)[..., rows, cols]], axis=-1)
    return acap.FeatureScaler().fit(q).transform(q)


def _features_case(candidate, T_or_RS, faces, what):
    R, S = acap.polar(T_or_RS) if not isinstance(T_or_RS, tuple) else T_or_RS
    assert_close(candidate(R.copy(), S.copy(), faces.copy()), _scaled_features_reference(R, S, faces), what,
                 rtol=1e-10, atol=1e-12)


def _features_rest(candidate):
    verts, faces = _tube()
    eye = np.broadcast_to(np.eye(3), (2, len(verts), 3, 3)).copy()
    _features_case(candidate, (eye, eye.copy()), faces, "X of the rest shape, R = S = I (every channel constant: "
                   "each block's range is widened by 1e-6 on both sides, so nothing divides by zero)")


def _features_channels(candidate):
    verts, faces = _tube()
    A = 0.2 * np.random.default_rng(4).normal(size=(1, len(verts), 3, 3))
    S = np.eye(3) + 0.5 * (A + np.swapaxes(A, -1, -2))            # symmetric positive definite, no rotation
    _features_case(candidate, (np.broadcast_to(np.eye(3), S.shape).copy(), S), faces,
                   "X of a pure stretch R = I, S symmetric (channels 3-8: S00, S01, S02, S11, S12, S22)")


def _features_blocks(candidate):
    verts, faces = _tube()
    r = np.stack([np.zeros_like(verts), verts @ np.diag([0.3, 1.0, 2.0])])   # a smooth field, spreads 0.3 : 1 : 2
    A = 0.1 * np.random.default_rng(6).normal(size=r.shape[:2] + (3, 3)) * [[1, 2, 3], [2, 4, 5], [3, 5, 6]]
    _features_case(candidate, (acap.rotation_exp(r), np.eye(3) + A + np.swapaxes(A, -1, -2)), faces,
                   "X of rotations and stretches whose channels spread differently (one range over all three "
                   "rotation channels, r_min = min over m, i and j, and one over all six of S)")


def _features_matches(candidate):
    verts, faces = _tube()
    T = acap.deformation_gradients(verts, _twist(verts, [0, 90, 180, 270, 330]), faces)
    _features_case(candidate, T, faces, "X of a tube twisted past 180 degrees (consistent rotation vectors, "
                   "acap.consistent_rotation_vectors) against the library's features and FeatureScaler")


def _features_rough(candidate):
    verts, faces = _tube()
    T = acap.deformation_gradients(verts, _twist(verts, [0, 90, 180, 270, 330]), faces)
    # Rotations of 0.5 rad of noise: on the smooth twist alone, propagation already finds what the refinement would,
    # so a feature without the refinement of notebook 02 would pass there; here the refinement changes vertices.
    T = acap.rotation_exp(np.random.default_rng(1).normal(scale=0.5, size=T.shape[:-1])) @ T
    _features_case(candidate, T, faces, "X of a rough rotation field (the twisted tube with 0.5 rad of noise per "
                   "vertex, where the refinement after the propagation changes representatives) against the library")


def _features_rigid(candidate):
    verts, faces = _tube()
    # The whole tube turned rigidly, so the root vertex rotates too, to 300 degrees: only the root following itself
    # in time (sequence=True, consistent_rotation_vectors' default) keeps its angle growing; a root left principal
    # in every frame jumps back to -60 degrees, and with it every vertex.
    axis = np.array([0.3, 0.4, 0.866]) / np.linalg.norm([0.3, 0.4, 0.866])
    R = acap.rotation_exp(np.deg2rad([0, 100, 200, 300])[:, None] * axis)
    T = acap.deformation_gradients(verts, np.einsum("nij,vj->nvi", R, verts), faces)
    _features_case(candidate, T, faces, "X of the tube turned rigidly to 300 degrees (the root rotates too: it must "
                   "follow itself from frame to frame) against the library")


def _rhs_inputs():
    verts, faces = _icosphere(1)
    geom = acap.rest_geometry(verts, faces)
    rng = np.random.default_rng(5)
    T = np.eye(3) + 0.3 * rng.normal(size=(3, len(verts), 3, 3))
    return geom, T


def _rhs_sums_to_zero(candidate):
    geom, T = _rhs_inputs()
    b = _array(candidate(geom, T.copy()), "b")
    if b.shape != (len(T), geom.rest.shape[0], 3):
        raise CheckFailed("b: wrong shape", expected=f"shape {(len(T), geom.rest.shape[0], 3)}",
                          obtained=f"shape {b.shape}")
    scale = np.abs(b).max()
    assert_close(b.sum(axis=1), np.zeros((len(T), 3)), "the sum of b over the vertices (each pair adds "
                 "+x to i and -x to j)", rtol=0, atol=1e-12 * max(scale, 1.0))


def _rhs_identity(candidate):
    geom, T = _rhs_inputs()
    eye = np.broadcast_to(np.eye(3), T.shape).copy()
    expected = np.broadcast_to(acap.laplacian(geom.W) @ geom.rest, (len(T),) + geom.rest.shape)
    assert_close(candidate(geom, eye), expected, "b for T = I (must be L p, the rest Laplacian times the rest "
                 "positions)", rtol=1e-10, atol=1e-12)


def _rhs_matches(candidate):
    geom, T = _rhs_inputs()
    assert_close(candidate(geom, T.copy()), acap.reconstruction_rhs(geom, T),
                 "b for random T against meshae.acap.reconstruction_rhs", rtol=1e-10, atol=1e-12)


# --- 04: Eq. 1 ------------------------------------------------------------------------------------------------

def _eq1_float64(params, faces, x):
    """Eq. 1 in float64 numpy: x W_point^T + (D^-1 A x) W_neighbour^T + b."""
    p = {k: np.asarray(v, np.float64) for k, v in params.items()}
    A = mesh.adjacency(faces, x.shape[1])
    M = (A.multiply(1.0 / np.asarray(A.sum(axis=1)))).tocsr()
    mean = np.stack([M @ xb for xb in x])
    return x @ p["w_point"].T + mean @ p["w_neighbour"].T + p["b"]


def _conv_params(d_in=4, d_out=3, seed=6):
    rng = np.random.default_rng(seed)
    return {"w_point": rng.normal(size=(d_out, d_in)), "w_neighbour": rng.normal(size=(d_out, d_in)),
            "b": rng.normal(size=d_out)}


def _adjoint_float64(params, faces, y):
    """L*(y) = y W_point + (M^T y) W_neighbour in float64 numpy, M = D^-1 A (the adjoint of Eq. 1's linear part)."""
    p = {k: np.asarray(v, np.float64) for k, v in params.items()}
    A = mesh.adjacency(faces, y.shape[1])
    M = (A.multiply(1.0 / np.asarray(A.sum(axis=1)))).tocsr()
    return y @ p["w_point"] + np.stack([M.T @ yb for yb in y]) @ p["w_neighbour"]


def _adjoint_identity(candidate):
    verts, faces = _icosphere(1)
    params = _conv_params()
    rng = np.random.default_rng(7)
    x, y = rng.normal(size=(2, len(verts), 4)), rng.normal(size=(2, len(verts), 3))
    lhs = float(np.vdot(_eq1_float64({**params, "b": np.zeros(3)}, faces, x), y))
    assert_close(float(np.vdot(x, _array(candidate(params, faces.copy(), y.copy()), "L*(y)"))), lhs,
                 "<x, L*(y)> against <L(x), y> on the icosphere (degrees 5 and 6; L without its bias)", rtol=1e-10,
                 atol=0)


def _adjoint_transposed_mean(candidate):
    verts, faces = _sheet(5, 4)
    params = _conv_params()
    y = np.random.default_rng(8).normal(size=(2, len(verts), 3))
    expected = _adjoint_float64(params, faces, y)
    assert_close(candidate(params, faces.copy(), y.copy()), expected, "L*(y) on a sheet with a boundary (degrees 2 "
                 "to 6: M^T weighs neighbour j of vertex i by 1/D_j, not 1/D_i)", rtol=1e-10,
                 atol=1e-12 * np.abs(expected).max())


def _adjoint_channels(candidate):
    verts, faces = _tube(6, 5)
    params = _conv_params(d_in=5, d_out=2, seed=9)
    y = np.random.default_rng(9).normal(size=(1, len(verts), 2))
    expected = _adjoint_float64(params, faces, y)
    assert_close(candidate(params, faces.copy(), y.copy()), expected, "L*(y) of a 5 -> 2 channel layer: 2 "
                 "channels back to 5 (the weights transposed)", rtol=1e-10, atol=1e-12 * np.abs(expected).max())


def _adjoint_reference(params, faces, y):
    import jax  # jax is imported by meshae.model anyway

    with jax.enable_x64():
        op = conv.neighbour_mean_operator(faces, np.shape(y)[1])
        p = {k: np.asarray(v, np.float64) for k, v in params.items()}
        return np.asarray(conv.conv_transposed(p, op, np.asarray(y, np.float64),
                                               np.zeros(p["w_point"].shape[1]), adjoint=True))


# --- 05: Lambda and Omega -------------------------------------------------------------------------------------

#: Lambda's ramp rounds three times; a float32 candidate (jnp) is within a few float32 epsilons of float64.
_LAMBDA_ATOL = 8 * float(np.finfo(np.float32).eps)


def _component_weights_reference(C, d, d_min=0.2, d_max=0.4):
    """Lambda_ik (K, V) as the library computes it: the rows of the (V, V) Lambda matrix at Eq. 6's centres."""
    V = len(d)
    centre = np.asarray(sparsity.centres(np.asarray(C, np.float32), V, np.shape(C)[1] // V))
    return np.asarray(sparsity.support_weights(d, d_min, d_max), np.float64)[centre]


def _lambda_breakpoints(candidate):
    x = np.array([0.0, 0.1, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 1.0])      # vertices 0..8 on a line
    d = np.full((10, 10), np.inf)                                        # vertex 9: another connected component
    d[:9, :9] = np.abs(x[:, None] - x[None])
    d[9, 9] = 0.0
    C = 0.1 * np.random.default_rng(4).uniform(0.5, 1.0, size=(3, 10, 2))
    C[[0, 1, 2], [0, 8, 9]] = (3.0, 4.0)                                # centres 0, 8 and 9 (norm 5)
    expected = [[0, 0, 0, 0.25, 0.5, 0.75, 1, 1, 1, 1], [1] * 8 + [0, 1], [1] * 9 + [0]]
    assert_close(candidate(C.reshape(3, 20), d.copy()), expected, "Lambda (K, V) of 3 components (mu = 2) "
                 "centred at vertices 0, 8 and 9, on a line at d = 0, 0.1, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 1 and "
                 "vertex 9 in another component (d = inf); d_min = 0.2, d_max = 0.4", rtol=0, atol=_LAMBDA_ATOL)


def _lambda_range(candidate):
    verts, _ = _icosphere(1)
    V, mu, K = len(verts), 9, 5
    d = np.linalg.norm(verts[:, None] - verts[None], axis=-1) / 2        # chords, largest 1
    C = 0.02 * np.random.default_rng(5).normal(size=(K, mu * V))
    centre = np.argmax(np.linalg.norm(C.reshape(K, V, mu), axis=2), axis=1)
    assert_close(candidate(C.copy(), d.copy(), d_min=0.1, d_max=0.5), np.clip((d[centre] - 0.1) / 0.4, 0, 1),
                 "Lambda (K, V) of a random C (K = 5, V = 42, mu = 9, vertex-major) with d_min = 0.1, d_max = 0.5",
                 rtol=0, atol=_LAMBDA_ATOL)


def _omega_hand(candidate):
    line_d = np.array([[0.0, 0.3, 1.0], [0.3, 0.0, 0.7], [1.0, 0.7, 0.0]])
    lam = np.clip((line_d - 0.2) / 0.2, 0, 1)
    C = np.array([[3.0, 4.0, 0.0, 1.0, 0.6, 0.8]])
    assert_close(candidate(C.copy(), lam.copy()), 1.5, "Omega of notebook 05's hand example (V = 3, mu = 2, "
                 "K = 1: 0 * 5 + 0.5 * 1 + 1 * 1)", rtol=0, atol=1e-6)
    C2 = np.concatenate([C, C[:, [4, 5, 2, 3, 0, 1]]])        # second component: centre at vertex 2
    # norms (1, 1, 5), centre 2, Lambda row at 2: (1, 1, 0) -> 2; the mean over k: (1.5 + 2) / 2
    assert_close(candidate(C2.copy(), lam.copy()), 1.75, "Omega of two components (centres 0 and 2): the mean "
                 "over k of sum_i Lambda_{i, c_k} ||C_k^i||", rtol=0, atol=1e-6)


def _omega_matches(candidate):
    verts, faces = _icosphere(1)
    V, mu, K = len(verts), 9, 5
    chord = np.linalg.norm(verts[:, None] - verts[None], axis=-1) / 2
    lam = np.clip((chord - 0.2) / 0.2, 0, 1)
    C = 0.02 * np.random.default_rng(8).normal(size=(K, mu * V))
    expected = float(np.mean(np.sum(lam[np.argmax(np.linalg.norm(C.reshape(K, V, mu), axis=2), axis=1)]
                                    * np.linalg.norm(C.reshape(K, V, mu), axis=2), axis=1)))
    assert_close(candidate(C.copy(), lam.copy()), expected, "Omega of a random C (K = 5, V = 42, mu = 9) in "
                 "float64", rtol=1e-5, atol=0)


# --- 06: Adam's step ------------------------------------------------------------------------------------------

def _adam_reference(params, grads, state, step, learning_rate=1e-3, b1=0.9, b2=0.999, eps=1e-8):
    """optax.adam's update of ``params`` (a dict of arrays) from its moments ``state = (m, v)`` after ``step - 1``
    steps, in float64 (JAX's x64 mode): (new params, (new m, new v))."""
    import jax  # jax is imported by meshae.model anyway
    import optax

    with jax.enable_x64():
        as64 = {k: np.asarray(v, np.float64) for k, v in params.items()}
        m, v = ({k: np.asarray(a, np.float64) for k, a in part.items()} for part in state)
        opt = optax.adam(learning_rate, b1=b1, b2=b2, eps=eps)
        inner = optax.ScaleByAdamState(count=np.asarray(step - 1, np.int32), mu=m, nu=v)
        opt_state = (inner,) + tuple(opt.init(as64)[1:])
        g = {k: np.asarray(a, np.float64) for k, a in grads.items()}
        updates, new_state = opt.update(g, opt_state, as64)
        new = optax.apply_updates(as64, updates)
        return ({k: np.asarray(a) for k, a in new.items()},
                tuple({k: np.asarray(a) for k, a in part.items()} for part in (new_state[0].mu, new_state[0].nu)))


def _adam_case(seed: int = 12):
    rng = np.random.default_rng(seed)
    params = {"w": rng.normal(size=(3, 4)), "b": rng.normal(size=4)}
    grads = [{k: rng.normal(scale=10.0 ** (1 - k2), size=a.shape) for k, a in params.items()} for k2 in range(5)]
    zeros = {k: np.zeros_like(a) for k, a in params.items()}
    return params, grads, (zeros, dict(zeros))


def _adam_result(candidate, params, g, state, step, what, **hyper):
    out = candidate({k: a.copy() for k, a in params.items()}, {k: a.copy() for k, a in g.items()},
                    tuple({k: a.copy() for k, a in part.items()} for part in state), step, **hyper)
    if not isinstance(out, (tuple, list)) or len(out) != 2 or not isinstance(out[1], (tuple, list)) \
            or len(out[1]) != 2:
        raise CheckFailed(f"{what}: adam_step must return (params, (m, v))", expected="(params, (m, v))",
                          obtained=_fmt(out))
    return out


def _adam_compare(candidate, steps, what, **hyper):
    params, grads, state = _adam_case()
    ours, theirs = (params, state), (params, state)
    for step, g in enumerate(grads[:steps], 1):
        ours = _adam_result(candidate, ours[0], g, ours[1], step, what, **hyper)
        theirs = _adam_reference(theirs[0], g, theirs[1], step, **hyper)
        for key in params:
            for label, a, b in (("m", ours[1][0], theirs[1][0]), ("v", ours[1][1], theirs[1][1]),
                                ("the parameters", ours[0], theirs[0])):
                if key not in a:
                    raise CheckFailed(f"{what}: {label} has no entry {key!r}", expected=sorted(b), obtained=sorted(a))
                assert_close(a[key], b[key], f"{label} [{key!r}] after step {step} {what}", rtol=1e-10, atol=1e-15)


def _adam_first(candidate):
    params, grads, state = _adam_case()
    new, _ = _adam_result(candidate, params, grads[0], state, 1, "at step 1")
    for key, g in grads[0].items():
        # from zero moments, bias correction makes m_hat = g and v_hat = g^2: a step of lr g / (|g| + eps)
        assert_close(new[key] - params[key], -1e-3 * g / (np.abs(g) + 1e-8), f"the first update of {key!r} "
                     "(from zero moments the bias-corrected step is -lr g / (|g| + eps))", rtol=1e-10, atol=1e-15)


def _adam_steps(candidate):
    _adam_compare(candidate, 5, "against optax.adam (gradients from 10 to 1e-3)")


def _adam_hyper(candidate):
    _adam_compare(candidate, 3, "with learning_rate=0.1, b1=0.5, b2=0.9, eps=1e-3", learning_rate=0.1, b1=0.5,
                  b2=0.9, eps=1e-3)


# --- 07: the component procedure ------------------------------------------------------------------------------

def _small_model(K: int = 4, seed: int = 0):
    """An untrained autoencoder on the 42-vertex icosphere (random weights, std 0.3) and random codes (8, K)."""
    import jax  # jax is imported by meshae.model anyway

    verts, faces = _icosphere(1)
    frames = _twist(verts, [0, 40, 80, 120], bend=0.2)
    feats = acap.features(verts, frames, faces)
    scaler = acap.FeatureScaler().fit(feats)
    params = net.init_params(jax.random.PRNGKey(seed), len(verts), K, std=0.3)
    params = jax.tree_util.tree_map(np.asarray, params)
    settings = {"n_components": K, "layers": 1, "weights": acap.DEFAULT_WEIGHTS}
    model = mm.Model(rest=verts, faces=faces, scaler=scaler, params=params, settings=settings)
    codes = np.random.default_rng(seed).normal(scale=2.0, size=(8, K))
    return model, codes


def _components_reference(model, codes, reference):
    comps = analysis.components(model, reference, codes=codes)
    return {"index": np.array([c.index for c in comps]), "latent": np.stack([c.latent for c in comps]),
            "strength": np.stack([c.strength for c in comps]), "distance": np.array([c.distance for c in comps]),
            "center": np.array([c.center for c in comps]), "positions": np.stack([c.positions for c in comps])}


_MODEL_CACHE: dict = {}


def _components_case(reference):
    if reference not in _MODEL_CACHE:
        model, codes = _small_model()
        _MODEL_CACHE[reference] = (model, codes, _components_reference(model, codes, reference))
    return _MODEL_CACHE[reference]


def _components_result(candidate, reference):
    model, codes, expected = _components_case(reference)
    out = candidate(model, codes.copy(), reference)
    if not isinstance(out, dict) or not set(expected) <= set(out):
        raise CheckFailed("the result must be a dict with keys " + ", ".join(expected),
                          expected=sorted(expected), obtained=sorted(out) if isinstance(out, dict) else _fmt(out))
    return out, expected


def _components_codes(candidate):
    out, expected = _components_result(candidate, 0)
    assert_equal(out["index"], expected["index"], "the latent dimensions, strongest first (by decreasing "
                 "distance)")
    assert_equal(out["latent"], expected["latent"], "the representative codes Z_ih (Z_r with entry i at the "
                 "farther training extreme), strongest first")


def _components_values(candidate):
    out, expected = _components_result(candidate, 3)
    assert_equal(out["index"], expected["index"], "the latent dimensions, strongest first (reference 3)")
    assert_equal(out["center"], expected["center"], "the centres c_k of Eq. 6, strongest first")
    assert_close(out["distance"], expected["distance"], "the distances ||X_ih - X_r|| (scaled features)",
                 rtol=1e-5, atol=1e-6 * expected["distance"].max())
    assert_close(out["strength"], expected["strength"], "the per-vertex strengths", rtol=1e-5,
                 atol=1e-6 * expected["strength"].max())
    assert_close(out["positions"], expected["positions"], "the representative shapes' positions", rtol=0,
                 atol=1e-5)


# --- 08: Eq. 9 ------------------------------------------------------------------------------------------------

_SYNTHESIS_CACHE: dict = {}


def _synthesis_case():
    if not _SYNTHESIS_CACHE:
        model, codes = _small_model()
        _SYNTHESIS_CACHE["case"] = (model, analysis.components(model, 0, codes=codes))
    return _SYNTHESIS_CACHE["case"]


def _synthesis_compare(candidate, weights, what):
    model, comps = _synthesis_case()
    expected = synthesis.synthesize(model, weights, components=comps).positions
    # the same float32 decoder (a few thousand roundings of numbers of size 1) and the float64 solve
    assert_close(candidate(model, comps, dict(weights)), expected, what, rtol=0,
                 atol=1e-5 * np.abs(expected).max())


def _synthesis_reference_shape(candidate):
    _synthesis_compare(candidate, {}, "the positions (V, 3) for no weights: the decode of the reference's code Z_r")


def _synthesis_representative(candidate):
    model, comps = _synthesis_case()
    c = comps[1]
    assert_close(candidate(model, comps, {c.index: 1.0}), c.positions, f"the positions for w = 1 on component "
                 f"{c.index}: its representative shape (Sec. 5)", rtol=0, atol=1e-5 * np.abs(c.positions).max())


def _synthesis_combination(candidate):
    model, comps = _synthesis_case()
    a, b = comps[0].index, comps[2].index
    _synthesis_compare(candidate, {a: 0.5, b: -1.5}, f"the positions for weights {{{a}: 0.5, {b}: -1.5}} against "
                       "meshae.synthesis.synthesize")


# --- 09: STED's spatial part ----------------------------------------------------------------------------------

#: float64's machine epsilon: STED is computed in float64.
EPS64 = float(np.finfo(np.float64).eps)


def _sted_case(seed: int = 11):
    """A bent tube twisted to 0, 90 and 200 degrees (3 frames) and a rough copy (noise of a tenth of an edge)."""
    verts, faces = _tube()
    truth = _twist(verts, [0, 90, 200])
    approx = truth + 0.012 * np.random.default_rng(seed).normal(size=truth.shape)
    return truth, approx, faces


def _sted_reference(truth, approx, faces, neighbourhood=2):
    return metrics.sted(truth, approx, faces, neighbourhood=neighbourhood, return_parts=True)[1]


def _sted_rigid(candidate):
    truth, _, faces = _sted_case()
    moved = truth @ _random_rotation(np.random.default_rng(12)).T + np.array([0.5, -1.0, 2.0])
    # every ed = l'/l - 1 is then a rounding error of a few eps, and so is their deviation
    assert_close(candidate(truth.copy(), moved, faces.copy()), 0.0, "STED_s of the truth rigidly moved (no edge "
                 "changes length: ed = 0 everywhere; compare lengths, not edge vectors)", rtol=0, atol=64 * EPS64)


def _sted_scaled(candidate):
    truth, _, faces = _sted_case()
    s, n_edges = 1.7, len(mesh.edges(faces))
    # ed = s - 1 on every edge, deviation 0; the one-pass variance sum(l ed^2)/sum(l) - m^2 (the library's) cancels
    # to within n_edges eps (s - 1)^2, whose square root bounds what is left
    assert_close(candidate(truth.copy(), s * truth, faces.copy()), 0.0, "STED_s of the truth scaled by 1.7 "
                 "(ed = 0.7 on every edge: the *relative* change has no deviation)", rtol=0,
                 atol=np.sqrt(n_edges * EPS64) * (s - 1))


def _sted_matches(candidate):
    truth, approx, faces = _sted_case()
    assert_close(candidate(truth.copy(), approx.copy(), faces.copy()), _sted_reference(truth, approx, faces),
                 "STED_s of a rough copy of a twisted tube (3 frames, neighbourhood 2) against the spatial part of "
                 "meshae.metrics.sted (edge-length weights, the mean over frames and vertices)", rtol=1e-10, atol=0)


def _sted_rings(candidate):
    truth, approx, faces = _sted_case()
    for rings in (1, 3):
        assert_close(candidate(truth.copy(), approx.copy(), faces.copy(), neighbourhood=rings),
                     _sted_reference(truth, approx, faces, rings), f"STED_s with neighbourhood={rings} (edges with "
                     f"both ends within {rings} hops of the vertex) against meshae.metrics.sted", rtol=1e-10, atol=0)


# --- 10: farthest-point sampling ------------------------------------------------------------------------------

def _u_tube(seed: int = 13):
    """The tube bent into a U of length 1 (its ends 2/pi apart in space, 1 apart along it), slightly jittered so that
    no two distances tie: the farthest vertex along the surface is not the farthest in space."""
    verts, faces = _tube(8, 17)
    phi = np.pi * verts[:, 0]
    axis = np.stack([np.sin(phi), 1 - np.cos(phi), np.zeros_like(phi)], axis=1) / np.pi
    normal = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], axis=1)
    bent = axis + verts[:, 1:2] * normal + verts[:, 2:3] * np.array([0.0, 0.0, 1.0])
    return bent + 0.003 * np.random.default_rng(seed).uniform(-1, 1, bent.shape), faces


def _fps_reference(verts, faces, n, seed=0):
    """meshae.control.farthest_point_samples, and the covering radius after each pick (from geodesic.from_sources)."""
    chosen = control.farthest_point_samples(verts, faces, n, seed)
    D = geodesic.from_sources(verts, faces, chosen)
    return chosen, np.minimum.accumulate(D, axis=0).max(axis=1)


def _fps_call(candidate, n, seed=0):
    verts, faces = _u_tube()
    chosen, radii = _pair(candidate(verts.copy(), faces.copy(), n, seed=seed), "farthest_points(...)")
    expected = _fps_reference(verts, faces, n, seed)
    return np.asarray(chosen), radii, expected


def _fps_first(candidate):
    for seed in (0, 5):
        chosen, _, (expected, _) = _fps_call(candidate, 3, seed)
        assert_equal(chosen[:1], expected[:1], f"the first vertex with seed={seed} (must be "
                     f"np.random.default_rng(seed).integers(V))")


def _fps_indices(candidate):
    chosen, _, (expected, _) = _fps_call(candidate, 12)
    assert_equal(chosen, expected, "12 vertices on a U-shaped tube against meshae.control.farthest_point_samples "
                 "(each the farthest from those before, in *geodesic* distance: its ends are near in space)")


def _fps_radii(candidate):
    _, radii, (_, expected) = _fps_call(candidate, 12)
    # the same float64 distances, compared and kept by min and max: nothing is rounded
    assert_close(radii, expected, "the covering radii: after pick k, the largest geodesic distance from any vertex "
                 "to the nearest of the first k picks", rtol=0, atol=0)


# --- the registry ---------------------------------------------------------------------------------------------

EXERCISES: dict[str, Exercise] = {e.name: e for e in [
    Exercise("edge_terms", "01", "edge_terms", "edge_terms(rest, frames, W)",
             "A_i = sum_j c_ij e_ij e_ij^T (V, 3, 3) and B_{m,i} = sum_j c_ij e'_ij e_ij^T (N, V, 3, 3)",
             _edge_terms_reference,
             (Check("a similarity: B_i = s Q A_i", _edges_similarity),
              Check("matches the library without the normal row", _edges_matches),
              Check("every pair of W, with its weight", _edges_weights))),
    Exercise("normal_row", "01", "normal_row",
             "normal_row(rest, frames, faces, W, normal_weight=1.0, deformed_length=True)",
             "the normal row's terms omega_i g_i g_i^T (V, 3, 3) and omega_i g'_{m,i} g_i^T (N, V, 3, 3)",
             _normal_row_reference,
             (Check("a similarity comes back exactly", _row_similarity),
              Check("planar 1-rings: matches the library", _row_flat),
              Check("deg_i and h_i from the mesh edges", _row_degree),
              Check("normal_weight is honoured", _row_normal_weight),
              Check("deformed_length=False: the rest length", _row_rest_length))),
    Exercise("polar", "01", "polar_newton", "polar_newton(T)",
             "T = R S by Newton's iteration X <- (X + X^-T) / 2 from X = T, for det T > 0; batched",
             acap.polar,
             (Check("R proper rotation, S symmetric, R S = T", _polar_properties),
              Check("matches the SVD, badly conditioned T included", _polar_matches),
              Check("any leading axes", _polar_batched))),
    Exercise("propagate", "02", "propagate", "propagate(w, theta, free, graph, root=0, sequence=True)",
             "breadth-first propagation of the 2 pi k representatives",
             acap.propagate,
             (Check("an animation twisted past 180 degrees", _propagate_sequence),
              Check("unordered poses (sequence=False), another root", _propagate_unordered),
              Check("one root per connected component", _propagate_components))),
    Exercise("features", "03", "scaled_features", "scaled_features(R, S, faces)",
             "the scaled feature X = {r~, s~} of Sec. 3, (N, V, 9): consistent r, S00..S22, each block to "
             "[-0.95, 0.95]",
             _scaled_features_reference,
             (Check("the rest shape: constant channels", _features_rest),
              Check("channel order of S", _features_channels),
              Check("one range per block", _features_blocks),
              Check("matches the library past 180 degrees", _features_matches),
              Check("refined, on a rough field", _features_rough),
              Check("the root past 180 degrees in time", _features_rigid))),
    Exercise("reconstruction_rhs", "03", "reconstruction_rhs", "reconstruction_rhs(geom, T)",
             "b_i = sum_j c_ij (T_i + T_j)/2 (p_i - p_j), (N, V, 3)",
             acap.reconstruction_rhs,
             (Check("b sums to zero", _rhs_sums_to_zero),
              Check("T = I gives L p", _rhs_identity),
              Check("matches the library on random T", _rhs_matches))),
    Exercise("adjoint", "04", "adjoint_layer", "adjoint_layer(params, faces, y)",
             "the adjoint of Eq. 1's linear part, L*(y) = y W_point + (M^T y) W_neighbour, (B, V, d_in)",
             _adjoint_reference,
             (Check("the adjoint identity", _adjoint_identity),
              Check("M^T, on a mesh with a boundary", _adjoint_transposed_mean),
              Check("the weights transposed: d_out channels back to d_in", _adjoint_channels))),
    Exercise("support_weights", "05", "component_weights", "component_weights(C, d, d_min=0.2, d_max=0.4)",
             "Lambda_ik of Eq. 5 around each component's centre c_k of Eq. 6, (K, V)",
             _component_weights_reference,
             (Check("breakpoints and inf", _lambda_breakpoints),
              Check("other d_min, d_max; centres of a random C", _lambda_range))),
    Exercise("omega", "05", "omega", "omega(C, lam)",
             "Omega of Eq. 4: (1/K) sum_k sum_i Lambda_{i, c_k} ||C_k^i||",
             lambda C, lam: float(sparsity.omega(C, lam)),
             (Check("the hand examples", _omega_hand),
              Check("a random C", _omega_matches))),
    Exercise("adam", "06", "adam_step",
             "adam_step(params, grads, state, step, learning_rate=1e-3, b1=0.9, b2=0.999, eps=1e-8)",
             "one step of Adam (Kingma and Ba 2015), the authors' optimiser: moments, bias correction, update",
             _adam_reference,
             (Check("the first step from zero moments", _adam_first),
              Check("five steps against optax.adam", _adam_steps),
              Check("learning_rate, b1, b2 and eps are honoured", _adam_hyper))),
    Exercise("components", "07", "my_components", "my_components(model, codes, reference)",
             "Sec. 5: each latent dimension's representative code, strength, distance, centre, shape",
             _components_reference,
             (Check("representative codes and ranking", _components_codes),
              Check("strength, distance, centre, positions", _components_values))),
    Exercise("synthesis", "08", "my_synthesis", "my_synthesis(model, comps, weights)",
             "Eq. 9's code, decoded by the network, unscaled and solved for positions (V, 3)",
             lambda model, comps, weights: synthesis.synthesize(model, weights, components=comps).positions,
             (Check("no weights: the reference's decode", _synthesis_reference_shape),
              Check("w = 1: the representative shape", _synthesis_representative),
              Check("two components, one extrapolated", _synthesis_combination))),
    Exercise("sted_spatial", "09", "sted_spatial", "sted_spatial(truth, approx, faces, neighbourhood=2)",
             "STED_s: the mean over frames and vertices of the edge-length weighted deviation of l'/l - 1 over "
             "each vertex's neighbourhood",
             _sted_reference,
             (Check("a rigid motion costs nothing", _sted_rigid),
              Check("a uniform scaling costs nothing", _sted_scaled),
              Check("matches the library on a rough copy", _sted_matches),
              Check("the neighbourhood radius is honoured", _sted_rings))),
    Exercise("farthest_points", "10", "farthest_points", "farthest_points(verts, faces, n, seed=0)",
             "farthest-point sampling in geodesic distance: the (n,) vertices and the (n,) covering radii",
             _fps_reference,
             (Check("the first vertex from the seed", _fps_first),
              Check("matches the library on a U-shaped tube", _fps_indices),
              Check("the covering radii", _fps_radii))),
]}


# --- running an exercise's checks -----------------------------------------------------------------------------

def _arrays_in(value, path: str, depth: int = 0):
    """(path, array) for every writable numpy array reachable from an argument: itself, or inside dicts, lists,
    tuples, dataclasses (a RestGeometry, a Model) and scipy sparse matrices. JAX arrays are immutable: skipped."""
    if depth > 4:
        return
    if isinstance(value, np.ndarray):
        if value.flags.writeable and value.dtype != object:
            yield path, value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _arrays_in(v, f"{path}[{k!r}]", depth + 1)
    elif isinstance(value, (list, tuple)):
        for k, v in enumerate(value):
            yield from _arrays_in(v, f"{path}[{k}]", depth + 1)
    elif hasattr(value, "__dataclass_fields__") and not isinstance(value, type):
        for k in value.__dataclass_fields__:
            yield from _arrays_in(getattr(value, k, None), f"{path}.{k}", depth + 1)
    elif hasattr(value, "tocsr") and isinstance(getattr(value, "data", None), np.ndarray):   # scipy sparse
        for part in ("data", "indices", "indptr", "row", "col", "offsets"):   # CSR/CSC, COO and DIA keep these
            if isinstance(getattr(value, part, None), np.ndarray):
                yield from _arrays_in(getattr(value, part), f"{path}.{part}", depth + 1)


def _unchanged_inputs(function: str, candidate):
    """``candidate``, raising :class:`CheckFailed` when a call writes into one of its arguments.

    The checks hand every candidate copies, so a function that overwrites its input (``d[d < d_min] = 0`` on the
    caller's array, ``w *= theta``) could still return the right values; in the notebook the same call corrupts the
    caller's data: the library's result it is then compared with, and every later cell."""
    import functools
    import inspect

    try:
        names = list(inspect.signature(candidate).parameters)
    except (TypeError, ValueError):
        names = []

    @functools.wraps(candidate)
    def call(*args, **kwargs):
        labelled = [(names[k] if k < len(names) else f"argument {k + 1}", a) for k, a in enumerate(args)]
        before = [(p, a, a.copy()) for label, v in labelled + list(kwargs.items()) for p, a in _arrays_in(v, label)]
        result = candidate(*args, **kwargs)
        for p, a, kept in before:
            if a.shape != kept.shape or not np.array_equal(a, kept, equal_nan=a.dtype.kind in "fc"):
                changed = np.argwhere(~((a == kept) | ((a != a) & (kept != kept)))) if a.shape == kept.shape else []
                idx = tuple(int(i) for i in changed[0]) if len(changed) else None
                raise CheckFailed(
                    f"{function} changed its input {p} in place: the caller's array is overwritten (in the notebook "
                    "that corrupts what later cells read); compute into new arrays, or work on a copy",
                    expected=f"{p} unchanged",
                    obtained=(f"{len(changed)} of {kept.size} entries changed, e.g. at index {idx}: "
                              f"{_fmt(kept[idx])} -> {_fmt(a[idx])}" if idx is not None else
                              f"shape {kept.shape} -> {a.shape}"),
                    tolerance="exact")
        return result

    return call


def _where(err: BaseException) -> str:
    """The innermost frame outside this module: where a candidate raised."""
    frames = [f for f in traceback.extract_tb(err.__traceback__) if not f.filename.endswith("checks.py")]
    if not frames:
        return ""
    f = frames[-1]
    return f" (in {f.name}, {f.filename} line {f.lineno}: {(f.line or '').strip()[:100]})"


def _run_check(check: Check, candidate, function: str) -> dict:
    """One check's entry of the report; ``message`` "open" when the candidate still raises NotImplementedError."""
    entry = {"check": check.name, "passed": False, "message": "", "expected": None, "obtained": None,
             "tolerance": None}
    try:
        check.run(candidate)
    except CheckFailed as err:
        entry.update(err.as_dict())
        return entry
    except NotImplementedError:
        entry["message"] = "open"
        return entry
    except Exception as err:   # noqa: BLE001  (the candidate's own bug, reported)
        entry["message"] = f"{function} raised {type(err).__name__}: {err}"[:400] + _where(err)
        return entry
    entry["passed"] = True
    return entry


def run_exercise(name: str, candidate) -> dict:
    """Run every check of exercise ``name`` on ``candidate``; a JSON-ready report.

    ``{"exercise", "function", "passed", "status", "message", "checks": [{"check", "passed", "message",
    "expected", "obtained", "tolerance"}]}``; ``status`` is ``"passed"``, ``"failed"``, ``"open"`` (the function
    still raises NotImplementedError) or ``"missing"`` (no such function). A candidate's own exceptions are
    reported as failed checks, never raised; after NotImplementedError the remaining checks are not run.
    """
    ex = EXERCISES[name]
    report = {"exercise": name, "function": ex.function, "passed": False, "status": "failed", "message": "",
              "checks": []}
    if candidate is None or not callable(candidate):
        report.update(status="missing", message=f"no function {ex.function} in the notebook")
        return report
    candidate = _unchanged_inputs(ex.function, candidate)
    for check in ex.checks:
        entry = _run_check(check, candidate, ex.function)
        report["checks"].append(entry)
        if entry["message"] == "open":
            entry["message"] = "not run: the exercise is open"
            report.update(status="open", message=f"not done yet: {ex.function} still raises NotImplementedError "
                                                 "(replace '# YOUR CODE HERE' and the raise with your code)")
            break
    report["passed"] = bool(report["checks"]) and all(c["passed"] for c in report["checks"])
    if report["passed"]:
        report["status"] = "passed"
    elif report["status"] == "failed":
        bad = [c for c in report["checks"] if not c["passed"]]
        report["message"] = f"{len(bad)} of {len(ex.checks)} checks failed"
    return report


# --- what a student reads ---------------------------------------------------------------------------------------

def _check_lines(check: dict, said: set) -> list[str]:
    """The lines of one failed check; an exception already said for an earlier check is said once."""
    if check.get("expected") is None and check["message"] in said:
        return [f"  check '{check['check']}': the same error"]
    said.add(check["message"])
    out = [f"  check '{check['check']}': {check['message']}"]
    if check.get("expected") is not None:
        out += [f"    expected:  {check['expected']}", f"    obtained:  {check['obtained']}"]
    if check.get("tolerance"):
        out.append(f"    tolerance: {check['tolerance']}")
    return out


def format_feedback(report: dict) -> str:
    """A :func:`run_exercise` report as the text a student acts on: per failed check, expected, obtained and
    the tolerance."""
    head = f"exercise {report['exercise']} ({report['function']}): "
    if report["passed"]:
        return head + f"all {len(report['checks'])} checks passed"
    out, said = [head + f"FAILED: {report['message']}"], set()
    for c in report["checks"]:
        if not c["passed"] and not c["message"].startswith("not run"):
            out += _check_lines(c, said)
    return "\n".join(out)


class ExerciseFailed(AssertionError):
    """Raised by :func:`grade` for an exercise not passed: nbgrader counts a graded cell that raises as 0 points."""


def grade(name: str, candidate) -> None:
    """The body of exercise ``name``'s graded test cell: run its checks on ``candidate`` and print the feedback.

    Prints the feedback when every check passes; raises :class:`ExerciseFailed` (its message
    is the feedback) otherwise, so that ``nbgrader autograde`` gives the cell its points only for a full pass.
    """
    report = run_exercise(name, candidate)
    text = format_feedback(report)
    if not report["passed"]:
        raise ExerciseFailed(text)
    print(text)
