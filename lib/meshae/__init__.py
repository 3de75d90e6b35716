"""meshae: mesh-based autoencoders for localized deformation components (Tan et al., AAAI 2018).

One module per idea of the paper; see the README's course map for which
notebook teaches each.
"""

from . import (
    acap,
    analysis,
    baselines,
    config,
    control,
    conv,
    geodesic,
    io,
    mesh,
    metrics,
    model,
    sequence,
    sparsity,
    synthesis,
)
from .errors import MeshError
from .model import Model, fit
from .sequence import MeshSequence

__all__ = [
    "MeshError", "MeshSequence", "Model", "fit",
    "acap", "analysis", "baselines", "config", "control", "conv", "geodesic", "io", "mesh", "metrics", "model",
    "sequence", "sparsity", "synthesis",
]
__version__ = "0.1.0"
