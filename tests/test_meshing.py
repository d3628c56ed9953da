"""Meshes made by ``fenform.meshing``.

* ``meshing.chamber_sheet``: the groups tile the rectangle; the inset has the area of its
  outline; the rim is the rectangle's perimeter; an outline not inside the rectangle is refused.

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
