"""The viscous fibre-reinforced ply membrane (``materials.ViscousFibreFluid``) against closed forms.

Homogeneous steps of a unit square from rest (u_n = 0): the stress of a small step of rate D is
read from the residual, R(v) = t int sigma : grad v dA for a homogeneous virtual velocity v, and
compared with the ideal fibre-reinforced Newtonian fluid in plane stress,

    sigma = 2 eta_T (D + tr D I) + 2 (eta_L - eta_T) (A D + D A) + E_fibre (a.E.a) A,

exact to first order in the step (the steps here strain by 1e-7, so to about 1e-6 relative):
simple shear with the fibres along and across the velocity (sigma_12 = eta_L gamma_dot), transverse
extension at fixed fibre length (sigma_22 = 4 eta_T eps_dot), an off-axis step of any rate with
fibre stretch; a rigid rotation of the step by 30 deg dissipates nothing; the tangent is the
residual's derivative (Taylor remainder of second order); bad parameters are refused. A ply
dead-loaded across its fibres creeps as the closed form lambda(t) = 1 / (1 - t / tau), the time
step converging at first order. The viscous friction of a resin film (``contact.ViscousFriction``)
on a sliding block: F = (eta / film) V A, whatever the normal load.
"""

from __future__ import annotations

import math

import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat
from fenform.kinematics import Sheet
from fenform.materials import ViscousFibreFluid
from fenform.solvers import NonlinearProblem

ETA_L, ETA_T, T, E_FIB, DT = 0.006, 0.004, 0.14, 1000.0, 1e-3  # set A (MPa s), ply (mm), MPa, s


def _setup(comm, angle):
    mesh = dolfinx.mesh.create_unit_square(comm, 3, 3)
    sheet = Sheet(mesh, fibre=angle)
    u_n = dolfinx.fem.Function(sheet.V)
    ply = ViscousFibreFluid(eta_L=ETA_L, eta_T=ETA_T, thickness=T, E_fibre=E_FIB)
    return sheet, u_n, ply.energy(sheet, u_n, DT) * sheet.dx


def _homogeneous(sheet, G):
    """sheet.u = G X (3x2 gradient, from rest)."""
    sheet.u.interpolate(lambda x: np.asarray(G) @ x[:2])


def _stress(sheet, energy, comm):
    """The in-plane stress (2x2) read from R(v) for the three homogeneous virtual modes."""
    s = np.zeros((2, 2))
    v = dolfinx.fem.Function(sheet.V)
    for i, j in ((0, 0), (1, 1), (0, 1)):
        G = np.zeros((3, 2))
        G[i, j] = 1.0
        v.interpolate(lambda x, G=G: G @ x[:2])
        r = comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(ufl.derivative(energy, sheet.u, v))), op=MPI.SUM)
        s[i, j] = r / T  # unit area
    s[1, 0] = s[0, 1]
    return s


def _closed_form(D, a, E):
    A = np.outer(a, a)
    return (2 * ETA_T * (D + np.trace(D) * np.eye(2)) + 2 * (ETA_L - ETA_T) * (A @ D + D @ A)
            + E_FIB * float(a @ E @ a) * A)


@pytest.mark.parametrize("angle", [0.0, math.pi / 2])
def test_simple_shear_along_and_across_the_fibres(comm, angle):
    """sigma_12 = eta_L gamma_dot whether the fibres lie along the velocity or across it."""
    sheet, _, energy = _setup(comm, angle)
    gamma_dot = 1e-4  # 1/s: the step shears by 1e-7
    _homogeneous(sheet, [[0.0, gamma_dot * DT], [0.0, 0.0], [0.0, 0.0]])
    s = _stress(sheet, energy, comm)
    assert s[0, 1] == pytest.approx(ETA_L * gamma_dot, rel=1e-5)


