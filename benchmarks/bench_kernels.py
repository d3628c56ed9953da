"""The forming scene's heaviest kernels compiled with dolfinx's default C flags and with fenform's.

On a flat square sheet of the forming scene's size at h = 4 mm (18 818 P1 triangles, 28 812
dofs), stretched and bent so that no term vanishes, the tangent matrix and the residual of the
diaphragms' two-term Ogden membrane and of the preform's fibre membrane are assembled with the
kernels compiled with ``-O2`` (dolfinx's default) and with ``compat.JIT_COMPILE_ARGS``: the
median of REPEATS assemblies each (``A.zeroEntries`` + ``assemble_matrix`` + ``A.assemble``),
the two builds in turn so that the machine's drift falls on both alike, and the largest
difference of the two matrices relative to the largest entry (the same arithmetic, reordered:
round-off). Writes

    results/bench/kernels.csv

Usage: python benchmarks/bench_kernels.py [--n 97] [--repeats 7]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dolfinx  # noqa: E402
import dolfinx.fem.petsc  # noqa: E402
import ufl  # noqa: E402

from benchmarks.common import write_csv  # noqa: E402
from fenform import compat  # noqa: E402
from fenform.kinematics import Sheet  # noqa: E402
from fenform.materials import FibreMembrane, Ogden  # noqa: E402

FLAGS = {"-O2 (dolfinx default)": ["-O2"], "fenform": list(compat.JIT_COMPILE_ARGS)}


def _timed(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=97, help="cells per side / 2 of the 400 mm square")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "results" / "bench"))
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    mesh = dolfinx.mesh.create_rectangle(comm, [[0.0, 0.0], [400.0, 400.0]], [args.n, args.n])
    cells = mesh.topology.index_map(2).size_global
    sheet = Sheet(mesh, degree=1, fibre=math.pi / 2)
    sheet.u.interpolate(lambda x: np.vstack([0.05 * x[0] + 0.01 * x[1], 0.03 * x[1], 2e-4 * x[0] * x[1]]))
    # the scene's defaults (twisted_plate_forming): both diaphragms tied, 1 mm each; the UD preform
    diaphragms = Ogden(mu=(0.150904, 0.000813392), alpha=(3.0918, 0.81451), thickness=2.0)
    preform = FibreMembrane(E1=149.0, E2=10.0, G12=5.0, nu12=0.0, thickness=0.3, compression_factor=1.0)
    v, du = ufl.TestFunction(sheet.V), ufl.TrialFunction(sheet.V)
    rows = []
    for name, W in (("Ogden membrane", diaphragms.energy(sheet)), ("fibre membrane", preform.energy(sheet))):
        R = ufl.derivative(W * sheet.dx, sheet.u, v)
        J = ufl.derivative(R, sheet.u, du)
        cases = []
        for label, flags in FLAGS.items():
            opts = {"cffi_extra_compile_args": flags}
            t0 = time.perf_counter()
            Jf, Rf = compat.form(J, opts), compat.form(R, opts)
            compile_s = time.perf_counter() - t0
            A = dolfinx.fem.petsc.assemble_matrix(Jf)
            A.assemble()
            b = dolfinx.fem.petsc.assemble_vector(Rf)

            def tangent(A=A, Jf=Jf):
                A.zeroEntries()
                dolfinx.fem.petsc.assemble_matrix(A, Jf)
                A.assemble()

            def residual(b=b, Rf=Rf):
                with b.localForm() as loc:
                    loc.set(0.0)
                dolfinx.fem.petsc.assemble_vector(b, Rf)

            cases.append((flags, compile_s, A, tangent, residual, [], []))
        # the flags alternate, one assembly each in turn: the machine's drift falls on both alike
        for _ in range(args.repeats):
            for _, _, _, tangent, residual, t_J, t_R in cases:
                t_J.append(_timed(tangent, 1))
                t_R.append(_timed(residual, 1))
        (_, _, A0, *_), (_, _, A1, *_) = cases
        D = A1.copy()
        D.axpy(-1.0, A0)
        difference = D.norm(3) / A0.norm(3)  # PETSc NORM_INFINITY: the largest row sum
        for flags, compile_s, A, _, _, t_J, t_R in cases:
            rows.append({"form": name, "flags": " ".join(flags), "cells": cells, "ranks": comm.size,
                         "compile_or_cache_s": compile_s,
                         "tangent_s": comm.allreduce(statistics.median(t_J), op=MPI.MAX),
                         "residual_s": comm.allreduce(statistics.median(t_R), op=MPI.MAX),
                         "tangent_difference_rel": difference})
            A.destroy()
        D.destroy()
    if comm.rank == 0:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(out / "kernels.csv", rows)
        for r in rows:
            print(f"{r['form']:15s} {r['flags']:18s} tangent {r['tangent_s']:.4f} s, residual {r['residual_s']:.4f} s, "
                  f"difference {r['tangent_difference_rel']:.1e} (compile or cache {r['compile_or_cache_s']:.1f} s)")


if __name__ == "__main__":
    main()
