"""Self-contact of a sheet: ``SelfContact``, a node-to-node penalty.

A membrane has no thickness and no bending stiffness, so nothing stops a fold's two walls
from passing through each other; under a pressure an inverted pocket then inflates. ``SelfContact``
is a node-to-node penalty:
nodes i, j of the sheet that were at least ``exclude`` contact distances apart in the
reference configuration (not neighbours) and have come closer than the contact distance
r_ij = (r_i + r_j)/2, r_i = max(thickness, reach x h_i) (mm; h_i the mean reference length of the
edges at node i), push each other apart. Node i carries, per unit reference area (MPa),

    f_i = sum_j k ramp((r_ij - d_ij)/2) n_ij,      n_ij = (x_i - x_j)/d_ij,  d_ij = |x_i - x_j|,

k the penalty stiffness (N/mm^3), each node pressed against the *midpoint* of the pair (a plane
halfway between them), with
ramp the C1 penalty ramp (quadratic over the first ``smoothing`` mm of penetration, then
linear: ramp(s) = s^2/(2 eps) below eps, s - eps/2 above). With reach >= 1 every point of a
triangle is within r of one of its vertices (its circumradius is below h/sqrt(3) for
the near-equilateral triangles of gmsh): a node cannot pass between the nodes of the
other wall; the walls of a closed fold stay about r apart (a mesh-size gap, not the
stack's thickness, unless the mesh is finer than the thickness).

The pairs are found at every
``update`` from all nodes' current positions (gathered on every rank: a few 10^4 nodes) among
the candidates of a k-d tree search, the pairs closer than (1 + ``skin``) r_ij (a Verlet list,
searched again once a vertex i has moved more than skin r_i / 2 since: the same pairs as a search
at every update, taken in one order); the residual is exact at each iterate. Its tangent is node-wise: node i's own
motion with the pair's midpoint held (K_i = sum_j [-k ramp' n n + p (I - n n)/s], s = d/2),
exact when the two walls move symmetrically and a factor 1/2 short (linear convergence at
1/2) when the partner is held; the coupling of i and j would need matrix entries outside
the mesh's sparsity (``add_jacobian`` adds them). The term is the UFL form - (f + K (u - u_k)) . v
over the vertex rule, so it goes wherever ``PenaltyContact.residual`` does (dynamic and quasi-static
drivers); ``nodal_terms`` gives f and K node by node (``NodalContacts``).

On a P2 sheet the contact points are the triangles' vertices (the vertex rule reads a P2 field
at its vertex nodes only): the pairs, distances and node spacings are those of the vertex mesh,
as for P1, and the edges' midpoint nodes carry no self-contact force. Under a consistent
pressure load (``Sheet.pressure_virtual_work``, which loads the midpoints of a flat P2 triangle
only) the midpoints of a wall resting on another sag between its held vertices, by a fraction
of the contact distance (the walls do not cross); a
nodal rule with positive weights at the midpoints would hold them too (not in FFCx).
"""

from __future__ import annotations

import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat
from ..kinematics import vertex_dx
from .base import _check_number, _check_stiffness, _node_map, _Penalty, _positions_at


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
    by 1/2 per iteration where the partner is held, and
    hardly at all where both nodes of a pair move together.

    After ``update(u)``: ``force`` (nodal f, MPa), ``stiffness_matrix`` (nodal K = df/dx with the
    midpoint held, row by row), ``nodal_terms()`` (both by the nodes of ``sheet.V``),
    ``max_overlap()``, ``nodes_in_contact()``, ``region()``.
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
        self.dx = vertex_dx(self.mesh)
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

    def nodal_terms(self):
        """(nodes, f, K) at the last ``update``, as ``PenaltyContact.nodal_terms`` gives them: the local
        nodes of ``sheet.V`` (all of them, ghosts too, numbered as its blocks), the force per reference
        area f (MPa, (n, 3): ``force``) and its node-wise tangent K = df/du with each pair's midpoint
        held ((n, 3, 3): ``stiffness_matrix``), both zero at a node in no pair. The residual
        -int (f + K (u - u_k)) . v dA with the vertex rule is then ``residual``'s."""
        f = self.force.x.array.reshape(-1, 3).copy()
        K = self.stiffness_matrix.x.array.reshape(-1, 9)[self._to_q9].reshape(-1, 3, 3)
        return np.arange(len(f)), f, K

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
        new pattern costs a fresh symbolic factorisation. Entries once added stay; the keys of the
        pairs with blocks are kept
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
