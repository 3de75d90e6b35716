"""``posed_body``: one body in many independent poses, a stand-in for a captured pose set (SCAPE's 71 scans).

The rest surface is built as :mod:`data_gen.skinned_body` builds its own (a smooth union of capsules and an
ellipsoid, marching cubes, decimation, relaxation), with hands and feet. Fifteen joints along chains move it:
spine, neck and head; shoulder, elbow and wrist; hip, knee and ankle. A joint turns about up to three axes,
R = R_0(w a_0) R_1(w a_1) R_2(w_t a_2) with R_2 about the bone it drives, its angles scaled by a vertex's weights
w, w_t (ramps along the bone), and the chain composes the joints from the hand or foot inwards: a forearm vertex
turns by R_shoulder R_elbow, whose rotation vector is not the sum of the two. Before posing, soft tissue moves
on the rest surface by amounts nonlinear in the angles: muscles bulge along the normal (biceps with the elbow,
calf with the knee, belly with the spine), and skin slides along the bone at the shoulders and knees.

Each pose moves a random half of the joints through their whole range and leaves the others near rest, so an
unseen pose combines joint motions that training poses showed apart.
"""

from __future__ import annotations

import igl
import numpy as np

from meshae import MeshError, MeshSequence, config

from ._common import check_count, rotations, smoothstep
from .skinned_body import TORSO_CENTRE, TORSO_RADII, body_mesh, capsule_distance, ellipsoid_distance

_FULL = config.FULL_SIZES["posed_body"]
MEMBERSHIP_FADE = 0.15   # metres over which a limb's vertices hand over to the torso's
ANKLE_FADE = 0.16        # the same between shin and foot
ACTIVE = 0.5             # the chance that a pose moves a joint through its range
REST_JITTER = 0.1        # a joint left near rest stays within this share of its range around zero
BOX = (np.array([-2.05, -0.45, -2.25]), np.array([2.05, 0.55, 1.45]))


def _p(*xyz):
    return np.array(xyz, dtype=np.float64)


def limbs() -> list[dict]:
    """The body's limbs (membership groups): ``name`` and ``capsules`` [(a, b, radius)]; +y is the front."""
    out = []
    for side, s in (("left", 1.0), ("right", -1.0)):
        out.append({"name": f"{side}_arm", "capsules": [
            (_p(s * 0.3, 0, 0.38), _p(s * 1.05, 0, 0.38), 0.13), (_p(s * 1.05, 0, 0.38), _p(s * 1.62, 0, 0.38), 0.10),
            (_p(s * 1.7, 0, 0.38), _p(s * 1.86, 0.02, 0.38), 0.08)]})
        out.append({"name": f"{side}_leg", "capsules": [
            (_p(s * 0.2, 0, -0.45), _p(s * 0.42, 0, -1.2), 0.16), (_p(s * 0.42, 0, -1.2), _p(s * 0.56, 0, -1.84), 0.12),
            (_p(s * 0.58, -0.04, -2.0), _p(s * 0.6, 0.3, -2.04), 0.075)]})
    out.append({"name": "head", "capsules": [(_p(0, 0, 0.5), _p(0, 0, 0.92), 0.11),
                                             (_p(0, 0, 1.12), _p(0, 0, 1.14), 0.24)]})
    return out


def _joint(name, limb, pivot, axes, ramp, twist_ramp, ranges, muscles=(), slide=None):
    axes = np.array(axes, dtype=np.float64)
    return {"name": name, "limb": limb, "pivot": pivot, "axes": axes / np.linalg.norm(axes, axis=1, keepdims=True),
            "ramp": ramp, "twist_ramp": twist_ramp, "range": np.radians(np.array(ranges, dtype=np.float64)),
            "muscles": list(muscles), "slide": slide}


