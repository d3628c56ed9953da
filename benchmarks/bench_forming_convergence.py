"""The formed fibre-angle field of ``twisted-plate-forming`` against mesh size and degree.

Each run (one ``--run``: a label and scene parameters) is made in a fresh process, its output
kept in ``<out>/<label>/`` (``--reuse`` takes a folder that already holds a summary instead of
running it again: the study can be assembled over several sittings, on one machine). Every
run's formed fibre field over the part is compared with the reference run's
(``forming.fibre_field_difference``: per cell, the angle between the fibres in the part's
tangent plane) and the table gives the difference's area-weighted rms (the L2 norm over the
part), 95th percentile and max, the area-weighted mean fibre angle to the span (from the formed
preform's file) and its change, the distance to the part (max and mean) and the time. Writes
``<out>.csv`` and ``<out>.md``.

The default study (P1 at 16, 8 and 4 mm, P2 at 16 and 12 mm, against P2 at 8 mm) takes about
15 minutes here; a finer reference, e.g. P2 at 4 mm on 2 ranks (about 30 minutes; a run that
fails keeps its last converged step, which is then compared: the column "reached" says so):

    .venv/bin/python benchmarks/bench_forming_convergence.py --reuse --reference p2-4:h=4,degree=2@2

``--set KEY=VALUE`` gives every run a parameter (e.g. ``--set chamber=440,400`` and another
``--out``: the same study in a wider chamber).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from common import ROOT, run_scene, write_csv, write_markdown

import numpy as np

from fenform import forming, post
from fenform.mould import PART, TwistedPlate

DEFAULT_RUNS = ["p1-16:h=16,degree=1", "p1-8:h=8,degree=1", "p1-4:h=4,degree=1",
                "p2-16:h=16,degree=2", "p2-12:h=12,degree=2", "p2-8:h=8,degree=2"]
DEFAULT_REFERENCE = "p2-8:h=8,degree=2"


def parse(spec: str) -> tuple[str, list[str], int]:
    """'label:k=v,k=v[@ranks]' -> (label, ['k=v', ...], ranks)."""
    label, _, rest = spec.partition(":")
    rest, _, ranks = rest.partition("@")
    if not label or not rest:
        raise SystemExit(f"--run {spec!r}: expected label:key=value,...[@ranks]")
    return label, [s for s in rest.split(",") if s], int(ranks or 1)


def mean_angle(plate: TwistedPlate, folder: Path) -> float:
    """The area-weighted mean of the formed fibre angle to the span over the part, from the run's
    formed_preform.vtu (its cells' fibre angle; areas of its vertex triangles)."""
    import meshio

    m = meshio.read(folder / "formed_preform.vtu")
    P, T = m.points, m.cells_dict["triangle"]
    angle = m.cell_data_dict["fibre_angle"]["triangle"]
    c = P[T].mean(axis=1)
    on = plate.evaluate(c[:, 0], c[:, 1])[1] == PART
    area = post.triangle_areas(P, T)
    return float(np.sum(area[on] * angle[on]) / area[on].sum())


def run(spec: str, out: Path, reuse: bool, common: list[str]) -> tuple[str, dict, Path]:
    label, sets, ranks = parse(spec)
    sets = [*common, *sets]
    folder = out / label
    if not (reuse and (folder / "summary.json").is_file()):
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        try:
            run_scene("twisted-plate-forming", [*sets, "pictures=false", "fields=false"], ranks=ranks, out=str(folder))
        except RuntimeError as err:  # a failed run keeps its last converged step: compared as that
            if not (folder / "formed_preform.vtu").is_file():
                raise
            print(f"{label}: the run failed; its last converged step is compared ({str(err).splitlines()[-1]})")
        (folder / "wall_s.json").write_text(json.dumps({"wall_s": time.perf_counter() - t0, "ranks": ranks}))
    s = json.loads((folder / "summary.json").read_text())
    wall = json.loads((folder / "wall_s.json").read_text()) if (folder / "wall_s.json").is_file() else {}
    s["_wall_s"], s["_ranks"] = wall.get("wall_s", float("nan")), wall.get("ranks", ranks)
    print(f"{label}: mean angle {s['formed']['fibre_angle_deg']['mean']:.4f} deg, solve {s['solve_time_s']:.1f} s",
          flush=True)
    return label, s, folder


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", action="append", help="label:key=value,...[@ranks] (repeatable)")
    ap.add_argument("--reference", default=DEFAULT_REFERENCE, help="the run the others are compared with")
    ap.add_argument("--reuse", action="store_true", help="take runs whose folder already holds a summary")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scene parameter of every run, e.g. --set chamber=440,400 (repeatable)")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench" / "forming_convergence"))
    args = ap.parse_args()
    out = Path(args.out)
    plate = TwistedPlate()
    ref_label, ref, ref_folder = run(args.reference, out, args.reuse, args.set)
    reference = forming.read_formed_preform(ref_folder)
    ref_mean = mean_angle(plate, ref_folder)
    rows = []
    specs = [s for s in (args.run or DEFAULT_RUNS) if parse(s)[0] != ref_label]
    for spec in [*specs, args.reference]:
        label, s, folder = (ref_label, ref, ref_folder) if spec == args.reference else \
            run(spec, out, args.reuse, args.set)
        d = forming.fibre_field_difference(plate, forming.read_formed_preform(folder), reference)
        f, p, angle = s["formed"], s["parameters"], mean_angle(plate, folder)
        rows.append({
            "run": label, "h_mm": p["h"], "degree": p["degree"], "ranks": s["_ranks"],
            "dofs": sum(s["dofs"].values()), "solve_s": s["solve_time_s"], "wall_s": s["_wall_s"],
            "steps": s["load_steps"], "reached_MPa": s["steps"][-1]["net_pressure_MPa"],
            "angle_mean_deg": angle, "mean_change_deg": angle - ref_mean,
            "diff_rms_deg": d["rms"], "diff_p95_deg": d["p95"], "diff_max_deg": d["max"],
            "dist_max_mm": f["distance_to_part_max_mm"], "dist_mean_mm": f["distance_to_part_mean_mm"],
        })
    out.parent.mkdir(parents=True, exist_ok=True)
    write_csv(out.with_suffix(".csv"), rows)
    table = [{**r, "diff": f"{r['diff_rms_deg']:.3f} / {r['diff_p95_deg']:.3f} / {r['diff_max_deg']:.2f}",
              "dist": f"{r['dist_max_mm']:.3f} / {r['dist_mean_mm']:.3f}"} for r in rows]
    write_markdown(out.with_suffix(".md"), table, {
        "run": ("run", "{}"), "h (mm)": ("h_mm", "{:g}"), "degree": ("degree", "{}"), "ranks": ("ranks", "{}"),
        "dofs": ("dofs", "{}"), "solve (s)": ("solve_s", "{:.0f}"), "wall (s)": ("wall_s", "{:.0f}"),
        "steps": ("steps", "{}"), "reached (MPa)": ("reached_MPa", "{:.4g}"),
        "angle mean (deg)": ("angle_mean_deg", "{:.3f}"),
        "mean - reference (deg)": ("mean_change_deg", "{:+.3f}"),
        "difference rms / p95 / max (deg)": ("diff", "{}"), "distance max / mean (mm)": ("dist", "{}"),
    })
    print(f"wrote {out.with_suffix('.md')}")


if __name__ == "__main__":
    main()
