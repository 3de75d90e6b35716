"""The ACAP feature of Section 3: T = R S per vertex, consistent rotation vectors, the 9-D vector, its scaling.

:func:`features` chains :func:`meshae.acap.gradients.deformation_gradients` (T = B A^-1), the polar
decomposition (:mod:`meshae.acap.rotations`) and the consistency of :mod:`meshae.acap.consistency`;
:func:`principal_features` skips the consistency (what it fixes); :class:`FeatureScaler` is the paper's scaling
to [-0.95, 0.95].

Taught in notebooks 02, 03 (``02_axis_angle_consistency.ipynb``, ``03_features_and_reconstruction.ipynb``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import MeshError
from .consistency import consistent_rotation_vectors
from .gradients import DEFAULT_WEIGHTS, RestGeometry, deformation_gradients
from .rotations import polar, rotation_log

#: Names of the 9 feature channels, in order.
FEATURE_CHANNELS = ("r0", "r1", "r2", "S00", "S01", "S02", "S11", "S12", "S22")
#: (row, col) of S stored in channels 3..8.
S_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_ROWS = np.array([p for p, _ in S_INDEX])
_COLS = np.array([q for _, q in S_INDEX])


def features_from_gradients(T: np.ndarray, faces: np.ndarray, root: int = 0, refine: bool = True,
                            sequence: bool = True, return_info: bool = False):
    """ACAP features (N, V, 9) of deformation gradients T (N, V, 3, 3): polar, log, consistency, S entries."""
    R, S = polar(T)
    out = consistent_rotation_vectors(R, faces, root=root, refine=refine, sequence=sequence, return_info=True)
    r, info = out
    feats = np.concatenate([r, S[..., _ROWS, _COLS]], axis=-1)
    return (feats, info) if return_info else feats


def features(rest: np.ndarray, frames: np.ndarray, faces: np.ndarray, weights: str = DEFAULT_WEIGHTS,
             normal_weight: float = 1.0, root: int = 0, refine: bool = True, sequence: bool = True,
             return_info: bool = False, geometry: RestGeometry | None = None):
    """ACAP features q_{m,i} = {r_{m,i}, s_{m,i}} of every frame and vertex (Section 3), (N, V, 9) float64.

    Channels 0-2: the rotation vector (axis times angle) of R_{m,i} after consistency
    (:func:`consistent_rotation_vectors`); channels 3-8: ``S00, S01, S02, S11, S12, S22`` of S_{m,i}, where
    ``T_{m,i} = R_{m,i} S_{m,i}`` (:func:`polar`) and T from :func:`deformation_gradients`. ``rest`` (V, 3),
    ``frames`` (N, V, 3) (or one (V, 3) frame), ``faces`` (F, 3). With ``return_info`` also the consistency
    info dict. Unscaled: :class:`FeatureScaler` maps them to the network's range.
    """
    T = deformation_gradients(rest, frames, faces, weights, normal_weight, geometry=geometry)
    return features_from_gradients(T, faces if geometry is None else geometry.faces, root=root, refine=refine,
                                   sequence=sequence, return_info=return_info)


def principal_features(rest: np.ndarray, frames: np.ndarray, faces: np.ndarray, weights: str = DEFAULT_WEIGHTS,
                       normal_weight: float = 1.0, geometry: RestGeometry | None = None) -> np.ndarray:
    """The 9-D feature *without* axis-angle consistency, (N, V, 9) float64: what Section 3's consistency fixes.

    As :func:`features`, except that every vertex keeps the principal rotation vector of its R_{m,i}
    (:func:`rotation_log`, angle in [0, pi]). It decodes to the same positions (exp of any representative is
    the same R), but where a rotation passes 180 degrees its vector jumps from about pi w to about -pi w,
    between neighbouring vertices and between frames, so linear combinations of such features (a basis, an
    average, an interpolation) mix opposite vectors. A baseline (``meshae.baselines.NaiveACAP``) and notebook 02
    use it to show what breaks.
    """
    T = deformation_gradients(rest, frames, faces, weights, normal_weight, geometry=geometry)
    R, S = polar(T)
    return np.concatenate([rotation_log(R), S[..., _ROWS, _COLS]], axis=-1)


def frame_jumps(feats: np.ndarray, channels: str = "rotation") -> np.ndarray:
    """Frame-to-frame change of each vertex's feature, (N-1, V): ``|q_{m+1,i} - q_{m,i}|``.

    ``channels="rotation"`` (default) measures the rotation vector (channels 0-2, radians), ``"scale"`` the S
    entries (3-8), ``"all"`` all nine. A continuous consistent field gives small values; a representative
    switch shows up as a jump near 2 pi (or 2 theta where the axis flips).
    """
    feats = np.asarray(feats, dtype=np.float64)
    sel = {"rotation": slice(0, 3), "scale": slice(3, 9), "all": slice(0, 9)}[channels]
    return np.linalg.norm(np.diff(feats[..., sel], axis=0), axis=-1)


@dataclass
class FeatureScaler:
    """The paper's feature scaling (Section 3): rotation and scale/shear blocks each mapped to [-0.95, 0.95].

    ``fit`` takes the minimum and maximum over all shapes, vertices and the block's channels (``r_min, r_max``
    over channels 0-2; ``s_min, s_max`` over 3-8), each widened by 1e-6 as the released code does, so
    ``transform(x) = -0.95 + 1.9 (x - min) / (max - min)`` per block and ``inverse_transform`` is its exact
    affine inverse. ``to_arrays()``/``from_arrays()`` give plain float64 arrays for an ``.npz``
    (``allow_pickle=False``).
    """

    r_min: float = np.nan
    r_max: float = np.nan
    s_min: float = np.nan
    s_max: float = np.nan

    LIMIT = 0.95
    WIDEN = 1e-6

    def fit(self, feats: np.ndarray) -> FeatureScaler:
        """Fit the two ranges on training features (..., 9); returns ``self``."""
        feats = check_features(feats)
        self.r_min = float(feats[..., :3].min()) - self.WIDEN
        self.r_max = float(feats[..., :3].max()) + self.WIDEN
        self.s_min = float(feats[..., 3:].min()) - self.WIDEN
        self.s_max = float(feats[..., 3:].max()) + self.WIDEN
        return self

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The fitted ranges per channel: ``lo``, ``hi`` (9,) each, the rotation range on channels 0-2 and the
        scale/shear range on 3-8; ``transform`` maps [lo, hi] to [-LIMIT, LIMIT] affinely."""
        if not np.isfinite([self.r_min, self.r_max, self.s_min, self.s_max]).all():
            raise ValueError("FeatureScaler is not fitted: call fit(features) or from_arrays(...) first")
        lo = np.array([self.r_min] * 3 + [self.s_min] * 6)
        hi = np.array([self.r_max] * 3 + [self.s_max] * 6)
        return lo, hi

    def transform(self, feats: np.ndarray) -> np.ndarray:
        """Scaled features (..., 9): the fitted ranges to [-0.95, 0.95] (values outside go beyond it)."""
        lo, hi = self.bounds()
        return -self.LIMIT + 2 * self.LIMIT * (check_features(feats) - lo) / (hi - lo)

    def inverse_transform(self, scaled: np.ndarray) -> np.ndarray:
        """Features (..., 9) back from scaled ones: the exact inverse of :meth:`transform`."""
        lo, hi = self.bounds()
        return lo + (check_features(scaled) + self.LIMIT) * (hi - lo) / (2 * self.LIMIT)

    def to_arrays(self, prefix: str = "scaler_") -> dict[str, np.ndarray]:
        """``{prefix + "rot_range": [r_min, r_max], prefix + "scale_range": [s_min, s_max]}`` float64 arrays."""
        self.bounds()
        return {prefix + "rot_range": np.array([self.r_min, self.r_max]),
                prefix + "scale_range": np.array([self.s_min, self.s_max])}

    @classmethod
    def from_arrays(cls, arrays, prefix: str = "scaler_") -> FeatureScaler:
        """A scaler from :meth:`to_arrays` output (a dict or an opened ``.npz``)."""
        rot = np.asarray(arrays[prefix + "rot_range"], dtype=np.float64)
        sca = np.asarray(arrays[prefix + "scale_range"], dtype=np.float64)
        return cls(float(rot[0]), float(rot[1]), float(sca[0]), float(sca[1]))


def check_features(feats: np.ndarray) -> np.ndarray:
    """``feats`` as float64 (..., 9), or a MeshError naming the first non-finite feature vector."""
    feats = np.asarray(feats, dtype=np.float64)
    if feats.shape[-1:] != (9,):
        raise MeshError(f"features must have 9 channels in the last axis, got shape {feats.shape}")
    if np.isfinite(feats.sum()):  # fast path: a finite sum means every entry is finite
        return feats
    bad = ~np.isfinite(feats).all(axis=-1)
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), bad.shape)
        raise MeshError(f"{int(bad.sum())} non-finite feature vectors, e.g. at index {tuple(int(i) for i in idx)}")
    return feats
