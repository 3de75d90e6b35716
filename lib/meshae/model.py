"""The mesh autoencoder of Sec. 4 (Tan et al. 2018): network, loss (Eq. 8), training, and the trained model.

Network (Eqs. 1-3), on scaled ACAP features X (B, V, 9) of B shapes::

    encoder  x_0 = X,  x_l = tanh(conv_l(x_{l-1}))   (Eq. 1; the last layer linear when there are >= 2)
    f = x_L.reshape(B, mu V)                     (vertex-major: f[b, i mu + c] = x_L[b, i, c])
    z = C f                                      (Eq. 2; C is (K, mu V), no bias, no activation)
    f_hat = C^T z                                (Eq. 3)
    decoder  y_L = f_hat.reshape(B, V, mu),  y_{l-1} = tanh(conv_transposed_l(y_l))   (every layer tanh)
    X_hat = y_0

with mu = 9 (every layer 9 -> 9 channels, as the authors ran it). The decoder's layers use the encoder's
weights transposed (:func:`meshae.conv.conv_transposed`, default ``adjoint=False``: the same 1-ring mean, as
in the authors' code) and a bias of their own.

Loss (Eq. 8), with the authors' choices (implementation notes, section 2)::

    L = (1/B) sum_m ||X_hat_m - X_m||^2 + lambda1 Omega(C) + lambda2 V(Z),    lambda1 = lambda2 = 0.5

where the squared error sums over vertices and the 9 channels, Omega is Eq. 4 with the centres of Eq. 6
recomputed from C at every step (:func:`meshae.sparsity.omega`, Lambda of Eq. 5 from the normalised heat
geodesics), and V(Z) is the hinge the authors ran in place of the printed Eq. 7
(:func:`meshae.sparsity.z_penalty`, theta = 5).

Training (:func:`fit`): full-batch Adam (lr 1e-3), weights N(0, 0.02^2), biases 0, 2000 steps by default,
one ``jax.jit``-compiled step; float32 on the device, features float64 outside. Checkpoints (optimizer state
and step included) every ``checkpoint_every`` steps, and at an interrupt (:class:`TrainingInterrupted`, which
names the file); resuming reproduces the uninterrupted run bitwise. A non-finite loss stops training with
:class:`DivergenceError` naming the step. With ``cache_dir``, a model already fitted from the same inputs,
settings and code (:func:`fit_cache_key`) is loaded instead of trained again.

The result is a :class:`Model`: ``encode(frames) -> (N, K)``, ``decode(Z) -> (N, V, 3)`` positions (through the
feature scaler and one cached :func:`meshae.acap.reconstruction_solver`), ``save``/``load`` as one ``.npz``.

Departures from the authors' released code (none changes the model or the loss):

- float32 training with float64 features outside; a train/test split is the caller's (:func:`split_every`,
  :func:`split_random`; the released script trains on every shape).
- Checkpoints hold the Adam state and the step, so a resumed run is bitwise the uninterrupted one; a
  non-finite loss raises instead of saving a NaN model.
- Training evaluates Eq. 8 in a cheaper order (:func:`training_terms`): the input's 1-ring mean once for the
  whole training, and the first decoder layer applied to the K rows of C instead of the B decoded shapes.
  Exact identities (linearity); only the speed changes.
- ``batch_size`` allows mini-batches (each step draws its batch from ``(seed, step)``, so resuming still
  reproduces); the default ``None`` is the authors' full batch.
- ``optimizer="lbfgs"`` (opt-in; the default is the authors' Adam) minimises the same Eq. 8 with optax's
  L-BFGS and its zoom line search, full batch: a diagnostic of what Adam leaves on the table (notebook 06,
  section 6). Measured with 2000 iterations against Adam's 2000 steps (K = N_train / 2, the splits of notebook
  06): Eq. 8 at the end 1.76 against 14.3 (bar, 500 vertices), 6.08 against 16.7 (body, 800), 4.57 against
  41.2 (bar, 2400), 12.7 against 18.9 (body, 3000). An iteration costs several Adam steps (2000 took 10-12 s
  against 3 s on the small bar, about 8x Adam's time on the large body), and after 500 iterations the large
  body was still above Adam's 2000 steps (28.4 against 18.9).
- ``init="pca"`` (opt-in; one layer) starts at the linear solution instead of the authors' random weights
  (:func:`init_params_pca`): the network's output is then tanh of the training features projected onto their K
  leading principal directions. After the authors' 2000 Adam steps on the same Eq. 8 (same splits and K):
  Eq. 8 at the end 7.58 against 14.3 (bar, 500), 11.7 against 16.7 (body, 800), 31.1 against 41.2 (bar, 2400),
  12.7 against 18.9 (body, 3000); held-out E_rms 9.38 against 14.4, 104.0 against 102.7, 9.37 against 13.6,
  36.8 against 42.7, and 10.6 against 60.4 on an 800-vertex body with 100 training poses and K = 50 (47.9
  before training: the decoder's tanh squashes the linear solution). It is a start for Adam: L-BFGS from it
  stalled on the non-smooth Eq. 8 (bar, 2400: 62.0 after 2000 iterations against 4.57 from the authors' start).

Taught in notebook 06 (``06_training.ipynb``).
"""

from __future__ import annotations

import functools
import glob
import hashlib
import importlib.metadata
import json
import os
import platform
import sys
import time
import warnings
import zipfile
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import acap, conv, geodesic, io, sparsity
from .errors import MeshError
from .sequence import MeshSequence, SuspectFramesWarning, collapsed_to_a_point, suspect_frames

#: Channels per vertex of every convolution layer (the ACAP feature's 9; mu of Eq. 2 with the authors' layers).
MU = 9
#: Loss terms recorded per step in :attr:`Model.history` (and shown on the progress bar).
LOSS_TERMS = ("total", "reconstruction", "omega", "z_penalty")

#: What :func:`fit` can minimise Eq. 8 with: the authors' Adam, or L-BFGS (a departure, opt-in).
OPTIMIZERS = ("adam", "lbfgs")
#: How :func:`fit` starts: the authors' random weights, or the linear solution (a departure, opt-in).
INITS = ("normal", "pca")
#: Slope a of the first layer under ``init="pca"``: on features in [-0.95, 0.95], tanh(a x) = a x to a
#: relative (0.95 a)^2 / 3, 0.3 % at a = 0.1, so the encoder starts linear.
PCA_INIT_SLOPE = 0.1
#: :func:`fit` warns when the decoded training shapes vary across shapes by less than this share of how much the
#: training features do: the network decodes every shape alike (a collapsed model: 0 to 1e-7 measured, against
#: 2e-4 after one step from the authors' start and 0.01-0.8 for models that learned).
COLLAPSE_SPREAD = 1e-6
#: File format tag stored in every model and checkpoint file.
FORMAT = "meshae.Model/1"

_CHECKPOINT_GLOB = "step_*.npz"


