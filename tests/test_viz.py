"""meshae.viz: off-screen renders that show the mesh, heat maps whose colours follow the field."""

import io
import warnings

import matplotlib
import numpy as np
import pytest
import pyvista as pv
import trimesh
from PIL import Image

from meshae import MeshError, viz

WHITE = np.array([255, 255, 255])


@pytest.fixture(scope="module")
def sphere():
    ico = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(ico.vertices), np.asarray(ico.faces)


def _foreground(image):
    return np.abs(image.astype(int) - WHITE).sum(axis=-1) > 30


def _mesh_box(image):
    """(top, bottom, left, right) pixel bounds of the mesh: the foreground left of the colour bar (which starts at
    0.85 of the width; the mesh's framing keeps it off the right fifth where a bar is drawn)."""
    mesh = _foreground(image)[:, : int(0.8 * image.shape[1])]
    rows, cols = np.nonzero(mesh)
    return rows.min(), rows.max(), cols.min(), cols.max()


def _centre(image):
    """Centre (row, column) of the mesh and half its width in pixels."""
    top, bottom, left, right = _mesh_box(image)
    return (top + bottom) // 2, (left + right) // 2, (right - left) // 2


def _sides(cx, radius):
    """Column ranges left and right of a sphere's x = 0 seam, clear of the triangles that straddle it (whose
    colours blend): those reach one edge length from it, 1/8 of the icosahedron's edge (1.05), 0.13 of the
    radius, at subdivision 3."""
    inner, outer = int(0.25 * radius), int(0.6 * radius)
    return (cx - outer, cx - inner), (cx + inner, cx + outer)


def _band_mean(image, columns, rows):
    """Mean colour of the non-background pixels in a block of the image."""
    block = image[rows[0]:rows[1], columns[0]:columns[1]].reshape(-1, 3)
    block = block[_foreground(block[None])[0]]
    assert len(block) > 100, "the block should lie on the mesh"
    return block.mean(axis=0)


def _cmap_rgb(name, value):
    return np.array(matplotlib.colormaps[name](value)[:3]) * 255


def test_render_is_not_blank(sphere):
    fig = viz.render_mesh(*sphere, title="icosphere")
    height, width, _ = fig.image.shape
    assert (width, height) == (480, 360) and fig.image.dtype == np.uint8
    assert _foreground(fig.image).mean() > 0.1
    assert len(np.unique(fig.image.reshape(-1, 3), axis=0)) > 50  # shading, not one flat colour
    assert not fig.image.flags.writeable


def test_heat_map_colours_follow_the_field(sphere):
    verts, faces = sphere
    field = (verts[:, 0] > 0).astype(float)  # 0 on the left (x < 0), 1 on the right
    fig = viz.render_mesh(verts, faces, field, view="xy", lighting=False, cmap="viridis")
    cy, cx, radius = _centre(fig.image)
    rows = (cy - 30, cy + 30)
    left_band, right_band = _sides(cx, radius)
    left = _band_mean(fig.image, left_band, rows)
    right = _band_mean(fig.image, right_band, rows)
    # unlit, the pixels are the colormap's colours up to 8-bit rounding and anti-aliasing at the seam
    np.testing.assert_allclose(left, _cmap_rgb("viridis", 0.0), atol=6)
    np.testing.assert_allclose(right, _cmap_rgb("viridis", 1.0), atol=6)
    lit = viz.render_mesh(verts, faces, field, view="xy", cmap="magma").image
    lit_left = _band_mean(lit, left_band, rows)
    lit_right = _band_mean(lit, right_band, rows)
    assert np.linalg.norm(lit_right - lit_left) > 150


def test_clim_fixes_the_colour_range(sphere):
    verts, faces = sphere
    field = np.full(len(verts), 0.5)
    field[verts[:, 0] < 0] = 0.0
    image = viz.render_mesh(verts, faces, field, clim=(0.0, 1.0), view="xy", lighting=False).image
    cy, cx, radius = _centre(image)
    right = _band_mean(image, _sides(cx, radius)[1], (cy - 30, cy + 30))
    np.testing.assert_allclose(right, _cmap_rgb("viridis", 0.5), atol=6)


