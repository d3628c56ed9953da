"""Nonlinear solution: PETSc SNES on a dolfinx residual, and load stepping.

``NonlinearProblem`` wraps one residual form F(u; v) = 0 with Dirichlet
conditions in a SNES object that carries its own options prefix. The options
are pushed to PETSc only for the moment SNES reads them and removed again,
so nothing lingers in the global options database to leak into the next
stage of a pipeline.

``LoadStepper`` drives a problem along a load parameter t in [0, 1] with an
extrapolating predictor, adaptive step size and automatic cut-back. When it
cannot go on it raises ``SolverError`` naming the load level; every converged
step has already been handed to the caller's ``on_step`` callback (the scenes
write their output there), so nothing converged is lost.
"""

from __future__ import annotations

import contextlib
import logging
import re
import time
from dataclasses import dataclass, field
from typing import Callable

import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat
from .kinematics import vertex_dx
from .stepping import SecantPredictor, StepController, Stepping

log = logging.getLogger("fenform")

#: Default options: Newton with a backtracking line search and a direct solve.
DEFAULT_OPTIONS = {
    "snes_type": "newtonls",
    "snes_linesearch_type": "bt",
    "snes_rtol": 1e-10,
    "snes_atol": 1e-10,
    "snes_stol": 0.0,
    "snes_max_it": 25,
    "ksp_type": "preonly",
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
}


def parallel_lu(options: dict, comm) -> dict:
    """``options`` with a MUMPS LU (``pc_type`` lu, ``pc_factor_mat_solver_type`` mumps) made
    repeatable on more than one rank: ``pc_type`` redundant, every rank factorising the whole
    tangent with MUMPS alone (``pc_redundant_number`` = the number of ranks), the ``mat_mumps_*``
    options passed on to it. MUMPS's own parallel factorisation is not repeatable: on 2 ranks
    the same matrix and right-hand side (28 k dofs) gave a different solution in the last bits
    at every other factorisation, and the forming path, near its nearby equilibria, took other
    steps from run to run. ``lu_repeatable = False`` in ``options`` keeps MUMPS parallel. Other
    options, and serial runs, are returned as they are."""
    options = dict(options)
    repeatable = options.pop("lu_repeatable", True)
    if comm.size == 1 or not repeatable or options.get("pc_type") != "lu" \
            or options.get("pc_factor_mat_solver_type") != "mumps":
        return options
    inner = {k: v for k, v in options.items() if k.startswith(("pc_factor", "mat_mumps"))}
    out = {k: v for k, v in options.items() if k not in inner}
    out.update({"pc_type": "redundant", "pc_redundant_number": comm.size, "redundant_pc_type": "lu"})
    out.update({f"redundant_{k}": v for k, v in inner.items()})
    return out


class SolverError(RuntimeError):
    """A nonlinear solve that did not converge; the message says where and why."""


_REASONS = {
    -1: "the function could not be evaluated (domain error)",
    -2: "the function count limit was reached",
    -3: "the linear solve failed",
    -4: "the residual norm became NaN or infinite",
    -5: "the maximum number of Newton iterations was reached",
    -6: "the line search failed to reduce the residual",
    -7: "an inner solve failed",
    -8: "the local minimum of the residual norm is not a root",
    -9: "the residual norm grew beyond the divergence tolerance",
    -10: "the Jacobian could not be evaluated (domain error)",
    -11: "the trust region became too small",
}


#: a line of PETSc's error stack that names where, not what: "[0] MatSolve() at ./src/mat/...:3678"
_STACK_LINE = re.compile(r"^\S+\(\) at \S+:\d+$")


def petsc_error_text(err) -> str:
    """One line for a ``petsc4py.PETSc.Error``: its code and the messages of PETSc's error stack
    (the lines that are not "Function() at file:line"), e.g. "PETSc error 76: Error in external
    library; MUMPS error in solve: INFOG(1)=-3 ..."."""
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    messages = [m for m in (ln.split("] ", 1)[-1] for ln in lines[1:]) if not _STACK_LINE.match(m)]
    code = getattr(err, "ierr", None)
    head = f"PETSc error {code}" if code is not None else "a PETSc error"
    return f"{head}: {'; '.join(messages)}" if messages else head


def reason_text(reason: int) -> str:
    return _REASONS.get(int(reason), f"SNES reason {int(reason)}")


