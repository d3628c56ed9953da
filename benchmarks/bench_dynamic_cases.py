"""Quasi-static against dynamic solves of the balloon and the capstan: `python benchmarks/bench_dynamic_cases.py`.

Speed against error of the balloon through its pressure maximum and of the capstan under the
quasi-static, generalized-alpha and explicit drivers. Each run is REPEATS times in a fresh
process (after one warm-up run per method that fills the JIT cache); wall times are medians.
Writes results/bench/dynamic_cases.csv and dynamic_cases.md.

Balloon: the neo-Hookean sphere of tests/test_balloon.py (R = 10 mm, H = 0.1 mm,
mu = 0.5 MPa; rho = 1.2e-9 t/mm^3). Under pressure control it snaps at the maximum, so the
dynamic runs fill it with a prescribed volume of a compressible fluid: the follower pressure is
p = kappa (V_target(t) - V(u)), kappa = 1e-3 MPa/mm^3 (a penalty: |V - V_target| / V < 8e-4 on
the branch), V_target = V0 lam_t(t)^3, lam_t rising from 1 to LAM_END = 2.01 along a quintic
smooth step over T_FILL = 0.2 s (zero rate and acceleration at both ends, so nothing is excited;
no damping: mass damping only adds its viscous pressure a_M rho_A dr/dt to the error). p is a
Constant in the residual of the quasi-static solve, refreshed from the current volume:

* ``quasi-static``: ``continuation.VolumeControl`` (the exact volume constraint, p a Lagrange
  multiplier), lam = 1.05, 1.10, ..., 2.00 as tests/test_balloon.py;
* ``explicit``: ``ExplicitDynamics``, p refreshed every step by its ``update`` hook (exact: p is
  evaluated at the displacement the residual is assembled at). The fluid adds the rank-one
  stiffness kappa b b^T (b = dV/du) to the tangent; its frequency^2 kappa b^T M^-1 b grows as
  lam^4 and sets the stable step. dt = SAFETY x 2/omega_max, omega_max^2 measured by power
  iteration on K + kappa b b^T (a shell matrix) at lam = 1, 1.4 and LAM_END;
* ``gen-alpha staggered``: ``Dynamic`` (rho_inf = 0.7, dt = T_FILL / 100), p refreshed by its
  ``update`` hook at every Newton iterate: Newton with the Jacobian K_eff of constant p, i.e. a
  fixed-point iteration on p whose error is multiplied per iteration by
  r = kappa (1 - alpha_f) b^T K_eff^-1 b (the missing rank-one term). Measured: r(dt) at rest in
  the dilations lam = 1 and LAM_END, the dt below which |r| < 1, and 20 steps at |r| = 0.5;
* ``gen-alpha rank-one``: the same, with the rank-one term put back into Newton's linear solve
  by Sherman-Morrison (a PETSc python PC around the LU of K_eff: one more solve, K_eff^-1 b,
  per Jacobian). The pressure and volume recorded are those of t_{n+1-alpha_f}, where the step is
  in balance (the end-point p_{n+1} = kappa (V_target - V(u_{n+1})) carries the O(dt^2) volume
  error of u_{n+1} amplified by kappa V / p ~ 1e3: 16 % at dt = 0.5 ms, T_FILL = 0.1 s).

The reference error is max |p / p_exact - 1| at lam = 1.10, 1.15, ..., 2.00 (p/p_exact
interpolated between the states of a time integration), p_exact = 2 mu H/R (1/lam - 1/lam^7);
it is the faceting factor c = R A0 / (3 V0) of the inscribed mesh (c - 1 = 6.2e-3 at h = 2,
3.3e-3 at h = 1.5, tests/test_balloon.py). The dynamic error proper is the difference to the
quasi-static p at the same lam (``err_vs_qs`` in the csv, in the note).

Capstan: the strip of tests/test_friction.py (run_capstan: UD FibreMembrane, here with
rho = 1.5e-9 t/mm^3, over a rigid cylinder R = 20 mm by theta = pi/2, mu = 0.3, slip length
0.05 mm, penalty 10 N/mm^3, dead load T1 at end 1), pretensioned without friction by the
static solve of run_capstan (every method), then end 2 pulled 2 mm along its leg:

* ``quasi-static``: ``run_capstan`` (10 displacement steps);
* ``gen-alpha``: rho_inf = 0.7, the pull along a quintic smooth step over T_PULL = 10 ms, then
  held T_HOLD = 5 ms, 100 steps, Dirichlet data of t_{n+1}, friction committed after every step;
* ``explicit``: the same load history, dt = 0.9 x the estimated stable step (membrane wave
  speed and penalty), friction committed after every step.

Both with mass damping a_M = 3e4 1/s, over-critical for the strip's lowest modes (estimated
6e3-1e4 rad/s: the leg swinging under the dead load, the axial mode). Measured at h = 2: with
300 1/s the stick-slip vibrations during sliding (+-3 % in T2) lock in a lower tension when the
strip stops (T2/T1 8.8 % low explicit, 0.45 % gen-alpha; 2 % explicit at a 4x slower pull);
with 1e4 1/s 0.02 % off the quasi-static answer, with 3e4 1/s within 1e-6 of it. The error is
T2/T1 at the end (at rest) against exp(mu theta), as benchmarks/bench_capstan.py.
Usage: python benchmarks/bench_dynamic_cases.py [--repeats N] [--cases balloon,capstan]
[--h-balloon 2,1.5] [--h-capstan 2,1]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, write_csv, write_markdown

# ------------------------------------------------------------------------------------ balloon
R_B, H_B, MU_B, RHO_B = 10.0, 0.1, 0.5, 1.2e-9
KAPPA = 1e-3  # MPa/mm^3
LAM_END, T_FILL, DAMPING_B = 2.01, 0.2, 0.0
SAFETY_B = 0.9
STEPS_ALPHA_B = 100
LAM_RANGE = (1.1, 2.0)
GRID = __import__("numpy").round(__import__("numpy").arange(1.10, 2.0 + 1e-9, 0.05), 10)  # as tests/test_balloon.py
BALLOON_H = (2.0, 1.5)
BALLOON_METHODS = ("quasi-static", "gen-alpha staggered", "gen-alpha rank-one", "explicit")
#: Newton of the dynamic steps (as tests/test_slow_dynamic_loading.py): basic line search, absolute floor
DYN_OPTIONS = {"snes_rtol": 1e-9, "snes_atol": 1e-10, "snes_max_it": 30, "snes_linesearch_type": "basic"}


def smooth_step(s):
    """Quintic 0 -> 1 on [0, 1], zero first and second derivatives at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


