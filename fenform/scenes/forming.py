"""Scene ``forming``: double-diaphragm forming of a UD preform onto a user's mould, from a file.

The mould is a STEP or IGES file with a surface labelled ``part``, a gmsh ``.msh`` with a 2D
physical group ``part``, or any surface meshio reads (STL, OBJ, PLY, VTU, ...) with the part as a
second file (``part = FILE``): ``meshed_mould.read_mould``. The chamber is the mould's x-y extent
(grown by ``chamber_margin``), the rim ``rim_clearance`` above its highest point, the preform the
part's convex hull grown by ``preform_margin`` (or an outline from a CSV file), its fibres at
``fibre_angle`` from x, the fibre angle measured from that direction on the mould. The model and
the stages are those of ``twisted-plate-forming`` (``fenform.forming``; docs/design.md section 7),
whose scene is this one with the built-in mould: ``PARAMS``, ``check_common`` and ``form`` are
shared by both.
"""

from __future__ import annotations

import csv
import logging
import math
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from .. import compat, forming
from ..config import ConfigError, Param, in_sections
from ..io import read_history
from ..materials import FibreMembrane, Ogden
from ..meshed_mould import FIT_RADIUS

log = logging.getLogger("fenform")

#: the forming parameters of every mould (``fenform list forming``)
PARAMS = [
    Param("h", 16.0, "mm", "element size over the preform and around it (grows to 2.5 h at the rim); 16 mm "
          "suits the twisted plate's 240 mm part on the P2 stack: smaller parts and features need less",
          min=1.0, max=20.0),
    Param("rim_clearance", 5.0, "mm", "height of the clamped rim above the mould's highest point", min=0.0,
          min_inclusive=False),
    Param("diaphragm_thickness", 1.0, "mm", "thickness of each diaphragm", min=0.0, min_inclusive=False),
    Param("mu", (0.150904, 0.000813392), "MPa", "diaphragm Ogden moduli mu_i (Abaqus convention)", kind="floats"),
    Param("alpha", (3.0918, 0.81451), "", "diaphragm Ogden exponents alpha_i", kind="floats"),
    Param("preform_margin", 10.0, "mm", "preform extent beyond the part's edges (less than the platform)",
          min=0.0),
    Param("E1", 149.0, "MPa", "preform fibre modulus", min=0.0, min_inclusive=False),
    Param("E2", 10.0, "MPa", "preform transverse modulus", min=0.0, min_inclusive=False),
    Param("G12", 5.0, "MPa", "preform in-plane shear modulus", min=0.0, min_inclusive=False),
    Param("nu12", 0.0, "", "preform Poisson ratio", min=-1.0, max=1.0),
    Param("preform_thickness", 0.25, "mm", "preform thickness", min=0.0, min_inclusive=False),
    Param("degree", 2, "", "Lagrange degree of the stack's displacement: 2, the formed fibre field converges "
          "far faster in h (docs/performance.md, section 17), needed by bending; 1: 4x fewer dofs at one h, "
          "and the coulomb interface (P1 only); self-contact acts at the vertices", kind="int", choices=(1, 2)),
    Param("bending", False, "", "preform bending (Kirchhoff-Love, C0 interior penalty; docs/design.md 3.2): "
          "needs degree = 2 and interface = tied", kind="bool"),
    Param("bending_E1", 33.0, "MPa", "preform bending modulus along the fibres (Sun et al., the shell row): "
          "D11 = E1 t^3/12", min=0.0, min_inclusive=False),
    Param("bending_E2", 5.0, "MPa", "preform bending modulus across the fibres: D22 = E2 t^3/12 (D12 = 0, "
          "D66 = 1e-3 D22)", min=0.0, min_inclusive=False),
    Param("compression_factor", 1.0, "", "preform stiffness ratio in compression (fibres buckle)", min=0.0,
          min_inclusive=False, max=1.0),
    Param("wrinkling", "plain", "", "diaphragm membrane: plain Ogden, or tension-field relaxed (its tangent "
          "jumps at the wrinkling boundary: Newton cycles there)", kind="str", choices=("plain", "relaxed")),
    Param("compaction_pressure", 0.1, "MPa", "compaction pressure on both diaphragms", min=0.0,
          min_inclusive=False),
    Param("forming_pressure", 0.02, "MPa", "net forming pressure (compaction less the lower chamber's)",
          min=0.0, min_inclusive=False),
    Param("interface", "tied", "", "preform-diaphragm interface model: tied (no slip), or coulomb "
          "(regularised friction at the compaction pressure; dynamic driver)", kind="str",
          choices=("tied", "coulomb")),
    Param("friction", 0.52, "", "coulomb interface: diaphragm-preform friction coefficient", min=0.0),
    Param("slip_length", 0.05, "mm", "coulomb interface: slip at which friction reaches mu p (the "
          "regularisation; 0 would be exact Coulomb)", min=0.0, min_inclusive=False),
    Param("interface_stiffness", 10.0, "N/mm^3", "coulomb interface: penalty tying the preform's normal "
          "displacement to the stack's", min=0.0, min_inclusive=False),
    Param("driver", "dynamic", "", "solution driver: damped generalized-alpha pressure ramp, then the static "
          "equilibrium; or quasi-static (pressure, volume, pressure control)", kind="str",
          choices=("dynamic", "quasi-static")),
    Param("ramp_time", 1.0, "s", "dynamic driver: time over which the net pressure rises to the forming "
          "pressure", min=0.0, min_inclusive=False),
    # 50, not 100 (measured on the P1 stack): at h = 8 and 4 mm the end state is one of two nearby static equilibria
    # (0.02 and 0.06 deg apart in the mean angle) whichever the step (8 mm: 25, 35, 50 one,
    # 100, 200 the other; 4 mm: 50, 200 one, 100 the other), and 50 takes 7-13 % fewer
    # Newton iterations at 16, 8 and 4 mm (docs/performance.md)
    Param("time_steps", 50, "", "dynamic driver: time steps over the ramp: the largest step is "
          "ramp_time / time_steps, in the hold too (a failing step is halved, down to 1/256 of it)",
          kind="int", min=1),
    Param("hold_time", 0.1, "s", "dynamic driver: the forming pressure held after the ramp before the static "
          "equilibrium is sought", min=0.0),
    Param("mass_damping", 300.0, "1/s", "dynamic driver: mass-proportional (Rayleigh) damping a_M", min=0.0),
    Param("diaphragm_density", 1.15e-9, "t/mm^3", "diaphragm density (dynamic driver)", min=0.0,
          min_inclusive=False),
    Param("preform_density", 1.55e-9, "t/mm^3", "preform density (dynamic driver)", min=0.0,
          min_inclusive=False),
    Param("self_contact", True, "", "node-to-node self-contact of the stack (keeps a diaphragm fold's walls "
          "from passing through each other)", kind="bool"),
    Param("self_contact_reach", 1.0, "", "self-contact distance as a multiple of the local node spacing "
          "(at least the stack's thickness)", min=0.0, min_inclusive=False),
    Param("self_contact_smoothing", 0.25, "", "length of the self-contact ramp's quadratic start, as a "
          "multiple of h (a smooth onset: the fold's walls meet without a jump in stiffness)", min=0.0),
    Param("tool_table", 0.5, "mm", "spacing of the grid the mould's height is tabulated on (tools.HermiteTable; "
          "the analytic twisted plate: 3e-9 mm on the part, 3.3e-3 mm at the region edges, 15x cheaper than its "
          "own evaluation, 0 evaluates it itself; a meshed mould: its fitted height, 0 taken as 0.5)", min=0.0,
          max=20.0),
    Param("contact_stiffness", 1.0, "N/mm^3", "penalty stiffness of the tool contact", min=0.0,
          min_inclusive=False),
    Param("contact_smoothing", 0.02, "mm", "smoothing length of the penalty ramp", min=0.0),
    Param("ramp_smoothing", 0.1, "mm", "dynamic driver: smoothing length of the tool and wall contacts "
          "while the pressure rises and is held, then contact_smoothing in the final equilibria "
          "(narrowed by factors of at most 4, an equilibrium each): a soft contact onset, fewer Newton "
          "iterations (0: contact_smoothing throughout)", min=0.0),
    Param("max_penetration", 1.0, "mm", "a step penetrating the tool deeper than this fails", min=0.0,
          min_inclusive=False),
    Param("max_wall_penetration", 3.0, "mm", "a step penetrating a chamber wall deeper than this fails (the "
          "vertices of a P2 stack carry no contact force of their own: at a diaphragm fold against a wall "
          "they reach up to 1.1 mm into it during the run at h = 8 and 12 mm, 0.2 mm at 16 mm; P1: under "
          "0.1 mm)", min=0.0, min_inclusive=False),
    Param("newton_stagnation", 6, "", "dynamic driver: from this Newton iteration on (>= 3), a step whose "
          "residual is above its smallest of three or more iterations back is cut back "
          "(NonlinearProblem(stagnation); 0: only at the 15th)", kind="int", min=0),
    Param("dynamic_atol", 5e-2, "N", "dynamic driver: a time step's Newton solve has converged once the "
          "residual's 2-norm is below this (the final equilibria keep their own 1e-6 N: the reported state is a "
          "static equilibrium whatever dynamic_atol is)", min=0.0, min_inclusive=False, max=1.0),
    Param("contact_step_limit", 0.05, "mm", "a Newton step moves no node more than this deeper into the "
          "tool or a wall (contact.PenetrationLimit; 0: off)", min=0.0),
    Param("volume_control_from", 0.002, "MPa", "net pressure at which volume control takes over",
          min=0.0, min_inclusive=False),
    Param("volume_control_to", 0.006, "MPa", "net pressure at which pressure control resumes (the stack "
          "lies on the tool and floor: no limit point ahead)", min=0.0, min_inclusive=False),
    Param("volume_step", 0.1, "", "first volume step, as a fraction of the enclosed volume", min=0.0,
          min_inclusive=False, max=1.0),
    Param("history_every", 1, "", "store the diaphragm displacement every this many load steps", kind="int",
          min=1),
    Param("step_cooldown", 1, "", "dynamic driver: steps in a row without a cut-back before the step grows "
          "again (Dynamic.run(cooldown); 0: after every easy step)", kind="int", min=0),
    Param("reuse_lu", 1, "", "linear solver: old LU factors precondition flexible GMRES while it converges in this "
          "many iterations (0: a fresh LU at every Newton iterate; 1: in the forming runs a fresh LU and "
          "one direction from old factors in turn; NonlinearProblem(reuse_lu))", kind="int",
          min=0),
    Param("lu_repeatable", True, "", "linear solver on more than one rank: every rank factorises the whole "
          "tangent with MUMPS (runs repeat to the last bit; 20 % slower at 4 mm on 2 ranks), or false: MUMPS's "
          "parallel factorisation, whose last bits change from run to run (solvers.parallel_lu)", kind="bool"),
    Param("pictures", True, "", "write PNG pictures", kind="bool"),
    Param("fields", True, "", "write XDMF fields at every stored step", kind="bool"),
]

