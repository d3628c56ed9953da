"""A neo-Hookean spherical balloon taken through its pressure maximum by volume control.

* ``continuation.VolumeControl`` on the balloon: the pressure against the analytic one at every
  step of the volume ramp and through its maximum, in few Newton iterations; a failed solve is
  reported, a step too large cut back, one large step taken by the line search, and
  ``ramp_to_pressure`` lands on its target; pressure control stops at the maximum; the sphere
  mesh, and dV is the pressure work;
* ``VolumeControl`` with extra terms (a contact term): its residual G equals dPi - p dV + the
  contact residual assembled separately.

R = 10 mm, H = 0.1 mm, mu = 0.5 MPa, P1 displacement on a sphere mesh h = 1.5 mm
(1528 triangles). Reference (docs/verification.md): p = 2 mu H / R (1/lam - 1/lam^7),
lam = (V/V0)^(1/3), with a maximum at lam = 7^(1/6) ~ 1.383.

Tolerance. The faceted (inscribed) sphere has less area A0 and volume V0 than the
sphere, both by O(h^2). A uniform dilation of it carries exactly the pressure
p = 2 mu H (A0 / 3 V0)(1/lam - 1/lam^7), so the FE pressure is the analytic one
times the geometric factor c = R A0 / (3 V0) = 1 + O(h^2): measured c - 1 =
6.1e-3, 3.3e-3, 1.5e-3 at h = 2, 1.5, 1 (the h^2 rate), and the FE p / p_exact
is within 1.4e-4 of c at every step (1.4e-4 at lam = 1.05, 1.5e-5 at lam = 2: the
stress of the discrete solution is not exactly uniform). So the test asserts
|p/p_exact - 1| < 5e-3 (the measured 3.3e-3 with margin, an h^2 bound at h = 1.5)
and, sharper, |p/p_exact - c| < 3e-4.
"""

from __future__ import annotations

import math
import time

import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat, continuation, meshing
from fenform.contact import PenaltyContact
from fenform.kinematics import Sheet
from fenform.materials import Ogden
from fenform.reference import neo_hookean_balloon_pressure
from fenform.solvers import LoadStepper, NonlinearProblem, SolverError
from fenform.tools import Plane

R, H, MU, MESH_H = 10.0, 0.1, 0.5, 1.5
LAM_MAX = 7.0 ** (1.0 / 6.0)
P_MAX = 2.0 * MU * H / R * (7.0 ** (-1.0 / 6.0) - 7.0 ** (-7.0 / 6.0))
#: six point constraints that remove the rigid-body modes and allow a radial dilation
RIGID = [((R, 0.0, 0.0), (1, 2)), ((0.0, R, 0.0), (0, 2)), ((0.0, 0.0, R), (0, 1))]
LAMBDAS = np.round(np.arange(1.05, 2.0 + 1e-9, 0.05), 10)


def _balloon(h=MESH_H, comm=MPI.COMM_WORLD):
    md = meshing.sphere(R, h, comm)
    sheet = Sheet(md.mesh, degree=1, normal=ufl.SpatialCoordinate(md.mesh))  # outward normal
    W = Ogden.neo_hookean(MU, H).energy(sheet)
    bcs = continuation.point_constraints(sheet, RIGID)
    return sheet, W, bcs


def _assemble(form, comm):
    return comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(form)), op=MPI.SUM)


@pytest.fixture(scope="module")
def ramp():
    comm = MPI.COMM_WORLD
    start = time.perf_counter()
    sheet, W, bcs = _balloon()
    vc = continuation.VolumeControl(sheet, W, bcs, prefix="balloon_test_")
    V0 = vc.volume()
    A0 = _assemble(1.0 * sheet.dx, comm)
    rows = []
    vc.ramp(V0 * LAMBDAS ** 3, lambda V, p, its: rows.append(((V / V0) ** (1 / 3), p, its)))
    wall = time.perf_counter() - start
    lam, p, its = (np.array(c) for c in zip(*rows))
    out = {"vc": vc, "sheet": sheet, "lam": lam, "p": p, "its": its, "V0": V0, "wall": wall,
           "p_exact": neo_hookean_balloon_pressure(lam, MU, H, R), "c": R * A0 / (3.0 * V0)}
    yield out
    vc.destroy()


