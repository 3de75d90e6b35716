"""The PCA start against the authors' start: the same Adam, the same Eq. 8, only the initial weights differ.

Run: ``.venv/bin/python benchmarks/starts.py [--bar-verts 1200] [--bar-frames 40] [--body-verts 800]
[--body-frames 40] [--steps 2000]``

Not a speed benchmark. Notebook 06's splits (the bar: six training frames spread over the sequence; the body:
every second pose; K = N_train / 2), ``meshae.fit`` with the authors' Adam from the authors' random weights
(``init="normal"``) and from the linear solution (``init="pca"``, :func:`meshae.network.init_params_pca`), the
latter also before any step, beside PCA on positions and on ACAP features with the same K. Columns: the last
logged Eq. 8, held-out E_rms, and the mean share of each component's squared norm inside its support
(:func:`meshae.sparsity.support_share`). docs/findings.md ("Training") reads the table.
"""

from __future__ import annotations

import argparse

from _heldout import notebook_splits


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bar-verts", type=int, default=1200)
    parser.add_argument("--bar-frames", type=int, default=40)
    parser.add_argument("--body-verts", type=int, default=800)
    parser.add_argument("--body-frames", type=int, default=40)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    print(f"| dataset | start ({args.steps} Adam steps) | final Eq. 8 | held-out E_rms | in support |")
    print("|---|---|---|---|---|")
    for s in notebook_splits(args.bar_verts, args.bar_frames, args.body_verts, args.body_frames):
        names = iter([f"{s.seq.name} (V {s.seq.n_verts}, {len(s.train)} / {len(s.test)}, K {s.K})"])
        for label, kw in (("authors'", {"steps": args.steps}), ("PCA, before training", {"steps": 0, "init": "pca"}),
                          ("PCA", {"steps": args.steps, "init": "pca"})):
            model, _, collapsed = s.fit(**kw)
            loss = f"{model.history['total'][-1]:.3f}" if kw["steps"] else ""
            label += " (collapsed)" if collapsed else ""
            print(f"| {next(names, '')} | {label} | {loss} | {s.held_out(model):.2f} | {s.support(model):.2f} |",
                  flush=True)
        for label, basis in s.baselines().items():
            print(f"| {next(names, '')} | {label} |  | {s.held_out(basis):.2f} |  |", flush=True)


if __name__ == "__main__":
    main()
