"""Per-vertex deformation gradients T_i (Section 3 of the paper, first equation) and their inputs.

Everything that depends only on
the rest mesh (edge weights, the 3x3 normal matrices A_i and their inverses, the sparse operators that
assemble B_i) is built once in :func:`rest_geometry` and shared by every frame.

Taught in notebook 01 (``01_deformation_gradient.ipynb``).
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np
import scipy.sparse as sp

from .. import mesh as _mesh
from ..errors import MeshError

#: The weight choices :func:`edge_weights` knows, and the default (chosen by measurement: see ``acap``).
WEIGHT_CHOICES = ("intrinsic_delaunay_capped", "intrinsic_delaunay", "uniform", "cotan_clamped", "cotan_abs", "cotan")
DEFAULT_WEIGHTS = "intrinsic_delaunay_capped"
#: Upper bound of the ``"intrinsic_delaunay_capped"`` weights (an equilateral triangle pair gives 0.577).
WEIGHT_CAP = 1.0

#: Length of the normal row's vector, as a multiple of the 1-ring's mean edge length (released ACAP code).
NORMAL_LENGTH = 0.3

#: Relative area below which a rest face counts as degenerate (zero-area).
_DEGENERATE_AREA = 1e-12
#: Smallest admissible ``|eigenvalue|_min / |eigenvalue|_max`` of a vertex's normal matrix A_i.
_MIN_CONDITION = 1e-12


def check_rest_mesh(rest: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate a rest mesh for ACAP features; return ``(rest (V,3) float64, faces (F,3) int64)``.

    Raises :class:`~meshae.MeshError`, naming the first offending vertex or face, for: wrong shapes,
    non-finite coordinates, out-of-range indices, faces that repeat a vertex or have zero area (their
    cotangent weights and normals are undefined), and vertices used by no face (an isolated vertex has no
    1-ring, so neither T_i nor its reconstructed position is defined).
    """
    rest = np.asarray(rest, dtype=np.float64)
    faces = np.asarray(faces)
    if rest.ndim != 2 or rest.shape[1] != 3:
        raise MeshError(f"rest mesh: positions must have shape (V, 3), got {rest.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise MeshError(f"rest mesh: faces must have shape (F, 3) with F > 0, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise MeshError(f"rest mesh: faces must be integer indices, got dtype {faces.dtype}")
    faces = faces.astype(np.int64)
    n_verts = len(rest)
    bad = ~np.isfinite(rest).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise MeshError(f"rest mesh: {int(bad.sum())} vertices have non-finite coordinates, e.g. vertex {i} "
                        f"at {rest[i].tolist()}")
    if faces.min() < 0 or faces.max() >= n_verts:
        f = int(np.argmax((faces < 0).any(1) | (faces >= n_verts).any(1)))
        raise MeshError(f"rest mesh: face {f} {faces[f].tolist()} indexes outside 0..{n_verts - 1}")
    repeat = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    if repeat.any():
        f = int(np.argmax(repeat))
        raise MeshError(f"rest mesh: {int(repeat.sum())} faces repeat a vertex, e.g. face {f} {faces[f].tolist()}")
    used = np.zeros(n_verts, bool)
    used[faces.ravel()] = True
    if not used.all():
        i = int(np.argmin(used))
        raise MeshError(f"rest mesh: {int((~used).sum())} isolated vertices (in no face, so no 1-ring), "
                        f"e.g. vertex {i}")
    area2 = np.linalg.norm(_face_cross(rest[None], faces)[0], axis=1)
    e = _mesh.edges(faces)
    scale = np.mean(np.sum((rest[e[:, 0]] - rest[e[:, 1]]) ** 2, axis=1))
    flat = area2 <= _DEGENERATE_AREA * scale
    if flat.any():
        f = int(np.argmax(flat))
        raise MeshError(f"rest mesh: {int(flat.sum())} faces have zero area (cotangent weights undefined), "
                        f"e.g. face {f} {faces[f].tolist()}")
    return rest, faces


def check_frames(frames: np.ndarray, n_verts: int) -> np.ndarray:
    """Validate deformed frames: ``(N, V, 3)`` (a single ``(V, 3)`` frame is promoted), all finite.

    Raises :class:`~meshae.MeshError` naming the frame and vertex of a non-finite coordinate, or the vertex
    count that differs from the rest mesh's.
    """
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim == 2:
        frames = frames[None]
    if frames.ndim != 3 or frames.shape[2] != 3:
        raise MeshError(f"frames must have shape (N, V, 3), got {frames.shape}")
    if frames.shape[1] != n_verts:
        raise MeshError(f"frames have {frames.shape[1]} vertices but the rest mesh has {n_verts}")
    bad = ~np.isfinite(frames).all(axis=2)
    if bad.any():
        m, i = np.unravel_index(int(np.argmax(bad)), bad.shape)
        raise MeshError(f"{int(bad.sum())} non-finite vertex positions in the frames, e.g. frame {m} vertex {i}")
    return frames


def edge_weights(rest: np.ndarray, faces: np.ndarray, weights: str = DEFAULT_WEIGHTS) -> sp.csr_matrix:
    """Symmetric edge weights c_ij of the rest mesh, (V, V) CSR with a zero diagonal.

    The same c_ij weight the 1-ring least squares of T_i (Section 3) and the reconstruction Laplacian.

    ``weights``:

    - ``"intrinsic_delaunay_capped"`` (default): the ``"intrinsic_delaunay"`` weights clipped to
      ``[0, WEIGHT_CAP = 1]``. Sliver triangles (two angles near 0) give cotangent weights of 10-100, so one
      edge decides T_i alone and a bent sheet's S deviates from I by up to 3.7 (23 on a stretched one); the
      cap bounds every edge to about 1.7x an equilateral pair's weight and changes nothing on clean meshes.
    - ``"intrinsic_delaunay"``: cotangent weights ``(cot a + cot b) / 2`` of libigl's intrinsic
      Delaunay triangulation of the rest mesh (``igl.intrinsic_delaunay_cotmatrix``). Edge flips in the
      intrinsic metric make every interior weight non-negative, so A_i is positive semi-definite, while the
      weights stay those of a (better) discretisation of the same surface. The pairs (i, j) are the intrinsic
      edges: a flipped edge joins two vertices across a quad, and its vector p_i - p_j is still a chord of the
      surface. Boundary edges cannot be flipped; a negative weight left there (an obtuse angle facing the
      boundary) is clamped to zero.
    - ``"uniform"``: c_ij = 1 on every mesh edge.
    - ``"cotan_clamped"``: ``max((cot a + cot b) / 2, 0)``; negative weights dropped.
    - ``"cotan_abs"``: ``(|cot a| + |cot b|) / 2``, a positive map of the cotangents like the released code's;
      sliver triangles (angles near 180 degrees) get huge weights.
    - ``"cotan"``: the raw signed cotangent weights ``(cot a + cot b) / 2`` (the off-diagonal of
      ``igl.cotmatrix``), kept for comparison. Negative weights can make A_i indefinite: T_i is then a
      stationary point, not a minimiser, of the least squares; a vertex whose A_i is singular is rejected.
    """
    rest = np.asarray(rest, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n = len(rest)
    if weights == "uniform":
        W = (_mesh.adjacency(faces, n) > 0).astype(np.float64)
    elif weights in ("intrinsic_delaunay", "intrinsic_delaunay_capped"):
        L, _, _ = igl.intrinsic_delaunay_cotmatrix(rest, faces)
        W = _off_diagonal(sp.csr_matrix(L))
        W.data = np.clip(W.data, 0.0, WEIGHT_CAP if weights == "intrinsic_delaunay_capped" else np.inf)
    elif weights in ("cotan", "cotan_clamped"):
        W = _off_diagonal(sp.csr_matrix(igl.cotmatrix(rest, faces)))
        if weights == "cotan_clamped":
            W.data = np.maximum(W.data, 0.0)
    elif weights == "cotan_abs":
        C = np.abs(igl.cotmatrix_entries(rest, faces))  # (F, 3): cot/2 of the angle opposite edge [1,2],[2,0],[0,1]
        i = faces[:, [1, 2, 0]].ravel()
        j = faces[:, [2, 0, 1]].ravel()
        c = C.ravel()
        W = sp.coo_matrix((np.r_[c, c], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    else:
        raise ValueError(f"unknown weights {weights!r}; choose one of {WEIGHT_CHOICES}")
    # Exact-zero weights (co-circular quads, right angles) come out as +-1e-17 rounding; drop them all so that
    # the pair set does not depend on the rounding (e.g. of a translated copy of the mesh).
    W.data[np.abs(W.data) <= 1e-12 * np.abs(W.data).max()] = 0.0
    W.eliminate_zeros()
    W.sort_indices()
    return W


def _off_diagonal(M: sp.csr_matrix) -> sp.csr_matrix:
    M = M.tocsr(copy=True)
    M.setdiag(0.0)
    M.eliminate_zeros()
    return M


def laplacian(W: sp.spmatrix) -> sp.csr_matrix:
    """Weighted graph Laplacian ``L = diag(sum_j c_ij) - C`` of edge weights W (V, V) (Section 3 reconstruction)."""
    W = sp.csr_matrix(W)
    return (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()


def vertex_normals(frames: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals of every frame, (N, V, 3); a zero normal stays zero (no NaN).

    ``frames`` is (N, V, 3) (or (V, 3), giving (V, 3)). The normal of vertex i is the sum of the (unnormalised,
    twice-area) normals of its faces, normalised; where that sum vanishes (all incident faces collapsed), the
    zero vector is returned and the normal row of T_i then maps the rest normal to zero.
    """
    frames = np.asarray(frames, dtype=np.float64)
    single = frames.ndim == 2
    frames = frames[None] if single else frames
    n_frames, n_verts = frames.shape[:2]
    faces = np.asarray(faces, dtype=np.int64)
    fn = _face_cross(frames, faces)  # (N, F, 3)
    inc = _incidence(faces, n_verts)
    vn = (inc @ fn.transpose(1, 0, 2).reshape(len(faces), -1)).reshape(n_verts, n_frames, 3).transpose(1, 0, 2)
    norm = np.linalg.norm(vn, axis=2, keepdims=True)
    vn = np.divide(vn, norm, out=np.zeros_like(vn), where=norm > 0)
    return vn[0] if single else vn


def _face_cross(frames: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, F, 3) cross products (p1 - p0) x (p2 - p0): twice the area times the unit face normal."""
    p0, p1, p2 = (frames[:, faces[:, k]] for k in range(3))
    u, v = p1 - p0, p2 - p0
    return np.stack([u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1], u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
                     u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]], axis=-1)


def _incidence(faces: np.ndarray, n_verts: int) -> sp.csr_matrix:
    """(V, F) vertex-face incidence, 1 where vertex i is a corner of face f."""
    rows = faces.ravel()
    cols = np.repeat(np.arange(len(faces)), 3)
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_verts, len(faces)))


@dataclass(frozen=True, eq=False)
class RestGeometry:
    """Everything about the rest mesh that the ACAP feature and its reconstruction reuse for every frame.

    Attributes
    ----------
    rest : (V, 3) rest positions p_{1,i};  faces : (F, 3);  weights : the weight choice's name.
    W : (V, V) CSR edge weights c_ij (:func:`edge_weights`).
    edges : (E, 2) the mesh's undirected edges (the 1-rings; used for ring lengths and consistency).
    ring : (V, E) CSR averaging operator: ``(ring @ x)_i`` = mean of x over the mesh edges at vertex i.
    K : (3V, V) CSR, block beta holding ``c_ij (p_i - p_j)[beta]`` at (i, j): assembles B_i and the
        reconstruction's right-hand side without any (E, 3, 3) temporary.
    a : (V, 3) ``sum_j c_ij (p_i - p_j)`` (= L p).
    normal_weight : the normal row's weight factor nu.
    normal_row : (V,) ``omega_i = nu * sum_j |c_ij| / deg_i``, the weight of vertex i's normal row.
    rest_normals : (V, 3) unit area-weighted normals n_i;  rest_ring : (V,) mean 1-ring edge length h_i.
    A : (V, 3, 3) ``sum_j c_ij e_ij e_ij^T + omega_i (0.3 h_i)^2 n_i n_i^T``;  A_inv : its inverse.
    """

    rest: np.ndarray
    faces: np.ndarray
    weights: str
    W: sp.csr_matrix
    edges: np.ndarray
    ring: sp.csr_matrix
    K: sp.csr_matrix
    a: np.ndarray
    normal_weight: float
    normal_row: np.ndarray
    rest_normals: np.ndarray
    rest_ring: np.ndarray
    A: np.ndarray
    A_inv: np.ndarray

    @property
    def n_verts(self) -> int:
        return len(self.rest)


def rest_geometry(rest: np.ndarray, faces: np.ndarray, weights: str = DEFAULT_WEIGHTS,
                  normal_weight: float = 1.0) -> RestGeometry:
    """Validate the rest mesh and precompute the per-vertex least-squares normal matrices A_i (and inverses).

    ``A_i = sum_{j in N(i)} c_ij e_ij e_ij^T + omega_i g_i g_i^T`` with ``e_ij = p_i - p_j`` (rest) and the
    normal row ``g_i = 0.3 h_i n_i`` (h_i the mean rest 1-ring edge length, n_i the unit area-weighted
    normal) weighted by ``omega_i = normal_weight * sum_j |c_ij| / deg_i`` (deg_i: mesh 1-ring size), i.e. the
    normal acts like one more 1-ring edge of length 0.3 h_i along n_i, as in the released ACAP code.
    ``normal_weight=0`` drops it (then every planar 1-ring is rejected, since its edges have rank 2).

    Raises :class:`~meshae.MeshError` for a bad rest mesh (:func:`check_rest_mesh`) and for a vertex whose
    A_i is singular (``|lambda|_min <= 1e-12 |lambda|_max``), naming the vertex.
    """
    rest, faces = check_rest_mesh(rest, faces)
    if not np.isfinite(normal_weight) or normal_weight < 0:
        raise ValueError(f"normal_weight must be finite and >= 0, got {normal_weight}")
    n = len(rest)
    W = edge_weights(rest, faces, weights)
    Wc = W.tocoo()
    i, j, c = Wc.row, Wc.col, Wc.data
    e = rest[i] - rest[j]  # (P, 3) directed pairs
    K = sp.vstack([sp.csr_matrix((c * e[:, b], (i, j)), shape=(n, n)) for b in range(3)]).tocsr()
    a = np.stack([np.bincount(i, c * e[:, b], minlength=n) for b in range(3)], axis=1)
    A = np.stack([np.bincount(i, c * e[:, p] * e[:, q], minlength=n) for p in range(3) for q in range(3)],
                 axis=1).reshape(n, 3, 3)
    edges = _mesh.edges(faces)
    ring = _ring_mean(edges, n)
    rest_ring = ring @ np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    degree = np.bincount(edges.ravel(), minlength=n)
    omega = normal_weight * np.bincount(i, np.abs(c), minlength=n) / degree
    normals = vertex_normals(rest, faces)
    g = NORMAL_LENGTH * rest_ring[:, None] * normals
    A = A + omega[:, None, None] * g[:, :, None] * g[:, None, :]
    lam = np.abs(np.linalg.eigvalsh(A))
    bad = lam[:, 0] <= _MIN_CONDITION * lam[:, 2]
    if bad.any():
        v, count = int(np.argmax(bad)), int(bad.sum())
        if normal_weight <= 0:
            hint = "; planar 1-rings need the normal row: normal_weight > 0"
        elif degree[v] <= 2:
            hint = (f"; vertex {v} lies on a single triangle (a fin or a dangling triangle), whose angle opposite "
                    "one of its edges is too wide to give that edge a weight")
        else:
            hint = f"; its {degree[v]} edges carry almost no weight (needle or flat triangles around it)"
        raise MeshError(f"rest mesh: {'1 vertex has' if count == 1 else f'{count} vertices have'} too few weighted "
                        f"edges to determine its deformation gradient T (a singular normal matrix A_i), e.g. vertex "
                        f"{v}{hint}")
    return RestGeometry(rest=rest, faces=faces, weights=weights, W=W, edges=edges, ring=ring, K=K, a=a,
                        normal_weight=float(normal_weight), normal_row=omega, rest_normals=normals,
                        rest_ring=rest_ring, A=A, A_inv=np.linalg.inv(A))


def _ring_mean(edges: np.ndarray, n_verts: int) -> sp.csr_matrix:
    rows = np.r_[edges[:, 0], edges[:, 1]]
    cols = np.r_[np.arange(len(edges)), np.arange(len(edges))]
    M = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_verts, len(edges)))
    deg = np.maximum(np.asarray(M.sum(axis=1)).ravel(), 1)
    return (sp.diags(1.0 / deg) @ M).tocsr()


