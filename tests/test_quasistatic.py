"""The quasi-static driver (fenform.solvers.QuasiStatic): fading pseudo-transient regularisation.

The membrane pressed onto a sphere (a flat Ogden membrane clamped 1 mm above a rigid sphere,
pushed onto it by pressure) with a stiff contact penalty from the start, where plain load stepping
fails: the driver reaches the final pressure and its state is a static equilibrium (the residual
*without* the regularisation within tolerance) that agrees with the plain LoadStepper answer.
The regularisation fades to exactly zero; a state that is only a regularised equilibrium is
never reported; failures name the step, the load level and the reason; the history is JSON.
"""

from __future__ import annotations

import json
import time

import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat, meshing, post
from fenform.contact import PenaltyContact, all_checks
from fenform.kinematics import Sheet
from fenform.materials import Ogden
from fenform.solvers import LoadStepper, NonlinearProblem, PseudoTransient, QuasiStatic, SolverError
from fenform.stepping import Stepping
from fenform.tools import Sphere

# the membrane pressed onto a sphere, as in tests/test_contact.py
R_DISC, R_SPHERE, APEX_GAP, P_FINAL, K_DEFAULT = 50.0, 60.0, 1.0, 0.004, 10.0
OPTIONS = {"snes_rtol": 1e-9, "snes_atol": 1e-11, "snes_max_it": 50}


def _global_field(sheet):
    """The displacement at every node, gathered on all ranks, ordered by the node coordinates
    (independent of the mesh partition, which differs between runs in parallel)."""
    n = sheet.V.dofmap.index_map.size_local
    x = sheet.V.tabulate_dof_coordinates()[:n, :2]
    u = sheet.u.x.array.reshape(-1, 3)[:n]
    comm = sheet.mesh.comm
    x = np.concatenate(comm.allgather(x))
    u = np.concatenate(comm.allgather(u))
    order = np.lexsort((np.round(x[:, 1], 9), np.round(x[:, 0], 9)))
    return u[order]


