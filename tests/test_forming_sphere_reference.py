"""The double-diaphragm stack pressed onto a sphere: the forming stages against an axisymmetric reference.

A reduced double-diaphragm forming: the tied stack of ``fenform.forming`` (both Ogden diaphragms, an
isotropic preform disc between them, no bending, no self-contact), clamped at the rim of a disc
chamber and pressed by the net pressure onto a sphere, frictionless. It runs through the scene's own
stages (``build_stack``, ``build_contacts``, ``build_problem``, ``build_drivers``, ``run_quasi_static``
and ``run_dynamic`` with the ``FormingRecorder``); only the mould (a sphere in a disc chamber) is this
file's. The reference is ``fenform.reference.sphere_contact_solution`` with an ``IsotropicLayer``
(pure scipy shooting, no dolfinx), checked first against itself: the clamp and contact conditions,
the tension's continuity across the preform's edge, the equilibrium equations by finite differences
of its profile with closed-form tensions written here, the vertical force balance, and a layer of
vanishing stiffness giving the plain membrane.

The expected errors are those measured with this mesh generator (``meshing.chamber_sheet``, serial
run); the tolerances are about three times them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from mpi4py import MPI
from scipy.integrate import simpson

from fenform import compat, forming, post
from fenform import reference as ref
from fenform.config import resolve
from fenform.io import RunOutput
from fenform.scenes.forming import PARAMS
from fenform.tools import Cylinder, Offset, Sphere

# the chamber, the sphere (the tool's surface) and the preform disc, mm; net pressure, MPa
R, RS, B, P = 100.0, 80.0, 30.0, 0.005
E, NU = 10.0, 0.3  # the preform: isotropic, E t = 2.5 N/mm against the diaphragms' 3 mu0 H = 0.9 N/mm
T_D, T_P, CLEARANCE = 1.0, 0.25, 5.0  # the scene's defaults
OFFSET = T_D + 0.5 * T_P  # the mid-surface lies this far above the tool (forming.build_stack)
H = 2.0 * T_D  # the tied diaphragms' thickness
GAP = CLEARANCE - OFFSET  # the clamp plane above the offset sphere's apex
LAYER = ref.IsotropicLayer(B, T_P, E, NU)


@pytest.fixture(scope="module")
def sol():
    return ref.sphere_contact_solution(P, R, H, RS + OFFSET, GAP, layer=LAYER, n_points=401)


def layer_tensions(l1, l2):
    """The preform's true tensions, N/mm, written out: t_1 = t S_1 lambda_1/lambda_2, S = Q (E_1 + nu E_2)."""
    Q = E / (1.0 - NU**2)
    E1, E2 = 0.5 * (l1**2 - 1.0), 0.5 * (l2**2 - 1.0)
    return T_P * Q * (E1 + NU * E2) * l1 / l2, T_P * Q * (E2 + NU * E1) * l2 / l1


def tensions(q, inside: bool):
    t1, t2 = ref.ogden_membrane_tensions(q["lam1"], q["lam2"], H)
    if inside:
        s1, s2 = layer_tensions(q["lam1"], q["lam2"])
        t1, t2 = t1 + s1, t2 + s2
    return t1, t2


# ------------------------------------------------------------------------------- the reference itself

def test_layered_reference_clamp_contact_and_interface_conditions(sol):
    assert sol.in_contact and sol.layer is LAYER
    assert np.all(np.abs(sol.residual) < 1e-9), sol.residual
    a = sol.contact_reference_radius
    assert B < a < R  # the preform lies in the contact zone, its edge away from the contact edge
    inside = sol.r0 <= a
    assert np.all(np.abs(sol.gap_profile[inside]) < 1e-9) and np.all(sol.gap_profile[sol.r0 > a + 1.0] > 1e-4)
    assert np.all(sol.contact_pressure[inside] > P)
    assert np.all(sol.t1 > 0.0) and np.all(sol.t2 > 0.0)  # taut everywhere: no wrinkles to model
    # across the preform's edge: position, slope, hoop stretch and T_1 = lambda_2 t_1 continuous; the
    # meridional stretch jumps up into the softer diaphragms alone
    q_in, q_out = sol.at([B - 1e-7]), sol.at([B + 1e-7])
    for k in ("rho", "z", "beta", "lam2"):
        assert q_in[k][0] == pytest.approx(q_out[k][0], abs=1e-6), k
    T_in = q_in["lam2"] * tensions(q_in, True)[0]
    T_out = q_out["lam2"] * tensions(q_out, False)[0]
    assert T_in[0] == pytest.approx(T_out[0], rel=1e-7)
    assert q_out["lam1"][0] > q_in["lam1"][0] + 0.05
    # the arrays take the inner membrane's tensions up to the edge
    np.testing.assert_allclose(sol.t1[sol.r0 <= B], tensions(sol.at(sol.r0[sol.r0 <= B]), True)[0], rtol=1e-9)


