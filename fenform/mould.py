"""Moulds (rigid tools) to form onto: the twisted plate of docs/design.md section 4, and a user's STEP.

The twisted plate
-----------------
A swept, twisted, arched and cambered plate on a platform, a skirt down to the
floor, and the floor out to the forming chamber. Units mm, angles in degrees.
The *part* is the analytic surface of docs/design.md section 4 over
(eta, s) in [0, 1] x [-c(eta)/2, c(eta)/2]:

    x = x_m(eta) + s cos(theta) - z_c sin(theta),    y = S eta,
    z = H0 + z_m(eta) + s sin(theta) + z_c cos(theta),

    c = c_root - taper eta,  x_m = S eta tan(sweep),  theta = twist eta,
    z_m = arch 4 eta (1 - eta),  z_c = camber (1 - (2 s / c)^2).

Because y = S eta, every spanwise station is the line y = const, and the tool
is a height field z = T(x, y) as long as dx/ds > 0 (then n_z > 0): that is
the no-fold / no-undercut condition in the forming direction (-z), checked on
construction over part and platform.

Regions (a point's label, see :meth:`TwistedPlate.region`):

* ``part``: 0 <= eta <= 1, |s| <= c(eta)/2.
* ``platform``: the *same formulas continued* (analytically: c, theta, z_m,
  z_c are polynomials/linear in eta and s) over a band of width
  w = ``platform_width`` around the part, measured in the surface parameters
  (y = S eta and s, both ~ arclength): with a = max(-y, y - S, 0) and
  b = max(|s| - c/2, 0), the platform is (a/w)^q + (b/w)^q <= 1, q =
  ``platform_corner_exponent`` (4). Along the root and tip the band is exactly
  w wide in y, along the sides w in s (~ w to 1.04 w along the surface); its
  corners are super-ellipses, so the platform outline is curvature-continuous
  (C3 for q = 4) and the skirt built on it is C1 everywhere.
* ``skirt``: the band 0 < t <= W = ``skirt_width`` outside the platform
  outline, t the distance in the x-y plane to that outline. With q the foot
  point on the outline, nu the outward unit normal there (in x-y), z_e = T(q)
  and g = dT/dnu (q) the platform's height and outward slope at the foot,

      z = z_e H00(t/L) + L g H10(t/L)  (t < L),   z = 0  (L <= t <= W),
      H00 = 1 - 3r^2 + 2r^3,  H10 = r - 2r^2 + r^3,
      L = W / sqrt(1 + (W g_ / (2 z_e))^2),  g_ = max(-g, 0):

  the cubic Hermite profile from (z_e, slope g) at the platform edge to
  (0, slope 0), so value and slope are continuous across both seams and the
  whole tool is C1. L = W wherever the edge rises or falls gently (84 % of
  the outline within 10 %); it shortens only where the platform edge is low
  and falls steeply, which keeps the profile monotone and above the floor
  (-g L / z_e < 2 <= 3, the Fritsch-Carlson bound). With the docs/design.md
  defaults that happens at the tip corner on the s < 0 side, where the
  continued platform is only ~2 mm above the floor and falls at 65 degrees:
  there L ~ 1.8 mm, a near-crease, and the rest of the band is flat floor
  height (still labelled ``skirt``). The platform outline is held as a
  periodic C2 cubic spline through ~0.5 mm spaced points of the exact outline
  (the foot point is a Newton projection onto it).
* ``floor``: z = 0 for t > W, out to the chamber rectangle (``chamber``,
  centred on the part's projected bounding box unless ``chamber_centre``).

Meshing: the planar layout (part outline from its four edges, platform and
skirt outlines as closed splines, chamber rectangle) is built with gmsh OCC in
the x-y plane, meshed in 2D (Frontal-Delaunay) and every node is lifted to
z = T(x, y) exactly. The projected size is h / sqrt(1 + |grad T|^2) (a
background field), so no 3D edge is longer than ~h; on the steep skirt
(|grad T| up to ~3.8) the triangles are stretched across the slope and the
skirt takes about half of all triangles. Why not a true OCC (BSpline)
surface: the lifted nodes are *on* the analytic tool to round-off (no BSpline
approximation error), the regions share edges by construction (no sewing),
and the inverse map is a closed-form quadratic. The OCC splines follow the
analytic region boundaries to ~1e-6 mm (part sides) and ~3e-4 mm (platform
and skirt outlines); only labels of points that close to a boundary can
differ between :meth:`TwistedPlate.region` and the mesh groups, and T is C1
there.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

from . import compat
from .meshing import MeshData, _physical_names, gmsh_session

REGION_NAMES = ("part", "platform", "skirt", "floor")
PART, PLATFORM, SKIRT, FLOOR = 0, 1, 2, 3
_SKIRT_K = 2.0  # skirt profile length L <= K z_e / |g| where the platform edge falls outwards (K <= 3: monotone)
OUTSIDE = -1  #: label of points outside the chamber (z = 0 is returned there)

#: Physical curve groups of the twisted-plate mesh (disjoint; the part boundary is the first four)
CURVE_NAMES = ("part_root", "part_tip", "part_side_minus", "part_side_plus",
               "platform_boundary", "skirt_boundary", "chamber_boundary")


def _hermite(r):
    """H00, H10 and their derivatives at r in [0, 1]."""
    r2, r3 = r * r, r * r * r
    return (1 - 3 * r2 + 2 * r3, r - 2 * r2 + r3, -6 * r + 6 * r2, 1 - 4 * r + 3 * r2)


@dataclass(frozen=True)
class TwistedPlate:
    """The twisted-plate mould of docs/design.md section 4 (mm, degrees); all parameters with their defaults.

    Construction validates the parameters (ValueError naming the parameter) and
    builds the platform outline; it is cheap (~0.1 s) and runs on every rank.
    """

    span: float = 240.0  #: S, spanwise length (y) of the part
    c_root: float = 140.0  #: chord at the root, c(eta) = c_root - taper eta
    taper: float = 30.0  #: chord reduction root -> tip
    sweep: float = 12.0  #: sweep of the mid-chord line (deg): x_m = S eta tan(sweep)
    twist: float = 30.0  #: twist at the tip (deg) about the mid-chord line, theta = twist eta
    arch: float = 25.0  #: spanwise arch: z_m = arch 4 eta (1 - eta)
    camber: float = 10.0  #: chordwise camber: z_c = camber (1 - (2 s/c)^2)
    H0: float = 60.0  #: height of the part's root mid-chord above the floor
    platform_width: float = 25.0  #: w, the surface continued this far beyond the part boundary
    platform_corner_exponent: float = 4.0  #: q of the super-elliptic platform corners (>= 3)
    skirt_width: float = 40.0  #: W, projected width of the skirt from platform edge to floor
    chamber: tuple = (400.0, 400.0)  #: forming chamber (floor) size in x, y
    chamber_centre: tuple | None = None  #: None: centred on the part's projected bounding box
    h: float = 4.0  #: element size (3D edge length bound)

    # ------------------------------------------------------------------ validation
    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"TwistedPlate: {name} = {getattr(self, name)!r}: {why}")

        for name in ("span", "c_root", "taper", "sweep", "twist", "arch", "camber", "H0",
                     "platform_width", "platform_corner_exponent", "skirt_width", "h"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                bad(name, "must be a finite number")
        if not self.span > 0:
            bad("span", "the span must be positive")
        if not self.c_root > 0:
            bad("c_root", "the chord must be positive everywhere along the span")
        if not self.c_root - self.taper > 0:
            bad("taper", f"the chord at the tip, c_root - taper = {self.c_root - self.taper:g}, must be positive")
        if not abs(self.twist) < 60:
            bad("twist", "a twist of 60 degrees or more is refused")
        if not abs(self.sweep) < 60:
            bad("sweep", "a sweep of 60 degrees or more is refused")
        if not self.h > 0:
            bad("h", "the element size must be positive")
        if not self.platform_width > 0:
            bad("platform_width", "must be positive")
        if not self.skirt_width > 0:
            bad("skirt_width", "must be positive")
        if not self.platform_corner_exponent >= 3:
            bad("platform_corner_exponent", "must be >= 3 (a curvature-continuous platform outline)")
        try:
            lx, ly = (float(v) for v in self.chamber)
        except (TypeError, ValueError):
            bad("chamber", "must be a pair (Lx, Ly)")
        if not (lx > 0 and ly > 0):
            bad("chamber", "both sides must be positive")
        w = self.platform_width
        eta_hi = 1 + w / self.span
        if not self.chord(eta_hi) > 0:
            bad("taper", f"the chord continued to the platform edge (eta = {eta_hi:.4g}) must stay positive")
        if not abs(math.radians(self.twist) * eta_hi) < math.pi / 2 - 0.05:
            bad("twist", "the twist continued over the platform reaches 90 degrees")

        # no fold / undercut over part + platform: dx/ds > 0 <=> n_z > 0
        eta, s = self._platform_samples(241, 241)
        g = self._surface(eta, s)
        nz = self._normal_from(g)[..., 2]
        if not np.all(np.isfinite(nz)) or nz.min() <= 1e-9:
            i = int(np.nanargmin(nz))
            raise ValueError(
                "TwistedPlate: twist/camber/platform_width: the surface folds over itself / has an undercut "
                f"in the forming direction (-z): n_z = {nz.flat[i]:.3g} <= 0 at eta = {eta.flat[i]:.3f}, "
                f"s = {s.flat[i]:.1f} mm (twist = {self.twist!r}, camber = {self.camber!r}, "
                f"platform_width = {self.platform_width!r})")
        if g["z"].min() <= 0:
            bad("H0", f"the platform dips to z = {g['z'].min():.3g} <= 0, below the floor")

        # chamber centre: the part's projected bounding box
        if self.chamber_centre is None:
            e = np.linspace(0.0, 1.0, 401)
            xs = np.concatenate([self._surface(e, self.chord(e) / 2)["x"], self._surface(e, -self.chord(e) / 2)["x"]])
            centre = (0.5 * (xs.min() + xs.max()), 0.5 * self.span)
        else:
            try:
                centre = tuple(float(v) for v in self.chamber_centre)
                assert len(centre) == 2
            except (TypeError, ValueError, AssertionError):
                bad("chamber_centre", "must be None or a pair (xc, yc)")
        object.__setattr__(self, "_centre", centre)
        self._build_outline()
        self._check_skirt()

    # ------------------------------------------------------------------ the analytic surface
    def chord(self, eta):
        """c(eta) = c_root - taper eta (mm), continued linearly outside [0, 1]."""
        return self.c_root - self.taper * np.asarray(eta, dtype=float)

    def _surface(self, eta, s):
        """Position and first derivatives of the (continued) parametric surface; dict of arrays."""
        eta = np.asarray(eta, dtype=float)
        s = np.asarray(s, dtype=float)
        S, A = self.span, self.camber
        tw = math.radians(self.twist)
        tsw = math.tan(math.radians(self.sweep))
        th = tw * eta
        ct, st = np.cos(th), np.sin(th)
        c = self.c_root - self.taper * eta
        dc = -self.taper
        zc = A * (1.0 - 4.0 * s * s / (c * c))
        zc_s = -8.0 * A * s / (c * c)
        zc_e = 8.0 * A * s * s * dc / (c * c * c)
        xm, xm_e = S * eta * tsw, S * tsw
        zm, zm_e = self.arch * 4.0 * eta * (1.0 - eta), self.arch * 4.0 * (1.0 - 2.0 * eta)
        return {
            "x": xm + s * ct - zc * st,
            "y": S * eta,
            "z": self.H0 + zm + s * st + zc * ct,
            "x_s": ct - zc_s * st,
            "z_s": st + zc_s * ct,
            "x_e": xm_e - s * st * tw - zc_e * st - zc * ct * tw,
            "z_e": zm_e + s * ct * tw + zc_e * ct - zc * st * tw,
        }

    def _normal_from(self, g):
        S = self.span
        n = np.stack([-S * g["z_s"], g["x_e"] * g["z_s"] - g["z_e"] * g["x_s"], S * g["x_s"]], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def point(self, eta, s):
        """The surface point(s) x(eta, s), shape broadcast(eta, s) + (3,).

        Valid on the part (0 <= eta <= 1, |s| <= c/2) and, the same formulas
        continued, on the platform.
        """
        g = self._surface(eta, s)
        return np.stack(np.broadcast_arrays(g["x"], g["y"], g["z"]), axis=-1)

    def tangents(self, eta, s):
        """(dx/deta, dx/ds), each of shape broadcast(eta, s) + (3,)."""
        g = self._surface(eta, s)
        d_eta = np.stack(np.broadcast_arrays(g["x_e"], np.full_like(g["x_e"], self.span), g["z_e"]), axis=-1)
        d_s = np.stack(np.broadcast_arrays(g["x_s"], np.zeros_like(g["x_s"]), g["z_s"]), axis=-1)
        return d_eta, d_s

    def normal(self, eta, s):
        """Unit upward normal (n_z > 0) of the part/platform surface at (eta, s): dx/ds x dx/deta normalised."""
        return self._normal_from(self._surface(eta, s))

    def lifted(self, points, offset: float):
        """Points (n, 3) on the part/platform surface moved ``offset`` mm along its upward normal
        there (the surface point below each, ``inverse`` of its x, y): the parallel surface, e.g.
        the designed preform's mid-surface above the part."""
        P = np.asarray(points, dtype=float)
        eta, s, _ = self.inverse(P[..., 0], P[..., 1])
        return P + offset * self.normal(eta, s)

    def surface_frame(self, points):
        """The part/platform surface below points (n, 3) (``inverse`` of their x, y): its point X,
        upward unit normal n and unit span tangent t = dx/deta / |dx/deta|, each (n, 3): the formed
        fibre angle is measured from t about n (``forming.fibre_angle_deg``), the distance to the
        part along n. ``MeshedMould`` answers the same for a meshed mould."""
        P = np.asarray(points, dtype=float)
        eta, s, _ = self.inverse(P[:, 0], P[:, 1])
        t, _ = self.tangents(eta, s)
        return self.point(eta, s), self.normal(eta, s), t / np.linalg.norm(t, axis=1, keepdims=True)

    def preform_outline(self, margin: float, n: int = 48) -> np.ndarray:
        """The UD surrogate preform's flat outline (closed, counter-clockwise, (4(n-1), 2)): the x-y
        projection of the part continued ``margin`` mm beyond its edges in the surface parameters
        (span and chord)."""
        S = self.span
        e = np.linspace(-margin / S, 1 + margin / S, n)
        half = lambda eta: self.chord(eta) / 2 + margin  # noqa: E731
        pieces = [(np.full(n, e[0]), np.linspace(-1, 1, n) * half(e[0])),
                  (e, half(e)),
                  (np.full(n, e[-1]), np.linspace(1, -1, n) * half(e[-1])),
                  (e[::-1], -half(e[::-1]))]
        return np.concatenate([self.point(a, b)[:-1, :2] for a, b in pieces])

    def inverse(self, x, y, tol: float = 1e-12, maxit: int = 30):
        """(eta, s, valid) of the part/platform surface above (x, y): eta = y/S, s solving x(eta, s) = x.

        At fixed eta, x(s) is a quadratic in s; its root on the branch dx/ds > 0
        (closed form, cancellation-free) is polished by vectorised Newton until
        |ds| < tol (mm). ``valid`` is False where no such root exists (far from
        the platform, where the continued surface would fold).
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        eta = y / self.span
        th = math.radians(self.twist) * eta
        ct, st = np.cos(th), np.sin(th)
        c = self.chord(eta)
        A = self.camber
        k = 4.0 * A * st / (c * c)
        C = self.span * eta * math.tan(math.radians(self.sweep)) - A * st - x
        disc = ct * ct - 4.0 * k * C
        valid = (disc > 0) & (c > 0)
        s = -2.0 * C / (ct + np.sqrt(np.where(valid, disc, 1.0)))
        s = np.where(valid, s, 0.0)
        for _ in range(maxit):
            g = self._surface(eta, s)
            ds = np.where(valid, (g["x"] - x) / g["x_s"], 0.0)
            s = s - ds
            if not np.any(np.abs(ds) > tol):
                break
        return eta, s, valid

    def _platform_measure(self, eta, s):
        """(a/w)^q + (b/w)^q: <= 1 on the platform (and part), 0 on the part."""
        y = self.span * eta
        w, q = self.platform_width, self.platform_corner_exponent
        a = np.maximum(np.maximum(-y, y - self.span), 0.0) / w
        b = np.maximum(np.abs(s) - self.chord(eta) / 2, 0.0) / w
        return a ** q + b ** q

    def _platform_samples(self, ne, ns):
        """A (ne, ns) grid of (eta, s) covering part + platform (for checks)."""
        w, S = self.platform_width, self.span
        r = np.linspace(-1.0, 1.0, ns)
        eta = np.linspace(-w / S, 1 + w / S, ne)[:, None]
        a = np.maximum(np.maximum(-eta * S, eta * S - S), 0.0) / w
        q = self.platform_corner_exponent
        bmax = w * np.maximum(1.0 - a ** q, 0.0) ** (1.0 / q)
        s = r[None, :] * (self.chord(eta) / 2 + bmax)
        return np.broadcast_arrays(eta, s)

    # ------------------------------------------------------------------ platform outline
    def _outline_pieces(self):
        """The exact platform outline as 8 pieces t in [0, 1] -> (eta, s), counter-clockwise in x-y."""
        w, S, q = self.platform_width, self.span, self.platform_corner_exponent
        e0, e1 = -w / S, 1 + w / S

        def sup(phi):
            cp, sp = np.cos(phi), np.sin(phi)
            r = (np.abs(cp) ** q + np.abs(sp) ** q) ** (-1.0 / q)
            return w * cp * r, w * sp * r

        def corner(end, side, rev):
            def f(t):
                phi = (1 - t if rev else t) * np.pi / 2
                a, b = sup(phi)
                eta = -a / S if end == 0 else 1 + a / S
                return eta, side * (self.chord(eta) / 2 + b)
            return f

        return [
            lambda t: (np.full_like(t, e0), (2 * t - 1) * self.chord(e0) / 2),           # root edge
            corner(0, +1, False),                                                        # root, s > 0
            lambda t: (t, self.chord(t) / 2 + w),                                        # side s > 0
            corner(1, +1, True),                                                         # tip, s > 0
            lambda t: (np.full_like(t, e1), (1 - 2 * t) * self.chord(e1) / 2),           # tip edge
            corner(1, -1, False),                                                        # tip, s < 0
            lambda t: (1 - t, -(self.chord(1 - t) / 2 + w)),                             # side s < 0
            corner(0, -1, True),                                                         # root, s < 0
        ]

    def _build_outline(self, spacing: float = 0.5):
        from scipy.interpolate import CubicSpline
        from scipy.spatial import cKDTree

        pts = []
        for piece in self._outline_pieces():
            t = np.linspace(0.0, 1.0, 4001)
            eta, s = piece(t)
            g = self._surface(eta, s)
            xy = np.stack([g["x"], g["y"]], axis=-1)
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
            n = max(8, int(math.ceil(arc[-1] / spacing)))
            tt = np.interp(np.linspace(0.0, arc[-1], n + 1)[:-1], arc, t)
            eta, s = piece(tt)
            g = self._surface(eta, s)
            pts.append(np.stack([g["x"], g["y"]], axis=-1))
        pts = np.concatenate(pts)
        closed = np.vstack([pts, pts[:1]])
        tau = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
        spline = CubicSpline(tau, closed, bc_type="periodic", extrapolate="periodic")
        fine = np.linspace(0.0, tau[-1], 8 * len(pts), endpoint=False)
        object.__setattr__(self, "_outline_pts", pts)
        object.__setattr__(self, "_outline_tau", tau[:-1])
        object.__setattr__(self, "_outline_length", tau[-1])
        object.__setattr__(self, "_outline", spline)
        object.__setattr__(self, "_outline_fine_tau", fine)
        object.__setattr__(self, "_outline_tree", cKDTree(spline(fine)))

    def _outline_frame(self, tau):
        """q, q', unit tangent, outward unit normal, signed curvature (> 0 convex) of the platform outline."""
        sp = self._outline
        q, d1, d2 = sp(tau), sp(tau, 1), sp(tau, 2)
        speed = np.linalg.norm(d1, axis=-1)
        T = d1 / speed[..., None]
        nu = np.stack([T[..., 1], -T[..., 0]], axis=-1)  # CCW curve: outward = tangent rotated by -90 deg
        kappa = (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]) / speed ** 3
        return q, d1, speed, T, nu, kappa

    def _closest_on_outline(self, p, maxit: int = 30, tol: float = 1e-12, start=None):
        """Foot parameter tau and signed distance t (> 0 outside) of points p (n, 2) on the platform outline.
        ``start``: indices of the nearest fine outline samples, if already known (the Newton start)."""
        idx = self._outline_tree.query(p)[1] if start is None else start
        tau = self._outline_fine_tau[idx]
        sp = self._outline
        step_max = 4 * self._outline_length / len(self._outline_fine_tau)
        for _ in range(maxit):
            q, d1, d2 = sp(tau), sp(tau, 1), sp(tau, 2)
            r = q - p
            f = np.einsum("ij,ij->i", r, d1)
            fp = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", r, d2)
            dtau = np.clip(f / np.where(fp > 0, fp, 1.0), -step_max, step_max)
            dtau = np.where(fp > 0, dtau, 0.0)
            tau = tau - dtau
            if not np.any(np.abs(dtau) > tol):
                break
        tau = np.mod(tau, self._outline_length)
        q, _, _, _, nu, _ = self._outline_frame(tau)
        t = np.einsum("ij,ij->i", p - q, nu)
        return tau, t

    def _edge_data(self, tau):
        """Height z_e, outward slope g and the tool gradient at the platform outline point q(tau)."""
        q, d1, speed, T, nu, kappa = self._outline_frame(tau)
        eta, s, valid = self.inverse(q[..., 0], q[..., 1])
        g = self._surface(eta, s)
        grad = self._grad_from(g)
        slope = np.einsum("...i,...i->...", grad, nu)
        return g["z"], slope, grad, (q, d1, speed, T, nu, kappa)

    def _grad_from(self, g):
        Tx = g["z_s"] / g["x_s"]
        Ty = (g["z_e"] - g["z_s"] * g["x_e"] / g["x_s"]) / self.span
        return np.stack([Tx, Ty], axis=-1)

    def _skirt_data(self, tau):
        """z_e, g and the profile length L of the skirt at the outline point q(tau)."""
        ze, slope, grad, frame = self._edge_data(tau)
        W = self.skirt_width
        down = np.maximum(-slope, 0.0)
        ell = W / np.sqrt(1.0 + (W * down / (_SKIRT_K * np.maximum(ze, 1e-12))) ** 2)
        return ze, slope, ell, grad, frame

    def _skirt(self, tau, t, with_grad=False):
        """Skirt height (and gradient) at foot tau, distance t from the platform outline.

        z = z_e H00(t/L) + L g H10(t/L) for t < L, 0 for L <= t <= W: the cubic
        Hermite from (z_e, slope g) at the platform edge to (0, slope 0), over
        L = W / sqrt(1 + (W g_ / (K z_e))^2), g_ = max(-g, 0), K = 2 (L = W
        unless the edge is low and falls steeply; -g L / z_e < K <= 3 keeps the
        profile monotone, hence above the floor, where g <= 0).
        """
        ze, slope, ell, grad, (q, d1, speed, T, nu, kappa) = self._skirt_data(tau)
        u = np.minimum(t / ell, 1.0)
        h00, h10, d00, d10 = _hermite(u)
        z = ze * h00 + ell * slope * h10
        if not with_grad:
            return z
        dtau = 1e-4
        zp, gp, lp, _, _ = self._skirt_data(tau + dtau)
        zm, gm, lm, _, _ = self._skirt_data(tau - dtau)
        dze = (zp - zm) / (2 * dtau)
        dG = (gp * lp - gm * lm) / (2 * dtau)
        dL = (lp - lm) / (2 * dtau)
        dz_dtau = dze * h00 + dG * h10 - (u * dL / ell) * (ze * d00 + ell * slope * d10)
        dz_dt = (ze * d00 / ell + slope * d10) * (t < ell)
        grad_tau = T / (speed * (1 + kappa * t))[..., None]
        return z, dz_dtau[..., None] * grad_tau + dz_dt[..., None] * nu

    def _check_skirt(self):
        W = self.skirt_width
        tau = self._outline_tau
        _, _, _, _, nu, kappa = self._outline_frame(tau)
        if np.min(1 + kappa * W) <= 0.05:
            raise ValueError(f"TwistedPlate: skirt_width = {W!r}: wider than the radius of curvature of a concave "
                             "part of the platform outline; the skirt would fold over itself")
        q = self._outline(tau)
        for frac in (0.5, 1.0):
            p = q + frac * W * nu
            tf, tt = self._closest_on_outline(p)
            if np.max(np.abs(tt - frac * W)) > 1e-6:
                raise ValueError(f"TwistedPlate: skirt_width = {W!r}: the skirt overlaps itself")
        rr = np.linspace(0, 1, 21)[1:]
        z = self._skirt(np.repeat(tau, len(rr)), np.tile(rr * W, len(tau)))
        if z.min() < -1e-9:
            raise ValueError(f"TwistedPlate: skirt_width = {W!r}: the skirt dips below the floor "
                             f"(z = {z.min():.3g}); widen it or raise H0")
        outer = q + W * nu
        xmin, xmax, ymin, ymax = self.chamber_bounds
        margin = min(outer[:, 0].min() - xmin, xmax - outer[:, 0].max(), outer[:, 1].min() - ymin,
                     ymax - outer[:, 1].max())
        if margin <= 0:
            raise ValueError(f"TwistedPlate: chamber = {self.chamber!r}: the platform + skirt (x in "
                             f"[{outer[:, 0].min():.1f}, {outer[:, 0].max():.1f}], y in [{outer[:, 1].min():.1f}, "
                             f"{outer[:, 1].max():.1f}]) do not fit in the chamber "
                             f"[{xmin:.1f}, {xmax:.1f}] x [{ymin:.1f}, {ymax:.1f}]; reduce skirt_width/platform_width "
                             "or enlarge the chamber")
        object.__setattr__(self, "_floor_margin", margin)

    # ------------------------------------------------------------------ the tool as a height field
    #: the forming chamber is the rectangle ``chamber_bounds`` (``forming.build_stack``)
    chamber_shape = "rectangle"

    @property
    def chamber_bounds(self):
        """(xmin, xmax, ymin, ymax) of the chamber floor."""
        (xc, yc), (lx, ly) = self._centre, self.chamber
        return (xc - lx / 2, xc + lx / 2, yc - ly / 2, yc + ly / 2)

    def evaluate(self, x, y, gradient: bool = False):
        """Tool height z = T(x, y), region label and (optionally) grad T, for arrays x, y.

        Returns ``(z, label)`` or ``(z, label, grad)`` (grad of shape + (2,)).
        Labels: PART, PLATFORM, SKIRT, FLOOR (0..3, names in REGION_NAMES),
        OUTSIDE (-1) beyond the chamber (z = 0 there). Region boundaries belong
        to the inner region.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        shape = x.shape
        x, y = x.ravel(), y.ravel()
        z = np.zeros(x.shape)
        grad = np.zeros(x.shape + (2,))
        label = np.full(x.shape, FLOOR, dtype=np.int32)
        eta, s, valid = self.inverse(x, y)
        F = np.where(valid, self._platform_measure(eta, s), np.inf)
        on_plat = valid & (F <= 1.0)
        in_part = on_plat & (eta >= 0) & (eta <= 1) & (np.abs(s) <= self.chord(eta) / 2)
        label[on_plat] = PLATFORM
        label[in_part] = PART
        if np.any(on_plat):
            g = self._surface(eta[on_plat], s[on_plat])
            z[on_plat] = g["z"]
            if gradient:
                grad[on_plat] = self._grad_from(g)
        rest = np.flatnonzero(~on_plat)
        if len(rest):
            p = np.stack([x[rest], y[rest]], axis=-1)
            dist, nearest = self._outline_tree.query(p, distance_upper_bound=self.skirt_width + 1.0)
            near = dist <= self.skirt_width + 1.0  # inf beyond the bound: floor
            idx = rest[near]
            if len(idx):
                tau, t = self._closest_on_outline(p[near], start=nearest[near])
                sk = t <= self.skirt_width
                i_sk = idx[sk]
                label[i_sk] = SKIRT
                if gradient:
                    zz, gg = self._skirt(tau[sk], np.maximum(t[sk], 0.0), with_grad=True)
                    grad[i_sk] = gg
                else:
                    zz = self._skirt(tau[sk], np.maximum(t[sk], 0.0))
                z[i_sk] = zz
        xmin, xmax, ymin, ymax = self.chamber_bounds
        eps = 1e-9 * max(self.chamber)
        out = (x < xmin - eps) | (x > xmax + eps) | (y < ymin - eps) | (y > ymax + eps)
        label[out & (label == FLOOR)] = OUTSIDE
        res = (z.reshape(shape), label.reshape(shape))
        return res + (grad.reshape(shape + (2,)),) if gradient else res

    def height(self, x, y, return_region: bool = False):
        """The tool's z = T(x, y) everywhere on the chamber (part, platform, skirt, floor).

        With ``return_region=True`` returns ``(z, label)``; labels as in :meth:`evaluate`.
        """
        z, label = self.evaluate(x, y)
        return (z, label) if return_region else z

    def region(self, x, y):
        """Region label of (x, y): PART, PLATFORM, SKIRT, FLOOR or OUTSIDE (see REGION_NAMES)."""
        return self.evaluate(x, y)[1]

    def gradient(self, x, y):
        """grad T = (dT/dx, dT/dy), shape + (2,)."""
        return self.evaluate(x, y, gradient=True)[2]

    def tool_normal(self, x, y):
        """Unit upward normal of the tool at (x, y) (every region; (0, 0, 1) on the floor)."""
        g = self.gradient(x, y)
        n = np.concatenate([-g, np.ones(g.shape[:-1] + (1,))], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    # ------------------------------------------------------------------ reference values
    def gaussian_curvature(self, x, y, eps: float = 1e-3):
        """Gaussian curvature (1/mm^2) of the tool z = T(x, y):
        K = (T_xx T_yy - T_xy^2) / (1 + |grad T|^2)^2, second derivatives by central differences of grad T."""
        g = self.gradient(x, y)
        gxp, gxm = self.gradient(x + eps, y), self.gradient(x - eps, y)
        gyp, gym = self.gradient(x, y + eps), self.gradient(x, y - eps)
        Txx = (gxp[..., 0] - gxm[..., 0]) / (2 * eps)
        Tyy = (gyp[..., 1] - gym[..., 1]) / (2 * eps)
        Txy = 0.5 * ((gyp[..., 0] - gym[..., 0]) + (gxp[..., 1] - gxm[..., 1])) / (2 * eps)
        return (Txx * Tyy - Txy**2) / (1.0 + g[..., 0] ** 2 + g[..., 1] ** 2) ** 2

    def part_quadrature(self, n: int = 64):
        """An n x n Gauss-Legendre rule on the part: points (n^2, 3) on its surface and their area
        weights (n^2,) (|dx/deta x dx/ds| ds deta; they sum to the part's area)."""
        r, wts = np.polynomial.legendre.leggauss(n)
        eta = 0.5 * (r + 1.0)
        c = self.chord(eta)
        s = r[None, :] * c[:, None] / 2
        d_eta, d_s = self.tangents(eta[:, None], s)
        J = np.linalg.norm(np.cross(d_eta, d_s), axis=-1)
        weights = 0.5 * wts[:, None] * (c[:, None] / 2) * wts[None, :] * J
        return self.point(eta[:, None], s).reshape(-1, 3), weights.reshape(-1)

    def part_area(self, n: int = 64) -> float:
        """The part's area, int int |dx/deta x dx/ds| ds deta, by n x n Gauss-Legendre quadrature."""
        return float(np.sum(self.part_quadrature(n)[1]))

    def outline(self, which: str = "platform", n: int | None = None) -> np.ndarray:
        """Closed outline points (n, 2), counter-clockwise, in the x-y plane.

        ``which``: "part" (exact), "platform" (the spline the skirt is built on)
        or "skirt" (its outer edge, the floor's inner edge).
        """
        if which == "part":
            n = n or 400
            e = np.linspace(0.0, 1.0, n)
            root = self._surface(np.zeros(n), np.linspace(-1, 1, n) * self.c_root / 2)
            side_p = self._surface(e, self.chord(e) / 2)
            tip = self._surface(np.ones(n), np.linspace(1, -1, n) * self.chord(1.0) / 2)
            side_m = self._surface(e[::-1], -self.chord(e[::-1]) / 2)
            return np.concatenate([np.stack([g["x"], g["y"]], -1)[:-1] for g in (root, side_p, tip, side_m)])
        if which not in ("platform", "skirt"):
            raise ValueError(f"outline: which must be 'part', 'platform' or 'skirt', got {which!r}")
        tau = self._outline_tau if n is None else np.linspace(0, self._outline_length, n, endpoint=False)
        q, _, _, _, nu, _ = self._outline_frame(tau)
        return q if which == "platform" else q + self.skirt_width * nu

    # ------------------------------------------------------------------ gmsh
    def _spline_subset(self, tol: float = 1e-5, dmin: float = 0.5, dmax: float = 20.0):
        """Indices of the outline points the OCC splines interpolate.

        Spacing d ~ (77 tol R^3)^(1/4) (cubic interpolation error 5 d^4 / (384 R^3)
        <= tol for radius of curvature R), clamped to [dmin, dmax]: ~100 points
        instead of ~1800 (gmsh's planar meshing slows down with the number of
        BSpline poles).
        """
        _, _, _, _, _, kappa = self._outline_frame(self._outline_tau)
        R = 1.0 / np.maximum(np.abs(kappa), 1e-12)
        d = np.clip((384.0 / 5.0 * tol * R ** 3) ** 0.25, dmin, dmax)
        # the local spacing is the smallest over a window of +-dmax
        n = len(d)
        step = self._outline_length / n
        win = int(math.ceil(dmax / step))
        dd = np.min(np.stack([np.roll(d, k) for k in range(-win, win + 1)]), axis=0)
        count = np.concatenate([[0.0], np.cumsum(step / dd)])[:-1]
        m = int(math.ceil(count[-1] + step / dd[-1]))
        idx = np.searchsorted(count, np.linspace(0.0, count[-1] + step / dd[-1], m, endpoint=False))
        return np.unique(np.clip(idx, 0, n - 1))

    def _occ_layout(self, gmsh):
        """The planar layout in gmsh OCC (rank 0): four plane surfaces sharing their edges.

        Returns {name: surface tag} and {curve name: [curve tags]}.
        """
        occ = gmsh.model.occ
        # part outline: root and tip are straight (y = 0, y = S), the sides are splines
        n_side = max(9, int(math.ceil(self.span / 10.0)) + 1)
        e = np.linspace(0.0, 1.0, n_side)
        side = {}
        for sign in (+1, -1):
            g = self._surface(e, sign * self.chord(e) / 2)
            side[sign] = [occ.addPoint(float(a), float(b), 0.0) for a, b in zip(g["x"], g["y"])]
        root = occ.addLine(side[-1][0], side[+1][0])
        tip = occ.addLine(side[+1][-1], side[-1][-1])
        sp = occ.addSpline(side[+1])
        sm = occ.addSpline(side[-1])
        interior = side[+1][1:-1] + side[-1][1:-1]  # interpolation points only: removed below
        part_loop = occ.addCurveLoop([root, sp, tip, sm])

        idx = self._spline_subset()

        def closed_spline(pts, pieces=16):
            # several open splines rather than one periodic one: gmsh 4.8's planar
            # meshing slows down with the number of poles per curve
            tags = [occ.addPoint(float(a), float(b), 0.0) for a, b in pts[idx]]
            n = len(tags)
            cuts = [i * n // pieces for i in range(pieces)] + [n]
            interior.extend(t for i, t in enumerate(tags) if i not in cuts)
            return [occ.addSpline([tags[j % n] for j in range(cuts[i], cuts[i + 1] + 1)]) for i in range(pieces)]

        plat = closed_spline(self.outline("platform"))
        skirt = closed_spline(self.outline("skirt"))
        occ.remove([(0, t) for t in interior])
        plat_loop = occ.addCurveLoop(plat)
        skirt_loop = occ.addCurveLoop(skirt)
        xmin, xmax, ymin, ymax = self.chamber_bounds
        rect = occ.addRectangle(xmin, ymin, 0.0, xmax - xmin, ymax - ymin)
        occ.synchronize()
        rect_curves = [c for _, c in gmsh.model.getBoundary([(2, rect)], oriented=False)]
        occ.remove([(2, rect)])
        rect_loop = occ.addCurveLoop(rect_curves)
        surf = {
            "part": occ.addPlaneSurface([part_loop]),
            "platform": occ.addPlaneSurface([plat_loop, part_loop]),
            "skirt": occ.addPlaneSurface([skirt_loop, plat_loop]),
            "floor": occ.addPlaneSurface([rect_loop, skirt_loop]),
        }
        occ.synchronize()
        curves = {"part_root": [root], "part_tip": [tip], "part_side_minus": [sm], "part_side_plus": [sp],
                  "platform_boundary": plat, "skirt_boundary": skirt, "chamber_boundary": rect_curves}
        return surf, curves

    def _size_field(self, gmsh, h):
        """Background size h / sqrt(1 + |grad T|^2) on a grid over the chamber (a gmsh list-data view).

        The projected size is the 3D size h divided by the largest stretch of
        the lift (x, y) -> (x, y, T), so no lifted 3D edge is longer than ~h;
        across a steep slope the lifted triangles are stretched (aspect up to
        sqrt(1 + |grad T|^2)). An anisotropic metric with gmsh's BAMG would
        need fewer triangles on the skirt, but BAMG in gmsh 4.8 is not
        deterministic (the mesh changes from run to run), so it is not used.
        """
        xmin, xmax, ymin, ymax = self.chamber_bounds
        d = min(h, 2.0)
        nx, ny = int(math.ceil((xmax - xmin) / d)) + 1, int(math.ceil((ymax - ymin) / d)) + 1
        X, Y = np.meshgrid(np.linspace(xmin, xmax, nx), np.linspace(ymin, ymax, ny), indexing="ij")
        g = self.gradient(X, Y)
        size = h / np.sqrt(1.0 + np.sum(g * g, axis=-1))
        corners = [(slice(None, -1), slice(None, -1)), (slice(1, None), slice(None, -1)),
                   (slice(1, None), slice(1, None)), (slice(None, -1), slice(1, None))]
        zero = np.zeros((nx - 1) * (ny - 1))
        cols = [X[c].ravel() for c in corners] + [Y[c].ravel() for c in corners] + [zero] * 4 + \
               [size[c].ravel() for c in corners]
        data = np.stack(cols, axis=-1)
        view = gmsh.view.add("mesh size")
        gmsh.view.addListData(view, "SQ", data.shape[0], data.ravel().tolist())
        f = gmsh.model.mesh.field.add("PostView")
        for opt in ("ViewTag", "ViewIndex", "IView"):  # the option's name differs between gmsh versions
            try:
                gmsh.model.mesh.field.setNumber(f, opt, view if opt == "ViewTag" else gmsh.view.getIndex(view))
                break
            except Exception:
                continue
        gmsh.model.mesh.field.setAsBackgroundMesh(f)
        return view

    def _mesh_model(self, gmsh, h):
        """Build, mesh (Frontal-Delaunay, projected size field) and lift the twisted plate (rank 0)."""
        surf, curves = self._occ_layout(gmsh)
        for name in REGION_NAMES:
            gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [surf[name]]), name)
        for name in CURVE_NAMES:
            gmsh.model.setPhysicalName(1, gmsh.model.addPhysicalGroup(1, curves[name]), name)
        for opt, val in (("Mesh.MeshSizeExtendFromBoundary", 0), ("Mesh.MeshSizeFromPoints", 0),
                         ("Mesh.MeshSizeFromCurvature", 0), ("Mesh.MeshSizeMax", h),
                         ("Mesh.Algorithm", 6), ("General.NumThreads", 1)):
            gmsh.option.setNumber(opt, val)
        view = self._size_field(gmsh, h)
        gmsh.model.mesh.generate(2)
        gmsh.view.remove(view)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        xyz = xyz.reshape(-1, 3)
        z = self.height(xyz[:, 0], xyz[:, 1])
        for tag, (x, y), zz in zip(tags.tolist(), xyz[:, :2].tolist(), z.tolist()):
            gmsh.model.mesh.setNode(tag, [x, y, zz], [])

    def build(self, comm=MPI.COMM_WORLD, h: float | None = None, verbosity: int = 0) -> MeshData:
        """The mould as a 2D manifold mesh in 3D (gdim 3), distributed over ``comm``.

        gmsh on rank 0. Cell groups ``part``, ``platform``, ``skirt``, ``floor``;
        facet groups ``part_root`` (eta = 0), ``part_tip`` (eta = 1),
        ``part_side_minus`` / ``part_side_plus`` (s = -c/2, +c/2),
        ``platform_boundary``, ``skirt_boundary``, ``chamber_boundary``
        (names -> tags in ``MeshData.names``). Every node is on z = T(x, y).
        """
        h = self._size(h)
        with gmsh_session("twisted_plate", comm, verbosity) as gmsh:
            if comm.rank == 0:
                self._mesh_model(gmsh, h)
            names = {**_physical_names(gmsh, comm, 2), **_physical_names(gmsh, comm, 1)}
            mesh, ct, ft = compat.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3)
        return MeshData(mesh, ct, ft, names)

    def write_msh(self, path, h: float | None = None, verbosity: int = 0) -> Path:
        """Mesh at size h (default self.h) and write a gmsh .msh (format 4.1, ASCII); serial (call on one rank)."""
        h = self._size(h)
        path = Path(path)
        with gmsh_session("twisted_plate", MPI.COMM_SELF, verbosity) as gmsh:
            self._mesh_model(gmsh, h)
            gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
            gmsh.option.setNumber("Mesh.Binary", 0)
            gmsh.write(str(path))
        return path

    def write_layout_step(self, path, names=REGION_NAMES, verbosity: int = 0) -> Path:
        """The planar (x-y) layout of the four regions as a STEP file whose products carry the region names.

        Only the named regions in ``names`` are labelled (the others keep the
        translator's default names): a test fixture for :func:`from_step`, and
        the outlines for CAD. Serial.
        """
        path = Path(path)
        with gmsh_session("twisted_plate_layout", MPI.COMM_SELF, verbosity) as gmsh:
            surf, _ = self._occ_layout(gmsh)
            labels = {}
            for name, tag in surf.items():
                if name in names:
                    gmsh.model.setEntityName(2, tag, name)
                    labels[tag] = name
            write_named_step(gmsh, path, labels)
        return path

    def _size(self, h):
        h = self.h if h is None else h
        if not (isinstance(h, (int, float, np.floating, np.integer)) and math.isfinite(h) and h > 0):
            raise ValueError(f"h must be a positive element size, got {h!r}")
        return float(h)


