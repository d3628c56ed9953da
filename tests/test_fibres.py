"""As-designed fibre paths: the heat-method geodesic distance and the shot geodesic parallels
against closed forms, and the designed fibre field on the twisted plate against the parallels.

Measured (P2, t = h^2): cylinder R = 50, max error 0.081, 0.039, 0.020 mm at h = 8.7, 4.4,
2.2 mm; cone (half-angle 40 deg) 0.25, 0.12, 0.063 mm at h = 11.4, 5.7, 2.9 mm: rate 1.0.
Shot parallels on a sphere: 4e-8 mm and 1.5e-6 deg.
"""

import numpy as np
import pytest
from mpi4py import MPI

from fenform import compat, fibres, forming, post
from fenform.kinematics import Sheet


def structured_surface(comm, n1, n2, mapping, a=(0.0, 1.0), b=(0.0, 1.0)):
    """A structured triangle mesh of [a0, a1] x [b0, b1] mapped to 3D by mapping(p, q) -> (3, n)."""
    if comm.rank == 0:
        p, q = np.meshgrid(np.linspace(*a, n1 + 1), np.linspace(*b, n2 + 1), indexing="ij")
        pts = np.asarray(mapping(p.ravel(), q.ravel())).T
        idx = np.arange((n1 + 1) * (n2 + 1)).reshape(n1 + 1, n2 + 1)
        v0, v1, v2, v3 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        cells = np.vstack([np.c_[v0, v1, v2], np.c_[v0, v2, v3]])
    else:
        pts, cells = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return compat.create_triangle_mesh(comm, cells, pts)


R = 50.0  # cylinder radius, mm


def cylinder(n):
    """phi in [-1, 1] rad, y in [0, 100]; source the generator phi = 0 (x = 0)."""
    return structured_surface(MPI.COMM_WORLD, 2 * n, n, lambda p, q: (R * np.sin(p), q, R * np.cos(p)),
                              a=(-1.0, 1.0), b=(0.0, 100.0))


BETA = np.radians(40.0)  # cone half-angle


def cone(n):
    """A cone (axis y, apex at 0) wrapped from the rectangle [100, 200] x [-50, 50] of its
    development: (xi, zeta) -> polar (rho, delta) -> r = rho, psi = delta / sin(beta).
    The source is the ruling zeta = 0; the long sides are parallel to it in the
    development, as the part's edges are nearly parallel to its mid-chord."""
    def m(xi, zeta):
        r, psi = np.hypot(xi, zeta), np.arctan2(zeta, xi) / np.sin(BETA)
        return (r * np.sin(BETA) * np.sin(psi), r * np.cos(BETA), r * np.sin(BETA) * np.cos(psi))
    return structured_surface(MPI.COMM_WORLD, n, n, m, a=(100.0, 200.0), b=(-50.0, 50.0))


def _error(mesh, d, exact, mask=None):
    x = d.function_space.tabulate_dof_coordinates()
    n = d.function_space.dofmap.index_map.size_local
    e = np.abs(d.x.array[:n] - exact(x[:n].T))
    if mask is not None:
        e = e[mask(x[:n].T)]
    return mesh.comm.allreduce(e.max() if len(e) else 0.0, op=MPI.MAX)


def _rate(hs, errs):
    return np.polyfit(np.log(hs), np.log(errs), 1)[0]


def test_cylinder_distance_converges():
    """On a cylinder the distance to a generator is R |phi| (the surface is developable)."""
    hs, errs = [], []
    for n in (10, 20, 40):
        mesh = cylinder(n)
        d = fibres.geodesic_distance(mesh, lambda x: np.isclose(x[0], 0.0))
        errs.append(_error(mesh, d, lambda x: R * np.abs(np.arctan2(x[0], x[2]))))
        hs.append(fibres.mean_edge_length(mesh))
    rate = _rate(hs, errs)
    print("cylinder: h", np.round(hs, 2), "max error (mm)", errs, "rate", rate)
    # the heat method with t ~ h^2 converges at first order (Crane et al. 2013, section 3.2.4);
    # 0.08 mm is 2 % of the default 4 mm strip width
    assert errs[-1] < 0.08
    assert 0.8 < rate < 1.6, (rate, errs)


