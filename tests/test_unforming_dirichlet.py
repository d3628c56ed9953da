"""Un-forming by prescribed diaphragms (``unforming.DirichletUnforming``) against closed forms.

The stack is a flat sheet rolled onto a cylinder of radius R (axis along y); its history unrolls
it: frame k of K is the sheet rolled onto radius R K / k, its hoop direction scaled by
1 + (k/K)(1/lambda - 1), so that un-forming stretches the diaphragms by lambda along the hoop.
The designed preform is a mesh of the exact cylinder (vertices on it).

* lambda = 1 (developable): the flat preform is the development (R theta, y), helical fibres
  straight lines at their helix angle; the errors (the facets' chord error) fall at second order;
* lambda > 1 (shear lag): hoop fibres of length L on diaphragms stretched by eps = lambda - 1
  slip within l = E1 t eps / (2 mu p_c) of their ends (friction mu p_c on both faces); the
  fibre strain grows linearly there, 2 mu p_c xi / (E1 t) at a distance xi from the end, and is
  eps in between, where nothing slides; tenfold friction shortens the slip zones tenfold, towards
  the tied limit (``pullback``, fibre strain eps everywhere).
"""

from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fenform import compat, unforming
from fenform.materials import FibreMembrane

R, W = 40.0, 60.0
TH0, TH1, Y0, Y1 = 0.1, 1.3, 20.0, 40.0  # the designed preform: theta in [TH0, TH1], y in [Y0, Y1]
BETA = np.radians(30.0)


def _stack(h: float, lam: float, frames: int):
    """The forming map (the formed frame: rolled onto R with the hoop scaled by 1/lam) and its
    history, frame 0 flat."""
    L = 1.05 * TH1 * R * lam
    nx, ny = int(np.ceil(L / h)), int(np.ceil(W / h))
    X, Y = np.meshgrid(np.linspace(0, L, nx + 1), np.linspace(0, W, ny + 1), indexing="ij")
    ref = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    idx = np.arange(X.size).reshape(X.shape)
    v0, v1, v2, v3 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.vstack([np.c_[v0, v1, v2], np.c_[v0, v2, v3]])

    def rolled(c):
        s = ref[:, 0] * (1.0 + c * (1.0 / lam - 1.0))  # the hoop arc length
        if c == 0:
            return np.column_stack([s, ref[:, 1], 0.0 * s])
        rc = R / c
        return np.column_stack([rc * np.sin(s / rc), ref[:, 1], rc * (1 - np.cos(s / rc))])

    history = [rolled(k / frames) - ref for k in range(frames + 1)]
    return unforming.FormedMap(ref, ref + history[-1], tris), history


def _preform(h: float, comm):
    """The designed preform on the exact cylinder, its (theta, y) at the vertices."""
    nt, ny = int(np.ceil((TH1 - TH0) * R / h)), int(np.ceil((Y1 - Y0) / h))
    if comm.rank == 0:
        T, Y = np.meshgrid(np.linspace(TH0, TH1, nt + 1), np.linspace(Y0, Y1, ny + 1), indexing="ij")
        pts = np.column_stack([R * np.sin(T.ravel()), Y.ravel(), R * (1 - np.cos(T.ravel()))])
        idx = np.arange(T.size).reshape(T.shape)
        v0, v1, v2, v3 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        cells = np.vstack([np.c_[v0, v1, v2], np.c_[v0, v2, v3]])
    else:
        pts, cells = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return compat.create_triangle_mesh(comm, cells, pts)


def _theta(P):
    return np.arctan2(P[:, 0], R - P[:, 2])


def _fibre(mesh, kind: str):
    """Hoop (e_theta) or helical (beta to the axis) fibres, as UFL of the position."""
    x = ufl.SpatialCoordinate(mesh)
    rho = ufl.sqrt(x[0] ** 2 + (R - x[2]) ** 2)
    e_theta = ufl.as_vector([(R - x[2]) / rho, 0.0, x[0] / rho])
    if kind == "hoop":
        return e_theta
    return np.cos(BETA) * ufl.as_vector([0.0, 1.0, 0.0]) + np.sin(BETA) * e_theta


