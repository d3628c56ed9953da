# ---
# jupytext:
#   formats: py:percent
# ---
# %% [markdown]
# # Designing a fibre-steered preform for the twisted plate
#
# The design stage, before any forming simulation: what part is to be made, how the fibres
# should lie on it, and a first guess of the flat preform that would become it.
#
# 1. **The mould.** A twisted, swept, tapered and arched plate (span 240 mm, chord 140 mm
#    at the root and 110 mm at the tip, 30 degrees of twist at the tip), surrounded by a
#    platform, a skirt down to the floor and the floor of the forming chamber. `TwistedPlate`
#    is its analytic surface; `plate.build(comm, h)` meshes it with gmsh into triangles of
#    about h mm.
# 2. **The as-designed fibres.** Unidirectional fibres run along the span in strips of a
#    constant true (3D) width w = 4 mm, the width of a tow. The strip edges are the level sets
#    of the geodesic distance to the mid-chord curve (`fibres.design_preform`, heat method).
# 3. **The kinematic un-drape.** The strip net is laid flat with the pin-jointed-net rules
#    (fibres inextensible, the angle between fibre and cross-fibre direction free to shear):
#    `drape.undrape`. This is the first, kinematic, flat preform: it takes seconds and
#    ignores the mechanics that `demo_forming.py` models.
#
# Lengths are in mm, areas in mm². The same stage, with output files and pictures, is the
# scene `fenform run twisted-plate-design`.

# %%
import os

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI

from fenform import compat, drape, fibres
from fenform.mould import TwistedPlate

comm = MPI.COMM_WORLD
rank0 = comm.rank == 0
h = float(os.environ.get("FENFORM_DEMO_H", "4.0"))  # element size of the mould and of the design mesh, mm
w = 4.0  # strip (tow) width, mm

# %% [markdown]
# ## 1. The mould
#
# The mesh is a 2D manifold in 3D, its cells grouped into `part`, `platform`, `skirt` and
# `floor`. Integrating 1 over the part's cells gives the area of the faceted part, which
# must approach the exact area of the analytic surface, `plate.part_area()` (a Gauss rule on
# the parametrisation), from below at the rate h². The test suite measures the relative
# error below 2e-4 at h = 8 mm and below 5e-5 at 4 mm (`tests/test_mould.py`): the check
# below is 2e-4 (h/8)², with a floor at the 4 mm mesh's 5e-5 for finer meshes (the suite
# allows the rate to be as low as 1.7).

# %%
plate = TwistedPlate()
md = plate.build(comm, h=h)
mesh = md.mesh
dx = ufl.Measure("dx", domain=mesh, subdomain_data=md.cell_tags)
area = comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(1.0 * dx(md.names["part"]))), op=MPI.SUM)
exact = plate.part_area()
area_error = (exact - area) / exact
area_tol = 2e-4 * (max(h, 4.0) / 8.0) ** 2
if rank0:
    print(f"mould at h = {h:g} mm: {mesh.topology.index_map(2).size_global} triangles; part area "
          f"{area:.2f} mm² against {exact:.2f} mm² exact (relative error {area_error:.2e}, "
          f"tolerance {area_tol:.2e})")

# %% [markdown]
# ## 2. The as-designed fibre strips
#
# `design_preform` meshes the part (continued 25 mm over the platform, so that the heat
# method's error at the mesh's edge stays off the part), computes the signed geodesic distance
# d to the mid-chord curve, and finds the *strip net*: `net[i, j]` is where the fibre line
# d = `net_lines[j]` (a multiple of w) crosses the span station `eta[i]`, NaN where the line
# has left the tapering part. A strip is the band between two neighbouring lines, and
# `strip_width_deviation` measures, for every point of a line, how far its distance to the
# next line is from w (relative to w; the largest over the net).
#
# What the suite asserts, and the bound used here: the deviation falls at first order
# in h (measured 2.7, 1.5 and 0.8 % at h = 8, 4 and 2 mm); `tests/test_fibres.py` requires
# below 2 % at h = 4 mm and `tests/test_twisted_plate_design.py` below 3 % at 8 mm. The bound
# is 2 % up to 4 mm, linear from 2 % at 4 mm to 3 % at 8 mm, and 3 % (h/8) beyond.