def test_transverse_extension_at_fixed_fibre_length(comm):
    """Fibres along x, the ply stretched along y: sigma_22 = 4 eta_T eps_dot (plane stress and
    incompressibility double the shear viscosity's 2 eta_T), sigma_11 = 2 eta_T eps_dot, no fibre
    tension."""
    sheet, _, energy = _setup(comm, 0.0)
    eps_dot = 1e-4
    _homogeneous(sheet, [[0.0, 0.0], [0.0, eps_dot * DT], [0.0, 0.0]])
    s = _stress(sheet, energy, comm)
    assert s[1, 1] == pytest.approx(4 * ETA_T * eps_dot, rel=1e-5)
    assert s[0, 0] == pytest.approx(2 * ETA_T * eps_dot, rel=1e-5)


@pytest.mark.parametrize("angle", [0.3, 1.1, 2.5])
def test_an_off_axis_step_against_the_closed_form(comm, angle):
    """An arbitrary small step (stretching the fibres too) at fibres off the axes: every stress
    component as the closed form, the fibre tension E_fibre a.E.a included."""
    sheet, _, energy = _setup(comm, angle)
    L = 1e-4 * np.array([[0.7, -0.4], [0.9, 0.3]])  # velocity gradient (1/s)
    G = np.vstack([L * DT, np.zeros((1, 2))])
    _homogeneous(sheet, G)
    F = np.eye(2) + L * DT
    E = 0.5 * (F.T @ F - np.eye(2))
    a = np.array([math.cos(angle), math.sin(angle)])
    want = _closed_form(E / DT, a, E)
    s = _stress(sheet, energy, comm)
    assert np.allclose(s, want, rtol=1e-5, atol=1e-6 * np.abs(want).max()), (s, want)


def test_a_rigid_rotation_of_the_step_is_stress_free(comm):
    """A step that turns the ply by 30 deg about z (and translates it) dissipates nothing and
    strains no fibre: the residual vanishes to round-off (objectivity)."""
    sheet, _, energy = _setup(comm, 0.4)
    c, s = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    sheet.u.interpolate(lambda x: np.vstack([(c - 1) * x[0] - s * x[1] + 2.0, s * x[0] + (c - 1) * x[1],
                                             0.0 * x[0] + 5.0]))
    R = dolfinx.fem.petsc.assemble_vector(compat.form(ufl.derivative(energy, sheet.u, ufl.TestFunction(sheet.V))))
    R.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    assert R.norm() < 1e-12


def test_the_tangent_is_the_derivative_of_the_residual(comm):
    """Taylor test at a strained state after a strained step: |R(u + e du) - R(u) - e J du|
    falls as e^2."""
    sheet, u_n, energy = _setup(comm, 0.7)
    u_n.interpolate(lambda x: np.vstack([0.1 * x[0] * x[1], 0.05 * x[0] ** 2, 0.02 * x[1]]))
    sheet.u.interpolate(lambda x: np.vstack([0.1 * x[0] * x[1] + 1e-3 * x[1], 0.05 * x[0] ** 2 + 2e-3 * x[0],
                                             0.02 * x[1] + 1e-3 * x[0] * x[1]]))
    v = ufl.TestFunction(sheet.V)
    R_form = ufl.derivative(energy, sheet.u, v)
    J = dolfinx.fem.petsc.assemble_matrix(compat.form(ufl.derivative(R_form, sheet.u, ufl.TrialFunction(sheet.V))))
    J.assemble()
    du = dolfinx.fem.Function(sheet.V)
    du.x.array[:] = np.random.default_rng(comm.rank).normal(size=du.x.array.size) * 1e-3
    du.x.scatter_forward()

    def residual():
        b = dolfinx.fem.petsc.assemble_vector(compat.form(R_form))
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return b

    u0 = sheet.u.x.array.copy()
    R0 = residual()
    Jdu = J.createVecLeft()
    J.mult(compat.petsc_vec(du), Jdu)
    rem = []
    for e in (1.0, 0.5, 0.25):
        sheet.u.x.array[:] = u0 + e * du.x.array
        r = residual()
        r.axpy(-1.0, R0)
        r.axpy(-e, Jdu)
        rem.append(r.norm())
    sheet.u.x.array[:] = u0
    rates = np.log2(np.array(rem[:-1]) / np.array(rem[1:]))
    assert np.all(rates > 1.9), (rem, rates)


