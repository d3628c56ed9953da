"""The forming helpers of ``fenform.forming`` (the forming scene's measures of the formed part).

* ``fibre_angle_deg``: the formed fibre angle to the span, measured on rotated tangents of the
  twisted plate, on the part and 0.5 mm off it;
* ``post.covered`` (which ``part_coverage`` uses): a point is covered when it lies in one of the
  triangles, on any rank; ``part_coverage`` of flat preforms: 1 for the whole part, the area
  fraction of the part's root half for a preform over y < S/2;
* ``cell_areas``: the current cell areas of a deformed sheet against the closed form.
"""

from __future__ import annotations

import math

import dolfinx.mesh
import numpy as np
import pytest

from mpi4py import MPI

from fenform import compat, forming, post
from fenform.forming import fibre_angle_deg, part_coverage
from fenform.kinematics import Sheet
from fenform.mould import TwistedPlate


def test_fibre_angle_measure():
    plate = TwistedPlate()
    eta, s = np.array([0.2, 0.5, 0.9]), np.array([-30.0, 0.0, 25.0])
    x = plate.point(eta, s)
    t, _ = plate.tangents(eta, s)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = plate.normal(eta, s)
    assert np.allclose(fibre_angle_deg(plate, x, t), 0.0, atol=1e-9)
    for deg in (10.0, -25.0):
        r = math.radians(deg)
        a = math.cos(r) * t + math.sin(r) * np.cross(n, t)
        assert np.allclose(fibre_angle_deg(plate, x, a), deg, atol=1e-9)
        # a point 0.5 mm off the surface is measured in the frame of the part point vertically below
        assert np.allclose(fibre_angle_deg(plate, x + 0.5 * n, a), deg, atol=0.05)


def test_covered_points_and_the_part_coverage_of_a_flat_preform(comm):
    """``post.covered``: a point is covered when it lies in one of the triangles (edges included,
    a degenerate triangle covers nothing), by any rank. ``part_coverage`` of a flat preform: the
    part's (x, y) footprint under a rectangle over all of it is 1 exactly, under its half y < S/2
    the area fraction of the part's root half (to the Gauss rule's resolution, 1/48)."""
    tri = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], [[5.0, 5.0], [6.0, 5.0], [7.0, 5.0]]])
    pts = np.array([[0.2, 0.2], [0.5, 0.5], [0.6, 0.6], [1.0, 0.0], [-0.01, 0.5], [6.0, 5.0]])
    mine = tri if comm.rank == 0 else tri[:0]  # the triangles on rank 0 only: the others learn it
    assert post.covered(pts, mine, comm=comm).tolist() == [True, True, False, True, False, False]

    plate = TwistedPlate()
    lo, hi = np.array([-200.0, -20.0]), np.array([200.0, plate.span + 20.0])
    mesh = dolfinx.mesh.create_rectangle(comm, [lo, hi], [40, 28])  # 10 mm cells, an edge at y = S/2
    sheet = Sheet(mesh)  # flat and undeformed: its (x, y) are the reference ones
    n_local = mesh.topology.index_map(2).size_local
    cells = np.arange(n_local)
    assert part_coverage(plate, sheet, cells) == 1.0
    centre = mesh.geometry.x[compat.geometry_dofmap(mesh)[:n_local]].mean(axis=1)
    root = cells[centre[:, 1] < plate.span / 2]
    # the part's area at eta < 1/2 against the whole (dA = |x_eta x x_s| ds deta), a fine rule
    re, we = np.polynomial.legendre.leggauss(400)
    rs, ws = np.polynomial.legendre.leggauss(64)
    eta = 0.5 * (re + 1.0)
    c = plate.chord(eta)
    d_eta, d_s = plate.tangents(eta[:, None], rs[None, :] * c[:, None] / 2)
    dA = we[:, None] * c[:, None] * ws[None, :] * np.linalg.norm(np.cross(d_eta, d_s), axis=-1)
    half = float(dA[eta < 0.5].sum() / dA.sum())
    assert 0.5 < half < 0.6  # the root is the wider half
    assert part_coverage(plate, sheet, root) == pytest.approx(half, abs=1.0 / 48)


@pytest.mark.parametrize("degree", [1, 2])
def test_cell_areas_of_a_deformed_sheet(comm, degree):
    """``cell_areas``: a flat sheet deformed by x -> (2x, y, 0.1 y^2) (area stretch
    2 sqrt(1 + 0.04 y^2)) has cell areas that sum to the closed form over the rectangle (P2: to
    the cell rule's accuracy, P1 cells are flat) and, undeformed, those of the mesh."""
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([4.0, 3.0])], [8, 6])
    sheet = Sheet(mesh, degree=degree)
    n = mesh.topology.index_map(2).size_local
    flat = forming.cell_areas(sheet)
    assert len(flat) == n and np.allclose(flat, 0.125, rtol=1e-12)
    sheet.u.interpolate(lambda x: np.vstack([x[0], 0.0 * x[0], 0.1 * x[1] ** 2]))
    total = comm.allreduce(float(forming.cell_areas(sheet).sum()), op=MPI.SUM)
    # 2 * int_0^4 dx int_0^3 sqrt(1 + 0.04 y^2) dy, with int sqrt(1 + a^2 y^2) = (y s + asinh(a y) / a) / 2
    a, y = 0.2, 3.0
    exact = 2 * 4.0 * 0.5 * (y * math.sqrt(1 + (a * y) ** 2) + math.asinh(a * y) / a)
    assert total == pytest.approx(exact, rel=5e-8 if degree == 2 else 1e-3)  # measured 1.5e-8, 3.4e-4
