"""SPLOCS: sparse localized deformation components (Neumann, Varanasi, Wenger, Wacker, Magnor and Theobalt,
"Sparse Localized Deformation Components", SIGGRAPH Asia 2013), the linear baseline of Tan et al. (Sec. 6).

The animation's displacements from a rest shape, X (N frames, V vertices, 3), are factored as X ~ W C with
weights W (N, K) and components C (K, V, 3) that are sparse and localized: each C_k is pushed to zero away
from a centre vertex by a geodesically growing group-l1 penalty. The steps follow the authors' reference code
(github.com/tneumann/splocs, ``splocs.py``; its settings in ``docs/authors-code.md``, "SPLOCS baseline"); where
this module departs from it, the docstring of :func:`splocs` says so and why.

Objective (in the scaled units of the data, see :func:`splocs`)::

    E(W, C) = 1/2 ||X - W C||_F^2 + sum_k sum_i Lambda_ik ||C_k^i||_2,
    Lambda_ik = lambda * phi(d(i, c_k)),    phi(d) = clip((d - d_min) / (d_max - d_min), 0, 1)

(the paper's Eqs. 2-5; phi is the same ramp as Tan et al.'s Eq. 5), subject to the weight constraint
W_mk >= 0, max_m W_mk = 1 for every component k (or max_m |W_mk| = 1 with ``nonnegative=False``).
The 1/2 is the reference code's: its ADMM (x-update ``(W^T W + rho I) C = W^T X + rho (Z - U)``, shrink
``1 - Lambda / (rho ||x||)``) minimises exactly this E in C, although it prints ||X - W C||^2 + Omega.

Taught in notebook 09 (``09_evaluation.ipynb``).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from . import geodesic
from .errors import MeshError

#: Squared norm (scaled units) below which a component counts as zero, as in the reference code: its weights
#: are then left as they are (any weights are optimal for a zero component).
ZERO_COMPONENT = 1e-8

#: How :func:`splocs` moves the centres of the support maps between outer iterations.
RECENTRE = ("safeguarded", "reference", "fixed")


# --------------------------------------------------------------------------------------------------- pieces

def support_penalty(d, d_min: float, d_max: float) -> np.ndarray:
    """phi(d) = clip((d - d_min) / (d_max - d_min), 0, 1): 0 near the centre, 1 far away (Eq. 5); inf -> 1."""
    return np.clip((np.asarray(d, np.float64) - d_min) / (d_max - d_min), 0.0, 1.0)


def project_weights(w, nonnegative: bool = True) -> np.ndarray:
    """Euclidean projection of weight columns onto the SPLOCS constraint set, column by column.

    w: (N,) or (N, K). With ``nonnegative`` the set is {w >= 0, max_m w_m = 1}; otherwise {max_m |w_m| = 1}.
    The projection clips every entry into [0, 1] (or [-1, 1]) and sets the largest entry (largest |entry|)
    to 1 (to its sign): of the sets {w_j = 1, 0 <= w <= 1} whose union is the constraint set, the nearest
    is the one of j = argmax, because (x - 1)^2 - dist(x, [0, 1])^2 does not increase with x.
    (The reference code divides by the maximum instead, which is not a projection: see :func:`splocs`.)
    """
    w = np.asarray(w, np.float64)
    flat = w.reshape(len(w), -1)
    key = flat if nonnegative else np.abs(flat)
    out = np.clip(flat, 0.0 if nonnegative else -1.0, 1.0)
    top = np.argmax(key, axis=0)
    cols = np.arange(flat.shape[1])
    out[top, cols] = 1.0 if nonnegative else np.where(flat[top, cols] < 0, -1.0, 1.0)
    return out.reshape(w.shape)


def _reference_normalise(w: np.ndarray) -> np.ndarray:
    """The reference code's ``project_weight``: clip below at 0, divide by the maximum (used at initialisation)."""
    w = np.maximum(w, 0.0)
    top = w.max()
    return w / top if top > 0 else w


