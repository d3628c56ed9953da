"""The sliding interface between two plies (``contact.PlyInterface``) against closed forms.

Two plies of one strip, L x W = 100 x 20 mm, the lower held, the upper moved:

* a sliding block: the upper slid along x at V, step by step, up to 30 mm (a large slip: the
  pairs move on by many cells), feels F = (eta / film) V A, whatever the normal load; A the
  overlap of the plies, so F falls by (eta / film) V W per mm of slide (exact on a mesh that
  repeats itself every cell, the slides whole cells), and is 0 beyond the film's gate;
* a ply pushed by a traction tau over the lower one, solved by Newton (``NonlinearProblem`` with
  the interface's residual and tangent): it slides at V = tau film / eta;
* adhesion: lifting the upper ply costs the pull-off work sigma_a (d_a - r/2) - sigma_a^2/(2k)
  per area; the plateau's force is sigma_a A, and nothing acts beyond the reach;
* the forces on the two plies are equal and opposite, for any shapes and slips;
* two plies riding together (a rigid motion of both, by tens of mm and a rotation) feel nothing;
* Taylor tests: the residual is the energy's gradient (the pairing recomputed), the tangent the
  residual's derivative (the pairing held), both with remainders of second order;
* bad parameters are refused naming them.

The same on 2 ranks (every rank pairs every node; the rows are each rank's own).
"""

from __future__ import annotations

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat
from fenform.contact import PlyInterface
from fenform.kinematics import StackedSheets
from fenform.materials import Ogden
from fenform.solvers import NonlinearProblem

L, W = 100.0, 20.0
ETA, FILM = 7e-4, 0.007  # MPa s, mm (Haanappel et al.)


def _strip(comm, degree, nx=20, ny=4):
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([L, W])], [nx, ny],
                                         dolfinx.mesh.CellType.triangle)
    return StackedSheets(mesh, 2, degree=degree)


def _set(stack, k, f):
    """Ply k's displacement from f(X) -> (3, n)."""
    X = stack.V.tabulate_dof_coordinates()
    stack.ply(k)[:] = np.asarray(f(X.T)).T


def _residual(stack, iface):
    """The interface's residual summed over each ply's nodes and the ranks: (2, 3)."""
    return stack.mesh.comm.allreduce(_vector(stack, iface).reshape(-1, 2, 3).sum(axis=0))


@pytest.mark.parametrize("degree", [1, 2])
def test_a_sliding_ply_feels_eta_over_film_times_velocity_times_overlap(comm, degree):
    stack = _strip(comm, degree)
    dt, V = 0.25, 10.0  # s, mm/s: 2.5 mm a step
    forces = {}
    for load in (0.05, 0.3):  # the upper ply pressed into the lower by this much (mm)
        stack.u.x.array[:] = 0.0
        _set(stack, 1, lambda x: np.vstack([0 * x[0], 0 * x[0], -load + 0 * x[0]]))
        iface = PlyInterface(stack, 0, 1, dt, eta=ETA, film=FILM)
        assert np.allclose(iface.normal_traction, -iface.k * load)
        for step in range(1, 13):  # 30 mm
            stack.ply(1)[:, 0] += V * dt
            iface.update()
            forces[(load, step)] = _residual(stack, iface)
            iface.commit()
    for step in range(1, 13):
        assert np.allclose(forces[(0.05, step)][:, :2], forces[(0.3, step)][:, :2], rtol=1e-12, atol=1e-12)
    per_mm = ETA / FILM * V * W  # N per mm of slide
    F = np.array([forces[(0.05, s)][1, 0] for s in range(1, 13)])  # what holds the upper ply to its slide
    # the first step from full overlap: the lumped areas sum to L W exactly
    assert F[0] == pytest.approx(ETA / FILM * V * L * W, rel=1e-12)
    # slides of whole cells (5 mm): the overlap falls by W per mm
    whole = [(s, 2.5 * s) for s in range(2, 13, 2)]
    for (s1, x1), (s2, x2) in zip(whole, whole[1:]):
        assert F[s1 - 1] - F[s2 - 1] == pytest.approx(per_mm * (x2 - x1), rel=1e-9)
    # equal and opposite, along x only
    for s in range(1, 13):
        f = forces[(0.05, s)]
        assert np.allclose(f[0], -f[1], atol=1e-12 * abs(F[0]))
        assert abs(f[1, 1]) < 1e-12 * F[0]
    # opened beyond twice the gate: no film
    stack.u.x.array[:] = 0.0
    _set(stack, 1, lambda x: np.vstack([0 * x[0], 0 * x[0], 0.25 + 0 * x[0]]))
    iface = PlyInterface(stack, 0, 1, dt, gate=0.1)
    stack.ply(1)[:, 0] += V * dt
    iface.update()
    assert np.allclose(_residual(stack, iface)[:, :2], 0.0, atol=1e-14)


