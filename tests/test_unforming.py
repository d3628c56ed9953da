"""Un-forming by pull-back (``fenform.unforming``) against exact references.

* a cylinder (developable): a flat sheet rolled onto a cylinder of radius R; designed points
  on the exact cylinder pull back to its development (R theta, y), helical fibres at angle beta
  to the axis to straight lines at beta; the errors fall at second order in h (the facets' chord
  error h^2/(8R));
* a hoop stretch lambda in the rolling: the flat preform is the development divided by lambda,
  hoop fibres shortened by 1/lambda, axial ones kept;
* the round trip: points on the formed triangulation pulled back and pushed forward again are
  themselves to round-off;
* the CTS pieces: strips that are translates of a trajectory, the CTS fibre error of a field
  that is the trajectory's tangent (0) and of one turned by 5 deg (5), the steering radius of a
  circular arc, the boundary loop of a square and a rigid fit.
"""

from __future__ import annotations

import numpy as np
import pytest

from fenform import unforming

R, BETA = 40.0, np.radians(30.0)
L, W = 0.5 * np.pi * R, 60.0


def _flat_grid(h: float):
    nx, ny = int(np.ceil(L / h)), int(np.ceil(W / h))
    X, Y = np.meshgrid(np.linspace(0, L, nx + 1), np.linspace(0, W, ny + 1), indexing="ij")
    points = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    idx = np.arange(X.size).reshape(X.shape)
    v0, v1, v2, v3 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return points, np.vstack([np.c_[v0, v1, v2], np.c_[v0, v2, v3]])


def _roll(points, stretch: float = 1.0):
    """The flat sheet rolled onto the cylinder about the line x = 0, z = R (axis along y), its
    hoop direction stretched by ``stretch``."""
    theta = stretch * points[:, 0] / R
    return np.column_stack([R * np.sin(theta), points[:, 1], R * (1 - np.cos(theta))])


def _designed(n: int = 400, seed: int = 1, theta_max: float = 0.4 * np.pi):
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0.05, theta_max, n)
    y = rng.uniform(5.0, W - 5.0, n)
    P = np.column_stack([R * np.sin(theta), y, R * (1 - np.cos(theta))])
    e_theta = np.column_stack([np.cos(theta), np.zeros(n), np.sin(theta)])
    helix = np.cos(BETA) * np.array([0.0, 1.0, 0.0]) + np.sin(BETA) * e_theta
    return theta, y, P, helix, e_theta


def _cylinder_errors(h: float):
    points, tris = _flat_grid(h)
    fmap = unforming.FormedMap(points, _roll(points), tris)
    theta, y, P, helix, _ = _designed()
    pb = fmap.pull_back(P, helix)
    pos = np.max(np.linalg.norm(pb.flat[:, :2] - np.column_stack([R * theta, y]), axis=1))
    exact = np.array([np.sin(BETA), np.cos(BETA)])
    ang = np.degrees(np.max(np.arccos(np.clip(pb.fibre[:, :2] @ exact, -1, 1))))
    return pos, ang, pb


def test_cylinder_pulls_back_to_its_development_at_second_order():
    """Designed points on the cylinder pull back to (R theta, y), helical fibres (30 deg to the
    axis) to straight lines at 30 deg; both errors fall by about 4 when h halves."""
    (p1, a1, pb1), (p2, a2, _) = _cylinder_errors(4.0), _cylinder_errors(2.0)
    assert p1 < 0.1 and a1 < 0.5  # mm, deg at h = 4 mm (chord error h^2/(8R) = 0.05 mm)
    assert p1 / p2 > 3.2 and a1 / a2 > 3.2, (p1, p2, a1, a2)
    assert np.all(pb1.distance < 4.0**2 / (8 * R) * 1.01)  # each point within the chord error
    assert np.allclose(pb1.stretch, 1.0, atol=1e-2)  # a rolled sheet keeps fibre lengths