def _group_norms(x) -> np.ndarray:
    """||x_k^i||_2 over the last axis: (K, V, 3) -> (K, V)."""
    return np.sqrt(np.einsum("kvc,kvc->kv", x, x))


def prox_group_l1(x, lam, beta: float) -> np.ndarray:
    """Proximal map of beta sum_ki lam_ki ||x_k^i||_2: x * max(0, 1 - beta lam / ||x||), per vertex group.

    x: (K, V, 3); lam: (K, V). Groups with ||x|| = 0 stay 0.
    """
    norm = _group_norms(x)
    # max(0, 1 - b / n) = max(0, n - b) / n, which stays finite (and 0) where n = 0
    shrink = np.maximum(norm - beta * lam, 0.0) / np.maximum(norm, np.finfo(np.float64).tiny)
    return x * shrink[..., None]


def objective(X, W, C, lam) -> tuple[float, float]:
    """(data, penalty) = (1/2 ||X - W C||_F^2, sum_ki lam_ki ||C_k^i||_2); X (N, V, 3), W (N, K), C (K, V, 3)."""
    R = (X - np.tensordot(W, C, axes=(1, 0))).ravel()
    return 0.5 * float(R @ R), float(np.sum(lam * _group_norms(C)))


def update_weights(X, W, C, nonnegative: bool = True) -> np.ndarray:
    """One sweep of block coordinate descent on the columns of W, each exactly minimised given the others.

    Column k minimises ||X - W C||^2 = ||c_k||^2 ||w_k - opt_k||^2 + const over the constraint set, with
    opt_k = w_k + R c_k / ||c_k||^2 (R the current residual), so the exact minimiser is
    :func:`project_weights` (opt_k). Everything runs in the K-dimensional Gram form, R c_k =
    (X C^T)_k - W (C C^T)_k, so a sweep costs O(N K^2) after one O(N K V) product.
    Returns a new (N, K) array; columns of (near) zero components are left unchanged.
    """
    K = len(C)
    Cf = C.reshape(K, -1)
    gram = Cf @ Cf.T
    XC = X.reshape(len(X), -1) @ Cf.T
    W = np.array(W, dtype=np.float64)
    for k in range(K):
        if gram[k, k] <= ZERO_COMPONENT:
            continue
        opt = W[:, k] + (XC[:, k] - W @ gram[:, k]) / gram[k, k]
        W[:, k] = project_weights(opt, nonnegative)
    return W


def update_components(X, W, C, lam, U, rho: float, n_iter: int):
    """ADMM on min_C 1/2 ||X - W C||^2 + sum lam ||C_k^i|| for fixed W (the reference code's splitting).

    x-update: (W^T W + rho I) C = W^T X + rho (Z - U), one Cholesky factor shared by all 3V right-hand sides
    (applied as the K x K inverse formed from it once per call: one matrix product per iteration; the matrix
    is well conditioned, its eigenvalues lie in [rho, rho + ||W||^2]);
    z-update: Z = prox(C + U) with shrink max(0, 1 - lam / (rho ||.||)) (:func:`prox_group_l1`);
    u-update: U += C - Z. Starts from Z = C and the given scaled dual U (carried over between outer
    iterations, as the reference does). Returns (Z, U): Z, the sparse iterate, is the new C.
    """
    K = len(C)
    shape = C.shape
    inverse = cho_solve(cho_factor(W.T @ W + rho * np.eye(K)), np.eye(K))
    WtX = W.T @ X.reshape(len(X), -1)
    Z = C.copy()
    for _ in range(n_iter):
        Cx = (inverse @ (WtX + rho * (Z - U).reshape(K, -1))).reshape(shape)
        Z = prox_group_l1(Cx + U, lam, 1.0 / rho)
        U = U + Cx - Z
    return Z, U


# --------------------------------------------------------------------------------------------------- checks