class DivergenceError(RuntimeError):
    """Training produced a non-finite loss or parameters; ``step`` is the 1-based step where it happened."""

    def __init__(self, message: str, step: int):
        super().__init__(message)
        self.step = step


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (or a kernel interrupt) during :func:`fit`. ``step``: the steps completed; ``checkpoint``: the file
    that holds them (written at the interrupt when ``fit`` had a ``checkpoint_dir``; None otherwise), which
    ``fit(..., resume=checkpoint)`` continues bitwise. A KeyboardInterrupt still, for code that catches those."""

    def __init__(self, step: int, checkpoint: Path | None):
        where = (f"; continue with resume={str(checkpoint)!r}" if checkpoint else
                 " (not saved: fit was given no checkpoint_dir)" if step else "")
        super().__init__(f"training interrupted after {step} steps{where}")
        self.step, self.checkpoint = step, checkpoint


# --- splits -------------------------------------------------------------------------------------------------

def split_every(n: int, k: int, offset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) frame indices: every k-th frame from ``offset`` for training, the rest for testing.

    The paper's split for Swing (Sec. 6): one shape of every ten for training. Both are sorted int64 arrays.
    """
    n, k, offset = int(n), int(k), int(offset)
    if k < 1 or not 0 <= offset < max(n, 1) or n < 1:
        raise ValueError(f"split_every needs n >= 1, k >= 1 and 0 <= offset < n; got n={n}, k={k}, offset={offset}")
    train = np.arange(offset, n, k, dtype=np.int64)
    return train, np.setdiff1d(np.arange(n, dtype=np.int64), train)


