"""The rigid-tool interface: ``RigidTool`` and its answer ``ToolQuery``.

For points x (an (n, 3) array, mm) a tool answers ``query(x)``: the signed gap g (n,) (mm; > 0
outside (above) the tool, < 0 inside; |g| the distance to the closest point of the tool surface,
unless the tool says otherwise), the outward unit normal n (n, 3) at the closest point, the closest
point c (n, 3) -- so that x = c + g n for a point off the surface of a smooth tool -- and
``distance`` (n,) bool: where g is a signed distance, whose gradient is n.

``linearisation(x)`` gives what a penalty contact needs to linearise its force k <-g> n
(``fenform.contact.PenaltyContact``): grad g (n, 3), the normal where g is a distance and central
differences of g elsewhere, and grad n (n, 3, 3) (1/mm), [i, a, b] = d n_a / d x_b, central
differences of n over a step of 1e-3 mm by default (error O(step^2 x curvature^2), plus the
round-off of the tool's answers over the step).

The helpers check and normalise the points and vectors the tools take: (n, 3) float64 arrays of
finite coordinates, unit vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _as_points(points) -> np.ndarray:
    """(n, 3) float64 C-contiguous copy-free view of ``points``, or a clear ValueError."""
    try:
        x = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"points must be a numeric (n, 3) array: {e}") from None
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {x.shape}"
                         + (" (a single point? pass points[None, :])" if x.shape == (3,) else ""))
    if not np.all(np.isfinite(x)):
        raise ValueError("points contain NaN or infinite coordinates")
    return np.ascontiguousarray(x)


def _vector3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be a finite 3-vector, got {v!r}")
    return a


def _unit(v, what: str) -> np.ndarray:
    a = _vector3(v, what)
    n = np.linalg.norm(a)
    if not n > 0:
        raise ValueError(f"{what} must be non-zero")
    return a / n


def _normalise_rows(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.divide(v, n, out=np.zeros_like(v), where=n > 0)
    if fallback is not None:
        bad = n[..., 0] == 0
        if np.any(bad):
            out[bad] = fallback[bad] if np.ndim(fallback) > 1 else fallback
    return out


def _any_perpendicular(a: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to the unit vector a (3,)."""
    e = np.eye(3)[np.argmin(np.abs(a))]
    p = np.cross(a, e)
    return p / np.linalg.norm(p)


@dataclass
class ToolQuery:
    """Result of ``RigidTool.query``: signed gap (n,), outward unit normal (n, 3), closest point (n, 3),
    and ``distance`` (n,) bool: where the gap is a signed distance (its gradient is the normal)."""

    gap: np.ndarray
    normal: np.ndarray
    closest: np.ndarray
    distance: np.ndarray | None = None

    def subset(self, idx) -> "ToolQuery":
        return ToolQuery(self.gap[idx], self.normal[idx], self.closest[idx],
                         None if self.distance is None else self.distance[idx])


class RigidTool:
    """Base class of every rigid tool. Subclasses implement ``_query(x) -> (gap, normal, closest)``
    (or ``(gap, normal, closest, distance)``, distance a bool mask: where the gap is a signed
    distance, when that varies from point to point; else the class flag ``gap_gradient_is_normal``).

    ``gap`` > 0 outside (above) the tool, < 0 inside; |gap| is the distance to
    the closest point of the tool surface; ``normal`` is the outward unit normal
    at that closest point (so that, for a point off the surface of a smooth tool,
    x = closest + gap * normal).
    """

    name: str = "tool"
    #: True when the gap is a signed distance, whose gradient is the unit normal at the closest
    #: point: ``linearisation`` then returns the normal instead of differencing the gap.
    gap_gradient_is_normal: bool = False  # the default of ToolQuery.distance

    def _query(self, x: np.ndarray):  # pragma: no cover - abstract
        raise NotImplementedError

    def linearisation(self, points, step: float = 1e-3, normal_gradient: bool = True,
                      query: ToolQuery | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The gradients of the signed gap, (n, 3), and of the normal, (n, 3, 3) with
        [i, a, b] = d n_a / d x_b, at points (n, 3): what a penalty contact needs to
        linearise its force k <-g> n consistently (``PenaltyContact``).

        Where the gap is a signed distance (``ToolQuery.distance``) its gradient is the normal.
        Elsewhere (the projected gap of ``GraphTool``, a blended normal of ``MeshTool``, a
        ``ToolUnion`` of such) it is differenced, and so is the normal where
        ``normal_gradient`` (else grad n is returned as 0): central differences over ``step``
        (mm) in x, y and z, six more queries per differenced point, in one call. The projected
        gap's gradient differs from the normal by O(gap x curvature), so the normal in its place
        would make a contact's tangent inconsistent. The default step, 1e-3 mm, balances
        truncation (step^2 x curvature^2) against the noise of the tool's answers divided by the
        step (above round-off for a height whose gradient is itself differenced).
        ``query``: this tool's answer at the points, if already at hand.
        """
        x = _as_points(points)
        n = len(x)
        if not (np.isfinite(step) and step > 0):
            raise ValueError(f"linearisation: step must be positive (mm), got {step!r}")
        q = self.query(x) if query is None else query
        exact = q.distance if q.distance is not None else np.full(n, bool(self.gap_gradient_is_normal))
        grad_g = np.array(q.normal, dtype=float).reshape(n, 3)
        grad_n = np.zeros((n, 3, 3))
        fd = np.flatnonzero(np.ones(n, bool) if normal_gradient else ~exact)
        if len(fd):
            shifts = step * np.vstack([np.eye(3), -np.eye(3)])  # (6, 3)
            qs = self.query((x[fd][None, :, :] + shifts[:, None, :]).reshape(-1, 3))
            g = qs.gap.reshape(6, len(fd))
            if normal_gradient:
                nn = qs.normal.reshape(6, len(fd), 3)
                grad_n[fd] = ((nn[:3] - nn[3:]) / (2.0 * step)).transpose(1, 2, 0)
            inexact = ~exact[fd]
            grad_g[fd[inexact]] = ((g[:3, inexact] - g[3:, inexact]) / (2.0 * step)).T
        return grad_g, grad_n

    def query(self, points) -> ToolQuery:
        x = _as_points(points)
        if len(x) == 0:
            return ToolQuery(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool))
        res = self._query(x)
        dist = res[3] if len(res) > 3 else np.full(len(x), bool(self.gap_gradient_is_normal))
        return ToolQuery(res[0], res[1], res[2], dist)

    def gap_and_normal(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Signed gap (n,) and outward unit normal (n, 3) for points (n, 3)."""
        q = self.query(points)
        return q.gap, q.normal

    def gap(self, points) -> np.ndarray:
        return self.query(points).gap

    def closest_points(self, points) -> np.ndarray:
        """The closest points (n, 3) on the tool surface."""
        return self.query(points).closest

    def __repr__(self):
        return f"<{type(self).__name__} {self.name!r}>"
