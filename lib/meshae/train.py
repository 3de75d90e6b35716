"""Training the autoencoder of Sec. 4: :func:`fit`, its two optimisers, and checkpoints that resume bitwise.

:func:`fit` minimises Eq. 8 (:mod:`meshae.network`) as the authors did: full-batch Adam (lr 1e-3), weights
N(0, 0.02^2), biases 0, 2000 steps by default, one ``jax.jit``-compiled step; float32 on the device, features
float64 outside. Every ``checkpoint_every`` steps it can write a checkpoint (the model so far, the optimiser
state and the step); ``fit(..., resume=checkpoint)`` continues from one, bitwise the run that was never
interrupted, and Ctrl-C leaves the last one on disk. A non-finite loss stops training with
:class:`DivergenceError` naming the step. The result is a :class:`meshae.Model`.

Departures from the authors' released code (none changes the model or the loss):

- float32 training with float64 features outside; a train/test split is the caller's (:func:`split_every`,
  :func:`split_random`; the released script trains on every shape).
- Checkpoints hold the Adam state and the step, so a resumed run is bitwise the uninterrupted one; a
  non-finite loss raises instead of saving a NaN model.
- Training evaluates Eq. 8 in a cheaper order (:func:`meshae.network.training_terms`): exact identities
  (linearity); only the speed changes.
- ``batch_size`` allows mini-batches (each step draws its batch from ``(seed, step)``, so resuming still
  reproduces); the default ``None`` is the authors' full batch.
- ``optimizer="lbfgs"`` (opt-in; the default is the authors' Adam) minimises the same Eq. 8 with optax's
  L-BFGS and its zoom line search, full batch: a diagnostic of what Adam leaves on the table (docs/findings.md
  compares the two). It reaches a lower loss in as many iterations, but an iteration costs several Adam steps.
- ``init="pca"`` (opt-in; one layer) starts at the linear solution instead of the authors' random weights
  (:func:`meshae.network.init_params_pca`). It is a start for Adam, which it helps on the course's meshes;
  L-BFGS from it tends to stall on the non-smooth Eq. 8.

Taught in notebook 06 (``06_training.ipynb``).
"""

from __future__ import annotations

import functools
import glob
import hashlib
import json
import re
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import acap, conv, geodesic, sparsity
from .errors import MeshError
from .model import Model, read_arrays, write_arrays
from .network import LOSS_TERMS, MU, decoded_spread, init_params, init_params_pca, stacked_input, training_terms
from .sequence import MeshSequence, SuspectFramesWarning, collapsed_to_a_point, suspect_frames
from .validate import as_sequence, check_features, check_int, check_positive

#: What :func:`fit` can minimise Eq. 8 with: the authors' Adam, or L-BFGS (a departure, opt-in).
OPTIMIZERS = ("adam", "lbfgs")
#: How :func:`fit` starts: the authors' random weights, or the linear solution (a departure, opt-in).
INITS = ("normal", "pca")
#: :func:`fit` warns when the decoded training shapes vary across shapes by less than this share of how much the
#: training features do: the network decodes every shape alike (a collapsed model). Models that learned anything
#: sit orders of magnitude above it, and so does the authors' start after a single step.
COLLAPSE_SPREAD = 1e-6
#: The names of the checkpoint files in a ``checkpoint_dir`` (:func:`checkpoint_path`).
CHECKPOINT_GLOB = "step_*.npz"


class DivergenceError(RuntimeError):
    """Training produced a non-finite loss or parameters; ``step`` is the 1-based step where it happened."""

    def __init__(self, message: str, step: int):
        super().__init__(message)
        self.step = step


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


