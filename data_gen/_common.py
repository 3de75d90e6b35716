"""Small pieces every generator shares: argument checks, ramps, rotations, triangle measures."""

from __future__ import annotations

import math

import numpy as np

from meshae import MeshError


def check_count(value, name: str, minimum: int, where: str) -> int:
    """``value`` as an int >= ``minimum``, else a MeshError naming the generator and argument."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise MeshError(f"{where}: {name} must be an integer, got {value!r}")
    if value < minimum:
        raise MeshError(f"{where}: {name} must be at least {minimum}, got {value}")
    return int(value)


def check_real(value, name: str, where: str, *, minimum: float | None = None, positive: bool = False) -> float:
    """``value`` as a finite float (optionally > 0 or >= ``minimum``), else a MeshError."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise MeshError(f"{where}: {name} must be a real number, got {value!r}") from None
    if not math.isfinite(out):
        raise MeshError(f"{where}: {name} must be finite, got {value!r}")
    if positive and out <= 0:
        raise MeshError(f"{where}: {name} must be positive, got {out}")
    if minimum is not None and out < minimum:
        raise MeshError(f"{where}: {name} must be at least {minimum}, got {out}")
    return out


def smoothstep(t: np.ndarray) -> np.ndarray:
    """3t^2 - 2t^3 of ``t`` clipped to [0, 1]: a C1 ramp from 0 to 1."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about unit ``axis`` (..., 3) by ``angle`` (...) radians (Rodrigues), (..., 3, 3)."""
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    axis, angle = np.broadcast_arrays(axis, angle[..., None])
    angle = angle[..., 0]
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    c, s = np.cos(angle), np.sin(angle)
    t = 1.0 - c
    return np.stack([
        np.stack([c + x * x * t, x * y * t - z * s, x * z * t + y * s], -1),
        np.stack([y * x * t + z * s, c + y * y * t, y * z * t - x * s], -1),
        np.stack([z * x * t - y * s, z * y * t + x * s, c + z * z * t], -1),
    ], -2)


def triangle_areas(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas of the triangles, (..., F) for verts (..., V, 3)."""
    a, b, c = (verts[..., faces[:, k], :] for k in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)


def min_angles_deg(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Smallest interior angle of each triangle in degrees, (F,)."""
    p = verts[faces]
    angles = []
    for k in range(3):
        u = p[:, (k + 1) % 3] - p[:, k]
        v = p[:, (k + 2) % 3] - p[:, k]
        cos = np.einsum("fi,fi->f", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.min(angles, axis=0)


def orient_outward(verts: np.ndarray, faces: np.ndarray, outward: np.ndarray) -> np.ndarray:
    """``faces`` with each triangle flipped where its normal points against ``outward`` (F, 3)."""
    p = verts[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("fi,fi->f", normal, outward) < 0
    out = faces.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out
