"""The command line: train a model on your own mesh sequence, reconstruct, synthesise, see the components.

``python -m meshae SUBCOMMAND ...`` or the console script ``meshae``::

    meshae fit DATA... --components K --out DIR [--steps N] [--seed S] [--layers L]
                       [--optimizer adam|lbfgs] [--init normal|pca] [--batch-size B] [--learning-rate LR]
                       [--test-every k | --train-every k | --test-random N] [--align] [--reference FILE]
                       [--no-baselines] [--splocs] [--encoder-only] [--checkpoint-every N]
                       [--resume CHECKPOINT] [--force]
    meshae reconstruct --model DIR/model.npz DATA... --out DIR2 [--fit] [--align] [--force]
    meshae synthesize --model DIR/model.npz --weights 3=1.0,7=0.5 --out new.obj [--png new.png] [--force]
    meshae components --model DIR/model.npz --out DIR3 [--force]

DATA is a folder, a glob or a list of OBJ/PLY/OFF files sharing one connectivity (:func:`meshae.io.load_sequence`).
User errors (a missing path, meshes of different connectivity, K < 1, a weight for a component that does not
exist, a model of another mesh, an output that exists) exit with status 2 and one line on stderr; a training
that diverges exits with status 1. Every file is written under a temporary name in its folder and renamed into
place, so an interrupted run leaves no truncated output; existing outputs are replaced only with ``--force``,
and an input file is never overwritten.

Latent codes of the training shapes (Sec. 5 needs their per-dimension minimum and maximum) are
``model.train_codes`` where the model holds them, else ``codes.npy`` saved next to ``model.npz`` by ``fit``.
The component analysis and synthesis here use the model's reference mesh (the first file, or ``--reference``)
as the reference shape r: Z_r = encode(reference mesh).

An unseen shape is reconstructed two ways: by the encoder (``reconstruct``'s default) or from a code fitted to
its vertex positions (``reconstruct --fit``, :meth:`meshae.Model.fit_codes`); ``fit``'s report.json gives the
held-out shapes' E_rms and STED under both, for the autoencoder and each baseline.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import re
import shlex
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from .errors import MeshError
from .sequence import SuspectFramesWarning, suspect_frames

#: Exit status for a user error (bad arguments or input) and for a training that diverged.
USER_ERROR, FAILED = 2, 1
#: File names inside a ``fit`` output folder.
MODEL_FILE, REPORT_FILE, CODES_FILE, COMPONENTS_DIR = "model.npz", "report.json", "codes.npy", "components"
#: Where ``fit`` keeps its latest training checkpoint inside the output folder (``--checkpoint-every``).
CHECKPOINTS_DIR = "checkpoints"
#: Exit status after Ctrl-C (128 + SIGINT, as shells report it).
INTERRUPTED = 130
#: ``meshae.train.OPTIMIZERS``, spelled out so that ``--help`` does not import JAX (``train.fit`` refuses others).
OPTIMIZERS = ("adam", "lbfgs")
#: ``meshae.train.INITS``, likewise.
INITS = ("normal", "pca")
#: Components drawn in the gallery picture (all are written as meshes and single PNGs).
GALLERY_SIZE = 12
#: Long side in pixels of a single picture (synthesize --png, a component's PNG) and of one gallery panel; the
#: short side is 3/4 of it, and the picture stands upright for an upright mesh (meshae.viz.render_mesh).
PICTURE_SIZE, GALLERY_PANEL_SIZE = 720, 480
#: --view choices besides an up axis such as +y (meshae.viz.check_view takes them all).
VIEWS = ("auto", "iso", "xy", "xz", "yz", "yx", "zx", "zy")


class UsageError(Exception):
    """A bad command line: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    # Whole option names only: the command printed after Ctrl-C replaces --resume by name, and an abbreviation
    # (--res, --comp) would also stop meaning the same option the day another option shares its prefix.
    def __init__(self, *args, **kwargs):
        super().__init__(*args, allow_abbrev=False, **kwargs)

    def error(self, message):
        raise UsageError(f"{self.prog}: {message}")


def main(argv=None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); returns the exit status (0 on success)."""
    parser, args = build_parser(), None
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        args = parser.parse_args(argv)
        args.argv = argv
        if args.command is None:
            parser.print_help()
            return USER_ERROR
        args.run(args)
    except SystemExit as exit_:      # --help
        return int(exit_.code or 0)
    except (UsageError, MeshError, ValueError, OSError) as err:   # OSError: missing, existing, unwritable paths
        print(f"meshae: error: {_one_line(err)}", file=sys.stderr)
        return USER_ERROR
    except KeyboardInterrupt:
        done, command = _resume_hint(args)
        print(f"meshae: interrupted{done} (files are renamed into place only when complete)"
              + (f"; continue with:\n  {command}" if command else ""), file=sys.stderr)
        return INTERRUPTED
    except RuntimeError as err:   # DivergenceError and other failures of a run that was set up correctly
        print(f"meshae: failed: {_one_line(err)}", file=sys.stderr)
        return FAILED
    return 0


def _resume_hint(args) -> tuple[str, str]:
    """For a training interrupted by Ctrl-C: the last checkpoint and the steps it holds, and the command that
    continues from it ("" when there is none). The checkpoint is the newest in DIR/checkpoints, else the one the
    run resumed from."""
    if args is None or not getattr(args, "training", False):   # Ctrl-C before training started
        return "", ""
    from . import train as training

    folder = args.out / CHECKPOINTS_DIR
    checkpoint = training.latest_checkpoint(folder) if args.checkpoint_every and folder.is_dir() else None
    if checkpoint is None and args.resume is not None:
        checkpoint = training.latest_checkpoint(args.resume) if args.resume.is_dir() else args.resume
    if checkpoint is None:
        return ("; nothing was saved" + (" (--checkpoint-every 0)" if not args.checkpoint_every else
                                         f" (the first checkpoint comes after {args.checkpoint_every} steps)"), "")
    step = training.checkpoint_step(checkpoint)
    held = f", after {step} of {args.steps} steps," if step is not None else ""
    kept, skip = [], False
    for a in args.argv:   # the same command line with its --resume replaced
        if skip or a == "--resume":
            skip = not skip
            continue
        if not a.startswith("--resume="):
            kept.append(a)
    return (f"; the last checkpoint{held} is {checkpoint}",
            f"meshae {shlex.join(kept + ['--resume', str(checkpoint)])}")


def _one_line(err) -> str:
    return " ".join(str(err).split())


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of every subcommand (each has ``--help``)."""
    parser = _Parser(prog="meshae", description="Mesh-based autoencoders for localized deformation components "
                     "(Tan et al., AAAI 2018): train on a mesh sequence, reconstruct, synthesise, analyse.")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    for add in (_add_fit, _add_reconstruct, _add_synthesize, _add_components):
        add(sub)
    return parser


