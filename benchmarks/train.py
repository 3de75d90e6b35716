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

Measured on the 2-core CPU machine, 2026-12-12 08:54 UTC (other jobs shared it; step times moved between 35 and
70 ms across runs, the matmul rate between 125 and 262 GFLOP/s):

  one step, V = 2200, 70 shapes, K = 50:  41.5 ms; XLA cost analysis 1119 MFLOP (analytic C/C^T part 832);
  matmul 244 GFLOP/s -> floor 4.6 ms; step / floor 9.0x (goal 3x: not met); 2000 steps ~83 s

       V    N   K  steps   fit s  features  geodesic  compile  training  ms/step  peak RSS MB
    2200   70  50   2000    97.1       0.7       0.7      2.3      93.4     46.7          684
   10000   70  50    200    89.7       4.6      16.1      4.6      64.3    323.2         2056

Where a step's time goes (jax.profiler trace, V = 2200): the six products with C (forward z = C f and
C^T-side decode, two each backward) ~10 ms together, because (70 x 19800) x (19800 x 50) products run at
~80 GFLOP/s, a third of the square 2048^3 rate; the gradient of C's 1-ring mean term (meshae.conv's custom
backward, fused by XLA with the transposition back to (K, V, 9) and the other contributions to dC) ~8 ms
(75 ms at V = 10,000: strided reads, which is why the step grows 7x for 4.5x the vertices); the first
layer's (B V, 18) x (18, 9) product ~6 ms (YNNPACK is slow on this skinny shape); the rest elementwise passes
of 1-2 ms each. Compiling the update together with the gradient made the step 1.9x slower (model.make_step).

Re-measured 2026-12-15 (nothing else running): step 45.3 ms, 1119 MFLOP, matmul 211 GFLOP/s, floor 5.3 ms,
step / floor 8.6x; the six products with C alone 14.0 ms (59 GFLOP/s), 2.64x the floor by themselves, so a
step within 3x would leave under 2 ms for the two convolutions, tanh, Omega and Adam: not reachable with these
products. Tried and not adopted: the 9 x 9 channel products unrolled into fused multiply-adds with a custom
VJP (faster alone, 2x on (50 x 2200, 9)): the whole step went from 45 to 87 ms.

XLA's CPU options, measured 2026-12-15 with ``XLA_FLAGS`` set for the whole run (``--skip-fits --repeats 15``;
step, step / floor, the six products alone / floor): default 38.9 ms, 9.1x, 2.53x; YNNPACK fusions off
(``--xla_cpu_experimental_ynn_fusion_type=``) 42.4 ms, 10.4x, 2.02x (the products faster, the rest slower);
``--xla_cpu_use_xnnpack=true`` 46.6 ms, 10.6x, 2.87x; ``--xla_cpu_enable_fast_math=true`` 39.5 ms, 9.5x;
``--xla_cpu_use_onednn=true`` 39.2 ms, 9.1x; ``--xla_cpu_multi_thread_eigen=false`` 35.1 ms, 8.3x, 2.25x. None
changes the picture, so the library sets no flag.

The memory side, measured 2026-12-15 (three runs): the compiled step (gradient and Adam update) moves 340.6 MB;
at 15.7-20.4 GB/s that is a memory floor of 16.7-21.7 ms, 3.9-5.1x the flop floor, and the step (39-42 ms) is
1.9-2.5x it (19.4 MB of the count is the whole (V, V) Lambda, which XLA charges to the gather of its K rows
that the centres need; without it the floor is 6 % lower). The step is bound by memory traffic, not
arithmetic: "within 3x of the flop floor" would need XLA to move under about 200-250 MB per step, fewer passes
over the (70, 19800) activations than its fusion makes.

