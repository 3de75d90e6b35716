"""Positions back from ACAP features (Section 3): T = exp([r]_x) S, then the Laplacian system of Gao et al.

``sum_j c_ij (p'_i - p'_j) = sum_j c_ij (T_i + T_j)/2 (p_i - p_j)``, factored once per rest mesh
(:class:`ReconstructionSolver`); its adjoint is one more solve with the same factor (the differentiable fits
of :mod:`meshae.control`).

Taught in notebook 03 (``03_features_and_reconstruction.ipynb``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from ..errors import MeshError
from .feature import S_INDEX, check_features
from .gradients import DEFAULT_WEIGHTS, RestGeometry, laplacian, rest_geometry
from .rotations import rotation_exp

_ROWS = np.array([p for p, _ in S_INDEX])
_COLS = np.array([q for _, q in S_INDEX])


def gradients_from_features(feats: np.ndarray) -> np.ndarray:
    """Deformation gradients ``T = exp([r]_x) S`` (N, V, 3, 3) from features (N, V, 9) (or (V, 9))."""
    feats = check_features(feats)
    S = np.empty(feats.shape[:-1] + (3, 3))
    S[..., _ROWS, _COLS] = feats[..., 3:]
    S[..., _COLS, _ROWS] = feats[..., 3:]
    return rotation_exp(feats[..., :3]) @ S


def _gradients_planar(feats: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """T of every vertex and frame as X (3, V, 3, N) with ``X[beta, i, alpha, m] = T_{m,i}[alpha, beta]``.

    Column beta of ``T = exp([r]_x) S`` by Rodrigues' formula on S's column s:
    ``(1 - b t^2) s + a r x s + b (r . s) r`` with ``t = |r|``, ``a = sin(t)/t = h cos(t/2)``,
    ``b = (1 - cos t)/t^2 = h^2 / 2``, ``h = sin(t/2)/(t/2)`` (exact at t = 0). Elementwise on coordinate
    planes, in blocks of about ``chunk`` vertex-frames that stay in cache; no 3x3 matrix products.
    """
    n_frames, n = feats.shape[:2]
    X = np.empty((3, n, 3, n_frames))
    step = max(1, chunk // n_frames)
    for v0 in range(0, n, step):
        g = np.ascontiguousarray(feats[:, v0:v0 + step].transpose(2, 1, 0))  # (9, block, N)
        rx, ry, rz = g[0], g[1], g[2]
        t2 = rx * rx + ry * ry + rz * rz
        half_t = 0.5 * np.sqrt(t2)
        h = np.divide(np.sin(half_t), half_t, out=np.ones_like(half_t), where=half_t > 0)
        a = h * np.cos(half_t)
        b = 0.5 * h * h
        c = 1.0 - b * t2
        arx, ary, arz = a * rx, a * ry, a * rz
        brx, bry, brz = b * rx, b * ry, b * rz
        for beta, (k0, k1, k2) in enumerate(((3, 4, 5), (4, 6, 7), (5, 7, 8))):  # the columns of symmetric S
            s0, s1, s2 = g[k0], g[k1], g[k2]
            d = brx * s0 + bry * s1 + brz * s2
            Xb = X[beta, v0:v0 + step]
            Xb[:, 0] = c * s0 + ary * s2 - arz * s1 + d * rx
            Xb[:, 1] = c * s1 + arz * s0 - arx * s2 + d * ry
            Xb[:, 2] = c * s2 + arx * s1 - ary * s0 + d * rz
    return X


def reconstruction_rhs(geom: RestGeometry, T: np.ndarray) -> np.ndarray:
    """Right-hand sides ``b_i = sum_j c_ij (T_i + T_j)/2 (p_i - p_j)``, (N, V, 3), from T (N, V, 3, 3).

    ``= (T_i a_i + sum_beta sum_j K_beta[i, j] T_j[:, beta]) / 2`` with ``a = L p`` and the sparse blocks
    ``K_beta[i, j] = c_ij (p_i - p_j)[beta]`` of :class:`RestGeometry`: one sparse product (the ``T_i a_i`` term
    rides along as a diagonal block, see :func:`rhs_operator`), no per-edge 3x3 temporaries.
    """
    T = np.asarray(T, dtype=np.float64)
    n_frames, n = T.shape[:2]
    X = np.ascontiguousarray(T.transpose(3, 1, 2, 0))  # (beta, V, alpha, N)
    return (rhs_operator(geom) @ X.reshape(3 * n, -1)).reshape(n, 3, n_frames).transpose(2, 0, 1)


def rhs_operator(geom: RestGeometry) -> sp.csr_matrix:
    """The (V, 3V) operator M with ``b = M X``, X stacking T's columns (row ``beta * V + j`` holds ``T_j[:, beta]``).

    ``M = ([K_0 K_1 K_2] + [diag(a_0) diag(a_1) diag(a_2)]) / 2``: the sparse blocks give
    ``sum_j c_ij T_j e_ij``, the diagonal blocks ``T_i a_i``.
    """
    n = geom.n_verts
    K = geom.K
    blocks = [K[b * n:(b + 1) * n] + sp.diags(geom.a[:, b]) for b in range(3)]
    return (0.5 * sp.hstack(blocks)).tocsr()


class ReconstructionSolver:
    """Positions from ACAP features on one rest mesh, with the Laplacian factored once.

    ``solver = reconstruction_solver(rest, faces)``, then ``solver(features) -> (N, V, 3)``. The system (Gao et
    al. 2017) is ``L p' = b`` with L the weighted graph Laplacian of the rest mesh (:func:`laplacian` of the
    same c_ij as the features) and ``b = reconstruction_rhs``. L is singular by one translation per connected
    component: one vertex per component is pinned, the reduced (positive definite) matrix is factored once
    with SuperLU, every frame's three coordinates are solved against that factor in one call, and each
    component is then shifted so that its centroid is the rest shape's (for a connected mesh: each output's
    centroid is the rest centroid). Since ``sum_i b_i = 0`` per component (c symmetric) the pinned solution
    is an exact solution of the full system. The right-hand sides are assembled in the solver's vertex-major
    layout straight from the features (T's columns by Rodrigues' formula on coordinate planes).
    """

    def __init__(self, geom: RestGeometry):
        self.geometry = geom
        self.L = laplacian(geom.W)
        n = geom.n_verts
        _, self.labels = connected_components(geom.W, directed=False)
        first = np.full(self.labels.max() + 1, n)
        np.minimum.at(first, self.labels, np.arange(n))
        self.pinned = first
        self.free = np.setdiff1d(np.arange(n), first)
        contiguous = len(self.free) and self.free[-1] - self.free[0] + 1 == len(self.free)
        self._free_slice = slice(int(self.free[0]), int(self.free[-1]) + 1) if contiguous else None
        L_free = sp.csc_matrix(self.L[self.free][:, self.free])
        self._lu = spla.splu(L_free, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                             options={"SymmetricMode": True})
        counts = np.bincount(self.labels)
        self._mean = sp.csr_matrix((1.0 / counts[self.labels], (self.labels, np.arange(n))),
                                   shape=(len(counts), n))
        self._rest_centroids = self._mean @ geom.rest
        self._rhs = rhs_operator(geom)

    def _solve_flat(self, flat: np.ndarray, n_frames: int) -> np.ndarray:
        """Solve ``L x = b`` for b (V, 3N) (column alpha * N + m); centroids matched; returns (V, 3N)."""
        x = np.zeros_like(flat)
        if self._free_slice is not None:  # connected mesh: vertex 0 pinned, the rest a contiguous block
            x[self._free_slice] = self._lu.solve(flat[self._free_slice])
        else:
            x[self.free] = self._lu.solve(np.ascontiguousarray(flat[self.free]))
        shift = np.repeat(self._rest_centroids, n_frames, axis=1) - self._mean @ x  # (components, 3N)
        return x + shift[self.labels]

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve ``L p' = b`` for right-hand sides (N, V, 3) against the stored factor; centroids matched."""
        rhs = np.asarray(rhs, dtype=np.float64)
        n_frames, n = rhs.shape[:2]
        x = self._solve_flat(rhs.transpose(1, 2, 0).reshape(n, 3 * n_frames), n_frames)
        return x.reshape(n, 3, n_frames).transpose(2, 0, 1)

    def adjoint(self, grad: np.ndarray) -> np.ndarray:
        """The transpose of :meth:`solve`'s linear part, applied to ``grad`` (N, V, 3): for a backward pass.

        :meth:`solve` is ``b -> S b + c``: S pins one vertex per component, solves the reduced system and removes
        each component's mean (``(I - J) E L_ff^{-1} R``, with R the restriction to the free vertices, E its
        transpose and J the per-component averaging), and c puts the rest centroids back. Since L is symmetric,
        ``S^T g = E L_ff^{-1} R (I - J) g``: one solve against the same factor. (``<S b, g> = <b, S^T g>``
        is a test.)
        """
        grad = np.asarray(grad, dtype=np.float64)
        n_frames, n = grad.shape[:2]
        flat = grad.transpose(1, 2, 0).reshape(n, 3 * n_frames)
        flat = flat - (self._mean @ flat)[self.labels]
        x = np.zeros_like(flat)
        x[self.free] = self._lu.solve(np.ascontiguousarray(flat[self.free]))
        return x.reshape(n, 3, n_frames).transpose(2, 0, 1)

    def __call__(self, feats: np.ndarray) -> np.ndarray:
        """Positions (N, V, 3) from features (N, V, 9) (a single (V, 9) frame gives (1, V, 3))."""
        feats = check_features(feats)
        if feats.ndim == 2:
            feats = feats[None]
        if feats.ndim != 3 or feats.shape[1] != self.geometry.n_verts:
            raise MeshError(f"features must have shape (N, {self.geometry.n_verts}, 9), got {feats.shape}")
        n_frames, n = feats.shape[:2]
        b = self._rhs @ _gradients_planar(feats).reshape(3 * n, -1)  # (V, 3N), column alpha * N + m
        return self._solve_flat(b, n_frames).reshape(n, 3, n_frames).transpose(2, 0, 1)


def reconstruction_solver(rest: np.ndarray, faces: np.ndarray, weights: str = DEFAULT_WEIGHTS,
                          geometry: RestGeometry | None = None) -> ReconstructionSolver:
    """A :class:`ReconstructionSolver` for this rest mesh (factor the Laplacian once; cache it in a model)."""
    geom = geometry if geometry is not None else rest_geometry(rest, faces, weights)
    return ReconstructionSolver(geom)


def reconstruct(rest: np.ndarray, faces: np.ndarray, feats: np.ndarray, weights: str = DEFAULT_WEIGHTS
                ) -> np.ndarray:
    """Vertex positions (N, V, 3) from ACAP features (N, V, 9); see :class:`ReconstructionSolver`.

    Use the same ``weights`` as the features were computed with. For repeated calls on one mesh keep
    :func:`reconstruction_solver` instead (this factors the Laplacian on every call).
    """
    return reconstruction_solver(rest, faces, weights)(feats)