def split_random(n: int, *, n_test: int, seed: int = 0, reference: int | None = 0) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) frame indices: ``n_test`` frames held out, drawn without replacement (seeded), the rest for
    training; frame ``reference`` (the reference shape, when it is one of the frames; None when it is not) is
    never held out. ``meshae fit --test-random N --seed S`` is this split with the reference's index.

    The paper's split for SCAPE (Sec. 6): 35 random poses of 71 held out, 36 for training. Both sorted int64
    arrays. ValueError unless 1 <= n_test and at least one frame stays for training.
    """
    n = int(n)
    if isinstance(n_test, bool) or not isinstance(n_test, (int, np.integer)):
        raise ValueError(f"split_random: n_test must be an integer, got {n_test!r}")
    if reference is not None and (isinstance(reference, bool) or not isinstance(reference, (int, np.integer))
                                  or not 0 <= reference < n):
        raise ValueError(f"split_random: reference must be a frame index in 0..{n - 1} or None, got {reference!r}")
    candidates = np.setdiff1d(np.arange(n, dtype=np.int64), [] if reference is None else [int(reference)])
    if not 1 <= n_test <= min(len(candidates), n - 1):
        raise ValueError(f"split_random: cannot hold out {n_test} of {n} frames (between 1 and "
                         f"{min(len(candidates), n - 1)}: at least one stays for training"
                         + (", the reference among them)" if reference is not None else ")"))
    test = np.sort(np.random.default_rng(seed).choice(candidates, size=int(n_test), replace=False)).astype(np.int64)
    return np.setdiff1d(np.arange(n, dtype=np.int64), test), test


# --- the optimisers -----------------------------------------------------------------------------------------

def _total(params, op, lam, X, XX, centre, hyper):
    terms = training_terms(params, op, lam, X, XX, centre=centre, **dict(hyper))
    return terms["total"], terms


# The compiled pieces of a step are module-level functions, the optimiser and the loss weights static arguments,
# not closures made per run: a second fit of the same shapes, loss weights and optimiser (a test suite, a sweep
# over seeds) reuses the compiled programs instead of compiling them again. None calls back into Python: Eq. 6's
# centres are computed on the host before each step and passed in (why, :func:`meshae.sparsity.centres`).
_loss_and_grad = jax.jit(jax.value_and_grad(_total, has_aux=True), static_argnums=6)


@functools.lru_cache(maxsize=None)
def make_optimizer(name: str, learning_rate: float | None):
    """The optax optimiser of a run, one instance per setting (so that its compiled steps are reused):
    ``optax.adam(learning_rate)``, or for "lbfgs" ``optax.lbfgs()`` (zoom line search; no learning rate)."""
    return optax.adam(learning_rate) if name == "adam" else optax.lbfgs()


@functools.partial(jax.jit, static_argnums=3)
def _adam_update(grads, opt_state, params, opt):
    updates, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


@functools.partial(jax.jit, static_argnums=(8, 9))
def _lbfgs_update(params, opt_state, value, grads, op, lam, X, XX, hyper, opt, centre):
    def objective(p):
        return _total(p, op, lam, X, XX, centre, hyper)[0]
    updates, opt_state = opt.update(grads, opt_state, params, value=value, grad=grads, value_fn=objective)
    return optax.apply_updates(params, updates), opt_state


def step_centres(params) -> np.ndarray:
    """Eq. 6's centres (K,) of the parameters' C, on the host (:func:`meshae.sparsity.centres`): what a step's
    Omega uses."""
    C = np.asarray(jax.device_get(params["C"]))
    n_verts = C.shape[1] // MU
    return sparsity.centres(C, n_verts, MU)


def make_step(opt, hyper: dict):
    """One Adam step of ``opt`` (e.g. :func:`make_optimizer`): ``step(params, opt_state, op, lam, X, XX) -> (params,
    opt_state, terms)``.

    ``terms`` are the loss terms at the parameters *before* the update (what ``value_and_grad`` evaluates), with
    Eq. 6's centres of those parameters (:func:`step_centres`). Two jit-compiled functions, the loss terms and
    gradient, then Adam's update, called one after the other: compiled as one program, XLA fuses the update into
    the gradient's products, which makes the step slower on the CPU.
    """
    frozen = tuple(sorted(hyper.items()))

    def step(params, opt_state, op, lam, X, XX):
        (_, terms), grads = _loss_and_grad(params, op, lam, X, XX, step_centres(params), frozen)
        params, opt_state = _adam_update(grads, opt_state, params, opt)
        return params, opt_state, terms

    step.hyper, step.grad, step.update = frozen, _loss_and_grad, _adam_update   # the pieces, for benchmarks/train.py
    return step


def make_lbfgs_step(opt, hyper: dict):
    """One L-BFGS iteration of ``opt`` (``optax.lbfgs()``, e.g. :func:`make_optimizer`): the same signature and
    ``terms`` as :func:`make_step`'s step.

    Each iteration evaluates Eq. 8 and its gradient at the current parameters with their own centres (Eq. 6),
    then optax's zoom line search along the L-BFGS direction with those centres held. When the line search finds
    no decrease, optax still moves to the last step size it tried, where Eq. 8 can be higher (float rounding
    decides when, so it differs between instruction sets): the logged loss then rises for a step and the search
    goes on from there. ``step.terms`` evaluates the loss terms alone, which :func:`fit` uses to refuse such a
    step when it is the last one.
    """
    frozen = tuple(sorted(hyper.items()))

    def terms(params, op, lam, X, XX):
        return _loss_and_grad(params, op, lam, X, XX, step_centres(params), frozen)[0][1]

    def step(params, opt_state, op, lam, X, XX):
        centre = step_centres(params)
        (value, before), grads = _loss_and_grad(params, op, lam, X, XX, centre, frozen)
        params, opt_state = _lbfgs_update(params, opt_state, value, grads, op, lam, X, XX, frozen, opt, centre)
        return params, opt_state, before

    step.terms, step.hyper = terms, frozen
    return step


# --- what a run is made of ----------------------------------------------------------------------------------

@dataclass
class TrainSettings:
    """Every option of :func:`fit` that decides the trained numbers, checked on construction; stored in the model
    as its ``settings`` dict (:meth:`as_dict`, in this order) and compared when resuming."""

    n_components: int
    layers: int
    weights: str
    lambda1: float
    lambda2: float
    theta: float
    d_min: float
    d_max: float
    learning_rate: float
    batch_size: int | None
    seed: int
    init_std: float
    init: str
    optimizer: str
    steps: int
    refine: int = 0

    def __post_init__(self):
        self.n_components, self.layers = check_int(self.n_components, "n_components"), check_int(self.layers, "layers")
        self.steps = check_int(self.steps, "steps", minimum=0)
        self.refine = check_int(self.refine, "refine", minimum=0)
        if self.batch_size is not None:
            self.batch_size = check_int(self.batch_size, "batch_size")
        self.learning_rate = check_positive(self.learning_rate, "learning_rate")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.optimizer == "lbfgs" and self.batch_size is not None:
            raise ValueError("optimizer='lbfgs' needs the full batch (its line search compares losses of one "
                             f"objective); got batch_size={self.batch_size}")
        self.init_std = check_positive(self.init_std, "init_std")
        if self.init not in INITS:
            raise ValueError(f"init must be one of {INITS}, got {self.init!r}")
        if self.init == "pca" and self.layers != 1:
            raise ValueError(f"init='pca' starts one convolution layer at the linear solution; got layers="
                             f"{self.layers} (the decoder's layers, tied to the encoder's, cannot all start linear)")
        for name in ("lambda1", "lambda2", "theta", "d_min", "d_max"):
            setattr(self, name, float(getattr(self, name)))
        self.seed = int(self.seed)

    def check_shapes(self, n_frames: int) -> None:
        """Refuse fewer than 2 training shapes, or a batch larger than there are."""
        if n_frames < 2:
            raise ValueError(f"fit needs at least 2 training shapes, got {n_frames}")
        if self.batch_size is not None and self.batch_size > n_frames:
            raise ValueError(f"batch_size {self.batch_size} exceeds the {n_frames} training shapes")

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def hyper(self) -> dict:
        """The weights of Eq. 8 that the loss functions take as keywords."""
        return {"lambda1": self.lambda1, "lambda2": self.lambda2, "theta": self.theta}


@dataclass
class TrainingData:
    """The fixed inputs of one training: the shapes, their unscaled features ``feats`` (N, V, 9) float64, the
    scaler, the scaled features ``X`` (N, V, 9) float32 and ``XX = stacked_input(op, X)``, the 1-ring operator
    ``op`` and Lambda ``lam`` (V, V) of Eq. 5, and the ``fingerprint`` that ties checkpoints to these data."""

    seq: MeshSequence
    feats: np.ndarray
    scaler: acap.FeatureScaler
    X: jax.Array
    XX: jax.Array
    op: conv.NeighbourMeanOperator
    lam: jax.Array
    fingerprint: str

    def batch(self, settings: TrainSettings, step: int):
        """(X, XX) of the shapes step ``step`` (0-based) trains on: all of them, or a batch drawn from (seed, step)."""
        if settings.batch_size is None:
            return self.X, self.XX
        rng = np.random.default_rng([settings.seed, step])
        rows = jnp.asarray(rng.choice(self.seq.n_frames, settings.batch_size, replace=False))
        return self.X[rows], self.XX[rows]


@dataclass
class Checkpoints:
    """Where (``folder``, None: nowhere) and how often (``every`` steps, and at the end) :func:`fit` writes
    checkpoints; ``keep``: how many of this run's own files stay (None: all). ``written`` lists them, oldest
    first; ``last`` is the newest checkpoint of the run, the one it resumed from included."""

    folder: Path | None = None
    every: int = 200
    keep: int | None = None
    written: list = field(default_factory=list)
    last: Path | None = None

    def __post_init__(self):
        if self.folder is not None:
            self.folder, self.every = Path(self.folder), check_int(self.every, "checkpoint_every")
        if self.keep is not None:
            self.keep = check_int(self.keep, "keep_checkpoints")

    def due(self, done: int, steps: int) -> bool:
        return self.folder is not None and (done % self.every == 0 or done == steps)

    def write(self, problem: TrainingData, settings: TrainSettings, params, opt_state, done: int, history: dict,
              timings: dict) -> None:
        """The checkpoint after ``done`` steps; then forget this run's older ones beyond ``keep``."""
        hist = {k: v[:done] for k, v in history.items()}
        model = _model(problem, settings, _finite_params(params, done, settings.steps), hist, timings)
        arrays = model.to_arrays()
        arrays.update({f"opt_{i:03d}": np.asarray(leaf) for i, leaf in enumerate(jax.tree_util.tree_leaves(opt_state))})
        arrays.update({"step": np.array(done, np.int64), "fingerprint": np.array(problem.fingerprint)})
        path = checkpoint_path(self.folder, done)
        write_arrays(path, arrays)
        self.written.append(path)
        self.last = path
        while self.keep is not None and len(self.written) > self.keep:
            self.written.pop(0).unlink(missing_ok=True)


