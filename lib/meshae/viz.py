"""Pictures of meshes: one mesh, a grid of frames, per-vertex heat maps, as PNG images.

Everything renders off screen with pyvista (no X server, no GPU needed) into a
:class:`Figure`, which holds the image as a numpy array, writes it as a PNG and
shows inline in Jupyter (``_repr_png_``). ``interactive=True`` asks for a rotatable
view inside a live notebook kernel where pyvista's Jupyter backend (trame) is
installed, and otherwise falls back to the static picture with one warning.

The camera follows the mesh itself by default (``view="auto"``, :func:`view_axes`): its
principal axes, longest up and facing its widest side, whichever coordinate axis the mesh
was modelled with up; ``view`` overrides it with an up axis or a fixed view. Every picture
is framed so that the mesh fills it.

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

#: pyvista's named views as (screen right, screen up): "xy" is x to the right, y up, seen from +z.
_NAMED_VIEWS = {"xy": ((1, 0, 0), (0, 1, 0)), "yx": ((0, 1, 0), (1, 0, 0)), "xz": ((1, 0, 0), (0, 0, 1)),
                "zx": ((0, 0, 1), (1, 0, 0)), "yz": ((0, 1, 0), (0, 0, 1)), "zy": ((0, 0, 1), (0, 1, 0)),
                "iso": ((-1, 1, 0), (-1, -1, 2))}

#: ``view`` strings that fix the up axis and leave the rest to the mesh, e.g. ``"+y"`` for a y-up scan.
UP_AXES = {f"{sign}{name}": float(f"{sign}1") * np.eye(3)[k] + 0.0 for k, name in enumerate("xyz") for sign in "+-"}

#: Principal axes whose spreads (standard deviations) differ by less than this fraction count as tied: across
#: them the shape is round (a tube's cross-section, a sphere), so which directions the eigen-solver returns there
#: is set by the triangulation, not the shape, and the mesh's own coordinate axes are used instead.
AXIS_TIE = 0.05

#: Default long side of a panel in pixels; the short side is 3/4 of it.
PANEL_LONG_SIDE = 480

#: Fraction of the free part of a panel (less the title and colour bar) that the mesh's picture spans.
FILL = 0.92

_TITLE_FONT_SIZE = 11
_BAR_LEFT = 0.84   # the colour bar's left edge, as a fraction of the panel's width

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
                view="auto", window_size=None, show_edges=False, color=None, interactive=False,
                lighting=True, view_from=None) -> Figure:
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
    view : str, 3-vector or camera position
        ``"auto"`` (default): the view follows the mesh's own shape (:func:`view_axes`): its
        longest principal axis vertical, the camera along its shortest one, facing its widest
        side, so that a body scanned y-up or z-up stands upright; a longest axis along the
        mesh's x axis stays horizontal (a bar, a flag). ``"+y"``, ``"-z"`` (any of
        :data:`UP_AXES`) or an up vector ``(ux, uy, uz)``: that direction up, the camera still
        facing the mesh's widest side. ``"xy"`` (x to the right, y up, seen from +z),
        ``"xz"``, ``"yz"``, ``"yx"``, ``"zx"``, ``"zy"``, ``"iso"`` or an alias in
        :data:`VIEW_ALIASES` (``"front"`` is ``"xy"``): pyvista's fixed views. All these are
        framed so that the mesh fills :data:`FILL` of the panel, clear of the title and the
        colour bar. An explicit pyvista camera position ``[(position), (focal point), (view
        up)]`` is used as it is.
    window_size : (int, int), int or None
        Width and height of the picture in pixels; an int is the long side, the short side 3/4
        of it, upright (portrait) when the mesh is taller than wide in the view (by more than
        :data:`AXIS_TIE`); None (default) is :data:`PANEL_LONG_SIDE`.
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
    view_from : (V, 3) float or sequence of them, optional
        The shapes whose principal axes choose an ``"auto"`` (or up-axis) view, when not the
        rendered ones: a model's rest mesh, say, so that every picture of its shapes is taken
        from the same side. Same connectivity as ``faces``.

    Returns
    -------
    Figure
    """
    return render_grid([verts], faces, None if scalars is None else [scalars], titles=[title], ncols=1, clim=clim,
                       cmap=cmap, scalar_bar_title=scalar_bar_title, view=view, window_size=window_size,
                       show_edges=show_edges, color=color, interactive=interactive, lighting=lighting,
                       view_from=view_from)


