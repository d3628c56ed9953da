"""The pieces the forming scene composes, each against an exact reference.

* ``Ogden(relaxed=True)``: the tension-field energy equals the taut energy where
  both principal stresses are tensile, the uniaxial energy (with zero stress
  across) where the membrane wrinkles, zero where it is slack; its tangent has
  no negative stiffness in the wrinkled state (the plain energy's has).
* ``FibreMembrane(compression_factor=r)``: r Q11 E11^2 t/2 in fibre compression.
* ``GraphTool``: exact on planes, second order in the gap on a sphere;
  ``Offset``: the gap less the distance.
* ``PenaltyContact(smoothing=eps)``: a sheet pressed on a plane sits at the gap
  of the closed-form softplus law, k eps ln(1 + exp(-g/eps)) = p.
* ``meshing.chamber_sheet``: the groups tile the rectangle; the inset has the
  area of its outline.
* ``io.BinaryHistory``: frames read back bit for bit.
* the scene's input checks and its fibre-angle measure.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat, meshing
from fenform import reference as ref
from fenform.config import ConfigError
from fenform.contact import PenaltyContact
from fenform.io import BinaryHistory, RunOutput, read_history
from fenform.kinematics import Sheet
from fenform.materials import FibreMembrane, Ogden
from fenform.mould import TwistedPlate
from fenform.solvers import NonlinearProblem
from fenform.tools import GraphTool, Offset, Plane, Sphere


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


def _unit(i, j):
    D = np.zeros((3, 3))
    D[i, j] = 1.0
    return D


DIRS = [_unit(0, 0), _unit(1, 1), _unit(0, 1) + _unit(1, 0), _unit(2, 0), _unit(2, 1)]
MAT = Ogden()


def _W_uniaxial(l2, mat=MAT):
    """Closed-form uniaxial energy at stretch lambda = l2 (natural width lambda^-1/2)."""
    return mat.thickness * sum(2 * m / a**2 * (l2**a + 2 * l2 ** (-a / 2) - 3) for m, a in zip(mat.mu, mat.alpha))


@pytest.fixture(scope="module")
def ogden_pair(unit_square):
    plain = Energy(unit_square, lambda s: Ogden().energy(s))
    relaxed = Energy(unit_square, lambda s: Ogden(relaxed=True).energy(s))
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
    assert abs(r.dW(_unit(0, 0))) < 1e-12
    assert r.dW(_unit(1, 1)) == pytest.approx(ref.ogden_uniaxial_nominal(lam, MAT.mu, MAT.alpha) * MAT.thickness,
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
    mat = FibreMembrane(compression_factor=r)
    e = Energy(unit_square, lambda s: mat.energy(s))
    Q11, _, Q22, _ = mat.stiffness()
    for l1, l2, factor in [(0.98, 1.0, r), (1.02, 1.0, 1.0)]:
        E11 = 0.5 * (l1**2 - 1)
        assert e.at(l1, l2).W() == pytest.approx(0.5 * mat.thickness * factor * Q11 * E11**2, rel=1e-12)
    E22 = 0.5 * (0.97**2 - 1)
    assert e.at(1.0, 0.97).W() == pytest.approx(0.5 * mat.thickness * r * Q22 * E22**2, rel=1e-12)
    with pytest.raises(ValueError, match="compression_factor"):
        FibreMembrane(compression_factor=0.0)


# ------------------------------------------------------------------------------------- tools

def test_graph_tool_exact_on_a_plane_and_second_order_on_a_sphere():
    rng = np.random.default_rng(1)
    a, b, c = 0.3, -0.2, 5.0
    tool = GraphTool(lambda x, y: (a * x + b * y + c, np.stack([np.full_like(x, a), np.full_like(x, b)], -1)))
    x = rng.uniform(-10, 10, (200, 3))
    exact = Plane((0, 0, c), (-a, -b, 1.0))
    g, n = tool.gap_and_normal(x)
    ge, ne = exact.gap_and_normal(x)
    assert np.allclose(g, ge, atol=1e-12) and np.allclose(n, ne, atol=1e-12)
    # the upper cap of a sphere of radius R as a graph: error / gap^2 bounded (second order)
    R = 50.0
    f = lambda x, y: (np.sqrt(R**2 - x**2 - y**2), np.stack([-x, -y], -1) / np.sqrt(R**2 - x**2 - y**2)[..., None])  # noqa: E731
    cap, ball = GraphTool(f), Sphere((0, 0, 0), R)
    errs = []
    for gap in (1.0, 0.5, 0.25):
        dirs = rng.normal(size=(100, 3))
        dirs[:, 2] = np.abs(dirs[:, 2]) + 2.0
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        p = (R + gap) * dirs
        errs.append(np.abs(cap.gap(p) - ball.gap(p)).max())
        assert np.all(np.sign(cap.gap(p)) == 1) and np.all(np.sign(cap.gap((R - gap) * dirs)) == -1)
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 1.8), (errs, rates)


def test_tool_linearisation():
    """``RigidTool.linearisation``: a sphere's exact gradients (grad g = n, grad n = (I - n n) / r),
    and a GraphTool's projected gap, whose gradient is n + (z - f) grad n_z (not n)."""
    rng = np.random.default_rng(4)
    R = 10.0
    ball = Sphere((0, 0, 0), R)
    p = rng.normal(size=(50, 3))
    p *= (R + rng.uniform(-1, 1, 50))[:, None] / np.linalg.norm(p, axis=1, keepdims=True)
    dg, dn = ball.linearisation(p)
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    r = np.linalg.norm(p, axis=1)
    assert np.allclose(dg, n, atol=1e-14)
    assert np.allclose(dn, (np.eye(3) - n[:, :, None] * n[:, None, :]) / r[:, None, None], atol=1e-6)
    assert np.array_equal(ball.linearisation(p, normal_gradient=False)[1], np.zeros((50, 3, 3)))
    # the paraboloid z = c r^2: g = (z - f) n_z with n_z = (1 + 4 c^2 r^2)^(-1/2)
    c = -0.05
    graph = GraphTool(lambda x, y: (c * (x**2 + y**2), np.stack([2 * c * x, 2 * c * y], -1)))
    x = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-1, 3, 50)])
    dg, dn = graph.linearisation(x)
    rr2 = x[:, 0] ** 2 + x[:, 1] ** 2
    nz = 1 / np.sqrt(1 + 4 * c**2 * rr2)
    h = x[:, 2] - c * rr2
    grad_nz = -4 * c**2 * nz[:, None] ** 3 * x[:, :2]
    exact = nz[:, None] * np.column_stack([-2 * c * x[:, 0], -2 * c * x[:, 1], np.ones(50)])
    exact[:, :2] += h[:, None] * grad_nz
    assert np.allclose(dg, exact, atol=1e-6)
    # n = (-2c x, -2c y, 1) n_z depends on x, y only: dn[a, b] = d n_a / d x_b, not symmetric
    m = np.column_stack([-2 * c * x[:, 0], -2 * c * x[:, 1], np.ones(50)])
    dn_exact = np.zeros((50, 3, 3))
    for b_ in range(2):
        dm = np.zeros((50, 3))
        dm[:, b_] = -2 * c
        dn_exact[:, :, b_] = nz[:, None] * dm + m * grad_nz[:, b_:b_ + 1]
    assert np.allclose(dn, dn_exact, atol=1e-6)
    assert np.abs(dn[:, 2, :2]).max() > 1e-3 and np.array_equal(dn[:, :, 2], np.zeros((50, 3)))
    assert np.abs(dg - graph.query(x).normal).max() > 0.01  # not the normal
    assert np.allclose(Offset(graph, 1.0).linearisation(x)[0], dg)


