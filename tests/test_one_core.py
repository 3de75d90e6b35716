"""The library on one CPU core: training (Adam and L-BFGS), the code fitters and ``meshae fit`` finish, in a
subprocess pinned to one core, and none of them calls back into Python from a compiled program.

Why: with one usable core XLA's CPU thread pool has one thread. A host callback (``jax.pure_callback``) that reads
its argument waits for that thread, which is running the program that waits for the callback: a fit that hung
forever, without a word. The subprocess replaces JAX's callbacks by a function that raises, so a callback in any
program it traces fails the test at once, and its timeout fails the test instead of hanging on any other wait.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

#: Seconds the whole script may take: it runs in seconds, so only a hang reaches this.
TIMEOUT = 300

SCRIPT = textwrap.dedent("""
    import os, sys, tempfile
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})     # before JAX sizes its thread pool
    import jax, jax.experimental

    def refuse(*args, **kwargs):
        raise AssertionError("a host callback inside a compiled program")

    jax.pure_callback = jax.experimental.io_callback = jax.debug.callback = refuse

    import numpy as np
    import data_gen, meshae
    from meshae import baselines, cli, control, io

    bar = data_gen.twisting_bar(n_verts=150, n_frames=8, seed=0)
    for optimizer in ("adam", "lbfgs"):
        model = meshae.fit(bar, n_components=3, steps=20, optimizer=optimizer, progress=False)
        assert np.isfinite(model.history["total"]).all(), optimizer
    codes = model.fit_codes(bar.frames[:2], steps=5)
    assert np.isfinite(codes).all()
    basis = baselines.PCA(space="acap").fit(bar, 3)
    assert np.isfinite(basis.fit_codes(bar.frames[:2], steps=5)).all()
    ctrl = control.farthest_point_samples(bar.rest, bar.faces, 6)
    assert np.isfinite(control.fit_model(model, ctrl, bar.frames[3][ctrl], steps=5).positions).all()
    with tempfile.TemporaryDirectory() as tmp:
        io.save_sequence(os.path.join(tmp, "frames"), bar)
        assert cli.main(["fit", os.path.join(tmp, "frames"), "-K", "3", "--steps", "20", "--test-every", "4",
                         "--out", os.path.join(tmp, "run"), "--quiet"]) == 0
    print("one core:", sorted(os.sched_getaffinity(0)))
""")


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is a Linux call")
def test_training_fitting_and_the_command_line_finish_on_one_core():
    env = {**os.environ, "MESHAE_FAST": "1"}
    try:
        done = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True,
                              timeout=TIMEOUT)
    except subprocess.TimeoutExpired as hung:
        pytest.fail(f"still running after {TIMEOUT} s on one core (a program waiting on itself?):\n"
                    f"{str(hung.stderr)[-3000:]}")
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().startswith("one core: [") and done.stdout.count(",") == 0, done.stdout
