"""Geodesic distances on a triangle mesh by the heat method (Crane, Weischedel and Wardetzky 2013).

Sec. 4 of Tan et al. precomputes "all the geodesic distances between two vertices
using (Crane et al. 2013), which are then normalized by the largest pairwise
geodesic distance"; Eq. 5 turns them into the sparsity weights Lambda. libigl
implements the heat method (``igl.heat_geodesics_precompute`` factors the two
sparse systems once; ``igl.heat_geodesics_solve`` then costs two back-substitutions
per source), so all pairs is one factorisation and V solves.

Accuracy: the heat method with libigl's default time step t = h^2 (h the mean
edge length) approximates exact geodesics to a small fraction of the diameter,
the error shrinking as the mesh is refined and largest, relative to the distance,
in the first ring around a source. ``tests/test_geodesic.py`` compares it with
great circles on icospheres and with Euclidean distances on a flat sheet;
notebook 05 prints the sphere's error. All pairs are symmetrised ((D + D^T)/2
averages the two directions' errors) and normalised. For Lambda (Eq. 5), whose
ramp spans 0.2 of the normalised distance, an error e in d moves Lambda by at
most 5 e.

Memory: the result is a dense (V, V) float32 matrix (4 V^2 bytes); computing it needs no second copy
(symmetrisation and normalisation run in place, block by block). Training then
holds three arrays of that size at most (these distances, JAX's copy of them and
the Lambda matrix made from them), so :data:`MAX_VERTS` = 40,000 keeps them within
24 GB (3 x 6.4 GB); larger meshes are refused with a :class:`meshae.MeshError`
up front rather than failing half-way. Time grows like V^2 (V solves of cost ~V);
``benchmarks/geodesic.py`` prints it against libigl's bare calls.

Taught in notebook 05 (``05_sparsity_weights.ipynb``).
"""

from __future__ import annotations

import igl
import numpy as np

from . import mesh
from .errors import MeshError

#: Largest vertex count :func:`distances` accepts: three (V, V) float32 arrays (the distances,
#: a JAX copy, the Lambda matrix) fit in 24 GB (3 x 4 x 40,000^2 bytes = 19.2 GB).
MAX_VERTS = 40_000

_BLOCK = 1024   # rows per block when symmetrising in place (no second V x V copy)


def _check_mesh(verts, faces, where: str):
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise MeshError(f"{where}: verts must be (V, 3), got shape {verts.shape}")
    if not np.isfinite(verts).all():
        raise MeshError(f"{where}: verts contain NaN or inf (e.g. vertex {int(np.argmin(np.isfinite(verts).all(1)))})")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise MeshError(f"{where}: faces must be an (F, 3) integer array, got shape {faces.shape} of {faces.dtype}")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        raise MeshError(f"{where}: faces index vertices {faces.min()}..{faces.max()}, outside 0..{len(verts) - 1}")
    return verts, faces.astype(np.int64)


def _component_meshes(verts, faces):
    """For each connected component with at least one face: (its vertex ids, local verts, local faces)."""
    labels = mesh.component_labels(faces, len(verts))
    face_label = labels[faces[:, 0]]
    local = np.empty(len(verts), np.int64)
    for c in np.unique(face_label):
        ids = np.flatnonzero(labels == c)
        local[ids] = np.arange(len(ids))
        yield ids, verts[ids], local[faces[face_label == c]]


def _solver(verts, faces, t, where):
    if len(faces) and np.linalg.norm(np.cross(verts[faces[:, 1]] - verts[faces[:, 0]],
                                              verts[faces[:, 2]] - verts[faces[:, 0]]), axis=1).min() <= 0:
        raise MeshError(f"{where}: the mesh has zero-area triangles; the heat method's cotangent Laplacian "
                        "is undefined on them")
    data = igl.HeatGeodesicsData()
    if t is None:
        igl.heat_geodesics_precompute(verts, faces, data)
    else:
        igl.heat_geodesics_precompute(verts, faces, float(t), data)
    return data


def _solve(data, source: int, where: str) -> np.ndarray:
    d = igl.heat_geodesics_solve(data, np.array([source], np.int64))
    if not np.isfinite(d).all():
        raise MeshError(f"{where}: the heat method gave non-finite distances from vertex {source} "
                        "(degenerate or non-manifold triangles?)")
    return d


