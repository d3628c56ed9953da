"""Kinematic drape / un-drape (fenform.drape): the pin-jointed net against closed forms.

* Hazzidakis: for a Chebyshev net with geodesic generators at 90 degrees the shear at a node is
  the integral of K dA over the curvilinear rectangle spanned by the generators and the two fibres
  through it (A/R^2 on a sphere), with the sign of the quadrant; second order in the spacing.
* a developable surface (cylinder) drapes without shear from any seed direction;
* every segment has the chord length ``spacing`` and every node lies on the surface;
* un-draping a draped net gives the undrawn fabric, and draping an un-draped net gives it back.

Plain numpy on each rank (no MPI communication): the file runs as it is under ``mpirun -n 2``.
"""

from __future__ import annotations

import numpy as np
import pytest

from fenform.drape import DrapeResult, drape, drape_preform, net_geometry, regular_net, undrape, undrape_surface
from fenform.tools import Cylinder, Sphere

R = 100.0  # sphere radius, mm
POLE = np.array([0.0, 0.0, R])


class Torus:
    """A private duck-typed surface (only ``gap_and_normal``): the torus about z, radii a > b.

    Gaussian curvature K = cos(v) / (b (a + b cos v)), cos v = (rho - a) / b: both signs.
    """

    def __init__(self, a: float, b: float):
        self.a, self.b = a, b

    def gap_and_normal(self, x):
        x = np.asarray(x, dtype=float)
        rho = np.hypot(x[:, 0], x[:, 1])
        e_rho = np.stack([x[:, 0] / rho, x[:, 1] / rho, np.zeros_like(rho)], axis=1)
        v = (rho - self.a)[:, None] * e_rho + x[:, 2:3] * np.array([0.0, 0.0, 1.0])
        d = np.linalg.norm(v, axis=1)
        return d - self.b, v / d[:, None]

    def gaussian_curvature(self, x):
        c = (np.hypot(x[..., 0], x[..., 1]) - self.a) / self.b
        return c / (self.b * (self.a + self.b * c))


def hazzidakis(res: DrapeResult, KdA: np.ndarray):
    """(node shear, integral of K dA in degrees with the quadrant's sign, interior?) for every net node
    off the generators; the integral over the cells of its rectangle by 2D prefix sums."""
    i0, j0 = res.seed_index
    ni, nj = res.shape
    m = res.mask
    out = []
    for si in (+1, -1):
        for sj in (+1, -1):
            La = ni - 1 - i0 if si > 0 else i0
            Lb = nj - 1 - j0 if sj > 0 else j0
            ci = i0 + np.arange(La) if si > 0 else i0 - 1 - np.arange(La)
            cj = j0 + np.arange(Lb) if sj > 0 else j0 - 1 - np.arange(Lb)
            integral = KdA[np.ix_(ci, cj)].cumsum(0).cumsum(1)       # NaN beyond the net
            I = i0 + si * np.arange(1, La + 1)
            J = j0 + sj * np.arange(1, Lb + 1)
            shear = res.node_shear[np.ix_(I, J)]
            inner = (I[:, None] > 0) & (I[:, None] < ni - 1) & (J[None, :] > 0) & (J[None, :] < nj - 1)
            Ic, Jc = np.meshgrid(np.clip(I, 1, ni - 2), np.clip(J, 1, nj - 2), indexing="ij")
            interior = inner & m[Ic - 1, Jc] & m[Ic + 1, Jc] & m[Ic, Jc - 1] & m[Ic, Jc + 1]
            ok = m[np.ix_(I, J)] & np.isfinite(integral)
            out.append((shear[ok], si * sj * np.degrees(integral[ok]), interior[ok]))
    return tuple(np.concatenate(v) for v in zip(*out))


def max_angle(a, b, mask):
    """Max angle (deg) between the unit vector fields a and b over mask."""
    a, b = a[mask], b[mask]
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))).max())


@pytest.fixture(scope="module")
def sphere():
    return Sphere(radius=R)


@pytest.fixture(scope="module")
def sphere_nets(sphere):
    """Nets on the R = 100 sphere from the pole, fibre along x, out to the ball of radius 90 mm."""
    return {h: drape(sphere, POLE + [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], h, extent=90.0) for h in (5.0, 2.5, 1.25)}


