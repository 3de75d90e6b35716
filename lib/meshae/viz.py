"""Pictures of meshes: one mesh, a grid of frames, per-vertex heat maps, as PNG images.

Everything renders off screen with pyvista (no X server, no GPU needed) into a
:class:`Figure`, which holds the image as a numpy array, writes it as a PNG and
shows inline in Jupyter (``_repr_png_``). ``interactive=True`` asks for a rotatable
view inside a live notebook kernel where pyvista's Jupyter backend (trame) is
installed, and otherwise falls back to the static picture with one warning.

Nothing here changes pyvista's global theme: each plotter gets its own theme.
The numerical modules of meshae never import this one.

Taught in notebook 00 (``00_datasets.ipynb``).
"""

from __future__ import annotations

import functools
import importlib.util
import io
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Background of every render (a neutral white) and the default surface colour.
BACKGROUND = "white"
SURFACE_COLOR = "#a7bcd6"

#: Aliases for ``view`` besides pyvista's ``"xy"``, ``"xz"``, ``"yz"``, ``"yx"``, ``"zx"``, ``"zy"``, ``"iso"``.
VIEW_ALIASES = {"front": "xy", "back": "yx", "top": "xz", "bottom": "zx", "side": "yz", "right": "yz", "left": "zy"}

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True, eq=False)
class Figure:
    """A rendered picture.

    Attributes
    ----------
    image : (H, W, 3) uint8
        The RGB pixels (read-only).
    interactive : bool
        True when an interactive view was already displayed in the notebook; the
        figure then does not display itself again as a PNG.
    """

    image: np.ndarray
    interactive: bool = False

    def __post_init__(self):
        image = np.array(self.image, dtype=np.uint8, copy=True)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"Figure.image must have shape (H, W, 3), got {image.shape}")
        image.setflags(write=False)
        object.__setattr__(self, "image", image)

    @functools.cached_property
    def png(self) -> bytes:
        """The image encoded as PNG (with PIL, which matplotlib brings)."""
        from PIL import Image

        buffer = io.BytesIO()
        Image.fromarray(self.image, mode="RGB").save(buffer, format="PNG")
        return buffer.getvalue()

    def save(self, path) -> Path:
        """Write the PNG to ``path`` (atomically, replacing an existing file) and return it as a Path."""
        from .io import write_atomic
        return write_atomic(path, self.png)

    def _repr_png_(self):
        return None if self.interactive else self.png

    @property
    def shape(self) -> tuple:
        return self.image.shape

    def __repr__(self) -> str:
        height, width, _ = self.image.shape
        return f"Figure({width}x{height} px)"


def render_mesh(verts, faces, scalars=None, *, title=None, cmap="viridis", clim=None, scalar_bar_title=None,
                view="iso", window_size=(480, 360), show_edges=False, color=None, interactive=False,
                lighting=True) -> Figure:
    """Render one triangle mesh, optionally coloured by a per-vertex scalar field.

    Parameters
    ----------
    verts : (V, 3) float
    faces : (F, 3) int
    scalars : (V,) float, optional
        A field on the vertices, drawn as a smooth heat map (interpolated across
        triangles) with a colour bar. NaN values are drawn in grey.
    title : str, optional
        Text at the top of the picture.
    cmap : str
        A matplotlib colormap name.
    clim : (float, float), optional
        The value range mapped onto the colormap; default the field's finite min and
        max. A constant field (min == max) is shown at the colormap's middle, with the
        range value -/+ 0.5.
    scalar_bar_title : str, optional
        Label of the colour bar (its units, say).
    view : str or camera position
        ``"iso"`` (default), ``"xy"`` (x to the right, y up), ``"xz"``, ``"yz"``, ``"yx"``,
        ``"zx"``, ``"zy"``, an alias in :data:`VIEW_ALIASES` (``"front"`` is ``"xy"``), or an
        explicit pyvista camera position ``[(position), (focal point), (view up)]``.
    window_size : (int, int)
        Width and height of the picture in pixels.
    show_edges : bool
        Draw the triangle edges.
    color : colour, optional
        Surface colour when there are no scalars (default :data:`SURFACE_COLOR`).
    interactive : bool
        In a live Jupyter kernel with pyvista's trame backend: show a rotatable view
        as well. Elsewhere (here trame is not installed) the static figure is
        returned with one warning saying why; it never fails.
    lighting : bool
        Shade the surface (default). ``False`` draws flat, unlit colours: a heat map's
        pixels are then exactly the colormap's colours.

    Returns
    -------
    Figure
    """
    return render_grid([verts], faces, None if scalars is None else [scalars], titles=[title], ncols=1, clim=clim,
                       cmap=cmap, scalar_bar_title=scalar_bar_title, view=view, window_size=window_size,
                       show_edges=show_edges, color=color, interactive=interactive, lighting=lighting)