def test_a_ply_pushed_over_another_slides_at_tau_film_over_eta(comm):
    stack = _strip(comm, 1)
    dt = dolfinx.fem.Constant(stack.mesh, PETSc.ScalarType(0.1))
    iface = PlyInterface(stack, 0, 1, dt, eta=ETA, film=FILM)
    tau = 0.05  # MPa along x on the upper ply
    membrane = Ogden.neo_hookean(0.1, thickness=0.14)
    sheets, tests = stack.sheets, stack.tests
    Pi = sum(membrane.energy(s) * s.dx for s in sheets)
    F = sum(ufl.derivative(Pi, s.u, v) for s, v in zip(sheets, tests)) - tau * tests[1][0] * sheets[1].dx
    F = stack.on_unknown(F)
    # the lower ply held; the upper free along x only
    V = stack.V
    stack.mesh.topology.create_connectivity(2, 2)
    cmap = stack.mesh.topology.index_map(2)
    facets_all = np.arange(cmap.size_local + cmap.num_ghosts, dtype=np.int32)
    dofs = [dolfinx.fem.locate_dofs_topological(V.sub(c), 2, facets_all) for c in (0, 1, 2, 4, 5)]
    bcs = [dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), d, V.sub(c)) for d, c in zip(dofs, (0, 1, 2, 4, 5))]

    def update(u):
        stack.sync()
        iface.update(u)

    problem = NonlinearProblem(F, stack.u, bcs, prefix="plyslide_", update=update,
                               residual_terms=iface.add_residual, jacobian_terms=iface.add_jacobian,
                               options={"snes_rtol": 1e-12, "snes_atol": 1e-13})
    n = stack.V.dofmap.index_map.size_local
    step = tau * FILM / ETA * 0.1  # mm: V dt
    means = []
    for k in range(2):
        its = problem.solve()
        # from full overlap the friction is quadratic and the uniform slide the membrane's null mode:
        # one Newton step
        assert k > 0 or its == 1
        x = stack.ply(1)[:n, 0]
        if k == 0:  # full overlap: every node of the lower ply pairs with the upper, the slide is uniform
            assert comm.allreduce(float(np.abs(x - step).max()), op=MPI.MAX) < 1e-9 * step
        means.append(comm.allreduce(float(x.sum())) / comm.allreduce(len(x)))
        iface.commit()
    # the next step: the lower ply's first column, beyond the upper's edge now, carries nothing
    assert 1.0 < (means[1] - means[0]) / step < 1.1
    problem.destroy()


def test_adhesion_costs_its_pull_off_work(comm):
    stack = _strip(comm, 2)
    iface = PlyInterface(stack, 0, 1, 0.1, stiffness=1.0, adhesion=0.1, reach=2.0, release=0.2)
    k, s, d, r = 1.0, 0.1, 2.0, 0.2
    # the openings, the law's kinks among them (a trapezoid rule is then exact)
    lift = np.unique(np.concatenate([np.linspace(0.0, 2.5, 26), [s / k, d - r, d]]))
    Fz = []
    for z in lift:
        stack.ply(1)[:, 2] = z
        iface.update()
        Fz.append(_residual(stack, iface)[1, 2])  # the force that lifts the upper ply against the adhesive
    Fz = np.array(Fz)
    work = np.sum(0.5 * (Fz[1:] + Fz[:-1]) * np.diff(lift))
    assert work == pytest.approx((s * (d - r / 2) - s**2 / (2 * k)) * L * W, rel=1e-10)
    assert work == pytest.approx(iface.pull_off_work() * L * W, rel=1e-12)
    plateau = (lift > s / k + 1e-9) & (lift < d - r - 1e-9)
    assert np.allclose(Fz[plateau], s * L * W, rtol=1e-10)
    assert np.allclose(Fz[lift > d], 0.0, atol=1e-12)


