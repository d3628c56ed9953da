"""Buckling: a UD strip compressed across its fibres, with bending.

A strip of length L (along x) with its fibres along y is shortened by an end
displacement Delta with both ends clamped (u = 0, slope clamped; the far end
moved by -Delta along x). Across the fibres the membrane stiffness is E2 t and
the bending stiffness D22, so the Euler load of the clamped-clamped strip
(cylindrical bending, D12 = 0) is N_cr = 4 pi^2 D22 / L^2 per unit width.
A tiny transverse load q triggers the buckling mode. Before buckling the end
force is N = E2 t Delta / L; once buckled it stays at N_cr (the elastica's
rise is of second order in the amplitude). The path is followed by
displacement control with the load stepper, and no step may fail.

The buckling load is read off the pre-critical path by Southwell's method
(R. V. Southwell, Proc. R. Soc. A 135 (1932) 601): the deflection added by
the compression, delta, obeys delta / N = delta / N_cr + w0 / N_cr.
Measured (40 x 2 P2 cells): Southwell 6.438e-4 N/mm against Euler 6.4255e-4
(+0.19 %); post-buckled mid-span deflection 0.2889 mm against the
elastica's 0.2887 mm.
"""

import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import bending, compat, kinematics, materials, solvers

COMM = MPI.COMM_WORLD
L, B = 20.0, 2.0
#: transverse load q = QFAC N_cr / L; the Southwell estimate tends to Euler as it shrinks
#: (measured +1.7 %, +0.32 %, +0.19 % for QFAC = 1e-2, 3e-3, 1e-3)
QFAC = 1e-3


def _constant(mesh, value=0.0):
    return dolfinx.fem.Constant(mesh, PETSc.ScalarType(value))


@pytest.fixture(scope="module")
def strip():
    mesh = dolfinx.mesh.create_rectangle(COMM, [[0.0, 0.0], [L, B]], [40, 2])
    angle = _constant(mesh, np.pi / 2)  # fibres along y: the strip is compressed across them
    sheet = kinematics.Sheet(mesh, degree=2, fibre=angle)
    mesh.topology.create_connectivity(1, 2)
    ends = dolfinx.mesh.locate_entities_boundary(mesh, 1, lambda x: np.isclose(x[0], 0.0) | np.isclose(x[0], L))
    bend = bending.OrthotropicBending.from_plies()
    membrane = materials.FibreMembrane()
    q, M = _constant(mesh), _constant(mesh)
    u = sheet.u
    # the same form as the bending tests' strip (compiled once for both)
    rotation = bending.curvature_integral(sheet, direction=(1.0, 0.0), clamped_facets=ends)
    Pi = (membrane.energy(sheet) * sheet.dx + bend.energy_form(sheet, clamped_facets=ends)
          - q * u[2] * sheet.dx - M * rotation)
    F = ufl.derivative(Pi, u, ufl.TestFunction(sheet.V))
    left = dolfinx.fem.locate_dofs_topological(sheet.V, 1, dolfinx.mesh.locate_entities_boundary(
        mesh, 1, lambda x: np.isclose(x[0], 0.0)))
    right = dolfinx.fem.locate_dofs_topological(sheet.V, 1, dolfinx.mesh.locate_entities_boundary(
        mesh, 1, lambda x: np.isclose(x[0], L)))
    end_value = dolfinx.fem.Constant(mesh, np.zeros(3, dtype=PETSc.ScalarType))  # the moved end
    bc_right = dolfinx.fem.dirichletbc(end_value, right, sheet.V)
    bcs = [dolfinx.fem.dirichletbc(np.zeros(3, dtype=PETSc.ScalarType), left, sheet.V), bc_right]
    problem = solvers.NonlinearProblem(F, u, bcs, prefix="buckling_", options={"snes_linesearch_type": "basic"})
    F_form = compat.form(F)
    return dict(mesh=mesh, sheet=sheet, q=q, bend=bend, membrane=membrane, problem=problem, bc_right=bc_right,
                end_value=end_value, right=right, F_form=F_form)


def _end_force(s) -> float:
    """x-force per unit width that the strip exerts on its moved end (the assembled residual there)."""
    b = dolfinx.fem.petsc.assemble_vector(s["F_form"])
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    V = s["sheet"].V
    n_owned = V.dofmap.index_map.size_local
    right = s["right"][s["right"] < n_owned]
    local = b.array.reshape(-1, 3)[right, 0].sum()
    b.destroy()
    return COMM.allreduce(local, op=MPI.SUM) / B


def test_buckling_load_and_post_buckled_path(strip):
    s = strip
    D22 = s["bend"].D22
    E2t = s["membrane"].E2 * s["membrane"].thickness
    N_cr = 4 * np.pi**2 * D22 / L**2
    delta_cr = N_cr / E2t * L
    delta_end = 3.0 * delta_cr
    s["sheet"].u.x.array[:] = 0.0
    s["q"].value = -QFAC * N_cr / L  # a small transverse load selects the mode

    def set_load(t):
        s["end_value"].value[:] = (-t * delta_end, 0.0, 0.0)

    from fenform import post as fpost

    mid = [[L / 2, B / 2, 0.0]]
    path = []

    def record(t, its=0):
        path.append((t * delta_end, -_end_force(s), abs(fpost.point_values(s["sheet"].u, mid)[0, 2])))

    set_load(0.0)
    s["problem"].solve()  # the transverse load alone: the initial deflection w0
    record(0.0)
    stepper = solvers.LoadStepper(s["problem"], set_load, dt0=0.05, dt_max=0.05, growth=1.0)
    history = stepper.run(record, converged_start=s["sheet"].u.x.array.copy())
    assert sum(r.cutbacks for r in history) == 0, "a step failed"
    d, N, w = np.array(path).T
    print("N/N_cr along the path:", np.round(N / N_cr, 4))
    # Southwell: with delta = w - w0 the added deflection, delta/N = delta/N_cr + w0/N_cr
    # before buckling (small amplitude): the slope of delta/N against delta is 1/N_cr
    pre = (N > 0.1 * N_cr) & (N < 0.85 * N_cr) & (d < delta_cr)
    delta = w[pre] - w[0]
    slope = np.polyfit(delta, delta / N[pre], 1)[0]
    print(f"Southwell buckling load {1 / slope:.5g} N/mm, Euler {N_cr:.5g} N/mm ({pre.sum()} points)")
    assert pre.sum() >= 3
    assert 1 / slope == pytest.approx(N_cr, rel=0.006)  # measured 0.19 %
    # post-buckled: the end force levels off below N_cr (imperfect strip) and the
    # mid-span deflection approaches the elastica's w^2 = 4 L (Delta - Delta_cr) / pi^2
    assert 0.85 < N[-1] / N_cr < 1.0
    assert N[-1] - N[-2] < 0.1 * (N[2] - N[1])  # the force has levelled off
    w_exact = np.sqrt(4 * L * (delta_end - delta_cr) / np.pi**2)
    print(f"mid-span deflection {w[-1]:.4f} mm, elastica {w_exact:.4f} mm")
    assert w[-1] == pytest.approx(w_exact, rel=0.0025)  # measured 0.07 %
