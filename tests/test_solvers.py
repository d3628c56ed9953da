"""The SNES wrapper: private options, clear failures, load stepping with cut-back."""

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
from fenform.materials import FibreMembrane
from fenform.solvers import LoadStepper, NonlinearProblem, SolverError, parallel_lu


@pytest.fixture(scope="module")
def bar():
    """A scalar 1D-like nonlinear problem on a unit square: -div((1 + u^2) grad u) = f."""
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = compat.function_space(mesh, "Lagrange", 1)
    u = dolfinx.fem.Function(V)
    v = ufl.TestFunction(V)
    f = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    F = (1 + u**2) * ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx - f * v * ufl.dx
    mesh.topology.create_connectivity(1, 2)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    bc = dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), dolfinx.fem.locate_dofs_topological(V, 1, facets), V)
    return mesh, u, F, f, bc


def test_options_are_private_and_applied(bar):
    mesh, u, F, f, bc = bar
    before = PETSc.Options().getAll()
    prob = NonlinearProblem(F, u, [bc], prefix="probe_", options={"ksp_type": "gmres", "pc_type": "jacobi",
                                                                  "snes_max_it": 7})
    after = PETSc.Options().getAll()
    assert after == before, "the global options database was changed"
    assert prob.snes.getOptionsPrefix() == "probe_"
    assert prob.snes.getKSP().getType() == "gmres"
    assert prob.snes.getKSP().getPC().getType() == "jacobi"
    assert prob.snes.getTolerances()[3] == 7
    other = NonlinearProblem(F, u, [bc], prefix="other_")
    assert other.snes.getKSP().getType() == "preonly"  # nothing leaked from probe_
    # the default MUMPS LU, on more ranks every rank's own (``parallel_lu``)
    assert other.snes.getKSP().getPC().getType() == ("lu" if mesh.comm.size == 1 else "redundant")
    with pytest.raises(ValueError, match="prefix"):
        NonlinearProblem(F, u, [bc], prefix="noseparator")
    prob.destroy(), other.destroy()


def test_newton_converges_quadratically(bar):
    mesh, u, F, f, bc = bar
    prob = NonlinearProblem(F, u, [bc], prefix="quad_", options={"snes_rtol": 1e-12, "snes_atol": 1e-14})
    norms = []
    prob.snes.setMonitor(lambda snes, it, norm: norms.append(norm))
    u.x.array[:] = 0.0
    f.value = 20.0
    its = prob.solve()
    assert its <= 6
    # quadratic convergence: the observed order of the last three residuals above round-off
    # (1e-13 |R_0|; measured |R_k|/|R_0| = ..., 3.9e-3, 3.8e-6, 3.3e-12, then 1.5e-15: order 2.02)
    r = np.array(norms)
    assert r[-1] < 1e-11 * r[0]
    r = r[r > 1e-13 * r[0]]
    assert len(r) >= 3
    assert np.log(r[-1] / r[-2]) / np.log(r[-2] / r[-3]) > 1.8
    prob.destroy()


def test_step_bound(bar):
    """``max_step``: every Newton step is scaled to at most the bound on its largest component
    (counted); the solution is the unbounded one."""
    mesh, u, F, f, bc = bar
    opts = {"snes_rtol": 1e-12, "snes_atol": 1e-14, "snes_linesearch_type": "basic", "snes_max_it": 60}
    f.value = 20.0
    free = NonlinearProblem(F, u, [bc], prefix="free_", options=opts)
    u.x.array[:] = 0.0
    free.solve()
    reference, peak = u.x.array.copy(), mesh.comm.allreduce(float(np.abs(u.x.array).max()), op=MPI.MAX)
    bound = 0.1 * peak
    steps = []
    bounded = NonlinearProblem(F, u, [bc], prefix="bounded_", options=opts, max_step=bound)
    bounded.snes.setMonitor(lambda snes, it, norm: steps.append(snes.getSolution().copy()))
    u.x.array[:] = 0.0
    bounded.solve()
    assert bounded.limited_steps >= 9  # the peak is 10 bounds away from the start
    lengths = [np.abs(b.array - a.array).max() for a, b in zip(steps, steps[1:])]
    assert mesh.comm.allreduce(max(lengths), op=MPI.MAX) <= bound * (1 + 1e-12)
    assert np.abs(u.x.array - reference).max() < 1e-10 * peak
    with pytest.raises(ValueError, match="max_step"):
        NonlinearProblem(F, u, [bc], prefix="bad_", max_step=-1.0)
    for x in steps:
        x.destroy()
    free.destroy(), bounded.destroy()


