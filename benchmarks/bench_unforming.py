"""Un-forming (scene ``twisted-plate-unforming``): speed and agreement of its methods.

For each forming element size (the forming scene at its defaults, run once per size and kept in
``results/bench/unforming/forming-h<H>``, on ``--forming-ranks``), runs the un-forming by each
method on each rank count in a fresh process, ``--repeats`` times (medians of the times), and
writes results/bench/unforming.{csv,md}: method, forming h, ranks, the designed preform's dofs,
the un-forming's steps and Newton iterations (``dirichlet``), the method's own time and the
scene's, the history read, the fibre-length change (the strips' flat over designed length and
the cells' fibre strain p5-p95 on the part), the slip on the part, and the distance of the flat
mid-chord trajectory from the pull-back's and from the kinematic un-drape's (after a rigid fit).

    .venv/bin/python benchmarks/bench_unforming.py --forming-h 16 8 4 --forming-ranks 2 --ranks 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from common import ROOT, run_scene, write_csv, write_markdown


def forming_run(h: float, ranks: int, folder: Path) -> Path:
    """The forming at h (its defaults, no pictures or fields), made once into ``folder``."""
    summary = folder / "summary.json"
    if summary.exists() and json.loads(summary.read_text()).get("status") == "completed":
        return folder
    cmd = [sys.executable, "-m", "fenform", "-q", "run", "twisted-plate-forming", "--set", f"h={h}",
           "--set", "pictures=false", "--set", "fields=false", "--out", str(folder)]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), *cmd]
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "OMP_NUM_THREADS": "1"}
    subprocess.run(cmd, check=True, env=env, capture_output=True)
    return folder


def row(method: str, h: float, folder: Path, ranks: int, repeats: int) -> dict:
    runs = [run_scene("twisted-plate-unforming", [f"forming={folder}", f"method={method}", "pictures=false"],
                      ranks=ranks) for _ in range(repeats)]
    s = runs[-1]
    med = lambda key: statistics.median(r["wall_time_s"][key] for r in runs)  # noqa: E731
    f, d = s["flat"], s.get("dirichlet", {})
    traj = s["dirichlet_vs_pullback"]["trajectory_distance_max_mm"] if method == "dirichlet" else 0.0
    return {
        "method": method, "forming_h_mm": h, "ranks": ranks, "dofs": s["design"]["dofs"],
        "frames": s["history"]["frames"], "steps": d.get("steps", 0), "newton": d.get("newton_iterations", 0),
        "method_s": med(method), "scene_s": med("total"), "history_s": med("history"),
        "strip_ratio": f"{f['strip_length_ratio']['min']:.3f}-{f['strip_length_ratio']['max']:.3f}",
        "strain_p5_p95": f"{f['fibre_strain']['p5_on_part']:.4f} / {f['fibre_strain']['p95_on_part']:.4f}",
        "slip_part_max_mm": f.get("slip_mm", {}).get("max_on_part", 0.0),
        "to_pullback_mm": traj, "to_kinematic_mm": s["kinematic_undrape"]["trajectory_distance_max_mm"],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--forming-h", type=float, nargs="+", default=[16.0, 8.0])
    ap.add_argument("--forming-ranks", type=int, default=1)
    ap.add_argument("--ranks", type=int, nargs="+", default=[1])
    ap.add_argument("--methods", nargs="+", default=["pullback", "dirichlet"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "results" / "bench" / "unforming"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for h in args.forming_h:
        folder = forming_run(h, args.forming_ranks, out / f"forming-h{h:g}")
        for ranks in args.ranks:
            for method in args.methods:
                r = row(method, h, folder, ranks, args.repeats)
                rows.append(r)
                print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()),
                      flush=True)
    write_csv(out.with_suffix(".csv"), rows)
    write_markdown(out.with_suffix(".md"), rows, {
        "method": ("method", "{}"), "forming h (mm)": ("forming_h_mm", "{:g}"), "ranks": ("ranks", "{}"),
        "dofs": ("dofs", "{}"), "frames": ("frames", "{}"), "steps": ("steps", "{}"),
        "Newton": ("newton", "{}"), "method (s)": ("method_s", "{:.2f}"), "scene (s)": ("scene_s", "{:.2f}"),
        "history read (s)": ("history_s", "{:.3f}"), "strip flat/3D": ("strip_ratio", "{}"),
        "fibre strain p5 / p95": ("strain_p5_p95", "{}"), "slip on part (mm)": ("slip_part_max_mm", "{:.3f}"),
        "to pull-back (mm)": ("to_pullback_mm", "{:.4f}"), "to kinematic (mm)": ("to_kinematic_mm", "{:.2f}"),
    })


if __name__ == "__main__":
    main()
