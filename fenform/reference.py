r"""Closed-form and ODE reference solutions for tests and benchmarks.

This module is deliberately pure numpy/scipy (it must *not* import dolfinx):
it is an independent reference against which the finite element code of
``fenform`` is measured.

Units are the package units: lengths in mm, forces in N, stresses and
pressures in MPa (= N/mm^2), membrane tensions in N/mm, energies in N mm
(= mJ), volumes in mm^3.

Contents
--------
* Incompressible Ogden material, Abaqus convention (``OGDEN_MU``,
  ``OGDEN_ALPHA``, :func:`ogden_energy`, :func:`ogden_uniaxial_nominal`,
  :func:`ogden_equibiaxial_nominal`, :func:`ogden_pure_shear_nominal`,
  :func:`ogden_membrane_tensions`, :func:`neo_hookean_balloon_pressure`).
* Föppl/Hencky small-deflection solution of a clamped circular membrane
  (:func:`hencky_coefficient`, :func:`hencky_apex`).
* Finite-strain inflation of a clamped circular Ogden membrane by a
  follower pressure, solved by shooting from the pole
  (:func:`inflation_solution`, :func:`inflation_from_pole_stretch`,
  :func:`inflation_apex`, :func:`inflation_pressure`,
  :func:`inflation_rim_residual`).
* The same clamped membrane pressed by a follower pressure onto a rigid
  sphere, frictionless contact, solved by shooting from the pole
  (:func:`sphere_contact_solution`, :class:`SphereContactSolution`), alone
  or with an isotropic layer bonded over a central disc
  (:class:`IsotropicLayer`: the tied double-diaphragm stack with a preform).

Ogden material (Abaqus convention)
----------------------------------
Strain energy per unit reference volume of the incompressible Ogden solid

.. math::

    W = \sum_k \frac{2\mu_k}{\alpha_k^2}
        \left(\lambda_1^{\alpha_k} + \lambda_2^{\alpha_k}
              + \lambda_3^{\alpha_k} - 3\right),
    \qquad \lambda_3 = \frac{1}{\lambda_1\lambda_2},

with initial shear modulus :math:`\mu_0 = \sum_k \mu_k`.  With
``mu=(mu0,)``, ``alpha=(2,)`` it reduces to the neo-Hookean solid
:math:`W = \tfrac{\mu_0}{2}(I_1 - 3)`.  The default parameters are those of
Sun et al. (2021), Table 2: ``mu = (0.150904, 0.000813392)`` MPa,
``alpha = (3.0918, 0.81451)``.

References
----------
* R. W. Ogden, Large deformation isotropic elasticity: on the correlation of
  theory and experiment for incompressible rubberlike solids, Proc. R. Soc.
  Lond. A 326 (1972) 565-584.
* Abaqus Theory Guide, Sec. 4.6.1 "Hyperelastic material behavior" (Ogden
  form, :math:`2\mu_i/\alpha_i^2` convention).
* J. E. Adkins, R. S. Rivlin, Large elastic deformations of isotropic
  materials IX. The deformation of thin shells, Phil. Trans. R. Soc. Lond. A
  244 (1952) 505-531.
* W. H. Yang, W. W. Feng, On axisymmetrical deformations of nonlinear
  membranes, J. Appl. Mech. 37 (1970) 1002-1011.
* H. Hencky, Über den Spannungszustand in kreisrunden Platten mit
  verschwindender Biegungssteifigkeit, Z. Math. Phys. 63 (1915) 311-317
  (numerical slip corrected by W. Z. Chien 1948); J. D. Campbell, On the
  theory of initially tensioned circular membranes subjected to uniform
  pressure, Q. J. Mech. Appl. Math. 9 (1956) 84-93; W. B. Fichter, Some
  solutions for the large deflections of uniformly loaded circular
  membranes, NASA TP-3658 (1997).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence, Tuple

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

__all__ = [
    "OGDEN_MU",
    "OGDEN_ALPHA",
    "ogden_energy",
    "ogden_uniaxial_nominal",
    "ogden_equibiaxial_nominal",
    "ogden_pure_shear_nominal",
    "ogden_membrane_tensions",
    "neo_hookean_balloon_pressure",
    "hencky_coefficient",
    "hencky_apex",
    "InflationSolution",
    "inflation_from_pole_stretch",
    "inflation_pressure",
    "inflation_solution",
    "inflation_apex",
    "inflation_rim_residual",
    "SphereContactSolution",
    "sphere_contact_solution",
    "IsotropicLayer",
]

#: Ogden shear-like moduli mu_k (MPa), Sun et al. (2021), Table 2.
OGDEN_MU: Tuple[float, float] = (0.150904, 0.000813392)
#: Ogden exponents alpha_k (-), Sun et al. (2021), Table 2.
OGDEN_ALPHA: Tuple[float, float] = (3.0918, 0.81451)


# ---------------------------------------------------------------------------
# Ogden material: closed forms
# ---------------------------------------------------------------------------
def _params(mu, alpha):
    """Validate Ogden parameters; return tuples (mu, alpha, c) with c = 2 mu/alpha^2."""
    mu = tuple(float(m) for m in np.atleast_1d(mu))
    alpha = tuple(float(a) for a in np.atleast_1d(alpha))
    if len(mu) != len(alpha) or not mu:
        raise ValueError("mu and alpha must be non-empty sequences of equal length")
    for m, a in zip(mu, alpha):
        if a == 0.0:
            raise ValueError("Ogden exponents alpha_k must be non-zero")
        if m * a <= 0.0:
            raise ValueError("Ogden parameters must satisfy mu_k * alpha_k > 0")
    c = tuple(2.0 * m / a**2 for m, a in zip(mu, alpha))
    return mu, alpha, c


def ogden_energy(l1, l2, mu: Sequence[float] = OGDEN_MU,
                 alpha: Sequence[float] = OGDEN_ALPHA):
    r"""Ogden strain energy per unit reference volume (MPa = N mm/mm^3).

    Incompressible, with the thickness stretch eliminated:

    .. math:: W(\lambda_1,\lambda_2) = \sum_k c_k\left(\lambda_1^{\alpha_k}
        + \lambda_2^{\alpha_k} + (\lambda_1\lambda_2)^{-\alpha_k} - 3\right),
        \qquad c_k = 2\mu_k/\alpha_k^2 .

    Vectorised over ``l1``, ``l2`` (broadcast).  Evaluated with ``expm1`` so
    that it stays accurate (relative) for stretches close to 1.
    """
    _, alpha, c = _params(mu, alpha)
    L1 = np.log(np.asarray(l1, dtype=float))
    L2 = np.log(np.asarray(l2, dtype=float))
    W = np.zeros(np.broadcast(L1, L2).shape)
    for ck, ak in zip(c, alpha):
        W = W + ck * (np.expm1(ak * L1) + np.expm1(ak * L2) + np.expm1(-ak * (L1 + L2)))
    return W


def _nominal(lam, mu, alpha, exponent_factor):
    _, alpha, c = _params(mu, alpha)
    lam = np.asarray(lam, dtype=float)
    P = np.zeros(lam.shape)
    for ck, ak in zip(c, alpha):
        P = P + ck * ak * (lam ** (ak - 1.0) - lam ** (exponent_factor * ak - 1.0))
    return P


def ogden_uniaxial_nominal(lam, mu: Sequence[float] = OGDEN_MU,
                           alpha: Sequence[float] = OGDEN_ALPHA):
    r"""Uniaxial nominal (1st Piola-Kirchhoff) stress (MPa) at stretch ``lam``.

    :math:`P = \sum_k c_k\alpha_k(\lambda^{\alpha_k-1} - \lambda^{-\alpha_k/2-1})`,
    i.e. :math:`P = \mathrm{d}W(\lambda,\lambda^{-1/2})/\mathrm{d}\lambda`.
    """
    return _nominal(lam, mu, alpha, -0.5)


def ogden_equibiaxial_nominal(lam, mu: Sequence[float] = OGDEN_MU,
                              alpha: Sequence[float] = OGDEN_ALPHA):
    r"""Equibiaxial nominal stress (MPa), each of the two in-plane directions.

    :math:`P = \sum_k c_k\alpha_k(\lambda^{\alpha_k-1} - \lambda^{-2\alpha_k-1})`,
    i.e. :math:`P = \tfrac12\,\mathrm{d}W(\lambda,\lambda)/\mathrm{d}\lambda`
    (the factor 1/2 because both directions are stretched).
    """
    return _nominal(lam, mu, alpha, -2.0)


def ogden_pure_shear_nominal(lam, mu: Sequence[float] = OGDEN_MU,
                             alpha: Sequence[float] = OGDEN_ALPHA):
    r"""Pure-shear (planar tension) nominal stress (MPa) in the stretch direction.

    :math:`P = \sum_k c_k\alpha_k(\lambda^{\alpha_k-1} - \lambda^{-\alpha_k-1})`,
    i.e. :math:`P = \mathrm{d}W(\lambda,1)/\mathrm{d}\lambda`.
    """
    return _nominal(lam, mu, alpha, -1.0)


def ogden_membrane_tensions(l1, l2, H: float = 1.0, mu: Sequence[float] = OGDEN_MU,
                            alpha: Sequence[float] = OGDEN_ALPHA):
    r"""True (Cauchy) principal tensions (N/mm) of a thin Ogden membrane.

    Thin incompressible membrane of reference thickness ``H`` (mm), in-plane
    principal stretches ``l1``, ``l2``, plane stress with the thickness
    stretch :math:`\lambda_3 = 1/(\lambda_1\lambda_2)` eliminated.  Nominal
    tension per unit *reference* length
    :math:`T_1 = H\,\partial W/\partial\lambda_1` with :math:`W` of
    :func:`ogden_energy`, i.e.

    .. math:: T_1 = H\sum_k c_k\alpha_k\left(\lambda_1^{\alpha_k-1}
        - \lambda_1^{-\alpha_k-1}\lambda_2^{-\alpha_k}\right),

    and the true tension per unit *current* length is
    :math:`t_1 = T_1/\lambda_2` (equivalently :math:`t_1 = \sigma_1 h` with
    :math:`\sigma_1 = \lambda_1\partial W/\partial\lambda_1` and
    :math:`h = H\lambda_3`).  Returns ``(t1, t2)``.
    """
    _, alpha, c = _params(mu, alpha)
    l1 = np.asarray(l1, dtype=float)
    l2 = np.asarray(l2, dtype=float)
    W1 = np.zeros(np.broadcast(l1, l2).shape)
    W2 = np.zeros_like(W1)
    for ck, ak in zip(c, alpha):
        J = (l1 * l2) ** (-ak)
        W1 = W1 + ck * ak * (l1 ** (ak - 1.0) - J / l1)
        W2 = W2 + ck * ak * (l2 ** (ak - 1.0) - J / l2)
    return H * W1 / l2, H * W2 / l1


def neo_hookean_balloon_pressure(lam, mu: float, H: float, R: float):
    r"""Inflation pressure (MPa) of a thin neo-Hookean spherical balloon.

    Reference radius ``R`` (mm), thickness ``H`` (mm), shear modulus ``mu``
    (MPa), uniform stretch ``lam``:

    .. math:: p = \frac{2\mu H}{R}\left(\lambda^{-1} - \lambda^{-7}\right),

    with a pressure maximum (limit point) at :math:`\lambda = 7^{1/6}
    \approx 1.383`.
    """
    lam = np.asarray(lam, dtype=float)
    return 2.0 * mu * H / R * (1.0 / lam - lam ** -7.0)


# ---------------------------------------------------------------------------
# Föppl / Hencky small-deflection membrane
# ---------------------------------------------------------------------------
def _foppl_rhs(eta, y):
    m, mp, _q = y
    return [mp, -3.0 * mp / eta - 1.0 / (8.0 * m * m), eta / m]


def hencky_coefficient(nu: float = 0.5) -> Tuple[float, float]:
    r"""Hencky's coefficients for a clamped, uniformly loaded circular membrane.

    Föppl (moderate rotation, small strain) theory of a flat circular
    membrane of radius :math:`a`, thickness :math:`h`, Young's modulus
    :math:`E`, Poisson ratio :math:`\nu`, under uniform lateral load
    :math:`p`, rim fixed (:math:`u(a)=w(a)=0`).  With
    :math:`N_r = (E h p^2 a^2)^{1/3} n(\xi)`, :math:`\xi = r/a`, the
    equations reduce to

    .. math:: n'' + \frac{3}{\xi}n' + \frac{1}{8n^2} = 0,\quad n'(0)=0,
        \quad (1-\nu)\,n(1) + n'(1) = 0,

    and :math:`w_0 = C(\nu)\,a\,(p a/(E h))^{1/3}` with
    :math:`C = \int_0^1 \xi/(2n)\,\mathrm{d}\xi`.  Solved here by shooting
    (using the scale invariance :math:`n \to c\,n(\xi/s)`, :math:`c^3=s^2`).

    Returns ``(C, n0)`` where ``n0 = n(0)``; Hencky's :math:`b_0 = 4 n_0`
    (centre stress :math:`\sigma_r(0) = \tfrac14 b_0 (E p^2 a^2/h^2)^{1/3}`).
    For :math:`\nu = 0.3`: :math:`C = 0.6534`, :math:`b_0 = 1.7244`
    (Hencky as corrected by Chien; Campbell 1956).  For the incompressible
    membrane :math:`\nu = 1/2`: :math:`C = 0.59488`, :math:`b_0 = 1.8453`.
    (The often quoted 0.662 for :math:`\nu = 0.3` is Timoshenko's approximate
    energy solution, not Hencky's.)
    """
    nu = float(nu)
    e0 = 1e-4
    m2 = -1.0 / 64.0  # series m = 1 + m2 eta^2 + ... for m(0) = 1
    y0 = [1.0 + m2 * e0**2, 2.0 * m2 * e0, e0**2 / 2.0]

    def edge(eta, y):
        return (1.0 - nu) * y[0] + eta * y[1]

    edge.terminal = True
    edge.direction = -1
    sol = solve_ivp(_foppl_rhs, (e0, 1e3), y0, method="DOP853", rtol=1e-12,
                    atol=1e-15, events=edge)
    if sol.status != 1:  # pragma: no cover - cannot happen for 0 <= nu < 1
        raise RuntimeError("Hencky shooting failed")
    eta1 = sol.t_events[0][0]
    q = sol.y_events[0][0][2]
    n0 = eta1 ** (-2.0 / 3.0)
    C = q / (2.0 * n0 * eta1**2)
    return float(C), float(n0)


def hencky_apex(p, a: float = 50.0, h: float = 1.0, E: float | None = None,
                nu: float = 0.5, mu: Sequence[float] = OGDEN_MU):
    r"""Hencky's small-deflection apex :math:`w_0 = C(\nu)\,a\,(p a/(E h))^{1/3}` (mm).

    If ``E`` is not given, the incompressible small-strain modulus
    :math:`E = 3\mu_0`, :math:`\mu_0 = \sum_k\mu_k`, is used (then ``nu``
    should be 0.5).
    """
    if E is None:
        E = 3.0 * float(np.sum(mu))
    C, _ = hencky_coefficient(nu)
    p = np.asarray(p, dtype=float)
    return C * a * np.cbrt(p * a / (E * h))


# ---------------------------------------------------------------------------
# Finite-strain inflation of a clamped circular Ogden membrane
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class InflationSolution:
    """Axisymmetric profile of the inflated clamped membrane.

    Attributes (mm, MPa, N mm): ``pressure`` p, ``apex`` height of the pole
    above the clamped plane, ``pole_stretch`` lambda_0, ``rim_angle`` beta
    at the rim (rad, slope of the meridian w.r.t. the clamped plane, negative
    = going down; below -pi/2 the membrane bulges beyond the rim radius),
    ``volume`` enclosed between membrane and clamped plane, ``energy``
    stored elastic energy U = 2 pi H int W rho drho.  Arrays over the
    reference radius ``rho`` (0..R): deformed radius ``r``, height ``z``
    above the clamped plane (z[0] = apex, z[-1] = 0), meridional stretch
    ``lam1``, hoop stretch ``lam2`` and slope angle ``beta``.
    """

    pressure: float
    apex: float
    pole_stretch: float
    rim_angle: float
    volume: float
    energy: float
    rho: np.ndarray
    r: np.ndarray
    z: np.ndarray
    lam1: np.ndarray
    lam2: np.ndarray
    beta: np.ndarray

    def __getitem__(self, key):  # dict-like access, e.g. sol["apex"]
        return getattr(self, key)


_NAN4 = (math.nan,) * 4


class _Membrane:
    """Ogden membrane derivatives, pure-Python scalars (fast inside the ODE RHS).

    All quantities per unit reference thickness: tau_i = dW/dlambda_i (MPa).
    Stretches are passed as strains e = lambda - 1 and powers evaluated with
    log1p/expm1 so that small strains keep full relative precision.
    """

    def __init__(self, mu, alpha):
        _, self.alpha, self.c = _params(mu, alpha)
        self.terms = tuple((ck * ak, ak, ck) for ck, ak in zip(self.c, self.alpha))

    def derivs(self, e1, e2):
        """Return tau1, tau2, W11, W12 at lambda = 1 + e."""
        if not (e1 > -1.0 and e2 > -1.0):  # trial RK stage outside the domain:
            return _NAN4                    # NaN error norm -> step rejected
        L1 = math.log1p(e1)
        L2 = math.log1p(e2)
        l1 = 1.0 + e1
        l2 = 1.0 + e2
        t1 = t2 = w11 = w12 = 0.0
        for ca, a, _c in self.terms:
            E3 = math.exp(-a * (L1 + L2))  # (l1 l2)^-a
            t1 += ca / l1 * E3 * math.expm1(a * (2.0 * L1 + L2))
            t2 += ca / l2 * E3 * math.expm1(a * (2.0 * L2 + L1))
            w11 += ca * ((a - 1.0) * math.exp((a - 2.0) * L1) + (a + 1.0) * E3 / (l1 * l1))
            w12 += ca * a * E3 / (l1 * l2)
        return t1, t2, w11, w12

    def energy(self, e1, e2):
        if not (e1 > -1.0 and e2 > -1.0):
            return math.nan
        L1 = math.log1p(e1)
        L2 = math.log1p(e2)
        W = 0.0
        for _ca, a, c in self.terms:
            W += c * (math.expm1(a * L1) + math.expm1(a * L2) + math.expm1(-a * (L1 + L2)))
        return W

    def rhs(self, x, y):
        """Scaled membrane equations, see :func:`inflation_from_pole_stretch`."""
        e1, e2, b = y[0], y[1], y[2]
        r_hat = y[4]
        t1, t2, w11, w12 = self.derivs(e1, e2)
        l1 = 1.0 + e1
        l2 = 1.0 + e2
        sb = math.sin(b)
        s2 = 2.0 * math.sin(0.5 * b) ** 2  # 1 - cos(b), without cancellation
        cb = 1.0 - s2
        de2 = ((e1 - e2) - l1 * s2) / x
        de1 = (((t2 - t1) - t2 * s2) / x - w12 * de2) / w11
        db = -(t2 * sb + x * l1 * l2) / (x * t1)
        return [de1, de2, db, l1 * sb, l1 * cb,
                self.energy(e1, e2) * x, -r_hat * r_hat * l1 * sb]



@dataclass(frozen=True)
class IsotropicLayer:
    r"""An isotropic Saint-Venant-Kirchhoff membrane bonded to the Ogden membrane over the
    central disc r0 < ``radius`` (mm): a layer of thickness ``thickness`` (mm), Young's modulus
    ``E`` (MPa) and Poisson's ratio ``nu``, in plane stress. Its energy per unit reference area,
    in the Green strains E_i = (lambda_i^2 - 1)/2 of the principal stretches,

    .. math:: t\,\frac{E}{2(1-\nu^2)}\left(E_1^2 + E_2^2 + 2\nu E_1 E_2\right)

    (``fenform.materials.FibreMembrane`` with E1 = E2 = E, nu12 = nu, G12 = E/(2(1 + nu))).
    Raises ``ValueError`` naming a non-finite or non-positive ``radius``, ``thickness``, ``E``
    or a ``nu`` outside (-1, 1/2]."""

    radius: float
    thickness: float
    E: float
    nu: float = 0.0

    def __post_init__(self):
        for name in ("radius", "thickness", "E"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"layer {name} must be a positive number, got {v!r}")
        if isinstance(self.nu, bool) or not (isinstance(self.nu, (int, float)) and -1.0 < self.nu <= 0.5):
            raise ValueError(f"layer nu must lie in (-1, 0.5], got {self.nu!r}")

    @property
    def moduli(self) -> tuple[float, float]:
        """The plane-stress moduli (Q, Q12) = (E, nu E)/(1 - nu^2), MPa."""
        d = 1.0 - self.nu**2
        return self.E / d, self.nu * self.E / d

    def tensions(self, l1, l2):
        """True principal tensions (N/mm) of the layer alone at stretches ``l1``, ``l2``
        (vectorised): t_1 = t S_1 lambda_1 / lambda_2, S_1 = Q E_1 + Q12 E_2."""
        l1, l2 = np.asarray(l1, dtype=float), np.asarray(l2, dtype=float)
        Q, Q12 = self.moduli
        E1, E2 = 0.5 * (l1 * l1 - 1.0), 0.5 * (l2 * l2 - 1.0)
        return self.thickness * (Q * E1 + Q12 * E2) * l1 / l2, self.thickness * (Q * E2 + Q12 * E1) * l2 / l1


class _LayeredMembrane(_Membrane):
    """The Ogden membrane (per unit reference thickness H) with an ``IsotropicLayer`` bonded to
    it: derivatives per unit H, the layer's scaled by its thickness / H."""

    def __init__(self, mu, alpha, layer: IsotropicLayer, H: float):
        super().__init__(mu, alpha)
        r = layer.thickness / H
        self.Q, self.Q12 = (r * m for m in layer.moduli)

    def derivs(self, e1, e2):
        t1, t2, w11, w12 = super().derivs(e1, e2)
        if t1 != t1:
            return _NAN4
        l1, l2 = 1.0 + e1, 1.0 + e2
        E1, E2 = e1 * (1.0 + 0.5 * e1), e2 * (1.0 + 0.5 * e2)  # (lambda^2 - 1)/2
        S1, S2 = self.Q * E1 + self.Q12 * E2, self.Q * E2 + self.Q12 * E1
        return t1 + S1 * l1, t2 + S2 * l2, w11 + self.Q * l1 * l1 + S1, w12 + self.Q12 * l1 * l2

    def energy(self, e1, e2):
        E1, E2 = e1 * (1.0 + 0.5 * e1), e2 * (1.0 + 0.5 * e2)
        return super().energy(e1, e2) + 0.5 * (self.Q * (E1 * E1 + E2 * E2) + 2.0 * self.Q12 * E1 * E2)


def _jump_across(inner: _Membrane, outer: _Membrane, e1, e2):
    """The meridional strain beyond a material interface: T_1 (nominal, per reference length of the
    circle r0, the same on both sides) continuous at the hoop strain ``e2``; brentq in e1."""
    target = inner.derivs(e1, e2)[0]

    def f(e):
        return outer.derivs(e, e2)[0] - target

    lo, hi = e1, e1
    step = 0.01 + abs(e1)
    for _ in range(200):
        if f(lo) <= 0.0:
            break
        lo = max(lo - step, -0.99)
        step *= 2.0
    for _ in range(200):
        if f(hi) >= 0.0:
            break
        hi += step
        step *= 2.0
    return brentq(f, lo, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps)


_N_STATE = 7


def _rim_event(x, y):
    return y[1]  # hoop strain lambda2 - 1 = 0  <=>  r = rho  (clamped rim)


_rim_event.terminal = True
_rim_event.direction = -1


def _collapse_event(x, y):
    return y[0] + 0.95  # meridional stretch dropping towards 0: no rim found


_collapse_event.terminal = True
_collapse_event.direction = -1


def _pole_series(mem: _Membrane, lam0: float, x: float):
    """State at small x from the series about the pole (see module docs)."""
    e0 = lam0 - 1.0
    t0, _, A, B = mem.derivs(e0, e0)
    b = -lam0**2 / (2.0 * t0)
    a2 = -b * b * (t0 + (3.0 * A - B) * lam0) / (16.0 * A)
    a1 = 3.0 * a2 + 0.5 * lam0 * b * b
    e1 = e0 + a1 * x**2
    e2 = e0 + a2 * x**2
    t1 = mem.derivs(e1, e2)[0]
    # slope from the exact first integral t1 sin(beta) = -x lam2^2 / 2
    beta = math.asin(-x * (1.0 + e2) ** 2 / (2.0 * t1))
    return [e1, e2, beta, 0.5 * lam0 * b * x**2, x * (1.0 + e2),
            0.5 * mem.energy(e0, e0) * x**2, -0.25 * lam0**3 * b * x**4]


def _pole_start(mem: _Membrane, lam0: float, start: float):
    """Start point x0, series state there, and pole length scale X."""
    e0 = lam0 - 1.0
    t0 = mem.derivs(e0, e0)[0]
    X = 2.0 * t0 / lam0**2  # natural length of the pole region in x (= 1/|b|)
    x0 = start * X * min(1.0, math.sqrt(e0))
    return x0, _pole_series(mem, lam0, x0), X


def _integrate_scaled(mem: _Membrane, lam0: float, *, rtol: float = 1e-11,
                      start: float = 1e-3, dense: bool = False, x_end=None):
    """Integrate the scaled pole problem; return (x_rim, y_rim, sol) or raise."""
    lam0 = float(lam0)
    if not lam0 > 1.0:
        raise ValueError("pole stretch must be > 1")
    x0, y0, X = _pole_start(mem, lam0, start)
    if x_end is None:
        events = (_rim_event, _collapse_event)
        span = (x0, 200.0 * X)
    else:
        events = (_collapse_event,)
        span = (x0, float(x_end))
    atol = np.array([1e-15, 1e-15, 1e-300, 1e-300, 1e-300, 1e-300, 1e-300])
    sol = solve_ivp(mem.rhs, span, y0, method="DOP853", rtol=rtol, atol=atol,
                    events=events, dense_output=dense)
    if x_end is not None:
        if sol.status != 0:
            raise RuntimeError(f"integration failed for pole stretch {lam0}: {sol.message}")
        return sol.t[-1], sol.y[:, -1], sol
    if sol.status != 1 or len(sol.t_events[0]) == 0:
        raise RuntimeError(f"no clamped rim (hoop stretch 1) reached for pole stretch {lam0}")
    return sol.t_events[0][0], sol.y_events[0][0], sol


def inflation_pressure(lam0, R: float = 50.0, H: float = 1.0,
                       mu: Sequence[float] = OGDEN_MU,
                       alpha: Sequence[float] = OGDEN_ALPHA):
    """Pressure (MPa) at which the clamped disc has pole stretch ``lam0``.

    Vectorised over ``lam0`` (> 1); ``lam0 == 1`` gives 0.  One ODE solve
    per value, no root finding (see :func:`inflation_from_pole_stretch`).
    """
    mem = _Membrane(mu, alpha)
    lam0 = np.asarray(lam0, dtype=float)
    out = np.empty(lam0.shape)
    for idx, l0 in np.ndenumerate(lam0):
        out[idx] = 0.0 if l0 == 1.0 else _integrate_scaled(mem, l0)[0] * H / R
    return out


def inflation_from_pole_stretch(lam0: float, R: float = 50.0, H: float = 1.0,
                                mu: Sequence[float] = OGDEN_MU,
                                alpha: Sequence[float] = OGDEN_ALPHA, *,
                                n_points: int = 201, rtol: float = 1e-11,
                                start: float = 1e-3) -> InflationSolution:
    r"""Inflated clamped Ogden membrane with prescribed pole stretch (one shot).

    Problem
    -------
    Flat circular disc, reference radius ``R`` (mm) and thickness ``H``
    (mm), incompressible Ogden material (:func:`ogden_energy`), rim
    :math:`\rho = R` clamped (position fixed), inflated by a uniform
    pressure :math:`p` (MPa) acting normal to the *deformed* surface
    (follower / hydrostatic load).

    Equations (Adkins & Rivlin 1952, Yang & Feng 1970)
    --------------------------------------------------
    Reference radius :math:`\rho\in[0,R]`, deformed meridian
    :math:`(r(\rho), z(\rho))`, slope angle :math:`\beta`
    (:math:`r' = \lambda_1\cos\beta`, :math:`z' = \lambda_1\sin\beta`),
    meridional stretch :math:`\lambda_1 = \sqrt{r'^2+z'^2}`, hoop stretch
    :math:`\lambda_2 = r/\rho`, nominal tensions (per unit reference length)
    :math:`T_i = H\,\partial W/\partial\lambda_i = H\tau_i`.  Equilibrium of a
    ring :math:`[\rho,\rho+d\rho]` under the pressure force
    :math:`p\,r(-z', r')\,d\rho\,d\theta`:

    .. math::

        (\rho T_1\cos\beta)' - T_2 - p\,r z' = 0, \qquad
        (\rho T_1\sin\beta)' + p\,r r' = 0,

    i.e. in the tangential / normal directions

    .. math::

        \rho\,T_1' = T_2\cos\beta - T_1, \qquad
        \rho\,T_1\,\beta' = -T_2\sin\beta - p\,\rho\,\lambda_1\lambda_2,
        \qquad \rho\,\lambda_2' = \lambda_1\cos\beta - \lambda_2,

    with :math:`T_1' = H(W_{11}\lambda_1' + W_{12}\lambda_2')` giving a
    first-order system in :math:`(\lambda_1,\lambda_2,\beta)`; the vertical
    equation integrates to the exact first integral
    :math:`\rho T_1\sin\beta = -p r^2/2` (vertical force balance of the cap),
    :math:`z` follows from :math:`z' = \lambda_1\sin\beta`.

    Scaling.  With :math:`x = p\rho/H` (MPa) the equations contain neither
    :math:`p` nor :math:`H` (:math:`\hat r = p r/H`, :math:`\zeta = p z/H`).
    So for a given pole stretch :math:`\lambda_0` one integration from the
    pole, stopped at the first zero of :math:`\lambda_2 - 1` (event), gives
    :math:`x_R`; the clamped disc of radius :math:`R` then carries the
    pressure :math:`p = x_R H/R` and all lengths scale by :math:`R/x_R`.
    This is the shooting method with the rim condition :math:`r(R) = R`
    satisfied exactly by the event, and no root finding in this function.

    Pole.  :math:`\rho = 0` is a regular singular point; the regular
    solution is equibiaxial there.  The integration starts at
    :math:`x_0 = s\,X\min(1,\sqrt{\lambda_0-1})` with
    :math:`X = 2\tau_0/\lambda_0^2`, :math:`s` = ``start`` (1e-3), from the
    series

    .. math::

        \lambda_2 = \lambda_0 + a_2x^2, \quad \lambda_1 = \lambda_0 + a_1x^2,
        \quad \beta = b x + O(x^3), \quad b = -\lambda_0^2/(2\tau_0),

        a_2 = -\frac{b^2\,[\tau_0 + (3A - B)\lambda_0]}{16A},\qquad
        a_1 = 3a_2 + \tfrac12\lambda_0 b^2,

    :math:`\tau_0 = W_1`, :math:`A = W_{11}`, :math:`B = W_{12}` at
    :math:`(\lambda_0,\lambda_0)`; :math:`\beta(x_0)` is taken from the exact
    first integral.  The neglected terms are :math:`O(x_0^4)` (relative
    effect on the apex < 1e-11 with the default ``start``).  The
    integration (DOP853, ``rtol`` 1e-11) uses the strains
    :math:`\lambda_i-1` as unknowns and log1p/expm1 for the material, so
    that small pressures keep full relative accuracy.

    Alongside, :math:`\hat r` (from :math:`r' = \lambda_1\cos\beta`,
    independently of :math:`\lambda_2`), the energy
    :math:`U = 2\pi H\int_0^R W\rho\,d\rho` and the enclosed volume
    :math:`V = -\pi\int_0^R r^2 z'\,d\rho` (valid also when the meridian
    overhangs) are integrated.

    Returns an :class:`InflationSolution`; the profile is sampled at
    ``n_points`` equally spaced reference radii (dense output, pole value
    exact).
    """
    mem = _Membrane(mu, alpha)
    lam0 = float(lam0)
    if lam0 == 1.0:
        return _flat_solution(R, n_points)
    xR, yR, sol = _integrate_scaled(mem, lam0, rtol=rtol, start=start, dense=True)
    s = R / xR  # mm per unit x  (= H/p)
    p = H / s
    zeta_rim = yR[3]
    rho = np.linspace(0.0, R, int(n_points))
    x = rho / s
    x0 = sol.t[0]
    inside = x > x0
    Y = np.empty((_N_STATE, rho.size))
    Y[:, inside] = sol.sol(np.minimum(x[inside], xR))
    for j in np.flatnonzero(~inside):  # 0 <= x <= x0: pole series
        Y[:, j] = _pole_series(mem, lam0, x[j])
    Y[:, -1] = yR
    return InflationSolution(
        pressure=float(p),
        apex=float(-zeta_rim * s),
        pole_stretch=lam0,
        rim_angle=float(yR[2]),
        volume=float(math.pi * yR[6] * s**3),
        energy=float(2.0 * math.pi * H * yR[5] * s**2),
        rho=rho,
        r=Y[4] * s,
        z=(Y[3] - zeta_rim) * s,
        lam1=np.concatenate(([lam0], 1.0 + Y[0, 1:])),
        lam2=np.concatenate(([lam0], 1.0 + Y[1, 1:])),
        beta=Y[2],
    )


def _flat_solution(R, n_points):
    rho = np.linspace(0.0, R, int(n_points))
    one = np.ones_like(rho)
    return InflationSolution(0.0, 0.0, 1.0, 0.0, 0.0, 0.0, rho, rho.copy(),
                             np.zeros_like(rho), one, one.copy(), np.zeros_like(rho))


def _small_strain_guess(q, mem):
    """log(lambda0 - 1) from Hencky (nu = 1/2, E = 3 mu0) for x_target = q."""
    mu0 = sum(c * a * a / 2.0 for c, a in zip(mem.c, mem.alpha))
    n0 = 0.4613276765718191  # hencky_coefficient(0.5)[1]
    return math.log(0.5 * n0 * (q / (3.0 * mu0)) ** (2.0 / 3.0))


def _solve_pole_stretches(pressures, R, H, mu, alpha):
    """Pole stretches and apex heights for an array of pressures.

    Continuation in increasing pressure + brentq in u = log(lambda0 - 1).
    """
    mem = _Membrane(mu, alpha)
    p = np.asarray(pressures, dtype=float)
    if np.any(p < 0) or not np.all(np.isfinite(p)):
        raise ValueError("pressures must be finite and >= 0")
    flat = p.ravel()
    lam0 = np.ones(flat.shape)
    apex = np.zeros(flat.shape)
    cache = {}

    def shot(u):  # (log x_R, apex / R) for lambda0 = 1 + e^u
        if u not in cache:
            xR, yR, _ = _integrate_scaled(mem, 1.0 + math.exp(u))
            cache[u] = (math.log(xR), -yR[3] / xR)
        return cache[u]

    def F(u):
        return shot(u)[0]

    history = []  # (log q, u) of solved points, for continuation
    prev = None  # index of the last solved pressure
    for i in np.argsort(flat, kind="stable"):
        if flat[i] == 0.0:
            continue
        g = math.log(flat[i] * R / H)
        if history and history[-1][0] == g:
            lam0[i] = 1.0 + math.exp(history[-1][1])
            apex[i] = apex[prev]
            continue
        if len(history) >= 2:
            (g1, u1), (g2, u2) = history[-2], history[-1]
            u = u2 + (u2 - u1) / (g2 - g1) * (g - g2)
        elif history:
            u = history[-1][1] + (g - history[-1][0]) / 1.5
        else:
            u = _small_strain_guess(math.exp(g), mem)
        u = min(u, 5.0)  # lambda0 <= 1 + e^5 ~ 150
        lo = history[-1][1] if history else None
        try:
            u = _root_in_u(F, g, u, lo)
        except _LimitPoint as exc:
            x_max, lam_max = exc.args
            raise ValueError(
                f"pressure {flat[i]:.6g} MPa exceeds the limit-point (maximum) "
                f"pressure {x_max * H / R:.8g} MPa (pole stretch {lam_max:.6g}) "
                "of this membrane") from None
        history.append((g, u))
        lam0[i] = 1.0 + math.exp(u)
        apex[i] = shot(u)[1] * R
        prev = i
    return lam0.reshape(p.shape), apex.reshape(p.shape)


class _LimitPoint(Exception):
    """p(lambda0) has a maximum x_max = p_max R / H below the target."""


def _root_in_u(F, g, u, lo):
    """Solve F(u) = g on the first (lowest pole stretch) branch."""
    d = 0.02
    f = F(u) - g
    if f == 0.0:
        return u
    if f > 0.0:  # guess too large: step down (F -> -inf as u -> -inf)
        a = u
        while True:
            b = a - d
            if lo is not None and b < lo:
                b = lo
            fb = F(b) - g
            if fb <= 0.0 or b == lo:
                break
            a, d = b, 2.0 * d
        lo_u, hi_u = b, a
    else:  # step up; watch for a pressure maximum (limit point)
        a, fa = u, f
        while True:
            b = a + d
            if b > 6.0:
                raise ValueError("no solution found (pole stretch > 400)")
            fb = F(b) - g
            if fb >= 0.0:
                break
            if fb < fa:  # passed a maximum of p(lambda0): locate it
                lower = lo if lo is not None else u - 10.0
                res = minimize_scalar(lambda t: -F(t), bounds=(lower, b),
                                      method="bounded", options={"xatol": 1e-10})
                if -res.fun - g < 0.0:
                    raise _LimitPoint(math.exp(-res.fun), 1.0 + math.exp(res.x))
                a, b = lower, res.x
                if F(a) - g > 0.0:  # pragma: no cover - lower is below the root
                    raise RuntimeError("failed to bracket the pole stretch")
                break
            a, fa, d = b, fb, 2.0 * d
        lo_u, hi_u = a, b
    if lo_u == hi_u:
        return lo_u
    return brentq(lambda t: F(t) - g, lo_u, hi_u, xtol=1e-14, rtol=4 * np.finfo(float).eps)


def inflation_solution(p: float, R: float = 50.0, H: float = 1.0,
                       mu: Sequence[float] = OGDEN_MU,
                       alpha: Sequence[float] = OGDEN_ALPHA, *,
                       n_points: int = 201) -> InflationSolution:
    """Inflated clamped Ogden membrane at pressure ``p`` (MPa).

    Finds the pole stretch :math:`\\lambda_0` with brentq such that the
    shooting solution of :func:`inflation_from_pole_stretch` hits the
    clamped rim :math:`r(R) = R` at pressure ``p`` (root finding in
    :math:`\\log(\\lambda_0 - 1)`, where :math:`p \\propto (\\lambda_0-1)^{3/2}`
    at small pressure).  If :math:`p(\\lambda_0)` has a maximum (e.g.
    neo-Hookean), the first (lowest pole stretch) branch is followed and a
    ``ValueError`` is raised above the maximum pressure.

    Returns an :class:`InflationSolution` with ``apex`` (mm),
    ``pole_stretch`` and profile arrays ``rho, r, z, lam1, lam2`` (z from the
    clamped plane).  ``p = 0`` gives the flat disc.
    """
    lam0 = float(_solve_pole_stretches([p], R, H, mu, alpha)[0][0])
    return inflation_from_pole_stretch(lam0, R, H, mu, alpha, n_points=n_points)


def inflation_apex(pressures, R: float = 50.0, H: float = 1.0,
                   mu: Sequence[float] = OGDEN_MU,
                   alpha: Sequence[float] = OGDEN_ALPHA):
    """Apex heights (mm) of the inflated clamped membrane for ``pressures`` (MPa).

    Vectorised (any shape); ``p = 0`` gives 0.  Pressures are processed in
    increasing order with continuation (extrapolated pole stretch as the
    initial guess for the bracket, brentq to ~1e-14 in
    :math:`\\log(\\lambda_0-1)`); relative accuracy of the apex ~1e-10
    (ODE ``rtol`` 1e-11).  See :func:`inflation_from_pole_stretch` for the
    equations.
    """
    return _solve_pole_stretches(pressures, R, H, mu, alpha)[1]


def inflation_rim_residual(lam0: float, p: float, R: float = 50.0, H: float = 1.0,
                           mu: Sequence[float] = OGDEN_MU,
                           alpha: Sequence[float] = OGDEN_ALPHA) -> Tuple[float, float]:
    """Classical shooting residual: integrate from the pole to rho = R at fixed p.

    Returns ``(lambda2(R) - 1, r(R)/R - 1)``, both zero for a solution of
    the clamped problem.  Unlike :func:`inflation_from_pole_stretch` the
    integration runs to the fixed end ``rho = R`` (no rim event), with
    ``r`` integrated from ``r' = lambda1 cos(beta)``; used to cross-check
    the pressure/pole-stretch pairs.
    """
    mem = _Membrane(mu, alpha)
    xR = float(p) * R / H
    _, y, _ = _integrate_scaled(mem, lam0, x_end=xR)
    return float(y[1]), float(y[4] / xR - 1.0)


# ---------------------------------------------------------------------------
# Clamped Ogden membrane pressed onto a rigid sphere (frictionless contact)
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SphereContactSolution:
    """Axisymmetric equilibrium of the clamped membrane pressed onto a sphere.

    Frame of the problem (see :func:`sphere_contact_solution`): clamp in the
    plane z = 0, pressure pushing down, sphere below; mm, N, MPa.

    Scalars: ``pressure`` p, ``sphere_radius`` R_s, ``gap`` (apex of the
    sphere at z = -gap), ``in_contact`` (False: the free inflation does not
    reach the sphere), ``pole_stretch`` lambda_0, ``contact_reference_radius``
    a (reference radius of the contact edge), ``contact_radius`` rho_c (its
    current radial coordinate), ``contact_angle`` theta_c (polar angle of the
    edge on the sphere, from its apex), ``apex_displacement`` (downward
    displacement of the pole, = gap in contact), ``max_deflection`` (-min z,
    reached in the free annulus where the meridian is horizontal) and its
    reference radius ``max_deflection_radius``, ``rim_angle`` (slope angle of
    the meridian at the clamp, > 0 rising outwards), ``rim_tension`` (true
    meridional tension t_1 at the clamp, N/mm), ``contact_force`` (vertical
    force of the sphere on the membrane, N, from the balance of the contact
    cap: p pi rho_c^2 + 2 pi rho_c t_1(a) sin theta_c) and ``residual``
    (lambda_2(R) - 1, z(R)/R, rho(R)/R - 1), the clamp conditions, the last
    with rho integrated from rho' = lambda_1 cos(beta), independently of
    lambda_2.

    Arrays over the reference radius ``r0`` (0..R, equally spaced): current
    radius ``rho`` and height ``z``, stretches ``lam1`` (meridional) and
    ``lam2`` (hoop), slope angle ``beta`` (dz/drho = tan(beta)), true
    tensions ``t1``, ``t2`` (N/mm), ``contact_pressure`` (MPa, 0 outside the
    contact zone r0 > a) and ``gap_profile`` (distance to the sphere's
    surface, mm, 0 in contact), and ``layer`` (the :class:`IsotropicLayer`
    bonded over r0 < b, or None).  :meth:`at` evaluates the profile at any
    reference radii.
    """

    pressure: float
    sphere_radius: float
    gap: float
    in_contact: bool
    pole_stretch: float
    contact_reference_radius: float
    contact_radius: float
    contact_angle: float
    apex_displacement: float
    max_deflection: float
    max_deflection_radius: float
    rim_angle: float
    rim_tension: float
    contact_force: float
    residual: Tuple[float, float, float]
    r0: np.ndarray
    rho: np.ndarray
    z: np.ndarray
    lam1: np.ndarray
    lam2: np.ndarray
    beta: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    contact_pressure: np.ndarray
    gap_profile: np.ndarray
    _shot: object = field(default=None, repr=False, compare=False)
    layer: IsotropicLayer | None = None

    def __getitem__(self, key):  # dict-like access, e.g. sol["contact_radius"]
        return getattr(self, key)

    def at(self, r0) -> dict:
        """The profile at reference radii ``r0`` (array, 0 <= r0 <= R): a dict of arrays
        ``rho``, ``z``, ``lam1``, ``lam2``, ``beta`` (dense output of the ODE solutions)."""
        r0 = np.asarray(r0, dtype=float)
        R = float(self.r0[-1])
        if np.any(r0 < 0.0) or np.any(r0 > R * (1.0 + 1e-12)):
            raise ValueError(f"r0 must lie in [0, {R}]")
        if self._shot is None:  # p = 0: the flat disc
            one = np.ones_like(r0)
            return {"rho": r0.copy(), "z": 0.0 * r0, "lam1": one, "lam2": one.copy(), "beta": 0.0 * r0}
        return self._shot.profile(np.minimum(r0, R))


class _SphereShot:
    """One shot of the sphere-contact problem: integration from the pole, in the scaled
    variables of :func:`inflation_from_pole_stretch`, mirrored (pressure from below, sphere
    above; see :func:`sphere_contact_solution`).

    ``lam0``: pole stretch; ``xa``: scaled reference radius of the contact edge (0: no contact);
    ``Rsh`` = p R_s / H; ``q`` = p / H (1/mm); ``x_end`` = p R / H; ``z_apex``: height of the pole in
    the problem's frame (mm), None: the one that puts the end x_end at z = 0. ``outer``, ``xb``: the
    membrane beyond the scaled reference radius ``xb`` (``mem`` inside it), T_1 continuous across it
    (``_jump_across``); None: ``mem`` everywhere.
    """

    def __init__(self, mem, lam0, xa, Rsh, q, x_end, *, z_apex=0.0, rtol=1e-11, start=1e-3, dense=False,
                 outer=None, xb=math.inf):
        self.mem, self.lam0, self.xa, self.Rsh, self.q, self.x_end = mem, float(lam0), float(xa), Rsh, q, x_end
        self.outer, self.xb = (outer, float(xb)) if outer is not None else (mem, math.inf)
        self.z_apex = z_apex
        e0 = self.lam0 - 1.0
        t0 = mem.derivs(e0, e0)[0]
        X = 2.0 * t0 / self.lam0**2
        if xa > 0.0:
            X = min(X, Rsh / self.lam0)
        self.x0 = start * X * min(1.0, math.sqrt(e0))
        if xa > 0.0 and not xa > self.x0:
            raise ValueError("contact edge too close to the pole")
        atol = np.array([1e-15, 1e-15, 1e-300, 1e-300, 1e-300, 1e-300, 1e-300])
        self.segments = []
        self.failed = False
        if self.xb <= self.x0:  # the pole series would cross the material interface: no shot
            self.failed = True
            return
        y = self.series(self.x0)
        x = self.x0
        # pieces: on the sphere up to xa, free beyond; the inner membrane up to xb, the outer beyond
        cuts = sorted({c for c in (xa, self.xb) if x < c < x_end} | {x_end})
        for x_hi in cuts:
            if x_hi <= x:
                continue
            m = mem if x < self.xb else self.outer
            rhs = (lambda xx, yy, m=m: self._rhs_contact(xx, yy, m)) if x < xa else m.rhs
            sol = solve_ivp(rhs, (x, x_hi), y, method="DOP853", rtol=rtol, atol=atol,
                            events=(_collapse_event,), dense_output=dense)
            if sol.status != 0:
                self.failed = True
                return
            self.segments.append((x, x_hi, sol.sol))
            x, y = x_hi, sol.y[:, -1].copy()
            if x == self.xb and x < x_end:  # across the material interface: T_1 continuous, lambda_1 jumps
                try:
                    y[0] = _jump_across(mem, self.outer, y[0], y[1])
                except ValueError:
                    self.failed = True
                    return
        self.y_end = y
        if self.z_apex is None:
            self.z_apex = y[3] / q

    def z_of_zeta(self, zeta):
        """Height z (mm, problem's frame: pressure pushing down) of the mirrored scaled height zeta."""
        return self.z_apex - zeta / self.q

    def series(self, x):
        """State at small x: the pole series of :func:`_pole_series` (free), or the same form with
        the sphere's curvature, beta' = lam0 / Rsh, and beta from the sphere: Rsh sin(beta) = x lam2."""
        if self.xa <= 0.0:
            return _pole_series(self.mem, self.lam0, x)
        lam0 = self.lam0
        e0 = lam0 - 1.0
        t0, _, A, B = self.mem.derivs(e0, e0)
        b = lam0 / self.Rsh
        a2 = -b * b * (t0 + (3.0 * A - B) * lam0) / (16.0 * A)
        a1 = 3.0 * a2 + 0.5 * lam0 * b * b
        e1 = e0 + a1 * x**2
        e2 = e0 + a2 * x**2
        th = math.asin(x * (1.0 + e2) / self.Rsh)
        return [e1, e2, th, 2.0 * self.Rsh * math.sin(0.5 * th) ** 2, x * (1.0 + e2),
                0.5 * self.mem.energy(e0, e0) * x**2, -0.25 * lam0**3 * b * x**4]

    def _rhs_contact(self, x, y, mem):
        """Tangential equilibrium and kinematics on the sphere: the free equations of
        ``_Membrane.rhs`` with the normal equation replaced by beta' = lam1 / Rsh."""
        e1, e2, b = y[0], y[1], y[2]
        t1, t2, w11, w12 = mem.derivs(e1, e2)
        if t1 != t1:
            return [math.nan] * _N_STATE
        l1 = 1.0 + e1
        sb = math.sin(b)
        s2 = 2.0 * math.sin(0.5 * b) ** 2
        de2 = ((e1 - e2) - l1 * s2) / x
        de1 = (((t2 - t1) - t2 * s2) / x - w12 * de2) / w11
        return [de1, de2, l1 / self.Rsh, l1 * sb, l1 * (1.0 - s2),
                mem.energy(e1, e2) * x, -y[4] * y[4] * l1 * sb]

    def state(self, x):
        """Scaled state (7, n) at scaled radii x (dense output; pole series below x0)."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        Y = np.empty((_N_STATE, x.size))
        for j, xj in enumerate(x):
            if xj <= self.x0:
                Y[:, j] = self.series(xj) if xj > 0.0 else [self.lam0 - 1.0, self.lam0 - 1.0] + [0.0] * 5
                continue
            for lo, hi, sol in self.segments:
                if xj <= hi:
                    Y[:, j] = sol(min(max(xj, lo), hi))
                    break
            else:
                Y[:, j] = self.segments[-1][2](self.segments[-1][1])
        return Y

    def profile(self, r0):
        """Physical profile (unmirrored, z from the frame of sphere_contact_solution) at r0 (mm)."""
        r0 = np.asarray(r0, dtype=float)
        Y = self.state(r0.ravel() * self.q)
        z = self.z_of_zeta(Y[3])
        out = {"rho": Y[4] / self.q, "z": z, "lam1": 1.0 + Y[0], "lam2": 1.0 + Y[1], "beta": -Y[2]}
        out["lam1"][r0.ravel() == 0.0] = self.lam0
        out["lam2"][r0.ravel() == 0.0] = self.lam0
        return {k: v.reshape(r0.shape) for k, v in out.items()}


def _sphere_inner(shoot, xa, Rsh, q, xR, u_guess):
    """Pole stretch lambda0 = 1 + e^u with lambda2(R) = 1 for the contact edge xa: brentq in u,
    bracketed by stepping from ``u_guess``; ``shoot``: a ``_SphereShot`` with its membranes bound.
    Returns u, or None if no bracket is found."""
    def F(u):
        s = shoot(1.0 + math.exp(u), xa, Rsh, q, xR)
        return -1.0 if s.failed else s.y_end[1]

    d = 0.05
    a, fa = u_guess, F(u_guess)
    if fa == 0.0:
        return a
    step = d if fa < 0.0 else -d
    for _ in range(60):
        b = a + step
        if b > 4.0 or b < -40.0:
            return None
        fb = F(b)
        if (fb >= 0.0) != (fa >= 0.0):
            lo, hi = (a, b) if a < b else (b, a)
            return brentq(F, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps)
        a, fa, step = b, fb, 2.0 * step
    return None


def sphere_contact_solution(p: float, R: float = 50.0, H: float = 1.0, sphere_radius: float = 60.0,
                            gap: float = 1.0, mu: Sequence[float] = OGDEN_MU,
                            alpha: Sequence[float] = OGDEN_ALPHA, *, layer: IsotropicLayer | None = None,
                            n_points: int = 201, n_scan: int = 24) -> SphereContactSolution:
    r"""Clamped Ogden membrane pressed by a follower pressure onto a rigid sphere, frictionless.

    Problem
    -------
    Flat circular disc, reference radius ``R`` (mm), thickness ``H`` (mm),
    incompressible Ogden membrane (:func:`ogden_energy`, Abaqus convention,
    ``mu`` in MPa, ``alpha``), lying in the plane z = 0 with its rim
    clamped (rho(R) = R, z(R) = 0).  A rigid sphere of radius
    ``sphere_radius`` R_s (mm) has its apex ``gap`` (mm) below the disc's
    centre (centre at z = -gap - R_s).  A uniform pressure ``p`` (MPa)
    acting along the current normal pushes the membrane down onto the
    sphere; the contact is frictionless and exact (no penetration).  The
    returned :class:`SphereContactSolution` is the axisymmetric
    equilibrium, with a contact zone that is a disc r0 <= a about the pole.

    Equations
    ---------
    In terms of the reference radius r0 and, as in
    :func:`inflation_from_pole_stretch`, the scaled radius x = p r0 / H, the
    meridional and hoop stretches lambda_1, lambda_2 = rho/r0, the slope
    angle beta and the nominal tensions T_i = H dW/dlambda_i
    (true tensions t_1 = T_1/lambda_2, t_2 = T_2/lambda_1):

    * kinematics: rho' = lambda_1 cos(beta), z' = lambda_1 sin(beta),
      r0 lambda_2' = lambda_1 cos(beta) - lambda_2;
    * tangential equilibrium (everywhere; frictionless), d(rho t_1)/ds -
      t_2 d(rho)/ds = 0, i.e. r0 T_1' = T_2 cos(beta) - T_1;
    * free annulus a < r0 < R: normal equilibrium kappa_1 t_1 + kappa_2 t_2 = p
      with kappa_1 = d(beta)/ds, kappa_2 = sin(beta)/rho, i.e.
      r0 T_1 beta' = p r0 lambda_1 lambda_2 - T_2 sin(beta) (integrated as
      the equations of :func:`inflation_from_pole_stretch`, mirrored
      z -> -z: pressure from below, sphere above);
    * contact zone 0 <= r0 <= a: the meridian lies on the sphere,
      beta = -theta, rho = R_s sin(theta), theta' = lambda_1 / R_s (theta:
      polar angle on the sphere from its apex); the normal equation then
      gives the contact pressure (per unit current area)
      p_c = p + (t_1 + t_2) / R_s  (>= 0: the sphere is convex towards
      the membrane, so the tensions press the membrane onto it, in
      addition to p; kappa_1 = kappa_2 = -1/R_s, p - p_c on the right);
    * at the contact edge r0 = a: position and tangent continuous (no
      concentrated force), hence T_1 and the stretches continuous; the
      contact pressure jumps from p + (t_1 + t_2)/R_s to 0 and the
      meridional curvature jumps.

    The pole is a regular singular point: the integration starts from the
    series of :func:`inflation_from_pole_stretch` with the sphere's
    curvature, beta'(0) = -lambda_0 / R_s, in place of the free pole's.
    Unknowns: the pole stretch lambda_0 and the edge a; conditions at the
    clamp: lambda_2(R) = 1 and z(R) = 0 (the pole on the apex, z(0) =
    -gap).  Solved by shooting (DOP853, rtol 1e-11): for each a, brentq in
    log(lambda_0 - 1) for lambda_2(R) = 1; a scan of a over ``n_scan``
    equal intervals of (0, R) for a sign change of z(R) (z(R) > 0 for a
    too small contact zone), below the first scan point by halving a,
    then brentq in a (xtol 1e-12 R).  The profile is sampled at
    ``n_points`` equally spaced reference radii.  If the free
    inflation at ``p`` (:func:`inflation_solution`) does not reach the apex
    (apex deflection <= gap) there is no contact and that solution is
    returned (``in_contact`` False, a = rho_c = 0).

    With ``layer`` (an :class:`IsotropicLayer`, radius b < R) the membrane
    inside r0 < b is the Ogden membrane and the layer bonded to it: their
    nominal tensions add (T_i = H dW/dlambda_i + T_i of the layer).  At
    r0 = b position, tangent and T_1 are continuous (the circle r0 = b has
    the same reference length on both sides), lambda_2 is continuous and
    lambda_1 jumps to the outer membrane's value of that T_1.  The profile's
    arrays take the inner values at r0 = b.  The pole stretch of the free
    inflation is then found by the same shooting, with no contact zone.
    This is the tied double-diaphragm stack (diaphragms of total thickness
    H) with an isotropic preform of radius b (``fenform.forming``).

    Assumptions: axisymmetry, membrane (no bending), a single contact disc
    about the pole, theta_c < pi/2; these are checked on the sampled
    profile (contact pressure >= 0 in the contact zone, distance to the
    sphere >= 0 over the free annulus).  Units: mm, N, MPa (tensions N/mm).

    Raises ``ValueError`` naming the argument for a non-finite or
    out-of-range ``p`` (>= 0), ``R``, ``H``, ``sphere_radius`` (> 0),
    ``gap`` (>= 0), ``n_points`` (>= 2) or ``n_scan`` (>= 2), a ``layer`` that is not an
    :class:`IsotropicLayer` or reaches the clamp (radius >= R), or bad Ogden parameters (or, from
    :func:`inflation_solution`, a pressure above the free membrane's limit
    point); ``RuntimeError`` if no equilibrium with the assumed contact zone
    is found (with a layer: nor the layered membrane's free inflation, e.g.
    for a layer so stiff that the pole's series reaches past its edge), or
    if the one found violates the contact conditions.
    """
    vals = {"p": p, "R": R, "H": H, "sphere_radius": sphere_radius, "gap": gap}
    for name, v in vals.items():
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {vals[name]!r}") from None
        if not math.isfinite(v) or v < 0.0 or (v == 0.0 and name in ("R", "H", "sphere_radius")):
            rng = ">= 0" if name in ("p", "gap") else "> 0"
            raise ValueError(f"{name} must be finite and {rng}, got {vals[name]!r}")
        vals[name] = v
    p, R, H, Rs, gap = (vals[k] for k in ("p", "R", "H", "sphere_radius", "gap"))
    if int(n_points) < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points!r}")
    if int(n_scan) < 2:
        raise ValueError(f"n_scan must be >= 2, got {n_scan!r}")
    if layer is not None and not isinstance(layer, IsotropicLayer):
        raise ValueError(f"layer must be an IsotropicLayer or None, got {layer!r}")
    if layer is not None and not layer.radius < R:
        raise ValueError(f"layer radius {layer.radius} mm must be below R = {R} mm (the layer would reach the clamp)")
    outer = _Membrane(mu, alpha)
    mem = outer if layer is None else _LayeredMembrane(mu, alpha, layer, H)
    if p == 0.0:  # the flat disc (touching the apex without force if gap = 0)
        return _sphere_result(None, mu, alpha, 0.0, R, H, Rs, gap, n_points, layer)
    q = p / H
    xR, Rsh = q * R, q * Rs

    def shoot(*args, **kwargs):
        return _SphereShot(mem, *args, outer=None if layer is None else outer,
                           xb=math.inf if layer is None else q * layer.radius, **kwargs)

    lam_free = float(_solve_pole_stretches([p], R, H, mu, alpha)[0][0])  # (with a layer: a first guess)
    if layer is not None:  # the free inflation of the layered membrane: lambda_2(R) = 1 without contact
        u_free = _sphere_inner(shoot, 0.0, Rsh, q, xR, math.log(lam_free - 1.0))
        if u_free is None:
            raise RuntimeError(f"no free inflation of the layered membrane found at p = {p} MPa")
        lam_free = 1.0 + math.exp(u_free)
    free = shoot(lam_free, 0.0, Rsh, q, xR, z_apex=None, dense=True)
    if free.failed:
        raise RuntimeError(f"the free inflation at p = {p} MPa could not be integrated to the clamp")
    if -free.y_end[3] / q <= gap:  # the free inflation's apex deflection does not reach the sphere
        return _sphere_result(free, mu, alpha, p, R, H, Rs, gap, n_points, layer)

    def G(a, u_guess):
        """(z(R) in mm, u) with lambda_2(R) = 1 at the contact edge a; None if not found."""
        u = _sphere_inner(shoot, q * a, Rsh, q, xR, u_guess)
        if u is None:
            return None, None
        s = shoot(1.0 + math.exp(u), q * a, Rsh, q, xR)
        return (None, None) if s.failed else (-gap - s.y_end[3] / q, u)

    # z(R) > 0 for a small contact edge (the free inflation goes below the apex), < 0 for a large one
    u = math.log(lam_free - 1.0)
    a_prev, g_prev, u_prev = None, None, None
    bracket = None
    for a in R * np.linspace(0.0, 1.0, int(n_scan) + 1)[1:-1]:
        g, u_new = G(a, u)
        if g is None:
            break
        if g <= 0.0:
            if g_prev is not None:
                bracket = (a_prev, a, u_prev)
            break
        a_prev, g_prev, u_prev, u = a, g, u_new, u_new
    if bracket is None and g_prev is None and g is not None:  # small contact: halve the first edge
        a_hi, u_hi = a, u_new
        for _ in range(60):
            a = 0.5 * a_hi
            if q * a <= 2.0 * shoot(lam_free, 0.0, Rsh, q, 0.0).x0:  # the pole series' range
                break
            g, u_new = G(a, u_hi)
            if g is None:
                break
            if g > 0.0:
                bracket = (a, a_hi, u_new)
                break
            a_hi, u_hi = a, u_new
    if bracket is None:
        raise RuntimeError(f"no equilibrium on the sphere found for p = {p} MPa, sphere_radius = {Rs} mm, "
                           f"gap = {gap} mm: no contact edge with z(R) = 0 in (0, R)")
    cache = {}

    def g_of_a(a):
        g, u_a = G(a, cache.get("u", bracket[2]))
        if g is None:
            raise RuntimeError(f"shooting failed at contact edge a = {a} mm (p = {p} MPa)")
        cache["u"] = u_a
        return g

    a = brentq(g_of_a, bracket[0], bracket[1], xtol=1e-12 * R, rtol=4 * np.finfo(float).eps)
    u = _sphere_inner(shoot, q * a, Rsh, q, xR, cache.get("u", bracket[2]))
    shot = shoot(1.0 + math.exp(u), q * a, Rsh, q, xR, z_apex=-gap, dense=True)
    if shot.failed:  # pragma: no cover - the same shot succeeded inside brentq
        raise RuntimeError("final shot failed")
    return _sphere_result(shot, mu, alpha, p, R, H, Rs, gap, n_points, layer)


def _sphere_result(shot, mu, alpha, p, R, H, Rs, gap, n_points, layer=None):
    """Sample a converged shot into a SphereContactSolution and check the contact conditions."""

    def tensions(l1, l2, r0):  # the true tensions: Ogden, plus the layer's inside r0 <= b
        t1, t2 = ogden_membrane_tensions(l1, l2, H, mu, alpha)
        if layer is not None:
            s1, s2 = layer.tensions(l1, l2)
            inside = np.asarray(r0) <= layer.radius
            t1, t2 = np.where(inside, t1 + s1, t1), np.where(inside, t2 + s2, t2)
        return t1, t2

    r0 = np.linspace(0.0, R, int(n_points))
    if shot is None:  # p = 0: the flat disc
        zero = np.zeros_like(r0)
        return SphereContactSolution(0.0, Rs, gap, False, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                     (0.0, 0.0, 0.0), r0, r0.copy(), zero, zero + 1.0, zero + 1.0, zero.copy(),
                                     zero.copy(), zero.copy(), zero.copy(), zero + gap, None, layer)
    prof = shot.profile(r0)
    rho, z, l1, l2, beta = (prof[k] for k in ("rho", "z", "lam1", "lam2", "beta"))
    t1, t2 = tensions(l1, l2, r0)
    zc = -gap - Rs
    dist = np.hypot(rho, z - zc) - Rs
    q = shot.q
    a = shot.xa / q
    in_contact = a > 0.0
    inside = r0 <= a
    pc = np.where(inside, p + (t1 + t2) / Rs, 0.0)
    yR = shot.y_end
    # horizontal meridian in the free annulus (mirrored slope angle changes sign): the lowest point
    lo_x = shot.xa if in_contact else shot.x0
    if in_contact:
        sol = shot.segments[-1][2]
        xm = brentq(lambda x: sol(x)[2], lo_x, shot.x_end, xtol=1e-14)
    else:
        xm = 0.0
    zm = float(shot.profile(np.array([xm / q]))["z"][0])
    edge = shot.profile(np.array([a]))
    rho_c = float(edge["rho"][0])
    theta_c = float(-edge["beta"][0]) if in_contact else 0.0
    t1_edge = float(tensions(edge["lam1"], edge["lam2"], [a])[0][0])
    t1_rim = float(ogden_membrane_tensions(1.0 + yR[0], 1.0 + yR[1], H, mu, alpha)[0])
    contact_force = math.pi * p * rho_c**2 + 2.0 * math.pi * rho_c * t1_edge * math.sin(theta_c) if in_contact \
        else 0.0
    residual = (float(yR[1]), float(shot.z_of_zeta(yR[3]) / R), float(yR[4] / shot.x_end - 1.0))
    if in_contact:
        tol = 1e-9 * Rs
        if np.any(pc[inside] < 0.0):
            raise RuntimeError("equilibrium found with a negative contact pressure: the contact zone is not "
                               "a disc about the pole")
        if np.any(dist[~inside] < -tol) or not theta_c < 0.5 * math.pi:
            raise RuntimeError("equilibrium found with the free annulus penetrating the sphere (or wrapping "
                               "beyond its equator): the contact zone is not a single disc about the pole")
    return SphereContactSolution(
        pressure=float(p), sphere_radius=float(Rs), gap=float(gap), in_contact=bool(in_contact),
        pole_stretch=shot.lam0, contact_reference_radius=float(a), contact_radius=rho_c,
        contact_angle=theta_c, apex_displacement=float(-z[0]), max_deflection=float(-zm),
        max_deflection_radius=float(xm / q), rim_angle=float(-yR[2]), rim_tension=t1_rim,
        contact_force=float(contact_force), residual=residual, r0=r0, rho=rho, z=z, lam1=l1, lam2=l2,
        beta=beta, t1=t1, t2=t2, contact_pressure=pc, gap_profile=dist, _shot=shot, layer=layer)