def _unform(h, lam, fibre, mu=0.52, E1=149.0, slip_length=0.05, frames=8, comm=MPI.COMM_WORLD):
    fmap, history = _stack(h, lam, frames)
    mesh = _preform(h, comm)
    material = FibreMembrane(E1=E1, E2=10.0, G12=5.0, thickness=0.25)
    un = unforming.DirichletUnforming(mesh, _fibre(mesh, fibre), material, fmap, history, mu=mu, pressure=0.1,
                                      slip_length=slip_length)
    steps = un.run()
    return un, steps, fmap


def _cell_midpoints(mesh):
    n = mesh.topology.index_map(2).size_local
    return mesh.geometry.x[compat.geometry_dofmap(mesh)[:n, :3]].mean(axis=1)


def _development_errors(h):
    un, steps, _fmap = _unform(h, 1.0, "helix")
    comm = un.sheet.mesh.comm
    flat = un.X + un.sheet.u.x.array.reshape(-1, 3)
    exact = np.column_stack([R * _theta(un.X), un.X[:, 1], 0 * un.X[:, 1]])
    pos = comm.allreduce(float(np.max(np.linalg.norm(flat - exact, axis=1))), op=MPI.MAX)
    fields = un.flat_fields()
    n = un.sheet.mesh.topology.index_map(2).size_local
    a = fields["fibre_direction"].x.array.reshape(-1, 3)[:n]
    ang = np.degrees(np.arccos(np.clip(np.abs(a @ [np.sin(BETA), np.cos(BETA), 0.0]), 0, 1)))
    ang = comm.allreduce(float(ang.max()), op=MPI.MAX)
    # against the pull-back of the same nodes (the tied limit, exact for no relative strain)
    to_pullback = comm.allreduce(float(np.max(np.linalg.norm(flat - un.pulled.flat, axis=1))), op=MPI.MAX)
    return pos, ang, to_pullback, steps, un


def test_unrolled_cylinder_is_its_development_at_second_order():
    """Diaphragms that only unroll carry a helically steered preform to its development: node
    positions (R theta, y) and fibres at 30 deg to the axis, and the tied limit's answer node by
    node, with errors (the facets' chord error h^2 / (8R), which the faceted preform keeps as
    a stress-free length) falling at second order from h = 4 to 1 mm (observed order above 1.8
    over the two halvings); every frame an equilibrium in few Newton iterations."""
    (p4, a4, b4, steps, un), (p1, a1, b1, _, _) = _development_errors(4.0), _development_errors(1.0)
    assert steps[-1].frame == 0 and all(s.newton_iterations <= 6 and not s.cutbacks for s in steps)
    assert un.residual_norm() < 1e-8
    assert p4 < 0.1 and a4 < 0.1, (p4, a4)  # mm, deg at h = 4 (chord error 0.05 mm)
    for coarse, fine in ((p4, p1), (a4, a1), (b4, b1)):
        assert np.log2(coarse / fine) / 2 > 1.8, (coarse, fine)