def test_layered_reference_satisfies_the_equilibrium_equations(sol):
    """The profile, differentiated by finite differences, with the closed-form tensions of this file:
    tangential equilibrium d(rho t1)/ds = t2 drho/ds on both sides of the preform's edge, normal
    equilibrium over the free annulus, the sphere's curvature in contact; kinematics."""
    a = sol.contact_reference_radius
    d = 1e-4
    for lo, hi, inside in ((0.5, B - 0.01, True), (B + 0.01, a - 0.01, False), (a + 0.01, R - 0.01, False)):
        r0 = np.linspace(lo, hi, 41)
        pm = [sol.at(r0 + s * d) for s in (-1.0, 0.0, 1.0)]
        t1, t2 = tensions(pm[1], inside)

        def deriv(f):
            return (f(pm[2]) - f(pm[0])) / (2 * d)

        rho_t1 = deriv(lambda q: q["rho"] * tensions(q, inside)[0])
        np.testing.assert_allclose(np.hypot(deriv(lambda q: q["rho"]), deriv(lambda q: q["z"])), pm[1]["lam1"],
                                   rtol=1e-7)
        np.testing.assert_allclose(pm[1]["lam2"], pm[1]["rho"] / r0, rtol=1e-9)
        np.testing.assert_allclose(rho_t1, t2 * deriv(lambda q: q["rho"]), rtol=0, atol=1e-7)
        if lo > a:
            normal = t1 * deriv(lambda q: q["beta"]) / pm[1]["lam1"] + t2 * np.sin(pm[1]["beta"]) / pm[1]["rho"]
            np.testing.assert_allclose(normal, P, rtol=1e-6)
        else:
            np.testing.assert_allclose(deriv(lambda q: q["beta"]), -pm[1]["lam1"] / (RS + OFFSET), rtol=1e-7)


def test_layered_reference_vertical_force_balance(sol):
    """The contact pressure integrated over the contact zone (with the preform's tensions inside r0 < b)
    is the cap's balance ``contact_force``, and with the clamp's reaction balances p pi R^2."""
    Rs, a = RS + OFFSET, sol.contact_reference_radius
    F_c = 0.0
    for lo, hi, inside in ((0.0, B, True), (B * (1 + 1e-12), a, False)):  # (at B itself: the inner values)
        r0 = np.linspace(lo, hi, 2001)
        q = sol.at(r0)
        t1, t2 = tensions(q, inside)
        F_c += simpson(2 * np.pi * (P + (t1 + t2) / Rs) * np.cos(q["beta"]) * q["rho"] * q["lam1"], x=r0)
    assert F_c == pytest.approx(sol.contact_force, rel=1e-8)
    assert F_c + 2 * np.pi * R * sol.rim_tension * math.sin(sol.rim_angle) == pytest.approx(P * np.pi * R**2,
                                                                                          rel=1e-8)


def test_a_layer_of_vanishing_stiffness_is_the_plain_membrane():
    plain = ref.sphere_contact_solution(P, R, H, RS, GAP)
    soft = ref.sphere_contact_solution(P, R, H, RS, GAP, layer=ref.IsotropicLayer(B, T_P, 1e-9, NU))
    assert soft.contact_radius == pytest.approx(plain.contact_radius, rel=1e-8)
    np.testing.assert_allclose(soft.z, plain.z, rtol=0, atol=1e-7)
    stiff = ref.sphere_contact_solution(P, R, H, RS, GAP, layer=LAYER)
    assert stiff.contact_force < plain.contact_force and stiff.pole_stretch < plain.pole_stretch


