"""The ``forming`` scene on a user's mould: the twisted plate exported to STL forms as the analytic
one does, a dome from a STEP file forms onto its sphere, the twisted-plate scene's ``tool = mesh``
reaches the forming pressure, and bad input is refused naming the parameter and the file."""

from __future__ import annotations

import math

import meshio
import numpy as np
import pytest

from fenform.config import ConfigError
from fenform.forming import fibre_angle_deg
from fenform.meshed_mould import twisted_plate_surface, write_stl_pair
from fenform.mould import PART, TwistedPlate, write_named_step
from fenform.scenes import load, run

#: the dome of the STEP test: a cap of a sphere of radius R whose top is H above the floor
R, H = 60.0, 20.0


def _folder(tmp_path_factory, comm, name):
    return comm.bcast(str(tmp_path_factory.mktemp(name)) if comm.rank == 0 else None, root=0)


@pytest.fixture(scope="module")
def plate_stl(tmp_path_factory, comm):
    """The twisted plate's gmsh mesh at 1 mm as binary STL (the mould; the part a second file)
    and the UD surrogate's outline as CSV, written by rank 0."""
    folder = _folder(tmp_path_factory, comm, "plate_stl")
    if comm.rank == 0:
        plate = TwistedPlate()
        write_stl_pair(folder, *twisted_plate_surface(plate, 1.0))
        np.savetxt(f"{folder}/outline.csv", plate.preform_outline(10.0), delimiter=",", header="x_mm,y_mm",
                   comments="")
    comm.Barrier()
    return folder


@pytest.fixture(scope="module")
def dome_step(tmp_path_factory, comm):
    """A dome on a 200 x 200 mm floor as STEP: the spherical cap labelled 'part', the floor
    (with the cap's base cut out) 'floor'; built with gmsh OCC on rank 0."""
    folder = _folder(tmp_path_factory, comm, "dome_step")
    if comm.rank == 0:
        from mpi4py import MPI

        from fenform.meshing import gmsh_session

        with gmsh_session("dome", MPI.COMM_SELF) as gmsh:
            occ = gmsh.model.occ
            ball, box = occ.addSphere(0, 0, -(R - H), R), occ.addBox(-100, -100, 0, 200, 200, R)
            vol, _ = occ.intersect([(3, ball)], [(3, box)])
            occ.synchronize()
            faces = gmsh.model.getBoundary(vol, oriented=False)
            occ.remove(vol)
            occ.synchronize()
            base = min(faces, key=lambda e: occ.getCenterOfMass(2, e[1])[2])
            cap = max(faces, key=lambda e: occ.getCenterOfMass(2, e[1])[2])
            floor, _ = occ.cut([(2, occ.addRectangle(-100, -100, 0, 200, 200))], [base])
            occ.synchronize()
            write_named_step(gmsh, f"{folder}/dome.step", {cap[1]: "part", floor[0][1]: "floor"})
    comm.Barrier()
    return f"{folder}/dome.step"


@pytest.mark.slow
def test_twisted_plate_through_its_stl_forms_as_the_analytic_one(plate_stl, tmp_path_factory, comm):
    """The twisted plate's 1 mm mesh as STL through the ``forming`` scene (the same preform outline,
    h = 8 mm) against ``twisted-plate-forming`` with the analytic tool: the formed preforms' nodes
    within 0.2 mm, the fibres within 0.08 deg cell by cell on the part (measured 0.068 mm and
    0.027 deg), the mean fibre angle to the span within 0.005 deg (0.0015), the distance to the
    part and the penetration within 1e-4 mm (2e-5, 1e-6)."""
    d = plate_stl
    analytic = _folder(tmp_path_factory, comm, "analytic")
    a = run("twisted-plate-forming", analytic, comm=comm, h=8.0, degree=1, pictures=False, fields=False)
    folder = _folder(tmp_path_factory, comm, "stl")
    m = run("forming", folder, comm=comm, h=8.0, degree=1, mould=f"{d}/mould.stl", part=f"{d}/part.stl",
            preform_outline=f"{d}/outline.csv", pictures=False, fields=False)
    assert a["status"] == m["status"] == "completed"
    assert m["steps"][-1]["net_pressure_MPa"] == pytest.approx(0.02)
    assert m["mould"]["part_area_mm2"] == pytest.approx(TwistedPlate().part_area(), rel=1e-4)
    fa, fm = a["formed"], m["formed"]
    assert fm["distance_to_part_mean_mm"] == pytest.approx(fa["distance_to_part_mean_mm"], abs=1e-4)
    assert fm["max_penetration_part_mm"] == pytest.approx(fa["max_penetration_part_mm"], abs=1e-4)
    assert fm["part_coverage"] == pytest.approx(fa["part_coverage"], abs=2e-3)
    if comm.rank == 0:
        va = meshio.read(f"{analytic}/formed_preform.vtu")
        vm = meshio.read(f"{folder}/formed_preform.vtu")
        assert va.points.shape == vm.points.shape
        assert np.max(np.linalg.norm(va.points - vm.points, axis=1)) < 0.2
        plate = TwistedPlate()
        c = va.points[va.cells_dict["triangle"]].mean(axis=1)
        on = plate.evaluate(c[:, 0], c[:, 1])[1] == PART
        da, dm = va.cell_data["fibre_direction"][0][on], vm.cell_data["fibre_direction"][0][on]
        cos = np.abs(np.sum(da * dm, axis=1)) / np.linalg.norm(da, axis=1) / np.linalg.norm(dm, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, 0, 1))).max() < 0.08
        cm = vm.points[vm.cells_dict["triangle"]].mean(axis=1)[on]
        assert fibre_angle_deg(plate, cm, dm).mean() == pytest.approx(fibre_angle_deg(plate, c[on], da).mean(),
                                                                       abs=0.005)


