"""Slow dynamic loading of the membrane pressed onto a sphere agrees with the quasi-static answer.

The membrane pressed onto a sphere of test_contact.py (a flat, unstressed Ogden membrane
clamped APEX_GAP above a rigid sphere, pushed onto it by pressure to P_FINAL, penalty
k = 10 N/mm^3) is run in time: the pressure ramps smoothly (3s^2 - 2s^3) over T_RAMP and
is then held, with mass-proportional (Rayleigh) damping. Once the motion has died out the
state must be the quasi-static equilibrium of the LoadStepper: the same apex deflection,
contact radius, footprint and penetration. The residual is the one of the quasi-static solve,
contact refreshed by PenaltyContact.update at every Newton iterate (generalized-alpha)
or every step (explicit).

* generalized-alpha, rho_inf = 0.7, 100 steps: fast, in the default suite;
* the explicit central-difference integrator: stable step from the element sizes and
  the penalty (the penalty sets it), safety 0.3 (the contact frequency well resolved:
  at 0.9 the nodes at the contact edge chatter and gain energy), mass scaled by 100
  with the time scale stretched to match (ramp 0.4 s, hold 0.6 s), about 15 000
  steps, ~11 s;
* generalized-alpha at h = 4 mm: marked slow.
"""

from __future__ import annotations

import time

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc
from test_contact import APEX_GAP, P_FINAL, R_DISC, R_SPHERE, run_sphere_press

from fenform import compat, meshing, post
from fenform.contact import PenaltyContact
from fenform.dynamics import Dynamic, ExplicitDynamics
from fenform.kinematics import Sheet
from fenform.materials import Ogden
from fenform.solvers import LoadStepper, NonlinearProblem, QuasiStatic, SolverError
from fenform.tools import Sphere

RHO = 1.2e-9  # t/mm^3, a rubber diaphragm
K_PENALTY = 10.0
#: Newton for the dynamic steps: an absolute floor above the round-off of the mass terms
#: (|R| stalls near 1e-11 N once the motion has settled), no line search.
DYN_OPTIONS = {"snes_rtol": 1e-9, "snes_atol": 1e-9, "snes_max_it": 50, "snes_linesearch_type": "basic"}


