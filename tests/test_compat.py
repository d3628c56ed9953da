"""``compat.clear_stale_jit_locks``: a compile that died does not break later runs.

FFCx claims a form by creating ``libffcx_*.c`` in the JIT cache and marks it done with
``.c.cached``; a run killed while compiling leaves the claim, and every later process that
needs that form waited for it and failed ("JIT compilation timed out": a run on Debian 12
failed so, on a claim left by a run killed hours before).
"""

from __future__ import annotations

import os
import time

import dolfinx.mesh
import pytest
import ufl
from mpi4py import MPI

from fenform import compat


def _claim(folder, name, age, done=False):
    path = folder / f"libffcx_forms_{name}.c"
    path.write_text("/* claimed */")
    if done:
        path.with_suffix(".c.cached").write_text("")
    t = time.time() - age
    os.utime(path, (t, t))
    return path


def test_only_old_claims_without_their_mark_are_removed(tmp_path):
    dead = _claim(tmp_path, "dead", 2 * compat.STALE_JIT_LOCK_AGE)
    busy = _claim(tmp_path, "busy", 5.0)  # another process compiling now
    done = _claim(tmp_path, "done", 2 * compat.STALE_JIT_LOCK_AGE, done=True)
    assert compat.clear_stale_jit_locks(tmp_path) == [dead]
    assert not dead.exists() and busy.exists() and done.exists()
    assert compat.clear_stale_jit_locks(tmp_path / "missing") == []


def test_a_form_whose_compile_died_compiles_again_once_cleared(tmp_path):
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 2, 2)
    V = compat.function_space(mesh, "Lagrange", 1)
    a = ufl.inner(ufl.TrialFunction(V), ufl.TestFunction(V)) * ufl.dx
    options = {"cache_dir": str(tmp_path), "timeout": 1}
    compat.form(a, options)
    (claim,) = tmp_path.glob("libffcx_forms_*.c")
    # the state a killed compile leaves: the claim, no module, no mark; and old
    for p in [*tmp_path.glob("libffcx_forms_*.so"), *tmp_path.glob("libffcx_forms_*.c.cached")]:
        p.unlink()
    t = time.time() - 2 * compat.STALE_JIT_LOCK_AGE
    os.utime(claim, (t, t))
    with pytest.raises((TimeoutError, RuntimeError), match="timed out|failed"):
        compat.form(a, options)  # FFCx waits for the dead compile
    assert compat.clear_stale_jit_locks(tmp_path) == [claim]
    compat.form(a, options)
    assert claim.with_suffix(".c.cached").exists()
