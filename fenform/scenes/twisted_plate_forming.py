"""Scene ``twisted-plate-forming``: double-diaphragm forming of a UD preform onto the twisted plate.

Two Ogden diaphragms (docs/design.md section 3.3) clamped at the rim of the forming chamber,
the surrogate preform between them (UD fibres along the span, fibre-frame
orthotropic membrane, docs/design.md section 3.1), the twisted-plate tool below (part,
platform, skirt, floor; ``fenform.mould``). Sun et al. (2021): compaction
pressure on both diaphragms, then the lower one reduced, leaving the net
forming pressure (0.02 MPa) that pushes the stack onto the tool.

What this version models (see the README, "Scenes", for what it leaves out)
---------------------------------------------------------------------------
* interface ``tied``: no slip between the diaphragms and the preform (the
  paper saw none). The stack is then one sheet -- one displacement field on
  one flat reference mesh of the chamber, the preform a conforming region of
  it -- with the energies of both diaphragms everywhere and the preform's on
  its region: two energy terms on one field. The compaction pressure acts on
  the stack from both sides and cancels; only the net forming pressure (a
  follower load) deforms it.
* the tool: the stack's mid-surface is the preform's, so contact is with the
  tool grown by the thickness below that surface (``Offset``: lower diaphragm
  + half the preform); penalty contact, smoothed over ``contact_smoothing``,
  with the analytic mould (``GraphTool``, the default, with the true distance
  within 1.5 mm of the offset surface; its height read from a 0.5 mm ``HermiteTable``,
  ``tool_table``) or its gmsh mesh (``MeshTool``). The gap is
  linearised along its gradient and, from stage 2 on, with the turning of the
  tool normal (``PenaltyContact(curvature=...)``): with the normal in place of
  the gradient of the projected gap Newton converged linearly (0.8 per
  iteration) and needed 15-25 iterations per volume step; now 6-8.
* Newton steps near the tool: a node off the tool has no contact stiffness, so a Newton step
  moved it as if the tool were not there, deep into it, and Newton spent iterations pulling it
  back. ``contact_step_limit`` (0.05 mm, ``contact.PenetrationLimit``) scales down the update of
  a node that would go more than that deeper into the tool or a wall (by its linearised gap);
  near convergence it changes nothing.
* the lower chamber's walls: one penalty contact per wall (planes at the rim's edges).
  Without them the stack's corners, hanging between the rim and the floor, ballooned out
  of the chamber (150 mm beyond the rim at 0.0144 MPa under the dynamic driver, measured);
  the quasi-static driver stalled at 0.011-0.013 MPa without them (at 0.015 with them).
* driver ``dynamic`` (the default; the paper's forming is Abaqus/Explicit): the net
  pressure ramps linearly from the flat, unstressed stack over ``ramp_time``;
  generalized-alpha (rho_inf = 0.5), lumped mass of both diaphragms and the preform,
  mass-proportional damping ``mass_damping``, adaptive steps (``Dynamic.run``: a failed
  step is halved, down to 1/256 of the largest, and the smallest is retried once with twice
  the Newton iterations: a fold forming at h = 4 mm needed both). Inertia carries the
  stack through the pressure limit point of the inflated sheet and through the local snaps
  where it lands on the tool. At the end,
  ``QuasiStatic.equilibrate`` finds the static equilibrium at the forming pressure from
  the last dynamic state: the reported state is static, whatever inertia did on the way
  (at 0.004 MPa it is the quasi-static driver's to 1e-6 in volume, tested).
* driver ``quasi-static``, in three stages, every reported step a static equilibrium:
  1. pressure control (``solvers.QuasiStatic``, fading pseudo-transient term) from the
     flat, unstressed stack to ``volume_control_from`` (0.002 MPa);
  2. volume control (``continuation.VolumeControl``, bordered Newton): the enclosed volume
     under the rim plane is the load and the pressure its multiplier, to
     ``volume_control_to`` (0.006 MPa). An inflated Ogden sheet of this size has an
     almost flat p(V) (a clamped disc of radius 200 mm, 2 mm thick: 0.0036 MPa at pole
     stretch 2, 0.0046 at 3, ``reference.inflation_pressure``), a limit point for
     pressure control that stalled every earlier attempt; evacuating the lower chamber
     is in fact volume-driven;
  3. pressure control again to the forming pressure, the stack now held by the tool.
  It stalls near 0.015 MPa at h = 12 mm (Newton cycles with period 2 in stage 3,
  measured): use it for the early, smooth part of forming and for checks.

A failed run writes the figures and pictures of its last converged state (marked as
such in summary.json and the pictures' titles) and then reports the failure.

* self-contact of the stack (``SelfContact``, on by default): between the part and the
  x+ wall the diaphragms gather into a fold. Without self-contact its walls passed through
  each other, the net pressure inflated the inverted pocket and the fold toppled over the
  part (measured at h = 4 mm, and at 8 mm on 2 ranks and with tension-field diaphragms).
  Nodes of the stack that were not neighbours and come within the contact distance
  (``self_contact_reach`` x the local node spacing, at least the stack's thickness) push
  each other apart; the fold's walls then stay about one node spacing apart. A step that
  lifts the stack more than h/2 above the rim still fails, with a message naming the fold.

* interface ``coulomb`` (dynamic driver only): the preform slips on the stack by a second
  field w (``LayeredSheet``: one unknown U = (u, w), 6 components per node, w = 0 off the
  preform); the preform's energy is that of u + w, the normal part of w is tied by a
  penalty (``interface_stiffness``), the tangential part resisted by regularised Coulomb
  friction (``CoulombFriction``, ``friction`` = 0.52 and ``slip_length``) at the compaction
  pressure on both of its faces (2 p_c): friction stress up to 2 mu p_c = 0.104 MPa. The
  diaphragms stay tied to each other (their mutual friction, 0.6, is not modelled), and the
  slip's inertia is the preform's, lumped apart from the stack's. ``summary.json`` reports the
  largest slip, XDMF the field ``preform_slip``.

* ``bending`` (off by default): the preform's Kirchhoff-Love bending (``OrthotropicBending``,
  D11 = 33 MPa t^3/12, D22 = 5 MPa t^3/12) on its cells and interior facets. Its curvature
  needs a P2 stack (``degree = 2``: 4x the dofs, a consistent mass) with the tied interface
  (the coulomb one is P1 only); self-contact acts at the P2 stack's vertices.

``wrinkling = "relaxed"``
(tension-field diaphragms) and ``compression_factor < 1`` exist but are not the
default: their tangents jump where a cell changes branch, and under the quasi-static
driver Newton cycles there (volume control stalls at 0.00476 MPa with them); the
dynamic driver runs them (h = 12 mm, measured).
"""

from __future__ import annotations