class Balloon:
    """The balloon of tests/test_balloon.py with p a Constant: R(u; v) = dPi - p dV."""

    def __init__(self, h, kappa=KAPPA):
        import dolfinx.fem
        import ufl
        from mpi4py import MPI
        from petsc4py import PETSc
        from test_balloon import RIGID

        from fenform import compat, continuation, meshing
        from fenform.kinematics import Sheet
        from fenform.materials import Ogden

        self.h, self.kappa = h, kappa
        md = meshing.sphere(R_B, h, MPI.COMM_WORLD)
        self.sheet = sheet = Sheet(md.mesh, degree=1, normal=ufl.SpatialCoordinate(md.mesh))
        self.comm = md.mesh.comm
        self.W = Ogden.neo_hookean(MU_B, H_B).energy(sheet)
        self.bcs = continuation.point_constraints(sheet, RIGID)
        self.v = ufl.TestFunction(sheet.V)
        self.p = dolfinx.fem.Constant(md.mesh, PETSc.ScalarType(0.0))
        self.R = ufl.derivative(self.W * sheet.dx, sheet.u, self.v) - sheet.pressure_virtual_work(self.p, self.v)
        vol = sheet.enclosed_volume()
        self.V_form = compat.form(vol)
        self.dV_form = compat.form(ufl.derivative(vol, sheet.u, self.v))
        self.V0 = self.volume()
        self.A0 = self._scalar(compat.form(1.0 * sheet.dx))
        self.c = R_B * self.A0 / (3.0 * self.V0)
        self.dofs = compat.num_global_dofs(sheet.V)
        self.areal_density = RHO_B * H_B
        self.V_target = self.V0

    def _scalar(self, f):
        import dolfinx.fem
        from mpi4py import MPI

        return self.comm.allreduce(dolfinx.fem.assemble_scalar(f), op=MPI.SUM)

    def volume(self):
        return self._scalar(self.V_form)

    def assemble_dV(self, b):
        """b <- dV/du at the current u, zero on the constrained dofs."""
        import dolfinx.fem.petsc
        from petsc4py import PETSc

        with b.localForm() as loc:
            loc.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, self.dV_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(b, self.bcs, None, 0.0)
        return b

    def lam_target(self, t):
        return 1.0 + (LAM_END - 1.0) * smooth_step(t / T_FILL)

    def set_load(self, t):
        self.V_target = self.V0 * self.lam_target(t) ** 3

    def fluid(self, u):
        """The update hook: p from the volume at the current u."""
        self.V_now = self.volume()
        self.p.value = self.kappa * (self.V_target - self.V_now)

    def errors(self, lam, p, vol_err=None) -> dict:
        """Errors of p(lam) against the closed form p_exact (and c p_exact) on lam in LAM_RANGE: at the
        grid lam = 1.10, 1.15, ..., 2.00 of the volume ramp (p/p_exact interpolated linearly between
        the states of a time integration), and over all states (``err_all``)."""
        import numpy as np

        from fenform.reference import neo_hookean_balloon_pressure

        lam, p = np.asarray(lam), np.asarray(p)
        on = (lam >= LAM_RANGE[0] - 1e-9) & (lam <= LAM_RANGE[1] + 1e-9)
        if not np.any(on):
            return {"err": float("nan"), "err_c": float("nan"), "lam_max": float(lam.max(initial=1.0))}
        keep = lam > 1.0 + 1e-6  # p_exact(1) = 0
        lam, p = lam[keep], p[keep]
        on = on[keep]
        if vol_err is not None:
            vol_err = np.asarray(vol_err)[keep]
        q = p / neo_hookean_balloon_pressure(lam, MU_B, H_B, R_B)
        order = np.argsort(lam)
        grid = GRID[GRID <= lam.max() + 1e-9]
        qg = np.interp(grid, lam[order], q[order])
        out = {"err": float(np.max(np.abs(qg - 1))), "err_c": float(np.max(np.abs(qg / self.c - 1))),
               "err_all": float(np.max(np.abs(q[on] - 1))), "lam_max": float(lam.max()), "samples": int(on.sum()),
               "c": self.c, "ratios": [float(x) for x in qg]}
        if vol_err is not None:
            out["vol_err"] = float(np.max(np.asarray(vol_err)[on]))
        return out

    # -- quasi-static: volume control ------------------------------------------------------
    def quasi_static(self) -> dict:
        import numpy as np
        from test_balloon import LAMBDAS

        from fenform import continuation

        vc = continuation.VolumeControl(self.sheet, self.W, self.bcs, prefix="dyncase_balloon_vc_")
        rows = []
        t0 = time.perf_counter()
        vc.ramp(self.V0 * LAMBDAS**3, lambda V, p, its: rows.append(((V / self.V0) ** (1 / 3), p)))
        wall = time.perf_counter() - t0
        lam, p = (np.array(c) for c in zip(*rows))
        res = {**self.errors(lam, p), "steps": len(vc.history), "newton": sum(s.newton_iterations for s in vc.history),
               "cutbacks": sum(s.cutbacks for s in vc.history), "wall": wall, "vol_err": 0.0, "ok": True}
        vc.destroy()
        return res

    # -- explicit --------------------------------------------------------------------------
    def omega_max_squared(self, dyn, lams=(1.0, 1.4, LAM_END)) -> dict:
        """omega_max^2 of M^-1 (K + kappa b b^T) by power iteration at uniform dilations lam (p = p_exact)."""
        import dolfinx.fem.petsc
        import ufl
        from petsc4py import PETSc

        from fenform import compat
        from fenform.dynamics import max_eigenvalue
        from fenform.reference import neo_hookean_balloon_pressure

        sheet = self.sheet
        J = compat.form(ufl.derivative(self.R, sheet.u, ufl.TrialFunction(sheet.V)))
        b = compat.create_vector(self.dV_form)
        kappa = self.kappa

        class RankOne:
            def __init__(self, A):
                self.A = A

            def mult(self, mat, x, y):
                self.A.mult(x, y)
                y.axpy(kappa * b.dot(x), b)

        out = {}
        for lam in lams:
            sheet.u.interpolate(lambda x, lam=lam: (lam - 1.0) * x)
            self.p.value = float(neo_hookean_balloon_pressure(lam, MU_B, H_B, R_B))
            A = dolfinx.fem.petsc.assemble_matrix(J, bcs=self.bcs)
            A.assemble()
            self.assemble_dV(b)
            S = PETSc.Mat().createPython(A.getSizes(), RankOne(A), comm=self.comm)
            S.setUp()
            bMb = self.comm.allreduce(float(b.array @ (b.array / dyn.mass.x.array[:len(b.array)])))
            out[lam] = {"full": max_eigenvalue(S, dyn.mass, self.bcs), "K": max_eigenvalue(A, dyn.mass, self.bcs),
                        "fluid": kappa * bMb}
            S.destroy(), A.destroy()
        b.destroy()
        sheet.u.x.array[:] = 0.0
        self.p.value = 0.0
        return out

    def explicit(self, safety=SAFETY_B, damping=DAMPING_B) -> dict:
        import numpy as np

        from fenform.dynamics import ExplicitDynamics

        sheet = self.sheet
        sheet.u.x.array[:] = 0.0
        self.p.value = 0.0
        dyn = ExplicitDynamics(sheet, self.R, self.v, self.bcs, self.areal_density, dt=1.0,
                               rayleigh_mass=damping, update=self.fluid, set_load=self.set_load)
        t0 = time.perf_counter()
        om = self.omega_max_squared(dyn)
        w2 = max(o["full"] for o in om.values())
        dyn.dt = safety * 2.0 / math.sqrt(w2)
        t_estimate = time.perf_counter() - t0
        rec = []

        def on_step(t):
            rec.append(((self.V_now / self.V0) ** (1 / 3), float(self.p.value), abs(self.V_now - self.V_target) / self.V_now))

        dyn.run(T_FILL, on_step)
        wall = time.perf_counter() - t0
        lam, p, ve = (np.array(c) for c in zip(*rec))
        worst = max(om, key=lambda k: om[k]["full"])
        return {**self.errors(lam, p, ve), "steps": dyn.steps, "newton": 0, "cutbacks": 0, "wall": wall,
                "dt": dyn.dt, "t_estimate": t_estimate, "omega_max": math.sqrt(w2), "omega_lam": worst,
                "omega_K": math.sqrt(om[worst]["K"]), "omega_fluid": math.sqrt(om[worst]["fluid"]),
                "energy_error": dyn.energy_balance()["error"] / max(dyn.energy_balance()["scale"], 1e-300), "ok": True}

    # -- generalized-alpha -----------------------------------------------------------------
    def generalized_alpha(self, rank_one: bool, n_steps=STEPS_ALPHA_B, rho_inf=0.7, damping=DAMPING_B,
                          max_halvings=4) -> dict:
        import numpy as np
        from petsc4py import PETSc

        from fenform import compat
        from fenform.dynamics import Dynamic
        from fenform.solvers import SolverError

        sheet = self.sheet
        sheet.u.x.array[:] = 0.0
        self.p.value = 0.0
        dt = T_FILL / n_steps
        b = compat.create_vector(self.dV_form)
        comm = self.comm

        def hook(u):  # at u_{n+1-alpha_f}: p and b = dV there
            self.fluid(u)
            self.assemble_dV(b)

        dyn = Dynamic(sheet, self.R, self.v, self.bcs, self.areal_density, dt, rho_inf=rho_inf,
                      rayleigh=(damping, 0.0), update=hook, prefix="dyncase_balloon_alpha_", options=DYN_OPTIONS)
        c = self.kappa * (1.0 - dyn.scheme.alpha_f)

        class ShermanMorrison:
            """PC: (K_eff + c b b^T)^-1 from the LU of K_eff (the assembled Jacobian of constant p)."""

            def __init__(self):
                self.ksp = PETSc.KSP().create(comm)
                self.ksp.setType("preonly")
                pc = self.ksp.getPC()
                pc.setType("lu")
                pc.setFactorSolverType("mumps")
                self.w = b.duplicate()
                self.r = []

            def setUp(self, pc):
                A, P = pc.getOperators()
                self.ksp.setOperators(A, P)
                self.ksp.solve(b, self.w)
                self.bw = c * b.dot(self.w)  # the contraction factor of the staggered iteration
                self.r.append(self.bw)

            def apply(self, pc, x, y):
                self.ksp.solve(x, y)
                if self.use:
                    y.axpy(-c * b.dot(y) / (1.0 + self.bw), self.w)

        sm = ShermanMorrison()
        sm.use = rank_one
        pc = dyn.problem.snes.getKSP().getPC()  # both variants: the same LU, the staggered one leaves out the term
        pc.setType("python")
        pc.setPythonContext(sm)
        rec = []
        newton = cutbacks = steps = 0
        error = None
        t0 = time.perf_counter()
        try:
            for _ in range(n_steps):
                its, cuts = dyn.advance(dt, self.set_load, max_halvings=max_halvings)
                newton += its
                cutbacks += cuts
                steps += 1
                # the state at t_{n+1-alpha_f} where the step is in balance: p and V of the hook's last
                # call (the converged iterate); the end-point p_{n+1} = kappa (V_target - V(u_{n+1})) is not
                # (with alpha_f > 0 its O(dt^2) volume error is amplified by kappa V / p ~ 1e3)
                rec.append(((self.V_now / self.V0) ** (1 / 3), float(self.p.value),
                            abs(self.V_now - self.V_target) / self.V_now))
        except SolverError as err:
            error = str(err)
        wall = time.perf_counter() - t0
        res = {"steps": steps, "newton": newton, "cutbacks": cutbacks, "wall": wall, "dt": dt, "ok": error is None,
               "r_max": float(max(sm.r)) if sm.r else float("nan"),
               "r_median": float(np.median(sm.r)) if sm.r else float("nan")}
        if rec:
            lam, p, ve = (np.array(x) for x in zip(*rec))
            res.update(self.errors(lam, p, ve))
        else:
            res.update(err=float("nan"), err_c=float("nan"), lam_max=1.0)
        if error:
            res["error"] = error
            res["t_fail"] = dyn.time
            res["lam_fail"] = (self.volume() / self.V0) ** (1 / 3)
        if not rank_one:
            t1 = time.perf_counter()
            res.update(self.staggered_limit(dyn, sm, b, c, hook))
            res["analysis_s"] = time.perf_counter() - t1  # not in the total
        dyn.problem.destroy()
        b.destroy()
        return res

    def staggered_limit(self, dyn, sm, b, c, hook, r_demo=0.5, demo_steps=20, demo_at=0.75) -> dict:
        """Where the staggered pressure converges: r(dt) = kappa (1 - alpha_f) b^T K_eff^-1 b at rest
        in the uniform dilations lam = 1 and LAM_END (p = p_exact); the step dt_1 with r = 1 at LAM_END
        (the iteration diverges above it); then, from the state of a rank-one run at demo_at x T_FILL,
        ``demo_steps`` staggered steps of the dt with |r| = r_demo at LAM_END (Newton iterations and
        time per step)."""
        import dolfinx.fem.petsc
        import numpy as np

        from fenform.reference import neo_hookean_balloon_pressure
        from fenform.solvers import SolverError

        sheet, A = self.sheet, dyn.problem.A

        def r_of(lam, dt):
            sheet.u.interpolate(lambda x: (lam - 1.0) * x)
            dyn.u_n.x.array[:] = sheet.u.x.array
            dyn.v.x.array[:] = 0.0
            dyn.a.x.array[:] = 0.0
            dyn.dt.value = dt
            self.p.value = float(neo_hookean_balloon_pressure(lam, MU_B, H_B, R_B))
            self.assemble_dV(b)
            A.zeroEntries()
            dolfinx.fem.petsc.assemble_matrix(A, dyn.problem.J_form, bcs=self.bcs)
            A.assemble()
            sm.ksp.setOperators(A)
            sm.ksp.solve(b, sm.w)
            return c * b.dot(sm.w)

        dts = T_FILL / np.geomspace(1e2, 1e6, 17)
        r_end = np.array([r_of(LAM_END, dt) for dt in dts])
        r_one = np.array([r_of(1.0, dt) for dt in dts])

        def dt_at(r_target, r):
            """The largest dt below which |r| < r_target (log-log interpolation; r ~ dt^2 for small dt;
            at large dt K_eff can be indefinite, r < 0, and singular in between)."""
            r = np.abs(r)
            above = np.flatnonzero(r >= r_target)
            if not len(above) or above[-1] == len(r) - 1:
                return float("nan")
            i = above[-1] + 1
            x = np.log(r_target / r[i - 1]) / np.log(r[i] / r[i - 1])
            return float(np.exp(np.log(dts[i - 1]) + x * (np.log(dts[i]) - np.log(dts[i - 1]))))

        out = {"dt_r1_end": dt_at(1.0, r_end), "dt_r1_start": dt_at(1.0, r_one), "r_end_dt": float(r_end[0]),
               "r_start_dt": float(r_one[0])}
        dt_demo = dt_at(r_demo, r_end)
        out["dt_demo"] = dt_demo
        # the demonstration: rank-one Newton from rest to t = demo_at T_FILL (lam ~ 1.9, filling), then
        # demo_steps staggered steps of dt_demo (no cut-back)
        sheet.u.x.array[:] = 0.0
        for f in (dyn.u_n, dyn.v, dyn.a):
            f.x.array[:] = 0.0
        self.p.value = 0.0
        dyn.time = 0.0
        sm.use = True
        dt = T_FILL / STEPS_ALPHA_B
        while dyn.time < demo_at * T_FILL - 1e-12:
            dyn.advance(dt, self.set_load)
        sm.use = False
        n_r = len(sm.r)
        its_list = []
        t0 = time.perf_counter()
        try:
            for _ in range(demo_steps):
                its, _ = dyn.advance(dt_demo, self.set_load, max_halvings=0)
                its_list.append(its)
        except SolverError as err:
            out["demo_error"] = str(err)
        out.update(demo_steps=len(its_list), demo_its_per_step=float(np.mean(its_list)) if its_list else float("nan"),
                   demo_s_per_step=(time.perf_counter() - t0) / max(len(its_list), 1),
                   demo_lam=(self.volume() / self.V0) ** (1 / 3),
                   demo_r=float(np.median(np.abs(sm.r[n_r:]))) if len(sm.r) > n_r else float("nan"))
        return out


