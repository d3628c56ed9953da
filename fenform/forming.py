"""Double-diaphragm forming as reusable stages: the stack, its contacts, the problem, the drivers,
the recorder of converged steps, and the formed state's figures, exports and pictures.

A scene composes them (``scenes/twisted_plate_forming.py``); so can a user or another scene (the
un-forming and the steered forming build the same stack). Every stage takes the forming scene's
checked parameter dictionary ``v`` (names, units and defaults: ``fenform list``). The model is
docs/design.md, section 7. A mould has ``chamber_bounds`` (xmin, xmax, ymin, ymax, mm),
``chamber_shape`` (``rectangle``: those bounds; ``disc``: the disc inscribed in them) and
``height(x, y)`` (mm); the twisted plate (``TwistedPlate``) and a meshed mould (``MeshedMould``)
have more, which the tool and the formed figures use.

* the **stack** (``build_stack``): one sheet on a flat mesh of the chamber, both Ogden
  diaphragms everywhere (2 x ``diaphragm_thickness``), the fibre membrane of the preform on a
  conforming region (``preform_margin`` beyond the part's outline), bending on it with a P2
  stack; with ``interface = coulomb`` the preform's slip w as a second field (``LayeredSheet``).
* the **contacts** (``build_contacts``): the tool grown by the lower diaphragm and half the
  preform (``Offset``), the lower chamber's walls, the stack's self-contact; P1: one
  node-wise term (``NodalContacts``).
* the **problem** (``build_problem``): the residual R(u; v) = dPi - (follower pressure -p N)
  + contact (+ the coulomb tie and friction), the clamped rim, the stack's checks.
* the **drivers** (``build_drivers``): ``QuasiStatic`` (pressure control and the final
  equilibria), ``VolumeControl`` (driver quasi-static), ``Dynamic`` (generalized-alpha);
  ``run_dynamic`` and ``run_quasi_static`` drive them to the forming pressure.
* the **recorder** (``FormingRecorder``): every converged step into ``summary.json``, the
  diaphragm history, the XDMF fields; it keeps the last converged state for a failed run.
* the **formed state** (``formed_figures``, ``export_formed``, ``formed_pictures``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat, meshing, plot, post
from .bending import OrthotropicBending
from .contact import CoulombFriction, NodalContacts, PenaltyContact, PenetrationLimit, SelfContact, all_checks
from .continuation import VolumeControl
from .dynamics import Dynamic
from .io import BinaryHistory, on_rank0
from .kinematics import LayeredSheet, Sheet, vertex_dx
from .materials import FibreMembrane, Ogden
from .mould import PART, PLATFORM, TwistedPlate
from .solvers import PseudoTransient, QuasiStatic, SolverError
from .stepping import Stepping
from .tools import Cylinder, GraphTool, Offset, Plane

log = logging.getLogger("fenform")

#: the Newton solves' linear solver: MUMPS
LU = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
#: the analytic tool's gap is the true distance within this distance (mm) of the offset surface,
#: the projected gap beyond (``GraphTool(distance_within=...)``): the penalty, smoothed over
#: 0.02 mm, acts below 0.6 mm; the gap jumps by O(kappa w^2) at w, where no force acts, and a
#: larger distance runs the closest-point Newton for every node hovering within it
EXACT_DISTANCE_WITHIN = 1.5
#: the largest factor by which the final equilibria of ``run_dynamic`` narrow the smoothing
NARROWING = 4.0


# ------------------------------------------------------------------------------ geometry
def preform_outline(mould, margin: float) -> np.ndarray:
    """The default flat preform's outline (closed, counter-clockwise, (n, 2), mm) on ``mould``: its
    ``preform_outline(margin)`` (``TwistedPlate``: the part continued ``margin`` beyond its edges;
    ``MeshedMould``: the part's convex hull grown by ``margin``)."""
    return mould.preform_outline(margin)


def fibre_angle_deg(mould, x, a):
    """Formed fibre angle (deg) against the mould's reference direction, in the tangent plane.

    x: (n, 3) points on (near) the part, a: (n, 3) fibre directions. The reference tangent t
    and the normal n are those of the mould's surface below x (``mould.surface_frame``: the
    twisted plate's span tangent dx/deta; a ``MeshedMould``'s reference direction); the angle
    is atan2((t x a) . n, t . a), positive anticlockwise about the upward normal (on the twisted
    plate towards -s, the chordwise direction s pointing the other way). The as-designed
    surrogate is 0 everywhere.
    """
    _, nrm, t = mould.surface_frame(x)
    a = a - np.sum(a * nrm, axis=1, keepdims=True) * nrm
    return np.degrees(np.arctan2(np.sum(np.cross(t, a) * nrm, axis=1), np.sum(t * a, axis=1)))


@dataclass
class FlatPreform:
    """A flat preform to form (``build_stack``): its ``outline`` (n, 2, mm, closed and not
    repeated, in the chamber's coordinates, counter-clockwise or not) and its fibres: along the
    span (UD, ``trajectory`` None) or the tangent of a CTS ``trajectory`` (k, 2; y -> x(y), monotone
    in y) at the point's y (``unforming.trajectory_tangent``: tows translated across the chord).
    With ``courses`` (a list of such trajectories, one per CTS course across the chord) a point's
    fibre is that of the course nearest to it (``unforming.cts_tangent``), and ``trajectory`` is
    the middle course's. ``source``: where it came from (a folder), for messages and the summary."""

    outline: np.ndarray
    trajectory: np.ndarray | None = None
    source: str = ""
    #: the design it was made for (``design_h``, ``strip_width``, mm), when known
    design: dict | None = None
    courses: list | None = None

    def fibre_angle(self, x, y) -> np.ndarray:
        """The fibre angle from the x axis (radians) at the flat points (x, y)."""
        if self.trajectory is None:
            return np.full(np.shape(x), math.pi / 2)
        from .unforming import cts_tangent

        t = cts_tangent(self.courses or [self.trajectory], np.column_stack(np.broadcast_arrays(
            np.asarray(x, dtype=float), np.asarray(y, dtype=float))))
        return np.arctan2(t[:, 1], t[:, 0])

    @classmethod
    def from_unforming(cls, folder) -> "FlatPreform":
        """The CTS preform of a ``twisted-plate-unforming`` run: its ``outline.csv`` (the flat
        preform's outline), ``fibre_path.csv`` (the flat trajectory: the mid-chord line, or with
        courses the middle course's) and ``course_paths.csv`` (every course's, when there is one:
        ``unforming.read_courses``). Raises ValueError
        naming the folder or file that is missing or malformed."""
        folder = Path(folder)
        arrays = {}
        for name in ("outline.csv", "fibre_path.csv"):
            path = folder / name
            if not path.exists():
                raise ValueError(f"'{folder}' holds no un-forming run's {name}")
            try:
                a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
            except ValueError as err:
                raise ValueError(f"'{path}' is not a CSV table of x_mm, y_mm ({err})") from err
            if a.ndim != 2 or a.shape[1] != 2 or len(a) < 3 or not np.all(np.isfinite(a)):
                raise ValueError(f"'{path}' must hold three or more finite (x_mm, y_mm) rows, got {a.shape}")
            arrays[name] = a
        outline = arrays["outline.csv"]
        if np.allclose(outline[0], outline[-1]):
            outline = outline[:-1]
        line = arrays["fibre_path.csv"]
        if np.any(np.diff(line[:, 1]) <= 0):
            raise ValueError(f"'{folder / 'fibre_path.csv'}': the trajectory must run monotonically along y")
        design = None
        summary = folder / "summary.json"
        if summary.exists():
            import json

            p = json.loads(summary.read_text()).get("parameters", {})
            if "design_h" in p and "strip_width" in p:
                design = {"design_h": float(p["design_h"]), "strip_width": float(p["strip_width"])}
        from .unforming import read_courses

        return cls(outline=outline, trajectory=line, source=str(folder), design=design, courses=read_courses(folder))


def tangent_angle_deg(a, b, normals) -> np.ndarray:
    """The angle (deg, in [0, 90]) between the fibre directions a and b (n, 3) in the tangent plane
    of the unit ``normals`` (n, 3): both projected onto it, the angle between the lines (a fibre
    has no sign)."""
    n = np.asarray(normals, dtype=float)
    pa = np.asarray(a, dtype=float) - np.sum(a * n, axis=1, keepdims=True) * n
    pb = np.asarray(b, dtype=float) - np.sum(b * n, axis=1, keepdims=True) * n
    return post.line_angle_deg(pa, pb)


def top_view_angle_deg(a, b) -> np.ndarray:
    """The angle (deg, in [0, 90]) between the top views (x, y projections) of the fibre
    directions a and b (n, 3): Sun et al.'s measure (photographs from above). On a plane tilted
    by alpha, fibres theta apart in the plane (one along the tilt axis) appear theta_p apart,
    tan theta_p = tan theta cos alpha."""
    return post.line_angle_deg(np.asarray(a, dtype=float)[:, :2], np.asarray(b, dtype=float)[:, :2])


def fibre_deviation(plate: TwistedPlate, points, triangles, fibres, design) -> dict:
    """The formed fibres' deviation from the design over the part (numpy, one rank).

    points, triangles, fibres: the formed preform (its cells' fibres, (m, 3)); ``design``: the
    designed fibre field, a function of points on the part (m, 3) -> fibres (m, 3), e.g.
    ``fibres.DesignedPreform.fibre_field`` or ``fibres.cell_field``. Each formed cell over the part (its
    midpoint's x, y on the part) is compared with the design at the part's point there: the
    angle between the fibres in the part's tangent plane (``tangent_angle_deg``) and between
    their top views (``top_view_angle_deg``). Area-weighted statistics (formed cell areas):
    mean, median, 95th percentile, max, the area fractions below 2 and 5 deg; the part area
    covered; ``cdf``: the tangent-plane angle's weighted quantiles at area fractions 0, 0.01, ..
    1 (its distribution function, inverted)."""
    P, T, a = np.asarray(points, dtype=float), np.asarray(triangles), np.asarray(fibres, dtype=float)
    c = P[T].mean(axis=1)
    area = post.triangle_areas(P, T)
    _, label = plate.evaluate(c[:, 0], c[:, 1])
    on = label == PART
    eta, s, _ = plate.inverse(c[on, 0], c[on, 1])
    X, n = plate.point(eta, s), plate.normal(eta, s)
    a_d = np.asarray(design(X), dtype=float)
    w = area[on]
    out = {"cells": int(on.sum()), "area_mm2": float(w.sum())}
    tangent = tangent_angle_deg(a[on], a_d, n)
    for key, ang in (("tangent_deg", tangent), ("top_view_deg", top_view_angle_deg(a[on], a_d))):
        out[key] = post.weighted_stats(ang, w, below=(2.0, 5.0))
    percent = np.arange(101.0)
    out["cdf"] = {"area_fraction": (percent / 100).tolist(),
                  "tangent_deg": np.atleast_1d(post.weighted_percentile(tangent, w, percent)).tolist()}
    cells = np.full(len(T), np.nan)
    cells[on] = tangent
    out["_cells"] = cells  # (per formed cell, NaN off the part: for a picture, not for the summary)
    return out


# ------------------------------------------------------------------------------ the stack
@dataclass
class Stack:
    """The diaphragm-preform stack on its chamber mesh (``build_stack``).

    sheet: the stack's ``Sheet`` (mid-surface = the preform's); layered: its ``LayeredSheet``
    with the coulomb interface, else None; u_preform: the preform's displacement u + w (coulomb)
    or None (tied: the sheet's); in_preform: the preform's DG0 indicator; preform_cells: the
    owned cells of the preform; energy: the stack's membrane (+ bending) energy form (N mm);
    bending: the bending form or None; z_rim: the clamped rim's height (mm); top: the mould's
    highest point (mm); offset: the tool's growth below the mid-surface (mm)."""

    plate: TwistedPlate
    md: object
    sheet: Sheet
    layered: LayeredSheet | None
    u_preform: object
    in_preform: dolfinx.fem.Function
    preform_cells: np.ndarray
    energy: object
    bending: object
    z_rim: float
    top: float
    offset: float

    @property
    def mesh(self):
        return self.md.mesh

    @property
    def coulomb(self) -> bool:
        return self.layered is not None

    @property
    def unknown(self) -> dolfinx.fem.Function:
        """The Newton unknown: the sheet's displacement, or U = (u, w) with the coulomb interface."""
        return self.layered.u if self.coulomb else self.sheet.u


def build_stack(plate: TwistedPlate, v: dict, comm, preform: FlatPreform | None = None) -> Stack:
    """The chamber mesh (``meshing.chamber_sheet``: size h over the preform, gmsh on rank 0), the
    rim height (``rim_clearance`` above the mould's highest point), the tied stack's energy
    (Ogden diaphragms of twice the thickness, the fibre membrane on the preform, its bending)
    and, with ``interface = coulomb``, the preform's slip field. The preform: ``preform`` (its
    outline and fibres), or the UD surrogate (fibres along the span, the part's outline plus
    ``preform_margin``)."""
    h = v["h"]
    t_d, t_p = v["diaphragm_thickness"], v["preform_thickness"]
    outline = preform_outline(plate, v["preform_margin"]) if preform is None else preform.outline
    md = meshing.chamber_sheet(plate.chamber_bounds, outline, h, comm, shape=plate.chamber_shape)
    xs, ys = np.meshgrid(np.linspace(*plate.chamber_bounds[:2], 401), np.linspace(*plate.chamber_bounds[2:], 401))
    top = float(plate.height(xs, ys).max())
    mesh = md.mesh
    preform_tag = md.names["inset"]
    # UD at fibre_angle from x (the twisted plate's span: y), or the steered preform's angle per cell;
    # bending's curvature needs a
    # P2 displacement
    fibre = math.radians(v.get("fibre_angle", 90.0))
    if preform is not None and preform.trajectory is not None:
        fibre = dolfinx.fem.Function(compat.function_space(mesh, "DG", 0), name="fibre_angle0")
        c = mesh.geometry.x[compat.geometry_dofmap(mesh)[:, :3]].mean(axis=1)
        fibre.x.array[compat.dofmap_array(fibre.function_space)[:, 0]] = preform.fibre_angle(c[:, 0], c[:, 1])
    sheet = Sheet(mesh, degree=v["degree"], fibre=fibre)
    # the preform's region as a cell indicator (one measure for every term: dolfinx 0.9 wants
    # all cell integrals of a form to share their subdomain data)
    in_preform = dolfinx.fem.Function(compat.function_space(mesh, "DG", 0), name="preform")
    in_preform.x.array[md.cell_tags.indices[md.cell_tags.values == preform_tag]] = 1.0
    in_preform.x.scatter_forward()
    # both diaphragms, tied: one sheet of twice the thickness
    diaphragms = Ogden(mu=v["mu"], alpha=v["alpha"], thickness=2 * t_d, relaxed=v["wrinkling"] == "relaxed")
    membrane = FibreMembrane(E1=v["E1"], E2=v["E2"], G12=v["G12"], nu12=v["nu12"], thickness=t_p,
                             compression_factor=v["compression_factor"])
    # coulomb: the preform slips on the stack by w, one unknown U = (u, w) (``LayeredSheet``);
    # tied: the preform moves with the stack
    layered = LayeredSheet(sheet) if v["interface"] == "coulomb" else None
    u_preform = layered.layer_displacement() if layered is not None else None
    energy = (diaphragms.energy(sheet) + in_preform * membrane.energy(sheet, u=u_preform)) * sheet.dx
    bending = None
    if v["bending"]:  # on the preform's cells and its interior facets (its edge is free)
        bending = OrthotropicBending.from_plies(E1=v["bending_E1"], E2=v["bending_E2"], thickness=t_p) \
            .energy_form(sheet, region=in_preform)
        energy += bending
    ct = md.cell_tags
    n_owned = mesh.topology.index_map(2).size_local
    cells = ct.indices[ct.values == preform_tag]
    return Stack(plate=plate, md=md, sheet=sheet, layered=layered, u_preform=u_preform, in_preform=in_preform,
                 preform_cells=cells[cells < n_owned], energy=energy, bending=bending,
                 z_rim=top + v["rim_clearance"], top=top, offset=t_d + 0.5 * t_p)


# ------------------------------------------------------------------------------ contacts
@dataclass
class StackContacts:
    """The stack's contacts (``build_contacts``): ``tool`` (the penalty on the offset mould),
    ``walls`` (one per chamber wall), ``self_contact`` (or None), ``nodal`` (P1: all of them as one
    node-wise term, else None), ``terms`` (their residual terms on the problem's test function),
    ``pair_terms`` (the self-contact pairs' tangent, outside the forms' sparsity), ``limiter``
    (``PenetrationLimit`` or None)."""

    stack: Stack
    tool: PenaltyContact
    walls: list
    self_contact: SelfContact | None
    nodal: NodalContacts | None
    terms: object
    test: object
    pair_terms: object
    limiter: PenetrationLimit | None

    @property
    def all(self) -> list:
        """The tool's and the walls' contacts (the tool first)."""
        return [self.tool, *self.walls]

    def update(self, u):
        """Refresh every contact's linearisation at the current iterate (the stack's part of U)."""
        if self.stack.coulomb:  # u is U: the contacts read the stack's part
            self.stack.layered.sync()
            u = self.stack.sheet.u
        if self.nodal is not None:
            self.nodal.update(u)
            return
        for c in self.all:
            c.update(u)
        if self.self_contact is not None:
            self.self_contact.update(u)


def chamber_walls(plate: TwistedPlate) -> list:
    """The lower chamber's walls at the rim: a rectangle's four as inward-facing planes, one penalty
    per wall (not a union: a node pressed into a corner feels both, and no normal jumps); a disc's
    (``plate.chamber_shape``) as a bore, the cylinder through the rim. Without them the stack's
    corners, hanging between rim and floor, balloon out of the chamber."""
    xmin, xmax, ymin, ymax = plate.chamber_bounds
    if plate.chamber_shape == "disc":
        return [Cylinder((0.5 * (xmin + xmax), 0.5 * (ymin + ymax), 0.0), (0, 0, 1), 0.5 * (xmax - xmin),
                         inverted=True, name="wall")]
    return [Plane((xmin, 0, 0), (1, 0, 0), "wall x-"), Plane((xmax, 0, 0), (-1, 0, 0), "wall x+"),
            Plane((0, ymin, 0), (0, 1, 0), "wall y-"), Plane((0, ymax, 0), (0, -1, 0), "wall y+")]


def build_tool(mould, stack: Stack, v: dict, comm):
    """The tool the stack's mid-surface meets, grown by ``stack.offset``: a ``GraphTool`` (the true
    distance within ``EXACT_DISTANCE_WITHIN`` of the offset surface) on the mould's height table.
    A ``MeshedMould``: its fitted table. The twisted plate: with ``tool = analytic`` its height
    tabulated at ``tool_table``; with ``tool = mesh`` the fitted height of its gmsh mesh at
    ``tool_mesh_h`` (``MeshedMould.from_twisted_plate``: the path of a user's mesh)."""
    from .meshed_mould import MeshedMould

    within = stack.offset + EXACT_DISTANCE_WITHIN
    if not isinstance(mould, MeshedMould) and v.get("tool", "analytic") == "mesh":
        mould = MeshedMould.from_twisted_plate(mould, v["tool_mesh_h"], table=v["tool_table"] or 0.5, comm=comm)
    if isinstance(mould, MeshedMould):
        base = GraphTool(mould.table, name=mould.name, distance_within=within)
    else:
        base = GraphTool.from_mould(mould, name="twisted plate", distance_within=within, table=v["tool_table"],
                                    comm=comm)
    return Offset(base, stack.offset, name="tool + lower diaphragm")


def build_contacts(stack: Stack, tool, v: dict) -> StackContacts:
    """Penalty contacts with ``tool`` and the chamber's walls (``contact_stiffness``,
    ``contact_smoothing``), the stack's self-contact (``self_contact``: contact distance
    ``self_contact_reach`` x the node spacing, at least the stack's thickness), the node-wise
    assembly on a P1 stack, and the Newton step limit ``contact_step_limit``."""
    sheet, h = stack.sheet, v["h"]
    t_d, t_p = v["diaphragm_thickness"], v["preform_thickness"]
    vt = stack.layered.v if stack.coulomb else ufl.TestFunction(sheet.V)
    contact = PenaltyContact(sheet, tool, v["contact_stiffness"], smoothing=v["contact_smoothing"])
    walls = [PenaltyContact(sheet, w, v["contact_stiffness"], smoothing=v["contact_smoothing"])
             for w in chamber_walls(stack.plate)]
    contacts = [contact, *walls]
    self_contact = None
    if v["self_contact"]:
        # a diaphragm fold's walls must not pass through each other: without this the net
        # pressure inflates the inverted pocket and the fold topples over the part
        self_contact = SelfContact(sheet, v["contact_stiffness"], reach=v["self_contact_reach"],
                                   thickness=2 * t_d + t_p, smoothing=v["self_contact_smoothing"] * h)
    # P1: all contacts as one node-wise term (the same residual and tangent; the penalty ramps
    # evaluated once per node, not in the kernels: ``NodalContacts``); P2: each its own form
    nodal = NodalContacts(contacts, self_contact) if sheet.degree == 1 else None
    if nodal is not None:
        terms = nodal.residual(vt)
    else:
        terms = sum((c.residual(vt) for c in contacts[1:]), contacts[0].residual(vt))
        if self_contact is not None:
            terms += self_contact.residual(vt)
    # the exact tangent of the self-contact pairs (their coupling, outside the mesh's sparsity)
    pair_terms = None if self_contact is None else self_contact.add_jacobian
    # a Newton step moves free nodes deep into the tool, and Newton spends iterations pulling
    # them back: each node's step is limited by its linearised gap
    limiter = PenetrationLimit(contacts, v["contact_step_limit"], block_size=6 if stack.coulomb else 3) \
        if v["contact_step_limit"] > 0 else None
    return StackContacts(stack=stack, tool=contact, walls=walls, self_contact=self_contact, nodal=nodal,
                         terms=terms, test=vt, pair_terms=pair_terms, limiter=limiter)


# ------------------------------------------------------------------------------ the problem
@dataclass
class FormingProblem:
    """The forming problem (``build_problem``): ``residual`` in ``unknown`` with test ``test`` and
    Dirichlet conditions ``bcs`` (the clamped rim), ``p`` the net pressure (MPa; the load is
    ``set_load(t)``: p = t ``forming_pressure``), ``body`` what the dynamic driver moves (the
    sheet or its ``LayeredSheet``), ``friction`` (coulomb) and ``checks(u)`` (the stack's
    degeneracy, penetration and below-the-rim checks; a message fails the step)."""

    stack: Stack
    contacts: StackContacts
    residual: object
    bcs: list
    unknown: dolfinx.fem.Function
    test: object
    body: object
    p: dolfinx.fem.Constant
    pmax: float
    friction: CoulombFriction | None
    checks: object

    def set_load(self, t: float):
        self.p.value = self.pmax * t


def build_problem(stack: Stack, contacts: StackContacts, v: dict) -> FormingProblem:
    """The residual: dPi(u; v) - (-p N . v) (the net pressure pushes the stack down, a follower
    load) + the contact terms; coulomb: + the slip's energy, tie and friction (``coulomb_interface``)
    on U = (u, w). The stack starts flat at the rim (z = z_rim), clamped there. An iterate fails its
    checks when a cell degenerates, the stack rises half an h above the rim, or it penetrates the tool
    deeper than ``max_penetration`` or a wall deeper than ``max_wall_penetration``."""
    sheet, mesh, md = stack.sheet, stack.mesh, stack.md
    p = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
    vt = contacts.test
    residual = ufl.derivative(stack.energy, sheet.u, vt) - sheet.pressure_virtual_work(-p, vt) + contacts.terms
    rim = md.facet_tags.indices[md.facet_tags.values == md.names["rim"]]
    z_rim = stack.z_rim
    sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], np.full_like(x[0], z_rim)]))
    friction = None
    if stack.coulomb:
        layered = stack.layered
        friction, interface_terms = coulomb_interface(v, layered, stack.in_preform)
        residual = layered.on_unknown(residual + ufl.derivative(stack.energy, layered.slip, layered.v_slip)
                                      + interface_terms)
        bcs = [layered.clamp(rim, np.array([0.0, 0.0, z_rim])),
               *layered.fix_slip(layered.nodes_off(stack.in_preform))]
        layered.set_displacement(sheet.u.x.array)
        unknown, test, body = layered.u, layered.test, layered
        if contacts.self_contact is not None:
            contacts.self_contact.block_size = 6  # its couplings go into the tangent of U
    else:
        bcs = [sheet.clamp(rim, np.array([0.0, 0.0, z_rim]))]
        unknown, test, body = sheet.u, vt, sheet
    contacts.update(unknown)
    stack_checks = all_checks(sheet.degeneracy_check(),
                              contacts.tool.penetration_check(v["max_penetration"]),
                              *(c.penetration_check(v["max_wall_penetration"])
                                for c in contacts.walls),
                              below_rim_check(sheet.u, z_rim + 0.5 * v["h"]))

    def checks(u):
        if stack.coulomb:
            stack.layered.sync()
        return stack_checks(sheet.u)

    return FormingProblem(stack=stack, contacts=contacts, residual=residual, bcs=bcs, unknown=unknown, test=test,
                          body=body, p=p, pmax=v["forming_pressure"], friction=friction, checks=checks)


