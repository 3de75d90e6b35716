"""The paper's SCAPE protocol on the course's pose set: every method by its own map and with fitted codes.

Run: ``.venv/bin/python benchmarks/encoder.py [--verts 2000 --frames 71 --test 35 --components 50]``.

Not a speed benchmark. ``data_gen.posed_body`` stands in for SCAPE: ``--frames`` independent poses, ``--test`` of
them held out by ``meshae.split_random`` (seed 0, the reference in training), K = ``--components`` for the
autoencoder and SPLOCS (PCA has at most N_train - 1 directions). Every autoencoder row is ``meshae.fit`` with the
authors' settings except what the row names (``refine=k``: the model's own map is the encoder's code refined by k
L-BFGS steps). Each unseen pose is reconstructed

- *encoded*: by the method's own map (the autoencoder's encoder, a basis's projection);
- *refined n*: by ``Model.fit_codes(start="encoder", steps=n)``: n L-BFGS steps on the code, from the encoder's
  (the *encoded* column of a ``refine=n`` row);
- *fitted*: by ``fit_codes`` with its default steps (for the linear methods their exact or ACAP fit).

E_rms and STED as ``meshae.metrics.held_out`` measures them (STED of the unseen poses taken as one sequence).
"in support" is :func:`meshae.sparsity.support_share` averaged over the components (1: every component inside
the support its centre allows), so a row that generalises by giving up locality shows it.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

import data_gen
import meshae
from meshae import acap, baselines, geodesic, metrics, sparsity

REFINE_STEPS = (5, 20)
VARIANTS = {                       # row label: meshae.fit options
    "autoencoder, the authors' settings": {},
    "autoencoder, init='pca'": {"init": "pca"},
    "autoencoder, refine=5": {"refine": 5},
    "autoencoder, init='pca', refine=5": {"init": "pca", "refine": 5},
}


def autoencoder_row(seq, train, test, K, feats, distances, steps, options) -> list:
    model = meshae.fit(seq.subset(train), n_components=K, steps=steps, features=feats[train], distances=distances,
                       progress=False, **options)
    truth = seq.frames[test]
    scores = metrics.held_out(model, truth, seq.faces)
    refined = [metrics.e_rms(truth, model.decode(model.fit_codes(truth, steps=n))) for n in REFINE_STEPS]
    share = sparsity.support_share(model.params["C"], sparsity.support_weights(distances))
    return [*_cells(scores), *refined, metrics.e_rms(seq.frames[train], model.reconstruct(seq.frames[train])),
            float(np.mean(share))]


def baseline_row(method, seq, test) -> list:
    return [*_cells(metrics.held_out(method, seq.frames[test], seq.faces)), None, None, None, None]


def _cells(scores) -> list:
    return [scores[p][m] for p in ("encoded", "fitted") for m in ("e_rms", "sted")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--verts", type=int, default=2000)
    parser.add_argument("--frames", type=int, default=71)
    parser.add_argument("--test", type=int, default=35)
    parser.add_argument("--components", type=int, default=50)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    seq = data_gen.posed_body(n_verts=args.verts, n_frames=args.frames, seed=0)
    train, test = meshae.split_random(seq.n_frames, n_test=args.test, seed=0, reference=None)
    feats = acap.features(seq.rest, seq.frames, seq.faces)
    distances = geodesic.distances(seq.rest, seq.faces)
    K, k_pca = args.components, min(args.components, len(train) - 1)
    rows = {label: autoencoder_row(seq, train, test, K, feats, distances, args.steps, options)
            for label, options in VARIANTS.items()}
    seen = seq.subset(train)
    for label, method, k in [("SPLOCS on ACAP features", baselines.SPLOCS(space="acap"), K),
                             ("PCA on ACAP features", baselines.PCA(space="acap"), k_pca),
                             ("SPLOCS on positions", baselines.SPLOCS(), K),
                             ("PCA on positions", baselines.PCA(), k_pca)]:
        rows[f"{label} ({k})"] = baseline_row(method.fit(seen, k), seq, test)
    print(f"{seq.name}, V = {seq.n_verts}, {len(train)} training / {len(test)} unseen poses, K = {K}, "
          f"{args.steps} steps, {os.cpu_count()} cores")
    heads = (["encoded E_rms", "encoded STED", "fitted E_rms", "fitted STED"]
             + [f"refined {n}" for n in REFINE_STEPS] + ["training", "in support"])
    print("| method | " + " | ".join(heads) + " |")
    print("| --- |" + " --- |" * len(heads))
    digits = {1: 4, 3: 4, len(heads) - 1: 3}
    for label, row in rows.items():
        cells = ["" if v is None else f"{v:.{digits.get(i, 2)}f}" for i, v in enumerate(row)]
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