def split_random(n: int, n_train: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) frame indices: ``n_train`` frames drawn without replacement (seeded), the rest for testing.

    The paper's split for SCAPE (Sec. 6): 36 random poses of 71 for training. Both sorted int64 arrays.
    """
    n, n_train = int(n), int(n_train)
    if not 0 < n_train <= n:
        raise ValueError(f"split_random needs 0 < n_train <= n, got n_train={n_train}, n={n}")
    train = np.sort(np.random.default_rng(seed).choice(n, size=n_train, replace=False)).astype(np.int64)
    return train, np.setdiff1d(np.arange(n, dtype=np.int64), train)


# --- the network (pure functions of a parameter pytree) ----------------------------------------------------

def init_params(key, n_verts: int, n_components: int, layers: int = 1, std: float = 0.02) -> dict:
    """Initial parameters, as the authors drew them: weights N(0, std^2) (std 0.02), biases zero, float32.

    Returns ``{"conv": [layers x {"w_point", "w_neighbour": (9, 9), "b": (9,)}], "C": (K, 9 V),
    "dec_b": [layers x (9,)]}``; ``dec_b[l]`` is the bias of the decoder layer tied to ``conv[l]``.
    """
    keys = jax.random.split(key, layers + 1)
    return {
        "conv": [conv.init_conv(k, MU, MU, std) for k in keys[:layers]],
        "C": std * jax.random.normal(keys[-1], (n_components, MU * n_verts), jnp.float32),
        "dec_b": [jnp.zeros((MU,), jnp.float32) for _ in range(layers)],
    }


def init_params_pca(key, X, n_components: int, std: float = 0.02, slope: float = PCA_INIT_SLOPE) -> dict:
    """One-layer parameters at which the network's linear part is PCA of the scaled training features X (N, V, 9).

    W_point = a I, W_neighbour = 0 and every bias 0 (a = ``slope``), so the encoder's output is
    f = tanh(a X) ~ a X. C = V_K^T / a, where the rows of V_K^T are the K leading right singular vectors of
    F = tanh(a X) as an (N, 9V) matrix, uncentred (the tied network has no mean shape: the first direction
    carries it). Then z = C f are the coordinates of X in that basis, the decoder's pre-activation is
    a C^T z = P_K X (P_K the orthogonal projector onto the K directions, up to the encoder's 0.3 %), and the
    network outputs tanh(P_K X): a rank-K linear reconstruction squashed once by the decoder's tanh. That squash
    is not small at the authors' range (tanh(0.95) = 0.74): before training, held-out E_rms 47.9 on an 800-vertex
    body with 100 training poses and K = 50, where PCA on the same features gets 4.41 (notebook 06). With more
    components than shapes (K > N) the rows past the N singular vectors are drawn N(0, std^2) from ``key``, as
    :func:`init_params` does.

    Only for one layer: with two or more, the decoder's last layer (tied to the small first one) would have to
    expand what the first one shrank. Returns the pytree of :func:`init_params`.
    """
    X = np.asarray(X, np.float64)
    if X.ndim != 3 or X.shape[2] != MU or not np.isfinite(X).all():
        raise ValueError(f"init_params_pca needs finite scaled features (N, V, {MU}), got shape {X.shape}")
    n, n_verts = X.shape[0], X.shape[1]
    F = np.tanh(slope * X).reshape(n, MU * n_verts)
    _, _, vt = np.linalg.svd(F, full_matrices=False)
    rank = min(n_components, len(vt))
    C = np.array(std * jax.random.normal(key, (n_components, MU * n_verts), jnp.float32))
    C[:rank] = vt[:rank] / slope
    return {
        "conv": [{"w_point": slope * jnp.eye(MU, dtype=jnp.float32), "w_neighbour": jnp.zeros((MU, MU), jnp.float32),
                  "b": jnp.zeros((MU,), jnp.float32)}],
        "C": jnp.asarray(C, jnp.float32),
        "dec_b": [jnp.zeros((MU,), jnp.float32)],
    }


def _channels(x, w):
    """x w^T over the last axis (x (..., d_in), w (d_out, d_in)) as one 2-D product (faster on the CPU)."""
    return (x.reshape(-1, x.shape[-1]) @ w.T).reshape(x.shape[:-1] + (w.shape[0],))


def encode_scaled(params: dict, op: conv.NeighbourMeanOperator, X):
    """Z = C f (Eq. 2) of scaled features X (B, V, 9): (B, K). The plain composition of Eq. 1 layers."""
    layers = params["conv"]
    x = X
    for depth, p in enumerate(layers):
        y = conv.conv(p, op, x)
        x = y if _is_linear(depth, len(layers)) else jnp.tanh(y)
    f = x.reshape(x.shape[0], -1)
    return f @ params["C"].T


def _is_linear(depth: int, layers: int) -> bool:
    """The paper's rule: with two or more encoder layers, the last one has no activation."""
    return layers >= 2 and depth == layers - 1


def decode_scaled(params: dict, op: conv.NeighbourMeanOperator, Z):
    """X_hat (B, V, 9) from latent codes Z (B, K): f_hat = C^T z (Eq. 3), then the tied layers in reverse, tanh."""
    C = params["C"]
    n_verts = C.shape[1] // MU
    y = (Z @ C).reshape(Z.shape[0], n_verts, MU)
    for p, b in reversed(list(zip(params["conv"], params["dec_b"]))):
        y = jnp.tanh(conv.conv_transposed(p, op, y, b))
    return y


def loss_terms(params: dict, op, lam, X, *, lambda1: float = 0.5, lambda2: float = 0.5, theta: float = 5.0) -> dict:
    """Every term of Eq. 8 for scaled features X (B, V, 9): a dict of scalars (keys :data:`LOSS_TERMS`).

    reconstruction = (1/B) sum_m sum_{i, c} (X_hat - X)^2; omega = Eq. 4 with ``lam`` the (V, V) Lambda matrix;
    z_penalty = the hinge of Eq. 7; total = reconstruction + lambda1 omega + lambda2 z_penalty. This is the
    plain composition (:func:`encode_scaled`, :func:`decode_scaled`); training uses :func:`training_terms`,
    the same numbers computed in a cheaper order.
    """
    Z = encode_scaled(params, op, X)
    return _terms(params, lam, X, Z, decode_scaled(params, op, Z), lambda1, lambda2, theta)


def _terms(params, lam, X, Z, X_hat, lambda1, lambda2, theta):
    rec = jnp.sum(jnp.square(X_hat - X)) / X.shape[0]
    om = sparsity.omega(params["C"], lam)
    zp = sparsity.z_penalty(Z, theta)
    return {"total": rec + lambda1 * om + lambda2 * zp, "reconstruction": rec, "omega": om, "z_penalty": zp}


def stacked_input(op, X):
    """[X, M X] (B, V, 18): the training features and their 1-ring means, fixed for the whole training."""
    X = jnp.asarray(X)
    return jnp.concatenate([X, conv.neighbour_mean(op, X)], axis=-1)


def training_terms(params: dict, op, lam, X, XX, *, lambda1: float = 0.5, lambda2: float = 0.5,
                   theta: float = 5.0) -> dict:
    """:func:`loss_terms`, reordered for speed (the same values up to float32 rounding).

    Two exact rewrites of Eqs. 1-3, each an instance of linearity:

    - First encoder layer: the input X is data, so M X is computed once (``XX = stacked_input(op, X)``) and
      Eq. 1 is one product ``[X, M X] [W_point, W_neighbour]^T + b``: no 1-ring mean, and no gradient
      with respect to the input, at any step.
    - First decoder layer: its linear part L (transposed weights, 1-ring mean) acts on f_hat = C^T z, and
      ``L(sum_k z_k C_k) = sum_k z_k L(C_k)``; so L is applied to the K components once per step
      (K shapes, not B) and the layer's pre-activation is ``Z [L(C_1); ...; L(C_K)] + b``. The product C^T z
      itself is never formed.
    """
    layers, C, dec_b = params["conv"], params["C"], params["dec_b"]
    n, (K, width) = X.shape[0], C.shape
    n_verts = width // MU
    p0 = layers[0]
    y = _channels(XX, jnp.concatenate([p0["w_point"], p0["w_neighbour"]], axis=1)) + p0["b"]
    x = y if _is_linear(0, len(layers)) else jnp.tanh(y)
    for depth in range(1, len(layers)):
        y = conv.conv(layers[depth], op, x)
        x = y if _is_linear(depth, len(layers)) else jnp.tanh(y)
    Z = x.reshape(n, -1) @ C.T
    decoded = conv.conv_transposed(layers[-1], op, C.reshape(K, n_verts, MU), jnp.zeros((MU,), C.dtype))
    y = jnp.tanh((Z @ decoded.reshape(K, -1)).reshape(n, n_verts, MU) + dec_b[-1])
    for depth in reversed(range(len(layers) - 1)):
        y = jnp.tanh(conv.conv_transposed(layers[depth], op, y, dec_b[depth]))
    return _terms(params, lam, X, Z, y, lambda1, lambda2, theta)


def _total(params, op, lam, X, XX, hyper):
    terms = training_terms(params, op, lam, X, XX, **dict(hyper))
    return terms["total"], terms


def make_step(optimizer, hyper: dict):
    """One Adam step: ``step(params, opt_state, op, lam, X, XX) -> (params, opt_state, terms)``.

    ``terms`` are the loss terms at the parameters *before* the update (what ``value_and_grad`` evaluates).
    Two jit-compiled functions, ``step.grad`` (loss terms and gradient) and ``step.update`` (Adam), called
    one after the other: compiled as one program, XLA fuses the update into the gradient's products and the
    step ran 1.9x slower on this CPU (measured, V = 2200, 70 shapes, K = 50: 114-133 ms against 61-70 ms).
    """
    grad = jax.jit(jax.value_and_grad(_total, has_aux=True), static_argnums=5)

    @jax.jit
    def update(grads, opt_state, params):
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    frozen = tuple(sorted(hyper.items()))

    def step(params, opt_state, op, lam, X, XX):
        (_, terms), grads = grad(params, op, lam, X, XX, frozen)
        params, opt_state = update(grads, opt_state, params)
        return params, opt_state, terms

    step.grad, step.update, step.hyper = grad, update, frozen
    return step


def make_lbfgs_step(optimizer, hyper: dict):
    """One L-BFGS iteration: the same signature and ``terms`` as :func:`make_step`'s step.

    ``optimizer`` is ``optax.lbfgs()`` (zoom line search). When the line search finds no decrease, optax still
    moves to the last step size it tried, where Eq. 8 can be higher (what float rounding decides, so it differs
    between instruction sets). Such an iterate is refused: the parameters stay, the memory restarts (the next
    iteration is a gradient step with a fresh line search). The acceptance compares Eq. 8 as the logged terms
    compute it, at the current parameters and at the candidate, so the logged ``total`` never rises and the
    parameters returned after the last step have a loss at most the last logged one, by construction. The
    candidate's terms are the next iteration's logged terms: one forward pass per iteration besides the search.
    """
    frozen = tuple(sorted(hyper.items()))

    @jax.jit
    def update(params, opt_state, op, lam, X, XX):
        def value(p):
            return _total(p, op, lam, X, XX, frozen)[0]
        v, g = optax.value_and_grad_from_state(value)(params, state=opt_state)
        updates, opt_state = optimizer.update(g, opt_state, params, value=v, grad=g, value_fn=value)
        return optax.apply_updates(params, updates), opt_state

    terms = jax.jit(lambda params, op, lam, X, XX: _total(params, op, lam, X, XX, frozen)[1])
    restart = jax.jit(optimizer.init)
    carried = [None, None]      # the last accepted parameters and their terms

    def step(params, opt_state, op, lam, X, XX):
        before = carried[1] if carried[0] is params else terms(params, op, lam, X, XX)
        candidate, state = update(params, opt_state, op, lam, X, XX)
        after = terms(candidate, op, lam, X, XX)
        if not after["total"] <= before["total"]:          # no decrease (or not finite): keep the iterate
            candidate, state, after = params, restart(params), before
        carried[:] = candidate, after
        return candidate, state, before

    step.update, step.terms, step.hyper = update, terms, frozen
    return step


# --- the trained model -------------------------------------------------------------------------------------

@dataclass(eq=False)
class Model:
    """A trained autoencoder on one reference mesh.

    Attributes: ``rest`` (V, 3) and ``faces`` (F, 3) of the reference mesh; ``scaler`` (the
    :class:`meshae.acap.FeatureScaler` fitted on the training features); ``params`` (numpy float32 pytree, see
    :func:`init_params`); ``settings`` (dict: n_components, layers, weights, lambda1, lambda2, theta, d_min, d_max,
    learning_rate, batch_size, seed, init_std, init, optimizer, steps; and ``align`` in a model that ``meshae fit``
    wrote: whether its training shapes were rigidly aligned first); ``history`` (dict of (steps,) float64 arrays,
    one per :data:`LOSS_TERMS`, the loss before each update); ``train_seconds`` (the whole :func:`fit`) and ``timings``
    (seconds per phase: ``features``, ``geodesics``, ``compile``, ``training``); ``train_codes`` (N_train, K), the
    latent codes Z of the training shapes under the final parameters (what Sec. 5's component analysis takes its
    Z_min, Z_max from), or None.
    """

    rest: np.ndarray
    faces: np.ndarray
    scaler: acap.FeatureScaler
    params: dict
    settings: dict
    history: dict = field(default_factory=dict)
    train_seconds: float = float("nan")
    timings: dict = field(default_factory=dict)
    train_codes: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    # sizes
    @property
    def n_verts(self) -> int:
        return int(self.rest.shape[0])

    @property
    def n_components(self) -> int:
        return int(self.params["C"].shape[0])

    @property
    def components(self) -> np.ndarray:
        """C reshaped to (K, V, mu): ``components[k, i]`` is C_k^i of Eq. 4."""
        return np.asarray(self.params["C"]).reshape(self.n_components, self.n_verts, MU)

    def __repr__(self) -> str:
        return (f"Model(V={self.n_verts}, K={self.n_components}, layers={len(self.params['conv'])}, "
                f"trained steps={len(self.history.get('total', ()))})")

    # cached pieces
    def neighbour_operator(self) -> conv.NeighbourMeanOperator:
        """The reference mesh's 1-ring mean operator of Eq. 1 (:func:`meshae.conv.neighbour_mean_operator`),
        built once, on first use."""
        if "op" not in self._cache:
            self._cache["op"] = conv.neighbour_mean_operator(self.faces, self.n_verts)
        return self._cache["op"]

    def _jax_params(self):
        if "params" not in self._cache:
            self._cache["params"] = jax.tree_util.tree_map(jnp.asarray, self.params)
        return self._cache["params"]

    def _fn(self, name):
        if name not in self._cache:
            fn = {"encode": encode_scaled, "decode": decode_scaled}[name]
            self._cache[name] = jax.jit(fn)
        return self._cache[name]

    def solver(self) -> acap.ReconstructionSolver:
        """The model's :func:`meshae.acap.reconstruction_solver` (factored once, on first use)."""
        if "solver" not in self._cache:
            self._cache["solver"] = acap.reconstruction_solver(self.rest, self.faces, self.settings["weights"])
        return self._cache["solver"]

    # features <-> codes <-> positions
    def features(self, frames) -> np.ndarray:
        """ACAP features (N, V, 9) of frames (N, V, 3) on the model's reference mesh (same weights as training)."""
        frames = _check_frames(frames, self.n_verts, "Model.features")
        return acap.features(self.rest, frames, self.faces, weights=self.settings["weights"])

    def encode_features(self, feats) -> np.ndarray:
        """Latent codes Z (N, K) of unscaled ACAP features (N, V, 9)."""
        feats = _check_features(feats, self.n_verts, "Model.encode_features")
        X = jnp.asarray(self.scaler.transform(feats), jnp.float32)
        return np.asarray(self._fn("encode")(self._jax_params(), self.neighbour_operator(), X), np.float64)

    def encode(self, frames) -> np.ndarray:
        """Latent codes Z (N, K) of shapes given as vertex positions (N, V, 3) (or one (V, 3) shape)."""
        return self.encode_features(self.features(frames))

    def decode_features(self, Z) -> np.ndarray:
        """Unscaled ACAP features (N, V, 9) decoded from latent codes Z (N, K) (or one (K,) code)."""
        Z = np.asarray(Z, np.float64)
        if Z.ndim == 1:
            Z = Z[None]
        if Z.ndim != 2 or Z.shape[1] != self.n_components:
            raise ValueError(f"Z must be (N, K) with K = {self.n_components}, got shape {Z.shape}")
        if not np.isfinite(Z).all():
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(Z))[0])
            raise ValueError(f"Z has non-finite entries (e.g. at (shape, component) {bad})")
        X_hat = self._fn("decode")(self._jax_params(), self.neighbour_operator(), jnp.asarray(Z, jnp.float32))
        return self.scaler.inverse_transform(np.asarray(X_hat, np.float64))

    def decode(self, Z) -> np.ndarray:
        """Vertex positions (N, V, 3) of latent codes Z (N, K): decoder, inverse scaling, ACAP reconstruction."""
        return self.solver()(self.decode_features(Z))

    def reconstruct(self, frames) -> np.ndarray:
        """decode(encode(frames)): the autoencoder's reconstruction (N, V, 3) of shapes (N, V, 3)."""
        return self.decode(self.encode(frames))

    # files
    def to_arrays(self) -> dict:
        """Everything :meth:`save` writes, as plain arrays (no object arrays)."""
        out = {"format": np.array(FORMAT), "rest": np.asarray(self.rest, np.float64),
               "faces": np.asarray(self.faces, np.int64), "settings": np.array(json.dumps(self.settings)),
               "train_seconds": np.array(float(self.train_seconds)), "timings": np.array(json.dumps(self.timings))}
        out.update(self.scaler.to_arrays())
        out.update(_flatten_params(self.params))
        out.update({f"history_{k}": np.asarray(v, np.float64) for k, v in self.history.items()})
        if self.train_codes is not None:
            out["train_codes"] = np.asarray(self.train_codes, np.float64)
        return out

    def save(self, path, overwrite: bool = False) -> Path:
        """Write the model to one ``.npz`` (reference mesh, scaler, parameters, settings, history). Returns the path.

        Refuses to replace an existing file unless ``overwrite=True``.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
        _write_npz(path, self.to_arrays())
        return path

    @classmethod
    def load(cls, path, reference=None) -> Model:
        """Read a model written by :meth:`save` (or a training checkpoint), with ``allow_pickle=False``.

        ``reference``, if given (a :class:`MeshSequence` or ``(rest, faces)``), must be the mesh the model was
        trained on; a model of another mesh raises :class:`meshae.MeshError`. So does a truncated or damaged
        file, or one whose arrays disagree with each other.
        """
        arrays = _read_npz(path)
        model = _model_from_arrays(arrays, path)
        if reference is not None:
            rest, faces = ((reference.rest, reference.faces) if isinstance(reference, MeshSequence)
                           else reference)
            _check_same_mesh(model, np.asarray(rest), np.asarray(faces), f"{path}")
        return model


def _flatten_params(params) -> dict:
    out = {"param_C": np.asarray(params["C"])}
    for depth, p in enumerate(params["conv"]):
        for name, value in p.items():
            out[f"param_conv{depth}_{name}"] = np.asarray(value)
        out[f"param_dec{depth}_b"] = np.asarray(params["dec_b"][depth])
    return out


def _unflatten_params(arrays, layers: int) -> dict:
    return {
        "conv": [{name: np.asarray(arrays[f"param_conv{d}_{name}"]) for name in ("w_point", "w_neighbour", "b")}
                 for d in range(layers)],
        "C": np.asarray(arrays["param_C"]),
        "dec_b": [np.asarray(arrays[f"param_dec{d}_b"]) for d in range(layers)],
    }


def _write_npz(path: Path, arrays: dict) -> None:
    """The arrays as one uncompressed ``.npz``, written atomically (a crash mid-write never leaves half a file)."""
    buffer = BytesIO()
    np.savez(buffer, **arrays)
    io.write_atomic(path, buffer.getvalue())


def _read_npz(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such model file")
    with open(path, "rb") as f:
        head = f.read(4)
    if head != b"PK\x03\x04":   # an .npz is a zip archive
        raise MeshError(f"{path}: not a meshae model file (a model is an .npz archive, this file is not one)")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as err:
        raise MeshError(f"{path}: not a readable model file (truncated or damaged?): {err}") from None
    fmt = str(arrays.get("format", ""))
    if fmt != FORMAT:
        raise MeshError(f"{path}: not a meshae model file (format {fmt!r}, expected {FORMAT!r})")
    return arrays


def _model_from_arrays(arrays: dict, where) -> Model:
    try:
        settings = json.loads(str(arrays["settings"]))
        layers = int(settings["layers"])
        params = _unflatten_params(arrays, layers)
        scaler = acap.FeatureScaler.from_arrays(arrays)
        rest, faces = np.asarray(arrays["rest"], np.float64), np.asarray(arrays["faces"], np.int64)
        history = {k[len("history_"):]: np.asarray(v) for k, v in arrays.items() if k.startswith("history_")}
        seconds = float(arrays.get("train_seconds", np.nan))
        timings = json.loads(str(arrays.get("timings", "{}")))
        codes = np.asarray(arrays["train_codes"], np.float64) if "train_codes" in arrays else None
    except (KeyError, ValueError, TypeError) as err:
        raise MeshError(f"{where}: model file is missing or has a bad entry: {err}") from None
    V = rest.shape[0] if rest.ndim == 2 else -1
    K = int(settings.get("n_components", -1))
    expected = {"param_C": (K, MU * V), **{f"param_conv{d}_{n}": s for d in range(layers)
                                           for n, s in (("w_point", (MU, MU)), ("w_neighbour", (MU, MU)),
                                                        ("b", (MU,)))},
                **{f"param_dec{d}_b": (MU,) for d in range(layers)}}
    flat = _flatten_params(params)
    bad = [f"{k} {flat[k].shape} (expected {s})" for k, s in expected.items() if flat[k].shape != s]
    if rest.ndim != 2 or rest.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or bad:
        raise MeshError(f"{where}: model file is inconsistent: rest {rest.shape}, faces {faces.shape}, "
                        + (", ".join(bad) or "parameters ok"))
    if faces.size and (faces.min() < 0 or faces.max() >= V):
        raise MeshError(f"{where}: model file is inconsistent: faces index vertices outside 0..{V - 1}")
    if not all(np.isfinite(v).all() for v in flat.values()):
        raise MeshError(f"{where}: model file has non-finite parameters")
    if codes is not None and (codes.ndim != 2 or codes.shape[1] != K or not np.isfinite(codes).all()):
        raise MeshError(f"{where}: model file is inconsistent: train_codes {codes.shape} (expected (N, {K}), finite)")
    return Model(rest, faces, scaler, params, settings, history, seconds, timings, codes)


def _check_same_mesh(model: Model, rest: np.ndarray, faces: np.ndarray, where: str) -> None:
    if rest.shape != model.rest.shape or faces.shape != model.faces.shape:
        raise MeshError(f"{where}: the model was trained on another mesh (V={model.n_verts}, "
                        f"F={len(model.faces)}), not this one (V={rest.shape[0]}, F={len(faces)})")
    if not np.array_equal(faces, model.faces):
        raise MeshError(f"{where}: the model was trained on a mesh with the same sizes but different faces")
    if not np.allclose(rest, model.rest, rtol=0, atol=1e-9 * max(1.0, float(np.abs(model.rest).max()))):
        raise MeshError(f"{where}: the model was trained on a mesh with the same faces but another rest shape")


# --- input checks ------------------------------------------------------------------------------------------

def _as_sequence(data) -> MeshSequence:
    if isinstance(data, MeshSequence):
        return data
    try:
        rest, frames, faces = data
    except (TypeError, ValueError):
        raise ValueError("data must be a MeshSequence or a tuple (rest (V, 3), frames (N, V, 3), faces (F, 3))"
                         ) from None
    return MeshSequence("data", faces, rest, frames)


def _check_frames(frames, n_verts: int, where: str) -> np.ndarray:
    frames = np.asarray(frames, np.float64)
    if frames.ndim == 2:
        frames = frames[None]
    if frames.ndim != 3 or frames.shape[1:] != (n_verts, 3):
        raise MeshError(f"{where}: frames must be (N, {n_verts}, 3) for this model's mesh, got shape {frames.shape}")
    acap.check_frames(frames, n_verts)
    return frames


def _check_features(feats, n_verts: int, where: str) -> np.ndarray:
    feats = np.asarray(feats, np.float64)
    if feats.ndim == 2:
        feats = feats[None]
    if feats.ndim != 3 or feats.shape[1:] != (n_verts, 9):
        raise MeshError(f"{where}: features must be (N, {n_verts}, 9), got shape {feats.shape}")
    bad = ~np.isfinite(feats).all(axis=-1)
    if bad.any():
        m, i = np.argwhere(bad)[0]
        raise MeshError(f"{where}: features contain NaN or inf at {int(bad.sum())} (frame, vertex) pairs, "
                        f"e.g. frame {int(m)}, vertex {int(i)}")
    return feats


def _fingerprint(X: np.ndarray, faces: np.ndarray) -> str:
    """A hash of the training features and faces: a checkpoint resumes only on the data it was made from."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(X).tobytes())
    h.update(np.ascontiguousarray(faces).tobytes())
    return h.hexdigest()[:32]