def test_hoop_stretch_divides_the_development():
    """Rolled with its hoop direction stretched by lambda = 1.2: the flat preform is (R theta /
    lambda, y); a hoop fibre's flat length is 1/lambda of its designed length, an axial fibre's 1."""
    lam = 1.2
    points, tris = _flat_grid(1.0)
    fmap = unforming.FormedMap(points, _roll(points, lam), tris)
    theta, y, P, _, e_theta = _designed(theta_max=0.4 * np.pi)
    pb = fmap.pull_back(P, e_theta)
    assert np.max(np.abs(pb.flat[:, 0] - R * theta / lam)) < 2e-3
    assert np.max(np.abs(pb.flat[:, 1] - y)) < 2e-3
    assert np.allclose(pb.stretch, 1.0 / lam, atol=2e-3)
    axial = fmap.pull_back(P, np.tile([0.0, 1.0, 0.0], (len(P), 1)))
    assert np.allclose(axial.stretch, 1.0, atol=1e-12)


def test_round_trip_is_the_identity_on_the_formed_surface():
    """Points on the formed triangles (random barycentric weights) pulled back and pushed
    forward come back to round-off; carried by the formed frame they are themselves, by the flat
    frame their pulled-back positions."""
    points, tris = _flat_grid(5.0)
    formed = _roll(points)
    fmap = unforming.FormedMap(points, formed, tris)
    rng = np.random.default_rng(3)
    t = rng.integers(0, len(tris), 300)
    w = rng.dirichlet([1.0, 1.0, 1.0], 300)
    P = np.einsum("ki,kij->kj", w, formed[tris[t]])
    back = fmap.pull_back(P)
    assert np.max(back.distance) < 1e-10
    assert np.max(np.linalg.norm(fmap.push_forward(back.flat) - P, axis=1)) < 1e-10
    # carried by the frames of the history: the formed frame gives P, the flat start the flat points
    assert np.max(np.linalg.norm(fmap.carry(back, formed - points) - P, axis=1)) < 1e-10
    assert np.max(np.linalg.norm(fmap.carry(back, 0 * points) - back.flat, axis=1)) < 1e-12


def test_bad_forming_maps_are_refused():
    points, tris = _flat_grid(10.0)
    with pytest.raises(ValueError, match="must both be"):
        unforming.FormedMap(points, points[:-1], tris)
    with pytest.raises(ValueError, match="indices into"):
        unforming.FormedMap(points, points, tris + len(points))
    bent = points.copy()
    bent[0, 2] = 1.0
    with pytest.raises(ValueError, match="flat"):
        unforming.FormedMap(bent, points, tris)


def test_cts_strips_are_translates_with_the_trajectory_tangent():
    """Strips of a sheared trajectory x = 0.1 y + 5 sin(y / 50): every row's vertices are the
    trajectory's point plus multiples of the width; each cell's fibre is the tangent at its row's
    mid-height; the CTS error of that field is 0, of the field turned by 5 deg it is 5 deg; the
    strips extend the trajectory straight beyond its ends."""
    y = np.linspace(0.0, 200.0, 401)
    line = np.column_stack([0.1 * y + 5 * np.sin(y / 50), y])
    pts, tris, fib = unforming.cts_strips(line, 4.0, (-30.0, 40.0), (0.0, 200.0), dy=2.0)
    x_line = np.interp(pts[:, 1], line[:, 1], line[:, 0])
    k = (pts[:, 0] - x_line) / 4.0
    assert np.allclose(k, np.round(k), atol=1e-9)
    assert pts[:, 0].min() <= -30.0 and pts[:, 0].max() >= 40.0
    ext, _, ext_fib = unforming.cts_strips(line, 4.0, (-30.0, 40.0), (-20.0, 220.0), dy=2.0)
    low = ext[:, 1] < 0
    slope0 = (line[1, 0] - line[0, 0]) / (line[1, 1] - line[0, 1])
    k = (ext[low, 0] - (line[0, 0] + slope0 * ext[low, 1])) / 4.0
    assert low.any() and np.allclose(k, np.round(k), atol=1e-9)  # the straight extension below y = 0
    # each cell at its row's mid-height, where the row's chord is the tangent to O(dy^2); the
    # reference tangent is that of the 0.5 mm polyline segment starting there: off by at most
    # max|x''| 0.25 mm = 0.002 / mm x 0.25 mm = 0.0286 deg
    y = pts[tris, 1]
    mid = np.column_stack([pts[tris, 0].mean(axis=1), 0.5 * (y.min(axis=1) + y.max(axis=1))])
    assert np.max(unforming.cts_fibre_error(line, mid, fib)) < 0.0287
    c, s = np.cos(np.radians(5.0)), np.sin(np.radians(5.0))
    turned = np.column_stack([c * fib[:, 0] - s * fib[:, 1], s * fib[:, 0] + c * fib[:, 1], fib[:, 2]])
    assert np.allclose(unforming.cts_fibre_error(line, mid, turned), 5.0, atol=0.06)