@pytest.mark.slow
def test_dome_from_step_forms_onto_its_sphere(dome_step, tmp_path_factory, comm):
    """A dome from STEP (its cap labelled 'part', meshed at 4 mm) forms to full pressure at h = 8 mm,
    the preform covering the cap; over the cap's top (within 25 mm of the axis) the formed preform's
    mid-surface lies the layers below it (t_d + t_p / 2 = 1.125 mm) above the sphere, to 0.05 mm."""
    folder = _folder(tmp_path_factory, comm, "dome")
    s = run("forming", folder, comm=comm, h=8.0, degree=1, mould=dome_step, mould_h=4.0, pictures=False,
            fields=False)
    assert s["status"] == "completed" and s["steps"][-1]["net_pressure_MPa"] == pytest.approx(0.02)
    f = s["formed"]
    assert f["part_coverage"] == 1.0 and f["max_penetration_mm"] < 0.1
    assert s["mould"]["part_area_mm2"] == pytest.approx(2 * math.pi * R * H, rel=0.01)
    if comm.rank == 0:
        v = meshio.read(f"{folder}/formed_preform.vtu")
        p = v.points
        top = np.hypot(p[:, 0], p[:, 1]) < 25.0
        assert top.sum() > 10
        r = np.linalg.norm(p[top] - np.array([0.0, 0.0, -(R - H)]), axis=1)
        assert np.max(np.abs(r - R - 1.125)) < 0.05


@pytest.mark.slow
def test_twisted_plate_scene_through_the_mesh_reaches_full_pressure(tmp_path_factory, comm):
    """``tool = mesh`` (the fitted height of the 2 mm mesh) reaches 0.02 MPa at h = 16 mm, its distance
    to the part within 0.01 mm of the analytic run's (the former faceted tool failed at 0.0059 MPa)."""
    s = run("twisted-plate-forming", _folder(tmp_path_factory, comm, "mesh16"), comm=comm, h=16.0, degree=1,
            tool="mesh", tool_mesh_h=2.0, pictures=False, fields=False)
    assert s["status"] == "completed" and s["steps"][-1]["net_pressure_MPa"] == pytest.approx(0.02)
    assert s["formed"]["distance_to_part_mean_mm"] == pytest.approx(0.238, abs=0.01)


def test_forming_scene_refuses_bad_moulds(plate_stl, dome_step, tmp_path_factory, comm):
    d = plate_stl
    with pytest.raises(ConfigError, match="parameter 'mould': give the mould's file"):
        load("forming", [])
    with pytest.raises(ConfigError, match="parameter 'mould': 'nowhere.stl': no such file"):
        load("forming", ["mould=nowhere.stl"])
    folder = _folder(tmp_path_factory, comm, "bad")
    if comm.rank == 0:
        np.savetxt(f"{folder}/big.csv", [[-500, -500], [500, -500], [500, 500]], delimiter=",")
        with open(f"{folder}/junk.csv", "w") as f:
            f.write("x,y\n1,a\n")
    comm.Barrier()
    with pytest.raises(ConfigError, match="parameter 'preform_outline': cannot read .*junk.csv"):
        load("forming", [f"mould={d}/mould.stl", f"preform_outline={folder}/junk.csv"])
    with pytest.raises(ConfigError, match="no named surfaces: give the part as a second surface file"):
        run("forming", _folder(tmp_path_factory, comm, "nopart"), comm=comm, mould=f"{d}/mould.stl")
    with pytest.raises(ConfigError, match="preform_outline.*big.csv.*reaches beyond the diaphragms"):
        run("forming", _folder(tmp_path_factory, comm, "big"), comm=comm, mould=dome_step,
            preform_outline=f"{folder}/big.csv")
    with pytest.raises(ConfigError, match="no surface named 'lid'"):
        run("forming", _folder(tmp_path_factory, comm, "lid"), comm=comm, mould=dome_step, part="lid")