# --- checkpoints -------------------------------------------------------------------------------------------

def checkpoint_path(checkpoint_dir, step: int) -> Path:
    """Where :func:`fit` writes the checkpoint after ``step`` steps: ``checkpoint_dir/step_000200.npz``."""
    return Path(checkpoint_dir) / f"step_{int(step):06d}.npz"


def latest_checkpoint(checkpoint_dir) -> Path | None:
    """The checkpoint with the most steps in ``checkpoint_dir`` (None if there is none)."""
    paths = sorted(glob.glob(str(Path(checkpoint_dir) / _CHECKPOINT_GLOB)))
    return Path(paths[-1]) if paths else None


def _save_checkpoint(path: Path, model: Model, opt_state, step: int, fingerprint: str) -> None:
    arrays = model.to_arrays()
    leaves = jax.tree_util.tree_leaves(opt_state)
    arrays.update({f"opt_{i:03d}": np.asarray(leaf) for i, leaf in enumerate(leaves)})
    arrays.update({"step": np.array(step, np.int64), "fingerprint": np.array(fingerprint)})
    _write_npz(path, arrays)


def _load_checkpoint(path, optimizer, params, fingerprint: str, settings: dict):
    arrays = _read_npz(path)
    if "step" not in arrays:
        raise MeshError(f"{path}: a model file, not a training checkpoint (no optimizer state)")
    if str(arrays.get("fingerprint")) != fingerprint:
        raise MeshError(f"{path}: this checkpoint was made from other training data (another mesh, other frames "
                        "or other feature settings); it cannot resume this run")
    saved = json.loads(str(arrays["settings"]))
    saved.setdefault("init", "normal")  # checkpoints written before init existed started the authors' way
    saved.setdefault("optimizer", "adam")  # checkpoints written before the option existed were Adam's
    differ = [k for k in settings if k != "steps" and saved.get(k) != settings[k]]
    if differ:
        raise ValueError(f"{path}: the checkpoint was trained with other settings: "
                         + ", ".join(f"{k}={saved.get(k)!r} (now {settings[k]!r})" for k in differ))
    model = _model_from_arrays(arrays, path)
    template = optimizer.init(params)
    treedef = jax.tree_util.tree_structure(template)
    n_leaves = treedef.num_leaves
    try:
        leaves = [jnp.asarray(arrays[f"opt_{i:03d}"]) for i in range(n_leaves)]
    except KeyError as err:
        raise MeshError(f"{path}: checkpoint is missing optimizer state {err}") from None
    step = int(arrays["step"])
    return model, jax.tree_util.tree_unflatten(treedef, leaves), step


