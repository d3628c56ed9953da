"""Penalty contact (fenform.contact): patch tests, Taylor test, and the membrane pressed onto a sphere.

* bad stiffnesses and penetration limits refused;
* a flat sheet pressed on a plane (P1 and P2, the plane's closed form and the nodal gap): the
  contact pressure, penetration, force and area; the step limiter's factors reach the depth
  exactly, and a sheet pushed onto a plane from above stops at it;
* ``PenaltyContact(smoothing=eps)``: a sheet pressed on a plane sits at the gap of the
  closed-form softplus law, k eps ln(1 + exp(-g/eps)) = p, also with eps narrowed between solves;
* Taylor tests of the contact tangent on a plane, a sphere and a ``GraphTool``; the plane's
  closed form equals the nodal linearised gap;
* the membrane pressed onto a sphere, penalty continuation and a penetration bound (below);
* the contacts' node positions are the interpolated position.

The membrane pressed onto a sphere: a flat, unstressed Ogden membrane (no bending) clamped
1 mm above the apex of a rigid sphere, pushed onto it by pressure, to the final pressure
without a failed step; contact radius and penetration converge in h. Penalty continuation:
the same with the penalty raised 10x, 100x, 1000x: penetration ~ 1/k.
Failure: a penetration beyond a bound raises SolverError naming it.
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

from fenform import compat, meshing
from fenform.contact import PenaltyContact, PenetrationLimit, all_checks
from fenform.kinematics import Sheet
from fenform.materials import Ogden
from fenform.solvers import LoadStepper, NonlinearProblem, SolverError
from fenform.tools import GraphTool, Offset, Plane, RigidTool, Sphere

R_DISC, R_SPHERE, APEX_GAP, P_FINAL = 50.0, 60.0, 1.0, 0.004


# ------------------------------------------------------------------------------------ helpers

def _assemble(form):
    b = dolfinx.fem.petsc.assemble_vector(compat.form(form))
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    return b


def _all_vertices_bc_inplane(sheet):
    """Hold u_x, u_y at every node, vertices and edges (leaves the sheet free to move along z)."""
    mesh = sheet.mesh
    bcs = []
    for i in (0, 1):
        dofs = []
        for dim in (0, 1):
            mesh.topology.create_entities(dim)
            mesh.topology.create_connectivity(dim, mesh.topology.dim)  # dolfinx 0.9 needs it
            im = mesh.topology.index_map(dim)
            ents = np.arange(im.size_local + im.num_ghosts, dtype=np.int32)
            dofs.append(dolfinx.fem.locate_dofs_topological(sheet.V.sub(i), dim, ents))
        dofs = np.unique(np.concatenate(dofs)).astype(np.int32)
        bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), dofs, sheet.V.sub(i)))
    return bcs


def _contact_results(contact):
    return {
        "max_penetration": contact.max_penetration(),
        "contact_radius": contact.contact_radius(),
        # radius of the footprint (current contact area projected on the x-y plane)
        "footprint_radius": float(np.sqrt(contact.contact_area(projected_on=(0, 0, 1)) / np.pi)),
        "force_z": float(contact.contact_force()[2]),
    }


def run_sphere_press(h, k=10.0, p_final=P_FINAL, first_step=0.5, degree=1, max_penetration=None,
                     comm=MPI.COMM_WORLD, dt_min=1e-4, options=None, raise_k=(), probe=None):
    """The membrane pressed onto a sphere: returns a dict of the results (and the stepper history).
    ``probe``: optional ``probe(sheet, contact)`` called at the final load (before the penalty is
    raised), its return value stored under ``"probe"``."""
    t_start = time.perf_counter()
    md = meshing.disk(R_DISC, h, comm)
    mesh = md.mesh
    sheet = Sheet(mesh, degree=degree)
    material = Ogden()
    tool = Sphere(center=(0.0, 0.0, -APEX_GAP - R_SPHERE), radius=R_SPHERE)
    contact = PenaltyContact(sheet, tool, k)
    p = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    v = ufl.TestFunction(sheet.V)
    du = ufl.TrialFunction(sheet.V)
    # the pressure pushes DOWN (against the reference normal +z): p_signed = -p
    R_rest = ufl.derivative(material.energy(sheet) * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(-p, v)
    F = R_rest + contact.residual(v)
    J = ufl.derivative(R_rest, sheet.u, du) + contact.jacobian(du, v)
    mesh.topology.create_connectivity(1, 2)
    bc = sheet.clamp(dolfinx.mesh.exterior_facet_indices(mesh.topology))
    check = all_checks(sheet.degeneracy_check(),
                       contact.penetration_check(max_penetration) if max_penetration else None)
    opts = {"snes_rtol": 1e-9, "snes_atol": 1e-11, "snes_max_it": 50, **(options or {})}
    problem = NonlinearProblem(F, sheet.u, [bc], J=J, prefix="contact_sphere_press_", options=opts, check=check,
                               update=contact.update)

    def load(t):
        return p_final * t**3

    def set_load(t):
        p.value = load(t)

    # start: Hencky's cap of the first load level (downward), clipped to the tool surface
    w0 = 0.65 * R_DISC * (load(first_step) * R_DISC / (3.0 * material.mu0 * material.thickness)) ** (1.0 / 3.0)
    zc = -APEX_GAP - R_SPHERE

    def guess(x):
        r2 = x[0] ** 2 + x[1] ** 2
        cap = -w0 * (1.0 - r2 / R_DISC**2)
        sphere_top = zc + np.sqrt(np.maximum(R_SPHERE**2 - r2, 0.0))
        return np.vstack([0 * x[0], 0 * x[0], np.maximum(cap, sphere_top)])

    sheet.u.interpolate(guess)
    contact.update(sheet.u)
    stepper = LoadStepper(problem, set_load, dt0=first_step, dt_min=dt_min,
                          describe=lambda t: f"p = {load(t):.6g} MPa (t = {t:.4g})")
    t0 = time.perf_counter()
    try:
        stepper.run(converged_start=np.zeros_like(sheet.u.x.array))
    finally:
        solve_time = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    contact.update(sheet.u)
    res = {
        "h": h, "k": k, "dofs": compat.num_global_dofs(sheet.V),
        "steps": len(stepper.history),
        "newton": sum(r.newton_iterations for r in stepper.history),
        "cutbacks": sum(r.cutbacks for r in stepper.history),
        "solve_time": solve_time,
        "wall_time": comm.allreduce(time.perf_counter() - t_start, op=MPI.MAX),
        "history": stepper.history,
        **_contact_results(contact),
    }
    if probe is not None:
        res["probe"] = probe(sheet, contact)
    # penalty continuation at the final load: k raised in steps, Newton from the converged state
    res["raised"] = []
    for k_new in raise_k:
        contact.stiffness = k_new
        t1 = time.perf_counter()
        its = problem.solve()
        contact.update(sheet.u)
        res["raised"].append({"k": k_new, "newton": its, **_contact_results(contact),
                              "solve_time": comm.allreduce(time.perf_counter() - t1, op=MPI.MAX)})
    problem.destroy()
    return res


# ----------------------------------------------------------------------------------- validation

def test_stiffness_must_be_positive(unit_square):
    sheet = Sheet(unit_square)
    for bad in (0.0, -1.0, float("nan"), "x"):
        with pytest.raises(ValueError, match="stiffness"):
            PenaltyContact(sheet, Plane(), bad)
    c = PenaltyContact(sheet, Plane(), 1.0)
    with pytest.raises(ValueError, match="stiffness"):
        c.stiffness = -2.0
    with pytest.raises(ValueError, match="max_penetration"):
        c.penetration_check(0.0)


# ----------------------------------------------------------------------------------- patch test

@pytest.mark.parametrize("closed_form", [True, False])
@pytest.mark.parametrize("degree", [1, 2])
def test_flat_sheet_pressed_on_plane(comm, degree, closed_form):
    """Uniform pressure p pushes a flat free sheet onto a plane: p_c = p, penetration p/k, exactly;
    with the plane's closed-form gap in the forms, and without it (the nodal gap for P1, the
    quadrature points' for P2: ``at_points``)."""
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([10.0, 5.0])], [4, 3])
    sheet = Sheet(mesh, degree=degree)
    pz, k, z_plane = 0.02, 50.0, -1.0
    point, normal = (0.0, 0.0, z_plane), (0.0, 0.0, 1.0)
    tool = Plane(point=point, normal=normal) if closed_form else _NodalPlane(normal, point)
    contact = PenaltyContact(sheet, tool, k)
    assert contact.at_points == (degree == 2 and not closed_form)
    v = ufl.TestFunction(sheet.V)
    F = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(-pz, v) \
        + contact.residual(v)
    problem = NonlinearProblem(F, sheet.u, _all_vertices_bc_inplane(sheet), prefix="contact_patch_",
                               update=contact.update)
    sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 0 * x[0] + z_plane - 0.3]))  # start inside
    its = problem.solve()
    assert its <= 3  # the penalty is linear in the normal gap
    uz = sheet.u.x.array.reshape(-1, 3)[:, 2]
    assert np.allclose(uz, z_plane - pz / k, rtol=0, atol=1e-12)
    n = contact.num_owned
    assert np.allclose(contact.pressure.x.array[:n], pz, rtol=1e-10, atol=0)
    assert contact.max_penetration() == pytest.approx(pz / k, rel=1e-10)
    assert contact.max_penetration(where=lambda x: x[:, 0] < 5.0) == pytest.approx(pz / k, rel=1e-10)
    assert contact.max_penetration(where=lambda x: x[:, 0] > 100.0) == 0.0  # no node there
    assert contact.contact_force() == pytest.approx([0.0, 0.0, pz * 50.0], rel=1e-10, abs=1e-12)
    assert contact.contact_area() == pytest.approx(50.0, rel=1e-12)
    p1, g1 = contact.output_fields()
    assert np.allclose(p1.x.array, pz, rtol=1e-10) and np.allclose(g1.x.array, -pz / k, rtol=1e-10)
    problem.destroy()


