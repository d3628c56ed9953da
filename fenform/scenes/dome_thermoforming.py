"""Scene ``dome-thermoforming``: a hot UD thermoplastic blank pressed between a male dome and a
female mould closing at a prescribed speed (Haanappel et al.; docs/design.md section 15).

The blank: a disc of ``blank_diameter`` (217.5 mm) of plies at ``layup`` (degrees from x)
(``laminate.PlyStack``: the plies' viscous membranes, IFRM, and their bending about their own
mid-surfaces), flat at rest on the dome's pole at the start, under ``gravity``. With
``interface = tied`` the plies move as one mid-surface; with ``sliding`` each ply has its own
displacement (``kinematics.StackedSheets``) and neighbouring plies meet at a
``contact.PlyInterface``: penalty contact (``interface_stiffness``), adhesion (``adhesion`` up to
``adhesion_reach``) and the resin film's viscous friction (``film_viscosity``,
``film_thickness``), with slips of tens of mm. The male acts on the lowest ply, the female on the
highest; inside the holders the plies are tied to each other (``HOLDER_TIE``). The tools: the male ``tools.Dome`` (``dome_radius``, ``dome_height``,
``dome_fillet``) at rest; the female, the male's complement grown by the stack's thickness
(``tools.Inverted``, ``tools.Offset``), moved down along z at ``speed`` (``tools.Translated``)
from ``start_distance`` to ``final_distance``, the distance between the tools beyond the stack's
thickness (0: closed). Both act on the stack's mid-surface by penalty contact
(``contact_stiffness``, the paper's "1.0 MPa" read as MPa per mm of penetration) and a resin
film's viscous friction where they touch (``contact.ViscousFriction.on_tool``, relative to the
tool's own motion, faded in over ``film_gate`` of gap: its stiffness per step, 10 N/mm^3 at
0.01 s, switched on within the contact's 0.02 mm ramp instead, takes four times the steps where
the sagging rim lands on the base).

Four blank holders (``holder_angles``), each the cells within ``holder_radius`` of a point on
the rim, are rigid bodies free to move in the blank's plane (a stiff isotropic membrane and
bending patch; the paper couples their nodes into one rigid body each) and carry the blank: a
spring (``holder_support``) holds each at its support's height, which stays level until the
female's flange comes down to it and then rides with the flange. The tools and holders exert no
net in-plane force or torque about the axis (for a lay-up symmetric about x and y), so the
blank's in-plane rigid motion is fixed with little reaction: the vertex nearest the centre (on
the pole, where the blank hardly moves in its plane) is held in x and y, the rim's vertex at
(R, 0), inside the first holder, in y.

Every step is an implicit (backward-Euler) time step of the viscous stack, with the blank's
inertia (``inertia``; m = rho t per reference area, the potential m/(2 dt^2) |u - u_n - dt v_n|^2):
set A's plies, whose fibres carry little compression (``compression_factor``), hold nothing
against gravity between the holders, and without inertia they would fall as fast as any drag
let them. It also gives the flat blank's first Newton steps an out-of-plane stiffness m/dt^2,
which the flat membrane's own tangent lacks. An optional drag on the velocity (``drag``,
N s/mm^3) may be added.

At each distance of ``snapshots`` the run writes ``snapshot_<d>mm.vtu`` (per ply the fibre's
top-view angle, the intra-ply shear angle and the fibre strain; the out-of-plane deviation from
the smoothed surface; the holders; the contact pressure) and the figures of ``summary.json``:
wrinkles (``wrinkles.wrinkles``: count, amplitude, crest angles from the holders, folded
triangles), the footprint's radius r(theta) and its Fourier modes
(``wrinkles.footprint_modes``), the plies' shear and fibre strain ranges. Every step records
the vertical forces on the blank (male, female, holders, film, inertia and drag), the tools'
penetration, and how far from the axis the blank touches the male (``male_touch_radius_mm``:
nodes within twice the film's gate of it; beyond the dome's foot, dome_radius + dome_fillet,
the blank has reached the base plane). A run that fails writes its last converged state as ``last.vtu``.
"""

from __future__ import annotations

import logging
import time

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, meshing, plot, post, wrinkles
from ..bending import OrthotropicBending
from ..config import ConfigError, Param
from ..continuation import point_constraints
from ..contact import PenaltyContact, PlyInterface, ViscousFriction, all_checks
from ..kinematics import Sheet, StackedSheets
from ..laminate import PlyStack
from ..materials import Ogden, ViscousFibreFluid
from ..solvers import LoadStepper, NonlinearProblem, PlyBlocks, SolverError
from ..tools import Dome, Inverted, Offset, Translated

log = logging.getLogger("fenform")

