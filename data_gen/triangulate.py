"""Irregular, well-shaped triangulations of a rectangle and of a sphere.

Random points relaxed by a few rounds of Laplacian smoothing on their own
Delaunay triangulation (a cheap stand-in for a centroidal Voronoi tessellation):
the result has triangles close to equilateral (minimum angles of roughly
20-30 degrees) yet vertex degrees of 4 to 8, unlike a regular grid. Irregular
connectivity is what the paper's convolution (Eq. 3) is built for.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, Delaunay

from meshae.mesh import edges

from ._common import orient_outward


def _repulsion(points: np.ndarray, faces: np.ndarray, scale: float = 1.2) -> np.ndarray:
    """DistMesh's move (Persson and Strang 2004): edges shorter than ``scale`` x their RMS length push apart.

    Returns the net push on each point (V, dim). Repulsive-only springs spread the
    points evenly (unlike Laplacian smoothing, which keeps clusters), so edge lengths
    become nearly uniform while the degrees stay irregular.
    """
    e = edges(faces)
    d = points[e[:, 0]] - points[e[:, 1]]
    length = np.linalg.norm(d, axis=1)
    target = scale * np.sqrt(np.mean(length**2))
    push = (np.maximum(target - length, 0.0) / np.maximum(length, 1e-12))[:, None] * d
    out = np.zeros_like(points)
    np.add.at(out, e[:, 0], push)
    np.add.at(out, e[:, 1], -push)
    return out


def _counter_clockwise(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``faces`` (F, 3) of 2-D ``points`` reordered so each has positive signed area."""
    u, v = points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]]
    flip = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0] < 0
    faces = faces.copy()
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


def rectangle(width: float, height: float, n_verts: int, rng: np.random.Generator, iterations: int = 30):
    """An irregular triangulation of the rectangle [0, width] x [0, height] with about ``n_verts`` vertices.

    Boundary vertices are evenly spaced at the interior spacing h (so no boundary
    slivers); interior vertices start uniformly random and are relaxed.
    Returns ``points`` (V, 2) float64, ``faces`` (F, 3) int64 counter-clockwise, and
    ``on_boundary`` (V,) bool. The vertices on the edge x = 0 come first in order of y.
    """
    # Vertex density of an equilateral triangulation with side h is 2 / (sqrt(3) h^2).
    h = np.sqrt(2.0 * width * height / (np.sqrt(3.0) * n_verts))
    nx, ny = max(2, round(width / h)), max(2, round(height / h))
    xs, ys = np.linspace(0, width, nx + 1), np.linspace(0, height, ny + 1)
    left = np.c_[np.zeros(ny + 1), ys]
    rest = np.r_[np.c_[xs[1:], np.zeros(nx)], np.c_[np.full(ny, width), ys[1:]],
                 np.c_[xs[-2::-1], np.full(nx, height)][:-1]]
    boundary = np.r_[left, rest]
    n_interior = max(1, n_verts - len(boundary))
    interior = rng.uniform([0.5 * h, 0.5 * h], [width - 0.5 * h, height - 0.5 * h], size=(n_interior, 2))
    # A slight outward bulge of the boundary makes every boundary point a strict hull
    # vertex, so Qhull neither drops collinear points nor makes flat triangles there.
    centre = np.array([width, height]) / 2
    s = (boundary - centre) / np.array([width, height]) * 2
    bulge = boundary + 1e-4 * h * np.c_[s[:, 0] * (1 - s[:, 1] ** 2), s[:, 1] * (1 - s[:, 0] ** 2)]
    lo, hi = np.array([0.3 * h, 0.3 * h]), np.array([width - 0.3 * h, height - 0.3 * h])
    for _ in range(iterations):
        faces = Delaunay(np.r_[bulge, interior]).simplices
        push = _repulsion(np.r_[boundary, interior], faces)[len(boundary):]
        interior = np.clip(interior + 0.2 * push, lo, hi)
    points = np.r_[boundary, interior]
    faces = Delaunay(np.r_[bulge, interior]).simplices.astype(np.int64)
    faces = _counter_clockwise(points, faces)
    on_boundary = np.r_[np.ones(len(boundary), bool), np.zeros(len(interior), bool)]
    return points, faces, on_boundary


def sphere(n_verts: int, rng: np.random.Generator, iterations: int = 30):
    """An irregular triangulation of the unit sphere with ``n_verts`` vertices.

    Returns ``points`` (V, 3) float64 on the unit sphere and ``faces`` (F, 3) int64
    oriented with outward normals.
    """
    points = rng.normal(size=(n_verts, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    for _ in range(iterations):
        points = points + 0.2 * _repulsion(points, ConvexHull(points).simplices)
        points /= np.linalg.norm(points, axis=1, keepdims=True)
    faces = ConvexHull(points).simplices.astype(np.int64)
    return points, orient_outward(points, faces, points[faces].mean(axis=1))


def disc(boundary_angles: np.ndarray, radius: float, rng: np.random.Generator, iterations: int = 30):
    """Triangulate the disc of ``radius`` whose boundary vertices sit at ``boundary_angles`` (B,).

    Interior vertices are relaxed random points at the boundary spacing. Returns
    ``points`` (B + I, 2), boundary first in the given order, and ``faces`` (F, 3)
    int64 counter-clockwise.
    """
    b = len(boundary_angles)
    h = 2.0 * np.pi * radius / b
    boundary = radius * np.c_[np.cos(boundary_angles), np.sin(boundary_angles)]
    n_interior = max(1, round(np.pi * radius**2 * 2.0 / (np.sqrt(3.0) * h * h) - 0.5 * b))
    r = (radius - 0.5 * h) * np.sqrt(rng.uniform(size=n_interior))
    phi = rng.uniform(0, 2 * np.pi, size=n_interior)
    interior = np.c_[r * np.cos(phi), r * np.sin(phi)]
    limit = radius - 0.4 * h
    for _ in range(iterations):
        faces = Delaunay(np.r_[boundary, interior]).simplices
        interior = interior + 0.2 * _repulsion(np.r_[boundary, interior], faces)[b:]
        norm = np.linalg.norm(interior, axis=1, keepdims=True)
        interior *= np.minimum(1.0, limit / np.maximum(norm, 1e-12))
    points = np.r_[boundary, interior]
    faces = Delaunay(points).simplices.astype(np.int64)
    faces = _counter_clockwise(points, faces)
    return points, faces
