"""Shapes from a few control points (Sec. 6, Fig. 6): the decoder and the ACAP solve, differentiable in JAX.

A user pins a few vertices ("control points") at target positions y_c and asks for the whole shape. With a
trained model the unknown is the latent code z (or, for a linear basis, its weights w), found by

    min_z  (1/|C|) sum_{c in C} || x_c(z) + t - y_c ||^2  +  prior ||(z - z_mean) / z_std||^2 / K

where x(z) are the positions decoded from z (decoder, inverse scaling, T = exp([r]_x) S, the right-hand side
b = M T and the reconstruction solve p = S b + c of :class:`meshae.acap.ReconstructionSolver`), t is the free
translation of the reconstruction (eliminated in closed form: t = mean_c (y_c - x_c)), and the small ``prior``
keeps an under-determined code (fewer constraints than unknowns) near the training codes.

Differentiating through the solve: ``p = S b + c`` is affine and L symmetric, so the backward pass of the solve
is ``S^T g``, one more solve against the *same* factor (:meth:`meshae.acap.ReconstructionSolver.adjoint`). The
decoder and ``b = M T`` are JAX (:func:`rhs_function`, differentiated by :func:`jax.vjp`); the solve and its
adjoint run in scipy between the compiled pieces, and scipy's L-BFGS-B drives the fit. No compiled program calls
back into Python (a callback reading its argument waits for XLA's thread pool, which on one CPU core is the
thread that waits for the callback).

:func:`farthest_point_samples` picks the control vertices as the paper does: the first at random, each next one
the vertex farthest, in geodesic distance on the surface, from those already chosen.

Taught in notebook 10 (``10_control_points.ipynb``).
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
from jax.experimental import sparse as jsparse

from . import acap, geodesic
from .errors import MeshError
from .network import decode_scaled

#: float32's machine epsilon: the decoder's arithmetic, below whose resolution the fit stops.
EPS32 = float(np.finfo(np.float32).eps)

# Compiled fitters and training weights, per model or fitted basis: kept here, not on the objects, and dropped
# when the object is garbage collected or (a basis) fitted again, which replaces its components array.
_MEMO: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

_ROWS = np.array([p for p, _ in acap.S_INDEX])
_COLS = np.array([q for _, q in acap.S_INDEX])


def farthest_point_samples(verts: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` control vertices (n,) int64: the first uniformly at random (``seed``), then farthest-point sampling
    in heat-method geodesic distance (:func:`meshae.geodesic.source_distances`, one factorisation).

    On a mesh with several connected components the distance between components is infinite, so the next
    samples go to components not yet sampled first. Raises ValueError for n < 1 or n > V.
    """
    verts = np.asarray(verts, np.float64)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= len(verts):
        raise ValueError(f"n must be an integer in 1..{len(verts)}, got {n!r}")
    distances_from = geodesic.source_distances(verts, faces)
    chosen = [int(np.random.default_rng(seed).integers(len(verts)))]
    nearest = distances_from([chosen[0]])[0]
    for _ in range(n - 1):
        nearest[chosen] = -1.0                               # never pick a chosen vertex again
        chosen.append(int(np.argmax(nearest)))
        nearest = np.minimum(nearest, distances_from([chosen[-1]])[0])
    return np.array(chosen, np.int64)


def gradients_jax(feats):
    """Deformation gradients T = exp([r]_x) S (..., V, 3, 3) of unscaled features (..., V, 9), in JAX.

    Rodrigues' formula with ``a = sin t / t`` and ``b = (1 - cos t) / t^2`` written in t^2 with a series below
    1e-8, so that values and gradients stay finite at t = 0 (the identity).
    """
    r = feats[..., :3]
    t2 = jnp.sum(r * r, axis=-1)
    small = t2 < 1e-8
    safe = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(safe)
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / safe)
    zero = jnp.zeros_like(r[..., 0])
    K = jnp.stack([jnp.stack([zero, -r[..., 2], r[..., 1]], -1),
                   jnp.stack([r[..., 2], zero, -r[..., 0]], -1),
                   jnp.stack([-r[..., 1], r[..., 0], zero], -1)], -2)
    R = jnp.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)
    S = jnp.zeros(feats.shape[:-1] + (3, 3), feats.dtype)
    S = S.at[..., _ROWS, _COLS].set(feats[..., 3:]).at[..., _COLS, _ROWS].set(feats[..., 3:])
    return R @ S


