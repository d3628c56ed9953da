"""The twisted-plate mould (docs/design.md section 4) and STEP moulds: geometry, mesh, validation.

Runs serially and under ``mpirun -n 2`` (gmsh on rank 0, sums by allreduce).
The 8 mm mesh is built once per module; the 4 mm one once for the convergence
and .msh checks; the 2 mm convergence point is ``slow``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import dolfinx
import dolfinx.fem
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fenform import compat
from fenform.mould import (FLOOR, OUTSIDE, PART, PLATFORM, REGION_NAMES, SKIRT, CURVE_NAMES, TwistedPlate,
                           from_step, read_msh)

MESHES = Path(__file__).resolve().parents[1] / "meshes"
COMM = MPI.COMM_WORLD


@pytest.fixture(scope="module")
def plate():
    return TwistedPlate()


@pytest.fixture(scope="module")
def md8(plate):
    return plate.build(COMM, 8.0)


@pytest.fixture(scope="module")
def md4(plate):
    return plate.build(COMM, 4.0)


def _owned_cells(md, name):
    cells = md.cell_tags.find(md.names[name])
    return cells[cells < md.mesh.topology.index_map(2).size_local]


def _cell_points(md, cells):
    return md.mesh.geometry.x[compat.geometry_dofmap(md.mesh)[cells]]  # (n, 3, 3)


def _area(md, name):
    dx = ufl.Measure("dx", domain=md.mesh, subdomain_data=md.cell_tags)
    local = dolfinx.fem.assemble_scalar(compat.form(dolfinx.fem.Constant(md.mesh, 1.0) * dx(md.names[name])))
    return COMM.allreduce(local, op=MPI.SUM)


def _shoelace(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


# ---------------------------------------------------------------------- defaults and parametrisation
def test_defaults_are_design_section_4(plate):
    assert (plate.span, plate.c_root, plate.taper, plate.sweep, plate.twist) == (240, 140, 30, 12, 30)
    assert (plate.arch, plate.camber, plate.H0, plate.platform_width, plate.h) == (25, 10, 60, 25, 4)
    assert tuple(plate.chamber) == (400, 400)
    xmin, xmax, ymin, ymax = plate.chamber_bounds
    assert math.isclose(xmax - xmin, 400) and math.isclose(ymax - ymin, 400)


def test_point_formula(plate):
    """point() is the formula of docs/design.md section 4, written out independently here."""
    rng = np.random.default_rng(0)
    eta, s = rng.uniform(0, 1, 50), rng.uniform(-0.5, 0.5, 50)
    s = s * (140 - 30 * eta)
    th = math.radians(30) * eta
    c = 140 - 30 * eta
    zc = 10 * (1 - (2 * s / c) ** 2)
    x = 240 * eta * math.tan(math.radians(12)) + s * np.cos(th) - zc * np.sin(th)
    z = 60 + 25 * 4 * eta * (1 - eta) + s * np.sin(th) + zc * np.cos(th)
    np.testing.assert_allclose(plate.point(eta, s), np.stack([x, 240 * eta, z], -1), rtol=0, atol=1e-12)


def _platform_params(plate, n=4000, seed=1):
    """Random (eta, s) over part + platform."""
    rng = np.random.default_rng(seed)
    w, S = plate.platform_width, plate.span
    eta = rng.uniform(-w / S, 1 + w / S, n)
    a = np.maximum(np.maximum(-eta * S, eta * S - S), 0) / w
    q = plate.platform_corner_exponent
    bmax = w * np.maximum(1 - a ** q, 0) ** (1 / q)
    s = rng.uniform(-1, 1, n) * (plate.chord(eta) / 2 + bmax)
    return eta, s


def test_inverse_and_height_on_part_and_platform(plate):
    eta, s = _platform_params(plate)
    P = plate.point(eta, s)
    e2, s2, valid = plate.inverse(P[:, 0], P[:, 1])
    assert valid.all()
    assert np.max(np.abs(s2 - s)) < 1e-11 and np.max(np.abs(e2 - eta)) < 1e-15
    z, label = plate.height(P[:, 0], P[:, 1], return_region=True)
    assert np.max(np.abs(z - P[:, 2])) < 1e-11
    in_part = (eta >= 0) & (eta <= 1) & (np.abs(s) <= plate.chord(eta) / 2)
    assert np.all(label[in_part] == PART) and np.all(label[~in_part] == PLATFORM)


def test_region_labels(plate):
    xmin, xmax, ymin, ymax = plate.chamber_bounds
    q = plate.outline("platform")
    nu = plate.outline("skirt") - q
    nu /= np.linalg.norm(nu, axis=1)[:, None]
    pts = np.array([plate.point(0.5, 0.0)[:2], plate.point(0.5, plate.chord(0.5) / 2 + 10)[:2],
                    q[100] + 0.5 * plate.skirt_width * nu[100], [xmin + 1, ymin + 1], [xmax + 10, 0.0]])
    z, label = plate.height(pts[:, 0], pts[:, 1], return_region=True)
    assert label.tolist() == [PART, PLATFORM, SKIRT, FLOOR, OUTSIDE]
    assert z[3] == 0 and z[4] == 0 and z[2] > 0


def test_normals_unit_upward_and_consistent(plate):
    eta, s = _platform_params(plate)
    n = plate.normal(eta, s)
    assert np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-14) and n[:, 2].min() > 0
    d_eta, d_s = plate.tangents(eta, s)
    assert np.max(np.abs(np.einsum("ij,ij->i", n, d_eta))) < 1e-10
    assert np.max(np.abs(np.einsum("ij,ij->i", n, d_s))) < 1e-10
    P = plate.point(eta, s)
    assert np.max(np.abs(plate.tool_normal(P[:, 0], P[:, 1]) - n)) < 1e-10
    # the whole chamber, all regions
    xmin, xmax, ymin, ymax = plate.chamber_bounds
    X, Y = np.meshgrid(np.linspace(xmin, xmax, 161), np.linspace(ymin, ymax, 161))
    nt = plate.tool_normal(X, Y)
    assert nt[..., 2].min() > 0 and np.allclose(np.linalg.norm(nt, axis=-1), 1)


def test_gradient_matches_finite_differences(plate):
    rng = np.random.default_rng(2)
    xmin, xmax, ymin, ymax = plate.chamber_bounds
    x, y = rng.uniform(xmin, xmax, 4000), rng.uniform(ymin, ymax, 4000)
    z, label, g = plate.evaluate(x, y, gradient=True)
    d = 1e-5
    fd = np.stack([(plate.height(x + d, y) - plate.height(x - d, y)) / (2 * d),
                   (plate.height(x, y + d) - plate.height(x, y - d)) / (2 * d)], -1)
    for r in (PART, PLATFORM, SKIRT, FLOOR):
        assert np.any(label == r)
        assert np.max(np.abs(fd[label == r] - g[label == r])) < 1e-6, REGION_NAMES[r]


@pytest.mark.parametrize("seam", ["platform-skirt", "skirt-floor"])
def test_tool_is_c1_across_seams(plate, seam):
    """Height and slope continuous across the platform/skirt and skirt/floor edges."""
    q = plate.outline("platform")
    nu = plate.outline("skirt") - q
    nu /= np.linalg.norm(nu, axis=1)[:, None]
    base = q if seam == "platform-skirt" else q + plate.skirt_width * nu
    eps = 1e-7
    (zi, li, gi), (zo, lo, go) = (plate.evaluate(*(base + sgn * eps * nu).T, gradient=True) for sgn in (-1, 1))
    inner, outer = (PLATFORM, SKIRT) if seam == "platform-skirt" else (SKIRT, FLOOR)
    assert np.all(li == inner) and np.all(lo == outer)
    assert np.max(np.abs(zo - zi)) < 1e-5
    assert np.max(np.abs(go - gi)) < 1e-4


def test_skirt_above_floor_and_below_rim(plate):
    xmin, xmax, ymin, ymax = plate.chamber_bounds
    X, Y = np.meshgrid(np.linspace(xmin, xmax, 241), np.linspace(ymin, ymax, 241))
    z, label = plate.height(X, Y, return_region=True)
    assert z.min() >= 0
    assert np.all(z[label == FLOOR] == 0)
    assert z[label == SKIRT].max() <= z[label <= PLATFORM].max() + 1.0


def test_part_area_quadrature_converged(plate):
    assert abs(plate.part_area(32) - plate.part_area(96)) < 1e-9 * plate.part_area()


def test_dataclass_replace_revalidates(plate):
    p2 = dataclasses.replace(plate, twist=20.0)
    assert p2.twist == 20 and p2 != plate
    with pytest.raises(ValueError, match="twist"):
        dataclasses.replace(plate, twist=61.0)


# ---------------------------------------------------------------------- refused parameters
@pytest.mark.parametrize("params, name", [
    ({"twist": 60.0}, "twist"),
    ({"twist": 75.0}, "twist"),
    ({"twist": -60.0}, "twist"),
    ({"c_root": 0.0}, "c_root"),
    ({"c_root": -10.0}, "c_root"),
    ({"taper": 140.0}, "taper"),  # zero chord at the tip
    ({"taper": 200.0}, "taper"),
    ({"span": 0.0}, "span"),
    ({"span": -240.0}, "span"),
    ({"h": 0.0}, "h"),
    ({"h": -4.0}, "h"),
    ({"camber": 60.0}, "camber"),  # the continued camber folds the surface over (dx/ds < 0)
    ({"twist": 59.0}, "twist"),  # < 60, but the twist continued over the platform folds it
    ({"H0": 5.0}, "H0"),  # platform below the floor
    ({"chamber": (300.0, 300.0)}, "chamber"),  # platform + skirt do not fit
    ({"skirt_width": 0.0}, "skirt_width"),
    ({"platform_width": -1.0}, "platform_width"),
])
def test_bad_parameters_refused(params, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        TwistedPlate(**params)


def test_fold_message_says_undercut():
    with pytest.raises(ValueError, match="undercut"):
        TwistedPlate(camber=60.0)


def test_build_refuses_bad_h(plate):
    with pytest.raises(ValueError, match="h must be"):
        plate.build(COMM, h=0.0)


# ---------------------------------------------------------------------- the mesh
def test_groups_exist_partition_the_mesh(md8):
    assert md8.mesh.geometry.dim == 3 and md8.mesh.topology.dim == 2
    counts = {n: COMM.allreduce(len(_owned_cells(md8, n)), op=MPI.SUM) for n in REGION_NAMES}
    assert all(c > 0 for c in counts.values()), counts
    assert sum(counts.values()) == md8.mesh.topology.index_map(2).size_global
    for n in CURVE_NAMES:
        assert n in md8.names
        assert COMM.allreduce(len(md8.facet_tags.find(md8.names[n])), op=MPI.SUM) > 0, n


def test_nodes_on_analytic_surface_and_in_their_region(plate, md8):
    for n, r in zip(REGION_NAMES, (PART, PLATFORM, SKIRT, FLOOR)):
        cells = _owned_cells(md8, n)
        P = _cell_points(md8, cells).reshape(-1, 3)
        worst = np.max(np.abs(P[:, 2] - plate.height(P[:, 0], P[:, 1]))) if len(P) else 0.0
        assert COMM.allreduce(worst, op=MPI.MAX) < 1e-9, n
        # cell centroids (a third of an element away from any region boundary) carry the group's label
        c = _cell_points(md8, cells).mean(axis=1)
        bad = int(np.sum(plate.region(c[:, 0], c[:, 1]) != r))
        assert COMM.allreduce(bad, op=MPI.SUM) == 0, n


def test_mesh_is_a_height_field(plate, md8):
    """Projected triangles tile the chamber exactly once (no fold, no overlap); the part's projection is exact."""
    total, part = 0.0, 0.0
    for n in REGION_NAMES:
        P = _cell_points(md8, _owned_cells(md8, n))
        a = 0.5 * np.abs(np.cross(P[:, 1, :2] - P[:, 0, :2], P[:, 2, :2] - P[:, 0, :2]))
        assert a.size == 0 or a.min() > 0
        total += a.sum()
        part += a.sum() if n == "part" else 0.0
    total, part = COMM.allreduce(total, op=MPI.SUM), COMM.allreduce(part, op=MPI.SUM)
    assert abs(total - 400 * 400) < 1e-8 * 400 * 400
    assert abs(part - _shoelace(plate.outline("part", 4000))) < 1e-4 * part