def test_layered_reference_refuses_bad_layers():
    for kw, name in (({"radius": 0.0}, "radius"), ({"thickness": -1.0}, "thickness"), ({"E": math.nan}, "E"),
                     ({"nu": 0.6}, "nu")):
        with pytest.raises(ValueError, match=name):
            ref.IsotropicLayer(**{"radius": B, "thickness": T_P, "E": E, "nu": NU, **kw})
    with pytest.raises(ValueError, match="layer radius"):
        ref.sphere_contact_solution(P, R, H, RS, GAP, layer=ref.IsotropicLayer(R, T_P, E, NU))
    with pytest.raises(ValueError, match="radius"):
        ref.IsotropicLayer(True, T_P, E, NU)
    with pytest.raises(RuntimeError, match="no equilibrium|no free inflation"):  # a layer too stiff to shoot
        ref.sphere_contact_solution(P, R, H, RS, GAP, layer=ref.IsotropicLayer(B, T_P, 1e5, NU))
    with pytest.raises(ValueError, match="IsotropicLayer"):
        ref.sphere_contact_solution(P, R, H, RS, GAP, layer=(B, T_P, E, NU))


# ------------------------------------------------------------------ the forming stages against it

class SphereInDisc:
    """The mould: a sphere of radius RS whose apex is the highest point, in a disc chamber of radius R."""

    chamber_bounds = (-R, R, -R, R)
    chamber_shape = "disc"
    apex = 20.0

    def height(self, x, y):
        r2 = np.asarray(x) ** 2 + np.asarray(y) ** 2
        return np.maximum(self.apex - RS + np.sqrt(np.maximum(RS**2 - r2, 0.0)), 0.0)


RADII = np.array([5.0, 15.0, 25.0, 29.5, 30.5, 35.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0])  # contact, edge, free
ANGLES = (0.0, 0.7, 2.1, 4.0)  # rays of the unstructured mesh


def press(h, degree, tmp, driver="quasi-static", comm=None, modulus=E):
    """The stack pressed to P through the forming stages (a preform of Young's modulus ``modulus``,
    MPa): (stack, contacts, steps, dofs)."""
    comm = comm or MPI.COMM_WORLD
    v = resolve(PARAMS, {"h": h, "degree": degree, "E1": modulus, "E2": modulus, "G12": modulus / (2 * (1 + NU)),
                         "nu12": NU,
                         "forming_pressure": P, "driver": driver, "self_contact": False,
                         # pressure control all the way (volume control only from P on)
                         "volume_control_from": P, "volume_control_to": 2 * P,
                         # a stiff, barely smoothed penalty: the contact's regularisation below the mesh's error
                         "contact_stiffness": 10.0, "contact_smoothing": 0.002,
                         "ramp_smoothing": 0.1 if driver == "dynamic" else 0.0, "pictures": False, "fields": False})
    mould = SphereInDisc()
    th = np.linspace(0.0, 2 * np.pi, 181)[:-1]
    stack = forming.build_stack(mould, v, comm, forming.FlatPreform(outline=np.c_[B * np.cos(th), B * np.sin(th)]))
    assert stack.top == pytest.approx(mould.apex, abs=1e-9) and stack.offset == pytest.approx(OFFSET)
    tool = Offset(Sphere((0.0, 0.0, mould.apex - RS), RS), stack.offset)
    contacts = forming.build_contacts(stack, tool, v)
    assert len(contacts.walls) == 1 and isinstance(contacts.walls[0].tool, Cylinder)
    problem = forming.build_problem(stack, contacts, v)
    drivers = forming.build_drivers(problem, v)
    out = RunOutput(tmp, comm)
    out.summary.update(steps=[])
    recorder = forming.FormingRecorder(out, problem, drivers, v)
    (forming.run_dynamic if driver == "dynamic" else forming.run_quasi_static)(problem, drivers, recorder, v)
    drivers.destroy()
    return stack, contacts, out.summary["steps"], compat.num_global_dofs(stack.sheet.V)


def errors(stack, contacts, sol):
    """Largest |rho - rho_ref| and |z - z_ref| (mm) over the rays at RADII, the relative contact force error."""
    pts = np.array([[r * math.cos(a), r * math.sin(a), 0.0] for a in ANGLES for r in RADII])
    x = pts + post.point_values(stack.sheet.u, pts)
    exact = sol.at(RADII)
    rho = np.hypot(x[:, 0], x[:, 1]).reshape(len(ANGLES), -1)
    z = (x[:, 2] - stack.z_rim).reshape(len(ANGLES), -1)
    force = contacts.tool.contact_force()
    return {"rho": float(np.abs(rho - exact["rho"]).max()), "z": float(np.abs(z - exact["z"]).max()),
            "force": abs(force[2] / sol.contact_force - 1.0), "force_xy": float(np.hypot(*force[:2]) / force[2])}


