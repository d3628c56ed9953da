"""Post-processing: point values, derived fields and gathering for pictures (MPI-safe)."""

from __future__ import annotations

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI

from . import compat


def point_values(u: dolfinx.fem.Function, points) -> np.ndarray:
    """Values of u at points (n, 3) of the reference mesh, the same on every rank.

    Each point is evaluated on a rank whose local cells contain it and the
    result is shared with an allreduce; a point outside the mesh raises.
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    if points.shape[1] == 2:
        points = np.hstack([points, np.zeros((len(points), 1))])
    mesh = u.function_space.mesh
    cells = compat.cells_containing(mesh, points)
    size = u.function_space.dofmap.index_map_bs if len(u.ufl_shape) else 1
    local = np.full((len(points), size), -np.inf)
    for i, c in enumerate(cells):
        if c >= 0:
            local[i] = u.eval(points[i], np.array([c], dtype=np.int32))
    values = np.empty_like(local)
    mesh.comm.Allreduce(local, values, op=MPI.MAX)
    if not np.all(np.isfinite(values)):
        missing = np.where(~np.all(np.isfinite(values), axis=1))[0]
        raise ValueError(f"points {points[missing].tolist()} are outside the mesh")
    return values


def cellwise(expr, mesh, name: str = "") -> dolfinx.fem.Function:
    """A UFL scalar or vector expression interpolated into DG0 (one value per cell)."""
    shape = expr.ufl_shape
    V = compat.function_space(mesh, "DG", 0, shape if shape else None)
    f = dolfinx.fem.Function(V, name=name)
    f.interpolate(compat.expression(expr, V))
    return f


def nodal(expr_or_function, mesh, shape=None, name: str = "") -> dolfinx.fem.Function:
    """A Function or UFL expression interpolated into first-order Lagrange (for XDMF output)."""
    V = compat.function_space(mesh, "Lagrange", 1, shape)
    f = dolfinx.fem.Function(V, name=name)
    if isinstance(expr_or_function, dolfinx.fem.Function):
        f.interpolate(expr_or_function)
    else:
        f.interpolate(compat.expression(expr_or_function, V))
    return f


def covered(points: np.ndarray, triangles: np.ndarray, comm=None, tol: float = 1e-9) -> np.ndarray:
    """Which of the points (m, 2) lie in at least one of the triangles (n, 3, 2) (on the edges
    within ``tol`` in barycentric coordinates); with ``comm``, in a triangle of any rank (the points
    the same on every rank, each rank's own triangles). A bool array (m,)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=float).reshape(-1, 2)
    tri = np.asarray(triangles, dtype=float).reshape(-1, 3, 2)
    hit = np.zeros(len(points), dtype=bool)
    if len(tri) and len(points):
        centre = tri.mean(axis=1)
        reach = float(np.max(np.linalg.norm(tri - centre[:, None, :], axis=2)))
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        e1, e2 = b - a, c - a
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        ok = np.abs(det) > 0  # degenerate (zero-area) triangles cover nothing
        for i, cand in enumerate(cKDTree(centre).query_ball_point(points, reach * (1 + 1e-12))):
            cand = np.asarray(cand, dtype=int)
            cand = cand[ok[cand]]
            if not len(cand):
                continue
            d = points[i] - a[cand]
            l1 = (d[:, 0] * e2[cand, 1] - d[:, 1] * e2[cand, 0]) / det[cand]
            l2 = (e1[cand, 0] * d[:, 1] - e1[cand, 1] * d[:, 0]) / det[cand]
            hit[i] = bool(np.any((l1 >= -tol) & (l2 >= -tol) & (l1 + l2 <= 1 + tol)))
    if comm is not None:
        flags = hit.astype(np.int8)
        comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MAX)
        hit = flags.astype(bool)
    return hit


def max_principal_stretch(C):
    """Largest in-plane principal stretch sqrt(lambda_max(C)) of a 2x2 C (UFL)."""
    m = 0.5 * ufl.tr(C)
    return ufl.sqrt(m + ufl.sqrt(ufl.max_value(m**2 - ufl.det(C), 0.0)))


