"""Rigid tools (fenform.tools): signed gap and outward normal of analytic and meshed tools.

* bad point arrays and tool parameters refused;
* ``Plane``, ``Sphere``, ``Cylinder``: points at known signed distances; ``HeightField``: a bump
  against dense sampling, exact within reach of surface points, a steep slope;
* ``GraphTool``: exact on planes, second order in the gap on a sphere; its linearisation (the
  projected gap's gradient), the closed-form normal gradient, the true distance within
  ``distance_within``; ``Offset``: the gap less the distance;
* the point-triangle projection and ``MeshTool``: the search against brute force, sign, normals
  and orientation, non-orientable surfaces refused, the blended normal continuous across an edge,
  the gap second order on spheres (also distributed gmsh ones); read from .msh files and gmsh
  models;
* ``ToolUnion``: the smallest gap; ``Dome``: exact along the normals of its profile, against dense
  sampling of the profile, C1; ``Inverted`` and ``Translated``: a female mould closing on its male;
* the twisted-plate mould as a ``MeshTool``, a ``HeightField`` and a table;
* ``HermiteTable``: cubics reproduced, convergence, its hessian;
* ``MeshTool.from_file``: any meshio format.

Fast, and meaningful under ``mpirun -n 2``: every rank queries its own points;
meshed tools built from a distributed dolfinx mesh are gathered to all ranks.
"""

from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from fenform import compat, meshing
from fenform.tools import (Cylinder, Dome, GraphTool, HeightField, HermiteTable, Inverted, MeshTool, Offset, Plane,
                           RigidTool, Sphere, ToolUnion, Translated, closest_point_on_triangles, icosphere)

COMM = MPI.COMM_WORLD


def rng(seed=0):
    # a different stream per rank: each rank asks about its own points
    return np.random.default_rng(1000 * seed + COMM.rank)


def unit_vectors(r, n):
    v = r.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def observed_rate(hs, errs):
    return float(np.polyfit(np.log(hs), np.log(errs), 1)[0])


# ------------------------------------------------------------------------------- input checking

ALL_ANALYTIC = [Plane(), Sphere(radius=2.0), Cylinder(radius=1.0), HeightField(lambda x, y: 0 * x)]


@pytest.mark.parametrize("tool", ALL_ANALYTIC + [MeshTool(*icosphere(1.0, 1))], ids=lambda t: type(t).__name__)
def test_bad_input_shapes_are_refused(tool):
    for bad in (np.zeros(3), np.zeros((4, 2)), np.zeros((2, 3, 1)), np.zeros((2, 4)), [[1, 2], [3, 4]], "abc"):
        with pytest.raises(ValueError, match="shape|numeric"):
            tool.gap_and_normal(bad)
    with pytest.raises(ValueError, match="NaN"):
        tool.gap_and_normal(np.array([[0.0, np.nan, 0.0]]))
    g, n = tool.gap_and_normal(np.zeros((0, 3)))  # an empty rank is fine
    assert g.shape == (0,) and n.shape == (0, 3)
    g, n = tool.gap_and_normal([[0.1, 0.2, 3.0]])  # lists are fine
    assert g.shape == (1,) and n.shape == (1, 3)


def test_bad_tool_parameters_are_refused():
    with pytest.raises(ValueError):
        Plane(normal=(0, 0, 0))
    with pytest.raises(ValueError):
        Sphere(radius=-1.0)
    with pytest.raises(ValueError):
        Cylinder(axis=(0, 0))
    with pytest.raises(ValueError):
        MeshTool(np.zeros((3, 3)), np.array([[0, 1, 5]]))
    with pytest.raises(ValueError):
        MeshTool(np.zeros((3, 2)), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError):
        MeshTool(*icosphere(1.0, 1), normal_mode="smooth")


# ------------------------------------------------------------------------------- analytic tools

def test_plane_points_at_known_signed_distances():
    r = rng(1)
    n0 = np.array([1.0, -2.0, 2.0]) / 3.0
    p0 = np.array([5.0, 1.0, -3.0])
    tool = Plane(p0, 3 * n0)
    t = np.cross(n0, [0, 0, 1.0])
    s = np.cross(n0, t)
    foot = p0 + r.uniform(-50, 50, (500, 1)) * t + r.uniform(-50, 50, (500, 1)) * s
    d = r.uniform(-5, 5, 500)
    x = foot + d[:, None] * n0
    q = tool.query(x)
    np.testing.assert_allclose(q.gap, d, atol=1e-12)
    np.testing.assert_allclose(q.normal, np.broadcast_to(n0, x.shape), atol=1e-15)
    np.testing.assert_allclose(q.closest, foot, atol=1e-12)


@pytest.mark.parametrize("inverted", [False, True])
def test_sphere_inside_and_outside(inverted):
    r = rng(2)
    c, R = np.array([1.0, 2.0, -3.0]), 20.0
    tool = Sphere(c, R, inverted=inverted)
    e = unit_vectors(r, 1000)
    d = r.uniform(-R + 0.5, 3 * R, 1000)  # inside and outside the ball
    x = c + (R + d)[:, None] * e
    q = tool.query(x)
    sign = -1.0 if inverted else 1.0
    np.testing.assert_allclose(q.gap, sign * d, atol=1e-12)
    np.testing.assert_allclose(q.normal, sign * e, atol=1e-12)
    np.testing.assert_allclose(q.closest, c + R * e, atol=1e-12)
    # outward: a point just outside the solid moves further out along the normal
    assert np.all(tool.gap(q.closest + 1e-3 * q.normal) > 0)
    g, n = tool.gap_and_normal(c[None, :])  # the centre: gap -R (or R), some unit normal
    assert g[0] == pytest.approx(-sign * R) and np.linalg.norm(n[0]) == pytest.approx(1.0)


