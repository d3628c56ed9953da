"""Plain load stepping against the quasi-static driver on the membrane pressed onto a sphere, stiff penalties.

The membrane pressed onto a sphere (tests/test_quasistatic.py, `sphere_press`): a flat Ogden
membrane clamped 1 mm above a rigid sphere, pushed onto it by a pressure ramped to 4 kPa, penalty
contact with stiffness k = 10, 100, 1000, 10000 N/mm^3 from the start, at h = 8 and 4 mm. Drivers:

    plain        LoadStepper (secant predictor, adaptive steps, cut-back), Newton + bt line search
    quasistatic  QuasiStatic (the same stepping + fading pseudo-transient regularisation)
    continuation reference only: LoadStepper at k = 10, then k raised at the final pressure (10x at a time)

Each configuration runs REPEATS times in a fresh process (after one warm-up run that fills the
form-compilation cache); a configuration that fails is run once (failures are deterministic) and
reported with the load level it reached. Wall time = mesh + set-up + solve (JIT cache warm).
The apex error is against the continuation answer at the finest mesh (h = 4 mm) and the same k.
Writes results/bench/quasistatic.csv and quasistatic.md.
Usage: python benchmarks/bench_quasistatic.py [--repeats N] [--h 8,4] [--k 10,100,1000,10000]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, write_csv, write_markdown  # noqa: E402

DT_MIN = 1e-3  # both drivers: give up after ~10 halvings of the first step


def one(h: float, k: float, driver: str) -> dict:
    """Run one configuration in this process; a JSON-able dict."""
    sys.path.insert(0, str(ROOT / "tests"))
    sys.path.insert(0, str(ROOT))
    import time

    from test_quasistatic import K_DEFAULT, sphere_press

    from fenform.solvers import SolverError

    t0 = time.perf_counter()
    try:
        if driver == "continuation":
            ks, kk = [], K_DEFAULT
            while kk < k:
                kk *= 10.0
                ks.append(kk)
            r = sphere_press(h, k=K_DEFAULT, driver="loadstepper", raise_k=ks, dt_min=DT_MIN)
        else:
            r = sphere_press(h, k=k, driver="loadstepper" if driver == "plain" else "quasistatic", dt_min=DT_MIN)
    except SolverError as err:
        return {"ok": False, "wall_s": time.perf_counter() - t0, "error": str(err)}
    return {"ok": True, "wall_s": r["wall_time"], "solve_s": r["solve_time"], "dofs": r["dofs"], "steps": r["steps"],
            "newton": r["newton"], "cutbacks": r["cutbacks"], "penetration_mm": r["max_penetration"],
            "apex_mm": r["apex"], "residual": r["residual"], "load_norm": r["load_norm"]}


def run_fresh(h: float, k: float, driver: str) -> dict:
    cmd = [sys.executable, __file__, "--one", f"{h},{k},{driver}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--h", default="8,4")
    ap.add_argument("--k", default="10,100,1000,10000")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(ROOT / "results" / "bench"))
    args = ap.parse_args()
    if args.one:
        h, k, driver = args.one.split(",")
        print(json.dumps(one(float(h), float(k), driver)))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    hs = [float(x) for x in args.h.split(",")]
    ks = [float(x) for x in args.k.split(",")]
    run_fresh(hs[0], ks[0], "quasistatic")  # warm the JIT cache
    run_fresh(hs[0], ks[0], "plain")
    h_fine = min(hs)
    refs = {k: run_fresh(h_fine, k, "continuation") for k in ks}
    rows = []
    for h in hs:
        for k in ks:
            for driver in ("plain", "quasistatic"):
                first = run_fresh(h, k, driver)
                runs = [first] + ([run_fresh(h, k, driver) for _ in range(args.repeats - 1)] if first["ok"] else [])
                ref = refs[k]
                row = {"h_mm": h, "k": k, "driver": driver, "runs": len(runs), "ok": first["ok"],
                       "wall_s": statistics.median(r["wall_s"] for r in runs)}
                if first["ok"]:
                    row.update({"dofs": first["dofs"], "solve_s": statistics.median(r["solve_s"] for r in runs),
                                "steps": first["steps"], "newton": first["newton"], "cutbacks": first["cutbacks"],
                                "penetration_mm": first["penetration_mm"], "apex_mm": first["apex_mm"],
                                "apex_err_mm": abs(first["apex_mm"] - ref["apex_mm"]) if ref["ok"] else float("nan"),
                                "residual_rel": first["residual"] / first["load_norm"], "note": ""})
                else:
                    reached = first["error"].split("last converged: ")[1].split(",")[0] \
                        if "last converged: " in first["error"] else "?"
                    row.update({"dofs": "", "solve_s": float("nan"), "steps": "", "newton": "", "cutbacks": "",
                                "penetration_mm": float("nan"), "apex_mm": float("nan"), "apex_err_mm": float("nan"),
                                "residual_rel": float("nan"), "note": f"failed; last converged {reached}"})
                rows.append(row)
                print(", ".join(f"{a}={b:.4g}" if isinstance(b, float) else f"{a}={b}" for a, b in row.items()),
                      flush=True)
    write_csv(out / "quasistatic.csv", rows)

    def fmt(spec):
        def f(x):
            return "–" if x == "" or (isinstance(x, float) and math.isnan(x)) else spec.format(x)
        return f

    class Col:
        def __init__(self, spec):
            self.f = fmt(spec)

        def format(self, x):
            return self.f(x)

    write_markdown(out / "quasistatic.md", rows, {
        "h (mm)": ("h_mm", "{:g}"), "k (N/mm³)": ("k", "{:g}"), "driver": ("driver", "{}"),
        "wall (s)": ("wall_s", "{:.2f}"), "solve (s)": ("solve_s", Col("{:.2f}")), "steps": ("steps", Col("{}")),
        "Newton its": ("newton", Col("{}")), "cut-backs": ("cutbacks", Col("{}")),
        "penetration (mm)": ("penetration_mm", Col("{:.3g}")), "apex error (mm)": ("apex_err_mm", Col("{:.2e}")),
        "residual / load": ("residual_rel", Col("{:.1e}")), "note": ("note", "{}")})
    with open(out / "quasistatic.md", "a") as f:
        f.write(f"\nReference apex (continuation at h = {h_fine:g} mm): " + ", ".join(
            f"k = {k:g}: {refs[k]['apex_mm']:.6f} mm" if refs[k]["ok"] else f"k = {k:g}: failed" for k in ks) + "\n")
    print(f"wrote {out / 'quasistatic.csv'}, {out / 'quasistatic.md'}")


if __name__ == "__main__":
    main()
