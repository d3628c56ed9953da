"""Scene ``twisted-plate-pipeline``: design -> surrogate forming -> un-forming -> CTS -> steered
forming -> deviation -> correction, each stage a scene run of its own in a sub-folder.

* ``surrogate/``: ``twisted-plate-forming`` of the UD surrogate at ``h`` (its deviation from the
  design is the contrast).
* ``unforming/``: ``twisted-plate-unforming`` through it (``method``): the flat preform, its
  CTS trajectory and the kinematic un-drape's.
* ``kinematic/`` (``kinematic_baseline``): the same outline with the kinematic un-drape's
  trajectory (``kinematic_preform/``), formed and measured: the fast baseline.
* ``kinematic_unforming/`` (``surrogate`` = ``kinematic``, the default): the un-forming through
  the kinematic baseline's forming instead. A steered preform's forming is nearer the first
  pass's own than the UD surrogate's: its diaphragms fold and its preform slides more nearly as
  they do when the first pass is formed (docs/performance.md, section 14). A ``courses`` the
  design has too few root-to-tip fibre lines for is refused by the un-forming stage, after the
  surrogate forming.
* ``pass0/``: ``twisted-plate-forming`` of the CTS preform of the first pass's un-forming
  (``unforming/`` or ``kinematic_unforming/``): the first pass, measured against the design.
* the correction loop, for k = 1 .. ``max_iterations``: ``correction<k>/`` pulls the design
  back through the last pass's own forming map (``twisted-plate-unforming``, ``pullback``); its
  flat fibres over the part, projected onto what CTS lays, move the trajectory by
  ``relaxation`` of the way (``unforming.write_corrected_preform``); ``preform<k>/`` holds the new
  preform (the design's pulled-back outline and the corrected trajectory) and ``pass<k>/`` its
  forming. The loop stops when the 95th percentile of the deviation improves by less than
  ``tolerance`` (or grows), or after ``max_iterations``, or when a correction's forming fails
  (a ``SolverError``: its stage is recorded as failed, ``loop_stopped`` says why, and the scene
  completes with the passes before it); the best pass is reported.

``summary.json``: every stage's folder, time and status; per pass the deviation (tangent plane
and top view: mean, median, p95, max, the area fractions under 2 and 5 deg, the quantiles), the
formed fibre angle, coverage, dofs and solve time, and the CTS floor (``cts_floor_deg``: the
angle, over the part, between the flat fibres that would form onto the design and the tows the
pass lays; a CTS preform's deviation cannot be expected below it), and for the first pass the
forming it was un-formed through (``unformed_through``: ``ud`` or ``kinematic``); the best pass.
``convergence.png``: the p95 and the mean per pass, the CTS floor's p95, the surrogate's p95
for contrast; ``deviation_cdf.png``: the deviation's distribution over the part for the UD
surrogate, the kinematic baseline and every pass.
"""

from __future__ import annotations

import json
import logging

import numpy as np

from .. import plot, unforming
from ..config import ConfigError, Param, resolve
from ..io import RunOutput, on_rank0
from ..solvers import SolverError

log = logging.getLogger("fenform")


