"""Why the autoencoder does not beat PCA on ACAP features: the gap taken apart on a body with many poses.

Run: ``.venv/bin/python benchmarks/quality_gap.py [--n-verts 800] [--n-frames 200] [--components 50]
[--steps 2000] [--rows all|range|layers]`` (minutes per group of rows on a 2-core machine).

Not a speed benchmark: a measurement of where the gap comes from. data_gen's articulated body, every second pose
for training (the paper's regime: 100 training poses, K = 50), held-out E_rms (:func:`meshae.metrics.e_rms`). Every row is ``meshae.fit`` from the PCA start (``init="pca"``) unless stated,
and changes one thing at a time: the feature scaler's limit (the authors' 0.95, where the decoder's tanh
squashes the linear solution, or 0.2, where tanh is nearly linear), the learning rate, and the regularisers'
weights (lambda1 = lambda2). The limit is not an option of ``meshae.fit`` on purpose (it helps only together
with the PCA start and re-weighted lambda, and even then stays above PCA): the script sets the scaler's class
constant for its own runs and puts it back. "in support" is :func:`meshae.sparsity.support_share` averaged over
the components.

Measured 2026-12-15 (fast sizes, 800 vertices, 100 / 100 poses, K = 50): PCA on ACAP features 4.41, on positions
7.51 (training poses 3.09 and -); held-out E_rms (training poses), mean share in support:

  limit 0.95, PCA start, before training                  47.90 (47.56)  0.63
  limit 0.95, no regularisers, lr 1e-3                    13.45 (12.76)  0.62
  limit 0.95, no regularisers, lr 1e-4                     6.65  (5.27)  0.62
  limit 0.95, lambda 0.5, lr 1e-3                         10.60 (10.74)  0.99
  limit 0.95, authors' start, lambda 0.5, lr 1e-3         60.35 (55.17)  1.00
  limit 0.2,  PCA start, before training                   5.15  (3.99)  0.62
  limit 0.2,  no regularisers, lr 1e-3                     7.79  (6.83)  0.63
  limit 0.2,  no regularisers, lr 1e-4                     4.53  (3.14)  0.62
  limit 0.2,  lambda 0.01, lr 1e-3                         6.56  (6.36)  0.99
  limit 0.5,  lambda 0.05, lr 1e-3                         6.09  (5.69)  0.99

and more layers (``--rows layers``, the authors' start, limit and learning rate; measured 2026-12-15 22:00):

  2 layers, lambda 0.5                                    96.49 (96.75)  1.00
  3 layers, lambda 0.5                                   112.35 (114.45)  1.00
  2 layers, lambda 0 (collapsed: fit's warning)          158.28 (161.72)  0.62
  3 layers, lambda 0 (collapsed)                         158.28 (161.72)  0.53

Read: without the squash and the locality terms the network stays at the linear solution (4.53) and finds
nothing below it; the tied network's missing mean costs 4.41 -> 5.15 at the start; the authors' limit costs
47.9 before training, most of which Adam removes; locality costs about 1.5 more with 99 % of each component's
norm in its support. The best local model beats PCA on positions, never PCA on ACAP features. More layers are
worse from the authors' start, and without the regularisers they collapse (every shape decoded alike).
"""

from __future__ import annotations

import argparse
import time
import warnings
from contextlib import contextmanager

import numpy as np

import data_gen
import meshae
from meshae import acap, baselines, geodesic, metrics, sparsity
from meshae.train import split_every

#: (label, scaler limit, init, lambda1 = lambda2, learning rate, steps: None for --steps)
RUNS = [
    ("PCA start, before training", 0.95, "pca", 0.0, 1e-3, 0),
    ("no regularisers, lr 1e-3", 0.95, "pca", 0.0, 1e-3, None),
    ("no regularisers, lr 1e-4", 0.95, "pca", 0.0, 1e-4, None),
    ("lambda 0.5, lr 1e-3", 0.95, "pca", 0.5, 1e-3, None),
    ("authors' start, lambda 0.5, lr 1e-3", 0.95, "normal", 0.5, 1e-3, None),
    ("PCA start, before training", 0.2, "pca", 0.0, 1e-3, 0),
    ("no regularisers, lr 1e-3", 0.2, "pca", 0.0, 1e-3, None),
    ("no regularisers, lr 1e-4", 0.2, "pca", 0.0, 1e-4, None),
    ("lambda 0.01, lr 1e-3", 0.2, "pca", 0.01, 1e-3, None),
    ("lambda 0.05, lr 1e-3", 0.5, "pca", 0.05, 1e-3, None),
]
#: (convolution layers, lambda1 = lambda2): the authors' start, limit and learning rate, more layers.
LAYER_RUNS = [(2, 0.5), (3, 0.5), (2, 0.0), (3, 0.0)]