def test_the_automatic_colour_range_ends_on_round_numbers():
    """A field from -0.99999 to 0.99998 gets the range (-1, 1), so the colour bar's middle label is 0, not a
    rounding residue; the ends move by at most half a hundredth of the span's decade, and a range already round,
    or one too narrow to round, is kept."""
    near = viz._color_ranges([np.array([-0.99999, 0.3, 0.99998])], None)[0]
    assert near == (-1.0, 1.0)
    lo, hi = viz._color_ranges([np.array([-0.0008, 4.59])], None)[0]
    assert abs(lo + 0.0008) <= 0.005 and abs(hi - 4.59) <= 0.005
    assert viz._color_ranges([np.array([0.0, 1.0])], None)[0] == (0.0, 1.0)
    assert viz._color_ranges([np.array([1.2345, 1.2346])], None)[0][1] > viz._color_ranges(
        [np.array([1.2345, 1.2346])], None)[0][0]


def test_constant_field_renders_at_the_colormap_middle(sphere):
    verts, faces = sphere
    image = viz.render_mesh(verts, faces, np.full(len(verts), 3.0), view="xy", lighting=False).image
    cy, cx, _ = _centre(image)
    centre = _band_mean(image, (cx - 40, cx + 40), (cy - 40, cy + 40))
    np.testing.assert_allclose(centre, _cmap_rgb("viridis", 0.5), atol=6)


def test_grid_is_one_panel_per_mesh_and_links_the_camera(sphere):
    verts, faces = sphere
    frames = [verts + [1.5 * k, 0, 0] for k in range(3)]
    linked = viz.render_grid(frames, faces, titles=["a", "b", "c"], view="xy", window_size=(200, 160))
    assert linked.image.shape == (160, 600, 3)
    panels = [linked.image[:, 200 * k:200 * (k + 1)] for k in range(3)]
    # one camera for all: the sphere moves to the right from panel to panel
    centres = [np.argwhere(_foreground(p[30:]))[:, 1].mean() for p in panels]
    assert centres[0] + 10 < centres[1] < centres[2] - 10
    # each panel framed on its own shape: the translated spheres look the same
    apart = viz.render_grid(frames, faces, view="xy", window_size=(200, 160), link_views=False).image
    assert np.abs(apart[:, :200].astype(int) - apart[:, 400:].astype(int)).mean() < 1
    rows = viz.render_grid(frames + frames[:1], faces, [f[:, 0] for f in frames + frames[:1]], ncols=2,
                           window_size=(200, 160))
    assert rows.image.shape == (320, 400, 3)


def test_save_and_repr_png(sphere, tmp_path):
    fig = viz.render_mesh(*sphere, window_size=(160, 120))
    path = fig.save(tmp_path / "sphere.png")
    with Image.open(path) as png:
        assert png.format == "PNG"
        np.testing.assert_array_equal(np.asarray(png.convert("RGB")), fig.image)
    assert fig._repr_png_().startswith(b"\x89PNG\r\n\x1a\n")
    assert Image.open(io.BytesIO(fig.png)).size == (160, 120)


def test_interactive_outside_a_kernel_falls_back_with_one_warning(sphere):
    with pytest.warns(UserWarning, match="static image because this is not a live Jupyter kernel") as caught:
        fig = viz.render_mesh(*sphere, interactive=True, window_size=(160, 120))
    assert len(caught) == 1
    assert isinstance(fig, viz.Figure) and fig._repr_png_() is not None


def test_global_theme_is_left_alone(sphere):
    before = (pv.global_theme.background, pv.global_theme.anti_aliasing, pv.global_theme.show_scalar_bar)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warnings in the ordinary case either
        viz.render_mesh(*sphere, sphere[0][:, 1], window_size=(160, 120), show_edges=True, color="red")
    assert (pv.global_theme.background, pv.global_theme.anti_aliasing, pv.global_theme.show_scalar_bar) == before


def test_bad_inputs_are_refused(sphere):
    verts, faces = sphere
    with pytest.raises(MeshError, match="one value per vertex"):
        viz.render_mesh(verts, faces, np.zeros(5))
    with pytest.raises(MeshError, match="face indices"):
        viz.render_mesh(verts[:10], faces)
    with pytest.raises(MeshError, match="like mesh 0"):
        viz.render_grid([verts, verts[:-1]], faces)
    with pytest.raises(ValueError, match="view"):
        viz.render_mesh(verts, faces, view="diagonal")


def test_interactive_in_a_kernel_without_trame_falls_back(sphere, monkeypatch):
    import IPython

    class FakeKernelShell:
        kernel = object()

    monkeypatch.setattr(IPython, "get_ipython", lambda: FakeKernelShell())
    monkeypatch.setattr(viz.importlib.util, "find_spec", lambda name: None)
    with pytest.warns(UserWarning, match="needs trame"):
        fig = viz.render_mesh(*sphere, interactive=True, window_size=(160, 120))
    assert fig._repr_png_().startswith(b"\x89PNG")


