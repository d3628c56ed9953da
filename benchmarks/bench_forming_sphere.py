"""The forming stages on an axisymmetric stack pressed onto a sphere: error against time.

The tied double-diaphragm stack with an isotropic preform disc, in a disc chamber, pressed onto a
sphere (tests/test_forming_sphere_reference.py: ``press``, ``errors``) at P1 and P2 over a range of
h, against the layered axisymmetric reference (``reference.sphere_contact_solution``). For each mesh
the median solve time of ``--repeat`` runs (the sum of the converged steps' wall times; the forms are
compiled by the first run), the dofs and the errors: the largest |rho - rho_ref| and |z - z_ref|
over four rays at twelve reference radii, and the contact force's relative error.

    python benchmarks/bench_forming_sphere.py [--repeat 3] [--runs 1:16,1:8,1:4,1:2,2:16,2:8,2:4] [--E 10]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    sys.path.insert(0, str(ROOT / "tests"))
    sys.path.insert(0, str(ROOT))
    from test_forming_sphere_reference import GAP, H, LAYER, OFFSET, P, R, RS, errors, press

    from fenform import reference as ref

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--runs", default="1:16,1:8,1:4,1:2,2:16,2:8,2:4", help="degree:h, comma-separated")
    ap.add_argument("--E", type=float, default=LAYER.E, help="the preform's Young's modulus (MPa)")
    args = ap.parse_args(argv)
    layer = ref.IsotropicLayer(LAYER.radius, LAYER.thickness, args.E, LAYER.nu)
    runs = [(int(d), float(h)) for d, h in (r.split(":") for r in args.runs.split(","))]
    sol = ref.sphere_contact_solution(P, R, H, RS + OFFSET, GAP, layer=layer, n_points=401)
    print(f"reference: contact radius {sol.contact_radius:.4f} mm, contact force {sol.contact_force:.4f} N, "
          f"preform edge at r0 = {layer.radius} mm (E = {layer.E} MPa), least hoop tension "
          f"{sol.t2.min():.4f} N/mm, deepest point {sol.max_deflection:.4f} mm")
    print("| stack | dofs | steps | solve (s), median | rho error (mm) | z error (mm) | force error |")
    print("|---|---|---|---|---|---|---|")
    for degree, h in runs:
        times = []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                stack, contacts, steps, dofs = press(h, degree, tmp, modulus=args.E)
                times.append(sum(s["wall_time_s"] for s in steps))
                e = errors(stack, contacts, sol)
        print(f"| P{degree}, {h:g} mm | {dofs} | {len(steps)} | {statistics.median(times):.2f} | {e['rho']:.4f} | "
              f"{e['z']:.4f} | {e['force']:.2e} |", flush=True)


if __name__ == "__main__":
    main()