def _check_inputs(X, rest, faces, n_components):
    X = np.asarray(X, np.float64)
    if X.ndim != 3 or len(X) < 1:
        raise MeshError(f"splocs: frames must be (N, V, c) with N >= 1, got shape {X.shape}")
    if not np.isfinite(X).all():
        raise MeshError("splocs: the frames contain NaN or inf")
    rest = X[0] if rest is None else np.asarray(rest, np.float64)
    if rest.shape != X.shape[1:]:
        raise MeshError(f"splocs: rest must have the frames' shape {X.shape[1:]}, got shape {rest.shape}")
    if not np.isfinite(rest).all():
        raise MeshError("splocs: the rest shape contains NaN or inf")
    V = X.shape[1]
    if isinstance(n_components, bool) or not isinstance(n_components, (int, np.integer)):
        raise ValueError(f"splocs: n_components must be an integer, got {n_components!r}")
    if not 1 <= n_components <= V:
        raise ValueError(f"splocs: n_components must be between 1 and the vertex count {V}, got {n_components}")
    return X, rest, np.asarray(faces)


def _unit_cube_scale(rest: np.ndarray) -> float:
    """Largest side of the rest shape's bounding box: dividing by it fits the mesh into the unit cube."""
    side = float(np.max(rest.max(axis=0) - rest.min(axis=0)))
    if side <= 0:
        raise MeshError("splocs: the rest shape has zero extent, so its geodesic distances cannot be normalised")
    return side


# --------------------------------------------------------------------------------------------------- method