def rhs_function(geometry: acap.RestGeometry):
    """``rhs(feats) -> b (V, 3)`` in JAX, differentiable: the right-hand side ``b = M T`` of the ACAP solve for
    unscaled features (V, 9), T = :func:`gradients_jax`, M the sparse operator of :func:`meshae.acap.rhs_operator`
    (a :class:`jax.experimental.sparse.BCOO`, float32, or float64 when made under ``jax.enable_x64()``). The
    positions are ``solver.solve(b[None])[0]`` (scipy, on the
    host); a gradient g of the positions comes back to b as ``solver.adjoint(g[None])[0]``.
    """
    n = geometry.n_verts
    M = jsparse.BCOO.from_scipy_sparse(acap.rhs_operator(geometry).astype(jax.dtypes.canonicalize_dtype(np.float64)))

    def rhs(feats):
        T = gradients_jax(feats)                              # (V, 3, 3): T[i, alpha, beta]
        planar = jnp.transpose(T, (2, 0, 1)).reshape(3 * n, 3)  # row beta * V + i, column alpha
        return M @ planar

    return rhs


@dataclass(frozen=True)
class ControlFit:
    """Result of a control-point fit (:func:`code_fitter`): ``code`` (K,), ``positions`` (V, 3) (translated
    onto the targets), ``loss`` the objective at the start and after each iteration, ``control_error`` (RMS
    distance at the control points, in the data's units), ``seconds``."""

    code: np.ndarray
    positions: np.ndarray
    loss: np.ndarray
    control_error: float
    seconds: float


def code_fitter(features_of, n_code: int, solver: acap.ReconstructionSolver, *, prior: float = 1e-3):
    """A function ``fit(control, targets, code_mean=None, code_std=None, steps=60, start=None) -> ControlFit``
    that finds the code whose decoded shape meets the targets at the control vertices (the module's objective).

    ``features_of(code (K,)) -> (V, 9)`` unscaled features in JAX (a decoder, or a linear basis in feature space);
    ``solver`` the reconstruction solve of the mesh. In ``fit``: ``control`` (C,) vertex indices, ``targets``
    (C, 3); ``code_mean``, ``code_std`` (K,) of the training codes (the prior's centre and scale; default 0
    and 1); ``start`` (K,) the code to start from (default ``code_mean``).

    The unknown is u = (z - code_mean) / code_std. Each evaluation of the objective and its gradient: b(u) through
    the decoder (compiled), x = S b + c (scipy), the objective and dE/dx on the host in float64, S^T dE/dx
    (scipy), and the decoder's vector-Jacobian product (compiled). scipy's L-BFGS-B runs at most ``steps``
    iterations, fewer when an iteration lowers the objective by less than float32's resolution of its starting
    value (the decoder's rounding is the floor) or its line search finds no lower value.
    """
    rhs = rhs_function(solver.geometry)

    def forward(u, mean, std):
        return rhs(features_of(mean + std * u))

    # b and its pullback in one compiled call: the pullback (a jax.tree_util.Partial of the residuals) is returned
    # and applied by a second, so the gradient does not compute the forward pass again
    linearised = jax.jit(lambda u, mean, std: jax.vjp(lambda v: forward(v, mean, std), u))
    pull = jax.jit(lambda pullback, g: pullback(g)[0])

    def fit(control, targets, code_mean=None, code_std=None, steps: int = 60, start=None) -> ControlFit:
        control = np.asarray(control, np.int64)
        targets = np.asarray(targets, np.float64)
        if targets.shape != (len(control), 3) or not np.isfinite(targets).all():
            raise ValueError(f"targets must be finite ({len(control)}, 3) positions of the control vertices, "
                             f"got shape {targets.shape}")
        mean = jnp.zeros(n_code, jnp.float32) if code_mean is None else jnp.asarray(code_mean, jnp.float32)
        std = (jnp.ones(n_code, jnp.float32) if code_std is None
               else jnp.maximum(jnp.asarray(code_std, jnp.float32), 1e-6))
        started = time.perf_counter()
        u0 = (np.zeros(n_code) if start is None
              else (np.asarray(start, np.float64).reshape(n_code) - np.asarray(mean)) / np.asarray(std))

        def positions(u):
            b, pullback = linearised(jnp.asarray(u, jnp.float32), mean, std)
            return solver.solve(np.asarray(b, np.float64)[None])[0], pullback

        def objective(u):
            x, pullback = positions(u)
            d = targets - x[control]
            d -= d.mean(axis=0)                              # the best translation, in closed form
            dx = np.zeros_like(x)
            np.add.at(dx, control, -2.0 * d / len(control))  # centring is a projection: dE/dx_c = -2 (P d)_c / C
            g = pull(pullback, jnp.asarray(solver.adjoint(dx[None])[0], jnp.float32))
            value = np.sum(d * d) / len(control) + prior * np.mean(u * u)
            return value, np.asarray(g, np.float64) + 2.0 * prior * u / n_code

        history = [objective(u0)[0]]
        scale = history[0] if history[0] > 0 else 1.0

        def scaled(u):          # the objective relative to where it starts, so that ftol is relative to that too
            value, grad = objective(u)
            return value / scale, grad / scale

        # the decoder is float32: a decrease below float32's resolution of the starting objective is rounding,
        # not progress, and a line search that looks for one evaluates maxls times in vain
        result = scipy.optimize.minimize(
            scaled, u0, jac=True, method="L-BFGS-B",
            callback=lambda intermediate_result: history.append(float(intermediate_result.fun) * scale),
            options={"maxiter": int(steps), "ftol": EPS32, "gtol": 0.0})
        u = result.x if result.fun * scale <= history[0] else u0
        x = positions(u)[0]
        x += (targets - x[control]).mean(axis=0)
        error = float(np.sqrt(np.mean(np.sum((x[control] - targets) ** 2, axis=-1))))
        code = np.asarray(mean, np.float64) + np.asarray(std, np.float64) * u
        return ControlFit(code, x, np.asarray(history, np.float64), error, time.perf_counter() - started)

    return fit


