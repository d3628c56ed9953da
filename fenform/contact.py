"""Penalty contact of a sheet with a rigid tool (frictionless).

The tool pushes the sheet outward along its normal n with the contact
pressure (per unit *reference* area)

    p_c = k <-g>,        <a> = max(a, 0),

g the signed gap of the current point x = X + u to the tool (``RigidTool``,
g > 0 outside) and k the penalty stiffness (N/mm^3 = MPa/mm). The term added
to the residual R(u; v) = dPi/du . v - loads is the (negative) work of that
load,

    R_c(u; v) = - int k <-g(u)> n . v dA,

i.e. the variation of the penalty energy Pi_c = int k/2 <-g>^2 dA.

Where the gap is evaluated
--------------------------
For P1 sheets on triangles g and n are *nodal* fields: every node of the sheet
is a contact point (node-to-surface), and the contact integral uses the vertex (lumped) quadrature rule
``contact.dx``, so the contact term is exactly node-wise: node i carries the
force k <-g_i> n_i A_i with A_i its share (a third of each adjacent
triangle) of the reference area, and the contact tangent is block diagonal.
That is the robust choice: the alternative tried first, a cell-midpoint
(DG0) gap with the one-point rule of ``sheet.dx``, makes the penalty
stiffness B^T B with B the vertex-to-midpoint averaging, which is
rank-deficient on structured meshes (spurious zero-energy checkerboard modes
of the pressed sheet: Newton stalled on a flat patch). For P2 sheets (and
quadrilaterals) the contact points are the points of a degree-2p rule (the
contact "mass" matrix is integrated exactly): the tool is asked for g, n and
their linearisation at x = X + u there (``at_points``; the Functions live in a
quadrature space, ``compat.quadrature_space``), and <-g> is taken there; not the
degree-3 rule of ``sheet.dx``, whose six points lie on a conic, so that a P2
field vanishing at all of them exists (a singular contact tangent). The nodal
g and n are still kept (outputs, checks, the step limiter). Interpolating the
nodal gap to the points instead, as fenform first did, gives a residual whose
derivative, sum_i phi_i d_i . du_i, is not the linearisation the form takes,
(sum_i phi_i d_i) . (sum_j phi_j du_j): the two agree for a smooth du, not for
a Newton update (the forming scene's P2 tangent was 8 % off, Newton cycled).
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
``Offset`` of it) d differs from n by O(gap x curvature), up to 17 % on the
twisted plate's skirt, and with n in its place Newton converged linearly (0.8
per iteration in the forming scene). The force stays along n: d and N involve the
tool's second derivatives, which jump where the mould's regions meet (its height
is C1 there); a force along d made the residual jump and Newton cycle (measured).
In the linearisation they multiply u - u_k, zero at every assembly. ``jacobian(du, v)`` is that
form, so ``J = ufl.derivative(R_rest, u, du) + contact.jacobian(du, v)``;
``ufl.derivative(R_rest + contact.residual(v), u, du)`` gives the same.

A tool whose gap is a closed form of the position (``Plane.ufl_gap_normal``: linear, with a
constant normal) enters the forms as that closed form instead: exact at every quadrature
point, and no nodal gap, direction or normal gradient to pack into the forms. ``update``
still fills the nodal gap and normal (outputs, checks), not ``direction`` and
``normal_gradient`` (unused).

Shortened Newton steps near the tool (``PenetrationLimit``)
------------------------------------------------------------
A node off the tool carries no contact force and no contact stiffness, so a Newton step moves it as
if the tool were not there: a soft sheet's first step of a load increment threw its nodes deep
into the tool (the forming scene's |R| rose 10-300x in that first iteration), and Newton then
spent several iterations pulling them back. ``PenetrationLimit`` is a step filter for
``NonlinearProblem(step_limiter=...)``: a node whose linearised gap g + d . du would fall more
than ``depth`` below min(g, 0) has its whole update scaled down to reach that depth,
node by node (the others' are left alone). d is ``direction``, the gap's gradient where it is
linearised (P1: within 30 eps of the tool) and the normal n elsewhere; so a node far off a tool
whose gap is not a distance (``GraphTool``) lands near the depth, not exactly at it. Near
convergence the updates are far shorter than ``depth`` and nothing is changed: the converged
state is the plain method's (tested).

Regularised Coulomb friction (``CoulombFriction``)
--------------------------------------------------
A penalty / return-mapping law with history, for a sheet on a rigid tool
(normal pressure p_N = ``contact.pressure_ufl()``, normal n = ``contact.normal``)
or for an interface between two displacement fields on the same mesh (a given
pressure, e.g. a compaction of 0.1 MPa, and a given normal, e.g. the sheet's
current normal). With ``slip`` the relative displacement (u for a static tool,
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
*reference* area, opposing the slip; full sliding is reached after a slip of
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
sliding (irreversible) part of the slip increment, |g_T + (t - (I - n n) t_n)/k_t|,
into ``slip`` (zero while sticking).
Self-contact of a sheet (``SelfContact``)
-----------------------------------------
A membrane has no thickness and no bending stiffness, so nothing stops a fold's two walls
from passing through each other; under a pressure the inverted pocket then inflates (the
forming scene's diaphragm folds did, measured). ``SelfContact`` is a node-to-node penalty:
nodes i, j of the sheet that were at least ``exclude`` contact distances apart in the
reference configuration (not neighbours) and have come closer than the contact distance
r_ij = (r_i + r_j)/2, r_i = max(thickness, reach x h_i) (h_i the mean reference length of the
edges at node i), push each other apart. Node i carries, per unit reference area,

    f_i = sum_j k ramp((r_ij - d_ij)/2) n_ij,      n_ij = (x_i - x_j)/d_ij,  d_ij = |x_i - x_j|,

each node pressed against the *midpoint* of the pair (a plane halfway between them), with
ramp the C1 penalty ramp (quadratic over the first ``smoothing`` mm of penetration, then
linear: ramp(s) = s^2/(2 eps) below eps, s - eps/2 above). With reach >= 1 every point of a
triangle is within r of one of its vertices (its circumradius is below h/sqrt(3) for
the near-equilateral triangles of gmsh): a node cannot pass between the nodes of the
other wall; the walls of a closed fold stay about r apart (a mesh-size gap, not the
stack's thickness, unless the mesh is finer than the thickness). The pairs are found at every
``update`` from all nodes' current positions (gathered on every rank: a few 10^4 nodes) among
the candidates of a k-d tree search, the pairs closer than (1 + ``skin``) r_ij (a Verlet list,
searched again once a vertex i has moved more than skin r_i / 2 since: the same pairs as a search
at every update, taken in one order); the residual is exact at each iterate. Its tangent is node-wise: node i's own
motion with the pair's midpoint held (K_i = sum_j [-k ramp' n n + p (I - n n)/s], s = d/2),
exact when the two walls move symmetrically and a factor 1/2 short (linear convergence at
1/2) when the partner is held; the coupling of i and j would need matrix entries outside
the mesh's sparsity. The term is the UFL form - (f + K (u - u_k)) . v over the vertex rule,
so it goes wherever ``PenaltyContact.residual`` does (dynamic and quasi-static drivers).
On a P2 sheet the contact points are the triangles' vertices (the vertex rule reads a P2 field
at its vertex nodes only): the pairs, distances and node spacings are those of the vertex mesh,
as for P1, and the edges' midpoint nodes carry no self-contact force. Under a consistent
pressure load (``Sheet.pressure_virtual_work``, which loads the midpoints of a flat P2 triangle
only) the midpoints of a wall resting on another sag between its held vertices (by 0.15-0.2 mm
of a 0.6 mm contact distance in a patch with unit cells: the walls do not cross, tested); a
nodal rule with positive weights at the midpoints would hold them too (not in FFCx).
"""

