"""The forming scene's heaviest kernels compiled with dolfinx's default C flags and with fenform's.

On a flat 400 mm square sheet, about the forming scene's at h = 4 mm (97 x 97 squares, 18 818
P1 triangles, 28 812 dofs), stretched and bent so that no term vanishes, the tangent matrix
and the residual of the diaphragms' two-term Ogden membrane and of the preform's fibre
membrane are assembled with the kernels compiled with dolfinx's default flags (``-O2 -g0``) and
with ``compat.JIT_COMPILE_ARGS``. Each time is the median over ``--repeats`` assemblies
(``A.zeroEntries`` + ``assemble_matrix`` + ``A.assemble``; in parallel the slowest rank's),
the two builds in turn so that the machine's drift falls on both alike. The difference of the
two matrices is measured in the infinity norm (the largest absolute row sum) relative to the
first's: the same arithmetic, reordered, so round-off. Writes

    results/bench/kernels.csv

Usage: python benchmarks/bench_kernels.py [--n 97] [--repeats 15]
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
from petsc4py import PETSc

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dolfinx  # noqa: E402
import dolfinx.fem.petsc  # noqa: E402
import ufl  # noqa: E402

from common import write_csv  # noqa: E402
from fenform import compat  # noqa: E402
from fenform.config import resolve  # noqa: E402
from fenform.kinematics import Sheet  # noqa: E402
from fenform.materials import FibreMembrane, Ogden  # noqa: E402
from fenform.scenes.twisted_plate_forming import TwistedPlateForming  # noqa: E402

#: dolfinx's default flags, and fenform's
FLAGS = (["-O2", "-g0"], list(compat.JIT_COMPILE_ARGS))


def _timed(fn, comm) -> float:
    """One call's wall time, that of the slowest rank (started together)."""
    comm.Barrier()
    t0 = time.perf_counter()
    fn()
    return comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=97, help="squares per side of the 400 mm sheet (two triangles each)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", default=str(ROOT / "results" / "bench"))
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    mesh = dolfinx.mesh.create_rectangle(comm, [[0.0, 0.0], [400.0, 400.0]], [args.n, args.n])
    cells = mesh.topology.index_map(2).size_global
    sheet = Sheet(mesh, degree=1, fibre=math.pi / 2)
    sheet.u.interpolate(lambda x: np.vstack([0.05 * x[0] + 0.01 * x[1], 0.03 * x[1], 2e-4 * x[0] * x[1]]))
    # the scene's defaults: both diaphragms tied (twice one's thickness), the UD preform
    d = resolve(TwistedPlateForming.params)
    diaphragms = Ogden(mu=d["mu"], alpha=d["alpha"], thickness=2 * d["diaphragm_thickness"])
    preform = FibreMembrane(E1=d["E1"], E2=d["E2"], G12=d["G12"], nu12=d["nu12"], thickness=d["preform_thickness"],
                            compression_factor=d["compression_factor"])
    v, du = ufl.TestFunction(sheet.V), ufl.TrialFunction(sheet.V)
    rows = []
    for name, W in (("Ogden membrane", diaphragms.energy(sheet)), ("fibre membrane", preform.energy(sheet))):
        R = ufl.derivative(W * sheet.dx, sheet.u, v)
        J = ufl.derivative(R, sheet.u, du)
        cases = []
        for flags in FLAGS:
            opts = {"cffi_extra_compile_args": flags}
            t0 = time.perf_counter()
            Jf, Rf = compat.form(J, opts), compat.form(R, opts)
            compile_s = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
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

            cases.append((flags, compile_s, A, b, tangent, residual, [], []))
        # the flags alternate, one assembly each in turn: the machine's drift falls on both alike
        for _ in range(args.repeats):
            for *_, tangent, residual, t_J, t_R in cases:
                t_J.append(_timed(tangent, comm))
                t_R.append(_timed(residual, comm))
        A0, A1 = cases[0][2], cases[1][2]
        D = A1.copy()
        D.axpy(-1.0, A0, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        inf = PETSc.NormType.INFINITY
        difference = D.norm(inf) / A0.norm(inf)
        for flags, compile_s, A, b, _, _, t_J, t_R in cases:
            rows.append({"form": name, "flags": " ".join(flags), "cells": cells, "ranks": comm.size,
                         "compile_or_cache_s": compile_s, "tangent_s": statistics.median(t_J),
                         "residual_s": statistics.median(t_R), "tangent_difference_rel": difference})
            A.destroy()
            b.destroy()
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