def coulomb_interface(v, layered, in_preform):
    """The ``coulomb`` interface on the preform's region: (CoulombFriction, residual terms).

    The slip w of the preform on the stack: its normal part w . n (n the stack's current normal)
    tied by the penalty energy k_n/2 (w . n)^2, its tangential part resisted by regularised
    Coulomb friction (``CoulombFriction``) at the normal pressure of the compaction on both of
    the preform's faces, 2 p_c (each diaphragm presses it with about p_c: the chambers' pressures
    differ by the forming pressure only), so the friction stress saturates at 2 mu p_c. Terms in
    the sheet's displacement, the slip and their test functions (``LayeredSheet``)."""
    sheet, w = layered.sheet, layered.slip
    mesh = sheet.mesh
    dxv = vertex_dx(mesh)
    n = sheet.normal()
    k_n = dolfinx.fem.Constant(mesh, PETSc.ScalarType(v["interface_stiffness"]))
    tie = 0.5 * k_n * in_preform * ufl.dot(w, n) ** 2 * dxv
    terms = ufl.derivative(tie, sheet.u, layered.v) + ufl.derivative(tie, w, layered.v_slip)
    p_c = dolfinx.fem.Constant(mesh, PETSc.ScalarType(v["compaction_pressure"]))
    friction = CoulombFriction(w, n, 2.0 * p_c * in_preform, v["friction"], v["slip_length"], dx=dxv,
                               mesh=mesh, degree=1)
    return friction, terms + friction.residual(layered.v_slip)