@pytest.fixture(scope="module")
def shear_lag():
    """Hoop fibres, diaphragms stretched by 0.5 % on un-forming, E1 t = 250 N/mm: slip zones of
    l = 250 x 0.005 / (2 x 0.52 x 0.1) = 12.0 mm at both ends of the 48 mm fibres; h = 0.5 mm, a
    slip length of 1e-4 mm (the stick zone's regularisation length sqrt(E1 t l / (2 mu p_c)) is
    0.5 mm)."""
    eps, E1 = 0.005, 1000.0
    out = {}
    for mu in (0.52, 5.2):
        un, steps, _ = _unform(0.5, 1.0 + eps, "hoop", mu=mu, E1=E1, slip_length=1e-4, frames=10)
        mesh = un.sheet.mesh
        n = mesh.topology.index_map(2).size_local
        mid = _cell_midpoints(mesh)
        xi = R * np.minimum(_theta(mid) - TH0, TH1 - _theta(mid))  # distance to the nearer fibre end
        row = np.abs(mid[:, 1] - 0.5 * (Y0 + Y1)) < 0.5  # the middle rows, away from the free edges
        f = un.flat_fields()
        gathered = mesh.comm.allgather((xi[row], f["fibre_strain"].x.array[:n][row]))
        out[mu] = (np.concatenate([g[0] for g in gathered]), np.concatenate([g[1] for g in gathered]),
                   un, steps)
    return eps, E1 * 0.25, out


def test_shear_lag_slip_zones_and_linear_fibre_strain(shear_lag):
    """mu = 0.52: the fibre strain is 2 mu p_c xi / (E1 t) within l = 12 mm of the ends and eps
    beyond, to 4 % of eps; the preform slides only within the slip zones."""
    eps, Et, out = shear_lag
    xi, strain, un, _steps = out[0.52]
    ell = Et * eps / (2 * 0.52 * 0.1)
    exact = np.minimum(2 * 0.52 * 0.1 * xi / Et, eps)
    assert ell == pytest.approx(12.02, abs=0.01)
    err = np.abs(strain - exact)
    assert np.max(err[(xi < ell - 1.5) | (xi > ell + 1.5)]) < 0.04 * eps, np.max(err)
    # slip: none in the middle (where the strain is eps), at the ends of the order of the lag
    mesh = un.sheet.mesh
    slip = un.flat_fields()["slip"].x.array
    theta = _theta(un.X)
    xi_n = R * np.minimum(theta - TH0, TH1 - theta)
    middle = np.abs(un.X[:, 1] - 0.5 * (Y0 + Y1)) < 5.0  # (the free corners slide a little more)
    inner = mesh.comm.allreduce(float(slip[xi_n > ell + 2.0].max(initial=0.0)), op=MPI.MAX)
    outer = mesh.comm.allreduce(float(slip[(xi_n < 1e-9) & middle].max(initial=0.0)), op=MPI.MAX)
    # the free end slides by eps l / 2 relative to the stretched diaphragm (the lag integrated)
    assert outer == pytest.approx(eps * ell / 2, rel=0.05), outer
    assert inner < 0.01 * outer, inner


def test_more_friction_tends_to_the_tied_limit(shear_lag):
    """Tenfold friction: slip zones a tenth as long, and the mean fibre-strain shortfall from the
    tied limit's eps (eps l / L for slip zones of l at both ends of L) a tenth too."""
    eps, Et, out = shear_lag
    L = R * (TH1 - TH0)
    shortfall = {mu: float(np.mean(eps - out[mu][1])) for mu in out}
    for mu, s in shortfall.items():
        ell = Et * eps / (2 * mu * 0.1)
        assert s == pytest.approx(eps * ell / L, rel=0.06), (mu, s, eps * ell / L)
    assert shortfall[0.52] / shortfall[5.2] == pytest.approx(10.0, rel=0.1)


def test_bad_parameters_are_refused():
    fmap, history = _stack(4.0, 1.0, 2)
    mesh = _preform(8.0, MPI.COMM_WORLD)
    mat = FibreMembrane()
    for key, value in (("mu", 0.0), ("pressure", -0.1), ("slip_length", float("nan")), ("penalty", 0.0)):
        with pytest.raises(ValueError, match=key):
            unforming.DirichletUnforming(mesh, _fibre(mesh, "hoop"), mat, fmap, history, **{key: value})
    with pytest.raises(ValueError, match="frames"):
        unforming.DirichletUnforming(mesh, _fibre(mesh, "hoop"), mat, fmap, [history[0][:-1], history[1]])