def balloon_worker(method, h):
    t0 = time.perf_counter()
    case = Balloon(h)
    setup = time.perf_counter() - t0
    if method == "quasi-static":
        r = case.quasi_static()
    elif method == "explicit":
        r = case.explicit()
    elif method == "gen-alpha staggered":
        r = case.generalized_alpha(rank_one=False)
    elif method == "gen-alpha rank-one":
        r = case.generalized_alpha(rank_one=True)
    else:
        raise ValueError(method)
    r.update(dofs=case.dofs, setup=setup, total=time.perf_counter() - t0 - r.get("analysis_s", 0.0))
    return r


# ------------------------------------------------------------------------------- the driver
def worker(case: str, method: str, h: float):
    """One run in this process; prints a JSON line."""
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "tests"))
    import logging

    logging.disable(logging.INFO)
    r = {"balloon": balloon_worker, "capstan": capstan_worker}[case](method, h)
    out = {k: v for k, v in r.items() if isinstance(v, (int, float, str, bool, list))}
    out.update(case=case, method=method, h=h)
    print("RESULT " + json.dumps(out), flush=True)


# ------------------------------------------------------------------------------------ capstan
RHO_C = 1.5e-9  # t/mm^3, a prepreg strip
T_PULL, T_HOLD, DAMPING_C = 0.01, 0.005, 3e4
SAFETY_C = 0.9
STEPS_ALPHA_C = 100
CAPSTAN_H = (2.0, 1.0)
CAPSTAN_METHODS = ("quasi-static", "gen-alpha", "explicit")


