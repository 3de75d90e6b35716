"""data_gen: procedurally generated deforming meshes, the course's datasets.

Every generator is deterministic from ``seed``, sized by ``n_verts`` (an approximate
target) and ``n_frames``, keeps one connectivity across frames and returns a
:class:`MeshSequence` (re-exported from :mod:`meshae`) whose ``parts`` are the
ground-truth supports of the independently moving local parts (empty where there
are none). Defaults are ``meshae.config.FULL_SIZES``; :func:`dataset` uses
``meshae.config.dataset_size`` so that ``MESHAE_FAST=1`` shrinks everything.

Datasets (and what the notebooks test with them)
------------------------------------------------
``twisting_bar``
    A capped tube clamped at x = 0 that twists up to 300 degrees (``max_twist_deg``)
    at its free end while it bends. Rotations beyond 180 degrees: the rotation
    representation (Gao et al. 2017, Eqs. 1-2) and its unwrapping of rotation
    angles are tested on it, and linear/log-based baselines are shown to fail.
``articulated``
    A five-limbed body, ten joints bending and twisting independently (an elbow
    twists up to 240 degrees); irregular triangulation. The autoencoder's
    localized components (Eqs. 3-8) should recover the joints' regions (``parts``).
``flag``
    A cloth flag in gusty wind, simulated physically, with optional vertex
    ``noise``: the paper's noisy Flag dataset (Fig. 7), for robustness to noise.
``bumps``
    A sphere with localized bumps and dents of independent amplitude; small
    deformations where linear methods (SPLOCS) already do well: a sanity baseline
    whose ``parts`` are known exactly.
``posed_body``
    One body in 71 independent poses (not a sequence), like a captured pose set: fifteen joints with up to
    three angles each, composed along chains, and soft tissue that bulges and slides with the angles. The
    paper's SCAPE protocol (36 poses train, 35 unseen) is run on it (notebook 09).
"""

from __future__ import annotations

from meshae import MeshSequence, config

from .bar import twisting_bar
from .bumpy_sphere import bumps
from .cloth import flag
from .pose_set import posed_body
from .skinned_body import articulated

DATASETS = ("twisting_bar", "articulated", "flag", "bumps", "posed_body")
_GENERATORS = {"twisting_bar": twisting_bar, "articulated": articulated, "flag": flag, "bumps": bumps,
               "posed_body": posed_body}


def dataset(name: str, seed: int = 0, **overrides) -> MeshSequence:
    """Generator ``name`` at ``meshae.config.dataset_size(name)`` sizes, with keyword ``overrides``.

    ``dataset("flag", noise=0.05)`` is the noisy flag at the current mode's size;
    ``dataset("bumps", n_frames=10)`` overrides the size itself.
    """
    if name not in _GENERATORS:
        raise KeyError(f"unknown dataset {name!r}; known: {list(DATASETS)}")
    return _GENERATORS[name](seed=seed, **{**config.dataset_size(name), **overrides})


__all__ = ["DATASETS", "MeshSequence", "articulated", "bumps", "dataset", "flag", "posed_body", "twisting_bar"]