#: Haanappel et al.'s two viscosity sets (eta_T, eta_L in MPa s)
VISCOSITY_SETS = {"A": (0.004, 0.006), "B": (0.3, 0.3)}
#: the penalty (N/mm^3) tying a sliding stack's plies to each other inside the holders, which grip the stack
HOLDER_TIE = 100.0


class DomeThermoforming:
    name = "dome-thermoforming"
    description = "a UD thermoplastic stack (tied or sliding plies) pressed between a male dome and a closing female mould"
    params = [
        Param("layup", (0.0, 90.0), "deg", "the plies' fibre angles from the x axis, bottom to top", kind="floats"),
        Param("viscosity", "A", "", "viscosity set: A (eta_T 4, eta_L 6 kPa s) or B (300, 300 kPa s)", kind="str",
              choices=tuple(VISCOSITY_SETS)),
        Param("ply_thickness", 0.14, "mm", "thickness of one ply", min=0.0, min_inclusive=False),
        Param("E_fibre", 1000.0, "MPa", "the stiff elastic fibre term holding the fibres' length", min=0.0,
              min_inclusive=False),
        Param("compression_factor", 0.02, "", "the fibre term's modulus in compression, as a fraction of E_fibre",
              min=0.0, min_inclusive=False, max=1.0),
        Param("h", 16.0, "mm", "element size of the blank (P2)", min=1.0, max=30.0),
        Param("blank_diameter", 217.5, "mm", "diameter of the circular blank", min=0.0, min_inclusive=False),
        Param("dome_radius", 50.0, "mm", "radius of the male dome's spherical cap", min=0.0, min_inclusive=False),
        Param("dome_height", 50.0, "mm", "height of the cap above the base plane (at most its radius)",
              min=0.0, min_inclusive=False),
        Param("dome_fillet", 10.0, "mm", "radius of the fillet between cap and base plane", min=0.0,
              min_inclusive=False),
        Param("speed", 10.0, "mm/s", "closing speed of the female mould", min=0.0, min_inclusive=False),
        Param("start_distance", 52.0, "mm", "distance between the tools (beyond the stack's thickness) at the start",
              min=0.0, min_inclusive=False),
        Param("final_distance", 30.0, "mm", "distance between the tools at the end (0: closed)", min=0.0),
        Param("travel_step", 1.0, "mm", "largest travel of the female per time step", min=0.0, min_inclusive=False),
        Param("snapshots", (40.0, 35.0, 30.0), "mm", "distances between the tools where the shape is "
              "written and measured", kind="floats"),
        Param("holders", True, "", "the blank holders (false: none)", kind="bool"),
        Param("holder_angles", (0.0, 90.0, 180.0, 270.0), "deg", "angles of the blank holders on the rim",
              kind="floats"),
        Param("holder_radius", 10.0, "mm", "radius of each holder's patch", min=0.0, min_inclusive=False),
        Param("holder_stiffness", 100.0, "N/mm", "membrane stiffness mu t of a holder's patch (nearly rigid)",
              min=0.0, min_inclusive=False),
        Param("holder_support", 0.1, "N/mm^3", "stiffness per area of the spring holding each holder's patch at "
              "its support's height (it stays level until the female's flange presses it down)", min=0.0),
        Param("gravity", 9810.0, "mm/s^2", "gravity along -z (0: off)", min=0.0),
        Param("density", 1.6, "g/cm^3", "density of the plies", min=0.0),
        Param("contact_stiffness", 1.0, "MPa/mm", "penalty stiffness of the tools' contact", min=0.0,
              min_inclusive=False),
        Param("contact_smoothing", 0.02, "mm", "smoothing length of the contact ramp", min=0.0, min_inclusive=False),
        Param("film_viscosity", 7e-4, "MPa s", "viscosity of the resin film between tool and ply", min=0.0,
              min_inclusive=False),
        Param("film_thickness", 0.007, "mm", "thickness of that film", min=0.0, min_inclusive=False),
        Param("inertia", True, "", "the blank's inertia (backward Euler)", kind="bool"),
        Param("film_gate", 0.1, "mm", "the gap over which the film's friction fades in (0: the contact's "
              "smoothing)", min=0.0),
        Param("drag", 0.0, "N s/mm^3", "drag on the whole blank's velocity (still air)", min=0.0),
        Param("wrinkle_length", 20.0, "mm", "features shorter than this are wrinkles (the smoothing length)",
              min=0.0, min_inclusive=False),
        Param("wrinkle_threshold", 0.5, "mm", "a crest counts as a wrinkle above this deviation", min=0.0,
              min_inclusive=False),
        Param("interface", "tied", "", "the plies' interfaces: tied (one mid-surface) or sliding (each ply its "
              "own displacement; contact, adhesion and the resin film's viscous friction between neighbours)",
              kind="str", choices=("tied", "sliding")),
        Param("interface_stiffness", 1.0, "MPa/mm", "sliding: penalty stiffness of the contact between plies",
              min=0.0, min_inclusive=False),
        Param("adhesion", 0.1, "MPa", "sliding: the plies' adhesion (tension resisting their separation)", min=0.0),
        Param("adhesion_reach", 2.0, "mm", "sliding: the separation up to which the adhesion acts", min=0.0,
              min_inclusive=False),
        Param("reuse_lu", 0, "", "linear solver: old LU factors precondition flexible GMRES while it converges "
              "in this many iterations (0: a fresh LU at every Newton iterate; NonlinearProblem(reuse_lu))",
              kind="int", min=0),
        Param("pictures", True, "", "write PNG pictures", kind="bool"),
    ]

    @staticmethod
    def check(v: dict):
        if not v["layup"]:
            raise ConfigError("parameter 'layup': give at least one ply angle")
        if v["dome_height"] > v["dome_radius"]:
            raise ConfigError(f"parameter 'dome_height': {v['dome_height']} mm must not exceed 'dome_radius' "
                              f"{v['dome_radius']} mm (the cap would undercut)")
        t_s = len(v["layup"]) * v["ply_thickness"]
        if v["dome_fillet"] <= t_s:
            raise ConfigError(f"parameter 'dome_fillet': {v['dome_fillet']} mm must exceed the stack's thickness "
                              f"{t_s:g} mm (the female's rim radius is the fillet less it)")
        if v["start_distance"] <= v["dome_height"]:
            raise ConfigError(f"parameter 'start_distance': {v['start_distance']} mm must exceed 'dome_height' "
                              f"{v['dome_height']} mm (the female's flange would start below the flat blank)")
        if v["final_distance"] >= v["start_distance"]:
            raise ConfigError(f"parameter 'final_distance': {v['final_distance']} mm must be below "
                              f"'start_distance' {v['start_distance']} mm")
        if v["interface"] == "sliding" and v["adhesion"] > 0 and \
                v["adhesion_reach"] <= v["adhesion"] / v["interface_stiffness"]:
            raise ConfigError(f"parameter 'adhesion_reach': {v['adhesion_reach']} mm must exceed adhesion / "
                              f"interface_stiffness = {v['adhesion'] / v['interface_stiffness']:g} mm (the "
                              f"adhesive's elastic start)")
        if v["h"] >= v["blank_diameter"] / 8:
            raise ConfigError(f"parameter 'h': {v['h']} mm must be below an eighth of 'blank_diameter'")
        bad = [d for d in v["snapshots"] if not v["final_distance"] <= d <= v["start_distance"]]
        if bad:
            raise ConfigError(f"parameter 'snapshots': {bad} lie outside the tools' travel "
                              f"[{v['final_distance']}, {v['start_distance']}] mm")

    @staticmethod
    def run(v: dict, out):
        comm = out.comm
        eta_T, eta_L = VISCOSITY_SETS[v["viscosity"]]
        ply = ViscousFibreFluid(eta_L=eta_L, eta_T=eta_T, thickness=v["ply_thickness"], E_fibre=v["E_fibre"],
                                compression_factor=v["compression_factor"])
        stack = PlyStack(v["layup"], ply)
        t_s = stack.thickness
        R_blank = 0.5 * v["blank_diameter"]
        with out.stage("mesh"):
            mesh = meshing.disk(R_blank, v["h"], comm).mesh
        n_plies = len(stack.angles)
        sliding = v["interface"] == "sliding" and n_plies > 1
        if sliding:  # each ply its own displacement, one unknown; the plies slide at their interfaces
            plies = StackedSheets(mesh, n_plies, degree=2)
            sheets, unknown, groups = plies.sheets, plies.u, [[k] for k in range(n_plies)]
        else:  # the plies tied: one mid-surface
            plies = None
            sheets = [Sheet(mesh, degree=2)]
            unknown, groups = sheets[0].u, [list(range(n_plies))]
        dt = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))
        female_step = dolfinx.fem.Constant(mesh, np.zeros(3, dtype=PETSc.ScalarType))

        # the tools, for the stack's mid-surface: the male's surface grown by half the stack, the
        # female the complement of the same, moved up by the distance d (d = 0: closed); the male
        # acts on the lowest ply, the female on the highest (the same sheet when tied)
        male = Dome(v["dome_radius"], v["dome_height"], v["dome_fillet"],
                    center=(0.0, 0.0, -v["dome_height"] - t_s / 2))
        male_mid = Offset(male, t_s / 2, name="male")
        female_mid = Translated(Inverted(Offset(male, t_s / 2)), (0.0, 0.0, v["start_distance"]), name="female")
        contacts = [PenaltyContact(sheet, tool, v["contact_stiffness"], smoothing=v["contact_smoothing"])
                    for sheet, tool in ((sheets[0], male_mid), (sheets[-1], female_mid))]
        film = ViscousFriction(v["film_viscosity"], v["film_thickness"])

        # the holders: the cells within holder_radius of their points on the rim
        holder_points = np.array([[R_blank * np.cos(np.radians(a)), R_blank * np.sin(np.radians(a))]
                                  for a in (v["holder_angles"] if v["holders"] else ())]).reshape(-1, 2)
        Q0 = compat.function_space(mesh, "DG", 0)
        holder = dolfinx.fem.Function(Q0, name="holder")
        rh = v["holder_radius"]

        def in_holder(x):
            if not len(holder_points):
                return np.zeros(x.shape[1])
            d = np.min(np.linalg.norm(x[:2].T[:, None, :] - holder_points[None], axis=2), axis=1)
            return (d < rh).astype(float)

        holder.interpolate(in_holder)
        D1 = stack.bending.D11 * n_plies / len(sheets)
        stiff_bending = OrthotropicBending(D11=1e3 * D1, D22=1e3 * D1, D12=0.3e3 * D1, D66=0.35e3 * D1)
        stiff_membrane = Ogden.neo_hookean(v["holder_stiffness"] / len(sheets), thickness=1.0)

        # the incremental potential of a step, body by body (the tied stack, or each ply)
        support_z = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
        ez = ufl.as_vector([0.0, 0.0, 1.0])
        rho = v["density"] * 1e-9  # t/mm^3
        support = v["holder_support"] / len(sheets)
        u_ns, velocities, Pi, film_energy, drag_z, holder_z = [], [], 0, 0, 0, 0
        for j, (sheet, group) in enumerate(zip(sheets, groups)):
            u, t_j = sheet.u, len(group) * v["ply_thickness"]
            u_n = dolfinx.fem.Function(sheet.V, name="u_previous")
            velocity = dolfinx.fem.Function(sheet.V, name="velocity")
            u_ns.append(u_n)
            velocities.append(velocity)
            du = u - u_n
            # inertia, backward Euler: m / (2 dt^2) |u - u_n - dt v_n|^2, m = rho t per reference area
            mass = rho * t_j if v["inertia"] else 0.0  # t/mm^2
            inertia = mass / (2 * dt**2) * ufl.dot(du - dt * velocity, du - dt * velocity)
            Pi_j = (stack.membrane_energy(sheet, u_n, dt, plies=group) + holder * stiff_membrane.energy(sheet)
                    + v["drag"] / (2 * dt) * ufl.dot(du, du) + inertia + rho * v["gravity"] * t_j * ufl.dot(u, ez)
                    + holder * support / 2 * (u[2] - support_z) ** 2) * sheet.dx
            Pi_j += stack.bending_form(sheet, plies=group) + stiff_bending.energy_form(sheet, region=holder)
            if j > 0:  # the holders grip the whole stack: its plies tied there
                # (over every cell, weighted by the holders' indicator: dolfinx 0.9 takes one
                # subdomain_data per integral type in a form, and the plies' other cell
                # integrals have none)
                Pi_j += holder * HOLDER_TIE / 2 * ufl.dot(u - sheets[j - 1].u, u - sheets[j - 1].u) * sheet.dx
            Pi += Pi_j
            drag_z += -(v["drag"] * (u[2] - u_n[2]) / dt + mass * (u[2] - u_n[2] - dt * velocity[2]) / dt**2) * sheet.dx
            holder_z += holder * support * (support_z - u[2]) * sheet.dx
        gate = v["film_gate"] if v["film_gate"] > 0 else None
        film_terms = [film.on_tool(contacts[0], u_ns[0], 0 * female_step, dt, gate=gate),
                      film.on_tool(contacts[1], u_ns[-1], female_step, dt, gate=gate)]
        film_energy = sum(film_terms)
        Pi += film_energy
        interfaces, blocks = [], None
        if sliding:  # each ply's residual in its own test function, assembled ply by ply (PlyBlocks)
            residual = None
            residuals = [ufl.derivative(Pi, sheet.u, ufl.TestFunction(sheet.V)) for sheet in sheets]
            residuals[0] += contacts[0].residual(ufl.TestFunction(sheets[0].V))
            residuals[-1] += contacts[1].residual(ufl.TestFunction(sheets[-1].V))
            interfaces = [PlyInterface(plies, k, k + 1, dt, stiffness=v["interface_stiffness"],
                                       adhesion=v["adhesion"], reach=v["adhesion_reach"],
                                       release=min(0.1 * v["adhesion_reach"],
                                                   v["adhesion_reach"] - v["adhesion"] / v["interface_stiffness"]),
                                       eta=v["film_viscosity"], film=v["film_thickness"],
                                       gate=v["film_gate"] if v["film_gate"] > 0 else v["contact_smoothing"])
                          for k in range(n_plies - 1)]
        else:
            test = ufl.TestFunction(sheets[0].V)
            residual = ufl.derivative(Pi, sheets[0].u, test) + contacts[0].residual(test) + contacts[1].residual(test)

        holder_force = compat.form(holder_z)
        weight_N = comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(
            v["density"] * 1e-9 * v["gravity"] * t_s * sheets[0].dx)), op=MPI.SUM)

        def update(w):
            if sliding:
                plies.sync()
            for c in contacts:
                c.update(sheets[0].u if c is contacts[0] else sheets[-1].u)
            for i in interfaces:
                i.update(unknown)

        def residual_terms(b):
            for i in interfaces:
                i.add_residual(b)

        def jacobian_terms(A, scale, bcs):
            for i in interfaces:
                i.add_jacobian(A, scale, bcs)

        def pattern_terms():
            new = [i.new_pattern() for i in interfaces]
            return np.concatenate([r for r, _ in new]), np.concatenate([c for _, c in new])

        # the in-plane rigid motion of each ply (the tied stack's, or every sliding ply's)
        centre, rim = _nearest_vertex(mesh, (0.0, 0.0)), _nearest_vertex(mesh, (R_blank, 0.0))
        pins = point_constraints(plies if sliding else sheets[0],
                                 [(centre, tuple(3 * k + c for k in range(len(sheets)) for c in (0, 1))),
                                  (rim, tuple(3 * k + 1 for k in range(len(sheets))))])
        dofs = compat.num_global_dofs(unknown.function_space)
        out.summary.update(scene=DomeThermoforming.name, parameters=v, dofs=dofs, interface="sliding" if sliding else "tied",
                           cells=mesh.topology.index_map(2).size_global, stack_thickness_mm=t_s,
                           viscosity_MPa_s={"eta_T": eta_T, "eta_L": eta_L}, weight_N=weight_N, steps=[],
                           snapshots=[])
        with out.stage("compile"):
            if sliding:
                blocks = PlyBlocks(plies, residuals, [point_constraints(sh, [(centre, (0, 1)), (rim, (1,))])
                                                      for sh in sheets])
            options = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
                       "snes_rtol": 1e-8, "snes_atol": 1e-9, "snes_max_it": 25, "snes_linesearch_type": "basic"}
            problem = NonlinearProblem(residual, unknown, pins, prefix="dome_", options=options, update=update,
                                       check=all_checks(*[sh.degeneracy_check() for sh in sheets],
                                                        *[_on_own_sheet(c.penetration_check(max(2.0 * t_s, 0.5)), c)
                                                          for c in contacts]),
                                       max_step=0.5, stagnation=5, reuse_lu=v["reuse_lu"],
                                       residual_terms=residual_terms if interfaces else None,
                                       jacobian_terms=jacobian_terms if interfaces else None,
                                       pattern_terms=pattern_terms if interfaces else None, blocks=blocks)
        out.write_summary()

        d0, d1 = v["start_distance"], v["final_distance"]
        duration = (d0 - d1) / v["speed"]  # s

        def distance(t):
            return d0 + (d1 - d0) * t

        state = {"t": 0.0}  # the last converged load parameter

        def set_load(t):
            dt.value = (t - state["t"]) * duration
            # the female's flange (the mid-surface's contact plane) lies at d - dome_height
            support_z.value = min(0.0, distance(t) - v["dome_height"])
            female_mid.offset = (0.0, 0.0, distance(t))
            female_step.value[:] = [0.0, 0.0, distance(t) - distance(state["t"])]

        # the z components of the other external forces on the blank, for its balance
        film_z = []
        for term, sheet in zip(film_terms, (sheets[0], sheets[-1])):
            e_z = dolfinx.fem.Function(sheet.V)
            e_z.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 1.0 + 0 * x[0]]))
            film_z.append(compat.form(-ufl.derivative(term, sheet.u, e_z)))
        drag_z = compat.form(drag_z)

        def on_step(t, its):
            state["t"] = t
            extra_z = [comm.allreduce(sum(dolfinx.fem.assemble_scalar(f) for f in film_z), op=MPI.SUM),
                       comm.allreduce(dolfinx.fem.assemble_scalar(drag_z), op=MPI.SUM)]
            for sheet, u_n, velocity in zip(sheets, u_ns, velocities):
                velocity.x.array[:] = (sheet.u.x.array - u_n.x.array) / float(dt.value)
                u_n.x.array[:] = sheet.u.x.array
            for i in interfaces:
                i.commit()
            rec = stepper.history[-1]
            forces = [c.contact_force() for c in contacts]
            out.summary["steps"].append({
                "time_s": t * duration, "distance_mm": distance(t), "newton_iterations": its,
                "cutbacks": rec.cutbacks, "wall_time_s": rec.wall_time,
                "penetration_mm": [c.max_penetration() for c in contacts],
                # how far out the blank touches the male (within the film's reach, twice its gate)
                "male_touch_radius_mm": contacts[0].contact_radius(within=2 * (gate or v["contact_smoothing"])),
                "female_force_z_N": float(forces[1][2]), "male_force_z_N": float(forces[0][2]),
                "holder_force_z_N": comm.allreduce(dolfinx.fem.assemble_scalar(holder_force), op=MPI.SUM),
                "film_force_z_N": extra_z[0], "inertia_and_drag_force_z_N": extra_z[1]})
            out.write_summary()

        marks = sorted({*v["snapshots"], d1}, reverse=True)
        for u_n in u_ns:
            u_n.x.array[:] = 0.0
        solve_start = time.perf_counter()
        stepper = None
        with out.stage("solve"):
            history = []
            for mark in marks:
                t_mark = (d0 - mark) / (d0 - d1)
                if t_mark > state["t"] + 1e-12:
                    span = t_mark - state["t"]
                    step = min(span, v["travel_step"] / (d0 - d1))
                    stepper = LoadStepper(problem, set_load, dt0=step, dt_max=step, dt_min=1e-4 * step,
                                          easy_iterations=8, t0=state["t"], t_end=t_mark,
                                          describe=lambda t: f"distance {distance(t):.4g} mm "
                                                             f"(t = {t * duration:.4g} s)")
                    try:
                        stepper.run(on_step, converged_start=unknown.x.array.copy())
                    except SolverError:  # the last converged state, written and measured, then the error
                        update(unknown)
                        last = _snapshot(out, sheets, groups, stack, contacts, holder, interfaces, distance(state["t"]), v,
                                         "last")
                        out.summary["last_converged"] = last
                        out.write_summary()
                        raise
                    history += stepper.history
                if mark in v["snapshots"]:
                    update(unknown)
                    out.summary["snapshots"].append(_snapshot(out, sheets, groups, stack, contacts, holder, interfaces,
                                                              mark, v))
                    out.write_summary()
            solve_time = comm.allreduce(time.perf_counter() - solve_start, op=MPI.MAX)
        out.summary.update(load_steps=len(history), newton_iterations=sum(r.newton_iterations for r in history),
                           solve_time_s=solve_time)
        problem.destroy()
        if blocks is not None:
            blocks.destroy()
        return out.summary


