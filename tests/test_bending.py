"""Tests of the orthotropic Kirchhoff-Love bending energy (``fenform.bending``).

Every solve uses one residual form, membrane (``materials.FibreMembrane``)
+ bending + a dead transverse load q + an end moment M, with q, M and the
fibre angle as Constants: cantilever, moment patch test and roll-up share one
compiled kernel. Run serially or with ``mpirun -n 2``: all reductions go
through ``comm.allreduce`` of assembled integrals (end values are averages
over the end edge), so no point evaluation is needed.

Measured figures (identical on dolfinx 0.5.2 and 0.9.0, 1 and 2 ranks;
beta = 12) are in the comments at the assertions and printed with -s.
Run time on this machine: ~4 s with a warm JIT cache; a cold cache compiles
the flat membrane+bending Jacobian once (~70 s) and, for the two slow tests,
the surface-mesh ones (~40 s and ~50 s).
"""

from __future__ import annotations

import math

import dolfinx
import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import bending, compat, kinematics, materials, meshing, solvers

COMM = MPI.COMM_WORLD
LENGTH, WIDTH = 20.0, 2.0  # cantilever strip (mm)
ROLL_LENGTH, ROLL_WIDTH = 20.0, 1.0  # roll-up strip (mm)
NEWTON = {"snes_linesearch_type": "basic"}  # see Strip.solve


def _sum(expr) -> float:
    return COMM.allreduce(dolfinx.fem.assemble_scalar(compat.form(expr)), op=MPI.SUM)


def _report(msg: str):
    """Measured figures, shown with ``pytest -s``."""
    if COMM.rank == 0:
        print(f"\n[bending] {msg}", flush=True)


def _constant(mesh, value=0.0):
    return dolfinx.fem.Constant(mesh, PETSc.ScalarType(value))


# --------------------------------------------------------------------------------------
# A clamped-free strip: membrane + bending, one compiled residual for every case
# --------------------------------------------------------------------------------------


class Strip:
    """Strip [0, length] x [0, width], clamped (u = 0 and slope) at x = 0, free elsewhere."""

    def __init__(self, nx: int, ny: int, diagonal: str = "right", length=LENGTH, width=WIDTH):
        self.length, self.width = length, width
        mesh = dolfinx.mesh.create_rectangle(COMM, [[0.0, 0.0], [length, width]], [nx, ny],
                                             diagonal=getattr(dolfinx.mesh.DiagonalType, diagonal))
        self.mesh = mesh
        self.angle = _constant(mesh, 0.0)
        self.sheet = sheet = kinematics.Sheet(mesh, degree=2, fibre=self.angle)
        mesh.topology.create_connectivity(1, 2)
        self.clamp = dolfinx.mesh.locate_entities_boundary(mesh, 1, lambda x: np.isclose(x[0], 0.0))
        tip = np.sort(dolfinx.mesh.locate_entities_boundary(mesh, 1, lambda x: np.isclose(x[0], length)))
        tags = dolfinx.mesh.meshtags(mesh, 1, tip, np.ones(len(tip), dtype=np.int32))
        self.ds_tip = ufl.ds(domain=mesh, subdomain_data=tags, subdomain_id=1, metadata={"quadrature_degree": 4})

        self.bend = bending.OrthotropicBending.from_plies()  # Sun et al. shell row, nu12 = 0: D12 = 0
        self.membrane = materials.FibreMembrane()
        self.q = _constant(mesh)
        self.M = _constant(mesh)
        u = sheet.u
        self.rotation = bending.curvature_integral(sheet, direction=(1.0, 0.0), clamped_facets=self.clamp)
        self.bending_energy = self.bend.energy_form(sheet, clamped_facets=self.clamp)
        Pi = (self.membrane.energy(sheet) * sheet.dx + self.bending_energy
              - self.q * u[2] * sheet.dx - self.M * self.rotation)
        F = ufl.derivative(Pi, u, ufl.TestFunction(sheet.V))
        dofs = dolfinx.fem.locate_dofs_topological(sheet.V, 1, self.clamp)
        bc = dolfinx.fem.dirichletbc(np.zeros(3, dtype=PETSc.ScalarType), dofs, sheet.V)
        # Full Newton steps: from the flat state the first step bends without
        # stretching and raises the (membrane) residual before converging
        # quadratically; a backtracking line search would stall there.
        self.problem = solvers.NonlinearProblem(F, u, [bc], prefix="bending_test_", options=NEWTON)

    def reset(self, angle=0.0, q=0.0, M=0.0):
        self.sheet.u.x.array[:] = 0.0
        self.angle.value, self.q.value, self.M.value = angle, q, M

    def tip_average(self, expr) -> float:
        return _sum(expr * self.ds_tip) / self.width