def splocs(X, rest, faces, n_components: int = 50, *, d_min: float = 0.1, d_max: float = 0.7,
           sparsity: float = 2.0, rho: float = 10.0, n_iter: int = 10, n_admm: int = 10,
           nonnegative: bool = True, recentre: str = "safeguarded", progress: bool = False,
           mesh=None) -> dict:
    """Sparse localized deformation components of an animation (Neumann et al. 2013), reference defaults.

    Parameters
    ----------
    X : (N, V, 3) vertex positions of the N training shapes (any units).
    rest : (V, 3) rest shape, or None for the first frame (the reference code's ``rest_shape = "first"``).
    faces : (F, 3) triangles of the rest mesh (geodesic distances are computed on it).
    n_components : K, 1 <= K <= V (ValueError otherwise).
    d_min, d_max : support distances of the ramp phi (Eq. 5 of Tan et al.; Neumann's Sec. 3.3), on geodesic
        distances divided by the largest side of the rest's bounding box (the reference scales the animation
        into a unit cube instead: the same for the ramp).
    sparsity, rho : lambda, the weight of the group-l1 penalty; the ADMM penalty parameter.
    n_iter, n_admm : outer iterations and ADMM iterations per outer iteration.
    nonnegative : weight constraint {W >= 0, max_m W_mk = 1} (the reference's) or {max_m |W_mk| = 1}.
    recentre : how centres move between outer iterations (:func:`move_centres`): ``"safeguarded"`` (default),
        ``"reference"`` (always, as the reference code: the objective can then rise at a move) or ``"fixed"``.
    progress : print the objective after every outer iteration.
    mesh : (V, 3) positions on which geodesics are measured; default ``rest``. Needed when X is not
        positions (ACAP features: X (N, V, 9) and ``rest`` the identity feature).

    Algorithm, one function per step (departures from the reference code marked)
    ------------------------------------------------------------------------------
    1. :func:`_scaled_displacements`: D = (X - rest) / std(X - rest), as the reference; components come back
       unscaled.
    2. :func:`initialise`: the reference's greedy start, K rank-1 fits within support maps (:class:`SupportMaps`).
    3. ``n_iter`` outer iterations: (a) :func:`update_weights`, one sweep of exact block coordinate descent
       (departure: the reference divides the clipped optimum by its maximum, which is not a minimiser and can
       raise E; :func:`project_weights` is the exact projection); (b) :func:`move_centres` (departure: by
       default a move is kept only where it does not raise the component's penalty); (c)
       :func:`safeguarded_components`, ``n_admm`` ADMM iterations (departure: a result that raises E is
       refused). Every step then lowers one function of (W, C, centres), the tracked objective.

    Returns
    -------
    dict with
      ``components`` (K, V, 3) in the units of X (displacements from ``rest``), ``weights`` (N, K),
      ``rest`` (V, 3), ``scale`` (s, the factor the data were multiplied by), ``centres`` (K,) vertex ids,
      ``support`` (K, V) the penalty maps phi around the centres (Lambda = sparsity * support),
      ``objective`` (n_iter + 1,) E after initialisation and after every outer iteration (scaled units),
      ``data_term``, ``penalty_term`` its parts, ``rejected`` (n_iter,) ADMM results refused,
      ``centre_moves_rejected`` (n_iter,) counts, ``timings`` (seconds by step, total) and ``params``.
    """
    t_start = time.perf_counter()
    X, rest, faces = _check_inputs(X, rest, faces, n_components)
    _check_settings(d_min, d_max, recentre, sparsity, rho)
    K = int(n_components)
    D, scale = _scaled_displacements(X, rest)
    timings = {"geodesics": 0.0, "init": 0.0, "weights": 0.0, "admm": 0.0}
    support_maps = SupportMaps(_surface(rest, mesh), faces, d_min, d_max, timings)

    t = time.perf_counter()
    W, C, centres = initialise(D, K, support_maps, nonnegative)
    timings["init"] = time.perf_counter() - t - timings["geodesics"]

    support = support_maps(centres)
    data, pen = objective(D, W, C, sparsity * support)
    history = {"data_term": [data], "penalty_term": [pen], "rejected": [], "centre_moves_rejected": []}
    U = np.zeros_like(C)
    for it in range(n_iter):
        W, C, U, centres, support = _outer_iteration(D, W, C, U, centres, support, support_maps, history, timings,
                                                     sparsity=sparsity, rho=rho, n_admm=n_admm,
                                                     nonnegative=nonnegative, recentre=recentre)
        if progress:
            data, pen = history["data_term"][-1], history["penalty_term"][-1]
            print(f"splocs iteration {it + 1:3d}: E = {data + pen:.6f} (data {data:.6f}, penalty {pen:.6f})"
                  + (" [ADMM step rejected]" if history["rejected"][-1] else ""))
    timings["total"] = time.perf_counter() - t_start
    data_hist, pen_hist = np.array(history["data_term"]), np.array(history["penalty_term"])
    return {
        "components": C / scale, "weights": W, "rest": rest.copy(), "scale": scale, "centres": centres,
        "support": support, "objective": data_hist + pen_hist, "data_term": data_hist, "penalty_term": pen_hist,
        "rejected": np.array(history["rejected"], bool),
        "centre_moves_rejected": np.array(history["centre_moves_rejected"], np.int64), "timings": timings,
        "params": {"n_components": K, "d_min": d_min, "d_max": d_max, "sparsity": sparsity, "rho": rho,
                   "n_iter": n_iter, "n_admm": n_admm, "nonnegative": nonnegative, "recentre": recentre},
    }


def _outer_iteration(D, W, C, U, centres, support, support_maps, history: dict, timings: dict, *, sparsity, rho,
                     n_admm, nonnegative, recentre):
    """Step 3 once: weights, centres, components; appends each part of E and what was refused to ``history``
    and the seconds to ``timings``. Returns (W, C, U, centres, support)."""
    t = time.perf_counter()
    W = update_weights(D, W, C, nonnegative)
    timings["weights"] += time.perf_counter() - t
    centres, support, n_refused = move_centres(C, centres, support, support_maps, recentre)
    t = time.perf_counter()
    C, U, (data, pen), refused = safeguarded_components(D, W, C, sparsity * support, U, rho, n_admm)
    timings["admm"] += time.perf_counter() - t
    for key, value in (("data_term", data), ("penalty_term", pen), ("rejected", refused),
                       ("centre_moves_rejected", n_refused)):
        history[key].append(value)
    return W, C, U, centres, support


