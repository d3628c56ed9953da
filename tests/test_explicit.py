"""Explicit central-difference dynamics (fenform.dynamics.ExplicitDynamics).

The prestressed square membrane of test_dynamics.py (neo-Hookean, side L,
pre-stretched equibiaxially by lambda0 on its clamped edges, its (1,1) mode):

(i)   the stable step: 2/omega_max from a dense eigen-solve of M^-1 K (K the tangent
      of the very residual the integrator assembles, M the lumped mass) against the
      power iteration (to 1e-4) and the element-size estimate h_min/c (conservative,
      within a factor 0.6); the integrator blows up (SolverError naming the step and
      time) at 1.02 x the critical step and is stable at 0.98 x;
(ii)  the period of the (1,1) mode against the linear membrane value;
(iii) mass scaling by f scales the stable step by sqrt(f), estimated and measured,
      and a run at 1.9 x the unscaled critical step is stable with f = 4 only.
"""

import math

import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fenform import compat, post
from fenform.dynamics import ExplicitDynamics, lumped_mass, membrane_modulus, stable_time_step
from fenform.kinematics import Sheet
from fenform.materials import FibreMembrane, Ogden
from fenform.solvers import SolverError

L, LAM0, H, RHO = 100.0, 1.1, 1.0, 1.2e-9  # mm, -, mm, t/mm^3
MU = 0.5


def _setup(n, amplitude=0.05, mode=1):
    comm = MPI.COMM_WORLD
    mesh = dolfinx.mesh.create_rectangle(comm, [[0.0, 0.0], [L, L]], [n, n])
    sheet = Sheet(mesh)
    mat = Ogden.neo_hookean(MU, H)
    v = ufl.TestFunction(sheet.V)
    R = ufl.derivative(mat.energy(sheet) * sheet.dx, sheet.u, v)
    mesh.topology.create_connectivity(1, 2)
    edges = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    pre = dolfinx.fem.Function(sheet.V)
    pre.interpolate(lambda x: np.vstack([(LAM0 - 1) * x[0], (LAM0 - 1) * x[1], 0 * x[0]]))
    bc = dolfinx.fem.dirichletbc(pre, dolfinx.fem.locate_dofs_topological(sheet.V, 1, edges))
    k = np.pi * mode / L
    sheet.u.interpolate(lambda x: np.vstack([(LAM0 - 1) * x[0], (LAM0 - 1) * x[1],
                                             amplitude * np.sin(k * x[0]) * np.sin(k * x[1])]))
    return sheet, mat, R, v, [bc]


def _period(mode=1):
    """Linear period of the (m, m) mode (as in test_dynamics.py)."""
    t_nom = H * MU * (LAM0 - LAM0**-5)
    k = np.pi * mode / L
    return 2 * np.pi / np.sqrt(t_nom * 2 * k**2 / (RHO * H) / LAM0)


def _dense_lambda_max(sheet, R, mass, bcs):
    """Largest eigenvalue of M^-1 K on the free dofs by a dense eigen-solve (all rows gathered)."""
    V = sheet.V
    comm = V.mesh.comm
    A = dolfinx.fem.petsc.assemble_matrix(compat.form(ufl.derivative(R, sheet.u, ufl.TrialFunction(V))))
    A.assemble()
    lo, hi = A.getOwnershipRange()
    indptr, cols, vals = A.getValuesCSR()
    n = hi - lo
    fixed = np.zeros(n, dtype=bool)
    for bc in bcs:
        d = compat.bc_dofs(bc)
        fixed[d[d < n]] = True
    rows = [(lo, indptr, cols, vals, mass.x.array[:n].copy(), fixed)]
    rows = [r for part in comm.allgather(rows) for r in part]
    N = A.getSize()[0]
    K = np.zeros((N, N))
    m = np.zeros(N)
    free = np.zeros(N, dtype=bool)
    for lo_r, ip, c, v, mr, fx in rows:
        for i in range(len(ip) - 1):
            K[lo_r + i, c[ip[i]:ip[i + 1]]] = v[ip[i]:ip[i + 1]]
        m[lo_r:lo_r + len(mr)] = mr
        free[lo_r:lo_r + len(fx)] = ~fx
    A.destroy()
    Kf = K[np.ix_(free, free)]
    s = 1.0 / np.sqrt(m[free])
    assert np.abs(Kf - Kf.T).max() <= 1e-10 * np.abs(Kf).max()  # a potential: symmetric tangent
    return float(np.linalg.eigvalsh(s[:, None] * Kf * s[None, :]).max())