def _add_fit(sub) -> None:
    p = sub.add_parser("fit", help="train a model on a mesh sequence", description="Train the autoencoder on "
                       "DATA and write DIR/model.npz, DIR/report.json and DIR/components/ (ranked components).")
    p.add_argument("data", nargs="+", metavar="DATA", help="a folder, a glob, or mesh files (OBJ/PLY/OFF) that "
                   "share one connectivity; the first file is the reference mesh (a folder's rest.<ext> if it has one) "
                   "unless --reference names one")
    p.add_argument("--components", "-K", type=_positive_int, required=True, metavar="K",
                   help="latent dimension K (the paper: 50)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder (must not exist or "
                   "be empty, unless --force)")
    _add_training_options(p)
    _add_split_options(p)
    p.add_argument("--align", action="store_true", help="remove rigid motion first: rotate and translate each "
                   "shape onto the reference (Procrustes), as the paper does for Swing and Jumping")
    p.add_argument("--reference", type=Path, metavar="FILE", help="the reference mesh (default: the first file)")
    p.add_argument("--checkpoint-every", type=_count, default=200, metavar="N", help="every N steps keep the "
                   f"training state in DIR/{CHECKPOINTS_DIR}/ (the latest only; 0: never), so that Ctrl-C or a crash "
                   "loses at most N steps; after Ctrl-C the command that continues from it is printed (default 200)")
    p.add_argument("--resume", type=Path, metavar="CHECKPOINT", help="continue the run that wrote CHECKPOINT (a "
                   f"file, or a folder such as DIR/{CHECKPOINTS_DIR}: its latest), with the same DATA and options; "
                   "--steps counts from the start, so a larger --steps trains a finished run further. The result is "
                   "bitwise the run that was never interrupted")
    p.add_argument("--no-baselines", dest="baselines", action="store_false", help="skip the linear baselines "
                   "(by default report.json also gives E_rms of PCA on positions and PCA on ACAP features at the "
                   "same K, fitted on the same training shapes, to compare the autoencoder with)")
    p.add_argument("--splocs", action="store_true", help="also fit SPLOCS (Neumann et al. 2013, the reference "
                   "defaults) on positions and on ACAP features with K components on the training shapes, the "
                   "sparse localized baselines of the paper's Table 1, and give their E_rms too (slower than the "
                   "PCA baselines, and more so on large meshes)")
    p.add_argument("--encoder-only", action="store_true", help="on the held-out shapes, report only the "
                   "reconstructions by each method's own map (the encoder, a baseline's projection), not those from "
                   "codes fitted to the shapes' positions (an optimisation per held-out shape and method)")
    _view_option(p)
    _common(p)
    p.set_defaults(run=cmd_fit)


def _add_training_options(p) -> None:
    """fit's options of the optimisation itself."""
    p.add_argument("--steps", type=_positive_int, default=2000, help="optimiser steps (default 2000, the authors' "
                   "for Adam)")
    p.add_argument("--optimizer", choices=OPTIMIZERS, default="adam", help="adam (default, the authors') or "
                   "lbfgs (L-BFGS with a line search: a lower loss in as many steps, each costing several of Adam's)")
    p.add_argument("--batch-size", type=_positive_int, metavar="B", help="Adam on B training shapes per step, "
                   "drawn afresh at every step (seeded by --seed), instead of all of them (the authors' full batch, "
                   "the default): a step's time grows with B, for sequences of many frames. Not with lbfgs")
    p.add_argument("--learning-rate", type=_positive_float, metavar="LR", help="Adam's learning rate (default "
                   "1e-3, the authors'); lbfgs takes its step lengths from its line search")
    p.add_argument("--init", choices=INITS, default="normal", help="normal (default, the authors' random "
                   "weights) or pca (start where the network's linear part is PCA of the training features, "
                   "squashed by the decoder's tanh; one layer only; a better start for adam on most meshes, not for "
                   "lbfgs)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initialisation, of the batches and of "
                   "--test-random's draw (default 0)")
    p.add_argument("--layers", type=_positive_int, default=1, help="convolution layers (default 1, the authors'; "
                   "more layers are harder to train and generalised worse on the course's meshes)")
    p.add_argument("--refine", type=_count, default=0, metavar="K", help="the model's own map from a shape to its "
                   "code: the encoder's code, then K L-BFGS steps towards the shape's positions (default 0, the "
                   "authors': the encoder alone); changes no trained number, only reconstructions")