def below_rim_check(u, z_max):
    """A ``check(u)``: the stack must stay below ``z_max`` (it starts flat at the rim and is pushed
    down). A membrane without self-contact can fold over on itself; the net pressure then inflates
    the inverted pocket upwards, nodes rising far above the rim."""
    comm = u.function_space.mesh.comm
    n = u.function_space.dofmap.index_map.size_local

    def check(u_):
        z = u_.x.array.reshape(-1, 3)[:n, 2]
        top = comm.allreduce(float(z.max()) if n else -np.inf, op=MPI.MAX)
        if top > z_max:
            return (f"the stack rose to z = {top:.1f} mm, above the rim ({z_max:.1f} mm): a fold of the "
                    "diaphragms turned over on itself (is self_contact on? see the README)")
        return None
    return check


# ------------------------------------------------------------------------------ drivers
@dataclass
class Drivers:
    """``static``: ``QuasiStatic`` (pressure control; the final equilibria); ``volume``:
    ``VolumeControl`` (driver quasi-static) or None; ``dynamic``: ``Dynamic`` (driver dynamic) or
    None; ``enclosed``: the compiled enclosed volume under the rim plane (mm^3)."""

    static: QuasiStatic
    volume: VolumeControl | None
    dynamic: Dynamic | None
    enclosed: object

    @property
    def problems(self) -> list:
        """The Newton problems whose counts a run reports (volume control's bordered solves aside)."""
        return [self.static.problem] + ([self.dynamic.problem] if self.dynamic is not None else [])

    def destroy(self):
        self.static.destroy()
        if self.volume is not None:
            self.volume.destroy()
        if self.dynamic is not None:
            self.dynamic.problem.destroy()


