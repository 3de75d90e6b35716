"""The same Eq. 8, minimised another way: does the autoencoder then beat the baselines of notebook 09's Table 1?

Run: ``.venv/bin/python benchmarks/against_baselines.py [--variants adam pca] [--datasets twisting_bar
articulated flag bumps] [--size fast|evaluation] [--steps 2000]``

Not a speed benchmark. Notebook 09's split (every second frame trains, K = min(50, N_train / 2)) at the fast sizes
(``meshae.config.FAST_SIZES``, what notebook 09 runs under ``make test``) or at ``--size evaluation``
(``meshae.config.EVALUATION_SIZES``). The autoencoder is ``meshae.fit`` with, per variant, the authors' Adam from
their random weights (``adam``), Adam from the linear solution (``pca``: ``init="pca"``), or L-BFGS from the
authors' start (``lbfgs``: ``optimizer="lbfgs"``, as many iterations as Adam's steps); the four linear baselines
beside it. One row per dataset: held-out E_rms (:func:`meshae.metrics.e_rms`), the lowest of the row in bold.
docs/findings.md ("Evaluation") reads the tables.
"""

from __future__ import annotations

import argparse

from _evaluation import markdown_row, split

import meshae

VARIANTS = {"adam": ("Adam", {}), "pca": ("Adam, PCA start", {"init": "pca"}),
            "lbfgs": ("L-BFGS", {"optimizer": "lbfgs"})}
BASELINES = ("PCA positions", "SPLOCS positions", "PCA ACAP", "SPLOCS ACAP")
DATASETS = ("twisting_bar", "articulated", "flag", "bumps")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=["adam", "pca"])
    parser.add_argument("--datasets", nargs="+", choices=DATASETS, default=list(DATASETS))
    parser.add_argument("--size", choices=("fast", "evaluation"), default="fast")
    parser.add_argument("--steps", type=int, default=meshae.config.TRAIN_STEPS)
    args = parser.parse_args()
    sizes = meshae.config.FAST_SIZES if args.size == "fast" else meshae.config.EVALUATION_SIZES
    columns = [VARIANTS[v][0] for v in args.variants] + list(BASELINES)
    print(f"held-out E_rms; autoencoder: {args.steps} iterations of each optimiser")
    print(markdown_row(["dataset (V, K / N_train)"] + columns))
    print(markdown_row(["---"] * (len(columns) + 1)))
    for name in args.datasets:
        s = split(name, **sizes[name])
        values = [s.held_out(s.fit("autoencoder", steps=args.steps, **VARIANTS[v][1])) for v in args.variants]
        values += [s.held_out(s.fit(b)) for b in BASELINES]
        best = min(values)
        cells = [f"**{v:.2f}**" if v == best else f"{v:.2f}" for v in values]
        print(markdown_row([f"{name} ({s.seq.n_verts}, {s.K} / {len(s.train)})"] + cells), flush=True)


if __name__ == "__main__":
    main()