def test_load_stepper_cuts_back_and_reports_level(bar):
    """Newton limited to 2 iterations cannot take the full step: the stepper must cut back,
    reach the end, and with dt_min too large fail with a message naming the load level."""
    mesh, u, F, f, bc = bar
    prob = NonlinearProblem(F, u, [bc], prefix="cut_", options={"snes_max_it": 3, "snes_rtol": 1e-10})
    fmax = 60.0

    def set_load(t):
        f.value = fmax * t

    u.x.array[:] = 0.0
    st = LoadStepper(prob, set_load, dt0=1.0, describe=lambda t: f"f = {fmax * t:.4g}")
    seen = []
    hist = st.run(lambda t, its: seen.append(t), converged_start=np.zeros_like(u.x.array))
    assert hist[-1].t == pytest.approx(1.0) and seen[-1] == pytest.approx(1.0)
    assert sum(r.cutbacks for r in hist) >= 1
    assert len(seen) == len(hist) >= 2
    # the problem counts every iteration, those of the failed attempts (at most snes_max_it = 3) too
    converged = sum(r.newton_iterations for r in hist)
    assert converged < prob.newton_iterations <= converged + 3 * sum(r.cutbacks for r in hist)

    u.x.array[:] = 0.0
    st = LoadStepper(prob, set_load, dt0=1.0, dt_min=0.6, describe=lambda t: f"f = {fmax * t:.4g}")
    with pytest.raises(SolverError, match=r"load stepping failed at f = 60 \(last converged: f = 0,"):
        st.run()
    prob.destroy()


def test_degenerate_element_is_an_error():
    """A sheet squashed to a line has zero area stretch: refused with a message, never NaN."""
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    sheet = Sheet(mesh)
    check = sheet.degeneracy_check()
    assert check(sheet.u) is None
    sheet.u.interpolate(lambda x: np.vstack([0 * x[0], -x[1], 0 * x[0]]))  # y -> 0: every cell collapses
    msg = check(sheet.u)
    assert msg is not None and "collapsed" in msg
    W = FibreMembrane().energy(sheet) * sheet.dx
    v = ufl.TestFunction(sheet.V)
    prob = NonlinearProblem(ufl.derivative(W, sheet.u, v), sheet.u, [], prefix="degen_", check=check,
                            options={"snes_max_it": 0})
    with pytest.raises(SolverError, match="collapsed"):
        prob.solve()
    prob.destroy()


def test_late_read_options_reach_mumps(bar):
    """MUMPS reads its ICNTL options at the first factorisation, after set-up: they must
    still arrive (the options are pushed around every solve, then removed)."""
    mesh, u, F, f, bc = bar
    # MUMPS's own parallel factorisation (on one rank it is the default anyway), whose factor is
    # the PC's
    prob = NonlinearProblem(F, u, [bc], prefix="mumps_", options={"mat_mumps_icntl_14": 77, "lu_repeatable": False})
    u.x.array[:] = 0.0
    f.value = 1.0
    prob.solve()
    factor = prob.snes.getKSP().getPC().getFactorMatrix()
    assert factor.getMumpsIcntl(14) == 77
    assert not any(k.startswith("mumps_") for k in PETSc.Options().getAll())
    prob.destroy()


def test_reused_factors_give_the_fresh_solution(bar):
    """``reuse_lu``: the old LU factors precondition GMRES on the current tangent. The solution
    and Newton's iteration count are those of a fresh LU at every iterate, with fewer
    factorisations; a second solve at another load starts from the old factors."""
    mesh, u, F, f, bc = bar
    opts = {"snes_rtol": 1e-12, "snes_atol": 1e-13}
    fresh = NonlinearProblem(F, u, [bc], prefix="fresh_", options=opts)
    reused = NonlinearProblem(F, u, [bc], prefix="reused_", options=opts, reuse_lu=10)
    assert reused.snes.getKSP().getType() == "fgmres"
    results = []
    for prob in (fresh, reused):
        u.x.array[:] = 0.0
        its = []
        for load in (20.0, 30.0):
            f.value = load
            its.append(prob.solve())
        results.append((u.x.array.copy(), its, prob.factorisations))
    (u_f, its_f, n_f), (u_r, its_r, n_r) = results
    peak = mesh.comm.allreduce(float(np.abs(u_f).max()), op=MPI.MAX)
    assert mesh.comm.allreduce(float(np.abs(u_r - u_f).max()), op=MPI.MAX) < 1e-9 * peak
    assert all(abs(a - b) <= 1 for a, b in zip(its_r, its_f)), (its_r, its_f)
    assert n_f == sum(its_f)  # one factorisation per Newton iterate
    assert n_r < n_f / 2, (n_r, n_f)
    with pytest.raises(ValueError, match="reuse_lu"):
        NonlinearProblem(F, u, [bc], prefix="bad_", reuse_lu=-1)
    with pytest.raises(ValueError, match="pc_type lu"):
        NonlinearProblem(F, u, [bc], prefix="bad_", reuse_lu=5, options={"pc_type": "jacobi"})
    fresh.destroy(), reused.destroy()


