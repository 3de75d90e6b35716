"""Optimiser or objective? Eq. 8 minimised by the authors' Adam and by L-BFGS, each with and without its regularisers.

Run: ``.venv/bin/python benchmarks/optimizers.py [--bar-verts 1200] [--bar-frames 40] [--body-verts 800]
[--body-frames 40] [--steps 2000] [--lbfgs-steps 500]``

Not a speed benchmark. Notebook 06's splits (the bar: six training frames spread over the sequence; the body:
every second pose; K = N_train / 2), the authors' start, ``meshae.fit`` with ``optimizer="adam"`` (lr 1e-3) or
``optimizer="lbfgs"`` (optax's L-BFGS, zoom line search; an iteration costs several Adam steps), with
lambda1 = lambda2 = 0.5 (Eq. 8) or 0 (the data term alone). Columns: the last logged value of the objective each
minimised, E_rms on the training and on the held-out frames, and the seconds of the whole fit; PCA on positions
and on ACAP features with the same K beside them. docs/findings.md ("Training") reads the table.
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
    parser.add_argument("--steps", type=int, default=2000, help="Adam steps")
    parser.add_argument("--lbfgs-steps", type=int, default=500, help="L-BFGS iterations")
    args = parser.parse_args()
    print("| dataset | optimiser | lambda | final loss | training E_rms | held-out E_rms "
          "| seconds |")
    print("|---|---|---|---|---|---|---|")
    for s in notebook_splits(args.bar_verts, args.bar_frames, args.body_verts, args.body_frames):
        names = iter([f"{s.seq.name} (V {s.seq.n_verts}, {len(s.train)} / {len(s.test)}, K {s.K})"])
        for optimizer in ("adam", "lbfgs"):
            for weight in (0.5, 0.0):
                steps = args.steps if optimizer == "adam" else args.lbfgs_steps
                model, seconds, collapsed = s.fit(steps=steps, optimizer=optimizer, lambda1=weight, lambda2=weight)
                label = (f"{'Adam' if optimizer == 'adam' else 'L-BFGS'}, {steps} iterations"
                         + (" (collapsed)" if collapsed else ""))
                print(f"| {next(names, '')} | {label} | {weight:g} | "
                      f"{model.history['total'][-1]:.3f} | {s.training(model):.2f} | {s.held_out(model):.2f} | "
                      f"{seconds:.0f} |", flush=True)
        for label, basis in s.baselines().items():
            print(f"| {next(names, '')} | {label} |  |  | {s.training(basis):.2f} | {s.held_out(basis):.2f} |  |",
                  flush=True)


if __name__ == "__main__":
    main()