import logging
import math
import time

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, meshing, plot, post
from ..bending import OrthotropicBending
from ..config import ConfigError, Param
from ..contact import CoulombFriction, NodalContacts, PenaltyContact, PenetrationLimit, SelfContact, all_checks
from ..io import BinaryHistory
from ..kinematics import LayeredSheet, Sheet
from ..materials import FibreMembrane, Ogden
from ..mould import PART, PLATFORM, TwistedPlate
from ..continuation import VolumeControl
from ..dynamics import Dynamic
from ..solvers import QuasiStatic, SolverError
from ..tools import GraphTool, MeshTool, Offset, Plane

log = logging.getLogger("fenform")

LINEAR_SOLVERS = {
    "lu": {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
}
#: the analytic tool's gap is the true distance within this distance (mm) of the offset surface,
#: the projected gap beyond (``GraphTool(distance_within=...)``): the penalty, smoothed over
#: 0.02 mm, acts below 0.6 mm; the gap jumps by O(kappa w^2) at w, where no force acts. 5 mm
#: made the closest-point Newton run for every node hovering within 5 mm of the tool
EXACT_DISTANCE_WITHIN = 1.5


def preform_outline(plate: TwistedPlate, margin: float, n: int = 48) -> np.ndarray:
    """The flat preform's outline (closed, counter-clockwise, (4(n-1), 2)): the x-y projection of
    the part continued ``margin`` mm beyond its edges in the surface parameters (span and chord)."""
    S = plate.span
    e = np.linspace(-margin / S, 1 + margin / S, n)
    half = lambda eta: plate.chord(eta) / 2 + margin  # noqa: E731
    pieces = [(np.full(n, e[0]), np.linspace(-1, 1, n) * half(e[0])),
              (e, half(e)),
              (np.full(n, e[-1]), np.linspace(1, -1, n) * half(e[-1])),
              (e[::-1], -half(e[::-1]))]
    return np.concatenate([plate.point(a, b)[:-1, :2] for a, b in pieces])


def fibre_angle_deg(plate: TwistedPlate, x, a):
    """Formed fibre angle (deg) against the part's span direction, in the tangent plane.

    x: (n, 3) points on (near) the part, a: (n, 3) fibre directions. The span
    tangent t = dx/deta and the normal n are those of the part surface below x;
    the angle is atan2((t x a) . n, t . a), positive anticlockwise about the upward
    normal (towards -s, the chordwise direction s pointing the other way). The
    as-designed surrogate is 0 everywhere.
    """
    eta, s, _ = plate.inverse(x[:, 0], x[:, 1])
    t, _ = plate.tangents(eta, s)
    nrm = plate.normal(eta, s)
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    a = a - np.sum(a * nrm, axis=1, keepdims=True) * nrm
    return np.degrees(np.arctan2(np.sum(np.cross(t, a) * nrm, axis=1), np.sum(t * a, axis=1)))


class TwistedPlateForming:
    name = "twisted-plate-forming"
    description = "double-diaphragm forming of a UD preform onto the twisted plate (tied or coulomb interface)"
    params = [
        Param("h", 8.0, "mm", "element size over the preform and around it (grows to 2.5 h at the rim)",
              min=1.0, max=20.0),
        Param("rim_clearance", 5.0, "mm", "height of the clamped rim above the mould's highest point", min=0.0,
              min_inclusive=False),
        Param("diaphragm_thickness", 1.0, "mm", "thickness of each diaphragm", min=0.0, min_inclusive=False),
        Param("mu", (0.150904, 0.000813392), "MPa", "diaphragm Ogden moduli mu_i (Abaqus convention)", kind="floats"),
        Param("alpha", (3.0918, 0.81451), "", "diaphragm Ogden exponents alpha_i", kind="floats"),
        Param("preform_margin", 10.0, "mm", "preform extent beyond the part's edges (less than the platform)",
              min=0.0),
        Param("E1", 149.0, "MPa", "preform fibre modulus", min=0.0, min_inclusive=False),
        Param("E2", 10.0, "MPa", "preform transverse modulus", min=0.0, min_inclusive=False),
        Param("G12", 5.0, "MPa", "preform in-plane shear modulus", min=0.0, min_inclusive=False),
        Param("nu12", 0.0, "", "preform Poisson ratio", min=-1.0, max=1.0),
        Param("preform_thickness", 0.25, "mm", "preform thickness", min=0.0, min_inclusive=False),
        Param("degree", 1, "", "Lagrange degree of the stack's displacement (2: 4x the dofs, needed by bending; "
              "self-contact acts at the vertices; the coulomb interface is P1 only)", kind="int", choices=(1, 2)),
        Param("bending", False, "", "preform bending (Kirchhoff-Love, C0 interior penalty; docs/design.md 3.2): "
              "needs degree = 2 and interface = tied", kind="bool"),
        Param("bending_E1", 33.0, "MPa", "preform bending modulus along the fibres (Sun et al., the shell row): "
              "D11 = E1 t^3/12", min=0.0, min_inclusive=False),
        Param("bending_E2", 5.0, "MPa", "preform bending modulus across the fibres: D22 = E2 t^3/12 (D12 = 0, "
              "D66 = 1e-3 D22)", min=0.0, min_inclusive=False),
        Param("compression_factor", 1.0, "", "preform stiffness ratio in compression (fibres buckle)", min=0.0,
              min_inclusive=False, max=1.0),
        Param("wrinkling", "plain", "", "diaphragm membrane: plain Ogden, or tension-field relaxed (its tangent "
              "jumps at the wrinkling boundary: Newton cycles there)", kind="str", choices=("plain", "relaxed")),
        Param("compaction_pressure", 0.1, "MPa", "compaction pressure on both diaphragms", min=0.0,
              min_inclusive=False),
        Param("forming_pressure", 0.02, "MPa", "net forming pressure (compaction less the lower chamber's)",
              min=0.0, min_inclusive=False),
        Param("interface", "tied", "", "preform-diaphragm interface model: tied (no slip), or coulomb "
              "(regularised friction at the compaction pressure; dynamic driver)", kind="str",
              choices=("tied", "coulomb")),
        Param("friction", 0.52, "", "coulomb interface: diaphragm-preform friction coefficient", min=0.0),
        Param("slip_length", 0.05, "mm", "coulomb interface: slip at which friction reaches mu p (the "
              "regularisation; 0 would be exact Coulomb)", min=0.0, min_inclusive=False),
        Param("interface_stiffness", 10.0, "N/mm^3", "coulomb interface: penalty tying the preform's normal "
              "displacement to the stack's", min=0.0, min_inclusive=False),
        Param("driver", "dynamic", "", "solution driver: damped generalized-alpha pressure ramp, then the static "
              "equilibrium; or quasi-static (pressure, volume, pressure control)", kind="str",
              choices=("dynamic", "quasi-static")),
        Param("ramp_time", 1.0, "s", "dynamic driver: time over which the net pressure rises to the forming "
              "pressure", min=0.0, min_inclusive=False),
        # 50, not 100: at h = 8 and 4 mm the end state is one of two nearby static equilibria
        # (0.02 and 0.06 deg apart in the mean angle) whichever the step (8 mm: 25, 35, 50 one,
        # 100, 200 the other; 4 mm: 50, 200 one, 100 the other), and 50 takes 7-13 % fewer
        # Newton iterations at 16, 8 and 4 mm (docs/performance.md)
        Param("time_steps", 50, "", "dynamic driver: time steps over the ramp: the largest step is "
              "ramp_time / time_steps, in the hold too (a failing step is halved, down to 1/256 of it)",
              kind="int", min=1),
        Param("hold_time", 0.1, "s", "dynamic driver: the forming pressure held after the ramp before the static "
              "equilibrium is sought", min=0.0),
        Param("mass_damping", 300.0, "1/s", "dynamic driver: mass-proportional (Rayleigh) damping a_M", min=0.0),
        Param("diaphragm_density", 1.15e-9, "t/mm^3", "diaphragm density (dynamic driver)", min=0.0,
              min_inclusive=False),
        Param("preform_density", 1.55e-9, "t/mm^3", "preform density (dynamic driver)", min=0.0,
              min_inclusive=False),
        Param("overhang_stiffness", 0.0, "N/mm", "energy 1/2 k <-n_z>^2 per area of a stack that faces downwards "
              "(a fold turning over; tried before self-contact); experimental, 0: off", min=0.0),
        Param("self_contact", True, "", "node-to-node self-contact of the stack (keeps a diaphragm fold's walls "
              "from passing through each other)", kind="bool"),
        Param("self_contact_reach", 1.0, "", "self-contact distance as a multiple of the local node spacing "
              "(at least the stack's thickness)", min=0.0, min_inclusive=False),
        Param("self_contact_smoothing", 0.25, "", "length of the self-contact ramp's quadratic start, as a "
              "multiple of h (a smooth onset: the fold's walls meet without a jump in stiffness)", min=0.0),
        Param("tool", "analytic", "", "tool surface: analytic height field or the gmsh mesh", kind="str",
              choices=("analytic", "mesh")),
        Param("tool_table", 0.5, "mm", "tool=analytic: spacing of the grid the mould's height is tabulated on "
              "(tools.HermiteTable: 3e-9 mm on the part, 3.3e-3 mm at the region edges; 15x cheaper than the "
              "mould's own evaluation); 0: evaluate the mould itself", min=0.0, max=20.0),
        Param("contact_stiffness", 1.0, "N/mm^3", "penalty stiffness of the tool contact", min=0.0,
              min_inclusive=False),
        Param("contact_smoothing", 0.02, "mm", "smoothing length of the penalty ramp", min=0.0),
        Param("ramp_smoothing", 0.1, "mm", "dynamic driver: smoothing length of the tool and wall contacts "
              "while the pressure rises and is held, then contact_smoothing in the final equilibria "
              "(narrowed by factors of at most 4, an equilibrium each): a soft contact onset, fewer Newton "
              "iterations (0: contact_smoothing throughout)", min=0.0),
        Param("max_penetration", 1.0, "mm", "a step penetrating the tool deeper than this fails", min=0.0,
              min_inclusive=False),
        Param("newton_stagnation", 6, "", "dynamic driver: from this Newton iteration on (>= 3), a step whose "
              "residual is above its smallest of three or more iterations back is cut back "
              "(NonlinearProblem(stagnation); 0: only at the 15th)", kind="int", min=0),
        Param("dynamic_atol", 5e-2, "N", "dynamic driver: a time step's Newton solve has converged once the "
              "residual's 2-norm is below this (the final equilibria keep their own 1e-6 N: the reported state is a "
              "static equilibrium whatever dynamic_atol is)", min=0.0, min_inclusive=False, max=1.0),
        Param("contact_step_limit", 0.05, "mm", "a Newton step moves no node more than this deeper into the "
              "tool or a wall (contact.PenetrationLimit; 0: off)", min=0.0),
        Param("volume_control_from", 0.002, "MPa", "net pressure at which volume control takes over",
              min=0.0, min_inclusive=False),
        Param("volume_control_to", 0.006, "MPa", "net pressure at which pressure control resumes (the stack "
              "lies on the tool and floor: no limit point ahead)", min=0.0, min_inclusive=False),
        Param("volume_step", 0.1, "", "first volume step, as a fraction of the enclosed volume", min=0.0,
              min_inclusive=False, max=1.0),
        Param("history_every", 1, "", "store the diaphragm displacement every this many load steps", kind="int",
              min=1),
        Param("step_cooldown", 1, "", "dynamic driver: steps in a row without a cut-back before the step grows "
              "again (Dynamic.run(cooldown); 0: after every easy step)", kind="int", min=0),
        Param("reuse_lu", 1, "", "linear solver: old LU factors precondition flexible GMRES while it converges in this "
              "many iterations (0: a fresh LU at every Newton iterate; 1: in the forming runs a fresh LU and "
              "one direction from old factors in turn; NonlinearProblem(reuse_lu))", kind="int",
              min=0),
        Param("pictures", True, "", "write PNG pictures", kind="bool"),
        Param("fields", True, "", "write XDMF fields at every stored step", kind="bool"),
    ]

    # ------------------------------------------------------------------ input checks
    @staticmethod
    def check(v: dict):
        if v["newton_stagnation"] in (1, 2):
            raise ConfigError(f"parameter 'newton_stagnation': {v['newton_stagnation']} is below 3 (the test looks "
                              f"three iterations back); use 0 to switch it off")
        if v["interface"] == "coulomb" and v["driver"] != "dynamic":
            raise ConfigError("parameter 'interface': 'coulomb' needs driver = dynamic (friction is path-"
                              "dependent; the quasi-static driver's volume control is written for one field)")
        if v["driver"] == "dynamic" and v["ramp_smoothing"] > 0 and v["contact_smoothing"] == 0:
            raise ConfigError("parameter 'ramp_smoothing': a ramp smoothing narrowed for the final equilibrium "
                              "needs contact_smoothing > 0 (the forms are built with or without smoothing); "
                              "set ramp_smoothing = 0")
        if 0 < v["tool_table"] < 0.1:
            raise ConfigError(f"parameter 'tool_table': {v['tool_table']} mm is below 0.1 mm (the table of the "
                              "chamber would need more than 18 M nodes on every rank; 0.5 mm is exact to 3e-9 mm "
                              "on the part); 0 evaluates the mould itself")
        if v["bending"] and v["degree"] != 2:
            raise ConfigError("parameter 'bending': preform bending needs the curvature of a P2 stack: set "
                              "degree = 2 (with interface = tied) with bending = true")
        if v["degree"] == 2 and v["interface"] != "tied":
            raise ConfigError("parameter 'degree': the coulomb interface is P1 only: set interface = tied with "
                              "degree = 2")
        if v["forming_pressure"] > v["compaction_pressure"]:
            raise ConfigError(f"parameter 'forming_pressure': {v['forming_pressure']} MPa is larger than the "
                              f"compaction pressure {v['compaction_pressure']} MPa (the lower diaphragm would "
                              "be pushed off the preform)")
        try:
            Ogden(mu=v["mu"], alpha=v["alpha"], thickness=v["diaphragm_thickness"])
        except ValueError as err:
            raise ConfigError(f"diaphragm material (mu, alpha): {err}") from err
        try:
            FibreMembrane(E1=v["E1"], E2=v["E2"], G12=v["G12"], nu12=v["nu12"], thickness=v["preform_thickness"])
        except ValueError as err:
            raise ConfigError(f"preform material: {err}") from err
        if not v["volume_control_to"] > v["volume_control_from"]:
            raise ConfigError(f"parameter 'volume_control_to': {v['volume_control_to']} MPa must be above "
                              f"'volume_control_from' ({v['volume_control_from']} MPa)")
        plate = TwistedPlate()
        if not v["preform_margin"] < plate.platform_width:
            raise ConfigError(f"parameter 'preform_margin': {v['preform_margin']} mm reaches beyond the platform "
                              f"({plate.platform_width} mm): the preform would hang off the part's platform")
        outline = preform_outline(plate, v["preform_margin"])
        _, label = plate.evaluate(outline[:, 0], outline[:, 1])
        if np.any(label > PLATFORM):
            raise ConfigError(f"parameter 'preform_margin': {v['preform_margin']} mm puts the preform's corners "
                              "beyond the platform (its corners are rounded: keep the margin below about "
                              f"{plate.platform_width * 2 ** -0.25:.1f} mm)")
        xmin, xmax, ymin, ymax = plate.chamber_bounds
        if not (outline[:, 0].min() > xmin and outline[:, 0].max() < xmax
                and outline[:, 1].min() > ymin and outline[:, 1].max() < ymax):
            raise ConfigError("parameter 'preform_margin': the preform is larger than the diaphragms (chamber)")

    # ------------------------------------------------------------------ the run
    @staticmethod
    def run(v: dict, out):
        comm = out.comm
        plate = TwistedPlate()
        h = v["h"]
        t_d, t_p = v["diaphragm_thickness"], v["preform_thickness"]
        with out.stage("mesh"):
            outline = preform_outline(plate, v["preform_margin"])
            md = meshing.chamber_sheet(plate.chamber_bounds, outline, h, comm)
            xs, ys = np.meshgrid(np.linspace(*plate.chamber_bounds[:2], 401), np.linspace(*plate.chamber_bounds[2:], 401))
            top = float(plate.height(xs, ys).max())
            z_rim = top + v["rim_clearance"]
            offset = t_d + 0.5 * t_p
            if v["tool"] == "analytic":
                # the true distance within 1.5 mm of the offset surface (where contact acts; the
                # projected gap's gradient jumps where the mould's regions meet: Newton cycled there)
                base = GraphTool.from_mould(plate, name="twisted plate", distance_within=offset + EXACT_DISTANCE_WITHIN,
                                            table=v["tool_table"], comm=comm)
            else:
                base = MeshTool.from_meshdata(plate.build(comm, h))
            tool = Offset(base, offset, name="tool + lower diaphragm")
            # the lower chamber's walls below the rim: without them the stack's corners, hanging
            # between rim and floor, ballooned out of the chamber (150 mm at 0.0144 MPa, measured).
            # One penalty per wall (not a union: a node pressed into a corner feels both, and no
            # normal jumps between them)
            xmin, xmax, ymin, ymax = plate.chamber_bounds
            walls = [Plane((xmin, 0, 0), (1, 0, 0), "wall x-"), Plane((xmax, 0, 0), (-1, 0, 0), "wall x+"),
                     Plane((0, ymin, 0), (0, 1, 0), "wall y-"), Plane((0, ymax, 0), (0, -1, 0), "wall y+")]
        mesh = md.mesh
        preform_tag = md.names["inset"]
        # UD along the span (y); bending's curvature needs a P2 displacement
        sheet = Sheet(mesh, degree=v["degree"], fibre=math.pi / 2)
        # the preform's region as a cell indicator (one measure for every term: dolfinx 0.9 wants
        # all cell integrals of a form to share their subdomain data)
        in_preform = dolfinx.fem.Function(compat.function_space(mesh, "DG", 0), name="preform")
        in_preform.x.array[md.cell_tags.indices[md.cell_tags.values == preform_tag]] = 1.0
        in_preform.x.scatter_forward()
        # both diaphragms, tied: one sheet of twice the thickness
        diaphragms = Ogden(mu=v["mu"], alpha=v["alpha"], thickness=2 * t_d, relaxed=v["wrinkling"] == "relaxed")
        preform = FibreMembrane(E1=v["E1"], E2=v["E2"], G12=v["G12"], nu12=v["nu12"], thickness=t_p,
                                compression_factor=v["compression_factor"])
        coulomb = v["interface"] == "coulomb"
        # coulomb: the preform slips on the stack by w, one unknown U = (u, w) (``LayeredSheet``);
        # tied: the preform moves with the stack
        layered = LayeredSheet(sheet) if coulomb else None
        u_preform = layered.layer_displacement() if coulomb else None
        energy = (diaphragms.energy(sheet) + in_preform * preform.energy(sheet, u=u_preform)) * sheet.dx
        bending = None
        if v["bending"]:  # on the preform's cells and its interior facets (its edge is free)
            bending = OrthotropicBending.from_plies(E1=v["bending_E1"], E2=v["bending_E2"], thickness=t_p) \
                .energy_form(sheet, region=in_preform)
            energy += bending
        if v["overhang_stiffness"] > 0:
            # experimental, off by default: the stack drapes a height field from above, so almost
            # nothing of it faces downwards; a fold of the diaphragms that turns over (no self-contact)
            # does. At k = 10 N/mm it pushed the stack into the y- wall at a chamber corner instead
            # (h = 8 mm, 2 ranks, 0.013 MPa: a legit stack bulging against a wall overhangs a little)
            k_o = dolfinx.fem.Constant(mesh, PETSc.ScalarType(v["overhang_stiffness"]))
            energy += sheet.overhang_energy(k_o) * sheet.dx
        p = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
        vt = layered.v if coulomb else ufl.TestFunction(sheet.V)
        contact = PenaltyContact(sheet, tool, v["contact_stiffness"], smoothing=v["contact_smoothing"])
        wall_contacts = [PenaltyContact(sheet, w, v["contact_stiffness"], smoothing=v["contact_smoothing"])
                         for w in walls]
        contacts = [contact, *wall_contacts]
        self_contact = None
        if v["self_contact"]:
            # a diaphragm fold's walls must not pass through each other: without this the net
            # pressure inflated the inverted pocket and the fold toppled over the part (measured)
            self_contact = SelfContact(sheet, v["contact_stiffness"], reach=v["self_contact_reach"],
                                       thickness=2 * t_d + t_p, smoothing=v["self_contact_smoothing"] * h)
        # P1: all contacts as one node-wise term (the same residual and tangent; the penalty ramps
        # evaluated once per node, not in the kernels: ``NodalContacts``); P2: each its own form
        nodal = NodalContacts(contacts, self_contact) if sheet.degree == 1 else None
        if nodal is not None:
            contact_terms = nodal.residual(vt)
        else:
            contact_terms = sum((c.residual(vt) for c in contacts[1:]), contacts[0].residual(vt))
            if self_contact is not None:
                contact_terms += self_contact.residual(vt)

        def update_contacts(u):
            if coulomb:  # u is U: the contacts read the stack's part
                layered.sync()
                u = sheet.u
            if nodal is not None:
                nodal.update(u)
                return
            for c in contacts:
                c.update(u)
            if self_contact is not None:
                self_contact.update(u)

        # the exact tangent of the self-contact pairs (their coupling, outside the mesh's sparsity)
        pair_terms = None if self_contact is None else self_contact.add_jacobian
        # a Newton step moved free nodes deep into the tool, and Newton spent iterations pulling
        # them back (h = 16 mm: 1192 Newton iterations against 1539 without, measured)
        limiter = PenetrationLimit(contacts, v["contact_step_limit"], block_size=6 if coulomb else 3) \
            if v["contact_step_limit"] > 0 else None

        # the net pressure pushes down (-N0): the upper chamber's pressure exceeds the lower's
        residual = ufl.derivative(energy, sheet.u, vt) - sheet.pressure_virtual_work(-p, vt) + contact_terms
        rim = md.facet_tags.indices[md.facet_tags.values == md.names["rim"]]
        sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], np.full_like(x[0], z_rim)]))
        friction = None
        if coulomb:
            friction, interface_terms = _coulomb_interface(v, layered, in_preform)
            residual = layered.on_unknown(residual + ufl.derivative(energy, layered.slip, layered.v_slip)
                                          + interface_terms)
            bcs = [layered.clamp(rim, np.array([0.0, 0.0, z_rim])),
                   *layered.fix_slip(layered.nodes_off(in_preform))]
            layered.set_displacement(sheet.u.x.array)
            unknown, test, body = layered.u, layered.test, layered
            if self_contact is not None:
                self_contact.block_size = 6  # its couplings go into the tangent of U
        else:
            bcs = [sheet.clamp(rim, np.array([0.0, 0.0, z_rim]))]
            unknown, test, body = sheet.u, vt, sheet
        update_contacts(unknown)

        ncell = mesh.topology.index_map(2).size_global
        dofs = compat.num_global_dofs(sheet.V)
        dof_count = {"stack (diaphragms + preform, tied)": dofs} if not coulomb else \
            {"stack (diaphragms)": dofs, "preform slip (coulomb)": dofs}
        out.summary.update(scene=TwistedPlateForming.name, parameters=v, h=h, rim_height_mm=z_rim,
                           mould_top_mm=top, cells=ncell, dofs=dof_count, steps=[])
        out.write_summary()

        pmax = v["forming_pressure"]

        def set_load(t):
            p.value = pmax * t

        options = {**LINEAR_SOLVERS["lu"], "snes_linesearch_type": "basic", "snes_max_it": 25}
        stack_checks = all_checks(sheet.degeneracy_check(),
                                  *(c.penetration_check(v["max_penetration"]) for c in contacts),
                                  _below_rim_check(sheet.u, z_rim + 0.5 * h))

        def checks(u):
            if coulomb:
                layered.sync()
            return stack_checks(sheet.u)

        p_switch = min(v["volume_control_from"], pmax)
        with out.stage("compile"):
            driver = QuasiStatic(residual, unknown, bcs, set_load, options=options, prefix="forming_",
                                 update=update_contacts, check=checks,
                                 describe=lambda t: f"net pressure {pmax * t:.4g} MPa (t = {t:.4g})",
                                 load_level=lambda t: pmax * t, dt0=0.25 * p_switch / pmax,
                                 dt_max=0.5 * p_switch / pmax, dt_min=1e-3 * p_switch / pmax,
                                 t_end=p_switch / pmax, c0="auto", first_increment=1.0, rtol=1e-7,
                                 atol=1e-6,  # N: the differenced contact direction carries ~1e-7 of noise
                                 max_step=0.5 * h, jacobian_terms=pair_terms, reuse_lu=v["reuse_lu"],
                                 step_limiter=limiter)
            # volume control: the enclosed volume under the rim plane is the load, the pressure
            # its multiplier (pushing along +n; the forming pressure pushes down: -p)
            volume = None
            if v["driver"] == "quasi-static":
                volume = VolumeControl(sheet, energy, bcs, x0=(0.0, 0.0, z_rim), prefix="forming_volume_",
                                       residual_terms=contact_terms, update=update_contacts, check=checks,
                                       rtol=1e-7, atol=1e-5, max_it=25)
            enclosed = compat.form(sheet.enclosed_volume((0.0, 0.0, z_rim)))
            if v["driver"] == "dynamic":
                # mass per reference area: both diaphragms everywhere, the preform on its region
                rho_a = 2 * t_d * v["diaphragm_density"] + in_preform * t_p * v["preform_density"]
                if coulomb:  # the slip carries the preform's mass (lumped: no coupling to the stack's)
                    rho_p = in_preform * t_p * v["preform_density"]
                    rho_a = ufl.diag(ufl.as_vector([rho_a] * 3 + [rho_p] * 3))
                dynamic = Dynamic(body, residual, test, bcs, rho_a, v["ramp_time"] / v["time_steps"],
                                  # P2 (bending): a consistent mass (the vertex rule gives mid-side nodes none)
                                  rho_inf=0.5, lumped=sheet.degree == 1, rayleigh=(v["mass_damping"], 0.0),
                                  # the last state: the velocity carried landing nodes into the
                                  # tool (h = 8 mm: 1563 Newton iterations against 982, measured)
                                  predictor="displacement",
                                  max_step=0.5 * h, jacobian_terms=pair_terms, reuse_lu=v["reuse_lu"],
                                  step_limiter=limiter, prefix="forming_dynamic_", update=update_contacts,
                                  check=checks,
                                  # a Newton solve that cycles (from the sixth iteration on, |F| above its
                                  # smallest of three or more iterations back) is cut back there, not at the
                                  # 15th (h = 4 mm: ~17 % of all iterations were spent after that point in
                                  # failed attempts, measured)
                                  stagnation=v["newton_stagnation"] or None,
                                  # a step not converged in 15 iterations is better halved. The
                                  # tolerance (``dynamic_atol``) is loose: a time step's residual is a
                                  # transient imbalance that the next steps carry, and the final
                                  # equilibria are held to 1e-6 N (docs/performance.md, section 2.4)
                                  options={**options, "snes_atol": v["dynamic_atol"], "snes_rtol": 1e-9,
                                           "snes_max_it": 15})
                dynamic.current_kinetic_energy()  # its form compiled here, in the compile stage

        # output: fields on P1, the diaphragm history in one binary file
        u_out = post.nodal(sheet.u, mesh, (3,), name="displacement")
        fibre_expr = sheet.fibre(u_preform)  # the preform's: with coulomb, of u + w
        fibre_out = post.nodal(fibre_expr, mesh, (3,), name="fibre_direction")
        fibre_interp = compat.expression(fibre_expr, fibre_out.function_space)
        history = BinaryHistory(out, "diaphragm_history",
                                "displacement (mm) of the diaphragms' nodes, ordered by the input node index "
                                "of the chamber mesh; one frame per stored step")
        on_part = _preform_cells(md, preform_tag)

        slip_out = post.nodal(layered.slip, mesh, (3,), name="preform_slip") if coulomb else None

        # the last converged state (the start until a step converges): what a failed run reports
        converged = {"u": unknown.x.array.copy(), "stage": "start", "step": 0, "pressure": 0.0}

        def record(stage, pressure, its, cutbacks, wall, **extra):
            converged.update(u=unknown.x.array.copy(), stage=stage, step=len(out.summary["steps"]) + 1,
                             pressure=pressure)
            if coulomb:  # the converged U: the stack and the slip, and the friction's history
                layered.sync()
                friction.commit()
                extra["preform_slip_max_mm"] = _max_norm(layered.slip)
            if self_contact is not None:
                extra["self_contact_nodes"] = self_contact.nodes_in_contact()
            out.summary["steps"].append({"stage": stage, "net_pressure_MPa": pressure, "newton_iterations": its,
                                         "cutbacks": cutbacks, "wall_time_s": wall,
                                         "enclosed_volume_mm3": comm.allreduce(
                                             dolfinx.fem.assemble_scalar(enclosed), op=MPI.SUM), **extra})
            k = len(out.summary["steps"])
            if k % v["history_every"] == 0 or pressure >= pmax * (1 - 1e-9):
                u_out.interpolate(sheet.u)
                history.append(pressure, post.gather_vertex_values(u_out))
                if v["fields"]:
                    fibre_out.interpolate(fibre_interp)
                    pc, gap = contact.output_fields()
                    # XDMF time = the step number (pressures repeat: the dynamic run's last step and
                    # the equilibrium after it); the step's pressure and time are in summary.json
                    extra_fields = [] if self_contact is None else [self_contact.output_fields()]
                    if coulomb:
                        slip_out.interpolate(layered.slip)
                        extra_fields.append(slip_out)
                    out.write_fields("forming", [u_out, fibre_out, pc, gap, *extra_fields], float(k))
            out.summary["diaphragm_history"] = {"file": history.bin.name, "frames": len(history.times),
                                                "write_time_s": history.write_time}
            out.write_summary()
            log.info("forming step %d (%s): net pressure %.5g MPa, %d Newton iterations, %.1f s", k, stage,
                     pressure, its, wall)

        def on_pressure_step(t, its):
            rec = driver.history[-1]
            record("pressure", pmax * t, its, rec.cutbacks, rec.wall_time, regularisation=rec.regularisation_initial,
                   final_newton_iterations=rec.final_newton_iterations)

        failure = None
        with out.stage("solve"):
            t0 = time.perf_counter()
            try:
                if v["driver"] == "dynamic":
                    _dynamic_forming(v, dynamic, driver, contacts, set_load, record)
                else:
                    _quasi_static_forming(v, driver, volume, contact, set_load, record, on_pressure_step, p_switch)
            except Exception as err:  # a solve that failed, or anything else (a PETSc error, a bug)
                # the last converged state's figures and pictures are written below (marked), then
                # the failure is raised (status "failed"); a SolverError gains where it happened
                where = (f"forming failed after step {converged['step']} ({converged['stage']}, net pressure "
                         f"{converged['pressure']:.5g} MPa)")
                failure = err
                if isinstance(err, SolverError):
                    failure = SolverError(f"{where}: {err}")
                    failure.__cause__ = err
                out.summary["failed_after"] = {"step": converged["step"], "stage": converged["stage"],
                                               "net_pressure_MPa": converged["pressure"]}
                unknown.x.array[:] = converged["u"]
                unknown.x.scatter_forward()
                update_contacts(unknown)
            solve_time = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        steps = out.summary["steps"]
        out.summary["load_steps"] = len(steps)
        out.summary["newton_iterations"] = sum(r["newton_iterations"] for r in steps)
        out.summary["cutbacks"] = sum(r["cutbacks"] for r in steps)
        out.summary["solve_time_s"] = solve_time
        if v["driver"] == "dynamic":
            out.summary["last_resort_steps"] = dynamic.last_resorts  # smallest steps retried with 2x Newton
        # the linear algebra of the Newton solves (volume control's bordered solves not counted):
        # LU factorisations and the GMRES iterations they preconditioned
        problems = [driver.problem] + ([dynamic.problem] if v["driver"] == "dynamic" else [])
        # the Newton iterations of the driver's problems, those of failed attempts (cut back) included;
        # a dynamic step's ``newton_iterations`` counts its converged attempt only (volume control's
        # bordered solves: in the steps' counts, not here)
        out.summary["newton_iterations_all"] = sum(pr.newton_iterations for pr in problems)
        out.summary["lu_factorisations"] = sum(pr.factorisations for pr in problems)
        if limiter is not None:  # node updates shortened by contact_step_limit, all ranks
            out.summary["contact_limited_node_steps"] = comm.allreduce(limiter.limited, op=MPI.SUM)
        if v["driver"] == "dynamic":  # Newton solves stopped by the stagnation test (then cut back)
            out.summary["newton_stagnated"] = dynamic.problem.stagnated
        out.summary["linear_iterations"] = sum(pr.linear_iterations for pr in problems)

        with out.stage("evaluate"):
            out.summary["formed"] = _formed_figures(plate, sheet, contact, on_part, t_d + 0.5 * t_p, u=u_preform)
            if coulomb:
                slid = friction.accumulated_slip  # DG1, per cell vertex
                wn = post.cellwise(abs(ufl.dot(layered.slip, sheet.normal())), mesh)  # the tie's residue
                ncl = mesh.topology.index_map(2).size_local
                out.summary["formed"]["preform_slip"] = {
                    "max_mm": _max_norm(layered.slip),
                    "normal_max_mm": mesh.comm.allreduce(float(wn.x.array[:ncl].max()) if ncl else 0.0,
                                                         op=MPI.MAX),
                    "accumulated_max_mm": mesh.comm.allreduce(float(slid.x.array.max()) if len(slid.x.array)
                                                              else 0.0, op=MPI.MAX)}
            out.summary["formed"]["max_wall_penetration_mm"] = max(c.max_penetration() for c in wall_contacts)
            if bending is not None:  # N mm = mJ
                out.summary["formed"]["preform_bending_energy_mJ"] = comm.allreduce(
                    dolfinx.fem.assemble_scalar(compat.form(bending)), op=MPI.SUM)
            if self_contact is not None:
                out.summary["formed"]["self_contact"] = {"nodes": self_contact.nodes_in_contact(),
                                                         "max_pressure_MPa": self_contact.max_overlap(),
                                                         "region_mm": self_contact.region()}
            if failure is not None:
                last = steps[-1]["net_pressure_MPa"] if steps else 0.0
                out.summary["formed"]["state"] = f"the last converged step (net pressure {last:.5g} MPa): the run failed"
            # the formed preform for ParaView (fibre angle and direction per cell) and CAD (STL)
            angle_out = _fibre_angle_cells(plate, sheet, on_part, u=u_preform)
            direction_out = post.cellwise(sheet.fibre(u_preform), mesh, "fibre_direction")
            formed_u = post.nodal(u_preform, mesh, (3,)) if coulomb else sheet.u
            points, triangles, cell_data = post.gather_surface(formed_u, on_part, [angle_out, direction_out])
            out.write_surface("formed_preform", points, triangles, cell_data)
            from ..io import read_history

            start = time.perf_counter()
            if comm.rank == 0:
                read_history(history.header)
            out.summary["diaphragm_history"]["read_time_s"] = comm.bcast(time.perf_counter() - start, root=0)
        out.write_summary()

        if v["pictures"]:
            with out.stage("pictures"):
                when = "" if failure is None else f" (failed: last converged step, {steps[-1]['net_pressure_MPa']:.4g} MPa)" \
                    if steps else " (failed before the first step)"
                angle = _fibre_angle_cells(plate, sheet, on_part, u=u_preform)
                plot.surface(out.path("formed_fibre_angle.png"), sheet.u, angle, "fibre angle to the span (deg)",
                             title="formed stack, the preform coloured by its fibre angle" + when, cmap="coolwarm",
                             elev=35, azim=-125)
                stretch = post.cellwise(post.max_principal_stretch(sheet.C()), mesh, "max_stretch")
                plot.surface(out.path("diaphragm_stretch.png"), sheet.u, stretch, "largest principal stretch",
                             title="diaphragm stretch after forming" + when, elev=35, azim=-125)
        driver.destroy()
        if volume is not None:
            volume.destroy()
        if v["driver"] == "dynamic":
            dynamic.problem.destroy()
        if failure is not None:
            raise failure
        return out.summary