def test_cone_distance_converges():
    """On a cone the geodesic distance is the plane distance in its development: the point
    at (r, psi) is r |sin(psi sin beta)| from the ruling psi = 0."""
    def exact(x):
        r = np.sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2)
        return r * np.abs(np.sin(np.arctan2(x[0], x[2]) * np.sin(BETA)))

    hs, errs = [], []
    for n in (10, 20, 40):
        mesh = cone(n)
        d = fibres.geodesic_distance(mesh, lambda x: np.isclose(x[0], 0.0))
        errs.append(_error(mesh, d, exact))
        hs.append(fibres.mean_edge_length(mesh))
    rate = _rate(hs, errs)
    print("cone: h", np.round(hs, 2), "max error (mm)", errs, "rate", rate)
    assert errs[-1] < 0.08  # 2 % of the default strip width
    assert 0.8 < rate < 1.6, (rate, errs)


def test_fibre_direction_unit_tangent_and_oriented():
    mesh = cylinder(20)
    d = fibres.signed(fibres.geodesic_distance(mesh, lambda x: np.isclose(x[0], 0.0)), lambda x: x[0])
    sheet = Sheet(mesh)
    a = post_cellwise(fibres.fibre_direction(sheet, d), mesh)
    n = post_cellwise(sheet.N0, mesh)
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-12)
    assert np.max(np.abs(np.sum(a * n, axis=1))) < 1e-8
    assert np.all(a[:, 1] > 0)  # root -> tip along +y
    # on a cylinder the level sets of the distance to a generator are generators: a = e_y
    assert np.max(np.abs(a[:, 1] - 1.0)) < 1e-4


def post_cellwise(expr, mesh):
    from fenform import post

    f = post.cellwise(expr, mesh)
    nloc = mesh.topology.index_map(2).size_local
    return f.x.array.reshape(-1, 3)[:nloc]


class Sphere:
    """A sphere of radius 100 mm, the equator the source curve s = 0, in parameters that are not
    arclength: longitude phi = 1.2 (eta - 1/2), latitude lambda = atan(s / R). The geodesic
    distance to the equator is R lambda and its parallels are the circles of latitude."""

    R, K = 100.0, 1.2

    def _angles(self, eta, s):
        eta, s = np.broadcast_arrays(np.asarray(eta, float), np.asarray(s, float))
        return self.K * (eta - 0.5), np.arctan(s / self.R), s

    def point(self, eta, s):
        ph, la, _ = self._angles(eta, s)
        return self.R * np.stack([np.sin(la), np.cos(la) * np.sin(ph), np.cos(la) * np.cos(ph)], -1)

    def tangents(self, eta, s):
        ph, la, s = self._angles(eta, s)
        x_eta = self.K * self.R * np.stack([0 * ph, np.cos(la) * np.cos(ph), -np.cos(la) * np.sin(ph)], -1)
        x_s = np.stack([np.cos(la), -np.sin(la) * np.sin(ph), -np.sin(la) * np.cos(ph)], -1)
        return x_eta, x_s / (1 + (s / self.R) ** 2)[..., None]

    def inverse(self, x, y):
        la = np.arcsin(np.clip(x / self.R, -1, 1))
        ph = np.arcsin(np.clip(y / (self.R * np.cos(la)), -1, 1))
        return ph / self.K + 0.5, self.R * np.tan(la), np.ones(np.shape(x), bool)


