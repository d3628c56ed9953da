"""Generalized-alpha on a freely vibrating prestressed membrane.

A square Ogden membrane, side L, pre-stretched equibiaxially by lambda0 on its
clamped edges, vibrates out of plane in its (1,1) mode. With rho_inf = 1 (the
trapezoidal rule) the total energy (kinetic + strain) is conserved: its drift
over 100 periods must stay below 1e-3 of the vibration energy. The period is
checked against the membrane's linear frequency, and with rho_inf < 1 a mode
that the time step cannot resolve decays, while with rho_inf = 1 it does not.
"""

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fenform import compat
from fenform.dynamics import Dynamic, GeneralizedAlpha
from fenform.kinematics import Sheet
from fenform.materials import Ogden

L, LAM0, H, RHO = 100.0, 1.1, 1.0, 1.2e-9  # mm, -, mm, t/mm^3
MU = 0.5


def _setup(n, rho_inf, dt, mode, amplitude, predictor="acceleration"):
    comm = MPI.COMM_WORLD
    mesh = dolfinx.mesh.create_rectangle(comm, [[0.0, 0.0], [L, L]], [n, n])
    sheet = Sheet(mesh)
    mat = Ogden.neo_hookean(MU, H)
    W = mat.energy(sheet) * sheet.dx
    v = ufl.TestFunction(sheet.V)
    R = ufl.derivative(W, sheet.u, v)
    mesh.topology.create_connectivity(1, 2)
    edges = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    pre = dolfinx.fem.Function(sheet.V)
    pre.interpolate(lambda x: np.vstack([(LAM0 - 1) * x[0], (LAM0 - 1) * x[1], 0 * x[0]]))
    dofs = dolfinx.fem.locate_dofs_topological(sheet.V, 1, edges)
    bc = dolfinx.fem.dirichletbc(pre, dofs)
    bc0 = dolfinx.fem.dirichletbc(np.zeros(3), dofs, sheet.V)
    k = np.pi * mode / L
    sheet.u.interpolate(lambda x: np.vstack([(LAM0 - 1) * x[0], (LAM0 - 1) * x[1],
                                             amplitude * np.sin(k * x[0]) * np.sin(k * x[1])]))
    dyn = Dynamic(sheet, R, v, [bc], RHO * H, dt, rho_inf=rho_inf, prefix=f"dyn{mode}_",
                  options={"snes_rtol": 1e-10, "snes_atol": 1e-13, "snes_linesearch_type": "basic"},
                  predictor=predictor)
    dyn.initial_acceleration([bc0])
    energy = compat.form(W + dyn.kinetic_energy_form())
    sheet_pre = Sheet(mesh)
    sheet_pre.u.interpolate(pre)
    e_flat = comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(mat.energy(sheet_pre) * sheet_pre.dx)), op=MPI.SUM)
    return sheet, dyn, energy, e_flat


def _total(energy):
    return MPI.COMM_WORLD.allreduce(dolfinx.fem.assemble_scalar(energy), op=MPI.SUM)


def _period(mode):
    """Linear period of the (m, m) mode: tension T = H mu (lam0^2 - lam0^-4)/lam0 per current
    length (neo-Hookean equibiaxial), in reference quantities: omega^2 = T_nom k^2 2 / (rho H)."""
    t_nom = H * MU * (LAM0 - LAM0**-5)  # nominal membrane tension, N/mm (Abaqus: dW/dlam for W=mu/2(I1-3))
    k = np.pi * mode / L
    omega = np.sqrt(t_nom * 2 * k**2 / (RHO * H) / LAM0)
    return 2 * np.pi / omega


def test_parameters():
    g = GeneralizedAlpha(1.0)
    assert (g.alpha_m, g.alpha_f, g.gamma, g.beta) == (0.5, 0.5, 0.5, 0.25)
    g = GeneralizedAlpha(0.5)
    assert g.gamma == pytest.approx(0.5 - g.alpha_m + g.alpha_f)
    with pytest.raises(ValueError, match="rho_inf"):
        GeneralizedAlpha(1.5)


def test_energy_conserved_over_100_periods():
    T = _period(1)
    steps_per_period = 20
    sheet, dyn, energy, e_flat = _setup(8, 1.0, T / steps_per_period, 1, 0.5)
    e0 = _total(energy)
    e_vib = e0 - e_flat
    drift, ke_max = 0.0, 0.0
    assert dyn.current_kinetic_energy() == 0.0  # released from rest
    for n in range(100 * steps_per_period):
        dyn.step()
        if n < steps_per_period:  # the first period: all of the vibration energy is kinetic at its peaks
            ke_max = max(ke_max, dyn.current_kinetic_energy())
        if n % steps_per_period == steps_per_period - 1:
            drift = max(drift, abs(_total(energy) - e0) / e_vib)
    print(f"period {T:.4g} s, vibration energy {e_vib:.4g}, max drift {drift:.2e}, kinetic peak {ke_max:.4g}")
    assert e_vib > 0
    assert drift < 1e-3
    # the peaks sampled within half a step (omega dt / 2 = pi / 20): at least cos^2(pi / 20) = 0.976
    assert 0.97 * e_vib < ke_max <= e_vib * (1 + 1e-3)


