"""Volume control: a sheet under a uniform follower pressure whose enclosed volume is prescribed.

Under pressure control a closed (or clamped) sheet that softens, such as the
neo-Hookean balloon at its pressure maximum, reaches a limit point where the
tangent K - p d2V is singular and Newton cannot pass. Prescribing the volume
instead makes the pressure an unknown (a Lagrange multiplier):

    Pi(u) - p (V(u) - V_target)  stationary  <=>
    G(u, p) = R(u; v) - p dV(u; v) = 0,      g(u) = V(u) - V_target = 0,

with R = dPi/du the internal virtual work and V the enclosed volume
(``Sheet.enclosed_volume``). Since the pressure load is the derivative of
p V, the extended system is the gradient of a potential and its Jacobian is
symmetric (bordered):

    [ K - p d2V   -b ] [du]     [ G ]
    [   -b^T       0 ] [dp] = - [-g ],      b = dV (a vector).

dolfinx 0.5 has no "Real" element, so the border is eliminated per Newton
iteration (the bordering algorithm): with K_eff = K - p d2V factorised once,

    K_eff w1 = -G,   K_eff w2 = b,   dp = -(g + b.w1) / (b.w2),   du = w1 + dp w2.

Only distributed vectors and global dot products are involved, so nothing
is owned by one rank. K_eff itself is singular exactly at a pressure limit
point (that is the point); the bordered system is not, and the two
solutions combine to a finite du. A step landing within round-off of the
singular point would lose digits; a continuation step never does in
practice.

``VolumeControl.ramp`` steps V_target through a list of volumes with a secant
predictor on (u, p) and cut-back on failure; ``VolumeControl.ramp_to_pressure``
steps it adaptively until the pressure reaches a target.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.mesh
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat
from .solvers import SolverError, parallel_lu

log = logging.getLogger("fenform")

#: Linear solver of K_eff: a direct LU (indefinite beyond a limit point: no Cholesky).
DEFAULT_KSP_OPTIONS = {
    "ksp_type": "preonly",
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
}


def point_constraints(sheet, constraints, tol: float = 1e-8):
    """Dirichlet conditions u_i = 0 at mesh vertices: ``constraints`` is a list of
    ``(point, components)``, e.g. ``((R, 0, 0), (1, 2))`` fixes u_y, u_z at (R, 0, 0).

    Each point must be a mesh vertex (within ``tol``); raises ValueError otherwise.
    Used to remove the rigid-body modes of a closed sheet (six components at
    suitable points, compatible with the expected deformation).
    """
    mesh = sheet.mesh
    comm = mesh.comm
    gdim = mesh.geometry.dim
    bcs = []
    mesh.topology.create_connectivity(0, mesh.topology.dim)
    for point, comps in constraints:
        p = np.zeros(3)
        p[:len(point)] = point

        def near(x, p=p):
            return np.linalg.norm(x[:gdim].T - p[:gdim], axis=1) < tol

        verts = dolfinx.mesh.locate_entities(mesh, 0, near)
        if comm.allreduce(len(verts), op=MPI.SUM) == 0:
            raise ValueError(f"no mesh vertex at {tuple(point)} (tolerance {tol:g})")
        for c in comps:
            Vc = sheet.V.sub(int(c))
            dofs = dolfinx.fem.locate_dofs_topological(Vc, 0, verts)
            bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), dofs, Vc))
    return bcs


@dataclass
class VolumeStep:
    volume: float
    pressure: float
    newton_iterations: int
    wall_time: float
    cutbacks: int


class VolumeControl:
    """Equilibrium of a sheet under a uniform follower pressure p at prescribed enclosed volume.

    Parameters
    ----------
    sheet: a ``Sheet`` (closed surface, or with a clamped boundary).
    energy_form: the stored energy: a UFL form Pi (e.g. ``W * sheet.dx``), or a
        density W per reference area (integrated with ``sheet.dx``).
    bcs: Dirichlet conditions (homogeneous ones are the usual case; for a
        closed sheet they must remove the rigid-body modes, see ``point_constraints``).
    x0: the apex point of the volume cones (``Sheet.enclosed_volume``);
        irrelevant for a closed sheet, the plane point for a clamped planar rim.
    prefix: PETSc options prefix of the linear solver (options pushed only while read).
    rtol, atol: convergence when |G| <= rtol |p b| + atol (forces, N) and
        |V - V_target| <= rtol V_target + atol (mm^3).
    max_it: Newton iterations per solve.
    check: optional ``check(u) -> str | None`` on each converged state (e.g.
        ``sheet.degeneracy_check()``); a message is raised as SolverError.
    residual_terms: optional UFL form(s) in the test function ``v`` of ``sheet.V``
        (``ufl.TestFunction(sheet.V)``) added to G, e.g. ``PenaltyContact.residual(v)``;
        their tangent is ``ufl.derivative`` of them (not necessarily symmetric).
    update: optional ``update(u)`` called at every Newton iterate before assembly
        (e.g. ``PenaltyContact.update``, which refreshes the gap and normal).
    line_search: backtracking (default on) on the merit phi = sqrt(|G|^2 + (s g)^2),
        g = V - V_target, s = |b| / |b . K_eff^-1 b| from the first Newton iteration (the
        force that the pressure change curing a volume error g would bring): a
        Newton step (du, dp) that does not reduce phi (or makes it NaN) is halved, up to
        ``max_halvings`` times; the last, shortest, step is kept if none reduces it. One
        assembly per halving; a full step that reduces phi costs nothing extra. The
        forming scene's volume steps diverged (|G| 1e-2 -> 1e7) without it.
    """

    def __init__(self, sheet, energy_form, bcs=None, x0=(0.0, 0.0, 0.0), prefix: str = "volume_",
                 options: dict | None = None, rtol: float = 1e-9, atol: float = 1e-11, max_it: int = 25,
                 check: Callable | None = None, jit_options: dict | None = None, residual_terms=None,
                 update: Callable | None = None, line_search: bool = True, max_halvings: int = 6):
        if not prefix or not prefix.endswith("_"):
            raise ValueError(f"prefix must be a non-empty string ending in '_', got {prefix!r}")
        self.sheet = sheet
        self.u = sheet.u
        self.bcs = list(bcs) if bcs is not None else []
        self.comm = sheet.mesh.comm
        self.rtol, self.atol, self.max_it = float(rtol), float(atol), int(max_it)
        self.check = check
        self.prefix = prefix
        if not (isinstance(max_halvings, (int, np.integer)) and max_halvings >= 0):
            raise ValueError(f"max_halvings must be a non-negative integer, got {max_halvings!r}")
        self.line_search, self.max_halvings = bool(line_search), int(max_halvings)
        self.halvings = 0  # line-search halvings over all solves
        V = sheet.V
        u = self.u
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        Pi = energy_form if isinstance(energy_form, ufl.Form) else energy_form * sheet.dx
        self.p = dolfinx.fem.Constant(sheet.mesh, PETSc.ScalarType(0.0))
        vol = sheet.enclosed_volume(x0)
        dV = ufl.derivative(vol, u, v)
        G = ufl.derivative(Pi, u, v) - self.p * dV
        J = ufl.derivative(G, u, du)
        self.update = update
        # extra terms are compiled as forms of their own: FFCx 0.5 evaluates the spatial
        # coordinate of dV wrongly when one kernel also holds an integral with another
        # quadrature rule (the vertex rule of PenaltyContact), so they are not summed into G
        self.extra_forms = []
        if residual_terms is not None:
            terms = residual_terms if isinstance(residual_terms, (list, tuple)) else [residual_terms]
            for term in terms:
                if not isinstance(term, ufl.Form) or len(term.arguments()) != 1:
                    raise ValueError("VolumeControl: residual_terms must be linear forms in a test function "
                                     f"of sheet.V (e.g. contact.residual(v)), got {term!r}")
                term = ufl.replace(term, {term.arguments()[0]: v})
                self.extra_forms.append((compat.form(term, jit_options),
                                         compat.form(ufl.derivative(term, u, du), jit_options)))
        self.V_form = compat.form(vol, jit_options)
        self.Pi_form = compat.form(Pi, jit_options)
        self.dV_form = compat.form(dV, jit_options)
        self.G_form = compat.form(G, jit_options)
        self.J_form = compat.form(J, jit_options)
        self.A = compat.create_matrix(self.J_form)
        self.G = compat.create_vector(self.G_form)
        self.b = compat.create_vector(self.dV_form)
        self.w1, self.w2 = self.G.duplicate(), self.G.duplicate()
        self.x = compat.petsc_vec(u).copy()
        self.ksp = PETSc.KSP().create(self.comm)
        self.ksp.setOperators(self.A)
        self.ksp.setOptionsPrefix(prefix)
        self.options = parallel_lu({**DEFAULT_KSP_OPTIONS, **(options or {})}, self.comm)
        self._with_options(self.ksp.setFromOptions)
        self.V0 = self.volume()
        self.history: list[VolumeStep] = []
        self.total_iterations = 0

    # -- helpers -------------------------------------------------------------------------
    def _with_options(self, fn):
        opts = PETSc.Options()
        for k, val in self.options.items():
            opts[self.prefix + k] = val
        try:
            return fn()
        finally:
            for k in self.options:
                opts.delValue(self.prefix + k)

    def _assemble_scalar(self, f) -> float:
        return self.comm.allreduce(dolfinx.fem.assemble_scalar(f), op=MPI.SUM)

    def volume(self) -> float:
        """Enclosed volume V(u) at the current u (mm^3)."""
        return self._assemble_scalar(self.V_form)

    def energy(self) -> float:
        return self._assemble_scalar(self.Pi_form)

    @property
    def pressure(self) -> float:
        return float(self.p.value)

    def _assemble_vectors(self):
        x = compat.petsc_vec(self.u)
        for vec, form in ((self.G, self.G_form), (self.b, self.dV_form)):
            with vec.localForm() as loc:
                loc.set(0.0)
            dolfinx.fem.petsc.assemble_vector(vec, form)
            if vec is self.G:
                for F_extra, _ in self.extra_forms:
                    dolfinx.fem.petsc.assemble_vector(vec, F_extra)
                dolfinx.fem.petsc.apply_lifting(vec, [self.J_form], [self.bcs], [x], -1.0)
            vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(self.G, self.bcs, x, -1.0)  # positional: scale (0.5) = alpha (0.9)
        dolfinx.fem.petsc.set_bc(self.b, self.bcs, None, 0.0)  # no pressure work on fixed dofs

    def _assemble_matrix(self):
        self.A.zeroEntries()
        for _, J_extra in self.extra_forms:  # added first: the main form's Dirichlet diagonal (set
            dolfinx.fem.petsc.assemble_matrix(self.A, J_extra, bcs=self.bcs)  # by insertion) ends at 1
            self.A.assemble(PETSc.Mat.AssemblyType.FLUSH)
        dolfinx.fem.petsc.assemble_matrix(self.A, self.J_form, bcs=self.bcs)
        self.A.assemble()

    def _linear_solve(self, rhs, sol, what):
        self._with_options(lambda: self.ksp.solve(rhs, sol))
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise SolverError(f"volume control: linear solve ({what}) failed, KSP reason {reason}")

    def _evaluate(self, V_target):
        """Refresh (``update``) and assemble G and b at the current (u, p): (|G|, V - V_target)."""
        if self.update is not None:
            self.update(self.u)
        self._assemble_vectors()
        return self.G.norm(), self.volume() - V_target

    # -- solve ---------------------------------------------------------------------------
    def solve(self, V_target: float, p_guess: float | None = None) -> tuple[float, int]:
        """Equilibrium at enclosed volume ``V_target`` from the current u (and p_guess,
        default the current pressure). Returns (p, Newton iterations); raises SolverError,
        with u and p left at the last iterate."""
        V_target = float(V_target)
        if not np.isfinite(V_target):
            raise ValueError(f"V_target must be a finite volume (mm^3), got {V_target!r}")
        if p_guess is not None:
            self.p.value = float(p_guess)
        u = self.u
        xu = compat.petsc_vec(u)
        vtol = self.rtol * abs(V_target) + self.atol
        step = None  # the last Newton step (du as a PETSc Vec, dp), where it started, its residuals there
        scale = None  # s of the merit, from the first iteration

        def merit(rG, g):
            return float(np.hypot(rG, scale * g))

        def converged(it, rG, g):
            return it > 0 and rG <= self.rtol * abs(self.pressure) * self.b.norm() + self.atol and abs(g) <= vtol
        try:
            for it in range(self.max_it + 1):
                rG, g = self._evaluate(V_target)
                if self.line_search and step is not None and not converged(it, rG, g):
                    du, dp, x_prev, p_prev, rG_prev, g_prev = step
                    phi_prev = merit(rG_prev, g_prev)
                    alpha = 1.0
                    for k in range(self.max_halvings + 1):
                        if np.isfinite(rG) and np.isfinite(g) and merit(rG, g) < phi_prev:
                            break
                        if k == self.max_halvings:
                            log.debug("    %sline search: no step down to x %.3g reduced the merit (%.3e); "
                                      "keeping that one", self.prefix, alpha, phi_prev)
                            break
                        alpha *= 0.5
                        self.halvings += 1
                        xu.waxpy(alpha, du, x_prev)  # x = x_prev + alpha du
                        xu.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
                        self.p.value = p_prev + alpha * dp
                        rG, g = self._evaluate(V_target)
                        log.debug("    %sline search: step x %.4g, merit %.3e (before the step %.3e)",
                                  self.prefix, alpha, merit(rG, g), phi_prev)
                fscale = abs(self.pressure) * self.b.norm()
                log.debug("    %sNewton %d: |G| = %.3e (|p b| = %.3e), V - V_target = %.3e, p = %.6g",
                          self.prefix, it, rG, fscale, g, self.pressure)
                if not (np.isfinite(rG) and np.isfinite(g)):
                    raise SolverError(f"volume control at V = {V_target:.6g}: the residual became NaN or "
                                      f"infinite at Newton iteration {it}")
                if converged(it, rG, g):
                    break
                if it == self.max_it:
                    raise SolverError(
                        f"volume control at V = {V_target:.6g}: Newton did not converge in {self.max_it} "
                        f"iterations (|G| = {rG:.3e} vs {self.rtol * fscale + self.atol:.3e}, "
                        f"|V - V_target| = {abs(g):.3e} vs {vtol:.3e}, p = {self.pressure:.6g})")
                self._assemble_matrix()
                self.G.scale(-1.0)
                self._linear_solve(self.G, self.w1, "K_eff w1 = -G")
                self._linear_solve(self.b, self.w2, "K_eff w2 = dV")
                bw2 = self.b.dot(self.w2)
                if not np.isfinite(bw2) or bw2 == 0.0:
                    raise SolverError(f"volume control at V = {V_target:.6g}: the bordered system is singular "
                                      f"(dV . K_eff^-1 dV = {bw2!r}) at Newton iteration {it}")
                dp = -(g + self.b.dot(self.w1)) / bw2
                if scale is None:
                    scale = self.b.norm() / abs(bw2)
                if self.line_search:
                    du = self.w1.copy()
                    du.axpy(dp, self.w2)
                    if step is not None:
                        step[0].destroy()
                        step[2].destroy()
                    step = (du, dp, xu.copy(), self.pressure, rG, g)
                xu.axpy(1.0, self.w1)
                xu.axpy(dp, self.w2)
                xu.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
                self.p.value = self.pressure + dp
        finally:
            if step is not None:
                step[0].destroy()
                step[2].destroy()
        its = it
        self.total_iterations += its
        if not self.comm.allreduce(bool(np.all(np.isfinite(u.x.array))), op=MPI.LAND):
            raise SolverError(f"volume control at V = {V_target:.6g}: the solution contains NaN or inf")
        if self.check is not None:
            msg = self.check(u)
            if msg:
                raise SolverError(f"volume control at V = {V_target:.6g}: {msg}")
        return self.pressure, its

    def ramp(self, volumes: Iterable[float], on_step: Callable[[float, float, int], None] | None = None,
             max_cutbacks: int = 6) -> list[VolumeStep]:
        """Step V_target through ``volumes`` from the current (converged) state.

        The predictor extrapolates (u, p) linearly in V from the last two converged
        states (secant; with one state, the current one). A failed step is retried
        from the last converged state with half the volume increment, up to
        ``max_cutbacks`` halvings; the intermediate states are converged steps too
        (but ``on_step(V, p, its)`` is called for the requested volumes only).
        Raises SolverError naming the volume; every earlier step has been reported.
        """
        u = self.u
        states = [(self.volume(), u.x.array.copy(), self.pressure)]
        for V_req in volumes:
            V_req = float(V_req)
            cut = 0
            while True:
                Va = states[-1][0]
                V_try = V_req if cut == 0 else Va + (V_req - Va) / 2 ** cut
                try:
                    p, its, wall = self._step_from(states, V_try)
                except SolverError as err:
                    cut += 1
                    if cut > max_cutbacks:
                        raise SolverError(f"volume ramp failed at V = {V_req:.6g} (last converged: "
                                          f"V = {states[-1][0]:.6g}, p = {states[-1][2]:.6g}, after "
                                          f"{max_cutbacks} cut-backs): {err}") from err
                    log.info("  volume step to %.6g failed (%s); cutting back", V_try, err)
                    continue
                states = (states + [(V_try, u.x.array.copy(), p)])[-2:]
                self.history.append(VolumeStep(V_try, p, its, wall, cut))
                log.info("volume step %d: V = %.6g, p = %.6g, %d Newton iterations, %.2f s",
                         len(self.history), V_try, p, its, wall)
                if V_try == V_req:
                    break
                cut = max(cut - 1, 0)  # intermediate state reached: try the rest in a larger step
            if on_step is not None:
                on_step(V_req, self.pressure, its)
        return self.history

    def ramp_to_pressure(self, p_target: float, step: float,
                         on_step: Callable[[float, float, int, int, float], None] | None = None,
                         max_cutbacks: int = 8, easy_iterations: int = 20) -> float:
        """Step the enclosed volume from the current (converged) state until the pressure reaches
        ``p_target`` (from the side it starts on); returns the pressure reached.

        The first volume increment is ``step`` (signed) x max(|V|, 1); it grows x1.5 after a
        step of at most ``easy_iterations`` Newton iterations and is halved on failure
        (SolverError after ``max_cutbacks`` halvings in a row). The predictor is the secant
        of ``ramp``; where the secant puts p_target within the step, the step is shortened
        to land on it. ``on_step(V, p, its, cutbacks, wall)`` after every converged step.
        """
        u = self.u
        side = np.sign(p_target - self.pressure)
        dV = step * max(abs(self.volume()), 1.0)
        states = [(self.volume(), u.x.array.copy(), self.pressure)]
        cut = 0
        while side * (p_target - self.pressure) > 1e-9 * abs(p_target):
            Vb, _, pb = states[-1]
            V_try = Vb + dV
            if len(states) >= 2:
                Va, _, pa = states[-2]
                if pb != pa:  # aim at p_target if the secant says it lies within this step
                    V_hit = Vb + (p_target - pb) * (Vb - Va) / (pb - pa)
                    if (V_hit - Vb) * dV > 0 and abs(V_hit - Vb) < abs(dV):
                        V_try = V_hit
            try:
                p, its, wall = self._step_from(states, V_try)
            except SolverError as err:
                cut += 1
                dV *= 0.5
                if cut > max_cutbacks or abs(dV) < 1e-7 * max(abs(Vb), 1.0):
                    raise SolverError(f"volume control failed at V = {V_try:.6g} mm^3 (last converged: "
                                      f"p = {pb:.5g} MPa): {err}") from err
                log.info("  volume step to %.6g failed (%s); halving", V_try, err)
                continue
            states = (states + [(V_try, u.x.array.copy(), p)])[-2:]
            self.history.append(VolumeStep(V_try, p, its, wall, cut))
            if on_step is not None:
                on_step(V_try, p, its, cut, wall)
            cut = 0
            if its <= easy_iterations:
                dV *= 1.5
        return self.pressure

    def _step_from(self, states, V_try) -> tuple[float, int, float]:
        """One volume step to ``V_try`` from the secant prediction of the converged ``states``:
        (pressure, Newton iterations, wall time). On failure u and p are put back at the last
        converged state and the SolverError is raised again."""
        start = time.perf_counter()
        try:
            p, its = self.solve(V_try, self._predict(states, V_try))
        except SolverError:
            self.u.x.array[:] = states[-1][1]
            self.p.value = states[-1][2]
            raise
        return p, its, time.perf_counter() - start

    def _predict(self, states, V_try) -> float:
        """Put the secant prediction of u at ``V_try`` (from the last two converged states
        (V, u, p); with one, that state) into u; return the predicted pressure."""
        if len(states) >= 2:
            (V1, u1, p1), (V2, u2, p2) = states[-2:]
            s = (V_try - V2) / (V2 - V1)
            self.u.x.array[:] = u2 + s * (u2 - u1)
            return p2 + s * (p2 - p1)
        self.u.x.array[:] = states[-1][1]
        return states[-1][2]

    def destroy(self):
        for obj in (self.ksp, self.A, self.G, self.b, self.w1, self.w2, self.x):
            obj.destroy()
