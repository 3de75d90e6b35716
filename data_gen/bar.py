"""``twisting_bar``: a clamped tube twisted far beyond 180 degrees while it bends."""

from __future__ import annotations

import numpy as np

from meshae import MeshSequence, config

from . import triangulate
from ._common import check_count, check_real, orient_outward, rotations, smoothstep

_FULL = config.FULL_SIZES["twisting_bar"]
#: Bar radius and length (the bar lies along +x from x = 0) and the clamped length at x = 0.
RADIUS, LENGTH, CLAMP = 0.1, 1.0, 0.1


def capped_tube(n_verts: int, rng: np.random.Generator):
    """A closed tube along +x (radius ``RADIUS``, length ``LENGTH``) with flat irregular caps.

    The side is a ring grid (each ring slightly rotated by a random phase, so the
    seed changes the mesh), with square-ish cells; the caps are relaxed Delaunay
    discs. Returns ``verts`` (V, 3) and outward-oriented ``faces`` (F, 3) int64.
    """
    # V ~ n_ring * n_len + 2 caps ~ (L / (2 pi r) + 1 / (2 sqrt(3) pi)) * n_ring^2: solve for n_ring.
    per_ring2 = LENGTH / (2 * np.pi * RADIUS) + 1.0 / (np.sqrt(3.0) * np.pi)
    n_ring = max(6, round(np.sqrt(n_verts / per_ring2)))
    n_len = max(4, round(LENGTH * n_ring / (2 * np.pi * RADIUS)) + 1)
    step = 2 * np.pi / n_ring
    phase = rng.uniform(-0.2, 0.2, size=n_len) * step
    angle = phase[:, None] + step * np.arange(n_ring)[None]  # (n_len, n_ring)
    x = np.repeat(np.linspace(0.0, LENGTH, n_len), n_ring)
    side = np.c_[x, RADIUS * np.cos(angle).ravel(), RADIUS * np.sin(angle).ravel()]
    k, j = np.meshgrid(np.arange(n_len - 1), np.arange(n_ring), indexing="ij")
    a, b = k * n_ring + j, k * n_ring + (j + 1) % n_ring
    c, d = a + n_ring, b + n_ring
    side_faces = np.r_[np.c_[a.ravel(), b.ravel(), d.ravel()], np.c_[a.ravel(), d.ravel(), c.ravel()]]
    verts, faces = [side], [side_faces]
    n = len(side)
    for ring, x_cap in ((0, 0.0), (n_len - 1, LENGTH)):
        pts, tri = triangulate.disc(angle[ring], RADIUS, rng)
        interior = np.c_[np.full(len(pts) - n_ring, x_cap), pts[n_ring:]]
        index = np.r_[ring * n_ring + np.arange(n_ring), n + np.arange(len(interior))]
        verts.append(interior)
        faces.append(index[tri])
        n += len(interior)
    verts = np.concatenate(verts)
    faces = np.concatenate(faces).astype(np.int64)
    centroid = verts[faces].mean(axis=1)
    outward = np.c_[np.zeros(len(faces)), centroid[:, 1:]]
    on_cap0, on_cap1 = np.isclose(centroid[:, 0], 0.0), np.isclose(centroid[:, 0], LENGTH)
    outward[on_cap0] = [-1.0, 0.0, 0.0]
    outward[on_cap1] = [1.0, 0.0, 0.0]
    return verts, orient_outward(verts, faces, outward)


def twist_and_bend(rest: np.ndarray, twist: np.ndarray, bend: np.ndarray, bend_direction: np.ndarray) -> np.ndarray:
    """Frames (N, V, 3) of the bar ``rest`` (V, 3) twisted by ``twist`` (N,) and bent by ``bend`` (N,) radians.

    Both angles are those of the free end; along the bar they grow as
    u(x) = smoothstep((x - CLAMP) / (LENGTH - CLAMP)), so x <= CLAMP stays fixed.
    The cross-section at x turns by twist*u(x) about the bar axis, then is carried
    by the bent centre line c(x), whose tangent leans by bend*u(x) towards the unit
    ``bend_direction`` (perpendicular to x): an inextensible centre line, with
    cross-sections kept perpendicular to it.
    """
    x = rest[:, 0]
    u = smoothstep((x - CLAMP) / (LENGTH - CLAMP))
    # Centre line: c(x) = integral of (cos a, sin a * d), sampled finely and interpolated at the vertices.
    grid = np.linspace(0.0, LENGTH, 4097)
    lean = bend[:, None] * smoothstep((grid - CLAMP) / (LENGTH - CLAMP))[None]  # (N, G)
    dx = grid[1] - grid[0]

    def cumulative(f):
        return np.concatenate([np.zeros((len(f), 1)), np.cumsum(0.5 * (f[:, 1:] + f[:, :-1]) * dx, axis=1)], 1)

    along = np.stack([np.interp(x, grid, row) for row in cumulative(np.cos(lean))])  # (N, V)
    across = np.stack([np.interp(x, grid, row) for row in cumulative(np.sin(lean))])
    e_x = np.array([1.0, 0.0, 0.0])
    centre = along[..., None] * e_x + across[..., None] * bend_direction
    section = rest.copy()
    section[:, 0] = 0.0
    turn = rotations(e_x, twist[:, None] * u[None])  # (N, V, 3, 3)
    lean_v = rotations(np.cross(e_x, bend_direction), bend[:, None] * u[None])
    return centre + np.einsum("nvij,nvjk,vk->nvi", lean_v, turn, section)


def twisting_bar(n_verts: int = _FULL["n_verts"], n_frames: int = _FULL["n_frames"], seed: int = 0, *,
                 max_twist_deg: float = 300.0, bend_deg: float = 40.0) -> MeshSequence:
    """A bar clamped at x = 0 that twists progressively to ``max_twist_deg`` at its free end and bends.

    Frame m (m = 0..N-1) twists the free end by max_twist_deg * m / (N-1) and bends
    it by bend_deg * (m / (N-1))^2 (see :func:`twist_and_bend`), so frame 0 is the
    rest shape and the last frame is twisted well past 180 degrees: the rotations
    the paper's representation (Gao et al. 2017) handles and position- or
    log-based methods do not. The deformation is global, so ``parts`` is empty.

    The seed sets the small random phase of each ring of the tube, the caps'
    triangulation and the direction of the bend (an azimuth around x).

    Parameters
    ----------
    n_verts : approximate vertex count (within ~10%); n_frames : >= 2.
    max_twist_deg, bend_deg : free-end twist and bend in the last frame, degrees.

    Returns
    -------
    MeshSequence named ``"twisting_bar"``: a closed capped tube, radius 0.1, length 1, along +x.
    """
    where = "data_gen.twisting_bar"
    n_verts = check_count(n_verts, "n_verts", 40, where)
    n_frames = check_count(n_frames, "n_frames", 2, where)
    max_twist = np.radians(check_real(max_twist_deg, "max_twist_deg", where))
    max_bend = np.radians(check_real(bend_deg, "bend_deg", where))
    rng = np.random.default_rng(seed)
    rest, faces = capped_tube(n_verts, rng)
    azimuth = rng.uniform(0, 2 * np.pi)
    direction = np.array([0.0, np.cos(azimuth), np.sin(azimuth)])
    t = np.arange(n_frames) / (n_frames - 1)
    frames = twist_and_bend(rest, max_twist * t, max_bend * t**2, direction)
    return MeshSequence("twisting_bar", faces, rest, frames, {})