def test_cylinder_points_at_known_radial_distances():
    r = rng(3)
    a = np.array([1.0, 1.0, 0.5])
    a /= np.linalg.norm(a)
    p0, R = np.array([0.0, -2.0, 1.0]), 7.0
    tool = Cylinder(p0, 2 * a, R)
    e1 = np.cross(a, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    th = r.uniform(0, 2 * np.pi, 800)
    radial = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    t = r.uniform(-100, 100, 800)
    d = r.uniform(-R + 0.1, 10, 800)
    x = p0 + t[:, None] * a + (R + d)[:, None] * radial
    q = tool.query(x)
    np.testing.assert_allclose(q.gap, d, atol=1e-11)
    np.testing.assert_allclose(q.normal, radial, atol=1e-12)
    np.testing.assert_allclose(q.closest, p0 + t[:, None] * a + R * radial, atol=1e-11)
    inv = Cylinder(p0, a, R, inverted=True).query(x)
    np.testing.assert_allclose(inv.gap, -d, atol=1e-11)
    np.testing.assert_allclose(inv.normal, -radial, atol=1e-12)


# a smooth bump: z = A exp(-r^2 / 2s^2); the smallest radius of curvature is s^2/A (at the top)
BUMP_A, BUMP_S = 30.0, 15.0


def bump(x, y):
    return BUMP_A * np.exp(-(x * x + y * y) / (2 * BUMP_S ** 2))


def bump_grad(x, y):
    f = bump(x, y)
    return -x / BUMP_S ** 2 * f, -y / BUMP_S ** 2 * f


def dense_graph_distance(f, x, extent=75.0, spacing=0.2):
    """Brute force: distance from x to a dense sampling of the graph (an over-estimate, by less than spacing)."""
    from scipy.spatial import cKDTree

    u = np.arange(-extent, extent + spacing / 2, spacing)
    U, V = np.meshgrid(u, u)
    pts = np.c_[U.ravel(), V.ravel(), f(U, V).ravel()]
    return cKDTree(pts).query(x)[0]


def test_heightfield_bump_against_dense_sampling():
    r = rng(4)
    n = 400
    x = np.c_[r.uniform(-35, 35, (n, 2)), r.uniform(-15, 40, n)]
    ref = dense_graph_distance(bump, x)
    vertical = x[:, 2] - bump(x[:, 0], x[:, 1])
    for tool in (HeightField(bump, bump_grad, reach=5.0), HeightField(bump, reach=5.0)):  # analytic / FD gradient
        q = tool.query(x)
        assert tool.stats["unconverged"] == 0
        np.testing.assert_array_equal(np.sign(q.gap), np.sign(vertical))  # the sign is exact
        # never farther than the dense sampling, and no nearer than it minus its resolution
        assert np.all(np.abs(q.gap) <= ref + 1e-9)
        assert np.all(np.abs(q.gap) >= ref - 0.2)
        assert np.median(ref - np.abs(q.gap)) < 0.01
        np.testing.assert_allclose(np.linalg.norm(q.normal, axis=1), 1.0, atol=1e-12)
        # stationary: x - closest is along the normal, of length |gap|
        np.testing.assert_allclose(q.closest + q.gap[:, None] * q.normal, x, atol=1e-7)
    # the vertical gap is *not* the distance on the slopes: the difference is large here
    assert np.max(np.abs(vertical) - np.abs(q.gap)) > 5.0


def test_heightfield_exact_within_reach_from_surface_points():
    """Points at distance d along the normal of surface points: gap == d while |d| < radius of curvature."""
    r = rng(5)
    tool = HeightField(bump, bump_grad)  # Newton alone, no restarts
    n = 1000
    u, v = r.uniform(-40, 40, n), r.uniform(-40, 40, n)
    nrm = tool.normal_at(u, v)
    foot = np.c_[u, v, bump(u, v)]
    rmin = BUMP_S ** 2 / BUMP_A  # 7.5 mm
    d = r.uniform(-0.9 * rmin, 5.0, n)
    q = tool.query(foot + d[:, None] * nrm)
    np.testing.assert_allclose(q.gap, d, atol=1e-8)
    np.testing.assert_allclose(q.closest, foot, atol=1e-6)
    np.testing.assert_allclose(q.normal, nrm, atol=1e-8)


def test_heightfield_steep_slope():
    """A 70-degree ramp z = tan(70) x smoothed at the foot: vertical gap off by 1/cos(70) ~ 2.9x, true gap exact."""
    k = np.tan(np.radians(70.0))
    w = 2.0
    f = lambda x, y: k * w * np.logaddexp(0.0, x / w)  # noqa: E731  softplus ramp, smooth
    g = lambda x, y: (k / (1 + np.exp(-x / w)), 0 * y)  # noqa: E731
    tool = HeightField(f, g)
    r = rng(6)
    u = r.uniform(25, 40, 300)  # on the straight part of the ramp
    y = r.uniform(-10, 10, 300)
    nrm = tool.normal_at(u, y)
    d = r.uniform(-1, 1, 300)
    x = np.c_[u, y, f(u, y)] + d[:, None] * nrm
    np.testing.assert_allclose(tool.gap(x), d, atol=1e-8)
    vert = x[:, 2] - f(x[:, 0], x[:, 1])
    np.testing.assert_allclose(vert / d, 1 / np.cos(np.radians(70.0)), rtol=1e-3)


# ------------------------------------------------------------------------- graph tools and offsets

def test_graph_tool_exact_on_a_plane_and_second_order_on_a_sphere():
    rng = np.random.default_rng(1)
    a, b, c = 0.3, -0.2, 5.0
    tool = GraphTool(lambda x, y: (a * x + b * y + c, np.stack([np.full_like(x, a), np.full_like(x, b)], -1)))
    x = rng.uniform(-10, 10, (200, 3))
    exact = Plane((0, 0, c), (-a, -b, 1.0))
    g, n = tool.gap_and_normal(x)
    ge, ne = exact.gap_and_normal(x)
    assert np.allclose(g, ge, atol=1e-12) and np.allclose(n, ne, atol=1e-12)
    # the upper cap of a sphere of radius R as a graph: error / gap^2 bounded (second order)
    R = 50.0
    f = lambda x, y: (np.sqrt(R**2 - x**2 - y**2), np.stack([-x, -y], -1) / np.sqrt(R**2 - x**2 - y**2)[..., None])  # noqa: E731
    cap, ball = GraphTool(f), Sphere((0, 0, 0), R)
    errs = []
    for gap in (1.0, 0.5, 0.25):
        dirs = rng.normal(size=(100, 3))
        dirs[:, 2] = np.abs(dirs[:, 2]) + 2.0
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        p = (R + gap) * dirs
        errs.append(np.abs(cap.gap(p) - ball.gap(p)).max())
        assert np.all(np.sign(cap.gap(p)) == 1) and np.all(np.sign(cap.gap((R - gap) * dirs)) == -1)
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 1.8), (errs, rates)


def test_tool_linearisation():
    """``RigidTool.linearisation``: a sphere's exact gradients (grad g = n, grad n = (I - n n) / r),
    and a GraphTool's projected gap, whose gradient is n + (z - f) grad n_z (not n)."""
    rng = np.random.default_rng(4)
    R = 10.0
    ball = Sphere((0, 0, 0), R)
    p = rng.normal(size=(50, 3))
    p *= (R + rng.uniform(-1, 1, 50))[:, None] / np.linalg.norm(p, axis=1, keepdims=True)
    dg, dn = ball.linearisation(p)
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    r = np.linalg.norm(p, axis=1)
    assert np.allclose(dg, n, atol=1e-14)
    assert np.allclose(dn, (np.eye(3) - n[:, :, None] * n[:, None, :]) / r[:, None, None], atol=1e-6)
    assert np.array_equal(ball.linearisation(p, normal_gradient=False)[1], np.zeros((50, 3, 3)))
    # the paraboloid z = c r^2: g = (z - f) n_z with n_z = (1 + 4 c^2 r^2)^(-1/2)
    c = -0.05
    graph = GraphTool(lambda x, y: (c * (x**2 + y**2), np.stack([2 * c * x, 2 * c * y], -1)))
    x = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-1, 3, 50)])
    dg, dn = graph.linearisation(x)
    rr2 = x[:, 0] ** 2 + x[:, 1] ** 2
    nz = 1 / np.sqrt(1 + 4 * c**2 * rr2)
    h = x[:, 2] - c * rr2
    grad_nz = -4 * c**2 * nz[:, None] ** 3 * x[:, :2]
    exact = nz[:, None] * np.column_stack([-2 * c * x[:, 0], -2 * c * x[:, 1], np.ones(50)])
    exact[:, :2] += h[:, None] * grad_nz
    assert np.allclose(dg, exact, atol=1e-6)
    # n = (-2c x, -2c y, 1) n_z depends on x, y only: dn[a, b] = d n_a / d x_b, not symmetric
    m = np.column_stack([-2 * c * x[:, 0], -2 * c * x[:, 1], np.ones(50)])
    dn_exact = np.zeros((50, 3, 3))
    for b_ in range(2):
        dm = np.zeros((50, 3))
        dm[:, b_] = -2 * c
        dn_exact[:, :, b_] = nz[:, None] * dm + m * grad_nz[:, b_:b_ + 1]
    assert np.allclose(dn, dn_exact, atol=1e-6)
    assert np.abs(dn[:, 2, :2]).max() > 1e-3 and np.array_equal(dn[:, :, 2], np.zeros((50, 3)))
    assert np.abs(dg - graph.query(x).normal).max() > 0.01  # not the normal
    assert np.allclose(Offset(graph, 1.0).linearisation(x)[0], dg)


