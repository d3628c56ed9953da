"""As-designed fibre paths on a curved part (docs/design.md section 5).

Fibres run spanwise in strips of constant true 3D width w. With d the signed
geodesic distance on the part surface to a source curve (the mid-chord
spanwise curve), the strip edges are the level sets d = k w and the fibre
direction is a = n x grad d / |grad d|, oriented root -> tip; since
|grad d| = 1 for a distance function, neighbouring level sets are w apart
everywhere, which is the constant-width rule.

The distance comes from the heat method (K. Crane, C. Weischedel,
M. Wardetzky, Geodesics in heat, ACM Trans. Graph. 32 (2013) 152):
1. one backward-Euler heat step from the source, (M + t L) u = 0 with u = 1
   on the source, t = (mean edge length)^2 (natural boundary condition
   elsewhere: exact where the distance gradient is tangent to the boundary);
2. the normalised flux X = -grad u / |grad u| (cell-wise);
3. the Poisson problem L phi = div X with phi = 0 on the source.
On the manifold mesh with P2 elements by default (P1 gradients are too
noisy for 2 % strip widths), solved with PETSc (LU).
"""

from __future__ import annotations

from dataclasses import dataclass

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat, post
from .solvers import LinearSolver


def mean_edge_length(mesh) -> float:
    """Mean length of the local cells' edges, averaged over ranks (mm)."""
    x = mesh.geometry.x
    n = mesh.topology.index_map(2).size_local
    g = compat.geometry_dofmap(mesh)[:n, :3]
    lengths = np.concatenate([np.linalg.norm(x[g[:, i]] - x[g[:, (i + 1) % 3]], axis=1) for i in range(3)])
    total = mesh.comm.allreduce(lengths.sum(), op=MPI.SUM)
    count = mesh.comm.allreduce(len(lengths), op=MPI.SUM)
    return total / count


def geodesic_distance(mesh, on_source, t_factor: float = 1.0, degree: int = 2,
                      prefix: str = "geodesic_") -> dolfinx.fem.Function:
    """Geodesic distance (P1, mm) on a surface mesh to the vertices where ``on_source(x)`` is true.

    ``on_source`` takes coordinates (3, n) and returns a boolean mask, as in
    ``dolfinx.fem.locate_dofs_geometrical``; the source should be a mesh line.
    ``t_factor`` scales the heat step t = t_factor * h^2 (h: mean edge length).
    """
    V = compat.function_space(mesh, "Lagrange", degree)
    source = dolfinx.fem.locate_dofs_geometrical(V, on_source)
    n_source = mesh.comm.allreduce(len(source), op=MPI.SUM)
    if n_source == 0:
        raise ValueError("geodesic_distance: no mesh vertex lies on the source")
    h = mean_edge_length(mesh)
    t = dolfinx.fem.Constant(mesh, PETSc.ScalarType(t_factor * h * h))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 2 * degree})

    heat = dolfinx.fem.Function(V, name="heat")
    one = dolfinx.fem.dirichletbc(PETSc.ScalarType(1.0), source, V)
    zero_rhs = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0)) * v * dx
    step = LinearSolver(u * v * dx + t * ufl.inner(ufl.grad(u), ufl.grad(v)) * dx, zero_rhs, heat, [one],
                        prefix=prefix + "heat_")
    step.solve()
    step.destroy()

    g = ufl.grad(heat)
    X = -g / ufl.sqrt(ufl.dot(g, g) + 1e-300)
    phi = dolfinx.fem.Function(V, name="geodesic_distance")
    zero = dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), source, V)
    step3 = LinearSolver(ufl.inner(ufl.grad(u), ufl.grad(v)) * dx, ufl.inner(X, ufl.grad(v)) * dx, phi, [zero],
                         prefix=prefix + "poisson_")
    step3.solve()
    step3.destroy()
    return phi


