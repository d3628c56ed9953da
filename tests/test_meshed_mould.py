"""A user's mould from a mesh or a CAD file (``fenform.meshed_mould``) and the fitted height it
rests on (``tools.FittedHeight``, ``tools.HermiteTable(gradient="differences")``): exactness on
polynomials, convergence to the analytic twisted plate with the mesh size, the files it reads and
the ones it refuses."""

from __future__ import annotations

import math

import meshio
import numpy as np
import pytest
from mpi4py import MPI

from fenform.meshed_mould import MeshedMould, read_mould
from fenform.mould import PART, PLATFORM, SKIRT, TwistedPlate
from fenform.tools import FittedHeight, HermiteTable


def _grid_surface(f, lo=0.0, hi=100.0, n=21):
    """A triangulated graph z = f(x, y) over [lo, hi]^2: points (n^2, 3), triangles."""
    x = np.linspace(lo, hi, n)
    X, Y = np.meshgrid(x, x, indexing="ij")
    P = np.column_stack([X.ravel(), Y.ravel(), f(X.ravel(), Y.ravel())])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    T = np.concatenate([np.column_stack([a, a + n, a + n + 1]), np.column_stack([a, a + n + 1, a + 1])])
    return P, T


def _dome(x, y, cx=50.0, cy=50.0, R=60.0, H=20.0):
    """A spherical cap of height H and base radius sqrt(R^2 - (R - H)^2)... on z = 0: here a cap of the
    sphere of radius R whose top is H above the floor (0 outside its base circle)."""
    r2 = (x - cx) ** 2 + (y - cy) ** 2
    return np.maximum(np.sqrt(np.maximum(R * R - r2, 0.0)) - (R - H), 0.0)


# ------------------------------------------------------------------------------ the fitted height
def test_fitted_height_reproduces_quadratics():
    """The moving least-squares quadratic is exact, with its slope, on a quadratic graph sampled
    at scattered points (to 1e-9: the Tikhonov whisker biases it by 1e-12 of the curvature terms)."""
    rng = np.random.default_rng(1)
    P = rng.uniform(-10, 10, (400, 2))
    q = lambda x, y: 1.5 + 0.3 * x - 0.2 * y + 0.05 * x * x - 0.02 * x * y + 0.01 * y * y  # noqa: E731
    fit = FittedHeight(np.column_stack([P, q(P[:, 0], P[:, 1])]), radius=3.0)
    x, y = rng.uniform(-8, 8, (2, 200))
    f, g = fit(x, y)
    assert np.max(np.abs(f - q(x, y))) < 1e-9
    assert np.max(np.abs(g[:, 0] - (0.3 + 0.1 * x - 0.02 * y))) < 1e-9
    assert np.max(np.abs(g[:, 1] - (-0.2 - 0.02 * x + 0.02 * y))) < 1e-9
    assert np.max(np.abs(fit.residual())) < 1e-9


def test_hermite_table_of_differenced_heights_is_exact_on_cubics():
    """``gradient="differences"``: the heights alone, differenced at fourth order, give the
    bicubic Hermite table of a cubic exactly (value, gradient and Hessian; the cross derivative
    too, on the grid's edge rows), the f evaluations only."""
    f = lambda x, y: x ** 3 - 2 * x * x * y + 0.7 * x * y * y + 0.5 * y ** 3 + x * y - y + 2.0  # noqa: E731
    calls = []

    def heights(x, y):
        calls.append(np.size(x))
        return f(x, y), np.full(np.shape(x) + (2,), np.nan)  # the gradient is never read

    table = HermiteTable(heights, (-1.0, 1.0, -2.0, 1.5), 0.25, gradient="differences")
    x, y = np.random.default_rng(2).uniform([-1, -2], [1, 1.5], (300, 2)).T
    z, g, (hxx, hxy, hyy) = table(x, y, hessian=True)
    assert np.max(np.abs(z - f(x, y))) < 1e-11
    assert np.max(np.abs(g[:, 0] - (3 * x * x - 4 * x * y + 0.7 * y * y + y))) < 1e-10
    assert np.max(np.abs(g[:, 1] - (-2 * x * x + 1.4 * x * y + 1.5 * y * y + x - 1))) < 1e-10
    assert np.max(np.abs(hxx - (6 * x - 4 * y))) < 1e-9 and np.max(np.abs(hxy - (-4 * x + 1.4 * y + 1))) < 1e-9
    assert np.max(np.abs(hyy - (1.4 * x + 3 * y))) < 1e-9
    assert sum(calls) == (9 + 4) * (15 + 4)  # the grid and two ghost nodes on every side
    with pytest.raises(ValueError, match="gradient must be"):
        HermiteTable(heights, (0, 1, 0, 1), 0.5, gradient="exact")