def test_fresh_factors_solve_without_gmres(bar):
    """``reuse_lu``: a tangent just factorised is solved by its factors alone (``preonly``, one
    triangular solve); one left with old factors by flexible GMRES. (Its restart, set again after
    the switch, has no getter in petsc4py 3.18: not checked here.)"""
    mesh, u, F, f, bc = bar
    prob = NonlinearProblem(F, u, [bc], prefix="kinds_", reuse_lu=4)
    ksp = prob.snes.getKSP()
    x = compat.petsc_vec(u).copy()
    prob._jacobian(prob.snes, x, prob.A, prob.P)  # the first: factorised
    assert prob.factorisations == 1 and ksp.getType() == "preonly"
    prob._jacobian(prob.snes, x, prob.A, prob.P)  # no slow solve since: the old factors
    assert prob.factorisations == 1 and ksp.getType() == "fgmres"
    u.x.array[:] = 0.0
    f.value = 20.0
    its = prob.solve()
    assert its > 0 and prob.residual_norm() < 1e-8
    prob.destroy()


def test_reused_factors_failing_are_replaced(bar):
    """GMRES allowed one iteration to reach 1e-12 fails with the factors of any other tangent:
    Newton goes on with GMRES's best direction, the next tangent is factorised, and it converges."""
    mesh, u, F, f, bc = bar
    prob = NonlinearProblem(F, u, [bc], prefix="retry_", options={"snes_rtol": 1e-12, "snes_atol": 1e-13,
                                                                  "ksp_rtol": 1e-12, "ksp_max_it": 1},
                            reuse_lu=10)
    u.x.array[:] = 0.0
    f.value = 1.0
    prob.solve()
    before = prob.factorisations
    f.value = 80.0  # the tangent (1 + u^2) changes several-fold
    its = prob.solve()
    assert prob.factorisations > before
    r = prob.residual_norm()
    assert r < 1e-10 and its > 0
    prob.destroy()


def test_changed_dirichlet_values_are_lifted(bar):
    """The lifting A (g - x) is skipped only while the iterate satisfies the Dirichlet values:
    a changed value must still be reached (u = g on the boundary, and the interior follows)."""
    mesh, u, F, f, bc0 = bar
    V = u.function_space
    g = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    bc = dolfinx.fem.dirichletbc(g, bc0.dof_indices()[0][: bc0.dof_indices()[1]], V)
    prob = NonlinearProblem(F, u, [bc], prefix="lift_", options={"snes_rtol": 1e-12, "snes_atol": 1e-13})
    u.x.array[:] = 0.0
    f.value = 0.0
    g.value = 0.5
    prob.solve()
    # with f = 0, (1 + u^2) grad u is divergence-free and u = g on the boundary: u = g everywhere
    assert np.allclose(u.x.array, 0.5, atol=1e-10)
    prob.destroy()


@pytest.fixture(scope="module")
def cycle():
    """f(u) = u^3 - 2u + 2 = 0 in every cell (DG0): Newton from u = 0 cycles 0, 1, 0, 1, ...
    (|f| = 2, 1, 2, 1, ...); from u = -2 it converges to the real root -1.7693."""
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 1, 1)
    V = compat.function_space(mesh, "DG", 0)
    u = dolfinx.fem.Function(V)
    F = (u**3 - 2 * u + 2) * ufl.TestFunction(V) * ufl.dx
    return u, F