def signed(distance: dolfinx.fem.Function, side) -> dolfinx.fem.Function:
    """The distance with the sign of ``side(x)`` (coordinates (3, n) -> array): d = sign(side) |phi|."""
    V = distance.function_space
    x = V.tabulate_dof_coordinates().T
    d = dolfinx.fem.Function(V, name="signed_distance")
    d.x.array[:] = np.sign(side(x)) * np.abs(distance.x.array)
    return d


def fibre_direction(sheet, d: dolfinx.fem.Function, span=(0.0, 1.0, 0.0)):
    """a = n x grad d / |grad d| (UFL, unit tangent), oriented so that a . span > 0."""
    g = ufl.grad(d)
    a = ufl.cross(sheet.N0, g)
    a = a / ufl.sqrt(ufl.dot(a, a))
    s = ufl.as_vector(span)
    return ufl.conditional(ufl.ge(ufl.dot(a, s), 0.0), 1.0, -1.0) * a



@dataclass
class DesignedPreform:
    """The as-designed preform on a parametric part: mesh, distance, fibres and the strip net.

    ``mesh``: a structured (eta, sigma) triangle mesh of the part, s = sigma c(eta)/2, a
    curved-reference sheet; ``d``: signed geodesic distance to the mid-chord curve
    (P2, mm, > 0 on the s > 0 side); ``net``: (n_eta + 1, n_lines, 3) points where
    the fibre lines d = j w (rows j) cross the span stations eta_i, NaN where a line
    has left the (tapering) part; ``net_lines``: the d value of each line.
    """

    mesh: object
    d: object
    eta: np.ndarray
    net: np.ndarray | None
    net_lines: np.ndarray | None
    net_normals: np.ndarray | None
    width: float


def part_mesh(plate, h: float, extend: float = 0.0, comm=MPI.COMM_WORLD):
    """A structured mesh of the part of ``plate`` (with span, c_root, chord(eta), point(eta, s)),
    continued by ``extend`` mm beyond every edge (the surface formulas continue there).

    Rows are span stations eta_i (eta = 0 and 1 among them); along a row
    s = sigma (c(eta) + 2 extend) / 2, sigma in [-1, 1] with sigma = 0 a mesh line.
    Quads of about h, each split in two triangles; vertices on the surface.
    Returns (mesh, eta (n_eta + 1,), sigma (n_sig + 1,)).
    """
    n_part = max(2, int(np.ceil(plate.span / h)))
    k = int(np.ceil(extend / (plate.span / n_part))) if extend > 0 else 0
    eta = np.arange(-k, n_part + k + 1) / n_part
    n_sig = max(2, 2 * int(np.ceil((plate.c_root + 2 * extend) / (2 * h))))  # even: sigma = 0 is a line
    sig = np.linspace(-1.0, 1.0, n_sig + 1)
    if comm.rank == 0:
        E, G = np.meshgrid(eta, sig, indexing="ij")
        pts = plate.point(E.ravel(), G.ravel() * (plate.chord(E.ravel()) + 2 * extend) / 2).reshape(-1, 3)
        idx = np.arange(len(eta) * len(sig)).reshape(len(eta), len(sig))
        v0, v1, v2, v3 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        cells = np.vstack([np.c_[v0, v1, v2], np.c_[v0, v2, v3]])
    else:
        pts, cells = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return compat.create_triangle_mesh(comm, cells, pts), eta, sig


