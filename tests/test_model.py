"""meshae.model: a trained Model's codes and shapes (encoded and fitted), and its file (save, load, damaged or
foreign files)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerance import sum_error

import data_gen
from meshae import MeshError, acap, metrics
from meshae import train as tr
from meshae.model import FIT_PRIOR, Model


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


def _rms(a, b):
    """RMS vertex distance of two shapes (V, 3) with their translations removed (the fit eliminates it)."""
    d = (a - a.mean(axis=0)) - (b - b.mean(axis=0))
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))


def _prior_term(model, z, prior=FIT_PRIOR):
    """The fit's pull towards the training codes at z, as Model.fit_codes weighs it: relative to the squared size,
    scaled by the codes' overall spread (the RMS of their standard deviations)."""
    codes = model.train_codes
    u = (z - codes.mean(axis=0)) / np.sqrt(np.mean(codes.std(axis=0) ** 2))
    size2 = np.mean(np.sum((model.rest - model.rest.mean(axis=0)) ** 2, axis=1))
    return prior * size2 * np.mean(u * u)


def test_fit_codes_reproduces_a_shape_decoded_from_known_codes(trained):
    """A shape decoded from a code off the training codes, moved anywhere, is found again from the training
    codes' mean. Bound: the fit minimises D(z) + P(z) (D the mean squared vertex distance, P the prior term), so
    where it ends D <= D(z_true) + P(z_true) = P(z_true), up to the float32 rounding of the positions it compares
    (3 V entries of size at most max |x|, each rounded: sum_error)."""
    codes = trained.train_codes
    z_true = codes[5] + 0.5 * codes.std(axis=0)
    target = trained.decode(z_true)[0]
    moved = target + [0.3, -0.1, 0.2]                                    # the translation is free
    Z = trained.fit_codes(moved, start="mean")
    assert Z.shape == (1, trained.n_components)
    rounding = sum_error(3 * trained.n_verts, np.abs(target).max())
    assert _rms(trained.decode(Z)[0], target) <= np.sqrt(_prior_term(trained, z_true)) + 2 * rounding
    start = trained.decode(codes.mean(axis=0))[0]
    assert _rms(start, target) > 10 * np.sqrt(_prior_term(trained, z_true))   # so the bound says something


def test_fit_codes_starts_from_the_encoder_and_never_ends_farther(trained, bar):
    """From the encoder's code (the default start) the fit keeps the lowest objective it met, so its shape is at
    least as close as the encoder's, up to the prior terms at the two codes and the float32 rounding; on a shape
    the model did not see and cannot encode well it is closer."""
    unseen = data_gen.twisting_bar(n_verts=150, n_frames=11, seed=1).frames[[4, 9]]
    encoded = trained.encode(unseen)
    fitted = trained.fit_codes(unseen)
    rounding = sum_error(3 * trained.n_verts, np.abs(unseen).max())
    for shape, z_enc, z_fit, pos_enc, pos_fit in zip(unseen, encoded, fitted, trained.decode(encoded),
                                                     trained.decode(fitted)):
        bound = _rms(pos_enc, shape) ** 2 + _prior_term(trained, z_enc) - _prior_term(trained, z_fit)
        assert _rms(pos_fit, shape) <= np.sqrt(max(bound, 0.0)) + 2 * rounding
    assert metrics.e_rms(unseen, trained.decode(fitted)) < metrics.e_rms(unseen, trained.decode(encoded))


def test_refine_is_the_encoders_code_then_that_many_fit_steps(trained, bar):
    """reconstruct(frames, refine=k) decodes fit_codes(frames, steps=k), which starts at the encoder's code;
    refine=0 is the encoder alone; a model fitted with refine=k reconstructs so by default, and says so."""
    frames = bar.frames[:3]
    np.testing.assert_array_equal(trained.reconstruct(frames, refine=0), trained.decode(trained.encode(frames)))
    np.testing.assert_array_equal(trained.reconstruct(frames, refine=2),
                                  trained.decode(trained.fit_codes(frames, steps=2)))
    refined = tr.fit(bar, n_components=4, steps=30, progress=False, refine=2)
    assert refined.settings["refine"] == 2
    np.testing.assert_array_equal(refined.params["C"], trained.params["C"])     # no trained number changes
    np.testing.assert_array_equal(refined.reconstruct(frames), trained.reconstruct(frames, refine=2))
    with pytest.raises(ValueError, match="refine"):
        trained.reconstruct(frames, refine=-1)
    with pytest.raises(ValueError, match="refine"):
        tr.fit(bar, n_components=4, steps=1, progress=False, refine=1.5)


def test_fit_codes_refuses_bad_input(trained):
    with pytest.raises(MeshError, match=f"fit_codes: frames must be \\(N, {trained.n_verts}, 3\\)"):
        trained.fit_codes(np.zeros((2, trained.n_verts + 1, 3)))
    with pytest.raises(MeshError, match="non-finite"):
        trained.fit_codes(np.full((trained.n_verts, 3), np.nan))
    with pytest.raises(ValueError, match="start must be one of"):
        trained.fit_codes(trained.rest, start="zero")
    with pytest.raises(ValueError, match="steps must be an integer >= 1"):
        trained.fit_codes(trained.rest, steps=0)
    with pytest.raises(ValueError, match="prior must be >= 0"):
        trained.fit_codes(trained.rest, prior=-1.0)
    untrained = Model(trained.rest, trained.faces, trained.scaler, trained.params, trained.settings)
    with pytest.raises(MeshError, match="no training codes"):
        untrained.fit_codes(trained.rest)