def global_min(f: dolfinx.fem.Function) -> float:
    n = f.function_space.dofmap.index_map.size_local * f.function_space.dofmap.index_map_bs
    local = f.x.array[:n].min() if n else np.inf
    return f.function_space.mesh.comm.allreduce(local, op=MPI.MIN)


def gather_triangles(u: dolfinx.fem.Function, cell_values: dolfinx.fem.Function | None = None):
    """Deformed triangles of a P1/P2 sheet on rank 0: (n, 3, 3) vertices and (n,) values.

    Uses the vertices of each owned cell (a P2 field is sampled at the
    vertices), gathered to rank 0; other ranks get (None, None).
    """
    mesh = u.function_space.mesh
    comm = mesh.comm
    tdim = mesh.topology.dim
    n_owned = mesh.topology.index_map(tdim).size_local
    x = mesh.geometry.x
    gdofs = compat.geometry_dofmap(mesh)[:n_owned, :3]
    X = x[gdofs]  # (n, 3, 3) reference vertex coordinates
    V1 = compat.function_space(mesh, "Lagrange", 1, (3,))
    u1 = dolfinx.fem.Function(V1)
    u1.interpolate(u)
    dofs = compat.dofmap_array(V1)[:n_owned]
    U = u1.x.array.reshape(-1, 3)[dofs]
    tri = X + U
    vals = cell_values.x.array[:n_owned].copy() if cell_values is not None else np.zeros(n_owned)
    tris = comm.gather(tri, root=0)
    vs = comm.gather(vals, root=0)
    if comm.rank != 0:
        return None, None
    return np.concatenate(tris), np.concatenate(vs)


def gather_vertex_values(f: dolfinx.fem.Function):
    """Values of a P1 Function at the mesh's input vertices, on rank 0, ordered by input index.

    Returns an (n_input_nodes, bs) array on rank 0 and None elsewhere; used to
    bring a field on a structured mesh made from a known grid back onto that grid.
    """
    V = f.function_space
    mesh = V.mesh
    bs = V.dofmap.index_map_bs
    n = mesh.topology.index_map(mesh.topology.dim).size_local
    gdofs = compat.geometry_dofmap(mesh)[:n]
    vdofs = compat.dofmap_array(V)[:n]
    ids = np.asarray(mesh.geometry.input_global_indices)[gdofs.ravel()]
    vals = f.x.array.reshape(-1, bs)[vdofs.ravel()]
    all_ids = mesh.comm.gather(ids, root=0)
    all_vals = mesh.comm.gather(vals, root=0)
    if mesh.comm.rank != 0:
        return None
    ids, vals = np.concatenate(all_ids), np.concatenate(all_vals)
    out = np.full((ids.max() + 1, bs), np.nan)
    out[ids] = vals
    return out


def gather_surface(u: dolfinx.fem.Function | None, cells=None, cell_fields=()):
    """A triangle sheet's (deformed) surface on rank 0, vertices shared, for export.

    u: a displacement on the mesh (P1 or P2; sampled at the vertices), or None for the reference
    surface. cells: local indices of owned cells to take (default all owned). cell_fields: DG0
    Functions (scalar or vector) on the mesh. Returns (points (n, 3) in mm, triangles (m, 3) into
    points, {name: (m,) or (m, k) array}) on rank 0 and (None, None, None) elsewhere; the
    vertices are numbered by the mesh's input node order (only those used are kept), so the
    output is the same on any number of ranks."""
    if u is None and not cell_fields:
        raise ValueError("gather_surface needs a displacement u or a cell field (for the mesh)")
    mesh = u.function_space.mesh if u is not None else cell_fields[0].function_space.mesh
    comm = mesh.comm
    n_owned = mesh.topology.index_map(mesh.topology.dim).size_local
    cells = np.arange(n_owned) if cells is None else np.asarray(cells, dtype=np.int64)
    cells = cells[cells < n_owned]
    gdofs = compat.geometry_dofmap(mesh)[cells, :3]
    ids = np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)[gdofs]  # (m, 3)
    X = mesh.geometry.x[gdofs]
    if u is not None:
        V1 = compat.function_space(mesh, "Lagrange", 1, (3,))
        u1 = dolfinx.fem.Function(V1)
        u1.interpolate(u)
        X = X + u1.x.array.reshape(-1, 3)[compat.dofmap_array(V1)[cells]]
    fields = {}
    for f in cell_fields:
        bs = f.function_space.dofmap.index_map_bs
        vals = f.x.array.reshape(-1, bs)[compat.dofmap_array(f.function_space)[cells, 0]]
        fields[f.name] = vals[:, 0] if bs == 1 else vals
    gathered = comm.gather((ids, X, fields), root=0)
    if comm.rank != 0:
        return None, None, None
    ids = np.concatenate([g[0] for g in gathered]).reshape(-1, 3)
    X = np.concatenate([g[1] for g in gathered]).reshape(-1, 3, 3)
    used, triangles = np.unique(ids.ravel(), return_inverse=True)
    points = np.empty((len(used), 3))
    points[triangles] = X.reshape(-1, 3)
    data = {name: np.concatenate([g[2][name] for g in gathered]) for name in fields}
    # the same cells in the same order whatever the partition: sorted by their vertices' input ids
    order = np.lexsort(ids.T[::-1])
    return points, triangles.reshape(-1, 3)[order], {k: v[order] for k, v in data.items()}



