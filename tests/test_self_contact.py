"""Self-contact of a sheet (fenform.contact.SelfContact): a patch test with a closed form,
the tangent against differences, the exclusion of the sheet's own neighbours, bad input.

The patch: one flat mesh of two identical square patches 10 mm apart (not neighbours), the
second moved onto the first, 0.59 mm above it (a fold's two walls). The lower is clamped; the upper, held in its plane, is pushed down by a dead
load q per area. Every upper node then rests on the node below it (no other node within the
contact distance r), and the pair pressure k ramp((r - d)/2) balances q: d = r - 2 s with
ramp(s) = q/k, s = q/k + eps/2 (the ramp's linear branch), at every node exactly.
"""

from __future__ import annotations

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fenform import compat
from fenform.contact import SelfContact
from fenform.kinematics import Sheet
from fenform.materials import Ogden
from fenform.solvers import NonlinearProblem

N, SHIFT, GAP0 = 4, 10.0, 0.59  # cells per side (unit spacing), patch offset, initial gap (mm)


def _two_patches(comm):
    """Two N x N patches of unit cells (right triangles) side by side in the plane, SHIFT apart
    (one flat mesh, as the forming scene's stack)."""
    if comm.rank == 0:
        g = np.arange(N + 1, dtype=float)
        X, Y = np.meshgrid(g, g, indexing="ij")
        plane = np.column_stack([X.ravel(), Y.ravel()])
        idx = np.arange((N + 1) ** 2).reshape(N + 1, N + 1)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        tri = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
        m = len(plane)
        points = np.vstack([plane, plane + [SHIFT, 0.0]])
        cells = np.vstack([tri, tri + m])
    else:
        points, cells = np.zeros((0, 2)), np.zeros((0, 3), dtype=np.int64)
    return compat.create_triangle_mesh(comm, cells, points)


@pytest.fixture(scope="module")
def patches(comm):
    return _two_patches(comm)


def _fold(mesh, degree=1):
    """A sheet on the two patches, the second moved onto the first, GAP0 above it."""
    sheet = Sheet(mesh, degree=degree)
    second = lambda x: x[0] > 0.5 * SHIFT  # noqa: E731
    sheet.u.interpolate(lambda x: np.vstack([np.where(second(x), -SHIFT, 0.0), 0 * x[0],
                                             np.where(second(x), GAP0, 0.0)]))
    return sheet


def _bcs(sheet):
    """Lower patch clamped; upper patch held in its plane (free along z; u_x = -SHIFT)."""
    mesh = sheet.mesh
    mesh.topology.create_connectivity(0, 2)
    low = dolfinx.mesh.locate_entities(mesh, 0, lambda x: x[0] < 0.5 * SHIFT)
    up = dolfinx.mesh.locate_entities(mesh, 0, lambda x: x[0] > 0.5 * SHIFT)
    bcs = []
    for i in range(3):
        bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), dolfinx.fem.locate_dofs_topological(sheet.V.sub(i), 0, low),
                                           sheet.V.sub(i)))
    for i, value in ((0, -SHIFT), (1, 0.0)):
        bcs.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(value),
                                           dolfinx.fem.locate_dofs_topological(sheet.V.sub(i), 0, up), sheet.V.sub(i)))
    return bcs


def _stretched_bcs(sheet, stretch):
    """Both patches stretched in their plane by ``stretch`` (each node of the upper one stays over its
    twin); the lower clamped so, the upper free along z only. Every dof of a patch, P2 midpoints too."""
    second = lambda x: x[0] > 0.5 * SHIFT  # noqa: E731
    bcs = []
    for i, patch in ((0, lambda x: ~second(x)), (1, lambda x: ~second(x)), (2, lambda x: ~second(x)),
                     (0, second), (1, second)):
        Vi, _ = sheet.V.sub(i).collapse()
        g = dolfinx.fem.Function(Vi)
        if i == 0:
            g.interpolate(lambda x: np.where(second(x), -SHIFT + stretch * (x[0] - SHIFT), stretch * x[0]))
        elif i == 1:
            g.interpolate(lambda x: stretch * x[1])
        dofs = dolfinx.fem.locate_dofs_geometrical((sheet.V.sub(i), Vi), patch)
        bcs.append(dolfinx.fem.dirichletbc(g, dofs, sheet.V.sub(i)))
    return bcs