def gradient_rhs(geom: RestGeometry, frames: np.ndarray) -> np.ndarray:
    """The matrices ``B_i = sum_j c_ij e'_ij e_ij^T + omega_i g'_i g_i^T`` of every frame, (N, V, 3, 3).

    ``e'_ij = p'_i - p'_j`` are the deformed 1-ring edges and ``g'_i = 0.3 h'_i n'_i`` the deformed normal row:
    the deformed unit normal scaled by 0.3 times the deformed 1-ring's mean edge length h'_i. Scaling by the
    deformed length (not the rest one) makes the row exact for every similarity x -> s Q x: there
    ``g'_i = s Q g_i``, so ``B_i = s Q A_i`` and ``T_i = s Q`` exactly, planar 1-rings included.

    Assembled without per-edge 3x3 temporaries: ``sum_j c_ij e'_ij e_ij^T = p'_i a_i^T - sum_j p'_j (c_ij e_ij)^T``,
    the last term being one sparse product of ``geom.K`` (3V x V) with the frames arranged as (V, 3N).
    """
    frames = check_frames(frames, geom.n_verts)
    n_frames, n = frames.shape[:2]
    X = frames.transpose(1, 0, 2).reshape(n, 3 * n_frames)
    Y = (geom.K @ X).reshape(3, n, n_frames, 3).transpose(2, 1, 3, 0)  # [m, i, alpha, beta]
    B = frames[:, :, :, None] * geom.a[None, :, None, :] - Y
    if geom.normal_weight > 0:
        e = geom.edges
        lengths = np.linalg.norm(frames[:, e[:, 0]] - frames[:, e[:, 1]], axis=2)  # (N, E)
        h = (geom.ring @ lengths.T).T  # (N, V)
        g_def = (NORMAL_LENGTH * h)[:, :, None] * vertex_normals(frames, geom.faces)
        g_rest = NORMAL_LENGTH * geom.rest_ring[:, None] * geom.rest_normals
        B += (geom.normal_row[None, :, None, None] * g_def[:, :, :, None]) * g_rest[None, :, None, :]
    return B