def test_graph_tool_closed_form_normal_gradient():
    """Within ``distance_within`` a GraphTool's grad n is closed-form (the Weingarten map
    carried along the normal): for a spherical cap z = sqrt(R^2 - r^2) it is (I - n n)/|x|,
    exactly; on a saddle it is the six-query difference of the generic linearisation; through
    an Offset it is the tool's own."""
    rng = np.random.default_rng(7)
    R = 20.0

    def cap(x, y):
        z = np.sqrt(R**2 - x**2 - y**2)
        return z, np.stack([-x / z, -y / z], -1)

    tool = GraphTool(cap, distance_within=3.0)
    p = rng.normal(size=(60, 3))
    p[:, 2] = np.abs(p[:, 2]) + 3.0  # upper half, away from the cap's rim
    p *= (R + rng.uniform(-2, 2, 60))[:, None] / np.linalg.norm(p, axis=1, keepdims=True)
    q = tool.query(p)
    assert q.distance.all()
    dg, dn = tool.linearisation(p, query=q)
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    exact = (np.eye(3) - n[:, :, None] * n[:, None, :]) / np.linalg.norm(p, axis=1)[:, None, None]
    assert np.allclose(dg, n, atol=1e-9)
    assert np.abs(dn - exact).max() < 1e-6 * np.abs(exact).max()
    # a saddle with the true distance: the closed form against the differenced normals
    saddle = GraphTool(lambda x, y: (0.02 * (x**2 - y**2), np.stack([0.04 * x, -0.04 * y], -1)),
                       distance_within=3.0)
    x = np.column_stack([rng.uniform(-10, 10, (40, 2)), rng.uniform(-2, 2, 40)])
    x[:, 2] += 0.02 * (x[:, 0] ** 2 - x[:, 1] ** 2)
    _, dn_closed = saddle.linearisation(x)
    _, dn_fd = RigidTool.linearisation(saddle, x)
    assert np.abs(dn_closed).max() > 0.01
    assert np.abs(dn_closed - dn_fd).max() < 1e-5, np.abs(dn_closed - dn_fd).max()
    _, dn_off = Offset(saddle, 1.0).linearisation(x)
    assert np.allclose(dn_off, dn_closed, atol=1e-12)


def test_graph_tool_distance_within():
    """``distance_within``: the true signed distance (and its normal, the gap's gradient) near the
    graph, the projected gap beyond."""
    R = 50.0
    f = lambda x, y: (np.sqrt(R**2 - x**2 - y**2), np.stack([-x, -y], -1) / np.sqrt(R**2 - x**2 - y**2)[..., None])  # noqa: E731
    cap, ball = GraphTool(f, distance_within=2.0), Sphere((0, 0, 0), R)
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(100, 3))
    dirs[:, 2] = np.abs(dirs[:, 2]) + 2.0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    near = (R + rng.uniform(-1.5, 1.5, 100))[:, None] * dirs
    q, qe = cap.query(near), ball.query(near)
    assert np.allclose(q.gap, qe.gap, atol=1e-8) and np.allclose(q.normal, qe.normal, atol=1e-8)
    assert np.allclose(cap.linearisation(near)[0], qe.normal, atol=1e-8)
    far = (R + 5.0) * dirs
    assert np.allclose(cap.gap(far), GraphTool(f).gap(far), atol=1e-12)
    assert not np.allclose(cap.gap(far), ball.gap(far), atol=1e-3)
    with pytest.raises(ValueError, match="distance_within"):
        GraphTool(f, distance_within=0.0)


def test_offset_tool():
    base = Sphere((0, 0, 0), 10.0)
    off = Offset(base, 1.5)
    p = np.array([[0.0, 0.0, 12.0], [3.0, 4.0, 0.0]])
    assert np.allclose(off.gap(p), base.gap(p) - 1.5)
    assert np.allclose(off.closest_points(p), 11.5 * p / np.linalg.norm(p, axis=1, keepdims=True))
    with pytest.raises(ValueError, match="distance"):
        Offset(base, -1.0)


# ------------------------------------------------------------------------- point-triangle projection

def test_point_triangle_projection_against_sampling():
    r = rng(7)
    m = 300
    a, b, c = r.normal(size=(m, 3)), r.normal(size=(m, 3)), r.normal(size=(m, 3))
    p = 2 * r.normal(size=(m, 3))
    cp, bary, feat = closest_point_on_triangles(p, a, b, c)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-14)
    assert np.all(bary >= -1e-14)
    np.testing.assert_allclose(bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c, cp, atol=1e-13)
    d = np.linalg.norm(p - cp, axis=1)
    # sample each triangle densely (barycentric grid): nobody beats the projection
    k = 60
    i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1))
    keep = i + j <= k
    s, t = (i[keep] / k), (j[keep] / k)
    samples = a[:, None] + s[None, :, None] * (b - a)[:, None] + t[None, :, None] * (c - a)[:, None]
    dmin = np.linalg.norm(samples - p[:, None], axis=2).min(axis=1)
    assert np.all(d <= dmin + 1e-12)
    assert np.all(d >= dmin - 0.1)  # the sampling resolution
    # features: interior points have the face's normal direction, vertices/edges are on the boundary
    assert set(np.unique(feat)) <= {0, 1, 2, 3, 4, 5, 6}
    assert np.all(np.isclose(bary[feat == 0], 0).sum(axis=1) == 0)
    # degenerate triangles (collinear, coincident) do not break it
    a2 = np.zeros((3, 3))
    b2 = np.array([[1.0, 0, 0], [0, 0, 0], [2.0, 0, 0]])
    c2 = np.array([[2.0, 0, 0], [0, 0, 0], [1.0, 0, 0]])
    p2 = np.array([[0.5, 1.0, 0], [0.0, 0.0, 3.0], [3.0, 0, 0]])
    cp2, _, _ = closest_point_on_triangles(p2, a2, b2, c2)
    np.testing.assert_allclose(cp2, [[0.5, 0, 0], [0, 0, 0], [2.0, 0, 0]], atol=1e-14)


