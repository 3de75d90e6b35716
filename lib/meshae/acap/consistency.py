"""Consistent axis-angle: choosing each vertex's rotation vector among its 2-pi representatives.


A rotation with principal axis w and angle theta in [0, pi] is represented by every vector of the lattice
``{w (theta + 2 pi k) : k integer}`` on its axis line. The paper's set Omega (Section 3) writes the same
vectors as two families, ``(w, theta + 2 pi t)`` and ``(-w, -theta + 2 pi t)``: ``-w(-theta + 2 pi t) =
w(theta - 2 pi t)``, so one integer k per vertex and frame encodes both the paper's axis sign
(``k >= 0``: along w, ``k <= -1``: along -w) and its cycle integer. The identity (theta = 0) is special: its
axis is free, so its representatives ``2 pi k u`` fill spheres of radius ``2 pi |k|``.

The choice minimises, per frame, the consistency objective ``E = sum over mesh edges (i, j) |r_i - r_j|^2``
(Gao et al. 2017 minimise differences of adjacent axes and angles; this is that in one integer per vertex),
with the root's representative held fixed:

1. breadth-first propagation from a root (:func:`propagate`): level by level, each vertex takes the
   representative nearest its BFS parent's (on a tree whose axes agree this is exact: each edge's smallest
   difference then does not depend on which representative the parent holds);
2. refinement (:func:`refine`): Gauss-Seidel sweeps over colour classes (independent sets of the mesh graph).
   For vertex i the exact minimiser of its part of E, ``deg_i |r_i - mean_j r_j|^2``, is the representative
   nearest the mean of its neighbours: closed form, so a whole colour class (no two adjacent) moves at once
   and E never increases. When single moves stop, edge-pair moves (both ends change their integers together)
   are tried around defects, then single sweeps again, until nothing changes;
3. :func:`consistent_rotation_vectors` refines two starts (the parent propagation and one toward the mean of
   the already-assigned neighbours) and keeps, per frame, the one with the lower E.

Taught in notebook 02 (``02_axis_angle_consistency.ipynb``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, shortest_path

from .. import mesh as _mesh
from ..errors import MeshError
from .rotations import IDENTITY_ANGLE, rotation_exp, rotation_log

TWO_PI = 2.0 * np.pi


def graph_of(faces: np.ndarray, n_verts: int) -> sp.csr_matrix:
    """Unweighted symmetric adjacency (V, V) CSR of the mesh edges: the graph E sums over."""
    return sp.csr_matrix(_mesh.adjacency(faces, n_verts))


def consistency_objective(r: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-frame consistency objective ``E_m = sum_{edges (i,j)} |r_{m,i} - r_{m,j}|^2``, (N,) float64.

    ``r`` is (N, V, 3) rotation vectors (or (V, 3), giving a scalar array).
    """
    return _objective(np.asarray(r, dtype=np.float64), _mesh.edges(np.asarray(faces, dtype=np.int64)))


def _objective(r: np.ndarray, edges: np.ndarray) -> np.ndarray:
    if r.ndim == 2:
        d = r[edges[:, 0]] - r[edges[:, 1]]
        return np.einsum("ek,ek->", d, d)
    rv = np.ascontiguousarray(r.transpose(1, 0, 2))  # vertex-major: the edge gathers read contiguous rows
    d = rv[edges[:, 0]] - rv[edges[:, 1]]
    return np.einsum("emk,emk->m", d, d)