def deformation_gradients(rest: np.ndarray, frames: np.ndarray, faces: np.ndarray,
                          weights: str = DEFAULT_WEIGHTS, normal_weight: float = 1.0,
                          geometry: RestGeometry | None = None) -> np.ndarray:
    """Per-vertex deformation gradients T_{m,i}, (N, V, 3, 3) float64 (the first equation of Section 3).

    ``T_i = argmin_T sum_{j in N(i)} c_ij |(p'_i - p'_j) - T (p_i - p_j)|^2 + omega_i |g'_i - T g_i|^2``, i.e.
    ``T_i = B_i A_i^{-1}`` (:func:`rest_geometry`, :func:`gradient_rhs`), with the normal row g (0.3 x the mean
    1-ring edge length along the vertex normal; deformed: the deformed normal times 0.3 x the deformed mean
    ring length) that keeps T defined on planar 1-rings, where the edges alone have rank 2.

    Properties (tested): a global similarity ``s Q`` comes back exactly in every T_i (planar meshes too). A
    general affine map M is recovered exactly on a planar mesh in its in-plane part (``T_i u = M u`` for
    in-plane u); its normal column there is the deformed normal row, which need not equal ``M n``. Where a
    1-ring spans 3D, ``normal_weight=0`` recovers M exactly, and the normal row biases T_i toward mapping g_i
    to g'_i: ``T_i = M + omega_i (g'_i - M g_i) g_i^T A_i^{-1}``, zero for similarities, growing with
    ``normal_weight`` (about proportionally when small) and with M's departure from a similarity (notebook 01
    prints it on the body for several weights). On a smooth
    surface the edges' components along n_i are only O(curvature h^2), so the normal row, not the edges,
    decides T_i n_i: the price of a T that is defined on flat 1-rings (the flag) and stable on nearly flat ones.

    Pass ``geometry`` (from :func:`rest_geometry`) to reuse the rest-mesh precomputation across calls.
    """
    geom = geometry if geometry is not None else rest_geometry(rest, faces, weights, normal_weight)
    return gradient_rhs(geom, frames) @ geom.A_inv[None]