def brute_force_distance(tool, x):
    V, T = tool.vertices, tool.triangles
    nt = len(T)
    P = np.repeat(x, nt, axis=0)
    A, B, C = (np.tile(V[T[:, j]], (len(x), 1)) for j in range(3))
    cp, _, _ = closest_point_on_triangles(P, A, B, C)
    return np.linalg.norm(P - cp, axis=1).reshape(len(x), nt).min(axis=1)


def test_meshtool_search_is_exact_against_brute_force():
    """The certified k-d tree search returns the true closest triangle: near, far, and on a graded mesh."""
    r = rng(8)
    V, T = icosphere(10.0, 3)
    V = V * (1 + 0.15 * np.sin(3 * V[:, :1] / 10) * np.cos(2 * V[:, 1:2] / 10))  # bumpy
    # a graded mesh: squeeze the vertices towards one pole (triangle size varies ~10x)
    z = V[:, 2] / np.linalg.norm(V, axis=1)
    V = V * (0.3 + 0.7 * (1 + z[:, None]) / 2)
    tool = MeshTool(V, T)
    x = np.vstack([unit_vectors(r, 300) * r.uniform(0, 12, (300, 1)),       # around the surface
                   unit_vectors(r, 100) * r.uniform(30, 300, (100, 1)),     # far away
                   tool.vertices[r.integers(0, len(tool.vertices), 50)],    # on vertices
                   tool.centroids[r.integers(0, tool.num_triangles, 50)]])  # on faces
    q = tool.query(x)
    np.testing.assert_allclose(np.abs(q.gap), brute_force_distance(tool, x), rtol=0, atol=1e-12)
    assert len(tool.stats["passes"]) >= 1


def random_reorient(V, T, r):
    flip = r.random(len(T)) < 0.5
    return V, np.where(flip[:, None], T[:, [0, 2, 1]], T)


def test_meshtool_sphere_sign_normals_and_orientation():
    r = rng(9)
    R = 10.0
    V, T = icosphere(R, 4)
    tool = MeshTool(*random_reorient(V, T, r))  # orientation="auto": closed -> outward
    assert tool.closed
    assert np.all(np.einsum("ij,ij->i", tool.face_normals, tool.centroids) > 0)
    # points near vertices, edges and faces, inside and outside (|d| above the chordal error)
    sag = R * (1 - np.cos(tool.h_max / R))
    base = np.vstack([tool.vertices, 0.5 * (tool.vertices[tool.edges[:, 0]] + tool.vertices[tool.edges[:, 1]]),
                      tool.centroids])
    e = base / np.linalg.norm(base, axis=1)[:, None]
    d = r.choice([-1, 1], len(e)) * r.uniform(2 * sag, 1.0, len(e))
    x = (R + d)[:, None] * e
    g, n = tool.gap_and_normal(x)
    np.testing.assert_array_equal(np.sign(g), np.sign(d))
    assert np.max(np.abs(g - d)) < sag
    # normals within the mesh's angular resolution of the exact radial normal
    assert np.max(np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, e), -1, 1)))) < np.degrees(tool.h_max / R)
    # "up" orientation of an open surface: a flat square with random triangle orientation
    s = np.linspace(0, 1, 6)
    X, Y = np.meshgrid(s, s)
    Vp = np.c_[X.ravel(), Y.ravel(), 0 * X.ravel()]
    idx = np.arange(36).reshape(6, 6)
    Tp = np.vstack([np.c_[idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()],
                    np.c_[idx[:-1, :-1].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()]])
    sq = MeshTool(*random_reorient(Vp, Tp, r))
    np.testing.assert_allclose(sq.face_normals, np.broadcast_to([0, 0, 1.0], sq.face_normals.shape), atol=1e-14)
    assert sq.gap(np.array([[0.3, 0.3, 0.2]]))[0] == pytest.approx(0.2)
    assert MeshTool(Vp, Tp, orientation=(0, 0, -1)).gap(np.array([[0.3, 0.3, 0.2]]))[0] == pytest.approx(-0.2)


def test_meshtool_non_orientable_surface_is_refused():
    # a Moebius strip
    nu = 24
    u = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    pts = []
    for w in (-1.0, 1.0):
        pts.append(np.c_[(3 + w * np.cos(u / 2)) * np.cos(u), (3 + w * np.cos(u / 2)) * np.sin(u), w * np.sin(u / 2)])
    V = np.vstack(pts)
    i = np.arange(nu)
    j = (i + 1) % nu
    lo, hi = i, i + nu
    lo_n = np.where(j == 0, nu + 0, j)  # crossing the seam swaps the two edges of the strip
    hi_n = np.where(j == 0, 0, j + nu)
    T = np.vstack([np.c_[lo, lo_n, hi_n], np.c_[lo, hi_n, hi]])
    with pytest.raises(ValueError, match="orientable"):
        MeshTool(V, T)


def test_meshtool_normal_is_continuous_across_a_convex_edge():
    """Below a convex edge the distance gradient jumps between the face normals; the blended normal does not."""
    R = 10.0
    V, T = icosphere(R, 2)
    blend = MeshTool(V, T)
    dist = MeshTool(V, T, normal_mode="distance")
    a, b = blend.vertices[blend.edges[0]]
    mid = 0.5 * (a + b)
    en = blend.edge_normals[0]
    across = np.cross(b - a, en)
    across /= np.linalg.norm(across)
    s = np.linspace(-0.2, 0.2, 401)
    x = mid + s[:, None] * across - 0.01 * en  # 0.01 mm penetration, crossing the edge
    jump_b = np.max(np.linalg.norm(np.diff(blend.gap_and_normal(x)[1], axis=0), axis=1))
    jump_d = np.max(np.linalg.norm(np.diff(dist.gap_and_normal(x)[1], axis=0), axis=1))
    dihedral = np.arccos(np.clip(np.dot(*blend.face_normals[np.flatnonzero((blend.tri_edges == 0).any(axis=1))]),
                                 -1, 1))
    assert jump_d == pytest.approx(2 * np.sin(dihedral / 2), rel=1e-6)  # the full jump n1 -> n2
    assert jump_b < 0.05 * jump_d
    # at zero gap the blended normal is the interpolated vertex normal; off the surface the distance gradient
    q = blend.query(np.vstack([mid, mid + 2 * blend.blend_length * en]))
    vn = blend.vertex_normals[blend.edges[0]].sum(axis=0)
    np.testing.assert_allclose(q.normal[0], vn / np.linalg.norm(vn), atol=1e-12)
    np.testing.assert_allclose(q.normal[1], en, atol=1e-12)  # the edge's normal wedge: x - closest is along en


def test_meshtool_sphere_gap_converges_at_second_order():
    r = rng(10)
    R = 50.0
    e = unit_vectors(r, 2000)
    d = r.uniform(-1.0, 5.0, 2000)
    x = (R + d)[:, None] * e
    hs, errs, nerr = [], [], []
    for sub in (2, 3, 4, 5):
        tool = MeshTool(*icosphere(R, sub))
        g, n = tool.gap_and_normal(x)
        hs.append(tool.h_max)
        errs.append(np.max(np.abs(g - d)))
        nerr.append(np.max(np.linalg.norm(n - e, axis=1)))
        assert errs[-1] < tool.h_max ** 2 / (4 * R)  # the chordal error bound h^2 / 8R, with margin
    rate = observed_rate(hs, errs)
    assert rate > 1.85, (hs, errs, rate)
    assert observed_rate(hs, nerr) > 0.9  # normals: first order


