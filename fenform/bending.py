"""Orthotropic bending of the sheet: a nonlinear Kirchhoff-Love energy on the
displacement alone (P2 Lagrange, no rotation unknowns), with a C0
interior-penalty (C0-IP) treatment of the slope jumps across facets.

Kinematics (docs/design.md section 3.2). x = X + u is the deformed mid-surface,
f_a = F e_a its tangents along the reference tangent frame (``sheet.F``) and
n = f1 x f2 / |f1 x f2| the deformed unit normal. In every cell the
(covariant, reference-frame) curvature tensor is

    b_ab(x) = n . d_a d_b x                         (2x2, symmetric)

(Kiendl et al. 2009). A C0 field also bends *across* facets: there d_nu x
jumps, and the distributional part of n . d_nu d_nu x is the slope jump

    theta(x) = -{n} . (F+ nu+ + F- nu-)      {n} = (n+ + n-)/2

(nu+-: the outward in-surface facet normals of the two cells; F nu the
deformed outward slope). theta = 1/2 (l+ + l-) sin(phi), with phi the kink
angle between the two cells and l+- the stretch of the conormals normal to the
facet: the kink angle weighted by the stretch, the measure consistent with b
(and cheaper to differentiate than an angle); rigid motions leave
it unchanged, it is symmetric in the +/- labels, positive when the kink bends
the same way as b > 0, and reduces to -(d_nu+ w+ + d_nu- w-) for a plate.
The curvature *change* is measured with the same operators on the reference:

    K = b(x) - b(X)  in the cells,      theta(x) - theta(X)  on facets.

On a flat reference b(X) = theta(X) = 0. On a curved (surface, gdim 3)
reference of quadratic geometry b(X) is the second fundamental form of the
curved cells (from the P2 interpolant of the coordinates) and theta(X) the
O(h^2) residual kinks. On an affine (faceted) reference b(X) = 0 and all the
reference curvature sits in the kinks theta(X): rest states and rigid motions
still cost exactly nothing, and equilibria converge (the cells curve and keep
the reference kinks), but an *imposed* state without kinks (e.g. the
interpolant of an exactly flat sheet) is charged the penalty on the removed
kinks, ~beta times the continuum energy. Prefer P2 geometry for curved parts.

Energy (Engel et al. 2002, symmetric C0-IP written as an energy, so that the
residual and the tangent follow from ufl.derivative):

    Pi_b = sum_T int_T W(K) dA
         + sum_F int_F ( {M_nn} theta + beta/(2 h_F) {D_nn} theta^2 ) dS
         + sum_{F clamped} int_F ( M_nn theta_c + beta/(2 h_F) D_nn theta_c^2 ) ds

    W(K) = 1/2 (D11 K11^2 + 2 D12 K11 K22 + D22 K22^2 + 4 D66 K12^2),
    K11 = a0.K.a0, K22 = b0.K.b0, K12 = a0.K.b0      (fibre frame),
    M = dW/dK,  M_nn = nu.M.nu,
    D_nn = D11 c^4 + 2 (D12 + 2 D66) c^2 s^2 + D22 s^4,  (c, s) = (a0.nu, b0.nu),

theta here the change theta(x) - theta(X), {.} the mean over the two cells,
h_F = 2|T|/|F| the height of a cell over the facet (the smaller of the two;
right for stretched cells), beta = 12 by default. D_nn is the exact constant
in |M_nn|^2 <= D_nn K:D:K that the penalty must dominate, which keeps the
penalty in scale for strongly orthotropic D (D11/D22 ~ 7 here, D66 ~ 0).
theta_c = -n_c . F nu is the kink between a clamped boundary cell and the clamp
(normal n_c: the reference N0, or a prescribed one): clamping is imposed
weakly (Nitsche) by the same two terms as the interior. Free and simply
supported edges need no term. The consistency term {M_nn} theta is the work
of the moment on the distributional curvature theta delta_F; without it the
scheme is not consistent (Engel et al. 2002; Brenner & Sung 2005).

Quadrature is set explicitly: degree 2 in the cells (the P2 curvature of an
affine cell is constant) and 2 on the facets (two Gauss points).

References
----------
- G. Engel, K. Garikipati, T.J.R. Hughes, M.G. Larson, L. Mazzei, R.L. Taylor,
  Continuous/discontinuous finite element approximations of fourth-order
  elliptic problems in structural and continuum mechanics with applications
  to thin beams and plates, and strain gradient elasticity,
  Comput. Methods Appl. Mech. Engrg. 191 (2002) 3669-3750.
- S.C. Brenner, L.-Y. Sung, C0 interior penalty methods for fourth order
  elliptic boundary value problems on polygonal domains, J. Sci. Comput. 22
  (2005) 83-118.
- J. Kiendl, K.-U. Bletzinger, J. Linhard, R. Wuechner, Isogeometric shell
  analysis with Kirchhoff-Love elements, Comput. Methods Appl. Mech. Engrg.
  198 (2009) 3902-3914 (nonlinear KL curvature b_ab = n . x,ab, K = b - B).
- A. Bonito, R.H. Nochetto, D. Ntogkas, DG approach to large bending plate
  deformations with isometry constraint, Math. Models Methods Appl. Sci. 31
  (2021) 133-175 (penalised jumps of the deformation gradient).

Units: mm, N, MPa; D in N.mm (per unit width), energies in N.mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import ufl
import ufl.classes
from petsc4py import PETSc

from . import compat

#: Default interior-penalty parameter beta (h_F the cell height over the facet,
#: D_nn the normal bending stiffness). Measured: the linearised energy is
#: indefinite for beta <= 2 and positive from beta ~ 3 on structured and
#: unstructured P2 meshes, free or clamped, fibres at any angle, D66 = 0 (a
#: cell shares its constant moment with three facets); 12 is a factor 4 above
#: that, and moves the cantilever deflection by 3e-4 relative to beta = 4.
DEFAULT_PENALTY = 12.0

_PLY_T3_12 = 0.25**3 / 12.0  # t^3/12 of the 0.25 mm ply (mm^3)


def _finite(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _constant(mesh, value: float):
    return dolfinx.fem.Constant(mesh, PETSc.ScalarType(value))


def _geometry_degree(mesh) -> int:
    cmap = mesh.geometry.cmap
    deg = getattr(cmap, "degree", None)
    if deg is None:  # pragma: no cover - older/newer bindings
        el = mesh.ufl_domain().ufl_coordinate_element()
        deg = el.degree() if callable(el.degree) else el.degree
    return int(deg)


# --------------------------------------------------------------------------------------
# Geometry of the deformed and the reference sheet
# --------------------------------------------------------------------------------------


class _SheetGeometry:
    """UFL building blocks for curvature and kinks of one sheet (cached per sheet)."""

    def __init__(self, sheet):
        if sheet.degree != 2:
            raise ValueError(f"the bending energy needs a P2 displacement (Sheet(degree=2)), got degree {sheet.degree}")
        self.sheet = sheet
        mesh = sheet.mesh
        self.flat = sheet.flat
        self.affine = _geometry_degree(mesh) == 1
        if not self.flat:
            compat.enable_manifold_hessians()  # FFCx 0.5: d2/dxi2 on a surface mesh
        if not self.affine and sheet.degree < _geometry_degree(mesh):
            raise ValueError("the displacement degree must be at least the geometry degree")
        self.nu = ufl.FacetNormal(mesh)  # outward, in the tangent plane of the cell
        self.facet_tags = {}  # clamped facet index arrays -> MeshTags
        # The reference position as a P2 field, for the curvature b(X) of curved
        # cells of a surface mesh (a plane has none, an affine cell neither).
        self.Xh = None
        if not self.flat and not self.affine:
            self.Xh = dolfinx.fem.Function(sheet.V, name="X")
            self.Xh.interpolate(lambda x: x[:3])
        detJ = ufl.JacobianDeterminant(mesh)
        FJ = ufl.classes.FacetJacobian(mesh)
        fj = ufl.as_vector([FJ[i, 0] for i in range(mesh.geometry.dim)])
        #: height of the cell over the facet, 2|T|/|F| (pointwise for curved cells)
        self.height = abs(detJ) / ufl.sqrt(ufl.dot(fj, fj))

    # -- reference tangent vectors -----------------------------------------------------
    def frame_components(self, v):
        """Components of a reference tangent vector in the cell's tangent frame (2-vector)."""
        if self.flat:
            return v
        return ufl.dot(ufl.transpose(self.sheet.P), v)

    def push(self, v, u):
        """Deformed image of a reference tangent vector v (3-vector)."""
        if self.flat:
            return self.sheet.F(u) * v
        return (ufl.Identity(3) + ufl.grad(u)) * v

    # -- curvature in a cell -------------------------------------------------------------
    def _hessian(self, u):
        """Second derivatives d_a d_b x along the frame: a (3, 2, 2) tensor, or None (zero)."""
        i, j, k, a, b = ufl.indices(5)
        parts = []
        if u is not None:
            parts.append(ufl.grad(ufl.grad(u)))
        if self.Xh is not None:
            parts.append(ufl.grad(ufl.grad(self.Xh)))
        if not parts:
            return None
        H = sum(parts[1:], parts[0])
        if self.flat:
            return H
        P = self.sheet.P
        return ufl.as_tensor(H[i, j, k] * P[j, a] * P[k, b], (i, a, b))

    def curvature(self, u):
        """b_ab = n . d_a d_b x in the reference frame (u=None: the reference X)."""
        a, b, i = ufl.indices(3)
        H = self._hessian(u)
        if H is None:
            return ufl.as_matrix([[0.0, 0.0], [0.0, 0.0]])
        n = self.sheet.N0 if u is None else self.sheet.normal(u)
        return ufl.as_tensor(n[i] * H[i, a, b], (a, b))

    def curvature_change(self, u):
        """K = b(x) - b(X) (2x2, reference frame)."""
        K = self.curvature(u)
        if self.Xh is None:
            return K  # flat cells: b(X) = 0
        return K - self.curvature(None)

    # -- kinks on facets ----------------------------------------------------------------
    def _slope_jump(self, u):
        """theta(x) = -{n} . (F+ nu+ + F- nu-) on interior facets (u=None: the reference)."""
        if u is None:  # surface meshes only: the reference conormals are nu itself
            n, Fnu = self.sheet.N0, self.nu
        else:
            n, Fnu = self.sheet.normal(u), self.push(self.nu, u)
        return -0.5 * ufl.dot(n("+") + n("-"), Fnu("+") + Fnu("-"))

    def interior_kink(self, u):
        """theta = theta(x) - theta(X) on interior facets (UFL, restricted)."""
        theta = self._slope_jump(u)
        if self.flat:
            return theta  # theta(X) = 0
        return theta - self._slope_jump(None)

    def boundary_kink(self, u, clamp_normal=None):
        """theta_c = -n_c . (F nu): kink between a boundary cell and the clamp
        (normal n_c; default the reference normal N0, for which theta_c(X) = 0)."""
        nc = self.sheet.N0 if clamp_normal is None else clamp_normal
        return -ufl.dot(nc, self.push(self.nu, u))


