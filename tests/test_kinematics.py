"""Kinematics of ``fenform.kinematics.Sheet`` and homogeneous patch tests (docs/design.md section 3,
docs/verification.md).

Meshes are small and shared through module-scoped fixtures; every reduction
is summed over the ranks, so the file runs serially and under ``mpirun -n 2``.
"""

from __future__ import annotations

import math

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat, materials, meshing, solvers
from fenform.kinematics import Sheet


# -------------------------------------------------------------------------------------
# helpers
# -------------------------------------------------------------------------------------
def assemble(form, comm):
    return comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)


def constant(mesh, value):
    return dolfinx.fem.Constant(mesh, PETSc.ScalarType(value))


def rotation(axis, angle):
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def set_affine(f, A, b=(0.0, 0.0, 0.0)):
    """f(X) = A X + b (X = (x, y, 0) on a flat mesh); exact for Lagrange elements."""
    A = np.array(A, dtype=float)
    b = np.array(b, dtype=float)
    f.interpolate(lambda x: A @ x + b[:, None])
    f.x.scatter_forward()


def boundary_dofs(V):
    """Blocked (node) indices of the dofs on the exterior boundary, as dirichletbc wants them."""
    mesh = V.mesh
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    return dolfinx.fem.locate_dofs_topological(V, tdim - 1, facets)


# -------------------------------------------------------------------------------------
# the distorted rectangle, flat and as a tilted plane in 3D
# -------------------------------------------------------------------------------------
LX, LY, NX, NY = 2.0, 1.0, 8, 4
#: rotation and offset that put the rectangle into space: X = Q (x, y, 0) + c
Q_TILT = rotation((1.0, -0.5, 0.0), math.radians(40))
C_TILT = np.array([0.5, 1.0, 2.0])
THETA = math.radians(30)  # fibre angle from the x edge of the rectangle

#: the physical homogeneous deformation of the rectangle: position = M (x, y) + d,
#: M = R [F_in; 0]: in-plane stretch and shear (principal stretches > 1, so the
#: membrane is in tension), then a rotation of the whole plane out of the x-y plane
F_IN = np.array([[1.25, 0.12], [0.04, 1.1]])
R_OUT = rotation((1.0, 2.0, 0.0), math.radians(35))
M_MAP = R_OUT @ np.vstack([F_IN, np.zeros((1, 2))])  # 3x2
D_MAP = np.array([0.1, -0.2, 0.3])


def distorted_rectangle(seed: int = 20240613):
    """Points (n, 2) and cells of a structured triangulation of [0, LX] x [0, LY] with the
    interior nodes moved randomly (reproducibly) by up to 0.3 h; the boundary stays straight."""
    nx, ny = NX, NY
    x, y = np.meshgrid(np.linspace(0, LX, nx + 1), np.linspace(0, LY, ny + 1), indexing="ij")
    pts = np.column_stack([x.ravel(), y.ravel()])
    interior = (x.ravel() > 0) & (x.ravel() < LX) & (y.ravel() > 0) & (y.ravel() < LY)
    rng = np.random.default_rng(seed)
    h = np.array([LX / nx, LY / ny])
    pts[interior] += 0.3 * h * rng.uniform(-1, 1, size=(interior.sum(), 2))
    cells = []
    node = lambda i, j: i * (ny + 1) + j  # noqa: E731
    for i in range(nx):
        for j in range(ny):
            a, b, c, d = node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)
            cells += [[a, b, c], [a, c, d]] if (i + j) % 2 == 0 else [[a, b, d], [b, c, d]]
    cells = np.array(cells, dtype=np.int64)
    e1, e2 = pts[cells[:, 1]] - pts[cells[:, 0]], pts[cells[:, 2]] - pts[cells[:, 0]]
    assert np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0.05 * h[0] * h[1])  # not inverted
    return pts, cells


def _physical_displacement(curved: bool):
    """u(X) = A X + b of the homogeneous deformation, on the flat or the tilted reference."""
    if not curved:  # X = (x, y, 0): u = M (x, y) + d - X
        A = np.zeros((3, 3))
        A[:, :2] = M_MAP
        return A - np.diag([1.0, 1.0, 0.0]), D_MAP
    # X = Q (x, y, 0) + c, (x, y) = (Q^T (X - c))[:2]: u = M (x, y) + d - X
    Q2 = Q_TILT[:, :2]
    A = M_MAP @ Q2.T - np.eye(3)
    return A, D_MAP - M_MAP @ Q2.T @ C_TILT


