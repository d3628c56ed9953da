"""Quasi-static against dynamic solves of the membrane pressed onto a sphere: `python benchmarks/bench_dynamics.py`.

The membrane pressed onto a sphere of tests/test_contact.py (flat Ogden membrane pushed onto a
rigid sphere by pressure, penalty k = 10 N/mm^3) solved three ways, each REPEATS times in a fresh
process (after a warm-up run that fills the form-compilation cache):

* ``quasi-static``: the LoadStepper (p = P t^3, Hencky cap start);
* ``gen-alpha``: generalized-alpha, rho_inf = 0.7, smooth pressure ramp 0.1 s and hold
  0.1 s, Rayleigh mass damping 300 1/s, dt = 2 ms (100 steps);
* ``explicit``: central differences, dt = 0.3 x the estimated stable step (set by the
  penalty), mass scaled by 100, ramp 0.4 s, hold 0.6 s, damping 80 1/s.

The set-ups are those of tests/test_slow_dynamic_loading.py (class SpherePress). Errors of the
apex (centre) deflection and the contact radius are against the quasi-static answer on the
finest mesh (``--h-ref``, default 2 mm). Writes results/bench/dynamics.csv and dynamics.md.
Usage: python benchmarks/bench_dynamics.py [--repeats N] [--h 8,4] [--h-ref 2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, write_csv, write_markdown  # noqa: E402

METHODS = ("quasi-static", "gen-alpha", "explicit")


def worker(method: str, h: float):
    """One run in this process; prints a JSON line."""
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "tests"))
    import logging

    logging.disable(logging.INFO)
    from test_slow_dynamic_loading import SpherePress

    t0 = time.perf_counter()
    case = SpherePress(h)
    setup = time.perf_counter() - t0
    if method == "quasi-static":
        r = case.quasi_static()
    elif method == "gen-alpha":
        r = case.generalized_alpha()
    elif method == "explicit":
        r = case.explicit()
    else:
        raise ValueError(method)
    out = {k: v for k, v in r.items() if isinstance(v, (int, float))}
    out.update(method=method, h=h, dofs=case.dofs, setup=setup, total=time.perf_counter() - t0)
    print("RESULT " + json.dumps(out), flush=True)


def run_fresh(method: str, h: float) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, __file__, "--one", method, str(h)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")]
    if res.returncode != 0 or not lines:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stdout[-2000:]}\n{res.stderr[-4000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--h", default="8,4")
    ap.add_argument("--h-ref", type=float, default=2.0)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--out", default=str(ROOT / "results" / "bench"))
    ap.add_argument("--one", nargs=2, metavar=("METHOD", "H"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        worker(args.one[0], float(args.one[1]))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    hs = [float(x) for x in args.h.split(",")]
    methods = args.methods.split(",")
    for m in methods:
        run_fresh(m, hs[0])  # warm the JIT cache
    ref = run_fresh("quasi-static", args.h_ref)
    print(f"reference (quasi-static, h = {args.h_ref:g} mm): apex {ref['apex_deflection']:.6g} mm, "
          f"contact radius {ref['contact_radius']:.6g} mm", flush=True)
    rows = []
    for h in hs:
        for m in methods:
            runs = [run_fresh(m, h) for _ in range(args.repeats)]
            s = runs[0]
            row = {
                "method": m, "h_mm": h, "dofs": s["dofs"], "runs": len(runs),
                "wall_s": statistics.median(r["wall"] for r in runs),
                "total_s": statistics.median(r["total"] for r in runs),
                "steps": s["steps"], "newton_its": s["newton"], "cutbacks": s["cutbacks"],
                "apex_mm": s["apex_deflection"], "contact_radius_mm": s["contact_radius"],
                "footprint_radius_mm": s["footprint_radius"], "max_penetration_mm": s["max_penetration"],
            }
            row["apex_err_pct"] = 100 * abs(row["apex_mm"] - ref["apex_deflection"]) / ref["apex_deflection"]
            row["radius_err_pct"] = 100 * abs(row["contact_radius_mm"] - ref["contact_radius"]) / ref["contact_radius"]
            rows.append(row)
            print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    write_csv(out / "dynamics.csv", rows)
    write_markdown(out / "dynamics.md", rows, {
        "method": ("method", "{}"), "h (mm)": ("h_mm", "{:g}"), "dofs": ("dofs", "{}"),
        "solve (s)": ("wall_s", "{:.2f}"), "total (s)": ("total_s", "{:.2f}"), "steps": ("steps", "{}"),
        "Newton its": ("newton_its", "{}"), "cut-backs": ("cutbacks", "{}"), "apex (mm)": ("apex_mm", "{:.5f}"),
        "apex error": ("apex_err_pct", "{:.3f} %"), "contact radius (mm)": ("contact_radius_mm", "{:.4f}"),
        "radius error": ("radius_err_pct", "{:.3f} %")})
    with open(out / "dynamics.md", "a") as f:
        f.write(f"\nReference: quasi-static at h = {args.h_ref:g} mm ({ref['dofs']} dofs): apex deflection "
                f"{ref['apex_deflection']:.6g} mm, contact radius {ref['contact_radius']:.6g} mm. "
                f"Medians of {args.repeats} runs in fresh processes, JIT cache warm, 1 rank.\n")
    print(f"wrote {out / 'dynamics.csv'}, {out / 'dynamics.md'}")


if __name__ == "__main__":
    main()