# --- training -----------------------------------------------------------------------------------------------

def fit(data, n_components: int = 50, steps: int = 2000, *, seed: int = 0, layers: int = 1,
        learning_rate: float = 1e-3, batch_size: int | None = None, lambda1: float = 0.5, lambda2: float = 0.5,
        theta: float = 5.0, d_min: float = 0.2, d_max: float = 0.4, weights: str = acap.DEFAULT_WEIGHTS,
        init_std: float = 0.02, init: str = "normal", optimizer: str = "adam", refine: int = 0, features=None,
        distances=None, checkpoint_every: int = 200, checkpoint_dir=None, keep_checkpoints: int | None = None,
        resume=None, progress: bool = True) -> Model:
    """Train the autoencoder of Sec. 4 on a set of shapes and return the :class:`meshae.Model`.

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
        :func:`meshae.network.init_params_pca`; the rows of C beyond N_train, if any, are drawn with
        ``init_std``). It helps Adam; L-BFGS from it tends to stall with the regularisers on (docs/findings.md).
    refine : the model's map from a shape to its code (a departure, opt-in; 0, the authors', is the encoder
        alone): the encoder's code, then ``refine`` L-BFGS steps of :meth:`meshae.Model.fit_codes` towards the
        shape's positions. It changes no trained number, only what :meth:`meshae.Model.reconstruct` returns.
    features : precomputed unscaled ACAP features (N, V, 9) of ``data``'s frames (else computed here).
    distances : precomputed normalised geodesic distances (V, V) (else :func:`meshae.geodesic.distances`).
    checkpoint_every, checkpoint_dir : write ``checkpoint_dir/step_NNNNNN.npz`` every that many steps and at
        the end (nothing is written when ``checkpoint_dir`` is None). A folder that already holds checkpoints
        is refused unless resuming. Ctrl-C leaves the last checkpoint written (and says which it is when
        ``progress`` is on), so at most ``checkpoint_every`` steps are lost.
    keep_checkpoints : keep only this run's latest that many checkpoints (None: all). Files this run did not
        write, such as the one it resumed from, are never removed.
    resume : a checkpoint file (or a folder: its latest) to continue from; the result is bitwise the run that
        was never interrupted. Resuming with a larger ``steps`` trains a finished run further.
    progress : show a tqdm bar with the loss terms (where the output is a terminal or a notebook).

    Raises ValueError (or MeshError) for n_components < 1, fewer than 2 shapes, non-finite features, an
    unknown optimizer or L-BFGS with mini-batches, an unknown init or init="pca" with several layers, a
    checkpoint of other data or other settings;
    :class:`DivergenceError` when the loss becomes non-finite (naming the step). Warns (RuntimeWarning) when
    the trained network decodes every training shape alike (:func:`meshae.network.decoded_spread` below
    :data:`COLLAPSE_SPREAD`), a finite loss but a useless model, when a training frame has every vertex at
    one point (:func:`meshae.sequence.collapsed_to_a_point`), and when frames do not look like deformations of
    the rest shape (:class:`meshae.sequence.SuspectFramesWarning`, :func:`meshae.sequence.suspect_frames`).
    """
    started = time.perf_counter()
    seq = as_sequence(data)
    settings = TrainSettings(n_components, layers, weights, lambda1, lambda2, theta, d_min, d_max, learning_rate,
                             batch_size, seed, init_std, init, optimizer, steps, refine)
    settings.check_shapes(seq.n_frames)
    saving = Checkpoints(checkpoint_dir, checkpoint_every, keep_checkpoints)
    timings = {}
    problem = _prepare(seq, settings, features, distances, timings)
    tick = time.perf_counter()
    opt = make_optimizer(settings.optimizer, settings.learning_rate if settings.optimizer == "adam" else None)
    step_fn = (make_step if settings.optimizer == "adam" else make_lbfgs_step)(opt, settings.hyper)
    history = {k: np.full(settings.steps, np.nan) for k in LOSS_TERMS}
    params, opt_state, start = _start(problem, settings, opt, resume, saving, history)
    params = _train(problem, settings, step_fn, (params, opt_state, start), history, saving, progress, timings,
                    tick)
    model = _model(problem, settings, _finite_params(params, settings.steps, settings.steps), history, timings)
    if settings.steps > start:
        _warn_if_collapsed(model, problem, settings.steps)
    model.train_seconds = time.perf_counter() - started
    return model


