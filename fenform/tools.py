"""Rigid tools: one interface for the signed gap and the outward normal.

Every tool answers, for a batch of points ``x`` (an (n, 3) array, mm),

    gap, normal = tool.gap_and_normal(x)

with ``gap`` (n,) the *signed distance* to the tool surface -- positive
outside (above) the tool, negative for a point that penetrates it -- and
``normal`` (n, 3) the outward unit normal of the surface at the closest point.
``tool.closest_points(x)`` gives the closest points, ``tool.query(x)`` all
three at once. Queries are vectorised numpy (no Python loop over points) and
purely local: under MPI each rank asks about its own points; a meshed tool is
small and is replicated on every rank, so no communication happens after the
tool is built. A contact penalty then reads, e.g., ``k * min(gap, 0) * normal``.

Tools
-----
``Plane(point, normal)``           half-space below the plane is the tool.
``Sphere(center, radius)``         a solid ball (``inverted=True``: a spherical cavity).
``Cylinder(point, axis, radius)``  an infinite solid cylinder (``inverted=True``: a bore).
``HeightField(f, grad_f)``         the solid below the graph z = f(x, y), with the
                                   *true* closest point (Newton projection onto the graph).
``MeshTool``                       a triangulated surface: from arrays, from a dolfinx
                                   ``MeshData`` (gathered to all ranks), from a gmsh ``.msh``.
``ToolUnion(tools)``               the union of solids (gap = min of the gaps).
``GraphTool(evaluate)``            the solid below z = f(x, y), with the cheap *projected*
                                   gap (z - f) n_z (no closest-point search; for contact).
``HermiteTable(evaluate, bounds, spacing)``  a height and its gradient tabulated on a grid
                                   (bicubic Hermite): a cheap ``evaluate`` for ``GraphTool``.
``Offset(tool, distance)``         the tool grown by ``distance`` along its normal (a layer of
                                   that thickness lying on it).

Accuracy
--------
Plane, Sphere, Cylinder: exact (round-off). HeightField: the sign is always
exact (above/below the graph); the distance is exact to round-off (Newton to
|grad phi| < 1e-10 (1 + |x|)) whenever the foot point found is the global
minimiser. That is guaranteed when the *vertical* gap |z - f(x, y)| is smaller
than the reach of the graph (the reach is at most the smallest radius of
curvature, and at most half the narrowest bottleneck): the safeguarded Newton
iteration starts at the vertical foot point and never increases the distance,
so it ends at a stationary point no farther than the vertical gap, and within
the reach there is only one. Beyond the reach (deep below a ridge, far above a
narrow valley, beside a steep flank) a sampling check catches competing
minima, see ``HeightField``. MeshTool: the exact closest point of the
triangulation (the search is certified, see ``MeshTool``); against the smooth
surface it approximates, the gap error is the local chordal error,
O(kappa h^2) (tests/test_tools.py measures rate 2 on spheres and on the
twisted plate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import ufl

__all__ = [
    "RigidTool", "ToolQuery", "Plane", "Sphere", "Cylinder", "HeightField", "MeshTool", "ToolUnion",
    "GraphTool", "HermiteTable", "Offset",
    "closest_point_on_triangles", "icosphere",
]


# ----------------------------------------------------------------------------------------- helpers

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


# -------------------------------------------------------------------------------------- interface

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
        gap's gradient differs from the normal by O(gap x curvature): on the twisted plate's
        steep skirt by up to 17 %, which made Newton converge linearly (contraction ~0.8 per
        iteration) with the normal in its place. The default step, 1e-3 mm, balances
        truncation (step^2 x curvature^2) against round-off: the twisted plate's skirt height
        has a noise of ~1e-10 mm (its gradient is itself differenced), ~1e-7 in the
        differences. ``query``: this tool's answer at the points, if already at hand.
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


# ---------------------------------------------------------------------------------- analytic tools

class Plane(RigidTool):
    """The half-space {(x - point) . normal < 0} is the tool; ``normal`` points out of it."""

    gap_gradient_is_normal = True

    def __init__(self, point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), name: str = "plane"):
        self.point = _vector3(point, "point")
        self.normal = _unit(normal, "normal")
        self.name = name

    def _query(self, x):
        g = (x - self.point) @ self.normal
        n = np.broadcast_to(self.normal, x.shape).copy()
        return g, n, x - g[:, None] * self.normal

    def ufl_gap_normal(self, x):
        """The gap and normal as UFL of the position ``x`` (a UFL 3-vector): (x - point) . n and n,
        exact and linear in x: ``PenaltyContact`` then needs no nodal gap in its forms."""
        n = ufl.as_vector([float(c) for c in self.normal])
        return ufl.dot(x - ufl.as_vector([float(c) for c in self.point]), n), n


class Sphere(RigidTool):
    """A solid ball (outward normal = radial). ``inverted=True``: the tool fills the outside (a cavity).

    At the centre the closest point is not unique; +z (or -z inverted) is returned.
    """

    gap_gradient_is_normal = True

    def __init__(self, center=(0.0, 0.0, 0.0), radius: float = 1.0, inverted: bool = False, name: str = "sphere"):
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius must be positive, got {radius!r}")
        self.center = _vector3(center, "center")
        self.radius = float(radius)
        self.inverted = bool(inverted)
        self.name = name

    def _query(self, x):
        d = x - self.center
        r = np.linalg.norm(d, axis=1)
        e = _normalise_rows(d, fallback=np.array([0.0, 0.0, 1.0]))
        c = self.center + self.radius * e
        if self.inverted:
            return self.radius - r, -e, c
        return r - self.radius, e, c


class Cylinder(RigidTool):
    """An infinite solid circular cylinder about the line point + t*axis. ``inverted=True``: a bore."""

    gap_gradient_is_normal = True

    def __init__(self, point=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0), radius: float = 1.0,
                 inverted: bool = False, name: str = "cylinder"):
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius must be positive, got {radius!r}")
        self.point = _vector3(point, "point")
        self.axis = _unit(axis, "axis")
        self.radius = float(radius)
        self.inverted = bool(inverted)
        self.name = name

    def _query(self, x):
        d = x - self.point
        t = d @ self.axis
        foot = self.point + t[:, None] * self.axis
        radial = x - foot
        r = np.linalg.norm(radial, axis=1)
        e = _normalise_rows(radial, fallback=_any_perpendicular(self.axis))
        c = foot + self.radius * e
        if self.inverted:
            return self.radius - r, -e, c
        return r - self.radius, e, c


def _differenced_hessian(grad, u, v, gx, gy, rel: float):
    """(f_xx, f_xy, f_yy) by forward differences of ``grad(u, v) -> (f_x, f_y)`` from its values
    (gx, gy) at (u, v), with the step rel x max(1, |u|, |v|); f_xy the mean of both differences."""
    h = rel * np.maximum(1.0, np.maximum(np.abs(u), np.abs(v)))
    gxu, gyu = grad(u + h, v)
    gxv, gyv = grad(u, v + h)
    return (gxu - gx) / h, 0.5 * ((gyu - gy) + (gxv - gx)) / h, (gyv - gy) / h


class HeightField(RigidTool):
    """The solid below the graph z = f(x, y); outward = upward normal (-f_x, -f_y, 1)/sqrt(1 + |grad f|^2).

    The closest point is found by a vectorised, safeguarded Newton iteration on
    phi(u, v) = |(u, v, f(u, v)) - x|^2 / 2 started at the vertical foot point
    (u, v) = (x, y): Newton steps where the Hessian of phi is positive definite,
    Gauss-Newton steps otherwise, a backtracking line search on phi. The Hessian
    of f is ``hess_f`` if given, else forward differences of ``grad_f``; a wrong
    Hessian only slows convergence, the converged point solves grad phi = 0 with
    the exact gradient. ``grad_f=None`` uses central differences of ``f``.

    The sign is always exact. The distance is exact (to ``tol``) when the foot
    point found is the global minimiser, which is guaranteed when the vertical
    gap is below the reach of the graph (see the module docstring). Beyond it
    phi may have several local minima, so Newton's answer is checked: phi is
    evaluated at ``samples`` (16) trial points spread over the disc
    |(u, v) - (x, y)| <= |vertical gap| (the true foot point lies in it,
    because the vertical foot point is at that distance), and a point for which
    a trial point is nearer than Newton's foot point is restarted from the best
    trial point; so are unconverged points and, if ``reach`` is given, every
    point whose vertical gap is at least ``reach``. The better answer is kept.
    The check finds a competing minimum whose basin is wider than the trial
    spacing (~ |vertical gap| * 1.8 / sqrt(samples)); ``samples=0`` turns it off
    (plain Newton: fastest, exact within the reach). ``stats`` holds the counts
    of the last query.

    ``f(x, y)`` and ``grad_f(x, y) -> (f_x, f_y)`` must accept numpy arrays of
    equal shape; ``hess_f(x, y) -> (f_xx, f_xy, f_yy)`` likewise. ``values(x, y) -> (f, f_x, f_y,
    (f_xx, f_xy, f_yy))``, optional: all of them in one call where that costs little more than f
    (a ``HermiteTable``); Newton then takes the Hessian at every point it evaluates.
    """

    gap_gradient_is_normal = True  # a true signed distance

    def __init__(self, f: Callable, grad_f: Callable | None = None, hess_f: Callable | None = None,
                 tol: float = 1e-10, max_iter: int = 50, samples: int = 16, reach: float | None = None,
                 fd_step: float = 1e-5, name: str = "height-field", values: Callable | None = None):
        if not callable(f):
            raise ValueError("f must be callable f(x, y) -> z")
        self.f = f
        self.values = values
        self.grad_f = grad_f
        self.hess_f = hess_f
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.reach = None if reach is None else float(reach)
        self.samples = max(0, int(samples))
        self.fd_step = float(fd_step)
        self.name = name
        self.stats = {}

    # --- evaluation of f and its derivatives on arrays
    def _f(self, u, v):
        return np.broadcast_to(np.asarray(self.f(u, v), dtype=np.float64), u.shape)

    def _grad(self, u, v):
        if self.grad_f is None:
            h = self.fd_step * np.maximum(1.0, np.maximum(np.abs(u), np.abs(v)))
            return ((self._f(u + h, v) - self._f(u - h, v)) / (2 * h),
                    (self._f(u, v + h) - self._f(u, v - h)) / (2 * h))
        gx, gy = self.grad_f(u, v)
        return (np.broadcast_to(np.asarray(gx, dtype=np.float64), u.shape),
                np.broadcast_to(np.asarray(gy, dtype=np.float64), u.shape))

    def _hess(self, u, v, gx, gy):
        if self.hess_f is not None:
            hxx, hxy, hyy = self.hess_f(u, v)
            return tuple(np.broadcast_to(np.asarray(a, dtype=np.float64), u.shape) for a in (hxx, hxy, hyy))
        # forward differences of the gradient; of a finite-difference gradient, a larger step
        rel = 1e-6 if self.grad_f is not None else 10 * self.fd_step
        return _differenced_hessian(self._grad, u, v, gx, gy, rel)

    def normal_at(self, u, v) -> np.ndarray:
        gx, gy = self._grad(np.asarray(u, float), np.asarray(v, float))
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def _newton(self, x, u, v):
        """Safeguarded Newton for the foot points of x (m, 3) from (u, v). Returns u, v, converged and
        (f, f_x, f_y, (f_xx, f_xy, f_yy) as a (3, m) array, or None without ``values``) at the returned (u, v).

        The height and its derivatives at an accepted line-search point are those of the next
        iterate: each point's iterate is evaluated once (with ``values``, the Hessian with it)."""
        px, py, pz = x[:, 0], x[:, 1], x[:, 2]
        u = u.copy()
        v = v.copy()
        conv = np.zeros(len(x), bool)
        act = np.arange(len(x))
        scale = 1.0 + np.abs(x).max(axis=1)
        carry = self.values is not None  # the Hessian comes with every evaluation
        if carry:
            f, gx_all, gy_all, H = self.values(u, v)
        else:
            f, (gx_all, gy_all), H = self._f(u, v), self._grad(u, v), None
        f, gx_all, gy_all = np.array(f, dtype=float), np.array(gx_all, dtype=float), np.array(gy_all, dtype=float)
        H_all = np.array(H, dtype=float) if carry else None  # (3, m)
        for _ in range(self.max_iter):
            if len(act) == 0:
                break
            ua, va, xa, ya, za = u[act], v[act], px[act], py[act], pz[act]
            fa, gx, gy = f[act], gx_all[act], gy_all[act]
            r0, r1, r2 = ua - xa, va - ya, fa - za
            g0, g1 = r0 + r2 * gx, r1 + r2 * gy
            gn = np.hypot(g0, g1)
            done = gn <= self.tol * scale[act]
            conv[act[done]] = True
            keep = ~done
            act = act[keep]
            if len(act) == 0:
                break
            ua, va, xa, ya, za, fa = ua[keep], va[keep], xa[keep], ya[keep], za[keep], fa[keep]
            gx, gy, r2, g0, g1 = gx[keep], gy[keep], r2[keep], g0[keep], g1[keep]
            # Gauss-Newton matrix J^T J (SPD) and the full Hessian
            a, b, c = 1 + gx * gx, gx * gy, 1 + gy * gy
            hxx, hxy, hyy = H_all[:, act] if carry else self._hess(ua, va, gx, gy)
            A, B, C = a + r2 * hxx, b + r2 * hxy, c + r2 * hyy
            spd = (A > 0) & (A * C - B * B > 1e-12 * (A * C))
            A, B, C = np.where(spd, A, a), np.where(spd, B, b), np.where(spd, C, c)
            det = A * C - B * B
            du = -(C * g0 - B * g1) / det
            dv = -(A * g1 - B * g0) / det
            phi0 = 0.5 * (r0[keep] ** 2 + r1[keep] ** 2 + r2 ** 2)
            slope = g0 * du + g1 * dv  # < 0: descent direction
            alpha = np.ones(len(act))
            ok = np.zeros(len(act), bool)
            for _ls in range(40):
                todo = ~ok
                if not np.any(todo):
                    break
                un = ua[todo] + alpha[todo] * du[todo]
                vn = va[todo] + alpha[todo] * dv[todo]
                if carry:
                    fn, gxn, gyn, Hn = self.values(un, vn)
                else:
                    fn = self._f(un, vn)
                phi = 0.5 * ((un - xa[todo]) ** 2 + (vn - ya[todo]) ** 2 + (fn - za[todo]) ** 2)
                acc = phi <= phi0[todo] + 1e-4 * alpha[todo] * slope[todo] + 1e-15 * scale[act][todo] ** 2
                idx = np.flatnonzero(todo)
                ok[idx[acc]] = True
                alpha[idx[~acc]] *= 0.5
                # the accepted points' values: those of their next iterate (without ``values`` the
                # gradient of the accepted points only, as the next iteration would take it)
                moved = act[idx[acc]]
                f[moved] = fn[acc]
                if carry:
                    gx_all[moved], gy_all[moved] = gxn[acc], gyn[acc]
                    H_all[:, moved] = np.asarray(Hn, dtype=float)[:, acc]
                elif len(moved):
                    gx_all[moved], gy_all[moved] = self._grad(un[acc], vn[acc])
            step = np.where(ok, alpha, 0.0)
            u[act] = ua + step * du
            v[act] = va + step * dv
            tiny = (np.hypot(step * du, step * dv) <= 1e-14 * scale[act]) | ~ok
            # a step too small to change anything: converged to round-off; a failed line search with a
            # gradient at the noise level of a finite-difference grad_f: converged to its accuracy (the
            # distance is stationary, its error is quadratic in that of the foot point); else stuck
            conv[act[tiny & (ok | (gn[keep] <= np.sqrt(self.tol) * scale[act]))]] = True
            act = act[~tiny]
        return u, v, conv, (f, gx_all, gy_all, H_all)

    def _sunflower(self, x, radius, ns):
        """ns trial foot points (m, ns) spread evenly over the discs |(u, v) - (x, y)| <= radius (Vogel spiral)."""
        k = np.arange(ns) + 0.5
        rho, th = np.sqrt(k / ns), k * np.pi * (3 - np.sqrt(5))
        return (x[:, 0:1] + radius[:, None] * rho * np.cos(th), x[:, 1:2] + radius[:, None] * rho * np.sin(th))

    def _dist2(self, x, u, v):
        return (u - x[:, 0]) ** 2 + (v - x[:, 1]) ** 2 + (self._f(u, v) - x[:, 2]) ** 2

    def _query(self, x, start=None):
        """``start``: optional (u0, v0) Newton start (default the vertical foot point (x, y))."""
        fx = self._f(x[:, 0], x[:, 1])
        vgap = x[:, 2] - fx
        u0, v0 = (x[:, 0].copy(), x[:, 1].copy()) if start is None else (np.array(start[0]), np.array(start[1]))
        u, v, conv, (fu, gxu, gyu, Hu) = self._newton(x, u0, v0)
        d2 = (u - x[:, 0]) ** 2 + (v - x[:, 1]) ** 2 + (fu - x[:, 2]) ** 2
        stats = {"unconverged_first_pass": int(np.count_nonzero(~conv))}
        redo = ~conv
        if self.reach is not None:
            redo |= np.abs(vgap) >= self.reach
        su = sv = None
        if self.samples > 0:
            # the check: trial points over the disc that holds the true foot point; a trial point
            # nearer than Newton's answer means that answer is a local minimum only
            su, sv = self._sunflower(x, np.abs(vgap), self.samples)
            phi = (su - x[:, 0:1]) ** 2 + (sv - x[:, 1:2]) ** 2 + \
                (self._f(su.ravel(), sv.ravel()).reshape(su.shape) - x[:, 2:3]) ** 2
            # one more trial point: the foot on the tangent plane at the vertical foot point (exact for a
            # locally plane tool, however steep; Newton may leave its basin on a curved steep flank)
            n0 = self.normal_at(x[:, 0], x[:, 1])
            tu = x[:, 0] - vgap * n0[:, 2] * n0[:, 0]
            tv = x[:, 1] - vgap * n0[:, 2] * n0[:, 1]
            su, sv = np.c_[su, tu], np.c_[sv, tv]
            phi = np.c_[phi, self._dist2(x, tu, tv)]
            best = np.argmin(phi, axis=1)
            rows = np.arange(len(x))
            redo |= phi[rows, best] < d2 * (1 - 1e-12)
            su, sv = su[rows, best], sv[rows, best]
        redo = np.flatnonzero(redo)
        stats["restarted"] = int(len(redo))
        if len(redo):
            xr = x[redo]
            if su is None:  # restarts without the check: the best of 64 trial points
                tu, tv = self._sunflower(xr, np.abs(vgap[redo]), 64)
                phi = (tu - xr[:, 0:1]) ** 2 + (tv - xr[:, 1:2]) ** 2 + \
                    (self._f(tu.ravel(), tv.ravel()).reshape(tu.shape) - xr[:, 2:3]) ** 2
                b = np.argmin(phi, axis=1)
                r0, r1 = tu[np.arange(len(redo)), b], tv[np.arange(len(redo)), b]
            else:
                r0, r1 = su[redo], sv[redo]
            u2, v2, c2, (f2, gx2, gy2, H2) = self._newton(xr, r0, r1)
            better = (((u2 - xr[:, 0]) ** 2 + (v2 - xr[:, 1]) ** 2 + (f2 - xr[:, 2]) ** 2) < d2[redo]) | \
                (c2 & ~conv[redo])
            b = redo[better]
            u[b], v[b], fu[b], gxu[b], gyu[b] = u2[better], v2[better], f2[better], gx2[better], gy2[better]
            if Hu is not None:
                Hu[:, b] = H2[:, better]
            conv[b] = c2[better]
        stats["unconverged"] = int(np.count_nonzero(~conv))
        self.stats = stats
        c = np.stack([u, v, fu], axis=1)
        #: the last query's foot points and the derivatives there (``GraphTool``'s grad n reads them)
        self.foot = (u, v, gxu, gyu, Hu)
        dist = np.linalg.norm(x - c, axis=1)
        side = np.where(vgap >= 0, 1.0, -1.0)
        n = np.stack([-gxu, -gyu, np.ones_like(gxu)], axis=-1)
        return side * dist, n / np.linalg.norm(n, axis=-1, keepdims=True), c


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
    Why not dolfinx's ``compute_closest_entity`` on a COMM_SELF copy of the
    tool: on dolfinx 0.5.2 it alone took about 4x longer than this whole
    query for 1e5 points (benchmarks/bench_tools.py), it gives only the cell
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
        from . import compat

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