def axis_angle(principal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split principal rotation vectors (..., 3) into unit axis w, angle theta in [0, pi] and a ``free`` mask.

    ``free`` marks rotations with theta < IDENTITY_ANGLE (1e-9 rad): the identity, whose axis is undefined;
    their w is set to zero.
    """
    theta = np.linalg.norm(principal, axis=-1)
    free = theta < IDENTITY_ANGLE
    w = np.divide(principal, theta[..., None], out=np.zeros_like(principal), where=~free[..., None])
    return w, theta, free


def nearest_representative(w: np.ndarray, theta: np.ndarray, free: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The representative of each rotation nearest ``target``, broadcast over (..., 3).

    For an axis w: ``w (theta + 2 pi k)`` with ``k = round((w . target - theta) / 2 pi)``, the exact minimiser of
    ``|w (theta + 2 pi k) - target|`` over the integers. For the identity (``free``): ``2 pi round(|t| / 2 pi)
    t / |t|``, the nearest point of the spheres of radius ``2 pi k`` (zero when the target is zero).
    """
    k = np.rint((np.einsum("...k,...k->...", w, target) - theta) / TWO_PI)
    r = w * (theta + TWO_PI * k)[..., None]
    if free.any():
        tn = np.linalg.norm(target, axis=-1)
        rho = TWO_PI * np.rint(tn / TWO_PI)
        scale = np.divide(rho, tn, out=np.zeros_like(tn), where=tn > 0)
        r = np.where(free[..., None], target * scale[..., None], r)
    return r


def bfs_levels(graph: sp.csr_matrix, root: int) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """Breadth-first tree of the mesh graph, grouped by level.

    Returns ``roots`` (one per connected component: ``root`` for its own, the lowest-index vertex for every
    other), ``levels`` (list of vertex-index arrays for depth 1, 2, ...; roots excluded) and ``parent`` (V,)
    (-1 at roots; a neighbour one level up otherwise). One scipy BFS (``shortest_path``, unweighted) from a
    virtual hub vertex joined to every component root.
    """
    n = graph.shape[0]
    if not 0 <= root < n:
        raise ValueError(f"root {root} is not a vertex index (0..{n - 1})")
    _, labels = connected_components(graph, directed=False)
    first = np.full(labels.max() + 1, n)
    np.minimum.at(first, labels, np.arange(n))
    first[labels[root]] = root
    roots = np.sort(first)
    hub = sp.csr_matrix((np.ones(len(roots)), (np.full(len(roots), n), roots)), shape=(n + 1, n + 1))
    g = sp.bmat([[sp.csr_matrix(graph), None], [None, sp.csr_matrix((1, 1))]]).tocsr() + hub + hub.T
    dist, pred = shortest_path(g, directed=False, unweighted=True, indices=n, return_predecessors=True)
    depth = np.rint(dist[:n]).astype(np.int64) - 1
    parent = pred[:n].astype(np.int64)
    parent[roots] = -1
    order = np.argsort(depth, kind="stable")
    bounds = np.searchsorted(depth[order], np.arange(1, depth.max() + 2))
    levels = [order[bounds[d - 1]:bounds[d]] for d in range(1, len(bounds))]
    return roots, levels, parent


def propagate(w: np.ndarray, theta: np.ndarray, free: np.ndarray, graph: sp.csr_matrix, root: int = 0,
              sequence: bool = True, target: str = "parent") -> np.ndarray:
    """Breadth-first propagation of representatives from a root, all frames at once: (N, V, 3).

    ``w, theta, free`` are (N, V, ...) from :func:`axis_angle`. The root of each connected component takes its
    principal representative in frame 0; with ``sequence=True`` (frames are an ordered animation), in frame
    m > 0 it takes the representative nearest its own in frame m - 1, so the whole field follows the root
    continuously through 180 degrees and beyond (the only loop over frames, for the roots alone). With
    ``sequence=False`` (unordered poses) every frame's root keeps its principal representative, as in the
    released code. Every other vertex takes, level by level of the BFS tree (each level one vectorised step
    over its vertices and all frames), the representative nearest ``target``: ``"parent"``, its BFS parent's
    (the released code's rule), or ``"visited"``, the mean of its neighbours already assigned (those one level
    up), which averages out a single noisy parent.
    """
    roots, levels, parent = bfs_levels(graph, root)
    wv = w.transpose(1, 0, 2)
    tv, fv = theta.T, free.T
    rv = np.zeros(wv.shape)  # vertex-major (V, N, 3): a level's rows are contiguous
    rv[roots] = wv[roots] * tv[roots][..., None]
    if sequence:
        for m in range(1, rv.shape[1]):
            rv[roots, m] = nearest_representative(wv[roots, m], tv[roots, m], fv[roots, m], rv[roots, m - 1])
    if target == "visited":
        G = sp.csr_matrix(graph)
        done = np.zeros(len(rv))
        done[roots] = 1.0
    elif target != "parent":
        raise ValueError(f"target must be 'parent' or 'visited', got {target!r}")
    for lv in levels:
        if target == "parent":
            goal = rv[parent[lv]]
        else:
            rows = G[lv]
            count = rows @ done  # unassigned vertices are still zero in rv, so the sum runs over assigned ones
            goal = (rows @ rv.reshape(len(rv), -1)).reshape(len(lv), -1, 3) / count[:, None, None]
            done[lv] = 1.0
        rv[lv] = nearest_representative(wv[lv], tv[lv], fv[lv], goal)
    return np.ascontiguousarray(rv.transpose(1, 0, 2))


def colour_classes(graph: sp.csr_matrix, seed: int = 0) -> list[np.ndarray]:
    """Independent sets covering the vertices (a proper colouring of ``graph``), vectorised.

    Jones-Plassmann: in each round every uncoloured vertex whose random priority beats all its uncoloured
    neighbours takes the smallest colour none of its neighbours has (found from bit masks of the neighbours'
    colours). Each round is vectorised over the vertices still uncoloured; a triangle mesh needs about 5-8
    colours.
    """
    G = sp.csr_matrix(graph)
    n = G.shape[0]
    prio = np.random.default_rng(seed).permutation(n)
    colour = np.full(n, -1, np.int64)
    todo = np.arange(n)
    while len(todo):
        rows = G[todo]
        p = np.where(colour < 0, prio, -1)
        nb_max = _row_reduce(np.maximum, p[rows.indices], rows.indptr, -1)
        picked = todo[prio[todo] > nb_max]
        colour[picked] = _smallest_free_colour(G[picked], colour)
        todo = todo[colour[todo] < 0]
    return [np.flatnonzero(colour == c) for c in range(colour.max() + 1)]


def _row_reduce(ufunc, values: np.ndarray, indptr: np.ndarray, empty):
    """``ufunc.reduceat`` over CSR rows, with ``empty`` for rows without entries."""
    out = np.full(len(indptr) - 1, empty, dtype=values.dtype if len(values) else np.asarray(empty).dtype)
    nonempty = np.flatnonzero(np.diff(indptr) > 0)
    if len(nonempty):
        out[nonempty] = ufunc.reduceat(values, indptr[nonempty])
    return out


def _smallest_free_colour(rows: sp.csr_matrix, colour: np.ndarray) -> np.ndarray:
    """For each row (a vertex), the smallest colour none of its neighbours (the row's columns) has."""
    nb = colour[rows.indices]
    out = np.full(rows.shape[0], -1, np.int64)
    word = 0
    while (out < 0).any():  # 64 colours per bit-mask word
        local = nb - 64 * word
        inside = (local >= 0) & (local < 64)
        bits = np.where(inside, np.left_shift(np.uint64(1), np.where(inside, local, 0).astype(np.uint64)),
                        np.uint64(0))
        mask = _row_reduce(np.bitwise_or, bits, rows.indptr, np.uint64(0))
        lowest = ~mask & (mask + np.uint64(1))  # the lowest zero bit of the mask
        has = (lowest != 0) & (out < 0)
        out[has] = 64 * word + np.round(np.log2(lowest[has].astype(np.float64))).astype(np.int64)
        word += 1
    return out


def edge_classes(graph: sp.csr_matrix, edges: np.ndarray, seed: int = 0) -> list[np.ndarray]:
    """``edges`` (E, 2) grouped into classes whose edges are at graph distance >= 2 from each other.

    Two edges conflict when an endpoint of one equals or neighbours an endpoint of the other, so the pair moves
    of one class change disjoint sets of terms of E. Colouring of the conflict graph by :func:`colour_classes`.
    """
    G = sp.csr_matrix(graph)
    n = G.shape[0]
    ids = np.arange(len(edges))
    inc = sp.csr_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[ids, ids])),
                        shape=(n, len(edges)))
    near = ((G + sp.identity(n)) > 0).astype(np.float64)
    conflict = (inc.T @ near @ inc).tocsr()
    conflict.setdiag(0)
    conflict.eliminate_zeros()
    return [edges[c] for c in colour_classes(conflict, seed)]