def test_graph_tool_closed_form_normal_gradient():
    """Within ``distance_within`` a GraphTool's grad n is closed-form (the Weingarten map
    carried along the normal): for a spherical cap z = sqrt(R^2 - r^2) it is (I - n n)/|x|,
    exactly; on a saddle it is the six-query difference of the generic linearisation; through
    an Offset it is the tool's own."""
    from fenform.tools import RigidTool

    rng = np.random.default_rng(7)
    R = 20.0

    def cap(x, y):
        z = np.sqrt(R**2 - x**2 - y**2)
        return z, np.stack([-x / z, -y / z], -1)

    tool = GraphTool(cap, distance_within=3.0)
    p = rng.normal(size=(60, 3))
    p[:, 2] = np.abs(p[:, 2]) + 3.0  # upper half, away from the cap's rim
    p *= (R + rng.uniform(-2, 2, 60))[:, None] / np.linalg.norm(p, axis=1, keepdims=True)
    q = tool.query(p)
    assert q.distance.all()
    dg, dn = tool.linearisation(p, query=q)
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    exact = (np.eye(3) - n[:, :, None] * n[:, None, :]) / np.linalg.norm(p, axis=1)[:, None, None]
    assert np.allclose(dg, n, atol=1e-9)
    assert np.abs(dn - exact).max() < 1e-6 * np.abs(exact).max()
    # a saddle with the true distance: the closed form against the differenced normals
    saddle = GraphTool(lambda x, y: (0.02 * (x**2 - y**2), np.stack([0.04 * x, -0.04 * y], -1)),
                       distance_within=3.0)
    x = np.column_stack([rng.uniform(-10, 10, (40, 2)), rng.uniform(-2, 2, 40)])
    x[:, 2] += 0.02 * (x[:, 0] ** 2 - x[:, 1] ** 2)
    _, dn_closed = saddle.linearisation(x)
    _, dn_fd = RigidTool.linearisation(saddle, x)
    assert np.abs(dn_closed).max() > 0.01
    assert np.abs(dn_closed - dn_fd).max() < 1e-5, np.abs(dn_closed - dn_fd).max()
    _, dn_off = Offset(saddle, 1.0).linearisation(x)
    assert np.allclose(dn_off, dn_closed, atol=1e-12)


