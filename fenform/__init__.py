"""fenform: forming and un-forming of fibre-steered composite preforms with FEniCSx."""

import os as _os

__version__ = "0.1.0"

# PT-SCOTCH (dolfinx's default mesh partitioner on both Debians) partitions with threads, and
# its answer then changed from run to run of the same input on 2 ranks. With one thread the
# partition depends on the mesh and the number of ranks only. SCOTCH reads the variable at every
# call, so this covers every mesh built after `import fenform` (not those built before). The
# setting is process-wide and reaches child processes; a value the user set wins.
_os.environ.setdefault("SCOTCH_PTHREAD_NUMBER", "1")


def _repeatable_vector_kernels():
    """PETSc 3.22 (Debian 13) computes VecMDot and VecMAXPY -- GMRES's orthogonalisation, hence
    ``reuse_lu``'s FGMRES -- through BLAS gemv, whose result changed in the last bits with the
    vectors' memory alignment: two identical forming runs in one process parted from the third
    step. With ``vec_mdot_use_gemv`` and ``vec_maxpy_use_gemv`` off (PETSc's own loops) they repeat.
    PETSc 3.18 has neither option (nothing to do there); a value the user set wins."""
    try:
        from petsc4py import PETSc
    except ImportError:  # pragma: no cover - fenform needs petsc4py anyway
        return
    opts = PETSc.Options()
    for key in ("vec_mdot_use_gemv", "vec_maxpy_use_gemv"):
        if not opts.hasName(key):
            opts.setValue(key, 0)
        # read once, so that a process which never orthogonalises a vector does not end with
        # PETSc 3.22's "options you set that were not used" on its output
        opts.getBool(key)


_repeatable_vector_kernels()