def _add_split_options(p) -> None:
    """fit's train/test splits (one at most; none: train on every shape)."""
    split = p.add_mutually_exclusive_group()
    split.add_argument("--test-every", type=_positive_int, metavar="k", help="hold out every k-th shape (shapes "
                       "k-1, 2k-1, ...) for testing; report.json gives E_rms and STED on them")
    split.add_argument("--train-every", type=_positive_int, metavar="k", help="train on every k-th shape "
                       "(0, k, 2k, ...) and test on the rest: the paper's split for Swing (k = 10)")
    split.add_argument("--test-random", type=_positive_int, metavar="N", help="hold out N shapes drawn at random "
                       "(seeded by --seed; the reference mesh, when it is one of the shapes, always stays in "
                       "training) and train on the rest: the paper's split for SCAPE (N = 35 of 71)")


def _add_reconstruct(sub) -> None:
    p = sub.add_parser("reconstruct", help="encode and decode meshes with a trained model",
                       description="Encode and decode each input mesh (seen in training or not; with --fit, fit its "
                       "code instead of encoding it) and write the reconstructions into DIR2 under the input file "
                       "names.")
    p.add_argument("--model", required=True, type=Path, help="a model.npz written by `meshae fit`")
    p.add_argument("data", nargs="+", metavar="DATA", help="a folder, a glob, or mesh files on the model's mesh")
    p.add_argument("--out", required=True, type=Path, metavar="DIR2", help="output folder")
    p.add_argument("--align", action=argparse.BooleanOptionalAction, default=None, help="align each input "
                   "rigidly onto the model's reference before encoding, and move the output back (default: as "
                   "the model was fitted, with or without --align)")
    p.add_argument("--refine", type=_count, metavar="K", help="refine the encoder's code by K L-BFGS steps towards "
                   "each shape's positions (default: as the model was fitted, `meshae fit --refine`)")
    p.add_argument("--fit", action="store_true", help="instead of the encoder's code, fit each shape's code to its "
                   "vertex positions (L-BFGS through the decoder and the ACAP solve, meshae.Model.fit_codes): the "
                   "search starts from the encoder's code and keeps the closest shape it finds, at the cost of an "
                   "optimisation per shape")
    _common(p)
    p.set_defaults(run=cmd_reconstruct)


def _add_synthesize(sub) -> None:
    p = sub.add_parser("synthesize", help="make a new shape from weighted components (Eq. 9)",
                       description="Synthesise a shape: z_s,i = Z_r,i + (Z_ih - Z_r,i) w_i for the components "
                       "given (Eq. 9), decoded and written as a mesh.")
    p.add_argument("--model", required=True, type=Path, help="a model.npz written by `meshae fit`")
    p.add_argument("--weights", required=True, type=_weights, metavar="I=W,...",
                   help="latent index = weight, comma separated, e.g. 3=1.0,7=0.5 (indices as in components/)")
    p.add_argument("--out", required=True, type=Path, help="the mesh to write (.obj, .ply or .off)")
    p.add_argument("--png", type=Path, help="also render the shape to this PNG")
    _view_option(p)
    _common(p)
    p.set_defaults(run=cmd_synthesize)


def _add_components(sub) -> None:
    p = sub.add_parser("components", help="render the component gallery of a trained model",
                       description="Write each component's representative mesh, its strength render and a "
                       "gallery, ranked strongest first.")
    p.add_argument("--model", required=True, type=Path, help="a model.npz written by `meshae fit`")
    p.add_argument("--out", required=True, type=Path, metavar="DIR3", help="output folder")
    _view_option(p)
    _common(p)
    p.set_defaults(run=cmd_components)


def _common(p):
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _view_option(p):
    p.add_argument("--view", type=_view, default="auto", metavar="VIEW", help="how the pictures look at the mesh: "
                   "auto (default: from the reference mesh's principal axes, its longest axis up, facing its widest "
                   "side; a longest axis along x stays across), an up axis (+y, -z, ...: that axis up, facing the "
                   f"widest side) or a fixed view ({', '.join(VIEWS[1:])}: pyvista's, xz is x right, z up)")


