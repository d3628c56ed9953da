"""The scene ``twisted-plate-unforming`` from a coarse forming run, by both methods: what it
writes, figures that must agree with each other (the two methods, the fibre strain and the
strips' lengths, the kinematic un-drape), and bad input refused before any work."""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

from fenform import unforming
from fenform.config import ConfigError
from fenform.scenes import load, run


@pytest.fixture(scope="module")
def unformed(formed_16mm, tmp_path_factory, comm):
    folder, _ = formed_16mm
    out = comm.bcast(str(tmp_path_factory.mktemp("unformed")) if comm.rank == 0 else None, root=0)
    return out, run("twisted-plate-unforming", out, comm=comm, forming=folder, design_h=8.0)


@pytest.fixture(scope="module")
def pulled_back(formed_16mm, tmp_path_factory, comm):
    folder, _ = formed_16mm
    out = comm.bcast(str(tmp_path_factory.mktemp("pulled")) if comm.rank == 0 else None, root=0)
    return out, run("twisted-plate-unforming", out, comm=comm, forming=folder, design_h=8.0, method="pullback",
                    pictures=False)


@pytest.mark.slow
def test_unforming_writes_the_flat_preform_and_the_cts_path(unformed, comm):
    """The flat preform (VTU with its fibres, STL), the mid-chord trajectory, the outline as CSV
    and DXF and the CTS preform are written; the flat preform is flat and its fibres unit; the
    outline is closed and encloses the flat preform's area (shoelace); the trajectory runs root
    to tip along y."""
    out, s = unformed
    assert s["status"] == "completed" and s["method"] == "dirichlet"
    if comm.rank != 0:
        return
    out = Path(out)
    flat = meshio.read(out / "flat_preform.vtu")
    assert np.allclose(flat.points[:, 2], 0.0)
    a0 = flat.cell_data["fibre_direction"][0]
    assert np.allclose(np.linalg.norm(a0, axis=1), 1.0) and np.abs(a0[:, 2]).max() < 1e-2
    assert {"fibre_strain", "in_plane_shear_deg", "slip"} <= set(flat.cell_data)
    xdmf = (out / "flat_preform.xdmf").read_text()
    assert (out / "flat_preform.h5").exists() and all(f'Name="{n}"' in xdmf for n in ("fibre_strain", "slip"))
    assert meshio.read(out / "flat_preform.stl").cells[0].data.shape == flat.cells[0].data.shape
    path = np.loadtxt(out / "fibre_path.csv", delimiter=",", skiprows=1)
    assert len(path) > 10 and np.all(np.diff(path[:, 1]) > 0)
    outline = np.loadtxt(out / "outline.csv", delimiter=",", skiprows=1)
    assert np.allclose(outline[0], outline[-1])
    x, y = outline[:, 0], outline[:, 1]
    shoelace = 0.5 * abs(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))
    assert shoelace == pytest.approx(s["flat"]["area_mm2"], rel=1e-9)
    dxf = (out / "outline.dxf").read_text()
    assert dxf.count("POLYLINE") >= 3 and "OUTLINE" in dxf and "TRAJECTORY" in dxf and dxf.rstrip().endswith("EOF")
    cts = meshio.read(out / "cts_preform.vtu")
    assert len(cts.cells[0].data) > 0
    for name in ("flat_preform.png", "trajectories.png", "unforming_sequence.png"):
        assert (out / name).stat().st_size > 10_000


@pytest.mark.slow
def test_unforming_figures_agree_with_each_other(unformed, pulled_back, comm):
    """Both methods: each strip's flat length over its designed length lies within the range of
    the cells' fibre strain on the part (a strip's ratio is an average of its cells'); the design
    lies on the formed stack within the stack's own distance to the part plus the h = 16 mm chord
    error. The dirichlet run, every step an equilibrium, is the tied limit where nothing slides
    (after a tied forming, slip only in edge zones): its mid-chord trajectory within 0.1 mm of the
    pull-back's (computed in it and run alone), its fibres within 1 deg of them on average. The
    kinematic un-drape (an independent, inextensible flat preform) places the trajectory within
    5 mm; the CTS fibre field is the flat preform's within 10 deg at the 95th percentile."""
    _, s = unformed
    _, p = pulled_back
    for f in (s["flat"], s["pullback"], p["flat"]):
        r, st = f["strip_length_ratio"], f["fibre_strain"]
        assert 1 + st["min_on_part"] - 1e-9 <= r["min"] <= r["max"] <= 1 + st["max_on_part"] + 1e-9
    assert p["method"] == "pullback" and "dirichlet" not in p and "pullback" not in p
    assert s["pullback"]["strip_length_ratio"] == p["flat"]["strip_length_ratio"]
    d = s["dirichlet"]
    assert d["steps"] >= d["frames"] and d["residual_N"] < 1e-6
    cmp = s["dirichlet_vs_pullback"]
    assert cmp["trajectory_distance_max_mm"] < 0.1 and cmp["fibre_angle_difference_deg"]["mean"] < 1.0
    f = s["flat"]
    assert f["slip_mm"]["mean_on_part"] < 0.05 and f["flatness_mm"] < 1.0
    assert f["design_to_stack_mm"]["max_on_part"] < 1.0
    assert s["kinematic_undrape"]["trajectory_distance_max_mm"] < 5.0
    assert s["cts"]["fibre_error_deg"]["p95"] < 10.0
    assert 50.0 < s["cts"]["steering_radius_min_mm"] < np.inf and s["cts"]["lateral_shift_mm"] > 0


