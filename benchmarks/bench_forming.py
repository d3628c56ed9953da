"""Double-diaphragm forming (scene ``twisted-plate-forming``): speed against mesh size and ranks.

Runs the scene at its defaults (dynamic driver, tied interface) for each h and rank count in a
fresh process (no pictures, no XDMF), and writes results/bench/forming.{csv,md}: cells, dofs,
ranks, wall time of the solve, steps, Newton iterations (of the converged attempts, and all of
them), cut-backs, peak memory per rank, the
pressure reached, conformity over the part (distance of the preform to the part less the
layers below, penetration over the part and anywhere), and the formed fibre angle over the
part (mean, max |.|) with its change against the finest mesh run.

The runs take minutes each (h = 8 mm: ~15 min on one rank here), so this is not part of
``make bench``: ``make bench-forming`` (the P1 stack, ``--set degree=1``, at h = 16, 12, 8
serially and 8 on 2 ranks), or e.g. the P2 stack of the defaults:

    .venv/bin/python benchmarks/bench_forming.py --h 16 12 --ranks 2
"""

from __future__ import annotations

import argparse
from pathlib import Path

from common import ROOT, run_scene, write_csv, write_markdown


def row(h: float, ranks: int, extra: list[str]) -> dict:
    s = run_scene("twisted-plate-forming", [f"h={h}", "pictures=false", "fields=false", *extra], ranks=ranks)
    f = s["formed"]
    a = f["fibre_angle_deg"]
    return {
        "h_mm": h, "degree": s["parameters"]["degree"], "ranks": ranks, "cells": s["cells"],
        "dofs": sum(s["dofs"].values()),
        "solve_s": s["solve_time_s"], "steps": s["load_steps"], "newton": s["newton_iterations"],
        "newton_all": s.get("newton_iterations_all"), "cutbacks": s["cutbacks"],
        "peak_MB": s["peak_memory_MB_per_rank"],
        "pressure_MPa": s["steps"][-1]["net_pressure_MPa"], "dist_max_mm": f["distance_to_part_max_mm"],
        "dist_mean_mm": f["distance_to_part_mean_mm"], "pen_part_mm": f["max_penetration_part_mm"],
        "pen_max_mm": f["max_penetration_mm"], "angle_mean_deg": a["mean"],
        "angle_absmax_deg": max(abs(a["min"]), abs(a["max"])),
        "self_contact_nodes": f.get("self_contact", {}).get("nodes", 0),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, nargs="+", default=[16.0, 12.0, 8.0])
    ap.add_argument("--ranks", type=int, nargs="+", default=[1])
    ap.add_argument("--set", action="append", default=[], help="extra scene parameters, key=value")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench" / "forming"))
    args = ap.parse_args()
    rows = []
    for ranks in args.ranks:
        for h in args.h:
            r = row(h, ranks, args.set)
            rows.append(r)
            print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()), flush=True)
    finest = min(rows, key=lambda r: (r["h_mm"], -r["ranks"]))
    for r in rows:
        r["angle_mean_change_deg"] = r["angle_mean_deg"] - finest["angle_mean_deg"]
    table = [{**r, "dist": f"{r['dist_max_mm']:.3f} / {r['dist_mean_mm']:.3f}",
              "pen": f"{r['pen_part_mm']:.3f} / {r['pen_max_mm']:.3f}"} for r in rows]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_csv(out.with_suffix(".csv"), rows)
    write_markdown(out.with_suffix(".md"), table, {
        "h (mm)": ("h_mm", "{:g}"), "degree": ("degree", "{}"), "ranks": ("ranks", "{}"), "dofs": ("dofs", "{}"),
        "solve (s)": ("solve_s", "{:.0f}"), "steps": ("steps", "{}"), "Newton its": ("newton", "{}"),
        "all attempts": ("newton_all", "{}"),
        "cut-backs": ("cutbacks", "{}"), "peak MB/rank": ("peak_MB", "{:.0f}"),
        "reached (MPa)": ("pressure_MPa", "{:.4g}"), "distance max / mean (mm)": ("dist", "{}"),
        "penetration part / anywhere (mm)": ("pen", "{}"),
        "fibre angle mean (deg)": ("angle_mean_deg", "{:.2f}"),
        "max abs (deg)": ("angle_absmax_deg", "{:.1f}"),
        "self-contact nodes": ("self_contact_nodes", "{}"),
        "mean - finest (deg)": ("angle_mean_change_deg", "{:+.2f}"),
    })
    print(f"wrote {out.with_suffix('.md')}")


if __name__ == "__main__":
    main()
