"""Every difference between the dolfinx versions fenform supports, in one place.

Supported: dolfinx 0.5.2 (Debian 12, UFL 2022.2, PETSc 3.18) and dolfinx 0.9.0
(Debian 13, UFL 2024.2, PETSc 3.22). Library code imports these helpers
instead of testing versions itself.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.geometry
import dolfinx.mesh
import numpy as np

DOLFINX_VERSION = tuple(int(p) for p in dolfinx.__version__.split(".")[:2])
NEW_API = DOLFINX_VERSION >= (0, 8)


def function_space(mesh, family: str, degree: int, shape: tuple[int, ...] | None = None):
    """A Lagrange/DG space, scalar (``shape=None``) or vector valued (``shape=(n,)``)."""
    if NEW_API:
        return dolfinx.fem.functionspace(mesh, (family, degree) if shape is None else (family, degree, shape))
    if shape is None:
        return dolfinx.fem.FunctionSpace(mesh, (family, degree))
    return dolfinx.fem.VectorFunctionSpace(mesh, (family, degree), dim=shape[0])


def petsc_vec(u: dolfinx.fem.Function):
    """The PETSc vector that wraps a Function's degrees of freedom."""
    return u.x.petsc_vec if NEW_API else u.vector


def interpolation_points(V) -> np.ndarray:
    pts = V.element.interpolation_points
    return pts() if callable(pts) else pts


def expression(expr, V) -> dolfinx.fem.Expression:
    """A compiled UFL expression evaluated at the interpolation points of V."""
    return dolfinx.fem.Expression(expr, interpolation_points(V))


def _default_rule(mesh, degree: int):
    """basix's default rule of ``degree`` on the mesh's cell: (cell type, points, weights)."""
    import basix

    cell = getattr(basix.CellType, cell_type_name(mesh))
    if NEW_API:
        points, weights = basix.make_quadrature(cell, degree)
    else:
        points, weights = basix.make_quadrature(basix.QuadratureType.Default, cell, degree)
    return cell, np.asarray(points), np.asarray(weights)


def quadrature_points(mesh, degree: int) -> np.ndarray:
    """The reference points (n, tdim) of basix's default rule of ``degree`` on the mesh's cell: the
    points FFCx integrates ``dx(metadata={"quadrature_degree": degree})`` with (FFCx 0.9: with
    its default ``sum_factorization=False``; with it on, quadrilaterals take a tensor ordering)."""
    return _default_rule(mesh, degree)[1]


def quadrature_space(mesh, degree: int, shape: tuple[int, ...] | None = None):
    """A space of values at the points of ``quadrature_points(mesh, degree)`` (one set per cell, in
    that order), scalar or vector valued; its Functions may only enter forms integrated with that rule."""
    if NEW_API:
        import basix.ufl

        cell, points, weights = _default_rule(mesh, degree)
        e = basix.ufl.quadrature_element(cell, value_shape=tuple(shape or ()), points=points, weights=weights,
                                         degree=degree)
        return dolfinx.fem.functionspace(mesh, e)
    import ufl

    if shape is None:
        e = ufl.FiniteElement("Quadrature", mesh.ufl_cell(), degree, quad_scheme="default")
    else:
        e = ufl.VectorElement("Quadrature", mesh.ufl_cell(), degree, dim=shape[0], quad_scheme="default")
    return dolfinx.fem.FunctionSpace(mesh, e)


def eval_expression(expr: dolfinx.fem.Expression, mesh, cells: np.ndarray) -> np.ndarray:
    """An Expression's values on ``cells``: (len(cells), num_points * value_size)."""
    cells = np.asarray(cells, dtype=np.int32)
    return expr.eval(mesh, cells) if NEW_API else expr.eval(cells)


def shared_facet_partitioner():
    """The cell partitioner that ghosts cells across process boundaries (shared facets).

    Interior-facet integrals (the bending energy's dS terms) need these ghosts
    in parallel. dolfinx 0.5.2 ghosts by default; 0.9 does not.
    """
    return dolfinx.mesh.create_cell_partitioner(dolfinx.mesh.GhostMode.shared_facet)


def model_to_mesh(model, comm, rank: int = 0, gdim: int = 3):
    """gmsh model (alive on ``rank``) -> (mesh, cell_tags, facet_tags), ghosted by shared facets."""
    from dolfinx.io import gmshio

    if NEW_API:
        out = gmshio.model_to_mesh(model, comm, rank, gdim=gdim, partitioner=shared_facet_partitioner())
    else:
        out = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    return out[0], out[1], out[2]


def bb_tree(mesh, tdim: int):
    if NEW_API:
        return dolfinx.geometry.bb_tree(mesh, tdim)
    return dolfinx.geometry.BoundingBoxTree(mesh, tdim)


