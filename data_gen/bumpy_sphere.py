"""``bumps``: a sphere with localized bumps and dents of independent random amplitude."""

from __future__ import annotations

import numpy as np

from meshae import MeshError, MeshSequence, config

from . import triangulate
from ._common import check_count, check_real

_FULL = config.FULL_SIZES["bumps"]


def bump_profile(distance: np.ndarray, support_radius: float) -> np.ndarray:
    """(1 - (d/r)^2)^3 for d < r, else 0: smooth (C2) with compact support, 1 at the centre."""
    t = np.clip(1.0 - (np.asarray(distance) / support_radius) ** 2, 0.0, None)
    return t ** 3


def _spread_centres(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` well-separated vertices: greedy farthest-point sampling from a random start."""
    chosen = [int(rng.integers(len(points)))]
    nearest = np.full(len(points), np.inf)
    for _ in range(n - 1):
        nearest = np.minimum(nearest, np.linalg.norm(points - points[chosen[-1]], axis=1))
        chosen.append(int(np.argmax(nearest)))
    return np.array(chosen)


def bumps(n_verts: int = _FULL["n_verts"], n_frames: int = _FULL["n_frames"], seed: int = 0, *,
          n_bumps: int = 6, support_radius: float = 0.5, max_amplitude: float = 0.15) -> MeshSequence:
    """A unit sphere whose ``n_bumps`` localized bumps/dents move with independent random amplitudes.

    The rest shape is an irregularly triangulated unit sphere (relaxed random
    points, :func:`data_gen.triangulate.sphere`). Bump k has a centre c_k on the
    sphere (well separated, farthest-point sampling) and in frame m displaces
    vertex i along its normal by a_{m,k} * phi(d(i, c_k)), with d the geodesic
    (angular) distance, phi = :func:`bump_profile` and a_{m,k} uniform in
    [-max_amplitude, max_amplitude] (units of the radius). Small deformations:
    the regime where linear methods (SPLOCS on positions) do well.

    Parameters
    ----------
    n_verts, n_frames : vertex count (exact here) and number of frames.
    seed : drives the triangulation, the centres and the amplitudes.
    n_bumps : number of bumps (>= 1).
    support_radius : geodesic radius of each bump's support, radians on the unit sphere, in (0, pi].
    max_amplitude : largest |amplitude|, in units of the radius.

    Returns
    -------
    MeshSequence named ``"bumps"`` with ``parts = {"bump_k": support mask}``; vertices
    outside every support never move.
    """
    where = "data_gen.bumps"
    n_verts = check_count(n_verts, "n_verts", 20, where)
    n_frames = check_count(n_frames, "n_frames", 1, where)
    n_bumps = check_count(n_bumps, "n_bumps", 1, where)
    support_radius = check_real(support_radius, "support_radius", where, positive=True)
    max_amplitude = check_real(max_amplitude, "max_amplitude", where, minimum=0.0)
    if support_radius > np.pi:
        raise MeshError(f"{where}: support_radius is an angle on the unit sphere, at most pi; got {support_radius}")
    if n_bumps > n_verts:
        raise MeshError(f"{where}: n_bumps={n_bumps} exceeds n_verts={n_verts}")
    rng = np.random.default_rng(seed)
    rest, faces = triangulate.sphere(n_verts, rng)
    centres = rest[_spread_centres(rest, n_bumps, rng)]
    distance = np.arccos(np.clip(rest @ centres.T, -1.0, 1.0))  # (V, K)
    profile = bump_profile(distance, support_radius)
    amplitude = rng.uniform(-max_amplitude, max_amplitude, size=(n_frames, n_bumps))
    # The normal of the unit sphere at a vertex is the vertex itself.
    frames = rest[None] + (amplitude @ profile.T)[..., None] * rest[None]
    parts = {f"bump_{k}": profile[:, k] > 0 for k in range(n_bumps)}
    return MeshSequence("bumps", faces, rest, frames, parts)
