"""Kinematics of a thin sheet: a 2D mesh carrying a 3-component displacement.

The reference mid-surface X is either *flat* (a mesh of the plane, gdim = 2,
reference normal e_z) or *curved* (a 2D manifold mesh in 3D, gdim = 3). With
an orthonormal tangent frame P = [e1 e2] of the reference surface the
deformation gradient of the mid-surface is the 3x2 matrix

    F = (I + grad u) P,        C = F^T F  (2x2, right Cauchy-Green),

so every energy written as a function of C (and of the reference fibre
direction a0 expressed in the same frame) is objective by construction and
independent of which orthonormal frame is chosen in each cell.

Notation follows the fenform design notes (docs/design.md section 3).
"""

from __future__ import annotations

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat


def _normalize(v):
    return v / ufl.sqrt(ufl.dot(v, v))



def vertex_dx(mesh):
    """The cell measure with the vertex quadrature rule (degree 1): integrals as sums over the
    nodes, each with a third of its cells' areas (P1). Lumps a mass or a penalty to the nodes:
    node-wise contact, lumped mass, the coulomb interface."""
    return ufl.dx(domain=mesh, metadata={"quadrature_degree": 1, "quadrature_rule": "vertex"})

class Sheet:
    """A sheet body: mesh, displacement space and the kinematic quantities as UFL.

    Parameters
    ----------
    mesh:
        A triangle/quadrilateral mesh, flat (gdim 2) or a manifold in 3D (gdim 3).
    degree:
        Polynomial degree of the Lagrange displacement (1 or 2).
    fibre:
        Reference fibre direction a0. For a flat sheet, either an angle in
        radians from the x axis (float or UFL scalar) or a 2-vector; for a curved
        sheet a 3-vector tangent to the reference surface. ``None`` means the
        x axis (flat) or the first tangent direction of the frame (curved).
    quadrature_degree:
        Degree of the quadrature rule of ``sheet.dx`` (default 2*degree - 1:
        one point per P1 triangle, where F is constant; six for P2). UFL's
        own estimate for the non-polynomial energies is needlessly high.
    normal:
        Curved sheets only: a 3-vector field giving the side of the reference
        surface that counts as "up" (the cell normal is flipped where it points
        the other way). Default: the +z side.
    """

    def __init__(self, mesh, degree: int = 1, fibre=None, normal=None, quadrature_degree: int | None = None):
        if degree not in (1, 2):
            raise ValueError(f"degree must be 1 or 2, got {degree!r}")
        tdim, gdim = mesh.topology.dim, mesh.geometry.dim
        if tdim != 2:
            raise ValueError(f"a sheet needs a 2D (surface) mesh, got topological dimension {tdim}")
        self.mesh = mesh
        self.degree = degree
        self.flat = gdim == 2
        self.V = compat.function_space(mesh, "Lagrange", degree, (3,))
        self.u = dolfinx.fem.Function(self.V, name="u")
        self.X = ufl.SpatialCoordinate(mesh)
        q = 2 * degree - 1 if quadrature_degree is None else int(quadrature_degree)
        self.dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": q})
        # loads: x.(f1 x f2) is of degree 3p - 2 on a straight cell, integrated exactly
        self.dx_load = ufl.dx(domain=mesh, metadata={"quadrature_degree": max(q, 3 * degree - 2)})

        if self.flat:
            self.P = ufl.as_matrix([[1.0, 0.0], [0.0, 1.0]])
            self.N0 = ufl.as_vector([0.0, 0.0, 1.0])
        else:
            Jg = ufl.Jacobian(mesh)  # 3x2, columns tangent to the cell
            t0 = ufl.as_vector([Jg[i, 0] for i in range(3)])
            t1 = ufl.as_vector([Jg[i, 1] for i in range(3)])
            n = _normalize(ufl.cross(t0, t1))
            up = ufl.as_vector([0.0, 0.0, 1.0]) if normal is None else normal
            n = ufl.conditional(ufl.ge(ufl.dot(n, up), 0.0), 1.0, -1.0) * n
            e1 = _normalize(t0)
            e2 = ufl.cross(n, e1)
            self.N0 = n
            self.P = ufl.as_matrix([[e1[i], e2[i]] for i in range(3)])  # 3x2
        self.a0 = self._reference_fibre(fibre)

    # -- reference fibre -----------------------------------------------------------
    def _reference_fibre(self, fibre):
        """a0 as a unit 2-vector in the tangent frame."""
        if self.flat:
            if fibre is None:
                return ufl.as_vector([1.0, 0.0])
            if isinstance(fibre, (int, float)) or (hasattr(fibre, "ufl_shape") and fibre.ufl_shape == ()):
                return ufl.as_vector([ufl.cos(fibre), ufl.sin(fibre)])
            return _normalize(ufl.as_vector([fibre[0], fibre[1]]))
        if fibre is None:
            return ufl.as_vector([1.0, 0.0])
        a3 = ufl.as_vector([fibre[i] for i in range(3)])
        return _normalize(ufl.dot(ufl.transpose(self.P), a3))

    @property
    def b0(self):
        """Reference in-plane direction across the fibres (a0 rotated by +90 degrees)."""
        return ufl.as_vector([-self.a0[1], self.a0[0]])

    # -- kinematics as UFL of a displacement (default: the sheet's own) ------------
    def F(self, u=None):
        """Mid-surface deformation gradient, 3x2 in the reference tangent frame."""
        u = self.u if u is None else u
        if self.flat:
            Fx = ufl.as_matrix([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]) + ufl.grad(u)
            return Fx
        return (ufl.Identity(3) + ufl.grad(u)) * self.P

    def C(self, u=None):
        F = self.F(u)
        return F.T * F

    def E(self, u=None):
        """Green-Lagrange membrane strain (C - I)/2, 2x2."""
        return 0.5 * (self.C(u) - ufl.Identity(2))

    def area_normal(self, u=None):
        """f1 x f2: the deformed normal scaled by the area stretch J = da/dA."""
        F = self.F(u)
        f1 = ufl.as_vector([F[i, 0] for i in range(3)])
        f2 = ufl.as_vector([F[i, 1] for i in range(3)])
        return ufl.cross(f1, f2)

    def J(self, u=None):
        """Area stretch da/dA = sqrt(det C)."""
        return ufl.sqrt(ufl.det(self.C(u)))

    def normal(self, u=None):
        """Deformed unit normal (same side as the reference normal N0)."""
        return _normalize(self.area_normal(u))

    def fibre(self, u=None):
        """Current fibre direction a = F a0 / |F a0| (unit 3-vector)."""
        return _normalize(self.F(u) * self.a0)

    def fibre_stretch(self, u=None):
        return ufl.sqrt(ufl.dot(self.a0, self.C(u) * self.a0))

    def reference_fibre_3d(self):
        """a0 as a 3-vector in the reference configuration."""
        if self.flat:
            return ufl.as_vector([self.a0[0], self.a0[1], 0.0])
        return self.P * self.a0

    def position(self, u=None):
        u = self.u if u is None else u
        if self.flat:
            return ufl.as_vector([self.X[0], self.X[1], 0.0]) + u
        return self.X + u

    # -- loads -----------------------------------------------------------------------
    def clamp(self, facets, value=None):
        """A Dirichlet condition holding the displacement (default zero) on the given facets."""
        value = np.zeros(3) if value is None else value
        dofs = dolfinx.fem.locate_dofs_topological(self.V, self.mesh.topology.dim - 1, facets)
        return dolfinx.fem.dirichletbc(np.asarray(value, dtype=PETSc.ScalarType), dofs, self.V)

    def pressure_virtual_work(self, p, v, dx=None, u=None):
        """Virtual work of a follower pressure p on the deformed surface: int p n.v da.

        p > 0 pushes along the deformed normal n (the +N0 side). With
        n da = (f1 x f2) dA this is integrated over the reference surface.
        Not derivable from a potential in general (the Jacobian is not
        symmetric), so it enters the residual directly.
        """
        dx = dx or self.dx_load
        return p * ufl.dot(self.area_normal(u), v) * dx

    def enclosed_volume(self, x0=(0.0, 0.0, 0.0), dx=None, u=None):
        """(1/3) int (x - x0) . n da: the volume of the cone from x0 over the sheet.

        With x0 a point of the plane of a planar boundary this is the volume
        between that plane and the sheet. For a sheet whose boundary is held
        fixed, d/du of it (for any x0) is the work conjugate of a uniform
        pressure: p*V is the pressure potential.
        """
        dx = dx or self.dx_load
        x0 = ufl.as_vector([float(c) for c in x0])
        return (1.0 / 3.0) * ufl.dot(self.position(u) - x0, self.area_normal(u)) * dx


    # -- checks ----------------------------------------------------------------------
    def degeneracy_check(self, j_min: float = 1e-6, j_max: float = 1e6):
        """A check for ``NonlinearProblem``: a message if any cell's area stretch J
        (at its midpoint) leaves [j_min, j_max] (a collapsed or exploded element), else None."""
        V0 = compat.function_space(self.mesh, "DG", 0)
        Jf = dolfinx.fem.Function(V0)
        expr = compat.expression(self.J(), V0)
        n = V0.dofmap.index_map.size_local

        def check(u):
            Jf.interpolate(expr)
            vals = Jf.x.array[:n]
            lo = self.mesh.comm.allreduce(vals.min() if n else np.inf, op=MPI.MIN)
            hi = self.mesh.comm.allreduce(vals.max() if n else -np.inf, op=MPI.MAX)
            if not (np.isfinite(lo) and np.isfinite(hi)):
                return "an element is degenerate: its area stretch is NaN"
            if lo < j_min:
                return f"an element has collapsed: area stretch J = {lo:.3g} < {j_min:g}"
            if hi > j_max:
                return f"an element is degenerate: area stretch J = {hi:.3g} > {j_max:g}"
            return None

        return check


