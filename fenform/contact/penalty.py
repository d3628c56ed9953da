"""Penalty contact of a sheet with a rigid tool (frictionless): ``PenaltyContact``.

The tool pushes the sheet outward along its normal n with the contact
pressure (per unit *reference* area, MPa)

    p_c = k <-g>,        <a> = max(a, 0),

g the signed gap (mm) of the current point x = X + u to the tool (``fenform.tools.RigidTool``,
g > 0 outside) and k the penalty stiffness (N/mm^3 = MPa/mm). The term added
to the residual R(u; v) = dPi/du . v - loads is the (negative) work of that
load,

    R_c(u; v) = - int k <-g(u)> n . v dA,

i.e. the variation of the penalty energy Pi_c = int k/2 <-g>^2 dA. With a smoothing length
eps > 0 (mm) the ramp <-g> is the softplus eps ln(1 + exp(-g/eps)) (``smoothing``).

Where the gap is evaluated
--------------------------
For P1 sheets on triangles g and n are *nodal* fields: every node of the sheet
is a contact point (node-to-surface), and the contact integral uses the vertex (lumped) quadrature rule
``contact.dx``, so the contact term is exactly node-wise: node i carries the
force k <-g_i> n_i A_i with A_i its share (a third of each adjacent
triangle) of the reference area, and the contact tangent is block diagonal.
A cell-midpoint (DG0) gap with the one-point rule of ``sheet.dx`` instead would make the penalty
stiffness B^T B with B the vertex-to-midpoint averaging, which is
rank-deficient on structured meshes (zero-energy checkerboard modes of the pressed sheet).
For P2 sheets (and quadrilaterals) the contact points are the points of a degree-2p rule (the
contact "mass" matrix is integrated exactly): the tool is asked for g, n and
their linearisation at x = X + u there (``at_points``; the Functions live in a
quadrature space, ``compat.quadrature_space``), and <-g> is taken there; not the
degree-3 rule of ``sheet.dx``, whose six points lie on a conic, so that a P2
field vanishing at all of them exists (a singular contact tangent). The nodal
g and n are still kept (outputs, checks, the step limiter). The nodal gap interpolated to the
points instead would give a residual whose
derivative, sum_i phi_i d_i . du_i, is not the linearisation the form takes,
(sum_i phi_i d_i) . (sum_j phi_j du_j): the two agree for a smooth du, not for
a Newton update.
A flat sheet on a plane is reproduced to round-off in both cases (patch test).

Refresh and linearisation
-------------------------
``update(u)`` (passed as ``NonlinearProblem(update=contact.update)``, called at
every iterate, line-search trial points included, before the residual is
assembled) evaluates the current nodes with a compiled expression of
``sheet.position()``, asks the tool for (g_k, n_k) there and stores u_k = u.
The residual uses the *linearised* gap and normal

    g(u) ~ g_k + d_k . (u - u_k),     d = grad g (``direction``),
    n(u) ~ n_k + N_k (u - u_k),       N = grad n (``normal_gradient``),

so at u = u_k (every assembly) the residual is the exact penalty residual, and
``ufl.derivative`` of it gives the consistent tangent where the gap is smooth,

    dR_c = k H(-g) (d . du)(n . v) dA - k <-g> (N du) . v dA

(``RigidTool.linearisation``, central differences of the tool's answers; for P1
triangles at the nodes with g < 30 eps only, where the penalty acts, d = n and
N = 0 elsewhere; for P2 sheets at every quadrature point; the second term only with
``curvature=True``). For
a signed distance (``Plane``, ``Sphere``, ``HeightField``, ...) d is the unit
normal n. For a gap that is not a distance (``GraphTool``'s projected gap,
``Offset`` of it) d differs from n by O(gap x curvature), and a tangent with n in its place
is not consistent (Newton converges linearly). The force stays along n: d and N involve the
tool's second derivatives, which jump where the mould's regions meet (its height
is C1 there), and a force along d would jump with them.
In the linearisation they multiply u - u_k, zero at every assembly. ``jacobian(du, v)`` is that
form, so ``J = ufl.derivative(R_rest, u, du) + contact.jacobian(du, v)``;
``ufl.derivative(R_rest + contact.residual(v), u, du)`` gives the same.

A tool whose gap is a closed form of the position (``Plane.ufl_gap_normal``: linear, with a
constant normal) enters the forms as that closed form instead: exact at every quadrature
point, and no nodal gap, direction or normal gradient to pack into the forms. ``update``
still fills the nodal gap and normal (outputs, checks), not ``direction`` and
``normal_gradient`` (unused).

``PenaltyContact.penetration_check`` is a ``check(u)`` for ``NonlinearProblem`` (a message when the
largest penetration max <-g> exceeds a bound, mm); ``all_checks`` runs several as one.
"""