def test_mesh_normals_follow_the_tool(plate, md8):
    """Each triangle's normal (made upward) is close to the analytic one at its centroid (h = 8 mm)."""
    tol = {"part": 0.98, "platform": 0.98, "skirt": 0.8, "floor": 1 - 1e-12}
    for n in REGION_NAMES:
        P = _cell_points(md8, _owned_cells(md8, n))
        if len(P) == 0:
            continue
        nt = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
        nt *= np.sign(nt[:, 2])[:, None] / np.linalg.norm(nt, axis=1)[:, None]
        c = P.mean(axis=1)
        dots = np.einsum("ij,ij->i", nt, plate.tool_normal(c[:, 0], c[:, 1]))
        assert COMM.allreduce(dots.min(), op=MPI.MIN) > tol[n], n


def _part_area_error(plate, md):
    exact = plate.part_area()
    return abs(_area(md, "part") - exact) / exact


def test_part_area_converges(plate, md8, md4):
    e8, e4 = _part_area_error(plate, md8), _part_area_error(plate, md4)
    rate = math.log2(e8 / e4)
    assert e8 < 2e-4 and e4 < 5e-5
    assert 1.7 < rate < 2.5, (e8, e4, rate)


@pytest.mark.slow
def test_part_area_converges_2mm(plate, md4):
    e4 = _part_area_error(plate, md4)
    e2 = _part_area_error(plate, plate.build(COMM, 2.0))
    assert 1.7 < math.log2(e4 / e2) < 2.5, (e4, e2)


