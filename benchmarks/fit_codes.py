"""Cost per shape of fitting codes to an unseen shape's vertex positions against encoding it, for every method.

Run: ``.venv/bin/python benchmarks/fit_codes.py [--verts 2200 --frames 40 --components 50 --steps 300 --shapes 5]``.
An autoencoder is trained for ``--steps`` Adam steps on every other frame of ``data_gen.articulated`` (the paper's
SCAPE size by default: 2.2k vertices, K = 50), and the baselines are fitted on the same frames (PCA at K capped at
the number of training shapes, as ``meshae fit`` does; SPLOCS at K). For ``--shapes`` held-out frames, each method
reconstructs by its own map (the encoder; a basis's projection) and from codes fitted to the positions
(``Model.fit_codes`` and the baselines' ``fit_codes``, their defaults). Prints, per method, milliseconds per shape of
the map and of the fit (the fastest of ``--repeats`` passes, after the fit's one compilation, printed apart: a user
pays it once per model), and the E_rms of both reconstructions on those shapes.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import data_gen
import meshae
from meshae import baselines, metrics


def per_shape(fn, frames, repeats: int) -> tuple[float, np.ndarray]:
    """(seconds per shape, codes) of ``fn`` applied to the frames one at a time: the fastest of ``repeats`` passes
    (the least disturbed by other jobs)."""
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        codes = np.concatenate([fn(f) for f in frames])
        best = min(best, (time.perf_counter() - started) / len(frames))
    return best, codes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--verts", type=int, default=2200)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--components", type=int, default=50)
    parser.add_argument("--steps", type=int, default=300, help="Adam steps of the autoencoder")
    parser.add_argument("--shapes", type=int, default=5, help="held-out shapes timed")
    parser.add_argument("--repeats", type=int, default=3, help="passes over them; the fastest is printed")
    args = parser.parse_args()

    seq = data_gen.articulated(n_verts=args.verts, n_frames=args.frames, seed=0)
    train, test = meshae.train.split_every(seq.n_frames, 2)
    train_seq, K = seq.subset(train), args.components
    started = time.perf_counter()
    methods = {"autoencoder": meshae.fit(train_seq, n_components=K, steps=args.steps, progress=False)}
    trained = time.perf_counter() - started
    k_pca = min(K, len(train))
    for name, method, k in (("PCA positions", baselines.PCA(), k_pca), ("PCA ACAP", baselines.PCA(space="acap"), k_pca),
                            ("naive ACAP", baselines.NaiveACAP(), k_pca), ("SPLOCS positions", baselines.SPLOCS(), K),
                            ("SPLOCS ACAP", baselines.SPLOCS(space="acap"), K)):
        methods[name] = method.fit(train_seq, k)
    print(f"articulated: V = {seq.n_verts}, {len(train)} training shapes, K = {K} (PCA {k_pca}), autoencoder "
          f"{args.steps} Adam steps ({trained:.0f} s); {args.shapes} held-out shapes timed one at a time; "
          f"cpus: {os.cpu_count()}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')}")
    shapes = seq.frames[test[: args.shapes]]
    print(f"\n{'method':18}{'map ms/shape':>14}{'fit ms/shape':>14}{'fit / map':>11}{'compile s':>11}"
          f"{'E_rms map':>11}{'E_rms fit':>11}")
    for name, method in methods.items():
        own = method.encode if name == "autoencoder" else method.project
        own(shapes[0])                                             # compiles the encoder (and factors the solver)
        map_s, map_codes = per_shape(own, shapes, args.repeats)
        first = time.perf_counter()
        method.fit_codes(shapes[0])                                # the fit's one compilation
        compile_s = time.perf_counter() - first
        fit_s, fit_codes = per_shape(method.fit_codes, shapes, args.repeats)
        compile_s -= fit_s                                         # what the first fit cost beyond a compiled one
        e_map = metrics.e_rms(shapes, method.decode(map_codes))
        e_fit = metrics.e_rms(shapes, method.decode(fit_codes))
        print(f"{name:18}{1000 * map_s:14.2f}{1000 * fit_s:14.1f}{fit_s / map_s:11.0f}{max(compile_s, 0.0):11.1f}"
              f"{e_map:11.3f}{e_fit:11.3f}")
    print("\nmap: the encoder, or a basis's projection; fit: fit_codes with its defaults (on positions an exact least "
          "squares; otherwise L-BFGS through the ACAP solve, stopping when it stalls). E_rms over the timed shapes.")


if __name__ == "__main__":
    main()
