"""Meshes the benchmark scripts build for themselves (the tests build their own: they stay independent of this)."""

from __future__ import annotations

import numpy as np


def tube(n_around: int, n_along: int, length: float = 10.0, radius: float = 0.5):
    """Capped tube along +x from x = 0 to ``length``: (V, 3) and (F, 3), V = n_around n_along + 2 (the two cap
    centres last)."""
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    x = np.linspace(0, length, n_along)
    X, A = np.meshgrid(x, a, indexing="ij")
    V = np.c_[X.ravel(), radius * np.cos(A.ravel()), radius * np.sin(A.ravel())]
    i, j = (g.ravel() for g in np.meshgrid(np.arange(n_along - 1), np.arange(n_around), indexing="ij"))

    def idx(ii, jj):
        return ii * n_around + jj % n_around

    F = np.r_[np.c_[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], np.c_[idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    jj = np.arange(n_around)
    c0, c1 = len(V), len(V) + 1
    F = np.r_[F, np.c_[np.full(n_around, c0), idx(0, jj + 1), idx(0, jj)],
              np.c_[np.full(n_around, c1), idx(n_along - 1, jj), idx(n_along - 1, jj + 1)]]
    return np.r_[V, [[0.0, 0, 0], [length, 0, 0]]], F.astype(np.int64)


def fibonacci_sphere(n: int):
    """A unit sphere of n vertices: the convex hull of a Fibonacci lattice (every point is on the hull), an
    irregular triangulation of near-uniform edge length. (V, 3) and (F, 3)."""
    import trimesh

    i = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
    pts = np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]
    hull = trimesh.convex.convex_hull(pts)
    return np.asarray(hull.vertices), np.asarray(hull.faces, dtype=np.int64)
