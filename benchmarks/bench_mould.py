"""A user's meshed mould against the analytic one: the fitted tool's accuracy and cost, and the
forming through it (docs/performance.md, "Forming onto a meshed mould").

1. ``tool``: the twisted plate meshed at ``--tool-h`` (gmsh), fitted (``MeshedMould``): build
   times, the height and normal errors against the analytic surface at 200 k random points per
   region, and the contact update of a 4 mm stack (the query and linearisation of ``build_tool``'s
   offset tool at the nodes of a formed stack), analytic table against fitted, medians of 5.
2. ``forming``: the forming run at ``--h`` with the analytic tool, ``tool = mesh`` at each tool mesh
   size, and the ``forming`` scene on the 1 mm mesh exported as STL (the same preform outline): wall
   time (with the STL's reading and fit), steps, Newton iterations and the formed figures, the fibre
   angle to the span for all; medians of ``--repeats`` wall times.

    python benchmarks/bench_mould.py tool
    python benchmarks/bench_mould.py forming --h 16 8 --repeats 3
    python benchmarks/bench_mould.py forming --h 4 --ranks 2 --repeats 1
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np

from common import ROOT, run_scene, write_csv, write_markdown

OUT = ROOT / "results" / "bench" / "mould"


def bench_tool(tool_h):
    from fenform import forming
    from fenform.meshed_mould import MeshedMould, twisted_plate_surface
    from fenform.mould import PART, PLATFORM, SKIRT, TwistedPlate
    from fenform.tools import GraphTool, Offset

    plate = TwistedPlate()
    xmin, xmax, ymin, ymax = plate.chamber_bounds
    rng = np.random.default_rng(0)
    x, y = rng.uniform(xmin, xmax, 800_000), rng.uniform(ymin, ymax, 800_000)
    z0, label, g0 = plate.evaluate(x, y, gradient=True)
    n0 = np.column_stack([-g0, np.ones(len(x))])
    n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
    # the contact's points: a 4 mm stack's nodes 0 to 1 mm above the offset mould over the chamber
    xs, ys = rng.uniform(xmin, xmax, 40_000), rng.uniform(ymin, ymax, 40_000)
    pts = np.column_stack([xs, ys, plate.height(xs, ys) + 1.125 + rng.uniform(0, 1.0, len(xs))])
    within = 1.125 + forming.EXACT_DISTANCE_WITHIN
    analytic = Offset(GraphTool.from_mould(plate, distance_within=within, table=0.5), 1.125)

    def update_time(tool):
        times = []
        for _ in range(5):
            t = time.perf_counter()
            q = tool.query(pts)
            tool.linearisation(pts, query=q)
            times.append(time.perf_counter() - t)
        return statistics.median(times)

    rows = [{"tool": "analytic (table 0.5 mm)", "tool_h_mm": 0.0, "mesh_s": 0.0, "fit_s": 0.0,
             "part_gap_max_mm": 0.0, "part_normal_max_deg": 0.0, "platform_gap_p95_mm": 0.0,
             "skirt_gap_p95_mm": 0.0, "update_ms": 1e3 * update_time(analytic)}]
    for h in tool_h:
        t = time.perf_counter()
        P, T, mask = twisted_plate_surface(plate, h)
        t_mesh = time.perf_counter() - t
        t = time.perf_counter()
        mould = MeshedMould(P, T, mask)
        t_fit = time.perf_counter() - t
        z, _, g = mould.evaluate(x, y, gradient=True)
        n = np.column_stack([-g, np.ones(len(x))])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        gap = np.abs(z - z0) * n0[:, 2]
        ang = np.degrees(np.arccos(np.clip(np.sum(n * n0, axis=1), -1, 1)))
        tool = Offset(GraphTool(mould.table, distance_within=within), 1.125)
        rows.append({"tool": "mesh", "tool_h_mm": h, "mesh_s": t_mesh, "fit_s": t_fit,
                     "part_gap_max_mm": gap[label == PART].max(), "part_normal_max_deg": ang[label == PART].max(),
                     "platform_gap_p95_mm": np.percentile(gap[label == PLATFORM], 95),
                     "skirt_gap_p95_mm": np.percentile(gap[label == SKIRT], 95),
                     "update_ms": 1e3 * update_time(tool)})
        print(rows[-1], flush=True)
    write_csv(OUT / "tool.csv", rows)
    write_markdown(OUT / "tool.md", rows, {
        "tool": ("tool", "{}"), "tool h (mm)": ("tool_h_mm", "{:g}"), "gmsh (s)": ("mesh_s", "{:.1f}"),
        "fit + table (s)": ("fit_s", "{:.1f}"), "part: gap max (mm)": ("part_gap_max_mm", "{:.2g}"),
        "part: normal max (deg)": ("part_normal_max_deg", "{:.2g}"),
        "platform: gap p95 (mm)": ("platform_gap_p95_mm", "{:.2g}"),
        "skirt: gap p95 (mm)": ("skirt_gap_p95_mm", "{:.2g}"),
        "contact update, 40 k nodes (ms)": ("update_ms", "{:.0f}")})


def span_angle(vtu) -> dict:
    """The mean and largest formed fibre angle to the twisted plate's span over its part, from a
    formed preform's cells (``forming.fibre_angle_deg``, as ``twisted-plate-forming`` reports it)."""
    import meshio

    from fenform.forming import fibre_angle_deg
    from fenform.mould import PART, TwistedPlate

    plate, m = TwistedPlate(), meshio.read(vtu)
    c = m.points[m.cells_dict["triangle"]].mean(axis=1)
    on = plate.evaluate(c[:, 0], c[:, 1])[1] == PART
    a = fibre_angle_deg(plate, c[on], m.cell_data["fibre_direction"][0][on])
    return {"mean": float(a.mean()), "max": float(a.max())}