def test_stagnation_stops_a_cycling_newton(cycle):
    """With stagnation = 6 the cycle stops at the 6th iteration, whose |F| (two cells of area 1/2:
    sqrt(2) at |f| = 2) is above the smallest of three or more iterations back (1/sqrt(2), at
    |f| = 1); the message says so. PETSc's own tests still decide a solve that converges (the
    same root, iterations as without the test), and stagnation = None runs the cycle to
    snes_max_it."""
    u, F = cycle
    opts = {"snes_linesearch_type": "basic", "snes_max_it": 15, "snes_rtol": 1e-12, "snes_atol": 1e-13}
    for bad in (0, 1, 2, -1, 2.5, "6"):
        with pytest.raises(ValueError, match="stagnation"):
            NonlinearProblem(F, u, prefix="stag_bad_", options=opts, stagnation=bad)
    prob = NonlinearProblem(F, u, prefix="stag_", options=opts, stagnation=6)
    plain = NonlinearProblem(F, u, prefix="stag_plain_", options=opts)
    u.x.array[:] = 0.0
    with pytest.raises(SolverError, match=r"after 6 iterations: Newton stagnated: \|F\| = 1.41 is above the "
                                          r"smallest of three or more iterations back \(0.707;"):
        prob.solve()
    assert prob.stagnated == 1 and prob.newton_iterations == 6
    u.x.array[:] = 0.0
    with pytest.raises(SolverError, match="after 15 iterations: the maximum number"):
        plain.solve()
    prob.stagnation = None  # switched off for a solve
    u.x.array[:] = 0.0
    with pytest.raises(SolverError, match="after 15 iterations: the maximum number"):
        prob.solve()
    prob.stagnation = 6
    root = -1.769292354238631  # the real root of u^3 - 2u + 2
    its = []
    for p in (prob, plain):
        u.x.array[:] = -2.0
        its.append(p.solve())
        assert np.allclose(u.x.array, root, rtol=0, atol=1e-12)
    assert its[0] == its[1] and prob.stagnated == 1
    prob.destroy()
    plain.destroy()


def test_stagnation_window_is_three_iterations_back(cycle):
    """The rule on a given sequence of norms, fed to the test directly (stagnation = 3): at
    iteration 3, |F| = 0.55 is below |F_0| = 1 (the only norm three or more back): go on, though
    it is above |F_1| = 0.5; at 4, 0.52 is above min(|F_0|, |F_1|) = 0.5: stop."""
    u, F = cycle
    prob = NonlinearProblem(F, u, prefix="stag_window_", stagnation=3)
    norms = [1.0, 0.5, 0.6, 0.55, 0.52]
    reasons = [prob._converged(prob.snes, i, (1.0, 1.0, f)) for i, f in enumerate(norms)]
    assert reasons[:4] == [0, 0, 0, 0] and reasons[4] < 0 and prob.stagnated == 1
    prob.destroy()


