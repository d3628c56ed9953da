"""Tests of the pure numpy/scipy reference solutions in ``fenform.reference``."""


import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.optimize import brentq, minimize_scalar

from fenform import reference as ref

MU0 = sum(ref.OGDEN_MU)
NEO = dict(mu=(MU0,), alpha=(2.0,))  # neo-Hookean limit, same mu0
MATERIALS = {"ogden": dict(mu=ref.OGDEN_MU, alpha=ref.OGDEN_ALPHA), "neo": NEO,
             "ogden3": dict(mu=(0.63, 0.0012, -0.01), alpha=(1.3, 5.0, -2.0))}


# ---------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------
def test_default_parameters():
    assert ref.OGDEN_MU == (0.150904, 0.000813392)
    assert ref.OGDEN_ALPHA == (3.0918, 0.81451)


def test_nominal_stresses_at_1p5():
    assert ref.ogden_uniaxial_nominal(1.5) == pytest.approx(0.1939, rel=1e-3)
    assert ref.ogden_equibiaxial_nominal(1.5) == pytest.approx(0.2238, rel=1e-3)
    assert ref.ogden_pure_shear_nominal(1.5) == pytest.approx(0.2103, rel=1e-3)
    # explicit parameters give the same, and the reference state is stress free
    P = ref.ogden_uniaxial_nominal(np.array([1.0, 1.5]), ref.OGDEN_MU, ref.OGDEN_ALPHA)
    assert P.shape == (2,)
    assert P[0] == 0.0 and P[1] == pytest.approx(0.1939, rel=1e-3)


def test_small_strain_moduli():
    # E = 3 mu0 in uniaxial tension, 4 mu0 in pure shear and 6 mu0 equibiaxial
    eps = 1e-7
    lam = 1.0 + eps
    assert ref.ogden_uniaxial_nominal(lam) / eps == pytest.approx(3 * MU0, rel=1e-5)
    assert ref.ogden_pure_shear_nominal(lam) / eps == pytest.approx(4 * MU0, rel=1e-5)
    assert ref.ogden_equibiaxial_nominal(lam) / eps == pytest.approx(6 * MU0, rel=1e-5)


@pytest.mark.parametrize("mat", sorted(MATERIALS))
def test_nominal_stress_is_energy_derivative(mat):
    kw = MATERIALS[mat]
    lam = np.linspace(0.7, 3.0, 47)
    h = 1e-5

    def d(path):
        return (ref.ogden_energy(*path(lam + h), **kw)
                - ref.ogden_energy(*path(lam - h), **kw)) / (2 * h)

    uni = d(lambda l: (l, l**-0.5))
    equi = d(lambda l: (l, l))  # both directions stretched: dW/dl = 2 P
    shear = d(lambda l: (l, np.ones_like(l)))
    scale = np.abs(ref.ogden_uniaxial_nominal(3.0, **kw))
    np.testing.assert_allclose(uni, ref.ogden_uniaxial_nominal(lam, **kw),
                               rtol=1e-7, atol=1e-9 * scale)
    np.testing.assert_allclose(equi, 2 * ref.ogden_equibiaxial_nominal(lam, **kw),
                               rtol=1e-7, atol=1e-9 * scale)
    np.testing.assert_allclose(shear, ref.ogden_pure_shear_nominal(lam, **kw),
                               rtol=1e-7, atol=1e-9 * scale)


def test_energy_values():
    assert ref.ogden_energy(1.0, 1.0) == 0.0
    # neo-Hookean: W = mu/2 (I1 - 3)
    l1, l2 = 1.7, 0.8
    I1 = l1**2 + l2**2 + (l1 * l2) ** -2
    assert ref.ogden_energy(l1, l2, **NEO) == pytest.approx(MU0 / 2 * (I1 - 3), rel=1e-13)


