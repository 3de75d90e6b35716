"""Loading and saving a long sequence of mesh files against the work no exact reader or writer can skip.

Run: ``.venv/bin/python benchmarks/io.py [--sizes 3000x100 10000x30] [--repeats 3]``

For each size (vertices x frames of data_gen's articulated body) and format, the best of ``--repeats`` runs of
:func:`meshae.io.save_sequence` and :func:`meshae.io.load_sequence` on a temporary folder, against floors
measured in the same run:

* load floor: read every file's bytes, and turn its 3V coordinates into doubles: for OBJ and OFF, the
  conversion of each coordinate's text (already cut out of the file, untimed) by ``float`` in numpy's loop
  (``astype(float64)`` of an object array: the cheapest exact text-to-double path numpy has); for PLY,
  ``np.frombuffer`` of the binary block;
* save floor: format the coordinates with ``%.17g`` (17 significant digits: text that reads back bit for
  bit) and write the bytes, one file per frame (for PLY, the coordinates' bytes);
* for comparison, ``trimesh.load(..., process=False)`` of every file, what a user would reach for otherwise.

The loader picks each OBJ's ``v`` and ``f`` lines in one pass, converts plain lines all at once, and reuses the
first frame's faces when a later frame's face lines are the same text; this script measures the speed.
"""

from __future__ import annotations

import argparse
import tempfile
from functools import partial
from pathlib import Path

import numpy as np
import trimesh
from _timing import best_of  # benchmarks/, on the path when run as a script

import data_gen
from meshae import io


def load_floor(files, fmt: str, coordinate_texts) -> None:
    for path, texts in zip(files, coordinate_texts):
        data = path.read_bytes()
        if fmt == "ply":
            np.frombuffer(data, dtype="<f8", count=texts, offset=data.index(b"end_header\n") + 11)
        else:
            texts.astype(np.float64)


def save_floor(folder: Path, frames: np.ndarray, fmt: str) -> None:
    line = "%.17g %.17g %.17g\n"
    for m, frame in enumerate(frames):
        data = frame.astype("<f8").tobytes() if fmt == "ply" else \
            ((line * len(frame)) % tuple(frame.ravel().tolist())).encode()
        (folder / f"{m}.{fmt}").write_bytes(data)


def trimesh_load(files) -> None:
    for path in files:
        trimesh.load(path, process=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["3000x100", "10000x30"], help="VERTICESxFRAMES")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"{'V':>6} {'N':>4} {'fmt':>4} {'load s':>8} {'floor s':>8} {'ratio':>6} {'trimesh s':>10} "
          f"{'save s':>8} {'floor s':>8} {'ratio':>6} {'us/vertex-frame':>16}")
    for size in args.sizes:
        n_verts, n_frames = (int(t) for t in size.split("x"))
        seq = data_gen.articulated(n_verts=n_verts, n_frames=n_frames, seed=0)
        for fmt in ("obj", "ply", "off"):
            with tempfile.TemporaryDirectory() as tmp:
                folder = Path(tmp) / "seq"
                files = io.save_sequence(folder, seq, fmt=fmt)
                frames_files = [f for f in files if f.stem.startswith("frame")]
                texts = [fr.shape[0] * 3 if fmt == "ply" else
                         np.array([f"{x:.17g}" for x in fr.ravel()], dtype=object)
                         for fr in seq.frames]
                save = best_of(args.repeats, partial(io.save_sequence, folder, seq, fmt=fmt, overwrite=True))
                floor_dir = Path(tmp) / "floor"
                floor_dir.mkdir()
                save_min = best_of(args.repeats, save_floor, floor_dir, seq.frames, fmt)
                load = best_of(args.repeats, io.load_sequence, folder)
                load_min = best_of(args.repeats, load_floor, frames_files, fmt, texts)
                other = best_of(1, trimesh_load, frames_files)
            per = 1e6 * load / (seq.n_verts * seq.n_frames)
            print(f"{seq.n_verts:>6} {seq.n_frames:>4} {fmt:>4} {load:>8.3f} {load_min:>8.3f} {load / load_min:>6.2f} "
                  f"{other:>10.3f} {save:>8.3f} {save_min:>8.3f} {save / save_min:>6.2f} {per:>16.3f}", flush=True)


if __name__ == "__main__":
    main()
