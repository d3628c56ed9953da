"""The membrane pressed onto a sphere: the axisymmetric reference and the finite element model against it.

* ``fenform.reference.sphere_contact_solution`` (pure numpy/scipy shooting) against itself: the
  clamp conditions, the contact conditions (contact pressure >= 0 on the sphere, distance >= 0
  over the free annulus), the equilibrium equations re-checked by finite differences of the
  returned profile with the closed-form tensions, the vertical force balance by quadrature, the
  free inflation recovered when the sphere is out of reach or only just touched, bad input refused;
* ``run_sphere_press`` of test_contact (P1, penalty k = 10 N/mm^3, p = 0.004 MPa) at
  h = 8, 4, 2 mm against the reference: contact radius, contact force, current radius and height
  at reference radii in the contact zone and the free annulus, the free annulus' deepest point,
  the contact pressure; the errors fall with h at the observed rates.

The expected errors are those measured with this mesh generator (``meshing.disk``, serial run) and
the reference; the tolerances are about three times them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import simpson

from fenform import reference as ref

P, R, H, RS, GAP = 0.004, 50.0, 1.0, 60.0, 1.0  # the problem of test_contact.run_sphere_press


@pytest.fixture(scope="module")
def sol():
    return ref.sphere_contact_solution(P, R, H, RS, GAP, n_points=401)


# ------------------------------------------------------------------------------- the reference itself

def test_reference_clamp_and_contact_conditions(sol):
    assert sol.in_contact
    assert np.all(np.abs(sol.residual) < 1e-9), sol.residual  # lambda2(R) = 1, z(R) = 0, rho(R) = R
    assert sol.rho[-1] == pytest.approx(R, rel=1e-9) and abs(sol.z[-1]) < 1e-8
    assert sol.apex_displacement == pytest.approx(GAP, abs=1e-12) and sol.z[0] == pytest.approx(-GAP, abs=1e-12)
    a = sol.contact_reference_radius
    inside, free = sol.r0 <= a, sol.r0 > a
    assert 0.0 < a < sol.contact_radius < R
    # on the sphere in the contact zone, above it over the free annulus (strictly, away from the edge)
    assert np.all(np.abs(sol.gap_profile[inside]) < 1e-9)
    assert np.all(sol.gap_profile[free] >= 0.0)
    assert np.all(sol.gap_profile[sol.r0 > a + 1.0] > 1e-4)
    # the contact pressure: p plus the tensions' pull onto the convex sphere, > 0; zero outside
    assert np.all(sol.contact_pressure[inside] > P) and np.all(sol.contact_pressure[free] == 0.0)
    np.testing.assert_allclose(sol.contact_pressure[inside], P + (sol.t1 + sol.t2)[inside] / RS, rtol=1e-12)
    # the contact edge: on the sphere at the polar angle theta_c, tangent to it; stretches continuous
    rc, th = sol.contact_radius, sol.contact_angle
    assert rc == pytest.approx(RS * math.sin(th), rel=1e-10)
    e = sol.at([a - 1e-6, a, a + 1e-6])
    assert e["z"][1] == pytest.approx(-GAP - RS * (1.0 - math.cos(th)), abs=1e-9)
    assert e["beta"][1] == pytest.approx(-th, abs=1e-12)
    assert np.ptp(e["lam1"]) < 1e-5 and np.ptp(e["lam2"]) < 1e-5 and np.ptp(e["beta"]) < 1e-5
    # the free annulus dips below the edge to its deepest point (horizontal meridian), then rises to the clamp
    assert a < sol.max_deflection_radius < R
    assert sol.max_deflection > -e["z"][1]
    assert sol.at([sol.max_deflection_radius])["beta"][0] == pytest.approx(0.0, abs=1e-10)
    xm = sol.max_deflection_radius
    assert sol.max_deflection >= -sol.z.min()
    assert sol.max_deflection == pytest.approx(-sol.at(np.linspace(xm - 0.01, xm + 0.01, 41))["z"].min(), rel=1e-12)


def test_reference_satisfies_the_equilibrium_equations(sol):
    """The returned profile, differentiated by finite differences, with the tensions of the closed-form
    ``ogden_membrane_tensions``: tangential equilibrium d(rho t1)/ds = t2 drho/ds everywhere, normal
    equilibrium kappa1 t1 + kappa2 t2 = p over the free annulus; kinematics lambda1 = |dx/dr0|."""
    a = sol.contact_reference_radius
    d = 1e-4
    for lo, hi in ((0.5, a - 0.01), (a + 0.01, R - 0.01)):
        r0 = np.linspace(lo, hi, 57)
        pm = [sol.at(r0 + s * d) for s in (-1.0, 0.0, 1.0)]
        t1, t2 = ref.ogden_membrane_tensions(pm[1]["lam1"], pm[1]["lam2"], H)
        rho, lam1, beta = pm[1]["rho"], pm[1]["lam1"], pm[1]["beta"]

        def deriv(f):
            return (f(pm[2]) - f(pm[0])) / (2 * d)

        def rho_t1(q):
            return q["rho"] * ref.ogden_membrane_tensions(q["lam1"], q["lam2"], H)[0]

        np.testing.assert_allclose(np.hypot(deriv(lambda q: q["rho"]), deriv(lambda q: q["z"])), lam1, rtol=1e-7)
        np.testing.assert_allclose(pm[1]["lam2"], rho / r0, rtol=1e-9)
        np.testing.assert_allclose(deriv(rho_t1), t2 * deriv(lambda q: q["rho"]), rtol=0, atol=1e-7)
        if lo > a:
            normal = t1 * deriv(lambda q: q["beta"]) / lam1 + t2 * np.sin(beta) / rho
            np.testing.assert_allclose(normal, P, rtol=1e-6)
        else:  # on the sphere: beta = -theta, theta' = lambda1 / R_s
            np.testing.assert_allclose(deriv(lambda q: q["beta"]), -lam1 / RS, rtol=1e-7)


def test_reference_vertical_force_balance(sol):
    """The contact force integrated from the contact pressure over the contact zone (p_c times the vertical
    component of the sphere's normal, current area 2 pi rho lambda1 dr0) equals the balance of the contact
    cap (``contact_force``) and the pressure's resultant less the clamp's vertical reaction; the pressure's
    resultant integrated over the current surface is p pi R^2."""
    a = sol.contact_reference_radius
    r0 = np.linspace(0.0, a, 2001)
    q = sol.at(r0)
    t1, t2 = ref.ogden_membrane_tensions(q["lam1"], q["lam2"], H)
    pc = P + (t1 + t2) / RS
    nz = np.cos(q["beta"])  # the sphere's normal at polar angle theta = -beta
    F_c = simpson(2 * np.pi * pc * nz * q["rho"] * q["lam1"], x=r0)
    assert F_c == pytest.approx(sol.contact_force, rel=1e-9)
    clamp_up = 2 * np.pi * R * sol.rim_tension * math.sin(sol.rim_angle)
    F_p = 0.0
    for lo, hi in ((0.0, a), (a, R)):  # the meridian's curvature jumps at the contact edge
        r0 = np.linspace(lo, hi, 2001)
        q = sol.at(r0)
        F_p += simpson(2 * np.pi * P * q["rho"] * q["lam1"] * np.cos(q["beta"]), x=r0)
    assert F_p == pytest.approx(P * np.pi * R**2, rel=1e-9)
    assert F_c + clamp_up == pytest.approx(F_p, rel=1e-9)


def test_free_inflation_where_the_sphere_is_out_of_reach():
    """The sphere below the free inflation's apex: no contact, the free inflation exactly (z mirrored);
    the sphere only just touched (gap = free apex - delta): a small contact zone, and the free annulus
    converges to the free inflation in proportion to delta (measured max |dz| over the free annulus:
    0.172, 0.0432 mm at delta = 0.2, 0.05 mm with R_s = 60 mm; 0.411, 0.0416 mm at delta = 0.5, 0.05 mm
    with R_s = 5 mm)."""
    free = ref.inflation_solution(P, R, H, n_points=201)
    s = ref.sphere_contact_solution(P, R, H, RS, free.apex + 0.5)
    assert not s.in_contact and s.contact_radius == 0.0 and s.contact_force == 0.0
    np.testing.assert_allclose(s.rho, free.r, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(s.z, -free.z, rtol=0, atol=1e-8)
    np.testing.assert_allclose(s.lam1, free.lam1, rtol=1e-9)
    np.testing.assert_allclose(s.lam2, free.lam2, rtol=1e-9)
    assert s.apex_displacement == pytest.approx(free.apex, rel=1e-9)
    assert np.all(s.gap_profile > 0.5 - 1e-9)
    for Rs, deltas, measured in ((RS, (0.2, 0.05), (0.172, 0.0432)), (5.0, (0.5, 0.05), (0.411, 0.0416))):
        dz, drim = [], []
        for delta in deltas:
            s = ref.sphere_contact_solution(P, R, H, Rs, free.apex - delta)
            assert s.in_contact and 0.0 < s.contact_radius < 2.0
            assert np.all(np.abs(s.residual) < 1e-9)
            assert s.apex_displacement == pytest.approx(free.apex - delta, abs=1e-12)
            annulus = s.r0 > s.contact_reference_radius
            dz.append(np.abs(s.z + free.z)[annulus].max())
            drim.append(abs(s.rim_angle + free.rim_angle))
            assert dz[-1] < delta  # the pole pushed up by delta, less further out
        ratio = deltas[0] / deltas[1]
        assert 0.7 * ratio < dz[0] / dz[1] < 1.3 * ratio and drim[0] / drim[1] > 0.7 * ratio
        assert np.all(np.array(dz) < 1.5 * np.array(measured)), dz


def test_reference_refuses_bad_input_and_reports_no_solution():
    for name, bad in (("p", -1e-3), ("p", math.nan), ("R", 0.0), ("H", -1.0), ("sphere_radius", 0.0),
                      ("gap", -0.1), ("gap", math.inf), ("sphere_radius", "x")):
        kw = {"p": P, "R": R, "H": H, "sphere_radius": RS, "gap": GAP, name: bad}
        with pytest.raises(ValueError, match=name):
            ref.sphere_contact_solution(**kw)
    with pytest.raises(ValueError, match="n_points"):
        ref.sphere_contact_solution(P, n_points=1)
    with pytest.raises(ValueError, match="alpha"):
        ref.sphere_contact_solution(P, mu=(0.1, 0.2), alpha=(2.0,))
    s = ref.sphere_contact_solution(0.0)  # the flat disc
    assert not s.in_contact and s.max_deflection == 0.0 and np.all(s.gap_profile == GAP)
    assert np.all(s.at([0.0, 10.0])["rho"] == [0.0, 10.0])
    with pytest.raises(ValueError, match="n_scan"):
        ref.sphere_contact_solution(P, n_scan=1)
    with pytest.raises(ValueError, match="r0"):
        ref.sphere_contact_solution(P).at([R + 1.0])
    # a 1 mm ball pushed 12 mm into the free inflation: the membrane would wrap beyond the ball's equator
    with pytest.raises(RuntimeError, match="no equilibrium on the sphere"):
        ref.sphere_contact_solution(P, sphere_radius=1.0, gap=20.0)


# ------------------------------------------------------------------------- the finite element model

H_LIST = (8.0, 4.0, 2.0)
R0_CONTACT, R0_FREE = (5.0, 15.0, 22.0), (32.0, 40.0, 46.0)
ANGLES = (0.0, 2.1, 4.2)  # rays of the (unstructured, not exactly axisymmetric) mesh
R0_DEEP = np.linspace(28.0, 40.0, 121)  # around the free annulus' deepest point


def _probe(sheet, contact):
    """Current radius and height at the reference radii on each ray, the height near the deepest point,
    and the contact pressure (P1 field) in the contact zone."""
    from fenform import post

    def on_rays(radii):
        return np.array([[r * math.cos(t), r * math.sin(t), 0.0] for t in ANGLES for r in radii])

    pts = on_rays(R0_CONTACT + R0_FREE)
    x = pts + post.point_values(sheet.u, pts)
    shape = (len(ANGLES), -1)
    pc, _ = contact.output_fields()
    return {"rho": np.hypot(x[:, 0], x[:, 1]).reshape(shape), "z": x[:, 2].reshape(shape),
            "z_deep": post.point_values(sheet.u, on_rays(R0_DEEP))[:, 2].reshape(shape),
            "pc": post.point_values(pc, on_rays(R0_CONTACT))[:, 0].reshape(shape)}


@pytest.fixture(scope="module")
def fe_errors(sol):
    """Errors of the FE runs against the reference, per h."""
    from test_contact import run_sphere_press

    r0 = np.array(R0_CONTACT + R0_FREE)
    exact = sol.at(r0)
    nc = len(R0_CONTACT)
    # the FE contact pressure is per unit reference area (the penalty integrates over the reference
    # surface): the reference's true pressure times lambda1 lambda2
    ec = sol.at(np.array(R0_CONTACT))
    t1, t2 = ref.ogden_membrane_tensions(ec["lam1"], ec["lam2"], H)
    pc_nominal = (P + (t1 + t2) / RS) * ec["lam1"] * ec["lam2"]
    out = {}
    for h in H_LIST:
        r = run_sphere_press(h, probe=_probe)
        pr = r["probe"]
        assert r["history"][-1].t == pytest.approx(1.0) and r["cutbacks"] == 0
        out[h] = {
            "contact_radius": r["contact_radius"] - sol.contact_radius,
            "footprint_radius": r["footprint_radius"] - sol.contact_radius,
            "force": r["force_z"] - sol.contact_force,
            "rho_contact": np.abs(pr["rho"][:, :nc] - exact["rho"][:nc]).max(),
            "rho_free": np.abs(pr["rho"][:, nc:] - exact["rho"][nc:]).max(),
            "z_contact": np.abs(pr["z"][:, :nc] - exact["z"][:nc]).max(),
            "z_free": np.abs(pr["z"][:, nc:] - exact["z"][nc:]).max(),
            "deepest": np.abs(-pr["z_deep"].min(axis=1) - sol.max_deflection).max(),
            "pc": (np.abs(pr["pc"] - pc_nominal) / pc_nominal).max(),
            "penetration": r["max_penetration"],
        }
    return out


def _rate(errors):
    return float(np.polyfit(np.log(H_LIST), np.log(np.abs(errors)), 1)[0])


# measured (serial, this mesh generator): errors at h = 8, 4, 2 mm and the fitted rate
MEASURED = {
    "contact_radius": ((2.638, 1.315, 0.738), 0.92),
    "footprint_radius": ((3.050, 1.471, 0.724), 1.04),
    "force": ((0.138, 0.0289, 0.0092), 1.95),
    "rho_contact": ((0.0488, 0.0105, 0.00193), 2.33),
    "rho_free": ((0.386, 0.0657, 0.0204), 2.12),
    "z_contact": ((0.203, 0.0535, 0.0142), 1.92),
    "z_free": ((0.343, 0.112, 0.0176), 2.14),
    "deepest": ((0.0626, 0.0372, 0.0076), 1.52),
}


def _check(fe_errors, key, rate_range, sign=None):
    errs = np.array([fe_errors[h][key] for h in H_LIST])
    measured, _ = MEASURED[key]
    assert np.all(np.abs(errs) < 3 * np.array(measured)), (key, errs)
    if sign is not None:
        assert np.all(np.sign(errs) == sign), (key, errs)
    assert np.all(np.abs(errs[1:]) < np.abs(errs[:-1])), (key, errs)
    rate = _rate(errs)
    assert rate_range[0] < rate < rate_range[1], (key, errs, rate)


def test_fe_contact_radius_converges_first_order(fe_errors, sol):
    """The FE contact zone is too large by about one element's worth of radius, falling as h: the
    gap outside the edge opens as dkappa d^2 / 2 (dkappa = 0.093 /mm, the jump of the meridian's
    curvature at the edge, from the reference), so a height error e_z of the P1 solution (O(h^2))
    moves the edge of g < 0 by sqrt(2 e_z / dkappa) = 2.09, 1.07, 0.55 mm at h = 8, 4, 2 (with
    the measured e_z in the contact zone): the same size and order as the measured errors."""
    assert sol.contact_radius == pytest.approx(28.2543, abs=1e-4)  # reference (sphere_contact_solution)
    _check(fe_errors, "contact_radius", (0.7, 1.2), sign=1)
    _check(fe_errors, "footprint_radius", (0.8, 1.3), sign=1)


def test_fe_contact_force_converges_second_order(fe_errors, sol):
    """The sphere's vertical force on the membrane (reference 15.349 N: 4.7 N more than p pi rho_c^2,
    the tensions pulling the membrane onto the convex sphere)."""
    assert sol.contact_force == pytest.approx(15.3490, abs=1e-4)
    _check(fe_errors, "force", (1.6, 2.3), sign=-1)


def test_fe_shape_converges_second_order(fe_errors):
    """Current radius and height at r0 = 5, 15, 22 mm (contact zone, edge at 26.50 mm) and 32, 40,
    46 mm (free annulus), on three rays; the penalty's penetration (7.8e-4 mm, p_c / k) is below
    6 % of the height errors at h = 2 mm."""
    for h in H_LIST:
        assert fe_errors[h]["penetration"] < 0.06 * fe_errors[h]["z_contact"]
    _check(fe_errors, "rho_contact", (2.0, 2.7))
    _check(fe_errors, "rho_free", (1.8, 2.5))
    _check(fe_errors, "z_contact", (1.6, 2.3))
    _check(fe_errors, "z_free", (1.8, 2.5))


def test_fe_deepest_point_of_the_free_annulus(fe_errors, sol):
    """The free annulus' maximum deflection (reference 9.7001 mm at r0 = 32.81 mm), the FE's lowest
    height sampled every 0.1 mm on three rays: converges, irregularly (measured rate 1.5)."""
    assert sol.max_deflection == pytest.approx(9.7001, abs=1e-4)
    _check(fe_errors, "deepest", (1.1, 2.0))


def test_fe_contact_pressure(fe_errors):
    """The FE's contact pressure is per unit reference area (the penalty integrates over the reference
    surface): against the reference's true pressure p + (t1 + t2) / R_s times lambda1 lambda2, at r0 =
    5, 15, 22 mm on three rays, relative errors measured 0.185, 0.019, 4.5e-4 at h = 8, 4, 2 (the
    largest near the contact edge at the coarse meshes)."""
    errs = np.array([fe_errors[h]["pc"] for h in H_LIST])
    assert np.all(errs < 3 * np.array([0.185, 0.019, 4.5e-4])), errs
    assert np.all(errs[1:] < errs[:-1])