def _surface(rest, mesh) -> np.ndarray:
    """Where geodesics are measured: the rest positions, or ``mesh`` when X holds other per-vertex data (SPLOCS
    on ACAP features, where "rest" is the identity feature)."""
    surface = rest if mesh is None else np.asarray(mesh, np.float64)
    if surface.shape != (len(rest), 3):
        raise MeshError(f"splocs: the mesh for geodesics must be ({len(rest)}, 3), got shape {surface.shape}")
    return surface


def _check_settings(d_min, d_max, recentre, sparsity, rho) -> None:
    if not 0 <= d_min < d_max:
        raise ValueError(f"splocs: need 0 <= d_min < d_max, got {d_min}, {d_max}")
    if recentre not in RECENTRE:
        raise ValueError(f"splocs: recentre must be one of {RECENTRE}, got {recentre!r}")
    for name, value in (("sparsity", sparsity), ("rho", rho)):
        if not value >= 0 or (name == "rho" and value == 0):
            raise ValueError(f"splocs: {name} must be {'positive' if name == 'rho' else '>= 0'}, got {value}")


def _scaled_displacements(X, rest) -> tuple[np.ndarray, float]:
    """Step 1: D = (X - rest) s with s = 1 / std(X - rest); returns (D, s)."""
    D = X - rest[None]
    spread = float(np.std(D))
    if spread == 0:
        raise MeshError("splocs: every frame equals the rest shape; there is no deformation to decompose")
    return D * (1.0 / spread), 1.0 / spread


class SupportMaps:
    """``support_maps(centres) -> (len(centres), V)``: phi of the geodesic distances from each centre on
    ``surface`` (divided by its bounding box's largest side), one heat-method factorisation, each centre's
    distances computed once (centres arrive one by one: the greedy start, then the moves). Adds its seconds to
    ``timings["geodesics"]``."""

    def __init__(self, surface, faces, d_min: float, d_max: float, timings: dict):
        self.unit, self.d_min, self.d_max = _unit_cube_scale(surface), d_min, d_max
        self.timings, self.maps = timings, {}
        t = time.perf_counter()
        self.distances_from = geodesic.source_distances(surface, faces)
        timings["geodesics"] += time.perf_counter() - t

    def __call__(self, centres) -> np.ndarray:
        new = sorted({int(c) for c in centres} - self.maps.keys())
        if new:
            t = time.perf_counter()
            for c, d in zip(new, self.distances_from(new)):
                self.maps[c] = support_penalty(d / self.unit, self.d_min, self.d_max)
            self.timings["geodesics"] += time.perf_counter() - t
        return np.stack([self.maps[int(c)] for c in centres])


def initialise(D, K: int, support_maps, nonnegative: bool = True):
    """Step 2, the greedy start (as the reference), K times: the vertex with the largest residual norm summed
    over frames; the rank-1 SVD of its (N, 3) trajectory gives w = sigma_1 u_1, normalised as the reference
    does (:func:`_reference_normalise` of w and -w, the larger kept; signed: w over its entry of largest |w|);
    the component is the least-squares fit w^T R / w^T w within 1 - phi around the vertex; the residual R is
    updated. Returns (W (N, K), C (K, V, c), centres (K,))."""
    N = len(D)
    R = D.copy()
    W = np.zeros((N, K))
    C = np.zeros((K,) + D.shape[1:])
    centres = np.zeros(K, np.int64)
    for k in range(K):
        idx = int(np.argmax(np.einsum("nvc,nvc->v", R, R)))
        u, sigma, _ = np.linalg.svd(R[:, idx, :], full_matrices=False)
        w = sigma[0] * u[:, 0]
        if nonnegative:   # the reference: keep the sign whose clipped, max-normalised weights are larger
            w_pos, w_neg = _reference_normalise(w), _reference_normalise(-w)
            w = w_pos if np.linalg.norm(w_pos) > np.linalg.norm(w_neg) else w_neg
        elif w.any():     # signed weights: divide by the entry of largest |w|, so max |w| = 1
            w = w / w[np.argmax(np.abs(w))]
        inside = 1.0 - support_maps([idx])[0]
        ww = float(w @ w)
        c = np.tensordot(w, R, axes=(0, 0)) * inside[:, None] / ww if ww > 0 else np.zeros(D.shape[1:])
        W[:, k], C[k], centres[k] = w, c, idx
        R -= w[:, None, None] * c[None]
    return W, C, centres


