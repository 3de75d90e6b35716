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
    height, width, _ = fig.image.shape
    rows = (height // 2 - 30, height // 2 + 30)
    left = _band_mean(fig.image, (width // 2 - 80, width // 2 - 20), rows)
    right = _band_mean(fig.image, (width // 2 + 20, width // 2 + 80), rows)
    # unlit, the pixels are the colormap's colours up to 8-bit rounding and anti-aliasing at the seam
    np.testing.assert_allclose(left, _cmap_rgb("viridis", 0.0), atol=6)
    np.testing.assert_allclose(right, _cmap_rgb("viridis", 1.0), atol=6)
    lit = viz.render_mesh(verts, faces, field, view="xy", cmap="magma").image
    lit_left = _band_mean(lit, (width // 2 - 80, width // 2 - 20), rows)
    lit_right = _band_mean(lit, (width // 2 + 20, width // 2 + 80), rows)
    assert np.linalg.norm(lit_right - lit_left) > 150


def test_clim_fixes_the_colour_range(sphere):
    verts, faces = sphere
    field = np.full(len(verts), 0.5)
    field[verts[:, 0] < 0] = 0.0
    image = viz.render_mesh(verts, faces, field, clim=(0.0, 1.0), view="xy", lighting=False).image
    height, width, _ = image.shape
    right = _band_mean(image, (width // 2 + 20, width // 2 + 80), (height // 2 - 30, height // 2 + 30))
    np.testing.assert_allclose(right, _cmap_rgb("viridis", 0.5), atol=6)


def test_constant_field_renders_at_the_colormap_middle(sphere):
    verts, faces = sphere
    image = viz.render_mesh(verts, faces, np.full(len(verts), 3.0), view="xy", lighting=False).image
    height, width, _ = image.shape
    centre = _band_mean(image, (width // 2 - 40, width // 2 + 40), (height // 2 - 40, height // 2 + 40))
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
