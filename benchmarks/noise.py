"""Training on a noisy flag (Fig. 7): which methods give back the clean motion, and whose leading component moves.

Run: ``.venv/bin/python benchmarks/noise.py [--noise 0 0.3 0.6] [--n-verts 1000] [--n-frames 60]``

Not a speed benchmark. Notebook 09's section 6 at its full-mode size (``meshae.config.EVALUATION_SIZES``) and at
several noise levels (``data_gen.flag``'s ``noise``: the standard deviation of the vertex noise in mean edge
lengths; 0 is the clean flag): notebook 09's split, K = min(50, N_train / 2), every method trained on the noisy
frames (the autoencoder with the authors' Adam, ``meshae.config.TRAIN_STEPS`` steps). Two tables, one column per
level: held-out E_rms of the reconstruction of the noisy frames against the clean ones, and the leading
component's motion share (the share of its displacement of the reference in the span of the clean flag's three
main modes of motion, PCA of the clean positions; notebook 09 defines both). docs/findings.md ("Evaluation") reads
the tables.
"""

from __future__ import annotations

import argparse

from _evaluation import METHODS, leading_displacement, markdown_row, motion_share, split

import meshae
from meshae import baselines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = meshae.config.EVALUATION_SIZES["flag"]
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.3, 0.6])
    parser.add_argument("--n-verts", type=int, default=size["n_verts"])
    parser.add_argument("--n-frames", type=int, default=size["n_frames"])
    args = parser.parse_args()
    error, share = {}, {}
    for level in args.noise:
        s = split("flag", args.n_verts, args.n_frames, noise=level)
        modes = baselines.PCA().fit(s.seq, 3).components.reshape(3, -1)
        fitted = {m: s.fit(m) for m in METHODS}
        error[level] = {m: s.held_out(f) for m, f in fitted.items()}
        share[level] = {m: motion_share(leading_displacement(f, s.source[s.train]), modes) for m, f in fitted.items()}
    print(s.describe())
    for title, table, digits in (("held-out E_rms against the clean frames", error, 2),
                                 ("motion share of the leading component", share, 2)):
        print(f"\n{title}")
        print(markdown_row(["noise"] + [f"{level:g}" for level in args.noise]))
        print(markdown_row(["---"] * (len(args.noise) + 1)))
        for m in METHODS:
            print(markdown_row([m] + [f"{table[level][m]:.{digits}f}" for level in args.noise]))


if __name__ == "__main__":
    main()
