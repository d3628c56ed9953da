# ---
# jupytext:
#   formats: py:percent
# ---
# %% [markdown]
# # Inflating a clamped Ogden membrane
#
# A flat disc of radius $R = 50$ mm and thickness $H = 1$ mm, incompressible
# two-term Ogden material in the Abaqus convention,
# $W = H \sum_i \frac{2\mu_i}{\alpha_i^2}(\lambda_1^{\alpha_i} + \lambda_2^{\alpha_i}
# + (\lambda_1\lambda_2)^{-\alpha_i} - 3)$, clamped at its rim and inflated by a
# follower pressure $p$ acting on the deformed surface:
#
# $$ \int_{\Omega_0} \frac{\partial W}{\partial \mathbf u}\cdot\delta\mathbf u \,\mathrm dA
#    - \int_{\Omega_0} p\, (\mathbf f_1 \times \mathbf f_2)\cdot \delta\mathbf u \,\mathrm dA = 0 .$$
#
# This demo shows how the library's pieces compose: a gmsh mesh, a `Sheet`
# (kinematics), a material energy, a follower load, a `NonlinearProblem`
# (PETSc SNES with its own options prefix) and a `LoadStepper`. The apex
# height is checked against the axisymmetric membrane equations solved by
# shooting (`fenform.reference`). The `inflation` scene does the same with
# output files and pictures: `fenform run inflation`.

# %%
import os

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import ufl
from mpi4py import MPI

from fenform import meshing, post, reference
from fenform.kinematics import Sheet
from fenform.materials import Ogden
from fenform.solvers import LoadStepper, NonlinearProblem

h = float(os.environ.get("FENFORM_DEMO_H", "2.0"))  # mesh size, mm
p_final = 0.004  # MPa

# %% [markdown]
# Mesh, kinematics and energy. The sheet's displacement has three components
# on a flat 2D mesh; `sheet.dx` carries a quadrature rule suited to it.

# %%
disc = meshing.disk(radius=50.0, h=h, comm=MPI.COMM_WORLD)
sheet = Sheet(disc.mesh, degree=1)
ogden = Ogden()  # Sun et al. (2021) Table 2, H = 1 mm
p = dolfinx.fem.Constant(disc.mesh, 0.0)
v = ufl.TestFunction(sheet.V)
residual = ufl.derivative(ogden.energy(sheet) * sheet.dx, sheet.u, v) - sheet.pressure_virtual_work(p, v)

# %% [markdown]
# Clamp the rim and solve. The flat disc has no out-of-plane stiffness, so
# Newton starts from a small cap; the load p = p_final t^3 makes the apex
# (which grows as p^(1/3)) roughly linear in t for the predictor.

# %%
mesh = disc.mesh
mesh.topology.create_connectivity(1, 2)
rim = dolfinx.mesh.exterior_facet_indices(mesh.topology)
bc = sheet.clamp(rim)
problem = NonlinearProblem(residual, sheet.u, [bc], prefix="demo_",
                           options={"ksp_type": "gmres", "pc_type": "hypre", "ksp_rtol": 1e-4})


def set_load(t):
    p.value = p_final * t**3


sheet.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 10.0 * (1 - (x[0] ** 2 + x[1] ** 2) / 2500)]))
stepper = LoadStepper(problem, set_load, dt0=0.5)
stepper.run(converged_start=np.zeros_like(sheet.u.x.array))

# %%
apex = post.point_values(sheet.u, [[0.0, 0.0, 0.0]])[0, 2]
exact = reference.inflation_apex([p_final])[0]
if MPI.COMM_WORLD.rank == 0:
    print(f"h = {h} mm: apex {apex:.4f} mm, shooting solution {exact:.4f} mm, "
          f"error {100 * abs(apex - exact) / exact:.3f} %")
# measured 0.854 %, 0.277 % and 0.053 % at h = 8, 4 and 2 mm (an observed rate of 1.6 to 2.4)
assert abs(apex - exact) / exact < 0.012 * (h / 8) ** 1.6 + 2e-4