def cells_containing(mesh, points: np.ndarray) -> np.ndarray:
    """For each point (n, 3), one local cell containing it, or -1 if none on this rank."""
    tree = bb_tree(mesh, mesh.topology.dim)
    candidates = dolfinx.geometry.compute_collisions(tree, points) if not NEW_API else \
        dolfinx.geometry.compute_collisions_points(tree, points)
    colliding = dolfinx.geometry.compute_colliding_cells(mesh, candidates, points)
    cells = np.full(len(points), -1, dtype=np.int32)
    for i in range(len(points)):
        links = colliding.links(i)
        if len(links) > 0:
            cells[i] = links[0]
    return cells


def _host_isa() -> str:
    """A short hash of this CPU's instruction-set flags (Linux /proc/cpuinfo; else the platform)."""
    import hashlib
    import platform

    flags = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), flags)
    except OSError:
        pass
    return hashlib.sha1(flags.encode()).hexdigest()[:12]


def _jit_compile_args() -> list[str]:
    """``FENFORM_JIT_CFLAGS`` (space-separated) if set, else -O3 for this CPU (see JIT_COMPILE_ARGS)."""
    env = os.environ.get("FENFORM_JIT_CFLAGS")
    if env is not None:
        return env.split()
    # FFCx keys its cache on the flags' text, not the CPU they resolve to: the define makes a
    # cache shared between machines (a network home, a copied cache) hold one build per CPU
    return ["-O3", "-march=native", "-ffp-contract=fast", "-g0", f"-DFENFORM_HOST_ISA={_host_isa()}"]


#: the C compiler's flags for every form's kernels (FFCx JIT; dolfinx's default is -O2 -g0):
#: -O3 with this CPU's own vector instructions (``benchmarks/bench_kernels.py``: the forming
#: scene's Ogden tangent in 0.7 of dolfinx's time, the matrices equal to 1e-15).
#: ``-ffp-contract=fast`` (fused multiply-adds) is GCC's default in its GNU C modes, the kernels'
#: arithmetic on Debian 12; FFCx 0.9 (Debian 13) compiles with ``-std=c17``, which turns it off,
#: and GCC 14 then takes ten times as long on the large tangents (docs/performance.md, "Form
#: compilation"). Set ``FENFORM_JIT_CFLAGS`` (e.g. "-O2 -g0") to choose others. The expressions
#: (``dolfinx.fem.Expression``: interpolation) keep dolfinx's defaults.
JIT_COMPILE_ARGS = _jit_compile_args()


#: s: an FFCx compile lock older than this with no finished module beside it was left by a compile
#: that died (the largest form here compiles in about a minute)
STALE_JIT_LOCK_AGE = 900.0


def jit_cache_dir() -> Path:
    """dolfinx's JIT cache folder (``~/.cache/fenics`` unless configured otherwise)."""
    import dolfinx.jit

    get = getattr(dolfinx.jit, "get_options", None) or dolfinx.jit.get_parameters  # 0.9 / 0.5.2
    return Path(get()["cache_dir"])


def clear_stale_jit_locks(cache_dir=None, older_than: float = STALE_JIT_LOCK_AGE) -> list[Path]:
    """Remove FFCx's compile locks left by compiles that died; returns the paths removed.

    FFCx claims a form by creating ``libffcx_*.c`` in the cache and marks it done with
    ``.c.cached``. A process killed while compiling leaves the claim without the mark, and every
    later process that needs the same form waits 10 s for it and fails ("JIT compilation timed
    out"). A claim without its mark older than ``older_than`` seconds is such a leftover. Run on
    import of this module, on every rank (a claim another rank removed first is skipped)."""
    folder = Path(cache_dir) if cache_dir is not None else jit_cache_dir()
    removed, now = [], time.time()
    try:
        claims = list(folder.glob("libffcx_*.c"))
    except OSError:
        return removed
    for claim in claims:
        try:
            if claim.with_suffix(".c.cached").exists() or now - claim.stat().st_mtime < older_than:
                continue
            claim.unlink()
        except OSError:  # gone meanwhile (another rank), or not ours to remove
            continue
        removed.append(claim)
    return removed


_cleared = clear_stale_jit_locks()
if _cleared:
    logging.getLogger("fenform").warning("removed %d stale JIT compile lock(s) from %s (a compile that died): %s",
                                         len(_cleared), _cleared[0].parent, ", ".join(p.name for p in _cleared))


def form(expr, jit_options: dict | None = None):
    """Compile a UFL form (or a list of forms), with ``JIT_COMPILE_ARGS`` unless ``jit_options``
    gives its own ``cffi_extra_compile_args``."""
    options = {"cffi_extra_compile_args": list(JIT_COMPILE_ARGS), **(jit_options or {})}
    return dolfinx.fem.form(expr, jit_options=options) if NEW_API else \
        dolfinx.fem.form(expr, jit_params=options)