def test_sphere_mesh():
    md = meshing.sphere(R, 2.0, MPI.COMM_WORLD)
    mesh = md.mesh
    assert mesh.geometry.dim == 3 and mesh.topology.dim == 2 and "sheet" in md.names
    r = np.linalg.norm(mesh.geometry.x, axis=1)
    assert np.allclose(r, R, rtol=1e-12)
    A = _assemble(1.0 * ufl.dx(domain=mesh), mesh.comm)
    assert 0.99 < A / (4 * math.pi * R**2) < 1.0  # inscribed: a little less than the sphere
    sheet = Sheet(mesh, normal=ufl.SpatialCoordinate(mesh))
    V = _assemble(sheet.enclosed_volume(), mesh.comm)
    assert 0.98 < V / (4 / 3 * math.pi * R**3) < 1.0  # positive: the normal points outward
    continuation.point_constraints(sheet, RIGID + [((-R, 0, 0), (0,)), ((0, -R, 0), (1,)), ((0, 0, -R), (2,))])
    with pytest.raises(ValueError, match="no mesh vertex"):
        continuation.point_constraints(sheet, [((R / 2, 0, 0), (0,))])


def test_volume_variation_is_the_pressure_work():
    """dV(u; v) equals the follower-pressure virtual work at p = 1 on a closed sheet (deformed)."""
    sheet, _, _ = _balloon(h=2.0)
    sheet.u.interpolate(lambda x: np.vstack([0.3 * x[0], 0.1 * x[1] + 0.02 * x[0] ** 2, -0.05 * x[2]]))
    v = ufl.TestFunction(sheet.V)
    a = dolfinx.fem.petsc.assemble_vector(compat.form(ufl.derivative(sheet.enclosed_volume(), sheet.u, v)))
    b = dolfinx.fem.petsc.assemble_vector(compat.form(sheet.pressure_virtual_work(1.0, v)))
    for vec in (a, b):
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    a.axpy(-1.0, b)
    assert a.norm() < 1e-10 * b.norm()


def test_pressure_against_analytic_at_every_step(ramp):
    rel = ramp["p"] / ramp["p_exact"] - 1.0
    assert np.all(np.abs(rel) < 5e-3), rel
    # the discretisation error is the geometric factor of the faceted sphere
    assert 1.0 < ramp["c"] < 1.005
    assert np.all(np.abs(ramp["p"] / ramp["p_exact"] - ramp["c"]) < 3e-4)


def test_passes_the_pressure_maximum(ramp):
    lam, p = ramp["lam"], ramp["p"]
    assert lam[-1] == pytest.approx(2.0, rel=1e-9)
    k = int(np.argmax(p))
    assert 0 < k < len(p) - 1 and lam[0] < LAM_MAX < lam[-1]
    assert np.all(np.diff(p[:k + 1]) > 0) and np.all(np.diff(p[k:]) < 0)  # up, then down: a limit point
    # vertex of the parabola through the three states around the maximum
    a2, a1, _ = np.polyfit(lam[k - 1:k + 2], p[k - 1:k + 2], 2)
    lam_star = -a1 / (2 * a2)
    p_star = np.polyval([a2, a1, _], lam_star)
    assert lam_star == pytest.approx(LAM_MAX, abs=0.01)
    assert p_star == pytest.approx(P_MAX, rel=5e-3)
    # and the largest pressure found is below the maximum of the faceted sphere, c * P_MAX
    assert p.max() <= ramp["c"] * P_MAX * (1 + 1e-6)
    # the state at lam = 2 is (nearly) a uniform dilation: |X + u| / |X| = 2 everywhere
    sheet = ramp["sheet"]
    comm = sheet.mesh.comm
    stretch = ufl.sqrt(ufl.dot(sheet.position(), sheet.position()) / ufl.dot(sheet.X, sheet.X))
    rms = math.sqrt(_assemble((stretch - lam[-1]) ** 2 * sheet.dx, comm) / _assemble(1.0 * sheet.dx, comm))
    assert rms < 1e-3 * lam[-1]