class SpherePress:
    """The physics of the membrane pressed onto a sphere once: sheet, tool, contact, pressure,
    residual, clamp."""

    def __init__(self, h, comm=MPI.COMM_WORLD):
        self.h = h
        self.mesh = meshing.disk(R_DISC, h, comm).mesh
        self.sheet = Sheet(self.mesh)
        self.material = Ogden()
        self.tool = Sphere(center=(0.0, 0.0, -APEX_GAP - R_SPHERE), radius=R_SPHERE)
        self.contact = PenaltyContact(self.sheet, self.tool, K_PENALTY)
        self.p = dolfinx.fem.Constant(self.mesh, PETSc.ScalarType(0.0))
        self.v = ufl.TestFunction(self.sheet.V)
        sheet, v = self.sheet, self.v
        self.R = ufl.derivative(self.material.energy(sheet) * sheet.dx, sheet.u, v) \
            - sheet.pressure_virtual_work(-self.p, v) + self.contact.residual(v)
        self.mesh.topology.create_connectivity(1, 2)
        self.bc = sheet.clamp(dolfinx.mesh.exterior_facet_indices(self.mesh.topology))
        self.areal_density = RHO * self.material.thickness
        self.dofs = compat.num_global_dofs(sheet.V)

    def results(self) -> dict:
        c = self.contact
        c.update(self.sheet.u)
        n = self.sheet.V.dofmap.index_map.size_local
        uz = self.sheet.u.x.array.reshape(-1, 3)[:n, 2]
        return {
            "apex_deflection": -float(post.point_values(self.sheet.u, [[0.0, 0.0, 0.0]])[0, 2]),
            "max_deflection": -self.mesh.comm.allreduce(float(uz.min()) if n else np.inf, op=MPI.MIN),
            "contact_radius": c.contact_radius(),
            "footprint_radius": float(np.sqrt(c.contact_area(projected_on=(0, 0, 1)) / np.pi)),
            "max_penetration": c.max_penetration(),
        }

    # -- the quasi-static answer (as run_sphere_press: Hencky cap start, p = P t^3) -------------
    def quasi_static(self, first_step=0.5) -> dict:
        sheet, mat = self.sheet, self.material
        problem = NonlinearProblem(self.R, sheet.u, [self.bc], prefix="slow_dyn_qs_",
                                   options={"snes_rtol": 1e-9, "snes_atol": 1e-11, "snes_max_it": 50},
                                   update=self.contact.update)
        w0 = 0.65 * R_DISC * (P_FINAL * first_step**3 * R_DISC / (3.0 * mat.mu0 * mat.thickness)) ** (1 / 3)
        zc = -APEX_GAP - R_SPHERE

        def guess(x):
            r2 = x[0] ** 2 + x[1] ** 2
            return np.vstack([0 * x[0], 0 * x[0], np.maximum(-w0 * (1 - r2 / R_DISC**2),
                                                             zc + np.sqrt(np.maximum(R_SPHERE**2 - r2, 0)))])

        sheet.u.interpolate(guess)
        self.contact.update(sheet.u)

        def set_load(t):
            self.p.value = P_FINAL * t**3

        t0 = time.perf_counter()
        stepper = LoadStepper(problem, set_load, dt0=first_step)
        stepper.run(converged_start=np.zeros_like(sheet.u.x.array))
        wall = time.perf_counter() - t0
        problem.destroy()
        return {**self.results(), "steps": len(stepper.history),
                "newton": sum(r.newton_iterations for r in stepper.history),
                "cutbacks": sum(r.cutbacks for r in stepper.history), "wall": wall}

    def load(self, t, t_ramp):
        s = min(max(t / t_ramp, 0.0), 1.0)
        return P_FINAL * s * s * (3.0 - 2.0 * s)

    # -- generalized-alpha -----------------------------------------------------------------
    def generalized_alpha(self, t_ramp=0.1, t_hold=0.1, dt=2e-3, rho_inf=0.7, damping=300.0, adaptive=False,
                          options=None, run_args=None, **dynamic_args) -> dict:
        """Fixed steps of ``dt`` (``advance``), or ``adaptive``: ``Dynamic.run`` with dt_max = dt."""
        sheet = self.sheet
        sheet.u.x.array[:] = 0.0
        self.p.value = 0.0
        self.contact.update(sheet.u)
        updates0 = self.contact.updates
        dyn = Dynamic(sheet, self.R, self.v, [self.bc], self.areal_density, dt, rho_inf=rho_inf,
                      rayleigh=(damping, 0.0), update=self.contact.update, prefix="slow_dyn_alpha_",
                      options={**DYN_OPTIONS, **(options or {})}, **dynamic_args)
        seen = set()  # (snes_max_it, stagnation) of every Newton solve
        solve = dyn.problem.solve

        def spied_solve():
            seen.add((dyn.problem.snes.getTolerances()[3], dyn.problem.stagnation))
            return solve()
        dyn.problem.solve = spied_solve
        n_steps = int(round((t_ramp + t_hold) / dt))
        newton = cutbacks = 0
        t0 = time.perf_counter()

        def set_load(t):
            self.p.value = self.load(t, t_ramp)

        if adaptive:
            steps = dyn.run(t_ramp + t_hold, dt, set_load, **(run_args or {}))
            n_steps, newton, cutbacks = len(steps), sum(s[2] for s in steps), sum(s[3] for s in steps)
        else:
            for _ in range(n_steps):
                its, cuts = dyn.advance(dt, set_load)
                newton += its
                cutbacks += cuts
        wall = time.perf_counter() - t0
        res = {**self.results(), "steps": n_steps, "newton": newton, "cutbacks": cutbacks, "wall": wall,
               "last_resorts": dyn.last_resorts, "stagnation": dyn.problem.stagnation, "solves_seen": seen,
               "time": dyn.time, "contact_updates": self.contact.updates - updates0,
               "kinetic_energy": dyn.current_kinetic_energy()}
        dyn.problem.destroy()
        return res

    # -- explicit central differences ---------------------------------------------------------
    def explicit(self, t_ramp=0.4, t_hold=0.6, damping=80.0, safety=0.3, mass_scaling=100.0) -> dict:
        sheet = self.sheet
        sheet.u.x.array[:] = 0.0
        self.p.value = 0.0
        self.contact.update(sheet.u)
        updates0 = self.contact.updates

        def set_load(t):
            self.p.value = self.load(t, t_ramp)

        dyn = ExplicitDynamics(sheet, self.R, self.v, [self.bc], self.areal_density, stiffness=self.material,
                               contact_stiffness=K_PENALTY, safety=safety, mass_scaling=mass_scaling,
                               rayleigh_mass=damping, update=self.contact.update, set_load=set_load)
        t0 = time.perf_counter()
        dyn.run(t_ramp + t_hold)
        wall = time.perf_counter() - t0
        return {**self.results(), "steps": dyn.steps, "newton": 0, "cutbacks": 0, "wall": wall, "dt": dyn.dt,
                "time": dyn.time, "contact_updates": self.contact.updates - updates0,
                "kinetic_energy": dyn.kinetic_energy, "energy": dyn.energy_balance()}