def test_steering_radius_boundary_loop_and_rigid_fit():
    """A circular arc of radius 300 mm has steering radius 300; a straight line inf; the boundary
    of a triangulated square is its 4 x 10 edges; a rotated and shifted copy is fitted exactly."""
    phi = np.linspace(0, 0.8, 200)
    arc = 300.0 * np.column_stack([np.sin(phi), 1 - np.cos(phi)])
    assert unforming.steering_radius(arc) == pytest.approx(300.0, rel=1e-6)
    assert unforming.steering_radius(arc, smoothing=5.0) == pytest.approx(300.0, rel=1e-3)
    assert unforming.steering_radius(np.column_stack([phi, 2 * phi])) == np.inf
    X, Y = np.meshgrid(np.linspace(0, 1, 11), np.linspace(0, 1, 11), indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    idx = np.arange(X.size).reshape(X.shape)
    v0, v1, v2, v3 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    loop = unforming.boundary_loop(pts, np.vstack([np.c_[v0, v1, v2], np.c_[v0, v2, v3]]))
    assert len(loop) == 41 and np.array_equal(loop[0], loop[-1])
    assert unforming.polyline_length(loop) == pytest.approx(4.0, rel=1e-12)
    a = np.random.default_rng(0).normal(size=(50, 2))
    rot = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    R_fit, t_fit, worst = unforming.rigid_fit(a, a @ rot.T + [2.0, -1.0])
    assert np.allclose(R_fit, rot) and np.allclose(t_fit, [2.0, -1.0]) and worst < 1e-12


def test_steering_is_held_to_the_machines_smallest_radius():
    """A sine trajectory (amplitude 20 mm, wavelength 120 mm: radius 18.2 mm at its crests) held
    to 50 mm: its steering radius is 50 mm where the limit binds (to 1e-5, the stopping rule), it
    keeps its mid-span point and heights (on uneven heights too, the limit holds), and its slopes
    are the least-squares nearest to the original with the slope changes bounded: an independent bounded least-squares solve
    (scipy's lsq_linear, in the slope changes) at the result's bounds gives the same slopes to
    1e-6. A trajectory that already meets the limit is returned as it is; a negative limit is
    refused."""
    import scipy.optimize

    y = np.linspace(0.0, 240.0, 61)
    line = np.column_stack([20.0 * np.sin(2 * np.pi * y / 120.0), y])
    held = unforming.limit_steering(line, 50.0)
    assert unforming.steering_radius(line) < 20.0
    assert 50.0 * (1 - 1e-5) <= unforming.steering_radius(held) <= 50.0 * (1 + 1e-3)
    assert np.array_equal(held[:, 1], y) and held[30, 0] == pytest.approx(line[30, 0], abs=1e-12)
    dy = np.diff(y)
    s0, s = np.diff(line[:, 0]) / dy, np.diff(held[:, 0]) / dy
    a, b = s[:-1], s[1:]
    bound = dy[1:] * np.sqrt((1 + a * a) * (1 + b * b) * (4 + (a + b) ** 2)) / (2 * 50.0)
    # s = s_1 + cumulative changes: a least-squares problem with box bounds on the changes
    n = len(s0)
    M = np.tril(np.ones((n, n)))  # s_i = q_0 + sum_(j <= i, j >= 1) q_j
    w = np.sqrt(dy)[:, None]
    lo, hi = np.concatenate([[-np.inf], -bound]), np.concatenate([[np.inf], bound])
    q = scipy.optimize.lsq_linear(w * M, w[:, 0] * s0, bounds=(lo, hi), tol=1e-14, method="bvls").x
    assert np.max(np.abs(M @ q - s)) < 1e-6
    uneven = np.sort(np.concatenate([[0.0, 240.0], np.random.default_rng(3).uniform(0, 240, 59)]))
    bumpy = np.column_stack([20.0 * np.sin(2 * np.pi * uneven / 120.0), uneven])  # (uneven heights too)
    assert unforming.steering_radius(unforming.limit_steering(bumpy, 50.0)) >= 50.0 * (1 - 1e-5)
    phi = np.linspace(0, 0.8, 81)
    arc = 300.0 * np.column_stack([1 - np.cos(phi), np.sin(phi)])
    assert np.array_equal(unforming.limit_steering(arc, 50.0), arc)
    with pytest.raises(ValueError, match="min_radius"):
        unforming.limit_steering(line, -1.0)


def test_cts_projection_by_mean_or_midrange():
    """One row of fibres, 90 % of its area at slope 0 and 10 % at slope 1: the least-squares
    projection is the mean slope 0.1, the midrange the midpoint of the 5th and 95th
    percentiles, 0.5; an unknown statistic is refused."""
    P = np.column_stack([np.zeros(10), np.linspace(1.0, 9.0, 10)])
    a = np.array([[0.0, 1.0, 0.0]] * 9 + [[1.0, 1.0, 0.0]])
    for statistic, want in (("mean", 0.1), ("midrange", 0.5)):
        y, slope = unforming.cts_slopes(P, a, np.ones(10), np.array([0.0, 10.0]), statistic)
        assert y.tolist() == [5.0] and slope[0] == pytest.approx(want, abs=1e-15), statistic
    with pytest.raises(ValueError, match="statistic"):
        unforming.cts_slopes(P, a, np.ones(10), np.array([0.0, 10.0]), "median")


def test_cts_courses_each_lay_their_own_trajectory(tmp_path):
    """Two courses, trajectories x = -30 + 0.1 y and x = 30 - 0.2 y: a point is laid by the course
    whose trajectory is nearest in x at its y (also beyond the trajectories' ends, continued
    straight), with that trajectory's tangent; the courses' and the trajectory's files read back as written; a
    preform folder with it forms with both; a malformed file is refused, naming it."""
    from fenform.forming import FlatPreform

    y = np.linspace(0.0, 200.0, 21)
    courses = [np.column_stack([-30 + 0.1 * y, y]), np.column_stack([30 - 0.2 * y, y])]
    P = np.array([[-20.0, 50.0], [10.0, 50.0], [-1.0, 190.0], [-40.0, 300.0]])
    assert unforming.course_of(courses, P).tolist() == [0, 1, 1, 1]
    t = unforming.cts_tangent(courses, P)
    want = np.array([[0.1, 1.0], [-0.2, 1.0], [-0.2, 1.0], [-0.2, 1.0]])
    assert np.allclose(t[:, :2], want / np.linalg.norm(want, axis=1, keepdims=True), atol=1e-12)
    assert np.allclose(unforming.cts_fibre_error(courses, P, t), 0.0, atol=1e-6)
    unforming.write_courses(tmp_path / "course_paths.csv", courses)
    back = unforming.read_courses(tmp_path)
    assert len(back) == 2 and all(np.allclose(a, b, atol=1e-9) for a, b in zip(back, courses))
    (tmp_path / "outline.csv").write_text("x_mm,y_mm\n-60,0\n60,0\n60,200\n-60,200\n")
    unforming.write_trajectory(tmp_path / "fibre_path.csv", np.column_stack([courses[1], np.ones(len(y))]))
    assert np.allclose(np.loadtxt(tmp_path / "fibre_path.csv", delimiter=",", skiprows=1), courses[1], atol=1e-9)
    pre = FlatPreform.from_unforming(tmp_path)
    angle = pre.fibre_angle(P[:, 0], P[:, 1])
    assert np.allclose(np.column_stack([np.cos(angle), np.sin(angle)]), t[:, :2], atol=1e-12)
    (tmp_path / "course_paths.csv").write_text("course,x_mm,y_mm\n0,0,0\n0,1,2\n2,0,0\n")
    with pytest.raises(ValueError, match="course_paths.csv"):
        unforming.read_courses(tmp_path)


def test_the_correction_loop_converges_at_its_relaxation_rate():
    """A synthetic forming: the flat plane mapped affinely onto a tilted, sheared plane (x = A X),
    the design the image of a CTS field of slope s*(y) = 0.2 sin(y / 40). Pulling the design back
    through the map gives that field exactly (per row of the CTS projection: its mean), so the loop
    from a straight trajectory converges to it as (1 - omega)^k: the error halves each iteration
    at omega = 0.5, and one step of omega = 1 lands on it."""
    A = np.array([[0.9, 0.2], [0.1, 1.1], [0.3, -0.2]])  # 3 x 2: flat -> formed
    X, Y = np.meshgrid(np.linspace(-30, 30, 31), np.linspace(0, 200, 201), indexing="ij")
    flat = np.column_stack([X.ravel(), Y.ravel()])
    s_star = lambda y: 0.2 * np.sin(y / 40.0)  # noqa: E731
    a_star = np.column_stack([s_star(flat[:, 1]), np.ones(len(flat))])
    design = a_star @ A.T  # the design's fibres on the formed plane (un-normalised)
    # the pull-back through the map: F^+ a_d, F = A everywhere
    F = np.broadcast_to(A, (len(flat), 3, 2))
    a0, _ = unforming.pulled_back_fibres(F, design / np.linalg.norm(design, axis=1, keepdims=True))
    edges = np.linspace(0, 200, 41)
    y_mid, target = unforming.cts_slopes(flat, a0, np.ones(len(flat)), edges)
    assert np.max(np.abs(target - s_star(flat[:, 1]).reshape(X.shape)[0, :-1].reshape(-1, 5).mean(axis=1))) < 1e-9
    y = np.linspace(0, 200, 101)
    line = np.column_stack([np.zeros_like(y), y])
    err = []
    for _ in range(4):
        line = unforming.relaxed_trajectory(line, y_mid, target, relaxation=0.5)
        slope = np.diff(line[:, 0]) / np.diff(line[:, 1])
        y_seg = 0.5 * (y[1:] + y[:-1])
        inner = (y_seg > y_mid[0]) & (y_seg < y_mid[-1])
        err.append(np.max(np.abs(slope - np.interp(y_seg, y_mid, target))[inner]))
    assert np.allclose(np.array(err[1:]) / np.array(err[:-1]), 0.5, rtol=1e-9), err
    once = unforming.relaxed_trajectory(np.column_stack([np.zeros_like(y), y]), y_mid, target, relaxation=1.0)
    slope = np.diff(once[:, 0]) / np.diff(once[:, 1])
    assert np.max(np.abs(slope - np.interp(y_seg, y_mid, target))) < 1e-12
    # the rows' targets are s* to the rows' discretisation: the grid's 5 points a row sit 0.5 mm
    # below its mid-height (0.5 mm x max|s*'| = 2.5e-3) and s* is curved (max|s*''| 25/24 mm^2)
    assert np.max(np.abs(target - s_star(y_mid))) < 2.5e-3 + 0.2 / 1600 * 25 / 24 + 1e-9
    assert once[50, 0] == 0.0  # through the old trajectory at mid-span
    with pytest.raises(ValueError, match="relaxation"):
        unforming.relaxed_trajectory(line, y_mid, target, relaxation=0.0)
