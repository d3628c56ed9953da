"""Regularised Coulomb friction (fenform.contact.CoulombFriction): exact patch references,
Taylor tests of the return-mapping tangent, and the capstan.

Patch: a flat sheet pressed on a Plane by a known pressure p and pulled tangentially: the
friction traction is k_t d (k_t = mu p / l) while it sticks and mu p once it slides; unloading
after sliding leaves the residual slip d - l. Interface: two displacement fields on one mesh,
a given compaction pressure and normal. Capstan: a UD strip (FibreMembrane, no bending)
wrapped over a rigid Cylinder by the angle theta, held at one end by the dead load T1 and
pulled at the other until gross sliding: T2/T1 -> exp(mu theta). Measured (theta = pi/2,
mu = 0.3, R = 20 mm, k = 10 N/mm^3, last pull step; benchmarks/bench_capstan.py has the table):
error +0.24 % (h = 4 mm), -0.033 % (h = 2), +0.008 % (h = 1), -0.001 % (h = 0.5), the same to
1e-9 for l = 0.1, 0.05, 0.02 mm (in gross sliding every node is on the Coulomb cone, so the
regularisation drops out); along the sliding plateau the ratio wobbles by +-0.05 % at h = 2 mm
as nodes pass the tangent points.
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
from fenform.contact import CoulombFriction, PenaltyContact
from fenform.kinematics import Sheet
from fenform.materials import FibreMembrane, Ogden
from fenform.solvers import NonlinearProblem, SolverError
from fenform.tools import Cylinder, Plane


# ------------------------------------------------------------------------------------ helpers

def _assemble(form):
    b = dolfinx.fem.petsc.assemble_vector(compat.form(form))
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    return b


def _vertex_dofs(V, i):
    """Dofs of component i of V at every vertex (P1)."""
    mesh = V.mesh
    mesh.topology.create_connectivity(0, mesh.topology.dim)
    im = mesh.topology.index_map(0)
    return dolfinx.fem.locate_dofs_topological(V.sub(i), 0, np.arange(im.size_local + im.num_ghosts, dtype=np.int32))


def _owned(f, bs):
    n = f.function_space.dofmap.index_map.size_local
    return f.x.array.reshape(-1, bs)[:n]


# ----------------------------------------------------------------------------------- validation

def test_parameters_are_validated(unit_square):
    sheet = Sheet(unit_square)
    contact = PenaltyContact(sheet, Plane(), 1.0)
    for bad in (-0.1, float("nan"), "x"):
        with pytest.raises(ValueError, match="mu"):
            CoulombFriction.on_tool(contact, bad, 0.1)
    for bad in (0.0, -1.0, float("inf"), None):
        with pytest.raises(ValueError, match="slip_length"):
            CoulombFriction.on_tool(contact, 0.3, bad)
    f = CoulombFriction.on_tool(contact, 0.3, 0.1)
    with pytest.raises(ValueError, match="mu"):
        f.mu = -1.0
    with pytest.raises(ValueError, match="slip_length"):
        f.slip_length = 0.0
    f.mu, f.slip_length = 0.2, 0.5
    assert (f.mu, f.slip_length) == (0.2, 0.5)


# ----------------------------------------------------------------------------------- patch test

def test_patch_stick_slip_unload(comm):
    """Flat free sheet pressed by p on a plane; u_x prescribed on every node (uniform pull d)."""
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([10.0, 5.0])], [4, 3])
    area = 50.0
    sheet = Sheet(mesh)
    pz, k, mu, l = 0.02, 50.0, 0.3, 0.1
    contact = PenaltyContact(sheet, Plane(), k)
    friction = CoulombFriction.on_tool(contact, mu, l)
    v = ufl.TestFunction(sheet.V)
    R_rest = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(-pz, v)
    F = R_rest + contact.residual(v) + friction.residual(v)
    d = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    bc = dolfinx.fem.dirichletbc(d, _vertex_dofs(sheet.V, 0), sheet.V.sub(0))
    pull = NonlinearProblem(F, sheet.u, [bc], prefix="friction_pull_", update=contact.update)
    sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 0 * x[0] - 0.3]))  # start inside
    kt, limit = mu * pz / l, mu * pz
    for dd in (0.02, 0.05, 0.08, 0.2, 0.3):  # stick (k_t d < mu p) up to d = l, then slip
        d.value = dd
        pull.solve()
        friction.commit()
        fx, fy, fz = friction.force()
        assert fx == pytest.approx(-min(kt * dd, limit) * area, rel=1e-10)
        assert abs(fy) < 1e-12 and abs(fz) < 1e-12
        t = _owned(friction.traction_n, 3)
        assert np.allclose(t[:, 0], -min(kt * dd, limit), rtol=1e-10, atol=0)
    s1, t1 = friction.output_fields()
    assert s1.name == "slip" and t1.name == "friction_traction"
    # sliding: 0.2 - l at d = 0.2 (the trial traction k_t d exceeds mu p), +0.1 at d = 0.3
    assert np.allclose(_owned(s1, 1), 0.3 - l, rtol=1e-10)
    assert np.allclose(_owned(t1, 3)[:, 0], -limit, rtol=1e-10)
    # unload: release u_x, no tangential load: sticks back elastically, residual slip d - l
    free = NonlinearProblem(F, sheet.u, [], prefix="friction_free_", update=contact.update)
    free.solve()
    friction.commit()
    ux = _owned(sheet.u, 3)[:, 0]
    assert np.allclose(ux, 0.3 - l, rtol=0, atol=1e-10)
    assert np.allclose(_owned(friction.traction_n, 3), 0.0, atol=1e-12)
    assert np.allclose(_owned(friction.output_fields()[0], 1), 0.3 - l, rtol=1e-10)  # nothing slid back
    pull.destroy(), free.destroy()


def test_interface_two_fields(comm):
    """An interface between two displacement fields on one mesh (a layer a on a layer b), a given
    compaction pressure 0.1 MPa and normal e_z: a carries a tangential load q = mu p / 2 while b is
    held, then b is moved by D = 0.2 mm, then q is reversed; a sticks throughout."""
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([4.0, 2.0])], [2, 2])
    V = compat.function_space(mesh, "Lagrange", 1, (3,))
    ua, ub = dolfinx.fem.Function(V), dolfinx.fem.Function(V)  # b: moved by hand (a prescribed layer)
    va = ufl.TestFunction(V)
    p, mu, l = 0.1, 0.3, 0.05
    friction = CoulombFriction(ua - ub, (0.0, 0.0, 1.0), p, mu, l, mesh=mesh, u=ua)
    q = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    F = friction.residual(va) - q * va[0] * ufl.dx(domain=mesh)
    bcs = [dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), _vertex_dofs(V, 2), V.sub(2))]  # no normal stiffness
    problem = NonlinearProblem(F, ua, bcs, J=friction.jacobian(ufl.TrialFunction(V), va),
                               prefix="friction_interface_")
    kt = mu * p / l
    for qq, D, expected in ((0.5 * mu * p, 0.0, 0.5 * l), (0.5 * mu * p, 0.2, 0.2 + 0.5 * l),
                            (-0.5 * mu * p, 0.2, 0.2 - 0.5 * l)):
        q.value = qq
        # start from a carried along with b (from a state sliding against the force-controlled layer,
        # whose only tangential stiffness is the friction, the slip tangent is singular along the slip)
        ua.x.array.reshape(-1, 3)[:, 0] += D - ub.x.array.reshape(-1, 3)[0, 0]
        ub.x.array.reshape(-1, 3)[:, 0] = D
        problem.solve()
        friction.commit()
        assert np.allclose(_owned(ua, 3)[:, 0], expected, rtol=0, atol=1e-10), (_owned(ua, 3)[:, 0], expected)
        assert np.allclose(_owned(ua, 3)[:, 1], 0.0, atol=1e-12)
        assert friction.force()[0] == pytest.approx(-qq * 8.0, rel=1e-10)  # t on a balances q
    assert kt * 0.5 * l == pytest.approx(0.5 * mu * p)
    assert np.allclose(_owned(friction.output_fields()[0], 1), 0.0, atol=1e-12)  # it never slid
    problem.destroy()


# ----------------------------------------------------------------------------------- Taylor test

EPS = np.array([4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4])


def _rates(rem):
    return np.log(rem[:-1] / rem[1:]) / np.log(EPS[:-1] / EPS[1:])


def _taylor(comm, slip_length):
    """A disc partly pressed into a tilted plane, history committed at a sheared state A,
    tested at B = A + a tangential shift (0.04 mm): all stick for l = 100 mm, all slide for l = 1e-3."""
    md = meshing.disk(10.0, 1.5, comm)
    sheet = Sheet(md.mesh)
    tool = Plane(point=(0.0, 0.0, 0.0), normal=(0.1, -0.05, 1.0))
    contact = PenaltyContact(sheet, tool, 100.0)
    friction = CoulombFriction.on_tool(contact, 0.3, slip_length)
    v, dv = ufl.TestFunction(sheet.V), ufl.TrialFunction(sheet.V)
    R_rest = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(-0.01, v)
    base = lambda x: np.vstack([0.02 * x[0], -0.01 * x[1] + 0.003 * x[0] * x[1],
                                -0.2 + 0.6 * (x[0] ** 2 + x[1] ** 2) / 100.0])
    sheet.u.interpolate(base)
    contact.update(sheet.u)
    friction.commit()  # slip_n = u_A, t_n = 0 (nothing moved since construction... except u)
    sheet.u.interpolate(lambda x: base(x) + np.vstack([0.03 + 0.002 * x[1], -0.02 + 0.001 * x[0], 0 * x[0]]))
    contact.update(sheet.u)
    friction.commit()  # history at A: t_n != 0
    sheet.u.interpolate(lambda x: base(x) + np.vstack([0.06 + 0.004 * x[1], -0.04 + 0.002 * x[0] ** 2 / 10,
                                                       0.01 * x[0] / 10]))
    contact.update(sheet.u)
    F = R_rest + contact.residual(v) + friction.residual(v)
    J = ufl.derivative(R_rest, sheet.u, dv) + contact.jacobian(dv, v) + friction.jacobian(dv, v)
    J_nofric = ufl.derivative(R_rest, sheet.u, dv) + contact.jacobian(dv, v)
    u = sheet.u
    a = np.random.default_rng(3).standard_normal(5)
    du = dolfinx.fem.Function(sheet.V)
    du.interpolate(lambda x: np.vstack([a[0] * np.sin(x[1] / 4), a[1] * np.cos(x[0] / 5),
                                        a[2] + a[3] * x[0] / 10 + a[4] * np.sin(x[0] * x[1] / 30)]))
    u0 = u.x.array.copy()

    def residual_at(arr):
        u.x.array[:] = arr
        contact.update(u)
        return _assemble(F)

    b0 = residual_at(u0)
    # state at B: how many contact nodes stick / slide
    slipping = dolfinx.fem.Function(friction.H)
    slipping.interpolate(compat.expression(ufl.conditional(friction.slipping(), 1.0, 0.0), friction.H))
    pf = dolfinx.fem.Function(friction.H)
    pf.interpolate(compat.expression(contact.pressure_ufl(), friction.H))
    n_own = friction.H.dofmap.index_map.size_local
    inc = pf.x.array[:n_own] > 0
    counts = [comm.allreduce(int(c), op=MPI.SUM) for c in
              (np.sum(inc), np.sum(inc & (slipping.x.array[:n_own] > 0.5)))]
    out = []
    for Jf in (J, J_nofric):
        A = dolfinx.fem.petsc.assemble_matrix(compat.form(Jf))
        A.assemble()
        Jdu = A.createVecLeft()
        A.mult(compat.petsc_vec(du), Jdu)
        rem = []
        for eps in EPS:
            b = residual_at(u0 + eps * du.x.array)
            b.axpy(-1.0, b0)
            b.axpy(-eps, Jdu)
            rem.append(b.norm())
            b.destroy()
        A.destroy(), Jdu.destroy()
        out.append(np.array(rem))
    u.x.array[:] = u0
    b0.destroy()
    return out[0], out[1], counts


@pytest.mark.parametrize("state", ["stick", "slip"])
def test_taylor_friction_tangent(comm, state):
    rem, rem_bad, (in_contact, sliding) = _taylor(comm, 100.0 if state == "stick" else 1e-3)
    assert in_contact >= 20
    assert sliding == (0 if state == "stick" else in_contact), (sliding, in_contact)
    assert np.all(_rates(rem) > 1.8), _rates(rem)
    assert np.all(_rates(rem_bad) < 1.2), _rates(rem_bad)  # without the friction tangent: first order


# ----------------------------------------------------------------------------------- the capstan

THETA, MU = math.pi / 2, 0.3


def capstan_geometry(R, theta):
    """Wrap angles phi1 > phi2 (the strip goes over the top, from phi1 down to phi2), tangent points
    P1, P2 and the unit directions t1, t2 of travel there (2D, in the cross-section)."""
    p1, p2 = math.pi / 2 + theta / 2, math.pi / 2 - theta / 2
    P1, P2 = R * np.array([math.cos(p1), math.sin(p1)]), R * np.array([math.cos(p2), math.sin(p2)])
    t1, t2 = np.array([math.sin(p1), -math.cos(p1)]), np.array([math.sin(p2), -math.cos(p2)])
    return p1, P1, P2, t1, t2


def strip_path(s, R, theta, L):
    """Points (n, 2) at arc length s of the path leg 1 (length L), arc (R theta), leg 2 (L);
    beyond either end the legs continue straight."""
    p1, P1, P2, t1, t2 = capstan_geometry(R, theta)
    s = np.asarray(s, float)
    phi = p1 - np.clip(s - L, 0.0, R * theta) / R
    out = R * np.c_[np.cos(phi), np.sin(phi)]
    return out + np.minimum(s - L, 0.0)[:, None] * t1 + np.maximum(s - L - R * theta, 0.0)[:, None] * t2


def capstan_mesh(comm, R, theta, L, W, h):
    """The flat reference strip [0, 2L + R theta] x [-W/2, W/2] (s, width), nodes at the tangent points."""
    nl, na, nw = max(1, round(L / h)), max(2, round(R * theta / h)), max(1, round(W / h))
    s = np.concatenate([np.linspace(0, L, nl + 1)[:-1], L + np.linspace(0, R * theta, na + 1)[:-1],
                        L + R * theta + np.linspace(0, L, nl + 1)])
    z = np.linspace(-W / 2, W / 2, nw + 1)
    ns = len(s)
    if comm.rank == 0:
        pts = np.array([[si, zj] for zj in z for si in s])
        cells = []
        for j in range(nw):
            for i in range(ns - 1):
                a, b, c, d = j * ns + i, j * ns + i + 1, (j + 1) * ns + i + 1, (j + 1) * ns + i
                cells += [[a, b, c], [a, c, d]] if (i + j) % 2 == 0 else [[a, b, d], [b, c, d]]
        cells = np.array(cells)
    else:
        pts, cells = np.zeros((0, 2)), np.zeros((0, 3), dtype=np.int64)
    return compat.create_triangle_mesh(comm, cells, pts), s[1] - s[0]


def ramp(problem, set_load, on_step, dt0=0.1, dt_max=0.1, dt_min=1e-3, easy=5):
    """t from 0 to 1; Newton starts each step from the last converged state, cut back (halved) on
    failure. Not LoadStepper: its secant predictor extrapolates the sliding along the arc on a
    straight line, lifting every node off the cylinder (by ~ ds^2 / 2R > the penetration), so that
    Newton starts without contact. Returns [(t, Newton iterations, cut-backs)]."""
    t, dt, steps, cut = 0.0, dt0, [], 0
    u = problem.u
    last = u.x.array.copy()
    while t < 1 - 1e-12:
        t_new = min(t + dt, 1.0)
        set_load(t_new)
        try:
            its = problem.solve()
        except SolverError:
            u.x.array[:] = last
            cut += 1
            dt *= 0.5
            if dt < dt_min:
                raise
            continue
        t, last = t_new, u.x.array.copy()
        steps.append((t, its, cut))
        on_step(t, its)
        cut = 0
        if its <= easy:
            dt = min(1.5 * dt, dt_max)
    return steps


def run_capstan(h=2.0, slip_length=0.05, theta=THETA, mu=MU, R=20.0, L=10.0, W=4.0, line_tension=0.5, k=10.0,
                pull=2.0, dt=0.1, comm=MPI.COMM_WORLD):
    """The capstan: a UD strip (FibreMembrane, fibres along it, no bending) over a rigid Cylinder
    (radius R, axis z) by the wrap angle theta, straight legs of length L, width W.

    The reference strip is flat, the start wraps it on the cylinder (an isometry: no strain).
    End 1 carries the dead load T1 = line_tension * W along its leg (on its first row of cells),
    end 2 is held. (i) Frictionless pretension (mu = 0): T2 = T1. (ii) mu set, history committed,
    end 2 pulled along its leg by ``pull`` mm in steps of ``dt * pull``; T2 is the reaction there.
    Returns a dict: dofs, steps, Newton iterations, cut-backs, history [(pull mm, T2/T1, fraction of
    the contact points sliding)], ratio at
    the last step, err = ratio / exp(mu theta) - 1, wall time.
    """
    t_start = time.perf_counter()
    mesh, h_leg = capstan_mesh(comm, R, theta, L, W, h)
    p1, P1, P2, t1, t2 = capstan_geometry(R, theta)
    stot = 2 * L + R * theta
    X = ufl.SpatialCoordinate(mesh)
    sheet = Sheet(mesh)
    mat = FibreMembrane()
    contact = PenaltyContact(sheet, Cylinder(point=(0, 0, 0), axis=(0, 0, 1), radius=R), k,
                             curvature=True)  # with the turning of the cylinder's normal
    friction = CoulombFriction.on_tool(contact, 0.0, slip_length)
    v, du = ufl.TestFunction(sheet.V), ufl.TrialFunction(sheet.V)
    T1 = line_tension * W
    band = ufl.conditional(ufl.lt(X[0], 0.999 * h_leg), 1.0, 0.0)
    qs = -T1 / (W * h_leg)
    load = band * ufl.dot(ufl.as_vector([qs * float(t1[0]), qs * float(t1[1]), 0.0]), v) \
        * ufl.dx(domain=mesh, metadata={"quadrature_degree": 1})
    R_rest = ufl.derivative(mat.energy(sheet) * sheet.dx, sheet.u, v) - load
    F = R_rest + contact.residual(v) + friction.residual(v)
    J = ufl.derivative(R_rest, sheet.u, du) + contact.jacobian(du, v) + friction.jacobian(du, v)
    dofs = dolfinx.fem.locate_dofs_geometrical(sheet.V, lambda x: np.isclose(x[0], stot))
    uD = dolfinx.fem.Function(sheet.V)
    problem = NonlinearProblem(F, sheet.u, [dolfinx.fem.dirichletbc(uD, dofs)], J=J, prefix="capstan_",
                               update=contact.update,
                               options={"snes_rtol": 1e-9, "snes_atol": 1e-10, "snes_max_it": 30})

    def wrapped(x, eps=0.0, inset=0.0):
        """Displacement wrapping the flat strip on the cylinder, stretched by eps (end 2 fixed)."""
        sp = stot - (1 + eps) * (stot - x[0])
        xy = strip_path(sp, R, theta, L)
        xy[(sp > L) & (sp < L + R * theta)] *= (R - inset) / R
        return np.vstack([xy[:, 0] - x[0], xy[:, 1] - x[1], x[1]])  # (s, w) -> (path(s), w e_z)

    uD.interpolate(wrapped)
    sheet.u.interpolate(lambda x: wrapped(x, line_tension / (mat.E1 * mat.thickness), 0.3 * line_tension / (R * k)))
    contact.update(sheet.u)
    problem.solve()  # (i) frictionless pretension
    friction.commit()
    friction.mu = mu
    F_form = compat.form(F)
    owned = dofs[dofs < sheet.V.dofmap.index_map.size_local]

    def ratio():
        contact.update(sheet.u)
        b = dolfinx.fem.petsc.assemble_vector(F_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        f = comm.allreduce(b.getArray(readonly=True).reshape(-1, 3)[owned].sum(axis=0), op=MPI.SUM)
        b.destroy()
        return float(f[0] * t2[0] + f[1] * t2[1]) / T1

    hist = [(0.0, ratio(), 0.0)]

    def set_load(t):
        uD.interpolate(lambda x: wrapped(x) + pull * t * np.array([t2[0], t2[1], 0.0])[:, None])

    flag = dolfinx.fem.Function(friction.H)
    pH = dolfinx.fem.Function(friction.H)
    flag_expr = compat.expression(ufl.conditional(friction.slipping(), 1.0, 0.0), friction.H)
    p_expr = compat.expression(contact.pressure_ufl(), friction.H)
    nH = friction.H.dofmap.index_map.size_local

    def sliding_fraction():
        """Of the history points in contact, the fraction on the Coulomb cone (sliding) in this step."""
        flag.interpolate(flag_expr)
        pH.interpolate(p_expr)
        on = pH.x.array[:nH] > 0
        n_on, n_sl = (comm.allreduce(int(c), op=MPI.SUM) for c in (on.sum(), (on & (flag.x.array[:nH] > 0.5)).sum()))
        return n_sl / max(n_on, 1)

    def on_step(t, its):
        contact.update(sheet.u)
        fraction = sliding_fraction()
        friction.commit()
        hist.append((pull * t, ratio(), fraction))

    t0 = time.perf_counter()
    steps = ramp(problem, set_load, on_step, dt0=dt, dt_max=dt)
    solve_time = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    exact = math.exp(mu * theta)
    res = dict(h=h, slip_length=slip_length, theta=theta, dofs=compat.num_global_dofs(sheet.V), steps=len(steps),
               newton=sum(s[1] for s in steps), cutbacks=sum(s[2] for s in steps), history=np.array(hist),
               ratio=hist[-1][1], exact=exact, err=hist[-1][1] / exact - 1, solve_time=solve_time,
               wall_time=comm.allreduce(time.perf_counter() - t_start, op=MPI.MAX))
    problem.destroy()
    return res


@pytest.fixture(scope="module")
def capstan_h2():
    return run_capstan(h=2.0)


def test_capstan_ratio(capstan_h2):
    """T2/T1 = exp(mu theta) in gross sliding. The measured error at h = 2 mm is -0.033 % (+0.24 % at
    4 mm, +0.008 % at 1 mm, see the module docstring); along the sliding plateau it wobbles within
    -0.07 % .. +0.03 % (nodes passing the tangent points). Bound: 0.1 %, 2.4x below the h = 4 error."""
    r = capstan_h2
    hist = r["history"]
    assert hist[0, 1] == pytest.approx(1.0, abs=1e-3)  # frictionless pretension: T2 = T1
    plateau = hist[hist[:, 0] >= 0.6, 1]  # gross sliding from a pull of ~0.4 mm on
    assert len(plateau) >= 5
    assert np.all(np.abs(plateau / r["exact"] - 1) < 1e-3), plateau / r["exact"] - 1
    assert abs(r["err"]) < 1e-3
    assert hist[1, 1] < plateau.min()  # it sticks partly first, below the sliding tension
    assert np.all(hist[hist[:, 0] >= 0.6, 2] == 1.0)  # gross sliding: every contact point on the cone
    assert hist[1, 2] < 1.0  # the first step: partly stuck
    assert r["cutbacks"] == 0


@pytest.mark.slow
def test_capstan_converges_in_h():
    """h = 4, 2, 1: the error falls (0.24 %, 0.033 %, 0.008 %) and is independent of the slip length."""
    errs = {h: run_capstan(h=h)["err"] for h in (4.0, 2.0, 1.0)}
    assert abs(errs[2.0]) < 0.3 * abs(errs[4.0]) and abs(errs[1.0]) < 0.5 * abs(errs[2.0]), errs
    assert abs(errs[1.0]) < 2e-4, errs
    r = run_capstan(h=2.0, slip_length=0.02)
    assert r["err"] == pytest.approx(errs[2.0], abs=1e-8)


@pytest.mark.slow
def test_capstan_half_turn():
    """theta = pi: exp(0.3 pi) = 2.566."""
    r = run_capstan(h=1.0, theta=math.pi)
    assert abs(r["err"]) < 1e-3, r["err"]