def refine(r: np.ndarray, w: np.ndarray, theta: np.ndarray, free: np.ndarray, graph: sp.csr_matrix,
           fixed: np.ndarray, max_sweeps: int = 100, classes: list[np.ndarray] | None = None,
           pairs: bool = True) -> tuple[np.ndarray, int]:
    """Colour-class Gauss-Seidel refinement of representatives; returns ``(r (N, V, 3), sweeps)``.

    Single-vertex sweeps: each vertex not in ``fixed`` moves to the representative nearest the mean of its
    neighbours' (the exact minimiser of its terms of E), a whole colour class at once. Pair sweeps (``pairs``):
    after the single sweeps stop, the two ends of each edge near a *defect* (an edge whose two vectors differ by
    more than pi in some frame; elsewhere a joint 2-pi change of two vertices lengthens every edge leaving them
    when the axes roughly agree, so the search is restricted there) try every joint change of
    their integers by -1, 0, +1 (9 combinations, exact energy change), a distance-2 edge class
    (:func:`edge_classes`) at once; this escapes minima where two neighbours must wrap together. Any move is
    accepted only where it lowers E by more than rounding (1e-12 relative), so E decreases monotonically; single
    and pair sweeps alternate until neither changes anything or ``max_sweeps`` sweeps ran. Vectorised over
    frames and over the vertices (edges) of a class; frames that stopped changing drop out of later sweeps.
    """
    n_frames, n = r.shape[:2]
    G = sp.csr_matrix(graph)
    deg = np.asarray(G.sum(axis=1)).ravel()
    movable = np.ones(n, bool)
    movable[fixed] = False
    if classes is None:
        classes = colour_classes(G)
    blocks = [(c, G[c]) for c in (c[movable[c]] for c in classes) if len(c)]
    # vertex-major copies (V, N, ...): a class's rows and the sparse products need no transposes
    rv = np.ascontiguousarray(r.transpose(1, 0, 2))
    wv = np.ascontiguousarray(w.transpose(1, 0, 2))
    tv, fv = np.ascontiguousarray(theta.T), np.ascontiguousarray(free.T)
    free_any = free.any(axis=0)
    edges = np.c_[sp.triu(G, k=1).tocoo().row, sp.triu(G, k=1).tocoo().col]
    edges = edges[movable[edges[:, 0]] & movable[edges[:, 1]] & ~free_any[edges[:, 0]] & ~free_any[edges[:, 1]]]
    active = np.arange(n_frames)
    sweeps = 0
    while sweeps < max_sweeps:
        while len(active) and sweeps < max_sweeps:
            active = active[_single_sweep(rv, active, blocks, wv, tv, fv, deg)]
            sweeps += 1
        if not pairs or sweeps >= max_sweeps or not len(edges):
            break
        d = np.linalg.norm(rv[edges[:, 0]] - rv[edges[:, 1]], axis=2) > np.pi  # (E, N) defects
        frames_d = np.flatnonzero(d.any(axis=0))
        if not len(frames_d):
            break
        near = np.zeros(n, bool)
        near[edges[d.any(axis=1)].ravel()] = True
        cand = edges[near[edges[:, 0]] | near[edges[:, 1]]]
        changed = _pair_sweep(rv, frames_d, edge_classes(G, cand), wv, G, deg)
        sweeps += 1
        active = frames_d[changed]
        if not len(active):
            break
    return np.ascontiguousarray(rv.transpose(1, 0, 2)), sweeps