@pytest.mark.parametrize("exact", [False, True])
def test_patch_rests_on_the_other_wall_at_the_closed_form_gap(patches, exact):
    sheet = _fold(patches)
    r, k, eps, q = 0.6, 10.0, 0.004, 0.05
    # reach x spacing (about 0.1 mm) is below the thickness: r = 0.6 mm at every node
    contact = SelfContact(sheet, k, reach=0.1, thickness=r, smoothing=eps)
    assert contact.nodes_in_contact() == 2 * (N + 1) ** 2  # 0.59 < r: every node of both patches
    v = ufl.TestFunction(sheet.V)
    load = ufl.as_vector([0.0, 0.0, -q])
    F = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) - ufl.dot(load, v) * sheet.dx \
        + contact.residual(v)
    problem = NonlinearProblem(F, sheet.u, _bcs(sheet), prefix="self_contact_patch_", update=contact.update,
                               jacobian_terms=contact.add_jacobian if exact else None,
                               options={"snes_atol": 1e-13, "snes_rtol": 0.0, "snes_max_it": 60})
    its = problem.solve()
    if exact:  # the pair coupling in the matrix: Newton, quadratic (the ramp's quadratic start, then linear)
        assert its <= 4
    else:  # the lower wall is held: the midpoint tangent is twice the true one, Newton contracts by 1/2
        assert 30 <= its <= 45  # 40 measured
    x = contact.points.x.array.reshape(-1, 3)[: contact.num_owned]
    top = x[:, 2] > 0.25
    d_exact = r - 2 * (q / k + eps / 2)
    assert np.allclose(x[top, 2], d_exact, rtol=0, atol=1e-11)
    assert np.allclose(x[~top, 2], 0.0, atol=1e-14)
    # the upper nodes' pressure is q; the lower ones carry the same (their Dirichlet rows drop it)
    f = contact.force.x.array.reshape(-1, 3)[: contact.num_owned]
    assert np.allclose(f[top], [0.0, 0.0, q], rtol=0, atol=1e-11)
    assert np.allclose(f[~top], [0.0, 0.0, -q], rtol=0, atol=1e-11)
    assert contact.max_overlap() == pytest.approx(q, rel=1e-9)
    box = contact.region()  # both patches, over each other
    assert np.allclose(box, [0.0, N, 0.0, N, 0.0, d_exact], atol=1e-9)
    assert np.allclose(contact.output_fields().x.array[: contact.num_owned], q, rtol=1e-9)
    problem.destroy()


@pytest.mark.parametrize("shift", [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.3, -0.7, 0.2)])
def test_nodewise_tangent_is_the_derivative_with_the_midpoints_held(patches, shift):
    """Both walls moved symmetrically (+delta e up, -delta e down) keep every pair's midpoint:
    then f(delta) - f(-delta) = 2 K delta e to O(delta^3), normal and sliding directions."""
    sheet = _fold(patches)
    contact = SelfContact(sheet, 10.0, reach=0.1, thickness=0.6, smoothing=0.004)
    e = np.asarray(shift) / np.linalg.norm(shift)
    X = contact.points.x.array.reshape(-1, 3)
    sign = np.where(X[:, 2] > 0.25, 1.0, -1.0)

    u0 = sheet.u.x.array.copy()

    def f_at(delta):
        sheet.u.x.array[:] = u0 + (sign[:, None] * delta * e[None, :]).reshape(-1)
        contact.update(sheet.u)
        return contact.force.x.array.reshape(-1, 3).copy(), contact.stiffness_matrix.x.array.reshape(-1, 3, 3).copy()

    f0, K0 = f_at(0.0)
    for delta in (1e-4, 1e-5):
        fp, _ = f_at(delta)
        fm, _ = f_at(-delta)
        df = (fp - fm) / (2 * delta)
        Ke = np.einsum("nab,b->na", K0, e) * sign[:, None]
        assert np.max(np.abs(df - Ke)) < 1e-6 * max(np.max(np.abs(Ke)), 1.0)


