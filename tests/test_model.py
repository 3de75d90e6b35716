"""meshae.model: the network against a dense numpy reference, the loss of Eq. 8 term by term, training that
is reproducible (same seed, resumed checkpoints: bitwise), divergence and bad input, files, and quality."""

from __future__ import annotations

import itertools
import json
import os
import platform
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import data_gen
import meshae
from meshae import MeshError, acap, baselines, conv, geodesic, metrics, sparsity
from meshae import model as mm


@pytest.fixture(scope="module")
def bar():
    return data_gen.twisting_bar(n_verts=150, n_frames=8)


@pytest.fixture(scope="module")
def trained(bar):
    return mm.fit(bar, n_components=4, steps=30, progress=False)


def dense_mean(faces, n_verts):
    """The 1-ring mean matrix M = D^-1 A by a loop over faces (independent of meshae.mesh/conv)."""
    rings = [set() for _ in range(n_verts)]
    for f in faces:
        for u in f:
            rings[u].update(int(v) for v in f if v != u)
    m = np.zeros((n_verts, n_verts))
    for i, ring in enumerate(rings):
        m[i, sorted(ring)] = 1.0 / len(ring)
    return m


def reference_network(params, M, X):
    """Eqs. 1-3 in float64 numpy with a dense M: returns (Z, X_hat)."""
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    x = np.asarray(X, np.float64)
    layers = p["conv"]
    for depth, layer in enumerate(layers):
        y = x @ layer["w_point"].T + np.einsum("ij,bjc->bic", M, x) @ layer["w_neighbour"].T + layer["b"]
        x = y if (len(layers) >= 2 and depth == len(layers) - 1) else np.tanh(y)
    f = x.reshape(len(x), -1)
    Z = f @ p["C"].T
    y = (Z @ p["C"]).reshape(x.shape)
    for layer, b in reversed(list(zip(layers, p["dec_b"]))):
        y = np.tanh(y @ layer["w_point"] + np.einsum("ij,bjc->bic", M, y) @ layer["w_neighbour"] + b)
    return Z, y


def scaled_features(seq):
    feats = acap.features(seq.rest, seq.frames, seq.faces)
    return np.asarray(acap.FeatureScaler().fit(feats).transform(feats), np.float32)


# --- splits ---------------------------------------------------------------------------------------------------

def test_split_every_is_the_papers_split():
    train, test = mm.split_every(25, 10)
    assert train.tolist() == [0, 10, 20]
    assert np.array_equal(np.sort(np.r_[train, test]), np.arange(25)) and not set(train) & set(test)
    assert mm.split_every(7, 3, offset=1)[0].tolist() == [1, 4]
    with pytest.raises(ValueError):
        mm.split_every(10, 0)


def test_split_random_is_seeded_and_a_partition():
    a, b = mm.split_random(71, 36, seed=3)
    assert len(a) == 36 and len(b) == 35 and np.array_equal(np.sort(np.r_[a, b]), np.arange(71))
    assert np.array_equal(a, mm.split_random(71, 36, seed=3)[0])
    assert not np.array_equal(a, mm.split_random(71, 36, seed=4)[0])
    with pytest.raises(ValueError):
        mm.split_random(5, 6)
    assert mm.split_random(5, 5)[0].tolist() == [0, 1, 2, 3, 4] and not len(mm.split_random(5, 5)[1])
    drawn = np.concatenate([mm.split_random(6, 2, seed=s)[0] for s in range(40)])
    assert set(drawn.tolist()) == set(range(6))                 # every frame, the last one included, can be drawn


# --- the network and the loss ---------------------------------------------------------------------------------

@pytest.mark.parametrize("layers", [1, 2])
def test_network_matches_dense_reference(bar, layers):
    X = scaled_features(bar)
    params = mm.init_params(jax.random.PRNGKey(1), bar.n_verts, 5, layers, std=0.3)
    params["dec_b"] = [jnp.linspace(-0.2, 0.3, 9) * (d + 1) for d in range(layers)]
    params["conv"][0]["b"] = jnp.linspace(0.1, -0.1, 9)
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    Z_ref, X_ref = reference_network(params, dense_mean(bar.faces, bar.n_verts), X)
    Z = mm.encode_scaled(params, op, X)
    np.testing.assert_allclose(Z, Z_ref, rtol=2e-5, atol=2e-5 * np.abs(Z_ref).max())
    np.testing.assert_allclose(mm.decode_scaled(params, op, jnp.asarray(Z_ref, jnp.float32)), X_ref, atol=2e-5)


@pytest.mark.parametrize("layers", [1, 3])
def test_training_order_gives_the_same_loss_and_gradient(bar, layers):
    """training_terms (the input's mean precomputed, the decoder's first layer applied to C) equals loss_terms."""
    X = jnp.asarray(scaled_features(bar))
    params = mm.init_params(jax.random.PRNGKey(3), bar.n_verts, 4, layers, std=0.3)
    params["dec_b"] = [jnp.full(9, 0.1 * (d + 1)) for d in range(layers)]
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    lam = jnp.asarray(np.clip((geodesic.distances(bar.rest, bar.faces) - 0.2) / 0.2, 0, 1))
    XX = mm.stacked_input(op, X)
    plain = mm.loss_terms(params, op, lam, X, theta=0.5)
    fast = mm.training_terms(params, op, lam, X, XX, theta=0.5)
    for k in mm.LOSS_TERMS:
        np.testing.assert_allclose(float(fast[k]), float(plain[k]), rtol=2e-5)
    g_plain = jax.grad(lambda p: mm.loss_terms(p, op, lam, X, theta=0.5)["total"])(params)
    g_fast = jax.grad(lambda p: mm.training_terms(p, op, lam, X, XX, theta=0.5)["total"])(params)
    for a, b in zip(jax.tree_util.tree_leaves(g_fast), jax.tree_util.tree_leaves(g_plain)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * float(jnp.abs(b).max()))


