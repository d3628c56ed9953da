"""Tools below a graph z = f(x, y) (mm): ``HeightField``, ``GraphTool``, and the table ``HermiteTable``.

The solid below the graph is the tool; its outward normal at (u, v) is

    n = (-f_x, -f_y, 1) / sqrt(1 + |grad f|^2).

``HeightField``: the signed distance g = sign(z - f(x, y)) |x - c| to the closest point
c = (u, v, f(u, v)), the minimiser of phi(u, v) = |c - x|^2 / 2 (a safeguarded Newton iteration
started at the vertical foot point (x, y)), with the normal at c. The sign is always exact
(above/below the graph); the distance is exact to round-off (Newton to
|grad phi| < 1e-10 (1 + |x|)) whenever the foot point found is the global
minimiser. That is guaranteed when the *vertical* gap |z - f(x, y)| is smaller
than the reach of the graph (the reach is at most the smallest radius of
curvature, and at most half the narrowest bottleneck): the safeguarded Newton
iteration starts at the vertical foot point and never increases the distance,
so it ends at a stationary point no farther than the vertical gap, and within
the reach there is only one. Beyond the reach (deep below a ridge, far above a
narrow valley, beside a steep flank) a sampling check catches competing
minima, see ``HeightField``.

``GraphTool``: the *projected* gap g = (z - f(x, y)) n_z with the normal at the vertical foot
point (x, y, f(x, y)): the distance to the tangent plane there, O(kappa g^2) from the signed
distance (kappa the curvature, 1/mm), exact on planes and exact in sign; within
``distance_within`` (mm) of the graph ``HeightField``'s signed distance instead.

``HermiteTable``: f and grad f tabulated on a grid of spacing s (mm) and read back by bicubic
Hermite interpolation: a C1 height with its exact gradient, errors O(s^4) in f and O(s^3) in
grad f where f is smooth, O(s^2 [kappa]) and O(s [kappa]) where its curvature jumps by [kappa].
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .base import RigidTool, ToolQuery, _as_points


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


class HermiteTable:
    """A height z = f(x, y) and its gradient tabulated on a regular grid, read back by bicubic
    Hermite interpolation: ``table(x, y) -> (f, grad f)``, the call ``GraphTool`` takes.

    The grid stores f, f_x, f_y (from ``evaluate``) and f_xy (central differences of f_x
    along y; one-sided on the first and last rows) at its nodes; with ``gradient="differences"``
    ``evaluate``'s gradient is not used: f is evaluated on the grid and two more nodes on every
    side, and f_x, f_y, f_xy are its fourth-order central differences (exact on quartics; the
    table of a cubic is then the cubic); in a cell the interpolant is
    the tensor product of cubic Hermite polynomials. It is C1, its gradient is the exact
    gradient of the interpolated height (a Newton iteration on it sees a consistent surface),
    and it reproduces f and grad f at the nodes. Error: O(s^4) in f and O(s^3) in grad f
    where f is smooth (s the spacing), O(s^2 [kappa]) and O(s [kappa]) where the curvature of
    f jumps by [kappa] (the twisted plate's region boundaries, where f is only C1;
    ``tests/test_tools.py`` checks the bounds on the twisted plate).

    Cost per point: one gather of its cell's 16 numbers, two 4x4 matrix-vector products (three
    with the Hessian) and a dot product per output (docs/performance.md, section 5). Building the
    table evaluates f once at every node, split over the ranks of ``comm`` if given. The grid covers
    ``bounds`` rounded up to whole cells: ``self.bounds``; points outside it are passed to
    ``evaluate``.
    """

    #: grid nodes (whole rows) evaluated per call of ``evaluate`` while building (memory bound)
    CHUNK = 100_000
    #: the largest table (nodes; 4 numbers each, on every rank): 20 M nodes are 640 MB
    MAX_NODES = 20_000_000

    def __init__(self, evaluate: Callable, bounds, spacing: float, comm=None, gradient: str = "evaluate"):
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
        if gradient not in ("evaluate", "differences"):
            raise ValueError(f"HermiteTable: gradient must be 'evaluate' or 'differences', got {gradient!r}")
        self.shape = (nx, ny)
        self.bounds = (xmin, xmin + (nx - 1) * s, ymin, ymin + (ny - 1) * s)
        # "differences": the heights on the grid and two more nodes on every side, the gradient by
        # fourth-order central differences of them
        ghost = 2 if gradient == "differences" else 0
        xs, ys = xmin + s * np.arange(-ghost, nx + ghost), ymin + s * np.arange(-ghost, ny + ghost)
        nx, ny = nx + 2 * ghost, ny + 2 * ghost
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
        fxy = None
        if ghost:
            d4 = lambda a, axis: (np.take(a, range(0, a.shape[axis] - 4), axis) - 8 * np.take(  # noqa: E731
                a, range(1, a.shape[axis] - 3), axis) + 8 * np.take(a, range(3, a.shape[axis] - 1), axis)
                - np.take(a, range(4, a.shape[axis]), axis)) / (12 * s)
            F = v[..., 0]
            Fx = d4(F, 0)  # (nx - 4, ny): every row, the ghosts in y too
            v = np.empty((nx - 4, ny - 4, 3))
            v[..., 0] = F[2:-2, 2:-2]
            v[..., 1] = Fx[:, 2:-2]
            v[..., 2] = d4(F[2:-2], 1)
            fxy = d4(Fx, 1)
            nx, ny = nx - 4, ny - 4
            xs, ys = xs[2:-2], ys[2:-2]
        if not np.all(np.isfinite(v)):
            bad = np.argwhere(~np.all(np.isfinite(v), axis=-1))[0]
            raise ValueError(f"HermiteTable: evaluate gave a non-finite height or gradient at the grid node "
                             f"(x, y) = ({xs[bad[0]]:.6g}, {ys[bad[1]]:.6g})")
        if fxy is None:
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
    the curvature times the height above the tool, and so does a contact's tangent.
    The distance to a C1 graph has a continuous gradient (the normal at the
    closest point). It costs a closest-point Newton solve per near point, several
    times the projected gap, so only near points pay it; choose w above the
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
        ``distance_within``) grad n is closed-form instead of differenced (which takes six more
        distance Newton solves per point):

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


class FittedHeight:
    """A height z = f(x, y) fitted to points on a surface that is a graph over (x, y): the
    moving least-squares quadratic, ``fit(x, y) -> (f, grad f)``. For a triangulated mould, the
    points are its vertices (and points sampled on its large facets: ``meshed_mould``).

    At (x, y) the points within the support radius r in the x-y plane are weighted by the
    Wendland function w = (1 - d/r)^4 (4 d/r + 1) of their distance d (C2, zero with its first
    two derivatives at d = r), and the quadratic q(X, Y) = c0 + c1 X + c2 Y + c3 X^2 + c4 X Y +
    c5 Y^2 in the offsets (X, Y) = ((x_i, y_i) - (x, y)) / r minimises sum w_i (q - z_i)^2;
    f = c0 and the fit's slope (c1, c2) / r. With a fixed r, f is C2 in (x, y); where fewer than
    ``min_points`` points lie within r, r grows locally to just beyond the ``min_points``-th, and
    where more than ``max_points`` do, it shrinks to the ``max_points``-th (its weight 0): f stays
    continuous there, its gradient may jump (by the change of the fit with its radius). Errors for points on
    a smooth graph: O(r^3) in f, O(r^2) in its slope (the fit reproduces quadratics); within r of
    a seam where the curvature jumps by [kappa], O([kappa] r^2) and O([kappa] r).

    The slope (c1, c2) / r is not exactly the derivative of f: tabulate f alone and difference
    it (``HermiteTable(gradient="differences")``) for a surface whose gradient is that of its
    height. ``residual()``: the fit at every point less the point's own height: on a smooth graph
    O(r^3); where the points do not lie on one graph (an overhang, an undercut, a vertical wall)
    of the order of the wall's height. Raises ValueError for fewer than ``min_points`` points,
    non-finite ones, or a non-positive radius.
    """

    #: points fitted per block (memory: max_points x 6 coefficients per point)
    CHUNK = 20_000

    def __init__(self, points, radius: float, min_points: int = 10, max_points: int = 32):
        from scipy.spatial import cKDTree

        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
            raise ValueError(f"FittedHeight: points must be a finite (n, 3) array, got shape {P.shape}")
        r = float(radius)
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"FittedHeight: radius = {radius!r} must be a positive length (mm)")
        k, kmax = int(min_points), int(max_points)
        if k < 7 or kmax < k:
            raise ValueError(f"FittedHeight: min_points = {min_points!r} (at least 7: a quadratic, one of weight 0) "
                             f"and max_points = {max_points!r} (at least min_points)")
        if len(P) < k:
            raise ValueError(f"FittedHeight: {len(P)} points, fewer than the {k} of one fit")
        self.points, self.radius, self.min_points = P, r, k
        self.max_points = min(kmax, len(P))
        self._tree = cKDTree(P[:, :2])

    def __call__(self, x, y):
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        shape = x.shape
        q = np.column_stack([x.ravel(), y.ravel()])
        f, g = np.empty(len(q)), np.empty((len(q), 2))
        for a in range(0, len(q), self.CHUNK):
            b = min(a + self.CHUNK, len(q))
            f[a:b], g[a:b] = self._fit(q[a:b])
        return f.reshape(shape), g.reshape(shape + (2,))

    def _fit(self, q):
        d, idx = self._tree.query(q, k=self.max_points)
        # r: the radius, grown to just beyond the min_points-th point where fewer lie within it, and
        # shrunk to the max_points-th where more do (that point then has weight 0: f stays continuous)
        r = np.minimum(np.maximum(self.radius, d[:, self.min_points - 1] * (1.0 + 1e-6)), d[:, -1])[:, None]
        P = self.points[idx]  # (m, k, 3)
        X, Y = (P[..., 0] - q[:, :1]) / r, (P[..., 1] - q[:, 1:]) / r
        t = np.minimum(d / r, 1.0)
        w = (1.0 - t) ** 4 * (4.0 * t + 1.0)
        A = np.stack([np.ones_like(X), X, Y, X * X, X * Y, Y * Y], axis=-1)  # (m, k, 6)
        Aw = A * w[..., None]
        N = np.einsum("mki,mkj->mij", Aw, A)
        rhs = np.einsum("mki,mk->mi", Aw, P[..., 2])
        # a whisker of Tikhonov on the curvature terms: points on a line (a mesh edge) leave the
        # cross-line quadratic undetermined
        N[:, 3:, 3:] += 1e-12 * np.trace(N, axis1=1, axis2=2)[:, None, None] * np.eye(3)
        c = np.linalg.solve(N, rhs[..., None])[..., 0]
        return c[:, 0], c[:, 1:3] / r

    def residual(self) -> np.ndarray:
        """The fit at every point less its height (n,), mm."""
        f, _ = self(self.points[:, 0], self.points[:, 1])
        return f - self.points[:, 2]