def test_graph_tool_distance_within():
    """``distance_within``: the true signed distance (and its normal, the gap's gradient) near the
    graph, the projected gap beyond."""
    R = 50.0
    f = lambda x, y: (np.sqrt(R**2 - x**2 - y**2), np.stack([-x, -y], -1) / np.sqrt(R**2 - x**2 - y**2)[..., None])  # noqa: E731
    cap, ball = GraphTool(f, distance_within=2.0), Sphere((0, 0, 0), R)
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(100, 3))
    dirs[:, 2] = np.abs(dirs[:, 2]) + 2.0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    near = (R + rng.uniform(-1.5, 1.5, 100))[:, None] * dirs
    q, qe = cap.query(near), ball.query(near)
    assert np.allclose(q.gap, qe.gap, atol=1e-8) and np.allclose(q.normal, qe.normal, atol=1e-8)
    assert np.allclose(cap.linearisation(near)[0], qe.normal, atol=1e-8)
    far = (R + 5.0) * dirs
    assert np.allclose(cap.gap(far), GraphTool(f).gap(far), atol=1e-12)
    assert not np.allclose(cap.gap(far), ball.gap(far), atol=1e-3)
    with pytest.raises(ValueError, match="distance_within"):
        GraphTool(f, distance_within=0.0)


def test_offset_tool():
    base = Sphere((0, 0, 0), 10.0)
    off = Offset(base, 1.5)
    p = np.array([[0.0, 0.0, 12.0], [3.0, 4.0, 0.0]])
    assert np.allclose(off.gap(p), base.gap(p) - 1.5)
    assert np.allclose(off.closest_points(p), 11.5 * p / np.linalg.norm(p, axis=1, keepdims=True))
    with pytest.raises(ValueError, match="distance"):
        Offset(base, -1.0)


# ----------------------------------------------------------------------------- smooth contact

@pytest.mark.parametrize("eps", [0.05, 0.2])
def test_smoothed_penalty_gap_of_a_pressed_sheet(comm, eps):
    """A flat sheet (in-plane motion held) pushed onto z = 0 by p: k eps ln(1 + exp(-g/eps)) = p."""
    mesh = dolfinx.mesh.create_unit_square(comm, 4, 4)
    sheet = Sheet(mesh, degree=1)
    k, p = 1.0, 0.02
    contact = PenaltyContact(sheet, Plane((0, 0, 0), (0, 0, 1)), k, smoothing=eps)
    v = ufl.TestFunction(sheet.V)
    pc = dolfinx.fem.Constant(mesh, PETSc.ScalarType(p))
    # in-plane motion is held by a weak spring (the load and contact act along z only)
    R = contact.residual(v) + pc * v[2] * sheet.dx_load + 1e-3 * (sheet.u[0] * v[0] + sheet.u[1] * v[1]) * contact.dx
    bcs = []
    sheet.u.x.array[:] = 0.0
    prob = NonlinearProblem(R, sheet.u, bcs, update=contact.update,
                            options={"ksp_type": "preonly", "pc_type": "lu", "snes_rtol": 1e-12, "snes_atol": 1e-14})
    prob.solve()
    g_exact = -eps * math.log(math.expm1(p / (k * eps)))
    uz = sheet.u.x.array.reshape(-1, 3)[:, 2]
    assert np.allclose(uz, g_exact, rtol=1e-9, atol=1e-12)
    assert np.allclose(contact.pressure.x.array, p, rtol=1e-8)
    prob.destroy()
    with pytest.raises(ValueError, match="smoothing"):
        PenaltyContact(sheet, Plane(), 1.0, smoothing=-1.0)