# (degree, h): |rho| error, |z| error (mm), relative contact-force error, measured serially
MEASURED = {(1, 16.0): (0.945, 0.961, 1.16e-2), (1, 8.0): (0.126, 0.184, 1.07e-3), (1, 4.0): (0.0490, 0.0471, 7.7e-4),
            (2, 16.0): (0.177, 0.335, 4.03e-3), (2, 8.0): (0.0386, 0.0680, 1.19e-3)}


# (degree, h): the tool's horizontal reaction over its vertical one, measured serially
MEASURED_HORIZONTAL = {(1, 16.0): 4.2e-3, (1, 8.0): 3.5e-4, (1, 4.0): 2.4e-5, (2, 16.0): 1.4e-3, (2, 8.0): 7.5e-5}


@pytest.fixture(scope="module")
def fe(sol, tmp_path_factory):
    out = {}
    for degree, h in MEASURED:
        tmp = tmp_path_factory.mktemp(f"press_p{degree}_{int(h)}")
        stack, contacts, steps, dofs = press(h, degree, tmp)
        assert steps[-1]["net_pressure_MPa"] == pytest.approx(P, rel=1e-12)
        out[degree, h] = {**errors(stack, contacts, sol), "dofs": dofs, "steps": len(steps),
                          "u": post.point_values(stack.sheet.u, np.array([[r, 0.0, 0.0] for r in RADII]))}
    return out


def _rate(e1, e2, h1, h2):
    return math.log(e1 / e2) / math.log(h1 / h2)


@pytest.mark.parametrize("key", sorted(MEASURED))
def test_the_pressed_stack_lies_within_its_measured_error_of_the_reference(fe, key):
    e = fe[key]
    rho, z, force = MEASURED[key]
    assert e["rho"] < 3 * rho and e["z"] < 3 * z and e["force"] < 3 * force, e
    # the tool's horizontal reaction over its vertical one, a measure of the unstructured mesh's asymmetry
    assert e["force_xy"] < 3 * MEASURED_HORIZONTAL[key]


def test_the_pressed_stack_converges_at_second_order(fe):
    """The shape's error falls as h^2 on P1 and P2. Measured: P1 from 16 to 4 mm rate 2.1 in rho and
    2.2 in z (the steps 2.9 and 1.4 in rho, 2.4 and 2.0 in z); P2 from 16 to 8 mm 2.2 in rho and 2.3
    in z. A rate of 1 (a wrong load, or a preform edge the stages misplace) fails. P2 at 8 mm is
    nearer than P1 at 8 mm by 3x in rho."""
    p1 = [fe[1, h] for h in (16.0, 8.0, 4.0)]
    assert _rate(p1[0]["z"], p1[2]["z"], 16.0, 4.0) > 1.7
    assert _rate(p1[0]["rho"], p1[2]["rho"], 16.0, 4.0) > 1.7
    assert _rate(fe[2, 16.0]["z"], fe[2, 8.0]["z"], 16.0, 8.0) > 1.7
    assert _rate(fe[2, 16.0]["rho"], fe[2, 8.0]["rho"], 16.0, 8.0) > 1.7
    assert fe[2, 8.0]["rho"] < 0.5 * fe[1, 8.0]["rho"]


def test_the_dynamic_driver_ends_in_the_same_equilibrium(fe, sol, tmp_path):
    """The scene's default driver (a damped pressure ramp, a hold, then the static equilibrium with the
    contact smoothing narrowed from 0.1 mm) lands where pressure control does: the equilibrium is unique.
    Measured: 6.7e-6 mm apart at P1, 8 mm (the final equilibria's Newton tolerance)."""
    stack, contacts, steps, _ = press(8.0, 1, tmp_path, driver="dynamic")
    assert [s["stage"] for s in steps].count("dynamic") > 10 and steps[-1]["stage"] == "equilibrium"
    u = post.point_values(stack.sheet.u, np.array([[r, 0.0, 0.0] for r in RADII]))
    assert np.abs(u - fe[1, 8.0]["u"]).max() < 2e-5