from __future__ import annotations

import math

import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat

__all__ = ["PenaltyContact", "PenetrationLimit", "SelfContact", "CoulombFriction", "all_checks"]


def _check_number(name: str, value, unit: str, positive: bool) -> float:
    """float(value), finite and > 0 (``positive``) or >= 0; a ValueError naming ``name`` otherwise."""
    bound = "positive" if positive else "non-negative"
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a {bound} number ({unit}), got {value!r}") from None
    if not (math.isfinite(x) and (x > 0 if positive else x >= 0)):
        raise ValueError(f"{name} must be {bound} and finite ({unit}), got {value!r}")
    return x


def _check_stiffness(stiffness) -> float:
    return _check_number("contact stiffness", stiffness, "N/mm^3", positive=True)


def _positions_at(contact, u):
    """A contact's refresh prologue: u (default the sheet's) must be the sheet's displacement;
    stores u_k = u and returns the current node positions (n, 3) in ``contact.points``."""
    u = contact.u if u is None else u
    if u is not contact.u:
        raise ValueError(f"{type(contact).__name__}.update: u must be the sheet's displacement Function")
    contact.u_k.x.array[:] = u.x.array
    X = getattr(contact, "_nodes_X", None)
    if X is None:
        contact._nodes_X = X = _reference_nodes(contact.sheet, contact.points.function_space)
    if X is False:
        contact.points.interpolate(contact._position)
    else:  # x = X + u at the nodes: no interpolation (6 per Newton iterate in the forming scene)
        np.add(X, u.x.array, out=contact.points.x.array)
    return contact.points.x.array.reshape(-1, 3)


