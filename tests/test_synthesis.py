"""meshae.synthesis: Eq. 9 entry by entry, its end points (w = 0: the reference's decode, w = 1: the
representative shape), several components in one code, and bad weights."""

from __future__ import annotations

import numpy as np
import pytest

import data_gen
import meshae
from meshae import analysis, synthesis


@pytest.fixture(scope="module")
def trained():
    bar = data_gen.twisting_bar(n_verts=200, n_frames=10)
    model = meshae.fit(bar, n_components=4, steps=200, progress=False)
    codes = model.encode(bar.frames)
    return model, codes, analysis.components(model, codes=codes)


def test_eq9_entry_by_entry(trained):
    model, codes, comps = trained
    by = {c.index: c for c in comps}
    z_r = codes[0]
    weights = {1: 0.5, 3: -1.25}
    z = synthesis.synthesis_code(comps, weights)
    expected = z_r.copy()
    for i, w in weights.items():
        expected[i] = z_r[i] + (by[i].latent[i] - z_r[i]) * w
    np.testing.assert_array_equal(z, expected)
    assert (z[[0, 2]] == z_r[[0, 2]]).all()


def test_end_points_are_the_reference_and_the_representative(trained):
    model, codes, comps = trained
    ref = synthesis.synthesize(model, {}, components=comps)
    np.testing.assert_array_equal(ref.latent, codes[0])
    np.testing.assert_allclose(ref.positions, model.decode(codes[0])[0], rtol=0, atol=1e-12)
    for c in comps:
        s = synthesis.synthesize(model, {c.index: 1.0}, components=comps)
        np.testing.assert_array_equal(s.latent, c.latent)
        # components() decodes its K codes in one float32 batch: equal to a single decode up to float32 rounding
        np.testing.assert_allclose(s.positions, c.positions, rtol=0, atol=1e-6)
        np.testing.assert_allclose(s.features, model.decode_features(c.latent)[0], rtol=0, atol=1e-12)


def test_the_code_is_affine_in_the_weights_and_components_combine(trained):
    model, codes, comps = trained
    a, b = comps[0].index, comps[1].index
    z = {w: synthesis.synthesis_code(comps, {a: w}) for w in (0.0, 0.5, 1.0, 1.5)}
    np.testing.assert_allclose(z[0.5], (z[0.0] + z[1.0]) / 2, rtol=1e-15)
    np.testing.assert_allclose(z[1.5] - z[1.0], z[1.0] - z[0.5], rtol=1e-12)
    both = synthesis.synthesis_code(comps, {a: 1.0, b: 1.0})
    expected = codes[0].copy()
    expected[a], expected[b] = comps[0].latent[a], comps[1].latent[b]
    np.testing.assert_array_equal(both, expected)   # Fig. 1: one code holds both components


def test_computes_components_itself_when_not_given(trained):
    model, codes, comps = trained
    here = synthesis.synthesize(model, {2: 0.7}, codes=codes)
    given = synthesis.synthesize(model, {2: 0.7}, components=comps)
    np.testing.assert_array_equal(here.latent, given.latent)
    np.testing.assert_array_equal(here.positions, given.positions)
    other = synthesis.synthesize(model, {2: 0.7}, codes=codes, reference=3)
    assert other.latent[0] == codes[3, 0]
    assert here.weights == {2: 0.7} and here.positions.shape == (model.n_verts, 3)


@pytest.mark.parametrize("weights, match", [({4: 1.0}, "no component 4"), ({-1: 1.0}, "no component -1"),
                                            ({"1": 1.0}, "no component"), ({1: float("nan")}, "finite"),
                                            ({1: "big"}, "finite"), ([(1, 1.0)], "dict")])
def test_bad_weights(trained, weights, match):
    model, codes, comps = trained
    with pytest.raises(ValueError, match=match):
        synthesis.synthesize(model, weights, components=comps)
    with pytest.raises(ValueError, match=match):
        synthesis.synthesize(model, weights, codes=codes)


def test_components_of_two_references_and_codes_beyond_float32_are_refused(trained):
    model, codes, comps = trained
    others = analysis.components(model, codes=codes, reference=3)
    with pytest.raises(ValueError, match="different reference shapes"):
        synthesis.synthesis_code(comps[:2] + others[2:], {comps[0].index: 1.0})
    c = comps[0]
    step = c.latent[c.index] - c.reference_latent[c.index]
    huge = 1e39 / abs(step)                 # finite in float64, beyond float32's 3.4e38 once in the code
    with pytest.raises(ValueError, match=f"weight of component {c.index} .* beyond what the network can decode"):
        synthesis.synthesis_code(comps, {c.index: huge})
    assert np.isfinite(synthesis.synthesis_code(comps, {c.index: 1e30 / abs(step)})).all()


def test_a_subset_of_components_names_what_is_there(trained):
    model, _, comps = trained
    with pytest.raises(ValueError, match="among the given components"):
        synthesis.synthesis_code(comps[:2], {comps[3].index: 1.0})