def build_drivers(problem: FormingProblem, v: dict) -> Drivers:
    """The drivers' solvers, compiled (their forms are JIT-compiled here): Newton with a basic
    line search and MUMPS, a step bound of h/2, ``reuse_lu``, the contacts' step limit, the
    self-contact pairs' tangent; the dynamic driver's time steps held to ``dynamic_atol`` (a time
    step's residual is a transient imbalance that the next steps carry; the final equilibria are
    held to 1e-6 N) and cut back once Newton stagnates (``newton_stagnation``) or at its 15th
    iteration; mass per reference area: both diaphragms everywhere, the preform on its region."""
    stack, contacts = problem.stack, problem.contacts
    sheet, h, pmax = stack.sheet, v["h"], v["forming_pressure"]
    t_d, t_p = v["diaphragm_thickness"], v["preform_thickness"]
    options = {**LU, "snes_linesearch_type": "basic", "snes_max_it": 25,
               "lu_repeatable": v.get("lu_repeatable", True)}
    p_switch = min(v["volume_control_from"], pmax)
    static = QuasiStatic(problem.residual, problem.unknown, problem.bcs, problem.set_load, options=options,
                         prefix="forming_", update=contacts.update, check=problem.checks,
                         describe=lambda t: f"net pressure {pmax * t:.4g} MPa (t = {t:.4g})",
                         load_level=lambda t: pmax * t,
                         steps=Stepping(dt0=0.25 * p_switch / pmax, dt_max=0.5 * p_switch / pmax,
                                        dt_min=1e-3 * p_switch / pmax, t_end=p_switch / pmax),
                         pseudo=PseudoTransient(c0="auto", first_increment=1.0), rtol=1e-7,
                         atol=1e-6,  # N: the differenced contact direction carries ~1e-7 of noise
                         max_step=0.5 * h, jacobian_terms=contacts.pair_terms, reuse_lu=v["reuse_lu"],
                         step_limiter=contacts.limiter)
    # volume control: the enclosed volume under the rim plane is the load, the pressure
    # its multiplier (pushing along +n; the forming pressure pushes down: -p)
    volume = None
    if v["driver"] == "quasi-static":
        volume = VolumeControl(sheet, stack.energy, problem.bcs, x0=(0.0, 0.0, stack.z_rim),
                               prefix="forming_volume_", residual_terms=contacts.terms, update=contacts.update,
                               check=problem.checks, rtol=1e-7, atol=1e-5, max_it=25)
    enclosed = compat.form(sheet.enclosed_volume((0.0, 0.0, stack.z_rim)))
    dynamic = None
    if v["driver"] == "dynamic":
        rho_a = 2 * t_d * v["diaphragm_density"] + stack.in_preform * t_p * v["preform_density"]
        if stack.coulomb:  # the slip carries the preform's mass (lumped: no coupling to the stack's)
            rho_p = stack.in_preform * t_p * v["preform_density"]
            rho_a = ufl.diag(ufl.as_vector([rho_a] * 3 + [rho_p] * 3))
        dynamic = Dynamic(problem.body, problem.residual, problem.test, problem.bcs, rho_a,
                          v["ramp_time"] / v["time_steps"],
                          # P2 (bending): a consistent mass (the vertex rule gives mid-side nodes none)
                          rho_inf=0.5, lumped=sheet.degree == 1, rayleigh=(v["mass_damping"], 0.0),
                          # the last state: a velocity predictor carries landing nodes into the tool
                          predictor="displacement",
                          max_step=0.5 * h, jacobian_terms=contacts.pair_terms, reuse_lu=v["reuse_lu"],
                          step_limiter=contacts.limiter, prefix="forming_dynamic_", update=contacts.update,
                          check=problem.checks, stagnation=v["newton_stagnation"] or None,
                          options={**options, "snes_atol": v["dynamic_atol"], "snes_rtol": 1e-9,
                                   "snes_max_it": 15})
        dynamic.current_kinetic_energy()  # its form compiled here, with the others
    return Drivers(static=static, volume=volume, dynamic=dynamic, enclosed=enclosed)