@pytest.fixture(scope="module")
def small():
    sheet, mat, R, v, bcs = _setup(6)
    u0 = sheet.u.x.array.copy()
    mass = lumped_mass(sheet, RHO * H)
    lam = _dense_lambda_max(sheet, R, mass, bcs)
    return {"sheet": sheet, "mat": mat, "R": R, "v": v, "bcs": bcs, "u0": u0, "mass": mass,
            "dt_exact": 2.0 / math.sqrt(lam)}


# ------------------------------------------------------------------------------- validation

def test_validation(small):
    s = small
    with pytest.raises(ValueError, match="mass_scaling"):
        ExplicitDynamics(s["sheet"], s["R"], s["v"], s["bcs"], RHO * H, dt=1e-5, mass_scaling=0.5)
    with pytest.raises(ValueError, match="dt"):
        ExplicitDynamics(s["sheet"], s["R"], s["v"], s["bcs"], RHO * H, dt=-1.0)
    with pytest.raises(ValueError, match="lumping"):
        lumped_mass(s["sheet"], RHO * H, "diagonal")
    with pytest.raises(ValueError, match="areal_density"):
        lumped_mass(s["sheet"], 0.0)
    with pytest.raises(TypeError, match="membrane_modulus"):
        membrane_modulus("rubber")
    assert membrane_modulus(Ogden.neo_hookean(MU, 2.0)) == pytest.approx(4 * MU * 2.0)
    # an orthotropic membrane: the fastest wave runs along the fibres, modulus Q11 t (nu12 = 0)
    assert membrane_modulus(FibreMembrane()) == pytest.approx(149.0 * 0.25, rel=1e-6)
    assert membrane_modulus([Ogden(), 3.0]) == pytest.approx(4 * Ogden().mu0 + 3.0)


def test_lumped_mass_total_and_hrz(small):
    s = small
    comm = MPI.COMM_WORLD
    n = s["sheet"].V.dofmap.index_map.size_local * 3
    total = comm.allreduce(float(s["mass"].x.array[:n].sum()), op=MPI.SUM)
    assert total == pytest.approx(3 * RHO * H * L * L, rel=1e-12)
    # P1 triangles: the scaled diagonal of the consistent mass is the row sum
    hrz = lumped_mass(s["sheet"], RHO * H, "hrz")
    assert np.allclose(hrz.x.array, s["mass"].x.array, rtol=1e-12)


# ------------------------------------------------------------------------- (i) stable step

def test_stable_time_step_against_dense_eigensolve(small):
    s = small
    sheet = s["sheet"]
    sheet.u.x.array[:] = s["u0"]
    dyn = ExplicitDynamics(sheet, s["R"], s["v"], s["bcs"], RHO * H, dt=1e-6)
    dt_power = dyn.critical_time_step()
    dt_est = stable_time_step(sheet.mesh, s["mat"], RHO * H, safety=1.0)
    print(f"critical dt: dense {s['dt_exact']:.6g} s, power iteration {dt_power:.6g} s, "
          f"h_min/c {dt_est:.6g} s (ratio {dt_est / s['dt_exact']:.4f})")
    assert dt_power == pytest.approx(s["dt_exact"], rel=1e-4)
    assert 0.6 * s["dt_exact"] < dt_est <= s["dt_exact"]  # conservative, not needlessly so
    # a penalty contact stiffness adds k/rho_A to omega^2
    k = 10.0
    dt_c = stable_time_step(sheet.mesh, s["mat"], RHO * H, contact_stiffness=k, safety=1.0)
    assert (2 / dt_c) ** 2 == pytest.approx((2 / dt_est) ** 2 + k / (RHO * H), rel=1e-12)
    # the default step of the integrator: safety x the estimate
    d2 = ExplicitDynamics(sheet, s["R"], s["v"], s["bcs"], RHO * H, stiffness=s["mat"], safety=0.8)
    assert d2.dt == pytest.approx(0.8 * dt_est, rel=1e-12)


