"""Constitutive tests of ``fenform.materials`` on homogeneous states (docs/design.md section 3, docs/verification.md).

* ``Ogden``: uniaxial, equibiaxial and pure-shear nominal stresses against the closed forms;
  the tangent at C = I is the linear plane-stress one, smooth near equal stretches,
  continuous across the series switch and accurate below it;
* ``FibreMembrane``: the off-axis modulus and the on-axis constants;
* both energies invariant under rigid rotations; bad parameters refused;
* ``Ogden(relaxed=True)``: the tension-field energy equals the taut energy where
  both principal stresses are tensile, the uniaxial energy (with zero stress
  across) where the membrane wrinkles, zero where it is slack; its tangent has
  no negative stiffness in the wrinkled state (the plain energy's has);
* ``FibreMembrane(compression_factor=r)``: r Q11 E11^2 t/2 in fibre compression.

Every quantity is an assembled scalar form on a small flat mesh, summed over
the ranks, so the file passes serially and under ``mpirun -n 2``. The
deformation is imposed by interpolating u = G X (exact for Lagrange elements);
stresses and tangents are directional derivatives of the energy form in
homogeneous directions du = D X (``ufl.derivative`` with Functions), so one
compiled form per material serves every state and direction.
"""

from __future__ import annotations

import math

import dolfinx.fem
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat, materials
from fenform import reference as ref
from fenform.kinematics import Sheet

# -------------------------------------------------------------------------------------
# helpers
# -------------------------------------------------------------------------------------


def set_linear(f, G):
    """f(X) = G X for a 3x3 matrix G (X = (x, y, 0) on a flat mesh)."""
    G = np.array(G, dtype=float)
    f.interpolate(lambda x: G @ x)
    f.x.scatter_forward()


