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
noisy for 2 % strip widths), solved with PETSc (LU). The heat method converges
at first order in h: on the twisted plate its cell fibres are off by a
95th percentile of 0.35 deg at h = 4 mm (docs/performance.md, section 4).

Where the surface is analytic, ``GeodesicParallels`` gives the distance and
the fibre direction exactly instead (to the integrator's tolerance): geodesics
shot orthogonally from the source curve, with d their arclength (the Gauss
lemma: they cross the level sets of d at right angles). ``design_preform``
uses it by default (``method="geodesic"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import scipy.interpolate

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



def _solve_metric(xe, xs, w):
    """The parameter components (n, 2) of the tangent-plane part of 3D vectors w (n, 3):
    G^-1 [x_eta . w, x_s . w], G the metric of the tangents (n, 3) x_eta and x_s."""
    dot = lambda a, b: np.einsum("nk,nk->n", a, b)  # noqa: E731
    G = np.stack([np.stack([dot(xe, xe), dot(xe, xs)], -1), np.stack([dot(xs, xe), dot(xs, xs)], -1)], -2)
    return np.linalg.solve(G, np.stack([dot(xe, w), dot(xs, w)], -1)[..., None])[..., 0]


class GeodesicParallels:
    """The geodesic parallels of the curve s = 0 on a parametric surface x(eta, s), by shooting.

    ``surface`` has ``point(eta, s)`` and ``tangents(eta, s)`` (arrays; (.., 3) and the pair
    (x_eta, x_s)) and ``inverse(x, y)`` -> (eta, s, valid), a first guess of the parameters of a
    point (``mould.TwistedPlate`` has all three). From points of the source curve x(eta0, 0),
    eta0 spaced about ``spacing`` mm apart over ``eta_range`` widened by ``reach`` mm at both
    ends, geodesics are shot both ways, at right angles to the curve, and integrated in
    arclength t (classical Runge-Kutta, step ``step`` mm) out to ``reach`` mm:

        u'' = -G^-1 [x_eta . a, x_s . a],  a = x_,ij u'^i u'^j,  u = (eta, s),  G the metric,

    the second derivatives x_,ij by central differences of the tangents. Along each geodesic
    the signed distance to the curve is d = +-t (> 0 on the s > 0 side) and its unit tangent T
    is grad d, so the fibres along the parallels are a = n x T. The map (eta0, d) -> (eta, s, u')
    is kept as bicubic splines over the (eta0, d) grid, and a point is found on it by Newton
    from its closest point on the surface. Exact where the geodesics are the shortest paths to the curve (no focal point
    within ``reach``: on the twisted plate the Gaussian curvature is about 1e-5 / mm^2, focal
    distances 500 mm); tests/test_fibres.py checks the distance and direction on a sphere
    against the closed form (4e-8 mm, 1.5e-6 deg).

    Raises ValueError for a non-positive ``reach``, ``step`` or ``spacing``, and (``distance``,
    ``fibre``) for points beyond the shot region.
    """

    def __init__(self, surface, eta_range=(0.0, 1.0), reach: float = 100.0, step: float = 0.5,
                 spacing: float = 1.0):
        for name, value in (("reach", reach), ("step", step), ("spacing", spacing)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"GeodesicParallels: {name} must be positive, got {value!r}")
        self.surface = surface
        lo, hi = (float(e) for e in eta_range)
        speed = float(np.linalg.norm(surface.tangents(0.5 * (lo + hi), 0.0)[0]))  # |x_eta|, mm per unit eta
        lo, hi = lo - reach / speed, hi + reach / speed
        eta0 = np.linspace(lo, hi, max(3, int(np.ceil((hi - lo) * speed / spacing)) + 1))
        n_steps = int(np.ceil(reach / step))
        record = max(1, int(round(spacing / step)))  # keep every record-th step
        sides = []
        for side in (-1.0, 1.0):
            u = np.stack([eta0, np.zeros_like(eta0)], axis=1)
            xe, xs = surface.tangents(u[:, 0], u[:, 1])
            g11, g12 = np.einsum("nk,nk->n", xe, xe), np.einsum("nk,nk->n", xe, xs)
            w = np.stack([-g12 / g11, np.ones_like(g11)], axis=1)  # x_eta . (x_eta w0 + x_s w1) = 0
            v = side * w / self._speed(u, w)[:, None]
            kept = []
            for k in range(n_steps + 1):
                if k % record == 0:
                    kept.append(np.c_[u, side * v])  # the velocity along +d
                if k < n_steps:
                    u, v = self._rk4(u, v, step)
            kept = np.stack(kept, axis=1)  # (eta0, t, [eta, s, eta', s'])
            sides.append(kept[:, ::-1] if side < 0 else kept[:, 1:])
        grid = np.concatenate(sides, axis=1)
        m = (grid.shape[1] - 1) // 2
        t = record * step * np.arange(-m, m + 1)
        spline = scipy.interpolate.RectBivariateSpline
        self._maps = [spline(eta0, t, grid[..., k]) for k in range(4)]  # bicubic in (eta0, d)
        self._eta0, self._t = eta0, t

    def _speed(self, u, w):
        xe, xs = self.surface.tangents(u[:, 0], u[:, 1])
        return np.linalg.norm(xe * w[:, :1] + xs * w[:, 1:], axis=1)

    def _acceleration(self, u, v):
        d_eta = 1e-6
        d_s = 1e-4
        e, s = u[:, 0], u[:, 1]
        xe, xs = self.surface.tangents(e, s)
        xe_p, xs_p = self.surface.tangents(e + d_eta, s)
        xe_m, xs_m = self.surface.tangents(e - d_eta, s)
        _, xs_sp = self.surface.tangents(e, s + d_s)
        _, xs_sm = self.surface.tangents(e, s - d_s)
        x_ee = (xe_p - xe_m) / (2 * d_eta)
        x_es = (xs_p - xs_m) / (2 * d_eta)
        x_ss = (xs_sp - xs_sm) / (2 * d_s)
        a = x_ee * v[:, :1] ** 2 + 2 * x_es * v[:, :1] * v[:, 1:] + x_ss * v[:, 1:] ** 2
        return -_solve_metric(xe, xs, a)

    def _rk4(self, u, v, h):
        k1u, k1v = v, self._acceleration(u, v)
        k2u, k2v = v + 0.5 * h * k1v, self._acceleration(u + 0.5 * h * k1u, v + 0.5 * h * k1v)
        k3u, k3v = v + 0.5 * h * k2v, self._acceleration(u + 0.5 * h * k2u, v + 0.5 * h * k2v)
        k4u, k4v = v + h * k3v, self._acceleration(u + h * k3u, v + h * k3v)
        return (u + h / 6 * (k1u + 2 * k2u + 2 * k3u + k4u), v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))

    def foot(self, points, maxit: int = 20, tol: float = 1e-12):
        """The parameters (eta, s) of the closest surface points to ``points`` (n, 3): Gauss-Newton
        on |x(eta, s) - p|^2 from the surface's ``inverse`` of (x, y)."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        eta, s, _ = self.surface.inverse(P[:, 0], P[:, 1])
        for _ in range(maxit):
            r = P - self.surface.point(eta, s)
            xe, xs = self.surface.tangents(eta, s)
            du = _solve_metric(xe, xs, r)
            eta, s = eta + du[:, 0], s + du[:, 1]
            if not np.any(np.abs(du[:, 1]) + np.linalg.norm(xe, axis=1) * np.abs(du[:, 0]) > tol):
                break
        return eta, s

    def _values(self, points, maxit: int = 30, tol: float = 1e-11):
        """(eta, s) of the feet of ``points`` and the (eta0, d) of the geodesic through each:
        Newton on the bicubic map (eta0, d) -> (eta, s)."""
        eta, s = self.foot(points)
        e0, t = eta.copy(), s.copy()
        map_e, map_s = self._maps[0], self._maps[1]
        for _ in range(maxit):
            e0 = np.clip(e0, self._eta0[0], self._eta0[-1])
            t = np.clip(t, self._t[0], self._t[-1])
            r = np.stack([map_e.ev(e0, t) - eta, map_s.ev(e0, t) - s], -1)
            J = np.stack([np.stack([map_e.ev(e0, t, dx=1), map_e.ev(e0, t, dy=1)], -1),
                          np.stack([map_s.ev(e0, t, dx=1), map_s.ev(e0, t, dy=1)], -1)], -2)
            du = np.linalg.solve(J, r[..., None])[..., 0]
            e0, t = e0 - du[:, 0], t - du[:, 1]
            if not np.any(np.abs(du[:, 1]) > tol):
                break
        bad = ((e0 < self._eta0[0]) | (e0 > self._eta0[-1]) | (t < self._t[0]) | (t > self._t[-1])
               | ~np.isfinite(t) | (np.abs(du[:, 1]) > 1e3 * tol))
        if bad.any():
            p = np.asarray(points, dtype=float).reshape(-1, 3)[np.argmax(bad)]
            raise ValueError(f"GeodesicParallels: {int(bad.sum())} point(s) lie beyond the shot geodesics "
                             f"(reach, eta_range), e.g. {p.tolist()}")
        return eta, s, e0, t

    def distance(self, points) -> np.ndarray:
        """The signed geodesic distance d (mm, > 0 on the s > 0 side) to the curve s = 0 at the
        closest surface points to ``points`` (n, 3)."""
        return self._values(points)[3]

    def fibre(self, points) -> np.ndarray:
        """The unit fibre direction along the parallels, a = n x grad d (oriented along x_eta),
        at the closest surface points to ``points`` (n, 3); (n, 3)."""
        eta, s, e0, t = self._values(points)
        xe, xs = self.surface.tangents(eta, s)
        n = np.cross(xs, xe)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        T = xe * self._maps[2].ev(e0, t)[:, None] + xs * self._maps[3].ev(e0, t)[:, None]  # grad d
        a = np.cross(n, T)
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        return a * np.sign(np.einsum("nk,nk->n", a, xe))[:, None]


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
    #: how d was computed: "geodesic" (then ``parallels`` is the shot ``GeodesicParallels``) or "heat"
    method: str = "heat"
    parallels: GeodesicParallels | None = None

    def cell_fibres(self) -> dolfinx.fem.Function:
        """The fibre direction a = n x grad d / |grad d| at each cell's midpoint (DG0, 3D); collective."""
        from .kinematics import Sheet

        return post.cellwise(fibre_direction(Sheet(self.mesh), self.d), self.mesh, "fibre")

    def fibre_field(self):
        """The designed fibre field as a function of points on the part, X (m, 3) -> unit fibres
        (m, 3): with ``method`` "geodesic" the parallels' own (``GeodesicParallels.fibre``, on
        every rank), else the cells' (``cell_fibres`` gathered, ``cell_field``; on rank 0, None
        elsewhere). Collective."""
        if self.parallels is not None:
            return self.parallels.fibre
        points, triangles, data = post.gather_surface(None, None, [self.cell_fibres()])
        return cell_field(points, triangles, data["fibre"]) if self.mesh.comm.rank == 0 else None


def cell_field(points, triangles, fibres):
    """A per-cell fibre field on a triangulated surface as a function of points: X (m, 3) ->
    the fibres (m, 3) of the cells closest to X (``tools.MeshTool.closest``); numpy, one rank."""
    from .tools import MeshTool

    tool = MeshTool(np.asarray(points, dtype=float), np.asarray(triangles), name="design", orientation=None)
    a = np.asarray(fibres, dtype=float)
    return lambda X: a[tool.closest(X)[1]]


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
                   comm=MPI.COMM_WORLD, method: str = "geodesic") -> DesignedPreform:
    """Spanwise fibres in strips of constant 3D width on the part of a twisted plate (docs/design.md section 5).

    The signed geodesic distance d to the mid-chord curve, a P2 field, is computed
    on the part continued by ``extend`` mm (the platform's surface). It gives the
    strip edges d = k w and the fibre direction a = n x grad d. ``method``:

    * ``"geodesic"`` (default): d interpolated at the P2 nodes from the geodesics shot
      orthogonally from the mid-chord curve on the analytic surface (``GeodesicParallels``);
      its error is the P2 interpolation's, O(h^2) in the fibre direction;
    * ``"heat"``: the heat method on the mesh (``geodesic_distance``), first order in h; the
      extension keeps its boundary error off the part.

    The net of fibre lines is found on rank 0 by inverting d along each span station (a mesh
    row) of the part. Raises ValueError for a non-positive ``width``, a negative ``extend`` or
    an unknown ``method``.
    """
    if not width > 0:
        raise ValueError(f"width must be positive, got {width!r}")
    if not extend >= 0:
        raise ValueError(f"extend must be non-negative, got {extend!r}")
    if method not in ("geodesic", "heat"):
        raise ValueError(f"method must be 'geodesic' or 'heat', got {method!r}")
    mesh, eta, sig = part_mesh(plate, h, extend, comm)
    n_sig = len(sig) - 1

    def sigma_of(x):
        e, s, _ = plate.inverse(x[0], x[1])
        return s / (plate.chord(e) + 2 * extend) * 2

    parallels = None
    if method == "heat":
        phi = geodesic_distance(mesh, lambda x: np.abs(sigma_of(x)) < 0.01 / n_sig)
        d = signed(phi, sigma_of)
    else:
        reach = 1.25 * (max(plate.chord(eta.min()), plate.chord(eta.max())) / 2 + extend) + 5.0
        parallels = GeodesicParallels(plate, (eta.min(), eta.max()), reach=reach)
        d = dolfinx.fem.Function(compat.function_space(mesh, "Lagrange", 2), name="signed_distance")
        d.x.array[:] = parallels.distance(d.function_space.tabulate_dof_coordinates())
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
    return DesignedPreform(mesh, d, eta_part, net, lines, normals, width, method, parallels)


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