def _curved_state(stack):
    """Both plies bent into a bump, the upper slid by 7 mm and sheared, opened a little."""
    _set(stack, 0, lambda x: np.vstack([0.3 * np.sin(x[1] / 7), 0 * x[0], 4 * np.sin(np.pi * x[0] / L)]))
    _set(stack, 1, lambda x: np.vstack([7.0 + 0.02 * x[1], 0.5 * np.sin(x[0] / 9),
                                        4 * np.sin(np.pi * (x[0] + 7.0) / L) + 0.03 * np.cos(x[0] / 5)]))


@pytest.mark.parametrize("degree", [1, 2])
def test_the_forces_on_the_two_plies_are_equal_and_opposite(comm, degree):
    stack = _strip(comm, degree)
    iface = PlyInterface(stack, 0, 1, 0.05)
    _curved_state(stack)
    iface.update()
    iface.commit()
    stack.ply(1)[:, 0] += 1.5
    stack.ply(0)[:, 1] -= 0.4
    iface.update()
    f = _residual(stack, iface)
    assert np.abs(f[1]).max() > 1.0  # (friction and contact act)
    assert np.allclose(f[0], -f[1], atol=1e-11 * np.abs(f).max())


def test_plies_riding_together_feel_nothing(comm):
    stack = _strip(comm, 2)
    iface = PlyInterface(stack, 0, 1, 0.05)
    c, s = np.cos(np.radians(10.0)), np.sin(np.radians(10.0))

    def rigid(x):
        return np.vstack([c * x[0] - s * x[1] - x[0] + 30.0, s * x[0] + c * x[1] - x[1] - 10.0, 5.0 + 0 * x[0]])

    _set(stack, 0, rigid)
    _set(stack, 1, rigid)
    iface.update()
    assert np.abs(_residual(stack, iface)).max() < 1e-10
    assert abs(iface.energy) < 1e-10


def _vector(stack, iface):
    b = compat.create_vector(compat.form(ufl.dot(stack.test, ufl.as_vector([1.0] * 6)) * ufl.dx(stack.mesh)))
    b.set(0.0)
    iface.add_residual(b)
    r = b.getArray().copy()
    b.destroy()
    return r


def _perturbation(stack, seed):
    """A random field, the owners' values on every rank."""
    stack.u.x.array[:] = np.random.default_rng(seed + stack.mesh.comm.rank).standard_normal(stack.u.x.array.shape)
    stack.u.x.scatter_forward()
    return stack.u.x.array.copy()


def _a_step_on(stack, iface, seed):
    """From the current state (committed): the upper ply slid 0.8 mm and pressed 0.05 mm in;
    returns that state's U, a random perturbation (0.01 mm) and the owned length."""
    iface.update()
    iface.commit()
    stack.ply(1)[:, 0] += 0.8
    stack.ply(1)[:, 2] -= 0.05
    U0 = stack.u.x.array.copy()
    return U0, 0.01 * _perturbation(stack, seed), stack.V.dofmap.index_map.size_local * 6


@pytest.mark.parametrize("degree", [1, 2])
def test_taylor_the_residual_is_the_energys_gradient(comm, degree):
    """The pairing recomputed at every state: two inclined flat plies, the upper slid by 7 mm and
    sheared, pressed in and with a step's slip (a curved ply's triangles meet at kinks, where a
    closest point on an edge lies off the normal: there the residual misses the kink's term)."""
    stack = _strip(comm, degree, nx=10, ny=3)
    iface = PlyInterface(stack, 0, 1, 0.05)
    c, s = np.cos(0.3), np.sin(0.3)
    incline = lambda x, dx: np.vstack([(c - 1) * x[0] + dx + 0.02 * x[1], 0 * x[0], -s * x[0] - dx * s / c])  # noqa: E731
    _set(stack, 0, lambda x: incline(x, 0.0))
    _set(stack, 1, lambda x: incline(x, 7.0) + np.vstack([0 * x[0], 0.3 * np.sin(x[0] / 9), 0 * x[0]]))
    U0, dU, n = _a_step_on(stack, iface, 3)

    def energy(eps):
        stack.u.x.array[:] = U0 + eps * dU
        iface.update()
        return iface.energy

    E0 = energy(0.0)
    slope = comm.allreduce(float(_vector(stack, iface) @ dU[:n]))
    rem = [abs(energy(e) - E0 - e * slope) for e in (1e-1, 5e-2, 2.5e-2)]
    rates = np.log2(np.array(rem[:-1]) / np.array(rem[1:]))
    assert np.all(rates > 1.9), (rem, rates)