def test_smoothing_narrowed_between_solves(comm):
    """The forming scene's continuation: the pressed sheet solved with eps = 0.2, then eps
    narrowed to 0.05 (the same compiled forms) and solved again sits at the new closed-form gap."""
    mesh = dolfinx.mesh.create_unit_square(comm, 2, 2)
    sheet = Sheet(mesh, degree=1)
    k, p = 1.0, 0.02
    contact = PenaltyContact(sheet, Plane((0, 0, 0), (0, 0, 1)), k, smoothing=0.2)
    v = ufl.TestFunction(sheet.V)
    pc = dolfinx.fem.Constant(mesh, PETSc.ScalarType(p))
    R = contact.residual(v) + pc * v[2] * sheet.dx_load + 1e-3 * (sheet.u[0] * v[0] + sheet.u[1] * v[1]) * contact.dx
    sheet.u.x.array[:] = 0.0
    prob = NonlinearProblem(R, sheet.u, [], update=contact.update,
                            options={"ksp_type": "preonly", "pc_type": "lu", "snes_rtol": 1e-12, "snes_atol": 1e-14})
    uz = sheet.u.x.array.reshape(-1, 3)[:, 2]
    for eps in (0.2, 0.05):
        contact.smoothing = eps
        assert contact.smoothing == pytest.approx(eps)
        prob.solve()
        assert np.allclose(uz, -eps * math.log(math.expm1(p / (k * eps))), rtol=1e-9, atol=1e-12)
    prob.destroy()
    # the forms are built with smoothing or without: no switching between the two
    with pytest.raises(ValueError, match="contact smoothing"):
        contact.smoothing = 0.0
    with pytest.raises(ValueError, match="contact smoothing"):
        PenaltyContact(sheet, Plane(), 1.0).smoothing = 0.1


# ------------------------------------------------------------------------------ mesh and I/O

def test_chamber_sheet_groups_tile_the_rectangle(comm):
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    outline = np.column_stack([30 + 20 * np.cos(t), 10 + 12 * np.sin(t)])
    md = meshing.chamber_sheet((0, 100, -20, 60), outline, 1.0, comm, far_size=5.0)
    mesh = md.mesh
    one = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))
    dx = ufl.Measure("dx", domain=mesh, subdomain_data=md.cell_tags)
    area = lambda tag: comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(one * dx(tag))), op=MPI.SUM)  # noqa: E731
    inner, outer = area(md.names["inset"]), area(md.names["outer"])
    assert inner + outer == pytest.approx(100 * 80, rel=1e-12)
    # straight cell edges on the curved outline: the chordal error ~ h^2 / (12 R) per unit length
    assert inner == pytest.approx(math.pi * 20 * 12, rel=2e-3)
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=md.facet_tags)
    rim = comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(one * ds(md.names["rim"]))), op=MPI.SUM)
    assert rim == pytest.approx(2 * (100 + 80), rel=1e-12)
    with pytest.raises(ValueError, match="inside"):
        meshing.chamber_sheet((0, 10, 0, 10), outline, 5.0, comm)


def test_binary_history_round_trip(tmp_path_factory, comm):
    """Frames, their records and the reference mesh read back bit for bit; a truncated file, a
    mesh of another node count and a missing history are refused, naming the file."""
    from fenform.io import HistoryError, read_history_frames, read_history_mesh

    folder = comm.bcast(str(tmp_path_factory.mktemp("history")) if comm.rank == 0 else None, root=0)
    out = RunOutput(folder, comm)
    hist = BinaryHistory(out, "h")
    points = np.random.default_rng(9).normal(size=(7, 3))
    triangles = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6]])
    hist.set_mesh(points, triangles)
    frames = [np.random.default_rng(i).normal(size=(7, 3)) for i in range(4)]
    for i, f in enumerate(frames):
        hist.append(0.1 * i, f if comm.rank == 0 else None, step=i, stage="test")
    if comm.rank == 0:
        t, a = read_history(hist.header)
        assert np.array_equal(t, [0.0, 0.1, 0.2, 0.30000000000000004])
        assert np.array_equal(a, np.stack(frames))
        p, c = read_history_mesh(hist.header)
        assert np.array_equal(p, points) and np.array_equal(c, triangles)
        assert [r["step"] for r in read_history_frames(hist.header)] == [0, 1, 2, 3]
        # truncated: the last frame cut short
        data = hist.bin.read_bytes()
        hist.bin.write_bytes(data[:-8])
        with pytest.raises(HistoryError, match="h.bin' is truncated"):
            read_history(hist.header)
        hist.bin.write_bytes(data)
        np.savez(hist.mesh_file, points=points[:5], triangles=triangles[:1])
        with pytest.raises(HistoryError, match="has 5 nodes, the frames .* 7"):
            read_history_mesh(hist.header)
        with pytest.raises(HistoryError, match="does not exist"):
            read_history(Path(folder) / "missing.json")
    comm.Barrier()


