"""Sliding interfaces between the plies of a stack: ``PlyInterface``, node to surface, large slip.

Two plies of a ``kinematics.StackedSheets`` (one reference mesh, each ply its own displacement)
slide over each other by tens of millimetres. Every node i of the *lower* ply, at p_i, is paired
with the closest point of the *upper* ply's current surface, the triangulation of its nodes (a P2
cell's six nodes split into four triangles, a P1 cell is one), q(xi_i) = sum_a N_a(xi_i) q_a,
with n_i the unit normal there (the nodes' normals, each the area-weighted mean of its
triangles', interpolated: continuous where the closest point passes from one triangle to the
next; on the side of the reference +z). The plies'
mid-surfaces coincide at rest (a stack's thickness enters through its tools' offsets), so the
opening

    delta_i = (q(xi_i) - p_i) . n_i

is 0 at rest and negative where the lower ply has passed through the upper. The pairing is done
both ways, two passes: the upper ply's nodes are paired with the lower ply's surface too (delta
= (p_i - q(xi_i)) . n_i there), and each node of a pass carries half its lumped reference area,
w_i / 2 (a third of every triangle's area at each of its nodes). One pass alone leaves the
master's edge strip without friction where it overhangs the slave's nodes (a ply slid by 5 mm
ran three times as fast there).

**Normal: penalty contact and adhesion.** The potential w_i psi(delta_i), whose traction psi'
(MPa, per reference area, resisting the opening) is

    k delta                       delta <= delta_a = sigma_a / k   (contact; the adhesive's start)
    sigma_a                       delta_a < delta <= d_a - r       (the adhesive's plateau)
    sigma_a (d_a - delta) / r     d_a - r < delta < d_a            (its release over r)
    0                             delta >= d_a,

k the penalty (N/mm^3), sigma_a the adhesion (MPa), d_a its reach (mm; Haanappel et al.: 0.1 MPa
up to 2 mm). Pulling the plies apart costs the work W = sigma_a (d_a - r/2) - sigma_a^2/(2 k) per
area. The adhesive is elastic (it bonds again when the plies come back). With sigma_a = 0 the
term is contact only, k ramp(-delta) (``self_contact._ramp``: quadratic over ``smoothing``).

**Tangential: the resin film's viscous friction** (``ViscousFriction``: t = -(eta / film) v_T)
on the slip of the step, the motion of node i relative to its partner's *material* point of the
last converged step (xi_i^n on triangle T_i^n, with normal n_i^n):

    s_i = (p_i - p_i^n) - sum_a N_a(xi_i^n) (q_a - q_a^n),      s_T = (I - n^n n^n) s_i,
    Pi_f = sum_i phi_i w_i eta / (2 film dt) |s_T|^2,

phi_i the film's gate at the last converged opening (1 up to ``gate``, falling linearly to 0 at
2 ``gate``): quadratic in the unknowns within a step, whatever the slip accumulated before.

A node whose partner lies on the upper ply's free edge with the node beyond it (it has slid off
the upper ply) carries nothing; whether a node carries its terms is fixed at the last converged
step (a node sliding off the edge does not switch Newton's residual on and off within a step).

Every term depends on p_i - sum_a N_a q_a: the forces on the partner's nodes are -N_a times
node i's (equal and opposite). The residual is the gradient of the energy with the pairing
recomputed at every iterate where the surface is flat (the closest point's own motion does not
change delta: the projection's envelope); on a curved surface it misses the normal's change over
the closest point's motion, delta times the curvature), the tangent ``add_jacobian`` adds is the second derivative with the
pairing held (exact for the friction, whose pairing is the last step's; the normal term lacks the
pairing's own change).

Parallel: every rank holds every node's position (gathered at each update, as
``SelfContact`` does), pairs every node, and adds the rows of the dofs it owns: the same
pairs on every number of ranks and no assembly across ranks.

Units: mm, N, MPa, s. Parameters are checked (ValueError naming them).
"""

from __future__ import annotations

import numpy as np
from petsc4py import PETSc