def test_bad_parameters_are_refused():
    for kw in ({"eta_L": 0.0}, {"eta_T": -1.0}, {"thickness": float("nan")}, {"E_fibre": 0.0}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            ViscousFibreFluid(**kw)


def _creep(comm, dt, t_end, load):
    """A square ply, fibres along x, held at y = 0 (u_y) and x = 0 (u_x), flat (u_z = 0), pulled
    across its fibres by the dead load ``load`` (N per mm of its top edge), stepped by backward
    Euler from rest to t_end; returns the transverse stretch at the end."""
    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh, fibre=0.0)
    u_n = dolfinx.fem.Function(sheet.V)
    ply = ViscousFibreFluid(eta_L=ETA_L, eta_T=ETA_T, thickness=T, E_fibre=E_FIB)
    fdim = 1
    mesh.topology.create_connectivity(fdim, 2)
    top = dolfinx.mesh.locate_entities_boundary(mesh, fdim, lambda x: np.isclose(x[1], 1.0))
    tags = dolfinx.mesh.meshtags(mesh, fdim, top, np.ones(len(top), dtype=np.int32))
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=tags)
    v = ufl.TestFunction(sheet.V)
    F = ufl.derivative(ply.energy(sheet, u_n, dt) * sheet.dx, sheet.u, v) - load * v[1] * ds(1)
    J = ufl.derivative(F, sheet.u, ufl.TrialFunction(sheet.V))
    zero = PETSc.ScalarType(0.0)

    def held(component, dim, entities):
        dofs = dolfinx.fem.locate_dofs_topological(sheet.V.sub(component), dim, entities)
        return dolfinx.fem.dirichletbc(zero, dofs, sheet.V.sub(component))

    mesh.topology.create_connectivity(0, 2)
    vertices = np.arange(mesh.topology.index_map(0).size_local + mesh.topology.index_map(0).num_ghosts, dtype=np.int32)
    bcs = [held(1, fdim, dolfinx.mesh.locate_entities_boundary(mesh, fdim, lambda x: np.isclose(x[1], 0.0))),
           held(0, fdim, dolfinx.mesh.locate_entities_boundary(mesh, fdim, lambda x: np.isclose(x[0], 0.0))),
           held(2, 0, vertices)]
    problem = NonlinearProblem(F, sheet.u, bcs, J=J, prefix="viscous_creep_",
                               options={"snes_rtol": 1e-12, "snes_atol": 1e-14, "snes_max_it": 30})
    for _ in range(int(round(t_end / dt))):
        problem.solve()
        u_n.x.array[:] = sheet.u.x.array
    top_uy = comm.allreduce(float(np.max(sheet.u.x.array.reshape(-1, 3)[:, 1], initial=0.0)), op=MPI.MAX)
    return 1.0 + top_uy


def test_creep_of_a_strip_loaded_across_its_fibres():
    """The dead-loaded ply creeps across its fibres as the closed form says: at fixed fibre length
    the true stress is N lambda / t (the ply thins as it stretches) and sigma_22 = 4 eta_T
    lambda_dot / lambda, so lambda_dot = N lambda^2 / (4 eta_T t) and lambda(t) = 1 / (1 - t / tau),
    tau = 4 eta_T t / N. With tau = 1 s, at t = 0.25 s: lambda = 4/3; backward Euler reaches it
    at first order in the time step."""
    comm = MPI.COMM_WORLD
    tau = 1.0
    load = 4 * ETA_T * T / tau
    steps = (0.025, 0.0125, 0.00625)
    err = np.array([abs(_creep(comm, dt, 0.25, load) - 4.0 / 3.0) for dt in steps])
    rates = np.log2(err[:-1] / err[1:])
    # measured 0.0281, 0.0149, 0.0077 (rates 0.91, 0.95)
    assert np.all(err < 3 * np.array([0.0281, 0.0149, 0.0077])) and np.all((rates > 0.8) & (rates < 1.1)), (err, rates)


