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

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import compat
from .tools import MeshTool

log = logging.getLogger("fenform")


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


def _x_of(p, y):
    """x(y) of a trajectory (monotone in y), continued straight beyond its ends."""
    x = np.interp(y, p[:, 1], p[:, 0])
    s0 = (p[1, 0] - p[0, 0]) / (p[1, 1] - p[0, 1])
    s1 = (p[-1, 0] - p[-2, 0]) / (p[-1, 1] - p[-2, 1])
    x = np.where(y < p[0, 1], p[0, 0] + s0 * (y - p[0, 1]), x)
    return np.where(y > p[-1, 1], p[-1, 0] + s1 * (y - p[-1, 1]), x)


def course_of(courses, points) -> np.ndarray:
    """Which CTS course lays each flat point (k, 2 or 3): ``courses`` is a list of trajectories
    y -> x(y) (polylines monotone in y), one per course, each course the band of its own
    trajectory's translates nearest to it; a point belongs to the course whose trajectory is
    nearest in x at the point's y (continued straight beyond its ends). Returns indices (k,)."""
    P = np.asarray(points, dtype=float)
    if len(courses) == 1:
        return np.zeros(len(P), dtype=int)
    x = np.stack([_x_of(_monotone_in_y(c), P[:, 1]) for c in courses], axis=1)
    return np.argmin(np.abs(x - P[:, :1]), axis=1)


def cts_tangent(courses, points) -> np.ndarray:
    """The CTS fibre (k, 3) at flat points (k, 2 or 3): the tangent at the point's y of the
    trajectory of the course that lays it (``course_of``; a single trajectory (n, 2) is one
    course)."""
    courses = [courses] if np.ndim(courses[0]) == 1 else list(courses)
    P = np.asarray(points, dtype=float)
    k = course_of(courses, P)
    t = np.zeros((len(P), 3))
    for i, c in enumerate(courses):
        m = k == i
        if m.any():
            t[m] = trajectory_tangent(c, P[m, 1])
    return t


def cts_fibre_error(line, points, fibres) -> np.ndarray:
    """The angle (deg, in [0, 90]) between flat fibres (k, 3) at flat points (k, 2 or 3) and the
    CTS fibre there (``cts_tangent``: the trajectory's tangent at the point's y; ``line`` one
    trajectory or a list of courses' trajectories)."""
    from .post import line_angle_deg

    t = cts_tangent(line, points)
    return line_angle_deg(t[:, :2], np.asarray(fibres, dtype=float)[:, :2])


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

    xc = _x_of(p, ys)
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


def cts_slopes(points, fibres, weights, y_edges, statistic: str = "mean") -> tuple[np.ndarray, np.ndarray]:
    """The CTS projection of a flat fibre field: per row y_edges[i] <= y < y_edges[i + 1], the
    slope dx/dy of the one trajectory whose translates fit the fibres (k, 3) at the flat points
    (k, 2 or 3) best, weighted (e.g. by area), a fibre's sign not counting: with ``statistic``
    "mean" the weighted mean of a_x / a_y over the row (the least-squares fit in the slope),
    with "midrange" the midpoint of the row's weighted 5th and 95th percentiles (what narrows the
    row's tail). Returns (the rows' mid-heights, the slopes) of the rows that hold points;
    ValueError for fibres across the span (a_y = 0) or an unknown ``statistic``."""
    from .post import weighted_percentile

    if statistic not in ("mean", "midrange"):
        raise ValueError(f"statistic must be 'mean' or 'midrange', got {statistic!r}")
    P, a, w = np.asarray(points, dtype=float), np.asarray(fibres, dtype=float), np.asarray(weights, dtype=float)
    keep = w > 0  # (cells of no weight do not count, whatever their fibre)
    P, a, w = P[keep], a[keep], w[keep]
    if not np.all(np.isfinite(a)) or np.any(np.abs(a[:, 1]) < 1e-12 * np.linalg.norm(a, axis=1)):
        raise ValueError("cts_slopes: fibres across the span (a_y = 0) or not finite have no slope dx/dy")
    slope = a[:, 0] / a[:, 1]
    row = np.digitize(P[:, 1], y_edges) - 1
    mids, out = [], []
    for i in range(len(y_edges) - 1):
        m = row == i
        if m.any() and w[m].sum() > 0:
            mids.append(0.5 * (y_edges[i] + y_edges[i + 1]))
            if statistic == "mean":
                out.append(float(np.sum(w[m] * slope[m]) / w[m].sum()))
            else:
                out.append(0.5 * float(np.sum(weighted_percentile(slope[m], w[m], [5.0, 95.0]))))
    return np.asarray(mids), np.asarray(out)