def model_features_function(model):
    """``features(z (K,)) -> (V, 9)`` unscaled, in JAX, for a trained :class:`meshae.model.Model`."""
    params = jax.tree_util.tree_map(jnp.asarray, model.params)
    op = model.neighbour_operator()
    lo, hi = (jnp.asarray(a, jnp.float32) for a in model.scaler.bounds())
    limit = model.scaler.LIMIT

    def features(z):
        X = decode_scaled(params, op, z[None].astype(jnp.float32))[0]
        return lo + (X + limit) * (hi - lo) / (2 * limit)

    return features


def scaled_prior(prior: float, rest, caller: str) -> float:
    """The prior weight of a fit to every vertex (``fit_codes``), made relative to the shape's squared size:
    ``prior`` times the mean squared distance of the reference ``rest`` (V, 3) vertices from their centroid, so that
    it means the same in any units. Raises ValueError naming ``caller`` for a negative or non-finite prior."""
    if not (prior >= 0 and np.isfinite(prior)):
        raise ValueError(f"{caller}: prior must be >= 0 and finite, got {prior}")
    rest = np.asarray(rest, np.float64)
    return prior * float(np.mean(np.sum((rest - rest.mean(axis=0)) ** 2, axis=1)))


def fit_model(model, control, targets, *, prior: float = 1e-3, steps: int = 60, start=None,
              isotropic: bool = False) -> ControlFit:
    """:func:`code_fitter` for an autoencoder: its decoder, solver, and training codes (the prior's centre and
    scale, and the start unless ``start`` (K,) gives one).

    ``isotropic``: scale the prior by the training codes' overall spread (the RMS of their standard deviations)
    in every direction, not by each code's own. For fits the targets determine (every vertex a control point,
    :meth:`meshae.Model.fit_codes`), where the prior only steadies what the shape leaves undetermined: a direction
    the training codes hardly moved along (a PCA basis with as many components as training shapes has one with
    none) must not be held at the training mean by a prior divided by that tiny spread."""
    codes = getattr(model, "train_codes", None)
    if codes is None:
        raise MeshError("this model holds no training codes (model.train_codes); the control-point fit starts "
                        "from their mean")
    fitter = _memo(model, ("control_fitter", prior), lambda: code_fitter(
        model_features_function(model), model.n_components, model.solver(), prior=prior))
    return fitter(control, targets, codes.mean(axis=0), _spread(codes, isotropic), steps, start)