# ------------------------------------------------------------------------------ the scene

def _values(**kw):
    from fenform.scenes import load

    return load("twisted-plate-forming", [f"{k}={v}" for k, v in kw.items()])


@pytest.mark.parametrize("kw, match", [
    ({"forming_pressure": 0.2}, "forming_pressure"),
    ({"preform_margin": 30.0}, "preform_margin"),
    ({"preform_margin": 23.0}, "corners"),
    ({"volume_control_to": 0.001}, "volume_control_to"),
    ({"interface": "coulomb", "driver": "quasi-static"}, "interface"),
    ({"interface": "friction"}, "interface"),
    ({"slip_length": 0.0}, "slip_length"),
    ({"driver": "explicit"}, "driver"),
    ({"alpha": "3.0"}, "diaphragm material"),
    ({"E1": -1.0}, "E1"),
    ({"wrinkling": "tension"}, "wrinkling"),
    ({"bending": True}, "degree = 2"),
    ({"degree": 2, "interface": "coulomb"}, "interface = tied"),
    ({"degree": 3}, "degree"),
    ({"bending_E1": 0.0}, "bending_E1"),
    ({"tool_table": -0.5}, "tool_table"),
    ({"tool_table": 0.01}, "tool_table"),
    ({"newton_stagnation": 2}, "newton_stagnation"),
    ({"newton_stagnation": -1}, "newton_stagnation"),
    ({"contact_step_limit": -0.1}, "contact_step_limit"),
    ({"step_cooldown": -1}, "step_cooldown"),
    ({"ramp_smoothing": 0.1, "contact_smoothing": 0.0}, "ramp_smoothing"),
])
def test_forming_scene_refuses_bad_input(kw, match):
    with pytest.raises(ConfigError, match=match):
        _values(**kw)


def test_forming_scene_defaults_accepted():
    _, v = _values()
    assert v["forming_pressure"] == 0.02 and v["interface"] == "tied"
    # ramp_smoothing is the dynamic driver's: the quasi-static driver takes a plain penalty ramp
    _, v = _values(driver="quasi-static", contact_smoothing=0.0)
    assert v["ramp_smoothing"] > 0 and v["contact_smoothing"] == 0.0


def test_fibre_angle_measure():
    from fenform.forming import fibre_angle_deg

    plate = TwistedPlate()
    eta, s = np.array([0.2, 0.5, 0.9]), np.array([-30.0, 0.0, 25.0])
    x = plate.point(eta, s)
    t, _ = plate.tangents(eta, s)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = plate.normal(eta, s)
    assert np.allclose(fibre_angle_deg(plate, x, t), 0.0, atol=1e-9)
    for deg in (10.0, -25.0):
        r = math.radians(deg)
        a = math.cos(r) * t + math.sin(r) * np.cross(n, t)
        assert np.allclose(fibre_angle_deg(plate, x, a), deg, atol=1e-9)
        # a point 0.5 mm off the surface is measured in the frame of the part point vertically below
        assert np.allclose(fibre_angle_deg(plate, x + 0.5 * n, a), deg, atol=0.05)