@pytest.mark.parametrize("degree", [1, 2])
def test_taylor_the_tangent_is_the_residuals_derivative_with_the_pairing_held(comm, degree):
    """Exact: with the pairing held the terms are quadratic in the positions (on curved plies)."""
    stack = _strip(comm, degree, nx=10, ny=3)
    iface = PlyInterface(stack, 0, 1, 0.05)
    _curved_state(stack)
    U0, dU, n = _a_step_on(stack, iface, 5)
    stack.u.x.array[:] = U0
    iface.update()
    R0 = _vector(stack, iface)
    a = compat.form(ufl.inner(ufl.TrialFunction(stack.V), stack.test) * ufl.dx(stack.mesh))
    A = compat.create_matrix(a)
    A.zeroEntries()
    iface.add_jacobian(A)
    A.assemble()
    x, Ax = A.createVecRight(), A.createVecLeft()
    x.getArray()[:] = dU[:n]
    A.mult(x, Ax)
    JdU = Ax.getArray().copy()
    for e in (1e-1, 1e-2):
        stack.u.x.array[:] = U0 + e * dU
        iface.update(pair=False)
        R = _vector(stack, iface)
        rem = np.sqrt(comm.allreduce(float(np.sum((R - R0 - e * JdU) ** 2))))
        assert rem < 1e-9 * np.sqrt(comm.allreduce(float(np.sum((e * JdU) ** 2)))), (e, rem)
    for obj in (A, x, Ax):
        obj.destroy()


@pytest.mark.parametrize("key, value", [("stiffness", 0.0), ("adhesion", -1.0), ("reach", 0.0), ("eta", -1.0),
                                        ("film", 0.0), ("gate", 0.0), ("release", 5.0)])
def test_bad_parameters_are_refused_naming_them(unit_square, key, value):
    stack = StackedSheets(unit_square, 2)
    with pytest.raises(ValueError, match=key):
        PlyInterface(stack, 0, 1, 0.1, **{key: value})
    with pytest.raises(ValueError, match="upper"):
        PlyInterface(stack, 0, 2, 0.1)