from __future__ import annotations

import math

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat
from ..kinematics import vertex_dx
from .base import _check_number, _check_stiffness, _Penalty, _positions_at


class PenaltyContact(_Penalty):
    """Frictionless penalty contact of ``sheet`` with the rigid ``tool``.

    Parameters
    ----------
    sheet: a ``Sheet``; contact acts on its displacement ``sheet.u``.
    tool: any ``RigidTool`` (``query(points)``, ``linearisation(points)``).
    smoothing: eps >= 0 (mm); eps > 0 replaces the ramp <-g> by the softplus
        eps ln(1 + exp(-g/eps)) (C-infinity; pressure k eps ln 2 at g = 0): for a
        sheet engaging a large tool over many Newton iterations (the forming scene),
        where the kink of <-g> makes the active set cycle. Off (0) by default. A contact
        built with eps > 0 may change it later to another eps > 0 (the property ``smoothing``).
    stiffness: penalty k > 0 in N/mm^3 (MPa/mm): p_c = k <-g>. May be changed
        later through the ``stiffness`` property (a Constant in the forms).
    curvature: also linearise the tool normal (the term - k <-g> (N du) . v of the
        tangent, N = grad n). Off by default: on a convex tool it is a negative
        stiffness, which a sheet just touching and still unstressed (zero tangential
        stiffness) does not balance; once the sheet is taut it restores quadratic
        convergence. May be switched at any
        time (the attribute ``curvature``; it acts from the next ``update``).

    Attributes (nodal Functions, degree of the sheet, refreshed by ``update``):
    ``gap`` (mm), ``normal`` (tool outward unit normal: the direction of the force),
    ``direction`` (grad g, that of the linearised gap; = ``normal`` for a signed
    distance and away from the tool), ``pressure`` (k <-g>, MPa), ``points`` (current
    node positions). ``dx``: the contact measure. ``at_points``: True where the forms take the
    gap, normal and linearisation at ``dx``'s quadrature points instead (P2 sheets, quadrilaterals;
    not for a closed-form tool), kept in quadrature-space Functions beside the nodal ones.
    """

    def __init__(self, sheet, tool, stiffness, smoothing: float = 0.0, curvature: bool = False):
        k = _check_stiffness(stiffness)
        eps = _check_number("contact smoothing", smoothing, "mm", positive=False)
        if not (hasattr(tool, "query") and hasattr(tool, "linearisation")):
            raise ValueError(f"tool must be a RigidTool (with query and linearisation), got {tool!r}")
        self.sheet = sheet
        self.tool = tool
        self.curvature = bool(curvature)
        mesh = sheet.mesh
        self.mesh = mesh
        self.u = sheet.u
        self._k = dolfinx.fem.Constant(mesh, PETSc.ScalarType(k))
        # the smoothing length, a Constant in the forms when there is one (``smoothing`` may then change)
        self._smoothed = eps > 0
        self._eps = dolfinx.fem.Constant(mesh, PETSc.ScalarType(eps if eps > 0 else 1.0))
        lumped = sheet.degree == 1 and compat.cell_type_name(mesh) == "triangle"
        self.lumped = lumped
        self.dx = vertex_dx(mesh) \
            if lumped else ufl.dx(domain=mesh, metadata={"quadrature_degree": 2 * sheet.degree})

        self.Q = compat.function_space(mesh, "Lagrange", sheet.degree)
        self.Q3 = compat.function_space(mesh, "Lagrange", sheet.degree, (3,))
        self.gap = dolfinx.fem.Function(self.Q, name="gap")
        self.pressure = dolfinx.fem.Function(self.Q, name="contact_pressure")
        self.normal = dolfinx.fem.Function(self.Q3, name="tool_normal")
        self.direction = dolfinx.fem.Function(self.Q3, name="contact_direction")
        self.normal_gradient = dolfinx.fem.Function(
            compat.function_space(mesh, "Lagrange", sheet.degree, (9,)), name="normal_gradient")
        self.points = dolfinx.fem.Function(self.Q3, name="contact_points")
        self.u_k = dolfinx.fem.Function(sheet.V, name="u_at_contact_update")
        self._position = compat.expression(sheet.position(), self.Q3)
        # a tool whose gap is a closed form in the position (``Plane.ufl_gap_normal``): the forms
        # use it directly, exact at every quadrature point, with no nodal coefficients to pack
        # (the forming scene's four chamber walls carried 76 numbers per node that way)
        self.closed_form = hasattr(tool, "ufl_gap_normal")
        # P2 sheets and quadrilaterals: the gap, normal and their linearisation at the points of
        # ``dx``'s rule (x = X + u there), where the penalty is evaluated; see the module docstring
        self.at_points = not lumped and not self.closed_form
        if self.at_points:
            q = 2 * sheet.degree
            spaces = {shape: compat.quadrature_space(mesh, q, shape) for shape in (None, (3,), (9,))}
            self._qp = {name: dolfinx.fem.Function(spaces[shape], name=name + "_at_points")
                        for name, shape in (("gap", None), ("normal", (3,)), ("direction", (3,)),
                                            ("normal_gradient", (9,)))}
            # the owned cells: the ones a rank integrates (ghost cells' values stay unused)
            self._cells = np.arange(mesh.topology.index_map(mesh.topology.dim).size_local, dtype=np.int32)
            self._qp_index = {name: compat.dofmap_array(f.function_space)[self._cells].reshape(-1)
                              for name, f in self._qp.items()}
            self._position_at_points = dolfinx.fem.Expression(sheet.position(), compat.quadrature_points(mesh, q))
        self.num_owned = self.Q.dofmap.index_map.size_local
        self.updates = 0
        self.gap.x.array[:] = np.inf
        self.update(self.u)

    def _stiffness_changed(self):
        self._refresh_pressure()

    @property
    def smoothing(self) -> float:
        """The smoothing length eps (mm; 0: the plain ramp <-g>). A contact built with eps > 0 may
        change it to another eps > 0 at any time (a Constant in its forms; the pressure is refreshed
        now, the linearisation at the next ``update``): the forming scene ramps with a wide one and
        narrows it for the final equilibrium."""
        return float(self._eps.value) if self._smoothed else 0.0

    @smoothing.setter
    def smoothing(self, value):
        eps = _check_number("contact smoothing", value, "mm", positive=False)
        if not self._smoothed or eps <= 0:
            raise ValueError(f"contact smoothing: {self.smoothing:g} mm -> {eps:g} mm: a contact's forms are "
                             f"built with or without smoothing, so it can only change between values > 0")
        self._eps.value = eps
        self._refresh_pressure()

    # -- refresh -----------------------------------------------------------------------------
    def update(self, u=None):
        """Gap and normal of the tool at the current nodes x = X + u (and, ``at_points``, at the
        quadrature points with their linearisation); stores u_k = u."""
        x = _positions_at(self, u)
        q = self.tool.query(x)
        g = q.gap
        n = np.asarray(q.normal, dtype=float).reshape(-1, 3)
        d = n.copy()
        N = np.zeros((len(n), 3, 3))
        # linearised where the penalty acts (g < 0 unsmoothed), d = n and N = 0 elsewhere: with the
        # vertex rule (P1 triangles) that is the nodal linearisation of the forms; at_points the
        # forms take the points' (``_update_points``), and the nodal one serves the step limiter
        # and ``gap_ufl`` (nodal)
        near = np.flatnonzero(g < 30.0 * self.smoothing)
        if len(near) and not self.closed_form:  # (the closed form is its own linearisation)
            d[near], N[near] = self.tool.linearisation(x[near], normal_gradient=self.curvature, query=q.subset(near))
        if self.at_points:
            self._update_points()
        self.gap.x.array[:] = g
        self.normal.x.array[:] = n.reshape(-1)
        # ghost cells from their owners (interpolation and the tool are purely local); a closed
        # form's forms have no nodal linearisation: its direction and normal gradient stay unused
        fields = [self.gap, self.normal]
        if not self.closed_form:
            self.direction.x.array[:] = d.reshape(-1)
            self.normal_gradient.x.array[:] = N.reshape(-1)
            fields += [self.direction, self.normal_gradient]
        for f in fields:
            f.x.scatter_forward()
        self._refresh_pressure()
        self.updates += 1

    def _update_points(self):
        """Gap, normal, direction and normal gradient of the tool at the quadrature points' x = X + u."""
        x = compat.eval_expression(self._position_at_points, self.mesh, self._cells).reshape(-1, 3)
        q = self.tool.query(x)
        self._qp_points, self._qp_gap = x, np.asarray(q.gap, dtype=float)
        d, N = self.tool.linearisation(x, normal_gradient=self.curvature, query=q)
        values = {"gap": q.gap, "normal": q.normal, "direction": d, "normal_gradient": N}
        for name, f in self._qp.items():
            bs = f.function_space.dofmap.index_map_bs
            f.x.array.reshape(-1, bs)[self._qp_index[name]] = np.asarray(values[name], dtype=float).reshape(-1, bs)

    def _fields(self, at_points: bool = True):
        """(gap, normal, direction, normal_gradient): the quadrature points' Functions where the forms
        use them (``at_points`` and the contact's ``at_points``), else the nodal ones."""
        if at_points and self.at_points:
            return tuple(self._qp[k] for k in ("gap", "normal", "direction", "normal_gradient"))
        return self.gap, self.normal, self.direction, self.normal_gradient

    def _refresh_pressure(self):
        g = self.gap.x.array
        if self.smoothing > 0:
            with np.errstate(over="ignore", invalid="ignore"):
                ramp = np.maximum(-g, 0.0) + self.smoothing * np.log1p(np.exp(-np.abs(g) / self.smoothing))
            self.pressure.x.array[:] = self.stiffness * np.where(np.isfinite(g), ramp, 0.0)
        else:
            self.pressure.x.array[:] = self.stiffness * np.maximum(-g, 0.0)

    # -- forms -------------------------------------------------------------------------------
    def gap_ufl(self, u=None, at_points: bool = False):
        """The linearised gap g_k + d_k . (u - u_k) (exact at u = u_k; d = grad g) of the nodal
        Functions; the tool's closed form of the current position where it has one.

        ``at_points``: where the contact is evaluated at ``dx``'s quadrature points (the attribute
        ``at_points``: P2 sheets, quadrilaterals), the values there: what ``residual`` and
        ``jacobian`` integrate. Such an expression is only valid in a form integrated with ``dx``
        (FFCx checks only the number of points: with another rule of as many points, or
        interpolated, it silently reads the wrong values)."""
        u = self.u if u is None else u
        if self.closed_form:
            return self.tool.ufl_gap_normal(self.sheet.position(u))[0]
        g, _, d, _ = self._fields(at_points)
        return g + ufl.dot(d, u - self.u_k)

    def normal_ufl(self, u=None, at_points: bool = False):
        """The linearised tool normal n_k + N_k (u - u_k) (exact at u = u_k), or the closed form;
        ``at_points`` as in ``gap_ufl``."""
        u = self.u if u is None else u
        if self.closed_form:
            return self.tool.ufl_gap_normal(self.sheet.position(u))[1]
        return self._fields(at_points)[1] + ufl.dot(self._N(at_points), u - self.u_k)

    def _N(self, at_points: bool = True):
        """grad n as a 3 x 3 UFL matrix (stored row by row in ``normal_gradient``)."""
        N = self._fields(at_points)[3]
        return ufl.as_matrix([[N[3 * a + b] for b in range(3)] for a in range(3)])

    def pressure_ufl(self, u=None, at_points: bool = False):
        """k <-g> as UFL (the linearised gap; ``at_points`` as in ``gap_ufl``); with ``smoothing`` = eps > 0
        the smooth ramp k (<-g> + eps ln(1 + exp(-|g|/eps))) = k eps ln(1 + exp(-g/eps)) (softplus)."""
        g = self.gap_ufl(u, at_points)
        if self._smoothed:
            eps = self._eps
            # two branches, each with its exact derivative (abs/max would lose it at g = 0)
            return self._k * ufl.conditional(ufl.ge(g, 0.0), eps * ufl.ln(1.0 + ufl.exp(-g / eps)),
                                             -g + eps * ufl.ln(1.0 + ufl.exp(g / eps)))
        return self._k * ufl.max_value(-g, 0.0)

    def residual(self, v):
        """The term to add to R(u; v): - int k <-g> n . v dA (the tool pushes along +n)."""
        return -self.pressure_ufl(at_points=True) * ufl.dot(self.normal_ufl(at_points=True), v) * self.dx

    def jacobian(self, du, v):
        """Its tangent k H(-g) (d . du)(n . v) dA - k <-g> (N du) . v dA (d = grad g, = n for a signed
        distance; N = grad n); smoothed: H -> the logistic function 1/(1 + exp(g/eps)). The same as
        ``ufl.derivative(residual(v), u, du)``."""
        g = self.gap_ufl(at_points=True)
        if self._smoothed:
            e = ufl.exp(-abs(g) / self._eps)
            active = ufl.conditional(ufl.lt(g, 0.0), 1.0 / (1.0 + e), e / (1.0 + e))
        else:
            active = ufl.conditional(ufl.lt(g, 0.0), 1.0, 0.0)
        if self.closed_form:  # a linear gap, a constant normal: d = n, N = 0
            n = self.normal_ufl()
            return self._k * active * ufl.dot(n, du) * ufl.dot(n, v) * self.dx
        _, n, d, _ = self._fields()
        return (self._k * active * ufl.dot(d, du) * ufl.dot(n, v)
                - self.pressure_ufl(at_points=True) * ufl.dot(ufl.dot(self._N(), du), v)) * self.dx

    def energy(self):
        """Penalty energy int k/2 <-g>^2 dA (a form; its derivative is ``residual`` where the gap is a
        signed distance, d = n).

        Without smoothing only: the softplus ramp's antiderivative is a dilogarithm."""
        if self.smoothing > 0:
            raise ValueError("PenaltyContact.energy: no closed-form energy with smoothing > 0; use residual()")
        return 0.5 * self._k * ufl.max_value(-self.gap_ufl(at_points=True), 0.0) ** 2 * self.dx

    def nodal_terms(self):
        """(nodes, f, K) at the last ``update``: the local nodes (ghosts too) where the contact acts, the
        force per reference area there f = p n (MPa, (m, 3)) and its node-wise tangent
        K = df/du = -k H(-g) n (x) d + p N ((m, 3, 3); H the logistic function when smoothed); zero at
        every other node. The residual -int (f + K (u - u_k)) . v dA with the vertex rule is then this
        contact's (P1 triangles only: there the forms are node-wise already; ``NodalContacts`` sums
        several contacts into one such term)."""
        if not self.lumped:
            raise ValueError("PenaltyContact.nodal_terms: P1 triangle sheets only (the vertex rule's nodes "
                             "are the contact points); P2 sheets and quadrilaterals use residual()")
        g = self.gap.x.array
        p = self.pressure.x.array
        eps = self.smoothing
        # where the force or its derivative is above round-off (the softplus and the logistic function
        # fall as exp(-g/eps): e^-40 = 4e-18)
        on = np.flatnonzero((p > 0.0) if eps == 0 else (g < 40.0 * eps))
        g_on, n_on = g[on], self.normal.x.array.reshape(-1, 3)[on]
        if eps > 0:  # d p / d(-g): the logistic function of -g/eps, overflow-free
            e = np.exp(-np.abs(g_on) / eps)
            act = np.where(g_on < 0.0, 1.0 / (1.0 + e), e / (1.0 + e))
        else:
            act = (g_on < 0.0).astype(float)
        act *= self.stiffness
        d_on = n_on if self.closed_form else self.direction.x.array.reshape(-1, 3)[on]
        f = p[on, None] * n_on
        K = -act[:, None, None] * n_on[:, :, None] * d_on[:, None, :]
        if not self.closed_form:  # (a closed form's normal is constant: N = 0)
            K += p[on, None, None] * self.normal_gradient.x.array.reshape(-1, 3, 3)[on]
        return on, f, K

    # -- results -----------------------------------------------------------------------------
    def _owned_gaps(self):
        """(gaps, current positions) of the owned contact points at the last update: the nodes and,
        ``at_points``, the quadrature points of the owned cells too (where the penalty acts)."""
        g, x = self.gap.x.array[: self.num_owned], self.points.x.array.reshape(-1, 3)[: self.num_owned]
        if self.at_points:
            g, x = np.concatenate([g, self._qp_gap]), np.concatenate([x, self._qp_points])
        return g, x

    def max_penetration(self, where=None) -> float:
        """max <-g> over the nodes and, ``at_points``, the quadrature points (mm, all ranks), at the
        last update; ``where``: a callable taking the points' current positions (n, 3) and
        returning a bool mask of those to count (e.g. those over the part region)."""
        g, x = self._owned_gaps()
        if where is not None:
            g = g[np.asarray(where(x), bool)]
        local = float(np.max(-g)) if len(g) else -np.inf
        return max(self.mesh.comm.allreduce(local, op=MPI.MAX), 0.0)

    def contact_force(self) -> np.ndarray:
        """Total force of the tool on the sheet, int k <-g> n dA (N), at the last update."""
        # at_points: the residual's own force, the pressure and normal at the quadrature points
        if not hasattr(self, "_force_forms"):  # compiled once: the scenes ask at every step
            p, n = (self.pressure_ufl(self.u_k, at_points=True), self._qp["normal"]) if self.at_points \
                else (self.pressure, self.normal)
            self._force_forms = [compat.form(p * n[i] * self.dx) for i in range(3)]
        f = [dolfinx.fem.assemble_scalar(form) for form in self._force_forms]
        return np.array([self.mesh.comm.allreduce(fi, op=MPI.SUM) for fi in f])

    def contact_area(self, projected_on=None) -> float:
        """Reference area in contact (g < 0), or its current area projected on the unit
        vector ``projected_on`` (e.g. e_z: the footprint of the contact zone)."""
        active = ufl.conditional(ufl.lt(self._fields()[0], 0.0), 1.0, 0.0)
        if projected_on is None:
            integrand = active
        else:
            e = ufl.as_vector([float(c) for c in projected_on])
            integrand = active * abs(ufl.dot(self.sheet.area_normal(), e))
        a = dolfinx.fem.assemble_scalar(compat.form(integrand * self.dx))
        return self.mesh.comm.allreduce(a, op=MPI.SUM)

    def contact_radius(self, center=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0), within: float = 0.0) -> float:
        """Largest distance from the axis (through ``center``) of a node in contact (g < 0), or
        with ``within`` (mm) of a node nearer the tool than that (g < within); 0 if none."""
        c = np.asarray(center, float)
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        n = self.num_owned
        x = self.points.x.array.reshape(-1, 3)[:n] - c
        r = np.linalg.norm(x - np.outer(x @ a, a), axis=1)
        inside = self.gap.x.array[:n] < within
        local = float(r[inside].max()) if np.any(inside) else 0.0
        return self.mesh.comm.allreduce(local, op=MPI.MAX)

    def output_fields(self):
        """P1 Functions ``contact_pressure`` (MPa) and ``gap`` (mm) for XDMF (refreshed on each call)."""
        if not hasattr(self, "_out"):
            V1 = compat.function_space(self.mesh, "Lagrange", 1)
            self._out = (dolfinx.fem.Function(V1, name="contact_pressure"), dolfinx.fem.Function(V1, name="gap"))
        p1, g1 = self._out
        p1.interpolate(self.pressure)
        g1.interpolate(self.gap)
        return p1, g1

    def step_factors(self, du: np.ndarray, depth: float, scale: float = 1.0) -> np.ndarray:
        """Factors in (0, 1] for the owned nodes' updates du (n_owned, 3): 1, or what brings the node's
        linearised gap g + scale d . du to min(g, 0) - ``depth`` (mm) where it would fall below
        that (``PenetrationLimit``). ``scale``: how far the point where ``update`` evaluates moves
        per unit of du. Uses the gap and direction of the last ``update``."""
        n = self.num_owned
        g = self.gap.x.array[:n]
        d = (self.normal if self.closed_form else self.direction).x.array.reshape(-1, 3)[:n]
        dg = scale * np.einsum("ij,ij->i", d, du)
        floor = np.minimum(g, 0.0) - depth
        deep = np.isfinite(g) & (g + dg < floor)  # there dg < floor - g <= -depth < 0
        f = np.ones(n)
        f[deep] = (floor[deep] - g[deep]) / dg[deep]
        return f

    # -- checks ------------------------------------------------------------------------------
    def penetration_check(self, max_penetration: float):
        """A ``check(u)`` for NonlinearProblem: a message if the penetration exceeds the bound."""
        bound = float(max_penetration)
        if not (math.isfinite(bound) and bound > 0):
            raise ValueError(f"max_penetration must be positive (mm), got {max_penetration!r}")

        def check(u):
            self.update(u)
            g, x = self._owned_gaps()
            i = int(np.argmin(g)) if len(g) else -1
            local = (float(-g[i]), *x[i]) if len(g) else (-np.inf, 0.0, 0.0, 0.0)
            worst = max(self.mesh.comm.allgather(local))
            if not np.isfinite(worst[0]):
                return f"contact with {self.tool!r}: the gap is NaN or infinite"
            if worst[0] > bound:
                return (f"penetration into {self.tool!r} beyond the bound: {worst[0]:.4g} mm > {bound:g} mm "
                        f"at x = ({worst[1]:.4g}, {worst[2]:.4g}, {worst[3]:.4g}) mm "
                        f"(contact pressure {self.stiffness * worst[0]:.4g} MPa; raise the penalty k = "
                        f"{self.stiffness:g} N/mm^3 or lower the load)")
            return None

        return check


def all_checks(*checks):
    """One ``check(u)`` running several (None entries skipped); the first message wins."""
    checks = [c for c in checks if c is not None]

    def check(u):
        for c in checks:
            msg = c(u)
            if msg:
                return msg
        return None

    return check
