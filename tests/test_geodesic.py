"""meshae.geodesic: heat-method distances against exact geodesics (sphere, plane) and invariances.

The heat method (libigl, t = h^2) is an approximation; the tolerances below are the
errors measured with it (noted next to each), slightly rounded up, so that a
regression of even a fraction of a percent of the diameter fails.
"""

from __future__ import annotations

import igl
import numpy as np
import pytest
import trimesh
from scipy.spatial import Delaunay
from tolerance import EPS32

from meshae import MeshError, geodesic


def sphere(subdivisions: int):
    m = trimesh.creation.icosphere(subdivisions)          # unit radius: diameter (largest distance) pi
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def great_circle(verts, rows):
    return np.arccos(np.clip(verts[rows] @ verts.T, -1.0, 1.0))


def flat_sheet(n: int):
    """The unit square sampled n x n: geodesics are straight lines, exact distances Euclidean."""
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    verts = np.c_[xs.ravel(), ys.ravel(), np.zeros(n * n)]
    return verts, Delaunay(verts[:, :2]).simplices.astype(np.int64)


@pytest.fixture(scope="module")
def small_sphere():
    verts, faces = sphere(3)                                # 642 vertices
    return verts, faces, geodesic.distances(verts, faces)


SOURCES = [0, 5, 77]


@pytest.mark.parametrize("subdivisions,tolerance", [(3, 0.017), (4, 0.0098)])   # measured 0.0161, 0.0093
def test_sphere_distances_from_sources_match_great_circles(subdivisions, tolerance):
    verts, faces = sphere(subdivisions)
    err = np.abs(geodesic.from_sources(verts, faces, SOURCES) - great_circle(verts, SOURCES)).max() / np.pi
    assert err < tolerance


def test_heat_method_error_shrinks_under_refinement():
    errs = []
    for subdivisions in (3, 4):
        verts, faces = sphere(subdivisions)
        errs.append(np.abs(geodesic.from_sources(verts, faces, SOURCES) - great_circle(verts, SOURCES)).max())
    assert errs[1] < 0.65 * errs[0], errs                  # measured ratio 0.58


def test_all_pairs_on_a_sphere_match_normalised_great_circles(small_sphere):
    verts, _, d = small_sphere
    exact = great_circle(verts, np.arange(len(verts))) / np.pi
    err = np.abs(d - exact)
    assert err.max() < 0.0075                               # measured 0.0070 (of the diameter)
    assert err.mean() < 0.002                               # measured 0.0018


@pytest.mark.parametrize("n,tolerance", [(20, 0.029), (40, 0.022)])   # measured 0.0279, 0.0208
def test_flat_sheet_distances_match_euclidean(n, tolerance):
    verts, faces = flat_sheet(n)
    sources = [0, n * n // 2 + n // 2, n * (n // 4) + n // 3]
    exact = np.linalg.norm(verts[sources][:, None] - verts[None], axis=2)
    err = np.abs(geodesic.from_sources(verts, faces, sources) - exact).max() / np.sqrt(2)
    assert err < tolerance


def test_result_is_symmetric_normalised_with_zero_diagonal(small_sphere):
    _, _, d = small_sphere
    assert d.dtype == np.float32 and d.shape == (642, 642)
    assert np.array_equal(d, d.T)
    assert not np.diag(d).any()
    assert d.min() >= 0 and d.max() == pytest.approx(1.0, abs=1e-7)
    off = d[~np.eye(len(d), dtype=bool)]
    assert off.min() > 0                                    # distinct vertices are apart


def test_symmetrising_block_by_block_is_the_whole_matrix_at_once(monkeypatch):
    """The in-place symmetrisation walks (_BLOCK x _BLOCK) blocks; with blocks much smaller than V (every
    off-diagonal block pair used) the result is bitwise the one-block result, and exactly symmetric."""
    verts, faces = sphere(2)                                # 162 vertices, one block by default
    whole = geodesic.distances(verts, faces)
    monkeypatch.setattr(geodesic, "_BLOCK", 7)              # 24 blocks: the last one partial
    blocks = geodesic.distances(verts, faces)
    assert np.array_equal(blocks, whole) and np.array_equal(blocks, blocks.T)


def test_invariant_to_vertex_relabelling(small_sphere):
    verts, faces, d = small_sphere
    perm = np.random.default_rng(0).permutation(len(verts))      # new vertex k is old perm[k]
    inverse = np.argsort(perm)
    d_perm = geodesic.distances(verts[perm], inverse[faces])
    # float64 solves rounded once to float32 (D <= 1): each entry within eps / 2 of its float64 value
    np.testing.assert_allclose(d_perm, d[np.ix_(perm, perm)], rtol=0, atol=2 * EPS32)


def test_invariant_to_rigid_motion_and_scale(small_sphere):
    verts, faces, d = small_sphere
    q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))
    moved = 3.7 * verts @ q.T + np.array([5.0, -2.0, 1.0])
    np.testing.assert_allclose(geodesic.distances(moved, faces), d, rtol=0, atol=2 * EPS32)


