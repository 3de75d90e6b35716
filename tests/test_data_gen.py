"""Tests of the procedural datasets in ``data_gen``.

Sizes are ``meshae.config.FAST_SIZES`` (or smaller) except where the full-size
vertex counts themselves are checked. Twist angles are measured from the vertex
positions (Kabsch rotations of cross-sections, a swing-twist split, unwrapping),
independently of how the generators build them.
"""

from __future__ import annotations

import igl
import numpy as np
import pytest
from scipy.linalg import expm

import data_gen
from data_gen import pose_set as pb
from data_gen.bar import CLAMP, LENGTH
from data_gen.skinned_body import pose, skeleton, skinning_weights
from meshae import MeshError, MeshSequence, config
from meshae.mesh import boundary_edges, degrees, edges, manifold_problems, n_components

FAST = config.FAST_SIZES


@pytest.fixture(scope="module")
def fast():
    """Each dataset at its fast size, seed 0."""
    return {name: getattr(data_gen, name)(seed=0, **FAST[name]) for name in data_gen.DATASETS}


# --- shared geometry helpers (written here, independent of data_gen) -------------------------

def kabsch(source, target):
    """Rotation R minimising |R (source - mean) - (target - mean)|, (3, 3)."""
    a, b = source - source.mean(0), target - target.mean(0)
    u, _, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def twist_about(rotation, axis):
    """Twist angle (radians) of ``rotation`` about unit ``axis`` in its swing-twist split R = S T."""
    b = rotation @ axis
    c = np.cross(axis, b)
    s, cos = np.linalg.norm(c), float(axis @ b)
    if s < 1e-12:
        swing = np.eye(3)
    else:
        k = c / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        swing = np.eye(3) + s * kx + (1 - cos) * kx @ kx
    twist = swing.T @ rotation  # a rotation about ``axis``
    u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    tu = twist @ u
    return float(np.arctan2(tu @ w, tu @ u))


def edge_ratios(seq):
    e = edges(seq.faces)
    rest = np.linalg.norm(seq.rest[e[:, 0]] - seq.rest[e[:, 1]], axis=1)
    return np.linalg.norm(seq.frames[:, e[:, 0]] - seq.frames[:, e[:, 1]], axis=-1) / rest


def areas(verts, faces):
    a, b, c = (verts[..., faces[:, k], :] for k in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)


