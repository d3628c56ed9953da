# ---
# jupytext:
#   formats: py:percent
# ---
# %% [markdown]
# # Thermoforming a UD thermoplastic blank on a dome
#
# Haanappel et al. press a hot circular carbon/PEKK blank (Ø 217.5 mm) between a
# male dome and a female mould closing at 10 mm/s; four holders carry the blank.
# Each ply is the ideal fibre-reinforced Newtonian fluid: in its plane,
#
# $$ \sigma = 2\eta_T (D + \operatorname{tr} D\, I) + 2(\eta_L - \eta_T)(A D + D A) + T A,
#    \qquad A = a \otimes a, $$
#
# with the fibres held by a stiff elastic term. Two viscosity sets differ by two
# orders of magnitude: A ($\eta_T$ = 4, $\eta_L$ = 6 kPa s) and B (300 kPa s).
# The paper: with set A "the edges of the laminate between the holders are
# sagging and quickly touch the male tool"; set B wrinkles less.
#
# This demo composes the pieces: the tools (`Dome`, its female as `Inverted`
# `Offset`, moving as `Translated`), the tied ply stack (`PlyStack`), and then
# runs the `dome-thermoforming` scene for both sets over the first millimetres
# of the female's travel, to compare how far the blank sags between its
# holders. `fenform run dome-thermoforming` runs the whole closing.

# %%
import os

import numpy as np
from mpi4py import MPI

from fenform import scenes
from fenform.scenes.dome_thermoforming import compare_snapshots
from fenform.laminate import PlyStack
from fenform.materials import ViscousFibreFluid
from fenform.tools import Dome, Inverted, Offset, Translated

h = float(os.environ.get("FENFORM_DEMO_H", "16.0"))  # mesh size, mm
comm = MPI.COMM_WORLD

# %% [markdown]
# ## The tools
# The male is a hemisphere of radius 50 mm on a base plane, joined by a 10 mm
# fillet. The female is its complement grown by the stack's thickness t, so
# that the closed tools leave a gap of t everywhere; moving it up by d opens
# them by d.

# %%
stack = PlyStack((0.0, 90.0), ViscousFibreFluid(eta_T=0.004, eta_L=0.006))
t = stack.thickness
male = Dome(radius=50.0, height=50.0, fillet=10.0)
female = Translated(Inverted(Offset(male, t)), (0.0, 0.0, 5.0))
r, z = male.profile(50).T
on_male = np.c_[r, np.zeros_like(r), z]
gap = female.gap(on_male + [0.0, 0.0, 0.0])
if comm.rank == 0:
    print(f"stack {stack.angles}, t = {t:.2f} mm; the female 5 mm open lies {gap.min():.3f} to "
          f"{gap.max():.3f} mm above the male's profile")
assert np.all(gap > t) and np.all(gap < t + 5.0 + 1e-9)

# %% [markdown]
# ## Both viscosity sets over the first 3 mm of travel
# The blank rests on the pole and its holders; the female starts 52 mm open.

# %%
rims, folders = {}, {}
for viscosity in ("A", "B"):
    folder = folders[viscosity] = f"results/demo-dome-{viscosity}"
    s = scenes.run("dome-thermoforming", folder, comm=comm, h=h, viscosity=viscosity, start_distance=52.0,
                   final_distance=49.0, snapshots=(49.0,), pictures=False)
    snap = s["snapshots"][-1]
    rims[viscosity] = snap["footprint"]
    if comm.rank == 0:
        print(f"set {viscosity}: {s['load_steps']} steps, {s['newton_iterations']} Newton iterations, "
              f"{s['solve_time_s']:.1f} s; rim radius {snap['footprint']['min_radius_mm']:.1f} to "
              f"{snap['footprint']['max_radius_mm']:.1f} mm; {snap['wrinkles']['count']} crests")

# %% [markdown]
# Set A's blank sags between the holders and its rim draws in; set B's, 75
# times more viscous across its fibres, hardly moves in the same 0.3 s.

# %%
assert rims["A"]["min_radius_mm"] < rims["B"]["min_radius_mm"] - 1.0

# %% [markdown]
# The two runs side by side, as the paper's Figs. 8-9 show its sets: each
# blank's deviation from its own smoothed surface, on one colour scale, the
# holders marked (`compare_snapshots`; `field="shear_deg"` compares a ply's
# shear instead).

# %%
lim = compare_snapshots("results/demo-dome-A-B_49mm.png", [folders["A"], folders["B"]], 49.0, comm=comm)
if comm.rank == 0:
    print(f"results/demo-dome-A-B_49mm.png: deviation from the smoothed surface up to {lim:.2f} mm")
