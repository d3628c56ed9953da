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
* **method** ``dirichlet`` (the paper's, the default; docs/design.md section 12): the designed
  preform, a fibre membrane of its own, is carried flat between diaphragms that follow the
  history backwards, held by a normal penalty and carried by Coulomb friction at the compaction
  pressure on both faces (``unforming.DirichletUnforming``; with a coulomb forming the
  diaphragms' own displacement). ``pullback`` (the tied limit, always computed): every designed
  point is projected onto the formed stack, its flat position is the stack's reference position
  there, and the fibres are pulled back by the deformation gradient, a0 = F^+ a_d / |F^+ a_d|
  (with a coulomb forming through the preform's own map, stack + slip). The kinematic un-drape
  of the strip net (pin-jointed net) is the third, independent answer; the summary compares
  the three.
* **CTS preform**: the flat mid-chord trajectory translated across the chord by multiples of
  the strip width (``unforming.cts_strips``), its fibre the trajectory's tangent; reported: the
  smallest steering radius, the lateral shift, and the angle between the CTS fibre field and the
  un-formed one (the error of the translation assumption).

Writes ``flat_preform.vtu`` / ``.stl`` / ``.xdmf`` (the flat preform of the chosen method, per
cell its fibre, the fibre strain from the design, the residual in-plane shear, the slip),
``fibre_path.csv`` (the flat trajectory, mm, held to ``min_steering_radius``: the mid-chord
line, or with ``courses`` the middle course's), ``course_paths.csv`` (every course's),
``kinematic_fibre_path.csv`` and ``kinematic_course_paths.csv`` (the kinematic un-drape's,
placed by the rigid fit),
``outline.csv`` and ``outline.dxf`` (outline, strips and trajectory for a
cutting table or a path planner), ``cts_preform.vtu``, the pictures ``flat_preform.png``,
``trajectories.png`` and ``unforming_sequence.png``, and ``summary.json``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import dolfinx.fem
import numpy as np

from .. import compat, drape, fibres, plot, post, unforming
from ..config import ConfigError, Param
from ..io import HistoryError, check_history, on_rank0, read_history, read_history_frames, read_history_mesh
from ..kinematics import Sheet
from ..materials import FibreMembrane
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
        Param("degree", 1, "", "Lagrange degree of the stack of the forming run made when 'forming' is empty (the "
              "un-forming follows its vertices, on a P1 sheet)", kind="int", choices=(1, 2)),
        Param("method", "dirichlet", "", "un-forming method: dirichlet (the paper's: the designed preform carried "
              "flat between diaphragms that follow the forming history backwards, with friction) or pullback "
              "(the tied limit: closest-point projection onto the formed stack and its reference position); "
              "the pull-back and the kinematic un-drape are always computed too, for comparison", kind="str",
              choices=("dirichlet", "pullback")),
        Param("design_h", 4.0, "mm", "element size of the as-designed preform's mesh", min=0.5, max=20.0),
        Param("strip_width", 4.0, "mm", "true 3D width of a fibre strip (the tow width)", min=0.5, max=50.0),
        Param("mu", 0.52, "", "dirichlet: diaphragm-preform friction coefficient", min=0.0, min_inclusive=False,
              max=5.0),
        Param("compaction_pressure", 0.1, "MPa", "dirichlet: the compaction on each face of the preform (the "
              "friction's normal pressure)", min=0.0, min_inclusive=False, max=1.0),
        Param("slip_length", 0.05, "mm", "dirichlet: the friction's regularisation, the slip to full sliding",
              min=0.0, min_inclusive=False, max=1.0),
        Param("fibre_yield", 0.0, "", "dirichlet: the compressive fibre stress, as a fraction of G12, down to which "
              "the designed preform's fibres keep their full stiffness (materials.FibreMembrane compression_limit; "
              "under -G12 a fibre membrane kinks); 0: compression_factor from zero (the robust choice: with a "
              "yield of 0.5 the 16 mm un-forming stops at frame 6)", min=0.0, max=0.95),
        Param("compression_factor", 0.02, "", "dirichlet: the preform's stiffness ratio in compression (along "
              "the fibres beyond fibre_yield); below G12/E1 (0.034) a compressed fibre membrane stays elliptic",
              min=0.0, min_inclusive=False, max=1.0),
        Param("penalty", 100.0, "MPa/mm", "dirichlet: the normal penalty holding the preform between the "
              "diaphragms", min=0.0, min_inclusive=False),
        Param("cts_margin", 10.0, "mm", "the CTS preform's extent beyond the flat preform, along and across "
              "the span", min=0.0),
        Param("min_steering_radius", 50.0, "mm", "the smallest radius the tow-steering machine lays: the "
              "un-formed trajectory is held to it (unforming.limit_steering; 0: no limit)", min=0.0),
        Param("courses", 1, "", "CTS courses across the chord, each laying translates of its own trajectory "
              "(the flat image of the design's fibre line at its centre); a point's tows are those of the "
              "nearest course", kind="int", min=1, max=16),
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
        w, method = v["strip_width"], v["method"]
        out.summary.update(scene=TwistedPlateUnforming.name, parameters=v, method=method)

        folder = v["forming"]
        if not folder:  # the surrogate forming first
            from . import execute
            from .twisted_plate_forming import TwistedPlateForming
            from ..config import resolve
            from ..io import RunOutput

            with out.stage("forming"):
                values = resolve(TwistedPlateForming.params, None, [f"h={v['h']}", f"degree={v['degree']}",
                                                                    "pictures=false", "fields=false"])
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

        with out.stage("history"):  # (every rank reads it: each un-forms its own nodes)
            fmap, diaphragms, frames, records, info = _forming_map(Path(folder) / "diaphragm_history.json")
        out.summary["history"] = info
        out.summary["history"]["read_time_s"] = out.summary["wall_time_s"]["history"]

        with out.stage("design"):
            # the designed preform: the part and the forming's preform margin, then lifted to its
            # mid-surface
            design = fibres.design_preform(plate, h=v["design_h"], width=w, extend=margin, comm=comm)
            a_d = design.cell_fibres()
            points, tris, _ = post.gather_surface(None, None, [a_d])  # (on the part, rank 0)
            x = design.mesh.geometry.x
            x[:, :3] = plate.lifted(x[:, :3], offset)
            sheet = Sheet(design.mesh, fibre=a_d)
        net, lines = design.net, design.net_lines
        j0 = int(np.argmin(np.abs(lines)))
        args = (plate, points, tris, net, offset)

        results, sequence = {}, None
        with out.stage("pullback"):
            u_pb, pulled = unforming.pullback_displacement(fmap, sheet.V)
            fields = {"pullback": unforming.flat_preform_fields(sheet, u_pb)}
            results["pullback"] = _flat_preform(sheet, u_pb, fields["pullback"], *args)
        distance = dolfinx.fem.Function(compat.function_space(design.mesh, "Lagrange", 1), name="distance")
        distance.x.array[:] = pulled.distance
        distance = post.gather_vertex_values(distance)
        if method == "dirichlet":
            with out.stage("dirichlet"):
                un, sequence = _dirichlet(v, fp, design.mesh, a_d, diaphragms, frames, records)
                fields["dirichlet"] = un.flat_fields()
                results["dirichlet"] = _flat_preform(un.sheet, un.sheet.u, fields["dirichlet"], *args)
                out.summary["dirichlet"] = {
                    "steps": len(un.steps), "frames": un.K,
                    "newton_iterations": int(sum(s.newton_iterations for s in un.steps)),
                    "cutbacks": int(sum(s.cutbacks for s in un.steps)),
                    "residual_N": un.residual_norm(),
                    "sliding_fraction_last_step": un.steps[-1].sliding_fraction if un.steps else 0.0,
                    "dofs": compat.num_global_dofs(un.sheet.V)}
        chosen = results[method]

        with out.stage("kinematic"):
            mask = np.all(np.isfinite(net), axis=2)
            kin = drape.undrape(np.nan_to_num(net), mask, seed_index=(len(design.eta) // 2, j0),
                                generators="develop", normals=np.nan_to_num(design.net_normals))
        comparison = comm.bcast(on_rank0(comm, _compare_with_kinematic, chosen["net_flat"], kin, mask, j0), root=0)
        fit = comparison.pop("_fit")

        flat_lines = chosen["net_flat"]
        with out.stage("cts"):
            js = _course_lines(lines, flat_lines, v["courses"], float(plate.chord(1.0)))
            unlimited = [flat_lines[:, j][np.all(np.isfinite(flat_lines[:, j]), axis=1)] for j in js]
            courses = [unforming.limit_steering(c, v["min_steering_radius"]) for c in unlimited]
            trajectory = courses[len(courses) // 2]
            cts = _cts(chosen, courses, w, v["cts_margin"])
            cts["summary"].update(
                courses=len(courses), course_centres_mm=[float(lines[j]) for j in js],
                min_steering_radius_mm=v["min_steering_radius"],
                unlimited_steering_radius_min_mm=min(unforming.steering_radius(c, smoothing=w) for c in unlimited),
                steering_limit_shift_mm=max(float(np.max(np.abs(c[:, 0] - u[:, 0])))
                                            for c, u in zip(courses, unlimited)))
        out.summary["design"] = {"h_mm": v["design_h"], "strip_width_mm": w, "strips": int(len(lines) - 1),
                                 "cells": int(chosen["cells"]), "nodes": int(chosen["nodes"]),
                                 "dofs": compat.num_global_dofs(sheet.V)}
        keys = ("fibre_strain", "shear_deg", "strip_length_ratio", "slip_mm", "flatness_mm", "area_mm2",
                "area_3d_mm2")
        for name, r in results.items():
            out.summary[name if name != method else "flat"] = {k: r[k] for k in keys if k in r}
        if comm.rank == 0:
            on_part = _on_part(plate, points)
            out.summary["flat"]["design_to_stack_mm"] = {
                "max": float(distance.max()), "max_on_part": float(distance[on_part].max()),
                "mean_on_part": float(distance[on_part].mean())}
        out.summary["flat"] = comm.bcast(out.summary["flat"], root=0)
        out.summary["kinematic_undrape"] = comparison
        if "dirichlet" in results:
            out.summary["dirichlet_vs_pullback"] = _compare_methods(results["dirichlet"], results["pullback"], j0)
        out.summary["cts"] = cts["summary"]
        out.write_summary()

        with out.stage("output"):
            cells = {"fibre_direction": chosen["a0"], "fibre_strain": chosen["stretch"] - 1.0,
                     "in_plane_shear_deg": chosen["shear"], "on_part": chosen["on_part"]}
            if "slip" in chosen:
                cells["slip"] = chosen["slip"]
            out.write_surface("flat_preform", chosen["flat"], chosen["triangles"], cells)
            u_flat = un.sheet.u if method == "dirichlet" else u_pb
            out.write_displaced("flat_preform", u_flat, list(fields[method].values()))
            out.write_surface("cts_preform", cts["points"], cts["triangles"], {"fibre_direction": cts["fibres"]},
                              formats=("vtu",))
            on_rank0(out.comm, unforming.write_trajectory, out.path("fibre_path.csv"), trajectory)
            on_rank0(out.comm, unforming.write_courses, out.path("course_paths.csv"), courses)
            R, t = fit  # the kinematic un-drape's trajectories, placed on the chosen method's
            kin_courses = [unforming.limit_steering(kin[:, j][mask[:, j]] @ R.T + t, v["min_steering_radius"])
                           for j in js]
            on_rank0(out.comm, unforming.write_trajectory, out.path("kinematic_fibre_path.csv"),
                     kin_courses[len(js) // 2])
            on_rank0(out.comm, unforming.write_courses, out.path("kinematic_course_paths.csv"), kin_courses)
            outline = chosen["outline"]
            out.write_csv("outline.csv", ["x_mm", "y_mm"], [(float(a), float(b)) for a, b, *_ in outline])
            strips = [flat_lines[:, j][np.all(np.isfinite(flat_lines[:, j]), axis=1)]
                      for j in range(flat_lines.shape[1])]
            out.write_dxf("outline.dxf", {"OUTLINE": [outline], "STRIPS": [s for s in strips if len(s) > 1],
                                          "TRAJECTORY": list(courses)})
        out.write_summary()

        if v["pictures"]:
            with out.stage("pictures"):
                step = max(1, len(strips) // 24)
                plot.flat_lines(out.path("flat_preform.png"), strips[::step], outline=outline,
                                highlight=trajectory, comm=comm,
                                title=f"flat preform ({method}): {len(strips)} fibre lines, w = {w:g} mm")
                curves = {}
                for name, r in results.items():
                    line = r["net_flat"][:, j0][np.all(np.isfinite(r["net_flat"][:, j0]), axis=1)]
                    curves[name] = (line[:, 1], line[:, 0])
                kin_mid = kin[:, j0][mask[:, j0]] @ fit[0].T + fit[1]  # (the mid-chord line, as the others)
                curves[f"kinematic un-drape (fitted to {method})"] = (kin_mid[:, 1], kin_mid[:, 0])
                plot.curves(out.path("trajectories.png"), curves, "y (mm)", "x (mm)",
                            title="flat mid-chord trajectory by three methods", comm=comm)
                if sequence is None and comm.rank == 0:  # the tied limit: the stack carries the design
                    sequence = _tied_sequence(fmap, frames, records, chosen["lifted"], chosen["triangles"])
                if comm.rank == 0:
                    _sequence_picture(out.path("unforming_sequence.png"), sequence, chosen["triangles"], method)
                comm.Barrier()
        return out.summary


def _forming_map(header: Path):
    """The forming maps of a history (its last frame: the preform's, the stack plus the slip with
    the coulomb interface; and the diaphragms', the stack's alone), all frames, their records and
    a summary; HistoryError naming the file."""
    ref_points, ref_tris = read_history_mesh(header)
    times, frames = read_history(header)
    last = frames[-1]
    try:
        fmap = unforming.FormedMap(ref_points, ref_points + last[:, :3], ref_tris)
        diaphragms = fmap
        if last.shape[1] >= 6:  # coulomb: the preform slipped on the stack by w
            fmap = unforming.FormedMap(ref_points, ref_points + last[:, :3] + last[:, 3:6], ref_tris)
    except ValueError as err:
        raise HistoryError(f"history '{header}': {err}") from err
    info = {"frames": int(len(times)), "nodes": int(len(ref_points)), "cells": int(len(ref_tris))}
    return fmap, diaphragms, frames, read_history_frames(header), info


def _on_part(plate, points, tol: float = 1e-9):
    """Which of the points (on the part's surface and its continuation) are on the part."""
    eta, s, _ = plate.inverse(points[:, 0], points[:, 1])
    return (eta >= -tol) & (eta <= 1 + tol) & (np.abs(s) <= plate.chord(np.clip(eta, 0, 1)) / 2 + tol)


def _pressures(records):
    return np.array([r.get("net_pressure_MPa", r["t"]) for r in records])


def _dirichlet(v, fp, mesh, a_d, fmap, frames, records, fractions=(0.5, 0.25, 0.0)):
    """The ``dirichlet`` un-forming of the designed preform (``unforming.DirichletUnforming``, the
    forming's preform material) and snapshots of it (rank 0: lists of points) at the formed state
    and the first steps at or below these fractions of the forming pressure."""
    material = FibreMembrane(E1=fp["E1"], E2=fp["E2"], G12=fp["G12"], nu12=fp["nu12"],
                             thickness=fp["preform_thickness"], compression_factor=v["compression_factor"],
                             compression_limit=v["fibre_yield"] * fp["G12"] if v["fibre_yield"] > 0 else None)
    un = unforming.DirichletUnforming(mesh, a_d, material, fmap, frames, mu=v["mu"],
                                      pressure=v["compaction_pressure"], slip_length=v["slip_length"],
                                      penalty=v["penalty"])
    pressure = _pressures(records)
    pmax = pressure.max() if len(pressure) else 1.0
    sequence, todo = [(pmax, post.gather_surface(un.sheet.u)[0])], list(fractions)

    def snapshot(step):
        p = float(np.interp(step.frame, np.arange(len(pressure)), pressure))
        if todo and p <= todo[0] * pmax + 1e-12:
            while todo and p <= todo[0] * pmax + 1e-12:
                todo.pop(0)
            sequence.append((p, post.gather_surface(un.sheet.u)[0]))

    un.run(on_step=snapshot)
    return un, sequence


def _tied_sequence(fmap, frames, records, lifted, tris, fractions=(1.0, 0.5, 0.25, 0.0)):
    """The un-forming sequence of the tied limit (rank 0): the designed preform carried by the
    stack through the history's frames nearest to these fractions of the forming pressure."""
    pressure = _pressures(records)
    pmax = pressure.max() if len(pressure) else 1.0
    pulled = fmap.pull_back(lifted)
    out = []
    for f in fractions:
        k = int(np.argmin(np.abs(pressure - f * pmax)))
        out.append((float(pressure[k]), fmap.carry(pulled, frames[k])))
    return out


def _sequence_picture(path, sequence, tris, method):
    """Snapshots (pressure, points) of the un-forming, from the formed state to the flat one, side
    by side along x, coloured by height (rank 0)."""
    surfaces, shift = [], 0.0
    for _, x in sequence:
        if surfaces:
            shift += 1.25 * (np.ptp(x[:, 0]) + 1.0)
        x = x + np.array([shift, 0.0, 0.0])
        surfaces.append((x[tris], x[tris][:, :, 2].mean(axis=1)))
    plot.render(path, surfaces, label="height (mm)", cmap="viridis", elev=30, azim=-100,
                title=f"un-forming ({method}): the designed preform from the formed stack to the flat "
                      f"({', '.join(f'{p:.3g}' for p, _ in sequence)} MPa)")


def _flat_preform(sheet, u, fields, plate, points, tris, net, offset) -> dict:
    """A method's flat preform (collective): the sheet carried flat by u, its fields
    (``unforming.flat_preform_fields``, the P1 ``slip`` with friction) gathered to rank 0 and its
    figures there (``_figures``), the same on every rank."""
    slip = fields.get("slip")
    cell = [f for name, f in fields.items() if name != "slip"] + \
        ([post.cellwise(slip, sheet.mesh, "slip")] if slip is not None else [])
    flat, _, data = post.gather_surface(u, None, cell)
    lifted, _, _ = post.gather_surface(None, None, cell[:1])
    comm = sheet.mesh.comm
    return comm.bcast(on_rank0(comm, _figures, plate, flat, lifted, tris, data, points, net, offset), root=0)


def _figures(plate, flat, lifted, tris, data, points, net, offset) -> dict:
    """The flat preform's figures (rank 0): over all cells and the part's, the fibre strain, the
    residual shear, the slip; the strip net (points on the part, lifted by ``offset``) carried flat
    by the preform's own piecewise-linear map (lifted design -> flat), each strip's flat length over
    its 3D length; the outline; the flatness (the z range of the flat preform)."""
    flatness = float(np.ptp(flat[:, 2]))
    flat = flat.copy()
    flat[:, 2] = 0.0
    on_part = _on_part(plate, points)
    cell_on_part = np.all(on_part[tris], axis=1)
    stretch, shear = 1.0 + data["fibre_strain"], data["in_plane_shear_deg"]
    a0 = data["fibre_direction"]
    ok = np.all(np.isfinite(net), axis=2)
    net_lifted = np.where(ok[..., None], plate.lifted(np.where(ok[..., None], net, 0.0), offset), np.nan)
    net_flat = np.full(net.shape, np.nan)
    net_flat[ok] = unforming.FormedMap(flat, lifted, tris).pull_back(net_lifted[ok]).flat
    net_flat[..., 2] = np.where(ok, 0.0, np.nan)
    ratios = []
    for j in range(net.shape[1]):
        m = ok[:, j]
        if m.sum() > 1:
            ratios.append(unforming.polyline_length(net_flat[m, j]) / unforming.polyline_length(net_lifted[m, j]))
    area = lambda P: 0.5 * np.linalg.norm(np.cross(P[tris[:, 1]] - P[tris[:, 0]], P[tris[:, 2]] - P[tris[:, 0]]),
                                          axis=1).sum()
    strain = stretch - 1.0

    def stats(x, name):
        return {"min": float(x.min()), "max": float(x.max()), "min_on_part": float(x[cell_on_part].min()),
                "max_on_part": float(x[cell_on_part].max()), "p5_on_part": float(np.percentile(x[cell_on_part], 5)),
                "p95_on_part": float(np.percentile(x[cell_on_part], 95)), **(
                    {"max_abs_on_part": float(np.abs(x[cell_on_part]).max())} if name == "strain" else {})}

    out = {
        "flat": flat, "lifted": lifted, "triangles": tris, "a0": a0, "stretch": stretch, "shear": shear,
        "on_part": cell_on_part.astype(float),
        "net_flat": net_flat, "outline": unforming.boundary_loop(flat, tris), "cells": len(tris), "nodes": len(flat),
        "fibre_strain": stats(strain, "strain"), "shear_deg": stats(shear, "shear"),
        "strip_length_ratio": {"min": float(min(ratios)), "max": float(max(ratios)), "strips": len(ratios)},
        "flatness_mm": flatness, "area_mm2": float(area(flat)), "area_3d_mm2": float(area(lifted)),
    }
    if "slip" in data:
        out["slip"] = data["slip"]
        out["slip_mm"] = {"max": float(data["slip"].max()), "max_on_part": float(data["slip"][cell_on_part].max()),
                          "mean_on_part": float(data["slip"][cell_on_part].mean())}
    return out


def _compare_methods(a: dict, b: dict, j0: int) -> dict:
    """Two methods' flat preforms (in the same frame, the stack's reference): the largest distance
    between their mid-chord trajectories and between all strip-net nodes (mm), and the angle
    between their flat fibres per cell (deg, mean and max)."""
    both = np.all(np.isfinite(a["net_flat"]), axis=2) & np.all(np.isfinite(b["net_flat"]), axis=2)
    d = np.linalg.norm(a["net_flat"] - b["net_flat"], axis=2)
    ang = post.line_angle_deg(a["a0"], b["a0"])
    return {"trajectory_distance_max_mm": float(d[both[:, j0], j0].max()), "net_distance_max_mm": float(d[both].max()),
            "fibre_angle_difference_deg": {"mean": float(ang.mean()), "max": float(ang.max())}}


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


def _course_lines(lines, flat_lines, n: int, chord: float) -> list:
    """The net lines (indices into ``lines``, the fibre lines' d values) at the centres of n CTS
    courses of equal width across ``chord`` (the part's narrowest), among the lines that run root
    to tip: d_k = chord ((k + 1/2)/n - 1/2); one course is the mid-chord line."""
    full = np.flatnonzero(np.all(np.isfinite(flat_lines[..., 0]), axis=0))
    centres = chord * ((np.arange(n) + 0.5) / n - 0.5)
    js = [int(full[np.argmin(np.abs(lines[full] - d))]) for d in centres]
    if len(set(js)) < n:
        raise ValueError(f"parameter 'courses': {n} courses need {n} distinct fibre lines running root to tip, "
                         f"and the design has {len(full)} (fewer courses or a narrower strip_width)")
    return js


def _cts(result, courses, width, margin) -> dict:
    """The CTS preform of the courses' trajectories (``unforming.cts_strips`` of each, each cell
    kept by the course that lays it, ``unforming.course_of``) over the flat preform's extent plus
    ``margin``, and its figures."""
    flat = result["flat"]
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    parts, offset = [], 0
    for k, line in enumerate(courses):
        points, triangles, fib = unforming.cts_strips(line, width, (lo[0] - margin, hi[0] + margin),
                                                      (lo[1] - margin, hi[1] + margin))
        keep = unforming.course_of(courses, points[triangles].mean(axis=1)) == k
        parts.append((points, triangles[keep] + offset, fib[keep]))
        offset += len(points)
        if k == 0:
            first_row = np.isclose(points[:, 1], points[:, 1].min())
    points, triangles, fib = (np.concatenate([p[i] for p in parts]) for i in range(3))
    T = result["triangles"]
    err = unforming.cts_fibre_error(courses, flat[T].mean(axis=1), result["a0"])
    area = post.triangle_areas(flat[:, :2], T)
    line = courses[len(courses) // 2]
    return {"points": points, "triangles": triangles, "fibres": fib, "summary": {
        "strips": int(first_row.sum()) - 1,
        "steering_radius_min_mm": min(unforming.steering_radius(c, smoothing=width) for c in courses),
        "lateral_shift_mm": float(line[:, 0].max() - line[:, 0].min()),
        # the angle between the un-formed fibres and the CTS tows, area-weighted: over the flat
        # preform, and over the part alone (the floor under a CTS preform's deviation from the design)
        "fibre_error_deg": post.weighted_stats(err, area, below=(2.0, 5.0)),
        "fibre_error_on_part_deg": post.weighted_stats(err, area * (result["on_part"] > 0.5), below=(2.0, 5.0)),
    }}