@pytest.mark.serial
def test_meshed_twisted_plate_converges_to_the_analytic_one():
    """The twisted plate through its gmsh mesh at 4 and 2 mm against the analytic height at 50 k
    random points: on the part (smooth) the gap error falls at least as h^2.5 and the normal's
    as h^1.7 (measured 3.2 and 2.3; the fit reproduces quadratics: h^3 and h^2), the labels agree,
    and the platform and skirt (C1 seams, where the curvature jumps) converge too (measured rates
    3.3 and 2.6 in the 95th percentile of the gap)."""
    plate = TwistedPlate()
    xmin, xmax, ymin, ymax = plate.chamber_bounds
    rng = np.random.default_rng(0)
    x, y = rng.uniform(xmin, xmax, 50_000), rng.uniform(ymin, ymax, 50_000)
    z0, label, g0 = plate.evaluate(x, y, gradient=True)
    n0 = np.column_stack([-g0, np.ones(len(x))])
    n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
    err = {}
    for h in (4.0, 2.0):
        mould = MeshedMould.from_twisted_plate(plate, h, comm=MPI.COMM_SELF)
        z, lab, g = mould.evaluate(x, y, gradient=True)
        n = np.column_stack([-g, np.ones(len(x))])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        gap = np.abs(z - z0) * n0[:, 2]
        ang = np.degrees(np.arccos(np.clip(np.sum(n * n0, axis=1), -1, 1)))
        part = label == PART
        assert np.mean((lab == PART) != part) < 1e-3
        err[h] = {"part_gap": gap[part].max(), "part_normal": ang[part].max(),
                  "platform_gap": np.percentile(gap[label == PLATFORM], 95),
                  "skirt_gap": np.percentile(gap[label == SKIRT], 95)}
        assert mould.part_area() == pytest.approx(plate.part_area(), rel=1e-3)
    rate = {k: math.log2(err[4.0][k] / err[2.0][k]) for k in err[2.0]}
    assert err[2.0]["part_gap"] < 1e-4 and err[2.0]["part_normal"] < 0.01  # measured 2.4e-5 mm, 0.0022 deg
    assert rate["part_gap"] > 2.5 and rate["part_normal"] > 1.7, rate
    assert rate["platform_gap"] > 1.5 and rate["skirt_gap"] > 1.5, rate


# ------------------------------------------------------------------------------ files
@pytest.fixture(scope="module")
def dome_files(tmp_path_factory, comm):
    """A dome on a floor as binary STL (mould, and the cap as the part), .msh (group 'part') and
    OBJ; written by rank 0."""
    folder = comm.bcast(str(tmp_path_factory.mktemp("dome")) if comm.rank == 0 else None, root=0)
    if comm.rank == 0:
        P, T = _grid_surface(_dome, n=51)
        c = P[T].mean(axis=1)
        cap = np.hypot(c[:, 0] - 50, c[:, 1] - 50) < 30.0
        meshio.write(f"{folder}/dome.stl", meshio.Mesh(P, [("triangle", T)]), binary=True)
        meshio.write(f"{folder}/dome.obj", meshio.Mesh(P, [("triangle", T)]))
        used = np.unique(T[cap])
        remap = np.full(len(P), -1)
        remap[used] = np.arange(len(used))
        meshio.write(f"{folder}/cap.stl", meshio.Mesh(P[used], [("triangle", remap[T[cap]])]), binary=True)
        import gmsh

        gmsh.initialize()
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("dome")
        for tag, sel in ((1, cap), (2, ~cap)):
            gmsh.model.addDiscreteEntity(2, tag)
        gmsh.model.mesh.addNodes(2, 2, list(range(1, len(P) + 1)), P.ravel().tolist())
        for tag, sel in ((1, cap), (2, ~cap)):
            tris = T[sel] + 1
            gmsh.model.mesh.addElementsByType(tag, 2, [], tris.ravel().tolist())
        gmsh.model.addPhysicalGroup(2, [1], 1)
        gmsh.model.setPhysicalName(2, 1, "part")
        gmsh.model.addPhysicalGroup(2, [2], 2)
        gmsh.model.setPhysicalName(2, 2, "floor")
        gmsh.write(f"{folder}/dome.msh")
        gmsh.finalize()
    comm.Barrier()
    return folder