def _snapshot(out, sheets, groups, stack, contacts, holder, interfaces, distance, v, stem=None) -> dict:
    """The figures and the VTU of the shape at one distance between the tools (collective):
    ``snapshot_<distance>mm.vtu`` or ``<stem>.vtu`` (the stack's mid-surface, the mean of its
    plies' when they slide; then also each ply's own surface, ``..._ply<k>.vtu``, with its slip
    on the ply below)."""
    mesh = sheets[0].mesh
    fields, own = [], {}
    for j, (sheet, group) in enumerate(zip(sheets, groups)):
        for k in group:
            fibre, shear, strain = stack.ply_kinematics(sheet, stack.angles[k])
            f = [post.cellwise(fibre, mesh, f"ply{k}_fibre"),
                 post.cellwise(shear * 180.0 / np.pi, mesh, f"ply{k}_shear_deg"),
                 post.cellwise(strain, mesh, f"ply{k}_fibre_strain")]
            fields += f
            own[k] = list(f)
    slips = []
    for k, iface in enumerate(interfaces):  # the slip accumulated on the ply below, per cell
        nodal = dolfinx.fem.Function(compat.function_space(mesh, "Lagrange", sheets[0].degree), name="slip")
        nodal.x.array[:] = iface.local(iface.slip)
        slips.append(post.cellwise(nodal, mesh, f"interface{k}_slip_mm"))
        own[k].append(slips[-1])
    fields += slips
    pressure = sum(c.pressure_ufl() for c in contacts)
    fields.append(post.cellwise(pressure, mesh, "contact_pressure_MPa"))
    fields.append(holder)
    if len(sheets) == 1:
        surface = sheets[0].u
    else:
        surface = dolfinx.fem.Function(sheets[0].V, name="mid_surface")
        surface.x.array[:] = np.mean([sh.u.x.array for sh in sheets], axis=0)
    points, tris, data = post.gather_surface(surface, None, fields)
    comm = mesh.comm
    stem = stem or f"snapshot_{distance:g}mm"
    figures = None
    if comm.rank == 0:  # (an error here is sent to every rank, which raise it together)
        try:
            figures = _measure(points, tris, data, stack, v)
            figures.update(distance_mm=float(distance), file=f"{stem}.vtu")
        except Exception as err:
            figures = err
    figures = comm.bcast(figures, root=0)
    if isinstance(figures, Exception):
        raise figures
    out.write_surface(stem, points, tris, data, formats=("vtu",))
    if len(sheets) > 1:
        for k, sheet in enumerate(sheets):
            p_k, t_k, d_k = post.gather_surface(sheet.u, None, own[k] + [holder])
            out.write_surface(f"{stem}_ply{k}", p_k, t_k, d_k, formats=("vtu",))
        # (the interfaces hold every node on every rank: the same figures everywhere)
        figures["interfaces"] = [{"slip_max_mm": float(i.slip.max()), "slip_mean_mm": float(
            np.sum(i.slip * i.w) / np.sum(i.w)), "opening_min_mm": float(i.opening.min()),
            "opening_max_mm": float(i.opening.max())} for i in interfaces]
    if v["pictures"]:
        lay = f"{_layup(stack.angles)}, set {v['viscosity']}, distance {distance:g} mm"
        w, marks = figures["wrinkles"], _holder_marks(v)
        plot.signed_map(out.path(f"{stem}_wrinkles.png"),
                        [(points, tris, data["deviation_mm"] if comm.rank == 0 else None, "")],
                        "deviation from the surface smoothed over %g mm (mm)" % v["wrinkle_length"], marks=marks,
                        comm=comm, title=f"{lay}: {w['count']} crests above {v['wrinkle_threshold']:g} mm, "
                                         f"amplitude {w['amplitude_mm']:.2f} mm")
        plot.signed_map(out.path(f"{stem}_shear.png"),
                        [(points, tris, data[f"ply{k}_shear_deg"] if comm.rank == 0 else None,
                          f"ply {k} ({a:g}°)") for k, a in enumerate(stack.angles)],
                        "intra-ply shear angle (deg)", marks=marks, comm=comm, title=f"{lay}: shear per ply")
    log.info("snapshot at %g mm: %d wrinkles, amplitude %.3g mm, footprint mode 4 %.4f", distance,
             figures["wrinkles"]["count"], figures["wrinkles"]["amplitude_mm"], figures["footprint"]["mode_4"])
    return figures


