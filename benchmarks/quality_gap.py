"""Where the autoencoder's gap to PCA on ACAP features comes from, one change at a time, on a body with many poses.

Run: ``.venv/bin/python benchmarks/quality_gap.py --rows range|gap|layers [--n-verts 800] [--n-frames 200]
[--steps 2000]``

Not a speed benchmark. data_gen's articulated body, every second pose for training, K = N_train / 2 (at the
defaults 100 training poses and K = 50, the paper's K), held-out and training E_rms, and the mean share of each
component's squared norm inside its support (:func:`meshae.sparsity.support_share`). Every row is one
``meshae.fit`` with the authors' Adam (2000 steps unless "before training") and changes one thing:

- ``--rows range``: the linear solution (``init="pca"``) before training and after Adam without the regularisers
  at a small learning rate, with the features scaled to the authors' [-0.95, 0.95], where the decoder's tanh
  squashes it (tanh(0.95) = 0.74), and to [-0.2, 0.2], where tanh is nearly linear;
- ``--rows gap``: from the linear solution at the authors' learning rate, the regularisers (lambda1 = lambda2)
  re-weighted for a smaller range, then at the authors' range and weights, and the authors' own start;
- ``--rows layers``: the authors' start, range and weights with one, two and three convolution layers, and two
  layers without the regularisers.

The feature range is not an option of ``meshae.fit``: the script sets the scaler's class constant for its own
runs (and reconstructions) and puts it back. docs/findings.md ("Training") reads the tables.
"""

from __future__ import annotations

import argparse
from contextlib import contextmanager

from _heldout import split

from meshae import acap

#: (feature range, init, lambda1 = lambda2, learning rate, train: False for the start before any step)
ROWS = {
    "range": [(0.95, "pca", 0.0, None, False), (0.95, "pca", 0.0, 1e-4, True),
              (0.2, "pca", 0.0, None, False), (0.2, "pca", 0.0, 1e-4, True)],
    "gap": [(0.2, "pca", 0.0, 1e-3, True), (0.2, "pca", 0.01, 1e-3, True), (0.5, "pca", 0.05, 1e-3, True),
            (0.95, "pca", 0.5, 1e-3, True), (0.95, "normal", 0.5, 1e-3, True)],
}
#: (convolution layers, lambda1 = lambda2): the authors' start, range and learning rate.
LAYER_ROWS = [(1, 0.5), (2, 0.5), (3, 0.5), (2, 0.0)]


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
    parser.add_argument("--rows", choices=("range", "gap", "layers"), required=True)
    parser.add_argument("--n-verts", type=int, default=800)
    parser.add_argument("--n-frames", type=int, default=200)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    s = split("articulated", args.n_verts, args.n_frames, 2)
    print(f"{s.describe()}, {args.steps} Adam steps")
    print("| feature range | start | layers | lambda | lr | held-out E_rms | training E_rms | in support |")
    print("|---|---|---|---|---|---|---|---|")
    for label, basis in s.baselines().items():
        print(f"| | {label} | | | | {s.held_out(basis):.2f} | {s.training(basis):.2f} | |", flush=True)
    if args.rows == "layers":
        rows = [(0.95, "normal", weight, 1e-3, True, layers) for layers, weight in LAYER_ROWS]
    else:
        rows = [row + (1,) for row in ROWS[args.rows]]
    for limit, init, weight, lr, train, layers in rows:
        with scaler_limit(limit):
            model, _, collapsed = s.fit(steps=args.steps if train else 0, init=init, layers=layers, lambda1=weight,
                             lambda2=weight, learning_rate=lr or 1e-3)
            held_out, training = s.held_out(model), s.training(model)
        start = ("PCA" if init == "pca" else "authors'") + ("" if train else ", before training")
        print(f"| {limit:g} | {start}{' (collapsed)' if collapsed else ''} | {layers} | {weight:g} | "
              f"{f'{lr:g}' if train else ''} | {held_out:.2f} | {training:.2f} | {s.support(model):.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
