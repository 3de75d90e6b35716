"""Where locality pays: the autoencoder against PCA with fewer training poses than the body has joint angles.

Run: ``.venv/bin/python benchmarks/few_shapes.py [--n-verts 800] [--n-test 40] [--seed 1] [--steps 2000]
[--rows 5:20,8:24,12:30,36:50]`` (about 6 minutes for the default rows on the 2-core machine).

Not a speed benchmark: the measurement notebook 06 ("Where locality pays") quotes. data_gen's articulated body
(ten joints, a bend and a twist each: 20 angles), the first N poses for training and the next ``--n-test`` held
out, K components with K >= N (the paper's regime: K = 50 from 36 SCAPE shapes). PCA gets all the directions it
has, min(K, N); SPLOCS and the autoencoder get K. Held-out E_rms of the notes (section 4). Each row is
``N:K``.

Measured 2026-12-18 (another job sharing the machine; 800 vertices, seed 1, 40 held out, 2000 Adam steps):

  N   K   PCA pos  PCA ACAP  SPLOCS pos  SPLOCS ACAP  mean shape  AE authors'  AE PCA start  AE L-BFGS
  5   20    99.02    141.45       51.95        49.77      141.28       126.32         98.63     113.35
  8   24    79.04    114.72       39.65        44.55      133.16       108.73         59.71      67.81
 12   30    58.97     96.47       26.89        17.30      138.18        87.91         38.91      73.05
 36   50    21.65     16.26        9.75         5.43      135.99        45.49         16.65      23.13

(L-BFGS: a quarter as many iterations as Adam's steps, from the authors' start.) Read: with fewer training poses
than joint angles, unseen poses move the limbs in combinations that no N-dimensional span of training poses
holds; local components combine where global directions cannot, so the autoencoder from the PCA start beats
both PCA baselines (at 5 poses only just), and SPLOCS beats it. With 36 poses, more than the 20 angles, PCA on
ACAP features has room again and the two are level.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import data_gen
import meshae
from meshae import baselines, metrics

COLUMNS = ("PCA pos", "PCA ACAP", "SPLOCS pos", "SPLOCS ACAP", "mean shape", "AE authors'", "AE PCA start",
           "AE L-BFGS")


def row(body, n_train: int, n_test: int, K: int, steps: int) -> dict:
    """Held-out E_rms of every method for the first ``n_train`` poses of ``body`` and the next ``n_test``."""
    train, test = np.arange(n_train), np.arange(n_train, n_train + n_test)
    few, truth = body.subset(train), body.frames[test]
    feats = meshae.acap.features(body.rest, body.frames[train], body.faces)
    k_pca = min(K, n_train)
    methods = {"PCA pos": (baselines.PCA(), k_pca), "PCA ACAP": (baselines.PCA(space="acap"), k_pca),
               "SPLOCS pos": (baselines.SPLOCS(), K), "SPLOCS ACAP": (baselines.SPLOCS(space="acap"), K)}
    out = {}
    for name, (method, k) in methods.items():
        out[name] = metrics.e_rms(truth, method.fit(few, k, features=feats if method.space == "acap" else None)
                                  .reconstruct(truth))
    out["mean shape"] = metrics.e_rms(truth, np.broadcast_to(body.frames[train].mean(axis=0), truth.shape))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # short fits on few shapes may warn; the numbers say it all
        for name, kw in (("AE authors'", {"steps": steps}), ("AE PCA start", {"steps": steps, "init": "pca"}),
                         ("AE L-BFGS", {"steps": steps // 4, "optimizer": "lbfgs"})):
            model = meshae.fit(few, n_components=K, features=feats, progress=False, **kw)
            out[name] = metrics.e_rms(truth, model.reconstruct(truth))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-verts", type=int, default=800)
    parser.add_argument("--n-test", type=int, default=40)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rows", default="5:20,8:24,12:30,36:50", help="N:K pairs, comma separated")
    args = parser.parse_args()
    pairs = [tuple(int(x) for x in item.split(":")) for item in args.rows.split(",")]
    body = data_gen.articulated(n_verts=args.n_verts, n_frames=max(n for n, _ in pairs) + args.n_test,
                                seed=args.seed)
    print(f"articulated, {body.n_verts} vertices, seed {args.seed}, {args.n_test} held out, {args.steps} steps")
    print(f"{'N':>3s} {'K':>3s}" + "".join(f"{c:>13s}" for c in COLUMNS) + "  seconds")
    for n_train, K in pairs:
        start = time.perf_counter()
        errors = row(body, n_train, args.n_test, K, args.steps)
        print(f"{n_train:3d} {K:3d}" + "".join(f"{errors[c]:13.2f}" for c in COLUMNS)
              + f"  {time.perf_counter() - start:7.1f}", flush=True)


if __name__ == "__main__":
    main()