def render_grid(verts_list, faces, scalars=None, *, titles=None, ncols=None, clim=None, link_views=True,
                cmap="viridis", scalar_bar_title=None, view="auto", window_size=None, show_edges=False,
                color=None, interactive=False, lighting=True, view_from=None) -> Figure:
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
    cmap, scalar_bar_title, view, window_size, show_edges, color, interactive, lighting, view_from
        As in :func:`render_mesh`; ``window_size`` is the size of one panel. The view
        (``"auto"`` or an up axis) is chosen once, from all the shapes (or ``view_from``),
        so that every panel is seen from the same side.

    Returns
    -------
    Figure
        ``ncols`` panels wide and ``nrows`` panels high.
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
    axes, (width, height) = _plan_view(view, shapes, faces, window_size, view_from)
    region = _free_region(height, titled=any(titles), bar=any(f is not None for f in fields))
    backend, reason = _interactive_backend() if interactive else (None, None)
    if interactive and backend is None:
        warnings.warn(f"interactive=True: showing a static image because {reason}", stacklevel=2)

    plotter = pv.Plotter(off_screen=True, shape=(nrows, ncols), border=False,
                         window_size=(width * ncols, height * nrows), theme=_theme(),
                         lighting="light kit" if lighting else "none")
    try:
        for k, (points, field) in enumerate(zip(shapes, fields)):
            plotter.subplot(k // ncols, k % ncols)
            _add_shape(plotter, pv.PolyData.from_regular_faces(points, faces), field, ranges[k], k,
                       show_bar=field is not None and (clim == "each" or k == n - 1), cmap=cmap,
                       scalar_bar_title=scalar_bar_title, show_edges=show_edges, color=color, lighting=lighting)
            if titles[k]:
                plotter.add_text(str(titles[k]), position="upper_edge", font_size=_TITLE_FONT_SIZE, color="black")
            if axes is None:   # an explicit camera position, used as it is
                plotter.renderer.camera_position = check_view(view)
            else:
                _frame(plotter.renderer, axes, shapes if link_views else [points], width / height, region)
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
    if hi == lo:
        return (lo - 0.5, hi + 0.5)
    # both ends rounded to a hundredth of the span's decade, so that the colour bar's evenly spaced labels are
    # round numbers (a field from -0.99999 to 0.99998 labels its middle 0, not -5.95e-06); the colours move by
    # at most half that hundredth
    step = 10.0 ** np.floor(np.log10(hi - lo)) / 100
    nice = (float(np.round(lo / step) * step), float(np.round(hi / step) * step))
    return nice if nice[1] > nice[0] else (lo, hi)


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
                     # the bar's top (and its title above it) below the panel's title line
                     scalar_bar_args=dict(title=bar_title, color="black", vertical=True, position_x=_BAR_LEFT,
                                          position_y=0.06, width=0.08, height=0.7, fmt="%.3g",
                                          title_font_size=12, label_font_size=12), **style)


def check_view(view):
    """``view`` in a canonical form: ``"auto"``, a pyvista view name (aliases resolved), a unit up
    vector (a (3,) array) or a camera position (three 3-vectors), as :func:`render_mesh` takes it.

    Raises
    ------
    ValueError
        Naming the choices, for anything else.
    """
    if isinstance(view, str):
        name = VIEW_ALIASES.get(view.lower(), view.lower())
        if name == "auto" or name in _NAMED_VIEWS:
            return name
        if name in UP_AXES:
            return UP_AXES[name].copy()
        raise ValueError(f"view must be auto, {', '.join(_NAMED_VIEWS)}, {', '.join(VIEW_ALIASES)}, an up axis "
                         f"({', '.join(UP_AXES)}), an up vector or a camera position, got {view!r}")
    if hasattr(view, "to_list"):   # a pyvista CameraPosition, as ``plotter.camera_position`` returns
        view = view.to_list()
    try:
        array = np.asarray(view, dtype=np.float64)
    except (TypeError, ValueError):
        array = None
    if array is not None and array.shape == (3, 3) and np.isfinite(array).all():
        return [tuple(float(c) for c in row) for row in array]
    if array is None or array.shape != (3,) or not np.isfinite(array).all() or not np.linalg.norm(array) > 0:
        raise ValueError(f"view must be a name, an up vector (3 finite numbers, not all 0) or a camera position "
                         f"[(position), (focal point), (view up)], got {view!r}")
    return array / np.linalg.norm(array)


