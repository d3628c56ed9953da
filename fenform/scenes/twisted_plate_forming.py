"""Scene ``twisted-plate-forming``: double-diaphragm forming of a UD preform onto the twisted plate.

Two Ogden diaphragms (docs/design.md section 3.3) clamped at the rim of the forming chamber,
the surrogate preform between them (UD fibres along the span, fibre-frame orthotropic
membrane, section 3.1), the twisted-plate tool below (part, platform, skirt, floor;
``fenform.mould``). Sun et al. (2021): compaction pressure on both diaphragms, then the lower
one reduced, leaving the net forming pressure (0.02 MPa) that pushes the stack onto the tool.
The model is docs/design.md, section 7; the stages are ``fenform.forming``:

* interface ``tied``: no slip between the diaphragms and the preform (the paper saw none). The
  stack is one sheet -- one displacement field on one flat reference mesh of the chamber, the
  preform a conforming region of it -- with the energies of both diaphragms everywhere and the
  preform's on its region. The compaction pressure acts from both sides and cancels; only the
  net forming pressure (a follower load) deforms the stack.
* interface ``coulomb`` (dynamic driver only): the preform slips on the stack by a second field
  w (``LayeredSheet``, U = (u, w)); its normal part tied by a penalty, its tangential part
  resisted by regularised Coulomb friction at the compaction pressure on both faces (friction
  stress up to 2 mu p_c). The diaphragms stay tied to each other.
* the tool: contact of the stack's mid-surface with the mould grown by the lower diaphragm and
  half the preform (``Offset``); penalty contact smoothed over ``contact_smoothing``, with the
  analytic mould (``GraphTool`` on a ``HermiteTable``) or its gmsh mesh (``MeshTool``); the four
  walls of the lower chamber; self-contact of the stack (its folds' walls keep apart); a Newton
  step moves no node more than ``contact_step_limit`` into the tool or a wall.
* driver ``dynamic`` (default): the net pressure ramps linearly over ``ramp_time``
  (generalized-alpha, lumped mass, mass damping, adaptive steps), is held ``hold_time``, and the
  static equilibrium at the forming pressure is found from the last state: the reported state
  is static whatever inertia did on the way. Driver ``quasi-static``: pressure control, volume
  control through the inflated sheet's limit point, pressure control again; it stalls near
  0.015 MPa (h = 12 mm) and serves for the early, smooth part of forming.
* ``bending`` (off by default): the preform's Kirchhoff-Love bending on a P2 stack.
* ``wrinkling = "relaxed"`` (tension-field diaphragms) and ``compression_factor < 1`` exist:
  their tangents jump where a cell changes branch (the dynamic driver runs them; the
  quasi-static one cycles there).

A failed run writes the figures and pictures of its last converged state (marked as such in
summary.json and the pictures' titles) and then raises the failure.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from mpi4py import MPI

from .. import compat, forming
from ..config import ConfigError, Param, in_sections
from ..forming import preform_outline
from ..io import read_history
from ..materials import FibreMembrane, Ogden
from ..mould import PLATFORM, TwistedPlate

log = logging.getLogger("fenform")


class TwistedPlateForming:
    name = "twisted-plate-forming"
    description = "double-diaphragm forming of a UD preform onto the twisted plate (tied or coulomb interface)"
    params = [
        Param("h", 8.0, "mm", "element size over the preform and around it (grows to 2.5 h at the rim)",
              min=1.0, max=20.0),
        Param("rim_clearance", 5.0, "mm", "height of the clamped rim above the mould's highest point", min=0.0,
              min_inclusive=False),
        Param("diaphragm_thickness", 1.0, "mm", "thickness of each diaphragm", min=0.0, min_inclusive=False),
        Param("mu", (0.150904, 0.000813392), "MPa", "diaphragm Ogden moduli mu_i (Abaqus convention)", kind="floats"),
        Param("alpha", (3.0918, 0.81451), "", "diaphragm Ogden exponents alpha_i", kind="floats"),
        Param("preform_margin", 10.0, "mm", "preform extent beyond the part's edges (less than the platform)",
              min=0.0),
        Param("preform", "", "", "the flat preform: empty for the UD surrogate (fibres along the span, the part "
              "plus preform_margin), or the output folder of a twisted-plate-unforming run: its outline "
              "(outline.csv) with the CTS fibres of its trajectory (fibre_path.csv), steered", kind="str"),
        Param("design_h", 4.0, "mm", "the design the formed fibres are measured against: its mesh size (an "
              "un-forming run's preform brings its own)", min=0.5, max=20.0),
        Param("strip_width", 4.0, "mm", "the design's strip width (an un-forming run's preform brings its own)",
              min=0.5, max=50.0),
        Param("E1", 149.0, "MPa", "preform fibre modulus", min=0.0, min_inclusive=False),
        Param("E2", 10.0, "MPa", "preform transverse modulus", min=0.0, min_inclusive=False),
        Param("G12", 5.0, "MPa", "preform in-plane shear modulus", min=0.0, min_inclusive=False),
        Param("nu12", 0.0, "", "preform Poisson ratio", min=-1.0, max=1.0),
        Param("preform_thickness", 0.25, "mm", "preform thickness", min=0.0, min_inclusive=False),
        Param("degree", 1, "", "Lagrange degree of the stack's displacement (2: 4x the dofs, needed by bending; "
              "self-contact acts at the vertices; the coulomb interface is P1 only)", kind="int", choices=(1, 2)),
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
        # 50, not 100: at h = 8 and 4 mm the end state is one of two nearby static equilibria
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
        Param("tool", "analytic", "", "tool surface: analytic height field or the gmsh mesh", kind="str",
              choices=("analytic", "mesh")),
        Param("tool_table", 0.5, "mm", "tool=analytic: spacing of the grid the mould's height is tabulated on "
              "(tools.HermiteTable: 3e-9 mm on the part, 3.3e-3 mm at the region edges; 15x cheaper than the "
              "mould's own evaluation); 0: evaluate the mould itself", min=0.0, max=20.0),
        Param("contact_stiffness", 1.0, "N/mm^3", "penalty stiffness of the tool contact", min=0.0,
              min_inclusive=False),
        Param("contact_smoothing", 0.02, "mm", "smoothing length of the penalty ramp", min=0.0),
        Param("ramp_smoothing", 0.1, "mm", "dynamic driver: smoothing length of the tool and wall contacts "
              "while the pressure rises and is held, then contact_smoothing in the final equilibria "
              "(narrowed by factors of at most 4, an equilibrium each): a soft contact onset, fewer Newton "
              "iterations (0: contact_smoothing throughout)", min=0.0),
        Param("max_penetration", 1.0, "mm", "a step penetrating the tool deeper than this fails", min=0.0,
              min_inclusive=False),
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
        Param("pictures", True, "", "write PNG pictures", kind="bool"),
        Param("fields", True, "", "write XDMF fields at every stored step", kind="bool"),
    ]

    params = in_sections(params, {
        "mesh": ("h", "degree"),
        "chamber": ("rim_clearance", "preform_margin", "tool", "tool_table"),
        "diaphragms": ("diaphragm_thickness", "mu", "alpha", "wrinkling", "diaphragm_density"),
        "preform": ("preform", "E1", "E2", "G12", "nu12", "preform_thickness", "compression_factor", "bending",
                    "bending_E1", "bending_E2", "preform_density"),
        "design": ("design_h", "strip_width"),
        "loading": ("compaction_pressure", "forming_pressure"),
        "interface": ("interface", "friction", "slip_length", "interface_stiffness"),
        "contact": ("contact_stiffness", "contact_smoothing", "ramp_smoothing", "max_penetration",
                    "contact_step_limit", "self_contact", "self_contact_reach", "self_contact_smoothing"),
        "driver": ("driver", "ramp_time", "time_steps", "hold_time", "mass_damping", "newton_stagnation",
                   "dynamic_atol", "step_cooldown", "volume_control_from", "volume_control_to", "volume_step"),
        "solver": ("reuse_lu",),
        "output": ("pictures", "fields", "history_every"),
    })

    # ------------------------------------------------------------------ input checks
    @staticmethod
    def check(v: dict):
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
            raise ConfigError("parameter 'degree': the coulomb interface is P1 only: set interface = tied with "
                              "degree = 2")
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
        plate = TwistedPlate()
        if not v["preform_margin"] < plate.platform_width:
            raise ConfigError(f"parameter 'preform_margin': {v['preform_margin']} mm reaches beyond the platform "
                              f"({plate.platform_width} mm): the preform would hang off the part's platform")
        outline = preform_outline(plate, v["preform_margin"])
        _, label = plate.evaluate(outline[:, 0], outline[:, 1])
        if np.any(label > PLATFORM):
            raise ConfigError(f"parameter 'preform_margin': {v['preform_margin']} mm puts the preform's corners "
                              "beyond the platform (its corners are rounded: keep the margin below about "
                              f"{plate.platform_width * 2 ** -0.25:.1f} mm)")
        xmin, xmax, ymin, ymax = plate.chamber_bounds
        if not (outline[:, 0].min() > xmin and outline[:, 0].max() < xmax
                and outline[:, 1].min() > ymin and outline[:, 1].max() < ymax):
            raise ConfigError("parameter 'preform_margin': the preform is larger than the diaphragms (chamber)")
        if v["preform"]:
            preform = _flat_preform(v)
            o = preform.outline
            if not (o[:, 0].min() > xmin and o[:, 0].max() < xmax and o[:, 1].min() > ymin and o[:, 1].max() < ymax):
                raise ConfigError(f"parameter 'preform': the outline of '{v['preform']}' reaches beyond the "
                                  "diaphragms (chamber)")

    @staticmethod
    def preform(v: dict):
        """The flat preform of the parameters: None (the UD surrogate) or a ``forming.FlatPreform``."""
        return _flat_preform(v) if v["preform"] else None

    # ------------------------------------------------------------------ the run
    @staticmethod
    def run(v: dict, out):
        """The stages of ``fenform.forming``, in turn: the stack and its contacts, the problem, the
        drivers (compiled), the run to the forming pressure with every converged step recorded, the
        formed state's figures and exports, the pictures. A run that fails reports the figures and
        pictures of its last converged step, marked as such, then raises the failure."""
        comm = out.comm
        plate = TwistedPlate()
        preform = TwistedPlateForming.preform(v)
        with out.stage("mesh"):
            stack = forming.build_stack(plate, v, comm, preform)
            tool = forming.build_tool(plate, stack, v, comm)
        contacts = forming.build_contacts(stack, tool, v)
        problem = forming.build_problem(stack, contacts, v)
        dofs = compat.num_global_dofs(stack.sheet.V)
        dof_count = {"stack (diaphragms + preform, tied)": dofs} if not stack.coulomb else \
            {"stack (diaphragms)": dofs, "preform slip (coulomb)": dofs}
        out.summary.update(scene=TwistedPlateForming.name, parameters=v, h=v["h"], rim_height_mm=stack.z_rim,
                           mould_top_mm=stack.top, cells=stack.mesh.topology.index_map(2).size_global,
                           dofs=dof_count, steps=[])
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
            design = preform.design if preform is not None and preform.design else \
                {"design_h": v["design_h"], "strip_width": v["strip_width"]}
            out.summary["formed"]["deviation"], deviation = forming.deviation_figures(
                stack, design["design_h"], design["strip_width"], v["preform_margin"])
            if preform is not None and preform.trajectory is not None:
                # the flat mid-chord trajectory's formed image: where the CTS tows' centre line lies
                fibre_path = forming.formed_fibre_path(problem, preform.trajectory)
                out.write_csv("formed_fibre_path.csv", ["x_mm", "y_mm", "z_mm"],
                              [tuple(float(c) for c in p) for p in fibre_path])
            out.summary["preform"] = {"kind": "steered" if preform is not None else "UD", "source": v["preform"]}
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
                d = out.summary["formed"]["deviation"]["tangent_deg"]
                kind = "steered" if preform is not None else "UD"
                forming.deviation_picture(out.path("deviation.png"), deviation, comm=comm,
                                          title=f"{kind} preform formed at h = {v['h']:g} mm{when}: deviation from "
                                                f"the design, mean {d['mean']:.2f}, p95 {d['p95']:.2f} deg, "
                                                f"{100 * d['below_5']:.0f} % of the part under 5 deg")
        drivers.destroy()
        if failure is not None:
            raise failure
        return out.summary


def _flat_preform(v: dict):
    try:
        return forming.FlatPreform.from_unforming(v["preform"])
    except ValueError as err:
        raise ConfigError(f"parameter 'preform': {err}") from err
