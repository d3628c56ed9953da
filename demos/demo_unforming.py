# ---
# jupytext:
#   formats: py:percent
# ---
# %% [markdown]
# # Un-forming the designed twisted plate to its flat, fibre-steered preform
#
# Sun et al. (2021) find the flat preform that forms into a designed part by running a forming
# backwards: a surrogate preform is formed once and the diaphragms' displacement history is
# stored; the as-designed preform (fibre strips of constant width on the part) is placed
# between the *formed* diaphragms, and the diaphragms follow their history in reverse until
# they are flat, carrying the designed preform with them by friction. The flat mid-chord fibre
# trajectory, translated across the chord, is what a continuous tow shearing (CTS) machine lays.
#
# This demo composes `fenform.unforming` the way the scene `fenform run twisted-plate-unforming`
# does: the forming map of a forming run's history, the designed preform on its mid-surface, the
# un-forming by prescribed diaphragms (`DirichletUnforming`), its tied limit (the pull-back) for
# comparison, and the CTS strips of the flat trajectory.
#
# Units: mm, N, MPa.
#
# Input: the forming run of `demo_forming.py` (`results/demo-forming`); where there is none,
# the forming scene runs first at `FENFORM_DEMO_H` (16 mm by default, as in the test suite).
# Measured on an idle 2-core machine: 16 s serially from the 16 mm forming of `demo_forming.py`.

# %%
import json
import os
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fenform import fibres, post, scenes, unforming
from fenform.io import read_history, read_history_mesh
from fenform.materials import FibreMembrane
from fenform.mould import TwistedPlate

comm = MPI.COMM_WORLD
rank0 = comm.rank == 0
h = float(os.environ.get("FENFORM_DEMO_H", "16.0"))

# %% [markdown]
# ## The forming run
#
# A completed `twisted-plate-forming` run leaves `summary.json` and the diaphragm history:
# the stack's flat reference mesh (`diaphragm_history.mesh.npz`) and its displacement at every
# stored step (frame 0 the flat start, the last frame the formed state at 0.02 MPa).

# %%
folder = Path("results/demo-forming")
summary = folder / "summary.json"
done = summary.exists() and json.loads(summary.read_text()).get("status") == "completed"
if not comm.allreduce(done, op=MPI.LAND):
    folder = Path("results/demo-unforming/forming")
    scenes.run("twisted-plate-forming", str(folder), comm=comm, h=h, pictures=False, fields=False)
fp = json.loads((folder / "summary.json").read_text())["parameters"]  # its materials and offsets
header = folder / "diaphragm_history.json"

# %% [markdown]
# ## The forming map
#
# Reference X (the flat chamber sheet) and formed x = X + u (the last frame) on the same
# triangles: `FormedMap`, a piecewise-linear map with one deformation gradient per triangle.
# Every rank reads the history: each un-forms its own part of the designed preform.

# %%
ref_points, ref_tris = read_history_mesh(header)
times, frames = read_history(header)
fmap = unforming.FormedMap(ref_points, ref_points + frames[-1][:, :3], ref_tris)
if rank0:
    print(f"history: {len(frames)} frames of {len(ref_points)} stack nodes")

# %% [markdown]
# ## The designed preform on its mid-surface
#
# The strips of `demo_design.py` (geodesic parallels of the mid-chord curve, 4 mm wide) on a
# 4 mm mesh of the part continued by the forming's preform margin. The stack's mid-surface is
# the preform's, 1.125 mm (the lower diaphragm and half the preform) above the mould: the
# designed mesh is lifted there along the part's normal (`TwistedPlate.lifted`), its fibres
# (tangent to the part, and so to the parallel surface) kept per cell.

# %%
plate = TwistedPlate()
offset = fp["diaphragm_thickness"] + 0.5 * fp["preform_thickness"]
design = fibres.design_preform(plate, h=4.0, width=4.0, extend=fp["preform_margin"], comm=comm)
a_d = design.cell_fibres()
x = design.mesh.geometry.x
x[:, :3] = plate.lifted(x[:, :3], offset)

# %% [markdown]
# ## Un-forming by prescribed diaphragms
#
# `DirichletUnforming`: the designed preform is a fibre membrane of its own (the forming's
# preform, E1 = 149 MPa, E2 = 10 MPa, G12 = 5 MPa, 0.25 mm; soft in compression, 0.02 of that,
# where a membrane without fibre bending would otherwise kink), stress-free on the design. Each node is tied to its partner point on the formed stack (closest point, kept in
# the stack's reference coordinates) by a normal penalty and Coulomb friction (mu = 0.52) at
# the compaction pressure of 0.1 MPa on both faces. The stack then takes the frames backwards,
# one Newton solve per frame.

# %%
material = FibreMembrane(E1=fp["E1"], E2=fp["E2"], G12=fp["G12"], nu12=fp["nu12"],
                         thickness=fp["preform_thickness"], compression_factor=0.02)