def test_covered_points_and_the_part_coverage_of_a_flat_preform(comm):
    """``post.covered``: a point is covered when it lies in one of the triangles (edges included,
    a degenerate triangle covers nothing), by any rank. ``part_coverage`` of a flat preform: the
    part's (x, y) footprint under a rectangle over all of it is 1 exactly, under its half y < S/2
    the area fraction of the part's root half (to the Gauss rule's resolution, 1/48)."""
    from fenform import post
    from fenform.forming import part_coverage

    tri = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], [[5.0, 5.0], [6.0, 5.0], [7.0, 5.0]]])
    pts = np.array([[0.2, 0.2], [0.5, 0.5], [0.6, 0.6], [1.0, 0.0], [-0.01, 0.5], [6.0, 5.0]])
    mine = tri if comm.rank == 0 else tri[:0]  # the triangles on rank 0 only: the others learn it
    assert post.covered(pts, mine, comm=comm).tolist() == [True, True, False, True, False, False]

    plate = TwistedPlate()
    lo, hi = np.array([-200.0, -20.0]), np.array([200.0, plate.span + 20.0])
    mesh = dolfinx.mesh.create_rectangle(comm, [lo, hi], [40, 28])  # 10 mm cells, an edge at y = S/2
    sheet = Sheet(mesh)  # flat and undeformed: its (x, y) are the reference ones
    n_local = mesh.topology.index_map(2).size_local
    cells = np.arange(n_local)
    assert part_coverage(plate, sheet, cells) == 1.0
    centre = mesh.geometry.x[compat.geometry_dofmap(mesh)[:n_local]].mean(axis=1)
    root = cells[centre[:, 1] < plate.span / 2]
    # the part's area at eta < 1/2 against the whole (dA = |x_eta x x_s| ds deta), a fine rule
    re, we = np.polynomial.legendre.leggauss(400)
    rs, ws = np.polynomial.legendre.leggauss(64)
    eta = 0.5 * (re + 1.0)
    c = plate.chord(eta)
    d_eta, d_s = plate.tangents(eta[:, None], rs[None, :] * c[:, None] / 2)
    dA = we[:, None] * c[:, None] * ws[None, :] * np.linalg.norm(np.cross(d_eta, d_s), axis=-1)
    half = float(dA[eta < 0.5].sum() / dA.sum())
    assert 0.5 < half < 0.6  # the root is the wider half
    assert part_coverage(plate, sheet, root) == pytest.approx(half, abs=1.0 / 48)


# ------------------------------------------------------------------------ volume control + contact

def test_volume_control_extra_terms_assembled_apart(comm):
    """VolumeControl with a contact term: G equals dPi - p dV + the contact residual assembled
    separately (one FFCx 0.5 kernel holding the vertex rule and dV's spatial coordinate is wrong)."""
    import dolfinx.fem.petsc as fp

    from fenform.continuation import VolumeControl

    mesh = dolfinx.mesh.create_unit_square(comm, 6, 6)
    sheet = Sheet(mesh, degree=1)
    sheet.u.interpolate(lambda x: np.vstack([0.2 * x[0] * (1 - x[0]) * x[1] * (1 - x[1]), 0 * x[0], -4.0 * x[0] * (1 - x[0]) * x[1] * (1 - x[1])]))
    mesh.topology.create_connectivity(1, 2)
    bc = sheet.clamp(dolfinx.mesh.exterior_facet_indices(mesh.topology))
    contact = PenaltyContact(sheet, Plane((0, 0, -0.05), (0, 0, 1)), 1.0, smoothing=0.01)
    v = ufl.TestFunction(sheet.V)
    energy = Ogden().energy(sheet) * sheet.dx
    vc = VolumeControl(sheet, energy, [bc], residual_terms=contact.residual(v), update=contact.update)
    vc.p.value = -0.01
    contact.update(sheet.u)
    vc._assemble_vectors()
    parts = [ufl.derivative(energy, sheet.u, v), 0.01 * ufl.derivative(sheet.enclosed_volume(), sheet.u, v),
             contact.residual(v)]
    ref_vec = vc.G.duplicate()
    ref_vec.set(0.0)
    for f in parts:
        b = fp.assemble_vector(compat.form(f))
        with ref_vec.localForm() as r_loc, b.localForm() as b_loc:  # ghost entries too, reduced below
            r_loc.axpy(1.0, b_loc)
    ref_vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    fp.set_bc(ref_vec, [bc], compat.petsc_vec(sheet.u), -1.0)
    diff = ref_vec.copy()
    diff.axpy(-1.0, vc.G)
    assert contact.max_penetration() > 0.1  # the contact term is active
    assert diff.norm() <= 1e-12 * ref_vec.norm()
    vc.destroy()


def _coarse_forming(tmp_path_factory, comm, **kw):
    from fenform.scenes import run

    folder = comm.bcast(str(tmp_path_factory.mktemp("forming")) if comm.rank == 0 else None, root=0)
    return folder, run("twisted-plate-forming", folder, comm=comm, h=16.0, forming_pressure=0.004,
                       pictures=False, fields=False, **kw)


@pytest.fixture(scope="module")
def coarse_quasi_static(tmp_path_factory, comm):
    return _coarse_forming(tmp_path_factory, comm, driver="quasi-static")