def _prepare(seq: MeshSequence, settings: TrainSettings, features, distances, timings: dict) -> TrainingData:
    """The features, scaler, operator and Lambda of a run (timed into ``timings``)."""
    tick = time.perf_counter()
    feats = _training_features(seq, features, settings.weights)
    scaler = acap.FeatureScaler().fit(feats)
    X = np.asarray(scaler.transform(feats), np.float32)
    timings["features"], tick = time.perf_counter() - tick, time.perf_counter()
    lam = _support_weights(seq, distances, settings.d_min, settings.d_max)
    op = conv.neighbour_mean_operator(seq.faces, seq.n_verts)
    timings["geodesics"] = time.perf_counter() - tick
    X_all = jnp.asarray(X)
    return TrainingData(seq, feats, scaler, X_all, stacked_input(op, X_all), op, lam, _fingerprint(X, seq.faces))


def _start(problem: TrainingData, settings: TrainSettings, opt, resume, saving: Checkpoints, history: dict):
    """(params, optimiser state, steps done) to train from: the initial ones, or a checkpoint's (which also
    fills ``history`` with its steps)."""
    key = jax.random.fold_in(jax.random.PRNGKey(settings.seed), 0)
    if settings.init == "pca":
        params = init_params_pca(key, problem.X, settings.n_components, std=settings.init_std)
    else:
        params = init_params(key, problem.seq.n_verts, settings.n_components, settings.layers, std=settings.init_std)
    if resume is not None:
        return _resume(resume, problem, settings, opt, params, saving, history)
    if saving.folder is not None and latest_checkpoint(saving.folder) is not None:
        raise FileExistsError(f"{saving.folder} already holds checkpoints (e.g. {latest_checkpoint(saving.folder)}"
                              "); pass resume= to continue that run, or choose an empty folder")
    return params, opt.init(params), 0