def twisted_plate(comm=MPI.COMM_WORLD, h: float | None = None, **params) -> MeshData:
    """Shorthand: ``TwistedPlate(**params).build(comm, h)``."""
    return TwistedPlate(**params).build(comm, h)


# ---------------------------------------------------------------------- STEP
def write_named_step(gmsh, path, labels: dict) -> None:
    """Write the current gmsh OCC model to STEP with surface ``labels`` {tag: name} as product names.

    gmsh 4.8 writes every top-level shape as a product named "Open CASCADE STEP
    translator <version> 1.<k>" (k-th shape in entity order) and no entity
    names; this renames those products, which is where CAD systems put body
    names and what gmsh reads back with ``Geometry.OCCImportLabels``.
    """
    path = Path(path)
    gmsh.write(str(path))
    order = [t for _, t in gmsh.model.getEntities(2)]
    text = path.read_text()
    pat = re.compile(r"'(Open CASCADE STEP translator [^']*? \d+)\.(\d+)'")

    def sub(m):
        k = int(m.group(2)) - 1
        if 0 <= k < len(order) and order[k] in labels:
            return "'" + labels[order[k]] + "'"
        return m.group(0)

    path.write_text(pat.sub(sub, text))


def _label_match(label: str, names) -> str | None:
    """The region name a gmsh entity label stands for, or None.

    A label is a path ("Shapes/<assembly>/<k>/<product name>"); its components
    are tried from the last; a component matches a name if, lower-cased, it is
    the name or the name followed by a separator (" ._-:") and anything, so
    "part", "Part", "platform.001", "skirt_2" all match.
    """
    for comp in reversed(label.split("/")):
        c = comp.strip().lower()
        for name in names:
            if c == name or (c.startswith(name) and len(c) > len(name) and c[len(name)] in " ._-:"):
                return name
    return None