def min_angle_deg(verts, faces):
    p = verts[faces]
    out = []
    for k in range(3):
        u, v = p[:, (k + 1) % 3] - p[:, k], p[:, (k + 2) % 3] - p[:, k]
        cos = (u * v).sum(1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.min(out, axis=0)


# --- every generator -----------------------------------------------------------------------

@pytest.mark.parametrize("name", data_gen.DATASETS)
def test_returns_a_mesh_sequence_of_the_requested_size(fast, name):
    seq = fast[name]
    assert isinstance(seq, MeshSequence) and data_gen.MeshSequence is MeshSequence
    assert seq.name == name
    assert seq.faces.dtype == np.int64 and seq.faces.shape[1] == 3
    assert seq.rest.dtype == np.float64 and seq.frames.dtype == np.float64
    assert seq.frames.shape == (FAST[name]["n_frames"], seq.n_verts, 3)
    assert abs(seq.n_verts - FAST[name]["n_verts"]) <= 0.25 * FAST[name]["n_verts"]
    assert seq.n_verts <= 1000
    assert all(m.dtype == bool and m.shape == (seq.n_verts,) for m in seq.parts.values())


@pytest.mark.parametrize("name", data_gen.DATASETS)
def test_connectivity_is_plausibly_constant(fast, name):
    # Shuffled vertices would make some edges span the mesh; real deformations stretch edges modestly.
    ratio = edge_ratios(fast[name])
    assert np.isfinite(ratio).all()
    assert ratio.max() < 3.0 and ratio.min() > 0.25  # the inner side of a fully bent elbow creases to ~0.35


@pytest.mark.parametrize("name", data_gen.DATASETS)
def test_mesh_is_one_connected_manifold_with_good_triangles(fast, name):
    seq = fast[name]
    assert manifold_problems(seq.faces, seq.n_verts) == []
    assert n_components(seq.faces, seq.n_verts) == 1
    euler = seq.n_verts - len(edges(seq.faces)) + seq.n_faces
    if name == "flag":  # a disc: one boundary loop, Euler characteristic 1
        b = boundary_edges(seq.faces)
        assert euler == 1 and len(b) == len(np.unique(b))
    else:  # a closed sphere-like surface
        assert euler == 2 and len(boundary_edges(seq.faces)) == 0
    assert min_angle_deg(seq.rest, seq.faces).min() > 15.0
    # Outward orientation of closed surfaces: positive enclosed volume.
    if name != "flag":
        p = seq.rest[seq.faces]
        assert np.einsum("fi,fi->f", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() > 0


@pytest.mark.parametrize("name", data_gen.DATASETS)
def test_full_size_vertex_counts_are_near_the_papers(name):
    target = config.FULL_SIZES[name]["n_verts"]
    extra = {"settle_time": 0.0} if name == "flag" else {}
    seq = getattr(data_gen, name)(n_verts=target, n_frames=2, seed=1, **extra)
    assert 2000 <= seq.n_verts <= 5000
    assert abs(seq.n_verts - target) <= 0.25 * target
    assert manifold_problems(seq.faces, seq.n_verts) == [] and n_components(seq.faces, seq.n_verts) == 1


@pytest.mark.parametrize("name", data_gen.DATASETS)
def test_same_seed_same_data_other_seed_other_data(fast, name):
    gen = getattr(data_gen, name)
    again, other = gen(seed=0, **FAST[name]), gen(seed=1, **FAST[name])
    seq = fast[name]
    assert np.array_equal(seq.faces, again.faces) and np.array_equal(seq.rest, again.rest)
    assert np.array_equal(seq.frames, again.frames)
    assert seq.parts.keys() == again.parts.keys()
    assert all(np.array_equal(seq.parts[k], again.parts[k]) for k in seq.parts)
    if other.frames.shape == seq.frames.shape:
        assert not np.allclose(seq.frames, other.frames)
    if name == "twisting_bar":  # its seed jitters the rings' phases and turns the bending direction
        assert not np.allclose(seq.rest, other.rest)
        end = np.isclose(seq.rest[:, 0], LENGTH)
        bend = [s.frames[-1][end].mean(0)[1:] for s in (seq, other)]
        assert np.linalg.norm(bend[0] - bend[1]) > 0.05


@pytest.mark.parametrize("name, kwargs", [
    ("twisting_bar", {"n_verts": 0}), ("twisting_bar", {"n_frames": 1}), ("twisting_bar", {"max_twist_deg": np.nan}),
    ("twisting_bar", {"bend_deg": np.inf}), ("articulated", {"n_verts": "many"}), ("articulated", {"n_frames": 0}),
    ("flag", {"noise": -0.1}), ("flag", {"n_verts": 2.5}), ("flag", {"frame_dt": 0.0}),
    ("bumps", {"support_radius": 0.0}), ("bumps", {"n_bumps": 0}), ("bumps", {"max_amplitude": np.nan}),
    ("posed_body", {"n_frames": 0}), ("posed_body", {"n_verts": 1.5}),
])
def test_bad_arguments_raise_a_clear_error(name, kwargs):
    with pytest.raises(MeshError, match=name):
        getattr(data_gen, name)(**kwargs)


def test_dataset_uses_the_configured_sizes_and_overrides(monkeypatch):
    assert data_gen.DATASETS == ("twisting_bar", "articulated", "flag", "bumps", "posed_body")
    monkeypatch.setenv("MESHAE_FAST", "1")
    seq = data_gen.dataset("bumps", seed=3)
    direct = data_gen.bumps(seed=3, **FAST["bumps"])
    assert seq.n_verts == FAST["bumps"]["n_verts"] and np.array_equal(seq.frames, direct.frames)
    assert data_gen.dataset("bumps", n_frames=3).n_frames == 3
    assert data_gen.dataset("twisting_bar", max_twist_deg=90).n_frames == FAST["twisting_bar"]["n_frames"]
    with pytest.raises(KeyError, match="unknown dataset"):
        data_gen.dataset("horse")


@pytest.mark.parametrize("name", ["articulated", "flag", "bumps", "posed_body"])
def test_triangulation_is_irregular(fast, name):
    d = degrees(fast[name].faces, fast[name].n_verts)
    assert len(np.unique(d)) >= 3 and d.std() > 0.3


# --- parts ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["articulated", "bumps", "posed_body"])
def test_parts_cover_exactly_the_moving_region(fast, name):
    seq = fast[name]
    assert seq.parts and all(m.any() for m in seq.parts.values())
    union = np.any(list(seq.parts.values()), axis=0)
    assert not union.all()
    diagonal = np.linalg.norm(np.ptp(seq.rest, axis=0))
    moved = np.linalg.norm(seq.frames - seq.rest, axis=-1).max(axis=0) > 1e-9 * diagonal
    assert not (moved & ~union).any()
    assert np.array_equal(seq.frames[:, ~union], np.broadcast_to(seq.rest[~union], seq.frames[:, ~union].shape))
    assert moved[union].mean() > 0.9  # the supports are not padded with static vertices


def test_bar_and_flag_have_no_local_parts(fast):
    assert fast["twisting_bar"].parts == {} and fast["flag"].parts == {}


# --- twisting bar -------------------------------------------------------------------------------

def measured_end_twist(seq):
    """Unwrapped twist (degrees) of the free-end cap about the bar axis, frame by frame."""
    end = np.isclose(seq.rest[:, 0], LENGTH)
    x = np.array([1.0, 0.0, 0.0])
    wrapped = [twist_about(kabsch(seq.rest[end], frame[end]), x) for frame in seq.frames]
    return np.degrees(np.unwrap(wrapped))


@pytest.mark.parametrize("max_twist", [300.0, 540.0])
def test_bar_twists_past_180_degrees_at_its_free_end(max_twist):
    seq = data_gen.twisting_bar(seed=2, max_twist_deg=max_twist, **FAST["twisting_bar"])
    twist = measured_end_twist(seq)
    assert twist[-1] > 180.0
    n = seq.n_frames
    np.testing.assert_allclose(twist, max_twist * np.arange(n) / (n - 1), atol=1e-6)
    assert edge_ratios(seq).max() < 3.0


def test_bar_is_clamped_and_starts_at_rest(fast):
    seq = fast["twisting_bar"]
    assert np.array_equal(seq.frames[0], seq.rest)
    clamped = seq.rest[:, 0] <= CLAMP
    assert clamped.sum() > 0.05 * seq.n_verts
    assert np.array_equal(seq.frames[:, clamped], np.broadcast_to(seq.rest[clamped], seq.frames[:, clamped].shape))
    free = seq.rest[:, 0] > 0.5 * LENGTH
    assert np.linalg.norm(seq.frames[-1, free] - seq.rest[free], axis=1).max() > 0.1  # it bends, not only twists


# --- articulated --------------------------------------------------------------------------------

def test_articulated_elbow_twist_measured_from_positions_passes_180():
    seq, angles = data_gen.articulated(n_verts=2400, n_frames=6, seed=0, return_angles=True)
    assert set(seq.parts) == set(angles) and len(angles) == 10
    arm = skeleton()[0]
    shoulder, elbow = arm["joints"]
    axis = elbow["axis"]
    t = (seq.rest - elbow["pivot"]) @ axis  # coordinate along the forearm
    radial = np.linalg.norm(seq.rest - elbow["pivot"] - np.outer(t, axis), axis=1)
    on_arm = (radial < 0.2) & (seq.rest[:, 0] > 0.6)
    # Reference: the upper arm between the shoulder's ramps and the elbow's, moving rigidly.
    start = (shoulder["pivot"] - elbow["pivot"]) @ axis + max(shoulder["bend_ramp"][1], shoulder["twist_ramp"][1])
    reference = on_arm & (t > start + 0.01) & (t < elbow["bend_ramp"][0] - 0.01)
    edges_t = np.arange(elbow["bend_ramp"][0], elbow["twist_ramp"][1] + 0.1, 0.05)  # the last one is rigid
    slices = [on_arm & (t >= a) & (t < a + 0.07) for a in edges_t]
    assert reference.sum() >= 6 and all(s.sum() >= 6 for s in slices)
    measured = []
    for frame in seq.frames:
        r_ref = kabsch(seq.rest[reference], frame[reference])
        twist = [twist_about(r_ref.T @ kabsch(seq.rest[s], frame[s]), axis) for s in slices]
        measured.append(np.degrees(np.unwrap(twist))[-1])
    reported = angles["left_arm_elbow"]["twist"]
    np.testing.assert_allclose(measured, reported, atol=1e-6)
    assert np.abs(reported).max() > 180.0


def test_articulated_joints_twist_past_180_in_some_frames(fast):
    _, angles = data_gen.articulated(seed=0, return_angles=True, **FAST["articulated"])
    twists = np.array([a["twist"] for a in angles.values()])
    assert (np.abs(twists) > 180).any()
    bends = np.array([a["bend"] for a in angles.values()])
    assert np.ptp(bends, axis=1).min() > 1.0  # every joint bends, independently drawn
    assert np.abs(np.corrcoef(twists)[np.triu_indices(len(twists), 1)]).max() < 0.9


def test_articulated_triangles_never_collapse(fast):
    seq = fast["articulated"]
    ratio = areas(seq.frames, seq.faces) / areas(seq.rest, seq.faces)
    assert ratio.min() > 0.1 and ratio.max() < 10
    assert min(min_angle_deg(f, seq.faces).min() for f in seq.frames) > 3.0


def penetration(verts, faces):
    """Largest winding number of the mesh at points just outside each vertex: ~0 unless parts interpenetrate."""
    offset = 0.3 * igl.edge_lengths(verts, faces).mean()
    return np.abs(igl.winding_number(verts, faces, verts + offset * igl.per_vertex_normals(verts, faces))).max()


def test_articulated_poses_do_not_interpenetrate(fast):
    seq = fast["articulated"]
    assert max(penetration(f, seq.faces) for f in seq.frames) < 0.5
    # The check sees a limb pushed into the body: the left arm swung 100 degrees down and in.
    limbs = skeleton()
    bend = np.zeros((1, 10))
    bend[0, 0] = np.radians(100)
    bad = pose(seq.rest, limbs, skinning_weights(seq.rest, limbs), bend, np.zeros((1, 10)))[0]
    assert penetration(bad, seq.faces) > 0.5


def test_articulated_parts_nest_along_each_limb(fast):
    parts = fast["articulated"].parts
    for root, child in [("left_arm_shoulder", "left_arm_elbow"), ("right_leg_hip", "right_leg_knee"),
                        ("neck_base", "neck_head")]:
        assert not (parts[child] & ~parts[root]).any() and (parts[root] & ~parts[child]).any()
    assert not (parts["left_arm_shoulder"] & parts["right_arm_shoulder"]).any()


# --- posed body ---------------------------------------------------------------------------------

def test_posed_body_triangles_never_collapse_and_limbs_never_interpenetrate(fast):
    seq = fast["posed_body"]
    ratio = areas(seq.frames, seq.faces) / areas(seq.rest, seq.faces)
    assert ratio.min() > 0.1 and ratio.max() < 10
    assert min(min_angle_deg(f, seq.faces).min() for f in seq.frames) > 3.0
    assert max(penetration(f, seq.faces) for f in seq.frames) < 0.5


def rotvec(axis, angle):
    """Rotation by ``angle`` about unit ``axis``: the matrix exponential of its cross-product matrix."""
    return expm(np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) * angle)


def test_posed_body_hand_turns_by_the_chain_composed_outwards_in():
    """Where every weight of an arm's joints is 1 (the hand), a pose is the rigid motion
    x -> c_s + R_s (c_e + R_e (c_w + R_w (x - c_w) - c_e) - c_s) with R = R_0 R_1 R_2 per joint: composing the
    other way round, or adding the rotations, moves it elsewhere."""
    groups, chain = pb.limbs(), pb.joints()
    names = [j["name"] for j in chain]
    hand = np.array([[1.8, 0.0, 0.38], [1.75, 0.05, 0.4]])
    bend, twist = pb.skinning_weights(hand, groups, chain)
    arm = [names.index(n) for n in ("left_wrist", "left_elbow", "left_shoulder")]
    assert np.allclose(bend[:, arm], 1) and np.allclose(twist[:, arm], 1)
    angles = np.zeros((1, len(chain), 3))
    angles[0, arm] = np.radians([[30, -20, 0], [70, 0, 50], [40, 30, -45]])
    posed = pb.pose(hand, chain, (bend, twist), angles)[0]
    x = hand.copy()
    for j in arm:   # wrist, elbow, shoulder: the child first
        joint, a = chain[j], angles[0, j]
        r = rotvec(joint["axes"][0], a[0]) @ rotvec(joint["axes"][1], a[1]) @ rotvec(joint["axes"][2], a[2])
        x = joint["pivot"] + (x - joint["pivot"]) @ r.T
    assert np.allclose(posed, x, atol=1e-12)


def test_posed_body_rest_angles_give_the_rest_and_one_joint_moves_only_its_part(fast):
    seq = fast["posed_body"]
    groups, chain = pb.limbs(), pb.joints()
    weights = pb.skinning_weights(seq.rest, groups, chain)
    assert np.array_equal(pb.pose(seq.rest, chain, weights, np.zeros((1, len(chain), 3)))[0], seq.rest)
    k = [j["name"] for j in chain].index("right_knee")
    angles = np.zeros((1, len(chain), 3))
    angles[0, k, 0] = np.radians(-80)
    shaped = pb.soft_tissue(seq.rest, igl.per_vertex_normals(seq.rest, seq.faces), chain, angles)
    moved = np.linalg.norm(pb.pose(shaped, chain, weights, angles)[0] - seq.rest, axis=1) > 0
    assert moved.any() and not (moved & ~seq.parts["right_knee"]).any()


def test_posed_body_parts_nest_along_each_chain(fast):
    parts = fast["posed_body"].parts
    for chain in (["left_wrist", "left_elbow", "left_shoulder", "spine"], ["right_ankle", "right_knee", "right_hip"],
                  ["head", "neck", "spine"]):
        for child, parent in zip(chain, chain[1:]):
            assert not (parts[child] & ~parts[parent]).any() and (parts[parent] & ~parts[child]).any()
    assert not (parts["left_shoulder"] & parts["right_shoulder"]).any()


# --- flag -------------------------------------------------------------------------------------------

def test_flag_is_pinned_finite_stable_and_moving(fast):
    seq = fast["flag"]
    assert np.isfinite(seq.frames).all()
    pole = seq.rest[:, 0] == 0.0
    assert pole.sum() >= 5
    assert np.array_equal(seq.frames[:, pole], np.broadcast_to(seq.rest[pole], seq.frames[:, pole].shape))
    strain = np.abs(edge_ratios(seq) - 1.0)
    assert strain.max() < 0.10
    step = np.linalg.norm(np.diff(seq.frames, axis=0), axis=-1)
    assert step.max() < 0.5  # metres per frame (0.04 s): no blow-up
    kinetic = (step**2).sum(axis=1)
    assert kinetic.max() < 20 * np.median(kinetic) + 1e-3
    size = np.ptp(seq.rest, axis=0).max()
    assert np.linalg.norm(seq.frames - seq.rest, axis=-1).max() > 0.2 * size
    assert np.ptp(seq.frames[:, :, 1], axis=0).max() > 0.1 * size  # it swings out of its plane


def test_flag_noise_scales_and_leaves_rest_clean():
    kw = dict(n_verts=300, n_frames=8, seed=4)
    clean, a, b = data_gen.flag(**kw), data_gen.flag(noise=0.05, **kw), data_gen.flag(noise=0.1, **kw)
    assert np.array_equal(clean.rest, a.rest) and np.array_equal(clean.rest, b.rest)
    e = edges(clean.faces)
    mean_edge = np.linalg.norm(clean.rest[e[:, 0]] - clean.rest[e[:, 1]], axis=1).mean()
    na, nb = a.frames - clean.frames, b.frames - clean.frames
    assert abs(na.std() / (0.05 * mean_edge) - 1) < 0.05
    np.testing.assert_allclose(nb, 2 * na, rtol=1e-9, atol=1e-12)


# --- bumps --------------------------------------------------------------------------------------------

def test_bumps_move_radially_by_small_amounts(fast):
    seq = fast["bumps"]
    np.testing.assert_allclose(np.linalg.norm(seq.rest, axis=1), 1.0, atol=1e-12)
    disp = seq.frames - seq.rest
    np.testing.assert_allclose(np.cross(seq.rest, disp), 0.0, atol=1e-12)
    radial = (disp * seq.rest).sum(-1)
    assert 0.05 < np.abs(radial).max() <= 0.15
    assert (radial > 0.02).any() and (radial < -0.02).any()  # bumps and dents
    # Independent amplitudes: per-part mean displacement varies differently across frames.
    per_part = np.array([radial[:, m].mean(axis=1) for m in seq.parts.values()])
    assert np.abs(np.corrcoef(per_part)[np.triu_indices(len(per_part), 1)]).max() < 0.9