@pytest.mark.parametrize("c, touches", [(1.0, False), (0.7, False), (0.5, True)])
@pytest.mark.parametrize("degree", [1, 2])
def test_a_compressed_sheet_touches_itself_below_one_over_exclude(comm, c, touches, degree):
    """A flat sheet compressed uniformly by c: nodes at least exclude x r apart in the reference
    (here 1.6 x 1.5 mm on a 1 mm grid) come within r only where c < 1/1.6; its own neighbours,
    within r from the start, never count (P2: the vertices, 1 mm apart as for P1)."""
    mesh = dolfinx.mesh.create_rectangle(comm, [np.array([0.0, 0.0]), np.array([6.0, 6.0])], [6, 6])
    sheet = Sheet(mesh, degree=degree)
    sheet.u.interpolate(lambda x: np.vstack([(c - 1) * x[0], (c - 1) * x[1], 0 * x[0]]))
    contact = SelfContact(sheet, 1.0, thickness=1.5, exclude=1.6)
    assert (contact.nodes_in_contact() > 0) == touches
    assert (contact.region() is not None) == touches


@pytest.mark.parametrize("kw, word", [({"stiffness": 0.0}, "stiffness"), ({"reach": -1.0}, "reach"),
                                      ({"exclude": 0.9}, "exclude"), ({"thickness": -0.1}, "thickness"),
                                      ({"smoothing": float("nan")}, "smoothing"), ({"skin": -0.1}, "skin"),
                                      ({"skin": 0.7}, "skin")])
def test_bad_parameters_are_refused_by_name(unit_square, kw, word):
    args = {"stiffness": 1.0, **kw}
    with pytest.raises(ValueError, match=word):
        SelfContact(Sheet(unit_square), **args)


def test_quadrilateral_sheets_are_refused(comm):
    quads = dolfinx.mesh.create_unit_square(comm, 2, 2, dolfinx.mesh.CellType.quadrilateral)
    with pytest.raises(ValueError, match="triangle"):
        SelfContact(Sheet(quads), 1.0)


def _p2_stretched_fold(patches, k, r, eps, stretch):
    sheet = _fold(patches, degree=2)
    contact = SelfContact(sheet, k, reach=0.1, thickness=r, smoothing=eps)
    second = lambda x: x[0] > 0.5 * SHIFT  # noqa: E731
    sheet.u.interpolate(lambda x: np.vstack([np.where(second(x), -SHIFT + stretch * (x[0] - SHIFT), stretch * x[0]),
                                             stretch * x[1], np.where(second(x), GAP0, 0.0)]))
    return sheet, contact, _stretched_bcs(sheet, stretch)


def test_p2_walls_hold_under_a_consistent_load(patches):
    """The same P2 fold under a consistent load q (``dx_load``: on a flat P2 triangle all of it on
    the edges' midpoints, which have no self-contact force): the vertices carry the whole load
    (their forces f_i A_i sum to q x the patch's area, to 1e-10), the midpoints sag between them
    (the documented limitation) and the walls do not cross."""
    r, k, eps, q = 0.6, 10.0, 0.004, 0.05
    sheet, contact, bcs = _p2_stretched_fold(patches, k, r, eps, 0.05)
    v = ufl.TestFunction(sheet.V)
    F = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) + q * v[2] * sheet.dx_load \
        + contact.residual(v)
    problem = NonlinearProblem(F, sheet.u, bcs, prefix="self_contact_p2_load_", update=contact.update,
                               jacobian_terms=contact.add_jacobian,
                               options={"snes_atol": 1e-12, "snes_rtol": 0.0, "snes_max_it": 40})
    problem.solve()
    comm = patches.comm
    n = contact.num_owned
    x = contact.points.x.array.reshape(-1, 3)[:n]
    top = x[:, 2] > 0.1
    vertex = np.zeros(len(contact._global), bool)
    vertex[contact._vertices] = True
    vertex = vertex[:n]
    fz = contact.force.x.array.reshape(-1, 3)[:n, 2]
    total = comm.allreduce(float(np.sum(fz[top] * contact._area[top])), op=MPI.SUM)
    assert total == pytest.approx(q * N * N, rel=1e-10)
    lowest = comm.allreduce(float(x[top, 2].min()) if top.any() else np.inf, op=MPI.MIN)
    lowest_vertex = comm.allreduce(float(x[top & vertex, 2].min()) if (top & vertex).any() else np.inf, op=MPI.MIN)
    highest_mid = comm.allreduce(float(x[top & ~vertex, 2].max()) if (top & ~vertex).any() else -np.inf,
                                 op=MPI.MAX)
    assert comm.allreduce(int(np.count_nonzero(top)), op=MPI.SUM) == (2 * N + 1) ** 2  # no node fell through
    assert lowest > 0.3  # the walls do not cross
    assert highest_mid < lowest_vertex  # the midpoints sag between the vertices
    problem.destroy()