def triangle_areas(points, triangles) -> np.ndarray:
    """The areas (m,) of the triangles (m, 3) of a surface's points (n, 2 or 3)."""
    P = np.asarray(points, dtype=float)
    if P.shape[1] == 2:
        P = np.column_stack([P, np.zeros(len(P))])
    T = np.asarray(triangles)
    return 0.5 * np.linalg.norm(np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]), axis=1)


def line_angle_deg(a, b) -> np.ndarray:
    """The angle (deg, in [0, 90]) between the lines of the row vectors a and b (n, k): a fibre
    has no sign."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    cos = np.abs(np.sum(a * b, axis=1)) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def weighted_percentile(values, weights, q):
    """The q-th percentile (0-100) of ``values`` weighted by ``weights`` (e.g. areas): the smallest
    value at which the cumulative weight reaches q/100 of the total (the inverse of the weighted
    distribution function; values of zero weight do not count). NaN without positive weight. A
    float for a number q, an array for an array of them."""
    v, w = np.asarray(values, dtype=float), np.asarray(weights, dtype=float)
    q = np.asarray(q, dtype=float)
    keep = w > 0
    v, w = v[keep], w[keep]
    if not len(v):
        return float("nan") if q.ndim == 0 else np.full(q.shape, np.nan)
    order = np.argsort(v, kind="stable")
    v, cum = v[order], np.cumsum(w[order])
    out = v[np.minimum(np.searchsorted(cum, q / 100.0 * cum[-1]), len(v) - 1)]
    return float(out) if q.ndim == 0 else out


def weighted_stats(values, weights, below=()) -> dict:
    """Area-weighted statistics of values (n,): mean, rms (the square root of the weighted mean
    of the squares: the L2 norm over the area), median, p95 (``weighted_percentile``), max, and
    for each b of ``below`` the weight fraction with value < b (``below_<b>``); values of zero
    weight do not count. NaN for all of them without positive weight; ValueError for non-finite
    values or negative weights."""
    v, w = np.asarray(values, dtype=float), np.asarray(weights, dtype=float)
    if v.shape != w.shape or not np.all(np.isfinite(v)) or np.any(~np.isfinite(w) | (w < 0)):
        raise ValueError("weighted_stats: values and weights must be finite arrays of one shape, weights >= 0")
    keep = w > 0
    v, w = v[keep], w[keep]
    if not len(v):
        nan = float("nan")
        return {"mean": nan, "rms": nan, "median": nan, "p95": nan, "max": nan, **{f"below_{b:g}": nan for b in below}}
    out = {"mean": float(np.sum(v * w) / w.sum()), "rms": float(np.sqrt(np.sum(v * v * w) / w.sum())),
           "median": weighted_percentile(v, w, 50.0),
           "p95": weighted_percentile(v, w, 95.0), "max": float(v.max())}
    for b in below:
        out[f"below_{b:g}"] = float(w[v < b].sum() / w.sum())
    return out