# ------------------------------------------------------------------------ shortened Newton steps

def test_step_factors_reach_the_depth_exactly(comm, unit_square):
    """A flat sheet 0.1 mm above the plane z = 0 (g = 0.1), updates of -0.5 mm along z: the factor
    brings the linearised gap to -depth = -0.05, (0.1 + 0.05) / 0.5 = 0.3; with scale 2/3 (a
    generalized-alpha point) 0.45; a node already 0.2 mm inside may go 0.05 mm deeper; an update
    that stays above the floor, or moves out, is left alone."""
    sheet = Sheet(unit_square)
    contact = PenaltyContact(sheet, Plane(), 1.0)
    sheet.u.x.array.reshape(-1, 3)[:, 2] = 0.1
    contact.update(sheet.u)
    n = contact.num_owned
    down = np.tile([0.0, 0.0, -0.5], (n, 1))
    assert np.allclose(contact.step_factors(down, 0.05), 0.3, rtol=1e-12, atol=0)
    assert np.allclose(contact.step_factors(down, 0.05, scale=2.0 / 3.0), 0.45, rtol=1e-12, atol=0)
    assert np.all(contact.step_factors(0.2 * down, 0.05) == 1.0)  # to g = 0: above the floor
    assert np.all(contact.step_factors(-down, 0.05) == 1.0)  # away from the tool
    sheet.u.x.array.reshape(-1, 3)[:, 2] = -0.2
    contact.update(sheet.u)
    assert np.allclose(contact.step_factors(down, 0.05), 0.05 / 0.5, rtol=1e-12, atol=0)
    # the limiter: the whole node update scaled, in place, and counted
    limit = PenetrationLimit([contact], 0.05)
    du = np.tile([0.4, 0.0, -0.5], n).astype(float)
    assert limit(du) == (n > 0)
    assert np.allclose(du.reshape(-1, 3), [0.04, 0.0, -0.05], rtol=1e-12, atol=1e-15)
    assert limit.limited == n and limit.limited_iterations == (n > 0)
    assert not limit(np.zeros(3 * n))