# ------------------------------------------------------------------------------ the recorder
class FormingRecorder:
    """Every converged step of a forming run, as it comes: a row of ``out.summary["steps"]``
    (stage, net pressure, Newton iterations, cut-backs, wall time, enclosed volume, extras), a
    frame of the diaphragm history (frame 0 the flat start, then every ``history_every`` steps and
    the last; the stack's vertex displacements (n, 3), with the coulomb interface and the preform's
    slip (n, 6); the reference mesh stored with it), the XDMF fields
    (``fields``), summary.json rewritten. ``converged`` keeps the last converged state (the
    unknown's values, the stage, step number and pressure) for a run that fails later
    (``restore``)."""

    def __init__(self, out, problem: FormingProblem, drivers: Drivers, v: dict):
        self.out, self.problem, self.drivers, self.v = out, problem, drivers, v
        stack = problem.stack
        mesh = stack.mesh
        self.u_out = post.nodal(stack.sheet.u, mesh, (3,), name="displacement")
        fibre_expr = stack.sheet.fibre(stack.u_preform)  # the preform's: with coulomb, of u + w
        self.fibre_out = post.nodal(fibre_expr, mesh, (3,), name="fibre_direction")
        self._fibre_interp = compat.expression(fibre_expr, self.fibre_out.function_space)
        self.history = BinaryHistory(out, "diaphragm_history",
                                     "displacement (mm) of the diaphragms' nodes, ordered by the input node index "
                                     "of the chamber mesh; one frame per stored step")
        self.slip_out = post.nodal(stack.layered.slip, mesh, (3,), name="preform_slip") if stack.coulomb else None
        self.converged = {"u": problem.unknown.x.array.copy(), "stage": "start", "step": 0, "pressure": 0.0}
        # the history's reference mesh (the flat chamber sheet, input node order) and frame 0: the
        # flat start at the rim
        points, triangles, _ = post.gather_surface(None, None, [stack.in_preform])
        self.history.set_mesh(points, triangles)
        self._append_frame(0, "start", 0.0)
        out.summary["diaphragm_history"] = {"file": self.history.bin.name, "frames": 1, "write_time_s": 0.0}

    def _append_frame(self, step: int, stage: str, pressure: float, **info):
        stack = self.problem.stack
        self.u_out.interpolate(stack.sheet.u)
        slip = None
        if stack.coulomb:
            self.slip_out.interpolate(stack.layered.slip)
            slip = post.gather_vertex_values(self.slip_out)
        frame = post.gather_vertex_values(self.u_out)
        if frame is not None and slip is not None:
            frame = np.hstack([frame, slip])  # (n, 6): the stack's displacement, the preform's slip
        self.history.append(pressure, frame, step=step, stage=stage, net_pressure_MPa=pressure, **info)

    def record(self, stage, pressure, its, cutbacks, wall, **extra):
        out, stack, v = self.out, self.problem.stack, self.v
        comm, contacts = out.comm, self.problem.contacts
        self.converged.update(u=self.problem.unknown.x.array.copy(), stage=stage,
                              step=len(out.summary["steps"]) + 1, pressure=pressure)
        if stack.coulomb:  # the converged U: the stack and the slip, and the friction's history
            stack.layered.sync()
            self.problem.friction.commit()
            extra["preform_slip_max_mm"] = max_norm(stack.layered.slip)
        if contacts.self_contact is not None:
            extra["self_contact_nodes"] = contacts.self_contact.nodes_in_contact()
        out.summary["steps"].append({"stage": stage, "net_pressure_MPa": pressure, "newton_iterations": its,
                                     "cutbacks": cutbacks, "wall_time_s": wall,
                                     "enclosed_volume_mm3": comm.allreduce(
                                         dolfinx.fem.assemble_scalar(self.drivers.enclosed), op=MPI.SUM), **extra})
        k = len(out.summary["steps"])
        pmax = v["forming_pressure"]
        if k % v["history_every"] == 0 or pressure >= pmax * (1 - 1e-9):
            self._append_frame(k, stage, pressure, **({"time_s": extra["time_s"]} if "time_s" in extra else {}))
            if v["fields"]:
                self.fibre_out.interpolate(self._fibre_interp)
                pc, gap = contacts.tool.output_fields()
                # XDMF time = the step number (pressures repeat: the dynamic run's last step and
                # the equilibrium after it); the step's pressure and time are in summary.json
                extra_fields = [] if contacts.self_contact is None else [contacts.self_contact.output_fields()]
                if stack.coulomb:  # (interpolated by _append_frame)
                    extra_fields.append(self.slip_out)
                out.write_fields("forming", [self.u_out, self.fibre_out, pc, gap, *extra_fields], float(k))
        out.summary["diaphragm_history"] = {"file": self.history.bin.name, "frames": len(self.history.times),
                                            "write_time_s": self.history.write_time}
        out.write_summary()
        log.info("forming step %d (%s): net pressure %.5g MPa, %d Newton iterations, %.1f s", k, stage,
                 pressure, its, wall)

    def on_pressure_step(self, t, its):
        """``QuasiStatic.run``'s callback: a pressure-controlled step."""
        rec = self.drivers.static.history[-1]
        self.record("pressure", self.v["forming_pressure"] * t, its, rec.cutbacks, rec.wall_time,
                    regularisation=rec.regularisation_initial, final_newton_iterations=rec.final_newton_iterations)

    def failure(self, err: Exception) -> Exception:
        """The last converged state back in place (its contacts refreshed) and the error to raise:
        a ``SolverError`` gains the step, stage and pressure it failed after (also in
        ``summary["failed_after"]``); any other exception is returned as it is."""
        c = self.converged
        self.out.summary["failed_after"] = {"step": c["step"], "stage": c["stage"], "net_pressure_MPa": c["pressure"]}
        unknown = self.problem.unknown
        unknown.x.array[:] = c["u"]
        unknown.x.scatter_forward()
        self.problem.contacts.update(unknown)
        if isinstance(err, SolverError):
            wrapped = SolverError(f"forming failed after step {c['step']} ({c['stage']}, net pressure "
                                  f"{c['pressure']:.5g} MPa): {err}")
            wrapped.__cause__ = err
            return wrapped
        return err