def design_preform(plate, h: float = 4.0, width: float = 4.0, extend: float = 25.0,
                   comm=MPI.COMM_WORLD) -> DesignedPreform:
    """Spanwise fibres in strips of constant 3D width on the part of a twisted plate (docs/design.md section 5).

    The signed geodesic distance d to the mid-chord curve (heat method, P2) is
    computed on the part continued by ``extend`` mm (the platform's surface),
    which keeps the heat method's boundary error off the part; it gives the
    strip edges d = k w and the fibre direction. The net of fibre lines is found
    on rank 0 by inverting d along each span station (a mesh row) of the part.
    """
    if not width > 0:
        raise ValueError(f"width must be positive, got {width!r}")
    if not extend >= 0:
        raise ValueError(f"extend must be non-negative, got {extend!r}")
    mesh, eta, sig = part_mesh(plate, h, extend, comm)
    n_sig = len(sig) - 1

    def sigma_of(x):
        e, s, _ = plate.inverse(x[0], x[1])
        return s / (plate.chord(e) + 2 * extend) * 2

    phi = geodesic_distance(mesh, lambda x: np.abs(sigma_of(x)) < 0.01 / n_sig)
    d = signed(phi, sigma_of)
    grid = post.gather_vertex_values(post.nodal(d, mesh, name="d"))
    net = lines = normals = None
    on_part = (eta >= -1e-12) & (eta <= 1 + 1e-12)
    eta_part = eta[on_part]
    if comm.rank == 0:
        D = grid[:, 0].reshape(len(eta), len(sig))[on_part]
        c = plate.chord(eta_part)
        s_rows = sig[None, :] * (c[:, None] + 2 * extend) / 2
        # d on the part only: rows clipped to |s| <= c/2
        d_lo = np.array([np.interp(-ci / 2, sr, Di) for ci, sr, Di in zip(c, s_rows, D)])
        d_hi = np.array([np.interp(ci / 2, sr, Di) for ci, sr, Di in zip(c, s_rows, D)])
        j_lo, j_hi = int(np.ceil(d_lo.min() / width)), int(np.floor(d_hi.max() / width))
        lines = width * np.arange(j_lo, j_hi + 1)
        s_net = np.full((len(eta_part), len(lines)), np.nan)
        for i in range(len(eta_part)):
            inside = (lines >= d_lo[i]) & (lines <= d_hi[i])
            s_net[i, inside] = np.interp(lines[inside], D[i], s_rows[i])
        ok = np.isfinite(s_net)
        e = np.broadcast_to(eta_part[:, None], s_net.shape)
        s = np.where(ok, s_net, 0.0)
        net = np.where(ok[..., None], plate.point(e, s), np.nan)
        normals = np.where(ok[..., None], plate.normal(e, s), np.nan)
    net, lines, normals = comm.bcast((net, lines, normals), root=0)
    return DesignedPreform(mesh, d, eta_part, net, lines, normals, width)


def strip_width_deviation(net: np.ndarray, width: float, trim: float = 0.0) -> float:
    """Max over the net of | distance from each point of line j to the polyline j+1 - w | / w.

    Lines with fewer than 2 points are skipped; ``trim`` drops that many end points
    of each line (where strips run out of the tapering chord).
    """
    worst = 0.0
    for j in range(net.shape[1] - 1):
        a, b = net[:, j], net[:, j + 1]
        a = a[np.all(np.isfinite(a), axis=1)]
        b = b[np.all(np.isfinite(b), axis=1)]
        k = int(trim)
        if k:
            a = a[k:-k]
        if len(a) == 0 or len(b) < 2:
            continue
        # distance of each point of a to the segments of b
        p0, p1 = b[:-1], b[1:]
        e = p1 - p0
        t = np.clip(np.einsum("nk,mk->nm", a, e) - np.einsum("mk,mk->m", p0, e)[None, :], 0.0, None)
        t = np.minimum(t / np.einsum("mk,mk->m", e, e)[None, :], 1.0)
        q = p0[None, :, :] + t[..., None] * e[None, :, :]
        dist = np.linalg.norm(a[:, None, :] - q, axis=2).min(axis=1)
        # points beyond the ends of b are not measured
        inside = (np.einsum("nk,k->n", a - b[0], b[1] - b[0]) > 0) & (np.einsum("nk,k->n", a - b[-1], b[-2] - b[-1]) > 0)
        if inside.any():
            worst = max(worst, float(np.max(np.abs(dist[inside] - width)) / width))
    return worst