def _view(text: str) -> str:
    """An argparse type: a --view meshae.viz accepts, kept as the text."""
    from . import viz
    try:
        viz.check_view(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"view must be {', '.join(VIEWS)}, an up axis ({', '.join(viz.UP_AXES)}) "
                                         f"or one of {', '.join(viz.VIEW_ALIASES)}, got {text!r}") from None
    return text


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and np.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _int_at_least(minimum: int):
    """An argparse type: an integer >= ``minimum``, with a one-line message otherwise."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value
    return parse


_count, _positive_int = _int_at_least(0), _int_at_least(1)


def _weights(text: str) -> dict:
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        index, sep, weight = item.partition("=")
        try:
            if not sep:
                raise ValueError
            i, w = int(index), float(weight)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item!r} is not INDEX=WEIGHT (e.g. 3=1.0)") from None
        if i in out:
            raise argparse.ArgumentTypeError(f"component {i} is given twice")
        if not np.isfinite(w):
            raise argparse.ArgumentTypeError(f"the weight of component {i} must be finite, got {weight!r}")
        out[i] = w
    if not out:
        raise argparse.ArgumentTypeError("no weights given (e.g. 3=1.0,7=0.5)")
    return out


# --- subcommands ---------------------------------------------------------------------------------------------

def cmd_fit(args) -> None:
    """``meshae fit``: load, (align), split, train, and write model, codes, report and component gallery."""
    from . import metrics

    _check_fit_options(args)
    out = _check_fresh(args.out, args.force, allowed=_resumed_checkpoints(args.out, args.resume))
    started = time.perf_counter()
    seq, fit_warnings = _load_for_fit(args)
    train, test = _split(args, seq.n_frames)
    loaded = time.perf_counter()
    _say(args, f"fit: {seq.n_frames} shapes of {seq.n_verts} vertices ({len(train)} training, {len(test)} held "
               f"out), K={args.components}, {args.steps} {args.optimizer} steps from the {args.init} start")
    model, training_warnings, final_checkpoint = _train(args, seq, train, out)
    fit_warnings += training_warnings
    trained = time.perf_counter()
    # the model file remembers the alignment, so that reconstruct treats new shapes as the training shapes were
    model = dataclasses.replace(model, settings={**model.settings, "align": bool(args.align)})
    codes = model.encode(seq.frames[train])
    error = {"train": metrics.e_rms(seq.frames[train], model.decode(codes))}
    if len(test):
        error["test"] = metrics.e_rms(seq.frames[test], model.reconstruct(seq.frames[test]))
    mean_shape = _mean_shape_errors(seq, train, test)
    worse = _worse_than_mean_shape(error["train"], mean_shape["train"])
    if worse:
        fit_warnings.append(worse)
        print(f"meshae: warning: {_one_line(worse)}", file=sys.stderr)
    _save_model(model, codes, out)
    comps = _write_components(model, codes, out / COMPONENTS_DIR, args.quiet, args.view)
    written = time.perf_counter()
    linear, methods = (_baseline_errors(seq, train, test, args.components, args.splocs) if args.baselines
                       else (None, {}))
    baselined = time.perf_counter()
    held_out = (_held_out_errors({"autoencoder": model, **methods}, seq, test, args.quiet, not args.encoder_only)
                if len(test) else None)
    report = {**_run_summary(args, seq, train, test, model, final_checkpoint),
              "e_rms": error, "e_rms_mean_shape": mean_shape, "e_rms_note": E_RMS_NOTE,
              "seconds": {"load": loaded - started, "train": trained - loaded, "baselines": baselined - written,
                          "held_out": time.perf_counter() - baselined, "total": time.perf_counter() - started},
              "components": [_component_summary(c) for c in comps]}
    for key, value in (("baselines", linear), ("held_out", held_out), ("warnings", fit_warnings)):
        if value:
            report[key] = value
    _write_atomic(out / REPORT_FILE, (json.dumps(report, indent=1) + "\n").encode())
    _say_fit_results(args, error, mean_shape, comps, linear, held_out, time.perf_counter() - started)


#: report.json's explanation of its E_rms entries.
E_RMS_NOTE = ("1000 ||A - A'||_F / sqrt(3 N V), each shape's translation removed, in the files' units (x 1000); "
              "e_rms_mean_shape: the same for the training shapes' mean shape taken for every shape, the error of a "
              "model that has learnt nothing")


def _check_fit_options(args) -> None:
    """fit's options that contradict each other (before anything is read)."""
    if args.init == "pca" and args.layers != 1:
        raise UsageError(f"--init pca starts one convolution layer at the linear solution; got --layers {args.layers}")
    if args.splocs and not args.baselines:
        raise UsageError("--splocs adds to the baselines that --no-baselines leaves out: give one of them")
    if args.optimizer == "lbfgs" and (args.batch_size or args.learning_rate):
        raise UsageError("--optimizer lbfgs uses every training shape and takes its step lengths from its line "
                         f"search: drop {'--batch-size' if args.batch_size else '--learning-rate'}")


def _load_for_fit(args):
    """The sequence fit trains on (aligned with --align), and the warnings about its frames (said on stderr now,
    by file name)."""
    from . import acap, io, mesh

    seq = io.load_sequence(_data_arg(args.data), rest=args.reference)
    try:   # the rest mesh's faces, vertices and 1-rings, checked now and named by file, not later as "rest mesh"
        acap.rest_geometry(seq.rest, seq.faces)
    except MeshError as err:
        raise MeshError(f"{io.rest_file(_data_arg(args.data), rest=args.reference)}: {err}") from None
    if args.align:
        seq = type(seq)(seq.name, seq.faces, seq.rest, mesh.align(seq.frames, seq.rest), seq.parts)
    files = io.frame_files(_data_arg(args.data), rest=args.reference)
    said = [f"meshae fit: {files[m]}: {why}; it is trained on as it is" for m, why in
            suspect_frames(seq.rest, seq.frames, seq.faces).items()]
    for text in said:
        print(f"meshae: warning: {text}", file=sys.stderr)
    return seq, said


def _reference_index(args) -> int | None:
    """Which of the frame files is the reference mesh (None: a rest file that is not a frame)."""
    from . import io

    files = io.frame_files(_data_arg(args.data), rest=args.reference)
    reference = io.rest_file(_data_arg(args.data), rest=args.reference)
    return next((i for i, f in enumerate(files) if os.path.samefile(f, reference)), None)


