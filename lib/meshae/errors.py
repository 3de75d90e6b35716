"""The one exception type for bad meshes and bad mesh files."""


class MeshError(ValueError):
    """A mesh, a mesh file or a mesh sequence that meshae cannot use.

    The message names the file (where there is one) and what is wrong with it.
    It subclasses ``ValueError`` so that callers catching the generic error still work.
    """