t0 = time.perf_counter()
un = unforming.DirichletUnforming(design.mesh, a_d, material, fmap, frames, mu=0.52, pressure=0.1)
steps = un.run()
elapsed = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
fields = un.flat_fields()
n_owned = design.mesh.topology.index_map(2).size_local
strain = fields["fibre_strain"].x.array[:n_owned]
slip = fields["slip"].x.array
residual = un.residual_norm()  # (collective)
if rank0:
    print(f"un-formed in {elapsed:.1f} s: {len(steps)} steps, {sum(s.newton_iterations for s in steps)} Newton "
          f"iterations, residual {residual:.1e} N")

# %% [markdown]
# ## The tied limit, and the two flat preforms side by side
#
# `pullback_displacement`: every designed node at the flat reference point of its closest point
# on the formed stack. After a tied surrogate forming the preform slides only near the ends of
# its fibres (the shear lag: within E1 t eps / (2 mu p_c) of them), so the two flat preforms
# agree on the part.

# %%
u_pb, _ = unforming.pullback_displacement(fmap, un.sheet.V)
flat = un.X + un.sheet.u.x.array.reshape(-1, 3)
flat_pb = un.X + u_pb.x.array.reshape(-1, 3)
gap = comm.allreduce(float(np.max(np.linalg.norm(flat[:, :2] - flat_pb[:, :2], axis=1))), op=MPI.MAX)
z = comm.allreduce(float(flat[:, 2].max()), op=MPI.MAX) - comm.allreduce(float(flat[:, 2].min()), op=MPI.MIN)
strain_range = (comm.allreduce(float(strain.min()), op=MPI.MIN), comm.allreduce(float(strain.max()), op=MPI.MAX))
slip_max = comm.allreduce(float(slip.max()), op=MPI.MAX)
if rank0:
    print(f"dirichlet against pull-back: {gap:.3f} mm at most; flat to {z:.1e} mm (on the flat chamber sheet, "
          f"z = {flat[0, 2]:.1f} mm); fibre strain "
          f"{strain_range[0]:.3f} to {strain_range[1]:.3f}; slip {slip_max:.2f} mm at most")

# %% [markdown]
# ## The flat mid-chord trajectory and the CTS preform
#
# The designed strip net's mid-chord line, carried flat by the preform's own piecewise-linear
# map (the lifted design onto the flat preform, gathered on rank 0), is the trajectory; the
# CTS preform is its translates across the chord by the strip width (`cts_strips`), its fibre
# the trajectory's tangent. `steering_radius` is what the machine must be able to steer.

# %%
points, tris, _ = post.gather_surface(un.sheet.u, None, [a_d])
points_pb, _, _ = post.gather_surface(u_pb, None, [a_d])
lifted, _, _ = post.gather_surface(None, None, [a_d])
cts = None
if rank0:
    j0 = int(np.argmin(np.abs(design.net_lines)))
    ok = np.all(np.isfinite(design.net[:, j0]), axis=1)
    mid = plate.lifted(design.net[ok, j0], offset)
    points[:, 2] = 0.0
    trajectory = unforming.FormedMap(points, lifted, tris).pull_back(mid).flat
    points_pb[:, 2] = 0.0
    tied = unforming.FormedMap(points_pb, lifted, tris).pull_back(mid).flat
    lo, hi = points.min(axis=0), points.max(axis=0)
    cts_points, cts_tris, cts_fibres = unforming.cts_strips(trajectory, 4.0, (lo[0], hi[0]), (lo[1], hi[1]))
    cts = {"radius": unforming.steering_radius(trajectory, smoothing=4.0),
           "shift": float(np.ptp(trajectory[:, 0])), "strips": len(cts_tris) // 2,
           "ratio": unforming.polyline_length(trajectory) / unforming.polyline_length(mid),
           "to_pullback": float(np.max(np.linalg.norm(trajectory - tied, axis=1)))}
    print(f"trajectory: lateral shift {cts['shift']:.1f} mm, steering radius {cts['radius']:.0f} mm at least, "
          f"flat over designed length {cts['ratio']:.4f}, {cts['to_pullback']:.3f} mm from the pull-back's; CTS "
          f"preform of {cts['strips']} quadrilaterals")
cts = comm.bcast(cts, root=0)

# %% [markdown]
# ## Checks
#
# * Every step is an equilibrium (the last residual below 1e-6 N) and the stack reached the
#   flat start (the last step at frame 0).
# * The flat preform lies on the flat stack, the chamber sheet at the rim height (its z range
#   below 1e-6 mm: the designed offset fades).
# * The paper's method and its tied limit agree on the flat preform within 10 mm everywhere
#   (the slip zones at the fibre ends, in the margin beyond the part) and within 0.5 mm on the
#   mid-chord trajectory.
# * The mid-chord trajectory keeps its length within 10 % (the surrogate stack stretched the
#   span by a few per cent) and steers gently (radius above 100 mm).

# %%
assert steps[-1].frame == 0 and residual < 1e-6
assert z < 1e-6, z
assert gap < 10.0 and cts["to_pullback"] < 0.5, (gap, cts)
assert abs(cts["ratio"] - 1) < 0.1 and cts["radius"] > 100.0, cts
un.destroy()
