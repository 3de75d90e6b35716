"""Error measures between shapes (``docs/authors-code.md``, "Evaluation").

:func:`e_rms` is the paper's E_rms; :func:`sted` is STED (Vasa and Skala 2011), implemented in
``meshae._sted`` with its parameters documented there.

Taught in notebook 09 (``09_evaluation.ipynb``).
"""

from __future__ import annotations

import numpy as np

from ._sted import sted
from .errors import MeshError

__all__ = ["e_rms", "sted"]


def e_rms(truth, approx) -> float:
    """E_rms as the paper's numbers use it: 1000 ||A - A'||_F / sqrt(3 N V), each shape's translation removed.

    truth, approx: (N, V, 3) (or one (V, 3) shape) vertex positions in the dataset's own units. Each shape of
    both is first moved so that its centroid is at the origin (the free translation of a reconstruction).
    """
    a = np.asarray(truth, np.float64)
    b = np.asarray(approx, np.float64)
    if a.shape != b.shape or a.ndim not in (2, 3) or a.shape[-1] != 3:
        raise MeshError(f"e_rms needs two (N, V, 3) arrays of the same shape, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise MeshError("e_rms: the shapes contain NaN or inf")
    a = a - a.mean(axis=-2, keepdims=True)
    b = b - b.mean(axis=-2, keepdims=True)
    return float(1000.0 * np.linalg.norm(a - b) / np.sqrt(a.size))