def test_pca_init_is_the_linear_solution(bar):
    """init="pca" starts where the network outputs tanh(P_K X), P_K the projector onto the K leading uncentred
    principal directions of the scaled training features (independent numpy SVD, dense network reference)."""
    X = scaled_features(bar)
    n, K, a = len(X), 3, mm.PCA_INIT_SLOPE
    params = mm.init_params_pca(jax.random.PRNGKey(0), X, K)
    _, X_hat = reference_network(params, dense_mean(bar.faces, bar.n_verts), X)
    F = np.tanh(a * np.asarray(X, np.float64)).reshape(n, -1)
    vt = np.linalg.svd(F, full_matrices=False)[2][:K]
    # exactly (float32 rounding only): the decoder's pre-activation is P_K F / a
    np.testing.assert_allclose(X_hat.reshape(n, -1), np.tanh(F @ vt.T @ vt / a), atol=2e-6)
    # and F / a = X to tanh's cubic term, (0.95 a)^2 / 3 relative: the network is PCA of X, squashed once
    A = np.asarray(X, np.float64).reshape(n, -1)
    vx = np.linalg.svd(A, full_matrices=False)[2][:K]
    pca = np.tanh(A @ vx.T @ vx)
    bound = 0.95 * (0.95 * a) ** 2 / 3
    assert np.abs(X_hat.reshape(n, -1) - pca).max() < bound
    assert np.abs(X_hat.reshape(n, -1) - np.tanh(A)).max() > 10 * bound     # K = 3 < N: the projection bites
    # more components than shapes: the first N rows are the basis (over a), the rest drawn like init_params
    many = np.asarray(mm.init_params_pca(jax.random.PRNGKey(0), X, n + 4, std=0.02)["C"], np.float64)
    np.testing.assert_allclose(many[:n] @ many[:n].T, np.eye(n) / a ** 2, atol=1e-3)
    assert 0.01 < many[n:].std() < 0.03


def test_last_encoder_layer_is_linear_only_with_two_layers(bar):
    """A wrong activation rule changes the codes: tanh bounds |f| by 1, a linear last layer does not."""
    X = 3.0 * scaled_features(bar)
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    for layers, bounded in [(1, True), (2, False)]:
        params = mm.init_params(jax.random.PRNGKey(0), bar.n_verts, 2, layers, std=2.0)
        params["C"] = jnp.eye(2, 9 * bar.n_verts)          # z = the first two entries of f
        Z = np.asarray(mm.encode_scaled(params, op, X))
        assert (np.abs(Z).max() <= 1.0) == bounded


def test_loss_terms_are_eq8(bar):
    X = scaled_features(bar)
    params = mm.init_params(jax.random.PRNGKey(2), bar.n_verts, 3, 1, std=0.3)
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    d = geodesic.distances(bar.rest, bar.faces)
    lam = np.clip((d.astype(np.float64) - 0.2) / 0.2, 0, 1)                  # Eq. 5
    Z, X_hat = reference_network(params, dense_mean(bar.faces, bar.n_verts), X)
    rec = np.sum((X_hat - X) ** 2) / len(X)
    Cs = np.asarray(params["C"], np.float64).reshape(3, bar.n_verts, 9)
    norms = np.linalg.norm(Cs, axis=2)
    centres = norms.argmax(axis=1)                                           # Eq. 6
    om = np.mean([lam[:, c] @ n for c, n in zip(centres, norms)])            # Eq. 4
    zp = np.mean(np.maximum(np.abs(Z).max(axis=0) - 0.25, 0))                # hinge, theta = 0.25 so it bites
    assert zp > 0
    terms = mm.loss_terms(params, op, jnp.asarray(lam, jnp.float32), X, theta=0.25, lambda1=0.3, lambda2=0.7)
    np.testing.assert_allclose(float(terms["reconstruction"]), rec, rtol=1e-5)
    np.testing.assert_allclose(float(terms["omega"]), om, rtol=1e-5)
    np.testing.assert_allclose(float(terms["z_penalty"]), zp, rtol=1e-4)
    np.testing.assert_allclose(float(terms["total"]), rec + 0.3 * om + 0.7 * zp, rtol=1e-5)


# --- training ---------------------------------------------------------------------------------------------------

def test_training_lowers_the_loss_and_records_every_term(trained):
    h = trained.history
    assert set(h) == set(mm.LOSS_TERMS) and all(len(v) == 30 for v in h.values())
    np.testing.assert_allclose(h["total"], h["reconstruction"] + 0.5 * h["omega"] + 0.5 * h["z_penalty"],
                               rtol=1e-5)
    assert h["total"][-1] < 0.5 * h["total"][0]
    assert trained.components.shape == (4, trained.n_verts, 9)
    assert set(trained.timings) == {"features", "geodesics", "compile", "training"}
    assert trained.train_codes.shape == (8, 4)
    assert all(t >= 0 for t in trained.timings.values())