def _split(args, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) shape indices from --test-every, --train-every or --test-random (none: train on all)."""
    from . import train as training

    if args.test_every:
        if args.test_every > n:
            raise UsageError(f"--test-every {args.test_every} holds out none of the {n} shapes (it holds out shapes "
                             f"{args.test_every - 1}, {2 * args.test_every - 1}, ...)")
        test = np.arange(args.test_every - 1, n, args.test_every, dtype=np.int64)
        train = np.setdiff1d(np.arange(n), test)
    elif args.train_every:
        train, test = training.split_every(n, args.train_every)
    elif args.test_random:
        if args.test_random > n - 2:
            raise UsageError(f"--test-random {args.test_random} leaves {max(n - args.test_random, 0)} of the {n} "
                             "shapes for training; fit needs at least 2")
        train, test = training.split_random(n, n_test=args.test_random, seed=args.seed,
                                            reference=_reference_index(args))
    else:
        train, test = np.arange(n), np.arange(0)
    if len(train) < 2:
        raise ValueError(f"only {len(train)} of the {n} shapes are left for training; fit needs at least 2")
    if args.batch_size and args.batch_size > len(train):
        raise UsageError(f"--batch-size {args.batch_size} is more than the {len(train)} training shapes")
    return train, test


def _train(args, seq, train, out: Path):
    """Train on ``seq``'s shapes ``train`` with checkpoints in ``out``: (model, the library's warnings as text,
    the checkpoint kept)."""
    from . import train as training

    checkpoints = out / CHECKPOINTS_DIR if args.checkpoint_every else None
    if args.force:   # an earlier run's checkpoints in the folder being replaced: not this run's to resume
        _remove_checkpoints(out / CHECKPOINTS_DIR, keep=args.resume)
    args.training = True   # from here on, Ctrl-C leaves checkpoints to continue from (_resume_hint)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        model = training.fit(seq.subset(train), args.components, args.steps, seed=args.seed, layers=args.layers,
                             optimizer=args.optimizer, init=args.init, refine=args.refine, progress=not args.quiet,
                             batch_size=args.batch_size,
                             **({"learning_rate": args.learning_rate} if args.learning_rate else {}),
                             checkpoint_dir=checkpoints, checkpoint_every=args.checkpoint_every or 1,
                             keep_checkpoints=1, resume=args.resume)
    ours = [w for w in caught if str(w.message).startswith("meshae.")]
    final_checkpoint = training.latest_checkpoint(checkpoints) if checkpoints else None
    if checkpoints:   # the folder keeps the latest only, the one resumed from included when it lies there
        _remove_checkpoints(checkpoints, keep=final_checkpoint)
    for w in caught:
        if w not in ours:   # other libraries' warnings pass through as they would have
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    said = [str(w.message) for w in ours   # suspect frames: said when loading, by file name
            if not issubclass(w.category, SuspectFramesWarning)]
    for text in said:   # shown even with --quiet: the model may be useless
        print(f"meshae: warning: {_one_line(text)}", file=sys.stderr)
    return model, said, final_checkpoint


def _run_summary(args, seq, train, test, model, final_checkpoint) -> dict:
    """report.json's description of the run: data, split, settings, loss, checkpoints."""
    return {
        "data": [str(d) for d in args.data], "name": seq.name, "n_verts": seq.n_verts, "n_faces": seq.n_faces,
        "n_shapes": seq.n_frames, "train": train.tolist(), "test": test.tolist(), "align": bool(args.align),
        "split": _split_name(args),
        "reference": str(args.reference) if args.reference else "first file (or the folder's rest file)",
        "settings": model.settings,
        "loss": {k: {"first": float(v[0]), "last": float(v[-1]), "min": float(np.min(v))}
                 for k, v in model.history.items() if len(v)},
        "resumed_from": str(args.resume) if args.resume else None,
        "checkpoint": str(final_checkpoint) if final_checkpoint else None,
    }


def _split_name(args) -> str:
    if args.test_random:
        return f"--test-random {args.test_random} --seed {args.seed}"
    for option in ("test_every", "train_every"):
        if getattr(args, option):
            return f"--{option.replace('_', '-')} {getattr(args, option)}"
    return "none: every shape trained on"


def _say_fit_results(args, error, mean_shape, comps, linear, held_out, seconds: float) -> None:
    """fit's last lines: E_rms of the model, the mean shape and the baselines; what was written."""
    out = args.out
    test_text = f", held out {error['test']:.3f}" if "test" in error else ""
    dead = sum(c.distance == 0 for c in comps)
    dead_text = f" ({dead} do nothing: their latent never moves)" if dead else ""
    _say(args, f"fit: E_rms training {error['train']:.3f}{test_text} (the mean shape: {mean_shape['train']:.3f}"
               f"{', held out ' + format(mean_shape['test'], '.3f') if 'test' in mean_shape else ''}; in the files' "
               f"units x 1000); wrote {out / MODEL_FILE}, {out / REPORT_FILE} and {len(comps)} components{dead_text} "
               f"in {out / COMPONENTS_DIR} ({seconds:.1f} s)")
    if linear is not None:
        split, which = ("test", "held out") if "test" in error else ("train", "training")
        _say(args, f"fit: linear baselines at K={linear['n_components']}, E_rms {which}: PCA on positions "
                   f"{linear['pca_positions'][split]:.3f}, PCA on ACAP features {linear['pca_acap'][split]:.3f}")
        if args.splocs:
            _say(args, f"fit: SPLOCS at K={linear['splocs_components']}, E_rms {which}: on positions "
                       f"{linear['splocs_positions'][split]:.3f}, on ACAP features "
                       f"{linear['splocs_acap'][split]:.3f}")
    if held_out is not None and not args.encoder_only:
        _say(args, "fit: held out, E_rms encoded / fitted: " + ", ".join(
            f"{METHOD_NAMES[name]} {r['encoded']['e_rms']:.3f} / {r['fitted']['e_rms']:.3f}"
            for name, r in held_out.items() if name in METHOD_NAMES))


def _worse_than_mean_shape(model_error: float, mean_shape_error: float) -> str | None:
    """The warning for a model whose training E_rms is above the mean shape's (None when it is not above)."""
    if not model_error > mean_shape_error:
        return None
    return (f"meshae fit: the model reconstructs its training shapes worse than their mean shape does (E_rms "
            f"{model_error:.3f} against {mean_shape_error:.3f}), so it describes them worse than no model at all, "
            "and its components may mean nothing either. More --steps, --init pca or another K may help; "
            "docs/findings.md says what each changes")


def _mean_shape_errors(seq, train, test) -> dict:
    """E_rms of the training shapes' mean (centroids removed) taken as the reconstruction of every shape."""
    from . import metrics

    frames = seq.frames - seq.frames.mean(axis=1, keepdims=True)
    mean = frames[train].mean(axis=0)
    out = {"train": metrics.e_rms(frames[train], np.broadcast_to(mean, frames[train].shape))}
    if len(test):
        out["test"] = metrics.e_rms(frames[test], np.broadcast_to(mean, frames[test].shape))
    return out


