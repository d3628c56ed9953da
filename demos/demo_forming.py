# ---
# jupytext:
#   formats: py:percent
# ---
# %% [markdown]
# # Forming the preform onto the twisted plate, and un-forming it
#
# Double-diaphragm forming (Sun et al. 2021): a flat unidirectional preform lies between two
# rubber diaphragms clamped at the rim of the forming chamber, 5 mm above the twisted-plate
# mould. Both diaphragms are pressed together by a compaction pressure of 0.1 MPa; the lower
# chamber is then evacuated, leaving a net forming pressure of 0.02 MPa that pushes the stack
# down onto the mould. The diaphragms are a two-term Ogden material (1 mm thick each), the
# preform a fibre-frame orthotropic membrane (E1 = 149 MPa along the span, E2 = 10 MPa,
# G12 = 5 MPa, 0.25 mm thick); the interface between them is tied (no slip).
#
# The demo composes the stages of `fenform.forming` the way the scene
# `fenform run twisted-plate-forming` does, and then un-forms the designed part: every point
# of the as-designed fibre strips (`demo_design.py`) is carried back through the computed
# forming map to the flat chamber sheet, which gives the flat, fibre-steered preform that forms
# into the design (the tied limit; the scene `twisted-plate-unforming` does the whole preform,
# its outline and the CTS tow path).
#
# Units: mm, N, MPa (N/mm²), tonnes/mm³ for densities, s.
#
# Size: the element size h of the stack is 16 mm by default, on the scene's P2 stack (7 524
# unknowns); the environment variable `FENFORM_DEMO_H` sets it (the test suite takes the
# default). Measured with the form-compilation cache warm on an idle 2-core machine: the whole
# demo in 69 s serially.

# %%
import os
import time

import numpy as np
from mpi4py import MPI

from fenform import fibres, forming, unforming
from fenform.config import resolve
from fenform.io import RunOutput, read_history, read_history_frames, read_history_mesh
from fenform.mould import TwistedPlate
from fenform.scenes.twisted_plate_forming import TwistedPlateForming

comm = MPI.COMM_WORLD
rank0 = comm.rank == 0
h = float(os.environ.get("FENFORM_DEMO_H", "16.0"))  # element size of the stack over the preform, mm

# %% [markdown]
# ## Parameters and the output folder
#
# The forming scene declares its parameters with units, defaults and ranges;
# `resolve` takes the defaults and the overrides, converted and range-checked, and the scene's
# `check` refuses inconsistent combinations before any mesh is built. Here: the element size,
# and neither pictures nor XDMF fields (the forming run still records every converged step in
# `summary.json` and the stack's displacement history, which the un-forming reads).
# The defaults that matter below: `forming_pressure` 0.02 MPa, `preform_margin` 10 mm (the
# preform reaches that far beyond the part's edges), `diaphragm_thickness` 1 mm,
# `preform_thickness` 0.25 mm, the dynamic driver (a damped pressure ramp over 1 s, then the
# static equilibrium at the forming pressure).
#
# `RunOutput` is the run's folder (created on rank 0, checked writable on every rank).

# %%
v = resolve(TwistedPlateForming.params, None, [f"h={h}", "pictures=false", "fields=false"])
TwistedPlateForming.check(v)
out = RunOutput("results/demo-forming", comm)
out.summary.update(scene=TwistedPlateForming.name, parameters=v, steps=[])
plate = TwistedPlate()

# %% [markdown]
# ## The stack, the tool and the contacts
#
# `build_stack` meshes the flat chamber (400 mm x 400 mm, size h over the preform, growing to
# 2.5 h at the rim) with the preform as a conforming region, and sets up one displacement
# field for the tied stack: the energy of both diaphragms everywhere and the preform's on its
# region. Its mid-surface is the preform's, so the tool it meets is the mould grown by what
# lies below that surface, the lower diaphragm and half the preform (1.125 mm):
# `build_tool`. `build_contacts` adds penalty contact (1 N/mm³) with that tool and with the
# lower chamber's four walls, and the stack's self-contact (diaphragm folds).

# %%
t_start = time.perf_counter()
stack = forming.build_stack(plate, v, comm)
tool = forming.build_tool(plate, stack, v, comm)
contacts = forming.build_contacts(stack, tool, v)
if rank0:
    print(f"stack at h = {h:g} mm: {stack.mesh.topology.index_map(2).size_global} triangles, rim at "
          f"z = {stack.z_rim:.1f} mm, tool offset {stack.offset:g} mm")