def relaxed_trajectory(line, y_target, slope_target, relaxation: float = 1.0) -> np.ndarray:
    """One step of the correction loop on a CTS trajectory y -> x(y) (k, 2, monotone in y): its
    slope s = dx/dy at its own heights moves towards the target slopes (``cts_slopes``,
    interpolated, held constant beyond their ends) by s + omega (s_target - s), omega =
    ``relaxation`` in (0, 1], and the new trajectory is the integral of the new slope, through
    the old one's point at mid-span (the tows' lateral position is the preform's placement, not
    the loop's unknown). Converges as (1 - omega)^k where the target does not depend on the
    trajectory."""
    if not 0 < relaxation <= 1:
        raise ValueError(f"relaxation must be in (0, 1], got {relaxation!r}")
    p = _monotone_in_y(line)
    y = p[:, 1]
    s_old = np.diff(p[:, 0]) / np.diff(y)  # per segment
    y_seg = 0.5 * (y[1:] + y[:-1])
    s_new = s_old + relaxation * (np.interp(y_seg, y_target, slope_target) - s_old)
    x = np.concatenate([[0.0], np.cumsum(s_new * np.diff(y))])
    k = len(y) // 2
    return np.column_stack([x - x[k] + p[k, 0], y])


def limit_steering(line, min_radius: float, iterations: int = 30) -> np.ndarray:
    """The trajectory y -> x(y) (a polyline (k, 2) monotone in y) nearest to ``line`` whose steering
    radius is nowhere below ``min_radius`` (mm; 0 or inf: no limit, the line itself), at the same
    heights and through the same point at mid-span.

    The circle through three consecutive points, d1 and d2 apart in y, with segment slopes a, b
    (dx/dy), has the radius sqrt((1 + a^2) (1 + b^2) ((a d1 + b d2)^2 + (d1 + d2)^2)) / (2 |b - a|)
    (on even heights dy f(a, b) / |b - a|, f -> (1 + a^2)^(3/2)). The slopes solve the quadratic
    programme: minimise sum dy_i (s_i - s_i^0)^2 subject to that radius >= ``min_radius`` at
    every interior point, linear in the slope change with the square root taken from the last
    iterate (SLSQP, at most ``iterations`` passes, until the bound holds for the result to 1e-6).
    ``steering_radius`` of the result is then ``min_radius`` to 1e-5 where the limit binds
    (tests/test_unforming.py).
    ValueError for a negative ``min_radius``."""
    import scipy.optimize

    if not min_radius >= 0:
        raise ValueError(f"min_radius must be non-negative, got {min_radius!r}")
    p = _monotone_in_y(line)
    if min_radius == 0 or not np.isfinite(min_radius) or len(p) < 3:
        return p.copy()
    y = p[:, 1]
    dy = np.diff(y)
    s0 = np.diff(p[:, 0]) / dy
    d1, d2 = dy[:-1], dy[1:]
    D = np.diff(np.eye(len(s0)), axis=0)  # (s_(i+1) - s_i) = D s

    def bound(q):  # |b - a| at which the circle through the three points has radius min_radius
        a, b = q[:-1], q[1:]
        return np.sqrt((1 + a * a) * (1 + b * b) * ((a * d1 + b * d2) ** 2 + (d1 + d2) ** 2)) / (2 * min_radius)

    if np.all(np.abs(D @ s0) <= bound(s0)):
        return p.copy()  # (the line meets the limit: as it is)
    s = s0.copy()
    for _ in range(iterations):
        if np.all(np.abs(D @ s) <= bound(s) * (1 + 1e-6)):
            break
        res = scipy.optimize.minimize(
            lambda q: float(np.sum(dy * (q - s0) ** 2)), s, jac=lambda q: 2 * dy * (q - s0), method="SLSQP",
            constraints=[{"type": "ineq", "fun": lambda q, b=bound(s): b - D @ q, "jac": lambda q: -D},
                         {"type": "ineq", "fun": lambda q, b=bound(s): b + D @ q, "jac": lambda q: D}],
            options={"ftol": 1e-14, "maxiter": 500})
        s = res.x
    x = np.concatenate([[0.0], np.cumsum(s * dy)])
    k = len(y) // 2
    return np.column_stack([x - x[k] + p[k, 0], y])


