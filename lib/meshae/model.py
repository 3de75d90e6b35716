"""The trained autoencoder: :class:`Model`, its codes and shapes, and its file.

A :class:`Model` holds what :func:`meshae.fit` trained on one reference mesh: the parameters of the network
(:mod:`meshae.network`, Eqs. 1-3), the feature scaler and the loss history. ``encode(frames) -> (N, K)`` latent
codes, ``decode(Z) -> (N, V, 3)`` vertex positions (through the feature scaler and one cached
:func:`meshae.acap.reconstruction_solver`), ``fit_codes(frames) -> (N, K)`` the codes whose decoded shapes come
closest to the frames (a search through the decoder and the solve, :mod:`meshae.control`, where ``encode`` is one
pass), and ``save``/``load`` as one ``.npz`` (a training checkpoint is such a file too, with the optimiser state
added).

Taught in notebook 06 (``06_training.ipynb``).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import acap, control, conv, io
from .errors import MeshError
from .network import MU, decode_scaled, encode_scaled
from .sequence import MeshSequence
from .validate import check_features, check_frames, check_int

#: File format tag stored in every model and checkpoint file.
FORMAT = "meshae.Model/1"
#: :meth:`Model.fit_codes`'s defaults: L-BFGS iterations at most, prior weight (relative to the shape's squared
#: size), and the codes a fit may start from.
FIT_STEPS, FIT_PRIOR, FIT_STARTS = 100, 1e-6, ("encoder", "mean")

# One compiled function for every model: a model loaded or trained again reuses the compilation.
_ENCODE, _DECODE = jax.jit(encode_scaled), jax.jit(decode_scaled)


@dataclass(eq=False)
class Model:
    """A trained autoencoder on one reference mesh.

    Attributes: ``rest`` (V, 3) and ``faces`` (F, 3) of the reference mesh; ``scaler`` (the
    :class:`meshae.acap.FeatureScaler` fitted on the training features); ``params`` (numpy float32 pytree, see
    :func:`meshae.network.init_params`); ``settings`` (dict: n_components, layers, weights, lambda1, lambda2, theta,
    d_min, d_max, learning_rate, batch_size, seed, init_std, init, optimizer, steps; and ``align`` in a model that
    ``meshae fit`` wrote: whether its training shapes were rigidly aligned first); ``history`` (dict of (steps,)
    float64 arrays, one per :data:`meshae.network.LOSS_TERMS`, the loss before each update); ``train_seconds`` (the
    whole :func:`meshae.fit`) and ``timings`` (seconds per phase: ``features``, ``geodesics``, ``compile``,
    ``training``); ``train_codes`` (N_train, K), the latent codes Z of the training shapes under the final
    parameters (what Sec. 5's component analysis takes its Z_min, Z_max from), or None.
    """

    rest: np.ndarray
    faces: np.ndarray
    scaler: acap.FeatureScaler
    params: dict
    settings: dict
    history: dict = field(default_factory=dict)
    train_seconds: float = float("nan")
    timings: dict = field(default_factory=dict)
    train_codes: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    # sizes
    @property
    def n_verts(self) -> int:
        return int(self.rest.shape[0])

    @property
    def n_components(self) -> int:
        return int(self.params["C"].shape[0])

    @property
    def components(self) -> np.ndarray:
        """C reshaped to (K, V, mu): ``components[k, i]`` is C_k^i of Eq. 4."""
        return np.asarray(self.params["C"]).reshape(self.n_components, self.n_verts, MU)

    def __repr__(self) -> str:
        return (f"Model(V={self.n_verts}, K={self.n_components}, layers={len(self.params['conv'])}, "
                f"trained steps={len(self.history.get('total', ()))})")

    # cached pieces
    def neighbour_operator(self) -> conv.NeighbourMeanOperator:
        """The reference mesh's 1-ring mean operator of Eq. 1 (:func:`meshae.conv.neighbour_mean_operator`),
        built once, on first use."""
        if "op" not in self._cache:
            self._cache["op"] = conv.neighbour_mean_operator(self.faces, self.n_verts)
        return self._cache["op"]

    def _jax_params(self):
        if "params" not in self._cache:
            self._cache["params"] = jax.tree_util.tree_map(jnp.asarray, self.params)
        return self._cache["params"]

    def solver(self) -> acap.ReconstructionSolver:
        """The model's :func:`meshae.acap.reconstruction_solver` (factored once, on first use)."""
        if "solver" not in self._cache:
            self._cache["solver"] = acap.reconstruction_solver(self.rest, self.faces, self.settings["weights"])
        return self._cache["solver"]

    # features <-> codes <-> positions
    def features(self, frames) -> np.ndarray:
        """ACAP features (N, V, 9) of frames (N, V, 3) on the model's reference mesh (same weights as training)."""
        frames = check_frames(frames, self.n_verts, "Model.features")
        return acap.features(self.rest, frames, self.faces, weights=self.settings["weights"])

    def encode_features(self, feats) -> np.ndarray:
        """Latent codes Z (N, K) of unscaled ACAP features (N, V, 9)."""
        feats = check_features(feats, self.n_verts, "Model.encode_features")
        X = jnp.asarray(self.scaler.transform(feats), jnp.float32)
        return np.asarray(_ENCODE(self._jax_params(), self.neighbour_operator(), X), np.float64)

    def encode(self, frames) -> np.ndarray:
        """Latent codes Z (N, K) of shapes given as vertex positions (N, V, 3) (or one (V, 3) shape)."""
        return self.encode_features(self.features(frames))

    def decode_features(self, Z) -> np.ndarray:
        """Unscaled ACAP features (N, V, 9) decoded from latent codes Z (N, K) (or one (K,) code)."""
        Z = np.asarray(Z, np.float64)
        if Z.ndim == 1:
            Z = Z[None]
        if Z.ndim != 2 or Z.shape[1] != self.n_components:
            raise ValueError(f"Z must be (N, K) with K = {self.n_components}, got shape {Z.shape}")
        if not np.isfinite(Z).all():
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(Z))[0])
            raise ValueError(f"Z has non-finite entries (e.g. at (shape, component) {bad})")
        X_hat = _DECODE(self._jax_params(), self.neighbour_operator(), jnp.asarray(Z, jnp.float32))
        return self.scaler.inverse_transform(np.asarray(X_hat, np.float64))

    def decode(self, Z) -> np.ndarray:
        """Vertex positions (N, V, 3) of latent codes Z (N, K): decoder, inverse scaling, ACAP reconstruction."""
        return self.solver()(self.decode_features(Z))

    def reconstruct(self, frames, refine: int | None = None) -> np.ndarray:
        """The autoencoder's reconstruction (N, V, 3) of shapes (N, V, 3) by its own map: decode(encode(frames)),
        or with ``refine`` > 0 (default: the model's ``settings["refine"]``, 0 unless :func:`meshae.fit` was
        given one) the encoder's codes improved by that many L-BFGS steps of :meth:`fit_codes`."""
        refine = check_int(self.settings.get("refine", 0) if refine is None else refine, "refine", minimum=0)
        codes = self.fit_codes(frames, steps=refine) if refine else self.encode(frames)
        return self.decode(codes)

    def fit_codes(self, frames, *, steps: int = FIT_STEPS, prior: float = FIT_PRIOR, start: str = "encoder"
                  ) -> np.ndarray:
        """Latent codes Z (N, K) fitted to shapes (N, V, 3) (or one (V, 3)): for each shape, the code whose decoded
        positions are closest to its own, found through the decoder and the ACAP solve; ``decode`` them.

        The encoder maps a shape to a code in one pass, but nothing makes that code the best one for an unseen
        shape; this searches for it: :func:`meshae.control.fit_model` with every vertex a control point (L-BFGS
        for at most ``steps`` iterations, stopping when it stalls and keeping the lowest objective it met; the
        free translation eliminated; one compilation per model). ``prior`` weighs the pull towards the training
        codes (centred on their mean, scaled by their overall spread, the same in every direction: ``isotropic``
        there), relative to the reference shape's squared size (the mean squared distance of its vertices from
        their centroid), so that it means the same in any units. ``start``: ``"encoder"`` (the encoder's code, so
        the search starts where :meth:`reconstruct` ends) or ``"mean"`` (the training codes' mean, as the
        control-point fit does). Needs ``train_codes`` (a model from :func:`meshae.fit` holds them).
        """
        frames = check_frames(frames, self.n_verts, "Model.fit_codes")
        if start not in FIT_STARTS:
            raise ValueError(f"Model.fit_codes: start must be one of {FIT_STARTS}, got {start!r}")
        steps = check_int(steps, "steps")
        prior = control.scaled_prior(prior, self.rest, "Model.fit_codes")
        every = np.arange(self.n_verts)
        starts = self.encode(frames) if start == "encoder" else [None] * len(frames)
        return np.stack([control.fit_model(self, every, frame, prior=prior, steps=steps, start=z0,
                                           isotropic=True).code for frame, z0 in zip(frames, starts)])

    # files
    def to_arrays(self) -> dict:
        """Everything :meth:`save` writes, as plain arrays (no object arrays)."""
        out = {"format": np.array(FORMAT), "rest": np.asarray(self.rest, np.float64),
               "faces": np.asarray(self.faces, np.int64), "settings": np.array(json.dumps(self.settings)),
               "train_seconds": np.array(float(self.train_seconds)), "timings": np.array(json.dumps(self.timings))}
        out.update(self.scaler.to_arrays())
        out.update(_flatten_params(self.params))
        out.update({f"history_{k}": np.asarray(v, np.float64) for k, v in self.history.items()})
        if self.train_codes is not None:
            out["train_codes"] = np.asarray(self.train_codes, np.float64)
        return out

    def save(self, path, overwrite: bool = False) -> Path:
        """Write the model to one ``.npz`` (reference mesh, scaler, parameters, settings, history). Returns the path.

        Refuses to replace an existing file unless ``overwrite=True``.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
        write_arrays(path, self.to_arrays())
        return path

    @classmethod
    def load(cls, path, reference=None) -> Model:
        """Read a model written by :meth:`save` (or a training checkpoint), with ``allow_pickle=False``.

        ``reference``, if given (a :class:`MeshSequence` or ``(rest, faces)``), must be the mesh the model was
        trained on; a model of another mesh raises :class:`meshae.MeshError`. So does a truncated or damaged
        file, or one whose arrays disagree with each other.
        """
        model = cls.from_arrays(read_arrays(path), path)
        if reference is not None:
            rest, faces = ((reference.rest, reference.faces) if isinstance(reference, MeshSequence)
                           else reference)
            _check_same_mesh(model, np.asarray(rest), np.asarray(faces), f"{path}")
        return model

    @classmethod
    def from_arrays(cls, arrays: dict, where="model") -> Model:
        """The model of :meth:`to_arrays`'s dict (as :func:`read_arrays` reads it); :class:`meshae.MeshError`
        naming ``where`` for a missing entry or arrays that disagree with each other."""
        try:
            settings = json.loads(str(arrays["settings"]))
            layers = int(settings["layers"])
            params = _unflatten_params(arrays, layers)
            scaler = acap.FeatureScaler.from_arrays(arrays)
            rest, faces = np.asarray(arrays["rest"], np.float64), np.asarray(arrays["faces"], np.int64)
            history = {k[len("history_"):]: np.asarray(v) for k, v in arrays.items() if k.startswith("history_")}
            seconds = float(arrays.get("train_seconds", np.nan))
            timings = json.loads(str(arrays.get("timings", "{}")))
            codes = np.asarray(arrays["train_codes"], np.float64) if "train_codes" in arrays else None
        except (KeyError, ValueError, TypeError) as err:
            raise MeshError(f"{where}: model file is missing or has a bad entry: {err}") from None
        V = rest.shape[0] if rest.ndim == 2 else -1
        K = int(settings.get("n_components", -1))
        expected = {"param_C": (K, MU * V), **{f"param_conv{d}_{n}": s for d in range(layers)
                                               for n, s in (("w_point", (MU, MU)), ("w_neighbour", (MU, MU)),
                                                            ("b", (MU,)))},
                    **{f"param_dec{d}_b": (MU,) for d in range(layers)}}
        flat = _flatten_params(params)
        bad = [f"{k} {flat[k].shape} (expected {s})" for k, s in expected.items() if flat[k].shape != s]
        if rest.ndim != 2 or rest.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or bad:
            raise MeshError(f"{where}: model file is inconsistent: rest {rest.shape}, faces {faces.shape}, "
                            + (", ".join(bad) or "parameters ok"))
        if faces.size and (faces.min() < 0 or faces.max() >= V):
            raise MeshError(f"{where}: model file is inconsistent: faces index vertices outside 0..{V - 1}")
        if not all(np.isfinite(v).all() for v in flat.values()):
            raise MeshError(f"{where}: model file has non-finite parameters")
        if codes is not None and (codes.ndim != 2 or codes.shape[1] != K or not np.isfinite(codes).all()):
            raise MeshError(f"{where}: model file is inconsistent: train_codes {codes.shape} (expected (N, {K}), "
                            "finite)")
        return cls(rest, faces, scaler, params, settings, history, seconds, timings, codes)


def _flatten_params(params) -> dict:
    out = {"param_C": np.asarray(params["C"])}
    for depth, p in enumerate(params["conv"]):
        for name, value in p.items():
            out[f"param_conv{depth}_{name}"] = np.asarray(value)
        out[f"param_dec{depth}_b"] = np.asarray(params["dec_b"][depth])
    return out


def _unflatten_params(arrays, layers: int) -> dict:
    return {
        "conv": [{name: np.asarray(arrays[f"param_conv{d}_{name}"]) for name in ("w_point", "w_neighbour", "b")}
                 for d in range(layers)],
        "C": np.asarray(arrays["param_C"]),
        "dec_b": [np.asarray(arrays[f"param_dec{d}_b"]) for d in range(layers)],
    }


def write_arrays(path, arrays: dict) -> None:
    """The arrays as one uncompressed ``.npz``, written atomically (a crash mid-write never leaves half a file)."""
    buffer = BytesIO()
    np.savez(buffer, **arrays)
    io.write_atomic(Path(path), buffer.getvalue())


def read_arrays(path) -> dict:
    """The arrays of a model or checkpoint file (``allow_pickle=False``); :class:`meshae.MeshError` for a missing,
    foreign, truncated or damaged file."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such model file")
    with open(path, "rb") as f:
        head = f.read(4)
    if head != b"PK\x03\x04":   # an .npz is a zip archive
        raise MeshError(f"{path}: not a meshae model file (a model is an .npz archive, this file is not one)")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as err:
        raise MeshError(f"{path}: not a readable model file (truncated or damaged?): {err}") from None
    fmt = str(arrays.get("format", ""))
    if fmt != FORMAT:
        raise MeshError(f"{path}: not a meshae model file (format {fmt!r}, expected {FORMAT!r})")
    return arrays


def _check_same_mesh(model: Model, rest: np.ndarray, faces: np.ndarray, where: str) -> None:
    if rest.shape != model.rest.shape or faces.shape != model.faces.shape:
        raise MeshError(f"{where}: the model was trained on another mesh (V={model.n_verts}, "
                        f"F={len(model.faces)}), not this one (V={rest.shape[0]}, F={len(faces)})")
    if not np.array_equal(faces, model.faces):
        raise MeshError(f"{where}: the model was trained on a mesh with the same sizes but different faces")
    if not np.allclose(rest, model.rest, rtol=0, atol=1e-9 * max(1.0, float(np.abs(model.rest).max()))):
        raise MeshError(f"{where}: the model was trained on a mesh with the same faces but another rest shape")