def source_distances(verts, faces, *, t: float | None = None):
    """A function ``sources -> (S, V)`` distances that reuses one heat-method factorisation.

    The precomputation (two sparse factorisations per connected component) is the expensive part of
    the heat method; a caller that asks for distances from a few sources at a time (SPLOCS picks its
    centres one by one) keeps this function and pays for the factorisation once. The returned function
    behaves exactly like :func:`from_sources` on this mesh.
    """
    verts, faces = _check_mesh(verts, faces, "geodesic.source_distances")
    components = [(ids, _solver(v, f, t, "geodesic.source_distances"))
                  for ids, v, f in _component_meshes(verts, faces)]
    n_verts = len(verts)

    def distances_from(sources) -> np.ndarray:
        sources = np.atleast_1d(np.asarray(sources, np.int64))
        if len(sources) and (sources.min() < 0 or sources.max() >= n_verts):
            raise MeshError(f"geodesic.from_sources: source vertices must be in 0..{n_verts - 1}")
        out = np.full((len(sources), n_verts), np.inf)
        out[np.arange(len(sources)), sources] = 0.0
        for ids, data in components:
            where = np.flatnonzero(np.isin(sources, ids))
            local = np.searchsorted(ids, sources[where])
            for row, s in zip(where, local):
                out[row, ids] = _solve(data, int(s), "geodesic.from_sources")
        return out

    return distances_from


def from_sources(verts, faces, sources, *, t: float | None = None) -> np.ndarray:
    """Heat-method geodesic distances from each source vertex to every vertex, in the mesh's units.

    verts (V, 3), faces (F, 3), sources (S,) vertex indices. Returns (S, V) float64, not
    symmetrised or normalised; ``inf`` where a vertex lies in another connected component
    than the source. ``t`` is the heat method's time step (default: libigl's, the mean edge
    length squared). For repeated calls on one mesh, keep :func:`source_distances` instead.
    """
    return source_distances(verts, faces, t=t)(sources)


def _symmetrise_in_place(d: np.ndarray) -> None:
    """d <- (d + d^T) / 2, block by block, so no second (V, V) array is allocated."""
    n = len(d)
    for i in range(0, n, _BLOCK):
        rows = slice(i, min(i + _BLOCK, n))
        block = d[rows, rows]
        block[...] = 0.5 * (block + block.T)
        for j in range(i + _BLOCK, n, _BLOCK):
            cols = slice(j, min(j + _BLOCK, n))
            mean = 0.5 * (d[rows, cols] + d[cols, rows].T)
            d[rows, cols] = mean
            d[cols, rows] = mean.T


def distances(verts, faces, *, t: float | None = None) -> np.ndarray:
    """All-pairs geodesic distances, symmetrised and normalised as Sec. 4 of the paper uses them.

    verts (V, 3), faces (F, 3). Returns D, (V, V) float32 with D = D^T, zero diagonal,
    entries in [0, 1]: heat-method distances (see :func:`from_sources`), averaged with
    their transpose ((D + D^T)/2, since the heat method is not exactly symmetric) and
    divided by the largest finite pairwise distance. Vertices in different connected
    components (including vertices used by no face) are ``inf`` apart; Eq. 5 maps that
    to Lambda = 1 (:func:`meshae.sparsity.support_weights`).

    Cost: one sparse factorisation per component and V back-substitutions. Raises :class:`meshae.MeshError`
    for V > :data:`MAX_VERTS`, bad arrays, zero-area triangles, or a mesh with no edge.
    """
    verts, faces = _check_mesh(verts, faces, "geodesic.distances")
    n = len(verts)
    if n > MAX_VERTS:
        raise MeshError(f"geodesic.distances: {n} vertices is more than MAX_VERTS = {MAX_VERTS}; the dense "
                        f"(V, V) float32 matrix alone would take {4 * n * n / 1e9:.1f} GB")
    d = np.full((n, n), np.inf, np.float32)
    np.fill_diagonal(d, 0.0)
    for ids, v, f in _component_meshes(verts, faces):
        data = _solver(v, f, t, "geodesic.distances")
        for s, i in enumerate(ids):
            d[i, ids] = _solve(data, s, "geodesic.distances")
    _symmetrise_in_place(d)
    np.fill_diagonal(d, 0.0)
    largest = _largest_finite(d)
    if largest <= 0:
        raise MeshError("geodesic.distances: the mesh has no edge, so there is no distance to normalise by")
    d /= np.float32(largest)
    return d


def _largest_finite(d: np.ndarray) -> float:
    """max of the finite entries of d, a block of rows at a time (no (V, V) temporary)."""
    largest = 0.0
    for i in range(0, len(d), _BLOCK):
        block = d[i:i + _BLOCK]
        largest = max(largest, float(np.max(block, where=np.isfinite(block), initial=0.0)))
    return largest
