"""Time SPLOCS (Neumann et al. 2013) at the reference code's defaults on a 2.2k-vertex, 70-shape sequence.

``docs/authors-code.md`` ("SPLOCS baseline") gives the reference implementation's time at that size.
Run: ``.venv/bin/python benchmarks/splocs.py [--verts 2200 --frames 70]``.
Prints the time split into geodesics, initialisation, weight steps and ADMM steps, and the objective history.
On a shared machine, multithreaded OpenBLAS contends with other processes (``OPENBLAS_NUM_THREADS=1`` can be
faster there); the setting is printed.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import data_gen
from meshae import _splocs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--verts", type=int, default=2200)
    parser.add_argument("--frames", type=int, default=70)
    parser.add_argument("--components", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--recentre", default="safeguarded", choices=_splocs.RECENTRE,
                        help="how centres move between outer iterations (see meshae._splocs.splocs)")
    args = parser.parse_args()

    seq = data_gen.articulated(n_verts=args.verts, n_frames=args.frames, seed=0)
    print(f"articulated: V = {seq.n_verts}, N = {seq.n_frames}, K = {args.components}, "
          f"defaults (d 0.1..0.7, lambda 2, rho 10, 10 outer x 10 ADMM iterations), recentre={args.recentre}")
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')}, cpus={os.cpu_count()}")
    runs = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        model = _splocs.splocs(seq.frames, None, seq.faces, args.components, recentre=args.recentre)
        runs.append((time.perf_counter() - t, model))
    wall, model = min(runs, key=lambda r: r[0])
    tm = model["timings"]
    other = tm["total"] - tm["geodesics"] - tm["init"] - tm["weights"] - tm["admm"]
    print(f"\nbest of {args.repeats} runs (all: {', '.join(f'{r[0]:.2f}' for r in runs)} s)")
    print(f"{'part':<16}{'seconds':>9}")
    for name, value in (("geodesics", tm["geodesics"]), ("initialisation", tm["init"]),
                        ("weights (W)", tm["weights"]), ("ADMM (C)", tm["admm"]), ("other", other),
                        ("total", tm["total"])):
        print(f"{name:<16}{value:>9.3f}")
    print(f"\n{'iteration':>9}  {'objective':>12}  {'data':>12}  {'penalty':>12}  ADMM result")
    for i, (e, d, p) in enumerate(zip(model["objective"], model["data_term"], model["penalty_term"])):
        note = "" if i == 0 else ("rejected (kept previous C)" if model["rejected"][i - 1] else "accepted")
        print(f"{i:>9}  {e:>12.4f}  {d:>12.4f}  {p:>12.4f}  {note}")
    rec = _splocs.splocs_combine(model, model["weights"])
    diag = np.linalg.norm(seq.rest.max(0) - seq.rest.min(0))
    print(f"\ntraining reconstruction RMS: {np.sqrt(np.mean((rec - seq.frames) ** 2)) / diag:.4%} of the diagonal; "
          f"centre moves refused: {int(model['centre_moves_rejected'].sum())} "
          f"(per iteration {model['centre_moves_rejected'].tolist()}); "
          f"zero components: {int((np.abs(model['components']).max(axis=(1, 2)) == 0).sum())}")


if __name__ == "__main__":
    main()