def _measure(points, tris, data, stack, v) -> dict:
    """The wrinkle, footprint, shear and fibre-strain figures of a gathered surface (rank 0);
    adds the cells' deviation and the plies' fibre angles to ``data``."""
    dev, xs = wrinkles.deviation(points, tris, v["wrinkle_length"])
    holders = v["holder_angles"] if v["holders"] else ()
    w = wrinkles.wrinkles(points, tris, dev, v["wrinkle_threshold"], holders, xs)
    foot = wrinkles.footprint_modes(points, wrinkles.rim_vertices(tris))
    data["deviation_mm"] = dev[tris].mean(axis=1)
    for k in range(len(stack.angles)):  # the fibre's top-view angle from x, in [-90, 90)
        a = data[f"ply{k}_fibre"]
        data[f"ply{k}_fibre_angle_deg"] = (np.degrees(np.arctan2(a[:, 1], a[:, 0])) + 90.0) % 180.0 - 90.0
    plies = [f"ply{k}" for k in range(len(stack.angles))]
    return {"wrinkles": w, "footprint": foot, "shear_deg": {p: _range(data[f"{p}_shear_deg"]) for p in plies},
            "fibre_strain": {p: _range(data[f"{p}_fibre_strain"]) for p in plies}}


def _on_own_sheet(check, contact):
    """A contact's check of the problem's unknown, run on the contact's own sheet (a ply of a sliding
    stack: the unknown holds them all, synced by the problem's update)."""
    return lambda u: check(contact.sheet.u)