def gmsh_sphere(comm, R, h, order=1):
    """A gmsh (OCC) triangulated sphere surface, distributed: MeshData with the group 'sphere'."""
    with meshing.gmsh_session("sphere", comm) as gmsh:
        if comm.rank == 0:
            gmsh.model.occ.addSphere(0, 0, 0, R)
            gmsh.model.occ.synchronize()
            surf = [t for d, t in gmsh.model.getEntities(2)]
            gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, surf), "sphere")
            gmsh.option.setNumber("Mesh.CharacteristicLengthMin", h)
            gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
            gmsh.model.mesh.generate(2)
            if order > 1:
                gmsh.model.mesh.setOrder(order)
        names = meshing._physical_names(gmsh, comm, 2)
        mesh, ct, ft = compat.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3)
    return meshing.MeshData(mesh, ct, ft, names)


def test_meshtool_from_distributed_gmsh_sphere_converges():
    """Unstructured gmsh spheres, distributed over the ranks and gathered: O(h^2) gap error."""
    r = rng(11)
    R = 10.0
    e = unit_vectors(r, 1000)
    d = r.uniform(-1.0, 3.0, 1000)
    x = (R + d)[:, None] * e
    hs, errs = [], []
    for h in (2.0, 1.0, 0.5):
        md = gmsh_sphere(COMM, R, h)
        n_global = COMM.allreduce(md.mesh.topology.index_map(2).size_local)
        tool = MeshTool.from_meshdata(md, groups=("sphere",))
        assert tool.num_triangles == n_global and tool.closed
        g, n = tool.gap_and_normal(x)
        clear = np.abs(d) > tool.h_max ** 2 / R  # beyond the chordal error: the sign must be right
        np.testing.assert_array_equal(np.sign(g[clear]), np.sign(d[clear]))
        hs.append(tool.h_mean)
        errs.append(np.max(np.abs(g - d)))
        # every rank built the same tool
        allv = COMM.allgather(tool.vertices.sum(axis=0))
        assert all(np.allclose(v, allv[0], rtol=0, atol=1e-9) for v in allv)
    rate = observed_rate(hs, errs)
    assert rate > 1.7, (hs, errs, rate)
    with pytest.raises(ValueError, match="not in the mesh"):
        MeshTool.from_meshdata(md, groups=("part", "floor"))


def test_meshtool_from_msh_file_and_gmsh_model(tmp_path_factory):
    """A .msh file read on rank 0 and broadcast; second-order triangles reduce to their vertices."""
    path = None
    if COMM.rank == 0:
        import gmsh

        path = str(tmp_path_factory.mktemp("msh") / "sphere.msh")
        gmsh.initialize()
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("s")
        gmsh.model.occ.addSphere(0, 0, 0, 5.0)
        gmsh.model.occ.synchronize()
        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [1]), "ball")
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", 1.0)
        gmsh.model.mesh.generate(2)
        gmsh.model.mesh.setOrder(2)
        gmsh.write(path)
        serial = MeshTool.from_gmsh_model(gmsh, groups=("ball",))
        gmsh.finalize()
        nt = serial.num_triangles
    else:
        nt = None
    path, nt = COMM.bcast((path, nt), root=0)
    tool = MeshTool.from_msh(path, groups="ball")
    assert tool.num_triangles == nt and tool.closed
    x = np.array([[0, 0, 7.0], [0, 0, 4.0], [3.0, 4.0, 0.0]])
    np.testing.assert_allclose(tool.gap(x), [2.0, -1.0, 0.0], atol=0.05)
    with pytest.raises(ValueError, match="part"):
        MeshTool.from_msh(path, groups=("part",))
    with pytest.raises(ValueError, match="cannot read"):
        MeshTool.from_msh(path + ".missing", groups=("ball",))


def test_union_of_tools():
    tool = ToolUnion([Plane((0, 0, 0), (0, 0, 1)), Sphere((0, 0, 0), 5.0)])
    g, n = tool.gap_and_normal(np.array([[0, 0, 8.0], [20.0, 0, 3.0], [0, 0, -1.0]]))
    np.testing.assert_allclose(g, [3.0, 3.0, -4.0])
    np.testing.assert_allclose(n, [[0, 0, 1.0], [0, 0, 1.0], [0, 0, -1.0]], atol=1e-15)


# ------------------------------------------------------------------------- the twisted-plate mould
# (filled in below once fenform.mould exists)


def _mould_api():
    """fenform.mould and its TwistedPlate (a broken module fails these tests, not skips them)."""
    from fenform import mould

    return mould, mould.TwistedPlate


def _region(mould, tp, x, y):
    return tp.region(x, y)


def _tool_normal(tp, x, y, eps=1e-5):
    if hasattr(tp, "tool_normal"):
        return tp.tool_normal(x, y)
    gx = (tp.height(x + eps, y) - tp.height(x - eps, y)) / (2 * eps)
    gy = (tp.height(x, y + eps) - tp.height(x, y - eps)) / (2 * eps)
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _height_field(tp):
    if hasattr(tp, "gradient"):
        return HeightField(tp.height, lambda x, y: tuple(np.moveaxis(tp.gradient(x, y), -1, 0)), name="twisted-plate")
    return HeightField(tp.height, name="twisted-plate")


def _triangle_deviation(tp, tool, k=6):
    """Measured discretisation error per triangle: max |linear interpolant - T(x, y)| over a barycentric grid.

    This bounds the Hausdorff distance between the triangle and the tool surface above it (the vertical
    distance is at least the distance), so gaps to the mesh and to the tool differ by about this locally.
    """
    i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1))
    keep = i + j <= k
    b1, b2 = i[keep] / k, j[keep] / k
    abc = tool.vertices[tool.triangles]
    # floor triangles are exact (z = 0): only the others are sampled
    curved = np.flatnonzero(np.abs(abc[:, :, 2]).max(axis=1) > 0)
    A, B, C = abc[curved, 0], abc[curved, 1], abc[curved, 2]
    P = A[:, None] + b1[None, :, None] * (B - A)[:, None] + b2[None, :, None] * (C - A)[:, None]
    dev = np.zeros(tool.num_triangles)
    z = tp.height(P[..., 0].ravel(), P[..., 1].ravel()).reshape(P.shape[:2])
    dev[curved] = np.max(np.abs(P[..., 2] - z), axis=1)
    return dev


@pytest.fixture(scope="module")
def twisted_plate_8mm():
    mould, TP = _mould_api()
    tp = TP()
    md = tp.build(COMM, 8.0)
    tool = MeshTool.from_meshdata(md, groups=("part", "platform", "skirt", "floor"))
    assert tool.num_triangles == COMM.allreduce(md.mesh.topology.index_map(2).size_local)
    return mould, tp, tool, _triangle_deviation(tp, tool)