def _quasi_static_forming(v, driver, volume, contact, set_load, record, on_pressure_step, p_switch):
    """Driver ``quasi-static``: pressure control, volume control, pressure control (module docstring)."""
    sheet_u = driver.u
    pmax = v["forming_pressure"]
    # 1. pressure control while the stack is far from its limit pressure
    driver.run(on_pressure_step, converged_start=sheet_u.x.array.copy())
    # 2. volume control through the soft range (an inflated Ogden sheet's p(V) is nearly
    #    flat there: a limit point under pressure control) until the pressure reaches pmax
    p_back = max(min(v["volume_control_to"], pmax), p_switch)
    contact.curvature = True  # the stack is taut now: the full contact tangent
    if p_back > p_switch:
        # the volume falls (the stack goes down) and the pressure, pushing along +n, to -p_back
        volume.p.value = -p_switch
        volume.ramp_to_pressure(-p_back, -v["volume_step"],
                                lambda V, p, its, cut, wall: record("volume", -p, its, cut, wall))
    # 3. on to pmax under pressure control from the last volume state
    t_last = min(-volume.pressure / pmax, 1.0) if p_back > p_switch else p_switch / pmax
    if t_last < 1.0 - 1e-12:
        # dt_min: a stall (see the README) is reported after Delta p = 1e-4 MPa, not hours later
        driver.t0, driver.t_end, driver.dt0, driver.dt_max = t_last, 1.0, 0.05, 0.25
        driver.dt_min = 0.005
        set_load(t_last)
        driver.history.clear()
        driver.run(on_pressure_step, converged_start=sheet_u.x.array.copy())