@pytest.mark.slow
def test_forming_scene_runs_through_volume_control(coarse_quasi_static, comm):
    """A coarse forming run to 0.004 MPa: pressure control, then volume control past the
    soft range; every step converged, the history file reads back, the figures are finite."""
    folder, s = coarse_quasi_static
    assert s["status"] == "completed"
    stages = [r["stage"] for r in s["steps"]]
    assert stages[0] == "pressure" and "volume" in stages
    assert s["steps"][-1]["net_pressure_MPa"] == pytest.approx(0.004, rel=1e-6)
    p = [r["net_pressure_MPa"] for r in s["steps"]]
    assert all(b > a for a, b in zip(p, p[1:]))  # monotone loading
    if comm.rank == 0:
        t, frames = read_history(f"{folder}/diaphragm_history.json")
        # frame 0 the flat start, then one per step
        assert len(t) == len(s["steps"]) + 1 and frames.shape[1:] == (s["dofs"]["stack (diaphragms + preform, tied)"] // 3, 3)
        assert np.all(np.isfinite(frames))
    f = s["formed"]
    assert f["max_penetration_mm"] < 0.1
    assert np.isfinite(f["fibre_angle_deg"]["mean"])
    assert f["part_coverage"] == 1.0  # the preform (10 mm beyond the part's edges) covers all of it


COARSE_DYNAMIC = dict(driver="dynamic", time_steps=10, ramp_time=0.1, hold_time=0.02)


@pytest.fixture(scope="module")
def coarse_dynamic(tmp_path_factory, comm):
    return _coarse_forming(tmp_path_factory, comm, **COARSE_DYNAMIC)


@pytest.mark.slow
def test_forming_scene_dynamic_driver_ends_at_the_quasi_static_state(coarse_dynamic, coarse_quasi_static, comm):
    """The dynamic driver (pressure ramped over 10 steps, generalized-alpha, mass damping, then
    ``QuasiStatic.equilibrate``) ends at the static equilibrium the quasi-static driver reaches
    at 0.004 MPa: the same enclosed volume and conformity, whatever inertia did on the way."""
    _, qs = coarse_quasi_static
    _, dyn = coarse_dynamic
    assert dyn["status"] == "completed"
    stages = [r["stage"] for r in dyn["steps"]]
    n, m, k = stages.count("dynamic"), stages.count("hold"), stages.count("equilibrium")
    assert n >= 10 and m >= 2 and stages == ["dynamic"] * n + ["hold"] * m + ["equilibrium"] * k
    # the contacts' smoothing: ramp_smoothing through the ramp and hold, then one equilibrium per
    # smoothing length, narrowed by factors of at most 4 to contact_smoothing
    eps_ramp, eps_end = dyn["parameters"]["ramp_smoothing"], dyn["parameters"]["contact_smoothing"]
    assert eps_ramp > eps_end > 0  # (the defaults: the continuation is what this test checks)
    assert all(r["contact_smoothing_mm"] == pytest.approx(eps_ramp, rel=1e-12) for r in dyn["steps"][:n + m])
    eps = [r["contact_smoothing_mm"] for r in dyn["steps"][n + m:]]
    assert eps[-1] == pytest.approx(eps_end, rel=1e-12)
    # the fewest equal factors of at most 4: (0.1 / 0.02)^(1/2) = 2.24 at the defaults
    ratio = eps_ramp / eps_end
    assert ratio ** (1 / k) <= 4.0 * (1 + 1e-12) and (k == 1 or ratio ** (1 / (k - 1)) > 4.0)
    assert all(a / b == pytest.approx(ratio ** (1 / k), rel=1e-9) for a, b in zip([eps_ramp] + eps, eps))
    times = [r["time_s"] for r in dyn["steps"][:n + m]]
    assert all(b > a for a, b in zip(times, times[1:]))
    assert times[n - 1] == pytest.approx(0.1, rel=1e-12) and times[-1] == pytest.approx(0.12, rel=1e-12)
    assert all(r["net_pressure_MPa"] == pytest.approx(0.004, rel=1e-12) for r in dyn["steps"][n:])
    assert all(np.isfinite(r["kinetic_energy_mJ"]) and r["kinetic_energy_mJ"] >= 0 for r in dyn["steps"][:n + m])
    end_q, end_d = qs["steps"][-1], dyn["steps"][-1]
    assert end_d["net_pressure_MPa"] == pytest.approx(0.004, rel=1e-12)
    assert end_d["enclosed_volume_mm3"] == pytest.approx(end_q["enclosed_volume_mm3"], rel=1e-6)
    for key in ("distance_to_part_max_mm", "distance_to_part_mean_mm", "max_penetration_mm"):
        assert dyn["formed"][key] == pytest.approx(qs["formed"][key], rel=1e-4, abs=1e-6), key


@pytest.mark.slow
def test_forming_failure_keeps_the_last_converged_state(tmp_path_factory, comm):
    """A run that fails (here: a penetration bound of 1 um that contact breaks) reports status
    "failed", keeps its converged steps, and still writes the figures and pictures of the last
    converged state, marked as such."""
    from fenform.scenes import run
    from fenform.solvers import SolverError

    folder = comm.bcast(str(tmp_path_factory.mktemp("failing")) if comm.rank == 0 else None, root=0)
    with pytest.raises(SolverError, match="penetrat"):
        run("twisted-plate-forming", folder, comm=comm, h=16.0, forming_pressure=0.004, driver="dynamic",
            time_steps=10, ramp_time=0.1, hold_time=0.0, max_penetration=1e-3, fields=False,
            ramp_smoothing=0.0)  # (the sharp ramp: the bound breaks within the first steps)
    s = json.loads((Path(folder) / "summary.json").read_text())
    assert s["status"] == "failed" and "penetrat" in s["error"]
    assert 0 < len(s["steps"]) < 10 and s["steps"][-1]["stage"] == "dynamic"
    assert s["formed"]["state"].startswith("the last converged step")
    assert s["formed"]["max_penetration_mm"] <= 1e-3  # the last converged state passed the check
    for name in ("formed_fibre_angle.png", "diaphragm_stretch.png"):
        assert (Path(folder) / name).stat().st_size > 10_000


@pytest.mark.slow
def test_coulomb_interface_sticking_is_the_tied_stack(tmp_path_factory, coarse_dynamic, comm):
    """The ``coulomb`` interface (the preform's slip w a second field) with a friction so high that
    the preform sticks (stick stiffness mu 2 p_c / l = 4000 N/mm^3) ends where the tied stack does;
    with a low friction the preform slips, and the slip is reported."""
    _, tied = coarse_dynamic
    runs = {mu: _coarse_forming(tmp_path_factory, comm, interface="coulomb", friction=mu, **COARSE_DYNAMIC)[1]
            for mu in (1000.0, 0.02)}
    stuck = runs[1000.0]
    assert stuck["status"] == "completed" and set(stuck["dofs"]) == {"stack (diaphragms)", "preform slip (coulomb)"}
    assert stuck["steps"][-1]["enclosed_volume_mm3"] == pytest.approx(tied["steps"][-1]["enclosed_volume_mm3"],
                                                                     rel=1e-4)
    for key in ("distance_to_part_max_mm", "distance_to_part_mean_mm"):
        assert stuck["formed"][key] == pytest.approx(tied["formed"][key], rel=1e-3, abs=1e-4), key
    assert stuck["formed"]["fibre_angle_deg"]["mean"] == pytest.approx(tied["formed"]["fibre_angle_deg"]["mean"],
                                                                      abs=0.02)
    slips = {mu: r["formed"]["preform_slip"]["max_mm"] for mu, r in runs.items()}
    assert slips[1000.0] < 1e-3 < slips[0.02], slips
    assert all("preform_slip_max_mm" in r for r in runs[0.02]["steps"])


@pytest.mark.slow
def test_forming_with_preform_bending_on_the_p2_stack(tmp_path_factory, coarse_dynamic, comm):
    """``bending=true`` (with ``degree=2``, self-contact at the vertices): the preform's C0-IP bending on its region of a P2 stack
    (``OrthotropicBending.energy_form(region=)``, tested in test_bending.py) runs to 0.004 MPa and ends
    at the P1 tied stack's state to discretisation error: enclosed volume within 2 % (measured 1.05 %),
    mean fibre angle within 0.5 deg (measured -0.25 deg). The bending energy is reported (the term's
    own effect on the state is ~1e-5 deg: README)."""
    _, p1 = coarse_dynamic
    _, s = _coarse_forming(tmp_path_factory, comm, degree=2, bending=True, **COARSE_DYNAMIC)  # self-contact on
    assert s["status"] == "completed"
    key = "stack (diaphragms + preform, tied)"
    assert s["dofs"][key] > 3.5 * p1["dofs"][key]  # P2: vertices and edges
    assert s["steps"][-1]["enclosed_volume_mm3"] == pytest.approx(p1["steps"][-1]["enclosed_volume_mm3"], rel=0.02)
    assert s["formed"]["fibre_angle_deg"]["mean"] == pytest.approx(p1["formed"]["fibre_angle_deg"]["mean"], abs=0.5)
    assert s["formed"]["max_penetration_part_mm"] < 0.1
    assert s["formed"]["preform_bending_energy_mJ"] > 0  # the bending term is in the run
