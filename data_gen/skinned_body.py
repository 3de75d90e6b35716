"""``articulated``: a five-limbed body posed by joints that bend and twist independently.

The rest surface is the zero level set of a smooth union of capsules and an
ellipsoid (torso, two arms, two legs, neck and head), extracted with libigl's
marching cubes and decimated (libigl, shortest-edge collapse) to the requested
vertex count, then relaxed tangentially: an irregular, well-shaped triangulation.

Skinning blends joint *angles*, not matrices: vertex v of a limb gets weights
w_j(v) in [0, 1] (smoothsteps of its coordinate along the bone past joint j) and
is moved by the forward-kinematics chain of its limb with joint j's bend and
twist angles scaled by w_j(v). Twisting a cross-section by w * 240 degrees is a
rotation, so unlike linear blend skinning nothing collapses (no candy wrapper)
however far a joint twists.
"""

from __future__ import annotations

import igl
import numpy as np

from meshae import MeshError, MeshSequence, config
from meshae.mesh import manifold_problems, n_components

from ._common import check_count, rotations, smoothstep

_FULL = config.FULL_SIZES["articulated"]
SMOOTHING = 0.08  # blend radius of the smooth union (metres)
TORSO_CENTRE, TORSO_RADII = np.zeros(3), np.array([0.38, 0.25, 0.62])


def _p(*xyz):
    return np.array(xyz, dtype=np.float64)


def _joint(name, pivot, axis, bend_axis, bend_ramp, twist_ramp, bend_range, twist_range):
    axis = axis / np.linalg.norm(axis)
    bend_axis = bend_axis - (bend_axis @ axis) * axis
    return {"name": name, "pivot": pivot, "axis": axis, "bend_axis": bend_axis / np.linalg.norm(bend_axis),
            "bend_ramp": bend_ramp, "twist_ramp": twist_ramp,
            "bend_range": np.radians(bend_range), "twist_range": np.radians(twist_range)}


def skeleton() -> list[dict]:
    """The body's limbs: ``name``, ``capsules`` [(a, b, radius)], and two ``joints`` (root first).

    Each joint has a ``pivot`` point, the unit ``axis`` of the bone it drives (the twist
    axis), a unit ``bend_axis`` perpendicular to it, ``bend_ramp``/``twist_ramp``: the
    (start, end) of the weight ramps in metres along ``axis`` from the pivot, and the
    ranges (radians) its random bend and twist angles are drawn from. +y is the front.
    A ramp of length l bending by b folds the inner side of a limb of radius r where
    1.5 b r / l > 1 (the Jacobian of the blended rotation); the ramps keep that below ~0.65.
    """
    limbs = []
    for side, s in (("left", 1.0), ("right", -1.0)):
        limbs.append({"name": f"{side}_arm", "capsules": [
            (_p(s * 0.3, 0, 0.38), _p(s * 1.05, 0, 0.38), 0.13), (_p(s * 1.05, 0, 0.38), _p(s * 1.65, 0, 0.38), 0.10),
            (_p(s * 1.65, 0, 0.38), _p(s * 1.75, 0, 0.38), 0.12)], "joints": [
            _joint("shoulder", _p(s * 0.45, 0, 0.38), _p(s, 0, 0), _p(0, 1, 0), (-0.03, 0.25), (0.0, 0.25),
                   (-40, 40), (-45, 45)),
            _joint("elbow", _p(s * 1.05, 0, 0.38), _p(s, 0, 0), _p(0, 0, s), (-0.2, 0.2), (0.0, 0.55),
                   (0, 75), (-240, 240))]})
        thigh = _p(s * 0.22, 0, -0.75)
        shin = _p(s * 0.16, 0, -0.75)
        hip = _p(s * 0.2, 0, -0.45) + 0.35 * thigh / np.linalg.norm(thigh)
        limbs.append({"name": f"{side}_leg", "capsules": [
            (_p(s * 0.2, 0, -0.45), _p(s * 0.42, 0, -1.2), 0.16),
            (_p(s * 0.42, 0, -1.2), _p(s * 0.58, 0, -1.95), 0.13)],
            "joints": [
            _joint("hip", hip, thigh, _p(1, 0, 0), (-0.12, 0.15), (-0.1, 0.2), (-40, 40), (-30, 30)),
            _joint("knee", _p(s * 0.42, 0, -1.2), shin, _p(1, 0, 0), (-0.22, 0.22), (0.0, 0.45), (-70, 0), (-30, 30))]})
    limbs.append({"name": "neck", "capsules": [(_p(0, 0, 0.5), _p(0, 0, 0.92), 0.11),
                                               (_p(0, 0, 1.12), _p(0, 0, 1.14), 0.24)],
                  "joints": [
        _joint("base", _p(0, 0, 0.74), _p(0, 0, 1), _p(1, 0, 0), (-0.06, 0.08), (-0.06, 0.1), (-25, 25), (-60, 60)),
        _joint("head", _p(0, 0, 0.92), _p(0, 0, 1), _p(0, 1, 0), (-0.05, 0.12), (-0.05, 0.12), (-20, 20), (-40, 40))]})
    return limbs