def _reference_nodes(sheet, V):
    """The reference positions X of the nodes of V (flat: z = 0), as V's array, when V numbers its
    nodes as the sheet's displacement does (then x = X + u node by node); else False."""
    W = sheet.V
    if V.dofmap.index_map_bs != 3 or V.dofmap.index_map_bs != W.dofmap.index_map_bs or \
            V.dofmap.index_map.size_local != W.dofmap.index_map.size_local or \
            V.dofmap.index_map.num_ghosts != W.dofmap.index_map.num_ghosts or \
            not np.array_equal(compat.dofmap_array(V), compat.dofmap_array(W)):
        return False
    n = W.dofmap.index_map.size_local + W.dofmap.index_map.num_ghosts
    # (n, 3) padded with zeros for a flat (gdim 2) mesh: the flat sheet's X = (X1, X2, 0)
    return np.array(W.tabulate_dof_coordinates()[:n], dtype=float).reshape(-1)


class _Penalty:
    """The penalty stiffness k (N/mm^3) of a contact, a Constant ``_k`` in its forms: the property
    ``stiffness`` checks a new value and tells the contact (``_stiffness_changed``)."""

    @property
    def stiffness(self) -> float:
        return float(self._k.value)

    @stiffness.setter
    def stiffness(self, value):
        self._k.value = _check_stiffness(value)
        self._stiffness_changed()

    def _stiffness_changed(self):
        pass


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
        stiffness, and with an unstressed sheet just touching (zero tangential
        stiffness) it made the first Newton steps of the forming scene diverge; once
        the sheet is taut it restores quadratic convergence. May be switched at any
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
        self.dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 1, "quadrature_rule": "vertex"}) \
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
        p, n = (self.pressure_ufl(self.u_k, at_points=True), self._qp["normal"]) if self.at_points \
            else (self.pressure, self.normal)
        f = [dolfinx.fem.assemble_scalar(compat.form(p * n[i] * self.dx)) for i in range(3)]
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

    def contact_radius(self, center=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)) -> float:
        """Largest distance from the axis (through ``center``) of a node in contact (g < 0)."""
        c = np.asarray(center, float)
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        n = self.num_owned
        x = self.points.x.array.reshape(-1, 3)[:n] - c
        r = np.linalg.norm(x - np.outer(x @ a, a), axis=1)
        inside = self.gap.x.array[:n] < 0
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


class PenetrationLimit:
    """A Newton step filter (``NonlinearProblem(step_limiter=...)``, module docstring): no node of
    the sheet moves more than ``depth`` (mm) deeper into the tool of any of ``contacts`` in one
    Newton step, by its linearised gap; a node that would has its whole update scaled down.

    ``block_size``: components of the unknown per node, the first three the sheet's displacement
    (3; 6 for ``LayeredSheet``'s (u, w), whose slip w is then scaled with its node); the unknown
    must number its nodes as the contacts' sheet does. ``limited`` counts the shortened node
    updates, ``limited_iterations`` the Newton iterations with one (this rank's).
    """

    def __init__(self, contacts, depth: float, block_size: int = 3):
        contacts = list(contacts)
        if not contacts or not all(isinstance(c, PenaltyContact) for c in contacts):
            raise ValueError(f"PenetrationLimit needs one or more PenaltyContact, got {contacts!r}")
        if len({c.num_owned for c in contacts}) != 1:
            raise ValueError("PenetrationLimit: the contacts must be on one sheet")
        self.depth = _check_number("penetration limit depth", depth, "mm", positive=True)
        if block_size not in (3, 6):
            raise ValueError(f"block_size must be 3 or 6, got {block_size!r}")
        self.contacts, self.block_size = contacts, block_size
        self.limited = 0
        self.limited_iterations = 0

    def __call__(self, du: np.ndarray, scale: float = 1.0) -> bool:
        """Shorten du (this rank's owned entries of the update, changed in place); whether it did."""
        n = self.contacts[0].num_owned
        if du.size != n * self.block_size:
            raise ValueError(f"PenetrationLimit: the update has {du.size} owned entries, the contacts' sheet "
                             f"{n} nodes of {self.block_size}")
        if not du.flags.c_contiguous:  # a reshaped copy would lose the edit
            raise ValueError("PenetrationLimit: the update must be a contiguous array (it is changed in place)")
        nodes = du.reshape(n, self.block_size)
        f = np.ones(n)
        for c in self.contacts:
            np.minimum(f, c.step_factors(nodes[:, :3], self.depth, scale), out=f)
        short = np.flatnonzero(f < 1.0)
        if len(short) == 0:
            return False
        nodes[short] *= f[short, None]
        self.limited += len(short)
        self.limited_iterations += 1
        return True


def _ramp(s, eps):
    """The C1 penalty ramp and its derivative: 0 below 0, s^2/(2 eps) up to eps, s - eps/2 above."""
    if eps <= 0:
        return np.maximum(s, 0.0), (s > 0).astype(float)
    r = np.where(s <= 0, 0.0, np.where(s < eps, 0.5 * s * s / eps, s - 0.5 * eps))
    dr = np.clip(s / eps, 0.0, 1.0)
    return r, dr


