"""Meshes made by ``fenform.meshing``.

* ``meshing.chamber_sheet``: the groups tile the rectangle; the inset has the area of its
  outline; the rim is the rectangle's perimeter; an outline not inside the rectangle is refused.
  A disc chamber: the groups tile the disc, its rim is a circle; bounds that are not square, an
  outline beyond the disc and an unknown shape are refused.

Areas and lengths are assembled and summed over the ranks: the file runs serially and under
``mpirun -n 2``.
"""

from __future__ import annotations

import math

import dolfinx.fem
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat, meshing


def test_chamber_sheet_groups_tile_the_rectangle(comm):
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    outline = np.column_stack([30 + 20 * np.cos(t), 10 + 12 * np.sin(t)])
    md = meshing.chamber_sheet((0, 100, -20, 60), outline, 1.0, comm, far_size=5.0)
    mesh = md.mesh
    one = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))
    dx = ufl.Measure("dx", domain=mesh, subdomain_data=md.cell_tags)
    area = lambda tag: comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(one * dx(tag))), op=MPI.SUM)  # noqa: E731
    inner, outer = area(md.names["inset"]), area(md.names["outer"])
    assert inner + outer == pytest.approx(100 * 80, rel=1e-12)
    # straight cell edges on the curved outline: the chordal error ~ h^2 / (12 R) per unit length
    assert inner == pytest.approx(math.pi * 20 * 12, rel=2e-3)
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=md.facet_tags)
    rim = comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(one * ds(md.names["rim"]))), op=MPI.SUM)
    assert rim == pytest.approx(2 * (100 + 80), rel=1e-12)
    with pytest.raises(ValueError, match="inside"):
        meshing.chamber_sheet((0, 10, 0, 10), outline, 5.0, comm)


def test_a_disc_chamber_sheet_is_the_disc_inscribed_in_its_bounds(comm):
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    outline = np.column_stack([40 + 20 * np.cos(t), 10 + 20 * np.sin(t)])
    md = meshing.chamber_sheet((-10, 90, -40, 60), outline, 2.0, comm, far_size=4.0, shape="disc")
    mesh = md.mesh
    one = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))
    dx = ufl.Measure("dx", domain=mesh, subdomain_data=md.cell_tags)
    area = lambda tag: comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(one * dx(tag))), op=MPI.SUM)  # noqa: E731
    inner, outer = area(md.names["inset"]), area(md.names["outer"])
    # polygon of chords of a circle of radius 50 at spacing <= 4 mm: area short by about h^2 / (12 R^2) (relative)
    assert inner + outer == pytest.approx(math.pi * 50**2, rel=1e-3) and inner + outer < math.pi * 50**2
    assert inner == pytest.approx(math.pi * 20**2, rel=2e-3)
    rim = md.facet_tags.indices[md.facet_tags.values == md.names["rim"]]
    V = compat.function_space(mesh, "Lagrange", 1)
    x = V.tabulate_dof_coordinates()[dolfinx.fem.locate_dofs_topological(V, 1, rim)]
    assert comm.allreduce(len(x), op=MPI.SUM) > 2 * math.pi * 50 / 4.0  # the rim's vertices, on the circle
    np.testing.assert_allclose(np.hypot(x[:, 0] - 40, x[:, 1] - 10), 50.0, rtol=1e-9)
    with pytest.raises(ValueError, match="square"):
        meshing.chamber_sheet((0, 100, -20, 60), outline, 5.0, comm, shape="disc")
    with pytest.raises(ValueError, match="inside the disc"):
        meshing.chamber_sheet((15, 45, -5, 25), outline, 5.0, comm, shape="disc")
    with pytest.raises(ValueError, match="shape"):
        meshing.chamber_sheet((0, 100, -20, 60), outline, 5.0, comm, shape="ellipse")
