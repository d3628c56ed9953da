# ---
# jupytext:
#   formats: py:percent
# ---
# %% [markdown]
# # The design loop: design → un-form → steer → form → check → correct
#
# A designed part has fibres along constant-width strips on its surface. The tow-steering
# machine needs the *flat* preform that forms into it. Sun et al. (2021) find it by un-forming:
# a straight (UD) surrogate preform is formed once, and its forming is run backwards with the
# designed preform on it. Here the flat preform is formed again and its fibres are compared
# with the design everywhere on the part. The loop is then closed by pulling the design back
# through the steered preform's own forming.
#
# This demo composes the steps from the API, as `fenform run twisted-plate-pipeline` does:
#
# 1. the design: the geodesic parallels of the mid-chord curve (`fibres.design_preform`);
# 2. the UD surrogate formed (`twisted-plate-forming`);
# 3. the un-forming through its history (`twisted-plate-unforming`): the flat CTS preform, in
#    two courses, and the kinematic un-drape's trajectories;
# 4. the kinematic un-drape's trajectories formed on that outline (the fast baseline), the
#    un-forming through that forming, and its CTS preform formed (the first pass);
# 5. one correction (`unforming.write_corrected_preform`) and its pass.
#
# Units: mm, MPa. The forming mesh is `FENFORM_DEMO_H` (8 mm by default, `make demo`'s; the
# test suite runs 16 mm). At 16 mm it takes about 50 s serially beside one other job, 110 s
# beside three.

# %%
import os
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fenform import fibres, scenes, unforming
from fenform.io import on_rank0
from fenform.mould import TwistedPlate

comm = MPI.COMM_WORLD
h = float(os.environ.get("FENFORM_DEMO_H", "8.0"))
design_h = 8.0
out = Path("results/demo-pipeline")
started = time.perf_counter()


def say(*args):
    if comm.rank == 0:
        print(*args, flush=True)


# %% [markdown]
# ## 1. The design
# The strips' edges are the level sets d = k w of the geodesic distance d to the mid-chord
# curve. Geodesics are shot at right angles to the curve on the analytic surface, and the
# fibres run along the parallels. By the Gauss lemma the distance grows at unit rate across
# the fibres and not at all along them. Check that at a few points:

# %%
plate = TwistedPlate()
design = fibres.design_preform(plate, h=design_h, width=4.0, extend=25.0, comm=comm)
eta = np.linspace(0.1, 0.9, 9)
X = plate.point(eta, 0.3 * plate.chord(eta))
a = design.parallels.fibre(X)
across = np.cross(a, plate.normal(eta, 0.3 * plate.chord(eta)))
step = 0.01
slope = (design.parallels.distance(X + step * across) - design.parallels.distance(X - step * across)) / (2 * step)
say(f"design: {len(design.net_lines) - 1} strips of 4 mm; |grad d| across the fibres - 1: "
    f"{np.max(np.abs(np.abs(slope) - 1)):.1e}")
assert np.max(np.abs(np.abs(slope) - 1)) < 1e-6

# %% [markdown]
# ## 2.–3. The surrogate forming and the un-forming
# Each stage is a scene run in its own folder. The un-forming reads the forming's history. The
# flat preform is laid in two CTS courses across the chord, each translating its own trajectory
# (the flat image of the design's fibre line at its centre).

# %%
forming = dict(h=h, degree=1, fields=False, pictures=False, design_h=design_h, ramp_smoothing=0.05)
ud = scenes.run("twisted-plate-forming", out / "surrogate", comm=comm, **forming)
flat = scenes.run("twisted-plate-unforming", out / "unforming", comm=comm, forming=str(out / "surrogate"),
                  design_h=design_h, courses=2, pictures=False)
say(f"un-formed: two CTS courses, trajectory radius >= {flat['cts']['steering_radius_min_mm']:.0f} mm; the "
    f"tows against the flat fibres that would form onto the design: p95 "
    f"{flat['cts']['fibre_error_on_part_deg']['p95']:.2f} deg over the part")

# %% [markdown]
# ## 4. The kinematic baseline, and the first pass
# The forming scene takes an un-forming run's folder as its preform: the flat outline, with
# the fibres along the CTS trajectory. The kinematic un-drape's trajectory gets a folder of its
# own on the same outline, and is formed: the fast baseline. Its forming is a steered
# preform's, nearer the first pass's own than the UD surrogate's, so the first pass is
# un-formed through it (the pipeline's default, `surrogate = kinematic`) and formed.

# %%
on_rank0(comm, unforming.write_kinematic_preform, out / "unforming", out / "kinematic_preform")
comm.Barrier()
kinematic = scenes.run("twisted-plate-forming", out / "kinematic", comm=comm, preform=str(out / "kinematic_preform"),
                       **forming)
flat = scenes.run("twisted-plate-unforming", out / "kinematic_unforming", comm=comm,
                  forming=str(out / "kinematic"), design_h=design_h, courses=2, pictures=False)
say(f"un-formed through the kinematic baseline's forming: tows against the flat fibres p95 "
    f"{flat['cts']['fibre_error_on_part_deg']['p95']:.2f} deg over the part")
first = scenes.run("twisted-plate-forming", out / "pass0", comm=comm, preform=str(out / "kinematic_unforming"),
                   **forming)

# %% [markdown]
# ## 5. One correction
# The design is pulled back through the first pass's own forming (the `pullback` un-forming
# of its history). Its flat fibres, projected course by course onto what CTS lays (each
# course's trajectory translated across its band), move each course's trajectory.

# %%
scenes.run("twisted-plate-unforming", out / "correction1", comm=comm, forming=str(out / "pass0"), method="pullback",
           design_h=design_h, pictures=False)
on_rank0(comm, unforming.write_corrected_preform, out / "correction1", out / "kinematic_unforming",
         out / "preform1", 4.0, 1.0, 50.0)
comm.Barrier()
second = scenes.run("twisted-plate-forming", out / "pass1", comm=comm, preform=str(out / "preform1"), **forming)

# %% [markdown]
# ## The deviation from the design
# The angle between the formed and the designed fibres in the part's tangent plane,
# area-weighted over the part.

# %%
say(f"{'run':<20} {'mean':>6} {'p95':>6} {'< 5 deg':>8}")
for name, s in (("UD surrogate", ud), ("kinematic un-drape", kinematic), ("first pass", first),
                ("correction 1", second)):
    d = s["formed"]["deviation"]["tangent_deg"]
    say(f"{name:<20} {d['mean']:6.2f} {d['p95']:6.2f} {100 * d['below_5']:7.0f} %")
say(f"{time.perf_counter() - started:.0f} s in all")
steered = first["formed"]["deviation"]["tangent_deg"]
assert steered["below_5"] > 0.9 and steered["p95"] < 0.5 * ud["formed"]["deviation"]["tangent_deg"]["p95"]