class LayeredSheet:
    """A sheet's displacement u and the slip w of a layer on it as one unknown U = (u, w).

    The layer (e.g. the preform between the forming scene's diaphragms) moves with
    u_layer = u + w; w lives on the same mesh (P1, 6 components in all). Forms are
    written as usual, in ``sheet.u`` and ``slip`` with the test functions ``v`` (for u)
    and ``v_slip`` (for w), and carried to the unknown by ``on_unknown(form)`` (UFL
    ``replace``); ``sync()`` copies U's blocks into ``sheet.u`` and ``slip``, so that
    everything written for the sheet (contacts, outputs, checks) reads them. The object
    stands for the sheet in the integrators (``Dynamic(layered, ...)``): ``mesh``,
    ``degree``, ``V`` and ``u`` are those of the unknown.

    ``fix_slip(nodes)``: Dirichlet conditions w = 0 at those nodes, e.g. ``nodes_off(region)``:
    where there is no layer.
    """

    def __init__(self, sheet: Sheet):
        if sheet.degree != 1:
            raise ValueError("LayeredSheet: P1 sheets only")
        self.sheet = sheet
        self.mesh, self.degree = sheet.mesh, 1
        self.V = compat.function_space(sheet.mesh, "Lagrange", 1, (6,))
        self.u = dolfinx.fem.Function(self.V, name="displacement_and_slip")
        self.slip = dolfinx.fem.Function(sheet.V, name="preform_slip")
        if not np.array_equal(compat.dofmap_array(self.V), compat.dofmap_array(sheet.V)):
            raise RuntimeError("LayeredSheet: the 6- and 3-component spaces number their nodes differently")
        self.v = ufl.TestFunction(sheet.V)
        self.v_slip = ufl.TestFunction(sheet.V, part=1)  # a second argument of the same space
        U, T = self.u, ufl.TestFunction(self.V)
        self.test = T
        self._map = {sheet.u: ufl.as_vector([U[i] for i in range(3)]),
                     self.slip: ufl.as_vector([U[3 + i] for i in range(3)]),
                     self.v: ufl.as_vector([T[i] for i in range(3)]),
                     self.v_slip: ufl.as_vector([T[3 + i] for i in range(3)])}

    def layer_displacement(self):
        """u + w: the layer's displacement (UFL, in the sheet's terms)."""
        return self.sheet.u + self.slip

    def on_unknown(self, form):
        """A form written in (sheet.u, slip, v, v_slip) as a form in U and its test function."""
        return ufl.replace(form, self._map)

    def sync(self):
        """U -> sheet.u and slip (ghosts included: the node numbering is the same)."""
        a = self.u.x.array.reshape(-1, 6)
        self.sheet.u.x.array.reshape(-1, 3)[:] = a[:, :3]
        self.slip.x.array.reshape(-1, 3)[:] = a[:, 3:]

    def set_displacement(self, values):
        """Set U = (values, 0) from a sheet displacement array (as sheet.u.x.array)."""
        a = self.u.x.array.reshape(-1, 6)
        a[:, :3] = np.asarray(values).reshape(-1, 3)
        a[:, 3:] = 0.0
        self.sync()

    def clamp(self, facets, value):
        """The sheet's clamp (value, a 3-vector) with no slip there, on the unknown."""
        dofs = dolfinx.fem.locate_dofs_topological(self.V, self.mesh.topology.dim - 1, facets)
        full = np.concatenate([np.asarray(value, dtype=float), np.zeros(3)])
        return dolfinx.fem.dirichletbc(np.asarray(full, dtype=PETSc.ScalarType), dofs, self.V)

    def fix_slip(self, nodes):
        """Dirichlet conditions w = 0 at the given nodes (local block indices of the sheet's
        space, ghosts included)."""
        nodes = np.asarray(nodes, dtype=np.int32)
        return [dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), (6 * nodes + c).astype(np.int32), self.V.sub(c))
                for c in range(3, 6)]

    def nodes_off(self, indicator):
        """Local nodes (ghosts included) of no cell where the cell ``indicator`` (a DG0 Function,
        e.g. the preform's region) is nonzero; the same answer on every rank that holds a node."""
        V = self.sheet.V
        w = dolfinx.fem.petsc.assemble_vector(compat.form(
            abs(indicator) * ufl.dot(ufl.TestFunction(V), ufl.as_vector([1.0, 0.0, 0.0]))
            * vertex_dx(self.mesh)))
        w.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        w.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with w.localForm() as local:
            weight = local.getArray()[0::3].copy()
        w.destroy()
        return np.flatnonzero(weight == 0.0).astype(np.int32)


