"""Analytic tools, closed-form signed distances: ``Plane``, ``Sphere``, ``Cylinder``.

For a point x (mm):

    Plane(p, n)            g = (x - p) . n,  normal n (the half-space below the plane is the tool)
    Sphere(c, R)           g = |x - c| - R,  normal (x - c)/|x - c|
    Cylinder(p, a, R)      g = |r| - R,      normal r/|r|,  r = (I - a a)(x - p) (an infinite cylinder)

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
