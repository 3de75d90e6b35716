"""How fast the autoencoder trains: one step against this machine's floating-point floor, and whole fits.

Run: ``.venv/bin/python benchmarks/train.py [--n-verts 2200] [--n-frames 70] [--components 50]
[--repeats 20] [--fit-steps 2000] [--big-verts 10000] [--big-steps 200] [--skip-fits]``

1. At the size of the paper's SCAPE set (data_gen's articulated body at ~2.2k vertices, 70 shapes, K = 50, one
   conv layer, full batch), the median wall time of one jit-compiled training step (Eq. 8's value and
   gradient, and the Adam update; ``block_until_ready``, after warm-up).
2. The step's floating-point operations, from XLA's cost analysis of the compiled step
   (``jax.jit(step).lower(...).compile().cost_analysis()["flops"]``) and analytically: the tied fully
   connected layer dominates, z = C f and f_hat = C^T z forward and two products each backward,
   12 B K mu V flops.
3. This machine's float32 matrix-product rate (2048^3, the same run) and the floor = flops / rate; the
   ratio step time / floor (goal: within 3x). Then the six products with C that no formulation avoids, each
   timed alone at the step's shapes: their sum against the floor says how much of the goal XLA's products on
   these skinny shapes leave for everything else. And the memory side of the same roofline: the bytes the
   compiled step reads and writes (XLA's cost analysis, ``"bytes accessed"``, operands and results of every
   fused kernel), divided by this machine's rate for a fused elementwise pass at the step's array size
   (B x 9V float32): the time the step's memory traffic alone takes.
4. Whole ``meshae.fit`` calls (features, geodesics, operator, training; progress bar off) at that size with
   ``--fit-steps`` steps and at ``--big-verts`` vertices with ``--big-steps`` steps, each in a fresh
   subprocess so that its peak resident memory (``ru_maxrss``) is its own; the time split by phase
   (``Model.timings``).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from _timing import median_s as _median_s  # benchmarks/, on the path when run as a script

MU = 9


def median_s(fn, *args, repeats: int) -> float:
    return _median_s(fn, *args, repeats=repeats, warmup=3)


def matmul_flops_per_s(repeats: int) -> float:
    a = jax.random.normal(jax.random.PRNGKey(0), (2048, 2048), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (2048, 2048), jnp.float32)
    seconds = median_s(jax.jit(lambda a, b: a @ b), a, b, repeats=repeats)
    return 2 * 2048**3 / seconds


def fc_products_s(n_frames: int, n_verts: int, n_components: int, repeats: int) -> float:
    """The six products with C that every step needs (z = C f and the decoder's C-side product forward, two
    each backward), each timed alone at the step's shapes: what the step would take if nothing else cost."""
    B, W, K = n_frames, MU * n_verts, n_components
    keys = jax.random.split(jax.random.PRNGKey(2), 4)
    F, G = (jax.random.normal(k, (B, W), jnp.float32) for k in keys[:2])
    C = jax.random.normal(keys[2], (K, W), jnp.float32)
    Z = jax.random.normal(keys[3], (B, K), jnp.float32)
    products = [(lambda F, C: F @ C.T, F, C), (lambda Z, C: Z @ C, Z, C), (lambda Z, G: Z.T @ G, Z, G),
                (lambda G, C: G @ C.T, G, C), (lambda Z, C: Z @ C, Z, C), (lambda Z, F: Z.T @ F, Z, F)]
    return sum(median_s(jax.jit(fn), *args, repeats=repeats) for fn, *args in products)


def stream_bytes_per_s(n_floats: int, repeats: int) -> float:
    """This machine's memory rate for a fused elementwise pass y = 1.5 a + b over float32 arrays of
    ``n_floats`` (two reads and one write per element), the pass a memory-bound step is made of."""
    a = jnp.ones(n_floats, jnp.float32)
    b = jnp.ones(n_floats, jnp.float32)
    seconds = median_s(jax.jit(lambda a, b: 1.5 * a + b), a, b, repeats=repeats)
    return 3 * 4 * n_floats / seconds


def _cost(compiled, key: str) -> float:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get(key, np.nan))


def step_benchmark(n_verts: int, n_frames: int, n_components: int, repeats: int) -> dict:
    import data_gen
    from meshae import acap, conv, geodesic, network, sparsity
    from meshae.train import make_step, step_centres

    seq = data_gen.articulated(n_verts=n_verts, n_frames=n_frames, seed=0)
    feats = acap.features(seq.rest, seq.frames, seq.faces)
    X = jnp.asarray(acap.FeatureScaler().fit(feats).transform(feats), jnp.float32)
    lam = jnp.asarray(sparsity.support_weights(geodesic.distances(seq.rest, seq.faces)), jnp.float32)
    op = conv.neighbour_mean_operator(seq.faces, seq.n_verts)
    XX = network.stacked_input(op, X)
    optimizer = optax.adam(1e-3)
    params = network.init_params(jax.random.PRNGKey(0), seq.n_verts, n_components, 1)
    opt_state = optimizer.init(params)
    step = make_step(optimizer, {"lambda1": 0.5, "lambda2": 0.5, "theta": 5.0})
    args = (params, opt_state, op, lam, X, XX)
    centre = step_centres(params)
    grads = step.grad(params, op, lam, X, XX, centre, step.hyper)[1]
    compiled = [fn.lower(*a).compile() for fn, a in
                [(step.grad, (params, op, lam, X, XX, centre, step.hyper)),
                 (step.update, (grads, opt_state, params, optimizer))]]
    flops = sum(_cost(c, "flops") for c in compiled)
    moved = sum(_cost(c, "bytes accessed") for c in compiled)
    seconds = median_s(step, *args, repeats=repeats)
    B, V, K = n_frames, seq.n_verts, n_components
    return {"V": V, "B": B, "K": K, "step_s": seconds, "xla_flops": flops, "xla_bytes": moved,
            "analytic_fc_flops": 12.0 * B * K * MU * V}