def test_p2_patch_rests_on_its_vertices_at_the_closed_form_gap(patches):
    """P2: the contact points are the vertices. Both patches stretched by 5 % in their plane (the
    tension carries the edges' midpoint nodes, which have no contact force), the upper one pushed
    down by q at its vertices (the vertex rule): every vertex rests at the closed-form gap, the
    midpoints on the flat patch between them, and the vertex pressure is q exactly."""
    r, k, eps, q = 0.6, 10.0, 0.004, 0.05
    sheet, contact, bcs = _p2_stretched_fold(patches, k, r, eps, 0.05)
    assert contact.nodes_in_contact() == 2 * (N + 1) ** 2  # the vertices of both patches, no midpoint
    v = ufl.TestFunction(sheet.V)
    F = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) + q * v[2] * contact.dx + contact.residual(v)
    problem = NonlinearProblem(F, sheet.u, bcs, prefix="self_contact_p2_patch_", update=contact.update,
                               jacobian_terms=contact.add_jacobian,
                               options={"snes_atol": 1e-13, "snes_rtol": 0.0, "snes_max_it": 30})
    assert problem.solve() <= 8
    x = contact.points.x.array.reshape(-1, 3)[: contact.num_owned]
    top = x[:, 2] > 0.25
    d_exact = r - 2 * (q / k + eps / 2)
    assert np.allclose(x[top, 2], d_exact, rtol=0, atol=1e-10)  # vertices and midpoints alike
    f = contact.force.x.array.reshape(-1, 3)[: contact.num_owned]
    on_vertex = np.linalg.norm(f, axis=1) > 0
    n_vertex = patches.comm.allreduce(int(np.count_nonzero(on_vertex & top)), op=MPI.SUM)
    assert n_vertex == (N + 1) ** 2  # every upper vertex pushed, no midpoint
    assert np.allclose(f[on_vertex & top], [0.0, 0.0, q], rtol=0, atol=1e-10)
    problem.destroy()


@pytest.mark.parametrize("degree", [1, 2])
def test_assembled_tangent_with_the_pair_coupling_is_the_derivative(patches, degree):
    """Both walls free, moved by a random field: J du = (R(u + t du) - R(u - t du)) / 2t to O(t^2).
    Every pair stays on the ramp's smooth quadratic start (overlap 0.005 +- 0.002 mm, eps = 0.02)."""
    sheet = _fold(patches, degree)
    contact = SelfContact(sheet, 10.0, reach=0.1, thickness=0.6, smoothing=0.02)
    v = ufl.TestFunction(sheet.V)
    F = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) + contact.residual(v)
    problem = NonlinearProblem(F, sheet.u, [], prefix="self_contact_taylor_", update=contact.update,
                               jacobian_terms=contact.add_jacobian)
    rng = np.random.default_rng(7)
    sheet.u.x.array[:] += 5e-4 * rng.standard_normal(sheet.u.x.array.shape)  # a generic overlap
    sheet.u.x.scatter_forward()
    x0 = compat.petsc_vec(sheet.u).copy()
    du = x0.duplicate()
    du.setArray(rng.standard_normal(du.getLocalSize()))
    du.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    problem._residual(problem.snes, x0, problem.b)
    problem._jacobian(problem.snes, x0, problem.A, problem.A)
    Jdu = x0.duplicate()
    problem.A.mult(du, Jdu)
    errors = []
    for t in (1e-4, 5e-5):
        res = []
        for sgn in (1, -1):
            x = x0.copy()
            x.axpy(sgn * t, du)
            problem._residual(problem.snes, x, problem.b)
            res.append(problem.b.copy())
        diff = (res[0] - res[1]) / (2 * t)
        errors.append((diff - Jdu).norm() / Jdu.norm())
    assert errors[0] < 1e-5 and errors[1] < errors[0] / 3, errors  # measured 2.5e-6, 6.2e-7  # second order, no pair left out
    problem.destroy()


