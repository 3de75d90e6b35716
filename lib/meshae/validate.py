"""Checks of the arguments that the model, its training and the baselines share.

Each check returns the value in the form the caller computes with (an int, float64 arrays, a
:class:`meshae.MeshSequence`) or raises with a message that names the argument and what is wrong with it:
ValueError for a bad option, :class:`meshae.MeshError` for arrays that do not fit the mesh.
"""

from __future__ import annotations

import numpy as np

from . import acap
from .errors import MeshError
from .sequence import MeshSequence


def check_int(value, name: str, minimum: int = 1) -> int:
    """``value`` as an int, refused (ValueError naming ``name``) unless an integer >= ``minimum`` (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive(value, name: str) -> float:
    """``value`` as a float, refused (ValueError naming ``name``) unless finite and > 0."""
    if not (value > 0 and np.isfinite(value)):
        raise ValueError(f"{name} must be a positive number, got {value}")
    return float(value)


def as_sequence(data) -> MeshSequence:
    """``data`` as a :class:`MeshSequence`: one already, or a tuple (rest (V, 3), frames (N, V, 3), faces (F, 3))."""
    if isinstance(data, MeshSequence):
        return data
    try:
        rest, frames, faces = data
    except (TypeError, ValueError):
        raise ValueError("data must be a MeshSequence or a tuple (rest (V, 3), frames (N, V, 3), faces (F, 3))"
                         ) from None
    return MeshSequence("data", faces, rest, frames)


def check_frames(frames, n_verts: int, where: str) -> np.ndarray:
    """Vertex positions (N, V, 3) float64 on a mesh of ``n_verts`` vertices (one (V, 3) shape is promoted), finite."""
    frames = np.asarray(frames, np.float64)
    if frames.ndim == 2:
        frames = frames[None]
    if frames.ndim != 3 or frames.shape[1:] != (n_verts, 3):
        raise MeshError(f"{where}: frames must be (N, {n_verts}, 3) for this model's mesh, got shape {frames.shape}")
    acap.check_frames(frames, n_verts)
    return frames


def check_features(feats, n_verts: int, where: str) -> np.ndarray:
    """Unscaled ACAP features (N, V, 9) float64 of a mesh of ``n_verts`` vertices (one (V, 9) is promoted); a
    non-finite entry is named by frame and vertex."""
    feats = np.asarray(feats, np.float64)
    if feats.ndim == 2:
        feats = feats[None]
    if feats.ndim != 3 or feats.shape[1:] != (n_verts, 9):
        raise MeshError(f"{where}: features must be (N, {n_verts}, 9), got shape {feats.shape}")
    bad = ~np.isfinite(feats).all(axis=-1)
    if bad.any():
        m, i = np.argwhere(bad)[0]
        raise MeshError(f"{where}: features contain NaN or inf at {int(bad.sum())} (frame, vertex) pairs, "
                        f"e.g. frame {int(m)}, vertex {int(i)}")
    return feats
