"""Where locality pays: the autoencoder against PCA and SPLOCS with fewer training poses than the body has joint angles.

Run: ``.venv/bin/python benchmarks/few_shapes.py [--n-verts 800] [--n-test 40] [--seed 1] [--steps 2000]
[--rows 12:30,36:50]``

Not a speed benchmark. data_gen's articulated body (ten joints, a bend and a twist each: 20 angles), the first N
poses for training and the next ``--n-test`` held out, K components with K >= N (the paper's regime: K = 50 from
36 SCAPE shapes); each row is ``N:K``. PCA gets all the directions it has, min(K, N); SPLOCS on ACAP features (the
paper's "SPLOCS with Gao et al.") and the autoencoder (the authors' Adam, from the authors' start and from the PCA
start) get K. Every cell is held-out E_rms.
docs/findings.md ("Training") reads the table.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

import data_gen
import meshae
from meshae import baselines, metrics

COLUMNS = ("PCA positions", "PCA ACAP", "SPLOCS ACAP", "AE, authors' start", "AE, PCA start")


def row(body, n_train: int, n_test: int, K: int, steps: int) -> dict:
    """Held-out E_rms of every method for the first ``n_train`` poses of ``body`` and the next ``n_test``."""
    train, test = np.arange(n_train), np.arange(n_train, n_train + n_test)
    few, truth = body.subset(train), body.frames[test]
    feats = meshae.acap.features(body.rest, body.frames[train], body.faces)
    k_pca = min(K, n_train)
    methods = {"PCA positions": (baselines.PCA(), k_pca), "PCA ACAP": (baselines.PCA(space="acap"), k_pca),
               "SPLOCS ACAP": (baselines.SPLOCS(space="acap"), K)}
    out = {}
    for name, (method, k) in methods.items():
        fitted = method.fit(few, k, features=feats if method.space == "acap" else None)
        out[name] = metrics.e_rms(truth, fitted.reconstruct(truth))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # short fits on few shapes may warn; the numbers say it
        for name, init in (("AE, authors' start", "normal"), ("AE, PCA start", "pca")):
            model = meshae.fit(few, n_components=K, steps=steps, init=init, features=feats, progress=False)
            out[name] = metrics.e_rms(truth, model.reconstruct(truth))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-verts", type=int, default=800)
    parser.add_argument("--n-test", type=int, default=40)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rows", default="12:30,36:50", help="N:K pairs, comma separated")
    args = parser.parse_args()
    pairs = [tuple(int(x) for x in item.split(":")) for item in args.rows.split(",")]
    body = data_gen.articulated(n_verts=args.n_verts, n_frames=max(n for n, _ in pairs) + args.n_test,
                                seed=args.seed)
    print(f"articulated, V = {body.n_verts}, seed {args.seed}, {args.n_test} held out, {args.steps} Adam steps")
    print("| N, K | " + " | ".join(COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for n_train, K in pairs:
        errors = row(body, n_train, args.n_test, K, args.steps)
        print(f"| {n_train}, {K} | " + " | ".join(f"{errors[c]:.2f}" for c in COLUMNS) + " |", flush=True)


if __name__ == "__main__":
    main()
