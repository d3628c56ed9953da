"""Scene ``inflation``: a clamped circular Ogden diaphragm inflated by pressure.

A flat disc of reference radius R and thickness H, incompressible two-term
Ogden (docs/design.md section 3.3, Sun et al. 2021 Table 2), clamped at its rim, loaded by a
follower pressure ramped to ``pressure``. The apex height is compared in the
tests with the axisymmetric membrane equations solved by shooting
(``fenform.reference``).

Load path: p = pressure * t^3, t in (0, 1]. The apex of a flat membrane grows
as p^(1/3) (Hencky), so equal steps in t are roughly equal steps in
deflection and the linear predictor of the load stepper is accurate. The
unloaded flat disc has no out-of-plane stiffness (a singular tangent), so
Newton starts the first step from a paraboloidal cap whose height follows
Hencky's small-deflection estimate.
"""

from __future__ import annotations

import time

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, meshing, plot, post
from ..config import ConfigError, Param
from ..kinematics import Sheet
from ..materials import Ogden
from ..solvers import LoadStepper, NonlinearProblem

#: Linear solver choices: a direct solve, or GMRES + BoomerAMG (inexact Newton).
LINEAR_SOLVERS = {
    "lu": {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
    "amg": {"ksp_type": "gmres", "ksp_rtol": 1e-4, "pc_type": "hypre", "pc_hypre_type": "boomeramg"},
}


class Inflation:
    name = "inflation"
    description = "clamped circular Ogden membrane inflated by a follower pressure"
    params = [
        Param("radius", 50.0, "mm", "reference radius of the disc", min=0.0, min_inclusive=False),
        Param("thickness", 1.0, "mm", "reference thickness", min=0.0, min_inclusive=False),
        Param("h", 2.0, "mm", "mesh size", min=0.0, min_inclusive=False),
        Param("degree", 1, "", "polynomial degree of the displacement", kind="int", choices=(1, 2)),
        Param("pressure", 0.004, "MPa", "final pressure", min=0.0, min_inclusive=False, max=0.1),
        Param("mu", (0.150904, 0.000813392), "MPa", "Ogden moduli mu_i (Abaqus convention)", kind="floats"),
        Param("alpha", (3.0918, 0.81451), "", "Ogden exponents alpha_i", kind="floats"),
        Param("first_step", 0.5, "", "first step of the load parameter t (p = pressure t^3)",
              min=0.0, min_inclusive=False, max=1.0),
        Param("max_step", 1.0, "", "largest step of t", min=0.0, min_inclusive=False, max=1.0),
        Param("linear_solver", "amg", "", "lu (MUMPS) or amg (GMRES + BoomerAMG)", kind="str",
              choices=tuple(LINEAR_SOLVERS)),
        Param("rtol", 1e-9, "", "Newton relative residual tolerance", min=0.0, min_inclusive=False, max=1e-2),
        Param("pictures", True, "", "write PNG pictures", kind="bool"),
        Param("fields", True, "", "write XDMF fields at every converged step", kind="bool"),
    ]

    @staticmethod
    def check(v: dict):
        if v["h"] >= v["radius"] / 2:
            raise ConfigError(f"parameter 'h': mesh size {v['h']} mm must be below half the radius {v['radius']} mm")
        try:
            Ogden(mu=v["mu"], alpha=v["alpha"], thickness=v["thickness"])
        except ValueError as err:
            raise ConfigError(f"Ogden material: {err}") from err

    @staticmethod
    def run(v: dict, out):
        comm = out.comm
        R, H, pmax = v["radius"], v["thickness"], v["pressure"]
        with out.stage("mesh"):
            md = meshing.disk(R, v["h"], comm)
        mesh = md.mesh
        material = Ogden(mu=v["mu"], alpha=v["alpha"], thickness=H)
        sheet = Sheet(mesh, degree=v["degree"])
        p = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
        vtest = ufl.TestFunction(sheet.V)
        residual = ufl.derivative(material.energy(sheet) * sheet.dx, sheet.u, vtest) \
            - sheet.pressure_virtual_work(p, vtest)

        mesh.topology.create_connectivity(1, 2)
        rim = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        bc = sheet.clamp(rim)
        dofs = compat.num_global_dofs(sheet.V)
        out.summary.update(scene="inflation", parameters=v, h=v["h"], dofs=dofs,
                           cells=mesh.topology.index_map(2).size_global, steps=[])

        with out.stage("compile"):
            options = {**LINEAR_SOLVERS[v["linear_solver"]], "snes_rtol": v["rtol"], "snes_atol": 1e-12,
                       "snes_max_it": 15}
            problem = NonlinearProblem(residual, sheet.u, [bc], prefix="inflation_", options=options,
                                       check=sheet.degeneracy_check())
            stretch_expr = post.max_principal_stretch(sheet.C())
        out.write_summary()

        def load(t):
            return pmax * t**3

        def set_load(t):
            p.value = load(t)

        # Hencky's small-deflection apex w0 ~ 0.65 R (p R / (E H))^(1/3), E = 3 mu0 (incompressible)
        w0 = 0.65 * R * (load(v["first_step"]) * R / (3.0 * material.mu0 * H)) ** (1.0 / 3.0)
        sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], w0 * (1.0 - (x[0]**2 + x[1]**2) / R**2)]))

        if v["fields"]:  # output fields and their compiled interpolation, made once
            u_out = post.nodal(sheet.u, mesh, (3,), name="displacement")
            stretch_out = post.nodal(stretch_expr, mesh, name="max_stretch")
            stretch_interp = compat.expression(stretch_expr, stretch_out.function_space)
        apex_point = np.array([[0.0, 0.0, 0.0]])

        def on_step(t, its):
            apex = float(post.point_values(sheet.u, apex_point)[0, 2])
            rec = stepper.history[-1]
            out.summary["steps"].append({"t": t, "pressure_MPa": load(t), "apex_mm": apex,
                                         "newton_iterations": its, "cutbacks": rec.cutbacks,
                                         "wall_time_s": rec.wall_time})
            if v["fields"]:
                u_out.interpolate(sheet.u)
                stretch_out.interpolate(stretch_interp)
                out.write_fields("inflation", [u_out, stretch_out], load(t))
            out.write_summary()

        stepper = LoadStepper(problem, set_load, dt0=v["first_step"], dt_max=v["max_step"],
                              describe=lambda t: f"p = {load(t):.6g} MPa (t = {t:.4g})")
        with out.stage("solve"):
            t0 = time.perf_counter()
            stepper.run(on_step, converged_start=np.zeros_like(sheet.u.x.array))
            solve_time = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        out.summary["newton_iterations"] = sum(r.newton_iterations for r in stepper.history)
        out.summary["load_steps"] = len(stepper.history)
        out.summary["solve_time_s"] = solve_time

        if v["pictures"]:
            with out.stage("pictures"):
                stretch_cells = post.cellwise(stretch_expr, mesh, "max_stretch")
                plot.surface(out.path("inflation_stretch.png"), sheet.u, stretch_cells, "largest principal stretch",
                             title=f"Ogden membrane at p = {pmax:g} MPa, apex {out.summary['steps'][-1]['apex_mm']:.3f} mm")
        problem.destroy()
        return out.summary