def _train(problem: TrainingData, settings: TrainSettings, step_fn, state, history: dict, saving: Checkpoints,
           progress: bool, timings: dict, tick: float):
    """Run the steps from ``state = (params, opt_state, start)`` to ``settings.steps``, recording the loss terms in
    ``history`` and writing checkpoints; returns the final parameters. Times ``compile`` (up to the end of the
    first step, which compiles) and ``training`` (the rest) into ``timings``."""
    params, opt_state, start = state
    done = start
    bar = _progress(settings.steps, start, progress)
    try:
        for s in range(start, settings.steps):
            if s == start + 1:
                timings["compile"], tick = time.perf_counter() - tick, time.perf_counter()
            X, XX = problem.batch(settings, s)
            new_params, opt_state, terms = step_fn(params, opt_state, problem.op, problem.lam, X, XX)
            values = jax.device_get(terms)
            for k in LOSS_TERMS:
                history[k][s] = float(values[k])
            _check_finite_loss(values, s + 1, settings)
            previous, params, done = params, new_params, s + 1
            bar.update(1)
            if s % 10 == 9 or done == settings.steps:
                bar.set_postfix({k: f"{values[k]:.4g}" for k in LOSS_TERMS}, refresh=False)
            if saving.due(done, settings.steps):
                saving.write(problem, settings, params, opt_state, done, history, timings)
    except KeyboardInterrupt:
        if progress:
            kept = (f"the last checkpoint is {saving.last} (fit(..., resume=...) continues from it)" if saving.last
                    else "no checkpoint was written")
            print(f"meshae.fit: interrupted after {done} of {settings.steps} steps; {kept}", file=sys.stderr)
        raise
    finally:
        bar.close()
    if hasattr(step_fn, "terms") and done > start:
        params = _last_accepted(step_fn, problem, settings, previous, params, history)
    if "compile" not in timings:  # fewer than two steps ran
        timings["compile"], tick = time.perf_counter() - tick, time.perf_counter()
    timings["training"] = time.perf_counter() - tick
    return params