class PatchSheet:
    """A sheet on the distorted rectangle (flat or tilted), Ogden + fibre membrane energies."""

    def __init__(self, mesh, curved: bool, degree: int):
        self.comm = mesh.comm
        self.curved = curved
        fibre = Q_TILT @ np.array([math.cos(THETA), math.sin(THETA), 0.0]) if curved else THETA
        self.sheet = Sheet(mesh, degree=degree, fibre=list(fibre) if curved else fibre)
        self.ogden = materials.Ogden()
        self.fibre = materials.FibreMembrane(nu12=0.3)
        self.W = self.ogden.energy(self.sheet) + self.fibre.energy(self.sheet)
        self.A, self.b = _physical_displacement(curved)
        self.u_exact = dolfinx.fem.Function(self.sheet.V)
        set_affine(self.u_exact, self.A, self.b)

    def set_exact(self):
        self.sheet.u.x.array[:] = self.u_exact.x.array


@pytest.fixture(scope="module")
def rectangle_meshes(comm):
    if comm.rank == 0:
        pts, cells = distorted_rectangle()
        pts3 = (Q_TILT[:, :2] @ pts.T).T + C_TILT
    else:
        pts, pts3, cells = np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return {False: compat.create_triangle_mesh(comm, cells, pts), True: compat.create_triangle_mesh(comm, cells, pts3)}


@pytest.fixture(scope="module")
def patch_sheets(rectangle_meshes):
    cache = {}

    def get(curved: bool, degree: int) -> PatchSheet:
        if (curved, degree) not in cache:
            cache[(curved, degree)] = PatchSheet(rectangle_meshes[curved], curved, degree)
        return cache[(curved, degree)]

    return get


# -------------------------------------------------------------------------------------
# 5. patch test: a homogeneous state is reproduced on a distorted mesh
# -------------------------------------------------------------------------------------
@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("curved", [False, True], ids=["flat", "tilted"])
def test_patch_test_homogeneous_state(patch_sheets, curved, degree):
    ps = patch_sheets(curved, degree)
    sheet, u = ps.sheet, ps.sheet.u
    V = sheet.V
    v = ufl.TestFunction(V)
    residual = ufl.derivative(ps.W * sheet.dx, u, v)
    bc = dolfinx.fem.dirichletbc(ps.u_exact, boundary_dofs(V))
    problem = solvers.NonlinearProblem(residual, u, bcs=[bc], prefix=f"patch{int(curved)}{degree}_",
                                       options={"snes_atol": 1e-11, "snes_rtol": 1e-14})
    # start from the exact state with the interior disturbed in all three directions
    pert = dolfinx.fem.Function(V)
    pert.interpolate(lambda x: np.vstack([0.02 * np.sin(3 * x[0] + x[1]), 0.02 * np.cos(2 * x[1] - x[0]),
                                          0.03 * np.sin(2 * x[0]) * np.cos(3 * x[1] + x[2])]))
    u.x.array[:] = ps.u_exact.x.array + pert.x.array
    try:
        its = problem.solve()
        res = problem.residual_norm()
    finally:
        problem.destroy()
    n = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
    err = ps.comm.allreduce(np.max(np.abs(u.x.array[:n] - ps.u_exact.x.array[:n]), initial=0.0), op=MPI.MAX)
    scale = ps.comm.allreduce(np.max(np.abs(ps.u_exact.x.array[:n]), initial=0.0), op=MPI.MAX)
    print(f"patch test {'tilted' if curved else 'flat'} P{degree}: {its} Newton iterations, "
          f"max |u - u_exact| / max |u_exact| = {err / scale:.1e}, residual {res:.1e}")
    assert its >= 2  # the disturbance was really removed by Newton
    assert err < 1e-10 * scale
    ps.set_exact()


# -------------------------------------------------------------------------------------
# 6. kinematics
# -------------------------------------------------------------------------------------
def _expected_C():
    return M_MAP.T @ M_MAP  # in the (x, y) frame of the rectangle