def fit_run(n_verts: int, n_frames: int, n_components: int, steps: int) -> dict:
    """One whole meshae.fit, timed; run in a subprocess (see main) so ru_maxrss is this fit's peak."""
    import data_gen
    import meshae

    seq = data_gen.articulated(n_verts=n_verts, n_frames=n_frames, seed=0)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    model = meshae.fit(seq, n_components=n_components, steps=steps, progress=False)
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"V": seq.n_verts, "N": seq.n_frames, "K": n_components, "steps": steps, "fit_s": seconds,
            "peak_rss_mb": peak / 1024, "rss_before_fit_mb": base_rss / 1024,
            "final_loss": float(model.history["total"][-1]), **{f"t_{k}": v for k, v in model.timings.items()}}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-verts", type=int, default=2200)
    parser.add_argument("--n-frames", type=int, default=70)
    parser.add_argument("--components", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--fit-steps", type=int, default=2000)
    parser.add_argument("--big-verts", type=int, default=10000)
    parser.add_argument("--big-steps", type=int, default=200)
    parser.add_argument("--skip-fits", action="store_true")
    parser.add_argument("--fit-json", nargs=4, type=int, metavar=("V", "N", "K", "STEPS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.fit_json:
        print(json.dumps(fit_run(*args.fit_json)))
        return

    print(f"jax {jax.__version__}, devices {jax.devices()}")
    rate = matmul_flops_per_s(max(5, args.repeats // 2))
    s = step_benchmark(args.n_verts, args.n_frames, args.components, args.repeats)
    rate_after = matmul_flops_per_s(max(5, args.repeats // 2))
    rate = max(rate, rate_after)
    fc_s = fc_products_s(s["B"], s["V"], s["K"], args.repeats)
    flops = s["xla_flops"] if np.isfinite(s["xla_flops"]) else s["analytic_fc_flops"]
    floor = flops / rate
    print(f"\nOne training step, articulated body V = {s['V']}, {s['B']} shapes, K = {s['K']}, one conv layer:")
    print(f"  step time (median of {args.repeats})       {1e3 * s['step_s']:9.2f} ms")
    print(f"  flops, XLA cost analysis             {s['xla_flops'] / 1e6:9.1f} MFLOP")
    print(f"  flops, analytic (C and C^T only)     {s['analytic_fc_flops'] / 1e6:9.1f} MFLOP")
    print(f"  float32 matmul rate (2048^3)         {rate / 1e9:9.1f} GFLOP/s (best of before/after)")
    print(f"  floor = flops / rate                 {1e3 * floor:9.2f} ms")
    print(f"  step / floor                         {s['step_s'] / floor:9.2f} x")
    print(f"  the six products with C, each alone  {1e3 * fc_s:9.2f} ms "
          f"({s['analytic_fc_flops'] / fc_s / 1e9:.0f} GFLOP/s; {fc_s / floor:.2f} x the floor)")
    print(f"  step / those products                {s['step_s'] / fc_s:9.2f} x")
    bandwidth = stream_bytes_per_s(s["B"] * MU * s["V"], args.repeats)
    memory_floor = s["xla_bytes"] / bandwidth
    print(f"  bytes accessed, XLA cost analysis    {s['xla_bytes'] / 1e6:9.1f} MB")
    print(f"  memory rate (1.5 a + b, (B, 9V))     {bandwidth / 1e9:9.1f} GB/s")
    print(f"  memory floor = bytes / rate          {1e3 * memory_floor:9.2f} ms "
          f"({memory_floor / floor:.2f} x the flop floor)")
    print(f"  step / memory floor                  {s['step_s'] / memory_floor:9.2f} x")
    print(f"  => {args.fit_steps} steps: {args.fit_steps * s['step_s']:.1f} s of training")
    if args.skip_fits:
        return
    print("\nWhole meshae.fit (features, geodesics, training), each in a fresh process:")
    print(f"  {'V':>6s} {'N':>4s} {'K':>3s} {'steps':>6s} {'fit s':>8s} {'features':>9s} {'geodesic':>9s} "
          f"{'compile':>8s} {'training':>9s} {'ms/step':>8s} {'peak RSS MB':>12s} {'final loss':>11s}")
    for v, steps in [(args.n_verts, args.fit_steps), (args.big_verts, args.big_steps)]:
        out = subprocess.run([sys.executable, __file__, "--fit-json", str(v), str(args.n_frames),
                              str(args.components), str(steps)], capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        per_step = 1e3 * r["t_training"] / max(1, r["steps"] - 1)
        print(f"  {r['V']:6d} {r['N']:4d} {r['K']:3d} {r['steps']:6d} {r['fit_s']:8.1f} {r['t_features']:9.1f} "
              f"{r['t_geodesics']:9.1f} {r['t_compile']:8.1f} {r['t_training']:9.1f} {per_step:8.1f} "
              f"{r['peak_rss_mb']:12.0f} {r['final_loss']:11.4g}")


if __name__ == "__main__":
    main()