def _last_accepted(step_fn, problem: TrainingData, settings: TrainSettings, previous, params, history: dict):
    """The parameters after the last L-BFGS step, or before it if its line search failed and Eq. 8 rose (the
    terms computed as the history's own, so the returned parameters' loss is at most the last logged one, by
    construction)."""
    X, XX = problem.batch(settings, settings.steps - 1)
    final = float(step_fn.terms(params, problem.op, problem.lam, X, XX)["total"])
    return params if final <= history["total"][settings.steps - 1] else previous


def _model(problem: TrainingData, settings: TrainSettings, params: dict, history: dict, timings: dict) -> Model:
    """The model of numpy ``params``, with the training shapes' codes under them."""
    seq = problem.seq
    model = Model(seq.rest, seq.faces, problem.scaler, params, settings.as_dict(), history, timings=dict(timings))
    model.train_codes = model.encode_features(problem.feats)
    return model


def _progress(steps: int, start: int, enabled: bool):
    from tqdm.auto import tqdm
    # disable=None: tqdm turns itself off where the output is not a terminal (a log file), instead of writing
    # every refresh there
    return tqdm(total=steps, initial=start, disable=None if enabled else True, desc="training", unit="step")


# --- checks and warnings ------------------------------------------------------------------------------------

def _training_features(seq: MeshSequence, features, weights: str) -> np.ndarray:
    """The unscaled ACAP features (N, V, 9) of the training shapes: computed, or the caller's, checked."""
    collapsed = np.flatnonzero(collapsed_to_a_point(seq.frames))
    if collapsed.size:  # finite features (S = 0, an arbitrary R), so not an error, but hardly a shape to learn
        warnings.warn(f"meshae.fit: {_frames(collapsed.size)} every vertex at the same point (frames "
                      f"{collapsed[:5].tolist()}{' ...' if collapsed.size > 5 else ''}); their features carry no "
                      "rotation and stretch the scaler's range: drop them unless the collapse is meant",
                      RuntimeWarning, stacklevel=4)
    # a collapsed frame is suspect too, but said once, above
    suspect = {m: why for m, why in suspect_frames(seq.rest, seq.frames, seq.faces).items() if m not in collapsed}
    if suspect:   # trained on as given, but a scrambled or glitched export is more likely than such a shape
        count = _frames(len(suspect), "do not look like deformations", "does not look like a deformation")
        warnings.warn(f"meshae.fit: {count} of the rest shape: "
                      + "; ".join(f"frame {m}: {why}" for m, why in list(suspect.items())[:3])
                      + ("; ..." if len(suspect) > 3 else ""), SuspectFramesWarning, stacklevel=4)
    feats = acap.features(seq.rest, seq.frames, seq.faces, weights=weights) if features is None else features
    feats = check_features(feats, seq.n_verts, "fit: training features")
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


