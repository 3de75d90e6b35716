"""Time the control-point fit of one shape (Sec. 6, Fig. 6): latent optimisation through the decoder and the solve.

Run: ``.venv/bin/python benchmarks/control.py [--verts 2200 --components 50 --points 20 --iterations 60]``.
The model has the autoencoder's shapes at the paper's SCAPE size but random weights (std 0.3, the speed does not
depend on training); its training codes are random. Prints, from one run: the time of one fit (compiled once
beforehand, as a user fitting many shapes pays it once per control-point count), per L-BFGS iteration (the
iterations that ran: at most ``--iterations``, fewer when the fit stalls), and the
floor measured in the same run: one bare prefactored solve (the forward and the backward pass each need one per
function evaluation) and one decode of the latent code; and the ratio of a fit to (iterations x that floor).
The goal (issue 6): a fit under one second at this size.
"""

from __future__ import annotations

import argparse
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

import data_gen
from meshae import acap, control, network
from meshae.model import Model


def best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--verts", type=int, default=2200)
    parser.add_argument("--components", type=int, default=50)
    parser.add_argument("--points", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    seq = data_gen.articulated(n_verts=args.verts, n_frames=4, seed=0)
    feats = acap.features(seq.rest, seq.frames, seq.faces)
    K = args.components
    params = jax.tree_util.tree_map(np.asarray, network.init_params(jax.random.PRNGKey(0), seq.n_verts, K, std=0.3))
    model = Model(rest=seq.rest, faces=seq.faces, scaler=acap.FeatureScaler().fit(feats), params=params,
                     settings={"n_components": K, "layers": 1, "weights": acap.DEFAULT_WEIGHTS},
                     train_codes=np.random.default_rng(0).normal(size=(8, K)))
    ctrl = control.farthest_point_samples(seq.rest, seq.faces, args.points)
    targets = seq.frames[-1][ctrl]
    print(f"articulated: V = {seq.n_verts}, K = {K}, {args.points} control points, {args.iterations} L-BFGS "
          f"iterations, cpus: {jax.local_device_count()} JAX device(s)")

    t = time.perf_counter()
    fit = control.fit_model(model, ctrl, targets, steps=args.iterations)
    first = time.perf_counter() - t
    fit_time = best(lambda: control.fit_model(model, ctrl, targets, steps=args.iterations), args.repeats)
    iterations = len(fit.loss)          # fewer than --iterations when the fit stalls

    solver = model.solver()
    rhs = np.random.default_rng(1).normal(size=(1, seq.n_verts, 3))
    solve_time = best(lambda: solver.solve(rhs), 20)
    decode = jax.jit(partial(control.decoder_features, control.decoder_theta(model)))
    z = jnp.zeros(K, jnp.float32)
    decode(z).block_until_ready()
    decode_time = best(lambda: decode(z).block_until_ready(), 20)
    floor = 2 * solve_time + decode_time
    print(f"\n{'':34}{'seconds':>10}")
    print(f"{'first fit (compiles)':34}{first:>10.3f}")
    print(f"{'one fit, compiled':34}{fit_time:>10.3f}")
    print(f"{'per L-BFGS iteration':34}{fit_time / iterations:>10.5f}   ({iterations} iterations ran)")
    print(f"{'floor: bare solve':34}{solve_time:>10.5f}")
    print(f"{'floor: decode z -> features':34}{decode_time:>10.5f}")
    print(f"{'floor: 2 solves + decode':34}{floor:>10.5f}")
    print(f"\nratio of one iteration to the floor: {fit_time / iterations / floor:.1f}x "
          f"(an iteration evaluates the objective and its gradient about once, more when the line search backtracks)")
    print(f"goal: one fit under 1 s: {'met' if fit_time < 1.0 else 'NOT met'} ({fit_time:.2f} s)")


if __name__ == "__main__":
    main()
