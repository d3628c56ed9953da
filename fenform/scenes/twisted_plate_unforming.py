"""Scene ``twisted-plate-unforming``: the flat, fibre-steered preform of the designed twisted plate.

Sun et al. (2021) un-form the as-designed preform (constant-width spanwise strips on the part)
through the history of a surrogate forming: what the forming did to the stack, un-done, carries
the designed preform back to the flat preform a tow-steering machine must lay down.

* **forming**: the forming run's output folder (``forming``; left empty, the scene runs
  ``twisted-plate-forming`` first at ``h``, into ``forming/``). Its diaphragm history holds the
  stack's reference mesh and its displacement at every stored step; the last frame (the formed
  state at the forming pressure) is the forming map (``unforming.FormedMap``).
* **design**: the strips of ``twisted-plate-design`` (``fibres.design_preform``: geodesic
  parallels of the mid-chord curve, width ``strip_width``), on a mesh of the part continued by the
  forming's ``preform_margin``, lifted to the designed preform's mid-surface (the part offset by
  the lower diaphragm and half the preform).
* **method** ``pullback`` (the tied limit; docs/design.md section 12): every designed point is
  projected onto the formed stack, its flat position is the stack's reference position there,
  and the fibres are pulled back by the deformation gradient, a0 = F^+ a_d / |F^+ a_d|. The
  interface of the surrogate forming must be tied for this to be exact; with a coulomb forming
  the preform's own map (stack + slip) is used. The kinematic un-drape of the strip net
  (pin-jointed net) is computed too, as the independent check.
* **CTS preform**: the flat mid-chord trajectory translated across the chord by multiples of
  the strip width (``unforming.cts_strips``), its fibre the trajectory's tangent; reported: the
  smallest steering radius, the lateral shift, and the angle between the CTS fibre field and the
  un-formed one (the error of the translation assumption).

Writes ``flat_preform.vtu`` / ``.stl`` (the flat preform, per cell its fibre, the flat length of
a unit designed fibre, the residual in-plane shear), ``fibre_path.csv`` (the flat mid-chord
trajectory, mm), ``outline.csv`` and ``outline.dxf`` (outline, strips and trajectory for a
cutting table or a path planner), ``cts_preform.vtu``, the pictures ``flat_preform.png``,
``trajectories.png`` and ``unforming_sequence.png``, and ``summary.json``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from .. import compat, drape, fibres, plot, post, unforming
from ..config import ConfigError, Param
from ..io import HistoryError, check_history, on_rank0, read_history, read_history_frames, read_history_mesh
from ..kinematics import Sheet
from ..mould import TwistedPlate

log = logging.getLogger("fenform")


def _forming_run(folder: str) -> dict:
    """The summary of a completed forming run in ``folder``, its history checked; ConfigError
    naming the file otherwise."""
    path = Path(folder) / "summary.json"
    if not path.exists():
        raise ConfigError(f"parameter 'forming': '{folder}' holds no forming run (no summary.json)")
    try:
        s = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"parameter 'forming': '{path}' is not valid JSON ({err})") from err
    if s.get("scene") != "twisted-plate-forming":
        raise ConfigError(f"parameter 'forming': '{path}' is a run of scene '{s.get('scene')}', "
                          "not of twisted-plate-forming")
    if s.get("status") != "completed":
        raise ConfigError(f"parameter 'forming': the forming run in '{folder}' did not complete "
                          f"(status '{s.get('status')}'): it has no formed state to un-form")
    header = Path(folder) / "diaphragm_history.json"
    try:
        if not check_history(header).get("mesh"):  # (check_history reads the mesh when there is one)
            raise HistoryError(f"history '{header}' stores no reference mesh")
        frames = read_history_frames(header)
    except HistoryError as err:
        raise ConfigError(f"parameter 'forming': {err}") from err
    pmax = s["parameters"]["forming_pressure"]
    last = frames[-1].get("net_pressure_MPa", frames[-1]["t"]) if frames else 0.0
    if not frames or abs(last - pmax) > 1e-9 * pmax:
        raise ConfigError(f"parameter 'forming': the history '{header}' ends at {last:g} MPa, not at the "
                          f"forming pressure {pmax:g} MPa")
    return s


class TwistedPlateUnforming:
    name = "twisted-plate-unforming"
    description = "un-forming the designed twisted plate to its flat fibre-steered preform and the CTS path"
    params = [
        Param("forming", "", "", "output folder of a twisted-plate-forming run (empty: run it first, at h, "
              "into forming/)", kind="str"),
        Param("h", 8.0, "mm", "element size of the forming run made when 'forming' is empty", min=1.0, max=20.0),
        Param("method", "pullback", "", "un-forming method: pullback (the tied limit: closest-point "
              "projection onto the formed stack and its reference position)", kind="str", choices=("pullback",)),
        Param("design_h", 4.0, "mm", "element size of the as-designed preform's mesh", min=0.5, max=20.0),
        Param("strip_width", 4.0, "mm", "true 3D width of a fibre strip (the tow width)", min=0.5, max=50.0),
        Param("cts_margin", 10.0, "mm", "the CTS preform's extent beyond the flat preform, along and across "
              "the span", min=0.0),
        Param("pictures", True, "", "write PNG pictures", kind="bool"),
    ]

    @staticmethod
    def check(v: dict):
        if v["forming"]:
            _forming_run(v["forming"])

    @staticmethod
    def run(v: dict, out):
        comm = out.comm
        plate = TwistedPlate()
        w = v["strip_width"]
        out.summary.update(scene=TwistedPlateUnforming.name, parameters=v, method=v["method"])

        folder = v["forming"]
        if not folder:  # the surrogate forming first
            from . import execute
            from .twisted_plate_forming import TwistedPlateForming
            from ..config import resolve
            from ..io import RunOutput

            with out.stage("forming"):
                values = resolve(TwistedPlateForming.params, None, [f"h={v['h']}", "pictures=false",
                                                                    "fields=false"])
                TwistedPlateForming.check(values)
                sub = RunOutput(out.path("forming"), comm)
                execute(TwistedPlateForming, values, sub)
            folder = str(out.path("forming"))
        forming = _forming_run(folder)
        fp = forming["parameters"]
        margin = fp["preform_margin"]
        offset = fp["diaphragm_thickness"] + 0.5 * fp["preform_thickness"]
        out.summary["forming"] = {"folder": folder, "h_mm": fp["h"], "interface": fp["interface"],
                                  "driver": fp["driver"],
                                  "fibre_angle_mean_deg": forming["formed"]["fibre_angle_deg"]["mean"]}

        with out.stage("history"):
            header = Path(folder) / "diaphragm_history.json"

            def formed_map():
                ref_points, ref_tris = read_history_mesh(header)
                times, frames = read_history(header)
                last = frames[-1]
                u_formed = last[:, :3] + (last[:, 3:6] if last.shape[1] >= 6 else 0.0)  # stack (+ slip)
                try:
                    fmap = unforming.FormedMap(ref_points, ref_points + u_formed, ref_tris)
                except ValueError as err:
                    raise HistoryError(f"history '{header}': {err}") from err
                info = {"frames": int(len(times)), "nodes": int(len(ref_points)), "cells": int(len(ref_tris))}
                return fmap, frames, read_history_frames(header), info
            fmap, frames, records, info = on_rank0(comm, formed_map) or (None, None, None, None)
        out.summary["history"] = comm.bcast(info, root=0)
        out.summary["history"]["read_time_s"] = out.summary["wall_time_s"]["history"]

        with out.stage("design"):
            # the designed preform: the part and the forming's preform margin (the heat method's
            # boundary error stays at the margin's edge)
            design = fibres.design_preform(plate, h=v["design_h"], width=w, extend=margin, comm=comm)
            sheet = Sheet(design.mesh)
            a_d = post.cellwise(fibres.fibre_direction(sheet, design.d), design.mesh, "fibre")
            points, tris, data = post.gather_surface(None, None, [a_d])
        net, lines = design.net, design.net_lines
        j0 = int(np.argmin(np.abs(lines)))

        with out.stage("unform"):
            result = on_rank0(comm, _pull_back, plate, fmap, points, tris, data["fibre"] if data else None, net,
                              offset)
        result = comm.bcast(result, root=0)

        with out.stage("kinematic"):
            mask = np.all(np.isfinite(net), axis=2)
            kin = drape.undrape(np.nan_to_num(net), mask, seed_index=(len(design.eta) // 2, j0),
                                generators="develop", normals=np.nan_to_num(design.net_normals))
        comparison = _compare_with_kinematic(result["net_flat"], kin, mask, j0)
        fit = comparison.pop("_fit")

        with out.stage("cts"):
            cts = _cts(result, j0, w, v["cts_margin"])

        flat_lines = result["net_flat"]
        trajectory = flat_lines[:, j0][np.all(np.isfinite(flat_lines[:, j0]), axis=1)]
        out.summary["design"] = {"h_mm": v["design_h"], "strip_width_mm": w, "strips": int(len(lines) - 1),
                                 "cells": int(result["cells"]), "nodes": int(result["nodes"]),
                                 "dofs": compat.num_global_dofs(design.d.function_space)}
        out.summary["flat"] = {k: result[k] for k in ("design_to_stack_mm", "fibre_stretch", "shear_deg",
                                                      "strip_length_ratio", "area_mm2", "area_3d_mm2")}
        out.summary["kinematic_undrape"] = comparison
        out.summary["cts"] = cts["summary"]
        out.write_summary()

        with out.stage("output"):
            out.write_surface("flat_preform", result["flat"], result["triangles"],
                              {"fibre_direction": result["a0"], "fibre_stretch": result["stretch"],
                               "in_plane_shear_deg": result["shear"]})
            out.write_surface("cts_preform", cts["points"], cts["triangles"], {"fibre_direction": cts["fibres"]},
                              formats=("vtu",))
            out.write_csv("fibre_path.csv", ["x_mm", "y_mm"], [(float(a), float(b)) for a, b, *_ in trajectory])
            outline = result["outline"]
            out.write_csv("outline.csv", ["x_mm", "y_mm"], [(float(a), float(b)) for a, b, *_ in outline])
            strips = [flat_lines[:, j][np.all(np.isfinite(flat_lines[:, j]), axis=1)]
                      for j in range(flat_lines.shape[1])]
            out.write_dxf("outline.dxf", {"OUTLINE": [outline], "STRIPS": [s for s in strips if len(s) > 1],
                                          "TRAJECTORY": [trajectory]})
        out.write_summary()

        if v["pictures"]:
            with out.stage("pictures"):
                step = max(1, len(strips) // 24)
                plot.flat_lines(out.path("flat_preform.png"), strips[::step], outline=outline,
                                highlight=trajectory, comm=comm,
                                title=f"flat preform by pull-back: {len(strips)} fibre lines, w = {w:g} mm")
                R, t = fit
                kin_mid = kin[:, j0][mask[:, j0]] @ R.T + t
                plot.curves(out.path("trajectories.png"),
                            {"pull-back": (trajectory[:, 1], trajectory[:, 0]),
                             "kinematic un-drape (fitted)": (kin_mid[:, 1], kin_mid[:, 0])},
                            "y (mm)", "x (mm)", title="flat mid-chord trajectory", comm=comm)
                if comm.rank == 0:
                    _sequence_picture(out.path("unforming_sequence.png"), fmap, frames, records, result)
                comm.Barrier()
        return out.summary


def _sequence_picture(path, fmap, frames, records, result, fractions=(1.0, 0.5, 0.25, 0.0)):
    """The un-forming sequence of the tied limit (rank 0): the designed preform carried by the
    stack through the history's frames nearest to these fractions of the forming pressure, from
    the formed state to the flat one, side by side along x, coloured by height."""
    pressure = np.array([r.get("net_pressure_MPa", r["t"]) for r in records])
    pmax = pressure.max() if len(pressure) else 1.0
    tris, surfaces, shift = result["triangles"], [], 0.0
    for f in fractions:
        k = int(np.argmin(np.abs(pressure - f * pmax)))
        x = fmap.carry(result["pulled"], frames[k])
        if surfaces:
            shift += 1.25 * (np.ptp(x[:, 0]) + 1.0)
        x = x + np.array([shift, 0.0, 0.0])
        surfaces.append((x[tris], x[tris][:, :, 2].mean(axis=1)))
    plot.render(path, surfaces, label="height (mm)", cmap="viridis", elev=30, azim=-100,
                title="un-forming: the designed preform carried from the formed stack to the flat "
                      f"({', '.join(f'{f * pmax:.3g}' for f in fractions)} MPa)")


def _pull_back(plate, fmap, points, tris, a_d, net, offset) -> dict:
    """The pull-back on rank 0: the designed preform's vertices and cells (points on the part and
    its margin, lifted by ``offset`` along the normal) carried to the flat reference, with the
    cells' fibres; the strip net likewise. Figures over all cells and over the part's."""
    eta_v, s_v, _ = plate.inverse(points[:, 0], points[:, 1])
    lifted = points + offset * plate.normal(eta_v, s_v)
    pb = fmap.pull_back(lifted)
    pb.fibre = None  # (the vertices' pull-back: their partner points on the stack, for the sequence)
    flat = pb.flat.copy()
    flat[:, 2] = 0.0
    F = unforming.deformation_gradients(flat, lifted, tris)  # flat -> designed
    ce, cs, _ = plate.inverse(*(lifted[tris].mean(axis=1)[:, :2].T))
    normals = plate.normal(ce, cs)
    a_t = a_d - np.sum(a_d * normals, axis=1, keepdims=True) * normals
    a0, stretch = unforming.pulled_back_fibres(F, a_t / np.linalg.norm(a_t, axis=1, keepdims=True))
    shear = unforming.in_plane_shear_deg(F, a_t, normals)
    tol = 1e-9
    on_part = (eta_v >= -tol) & (eta_v <= 1 + tol) & (np.abs(s_v) <= plate.chord(np.clip(eta_v, 0, 1)) / 2 + tol)
    cell_on_part = np.all(on_part[tris], axis=1)
    # the strip net (points on the part) lifted and pulled back
    ok = np.all(np.isfinite(net), axis=2)
    e_n, s_n, _ = plate.inverse(np.where(ok, net[..., 0], 0.0), np.where(ok, net[..., 1], 0.0))
    net_lifted = np.where(ok[..., None], net + offset * plate.normal(e_n, s_n), np.nan)
    net_flat = np.full(net.shape, np.nan)
    net_flat[ok] = fmap.pull_back(net_lifted[ok]).flat
    net_flat[..., 2] = np.where(ok, 0.0, np.nan)
    ratios = []
    for j in range(net.shape[1]):
        m = ok[:, j]
        if m.sum() > 1:
            ratios.append(unforming.polyline_length(net_flat[m, j]) / unforming.polyline_length(net_lifted[m, j]))
    area = lambda P: 0.5 * np.linalg.norm(np.cross(P[tris[:, 1]] - P[tris[:, 0]], P[tris[:, 2]] - P[tris[:, 0]]),  # noqa: E731
                                          axis=1).sum()
    strain = stretch - 1.0
    return {
        "flat": flat, "triangles": tris, "a0": a0, "stretch": stretch, "shear": shear, "net_flat": net_flat,
        "pulled": pb,
        "outline": unforming.boundary_loop(flat, tris), "cells": len(tris), "nodes": len(flat),
        "design_to_stack_mm": {"max": float(pb.distance.max()), "max_on_part": float(pb.distance[on_part].max()),
                               "mean_on_part": float(pb.distance[on_part].mean())},
        "fibre_stretch": {"min": float(stretch.min()), "max": float(stretch.max()),
                          "min_on_part": float(stretch[cell_on_part].min()),
                          "max_on_part": float(stretch[cell_on_part].max()),
                          "p5_on_part": float(np.percentile(stretch[cell_on_part], 5)),
                          "p95_on_part": float(np.percentile(stretch[cell_on_part], 95)),
                          "fibre_strain_max_abs_on_part": float(np.abs(strain[cell_on_part]).max())},
        "shear_deg": {"min": float(shear.min()), "max": float(shear.max()),
                      "min_on_part": float(shear[cell_on_part].min()), "max_on_part": float(shear[cell_on_part].max()),
                      "p5_on_part": float(np.percentile(shear[cell_on_part], 5)),
                      "p95_on_part": float(np.percentile(shear[cell_on_part], 95))},
        "strip_length_ratio": {"min": float(min(ratios)), "max": float(max(ratios)), "strips": len(ratios)},
        "area_mm2": float(area(flat)), "area_3d_mm2": float(area(lifted)),
    }


def _compare_with_kinematic(net_flat, kin, mask, j0) -> dict:
    """The pull-back's flat strip net against the kinematic un-drape's (pin-jointed net), after
    the rigid motion that best fits the two mid-chord trajectories: the largest distance between
    the trajectories, between all net nodes, and the angle between their fibre lines' segments."""
    m = mask[:, j0] & np.all(np.isfinite(net_flat[:, j0]), axis=1) & np.all(np.isfinite(kin[:, j0]), axis=1)
    R, t, traj = unforming.rigid_fit(kin[m, j0], net_flat[m, j0])
    both = mask & np.all(np.isfinite(net_flat), axis=2) & np.all(np.isfinite(kin), axis=2)
    k2 = kin[..., :2] @ R.T + t
    nodes = float(np.linalg.norm(k2[both] - net_flat[..., :2][both], axis=1).max())
    seg = both[1:] & both[:-1]
    d1, d2 = np.diff(net_flat[..., :2], axis=0)[seg], np.diff(k2, axis=0)[seg]
    cos = np.sum(d1 * d2, axis=1) / (np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1))
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return {"trajectory_distance_max_mm": traj, "net_distance_max_mm": nodes,
            "fibre_angle_difference_deg": {"mean": float(ang.mean()), "max": float(ang.max())}, "_fit": (R, t)}


def _cts(result, j0, width, margin) -> dict:
    """The CTS preform from the flat mid-chord trajectory (``unforming.cts_strips``) over the flat
    preform's extent plus ``margin``, and its figures."""
    net_flat, flat = result["net_flat"], result["flat"]
    line = net_flat[:, j0][np.all(np.isfinite(net_flat[:, j0]), axis=1)]
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    points, triangles, fib = unforming.cts_strips(line, width, (lo[0] - margin, hi[0] + margin),
                                                  (lo[1] - margin, hi[1] + margin))
    mid = flat[result["triangles"]].mean(axis=1)
    err = unforming.cts_fibre_error(line, mid, result["a0"])
    first_row = np.isclose(points[:, 1], points[:, 1].min())
    return {"points": points, "triangles": triangles, "fibres": fib, "summary": {
        "strips": int(first_row.sum()) - 1,
        "steering_radius_min_mm": unforming.steering_radius(line, smoothing=width),
        "lateral_shift_mm": float(line[:, 0].max() - line[:, 0].min()),
        "fibre_error_deg": {"mean": float(err.mean()), "p95": float(np.percentile(err, 95)), "max": float(err.max())},
    }}