def test_viscous_friction_of_a_sliding_block(comm):
    """A block of area A = 1 mm^2 sliding at V on a resin film: the friction force is (eta/film) V A
    whatever the normal pressure (none enters), along the slip; a normal component of the slip
    does nothing; between two plies (slip = u_a - u_b) the forces are equal and opposite."""
    from fenform.contact import ViscousFriction

    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    V = compat.function_space(mesh, "Lagrange", 1, (3,))
    ua, ub, w_n = (dolfinx.fem.Function(V) for _ in range(3))
    law = ViscousFriction(eta=7e-4, film=0.007)  # 700 Pa s, 7 um
    speed, dt = 2.0, 0.01  # mm/s, s
    ua.interpolate(lambda x: np.vstack([speed * dt + 0 * x[0], 0 * x[0], 0.3 + 0 * x[0]]))  # slides and lifts
    n = ufl.as_vector([0.0, 0.0, 1.0])
    energy = law.energy(ua - ub, w_n, dt, n=n) * ufl.dx(domain=mesh)
    e = [dolfinx.fem.Function(V) for _ in range(3)]
    for i, f in enumerate(e):
        f.interpolate(lambda x, i=i: np.vstack([float(i == j) + 0 * x[0] for j in range(3)]))

    def force(u, d):
        return comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(ufl.derivative(energy, u, d))), op=MPI.SUM)

    want = 7e-4 / 0.007 * speed * 1.0  # N
    assert force(ua, e[0]) == pytest.approx(want, rel=1e-12)  # resists: dPi/du = -t
    assert abs(force(ua, e[1])) < 1e-15 and abs(force(ua, e[2])) < 1e-15
    assert force(ub, e[0]) == pytest.approx(-want, rel=1e-12)
    with pytest.raises(ValueError, match="film"):
        ViscousFriction(film=0.0)


@pytest.mark.parametrize("degree", [1, 2])
def test_viscous_friction_on_a_moving_tool(comm, degree):
    """The film's friction against a tool (``ViscousFriction.on_tool``), where the sheet touches it:
    a sheet at rest under a tool sliding at V along x feels (eta/film) V A along the tool's motion;
    a sheet riding with the tool feels nothing; a sheet off the tool feels nothing."""
    from fenform.contact import PenaltyContact, ViscousFriction
    from fenform.kinematics import Sheet
    from fenform.tools import Plane, Translated

    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh, degree=degree)
    u_n = dolfinx.fem.Function(sheet.V)
    speed, dt = 2.0, 0.01
    step = dolfinx.fem.Constant(mesh, np.array([speed * dt, 0.0, 0.0]))
    law = ViscousFriction(eta=7e-4, film=0.007)
    e = [dolfinx.fem.Function(sheet.V) for _ in range(3)]
    for i, f in enumerate(e):
        f.interpolate(lambda x, i=i: np.vstack([float(i == j) + 0 * x[0] for j in range(3)]))
    want = 7e-4 / 0.007 * speed * 1.0
    for lift, expected in ((-0.01, want), (0.01, 0.0)):  # the tool (z > lift) pressed 0.01 mm in, or clear
        tool = Translated(Plane((0.0, 0.0, 0.0), (0.0, 0.0, -1.0)), (0.0, 0.0, lift))
        contact = PenaltyContact(sheet, tool, 1.0)
        energy = law.on_tool(contact, u_n, step, dt)
        for riding in (False, True):
            sheet.u.interpolate(lambda x: np.vstack([(speed * dt if riding else 0.0) + 0 * x[0], 0 * x[0],
                                                     0 * x[0]]))
            contact.update(sheet.u)
            f = [comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(ufl.derivative(energy, sheet.u, d))),
                                op=MPI.SUM) for d in e]
            assert f[0] == pytest.approx(0.0 if riding else -expected, abs=1e-12)
            assert abs(f[1]) < 1e-14 and abs(f[2]) < 1e-14