from .. import compat
from .base import _check_number
from .self_contact import _ramp


class PlyInterface:
    """The interface between plies ``lower`` and ``upper`` (indices) of ``stack``
    (``kinematics.StackedSheets``), module docstring.

    Parameters
    ----------
    stack: the plies' unknown; ``update`` reads ``stack.u``.
    lower, upper: the plies' indices (the upper ply's normal is on the reference +z side).
    dt: the time step (s): a float or a dolfinx Constant, read at every update.
    stiffness: k > 0 (N/mm^3), the normal penalty.
    adhesion: sigma_a >= 0 (MPa); reach: d_a > 0 (mm); release: r, 0 < r <= d_a - sigma_a / k (mm).
    eta, film: the film's viscosity (MPa s) and thickness (mm), > 0 (eta = 0: no friction).
    gate: the opening (mm, > 0) up to which the film acts in full.
    smoothing: the contact ramp's quadratic start (mm) when sigma_a = 0.
    candidates: the upper ply's triangles nearest a node (by their centroids) searched for its
        closest point.

    Use: ``update(u)`` at every Newton iterate (the pairing, energy and terms), ``add_residual``
    and ``add_jacobian`` as ``NonlinearProblem(residual_terms=..., jacobian_terms=...)``,
    ``commit()`` after every converged step. After an update: ``energy`` (N mm, the whole
    interface's), and of the lower ply's pass, by its global node index: ``opening`` (delta_i, mm),
    ``normal_traction`` (psi', MPa), ``shear_traction`` ((N, 3), MPa), ``active`` (bool); ``slip``
    (mm, the tangential slip accumulated over the committed steps).
    """

    def __init__(self, stack, lower: int, upper: int, dt, stiffness: float = 1.0, adhesion: float = 0.1,
                 reach: float = 2.0, release: float = 0.2, eta: float = 7e-4, film: float = 0.007,
                 gate: float = 0.1, smoothing: float = 0.02, candidates: int = 8):
        from scipy.spatial import cKDTree  # noqa: F401 (fail here, not at the first update)

        n = stack.n
        for name, k in (("lower", lower), ("upper", upper)):
            if not (isinstance(k, (int, np.integer)) and 0 <= k < n):
                raise ValueError(f"ply interface: {name} must be a ply index 0..{n - 1}, got {k!r}")
        if lower == upper:
            raise ValueError(f"ply interface: lower and upper must be two plies, got {lower} and {upper}")
        self.stack, self.lower, self.upper, self.dt = stack, int(lower), int(upper), dt
        self.k = _check_number("ply interface stiffness", stiffness, "N/mm^3", positive=True)
        self.sigma = _check_number("ply interface adhesion", adhesion, "MPa", positive=False)
        self.reach = _check_number("ply interface reach", reach, "mm", positive=True)
        self.release = _check_number("ply interface release", release, "mm", positive=True)
        if self.sigma > 0 and not self.release <= self.reach - self.sigma / self.k:
            raise ValueError(f"ply interface release must not exceed reach - adhesion / stiffness = "
                             f"{self.reach - self.sigma / self.k:g} mm, got {release!r}")
        self.eta = _check_number("ply interface eta", eta, "MPa s", positive=False)
        self.film = _check_number("ply interface film", film, "mm", positive=True)
        self.gate = _check_number("ply interface gate", gate, "mm", positive=True)
        self.smoothing = _check_number("ply interface smoothing", smoothing, "mm", positive=False)
        if not (isinstance(candidates, (int, np.integer)) and candidates >= 1):
            raise ValueError(f"ply interface candidates must be a positive integer, got {candidates!r}")
        self.candidates = int(candidates)

        V = stack.V
        mesh = stack.mesh
        comm = mesh.comm
        imap = V.dofmap.index_map
        self.bs = 3 * n
        self.num_owned = imap.size_local
        nloc = imap.size_local + imap.num_ghosts
        self._global = np.asarray(imap.local_to_global(np.arange(nloc, dtype=np.int32)), dtype=np.int64)
        self._gathered_ids = np.concatenate(comm.allgather(self._global[:self.num_owned]))
        self.N = imap.size_global
        self._first = int(imap.local_range[0])
        X = V.tabulate_dof_coordinates()[:nloc].copy()
        X[:, 2] = 0.0
        self.X = self._gather(X)
        # the triangles of the nodes, by global index, counter-clockwise seen from +z
        cells = compat.dofmap_array(V)[: mesh.topology.index_map(2).size_local]
        tris = self._global[_node_triangles(cells, X)]
        tris = np.concatenate(comm.allgather(tris))
        e1, e2 = self.X[tris[:, 1]] - self.X[tris[:, 0]], self.X[tris[:, 2]] - self.X[tris[:, 0]]
        cw = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
        tris[cw] = tris[cw][:, [0, 2, 1]]
        self.tris = tris
        area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        self.w = np.bincount(tris.ravel(), weights=np.repeat(area / 3.0, 3), minlength=self.N)
        # the triangles' free edges (edge j: opposite vertex j), those of no other triangle
        edges = np.sort(np.stack([tris[:, [1, 2]], tris[:, [2, 0]], tris[:, [0, 1]]], axis=1), axis=2)
        keys = edges[..., 0] * self.N + edges[..., 1]
        uniq, count = np.unique(keys.ravel(), return_counts=True)
        self._free_edge = (count[np.searchsorted(uniq, keys)] == 1)  # (M, 3)
        self._rim_node = np.zeros(self.N, bool)
        for j, (s, e) in enumerate(((1, 2), (2, 0), (0, 1))):
            self._rim_node[tris[self._free_edge[:, j]][:, [s, e]].ravel()] = True
        self._tol = 1e-6 * float(np.sqrt(area.mean()))
        self._constrained = {}
        self._csr = {}  # ``add_jacobian``: the entries' CSR for each set of conditions, at the last dofs
        self._pattern = np.zeros(0, np.int64)  # ``new_pattern``: (node, ply) pairs returned
        self._committed = None
        self._pairing = None
        # the two passes: the lower ply's nodes on the upper's surface, the upper's on the lower's
        self._passes = ((self.lower, self.upper), (self.upper, self.lower))
        self.slip = np.zeros(self.N)
        self.updates = 0
        self.update(stack.u)
        self.commit()

    # -- positions and the pairing ---------------------------------------------------------
    def _gather(self, values):
        """(N, c) array of the owned rows of every rank, by global node index (on every rank)."""
        comm = self.stack.mesh.comm
        vals = np.concatenate(comm.allgather(np.ascontiguousarray(values[: self.num_owned])))
        out = np.empty((self.N, values.shape[1]))
        out[self._gathered_ids] = vals
        return out

    def positions(self, u=None):
        """Every node's position in every ply, (N, n, 3), from ``u`` (default ``stack.u``)."""
        u = self.stack.u if u is None else u
        self._U = self._gather(u.x.array.reshape(-1, self.bs)).reshape(self.N, self.stack.n, 3)
        return self.X[:, None, :] + self._U

    def _pair(self, p, q, previous=None):
        """Closest points of p (N, 3) on the triangulated surface of nodes q: (triangle, barycentric
        coordinates (N, 3), the triangle's unit normal (N, 3), active (the point is not beyond a
        free edge)). A point keeps its ``previous`` triangle while that is as close as the closest
        within ``_tol``: a node on a vertex or an edge the triangles share (plies at rest) would
        otherwise change triangle with the rounding, and the tangent its pattern."""
        from scipy.spatial import cKDTree

        T = q[self.tris]  # (M, 3, 3)
        m = min(self.candidates, len(T))
        _, cand = cKDTree(T.mean(axis=1)).query(p, k=m)
        cand = np.asarray(cand).reshape(len(p), m)
        if previous is not None:  # the previous triangle first
            cand = np.concatenate([previous[:, None], cand], axis=1)
        a, b, c = T[cand, 0], T[cand, 1], T[cand, 2]
        x = p[:, None, :]
        # the projection onto each triangle's plane, used where it falls inside
        e1, e2, d = b - a, c - a, x - a
        d00, d01, d11 = (e1 * e1).sum(-1), (e1 * e2).sum(-1), (e2 * e2).sum(-1)
        d20, d21 = (d * e1).sum(-1), (d * e2).sum(-1)
        den = d00 * d11 - d01 * d01
        l1 = (d11 * d20 - d01 * d21) / den
        l2 = (d00 * d21 - d01 * d20) / den
        lam = [np.stack([1.0 - l1 - l2, l1, l2], axis=-1)]
        inside = (lam[0] >= 0).all(axis=-1)
        # the closest points of the three edges (edge j opposite vertex j)
        for j, (s, e) in enumerate(((1, 2), (2, 0), (0, 1))):
            P0, P1 = T[cand, s], T[cand, e]
            t = np.clip(((x - P0) * (P1 - P0)).sum(-1) / ((P1 - P0) ** 2).sum(-1), 0.0, 1.0)
            bary = np.zeros(cand.shape + (3,))
            bary[..., s], bary[..., e] = 1.0 - t, t
            lam.append(bary)
        lam = np.stack(lam, axis=2)  # (N, m, 4, 3): the plane's and the edges'
        pts = np.einsum("nmrv,nmvc->nmrc", lam, T[cand])
        dist = ((pts - x[:, :, None, :]) ** 2).sum(-1)
        dist[:, :, 0] = np.where(inside, dist[:, :, 0], np.inf)
        flat = dist.reshape(len(p), -1)
        best = np.argmin(flat, axis=1)
        i = np.arange(len(p))
        if previous is not None:
            keep = flat[:, :4].min(axis=1) <= flat[i, best] + self._tol**2
            best = np.where(keep, np.argmin(flat[:, :4], axis=1), best)
        which, region = best // 4, best % 4
        tri = cand[i, which]
        bary = lam[i, which, region]
        Tb = T[tri]
        # the normal: the nodes' normals (their triangles' area-weighted) interpolated, continuous
        # across the triangles (a facet's normal would jump where a closest point changes triangle)
        cross = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
        node_n = np.stack([np.bincount(self.tris.ravel(), np.repeat(cross[:, c], 3), minlength=len(q))
                           for c in range(3)], axis=1)
        node_n /= np.maximum(np.linalg.norm(node_n, axis=1), 1e-300)[:, None]
        nrm = np.einsum("nv,nvc->nc", bary, node_n[self.tris[tri]])
        nrm /= np.linalg.norm(nrm, axis=1)[:, None]
        off = p - np.einsum("nv,nvc->nc", bary, Tb)
        tangential = np.linalg.norm(off - (off * nrm).sum(1)[:, None] * nrm, axis=1)
        # on the surface's free boundary: at a rim node (two barycentric coordinates 0) or on a free edge
        zero = bary <= 1e-12
        nz = zero.sum(1)
        corner = self._rim_node[self.tris[tri, np.argmax(~zero, axis=1)]] & (nz == 2)
        on_edge = (nz == 1) & self._free_edge[tri, np.argmax(zero, axis=1)]
        beyond = (corner | on_edge) & (tangential > self._tol)
        return tri, bary, nrm, ~beyond

    def local(self, values) -> np.ndarray:
        """An array by global node index (``slip``, ``opening``, ...) at this rank's local nodes
        (ghosts included), in the order of the stack's space: a scalar Function's values."""
        return np.asarray(values)[self._global]

    # -- the terms -------------------------------------------------------------------------
    def _normal_law(self, delta):
        """psi, psi', psi'' of the opening (module docstring)."""
        k, s = self.k, self.sigma
        if s == 0.0:
            r, dr = _ramp(-delta, self.smoothing)
            eps = self.smoothing
            # the ramp's potential: int_0^x ramp = x^3/(6 eps) below eps, x^2/2 - eps x/2 + eps^2/6 above
            xx = np.maximum(-delta, 0.0)
            pot = 0.5 * xx**2 - 0.5 * eps * xx + eps**2 / 6
            if eps > 0:
                pot = np.where(xx < eps, xx**3 / (6 * eps), pot)
            return k * pot, -k * r, k * dr
        da, d1 = s / k, self.reach - self.release
        psi = np.where(delta <= da, 0.5 * k * delta**2, 0.5 * s * da + s * (delta - da))
        rel = np.clip(delta - d1, 0.0, self.release)
        psi = np.where(delta > d1, 0.5 * s * da + s * (d1 - da) + s * (rel - 0.5 * rel**2 / self.release), psi)
        dpsi = np.where(delta <= da, k * delta, np.where(delta <= d1, s, s * (self.reach - np.minimum(delta, self.reach))
                                                         / self.release))
        d2 = np.where(delta <= da, k, np.where((delta > d1) & (delta < self.reach), -s / self.release, 0.0))
        return psi, dpsi, d2

    def pull_off_work(self) -> float:
        """The work (N/mm) of separating a unit area of the plies from rest beyond the adhesive's reach."""
        return self.sigma * (self.reach - 0.5 * self.release) - self.sigma**2 / (2 * self.k)

    def update(self, u=None, pair: bool = True):
        """The pairings (``pair``; else the last ones held), the energy, the residual and the
        tangent blocks at the current positions (from ``u``, default ``stack.u``)."""
        x = self.positions(u)
        if pair or self._pairing is None:
            previous = self._pairing if self._pairing is not None else (None, None)
            self._pairing = [self._pair(x[:, a], x[:, b], None if last is None else last[0])
                             for (a, b), last in zip(self._passes, previous)]
        dt = float(getattr(self.dt, "value", self.dt))
        terms = [self._terms(x, k, dt) for k in range(2)]
        self.energy = sum(t[0] for t in terms)
        self._dofs = np.concatenate([t[1] for t in terms])
        self._res = np.concatenate([t[2] for t in terms])
        self._blocks = tuple(np.concatenate([t[3][i] for t in terms]) for i in range(2))
        # the lower ply's pass reports (by its nodes)
        self.opening, self.normal_traction, self.shear_traction, self.active, self._slip_step = terms[0][4]
        self._openings = [t[4][0] for t in terms]
        self.updates += 1

    def _terms(self, x, k, dt):
        """Pass k's energy, dofs (N, 24), residual (N, 24), tangent blocks and figures: the nodes
        of ply a paired with the surface of ply b, each node with half its area."""
        a, b = self._passes[k]
        sign = 1.0 if k == 0 else -1.0  # the opening is (upper - lower) . n
        p, q = x[:, a], x[:, b]
        tri, bary, nrm, active = self._pairing[k]
        c = self._committed[k] if self._committed is not None else None
        on = active if c is None else c["on"]
        delta = sign * ((np.einsum("nv,nvc->nc", bary, q[self.tris[tri]]) - p) * nrm).sum(1)
        psi, dpsi, d2 = self._normal_law(delta)
        w = 0.5 * self.w * on
        nodes_n = self.tris[tri if c is None else c["tri"]]
        if c is not None and self.eta > 0 and dt > 0:  # (dt = 0: no step, no slip rate)
            bn, nn = c["bary"], c["normal"]
            # the step's displacements (not differences of positions: they would lose the digits of X)
            du = self._U - c["u"]
            s = du[:, a] - np.einsum("nv,nvc->nc", bn, du[nodes_n, b])
            sT = s - (s * nn).sum(1)[:, None] * nn
            cf = c["phi"] * w * self.eta / (self.film * dt)
        else:
            bn, nn, sT, cf = bary, nrm, np.zeros_like(p), np.zeros(self.N)
        energy = float(np.sum(w * psi) + 0.5 * np.sum(cf * (sT * sT).sum(1)))
        shear = np.where(w[:, None] > 0, (cf / np.where(w > 0, w, 1.0))[:, None] * sT, 0.0)
        figures = (delta, dpsi * on, shear, on.astype(bool), np.linalg.norm(sT, axis=1))
        # the dofs of node i's terms: its own (3), the normal partner's (9), its own, the friction partner's
        bs, comp = self.bs, np.arange(3)
        own = bs * np.arange(self.N)[:, None] + 3 * a + comp
        part_n = (bs * self.tris[tri][:, :, None] + 3 * b + comp).reshape(self.N, 9)
        part_f = (bs * nodes_n[:, :, None] + 3 * b + comp).reshape(self.N, 9)
        dofs = np.concatenate([own, part_n, own, part_f], axis=1)
        # the gradients: normal d delta / d(p, q_a) = sign (-n, N_a n); friction d s / d(p, q_a) = (I, -N_a I)
        g = sign * np.concatenate([-nrm[:, None, :], bary[:, :, None] * nrm[:, None, :]], axis=1).reshape(self.N, 12)
        fr = np.concatenate([sT[:, None, :], -bn[:, :, None] * sT[:, None, :]], axis=1).reshape(self.N, 12)
        res = np.concatenate([(w * dpsi)[:, None] * g, cf[:, None] * fr], axis=1)
        # friction: d s_T / d(p, q_a) = beta_a P, beta = (1, -N_a), P = I - n n: K = cf beta_a beta_b P
        P = np.eye(3)[None] - nn[:, :, None] * nn[:, None, :]
        beta = np.concatenate([np.ones((self.N, 1)), -bn], axis=1)
        Kf = (cf[:, None, None] * beta[:, :, None] * beta[:, None, :])[:, :, None, :, None] * P[:, None, :, None, :]
        Kn = (w * d2)[:, None, None] * g[:, :, None] * g[:, None, :]
        return energy, dofs, res, (Kn, Kf.reshape(self.N, 12, 12)), figures

    def commit(self):
        """After a converged step (the last ``update`` was at its state): its displacements,
        pairings and openings become the friction's reference for the next step; the step's
        tangential slip is added to ``slip``."""
        if self._committed is not None:
            self.slip += self._slip_step * self._committed[0]["on"]
        U = self._U.copy()
        self._committed = [{"u": U, "tri": tri.copy(), "bary": bary.copy(), "normal": nrm.copy(),
                            "on": active.copy(), "phi": np.clip(2.0 - d / self.gate, 0.0, 1.0)}
                           for (tri, bary, nrm, active), d in zip(self._pairing, self._openings)]

    # -- assembly ---------------------------------------------------------------------------
    def add_residual(self, b):
        """Add the interface's terms to the assembled residual ``b`` (a PETSc Vec of
        ``stack.V``; this rank's owned rows)."""
        r = np.bincount(self._dofs.ravel(), self._res.ravel(), minlength=self.N * self.bs)
        lo = self._first * self.bs
        arr = b.getArray()
        arr += r[lo: lo + len(arr)]

    def new_pattern(self):
        """The tangent's entries (global rows, cols; this rank's owned rows) that the next
        ``add_jacobian`` adds and this method has not returned before: the 3 x 3 blocks of
        every pair of (node, ply) in a node's terms (itself and its partner triangle's nodes, for
        the contact and for the friction). For ``NonlinearProblem(pattern_terms=...)``."""
        n, N, bs = self.stack.n, self.N, self.bs
        nodes = self._dofs.reshape(self.N * 2, 8, 3)[:, :, 0]  # (pass and node, 8): the nodes' first dofs
        groups = np.concatenate([nodes[:, :4], nodes[:, 4:]])  # (own, partner x 3) for contact, friction
        g = groups // 3  # node * n + ply
        keys = np.unique((g[:, :, None] * (N * n) + g[:, None, :]).ravel())
        fresh = keys[~np.isin(keys, self._pattern)]
        if not len(fresh):
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        self._pattern = np.union1d(self._pattern, fresh)
        # the node pairs as their 3 x 3 dof blocks
        row, col = fresh // (N * n), fresh % (N * n)
        c = np.arange(3)
        rows = np.broadcast_to((3 * row)[:, None, None] + c[None, :, None], (len(fresh), 3, 3)).ravel()
        cols = np.broadcast_to((3 * col)[:, None, None] + c[None, None, :], (len(fresh), 3, 3)).ravel()
        owned = (rows >= self._first * bs) & (rows < (self._first + self.num_owned) * bs)
        return rows[owned], cols[owned]

    def add_jacobian(self, A, scale: float = 1.0, bcs=()):
        """Add ``scale`` times the interface's tangent (the pairing held) to ``A``: the rows this
        rank owns, but not those of the dofs of ``bcs``; entries outside ``A``'s sparsity are
        allocated (they stay)."""
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        A.assemblyBegin(PETSc.Mat.AssemblyType.FLUSH)
        A.assemblyEnd(PETSc.Mat.AssemblyType.FLUSH)
        lo, n_own = self._first * self.bs, self.num_owned * self.bs
        key = tuple(id(bc) for bc in bcs)
        if key not in self._constrained:
            free = np.ones(n_own, bool)
            for bc in bcs:
                d = compat.bc_dofs(bc)
                free[d[d < n_own]] = False
            self._constrained[key] = free
        free = self._constrained[key]
        Kn, Kf = self._blocks
        # the entries' CSR (rows this rank owns and are free, sorted; duplicates added by PETSc)
        # depends on the pairing only: kept while the dofs stay
        cached = self._csr.get(key)
        if cached is None or not np.array_equal(cached[0], self._dofs):
            rows, cols, keeps = [], [], []
            for sl in (slice(0, 12), slice(12, 24)):
                d = self._dofs[:, sl]
                r = np.broadcast_to(d[:, :, None], (len(d), 12, 12))
                c = np.broadcast_to(d[:, None, :], (len(d), 12, 12))
                keep = (r >= lo) & (r < lo + n_own)  # (zeros too: the entries ``new_pattern`` reported)
                keep[keep] = free[r[keep] - lo]
                rows.append(r[keep])
                cols.append(c[keep])
                keeps.append(np.flatnonzero(keep))
            rows, cols = np.concatenate(rows), np.concatenate(cols)
            order = np.lexsort((cols, rows))
            rows, cols = rows[order], cols[order]
            start = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]]) if len(rows) else np.zeros(0, int)
            idx = PETSc.IntType
            cached = (self._dofs.copy(), keeps, order, np.r_[start, len(rows)].astype(idx), cols.astype(idx),
                      rows[start].astype(idx))
            self._csr[key] = cached
        _, (keep_n, keep_f), order, indptr, cols, rowmap = cached
        if not len(cols):
            return
        vals = np.concatenate([Kn.ravel()[keep_n], Kf.ravel()[keep_f]])[order]
        if scale != 1.0:
            vals *= scale
        A.setValuesIJV(indptr, cols, vals, addv=PETSc.InsertMode.ADD_VALUES, rowmap=rowmap)


