"""Speed against error for the capstan: regularised Coulomb friction.

A UD strip (FibreMembrane, no bending) over a rigid cylinder (R = 20 mm) by theta = pi/2,
mu = 0.3, held at one end by a dead load T1 and pulled 2 mm at the other into gross sliding
(``run_capstan`` of tests/test_friction.py). For each element size h the run is repeated
REPEATS times in a fresh process (after one warm-up run that fills the JIT cache) and the
medians are written to

    results/bench/capstan.csv, capstan.md

Wall time = mesh + set-up + pretension + pull with the JIT cache warm; "pull (s)" is the pull
alone; the error is T2/T1 at the last step against exp(mu theta). Usage:
python benchmarks/bench_capstan.py [--repeats N] [--h 4,2,1,0.5] [--slip-length 0.05]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, write_csv, write_markdown  # noqa: E402


def worker(h: float, slip_length: float):
    sys.path.insert(0, str(ROOT / "tests"))
    sys.path.insert(0, str(ROOT))
    import logging

    logging.disable(logging.INFO)
    from test_friction import run_capstan

    r = run_capstan(h=h, slip_length=slip_length)
    r.pop("history")
    print("RESULT " + json.dumps(r))


def run_once(h: float, slip_length: float) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, __file__, "--worker", str(h), str(slip_length)],
                         capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"capstan run h={h} failed:\n{res.stderr[-3000:]}")
    line = [x for x in res.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--h", default="4,2,1,0.5")
    ap.add_argument("--slip-length", type=float, default=0.05)
    ap.add_argument("--out", default=str(ROOT / "results" / "bench"))
    ap.add_argument("--worker", nargs=2, type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(*args.worker)
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    hs = [float(x) for x in args.h.split(",")]
    run_once(hs[0], args.slip_length)  # warm the JIT cache
    rows = []
    for h in hs:
        runs = [run_once(h, args.slip_length) for _ in range(args.repeats)]
        s = runs[0]
        row = {
            "h_mm": h, "slip_length_mm": args.slip_length, "dofs": s["dofs"], "runs": len(runs),
            "wall_s": statistics.median(r["wall_time"] for r in runs),
            "pull_s": statistics.median(r["solve_time"] for r in runs),
            "steps": s["steps"], "newton_its": s["newton"], "cutbacks": s["cutbacks"],
            "ratio": s["ratio"], "exact": s["exact"], "err_rel": s["err"],
        }
        row["err_pct"] = 100 * row["err_rel"]
        rows.append(row)
        print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    write_csv(out / "capstan.csv", rows)
    write_markdown(out / "capstan.md", rows, {
        "h (mm)": ("h_mm", "{:g}"), "dofs": ("dofs", "{}"), "wall (s)": ("wall_s", "{:.2f}"),
        "pull (s)": ("pull_s", "{:.2f}"), "steps": ("steps", "{}"), "Newton its": ("newton_its", "{}"),
        "cut-backs": ("cutbacks", "{}"), "T2/T1": ("ratio", "{:.5f}"), "error vs e^(mu theta)": ("err_pct", "{:+.4f} %")})
    print(f"wrote {out / 'capstan.csv'}, {out / 'capstan.md'}")


if __name__ == "__main__":
    main()