def _dynamic_forming(v, dynamic, driver, contacts, set_load, record):
    """Driver ``dynamic``: the net pressure ramped linearly over ``ramp_time`` from rest
    (generalized-alpha, rho_inf = 0.5, lumped mass, mass damping), held for ``hold_time``,
    then the static equilibrium at the forming pressure from the last dynamic state
    (``QuasiStatic.equilibrate``): the reported end state is a static equilibrium whatever
    the inertia did on the way. With ``ramp_smoothing`` the tool and wall contacts ramp with
    that smoothing length; the final equilibria narrow it to ``contact_smoothing`` by
    factors of at most ``_NARROWING`` (an equilibrium each), so the end state is that of
    ``contact_smoothing`` whatever the ramp used."""
    T, n, pmax = v["ramp_time"], v["time_steps"], v["forming_pressure"]
    contacts[0].curvature = True
    eps, eps_end = v["ramp_smoothing"], v["contact_smoothing"]
    # the contacts whose smoothing changes (none without ramp_smoothing)
    smoothed = contacts if eps > 0 else []
    for c in smoothed:
        c.smoothing = eps

    def recorder(stage):
        def on_step(t, its, cut, wall):
            record(stage, pmax * min(t / T, 1.0), its, cut, wall, time_s=t,
                   kinetic_energy_mJ=dynamic.current_kinetic_energy(), contact_smoothing_mm=contacts[0].smoothing)
        return on_step

    # dt_min: a fold of the diaphragms toppling at h = 4 mm needed steps below dt_max/64 (measured)
    dt_min = T / n / 256
    # a step that had to be cut back was near the largest that converges: grown at once, it failed
    # again (h = 8 mm: 644 Newton iterations with a cooldown of 1 step against 713, measured)
    dynamic.run(T, T / n, lambda t: set_load(min(t / T, 1.0)), recorder("dynamic"), dt_min=dt_min,
                cooldown=v["step_cooldown"])
    if v["hold_time"] > 0:  # the forming pressure held: the motion the ramp left dies out
        dynamic.run(T + v["hold_time"], T / n, lambda t: set_load(1.0), recorder("hold"), dt_min=dt_min,
                    cooldown=v["step_cooldown"])
    # the smoothing lengths of the final equilibria: eps narrowed geometrically to eps_end
    stages = [eps_end]
    if eps > eps_end:
        m = max(1, int(np.ceil(np.log(eps / eps_end) / np.log(_NARROWING) - 1e-9)))
        stages = [eps * (eps_end / eps) ** (i / m) for i in range(1, m + 1)]
        stages[-1] = eps_end
    for eps_i in stages:
        eps_before = contacts[0].smoothing
        for c in smoothed:  # (the driver refreshes the contacts' linearisation before its first residual)
            c.smoothing = eps_i
        try:
            rec = driver.equilibrate(1.0)
        except SolverError:
            for c in smoothed:  # the last converged state's smoothing, for its figures
                c.smoothing = eps_before
            raise
        record("equilibrium", pmax, rec.newton_iterations, 0, rec.wall_time, pseudo_steps=rec.pseudo_steps,
               final_newton_iterations=rec.final_newton_iterations, contact_smoothing_mm=contacts[0].smoothing)