def _mould_samples(mould, tp, r, n):
    """Surface points and analytic upward normals on the part, the platform and the skirt."""
    out = {}
    eta = r.uniform(0, 1, n)
    s = r.uniform(-0.5, 0.5, n) * tp.chord(eta)
    out["part"] = (tp.point(eta, s), tp.normal(eta, s))
    # platform: the part's formulas continued over a band around it, kept where the mould says platform
    w = getattr(tp, "platform_width", 25.0)
    S = getattr(tp, "span", 240.0)
    eta = r.uniform(-w / S, 1 + w / S, 20 * n)
    s = r.uniform(-1, 1, 20 * n) * (tp.chord(eta) / 2 + w)
    P = tp.point(eta, s)
    sel = np.flatnonzero(_region(mould, tp, P[:, 0], P[:, 1]) == mould.REGION_NAMES.index("platform"))[:n]
    out["platform"] = (P[sel], tp.normal(eta[sel], s[sel]))
    # skirt: no (eta, s) chart; its points and normals from the mould's height field
    xmin, xmax, ymin, ymax = (tp.chamber_bounds if hasattr(tp, "chamber_bounds") else (-150, 250, -80, 320))
    xy = np.c_[r.uniform(xmin, xmax, 60 * n), r.uniform(ymin, ymax, 60 * n)]
    sel = np.flatnonzero(_region(mould, tp, xy[:, 0], xy[:, 1]) == mould.REGION_NAMES.index("skirt"))[:n]
    xy = xy[sel]
    out["skirt"] = (np.c_[xy, tp.height(xy[:, 0], xy[:, 1])], _tool_normal(tp, xy[:, 0], xy[:, 1]))
    return out


def test_twisted_plate_meshtool_against_parametrisation(twisted_plate_8mm):
    """Points at known distances d in [-1, 5] mm along the analytic normal of part, platform and skirt points.

    Reference: the true signed distance to the analytic tool (HeightField of TwistedPlate.height, Newton
    projection). It equals d on the part, and wherever the normal segment stays inside the local reach
    (not near the sharp bends of the skirt, or where d < 0 close to the platform's edge); it is never
    larger than |d|. The 8 mm MeshTool matches it within the discretisation error measured locally:
    the largest deviation between a triangle and the tool surface over the triangles nearby.
    """
    mould, tp, tool, dev = twisted_plate_8mm
    r = rng(12)
    exact = _height_field(tp)
    report = {}
    for name, (P, N) in _mould_samples(mould, tp, r, 300).items():
        assert len(P) >= 100, name
        np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-12)
        assert np.all(N[:, 2] > 0)
        d = r.uniform(-1.0, 5.0, len(P))
        x = P + d[:, None] * N
        g_true = exact.gap(x)
        assert exact.stats["unconverged"] == 0
        # the foot point is on the tool at distance |d|, so the true distance is at most |d|. Beyond the
        # reach (above the skirt's concave foot, radius ~4 mm, with d up to 5) two foot points can compete
        # within a few 0.01 mm, closer than the HeightField's sampling check resolves (~3 in 10^4 points
        # measured): its answer is then the other, slightly farther, one.
        assert np.mean(np.abs(g_true) > np.abs(d) + 1e-9) < 0.01, name
        assert np.all(np.abs(g_true) <= np.abs(d) + 0.2), name
        g_true = np.sign(g_true) * np.minimum(np.abs(g_true), np.abs(d))  # both are attained: take the nearer
        at_d = np.abs(g_true - d) < 1e-7
        assert at_d.mean() > (0.999 if name == "part" else 0.8), (name, at_d.mean())
        q = tool.query(x)
        # the local discretisation error: triangles whose centroid is within |g| + 2 R + 1 of x
        near = tool._tree.query_ball_point(x, np.abs(g_true) + 2 * tool.bound_radius + 1.0)
        dev_loc = np.array([dev[ix].max() for ix in near])
        err = np.abs(q.gap - g_true)
        # |s_mesh - s_tool| <= Hausdorff distance, twice it for a point between the two surfaces
        bound = np.where(np.abs(g_true) > 1.5 * dev_loc, 1.5, 3.0) * dev_loc + 1e-6
        assert np.all(err <= bound), (name, np.max(err - bound))
        report[name] = (float(err.max()), float(err.mean()), float(np.abs(q.gap - d)[at_d].max()))
        if name == "part":
            # the part is gently curved (radii > 100 mm): a priori chordal error and normal error
            assert err.max() < 0.1
            ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", q.normal, N), -1, 1)))
            assert ang.max() < 3.0
    print("twisted plate 8 mm, |gap - exact| max/mean, |gap - d| max:", report)


def test_twisted_plate_heightfield_is_exact_on_the_part(twisted_plate_8mm):
    """The HeightField of TwistedPlate.height gives exactly d along the part's analytic normals."""
    mould, tp, _, _ = twisted_plate_8mm
    r = rng(13)
    n = 400
    eta = r.uniform(0, 1, n)
    s = r.uniform(-0.5, 0.5, n) * tp.chord(eta)
    P, N = tp.point(eta, s), tp.normal(eta, s)
    d = r.uniform(-1.0, 5.0, n)
    q = _height_field(tp).query(P + d[:, None] * N)
    np.testing.assert_allclose(q.gap, d, atol=1e-8)
    np.testing.assert_allclose(q.closest, P, atol=1e-6)
    np.testing.assert_allclose(q.normal, N, atol=1e-7)


def test_hermite_table_reproduces_cubics_and_converges():
    """A cubic whose f_x is at most quadratic in y (so the nodal f_xy from differences of f_x along y
    is exact, one-sided on the boundary rows too: f_xy = 3 - 4x) is reproduced to round-off with its
    gradient, on the last grid lines as well; a smooth non-polynomial height converges at fourth
    order in the spacing (gradient third); outside the bounds the table falls back to ``evaluate``."""
    def cubic(x, y):
        f = x**3 - 2 * x * x * y + 0.5 * y**3 + 3 * x * y - y
        return f, np.stack([3 * x**2 - 4 * x * y + 3 * y, -2 * x**2 + 1.5 * y**2 + 3 * x - 1], -1)
    r = rng(3)
    x, y = r.uniform(-1.0, 2.0, 500), r.uniform(0.0, 1.5, 500)
    x = np.concatenate([x, [2.0, 2.0, -1.0, np.nextafter(2.0, 0.0)]])  # the last grid lines, corners
    y = np.concatenate([y, [1.5, 0.0, 1.5, 1.5]])
    t = HermiteTable(cubic, (-1.0, 2.0, 0.0, 1.5), 0.25)
    f, g = t(x, y)
    f0, g0 = cubic(x, y)
    np.testing.assert_allclose(f, f0, atol=1e-12)
    np.testing.assert_allclose(g, g0, atol=1e-11)

    def bump(x, y):
        e = np.exp(-(x * x + 2 * y * y))
        return e, np.stack([-2 * x * e, -4 * y * e], -1)
    x, y = r.uniform(-1.5, 1.5, 2000), r.uniform(-1.5, 1.5, 2000)
    f0, g0 = bump(x, y)
    errs = []
    for s in (0.2, 0.1):
        f, g = HermiteTable(bump, (-1.5, 1.5, -1.5, 1.5), s)(x, y)
        errs.append((np.abs(f - f0).max(), np.abs(g - g0).max()))
    # measured: 1.9e-4 -> 1.2e-5 (16x), gradient 1.2e-3 -> 1.4e-4 (8x)
    assert errs[0][0] / errs[1][0] > 12, errs
    assert errs[0][1] / errs[1][1] > 6, errs
    # the gradient is the derivative of the interpolated height (a consistent surface for Newton)
    t = HermiteTable(bump, (-1.5, 1.5, -1.5, 1.5), 0.2)
    e = 1e-6
    (fp, _), (fm, _), (_, g) = t(x + e, y), t(x - e, y), t(x, y)
    np.testing.assert_allclose((fp - fm) / (2 * e), g[:, 0], atol=1e-8)
    (fp, _), (fm, _) = t(x, y + e), t(x, y - e)
    np.testing.assert_allclose((fp - fm) / (2 * e), g[:, 1], atol=1e-8)
    # outside the table: the function itself
    xo = np.array([3.0, -2.0]), np.array([0.0, 5.0])
    for a, b in zip(t(*xo), bump(*xo)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="spacing"):
        HermiteTable(bump, (0, 1, 0, 1), 0.0)
    with pytest.raises(ValueError, match="bounds"):
        HermiteTable(bump, (1, 0, 0, 1), 0.1)
    with pytest.raises(ValueError, match="nodes"):
        HermiteTable(bump, (0, 1e4, 0, 1e4), 1e-3)
    with pytest.raises(ValueError, match="non-finite"):
        HermiteTable(lambda x, y: (np.where(x > 0.5, np.nan, x), np.stack([x, y], -1)), (0, 1, 0, 1), 0.1)