def joint_names(limbs: list[dict]) -> list[str]:
    """``"<limb>_<joint>"`` for every joint, in the order of the angle arrays."""
    return [f"{limb['name']}_{joint['name']}" for limb in limbs for joint in limb["joints"]]


def capsule_distance(points, a, b, radius):
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1) - radius


def ellipsoid_distance(points, centre, radii):
    # Inigo Quilez's bound: exact on the surface, a good approximation near it.
    q = (points - centre) / radii
    k0 = np.linalg.norm(q, axis=1)
    k1 = np.linalg.norm(q / radii, axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def _smooth_min(a, b, k):
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k / 4.0


def body_distance(points: np.ndarray, limbs: list[dict]) -> np.ndarray:
    """Signed distance-like field of the body at ``points`` (P, 3), negative inside, (P,).

    Capsules are evaluated only near their bounding boxes: farther away (by 2k) the
    smooth union equals the minimum or stays positive, so the zero set is unchanged.
    """
    d = ellipsoid_distance(points, TORSO_CENTRE, TORSO_RADII)
    for limb in limbs:
        for a, b, r in limb["capsules"]:
            pad = r + 2 * SMOOTHING
            near = np.all((points > np.minimum(a, b) - pad) & (points < np.maximum(a, b) + pad), axis=1)
            d[near] = _smooth_min(d[near], capsule_distance(points[near], a, b, r), SMOOTHING)
    return d


def _project_to_surface(verts, limbs, steps=3, eps=1e-4):
    for _ in range(steps):
        f = body_distance(verts, limbs)
        grad = np.stack([(body_distance(verts + eps * e, limbs) - body_distance(verts - eps * e, limbs)) / (2 * eps)
                         for e in np.eye(3)], axis=1)
        verts = verts - (f / np.maximum((grad**2).sum(1), 1e-12))[:, None] * grad
    return verts


def body_mesh(n_verts: int, limbs: list[dict], relax: int = 6, box: tuple | None = None, area: float = 7.0):
    """Rest surface with about ``n_verts`` vertices: marching cubes, decimation, tangential relaxation.

    ``box`` is the (lo, hi) corners of the sampled grid (default: this body's), ``area`` the surface's
    approximate area (m^2), which sizes the grid. Returns ``verts`` (V, 3) and outward ``faces`` (F, 3) int64;
    raises MeshError if the
    result is not one closed manifold.
    """
    edge = np.sqrt(4.0 * area / (2 * n_verts) / np.sqrt(3.0))
    cell = float(np.clip(edge / 2.0, 0.018, 0.035))
    lo, hi = (_p(-1.9, -0.4, -2.15), _p(1.9, 0.4, 1.45)) if box is None else box
    counts = np.ceil((hi - lo) / cell).astype(int) + 1
    axes = [np.linspace(lo[i], hi[i], counts[i]) for i in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")  # x fastest, as igl expects
    grid = np.c_[x.ravel(), y.ravel(), z.ravel()]
    verts, faces, _ = igl.marching_cubes(body_distance(grid, limbs), grid, *map(int, counts), 0.0)
    target = 2 * n_verts - 4  # a closed genus-0 mesh has F = 2V - 4
    verts, faces = igl.decimate(np.asfortranarray(verts), np.asfortranarray(faces.astype(np.int32)), target)[:2]
    verts, faces = np.ascontiguousarray(verts), np.ascontiguousarray(faces, dtype=np.int64)
    for _ in range(relax):
        verts = _relax_tangentially(verts, faces)
        verts = _project_to_surface(verts, limbs)
    problems = manifold_problems(faces, len(verts))
    if problems or n_components(faces, len(verts)) != 1:
        raise MeshError(f"data_gen: body mesh at n_verts={n_verts} is not one closed manifold: {problems}")
    # marching cubes with a negative-inside field gives inward normals in libigl's convention: check and fix.
    volume = np.einsum("fi,fi->f", verts[faces[:, 0]], np.cross(verts[faces[:, 1]], verts[faces[:, 2]])).sum() / 6
    if volume < 0:
        faces = faces[:, [0, 2, 1]]
    return verts, faces


def _relax_tangentially(verts, faces, step=0.5):
    """Move each vertex part way to its neighbours' mean, within its tangent plane."""
    n = len(verts)
    e = np.r_[faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]
    total = np.zeros_like(verts)
    np.add.at(total, e[:, 0], verts[e[:, 1]])
    np.add.at(total, e[:, 1], verts[e[:, 0]])
    count = np.bincount(e.ravel(), minlength=n)[:, None]
    move = total / count - verts
    normal = igl.per_vertex_normals(verts, faces)
    move -= np.einsum("vi,vi->v", move, normal)[:, None] * normal
    return verts + step * move


MEMBERSHIP_FADE = 0.15  # metres over which a limb's influence fades out towards other body parts


def skinning_weights(points: np.ndarray, limbs: list[dict]):
    """Per-limb bend and twist weights of ``points`` (P, 3).

    A point belongs to the limb whose capsules are nearest; its membership
    m = smoothstep((d_other - d_limb) / MEMBERSHIP_FADE) fades to 0 where another
    body part is as near (so neighbouring points of two limbs, or of a limb and the
    torso, never move apart abruptly). Joint j's weights are m times smoothsteps of the
    coordinate along its axis over its bend and twist ramps.
    Returns a list, per limb, of (indices (n,) of the points it moves, bend weights (n, 2),
    twist weights (n, 2)).
    """
    per_limb = [np.min([capsule_distance(points, a, b, r) for a, b, r in limb["capsules"]], axis=0)
                for limb in limbs]
    distance = np.stack([ellipsoid_distance(points, TORSO_CENTRE, TORSO_RADII)] + per_limb)  # (1 + L, P)
    out = []
    for k, limb in enumerate(limbs):
        others = np.delete(distance, k + 1, axis=0).min(axis=0)
        member = smoothstep((others - distance[k + 1]) / MEMBERSHIP_FADE)
        index = np.flatnonzero(member > 0)
        bend, twist = [], []
        for joint in limb["joints"]:
            t = (points[index] - joint["pivot"]) @ joint["axis"]
            (b0, b1), (s0, s1) = joint["bend_ramp"], joint["twist_ramp"]
            bend.append(member[index] * smoothstep((t - b0) / (b1 - b0)))
            twist.append(member[index] * smoothstep((t - s0) / (s1 - s0)))
        bend, twist = np.stack(bend, 1), np.stack(twist, 1)
        moving = (bend > 0).any(axis=1) | (twist > 0).any(axis=1)  # the others stay bit-for-bit at rest
        out.append((index[moving], bend[moving], twist[moving]))
    return out


def pose(points: np.ndarray, limbs: list[dict], weights, bend: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Posed copies of ``points`` (P, 3) for joint angles ``bend``, ``twist`` (N, J) radians: (N, P, 3).

    Per limb, the forward-kinematics chain x' = T_root(T_child(x)) with
    T_j(y) = c_j + R_b(w_b theta_j) R_t(w_t tau_j) (y - c_j): the joint's angles scaled
    by the point's weights, so every point moves by a rotation about each joint.
    """
    out = np.broadcast_to(points, (len(bend),) + points.shape).copy()
    k = 0
    for limb, (index, w_bend, w_twist) in zip(limbs, weights):
        y = out[:, index]
        joints = list(enumerate(limb["joints"]))
        for j, joint in reversed(joints):
            r_bend = rotations(joint["bend_axis"], bend[:, k + j, None] * w_bend[None, :, j])
            r_twist = rotations(joint["axis"], twist[:, k + j, None] * w_twist[None, :, j])
            y = joint["pivot"] + np.einsum("npij,npjk,npk->npi", r_bend, r_twist, y - joint["pivot"])
        out[:, index] = y
        k += len(joints)
    return out


def _axis_samples(limbs: list[dict], spacing: float = 0.05):
    """Points along every capsule axis beyond its limb's root ramp: (P, 3), limb id (P,), radius (P,)."""
    points, owner, radius = [], [], []
    for k, limb in enumerate(limbs):
        root = limb["joints"][0]
        for a, b, r in limb["capsules"]:
            n = max(2, int(np.linalg.norm(b - a) / spacing) + 1)
            p = a + np.linspace(0, 1, n)[:, None] * (b - a)
            keep = (p - root["pivot"]) @ root["axis"] >= root["bend_ramp"][1]
            points.append(p[keep])
            owner.append(np.full(keep.sum(), k))
            radius.append(np.full(keep.sum(), r))
    return np.concatenate(points), np.concatenate(owner), np.concatenate(radius)


def _collisions(limbs, samples, sample_weights, bend, twist, margin=0.03):
    """(N,) bool: frames where a limb comes within ``margin`` of another limb or the torso (capsule proxy)."""
    points, owner, radius = samples
    posed = pose(points, limbs, sample_weights, bend, twist)  # (N, P, 3)
    gap = np.linalg.norm(posed[:, :, None] - posed[:, None], axis=-1) - radius[:, None] - radius[None]
    other = owner[:, None] != owner[None]
    hit_limb = ((gap < margin) & other).any(axis=(1, 2))
    torso = ellipsoid_distance(posed.reshape(-1, 3), TORSO_CENTRE, TORSO_RADII).reshape(posed.shape[:2])
    hit_torso = (torso < radius + margin).any(axis=1)
    return hit_limb | hit_torso


def random_poses(limbs: list[dict], n_frames: int, rng: np.random.Generator, max_rounds: int = 200):
    """Independent uniform joint angles (N, J) bend and twist, redrawn where the capsule proxy collides."""
    lo_b, hi_b, lo_t, hi_t = (np.array([j[key][i] for limb in limbs for j in limb["joints"]])
                              for key, i in (("bend_range", 0), ("bend_range", 1), ("twist_range", 0),
                                             ("twist_range", 1)))
    samples = _axis_samples(limbs)
    sample_weights = skinning_weights(samples[0], limbs)
    bend = rng.uniform(lo_b, hi_b, size=(n_frames, len(lo_b)))
    twist = rng.uniform(lo_t, hi_t, size=(n_frames, len(lo_t)))
    for _ in range(max_rounds):
        bad = np.flatnonzero(_collisions(limbs, samples, sample_weights, bend, twist))
        if not len(bad):
            return bend, twist
        bend[bad] = rng.uniform(lo_b, hi_b, size=(len(bad), len(lo_b)))
        twist[bad] = rng.uniform(lo_t, hi_t, size=(len(bad), len(lo_t)))
    raise MeshError(f"data_gen.articulated: no collision-free pose found for {len(bad)} frames")


def articulated(n_verts: int = _FULL["n_verts"], n_frames: int = _FULL["n_frames"], seed: int = 0, *,
                return_angles: bool = False):
    """A body with five limbs (arms, legs, neck + head) whose ten joints bend and twist independently.

    Each frame is an independent random pose (``seed``): per joint a bend and a twist
    angle drawn uniformly from the ranges in :func:`skeleton` (the elbows twist up to
    +-240 degrees, so some frames twist past 180), redrawn where a capsule proxy of
    the posed limbs would touch another limb or the torso. Skinning blends angles
    (:func:`pose`), so no triangle collapses.

    Parameters
    ----------
    n_verts : approximate vertex count (decimation target); n_frames : >= 1.
    seed : drives the poses (the rest mesh does not depend on it).
    return_angles : also return ``{"<limb>_<joint>": {"bend": (N,), "twist": (N,)}}`` in degrees.

    Returns
    -------
    MeshSequence named ``"articulated"`` (metres, about 4 m tall), with
    ``parts = {"<limb>_<joint>": support of the joint's weights}`` (nested along a limb:
    the shoulder's region contains the elbow's); with ``return_angles``, (sequence, angles).
    """
    where = "data_gen.articulated"
    n_verts = check_count(n_verts, "n_verts", 200, where)
    n_frames = check_count(n_frames, "n_frames", 1, where)
    limbs = skeleton()
    rest, faces = body_mesh(n_verts, limbs)
    weights = skinning_weights(rest, limbs)
    bend, twist = random_poses(limbs, n_frames, np.random.default_rng(seed))
    frames = pose(rest, limbs, weights, bend, twist)
    parts = {}
    names = iter(joint_names(limbs))
    for limb, (index, w_bend, w_twist) in zip(limbs, weights):
        for j in range(len(limb["joints"])):
            mask = np.zeros(len(rest), bool)
            mask[index] = np.maximum(w_bend[:, j], w_twist[:, j]) > 0
            parts[next(names)] = mask
    seq = MeshSequence("articulated", faces, rest, frames, parts)
    if not return_angles:
        return seq
    angles = {name: {"bend": np.degrees(bend[:, k]), "twist": np.degrees(twist[:, k])}
              for k, name in enumerate(joint_names(limbs))}
    return seq, angles