@pytest.mark.skipif(MPI.COMM_WORLD.size == 1, reason="needs a rank without pairs beside one with them")
def test_the_coupling_is_added_when_only_some_ranks_have_pairs(patches, comm):
    """add_jacobian takes part in the matrix's collective flush on every rank (a rank without
    pairs used to return early and the other hung, found in the forming scene on 2 ranks)."""
    sheet = _fold(patches)
    contact = SelfContact(sheet, 10.0, reach=0.1, thickness=0.6)
    v = ufl.TestFunction(sheet.V)
    problem = NonlinearProblem(contact.residual(v), sheet.u, _bcs(sheet), prefix="self_contact_ranks_",
                               update=contact.update, jacobian_terms=contact.add_jacobian)
    x = compat.petsc_vec(sheet.u).copy()
    if comm.rank > 0:
        contact._pairs = (np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3, 3)))
    problem._jacobian(problem.snes, x, problem.A, problem.A)
    assert problem.A.norm() > 0
    problem.destroy()


def test_the_candidate_list_gives_the_pairs_of_a_fresh_search(patches):
    """The pairs come from a Verlet list (the k-d tree searched for pairs closer than (1 + skin)
    r_ij, again only once a vertex i has moved more than skin r_i / 2): along a random walk of both
    patches towards and past each other (each by half of a step of 0.2 mm, every node jittered by
    0.01 mm; pairs made and broken) the forces, pairs and assembled tangents are those of a contact
    that searches at every update (skin 0), and the list was searched again, fewer times."""
    k, r = 1.0, 0.9
    walkers = []
    for skin in (0.5, 0.0):
        sheet = _fold(patches)
        walkers.append((sheet, SelfContact(sheet, k, reach=r, smoothing=0.05, skin=skin)))
    problems = []
    for sheet, sc in walkers:
        v = ufl.TestFunction(sheet.V)
        problems.append(NonlinearProblem(sc.residual(v), sheet.u, [], prefix=f"self_contact_walk{len(problems)}_",
                                         jacobian_terms=sc.add_jacobian))
    rng = np.random.default_rng(7)
    up = walkers[0][0].V.tabulate_dof_coordinates()[:, 0] > 0.5 * SHIFT
    touched = set()
    for step in range(25):
        move = rng.normal(scale=0.2 / np.sqrt(3), size=3) * np.array([1.0, 1.0, 0.5])
        jitter = rng.normal(scale=0.01, size=walkers[0][0].u.x.array.shape).reshape(-1, 3)
        for sheet, sc in walkers:
            u = sheet.u.x.array.reshape(-1, 3)
            u[up] += 0.5 * move
            u[~up] -= 0.5 * move
            u += jitter  # (ghosts alike: the same generator on every rank, one layout)
            sheet.u.x.scatter_forward()
            sc.update(sheet.u)
        (_, a), (_, b) = walkers
        np.testing.assert_array_equal(a.force.x.array, b.force.x.array)
        np.testing.assert_array_equal(a.stiffness_matrix.x.array, b.stiffness_matrix.x.array)
        for pa, pb in zip(a._pairs, b._pairs):
            np.testing.assert_array_equal(pa, pb)
        touched.add(a.nodes_in_contact())
        # and so are the assembled tangents (with the pairs' coupling)
        for pr in problems:
            x = compat.petsc_vec(pr.u).copy()
            pr._jacobian(pr.snes, x, pr.A, pr.A)
        D = problems[1].A.copy()
        D.axpy(-1.0, problems[0].A, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        assert D.norm() <= 1e-14 * problems[1].A.norm()
    (_, a), (_, b) = walkers
    assert len(touched) > 1, touched  # the walk made and broke pairs
    assert 1 < a.searches < b.searches == b.updates, (a.searches, b.searches, b.updates)
    for pr in problems:
        pr.destroy()


def test_the_candidate_list_is_searched_again_in_time(patches):
    """The bound of the Verlet list is tight: the patches 1.5 mm apart (beyond (1 + skin) r = 1.35 mm:
    no candidates), then each moved 0.31 mm towards the other (0.88 mm apart, within r = 0.9 mm:
    every twin pair in contact). Each moved more than skin r / 2 = 0.225 mm, so the list is searched
    again and the forces are those of a search at every update (a rule of skin r would have kept
    the empty list: no force)."""
    up = None
    walkers = []
    for skin in (0.5, 0.0):
        sheet = _fold(patches)
        if up is None:
            up = sheet.V.tabulate_dof_coordinates()[:, 0] > 0.5 * SHIFT
        sheet.u.x.array.reshape(-1, 3)[up, 2] = 1.5
        sc = SelfContact(sheet, 1.0, reach=0.9, smoothing=0.05, skin=skin)
        assert sc.nodes_in_contact() == 0
        walkers.append((sheet, sc))
    for sheet, sc in walkers:
        u = sheet.u.x.array.reshape(-1, 3)
        u[up, 2] -= 0.31
        u[~up, 2] += 0.31
        sc.update(sheet.u)
    (_, a), (_, b) = walkers
    assert a.searches == 2
    assert a.nodes_in_contact() == 2 * (N + 1) ** 2
    np.testing.assert_array_equal(a.force.x.array, b.force.x.array)


@pytest.mark.parametrize("clamped", [False, True])
def test_the_tangents_pattern_grows_by_the_whole_candidate_list_at_once(patches, comm, clamped):
    """The first pair outside the matrix's sparsity gives every candidate pair of the Verlet list
    its (zero) block: the upper patch 0.8 mm above the lower (candidates: (1 + skin) r = 0.9 mm;
    no pairs: r = 0.6 mm), then 0.5 mm above it over x < 1.5 (pairs). Its 2 (N + 1)^2 twin pairs, both
    directions, add 9 entries each at once; when every twin then touches, the pattern (and so
    the symbolic factorisation) stays. ``clamped`` (the lower patch clamped, the upper held in its
    plane): the Dirichlet rows get no blocks, so only the upper nodes' z rows do, 3 entries a twin."""
    sheet = _fold(patches)
    X = sheet.V.tabulate_dof_coordinates()
    up = X[:, 0] > 0.5 * SHIFT
    uz = sheet.u.x.array.reshape(-1, 3)
    uz[up, 2] = 0.8
    contact = SelfContact(sheet, 10.0, reach=0.1, thickness=0.6, smoothing=0.004)
    v = ufl.TestFunction(sheet.V)
    F = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v) + contact.residual(v)
    problem = NonlinearProblem(F, sheet.u, _bcs(sheet) if clamped else [], prefix="self_contact_pattern_",
                               update=contact.update, jacobian_terms=contact.add_jacobian)
    grown = 3 * (N + 1) ** 2 if clamped else 9 * 2 * (N + 1) ** 2
    x = compat.petsc_vec(sheet.u).copy()
    problem._jacobian(problem.snes, x, problem.A, problem.A)  # the mesh's pattern only: no pairs yet
    assert contact.nodes_in_contact() == 0
    mesh_nz = problem.A.getInfo()["nz_used"]
    uz[up, 2] = np.where(X[up, 0] - SHIFT < 1.5, 0.5, 0.8)
    sheet.u.x.scatter_forward()
    contact.update(sheet.u)
    assert 0 < contact.nodes_in_contact() < 2 * (N + 1) ** 2
    problem._jacobian(problem.snes, x, problem.A, problem.A)
    assert problem.A.getInfo()["nz_used"] == mesh_nz + grown
    uz[up, 2] = 0.5
    sheet.u.x.scatter_forward()
    contact.update(sheet.u)
    assert contact.nodes_in_contact() == 2 * (N + 1) ** 2
    problem._jacobian(problem.snes, x, problem.A, problem.A)
    assert problem.A.getInfo()["nz_used"] == mesh_nz + grown
    problem.destroy()