@pytest.mark.parametrize("h", [8, 4])
def test_msh_files_load_and_match_build(h, md8, md4):
    """meshes/*.msh load, hold what meshes/twisted_plate.json says, and are what build() makes.

    To 0.1 % in the node and triangle counts, not exactly: the mesher is not bit-reproducible
    across machines. Another gmsh version (4.8 against 4.13) gave 3 nodes more in 23126 at
    4 mm, and so did the same Debian gmsh 4.8.4 / OpenCASCADE 7.6.3 on another machine
    (23129 nodes and 45856 triangles against 23126 and 45850), while the 8 mm mesh
    came out the same. A changed geometry or mesh size moves the counts by far more.
    """
    import gmsh

    path = MESHES / f"twisted_plate_{h}mm.msh"
    assert path.is_file(), "run .venv/bin/python meshes/generate.py"
    assert path.stat().st_size < 5e6
    entry = json.loads((MESHES / "twisted_plate.json").read_text())["files"][path.name]
    built = md8 if h == 8 else md4
    mesh, ct, ft = compat.read_from_msh(path, COMM, 0, gdim=3)
    assert mesh.geometry.dim == 3
    nodes, cells = mesh.geometry.index_map().size_global, mesh.topology.index_map(2).size_global
    assert (nodes, cells) == (entry["nodes"], entry["triangles"])
    b_nodes, b_cells = built.mesh.geometry.index_map().size_global, built.mesh.topology.index_map(2).size_global
    print(f"built with gmsh {gmsh.__version__}: {b_nodes} nodes, {b_cells} triangles; the file "
          f"(gmsh {entry['gmsh']}): {nodes}, {cells}")
    assert abs(b_nodes - nodes) <= 1e-3 * nodes and abs(b_cells - cells) <= 1e-3 * cells
    md = read_msh(path, COMM)
    assert set(REGION_NAMES) | set(CURVE_NAMES) == set(md.names)
    counts = [COMM.allreduce(len(_owned_cells(md, n)), op=MPI.SUM) for n in REGION_NAMES]
    assert min(counts) > 0 and sum(counts) == cells


