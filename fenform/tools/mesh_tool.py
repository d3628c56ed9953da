"""A rigid tool given by a triangulated surface: ``MeshTool``; the exact point-triangle
projection ``closest_point_on_triangles``; the test surface ``icosphere``.

For a point x (mm) the gap is g = s |x - c|, c the exact closest point of the triangulation (the
search is certified: the class docstring has the proof) and s = +1 or -1 by the side of x against
the angle-weighted pseudo-normal of the face, edge or vertex that holds c; the normal is, by
``normal_mode``, the gradient of the signed distance s (x - c)/|x - c|, the vertex normals
interpolated at c, or a blend of both over ``blend_length`` (mm). Against the smooth surface it
approximates, the gap error is the local chordal error, O(kappa h^2) (kappa the curvature, h the
edge length; tests/test_tools.py checks the rate on spheres and on the twisted plate).

The tool is replicated on every rank (a surface is small): built from arrays, from a triangle
soup, from a dolfinx ``MeshData`` (gathered to all ranks, a collective call), from a gmsh model or
from a ``.msh`` file (read on rank 0).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .base import RigidTool, _normalise_rows, _unit


# ------------------------------------------------------------------------- point-triangle projection

def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Exact closest points of points p on triangles (a, b, c), all (m, 3): vectorised Ericson (2005, 5.1.5).

    Returns (closest (m, 3), barycentric (m, 3), feature (m,)) with feature
    0 = interior of the face, 1, 2, 3 = vertex a, b, c, 4, 5, 6 = edge ab, bc, ca.
    Degenerate (zero-area) triangles are handled through their edges.
    """
    p, a, b, c = (np.asarray(z, dtype=np.float64) for z in (p, a, b, c))
    ab, ac = b - a, c - a
    return _project(p, a, ab, ac, np.einsum("ij,ij->i", ab, ab), np.einsum("ij,ij->i", ab, ac),
                    np.einsum("ij,ij->i", ac, ac))