def test_grown_pattern_is_factorised_on_its_own_analysis(bar):
    """``reuse_lu`` with a tangent whose sparsity grows between factorisations (``jacobian_terms``
    adding entries outside the forms' pattern, as self-contact pairs do): every factorisation is
    of the current pattern, and Newton converges to the solution without the extra entries (they
    only perturb the tangent). PETSc 3.22 copies a grown pattern into the preconditioner's matrix
    without marking the pattern as changed; factorised on the old analysis, MUMPS reported the
    regular matrix singular (INFOG(1) = -10) and the next solve raised (INFOG(1) = -3)."""
    mesh, u, F, f, bc = bar
    opts = {"snes_rtol": 1e-12, "snes_atol": 1e-12, "snes_max_it": 60}
    ref = NonlinearProblem(F, u, [bc], prefix="grown_ref_", options=opts)
    u.x.array[:] = 0.0
    f.value = 20.0
    ref.solve()
    u_ref = u.x.array.copy()
    ref.destroy()

    V = u.function_space
    start, end = V.dofmap.index_map.local_range
    n = V.dofmap.index_map.size_global
    fixed = set(int(d) for d in compat.bc_dofs(bc))
    free = [d for d in range(end - start) if d not in fixed]
    calls = []

    def grow(A, scale, bcs):
        """One new coupling per tangent: a small spring between a free owned dof and a far dof."""
        calls.append(A.getInfo()["nz_used"])
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        A.assemblyBegin(PETSc.Mat.AssemblyType.FLUSH)  # (the Dirichlet diagonal was inserted)
        A.assemblyEnd(PETSc.Mat.AssemblyType.FLUSH)
        k = len(calls)
        row = start + free[(7 * k) % len(free)]
        col = (row + n // 2 + k) % n
        A.setValues([row], [col], [[1e-3]], addv=PETSc.InsertMode.ADD_VALUES)

    # GMRES allowed one iteration with old factors: every other tangent is factorised afresh
    prob = NonlinearProblem(F, u, [bc], prefix="grown_", jacobian_terms=grow, reuse_lu=1,
                            options={**opts, "ksp_rtol": 1e-12, "ksp_max_it": 1})
    u.x.array[:] = 0.0
    prob.solve()
    assert prob.factorisations >= 3 and calls[-1] > calls[0]  # factorised patterns that grew
    peak = mesh.comm.allreduce(float(np.abs(u_ref).max()), op=MPI.MAX)
    assert mesh.comm.allreduce(float(np.abs(u.x.array - u_ref).max()), op=MPI.MAX) < 1e-8 * peak
    prob.destroy()


def test_petsc_error_in_a_solve_is_a_solver_error(bar):
    """A PETSc error raised inside the Newton solve (here: a factorisation package that does not
    exist) is a ``SolverError`` naming PETSc's message, with u back at the solve's start; the
    preconditioner is set up afresh at the next solve, which converges with a valid package."""
    mesh, u, F, f, bc = bar
    prob = NonlinearProblem(F, u, [bc], prefix="broken_", options={"pc_factor_mat_solver_type": "no-such-package"})
    u.x.array[:] = 0.0
    u.x.array[: len(u.x.array) // 2] = 0.25  # a start that is not the solution
    start = u.x.array.copy()
    f.value = 20.0
    with pytest.raises(SolverError, match="the linear solver raised PETSc error .*no-such-package"):
        prob.solve()
    assert np.array_equal(u.x.array, start)
    prob.snes.getKSP().getPC().setFactorSolverType("mumps")
    assert prob.solve() > 0 and prob.residual_norm() < 1e-8
    prob.destroy()


def test_petsc_error_text_keeps_the_messages():
    """The one line for a PETSc error: its code and every message of the stack, the MUMPS one
    included (it ends in a parenthesis), without the "Function() at file:line" lines."""
    from fenform.solvers import petsc_error_text

    class Error(Exception):
        ierr = 76

        def __str__(self):
            return ("error code 76\n[0] SNESSolve() at ./src/snes/interface/snes.c:4844\n"
                    "[0] MatSolve_MUMPS() at ./src/mat/impls/aij/mpi/mumps/mumps.c:1497\n"
                    "[0] Error in external library\n"
                    '[0] MUMPS error in solve: INFOG(1)=-3 (see users manual "Error and warning diagnostics")')

    assert petsc_error_text(Error()) == ('PETSc error 76: Error in external library; MUMPS error in solve: '
                                         'INFOG(1)=-3 (see users manual "Error and warning diagnostics")')



def test_parallel_lu_repeats_itself_to_the_last_bit():
    """The default LU (``parallel_lu``) solves the same system to the same bits every time, on any
    number of ranks: a vector Laplacian plus mass of 30 k dofs (as large as the 4 mm forming
    tangent, where MUMPS's own parallel factorisation gave 3 different solutions in 5 on 2 ranks),
    factorised and solved 6 times. The options it writes: every rank's MUMPS on the whole matrix."""
    comm = MPI.COMM_WORLD
    mesh = dolfinx.mesh.create_unit_square(comm, 100, 100)
    V = compat.function_space(mesh, "Lagrange", 1, shape=(3,))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(mesh)
    a = compat.form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx + 1e-3 * ufl.inner(u, v) * ufl.dx
                    + ufl.inner(ufl.as_vector([x[0] * u[1], x[1] * u[2], u[0]]), v) * ufl.dx)
    L = compat.form(ufl.inner(ufl.as_vector([ufl.sin(7 * x[0]), x[1] ** 2, 1.0]), v) * ufl.dx)
    A = dolfinx.fem.petsc.assemble_matrix(a)
    A.assemble()
    b = dolfinx.fem.petsc.assemble_vector(L)
    b.ghostUpdate(PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
    options = parallel_lu({"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
                           "mat_mumps_icntl_14": 50}, comm)
    if comm.size > 1:
        assert options == {"ksp_type": "preonly", "pc_type": "redundant", "pc_redundant_number": comm.size,
                           "redundant_pc_type": "lu", "redundant_pc_factor_mat_solver_type": "mumps",
                           "redundant_mat_mumps_icntl_14": 50}
    opts = PETSc.Options()
    solutions = []
    for k in range(6):
        for key, value in options.items():
            opts[f"rep{k}_{key}"] = value
        ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(f"rep{k}_")
        ksp.setOperators(A)
        ksp.setFromOptions()
        y = b.duplicate()
        ksp.solve(b, y)
        assert ksp.getConvergedReason() > 0
        solutions.append(y.array.copy())
        ksp.destroy()
        for key in options:
            opts.delValue(f"rep{k}_{key}")
    assert all(np.array_equal(solutions[0], s) for s in solutions[1:])
    assert parallel_lu({"pc_type": "lu", "pc_factor_mat_solver_type": "mumps", "lu_repeatable": False}, comm) == \
        {"pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