def _spread(codes, isotropic: bool) -> np.ndarray:
    """The prior's scale per code (K,): the training codes' standard deviations, or (isotropic) their RMS in every
    direction (1 where the codes do not vary at all)."""
    std = codes.std(axis=0)
    if not isotropic:
        return np.maximum(std, 1e-6)
    rms = float(np.sqrt(np.mean(std ** 2)))
    return np.full(codes.shape[1], rms if rms > 0 else 1.0)


def fit_linear(method, control, targets, *, train_frames=None, prior: float = 1e-3, steps: int = 60,
               start=None, isotropic: bool = False) -> ControlFit:
    """Control-point fit for a fitted baseline of :mod:`meshae.baselines` (PCA, SPLOCS, NaiveACAP).

    On positions the problem is linear: regularised least squares for the weights (the translation eliminated
    as above), solved exactly. On ACAP features the weights map linearly to features but not to positions, so
    the same differentiable solve as for the autoencoder is used. ``train_frames`` (N, V, 3): the training
    shapes, whose weights give the start and the prior's scale (default: the basis's own ``train_weights``,
    kept by its ``fit``; weights 0 and scale 1 for a basis without them); ``start`` (K,): the weights the
    iterative fit starts from (default: the training weights' mean); ``isotropic`` as for :func:`fit_model`.
    """
    control = np.asarray(control, np.int64)
    targets = np.asarray(targets, np.float64)
    K = method.n_components
    W_train = None
    if train_frames is not None:      # the training weights, computed once per training set
        entries = _entries(method)
        cached = entries.get("control_train_weights")
        if cached is None or cached[0] is not train_frames:
            cached = entries["control_train_weights"] = (train_frames, method.project(train_frames))
        W_train = cached[1]
    elif getattr(method, "train_weights", None) is not None:
        W_train = method.train_weights
    mean = np.zeros(K) if W_train is None else W_train.mean(axis=0)
    std = np.ones(K) if W_train is None else _spread(W_train, isotropic)
    if method.space == "positions":
        started = time.perf_counter()
        base = method.combine(mean[None])[0]                                   # (V, 3) at the mean weights
        comps = np.asarray(method.components) * std[:, None, None]             # (K, V, 3) per unit of u
        A = comps[:, control].transpose(1, 2, 0)                               # (C, 3, K)
        A = A - A.mean(axis=0)
        r = targets - base[control]
        r = r - r.mean(axis=0)
        C = len(control)
        lhs = np.einsum("cak,cal->kl", A, A) / C + prior / K * np.eye(K)
        u = np.linalg.solve(lhs, np.einsum("cak,ca->k", A, r) / C)
        w = mean + std * u
        x = method.combine(w[None])[0]
        x = x + (targets - x[control]).mean(axis=0)
        error = float(np.sqrt(np.mean(np.sum((x[control] - targets) ** 2, axis=-1))))
        return ControlFit(w, x, np.array([]), error, time.perf_counter() - started)
    fitter = _memo(method, ("control_fitter", prior), lambda: code_fitter(
        _affine_features(method), K, method.solver(), prior=prior))
    return fitter(control, targets, mean, std, steps, start)


def _affine_features(method):
    """``features(w) -> (V, 9)`` of a basis on ACAP features: affine in the weights, F(w) = F(0) + w G, with G's
    rows read off the basis itself."""
    K = method.n_components
    F0 = method.decode_features(np.zeros((1, K)))[0].reshape(-1)
    G = method.decode_features(np.eye(K)).reshape(K, -1) - F0
    F0, G = jnp.asarray(F0, jnp.float32), jnp.asarray(G, jnp.float32)

    def features(w):
        return (F0 + w @ G).reshape(-1, 9)

    return features


def _entries(owner) -> dict:
    """``owner``'s memo, emptied when what it was computed from changed: a model's parameters (replaced, not
    mutated, by training) or a basis's components (replaced by every ``fit``)."""
    state = owner.params if hasattr(owner, "params") else owner.components   # a Model's components are rebuilt
    entry = _MEMO.get(owner)
    if entry is None or entry[0] is not state:
        entry = _MEMO[owner] = (state, {})
    return entry[1]


def _memo(owner, key, make):
    entries = _entries(owner)
    if key not in entries:
        entries[key] = make()
    return entries[key]


__all__ = ["ControlFit", "code_fitter", "farthest_point_samples", "fit_linear", "fit_model", "gradients_jax",
           "model_features_function", "rhs_function"]