def test_read_mould_from_stl_obj_and_msh(dome_files, comm):
    """The same dome read three ways gives the same mould: its part area (the cap within 30 mm
    of the axis, to the mesh's resolution), chamber, floor, and heights within the fit's error of
    the cap (at 2 mm spacing: R = 60 mm, O(r^3 / R^2) ~ 0.01 mm)."""
    d = dome_files
    moulds = [read_mould(f"{d}/dome.stl", part=f"{d}/cap.stl", comm=comm),
              read_mould(f"{d}/dome.obj", part=f"{d}/cap.stl", comm=comm),
              read_mould(f"{d}/dome.msh", comm=comm)]
    x, y = np.random.default_rng(3).uniform(30, 70, (2, 500))
    for m in moulds:
        assert m.chamber_bounds == pytest.approx((0.0, 100.0, 0.0, 100.0))
        assert m.floor == pytest.approx(0.0, abs=1e-12)
        assert m.part_area() == pytest.approx(moulds[0].part_area(), rel=1e-7)  # OBJ: text coordinates
        z, label = m.evaluate(x, y)
        inside = np.hypot(x - 50, y - 50) < 25
        assert np.all(label[inside] == PART)
        assert np.max(np.abs(z - _dome(x, y))[inside]) < 0.02
    # the cap's area: 2 pi R (R - sqrt(R^2 - a^2)) with a ~ 30 mm (the triangles' centroids within 30)
    a = 30.0
    assert moulds[0].part_area() == pytest.approx(2 * math.pi * 60 * (60 - math.sqrt(60 ** 2 - a * a)), rel=0.1)


def test_read_mould_refuses_bad_files(dome_files, tmp_path_factory, comm):
    d = dome_files
    with pytest.raises(ValueError, match="no such file"):
        read_mould(f"{d}/none.stl", part=f"{d}/cap.stl", comm=comm)
    with pytest.raises(ValueError, match="no named surfaces: give the part as a second surface file"):
        read_mould(f"{d}/dome.stl", comm=comm)
    with pytest.raises(ValueError, match="the part file .*no such file"):
        read_mould(f"{d}/dome.stl", part=f"{d}/nocap.stl", comm=comm)
    with pytest.raises(ValueError, match="no surface named 'lid'"):
        read_mould(f"{d}/dome.msh", part="lid", comm=comm)
    bad = comm.bcast(str(tmp_path_factory.mktemp("bad")) if comm.rank == 0 else None, root=0)
    if comm.rank == 0:
        with open(f"{bad}/junk.stl", "w") as f:
            f.write("this is not a mesh\n")
    comm.Barrier()
    with pytest.raises(ValueError, match="junk.stl"):
        read_mould(f"{bad}/junk.stl", part=f"{d}/cap.stl", comm=comm)


def test_meshed_mould_refuses_what_is_not_a_height_field():
    """An overhang (a second sheet above the floor), a part facing down, a part off the mould."""
    P, T = _grid_surface(lambda x, y: 0.0 * x, n=21)
    part = np.zeros(len(T), bool)
    part[:20] = True
    Q, U = _grid_surface(lambda x, y: 0.0 * x + 20.0, lo=30.0, hi=70.0, n=9)
    with pytest.raises(ValueError, match="not a height field over"):
        MeshedMould(np.vstack([P, Q]), np.vstack([T, U + len(P)]), np.concatenate([part, np.zeros(len(U), bool)]))
    # a vertical wall in the part
    wall = np.array([[10.0, 10.0, 0.0], [20.0, 10.0, 0.0], [20.0, 10.0, 10.0]])
    with pytest.raises(ValueError, match="part is not a height field under the diaphragm"):
        MeshedMould(P, T, (wall, np.array([[0, 1, 2]])))
    with pytest.raises(ValueError, match="does not lie on the mould"):
        MeshedMould(P, T, (Q, U))
    with pytest.raises(ValueError, match="the part has no triangles"):
        MeshedMould(P, T, np.zeros(len(T), bool))