def test_ply_blocks_assemble_what_one_form_over_the_plies_does(comm):
    """``PlyBlocks`` (each ply's forms on its own space, added at the unknown's dofs) against the
    one form over all plies: residual and tangent (membranes, an interior-facet term as the
    bending's, a tie coupling the plies, pinned vertices) agree to rounding."""
    from fenform.continuation import point_constraints

    stack = _strip(comm, 2, nx=6, ny=2)
    _curved_state(stack)
    stack.sync()
    membrane = Ogden.neo_hookean(0.1, thickness=0.14)
    s0, s1 = stack.sheets
    Pi = sum(membrane.energy(s) * s.dx + 0.3 * ufl.inner(ufl.jump(ufl.grad(s.u)), ufl.jump(ufl.grad(s.u))) * ufl.dS
             for s in stack.sheets) + \
        5.0 * ufl.dot(s1.u - s0.u, s1.u - s0.u) * s0.dx
    pins = [((0.0, 0.0), (0, 1, 2)), ((L, 0.0), (1, 2))]
    big = point_constraints(stack, [(p, tuple(3 * k + c for k in range(2) for c in cs)) for p, cs in pins])
    own = [point_constraints(s, pins) for s in stack.sheets]
    for bc in big:  # the pins hold
        stack.u.x.array[compat.bc_dofs(bc)] = 0.0
    stack.sync()
    F = stack.on_unknown(sum(ufl.derivative(Pi, s.u, v) for s, v in zip(stack.sheets, stack.tests)))
    one = NonlinearProblem(F, stack.u, big, prefix="plyone_")
    residuals = [ufl.derivative(Pi, s.u, ufl.TestFunction(s.V)) for s in stack.sheets]
    from fenform.solvers import PlyBlocks

    blocks = PlyBlocks(stack, residuals, own)
    per_ply = NonlinearProblem(None, stack.u, big, prefix="plyblocks_", blocks=blocks)
    for p in (one, per_ply):
        x = compat.petsc_vec(stack.u).copy()
        p._residual(p.snes, x, p.b)
        p._jacobian(p.snes, x, p.A, p.P)
    assert one.b.norm() > 1e-3
    d = one.b.copy()
    d.axpy(-1.0, per_ply.b)
    assert d.norm() < 1e-12 * one.b.norm()
    D = one.A.copy()
    D.axpy(-1.0, per_ply.A, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    assert D.norm() < 1e-12 * one.A.norm()
    for obj in (d, D):
        obj.destroy()
    one.destroy()
    per_ply.destroy()
    blocks.destroy()


def test_the_tangents_pattern_grows_at_once_to_hold_new_pairs(comm):
    """``NonlinearProblem(pattern_terms=PlyInterface.new_pattern)``: once the upper ply has slid by
    1.5 cells its nodes pair with triangles outside the first tangent's pattern; on one rank the
    pattern is grown by one preallocation before the tangent is assembled, so that no entry is
    reallocated while it is set (on more, PETSc grows it), and the tangent equals the one PETSc
    grows entry by entry."""
    from fenform.continuation import point_constraints
    from fenform.solvers import PlyBlocks

    stack = _strip(comm, 2, nx=6, ny=2)
    membrane = Ogden.neo_hookean(0.1, thickness=0.14)
    residuals = [ufl.derivative(membrane.energy(s) * s.dx, s.u, ufl.TestFunction(s.V)) for s in stack.sheets]
    pins = [((0.0, 0.0), (0, 1, 2)), ((L, 0.0), (1, 2))]
    big = point_constraints(stack, [(p, tuple(3 * k + c for k in range(2) for c in cs)) for p, cs in pins])
    problems, ifaces = [], []
    for name, grow in (("grown", True), ("reallocated", False)):
        iface = PlyInterface(stack, 0, 1, 0.05)
        blocks = PlyBlocks(stack, residuals, [point_constraints(s, pins) for s in stack.sheets])
        problems.append(NonlinearProblem(None, stack.u, big, prefix=f"plypattern{name}_", blocks=blocks,
                                         residual_terms=iface.add_residual, jacobian_terms=iface.add_jacobian,
                                         pattern_terms=iface.new_pattern if grow else None))
        ifaces.append(iface)
    mallocs = []
    for shift in (0.0, 1.5 * L / 6):
        stack.u.x.array[:] = 0.0
        stack.ply(1)[:, 0] += shift
        stack.ply(1)[:, 2] -= 0.01
        stack.sync()
        before = [comm.allreduce(p.A.getInfo()["mallocs"]) for p in problems]
        for p, iface in zip(problems, ifaces):
            iface.update()
            x = compat.petsc_vec(stack.u).copy()
            p._jacobian(p.snes, x, p.A, p.P)
        mallocs.append([comm.allreduce(p.A.getInfo()["mallocs"]) - b for p, b in zip(problems, before)])
    grown, reallocated = problems
    assert mallocs[1][1] > 0, mallocs  # the slid ply's new pairs, reallocated by PETSc
    if comm.size == 1:  # grown at once
        assert grown.pattern_growths == 1 and mallocs[1][0] == 0, mallocs
    else:  # on more ranks PETSc grows it (NonlinearProblem's pattern_terms)
        assert grown.pattern_growths == 0
    D = grown.A.copy()
    D.axpy(-1.0, reallocated.A, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    assert grown.A.norm() > 0 and D.norm() < 1e-14 * grown.A.norm()
    D.destroy()
    for p in problems:
        p.blocks.destroy()
        p.destroy()