def joints() -> list[dict]:
    """The fifteen joints, each child before its parent (the order :func:`pose` applies them).

    A joint has its ``limb`` (``"upper"`` for the spine: everything but the legs), ``pivot``, three unit
    ``axes`` (rows; the last is the bone's, the twist), ``ramp`` and ``twist_ramp``: (start, end) in metres along
    the bone from the pivot over which the weights rise from 0 to 1, the ``range`` (3, 2) of each angle in
    radians, its ``muscles`` [(angle index, centre, radius, amplitude, signed)], bulges of amplitude times
    (1 - cos a) along the normal within radius of the centre (``signed``: only for a > 0), and ``slide``
    (angle index, centre, radius, amplitude) of skin along the bone by amplitude times sin a.
    """
    out = []
    for side, s in (("left", 1.0), ("right", -1.0)):
        arm, leg = f"{side}_arm", f"{side}_leg"
        out += [
            _joint(f"{side}_wrist", arm, _p(s * 1.64, 0, 0.38), [(0, s, 0), (0, 0, s), (s, 0, 0)],
                   (-0.06, 0.08), (0.0, 0.08), [(-45, 45), (-25, 25), (0, 0)]),
            _joint(f"{side}_elbow", arm, _p(s * 1.05, 0, 0.38), [(0, 0, s), (0, s, 0), (s, 0, 0)],
                   (-0.25, 0.25), (0.0, 0.5), [(0, 110), (0, 0), (-80, 80)],
                   muscles=[(0, _p(s * 0.78, 0.1, 0.4), 0.24, 0.035, False)]),
            _joint(f"{side}_shoulder", arm, _p(s * 0.45, 0, 0.38), [(0, s, 0), (0, 0, s), (s, 0, 0)],
                   (-0.1, 0.3), (0.0, 0.3), [(-50, 60), (-40, 80), (-60, 60)],
                   muscles=[(0, _p(s * 0.5, 0, 0.52), 0.2, 0.03, False),
                            (1, _p(s * 0.22, 0.22, 0.32), 0.2, 0.025, True)],
                   slide=(0, _p(s * 0.45, 0, 0.45), 0.3, 0.04)),
            _joint(f"{side}_ankle", leg, _p(s * 0.57, 0, -1.9), [(1, 0, 0), (0, s, 0), (0, 0, -1)],
                   None, None, [(-35, 25), (-20, 20), (0, 0)]),
            _joint(f"{side}_knee", leg, _p(s * 0.42, 0, -1.2), [(1, 0, 0), (0, s, 0), (s * 0.14, 0, -0.64)],
                   (-0.3, 0.3), (0.0, 0.4), [(-100, 0), (0, 0), (-20, 20)],
                   muscles=[(0, _p(s * 0.5, -0.12, -1.45), 0.25, 0.03, False)],
                   slide=(0, _p(s * 0.44, 0.12, -1.2), 0.2, 0.03)),
            _joint(f"{side}_hip", leg, _p(s * 0.26, 0, -0.62), [(1, 0, 0), (0, s, 0), (s * 0.22, 0, -0.75)],
                   (-0.2, 0.22), (-0.1, 0.2), [(-25, 60), (-40, 15), (-40, 40)],
                   muscles=[(0, _p(s * 0.24, -0.2, -0.55), 0.25, 0.035, True)]),
        ]
    out += [
        _joint("head", "head", _p(0, 0, 0.95), [(1, 0, 0), (0, 1, 0), (0, 0, 1)], (-0.05, 0.12), (-0.05, 0.12),
               [(-20, 20), (-15, 15), (0, 0)]),
        _joint("neck", "head", _p(0, 0, 0.74), [(1, 0, 0), (0, 1, 0), (0, 0, 1)], (-0.06, 0.08), (-0.06, 0.1),
               [(-35, 25), (-25, 25), (-60, 60)]),
        _joint("spine", "upper", _p(0, 0, -0.1), [(1, 0, 0), (0, 1, 0), (0, 0, 1)], (-0.2, 0.25), (-0.2, 0.25),
               [(-45, 20), (-25, 25), (-40, 40)], muscles=[(0, _p(0, 0.25, -0.2), 0.3, 0.04, True)]),
    ]
    return out


def memberships(points: np.ndarray, groups: list[dict]) -> dict:
    """Per limb, the share (P,) of ``points`` that moves with it: 1 nearest the limb, fading to 0 over
    :data:`MEMBERSHIP_FADE` where the torso or another limb is as near; ``"upper"``: everything but the legs."""
    d = {g["name"]: np.min([capsule_distance(points, a, b, r) for a, b, r in g["capsules"]], axis=0)
         for g in groups}
    d["torso"] = ellipsoid_distance(points, TORSO_CENTRE, TORSO_RADII)
    out = {}
    for name in (g["name"] for g in groups):
        others = np.min([v for k, v in d.items() if k != name], axis=0)
        out[name] = smoothstep((others - d[name]) / MEMBERSHIP_FADE)
    out["upper"] = np.clip(1.0 - out["left_leg"] - out["right_leg"], 0.0, 1.0)
    return out