def test_hermite_table_hessian():
    """``hessian=True``: the interpolant's own second derivatives. Of the cubic above (reproduced
    exactly) they are the cubic's, to round-off; of a smooth height they are the derivatives of the
    table's gradient (central differences inside the cells, 1e-7); off the grid the forward
    differences of ``evaluate``'s gradient; f and grad f are those of the plain call."""
    def cubic(x, y):
        f = x**3 - 2 * x * x * y + 0.5 * y**3 + 3 * x * y - y
        return f, np.stack([3 * x**2 - 4 * x * y + 3 * y, -2 * x**2 + 1.5 * y**2 + 3 * x - 1], -1)
    r = rng(4)
    x, y = r.uniform(-1.0, 2.0, 500), r.uniform(0.0, 1.5, 500)
    t = HermiteTable(cubic, (-1.0, 2.0, 0.0, 1.5), 0.25)
    f, g, (hxx, hxy, hyy) = t(x, y, hessian=True)
    np.testing.assert_allclose(hxx, 6 * x - 4 * y, atol=1e-10)
    np.testing.assert_allclose(hxy, -4 * x + 3, atol=1e-10)
    np.testing.assert_allclose(hyy, 3 * y, atol=1e-10)
    f1, g1 = t(x, y)
    np.testing.assert_array_equal(f, f1)
    np.testing.assert_array_equal(g, g1)

    def bump(x, y):
        e = np.exp(-(x * x + 2 * y * y))
        return e, np.stack([-2 * x * e, -4 * y * e], -1)
    s = 0.2
    t = HermiteTable(bump, (-1.5, 1.5, -1.5, 1.5), s)
    # points away from the grid lines (the second derivatives jump across them)
    i, j = r.integers(0, 14, 300), r.integers(0, 14, 300)
    x, y = -1.5 + s * (i + r.uniform(0.1, 0.9, 300)), -1.5 + s * (j + r.uniform(0.1, 0.9, 300))
    _, _, (hxx, hxy, hyy) = t(x, y, hessian=True)
    e = 1e-6
    gxp, gxm, gyp, gym = t(x + e, y)[1], t(x - e, y)[1], t(x, y + e)[1], t(x, y - e)[1]
    np.testing.assert_allclose(hxx, (gxp[:, 0] - gxm[:, 0]) / (2 * e), atol=1e-7)
    np.testing.assert_allclose(hxy, (gyp[:, 0] - gym[:, 0]) / (2 * e), atol=1e-7)
    np.testing.assert_allclose(hxy, (gxp[:, 1] - gxm[:, 1]) / (2 * e), atol=1e-7)
    np.testing.assert_allclose(hyy, (gyp[:, 1] - gym[:, 1]) / (2 * e), atol=1e-7)
    # outside the grid: forward differences of the exact gradient (step 1e-6 x max(1, |x|, |y|))
    xo, yo = np.array([1.7, -1.6, 0.3]), np.array([0.4, -0.45, 1.62])  # just off the grid
    _, _, (hxx, hxy, hyy) = t(xo, yo, hessian=True)
    ex = np.exp(-(xo * xo + 2 * yo * yo))
    np.testing.assert_allclose(hxx, (4 * xo * xo - 2) * ex, rtol=1e-4, atol=1e-5)  # O(step) differences
    np.testing.assert_allclose(hxy, 8 * xo * yo * ex, rtol=1e-4, atol=1e-5)  # O(step) differences
    np.testing.assert_allclose(hyy, (16 * yo * yo - 4) * ex, rtol=1e-4, atol=1e-5)  # O(step) differences
    assert np.all(np.abs(hxy) > 1e-2)  # a mixed term that a wrong formula would miss

    # a GraphTool on the table takes these second derivatives in its closest-point Newton and grad n:
    # the same distances, normals and grad n as on the table read without them (differenced grad f)
    with_h = GraphTool(t, distance_within=1.0)
    without = GraphTool(lambda x, y: t(x, y), distance_within=1.0)
    assert with_h._with_hessian and not without._with_hessian
    px, py = r.uniform(-1.2, 1.2, 200), r.uniform(-1.2, 1.2, 200)
    P = np.column_stack([px, py, bump(px, py)[0] + r.uniform(-0.5, 0.5, 200)])
    qa, qb = with_h.query(P), without.query(P)
    assert np.all(qa.distance) and np.all(qb.distance)
    np.testing.assert_allclose(qa.gap, qb.gap, atol=1e-9)
    np.testing.assert_allclose(qa.normal, qb.normal, atol=1e-8)
    np.testing.assert_allclose(with_h.linearisation(P)[1], without.linearisation(P)[1], atol=1e-5)