def test_flat_and_tilted_reference_same_strain_and_energy(patch_sheets):
    """The same physical deformation described on the flat and on the tilted reference."""
    C_exp = _expected_C()
    a0 = np.array([math.cos(THETA), math.sin(THETA)])
    results = {}
    for curved in (False, True):
        ps = patch_sheets(curved, 1)
        sheet, comm = ps.sheet, ps.comm
        ps.set_exact()
        C = sheet.C()
        P = sheet.P
        # C in the reference frame of the rectangle embedded in 3D (frame-independent)
        C_ref = P * C * P.T
        Q2 = Q_TILT[:, :2] if curved else np.eye(2)
        C_target = ufl.as_matrix((Q2 @ C_exp @ Q2.T).tolist())
        dx = sheet.dx
        forms = {
            "area": constant(sheet.mesh, 1.0) * dx,
            "energy": ps.W * dx,
            "ogden": ps.ogden.energy(sheet) * dx,
            "trC": ufl.tr(C) * dx,
            "detC": ufl.det(C) * dx,
            "fibre_stretch2": ufl.dot(sheet.a0, C * sheet.a0) * dx,
            "C_error2": ufl.inner(C_ref - C_target, C_ref - C_target) * dx,
            "N0_error2": ufl.inner(sheet.N0 - ufl.as_vector(list(Q_TILT[:, 2] if curved else [0, 0, 1.0])),
                                   sheet.N0 - ufl.as_vector(list(Q_TILT[:, 2] if curved else [0, 0, 1.0]))) * dx,
        }
        results[curved] = {k: assemble(compat.form(f), comm) for k, f in forms.items()}
    flat, tilt = results[False], results[True]
    area = LX * LY
    assert flat["area"] == pytest.approx(area, rel=1e-13) and tilt["area"] == pytest.approx(area, rel=1e-13)
    expected = {"trC": np.trace(C_exp) * area, "detC": np.linalg.det(C_exp) * area,
                "fibre_stretch2": a0 @ C_exp @ a0 * area}
    for key, val in expected.items():
        assert flat[key] == pytest.approx(val, rel=1e-13), key
        assert tilt[key] == pytest.approx(val, rel=1e-13), key
    for res in (flat, tilt):
        assert math.sqrt(res["C_error2"] / area) < 1e-13
        assert math.sqrt(res["N0_error2"] / area) < 1e-13
    err = abs(tilt["energy"] - flat["energy"]) / flat["energy"]
    print(f"flat vs tilted reference: energy rel diff {err:.1e}")
    assert err < 1e-12
    assert tilt["ogden"] == pytest.approx(flat["ogden"], rel=1e-12)


@pytest.mark.parametrize("curved", [False, True], ids=["flat", "tilted"])
def test_pressure_virtual_work_homogeneous(patch_sheets, curved):
    ps = patch_sheets(curved, 1)
    sheet = ps.sheet
    ps.set_exact()
    p = constant(sheet.mesh, 0.37)
    Av = np.array([[1.0, 0.2, -0.3], [0.0, 2.0, 0.5], [-0.5, 1.0, 0.1]])
    bv = np.array([0.3, -0.2, 1.0])
    v = dolfinx.fem.Function(sheet.V)
    set_affine(v, Av, bv)
    got = assemble(compat.form(sheet.pressure_virtual_work(p, v)), ps.comm)
    # homogeneous: f1 x f2 is constant, and the integral of the linear v is v(centroid) * area
    n_a = np.cross(M_MAP[:, 0], M_MAP[:, 1])
    centroid = np.array([LX / 2, LY / 2, 0.0])
    if curved:
        centroid = Q_TILT @ centroid + C_TILT
    expected = 0.37 * n_a @ (Av @ centroid + bv) * LX * LY
    print(f"pressure virtual work ({'tilted' if curved else 'flat'}): rel error {abs(got / expected - 1):.1e}")
    assert got == pytest.approx(expected, rel=1e-13)


# -- enclosed volume on a disc ---------------------------------------------------------
CAP_HEIGHT = 0.4


def _cap_height(x, h=CAP_HEIGHT):
    """w(r) lifting the unit disc onto a spherical cap of height h (base radius 1)."""
    Rs = (1 + h * h) / (2 * h)
    r2 = np.minimum(x[0] ** 2 + x[1] ** 2, 1.0)
    return np.sqrt(Rs * Rs - r2) - (Rs - h)