# %% [markdown]
# ## The problem and its drivers
#
# `build_problem`: the residual of the stack's energy, the net pressure p (MPa) as a follower
# load on the deformed stack, and the contact terms; the stack starts flat at the rim, clamped
# there. `build_drivers` compiles the solvers (Newton with MUMPS): the generalized-alpha
# dynamic driver for the ramp and the quasi-static one for the final equilibrium.
# `FormingRecorder` writes every converged step into `summary.json` and appends the stack's
# nodal displacement to the binary history `diaphragm_history` (with the flat reference mesh).

# %%
problem = forming.build_problem(stack, contacts, v)
drivers = forming.build_drivers(problem, v)
recorder = forming.FormingRecorder(out, problem, drivers, v)

# %% [markdown]
# ## Forming
#
# `run_dynamic` ramps the net pressure from 0 to 0.02 MPa over 1 s (inertia carries the
# inflated stack through its pressure limit point and the snaps where it lands on the mould),
# holds it 0.1 s and then finds the static equilibrium at the forming pressure from the last
# dynamic state. `formed_figures` measures the formed preform over the part: its distance to
# the part (mm), the penetration, how much of the part it covers, and the formed fibre angle to
# the span direction (degrees; 0 would be the as-designed fibres).

# %%
forming.run_dynamic(problem, drivers, recorder, v)
formed = forming.formed_figures(problem, v)
steps = out.summary["steps"]
out.summary.update(forming.solver_counts(drivers, problem, steps), formed=formed, status="completed")
out.write_summary()
drivers.destroy()
forming_time = comm.allreduce(time.perf_counter() - t_start, op=MPI.MAX)
angle = formed["fibre_angle_deg"]
if rank0:
    print(f"formed in {forming_time:.1f} s: {len(steps)} steps to {steps[-1]['net_pressure_MPa']:g} MPa "
          f"({steps[-1]['stage']}), part coverage {formed['part_coverage']:.3f}, distance to the part "
          f"{formed['distance_to_part_max_mm']:.3f} mm max; fibre angle to the span {angle['mean']:.2f} deg "
          f"mean, {angle['min']:.1f} to {angle['max']:.1f} deg")

# %% [markdown]
# ## The as-designed strips, lifted onto the stack's mid-surface
#
# The designed fibre strips of `demo_design.py` (4 mm wide, here on a 4 mm design mesh), on the
# part and continued over the preform's margin. The formed stack's mid-surface is the
# preform's mid-surface, which lies 1.125 mm (lower diaphragm + half the preform) above the
# mould: the designed points are lifted by that offset along the part's normal before they are
# compared with the stack. `design_preform` is collective and gives the strip net on every
# rank.

# %%
w = 4.0  # strip width, mm
offset = v["diaphragm_thickness"] + 0.5 * v["preform_thickness"]
design = fibres.design_preform(plate, h=4.0, width=w, extend=v["preform_margin"], comm=comm)
net, lines = design.net, design.net_lines
j0 = int(np.argmin(np.abs(lines)))  # the mid-chord line

# %% [markdown]
# ## Un-forming by pull-back
#
# The forming map is the flat reference mesh of the chamber and its formed positions in the
# last frame of the history (`read_history_mesh`, `read_history`), piecewise linear on the
# triangles: `FormedMap`. `pull_back` projects each designed point onto the formed stack
# (closest point) and returns the flat position of that point of the stack, and the
# distance from the design to the stack (the pull-back's error: the design does not lie
# exactly on the formed stack). `push_forward` maps flat points back to the formed stack.
#
# The history is written by rank 0 and read there; the numpy work is on rank 0, its figures
# broadcast so that every rank checks the same numbers.