# --- training ----------------------------------------------------------------------------------------------

def fit(data, n_components: int = 50, steps: int = 2000, *, seed: int = 0, layers: int = 1,
        learning_rate: float = 1e-3, batch_size: int | None = None, lambda1: float = 0.5, lambda2: float = 0.5,
        theta: float = 5.0, d_min: float = 0.2, d_max: float = 0.4, weights: str = acap.DEFAULT_WEIGHTS,
        init_std: float = 0.02, init: str = "normal", optimizer: str = "adam", features=None, distances=None,
        checkpoint_every: int = 200, checkpoint_dir=None, keep_checkpoints: int | None = None, resume=None,
        cache_dir=None, progress: bool = True) -> Model:
    """Train the autoencoder of Sec. 4 on a set of shapes and return the :class:`Model`.

    Parameters
    ----------
    data : MeshSequence or (rest (V, 3), frames (N, V, 3), faces (F, 3)): the training shapes (pass
        ``seq.subset(train)`` for a split, see :func:`split_every` / :func:`split_random`). At least 2 frames.
    n_components : K, the latent dimension (rows of C). steps : Adam steps (the authors: 2000; notebooks pass
        ``meshae.config.train_steps()``). seed : initialisation (and mini-batch) seed.
    layers : convolution layers (9 -> 9 each; the last encoder layer linear when >= 2).
    learning_rate, batch_size : Adam's rate (1e-3) and shapes per step (None: full batch, the authors').
    optimizer : "adam" (the authors') or "lbfgs" (optax's L-BFGS with a zoom line search: full batch only, its
        step lengths come from the line search, so ``learning_rate`` is not used; ``steps`` counts iterations).
    lambda1, lambda2, theta, d_min, d_max : Eq. 8's weights, Eq. 7's theta, Eq. 5's ramp.
    weights : the ACAP edge weights (features and reconstruction use the same).
    init_std : standard deviation of the initial weights (the authors': 0.02).
    init : "normal" (the authors' random weights) or "pca" (a departure, opt-in, one layer only: start where the
        network's linear part reconstructs the training features as their K leading principal directions do, see
        :func:`init_params_pca`; the rows of C beyond N_train, if any, are drawn with ``init_std``). Measured
        with Adam, which it helps; L-BFGS from it stalled with the regularisers on (notebook 06).
    features : precomputed unscaled ACAP features (N, V, 9) of ``data``'s frames (else computed here).
    distances : precomputed normalised geodesic distances (V, V) (else :func:`meshae.geodesic.distances`).
    checkpoint_every, checkpoint_dir : write ``checkpoint_dir/step_NNNNNN.npz`` every that many steps and at
        the end (nothing is written when ``checkpoint_dir`` is None). A folder that already holds checkpoints
        is refused unless resuming from one of them. An interrupt (Ctrl-C) also writes the steps done so far
        there before :class:`TrainingInterrupted` is raised.
    keep_checkpoints : keep only this run's latest that many checkpoints (None: all). Files this run did not
        write, such as the one it resumed from, are never removed.
    resume : a checkpoint file (or a folder: its latest) to continue from; the result is bitwise the run that
        was never interrupted. Resuming with a larger ``steps`` trains a finished run further.
    cache_dir : a folder of fitted models (None: no cache). A model that an earlier call fitted there from the
        same rest mesh, faces, training features, distances and settings, with the same meshae source,
        dependency versions, processor and device (:func:`fit_cache_key`), is loaded instead of trained (bitwise
        the same model, since training is deterministic; it writes no checkpoints); otherwise the trained model
        is saved there. The folder keeps the :data:`CACHE_SIZE` models used last.
    progress : show a tqdm bar with the loss terms (and a line when the model comes from ``cache_dir``).

    Raises ValueError (or MeshError) for n_components < 1, fewer than 2 shapes, non-finite features, an
    unknown optimizer or L-BFGS with mini-batches, an unknown init or init="pca" with several layers, a
    checkpoint of other data or other settings;
    :class:`DivergenceError` when the loss becomes non-finite (naming the step). Warns (RuntimeWarning) when
    the trained network decodes every training shape alike (:func:`decoded_spread` below
    :data:`COLLAPSE_SPREAD`), a finite loss but a useless model, when a training frame has every vertex at
    one point (:func:`meshae.sequence.collapsed_to_a_point`), and when frames do not look like deformations of
    the rest shape (:class:`meshae.sequence.SuspectFramesWarning`, :func:`meshae.sequence.suspect_frames`).
    """
    started = time.perf_counter()
    seq = _as_sequence(data)
    n_components, layers, steps = _check_int(n_components, "n_components"), _check_int(layers, "layers"), \
        _check_int(steps, "steps", minimum=0)
    batch_size = _check_training_settings(seq.n_frames, batch_size, learning_rate, optimizer, init_std, init, layers)
    if checkpoint_dir is not None:
        checkpoint_every = _check_int(checkpoint_every, "checkpoint_every")
    if keep_checkpoints is not None:
        keep_checkpoints = _check_int(keep_checkpoints, "keep_checkpoints")

    settings = {"n_components": n_components, "layers": layers, "weights": weights, "lambda1": float(lambda1),
                "lambda2": float(lambda2), "theta": float(theta), "d_min": float(d_min), "d_max": float(d_max),
                "learning_rate": float(learning_rate), "batch_size": batch_size, "seed": int(seed),
                "init_std": float(init_std), "init": init, "optimizer": optimizer, "steps": steps}
    timings = {}
    tick = time.perf_counter()
    feats = _training_features(seq, features, weights)
    cache_path = None
    if cache_dir is not None:
        cache_path = Path(cache_dir) / f"fit-{fit_cache_key(seq, feats, distances, settings)[:32]}.npz"
        cached = _cached_fit(cache_path, seq, progress)
        if cached is not None:
            if steps > 0:   # the trained model's own warning, as the run that trained it gave it
                X = jnp.asarray(cached.scaler.transform(feats), jnp.float32)
                _warn_if_collapsed(cached.params, conv.neighbour_mean_operator(seq.faces, seq.n_verts), X, steps)
            return cached
    scaler = acap.FeatureScaler().fit(feats)
    X = np.asarray(scaler.transform(feats), np.float32)
    timings["features"], tick = time.perf_counter() - tick, time.perf_counter()
    lam = _support_weights(seq, distances, d_min, d_max)
    op = conv.neighbour_mean_operator(seq.faces, seq.n_verts)
    timings["geodesics"], tick = time.perf_counter() - tick, time.perf_counter()

    hyper = {"lambda1": float(lambda1), "lambda2": float(lambda2), "theta": float(theta)}
    if optimizer == "adam":
        opt = optax.adam(learning_rate)
        step_fn = make_step(opt, hyper)
    else:
        opt = optax.lbfgs()
        step_fn = make_lbfgs_step(opt, hyper)
    key = jax.random.PRNGKey(seed)
    if init == "pca":
        params = init_params_pca(jax.random.fold_in(key, 0), X, n_components, std=init_std)
    else:
        params = init_params(jax.random.fold_in(key, 0), seq.n_verts, n_components, layers, std=init_std)
    opt_state = opt.init(params)
    fingerprint = _fingerprint(X, seq.faces)
    history = {k: np.full(steps, np.nan) for k in LOSS_TERMS}
    start, resumed_from = 0, None
    if resume is not None:
        params, opt_state, start, resumed_from = _resume(resume, opt, params, fingerprint, settings, history)
    elif checkpoint_dir is not None and latest_checkpoint(checkpoint_dir) is not None:
        raise FileExistsError(f"{checkpoint_dir} already holds checkpoints (e.g. {latest_checkpoint(checkpoint_dir)}"
                              "); pass resume= to continue that run, or choose an empty folder")

    X_all = jnp.asarray(X)
    XX_all = stacked_input(op, X_all)
    bar = _progress(steps, start, progress)
    model = Model(seq.rest, seq.faces, scaler, {}, settings, history, timings=timings)
    # One name for the parameters, optimiser state and step count after the last completed step, bound in one
    # assignment: an interrupt lands between bytecodes, so it finds either the old triple or the new one.
    committed = (params, opt_state, start)
    written = []
    try:
        for s in range(start, steps):
            if s == start + 1:  # the first step includes compilation
                timings["compile"], tick = time.perf_counter() - tick, time.perf_counter()
            if batch_size is None:
                Xb, XXb = X_all, XX_all
            else:
                rows = jnp.asarray(np.random.default_rng([seed, s]).choice(seq.n_frames, batch_size, replace=False))
                Xb, XXb = X_all[rows], XX_all[rows]
            new_params, new_state, terms = step_fn(committed[0], committed[1], op, lam, Xb, XXb)
            values = jax.device_get(terms)
            for k in LOSS_TERMS:
                history[k][s] = float(values[k])
            _check_finite_loss(values, s + 1, settings)
            committed = (new_params, new_state, s + 1)
            bar.update(1)
            if s % 10 == 9 or s == steps - 1:
                bar.set_postfix({k: f"{values[k]:.4g}" for k in LOSS_TERMS}, refresh=False)
            if checkpoint_dir is not None and ((s + 1) % checkpoint_every == 0 or s + 1 == steps):
                _checkpoint(model, committed, steps, feats, checkpoint_dir, fingerprint, written, keep_checkpoints)
    except KeyboardInterrupt:
        done = committed[2]
        saved = None
        if checkpoint_dir is not None and done > start:
            if not written or written[-1] != checkpoint_path(checkpoint_dir, done):
                _checkpoint(model, committed, steps, feats, checkpoint_dir, fingerprint, written, keep_checkpoints)
            saved = written[-1]
        elif done == start and resumed_from is not None:   # nothing new since the checkpoint it started from
            saved = resumed_from
        raise TrainingInterrupted(done, saved) from None
    finally:
        bar.close()
    params = committed[0]
    model.params = _finite_params(params, steps, steps)
    if "compile" not in timings:  # fewer than two steps ran
        timings["compile"], tick = time.perf_counter() - tick, time.perf_counter()
    timings["training"] = time.perf_counter() - tick
    model.train_codes = _codes(model, feats)
    if steps > start:
        _warn_if_collapsed(model.params, op, X_all, steps)
    model.train_seconds = time.perf_counter() - started
    if cache_path is not None:
        _store_fit(cache_path, model)
    return model