@pytest.fixture(scope="module")
def strip():
    cache = {}

    def get(nx, ny, diagonal="right", **kw):
        key = (nx, ny, diagonal, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = Strip(nx, ny, diagonal, **kw)
        return cache[key]

    return get


# --------------------------------------------------------------------------------------
# 1. Cantilever under a small uniform load, fibres along and across the strip
# --------------------------------------------------------------------------------------
#
# With D12 = 0 (nu12 = 0) the plate energy does not couple K11 and K22, so the
# cylindrical-bending field w(x) = q/(24 D)(x^4 - 4 L x^3 + 6 L^2 x^2) satisfies
# the plate equations *and* the free-edge conditions exactly: the narrow-strip
# (beam) and wide-plate (cylindrical bending) limits coincide and the tip
# deflection is q L^4/(8 D) for any width, with D = D11 (fibres along x) or
# D22 (fibres across). With D12 != 0 they differ (D11 - D12^2/D22 vs D11,
# plus a clamp boundary layer), which is why D12 = 0 is the case tested.
# q is chosen so that delta/L = 2.5e-4: geometric nonlinearity ~ (delta/L)^2.

CANTILEVER_MESHES = ((8, 1), (16, 2), (32, 4))  # h = 2.5, 1.25, 0.625 mm


@pytest.fixture(scope="module")
def cantilever(strip):
    out = {}
    for fibre, angle in (("along", 0.0), ("across", math.pi / 2)):
        errors = []
        for nx, ny in CANTILEVER_MESHES:
            s = strip(nx, ny)
            D = s.bend.D11 if fibre == "along" else s.bend.D22
            delta = 2.5e-4 * LENGTH
            q = 8.0 * D * delta / LENGTH**4
            s.reset(angle=angle, q=q)
            s.problem.solve()
            w = s.tip_average(s.sheet.u[2])
            errors.append((w - delta) / delta)
        out[fibre] = np.array(errors)
    for fibre, e in out.items():
        _report(f"cantilever, fibres {fibre}: relative tip errors {e} at nx = {[m[0] for m in CANTILEVER_MESHES]}")
    return out


@pytest.mark.parametrize("fibre", ["along", "across"])
def test_cantilever_tip_deflection(cantilever, fibre):
    e = cantilever[fibre]
    # measured: along -3.35e-3, -1.01e-3, -2.87e-4; across -4.67e-3, -1.23e-3, -3.1e-4
    assert abs(e[0]) < 1e-2, f"8 elements along: error {e[0]:.2e}"
    assert abs(e[1]) < 2e-3, f"16 elements along: error {e[1]:.2e}"
    assert abs(e[2]) < 6e-4, f"32 elements along: error {e[2]:.2e}"
    rates = np.log2(np.abs(e[:-1] / e[1:]))
    assert np.all(rates > 1.5), f"observed convergence rates {rates}"  # measured 1.7-1.9
    # Richardson extrapolation with the observed rate lands on the exact value
    p = np.log2((e[0] - e[1]) / (e[1] - e[2]))
    extrapolated = e[2] + (e[2] - e[1]) / (2**p - 1)
    assert abs(extrapolated) < 1.5e-4, f"extrapolated error {extrapolated:.2e} (rate {p:.2f})"


def test_end_moment_patch_test(strip):
    """Pure bending w = M x^2/(2D) is P2-exact: the C0-IP solution reproduces it
    (consistency term and weak clamp) to linearisation error, on a mesh with
    diagonal facets. A wrong sign of the consistency term fails this at O(1)."""
    s = strip(8, 1)
    D = s.bend.D11
    kappa = 1e-5  # kappa L = 2e-4: nonlinear terms ~ 1e-8
    s.reset(M=D * kappa)
    s.problem.solve()
    w = s.tip_average(s.sheet.u[2])
    exact = kappa * LENGTH**2 / 2
    assert w == pytest.approx(exact, rel=1e-6)
    slope = s.tip_average(s.sheet.F()[2, 0])
    assert slope == pytest.approx(kappa * LENGTH, rel=1e-6)


# --------------------------------------------------------------------------------------
# 2. Roll-up: an end moment M = 2 pi D / L bends the strip into a full circle
# --------------------------------------------------------------------------------------
#
# Crossed-diagonal meshes (symmetric about the strip axis): with G12 ~ 0 the
# twist stiffness D66 is ~1e-4 D11 and the discretisation error of an
# asymmetric mesh turns the roll into a helix (end off the axis by mm).

ROLL_MESHES = (20, 40)  # elements along L; the circle has R = L/(2 pi) = 3.18 mm


@pytest.fixture(scope="module")
def rolled(strip):
    out = {}
    for nx in ROLL_MESHES:
        s = strip(nx, 1, "crossed", length=ROLL_LENGTH, width=ROLL_WIDTH)
        M = 2 * math.pi * s.bend.D11 / ROLL_LENGTH
        s.reset()
        stepper = solvers.LoadStepper(s.problem, lambda t, s=s, M=M: setattr(s.M, "value", t * M),
                                      dt0=0.1, dt_max=0.25)
        stepper.run()
        x = s.sheet.position()
        f1 = s.sheet.F() * ufl.as_vector([1.0, 0.0])
        end = np.array([s.tip_average(x[i]) for i in range(3)])
        tangent = np.array([s.tip_average(f1[i]) for i in range(3)])
        tangent /= np.linalg.norm(tangent)
        out[nx] = dict(
            gap=float(np.linalg.norm(end - np.array([0.0, ROLL_WIDTH / 2, 0.0])) / ROLL_LENGTH),
            angle=math.atan2(float(np.linalg.norm(np.cross(tangent, [1.0, 0.0, 0.0]))), float(tangent[0])),
            lateral=abs(end[1] - ROLL_WIDTH / 2),
            rotation=_sum(s.rotation) / ROLL_WIDTH,
            steps=len(stepper.history),
        )
        _report(f"roll-up nx = {nx}: " + ", ".join(f"{k} {v:.3e}" for k, v in out[nx].items()))
    return out


def test_rollup_closes(rolled):
    fine, coarse = rolled[ROLL_MESHES[-1]], rolled[ROLL_MESHES[0]]
    # measured: |x(L) - x(0)|/L = 1.1e-2 (20), 4.3e-4 (40); end tangent 6.9e-2, 2.8e-3 rad
    assert fine["gap"] < 1e-3, f"end misses the clamp by {fine['gap']:.2e} L"
    assert fine["angle"] < 5e-3, f"end tangent off by {fine['angle']:.2e} rad"
    assert coarse["gap"] > 4 * fine["gap"], (coarse["gap"], fine["gap"])
    assert coarse["angle"] > 4 * fine["angle"], (coarse["angle"], fine["angle"])
    assert fine["lateral"] < 1e-9 * ROLL_LENGTH  # symmetric mesh: no helix
    # the work-conjugate rotation is 2 pi
    assert fine["rotation"] == pytest.approx(2 * math.pi, rel=2e-3)


# --------------------------------------------------------------------------------------
# 3. Rigid motions and curved references
# --------------------------------------------------------------------------------------

CYL_R, CYL_ALPHA, CYL_W = 10.0, math.pi / 3, 5.0  # cylinder segment, axis along y


def _rotation_matrix():
    a, b = 1.0, 0.7
    Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    return Rx @ Ry


def _rigid(x):
    X = np.vstack([x[0], x[1], x[2]])
    return (_rotation_matrix() - np.eye(3)) @ X + np.array([[1.0], [-2.0], [3.0]])


def cylinder_segment(n: int, order: int, width: float = CYL_W, m: int | None = None):
    """Structured triangles on R (sin phi, ., cos phi), |phi| < alpha, 0 < y < width:
    n divisions around, m (default n/4) across; geometry of degree ``order``."""
    m = max(2, n // 4) if m is None else m
    with meshing.gmsh_session("cylinder", COMM) as gmsh:
        if COMM.rank == 0:
            occ = gmsh.model.occ
            c = occ.addPoint(0, 0, 0)
            p0 = occ.addPoint(-CYL_R * math.sin(CYL_ALPHA), 0, CYL_R * math.cos(CYL_ALPHA))
            p1 = occ.addPoint(CYL_R * math.sin(CYL_ALPHA), 0, CYL_R * math.cos(CYL_ALPHA))
            arc = occ.addCircleArc(p0, c, p1)
            out = occ.extrude([(1, arc)], 0, width, 0)
            occ.synchronize()
            surface = [t for d, t in out if d == 2][0]
            gmsh.model.addPhysicalGroup(2, [surface], 1)
            for d, t in gmsh.model.getBoundary([(2, surface)], oriented=False):
                box = gmsh.model.getBoundingBox(d, t)
                gmsh.model.mesh.setTransfiniteCurve(t, (m if box[4] - box[1] > 0.5 * width else n) + 1)
            gmsh.model.mesh.setTransfiniteSurface(surface, "Alternate")
            gmsh.model.mesh.generate(2)
            gmsh.model.mesh.setOrder(order)
        mesh, _, _ = compat.model_to_mesh(gmsh.model if COMM.rank == 0 else None, COMM, 0, gdim=3)
    return mesh


class Cylinder:
    def __init__(self, n, order):
        self.mesh = cylinder_segment(n, order)
        X = ufl.SpatialCoordinate(self.mesh)
        circumferential = ufl.as_vector([X[2], 0.0, -X[0]])
        self.sheet = kinematics.Sheet(self.mesh, degree=2, fibre=circumferential)
        self.bend = bending.OrthotropicBending.from_plies()
        self.energy = compat.form(self.bend.energy_form(self.sheet))
        self.exact_flat = 0.5 * self.bend.D11 / CYL_R**2 * (2 * CYL_ALPHA * CYL_R * CYL_W)

    def energy_of(self, f) -> float:
        self.sheet.u.interpolate(f)
        return COMM.allreduce(dolfinx.fem.assemble_scalar(self.energy), op=MPI.SUM)


@pytest.fixture(scope="module")
def cylinders():
    return {(n, order): Cylinder(n, order) for order in (1, 2) for n in (8, 16, 32)
            if order == 2 or n == 16}


def _flatten(x):
    """Unroll the cylinder onto z = 0 (isometric): (R phi, y, 0)."""
    phi = np.arctan2(x[0], x[2])
    return np.vstack([CYL_R * phi - x[0], np.zeros_like(x[1]), -x[2]])


@pytest.mark.parametrize("order", [1, 2])
def test_curved_reference_rest_and_rigid_motion(cylinders, order):
    c = cylinders[(16, order)]
    scale = c.exact_flat
    rest = c.energy_of(lambda x: np.zeros((3, x.shape[1])))
    rigid = c.energy_of(_rigid)
    # measured: ~1e-32 and ~1e-27 (against a bending energy scale of 2e-2)
    assert abs(rest) < 1e-14 * scale
    assert abs(rigid) < 1e-12 * scale


def test_flat_reference_rigid_motion(strip):
    """A rigid motion costs nothing, the clamp moving with it (``clamp_normal``)."""
    s = strip(8, 1)
    s.reset(angle=0.4)
    s.sheet.u.interpolate(lambda x: _rigid(np.vstack([x[0], x[1], np.zeros_like(x[0])])))
    normal = dolfinx.fem.Constant(s.mesh, np.array(_rotation_matrix()[:, 2], dtype=PETSc.ScalarType))
    W = _sum(s.bend.energy_form(s.sheet, clamped_facets=s.clamp, clamp_normal=normal))
    Wm = _sum(s.membrane.energy(s.sheet) * s.sheet.dx)
    assert abs(W) < 1e-14 and abs(Wm) < 1e-12, (W, Wm)  # measured ~1e-30
    assert _sum(s.bending_energy) > 1e-3  # while the fixed clamp resists


def test_cylinder_bent_flat(cylinders):
    """The flat interpolant of an unrolled P2-geometry cylinder costs 1/2 D11 / R^2 x area.

    (Not so on a faceted, P1-geometry reference: an exactly flat state removes
    the reference kinks, which the penalty charges ~beta times the continuum
    energy -- measured 10.3, 11.2, 11.6 for the same meshes; the *equilibrium*
    is right on both, see test_cylinder_unrolled_by_end_moment.)"""
    ratios = np.array([cylinders[(n, 2)].energy_of(_flatten) / cylinders[(n, 2)].exact_flat
                       for n in (8, 16, 32)])
    err = np.abs(ratios - 1.0)
    _report(f"cylinder bent flat: energy / (D11 A / 2 R^2) = {ratios} at n = 8, 16, 32")
    # measured: ratio 0.99897, 0.99987, 0.99998 (h = 2.6, 1.3, 0.65 mm on R = 10)
    assert err[0] < 3e-3 and err[1] < 5e-4 and err[2] < 1e-4, ratios
    rates = np.log2(err[:-1] / err[1:])
    assert np.all(rates > 2.0), rates  # measured 3.0, 2.9


@pytest.mark.slow
@pytest.mark.parametrize("order", [1, 2])
def test_cylinder_unrolled_by_end_moment(order):
    """A cylindrical strip (R = 10, 120 degrees, fibres around) clamped at one end
    and loaded by the end moment M = D11/R unrolls into the flat tangent strip,
    storing 1/2 D11/R^2 x area: the reference curvature (P2 geometry) or the
    reference kinks (P1 geometry: the cells curve and keep the kinks) are
    measured consistently. Slow: compiles the surface-mesh Jacobian (~40-50 s)."""
    width, length = 1.0, 2 * CYL_ALPHA * CYL_R
    x0 = -CYL_R * math.sin(CYL_ALPHA)
    t0 = np.array([math.cos(CYL_ALPHA), 0.0, math.sin(CYL_ALPHA)])  # tangent at the clamp
    expected_end = np.array([x0, width / 2, CYL_R * math.cos(CYL_ALPHA)]) + length * t0
    errors, energies = [], []
    for n in (16, 32):
        mesh = cylinder_segment(n, order, width=width, m=2)
        X = ufl.SpatialCoordinate(mesh)
        sheet = kinematics.Sheet(mesh, degree=2, fibre=ufl.as_vector([X[2], 0.0, -X[0]]))
        mesh.topology.create_connectivity(1, 2)
        clamp = dolfinx.mesh.locate_entities_boundary(mesh, 1, lambda x: np.isclose(x[0], x0))
        tip = np.sort(dolfinx.mesh.locate_entities_boundary(mesh, 1, lambda x: np.isclose(x[0], -x0)))
        tags = dolfinx.mesh.meshtags(mesh, 1, tip, np.ones(len(tip), dtype=np.int32))
        ds_tip = ufl.ds(domain=mesh, subdomain_data=tags, subdomain_id=1)
        bend = bending.OrthotropicBending.from_plies()
        M = _constant(mesh)
        energy = bend.energy_form(sheet, clamped_facets=clamp)
        Pi = (materials.FibreMembrane().energy(sheet) * sheet.dx + energy
              - M * bending.curvature_integral(sheet, clamped_facets=clamp))
        F = ufl.derivative(Pi, sheet.u, ufl.TestFunction(sheet.V))
        dofs = dolfinx.fem.locate_dofs_topological(sheet.V, 1, clamp)
        bc = dolfinx.fem.dirichletbc(np.zeros(3, dtype=PETSc.ScalarType), dofs, sheet.V)
        problem = solvers.NonlinearProblem(F, sheet.u, [bc], prefix="bending_unroll_", options=NEWTON)
        moment = bend.D11 / CYL_R
        solvers.LoadStepper(problem, lambda t: setattr(M, "value", t * moment), dt0=0.25, dt_max=0.5).run()
        x = sheet.position()
        end = np.array([_sum(x[i] * ds_tip) for i in range(3)]) / width
        errors.append(float(np.linalg.norm(end - expected_end) / length))
        energies.append(float(_sum(energy) / (0.5 * bend.D11 / CYL_R**2 * length * width)))
        problem.destroy()
    _report(f"cylinder unrolled, geometry P{order}: end error / L {errors}, energy ratio {energies} at n = 16, 32")
    # measured: P1 1.7e-2, 9.6e-4 (energy 0.967, 0.998); P2 1.5e-5, 3.1e-7 (energy 1.0000)
    assert errors[1] < (3e-3 if order == 1 else 1e-5), errors
    assert errors[0] > 8 * errors[1], errors
    assert energies[1] == pytest.approx(1.0, abs=5e-3 if order == 1 else 1e-4)


# --------------------------------------------------------------------------------------
# 4. Parameters
# --------------------------------------------------------------------------------------


def test_from_plies_defaults():
    b = bending.OrthotropicBending.from_plies()
    assert b.D11 == pytest.approx(0.0430, abs=5e-5)  # docs/design.md section 3.2: E1 t^3/12
    assert b.D22 == pytest.approx(0.0065, abs=5e-5)
    assert b.D12 == 0.0 and b.D66 == pytest.approx(1e-3 * b.D22)
    assert bending.OrthotropicBending().stiffness() == pytest.approx(b.stiffness(), rel=1e-15)
    c = bending.OrthotropicBending.from_plies(E1=33.0, E2=5.0, G12=1.0, nu12=0.3, thickness=0.5)
    d = 1 - 0.3**2 * 5 / 33
    f = 0.5**3 / 12
    assert c.stiffness() == pytest.approx((33 / d * f, 0.3 * 5 / d * f, 5 / d * f, 1.0 * f))


@pytest.mark.parametrize("kwargs, name", [
    (dict(D11=0.0), "D11"), (dict(D11=-1.0), "D11"), (dict(D11=float("nan")), "D11"),
    (dict(D22=0.0), "D22"), (dict(D22="1"), "D22"),
    (dict(D66=-1e-6), "D66"),
    (dict(D11=1.0, D22=1.0, D12=1.0), "D12"), (dict(D11=1.0, D22=1.0, D12=-2.0), "D12"),
    (dict(penalty=0.0), "penalty"), (dict(quadrature_degree=0), "quadrature_degree"),
    (dict(facet_quadrature_degree=2.5), "facet_quadrature_degree"),
])
def test_invalid_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        bending.OrthotropicBending(**kwargs)


@pytest.mark.parametrize("kwargs, name", [
    (dict(E1=0.0), "E1"), (dict(E2=-5.0), "E2"), (dict(G12=-1.0), "G12"),
    (dict(thickness=0.0), "thickness"), (dict(nu12=3.0), "nu12"), (dict(penalty=-1.0), "penalty"),
])
def test_invalid_ply_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        bending.OrthotropicBending.from_plies(**kwargs)


def test_needs_p2_displacement():
    mesh = dolfinx.mesh.create_rectangle(COMM, [[0.0, 0.0], [1.0, 1.0]], [2, 2])
    with pytest.raises(ValueError, match="P2"):
        bending.OrthotropicBending().energy_form(kinematics.Sheet(mesh, degree=1))


def test_clamped_facet_arguments_agree(strip):
    """Indices, (MeshTags, marker) and a ds Measure select the same clamp."""
    s = strip(8, 1)
    s.reset()
    s.sheet.u.interpolate(lambda x: np.vstack([0.01 * x[1], 0.02 * x[0] * x[1], 1e-3 * np.sin(x[0])]))
    facets = np.sort(s.clamp)
    tags = dolfinx.mesh.meshtags(s.mesh, 1, facets, np.full(len(facets), 7, dtype=np.int32))
    ds = ufl.ds(domain=s.mesh, subdomain_data=tags, subdomain_id=7)
    values = [_sum(s.bend.energy_form(s.sheet, clamped_facets=c)) for c in (facets, (tags, 7), ds)]
    free = _sum(s.bend.energy_form(s.sheet))
    assert values[1] == pytest.approx(values[0], rel=1e-12)
    assert values[2] == pytest.approx(values[0], rel=1e-12)
    assert abs(values[0] - free) > 1e-3 * abs(free)  # the clamp terms are there


def test_region_bends_only_its_cells_and_facets(strip):
    """``energy_form(region=r)``: a layer bending on part of the sheet (the forming scene's
    preform on the diaphragms). Region: the cells of x < 10 mm on the 20 x 2 mm strip.

    - Pure bending w = kappa x^2/2 is P2-exact (no kinks): the region's energy is
      D11 kappa^2/2 x its area, half the whole sheet's.
    - A kink w = s |x - x0| on a facet line has no cell curvature: its energy is all facet
      terms. Inside the region (x0 = 5) it is the whole sheet's; outside (x0 = 15) and on
      the region's boundary (x0 = 10, the layer's free edge) it is zero.
    """
    s = strip(8, 1)  # facet lines at x = 2.5 k
    V0 = compat.function_space(s.mesh, "DG", 0)
    r = dolfinx.fem.Function(V0)
    r.interpolate(lambda x: (x[0] < 10.0).astype(float))
    whole, part = s.bend.energy_form(s.sheet), s.bend.energy_form(s.sheet, region=r)
    kappa = 1e-4  # kappa L = 2e-3: the nonlinear terms ~ 4e-6 of the energy
    s.reset()
    s.sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 0.5 * kappa * x[0] ** 2]))
    exact = 0.5 * s.bend.D11 * kappa**2 * 10.0 * WIDTH
    assert _sum(part) == pytest.approx(exact, rel=1e-4)
    assert _sum(whole) == pytest.approx(2 * exact, rel=1e-4)
    for x0, inside in ((5.0, True), (15.0, False), (10.0, False)):
        s.reset()
        s.sheet.u.interpolate(lambda x, x0=x0: np.vstack([0 * x[0], 0 * x[0], 1e-3 * np.abs(x[0] - x0)]))
        e_whole, e_part = _sum(whole), _sum(part)
        assert e_whole > 0
        if inside:
            assert e_part == pytest.approx(e_whole, rel=1e-12)
        else:
            assert abs(e_part) < 1e-12 * e_whole, (x0, e_part, e_whole)
    s.reset()