def test_fit_takes_a_tuple_and_precomputed_inputs(bar, trained):
    feats = acap.features(bar.rest, bar.frames, bar.faces)
    d = geodesic.distances(bar.rest, bar.faces)
    again = mm.fit((bar.rest, bar.frames, bar.faces), n_components=4, steps=30, progress=False,
                   features=feats, distances=d)
    for a, b in zip(jax.tree_util.tree_leaves(again.params), jax.tree_util.tree_leaves(trained.params)):
        assert np.array_equal(a, b)


def test_same_seed_same_model_other_seed_other_model(bar, trained):
    same = mm.fit(bar, n_components=4, steps=30, progress=False)
    other = mm.fit(bar, n_components=4, steps=30, progress=False, seed=1)
    assert np.array_equal(same.params["C"], trained.params["C"])
    assert np.array_equal(same.history["total"], trained.history["total"])
    assert not np.array_equal(other.params["C"], trained.params["C"])


@pytest.mark.parametrize("batch_size, optimizer, init", [(None, "adam", "normal"), (5, "adam", "normal"),
                                                         (None, "lbfgs", "normal"), (None, "adam", "pca")])
def test_resume_reproduces_the_uninterrupted_run_bitwise(bar, tmp_path, batch_size, optimizer, init):
    kw = dict(n_components=3, progress=False, checkpoint_every=4, batch_size=batch_size, optimizer=optimizer,
              init=init)
    full = mm.fit(bar, steps=10, checkpoint_dir=tmp_path / "a", **kw)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == \
        ["step_000004.npz", "step_000008.npz", "step_000010.npz"]
    # an interrupted run: the first 4 steps only, then resumed from its checkpoint
    mm.fit(bar, steps=4, checkpoint_dir=tmp_path / "b", **kw)
    resumed = mm.fit(bar, steps=10, checkpoint_dir=tmp_path / "b", resume=tmp_path / "b" / "step_000004.npz", **kw)
    for a, b in zip(jax.tree_util.tree_leaves(full.params), jax.tree_util.tree_leaves(resumed.params)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    for k in mm.LOSS_TERMS:
        assert np.array_equal(full.history[k], resumed.history[k])
    # a checkpoint is a model file too
    at8 = meshae.model.Model.load(tmp_path / "a" / "step_000008.npz")
    assert len(at8.history["total"]) == 8 and np.array_equal(at8.history["total"], full.history["total"][:8])


def _interrupt_at(monkeypatch, where: str, call: int):
    """Make fit's ``call``-th training step be interrupted (KeyboardInterrupt), either as the step starts
    ("step") or after it returned and its loss was recorded ("after")."""
    calls = itertools.count(1)

    def maybe_interrupt():
        if next(calls) == call:
            raise KeyboardInterrupt

    if where == "step":
        make = mm.make_step

        def make_step(optimizer, hyper):
            inner = make(optimizer, hyper)
            return lambda *args: (maybe_interrupt(), inner(*args))[1]

        monkeypatch.setattr(mm, "make_step", make_step)
    else:
        check = mm._check_finite_loss
        monkeypatch.setattr(mm, "_check_finite_loss", lambda *args: (check(*args), maybe_interrupt()))


@pytest.mark.parametrize("where", ["step", "after"])
def test_an_interrupt_saves_the_steps_done_and_resuming_is_bitwise_the_uninterrupted_run(bar, tmp_path,
                                                                                         monkeypatch, where):
    """Ctrl-C during step 7 (as it starts, or after its loss was recorded but before its result was kept): a
    checkpoint of the 6 steps done is written, the exception names it, and resuming from it gives bitwise the
    run that was never interrupted. keep_checkpoints=1 leaves only the latest of the run's own files."""
    kw = dict(n_components=3, progress=False, checkpoint_every=4)
    full = mm.fit(bar, steps=10, **kw)
    with monkeypatch.context() as m:
        _interrupt_at(m, where, 7)
        with pytest.raises(mm.TrainingInterrupted) as caught:
            mm.fit(bar, steps=10, checkpoint_dir=tmp_path, keep_checkpoints=1, **kw)
    assert isinstance(caught.value, KeyboardInterrupt) and caught.value.step == 6
    assert caught.value.checkpoint == tmp_path / "step_000006.npz"
    assert "after 6 steps" in str(caught.value) and "step_000006.npz" in str(caught.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_000006.npz"]      # step 4's was dropped
    resumed = mm.fit(bar, steps=10, checkpoint_dir=tmp_path, keep_checkpoints=1, resume=caught.value.checkpoint,
                     **kw)
    for a, b in zip(jax.tree_util.tree_leaves(full.params), jax.tree_util.tree_leaves(resumed.params)):
        assert np.array_equal(a, b)
    for k in mm.LOSS_TERMS:
        assert np.array_equal(full.history[k], resumed.history[k])
    # the file it resumed from is not this run's to remove; the run's own older checkpoint (step 8) is
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_000006.npz", "step_000010.npz"]


def test_an_interrupt_without_a_checkpoint_folder_says_nothing_was_saved(bar, tmp_path, monkeypatch):
    kw = dict(n_components=3, progress=False)
    with monkeypatch.context() as m:
        _interrupt_at(m, "step", 3)
        with pytest.raises(mm.TrainingInterrupted, match=r"after 2 steps \(not saved: fit was given no "
                           r"checkpoint_dir\)") as caught:
            mm.fit(bar, steps=5, **kw)
    assert caught.value.checkpoint is None
    mm.fit(bar, steps=4, checkpoint_dir=tmp_path, checkpoint_every=4, **kw)
    with monkeypatch.context() as m:   # interrupted before a step of its own: the file it resumed from holds all
        _interrupt_at(m, "step", 1)
        with pytest.raises(mm.TrainingInterrupted) as caught:
            mm.fit(bar, steps=8, checkpoint_dir=tmp_path, resume=tmp_path, **kw)
    assert caught.value.step == 4 and caught.value.checkpoint == tmp_path / "step_000004.npz"
    with pytest.raises(ValueError, match="keep_checkpoints must be an integer >= 1"):
        mm.fit(bar, steps=2, checkpoint_dir=tmp_path / "new", keep_checkpoints=0, **kw)


def test_a_checkpoint_resumes_only_its_own_data_and_settings(bar, tmp_path):
    """The fingerprint covers every training frame (not only the first), the settings every option that shapes
    the run; the latest checkpoint is the one with the most steps; the final codes are the final parameters'."""
    kw = dict(n_components=3, progress=False, checkpoint_every=2)
    plain = mm.fit(bar, steps=4, **kw)
    with_checkpoints = mm.fit(bar, steps=4, checkpoint_dir=tmp_path, **kw)
    assert np.array_equal(with_checkpoints.train_codes, plain.train_codes)
    assert mm.latest_checkpoint(tmp_path) == tmp_path / "step_000004.npz"
    # frames 2 and 3 swapped: the same features in another order, so the scaler and frame 0 are unchanged
    other = meshae.MeshSequence("bar", bar.faces, bar.rest, bar.frames[[0, 1, 3, 2, 4, 5, 6, 7]])
    with pytest.raises(MeshError, match="other training data"):
        mm.fit(other, steps=6, resume=tmp_path, **kw)
    with pytest.raises(ValueError, match=r"learning_rate=0\.001 \(now 0\.002\)"):
        mm.fit(bar, steps=6, resume=tmp_path, learning_rate=2e-3, **kw)
    resumed = mm.fit(bar, steps=6, resume=tmp_path, **kw)                # the folder: its latest checkpoint
    assert np.array_equal(resumed.history["total"][:4], plain.history["total"])


def test_decoded_spread_is_the_mean_deviation_across_shapes(trained, bar):
    X = scaled_features(bar)
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    params = trained._jax_params()
    X_hat = np.asarray(mm.decode_scaled(params, op, mm.encode_scaled(params, op, jnp.asarray(X))), np.float64)
    expected = X_hat.std(axis=0).mean() / X.astype(np.float64).std(axis=0).mean()     # over shapes, per entry
    assert mm.decoded_spread(params, op, X) == pytest.approx(expected, rel=1e-5)


def test_lbfgs_minimises_eq8_further_than_adam_in_as_many_steps(bar):
    """The opt-in optimiser minimises the same loss, never accepts a rise, and ends where its history says."""
    adam = mm.fit(bar, n_components=3, steps=150, progress=False)
    lbfgs = mm.fit(bar, n_components=3, steps=150, progress=False, optimizer="lbfgs")
    assert lbfgs.settings["optimizer"] == "lbfgs" and adam.settings["optimizer"] == "adam"
    history = lbfgs.history["total"]
    assert history[0] == adam.history["total"][0]  # the same initialisation and objective
    assert history[-1] < adam.history["total"][-1] / 4, (history[-1], adam.history["total"][-1])
    # a line search without decrease is refused, compared in the logged terms' own arithmetic: exactly monotone
    assert np.all(np.diff(history) <= 0)
    # every logged term is Eq. 8's at the parameters before the update, as with Adam; the final parameters' loss,
    # recomputed in the plain order (loss_terms, not the training order), is at most the last logged value up to
    # the rounding of the two orders: a sum of m = B V 9 non-negative float32 terms, each order within m eps of
    # the exact sum (recursive summation), and that sum dominates the K-term and 1-ring products inside it
    params = jax.tree_util.tree_map(jnp.asarray, lbfgs.params)
    X = jnp.asarray(lbfgs.scaler.transform(acap.features(bar.rest, bar.frames, bar.faces)), jnp.float32)
    lam = jnp.asarray(np.clip((geodesic.distances(bar.rest, bar.faces) - 0.2) / 0.2, 0, 1), jnp.float32)
    final = mm.loss_terms(params, conv.neighbour_mean_operator(bar.faces, bar.n_verts), lam, X)
    rtol = 2 * X.size * np.finfo(np.float32).eps
    assert float(final["total"]) <= history[-1] * (1 + rtol)


def test_lbfgs_refuses_mini_batches_and_unknown_optimizers_are_named(bar):
    with pytest.raises(ValueError, match="full batch"):
        mm.fit(bar, n_components=3, steps=2, progress=False, optimizer="lbfgs", batch_size=4)
    with pytest.raises(ValueError, match="optimizer must be one of"):
        mm.fit(bar, n_components=3, steps=2, progress=False, optimizer="sgd")


def test_unknown_init_and_pca_init_with_several_layers_are_refused(bar):
    with pytest.raises(ValueError, match="init must be one of"):
        mm.fit(bar, n_components=3, steps=2, progress=False, init="xavier")
    with pytest.raises(ValueError, match="layers=2"):
        mm.fit(bar, n_components=3, steps=2, progress=False, init="pca", layers=2)


def test_a_checkpoint_from_before_the_optimizer_and_init_settings_still_resumes(bar, tmp_path):
    kw = dict(n_components=3, progress=False, checkpoint_every=2)
    full = mm.fit(bar, steps=4, **kw)
    mm.fit(bar, steps=2, checkpoint_dir=tmp_path, **kw)
    path = tmp_path / "step_000002.npz"
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    settings = json.loads(str(arrays["settings"]))
    del settings["optimizer"], settings["init"]
    arrays["settings"] = np.array(json.dumps(settings))
    np.savez(path, **arrays)
    resumed = mm.fit(bar, steps=4, resume=path, checkpoint_dir=tmp_path, **kw)
    assert np.array_equal(resumed.params["C"], full.params["C"])
    with pytest.raises(ValueError, match="optimizer='adam' \\(now 'lbfgs'\\)"):
        mm.fit(bar, steps=4, resume=path, optimizer="lbfgs", **kw)


def test_checkpoints_never_overwrite_another_run(bar, tmp_path):
    mm.fit(bar, n_components=3, steps=2, progress=False, checkpoint_every=1, checkpoint_dir=tmp_path)
    with pytest.raises(FileExistsError, match="resume"):
        mm.fit(bar, n_components=3, steps=2, progress=False, checkpoint_every=1, checkpoint_dir=tmp_path)


def test_resume_refuses_a_checkpoint_of_other_data(bar, tmp_path):
    mm.fit(bar, n_components=3, steps=2, progress=False, checkpoint_every=1, checkpoint_dir=tmp_path)
    with pytest.raises(MeshError, match="other training data"):
        mm.fit(bar.subset(slice(0, 6)), n_components=3, steps=4, progress=False, resume=tmp_path)
    with pytest.raises(ValueError, match="n_components"):
        mm.fit(bar, n_components=4, steps=4, progress=False, resume=tmp_path)


def test_fit_trains_on_the_lambdas_it_is_given(bar):
    """Unequal weights, a hinge that bites: every recorded total is Eq. 8 with lambda1 on Omega, lambda2 on V(Z)."""
    model = mm.fit(bar, n_components=3, steps=5, lambda1=0.3, lambda2=0.7, theta=0.01, init_std=0.3, progress=False)
    h = model.history
    assert (h["z_penalty"] > 0).all() and not np.allclose(h["omega"], h["z_penalty"])
    np.testing.assert_allclose(h["total"], h["reconstruction"] + 0.3 * h["omega"] + 0.7 * h["z_penalty"], rtol=1e-6)


def test_mini_batches_are_drawn_afresh_every_step(bar):
    """With a learning rate too small to move the parameters, step s records the loss of its own batch: the
    rows np.random.default_rng([seed, s]) draws, evaluated at the initial parameters."""
    kw = dict(n_components=3, progress=False, init_std=0.3, seed=4)
    start = mm.fit(bar, steps=0, **kw)
    model = mm.fit(bar, steps=6, batch_size=3, learning_rate=1e-12, **kw)
    X = jnp.asarray(scaled_features(bar))
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    lam = sparsity.support_weights(jnp.asarray(geodesic.distances(bar.rest, bar.faces)))
    for s in range(6):
        rows = np.random.default_rng([4, s]).choice(bar.n_frames, 3, replace=False)
        expected = mm.loss_terms(start._jax_params(), op, lam, X[rows])["reconstruction"]
        np.testing.assert_allclose(model.history["reconstruction"][s], float(expected), rtol=1e-5)
    assert len(np.unique(model.history["reconstruction"])) == 6


def test_divergence_stops_with_the_step(bar):
    with pytest.raises(mm.DivergenceError, match=r"diverged at step \d+ of 20") as err:
        mm.fit(bar, n_components=3, steps=20, progress=False, learning_rate=1e30)
    assert 1 <= err.value.step <= 20


# --- bad input -------------------------------------------------------------------------------------------------

def test_a_collapsed_network_is_named_and_a_learning_one_is_not(bar, trained):
    """Two layers without the regularisers at lr 1e-2 saturate: every shape decodes alike (spread 0 measured),
    and fit warns; the 30-step fixture learned (spread ~0.2) and the fit below from the same data does not warn."""
    with pytest.warns(RuntimeWarning, match="decodes every training shape to the same features"):
        dead = mm.fit(bar, n_components=4, steps=300, layers=2, lambda1=0.0, lambda2=0.0, learning_rate=1e-2,
                      progress=False)
    X = jnp.asarray(scaled_features(bar))
    op = conv.neighbour_mean_operator(bar.faces, bar.n_verts)
    assert mm.decoded_spread(dead._jax_params(), op, X) < mm.COLLAPSE_SPREAD
    codes = dead.encode(bar.frames)
    np.testing.assert_allclose(dead.decode_features(codes), dead.decode_features(codes[:1]).repeat(len(codes), 0),
                               rtol=0, atol=1e-12)
    assert mm.decoded_spread(trained._jax_params(), op, X) > 0.05
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mm.fit(bar, n_components=4, steps=30, progress=False)


def test_a_training_frame_collapsed_to_a_point_warns(bar):
    frames = bar.frames.copy()
    frames[2] = 7.0
    seq = meshae.MeshSequence("bar", bar.faces, bar.rest, frames)
    with warnings.catch_warnings(record=True) as caught:   # said once: not again as a suspect frame
        warnings.simplefilter("always")
        mm.fit(seq, n_components=3, steps=1, progress=False)
    ours = [str(w.message) for w in caught if str(w.message).startswith("meshae.")]
    assert len(ours) == 1 and "1 training frame has every vertex at the same point (frames [2])" in ours[0], ours
    assert meshae.sequence.suspect_frames(bar.rest, frames, bar.faces) == {
        2: "at least half of its edges have length 0 (vertices merged, or the whole frame at one point?)"}
    assert meshae.sequence.collapsed_to_a_point(frames).tolist() == [m == 2 for m in range(len(frames))]
    assert not meshae.sequence.collapsed_to_a_point(bar.frames * 1e-12).any()   # small is not collapsed


def test_bad_arguments_are_refused(bar):
    with pytest.raises(ValueError, match="n_components"):
        mm.fit(bar, n_components=0, steps=1, progress=False)
    with pytest.raises(ValueError, match="at least 2 training shapes"):
        mm.fit(bar.subset([3]), n_components=2, steps=1, progress=False)
    with pytest.raises(ValueError, match="data must be"):
        mm.fit(bar.frames, n_components=2, steps=1, progress=False)


def test_nan_features_are_named(bar):
    feats = acap.features(bar.rest, bar.frames, bar.faces)
    feats[5, 17, 4] = np.nan
    with pytest.raises(MeshError, match="frame 5, vertex 17"):
        mm.fit(bar, n_components=2, steps=1, progress=False, features=feats)


def test_frames_of_another_mesh_are_refused(trained):
    with pytest.raises(MeshError, match=f"\\(N, {trained.n_verts}, 3\\)"):
        trained.encode(np.zeros((2, trained.n_verts + 1, 3)))
    with pytest.raises(ValueError, match="K = 4"):
        trained.decode(np.zeros((2, 5)))


# --- the model and its file -------------------------------------------------------------------------------------

def test_save_load_roundtrip(trained, bar, tmp_path):
    path = trained.save(tmp_path / "model")
    assert path.name == "model.npz"
    with pytest.raises(FileExistsError):
        trained.save(path)
    loaded = mm.Model.load(path, reference=bar)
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
        mm.Model.load(cut)
    other = data_gen.twisting_bar(n_verts=200, n_frames=3)
    with pytest.raises(MeshError, match="another mesh"):
        mm.Model.load(path, reference=other)
    moved = (bar.rest + 0.1, bar.faces)
    with pytest.raises(MeshError, match="another rest shape"):
        mm.Model.load(path, reference=moved)
    flipped = bar.faces.copy()
    flipped[0] = flipped[0, ::-1]                    # the same sizes, one face the other way round
    with pytest.raises(MeshError, match="same sizes but different faces"):
        mm.Model.load(path, reference=(bar.rest, flipped))
    with np.load(path) as f:
        arrays = dict(f)
    arrays["faces"] = arrays["faces"].copy()
    arrays["faces"][0, 0] = bar.n_verts              # one past the last vertex
    np.savez(tmp_path / "bad_faces.npz", **arrays)
    with pytest.raises(MeshError, match="faces index vertices outside"):
        mm.Model.load(tmp_path / "bad_faces.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(MeshError, match="not a meshae model file"):
        mm.Model.load(tmp_path / "plain.npz")
    with pytest.raises(MeshError, match="no such"):
        mm.Model.load(tmp_path / "missing.npz")


# --- the cache of fitted models -----------------------------------------------------------------------------

def _same_model(a: mm.Model, b: mm.Model, clocks: bool = True) -> bool:
    """Every array a model file holds is equal (with ``clocks=False``, but for the seconds training took)."""
    arrays_a, arrays_b = a.to_arrays(), b.to_arrays()
    keys = [k for k in arrays_a if clocks or k not in ("train_seconds", "timings")]
    return arrays_a.keys() == arrays_b.keys() and all(np.array_equal(arrays_a[k], arrays_b[k]) for k in keys)


def test_a_cached_fit_is_loaded_not_trained_and_is_bitwise_the_trained_model(bar, tmp_path, monkeypatch):
    first = mm.fit(bar, n_components=4, steps=30, progress=False, cache_dir=tmp_path)
    [stored] = tmp_path.glob("fit-*.npz")
    monkeypatch.setattr(mm, "make_step", lambda *a, **k: pytest.fail("a cached fit trained again"))
    again = mm.fit(bar, n_components=4, steps=30, progress=False, cache_dir=tmp_path,
                   features=acap.features(bar.rest, bar.frames, bar.faces))   # the same features, given
    assert _same_model(again, first) and again.train_seconds == first.train_seconds
    assert list(tmp_path.glob("fit-*.npz")) == [stored]


@pytest.mark.parametrize("change", ["frame", "rest", "seed", "steps", "distances", "code", "device"])
def test_a_cached_fit_is_not_loaded_for_other_data_settings_or_code(bar, tmp_path, monkeypatch, change):
    feats = acap.features(bar.rest, bar.frames, bar.faces)   # given to both fits, so only `change` differs
    mm.fit(bar, n_components=3, steps=5, progress=False, cache_dir=tmp_path, features=feats)
    seq, kw = bar, {}
    if change == "frame":
        frames = bar.frames.copy()
        frames[1, 0, 0] += 1e-9
        seq = meshae.MeshSequence(bar.name, bar.faces, bar.rest, frames)
        feats = acap.features(bar.rest, frames, bar.faces)
    elif change == "rest":   # the same features, but the decoded shapes would sit elsewhere
        seq = meshae.MeshSequence(bar.name, bar.faces, bar.rest + 1e-9, bar.frames)
    elif change == "seed":
        kw = {"seed": 1}
    elif change == "steps":
        kw = {"steps": 6}
    elif change == "distances":   # the same values fit would compute, but the caller's: keyed apart
        kw = {"distances": geodesic.distances(bar.rest, bar.faces)}
    elif change == "device":
        monkeypatch.setattr(mm, "_runtime", lambda: ["gpu", "another device", False, "None"])
    else:
        monkeypatch.setattr(mm, "_code_version", lambda: "another meshae")
    trained = []
    real_step = mm.make_step
    monkeypatch.setattr(mm, "make_step", lambda *a, **k: trained.append(1) or real_step(*a, **k))
    with warnings.catch_warnings():   # another key, not a cached model found wanting
        warnings.simplefilter("error")
        mm.fit(seq, **{"n_components": 3, "steps": 5, **kw}, progress=False, cache_dir=tmp_path, features=feats)
    assert trained and len(list(tmp_path.glob("fit-*.npz"))) == 2


def test_the_code_version_covers_meshaes_source_and_dependencies():
    version = mm._code_version()
    assert version == mm._code_version() and len(version) == 64
    mm._code_version.cache_clear()
    real = Path(mm.__file__).read_bytes
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(Path, "read_bytes", lambda self: real() if self.name != "acap.py" else b"edited")
            assert mm._code_version() != version
        mm._code_version.cache_clear()
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=true")
            assert mm._code_version() != version
        processor = mm._processor()
        assert processor[0] == platform.machine() and processor[2] >= 1 and processor[1]
        for i, other in ((1, "another processor model"), (2, processor[2] + 1)):   # another CPU, more cores
            mm._code_version.cache_clear()
            changed = processor[:i] + [other] + processor[i + 1:]
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(mm, "_processor", lambda changed=changed: changed)
                assert mm._code_version() != version
    finally:
        mm._code_version.cache_clear()
    assert mm._code_version() == version


def test_the_runtime_in_the_cache_key_follows_jaxs_device_and_modes():
    platform_name, kind, x64, precision = mm._runtime()
    assert (platform_name, x64) == (jax.devices()[0].platform, False) and kind
    with jax.default_matmul_precision("highest"):
        assert mm._runtime()[3] != precision
    jax.config.update("jax_enable_x64", True)
    try:
        assert mm._runtime()[2] is True
    finally:
        jax.config.update("jax_enable_x64", False)
    assert mm._runtime() == [platform_name, kind, x64, precision]


def test_a_damaged_cached_model_is_fitted_again_and_replaced(bar, tmp_path):
    first = mm.fit(bar, n_components=3, steps=5, progress=False, cache_dir=tmp_path)
    [stored] = tmp_path.glob("fit-*.npz")
    stored.write_bytes(stored.read_bytes()[:1000])
    with pytest.warns(RuntimeWarning, match="cached model is unreadable.*truncated"):
        again = mm.fit(bar, n_components=3, steps=5, progress=False, cache_dir=tmp_path)
    assert _same_model(again, first, clocks=False)    # trained again, the same seed: bitwise the same model
    assert _same_model(mm.Model.load(stored), again)


def test_the_cache_keeps_the_models_used_last(bar, tmp_path, monkeypatch):
    monkeypatch.setattr(mm, "CACHE_SIZE", 2)
    paths = []
    for seed in range(3):
        mm.fit(bar, n_components=2, steps=1, seed=seed, progress=False, cache_dir=tmp_path)
        [new] = set(tmp_path.glob("fit-*.npz")) - set(paths)
        paths.append(new)
        os.utime(new, (1000.0 + seed, 1000.0 + seed))   # a clear order, whatever the clock's resolution
        if seed == 1:   # using the first again makes it the most recent
            mm.fit(bar, n_components=2, steps=1, seed=0, progress=False, cache_dir=tmp_path)
            assert paths[0].stat().st_mtime > 2000
    assert sorted(tmp_path.glob("fit-*.npz")) == sorted([paths[0], paths[2]])


def test_an_unwritable_cache_warns_and_still_returns_the_model(bar, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.warns(RuntimeWarning, match="could not cache the model"):
        model = mm.fit(bar, n_components=2, steps=1, progress=False, cache_dir=blocker / "models")
    assert model.n_components == 2


def test_a_cached_collapsed_model_still_warns(bar, tmp_path):
    kw = {"n_components": 4, "steps": 300, "layers": 2, "lambda1": 0.0, "lambda2": 0.0, "learning_rate": 1e-2,
          "progress": False, "cache_dir": tmp_path}
    with pytest.warns(RuntimeWarning, match="decodes every training shape to the same features"):
        mm.fit(bar, **kw)
    with pytest.warns(RuntimeWarning, match="decodes every training shape to the same features"):
        mm.fit(bar, **kw)


def test_the_notebooks_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("MESHAE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert meshae.config.cache_dir() == tmp_path / "meshae" / "models"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert meshae.config.cache_dir() == Path.home() / ".cache" / "meshae" / "models"
    monkeypatch.setenv("MESHAE_CACHE_DIR", str(tmp_path / "mine"))
    assert meshae.config.cache_dir() == tmp_path / "mine"
    for off in ("off", "0", "None"):
        monkeypatch.setenv("MESHAE_CACHE_DIR", off)
        assert meshae.config.cache_dir() is None


def test_decode_goes_through_the_scaler_and_acap(trained, bar):
    Z = trained.encode(bar.frames[:2])
    feats = trained.decode_features(Z)
    assert feats.shape == (2, bar.n_verts, 9)
    pos = trained.decode(Z)
    np.testing.assert_allclose(pos, acap.reconstruct(bar.rest, bar.faces, feats), atol=1e-10)
    np.testing.assert_allclose(trained.reconstruct(bar.frames[:2]), pos, atol=1e-12)
    assert trained.solver() is trained.solver()            # factored once


# --- quality ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def held_out():
    """A bar of 24 frames, every 4th for training (the paper's kind of split), K = 3 < 6 training shapes."""
    seq = data_gen.twisting_bar(n_verts=300, n_frames=24)
    train, test = mm.split_every(seq.n_frames, 4)
    model = mm.fit(seq.subset(train), n_components=3, steps=600, progress=False)
    return seq, train, test, model


def test_autoencoder_generalises_to_unseen_frames(held_out):
    """Held-out E_rms well below predicting the mean training shape (42.6 here; the autoencoder gets ~25)."""
    seq, train, test, model = held_out
    truth = seq.frames[test]
    ae = metrics.e_rms(truth, model.reconstruct(truth))
    mean = metrics.e_rms(truth, np.broadcast_to(seq.frames[train].mean(axis=0), truth.shape))
    assert ae < 0.75 * mean, (ae, mean)


def test_pca_start_generalises_better_and_stays_local(held_out):
    """init="pca" (Adam, Eq. 8, 600 steps as the fixture): held-out E_rms 8.9 against 25.1 from the authors' start;
    on average 92 % of each component's squared norm lies within d_max of its centre (the authors' start: 57 %)."""
    seq, train, test, model = held_out
    warm = mm.fit(seq.subset(train), n_components=3, steps=600, progress=False, init="pca")
    assert warm.settings["init"] == "pca" and warm.history["total"][-1] < model.history["total"][-1]
    truth = seq.frames[test]
    cold, hot = (metrics.e_rms(truth, m.reconstruct(truth)) for m in (model, warm))
    assert hot < 0.5 * cold, (hot, cold)
    lam = np.asarray(sparsity.support_weights(geodesic.distances(seq.rest, seq.faces)))

    def in_support(m):
        # the mean share of each component's squared norm within d_max of its centre c_k
        return float(np.mean(sparsity.support_share(m.params["C"], lam)))

    assert in_support(warm) > max(0.85, in_support(model)), (in_support(warm), in_support(model))


def test_with_fewer_training_poses_than_joint_angles_local_components_beat_pca():
    """The paper's regime, K >= N_train: 12 poses of the body (ten joints, 20 angles) for training, 16 unseen poses
    that move the limbs in new combinations. PCA has 12 directions; 30 local components from the PCA start
    (1000 Adam steps) combine where they cannot: measured 34.4 against 61.7 (positions) and 83.6 (ACAP).
    Notebook 06, "Where locality pays", at full length; benchmarks/few_shapes.py for more sizes."""
    body = data_gen.articulated(n_verts=400, n_frames=28, seed=0)
    few, truth = body.subset(np.arange(12)), body.frames[12:]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model = mm.fit(few, n_components=30, steps=1000, init="pca", progress=False)
    ae = metrics.e_rms(truth, model.reconstruct(truth))
    pos = metrics.e_rms(truth, baselines.PCA().fit(few, 12).reconstruct(truth))
    feat = metrics.e_rms(truth, baselines.PCA(space="acap").fit(few, 12).reconstruct(truth))
    assert ae < 0.7 * min(pos, feat), (ae, pos, feat)


@pytest.mark.xfail(strict=True, reason="measured: with the authors' settings the autoencoder does NOT beat PCA at "
                   "equal K < N_train on held-out frames (here E_rms ~25 against 2.8 for PCA on positions and 1.6 "
                   "for PCA on ACAP features); see notebooks/06_training.ipynb. Strict: an XPASS flags a change.")
def test_autoencoder_beats_pca_on_unseen_frames(held_out):
    """Issue 4's criterion, at reduced size: held-out E_rms below PCA on positions and on ACAP features. (The
    paper's own claim is against SPLOCS and its variants, notebook 09; it never compares with PCA.)"""
    seq, train, test, model = held_out
    truth = seq.frames[test]
    K = model.n_components
    ae = metrics.e_rms(truth, model.reconstruct(truth))
    pos = metrics.e_rms(truth, baselines.PCA().fit(seq.subset(train), K).reconstruct(truth))
    feat = metrics.e_rms(truth, baselines.PCA(space="acap").fit(seq.subset(train), K).reconstruct(truth))
    assert ae < pos and ae < feat, (ae, pos, feat)


def test_an_interrupt_names_the_latest_checkpoint_when_all_are_kept_and_none_before_the_first_step(bar, tmp_path,
                                                                                                   monkeypatch):
    """With every checkpoint kept (keep_checkpoints=None, fit's default), Ctrl-C during step 7 still names the file
    of the 6 steps done, not the run's first checkpoint (step 4's); Ctrl-C before the first step of a fresh run
    writes nothing (no step_000000.npz to resume from) and names no file."""
    kw = dict(n_components=3, progress=False, checkpoint_every=4)
    with monkeypatch.context() as m:
        _interrupt_at(m, "step", 7)
        with pytest.raises(mm.TrainingInterrupted) as caught:
            mm.fit(bar, steps=10, checkpoint_dir=tmp_path / "all", **kw)
    assert caught.value.step == 6 and caught.value.checkpoint == tmp_path / "all" / "step_000006.npz"
    assert sorted(p.name for p in (tmp_path / "all").iterdir()) == ["step_000004.npz", "step_000006.npz"]
    with monkeypatch.context() as m:
        _interrupt_at(m, "step", 1)
        with pytest.raises(mm.TrainingInterrupted) as caught:
            mm.fit(bar, steps=10, checkpoint_dir=tmp_path / "none", **kw)
    assert caught.value.step == 0 and caught.value.checkpoint is None
    assert str(caught.value) == "training interrupted after 0 steps"
    assert not (tmp_path / "none").exists() or not list((tmp_path / "none").iterdir())
