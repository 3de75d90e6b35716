"""``flag``: a cloth flag on a pole in gusty wind, simulated with projective dynamics."""

from __future__ import annotations

import igl
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from meshae import MeshSequence, config
from meshae.mesh import boundary_edges
from meshae.mesh import edges as mesh_edges

from . import triangulate
from ._common import check_count, check_real, triangle_areas

_FULL = config.FULL_SIZES["flag"]
#: Flag size in metres (x away from the pole, z up) and cloth areal density (kg/m^2).
WIDTH, HEIGHT, DENSITY = 1.6, 1.0, 0.2
GRAVITY = np.array([0.0, 0.0, -9.81])


def gust_table(rng: np.random.Generator, n_waves: int = 4) -> np.ndarray:
    """Random sinusoids (amplitude, angular frequency, phase), (n_waves, 3), for a smooth gust signal.

    Frequencies 0.15-1.2 Hz; amplitudes normalised so the signal has unit RMS.
    """
    amp = rng.uniform(0.5, 1.0, size=n_waves)
    amp *= np.sqrt(2.0) / np.sqrt((amp**2).sum())
    freq = 2 * np.pi * rng.uniform(0.15, 1.2, size=n_waves)
    phase = rng.uniform(0, 2 * np.pi, size=n_waves)
    return np.c_[amp, freq, phase]


def gust_value(table: np.ndarray, t: np.ndarray) -> np.ndarray:
    """sum_k a_k sin(w_k t + phi_k) at times ``t`` (any shape)."""
    t = np.asarray(t)[..., None]
    return (table[:, 0] * np.sin(table[:, 1] * t + table[:, 2])).sum(-1)


def flag(n_verts: int = _FULL["n_verts"], n_frames: int = _FULL["n_frames"], seed: int = 0, *,
         noise: float = 0.0, wind_speed: float = 6.0, frame_dt: float = 0.04, settle_time: float = 1.5,
         substeps: int = 4) -> MeshSequence:
    """A rectangular flag pinned along its pole edge and blown by gusty wind (the paper's Flag dataset, Fig. 7).

    Mesh: an irregular triangulation (:func:`data_gen.triangulate.rectangle`) of a
    1.6 m x 1 m sheet in the x-z plane, pole edge at x = 0 (those vertices are
    pinned). Dynamics (:func:`simulate`): projective dynamics with stiff edge springs
    (stretch), the quadratic bending energy of a flat sheet, gravity, velocity
    damping and an aerodynamic pressure on each vertex's share of the surface,
    f = k * area * ((w - v) . n) n, for a gusty wind w(t, x) whose strength and
    direction vary smoothly and randomly (from ``seed``) and travel down the flag.
    ``substeps`` implicit steps per recorded frame (``frame_dt`` seconds apart); the
    flag settles for ``settle_time`` seconds before recording, then swings and waves.

    Parameters
    ----------
    n_verts : approximate vertex count; n_frames : >= 1.
    noise : standard deviation of Gaussian vertex noise added to every vertex of the recorded
        frames, in units of the mean rest edge length (the rest shape stays clean). The noise
        pattern does not depend on ``noise``: it only scales it, and noise=0 gives the clean run.
    wind_speed : mean wind speed (m/s); frame_dt, settle_time : seconds; substeps : per frame.

    Returns
    -------
    MeshSequence named ``"flag"``, metres, with ``parts = {}``; without noise the pole vertices never move.
    """
    where = "data_gen.flag"
    n_verts = check_count(n_verts, "n_verts", 20, where)
    n_frames = check_count(n_frames, "n_frames", 1, where)
    substeps = check_count(substeps, "substeps", 1, where)
    noise = check_real(noise, "noise", where, minimum=0.0)
    wind_speed = check_real(wind_speed, "wind_speed", where, minimum=0.0)
    frame_dt = check_real(frame_dt, "frame_dt", where, positive=True)
    settle_time = check_real(settle_time, "settle_time", where, minimum=0.0)
    rng = np.random.default_rng(seed)
    points, faces, _ = triangulate.rectangle(WIDTH, HEIGHT, n_verts, rng)
    rest = np.c_[points[:, 0], np.zeros(len(points)), points[:, 1]]
    pinned = np.isclose(points[:, 0], 0.0)
    frames = simulate(rest, faces, pinned, n_frames, rng, wind_speed=wind_speed, frame_dt=frame_dt,
                      settle_time=settle_time, substeps=substeps)
    if noise > 0:
        e = mesh_edges(faces)
        scale = noise * np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1).mean()
        frames = frames + rng.normal(scale=scale, size=frames.shape)
    return MeshSequence("flag", faces, rest, frames, {})