@pytest.mark.parametrize("mat", ["ogden", "neo"])
def test_membrane_tensions(mat):
    kw = MATERIALS[mat]
    H = 1.3
    lam = np.linspace(0.8, 3.0, 23)
    # uniaxial membrane strip: free lateral edges carry no tension
    t1, t2 = ref.ogden_membrane_tensions(lam, lam**-0.5, H, **kw)
    np.testing.assert_allclose(t2, 0.0, atol=1e-14)
    np.testing.assert_allclose(t1, H * ref.ogden_uniaxial_nominal(lam, **kw) / lam**-0.5,
                               rtol=1e-12)
    # equibiaxial and pure shear
    t1, t2 = ref.ogden_membrane_tensions(lam, lam, H, **kw)
    np.testing.assert_allclose(t1, t2, rtol=1e-14)
    np.testing.assert_allclose(t1, H * ref.ogden_equibiaxial_nominal(lam, **kw) / lam,
                               rtol=1e-12)
    t1, _ = ref.ogden_membrane_tensions(lam, 1.0, H, **kw)
    np.testing.assert_allclose(t1, H * ref.ogden_pure_shear_nominal(lam, **kw), rtol=1e-12)
    # general state: T_i = H dW/dlambda_i and t_1 = T_1 / lambda_2, t_2 = T_2 / lambda_1
    l1, l2, h = 1.9, 1.25, 1e-6
    t1, t2 = ref.ogden_membrane_tensions(l1, l2, H, **kw)
    T1 = H * (ref.ogden_energy(l1 + h, l2, **kw) - ref.ogden_energy(l1 - h, l2, **kw)) / (2 * h)
    T2 = H * (ref.ogden_energy(l1, l2 + h, **kw) - ref.ogden_energy(l1, l2 - h, **kw)) / (2 * h)
    assert t1 == pytest.approx(T1 / l2, rel=1e-8)
    assert t2 == pytest.approx(T2 / l1, rel=1e-8)


def test_neo_hookean_balloon():
    mu, H, R = 0.4, 0.7, 30.0
    lam = np.linspace(1.01, 4.0, 50)
    p = ref.neo_hookean_balloon_pressure(lam, mu, H, R)
    # sphere: p = 2 t / (R lam), with the Ogden (alpha = 2) membrane tension
    t, _ = ref.ogden_membrane_tensions(lam, lam, H, mu=(mu,), alpha=(2.0,))
    np.testing.assert_allclose(p, 2 * t / (R * lam), rtol=1e-12)
    res = minimize_scalar(lambda x: -ref.neo_hookean_balloon_pressure(x, mu, H, R),
                          bounds=(1.1, 2.0), method="bounded", options={"xatol": 1e-10})
    assert res.x == pytest.approx(7 ** (1 / 6), rel=1e-6)
    assert ref.neo_hookean_balloon_pressure(1.0, mu, H, R) == 0.0


# ---------------------------------------------------------------------------
# Föppl / Hencky
# ---------------------------------------------------------------------------
def _hencky_series(nu, nterms=80):
    """Hencky's power-series solution n = sum beta_k xi^(2k) (independent of the ODE)."""

    def coeffs(b0):
        beta = [b0]
        gam = []
        for m in range(nterms):
            N = [sum(beta[i] * beta[k - i] for i in range(k + 1)) for k in range(m + 1)]
            rhs = (-1.0 / 8.0 if m == 0 else 0.0) - sum(N[m - j] * gam[j] for j in range(m))
            gam.append(rhs / N[0])
            beta.append(gam[m] / (4.0 * (m + 1) * (m + 2)))
        return np.array(beta)

    def edge(b0):  # (1 - nu) n(1) + n'(1) = 0
        b = coeffs(b0)
        k = np.arange(b.size)
        return np.sum(b * (1.0 - nu + 2.0 * k))

    b0 = brentq(edge, 0.3, 0.6, xtol=1e-15)
    b = coeffs(b0)
    xg, wg = np.polynomial.legendre.leggauss(40)
    xi = 0.5 * (xg + 1)
    n = np.polynomial.polynomial.polyval(xi**2, b)
    C = np.sum(0.5 * wg * xi / (2 * n))
    return C, b0


@pytest.mark.parametrize("nu", [0.3, 0.5])
def test_hencky_coefficient_vs_power_series(nu):
    C, n0 = ref.hencky_coefficient(nu)
    Cs, n0s = _hencky_series(nu)
    assert C == pytest.approx(Cs, rel=1e-7)
    assert n0 == pytest.approx(n0s, rel=1e-7)


def test_hencky_coefficient_literature():
    # nu = 0.3: b0 = 4 n0 = 1.7244 and w0 = 0.653 a (pa/Eh)^(1/3) (Hencky/Chien,
    # Campbell 1956; Timoshenko's approximate energy solution gives 0.662)
    C, n0 = ref.hencky_coefficient(0.3)
    assert 4 * n0 == pytest.approx(1.7244, abs=2e-4)
    assert C == pytest.approx(0.653, abs=1e-3)
    C, n0 = ref.hencky_coefficient(0.5)
    assert C == pytest.approx(0.5949, abs=1e-4)


