"""The ``dome-thermoforming`` scene on a coarse blank, set A, over the first millimetres of the
female's travel (the blank resting on the pole, held by its four holders, sagging under gravity):

* the vertical forces on the blank (the male's contact, the female's, the holders' springs, the
  film's and the inertia's) balance its weight A rho g t, A the meshed disc's area (a polygon),
  to the Newton tolerance (1e-5 N);
* the holders stay level with their support (their springs carry the blank), and the rim sags
  between them (Haanappel et al.: set A's edges sag between the holders), not at them;
* the sagging rim draws in (its top view inside the blank's);
* the fibres keep their length (fibre strain in tension below 1e-3) while the plies shear;
* the snapshot VTU holds the per-ply fields; bad input is refused naming the parameter.

One run (about a minute) shared by the tests; the same on 2 ranks.
"""

from __future__ import annotations

import math

import matplotlib.image
import meshio
import numpy as np
import pytest

from fenform import scenes, wrinkles
from fenform.scenes.dome_thermoforming import compare_snapshots, read_snapshot
from fenform.config import ConfigError

RUN = {"h": 16.0, "start_distance": 52.0, "final_distance": 46.0, "snapshots": (48.0, 46.0), "pictures": True}


@pytest.fixture(scope="module")
def dome_run(tmp_path_factory, comm):
    folder = tmp_path_factory.mktemp("dome") if comm.rank == 0 else None
    folder = comm.bcast(str(folder) if folder else None, root=0)
    summary = scenes.run("dome-thermoforming", folder, comm=comm, **RUN)
    return folder, summary


def test_the_blank_is_carried_by_the_dome_and_its_holders(dome_run):
    folder, s = dome_run
    assert s["status"] == "completed"
    R, t = 217.5 / 2, 2 * 0.14
    # the meshed disc is the polygon of its N rim edges: area N R^2 sin(2 pi / N) / 2
    N = len(wrinkles.rim_vertices(meshio.read(f"{folder}/snapshot_46mm.vtu").cells[0].data))
    area = 0.5 * N * R**2 * math.sin(2 * math.pi / N)
    assert s["weight_N"] == pytest.approx(area * 1.6e-9 * 9810.0 * t, rel=1e-9)
    for step in s["steps"]:
        carried = sum(step[k] for k in ("male_force_z_N", "female_force_z_N", "holder_force_z_N", "film_force_z_N",
                                        "inertia_and_drag_force_z_N"))
        # Newton stops at |R| < 1e-8 |R_0| (|R_0| up to ~10 N at a step's start), and the sum of
        # the z residuals of n ~ 800 nodes is at most sqrt(n) |R|: 1e-5 N of 0.16 N
        assert carried == pytest.approx(s["weight_N"], abs=1e-5)
    # before the flange comes down (d > 50 mm) the female touches nothing, and the holders carry
    # most of the weight by the time the flange arrives
    before = [st for st in s["steps"] if st["distance_mm"] > 50.2]
    assert all(st["female_force_z_N"] == 0.0 for st in before[:3])
    assert before[-1]["holder_force_z_N"] > 0.5 * s["weight_N"]


def test_the_rim_sags_between_the_holders_not_at_them(dome_run):
    folder, s = dome_run
    m = meshio.read(f"{folder}/snapshot_46mm.vtu")
    x, tri = m.points, m.cells[0].data
    holder = m.cell_data["holder"][0] > 0.5
    z_holder = x[np.unique(tri[holder])][:, 2]
    # level with their support, which the flange (at d - H for the mid-surface) has pressed to -4 mm
    assert np.max(np.abs(z_holder + 4.0)) < 0.1
    rim = wrinkles.rim_vertices(tri)
    angle = np.degrees(np.arctan2(x[rim, 1], x[rim, 0])) % 90.0
    low = np.argmin(x[rim, 2])
    assert x[rim, 2][low] < -4.0 - 5.0  # the rim sags more than 5 mm below the holders ...
    assert 10.0 < angle[low] < 80.0  # ... between them (at 0, 90, 180, 270 deg, 5.3 deg half-width)
    # the sagging rim draws in: its top view lies inside the blank's (the fibres keep their length)
    foot = s["snapshots"][-1]["footprint"]
    assert foot["max_radius_mm"] < 217.5 / 2 + 0.05 and foot["mean_radius_mm"] < 217.5 / 2 - 1.0


def test_the_blank_touches_the_male_on_its_cap_only_while_the_rim_sags(dome_run):
    """``male_touch_radius_mm`` (``PenaltyContact.contact_radius(within=)``): while the rim sags
    between the holders, 9 mm above the base plane, the blank touches the male on its cap only,
    short of the fillet (at 50 mm from the axis), and rests on it at the end."""
    folder, s = dome_run
    radii = [st["male_touch_radius_mm"] for st in s["steps"]]
    assert all(r < 50.0 for r in radii) and radii[-1] > 0.0, radii


def test_the_fibres_keep_their_length_and_the_fields_are_written(dome_run):
    folder, s = dome_run
    snap = s["snapshots"][-1]
    for k in ("ply0", "ply1"):
        assert snap["fibre_strain"][k]["max"] < 1e-3
        assert snap["shear_deg"][k]["mean_abs"] > 1.0  # (4.5 deg measured: the plies shear as they sag)
    m = meshio.read(f"{folder}/{snap['file']}")
    for name in ("ply0_fibre_angle_deg", "ply1_shear_deg", "ply1_fibre_strain", "deviation_mm",
                 "contact_pressure_MPa"):
        assert np.all(np.isfinite(m.cell_data[name][0]))
    assert {"count", "amplitude_mm", "crests", "folded_triangles"} <= set(snap["wrinkles"])


