"""All-pairs heat geodesics (the precomputation behind Lambda, Eq. 5) against libigl's bare calls.

Run: ``.venv/bin/python benchmarks/geodesic.py [--sizes 2200 4600] [--repeats 3]``

On Fibonacci spheres of about these sizes, the best of ``--repeats`` runs of :func:`meshae.geodesic.distances`
(checks, one factorisation per component, V single-source solves, symmetrisation and normalisation in place)
against the floor measured in the same run: libigl alone, ``heat_geodesics_precompute`` once and
``heat_geodesics_solve`` from every vertex into a preallocated (V, V) array. The ratio is what meshae adds.
Time grows like V^2 (V solves of cost ~V each); the tests check the structure (one factorisation, one solve
per source, no other Python work per vertex), this script the speed.
"""

from __future__ import annotations

import argparse

import igl
import numpy as np
from _meshes import fibonacci_sphere  # benchmarks/, on the path when run as a script
from _timing import best_of

from meshae import geodesic


def bare_libigl(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The floor: one precomputation and a solve from every vertex, nothing else."""
    data = igl.HeatGeodesicsData()
    igl.heat_geodesics_precompute(verts, faces, data)
    d = np.empty((len(verts), len(verts)), np.float32)
    for s in range(len(verts)):
        d[s] = igl.heat_geodesics_solve(data, np.array([s], np.int64))
    return d


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2200, 4600])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"{'V':>6} {'distances s':>12} {'libigl floor s':>15} {'ratio':>6} {'ms / source':>12} {'MB':>6}")
    for n in args.sizes:
        verts, faces = fibonacci_sphere(n)
        ours = best_of(args.repeats, geodesic.distances, verts, faces)
        floor = best_of(args.repeats, bare_libigl, verts, faces)
        print(f"{len(verts):>6} {ours:>12.3f} {floor:>15.3f} {ours / floor:>6.2f} {1e3 * ours / len(verts):>12.3f} "
              f"{4 * len(verts) ** 2 / 1e6:>6.0f}", flush=True)


if __name__ == "__main__":
    main()
