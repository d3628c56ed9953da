"""Accuracy against time of the designed fibre field on the twisted plate: `make bench`.

The design's fibres (``fibres.design_preform`` at h = 8, 4, 2 mm, by the heat method and by the
shot geodesic parallels) against a reference: the parallels shot finer (step 0.125 mm against
0.5, geodesics 0.5 mm apart against 1; tests/test_fibres.py checks the shooting on a sphere). The
angle between the fibres in the part's tangent plane, area-weighted over the part:

* at the design cells' centroids: the cell fibres, a = n x grad d of the P2 distance;
* anywhere on the part (a random point in every cell): what ``forming.fibre_deviation`` reads
  (``DesignedPreform.fibre_field``: the cell under the point for the heat method, the parallels
  themselves for the geodesic one).

Each size and method REPEATS times in this process after a warm-up; the median design time.
Writes results/bench/design_field.csv and design_field.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, write_csv, write_markdown  # noqa: E402

from fenform import compat, fibres, forming, post  # noqa: E402
from fenform.mould import TwistedPlate  # noqa: E402


def errors(plate, design, reference, rng):
    """(at the centroids, at a random point of each cell): the angles (deg) over the part and the
    cells' areas."""
    mesh = design.mesh
    n = mesh.topology.index_map(2).size_local
    x, g = mesh.geometry.x, compat.geometry_dofmap(mesh)[:n, :3]
    a = design.cell_fibres().x.array.reshape(-1, 3)[:n]
    c = x[g].mean(axis=1)
    e, s, _ = plate.inverse(c[:, 0], c[:, 1])
    on = (e >= 0) & (e <= 1) & (np.abs(s) <= plate.chord(e) / 2)
    area = post.triangle_areas(x, g)[on]
    nrm = plate.normal(e[on], s[on])
    centroid = forming.tangent_angle_deg(a[on], reference.fibre(c[on]), nrm)
    q = np.einsum("nj,njk->nk", rng.dirichlet((1, 1, 1), size=int(on.sum())), x[g[on]])
    eq, sq = reference.foot(q)
    anywhere = forming.tangent_angle_deg(design.fibre_field()(q), reference.fibre(q), plate.normal(eq, sq))
    return centroid, anywhere, area


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--h", default="8,4,2")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plate = TwistedPlate()
    reference = fibres.GeodesicParallels(plate, (-0.2, 1.2), reach=130.0, step=0.125, spacing=0.5)
    fibres.design_preform(plate, h=8.0)  # warm the JIT cache
    rows = []
    for h in (float(v) for v in args.h.split(",")):
        for method in ("heat", "geodesic"):
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                design = fibres.design_preform(plate, h=h, width=4.0, extend=25.0, method=method)
                times.append(time.perf_counter() - t0)
            centroid, anywhere, w = errors(plate, design, reference, np.random.default_rng(0))
            c, a = post.weighted_stats(centroid, w), post.weighted_stats(anywhere, w)
            row = {"h_mm": h, "method": method, "design_s": statistics.median(times),
                   "centroid_mean": c["mean"], "centroid_p95": c["p95"], "centroid_max": c["max"],
                   "anywhere_mean": a["mean"], "anywhere_p95": a["p95"], "anywhere_max": a["max"]}
            rows.append(row)
            print(row, flush=True)
    write_csv(out / "design_field.csv", rows)
    write_markdown(out / "design_field.md", rows, {
        "h (mm)": ("h_mm", "{:g}"), "method": ("method", "{}"), "design (s)": ("design_s", "{:.2f}"),
        "centroids: mean (deg)": ("centroid_mean", "{:.4f}"), "centroids: p95": ("centroid_p95", "{:.4f}"),
        "centroids: max": ("centroid_max", "{:.4f}"), "anywhere: mean (deg)": ("anywhere_mean", "{:.4f}"),
        "anywhere: p95": ("anywhere_p95", "{:.4f}"), "anywhere: max": ("anywhere_max", "{:.4f}")})
    print(f"wrote {out / 'design_field.csv'}, {out / 'design_field.md'}")


if __name__ == "__main__":
    main()