class SelfContact(_Penalty):
    """Node-to-node penalty self-contact of a triangle sheet (module docstring).

    Parameters
    ----------
    sheet: a ``Sheet`` on triangles; contact acts on ``sheet.u``. For P2 sheets the contact
        points are the triangles' vertices (the vertex rule, with its weights, the areas A_i; the
        edges' midpoint nodes carry no self-contact force): the mesh of the vertices, as for P1.
    stiffness: k > 0 (N/mm^3): the pair pressure k ramp((r - d)/2) per unit reference area.
    reach: the contact distance as a multiple of the local node spacing h_i (>= 1 keeps a node
        from passing between the other wall's nodes).
    thickness: the smallest contact distance (mm), e.g. the sheet's physical thickness.
    exclude: nodes closer than ``exclude`` x r_ij in the reference configuration never interact
        (the sheet's own neighbours; > 1).
    smoothing: eps >= 0 (mm), the length of the quadratic start of the ramp.
    skin: the margin of the pairs' Verlet list, as a fraction of the contact distance, 0 <= skin <
        exclude - 1 (default 0.5): the candidates are the pairs closer than (1 + skin) r_ij at a k-d
        tree search, searched again once a vertex i has moved skin x r_i / 2; 0 searches at every
        update. ``searches`` counts the searches.

    Pass ``add_jacobian`` as ``NonlinearProblem(jacobian_terms=...)`` (``Dynamic`` and
    ``QuasiStatic`` take it too) for the consistent tangent: the UFL term carries the
    node-wise tangent with the pair's midpoint held; ``add_jacobian`` turns it into the exact
    one, adding the coupling of the two nodes of every pair to the matrix (entries outside the
    mesh's sparsity, allocated as pairs appear). Without it Newton still converges, linearly:
    by 1/2 per iteration where the partner is held (the patch test: 40 iterations), and
    hardly at all where both nodes of a pair move together.

    After ``update(u)``: ``force`` (nodal f, MPa), ``stiffness_matrix`` (nodal K = df/dx with the
    midpoint held, row by row), ``max_overlap()``, ``nodes_in_contact()``, ``region()``.
    """

    def __init__(self, sheet, stiffness, reach: float = 1.0, thickness: float = 0.0, exclude: float = 1.6,
                 smoothing: float = 0.0, skin: float = 0.5):
        from scipy.spatial import cKDTree  # noqa: F401 (fail here, not at the first update)

        if sheet.degree not in (1, 2) or compat.cell_type_name(sheet.mesh) != "triangle":
            raise ValueError("SelfContact: P1 or P2 triangle sheets only (the node-wise vertex rule)")
        self._k = dolfinx.fem.Constant(sheet.mesh, PETSc.ScalarType(_check_stiffness(stiffness)))
        self.reach = _check_number("self-contact reach", reach, "x node spacing", positive=True)
        self.thickness = _check_number("self-contact thickness", thickness, "mm", positive=False)
        self.exclude = _check_number("self-contact exclude", exclude, "x contact distance", positive=True)
        if not self.exclude > 1.0:
            raise ValueError(f"self-contact exclude must be above 1 (x contact distance), got {exclude!r}")
        self.smoothing = _check_number("self-contact smoothing", smoothing, "mm", positive=False)
        self.skin = skin  # (no candidate list yet)
        self.sheet, self.mesh, self.u = sheet, sheet.mesh, sheet.u
        comm = self.mesh.comm
        V = sheet.V
        self.dx = ufl.dx(domain=self.mesh, metadata={"quadrature_degree": 1, "quadrature_rule": "vertex"})
        self.force = dolfinx.fem.Function(V, name="self_contact_force")
        Q9 = compat.function_space(self.mesh, "Lagrange", sheet.degree, (9,))
        self.stiffness_matrix = dolfinx.fem.Function(Q9, name="self_contact_stiffness")
        self.points = dolfinx.fem.Function(V, name="self_contact_points")
        self.u_k = dolfinx.fem.Function(V, name="u_at_self_contact_update")
        self._position = compat.expression(sheet.position(), V)
        # nodes are V's blocks; the 9-component field has its own numbering
        vdofs = compat.dofmap_array(V)
        imap = V.dofmap.index_map
        self.num_owned = imap.size_local
        nloc = imap.size_local + imap.num_ghosts
        self._to_q9 = _node_map(V, Q9)
        self._global = np.asarray(imap.local_to_global(np.arange(nloc, dtype=np.int32)), dtype=np.int64)
        # the global indices of every rank's owned nodes, in the order ``_gather_owned`` receives them
        self._gathered_ids = np.concatenate(comm.allgather(self._global[:self.num_owned]))
        n_global = imap.size_global
        # the reference positions and the mean reference edge length at every node, on every rank
        # (from the owned cells of all ranks: the same numbers serially and in parallel)
        X = V.tabulate_dof_coordinates()[:nloc]
        ncell = self.mesh.topology.index_map(2).size_local
        local_cells = vdofs[:ncell, :3]  # the vertices (Lagrange numbers a cell's vertices first)
        # the contact points: the vertex nodes (for P1 every node), local and by global index
        self._vertices = np.unique(vdofs[:, :3])
        is_vertex = np.zeros(nloc, bool)
        is_vertex[self._vertices] = True
        self._vertices_all = np.flatnonzero(self._gather_owned(is_vertex[:, None].astype(float))[:, 0] > 0.5)
        cells = self._global[local_cells]
        edges = np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]])  # (3 ncell, 2)
        Xc = X[local_cells]
        length = np.linalg.norm(Xc[:, [0, 1, 2]] - Xc[:, [1, 2, 0]], axis=2).T.reshape(-1)  # same order
        edges = np.concatenate(comm.allgather(edges))
        length = np.concatenate(comm.allgather(length))
        total = np.bincount(edges.ravel(), weights=np.repeat(length, 2), minlength=n_global)
        count = np.bincount(edges.ravel(), minlength=n_global)
        spacing = total / np.maximum(count, 1)  # every edge twice over its two cells: the mean is unchanged
        self.radius_all = np.maximum(self.thickness, self.reach * spacing)  # r_i, by global node index
        self.X_all = self._gather_owned(X)
        # the vertex rule's nodal areas A_i (the weight of node i's force)
        area = dolfinx.fem.petsc.assemble_vector(compat.form(ufl.dot(ufl.TestFunction(V), ufl.as_vector(
            [1.0, 0.0, 0.0])) * self.dx))
        area.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self._area = area.getArray()[0::3].copy()  # owned nodes
        area.destroy()
        self._pairs = (np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3, 3)))
        # the candidate pairs of the last k-d tree search (a Verlet list): searched again once a
        # vertex i has moved skin x r_i / 2 (the search was 40 % of the forming scene's self-contact time)
        # the search's classes of the vertices' r (by global index; other nodes: class 0, unused): class c
        # holds r_min 1.5^c <= r < r_min 1.5^(c + 1); its largest r
        self._radius_class = np.zeros(len(self.radius_all), dtype=np.int64)
        self._class_radius = {}
        r_v = self.radius_all[self._vertices_all]
        if len(r_v):
            c_v = np.maximum(np.floor(np.log(r_v / r_v.min()) / np.log(1.5)), 0).astype(np.int64)
            self._radius_class[self._vertices_all] = c_v
            self._class_radius = {int(c): float(r_v[c_v == c].max()) for c in np.unique(c_v)}
        self._x_search, self.searches = None, 0
        self._constrained = {}
        #: the block size of the matrix ``add_jacobian`` adds to: 3 (the sheet's own space), or
        #: that of an unknown whose blocks start with the sheet's displacement (the forming scene's
        #: ``coulomb`` interface: 6, the stack's displacement and the preform's slip)
        self.block_size = 3
        self.updates = 0
        self.update(self.u)

    def _gather_owned(self, values):
        """(n_global, 3) array of the owned rows of every rank, by global node index (on every rank)."""
        comm = self.mesh.comm
        n = self.num_owned
        vals = np.concatenate(comm.allgather(np.ascontiguousarray(values[:n])))
        out = np.empty((self.sheet.V.dofmap.index_map.size_global, values.shape[1]))
        out[self._gathered_ids] = vals
        return out

    @property
    def skin(self) -> float:
        """The Verlet list's margin as a fraction of the contact distance, 0 <= skin < exclude - 1;
        setting it discards the list (the next update searches)."""
        return self._skin

    @skin.setter
    def skin(self, value):
        s = _check_number("self-contact skin", value, "x contact distance", positive=False)
        if not s < self.exclude - 1.0:
            raise ValueError(f"self-contact skin must be below exclude - 1 = {self.exclude - 1.0:g} (else a "
                             f"smooth sheet's own neighbours become candidates), got {value!r}")
        self._skin, self._cand = s, None

    def _candidates(self, x, x_all):
        """The pairs (i local, j global) that may be in contact while no vertex i has moved more than
        skin x r_i / 2 from the positions of this search:
        now closer than (1 + skin) r_ij, and not excluded (reference distance at least ``exclude``
        x r_ij: fixed). With skin < exclude - 1 the pairs of a smooth, unfolded sheet (d >= |X_i - X_j|
        where it is stretched) are no candidates: the list holds the folds' pairs only."""
        from scipy.spatial import cKDTree

        vl, va = self._vertices, self._vertices_all
        grow = 1.0 + self.skin
        # by classes of r (factors of 1.5): two classes are searched within grow x the mean of their
        # largest r, not every pair within grow x the largest r of all (the forming scene's spacing
        # grows to 2.5 h at the rim: one search found 5x as many pairs, its own mesh's neighbours)
        cls_l, cls_a = self._radius_class[self._global[vl]], self._radius_class[va]
        classes = np.unique(self._radius_class[va])
        members_a = {b: va[cls_a == b] for b in classes}
        trees_a = {b: cKDTree(x_all[members_a[b]]) for b in classes}
        found = []
        for a in classes:
            ia = vl[cls_l == a]
            if not len(ia):
                continue
            tree = cKDTree(x[ia])
            for b in classes:
                r = grow * 0.5 * (self._class_radius[a] + self._class_radius[b])
                near = tree.sparse_distance_matrix(trees_a[b], r, output_type="ndarray")
                found.append((ia[near["i"]], members_a[b][near["j"]], near["v"]))
        if found:
            i, j, d = (np.concatenate(c) for c in zip(*found))
        else:
            i, j, d = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        gi = self._global[i]
        r_ij = 0.5 * (self.radius_all[gi] + self.radius_all[j])
        keep = (gi != j) & (d < grow * r_ij) & \
            (np.linalg.norm(self.X_all[gi] - self.X_all[j], axis=1) >= self.exclude * r_ij)
        self._cand = (i[keep], j[keep], r_ij[keep])
        self._x_search = x_all.copy()
        self.searches += 1

    def update(self, u=None):
        """Pairs, forces and node-wise tangent at the current nodes x = X + u; stores u_k = u."""
        x = _positions_at(self, u)
        x_all = self._gather_owned(x)
        n_loc = len(x)
        f = np.zeros((n_loc, 3))
        K = np.zeros((n_loc, 3, 3))
        # a new k-d tree search only when some vertex i (of any rank: x_all is everyone's) has moved
        # more than skin r_i / 2 since the last: until then a pair closer than r_ij (<= its distance
        # at the search less skin (r_i + r_j) / 2 = skin r_ij) is a candidate
        va = self._vertices_all
        if self._cand is None or np.any(np.einsum("ij,ij->i", dx := x_all[va] - self._x_search[va], dx)
                                        > (0.5 * self.skin * self.radius_all[va]) ** 2):
            self._candidates(x, x_all)
        i, j, r_ij = self._cand
        d = np.linalg.norm(x[i] - x_all[j], axis=1)
        keep = np.flatnonzero((d < r_ij) & (d > 0))
        keep = keep[np.lexsort((j[keep], i[keep]))]  # one order, whichever search found them
        i, j, d, r_ij = i[keep], j[keep], d[keep], r_ij[keep]
        k = self.stiffness
        n = (x[i] - x_all[j]) / d[:, None]
        ramp, dramp = _ramp(0.5 * (r_ij - d), self.smoothing)
        p = k * ramp
        nn = n[:, :, None] * n[:, None, :]
        # df_i/dx_i of the pair with x_j held: the midpoint-held tangent is twice it
        K_pair = -0.5 * k * dramp[:, None, None] * nn + (p / d)[:, None, None] * (np.eye(3) - nn)
        np.add.at(f, i, p[:, None] * n)
        np.add.at(K, i, 2.0 * K_pair)
        owned = i < self.num_owned
        self._pairs = (i[owned], j[owned], K_pair[owned])
        self.force.x.array[:] = f.reshape(-1)
        self.stiffness_matrix.x.array.reshape(-1, 9)[self._to_q9] = K.reshape(-1, 9)
        self.updates += 1

    def _K(self):
        return ufl.as_matrix([[self.stiffness_matrix[3 * a + b] for b in range(3)] for a in range(3)])

    def residual(self, v):
        """The term to add to R(u; v): - int (f + K (u - u_k)) . v dA (exact at u = u_k)."""
        return -ufl.dot(self.force + ufl.dot(self._K(), self.u - self.u_k), v) * self.dx

    def jacobian(self, du, v):
        """Its node-wise tangent (midpoints held) - int (K du) . v dA; = ufl.derivative(residual(v), u, du)."""
        return -ufl.dot(ufl.dot(self._K(), du), v) * self.dx

    def add_jacobian(self, A, scale: float = 1.0, bcs=()):
        """Make the assembled tangent ``A`` (of ``residual`` times ``scale``) exact: for every pair
        (i, j) of the last update, B = scale A_i df_i/dx_i (x_j held) added at (i, i) and (i, j)
        (the residual -f_i A_i depends on x_i - x_j). Rows of the dofs of ``bcs`` are left alone."""
        # the flush is collective: every rank takes part, with pairs or without
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        A.assemblyBegin(PETSc.Mat.AssemblyType.FLUSH)
        A.assemblyEnd(PETSc.Mat.AssemblyType.FLUSH)
        i, j, K_pair = self._pairs
        if not len(i):
            return
        bs = self.block_size
        key = tuple(id(bc) for bc in bcs)
        if key not in self._constrained:
            mask = np.zeros(bs * len(self._global), bool)
            for bc in bcs:
                mask[compat.bc_dofs(bc)] = True
            self._constrained[key] = mask
        free = ~self._constrained[key]
        B = scale * self._area[i][:, None, None] * K_pair
        idx = PETSc.IntType
        comp = np.arange(3, dtype=idx)
        self._grow_pattern(A, i, j, free)
        for q in range(len(i)):
            keep = free[bs * i[q] + comp]
            if not keep.any():
                continue
            rows = (bs * self._global[i[q]] + comp)[keep].astype(idx)
            cols = np.concatenate([bs * self._global[i[q]] + comp, bs * j[q] + comp]).astype(idx)
            block = B[q][keep]
            A.setValues(rows, cols, np.hstack([block, block]), addv=PETSc.InsertMode.ADD_VALUES)

    def _grow_pattern(self, A, i, j, free):
        """Once a pair (i, j) falls outside ``A``'s sparsity, give every candidate pair of the Verlet
        list a (zero) block there too: the pattern grows in one step, not pair by pair, and a
        new pattern costs a fresh symbolic factorisation (h = 4 mm on 2 ranks: 221 of 610
        factorisations before). Entries once added stay; the keys of the pairs with blocks are kept
        on the matrix itself (a PETSc attribute: it lives and dies with the matrix)."""
        n_global = len(self.radius_all)
        name = f"fenform_self_contact_pattern_{id(self)}"
        known = A.getAttr(name)
        if known is None:
            known = np.zeros(0, np.int64)
        keys = self._global[i] * n_global + j
        if np.all(np.isin(keys, known)):
            return
        ci, cj, _ = self._cand
        own = ci < self.num_owned
        ci, cj = ci[own], cj[own]
        ckeys = self._global[ci] * n_global + cj
        fresh = np.flatnonzero(~np.isin(ckeys, known))
        bs, idx = self.block_size, PETSc.IntType
        comp = np.arange(3, dtype=idx)
        for q in fresh:
            keep = free[bs * ci[q] + comp]
            if keep.any():
                rows = (bs * self._global[ci[q]] + comp)[keep].astype(idx)
                A.setValues(rows, (bs * cj[q] + comp).astype(idx), np.zeros((len(rows), 3)),
                            addv=PETSc.InsertMode.ADD_VALUES)
        A.setAttr(name, np.union1d(known, np.concatenate([ckeys, keys])))

    def max_overlap(self) -> float:
        """The largest nodal self-contact pressure |f| (MPa) over all ranks, at the last update."""
        f = self.force.x.array.reshape(-1, 3)[: self.num_owned]
        local = float(np.linalg.norm(f, axis=1).max()) if len(f) else 0.0
        return self.mesh.comm.allreduce(local, op=MPI.MAX)

    def _touching(self):
        """Mask of the owned nodes pushed by at least one pair, at the last update."""
        return np.any(self.force.x.array.reshape(-1, 3)[: self.num_owned] != 0, axis=1)

    def nodes_in_contact(self) -> int:
        """Number of nodes (all ranks) pushed by at least one pair, at the last update."""
        return self.mesh.comm.allreduce(int(np.count_nonzero(self._touching())), op=MPI.SUM)

    def region(self):
        """The bounding box (xmin, xmax, ymin, ymax, zmin, zmax) of the current positions of the
        nodes in self-contact (all ranks), or None if there are none: where the folds are."""
        x = self.points.x.array.reshape(-1, 3)[: self.num_owned][self._touching()]
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        if len(x):
            lo, hi = x.min(axis=0), x.max(axis=0)
        # element-wise over the ranks (buffer reductions: the pickled ones do not compare arrays)
        self.mesh.comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
        self.mesh.comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
        if not np.all(np.isfinite(lo)):
            return None
        return [float(c) for pair in zip(lo, hi) for c in pair]

    def output_fields(self):
        """The P1 Function ``self_contact_pressure`` |f| (MPa) for XDMF (refreshed on each call)."""
        if not hasattr(self, "_out"):
            out = dolfinx.fem.Function(compat.function_space(self.mesh, "Lagrange", 1), name="self_contact_pressure")
            self._out = (out, compat.expression(ufl.sqrt(ufl.dot(self.force, self.force)), out.function_space))
        out, expr = self._out
        out.interpolate(expr)
        return out