def test_snapshots_are_drawn_and_runs_compare_side_by_side(dome_run, tmp_path_factory, comm):
    """The snapshot's pictures (the wrinkle map, the plies' shear), its reader (the VTU's fields and
    the summary's figures), and two runs side by side on one colour scale: its limit is the largest
    |value| of the field over both runs' cells; a field, ply or snapshot a run lacks is refused."""
    folder, s = dome_run
    for name in ("snapshot_46mm_wrinkles.png", "snapshot_46mm_shear.png"):
        assert (comm.rank > 0) or matplotlib.image.imread(f"{folder}/{name}").shape[0] > 100, name
    snap = read_snapshot(folder, 46.0)
    assert snap["figures"]["wrinkles"]["count"] == s["snapshots"][-1]["wrinkles"]["count"]
    assert snap["parameters"]["layup"] == [0.0, 90.0]
    assert len(snap["cells"]["ply1_shear_deg"]) == len(snap["triangles"]) > 0
    m = meshio.read(f"{folder}/snapshot_46mm.vtu")
    out = tmp_path_factory.mktemp("compare") if comm.rank == 0 else None
    out = comm.bcast(str(out) if out else None, root=0)
    lim = compare_snapshots(f"{out}/dev.png", [folder, folder], 46.0, comm=comm)
    shear = compare_snapshots(f"{out}/shear.png", [folder], 46.0, field="shear_deg", ply=1, comm=comm)
    if comm.rank == 0:
        assert lim == pytest.approx(np.abs(m.cell_data_dict["deviation_mm"]["triangle"]).max(), rel=1e-12)
        assert shear == pytest.approx(np.abs(m.cell_data_dict["ply1_shear_deg"]["triangle"]).max(), rel=1e-12)
        assert lim > 0.0 and shear > 1.0
        wide, narrow = (matplotlib.image.imread(f"{out}/{f}.png").shape[1] for f in ("dev", "shear"))
        assert wide > narrow  # two panels against one
    else:
        assert lim is None
    with pytest.raises(ValueError, match="field 'strain'"):
        compare_snapshots(f"{out}/x.png", [folder], 46.0, field="strain", comm=comm)
    with pytest.raises(ValueError, match="ply 2"):
        compare_snapshots(f"{out}/x.png", [folder], 46.0, field="shear_deg", ply=2, comm=comm)
    with pytest.raises(FileNotFoundError, match="snapshot_47mm.vtu"):
        compare_snapshots(f"{out}/x.png", [folder], 47.0, comm=comm)
    with pytest.raises(ValueError, match="distance .48.0, 46.0, 46.0. gives 3 distances for 2 folders"):
        compare_snapshots(f"{out}/x.png", [folder, folder], [48.0, 46.0, 46.0], comm=comm)
    both = compare_snapshots(f"{out}/two.png", [folder, folder], [48.0, 46.0], comm=comm)  # one run, two distances
    if comm.rank == 0:
        m48 = meshio.read(f"{folder}/snapshot_48mm.vtu").cell_data_dict["deviation_mm"]["triangle"]
        assert both == pytest.approx(max(np.abs(m48).max(), lim), rel=1e-12)


@pytest.mark.parametrize("key, value, match", [
    ("dome_height", 60.0, "dome_height"), ("dome_fillet", 0.2, "dome_fillet"),
    ("final_distance", 60.0, "final_distance"), ("start_distance", 40.0, "start_distance"),
    ("snapshots", (70.0,), "snapshots"), ("viscosity", "C", "viscosity")])
def test_bad_input_is_refused_naming_the_parameter(key, value, match, tmp_path):
    with pytest.raises(ConfigError, match=match):
        scenes.run("dome-thermoforming", str(tmp_path), **{key: value})


SLIDING = {**RUN, "interface": "sliding", "final_distance": 51.8, "snapshots": (51.8,)}


@pytest.fixture(scope="module")
def sliding_run(tmp_path_factory, comm):
    folder = tmp_path_factory.mktemp("dome_sliding") if comm.rank == 0 else None
    folder = comm.bcast(str(folder) if folder else None, root=0)
    return folder, scenes.run("dome-thermoforming", folder, comm=comm, **SLIDING)


def test_sliding_plies_carry_the_blank_and_write_each_plys_surface(sliding_run):
    """The plies' interface forces are internal: the tools, holders, film and inertia still carry
    the blank's weight; each ply is written with its own shape and its slip on the ply below."""
    folder, s = sliding_run
    assert s["status"] == "completed" and s["interface"] == "sliding"
    for step in s["steps"]:
        carried = sum(step[k] for k in ("male_force_z_N", "female_force_z_N", "holder_force_z_N", "film_force_z_N",
                                        "inertia_and_drag_force_z_N"))
        assert carried == pytest.approx(s["weight_N"], abs=1e-5)
    snap = s["snapshots"][-1]
    (iface,) = snap["interfaces"]
    assert np.isfinite(iface["slip_max_mm"]) and iface["slip_max_mm"] >= iface["slip_mean_mm"] >= 0.0
    # the plies stay together, pressed by the blank's weight only: their openings (measured -4.7e-5 to
    # 1.0e-5 mm) far inside the adhesive's elastic start (0.1 mm)
    assert -1.5e-4 < iface["opening_min_mm"] <= iface["opening_max_mm"] < 1.5e-4
    for k in (0, 1):
        m = meshio.read(f"{folder}/snapshot_51.8mm_ply{k}.vtu")
        assert np.all(np.isfinite(m.points)) and f"ply{k}_shear_deg" in m.cell_data
    assert "interface0_slip_mm" in meshio.read(f"{folder}/snapshot_51.8mm_ply0.vtu").cell_data
