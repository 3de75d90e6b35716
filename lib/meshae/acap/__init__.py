"""The ACAP deformation feature of Section 3 (Gao et al. 2017) and its inverse, the reconstruction.

One module per step, one public function per equation, so that a notebook can rebuild and compare each:

1. :mod:`~meshae.acap.gradients`: :func:`edge_weights` c_ij of the rest mesh, :func:`rest_geometry` (the
   per-vertex normal matrices ``A_i = sum_j c_ij e_ij e_ij^T + normal row``, inverted once) and
   :func:`deformation_gradients` ``T_{m,i} = B_{m,i} A_i^{-1}`` (the first equation of Section 3);
2. :mod:`~meshae.acap.rotations`: :func:`polar` ``T = R S``, :func:`rotation_log` the principal rotation vector;
3. :mod:`~meshae.acap.consistency`: :func:`consistent_rotation_vectors`, breadth-first propagation then
   refinement of the 2-pi representatives;
4. :mod:`~meshae.acap.feature`: :func:`features` (N, V, 9), rotation vector and ``S00, S01, S02, S11, S12,
   S22``, and :class:`FeatureScaler`, the paper's scaling of both blocks to [-0.95, 0.95];
5. :mod:`~meshae.acap.reconstruction`: :func:`reconstruct` / :func:`reconstruction_solver`, positions back from
   features by the Laplacian system ``sum_j c_ij (p'_i - p'_j) = sum_j c_ij (T_i + T_j)/2 (p_i - p_j)``
   (factored once per rest mesh).

This package's namespace holds the public names of all five (``meshae.acap.features(...)``).

Weights (``weights=``, default ``"intrinsic_delaunay_capped"``, see :func:`edge_weights`) were chosen by
measuring the feature roundtrip (features, then reconstruct; RMS over the bounding-box diagonal) on sheets with
convex-hull slivers and on clean meshes: ``benchmarks/edge_weights.py`` prints the table of every choice.
Raw cotangents are the worst by far on slivers. Negative cotangent weights are never used raw by default:
intrinsic Delaunay flips make interior weights non-negative, negative boundary weights are clamped to zero, and
the cap bounds sliver weights.

The normal row (:func:`rest_geometry`) keeps T defined on planar 1-rings; it is exact for every global similarity
and biases general affine maps where the 1-ring spans 3D by ``omega_i (g'_i - M g_i) g_i^T A_i^{-1}``
(:func:`deformation_gradients`).

Taught in notebooks 01, 02, 03 (``01_deformation_gradient.ipynb``, ``02_axis_angle_consistency.ipynb``,
``03_features_and_reconstruction.ipynb``).
"""

from .consistency import (
    axis_angle,
    bfs_levels,
    colour_classes,
    consistency_objective,
    consistent_rotation_vectors,
    edge_classes,
    nearest_representative,
    propagate,
    refine,
)
from .feature import (
    FEATURE_CHANNELS,
    S_INDEX,
    FeatureScaler,
    check_features,
    features,
    features_from_gradients,
    frame_jumps,
    principal_features,
)
from .gradients import (
    DEFAULT_WEIGHTS,
    NORMAL_LENGTH,
    WEIGHT_CHOICES,
    RestGeometry,
    check_frames,
    check_rest_mesh,
    deformation_gradients,
    edge_weights,
    gradient_rhs,
    laplacian,
    rest_geometry,
    vertex_normals,
)
from .reconstruction import (
    ReconstructionSolver,
    gradients_from_features,
    reconstruct,
    reconstruction_rhs,
    reconstruction_solver,
    rhs_operator,
)
from .rotations import IDENTITY_ANGLE, polar, rotation_exp, rotation_log

__all__ = [
    "DEFAULT_WEIGHTS", "FEATURE_CHANNELS", "IDENTITY_ANGLE", "NORMAL_LENGTH", "S_INDEX", "WEIGHT_CHOICES",
    "FeatureScaler", "ReconstructionSolver", "RestGeometry", "axis_angle", "bfs_levels", "check_features",
    "check_frames", "check_rest_mesh", "colour_classes", "consistency_objective", "consistent_rotation_vectors",
    "deformation_gradients", "edge_classes", "edge_weights", "features", "features_from_gradients", "frame_jumps",
    "gradient_rhs", "gradients_from_features", "laplacian", "nearest_representative", "polar", "principal_features",
    "propagate", "reconstruct", "reconstruction_rhs", "reconstruction_solver", "refine", "rest_geometry",
    "rhs_operator", "rotation_exp", "rotation_log", "vertex_normals",
]
