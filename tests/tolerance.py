"""Tolerances derived from floating point, for tests that compare float32 results (JAX's default) with an exact
or float64 reference, or two float32 evaluations in different orders.

A float32 sum of n terms, in any order, with or without fused multiply-adds (what differs between instruction
sets and core counts), is within gamma_n * sum|terms| of the exact sum, gamma_n = n u / (1 - n u), u = eps / 2
(Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., Sec. 3.1 and 4.2). Two such evaluations are
each within it, so within twice it of each other: :func:`sum_error` is that, n eps sum|terms| (for n eps << 1).

float64 comparisons of closed forms use relative tolerances near 1e-12, thousands of float64 epsilons (2.2e-16):
room for the O(10^3) operations each computation does, on data of size O(1).
"""

from __future__ import annotations

import numpy as np

EPS32 = float(np.finfo(np.float32).eps)


def sum_error(n: int, magnitude) -> float:
    """Bound on the difference of two float32 evaluations of a sum of ``n`` terms whose magnitudes add up to at
    most ``magnitude``: n eps magnitude."""
    return float(n * EPS32 * np.max(magnitude))


def decoded_feature_atol(model, z) -> float:
    """Bound on the difference of one scaled feature entry between two float32 decodes of the code ``z`` (K,) that
    differ only in the order of evaluation (a batch against one shape at a time).

    The first decoder layer's pre-activation at each entry is the K-term sum z C, convolved (2 mu weighted
    channels, a 1-ring mean of at most MAX_DEGREE terms, a bias): :func:`sum_error` over those terms bounds its
    rounding, and tanh' <= 1 carries it to the output. One-layer models only.
    """
    params = model.params
    if len(params["conv"]) != 1:
        raise ValueError("decoded_feature_atol covers one-layer models")
    C = np.abs(np.asarray(params["C"], np.float64))                                   # (K, 9 V)
    layer = params["conv"][0]
    w = float(np.abs(layer["w_point"]).max() + np.abs(layer["w_neighbour"]).max())
    zC = float((np.abs(np.asarray(z, np.float64)) @ C).max())                         # max sum_k |z_k C_k|
    mu = 9
    bias = float(np.abs(params["dec_b"][0]).max())
    return sum_error(model.n_components + 2 * mu + MAX_DEGREE + 1, 2 * mu * w * zC + bias)


#: Largest vertex degree of the meshes the tests decode on (data_gen's triangulations stay below it).
MAX_DEGREE = 12