#: their sections (``fenform list``; TOML tables)
SECTIONS = {
    "mesh": ("h", "degree"),
    "chamber": ("rim_clearance", "preform_margin", "tool_table"),
    "diaphragms": ("diaphragm_thickness", "mu", "alpha", "wrinkling", "diaphragm_density"),
    "preform": ("E1", "E2", "G12", "nu12", "preform_thickness", "compression_factor", "bending",
                "bending_E1", "bending_E2", "preform_density"),
    "loading": ("compaction_pressure", "forming_pressure"),
    "interface": ("interface", "friction", "slip_length", "interface_stiffness"),
    "contact": ("contact_stiffness", "contact_smoothing", "ramp_smoothing", "max_penetration", "max_wall_penetration",
                "contact_step_limit", "self_contact", "self_contact_reach", "self_contact_smoothing"),
    "driver": ("driver", "ramp_time", "time_steps", "hold_time", "mass_damping", "newton_stagnation",
               "dynamic_atol", "step_cooldown", "volume_control_from", "volume_control_to", "volume_step"),
    "solver": ("reuse_lu", "lu_repeatable"),
    "output": ("pictures", "fields", "history_every"),
}


def sections(extra: dict) -> dict:
    """``SECTIONS`` with a scene's own parameters added to (or in new) sections."""
    out = {k: tuple(v) for k, v in SECTIONS.items()}
    for k, names in extra.items():
        out[k] = out.get(k, ()) + tuple(names)
    return out