def test_viscous_fibre_compression_factor(comm):
    """In fibre compression the fibre term's modulus is compression_factor E_fibre, in tension
    E_fibre: a step that shortens the fibres by 1e-6 at a fixed width reads sigma_11 = f E_fibre E11
    (plus the viscous part, as in tension); (0, 1] only."""
    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh)
    u_n = dolfinx.fem.Function(sheet.V)
    f = 0.02
    for eps in (1e-6, -1e-6):
        _homogeneous(sheet, [[eps, 0.0], [0.0, 0.0], [0.0, 0.0]])
        E11 = eps + 0.5 * eps**2
        D = np.diag([E11 / DT, 0.0])
        sym = ViscousFibreFluid(eta_L=ETA_L, eta_T=ETA_T, thickness=T, E_fibre=E_FIB)
        soft = ViscousFibreFluid(eta_L=ETA_L, eta_T=ETA_T, thickness=T, E_fibre=E_FIB, compression_factor=f)
        s_sym = _stress(sheet, sym.energy(sheet, u_n, DT) * sheet.dx, comm)[0, 0]
        s_soft = _stress(sheet, soft.energy(sheet, u_n, DT) * sheet.dx, comm)[0, 0]
        viscous = _closed_form(D, np.array([1.0, 0.0]), 0 * D)[0, 0]
        factor = 1.0 if eps > 0 else f
        # (the stress read from R is the first Piola's, (1 + eps) times the second's)
        assert s_soft == pytest.approx((1 + eps) * (viscous + factor * E_FIB * E11), rel=1e-4)
        assert s_sym == pytest.approx((1 + eps) * (viscous + E_FIB * E11), rel=1e-4)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="compression_factor"):
            ViscousFibreFluid(compression_factor=bad)


def test_viscous_friction_gate(comm):
    """With a gate length eps the film fades in as 1 / (1 + exp(g / eps)) of the gap g: at
    g = -0.01 and +0.01 mm with eps = 0.1 mm the force is that fraction of (eta/film) V A, and
    nothing acts along the normal."""
    from fenform.contact import PenaltyContact, ViscousFriction
    from fenform.kinematics import Sheet
    from fenform.tools import Plane, Translated

    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh)
    u_n = dolfinx.fem.Function(sheet.V)
    speed, dt, eps = 2.0, 0.01, 0.1
    step = dolfinx.fem.Constant(mesh, np.array([speed * dt, 0.0, 0.0]))
    law = ViscousFriction(eta=7e-4, film=0.007)
    ex, ez = dolfinx.fem.Function(sheet.V), dolfinx.fem.Function(sheet.V)
    ex.interpolate(lambda x: np.vstack([1.0 + 0 * x[0], 0 * x[0], 0 * x[0]]))
    ez.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 1.0 + 0 * x[0]]))
    for g in (-0.01, 0.01):
        contact = PenaltyContact(sheet, Translated(Plane((0.0, 0.0, 0.0), (0.0, 0.0, -1.0)), (0.0, 0.0, g)), 1.0)
        contact.update(sheet.u)
        energy = law.on_tool(contact, u_n, step, dt, gate=eps)
        f, fz = (comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(ufl.derivative(energy, sheet.u, e))),
                                op=MPI.SUM) for e in (ex, ez))
        assert f == pytest.approx(-7e-4 / 0.007 * speed / (1.0 + math.exp(g / eps)), rel=1e-12)
        assert abs(fz) < 1e-14  # the gate pushes nothing along the normal
    with pytest.raises(ValueError, match="film gate"):
        law.on_tool(contact, u_n, step, dt, gate=-1.0)