def create_matrix(a):
    return dolfinx.fem.petsc.create_matrix(a)


def create_vector(L):
    return dolfinx.fem.petsc.create_vector(L)



def num_global_dofs(V) -> int:
    return V.dofmap.index_map.size_global * V.dofmap.index_map_bs


def cell_type_name(mesh) -> str:
    return mesh.topology.cell_type.name



def geometry_dofmap(mesh) -> np.ndarray:
    """(num_cells, nodes_per_cell) geometry node indices into mesh.geometry.x."""
    dm = mesh.geometry.dofmap
    if isinstance(dm, np.ndarray):
        return dm
    n = mesh.topology.index_map(mesh.topology.dim).size_local + mesh.topology.index_map(mesh.topology.dim).num_ghosts
    return dm.array.reshape(n, -1)


def dofmap_array(V) -> np.ndarray:
    """(num_cells, dofs_per_cell) block dof indices of a function space."""
    dm = V.dofmap.list
    if isinstance(dm, np.ndarray):
        return dm
    n = V.mesh.topology.index_map(V.mesh.topology.dim).size_local + \
        V.mesh.topology.index_map(V.mesh.topology.dim).num_ghosts
    return dm.array.reshape(n, -1)


def create_triangle_mesh(comm, cells: np.ndarray, points: np.ndarray):
    """A straight-sided (P1) triangle mesh from cells/points (give them on rank 0, empty elsewhere).

    gdim = points.shape[1]: 2 for a flat sheet, 3 for a surface in space. dolfinx 0.5.2
    needs a UFL cell that knows its geometric dimension, 0.9 a basix.ufl element.
    """
    import ufl

    gdim = points.shape[1]
    if NEW_API:
        import basix.ufl

        domain = ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(gdim,)))
    else:
        cell = ufl.Cell("triangle", geometric_dimension=gdim)
        domain = ufl.Mesh(ufl.VectorElement("Lagrange", cell, 1, dim=gdim))
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    if NEW_API:
        return dolfinx.mesh.create_mesh(comm, cells, points, domain, partitioner=shared_facet_partitioner())
    return dolfinx.mesh.create_mesh(comm, cells, points, domain)


def enable_manifold_hessians():
    """Let FFCx 0.5 compile second derivatives on manifold meshes (tdim 2 in 3D).

    FFCx 0.5 counts reference-cell derivatives with the *geometric*
    dimension, so a second derivative on a surface mesh reads the basix table
    of the wrong derivative, or fails to compile ("index 7 is out of bounds");
    later FFCx (0.9) count with the topological dimension. This patches that
    table lookup; it is idempotent and a no-op on the new API. Call it before
    compiling forms with grad(grad(u)) on a surface (``fenform.bending`` does).
    """
    if NEW_API:
        return
    import ffcx.ir.elementtables as et

    if getattr(et, "_fenform_manifold_fix", False):
        return
    original = et.get_modified_terminal_element

    def get_modified_terminal_element(mt):
        res = original(mt)
        if res is None:
            return res
        tdim = mt.terminal.ufl_domain().topological_dimension()
        ld = tuple(res.local_derivatives)
        if len(ld) > tdim and not any(ld[tdim:]):
            res = res._replace(local_derivatives=ld[:tdim])
        return res

    et.get_modified_terminal_element = get_modified_terminal_element
    et._fenform_manifold_fix = True


def read_from_msh(path, comm, rank: int = 0, gdim: int = 3):
    """(mesh, cell_tags, facet_tags) from a gmsh .msh file read on ``rank`` (gmshio.read_from_msh).

    dolfinx 0.5.2's ``gmshio.read_from_msh`` is broken (it returns an undefined
    name on the reading rank), so there the file is merged into a gmsh model and
    passed to ``model_to_mesh``, which is what the later versions do.
    """
    if NEW_API:
        from dolfinx.io import gmshio

        out = gmshio.read_from_msh(str(path), comm, rank, gdim=gdim, partitioner=shared_facet_partitioner())
        return out[0], out[1], out[2]
    import gmsh

    if comm.rank == rank:
        gmsh.initialize()
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("Mesh from file")
        gmsh.merge(str(path))
    try:
        return model_to_mesh(gmsh.model if comm.rank == rank else None, comm, rank, gdim=gdim)
    finally:
        if comm.rank == rank:
            gmsh.finalize()


def bc_dofs(bc) -> np.ndarray:
    """Local (unrolled by the block size, ghosts included) dof indices of a Dirichlet condition."""
    dofs = bc.dof_indices()
    if isinstance(dofs, tuple):
        dofs = dofs[0]
    return np.asarray(dofs, dtype=np.int32)