# -------------------------------------------------------------------------------------- Hazzidakis

@pytest.mark.parametrize("h", [5.0, 2.5, 1.25])
def test_hazzidakis_sphere(sphere_nets, h):
    """Shear at every node (edge nodes too) = A / R^2 within 1 % where it is > 2 degrees."""
    res = sphere_nets[h]
    assert res.stopped == ("extent",) * 4 and not res.truncated
    shear, integral, _ = hazzidakis(res, res.area / R**2)
    big = np.abs(shear) > 2.0
    assert big.sum() > 100 and np.abs(shear).max() > 15.0          # a real test: shear up to ~20 degrees
    assert np.all(np.sign(shear[big]) == np.sign(integral[big]))   # + in (+,+), (-,-); - in the others
    rel = np.abs(shear[big] - integral[big]) / np.abs(integral[big])
    assert rel.max() < 0.01
    # measured: 6.2e-4 (h = 5), 1.8e-4 (2.5), 4.7e-5 (1.25)
    assert rel.max() < 3e-5 * h**2


def test_hazzidakis_sphere_converges_second_order(sphere_nets):
    errors = []
    hs = sorted(sphere_nets)
    for h in hs:
        shear, integral, interior = hazzidakis(sphere_nets[h], sphere_nets[h].area / R**2)
        sel = interior & (np.abs(shear) > 2.0)
        errors.append(np.max(np.abs(shear[sel] - integral[sel]) / np.abs(integral[sel])))
    rate = np.polyfit(np.log(hs), np.log(errors), 1)[0]
    assert 1.9 < rate < 2.1, (errors, rate)


def test_hazzidakis_torus_variable_curvature():
    """Where K varies and changes sign (a torus, seed on the outer equator, oblique fibre): the shear
    follows the sum of K(centre) dA over the rectangle, the error falling as h^2."""
    torus = Torus(100.0, 40.0)
    errors = []
    hs = (4.0, 2.0, 1.0)
    for h in hs:
        res = drape(torus, [140.0, 0.0, 0.0], [0.0, 0.3, 1.0], h, extent=70.0)
        K = torus.gaussian_curvature(res.centres)
        assert np.nanmin(K) < 0 < np.nanmax(K)
        shear, integral, _ = hazzidakis(res, K * res.area)
        assert np.abs(shear).max() > 15.0
        errors.append(np.abs(shear - integral).max())
    rate = np.polyfit(np.log(hs), np.log(errors), 1)[0]
    assert errors[1] < 0.05 and 1.8 < rate < 2.2, (errors, rate)   # measured 0.175, 0.044, 0.011 deg


# ---------------------------------------------------------------------------------- developable

@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0, 90.0, 137.0])
def test_cylinder_drapes_without_shear(angle):
    """On a cylinder (R = 80) every net with geodesic generators at 90 degrees is unsheared, for any
    seed direction -- not only along the axis. The discrete net is exact too: it is the orbit of the
    seed under two screw motions of the cylinder, and both measures (cell centre, central
    differences at the nodes) see the seed's 90 degrees at every cell / node."""
    cyl = Cylinder(axis=[0.0, 1.0, 0.0], radius=80.0)
    a = np.radians(angle)
    res = drape(cyl, [0.0, 0.0, 85.0], [np.sin(a), np.cos(a), 0.0], 3.0, extent=100.0)
    assert res.stopped == ("extent",) * 4 and res.n_nodes > 3000
    assert np.abs(res.shear[res.cell_mask]).max() < 1e-8
    m = res.mask
    interior = np.zeros_like(m)
    interior[1:-1, 1:-1] = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    assert np.abs(res.node_shear[interior]).max() < 1e-8
    # at the edge of the net the node measure is a one-sided (second-order) difference: O(h^2)
    assert np.nanmax(np.abs(res.node_shear)) < 0.05
    # and un-draped it is the regular grid: the cylinder develops isometrically onto the plane
    flat = undrape(res)
    assert np.nanmax(np.abs(flat - regular_net(res.shape, res.seed_index, 3.0))) < 1e-9


# ----------------------------------------------------------------------------- node exactness