def check_common(v: dict):
    """The checks of the forming parameters shared by every mould (ConfigError naming the key)."""
    if v["newton_stagnation"] in (1, 2):
        raise ConfigError(f"parameter 'newton_stagnation': {v['newton_stagnation']} is below 3 (the test looks "
                          f"three iterations back); use 0 to switch it off")
    if v["interface"] == "coulomb" and v["driver"] != "dynamic":
        raise ConfigError("parameter 'interface': 'coulomb' needs driver = dynamic (friction is path-"
                          "dependent; the quasi-static driver's volume control is written for one field)")
    if v["driver"] == "dynamic" and v["ramp_smoothing"] > 0 and v["contact_smoothing"] == 0:
        raise ConfigError("parameter 'ramp_smoothing': a ramp smoothing narrowed for the final equilibrium "
                          "needs contact_smoothing > 0 (the forms are built with or without smoothing); "
                          "set ramp_smoothing = 0")
    if 0 < v["tool_table"] < 0.1:
        raise ConfigError(f"parameter 'tool_table': {v['tool_table']} mm is below 0.1 mm (the table of the "
                          "chamber would need more than 18 M nodes on every rank; 0.5 mm is exact to 3e-9 mm "
                          "on the part); 0 evaluates the mould itself")
    if v["bending"] and v["degree"] != 2:
        raise ConfigError("parameter 'bending': preform bending needs the curvature of a P2 stack: set "
                          "degree = 2 (with interface = tied) with bending = true")
    if v["degree"] == 2 and v["interface"] != "tied":
        raise ConfigError("parameter 'degree': the coulomb interface is P1 only: set degree = 1 with "
                          "interface = coulomb (or interface = tied with degree = 2)")
    if v["forming_pressure"] > v["compaction_pressure"]:
        raise ConfigError(f"parameter 'forming_pressure': {v['forming_pressure']} MPa is larger than the "
                          f"compaction pressure {v['compaction_pressure']} MPa (the lower diaphragm would "
                          "be pushed off the preform)")
    try:
        Ogden(mu=v["mu"], alpha=v["alpha"], thickness=v["diaphragm_thickness"])
    except ValueError as err:
        raise ConfigError(f"diaphragm material (mu, alpha): {err}") from err
    try:
        FibreMembrane(E1=v["E1"], E2=v["E2"], G12=v["G12"], nu12=v["nu12"], thickness=v["preform_thickness"])
    except ValueError as err:
        raise ConfigError(f"preform material: {err}") from err
    if not v["volume_control_to"] > v["volume_control_from"]:
        raise ConfigError(f"parameter 'volume_control_to': {v['volume_control_to']} MPa must be above "
                          f"'volume_control_from' ({v['volume_control_from']} MPa)")


