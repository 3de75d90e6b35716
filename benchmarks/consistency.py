"""Axis-angle consistency (Sec. 3) as an ablation: the same linear basis on the ACAP feature with and without it.

Run: ``.venv/bin/python benchmarks/consistency.py [--n-verts 1200] [--n-frames 40]``

Not a speed benchmark. The twisting bar (its free end turns to 300 degrees) at notebook 09's full-mode size
(``meshae.config.EVALUATION_SIZES``) by default, notebook 09's split (every second frame trains), and PCA on the
scaled ACAP feature (``baselines.PCA(space="acap")``) against the same PCA on the feature built from principal
rotation vectors (``baselines.NaiveACAP``, no consistency), PCA on positions beside them; K = 2, N_train / 4 and
N_train / 2. Columns: held-out E_rms per K, then the ratio naive / consistent. docs/findings.md ("Evaluation")
reads the table.
"""

from __future__ import annotations

import argparse

from _evaluation import markdown_row, split

import meshae

ROWS = ("PCA positions", "PCA ACAP", "naive ACAP")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = meshae.config.EVALUATION_SIZES["twisting_bar"]
    parser.add_argument("--n-verts", type=int, default=size["n_verts"])
    parser.add_argument("--n-frames", type=int, default=size["n_frames"])
    args = parser.parse_args()
    n_train = len(split("twisting_bar", args.n_verts, args.n_frames).train)
    Ks = sorted({2, max(2, n_train // 4), max(2, n_train // 2)})
    errors = {}
    for K in Ks:
        s = split("twisting_bar", args.n_verts, args.n_frames, K=K)
        errors[K] = {row: s.held_out(s.fit(row)) for row in ROWS}
    print(f"{s.describe().rsplit(',', 1)[0]}; held-out E_rms")
    print(markdown_row(["method"] + [f"K = {K}" for K in Ks]))
    print(markdown_row(["---"] * (len(Ks) + 1)))
    for row in ROWS:
        print(markdown_row([row] + [f"{errors[K][row]:.3f}" for K in Ks]))
    print(markdown_row(["naive / consistent"] + [f"{errors[K]['naive ACAP'] / errors[K]['PCA ACAP']:.1f}" for K in Ks]))


if __name__ == "__main__":
    main()