def test_nodal_contacts_give_the_residual_and_tangent_of_the_separate_forms(patches):
    """``NodalContacts``: the fold's self-contact, a curved tool (its normal turning, smoothed ramp) and
    a plane (closed form, plain ramp) as one node-wise term assemble the residual and tangent of
    the three forms side by side, to round-off; every contact carries force at some nodes."""
    from fenform.contact import NodalContacts, PenaltyContact
    from fenform.tools import GraphTool, Offset, Plane

    sheet = _fold(patches)
    rng = np.random.default_rng(3)
    sheet.u.x.array[:] += 5e-4 * rng.standard_normal(sheet.u.x.array.shape)  # no symmetry to hide a slip
    sheet.u.x.scatter_forward()
    fold = SelfContact(sheet, 10.0, reach=0.1, thickness=0.6, smoothing=0.02)
    # a bowl under the lower wall (it dips 0.03 mm into its offset surface at the patch's centre)
    # and a tilted plane cutting the upper wall's corner
    bowl = Offset(GraphTool(lambda x, y: (0.01 * ((x - 2) ** 2 + (y - 2) ** 2) - 0.53,
                                          np.stack([0.02 * (x - 2), 0.02 * (y - 2)], -1)), name="bowl"), 0.5)
    tools = [PenaltyContact(sheet, bowl, 5.0, smoothing=0.01, curvature=True),
             PenaltyContact(sheet, Plane(point=(3.5, 0.0, 0.0), normal=(-1.0, 0.0, 0.2)), 5.0)]
    nodal = NodalContacts(tools, fold)
    assert fold.nodes_in_contact() > 0 and all(c.max_penetration() > 0 for c in tools)
    v = ufl.TestFunction(sheet.V)
    rest = ufl.derivative(Ogden().energy(sheet) * sheet.dx, sheet.u, v)
    separate = rest + sum((c.residual(v) for c in tools), fold.residual(v))
    results = []
    for F in (separate, rest + nodal.residual(v)):
        b = dolfinx.fem.petsc.assemble_vector(compat.form(F))
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        A = dolfinx.fem.petsc.assemble_matrix(compat.form(ufl.derivative(F, sheet.u, ufl.TrialFunction(sheet.V))))
        A.assemble()
        results.append((b, A))
    (b1, A1), (b2, A2) = results
    # the contacts' share, against which the round-off is measured
    b0 = dolfinx.fem.petsc.assemble_vector(compat.form(nodal.residual(v)))
    b0.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    assert b0.norm() > 1e-3 * b2.norm()
    b1.axpy(-1.0, b2)
    A1.axpy(-1.0, A2)
    assert b1.norm() <= 1e-12 * b0.norm() and A1.norm() <= 1e-12 * A2.norm(), (b1.norm(), A1.norm())
    for o in (b0, b1, b2, A1, A2):
        o.destroy()