def check_outline(outline, mould, what: str):
    """A preform outline (n, 2) inside the chamber of ``mould``; ConfigError naming ``what``."""
    xmin, xmax, ymin, ymax = mould.chamber_bounds
    o = np.asarray(outline)
    if not (o[:, 0].min() > xmin and o[:, 0].max() < xmax and o[:, 1].min() > ymin and o[:, 1].max() < ymax):
        raise ConfigError(f"{what}: the preform ({o[:, 0].min():.4g} to {o[:, 0].max():.4g} mm in x, "
                          f"{o[:, 1].min():.4g} to {o[:, 1].max():.4g} mm in y) reaches beyond the diaphragms "
                          f"(the chamber, {xmin:.4g} to {xmax:.4g} by {ymin:.4g} to {ymax:.4g} mm)")


def form(v: dict, out, mould, scene: str, preform=None, evaluate=None, pictures=None) -> dict:
    """One forming run onto ``mould``, the stages of ``fenform.forming`` in turn: the stack and its
    contacts, the problem, the drivers (compiled), the run to the forming pressure with every
    converged step recorded, the formed state's figures and exports, the pictures. ``preform``: a
    ``forming.FlatPreform`` or None (the mould's default outline, UD). ``evaluate(stack, problem)``
    and ``pictures(stack, when)``: a scene's own figures (into ``out.summary``) and pictures, after
    the common ones. A run that fails reports the figures and pictures of its last converged step,
    marked as such, then raises the failure."""
    comm = out.comm
    with out.stage("mesh"):
        stack = forming.build_stack(mould, v, comm, preform)
        tool = forming.build_tool(mould, stack, v, comm)
    contacts = forming.build_contacts(stack, tool, v)
    problem = forming.build_problem(stack, contacts, v)
    dofs = compat.num_global_dofs(stack.sheet.V)
    dof_count = {"stack (diaphragms + preform, tied)": dofs} if not stack.coulomb else \
        {"stack (diaphragms)": dofs, "preform slip (coulomb)": dofs}
    out.summary.update(scene=scene, parameters=v, h=v["h"], rim_height_mm=stack.z_rim, mould_top_mm=stack.top,
                       cells=stack.mesh.topology.index_map(2).size_global, dofs=dof_count, steps=[])
    out.write_summary()
    with out.stage("compile"):
        drivers = forming.build_drivers(problem, v)
    recorder = forming.FormingRecorder(out, problem, drivers, v)

    failure = None
    with out.stage("solve"):
        t0 = time.perf_counter()
        try:
            if v["driver"] == "dynamic":
                forming.run_dynamic(problem, drivers, recorder, v)
            else:
                forming.run_quasi_static(problem, drivers, recorder, v)
        except Exception as err:  # a solve that failed, or anything else (a PETSc error, a bug)
            failure = recorder.failure(err)
        solve_time = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    steps = out.summary["steps"]
    out.summary.update(forming.solver_counts(drivers, problem, steps), solve_time_s=solve_time)

    with out.stage("evaluate"):
        out.summary["formed"] = forming.formed_figures(problem, v)
        last = steps[-1]["net_pressure_MPa"] if steps else 0.0
        if failure is not None:
            out.summary["formed"]["state"] = (f"the last converged step (net pressure {last:.5g} MPa): "
                                              "the run failed")
        forming.export_formed(out, stack)
        if evaluate is not None:
            evaluate(stack, problem)
        start = time.perf_counter()
        if comm.rank == 0:
            read_history(recorder.history.header)
        out.summary["diaphragm_history"]["read_time_s"] = comm.bcast(time.perf_counter() - start, root=0)
    out.write_summary()

    if v["pictures"]:
        with out.stage("pictures"):
            when = "" if failure is None else f" (failed: last converged step, {last:.4g} MPa)" if steps \
                else " (failed before the first step)"
            forming.formed_pictures(out, stack, when)
            if pictures is not None:
                pictures(stack, when)
    drivers.destroy()
    if failure is not None:
        raise failure
    return out.summary