def render_grid(verts_list, faces, scalars=None, *, titles=None, ncols=None, clim=None, link_views=True,
                cmap="viridis", scalar_bar_title=None, view="iso", window_size=(480, 360), show_edges=False,
                color=None, interactive=False, lighting=True) -> Figure:
    """Render several shapes of one connectivity (frames of a sequence) side by side.

    Parameters
    ----------
    verts_list : sequence of (V, 3) float, or an (N, V, 3) array
    faces : (F, 3) int
        Shared by every shape.
    scalars : sequence of ((V,) float or None), optional
        One field per shape. The colour range is shared by all panels (one colour
        bar), so equal colours mean equal values, unless ``clim="each"``.
    titles : sequence of str, optional
        One per panel.
    ncols : int, optional
        Panels per row; default all in one row.
    clim : (float, float) or "each", optional
        The shared colour range (default: min and max over all fields), or ``"each"``
        for a range and a colour bar per panel.
    link_views : bool
        One camera for all panels, framing all shapes at once, so that motion between
        frames shows as motion in the picture (default). False frames each panel on its
        own shape.
    cmap, scalar_bar_title, view, window_size, show_edges, color, interactive, lighting
        As in :func:`render_mesh`; ``window_size`` is the size of one panel.

    Returns
    -------
    Figure
        ``ncols * window_size[0]`` by ``nrows * window_size[1]`` pixels.
    """
    import pyvista as pv

    _quiet_offscreen_warning()
    shapes, faces, fields = _checked_inputs(verts_list, faces, scalars)
    n = len(shapes)
    ncols = n if ncols is None else int(ncols)
    if ncols < 1:
        raise ValueError(f"ncols must be at least 1, got {ncols}")
    nrows = -(-n // ncols)
    titles = list(titles) if titles is not None else [None] * n
    if len(titles) != n:
        raise ValueError(f"got {len(titles)} titles for {n} meshes")
    ranges = _color_ranges(fields, clim)
    width, height = (int(s) for s in window_size)
    backend, reason = _interactive_backend() if interactive else (None, None)
    if interactive and backend is None:
        warnings.warn(f"interactive=True: showing a static image because {reason}", stacklevel=2)

    plotter = pv.Plotter(off_screen=True, shape=(nrows, ncols), border=False,
                         window_size=(width * ncols, height * nrows), theme=_theme(),
                         lighting="light kit" if lighting else "none")
    try:
        union = _union_bounds(shapes)
        for k, (points, field) in enumerate(zip(shapes, fields)):
            plotter.subplot(k // ncols, k % ncols)
            _add_shape(plotter, pv.PolyData.from_regular_faces(points, faces), field, ranges[k], k,
                       show_bar=field is not None and (clim == "each" or k == n - 1), cmap=cmap,
                       scalar_bar_title=scalar_bar_title, show_edges=show_edges, color=color, lighting=lighting)
            if titles[k]:
                plotter.add_text(str(titles[k]), position="upper_edge", font_size=11, color="black")
            _set_view(plotter.renderer, view, union if link_views else _union_bounds([points]))
        if link_views and n > 1:
            plotter.link_views()
        image = plotter.screenshot(return_img=True)
        shown = False
        if backend is not None:
            shown = _show_interactive(plotter, backend)
    finally:
        plotter.close()
    return Figure(np.asarray(image)[..., :3], interactive=shown)


def _checked_inputs(verts_list, faces, scalars):
    from .errors import MeshError

    shapes = [np.asarray(v, dtype=np.float64) for v in verts_list]
    if not shapes:
        raise MeshError("render: no meshes to render")
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"render: faces must have shape (F, 3), got {faces.shape}")
    n_verts = shapes[0].shape[0] if shapes[0].ndim == 2 else -1
    for k, points in enumerate(shapes):
        if points.ndim != 2 or points.shape != (n_verts, 3):
            raise MeshError(f"render: mesh {k} must have shape ({max(n_verts, 0)}, 3) like mesh 0, got {points.shape}")
        if not np.isfinite(points).all():
            raise MeshError(f"render: mesh {k} has non-finite coordinates")
    if faces.size and (faces.min() < 0 or faces.max() >= n_verts):
        raise MeshError(f"render: face indices must lie in [0, {n_verts}), got [{faces.min()}, {faces.max()}]")
    if scalars is None:
        fields = [None] * len(shapes)
    else:
        fields = [None if s is None else np.asarray(s, dtype=np.float64) for s in scalars]
        if len(fields) != len(shapes):
            raise MeshError(f"render: got {len(fields)} scalar fields for {len(shapes)} meshes")
        for k, field in enumerate(fields):
            if field is not None and field.shape != (n_verts,):
                raise MeshError(f"render: scalars {k} must have shape ({n_verts},) (one value per vertex), "
                                f"got {field.shape}")
    return shapes, faces, fields


def _color_ranges(fields, clim):
    """One (lo, hi) per panel: the given clim, or the min/max over all fields (per field for "each")."""
    if isinstance(clim, str):
        if clim != "each":
            raise ValueError(f"clim must be a (lo, hi) pair, None or 'each', got {clim!r}")
        return [None if f is None else _finite_range([f]) for f in fields]
    if clim is not None:
        lo, hi = (float(c) for c in clim)
        if not hi > lo:
            raise ValueError(f"clim must have lo < hi, got {clim}")
        return [(lo, hi)] * len(fields)
    present = [f for f in fields if f is not None]
    shared = _finite_range(present) if present else None
    return [shared] * len(fields)


def _finite_range(fields):
    values = np.concatenate([f[np.isfinite(f)] for f in fields])
    if values.size == 0:
        return (0.0, 1.0)
    lo, hi = float(values.min()), float(values.max())
    # a constant field: a range around it, so vtk's lookup table is not degenerate
    return (lo - 0.5, hi + 0.5) if hi == lo else (lo, hi)


def _quiet_offscreen_warning():
    """Hide VTK's 'bad X server connection' warning where there is no display.

    Off-screen rendering does not need an X server, so on a headless machine (CI, a
    notebook server) the warning is noise in every notebook's output. Only VTK's
    logger threshold for stderr changes, and only when no display is set.
    """
    if os.environ.get("DISPLAY"):
        return
    import vtk

    vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_ERROR)