def test_penetration_limit_refuses_bad_input(unit_square):
    sheet = Sheet(unit_square)
    contact = PenaltyContact(sheet, Plane(), 1.0)
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="penetration limit depth"):
            PenetrationLimit([contact], bad)
    with pytest.raises(ValueError, match="PenaltyContact"):
        PenetrationLimit([], 0.05)
    with pytest.raises(ValueError, match="block_size"):
        PenetrationLimit([contact], 0.05, block_size=4)
    with pytest.raises(ValueError, match="owned entries"):
        PenetrationLimit([contact], 0.05)(np.zeros(3 * contact.num_owned + 3))


def _push_onto_plane_from_above(comm, limit_depth):
    """A flat free sheet 0.5 mm above the plane z = 0 pushed down by p = 0.02 MPa (softplus penalty,
    eps = 0.1 mm). Returns (Newton iterations, the lowest gap after the first step, the limiter,
    the owned nodes' final gaps, their number)."""
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([10.0, 5.0])], [4, 3])
    sheet = Sheet(mesh)
    contact = PenaltyContact(sheet, Plane(), 1.0, smoothing=0.1)
    v = ufl.TestFunction(sheet.V)
    F = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(-0.02, v) \
        + contact.residual(v)
    limit = PenetrationLimit([contact], limit_depth) if limit_depth else None
    problem = NonlinearProblem(F, sheet.u, _all_vertices_bc_inplane(sheet), prefix="contact_limit_",
                               update=contact.update, step_limiter=limit,
                               options={"snes_linesearch_type": "basic", "snes_atol": 1e-12, "snes_rtol": 1e-12})
    sheet.u.x.array.reshape(-1, 3)[:, 2] = 0.5
    contact.update(sheet.u)
    n = contact.num_owned
    first = []

    def monitor(snes, it, norm):
        if it == 1:
            first.append(comm.allreduce(float(contact.gap.x.array[:n].min(initial=np.inf)), op=MPI.MIN))
    problem.snes.setMonitor(monitor)
    its = problem.solve()
    gap = contact.gap.x.array[:n].copy()
    problem.destroy()
    return its, first[0], limit, gap, n