@pytest.mark.slow
def test_the_steered_preform_forms_closer_to_the_design(formed_16mm, unformed, tmp_path_factory, comm):
    """The CTS preform of the un-forming, formed again at 16 mm: its fibres lie within 5 deg of
    the design over at least 90 % of the part and its 95th percentile is under half the UD
    surrogate's (measured 6.0 deg and 92 %; UD 15.8 deg and 9 %); both measures, tangent plane
    and top view, agree within 1 deg on the mean; it covers the part."""
    from fenform.scenes import run as run_scene

    out, _ = unformed
    folder = comm.bcast(str(tmp_path_factory.mktemp("steered")) if comm.rank == 0 else None, root=0)
    s = run_scene("twisted-plate-forming", folder, comm=comm, h=16.0, degree=1, preform=out, fields=False)
    ud = formed_16mm[1]["formed"]["deviation"]["tangent_deg"]
    d = s["formed"]["deviation"]
    assert s["status"] == "completed" and s["preform"]["kind"] == "steered"
    assert d["design_h_mm"] == 8.0  # the un-forming run's design
    assert d["tangent_deg"]["below_5"] > 0.9 and d["tangent_deg"]["p95"] < 0.5 * ud["p95"], (d, ud)
    assert abs(d["tangent_deg"]["mean"] - d["top_view_deg"]["mean"]) < 1.0
    assert s["formed"]["part_coverage"] > 0.99
    if comm.rank == 0:  # the trajectory's formed image lies on the part, the layers below it off it
        from fenform.mould import TwistedPlate

        path = np.loadtxt(Path(folder) / "formed_fibre_path.csv", delimiter=",", skiprows=1)
        plate = TwistedPlate()
        eta, s_, _ = plate.inverse(path[:, 0], path[:, 1])
        on = (eta > 0.02) & (eta < 0.98)
        gap = np.sum((path[on] - plate.point(eta[on], s_[on])) * plate.normal(eta[on], s_[on]), axis=1)
        assert on.sum() > 10 and np.all(np.abs(gap - 1.125) < 0.5), gap
        assert (Path(folder) / "deviation.png").stat().st_size > 10_000


def test_unforming_refuses_a_missing_or_failed_forming(tmp_path):
    """A folder without a forming run, a forming run that failed, and a truncated history are
    refused before any work, naming the folder or file."""
    with pytest.raises(ConfigError, match="holds no forming run"):
        load("twisted-plate-unforming", [f"forming={tmp_path}"])
    (tmp_path / "summary.json").write_text(json.dumps({"scene": "twisted-plate-forming", "status": "failed"}))
    with pytest.raises(ConfigError, match="did not complete"):
        load("twisted-plate-unforming", [f"forming={tmp_path}"])
    (tmp_path / "summary.json").write_text(json.dumps({"scene": "inflation", "status": "completed"}))
    with pytest.raises(ConfigError, match="not of twisted-plate-forming"):
        load("twisted-plate-unforming", [f"forming={tmp_path}"])
    with pytest.raises(ConfigError, match="method"):
        load("twisted-plate-unforming", ["method=kinematic"])
    for bad in ("mu=0", "compaction_pressure=-0.1", "slip_length=0", "penalty=0", "compression_factor=2"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            load("twisted-plate-unforming", [bad])


@pytest.mark.slow
def test_unforming_refuses_a_truncated_history(formed_16mm, tmp_path, comm):
    import shutil

    if comm.rank != 0:
        return
    folder, _ = formed_16mm
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    data = (copy / "diaphragm_history.mesh.npz").read_bytes()
    (copy / "diaphragm_history.mesh.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ConfigError, match="diaphragm_history.mesh.npz' cannot be read"):
        load("twisted-plate-unforming", [f"forming={copy}"])
    (copy / "diaphragm_history.mesh.npz").write_bytes(data)
    frames = (copy / "diaphragm_history.bin").read_bytes()
    (copy / "diaphragm_history.bin").write_bytes(frames[:-8])
    with pytest.raises(ConfigError, match="diaphragm_history.bin' is truncated"):
        load("twisted-plate-unforming", [f"forming={copy}"])


def test_cts_error_of_the_translation_assumption_is_zero_for_a_translate():
    """A flat fibre field that is itself translates of a trajectory has no CTS error."""
    y = np.linspace(0, 100, 51)
    line = np.column_stack([0.002 * y**2, y])
    pts = np.column_stack([np.full(20, 7.0), np.linspace(1, 99, 20)])
    t = unforming.trajectory_tangent(line, pts[:, 1])
    assert np.max(unforming.cts_fibre_error(line, pts, t)) < 1e-6