@pytest.mark.parametrize("surface_name", ["sphere", "cylinder", "torus"])
def test_segments_have_spacing_and_nodes_on_surface(surface_name):
    h = 3.0
    surf, seed, direction = {
        "sphere": (Sphere(radius=R), POLE, [1.0, 0.0, 0.0]),
        "cylinder": (Cylinder(axis=[0.0, 1.0, 0.0], radius=80.0), [0.0, 0.0, 80.0], [1.0, 1.0, 0.0]),
        "torus": (Torus(100.0, 40.0), [140.0, 0.0, 0.0], [0.0, 0.3, 1.0]),
    }[surface_name]
    res = drape(surf, seed, direction, h, extent=70.0)
    X = res.nodes
    gap, _ = surf.gap_and_normal(X[res.mask])
    assert np.abs(gap).max() < 1e-10
    for axis in (0, 1):
        seg = np.linalg.norm(np.diff(X, axis=axis), axis=-1)
        seg = seg[np.isfinite(seg)]
        assert len(seg) > 1000 and np.abs(seg - h).max() < 1e-10
    assert res.max_gap < 1e-10 and res.max_length_error < 1e-10
    # fibre directions: unit and tangent
    n_c = surf.gap_and_normal(res.centres[res.cell_mask])[1]
    for f in (res.fibre1, res.fibre2):
        fc = f[res.cell_mask]
        assert np.abs(np.linalg.norm(fc, axis=1) - 1).max() < 1e-12
        assert np.abs(np.einsum("ij,ij->i", fc, n_c)).max() < 1e-12


def test_generators_are_great_circles(sphere_nets):
    """The discrete geodesics from the pole along x and y stay in the planes y = 0 and x = 0."""
    res = sphere_nets[2.5]
    i0, j0 = res.seed_index
    g1 = res.nodes[:, j0][res.mask[:, j0]]
    g2 = res.nodes[i0, :][res.mask[i0, :]]
    assert np.abs(g1[:, 1]).max() < 1e-12 and np.abs(g2[:, 0]).max() < 1e-12
    # and the quadrants are mirror images: the net is symmetric about both planes
    X = res.nodes
    assert np.nanmax(np.abs(X[::-1, :, 0] + X[:, :, 0])) < 1e-9
    assert np.nanmax(np.abs(X[:, ::-1, 1] + X[:, :, 1])) < 1e-9


# -------------------------------------------------------------------------------- round trips

def test_undrape_of_a_draped_net_is_the_undrawn_fabric(sphere_nets):
    res = sphere_nets[2.5]
    flat = undrape(res)
    assert np.array_equal(np.isfinite(flat[..., 0]), res.mask)
    assert np.nanmax(np.abs(flat - regular_net(res.shape, res.seed_index, 2.5))) < 1e-9
    geo = net_geometry(flat)
    assert np.nanmax(np.abs(geo["shear"])) < 1e-9


def test_round_trip_drape_undrape_drape(sphere, sphere_nets):
    """undrape(drape(S)), re-draped onto S from the same seed (its cell geometry: the flat edge
    lengths, the generators' angles), gives the same net. Both directions solve the same equations
    (to a relative residual of 1e-12 per node), so the nodes agree to ~1e-11 mm and the fibre angles
    to ~(1e-11 mm / 2.5 mm) rad ~ 2.5e-10 deg (measured); 1e-8 deg leaves room for the error to
    grow along the ~40 cells between the seed and the edge of the net."""
    res = sphere_nets[2.5]
    again = drape_preform(sphere, POLE, [1.0, 0.0, 0.0], undrape(res))
    assert np.array_equal(again.mask, res.mask)
    assert np.nanmax(np.abs(again.nodes - res.nodes)) < 1e-9
    assert max_angle(again.fibre1, res.fibre1, res.cell_mask) < 1e-8
    assert max_angle(again.fibre2, res.fibre2, res.cell_mask) < 1e-8
    assert np.nanmax(np.abs(again.shear - res.shear)) < 1e-8


def _steered_flat(curved: bool):
    """A flat net that is not a regular grid: uneven segment lengths, sheared cells, and (curved)
    generators that are not straight."""
    x, y = np.moveaxis(regular_net((61, 61), spacing=2.0), -1, 0)
    L = 60.0
    if curved:
        return np.stack([x + 0.002 * y * y, y + 0.003 * x * x - 0.001 * x * y], axis=-1)
    return np.stack([x + 0.1 * x * np.abs(x) / L + 0.15 * x * y / L,
                     y - 0.1 * y * np.abs(y) / L + 0.1 * x * y / L + 0.05 * x * x * y * y / L**3], axis=-1)