def _range(x) -> dict:
    x = np.asarray(x, dtype=float)
    return {"min": float(x.min()), "max": float(x.max()), "mean_abs": float(np.mean(np.abs(x)))}


def _nearest_vertex(mesh, point) -> tuple:
    """The mesh vertex nearest ``point`` (x, y) over all ranks (ties: the lowest coordinates)."""
    x = mesh.geometry.x[:, :2]
    d = np.linalg.norm(x - np.asarray(point), axis=1)
    i = int(np.argmin(d)) if len(d) else -1
    mine = (float(d[i]), tuple(float(c) for c in x[i])) if i >= 0 else (np.inf, (0.0, 0.0))
    return min(mesh.comm.allgather(mine))[1]


def _layup(angles) -> str:
    """A lay-up as the pictures name it: [0/90/45/-45]."""
    return f"[{'/'.join(f'{a:g}' for a in angles)}]"


def _holder_marks(v) -> np.ndarray:
    """The holders' rest positions (x, y) on the blank's rim, mm: an (n, 2) array (empty without holders)."""
    R = 0.5 * v["blank_diameter"]
    a = np.radians(v["holder_angles"] if v["holders"] else ())
    return np.c_[R * np.cos(a), R * np.sin(a)].reshape(-1, 2)


def read_snapshot(folder, distance: float) -> dict:
    """A ``dome-thermoforming`` run's snapshot at ``distance`` (mm between the tools), on the
    calling rank: ``points`` (n, 3), ``triangles`` (m, 3), ``cells`` (the per-cell fields of
    ``snapshot_<d>mm.vtu``: ``deviation_mm``, ``ply<k>_shear_deg``, ...), ``figures`` (that
    snapshot's entry of ``summary.json``: wrinkles, footprint, shear) and ``parameters`` (the run's).
    FileNotFoundError naming the file if the run wrote no such snapshot or no summary."""
    import json
    from pathlib import Path

    import meshio

    folder = Path(folder)
    path, summary = folder / f"snapshot_{distance:g}mm.vtu", folder / "summary.json"
    for f in (summary, path):
        if not f.is_file():
            raise FileNotFoundError(f"{f}: no such file (is {folder} a dome-thermoforming run with a snapshot at "
                                    f"{distance:g} mm?)")
    s = json.loads(summary.read_text())
    figures = next((sn for sn in s.get("snapshots", []) if sn.get("file") == path.name), None)
    if figures is None:
        raise FileNotFoundError(f"{summary}: lists no snapshot {path.name}")
    m = meshio.read(path)
    tris = m.cells_dict["triangle"]
    cells = {k: np.asarray(v["triangle"]) for k, v in m.cell_data_dict.items()}
    return {"points": np.asarray(m.points, dtype=float), "triangles": np.asarray(tris), "cells": cells,
            "figures": figures, "parameters": s["parameters"]}


