# ---
# jupytext:
#   formats: py:percent
# ---
# %% [markdown]
# # Forming onto your own mould
#
# A mould comes from CAD as STEP, or as a triangulated surface (STL, OBJ, a gmsh `.msh`). The
# scene `forming` takes it as a file, with the part as a named surface (STEP, `.msh`) or as a
# second file (STL, OBJ); the chamber, the rim and the preform are derived from them. Here the
# "CAD" is a ridge written as STL by numpy, a bump z = A exp(-(x/w)^2) running along y (for
# |y| < 70 mm, then falling smoothly to the floor by |y| = 110 mm), its crest the part; the
# flat UD preform (fibres along y, the part's hull plus 10 mm) is formed onto it by the double
# diaphragm at 0.02 MPa. On the command line the same run is
#
#     fenform run forming --set mould=ridge.stl --set part=crest.stl
#
# Over the part the ridge is developable (a cylinder over x): fibres along its generators (y)
# drape onto it unsheared, so the formed fibre angle to y is small, and the preform lies on the
# ridge (the lower diaphragm and half the preform below it, 1.125 mm).
#
# Size: `FENFORM_DEMO_H` sets the stack's element size (16 mm by default, a P2 stack, as in the
# tests): about 19 s serially.

# %%
import json
import os

import meshio
import numpy as np
from mpi4py import MPI

import fenform.scenes

comm = MPI.COMM_WORLD
h = float(os.environ.get("FENFORM_DEMO_H", "16.0"))
folder = "results/demo-mould"
A, w = 30.0, 40.0  # the ridge's height and width (mm)

# %% [markdown]
# ## The mould as a user would have it: two STL files
#
# A 241 x 241 grid over 240 mm x 240 mm, triangulated; the part is the crest, |x| < 30 mm and
# |y| < 60 mm. Rank 0 writes the files.

# %%
if comm.rank == 0:
    os.makedirs(folder, exist_ok=True)
    s = np.linspace(-120.0, 120.0, 241)
    X, Y = np.meshgrid(s, s, indexing="ij")
    taper = np.cos(0.5 * np.pi * np.clip((np.abs(Y.ravel()) - 70.0) / 40.0, 0.0, 1.0)) ** 2
    points = np.column_stack([X.ravel(), Y.ravel(), A * np.exp(-(X.ravel() / w) ** 2) * taper])
    i, j = np.meshgrid(np.arange(240), np.arange(240), indexing="ij")
    a = (i * 241 + j).ravel()
    triangles = np.concatenate([np.column_stack([a, a + 241, a + 242]), np.column_stack([a, a + 242, a + 1])])
    meshio.write(f"{folder}/ridge.stl", meshio.Mesh(points, [("triangle", triangles)]), binary=True)
    c = points[triangles].mean(axis=1)
    crest = triangles[(np.abs(c[:, 0]) < 30) & (np.abs(c[:, 1]) < 60)]
    used = np.unique(crest)
    index = np.full(len(points), -1)
    index[used] = np.arange(len(used))
    meshio.write(f"{folder}/crest.stl", meshio.Mesh(points[used], [("triangle", index[crest])]), binary=True)
comm.Barrier()

# %% [markdown]
# ## The forming run: three lines

# %%
summary = fenform.scenes.run("forming", f"{folder}/run", comm=comm, mould=f"{folder}/ridge.stl",
                             part=f"{folder}/crest.stl", h=h, fields=False)
formed = summary["formed"]

# %% [markdown]
# ## What it gives
#
# `summary.json` holds the mould (its chamber, floor, part area, the fit's largest residual), every
# converged step and the formed figures; `formed_preform.vtu` opens in ParaView (the fibre angle
# and direction per cell), `formed_preform.stl` in CAD, and the pictures show the formed stack.

# %%
if comm.rank == 0:
    print(json.dumps(summary["mould"], indent=1))
    print(f"formed at {summary['steps'][-1]['net_pressure_MPa']:.3g} MPa in {summary['wall_time_s']['total']:.1f} s: "
          f"part coverage {formed['part_coverage']:.3f}, distance to the part mean "
          f"{formed['distance_to_part_mean_mm']:.3f} mm, fibre angle to y mean |.| "
          f"{formed['fibre_angle_deg']['mean_abs']:.2f} deg (max {formed['fibre_angle_deg']['max']:.2f})")
    formed_mesh = meshio.read(f"{folder}/run/formed_preform.vtu")
    p = formed_mesh.points
    top = (np.abs(p[:, 0]) < 20) & (np.abs(p[:, 1]) < 50)
    # the distance of each preform node to the ridge's profile (its closest point in the x-z plane)
    xs = np.linspace(-60.0, 60.0, 120_001)
    ridge = np.column_stack([xs, A * np.exp(-(xs / w) ** 2)])
    from scipy.spatial import cKDTree

    lift = cKDTree(ridge).query(p[top][:, [0, 2]])[0]
    print(f"over the crest the preform's mid-surface lies {lift.min():.3f} to {lift.max():.3f} mm from the ridge "
          "(the layers below it: 1.125 mm)")
    assert summary["status"] == "completed" and formed["part_coverage"] == 1.0
    # measured 0.020 to 0.036 mm closer at h = 8 and 16 mm: the penalty's penetration p / k = 0.02 mm
    assert np.all(np.abs(lift - 1.125) < 0.1)
    assert formed["fibre_angle_deg"]["mean_abs"] < 1.0