def view_axes(verts_list, faces=None, view="auto"):
    """The camera's axes for ``view`` on these shapes: rows (right, up, toward), orthonormal and right-handed,
    ``toward`` pointing from the mesh to the camera.

    ``"auto"`` uses the principal axes of the shapes' surfaces: the eigenvectors of their area-weighted
    covariance, each shape about its own centroid (so motion between frames does not count as shape), averaged
    over the shapes; without faces, of the vertices. The camera looks along the shortest axis, so it faces the
    widest side; the longest axis is up, unless it runs nearer the mesh's x axis than its y and z axes: x then
    stays across the picture, as it does in both the y-up and the z-up conventions, and the middle axis is up.
    Axes tied in spread (:data:`AXIS_TIE`) are replaced by the mesh's coordinate axes that span the same
    directions, up preferring z, then y, then x, and right preferring x. Up and right point to the positive side
    of the coordinate axis each lies nearest, so a mesh modelled y-up or z-up comes out head up. The result does
    not depend on the order of the vertices or faces; a rigid rotation of the input rotates the axes with it, up
    to their signs (and to the x rule above): the same picture, perhaps turned half a turn or seen from behind.

    An up vector (or :data:`UP_AXES` name) fixes up; right is then the longest principal direction across it.
    A named view returns pyvista's axes for it.
    """
    spec = check_view(view)
    if isinstance(spec, str) and spec != "auto":
        right, up = (np.asarray(a, dtype=np.float64) for a in _NAMED_VIEWS[spec])
        right, up = right / np.linalg.norm(right), up / np.linalg.norm(up)
        return np.stack([right, up, np.cross(right, up)])
    if isinstance(spec, list):
        raise ValueError("view_axes: a camera position fixes the camera itself; it has no automatic axes")
    shapes = [np.asarray(v, dtype=np.float64) for v in verts_list]
    faces = np.zeros((0, 3), dtype=np.int64) if faces is None else np.asarray(faces, dtype=np.int64)
    cov = sum(_surface_covariance(points, faces) for points in shapes) / len(shapes)
    return _auto_axes(cov) if isinstance(spec, str) else _axes_with_up(cov, spec)


def _surface_covariance(points, faces):
    """Covariance (3, 3) of a point drawn uniformly on the surface; of the vertices where there is no area.

    Per triangle (a, b, c) of area A, the second moment of the uniform distribution is
    A (a a^T + b b^T + c c^T + s s^T) / 12 with s = a + b + c, and the first moment A s / 3."""
    p = points - points.mean(axis=0)   # about the vertex mean first: no cancellation far from the origin
    area = np.zeros(0)
    if faces.size:
        a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if not area.sum() > 0:
        return np.cov(p.T, bias=True) if len(p) > 1 else np.zeros((3, 3))
    s = a + b + c
    second = sum(np.einsum("f,fi,fj->ij", area, v, v) for v in (a, b, c, s)) / (12.0 * area.sum())
    first = (area @ s) / (3.0 * area.sum())
    return second - np.outer(first, first)


#: Which coordinate axes each screen axis prefers, first to last, where the shape does not decide.
_PREFER = {"up": (2, 1, 0), "right": (0, 1, 2)}


def _auto_axes(cov):
    values, vectors = np.linalg.eigh(cov)
    spread = np.sqrt(np.clip(values[::-1], 0.0, None))   # longest first
    vectors = vectors[:, ::-1]
    longest_along_x = int(np.argmax(np.abs(vectors[:, 0]))) == 0
    roles = ("right", "up", "toward") if longest_along_x else ("up", "right", "toward")
    chosen = {}
    for group in _tied_groups(spread):
        if len(group) == 1:
            chosen[roles[group[0]]] = vectors[:, group[0]]
            continue
        # round across these axes: take the coordinate axes in their span instead
        span = sum(np.outer(vectors[:, i], vectors[:, i]) for i in group)
        for role in ("up", "right"):
            if role in (roles[i] for i in group):
                chosen[role] = _coordinate_axis_in(span, role)
                span = span - np.outer(chosen[role], chosen[role])
    right, up = _signed(chosen["right"], "right"), _signed(chosen["up"], "up")
    return np.stack([right, up, np.cross(right, up)])


def _axes_with_up(cov, up):
    helper = np.eye(3)[int(np.argmin(np.abs(up)))]
    across = np.cross(up, helper)
    across /= np.linalg.norm(across)
    basis = np.stack([across, np.cross(up, across)], axis=1)   # (3, 2): the plane across ``up``
    values, vectors = np.linalg.eigh(basis.T @ cov @ basis)
    spread = np.sqrt(np.clip(values[::-1], 0.0, None))
    if len(_tied_groups(spread)) == 1:
        right = _coordinate_axis_in(np.eye(3) - np.outer(up, up), "right")
    else:
        right = basis @ vectors[:, -1]
    right = _signed(right, "right")
    return np.stack([right, up, np.cross(right, up)])


