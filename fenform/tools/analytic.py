"""Analytic tools, closed-form signed distances: ``Plane``, ``Sphere``, ``Cylinder``, ``Dome``.

For a point x (mm):

    Plane(p, n)            g = (x - p) . n,  normal n (the half-space below the plane is the tool)
    Sphere(c, R)           g = |x - c| - R,  normal (x - c)/|x - c|
    Cylinder(p, a, R)      g = |r| - R,      normal r/|r|,  r = (I - a a)(x - p) (an infinite cylinder)
    Dome(R, H, rho)        a spherical cap on a plane, joined by a fillet (see there)

and with ``inverted=True`` (a spherical cavity, a bore) g = R - |x - c| (R - |r|) and the normal
turned inwards. The closest point is x - g n. Exact (round-off); the gap is a signed distance
(``gap_gradient_is_normal``). Where the closest point is not unique (the centre of a sphere, the
axis of a cylinder) a fixed direction is taken. ``Plane.ufl_gap_normal`` gives the plane's gap and
normal as UFL of the position (linear in it), for forms that integrate the gap in closed form.
"""

from __future__ import annotations

import numpy as np
import ufl

from .base import RigidTool, _any_perpendicular, _normalise_rows, _unit, _vector3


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


class Dome(RigidTool):
    """A male dome standing on a base plane, axisymmetric about the z axis: a spherical cap of
    ``radius`` R and ``height`` H (0 < H <= R; the cap's sphere centred at z = H - R on the axis),
    joined to the plane z = 0 by a concave fillet of radius ``fillet`` rho tangent to both. The
    solid is the cap, the fillet's underside and the half-space z < 0; the profile in (r, z) is

        cap     |(r, z) - (0, H - R)| = R,            from the pole to the fillet's tangent point,
        fillet  |(r, z) - (r_f, rho)| = rho,           r_f = sqrt((R + rho)^2 - (rho - H + R)^2),
        base    z = 0,                                 r >= r_f,

    C1 everywhere, so the signed distance is exact: the closest point of a point (r, z) is the
    nearest of the three pieces' closest points (each clamped to its piece), and the gap is
    +-that distance by the side of the piece's outward normal. The fillet's centre of curvature
    lies outside the solid: a sheet lying on the dome at a distance below rho has a unique
    closest point. ``center``: the point of the base plane on the axis (default the origin).
    Raises ValueError for a non-positive radius, height or fillet, or H > R (an undercut).
    """

    gap_gradient_is_normal = True

    def __init__(self, radius: float = 50.0, height: float = 50.0, fillet: float = 10.0, center=(0.0, 0.0, 0.0),
                 name: str = "dome"):
        for what, v in (("radius", radius), ("height", height), ("fillet", fillet)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"Dome: {what} must be positive (mm), got {v!r}")
        if height > radius * (1 + 1e-12):
            raise ValueError(f"Dome: height {height!r} must not exceed radius {radius!r} (the cap would undercut)")
        self.radius, self.height, self.fillet = float(radius), float(min(height, radius)), float(fillet)
        self.center = _vector3(center, "center")
        self.name = name
        R, rho = self.radius, self.fillet
        self._zc = self.height - R  # the cap's centre on the axis (<= 0)
        self._rf = float(np.sqrt((R + rho) ** 2 - (rho - self._zc) ** 2))  # the fillet's centre (r_f, rho)
        # the tangent point of cap and fillet, on the line of their centres, at R from the cap's
        t = np.array([self._rf, rho - self._zc]) / (R + rho)
        self._phi_join = float(np.arctan2(t[1], t[0]))  # its polar angle about the cap's centre (<= pi/2)
        self.base_radius = self._rf  # where the fillet meets the base plane

    def profile(self, n: int = 200):
        """(r, z) points (m, 2) along the profile from the pole to r = r_f + fillet (for pictures)."""
        R, rho = self.radius, self.fillet
        a = np.linspace(np.pi / 2, self._phi_join, n)
        cap = np.c_[R * np.cos(a), self._zc + R * np.sin(a)]
        b = np.linspace(self._phi_join + np.pi, 1.5 * np.pi, n)
        fil = np.c_[self._rf + rho * np.cos(b), rho + rho * np.sin(b)]
        return np.vstack([cap, fil, [[self._rf + rho, 0.0]]])

    def _query(self, x):
        d = x - self.center
        r = np.hypot(d[:, 0], d[:, 1])
        z = d[:, 2]
        R, rho, zc, rf = self.radius, self.fillet, self._zc, self._rf
        # cap: the polar angle about (0, zc), clamped to [phi_join, pi/2]
        a = np.clip(np.arctan2(z - zc, r), self._phi_join, np.pi / 2)
        cap_n = np.c_[np.cos(a), np.sin(a)]
        cap_c = np.c_[R * cap_n[:, 0], zc + R * cap_n[:, 1]]
        # fillet: about (rf, rho), the angle clamped to [phi_join + pi, 3 pi / 2]; outward normal inwards
        # (the arc spans less than pi/2: off its range, the nearer of its ends, by distance)
        b = np.arctan2(z - rho, r - rf)
        b = np.where(b < 0, b + 2 * np.pi, b)
        lo, hi = self._phi_join + np.pi, 1.5 * np.pi
        ends = np.array([[np.cos(lo), np.sin(lo)], [np.cos(hi), np.sin(hi)]])
        rel = np.c_[r - rf, z - rho] / rho
        nearer = np.where(np.linalg.norm(rel - ends[0], axis=1) <= np.linalg.norm(rel - ends[1], axis=1), lo, hi)
        b = np.where((b >= lo) & (b <= hi), b, nearer)
        e = np.c_[np.cos(b), np.sin(b)]
        fil_c = np.c_[rf + rho * e[:, 0], rho + rho * e[:, 1]]
        fil_n = -e
        # base: z = 0 for r >= rf
        base_c = np.c_[np.maximum(r, rf), np.zeros_like(r)]
        base_n = np.broadcast_to([0.0, 1.0], (len(r), 2))
        p = np.c_[r, z]
        cs = np.stack([cap_c, fil_c, base_c])  # (3, n, 2)
        ns = np.stack([cap_n, fil_n, base_n])
        dist = np.linalg.norm(p[None] - cs, axis=2)
        j = np.argmin(dist, axis=0)
        rows = np.arange(len(r))
        c2, n2, dd = cs[j, rows], ns[j, rows], dist[j, rows]
        side = np.einsum("ij,ij->i", p - c2, n2)
        g = np.where(side < 0, -dd, dd)
        er = _normalise_rows(np.c_[d[:, 0], d[:, 1], np.zeros_like(r)], fallback=np.array([1.0, 0.0, 0.0]))
        normal = n2[:, :1] * er + n2[:, 1:] * np.array([0.0, 0.0, 1.0])
        closest = self.center + c2[:, :1] * er + c2[:, 1:] * np.array([0.0, 0.0, 1.0])
        return g, normal, closest