def test_newton_iterations_and_time(ramp):
    its = ramp["its"]
    assert its.max() <= 10 and its[1:].max() <= 4  # secant predictor: 2-3 iterations per step
    if MPI.COMM_WORLD.rank == 0:
        print(f"\nballoon volume ramp: {len(its)} steps, {int(its.sum())} Newton iterations, "
              f"{ramp['wall']:.2f} s (mesh + forms + ramp), max |p/p_exact - 1| = "
              f"{np.max(np.abs(ramp['p'] / ramp['p_exact'] - 1)):.3e}")


def test_solve_failure_is_reported(ramp):
    sheet, W, bcs = _balloon(h=2.0)
    vc = continuation.VolumeControl(sheet, W, bcs, prefix="balloon_fail_", max_it=1)
    with pytest.raises(SolverError, match="did not converge in 1 iterations"):
        vc.solve(1.5**3 * vc.V0, 0.0)
    with pytest.raises(ValueError):
        vc.solve(float("nan"))  # negative volumes are allowed (a sheet below its x0 plane)
    vc.destroy()


def test_ramp_cuts_back_a_step_too_large():
    """One step from lam = 1.1 to 1.6 with at most 4 Newton iterations: reached by halving."""
    sheet, W, bcs = _balloon(h=2.0)
    vc = continuation.VolumeControl(sheet, W, bcs, prefix="balloon_cut_", max_it=4)
    vc.max_it = 12
    vc.solve(1.1**3 * vc.V0, 0.0)
    vc.max_it = 4
    seen = []
    history = vc.ramp([1.6**3 * vc.V0], lambda V, p, its: seen.append(p))
    assert len(seen) == 1 and len(history) > 1 and max(s.cutbacks for s in history) > 0
    assert history[-1].volume == pytest.approx(1.6**3 * vc.V0, rel=1e-12)
    assert seen[0] == pytest.approx(neo_hookean_balloon_pressure(1.6, MU, H, R), rel=1e-2)
    with pytest.raises(SolverError, match="volume ramp failed"):
        vc.ramp([1.6**3 * vc.V0 * 50.0], max_cutbacks=1)
    vc.destroy()