def _fingerprint(X: np.ndarray, faces: np.ndarray) -> str:
    """A hash of the training features and faces: a checkpoint resumes only on the data it was made from."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(X).tobytes())
    h.update(np.ascontiguousarray(faces).tobytes())
    return h.hexdigest()[:32]


def _check_finite_loss(values: dict, step: int, settings: TrainSettings) -> None:
    """Stop training with a DivergenceError naming the step (1-based) and the terms, never a NaN model."""
    if np.isfinite(values["total"]):
        return
    hint = f"; learning_rate={settings.learning_rate} may be too large" if settings.optimizer == "adam" else ""
    terms = ", ".join(f"{k} {values[k]:.4g}" for k in LOSS_TERMS[1:])
    raise DivergenceError(f"training diverged at step {step} of {settings.steps}: the loss became "
                          f"{values['total']} ({terms}){hint}", step=step)


def _finite_params(params, step: int, steps: int) -> dict:
    out = jax.tree_util.tree_map(np.asarray, jax.device_get(params))
    if not all(np.isfinite(leaf).all() for leaf in jax.tree_util.tree_leaves(out)):
        raise DivergenceError(f"training diverged at step {step} of {steps}: the parameters became non-finite",
                              step=step)
    return out


def _warn_if_collapsed(model: Model, problem: TrainingData, steps: int) -> None:
    """A trained network that decodes every training shape alike is not an error of the input (the loss is
    finite) but is useless; say so instead of returning it silently."""
    spread = decoded_spread(jax.tree_util.tree_map(jnp.asarray, model.params), problem.op, problem.X)
    if spread < COLLAPSE_SPREAD:
        warnings.warn(f"meshae.fit: after {steps} steps the network decodes every training shape to the same "
                      f"features (their spread across shapes is {spread:.1e} of the data's): saturated tanh units or "
                      "a signal too small to pass the layers, and no gradient left to learn from. Try a smaller "
                      "learning_rate, the regularisers on (the z hinge of Eq. 7 bounds the codes), or fewer layers.",
                      RuntimeWarning, stacklevel=3)


# --- checkpoints --------------------------------------------------------------------------------------------

def checkpoint_path(checkpoint_dir, step: int) -> Path:
    """Where :func:`fit` writes the checkpoint after ``step`` steps: ``checkpoint_dir/step_000200.npz``."""
    return Path(checkpoint_dir) / f"step_{int(step):06d}.npz"


def checkpoint_step(path) -> int | None:
    """The steps done in a checkpoint, read from its name (:func:`checkpoint_path`); None for another name."""
    found = re.fullmatch(r"step_(\d+)\.npz", Path(path).name)
    return int(found.group(1)) if found else None


def latest_checkpoint(checkpoint_dir) -> Path | None:
    """The checkpoint with the most steps in ``checkpoint_dir`` (None if there is none)."""
    paths = sorted(glob.glob(str(Path(checkpoint_dir) / CHECKPOINT_GLOB)))
    return Path(paths[-1]) if paths else None


def _resume(resume, problem: TrainingData, settings: TrainSettings, opt, params, saving: Checkpoints, history: dict):
    """Parameters, optimiser state and step of a checkpoint (a file, or a folder's latest); fills ``history``."""
    path = Path(resume)
    if path.is_dir():
        path = latest_checkpoint(path)
        if path is None:
            raise MeshError(f"{resume}: no checkpoint ({CHECKPOINT_GLOB}) to resume from")
    arrays = read_arrays(path)
    if "step" not in arrays:
        raise MeshError(f"{path}: a model file, not a training checkpoint (no optimizer state)")
    if str(arrays.get("fingerprint")) != problem.fingerprint:
        raise MeshError(f"{path}: this checkpoint was made from other training data (another mesh, other frames "
                        "or other feature settings); it cannot resume this run")
    saved = json.loads(str(arrays["settings"]))
    now = settings.as_dict()
    differ = [k for k in now if k not in ("steps", "refine") and saved.get(k) != now[k]]
    if differ:
        raise ValueError(f"{path}: the checkpoint was trained with other settings: "
                         + ", ".join(f"{k}={saved.get(k)!r} (now {now[k]!r})" for k in differ))
    model = Model.from_arrays(arrays, path)
    treedef = jax.tree_util.tree_structure(opt.init(params))
    try:
        leaves = [jnp.asarray(arrays[f"opt_{i:03d}"]) for i in range(treedef.num_leaves)]
    except KeyError as err:
        raise MeshError(f"{path}: checkpoint is missing optimizer state {err}") from None
    start = int(arrays["step"])
    if start > settings.steps:
        raise ValueError(f"{path}: the checkpoint is at step {start}, beyond steps={settings.steps}")
    for k in LOSS_TERMS:
        history[k][:start] = model.history[k][:start]
    saving.last = path
    params = jax.tree_util.tree_map(jnp.asarray, model.params)
    return params, jax.tree_util.tree_unflatten(treedef, leaves), start