# ---------------------------------------------------------------------- STEP
@pytest.fixture(scope="module")
def step_dir(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("step")) if COMM.rank == 0 else None
    return Path(COMM.bcast(d, root=0))


def test_from_step_round_trip(plate, step_dir):
    """The generator's own (planar) OCC layout, written to STEP with product names, read back."""
    path = step_dir / "layout.step"
    if COMM.rank == 0:
        plate.write_layout_step(path)
    COMM.barrier()
    md = from_step(path, COMM, h=8.0)
    assert set(md.names) == set(REGION_NAMES) and md.mesh.geometry.dim == 3
    part = _shoelace(plate.outline("part", 4000))
    plat = _shoelace(plate.outline("platform"))
    skirt = _shoelace(plate.outline("skirt"))
    expected = {"part": part, "platform": plat - part, "skirt": skirt - plat, "floor": 400 * 400 - skirt}
    for n, a in expected.items():
        assert abs(_area(md, n) - a) < 2e-3 * a, n


def test_from_step_lists_missing_names(plate, step_dir):
    path = step_dir / "two_names.step"
    if COMM.rank == 0:
        plate.write_layout_step(path, names=("part", "floor"))
    COMM.barrier()
    with pytest.raises(ValueError, match="platform, skirt") as err:
        from_step(path, COMM, h=8.0)
    assert "part," not in str(err.value).split("(of")[0]