# ------------------------------------------------------------------------------ driving
def run_dynamic(problem: FormingProblem, drivers: Drivers, recorder: FormingRecorder, v: dict):
    """Driver ``dynamic``: the net pressure ramped linearly over ``ramp_time`` from rest
    (generalized-alpha, rho_inf = 0.5, lumped mass, mass damping), held for ``hold_time``,
    then the static equilibrium at the forming pressure from the last dynamic state
    (``QuasiStatic.equilibrate``): the reported end state is a static equilibrium whatever
    the inertia did on the way. With ``ramp_smoothing`` the tool and wall contacts ramp with
    that smoothing length; the final equilibria narrow it to ``contact_smoothing`` by
    factors of at most ``NARROWING`` (an equilibrium each), so the end state is that of
    ``contact_smoothing`` whatever the ramp used. Raises SolverError."""
    T, n, pmax = v["ramp_time"], v["time_steps"], v["forming_pressure"]
    contacts, dynamic, static = problem.contacts.all, drivers.dynamic, drivers.static
    set_load, record = problem.set_load, recorder.record
    contacts[0].curvature = True
    eps, eps_end = v["ramp_smoothing"], v["contact_smoothing"]
    # the contacts whose smoothing changes (none without ramp_smoothing)
    smoothed = contacts if eps > 0 else []
    for c in smoothed:
        c.smoothing = eps

    def recorder_for(stage):
        def on_step(t, its, cut, wall):
            record(stage, pmax * min(t / T, 1.0), its, cut, wall, time_s=t,
                   kinetic_energy_mJ=dynamic.current_kinetic_energy(), contact_smoothing_mm=contacts[0].smoothing)
        return on_step

    # dt_min: a fold of the diaphragms toppling at h = 4 mm needs steps below dt_max/64
    dt_min = T / n / 256
    dynamic.run(T, T / n, lambda t: set_load(min(t / T, 1.0)), recorder_for("dynamic"), dt_min=dt_min,
                cooldown=v["step_cooldown"])
    if v["hold_time"] > 0:  # the forming pressure held: the motion the ramp left dies out
        dynamic.run(T + v["hold_time"], T / n, lambda t: set_load(1.0), recorder_for("hold"), dt_min=dt_min,
                    cooldown=v["step_cooldown"])
    # the smoothing lengths of the final equilibria: eps narrowed geometrically to eps_end
    stages = [eps_end]
    if eps > eps_end:
        m = max(1, int(np.ceil(np.log(eps / eps_end) / np.log(NARROWING) - 1e-9)))
        stages = [eps * (eps_end / eps) ** (i / m) for i in range(1, m + 1)]
        stages[-1] = eps_end
    for eps_i in stages:
        eps_before = contacts[0].smoothing
        for c in smoothed:  # (the driver refreshes the contacts' linearisation before its first residual)
            c.smoothing = eps_i
        try:
            rec = static.equilibrate(1.0)
        except SolverError:
            for c in smoothed:  # the last converged state's smoothing, for its figures
                c.smoothing = eps_before
            raise
        record("equilibrium", pmax, rec.newton_iterations, 0, rec.wall_time, pseudo_steps=rec.pseudo_steps,
               final_newton_iterations=rec.final_newton_iterations, contact_smoothing_mm=contacts[0].smoothing)


def run_quasi_static(problem: FormingProblem, drivers: Drivers, recorder: FormingRecorder, v: dict):
    """Driver ``quasi-static``: pressure control to ``volume_control_from``, volume control (the
    enclosed volume the load, the pressure its multiplier) through the inflated sheet's limit point
    to ``volume_control_to``, then pressure control to the forming pressure. Raises SolverError."""
    static, volume = drivers.static, drivers.volume
    sheet_u = static.u
    pmax = v["forming_pressure"]
    p_switch = min(v["volume_control_from"], pmax)
    # 1. pressure control while the stack is far from its limit pressure
    static.run(recorder.on_pressure_step, converged_start=sheet_u.x.array.copy())
    # 2. volume control through the soft range (an inflated Ogden sheet's p(V) is nearly
    #    flat there: a limit point under pressure control) until the pressure reaches pmax
    p_back = max(min(v["volume_control_to"], pmax), p_switch)
    problem.contacts.tool.curvature = True  # the stack is taut now: the full contact tangent
    if p_back > p_switch:
        # the volume falls (the stack goes down) and the pressure, pushing along +n, to -p_back
        volume.p.value = -p_switch
        volume.ramp_to_pressure(-p_back, -v["volume_step"],
                                lambda V, p, its, cut, wall: recorder.record("volume", -p, its, cut, wall))
    # 3. on to pmax under pressure control from the last volume state
    t_last = min(-volume.pressure / pmax, 1.0) if p_back > p_switch else p_switch / pmax
    if t_last < 1.0 - 1e-12:
        # dt_min: a stall is reported after Delta p = 1e-4 MPa, not hours later
        static.t0, static.t_end, static.dt0, static.dt_max = t_last, 1.0, 0.05, 0.25
        static.dt_min = 0.005
        problem.set_load(t_last)
        static.history.clear()
        static.run(recorder.on_pressure_step, converged_start=sheet_u.x.array.copy())


def solver_counts(drivers: Drivers, problem: FormingProblem, steps: list) -> dict:
    """The run's counts for summary.json: steps, Newton iterations (of the converged attempts;
    ``newton_iterations_all`` with the failed ones), cut-backs, LU factorisations, Krylov
    iterations, and for the dynamic driver its last-resort steps and stagnated solves."""
    problems = drivers.problems
    counts = {"load_steps": len(steps), "newton_iterations": sum(r["newton_iterations"] for r in steps),
              "cutbacks": sum(r["cutbacks"] for r in steps)}
    if drivers.dynamic is not None:
        counts["last_resort_steps"] = drivers.dynamic.last_resorts  # smallest steps retried with 2x Newton
    counts["newton_iterations_all"] = sum(pr.newton_iterations for pr in problems)
    counts["lu_factorisations"] = sum(pr.factorisations for pr in problems)
    limiter = problem.contacts.limiter
    if limiter is not None:  # node updates shortened by contact_step_limit, all ranks
        counts["contact_limited_node_steps"] = problem.stack.mesh.comm.allreduce(limiter.limited, op=MPI.SUM)
    if drivers.dynamic is not None:  # Newton solves stopped by the stagnation test (then cut back)
        counts["newton_stagnated"] = drivers.dynamic.problem.stagnated
    counts["linear_iterations"] = sum(pr.linear_iterations for pr in problems)
    return counts