def bench_forming(hs, tool_h, ranks, repeats, kinds_wanted=None):
    from fenform.meshed_mould import twisted_plate_surface, write_stl_pair
    from fenform.mould import TwistedPlate

    plate = TwistedPlate()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        write_stl_pair(d, *twisted_plate_surface(plate, 1.0))
        np.savetxt(f"{d}/outline.csv", plate.preform_outline(10.0), delimiter=",", header="x_mm,y_mm", comments="")
        kinds = [("analytic", "twisted-plate-forming", [])]
        kinds += [(f"mesh {t:g} mm", "twisted-plate-forming", ["tool=mesh", f"tool_mesh_h={t}"]) for t in tool_h]
        kinds += [("STL 1 mm (forming scene)", "forming",
                   [f"mould={d}/mould.stl", f"part={d}/part.stl", f"preform_outline={d}/outline.csv"])]
        if kinds_wanted:
            kinds = [k for k in kinds if k[0].split()[0].lower() in kinds_wanted]
        for h in hs:
            for kind, scene, sets in kinds:
                walls, s = [], None
                for _ in range(repeats):
                    try:
                        s = run_scene(scene, [f"h={h}", "pictures=false", "fields=false", *sets], ranks,
                                      out=f"{d}/run")
                        # the forming scene reads and fits its mould before the run: its time counts
                        walls.append(s["wall_time_s"]["total"] + s.get("mould", {}).get("read_time_s", 0.0))
                    except RuntimeError as err:
                        print(f"{kind} at h = {h}: failed: {str(err).splitlines()[-1]}", flush=True)
                        s = None
                        break
                if s is None:
                    rows.append({"tool": kind, "h_mm": h, "ranks": ranks, "status": "failed", "wall_s": float("nan"),
                                 "steps": 0, "newton": 0, "distance_mean_mm": float("nan"),
                                 "distance_max_mm": float("nan"), "penetration_part_mm": float("nan"),
                                 "angle_mean_deg": float("nan"), "angle_max_deg": float("nan"),
                                 "coverage": float("nan")})
                    continue
                f = s["formed"]
                if scene == "forming":  # its angle is to y: the twisted plate's, to the span, from its cells
                    f["fibre_angle_deg"] = span_angle(f"{d}/run/formed_preform.vtu")
                rows.append({"tool": kind, "h_mm": h, "ranks": ranks, "status": s["status"],
                             "wall_s": statistics.median(walls), "steps": len(s["steps"]),
                             "newton": s["newton_iterations"], "distance_mean_mm": f["distance_to_part_mean_mm"],
                             "distance_max_mm": f["distance_to_part_max_mm"],
                             "penetration_part_mm": f["max_penetration_part_mm"],
                             "angle_mean_deg": f["fibre_angle_deg"]["mean"],
                             "angle_max_deg": f["fibre_angle_deg"]["max"],
                             "coverage": f["part_coverage"]})
                print(rows[-1], flush=True)
    tag = "-".join(f"{h:g}" for h in hs) + f"-n{ranks}" + ("-" + "-".join(kinds_wanted) if kinds_wanted else "")
    write_csv(OUT / f"forming-{tag}.csv", rows)
    write_markdown(OUT / f"forming-{tag}.md", rows, {
        "tool": ("tool", "{}"), "h (mm)": ("h_mm", "{:g}"), "ranks": ("ranks", "{}"),
        "wall (s)": ("wall_s", "{:.1f}"), "steps": ("steps", "{}"), "Newton": ("newton", "{}"),
        "distance mean / max (mm)": ("distance_mean_mm", "{:.4f}"),
        "max": ("distance_max_mm", "{:.4f}"), "penetration on part (mm)": ("penetration_part_mm", "{:.4f}"),
        "fibre angle mean (deg)": ("angle_mean_deg", "{:.3f}"), "angle max (deg)": ("angle_max_deg", "{:.2f}"),
        "coverage": ("coverage", "{:.4f}")})


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("tool", "forming"))
    ap.add_argument("--tool-h", type=float, nargs="+", default=[4.0, 2.0, 1.0])
    ap.add_argument("--h", type=float, nargs="+", default=[16.0, 8.0])
    ap.add_argument("--ranks", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--kinds", nargs="+", choices=("analytic", "mesh", "stl"), help="forming: only these tools")
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if a.what == "tool":
        bench_tool(a.tool_h)
    else:
        bench_forming(a.h, [t for t in a.tool_h if t <= 2.0], a.ranks, a.repeats, a.kinds)


if __name__ == "__main__":
    main()