# ---------------------------------------------------------------------------------------- union

class ToolUnion(RigidTool):
    """The union of several solid tools: gap = min of the gaps (exact outside the union), its normal and point."""

    def __init__(self, tools: Sequence[RigidTool], name: str | None = None):
        self.tools = list(tools)
        if not self.tools:
            raise ValueError("ToolUnion needs at least one tool")
        self.name = name or "+".join(t.name for t in self.tools)

    def _query(self, x):
        qs = [t.query(x) for t in self.tools]
        g = np.stack([q.gap for q in qs])
        j = np.argmin(g, axis=0)
        rows = np.arange(len(x))
        return (g[j, rows], np.stack([q.normal for q in qs])[j, rows], np.stack([q.closest for q in qs])[j, rows],
                np.stack([q.distance for q in qs])[j, rows])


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


# ------------------------------------------------------------------------------- cheap and derived tools

class HermiteTable:
    """A height z = f(x, y) and its gradient tabulated on a regular grid, read back by bicubic
    Hermite interpolation: ``table(x, y) -> (f, grad f)``, the call ``GraphTool`` takes.

    The grid stores f, f_x, f_y (from ``evaluate``) and f_xy (central differences of f_x
    along y; one-sided on the first and last rows) at its nodes; in a cell the interpolant is
    the tensor product of cubic Hermite polynomials. It is C1, its gradient is the exact
    gradient of the interpolated height (a Newton iteration on it sees a consistent surface),
    and it reproduces f and grad f at the nodes. Error: O(s^4) in f and O(s^3) in grad f
    where f is smooth (s the spacing), O(s^2 [kappa]) and O(s [kappa]) where the curvature of
    f jumps by [kappa] (the twisted plate's region boundaries, where f is only C1). Measured
    on the twisted plate at s = 0.5 mm (400 000 random points): 2.8e-9 mm on the part, at most
    3.3e-3 mm and 3e-2 in the gradient next to the platform, skirt and floor edges
    (``tests/test_tools.py`` checks the bounds).

    Cost per point: one gather of its cell's 16 numbers, two 4x4 matrix-vector products (three
    with the Hessian) and a dot product per output (docs/performance.md, section 5). Building the
    table evaluates f once at every node: 0.7 M nodes for the 420 mm square the forming scene
    tabulates at 0.5 mm, 1.3 s, split over the ranks of ``comm`` if given. The grid covers
    ``bounds`` rounded up to whole cells: ``self.bounds``; points outside it are passed to
    ``evaluate``.
    """

    #: grid nodes (whole rows) evaluated per call of ``evaluate`` while building (memory bound)
    CHUNK = 100_000
    #: the largest table (nodes; 4 numbers each, on every rank): 20 M nodes are 640 MB
    MAX_NODES = 20_000_000

    def __init__(self, evaluate: Callable, bounds, spacing: float, comm=None):
        s = float(spacing)
        if not (np.isfinite(s) and s > 0):
            raise ValueError(f"HermiteTable: spacing must be a positive length (mm), got {spacing!r}")
        xmin, xmax, ymin, ymax = (float(b) for b in bounds)
        if not (xmax > xmin and ymax > ymin):
            raise ValueError(f"HermiteTable: bounds must be (xmin, xmax, ymin, ymax) with xmin < xmax and "
                             f"ymin < ymax, got {bounds!r}")
        self._evaluate, self.spacing = evaluate, s
        nx, ny = int(math.ceil((xmax - xmin) / s - 1e-9)) + 1, int(math.ceil((ymax - ymin) / s - 1e-9)) + 1
        if nx * ny > self.MAX_NODES:
            raise ValueError(f"HermiteTable: spacing {s:g} mm over {xmax - xmin:g} x {ymax - ymin:g} mm needs "
                             f"{nx * ny:.3g} nodes, more than {self.MAX_NODES:.3g}: choose a larger spacing")
        self.shape = (nx, ny)
        self.bounds = (xmin, xmin + (nx - 1) * s, ymin, ymin + (ny - 1) * s)
        xs, ys = xmin + s * np.arange(nx), ymin + s * np.arange(ny)
        # blocks of whole rows, evaluated alike whatever the number of ranks (the mould's own
        # iterations stop by batch: the same batches give the same round-off serially and in parallel)
        rank, size = (0, 1) if comm is None else (comm.rank, comm.size)
        per = max(1, self.CHUNK // ny)
        blocks = [np.arange(a, min(a + per, nx)) for a in range(0, nx, per)]
        mine = {}
        for b in range(rank, len(blocks), size):
            X, Y = np.meshgrid(xs[blocks[b]], ys, indexing="ij")
            f, g = evaluate(X.ravel(), Y.ravel())
            mine[b] = np.column_stack([np.asarray(f, dtype=float).reshape(-1),
                                       np.asarray(g, dtype=float).reshape(-1, 2)])
        if size > 1:
            for part in comm.allgather(mine):
                mine.update(part)
        local = np.concatenate([mine[b] for b in range(len(blocks))])
        v = local.reshape(nx, ny, 3)
        if not np.all(np.isfinite(v)):
            bad = np.argwhere(~np.all(np.isfinite(v), axis=-1))[0]
            raise ValueError(f"HermiteTable: evaluate gave a non-finite height or gradient at the grid node "
                             f"(x, y) = ({xs[bad[0]]:.6g}, {ys[bad[1]]:.6g})")
        fxy = np.empty((nx, ny))
        fxy[:, 1:-1] = (v[:, 2:, 1] - v[:, :-2, 1]) / (2 * s)
        fxy[:, 0], fxy[:, -1] = (v[:, 1, 1] - v[:, 0, 1]) / s, (v[:, -1, 1] - v[:, -2, 1]) / s
        # per node the Hermite coefficients in cell coordinates, indexed (p, q) = (0, 0), (0, 1), (1, 0),
        # (1, 1) (p = 1 the x-slope, q = 1 the y-slope): f, s f_y, s f_x, s^2 f_xy; node (i, j) is row i ny + j
        self._nodes = np.stack([v[..., 0], s * v[..., 2], s * v[..., 1], s * s * fxy], axis=-1).reshape(nx * ny, 4)
        # the corners (i + a, j + b) of cell (i, j), (a, b) = (0, 0), (0, 1), (1, 0), (1, 1): row offsets from i ny + j
        self._corners = np.array([0, 1, ny, ny + 1])

    @staticmethod
    def _basis(t, second: bool = False):
        """Cubic Hermite basis (value at 0, slope at 0, value at 1, slope at 1), its first and
        (``second``, else None) second derivatives."""
        t2, t3 = t * t, t * t * t
        h = np.stack([2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2])
        d = np.stack([6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t])
        dd = np.stack([12 * t - 6, 6 * t - 4, -12 * t + 6, 6 * t - 2]) if second else None
        return h, d, dd

    #: ``hessian=True`` off the grid: forward differences of ``evaluate``'s gradient with this
    #: step relative to max(1, |x|, |y|) (as ``HeightField`` differences a gradient)
    FD_STEP = 1e-6

    def __call__(self, x, y, hessian: bool = False):
        """(f, grad f) at the points, shapes x.shape and x.shape + (2,); ``hessian``: also
        (f_xx, f_xy, f_yy), the interpolant's own second derivatives (in a cell; they jump
        across the grid lines, where the interpolant is C1), each of shape x.shape."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        shape = x.shape
        x, y = x.ravel(), y.ravel()
        f, grad, hess = np.empty(len(x)), np.empty((len(x), 2)), np.empty((3, len(x)))
        xmin, xmax, ymin, ymax = self.bounds
        inside = (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
        out = np.flatnonzero(~inside)
        if len(out):
            fo, go = self._outside(x[out], y[out])
            f[out], grad[out] = fo, go
            if hessian:
                hess[:, out] = _differenced_hessian(lambda a, b: tuple(self._outside(a, b)[1].T), x[out], y[out],
                                                    go[:, 0], go[:, 1], self.FD_STEP)
        idx = np.flatnonzero(inside)
        if len(idx):
            s, (nx, ny) = self.spacing, self.shape
            u, w = (x[idx] - xmin) / s, (y[idx] - ymin) / s
            i = np.minimum(u.astype(np.int64), nx - 2)
            j = np.minimum(w.astype(np.int64), ny - 2)
            # the interpolant in the cell is h(u - i)^T C h(w - j): C[(a, p), (b, q)] the coefficient of the
            # corner (i + a, j + b), p = 1 its x-slope, q = 1 its y-slope; the basis rows
            # h = (value at 0, slope at 0, value at 1, slope at 1) are indexed 2 a + p (and 2 b + q)
            hu, du, ddu = (None if B is None else B.T for B in self._basis(u - i, hessian))
            hw, dw, ddw = (None if B is None else B.T for B in self._basis(w - j, hessian))
            # the four corners' rows of the flat table (one ``take``: 3x faster than fancy indexing)
            C = np.take(self._nodes, (i * ny + j)[:, None] + self._corners, axis=0)  # (m, (a, b), (p, q))
            C = C.reshape(-1, 2, 2, 2, 2).transpose(0, 1, 3, 2, 4).reshape(-1, 4, 4)
            Cw, Cdw = np.einsum("mij,mj->mi", C, hw), np.einsum("mij,mj->mi", C, dw)
            f[idx] = np.einsum("mi,mi->m", hu, Cw)
            grad[idx, 0] = np.einsum("mi,mi->m", du, Cw) / s
            grad[idx, 1] = np.einsum("mi,mi->m", hu, Cdw) / s
            if hessian:
                hess[0, idx] = np.einsum("mi,mi->m", ddu, Cw) / (s * s)
                hess[1, idx] = np.einsum("mi,mi->m", du, Cdw) / (s * s)
                hess[2, idx] = np.einsum("mi,mi->m", hu, np.einsum("mij,mj->mi", C, ddw)) / (s * s)
        if not hessian:
            return f.reshape(shape), grad.reshape(shape + (2,))
        return f.reshape(shape), grad.reshape(shape + (2,)), tuple(hk.reshape(shape) for hk in hess)

    def _outside(self, x, y):
        fo, go = self._evaluate(x, y)
        return np.asarray(fo, float).reshape(-1), np.asarray(go, float).reshape(-1, 2)


class GraphTool(RigidTool):
    """The solid below z = f(x, y) with the *projected* gap, for penalty contact.

    ``evaluate(x, y) -> (f, grad f)`` on arrays (e.g. ``TwistedPlate.evaluate(x, y,
    gradient=True)`` without its labels: see ``from_mould``). For a point x the
    tool answers the vertical foot point q = (x, y, f(x, y)) and

        n = (-f_x, -f_y, 1) / sqrt(1 + |grad f|^2),   gap = (z - f(x, y)) n_z,

    i.e. the vertical gap projected on the normal: the distance to the tangent
    plane at q. Against the true signed distance d the error is
    O(kappa d^2) (kappa the curvature): exact on planes, second order in the
    gap, and the sign is always exact. That is all a penalty contact needs
    (only small gaps carry force), at the cost of one height evaluation per
    point instead of a closest-point search: no tree, no Newton, no sampling.
    Use ``HeightField`` or ``MeshTool`` where the true distance far from the
    tool matters.

    ``distance_within`` = w (mm): points whose projected gap is below w in
    magnitude get the true signed distance instead (``HeightField``'s closest-point
    Newton, started at the foot on the tangent plane, no sampling). The projected gap is not
    smooth where the curvature of the graph jumps (the twisted plate's regions meet
    with a C1 height): its gradient n + (z - f) grad n_z jumps there by the jump of
    the curvature times the height above the tool, up to 17 % on the plate's skirt
    at an offset of 1.1 mm, and Newton cycled between two states of the nodes
    there. The distance to a C1 graph has a continuous gradient (the normal at the
    closest point). Cost: ~7x the projected gap per near point (2500 points, 1500
    near: 75 ms against 10 ms), so only near points pay it; choose w above the
    largest gap at which the contact acts (for an ``Offset``, the offset plus that):
    at |projected gap| = w the gap jumps (by O(kappa w^2)), harmless where no force
    acts. The closest-point Newton starts at the foot on the tangent plane and does
    not search for other minima (``HeightField(samples=0)``): in a concave fillet of
    radius below w it may stop at a local one and overestimate the gap.
    """

    #: mm beyond the chamber covered by ``from_mould``'s table (a sheet pressed past a wall)
    TABLE_MARGIN = 10.0

    def __init__(self, evaluate: Callable, name: str = "graph", distance_within: float | None = None):
        self._evaluate = evaluate
        self.name = name
        self.distance_within = None
        if distance_within is not None:
            w = float(distance_within)
            if not (np.isfinite(w) and w > 0):
                raise ValueError(f"GraphTool: distance_within must be a positive distance (mm), got "
                                 f"{distance_within!r}")
            self.distance_within = w
            self._last = None
            # a ``HermiteTable`` has its own second derivatives: the closest-point Newton and grad n
            # take them with f and grad f in one evaluation (else forward differences of grad f,
            # two more evaluations per Newton iteration)
            self._with_hessian = isinstance(evaluate, HermiteTable)
            self._distance = HeightField(
                lambda u, v: self._evaluate_once(u, v)[0],
                lambda u, v: tuple(np.moveaxis(self._evaluate_once(u, v)[1], -1, 0)),
                hess_f=(lambda u, v: self._evaluate_once(u, v)[2]) if self._with_hessian else None,
                values=self._values if self._with_hessian else None, samples=0, name=f"{name} (distance)")

    def _values(self, u, v):
        """(f, f_x, f_y, (f_xx, f_xy, f_yy)) from one evaluation of the table (``HeightField(values)``)."""
        f, g, H = self._evaluate_once(u, v)
        return f, g[..., 0], g[..., 1], H

    def _evaluate_once(self, u, v):
        """``evaluate`` with a one-entry cache: the closest-point Newton asks for f and grad f
        (and the Hessian) at the same points one after the other."""
        last = self._last
        if last is not None and last[0].shape == u.shape and np.array_equal(last[0], u) \
                and np.array_equal(last[1], v):
            return last[2]
        if self._with_hessian:
            f, g, H = self._evaluate(u, v, hessian=True)
        else:
            (f, g), H = self._evaluate(u, v), None
        out = (np.asarray(f, dtype=float), np.asarray(g, dtype=float), H)
        self._last = (u.copy(), v.copy(), out)
        return out

    @classmethod
    def from_mould(cls, mould, name: str | None = None, distance_within: float | None = None,
                   table: float | None = None, comm=None) -> "GraphTool":
        """The tool of a mould with ``evaluate(x, y, gradient=True) -> (z, label, grad)`` (``TwistedPlate``).

        ``table`` = s (mm): read the height from a ``HermiteTable`` of spacing s over the mould's
        ``chamber_bounds`` grown by ``TABLE_MARGIN`` (built over the ranks of ``comm``), not
        from ``mould.evaluate``; ``None`` or 0: the mould's own evaluation."""
        def evaluate(x, y):
            z, _, g = mould.evaluate(x, y, gradient=True)
            return z, g
        if table:
            if not (np.isfinite(table) and table > 0):
                raise ValueError(f"GraphTool.from_mould: table must be a positive grid spacing (mm) or None, "
                                 f"got {table!r}")
            xmin, xmax, ymin, ymax = mould.chamber_bounds
            m = cls.TABLE_MARGIN
            evaluate = HermiteTable(evaluate, (xmin - m, xmax + m, ymin - m, ymax + m), table, comm=comm)
        return cls(evaluate, name=name or type(mould).__name__, distance_within=distance_within)

    def linearisation(self, points, step: float = 1e-3, normal_gradient: bool = True,
                      query: ToolQuery | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``RigidTool.linearisation``; where the gap is the true distance (within
        ``distance_within``) grad n is closed-form instead of differenced (six more distance
        Newton solves per point; they were 70 % of the forming scene's time):

            grad n = L (I + g L)^-1 P,     L = [n_u, n_v] G^-1 [t_u, t_v]^T,

        the Weingarten map L of the graph at the foot point (u, v) (tangents t_u = (1, 0, f_u),
        t_v = (0, 1, f_v), metric G = [t_i . t_j], n_u, n_v the derivatives of the unit normal
        from the Hessian of f), carried to the point at distance g along n (P = I - n n):
        for a sphere of radius R, P / (R + g)."""
        if self.distance_within is None or not normal_gradient:
            return super().linearisation(points, step, normal_gradient, query)
        x = _as_points(points)
        q = self.query(x) if query is None else query
        exact = np.asarray(q.distance, bool)
        grad_g, grad_n = np.array(q.normal, dtype=float).reshape(-1, 3), np.zeros((len(x), 3, 3))
        if np.any(~exact):
            rest = np.flatnonzero(~exact)
            grad_g[rest], grad_n[rest] = super().linearisation(x[rest], step, normal_gradient, q.subset(rest))
        e = np.flatnonzero(exact)
        if len(e):
            grad_n[e] = self._distance_hessian(q.closest[e], q.gap[e])
        return grad_g, grad_n

    def _distance_hessian(self, closest, gap):
        """grad n (m, 3, 3) at distance ``gap`` along the normal from the foot points ``closest``."""
        u, v = closest[:, 0].copy(), closest[:, 1].copy()
        hf = self._distance
        foot = getattr(hf, "foot", None)
        # the last query's foot points (to round-off: an ``Offset`` passes them back shifted out and in
        # along the normal): their derivatives are known
        if foot is not None and foot[4] is not None and foot[0].shape == u.shape and \
                np.allclose(foot[0], u, rtol=0.0, atol=1e-9) and np.allclose(foot[1], v, rtol=0.0, atol=1e-9):
            gx, gy, (hxx, hxy, hyy) = foot[2], foot[3], foot[4]
        else:
            gx, gy = hf._grad(u, v)
            hxx, hxy, hyy = hf._hess(u, v, gx, gy)
        m = len(u)
        w = np.sqrt(1.0 + gx * gx + gy * gy)
        n = np.column_stack([-gx, -gy, np.ones(m)]) / w[:, None]
        # derivatives of the unit normal along u and v: d(m/w) = dm/w - n (dw/w)
        dwu, dwv = (gx * hxx + gy * hxy) / w, (gx * hxy + gy * hyy) / w
        n_u = np.column_stack([-hxx, -hxy, np.zeros(m)]) / w[:, None] - n * (dwu / w)[:, None]
        n_v = np.column_stack([-hxy, -hyy, np.zeros(m)]) / w[:, None] - n * (dwv / w)[:, None]
        T = np.stack([np.column_stack([np.ones(m), np.zeros(m), gx]),
                      np.column_stack([np.zeros(m), np.ones(m), gy])], axis=2)  # (m, 3, 2)
        Nd = np.stack([n_u, n_v], axis=2)  # (m, 3, 2)
        G = np.einsum("mai,maj->mij", T, T)
        L = Nd @ np.linalg.solve(G, np.transpose(T, (0, 2, 1)))  # (m, 3, 3)
        P = np.eye(3) - np.einsum("ma,mb->mab", n, n)
        M = np.eye(3) + gap[:, None, None] * L
        # grad n = L M^-1 P  (row form: solve M^T X^T = L^T)
        return np.transpose(np.linalg.solve(np.transpose(M, (0, 2, 1)), np.transpose(L, (0, 2, 1))), (0, 2, 1)) @ P

    def _near(self, gap):
        if self.distance_within is None:
            return np.zeros(0, dtype=np.int64)
        return np.flatnonzero(np.abs(gap) < self.distance_within)

    def _query(self, x):
        f, g = self._evaluate(x[:, 0], x[:, 1])
        f = np.asarray(f, dtype=float).reshape(-1)
        g = np.asarray(g, dtype=float).reshape(-1, 2)
        n = np.column_stack([-g[:, 0], -g[:, 1], np.ones(len(f))])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        gap = (x[:, 2] - f) * n[:, 2]
        closest = x - gap[:, None] * n
        near = self._near(gap)
        distance = np.zeros(len(x), bool)
        if len(near):
            # Newton from the foot on the tangent plane (O(kappa gap^2) from the closest point)
            gap[near], n[near], closest[near] = self._distance._query(
                x[near], start=(closest[near, 0], closest[near, 1]))
            distance[near] = True
        return gap, n, closest, distance


class Offset(RigidTool):
    """``tool`` grown by ``distance`` (mm) along its outward normal: gap - distance, same normal.

    The contact surface of a sheet whose mid-surface lies ``distance`` above the
    tool: e.g. a preform on a lower diaphragm of thickness t_d, ``Offset(tool,
    t_d + t_p / 2)``. Exact for a smooth tool while ``distance`` is below its
    smallest concave radius of curvature.
    """

    def __init__(self, tool: RigidTool, distance: float, name: str | None = None):
        d = float(distance)
        if not (np.isfinite(d) and d >= 0):
            raise ValueError(f"Offset: distance must be a non-negative number (mm), got {distance!r}")
        if not hasattr(tool, "query"):
            raise ValueError(f"Offset: tool must be a RigidTool, got {tool!r}")
        self.tool, self.distance = tool, d
        self.name = name or f"{tool.name}+{d:g}mm"

    def _query(self, x):
        q = self.tool.query(x)
        return q.gap - self.distance, q.normal, q.closest + self.distance * q.normal, q.distance

    def linearisation(self, points, step: float = 1e-3, normal_gradient: bool = True,
                      query: ToolQuery | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The tool's own: the gap's and normal's gradients do not change with the offset."""
        inner = None if query is None else ToolQuery(
            query.gap + self.distance, query.normal, query.closest - self.distance * query.normal, query.distance)
        return self.tool.linearisation(points, step, normal_gradient, inner)

    @property
    def gap_gradient_is_normal(self):
        return self.tool.gap_gradient_is_normal
