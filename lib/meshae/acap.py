"""The ACAP deformation feature of Section 3 (Gao et al. 2017) and its inverse, the reconstruction.

Pipeline, one public function per step so that a notebook can rebuild and compare each:

1. :func:`edge_weights` c_ij of the rest mesh, and :func:`rest_geometry` (the per-vertex normal matrices
   ``A_i = sum_j c_ij e_ij e_ij^T + normal row``, inverted once);
2. :func:`deformation_gradients` ``T_{m,i} = B_{m,i} A_i^{-1}`` (the first equation of Section 3);
3. :func:`polar` ``T = R S``; :func:`rotation_log` the principal rotation vector;
4. :func:`consistent_rotation_vectors`: breadth-first propagation then refinement of the 2-pi representatives;
5. :func:`features` (N, V, 9): rotation vector and ``S00, S01, S02, S11, S12, S22``;
6. :func:`reconstruct` / :func:`reconstruction_solver`: positions back from features by the Laplacian system
   ``sum_j c_ij (p'_i - p'_j) = sum_j c_ij (T_i + T_j)/2 (p_i - p_j)`` (factored once per rest mesh);
7. :class:`FeatureScaler`: the paper's scaling of both feature blocks to [-0.95, 0.95].

Weights (``weights=``, default ``"intrinsic_delaunay_capped"``, see :func:`edge_weights`) were chosen by
measuring the feature roundtrip (features, then reconstruct; RMS over the bounding-box diagonal) on sheets with
convex-hull slivers and on clean meshes: ``benchmarks/edge_weights.py`` prints the table of every choice.
Raw cotangents are the worst by far on slivers. Negative cotangent weights are never used raw by default:
intrinsic Delaunay flips make interior weights non-negative, negative boundary weights are clamped to zero, and
the cap bounds sliver weights.

The normal row (:func:`rest_geometry`) keeps T defined on planar 1-rings; it is exact for every global similarity
and biases general affine maps where the 1-ring spans 3D by ``omega_i (g'_i - M g_i) g_i^T A_i^{-1}``
(:func:`deformation_gradients`).

Taught in notebooks 01, 02, 03 (``01_deformation_gradient.ipynb``, ``02_axis_angle_consistency.ipynb``,
``03_features_and_reconstruction.ipynb``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from ._acap_consistency import (
    axis_angle,
    bfs_levels,
    colour_classes,
    consistency_objective,
    edge_classes,
    nearest_representative,
    propagate,
    refine,
)
from ._acap_consistency import consistent_rotation_vectors as _consistent
from ._acap_gradients import (
    DEFAULT_WEIGHTS,
    NORMAL_LENGTH,
    WEIGHT_CHOICES,
    RestGeometry,
    check_frames,
    check_rest_mesh,
    deformation_gradients,
    edge_weights,
    gradient_rhs,
    laplacian,
    rest_geometry,
    vertex_normals,
)
from ._acap_rotations import IDENTITY_ANGLE, polar, rotation_exp, rotation_log
from .errors import MeshError

__all__ = [
    "DEFAULT_WEIGHTS", "FEATURE_CHANNELS", "IDENTITY_ANGLE", "NORMAL_LENGTH", "S_INDEX", "WEIGHT_CHOICES",
    "FeatureScaler", "ReconstructionSolver", "RestGeometry", "axis_angle", "bfs_levels", "check_frames",
    "check_rest_mesh", "colour_classes", "consistency_objective", "consistent_rotation_vectors", "edge_classes",
    "deformation_gradients", "edge_weights", "features", "features_from_gradients", "frame_jumps",
    "gradient_rhs", "gradients_from_features", "laplacian", "nearest_representative", "polar", "principal_features",
    "propagate", "reconstruct", "reconstruction_rhs", "reconstruction_solver", "refine", "rest_geometry",
    "rhs_operator", "rotation_exp", "rotation_log", "vertex_normals",
]

#: Names of the 9 feature channels, in order.
FEATURE_CHANNELS = ("r0", "r1", "r2", "S00", "S01", "S02", "S11", "S12", "S22")
#: (row, col) of S stored in channels 3..8.
S_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_ROWS = np.array([p for p, _ in S_INDEX])
_COLS = np.array([q for _, q in S_INDEX])


def consistent_rotation_vectors(R_or_logs: np.ndarray, faces: np.ndarray, root: int = 0, refine: bool = True,
                                return_info: bool = False, sequence: bool = True, max_sweeps: int = 100):
    """Consistent rotation vectors (axis times angle) of per-vertex rotations, (N, V, 3) float64.

    Parameters
    ----------
    R_or_logs : (N, V, 3, 3) rotations, or (N, V, 3) rotation vectors (any representative; reduced to the
        principal one first). A single frame (V, 3[, 3]) is promoted to N = 1.
    faces : (F, 3) the mesh, whose edges define the consistency objective.
    root : the BFS root vertex (other connected components use their lowest-index vertex).
    refine : run the refinement after the propagation.
    return_info : also return a dict with ``objective_propagated`` and ``objective_refined`` ((N,) arrays of
        ``E_m = sum_edges |r_i - r_j|^2``; refined <= propagated, always) and ``sweeps``.
    sequence : the frames are an ordered animation: the root's representative follows itself from frame to
        frame (frame 0: principal), so no jump appears where its angle crosses 180 degrees. ``False`` for
        unordered poses: every frame's root is principal (the released code's choice).
    max_sweeps : cap on refinement sweeps.

    Each vertex's representatives are ``w (theta + 2 pi k)`` (k integer: it encodes the paper's axis sign and
    cycle integer together, see ``meshae._acap_consistency``); the identity (theta < 1e-9) has a free axis.
    The choice minimises ``E_m = sum over mesh edges |r_i - r_j|^2`` per frame with the roots fixed:
    breadth-first propagation (:func:`propagate`, nearest representative to the BFS parent's, level by level,
    vectorised over a level's vertices and all frames), then refinement (:func:`refine`: colour-class
    Gauss-Seidel with exact per-vertex minimisers, plus edge-pair moves around defects, monotone acceptance).
    A second start, propagated toward the mean of already-assigned neighbours (``target="visited"``), is
    refined too and each frame keeps the lower E. No integer-programming solver is needed; on small meshes the
    tests compare with exhaustive enumeration (optimum reached in 37 of 40 random or rough fields on each of
    two meshes, mean gap 0.5% and 2.1%).
    """
    return _consistent(R_or_logs, faces, root=root, refine_=refine, return_info=return_info, sequence=sequence,
                       max_sweeps=max_sweeps)


def features_from_gradients(T: np.ndarray, faces: np.ndarray, root: int = 0, refine: bool = True,
                            sequence: bool = True, return_info: bool = False):
    """ACAP features (N, V, 9) of deformation gradients T (N, V, 3, 3): polar, log, consistency, S entries."""
    R, S = polar(T)
    out = consistent_rotation_vectors(R, faces, root=root, refine=refine, sequence=sequence, return_info=True)
    r, info = out
    feats = np.concatenate([r, S[..., _ROWS, _COLS]], axis=-1)
    return (feats, info) if return_info else feats


def features(rest: np.ndarray, frames: np.ndarray, faces: np.ndarray, weights: str = DEFAULT_WEIGHTS,
             normal_weight: float = 1.0, root: int = 0, refine: bool = True, sequence: bool = True,
             return_info: bool = False, geometry: RestGeometry | None = None):
    """ACAP features q_{m,i} = {r_{m,i}, s_{m,i}} of every frame and vertex (Section 3), (N, V, 9) float64.

    Channels 0-2: the rotation vector (axis times angle) of R_{m,i} after consistency
    (:func:`consistent_rotation_vectors`); channels 3-8: ``S00, S01, S02, S11, S12, S22`` of S_{m,i}, where
    ``T_{m,i} = R_{m,i} S_{m,i}`` (:func:`polar`) and T from :func:`deformation_gradients`. ``rest`` (V, 3),
    ``frames`` (N, V, 3) (or one (V, 3) frame), ``faces`` (F, 3). With ``return_info`` also the consistency
    info dict. Unscaled: :class:`FeatureScaler` maps them to the network's range.
    """
    T = deformation_gradients(rest, frames, faces, weights, normal_weight, geometry=geometry)
    return features_from_gradients(T, faces if geometry is None else geometry.faces, root=root, refine=refine,
                                   sequence=sequence, return_info=return_info)


def principal_features(rest: np.ndarray, frames: np.ndarray, faces: np.ndarray, weights: str = DEFAULT_WEIGHTS,
                       normal_weight: float = 1.0, geometry: RestGeometry | None = None) -> np.ndarray:
    """The 9-D feature *without* axis-angle consistency, (N, V, 9) float64: what Section 3's consistency fixes.

    As :func:`features`, except that every vertex keeps the principal rotation vector of its R_{m,i}
    (:func:`rotation_log`, angle in [0, pi]). It decodes to the same positions (exp of any representative is
    the same R), but where a rotation passes 180 degrees its vector jumps from about pi w to about -pi w,
    between neighbouring vertices and between frames, so linear combinations of such features (a basis, an
    average, an interpolation) mix opposite vectors. A baseline (``meshae.baselines.NaiveACAP``) and notebook 02
    use it to show what breaks.
    """
    T = deformation_gradients(rest, frames, faces, weights, normal_weight, geometry=geometry)
    R, S = polar(T)
    return np.concatenate([rotation_log(R), S[..., _ROWS, _COLS]], axis=-1)


def gradients_from_features(feats: np.ndarray) -> np.ndarray:
    """Deformation gradients ``T = exp([r]_x) S`` (N, V, 3, 3) from features (N, V, 9) (or (V, 9))."""
    feats = _check_features(feats)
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
        feats = _check_features(feats)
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


def frame_jumps(feats: np.ndarray, channels: str = "rotation") -> np.ndarray:
    """Frame-to-frame change of each vertex's feature, (N-1, V): ``|q_{m+1,i} - q_{m,i}|``.

    ``channels="rotation"`` (default) measures the rotation vector (channels 0-2, radians), ``"scale"`` the S
    entries (3-8), ``"all"`` all nine. A continuous consistent field gives small values; a representative
    switch shows up as a jump near 2 pi (or 2 theta where the axis flips).
    """
    feats = np.asarray(feats, dtype=np.float64)
    sel = {"rotation": slice(0, 3), "scale": slice(3, 9), "all": slice(0, 9)}[channels]
    return np.linalg.norm(np.diff(feats[..., sel], axis=0), axis=-1)


@dataclass
class FeatureScaler:
    """The paper's feature scaling (Section 3): rotation and scale/shear blocks each mapped to [-0.95, 0.95].

    ``fit`` takes the minimum and maximum over all shapes, vertices and the block's channels (``r_min, r_max``
    over channels 0-2; ``s_min, s_max`` over 3-8), each widened by 1e-6 as the released code does, so
    ``transform(x) = -0.95 + 1.9 (x - min) / (max - min)`` per block and ``inverse_transform`` is its exact
    affine inverse. ``to_arrays()``/``from_arrays()`` give plain float64 arrays for an ``.npz``
    (``allow_pickle=False``).
    """

    r_min: float = np.nan
    r_max: float = np.nan
    s_min: float = np.nan
    s_max: float = np.nan

    LIMIT = 0.95
    WIDEN = 1e-6

    def fit(self, feats: np.ndarray) -> FeatureScaler:
        """Fit the two ranges on training features (..., 9); returns ``self``."""
        feats = _check_features(feats)
        self.r_min = float(feats[..., :3].min()) - self.WIDEN
        self.r_max = float(feats[..., :3].max()) + self.WIDEN
        self.s_min = float(feats[..., 3:].min()) - self.WIDEN
        self.s_max = float(feats[..., 3:].max()) + self.WIDEN
        return self

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The fitted ranges per channel: ``lo``, ``hi`` (9,) each, the rotation range on channels 0-2 and the
        scale/shear range on 3-8; ``transform`` maps [lo, hi] to [-LIMIT, LIMIT] affinely."""
        if not np.isfinite([self.r_min, self.r_max, self.s_min, self.s_max]).all():
            raise ValueError("FeatureScaler is not fitted: call fit(features) or from_arrays(...) first")
        lo = np.array([self.r_min] * 3 + [self.s_min] * 6)
        hi = np.array([self.r_max] * 3 + [self.s_max] * 6)
        return lo, hi

    def transform(self, feats: np.ndarray) -> np.ndarray:
        """Scaled features (..., 9): the fitted ranges to [-0.95, 0.95] (values outside go beyond it)."""
        lo, hi = self.bounds()
        return -self.LIMIT + 2 * self.LIMIT * (_check_features(feats) - lo) / (hi - lo)

    def inverse_transform(self, scaled: np.ndarray) -> np.ndarray:
        """Features (..., 9) back from scaled ones: the exact inverse of :meth:`transform`."""
        lo, hi = self.bounds()
        return lo + (_check_features(scaled) + self.LIMIT) * (hi - lo) / (2 * self.LIMIT)

    def to_arrays(self, prefix: str = "scaler_") -> dict[str, np.ndarray]:
        """``{prefix + "rot_range": [r_min, r_max], prefix + "scale_range": [s_min, s_max]}`` float64 arrays."""
        self.bounds()
        return {prefix + "rot_range": np.array([self.r_min, self.r_max]),
                prefix + "scale_range": np.array([self.s_min, self.s_max])}

    @classmethod
    def from_arrays(cls, arrays, prefix: str = "scaler_") -> FeatureScaler:
        """A scaler from :meth:`to_arrays` output (a dict or an opened ``.npz``)."""
        rot = np.asarray(arrays[prefix + "rot_range"], dtype=np.float64)
        sca = np.asarray(arrays[prefix + "scale_range"], dtype=np.float64)
        return cls(float(rot[0]), float(rot[1]), float(sca[0]), float(sca[1]))


def _check_features(feats: np.ndarray) -> np.ndarray:
    feats = np.asarray(feats, dtype=np.float64)
    if feats.shape[-1:] != (9,):
        raise MeshError(f"features must have 9 channels in the last axis, got shape {feats.shape}")
    if np.isfinite(feats.sum()):  # fast path: a finite sum means every entry is finite
        return feats
    bad = ~np.isfinite(feats).all(axis=-1)
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), bad.shape)
        raise MeshError(f"{int(bad.sum())} non-finite feature vectors, e.g. at index {tuple(int(i) for i in idx)}")
    return feats