def simulate(rest, faces, pinned, n_frames, rng, *, wind_speed, frame_dt, settle_time, substeps,
             iterations=12, stretch_weight=2000.0, bend_stiffness=0.1, damping=0.5, drag=1.5, rho=0.9):
    """Run the cloth; return ``n_frames`` recorded positions (N, V, 3). See :func:`flag`.

    Projective dynamics (Bouaziz et al. 2014): each step minimises, over positions q,
    |q - s|_M^2 / (2 h^2) + sum_e w / 2 |q_i - q_j - d_e|^2 + k / 2 tr(q^T L^T A^-1 L q),
    with s = x + h v + h^2 f / m the inertial prediction, d_e edge e's current direction
    scaled to its rest length (stretch; the local step), and the last term the
    quadratic bending energy of a flat sheet (Wardetzky et al. 2007; L the rest
    cotangent Laplacian's interior rows, A the Voronoi areas, k the bending stiffness in N m). Local
    steps alternate with linear solves whose matrix M / h^2 + w A_e^T A_e + k L^T A^-1 L
    is constant (factorised once): implicit in stretch and bending, hence stable. The
    iterations are Chebyshev-accelerated (Wang 2015, spectral radius estimate ``rho``).
    The cloth does not collide with itself or the pole (it may pass through itself when
    a strong gust folds it).
    """
    n = len(rest)
    pairs = mesh_edges(faces)
    weight = np.full(len(pairs), float(stretch_weight))
    length0 = np.linalg.norm(rest[pairs[:, 0]] - rest[pairs[:, 1]], axis=1)
    mass = DENSITY * np.bincount(faces.ravel(), np.repeat(triangle_areas(rest, faces) / 3, 3), minlength=n)
    # Interior rows only: there the cotangent Laplacian of a flat sheet vanishes, so the
    # energy is zero at rest and under rigid motions (boundary rows would pull the edges in).
    interior = np.setdiff1d(np.arange(n), boundary_edges(faces))
    laplacian = igl.cotmatrix(rest, faces).tocsr()[interior]
    voronoi = igl.massmatrix(rest, faces, igl.MASSMATRIX_TYPE_VORONOI).diagonal()[interior]
    bending = bend_stiffness * (laplacian.T @ sp.diags(1.0 / voronoi) @ laplacian)
    h = frame_dt / substeps
    k = len(pairs)
    incidence = sp.csr_matrix((np.r_[np.ones(k), -np.ones(k)], (np.r_[np.arange(k), np.arange(k)], pairs.T.ravel())),
                              shape=(k, n))
    spread = (incidence.T @ sp.diags(weight)).tocsr()  # A^T W, (n, k)
    system = (sp.diags(mass / h**2) + spread @ incidence + bending).tocsc()
    free = np.flatnonzero(~pinned)
    solve = splu(system[free][:, free].tocsc()).solve
    coupling = system[free][:, np.flatnonzero(pinned)]
    pinned_term = coupling @ rest[pinned]
    to_verts = sp.csr_matrix((np.full(3 * len(faces), 1 / 3), (faces.ravel(), np.repeat(np.arange(len(faces)), 3))),
                             shape=(n, len(faces)))
    strength, lateral, vertical = gust_table(rng), gust_table(rng), gust_table(rng)
    convect = max(wind_speed, 1.0)
    x = rest.copy()
    v = np.zeros_like(x)
    n_settle = int(round(settle_time / frame_dt))
    out = np.empty((n_frames, n, 3))
    for step in range((n_settle + n_frames) * substeps):
        t = (step + 1) * h - rest[:, 0] / convect  # gusts travel down the flag with the wind
        wind = np.stack([wind_speed * (1 + 0.3 * gust_value(strength, t)),
                         0.35 * wind_speed * gust_value(lateral, t),
                         0.1 * wind_speed * gust_value(vertical, t)], axis=-1)
        # Pressure on each vertex's share of the surface, along its area-weighted normal:
        # per-vertex normals keep the load smooth (per-face loads roughen the cloth at the mesh scale).
        normal = to_verts @ (0.5 * np.cross(x[faces[:, 1]] - x[faces[:, 0]], x[faces[:, 2]] - x[faces[:, 0]]))
        unit = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        force = drag * np.einsum("vi,vi->v", wind - v, unit)[:, None] * normal
        accel = GRAVITY + force / mass[:, None]
        predicted = x + h * v + h * h * accel
        q = predicted.copy()
        q[pinned] = rest[pinned]
        inertia = (mass / h**2)[:, None] * predicted
        previous, omega = q[free], 1.0
        for it in range(iterations):
            d = q[pairs[:, 0]] - q[pairs[:, 1]]
            d *= (length0 / np.maximum(np.linalg.norm(d, axis=1), 1e-12))[:, None]
            solved = solve((inertia + spread @ d)[free] - pinned_term)
            # Chebyshev semi-iterative acceleration (Wang 2015) of the local-global iterations.
            omega = 1.0 if it == 0 else (2.0 / (2.0 - rho**2) if it == 1 else 4.0 / (4.0 - rho**2 * omega))
            previous, q[free] = q[free], omega * (solved - previous) + previous
        v = (q - x) / h * (1.0 - damping * h)
        x = q
        frame = (step + 1) // substeps - 1 - n_settle
        if frame >= 0 and (step + 1) % substeps == 0:
            out[frame] = x
    return out