def test_shot_parallels_on_a_sphere():
    """Distance R lambda and fibres along the circles of latitude, to 3x what was measured
    (4e-8 mm, 1.5e-6 deg), at 2000 random points up to 55 mm from the equator; beyond the
    shot geodesics is an error naming them."""
    sphere = Sphere()
    parallels = fibres.GeodesicParallels(sphere, (0.0, 1.0), reach=60.0)
    rng = np.random.default_rng(0)
    la, ph = rng.uniform(-0.55, 0.55, 2000), rng.uniform(-0.55, 0.55, 2000)
    X = sphere.R * np.stack([np.sin(la), np.cos(la) * np.sin(ph), np.cos(la) * np.cos(ph)], -1)
    assert np.max(np.abs(parallels.distance(X) - sphere.R * la)) < 1.5e-7
    east = np.stack([0 * ph, np.cos(ph), -np.sin(ph)], -1)
    cos = np.einsum("nk,nk->n", parallels.fibre(X), east)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 5e-6
    far = sphere.point(0.5, sphere.R * np.tan(0.8))[None, :]
    with pytest.raises(ValueError, match="beyond the shot geodesics"):
        parallels.distance(far)
    with pytest.raises(ValueError, match="reach"):
        fibres.GeodesicParallels(sphere, reach=0.0)


def test_no_source_is_an_error():
    mesh = cylinder(4)
    with pytest.raises(ValueError, match="source"):
        fibres.geodesic_distance(mesh, lambda x: x[0] > 1e9)


# --------------------------------------------------------------------------------------
# the as-designed preform on the twisted plate
# --------------------------------------------------------------------------------------
from fenform import mould  # noqa: E402  (a broken module fails these tests, not skips them)


@pytest.fixture(scope="module")
def designs():
    plate = mould.TwistedPlate()
    return plate, {h: fibres.design_preform(plate, h=h, width=4.0) for h in (8.0, 4.0, 2.0)}


@pytest.fixture(scope="module")
def heat_designs():
    plate = mould.TwistedPlate()
    return plate, {h: fibres.design_preform(plate, h=h, width=4.0, method="heat") for h in (8.0, 4.0, 2.0)}


def test_strip_width_within_two_percent(heat_designs):
    """The heat method: every strip's 3D width (distance from each point of a fibre line to the
    next line) within 2 % of w at the default 4 mm mesh; the deviation falls with h at first
    order (measured 2.7, 1.5, 0.8 % at h = 8, 4, 2 mm)."""
    plate, ds = heat_designs
    dev = {h: fibres.strip_width_deviation(d.net, 4.0) for h, d in ds.items()}
    print("strip width deviation", dev)
    assert dev[4.0] < 0.02
    assert dev[2.0] < dev[4.0] < dev[8.0]
    rate = _rate([8.0, 4.0, 2.0], [dev[8.0], dev[4.0], dev[2.0]])
    assert 0.6 < rate < 1.6, rate


def test_geodesic_strip_width(designs):
    """The shot parallels: every strip's 3D width within 0.3 % of w at 4 mm (measured 0.30,
    0.085, 0.035 % at h = 8, 4, 2 mm: the net's own row spacing), falling with h."""
    plate, ds = designs
    dev = {h: fibres.strip_width_deviation(d.net, 4.0) for h, d in ds.items()}
    print("strip width deviation", dev)
    assert dev[4.0] < 0.003 and dev[8.0] < 0.009
    assert dev[2.0] < dev[4.0] < dev[8.0]


def test_parallels_on_the_twisted_plate(designs):
    """The parallels of the mid-chord curve on the twisted plate obey the Gauss lemma: the
    distance's derivative along the surface is 1 across the fibres and 0 along them (central
    differences over 0.01 mm, measured 6e-9), d = 0 on the curve, and d is antisymmetric in its
    sign: the s > 0 side positive."""
    plate, ds = designs
    parallels = ds[4.0].parallels
    rng = np.random.default_rng(2)
    e = rng.uniform(0.0, 1.0, 500)
    s = rng.uniform(-0.5, 0.5, 500) * plate.chord(e)
    X, n = plate.point(e, s), plate.normal(e, s)
    a = parallels.fibre(X)
    across = np.cross(a, n)
    step = 0.01
    for direction, want in ((across, 1.0), (a, 0.0)):
        slope = (parallels.distance(X + step * direction) - parallels.distance(X - step * direction)) / (2 * step)
        assert np.max(np.abs(np.abs(slope) - want)) < 2e-8
    assert np.max(np.abs(parallels.distance(plate.point(e, 0 * e)))) < 1e-10
    assert np.all(np.sign(parallels.distance(X)) == np.sign(s))


