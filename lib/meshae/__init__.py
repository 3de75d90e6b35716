"""meshae: mesh-based autoencoders for localized deformation components (Tan et al., AAAI 2018).

One module per idea of the paper; see the README's course map for which
notebook teaches each.
"""

from . import acap, config, conv, geodesic, io, mesh, sparsity
from .errors import MeshError
from .sequence import MeshSequence

__all__ = ["MeshError", "MeshSequence", "acap", "config", "conv", "geodesic", "io", "mesh", "sparsity"]
__version__ = "0.1.0"
