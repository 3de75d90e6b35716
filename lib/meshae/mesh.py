"""Connectivity of a triangle mesh: edges, 1-rings, components, manifoldness.

Everything here depends only on the face list, so it is computed once per
dataset and shared by every frame. Vectorised with numpy/scipy sparse matrices;
no Python loop over vertices.

Taught in notebooks 00, 01 (``00_datasets.ipynb``, ``01_deformation_gradient.ipynb``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges, (E, 2) int64 with ``e[:, 0] < e[:, 1]``, sorted."""
    faces = np.asarray(faces, dtype=np.int64)
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(half, axis=1), axis=0)


def adjacency(faces: np.ndarray, n_verts: int) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency (V, V) CSR: ``A[i, j] = 1`` iff j is in the 1-ring N(i)."""
    e = edges(faces)
    ones = np.ones(len(e))
    a = sp.coo_matrix((np.r_[ones, ones], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(n_verts, n_verts))
    return a.tocsr()


def degrees(faces: np.ndarray, n_verts: int) -> np.ndarray:
    """Vertex degrees D_i (the size of each 1-ring), (V,) int64."""
    return np.asarray(adjacency(faces, n_verts).sum(axis=1)).ravel().astype(np.int64)


def component_labels(faces: np.ndarray, n_verts: int) -> np.ndarray:
    """Connected-component label of each vertex, (V,) int; isolated vertices get their own."""
    _, labels = connected_components(adjacency(faces, n_verts), directed=False)
    return labels


def n_components(faces: np.ndarray, n_verts: int) -> int:
    """Number of connected components (isolated vertices count as components)."""
    return int(component_labels(faces, n_verts).max() + 1) if n_verts else 0


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """Edges used by exactly one face, (B, 2) int64."""
    faces = np.asarray(faces, dtype=np.int64)
    half = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(half, axis=0, return_counts=True)
    return uniq[counts == 1]


def manifold_problems(faces: np.ndarray, n_verts: int) -> list[str]:
    """Why ``faces`` is not a manifold triangle mesh (with or without boundary); ``[]`` if it is.

    Checked: degenerate faces (a repeated index), duplicate faces, edges shared by
    more than two faces, inconsistent orientation across an interior edge,
    vertices used by no face, and non-manifold vertices (a 1-ring that is not a
    single fan, i.e. two surface sheets touching at a point).
    """
    faces = np.asarray(faces, dtype=np.int64)
    problems = []
    degenerate = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    if degenerate.any():
        problems.append(f"{int(degenerate.sum())} faces repeat a vertex, e.g. face {int(np.argmax(degenerate))}")
        faces = faces[~degenerate]
    if len(np.unique(np.sort(faces, axis=1), axis=0)) < len(faces):
        problems.append("duplicate faces")
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    if (counts > 2).any():
        problems.append(f"{int((counts > 2).sum())} edges are shared by more than two faces")
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    if (dcounts > 1).any():
        problems.append(f"{int((dcounts > 1).sum())} directed edges repeat: orientation is inconsistent")
    used = np.zeros(n_verts, bool)
    used[faces.ravel()] = True
    if not used.all():
        problems.append(f"{int((~used).sum())} vertices belong to no face, e.g. vertex {int(np.argmin(used))}")
    # A manifold vertex's incident faces form one fan: the faces around v, linked
    # when they share an edge through v, are connected. Count components per vertex.
    n_faces = len(faces)
    corner_vert = faces.ravel()
    # "wedges": (vertex, opposite edge endpoint) pairs; faces around v sharing edge (v, w) are linked.
    nxt = faces[:, [1, 2, 0]].ravel()
    prv = faces[:, [2, 0, 1]].ravel()
    keys = np.concatenate([corner_vert * n_verts + nxt, corner_vert * n_verts + prv])
    owners = np.concatenate([np.arange(3 * n_faces), np.arange(3 * n_faces)])
    order = np.argsort(keys, kind="stable")
    keys, owners = keys[order], owners[order]
    same = keys[1:] == keys[:-1]
    links = sp.coo_matrix((np.ones(int(same.sum())), (owners[:-1][same], owners[1:][same])),
                          shape=(3 * n_faces, 3 * n_faces))
    _, corner_label = connected_components(links, directed=False)
    fans = np.unique(np.c_[corner_vert, corner_label], axis=0)
    fans_per_vertex = np.bincount(fans[:, 0], minlength=n_verts)
    bad = np.flatnonzero(fans_per_vertex > 1)
    if len(bad):
        problems.append(f"{len(bad)} non-manifold vertices (1-ring is not a single fan), e.g. vertex {int(bad[0])}")
    return problems
