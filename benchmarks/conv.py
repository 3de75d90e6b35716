"""Which formulation of Eq. 1's neighbour mean trains fastest: a benchmark script (not a test).

Run: ``.venv/bin/python benchmarks/conv.py [--mesh icosphere|articulated] [--n-verts 2562] [--batch 70]
[--repeats 30]``

At the size of the paper's SCAPE set (about 2.2k vertices, 70 shapes, 9 -> 9
channels; here an icosphere with 2562 vertices), it times forward + backward
(``jax.jit``, ``block_until_ready``, median of many runs after warm-up) of the
1-ring mean y = M x for each candidate, and the fully connected layer
z = C f (C of shape (50, 9 V)) on the same batch, and prints each time and its
ratio to the fully connected layer; also this machine's float32 matmul rate
(2048^3). Every candidate is first checked against a dense reference.

Each timed function is ``value_and_grad`` of the linear functional <layer(x), r>
with r an argument (a constant r would let XLA constant-fold the whole backward
pass of a linear map). Last, a whole training step (the loss of Eq. 8 with one
conv layer, tanh, the tied decoder, Omega and the Z hinge, and its gradient) with
the authors' mean and with the library's, everything else identical.

Candidates:
  padded gather   the authors' formulation: a (V, max_degree) table into x with a zero row
                  prepended, sum, divide by D_i; JAX's autodiff turns the gather into a
                  scatter-add
  segment_sum     one gather per directed edge, ``jax.ops.segment_sum`` into rows (sorted)
  BCOO matmul     ``jax.experimental.sparse.BCOO`` M @ x (V-major layout)
  dense matmul    M as a dense (V, V) matrix
  slots, autodiff the library's product (max_degree gathers of whole rows) differentiated by JAX
  meshae.conv     the same product with a custom_vjp whose backward is the same product with
                  the precomputed M^T (the library's choice)
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import trimesh
from _timing import median_s  # benchmarks/, on the path when run as a script
from jax.experimental import sparse as jsparse

from meshae import conv, mesh


def median_ms(fn, *args, repeats: int) -> float:
    """Median wall time of ``fn(*args)`` in ms, after two warm-up calls (compilation)."""
    return 1e3 * median_s(fn, *args, repeats=repeats, warmup=2)


def matmul_gflops(repeats: int) -> float:
    a = jax.random.normal(jax.random.PRNGKey(0), (2048, 2048), jnp.float32)
    f = jax.jit(lambda a, b: a @ b)
    ms = median_ms(f, a, a, repeats=max(5, repeats // 3))
    return 2 * 2048**3 / (ms * 1e-3) / 1e9


def padded_table(adjacency: sp.csr_matrix) -> np.ndarray:
    """The authors' table: row i lists i's neighbours + 1, padded with 0 (a zero row prepended to x)."""
    counts = np.diff(adjacency.indptr)
    table = np.zeros((adjacency.shape[0], counts.max()), np.int32)
    rows = np.repeat(np.arange(adjacency.shape[0]), counts)
    slots = np.arange(adjacency.nnz) - np.repeat(adjacency.indptr[:-1], counts)
    table[rows, slots] = adjacency.indices + 1
    return table


def candidates(faces: np.ndarray, n_verts: int) -> dict:
    """Name -> function x (B, V, d) -> M x, each a different formulation of the 1-ring mean."""
    adjacency = mesh.adjacency(faces, n_verts).tocsr()
    adjacency.sort_indices()
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    m = (sp.diags(1.0 / degree) @ adjacency).tocoo()
    table = jnp.asarray(padded_table(adjacency))
    inv_degree = jnp.asarray(1.0 / degree, jnp.float32)
    rows, cols = jnp.asarray(m.row, jnp.int32), jnp.asarray(m.col, jnp.int32)
    vals = jnp.asarray(m.data, jnp.float32)
    bcoo = jsparse.BCOO((vals, jnp.stack([rows, cols], axis=1)), shape=(n_verts, n_verts))
    dense = jnp.asarray(m.toarray(), jnp.float32)
    op = conv.neighbour_mean_operator(faces, n_verts)

    def padded_gather(x):
        padded = jnp.concatenate([jnp.zeros_like(x[:, :1]), x], axis=1)
        return padded[:, table].sum(axis=2) * inv_degree[:, None]

    def segment_sum(x):
        per_edge = x[:, cols] * vals[:, None]
        return jax.ops.segment_sum(per_edge.transpose(1, 0, 2), rows, n_verts,
                                   indices_are_sorted=True).transpose(1, 0, 2)

    def vertex_major(product):
        def apply(x):
            b, v, d = x.shape
            return product(x.transpose(1, 0, 2).reshape(v, b * d)).reshape(v, b, d).transpose(1, 0, 2)
        return apply

    def slots_autodiff(x):
        return conv._row_product(op.index, op.weight, x)

    return {
        "padded gather (authors)": padded_gather,
        "segment_sum": segment_sum,
        "BCOO matmul": vertex_major(lambda x: bcoo @ x),
        "dense matmul": vertex_major(lambda x: dense @ x),
        "slots, autodiff": slots_autodiff,
        "meshae.conv (custom_vjp)": lambda x: conv.neighbour_mean(op, x),
    }, m.toarray()


def test_mesh(kind: str, n_verts: int) -> tuple[np.ndarray, int]:
    """(faces, V): an icosphere (degrees 5-6) or data_gen's articulated body (irregular, degrees 4-9)."""
    if kind == "articulated":
        import data_gen

        seq = data_gen.articulated(n_verts=n_verts, n_frames=2, seed=0)
        return np.asarray(seq.faces), seq.n_verts
    subdivisions = int(np.clip(round(np.log(max(n_verts - 2, 12) / 10) / np.log(4)), 1, 6))
    sphere = trimesh.creation.icosphere(subdivisions)
    return np.asarray(sphere.faces), len(sphere.vertices)


