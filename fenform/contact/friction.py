"""Regularised Coulomb friction with slip history, ``CoulombFriction``, and the viscous friction
of a resin film, ``ViscousFriction`` (at the end).

A penalty / return-mapping law with history, for a sheet on a rigid tool
(normal pressure p_N = ``contact.pressure_ufl()``, normal n = ``contact.normal``)
or for an interface between two displacement fields on the same mesh (a given
pressure, e.g. a compaction of 0.1 MPa, and a given normal, e.g. the sheet's
current normal). With ``slip`` the relative displacement (mm; u for a static tool,
u_a - u_b for an interface) and (t_n, slip_n) the traction and slip at the last
converged step (``commit()``), every step solves

    g_T  = (I - n n)(slip - slip_n)                    tangential slip increment
    k_t  = mu p_N / l                                  l: the slip length (mm)
    t_tr = (I - n n) t_n - k_t g_T                     trial (stick) traction
    t    = t_tr                 if |t_tr| <= mu p_N    (stick)
           mu p_N t_tr / |t_tr| otherwise              (slip: return to the cone)

with |a| = sqrt(a.a + eps^2), eps = 1e-14 MPa (no 0/0 at zero traction). A trial
exactly on the cone sticks (within a relative 1e-9): the first Newton iterate of
the step after a sliding one, where the sliding tangent would be singular. t is
the traction of the tool (of body b) on the sheet (on body a) per unit
*reference* area (MPa), opposing the slip; full sliding is reached after a slip of
about l from rest, so l -> 0 is exact Coulomb friction. The residual term is
the negative work of t,

    R_f(u; v) = - int t . (v_a - v_b) dA,

written in UFL, so ``ufl.derivative`` of it is the consistent (return-mapping)
tangent, including the change of k_t and of the cone radius with p_N (the
turning of the normal n is neglected, as in ``PenaltyContact``); friction is
not conservative, so the tangent is not symmetric. History lives where the law
is evaluated: for P1 triangles the friction integral uses the vertex rule of
``PenaltyContact`` and (t_n, slip_n) are stored per cell vertex (a DG1
field), so the law is exactly node-wise for a nodal normal (the tool's), and
still consistent for a cell-wise one (``sheet.normal()``); for P2 sheets the
history is the DG_p interpolant read at the points of the degree-2p rule.
``commit()`` after each converged step stores t and slip and accumulates the
sliding (irreversible) part of the slip increment, |g_T + (t - (I - n n) t_n)/k_t| (mm),
into ``accumulated_slip`` (zero while sticking).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat
from ..kinematics import vertex_dx
from .base import _check_number

if TYPE_CHECKING:  # (the annotation of ``on_tool`` only: friction needs no contact module at run time)
    from .penalty import PenaltyContact


def _check_nonnegative(name, value, unit) -> float:
    return _check_number(name, value, unit, positive=False)


def _check_slip_length(value) -> float:
    return _check_number("slip_length", value, "mm", positive=True)


class CoulombFriction:
    """Regularised Coulomb friction with slip history (see the module docstring for the law).

    Parameters
    ----------
    slip: the relative displacement as UFL (a 3-vector): ``u`` against a static
        tool, ``u_a - u_b`` across an interface.
    normal: the unit normal of the tangent plane (a UFL 3-vector, a Function, or
        three floats), e.g. ``contact.normal`` or ``sheet.normal()``.
    pressure: normal pressure p_N >= 0 per unit reference area (MPa): a UFL
        expression (``contact.pressure_ufl()``), a Constant or a float.
    mu: friction coefficient >= 0; slip_length: l > 0 (mm), k_t = mu p_N / l.
        Both are Constants in the forms, settable through the properties.
    dx: the integration measure (default: the vertex rule for P1 triangles,
        the degree-2p rule otherwise, as ``PenaltyContact.dx``).
    mesh, degree: the mesh and the Lagrange degree of the displacement.
    u: optional unknown Function the forms depend on, the default of ``jacobian``.

    Use ``residual(v)`` (``residual(v_a, v_b)`` for an interface) in the
    residual, ``jacobian(du, v)`` or ``ufl.derivative`` for the tangent, and
    ``commit()`` after every converged step (e.g. in ``LoadStepper.run``'s
    ``on_step``). A failed or cut-back step needs nothing: the history only
    changes in ``commit``.

    Attributes: ``traction_n``, ``slip_n`` (history, 3-vectors per history
    node), ``accumulated_slip`` (mm), ``commits``.
    """

    #: smoothing of |t_tr| (MPa): sqrt(t.t + eps^2), no 0/0 at zero traction
    EPS = 1e-14
    #: relative tolerance of the stick test |t_tr| <= (1 + tol) mu p_N
    CONE_TOL = 1e-9

    def __init__(self, slip, normal, pressure, mu, slip_length, dx=None, mesh=None, degree: int = 1, u=None,
                 contact=None):
        mu = _check_nonnegative("mu", mu, "friction coefficient")
        length = _check_slip_length(slip_length)
        if mesh is None:
            raise ValueError("CoulombFriction needs the mesh")
        if degree not in (1, 2):
            raise ValueError(f"degree must be 1 or 2, got {degree!r}")
        if getattr(slip, "ufl_shape", None) != (3,):
            raise ValueError(f"slip must be a UFL 3-vector (a relative displacement), got {slip!r}")
        self.mesh = mesh
        self.degree = degree
        self.u = u
        self.contact = contact
        self.slip = slip
        if not hasattr(normal, "ufl_shape"):
            # a Constant, not ufl.as_vector of literals: FFCx 0.5 fails to factorise the tangent of the latter
            n0 = np.asarray([float(c) for c in normal])
            if n0.shape != (3,) or not np.isclose(np.linalg.norm(n0), 1.0):
                raise ValueError(f"normal must be a unit 3-vector, got {normal!r}")
            normal = dolfinx.fem.Constant(mesh, np.asarray(n0, dtype=PETSc.ScalarType))
        if normal.ufl_shape != (3,):
            raise ValueError(f"normal must be a 3-vector, got shape {normal.ufl_shape}")
        self.normal = normal
        if isinstance(pressure, (int, float)):
            pressure = dolfinx.fem.Constant(mesh, PETSc.ScalarType(_check_nonnegative("pressure", pressure, "MPa")))
        self.pressure = pressure
        self._mu = dolfinx.fem.Constant(mesh, PETSc.ScalarType(mu))
        self._l = dolfinx.fem.Constant(mesh, PETSc.ScalarType(length))
        lumped = degree == 1 and compat.cell_type_name(mesh) == "triangle"
        if dx is None:
            dx = vertex_dx(mesh) \
                if lumped else ufl.dx(domain=mesh, metadata={"quadrature_degree": 2 * degree})
        self.dx = dx
        # history per cell vertex (DG): exact for the vertex rule, see the module docstring
        self.H = compat.function_space(mesh, "DG", degree)
        self.H3 = compat.function_space(mesh, "DG", degree, (3,))
        self.traction_n = dolfinx.fem.Function(self.H3, name="traction_n")
        self.slip_n = dolfinx.fem.Function(self.H3, name="slip_n")
        self.accumulated_slip = dolfinx.fem.Function(self.H, name="accumulated_slip")
        self.commits = 0

        n = self.normal
        self._P = ufl.Identity(3) - ufl.outer(n, n)
        self._gT = self._P * (self.slip - self.slip_n)
        self._Ptn = self._P * self.traction_n
        self._kt = self._mu * self.pressure / self._l
        self._limit = self._mu * self.pressure
        t_tr = self._Ptn - self._kt * self._gT
        norm = ufl.sqrt(ufl.dot(t_tr, t_tr) + self.EPS**2)
        # a trial exactly on the cone (the start of the step after sliding) sticks: elastic predictor
        self._slipping = ufl.gt(norm, (1.0 + self.CONE_TOL) * self._limit)
        self._t = ufl.conditional(self._slipping, self._limit / norm * t_tr, t_tr)
        # commit(): the current slip, traction and the pieces of the sliding increment
        self._expr = {name: compat.expression(e, self.H3) for name, e in
                      (("slip", self.slip), ("t", self._t), ("gT", self._gT), ("Ptn", self._Ptn))}
        self._expr["kt"] = compat.expression(self._kt, self.H)
        self._expr["p"] = compat.expression(self.pressure * ufl.as_ufl(1.0), self.H)
        self._work3 = dolfinx.fem.Function(self.H3)
        self._work1 = dolfinx.fem.Function(self.H)
        self.slip_n.interpolate(self._expr["slip"])  # the reference state: no slip yet
        self.slip_n.x.scatter_forward()

    @classmethod
    def on_tool(cls, contact: "PenaltyContact", mu, slip_length) -> "CoulombFriction":
        """Friction of ``contact.sheet`` on the (static) tool of ``contact``: slip = u, n = tool normal,
        p_N = k <-g>; ``commit()`` refreshes the contact at the converged u first.

        With the nodal gap and normal (``pressure_ufl()``) on every sheet: on a P2 sheet, where the
        normal contact is evaluated at the quadrature points (``at_points``), the friction's p_N
        is the interpolated nodal one, close to the contact's pressure but not equal, and its
        tangent is not exact along a rough du (the history lives in DG_p, not at the points)."""
        return cls(contact.u, contact.normal, contact.pressure_ufl(), mu, slip_length, dx=contact.dx,
                   mesh=contact.mesh, degree=contact.sheet.degree, u=contact.u, contact=contact)

    # -- parameters --------------------------------------------------------------------------
    @property
    def mu(self) -> float:
        return float(self._mu.value)

    @mu.setter
    def mu(self, value):
        self._mu.value = _check_nonnegative("mu", value, "friction coefficient")

    @property
    def slip_length(self) -> float:
        return float(self._l.value)

    @slip_length.setter
    def slip_length(self, value):
        self._l.value = _check_slip_length(value)

    # -- forms -------------------------------------------------------------------------------
    def traction(self):
        """The friction traction t on the sheet (body a), UFL (MPa per reference area)."""
        return self._t

    def slipping(self):
        """UFL condition: true where the trial traction is outside the Coulomb cone."""
        return self._slipping

    def residual(self, v, v_b=None):
        """- int t . v dA (tool) or - int t . (v_a - v_b) dA (interface, v_b the test function of body b)."""
        w = v if v_b is None else v - v_b
        return -ufl.dot(self._t, w) * self.dx

    def jacobian(self, du, v, u=None, v_b=None):
        """The consistent tangent: ufl.derivative of ``residual`` with respect to u (default: self.u)."""
        u = self.u if u is None else u
        if u is None:
            raise ValueError("CoulombFriction.jacobian: give the unknown Function u")
        return ufl.derivative(self.residual(v, v_b), u, du)

    # -- history -----------------------------------------------------------------------------
    def _eval(self, name, f):
        f.interpolate(self._expr[name])
        return f.x.array.copy()

    def commit(self):
        """Store the converged traction and slip as the history of the next step; accumulate sliding."""
        if self.contact is not None:
            self.contact.update(self.contact.u)
        t = self._eval("t", self._work3).reshape(-1, 3)
        slip = self._eval("slip", self._work3)
        gT = self._eval("gT", self._work3).reshape(-1, 3)
        Ptn = self._eval("Ptn", self._work3).reshape(-1, 3)
        kt = self._eval("kt", self._work1)
        p = self._eval("p", self._work1)
        sliding = np.linalg.norm(gT, axis=1)
        stiff = kt > 0
        sliding[stiff] = np.linalg.norm(gT[stiff] + (t[stiff] - Ptn[stiff]) / kt[stiff, None], axis=1)
        sliding[~(p > 0)] = 0.0  # out of contact nothing slides
        self.accumulated_slip.x.array[:] += sliding
        self.traction_n.x.array[:] = t.reshape(-1)
        self.slip_n.x.array[:] = slip
        for f in (self.accumulated_slip, self.traction_n, self.slip_n):
            f.x.scatter_forward()
        self.commits += 1

    # -- results -----------------------------------------------------------------------------
    def force(self) -> np.ndarray:
        """Total friction force on the sheet (body a) at the last commit, int t_n dA (N)."""
        f = [dolfinx.fem.assemble_scalar(compat.form(self.traction_n[i] * self.dx)) for i in range(3)]
        return np.array([self.mesh.comm.allreduce(fi, op=MPI.SUM) for fi in f])

    def output_fields(self):
        """P1 Functions ``slip`` (accumulated sliding, mm) and ``friction_traction`` (MPa), at the last commit."""
        if not hasattr(self, "_out"):
            V1 = compat.function_space(self.mesh, "Lagrange", 1)
            V13 = compat.function_space(self.mesh, "Lagrange", 1, (3,))
            self._out = (dolfinx.fem.Function(V1, name="slip"), dolfinx.fem.Function(V13, name="friction_traction"))
        s1, t1 = self._out
        s1.interpolate(self.accumulated_slip)
        t1.interpolate(self.traction_n)
        return s1, t1


class ViscousFriction:
    """Viscous interface friction of thermoplastic plies: a resin film of viscosity ``eta``
    (MPa s) and thickness ``film`` (mm) shears between the two faces, so the traction opposes the
    tangential slip rate and does not depend on the normal pressure,

        t = - (eta / film) v_T,   v_T = (I - n n)(slip - slip_n) / dt,

    (Haanappel et al.: eta = 700 Pa s = 7e-4 MPa s, film = 7 um = 0.007 mm). Written as the
    incremental (backward-Euler) potential of a step of ``dt`` from the last converged slip,

        Pi_f = eta / (2 film dt) |(I - n n)(slip - slip_n)|^2   (N/mm, per unit area),

    whose derivative in the slip is -t and in which ``ufl.derivative`` gives the consistent
    tangent. ``slip`` is the relative displacement of the faces (u for a ply on a tool at rest,
    u_a - u_b between two plies: the forces on the two are then equal and opposite), ``n`` a
    unit normal (None: all of the slip is tangential). ValueError for non-positive parameters."""

    def __init__(self, eta: float = 7e-4, film: float = 0.007):
        self.eta = _check_number("eta", eta, "MPa s", positive=True)
        self.film = _check_number("film", film, "mm", positive=True)

    def energy(self, slip, slip_n, dt, n=None):
        """The potential per unit area (UFL) of the slip increment slip - slip_n over ``dt`` (s,
        a number or a Constant)."""
        if isinstance(dt, (int, float)):
            dt = _check_number("dt", dt, "s", positive=True)
        g = slip - slip_n
        if n is not None:
            g = g - ufl.dot(g, n) * n
        return self.eta / (2.0 * self.film * dt) * ufl.dot(g, g)

    def on_tool(self, contact, u_n, tool_step, dt, u=None, gate=None):
        """The film's potential against a rigid tool as a UFL form, over the contact's measure
        where the sheet touches it (g < 0 at the contact's points: ``PenaltyContact``),

            Pi_f = int H(-g) eta / (2 film dt) |(I - n n)(u - u_n - s_tool)|^2 dA,

        H the step, or with a length eps > 0 the logistic function 1 / (1 + exp(g / eps)) (so that
        Newton does not cycle on points crossing g = 0): eps = ``gate`` (mm), by default the
        contact's smoothing length (the slope of its smoothed ramp: the film comes on as the
        pressure does). The gate takes the gap at the contact's last update (a coefficient, not
        differentiated): a gate of the unknown gap would add a normal force -H'(g) Pi_f, pushing
        a sliding sheet off its tool. (Newton's tangent then misses the gate's own derivative.)

        ``tool_step`` the tool's displacement over the step (a UFL 3-vector, e.g. a Constant; zero
        for a tool at rest: a sheet riding with its tool feels nothing), n the tool's normal.
        ``u``: default the contact's sheet displacement."""
        u = contact.u if u is None else u
        at = contact.at_points
        g, n = contact.gap_ufl(contact.u_k, at_points=at), contact.normal_ufl(u, at_points=at)
        if gate is not None or contact.smoothing > 0:
            eps = contact._eps if gate is None else _check_number("film gate", gate, "mm", positive=True)
            touching = ufl.conditional(ufl.ge(g, 0.0), ufl.exp(-g / eps) / (1.0 + ufl.exp(-g / eps)),
                                       1.0 / (1.0 + ufl.exp(g / eps)))
        else:
            touching = ufl.conditional(ufl.lt(g, 0.0), 1.0, 0.0)
        return touching * self.energy(u - u_n - tool_step, 0 * tool_step, dt, n) * contact.dx