_refine = refine   # consistent_rotation_vectors' argument ``refine`` (a bool) shadows the function there


def _single_sweep(rv, active, blocks, wv, tv, fv, deg) -> np.ndarray:
    """One Gauss-Seidel sweep over the colour classes on frames ``active``; which frames changed."""
    n, n_frames = rv.shape[:2]
    whole = len(active) == n_frames
    X = rv if whole else rv[:, active]
    changed = np.zeros(len(active), bool)
    for c, rows in blocks:
        mean = (rows @ X.reshape(n, -1)).reshape(len(c), len(active), 3) / deg[c][:, None, None]
        if whole:
            new = nearest_representative(wv[c], tv[c], fv[c], mean)
        else:
            new = nearest_representative(wv[c][:, active], tv[c][:, active], fv[c][:, active], mean)
        old = X[c]
        gain = np.sum((old - mean) ** 2, -1) - np.sum((new - mean) ** 2, -1)
        take = gain > 1e-12 * (np.sum(old ** 2, -1) + np.sum(mean ** 2, -1) + 1.0)
        if take.any():
            X[c] = np.where(take[..., None], new, old)
            changed |= take.any(axis=0)
    if not whole:
        rv[:, active] = X
    return changed


_OFFSETS = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], dtype=np.float64)


def _pair_energy(phi_i, phi_j, wi, wj, si, sj, di, dj):
    """The terms of E that depend on (r_i, r_j) = (w_i phi_i, w_j phi_j), up to a constant; shapes (C, A)."""
    ri = wi * phi_i[..., None]
    rj = wj * phi_j[..., None]
    return (di[:, None] * phi_i ** 2 - 2 * np.einsum("cak,cak->ca", ri, si)
            + dj[:, None] * phi_j ** 2 - 2 * np.einsum("cak,cak->ca", rj, sj)
            + np.sum((ri - rj) ** 2, -1))


