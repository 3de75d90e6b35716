"""Which edge weights c_ij for the ACAP feature: the roundtrip error of every choice on good and bad meshes.

Run: ``.venv/bin/python benchmarks/edge_weights.py`` (about a minute on 2 cores).

Not a speed benchmark: the measurement behind ``meshae.acap``'s default weights (``"intrinsic_delaunay_capped"``,
see :func:`meshae.acap.edge_weights`), which notebook 01 (section 2) quotes. For every mesh and every choice in
``acap.WEIGHT_CHOICES``, the features of a few deformed frames are computed and reconstructed with the same
weights (``acap.features`` then ``acap.reconstruct``), and the table gives the RMS distance of the result from
the frames (each centred, so the free translation does not count) over the rest mesh's bounding-box diagonal.
The least-squares fits of T_i and of the positions are not exact for a general deformation, so no choice reaches
0; the point is how the choices rank, and how far apart they are on a bad triangulation.

Meshes (built here, seeded; the first two are bad on purpose):

- Delaunay sheets of 600 uniform random points in the unit square (sliver triangles along the convex hull; five
  seeds), rolled isometrically around cylinders (bend angles 0.5 to 3 rad, 6 frames);
- the same with 2000 points (five other seeds), bent and stretched (y scaled by up to 1.5) at once;
- a Delaunay sheet of a 25 x 25 grid with jittered interior points (625 vertices, well shaped), bent;
- a capped tube (24 x 40 + 2 = 962 vertices) twisted linearly along its axis from 0 to 300 degrees (6 frames);
- data_gen's twisting bar and articulated body at full size, 10 of their frames.
"""

from __future__ import annotations

import numpy as np
from _meshes import tube  # benchmarks/, on the path when run as a script
from scipy.spatial import Delaunay

import data_gen
from meshae import acap


def random_sheet(n: int, seed: int):
    xy = np.random.default_rng(seed).uniform(0, 1, (n, 2))
    return np.c_[xy, np.zeros(n)], Delaunay(xy).simplices.astype(np.int64)


def jittered_sheet(n: int, jitter: float = 0.3, seed: int = 0):
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 1.0, n)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    inner = (xy > 1e-9).all(1) & (xy < 1 - 1e-9).all(1)
    xy[inner] += rng.uniform(-jitter, jitter, (int(inner.sum()), 2)) / (n - 1)
    return np.c_[xy, np.zeros(len(xy))], Delaunay(xy).simplices.astype(np.int64)


def bend(V, angle: float, stretch: float = 1.0):
    """Roll a z = 0 unit sheet around a cylinder along y (isometric when stretch = 1), y scaled by stretch."""
    t = V[:, 0] * angle
    return np.c_[np.sin(t) / angle, stretch * V[:, 1], (1 - np.cos(t)) / angle]


def twist(V, degrees: float, length: float = 6.0):
    t = np.deg2rad(degrees) * np.clip(V[:, 0] / length, 0, 1)
    c, s = np.cos(t), np.sin(t)
    return np.c_[V[:, 0], c * V[:, 1] - s * V[:, 2], s * V[:, 1] + c * V[:, 2]]


SEEDS = range(5)


def cases():
    """(label, [(rest, faces, frames), ...]): several seeded instances of the random sheets, one of the rest."""
    angles = np.linspace(0.5, 3.0, 6)
    sheets = [random_sheet(600, seed) for seed in SEEDS]
    yield "random sheet 600, bent", [(V, F, np.stack([bend(V, a) for a in angles])) for V, F in sheets]
    sheets = [random_sheet(2000, 10 + seed) for seed in SEEDS]
    yield "random sheet 2000, bent+stretched", [
        (V, F, np.stack([bend(V, a, 1 + a / 6) for a in angles])) for V, F in sheets]
    V, F = jittered_sheet(25)
    yield "jittered grid sheet 625, bent", [(V, F, np.stack([bend(V, a) for a in angles]))]
    V, F = tube(24, 40, length=6.0, radius=0.4)
    yield "tube 962, twisted 0-300 deg", [(V, F, np.stack([twist(V, d) for d in np.linspace(0, 300, 6)]))]
    for name in ("twisting_bar", "articulated"):
        seq = data_gen.dataset(name)     # full size unless MESHAE_FAST is set
        pick = np.linspace(0, seq.n_frames - 1, 10).round().astype(int)
        yield f"data_gen {name} {seq.n_verts}", [(seq.rest, seq.faces, seq.frames[pick])]


def roundtrip_error(rest, faces, frames, weights: str) -> float:
    """RMS distance of features-then-reconstruction from the frames (both centred), over the bbox diagonal."""
    back = acap.reconstruct(rest, faces, acap.features(rest, frames, faces, weights=weights), weights=weights)
    centred = frames - frames.mean(axis=1, keepdims=True)
    back = back - back.mean(axis=1, keepdims=True)
    return float(np.sqrt(np.mean(np.sum((back - centred) ** 2, -1))) / np.linalg.norm(np.ptp(rest, axis=0)))


def main() -> None:
    short = {"intrinsic_delaunay_capped": "capped_ID", "intrinsic_delaunay": "intr_Del", "uniform": "uniform",
             "cotan_clamped": "cot_clamp", "cotan_abs": "cot_abs", "cotan": "cotan"}
    print(f"{'mesh':48s}" + "".join(f"{short[w]:>11s}" for w in acap.WEIGHT_CHOICES))
    for label, instances in cases():
        errors = np.array([[roundtrip_error(*case, w) for w in acap.WEIGHT_CHOICES] for case in instances])
        rows = [("", errors[0])] if len(instances) == 1 else \
            [(f", median of {len(instances)}", np.median(errors, axis=0)), (", worst", errors.max(axis=0))]
        for suffix, row in rows:
            print((f"{label + suffix:48s}" + "".join(
                f"{100 * e:10.3f}{'*' if e == row.min() else ' '}" for e in row)).rstrip(), flush=True)
        if len(instances) > 1:
            wins = np.bincount(errors.argmin(axis=1), minlength=len(acap.WEIGHT_CHOICES))
            print(f"{'   best on (of ' + str(len(instances)) + ' seeds)':48s}" + "".join(f"{w:10d} " for w in wins))
    print("(percent of the bounding-box diagonal; * the best of the row)")


if __name__ == "__main__":
    main()