def _compare(dyn, qs, h):
    print(" ".join(f"{k}: {dyn[k]:.6g} / {qs[k]:.6g}" for k in
                   ("apex_deflection", "max_deflection", "contact_radius", "footprint_radius", "max_penetration")))
    assert dyn["apex_deflection"] == pytest.approx(qs["apex_deflection"], rel=1e-4)
    assert dyn["max_deflection"] == pytest.approx(qs["max_deflection"], rel=1e-4)
    assert dyn["contact_radius"] == pytest.approx(qs["contact_radius"], abs=1e-3 * h)
    assert dyn["footprint_radius"] == pytest.approx(qs["footprint_radius"], rel=1e-3)
    assert dyn["max_penetration"] == pytest.approx(qs["max_penetration"], rel=1e-2)


@pytest.fixture(scope="module")
def case8():
    case = SpherePress(8.0)
    qs = case.quasi_static()
    return case, qs


def test_quasi_static_reference_is_run_sphere_press(case8):
    """The builder here is the physics of test_contact.run_sphere_press (same answer)."""
    _, qs = case8
    ref = run_sphere_press(8.0)
    assert qs["cutbacks"] == 0
    for key in ("contact_radius", "footprint_radius", "max_penetration"):
        assert qs[key] == pytest.approx(ref[key], rel=1e-6), key


@pytest.mark.parametrize("predictor", ["acceleration", "velocity", "displacement"])
def test_generalized_alpha_slow_loading_reaches_the_quasi_static_state(case8, predictor):
    """Every predictor (the first Newton iterate of a step) ends at the quasi-static state."""
    case, qs = case8
    dyn = case.generalized_alpha(predictor=predictor)
    print(f"generalized-alpha: {dyn['steps']} steps, {dyn['newton']} Newton its, {dyn['cutbacks']} cut-backs, "
          f"{dyn['wall']:.2f} s; kinetic energy at the end {dyn['kinetic_energy']:.2e} N mm")
    assert dyn["time"] == pytest.approx(0.2)
    assert dyn["contact_updates"] >= dyn["newton"]  # refreshed at every iterate
    assert dyn["kinetic_energy"] < 1e-8
    _compare(dyn, qs, case.h)


def test_adaptive_steps_halve_failures_and_reach_the_quasi_static_state(case8):
    """``Dynamic.run``: with 5 times the step and Newton limited to 20 iterations the large
    steps fail and are halved (then grown again); the run ends at t_end exactly, at the
    quasi-static state."""
    case, qs = case8
    dyn = case.generalized_alpha(dt=1e-2, adaptive=True, options={"snes_max_it": 20})
    print(f"adaptive: {dyn['steps']} steps, {dyn['newton']} Newton its, {dyn['cutbacks']} cut-backs")
    assert dyn["cutbacks"] > 0 and dyn["steps"] > 20  # 20 steps of dt_max would do without failures
    assert dyn["time"] == pytest.approx(0.2, rel=1e-12)
    _compare(dyn, qs, case.h)  # the state (apex, footprint, penetration): settled on the answer