class Capstan:
    """The capstan of tests/test_friction.py (run_capstan), set up for a time integration: the
    same mesh, material, tool, friction, dead load, residual and pretension."""

    def __init__(self, h, slip_length=0.05, R=20.0, L=10.0, W=4.0, line_tension=0.5, k=10.0, pull=2.0):
        import dolfinx.fem
        import numpy as np
        import ufl
        from mpi4py import MPI
        from test_friction import MU, THETA, capstan_geometry, capstan_mesh, strip_path

        from fenform import compat
        from fenform.contact import CoulombFriction, PenaltyContact
        from fenform.kinematics import Sheet
        from fenform.materials import FibreMembrane
        from fenform.tools import Cylinder

        comm = MPI.COMM_WORLD
        theta, self.mu = THETA, MU
        self.h, self.pull, self.comm, self.k = h, pull, comm, k
        mesh, h_leg = capstan_mesh(comm, R, theta, L, W, h)
        _, _, _, t1, t2 = capstan_geometry(R, theta)
        self.t2 = t2
        stot = 2 * L + R * theta
        X = ufl.SpatialCoordinate(mesh)
        self.sheet = sheet = Sheet(mesh)
        self.mat = mat = FibreMembrane()
        self.contact = contact = PenaltyContact(sheet, Cylinder(point=(0, 0, 0), axis=(0, 0, 1), radius=R), k,
                                 curvature=True)  # with the turning of the cylinder's normal
        self.friction = CoulombFriction.on_tool(contact, 0.0, slip_length)
        self.v = v = ufl.TestFunction(sheet.V)
        du = ufl.TrialFunction(sheet.V)
        self.T1 = T1 = line_tension * W
        band = ufl.conditional(ufl.lt(X[0], 0.999 * h_leg), 1.0, 0.0)
        qs = -T1 / (W * h_leg)
        load = band * ufl.dot(ufl.as_vector([qs * float(t1[0]), qs * float(t1[1]), 0.0]), v) \
            * ufl.dx(domain=mesh, metadata={"quadrature_degree": 1})
        R_rest = ufl.derivative(mat.energy(sheet) * sheet.dx, sheet.u, v) - load
        self.F = R_rest + contact.residual(v) + self.friction.residual(v)
        self.J = ufl.derivative(R_rest, sheet.u, du) + contact.jacobian(du, v) + self.friction.jacobian(du, v)
        dofs = dolfinx.fem.locate_dofs_geometrical(sheet.V, lambda x: np.isclose(x[0], stot))
        self.uD = dolfinx.fem.Function(sheet.V)
        self.bc = dolfinx.fem.dirichletbc(self.uD, dofs)
        self.owned = dofs[dofs < sheet.V.dofmap.index_map.size_local]

        def wrapped(x, eps=0.0, inset=0.0):
            sp = stot - (1 + eps) * (stot - x[0])
            xy = strip_path(sp, R, theta, L)
            xy[(sp > L) & (sp < L + R * theta)] *= (R - inset) / R
            return np.vstack([xy[:, 0] - x[0], xy[:, 1] - x[1], x[1]])

        self._wrapped = wrapped
        self._guess = lambda x: wrapped(x, line_tension / (mat.E1 * mat.thickness), 0.3 * line_tension / (R * k))
        self.F_form = compat.form(self.F)
        self.dofs = compat.num_global_dofs(sheet.V)
        self.areal_density = RHO_C * mat.thickness
        self.exact = math.exp(self.mu * theta)

    def pretension(self):
        """(i) of run_capstan: the frictionless static pretension; then mu is switched on."""
        import dolfinx.fem
        import numpy as np

        from fenform.solvers import NonlinearProblem

        sheet = self.sheet
        self.uD.interpolate(self._wrapped)
        sheet.u.interpolate(self._guess)
        self.contact.update(sheet.u)
        problem = NonlinearProblem(self.F, sheet.u, [self.bc], J=self.J, prefix="dyncase_capstan_pre_",
                                   update=self.contact.update,
                                   options={"snes_rtol": 1e-9, "snes_atol": 1e-10, "snes_max_it": 30})
        its = problem.solve()
        problem.destroy()
        self.friction.commit()
        self.friction.mu = self.mu
        self.uD0 = self.uD.x.array.copy()
        d = dolfinx.fem.Function(sheet.V)
        d.interpolate(lambda x: np.tile(np.array([self.t2[0], self.t2[1], 0.0])[:, None], (1, x.shape[1])))
        self.direction = d.x.array.copy()
        return its

    def set_pull(self, t):
        """End 2 at time t: the pull along a quintic smooth step over T_PULL, then held."""
        self.uD.x.array[:] = self.uD0 + self.pull * smooth_step(t / T_PULL) * self.direction

    def ratio(self):
        """T2/T1: the reaction at end 2 along its leg (as run_capstan)."""
        import dolfinx.fem.petsc
        from mpi4py import MPI
        from petsc4py import PETSc

        self.contact.update(self.sheet.u)
        b = dolfinx.fem.petsc.assemble_vector(self.F_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        f = self.comm.allreduce(b.getArray(readonly=True).reshape(-1, 3)[self.owned].sum(axis=0), op=MPI.SUM)
        b.destroy()
        return float(f[0] * self.t2[0] + f[1] * self.t2[1]) / self.T1

    def result(self, **kw):
        r = self.ratio()
        return {"ratio": r, "exact": self.exact, "err": r / self.exact - 1, **kw}

    def explicit(self, safety=SAFETY_C, damping=DAMPING_C) -> dict:
        from fenform.dynamics import ExplicitDynamics

        self.pretension()
        self.contact.curvature = False  # no tangent in explicit steps: nothing to difference
        sheet = self.sheet
        t0 = time.perf_counter()
        dyn = ExplicitDynamics(sheet, self.F, self.v, [self.bc], self.areal_density, stiffness=self.mat,
                               contact_stiffness=self.k, safety=safety, rayleigh_mass=damping,
                               update=self.contact.update, set_load=self.set_pull)
        dyn.run(T_PULL + T_HOLD, lambda t: self.friction.commit())
        wall = time.perf_counter() - t0
        return self.result(steps=dyn.steps, newton=0, cutbacks=0, wall=wall, dt=dyn.dt,
                           kinetic_energy=dyn.kinetic_energy, ok=True)

    def generalized_alpha(self, n_steps=STEPS_ALPHA_C, rho_inf=0.7, damping=DAMPING_C) -> dict:
        from fenform.dynamics import Dynamic

        self.pretension()
        sheet = self.sheet
        t0 = time.perf_counter()
        dyn = Dynamic(sheet, self.F, self.v, [self.bc], self.areal_density, (T_PULL + T_HOLD) / n_steps,
                      rho_inf=rho_inf, rayleigh=(damping, 0.0), update=self.contact.update,
                      prefix="dyncase_capstan_alpha_", options=DYN_OPTIONS)
        af = dyn.scheme.alpha_f

        def set_load(t):  # advance() passes t_{n+1-alpha_f}; the Dirichlet data are those of t_{n+1}
            self.set_pull(dyn.time + (t - dyn.time) / (1.0 - af))

        dt = (T_PULL + T_HOLD) / n_steps
        newton = cutbacks = 0
        for _ in range(n_steps):
            its, cuts = dyn.advance(dt, set_load)
            newton += its
            cutbacks += cuts
            self.friction.commit()
        wall = time.perf_counter() - t0
        dyn.problem.destroy()
        return self.result(steps=n_steps, newton=newton, cutbacks=cutbacks, wall=wall, dt=dt, ok=True)


def capstan_worker(method, h):
    t0 = time.perf_counter()
    if method == "quasi-static":
        from test_friction import run_capstan

        r = run_capstan(h=h)
        r.pop("history")
        r.update(wall=r["solve_time"], total=r["wall_time"], ok=True)
        return r
    case = Capstan(h)
    if method == "explicit":
        r = case.explicit()
    elif method == "gen-alpha":
        r = case.generalized_alpha()
    else:
        raise ValueError(method)
    r.update(dofs=case.dofs, total=time.perf_counter() - t0)
    return r


def run_fresh(case: str, method: str, h: float) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, __file__, "--one", case, method, str(h)]
    res = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")]
    if res.returncode != 0 or not lines:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stdout[-2000:]}\n{res.stderr[-4000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def _g(x, fmt="{:.2g}"):
    """x formatted, exponents without leading zeros (6.2e-3); n/a for None or NaN."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    out = fmt.format(x)
    for a, b in (("e-0", "e-"), ("e+0", "e"), ("e+", "e")):
        out = out.replace(a, b)
    return out


def balloon_note(r, qs) -> str:
    m = r["method"]
    if m == "quasi-static":
        return f"VolumeControl (exact volume, p a multiplier); faceting c − 1 = {_g(r['c'] - 1, '{:.1e}')}"
    if not r["ok"]:
        return (f"fails at t = {r['t_fail']:g}: Newton on the lagged p diverges (dt = {r['dt'] * 1e3:g} ms halved 4×); "
                f"contraction r = κ(1−α_f) bᵀK_eff⁻¹b = {_g(r['r_start_dt'], '{:.3g}')} at λ = 1, "
                f"{_g(r['r_end_dt'], '{:.1e}')} at λ = {LAM_END:g}; converges only for dt < "
                f"{_g(r['dt_r1_end'] * 1e6, '{:.1f}')} µs (≥ {_g(T_FILL / r['dt_r1_end'], '{:.0f}')} steps; "
                f"{_g(r.get('demo_its_per_step'), '{:.0f}')} its/step at r = {_g(r.get('demo_r'), '{:.1f}')})")
    vs = f"volume error ≤ {_g(r.get('vol_err'), '{:.1e}')}; vs quasi-static {_g(r.get('err_vs_qs'), '{:.1e}')}"
    if m == "explicit":
        return (f"dt = {r['dt'] * 1e6:.2f} µs = {SAFETY_B:g}·2/ω_max, ω_max = {_g(r['omega_max'], '{:.1e}')}/s from κ b bᵀ "
                f"(membrane alone {_g(r['omega_K'], '{:.1e}')}/s); " + vs)
    return f"ρ∞ = 0.7, dt = {r['dt'] * 1e3:g} ms, κ b bᵀ by Sherman–Morrison (r up to {_g(r['r_max'], '{:.0e}')}); " + vs


def capstan_note(r, qs) -> str:
    m = r["method"]
    if m == "quasi-static":
        return "run_capstan, 10 pull steps"
    vs = f"vs quasi-static {_g(r.get('err_vs_qs'), '{:+.0e}')}"
    head = f"pull {T_PULL * 1e3:g} ms + hold {T_HOLD * 1e3:g} ms, a_M = {_g(DAMPING_C, '{:.0e}')}/s, "
    if m == "explicit":
        return head + f"dt = {r['dt'] * 1e6:.2f} µs ({SAFETY_C:g} × estimate); " + vs
    return head + f"ρ∞ = 0.7, dt = {r['dt'] * 1e6:g} µs; " + vs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cases", default="balloon,capstan")
    ap.add_argument("--h-balloon", default=",".join(f"{h:g}" for h in BALLOON_H))
    ap.add_argument("--h-capstan", default=",".join(f"{h:g}" for h in CAPSTAN_H))
    ap.add_argument("--out", default=str(ROOT / "results" / "bench"))
    ap.add_argument("--one", nargs=3, metavar=("CASE", "METHOD", "H"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        worker(args.one[0], args.one[1], float(args.one[2]))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plan = {"balloon": (BALLOON_METHODS, [float(x) for x in args.h_balloon.split(",")], "balloon"),
            "capstan": (CAPSTAN_METHODS, [float(x) for x in args.h_capstan.split(",")], "capstan")}
    rows = []
    for case in args.cases.split(","):
        methods, hs, label = plan[case]
        for m in methods:
            run_fresh(case, m, hs[0])  # warm the JIT cache
        for h in hs:
            qs = None
            for m in methods:
                runs = [run_fresh(case, m, h) for _ in range(args.repeats)]
                r = dict(runs[0])
                r["wall"] = statistics.median(x["wall"] for x in runs)
                r["total"] = statistics.median(x["total"] for x in runs)
                if m == "quasi-static":
                    qs = r
                if case == "balloon":
                    if r.get("ratios") and qs is not None and m != "quasi-static":
                        n = min(len(r["ratios"]), len(qs["ratios"]))
                        r["err_vs_qs"] = max(abs(a / b - 1) for a, b in zip(r["ratios"][:n], qs["ratios"][:n]))
                    ref = _g(100 * r["err"], "{:.3f} %")
                    note = balloon_note(r, qs)
                else:
                    if qs is not None and m != "quasi-static":
                        r["err_vs_qs"] = r["ratio"] / qs["ratio"] - 1
                    ref = _g(100 * r["err"], "{:+.4f} %")
                    note = capstan_note(r, qs)
                row = {"case": label, "method": m, "h_mm": h, "dofs": r["dofs"], "runs": len(runs),
                       "solve_s": r["wall"], "total_s": r["total"], "steps": r["steps"] if r["ok"] else 0,
                       "newton_its": r["newton"], "cutbacks": r["cutbacks"], "ok": r["ok"],
                       "ref_err": r["err"], "ref_err_str": ref, "err_vs_qs": r.get("err_vs_qs", float("nan")),
                       "vol_err": r.get("vol_err", float("nan")), "err_all_states": r.get("err_all", float("nan")),
                       "dt_s": r.get("dt", float("nan")), "note": note}
                rows.append(row)
                print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    csv_rows = [{k: (v.replace(",", ";") if isinstance(v, str) else v) for k, v in r.items() if k != "ref_err_str"}
                for r in rows]
    write_csv(out / "dynamic_cases.csv", csv_rows)
    write_markdown(out / "dynamic_cases.md", rows, {
        "case": ("case", "{}"), "method": ("method", "{}"), "h (mm)": ("h_mm", "{:g}"), "dofs": ("dofs", "{}"),
        "solve (s)": ("solve_s", "{:.2f}"), "total (s)": ("total_s", "{:.2f}"), "steps": ("steps", "{}"),
        "Newton its": ("newton_its", "{}"), "cut-backs": ("cutbacks", "{}"),
        "reference error": ("ref_err_str", "{}"), "note": ("note", "{}")})
    with open(out / "dynamic_cases.md", "a") as f:
        f.write(f"\nReference errors: balloon, max |p/p_exact - 1| at lam = 1.10, 1.15, ..., 2.00, p_exact = 2 mu H/R "
                f"(1/lam - 1/lam^7) (pressure maximum at lam = 7^(1/6) = 1.383); capstan, T2/T1 at the end against "
                f"exp(mu theta) = {math.exp(0.3 * math.pi / 2):.6f}. Medians of {args.repeats} runs in fresh processes, "
                f"JIT cache warm, 1 rank.\n")
    print(f"wrote {out / 'dynamic_cases.csv'}, {out / 'dynamic_cases.md'}")


if __name__ == "__main__":
    main()