def _tied_groups(spread):
    """Runs of consecutive spreads (sorted, largest first) within :data:`AXIS_TIE` of each other."""
    groups = [[0]]
    for i in range(1, len(spread)):
        if spread[i - 1] - spread[i] <= AXIS_TIE * spread[i - 1]:
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


def _coordinate_axis_in(projector, role):
    """The coordinate axis nearest the subspace of ``projector``, projected into it (unit length); ties go to
    the role's preference. The squared length of axis k's projection is projector[k, k]."""
    reach = np.diag(projector)
    # a tie up to rounding of the projector (entries of order 1, sums of 3 products)
    best = next(k for k in _PREFER[role] if reach[k] >= reach.max() - 8 * np.finfo(float).eps)
    if not reach[best] > 0:
        raise ValueError("view: no direction left for the screen's axes")   # cannot happen for rank >= 1
    return projector[:, best] / np.sqrt(reach[best])


def _signed(vector, role):
    """``vector`` turned to the positive side of the coordinate axis it lies nearest (ties: the role's order)."""
    size = np.abs(vector)
    nearest = next(k for k in _PREFER[role] if size[k] >= size.max() - 8 * np.finfo(float).eps)
    return vector if vector[nearest] > 0 else -vector


def _plan_view(view, shapes, faces, window_size, view_from):
    """(axes or None for a camera position, (width, height) of one panel)."""
    spec = check_view(view)
    if view_from is not None:
        view_from = np.asarray(view_from, dtype=np.float64)
        view_from = view_from[None] if view_from.ndim == 2 else view_from
        if view_from.ndim != 3 or view_from.shape[1:] != shapes[0].shape:
            raise ValueError(f"view_from must hold shapes like the rendered ones, {shapes[0].shape}, got "
                             f"{view_from.shape}")
    axes = None if isinstance(spec, list) else view_axes(shapes if view_from is None else view_from, faces, spec)
    if window_size is not None and not isinstance(window_size, (int, np.integer)):
        width, height = (int(s) for s in window_size)
        if width < 1 or height < 1:
            raise ValueError(f"window_size must be positive, got {window_size}")
        return axes, (width, height)
    long_side = PANEL_LONG_SIDE if window_size is None else int(window_size)
    if long_side < 4:
        raise ValueError(f"window_size must be at least 4 pixels, got {window_size}")
    short_side = round(0.75 * long_side)
    if axes is None:
        return None, (long_side, short_side)
    points = np.concatenate(shapes)
    across, tall = np.ptp(points @ axes[0]), np.ptp(points @ axes[1])
    # upright only for a mesh clearly taller than wide: a round one keeps the usual landscape panel
    upright = tall - across > AXIS_TIE * tall
    return axes, ((short_side, long_side) if upright else (long_side, short_side))


def _free_region(height, *, titled, bar):
    """The part of a panel the mesh may fill, in normalised device coordinates ((x0, x1), (y0, y1))."""
    top = 1.0 - (2.0 * 2.5 * _TITLE_FONT_SIZE / height if titled else 0.0)   # the title's line and its margin
    right = 2.0 * (_BAR_LEFT - 0.03) - 1.0 if bar else 1.0                   # clear of the colour bar
    return (-1.0, right), (-1.0, top)


def _frame(renderer, axes, shapes, aspect, region):
    """Point the camera along ``axes`` (right, up, toward) and back it off until every vertex of ``shapes``
    projects into :data:`FILL` of ``region`` (perspective: a vertex nearer the camera looks larger)."""
    _, up, toward = axes
    points = np.concatenate(shapes)
    coords = points @ axes.T   # (V, 3): along right, up, toward
    lo, hi = coords.min(axis=0), coords.max(axis=0)
    centre = 0.5 * (lo + hi)
    (x0, x1), (y0, y1) = region
    half_x, half_y = 0.5 * (x1 - x0) * FILL, 0.5 * (y1 - y0) * FILL
    camera = renderer.camera
    t = np.tan(np.radians(camera.view_angle) / 2.0)
    rel = coords - centre
    depth_needed = np.maximum(np.abs(rel[:, 0]) / (half_x * t * aspect), np.abs(rel[:, 1]) / (half_y * t))
    size = float(np.max(hi - lo))
    distance = float(np.max(rel[:, 2] + depth_needed))
    distance = max(distance, float(rel[:, 2].max()) + 0.01 * size) if size > 0 else 1.0
    focal = centre @ axes
    camera.focal_point = tuple(focal)
    camera.position = tuple(focal + distance * toward)
    camera.up = tuple(up)
    # the optical axis at the free region's centre (vtk's window centre moves the picture the other way)
    camera.SetWindowCenter(-0.5 * (x0 + x1), -0.5 * (y0 + y1))
    renderer.reset_camera_clipping_range()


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