#: the fields ``compare_snapshots`` draws, with their colour bars' labels
SNAPSHOT_FIELDS = {"deviation_mm": "deviation from the smoothed surface (mm)",
                   "shear_deg": "intra-ply shear angle (deg)", "contact_pressure_MPa": "contact pressure (MPa)"}


def compare_snapshots(path, folders, distance, field: str = "deviation_mm", ply: int = 0,
                      comm=MPI.COMM_WORLD) -> float | None:
    """Runs side by side, as Haanappel et al.'s Figs. 8-9 set the viscosity sets A and B: the top
    views of each run's snapshot in ``folders`` at ``distance`` (mm between the tools; one for all,
    or one per folder, e.g. one run at several distances), coloured by one ``field`` of
    ``SNAPSHOT_FIELDS`` (``shear_deg``: of ply ``ply``) on one shared colour scale, the holders'
    rest positions marked, each titled by its lay-up, viscosity set, mesh, crests and amplitude.
    Writes the PNG ``path`` (collective; rank 0 reads and draws) and returns the scale's limit
    (rank 0). ValueError naming ``field``, ``ply`` or ``distance`` if a run has no such field or
    the distances do not match the folders; FileNotFoundError naming the file a run lacks
    (``read_snapshot``)."""
    if field not in SNAPSHOT_FIELDS:
        raise ValueError(f"compare_snapshots: field {field!r} is not one of {sorted(SNAPSHOT_FIELDS)}")
    folders = list(folders)
    distances = [float(d) for d in np.atleast_1d(distance)]
    if len(distances) == 1:
        distances *= len(folders)
    if len(distances) != len(folders):
        raise ValueError(f"compare_snapshots: distance {distance} gives {len(distances)} distances for "
                         f"{len(folders)} folders")
    same = len(set(distances)) == 1
    panels, marks, err = [], None, None
    if comm.rank == 0:
        try:
            for folder, d in zip(folders, distances):
                snap = read_snapshot(folder, d)
                p, w = snap["parameters"], snap["figures"]["wrinkles"]
                name = f"ply{ply}_shear_deg" if field == "shear_deg" else field
                if name not in snap["cells"]:
                    raise ValueError(f"compare_snapshots: {folder} has no field {name!r} (field {field!r}, ply "
                                     f"{ply}; plies 0 to {len(p['layup']) - 1})")
                sub = (f"{_layup(p['layup'])}, set {p['viscosity']}, h = {p['h']:g} mm"
                       f"{'' if same else f', {d:g} mm'}: {w['count']} crests, amplitude {w['amplitude_mm']:.2f} mm")
                panels.append((snap["points"], snap["triangles"], snap["cells"][name], sub))
                marks = _holder_marks(p) if marks is None else marks
        except (OSError, ValueError) as e:
            err = e
    err = comm.bcast(err, root=0)
    if err is not None:
        raise err
    label = SNAPSHOT_FIELDS[field] + (f", ply {ply}" if field == "shear_deg" else "")
    title = f"distance {distances[0]:g} mm between the tools" if same else ""
    return plot.signed_map(path, panels, label, marks=marks if marks is not None else (), title=title, comm=comm)