Re-measured 2026-12-15 21:40 UTC, same code: step 40.1 ms (38.2 ms in a --skip-fits run an hour earlier),
1119 MFLOP, matmul 272.7 GFLOP/s, floor 4.1 ms, step / floor 9.8x (8.5x); the six products alone 9.9 ms, 2.40x
the floor; the memory rate came out at 31-36 GB/s this time (15.7-20.4 before), which puts the memory floor at
9.4-10.9 ms, 2.3-2.5x the flop floor, and the step at 3.4-4.3x it. So the traffic alone would not rule out 3x
on that day's machine; the products plus XLA's passes do. Whole fits: V 2200, 2000 steps, 90.7 s, peak 638 MB;
V 10000, 200 steps, 64.7 s, 1677 MB.

Re-measured 2026-12-18 02:20 UTC, same code: step 46.5 ms, 1119 MFLOP, matmul 201.2 GFLOP/s, floor 5.56 ms, step /
floor 8.4x; the six products alone 12.5 ms (2.25x the floor); memory 23.4 GB/s, memory floor 14.6 ms (2.62x the
flop floor), step 3.2x it. Whole fits: V 2200, 2000 steps, 105.3 s, peak 693 MB; V 10000, 200 steps, 70.7 s,
1892 MB.

Re-measured 2026-12-18 11:31 UTC (quiet machine), same step: 37.5 ms, matmul 266.3 GFLOP/s, floor 4.20 ms, step /
floor 8.9x; the six products alone 9.0 ms (2.15x the floor); memory 33.4 GB/s, memory floor 10.2 ms (2.43x the
flop floor), step 3.7x it. Whole fits: V 2200, 2000 steps, 87.9 s, peak 663 MB; V 10000, 200 steps, 66.8 s,
1757 MB. In every measurement since 2026-12-12, at every load, the step / floor ratio lay within 8.4-9.8x.

Tried 2026-12-15 and not adopted (old and new step compiled in one process, timed in interleaved rounds so that
the machine's drift hits both): the two products whose result is (B, K) written with the K-row operand first,
(C f^T)^T, with custom VJPs to keep that orientation in the backward pass (alone 2.8 ms either way: XLA
canonicalises it); the tied decoder layer's 1-ring mean applied after its channel product instead of before; a
vertex-major copy of C for that mean (XLA fuses the transposes back into the gathers); that copy written by a
batched product; and a channel-major first layer (its forward 2x faster alone, forward and gradient together
1.5x slower). One comparison put the first two together at 0.91 of the step, another with five variants
interleaved at 0.97-1.05: within what runs vary by, so none is in the library.

Tried 2026-12-18 and not adopted (prototypes compiled beside the library's step in one process, interleaved rounds;
another job shared the machine, so only the ratios mean anything). Alone, the (K V, 9) x (9, 9) channel products
of the decoder's first layer looked slow: 1.65 ms for a 110000 x 9 x 9 product, against 0.68 ms grouped two
vertices at a time (a (K V / 2, 18) x kron(I_2, W) product), 0.67 ms as nine fused multiply-adds and 0.39 ms
channel-major; and moving C to vertex-major for its 1-ring mean cost 2.0-2.2 ms, where the mean itself on
contiguous (V, 9 K) rows took 0.6-0.7 ms. Inside the step none of it helped: the grouped products 40-49 ms
(kron(I_4, W) 39-50 ms) against 35-49 ms for the library's step, the multiply-adds 185-229 ms (XLA fused them into
their consumers and recomputed them), and C kept vertex-major as the parameter itself, (V, 9, K), so that both
1-ring means are contiguous row gathers, 61-69 ms with einsum channel products against 45-48 ms (a broadcast-sum
form: 2.4x slower). The trace (jax.profiler, perfetto JSON) shows why separate timings mislead here: XLA runs
independent kernels of the step concurrently on the two cores, so per-kernel durations overlap and sum to more
than the step. A bound from the pieces timed alone at memory speed (the six products 12.5 ms, the channel
products and both 1-ring means about 3 ms, the first layer about 1.2 ms, five or six elementwise passes over
(70, 19800) about 3 ms, Adam 1.1 ms) is about 21 ms, 3.8x the flop floor: on this CPU even kernels that ran at
the memory rate would not bring the step within 3x, because the skinny products with C alone are 2.25x.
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