def sphere_press(h, k=K_DEFAULT, driver="quasistatic", p_final=P_FINAL, first_step=0.5, max_penetration=None,
                 raise_k=(), comm=MPI.COMM_WORLD, options=None, **driver_args):
    """The membrane pressed onto a sphere, solved by ``driver`` ("quasistatic" or "loadstepper");
    a dict of results.

    With ``raise_k`` (LoadStepper only) the penalty is raised in steps at the final pressure
    (penalty continuation, the route of test_contact's
    test_sphere_press_penetration_falls_as_one_over_k)."""
    t_start = time.perf_counter()
    mesh = meshing.disk(R_DISC, h, comm).mesh
    sheet = Sheet(mesh, degree=1)
    material = Ogden()
    tool = Sphere(center=(0.0, 0.0, -APEX_GAP - R_SPHERE), radius=R_SPHERE)
    contact = PenaltyContact(sheet, tool, k)
    p = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    v = ufl.TestFunction(sheet.V)
    du = ufl.TrialFunction(sheet.V)
    R_rest = ufl.derivative(material.energy(sheet) * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(-p, v)
    F = R_rest + contact.residual(v)
    J = ufl.derivative(R_rest, sheet.u, du) + contact.jacobian(du, v)
    mesh.topology.create_connectivity(1, 2)
    bc = sheet.clamp(dolfinx.mesh.exterior_facet_indices(mesh.topology))
    check = all_checks(sheet.degeneracy_check(),
                       contact.penetration_check(max_penetration) if max_penetration else None)

    def load(t):
        return p_final * t**3

    def set_load(t):
        p.value = load(t)

    def describe(t):
        return f"p = {load(t):.6g} MPa (t = {t:.4g})"

    w0 = 0.65 * R_DISC * (load(first_step) * R_DISC / (3.0 * material.mu0 * material.thickness)) ** (1.0 / 3.0)
    zc = -APEX_GAP - R_SPHERE

    def guess(x):
        r2 = x[0] ** 2 + x[1] ** 2
        cap = -w0 * (1.0 - r2 / R_DISC**2)
        return np.vstack([0 * x[0], 0 * x[0], np.maximum(cap, zc + np.sqrt(np.maximum(R_SPHERE**2 - r2, 0.0)))])

    sheet.u.interpolate(guess)
    contact.update(sheet.u)
    steps = []
    if driver == "quasistatic":
        # the keywords of the option objects go into them, the rest to QuasiStatic itself
        stepping = {k: driver_args.pop(k) for k in list(driver_args) if k in Stepping.__dataclass_fields__}
        pseudo = {k: driver_args.pop(k) for k in list(driver_args) if k in PseudoTransient.__dataclass_fields__}
        solver = QuasiStatic(F, sheet.u, [bc], set_load, J=J, prefix="qs_sphere_press_",
                             options={**OPTIONS, **(options or {})}, check=check, update=contact.update,
                             steps=Stepping(dt0=first_step, **stepping), pseudo=PseudoTransient(**pseudo),
                             describe=describe, load_level=load, **driver_args)
        problem = solver.problem
    else:
        problem = NonlinearProblem(F, sheet.u, [bc], J=J, prefix="qs_plain_sphere_press_", options=OPTIONS,
                                   check=check, update=contact.update)
        solver = LoadStepper(problem, set_load, dt0=first_step, describe=describe, **driver_args)
    t0 = time.perf_counter()
    try:
        solver.run(on_step=lambda t, its: steps.append((t, its, contact.max_penetration())),
                   converged_start=np.zeros_like(sheet.u.x.array))
    finally:
        solve_time = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    for k_new in raise_k:
        contact.stiffness = k_new
        problem.solve()
    contact.update(sheet.u)
    # the unregularised residual at the reported state, and the applied load's scale
    b = dolfinx.fem.petsc.assemble_vector(compat.form(F))
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    dolfinx.fem.petsc.set_bc(b, [bc], compat.petsc_vec(sheet.u), -1.0)
    load_vec = dolfinx.fem.petsc.assemble_vector(compat.form(sheet.pressure_virtual_work(p, v)))
    load_vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    apex = post.point_values(sheet.u, [[0.0, 0.0, 0.0]])[0, 2]
    hist = solver.history
    res = {
        "h": h, "k": contact.stiffness, "dofs": compat.num_global_dofs(sheet.V), "t_final": hist[-1].t,
        "steps": len(hist), "newton": sum(r.newton_iterations for r in hist),
        "cutbacks": sum(r.cutbacks for r in hist), "solve_time": solve_time,
        "wall_time": comm.allreduce(time.perf_counter() - t_start, op=MPI.MAX),
        "residual": b.norm(), "load_norm": load_vec.norm(), "apex": float(apex),
        "max_penetration": contact.max_penetration(), "u": _global_field(sheet),
        "on_step": steps, "history": hist,
        "records": solver.history_records() if driver == "quasistatic" else None,
        "solver": solver,
    }
    b.destroy(), load_vec.destroy()
    if driver == "quasistatic":
        solver.destroy()
    else:
        problem.destroy()
    return res


def _max_diff(a, b):
    """Largest nodal difference of two fields from ``_global_field`` (the same mesh, any partition)."""
    return float(np.max(np.abs(a - b)))


K_STIFF = 100.0 * K_DEFAULT  # 1000 N/mm^3


@pytest.fixture(scope="module")
def stiff():
    """The membrane pressed onto a sphere at h = 8 mm: the driver with the stiff penalty from the start, and the plain
    LoadStepper at the default penalty, then raised to the stiff one at the final pressure."""
    return {"qs": sphere_press(8.0, k=K_STIFF),
            "plain": sphere_press(8.0, k=K_DEFAULT, driver="loadstepper", raise_k=(10 * K_DEFAULT, K_STIFF)),
            "qs_default": sphere_press(8.0, k=K_DEFAULT),
            "plain_default": sphere_press(8.0, k=K_DEFAULT, driver="loadstepper")}


# ------------------------------------------------------------------------------ the stiff penalty


def test_plain_load_stepping_with_the_stiff_penalty(stiff):
    """The reason for the driver: LoadStepper with k = 1000 N/mm^3 from the start gives up on
    dolfinx 0.5.2 (with a message naming the level). On dolfinx 0.9 (other round-off in the first
    steps) it gets there, and must find the driver's state."""
    if not compat.NEW_API:  # dolfinx 0.5.2
        with pytest.raises(SolverError, match="load stepping failed"):
            sphere_press(8.0, k=K_STIFF, driver="loadstepper", dt_min=1e-3)
        return
    plain = sphere_press(8.0, k=K_STIFF, driver="loadstepper", dt_min=1e-3)
    # to the looser of the two solvers' tolerances, as at the default penalty below
    d = _max_diff(plain["u"], stiff["qs"]["u"])
    assert d < 1e-6 + 20 * plain["residual"], (d, plain["residual"])


def test_stiff_penalty_reaches_final_pressure_in_equilibrium(stiff):
    r = stiff["qs"]
    assert r["t_final"] == pytest.approx(1.0) and r["history"][-1].load == pytest.approx(P_FINAL)
    # a static equilibrium: the residual WITHOUT the regularisation, re-assembled here, to tolerance
    assert r["residual"] < 1e-8 * r["load_norm"], (r["residual"], r["load_norm"])
    last = r["history"][-1]
    assert last.residual <= last.residual_tolerance and last.energy <= last.energy_tolerance
    # penetration ~ p/k: 100x smaller than at the default penalty
    assert r["max_penetration"] == pytest.approx(stiff["plain_default"]["max_penetration"] / 100.0, rel=0.05)


def test_stiff_answer_agrees_with_plain_load_stepping(stiff):
    """The same state as LoadStepper at the default penalty continued to the stiff one (to solver
    tolerance), and at the default penalty the two drivers agree as well."""
    assert stiff["plain"]["k"] == K_STIFF
    d = _max_diff(stiff["qs"]["u"], stiff["plain"]["u"])
    assert d < 1e-6, d
    assert stiff["qs"]["apex"] == pytest.approx(stiff["plain"]["apex"], abs=1e-7)
    # at the default penalty LoadStepper stops at |R| ~ 1e-5 (its rtol is relative to the predictor's
    # residual, ~1e4 with the penetrating secant prediction); the driver's criterion is relative to the
    # load increment's out-of-balance: the states agree to the looser of the two
    qs0, plain0 = stiff["qs_default"], stiff["plain_default"]
    assert qs0["residual"] < 1e-8 * qs0["load_norm"] and qs0["residual"] < plain0["residual"]
    d0 = _max_diff(qs0["u"], plain0["u"])
    assert d0 < 20 * plain0["residual"], (d0, plain0["residual"])
    assert qs0["apex"] == pytest.approx(plain0["apex"], abs=1e-6)
    # and the penalty matters physically: the stiff apex is higher by about the penetration difference
    shift = stiff["qs"]["apex"] - stiff["plain_default"]["apex"]
    assert 0.5e-3 < shift < 2e-3, shift


# ------------------------------------------------------------------------------ the regularisation fades


def test_regularisation_fades_to_exactly_zero(stiff):
    for r in (stiff["qs"], stiff["qs_default"]):
        for rec in r["history"]:
            assert rec.regularisation_final == 0.0  # the final solve ran with c = 0 exactly
            assert rec.pseudo_steps >= 1 and rec.regularisation_initial > 0
            assert rec.regularisation_last < rec.regularisation_initial * 0.1 or rec.final_attempts > 1
            assert rec.final_newton_iterations >= 1  # the final, unregularised solve did iterate
        assert r["solver"].c.value == 0.0


def test_regularised_state_is_not_reported_when_the_final_solve_fails():
    """A deliberately premature switch-off (fade = 0.5: the final solve starts from a state whose
    residual has only halved), no further pseudo-steps, and a final solve of 2 Newton iterations: the
    regularised, non-equilibrium state must not be reported; the driver raises, naming the final solve."""
    with pytest.raises(SolverError, match=r"quasi-static stepping failed at step 1, p = 0.0005 MPa \(t = 0.5\) "
                                          r"\(last converged: p = 0 MPa \(t = 0\).*final Newton solve without "
                                          r"the regularisation failed") as err:
        sphere_press(8.0, k=K_DEFAULT, fade=0.5, final_attempts=0, final_max_it=2, dt_min=0.3)
    msg = str(err.value)
    assert "|R| = " in msg and "SNES reason" in msg
    r = float(msg.split("|R| = ")[-1].split(",")[0])
    assert r > 1e-6, msg  # far from an equilibrium: exactly what must not be reported


def _no_root_problem(comm, f=0.5):
    """-(u e^-u) + f = 0 pointwise: no solution for f > 1/e (a softening spring past its limit load)."""
    mesh = dolfinx.mesh.create_unit_square(comm, 4, 4)
    V = compat.function_space(mesh, "Lagrange", 1)
    u = dolfinx.fem.Function(V)
    v = ufl.TestFunction(V)
    load = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    F = (u * ufl.exp(-u) - load) * v * ufl.dx
    return u, F, load, f


def test_no_equilibrium_is_an_error_not_a_regularised_answer(comm):
    """Each regularised pseudo-step is solvable, the static problem is not: SolverError naming the
    step and load level; u is put back to the last converged state; on_step is never called."""
    u, F, load, f = _no_root_problem(comm)

    def set_load(t):
        load.value = f * t

    u.x.array[:] = 0.0
    qs = QuasiStatic(F, u, [], set_load, prefix="qs_noroot_", pseudo=PseudoTransient(c0=1.0, max_pseudo_steps=8),
                     steps=Stepping(dt0=1.0, dt_min=0.6), describe=lambda t: f"f = {f * t:.3g}")
    seen = []
    with pytest.raises(SolverError, match=r"quasi-static stepping failed at step 1, f = 0.5 \(last converged: "
                                          r"f = 0, 1 cut-backs.*") as err:
        qs.run(on_step=lambda t, its: seen.append(t), converged_start=np.zeros_like(u.x.array))
    msg = str(err.value)
    assert "did not fade" in msg or "final Newton solve without the regularisation failed" in msg, msg
    assert "|R| = " in msg
    assert not seen and not qs.history
    assert np.all(u.x.array == 0.0) and qs.c.value == 0.0
    qs.destroy()


# ------------------------------------------------------------------------------ failure messages


def test_failure_names_step_level_and_check():
    """A penetration bound below the final penetration: step 1 converges and is reported, the step to
    the final pressure is refused by the check; the error names step, level and the check's message."""
    with pytest.raises(SolverError, match=r"quasi-static stepping failed at step 2, p = 0.004 MPa \(t = 1\) "
                                          r"\(last converged: p = 0.0005 MPa \(t = 0.5\).*penetration into "
                                          r"<Sphere 'sphere'> beyond the bound: .* mm > 0.0005 mm") as err:
        sphere_press(8.0, k=K_DEFAULT, max_penetration=5e-4, dt_min=0.3)
    assert "raise the penalty" in str(err.value)


def test_degenerate_element_is_named(comm):
    """An inverted/collapsed element (Sheet.degeneracy_check) in every pseudo-step: named in the error."""
    mesh = dolfinx.mesh.create_unit_square(comm, 4, 4)
    sheet = Sheet(mesh)
    check = sheet.degeneracy_check()
    v = ufl.TestFunction(sheet.V)
    squash = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    # a penalty pulling every node's y to (1 - squash) y: at squash = 1 the sheet is a line
    X = ufl.SpatialCoordinate(mesh)
    target = ufl.as_vector([0.0, -squash * X[1], 0.0])
    F = ufl.inner(sheet.u - target, v) * ufl.dx
    qs = QuasiStatic(F, sheet.u, [], lambda t: setattr(squash, "value", t), prefix="qs_degen_", check=check,
                     steps=Stepping(dt0=1.0, dt_min=0.6), describe=lambda t: f"squash = {t:.3g}")
    with pytest.raises(SolverError, match=r"failed at step 1, squash = 1 .*collapsed: area stretch J"):
        qs.run()
    qs.destroy()


# ------------------------------------------------------------------------------ the history


KEYS = {"step", "t", "load", "level", "newton_iterations", "final_newton_iterations", "pseudo_steps",
        "pseudo_retries", "final_attempts", "cutbacks", "residual", "residual_tolerance", "energy",
        "energy_tolerance", "regularisation_initial", "regularisation_last", "regularisation_final",
        "regularisation_path", "wall_time"}


def test_history_records_are_json(stiff):
    r = stiff["qs"]
    recs = r["records"]
    assert len(recs) == len(r["history"]) == len(r["on_step"]) == r["steps"]  # on_step at every step
    assert [q["step"] for q in recs] == list(range(1, len(recs) + 1))
    for q in recs:
        assert set(q) == KEYS
        assert q["newton_iterations"] >= q["final_newton_iterations"] >= 1
    back = json.loads(json.dumps(recs, allow_nan=False))
    assert back == recs
    assert back[-1]["load"] == pytest.approx(P_FINAL) and back[-1]["regularisation_final"] == 0.0
    # the callback saw the converged states in order, the last at the final pressure
    assert [s[0] for s in r["on_step"]] == [q["t"] for q in recs]


def test_step_bound_limits_newton_steps_and_keeps_the_answer(stiff):
    """``max_step``: Newton steps longer than the bound are scaled down to it (counted in
    ``limited_steps``); the state reached is the same equilibrium."""
    bounded = sphere_press(8.0, k=K_DEFAULT, max_step=0.05, final_max_it=200)
    assert bounded["solver"].limited_steps > 0
    assert bounded["t_final"] == pytest.approx(1.0)
    # the same equilibrium: the unregularised residual to the driver's tolerance, and the state
    # of the unbounded run to the accuracy that residual allows (as the drivers' comparison above)
    assert bounded["residual"] < 1e-8 * bounded["load_norm"], (bounded["residual"], bounded["load_norm"])
    d = _max_diff(bounded["u"], stiff["qs_default"]["u"])
    assert d < 20 * max(bounded["residual"], stiff["qs_default"]["residual"]), d
    with pytest.raises(ValueError, match="max_step"):
        sphere_press(8.0, k=K_DEFAULT, max_step=0.0)