def test_from_step_refuses_bad_input(step_dir):
    with pytest.raises(ValueError, match="no such file"):
        from_step(step_dir / "nope.step", COMM, h=8.0)
    with pytest.raises(ValueError, match="h must be"):
        from_step(step_dir / "nope.step", COMM, h=-1.0)


def _write_staircase_step(path):
    """Four separate plane surfaces (as four CAD bodies) forming a 3D staircase profile in x-z, 50 mm deep in y."""
    from fenform.meshing import gmsh_session
    from fenform.mould import write_named_step

    prof = [(0, 0), (30, 0), (50, 20), (60, 20), (100, 40)]
    names = ["floor", "skirt", "platform", "part"]
    with gmsh_session("staircase", MPI.COMM_SELF) as gmsh:
        occ = gmsh.model.occ
        labels = {}
        for (x0, z0), (x1, z1), name in zip(prof[:-1], prof[1:], names):
            pts = [occ.addPoint(x0, 0, z0), occ.addPoint(x1, 0, z1), occ.addPoint(x1, 50, z1), occ.addPoint(x0, 50, z0)]
            lines = [occ.addLine(pts[i], pts[(i + 1) % 4]) for i in range(4)]
            labels[occ.addPlaneSurface([occ.addCurveLoop(lines)])] = name
        occ.synchronize()
        write_named_step(gmsh, path, labels)
    return prof


def test_from_step_3d_surfaces_fragmented_conforming(step_dir):
    """Separate bodies sharing edges are fragmented: one conforming mesh, no crack at the seams."""
    path = step_dir / "staircase.step"
    prof = _write_staircase_step(path) if COMM.rank == 0 else None
    prof = COMM.bcast(prof, root=0)
    COMM.barrier()
    md = from_step(path, COMM, h=5.0)
    for (x0, z0), (x1, z1), name in zip(prof[:-1], prof[1:], ["floor", "skirt", "platform", "part"]):
        assert abs(_area(md, name) - 50 * math.hypot(x1 - x0, z1 - z0)) < 1e-9 * 5000, name
    mesh = md.mesh
    mesh.topology.create_connectivity(1, 2)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    mid = dolfinx.mesh.compute_midpoints(mesh, 1, facets)
    on_rim = np.isclose(mid[:, 1], 0) | np.isclose(mid[:, 1], 50) | np.isclose(mid[:, 0], 0) | np.isclose(mid[:, 0], 100)
    assert np.all(on_rim)



def test_gaussian_curvature_at_the_crest():
    """Without twist and sweep the crest (mid-span, mid-chord) of arch and camber has
    K = T_xx T_yy = (8 camber / c^2)(8 arch / S^2); with no arch and no taper it is a cylinder, K = 0."""
    plate = TwistedPlate(twist=0.0, sweep=0.0)
    c = plate.chord(0.5)
    x, y = plate.point(0.5, 0.0)[:2]
    exact = 64 * plate.camber * plate.arch / (plate.span**2 * c**2)
    assert plate.gaussian_curvature(x, y) == pytest.approx(exact, rel=1e-5)
    flat_span = TwistedPlate(twist=0.0, sweep=0.0, arch=0.0, taper=0.0)  # a cylinder
    eta, s = np.meshgrid(np.linspace(0.1, 0.9, 5), np.linspace(-30, 30, 5))
    P = flat_span.point(eta, s)
    assert np.max(np.abs(flat_span.gaussian_curvature(P[..., 0], P[..., 1]))) < 1e-4 * exact
