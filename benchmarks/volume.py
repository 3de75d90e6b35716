"""Linear blending of rotated positions shrinks a twisted shape; decoding through rotations keeps its volume.

Run: ``.venv/bin/python benchmarks/volume.py [--n-verts 1200] [--n-frames 40] [--components 2]``

Not a speed benchmark. The twisting bar (a closed mesh, its free end turned to 300 degrees) at notebook 09's
full-mode size (``meshae.config.EVALUATION_SIZES``) by default, notebook 09's split, K = 2 components (where a
basis on positions must blend the twist), every method of notebook 09 (the autoencoder with the authors' Adam,
``meshae.config.TRAIN_STEPS`` steps). Columns: held-out E_rms, and the smallest ratio of a reconstruction's
volume to its true frame's over the held-out frames (volumes of closed meshes, ``trimesh``). docs/findings.md
("Evaluation") reads the table.
"""

from __future__ import annotations

import argparse

import numpy as np
import trimesh
from _evaluation import METHODS, markdown_row, split

import meshae


def volumes(frames, faces) -> np.ndarray:
    return np.array([trimesh.Trimesh(f, faces, process=False).volume for f in frames])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = meshae.config.EVALUATION_SIZES["twisting_bar"]
    parser.add_argument("--n-verts", type=int, default=size["n_verts"])
    parser.add_argument("--n-frames", type=int, default=size["n_frames"])
    parser.add_argument("--components", type=int, default=2)
    args = parser.parse_args()
    s = split("twisting_bar", args.n_verts, args.n_frames, K=args.components)
    true_volume = volumes(s.seq.frames[s.test], s.seq.faces)
    print(s.describe())
    print(markdown_row(["method", "held-out E_rms", "smallest volume / true volume"]))
    print(markdown_row(["---"] * 3))
    for name in METHODS:
        method = s.fit(name)
        ratio = np.min(volumes(s.reconstruct(method), s.seq.faces) / true_volume)
        print(markdown_row([name, f"{s.held_out(method):.3f}", f"{ratio:.3f}"]), flush=True)


if __name__ == "__main__":
    main()