def move_centres(C, centres, support, support_maps, recentre: str = "safeguarded"):
    """Step 3b: each centre to the vertex where ||C_k^i|| is largest, kept (``"safeguarded"``) only where that
    does not raise the component's penalty, always (``"reference"``) or never (``"fixed"``). Returns (centres,
    support maps (K, V), the number of moves refused); the inputs are not modified."""
    centres, support = centres.copy(), support.copy()
    norms = _group_norms(C)
    candidates = np.argmax(norms, axis=1)
    moved = (candidates != centres) & (norms.max(axis=1) > 0) & (recentre != "fixed")
    if not moved.any():
        return centres, support, 0
    new_support = support_maps(candidates[moved])
    old_pen = np.sum(support[moved] * norms[moved], axis=1)
    new_pen = np.sum(new_support * norms[moved], axis=1)
    keep = (new_pen <= old_pen) | (recentre == "reference")
    rows = np.flatnonzero(moved)[keep]
    centres[rows] = candidates[rows]
    support[rows] = new_support[keep]
    return centres, support, int((~keep).sum())


def safeguarded_components(D, W, C, lam, U, rho: float, n_admm: int):
    """Step 3c: ``n_admm`` ADMM iterations (:func:`update_components`), their result kept only where it does not
    raise E (ADMM stopped early is not monotone; the dual U is kept either way). Returns (C, U, (data, penalty)
    of the C returned, whether the ADMM result was refused)."""
    before = sum(objective(D, W, C, lam))
    Z, U = update_components(D, W, C, lam, U, rho, n_admm)
    terms = objective(D, W, Z, lam)
    if sum(terms) <= before:
        return Z, U, terms, False
    return C, U, objective(D, W, C, lam), True


def _check_frames(model: dict, X, where: str) -> np.ndarray:
    X = np.asarray(X, np.float64)
    if X.ndim == 2:
        X = X[None]
    shape = model["components"].shape[1:]
    if X.ndim != 3 or X.shape[1:] != shape:
        raise MeshError(f"{where}: frames must be (N, {shape[0]}, {shape[1]}), got shape {X.shape}")
    if not np.isfinite(X).all():
        raise MeshError(f"{where}: the frames contain NaN or inf")
    return X


def splocs_weights(model: dict, X) -> np.ndarray:
    """Unconstrained least-squares weights of frames X (N, V, 3) on the components of ``model``: (N, K).

    argmin_W ||(X - rest) - W C||_F (minimum-norm where components are zero or dependent), the "least-squares
    weights for the linear methods" used to reconstruct unseen shapes; the training constraint is not imposed.
    """
    X = _check_frames(model, X, "splocs_weights")
    C = model["components"].reshape(len(model["components"]), -1)
    D = (X - model["rest"][None]).reshape(len(X), -1)
    return np.linalg.lstsq(C.T, D.T, rcond=None)[0].T


def splocs_combine(model: dict, W) -> np.ndarray:
    """Shapes rest + W C for weights W (N, K): (N, V, 3) in the units of the training data."""
    W = np.atleast_2d(np.asarray(W, np.float64))
    if W.ndim != 2 or W.shape[1] != len(model["components"]):
        raise MeshError(f"splocs_combine: weights must be (N, {len(model['components'])}), got shape {W.shape}")
    return model["rest"][None] + np.tensordot(W, model["components"], axes=(1, 0))


def splocs_project(model: dict, X) -> np.ndarray:
    """Reconstruct frames X (N, V, 3) from the components with least-squares weights (:func:`splocs_weights`)."""
    return splocs_combine(model, splocs_weights(model, X))
