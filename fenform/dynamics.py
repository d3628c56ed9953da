"""Implicit dynamics: generalized-alpha time integration as a transformation of the residual.

A quasi-static problem is a residual R(u; v) = 0 (internal forces minus loads,
written on ``sheet.u``). Its dynamic counterpart is

    M a_{n+1-alpha_m} + C v_{n+1-alpha_f} + R(u_{n+1-alpha_f}; v) = 0,

with Newmark's updates for a_{n+1}, v_{n+1} in terms of u_{n+1} and the
generalized-alpha weights of J. Chung, G. M. Hulbert, J. Appl. Mech. 60
(1993) 371, chosen from the high-frequency spectral radius rho_inf:

    alpha_m = (2 rho_inf - 1)/(rho_inf + 1), alpha_f = rho_inf/(rho_inf + 1),
    gamma = 1/2 - alpha_m + alpha_f, beta = (1 - alpha_m + alpha_f)^2 / 4.

rho_inf = 1 is the trapezoidal rule (no numerical dissipation); rho_inf < 1
damps the high modes while keeping second order. The same residual serves the
quasi-static driver and this one: ``ufl.replace`` evaluates it at
u_{n+1-alpha_f}, so no physics is written twice. Rayleigh damping
C = a_M M + a_K K uses the tangent of R in the direction of the velocity.

Explicit dynamics: central differences (``ExplicitDynamics``)
-------------------------------------------------------------
With a diagonal (lumped) mass M and mass-proportional damping C = a_M M,

    v_{n+1/2} = v_n + dt/2 a_n,   u_{n+1} = u_n + dt v_{n+1/2},
    a_{n+1} = (-M^-1 R(u_{n+1}) - a_M v_{n+1/2}) / (1 + a_M dt/2),
    v_{n+1} = v_{n+1/2} + dt/2 a_{n+1}

(the velocity form of the central-difference method; a_M v_{n+1} is taken
implicitly, which costs nothing with a diagonal M). One assembly of the
*same* residual vector R(u; v) per step, no solve. The method is stable for
dt < 2/omega_max, omega_max^2 the largest eigenvalue of M^-1 K.
``stable_time_step`` estimates it from the smallest element size and the
membrane's in-plane wave speed (plus the penalty contact stiffness),
``max_eigenvalue`` measures it on the assembled tangent by power iteration.
Mass scaling multiplies M by a factor f (dt_stable grows as sqrt f). An
energy balance (kinetic energy + work of the residual + dissipated energy =
initial kinetic energy) detects an unstable run; it and NaN raise
``SolverError`` naming the step and time.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable

import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat
from .solvers import NonlinearProblem, SolverError
from .kinematics import vertex_dx
from .stepping import StepController

log = logging.getLogger("fenform")


@dataclass(frozen=True)
class GeneralizedAlpha:
    """The generalized-alpha parameters for a spectral radius rho_inf in [0, 1]."""

    rho_inf: float = 1.0

    def __post_init__(self):
        if not (0.0 <= self.rho_inf <= 1.0):
            raise ValueError(f"rho_inf must lie in [0, 1], got {self.rho_inf!r}")

    @property
    def alpha_m(self) -> float:
        return (2 * self.rho_inf - 1) / (self.rho_inf + 1)

    @property
    def alpha_f(self) -> float:
        return self.rho_inf / (self.rho_inf + 1)

    @property
    def gamma(self) -> float:
        return 0.5 - self.alpha_m + self.alpha_f

    @property
    def beta(self) -> float:
        return 0.25 * (1 - self.alpha_m + self.alpha_f) ** 2


def mass_form(sheet, areal_density: float, a, v, lumped: bool = False):
    """int rho_A a.v dA (rho_A: mass per reference area, t/mm^2).

    ``areal_density``: a positive number, or a UFL expression (e.g. a layer's density times
    its thickness on a cell indicator; its positivity is the caller's), or a UFL matrix for
    an unknown of several fields (its components' densities on the diagonal: M a . v).
    ``lumped``: vertex quadrature, a diagonal (row-sum) mass for P1 sheets.
    """
    if lumped and sheet.degree != 1:
        raise ValueError("lumped mass needs a P1 sheet (vertex quadrature gives no mass to P2 mid-side nodes)")
    if isinstance(areal_density, (int, float)) and not areal_density > 0:
        raise ValueError(f"areal_density must be positive, got {areal_density!r}")
    dx = vertex_dx(sheet.mesh) if lumped else \
        ufl.dx(domain=sheet.mesh, metadata={"quadrature_degree": 2 * sheet.degree})
    if len(getattr(areal_density, "ufl_shape", ())) == 2:
        return ufl.dot(ufl.dot(areal_density, a), v) * dx
    return areal_density * ufl.dot(a, v) * dx


class Dynamic:
    """Generalized-alpha integration of ``residual`` (a form on ``sheet.u``, test function v).

    ``step(dt)`` advances one step (Newton on u_{n+1}); the state u, v, a at
    t_n is in ``sheet.u``, ``self.v``, ``self.a``. Set the initial velocity in
    ``self.v``; ``initial_acceleration()`` solves M a0 = -R(u0) for consistency.

    ``update(u)``: an optional refresh hook run at every Newton iterate (e.g.
    ``PenaltyContact.update``); it is called with ``sheet.u`` temporarily holding
    u_{n+1-alpha_f}, the point where the residual is evaluated. ``check``: as
    for ``NonlinearProblem``, and ``max_step`` (its bound on every Newton step);
    ``jacobian_terms(A, scale, bcs)``: entries added to the assembled tangent of ``residual``
    (``SelfContact.add_jacobian``), called with scale = 1 - alpha_f; ``reuse_lu``: the old LU
    factors precondition GMRES while it converges within that many iterations
    (``NonlinearProblem``); ``step_limiter(du, scale)``: shortens Newton updates
    (``NonlinearProblem``; called with scale = 1 - alpha_f: the contacts are evaluated at
    u_{n+1-alpha_f}); ``stagnation`` = k: from the k-th Newton iteration on, a solve whose |F| is above
    its smallest of three or more iterations back stops (``NonlinearProblem``), and the step is
    cut back.

    ``predictor``: the first Newton iterate of a step, ``"acceleration"`` (constant
    acceleration, u_n + dt v_n + dt^2/2 a_n: exact for smooth motion), ``"velocity"``
    (u_n + dt v_n) or ``"displacement"`` (u_n). With contact the acceleration jumps where a
    node lands and the constant-acceleration guess throws it deep into the tool (the forming
    scene's first residual rose to 7e6 N); the constant-velocity guess does not extrapolate the
    jump, but still carries a landing node's speed into the tool (|R| ~ 100-260 N at the start
    of the forming scene's steps, on the nodes just landed). Where inertia is small against
    the stiffness (the forming scene: a mass-damped, nearly quasi-static stack) u_n is the
    better start: its residual is the load increment's.
    """

    PREDICTORS = ("acceleration", "velocity", "displacement")

    def __init__(self, sheet, residual, v_test, bcs, areal_density: float, dt: float, rho_inf: float = 1.0,
                 lumped: bool = False, rayleigh: tuple[float, float] = (0.0, 0.0), prefix: str = "dynamic_",
                 options: dict | None = None, update=None, check=None, max_step: float | None = None,
                 predictor: str = "acceleration", jacobian_terms=None, reuse_lu: int = 0, step_limiter=None,
                 stagnation: int | None = None):
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        if predictor not in self.PREDICTORS:
            raise ValueError(f"predictor must be one of {self.PREDICTORS}, got {predictor!r}")
        if jacobian_terms is not None and rayleigh[1]:
            raise ValueError("jacobian_terms with stiffness-proportional damping (rayleigh[1]) is not supported")
        self.predictor = predictor
        self.sheet, self.scheme = sheet, GeneralizedAlpha(rho_inf)
        self.rho = areal_density
        V = sheet.V
        u = sheet.u
        self.u_n = dolfinx.fem.Function(V, name="u_n")
        self.v = dolfinx.fem.Function(V, name="velocity")
        self.a = dolfinx.fem.Function(V, name="acceleration")
        self.dt = dolfinx.fem.Constant(sheet.mesh, PETSc.ScalarType(dt))
        g = self.scheme
        am, af, gam, bet = g.alpha_m, g.alpha_f, g.gamma, g.beta
        dt_ = self.dt
        # Newmark: a_{n+1}, v_{n+1} as functions of the unknown u = u_{n+1}
        a_new = (u - self.u_n - dt_ * self.v) / (bet * dt_**2) - (1 / (2 * bet) - 1) * self.a
        v_new = self.v + dt_ * ((1 - gam) * self.a + gam * a_new)
        a_m = (1 - am) * a_new + am * self.a
        v_f = (1 - af) * v_new + af * self.v
        u_f = (1 - af) * u + af * self.u_n
        self._a_new, self._v_new = a_new, v_new
        R_f = ufl.replace(residual, {u: u_f})
        F = mass_form(sheet, areal_density, a_m, v_test, lumped) + R_f
        aM, aK = rayleigh
        if aM:
            F += aM * mass_form(sheet, areal_density, v_f, v_test, lumped)
        if aK:
            F += aK * ufl.replace(ufl.derivative(residual, u, v_f), {u: u_f})
        self._update_user = update
        self.problem = NonlinearProblem(F, u, bcs, prefix=prefix, options=options, check=check,
                                        update=self._update_at_alpha if update is not None else None,
                                        max_step=max_step, jacobian_terms=jacobian_terms, reuse_lu=reuse_lu,
                                        step_limiter=step_limiter, stagnation=stagnation)
        # terms added to the assembled tangent of R (e.g. ``SelfContact.add_jacobian``) enter
        # d R(u_{n+1-alpha_f}) / d u_{n+1} scaled by 1 - alpha_f
        self.problem.jacobian_scale = 1.0 - g.alpha_f
        self._residual, self._v_test, self._bcs, self._lumped = residual, v_test, bcs, lumped
        # nodal values of a_{n+1}, v_{n+1} after a step (Lagrange: exact at the nodes)
        self._a_expr, self._v_expr = compat.expression(a_new, V), compat.expression(v_new, V)
        self._a_tmp, self._v_tmp = dolfinx.fem.Function(V), dolfinx.fem.Function(V)
        self.time = 0.0
        self.last_resorts = 0
        self._kinetic_form = None

    def _update_at_alpha(self, u):
        """The refresh hook (e.g. ``PenaltyContact.update``) at u_{n+1-alpha_f}, where R is evaluated.

        The hook sees ``sheet.u`` holding u_{n+1-alpha_f} (so a contact gap linearised
        about it is exact where the residual needs it); the iterate u_{n+1} is restored after."""
        af = self.scheme.alpha_f
        if af == 0.0:
            self._update_user(u)
            return
        saved = u.x.array.copy()
        u.x.array[:] = (1 - af) * saved + af * self.u_n.x.array
        try:
            self._update_user(u)
        finally:
            u.x.array[:] = saved

    def initial_acceleration(self, homogeneous_bcs, prefix: str = "dynamic_init_"):
        """Solve M a0 = -R(u0) so that the start is in dynamic balance.

        ``homogeneous_bcs``: zero conditions on the dofs of the displacement's
        Dirichlet conditions (the acceleration vanishes where u is prescribed
        and constant in time)."""
        from .solvers import LinearSolver

        V = self.sheet.V
        a_trial = ufl.TrialFunction(V)
        M = mass_form(self.sheet, self.rho, a_trial, self._v_test, self._lumped)
        solver = LinearSolver(M, -self._residual, self.a, homogeneous_bcs, prefix=prefix)
        solver.solve()
        solver.destroy()

    def step(self, dt: float | None = None) -> int:
        """Advance one step; returns the Newton iterations. Raises SolverError."""
        if dt is not None:
            self.dt.value = dt
        u = self.sheet.u
        self.u_n.x.array[:] = u.x.array
        dtv = float(self.dt.value)
        if self.predictor != "displacement":
            u.x.array[:] += dtv * self.v.x.array
        if self.predictor == "acceleration":
            u.x.array[:] += 0.5 * dtv**2 * self.a.x.array
        its = self.problem.solve()
        self._a_tmp.interpolate(self._a_expr)  # both from the old a, v
        self._v_tmp.interpolate(self._v_expr)
        self.a.x.array[:] = self._a_tmp.x.array
        self.v.x.array[:] = self._v_tmp.x.array
        self.time += dtv
        return its

    def advance(self, dt: float, set_load: Callable[[float], None] | None = None, max_halvings: int = 4) -> tuple:
        """One step of ``dt``, retried as two half steps (recursively, ``max_halvings`` deep)
        from the last converged state if Newton fails. ``set_load(t)`` is called with the time
        t_{n+1-alpha_f} where the residual is evaluated. Returns (Newton iterations, cut-backs);
        raises SolverError naming the time if the smallest step fails too."""
        t0 = self.time
        if set_load is not None:
            set_load(t0 + (1 - self.scheme.alpha_f) * dt)
        try:
            return self.step(dt), 0
        except SolverError as err:
            self.sheet.u.x.array[:] = self.u_n.x.array
            if max_halvings <= 0:
                raise SolverError(f"generalized-alpha step from t = {t0:.6g} s (dt = {dt:.4g} s) failed: {err}") from err
        its1, c1 = self.advance(0.5 * dt, set_load, max_halvings - 1)
        its2, c2 = self.advance(0.5 * dt, set_load, max_halvings - 1)
        self.dt.value = dt
        return its1 + its2, 1 + c1 + c2

    def run(self, t_end: float, dt_max: float, set_load: Callable[[float], None] | None = None,
            on_step: Callable[[float, int, int, float], None] | None = None, dt_min: float | None = None,
            growth: float = 1.5, easy_iterations: int = 8, last_resort: bool = True,
            cooldown: int = 0) -> list[tuple]:
        """Step from ``self.time`` to ``t_end`` with an adaptive step: a step whose Newton fails is
        retried from the last state with half the step (down to ``dt_min``, default dt_max/64);
        after a step of at most ``easy_iterations`` Newton iterations the step grows by ``growth``
        (up to ``dt_max``; and see ``cooldown``). A failed step is not retried at the size that failed: with the
        fixed-step ``advance`` the forming scene spent half its Newton iterations on failures,
        each followed by another full step. ``set_load(t)`` as for ``advance``;
        ``on_step(t, newton_iterations, cutbacks, wall_time)`` after every step. ``last_resort``: a
        step that fails at the smallest size is tried once more with twice the Newton iterations
        (and no ``stagnation`` test) before the run gives up (counted in ``last_resorts``; the
        forming scene at h = 4 mm failed with |R| = 1.9e-4 N at the 15th and last iteration,
        quadratic, against atol 1e-6).
        ``cooldown``: besides the ``easy_iterations`` condition, the step grows only once the last
        ``cooldown`` steps (this one included) needed no cut-back (0: after every easy step; a
        step that had to be cut back was near the largest that converges, and grown at once it
        failed again). The step size and this count start afresh at every call.
        Returns the steps as (t, dt, Newton iterations, cut-backs, wall time); raises
        SolverError naming the time."""
        if not (dt_max > 0 and t_end > self.time):
            raise ValueError(f"run needs dt_max > 0 and t_end > the current time {self.time}, got "
                             f"dt_max = {dt_max!r}, t_end = {t_end!r}")
        dt_min = dt_max / 64 if dt_min is None else dt_min
        control = StepController(self.time, t_end, dt_max, dt_max, dt_min, growth, easy_iterations, cooldown)
        steps = []
        snes = self.problem.snes
        max_it, stagnation = snes.getTolerances()[3], self.problem.stagnation
        while not control.done:
            start, cutbacks, resort = time.perf_counter(), 0, False
            while True:
                h = control.next_step()
                if set_load is not None:
                    set_load(self.time + (1 - self.scheme.alpha_f) * h)
                if resort:  # twice the iterations, and no stagnation test
                    snes.setTolerances(max_it=2 * max_it)
                    self.problem.stagnation = None
                try:
                    its = self.step(h)
                    break
                except SolverError as err:
                    self.sheet.u.x.array[:] = self.u_n.x.array
                    cutbacks += 1
                    log.debug("step from t = %.6g s with dt = %.3g s cut back: %s", self.time, h, err)
                    if control.cut_back(h):
                        pass
                    elif last_resort and not resort:
                        resort = True  # the same step once more, with twice the iterations
                        self.last_resorts += 1
                    else:
                        raise SolverError(f"generalized-alpha step from t = {self.time:.6g} s failed with the "
                                          f"step down to {h:.3g} s (dt_min = {dt_min:.3g} s"
                                          f"{', and with twice the Newton iterations' if resort else ''}): "
                                          f"{err}") from err
                finally:
                    if resort:
                        snes.setTolerances(max_it=max_it)
                        self.problem.stagnation = stagnation
            wall = time.perf_counter() - start
            steps.append((self.time, h, its, cutbacks, wall))
            if on_step is not None:
                on_step(self.time, its, cutbacks, wall)
            control.accept(self.time, its, cutbacks)
        return steps

    def kinetic_energy_form(self):
        """1/2 int rho_A v . v dA (the mass form of the velocity, consistent: not lumped)."""
        return 0.5 * mass_form(self.sheet, self.rho, self.v, self.v)

    def current_kinetic_energy(self) -> float:
        """The kinetic energy of the current velocity (N mm = mJ), summed over the ranks (collective)."""
        if self._kinetic_form is None:
            self._kinetic_form = compat.form(self.kinetic_energy_form())
        comm = self.sheet.mesh.comm
        return comm.allreduce(dolfinx.fem.assemble_scalar(self._kinetic_form), op=MPI.SUM)


# ============================================================================ explicit dynamics

_ONES = (1.0, 1.0, 1.0)


def _assemble_into(f: dolfinx.fem.Function, form):
    """f <- the assembled vector of ``form`` (ghosts summed to the owners, then made consistent)."""
    vec = compat.petsc_vec(f)
    with vec.localForm() as loc:
        loc.set(0.0)
    dolfinx.fem.petsc.assemble_vector(vec, form)
    vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    return f


def _num_owned(V) -> int:
    return V.dofmap.index_map.size_local * V.dofmap.index_map_bs


def lumped_mass(sheet, areal_density: float, lumping: str = "rowsum") -> dolfinx.fem.Function:
    """The diagonal mass, one entry per dof (t), as a Function of ``sheet.V``.

    ``"rowsum"``: the row sums of the consistent mass, int rho_A phi_i dA (for P1
    the vertex-quadrature mass of ``mass_form(lumped=True)``). ``"hrz"``: the
    diagonal of the consistent mass scaled to the total mass (Hinton-Rock-
    Zienkiewicz; positive for P2 too, where the row sums of the vertices vanish).
    """
    if not areal_density > 0:
        raise ValueError(f"areal_density must be positive, got {areal_density!r}")
    V, mesh, p = sheet.V, sheet.mesh, sheet.degree
    v = ufl.TestFunction(V)
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 2 * p})
    m = dolfinx.fem.Function(V, name="lumped_mass")
    if lumping == "rowsum":
        _assemble_into(m, compat.form(areal_density * ufl.dot(ufl.as_vector(_ONES), v) * dx))
    elif lumping == "hrz":
        A = dolfinx.fem.petsc.assemble_matrix(compat.form(areal_density * ufl.dot(ufl.TrialFunction(V), v) * dx))
        A.assemble()
        vec = compat.petsc_vec(m)
        A.getDiagonal(vec)
        A.destroy()
        vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        total = mesh.comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(areal_density * dx)), op=MPI.SUM)
        diag_sum = mesh.comm.allreduce(float(np.sum(m.x.array[:_num_owned(V)])), op=MPI.SUM)
        m.x.array[:] *= 3.0 * total / diag_sum
    else:
        raise ValueError(f"lumping must be 'rowsum' or 'hrz', got {lumping!r}")
    lo = mesh.comm.allreduce(float(np.min(m.x.array[:_num_owned(V)], initial=np.inf)), op=MPI.MIN)
    if not lo > 0:
        raise ValueError(f"the {lumping} lumped mass has a non-positive entry ({lo:.3g}); "
                         f"use lumping='hrz' for P2 sheets")
    return m


def cell_sizes(mesh) -> np.ndarray:
    """Characteristic length of each owned cell (mm): the smallest altitude 2A/l_max of a
    triangle (for a quadrilateral A/l_max), from its vertices (straight cells)."""
    n = mesh.topology.index_map(mesh.topology.dim).size_local
    dm = compat.geometry_dofmap(mesh)[:n]
    x = mesh.geometry.x
    name = compat.cell_type_name(mesh)
    if name == "triangle":
        p0, p1, p2 = x[dm[:, 0]], x[dm[:, 1]], x[dm[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=1)
        lmax = np.max([np.linalg.norm(p1 - p0, axis=1), np.linalg.norm(p2 - p1, axis=1),
                       np.linalg.norm(p0 - p2, axis=1)], axis=0)
        return 2.0 * area / lmax
    if name == "quadrilateral":  # dolfinx ordering: 0-1-3-2 around the cell
        p0, p1, p2, p3 = (x[dm[:, i]] for i in range(4))
        area = 0.5 * np.linalg.norm(np.cross(p3 - p0, p2 - p1), axis=1)
        lmax = np.max([np.linalg.norm(a - b, axis=1) for a, b in ((p1, p0), (p3, p1), (p2, p3), (p0, p2))], axis=0)
        return area / lmax
    raise ValueError(f"cell_sizes: unsupported cell type {name!r}")


def membrane_modulus(material) -> float:
    """The largest small-strain in-plane wave modulus per unit reference area (N/mm):
    rho_A c_max^2 for plane waves about the unstressed state.

    ``Ogden``: incompressible plane stress, E = 3 mu0, nu = 1/2, P-wave modulus
    E/(1 - nu^2) = 4 mu0, times the thickness. ``FibreMembrane``: the largest
    eigenvalue of the acoustic tensor of its plane-stress stiffness over all
    directions, times the thickness. A number is taken as that modulus; a list
    (energies that add) gives the sum (an upper bound)."""
    from .materials import FibreMembrane, Ogden

    if isinstance(material, (list, tuple)):
        return float(sum(membrane_modulus(m) for m in material))
    if isinstance(material, Ogden):
        return 4.0 * material.mu0 * material.thickness
    if isinstance(material, FibreMembrane):
        Q11, Q12, Q22, Q66 = material.stiffness()
        th = np.linspace(0.0, np.pi, 721)
        c, s = np.cos(th), np.sin(th)
        a11, a22, a12 = Q11 * c**2 + Q66 * s**2, Q66 * c**2 + Q22 * s**2, (Q12 + Q66) * c * s
        lam = 0.5 * (a11 + a22) + np.sqrt(0.25 * (a11 - a22) ** 2 + a12**2)
        return float(lam.max()) * material.thickness
    try:
        value = float(material)
    except (TypeError, ValueError):
        raise TypeError(f"membrane_modulus: need an Ogden, a FibreMembrane, a list of them or a number "
                        f"(N/mm), got {material!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"membrane modulus must be positive (N/mm), got {material!r}")
    return value


def stable_time_step(mesh, stiffness, areal_density: float, contact_stiffness: float = 0.0,
                     safety: float = 0.9, mass_scaling: float = 1.0, h_min: float | None = None) -> float:
    """Estimate of the central-difference stable time step (s) from element sizes and wave speeds.

    c = sqrt(E_eff / (f rho_A)) with E_eff = ``membrane_modulus(stiffness)`` (N/mm), rho_A
    the areal density (t/mm^2) and f the mass-scaling factor; omega_mem = 2 c / h_min
    (h_min: smallest ``cell_sizes``, mm); a penalty contact of stiffness k (N/mm^3) on
    the lumped mass adds omega_c^2 = k / (f rho_A). Returns

        safety * 2 / sqrt(omega_mem^2 + omega_c^2)   (= safety * h_min / c without contact).

    ``mesh`` may be a Sheet (its mesh is used)."""
    mesh = getattr(mesh, "mesh", mesh)
    for name, val in (("areal_density", areal_density), ("safety", safety), ("mass_scaling", mass_scaling)):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive number, got {val!r}")
    if not (math.isfinite(contact_stiffness) and contact_stiffness >= 0):
        raise ValueError(f"contact_stiffness must be >= 0 (N/mm^3), got {contact_stiffness!r}")
    if h_min is None:
        local = cell_sizes(mesh)
        h_min = mesh.comm.allreduce(float(local.min()) if len(local) else np.inf, op=MPI.MIN)
    rho = areal_density * mass_scaling
    c2 = membrane_modulus(stiffness) / rho
    omega2 = 4.0 * c2 / h_min**2 + contact_stiffness / rho
    return safety * 2.0 / math.sqrt(omega2)


def max_eigenvalue(K, mass: dolfinx.fem.Function, bcs=(), iterations: int = 500, rtol: float = 1e-6,
                   seed: int = 1) -> float:
    """The largest eigenvalue omega_max^2 of M^-1 K by power iteration (1/s^2).

    K: a bilinear (tangent) form, or an assembled PETSc matrix. ``mass``: the diagonal
    mass (``lumped_mass``, possibly scaled). Dofs of ``bcs`` are excluded. The estimate
    is the Rayleigh quotient x.Kx / x.Mx, stopped when it changes by less than
    ``rtol`` (relative) between iterations; from below for a symmetric K. The start
    vector depends on the global dof numbers only (the same on any number of ranks)."""
    V = mass.function_space
    if not isinstance(K, PETSc.Mat):
        A = dolfinx.fem.petsc.assemble_matrix(compat.form(K), bcs=list(bcs))
        A.assemble()
    else:
        A = K
    n = _num_owned(V)
    fixed = np.zeros(n, dtype=bool)
    for bc in bcs:
        d = compat.bc_dofs(bc)
        fixed[d[d < n]] = True
    m = mass.x.array[:n]
    lo, _ = compat.petsc_vec(mass).getOwnershipRange()
    gid = np.arange(lo, lo + n, dtype=np.float64)
    x = A.createVecRight()
    y = A.createVecLeft()
    xa = np.sin(12.9898 * (gid + 1) * (seed + 0.5)) * 43758.5453
    xa = (xa - np.floor(xa)) - 0.5
    xa[fixed] = 0.0
    comm = V.mesh.comm
    lam_old, lam = 0.0, 0.0
    for _ in range(iterations):
        x.array[:] = xa
        A.mult(x, y)
        ya = y.array.copy()
        ya[fixed] = 0.0
        num, den = comm.allreduce(np.array([xa @ ya, xa @ (m * xa)]), op=MPI.SUM)
        lam = num / den
        if lam_old and abs(lam - lam_old) <= rtol * abs(lam):
            break
        lam_old = lam
        xa = ya / m
        norm = math.sqrt(comm.allreduce(float(xa @ (m * xa)), op=MPI.SUM))
        if not norm > 0:
            break
        xa /= norm
    x.destroy(), y.destroy()
    if A is not K:
        A.destroy()
    return float(lam)


class ExplicitDynamics:
    """Central-difference integration of ``residual`` (the quasi-static R(u; v) on ``sheet.u``).

    Parameters
    ----------
    sheet, residual, v_test, bcs: as for ``Dynamic``; Dirichlet values are imposed on
        u at every step (after ``set_load``), their velocity is the difference quotient.
    areal_density: rho_A, t/mm^2 (before mass scaling).
    dt: the time step (s). Default: ``safety`` times the stable step, estimated from
        ``stiffness`` (and ``contact_stiffness``) by ``stable_time_step`` if given, else
        measured by power iteration on the tangent at the initial state.
    lumping: ``"rowsum"`` or ``"hrz"`` (see ``lumped_mass``).
    mass_scaling: factor f >= 1 on the mass (dt_stable grows as sqrt f).
    target_dt: alternatively, the time step wanted: the mass is scaled by
        f = max(mass_scaling, (target_dt / dt_stable)^2) and dt = target_dt.
    rayleigh_mass: a_M (1/s), damping C = a_M M (the scaled mass).
    update: hook ``update(u)`` run after every displacement update, before the residual
        is assembled (``PenaltyContact.update``: the gap is refreshed each step).
    set_load: ``set_load(t)`` puts loads and Dirichlet data of time t in place.
    energy_tol: an energy-balance error above ``energy_tol`` times the largest energy
        seen so far (kinetic, work of R, dissipated) raises SolverError (None: off),
        checked after the first ``energy_check_after`` steps (the start-up error of the
        full-step kinetic energy is O(1) relative on the first steps from rest).

    State at t_n = ``self.time``: ``sheet.u``, ``self.v``, ``self.a``. Set ``self.v`` before
    the first step for an initial velocity.
    """

    def __init__(self, sheet, residual, v_test, bcs, areal_density: float, dt: float | None = None, *,
                 lumping: str = "rowsum", mass_scaling: float = 1.0, target_dt: float | None = None,
                 rayleigh_mass: float = 0.0, stiffness=None, contact_stiffness: float = 0.0,
                 safety: float = 0.9, update: Callable | None = None,
                 set_load: Callable[[float], None] | None = None, energy_tol: float | None = 0.1,
                 energy_check_after: int = 20, jit_options: dict | None = None):
        if not (math.isfinite(mass_scaling) and mass_scaling >= 1.0):
            raise ValueError(f"mass_scaling must be a factor >= 1, got {mass_scaling!r}")
        if not (math.isfinite(rayleigh_mass) and rayleigh_mass >= 0):
            raise ValueError(f"rayleigh_mass must be >= 0 (1/s), got {rayleigh_mass!r}")
        for name, val in (("dt", dt), ("target_dt", target_dt)):
            if val is not None and not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be positive, got {val!r}")
        self.sheet = sheet
        self.u = sheet.u
        V = sheet.V
        self.V = V
        self.comm = sheet.mesh.comm
        self.residual, self.v_test = residual, v_test
        self.bcs = list(bcs)
        self.rho = areal_density
        self.update, self.set_load = update, set_load
        self.alpha_m = float(rayleigh_mass)
        self.energy_tol = energy_tol
        self.energy_check_after = int(energy_check_after)
        self._F = compat.form(residual, jit_options)
        self._J = None
        self._jit_options = jit_options
        self.mass_unscaled = lumped_mass(sheet, areal_density, lumping)
        self.mass = dolfinx.fem.Function(V, name="mass")
        n = _num_owned(V)
        self._n = n
        self._bc_dofs = np.unique(np.concatenate([compat.bc_dofs(bc) for bc in self.bcs])) if self.bcs \
            else np.zeros(0, dtype=np.int32)
        self._free = np.ones(len(self.u.x.array), dtype=bool)
        self._free[self._bc_dofs] = False
        self._free_owned = self._free[:n]
        self.stiffness, self.contact_stiffness, self.safety = stiffness, contact_stiffness, safety
        # the stable step of the unscaled mass, then the scaling
        self._set_mass(1.0)
        if target_dt is not None or dt is None:
            dt1 = self.estimated_time_step(safety=1.0)
        factor = mass_scaling
        if target_dt is not None:
            factor = max(mass_scaling, (target_dt / (safety * dt1)) ** 2)
        self._set_mass(factor)
        if target_dt is not None:
            dt = target_dt
        elif dt is None:
            dt = safety * dt1 * math.sqrt(factor)
        self.dt = float(dt)
        self.v = dolfinx.fem.Function(V, name="velocity")
        self.a = dolfinx.fem.Function(V, name="acceleration")
        self.f = dolfinx.fem.Function(V, name="residual")
        self._f_old = np.zeros_like(self.f.x.array)
        self.time = 0.0
        self.steps = 0
        self._started = False
        self.kinetic_energy0 = 0.0
        self.kinetic_energy = 0.0
        self.residual_work = 0.0
        self.damping_work = 0.0
        self.energy_scale = 0.0
        self.energy_error = 0.0

    # -- mass and time step ------------------------------------------------------------
    def _set_mass(self, factor: float):
        self.mass_factor = float(factor)
        self.mass.x.array[:] = factor * self.mass_unscaled.x.array
        self._m = self.mass.x.array
        self._m_inv = 1.0 / self._m

    def estimated_time_step(self, safety: float | None = None) -> float:
        """The stable step of the current (scaled) mass: ``stable_time_step`` from
        ``stiffness`` if given, else 2/sqrt(``max_eigenvalue``) of the tangent; times safety."""
        safety = self.safety if safety is None else safety
        if self.stiffness is not None:
            return stable_time_step(self.sheet.mesh, self.stiffness, self.rho, self.contact_stiffness, safety,
                                    self.mass_factor)
        return safety * self.critical_time_step()

    def critical_time_step(self, iterations: int = 500, rtol: float = 1e-6) -> float:
        """2/omega_max with omega_max^2 = ``max_eigenvalue`` of M^-1 K, K the tangent of R at
        the current u (contact as last refreshed), M the scaled lumped mass (s)."""
        if self._J is None:
            self._J = compat.form(ufl.derivative(self.residual, self.u, ufl.TrialFunction(self.V)), self._jit_options)
        lam = max_eigenvalue(self._J, self.mass, self.bcs, iterations, rtol)
        if not lam > 0:
            raise SolverError(f"critical_time_step: the tangent has no positive eigenvalue (lambda_max = {lam:.3g})")
        return 2.0 / math.sqrt(lam)

    # -- stepping ------------------------------------------------------------------------
    def _impose_bcs(self):
        if self.bcs:
            vec = compat.petsc_vec(self.u)
            dolfinx.fem.petsc.set_bc(vec, self.bcs)
            self.u.x.scatter_forward()

    def _forces(self):
        if self.update is not None:
            self.update(self.u)
        _assemble_into(self.f, self._F)
        return self.f.x.array

    def _accel(self, f, v):
        a = (-f * self._m_inv - self.alpha_m * v) / (1.0 + 0.5 * self.alpha_m * self.dt_current)
        a[~self._free] = 0.0
        return a

    def start(self):
        """Impose the loads and conditions of the start time and compute a_0 = -M^-1 R(u_0) - a_M v_0."""
        if self.set_load is not None:
            self.set_load(self.time)
        self._impose_bcs()
        f = self._forces()
        self.dt_current = 0.0
        self.a.x.array[:] = self._accel(f, self.v.x.array)
        self._f_old[:] = f
        ke = 0.5 * float(np.sum((self._m * self.v.x.array**2)[:self._n][self._free_owned]))
        self.kinetic_energy0 = self.kinetic_energy = self.comm.allreduce(ke, op=MPI.SUM)
        self.energy_scale = self.kinetic_energy0
        self._started = True

    def step(self, dt: float | None = None):
        """Advance one step (by ``dt``, default ``self.dt``). Raises SolverError if unstable."""
        if not self._started:
            self.start()
        dt = self.dt if dt is None else float(dt)
        self.dt_current = dt
        u, v, a = self.u.x.array, self.v.x.array, self.a.x.array
        u_old = u.copy()
        v_half = v + 0.5 * dt * a
        u += dt * v_half
        t_new = self.time + dt
        if self.set_load is not None:
            self.set_load(t_new)
        self._impose_bcs()
        fixed = ~self._free
        v_half[fixed] = (u[fixed] - u_old[fixed]) / dt
        f = self._forces()
        a_new = self._accel(f, v_half)
        v_new = v_half + 0.5 * dt * a_new
        self.a.x.array[:] = a_new
        self.v.x.array[:] = v_new
        n, free = self._n, self._free_owned
        du = (u[:n] - u_old[:n])[free]
        local = np.array([
            float(du @ (0.5 * (self._f_old[:n] + f[:n]))[free]),
            dt * self.alpha_m * float(np.sum((self._m[:n] * v_half[:n] ** 2)[free])),
            0.5 * float(np.sum((self._m[:n] * v_new[:n] ** 2)[free])),
            float(np.count_nonzero(~np.isfinite(u[:n]))),
        ])
        dw, dwd, ke, bad = self.comm.allreduce(local, op=MPI.SUM)
        self._f_old[:] = f
        self.time = t_new
        self.steps += 1
        if bad or not (math.isfinite(dw) and math.isfinite(ke)):
            raise SolverError(f"explicit dynamics: the solution became NaN or infinite at step {self.steps} "
                              f"(t = {self.time:.6g} s, dt = {dt:.4g} s)" + self._advice())
        self.residual_work += dw
        self.damping_work += dwd
        self.kinetic_energy = ke
        self.energy_scale = max(self.energy_scale, ke, abs(self.residual_work), self.damping_work)
        self.energy_error = abs(ke + self.residual_work + self.damping_work - self.kinetic_energy0)
        if self.energy_tol is not None and self.steps > self.energy_check_after \
                and self.energy_error > self.energy_tol * self.energy_scale:
            raise SolverError(
                f"explicit dynamics became unstable at step {self.steps} (t = {self.time:.6g} s, dt = {dt:.4g} s): "
                f"energy balance error {self.energy_error:.3g} > {self.energy_tol:g} x the energy scale "
                f"{self.energy_scale:.3g} (N mm)" + self._advice())

    def _advice(self) -> str:
        try:
            est = self.estimated_time_step(safety=1.0) if self.stiffness is not None else None
        except Exception:  # noqa: BLE001 - advice only
            est = None
        return f"; the estimated stable step is {est:.4g} s" if est else "; reduce dt or scale the mass"

    def run(self, t_end: float, on_step: Callable[[float], None] | None = None) -> int:
        """Step to ``t_end`` (the last step shortened to land on it); returns the steps taken."""
        taken = 0
        while self.time < t_end - 1e-9 * self.dt:
            self.step(min(self.dt, t_end - self.time))
            taken += 1
            if on_step is not None:
                on_step(self.time)
        return taken

    def energy_balance(self) -> dict:
        """Kinetic energy, work of R, dissipated energy and the balance error (N mm = mJ)."""
        return {"kinetic": self.kinetic_energy, "kinetic0": self.kinetic_energy0,
                "residual_work": self.residual_work, "damping_work": self.damping_work,
                "error": self.energy_error, "scale": self.energy_scale}