@pytest.fixture(scope="module")
def disc(comm):
    md = meshing.disk(1.0, 0.15, comm=comm, order=2)  # P2 geometry: the rim is a circle
    sheet = Sheet(md.mesh, degree=2)
    v = dolfinx.fem.Function(sheet.V)
    # x.(f1 x f2) of P2 fields is a polynomial of degree 4 on each reference cell, also on the
    # curved (isoparametric P2) rim cells: degree 4 integrates volume and pressure work exactly
    dx_exact = ufl.dx(domain=md.mesh, metadata={"quadrature_degree": 4})
    forms = {
        "V": compat.form(sheet.enclosed_volume()),
        "V_lifted": compat.form(sheet.enclosed_volume(x0=(0.0, 0.0, 2.0))),
        "V_exact": compat.form(sheet.enclosed_volume(dx=dx_exact)),
        "dV": compat.form(ufl.derivative(sheet.enclosed_volume(dx=dx_exact), sheet.u, v)),
        "pvw": compat.form(sheet.pressure_virtual_work(1.0, v, dx=dx_exact)),
        "dV_default": compat.form(ufl.derivative(sheet.enclosed_volume(), sheet.u, v)),
        "pvw_default": compat.form(sheet.pressure_virtual_work(1.0, v)),
    }
    return sheet, v, forms


def test_enclosed_volume_spherical_cap(disc):
    sheet, _, forms = disc
    comm = sheet.mesh.comm
    sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], _cap_height(x)]))
    sheet.u.x.scatter_forward()
    h = CAP_HEIGHT
    exact = math.pi * h * (3 + h * h) / 6
    V = assemble(forms["V"], comm)
    V8 = assemble(forms["V_exact"], comm)
    print(f"spherical cap volume: rel error {abs(V / exact - 1):.1e} (quadrature degree 4: {abs(V8 / exact - 1):.1e})")
    assert V == pytest.approx(exact, rel=1e-4)
    assert V8 == pytest.approx(exact, rel=1e-4)
    # the flat disc encloses nothing
    sheet.u.x.array[:] = 0.0
    assert abs(assemble(forms["V"], comm)) < 1e-15


def _bubble_direction(x):
    """A smooth field vanishing on the unit circle."""
    b = 1.0 - x[0] ** 2 - x[1] ** 2
    return np.vstack([b * (0.3 + x[1]), b * (-0.2 + x[0] * x[1]), b * (1.0 + 0.5 * x[0])])


@pytest.mark.parametrize("state", ["flat", "cap", "cap_sheared"])
def test_enclosed_volume_derivative_is_pressure_work(disc, state):
    """d/du V [v] = int n.v da for v vanishing on the (fixed) boundary."""
    sheet, v, forms = disc
    comm = sheet.mesh.comm
    if state == "flat":
        sheet.u.x.array[:] = 0.0
    else:
        shear = 0.0 if state == "cap" else 0.15

        def u_cap(x):
            b = 1.0 - x[0] ** 2 - x[1] ** 2
            return np.vstack([shear * b * x[1], -shear * b * x[0] + 0.1 * shear * b, _cap_height(x)])

        sheet.u.interpolate(u_cap)
    sheet.u.x.scatter_forward()
    v.interpolate(_bubble_direction)
    bs = sheet.V.dofmap.index_map_bs
    v.x.array.reshape(-1, bs)[boundary_dofs(sheet.V)] = 0.0  # exactly zero on the rim (blocked dofs)
    v.x.scatter_forward()
    dV, pvw = assemble(forms["dV"], comm), assemble(forms["pvw"], comm)
    dVd, pvwd = assemble(forms["dV_default"], comm), assemble(forms["pvw_default"], comm)
    print(f"{state}: dV[v] vs pressure work, rel diff {abs(dV / pvw - 1):.1e} "
          f"(default quadrature: {abs(dVd / pvwd - 1):.1e})")
    assert abs(pvw) > 0.1
    assert dV == pytest.approx(pvw, rel=1e-12)
    # the Sheet's load measure dx_load integrates both exactly (degree 3p - 2)
    assert dVd == pytest.approx(pvwd, rel=1e-12)
    sheet.u.x.array[:] = 0.0


def test_enclosed_volume_of_a_lifted_flat_disc_is_zero(disc):
    """A flat disc moved 2 mm up encloses no volume with its own boundary plane (x0 on it);
    measured from the origin it is the cone of height 2 over the unit disc, 2 pi / 3."""
    sheet, _, forms = disc
    comm = sheet.mesh.comm
    sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 0 * x[0] + 2.0]))
    sheet.u.x.scatter_forward()
    try:
        V_plane = assemble(forms["V_lifted"], comm)
        V_origin = assemble(forms["V"], comm)
        area = assemble(compat.form(1.0 * sheet.dx), comm)
    finally:
        sheet.u.x.array[:] = 0.0
    assert abs(V_plane) < 1e-12
    assert V_origin == pytest.approx(2.0 * area / 3.0, rel=1e-12)