class PlyBlocks:
    """The residual and tangent of a ``kinematics.StackedSheets`` unknown U = (u_0, ..., u_(n-1))
    assembled ply by ply: each ply's residual R_k (a form in its own test function on its own
    3-component space) and its tangent blocks dR_k/du_l (the plies that R_k reads) are compiled
    and assembled as forms of the 3-component spaces, then added into U's vector and matrix at
    U's interleaved dofs (3n k-th components). One form over all plies would integrate and insert
    (3n)^2 entries per cell (a [0/90/45/-45] stack's P2 form: 72 x 72 on a cell, 144 x 144 on an
    interior facet, 7.4 MB of C compiled for 23 minutes), of which only the plies' own blocks
    are not zero.

    ``residuals[k]``: ply k's residual, linear in ``TestFunction(stack.sheets[k].V)``. ``bcs[k]``:
    ply k's Dirichlet conditions on its own space (the same dofs as the unknown's, which
    ``NonlinearProblem`` takes as its ``bcs``): its diagonal block is assembled with them (rows and
    columns zeroed, 1 on the diagonal), the others skip their rows and columns. The Dirichlet
    values must hold at every iterate (no lifting; zero pins, say): ``residual`` raises
    ValueError otherwise. Pass as ``NonlinearProblem(None, stack.u, bcs, blocks=...)``.
    """

    def __init__(self, stack, residuals, bcs, jit_options: dict | None = None):
        if len(residuals) != stack.n or len(bcs) != stack.n:
            raise ValueError(f"PlyBlocks: {stack.n} plies need {stack.n} residuals and {stack.n} lists of "
                             f"conditions, got {len(residuals)} and {len(bcs)}")
        self.stack, self.n, self.bcs = stack, stack.n, [list(b) for b in bcs]
        sheets = stack.sheets
        self.F = [compat.form(r, jit_options) for r in residuals]
        self.J = {}
        for k, r in enumerate(residuals):
            coefficients = set(r.coefficients())
            for j, sh in enumerate(sheets):
                if sh.u in coefficients:
                    self.J[k, j] = compat.form(ufl.derivative(r, sh.u, ufl.TrialFunction(sh.V)), jit_options)
        self.b = [compat.create_vector(f) for f in self.F]
        self.A = {key: compat.create_matrix(a) for key, a in self.J.items()}
        # U's pattern: every component of a node with every one of its cell's and facet pair's nodes
        U, T = ufl.TrialFunction(stack.V), ufl.TestFunction(stack.V)
        self.pattern = compat.form(ufl.inner(U, T) * ufl.dx(stack.mesh) + ufl.inner(ufl.avg(U), ufl.avg(T)) * ufl.dS(stack.mesh))
        self.vector_form = compat.form(ufl.inner(ufl.as_vector([1.0] * 3 * self.n), T) * ufl.dx(stack.mesh))
        imap = stack.V.dofmap.index_map
        self._first, self._owned = int(imap.local_range[0]), imap.size_local
        self._bc_rows = []
        for k, sh in enumerate(sheets):
            mask = np.zeros(3 * self._owned + 3 * imap.num_ghosts, bool)
            for bc in self.bcs[k]:
                mask[compat.bc_dofs(bc)] = True
            self._bc_rows.append(mask)
        self._maps = {}

    def _to_unknown(self, dofs, k):
        """Global dofs of ply k's space (3 g + c) as the unknown's (3n g + 3k + c)."""
        return 3 * self.n * (dofs // 3) + 3 * k + dofs % 3

    def residual(self, b, x):
        """Assemble the plies' residuals into U's vector ``b`` (its owned rows; ghosts untouched)."""
        for k, (F, bk) in enumerate(zip(self.F, self.b)):
            with bk.localForm() as local:
                local.set(0.0)
            dolfinx.fem.petsc.assemble_vector(bk, F)
            bk.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
            b.getArray().reshape(-1, self.n, 3)[:, k] += bk.getArray().reshape(-1, 3)

    def jacobian(self, A):
        """Assemble the plies' tangent blocks into U's matrix ``A`` (entries added, no final assembly)."""
        A.assemblyBegin(PETSc.Mat.AssemblyType.FLUSH)
        A.assemblyEnd(PETSc.Mat.AssemblyType.FLUSH)
        idx = PETSc.IntType
        for (k, j), J in self.J.items():
            Akj = self.A[k, j]
            Akj.zeroEntries()
            dolfinx.fem.petsc.assemble_matrix(Akj, J, bcs=self.bcs[k] if k == j else [])
            Akj.assemble()
            indptr, cols, vals = Akj.getValuesCSR()
            if (k, j) not in self._maps:  # the blocks' patterns are fixed: their map is kept
                r0 = Akj.getOwnershipRange()[0]
                rows = np.arange(r0, r0 + len(indptr) - 1, dtype=np.int64)
                keep = np.ones(len(cols), bool)
                if k != j:  # the conditions' rows and columns belong to the diagonal blocks
                    bc_rows = self._bc_rows[k][: len(rows)]
                    keep &= ~np.repeat(bc_rows, np.diff(indptr))
                    bc_cols = np.zeros(3 * self.stack.V.dofmap.index_map.size_global, bool)
                    for bc in self.bcs[j]:
                        d = compat.bc_dofs(bc)
                        owned = d[d < 3 * self._owned]
                        bc_cols[3 * self._first + owned] = True
                    bc_cols = np.asarray(self.stack.mesh.comm.allreduce(bc_cols.astype(np.int8))) > 0
                    keep &= ~bc_cols[cols]
                # the kept entries as a CSR of the unknown's rows and columns
                counts = np.bincount(np.repeat(np.arange(len(rows)), np.diff(indptr))[keep], minlength=len(rows))
                self._maps[k, j] = (self._to_unknown(rows, k).astype(idx),
                                    np.concatenate([[0], np.cumsum(counts)]).astype(idx),
                                    self._to_unknown(np.asarray(cols, dtype=np.int64)[keep], j).astype(idx),
                                    np.flatnonzero(keep))
            rows, indptr_u, cols_u, kept = self._maps[k, j]
            A.setValuesIJV(indptr_u, cols_u, vals[kept], addv=PETSc.InsertMode.ADD_VALUES, rowmap=rows)

    def destroy(self):
        for obj in (*self.b, *self.A.values()):
            obj.destroy()


class NonlinearProblem:
    """F(u; v) = 0 solved by PETSc SNES with a private options prefix.

    Parameters
    ----------
    F: residual form (linear in the test function).
    u: the unknown Function (updated in place).
    bcs: Dirichlet conditions (their values may change between solves).
    J: Jacobian form; default ``ufl.derivative(F, u)``.
    prefix: options prefix of this problem, e.g. ``"inflation_"``.
    options: PETSc options (without the prefix) overriding DEFAULT_OPTIONS.
    check: optional callable ``check(u) -> str | None`` run on every
        converged state; a returned message is raised as SolverError
        (used to refuse degenerate elements).
    update: optional callable ``update(u)`` run at every new iterate before
        the residual is assembled (e.g. to refresh contact gaps and normals
        that enter the forms as coefficients).
    max_step: a bound (in the units of u, e.g. mm) on the largest component of
        every Newton step; a longer step is scaled down to it before the line
        search (None: no bound). Counted in ``limited_steps``; ``direction_norm``
        is the 2-norm of the last Newton direction before the scaling. With a
        nearly singular tangent (a sheet barely held, contact just made) a full
        Newton step of the forming scene threw |R| from 1e-2 to 1e9.
    reuse_lu: 0 (off) or n >= 1: the LU factors of an earlier tangent precondition GMRES on
        the current tangent, which is still assembled at every iterate (Newton converges as with
        a fresh LU, to GMRES's ``ksp_rtol``). A linear solve slower than n GMRES iterations has
        the next tangent factorised; one that fails (``ksp_max_it``) leaves Newton the best
        direction GMRES found, and the next tangent is factorised. Whether the first tangent of
        a solve is factorised is learnt: when the old factors were too slow for a solve's first
        linear solve, the next ``FRESH_STARTS`` (4) solves start with fresh ones (a time step
        that moves a soft sheet far), then old ones are tried again. A factorisation costs ~12
        triangular solves (28 k dofs, MUMPS with OpenBLAS: 0.12 s against 10 ms): the forming
        scene factorised at every Newton iterate. Sets ``ksp_type`` fgmres (flexible GMRES: k
        iterations, k triangular solves) for the solves with old factors and preonly for those
        with fresh ones (one triangular solve instead of two; the factorisation is ``pc_type``
        lu as before; right-preconditioned, FGMRES tests its estimate of the unpreconditioned
        residual; a fresh factorisation's solve, as with reuse_lu = 0, is not checked), and
        ``ksp_max_it`` and ``ksp_gmres_restart`` 2n and ``ksp_rtol`` 1e-10 unless given.
        ``factorisations`` counts them.
    residual_terms: optional callable ``residual_terms(b)`` adding to the assembled residual (the
        owned rows of the PETSc Vec ``b``, after the ghosts' contributions are summed and before
        the Dirichlet rows are set; ``contact.PlyInterface.add_residual``), after ``update``.
    blocks: a ``PlyBlocks`` (F and J None): the residual and tangent of a stack of plies
        assembled ply by ply.
    jacobian_terms: optional callable ``jacobian_terms(A, scale, bcs)`` adding entries to the
        assembled tangent before its final assembly (``SelfContact.add_jacobian``: couplings
        outside the mesh's sparsity); ``scale`` is ``jacobian_scale`` (1; ``Dynamic`` sets
        1 - alpha_f), and rows of the ``bcs``' dofs must be left alone.
    pattern_terms: optional callable ``pattern_terms() -> (rows, cols)``, called (after
        ``update``) before each tangent is assembled: the global indices of the entries the
        coming ``jacobian_terms`` add that they have not reported before (this rank's owned rows;
        empty arrays when nothing is new; ``contact.PlyInterface.new_pattern``). The tangent's
        pattern is then grown to hold them by one new preallocation, instead of PETSc's
        reallocation row by row as each new entry is set (which copies the whole matrix each
        time). Entries once added stay. On one rank only: on two, PETSc 3.22's redundant LU
        (``parallel_lu``) failed after the preallocation ("vector locked for read-only
        access"), so there PETSc grows the pattern entry by entry.
    step_limiter: optional callable ``step_limiter(du, scale) -> bool`` that may shorten the
        Newton update ``du`` (this rank's owned entries, a NumPy array changed in place; the
        iterate moves by du; Dirichlet rows included, as with ``max_step``) after ``max_step``,
        and returns whether it did (``contact.PenetrationLimit``). ``scale`` is
        ``jacobian_scale``: how far the point where ``update`` evaluates moves per unit change
        of u (``Dynamic``: 1 - alpha_f).
    stagnation: None (off) or k >= 3: at every Newton iteration i >= k, a solve with
        |F_i| > min(|F_0|, ..., |F_{i-3}|) -- no new low in the last three iterations -- stops as
        failed ("Newton stagnated"). A solve that cycles between states (the forming scene: a
        contact or self-contact pattern that changes from one iterate to the next) stops there
        instead of at ``snes_max_it``; ``stagnated`` counts them. It replaces PETSc's convergence
        test by a Python one that repeats SNESConvergedDefault (NaN, atol also at iteration 0,
        rtol against |F_0|, stol, the divergence tolerance; ``snes_max_it`` stays Newton's own;
        not replicated: ``snes_force_iteration`` and ``snes_max_funcs``). The attribute may be set
        to None for some solves and back (the Python test stays; a problem built without the
        test does not gain it later).
    """

    #: ``reuse_lu``: solves started with fresh factors after old ones failed a start
    FRESH_STARTS = 4

    def __init__(self, F, u, bcs=None, J=None, prefix: str = "fenform_", options: dict | None = None,
                 check: Callable | None = None, jit_options: dict | None = None,
                 update: Callable | None = None, max_step: float | None = None,
                 jacobian_terms: Callable | None = None, reuse_lu: int = 0,
                 step_limiter: Callable | None = None, stagnation: int | None = None,
                 residual_terms: Callable | None = None, blocks: PlyBlocks | None = None,
                 pattern_terms: Callable | None = None):
        if not prefix or not prefix.endswith("_"):
            raise ValueError(f"prefix must be a non-empty string ending in '_', got {prefix!r}")
        if stagnation is not None and not (isinstance(stagnation, (int, np.integer)) and stagnation >= 3):
            raise ValueError(f"stagnation must be None or an integer >= 3 (Newton iterations), got {stagnation!r}")
        if max_step is not None and not (np.isfinite(max_step) and max_step > 0):
            raise ValueError(f"max_step must be positive or None, got {max_step!r}")
        self.max_step = max_step
        self.limited_steps = 0
        self.direction_norm = 0.0
        self.u = u
        self.bcs = list(bcs) if bcs is not None else []
        self.blocks = blocks
        if blocks is not None:  # the plies' own forms; U's pattern for the matrix
            self.F_form = self.J_form = None
            self.b = compat.create_vector(blocks.vector_form)
            self.A = compat.create_matrix(blocks.pattern)
        else:
            if J is None:
                J = ufl.derivative(F, u, ufl.TrialFunction(u.function_space))
            self.F_form = compat.form(F, jit_options)
            self.J_form = compat.form(J, jit_options)
            self.b = compat.create_vector(self.F_form)
            self.A = compat.create_matrix(self.J_form)
        self.x = compat.petsc_vec(u).copy()
        self.check = check
        self.update = update
        self.step_limiter = step_limiter
        self.jacobian_terms = jacobian_terms
        self.pattern_terms = pattern_terms
        #: ``pattern_terms``: how often the tangent's pattern was grown
        self.pattern_growths = 0
        self.residual_terms = residual_terms
        self.jacobian_scale = 1.0
        self.prefix = prefix
        self.options = parallel_lu({**DEFAULT_OPTIONS, **(options or {})}, u.function_space.mesh.comm)
        self.residual_evaluations = 0
        if not (isinstance(reuse_lu, (int, np.integer)) and reuse_lu >= 0):
            raise ValueError(f"reuse_lu must be an integer >= 0 (GMRES iterations), got {reuse_lu!r}")
        self.reuse_lu = int(reuse_lu)
        self.factorisations = 0
        self.linear_iterations = 0  # Krylov iterations over all solves (1 per Newton step with preonly)
        self.newton_iterations = 0  # Newton iterations over all solves, the failed ones included
        self._refactor = True  # factorise the next tangent
        self._stale = False  # the last linear solve used old factors
        self._first = False  # the last linear solve was the first of its Newton solve
        self._fresh_starts = 0  # factorise the first tangent of this many more solves (learnt)
        # the preconditioner's matrix: a copy of the tangent taken when it is factorised (PETSc
        # keeps the factors while this matrix is unchanged)
        self.P = self.A
        if self.reuse_lu:
            if self.options.get("pc_type") not in ("lu", "redundant"):
                raise ValueError("reuse_lu needs pc_type lu (the factors are what is reused)")
            self.options["ksp_type"] = "fgmres"
            for key, value in (("ksp_gmres_restart", 2 * self.reuse_lu), ("ksp_max_it", 2 * self.reuse_lu),
                               ("ksp_rtol", 1e-10)):
                self.options.setdefault(key, value)
            self._gmres_restart = int(self.options["ksp_gmres_restart"])
            self.P = self.A.duplicate()
            # the tangent may gain entries outside the mesh's sparsity (``jacobian_terms``)
            self.P.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
            self.P.assemble()
        # the lifting of the Dirichlet values: zero once the iterate satisfies them (tested per call)
        self._bc_work = self.b.duplicate()

        comm = u.function_space.mesh.comm
        snes = PETSc.SNES().create(comm)
        snes.setFunction(self._residual, self.b)
        snes.setJacobian(self._jacobian, self.A, self.P)
        snes.setOptionsPrefix(prefix)
        with self._options_pushed():
            snes.setFromOptions()
            snes.getKSP().setFromOptions()
        snes.setMonitor(self._monitor)
        snes.setLineSearchPreCheck(self._precheck)
        if self.reuse_lu:  # a GMRES that failed with old factors still gives a direction
            snes.setMaxLinearSolveFailures(10**9)
        self.stagnation = None if stagnation is None else int(stagnation)
        self.stagnated = 0
        self._norms: list[float] = []
        self._stagnated_now = False  # the last solve stopped by the stagnation test
        if self.stagnation is not None:  # (kept once set: the attribute switches the rule)
            snes.setConvergenceTest(self._converged)
        self.snes = snes

    @contextlib.contextmanager
    def _options_pushed(self):
        """This problem's options in the PETSc database, prefixed, only while PETSc reads them.

        Some are read late (MUMPS reads its ICNTL/CNTL at the first factorisation),
        so they are pushed around every solve as well as at set-up.
        """
        opts = PETSc.Options()
        for k, v in self.options.items():
            opts[self.prefix + k] = v
        try:
            yield
        finally:
            for k in self.options:
                opts.delValue(self.prefix + k)

    def _monitor(self, snes, it, norm):
        log.debug("    %sNewton %d: |F| = %.3e", self.prefix, it, norm)

    def _converged(self, snes, it, norms):
        """PETSc's default test (SNESConvergedDefault: NaN, atol, rtol, stol, divergence
        tolerance; ``snes_max_it`` is Newton's own), then ``stagnation``."""
        xnorm, snorm, fnorm = (float(v) for v in norms)
        if not np.isfinite(fnorm):
            return _DIVERGED_NAN
        rtol, atol, stol, _ = snes.getTolerances()
        if it == 0:
            self._norms = [fnorm]
            self._stagnated_now = False
        else:
            self._norms.append(fnorm)
        if fnorm < atol:
            return _CONVERGED_ABS
        if it == 0:
            return _ITERATING
        f0 = self._norms[0]
        if fnorm <= rtol * f0:
            return _CONVERGED_REL
        if snorm < stol * xnorm:
            return _CONVERGED_SNORM
        # (petsc4py 3.18 has no getter; the options are in the database during a solve)
        divtol = PETSc.Options().getReal(self.prefix + "snes_divergence_tolerance", 1e4)
        if divtol > 0 and fnorm > divtol * f0:
            return _DIVERGED_DTOL
        if self.stagnation is not None and it >= self.stagnation and fnorm > min(self._norms[:it - 2]):
            self.stagnated += 1
            self._stagnated_now = True
            return _DIVERGED_STAGNATED
        return _ITERATING

    # -- callbacks ---------------------------------------------------------------------
    def _precheck(self, x, y):
        """Before the line search: the Newton direction's norm; a step longer than ``max_step``
        is scaled down to it; then ``step_limiter`` (the iterate moves by -y)."""
        self.direction_norm = y.norm()
        changed = False
        if self.max_step is not None:
            longest = y.norm(PETSc.NormType.INFINITY)
            if longest > self.max_step:
                y.scale(self.max_step / longest)
                self.limited_steps += 1
                changed = True
        if self.step_limiter is not None:
            du = -y.getArray()
            mine = bool(self.step_limiter(du, self.jacobian_scale))
            if mine:
                y.setArray(-du)
            # PETSc asks every rank for the same answer
            changed = y.getComm().tompi4py().allreduce(changed or mine, op=MPI.LOR)
        return changed

    def _update_u(self, x):
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        x.copy(compat.petsc_vec(self.u))
        self.u.x.scatter_forward()

    def _residual(self, snes, x, b):
        self._update_u(x)
        if self.update is not None:
            self.update(self.u)
        self.residual_evaluations += 1
        with b.localForm() as b_local:
            b_local.set(0.0)
        if self.blocks is not None:
            if self._bcs_violated(x):
                raise ValueError("PlyBlocks: the Dirichlet values must hold at every iterate (no lifting)")
            self.blocks.residual(b, x)
        else:
            dolfinx.fem.petsc.assemble_vector(b, self.F_form)
        if self.blocks is None and self._bcs_violated(x):
            # (positional: the scale is "scale" in dolfinx 0.5, "alpha" in 0.9)
            dolfinx.fem.petsc.apply_lifting(b, [self.J_form], [self.bcs], [x], -1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if self.residual_terms is not None:
            self.residual_terms(b)
        dolfinx.fem.petsc.set_bc(b, self.bcs, x, -1.0)

    def _bcs_violated(self, x) -> bool:
        """Whether x differs from the Dirichlet values anywhere: only then is the lifting
        A (g - x) nonzero (it packs and integrates the whole tangent form: 5 % of a forming run)."""
        if not self.bcs:
            return False
        w = self._bc_work
        with w.localForm() as w_local:
            w_local.set(0.0)
        dolfinx.fem.petsc.set_bc(w, self.bcs, x, 1.0)  # w = g - x on the Dirichlet rows
        return w.norm(PETSc.NormType.INFINITY) > 0.0

    def _jacobian(self, snes, x, A, P):
        if self.pattern_terms is not None:
            self._grow_pattern(A)
        A.zeroEntries()
        if self.blocks is not None:
            self.blocks.jacobian(A)
        else:
            dolfinx.fem.petsc.assemble_matrix(A, self.J_form, bcs=self.bcs)
        if self.jacobian_terms is not None:
            self.jacobian_terms(A, self.jacobian_scale, self.bcs)
        A.assemble()
        pc = snes.getKSP().getPC()
        if snes.getKSP().getConvergedReason() == _KSP_PC_FAILED:
            # MUMPS keeps a failed factorisation's INFOG(1) < 0, and PETSc then skips every later
            # numeric factorisation of the same pattern ("called after analysis phase fails"): the
            # next solve met factors MUMPS does not hold (INFOG(1) = -3). A reset analyses anew.
            pc.reset()
        if self.reuse_lu:
            self._choose_factors(snes, A, P)
        else:
            self.factorisations += 1

    def _grow_pattern(self, A):
        """``pattern_terms``: A's pattern (that of its last assembly) and the new entries, as A's
        new preallocation. Before A's first assembly its preallocation (the forms' sparsity) is
        left to hold them; on more than one rank, PETSc's own growth (see the class)."""
        if self.u.function_space.mesh.comm.size > 1:
            return
        rows, cols = self.pattern_terms()
        if not len(rows) or not A.assembled:
            return
        r0, r1 = A.getOwnershipRange()
        indptr, indices, _ = A.getValuesCSR()
        n_cols = A.getSize()[1]
        old_rows = np.repeat(np.arange(r1 - r0, dtype=np.int64), np.diff(indptr))
        keys = np.unique(np.concatenate([old_rows * n_cols + indices, (np.asarray(rows, np.int64) - r0) * n_cols
                                         + np.asarray(cols, np.int64)]))
        idx = PETSc.IntType
        counts = np.bincount(keys // n_cols, minlength=r1 - r0)
        A.setPreallocationCSR((np.concatenate([[0], np.cumsum(counts)]).astype(idx), (keys % n_cols).astype(idx)))
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        self.pattern_growths += 1

    def _choose_factors(self, snes, A, P):
        """``reuse_lu``: keep the old factors for this tangent, or factorise it (copy it to P)."""
        ksp = snes.getKSP()
        first = snes.getIterationNumber() == 0
        # the last linear solve (if none yet, _refactor is still set)
        slow = ksp.getIterationNumber() > self.reuse_lu or ksp.getConvergedReason() < 0
        if slow:
            self._refactor = True
        if self._first and self._stale and slow:
            self._fresh_starts = self.FRESH_STARTS  # old factors failed a solve's start
        if first and self._fresh_starts > 0:
            self._fresh_starts -= 1
            self._refactor = True
        self._first = first
        fresh = self._refactor
        self._stale = not fresh
        if fresh:
            # A's pattern only grows (entries once added stay): P's is A's of an earlier copy
            same = A.getInfo()["nz_used"] == P.getInfo()["nz_used"]  # (getInfo: summed over the ranks)
            A.copy(P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN if same
                   else PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
            if not same:
                # PETSc 3.22 copies a grown pattern into P without raising P's nonzero state, so
                # the PC would factorise P numerically on the old pattern's analysis (MUMPS:
                # INFOG(1) = -10 on a regular matrix, then -3 in the solve). PETSc 3.18 raised it.
                # A reset makes the next set-up analyse P's pattern anew, on every version.
                ksp.getPC().reset()
            self._refactor = False
            self.factorisations += 1
        # fresh factors of this tangent solve it in one triangular solve; GMRES would spend two
        # (its first iteration, and the preconditioned start or the solution's update). With old
        # factors, flexible GMRES (right-preconditioned, keeping M^-1 v): k iterations cost k
        # triangular solves, left-preconditioned GMRES k + 1 (h = 4 mm on 2 ranks, reuse_lu 1:
        # 1571 against 2135, in two runs whose paths differ slightly)
        kind = PETSc.KSP.Type.PREONLY if fresh else PETSc.KSP.Type.FGMRES
        if ksp.getType() != kind:
            ksp.setType(kind)
            if not fresh:
                ksp.setGMRESRestart(self._gmres_restart)

    # -- solve -------------------------------------------------------------------------
    def solve(self) -> int:
        """Solve from the current u; returns Newton iterations. Raises SolverError."""
        compat.petsc_vec(self.u).copy(self.x)
        start = self.u.x.array.copy()
        try:
            with self._options_pushed():
                self.snes.solve(None, self.x)
        except PETSc.Error as err:
            # a PETSc error inside the solve (a factorisation or a solve of the linear solver that
            # raised instead of reporting): the iterate is unknown, so u is the start again, and
            # the next tangent is analysed and factorised afresh
            self.u.x.array[:] = start
            self.newton_iterations += self.snes.getIterationNumber()
            self.snes.getKSP().getPC().reset()
            self._refactor = True
            raise SolverError(f"the linear solver raised {petsc_error_text(err)} during Newton iteration "
                              f"{self.snes.getIterationNumber()}") from err
        reason = self.snes.getConvergedReason()
        its = self.snes.getIterationNumber()
        self.newton_iterations += its
        self.linear_iterations += self.snes.getLinearSolveIterations()
        self._update_u(self.x)
        if reason <= 0:
            why = reason_text(reason) if not self._stagnated_now else \
                (f"Newton stagnated: |F| = {self._norms[-1]:.3g} is above the smallest of three or more iterations "
                 f"back ({min(self._norms[:-3]):.3g}; NonlinearProblem(stagnation={self.stagnation}))")
            raise SolverError(f"Newton did not converge after {its} iterations: {why}")
        if not np.all(np.isfinite(self.u.x.array)):
            raise SolverError("the solution contains NaN or infinite values")
        if self.check is not None:
            msg = self.check(self.u)
            if msg:
                raise SolverError(msg)
        return its

    def residual_norm(self) -> float:
        """Norm of the residual at the current u (boundary rows included)."""
        x = compat.petsc_vec(self.u).copy()
        self._residual(self.snes, x, self.b)
        return self.b.norm()

    def destroy(self):
        self.snes.destroy()
        if self.P is not self.A:
            self.P.destroy()
        self.A.destroy()
        self.b.destroy()
        self.x.destroy()


@dataclass
class StepRecord:
    t: float
    newton_iterations: int
    wall_time: float
    cutbacks: int


@dataclass
class LoadStepper:
    """Drive ``problem`` along t in (t0, t_end] with adaptive steps and cut-back.

    ``set_load(t)`` must put the loads and Dirichlet data of level t in place.
    The predictor extrapolates linearly from the last two converged states
    (a secant predictor), which for smooth load paths leaves Newton 2-4
    iterations per step. A step that fails is retried at half the size,
    from the last converged state, down to ``dt_min``. A step that converged
    in at most ``easy_iterations`` grows the next one by ``growth``.
    """

    problem: NonlinearProblem
    set_load: Callable[[float], None]
    dt0: float = 0.25
    dt_min: float = 1e-4
    dt_max: float = 1.0
    growth: float = 1.5
    easy_iterations: int = 4
    t0: float = 0.0
    t_end: float = 1.0
    describe: Callable[[float], str] = field(default=lambda t: f"t = {t:.6g}")
    history: list = field(default_factory=list)

    def run(self, on_step: Callable[[float, int], None] | None = None, converged_start: np.ndarray | None = None):
        """Step from t0 to t_end, starting Newton from the current u.

        ``converged_start``: the dof array of a known equilibrium at t0 (e.g.
        the unloaded state), used by the predictor with the first converged
        step; the current u may differ from it (an initial guess). Without it
        extrapolation starts after two converged steps.
        """
        u = self.problem.u
        steps = StepController(self.t0, self.t_end, self.dt0, self.dt_max, self.dt_min, self.growth,
                               self.easy_iterations)
        predictor = SecantPredictor(self.t0, u.x.array, converged_start)
        cutbacks = 0
        while not steps.done:
            t, t_new = steps.t, steps.next_time()
            converged_before = bool(self.history) and bool(predictor.states)
            u.x.array[:] = predictor.predict(t_new, converged_before)
            self.set_load(t_new)
            start = time.perf_counter()
            try:
                its = self.problem.solve()
            except SolverError as err:
                cutbacks += 1
                log.info("  step to %s failed (%s); cutting back to dt = %.3g", self.describe(t_new), err,
                         0.5 * (t_new - t))
                u.x.array[:] = predictor.last(converged_before)
                if not steps.cut_back(t_new - t):
                    self.set_load(t)
                    raise SolverError(
                        f"load stepping failed at {self.describe(t_new)} (last converged: {self.describe(t)}, "
                        f"step size below dt_min = {self.dt_min:g}): {err}") from err
                continue
            wall = time.perf_counter() - start
            predictor.add(t_new, u.x.array)
            self.history.append(StepRecord(t_new, its, wall, cutbacks))
            log.info("step %d: %s, %d Newton iterations, %.2f s", len(self.history), self.describe(t_new), its, wall)
            if on_step is not None:
                on_step(t_new, its)
            steps.accept(t_new, its, cutbacks)
            cutbacks = 0
        return self.history


class LinearSolver:
    """a(u, v) = L(v) with Dirichlet conditions, a KSP with a private options prefix.

    The matrix is assembled once; ``solve()`` reassembles the right-hand side
    only (for a fixed operator with changing data, e.g. the two solves of
    the heat method). Options are pushed only while PETSc reads them.
    """

    def __init__(self, a, L, u, bcs=None, prefix: str = "fenform_linear_", options: dict | None = None):
        self.u = u
        self.bcs = list(bcs) if bcs is not None else []
        self.a = compat.form(a)
        self.L = compat.form(L)
        self.A = dolfinx.fem.petsc.assemble_matrix(self.a, bcs=self.bcs)
        self.A.assemble()
        self.b = compat.create_vector(self.L)
        self.ksp = PETSc.KSP().create(u.function_space.mesh.comm)
        self.ksp.setOperators(self.A)
        self.ksp.setOptionsPrefix(prefix)
        opts = PETSc.Options()
        options = parallel_lu({"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
                               **(options or {})}, u.function_space.mesh.comm)
        for k, v in options.items():
            opts[prefix + k] = v
        try:
            self.ksp.setFromOptions()
            self.ksp.setUp()  # factorise now, while the options are there
        finally:
            for k in options:
                opts.delValue(prefix + k)

    def solve(self):
        with self.b.localForm() as b_local:
            b_local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.b, self.L)
        dolfinx.fem.petsc.apply_lifting(self.b, [self.a], [self.bcs])
        self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(self.b, self.bcs)
        x = compat.petsc_vec(self.u)
        self.ksp.solve(self.b, x)
        if self.ksp.getConvergedReason() < 0:
            raise SolverError(f"linear solve {self.ksp.getOptionsPrefix()} failed: KSP reason "
                              f"{self.ksp.getConvergedReason()}")
        self.u.x.scatter_forward()
        return self.u

    def destroy(self):
        self.ksp.destroy(), self.A.destroy(), self.b.destroy()


# ------------------------------------------------------------------------------------------------
# Quasi-static driver with fading pseudo-transient regularisation
# ------------------------------------------------------------------------------------------------

_CONVERGED_ABS = int(PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS)
_ITERATING = int(PETSc.SNES.ConvergedReason.CONVERGED_ITERATING)
_DIVERGED_MAX_IT = int(PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT)
_DIVERGED_NAN = int(PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN)
_CONVERGED_REL = int(PETSc.SNES.ConvergedReason.CONVERGED_FNORM_RELATIVE)
_CONVERGED_SNORM = int(PETSc.SNES.ConvergedReason.CONVERGED_SNORM_RELATIVE)
_DIVERGED_DTOL = int(PETSc.SNES.ConvergedReason.DIVERGED_DTOL)
#: ``NonlinearProblem(stagnation=)``: PETSc has no reason of its own for it (-snes_converged_reason
#: prints DIVERGED_INNER; ``solve`` names it)
_KSP_PC_FAILED = int(PETSc.KSP.ConvergedReason.DIVERGED_PCSETUP_FAILED)  # (KSP_DIVERGED_PC_FAILED)
_DIVERGED_STAGNATED = int(PETSc.SNES.ConvergedReason.DIVERGED_INNER)


def regularisation_measure(u):
    """The measure dA of the pseudo-transient term: the vertex (lumped, diagonal) rule on P1
    triangles; otherwise a rule of degree 2p (consistent mass, integrated exactly)."""
    V = u.function_space
    mesh = V.mesh
    degree = V.ufl_element().degree
    degree = int(degree() if callable(degree) else degree)  # a method in UFL 2022, a property in basix.ufl
    if degree == 1 and compat.cell_type_name(mesh) == "triangle":
        return vertex_dx(mesh)
    return ufl.dx(domain=mesh, metadata={"quadrature_degree": 2 * degree})


@dataclass
class QuasiStaticRecord:
    """One converged load step of ``QuasiStatic`` (``as_dict()`` is ready for summary.json)."""

    step: int
    t: float
    load: float
    level: str
    newton_iterations: int          # all Newton iterations of the step (pseudo-steps + final solve)
    final_newton_iterations: int    # of the final, unregularised solve
    pseudo_steps: int               # regularised pseudo-time steps before the final solve
    pseudo_retries: int             # pseudo-steps retried with a larger c after a failed solve
    final_attempts: int             # final unregularised solves tried (a failed one: more pseudo-steps)
    cutbacks: int                   # failed attempts of this load step (each halved the step)
    residual: float                 # |R(u)| without the regularisation at the reported state
    residual_tolerance: float
    energy: float                   # |du . R| of the last correction relative to the first of the step
    energy_tolerance: float
    regularisation_initial: float   # c0 of this step (N/mm^3)
    regularisation_last: float      # the last c > 0 used (before the switch-off)
    regularisation_final: float     # c of the final solve: exactly 0
    regularisation_path: list       # c of every pseudo-step
    wall_time: float

    def as_dict(self) -> dict:
        return {k: (list(map(float, v)) if isinstance(v, list) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class PseudoTransient:
    """The fading pseudo-transient term of ``QuasiStatic`` (its docstring: steps 1-3).

    c0: initial regularisation coefficient, N/mm^3, or ``"auto"`` (0: Newton with the two criteria).
    first_increment: length scale of the automatic c0 (mm).
    fade: switch-off ratio |R|/R_0 for the final unregularised solve.
    shrink: c falls at least by this factor per pseudo-step that lowered the residual.
    stall: with ``pseudo_max_it`` iterations taken, the last step must be at least this fraction of
        the Newton step (not cut by the line search) for the pseudo-step to count.
    max_pseudo_steps, max_pseudo_retries, final_attempts: limits per load step.
    pseudo_max_it: Newton iterations of a pseudo-step (default ``snes_max_it``).
    safe_predictor: start from the last converged state when the prediction's residual is larger.
    fade_reference: ``"start"`` (R_0, default) or ``"restart"`` (R_ref) for the switch-off.
    check_pseudo_steps: run the problem's ``check`` on every pseudo-step too.
    pseudo_rtol: relative residual of a pseudo-step solve.
    """

    c0: float | str = "auto"
    first_increment: float = 1.0
    fade: float = 1e-3
    shrink: float = 0.5
    stall: float = 0.9
    max_pseudo_steps: int = 40
    max_pseudo_retries: int = 10
    pseudo_max_it: int | None = None
    final_attempts: int = 2
    safe_predictor: bool = False
    fade_reference: str = "start"
    check_pseudo_steps: bool = False
    pseudo_rtol: float = 1e-4


class QuasiStatic:
    """Quasi-static load (or displacement) stepping for contact- and instability-dominated problems.

    The user's residual ``F(u; v)`` (and its Jacobian ``J``; default ``ufl.derivative``) gets a
    pseudo-transient (viscous) term, the variation of c/2 |u - u_n|^2 dA, as UFL:

        F_c = F + c (u - u_n) . v dA,      J_c = J + c du . v dA,

    with c a Constant (N/mm^3: MPa per mm of increment), dA the lumped (vertex) measure on P1
    triangles, and u_n the state at the start of the current pseudo-time step (the last
    converged state, or its prediction, for the first one). One load step to level t:

    1. predictor: secant through the last two converged states (as ``LoadStepper``);
       R_0 = |R| there, without the term; the reference of the criteria is R_ref = |R| of the
       last converged state at the new load (the load increment's out-of-balance);
       c = c0 (given, or ``"auto"``: the c for which the first pseudo-step, taken explicitly,
       would move no dof more than ``first_increment``);
    2. pseudo-time steps: u_n <- u, solve F_c = 0 (SNES with the options' line search) to
       ``pseudo_rtol`` within ``pseudo_max_it`` iterations (default ``snes_max_it``; with 1,
       a pseudo-step whose Newton step was not cut by the line search is accepted: Kelley-Keyes
       Psi-tc). Then switched evolution relaxation, c <- c |R_j| / |R_{j-1}| (R without the
       term), sped up to at least c <- ``shrink`` c while the residual falls. A pseudo-step that
       fails (not solved, line search failure, NaN) is retried from u_n with c x 10;
    3. when |R| <= ``fade`` R_0: c = 0 *exactly* and a final Newton solve of the unregularised
       F = 0, converged on the residual, |R| <= atol + rtol R_ref, AND on the energy,
       |du_k . R_k| <= energy_rtol |du_1 . R_1| (du_1, R_1: the first Newton correction of the
       load step and the residual it was solved from). If it fails, more pseudo-steps from the
       last c with a 1/fade smaller switch-off, up to ``final_attempts`` times. Then the
       problem's ``check`` (e.g. ``Sheet.degeneracy_check``, ``PenaltyContact.penetration_check``;
       by default on the equilibrium only, since a pseudo-time state may penetrate on its way)
       and the residual without the term, re-assembled: the reported state is a true static
       equilibrium, its residual recorded;
    4. anything failing fails the load step: it is cut back to half from the last converged
       state, down to ``dt_min``; then ``SolverError`` names the step, the load level, the last
       converged level, the phase (pseudo-step, final solve, check) and the reason (SNES reason,
       residual norm, the check's message). u is left at the last converged state and c at 0.

    ``run(on_step)`` calls ``on_step(t, newton_iterations)`` at every converged load step
    (write the output there; ``self.history[-1]`` is the step's ``QuasiStaticRecord``);
    ``history_records()`` is the history as a list of plain dicts for summary.json.
    ``c0 = 0`` switches the regularisation off (Newton with the two criteria).

    Parameters (besides those of ``NonlinearProblem``)
    ----------
    steps: the load steps (``Stepping``: dt0, dt_min, dt_max, growth, easy_iterations, t0,
        t_end; the attributes of the same names may be changed between runs).
    pseudo: the pseudo-transient term (``PseudoTransient``).
    dx: measure of the regularisation term (default ``regularisation_measure(u)``).
    describe: t -> the load level's text in messages; load_level: t -> the load value recorded
        in the history (default t).
    rtol, atol, energy_rtol: criteria of the final solve (above).
    final_max_it: Newton iteration limit of the final solve (default ``snes_max_it``).
    max_step: the bound of ``NonlinearProblem`` on every Newton step (pseudo-steps and final
        solve; a bounded step counts as a partial one for ``stall``).
    jacobian_terms, reuse_lu, step_limiter: passed to ``NonlinearProblem`` (a step shortened by
        ``step_limiter`` also counts as a partial one for ``stall``).
    Raises ValueError for settings out of range.
    """

    def __init__(self, F, u, bcs, set_load: Callable[[float], None], J=None, *, prefix: str = "quasistatic_",
                 options: dict | None = None, check: Callable | None = None, update: Callable | None = None,
                 jit_options: dict | None = None, dx=None, steps: Stepping = Stepping(),
                 pseudo: PseudoTransient = PseudoTransient(),
                 describe: Callable[[float], str] | None = None, load_level: Callable[[float], float] | None = None,
                 rtol: float = 1e-8, atol: float = 1e-10, energy_rtol: float = 1e-12,
                 final_max_it: int | None = None, max_step: float | None = None,
                 jacobian_terms: Callable | None = None, reuse_lu: int = 0,
                 step_limiter: Callable | None = None):
        dt0, dt_min, dt_max, growth = steps.dt0, steps.dt_min, steps.dt_max, steps.growth
        easy_iterations, t0, t_end = steps.easy_iterations, steps.t0, steps.t_end
        c0, first_increment, fade, shrink, stall = pseudo.c0, pseudo.first_increment, pseudo.fade, pseudo.shrink, \
            pseudo.stall
        max_pseudo_steps, max_pseudo_retries, pseudo_max_it = pseudo.max_pseudo_steps, pseudo.max_pseudo_retries, \
            pseudo.pseudo_max_it
        final_attempts, safe_predictor, fade_reference = pseudo.final_attempts, pseudo.safe_predictor, \
            pseudo.fade_reference
        check_pseudo_steps, pseudo_rtol = pseudo.check_pseudo_steps, pseudo.pseudo_rtol
        for name, val in (("dt0", dt0), ("dt_min", dt_min), ("dt_max", dt_max), ("first_increment", first_increment),
                          ("fade", fade), ("rtol", rtol), ("energy_rtol", energy_rtol), ("pseudo_rtol", pseudo_rtol)):
            if not (isinstance(val, (int, float)) and np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a positive number, got {val!r}")
        if not (c0 == "auto" or (isinstance(c0, (int, float)) and np.isfinite(c0) and c0 >= 0)):
            raise ValueError(f"c0 must be 'auto' or a number >= 0 (N/mm^3), got {c0!r}")
        if not fade < 1:
            raise ValueError(f"fade must be below 1, got {fade!r}")
        if fade_reference not in ("start", "restart"):
            raise ValueError(f"fade_reference must be 'start' or 'restart', got {fade_reference!r}")
        self.u = u
        self.bcs = list(bcs) if bcs is not None else []
        self.set_load = set_load
        mesh = u.function_space.mesh
        self.comm = mesh.comm
        self.dA = regularisation_measure(u) if dx is None else dx
        self.c = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
        self.u_n = dolfinx.fem.Function(u.function_space, name="u_pseudo_previous")
        v = F.arguments()[0]
        if J is None:
            du = ufl.TrialFunction(u.function_space)
            J = ufl.derivative(F, u, du)
        else:  # the user's J may be written with any trial function: take its own
            du = next(a for a in J.arguments() if a.number() == 1)
        F_c = F + self.c * ufl.inner(u - self.u_n, v) * self.dA
        J_c = J + self.c * ufl.inner(du, v) * self.dA
        self.check = check
        self.check_pseudo_steps = bool(check_pseudo_steps)
        self.problem = NonlinearProblem(F_c, u, self.bcs, J=J_c, prefix=prefix, options=options,
                                        check=check if check_pseudo_steps else None,
                                        jit_options=jit_options, update=update, max_step=max_step,
                                        jacobian_terms=jacobian_terms, reuse_lu=reuse_lu,
                                        step_limiter=step_limiter)
        self.problem.snes.setConvergenceTest(self._converged)
        self._step_fraction = 1.0
        self.max_it = int(self.problem.options.get("snes_max_it", 25))
        self.final_max_it = self.max_it if final_max_it is None else int(final_max_it)
        # mean nodal area (for the automatic c0)
        area = dolfinx.fem.assemble_scalar(compat.form(dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0)) * self.dA))
        self._mean_nodal_area = self.comm.allreduce(area, op=MPI.SUM) / u.function_space.dofmap.index_map.size_global
        self.dt0, self.dt_min, self.dt_max, self.growth = dt0, dt_min, dt_max, growth
        self.easy_iterations, self.t0, self.t_end = easy_iterations, t0, t_end
        self.describe = describe or (lambda t: f"t = {t:.6g}")
        self.load_level = load_level or (lambda t: float(t))
        self.c0, self.first_increment, self.fade = c0, float(first_increment), float(fade)
        self.shrink, self.stall = float(shrink), float(stall)
        self.safe_predictor, self.fade_reference = bool(safe_predictor), fade_reference
        self.pseudo_max_it = int(self.problem.options.get("snes_max_it", 25)) if pseudo_max_it is None \
            else int(pseudo_max_it)
        self.final_attempts = int(final_attempts)
        self.max_pseudo_steps, self.max_pseudo_retries = int(max_pseudo_steps), int(max_pseudo_retries)
        self.rtol, self.atol, self.energy_rtol, self.pseudo_rtol = rtol, atol, energy_rtol, pseudo_rtol
        self.history: list[QuasiStaticRecord] = []
        # convergence-test state
        self._final = False
        self._f_ref = 1.0
        self._e_ref = None
        self._energy = 0.0
        self._fnorm = np.nan
        self._f_start = np.nan
        self._prev_F = self.problem.b.duplicate()
        self._prev_x = self.problem.x.duplicate()

    # -- SNES convergence test: residual (and, in the final solve, energy) -----------------------
    def _converged(self, snes, it, norms):
        fnorm = float(norms[2])
        self._fnorm = fnorm
        F = snes.getFunction()[0]
        x = snes.getSolution()
        if not np.isfinite(fnorm):
            return _DIVERGED_NAN
        if it == 0:
            self._f_start = fnorm
            F.copy(self._prev_F), x.copy(self._prev_x)
            if fnorm <= self.atol:  # nothing to do (no correction: no energy measure)
                self._energy = 0.0
                return _CONVERGED_ABS
            return _ITERATING
        # the correction just taken (line search included) against the residual it was solved from
        self._prev_x.axpy(-1.0, x)
        d = self.problem.direction_norm
        self._step_fraction = self._prev_x.norm() / d if d > 0 else 1.0
        e = abs(self._prev_x.dot(self._prev_F))
        if self._e_ref is None:
            self._e_ref = max(e, 1e-300)
        self._energy = e / self._e_ref
        F.copy(self._prev_F), x.copy(self._prev_x)
        if self._final:
            if fnorm <= self.atol + self.rtol * self._f_ref and self._energy <= self.energy_rtol:
                return _CONVERGED_REL
            return _DIVERGED_MAX_IT if it >= self.final_max_it else _ITERATING
        # a pseudo-step: converged, or pseudo_max_it Newton iterations taken, the last one a full step
        # (pseudo_max_it = 1: the Kelley-Keyes Psi-tc); else it is repeated with a larger c
        if fnorm <= self.atol + self.pseudo_rtol * self._f_start or \
                (it >= self.pseudo_max_it and self._step_fraction >= self.stall):
            return _CONVERGED_REL
        return _DIVERGED_MAX_IT if it >= self.pseudo_max_it else _ITERATING

    # -- pieces ----------------------------------------------------------------------------------
    @property
    def limited_steps(self) -> int:
        """Newton steps scaled down to ``max_step``."""
        return self.problem.limited_steps

    def residual_norm(self) -> float:
        """|R(u)| of the user's residual (no regularisation) at the current u (contact refreshed)."""
        c = float(self.c.value)
        self.c.value = 0.0
        try:
            return self.problem.residual_norm()
        finally:
            self.c.value = c

    def _auto_c0(self) -> float:
        """c such that an explicit first pseudo-step R/(c m) moves no dof more than first_increment."""
        self.c.value = 0.0
        self.problem.residual_norm()  # leaves R(u) in problem.b
        r = self.problem.b.copy()
        dolfinx.fem.petsc.set_bc(r, self.bcs, None, 0.0)  # Dirichlet rows out
        rmax = r.norm(PETSc.NormType.NORM_INFINITY)
        r.destroy()
        return rmax / (self._mean_nodal_area * self.first_increment)

    def _solve(self, c: float, final: bool) -> int:
        self.c.value = 0.0 if final else c
        self._final = final
        self.problem.snes.setTolerances(max_it=self.final_max_it if final else self.pseudo_max_it)
        try:
            return self.problem.solve()
        except SolverError as err:
            raise SolverError(f"{err} (|R| = {self._fnorm:.3e}, SNES reason "
                              f"{self.problem.snes.getConvergedReason()})") from None

    def _step(self, t_new: float, cutbacks: int, restart: np.ndarray) -> QuasiStaticRecord:
        """One load step from the current u (the prediction); raises SolverError (u undefined then).

        ``restart``: the last converged state (or the initial guess): the residual there at the new
        load, the out-of-balance of the load increment, is the reference of the residual criterion."""
        start = time.perf_counter()
        u = self.u
        predicted = u.x.array.copy()
        u.x.array[:] = restart
        r_ref = self.residual_norm()
        u.x.array[:] = predicted
        r0 = self.residual_norm()
        if self.safe_predictor and r0 > r_ref:  # the prediction is worse than the last converged state
            u.x.array[:] = restart
            r0 = self.residual_norm()
        self._r0 = r0
        self._f_ref = r_ref
        self._e_ref = None
        tol = self.atol + self.rtol * r_ref
        c0 = float(self._auto_c0() if self.c0 == "auto" else self.c0)
        path, its, retries, c, r, fade = [], 0, 0, c0, r0, self.fade
        attempts, final_its, final_errors = 0, 0, []
        while True:
            # pseudo-time steps until the residual (or c) has faded
            while c0 > 0 and c > 0 and r > tol:
                if len(path) >= self.max_pseudo_steps:
                    raise SolverError(
                        f"the regularisation did not fade in {self.max_pseudo_steps} pseudo-steps (c = {c:.3g} "
                        f"N/mm^3 = {c / c0:.3g} c0, |R| = {r:.3e} > {tol:.3e})"
                        + (f"; the final solve had failed: {final_errors[-1]}" if final_errors else ""))
                self.u_n.x.array[:] = u.x.array
                try:
                    its += self._solve(c, final=False)
                except SolverError as err:
                    its += self.problem.snes.getIterationNumber()
                    retries += 1
                    u.x.array[:] = self.u_n.x.array
                    if retries > self.max_pseudo_retries:
                        raise SolverError(f"pseudo-step {len(path) + 1} failed {retries} times (last with c = "
                                          f"{c:.3g} N/mm^3): {err}") from None
                    log.info("    pseudo-step %d with c = %.3g failed (%s); c x 10", len(path) + 1, c, err)
                    c *= 10.0
                    continue
                path.append(c)
                r_new = self.residual_norm()
                log.debug("    pseudo-step %d: c = %.3e, |R| = %.3e", len(path), c, r_new)
                # switched evolution relaxation, c_{j+1} = c_j |R_j| / |R_{j-1}|, and at least by the factor
                # `shrink` down after a pseudo-step that lowered the residual (at most 10x up at once)
                ratio = r_new / r if r > 0 else 0.0
                c *= min(ratio, self.shrink) if ratio < 1.0 else min(ratio, 10.0)
                r = r_new
                if r <= fade * (r0 if self.fade_reference == "start" else r_ref):
                    break
            # the final solve: c = 0 exactly, residual and energy criteria
            before = u.x.array.copy()
            attempts += 1
            try:
                final_its = self._solve(0.0, final=True)
                its += final_its
                break
            except SolverError as err:
                its += self.problem.snes.getIterationNumber()
                final_errors.append(str(err))
                if attempts > self.final_attempts or c0 == 0:
                    raise SolverError(
                        f"the final Newton solve without the regularisation failed ({attempts} attempts, after "
                        f"{len(path)} pseudo-steps, last c = {path[-1] if path else 0.0:.3g} N/mm^3): {err}") from None
                log.info("    final solve failed (%s); more pseudo-steps from c = %.3g", err, path[-1])
                u.x.array[:] = before
                r = self.residual_norm()
                c, fade = path[-1], fade * self.fade
        energy = self._energy
        if self.check is not None and not self.check_pseudo_steps:
            msg = self.check(u)
            if msg:
                raise SolverError(f"the equilibrium found fails the check: {msg}")
        r_final = self.residual_norm()  # re-assembled, without the term
        if not r_final <= tol:
            raise SolverError(f"the final state is not an equilibrium: |R| = {r_final:.3e} > {tol:.3e} "
                              f"without the regularisation")
        return QuasiStaticRecord(
            step=len(self.history) + 1, t=float(t_new), load=float(self.load_level(t_new)),
            level=self.describe(t_new), newton_iterations=int(its), final_newton_iterations=int(final_its),
            pseudo_steps=len(path), pseudo_retries=retries, final_attempts=attempts, cutbacks=cutbacks,
            residual=float(r_final), residual_tolerance=float(tol), energy=float(energy),
            energy_tolerance=float(self.energy_rtol), regularisation_initial=c0,
            regularisation_last=float(path[-1]) if path else 0.0, regularisation_final=float(self.c.value),
            regularisation_path=[float(x) for x in path], wall_time=time.perf_counter() - start)

    # -- driver ----------------------------------------------------------------------------------
    def run(self, on_step: Callable[[float, int], None] | None = None, converged_start: np.ndarray | None = None):
        """Step from t0 to t_end starting from the current u (see ``LoadStepper.run``); the history."""
        u = self.u
        steps = StepController(self.t0, self.t_end, self.dt0, self.dt_max, self.dt_min, self.growth,
                               self.easy_iterations)
        predictor = SecantPredictor(self.t0, u.x.array, converged_start)
        cutbacks = 0
        while not steps.done:
            t, t_new = steps.t, steps.next_time()
            converged_before = len(self.history) > 0 and bool(predictor.states)
            u.x.array[:] = predictor.predict(t_new, converged_before)
            self.set_load(t_new)
            try:
                rec = self._step(t_new, cutbacks, predictor.states[-1][1] if predictor.states else predictor.guess)
            except SolverError as err:
                cutbacks += 1
                log.info("  step %d to %s failed (%s); cutting back to dt = %.3g",
                         len(self.history) + 1, self.describe(t_new), err, 0.5 * (t_new - t))
                u.x.array[:] = predictor.last(converged_before)
                if not steps.cut_back(t_new - t):
                    self.set_load(t)
                    self.c.value = 0.0
                    u.x.array[:] = predictor.states[-1][1] if predictor.states else predictor.guess
                    raise SolverError(
                        f"quasi-static stepping failed at step {len(self.history) + 1}, {self.describe(t_new)} "
                        f"(last converged: {self.describe(t)}, {cutbacks} cut-backs, step size below "
                        f"dt_min = {self.dt_min:g}): {err}") from err
                continue
            predictor.add(t_new, u.x.array)
            self.history.append(rec)
            log.info("step %d: %s, %d pseudo-steps, %d Newton iterations, |R| = %.2e, %.2f s", rec.step,
                     rec.level, rec.pseudo_steps, rec.newton_iterations, rec.residual, rec.wall_time)
            if on_step is not None:
                on_step(t_new, rec.newton_iterations)
            steps.accept(t_new, rec.newton_iterations, cutbacks)
            cutbacks = 0
        return self.history

    def equilibrate(self, t: float) -> QuasiStaticRecord:
        """The static equilibrium at load level t from the current u (e.g. the end of a dynamic run):
        one load step of ``run`` (pseudo-steps, final solve, check) with the current u as its start
        and prediction, appended to the history. Raises SolverError (u back at the start then)."""
        start = self.u.x.array.copy()
        self.set_load(t)
        try:
            rec = self._step(t, 0, start)
        except SolverError as err:
            self.u.x.array[:] = start
            self.c.value = 0.0
            raise SolverError(f"no static equilibrium found from the current state at {self.describe(t)}: "
                              f"{err}") from err
        self.history.append(rec)
        log.info("equilibrium at %s: %d pseudo-steps, %d Newton iterations, |R| = %.2e, %.2f s", rec.level,
                 rec.pseudo_steps, rec.newton_iterations, rec.residual, rec.wall_time)
        return rec

    def history_records(self) -> list[dict]:
        """The per-step history as plain dicts (JSON-serialisable), for summary.json."""
        return [r.as_dict() for r in self.history]

    def destroy(self):
        self._prev_F.destroy(), self._prev_x.destroy()
        self.problem.destroy()