def _project(p, a, ab, ac, abab, abac, acac):
    """Kernel of ``closest_point_on_triangles`` with the per-triangle data precomputed.

    Only two dot products per pair: with ap = p - a, d1 = ab.ap, d2 = ac.ap,
    Ericson's other four follow as d3 = d1 - ab.ab, d4 = d2 - ab.ac,
    d5 = d1 - ab.ac, d6 = d2 - ac.ac.
    """
    ap = p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    d3, d4 = d1 - abab, d2 - abac
    d5, d6 = d1 - abac, d2 - acac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        s_ab, s_ca, s_bc = d1 - d3, d2 - d6, (d4 - d3) + (d5 - d6)
        w_ab = np.where(s_ab > 0, d1 / s_ab, 0.0)
        w_ca = np.where(s_ca > 0, d2 / s_ca, 0.0)
        w_bc = np.where(s_bc > 0, (d4 - d3) / s_bc, 0.0)
        denom = va + vb + vc
        v_f, w_f = vb / denom, vc / denom
    # Ericson's order: vertex a, vertex b, edge ab, vertex c, edge ca, edge bc, else the face
    conds = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
             (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0), (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
    zero, one = np.zeros_like(d1), np.ones_like(d1)
    v = np.select(conds, [zero, one, w_ab, zero, zero, 1 - w_bc], v_f)
    w = np.select(conds, [zero, zero, zero, one, w_ca, w_bc], w_f)
    feat = np.select(conds, [1, 2, 4, 3, 6, 5], 0).astype(np.int8)
    bad = (feat == 0) & ~(np.isfinite(v_f) & np.isfinite(w_f) & (denom > 0))
    if np.any(bad):  # degenerate (zero-area) triangle: the best of its three edges
        i = np.flatnonzero(bad)
        P = [a[i], a[i] + ab[i], a[i] + ac[i]]
        best = None
        for j, k, fid in ((0, 1, 4), (1, 2, 5), (2, 0, 6)):
            e = P[k] - P[j]
            ee = np.einsum("ij,ij->i", e, e)
            t = np.clip(np.einsum("ij,ij->i", p[i] - P[j], e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
            dd = np.sum((P[j] + t[:, None] * e - p[i]) ** 2, axis=1)
            bc = np.zeros((len(i), 3))
            bc[:, j], bc[:, k] = 1 - t, t
            if best is None:
                best = [dd, bc, np.full(len(i), fid, np.int8)]
            else:
                better = dd < best[0]
                best[0] = np.where(better, dd, best[0])
                best[1] = np.where(better[:, None], bc, best[1])
                best[2] = np.where(better, fid, best[2]).astype(np.int8)
        v[i], w[i], feat[i] = best[1][:, 1], best[1][:, 2], best[2]
    closest = a + v[:, None] * ab + w[:, None] * ac
    bary = np.stack([1 - v - w, v, w], axis=1)
    return closest, bary, feat


# ------------------------------------------------------------------------------------ meshed tool

class MeshTool(RigidTool):
    """A rigid tool given by a triangulated surface (vertices (nv, 3), triangles (nt, 3)).

    Closest point (exact for the triangulation, proof below): a scipy
    ``cKDTree`` on the triangle centroids and an exact, vectorised
    point-triangle projection (``closest_point_on_triangles``, Ericson's
    Voronoi-region test) applied to candidate (point, triangle) pairs.
    Let r_T be the distance from the centroid c_T of triangle T to its farthest
    vertex (T lies in the ball B(c_T, r_T)) and R = max r_T. Then

        |x - c_T| - r_T  <=  dist(x, T)  <=  |x - c_T| + r_T .

    1. d_up = dist(x, T1), T1 the triangle of the nearest centroid: an upper
       bound of the distance d* to the mesh.
    2. Any triangle with dist(x, T) <= d_up has |x - c_T| <= d_up + R =: rho,
       so the triangles whose centroids lie in the ball B(x, rho) contain the
       closest one. They are fetched as the K nearest centroids (K estimated
       from the area density, a power of 2); if the K-th of them is still
       inside B(x, rho) the list may be incomplete and the point is fetched
       again with 4K (at most all triangles); otherwise the list holds *every*
       centroid in the ball.
    3. Candidates with |x - c_T| - r_T > d_up are dropped (they cannot be
       nearer); the rest are projected exactly and the nearest wins.
    So the result is the exact closest point of the triangulation for every
    point, near or far, on uniform or graded meshes; the cost grows with
    (d/h) for far points (the ball's cap on the surface widens as sqrt(d R)).
    Not dolfinx's ``compute_closest_entity`` on a COMM_SELF copy of the
    tool: it is slower (docs/performance.md, section 5), it gives only the cell
    (the closest point, its feature and the sign still need the projection
    here), and its API differs between dolfinx versions; scipy's tree is the
    same everywhere and the tool is replicated per rank anyway.

    Sign: from the angle-weighted pseudo-normal (Baerentzen & Aanaes 2005) of the
    feature (face, edge or vertex) that holds the closest point: robust at edges
    and vertices of a closed, consistently oriented surface, and the natural
    extension on an open one (the mould: above/below the sheet).

    Normal (``normal_mode``): ``"distance"`` = sign * (x - c)/|x - c|, the gradient
    of the signed distance (face normal at zero gap); ``"phong"`` = the vertex
    pseudo-normals interpolated at the closest point (continuous over the
    surface); ``"blend"`` (default) = phong at zero gap, turning linearly into
    "distance" at |gap| = ``blend_length`` (default a quarter of the mean edge
    length). With "distance" a penetrating point near a convex edge sees the
    normal jump between the two face normals at the bisector; blend and phong are
    continuous there.

    Orientation (``orientation``): ``"auto"`` (default) makes the triangles of each
    connected component consistently oriented across shared edges, then points
    closed components outward (positive enclosed volume) and open ones towards
    +z (area-weighted mean normal); a 3-vector sets that "up" direction for open
    components; ``None`` keeps the triangles as given.
    """

    def __init__(self, vertices, triangles, name: str = "mesh", orientation="auto", normal_mode: str = "blend",
                 blend_length: float | None = None, k: int = 8, weld_tol: float = 1e-9, workers: int = 1):
        """``k``: the smallest candidate count of the search; ``weld_tol``: vertices on the same grid cell of
        size weld_tol * (bounding-box diagonal) are merged (duplicates from gathered meshes or a triangle
        soup); ``workers``: threads of the k-d tree queries (1: one per MPI rank)."""
        from scipy.spatial import cKDTree

        V = np.asarray(vertices, dtype=np.float64)
        T = np.asarray(triangles)
        if V.ndim != 2 or V.shape[1] != 3:
            raise ValueError(f"vertices must have shape (nv, 3), got {V.shape}")
        if T.ndim != 2 or T.shape[1] != 3 or len(T) == 0:
            raise ValueError(f"triangles must have shape (nt, 3) with nt > 0, got {T.shape}")
        if not np.issubdtype(T.dtype, np.integer):
            if not np.all(T == np.round(T)):
                raise ValueError("triangles must hold integer vertex indices")
            T = T.astype(np.int64)
        if T.min() < 0 or T.max() >= len(V):
            raise ValueError(f"triangle vertex indices must be in [0, {len(V)}), got [{T.min()}, {T.max()}]")
        if not np.all(np.isfinite(V)):
            raise ValueError("vertices contain NaN or infinite coordinates")
        if normal_mode not in ("blend", "distance", "phong"):
            raise ValueError(f"normal_mode must be 'blend', 'distance' or 'phong', got {normal_mode!r}")
        self.name = name
        self.normal_mode = normal_mode
        self.gap_gradient_is_normal = normal_mode == "distance"  # else blended: differenced
        self.k = max(1, int(k))
        self.workers = workers
        V, T = _weld(V, T.astype(np.int64), weld_tol)
        T = T[(T[:, 0] != T[:, 1]) & (T[:, 1] != T[:, 2]) & (T[:, 2] != T[:, 0])]  # collapsed by welding
        if len(T) == 0:
            raise ValueError("all triangles are degenerate")
        self.edges, self.tri_edges = _edges(T)
        if orientation is not None:
            up = np.array([0.0, 0.0, 1.0]) if (isinstance(orientation, str) and orientation == "auto") \
                else _unit(orientation, "orientation")
            T = _orient(V, T, self.tri_edges, up)
            self.edges, self.tri_edges = _edges(T)
        self.vertices, self.triangles = V, T
        A, B, C = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
        cr = np.cross(B - A, C - A)
        self.areas = 0.5 * np.linalg.norm(cr, axis=1)
        self.face_normals = _normalise_rows(cr)
        # angle-weighted vertex pseudo-normals
        corner_angles = np.stack([_angle(B - A, C - A), _angle(C - B, A - B), _angle(A - C, B - C)], axis=1)
        vn = np.zeros((len(V), 3))
        for j in range(3):
            w = corner_angles[:, j:j + 1] * self.face_normals
            for d in range(3):
                vn[:, d] += np.bincount(T[:, j], weights=w[:, d], minlength=len(V))
        self.vertex_normals = _normalise_rows(vn)
        # edge pseudo-normals: the sum of the adjacent face normals (a boundary edge: its face's)
        en = np.zeros((len(self.edges), 3))
        for d in range(3):
            en[:, d] = np.bincount(self.tri_edges.ravel(), weights=np.repeat(self.face_normals[:, d], 3),
                                   minlength=len(self.edges))
        self.edge_normals = _normalise_rows(en)
        self.edge_lengths = np.linalg.norm(V[self.edges[:, 1]] - V[self.edges[:, 0]], axis=1)
        self.h_mean = float(self.edge_lengths.mean())
        self.h_max = float(self.edge_lengths.max())
        self.blend_length = 0.25 * self.h_mean if blend_length is None else float(blend_length)
        self.centroids = (A + B + C) / 3.0
        self._tri_radius = np.sqrt(np.max(np.stack([np.sum((P - self.centroids) ** 2, axis=1) for P in (A, B, C)]),
                                          axis=0))
        self.bound_radius = float(self._tri_radius.max())
        self._area_mean = float(self.areas.mean()) if self.areas.mean() > 0 else 1.0
        self._tree = cKDTree(self.centroids)
        self._a, self._ab, self._ac = A, B - A, C - A  # per-triangle data of the projection kernel
        self._abab = np.einsum("ij,ij->i", self._ab, self._ab)
        self._abac = np.einsum("ij,ij->i", self._ab, self._ac)
        self._acac = np.einsum("ij,ij->i", self._ac, self._ac)
        self.closed = bool(np.all(np.bincount(self.tri_edges.ravel(), minlength=len(self.edges)) == 2))
        self.stats = {}

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(cls, points, triangles, **kw) -> "MeshTool":
        """From vertex coordinates (nv, 3) and triangles (nt, 3) (0-based indices)."""
        return cls(points, triangles, **kw)

    @classmethod
    def from_meshdata(cls, meshdata, groups: Sequence[str] | None = ("part", "platform", "skirt", "floor"),
                      **kw) -> "MeshTool":
        """From a (possibly distributed) dolfinx triangle-surface ``fenform.meshing.MeshData``.

        The owned cells of the physical ``groups`` (names in ``meshdata.names``;
        ``None``: every cell) are gathered to every rank of the mesh's
        communicator (a collective call); higher-order geometry is reduced to
        its straight-sided (vertex) triangles.
        """
        from .. import compat

        mesh = meshdata.mesh
        comm = mesh.comm
        if mesh.topology.dim != 2 or compat.cell_type_name(mesh) != "triangle":
            raise ValueError("MeshTool.from_meshdata needs a triangle surface mesh (tdim 2)")
        n_owned = mesh.topology.index_map(2).size_local
        cells = np.arange(n_owned, dtype=np.int32)
        if groups is not None:
            groups = [groups] if isinstance(groups, str) else list(groups)
            missing = [g for g in groups if g not in meshdata.names]
            if missing:
                raise ValueError(f"physical groups {missing} not in the mesh; it has {sorted(meshdata.names)}")
            tags = [meshdata.names[g] for g in groups]
            ct = meshdata.cell_tags
            sel = np.isin(ct.values, tags)
            cells = ct.indices[sel]
            cells = cells[cells < n_owned].astype(np.int32)
        dm = compat.geometry_dofmap(mesh)[cells, :3]
        tri = mesh.geometry.x[dm][:, :, :3].reshape(-1, 9)
        alltri = np.vstack(comm.allgather(tri))
        if len(alltri) == 0:
            raise ValueError(f"no cells in the groups {groups}")
        kw.setdefault("name", "+".join(groups) if groups else "mesh")
        return cls.from_triangle_soup(alltri.reshape(-1, 3, 3), **kw)

    @classmethod
    def from_triangle_soup(cls, corners, **kw) -> "MeshTool":
        """From corner coordinates (nt, 3, 3); shared vertices are welded by coordinate."""
        corners = np.asarray(corners, dtype=np.float64)
        if corners.ndim != 3 or corners.shape[1:] != (3, 3):
            raise ValueError(f"corners must have shape (nt, 3, 3), got {corners.shape}")
        return cls(corners.reshape(-1, 3), np.arange(3 * len(corners)).reshape(-1, 3), **kw)

    @classmethod
    def from_gmsh_model(cls, gmsh, groups: Sequence[str] | None = ("part", "platform", "skirt", "floor"),
                        **kw) -> "MeshTool":
        """From the current (meshed) gmsh model: the triangles of the 2D physical ``groups`` (serial)."""
        V, T = _gmsh_triangles(gmsh, groups)
        kw.setdefault("name", "+".join(groups) if groups else "mesh")
        return cls(V, T, **kw)

    @classmethod
    def from_file(cls, path, comm=None, **kw) -> "MeshTool":
        """From a surface mesh file in any format meshio reads (STL, OBJ, PLY, VTU, OFF, ...; a gmsh
        ``.msh`` goes through ``from_msh`` with all its surfaces): its triangles, quadrilaterals
        split in two. Rank 0 of ``comm`` (default COMM_WORLD) reads it, every rank gets the tool.
        Raises ValueError naming the file when it cannot be read or holds no surface cells."""
        from mpi4py import MPI

        comm = MPI.COMM_WORLD if comm is None else comm
        if str(path).lower().endswith(".msh"):
            return cls.from_msh(path, groups=None, comm=comm, **kw)
        data, err = None, None
        if comm.rank == 0:
            try:
                import meshio

                if not Path(path).is_file():
                    raise FileNotFoundError("no such file")
                m = meshio.read(path)
                tris = [c.data for c in m.cells if c.type == "triangle"]
                tris += [c.data[:, [0, 1, 2]] for c in m.cells if c.type == "quad"]
                tris += [c.data[:, [0, 2, 3]] for c in m.cells if c.type == "quad"]
                if not tris:
                    kinds = ", ".join(c.type for c in m.cells) or "none"
                    raise ValueError(f"no triangles or quadrilaterals (cells: {kinds})")
                points = np.asarray(m.points, dtype=float)
                if points.shape[1] == 2:
                    points = np.hstack([points, np.zeros((len(points), 1))])
                data = (points, np.vstack(tris).astype(np.int64))
            except Exception as e:  # reported on every rank
                err = f"{type(e).__name__}: {e}"
        data, err = comm.bcast((data, err), root=0)
        if err is not None:
            raise ValueError(f"cannot read the tool from {path}: {err}")
        kw.setdefault("name", Path(path).name)
        return cls(data[0], data[1], **kw)

    @classmethod
    def from_msh(cls, path, groups: Sequence[str] | None = ("part", "platform", "skirt", "floor"), comm=None,
                 **kw) -> "MeshTool":
        """From a gmsh ``.msh`` file: rank 0 of ``comm`` (default COMM_WORLD) reads it, all ranks get the tool."""
        from mpi4py import MPI

        comm = MPI.COMM_WORLD if comm is None else comm
        groups = [groups] if isinstance(groups, str) else (None if groups is None else list(groups))
        data, err = None, None
        if comm.rank == 0:
            import gmsh

            # a gmsh the caller has running is left as it was: the file goes into a model of its own
            was_running = _gmsh_running(gmsh)
            previous = None
            try:
                if was_running:
                    previous = gmsh.model.getCurrent()
                else:
                    gmsh.initialize()
                    gmsh.option.setNumber("General.Terminal", 0)
                gmsh.model.add("fenform_tool")
                if not Path(path).is_file():
                    raise FileNotFoundError(f"no such file {str(path)!r}")
                gmsh.merge(str(path))
                data = _gmsh_triangles(gmsh, groups)
            except Exception as e:  # report on every rank
                err = f"{type(e).__name__}: {e}"
            finally:
                if was_running:
                    gmsh.model.remove()
                    if previous:
                        gmsh.model.setCurrent(previous)
                else:
                    gmsh.finalize()
        data, err = comm.bcast((data, err), root=0)
        if err is not None:
            raise ValueError(f"cannot read the tool from {path}: {err}")
        kw.setdefault("name", "+".join(groups) if groups else str(path))
        return cls(data[0], data[1], **kw)

    # ------------------------------------------------------------------ queries
    @property
    def num_triangles(self) -> int:
        return len(self.triangles)

    def _project_pairs(self, x, pt, tri):
        """Exact projections of the points x[pt] on the triangles tri (flat pair lists)."""
        p = x[pt]
        cp, bary, feat = _project(p, self._a[tri], self._ab[tri], self._ac[tri], self._abab[tri], self._abac[tri],
                                  self._acac[tri])
        return np.einsum("ij,ij->i", p - cp, p - cp), cp, bary, feat

    def closest(self, points):
        """The exact closest point of the triangulation for every point (k, 3): (distance (k,),
        triangle index (k,) into ``self.triangles``, closest point (k, 3), barycentric weights (k, 3)
        of that triangle's corners in ``self.triangles``' order). With ``orientation=None`` and no
        vertices welded, the triangles and the order of their corners are those given (the
        vertices are renumbered)."""
        dist, tri, cp, bary, _ = self._closest(np.asarray(points, dtype=float).reshape(-1, 3))
        return dist, tri, cp, bary

    def _closest(self, x, chunk: int = 1 << 18):
        """Exact closest point of the triangulation for every point of x (see the class docstring)."""
        n, nt = len(x), len(self.triangles)
        R = self.bound_radius
        # 1. an upper bound: the triangle of the nearest centroid
        _, t1 = self._tree.query(x, k=1, workers=self.workers)
        t1 = np.asarray(t1, np.int64).reshape(-1)
        d2, cp, bary, feat = self._project_pairs(x, np.arange(n), t1)
        dist, tri = np.sqrt(d2), t1
        # 2. every triangle that can be closer has its centroid within r = d_up + R of x
        r = dist + R + 1e-12 * (1.0 + dist)
        # expected number of centroids in that ball (surface density), rounded up to a power of 2
        est = 1.5 * np.pi * (r * r - dist * dist) / self._area_mean + 4
        K = np.minimum(np.maximum(self.k, 2 ** np.ceil(np.log2(est))).astype(np.int64), nt)
        todo = np.arange(n)
        passes = []
        while len(todo):
            again = []
            for Kb in np.unique(K[todo]):
                grp = todo[K[todo] == Kb]
                grp = grp[np.argsort(r[grp], kind="stable")]  # chunks of similar radius (scipy < 1.11: scalar bound)
                step = max(1, chunk // int(Kb))
                for s in range(0, len(grp), step):
                    idx = grp[s:s + step]
                    dc, cand = self._tree.query(x[idx], k=int(Kb), distance_upper_bound=float(r[idx].max()),
                                                workers=self.workers)
                    dc, cand = dc.reshape(len(idx), -1), cand.reshape(len(idx), -1)
                    # the K-th centroid inside the point's own ball: more may be inside, go round again
                    full = (dc[:, -1] < r[idx]) & (Kb < nt)
                    # prune by the per-triangle lower bound |x - centroid| - r_T >= dist(x, T)
                    ok = np.isfinite(dc)
                    ok[ok] = dc[ok] - self._tri_radius[cand[ok]] <= dist[idx].repeat(ok.sum(axis=1))
                    pi, pj = np.nonzero(ok)
                    if len(pi):
                        pt = idx[pi]
                        tt = cand[pi, pj]
                        d2p, cpp, bp, fp = self._project_pairs(x, pt, tt)
                        # best pair per point: sort by (point, d2), take the first of each point
                        o = np.lexsort((d2p, pt))
                        first = o[np.r_[True, pt[o][1:] != pt[o][:-1]]]
                        q = pt[first]
                        better = d2p[first] < dist[q] ** 2
                        q, first = q[better], first[better]
                        dist[q], tri[q], cp[q], bary[q], feat[q] = \
                            np.sqrt(d2p[first]), tt[first], cpp[first], bp[first], fp[first]
                    again.append(idx[full])
            passes.append((int(K[todo].max()), len(todo)))
            todo = np.concatenate(again)
            if len(todo):
                r[todo] = dist[todo] + R + 1e-12 * (1.0 + dist[todo])
                K[todo] = np.minimum(4 * K[todo], nt)
        self.stats = {"passes": passes}
        return dist, tri, cp, bary, feat

    def _query(self, x):
        dist, tri, cp, bary, feat = self._closest(x)
        T = self.triangles[tri]
        # pseudo-normal of the feature holding the closest point
        pn = self.face_normals[tri].copy()
        is_v = (feat >= 1) & (feat <= 3)
        pn[is_v] = self.vertex_normals[T[is_v, feat[is_v] - 1]]
        is_e = feat >= 4
        pn[is_e] = self.edge_normals[self.tri_edges[tri[is_e], feat[is_e] - 4]]
        diff = x - cp
        side = np.where(np.einsum("ij,ij->i", diff, pn) >= 0, 1.0, -1.0)
        gap = side * dist
        phong = _normalise_rows(np.einsum("ij,ijk->ik", bary, self.vertex_normals[T]), fallback=self.face_normals[tri])
        if self.normal_mode == "phong":
            return gap, phong, cp
        tiny = dist <= 1e-12 * max(1.0, self.h_max)
        n_dist = side[:, None] * np.divide(diff, np.where(tiny, 1.0, dist)[:, None])
        n_dist[tiny] = self.face_normals[tri[tiny]]
        if self.normal_mode == "distance":
            return gap, n_dist, cp
        w = np.clip(dist / self.blend_length, 0.0, 1.0)[:, None] if self.blend_length > 0 else np.ones((len(x), 1))
        return gap, _normalise_rows((1 - w) * phong + w * n_dist, fallback=phong), cp


def _angle(u, v):
    """Angles between the rows of u and v (robust atan2 form)."""
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), np.einsum("ij,ij->i", u, v))


def _weld(V, T, tol):
    """Merge vertices closer than tol * (bounding-box diagonal) (grid rounding) and drop unused ones."""
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) if len(V) else 1.0
    q = np.round((V - V.min(axis=0)) / (tol * max(diag, 1e-300))).astype(np.int64)
    used = np.unique(T)
    _, first, inv = np.unique(q[used], axis=0, return_index=True, return_inverse=True)
    remap = np.full(len(V), -1, np.int64)
    remap[used] = inv.reshape(-1)
    return V[used[first]], remap[T]


def _edges(T):
    """Unique edges (ne, 2) and per-triangle edge ids (nt, 3) for the edges (ab, bc, ca)."""
    e = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    es = np.sort(e, axis=1)
    edges, inv = np.unique(es, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return edges, inv.reshape(3, -1).T.copy()


def _orient(V, T, tri_edges, up):
    """Consistent orientation across manifold edges, then outward (closed) / towards ``up`` (open) per component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nt = len(T)
    ne = int(tri_edges.max()) + 1
    te = tri_edges.T.ravel()  # edge id of (triangle t, local edge j) at j*nt + t
    tt = np.tile(np.arange(nt), 3)
    # direction of each triangle's use of the edge: +1 if it runs from the lower to the higher vertex id
    e = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    direction = np.where(e[:, 0] < e[:, 1], 1, -1)
    count = np.bincount(te, minlength=ne)
    order = np.argsort(te, kind="stable")
    start = np.concatenate([[0], np.cumsum(count)])
    man = np.flatnonzero(count == 2)
    t1, t2 = tt[order[start[man]]], tt[order[start[man] + 1]]
    # consistent neighbours traverse the shared edge in opposite directions
    flip = (direction[order[start[man]]] == direction[order[start[man] + 1]]).astype(np.int64)
    # signed-graph 2-colouring via the doubled graph: node (t, s) = 2t + s; edge (t1, s) -- (t2, s ^ flip)
    rows = np.concatenate([2 * t1, 2 * t1 + 1])
    cols = np.concatenate([2 * t2 + flip, 2 * t2 + (1 - flip)])
    G = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * nt, 2 * nt))
    _, lab = connected_components(G, directed=False)
    l0, l1 = lab[0::2], lab[1::2]
    if np.any(l0 == l1):
        raise ValueError("the tool surface is not orientable (e.g. a Moebius strip)")
    keep = l0 < l1  # the lower-labelled copy of each component pair is "as is"
    T = np.where(keep[:, None], T, T[:, [0, 2, 1]])
    # components of the triangle graph, then the global sign per component
    comp = np.minimum(l0, l1)
    comp = np.unique(comp, return_inverse=True)[1].reshape(-1)
    nc = int(comp.max()) + 1
    A, B, C = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    cr = np.cross(B - A, C - A)
    vol = np.bincount(comp, weights=np.einsum("ij,ij->i", A, np.cross(B, C)), minlength=nc)  # 6 x volume
    upness = np.bincount(comp, weights=cr @ up, minlength=nc)
    tri_on_boundary = np.isin(tri_edges, np.flatnonzero(count == 1)).any(axis=1)
    open_comp = np.bincount(comp, weights=tri_on_boundary.astype(float), minlength=nc) > 0
    # closed surfaces: outward = positive volume; open ones: towards `up`
    flip_c = np.where(open_comp, upness < 0, vol < 0)
    flip_t = flip_c[comp]
    return np.where(flip_t[:, None], T[:, [0, 2, 1]], T)


def _gmsh_running(gmsh) -> bool:
    """Whether gmsh is initialised (gmsh 4.8 has no isInitialized; its model.list() is empty before
    initialize and raises after finalize)."""
    if hasattr(gmsh, "isInitialized"):
        return bool(gmsh.isInitialized())
    try:
        return bool(gmsh.model.list())
    except Exception:
        return False


def _gmsh_triangles(gmsh, groups):
    """Vertices (nv, 3) and triangles (nt, 3) (vertex corners of any triangle order) of 2D physical groups."""
    if groups is None:
        ents = [tag for _, tag in gmsh.model.getEntities(2)]
    else:
        names = {gmsh.model.getPhysicalName(d, t): t for d, t in gmsh.model.getPhysicalGroups(2)}
        missing = [g for g in groups if g not in names]
        if missing:
            raise ValueError(f"physical groups {missing} not in the model; it has {sorted(names)}")
        ents = sorted({int(e) for g in groups for e in gmsh.model.getEntitiesForPhysicalGroup(2, names[g])})
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    xyz = np.asarray(xyz).reshape(-1, 3)
    pos = np.full(int(np.max(tags)) + 1, -1, np.int64)
    pos[np.asarray(tags, np.int64)] = np.arange(len(tags))
    tris = []
    for s in ents:
        etypes, _, enodes = gmsh.model.mesh.getElements(2, s)
        for et, nodes in zip(etypes, enodes):
            name, dim, order, nn, _, nprim = gmsh.model.mesh.getElementProperties(et)
            if nprim != 3:
                raise ValueError(f"surface {s} has non-triangle elements ({name}); a tool needs triangles")
            tris.append(np.asarray(nodes, np.int64).reshape(-1, nn)[:, :3])
    if not tris:
        raise ValueError(f"no triangles in the groups {groups}")
    T = pos[np.vstack(tris)]
    return xyz, T


# ---------------------------------------------------------------------------------- test surfaces

def icosphere(radius: float = 1.0, subdivisions: int = 3, center=(0.0, 0.0, 0.0)):
    """A triangulated sphere (vertices on the sphere, outward-oriented): (vertices (nv, 3), triangles (nt, 3)).

    20 * 4**subdivisions triangles, edge length about 1.1 * radius / 2**subdivisions.
    """
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    v /= np.linalg.norm(v, axis=1)[:, None]
    for _ in range(int(subdivisions)):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        ue, inv = np.unique(e, axis=0, return_inverse=True)
        mid = v[ue[:, 0]] + v[ue[:, 1]]
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = inv.reshape(3, -1).T + len(v)
        v = np.vstack([v, mid])
        a, b, c = f.T
        ab, bc, ca = m.T
        f = np.concatenate([np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c], np.c_[ab, bc, ca]])
    return v * float(radius) + np.asarray(center, float), f