def skinning_weights(points: np.ndarray, groups: list[dict], chain: list[dict]):
    """Bend and twist weights (P, J) of ``points`` for the joints ``chain``: the joint's limb membership times
    a smoothstep along its bone over its ramp (an ankle's: over the foot's lead on the shin in distance)."""
    member = memberships(points, groups)
    bend, twist = np.zeros((len(points), len(chain))), np.zeros((len(points), len(chain)))
    for j, joint in enumerate(chain):
        m = member[joint["limb"]]
        if joint["ramp"] is None:   # the foot leaves the shin sideways: hand over by distance
            leg = next(g for g in groups if g["name"] == joint["limb"])["capsules"]
            lead = capsule_distance(points, *leg[1]) - capsule_distance(points, *leg[2])
            bend[:, j] = twist[:, j] = m * smoothstep(lead / ANKLE_FADE + 0.5)
            continue
        t = (points - joint["pivot"]) @ joint["axes"][2]
        (b0, b1), (s0, s1) = joint["ramp"], joint["twist_ramp"]
        bend[:, j] = m * smoothstep((t - b0) / (b1 - b0))
        twist[:, j] = m * smoothstep((t - s0) / (s1 - s0))
    return bend, twist


def soft_tissue(rest: np.ndarray, normals: np.ndarray, chain: list[dict], angles: np.ndarray) -> np.ndarray:
    """Rest positions (N, V, 3) with each pose's muscle bulges and skin slide (:func:`joints`) for ``angles``
    (N, J, 3) radians: bulges along ``normals`` (V, 3), slides along the bone in the tangent plane."""
    out = np.broadcast_to(rest, (len(angles),) + rest.shape).copy()
    for j, joint in enumerate(chain):
        for k, centre, radius, amplitude, signed in joint["muscles"]:
            a = angles[:, j, k]
            amount = amplitude * (1.0 - np.cos(a)) * (a > 0 if signed else 1.0)
            falloff = smoothstep(1.0 - np.linalg.norm(rest - centre, axis=1) / radius)
            out += amount[:, None, None] * (falloff[:, None] * normals)[None]
        if joint["slide"] is not None:
            k, centre, radius, amplitude = joint["slide"]
            bone = joint["axes"][2]
            along = bone - (normals @ bone)[:, None] * normals
            falloff = smoothstep(1.0 - np.linalg.norm(rest - centre, axis=1) / radius)
            out += (amplitude * np.sin(angles[:, j, k]))[:, None, None] * (falloff[:, None] * along)[None]
    return out


def tissue_support(rest: np.ndarray, joint: dict) -> np.ndarray:
    """(V,) bool: the rest vertices that ``joint``'s muscles and skin slide can move."""
    regions = joint["muscles"] + ([joint["slide"]] if joint["slide"] is not None else [])
    near = [np.linalg.norm(rest - region[1], axis=1) < region[2] for region in regions]
    return np.any(near, axis=0) if near else np.zeros(len(rest), bool)


def pose(points: np.ndarray, chain: list[dict], weights, angles: np.ndarray) -> np.ndarray:
    """Posed ``points`` (N, P, 3) (or (P, 3), the same for every pose) for ``angles`` (N, J, 3) radians.

    Joint by joint, children first: y <- c + R_0(w a_0) R_1(w a_1) R_2(w_t a_2) (y - c), so a point turns about
    every joint above it in its chain, each scaled by its weights ``(bend, twist)`` (P, J).
    """
    bend, twist = weights
    y = np.broadcast_to(points, (len(angles),) + points.shape[-2:]).copy()
    for j, joint in enumerate(chain):
        moving = np.flatnonzero((bend[:, j] > 0) | (twist[:, j] > 0))
        if not len(moving) or not np.any(angles[:, j]):
            continue
        a = angles[:, j, :, None]
        r = [rotations(joint["axes"][k], a[:, k] * w[None, moving, j])
             for k, w in ((0, bend), (1, bend), (2, twist))]
        rel = y[:, moving] - joint["pivot"]
        y[:, moving] = joint["pivot"] + np.einsum("npij,npjk,npkl,npl->npi", r[0], r[1], r[2], rel)
    return y