def test_pressure_control_fails_beyond_the_maximum():
    """The same balloon under prescribed pressure: load stepping stops at the limit point."""
    sheet, W, bcs = _balloon(h=2.0)
    v = ufl.TestFunction(sheet.V)
    p = dolfinx.fem.Constant(sheet.mesh, 0.0)
    F = ufl.derivative(W * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(p, v)
    problem = NonlinearProblem(F, sheet.u, bcs, prefix="balloon_pressure_", options={"snes_max_it": 12},
                               check=sheet.degeneracy_check())
    p_end = 1.2 * P_MAX
    stepper = LoadStepper(problem, lambda t: setattr(p, "value", t * p_end), dt0=0.2, dt_min=0.01,
                          describe=lambda t: f"p = {t * p_end:.4g} MPa")
    with pytest.raises(SolverError, match="load stepping failed"):
        stepper.run()
    t_last = stepper.history[-1].t if stepper.history else 0.0
    # it gets close to the maximum (measured: 0.9975 P_MAX at h = 2) and no further
    assert 0.95 * P_MAX < t_last * p_end < 1.01 * P_MAX
    problem.destroy()


def test_line_search_takes_one_volume_step_to_lambda_1_3():
    """From the unstretched balloon straight to lam = 1.3 in one solve: plain Newton diverges
    (|G| ~ 1e12), the backtracking line search of VolumeControl gets there (6 iterations, 4
    halvings), to the accuracy of the ramp (|p / p_exact - c| < 3e-4, c the faceting factor).
    (To lam = 1.6 or 2 in one step it fails too: the merit's volume weight is taken at the
    unstretched state.)"""
    comm = MPI.COMM_WORLD
    results = {}
    for line_search in (False, True):
        sheet, W, bcs = _balloon()
        vc = continuation.VolumeControl(sheet, W, bcs, prefix="balloon_ls_", line_search=line_search, max_it=40)
        V0 = vc.volume()
        A0 = _assemble(1.0 * sheet.dx, comm)
        try:
            results[line_search] = (vc.solve(V0 * 1.3**3, 0.0), vc.halvings, R * A0 / (3.0 * V0))
        except SolverError as err:
            results[line_search] = err
        finally:
            vc.destroy()
    assert isinstance(results[False], SolverError)
    assert not isinstance(results[True], SolverError), results[True]
    (p, its), halvings, c = results[True]
    assert halvings > 0 and its <= 8
    assert abs(p / neo_hookean_balloon_pressure(1.3, MU, H, R) - c) < 3e-4


def test_ramp_to_pressure_lands_on_the_target():
    """``VolumeControl.ramp_to_pressure``: adaptive volume steps from the unstretched balloon until
    p = P_MAX / 2 (the rising branch); the last step lands on the target, and the state is the
    analytic one (|p / p_exact(lam) - c| < 3e-4 at the reached lam, as for ``ramp``)."""
    comm = MPI.COMM_WORLD
    sheet, W, bcs = _balloon()
    vc = continuation.VolumeControl(sheet, W, bcs, prefix="balloon_rtp_")
    V0 = vc.volume()
    A0 = _assemble(1.0 * sheet.dx, comm)
    seen = []
    try:
        p = vc.ramp_to_pressure(0.5 * P_MAX, 0.02, lambda V, p, its, cut, wall: seen.append((V, p)))
        lam = (vc.volume() / V0) ** (1.0 / 3.0)
    finally:
        vc.destroy()
    assert p == pytest.approx(0.5 * P_MAX, rel=1e-8)
    assert len(seen) >= 3 and all(b[1] > a[1] for a, b in zip(seen, seen[1:]))
    assert abs(p / neo_hookean_balloon_pressure(lam, MU, H, R) - R * A0 / (3.0 * V0)) < 3e-4


def test_volume_control_extra_terms_assembled_apart(comm):
    """VolumeControl with a contact term: G equals dPi - p dV + the contact residual assembled
    separately (one FFCx 0.5 kernel holding the vertex rule and dV's spatial coordinate is wrong)."""
    mesh = dolfinx.mesh.create_unit_square(comm, 6, 6)
    sheet = Sheet(mesh, degree=1)
    sheet.u.interpolate(lambda x: np.vstack([0.2 * x[0] * (1 - x[0]) * x[1] * (1 - x[1]), 0 * x[0], -4.0 * x[0] * (1 - x[0]) * x[1] * (1 - x[1])]))
    mesh.topology.create_connectivity(1, 2)
    bc = sheet.clamp(dolfinx.mesh.exterior_facet_indices(mesh.topology))
    contact = PenaltyContact(sheet, Plane((0, 0, -0.05), (0, 0, 1)), 1.0, smoothing=0.01)
    v = ufl.TestFunction(sheet.V)
    energy = Ogden().energy(sheet) * sheet.dx
    vc = continuation.VolumeControl(sheet, energy, [bc], residual_terms=contact.residual(v), update=contact.update)
    vc.p.value = -0.01
    contact.update(sheet.u)
    vc._assemble_vectors()
    parts = [ufl.derivative(energy, sheet.u, v), 0.01 * ufl.derivative(sheet.enclosed_volume(), sheet.u, v),
             contact.residual(v)]
    ref_vec = vc.G.duplicate()
    ref_vec.set(0.0)
    for f in parts:
        b = dolfinx.fem.petsc.assemble_vector(compat.form(f))
        with ref_vec.localForm() as r_loc, b.localForm() as b_loc:  # ghost entries too, reduced below
            r_loc.axpy(1.0, b_loc)
    ref_vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    dolfinx.fem.petsc.set_bc(ref_vec, [bc], compat.petsc_vec(sheet.u), -1.0)
    diff = ref_vec.copy()
    diff.axpy(-1.0, vc.G)
    assert contact.max_penetration() > 0.1  # the contact term is active
    assert diff.norm() <= 1e-12 * ref_vec.norm()
    vc.destroy()