#: the largest factor by which the final equilibria of ``_dynamic_forming`` narrow the smoothing
_NARROWING = 4.0


def _coulomb_interface(v, layered, in_preform):
    """The ``coulomb`` interface on the preform's region: (CoulombFriction, residual terms).

    The slip w of the preform on the stack: its normal part w . n (n the stack's current normal)
    tied by the penalty energy k_n/2 (w . n)^2, its tangential part resisted by regularised
    Coulomb friction (``CoulombFriction``) at the normal pressure of the compaction on both of
    the preform's faces, 2 p_c (each diaphragm presses it with about p_c: the chambers' pressures
    differ by the forming pressure only), so the friction stress saturates at 2 mu p_c. Terms in
    the sheet's displacement, the slip and their test functions (``LayeredSheet``)."""
    sheet, w = layered.sheet, layered.slip
    mesh = sheet.mesh
    dxv = ufl.dx(domain=mesh, metadata={"quadrature_degree": 1, "quadrature_rule": "vertex"})
    n = sheet.normal()
    k_n = dolfinx.fem.Constant(mesh, PETSc.ScalarType(v["interface_stiffness"]))
    tie = 0.5 * k_n * in_preform * ufl.dot(w, n) ** 2 * dxv
    terms = ufl.derivative(tie, sheet.u, layered.v) + ufl.derivative(tie, w, layered.v_slip)
    p_c = dolfinx.fem.Constant(mesh, PETSc.ScalarType(v["compaction_pressure"]))
    friction = CoulombFriction(w, n, 2.0 * p_c * in_preform, v["friction"], v["slip_length"], dx=dxv,
                               mesh=mesh, degree=1)
    return friction, terms + friction.residual(layered.v_slip)