def test_sheet_pushed_onto_plane_from_above(comm):
    """The equilibrium gap is g = -eps ln(exp(p / (k eps)) - 1), uniform, with and without the
    limiter. Off the tool the first Newton step sees only the penalty's exponential tail: the plain
    step throws the sheet 2.4 mm deep; with the limiter (0.05 mm) every node stops at exactly
    -0.05 mm (the plane is linear), and Newton needs no more iterations (measured: 7 against 8)."""
    g_exact = -0.1 * np.log(np.expm1(0.02 / (1.0 * 0.1)))
    its0, first0, _, gap0, n = _push_onto_plane_from_above(comm, 0.0)
    its1, first1, limit, gap1, _ = _push_onto_plane_from_above(comm, 0.05)
    assert np.allclose(gap0, g_exact, rtol=0, atol=1e-10) and np.allclose(gap1, g_exact, rtol=0, atol=1e-10)
    assert first0 < -1.0
    assert first1 == pytest.approx(-0.05, abs=1e-12)
    assert comm.allreduce(limit.limited, op=MPI.SUM) == comm.allreduce(n, op=MPI.SUM)  # the first step only
    assert its1 <= its0


# -------------------------------------------------------------------------------- smoothed contact

@pytest.mark.parametrize("eps", [0.05, 0.2])
def test_smoothed_penalty_gap_of_a_pressed_sheet(comm, eps):
    """A flat sheet (in-plane motion held) pushed onto z = 0 by p: k eps ln(1 + exp(-g/eps)) = p."""
    mesh = dolfinx.mesh.create_unit_square(comm, 4, 4)
    sheet = Sheet(mesh, degree=1)
    k, p = 1.0, 0.02
    contact = PenaltyContact(sheet, Plane((0, 0, 0), (0, 0, 1)), k, smoothing=eps)
    v = ufl.TestFunction(sheet.V)
    pc = dolfinx.fem.Constant(mesh, PETSc.ScalarType(p))
    # in-plane motion is held by a weak spring (the load and contact act along z only)
    R = contact.residual(v) + pc * v[2] * sheet.dx_load + 1e-3 * (sheet.u[0] * v[0] + sheet.u[1] * v[1]) * contact.dx
    bcs = []
    sheet.u.x.array[:] = 0.0
    prob = NonlinearProblem(R, sheet.u, bcs, update=contact.update,
                            options={"ksp_type": "preonly", "pc_type": "lu", "snes_rtol": 1e-12, "snes_atol": 1e-14})
    prob.solve()
    g_exact = -eps * math.log(math.expm1(p / (k * eps)))
    uz = sheet.u.x.array.reshape(-1, 3)[:, 2]
    assert np.allclose(uz, g_exact, rtol=1e-9, atol=1e-12)
    assert np.allclose(contact.pressure.x.array, p, rtol=1e-8)
    prob.destroy()
    with pytest.raises(ValueError, match="smoothing"):
        PenaltyContact(sheet, Plane(), 1.0, smoothing=-1.0)