# ------------------------------------------------------------------------------ the formed state
def max_norm(f) -> float:
    """The largest nodal |f| of a 3-vector Function over all ranks."""
    n = f.function_space.dofmap.index_map.size_local
    a = f.x.array.reshape(-1, 3)[:n]
    return f.function_space.mesh.comm.allreduce(float(np.linalg.norm(a, axis=1).max()) if n else 0.0, op=MPI.MAX)


def cell_data(sheet, u=None):
    """Cell-midpoint position (n, 3) and formed fibre (n, 3) of the owned cells (at the sheet's
    displacement, or ``u``: the preform's with the coulomb interface)."""
    mesh = sheet.mesh
    pos = post.cellwise(sheet.position(u), mesh)
    fib = post.cellwise(sheet.fibre(u), mesh)
    n = mesh.topology.index_map(2).size_local
    return pos.x.array.reshape(-1, 3)[:n], fib.x.array.reshape(-1, 3)[:n]


def cell_areas(sheet, u=None) -> np.ndarray:
    """The current area (mm^2) of each owned cell, the integral of the area stretch J = da/dA over
    it (at the sheet's displacement, or ``u``) with the sheet's cell rule: exact for flat P1 cells,
    for curved P2 cells to the rule's accuracy."""
    mesh = sheet.mesh
    V0 = compat.function_space(mesh, "DG", 0)
    vec = dolfinx.fem.petsc.assemble_vector(compat.form(ufl.TestFunction(V0) * sheet.J(u) * sheet.dx))
    n = mesh.topology.index_map(2).size_local
    dofs = compat.dofmap_array(V0)[:n, 0]
    areas = vec.array[dofs].copy()
    vec.destroy()
    return areas


def fibre_angle_cells(plate, sheet, preform_cells, u=None):
    """DG0 fibre angle (deg, ``fibre_angle_deg``) on the preform cells over the part and platform,
    NaN elsewhere (the pictures draw NaN cells grey; diaphragm cells pressed beyond the chamber
    walls would otherwise get angles of +-180 deg)."""
    mesh = sheet.mesh
    V0 = compat.function_space(mesh, "DG", 0)
    f = dolfinx.fem.Function(V0, name="fibre_angle")
    x, a = cell_data(sheet, u)
    vals = np.full(len(x), np.nan)
    cells = np.asarray(preform_cells, dtype=np.int64)
    if len(cells):
        _, label = plate.evaluate(x[cells, 0], x[cells, 1])
        ok = cells[(label == PART) | (label == PLATFORM)]
        if len(ok):
            vals[ok] = fibre_angle_deg(plate, x[ok], a[ok])
    f.x.array[: len(x)] = vals
    f.x.scatter_forward()
    return f


def part_coverage(plate, sheet, preform_cells, u=None, n: int = 48) -> float:
    """Fraction of the part's area under the formed preform (all ranks): the points of an n x n
    Gauss rule on the part, each weighted by its area, count where their (x, y) lies in the
    (x, y) projection of a formed preform cell (the mould is a height field over (x, y)). 1: the
    preform covers the whole part; the part's edge is resolved to about the rule's spacing."""
    mesh = sheet.mesh
    x = post.nodal(sheet.position(u), mesh, (3,))  # vertex positions (P1 or P2 stack)
    cells = np.asarray(preform_cells, dtype=np.int64)
    tri = x.x.array.reshape(-1, 3)[compat.dofmap_array(x.function_space)[cells]][:, :, :2]
    points, weights = plate.part_quadrature(n)
    hit = post.covered(points[:, :2], tri, comm=mesh.comm)
    return float(np.sum(weights[hit]) / np.sum(weights))


def conformity_figures(plate, sheet, contact, preform_cells, offset, u=None) -> dict:
    """Conformity and fibre-angle figures over the part (all ranks); ``u``: the preform's
    displacement where it is not the sheet's (the coulomb interface). The distance is that of the
    preform cells' midpoints to the part along its normal, less ``offset`` (the layers below);
    the fibre angle ``fibre_angle_deg`` at those midpoints. Means and the standard deviation are
    weighted by the cells' current areas (``cell_areas``): the same on any mesh grading."""
    comm = sheet.mesh.comm
    x, a = cell_data(sheet, u)
    x, a, area = x[preform_cells], a[preform_cells], cell_areas(sheet, u)[preform_cells]
    _, label = plate.evaluate(x[:, 0], x[:, 1])
    on = label == PART
    if on.any():
        X, nrm, _ = plate.surface_frame(x[on])
        d = np.sum((x[on] - X) * nrm, axis=1) - offset
        ang = fibre_angle_deg(plate, x[on], a[on])
        w = area[on]
    else:
        d = ang = w = np.zeros(0)

    def red(vals, op, empty):
        neutral = -math.inf if op is np.max else math.inf  # a rank without part cells must not count
        r = comm.allreduce(float(op(vals)) if len(vals) else neutral, op={np.max: MPI.MAX, np.min: MPI.MIN}[op])
        return r if math.isfinite(r) else empty

    count = comm.allreduce(len(d), op=MPI.SUM)
    total = comm.allreduce(float(w.sum()), op=MPI.SUM)

    def mean(vals):
        return comm.allreduce(float(np.sum(w * vals)), op=MPI.SUM) / total if total > 0 else 0.0

    mean_d, mean_a, mean_abs_a = mean(np.abs(d)), mean(ang), mean(np.abs(ang))
    var_a = mean((ang - mean_a) ** 2)
    return {
        "part_cells": count,
        "part_coverage": part_coverage(plate, sheet, preform_cells, u),
        "distance_to_part_max_mm": red(np.abs(d), np.max, 0.0),
        "distance_to_part_mean_mm": mean_d,
        "max_penetration_mm": contact.max_penetration(),
        "max_penetration_part_mm": contact.max_penetration(
            where=lambda p: plate.evaluate(p[:, 0], p[:, 1])[1] == PART),
        "fibre_angle_deg": {"mean": mean_a, "mean_abs": mean_abs_a, "std": math.sqrt(var_a),
                            "min": red(ang, np.min, 0.0), "max": red(ang, np.max, 0.0)},
    }


def formed_figures(problem: FormingProblem, v: dict) -> dict:
    """summary.json's ``formed``: ``conformity_figures``, the walls' penetration, with coulomb the
    preform's slip (largest, normal residue, accumulated), the bending energy (mJ), the
    self-contact's nodes, pressure and region."""
    stack, contacts = problem.stack, problem.contacts
    sheet, mesh, comm = stack.sheet, stack.mesh, stack.mesh.comm
    formed = conformity_figures(stack.plate, sheet, contacts.tool, stack.preform_cells, stack.offset,
                                u=stack.u_preform)
    if stack.coulomb:
        slid = problem.friction.accumulated_slip  # DG1, per cell vertex
        wn = post.cellwise(abs(ufl.dot(stack.layered.slip, sheet.normal())), mesh)  # the tie's residue
        ncl = mesh.topology.index_map(2).size_local
        formed["preform_slip"] = {
            "max_mm": max_norm(stack.layered.slip),
            "normal_max_mm": comm.allreduce(float(wn.x.array[:ncl].max()) if ncl else 0.0, op=MPI.MAX),
            "accumulated_max_mm": comm.allreduce(float(slid.x.array.max()) if len(slid.x.array) else 0.0,
                                                 op=MPI.MAX)}
    formed["max_wall_penetration_mm"] = max(c.max_penetration() for c in contacts.walls)
    if stack.bending is not None:  # N mm = mJ
        formed["preform_bending_energy_mJ"] = comm.allreduce(
            dolfinx.fem.assemble_scalar(compat.form(stack.bending)), op=MPI.SUM)
    if contacts.self_contact is not None:
        sc = contacts.self_contact
        formed["self_contact"] = {"nodes": sc.nodes_in_contact(), "max_pressure_MPa": sc.max_overlap(),
                                  "region_mm": sc.region()}
    return formed