@pytest.mark.parametrize("curved", [False, True])
def test_round_trip_of_a_designed_net(sphere, curved):
    """A designed 3D net (here: a steered flat net draped onto the sphere, shear -30..+45 deg) is
    un-draped back to its flat net to round-off and re-draped to itself. With curved generators only
    generators="develop" (turning angles kept) inverts the drape; "straight" assumes geodesics."""
    F = _steered_flat(curved)
    design = drape_preform(sphere, POLE, [1.0, 1.0, 0.0], F, extent=90.0)
    assert design.n_nodes > 3000 and design.max_length_error < 1e-10
    assert design.shear_range[1] - design.shear_range[0] > 50.0
    target = np.where(design.mask[..., None], F, np.nan)
    flat = undrape(design.nodes, design.mask, generators="develop", surface=sphere)
    assert np.nanmax(np.abs(flat - target)) < 1e-9
    again = drape_preform(sphere, POLE, [1.0, 1.0, 0.0], flat)
    assert np.array_equal(again.mask, design.mask)
    assert np.nanmax(np.abs(again.nodes - design.nodes)) < 1e-9
    assert max_angle(again.fibre1, design.fibre1, design.cell_mask) < 1e-8
    assert max_angle(again.fibre2, design.fibre2, design.cell_mask) < 1e-8
    straight = undrape(design.nodes, design.mask, generators="straight", surface=sphere)
    if curved:
        assert np.nanmax(np.abs(straight - target)) > 1.0
    else:
        assert np.nanmax(np.abs(straight - target)) < 1e-9
        # without normals the tangent planes are estimated from the net: still exact for straight
        assert np.nanmax(np.abs(undrape(design.nodes, design.mask) - target)) < 1e-9


# ------------------------------------------------------------------------------ API behaviour

def test_ud_is_the_same_net(sphere, sphere_nets):
    ud = drape(sphere, POLE, [1.0, 0.0, 0.0], 5.0, extent=90.0, kind="ud")
    woven = sphere_nets[5.0]
    assert ud.kind == "ud" and np.array_equal(ud.mask, woven.mask)
    assert np.nanmax(np.abs(ud.nodes - woven.nodes)) < 1e-12
    assert ud.fibre is ud.fibre1


def test_extent_predicate_lock_angle_and_n_max(sphere):
    # a callable extent: the band |y| < 20 mm
    band = drape(sphere, POLE, [1.0, 0.0, 0.0], 4.0, extent=lambda p: (np.abs(p[:, 1]) < 20.0) & (p[:, 2] > 0))
    assert np.all(np.abs(band.nodes[band.mask][:, 1]) < 20.0) and band.stopped == ("extent",) * 4
    # a locking angle: the net stops where the cell shear would pass it
    locked = drape(sphere, POLE, [1.0, 0.0, 0.0], 4.0, extent=95.0, lock_angle=10.0)
    free = drape(sphere, POLE, [1.0, 0.0, 0.0], 4.0, extent=95.0)
    assert np.abs(free.shear[free.cell_mask]).max() > 20.0
    assert np.abs(locked.shear[locked.cell_mask]).max() < 10.0 + 0.05
    assert locked.n_nodes < free.n_nodes
    # n_max: truncated generators
    short = drape(sphere, POLE, [1.0, 0.0, 0.0], 4.0, n_max=5)
    assert short.truncated and short.shape == (11, 11) and short.mask.all()
    # no extent: the generators run on round the sphere (n_max = 60 segments: 240 mm, 137 degrees),
    # and the net stops where its cells lock, just before the families become parallel
    whole = drape(sphere, POLE, [1.0, 0.0, 0.0], 4.0, n_max=60)
    shear = np.abs(whole.shear[whole.cell_mask])
    assert whole.truncated and 89.0 < shear.max() < 90.0
    assert 0.5 * whole.mask.size < whole.n_nodes < whole.mask.size
    assert whole.max_gap < 1e-10 and whole.max_length_error < 1e-10