def test_smoothing_narrowed_between_solves(comm):
    """The forming scene's continuation: the pressed sheet solved with eps = 0.2, then eps
    narrowed to 0.05 (the same compiled forms) and solved again sits at the new closed-form gap."""
    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh, degree=1)
    k, p = 1.0, 0.02
    contact = PenaltyContact(sheet, Plane((0, 0, 0), (0, 0, 1)), k, smoothing=0.2)
    v = ufl.TestFunction(sheet.V)
    pc = dolfinx.fem.Constant(mesh, PETSc.ScalarType(p))
    R = contact.residual(v) + pc * v[2] * sheet.dx_load + 1e-3 * (sheet.u[0] * v[0] + sheet.u[1] * v[1]) * contact.dx
    sheet.u.x.array[:] = 0.0
    prob = NonlinearProblem(R, sheet.u, [], update=contact.update,
                            options={"ksp_type": "preonly", "pc_type": "lu", "snes_rtol": 1e-12, "snes_atol": 1e-14})
    uz = sheet.u.x.array.reshape(-1, 3)[:, 2]
    for eps in (0.2, 0.05):
        contact.smoothing = eps
        assert contact.smoothing == pytest.approx(eps)
        prob.solve()
        assert np.allclose(uz, -eps * math.log(math.expm1(p / (k * eps))), rtol=1e-9, atol=1e-12)
    prob.destroy()
    # the forms are built with smoothing or without: no switching between the two
    with pytest.raises(ValueError, match="contact smoothing"):
        contact.smoothing = 0.0
    with pytest.raises(ValueError, match="contact smoothing"):
        PenaltyContact(sheet, Plane(), 1.0).smoothing = 0.1


# ----------------------------------------------------------------------------------- Taylor test

def _taylor_setup(comm, tool, degree=1):
    """A disc pressed partly into the tool (rim free), a smooth state with in-plane stretch."""
    md = meshing.disk(10.0, 1.5, comm)
    mesh = md.mesh
    sheet = Sheet(mesh, degree=degree)
    contact = PenaltyContact(sheet, tool, 100.0)
    v = ufl.TestFunction(sheet.V)
    R_rest = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(-0.01, v)
    # a dome dipping 0.2 mm into the tool near the centre (gap > 0 beyond r ~ 2.5 mm), plus in-plane stretch
    sheet.u.interpolate(lambda x: np.vstack([0.02 * x[0], -0.01 * x[1] + 0.003 * x[0] * x[1],
                                             -0.2 + 0.6 * (x[0] ** 2 + x[1] ** 2) / 100.0]))
    return sheet, contact, R_rest, v


def _taylor_remainders(sheet, contact, R_rest, v, J_form, eps_list, seed=3, rough=False):
    """Taylor remainders |R(u + eps du) - R(u) - eps J du| along a smooth direction du, or with
    ``rough`` one that changes sign from node to node (as a Newton update does), the same on every rank."""
    u = sheet.u
    comm = u.function_space.mesh.comm
    a = np.random.default_rng(seed).standard_normal(5)
    du = dolfinx.fem.Function(sheet.V)
    if rough:  # wavelengths ~1 mm on a 1.5 mm mesh: pseudo-random node to node
        du.interpolate(lambda x: np.vstack([a[0] * np.sin(7.3 * x[0] + 3.1 * x[1]),
                                            a[1] * np.cos(5.9 * x[1] - 4.7 * x[0]),
                                            a[2] * np.sin(6.1 * x[0]) * np.cos(8.3 * x[1])]))
    else:
        du.interpolate(lambda x: np.vstack([a[0] * np.sin(x[1] / 4), a[1] * np.cos(x[0] / 5),
                                            a[2] + a[3] * x[0] / 10 + a[4] * np.sin(x[0] * x[1] / 30)]))
    F = R_rest + contact.residual(v)
    u0 = u.x.array.copy()

    def residual_at(arr):
        u.x.array[:] = arr
        contact.update(u)
        return _assemble(F)

    b0 = residual_at(u0)
    n_active = comm.allreduce(int(np.sum(contact.gap.x.array[:contact.num_owned] < 0)), op=MPI.SUM)
    A = dolfinx.fem.petsc.assemble_matrix(compat.form(J_form))
    A.assemble()
    Jdu = A.createVecLeft()
    A.mult(compat.petsc_vec(du), Jdu)
    rem = []
    for eps in eps_list:
        b = residual_at(u0 + eps * du.x.array)
        b.axpy(-1.0, b0)
        b.axpy(-eps, Jdu)
        rem.append(b.norm())
        b.destroy()
    u.x.array[:] = u0
    contact.update(u)
    A.destroy(), Jdu.destroy(), b0.destroy()
    return np.array(rem), n_active


EPS = np.array([4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4])


def _rates(rem):
    return np.log(rem[:-1] / rem[1:]) / np.log(EPS[:-1] / EPS[1:])


def _assert_jacobian_is_the_derivative(J, R_rest, contact, sheet, v, dv):
    """The explicit jacobian (rest + ``contact.jacobian``) equals ufl.derivative of the linearised residual."""
    J_auto = ufl.derivative(R_rest + contact.residual(v), sheet.u, dv)
    A1 = dolfinx.fem.petsc.assemble_matrix(compat.form(J))
    A2 = dolfinx.fem.petsc.assemble_matrix(compat.form(J_auto))
    A1.assemble(), A2.assemble()
    A1.axpy(-1.0, A2)
    assert A1.norm() <= 1e-12 * A2.norm()
    A1.destroy(), A2.destroy()