def test_twisted_plate_table_against_the_mould():
    """The forming scene's tabulated mould (``GraphTool.from_mould(table=0.5)``) against the mould's own
    evaluation: exact to 1e-7 mm on the smooth part, within 5e-3 mm (gradient 4e-2) where the regions
    meet with a jump of curvature, the gap of a GraphTool built on it likewise; on 2 ranks the table is
    built from rows of both and is the serial one."""
    from fenform.mould import PART, TwistedPlate
    tp = TwistedPlate()
    tool, exact = GraphTool.from_mould(tp, table=0.5, comm=MPI.COMM_WORLD), GraphTool.from_mould(tp)
    xmin, xmax, ymin, ymax = tp.chamber_bounds
    r = rng(5)
    x, y = r.uniform(xmin, xmax, 4000), r.uniform(ymin, ymax, 4000)
    z, label, g = tp.evaluate(x, y, gradient=True)
    f_t, g_t = tool._evaluate(x, y)
    part = label == PART
    # measured on 400 000 points: part 2.8e-9 mm / 1.5e-8; elsewhere 3.3e-3 mm / 3.0e-2 (next to the
    # region edges); on these 4000 points 1.2e-3 mm / 7.3e-3
    assert np.abs(f_t - z)[part].max() < 1e-7
    assert np.abs(g_t - g)[part].max() < 1e-6
    assert np.abs(f_t - z).max() < 5e-3
    assert np.abs(g_t - g).max() < 4e-2
    pts = np.column_stack([x, y, z + r.uniform(-0.5, 2.0, len(x))])
    assert np.abs(tool.gap(pts) - exact.gap(pts)).max() < 5e-3
    # every rank holds the whole table, built from rows of all ranks: the serial one
    nodes = tool._evaluate._nodes
    np.testing.assert_array_equal(nodes, MPI.COMM_WORLD.bcast(nodes, root=0))
    if MPI.COMM_WORLD.size > 1:
        np.testing.assert_array_equal(nodes, GraphTool.from_mould(tp, table=0.5)._evaluate._nodes)


def test_mesh_tool_from_any_meshio_format(tmp_path_factory, comm):
    """``MeshTool.from_file``: a unit square written as STL (triangles) and as VTU (two quads) reads
    back as a tool whose signed gap above it is the height; a file without surface cells and a
    missing file are refused naming the file."""
    import meshio

    from fenform.tools import MeshTool

    folder = comm.bcast(str(tmp_path_factory.mktemp("meshio")) if comm.rank == 0 else None, root=0)
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], dtype=float)
    if comm.rank == 0:
        meshio.write(f"{folder}/sq.stl", meshio.Mesh(pts, [("triangle", np.array([[0, 1, 4], [0, 4, 3],
                                                                                      [1, 2, 5], [1, 5, 4]]))]),
                     binary=True)
        meshio.write(f"{folder}/sq.vtu", meshio.Mesh(pts, [("quad", np.array([[0, 1, 4, 3], [1, 2, 5, 4]]))]))
        meshio.write(f"{folder}/line.vtu", meshio.Mesh(pts, [("line", np.array([[0, 1]]))]))
    comm.Barrier()
    x = np.array([[0.5, 0.5, 0.3], [1.5, 0.25, -0.2]])
    for name in ("sq.stl", "sq.vtu"):
        tool = MeshTool.from_file(f"{folder}/{name}", comm=comm, orientation=(0, 0, 1))
        assert len(tool.triangles) == 4
        assert np.allclose(tool.query(x).gap, [0.3, -0.2], atol=1e-12)
    with pytest.raises(ValueError, match="line.vtu: .*no triangles"):
        MeshTool.from_file(f"{folder}/line.vtu", comm=comm)
    with pytest.raises(ValueError, match="missing.stl: .*no such file"):
        MeshTool.from_file(f"{folder}/missing.stl", comm=comm)


def test_dome_gap_is_the_signed_distance_to_its_profile():
    """Points off the profile along its normal at known distances (within the fillet's radius on
    the concave side) have that gap and closest point; random points have the distance to a dense
    sampling of the revolved profile (to the sampling's chord error), signed by the side."""
    dome = Dome(radius=50.0, height=40.0, fillet=8.0, center=(1.0, -2.0, 3.0))
    r, z = dome.profile(400).T
    theta = rng(1).uniform(0, 2 * np.pi, len(r))
    on = np.c_[1.0 + r * np.cos(theta), -2.0 + r * np.sin(theta), 3.0 + z]
    q0 = dome.query(on)
    assert np.max(np.abs(q0.gap)) < 1e-12
    assert np.allclose(np.linalg.norm(q0.normal, axis=1), 1.0)
    for g in (-6.0, -1.0, 0.5, 7.5):
        q = dome.query(q0.closest + g * q0.normal)
        assert np.allclose(q.gap, g, atol=1e-11)
        assert np.allclose(q.closest, q0.closest, atol=1e-10)
        assert np.allclose(q.normal, q0.normal, atol=1e-10)
    # against dense sampling in the (r, z) half-plane
    pr = dome.profile(20000)
    pr = np.vstack([pr, np.c_[np.linspace(dome.base_radius, 200.0, 40000), np.zeros(40000)]])  # the base plane
    pts = rng(2).uniform([-80, -80, -10], [80, 80, 70], (300, 3))
    q = dome.query(pts)
    d = pts - dome.center
    rz = np.c_[np.hypot(d[:, 0], d[:, 1]), d[:, 2]]
    near = np.min(np.linalg.norm(rz[:, None, :] - pr[None], axis=2), axis=1)
    assert np.allclose(np.abs(q.gap), near, atol=2e-3)
    # the side: above the cap and the plane outside, below inside
    assert q.gap[rz[:, 1] < 0].max() < 0
    # C1: the normal is continuous at the cap-fillet and fillet-base joins (profile sampled finely)
    k = 40001 + 200  # the cap, the fillet, the first stretch of the base plane
    x = np.c_[pr[:k, 0], np.zeros(k), pr[:k, 1]] + dome.center
    n = dome.query(x).normal
    assert np.max(np.linalg.norm(np.diff(n, axis=0), axis=1)) < 1e-2


def test_dome_refuses_bad_dimensions():
    with pytest.raises(ValueError, match="height"):
        Dome(radius=50.0, height=60.0)
    for key in ("radius", "height", "fillet"):
        with pytest.raises(ValueError, match=key):
            Dome(**{key: -1.0})


def test_female_mould_closing_on_its_male():
    """The female mould is the male's complement grown by the clearance c, moved by d along z:
    a point midway between the tools has gaps (c + d)/2 to both along the axis and on the base
    plane, and the tools touch nowhere at d = 0 for a sheet of thickness c (their gaps add up to
    c along every male normal); the translated linearisation is the tool's own at the moved point."""
    male = Dome(radius=50.0, height=50.0, fillet=10.0)
    c = 0.56
    female = Translated(Inverted(Offset(male, c)), (0.0, 0.0, 0.0))
    for d in (0.0, 4.0, 20.0):
        female.offset = (0.0, 0.0, d)
        x = np.array([[0.0, 0.0, 50.0 + (c + d) / 2], [90.0, 10.0, (c + d) / 2]])
        assert np.allclose(male.gap(x), (c + d) / 2)
        assert np.allclose(female.gap(x), (c + d) / 2)
    female.offset = (0.0, 0.0, 0.0)
    r, z = male.profile(300).T
    on = np.c_[r, np.zeros_like(r), z]
    q = male.query(on)
    mid = q.closest + 0.3 * c * q.normal
    assert np.allclose(male.gap(mid) + female.gap(mid), c)
    assert np.allclose(female.query(mid).normal, -q.normal, atol=1e-12)
    female.offset = (0.0, 0.0, 7.0)
    dg, dn = female.linearisation(mid + [0.0, 0.0, 7.0])
    dg0, dn0 = Inverted(Offset(male, c)).linearisation(mid)
    assert np.allclose(dg, dg0) and np.allclose(dn, dn0)
    with pytest.raises(ValueError, match="offset"):
        female.offset = (0.0, np.nan, 1.0)