def _proxy(groups, chain, spacing=0.05):
    """Collision proxy: points along every limb's capsule axes beyond its root joint's ramp and along the torso's
    axis, with their group (P,), radius (P,) and weights."""
    roots = {joint["limb"]: joint for joint in chain}   # the last joint of a limb in the chain is its root
    points, owner, radius = [], [], []
    for k, g in enumerate(groups):
        root = roots[g["name"]]
        for a, b, r in g["capsules"]:
            p = a + np.linspace(0, 1, max(2, int(np.linalg.norm(b - a) / spacing) + 1))[:, None] * (b - a)
            keep = (p - root["pivot"]) @ root["axes"][2] >= root["ramp"][1]
            points.append(p[keep]), owner.append(np.full(keep.sum(), k)), radius.append(np.full(keep.sum(), r))
    z = np.linspace(-0.5, 0.5, 21)
    points.append(np.c_[0 * z, 0 * z, z]), owner.append(np.full(len(z), len(groups)))
    radius.append(TORSO_RADII[1] * np.sqrt(1 - (z / TORSO_RADII[2]) ** 2))
    points, owner, radius = np.concatenate(points), np.concatenate(owner), np.concatenate(radius)
    return points, owner, radius, skinning_weights(points, groups, chain)


def collisions(groups, chain, proxy, angles, margin=0.03) -> np.ndarray:
    """(N,) bool: poses where the capsule proxy of two limbs, or of a limb and the torso, come within ``margin``.

    The arms and head are also tested against the torso's ellipsoid in the spine's frame (the spine moves them
    with the chest), the legs in the rest frame (it does not move them)."""
    points, owner, radius, weights = proxy
    posed = pose(points, chain, weights, angles)
    gap = np.linalg.norm(posed[:, :, None] - posed[:, None], axis=-1) - radius[:, None] - radius[None]
    hit = ((gap < margin) & (owner[:, None] != owner[None])).any(axis=(1, 2))
    still = angles.copy()
    still[:, [j["name"] for j in chain].index("spine")] = 0.0
    unbent = pose(points, chain, weights, still)
    torso = ellipsoid_distance(unbent.reshape(-1, 3), TORSO_CENTRE, TORSO_RADII).reshape(unbent.shape[:2])
    limb = owner < len(groups)
    return hit | ((torso < radius + margin) & limb).any(axis=1)


def random_poses(chain: list[dict], n_frames: int, rng: np.random.Generator, groups: list[dict],
                 max_rounds: int = 500) -> np.ndarray:
    """Joint angles (N, J, 3) radians: each joint at uniform angles in its range with chance :data:`ACTIVE`, else
    within :data:`REST_JITTER` of its range around zero; redrawn where :func:`collisions` finds contact."""
    lo, hi = (np.stack([j["range"][:, i] for j in chain]) for i in (0, 1))
    proxy = _proxy(groups, chain)

    def draw(n):
        active = rng.random((n, len(chain), 1)) < ACTIVE
        scale = np.where(active, 1.0, REST_JITTER)
        return rng.uniform(lo * scale, hi * scale)

    angles = draw(n_frames)
    for _ in range(max_rounds):
        bad = np.flatnonzero(collisions(groups, chain, proxy, angles))
        if not len(bad):
            return angles
        angles[bad] = draw(len(bad))
    raise MeshError(f"data_gen.posed_body: no collision-free pose found for {len(bad)} poses")


def posed_body(n_verts: int = _FULL["n_verts"], n_frames: int = _FULL["n_frames"], seed: int = 0, *,
               return_angles: bool = False):
    """A body in ``n_frames`` independent poses of fifteen joints with up to three angles each, and soft tissue.

    Parameters
    ----------
    n_verts : approximate vertex count (decimation target); n_frames : >= 1 (a pose set's 71 by default).
    seed : drives the poses (the rest mesh does not depend on it).
    return_angles : also return ``{joint: (N, 3) degrees}``.

    Returns
    -------
    MeshSequence named ``"posed_body"`` (metres, about 4 m tall) with ``parts = {joint: support of its
    weights and of its soft tissue}`` (nested along a chain; the spine's is the upper body); with ``return_angles``,
    (sequence, angles).
    """
    where = "data_gen.posed_body"
    n_verts = check_count(n_verts, "n_verts", 300, where)
    n_frames = check_count(n_frames, "n_frames", 1, where)
    groups, chain = limbs(), joints()
    rest, faces = body_mesh(n_verts, groups, box=BOX, area=7.5)
    weights = skinning_weights(rest, groups, chain)
    angles = random_poses(chain, n_frames, np.random.default_rng(seed), groups)
    shaped = soft_tissue(rest, igl.per_vertex_normals(rest, faces), chain, angles)
    frames = pose(shaped, chain, weights, angles)
    parts = {j["name"]: (weights[0][:, k] > 0) | (weights[1][:, k] > 0) | tissue_support(rest, j)
             for k, j in enumerate(chain)}
    seq = MeshSequence("posed_body", faces, rest, frames, parts)
    if not return_angles:
        return seq
    return seq, {j["name"]: np.degrees(angles[:, k]) for k, j in enumerate(chain)}