def _pair_sweep(rv, active, eclasses, wv, G, deg) -> np.ndarray:
    """One sweep of joint (k_i, k_j) moves over the edge classes on frames ``active``; which frames changed."""
    n = rv.shape[0]
    X = rv[:, active]
    changed = np.zeros(len(active), bool)
    for e in eclasses:
        i, j = e[:, 0], e[:, 1]
        flat = X.reshape(n, -1)
        si = (G[i] @ flat).reshape(len(e), len(active), 3) - X[j]  # neighbours of i except j
        sj = (G[j] @ flat).reshape(len(e), len(active), 3) - X[i]
        wi, wj = wv[i][:, active], wv[j][:, active]
        phi_i = np.einsum("cak,cak->ca", wi, X[i])  # current signed angles along the axes: r = w phi
        phi_j = np.einsum("cak,cak->ca", wj, X[j])
        di, dj = deg[i] - 1, deg[j] - 1
        cands = np.stack([_pair_energy(phi_i + TWO_PI * a, phi_j + TWO_PI * b, wi, wj, si, sj, di, dj)
                          for a, b in _OFFSETS])  # (9, C, A)
        best = np.argmin(cands, axis=0)
        gain = cands[4] - np.take_along_axis(cands, best[None], 0)[0]
        take = (gain > 1e-12 * (phi_i ** 2 + phi_j ** 2 + 1.0)) & (best != 4)
        if take.any():
            X[i] = np.where(take[..., None], wi * (phi_i + TWO_PI * _OFFSETS[best, 0])[..., None], X[i])
            X[j] = np.where(take[..., None], wj * (phi_j + TWO_PI * _OFFSETS[best, 1])[..., None], X[j])
            changed |= take.any(axis=0)
    rv[:, active] = X
    return changed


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
    cycle integer together, see this module's docstring); the identity (theta < 1e-9) has a free axis.
    The choice minimises ``E_m = sum over mesh edges |r_i - r_j|^2`` per frame with the roots fixed:
    breadth-first propagation (:func:`propagate`, nearest representative to the BFS parent's, level by level,
    vectorised over a level's vertices and all frames), then refinement (:func:`refine`: colour-class
    Gauss-Seidel with exact per-vertex minimisers, plus edge-pair moves around defects, monotone acceptance).
    A second start, propagated toward the mean of already-assigned neighbours (``target="visited"``), is
    refined too and each frame keeps the lower E. No integer-programming solver is needed; on small meshes the
    tests compare with exhaustive enumeration (optimum reached in 37 of 40 random or rough fields on each of
    two meshes, mean gap 0.5% and 2.1%).
    """
    x = np.asarray(R_or_logs, dtype=np.float64)
    if x.shape[-2:] == (3, 3):
        x = rotation_log(x)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"expected (N, V, 3) rotation vectors or (N, V, 3, 3) rotations, got {x.shape}")
    if not np.isfinite(x).all():
        m, i = np.unravel_index(int(np.argmax(~np.isfinite(x).all(-1))), x.shape[:2])
        raise MeshError(f"non-finite rotations, e.g. frame {m} vertex {i}")
    n = x.shape[1]
    G = graph_of(faces, n)
    # Reduce any input vector to its principal representative (angle in [0, pi]) first.
    x = rotation_log(rotation_exp(x)) if (np.linalg.norm(x, axis=-1) > np.pi).any() else x
    w, theta, free = axis_angle(x)
    edges = np.c_[sp.triu(G, k=1).tocoo().row, sp.triu(G, k=1).tocoo().col]
    r = propagate(w, theta, free, G, root, sequence)
    e_prop = _objective(r, edges)
    info = {"objective_propagated": e_prop, "objective_refined": e_prop, "sweeps": 0}
    if refine:
        roots, _, _ = bfs_levels(G, root)
        classes = colour_classes(G)
        r, sweeps = _refine(r, w, theta, free, G, roots, max_sweeps, classes)
        # a second start, propagated toward the mean of the assigned neighbours, refined too; each frame keeps
        # the lower objective (never above the first start's, so refinement stays monotone)
        r2, sweeps2 = _refine(propagate(w, theta, free, G, root, sequence, "visited"), w, theta, free, G, roots,
                             max_sweeps, classes)
        e1, e2 = _objective(r, edges), _objective(r2, edges)
        better = e2 < e1
        r[better] = r2[better]
        info["objective_refined"] = np.where(better, e2, e1)
        info["sweeps"] = max(sweeps, sweeps2)
    return (r, info) if return_info else r