# --- the cache of fitted models -------------------------------------------------------------------------------

#: How many models a ``cache_dir`` keeps (the ones loaded or stored last); older ones are removed.
CACHE_SIZE = 32

_CACHE_GLOB = "fit-*.npz"

#: What besides meshae's own source decides the numbers a fit gives.
_CACHE_DEPENDENCIES = ("jax", "jaxlib", "optax", "numpy", "scipy", "libigl")


#: The lines of Linux's /proc/cpuinfo that name a processor and its instruction sets (x86: the first two; Arm: the
#: last two).
_CPU_FIELDS = ("model name", "flags", "CPU part", "Features")


def _processor() -> list:
    """The processor as XLA compiles for it: its type, its model and instruction-set flags (Linux; elsewhere what
    ``platform`` says), and the cores this process may use (the thread pools split products by them). Those are the
    cores of its CPU affinity, not a cgroup's CPU quota: XLA sizes its pool by TSL's ``NumSchedulableCPUs``, which
    counts ``sched_getaffinity`` (measured here: two ``tf_XLAEigen`` threads, one under ``taskset -c 0``, and the two
    trained C's of a 100-step fit on the course's body differ in their bits, not in the printed loss). Machines that
    agree here (and on the versions) are taken to give bitwise the same fit: the nodes of a cluster that share one
    home folder share one cache, and a node of another kind trains its own model."""
    fields = {}
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            key, colon, value = line.partition(":")
            if colon and key.strip() in _CPU_FIELDS:
                fields.setdefault(key.strip(), value.strip())   # the first core's
    except OSError:
        pass
    model = json.dumps(fields, sort_keys=True) if fields else platform.processor()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return [platform.machine(), model, usable]