def _theme():
    import pyvista as pv

    theme = pv.themes.Theme()
    theme.background = BACKGROUND
    theme.font.color = "black"
    theme.anti_aliasing = "ssaa"
    theme.show_scalar_bar = False
    return theme


def _add_shape(plotter, mesh, field, crange, k, *, show_bar, cmap, scalar_bar_title, show_edges, color, lighting):
    style = dict(show_edges=show_edges, edge_color="#333333", smooth_shading=lighting, lighting=lighting)
    if field is None:
        plotter.add_mesh(mesh, color=SURFACE_COLOR if color is None else color, **style)
        return
    mesh.point_data["scalars"] = field
    # vtk keys scalar bars by title: panels with their own range need distinct titles
    bar_title = (scalar_bar_title or "") + " " * k
    plotter.add_mesh(mesh, scalars="scalars", cmap=cmap, clim=crange, interpolate_before_map=True,
                     nan_color="#bbbbbb", show_scalar_bar=show_bar,
                     scalar_bar_args=dict(title=bar_title, color="black", vertical=True, position_x=0.85,
                                          position_y=0.1, width=0.08, height=0.8, fmt="%.3g",
                                          title_font_size=14, label_font_size=12), **style)


def _union_bounds(shapes):
    points = np.concatenate(shapes)
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])


def _set_view(renderer, view, bounds):
    """Point the camera as ``view`` says, then frame ``bounds`` (all panels' shapes when views are linked)."""
    if isinstance(view, str):
        name = VIEW_ALIASES.get(view.lower(), view.lower())
        if name not in ("xy", "xz", "yz", "yx", "zx", "zy", "iso"):
            raise ValueError(f"view must be one of xy, xz, yz, yx, zx, zy, iso, {', '.join(VIEW_ALIASES)} "
                             f"or a camera position, got {view!r}")
        renderer.camera_position = name
        renderer.reset_camera(bounds=bounds)
    else:
        renderer.camera_position = view


def _interactive_backend():
    """(backend name, None) where an interactive notebook view is possible, else (None, the reason why not)."""
    try:
        from IPython import get_ipython
    except ImportError:
        return None, "IPython is not installed"
    shell = get_ipython()
    if shell is None or not hasattr(shell, "kernel"):
        return None, "this is not a live Jupyter kernel"
    if importlib.util.find_spec("trame") is None or importlib.util.find_spec("trame_vtk") is None:
        return None, "pyvista's interactive Jupyter backend needs trame (pip install 'pyvista[jupyter]')"
    return "trame", None


def _show_interactive(plotter, backend) -> bool:
    try:
        plotter.show(jupyter_backend=backend, auto_close=False)
    except Exception as err:  # a broken widget stack must not lose the picture
        warnings.warn(f"interactive=True: showing a static image because the {backend} view failed ({err})",
                      stacklevel=3)
        return False
    return True