def _second_order_with_contact_tangent(sheet, contact, R_rest, v):
    """J = dR_rest + ``contact.jacobian``; asserts partial contact and a second-order Taylor remainder."""
    dv = ufl.TrialFunction(sheet.V)
    J = ufl.derivative(R_rest, sheet.u, dv) + contact.jacobian(dv, v)
    rem, n_active = _taylor_remainders(sheet, contact, R_rest, v, J, EPS)
    n_nodes = sheet.V.dofmap.index_map.size_global
    assert 10 <= n_active < 0.9 * n_nodes  # partial contact
    assert np.all(_rates(rem) > 1.8), _rates(rem)
    return J, dv, rem


def test_taylor_partial_contact_plane(comm):
    """A (tilted) plane: n is constant, the contact tangent is exact: second-order remainder."""
    tool = Plane(point=(0.0, 0.0, 0.0), normal=(0.1, -0.05, 1.0))
    sheet, contact, R_rest, v = _taylor_setup(comm, tool)
    J, dv, rem = _second_order_with_contact_tangent(sheet, contact, R_rest, v)
    # without the contact tangent: first order (the test can fail)
    rem_bad, _ = _taylor_remainders(sheet, contact, R_rest, v, ufl.derivative(R_rest, sheet.u, dv), EPS)
    assert np.all(_rates(rem_bad) < 1.2), _rates(rem_bad)


class _NodalPlane(RigidTool):
    """A plane without its closed form: ``PenaltyContact`` takes the nodal, linearised gap."""
    gap_gradient_is_normal = True

    def __init__(self, normal, point=(0.0, 0.0, 0.0)):
        self.plane, self.name = Plane(point=point, normal=normal), "nodal plane"

    def _query(self, x):
        return self.plane._query(x)


@pytest.mark.parametrize("degree", [1, 2])
def test_plane_closed_form_equals_nodal_gap(comm, degree):
    """A plane's closed-form gap in the forms (no nodal coefficients) gives the residual and tangent
    of the nodal, linearised gap: the gap is linear in the position, so the two agree to round-off."""
    n = (0.1, -0.05, 1.0)
    sheet, closed, R_rest, v = _taylor_setup(comm, Plane(normal=n), degree)
    nodal = PenaltyContact(sheet, _NodalPlane(normal=n), closed.stiffness)  # the same sheet: one layout
    assert closed.closed_form and not nodal.closed_form
    results = []
    for contact in (closed, nodal):
        F = compat.form(R_rest + contact.residual(v))
        J = compat.form(ufl.derivative(R_rest + contact.residual(v), sheet.u, ufl.TrialFunction(sheet.V)))
        b = dolfinx.fem.petsc.assemble_vector(F)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        A = dolfinx.fem.petsc.assemble_matrix(J)
        A.assemble()
        results.append((b, A))
    (b1, A1), (b2, A2) = results
    b1.axpy(-1.0, b2)
    A1.axpy(-1.0, A2)
    assert b1.norm() <= 1e-12 * b2.norm() and A1.norm() <= 1e-12 * A2.norm()
    for o in (b1, b2, A1, A2):
        o.destroy()


def test_taylor_partial_contact_sphere(comm):
    """A sphere: the contact tangent neglects the turning of the tool normal, dn = (I - n n) du / r.
    With that curvature term added the remainder is second order, so it is the only term missing;
    without it the first-order remainder is small (penetration / radius) against a missing contact tangent."""
    Rs = 20.0
    tool = Sphere(center=(0.0, 0.0, -Rs), radius=Rs)  # apex at z = 0
    sheet, contact, R_rest, v = _taylor_setup(comm, tool)
    dv = ufl.TrialFunction(sheet.V)
    J = ufl.derivative(R_rest, sheet.u, dv) + contact.jacobian(dv, v)
    n = contact.normal
    curvature = -contact.pressure_ufl() * ufl.dot((ufl.Identity(3) - ufl.outer(n, n)) * dv, v) \
        / (Rs + contact.gap) * contact.dx
    rem_full, n_active = _taylor_remainders(sheet, contact, R_rest, v, J + curvature, EPS)
    n_nodes = sheet.V.dofmap.index_map.size_global
    assert 10 <= n_active < 0.9 * n_nodes  # partial contact
    assert np.all(_rates(rem_full) > 1.8), _rates(rem_full)
    rem, _ = _taylor_remainders(sheet, contact, R_rest, v, J, EPS)
    rem_bad, _ = _taylor_remainders(sheet, contact, R_rest, v, ufl.derivative(R_rest, sheet.u, dv), EPS)
    assert np.all(_rates(rem_bad) < 1.2)
    assert rem[-1] < 0.05 * rem_bad[-1], (rem, rem_bad)
    _assert_jacobian_is_the_derivative(J, R_rest, contact, sheet, v, dv)

    # curvature=True: the contact's own tangent has that term (N = grad n by differences)
    contact.curvature = True
    contact.update(sheet.u)
    J_curv = ufl.derivative(R_rest, sheet.u, dv) + contact.jacobian(dv, v)
    rem_curv, _ = _taylor_remainders(sheet, contact, R_rest, v, J_curv, EPS)
    assert np.all(_rates(rem_curv) > 1.8), _rates(rem_curv)
    assert np.allclose(rem_curv, rem_full, rtol=1e-3), (rem_curv, rem_full)