@functools.cache
def _code_version() -> str:
    """A hash of meshae's source files, the versions of the packages its numbers depend on, the Python version, the
    processor (:func:`_processor`) and ``XLA_FLAGS``: what may change a fit's result besides its inputs."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    versions = {}
    for name in _CACHE_DEPENDENCIES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    h.update(json.dumps([versions, sys.version_info[:2], _processor(), os.environ.get("XLA_FLAGS", "")]).encode())
    return h.hexdigest()


def fit_cache_key(seq: MeshSequence, feats: np.ndarray, distances, settings: dict) -> str:
    """The hex SHA-256 under which :func:`fit` caches a model: rest mesh, faces, the unscaled training features
    (N, V, 9), the caller's distances (or the fact that fit computes them), the settings dict, :func:`_code_version`
    and JAX's device and modes (:func:`_runtime`). Any change to one of them gives another key, so a stale model is
    never loaded."""
    h = hashlib.sha256()
    for a in (seq.rest, seq.faces, feats) + (() if distances is None else (distances,)):
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode() + a.tobytes())
    h.update(json.dumps([distances is None, settings, _code_version(), _runtime()], sort_keys=True).encode())
    return h.hexdigest()


def _runtime() -> list:
    """How JAX runs ``fit`` now: the platform and kind of its default device (a GPU's model is not a CPU's, even
    with the same versions), x64 mode (the operator's tables follow it) and the default matmul precision. Read at
    every call, not in :func:`_code_version`'s cache, since a session can change each of them."""
    device = jax.config.jax_default_device or jax.devices()[0]
    if isinstance(device, str):   # a platform name
        device = jax.devices(device)[0]
    return [device.platform, device.device_kind, bool(jax.config.jax_enable_x64),
            str(jax.config.jax_default_matmul_precision)]


def _cached_fit(path: Path, seq: MeshSequence, progress: bool) -> Model | None:
    """The model cached at ``path``, or None when there is none; a damaged one is warned about and refitted."""
    if not path.is_file():
        return None
    try:
        model = Model.load(path, reference=seq)
    except MeshError as err:
        warnings.warn(f"meshae.fit: the cached model is unreadable and is fitted again: {err}", RuntimeWarning,
                      stacklevel=3)
        return None
    os.utime(path)   # recently used: the pruning keeps it
    if progress:
        print(f"meshae.fit: loaded the model fitted earlier from {path} (trained in {model.train_seconds:.1f} s)")
    return model


def _store_fit(path: Path, model: Model) -> None:
    """Write ``model`` to the cache (atomically) and keep the folder's :data:`CACHE_SIZE` models used last."""
    try:
        _write_npz(path, model.to_arrays())
    except OSError as err:   # the trained model is still returned; only the next call will train again
        warnings.warn(f"meshae.fit: could not cache the model in {path.parent}: {err}", RuntimeWarning, stacklevel=3)
        return
    models = sorted(path.parent.glob(_CACHE_GLOB), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in models[CACHE_SIZE:]:
        old.unlink(missing_ok=True)


def _check_training_settings(n_frames: int, batch_size, learning_rate, optimizer: str, init_std, init: str,
                             layers: int) -> int | None:
    """fit's checks of the optimiser settings against the number of training shapes; the checked batch size."""
    if n_frames < 2:
        raise ValueError(f"fit needs at least 2 training shapes, got {n_frames}")
    if batch_size is not None:
        batch_size = _check_int(batch_size, "batch_size")
        if batch_size > n_frames:
            raise ValueError(f"batch_size {batch_size} exceeds the {n_frames} training shapes")
    if not (learning_rate > 0 and np.isfinite(learning_rate)):
        raise ValueError(f"learning_rate must be a positive number, got {learning_rate}")
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
    if optimizer == "lbfgs" and batch_size is not None:
        raise ValueError("optimizer='lbfgs' needs the full batch (its line search compares losses of one "
                         f"objective); got batch_size={batch_size}")
    if not (init_std > 0 and np.isfinite(init_std)):
        raise ValueError(f"init_std must be a positive number, got {init_std}")
    if init not in INITS:
        raise ValueError(f"init must be one of {INITS}, got {init!r}")
    if init == "pca" and layers != 1:
        raise ValueError(f"init='pca' starts one convolution layer at the linear solution; got layers={layers} "
                         "(the decoder's layers, tied to the encoder's, cannot all start linear)")
    return batch_size


def _training_features(seq: MeshSequence, features, weights: str) -> np.ndarray:
    """The unscaled ACAP features (N, V, 9) of the training shapes: computed, or the caller's, checked."""
    collapsed = np.flatnonzero(collapsed_to_a_point(seq.frames))
    if collapsed.size:  # finite features (S = 0, an arbitrary R), so not an error, but hardly a shape to learn
        warnings.warn(f"meshae.fit: {_frames(collapsed.size)} every vertex at the same point (frames "
                      f"{collapsed[:5].tolist()}{' ...' if collapsed.size > 5 else ''}); their features carry no "
                      "rotation and stretch the scaler's range: drop them unless the collapse is meant",
                      RuntimeWarning, stacklevel=3)
    # a collapsed frame is suspect too, but said once, above
    suspect = {m: why for m, why in suspect_frames(seq.rest, seq.frames, seq.faces).items() if m not in collapsed}
    if suspect:   # trained on as given, but a scrambled or glitched export is more likely than such a shape
        count = _frames(len(suspect), "do not look like deformations", "does not look like a deformation")
        warnings.warn(f"meshae.fit: {count} of the rest shape: "
                      + "; ".join(f"frame {m}: {why}" for m, why in list(suspect.items())[:3])
                      + ("; ..." if len(suspect) > 3 else ""), SuspectFramesWarning, stacklevel=3)
    feats = acap.features(seq.rest, seq.frames, seq.faces, weights=weights) if features is None else features
    feats = _check_features(feats, seq.n_verts, "fit: training features")
    if len(feats) != seq.n_frames:
        raise ValueError(f"fit: {len(feats)} feature frames for {seq.n_frames} shapes")
    return feats


def _frames(n: int, plural: str = "have", singular: str = "has") -> str:
    return f"{n} training frame {singular}" if n == 1 else f"{n} training frames {plural}"


def _support_weights(seq: MeshSequence, distances, d_min: float, d_max: float):
    """Lambda (V, V) float32 (Eq. 5) from the given or freshly computed normalised geodesic distances."""
    if distances is None:
        distances = geodesic.distances(seq.rest, seq.faces)
    if np.shape(distances) != (seq.n_verts, seq.n_verts):
        raise MeshError(f"fit: distances must be ({seq.n_verts}, {seq.n_verts}), got {np.shape(distances)}")
    return jnp.asarray(sparsity.support_weights(jnp.asarray(distances, jnp.float32), d_min, d_max), jnp.float32)


def _resume(resume, opt, params, fingerprint: str, settings: dict, history: dict):
    """Parameters, optimiser state, step and path of a checkpoint (a file, or a folder's latest); fills
    ``history``."""
    path = Path(resume)
    if path.is_dir():
        path = latest_checkpoint(path)
        if path is None:
            raise MeshError(f"{resume}: no checkpoint ({_CHECKPOINT_GLOB}) to resume from")
    saved, opt_state, start = _load_checkpoint(path, opt, params, fingerprint, settings)
    if start > settings["steps"]:
        raise ValueError(f"{path}: the checkpoint is at step {start}, beyond steps={settings['steps']}")
    for k in LOSS_TERMS:
        history[k][:start] = saved.history[k][:start]
    return jax.tree_util.tree_map(jnp.asarray, saved.params), opt_state, start, path


def _checkpoint(model: Model, committed, steps: int, feats, checkpoint_dir, fingerprint: str, written: list,
                keep: int | None) -> None:
    """Write the checkpoint of ``committed`` (params, optimiser state, steps done) and forget this run's older ones
    beyond ``keep``; ``written`` lists the files this run wrote, oldest first."""
    params, opt_state, done = committed
    model.params = _finite_params(params, done, steps)
    model.train_codes = _codes(model, feats)
    path = checkpoint_path(checkpoint_dir, done)
    _save_checkpoint(path, _trimmed(model, done), opt_state, done, fingerprint)
    written.append(path)
    while keep is not None and len(written) > keep:
        written.pop(0).unlink(missing_ok=True)


def _trimmed(model: Model, done: int) -> Model:
    hist = {k: v[:done] for k, v in model.history.items()}
    return Model(model.rest, model.faces, model.scaler, model.params, model.settings, hist, model.train_seconds,
                 dict(model.timings), model.train_codes)


def _codes(model: Model, feats: np.ndarray) -> np.ndarray:
    """The training shapes' latent codes under the model's current parameters (a fresh cache: params changed)."""
    model._cache.pop("params", None)
    return model.encode_features(feats)


def _check_finite_loss(values: dict, step: int, settings: dict) -> None:
    """Stop training with a DivergenceError naming the step (1-based) and the terms, never a NaN model."""
    if np.isfinite(values["total"]):
        return
    hint = f"; learning_rate={settings['learning_rate']} may be too large" if settings["optimizer"] == "adam" else ""
    terms = ", ".join(f"{k} {values[k]:.4g}" for k in LOSS_TERMS[1:])
    raise DivergenceError(f"training diverged at step {step} of {settings['steps']}: the loss became "
                          f"{values['total']} ({terms}){hint}", step=step)


def decoded_spread(params: dict, op, X) -> float:
    """How much the network's reconstructions of scaled features X (B, V, 9) vary across the B shapes, as a share
    of how much X does: the mean over vertices and channels of the standard deviation across shapes, decoded
    over data. 0 means every shape decodes to the same features."""
    X = jnp.asarray(X)
    X_hat = decode_scaled(params, op, encode_scaled(params, op, X))
    data = float(jnp.mean(jnp.std(X, axis=0)))
    return float(jnp.mean(jnp.std(X_hat, axis=0))) / data if data > 0 else 1.0


def _warn_if_collapsed(params, op, X, steps: int) -> None:
    """A trained network that decodes every training shape alike is not an error of the input (the loss is
    finite) but is useless; say so instead of returning it silently."""
    spread = decoded_spread(jax.tree_util.tree_map(jnp.asarray, params), op, X)
    if spread < COLLAPSE_SPREAD:
        warnings.warn(f"meshae.fit: after {steps} steps the network decodes every training shape to the same "
                      f"features (their spread across shapes is {spread:.1e} of the data's): saturated tanh units or "
                      "a signal too small to pass the layers, and no gradient left to learn from. Try a smaller "
                      "learning_rate, the regularisers on (the z hinge of Eq. 7 bounds the codes), or fewer layers.",
                      RuntimeWarning, stacklevel=3)


def _finite_params(params, step: int, steps: int) -> dict:
    out = jax.tree_util.tree_map(np.asarray, jax.device_get(params))
    if not all(np.isfinite(leaf).all() for leaf in jax.tree_util.tree_leaves(out)):
        raise DivergenceError(f"training diverged at step {step} of {steps}: the parameters became non-finite",
                              step=step)
    return out


def _check_int(value, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _progress(steps: int, start: int, enabled: bool):
    from tqdm.auto import tqdm
    return tqdm(total=steps, initial=start, disable=not enabled, desc="training", unit="step")
