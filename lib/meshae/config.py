"""Sizes of everything the course runs, and the one switch that shrinks them.

``MESHAE_FAST=1`` (set by ``make test`` and CI) selects small meshes and few
frames so that every notebook executes in seconds; without it a
reader gets sizes near the paper's datasets (2-5k vertices, 50-150 frames).
This module is the only place that reads the switch: notebooks and
generators ask :func:`dataset_size` instead of hard-coding a CI shortcut.
A reader's run trains for the authors' :data:`TRAIN_STEPS`, fast mode for
:data:`FAST_TRAIN_STEPS` (:func:`train_steps`). It also says where notebook 07
leaves its model for notebook 08 (:func:`shared_model_file`).
"""

from __future__ import annotations

import os
from pathlib import Path

#: Per-dataset ``n_verts`` (an approximate target: generators round to their own
#: grids) and ``n_frames``, as readers get them.
FULL_SIZES = {
    "twisting_bar": {"n_verts": 2400, "n_frames": 60},
    "articulated": {"n_verts": 3000, "n_frames": 100},
    "flag": {"n_verts": 2500, "n_frames": 100},
    "bumps": {"n_verts": 2500, "n_frames": 60},
    "posed_body": {"n_verts": 2000, "n_frames": 71},
}

#: The same in fast mode: at most 1k vertices, so a whole notebook runs in seconds.
FAST_SIZES = {
    "twisting_bar": {"n_verts": 500, "n_frames": 24},
    "articulated": {"n_verts": 800, "n_frames": 30},
    "flag": {"n_verts": 500, "n_frames": 30},
    "bumps": {"n_verts": 600, "n_frames": 20},
    "posed_body": {"n_verts": 700, "n_frames": 30},
}

#: Sizes for notebooks 09 and 10, which train the autoencoder and five baselines many times: at full mode
#: smaller than FULL_SIZES so that `make run` stays within its time budget (fast mode uses FAST_SIZES).
EVALUATION_SIZES = {
    "twisting_bar": {"n_verts": 800, "n_frames": 40},
    "articulated": {"n_verts": 1000, "n_frames": 60},
    "flag": {"n_verts": 800, "n_frames": 60},
    "bumps": {"n_verts": 800, "n_frames": 40},
    "posed_body": {"n_verts": 1200, "n_frames": 71},
}

#: Components of every method in notebook 09, the paper's 50; fast mode fits 10 (training costs grow with K).
EVALUATION_COMPONENTS = 50
FAST_EVALUATION_COMPONENTS = 10

#: Training steps of the autoencoder, the authors' 2000 (full batch): what a reader's run of the notebooks trains.
TRAIN_STEPS = 2000
#: The same in fast mode, which checks that the notebooks run and their self-checks hold (correctness, which holds
#: after any number of steps), not how well a model trains: the committed outputs show the authors' training.
FAST_TRAIN_STEPS = 300


def fast_mode() -> bool:
    """True when the environment variable ``MESHAE_FAST`` is set to ``1`` (or ``true``/``yes``).

    Read at call time, not import time, so a test can switch it with ``monkeypatch.setenv``.
    """
    return os.environ.get("MESHAE_FAST", "").strip().lower() in {"1", "true", "yes", "on"}


def train_steps() -> int:
    """The autoencoder's training steps in the current mode: :data:`TRAIN_STEPS`, or :data:`FAST_TRAIN_STEPS`."""
    return FAST_TRAIN_STEPS if fast_mode() else TRAIN_STEPS


def evaluation_components() -> int:
    """K of notebook 09's methods in the current mode: :data:`EVALUATION_COMPONENTS` or the fast one."""
    return FAST_EVALUATION_COMPONENTS if fast_mode() else EVALUATION_COMPONENTS


def dataset_size(name: str) -> dict:
    """``{"n_verts": ..., "n_frames": ...}`` for dataset ``name`` in the current mode."""
    return _size(FAST_SIZES if fast_mode() else FULL_SIZES, name)


def evaluation_size(name: str) -> dict:
    """``{"n_verts": ..., "n_frames": ...}`` for dataset ``name`` in the many-model notebooks (09, 10)."""
    return _size(FAST_SIZES if fast_mode() else EVALUATION_SIZES, name)


def _size(table: dict, name: str) -> dict:
    try:
        return dict(table[name])
    except KeyError:
        raise KeyError(f"unknown dataset {name!r}; known: {sorted(table)}") from None


def shared_model_file(name: str) -> Path:
    """Where a notebook saves a trained model that a later notebook may reuse (07's body model, for 08):
    ``build/models/NAME-fast.npz`` (or ``-full``) at the top of the repository, ignored by git and safe to
    delete. One file per mode, since the two modes train on meshes of different sizes."""
    mode = "fast" if fast_mode() else "full"
    return Path(__file__).resolve().parents[2] / "build" / "models" / f"{name}-{mode}.npz"


def describe(*names: str, evaluation: bool = False) -> str:
    """One line a notebook prints so the reader knows which sizes ran: the mode, the training steps, and for each
    dataset in ``names`` its vertex target and frames from the table in use (``evaluation``: the many-model
    notebooks' :func:`evaluation_size`, else :func:`dataset_size`)."""
    mode = "fast (MESHAE_FAST=1)" if fast_mode() else "full"
    sizes = [(name, (evaluation_size if evaluation else dataset_size)(name)) for name in names]
    table = "FAST_SIZES" if fast_mode() else "EVALUATION_SIZES" if evaluation else "FULL_SIZES"
    listed = "; ".join(f"{name} ~{s['n_verts']} vertices x {s['n_frames']} frames" for name, s in sizes)
    components = f"; components {evaluation_components()}" if evaluation else ""
    return (f"meshae sizes: {mode}; training steps {train_steps()}{components}"
            + (f"; {table}: {listed}" if sizes else ""))