def cts_correction(line, points, triangles, fibres, weights, width: float, relaxation: float = 1.0,
                   min_radius: float = 0.0, statistic: str = "mean") -> np.ndarray:
    """The correction loop's step on a CTS trajectory ``line`` (k, 2): the target flat fibres
    (per cell of the flat triangulation ``points``, ``triangles``: the design pulled back through
    the steered preform's own forming map) projected onto what CTS lays (``cts_slopes`` over rows
    of ``width``, weighted per cell by ``weights``, e.g. the cells' areas on the part and 0 off it,
    by the row ``statistic``),
    the trajectory relaxed towards it (``relaxed_trajectory``) and held to the machine's smallest
    steering radius ``min_radius`` (``limit_steering``; 0: none)."""
    P, T = np.asarray(points, dtype=float), np.asarray(triangles)
    c = P[T].mean(axis=1)
    y0, y1 = c[:, 1].min(), c[:, 1].max()
    edges = np.arange(y0, y1 + width, width)
    edges[-1] = max(edges[-1], np.nextafter(y1, np.inf))  # (the last centroid inside the last row)
    y_mid, target = cts_slopes(c, fibres, weights, edges, statistic)
    if not len(y_mid):
        raise ValueError("cts_correction: no cell of positive weight (none on the part?)")
    return limit_steering(relaxed_trajectory(line, y_mid, target, relaxation), min_radius)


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


# ------------------------------------------------------------------------------ the paper's method
def vertex_normals(points, triangles) -> np.ndarray:
    """Unit vertex normals (n, 3) of a triangulated surface: the sum of its triangles' area
    vectors (x1 - x0) x (x2 - x0) at each vertex, normalised (area-weighted; a vertex of no
    triangle gets e_z)."""
    P, T = np.asarray(points, dtype=float), np.asarray(triangles, dtype=np.int64)
    a = np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]])
    n = np.zeros_like(P)
    for k in range(3):
        np.add.at(n, T[:, k], a)
    norm = np.linalg.norm(n, axis=1)
    n[norm == 0] = (0.0, 0.0, 1.0)
    return n / np.where(norm == 0, 1.0, norm)[:, None]


@dataclass
class UnformingStep:
    """A converged step of ``DirichletUnforming``: s (frames un-done from the formed one), the
    history frame position K - s, Newton iterations, cut-backs before it, the nodes sliding
    (fraction of the friction's history nodes whose step slid) and the largest accumulated slip (mm)."""

    s: float
    frame: float
    newton_iterations: int
    cutbacks: int
    sliding_fraction: float
    slip_max_mm: float