def export_formed(out, stack: Stack):
    """The formed preform as ``formed_preform.vtu`` (ParaView: per cell the fibre angle to the
    span in degrees, NaN off the part and platform, and the fibre direction) and
    ``formed_preform.stl`` (CAD), in mm (``RunOutput.write_surface``). Collective."""
    mesh = stack.mesh
    angle = fibre_angle_cells(stack.plate, stack.sheet, stack.preform_cells, u=stack.u_preform)
    direction = post.cellwise(stack.sheet.fibre(stack.u_preform), mesh, "fibre_direction")
    formed_u = post.nodal(stack.u_preform, mesh, (3,)) if stack.coulomb else stack.sheet.u
    points, triangles, data = post.gather_surface(formed_u, stack.preform_cells, [angle, direction])
    return out.write_surface("formed_preform", points, triangles, data)


def read_formed_preform(folder):
    """(points, triangles, per-cell fibre directions) of a forming run's ``formed_preform.vtu``
    (``export_formed``) in ``folder``, on the calling rank. FileNotFoundError naming the file;
    ValueError if it holds no triangles or fibre directions."""
    import meshio

    path = Path(folder) / "formed_preform.vtu"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no formed preform (is {folder} the output folder of a forming run?)")
    m = meshio.read(path)
    tri = m.cells_dict.get("triangle")
    fib = m.cell_data_dict.get("fibre_direction", {}).get("triangle")
    if tri is None or fib is None or len(fib) != len(tri):
        raise ValueError(f"{path}: expected triangles with the cell data 'fibre_direction'")
    return np.asarray(m.points, dtype=float), np.asarray(tri), np.asarray(fib, dtype=float)


def fibre_field_difference(plate: TwistedPlate, formed, reference) -> dict:
    """The difference between two formed fibre fields over the part (numpy, one rank): formed and
    reference are (points, triangles, per-cell fibres), e.g. ``read_formed_preform`` of a run and
    of a finer one. Each formed cell over the part is compared with the reference cell under it,
    the angle between their fibres in the part's tangent plane (``fibre_deviation`` with the
    reference in the design's place). Returns the area-weighted statistics of that angle (deg:
    mean, rms, median, p95, max, fractions below 2 and 5), the cells and area compared."""
    from .fibres import cell_field

    r = fibre_deviation(plate, *formed, cell_field(*reference))
    return {"cells": r["cells"], "area_mm2": r["area_mm2"], **r["tangent_deg"]}


def deviation_figures(stack: Stack, design_h: float, strip_width: float, margin: float) -> tuple:
    """The formed preform's fibre deviation from the design (``fibre_deviation``; collective, the
    same on every rank): the designed strips' fibre field (``fibres.design_preform`` at
    ``design_h``, ``strip_width``, on the part continued by ``margin``; its ``fibre_field``: the
    geodesic parallels themselves, or the heat method's cells) against the formed preform's cells.
    Returns (the figures, (points, triangles, per-cell deviation) of the formed preform: arrays on
    rank 0, Nones elsewhere; for ``deviation_picture``)."""
    from . import fibres

    comm = stack.mesh.comm
    design = fibres.design_preform(stack.plate, h=design_h, width=strip_width, extend=margin, comm=comm)
    design_field = design.fibre_field()
    formed_u = post.nodal(stack.u_preform, stack.mesh, (3,)) if stack.coulomb else stack.sheet.u
    direction = post.cellwise(stack.sheet.fibre(stack.u_preform), stack.mesh, "fibre_direction")
    points, triangles, data = post.gather_surface(formed_u, stack.preform_cells, [direction])
    result = on_rank0(comm, lambda: {
        **fibre_deviation(stack.plate, points, triangles, data["fibre_direction"], design_field),
        "design_h_mm": design_h, "strip_width_mm": strip_width, "design_method": design.method})
    cells = result.pop("_cells") if result is not None else None
    return comm.bcast(result, root=0), (points, triangles, cells)


def formed_fibre_path(problem: FormingProblem, trajectory) -> np.ndarray:
    """The formed image (k, 3, mm) of a flat polyline (k, 2) in the chamber's coordinates (the
    steered preform's mid-chord trajectory): x = (X, Y, 0) + u(X, Y), u the preform's
    displacement (the stack's, plus the slip with the coulomb interface); the same on every
    rank (``post.point_values``). Collective."""
    stack = problem.stack
    u = post.nodal(stack.u_preform, stack.mesh, (3,)) if stack.coulomb else stack.sheet.u
    P = np.asarray(trajectory, dtype=float)[:, :2]
    return np.column_stack([P, np.zeros(len(P))]) + post.point_values(u, P)


def deviation_picture(path, surface, title: str = "", vmax: float = 15.0, comm=MPI.COMM_WORLD):
    """``deviation.png``: the formed preform over the part from above, each cell coloured by its
    fibres' deviation from the design (deg, tangent plane; 0 to ``vmax``: the same scale for UD
    and steered runs), with the 2 and 5 deg contours and the part's outline. ``surface``: the
    second value of ``deviation_figures`` (rank 0's arrays). Collective."""
    points, triangles, cells = surface
    outline = TwistedPlate().outline("part") if comm.rank == 0 else None
    plot.top_view_map(path, points, triangles, cells, "fibre deviation from the design (deg)", title=title,
                      vmax=vmax, outline=outline, comm=comm)


def formed_pictures(out, stack: Stack, when: str = ""):
    """``formed_fibre_angle.png`` (the stack, the preform coloured by its fibre angle) and
    ``diaphragm_stretch.png`` (the largest principal stretch), both 3D renders; ``when`` is added
    to their titles (e.g. that the run failed). Collective."""
    sheet = stack.sheet
    angle = fibre_angle_cells(stack.plate, sheet, stack.preform_cells, u=stack.u_preform)
    plot.surface(out.path("formed_fibre_angle.png"), sheet.u, angle, "fibre angle (deg)",
                 title="formed stack, the preform coloured by its fibre angle" + when, cmap="coolwarm",
                 elev=35, azim=-125)
    stretch = post.cellwise(post.max_principal_stretch(sheet.C()), stack.mesh, "max_stretch")
    plot.surface(out.path("diaphragm_stretch.png"), sheet.u, stretch, "largest principal stretch",
                 title="diaphragm stretch after forming" + when, elev=35, azim=-125)


__all__ = ["Stack", "StackContacts", "FormingProblem", "Drivers", "FormingRecorder", "build_stack", "build_tool",
           "build_contacts", "build_problem", "build_drivers", "run_dynamic", "run_quasi_static", "solver_counts",
           "formed_figures", "conformity_figures", "export_formed", "formed_pictures", "preform_outline",
           "fibre_angle_deg", "fibre_angle_cells", "part_coverage", "chamber_walls", "coulomb_interface",
           "below_rim_check", "LU", "EXACT_DISTANCE_WITHIN", "NARROWING"]