def test_nodal_contacts_refuse_p2_sheets_and_other_contacts(patches):
    from fenform.contact import NodalContacts, PenaltyContact
    from fenform.tools import Plane

    p2 = Sheet(patches, degree=2)
    with pytest.raises(ValueError, match="P1 triangle"):
        NodalContacts([PenaltyContact(p2, Plane(), 1.0)])
    with pytest.raises(ValueError, match="PenaltyContact"):
        NodalContacts([object()])
    with pytest.raises(ValueError, match="at least one"):
        NodalContacts([])


def test_the_search_by_classes_of_the_contact_distance_finds_every_candidate(comm):
    """On the forming scene's graded chamber sheet (h = 16 mm over the preform, 2.5 h at the rim: r in
    three classes) folded over onto itself, the candidate pairs of a k-d search by classes are those
    of a brute-force search over all vertex pairs (d < (1 + skin) r_ij, reference distance at least
    exclude r_ij)."""
    from fenform import meshing
    from fenform.mould import TwistedPlate
    from fenform.forming import preform_outline

    plate = TwistedPlate()
    md = meshing.chamber_sheet(plate.chamber_bounds, preform_outline(plate, 10.0), 16.0, comm)
    sheet = Sheet(md.mesh)
    x_mid = 0.5 * (plate.chamber_bounds[0] + plate.chamber_bounds[1])
    # the half beyond x_mid laid back over the other, 3 mm above it (a fold along x = x_mid)
    sheet.u.interpolate(lambda x: np.vstack([np.where(x[0] > x_mid, 2 * (x_mid - x[0]), 0.0), 0 * x[0],
                                             np.where(x[0] > x_mid, 3.0, 0.0)]))
    sc = SelfContact(sheet, 1.0, reach=1.0, thickness=0.5)
    assert len(sc._class_radius) >= 3, sc._class_radius
    x = sc.points.x.array.reshape(-1, 3)
    x_all = sc._gather_owned(x)
    sc._candidates(x, x_all)
    i, j, _ = sc._cand
    found = set(zip(sc._global[i].tolist(), j.tolist()))
    # brute force: every local vertex against every vertex
    vl, va = sc._vertices, sc._vertices_all
    gi = sc._global[vl]
    d = np.linalg.norm(x[vl][:, None, :] - x_all[va][None, :, :], axis=2)
    r_ij = 0.5 * (sc.radius_all[gi][:, None] + sc.radius_all[va][None, :])
    D = np.linalg.norm(sc.X_all[gi][:, None, :] - sc.X_all[va][None, :, :], axis=2)
    a, b = np.nonzero((d < (1 + sc.skin) * r_ij) & (D >= sc.exclude * r_ij) & (gi[:, None] != va[None, :]))
    expected = set(zip(gi[a].tolist(), va[b].tolist()))
    assert comm.allreduce(len(expected), op=MPI.SUM) > 100  # the fold's pairs
    assert found == expected, (len(found - expected), len(expected - found))
