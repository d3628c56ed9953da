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

import numpy as np

from .. import forming
from ..config import ConfigError, Param, in_sections
from ..forming import preform_outline
from ..mould import PLATFORM, TwistedPlate
from .forming import PARAMS, check_common, check_outline, form, sections

log = logging.getLogger("fenform")


class TwistedPlateForming:
    name = "twisted-plate-forming"
    description = "double-diaphragm forming of a UD preform onto the twisted plate (tied or coulomb interface)"
    params = [
        Param("preform", "", "", "the flat preform: empty for the UD surrogate (fibres along the span, the part "
              "plus preform_margin), or the output folder of a twisted-plate-unforming run: its outline "
              "(outline.csv) with the CTS fibres of its trajectory (fibre_path.csv), or of its courses' "
              "(course_paths.csv), steered", kind="str"),
        Param("design_h", 4.0, "mm", "the design the formed fibres are measured against: its mesh size (an "
              "un-forming run's preform brings its own)", min=0.5, max=20.0),
        Param("strip_width", 4.0, "mm", "the design's strip width (an un-forming run's preform brings its own)",
              min=0.5, max=50.0),
        Param("tool", "analytic", "", "tool surface: the analytic height (tabulated), or the height fitted to "
              "the mould's gmsh mesh at tool_mesh_h (the path a user's meshed mould takes; "
              "meshed_mould.MeshedMould)", kind="str", choices=("analytic", "mesh")),
        Param("tool_mesh_h", 1.0, "mm", "tool = mesh: element size of the mould's mesh (at 2 mm the skirt's "
              "tip-corner crease, 1.8 mm long, is unresolved and the P1 8 mm forming ends 0.6 deg from the "
              "analytic tool's mean fibre angle)", min=0.5, max=20.0),
        Param("chamber", (400.0, 400.0), "mm", "the forming chamber's sides (Lx, Ly), centred on the part's "
              "top view: the rim where the diaphragms are clamped and the lower chamber's walls",
              kind="floats", min=100.0, max=2000.0),
    ] + PARAMS

    params = in_sections(params, sections({"chamber": ("tool", "tool_mesh_h", "chamber"), "preform": ("preform",),
                                           "design": ("design_h", "strip_width")}))

    # ------------------------------------------------------------------ input checks
    @staticmethod
    def check(v: dict):
        check_common(v)
        plate = TwistedPlateForming.plate(v)
        if not v["preform_margin"] < plate.platform_width:
            raise ConfigError(f"parameter 'preform_margin': {v['preform_margin']} mm reaches beyond the platform "
                              f"({plate.platform_width} mm): the preform would hang off the part's platform")
        outline = preform_outline(plate, v["preform_margin"])
        _, label = plate.evaluate(outline[:, 0], outline[:, 1])
        if np.any(label > PLATFORM):
            raise ConfigError(f"parameter 'preform_margin': {v['preform_margin']} mm puts the preform's corners "
                              "beyond the platform (its corners are rounded: keep the margin below about "
                              f"{plate.platform_width * 2 ** -0.25:.1f} mm)")
        check_outline(outline, plate, "parameter 'preform_margin'")
        if v["preform"]:
            check_outline(_flat_preform(v).outline, plate, f"parameter 'preform' ('{v['preform']}')")

    @staticmethod
    def plate(v: dict) -> TwistedPlate:
        """The twisted plate in the chamber of the parameters (``chamber``)."""
        if len(v["chamber"]) != 2:
            raise ConfigError(f"parameter 'chamber': expected two sides (Lx, Ly), got {list(v['chamber'])}")
        try:
            return TwistedPlate(chamber=tuple(v["chamber"]))
        except ValueError as err:
            raise ConfigError(f"parameter 'chamber': {err}") from err

    @staticmethod
    def preform(v: dict):
        """The flat preform of the parameters: None (the UD surrogate) or a ``forming.FlatPreform``."""
        return _flat_preform(v) if v["preform"] else None

    # ------------------------------------------------------------------ the run
    @staticmethod
    def run(v: dict, out):
        """The ``forming`` scene's run (``scenes.forming.form``) with the built-in mould, and the
        formed fibres measured against the design (``forming.deviation_figures``; the steered
        preform's formed mid-chord path, ``formed_fibre_path.csv``)."""
        comm = out.comm
        plate = TwistedPlateForming.plate(v)
        preform = TwistedPlateForming.preform(v)
        deviation = {}

        def evaluate(stack, problem):
            design = preform.design if preform is not None and preform.design else \
                {"design_h": v["design_h"], "strip_width": v["strip_width"]}
            out.summary["formed"]["deviation"], deviation["surface"] = forming.deviation_figures(
                stack, design["design_h"], design["strip_width"], v["preform_margin"])
            if preform is not None and preform.trajectory is not None:
                # the flat mid-chord trajectory's formed image: where the CTS tows' centre line lies
                fibre_path = forming.formed_fibre_path(problem, preform.trajectory)
                out.write_csv("formed_fibre_path.csv", ["x_mm", "y_mm", "z_mm"],
                              [tuple(float(c) for c in p) for p in fibre_path])
            out.summary["preform"] = {"kind": "steered" if preform is not None else "UD", "source": v["preform"]}

        def pictures(stack, when):
            d = out.summary["formed"]["deviation"]["tangent_deg"]
            kind = "steered" if preform is not None else "UD"
            forming.deviation_picture(out.path("deviation.png"), deviation["surface"], comm=comm,
                                      title=f"{kind} preform formed at h = {v['h']:g} mm{when}: deviation from "
                                            f"the design, mean {d['mean']:.2f}, p95 {d['p95']:.2f} deg, "
                                            f"{100 * d['below_5']:.0f} % of the part under 5 deg")

        return form(v, out, plate, TwistedPlateForming.name, preform, evaluate, pictures)


def _flat_preform(v: dict):
    try:
        return forming.FlatPreform.from_unforming(v["preform"])
    except ValueError as err:
        raise ConfigError(f"parameter 'preform': {err}") from err