_GEOMETRY_CACHE_ATTR = "_bending_geometry"


def _geometry(sheet) -> _SheetGeometry:
    geo = getattr(sheet, _GEOMETRY_CACHE_ATTR, None)
    if geo is None:
        geo = _SheetGeometry(sheet)
        setattr(sheet, _GEOMETRY_CACHE_ATTR, geo)
    return geo


def curvature_change(sheet, u=None):
    """K = b(x) - b(X): the change of curvature in a cell, 2x2 in the reference frame (UFL)."""
    return _geometry(sheet).curvature_change(sheet.u if u is None else u)


def facet_kink(sheet, u=None):
    """theta(x) - theta(X): the change of the slope jump across interior facets (UFL on dS)."""
    return _geometry(sheet).interior_kink(sheet.u if u is None else u)


def _measures(sheet, quadrature_degree, facet_quadrature_degree):
    mesh = sheet.mesh
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": int(quadrature_degree)})
    dS = ufl.dS(domain=mesh, metadata={"quadrature_degree": int(facet_quadrature_degree)})
    return dx, dS


def _boundary_measure(sheet, facets, degree):
    """ds over the clamped facets: a ufl Measure, (MeshTags, marker(s)) or local facet indices.

    Index arrays become a MeshTags object cached on the sheet, so that the
    bending energy and ``curvature_integral`` of the same facets can share one
    form (UFL allows one subdomain_data per integral type in a form).
    """
    mesh = sheet.mesh
    md = {"quadrature_degree": int(degree)}
    if isinstance(facets, ufl.Measure):
        return facets if facets.metadata() else facets.reconstruct(metadata=md)
    if isinstance(facets, tuple) and len(facets) == 2 and hasattr(facets[0], "values"):
        tags, markers = facets
        markers = (int(markers),) if np.ndim(markers) == 0 else tuple(int(m) for m in markers)
        return ufl.ds(domain=mesh, subdomain_data=tags, metadata=md)(markers)
    idx = np.unique(np.asarray(facets, dtype=np.int32))
    cache = _geometry(sheet).facet_tags
    key = idx.tobytes()
    if key not in cache:
        cache[key] = dolfinx.mesh.meshtags(mesh, mesh.topology.dim - 1, idx, np.ones(len(idx), dtype=np.int32))
    return ufl.ds(domain=mesh, subdomain_data=cache[key], metadata=md)(1)


