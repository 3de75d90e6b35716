"""Speed and memory of meshae.acap: feature extraction and reconstruction at two sizes, 50 frames.

Run: ``.venv/bin/python benchmarks/acap.py`` (about a minute on 2 cores). Generates its own meshes: a capped tube
(twisted to 300 degrees and bent, so the consistency step has real work) at about 2k and 10k vertices. Prints
one table measured in this run:

- feature extraction throughput (vertex-frames per second) and its time relative to numpy's batched 3x3 SVD of
  the same number of matrices, timed here (goal: at most 3x);
- the breakdown of extraction: B_i assembly + T_i, polar, log map, consistency (propagation + refinement);
- reconstruction per frame with the factor reused, relative to the solve against that factor alone
  (goal: at most 2x), and the one-off factorisation time;
- timings are the best of 3 runs (7 for the short reconstruction timings), single-threaded BLAS;
- peak traced memory (tracemalloc) of extraction and of reconstruction, per vertex-frame: constant across sizes
  means linear in N x V.
"""

from __future__ import annotations

import os

# One BLAS thread: on a shared 2-core machine OpenBLAS threads contend and make the sparse solve's timing noisy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import gc  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402
from _meshes import tube  # noqa: E402  (benchmarks/, on the path when run as a script)

from meshae import acap  # noqa: E402
from meshae.acap.consistency import axis_angle, bfs_levels, graph_of, propagate, refine  # noqa: E402


def animate(V: np.ndarray, n_frames: int, length: float = 10.0) -> np.ndarray:
    """Twist up to 300 degrees and bend up to 90 degrees, growing over the frames, (N, V, 3)."""
    out = np.empty((n_frames,) + V.shape)
    u = np.clip(V[:, 0] / length, 0, 1)
    for m, s in enumerate(np.linspace(0, 1, n_frames)):
        t = np.deg2rad(300 * s) * u
        y = np.cos(t) * V[:, 1] - np.sin(t) * V[:, 2]
        z = np.sin(t) * V[:, 1] + np.cos(t) * V[:, 2]
        k = max(np.deg2rad(90 * s) / length, 1e-9)  # curvature of the bend in the x-z plane
        ang = k * V[:, 0]
        out[m] = np.c_[np.sin(ang) / k - z * np.sin(ang), y, (1 - np.cos(ang)) / k + z * np.cos(ang)]
    return out


def best_of(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        gc.collect()
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def peak_bytes(fn) -> int:
    gc.collect()
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def measure(n_around: int, n_along: int, n_frames: int = 50) -> dict:
    V, F = tube(n_around, n_along)
    frames = animate(V, n_frames)
    nv = len(V)
    geom = acap.rest_geometry(V, F)
    mats = np.random.default_rng(0).normal(size=(n_frames * nv, 3, 3))
    row = {"V": nv, "N": n_frames, "vf": nv * n_frames}
    row["svd"] = best_of(lambda: np.linalg.svd(mats))
    row["features"] = best_of(lambda: acap.features(V, frames, F, geometry=geom))
    T = acap.deformation_gradients(V, frames, F, geometry=geom)
    R, _ = acap.polar(T)
    logs = acap.rotation_log(R)
    w, theta, free = axis_angle(logs)
    G = graph_of(F, nv)
    roots = bfs_levels(G, 0)[0]
    r0 = propagate(w, theta, free, G)
    row["T"] = best_of(lambda: acap.deformation_gradients(V, frames, F, geometry=geom))
    row["polar"] = best_of(lambda: acap.polar(T))
    row["log"] = best_of(lambda: acap.rotation_log(R))
    row["propagate"] = best_of(lambda: propagate(w, theta, free, G))
    row["refine"] = best_of(lambda: refine(r0, w, theta, free, G, roots))
    feats = acap.features(V, frames, F, geometry=geom)
    t = time.perf_counter()
    solver = acap.reconstruction_solver(V, F, geometry=geom)
    row["factor"] = time.perf_counter() - t
    rhs = acap.reconstruction_rhs(geom, acap.gradients_from_features(feats))
    row["recon"] = best_of(lambda: solver(feats), 7) / n_frames
    row["solve"] = best_of(lambda: solver.solve(rhs), 7) / n_frames
    P = solver(feats)
    ref = frames - frames.mean(1, keepdims=True) + V.mean(0)
    row["rms"] = np.sqrt(np.mean(np.sum((P - ref) ** 2, -1))) / np.linalg.norm(V.max(0) - V.min(0))
    row["jump"] = acap.frame_jumps(feats).max()
    row["mem_feat"] = peak_bytes(lambda: acap.features(V, frames, F, geometry=geom))
    row["mem_recon"] = peak_bytes(lambda: solver(feats))
    return row


def main():
    t0 = time.perf_counter()
    rows = [measure(32, 64), measure(64, 160)]
    print("meshae.acap benchmark: capped tube twisted to 300 deg and bent, 50 frames; times best of 3\n")
    head = (f"{'V':>6} {'N':>3} {'V*N':>7} | {'features s':>10} {'Mvf/s':>6} {'SVD s':>6} {'/SVD':>5} | "
            f"{'T':>5} {'polar':>5} {'log':>5} {'prop':>5} {'refine':>6} | "
            f"{'recon ms/fr':>11} {'solve ms/fr':>11} {'ratio':>5} {'factor s':>8} | "
            f"{'peak feat B/vf':>14} {'peak recon B/vf':>15} | {'rms/diag':>8} {'max jump':>8}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['V']:>6} {r['N']:>3} {r['vf']:>7} | {r['features']:>10.3f} {r['vf'] / r['features'] / 1e6:>6.3f} "
              f"{r['svd']:>6.3f} {r['features'] / r['svd']:>5.2f} | {r['T']:>5.2f} {r['polar']:>5.2f} "
              f"{r['log']:>5.2f} {r['propagate']:>5.2f} {r['refine']:>6.2f} | {1e3 * r['recon']:>11.2f} "
              f"{1e3 * r['solve']:>11.2f} {r['recon'] / r['solve']:>5.2f} {r['factor']:>8.3f} | "
              f"{r['mem_feat'] / r['vf']:>14.0f} {r['mem_recon'] / r['vf']:>15.0f} | {100 * r['rms']:>7.4f}% "
              f"{r['jump']:>8.3f}")
    a, b = rows
    print(f"\nscaling from V*N = {a['vf']} to {b['vf']} ({b['vf'] / a['vf']:.2f}x): features time "
          f"{b['features'] / a['features']:.2f}x, reconstruction time {b['recon'] / a['recon']:.2f}x, "
          f"peak memory {b['mem_feat'] / a['mem_feat']:.2f}x (features), "
          f"{b['mem_recon'] / a['mem_recon']:.2f}x (recon)")
    print(f"total benchmark time {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