@contextmanager
def scaler_limit(limit: float):
    """Features scaled to [-limit, limit] inside the block (the fitted scaler reads the constant when it
    transforms, so reconstructions must happen inside it too)."""
    saved = acap.FeatureScaler.LIMIT
    acap.FeatureScaler.LIMIT = limit
    try:
        yield
    finally:
        acap.FeatureScaler.LIMIT = saved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-verts", type=int, default=800)
    parser.add_argument("--n-frames", type=int, default=200)
    parser.add_argument("--components", type=int, default=50)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rows", choices=("all", "range", "layers"), default="all",
                        help="the limit / learning-rate / lambda rows, the layer rows, or both (default)")
    args = parser.parse_args()

    seq = data_gen.articulated(n_verts=args.n_verts, n_frames=args.n_frames, seed=0)
    train, test = split_every(seq.n_frames, 2)
    K = args.components
    feats = acap.features(seq.rest, seq.frames, seq.faces)
    distances = geodesic.distances(seq.rest, seq.faces)
    lam = sparsity.support_weights(distances)
    truth, seen = seq.frames[test], seq.frames[train]
    pca_acap = baselines.PCA(space="acap").fit(seq.subset(train), K, features=feats[train])
    pca_pos = baselines.PCA().fit(seq.subset(train), K)
    print(f"articulated: V = {seq.n_verts}, {len(train)} training / {len(test)} held-out poses, K = {K}")
    print(f"PCA on ACAP features {metrics.e_rms(truth, pca_acap.reconstruct(truth)):.2f} "
          f"(training poses {metrics.e_rms(seen, pca_acap.reconstruct(seen)):.2f}); "
          f"PCA on positions {metrics.e_rms(truth, pca_pos.reconstruct(truth)):.2f}")
    print(f"{'':58s}{'held-out':>9s}{'(train)':>9s}{'in support':>12s}{'s':>6s}")
    for label, limit, init, weight, lr, steps in RUNS if args.rows in ("all", "range") else []:
        start = time.perf_counter()
        with scaler_limit(limit):
            model = meshae.fit(seq.subset(train), n_components=K, steps=args.steps if steps is None else steps,
                               init=init, lambda1=weight, lambda2=weight, learning_rate=lr,
                               features=feats[train], distances=distances, progress=False)
            held_out = metrics.e_rms(truth, model.reconstruct(truth))
            training = metrics.e_rms(seen, model.reconstruct(seen))
        share = float(np.mean(sparsity.support_share(model.params["C"], lam)))
        print(f"limit {limit:<5g} {label:52s}{held_out:9.2f}{training:9.2f}{share:12.2f}"
              f"{time.perf_counter() - start:6.0f}", flush=True)
    for layers, weight in LAYER_RUNS if args.rows in ("all", "layers") else []:
        start = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            model = meshae.fit(seq.subset(train), n_components=K, steps=args.steps, layers=layers, lambda1=weight,
                               lambda2=weight, features=feats[train], distances=distances, progress=False)
        collapsed = any("decodes every training shape" in str(w.message) for w in caught)
        label = f"{layers} layers, authors' start, lambda {weight:g}" + (" (collapsed)" if collapsed else "")
        held_out, training = (metrics.e_rms(f, model.reconstruct(f)) for f in (truth, seen))
        share = float(np.mean(sparsity.support_share(model.params["C"], lam)))
        print(f"limit 0.95  {label:52s}{held_out:9.2f}{training:9.2f}{share:12.2f}"
              f"{time.perf_counter() - start:6.0f}", flush=True)


if __name__ == "__main__":
    main()