def from_step(path, comm=MPI.COMM_WORLD, h: float = 4.0, names=REGION_NAMES, verbosity: int = 0) -> MeshData:
    """A user's mould from a STEP file, meshed with gmsh (rank 0) at size h, as a manifold mesh (gdim 3).

    The surfaces must be named ``part``, ``platform``, ``skirt``, ``floor``
    (``names``): gmsh reads the STEP product / shape names
    (``Geometry.OCCImportLabels``) and a surface belongs to the region whose
    name is its label (case-insensitive, suffixes like ".001" or "_2" allowed,
    see ``_label_match``); several surfaces may share a name. The surfaces are
    fragmented together so that the mesh is conforming across shared edges.
    Raises ValueError listing the missing names (and the labels found).
    """
    if not (isinstance(h, (int, float, np.floating, np.integer)) and math.isfinite(h) and h > 0):
        raise ValueError(f"h must be a positive element size, got {h!r}")
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"from_step: no such file {str(path)!r}")
    names = tuple(names)
    with gmsh_session("from_step", comm, verbosity) as gmsh:
        err = None
        if comm.rank == 0:
            try:
                gmsh.option.setNumber("Geometry.OCCImportLabels", 1)
                gmsh.model.occ.importShapes(str(path))
                gmsh.model.occ.synchronize()
                groups = {n: [] for n in names}
                found = []
                surfaces = gmsh.model.getEntities(2)
                for d, t in surfaces:
                    label = gmsh.model.getEntityName(d, t)
                    found.append(label)
                    key = _label_match(label, names)
                    if key is not None:
                        groups[key].append(t)
                missing = [n for n in names if not groups[n]]
                if missing:
                    err = (f"from_step: {path.name}: no surface named {', '.join(missing)} "
                           f"(of the required {', '.join(names)}); surface labels found: "
                           f"{sorted(set(l for l in found if l)) or 'none'}")
                else:
                    owner = {t: n for n, ts in groups.items() for t in ts}
                    _, out_map = gmsh.model.occ.fragment(surfaces, [])
                    gmsh.model.occ.synchronize()
                    new = {n: set() for n in names}
                    for (d, t), outs in zip(surfaces, out_map):
                        if t in owner:
                            new[owner[t]].update(tt for dd, tt in outs if dd == 2)
                    for n in names:
                        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, sorted(new[n])), n)
                    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
                    gmsh.option.setNumber("Mesh.MeshSizeMin", 0.0)
                    gmsh.option.setNumber("Mesh.Algorithm", 6)
                    gmsh.model.mesh.generate(2)
            except Exception as e:  # report on every rank, not only on the one that failed
                err = f"from_step: {path.name}: gmsh failed: {e}"
        err = comm.bcast(err, root=0)
        if err:
            raise ValueError(err)
        names_out = _physical_names(gmsh, comm, 2)
        mesh, ct, ft = compat.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3)
    return MeshData(mesh, ct, ft, names_out)


def read_msh(path, comm=MPI.COMM_WORLD) -> MeshData:
    """A mould mesh from a .msh file (e.g. ``meshes/twisted_plate_4mm.msh``) with its physical names."""
    path = Path(path)
    with gmsh_session("read_msh", comm) as gmsh:
        if comm.rank == 0:
            gmsh.merge(str(path))
        names = {**_physical_names(gmsh, comm, 2), **_physical_names(gmsh, comm, 1)}
        mesh, ct, ft = compat.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3)
    return MeshData(mesh, ct, ft, names)