class StackedSheets:
    """n sheets on one reference mesh (the plies of a stack that slide over each other) as one
    unknown U = (u_0, ..., u_(n-1)), 3n components: ``sheets[k]`` is ply k's ``Sheet`` (its own
    displacement ``sheets[k].u``), ``tests[k]`` the test function of that ply.

    Forms are written per ply as usual, in ``sheets[k].u`` and ``tests[k]``, and carried to the
    unknown by ``on_unknown(form)`` (UFL ``replace``); ``sync()`` copies U's blocks into the
    plies' displacements, so everything written for one sheet (tool contacts, outputs, checks)
    reads its ply. The object stands for a sheet in ``NonlinearProblem``: ``mesh``, ``degree``,
    ``V`` and ``u`` are those of the unknown. Raises ValueError for n < 1.
    """

    def __init__(self, mesh, n: int, degree: int = 1):
        if not (isinstance(n, (int, np.integer)) and n >= 1):
            raise ValueError(f"StackedSheets: n must be a positive integer (plies), got {n!r}")
        self.mesh, self.degree, self.n = mesh, degree, int(n)
        self.sheets = [Sheet(mesh, degree=degree) for _ in range(self.n)]
        self.V = compat.function_space(mesh, "Lagrange", degree, (3 * self.n,))
        self.u = dolfinx.fem.Function(self.V, name="plies_displacement")
        if not np.array_equal(compat.dofmap_array(self.V), compat.dofmap_array(self.sheets[0].V)):
            raise RuntimeError("StackedSheets: the 3n- and 3-component spaces number their nodes differently")
        self.tests = [ufl.TestFunction(s.V, part=k) for k, s in enumerate(self.sheets)]
        U, T = self.u, ufl.TestFunction(self.V)
        self.test = T
        self._map = {}
        for k, s in enumerate(self.sheets):
            self._map[s.u] = ufl.as_vector([U[3 * k + i] for i in range(3)])
            self._map[self.tests[k]] = ufl.as_vector([T[3 * k + i] for i in range(3)])

    def on_unknown(self, form):
        """A form written in the plies' (u_k, tests[k]) as a form in U and its test function."""
        return ufl.replace(form, self._map)

    def ply(self, k: int):
        """Ply k's block of an array of U's layout (a view, (nodes, 3))."""
        return self.u.x.array.reshape(-1, self.n, 3)[:, k]

    def sync(self):
        """U -> the plies' displacements (ghosts included: the node numbering is the same)."""
        a = self.u.x.array.reshape(-1, self.n, 3)
        for k, s in enumerate(self.sheets):
            s.u.x.array.reshape(-1, 3)[:] = a[:, k]