class TwistedPlatePipeline:
    name = "twisted-plate-pipeline"
    description = "the whole design loop: surrogate forming, un-forming, steered forming, deviation, correction"
    params = [
        Param("h", 8.0, "mm", "element size of every forming run", min=1.0, max=20.0),
        Param("degree", 1, "", "Lagrange degree of every forming run's stack (the un-forming follows the "
              "forming's vertices, on a P1 sheet)", kind="int", choices=(1, 2)),
        Param("design_h", 4.0, "mm", "element size of the as-designed preform's mesh", min=0.5, max=20.0),
        Param("strip_width", 4.0, "mm", "true 3D width of a fibre strip (the tow width), and the rows of the "
              "CTS projection", min=0.5, max=50.0),
        Param("method", "dirichlet", "", "un-forming method of the first pass", kind="str",
              choices=("dirichlet", "pullback")),
        Param("max_iterations", 2, "", "correction iterations after the first pass (0: the first pass only)",
              kind="int", min=0, max=20),
        Param("relaxation", 1.0, "", "the correction's step: the fraction of the way to the CTS projection of "
              "the pulled-back design", min=0.0, min_inclusive=False, max=1.0),
        Param("courses", 2, "", "CTS courses across the chord, each with its own trajectory (twisted-plate-"
              "unforming's courses; Sun et al. laid two tapes); every correction corrects each course",
              kind="int", min=1, max=16),
        Param("ramp_smoothing", 0.05, "mm", "every forming run's contact smoothing while the pressure rises "
              "(twisted-plate-forming's ramp_smoothing; at 8 mm a preform of two or three courses finds its "
              "final equilibrium from 0.05 mm, not from that scene's 0.1)", min=0.0),
        Param("chamber", (400.0, 400.0), "mm", "every forming run's chamber sides (Lx, Ly), centred on the part "
              "(twisted-plate-forming's chamber: the lower chamber's walls shape the diaphragms' folds beside "
              "the part)", kind="floats", min=100.0, max=2000.0),
        Param("projection", "mean", "", "the correction's projection onto CTS, per row of one strip width: "
              "'mean' (least squares in the slope) or 'midrange' (the middle of the row's 5th and 95th "
              "percentiles)", kind="str", choices=("mean", "midrange")),
        Param("min_steering_radius", 50.0, "mm", "the smallest radius the tow-steering machine lays: every "
              "trajectory, un-formed or corrected, is held to it (0: no limit)", min=0.0),
        Param("tolerance", 0.1, "deg", "stop when the deviation's 95th percentile improves by less than this",
              min=0.0),
        Param("surrogate", "kinematic", "", "the forming the first pass is un-formed through: 'ud' (the UD "
              "surrogate's, Sun et al.'s) or 'kinematic' (the kinematic baseline's, a steered preform whose "
              "forming is nearer the first pass's own)", kind="str", choices=("ud", "kinematic")),
        Param("kinematic_baseline", True, "", "also form the kinematic un-drape's trajectory (the fast "
              "baseline the FE un-forming must beat; ``kinematic/``; the kinematic surrogate needs it)",
              kind="bool"),
        Param("pictures", True, "", "write PNG pictures in every stage", kind="bool"),
    ]

    @staticmethod
    def check(v: dict):
        from .twisted_plate_forming import TwistedPlateForming
        TwistedPlateForming.plate(v)
        if v["surrogate"] == "kinematic" and not v["kinematic_baseline"]:
            raise ConfigError("parameter 'kinematic_baseline': false needs surrogate=ud (the default, "
                              "surrogate=kinematic, un-forms the first pass through the baseline's forming)")

    @staticmethod
    def run(v: dict, out):
        from . import execute
        from .twisted_plate_forming import TwistedPlateForming
        from .twisted_plate_unforming import TwistedPlateUnforming

        comm = out.comm
        out.summary.update(scene=TwistedPlatePipeline.name, parameters=v, stages={}, passes=[])
        pictures = "true" if v["pictures"] else "false"

        def stage(name, cls, overrides):
            sub = None
            try:
                with out.stage(name):
                    values = resolve(cls.params, None, overrides)
                    cls.check(values)
                    sub = RunOutput(out.path(name), comm)
                    return execute(cls, values, sub)
            finally:  # a failed stage is recorded as such, with its folder (and its error.log)
                out.summary["stages"][name] = {"folder": name,
                                               "status": sub.summary.get("status", "failed") if sub else "failed",
                                               "time_s": out.summary["wall_time_s"].get(name, 0.0)}
                out.write_summary()

        def forming(name, preform=""):
            s = stage(name, TwistedPlateForming, [f"h={v['h']}", f"degree={v['degree']}", "fields=false",
                                                  f"ramp_smoothing={v['ramp_smoothing']}",
                                                  "chamber=" + ",".join(f"{c:g}" for c in v["chamber"]),
                                                  f"pictures={pictures}",
                                                  f"design_h={v['design_h']}", f"strip_width={v['strip_width']}",
                                                  *([f"preform={out.path(preform)}"] if preform else [])])
            record = {"stage": name, "preform": preform or "UD", **_pass_figures(s)}
            return s, record

        _, surrogate = forming("surrogate")
        out.summary["surrogate"] = surrogate

        def unform(name, through):
            return stage(name, TwistedPlateUnforming,
                         [f"forming={out.path(through)}", f"method={v['method']}", f"design_h={v['design_h']}",
                          f"strip_width={v['strip_width']}", f"min_steering_radius={v['min_steering_radius']}",
                          f"courses={v['courses']}", f"pictures={pictures}"])

        unformed, preform = unform("unforming", "surrogate"), "unforming"
        if v["kinematic_baseline"]:
            on_rank0(comm, unforming.write_kinematic_preform, out.path("unforming"), out.path("kinematic_preform"))
            comm.Barrier()
            _, out.summary["kinematic"] = forming("kinematic", "kinematic_preform")
        if v["surrogate"] == "kinematic":
            unformed, preform = unform("kinematic_unforming", "kinematic"), "kinematic_unforming"
        _, first = forming("pass0", preform)
        first["cts_floor_deg"] = unformed["cts"]["fibre_error_on_part_deg"]
        first["unformed_through"] = v["surrogate"]
        out.summary["passes"].append(first)
        best = first
        for k in range(1, v["max_iterations"] + 1):
            last = out.summary["passes"][-1]
            stage(f"correction{k}", TwistedPlateUnforming,
                  [f"forming={out.path(last['stage'])}", "method=pullback", f"design_h={v['design_h']}",
                   f"strip_width={v['strip_width']}", "pictures=false"])
            on_rank0(comm, unforming.write_corrected_preform, out.path(f"correction{k}"), out.path(preform),
                     out.path(f"preform{k}"), v["strip_width"], v["relaxation"], v["min_steering_radius"],
                     v["projection"])
            comm.Barrier()
            preform = f"preform{k}"
            try:
                _, record = forming(f"pass{k}", preform)
            except SolverError as err:  # the loop ends; the passes before it stand
                out.summary["loop_stopped"] = (f"the forming of correction {k}'s preform failed ({err}); "
                                               "the loop stops at the passes before it")
                log.warning("correction %d: %s", k, out.summary["loop_stopped"])
                break
            record["iteration"] = k
            record["cts_floor_deg"] = json.loads((out.path(preform) / "summary.json").read_text())[
                "cts_fibre_error_on_part_deg"]
            out.summary["passes"].append(record)
            gain = last["p95_deg"] - record["p95_deg"]
            if record["p95_deg"] < best["p95_deg"]:
                best = record
            log.info("correction %d: deviation p95 %.3f deg (%+.3f deg)", k, record["p95_deg"], -gain)
            if gain < v["tolerance"]:
                break
        out.summary["best"] = {"stage": best["stage"], "p95_deg": best["p95_deg"], "below_5": best["below_5"]}
        out.write_summary()
        if v["pictures"]:
            with out.stage("pictures"):
                p = out.summary["passes"]
                plot.curves(out.path("convergence.png"),
                            {"steered, p95 (deg)": (np.arange(len(p)), [r["p95_deg"] for r in p]),
                             "steered, mean (deg)": (np.arange(len(p)), [r["mean_deg"] for r in p]),
                             "CTS floor, p95 (deg)": (np.arange(len(p)), [r["cts_floor_deg"]["p95"] for r in p]),
                             "UD surrogate, p95 (deg)": (np.arange(len(p)), [surrogate["p95_deg"]] * len(p))},
                            "pass (0: the first, then corrections)", "fibre deviation from the design (deg)",
                            title="the design loop: deviation over the part per pass", comm=comm)
                runs = {"UD surrogate": surrogate, **({"kinematic un-drape": out.summary["kinematic"]}
                                                       if v["kinematic_baseline"] else {}),
                        **{("first pass" if r["stage"] == "pass0" else f"correction {r['iteration']}"): r for r in p}}
                plot.curves(out.path("deviation_cdf.png"),
                            {name: (r["cdf_deg"], r["cdf_area_fraction"]) for name, r in runs.items()},
                            "fibre deviation from the design (deg)", "fraction of the part area",
                            title="the deviation's distribution over the part", markers=False,
                            vlines=(2.0, 5.0), comm=comm)
        return out.summary


def _pass_figures(s: dict) -> dict:
    """A forming run's figures for the loop's record."""
    d = s["formed"]["deviation"]
    t, top = d["tangent_deg"], d["top_view_deg"]
    return {"mean_deg": t["mean"], "median_deg": t["median"], "p95_deg": t["p95"], "max_deg": t["max"],
            "below_2": t["below_2"], "below_5": t["below_5"], "top_view_p95_deg": top["p95"],
            "top_view_below_5": top["below_5"], "fibre_angle_mean_deg": s["formed"]["fibre_angle_deg"]["mean"],
            "part_coverage": s["formed"]["part_coverage"], "dofs": s["dofs"], "solve_time_s": s["solve_time_s"],
            "load_steps": s["load_steps"], "cdf_deg": d["cdf"]["tangent_deg"],
            "cdf_area_fraction": d["cdf"]["area_fraction"]}