def test_components_are_infinitely_apart():
    va, fa = sphere(1)
    vb, fb = sphere(2)
    verts = np.r_[va, 2.0 * vb + [5.0, 0, 0], [[9.0, 9.0, 9.0]]]    # second sphere twice as big; one stray vertex
    faces = np.r_[fa, fb + len(va)]
    d = geodesic.distances(verts, faces)
    a, b = np.arange(len(va)), np.arange(len(va), len(va) + len(vb))
    stray = len(verts) - 1
    assert np.isinf(d[np.ix_(a, b)]).all() and np.isinf(d[np.ix_(b, a)]).all()
    assert np.isinf(d[stray, :stray]).all() and np.isinf(d[:stray, stray]).all() and d[stray, stray] == 0
    assert not np.isnan(d).any()
    # within a component: that component's own distances, normalised by the largest finite one (sphere b's)
    alone_a = geodesic.distances(va, fa)
    alone_b = geodesic.distances(vb, fb)
    scale_b = 2.0 * geodesic.from_sources(vb, fb, np.arange(len(vb))).max()
    np.testing.assert_allclose(d[np.ix_(b, b)], alone_b, rtol=0, atol=2 * EPS32)
    np.testing.assert_allclose(d[np.ix_(a, a)] * scale_b,
                               alone_a * geodesic.from_sources(va, fa, np.arange(len(va))).max(), rtol=2e-3)
    assert np.isinf(geodesic.from_sources(verts, faces, [0])[0, b]).all()
    # a source in the second component: distances from that vertex (its local index there), not another's
    from_b = geodesic.from_sources(verts, faces, [len(va) + 3, len(va) + 40])
    np.testing.assert_allclose(from_b[:, b], 2.0 * geodesic.from_sources(vb, fb, [3, 40]), rtol=1e-8)
    assert np.isinf(from_b[:, a]).all() and (from_b[:, stray] == np.inf).all()


def test_all_pairs_are_one_factorisation_and_one_solve_per_source(monkeypatch):
    """All pairs are one heat-method factorisation and V single-source solves, each source once, in order.
    benchmarks/geodesic.py measures the speed."""
    precomputes, solves = [], []
    real_precompute, real_solve = igl.heat_geodesics_precompute, igl.heat_geodesics_solve
    monkeypatch.setattr(igl, "heat_geodesics_precompute", lambda *a: precomputes.append(1) or real_precompute(*a))
    monkeypatch.setattr(igl, "heat_geodesics_solve", lambda data, s: solves.append(s.tolist()) or real_solve(data, s))
    verts, faces = sphere(2)
    geodesic.distances(verts, faces)
    assert len(precomputes) == 1 and solves == [[s] for s in range(len(verts))]


def test_refuses_meshes_larger_than_max_verts(monkeypatch):
    assert geodesic.MAX_VERTS ** 2 * 4 * 3 <= 24e9          # distances, a JAX copy, Lambda: float32, 24 GB
    verts, faces = sphere(2)
    monkeypatch.setattr(geodesic, "MAX_VERTS", len(verts) - 1)
    with pytest.raises(MeshError, match="MAX_VERTS"):
        geodesic.distances(verts, faces)


def test_bad_input_is_a_mesh_error():
    verts, faces = sphere(1)
    bad = verts.copy()
    bad[3, 1] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        geodesic.distances(bad, faces)
    with pytest.raises(MeshError, match="outside"):
        geodesic.distances(verts[:-1], faces)
    with pytest.raises(MeshError, match=r"\(V, 3\)"):
        geodesic.distances(verts[:, :2], faces)
    flat = verts.copy()
    flat[faces[0]] = flat[faces[0, 0]]                      # collapse a triangle to a point
    with pytest.raises(MeshError, match="zero-area"):
        geodesic.distances(flat, faces)
    with pytest.raises(MeshError, match="source"):
        geodesic.from_sources(verts, faces, [len(verts)])
