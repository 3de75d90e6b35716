"""How local each method's components are, scored against the ground-truth parts of the body and the bumps.

Run: ``.venv/bin/python benchmarks/localization.py [--size evaluation|fast]``

Not a speed benchmark. Notebook 09's section 7 at its full-mode sizes (``meshae.config.EVALUATION_SIZES``; ``--size
fast`` gives the sizes notebook 09 runs under ``make test``): notebook 09's split, K = min(50, N_train / 2), every
method of the notebook (the autoencoder with the authors' Adam, ``meshae.config.TRAIN_STEPS`` steps), each
component's per-vertex strength (notebook 07's for the autoencoder, the length of a basis's component at each
vertex), scored by :func:`meshae.analysis.localization`: for each part the best matching component's fraction of
strength inside the part, its mean over the parts and the worst part. docs/findings.md ("Evaluation") reads the
table.
"""

from __future__ import annotations

import argparse

from _evaluation import METHODS, markdown_row, split, strengths

import meshae
from meshae import analysis

DATASETS = ("articulated", "bumps")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=("fast", "evaluation"), default="evaluation")
    args = parser.parse_args()
    sizes = meshae.config.FAST_SIZES if args.size == "fast" else meshae.config.EVALUATION_SIZES
    scores = {}
    for name in DATASETS:
        s = split(name, **sizes[name])
        print(s.describe())
        scores[name] = {m: analysis.localization(strengths(s.fit(m)), s.seq.parts) for m in METHODS}
    print(markdown_row(["mean / worst fraction inside"] + list(DATASETS)))
    print(markdown_row(["---"] * (len(DATASETS) + 1)))
    for m in METHODS:
        print(markdown_row([m] + [f"{scores[n][m].summary:.2f} / {scores[n][m].worst:.2f}" for n in DATASETS]))


if __name__ == "__main__":
    main()