def test_period_matches_linear_membrane():
    T = _period(1)
    steps = 40
    sheet, dyn, energy, e_flat = _setup(16, 1.0, T / steps, 1, 0.05)
    # the centre deflection of the (1,1) mode: cos(omega t); find its first return to the top
    from fenform import post

    w = []
    for n in range(int(1.2 * steps)):
        dyn.step()
        w.append(post.point_values(sheet.u, [[L / 2, L / 2, 0.0]])[0, 2])
    w = np.array(w)
    i = int(np.argmax(w[steps // 2:])) + steps // 2  # the maximum after half a period
    # parabola through the three points around the maximum
    y0, y1, y2 = w[i - 1], w[i], w[i + 1]
    shift = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
    t_max = (i + 1 + shift) * T / steps
    print(f"period: computed {t_max:.5g}, linear membrane {T:.5g}")
    # spatial (P1, 16x16) and temporal (40 steps, trapezoidal: -(omega dt)^2/12) errors ~ 1 %
    assert t_max == pytest.approx(T, rel=0.02)


@pytest.mark.parametrize("rho_inf, decays", [(1.0, False), (0.5, True)])
def test_unresolved_mode_decays_only_with_dissipation(rho_inf, decays):
    mode = 5
    T = _period(mode)
    sheet, dyn, energy, e_flat = _setup(16, rho_inf, 3 * T, mode, 0.05)  # 3 periods per step: unresolved
    e0 = _total(energy) - e_flat
    for _ in range(10):
        dyn.step()
    ratio = (_total(energy) - e_flat) / e0
    print(f"rho_inf = {rho_inf}: energy ratio after 10 steps {ratio:.3g}")
    if decays:
        assert ratio < 0.05
    else:
        assert ratio > 0.9


def test_predictors_change_the_start_not_the_step():
    """The predictor is only Newton's first iterate: ten steps of the vibrating membrane from
    the constant-acceleration, constant-velocity and constant-displacement guesses end at the
    same state (to the solver's tolerance). For this smooth motion (omega dt = 2 pi / 20) the
    guesses miss the step's answer by ~ omega A dt (last state), omega^2 A dt^2 / 2 (velocity)
    and beta dt^2 (a_{n+1} - a_n) ~ omega^3 A dt^3 / 4 (acceleration; beta = 1/4): ratios of
    2 / (omega dt) = 6.4 each (measured on the first residuals: 6.1 and 6.2)."""
    comm = MPI.COMM_WORLD
    T = _period(1)
    states, first = {}, {}
    for predictor in Dynamic.PREDICTORS:
        sheet, dyn, _, _ = _setup(8, 1.0, T / 20, 1, 0.5, predictor=predictor)
        norms = []
        dyn.problem.snes.setMonitor(lambda snes, it, norm: norms.append(norm) if it == 0 else None)
        for _ in range(10):
            dyn.step()
        states[predictor], first[predictor] = sheet.u.x.array.copy(), np.median(norms)
    print("median first residual (N):", first)
    ref = states["acceleration"]
    scale = comm.allreduce(float(np.abs(ref).max()), op=MPI.MAX)
    for predictor, u in states.items():
        assert comm.allreduce(float(np.abs(u - ref).max()), op=MPI.MAX) < 1e-8 * scale, predictor
    assert 3 * first["acceleration"] < first["velocity"] < first["displacement"] / 3
    with pytest.raises(ValueError, match="predictor"):
        Dynamic(sheet, dyn._residual, dyn._v_test, [], RHO * H, 1e-3, predictor="zero")


@pytest.mark.parametrize("cooldown, sizes, cuts", [
    # a step converges only up to 0.3: tried at 1, 0.5 and 0.25 (two cut-backs), grown by 1.5 to
    # 0.375 at once (a cut-back to 0.1875), grown to 0.28125, the rest (0.28125) to t_end = 1
    (0, [0.25, 0.1875, 0.28125, 0.28125], [2, 1, 0, 0]),
    # with cooldown 1, a step after a cut-back keeps its size; the next one grows
    (1, [0.25, 0.25, 0.1875, 0.1875, 0.125], [2, 0, 1, 0, 0]),
    # with cooldown 2, two clean steps before it grows (to 0.375, clipped to the rest, 0.25)
    (2, [0.25, 0.25, 0.25, 0.25], [2, 0, 0, 0]),
])
def test_the_step_grows_only_after_a_cooldown(cooldown, sizes, cuts):
    """``Dynamic.run(cooldown=n)``: after a step that needed a cut-back, n steps in a row without
    one before the step grows again. Newton is replaced by a stand-in that converges (in 3
    iterations) for steps up to 0.3 and fails above: the step sizes are a closed sequence."""
    from fenform.solvers import SolverError

    sheet, dyn, _, _ = _setup(2, 0.5, 1.0, 1, 0.0)

    def step(dt=None):
        if dt > 0.3:
            raise SolverError("too long")
        dyn.time += dt
        return 3

    dyn.step = step
    steps = dyn.run(1.0, 1.0, dt_min=1e-3, cooldown=cooldown)
    assert [s[1] for s in steps] == pytest.approx(sizes, rel=1e-12)
    assert [s[3] for s in steps] == cuts
    with pytest.raises(ValueError, match="cooldown"):
        dyn.run(2.0, 1.0, cooldown=-1)
    with pytest.raises(ValueError, match="cooldown"):
        dyn.run(2.0, 1.0, cooldown=True)