# %%
header = recorder.history.header
result = None
if rank0:
    ref_points, ref_tris = read_history_mesh(header)
    times, frames = read_history(header)
    last = frames[-1]
    fmap = unforming.FormedMap(ref_points, ref_points + last[:, :3], ref_tris)
    ok = np.all(np.isfinite(net), axis=2)
    e_n, s_n, _ = plate.inverse(np.where(ok, net[..., 0], 0.0), np.where(ok, net[..., 1], 0.0))
    lifted = np.where(ok[..., None], net + offset * plate.normal(e_n, s_n), np.nan)
    pb = fmap.pull_back(lifted[ok])
    flat = np.full(net.shape, np.nan)
    flat[ok] = pb.flat
    flat[ok, 2] = 0.0
    dist = np.full(net.shape[:2], np.nan)
    dist[ok] = pb.distance
    # the mid-chord trajectory: flat, and pushed forward again onto the formed stack
    m = ok[:, j0]
    mid_flat, mid_lifted, mid_dist = flat[m, j0], lifted[m, j0], dist[m, j0]
    pushed = fmap.push_forward(mid_flat)
    ratios = [unforming.polyline_length(flat[ok[:, j], j]) / unforming.polyline_length(lifted[ok[:, j], j])
              for j in range(net.shape[1]) if ok[:, j].sum() > 1]
    result = {
        "history_end_MPa": read_history_frames(header)[-1]["net_pressure_MPa"],
        "frames": len(times),
        "design_to_stack_max_mm": float(pb.distance.max()),
        "mid_distance_max_mm": float(mid_dist.max()),
        # how far the round trip lands from the designed point, less the design's distance to the stack
        "round_trip_excess_mm": float(np.max(np.linalg.norm(pushed - mid_lifted, axis=1) - mid_dist)),
        # how far the pushed-forward points are from the formed stack
        "pushed_off_stack_mm": float(fmap.pull_back(pushed).distance.max()),
        "mid_length_ratio": unforming.polyline_length(mid_flat) / unforming.polyline_length(mid_lifted),
        "strip_length_ratio": (float(min(ratios)), float(max(ratios))),
        "mid_flat_length_mm": unforming.polyline_length(mid_flat),
        "mid_lateral_shift_mm": float(mid_flat[:, 0].max() - mid_flat[:, 0].min()),
    }
result = comm.bcast(result, root=0)
if rank0:
    print(f"history: {result['frames']} frames, the last at {result['history_end_MPa']:g} MPa; design to the "
          f"formed stack {result['design_to_stack_max_mm']:.3f} mm max")
    print(f"flat mid-chord trajectory: {result['mid_flat_length_mm']:.1f} mm long, its x varies by "
          f"{result['mid_lateral_shift_mm']:.2f} mm (the steering); flat over designed length "
          f"{result['mid_length_ratio']:.4f} (all strip lines {result['strip_length_ratio'][0]:.4f} to "
          f"{result['strip_length_ratio'][1]:.4f})")
    print(f"round trip: pushed forward, the trajectory lies {result['pushed_off_stack_mm']:.1e} mm off the "
          f"stack and at most {result['round_trip_excess_mm']:.1e} mm farther from the design than the "
          f"design is from the stack")

# %% [markdown]
# ## Checks
#
# * The run reached the forming pressure: its last step is the static equilibrium at
#   0.02 MPa, and so is the history's last frame.
# * The formed fibre angle: finite, and its mean over the part between 0 and 20 degrees (the
#   suite measures 10.43 deg at h = 16 mm and 8.76 deg at 8 mm; its largest is about 20 deg).
# * The round trip: a pulled-back point pushed forward is the point of the formed stack the
#   design was projected on, so it lies on the stack (to 1e-6 mm) and no farther from the
#   designed point than the design's distance to the stack (to 1e-6 mm); the mid-chord
#   line's distance to the stack stays below 1 mm (the un-forming scene's bound at 16 mm).
# * The flat trajectory's length over its designed length within 10 % of 1 (the tied
#   stack stretches the preform's fibres little: E1 = 149 MPa).

# %%
pmax = v["forming_pressure"]
assert steps[-1]["stage"] == "equilibrium", steps[-1]
assert abs(steps[-1]["net_pressure_MPa"] - pmax) <= 1e-12 * pmax, steps[-1]
assert abs(result["history_end_MPa"] - pmax) <= 1e-12 * pmax, result["history_end_MPa"]
assert np.isfinite(angle["mean"]) and 0.0 < angle["mean"] < 20.0, angle
assert result["pushed_off_stack_mm"] < 1e-6, result
assert result["round_trip_excess_mm"] < 1e-6, result
assert result["mid_distance_max_mm"] < 1.0, result
assert abs(result["mid_length_ratio"] - 1.0) < 0.10, result