def test_undrape_surface_and_oblique_seed(sphere):
    """A seed off the surface and off the pole, a direction not tangent: both projected."""
    seed = np.array([30.0, 10.0, 95.0])
    res = undrape_surface(sphere, seed, [1.0, 0.5, 0.7], 3.0, extent=50.0)
    x0 = res.nodes[res.seed_index]
    assert abs(np.linalg.norm(x0) - R) < 1e-12
    assert np.linalg.norm(np.cross(x0, seed)) < 1e-9                 # the closest point
    n0 = x0 / R
    d = np.array([1.0, 0.5, 0.7])
    d = (d - (d @ n0) * n0) / np.linalg.norm(d - (d @ n0) * n0)
    i0, j0 = res.seed_index
    c1 = res.nodes[i0 + 1, j0] - res.nodes[i0 - 1, j0]             # the family-1 tangent at the seed
    c1 -= (c1 @ n0) * n0
    assert np.linalg.norm(np.cross(c1 / np.linalg.norm(c1), d)) < 1e-12 and c1 @ d > 0
    assert np.nanmax(np.abs(res.flat - regular_net(res.shape, res.seed_index, 3.0))) < 1e-9


def test_bad_input(sphere):
    with pytest.raises(ValueError, match="normal"):
        drape(sphere, POLE, [0.0, 0.0, 1.0], 2.0, extent=10.0)
    with pytest.raises(ValueError, match="kind"):
        drape(sphere, POLE, [1.0, 0.0, 0.0], 2.0, extent=10.0, kind="knit")
    with pytest.raises(ValueError, match="spacing"):
        drape(sphere, POLE, [1.0, 0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="outside"):
        drape(sphere, POLE, [1.0, 0.0, 0.0], 2.0, extent=lambda p: p[:, 2] < 0)


# ------------------------------------------------------------------------------- the real mould

def test_twisted_plate_part():
    """The twisted-plate part (docs/design.md section 4; a HeightField of the mould), seed at mid-span
    mid-chord, fibre spanwise: the net stays on the part and follows Hazzidakis with the mould's own
    Gaussian curvature (K = det Hess T / (1 + |grad T|^2)^2, Hessian by central differences of grad T),
    the error falling as h^2 (measured 0.042, 0.011, 0.0027 deg at h = 8, 4, 2 for |shear| up to 4.8)."""
    from fenform import mould
    from fenform.tools import HeightField

    plate = mould.TwistedPlate()

    def grad(x, y):
        return tuple(np.moveaxis(plate.gradient(x, y), -1, 0))

    def gaussian_curvature(p, e=1e-4):
        x, y = p[..., 0], p[..., 1]
        gx, gy = grad(x, y)
        fxx = (grad(x + e, y)[0] - grad(x - e, y)[0]) / (2 * e)
        fxy = (grad(x, y + e)[0] - grad(x, y - e)[0]) / (2 * e)
        fyy = (grad(x, y + e)[1] - grad(x, y - e)[1]) / (2 * e)
        return (fxx * fyy - fxy**2) / (1 + gx**2 + gy**2) ** 2

    tool = HeightField(plate.height, grad)
    d_eta, _ = plate.tangents(0.5, 0.0)
    errors = []
    def on_part(p):
        return plate.region(p[:, 0], p[:, 1]) == mould.PART

    for h in (8.0, 4.0):
        res = drape(tool, plate.point(0.5, 0.0), d_eta, h, extent=on_part)
        assert res.stopped == ("extent",) * 4
        assert np.all(plate.region(res.nodes[res.mask][:, 0], res.nodes[res.mask][:, 1]) == mould.PART)
        assert res.max_gap < 1e-9 and res.max_length_error < 1e-10     # HeightField: gap to its 1e-10 mm
        centres = np.where(res.cell_mask[..., None], res.centres, 0.0)
        KdA = np.where(res.cell_mask, gaussian_curvature(centres) * res.area, np.nan)
        shear, integral, _ = hazzidakis(res, KdA)
        assert np.abs(shear).max() > 4.0
        errors.append(np.abs(shear - integral).max())
        assert np.nanmax(np.abs(undrape(res) - regular_net(res.shape, res.seed_index, h))) < 1e-9
    assert errors[1] < 0.02 and errors[0] / errors[1] > 3.5, errors