def _paraboloid(c=-0.05):
    """z = c (x^2 + y^2) as a GraphTool (its projected gap is not a distance)."""
    return GraphTool(lambda x, y: (c * (x**2 + y**2), np.stack([2 * c * x, 2 * c * y], -1)), name="paraboloid")


@pytest.mark.parametrize("degree", [1, 2])
def test_taylor_partial_contact_graph_tool(comm, degree):
    """GraphTool's projected gap (z - f) n_z, offset by 2 mm, is not a distance: its gradient is
    n + (z - f) grad n_z, not n. Linearised along the differenced gradient, with the turning
    of the normal (curvature=True), the remainder is second order; along n (the earlier
    linearisation) it is first order and much larger."""
    tool = Offset(_paraboloid(), 2.0)
    sheet, contact, R_rest, v = _taylor_setup(comm, tool, degree)
    contact.curvature = True
    contact.update(sheet.u)
    J, dv, rem = _second_order_with_contact_tangent(sheet, contact, R_rest, v)
    # the gap linearised along the normal instead
    exact = tool.linearisation
    tool.linearisation = lambda x, **kw: (tool.query(x).normal, exact(x, **kw)[1])
    try:
        rem_n, _ = _taylor_remainders(sheet, contact, R_rest, v, J, EPS)
    finally:
        del tool.linearisation
        contact.update(sheet.u)
    assert np.all(_rates(rem_n) < 1.3), _rates(rem_n)
    assert rem_n[-1] > 10 * rem[-1], (rem_n, rem)
    _assert_jacobian_is_the_derivative(J, R_rest, contact, sheet, v, dv)
    # along a direction that changes sign node to node, as a Newton update does: second order too
    # (P2 with the gap interpolated from the nodes was first order here: the interpolant of the nodal
    # linearised gaps is not the interpolated gap linearised along the interpolated gradient)
    rem_rough, _ = _taylor_remainders(sheet, contact, R_rest, v, J, EPS, rough=True)
    assert np.all(_rates(rem_rough) > 1.8), _rates(rem_rough)


# ------------------------------------------------------------- the membrane pressed onto a sphere

@pytest.fixture(scope="module")
def sphere_press():
    return {h: run_sphere_press(h) for h in (8.0, 4.0)}


def test_sphere_press_reaches_final_pressure_without_cutbacks(sphere_press):
    for h, r in sphere_press.items():
        assert r["history"][-1].t == pytest.approx(1.0)
        assert r["cutbacks"] == 0, (h, [(s.t, s.cutbacks) for s in r["history"]])
        assert all(s.cutbacks == 0 for s in r["history"])
        # penetration ~ p/k scale (contact pressure of the order of the applied pressure)
        assert 0.2 * P_FINAL / 10.0 < r["max_penetration"] < 5 * P_FINAL / 10.0
        # the contact zone: a proper part of the disc; the footprint radius agrees with the max radius to ~h
        assert 5.0 < r["footprint_radius"] < R_DISC
        assert abs(r["contact_radius"] - r["footprint_radius"]) < 1.5 * h


def test_sphere_press_converges_in_h(sphere_press):
    r8, r4 = sphere_press[8.0], sphere_press[4.0]
    assert r4["footprint_radius"] == pytest.approx(r8["footprint_radius"], rel=0.1)
    assert r4["max_penetration"] == pytest.approx(r8["max_penetration"], rel=0.1)


# ------------------------------------------------------------------------------ penalty continuation