def curvature_integral(sheet, direction=None, clamped_facets=None, u=None, quadrature_degree: int = 2,
                       facet_quadrature_degree: int = 2):
    """Integral over the sheet of the curvature change along a reference ``direction`` (UFL form).

        I = int_T (b_dd(x)/|F d| - b_dd(X)) dA + int_F theta (d.nu)^2 dS [+ int_clamp theta_c (d.nu)^2 ds]

    d: a unit 2-vector in the tangent frame (default: the fibre a0). The
    facet terms are the distributional (kink) part of K_dd; ``clamped_facets``
    (as in ``OrthotropicBending.energy_form``) adds the kinks against the
    clamp. For a flat strip clamped at one end and bent in a plane about the
    in-plane axis normal to d, b_dd/|F d| is the rotation of the fibre per unit
    reference length, so I is the width integral of the rotation of the free
    end relative to the clamp: -M * I is the potential of an end moment M per
    unit width, with no atan2 branch cut at 2 pi. (The facet kink theta is
    l sin(phi), the kink angle up to the stretch and O(phi^3); kinks vanish
    with refinement.)
    """
    geo = _geometry(sheet)
    u = sheet.u if u is None else u
    d = sheet.a0 if direction is None else ufl.as_vector([direction[0], direction[1]])
    dx, dS = _measures(sheet, quadrature_degree, facet_quadrature_degree)
    b = geo.curvature(u)
    stretch = ufl.sqrt(ufl.dot(d, sheet.C(u) * d))
    cell = ufl.dot(d, b * d) / stretch
    if geo.Xh is not None:
        cell -= ufl.dot(d, geo.curvature(None) * d)
    dn = ufl.dot(d, geo.frame_components(geo.nu))
    I = cell * dx + geo.interior_kink(u) * 0.5 * (dn("+") ** 2 + dn("-") ** 2) * dS
    if clamped_facets is not None:
        ds = _boundary_measure(sheet, clamped_facets, facet_quadrature_degree)
        I += geo.boundary_kink(u) * dn**2 * ds
    return I


