"""Rigid tools: one interface for the signed gap and the outward normal.

Every tool answers, for a batch of points ``x`` (an (n, 3) array, mm),

    gap, normal = tool.gap_and_normal(x)

with ``gap`` (n,) the *signed distance* (mm) to the tool surface -- positive outside (above) the
tool, negative for a point that penetrates it (``GraphTool``: a projected gap, see there) -- and
``normal`` (n, 3) the outward unit normal of the surface at the closest point.
``tool.closest_points(x)`` gives the closest points, ``tool.query(x)`` all three at once. Queries
are vectorised numpy (no Python loop over points) and purely local: under MPI each rank asks about
its own points; a meshed tool is small and is replicated on every rank, so no communication
happens after the tool is built. A contact penalty then reads, e.g., ``k * min(gap, 0) * normal``
(``fenform.contact``).

Modules and tools
-----------------
``base``           ``RigidTool``, the interface (and the linearisation of its answers); ``ToolQuery``.
``analytic``       ``Plane(point, normal)``: the half-space below the plane is the tool;
                   ``Dome(radius, height, fillet)``: a spherical cap on a base plane, filleted;
                   ``Sphere(center, radius)``: a solid ball (``inverted=True``: a spherical cavity);
                   ``Cylinder(point, axis, radius)``: an infinite solid cylinder (``inverted=True``: a bore).
``height_field``   ``HeightField(f, grad_f)``: the solid below the graph z = f(x, y), with the *true*
                   closest point (Newton projection onto the graph);
                   ``GraphTool(evaluate)``: the solid below z = f(x, y), with the cheap *projected*
                   gap (z - f) n_z (no closest-point search; for contact);
                   ``HermiteTable(evaluate, bounds, spacing)``: a height and its gradient tabulated on a
                   grid (bicubic Hermite): a cheap ``evaluate`` for ``GraphTool``.
``mesh_tool``      ``MeshTool``: a triangulated surface, from arrays, from a dolfinx ``MeshData``
                   (gathered to all ranks), from a gmsh ``.msh``; ``closest_point_on_triangles``,
                   ``icosphere``.
``compose``        ``ToolUnion(tools)``: the union of solids (gap = min of the gaps);
                   ``Offset(tool, distance)``: the tool grown by ``distance`` along its normal (a layer
                   of that thickness lying on it); ``Inverted(tool)``: its complement (a female
                   mould); ``Translated(tool, offset)``: moved rigidly (a moving tool).

The other modules import ``base`` and nothing else of the package; nothing here imports
``fenform.contact``.
"""

from .analytic import Cylinder, Dome, Plane, Sphere
from .base import RigidTool, ToolQuery
from .compose import Inverted, Offset, ToolUnion, Translated
from .height_field import FittedHeight, GraphTool, HeightField, HermiteTable
from .mesh_tool import MeshTool, closest_point_on_triangles, icosphere

# the private helpers, importable from the package too
from .base import _any_perpendicular, _as_points, _normalise_rows, _unit, _vector3  # noqa: F401
from .height_field import _differenced_hessian  # noqa: F401
from .mesh_tool import _angle, _edges, _gmsh_running, _gmsh_triangles, _orient, _project, _weld  # noqa: F401

__all__ = [
    "RigidTool", "ToolQuery", "Plane", "Sphere", "Cylinder", "HeightField", "MeshTool", "ToolUnion",
    "GraphTool", "HermiteTable", "FittedHeight", "Offset", "Dome", "Inverted", "Translated",
    "closest_point_on_triangles", "icosphere",
]