def _baseline_errors(seq, train, test, n_components: int, splocs: bool = False) -> tuple[dict, dict]:
    """E_rms of PCA on positions and PCA on scaled ACAP features fitted on the training shapes, at the model's K
    (at most the number of training shapes, as many directions as exist): the linear bases the course compares
    the autoencoder with (notebook 06's generalisation table), on the user's own data. With ``splocs``, also SPLOCS on
    positions and on ACAP features with the model's K (a sparse dictionary may have more components than shapes):
    the paper's own baselines (notebook 09). Returns the report's entry and the fitted methods by name."""
    from . import baselines

    k = min(n_components, len(train))
    out = {"n_components": k, "note": "PCA around the training mean, fitted on the training shapes; E_rms as "
           "for the autoencoder"}
    methods = [("pca_positions", baselines.PCA(space="positions"), k), ("pca_acap", baselines.PCA(space="acap"), k)]
    if splocs:
        out["splocs_components"] = n_components
        out["splocs_note"] = ("SPLOCS (Neumann et al. 2013) with the reference defaults, fitted on the training "
                              "shapes; unseen shapes by least-squares weights")
        methods += [("splocs_positions", baselines.SPLOCS(space="positions"), n_components),
                    ("splocs_acap", baselines.SPLOCS(space="acap"), n_components)]
    fitted = {name: method.fit(seq.subset(train), n) for name, method, n in methods}
    for name, method in fitted.items():
        out[name] = _method_errors(method, seq, train, test)
    return out, fitted


def _method_errors(method, seq, train, test) -> dict:
    from . import metrics

    out = {"train": metrics.e_rms(seq.frames[train], method.reconstruct(seq.frames[train]))}
    if len(test):
        out["test"] = metrics.e_rms(seq.frames[test], method.reconstruct(seq.frames[test]))
    return out


#: The methods of report.json's ``held_out``, as fit's last line names them.
METHOD_NAMES = {"autoencoder": "autoencoder", "pca_positions": "PCA on positions", "pca_acap": "PCA on ACAP "
                "features", "splocs_positions": "SPLOCS on positions", "splocs_acap": "SPLOCS on ACAP features"}
#: report.json's explanation of its ``held_out`` entry.
HELD_OUT_NOTE = ("each method on the held-out shapes under two protocols: encoded, the method's own map from a shape "
                 "to its code (the autoencoder's encoder, a linear basis's projection: e_rms and baselines above); "
                 "fitted, the code fitted to the shape's vertex positions (meshae.Model.fit_codes and the baselines' "
                 "fit_codes). e_rms as above; sted: STED (meshae.metrics.sted) of the held-out shapes taken as one "
                 "sequence in file order, each reconstruction first moved onto its shape's centroid (the "
                 "reconstruction's translation is free), null for a single held-out shape")


def _held_out_errors(methods: dict, seq, test, quiet: bool, fit: bool = True) -> dict:
    """report.json's ``held_out``: :func:`meshae.metrics.held_out` of each method (by :data:`METHOD_NAMES` name)
    on the shapes ``test`` (:data:`HELD_OUT_NOTE`)."""
    from . import metrics

    truth = seq.frames[test]
    out = {"note": HELD_OUT_NOTE + ("" if fit else "; fitted left out (--encoder-only)")}
    for name, method in methods.items():
        def codes_of(frames, method=method, name=name):
            return np.concatenate([method.fit_codes(f) for f in _progress(frames, f"fitting {METHOD_NAMES[name]}",
                                                                            quiet)])
        out[name] = metrics.held_out(method, truth, seq.faces, fit=fit, codes_of=codes_of)
    return out


def cmd_reconstruct(args) -> None:
    """``meshae reconstruct``: decode(encode(mesh)) for each input (with --fit: decode(fit_codes(mesh))), written
    under the input's file name."""
    from . import io, mesh

    model = _load_model(args.model)
    refine = model.settings.get("refine", 0) if args.refine is None else args.refine
    if (args.fit or refine) and getattr(model, "train_codes", None) is None:   # the fit's prior: codes.npy
        model = dataclasses.replace(model, train_codes=_load_codes(model, args.model))
    paths = _input_files(args.data)
    names = [p.name for p in paths]
    if len(set(names)) != len(names):
        raise ValueError("two inputs share a file name; reconstructions are written under the input names")
    out = _output_folder(args.out, [args.out / n for n in names], args.force, inputs=paths)
    seq = io.load_sequence(paths)
    _check_model_mesh(model, seq.n_verts, seq.faces, paths[0])
    frames = seq.frames
    aligned = bool(model.settings.get("align", False))
    if args.align is None and aligned:
        _say(args, "reconstruct: aligning each input onto the reference first, as the model was fitted with --align "
                   "(--no-align skips this)")
    if args.align is None:
        args.align = aligned
    if args.align:
        rotation, shift = mesh.rigid_transforms(frames, model.rest)
        frames = np.einsum("nij,nvj->nvi", rotation, frames) + shift[:, None]
    recon = model.decode(_fitted_codes(model, args, frames)) if args.fit else model.reconstruct(frames, refine)
    recon += (frames.mean(axis=1) - recon.mean(axis=1))[:, None]   # the decode's free translation: the input's
    if args.align:   # back to where the inputs were
        recon = np.einsum("nji,nvj->nvi", rotation, recon - shift[:, None])
    for name, verts in zip(_progress(names, "writing", args.quiet), recon):
        _write_mesh(out / name, verts, model.faces)
    _say(args, f"reconstruct: wrote {len(names)} meshes to {out}")


