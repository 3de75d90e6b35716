"""meshae.acap on the course's data_gen datasets (fast sizes): roundtrip accuracy and continuity."""

from __future__ import annotations

import numpy as np
import pytest

from meshae import acap

data_gen = pytest.importorskip("data_gen")
DATASETS = getattr(data_gen, "DATASETS", ())


def _rms_over_diag(P, seq):
    ref = seq.frames - seq.frames.mean(1, keepdims=True) + seq.rest.mean(0)
    return np.sqrt(np.mean(np.sum((P - ref) ** 2, -1))) / np.linalg.norm(seq.rest.max(0) - seq.rest.min(0))


@pytest.mark.skipif(not hasattr(data_gen, "dataset"), reason="data_gen.dataset not available yet")
@pytest.mark.parametrize("name", DATASETS)
def test_feature_roundtrip_of_every_dataset(name):
    seq = data_gen.dataset(name, n_frames=8)
    feats = acap.features(seq.rest, seq.frames, seq.faces)
    assert feats.shape == (seq.n_frames, seq.n_verts, 9) and np.isfinite(feats).all()
    P = acap.reconstruct(seq.rest, seq.faces, feats)
    # measured at full sizes (all frames): twisting_bar 0.009%, articulated 0.034%, flag 0.011%, bumps 0.026%
    assert _rms_over_diag(P, seq) < 0.002
    np.testing.assert_allclose(P.mean(1), np.broadcast_to(seq.rest.mean(0), (seq.n_frames, 3)), atol=1e-10)


@pytest.mark.skipif(not hasattr(data_gen, "twisting_bar"), reason="data_gen.twisting_bar not available yet")
@pytest.mark.parametrize("where", ["clamped_end", "free_end"])
def test_twisting_bar_features_are_continuous_to_300_degrees(where):
    seq = data_gen.dataset("twisting_bar")
    x = seq.rest[:, 0]
    root = int(np.argmin(x)) if where == "clamped_end" else int(np.argmax(x))
    feats = acap.features(seq.rest, seq.frames, seq.faces, root=root)
    per_frame_twist = np.deg2rad(300.0) / (seq.n_frames - 1)
    # no representative switch (about 2 pi): every vertex moves by at most a few times the twist per frame
    assert acap.frame_jumps(feats).max() < 3 * per_frame_twist + 0.05
    angle = np.linalg.norm(feats[-1, :, :3], axis=1)
    assert np.degrees(angle.max()) > 280.0