def read_outline(path) -> np.ndarray:
    """A preform outline (n, 2, mm) from a CSV file of x, y rows (a header line allowed); ConfigError
    naming the file when it cannot be read or is not a polygon."""
    path = Path(path)
    try:
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
        try:
            float(rows[0][0])
        except ValueError:
            rows = rows[1:]
        o = np.array([[float(r[0]), float(r[1])] for r in rows])
    except (OSError, IndexError, ValueError) as err:
        raise ConfigError(f"parameter 'preform_outline': cannot read '{path}' as rows of x, y (mm): {err}") from err
    if np.allclose(o[0], o[-1]):
        o = o[:-1]
    if len(o) < 3 or not np.all(np.isfinite(o)):
        raise ConfigError(f"parameter 'preform_outline': '{path}' holds {len(o)} finite points, not a polygon")
    return o


class Forming:
    name = "forming"
    description = "double-diaphragm forming of a UD preform onto a user's mould (STEP, STL, OBJ, .msh, ...)"
    params = [
        Param("mould", "", "", "the mould: a STEP/IGES file (its part a surface labelled by 'part'), a gmsh .msh "
              "(its part a 2D physical group), or a surface mesh meshio reads (STL, OBJ, PLY, VTU; the part a "
              "second file)", kind="str"),
        Param("part", "part", "", "the part: the name of the mould file's surface or group, or a second surface "
              "file lying on the mould", kind="str"),
        Param("mould_h", 2.0, "mm", "STEP/IGES: the element size the mould is meshed at", min=0.1, max=50.0),
        Param("chamber_margin", 0.0, "mm", "the chamber: the mould's x-y extent grown by this", min=0.0),
        Param("fibre_angle", 90.0, "deg", "the UD preform's fibres in the flat, from the x axis (90: along y); the "
                                          "formed fibre angle is measured from this direction on the mould",
              min=-180.0, max=180.0),
        Param("preform_outline", "", "", "the flat preform's outline: a CSV file of x, y rows (mm), or empty for "
              "the part's convex hull grown by preform_margin", kind="str"),
    ] + [p for p in PARAMS]
    params = in_sections(params, sections({"mould": ("mould", "part", "mould_h", "chamber_margin"),
                                           "preform": ("fibre_angle", "preform_outline")}))

    #: the last mould read (``mould``): ``check`` reads it, so a bad file is refused before the
    #: run starts, and the run takes it from here
    _cache: dict = {}

    @staticmethod
    def mould(v: dict, comm=MPI.COMM_WORLD):
        """The ``MeshedMould`` of the parameters, read once per file, part and fit options
        (ConfigError naming the file and what is wrong). Collective over ``comm``."""
        from ..meshed_mould import read_mould

        if not v["mould"]:
            raise ConfigError("parameter 'mould': give the mould's file (--set mould=FILE)")
        path, part = Path(v["mould"]), Path(v["part"])
        # the files as rank 0 sees them (it reads them; the others must not stop alone)
        found = comm.bcast((path.is_file(), path.stat().st_mtime if path.is_file() else 0,
                            part.stat().st_mtime if part.is_file() else 0) if comm.rank == 0 else None, root=0)
        if not found[0]:
            raise ConfigError(f"parameter 'mould': '{v['mould']}': no such file")
        key = (str(path.resolve()), found[1], v["part"], found[2], v["mould_h"], v["chamber_margin"],
               v["tool_table"], v["fibre_angle"], comm.size)
        cached = Forming._cache.get("mould")
        if cached is not None and cached[0] == key:
            return cached[1]
        a = math.radians(v["fibre_angle"])
        start = time.perf_counter()
        try:
            mould = read_mould(v["mould"], part=v["part"], h=v["mould_h"], comm=comm,
                               chamber_margin=v["chamber_margin"], table=v["tool_table"] or 0.5,
                               reference=(math.cos(a), math.sin(a)))
        except ValueError as err:
            raise ConfigError(f"parameter 'mould': {err}") from err
        mould.read_time_s = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
        if mould.edge_height > 0.1 + 0.25 * mould.fit_spacing:
            log.warning(f"mould '{v['mould']}': its edge stands up to {mould.edge_height:.3g} mm above the floor (z = "
                        f"{mould.floor:.4g} mm): a wall, rounded over {2 * FIT_RADIUS * mould.fit_spacing:.3g} mm "
                        "outside the mould; a mould that falls to the floor (a skirt or draft) forms more reliably")
        Forming._cache["mould"] = (key, mould)
        return mould

    @staticmethod
    def preform(v: dict, mould):
        """The flat preform: ``preform_outline``'s (UD) or None (the mould's default outline),
        checked to lie inside the chamber (ConfigError)."""
        if v["preform_outline"]:
            preform = forming.FlatPreform(read_outline(v["preform_outline"]), source=v["preform_outline"])
            check_outline(preform.outline, mould, f"parameter 'preform_outline' ('{v['preform_outline']}')")
            return preform
        check_outline(mould.preform_outline(v["preform_margin"]), mould, "parameter 'preform_margin'")
        return None

    @staticmethod
    def check(v: dict):
        """The shared checks, then the mould read and the preform placed on it (collective: reading
        a mould fits it, a few seconds; the run reuses it)."""
        check_common(v)
        if v["preform_outline"]:
            read_outline(v["preform_outline"])
        Forming.preform(v, Forming.mould(v))

    @staticmethod
    def run(v: dict, out):
        mould = Forming.mould(v, out.comm)
        preform = Forming.preform(v, mould)
        out.summary["mould"] = {"file": v["mould"], "part": v["part"], "chamber_mm": list(mould.chamber_bounds),
                                "floor_mm": mould.floor, "part_area_mm2": mould.part_area(),
                                "triangles": int(len(mould.triangles)), "fit_residual_max_mm": mould.fit_residual_max,
                                "edge_height_mm": mould.edge_height, "fit_spacing_mm": mould.fit_spacing,
                                "read_time_s": mould.read_time_s}
        return form(v, out, mould, Forming.name, preform)