def _max_norm(f) -> float:
    """The largest nodal |f| of a 3-vector Function over all ranks."""
    n = f.function_space.dofmap.index_map.size_local
    a = f.x.array.reshape(-1, 3)[:n]
    return f.function_space.mesh.comm.allreduce(float(np.linalg.norm(a, axis=1).max()) if n else 0.0, op=MPI.MAX)


def _below_rim_check(u, z_max):
    """A ``check(u)``: the stack must stay below the rim (it starts flat at the rim and is pushed
    down). A membrane without self-contact can fold over on itself; the net pressure then inflates
    the inverted pocket upwards (measured with ``self_contact=false``: a fold of the diaphragms
    between the part and the x+ wall toppled over the part, at h = 4 mm with plain diaphragms and
    at h = 8 mm with tension-field ones, nodes up to 200 mm high, the kinetic energy rising
    without bound)."""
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


def _preform_cells(md, tag):
    ct = md.cell_tags
    n = md.mesh.topology.index_map(2).size_local
    cells = ct.indices[ct.values == tag]
    return cells[cells < n]


def _cell_data(sheet, u=None):
    """Cell-midpoint position (n, 3) and formed fibre (n, 3) of the owned cells (at the sheet's
    displacement, or ``u``: the preform's with the coulomb interface)."""
    mesh = sheet.mesh
    pos = post.cellwise(sheet.position(u), mesh)
    fib = post.cellwise(sheet.fibre(u), mesh)
    n = mesh.topology.index_map(2).size_local
    return pos.x.array.reshape(-1, 3)[:n], fib.x.array.reshape(-1, 3)[:n]


