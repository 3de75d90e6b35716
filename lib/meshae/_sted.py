"""STED, the spatio-temporal edge difference of Vasa and Skala (2011), "A perception correlated comparison
method for dynamic meshes", IEEE Trans. Visualization and Computer Graphics 17(2), 220-230.

Tan et al. report STED next to E_rms (Sec. 6, Table 1, Fig. 3): E_rms counts how far vertices move, STED how
much the local shape (edge lengths) and the motion (vertex speeds) are distorted, which is what a viewer
notices; a rigid motion of the whole shape costs E_rms a lot and STED nothing.

No public implementation was found (``docs/authors-code.md``, "Evaluation"); this one follows the paper's
definition as recalled, with every parameter documented in :func:`sted`. What is certain: the spatial part is
a local, edge-length weighted standard deviation of relative edge-length differences over a topological
neighbourhood; the temporal part compares "temporal edges" joining a vertex to itself in the next frame;
the two are combined as sqrt(STED_s^2 + c^2 STED_t^2). The default values below are our choices (see
:func:`sted`), not verified against the paper's text.

Taught in notebook 09 (``09_evaluation.ipynb``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from . import mesh
from .errors import MeshError

#: Defaults (see :func:`sted`): neighbourhood radius in edge hops, frame rate, temporal speed constant in
#: shape sizes (:func:`shape_size`) per second, weight c of the temporal part.
NEIGHBOURHOOD = 2
FPS = 25.0
SPEED = 1.0
C_WEIGHT = 0.5


def neighbourhood_edges(faces, n_verts: int, rings: int) -> sp.csr_matrix:
    """(V, E) 0/1 matrix: M[v, e] = 1 iff both ends of edge e lie within ``rings`` edge hops of vertex v.

    Edges are :func:`meshae.mesh.edges` order. rings = 1 gives the closed 1-ring fan (spokes and rim).
    """
    if isinstance(rings, bool) or not isinstance(rings, (int, np.integer)) or rings < 1:
        raise MeshError(f"sted: neighbourhood must be an integer number of rings >= 1, got {rings!r}")
    e = mesh.edges(faces)
    step = (mesh.adjacency(faces, n_verts) + sp.identity(n_verts, format="csr")).tocsr()
    reach = step.copy()
    for _ in range(rings - 1):
        reach = (reach @ step).tocsr()
        reach.data[:] = 1.0
    reach = reach.tocsc()
    return reach[:, e[:, 0]].multiply(reach[:, e[:, 1]]).tocsr()


def _edge_lengths(frames, e):
    return np.linalg.norm(frames[:, e[:, 1]] - frames[:, e[:, 0]], axis=-1)


def sted_spatial(truth, approx, faces, neighbourhood: int = NEIGHBOURHOOD) -> float:
    """STED_s: the mean over frames and vertices of the local deviation of relative edge-length differences.

    For frame f and edge e, ed = (|e'| - |e|) / |e| (|e| in ``truth``, |e'| in ``approx``). For vertex v, over
    the edges E(v) of its ``neighbourhood``-ring (:func:`neighbourhood_edges`), with weights |e|:
    mean_v = sum |e| ed / sum |e|, dev_v = sqrt(sum |e| (ed - mean_v)^2 / sum |e|). Dimensionless; invariant
    to rigid motions of either sequence and to a uniform scaling of ``approx`` (constant ed has deviation 0).
    """
    truth, approx, faces = _check(truth, approx, faces)
    e = mesh.edges(faces)
    M = neighbourhood_edges(faces, truth.shape[1], neighbourhood)
    L = _edge_lengths(truth, e)
    if (L <= 0).any():
        f, k = np.argwhere(L <= 0)[0]
        raise MeshError(f"sted: edge {tuple(e[k])} of truth frame {f} has zero length; relative edge "
                        "differences are undefined")
    ed = _edge_lengths(approx, e) / L - 1.0
    s0 = (M @ L.T).T                                     # (N, V)
    if (s0 <= 0).any():
        raise MeshError("sted: a vertex has no edge in its neighbourhood (a vertex used by no face?)")
    mean = (M @ (L * ed).T).T / s0
    var = (M @ (L * ed * ed).T).T / s0 - mean * mean
    return float(np.mean(np.sqrt(np.maximum(var, 0.0))))


def shape_size(verts) -> float:
    """RMS distance of the vertices (V, 3) from their centroid: the length unit of the temporal part.

    Unlike a bounding-box diagonal it does not change when the shape is rotated, so STED stays exactly
    invariant to a rigid motion applied to both sequences.
    """
    verts = np.asarray(verts, np.float64)
    return float(np.sqrt(np.mean(np.sum((verts - verts.mean(axis=0)) ** 2, axis=1))))


def sted_temporal(truth, approx, faces=None, fps: float = FPS, speed: float = SPEED) -> float:
    """STED_t: the mean over vertices and consecutive frame pairs of relative temporal-edge differences.

    The temporal edge of vertex v from frame f to f + 1 joins v to itself one time step dt = 1 / ``fps`` later;
    with positions divided by the size of the truth's first frame (:func:`shape_size`, the RMS distance of
    its vertices from their centroid) and time turned into a length by the constant ``speed`` (sizes per
    second), its length is
    tl = sqrt(||p_{f+1} - p_f||^2 + (speed dt)^2); the difference is |tl' - tl| / tl. Dimensionless,
    invariant to a common scaling of both sequences and to one rigid motion applied to a whole sequence.
    Needs N >= 2 frames.
    """
    truth, approx, _ = _check(truth, approx, faces)
    if len(truth) < 2:
        raise MeshError("sted: the temporal part needs at least 2 frames")
    if not (fps > 0 and speed > 0 and np.isfinite(fps) and np.isfinite(speed)):
        raise MeshError(f"sted: fps and speed must be positive and finite, got {fps}, {speed}")
    size = shape_size(truth[0])
    if size <= 0:
        raise MeshError("sted: the first truth frame has zero extent")
    tau2 = (speed / fps) ** 2
    tl = np.sqrt(np.sum(np.diff(truth, axis=0) ** 2, axis=-1) / size ** 2 + tau2)
    tl_approx = np.sqrt(np.sum(np.diff(approx, axis=0) ** 2, axis=-1) / size ** 2 + tau2)
    return float(np.mean(np.abs(tl_approx - tl) / tl))


def sted(truth, approx, faces, *, neighbourhood: int = NEIGHBOURHOOD, fps: float = FPS, speed: float = SPEED,
         c: float = C_WEIGHT, return_parts: bool = False):
    """STED = sqrt(STED_s^2 + c^2 STED_t^2) of Vasa and Skala (2011) between two animations of one mesh.

    Parameters
    ----------
    truth, approx : (N, V, 3) vertex positions of the reference animation and of its approximation, frames in
        time order at ``fps`` frames per second (any length unit: STED is dimensionless).
    faces : (F, 3) triangles shared by both.
    neighbourhood : radius, in edge hops (topological distance on the edge graph), of the neighbourhood over
        which the spatial deviation is taken (:func:`sted_spatial`); default 2. The paper defines the
        neighbourhood by a topological distance; the value it recommends is not certain to us (our
        recollection: a small radius of one to a few rings), so 2 is our choice.
    fps : frame rate of the sequences; the time step between frames is 1 / fps (default 25).
    speed : the constant that turns the time step into a length for the temporal edges, in units of the
        truth's first-frame size (:func:`shape_size`, the RMS distance of its vertices from their centroid) per
        second (default 1.0, our choice: a static vertex's temporal edge is then 1/25 of the size long at 25
        fps). The paper scales time by such a constant; its value and length unit there are not certain to us.
    c : weight of the temporal part (default 0.5, our best recollection of the paper's recommendation, not
        verified). With c = 0 only the spatial part counts and a single frame is accepted.
    return_parts : also return the two parts.

    Returns
    -------
    STED (float), or (STED, STED_s, STED_t) with ``return_parts``. Raises :class:`meshae.MeshError` for
    mismatched or non-finite arrays, zero-length truth edges, or fewer than 2 frames when c != 0.
    """
    truth, approx, faces = _check(truth, approx, faces)
    if not (c >= 0 and np.isfinite(c)):
        raise MeshError(f"sted: c must be >= 0 and finite, got {c}")
    spatial = sted_spatial(truth, approx, faces, neighbourhood)
    temporal = 0.0 if (c == 0 and len(truth) < 2) else sted_temporal(truth, approx, faces, fps, speed)
    total = float(np.sqrt(spatial ** 2 + c ** 2 * temporal ** 2))
    return (total, spatial, temporal) if return_parts else total


def _check(truth, approx, faces):
    a = np.asarray(truth, np.float64)
    b = np.asarray(approx, np.float64)
    if a.ndim == 2:
        a, b = a[None], (b[None] if b.ndim == 2 else b)
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise MeshError(f"sted: truth and approx must both be (N, V, 3), got shapes {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise MeshError("sted: the vertex positions contain NaN or inf")
    if faces is not None:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise MeshError(f"sted: faces must be an (F, 3) integer array, got shape {faces.shape}")
        if len(faces) == 0 or faces.min() < 0 or faces.max() >= a.shape[1]:
            raise MeshError(f"sted: faces must index vertices 0..{a.shape[1] - 1} and not be empty")
        faces = faces.astype(np.int64)
    return a, b, faces