class DirichletUnforming:
    """Un-forming as Sun et al. (2021) do it: the designed preform carried to flat between
    diaphragms that follow the forming history backwards as Dirichlet data (docs/design.md,
    section 12).

    The preform is a sheet of its own (``kinematics.Sheet``, P1) whose reference is the designed
    preform's mid-surface ``mesh`` (a surface mesh in 3D), stress-free there, with the designed
    fibres ``fibre`` (a UFL 3-vector or DG0 Function tangent to the mesh) and the membrane energy
    W of ``material`` (``materials.FibreMembrane``: Pi_m = int W dA). The diaphragms are not
    unknowns: the stack of the forming map ``fmap`` (reference X_s, triangles) takes the frames
    U_k (``frames[k]``, (n, >= 3), k = 0 the flat start, K the formed state) backwards, linear in
    between: the load parameter s in [0, K] puts the stack at U(K - s). Every preform node i
    (reference X_i) has a partner point on the stack, found once by closest-point projection
    onto the formed frame and kept in the stack's reference coordinates (triangle, barycentric
    weights w_i: ``FormedMap.pull_back``), so that its position at s is p_i = sum_j w_ij
    (X_s + U(K - s))_j. With r = X + u - p, the partner normal n (the stack's area-weighted vertex
    normals interpolated by w and normalised) and r_0 = X - p at s = 0:

        normal:   k_n (r.n - (1 - s/K) r_0.n_0) (v.n)   a bilateral penalty (the preform is held
                                                   between both diaphragms), ``penalty`` MPa/mm;
                                                   the designed preform's offset from the formed
                                                   stack (its distance to it, the surrogate's
                                                   error) fades, so that the flat preform lies on
                                                   the flat stack
        tangent:  ``contact.CoulombFriction``      slip r, normal n, pressure 2 p_c (the
                                                   compaction ``pressure`` on both faces),
                                                   friction ``mu``, slip length ``slip_length``

    both node-wise (vertex rule). The equilibria dPi_m(u; v) + normal + friction = 0 are found
    in steps of at most ``max_frames`` frames (``run``: cut back on failure), the friction's
    history committed after each: every step reported is an equilibrium. Tied
    limit (mu -> infinity, l -> 0): the preform follows its partners, the ``pullback`` answer. The
    friction ``mu``, ``pressure`` and ``slip_length`` must be positive (mu = 0 leaves the preform
    floating in its plane), ``penalty`` positive; ValueError otherwise, and for frames that do not
    match the map.

    Attributes after ``run``: ``sheet`` (its ``u`` the flat preform's displacement), ``friction``,
    ``steps`` (``UnformingStep`` list), ``pulled`` (the partners' ``PullBack``: ``distance`` the
    preform's distance to the formed stack)."""

    def __init__(self, mesh, fibre, material, fmap: FormedMap, frames, mu: float = 0.52, pressure: float = 0.1,
                 slip_length: float = 0.05, penalty: float = 100.0, max_frames: float = 1.0, options=None):
        import dolfinx.fem
        import ufl

        from .contact import CoulombFriction
        from .kinematics import Sheet, vertex_dx
        from .solvers import NonlinearProblem

        import numbers

        for name, value in (("mu", mu), ("pressure", pressure), ("slip_length", slip_length),
                            ("penalty", penalty), ("max_frames", max_frames)):
            if isinstance(value, bool) or not (isinstance(value, numbers.Real) and np.isfinite(value) and value > 0):
                raise ValueError(f"DirichletUnforming: {name} must be a positive number, got {value!r}")
        frames = [np.asarray(f, dtype=float) for f in frames]
        if len(frames) < 2 or any(f.ndim != 2 or f.shape[0] != len(fmap.reference) or f.shape[1] < 3
                                  for f in frames):
            raise ValueError(f"DirichletUnforming: the frames must be two or more ({len(fmap.reference)}, >= 3) "
                             f"arrays, one per stored step of the stack")
        self.fmap, self.frames, self.K = fmap, [f[:, :3] for f in frames], len(frames) - 1
        self.max_frames = float(max_frames)
        self.sheet = sheet = Sheet(mesh, degree=1, fibre=fibre)
        V = sheet.V
        self.X = V.tabulate_dof_coordinates()[:, :3].copy()  # the local (owned and ghost) nodes
        self.pulled = fmap.pull_back(self.X)
        self.d = dolfinx.fem.Function(V, name="partner_displacement")  # p - X
        self.n = dolfinx.fem.Function(V, name="partner_normal")
        self.gap0 = dolfinx.fem.Function(compat.function_space(mesh, "Lagrange", 1), name="gap0")
        self._fade = dolfinx.fem.Constant(mesh, 1.0)  # 1 - s/K: the designed offset, faded to flat
        self.set_load(0.0)
        r0 = -self.d.x.array.reshape(-1, 3)
        self.gap0.x.array[:] = np.sum(r0 * self.n.x.array.reshape(-1, 3), axis=1)
        u, v = sheet.u, ufl.TestFunction(V)
        dxv = vertex_dx(mesh)
        r = u - self.d
        self._kn = dolfinx.fem.Constant(mesh, float(penalty))
        self.friction = CoulombFriction(r, self.n, 2.0 * float(pressure), mu, slip_length, dx=dxv, mesh=mesh,
                                        degree=1, u=u)
        # the vertex rule for the membrane too: exact for P1 (F constant per cell), and FFCx 0.5
        # defines the manifold's Jacobian twice in a kernel of two quadrature rules
        self.energy = material.energy(sheet) * dxv
        F = ufl.derivative(self.energy, u, v) + self._kn * (ufl.dot(r, self.n) - self._fade * self.gap0) * ufl.dot(self.n, v) * dxv \
            + self.friction.residual(v)
        self.problem = NonlinearProblem(F, u, prefix="unforming_", options=options)
        self.steps: list[UnformingStep] = []
        # the preform node of every friction history dof (cell vertices: DG1 and P1 alike)
        self._history_node = np.empty(len(self.friction.slip_n.x.array) // 3, dtype=np.int64)
        self._history_node[compat.dofmap_array(self.friction.H3).ravel()] = compat.dofmap_array(V).ravel()

    def set_load(self, s: float):
        """Put the partners at s frames un-done from the formed one (the stack at frame K - s,
        linear between frames): their displacement from the preform's nodes and their normals;
        keeps the partner triangles' deformation gradients and normals for ``_convect``."""
        k = min(max(self.K - float(s), 0.0), float(self.K))
        k_undone = self.K - k
        lo = int(np.floor(k))
        hi, theta = min(lo + 1, self.K), k - lo
        U = (1.0 - theta) * self.frames[lo] + theta * self.frames[hi] if theta > 0 else self.frames[lo]
        x = self.fmap.reference + U
        p = self.fmap.carry(self.pulled, U)
        T = self.fmap.triangles[self.pulled.triangle]
        N = vertex_normals(x, self.fmap.triangles)[T]
        n = np.einsum("ki,kij->kj", self.pulled.weights, N)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        self.d.x.array[:] = (p - self.X).ravel()
        self.n.x.array[:] = n.ravel()
        self._fade.value = 1.0 - k_undone / self.K
        F = deformation_gradients(self.fmap.reference, x, T.reshape(-1, 3))
        nt = np.cross(F[:, :, 0], F[:, :, 1])
        self._frame = (F, nt / np.linalg.norm(nt, axis=1, keepdims=True))

    def _convect(self, old, new):
        """Carry the friction's history (slip and traction, 3-vectors per cell vertex) with the
        stack from one load to the next: by M = F' F^+ + n' n per node (F, n: the partner
        triangle's deformation gradient and normal at the old load, F', n' at the new), so that
        a preform that sticks to its partner, the normal offset included, slips by nothing
        however far the stack turns (the twisted plate's edges turn by tens of degrees on
        un-forming; measured in a fixed frame, the turning read as slip); the traction by the
        rotation of M (its polar factor). Returns M (per node)."""
        (F0, n0), (F1, n1) = old, new
        M = np.einsum("kij,kjl->kil", F1, np.linalg.pinv(F0)) + np.einsum("ki,kj->kij", n1, n0)
        U, _, Vt = np.linalg.svd(M)
        R = np.einsum("kij,kjl->kil", U, Vt)  # the rotation of M (polar): a traction turns, not stretches
        node = self._history_node
        for f, Q in ((self.friction.slip_n, M), (self.friction.traction_n, R)):
            a = f.x.array.reshape(-1, 3)
            a[:] = np.einsum("kij,kj->ki", Q[node], a)
        return M

    def run(self, on_step=None):
        """Un-form from the formed frame to the flat start; ``on_step(step)`` after each converged
        step (an ``UnformingStep``). Newton starts every step from the last equilibrium moved
        with its partners (x' - p' = M (x - p), ``_convect``: the tied guess; the friction's trial
        is then stick); steps of ``max_frames`` frames (the last may take up to 1.2 of one), halved
        after a failed solve and grown back after easy ones (``stepping.StepController``). Returns the steps. Raises
        ``solvers.SolverError`` naming the frame where the stepping failed (the steps before it
        are kept in ``steps``, the state is the last equilibrium)."""
        from mpi4py import MPI

        from .solvers import SolverError
        from .stepping import StepController

        comm = self.sheet.mesh.comm
        fr, u = self.friction, self.sheet.u
        describe = lambda s: f"frame {self.K - s:.4g} of the history ({s:.4g} frames un-done)"
        steps = StepController(0.0, float(self.K), self.max_frames, self.max_frames, 1e-3 * self.max_frames,
                               growth=2.0, easy_iterations=6)
        cutbacks = 0
        while not steps.done:
            s, s_new = steps.t, steps.next_time()
            u_n, d_n, frame_n = u.x.array.copy(), self.d.x.array.copy(), self._frame
            history = [f.x.array.copy() for f in (fr.slip_n, fr.traction_n)]
            self.set_load(s_new)
            M = self._convect(frame_n, self._frame)
            # Newton's start: the preform stuck to its partners, x' - p' = M (x - p)
            r_n = (u_n - d_n).reshape(-1, 3)
            u.x.array[:] = self.d.x.array + np.einsum("kij,kj->ki", M, r_n).ravel()
            try:
                its = self.problem.solve()
            except SolverError as err:
                cutbacks += 1
                u.x.array[:] = u_n
                self.set_load(s)
                for f, a in zip((fr.slip_n, fr.traction_n), history):
                    f.x.array[:] = a
                log.info("  un-forming step to %s failed (%s); cutting back", describe(s_new), err)
                if not steps.cut_back(s_new - s):
                    raise SolverError(f"un-forming failed at {describe(s_new)} (last equilibrium: {describe(s)}, "
                                      f"the step below {steps.dt_min:g} frames): {err}") from err
                continue
            before = fr.accumulated_slip.x.array.copy()
            fr.commit()
            slid = fr.accumulated_slip.x.array - before
            owned = fr.H.dofmap.index_map.size_local  # (the owned cells' vertices: each counted once)
            moved = comm.allreduce(int(np.sum(slid[:owned] > 1e-6 * fr.slip_length)), op=MPI.SUM)
            total = comm.allreduce(owned, op=MPI.SUM)
            smax = comm.allreduce(float(fr.accumulated_slip.x.array.max(initial=0.0)), op=MPI.MAX)
            step = UnformingStep(s=float(s_new), frame=float(self.K - s_new), newton_iterations=int(its),
                                 cutbacks=cutbacks, sliding_fraction=moved / max(total, 1), slip_max_mm=smax)
            self.steps.append(step)
            log.info("un-forming step %d: %s, %d Newton iterations, %.0f %% of the nodes sliding", len(self.steps),
                     describe(s_new), its, 100 * step.sliding_fraction)
            if on_step is not None:
                on_step(step)
            steps.accept(s_new, its, cutbacks)
            cutbacks = 0
        return self.steps

    # -- the flat preform ------------------------------------------------------------------
    def flat_fields(self) -> dict:
        """``flat_preform_fields`` of the preform's current state (the flat one after ``run``),
        with the P1 ``slip`` (the accumulated sliding on the diaphragms, mm)."""
        fields = flat_preform_fields(self.sheet)
        fields["slip"] = self.friction.output_fields()[0]
        return fields

    def residual_norm(self) -> float:
        """|R| (N) of the current state at the current partners."""
        return self.problem.residual_norm()

    def destroy(self):
        self.problem.destroy()


def flat_preform_fields(sheet, u=None) -> dict:
    """DG0 Functions of a preform sheet (curved reference: the design) at the displacement u
    (default its own) that carries it flat: ``fibre_direction`` F a0 / |F a0|, ``fibre_strain``
    |F a0| - 1 (the fibre's length change from the design), ``in_plane_shear_deg`` 90 deg minus
    the angle between F a0 and F b0 (the residual in-plane shear of the flat preform)."""
    import ufl

    from . import post

    F = sheet.F(u)
    Fa, Fb = F * sheet.a0, F * sheet.b0
    la, lb = ufl.sqrt(ufl.dot(Fa, Fa)), ufl.sqrt(ufl.dot(Fb, Fb))
    cos = ufl.dot(Fa, Fb) / (la * lb)
    shear = 90.0 - 180.0 / np.pi * ufl.acos(ufl.max_value(ufl.min_value(cos, 1.0), -1.0))
    return {"fibre_direction": post.cellwise(Fa / la, sheet.mesh, "fibre_direction"),
            "fibre_strain": post.cellwise(la - 1.0, sheet.mesh, "fibre_strain"),
            "in_plane_shear_deg": post.cellwise(shear, sheet.mesh, "in_plane_shear_deg")}


def pullback_displacement(fmap: FormedMap, V, name: str = "u_pullback"):
    """The ``pullback`` un-forming as a displacement on a P1 vector space V of the designed
    preform (its nodes: the designed points): u = X(P) - P, X(P) the flat reference point of P's
    closest point on the formed stack (``FormedMap.pull_back``), computed on every rank for its
    own nodes. Returns (the Function, the nodes' ``PullBack``)."""
    import dolfinx.fem

    P = V.tabulate_dof_coordinates()[:, :3]
    pb = fmap.pull_back(P)
    u = dolfinx.fem.Function(V, name=name)
    u.x.array[:] = (pb.flat - P).ravel()
    return u, pb


# ------------------------------------------------------------------ preform folders
def write_trajectory(path, line):
    """``fibre_path.csv``: one flat trajectory, rows (x_mm, y_mm) (the first two columns of
    ``line``); what ``forming.FlatPreform.from_unforming`` reads."""
    with open(path, "w") as f:
        f.write("x_mm,y_mm\n")
        f.writelines(f"{x:.10g},{y:.10g}\n" for x, y in np.asarray(line, dtype=float)[:, :2])


def write_courses(path, courses):
    """``course_paths.csv``: each CTS course's trajectory, rows (course, x_mm, y_mm)."""
    with open(path, "w") as f:
        f.write("course,x_mm,y_mm\n")
        for k, c in enumerate(courses):
            f.writelines(f"{k},{x:.10g},{y:.10g}\n" for x, y in np.asarray(c, dtype=float)[:, :2])


def read_courses(folder) -> list | None:
    """The CTS courses' trajectories of a preform folder (``course_paths.csv``, ``write_courses``),
    a list of (k, 2) arrays in course order; None where the folder has no such file (one course,
    its ``fibre_path.csv``). ValueError naming the file if it is malformed."""
    path = Path(folder) / "course_paths.csv"
    if not path.exists():
        return None
    try:
        a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as err:
        raise ValueError(f"'{path}' is not a CSV table of course, x_mm, y_mm ({err})") from err
    if a.shape[1] != 3 or not np.all(np.isfinite(a)):
        raise ValueError(f"'{path}' must hold finite (course, x_mm, y_mm) rows")
    ks = np.unique(a[:, 0])
    if not np.array_equal(ks, np.arange(len(ks))):
        raise ValueError(f"'{path}': the courses must be numbered 0, 1, ...")
    courses = [a[a[:, 0] == k, 1:] for k in ks]
    for k, c in enumerate(courses):
        if len(c) < 3 or np.any(np.diff(c[:, 1]) <= 0):
            raise ValueError(f"'{path}': course {k} needs three or more points running monotonically along y")
    return courses


def _require(folder: Path, names):
    """FileNotFoundError naming the first of ``names`` missing from ``folder``."""
    for name in names:
        if not (folder / name).exists():
            raise FileNotFoundError(f"'{folder / name}' is missing")


def _write_preform_summary(target: Path, scene: str, parameters: dict, **figures):
    target.mkdir(parents=True, exist_ok=True)
    (target / "summary.json").write_text(json.dumps({"scene": scene, "parameters": parameters, **figures},
                                                    indent=2) + "\n")


def write_kinematic_preform(unforming_run, target):
    """The kinematic baseline's preform folder (numpy, one rank): a ``twisted-plate-unforming``
    run's outline (``outline.csv``) with its kinematic un-drape's trajectory
    (``kinematic_fibre_path.csv``) as ``fibre_path.csv`` (and its courses', if any), and the run's design
    (``design_h``, ``strip_width``) in ``summary.json``: what ``forming.FlatPreform.from_unforming``
    reads. FileNotFoundError naming a missing file."""
    src, target = Path(unforming_run), Path(target)
    _require(src, ("summary.json", "outline.csv", "kinematic_fibre_path.csv"))
    p = json.loads((src / "summary.json").read_text())["parameters"]
    target.mkdir(parents=True, exist_ok=True)
    shutil.copy(src / "outline.csv", target / "outline.csv")
    shutil.copy(src / "kinematic_fibre_path.csv", target / "fibre_path.csv")
    if (src / "kinematic_course_paths.csv").exists():
        shutil.copy(src / "kinematic_course_paths.csv", target / "course_paths.csv")
    _write_preform_summary(target, "kinematic preform", {"design_h": p["design_h"], "strip_width": p["strip_width"]},
                           source=str(src))


def write_corrected_preform(correction, previous, target, width: float, relaxation: float = 1.0,
                            min_radius: float = 0.0, statistic: str = "mean") -> np.ndarray:
    """The correction loop's preform folder (numpy, one rank): the previous trajectory
    (``previous/fibre_path.csv``) corrected by ``cts_correction`` towards the design pulled back
    through the last pass (``correction/flat_preform.vtu`` of a ``pullback`` un-forming of that
    pass: its fibres on the part, weighted by the cells' flat areas), course by course (the
    previous ``course_paths.csv``, ``course_of``; one course without it; a course with no cell on
    the part keeps its trajectory), over rows of ``width`` mm
    (the rows' ``statistic``), by ``relaxation`` of the way, held to ``min_radius``; its outline the pulled-back design's
    (``correction/outline.csv``). Written to ``target`` as ``forming.FlatPreform.from_unforming``
    reads it, with the angle between the pulled-back fibres and the new tows over the part
    (``cts_fibre_error_on_part_deg``, area-weighted) in ``summary.json``; ``fibre_path.csv`` is
    the middle course's trajectory (course n // 2). Returns the courses' new trajectories. FileNotFoundError naming a missing file."""
    import meshio

    correction, previous, target = Path(correction), Path(previous), Path(target)
    _require(correction, ("flat_preform.vtu", "outline.csv", "summary.json"))
    _require(previous, ("fibre_path.csv",))
    flat = meshio.read(correction / "flat_preform.vtu")
    P, T = flat.points, flat.cells[0].data
    a0 = flat.cell_data["fibre_direction"][0]
    on = flat.cell_data["on_part"][0] > 0.5
    from .post import triangle_areas, weighted_stats

    area = triangle_areas(P, T)

    line = np.loadtxt(previous / "fibre_path.csv", delimiter=",", skiprows=1, ndmin=2)
    old = read_courses(previous) or [line]
    c = P[T].mean(axis=1)
    k = course_of(old, c)
    # (a course with no cell on the part keeps its trajectory)
    courses = [cts_correction(o, P, T, a0, area * on * (k == i), width, relaxation, min_radius, statistic)
               if np.any(on & (k == i)) else np.asarray(o, dtype=float) for i, o in enumerate(old)]
    new = courses[len(courses) // 2]
    floor = weighted_stats(cts_fibre_error(courses, c, a0), area * on, below=(2.0, 5.0))
    design = json.loads((correction / "summary.json").read_text())["parameters"]
    target.mkdir(parents=True, exist_ok=True)
    shutil.copy(correction / "outline.csv", target / "outline.csv")
    write_trajectory(target / "fibre_path.csv", new)
    write_courses(target / "course_paths.csv", courses)
    _write_preform_summary(target, "correction", {
        "design_h": design["design_h"], "strip_width": design["strip_width"], "relaxation": relaxation,
        "min_steering_radius": min_radius, "projection": statistic},
        trajectory_change_max_mm=max(float(np.max(np.abs(n[:, 0] - o[:, 0]))) for n, o in zip(courses, old)),
        steering_radius_min_mm=min(steering_radius(c, smoothing=width) for c in courses),
        cts_fibre_error_on_part_deg=floor)
    return courses
