"""Rotations for the ACAP feature: batched polar decomposition, log and exp maps.

Everything is vectorised over arbitrary leading batch dimensions (frames, vertices).

Taught in notebooks 01, 02 (``01_deformation_gradient.ipynb``, ``02_axis_angle_consistency.ipynb``).
"""

from __future__ import annotations

import numpy as np

#: Below this angle (radians) a rotation is treated as the identity, whose axis is free:
#: the axis from the skew part is then dominated by rounding noise (see ``consistent_rotation_vectors``).
IDENTITY_ANGLE = 1e-9


def polar(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polar decomposition T = R S with R a proper rotation, batched (Section 3 of the paper).

    Parameters
    ----------
    T : (..., 3, 3) float
        Deformation gradients.

    Returns
    -------
    R : (..., 3, 3)
        Rotations, ``R^T R = I`` and ``det R = +1``.
    S : (..., 3, 3)
        Symmetric matrices with ``T = R S``.

    Computed through the SVD ``T = U diag(sigma) V^T``: ``R = U V^T``, ``S = V diag(sigma) V^T``. Where
    ``det(U V^T) < 0`` (T reverses orientation, or is near-singular) the singular vectors of the smallest
    singular value are negated together with that singular value, as in the released ACAP code: R becomes a
    rotation and S keeps one negative eigenvalue, so ``T = R S`` still holds exactly.
    """
    T = np.asarray(T, dtype=np.float64)
    U, sigma, Vt = np.linalg.svd(T)
    R = U @ Vt
    flip = _det3(R) < 0
    if flip.any():
        # R - 2 u_3 v_3^T is U diag(1, 1, -1) V^T: the fix-up only where needed.
        R[flip] -= 2.0 * U[flip][..., :, 2, None] * Vt[flip][..., 2, None, :]
        sigma[flip, 2] *= -1.0
    S = np.swapaxes(Vt, -1, -2) @ (sigma[..., :, None] * Vt)
    S = 0.5 * (S + np.swapaxes(S, -1, -2))
    return R, S


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Principal rotation vector (axis times angle, angle in [0, pi]) of rotation matrices, batched.

    Parameters
    ----------
    R : (..., 3, 3) rotation matrices.

    Returns
    -------
    r : (..., 3) with ``|r| = theta`` in [0, pi] and ``exp([r]_x) = R``.

    The angle is ``atan2(|v|, (tr R - 1) / 2)`` with ``v = vee(R - R^T) / 2 = sin(theta) w``, accurate at every
    angle (``arccos`` is not, near 0 and pi). The axis comes from ``v / sin(theta)`` for theta below 90 degrees
    (exact at 0: ``r = v theta / sin theta -> v``) and from the symmetric part
    ``(R + R^T) / 2 - cos(theta) I = (1 - cos theta) w w^T`` above, where ``v`` vanishes; its sign is taken
    from ``v``. At exactly pi (``v = 0``) both ``w`` and ``-w`` are correct: the column of largest norm is used.
    """
    R = np.asarray(R, dtype=np.float64)
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.linalg.norm(v, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(s, c)
    ratio = np.divide(theta, s, out=np.ones_like(s), where=s > 0)
    r = v * ratio[..., None]
    wide = c < 0
    if wide.any():
        Rw, vw, cw, tw = R[wide], v[wide], c[wide], theta[wide]
        sym = 0.5 * (Rw + np.swapaxes(Rw, -1, -2)) - cw[:, None, None] * np.eye(3)
        col = np.argmax(np.einsum("kii->ki", sym), axis=1)
        w = sym[np.arange(len(col)), :, col]
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        sign = np.where(np.einsum("ki,ki->k", w, vw) < 0, -1.0, 1.0)
        r[wide] = w * (sign * tw)[:, None]
    return r


def rotation_exp(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``exp([r]_x)`` of rotation vectors (Rodrigues' formula), batched.

    Parameters
    ----------
    r : (..., 3) rotation vectors (axis times angle, any angle).

    Returns
    -------
    R : (..., 3, 3) ``I + sin(t)/t [r]_x + (1 - cos t)/t^2 [r]_x^2`` with ``t = |r|``; the coefficients are
    evaluated in forms that stay accurate at ``t -> 0`` (``sinc`` and ``2 sin^2(t/2) / t^2``).
    """
    r = np.asarray(r, dtype=np.float64)
    t = np.linalg.norm(r, axis=-1)
    a = np.sinc(t / np.pi)  # sin(t)/t
    half = np.sinc(t / (2 * np.pi))
    b = 0.5 * half * half  # (1 - cos t)/t^2 = 2 sin^2(t/2)/t^2
    K = np.zeros(r.shape + (3,))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = r[..., 2], -r[..., 1], r[..., 0]
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _det3(M: np.ndarray) -> np.ndarray:
    """Determinants of (..., 3, 3) matrices by cofactor expansion (cheaper than LU for 3x3)."""
    return (M[..., 0, 0] * (M[..., 1, 1] * M[..., 2, 2] - M[..., 1, 2] * M[..., 2, 1])
            - M[..., 0, 1] * (M[..., 1, 0] * M[..., 2, 2] - M[..., 1, 2] * M[..., 2, 0])
            + M[..., 0, 2] * (M[..., 1, 0] * M[..., 2, 1] - M[..., 1, 1] * M[..., 2, 0]))