def rotation(axis, angle):
    """Rotation matrix about ``axis`` by ``angle`` (rad), Rodrigues."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def unit(i, j):
    D = np.zeros((3, 3))
    D[i, j] = 1.0
    return D


#: Homogeneous directions du = D X: stretch x, stretch y, symmetric shear,
#: infinitesimal in-plane rotation, two out-of-plane gradients.
DIRECTIONS = [unit(0, 0), unit(1, 1), unit(0, 1) + unit(1, 0), unit(0, 1) - unit(1, 0), unit(2, 0), unit(2, 1)]

#: Ogden-type materials under test (the default is the one of docs/design.md section 3.3; "treloar" is
#: Ogden's 1972 three-term fit of Treloar's data, with a negative exponent; "neg8" a
#: two-term fit with a strongly negative one).
OGDEN_MATERIALS = {
    "ogden": materials.Ogden(),
    "neo": materials.Ogden(mu=(0.1517,), alpha=(2.0,)),  # neo-Hookean: W = H mu/2 (I1 - 3)
    "treloar": materials.Ogden(mu=(0.63, 0.0012, -0.01), alpha=(1.3, 5.0, -2.0), thickness=0.7),
    "neg8": materials.Ogden(mu=(0.5, -0.02), alpha=(2.5, -8.0)),
}


class Homogeneous:
    """A flat unit-square P1 sheet with compiled energy forms W, dW[du1], d2W[du1, du2]."""

    def __init__(self, mesh):
        self.comm = mesh.comm
        self.theta = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))  # fibre angle
        self.sheet = Sheet(mesh, degree=1, fibre=self.theta)
        V = self.sheet.V
        self.u = self.sheet.u
        self.du1 = dolfinx.fem.Function(V)
        self.du2 = dolfinx.fem.Function(V)
        dx = self.sheet.dx
        self.area = self.assemble(compat.form(dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0)) * dx))
        # fibre membrane with its parameters as Constants (one form for all cases)
        self.fibre_t = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))
        self.fibre_Q = [dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0)) for _ in range(4)]
        C = self.sheet.C()
        m = 0.5 * ufl.tr(C)
        self.x_form = compat.form((1.0 - ufl.det(C) / m**2) * dx)  # the series variable x
        self._forms = {}
        self._energy = {}

    def assemble(self, form):
        return self.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)

    def set_fibre_material(self, mat: materials.FibreMembrane):
        self.fibre_t.value = mat.thickness
        for c, q in zip(self.fibre_Q, mat.stiffness()):
            c.value = q

    def energy(self, name):
        if name not in self._energy:
            if name == "fibre":
                W = materials.FibreMembrane().energy_of_E(self.sheet.E(), self.sheet.a0, self.sheet.b0,
                                                          self.fibre_t, self.fibre_Q)
            else:
                W = OGDEN_MATERIALS[name].energy(self.sheet)
            self._energy[name] = W
        return self._energy[name]

    def forms(self, name):
        """(W, dW[du1], d2W[du1, du2]) compiled for material ``name``."""
        if name not in self._forms:
            Pi = self.energy(name) * self.sheet.dx
            dPi = ufl.derivative(Pi, self.u, self.du1)
            d2Pi = ufl.derivative(dPi, self.u, self.du2)
            self._forms[name] = tuple(compat.form(f) for f in (Pi, dPi, d2Pi))
        return self._forms[name]

    # -- evaluations at the current u, per unit reference area ---------------------------
    def W(self, name):
        return self.assemble(self.forms(name)[0]) / self.area

    def dW(self, name, D):
        set_linear(self.du1, D)
        return self.assemble(self.forms(name)[1]) / self.area

    def gradient(self, name, dirs=DIRECTIONS):
        return np.array([self.dW(name, D) for D in dirs])

    def hessian(self, name, dirs=DIRECTIONS):
        n = len(dirs)
        K = np.zeros((n, n))
        for i in range(n):
            set_linear(self.du1, dirs[i])
            for j in range(i, n):
                set_linear(self.du2, dirs[j])
                K[i, j] = K[j, i] = self.assemble(self.forms(name)[2]) / self.area
        return K

    def x(self):
        return self.assemble(self.x_form) / self.area


@pytest.fixture(scope="module")
def hom(unit_square):
    return Homogeneous(unit_square)


def _rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b))


# -------------------------------------------------------------------------------------
# 1. homogeneous states against the closed forms of docs/design.md section 3.3
# -------------------------------------------------------------------------------------

#: 0.7 ... 3, avoiding 1 (zero stress) but coming close to it on both sides
#: (1 +- 0.005 and 1 +- 0.01 are on the series branch of materials.py for uniaxial stretch).
STRETCHES = [0.7, 0.8, 0.9, 0.97, 0.99, 0.995, 1.005, 1.01, 1.03, 1.1, 1.3, 1.5, 2.0, 2.5, 3.0]

LOAD_CASES = {
    "uniaxial": (lambda lam: lam**-0.5, ref.ogden_uniaxial_nominal),
    "equibiaxial": (lambda lam: lam, ref.ogden_equibiaxial_nominal),
    "pure_shear": (lambda lam: 1.0, ref.ogden_pure_shear_nominal),
}


def _lateral_pure_shear(lam, mu, alpha):
    """dW/dlambda2 at (lam, 1): the lateral nominal stress that keeps lambda2 = 1."""
    return sum(2 * m / a * (1.0 - lam**-a) for m, a in zip(mu, alpha))


@pytest.mark.parametrize("name", ["ogden", "neo"])
@pytest.mark.parametrize("case", sorted(LOAD_CASES))
def test_ogden_homogeneous_nominal_stress(hom, name, case):
    mat = OGDEN_MATERIALS[name]
    lateral, closed_form = LOAD_CASES[case]
    H = mat.thickness
    err1 = err2 = 0.0
    for lam in STRETCHES:
        lam2 = lateral(lam)
        set_linear(hom.u, np.diag([lam - 1.0, lam2 - 1.0, 0.0]))
        P1, P2, P31 = (hom.dW(name, D) / H for D in (unit(0, 0), unit(1, 1), unit(2, 0)))
        expected = float(closed_form(lam, mat.mu, mat.alpha))
        err1 = max(err1, abs(P1 - expected) / abs(expected))
        if case == "uniaxial":  # the lateral stretch lam^-1/2 is the one with zero lateral stress
            assert abs(P2) <= 1e-11 * abs(P1), (lam, P1, P2)
        elif case == "equibiaxial":
            assert P2 == pytest.approx(P1, rel=1e-12)
        else:
            P2_expected = _lateral_pure_shear(lam, mat.mu, mat.alpha)
            err2 = max(err2, abs(P2 - P2_expected) / abs(P2_expected))
        assert abs(P31) <= 1e-14 * abs(P1)  # no out-of-plane force in a flat state
    print(f"{name} {case}: max rel error P1 {err1:.1e}, lateral {err2:.1e}")
    assert err1 < 1e-10
    assert err2 < 1e-10


def test_ogden_default_values_at_1p5(hom):
    """The numbers quoted in docs/design.md section 3.3 (193.9, 223.8, 210.3 kPa at lambda = 1.5)."""
    got = []
    for case in ("uniaxial", "equibiaxial", "pure_shear"):
        set_linear(hom.u, np.diag([0.5, LOAD_CASES[case][0](1.5) - 1.0, 0.0]))
        got.append(hom.dW("ogden", unit(0, 0)) * 1e3)  # kPa (H = 1 mm)
    assert got == pytest.approx([193.9, 223.8, 210.3], abs=0.05)


# -------------------------------------------------------------------------------------
# 2. tangent at C = I, and a tangent that is not noisy near equal stretches
# -------------------------------------------------------------------------------------


def _linear_plane_stress_hessian(mu0, H, dirs=DIRECTIONS):
    """Hessian of H mu0 (eps:eps + (tr eps)^2), eps = sym of the in-plane 2x2 block of D."""
    eps = [0.5 * (D[:2, :2] + D[:2, :2].T) for D in dirs]
    return np.array([[2 * H * mu0 * (np.sum(a * b) + np.trace(a) * np.trace(b)) for b in eps] for a in eps])


@pytest.mark.parametrize("name", sorted(OGDEN_MATERIALS))
def test_ogden_tangent_at_identity(hom, name):
    mat = OGDEN_MATERIALS[name]
    set_linear(hom.u, np.zeros((3, 3)))
    K = hom.hessian(name)
    K_lin = _linear_plane_stress_hessian(mat.mu0, mat.thickness)
    err = _rel(K, K_lin)
    print(f"{name}: tangent at C = I, rel error {err:.1e}")
    assert err < 1e-8
    # the stress-free reference: zero gradient, no out-of-plane or rotational stiffness
    assert np.max(np.abs(hom.gradient(name))) < 1e-14 * mat.mu0
    assert np.max(np.abs(K[3:, :])) < 1e-14 * mat.mu0


def _near_equal_stretch_gradient(x, m=1.1, psi=0.3, phi=0.2):
    """G = F - I with C = Q diag(m (1 + sqrt x), m (1 - sqrt x)) Q^T (so 1 - det C/(tr C/2)^2 = x),
    followed by an in-plane rotation: a general, non-diagonal C."""
    c1, c2 = m * (1 + math.sqrt(x)), m * (1 - math.sqrt(x))
    F = rotation((0, 0, 1), phi) @ np.diag([math.sqrt(c1), math.sqrt(c2), 1.0]) @ rotation((0, 0, 1), psi).T
    return F - np.eye(3)


def _fd_hessian(hom, name, G0, h=1e-5):
    """Central finite difference of the assembled gradient."""
    K = np.zeros((len(DIRECTIONS), len(DIRECTIONS)))
    for j, D in enumerate(DIRECTIONS):
        set_linear(hom.u, G0 + h * D)
        gp = hom.gradient(name)
        set_linear(hom.u, G0 - h * D)
        gm = hom.gradient(name)
        K[:, j] = (gp - gm) / (2 * h)
    set_linear(hom.u, G0)
    return K


def test_ogden_tangent_smooth_near_equal_stretches(hom):
    """Tiny unequal stretches, x from 1e-12 to 1e-1, both sides of the series switch."""
    switch = materials._SERIES_SWITCH
    name = "ogden"
    set_linear(hom.u, _near_equal_stretch_gradient(0.0))
    K_eq = hom.hessian(name)  # equal stretches sqrt(1.1): x = 0
    xs = [1e-12, 1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 5e-4, 2e-3, 1e-2, 1e-1]
    rates, fd_err = [], []
    for x in xs:
        G0 = _near_equal_stretch_gradient(x)
        set_linear(hom.u, G0)
        assert hom.x() == pytest.approx(x, rel=1e-3, abs=1e-15)
        K = hom.hessian(name)
        fd_err.append(_rel(K, _fd_hessian(hom, name, G0)))
        rates.append((K - K_eq) / math.sqrt(x))  # the tangent varies like sqrt(x) (stretch difference)
    print("tangent vs finite difference:", " ".join(f"{e:.1e}" for e in fd_err))
    assert max(fd_err) < 1e-8
    # (K(x) - K(0))/sqrt(x) converges as x -> 0: a noisy or regularised tangent (eps added
    # to the discriminant) would blow up or stall here at small x
    r0 = rates[0]
    dev = [np.max(np.abs(r - r0)) / np.max(np.abs(r0)) for r in rates]
    print("(K(x) - K(0))/sqrt(x) relative deviation:", " ".join(f"{d:.1e}" for d in dev))
    for x, d in zip(xs, dev):
        if x <= 1e-2:
            assert d <= 10 * math.sqrt(x), (x, d)
    assert xs[0] < switch < xs[-1]


def test_ogden_continuous_across_series_switch(hom):
    switch = materials._SERIES_SWITCH
    name = "ogden"
    values = []
    for x in (switch * (1 - 1e-9), switch * (1 + 1e-9)):
        set_linear(hom.u, _near_equal_stretch_gradient(x))
        values.append((hom.x(), hom.W(name), hom.gradient(name), hom.hessian(name)))
    (x_lo, W_lo, g_lo, K_lo), (x_hi, W_hi, g_hi, K_hi) = values
    assert x_lo < switch < x_hi  # the two states really are on the two branches
    errs = (abs(W_hi - W_lo) / abs(W_lo), _rel(g_hi, g_lo), _rel(K_hi, K_lo))
    print("jump across the switch (W, dW, d2W): " + " ".join(f"{e:.1e}" for e in errs))
    assert max(errs) < 1e-9


def _ogden_W11(l1, l2, mu, alpha):
    """d2W/dlambda1^2 of the incompressible Ogden membrane (per unit thickness)."""
    return sum(2 * m / a * ((a - 1) * l1 ** (a - 2) + (a + 1) * l1 ** (-a - 2) * l2**-a) for m, a in zip(mu, alpha))


@pytest.mark.parametrize("name", ["treloar", "neg8"])
def test_ogden_series_accuracy_below_switch(hom, name):
    """Pure shear (lam, 1) with x just below the switch, lam > 1 and lam < 1: stress dW/dlam1
    and tangent d2W/dlam1^2 against the closed forms. Passes for the default parameters
    (the tiny mu2 hides the truncation of the alpha2 = 0.81 term), not for these."""
    mat = OGDEN_MATERIALS[name]
    switch = materials._SERIES_SWITCH
    errP, errK = [], []
    for sgn in (1.0, -1.0):
        r = sgn * math.sqrt(switch * (1 - 1e-3))
        lam = math.sqrt((1 + r) / (1 - r))  # pure shear (lam, 1) has x = r^2
        set_linear(hom.u, np.diag([lam - 1.0, 0.0, 0.0]))
        assert hom.x() < switch
        P = hom.dW(name, unit(0, 0)) / mat.thickness
        errP.append(abs(P / ref.ogden_pure_shear_nominal(lam, mat.mu, mat.alpha) - 1.0))
        K11 = hom.hessian(name, [unit(0, 0)])[0, 0] / mat.thickness
        errK.append(abs(K11 / _ogden_W11(lam, 1.0, mat.mu, mat.alpha) - 1.0))
    print(f"{name}: below the switch, stress error {max(errP):.1e}, tangent error {max(errK):.1e}")
    assert max(errP) < 1e-11
    assert max(errK) < 1e-11


# -------------------------------------------------------------------------------------
# 3. fibre membrane: off-axis modulus
# -------------------------------------------------------------------------------------

#: engineering strains (eps_xx, eps_yy, gamma_xy) as homogeneous directions
VOIGT = [unit(0, 0), unit(1, 1), 0.5 * (unit(0, 1) + unit(1, 0))]


@pytest.mark.parametrize("nu12", [0.0, 0.3])
def test_fibre_membrane_off_axis_modulus(hom, nu12):
    mat = materials.FibreMembrane(nu12=nu12)
    hom.set_fibre_material(mat)
    set_linear(hom.u, np.zeros((3, 3)))
    errs = []
    for deg in range(0, 91, 15):
        th = math.radians(deg)
        hom.theta.value = th
        A = hom.hessian("fibre", VOIGT) / mat.thickness  # in-plane stiffness Q-bar, MPa
        E_x = 1.0 / np.linalg.inv(A)[0, 0]  # uniaxial stress in x: other strains free
        c, s = math.cos(th), math.sin(th)
        E_th = 1.0 / (c**4 / mat.E1 + (1 / mat.G12 - 2 * mat.nu12 / mat.E1) * s**2 * c**2 + s**4 / mat.E2)
        errs.append(abs(E_x - E_th) / E_th)
    hom.theta.value = 0.0
    print(f"nu12 = {nu12}: off-axis modulus rel errors", " ".join(f"{e:.1e}" for e in errs))
    assert max(errs) < 1e-10


def test_fibre_membrane_on_axis_constants(hom):
    """theta = 0: E1, E2, G12 and nu12 recovered from the compliance."""
    mat = materials.FibreMembrane(E1=149.0, E2=10.0, G12=5.0, nu12=0.3)
    hom.set_fibre_material(mat)
    hom.theta.value = 0.0
    set_linear(hom.u, np.zeros((3, 3)))
    S = np.linalg.inv(hom.hessian("fibre", VOIGT) / mat.thickness)
    got = [1 / S[0, 0], 1 / S[1, 1], 1 / S[2, 2], -S[0, 1] / S[0, 0]]
    assert got == pytest.approx([149.0, 10.0, 5.0, 0.3], rel=1e-12)
    assert abs(S[0, 2]) < 1e-15 and abs(S[1, 2]) < 1e-15


# -------------------------------------------------------------------------------------
# 4. rigid rotations
# -------------------------------------------------------------------------------------

#: a homogeneous stretch + shear with an out-of-plane component, F0 = I + G0
G0_ROT = np.array([[0.3, 0.15, 0.0], [-0.05, -0.1, 0.0], [0.2, -0.1, 0.0]])

ROTATIONS = {
    "z37": rotation((0, 0, 1), math.radians(37)),
    "inplane_axis70": rotation((math.cos(0.4), math.sin(0.4), 0), math.radians(70)),
    "both": rotation((0, 0, 1), math.radians(-50)) @ rotation((1, -2, 0), math.radians(70)),
}


@pytest.fixture(scope="module")
def pointwise(hom):
    """DG0 evaluations of the current fibre and normal (compiled once)."""
    mesh = hom.sheet.mesh
    Q = compat.function_space(mesh, "DG", 0, (3,))
    out = {}
    for key, expr in (("fibre", hom.sheet.fibre()), ("normal", hom.sheet.normal())):
        out[key] = (compat.expression(expr, Q), dolfinx.fem.Function(Q))
    return out


def _evaluate(pointwise, key):
    expr, f = pointwise[key]
    f.interpolate(expr)
    n_local = f.function_space.dofmap.index_map.size_local
    return f.x.array.reshape(-1, 3)[:n_local].copy()


@pytest.mark.parametrize("rot", sorted(ROTATIONS))
def test_rigid_rotation_invariance(hom, pointwise, rot):
    R = ROTATIONS[rot]
    hom.theta.value = 0.4
    hom.set_fibre_material(materials.FibreMembrane(nu12=0.3))
    names = ("ogden", "fibre")
    states = {}
    for key, G in (("F0", G0_ROT), ("RF0", R @ (np.eye(3) + G0_ROT) - np.eye(3))):
        set_linear(hom.u, G)
        Ddirs = DIRECTIONS if key == "F0" else [R @ D for D in DIRECTIONS]
        states[key] = dict(
            W={n: hom.W(n) for n in names},
            dW={n: hom.gradient(n, Ddirs) for n in names},  # P : D, with D -> R D: P -> R P
            fibre=_evaluate(pointwise, "fibre"),
            normal=_evaluate(pointwise, "normal"),
        )
    hom.theta.value = 0.0
    s0, s1 = states["F0"], states["RF0"]
    for n in names:
        assert s0["W"][n] > 1e-3  # a deformed state, not a trivial one
        errW = abs(s1["W"][n] - s0["W"][n]) / s0["W"][n]
        errP = _rel(s1["dW"][n], s0["dW"][n])
        print(f"{rot} {n}: energy {errW:.1e}, stress {errP:.1e}")
        assert errW < 1e-13
        assert errP < 1e-12
    assert np.max(np.abs(s1["fibre"] - s0["fibre"] @ R.T), initial=0.0) < 1e-13
    assert np.max(np.abs(s1["normal"] - s0["normal"] @ R.T), initial=0.0) < 1e-13
    # the unrotated fibre is F0 a0 / |F0 a0|, a0 at 0.4 rad from x
    a = (np.eye(3) + G0_ROT) @ np.array([math.cos(0.4), math.sin(0.4), 0.0])
    assert np.max(np.abs(s0["fibre"] - a / np.linalg.norm(a)), initial=0.0) < 1e-14


# -------------------------------------------------------------------------------------
# 5. the relaxed (tension-field) Ogden energy; the fibre compression factor
# -------------------------------------------------------------------------------------


def _set_stretch(f, l1, l2):
    f.interpolate(lambda x: np.vstack([(l1 - 1.0) * x[0], (l2 - 1.0) * x[1], 0 * x[0]]))
    f.x.scatter_forward()


class Energy:
    """W, dW[du] and d2W[du1, du2] per unit area of a homogeneous state u = diag(l1 - 1, l2 - 1) X."""

    def __init__(self, mesh, W_of):
        self.comm = mesh.comm
        self.sheet = Sheet(mesh, degree=1, fibre=0.0)
        V = self.sheet.V
        self.du1, self.du2 = dolfinx.fem.Function(V), dolfinx.fem.Function(V)
        Pi = W_of(self.sheet) * self.sheet.dx
        dPi = ufl.derivative(Pi, self.sheet.u, self.du1)
        self.forms = [compat.form(f) for f in (Pi, dPi, ufl.derivative(dPi, self.sheet.u, self.du2))]
        one = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))
        self.area = self._sum(compat.form(one * self.sheet.dx))

    def _sum(self, form):
        return self.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)

    def at(self, l1, l2):
        _set_stretch(self.sheet.u, l1, l2)
        return self

    def W(self):
        return self._sum(self.forms[0]) / self.area

    def dW(self, D):
        self.du1.interpolate(lambda x: np.asarray(D, float) @ x)
        return self._sum(self.forms[1]) / self.area

    def hessian(self, dirs):
        K = np.zeros((len(dirs), len(dirs)))
        for i, Di in enumerate(dirs):
            self.du1.interpolate(lambda x, D=Di: np.asarray(D, float) @ x)
            for j, Dj in enumerate(dirs):
                self.du2.interpolate(lambda x, D=Dj: np.asarray(D, float) @ x)
                K[i, j] = self._sum(self.forms[2]) / self.area
        return 0.5 * (K + K.T)


#: DIRECTIONS without the in-plane rotation
DIRS = [unit(0, 0), unit(1, 1), unit(0, 1) + unit(1, 0), unit(2, 0), unit(2, 1)]
MAT = materials.Ogden()


def _W_uniaxial(l2, mat=MAT):
    """Closed-form uniaxial energy at stretch lambda = l2 (natural width lambda^-1/2)."""
    return mat.thickness * sum(2 * m / a**2 * (l2**a + 2 * l2 ** (-a / 2) - 3) for m, a in zip(mat.mu, mat.alpha))


@pytest.fixture(scope="module")
def ogden_pair(unit_square):
    plain = Energy(unit_square, lambda s: materials.Ogden().energy(s))
    relaxed = Energy(unit_square, lambda s: materials.Ogden(relaxed=True).energy(s))
    return plain, relaxed


def test_relaxed_ogden_taut_state_is_the_plain_energy(ogden_pair):
    plain, relaxed = ogden_pair
    for l1, l2 in [(1.0, 1.0), (1.2, 1.2), (1.1, 1.4), (0.95, 1.3)]:
        assert relaxed.at(l1, l2).W() == pytest.approx(plain.at(l1, l2).W(), rel=1e-12, abs=1e-15)
    # the first tangent (C = I) is the full elastic one, not the relaxed rank-one one
    Kp, Kr = plain.at(1.0, 1.0).hessian(DIRS), relaxed.at(1.0, 1.0).hessian(DIRS)
    assert np.allclose(Kr, Kp, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("lam", [1.2, 1.5, 2.0])
def test_relaxed_ogden_wrinkled_state_is_the_tension_field(ogden_pair, lam):
    plain, relaxed = ogden_pair
    across = 0.8 * lam**-0.5  # narrower than the natural width: wrinkles
    r = relaxed.at(across, lam)
    assert r.W() == pytest.approx(_W_uniaxial(lam), rel=1e-10)
    # the stress across the tension field is zero, along it the uniaxial nominal stress
    assert abs(r.dW(unit(0, 0))) < 1e-12
    assert r.dW(unit(1, 1)) == pytest.approx(ref.ogden_uniaxial_nominal(lam, MAT.mu, MAT.alpha) * MAT.thickness,
                                             rel=1e-9)
    # no negative stiffness in the wrinkled state; the plain energy has some (it would buckle)
    assert np.linalg.eigvalsh(r.hessian(DIRS)).min() > -1e-12
    assert np.linalg.eigvalsh(plain.at(across, lam).hessian(DIRS)).min() < -1e-4


def test_relaxed_ogden_continuous_at_the_wrinkling_boundary_and_slack(ogden_pair):
    plain, relaxed = ogden_pair
    lam = 1.5
    for f in (1 - 1e-7, 1 + 1e-7):  # either side of the natural width
        assert relaxed.at(f * lam**-0.5, lam).W() == pytest.approx(_W_uniaxial(lam), rel=1e-6)
    assert relaxed.at(0.9, 0.95).W() == 0.0  # both stretches below the natural ones: slack
    # far narrower than the natural width, the tension field still carries the larger stretch
    for l1, l2 in [(0.3, 1.5), (0.825, 1.1)]:
        assert relaxed.at(l1, l2).W() == pytest.approx(_W_uniaxial(l2), rel=1e-10)
    assert plain.at(0.9, 0.95).W() > 0


def test_fibre_compression_factor(unit_square):
    r = 0.01
    mat = materials.FibreMembrane(compression_factor=r)
    e = Energy(unit_square, lambda s: mat.energy(s))
    Q11, _, Q22, _ = mat.stiffness()
    for l1, l2, factor in [(0.98, 1.0, r), (1.02, 1.0, 1.0)]:
        E11 = 0.5 * (l1**2 - 1)
        assert e.at(l1, l2).W() == pytest.approx(0.5 * mat.thickness * factor * Q11 * E11**2, rel=1e-12)
    E22 = 0.5 * (0.97**2 - 1)
    assert e.at(1.0, 0.97).W() == pytest.approx(0.5 * mat.thickness * r * Q22 * E22**2, rel=1e-12)
    with pytest.raises(ValueError, match="compression_factor"):
        materials.FibreMembrane(compression_factor=0.0)


def test_fibre_compression_limit(unit_square):
    """compression_limit s_c: the fibre term is Q11 E11^2 / 2 down to E11 = -e_c = -s_c / Q11,
    beyond it the stress is -s_c + r Q11 (E11 + e_c) (C1 at -e_c); tension is unchanged and the
    transverse compression has the factor r."""
    r, sc = 0.05, 2.0
    mat = materials.FibreMembrane(compression_factor=r, compression_limit=sc)
    e = Energy(unit_square, lambda s: mat.energy(s))
    Q11, _, Q22, _ = mat.stiffness()
    ec, t = sc / Q11, mat.thickness

    def fibre(E11):
        d = E11 + ec
        return 0.5 * t * (Q11 * E11**2 if d >= 0 else Q11 * ec**2 - 2 * sc * d + r * Q11 * d**2)

    for l1 in (0.999, np.sqrt(1 - 2 * ec) + 1e-9, np.sqrt(1 - 2 * ec) - 1e-9, 0.97, 0.9, 1.01):
        E11 = 0.5 * (l1**2 - 1)
        assert e.at(l1, 1.0).W() == pytest.approx(fibre(E11), rel=1e-12), l1
    # the stress beyond the limit: dW/dE11 = t (-s_c + r Q11 (E11 + e_c)) (central difference)
    for E11 in (-0.05, -0.2):
        h = 1e-6
        dW = (e.at(np.sqrt(1 + 2 * (E11 + h)), 1.0).W() - e.at(np.sqrt(1 + 2 * (E11 - h)), 1.0).W()) / (2 * h)
        assert dW == pytest.approx(t * (-sc + r * Q11 * (E11 + ec)), rel=1e-6)
    E22 = 0.5 * (0.97**2 - 1)
    assert e.at(1.0, 0.97).W() == pytest.approx(0.5 * t * r * Q22 * E22**2, rel=1e-12)
    with pytest.raises(ValueError, match="compression_limit"):
        materials.FibreMembrane(compression_limit=0.0)


# -------------------------------------------------------------------------------------
# 7. parameter validation
# -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "factory, match",
    [
        (lambda: materials.Ogden(mu=(1,), alpha=(0,)), "alpha"),
        (lambda: materials.Ogden(mu=(1, 2), alpha=(1,)), "alpha"),
        (lambda: materials.Ogden(mu=(0.1,), alpha=(-2.0,)), r"mu\[0\]"),
        (lambda: materials.Ogden(mu=(), alpha=()), "mu"),
        (lambda: materials.Ogden(mu=(0.1, -0.3), alpha=(2.0, -2.0)), "sum"),
        (lambda: materials.Ogden(thickness=0), "thickness"),
        (lambda: materials.Ogden(thickness=float("nan")), "thickness"),
        (lambda: materials.FibreMembrane(E1=-1), "E1"),
        (lambda: materials.FibreMembrane(E2=0.0), "E2"),
        (lambda: materials.FibreMembrane(G12=float("inf")), "G12"),
        (lambda: materials.FibreMembrane(thickness=0), "thickness"),
        (lambda: materials.FibreMembrane(nu12=4.0), "nu12"),
    ],
)
def test_parameter_validation(factory, match):
    with pytest.raises(ValueError, match=match):
        factory()


def test_valid_parameters_accepted():
    assert materials.Ogden().mu0 == pytest.approx(0.150904 + 0.000813392, rel=1e-15)
    assert materials.FibreMembrane(nu12=0.3).stiffness()[1] == pytest.approx(0.3 * 10 / (1 - 0.09 * 10 / 149))


def test_numpy_scalar_parameters_accepted():
    assert materials.FibreMembrane(E1=np.float32(149.0), thickness=np.int64(1)).E1 == 149.0