def test_inflation_small_pressure_limit_is_hencky():
    p = np.array([1e-7, 1e-6, 1e-5])
    ratio = ref.inflation_apex(p) / ref.hencky_apex(p, a=50.0, h=1.0, E=3 * MU0, nu=0.5)
    assert np.all(np.abs(ratio - 1) < [5e-4, 2e-3, 1e-2])
    # the finite-rotation/finite-strain correction vanishes like p^(2/3)
    dev = ratio - 1
    assert dev[1] / dev[0] == pytest.approx(10 ** (2 / 3), rel=0.03)
    # log-log slope of apex(p) -> 1/3
    pp = np.array([1e-8, 2e-8])
    h = ref.inflation_apex(pp)
    slope = np.log(h[1] / h[0]) / np.log(2.0)
    assert slope == pytest.approx(1 / 3, rel=1e-3)
    # other radius / thickness: same Hencky scaling
    ratio2 = ref.inflation_apex(1e-7, R=20.0, H=0.5) / ref.hencky_apex(1e-7, a=20.0, h=0.5)
    assert abs(ratio2 - 1) < 1e-3


# ---------------------------------------------------------------------------
# Finite-strain inflation of the clamped disc
# ---------------------------------------------------------------------------
def _check_profile(sol, R, H, mu, alpha, tol=1e-9):
    assert sol.rho[0] == 0.0 and sol.rho[-1] == R
    assert sol.r[-1] == pytest.approx(R, rel=tol)
    assert sol.lam2[-1] == pytest.approx(1.0, abs=tol)
    assert sol.z[-1] == 0.0
    assert sol.z[0] == pytest.approx(sol.apex, rel=1e-14)
    assert sol.lam1[0] == sol.lam2[0] == sol.pole_stretch
    # hoop stretch is r / rho (r integrated independently from r' = lam1 cos beta)
    np.testing.assert_allclose(sol.r[1:] / sol.rho[1:], sol.lam2[1:], rtol=1e-9)
    # vertical force balance of the cap: rho T1 sin(beta) = -p r^2 / 2
    t1, _ = ref.ogden_membrane_tensions(sol.lam1, sol.lam2, H, mu, alpha)
    lhs = sol.rho * t1 * sol.lam2 * np.sin(sol.beta)
    np.testing.assert_allclose(lhs, -sol.pressure * sol.r**2 / 2, rtol=1e-8,
                               atol=1e-12 * sol.pressure * R**2)
    # classical shooting at fixed p to rho = R closes the rim
    res = ref.inflation_rim_residual(sol.pole_stretch, sol.pressure, R, H, mu, alpha)
    assert abs(res[0]) < tol and abs(res[1]) < tol


def test_inflation_solution_default():
    sol = ref.inflation_solution(0.004)
    assert sol.pressure == pytest.approx(0.004, rel=1e-12)
    assert sol["apex"] == sol.apex
    # value of this implementation (rtol 1e-11), pinned against regressions
    assert sol.apex == pytest.approx(32.2891664, rel=1e-7)
    assert 1.0 < sol.pole_stretch < 2.0
    _check_profile(sol, 50.0, 1.0, ref.OGDEN_MU, ref.OGDEN_ALPHA)
    # profile quadratures agree with the integrated energy and volume
    fine = ref.inflation_solution(0.004, n_points=4001)
    W = ref.ogden_energy(fine.lam1, fine.lam2)
    U = 2 * np.pi * 1.0 * simpson(W * fine.rho, x=fine.rho)
    V = -np.pi * simpson(fine.r**2 * fine.lam1 * np.sin(fine.beta), x=fine.rho)
    assert U == pytest.approx(sol.energy, rel=1e-8)
    assert V == pytest.approx(sol.volume, rel=1e-8)
    # the heights z also integrate z' = lam1 sin(beta)
    zp = fine.lam1 * np.sin(fine.beta)
    assert -simpson(zp, x=fine.rho) == pytest.approx(sol.apex, rel=1e-8)


def test_inflation_zero_pressure():
    sol = ref.inflation_solution(0.0)
    assert sol.apex == 0.0 and sol.pole_stretch == 1.0
    np.testing.assert_array_equal(sol.r, sol.rho)
    np.testing.assert_array_equal(ref.inflation_apex([0.0, 0.0]), [0.0, 0.0])
    with pytest.raises(ValueError):
        ref.inflation_apex([-1e-3])


def test_inflation_apex_api():
    p = np.array([0.001, 0.002, 0.003, 0.004])
    h = ref.inflation_apex(p)
    assert h.shape == (4,)
    assert np.all(np.diff(h) > 0)
    # order and shape independent, scalar input, consistent with inflation_solution
    np.testing.assert_allclose(ref.inflation_apex(p[::-1])[::-1], h, rtol=1e-10)
    np.testing.assert_allclose(ref.inflation_apex(p.reshape(2, 2)).ravel(), h, rtol=1e-10)
    assert float(ref.inflation_apex(0.003)) == pytest.approx(h[2], rel=1e-10)
    assert ref.inflation_solution(0.002).apex == pytest.approx(h[1], rel=1e-10)
    # pressure of the found pole stretch is the requested one
    sol = ref.inflation_solution(0.003)
    assert float(ref.inflation_pressure(sol.pole_stretch)) == pytest.approx(0.003, rel=1e-11)


