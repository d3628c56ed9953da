"""Pictures and exports: the pyvista renderer in its child process (and a picture skipped, not a
crash, where it cannot run), and surfaces written through meshio (VTU, STL) the same on any
number of ranks."""

from __future__ import annotations

import logging

import dolfinx.fem
import dolfinx.mesh
import matplotlib.image
import meshio
import numpy as np
import pytest
import ufl

from fenform import compat, plot, post
from fenform.io import RunOutput


def _two_triangles():
    tris = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0.2], [0, 1, 0]]], dtype=float)
    return tris, np.array([0.0, 1.0])


@pytest.mark.serial
def test_render_writes_a_coloured_picture(tmp_path):
    """Two triangles coloured 0 and 1 through viridis: the PNG holds both ends of the map
    (dark purple and yellow) on a white background."""
    tris, vals = _two_triangles()
    path = tmp_path / "two.png"
    assert plot.render(path, [(tris, vals)], label="value", title="two triangles", elev=90, azim=-90)
    img = matplotlib.image.imread(path)[..., :3]
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert (img > 0.99).all(axis=-1).mean() > 0.2  # the background
    purple = (img[..., 0] < 0.35) & (img[..., 1] < 0.2) & (img[..., 2] > 0.25)
    yellow = (img[..., 0] > 0.8) & (img[..., 1] > 0.75) & (img[..., 2] < 0.3)
    assert purple.sum() > 100 and yellow.sum() > 100


@pytest.mark.serial
def test_picture_skipped_with_a_warning_where_rendering_fails(tmp_path, monkeypatch, caplog):
    """A renderer that cannot run (here: the child's interpreter is a program that fails) leaves
    no picture and a warning naming it; the caller goes on."""
    monkeypatch.setattr(plot.sys, "executable", "/bin/false")
    tris, vals = _two_triangles()
    path = tmp_path / "none.png"
    logger = logging.getLogger("fenform")
    logger.addHandler(caplog.handler)
    try:
        assert plot.render(path, [(tris, vals)]) is False
    finally:
        logger.removeHandler(caplog.handler)
    assert not path.exists()
    assert any("none.png skipped" in r.getMessage() for r in caplog.records)


@pytest.mark.serial
def test_signed_maps_share_one_scale_symmetric_about_zero(tmp_path):
    """Two panels, values -1, 0.5 and 2: one scale from -2 to 2, so the panel at 2 holds the map's red
    end and the cell at -1 a lighter blue than -2 would be; a NaN cell is left out. Values that do
    not match their triangles, or no panels, are refused."""
    P = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], dtype=float)
    T = np.array([[0, 1, 2], [1, 3, 2]])
    path = tmp_path / "two.png"
    lim = plot.signed_map(path, [(P, T, [-1.0, 0.5], "left"), (P, T, [2.0, np.nan], "right")], "value",
                          marks=[(0.5, 0.5)], title="two panels")
    assert lim == 2.0
    img = matplotlib.image.imread(path)[..., :3]
    red = (img[..., 0] > 0.65) & (img[..., 1] < 0.1) & (img[..., 2] < 0.2)  # coolwarm at +1
    assert red.sum() > 100
    with pytest.raises(ValueError, match="panel 1 .'b'. has 1 values for 2 triangles"):
        plot.signed_map(path, [(P, T, [1.0, 2.0], "a"), (P, T, [1.0], "b")], "value")
    with pytest.raises(ValueError, match="no panels"):
        plot.signed_map(path, [], "value")


def test_surface_export_is_the_mesh_on_any_number_of_ranks(tmp_path_factory, comm):
    """``post.gather_surface`` + ``RunOutput.write_surface``: a 6 x 4 square mesh of a 3 x 2 mm
    rectangle, displaced by u = (0, 0, x y), is written as VTU and STL with its 48 triangles and 35
    vertices, the displaced positions, a cell field by cell and the area 6 mm^2 of the
    reference (flat) triangles; a subset of cells exports just those."""
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([3.0, 2.0])], [6, 4])
    V = compat.function_space(mesh, "Lagrange", 1, (3,))
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], x[0] * x[1]]))
    x_mid = post.cellwise(ufl.SpatialCoordinate(mesh)[0], mesh, "x_mid")
    folder = comm.bcast(str(tmp_path_factory.mktemp("export")) if comm.rank == 0 else None, root=0)
    out = RunOutput(folder, comm)
    points, triangles, data = post.gather_surface(u, None, [x_mid])
    paths = out.write_surface("sheet", points, triangles, data)
    n_owned = mesh.topology.index_map(2).size_local
    left = np.flatnonzero(x_mid.x.array[:n_owned] < 1.0)
    sub = post.gather_surface(u, left, [x_mid])
    if comm.rank == 0:
        vtu = meshio.read(paths[0])
        stl = meshio.read(paths[1])
        assert vtu.points.shape == (35, 3) and vtu.cells[0].data.shape == (48, 3)
        assert stl.cells[0].data.shape == (48, 3)
        p = vtu.points
        assert np.allclose(p[:, 2], p[:, 0] * p[:, 1], atol=1e-12)
        tri = p[vtu.cells[0].data]
        flat = tri.copy()
        flat[..., 2] = 0.0
        area = 0.5 * np.linalg.norm(np.cross(flat[:, 1] - flat[:, 0], flat[:, 2] - flat[:, 0]), axis=1)
        assert area.sum() == pytest.approx(6.0, rel=1e-12)
        assert np.allclose(vtu.cell_data["x_mid"][0], tri[:, :, 0].mean(axis=1), atol=1e-12)
        points_l, tris_l, data_l = sub
        assert len(tris_l) == 16 and np.all(data_l["x_mid"] < 1.0)
