"""The mesh convolution of Eq. 1 (Tan et al. 2018, Sec. 4), batched over shapes, in JAX.

For vertex i with 1-ring n_i1, ..., n_iD_i (D_i its degree)::

    y_i = W_point x_i + W_neighbour (1/D_i) sum_j x_{n_ij} + b            (Eq. 1)

The neighbour term is the product ``M x`` with the row-normalised adjacency
``M = D^-1 A`` (the 1-ring mean). How that product is computed decides the
training speed on a CPU (``docs/authors-code.md``, departures): a gather over a
padded (V, max_degree) table, as the authors wrote it, differentiates into a
scatter-add, slow on a CPU. Here M is
stored as a padded row table ("ELL" format: for each row its column indices
and weights) *and* M^T is stored the same way, and :func:`neighbour_mean` is a
``jax.custom_vjp`` whose backward pass is another forward product, with M^T.
Each product is ``max_degree`` gathers of whole contiguous rows of x laid out
vertex-major, (V, B d); neither direction ever scatters. Optimisation barriers
around the product keep XLA from fusing (and so recomputing, once per slot)
the producer of x into the gathers.

``benchmarks/conv.py`` times both formulations, forward and backward, against the
fully connected layer and in a whole training step.

All functions are pure: parameters are dicts of arrays, the operator is a
NamedTuple of arrays (a pytree, so it can be passed into ``jax.jit``).
Forward-mode differentiation (``jax.jvp``) of :func:`neighbour_mean` is not
supported (a ``custom_vjp`` limitation); reverse mode works to any order.

Taught in notebook 04 (``04_mesh_convolution.ipynb``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from . import mesh
from .errors import MeshError


class NeighbourMeanOperator(NamedTuple):
    """The 1-ring mean M = D^-1 A of a mesh and its transpose, as padded row tables.

    ``index[i, k]`` is the k-th column of row i of M and ``weight[i, k]`` its value
    (1/D_i); rows shorter than the widest are padded with the row's first column and
    weight 0, so a padded slot reads a value the row already uses and adds nothing
    (padding with vertex 0 would spread a NaN at vertex 0 to every padded row).
    ``index_t``/``weight_t`` hold M^T the same way (row i: the neighbours j of i,
    with weights 1/D_j). Shapes: all (V, max_degree); int32, and float32 (float64
    when JAX's x64 mode is on).
    """

    index: jax.Array
    weight: jax.Array
    index_t: jax.Array
    weight_t: jax.Array


def _row_table(m: sp.csr_matrix, width: int) -> tuple[np.ndarray, np.ndarray]:
    """A CSR matrix as (V, width) index and weight tables, padded with the row's first column and weight 0."""
    n = m.shape[0]
    counts = np.diff(m.indptr)
    first = np.arange(n)                       # an empty row pads with itself
    nonempty = counts > 0
    first[nonempty] = m.indices[m.indptr[:-1][nonempty]]
    index = np.repeat(first.astype(np.int32)[:, None], width, axis=1)
    weight = np.zeros((n, width), np.float64)   # jnp.asarray makes it float32 unless x64 is enabled
    rows = np.repeat(np.arange(n), counts)
    slots = np.arange(m.nnz) - np.repeat(m.indptr[:-1], counts)
    index[rows, slots] = m.indices
    weight[rows, slots] = m.data
    return index, weight


def neighbour_mean_operator(faces, n_verts: int) -> NeighbourMeanOperator:
    """Precompute the 1-ring mean M (Eq. 1's neighbour term) and M^T of a triangle mesh.

    faces: (F, 3) vertex indices; n_verts: V. Returns a :class:`NeighbourMeanOperator`
    whose tables are (V, max_degree). Raises :class:`meshae.MeshError` for a bad face
    array or a vertex with no neighbour (its 1-ring mean divides by D_i = 0).
    """
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise MeshError(f"faces must be an (F, 3) integer array, got shape {faces.shape} of {faces.dtype}")
    if len(faces) and (faces.min() < 0 or faces.max() >= n_verts):
        raise MeshError(f"faces index vertices {faces.min()}..{faces.max()}, outside 0..{n_verts - 1}")
    adjacency = mesh.adjacency(faces, n_verts)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    if (degree == 0).any():
        raise MeshError(f"{int((degree == 0).sum())} vertices have no neighbour (e.g. vertex "
                        f"{int(np.argmin(degree))}): their 1-ring mean in Eq. 1 divides by D_i = 0")
    mean = (sp.diags(1.0 / degree) @ adjacency).tocsr()
    mean_t = mean.T.tocsr()
    for m in (mean, mean_t):
        m.sort_indices()
    width = int(max(np.diff(mean.indptr).max(), np.diff(mean_t.indptr).max()))
    index, weight = _row_table(mean, width)
    index_t, weight_t = _row_table(mean_t, width)
    return NeighbourMeanOperator(*(jnp.asarray(a) for a in (index, weight, index_t, weight_t)))


def transposed_operator(op: NeighbourMeanOperator) -> NeighbourMeanOperator:
    """The operator of M^T (whose transpose is M again): the two tables swapped."""
    return NeighbourMeanOperator(op.index_t, op.weight_t, op.index, op.weight)


def _check_verts(op: NeighbourMeanOperator, x) -> None:
    if x.ndim < 2 or x.shape[-2] != op.index.shape[0]:
        raise MeshError(f"x must be (..., V, d) with V = {op.index.shape[0]} vertices, got shape {x.shape}")


def _row_product(index, weight, x):
    """sum_k weight[:, k] * x[..., index[:, k], :], for x (..., V, d).

    Vertex-major inside: x is moved to (V, prod(...) * d), so that each slot k is one
    gather of whole contiguous rows, whose output needs no transpose; XLA's CPU gather
    along a middle axis produces a transposed layout that costs more than the product.
    """
    weight = weight.astype(x.dtype)
    rows = jnp.moveaxis(x, -2, 0)
    shape = rows.shape
    rows = jax.lax.optimization_barrier(rows.reshape(shape[0], -1))
    out = weight[:, 0, None] * rows[index[:, 0]]
    for k in range(1, index.shape[1]):
        out = out + weight[:, k, None] * rows[index[:, k]]
    out = jax.lax.optimization_barrier(out)
    return jnp.moveaxis(out.reshape(shape), 0, -2)


@jax.custom_vjp
def _apply(op: NeighbourMeanOperator, x):
    return _row_product(op.index, op.weight, x)


def _apply_fwd(op, x):
    return _apply(op, x), op


def _apply_bwd(op, g):
    # The cotangent of the linear map x -> M x is M^T g: another forward product, never a
    # scatter. Calling _apply keeps higher-order gradients on the same fast path. The
    # operator is a constant of the mesh: no cotangent for it.
    return None, _apply(transposed_operator(op), g)


_apply.defvjp(_apply_fwd, _apply_bwd)


def neighbour_mean(op: NeighbourMeanOperator, x):
    """The 1-ring mean of Eq. 1, (M x)_i = (1/D_i) sum_j x_{n_ij}, for every vertex and shape.

    x: (..., V, d) (e.g. (B, V, d) for a batch of B shapes). Returns the same shape,
    differentiable in x (reverse mode; the gradient is M^T applied to the cotangent).
    """
    x = jnp.asarray(x)
    _check_verts(op, x)
    return _apply(op, x)


def neighbour_mean_transposed(op: NeighbourMeanOperator, x):
    """(M^T x)_i = sum_{j in N(i)} x_j / D_j: the adjoint of :func:`neighbour_mean`. x: (..., V, d)."""
    return neighbour_mean(transposed_operator(op), x)


def init_conv(key, d_in: int, d_out: int, std: float = 0.02) -> dict:
    """Parameters of one Eq. 1 layer, as the authors initialised them.

    Returns ``{"w_point": (d_out, d_in), "w_neighbour": (d_out, d_in), "b": (d_out,)}``,
    float32: weights drawn from N(0, std^2) (std = 0.02, the authors' initialisation),
    bias zero (the authors' ``edge_bias`` starts at 0).
    """
    k_point, k_neighbour = jax.random.split(key)
    return {
        "w_point": std * jax.random.normal(k_point, (d_out, d_in), jnp.float32),
        "w_neighbour": std * jax.random.normal(k_neighbour, (d_out, d_in), jnp.float32),
        "b": jnp.zeros((d_out,), jnp.float32),
    }


def _channels(x, w):
    """x w^T over the last axis, for x (..., d_in) and w (d_out, d_in).

    As one 2-D product of (prod(...), d_in) by (d_in, d_out): on the CPU, XLA runs the
    backward pass of the 3-D batched form slower than this one's.
    """
    return (x.reshape(-1, x.shape[-1]) @ w.T).reshape(x.shape[:-1] + (w.shape[0],))


def _mixed(op, x, w_point, w_neighbour, mean):
    """x W_point^T + mean(x) W_neighbour^T for x (..., V, d_in) and weights (d_out, d_in).

    The mean acts on vertices and the weights on channels, so they commute: apply the
    mean on whichever side has fewer channels.
    """
    d_out, d_in = w_neighbour.shape
    if d_out < d_in:
        neighbour = mean(op, _channels(x, w_neighbour))
    else:
        neighbour = _channels(mean(op, x), w_neighbour)
    return _channels(x, w_point) + neighbour


def conv(params: dict, op: NeighbourMeanOperator, x):
    """Eq. 1 for every vertex of every shape: y = x W_point^T + (M x) W_neighbour^T + b.

    x: (..., V, d_in) -> (..., V, d_out). Linear: the activation (tanh in the paper) is
    the caller's. ``params`` as from :func:`init_conv`.
    """
    x = jnp.asarray(x)
    _check_verts(op, x)
    return _mixed(op, x, params["w_point"], params["w_neighbour"], neighbour_mean) + params["b"]


def conv_transposed(params: dict, op: NeighbourMeanOperator, x, b, *, adjoint: bool = False):
    """The decoder's layer tied to an encoder layer: its weights transposed, its own bias.

    x: (..., V, d_out) -> (..., V, d_in); ``params`` are the *encoder* layer's
    (W_point, W_neighbour of shape (d_out, d_in)); ``b`` is the decoder layer's own bias,
    shape (d_in,). The paper (Sec. 4, "Network Structure") ties only the weights; the
    authors' released code gives every decoder layer a separate bias variable, zero at
    initialisation, and this follows it (``b`` is not ``params["b"]``, which has the
    wrong size anyway when d_in != d_out).

    adjoint=False (the authors'): x_hat_i = W_point^T x_i + W_neighbour^T mean_{N(i)} x + b,
    the same 1-ring mean M as the encoder with transposed weights.
    adjoint=True: the exact adjoint of the encoder's linear part, with M^T in place of M,
    so that <conv_lin(x), y> = <x, conv_transposed_lin(y)>. The two agree where all
    degrees are equal (M = M^T); on an irregular mesh M^T y weights neighbour j by 1/D_j
    instead of 1/D_i, so the authors' decoder is an adjoint only up to that reweighting.
    """
    x = jnp.asarray(x)
    _check_verts(op, x)
    mean = neighbour_mean_transposed if adjoint else neighbour_mean
    return _mixed(op, x, params["w_point"].T, params["w_neighbour"].T, mean) + b
