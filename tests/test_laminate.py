"""A tied stack of viscous plies (``laminate.PlyStack``) against closed forms.

* the stack's membrane stress in a homogeneous step is the sum of its plies' (each the ideal
  fibre-reinforced Newtonian fluid at its own angle: ``test_viscous_membrane``'s closed form and
  constants):
  a [0/45/90/-45] stack off axis, component by component, and a [0/90] stack in simple shear,
  2 t eta_L gamma_dot; a ply's ``fibre`` equals a sheet built with that fibre;
* the stack's bending in a cylindrical bend of small curvature kappa along x: the plies' own
  bending, sum_k 1/2 D_xx(theta_k) kappa^2, D_xx = D11 c^4 + 2 (D12 + 2 D66) c^2 s^2 + D22 s^4;
* the ply kinematics in simple shear gamma: shear angle +-atan(gamma) for the plies of [0/90] (by their frames),
  fibre strain 0 and sqrt(1 + gamma^2) - 1;
* bad angles refused.
"""

from __future__ import annotations

import math

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
from mpi4py import MPI

from fenform import compat
from fenform.kinematics import Sheet
from fenform.laminate import PlyStack
from fenform.materials import ViscousFibreFluid
from test_viscous_membrane import DT, E_FIB, ETA_L, ETA_T, T, _closed_form, _stress



def _assemble(form, comm):
    return comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(form)), op=MPI.SUM)


def _stack(angles):
    return PlyStack(angles, ViscousFibreFluid(eta_L=ETA_L, eta_T=ETA_T, thickness=T, E_fibre=E_FIB))


def _stress_resultant(sheet, energy, comm):
    """N (2x2, N/mm) read from R(v) for homogeneous virtual modes on the unit square."""
    return T * _stress(sheet, energy, comm)  # (``_stress`` divides by the ply thickness T)


def test_stack_stress_is_the_sum_of_its_plies(comm):
    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh)
    u_n = dolfinx.fem.Function(sheet.V)
    angles = (0.0, 45.0, 90.0, -45.0)
    stack = _stack(angles)
    energy = stack.membrane_energy(sheet, u_n, DT) * sheet.dx
    G = 1e-7 * np.array([[1.0, 0.4], [-0.3, 0.7]])  # a small off-axis step from rest
    sheet.u.interpolate(lambda x: np.vstack([G @ x[:2], 0 * x[0]]))
    E = 0.5 * (G + G.T)
    D = E / DT
    expected = sum(T * _closed_form(D, np.array([math.cos(math.radians(a)), math.sin(math.radians(a))]), E)
                   for a in angles)
    N = _stress_resultant(sheet, energy, comm)
    assert np.allclose(N, expected, rtol=1e-5, atol=1e-6 * np.abs(expected).max())
    assert stack.thickness == pytest.approx(4 * T)


def test_cross_ply_simple_shear_and_the_ply_fibre_override(comm):
    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh)
    u_n = dolfinx.fem.Function(sheet.V)
    gamma_dot = 1e-4
    sheet.u.interpolate(lambda x: np.vstack([gamma_dot * DT * x[1], 0 * x[0], 0 * x[0]]))
    N = _stress_resultant(sheet, _stack((0.0, 90.0)).membrane_energy(sheet, u_n, DT) * sheet.dx, comm)
    assert N[0, 1] == pytest.approx(2 * T * ETA_L * gamma_dot, rel=1e-5)
    # a ply's fibre in place of the sheet's: the energy of a sheet built with that fibre
    ply = ViscousFibreFluid(eta_L=ETA_L, eta_T=ETA_T, thickness=T, E_fibre=E_FIB)
    turned = Sheet(mesh, fibre=math.radians(30.0))
    turned.u.x.array[:] = sheet.u.x.array
    a = _assemble(ply.energy(sheet, u_n, DT, fibre=PlyStack.fibre(30.0)) * sheet.dx, comm)
    b = _assemble(ply.energy(turned, dolfinx.fem.Function(turned.V), DT) * turned.dx, comm)
    assert a == pytest.approx(b, rel=1e-12)


def test_stack_bends_as_its_plies_about_their_own_mid_surfaces(comm):
    mesh = dolfinx.mesh.create_rectangle(comm, [[0.0, 0.0], [20.0, 10.0]], [8, 4])
    sheet = Sheet(mesh, degree=2)
    kappa = 1e-4  # 1/mm
    sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 0.5 * kappa * x[0] ** 2]))
    angles = (0.0, 90.0, 45.0, -30.0)
    stack = _stack(angles)
    W = _assemble(stack.bending_form(sheet), comm)
    D11, D12, D22, D66 = stack.bending.stiffness()
    Dxx = [D11 * c**4 + 2 * (D12 + 2 * D66) * c**2 * s**2 + D22 * s**4
           for c, s in ((math.cos(math.radians(a)), math.sin(math.radians(a))) for a in angles)]
    assert W == pytest.approx(0.5 * sum(Dxx) * kappa**2 * 200.0, rel=1e-5)
    # Haanappel et al.'s ply: E1 = 25, E2 = 12.5, nu12 = 0.32, G12 = 10 MPa, t = 0.14 mm
    nu21 = 0.32 * 12.5 / 25.0
    assert D11 == pytest.approx(25.0 / (1 - 0.32 * nu21) * T**3 / 12, rel=1e-12)
    assert D66 == pytest.approx(10.0 * T**3 / 12, rel=1e-12)


def test_ply_kinematics_in_simple_shear(comm):
    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh)
    gamma = 0.3
    sheet.u.interpolate(lambda x: np.vstack([gamma * x[1], 0 * x[0], 0 * x[0]]))
    stack = _stack((0.0, 90.0))
    # the 90 deg ply's frame (a0, b0) = (e_y, -e_x) turns the other way: its shear is -atan(gamma)
    for angle, sign, strain in ((0.0, 1.0, 0.0), (90.0, -1.0, math.sqrt(1 + gamma**2) - 1)):
        _, shear, fibre_strain = stack.ply_kinematics(sheet, angle)
        assert _assemble(shear * sheet.dx, comm) == pytest.approx(sign * math.atan(gamma), rel=1e-12)
        assert _assemble(fibre_strain * sheet.dx, comm) == pytest.approx(strain, abs=1e-12)


def test_bad_angles_are_refused():
    for bad in ((), (0.0, float("nan")), "x"):
        with pytest.raises(ValueError, match="angles"):
            PlyStack(bad)