def test_adaptive_last_resort_retries_the_smallest_step_with_more_iterations(case8):
    """No halving allowed (dt_min = dt_max) and Newton cut to 6 iterations: the steps that need
    7-12 pass on the retry with 12 (the stagnation test off for it, and on again after), the
    run reaches the quasi-static state; without the last resort the first such step fails,
    naming it."""
    case, qs = case8
    dyn = case.generalized_alpha(dt=2e-3, adaptive=True, options={"snes_max_it": 6},
                                 run_args={"dt_min": 2e-3}, stagnation=5)
    print(f"last resort: {dyn['steps']} steps, {dyn['last_resorts']} retried")
    assert dyn["last_resorts"] > 0 and dyn["cutbacks"] == dyn["last_resorts"]
    assert dyn["solves_seen"] == {(6, 5), (12, None)}  # the retries: twice the iterations, no stagnation test
    assert dyn["stagnation"] == 5  # and on again after
    assert dyn["time"] == pytest.approx(0.2, rel=1e-12)
    _compare(dyn, qs, case.h)
    with pytest.raises(SolverError, match="dt_min"):
        case.generalized_alpha(dt=2e-3, adaptive=True, options={"snes_max_it": 6},
                               run_args={"dt_min": 2e-3, "last_resort": False})


@pytest.mark.slow
def test_generalized_alpha_finer_mesh():
    case = SpherePress(4.0)
    qs = case.quasi_static()
    dyn = case.generalized_alpha()
    _compare(dyn, qs, case.h)


def test_explicit_slow_loading_reaches_the_quasi_static_state(case8):
    case, qs = case8
    dyn = case.explicit()
    print(f"explicit: {dyn['steps']} steps of {dyn['dt']:.3g} s, {dyn['wall']:.2f} s, energy {dyn['energy']}")
    assert dyn["contact_updates"] >= dyn["steps"]  # refreshed every step
    _compare(dyn, qs, case.h)


def test_generalized_alpha_refuses_an_unknown_predictor(case8):
    case, _ = case8
    with pytest.raises(ValueError, match="predictor"):
        Dynamic(case.sheet, case.R, case.v, [case.bc], case.areal_density, 1e-3, predictor="linear")


def test_equilibrate_after_a_short_dynamic_run_is_the_quasi_static_state(case8):
    """``QuasiStatic.equilibrate``: after a fast ramp (0.02 s, stopped when it ends) the sheet
    is 2.4 % off the equilibrium and moving; equilibrated at the final pressure it is the
    quasi-static state. The tolerance, 5e-6, is the reference's: the LoadStepper state and this
    one differ by 2.3e-6 in apex deflection whatever the start (measured from this state and
    from the end of the slow run, and unchanged with rtol 1e-8 -> 1e-11 here)."""
    case, qs = case8
    moving = case.generalized_alpha(t_ramp=0.02, t_hold=0.0)
    assert moving["kinetic_energy"] > 1e-6  # still moving
    assert abs(moving["apex_deflection"] / qs["apex_deflection"] - 1) > 1e-2  # and far from the answer

    def set_load(t):
        case.p.value = P_FINAL * t

    solver = QuasiStatic(case.R, case.sheet.u, [case.bc], set_load, prefix="slow_dyn_eq_",
                         options={"snes_max_it": 50}, update=case.contact.update)
    rec = solver.equilibrate(1.0)
    assert solver.history == [rec] and rec.load == pytest.approx(1.0) and rec.residual <= rec.residual_tolerance
    res = case.results()
    for key in ("apex_deflection", "max_deflection", "footprint_radius"):
        assert res[key] == pytest.approx(qs[key], rel=5e-6), key
    assert res["max_penetration"] == pytest.approx(qs["max_penetration"], rel=1e-4)
    solver.destroy()