def test_meshed_mould_frame_and_outline():
    """On a plane tilted by alpha about x the frame's normal is (0, -sin a, cos a), the reference
    direction (y) projected is (0, cos a, sin a); the part's outline is its square, the default
    preform its hull grown by the margin (a rounded square: area s^2 + 4 s m + pi m^2)."""
    a = math.radians(20.0)
    P, T = _grid_surface(lambda x, y: math.tan(a) * y, n=11)
    c = P[T].mean(axis=1)
    part = (c[:, 0] > 20) & (c[:, 0] < 80) & (c[:, 1] > 20) & (c[:, 1] < 80)
    m = MeshedMould(P, T, part)
    X, n, t = m.surface_frame(np.array([[50.0, 50.0, 30.0]]))
    assert X[0] == pytest.approx([50.0, 50.0, 50 * math.tan(a)], abs=1e-9)
    assert n[0] == pytest.approx([0.0, -math.sin(a), math.cos(a)], abs=1e-9)
    assert t[0] == pytest.approx([0.0, math.cos(a), math.sin(a)], abs=1e-9)
    o = m.outline("part")
    assert o.min(axis=0) == pytest.approx([20.0, 20.0]) and o.max(axis=0) == pytest.approx([80.0, 80.0])
    pre = m.preform_outline(5.0)
    area = 0.5 * abs(np.sum(pre[:, 0] * np.roll(pre[:, 1], -1) - np.roll(pre[:, 0], -1) * pre[:, 1]))
    assert area == pytest.approx(60 ** 2 + 4 * 60 * 5 + math.pi * 25, rel=2e-3)


def test_a_cad_block_of_twelve_triangles_is_fitted_flat():
    """A closed 100 x 100 x 20 mm box (12 triangles, its top the part): the large facets are sampled
    (the spacing at most 5 % of the extent), the top fits flat at 20 mm to round-off, and the wall
    at its edge is reported (``edge_height``: 20 mm above the floor, its lowest point)."""
    V = np.array([[x, y, z] for z in (0.0, 20.0) for y in (0.0, 100.0) for x in (0.0, 100.0)])
    T = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7],
                  [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    part = np.zeros(len(T), bool)
    part[[2, 3]] = True
    m = MeshedMould(V, T, part)
    x, y = np.random.default_rng(4).uniform(5, 95, (2, 200))
    z, label = m.evaluate(x, y)
    assert np.max(np.abs(z - 20.0)) < 1e-9 and np.all(label == PART)
    assert m.fit_spacing == pytest.approx(5.0) and m.edge_height == pytest.approx(20.0)
    assert m.part_area() == pytest.approx(1e4)


def test_msh_quadrilaterals_are_split(tmp_path_factory, comm):
    """A recombined (quadrilateral) gmsh mesh of a 100 x 100 mm square, its group 'part': both
    halves of every quadrilateral count (the part's area is the square's)."""
    folder = comm.bcast(str(tmp_path_factory.mktemp("quads")) if comm.rank == 0 else None, root=0)
    if comm.rank == 0:
        from fenform.meshing import gmsh_session

        with gmsh_session("quads", MPI.COMM_SELF) as gmsh:
            s = gmsh.model.occ.addRectangle(0, 0, 0, 100, 100)
            gmsh.model.occ.synchronize()
            gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [s]), "part")
            gmsh.option.setNumber("Mesh.MeshSizeMax", 10.0)
            gmsh.option.setNumber("Mesh.RecombineAll", 1)
            gmsh.model.mesh.generate(2)
            gmsh.write(f"{folder}/square.msh")
    comm.Barrier()
    m = read_mould(f"{folder}/square.msh", comm=comm)
    assert m.part_area() == pytest.approx(1e4, rel=1e-12)