def cmd_synthesize(args) -> None:
    """``meshae synthesize``: Eq. 9 with the given weights around the reference mesh, written as a mesh."""
    from . import synthesis

    targets = [args.out] + ([args.png] if args.png else [])
    _check_extension(args.out)
    if args.png and args.png.suffix.lower() != ".png":   # so also never the --out mesh
        raise UsageError(f"--png {args.png}: the render is a PNG image; name it .png")
    for t in targets:
        if os.path.realpath(t) == os.path.realpath(_model_file(args.model)):
            raise FileExistsError(f"{t} is the model file; write the shape elsewhere")
        if t.exists() and not args.force:
            raise FileExistsError(f"{t} exists; pass --force to replace it")
    model = _load_model(args.model)
    codes = _load_codes(model, args.model)
    shape = synthesis.synthesize(model, args.weights, codes=codes, reference=_reference_code(model))
    _write_mesh(args.out, shape.positions, model.faces)
    if args.png:
        from . import viz
        title = ", ".join(f"{i}={w:g}" for i, w in shape.weights.items())
        figure = viz.render_mesh(shape.positions, model.faces, title=f"synthesised: {title}", view=args.view,
                                 view_from=model.rest, window_size=PICTURE_SIZE)
        _write_atomic(args.png, figure.png)
    _say(args, f"synthesize: wrote {', '.join(map(str, targets))}")


def cmd_components(args) -> None:
    """``meshae components``: the ranked gallery of a model's components."""
    model = _load_model(args.model)
    codes = _load_codes(model, args.model)
    out = _check_fresh(args.out, args.force)
    if out.is_dir():   # --force replaces a gallery, never mixes one into a folder of frames
        from . import io
        others = sorted(p.name for p in out.iterdir() if p.suffix.lower() in io.MESH_EXTENSIONS
                        and not re.fullmatch(r"rank\d+_dim\d+\.obj", p.name))
        if others:
            raise FileExistsError(f"{out} holds mesh files that are not components ({', '.join(others[:3])}"
                                  f"{', ...' if len(others) > 3 else ''}); loaded as a sequence, the folder would take "
                                  "the components for frames: write them to another folder")
    comps = _write_components(model, codes, out, args.quiet, args.view)
    _say(args, f"components: wrote {len(comps)} components to {out}")


# --- pieces ------------------------------------------------------------------------------------------------

def _fitted_codes(model, args, frames) -> np.ndarray:
    """reconstruct --fit: each shape's code fitted to its positions (one progress step per shape)."""
    _say(args, f"reconstruct: fitting a code to each of the {len(frames)} shapes (--fit)")
    return np.concatenate([model.fit_codes(f) for f in _progress(frames, "fitting codes", args.quiet)])


def _reference_code(model) -> np.ndarray:
    return model.encode(model.rest)[0]


def _write_components(model, codes, folder: Path, quiet: bool, view="auto"):
    """components(model) around the reference mesh, written to ``folder``: per rank ``rankNN_dimI.obj`` and
    ``.png`` (strength heat map), ``gallery.png`` (the strongest :data:`GALLERY_SIZE`) and ``components.json``.
    Every picture is taken along ``view`` (--view), chosen from the reference mesh, so all from one side."""
    from . import analysis, viz

    comps = analysis.components(model, reference=_reference_code(model), codes=codes)
    folder.mkdir(parents=True, exist_ok=True)
    width = max(2, len(str(len(comps) - 1)))
    top = max(float(comps[0].strength.max()), 1e-12)
    written = set()
    for c in _progress(comps, "rendering components", quiet):
        stem = f"rank{c.rank:0{width}d}_dim{c.index}"
        written |= {f"{stem}.obj", f"{stem}.png"}
        _write_mesh(folder / f"{stem}.obj", c.positions, model.faces)
        figure = viz.render_mesh(c.positions, model.faces, c.strength, clim=(0.0, top), scalar_bar_title="strength",
                                 title=f"rank {c.rank}: latent {c.index} ({c.extreme}), distance {c.distance:.3g}",
                                 view=view, view_from=model.rest, window_size=PICTURE_SIZE)
        _write_atomic(folder / f"{stem}.png", figure.png)
    shown = comps[:GALLERY_SIZE]
    grid = viz.render_grid([c.positions for c in shown], model.faces, [c.strength for c in shown],
                           titles=[f"#{c.rank}: latent {c.index}" for c in shown], clim=(0.0, top),
                           scalar_bar_title="strength", ncols=min(4, len(shown)), view=view, view_from=model.rest,
                           window_size=GALLERY_PANEL_SIZE)
    _write_atomic(folder / "gallery.png", grid.png)
    _write_atomic(folder / "components.json",
                  (json.dumps([_component_summary(c) for c in comps], indent=1) + "\n").encode())
    for stale in folder.glob("rank*_dim*.*"):   # left by an earlier run with other K (replaced with --force)
        if stale.name not in written and stale.suffix in (".obj", ".png"):
            stale.unlink()
    return comps


def _component_summary(c) -> dict:
    return {"rank": c.rank, "index": c.index, "distance": c.distance, "center": c.center, "extreme": c.extreme,
            "latent_value": float(c.latent[c.index]), "reference_value": float(c.reference_latent[c.index])}


def _save_model(model, codes, out: Path) -> None:
    model.save(out / MODEL_FILE, overwrite=True)   # Model.save writes a temporary file and renames it
    if getattr(model, "train_codes", None) is None:
        buffer = _npy_bytes(np.asarray(codes, np.float64))
        _write_atomic(out / CODES_FILE, buffer)


def _npy_bytes(array) -> bytes:
    import io as _io
    buffer = _io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def _model_file(path: Path) -> Path:
    """--model names the file or the fit folder holding it."""
    return path / MODEL_FILE if path.is_dir() else path


def _load_model(path: Path):
    from .model import Model
    return Model.load(_model_file(path))