def test_inflation_numerical_parameters_converged():
    for lam0 in (1.0005, 1.3, 2.5):
        a = ref.inflation_from_pole_stretch(lam0, n_points=3)
        b = ref.inflation_from_pole_stretch(lam0, n_points=3, rtol=1e-13, start=2e-4)
        assert a.pressure == pytest.approx(b.pressure, rel=1e-10)
        assert a.apex == pytest.approx(b.apex, rel=1e-10)
        assert a.volume == pytest.approx(b.volume, rel=1e-10)


def test_inflation_scaling_with_radius_and_thickness():
    # x = p rho / H: apex(p; R, H) = (R / R0) apex(p R H0 / (R0 H); R0, H0)
    h = ref.inflation_apex(0.002, R=20.0, H=0.5)
    h0 = ref.inflation_apex(0.002 * 20.0 * 1.0 / (50.0 * 0.5))
    assert h == pytest.approx(20.0 / 50.0 * h0, rel=1e-10)


def test_inflation_robust_over_four_decades():
    """From 1e-6 to 6e-3 MPa the shooting solution is finite and rises, at small pressure as the
    small-strain (Hencky) membrane does, apex ~ p^(1/3): the log-slope of the first interval is 1/3
    to 0.3 % (measured 0.33403), and it steepens towards the limit point (measured 0.87 at the
    last, above 0.5)."""
    p = np.geomspace(1e-6, 0.006, 20)
    h = ref.inflation_apex(p)
    assert np.all(np.isfinite(h)) and np.all(np.diff(h) > 0)
    slope = np.diff(np.log(h)) / np.diff(np.log(p))
    assert slope[0] == pytest.approx(1 / 3, rel=3e-3)
    assert np.all(np.diff(slope) > 0) and slope[-1] > 0.5


def test_inflation_energy_balance():
    """U(p) = p V(p) - int_0^p V dp' (conservative follower pressure)."""
    pmax = 0.004
    # V ~ p^(1/3): substitute p = s^3, then the integrand 3 s^2 V(s^3) is smooth
    xg, wg = np.polynomial.legendre.leggauss(12)
    smax = pmax ** (1 / 3)
    s = 0.5 * smax * (xg + 1)
    V = np.array([ref.inflation_solution(si**3, n_points=2).volume for si in s])
    int_V = np.sum(0.5 * smax * wg * 3 * s**2 * V)
    sol = ref.inflation_solution(pmax, n_points=2)
    assert sol.energy > 0 and sol.volume > 0
    assert pmax * sol.volume - int_V == pytest.approx(sol.energy, rel=1e-8)
    # and a wrong work term (dead load / no pressure work) is far off
    assert abs(pmax * sol.volume / 2 - sol.energy) > 1e-3 * sol.energy


def test_neo_hookean_clamped_disc_limit_point():
    R, H = 50.0, 1.0
    lam = np.array([1.5, 2.0, 2.2, 2.5, 3.5])
    p = ref.inflation_pressure(lam, R, H, **NEO)
    # the pressure has a maximum (limit point) around lambda0 ~ 2.2
    assert p[2] > p[0] and p[2] > p[-1] and p[-1] < p[3]
    res = minimize_scalar(lambda x: -float(ref.inflation_pressure(x, R, H, **NEO)),
                          bounds=(1.6, 3.0), method="bounded", options={"xatol": 1e-8})
    lam_max, p_max = res.x, -res.fun
    assert 2.0 < lam_max < 2.4
    assert p_max * R / (MU0 * H) == pytest.approx(1.8792, rel=1e-3)
    # profiles before, at and beyond the limit point satisfy the clamping
    for l0 in (1.4, lam_max, 3.5):
        sol = ref.inflation_from_pole_stretch(l0, R, H, **NEO)
        _check_profile(sol, R, H, NEO["mu"], NEO["alpha"])
    # above the maximum pressure there is no solution; below it the first branch
    with pytest.raises(ValueError, match="limit-point"):
        ref.inflation_apex([0.5 * p_max, 1.001 * p_max], R, H, **NEO)
    sol = ref.inflation_solution(0.999 * p_max, R, H, **NEO)
    assert sol.pole_stretch < lam_max
    assert sol.pressure == pytest.approx(0.999 * p_max, rel=1e-10)


def test_three_term_ogden_runs():
    kw = MATERIALS["ogden3"]
    sol = ref.inflation_solution(0.01, **kw)
    _check_profile(sol, 50.0, 1.0, kw["mu"], kw["alpha"])
    with pytest.raises(ValueError):
        ref.ogden_energy(1.2, 1.0, mu=(0.1, 0.2), alpha=(2.0,))
