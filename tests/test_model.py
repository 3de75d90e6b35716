"""meshae.model: a trained Model's codes and shapes, and its file (save, load, damaged or foreign files)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import data_gen
from meshae import MeshError, acap
from meshae import train as tr
from meshae.model import Model


def jax_params(model):
    return jax.tree_util.tree_map(jnp.asarray, model.params)


@pytest.fixture(scope="module")
def bar():
    return data_gen.twisting_bar(n_verts=150, n_frames=8)


@pytest.fixture(scope="module")
def trained(bar):
    return tr.fit(bar, n_components=4, steps=30, progress=False)


def test_frames_of_another_mesh_are_refused(trained):
    with pytest.raises(MeshError, match=f"\\(N, {trained.n_verts}, 3\\)"):
        trained.encode(np.zeros((2, trained.n_verts + 1, 3)))
    with pytest.raises(ValueError, match="K = 4"):
        trained.decode(np.zeros((2, 5)))


def test_save_load_roundtrip(trained, bar, tmp_path):
    path = trained.save(tmp_path / "model")
    assert path.name == "model.npz"
    with pytest.raises(FileExistsError):
        trained.save(path)
    loaded = Model.load(path, reference=bar)
    for a, b in zip(jax.tree_util.tree_leaves(loaded.params), jax.tree_util.tree_leaves(trained.params)):
        assert np.array_equal(a, b)
    assert loaded.settings == trained.settings and loaded.scaler == trained.scaler
    assert np.array_equal(loaded.history["omega"], trained.history["omega"])
    assert np.array_equal(loaded.encode(bar.frames[:3]), trained.encode(bar.frames[:3]))
    assert np.array_equal(loaded.decode(np.ones((1, 4))), trained.decode(np.ones((1, 4))))
    assert np.array_equal(loaded.train_codes, trained.train_codes)
    assert np.array_equal(loaded.train_codes, loaded.encode(bar.frames))     # the training shapes' codes


def test_truncated_or_foreign_model_files_are_refused(trained, bar, tmp_path):
    path = trained.save(tmp_path / "m.npz")
    data = path.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(MeshError, match="cut.npz.*truncated"):
        Model.load(cut)
    other = data_gen.twisting_bar(n_verts=200, n_frames=3)
    with pytest.raises(MeshError, match="another mesh"):
        Model.load(path, reference=other)
    moved = (bar.rest + 0.1, bar.faces)
    with pytest.raises(MeshError, match="another rest shape"):
        Model.load(path, reference=moved)
    flipped = bar.faces.copy()
    flipped[0] = flipped[0, ::-1]                    # the same sizes, one face the other way round
    with pytest.raises(MeshError, match="same sizes but different faces"):
        Model.load(path, reference=(bar.rest, flipped))
    with np.load(path) as f:
        arrays = dict(f)
    arrays["faces"] = arrays["faces"].copy()
    arrays["faces"][0, 0] = bar.n_verts              # one past the last vertex
    np.savez(tmp_path / "bad_faces.npz", **arrays)
    with pytest.raises(MeshError, match="faces index vertices outside"):
        Model.load(tmp_path / "bad_faces.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(MeshError, match="not a meshae model file"):
        Model.load(tmp_path / "plain.npz")
    with pytest.raises(MeshError, match="no such"):
        Model.load(tmp_path / "missing.npz")


def test_decode_goes_through_the_scaler_and_acap(trained, bar):
    Z = trained.encode(bar.frames[:2])
    feats = trained.decode_features(Z)
    assert feats.shape == (2, bar.n_verts, 9)
    pos = trained.decode(Z)
    np.testing.assert_allclose(pos, acap.reconstruct(bar.rest, bar.faces, feats), atol=1e-10)
    np.testing.assert_allclose(trained.reconstruct(bar.frames[:2]), pos, atol=1e-12)
    assert trained.solver() is trained.solver()            # factored once