def _load_codes(model, model_path: Path) -> np.ndarray:
    codes = getattr(model, "train_codes", None)
    if codes is not None:
        return np.asarray(codes)
    folder = model_path if model_path.is_dir() else model_path.parent
    path = folder / CODES_FILE
    if not path.is_file():
        raise MeshError(f"{path}: missing; the training codes of {model_path} (written by `meshae fit`) are needed "
                        "for the components' ranges")
    try:
        codes = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise MeshError(f"{path}: not a readable codes file: {err}") from None
    if codes.ndim != 2 or codes.shape[1] != model.n_components or not np.isfinite(codes).all():
        raise MeshError(f"{path}: codes of shape {codes.shape} do not belong to {model_path} "
                        f"(K = {model.n_components})")
    return codes


def _check_model_mesh(model, n_verts: int, faces: np.ndarray, where) -> None:
    if n_verts != model.n_verts or faces.shape != model.faces.shape or not np.array_equal(faces, model.faces):
        raise MeshError(f"{where}: the model was trained on another mesh (V={model.n_verts}, F={len(model.faces)}); "
                        f"this one has V={n_verts}, F={len(faces)}" + (", same sizes but other faces"
                        if n_verts == model.n_verts and faces.shape == model.faces.shape else ""))


def _data_arg(data):
    return data[0] if len(data) == 1 else [Path(d) for d in data]


def _input_files(data) -> list[Path]:
    """The mesh files DATA names, in order: a folder's mesh files (natural order, its rest file included), a
    glob's matches, or the files given."""
    from . import io
    if len(data) == 1 and Path(data[0]).is_dir():
        folder = Path(data[0])
        files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in io.MESH_EXTENSIONS
                 and not p.name.startswith(".")]
        if not files:
            raise MeshError(f"{folder}: no mesh files (.obj, .ply, .off) in this folder")
        return io.natural_order(files)
    out = []
    for d in data:
        matches = (io.natural_order(glob.glob(str(d))) if glob.has_magic(str(d))
                   else [Path(d)])
        if not matches:
            raise MeshError(f"{d}: no files match this pattern")
        for p in matches:
            if p.is_dir():
                raise MeshError(f"{p} is a folder; give one folder, or mesh files and globs only")
            if not p.is_file():
                raise MeshError(f"{p}: no such file")
        out += matches
    return out


def _check_fresh(folder: Path, force: bool, allowed=()) -> Path:
    """Refuse an output folder that holds anything but ``allowed`` names (unless ``force``) or that cannot be
    made (a file in its path, no permission), before the inputs are read or a model trained; it is created when
    the first file is, so a run that fails leaves no folder behind."""
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{folder} exists and is not a folder")
    if folder.is_dir() and any(p.name not in allowed for p in folder.iterdir()) and not force:
        raise FileExistsError(f"{folder} exists and is not empty; pass --force to replace what is in it")
    missing = [p for p in [folder, *folder.parents] if not p.exists()]
    try:   # make the missing folders and take them away again: the one sure test that they can be made
        for p in reversed(missing):
            p.mkdir()
    except OSError as err:
        raise OSError(f"{folder}: cannot create the output folder ({err.strerror or err})") from None
    finally:
        for p in missing:
            if p.is_dir():
                p.rmdir()
    if folder.is_dir() and not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"{folder}: cannot write into the output folder")
    return folder


def _resumed_checkpoints(out: Path, resume) -> tuple:
    """The names in ``out`` that resuming may find there without --force: the checkpoint folder of an interrupted
    run, when the checkpoint resumed from is inside it (nothing else of that run was written yet)."""
    if resume is None:
        return ()
    checkpoints = (out / CHECKPOINTS_DIR).resolve()
    resume = Path(resume).resolve()
    return (CHECKPOINTS_DIR,) if resume == checkpoints or resume.parent == checkpoints else ()


def _remove_checkpoints(folder: Path, keep) -> None:
    """Remove the training checkpoints (``step_*.npz``) in ``folder``, except ``keep`` (the one resumed from, or a
    folder: then its latest, which resuming reads)."""
    from . import train as training

    if not folder.is_dir():
        return
    keep = None if keep is None else Path(keep)
    if keep is not None and keep.is_dir():
        keep = training.latest_checkpoint(keep)
    for p in folder.glob(training.CHECKPOINT_GLOB):   # the library's own pattern for its checkpoint files
        if keep is None or not p.samefile(keep):
            p.unlink()


def _output_folder(folder: Path, targets, force: bool, inputs=()) -> Path:
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{folder} exists and is not a folder")
    sources = {os.path.realpath(p) for p in inputs}
    for t in targets:
        if os.path.realpath(t) in sources:
            raise FileExistsError(f"{t} is an input file; write the reconstructions to another folder")
        if t.exists() and not force:
            raise FileExistsError(f"{t} exists; pass --force to replace it")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _check_extension(path: Path) -> str:
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("obj", "ply", "off"):
        raise ValueError(f"{path}: the mesh format is chosen by the extension: .obj, .ply or .off")
    return fmt


def _write_atomic(path: Path, data: bytes) -> None:
    """Every file the commands write goes through meshae.io's temporary-name-then-rename writer."""
    from . import io
    io.write_atomic(path, data)


def _write_mesh(path: Path, verts, faces) -> None:
    """One mesh file (format by extension), with meshae.io's exact float64 writers, atomically."""
    from . import io
    io.save_mesh(path, verts, faces, overwrite=True)       # the command has checked --force already


def _progress(items, desc: str, quiet: bool):
    from tqdm.auto import tqdm
    return tqdm(items, desc=desc, disable=quiet, leave=False)


def _say(args, text: str) -> None:
    if not args.quiet:
        print(text, file=sys.stderr)


__all__ = ["build_parser", "main"]