def _fibre_angle_cells(plate, sheet, preform_cells, u=None):
    """DG0 fibre angle (deg) on the preform cells over the part and platform, NaN elsewhere (the
    pictures draw NaN cells grey). Before, every cell with a region label <= 1 had an angle: the
    diaphragm cells pressed a little beyond the chamber walls (label OUTSIDE = -1) too, with
    angles of +-180 deg that set the colour range."""
    mesh = sheet.mesh
    V0 = compat.function_space(mesh, "DG", 0)
    f = dolfinx.fem.Function(V0, name="fibre_angle")
    x, a = _cell_data(sheet, u)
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


def _part_coverage(plate, sheet, preform_cells, u=None, n: int = 48) -> float:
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


def _formed_figures(plate, sheet, contact, preform_cells, offset, u=None):
    """Conformity and fibre-angle figures over the part region (all ranks); ``u``: the preform's
    displacement where it is not the sheet's (the coulomb interface)."""
    comm = sheet.mesh.comm
    x, a = _cell_data(sheet, u)
    x, a = x[preform_cells], a[preform_cells]
    _, label = plate.evaluate(x[:, 0], x[:, 1])
    on = label == PART
    # distance of the preform's mid-surface to the part surface, less the layers below it
    if on.any():
        eta, s, _ = plate.inverse(x[on, 0], x[on, 1])
        # the foot point below and one Newton-free correction along the normal: |x - X(eta,s)| n-projected
        X = plate.point(eta, s)
        nrm = plate.normal(eta, s)
        d = np.sum((x[on] - X) * nrm, axis=1) - offset
        ang = fibre_angle_deg(plate, x[on], a[on])
    else:
        d = ang = np.zeros(0)
    def red(vals, op, empty):
        neutral = -math.inf if op is np.max else math.inf  # a rank without part cells must not count
        r = comm.allreduce(float(op(vals)) if len(vals) else neutral, op={np.max: MPI.MAX, np.min: MPI.MIN}[op])
        return r if math.isfinite(r) else empty
    count = comm.allreduce(len(d), op=MPI.SUM)
    mean_d = comm.allreduce(float(np.abs(d).sum()), op=MPI.SUM) / max(count, 1)
    mean_a = comm.allreduce(float(ang.sum()), op=MPI.SUM) / max(count, 1)
    mean_abs_a = comm.allreduce(float(np.abs(ang).sum()), op=MPI.SUM) / max(count, 1)
    var_a = comm.allreduce(float(((ang - mean_a) ** 2).sum()), op=MPI.SUM) / max(count, 1)
    return {
        "part_cells": count,
        "part_coverage": _part_coverage(plate, sheet, preform_cells, u),
        "distance_to_part_max_mm": red(np.abs(d), np.max, 0.0),
        "distance_to_part_mean_mm": mean_d,
        "max_penetration_mm": contact.max_penetration(),
        "max_penetration_part_mm": contact.max_penetration(
            where=lambda p: plate.evaluate(p[:, 0], p[:, 1])[1] == PART),
        "fibre_angle_deg": {"mean": mean_a, "mean_abs": mean_abs_a, "std": math.sqrt(var_a),
                            "min": red(ang, np.min, 0.0), "max": red(ang, np.max, 0.0)},
    }