def _fibre_error_at_centroids(plate, design, parallels):
    """The angle (deg) between the design's cell fibres and the parallels' at the cells'
    centroids over the part, and the cells' areas."""
    nloc = design.mesh.topology.index_map(2).size_local
    a = post_cellwise(fibres.fibre_direction(Sheet(design.mesh), design.d), design.mesh)
    x, g = design.mesh.geometry.x, compat.geometry_dofmap(design.mesh)[:nloc, :3]
    c = x[g].mean(axis=1)
    e, s, _ = plate.inverse(c[:, 0], c[:, 1])
    on = (e >= 0) & (e <= 1) & (np.abs(s) <= plate.chord(e) / 2)
    area = 0.5 * np.linalg.norm(np.cross(x[g[:, 1]] - x[g[:, 0]], x[g[:, 2]] - x[g[:, 0]]), axis=1)
    ang = forming.tangent_angle_deg(a[on], parallels.fibre(c[on]), plate.normal(e[on], s[on]))
    return ang, area[on]


def test_designed_fibre_field_against_the_parallels(designs, heat_designs):
    """At 4 mm the geodesic design's cell fibres are within 0.003 deg of the shot parallels at
    the 95th percentile over the part (measured 0.0010 deg): it is the P2 interpolant of the
    exact distance. The heat method's are 0.2-0.6 deg off (measured p95 0.35 deg): the test
    tells them apart. Gathered over ranks."""
    plate, ds = designs
    parallels = ds[4.0].parallels
    comm = MPI.COMM_WORLD
    p95 = {}
    for name, design in (("geodesic", ds[4.0]), ("heat", heat_designs[1][4.0])):
        ang, w = _fibre_error_at_centroids(plate, design, parallels)
        ang, w = np.concatenate(comm.allgather(ang)), np.concatenate(comm.allgather(w))
        p95[name] = post.weighted_percentile(ang, w, 95.0)
    print("design fibres against the parallels, p95 (deg)", p95)
    assert p95["geodesic"] < 0.003
    assert 0.2 < p95["heat"] < 0.6
    assert ds[4.0].fibre_field()(plate.point(np.array([0.3]), np.array([10.0]))).shape == (1, 3)


def test_design_lines_span_the_part(designs):
    plate, ds = designs
    d = ds[4.0]
    # strips of 4 mm across a chord of 140 -> 110 mm: about 35 lines, symmetric about mid-chord
    assert 30 <= len(d.net_lines) <= 40
    assert d.net_lines[0] == pytest.approx(-d.net_lines[-1])
    ok = np.all(np.isfinite(d.net), axis=2)
    j0 = int(np.argmin(np.abs(d.net_lines)))
    assert ok[:, j0].all()  # the mid-chord line runs root to tip
    # the outermost lines are trimmed by the taper
    assert ok[:, 0].sum() < ok.shape[0] and ok[:, -1].sum() < ok.shape[0]
    # the mid-chord line lies on the mid-chord curve s = 0
    e, s, _ = plate.inverse(d.net[:, j0, 0], d.net[:, j0, 1])
    assert np.max(np.abs(s)) < 1e-6


def test_design_fibres_unit_tangent_root_to_tip(designs):
    plate, ds = designs
    d = ds[8.0]
    sheet = Sheet(d.mesh)
    a = post_cellwise(fibres.fibre_direction(sheet, d.d), d.mesh)
    n = post_cellwise(sheet.N0, d.mesh)
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-12)
    assert np.max(np.abs(np.sum(a * n, axis=1))) < 1e-8
    assert np.all(a[:, 1] > 0)  # root (y = 0) to tip (y = S)