# --- the automatic view ------------------------------------------------------------------------------------------

#: A tall box, y up as in a SCAPE scan: 0.6 wide (x), 2 tall (y), 0.3 deep (z); three distinct spreads.
TALL = (0.6, 2.0, 0.3)
#: How far a silhouette's edge may land from its exact position, in pixels: the partly covered pixel, and one
#: more that the anti-aliasing (rendered at twice the size, filtered down) blurs the edge into.
EDGE_PX = 2
#: ... and an extent, between two such edges.
EXTENT_PX = 2 * EDGE_PX


@pytest.fixture(scope="module")
def tall_box():
    box = trimesh.creation.box(extents=TALL)
    return np.asarray(box.vertices), np.asarray(box.faces)


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _extents(image):
    """(height, width) in pixels of the foreground's bounding box."""
    rows, cols = np.nonzero(_foreground(image))
    return rows.max() - rows.min() + 1, cols.max() - cols.min() + 1


def test_auto_view_stands_a_y_up_mesh_upright_and_fills_the_panel(tall_box):
    verts, faces = tall_box
    image = viz.render_mesh(verts, faces).image
    long_side, short_side = viz.PANEL_LONG_SIDE, round(0.75 * viz.PANEL_LONG_SIDE)
    assert image.shape == (long_side, short_side, 3)   # an upright panel for an upright mesh
    height, width = _extents(image)
    # framed so that the nearest face (the silhouette, seen straight on) spans FILL of the panel's height; the
    # camera looks along z, the thinnest axis, at the widest (0.6 x 2) face
    expected = viz.FILL * long_side
    assert abs(height - expected) <= EXTENT_PX
    assert abs(width - expected * TALL[0] / TALL[1]) <= EXTENT_PX
    # and +y is up: coloured by y, the top of the picture is the colormap's top end
    field = verts[:, 1]
    coloured = viz.render_mesh(verts, faces, field, lighting=False, cmap="viridis").image
    top, bottom, left, right = _mesh_box(coloured)
    np.testing.assert_allclose(coloured[top + EDGE_PX, (left + right) // 2], _cmap_rgb("viridis", 1.0), atol=6)
    np.testing.assert_allclose(coloured[bottom - EDGE_PX, (left + right) // 2], _cmap_rgb("viridis", 0.0), atol=6)


@pytest.mark.parametrize("seed", [0, 2, 4])
def test_a_rigidly_rotated_copy_gives_the_same_silhouette(tall_box, seed):
    verts, faces = tall_box
    rotation = _rotation(seed)
    # the long axis goes where the rotation takes y; nearer x than y and z it would lie across (next test)
    assert int(np.argmax(np.abs(rotation[:, 1]))) != 0
    order = np.random.default_rng(seed).permutation(len(verts))   # and the vertices in another order
    moved = (verts @ rotation.T + [3.0, -1.0, 2.0])[order]
    moved_faces = np.argsort(order)[faces]
    reference = viz.render_mesh(verts, faces).image
    image = viz.render_mesh(moved, moved_faces).image
    assert image.shape == reference.shape
    np.testing.assert_allclose(_extents(image), _extents(reference), atol=EXTENT_PX)
    # the camera's axes turn with the mesh, up to their signs (the box is symmetric under those)
    axes = viz.view_axes([verts], faces)
    moved_axes = viz.view_axes([moved], moved_faces)
    # eigenvectors of a 3 x 3 covariance with well separated eigenvalues: float64 rounding, far below 1e-9
    np.testing.assert_allclose(np.abs(np.sum(moved_axes * (axes @ rotation.T), axis=1)), 1.0, atol=1e-9)


def test_a_long_axis_along_x_lies_across(tall_box):
    verts, faces = tall_box
    lying = verts[:, [1, 0, 2]]   # the long side along x: a bar, a flag
    image = viz.render_mesh(lying, faces).image
    assert image.shape == (round(0.75 * viz.PANEL_LONG_SIDE), viz.PANEL_LONG_SIDE, 3)
    height, width = _extents(image)
    assert width > 2 * height
    right, up, toward = viz.view_axes([lying], faces)
    np.testing.assert_allclose(right, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.abs(toward), [0, 0, 1], atol=1e-12)   # still facing the widest side


def test_view_overrides(tall_box):
    verts, faces = tall_box
    auto = viz.render_mesh(verts, faces, window_size=(300, 400)).image
    # on this axis-aligned box, auto is the fixed view "xy" (x right, y up, seen from +z)
    np.testing.assert_array_equal(viz.view_axes([verts], faces), np.eye(3))
    assert np.abs(viz.render_mesh(verts, faces, view="xy", window_size=(300, 400)).image.astype(int)
                  - auto.astype(int)).max() <= 1
    # an up axis by name or as a vector: x up lays the box on its side
    np.testing.assert_allclose(viz.view_axes([verts], faces, "+x")[1], [1, 0, 0])
    height, width = _extents(viz.render_mesh(verts, faces, view=(1, 0, 0), window_size=400).image)
    assert width > 2 * height
    # a rotated scan with its up axis given stands upright again
    rotation = _rotation(1)
    height, width = _extents(viz.render_mesh(verts @ rotation.T, faces, view=rotation[:, 1], window_size=400).image)
    assert abs(height - viz.FILL * 400) <= EXTENT_PX and width < height / 2
    # an explicit camera position is used as it is
    camera = [(0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)]
    small = viz.render_mesh(verts, faces, view=camera, window_size=400).image
    assert _extents(small)[0] < viz.FILL * 400 / 2
    for bad in ("diagonal", (0, 0, 0), (1, 2), [(0, 0, 1), (0, 0, 0)]):
        with pytest.raises(ValueError, match="view must"):
            viz.check_view(bad)
    with pytest.raises(ValueError, match="window_size"):
        viz.render_mesh(verts, faces, window_size=(0, 100))


def test_auto_view_is_shared_by_a_grid_and_clear_of_title_and_bar(tall_box):
    verts, faces = tall_box
    c, s = np.cos(0.5), np.sin(0.5)
    about_y = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    frames = [verts, 0.5 * verts @ about_y.T]   # the second smaller and turned about y: one view for both
    panel = (240, 320)
    grid = viz.render_grid(frames, faces, [verts[:, 1]] * 2, titles=["a", "b"], window_size=panel).image
    assert grid.shape == (panel[1], 2 * panel[0], 3)
    first = grid[:, :panel[0]].astype(int)
    # the mesh's pixels are coloured (the colormap's); the title's and the bar's labels are grey
    rows, cols = np.nonzero(first.max(axis=-1) - first.min(axis=-1) > 30)
    on_mesh = cols < 0.8 * panel[0]
    top, bottom, right = rows[on_mesh].min(), rows[on_mesh].max(), cols[on_mesh].max()
    # the title's band (2.5 font sizes) stays free above the mesh, and the colour bar's (from 0.82 of the width)
    assert top >= 2.5 * 11 - EDGE_PX and right <= 0.82 * panel[0] + EDGE_PX
    # the larger of the two shapes spans FILL of what is left
    assert bottom - top + 1 >= viz.FILL * (panel[1] - 2.5 * 11) - EXTENT_PX


def test_view_from_other_shapes(tall_box):
    """``view_from`` picks the view from other shapes (a model's rest mesh): a copy of the tall box stood along z
    is then seen from where the y-up box is seen, end on, instead of upright from its own axes."""
    verts, faces = tall_box
    along_z = verts @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float).T   # y to z, z to -y
    height, width = _extents(viz.render_mesh(along_z, faces).image)
    assert height > 2 * width
    height, width = _extents(viz.render_mesh(along_z, faces, view_from=verts).image)
    assert width > height   # its 0.6 x 0.3 end
    with pytest.raises(ValueError, match="view_from"):
        viz.render_mesh(along_z, faces, view_from=verts[:-1])


@pytest.mark.parametrize("name, sizes", [("articulated", dict(n_verts=400, n_frames=2)),
                                         ("flag", dict(n_verts=300, n_frames=2)),
                                         ("twisting_bar", dict(n_verts=200, n_frames=2))])
def test_the_course_meshes_keep_their_usual_view(name, sizes):
    """The course's meshes are modelled z up (the body, the flag's pole) or along x (the bar, the flag's length):
    at rest, auto sees each as the fixed view "xz" does (x right, z up, from -y), which the notebooks pass."""
    import data_gen

    sequence = getattr(data_gen, name)(**sizes)
    axes = viz.view_axes([sequence.rest], sequence.faces)
    xz = viz.view_axes([sequence.rest], sequence.faces, "xz")
    nearest = np.argmax(np.abs(axes), axis=1)
    np.testing.assert_array_equal(nearest, np.argmax(np.abs(xz), axis=1))
    assert all(np.sign(axes[k, nearest[k]]) == np.sign(xz[k, nearest[k]]) for k in range(3))
