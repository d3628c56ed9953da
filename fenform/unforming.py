"""Un-forming: the flat, fibre-steered preform of a designed part, from a forming map.

The forming map is a stack's flat reference triangulation X (the chamber sheet, z = 0) and its
formed positions x = X + u (a frame of the diaphragm history, ``io.read_history``), piecewise
linear on the triangles: ``FormedMap``. The tied limit (``pullback``, Sun et al. 2021, whose
interface did not slip) carries every point of the designed preform back through it:

* a designed point P is projected onto the formed triangulation (closest point, triangle T,
  barycentric weights w); its flat position is the reference point X(P) = sum_i w_i X_i of T;
* a designed fibre a_d at P is pulled back by T's deformation gradient F = [x1 - x0, x2 - x0]
  [X1 - X0, X2 - X0]^-1 (3 x 2): a0 = F^+ a_d / |F^+ a_d|, F^+ = (F^T F)^-1 F^T; |F^+ a_d| is the
  flat length of a unit designed fibre (1: the fibre keeps its length).

Exact where the designed preform lies on the formed stack and the interface is tied; its
error is the distance of the design to the formed triangulation (reported) and, with a
slipping interface, the slip. ``FormedMap.push_forward`` is the inverse: flat points to formed.

The CTS preform (``cts_strips``): a continuous tow shearing machine lays tows that are
translates of one trajectory across the chord (sheared, not bent); the flat mid-chord
trajectory y -> x(y) gives the strips x(y) + k w and the fibre field a0(x, y) = the
trajectory's tangent at y. ``steering_radius`` and ``cts_fibre_error`` measure what the machine
needs and what the translation assumption costs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tools import MeshTool


@dataclass
class PullBack:
    """Designed points and fibres carried back to the flat reference (``FormedMap.pull_back``).

    flat: (k, 3) flat positions (mm, z = 0); distance: (k,) distance of each designed point to
    the formed triangulation (mm); triangle: (k,) the formed triangle it projects on; weights:
    (k, 3) its barycentric weights there (the partner point on the stack, in the stack's own
    coordinates: ``FormedMap.carry`` moves it with any frame of the history); fibre: (k, 3) unit
    flat fibres (z = 0) or None; stretch: (k,) |F^+ a_d|, the flat length of a unit designed fibre,
    or None."""

    flat: np.ndarray
    distance: np.ndarray
    triangle: np.ndarray
    weights: np.ndarray
    fibre: np.ndarray | None = None
    stretch: np.ndarray | None = None


class FormedMap:
    """The piecewise-linear forming map of a triangulated stack: reference (flat) points
    ``reference`` (n, 3), formed points ``formed`` (n, 3), triangles (m, 3) into both.

    Raises ValueError when the arrays do not match (shapes, indices, non-finite values)."""

    def __init__(self, reference, formed, triangles):
        X = np.asarray(reference, dtype=float)
        x = np.asarray(formed, dtype=float)
        T = np.asarray(triangles, dtype=np.int64)
        if X.ndim != 2 or X.shape[1] != 3 or x.shape != X.shape:
            raise ValueError(f"FormedMap: reference {X.shape} and formed {x.shape} must both be (n, 3)")
        if T.ndim != 2 or T.shape[1] != 3 or (len(T) and (T.min() < 0 or T.max() >= len(X))):
            raise ValueError(f"FormedMap: triangles {T.shape} must be (m, 3) indices into {len(X)} points")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(x))):
            raise ValueError("FormedMap: the reference or formed points are not all finite")
        self.reference, self.formed, self.triangles = X, x, T
        self.F = deformation_gradients(X, x, T)
        # the triangles as given (no welding, no re-orientation): barycentric weights refer to T's
        # own vertex order
        self._formed_tool = self._tool(x, "formed stack")
        self._flat_tool = None

    def _tool(self, points, name):
        """A ``MeshTool`` on the triangles as given: barycentric weights in their own vertex order."""
        tool = MeshTool(points, self.triangles, name=name, orientation=None, weld_tol=1e-13)
        # (the tool renumbers the vertices, but keeps the triangles' order and each one's corners)
        if len(tool.triangles) != len(self.triangles) or len(tool.vertices) != len(np.unique(self.triangles)):
            raise ValueError(f"FormedMap: the {name} has coincident vertices or collapsed triangles")
        return tool

    def pull_back(self, points, fibres=None) -> PullBack:
        """Designed points (k, 3) and optional fibres (k, 3) carried to the flat reference."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        dist, tri, _, bary = self._formed_tool.closest(P)
        flat = np.einsum("ki,kij->kj", bary, self.reference[self.triangles[tri]])
        out = PullBack(flat=flat, distance=dist, triangle=tri, weights=bary)
        if fibres is not None:
            out.fibre, out.stretch = pulled_back_fibres(self.F[tri], np.asarray(fibres, dtype=float).reshape(-1, 3))
        return out

    def carry(self, pulled: PullBack, displacement) -> np.ndarray:
        """The partner points of a pull-back (k, 3) on the stack displaced by ``displacement``
        (n, 3) (another frame of the history: the frame 0 gives the flat positions, the formed
        frame the projections onto the formed stack): the un-forming sequence of the tied limit."""
        u = np.asarray(displacement, dtype=float)[:, :3]
        corners = self.reference[self.triangles[pulled.triangle]] + u[self.triangles[pulled.triangle]]
        return np.einsum("ki,kij->kj", pulled.weights, corners)

    def push_forward(self, flat_points) -> np.ndarray:
        """Flat points (k, 3) (or (k, 2)) to their formed positions: the reference triangle that
        holds each (the nearest, for a point outside) and its barycentric weights."""
        Q = np.asarray(flat_points, dtype=float)
        if Q.shape[-1] == 2:
            Q = np.hstack([Q.reshape(-1, 2), np.zeros((Q.size // 2, 1))])
        if self._flat_tool is None:
            self._flat_tool = self._tool(self.reference, "flat stack")
        _, tri, _, bary = self._flat_tool.closest(Q.reshape(-1, 3))
        return np.einsum("ki,kij->kj", bary, self.formed[self.triangles[tri]])


def deformation_gradients(reference, formed, triangles) -> np.ndarray:
    """The deformation gradients (m, 3, 2) of the triangles from a flat (z = 0) ``reference`` to
    ``formed`` (both (n, 3)): F = [x1 - x0, x2 - x0] [X1 - X0, X2 - X0]^-1. Raises ValueError for a
    reference that is not flat or has degenerate triangles."""
    X, x, T = np.asarray(reference, dtype=float), np.asarray(formed, dtype=float), np.asarray(triangles)
    e1, e2 = X[T[:, 1]] - X[T[:, 0]], X[T[:, 2]] - X[T[:, 0]]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    if np.any(np.abs(X[:, 2]) > 1e-9 * (1.0 + np.abs(X).max())) or np.any(det == 0.0):
        raise ValueError("the reference must be a flat (z = 0) triangulation without degenerate triangles")
    Ginv = np.empty((len(T), 2, 2))
    Ginv[:, 0, 0], Ginv[:, 0, 1] = e2[:, 1] / det, -e2[:, 0] / det
    Ginv[:, 1, 0], Ginv[:, 1, 1] = -e1[:, 1] / det, e1[:, 0] / det
    f1, f2 = x[T[:, 1]] - x[T[:, 0]], x[T[:, 2]] - x[T[:, 0]]
    return np.einsum("mik,mkj->mij", np.stack([f1, f2], axis=2), Ginv)


def pull_back_vectors(F, vectors) -> np.ndarray:
    """F^+ a = (F^T F)^-1 F^T a (m, 2) for deformation gradients F (m, 3, 2) and vectors a (m, 3):
    the flat vector that F maps onto a's part in the formed tangent plane."""
    FtF = np.einsum("kij,kil->kjl", F, F)
    return np.linalg.solve(FtF, np.einsum("kij,ki->kj", F, np.asarray(vectors, dtype=float))[..., None])[..., 0]


def pulled_back_fibres(F, fibres):
    """Unit flat fibres (m, 3), z = 0, and their flat length per unit designed length (m,):
    a0 = F^+ a_d / |F^+ a_d| for deformation gradients F (m, 3, 2) and designed fibres (m, 3)."""
    a0 = pull_back_vectors(F, fibres)
    length = np.linalg.norm(a0, axis=1)
    return np.hstack([a0 / length[:, None], np.zeros((len(a0), 1))]), length


def in_plane_shear_deg(F, fibres, normals):
    """The change (deg) of the right angle between the designed fibre a_d and its transverse
    direction b_d = n x a_d when both are pulled back to the flat preform by F^+ (m, 3, 2): 0
    where un-forming shears nothing, the residual in-plane shear of the flat preform."""
    a = np.asarray(fibres, dtype=float)
    pa, pb = pull_back_vectors(F, a), pull_back_vectors(F, np.cross(np.asarray(normals, dtype=float), a))
    cos = np.sum(pa * pb, axis=1) / (np.linalg.norm(pa, axis=1) * np.linalg.norm(pb, axis=1))
    return 90.0 - np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def polyline_length(line) -> float:
    """The length of a polyline (k, d)."""
    line = np.asarray(line, dtype=float)
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()) if len(line) > 1 else 0.0


def steering_radius(line, smoothing: float = 0.0) -> float:
    """The smallest radius of curvature (mm) of a flat polyline (k, 2 or 3): of the circle through
    points i - m, i, i + m, with m the fewest points that span ``smoothing`` mm of arc length
    (0: neighbours; a path noisy at the mesh scale needs about the tow width). Exact for points on
    a circle; inf for a straight line."""
    p = np.asarray(line, dtype=float)[:, :2]
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    m = max(1, int(np.ceil(smoothing / np.median(seg)))) if smoothing > 0 and len(seg) else 1
    if len(p) < 2 * m + 1:
        return float("inf")
    a, b, c = p[:-2 * m], p[m:-m], p[2 * m:]
    ab, bc, ca = (np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1))
    cross = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    with np.errstate(divide="ignore"):
        R = ab * bc * ca / (2.0 * cross)
    return float(np.min(R))


def _monotone_in_y(line):
    p = np.asarray(line, dtype=float)[:, :2]
    if p[-1, 1] < p[0, 1]:
        p = p[::-1]
    if np.any(np.diff(p[:, 1]) <= 0):
        raise ValueError("the trajectory must run monotonically along y (root to tip) for CTS translates")
    return p


def trajectory_tangent(line, y):
    """The unit tangent (k, 3), z = 0, of a trajectory y -> x(y) (a polyline monotone in y) at the
    heights y (clamped to its ends): of the segment that holds each y."""
    p = _monotone_in_y(line)
    y = np.clip(np.asarray(y, dtype=float), p[0, 1], p[-1, 1])
    i = np.clip(np.searchsorted(p[:, 1], y) - 1, 0, len(p) - 2)
    d = p[i + 1] - p[i]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.hstack([d, np.zeros((len(d), 1))])


def cts_fibre_error(line, points, fibres) -> np.ndarray:
    """The angle (deg, in [0, 90]) between flat fibres (k, 3) at flat points (k, 2 or 3) and the
    CTS fibre there: the trajectory's tangent at the point's y (``trajectory_tangent``)."""
    t = trajectory_tangent(line, np.asarray(points)[:, 1])
    a = np.asarray(fibres, dtype=float)[:, :2]
    cos = np.abs(np.sum(t[:, :2] * a, axis=1)) / np.linalg.norm(a, axis=1)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def cts_strips(line, width: float, x_range, y_range, dy: float | None = None):
    """The CTS preform as a triangulated strip mesh: strip edges x(y) + k ``width`` (the flat
    trajectory ``line`` translated across the chord, k integer) covering x_range = (x_min, x_max)
    at every y of y_range = (y_min, y_max), rows every ``dy`` (default the width) along y; the
    trajectory is extended straight beyond its ends. Returns (points (n, 3), triangles (m, 3),
    fibres (m, 3)): the fibre of a cell is the direction of its row's strip edges (the
    trajectory's chord over the row: its tangent at the row's mid-height to O(dy^2))."""
    if not width > 0:
        raise ValueError(f"width must be positive, got {width!r}")
    p = _monotone_in_y(line)
    dy = width if dy is None else dy
    ys = np.linspace(y_range[0], y_range[1], max(2, int(np.ceil((y_range[1] - y_range[0]) / dy)) + 1))

    def x_of(y):  # linear extension beyond the ends
        x = np.interp(y, p[:, 1], p[:, 0])
        lo, hi = y < p[0, 1], y > p[-1, 1]
        s0 = (p[1, 0] - p[0, 0]) / (p[1, 1] - p[0, 1])
        s1 = (p[-1, 0] - p[-2, 0]) / (p[-1, 1] - p[-2, 1])
        x = np.where(lo, p[0, 0] + s0 * (y - p[0, 1]), x)
        return np.where(hi, p[-1, 0] + s1 * (y - p[-1, 1]), x)

    xc = x_of(ys)
    k_lo = int(np.floor((x_range[0] - xc.max()) / width))
    k_hi = int(np.ceil((x_range[1] - xc.min()) / width))
    ks = np.arange(k_lo, k_hi + 1)
    X = xc[:, None] + width * ks[None, :]
    Y = np.broadcast_to(ys[:, None], X.shape)
    points = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    idx = np.arange(X.size).reshape(X.shape)
    v0, v1, v2, v3 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    triangles = np.vstack([np.c_[v0, v1, v2], np.c_[v0, v2, v3]])
    # a row's two triangles per strip: the fibre along the row's strip edges (their common direction)
    d = np.column_stack([np.diff(xc), np.diff(ys)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    per_row = np.repeat(d, len(ks) - 1, axis=0)
    d = np.vstack([per_row, per_row])
    return points, triangles, np.hstack([d, np.zeros((len(d), 1))])


def boundary_loop(points, triangles) -> np.ndarray:
    """The outer boundary of a triangulated surface as a closed polyline (k + 1, 3): its boundary
    edges (those of one triangle) directed as their triangles run, followed from edge to edge
    into cycles (at a vertex where the boundary touches itself, the first unused edge), the
    longest cycle."""
    T = np.asarray(triangles, dtype=np.int64)
    directed = np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    bnd = directed[count[inv.reshape(-1)] == 1]
    out: dict[int, list[int]] = {}
    for a, b in bnd:
        out.setdefault(int(a), []).append(int(b))
    P = np.asarray(points, dtype=float)
    best, best_len = [], -1.0
    while out:
        start = next(iter(out))
        cycle, cur = [start], start
        while True:
            nxt = out[cur].pop()
            if not out[cur]:
                del out[cur]
            cur = nxt
            if cur == start:
                break
            if cur not in out:
                raise ValueError("boundary_loop: the boundary does not close (triangles not consistently oriented)")
            cycle.append(cur)
        length = polyline_length(P[cycle + cycle[:1]])
        if length > best_len:
            best, best_len = cycle, length
    if not best:
        return np.zeros((0, 3))
    return np.vstack([P[best], P[best[:1]]])


def rigid_fit(a, b):
    """The rotation R (2 x 2) and translation t that best map flat points a (k, 2) onto b (k, 2)
    in least squares (Kabsch); returns (R, t, largest distance |R a + t - b|)."""
    a, b = np.asarray(a, dtype=float)[:, :2], np.asarray(b, dtype=float)[:, :2]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    H = (a - ca).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    t = cb - R @ ca
    return R, t, float(np.linalg.norm(a @ R.T + t - b, axis=1).max()) if len(a) else 0.0