@dataclass
class OrthotropicBending:
    """Orthotropic Kirchhoff-Love bending energy of the sheet, in the fibre frame.

        W_b = 1/2 (D11 K11^2 + 2 D12 K11 K22 + D22 K22^2 + 4 D66 K12^2)

    per unit reference area, K the curvature change (see the module docstring
    for the kinematics and the C0 interior-penalty terms on facets).
    D11, D22, D12, D66 in N.mm (per unit width). Defaults: Sun et al. (2021),
    Table 1, "shell" row (E1 = 33, E2 = 5 MPa, G12 ~ 0, t = 0.25 mm) through
    ``from_plies``: D11 = 0.04297, D22 = 0.00651, D12 = 0 (nu12 = 0),
    D66 = G12 t^3/12 with G12 = 1e-3 E2.

    penalty: the interior-penalty factor beta (default 12);
    quadrature_degree / facet_quadrature_degree: of the cell and facet
    integrals (2 and 2: exact for the constant P2 curvature of an affine cell).
    """

    D11: float = 33.0 * _PLY_T3_12
    D22: float = 5.0 * _PLY_T3_12
    D12: float = 0.0
    D66: float = 1e-3 * 5.0 * _PLY_T3_12
    penalty: float = DEFAULT_PENALTY
    quadrature_degree: int = 2
    facet_quadrature_degree: int = 2

    def __post_init__(self):
        for name in ("D11", "D22", "D12", "D66", "penalty"):
            setattr(self, name, _finite(name, getattr(self, name)))
        for name in ("D11", "D22"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not self.D66 >= 0:
            raise ValueError(f"D66 must be non-negative, got {self.D66!r}")
        if not self.D12**2 < self.D11 * self.D22:
            raise ValueError(f"D12 must satisfy D12^2 < D11 D22 (positive definite), got D12 = {self.D12!r} "
                             f"with D11 D22 = {self.D11 * self.D22!r}")
        if not self.penalty > 0:
            raise ValueError(f"penalty must be positive, got {self.penalty!r}")
        for name in ("quadrature_degree", "facet_quadrature_degree"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")

    @classmethod
    def from_plies(cls, E1: float = 33.0, E2: float = 5.0, G12: float | None = None, nu12: float = 0.0,
                   thickness: float = 0.25, **kwargs) -> "OrthotropicBending":
        """D = Q t^3 / 12 with the plane-stress Q of ``materials.FibreMembrane``:

        Q11 = E1/(1 - n12 n21), Q22 = E2/(1 - n12 n21), Q12 = n12 E2/(1 - n12 n21),
        Q66 = G12, n21 = n12 E2/E1. ``G12=None`` means 1e-3 E2 (the paper's G12 ~ 0).
        ``kwargs`` go to the constructor (penalty, quadrature degrees).
        """
        for name, v in (("E1", E1), ("E2", E2), ("thickness", thickness)):
            if not _finite(name, v) > 0:
                raise ValueError(f"{name} must be positive, got {v!r}")
        G12 = 1e-3 * E2 if G12 is None else G12
        if not _finite("G12", G12) >= 0:
            raise ValueError(f"G12 must be non-negative, got {G12!r}")
        if not (_finite("nu12", nu12) ** 2 * E2 / E1 < 1.0):
            raise ValueError(f"nu12 must satisfy nu12^2 E2/E1 < 1 (positive definite), got {nu12!r}")
        nu21 = nu12 * E2 / E1
        d = 1.0 - nu12 * nu21
        f = thickness**3 / 12.0
        return cls(D11=E1 / d * f, D22=E2 / d * f, D12=nu12 * E2 / d * f, D66=G12 * f, **kwargs)

    def stiffness(self) -> tuple[float, float, float, float]:
        """(D11, D12, D22, D66) in N.mm."""
        return self.D11, self.D12, self.D22, self.D66

    # -- UFL ---------------------------------------------------------------------------
    @staticmethod
    def _in_fibre_frame(K, a0, b0):
        return ufl.dot(a0, K * a0), ufl.dot(b0, K * b0), ufl.dot(a0, K * b0)

    def energy_of_K(self, K, a0, b0, D=None):
        """W_b(K) per reference area for a 2x2 K in the frame of a0, b0 (UFL)."""
        D11, D12, D22, D66 = self.stiffness() if D is None else D
        K11, K22, K12 = self._in_fibre_frame(K, a0, b0)
        return 0.5 * (D11 * K11**2 + 2 * D12 * K11 * K22 + D22 * K22**2 + 4 * D66 * K12**2)

    def normal_moment(self, K, a0, b0, nu, D=None):
        """M_nn = nu . (dW/dK) . nu for a frame 2-vector nu."""
        D11, D12, D22, D66 = self.stiffness() if D is None else D
        K11, K22, K12 = self._in_fibre_frame(K, a0, b0)
        c, s = ufl.dot(a0, nu), ufl.dot(b0, nu)
        M11 = D11 * K11 + D12 * K22
        M22 = D12 * K11 + D22 * K22
        M12 = 2 * D66 * K12
        return M11 * c**2 + 2 * M12 * c * s + M22 * s**2

    def normal_stiffness(self, a0, b0, nu, D=None):
        """D_nn = (nu nu) : D : (nu nu), the bound |M_nn|^2 <= D_nn K:D:K."""
        D11, D12, D22, D66 = self.stiffness() if D is None else D
        c, s = ufl.dot(a0, nu), ufl.dot(b0, nu)
        return D11 * c**4 + 2 * (D12 + 2 * D66) * c**2 * s**2 + D22 * s**4

    def constants(self, mesh):
        """(D11, D12, D22, D66) as dolfinx Constants (a parameter study does not recompile)."""
        return tuple(_constant(mesh, v) for v in self.stiffness())

    def cell_energy_density(self, sheet, u=None, D=None):
        """The cell part W_b(K) only (UFL), without the facet terms: *not* the
        bending energy of a C0 field (use ``energy_form``); for post-processing."""
        u = sheet.u if u is None else u
        D = self.constants(sheet.mesh) if D is None else D
        return self.energy_of_K(curvature_change(sheet, u), sheet.a0, sheet.b0, D)

    def energy_form(self, sheet, clamped_facets=None, clamp_normal=None, u=None, region=None, fibre=None):
        """The bending energy Pi_b of the sheet as a UFL form (cells + facets + clamps).

        Parameters
        ----------
        sheet: a ``kinematics.Sheet`` with a P2 displacement.
        clamped_facets: boundary facets where the slope is clamped (weakly, by
            the same consistency + penalty terms as the interior facets): a ufl
            ds Measure, a (MeshTags, marker or markers) pair, or an array of
            local facet indices. The displacement there is *not* fixed: add a
            Dirichlet condition for it. ``None``: no clamped edge (free edges
            and simply supported edges need no term).
        clamp_normal: the normal the clamped cells must keep (UFL 3-vector, e.g.
            a rotated N0 for a moving clamp). Default: the reference normal N0.
        u: the displacement (default ``sheet.u``).
        region: a cell indicator (DG0, 1 in the bending layer, 0 elsewhere) where only part of
            the sheet bends, e.g. a preform on a diaphragm. The cells carry r D, an interior
            facet r+ r- D: a facet on the layer's boundary is its free edge and has no term.
            Clamped facets must lie in the layer. ``None``: the whole sheet bends.
        fibre: the reference fibre a0 (a unit 2-vector of the tangent frame, UFL) in place of
            ``sheet.a0``: one ply of a stack whose plies bend about their own mid-surfaces; or a
            list of them, the plies' energies summed (their moments and stiffnesses summed in
            the facet terms, the geometry computed once).

        Add it to the membrane energy: ``Pi = W_m * sheet.dx + Pi_b - loads``.

        Other ``ds`` integrals of the same form must use the same MeshTags
        (UFL allows one subdomain_data per integral type): pass those tags.
        On a faceted (affine) curved reference see the module docstring.
        """
        geo = _geometry(sheet)
        u = sheet.u if u is None else u
        D = self.constants(sheet.mesh)
        beta = _constant(sheet.mesh, self.penalty)
        dx, dS = _measures(sheet, self.quadrature_degree, self.facet_quadrature_degree)
        fibres = [sheet.a0] if fibre is None else list(fibre) if isinstance(fibre, (list, tuple)) else [fibre]
        frames = [(a0, ufl.as_vector([-a0[1], a0[0]])) for a0 in fibres]
        K = geo.curvature_change(u)
        nu2 = geo.frame_components(geo.nu)
        Mnn = sum(self.normal_moment(K, a0, b0, nu2, D) for a0, b0 in frames)
        Dnn = sum(self.normal_stiffness(a0, b0, nu2, D) for a0, b0 in frames)
        h = geo.height

        cell, facet = (1.0, 1.0) if region is None else (region, region("+") * region("-"))
        Pi = cell * sum(self.energy_of_K(K, a0, b0, D) for a0, b0 in frames) * dx
        theta = geo.interior_kink(u)
        hF = ufl.min_value(h("+"), h("-"))
        Pi += facet * (0.5 * (Mnn("+") + Mnn("-")) * theta
                       + 0.5 * beta / hF * 0.5 * (Dnn("+") + Dnn("-")) * theta**2) * dS
        if clamped_facets is not None:
            ds = _boundary_measure(sheet, clamped_facets, self.facet_quadrature_degree)
            theta_c = geo.boundary_kink(u, clamp_normal)
            Pi += (Mnn * theta_c + 0.5 * beta / h * Dnn * theta_c**2) * ds
        return Pi