class NodalContacts:
    """Tool, wall and self-contact of a P1 triangle sheet as one node-wise term of the residual,

        - int (f + K (u - u_k)) . v dA   (vertex rule),

    f = sum of the contacts' nodal forces per area and K their node-wise tangents
    (``PenaltyContact.nodal_terms``; a ``SelfContact``'s ``force`` and ``stiffness_matrix``), u_k the
    displacement at the last ``update``. With the vertex rule each contact's own form is node-wise
    already, so the sum is the same residual and tangent (to round-off), but one term packs 15
    numbers per node instead of each contact its own, and the penalty ramp (a softplus: an
    exponential and a logarithm at every vertex of every cell, for every contact) is evaluated
    once per node in NumPy, not in the kernels (the forming scene at h = 4 mm, serially: the
    tangent of the tool and the four walls took 21 ms of 75, their residual 20 of 27, measured).
    A ``SelfContact``'s pair coupling still goes in through its ``add_jacobian``.

    ``update(u)`` refreshes every contact at u and then the sums (call it where each contact's
    ``update`` would be called: before every assembly). The term is exact at u = u_k only (a plane's
    closed-form gap, exact at any u in ``PenaltyContact.residual``, is linearised here too), and a
    contact's ``stiffness`` or ``smoothing`` changed acts from the next ``update``.
    """

    def __init__(self, contacts, self_contact=None):
        self.contacts = list(contacts)
        if not all(isinstance(c, PenaltyContact) for c in self.contacts):
            raise ValueError(f"NodalContacts: contacts must be PenaltyContact, got {self.contacts!r}")
        if self_contact is not None and not isinstance(self_contact, SelfContact):
            raise ValueError(f"NodalContacts: self_contact must be a SelfContact or None, got {self_contact!r}")
        self.self_contact = self_contact
        bodies = self.contacts + ([self_contact] if self_contact is not None else [])
        if not bodies:
            raise ValueError("NodalContacts needs at least one contact")
        sheet = bodies[0].sheet
        if any(b.sheet is not sheet for b in bodies):
            raise ValueError("NodalContacts: all contacts must be on one sheet")
        if sheet.degree != 1 or compat.cell_type_name(sheet.mesh) != "triangle":
            raise ValueError("NodalContacts: P1 triangle sheets only (node-wise contact forms)")
        self.sheet, self.u = sheet, sheet.u
        V = sheet.V
        self.dx = ufl.dx(domain=sheet.mesh, metadata={"quadrature_degree": 1, "quadrature_rule": "vertex"})
        self.force = dolfinx.fem.Function(V, name="contact_force")
        self.stiffness_matrix = dolfinx.fem.Function(compat.function_space(sheet.mesh, "Lagrange", 1, (9,)),
                                                     name="contact_stiffness")
        self.u_k = dolfinx.fem.Function(V, name="u_at_nodal_contact_update")
        self._to_q9 = _node_map(V, self.stiffness_matrix.function_space)
        # node i of a contact's spaces is node m[i] of V (a PenaltyContact numbers the nodes of its
        # gap, normal and normal-gradient spaces alike)
        self._maps = [_node_map(c.gap.function_space, V) for c in self.contacts]
        self.update(self.u)

    def update(self, u=None):
        """Refresh every contact at u (the sheet's displacement), then the summed f and K; u_k = u."""
        u = self.u if u is None else u
        for c in self.contacts:
            c.update(u)
        if self.self_contact is not None:
            self.self_contact.update(u)
        self.refresh()

    def refresh(self):
        """The summed f and K from the contacts' last updates (u_k = the sheet's displacement now)."""
        self.u_k.x.array[:] = self.u.x.array
        nloc = len(self.u.x.array) // 3
        f = np.zeros((nloc, 3))
        K = np.zeros((nloc, 9))
        for c, to_v in zip(self.contacts, self._maps):
            on, fc, Kc = c.nodal_terms()  # by the contact's own node numbering
            idx = to_v[on]
            f[idx] += fc
            K[idx] += Kc.reshape(-1, 9)
        if self.self_contact is not None:
            sc = self.self_contact
            f += sc.force.x.array.reshape(-1, 3)
            K += sc.stiffness_matrix.x.array.reshape(-1, 9)[sc._to_q9]
        self.force.x.array[:] = f.reshape(-1)
        self.stiffness_matrix.x.array.reshape(-1, 9)[self._to_q9] = K

    def residual(self, v):
        """The term to add to R(u; v): - int (f + K (u - u_k)) . v dA (exact at u = u_k)."""
        Km = ufl.as_matrix([[self.stiffness_matrix[3 * a + b] for b in range(3)] for a in range(3)])
        return -ufl.dot(self.force + ufl.dot(Km, self.u - self.u_k), v) * self.dx


def _node_map(V, W):
    """Index array m with node i of V (a block of its dofs, ghosts included) node m[i] of W (the same
    mesh and degree, another block size)."""
    vd, wd = compat.dofmap_array(V), compat.dofmap_array(W)
    m = np.full(V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts, -1, dtype=np.int64)
    m[vd.ravel()] = wd.ravel()
    if np.any(m < 0):
        raise ValueError("_node_map: a node of V is in no cell")
    return m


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
            dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 1, "quadrature_rule": "vertex"}) \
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