# %%
design = fibres.design_preform(plate, h=h, width=w, comm=comm)
net, lines = design.net, design.net_lines
width_dev = fibres.strip_width_deviation(net, w)
if h <= 4.0:
    dev_bound = 0.02
elif h <= 8.0:
    dev_bound = float(np.interp(h, [4.0, 8.0], [0.02, 0.03]))
else:
    dev_bound = 0.03 * h / 8.0
if rank0:
    print(f"design at h = {h:g} mm: {len(lines)} fibre lines, {len(lines) - 1} strips of w = {w:g} mm; "
          f"largest strip-width deviation {100 * width_dev:.2f} % (bound {100 * dev_bound:.2f} %)")

# %% [markdown]
# ## 3. The kinematic un-drape
#
# The net's nodes are mapped to the plane from a seed on the mid-chord line at mid-span:
# every fibre segment keeps its 3D length, every cell of the net is closed in the plane with
# the 3D lengths of its edges, and a fibre line keeps its turning in the tangent plane
# (`generators="develop"`). The shear (change of the angle between the fibre and cross-fibre
# net lines, degrees) is what the flat preform must be sheared by to fit the part.
# The net is the same on every rank (broadcast by `design_preform`), so this numpy work
# needs no communication.
#
# An inextensible fibre keeps its length: the flat mid-chord trajectory must be as long as
# the mid-chord curve on the part (the same nodes); the check is to 1e-3, as in the scene's
# test.

# %%
mask = np.all(np.isfinite(net), axis=2)
i0 = len(design.eta) // 2
j0 = int(np.argmin(np.abs(lines)))  # the mid-chord line, d = 0
normals = np.nan_to_num(design.net_normals)
flat = drape.undrape(np.nan_to_num(net), mask, seed_index=(i0, j0), generators="develop", normals=normals)
g3 = drape.net_geometry(np.nan_to_num(net), mask, normals=normals)
fmask = mask & np.all(np.isfinite(flat), axis=2)
g2 = drape.net_geometry(np.nan_to_num(np.concatenate([flat, np.zeros(flat.shape[:2] + (1,))], axis=2)), fmask)
shear = g2["shear"] - g3["shear"]
shear = shear[np.isfinite(shear)]

mid_flat = flat[:, j0][fmask[:, j0]]
mid_3d = net[:, j0][fmask[:, j0]]
length_flat = float(np.sum(np.linalg.norm(np.diff(mid_flat, axis=0), axis=1)))
length_3d = float(np.sum(np.linalg.norm(np.diff(mid_3d, axis=0), axis=1)))
if rank0:
    print(f"kinematic flat preform: {int(fmask.sum())} of {int(mask.sum())} net nodes laid flat; in-plane "
          f"shear {shear.min():.1f} to {shear.max():.1f} deg; mid-chord trajectory {length_flat:.2f} mm flat, "
          f"{length_3d:.2f} mm on the part")

# %% [markdown]
# ## Checks
#
# The faceted part's area against the exact one (from below, within the h² tolerance), the
# strip width against the bound the suite supports, the flat mid-chord trajectory's length
# against the 3D one, and every net node reached by the un-drape on the mid-chord line.

# %%
assert 0.0 <= area_error < area_tol, (area, exact, area_error, area_tol)
assert len(lines) >= 30, len(lines)  # 4 mm strips across a 140 -> 110 mm chord
assert width_dev < dev_bound, (width_dev, dev_bound)
assert fmask[:, j0].sum() == mask[:, j0].sum()
assert abs(length_flat - length_3d) < 1e-3 * length_3d, (length_flat, length_3d)