def test_sphere_press_penetration_falls_as_one_over_k():
    """k raised 10x, 100x, 1000x at the final pressure (penalty continuation from the k = 10 state)."""
    ks = [100.0, 1000.0, 10000.0]
    r = run_sphere_press(8.0, k=10.0, raise_k=ks)
    assert r["cutbacks"] == 0
    pen = np.array([r["max_penetration"]] + [q["max_penetration"] for q in r["raised"]])
    slope = np.polyfit(np.log([10.0] + ks), np.log(pen), 1)[0]
    assert slope == pytest.approx(-1.0, abs=0.1), (slope, pen)
    assert all(q["newton"] <= 10 for q in r["raised"])
    # the contact zone does not depend on k (to within the penetration's effect)
    radii = [r["footprint_radius"]] + [q["footprint_radius"] for q in r["raised"]]
    assert np.ptp(radii) < 0.01 * radii[0]


# ------------------------------------------------------------------------------ failure

def test_penetration_beyond_bound_raises(comm):
    """A bound below the final penetration (7.8e-4 mm): the step to the final load is refused by the
    check, cut back, and the run ends in a SolverError naming the load level and the penetration."""
    with pytest.raises(SolverError, match=r"load stepping failed at p = 0.004 MPa.*penetration into "
                                          r"<Sphere 'sphere'> beyond the bound: .* mm > 0.0005 mm") as err:
        run_sphere_press(8.0, k=10.0, max_penetration=5e-4, dt_min=0.2)
    assert "raise the penalty" in str(err.value)


def _bent_strip(comm):
    """A 4 x 2 strip of triangles on the cylinder z = 0.1 x^2 (gdim 3: a curved reference)."""
    if comm.rank == 0:
        g = np.linspace(0.0, 1.0, 5)
        X, Y = np.meshgrid(g, g[:3], indexing="ij")
        pts = np.column_stack([X.ravel(), Y.ravel(), 0.1 * X.ravel() ** 2])
        idx = np.arange(len(pts)).reshape(5, 3)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        cells = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    else:
        pts, cells = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return compat.create_triangle_mesh(comm, cells, pts)


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("shape", ["flat", "curved"])
def test_node_positions_are_the_interpolated_position(comm, unit_square, degree, shape):
    """The contacts' node positions X + u (no interpolation) are the interpolant of the sheet's
    position x = X + u, ghosts included, on flat and curved references, P1 and P2."""
    from fenform.contact import _positions_at

    mesh = unit_square if shape == "flat" else _bent_strip(comm)
    sheet = Sheet(mesh, degree=degree)
    sheet.u.interpolate(lambda x: np.vstack([np.sin(x[0]), x[0] * x[1], np.cos(x[1])]))
    contact = PenaltyContact(sheet, Plane((0.0, 0.0, -5.0)), 1.0)
    x = _positions_at(contact, sheet.u)
    assert contact._nodes_X is not False  # the fast path was taken
    ref = dolfinx.fem.Function(contact.Q3)
    ref.interpolate(contact._position)
    np.testing.assert_allclose(x, ref.x.array.reshape(-1, 3), rtol=0, atol=1e-14)


@pytest.mark.parametrize("degree", [1, 2])
def test_contact_radius_within_a_gap_counts_the_nodes_nearer_than_it(comm, degree):
    """A sheet lifted into the paraboloid z = r^2 / 100 over the plane z = 0: the nodes nearer
    the plane than ``within`` are those with r^2 < 100 within; the largest such r, from the
    nodes' own coordinates, on every rank."""
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([-30.0, -30.0]), np.array([30.0, 30.0])], [12, 12],
                                         dolfinx.mesh.CellType.triangle)
    sheet = Sheet(mesh, degree=degree)
    X = sheet.V.tabulate_dof_coordinates()
    r2 = X[:, 0] ** 2 + X[:, 1] ** 2
    sheet.u.x.array.reshape(-1, 3)[:, 2] = r2 / 100.0
    contact = PenaltyContact(sheet, Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)), 1.0)
    contact.update(sheet.u)
    assert contact.contact_radius() == 0.0  # nothing below the plane
    for within in (0.47, 1.9, 4.9):  # r^2 bounds between the nodes' (multiples of 6.25 mm^2)
        inside = r2 < 100.0 * within
        expected = comm.allreduce(float(np.sqrt(r2[inside].max())) if inside.any() else 0.0, op=MPI.MAX)
        assert 0.0 < expected < math.sqrt(100.0 * within)
        assert contact.contact_radius(within=within) == pytest.approx(expected, rel=1e-12)