def training_step(mean, nv: int, batch: int, d: int, k: int):
    """value_and_grad of the whole loss of Eq. 8 (one conv layer, tanh, tied decoder) with ``mean`` as M x.

    Everything but the 1-ring mean is the library's (its channel products, omega, z_penalty), so the
    two rows differ only in the formulation of the mean.
    """
    from meshae import sparsity

    def layer(x, w_point, w_neighbour, b):
        return conv._mixed(None, x, w_point, w_neighbour, lambda _, x: mean(x)) + b

    def loss(p, x, lam):
        h = jnp.tanh(layer(x, p["w_point"], p["w_neighbour"], p["b"]))
        z = h.reshape(batch, -1) @ p["c"].T
        g = (z @ p["c"]).reshape(batch, nv, d)
        x_hat = jnp.tanh(layer(g, p["w_point"].T, p["w_neighbour"].T, p["b_dec"]))
        rec = jnp.mean(jnp.sum((x_hat - x) ** 2, axis=(1, 2)))
        return rec + 0.5 * sparsity.omega(p["c"], lam) + 0.5 * sparsity.z_penalty(z)

    return jax.jit(jax.value_and_grad(loss))


def benchmark_conv(kind: str, n_verts: int, batch: int, d: int, k: int, repeats: int) -> None:
    faces, nv = test_mesh(kind, n_verts)
    degrees = mesh.degrees(faces, nv)
    key = jax.random.PRNGKey(0)
    x = jax.random.normal(key, (batch, nv, d), jnp.float32)
    r = jax.random.normal(jax.random.fold_in(key, 1), (batch, nv, d), jnp.float32)
    c = 0.02 * jax.random.normal(jax.random.fold_in(key, 2), (k, d * nv), jnp.float32)
    rz = jax.random.normal(jax.random.fold_in(key, 3), (batch, k), jnp.float32)

    fc = jax.jit(jax.value_and_grad(lambda c, f, rz: jnp.vdot(f.reshape(f.shape[0], -1) @ c.T, rz), argnums=(0, 1)))
    t_fc = median_ms(fc, c, x, rz, repeats=repeats)
    fc_fwd = median_ms(jax.jit(lambda c, f: f.reshape(f.shape[0], -1) @ c.T), c, x, repeats=repeats)

    fns, dense = candidates(faces, nv)
    reference = np.einsum("ij,bjd->bid", dense, np.asarray(x, np.float64))
    print(f"mesh: {kind}, V = {nv}, degrees {degrees.min()}..{degrees.max()}; batch {batch}, d = {d} -> {d}, "
          f"K = {k}")
    print(f"float32 matmul 2048^3: {matmul_gflops(repeats):.0f} GFLOP/s")
    print(f"{'formulation':28s} {'fwd ms':>8s} {'fwd+bwd ms':>11s} {'ratio to FC':>12s}")
    print(f"{'fully connected z = C f':28s} {fc_fwd:8.2f} {t_fc:11.2f} {1.0:12.2f}")
    for name, fn in fns.items():
        np.testing.assert_allclose(np.asarray(fn(x)), reference, rtol=1e-5, atol=1e-5, err_msg=name)
        fwd = median_ms(jax.jit(fn), x, repeats=repeats)
        both = median_ms(jax.jit(jax.value_and_grad(lambda x, r, fn=fn: jnp.vdot(fn(x), r))), x, r, repeats=repeats)
        print(f"{name:28s} {fwd:8.2f} {both:11.2f} {both / t_fc:12.2f}", flush=True)

    # a whole training step (loss of Eq. 8 and its gradient) with the authors' mean and with the library's
    key = jax.random.PRNGKey(5)
    p = {**conv.init_conv(key, d, d), "c": c, "b_dec": jnp.zeros(d)}
    lam = jnp.asarray(np.random.default_rng(0).random((nv, nv)), jnp.float32)
    x_feat = 0.9 * jnp.tanh(x)
    print(f"{'training step (Eq. 8 + grad)':28s} {'ms':>8s} {'':>11s} {'vs library':>12s}")
    steps = {name: median_ms(training_step(fns[name], nv, batch, d, k), p, x_feat, lam, repeats=repeats)
             for name in ("padded gather (authors)", "meshae.conv (custom_vjp)")}
    for name, ms in steps.items():
        print(f"  with {name:23s} {ms:8.2f} {'':>11s} {ms / steps['meshae.conv (custom_vjp)']:12.2f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", choices=["icosphere", "articulated"], default="icosphere")
    parser.add_argument("--n-verts", type=int, default=2562,
                        help="target vertex count (an icosphere has 10 * 4^s + 2)")
    parser.add_argument("--batch", type=int, default=70, help="shapes per batch (SCAPE: 70)")
    parser.add_argument("--channels", type=int, default=9)
    parser.add_argument("--components", type=int, default=50, help="K, rows of C")
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    benchmark_conv(args.mesh, args.n_verts, args.batch, args.channels, args.components, args.repeats)


if __name__ == "__main__":
    main()
