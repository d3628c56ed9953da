"""Membrane materials as UFL energy densities per unit *reference* area.

Each material is a small validated dataclass with an ``energy(sheet)`` method
returning a UFL expression W(C) (N/mm, i.e. energy per mm^2 of reference
surface); energies of different physics simply add, and the residual and
tangent follow from ``ufl.derivative``. Parameters become
``dolfinx.fem.Constant`` objects, kept in ``material.constants`` (name ->
Constant) after ``energy`` is called, so a parameter study changes
``material.constants["thickness"].value`` without recompiling forms.

Units: mm, N, MPa.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import dolfinx.fem
import numpy as np
import ufl
from petsc4py import PETSc


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


def _constant(mesh, value: float):
    return dolfinx.fem.Constant(mesh, PETSc.ScalarType(value))


# --------------------------------------------------------------------------------------
# Incompressible Ogden membrane
# --------------------------------------------------------------------------------------

#: Switch to the Taylor series of the principal-stretch sum below this value of
#: x = 1 - det C / (tr C / 2)^2 (x = 0 at equal principal stretches).
_SERIES_SWITCH = 1e-3
#: Terms kept in the series; the truncation error is ~ x^K < 1e-24 below the switch
#: (4 terms left errors of 1e-9 in the stress for negative exponents).
_SERIES_TERMS = 8


def _binom(p: float, k: int) -> float:
    """Generalised binomial coefficient p choose k."""
    out = 1.0
    for j in range(k):
        out *= (p - j) / (j + 1)
    return out


def _pow(y, p: float):
    """y**p for y > 0 as exp(p ln y): its derivatives reuse the same exponential,
    which makes the generated tangent kernel several times cheaper than pow()."""
    return ufl.exp(p * ufl.ln(y))


def principal_stretch_power_sum(C, p: float):
    """lambda1^(2p) + lambda2^(2p) for the 2x2 right Cauchy-Green tensor C.

    With m = tr C / 2 and x = 1 - det C / m^2 in [0, 1), the eigenvalues of C
    are m (1 +- sqrt(x)), so the sum is m^p [(1 + sqrt x)^p + (1 - sqrt x)^p],
    an even function of sqrt(x): a power series in x,

        2 m^p sum_k binom(p, 2k) x^k,

    which is smooth at equal stretches (x = 0, e.g. C = I) where the closed
    form has a singular derivative. The series is used for x < 1e-3, the
    closed form above; value, first and second derivatives agree across the
    switch to ~1e-10 (the closed form's own round-off there; tested).
    """
    m = 0.5 * ufl.tr(C)
    x = 1.0 - ufl.det(C) / m**2
    # Horner's form. Written with x**k, the generated kernel differentiated each power
    # separately, and it evaluates both branches of the conditional: the whole Ogden tangent
    # took 4x as long (134 against 33 ms for 18 k cells, measured)
    coeffs = [2.0 * _binom(p, 2 * k) for k in range(_SERIES_TERMS)]
    series = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        series = c + x * series
    s = ufl.sqrt(ufl.max_value(x, _SERIES_SWITCH))  # never sqrt of <= 0, also off-branch
    closed = _pow(1.0 + s, p) + _pow(1.0 - s, p)
    return _pow(m, p) * ufl.conditional(ufl.lt(x, _SERIES_SWITCH), series, closed)


@dataclass
class Ogden:
    """Incompressible N-term Ogden membrane, Abaqus convention.

        W = H sum_i 2 mu_i / alpha_i^2 (l1^a_i + l2^a_i + l3^a_i - 3),  l3 = 1/(l1 l2)

    per unit reference area (H: reference thickness, mm; mu_i: MPa). The
    initial shear modulus is mu0 = sum mu_i. Plane stress through the
    thickness is exact for a membrane: l3 is eliminated by incompressibility.
    Defaults: the diaphragm of Sun et al., Compos. Sci. Technol. 216 (2021)
    109060, Table 2, with H = 1 mm (not given in the paper).
    """

    mu: tuple[float, ...] = (0.150904, 0.000813392)
    alpha: tuple[float, ...] = (3.0918, 0.81451)
    thickness: float = 1.0
    relaxed: bool = False  #: tension-field relaxation (wrinkling without bending), see ``energy_of_C``

    def __post_init__(self):
        self.mu = tuple(float(m) for m in np.atleast_1d(self.mu))
        self.alpha = tuple(float(a) for a in np.atleast_1d(self.alpha))
        if len(self.mu) != len(self.alpha):
            raise ValueError(f"mu and alpha must have the same length, got {len(self.mu)} and {len(self.alpha)}")
        if len(self.mu) == 0:
            raise ValueError("mu must have at least one term")
        for i, a in enumerate(self.alpha):
            if not math.isfinite(a) or a == 0.0:
                raise ValueError(f"alpha[{i}] must be finite and non-zero, got {a!r}")
        for i, (m, a) in enumerate(zip(self.mu, self.alpha)):
            if not math.isfinite(m) or m * a <= 0:
                raise ValueError(f"mu[{i}] * alpha[{i}] must be positive (stable material), got mu={m!r}, alpha={a!r}")
        if sum(self.mu) <= 0:
            raise ValueError(f"the initial shear modulus sum(mu) must be positive, got {sum(self.mu)!r}")
        _positive("thickness", self.thickness)

    @classmethod
    def neo_hookean(cls, mu: float, thickness: float = 1.0) -> "Ogden":
        """The incompressible neo-Hookean membrane W = H mu/2 (I1 - 3): one term, alpha = 2."""
        return cls(mu=(mu,), alpha=(2.0,), thickness=thickness)

    @property
    def mu0(self) -> float:
        return sum(self.mu)

    def energy_of_C(self, C, H=None, mu=None):
        """W(C) per reference area for a 2x2 C (UFL); H, mu may be Constants.

        ``relaxed``: the tension-field (Pipkin) relaxation of W, the energy of a
        membrane that wrinkles instead of carrying compression. With l1 <= l2
        the eigenvalues of C (squared principal stretches) and J = det C:

        * taut, l1^2 l2 >= 1 (J^2 >= l2): W itself;
        * wrinkled, l1 < l2^(-1/2) and l2 >= 1: the uniaxial tension field along
          the larger stretch, W_u(l2) = H sum 2 mu/alpha^2 (l2^(alpha/2) + 2 l2^(-alpha/4) - 3)
          (the across stretch relaxes to its natural value l2^(-1/4));
        * slack, l1 < l2^(-1/2) and l2 < 1 (no stretch above 1): 0.

        W and its stress are continuous across the wrinkling boundary (there the
        taut membrane's smaller principal stress is zero), the relaxed energy is
        rank-one convex, so the tangent has no negative (compressive) geometric
        stiffness: the static problem of a membrane without bending stays well
        posed where it would wrinkle.
        """
        H = self.thickness if H is None else H
        mu = self.mu if mu is None else mu
        detC = ufl.det(C)
        W = 0
        for m, a in zip(mu, self.alpha):
            W += 2.0 * m / a**2 * (principal_stretch_power_sum(C, a / 2.0) + _pow(detC, -a / 2.0) - 3.0)
        if not self.relaxed:
            return H * W
        half = 0.5 * ufl.tr(C)
        l2 = half + ufl.sqrt(ufl.max_value(half**2 - detC, 1e-30))  # only used away from l1 = l2
        Wu = 0
        for m, a in zip(mu, self.alpha):
            Wu += 2.0 * m / a**2 * (_pow(l2, a / 2.0) + 2.0 * _pow(l2, -a / 4.0) - 3.0)
        l2c = half + ufl.sqrt(ufl.max_value(half**2 - detC, 0.0))  # exact for the branch test (1 at C = I)
        relaxed = ufl.conditional(ufl.ge(detC**2, l2c), W, ufl.conditional(ufl.ge(l2c, 1.0), Wu, 0.0 * W))
        return H * relaxed

    def energy(self, sheet, u=None):
        """The energy density (per reference area) of ``sheet`` at its displacement (or ``u``)."""
        mesh = sheet.mesh
        H = _constant(mesh, self.thickness)
        mu = [_constant(mesh, m) for m in self.mu]
        self.constants = {"thickness": H, **{f"mu{i + 1}": m for i, m in enumerate(mu)}}
        return self.energy_of_C(sheet.C(u), H, mu)


# --------------------------------------------------------------------------------------
# Orthotropic fibre-frame membrane (UD prepreg)
# --------------------------------------------------------------------------------------


@dataclass
class FibreMembrane:
    """Orthotropic Saint-Venant-Kirchhoff membrane written in the fibre frame.

    With E = (C - I)/2, E11 = a0.E.a0, E22 = b0.E.b0, E12 = a0.E.b0,

        W = t/2 (Q11 E11^2 + 2 Q12 E11 E22 + Q22 E22^2 + 4 Q66 E12^2),

    Q11 = E1/(1 - n12 n21), Q22 = E2/(1 - n12 n21), Q12 = n12 E2/(1 - n12 n21),
    Q66 = G12, n21 = n12 E2/E1 (plane stress). The frame follows the material
    fibres (current fibre a = F a0/|F a0|), the UFL counterpart of the
    hypoelastic fibre-frame VUMAT of Sun et al. (2021), Table 1:
    E1 = 149, E2 = 10, G12 = 5 MPa, t = 0.25 mm, nu12 = 0 (not given).
    """

    E1: float = 149.0
    E2: float = 10.0
    G12: float = 5.0
    nu12: float = 0.0
    thickness: float = 0.25
    #: stiffness ratio r in compression along and across the fibres: Q11 E11^2 -> r Q11 E11^2 for
    #: E11 < 0 (likewise E22). 1: the symmetric SVK law; r << 1: fibres and matrix that buckle
    #: (micro-wrinkle) instead of carrying compression (docs/design.md, section 3.4).
    compression_factor: float = 1.0
    #: the fibre stress s_c (MPa) at which fibres in compression yield, or None. With it the
    #: fibres are stiff (Q11) in compression down to E11 = -e_c, e_c = s_c / Q11, and beyond it
    #: their stress is -s_c + r Q11 (E11 + e_c), r = ``compression_factor`` (C1; without it r
    #: applies from E11 = 0). A fibre stress under -G12 is Rosen's micro-buckling (kink band)
    #: limit, where the tangent of a membrane without fibre bending loses ellipticity: s_c below
    #: G12 and a small r keep a compressed fibre membrane elliptic (docs/design.md, section 12).
    compression_limit: float | None = None

    def __post_init__(self):
        for name in ("E1", "E2", "G12", "thickness"):
            _positive(name, getattr(self, name))
        if not (math.isfinite(self.compression_factor) and 0 < self.compression_factor <= 1):
            raise ValueError(f"compression_factor must be in (0, 1], got {self.compression_factor!r}")
        if self.compression_limit is not None:
            _positive("compression_limit", self.compression_limit)

        if not (math.isfinite(self.nu12) and self.nu12**2 * self.E2 / self.E1 < 1.0):
            raise ValueError(f"nu12 must satisfy nu12^2 E2/E1 < 1 (positive definite), got {self.nu12!r}")

    def stiffness(self) -> tuple[float, float, float, float]:
        """(Q11, Q12, Q22, Q66) in MPa."""
        nu21 = self.nu12 * self.E2 / self.E1
        d = 1.0 - self.nu12 * nu21
        return self.E1 / d, self.nu12 * self.E2 / d, self.E2 / d, self.G12

    def energy_of_E(self, E, a0, b0, t=None, Q=None):
        t = self.thickness if t is None else t
        Q11, Q12, Q22, Q66 = self.stiffness() if Q is None else Q
        E11 = ufl.dot(a0, E * a0)
        E22 = ufl.dot(b0, E * b0)
        E12 = ufl.dot(a0, E * b0)
        r = self.compression_factor
        if r == 1.0 and self.compression_limit is None:
            return 0.5 * t * (Q11 * E11**2 + 2 * Q12 * E11 * E22 + Q22 * E22**2 + 4 * Q66 * E12**2)
        s22 = ufl.conditional(ufl.lt(E22, 0.0), r, 1.0)
        if self.compression_limit is None:
            fibre = ufl.conditional(ufl.lt(E11, 0.0), r, 1.0) * Q11 * E11**2
        else:  # Q11 down to -e_c, then the stress -s_c + r Q11 (E11 + e_c)
            ec = self.compression_limit / Q11
            d = E11 + ec
            fibre = ufl.conditional(ufl.lt(d, 0.0), Q11 * ec**2 + 2 * self.compression_limit * (-d) + r * Q11 * d**2,
                                    Q11 * E11**2)
        return 0.5 * t * (fibre + 2 * Q12 * E11 * E22 + s22 * Q22 * E22**2 + 4 * Q66 * E12**2)

    def energy(self, sheet, u=None):
        """The energy density (per reference area) of ``sheet`` at its displacement (or ``u``)."""
        mesh = sheet.mesh
        t = _constant(mesh, self.thickness)
        Q = [_constant(mesh, q) for q in self.stiffness()]
        self.constants = {"thickness": t, "Q11": Q[0], "Q12": Q[1], "Q22": Q[2], "Q66": Q[3]}
        return self.energy_of_E(sheet.E(u), sheet.a0, sheet.b0, t, Q)


# --------------------------------------------------------------------------------------
# Ideal fibre-reinforced Newtonian fluid (viscous UD thermoplastic ply)
# --------------------------------------------------------------------------------------

@dataclass
class ViscousFibreFluid:
    """Ply membrane of the ideal fibre-reinforced Newtonian fluid (Rogers 1989; Spencer 2000):

        sigma = -p I + T a(x)a + 2 eta_T D + 2 (eta_L - eta_T) (a(x)a D + D a(x)a),

    incompressible and in plane stress (sigma_33 = 0 sets p = -2 eta_T tr D, the in-plane
    D given; D_33 = -tr D), so that in the membrane's plane

        sigma = 2 eta_T (D + tr D I) + 2 (eta_L - eta_T) (A D + D A) + T A,   A = a(x)a,

    the work conjugate of the dissipation potential

        phi(D) = eta_T (D:D + (tr D)^2) + 2 (eta_L - eta_T) a.D.D.a.

    Fibre inextensibility is a stiff elastic fibre term, W_f = E_fibre / 2 E11^2 per unit
    volume (E11 = a0.E.a0, the Green fibre strain from the reference), whose tension is
    T = E_fibre E11 (per unit area of the section, for small fibre strains); in compression
    (E11 < 0) the modulus is ``compression_factor`` E_fibre (1: symmetric; below 1: fibres in
    a molten matrix, which buckle at a small force, carry little compression).

    ``energy(sheet, u_n, dt)`` is the incremental (backward-Euler) potential of a time step of
    ``dt`` (s) from the last converged displacement u_n, per unit reference area (N/mm):

        Pi = t [dt phi(D) + W_f],   D = F_n^-T (C - C_n) / (2 dt) F_n^-1,

    D the rate in the last converged configuration and a = F_n a0 / |F_n a0| its fibre. In
    reference terms, with dE = (C - C_n)/2 and lambda_n^2 = a0.C_n.a0,

        D:D = tr((C_n^-1 dE)^2) / dt^2,  tr D = tr(C_n^-1 dE) / dt,
        a.D.D.a = a0.dE.C_n^-1.dE.a0 / (lambda_n^2 dt^2);

    the volume t dA (incompressible) is that of the reference. Pi depends on u only through C:
    a rigid motion of the step dissipates nothing (objective), and ``ufl.derivative`` gives the
    residual and its consistent tangent. Its stationarity in u is the implicit step
    (sigma at the end of the step, D the step's mean rate); the stress is exact to first order
    in the step's strain increment.

    Units: mm, N, MPa, s; viscosities in MPa s (the thermoplastic's 4 kPa s: 0.004).
    Haanappel et al.'s two viscosity sets: A eta_T = 0.004, eta_L = 0.006 MPa s; B 0.3 and
    0.3 MPa s. Raises ValueError for non-positive viscosities, thickness or fibre modulus.
    """

    eta_L: float = 0.006
    eta_T: float = 0.004
    thickness: float = 0.14
    E_fibre: float = 1000.0
    compression_factor: float = 1.0

    def __post_init__(self):
        for name in ("eta_L", "eta_T", "thickness", "E_fibre"):
            _positive(name, getattr(self, name))
        if not (isinstance(self.compression_factor, numbers.Real) and 0 < self.compression_factor <= 1):
            raise ValueError(f"compression_factor must lie in (0, 1], got {self.compression_factor!r}")

    def energy(self, sheet, u_n, dt, u=None, fibre=None):
        """The incremental potential per unit reference area at the sheet's displacement (or
        ``u``) for a step of ``dt`` (s, a number or a Constant) from ``u_n`` (a Function). The
        parameters (and dt, when a number) are Constants in ``self.constants``. ``fibre``: the
        reference fibre a0 as a unit 2-vector of the sheet's tangent frame (UFL), in place of
        ``sheet.a0`` (a ply of a stack), or a list of them: the sum of the plies' potentials, each of
        this thickness, with the terms they share (the isotropic part, C_n^-1) computed once."""
        mesh = sheet.mesh
        if isinstance(dt, numbers.Real):
            _positive("dt", dt)
            dt = _constant(mesh, dt)
        c = {"thickness": self.thickness, "eta_L": self.eta_L, "eta_T": self.eta_T, "E_fibre": self.E_fibre}
        self.constants = {k: _constant(mesh, v) for k, v in c.items()}
        self.constants["dt"] = dt
        t, eta_L, eta_T, E_f = (self.constants[k] for k in ("thickness", "eta_L", "eta_T", "E_fibre"))
        fibres = [sheet.a0] if fibre is None else list(fibre) if isinstance(fibre, (list, tuple)) else [fibre]
        C, C_n = sheet.C(u), sheet.C(u_n)
        dE = 0.5 * (C - C_n)
        E = sheet.E(u)
        Cn_inv = ufl.inv(C_n)
        M = Cn_inv * dE
        DD = ufl.tr(M * M) / dt**2
        trD = ufl.tr(M) / dt
        phi = len(fibres) * eta_T * (DD + trD**2)
        fibre_energy = 0
        for a0 in fibres:
            aDDa = ufl.dot(a0, dE * Cn_inv * dE * a0) / (ufl.dot(a0, C_n * a0) * dt**2)
            phi = phi + 2.0 * (eta_L - eta_T) * aDDa
            E11 = ufl.dot(a0, E * a0)
            if self.compression_factor < 1:
                E11 = ufl.conditional(ufl.ge(E11, 0.0), E11, float(np.sqrt(self.compression_factor)) * E11)
            fibre_energy = fibre_energy + 0.5 * E_f * E11**2
        return t * (dt * phi + fibre_energy)