@pytest.mark.parametrize("factor, stable", [(0.98, True), (1.02, False)])
def test_blows_up_just_above_the_critical_step(small, factor, stable):
    s = small
    sheet = s["sheet"]
    sheet.u.x.array[:] = s["u0"]
    dt = factor * s["dt_exact"]
    dyn = ExplicitDynamics(sheet, s["R"], s["v"], s["bcs"], RHO * H, dt=dt)
    t_end = 600 * s["dt_exact"]
    if stable:
        dyn.run(t_end)
        e = dyn.energy_balance()
        print(f"dt = {factor} dt_crit: {dyn.steps} steps, energy error {e['error'] / e['scale']:.2e} of {e['scale']:.3g}")
        assert dyn.steps >= 600
        assert e["error"] < 0.03 * e["scale"]  # measured 0.92 % at 0.98 dt_crit
        assert np.all(np.abs(sheet.u.x.array - s["u0"]) < 0.2)
    else:
        with pytest.raises(SolverError, match=r"unstable at step \d+ \(t = [0-9.e-]+ s, dt = ") as err:
            dyn.run(t_end)
        print(err.value)
        assert dyn.steps < 600


# --------------------------------------------------------------------------------- (ii) period

def test_period_of_the_membrane_mode():
    T = _period(1)
    sheet, mat, R, v, bcs = _setup(16, amplitude=0.05)
    dyn = ExplicitDynamics(sheet, R, v, bcs, RHO * H, stiffness=mat, safety=0.9)
    w, t = [], []

    def record(time):
        w.append(post.point_values(sheet.u, [[L / 2, L / 2, 0.0]])[0, 2])
        t.append(time)

    dyn.run(1.2 * T, on_step=record)
    w, t = np.array(w), np.array(t)
    steps_per_period = T / dyn.dt
    i = int(np.argmax(np.where(t > 0.5 * T, w, -np.inf)))
    y0, y1, y2 = w[i - 1], w[i], w[i + 1]
    t_max = t[i] + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) * dyn.dt
    print(f"period: explicit {t_max:.5g} s ({steps_per_period:.0f} steps/period), linear membrane {T:.5g} s")
    assert steps_per_period > 20
    assert t_max == pytest.approx(T, rel=0.02)


# --------------------------------------------------------------------------- (iii) mass scaling

def test_mass_scaling_scales_the_stable_step(small):
    s = small
    sheet = s["sheet"]
    f = 4.0
    est1 = stable_time_step(sheet.mesh, s["mat"], RHO * H, safety=1.0)
    est4 = stable_time_step(sheet.mesh, s["mat"], RHO * H, safety=1.0, mass_scaling=f)
    assert est4 / est1 == pytest.approx(math.sqrt(f), rel=1e-12)
    sheet.u.x.array[:] = s["u0"]
    d4 = ExplicitDynamics(sheet, s["R"], s["v"], s["bcs"], RHO * H, dt=1e-6, mass_scaling=f)
    crit4 = d4.critical_time_step()
    print(f"critical dt: f = 1 {s['dt_exact']:.6g} s, f = 4 {crit4:.6g} s (ratio {crit4 / s['dt_exact']:.6f})")
    assert crit4 / s["dt_exact"] == pytest.approx(math.sqrt(f), rel=1e-4)
    # a target step: the factor that makes it the (safety x) stable step
    dt_target = 3 * est1
    d = ExplicitDynamics(sheet, s["R"], s["v"], s["bcs"], RHO * H, target_dt=dt_target, stiffness=s["mat"],
                         safety=0.9)
    assert d.dt == dt_target
    assert d.mass_factor == pytest.approx((3 / 0.9) ** 2, rel=1e-12)
    assert d.estimated_time_step() == pytest.approx(dt_target, rel=1e-12)
    # 1.9 x the unscaled critical step: stable with f = 4 (critical 2x), unstable without
    dt = 1.9 * s["dt_exact"]
    d = ExplicitDynamics(sheet, s["R"], s["v"], s["bcs"], RHO * H, dt=dt, mass_scaling=f)
    d.run(400 * dt)
    print(f"mass-scaled at 1.9 dt_crit: energy error {d.energy_error / d.energy_scale:.2e} of the scale")
    assert d.energy_error < 0.03 * d.energy_scale  # measured 0.93 %
    sheet.u.x.array[:] = s["u0"]
    d = ExplicitDynamics(sheet, s["R"], s["v"], s["bcs"], RHO * H, dt=dt)
    with pytest.raises(SolverError, match="unstable at step"):
        d.run(400 * dt)