def _node_triangles(cells, X) -> np.ndarray:
    """The triangles of the nodes of Lagrange cells (local block indices, (ncell, 3) for P1 or 6
    for P2: the vertices first, then the edges' midpoints, matched here by position): P1 the
    cells, P2 each cell's four (corner, corner, corner and the midpoints' triangle)."""
    if cells.shape[1] == 3:
        return cells.copy()
    v = cells[:, :3]
    Xv = X[v]
    mids = np.stack([0.5 * (Xv[:, 1] + Xv[:, 2]), 0.5 * (Xv[:, 0] + Xv[:, 2]), 0.5 * (Xv[:, 0] + Xv[:, 1])],
                    axis=1)  # edge j: opposite vertex j
    e = np.empty((len(cells), 3), dtype=cells.dtype)
    for d in range(3, 6):
        j = np.argmin(np.linalg.norm(X[cells[:, d]][:, None, :] - mids, axis=2), axis=1)
        e[np.arange(len(cells)), j] = cells[:, d]
    return np.concatenate([np.stack([v[:, 0], e[:, 2], e[:, 1]], 1), np.stack([v[:, 1], e[:, 0], e[:, 2]], 1),
                           np.stack([v[:, 2], e[:, 1], e[:, 0]], 1), e], axis=0)
