"""meshae: mesh-based autoencoders for localized deformation components (Tan et al., AAAI 2018).

One module per idea of the paper; see the README's course map for which
notebook teaches each.
"""

from . import acap, baselines, config, conv, geodesic, io, mesh, metrics, model, sparsity
from .errors import MeshError
from .model import Model, fit
from .sequence import MeshSequence

__all__ = [
    "MeshError", "MeshSequence", "Model", "fit",
    "acap", "baselines", "config", "conv", "geodesic", "io", "mesh", "metrics", "model", "sparsity",
]
__version__ = "0.1.0"
