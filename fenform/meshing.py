"""gmsh geometry and meshing. gmsh runs on rank 0 only; dolfinx distributes the mesh.

Physical groups are looked up by name, never by number.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

from mpi4py import MPI

from . import compat


@contextlib.contextmanager
def gmsh_session(name: str, comm=MPI.COMM_WORLD, verbosity: int = 0):
    """An initialised gmsh with a fresh model on rank 0 of ``comm`` (a no-op elsewhere)."""
    import gmsh

    rank = comm.rank
    if rank == 0:
        gmsh.initialize()
        gmsh.option.setNumber("General.Terminal", 1 if verbosity else 0)
        gmsh.option.setNumber("General.Verbosity", verbosity)
        gmsh.model.add(name)
    try:
        yield gmsh
    finally:
        if rank == 0:
            gmsh.finalize()


@dataclass
class MeshData:
    mesh: object
    cell_tags: object
    facet_tags: object
    names: dict  # physical group name -> tag


def _physical_names(gmsh, comm, dim: int) -> dict:
    names = {}
    if comm.rank == 0:
        for d, tag in gmsh.model.getPhysicalGroups():
            if d == dim:
                names[gmsh.model.getPhysicalName(d, tag)] = tag
    return comm.bcast(names, root=0)


def _check_radius_and_size(radius: float, h: float):
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius!r}")
    if not (h > 0 and h < radius):
        raise ValueError(f"h must be positive and smaller than the radius, got {h!r}")


def disk(radius: float, h: float, comm=MPI.COMM_WORLD, order: int = 1) -> MeshData:
    """A flat circular disc of ``radius`` (mm) in the x-y plane, triangles of size ~h.

    Physical groups: surface ``sheet``, boundary curve ``rim``.
    """
    _check_radius_and_size(radius, h)
    with gmsh_session("disk", comm) as gmsh:
        if comm.rank == 0:
            s = gmsh.model.occ.addDisk(0.0, 0.0, 0.0, radius, radius)
            gmsh.model.occ.synchronize()
            gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [s]), "sheet")
            curves = [c for _, c in gmsh.model.getBoundary([(2, s)], oriented=False)]
            tag = gmsh.model.addPhysicalGroup(1, curves)
            gmsh.model.setPhysicalName(1, tag, "rim")
            gmsh.option.setNumber("Mesh.CharacteristicLengthMin", h)
            gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
            gmsh.option.setNumber("Mesh.Algorithm", 6)  # Frontal-Delaunay: well-shaped triangles
            gmsh.model.mesh.generate(2)
            if order > 1:
                gmsh.model.mesh.setOrder(order)
        names = {**_physical_names(gmsh, comm, 2), **_physical_names(gmsh, comm, 1)}
        mesh, ct, ft = compat.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0, gdim=2)
    return MeshData(mesh, ct, ft, names)


def sphere(radius: float, h: float, comm=MPI.COMM_WORLD, order: int = 1) -> MeshData:
    """A closed spherical surface of ``radius`` (mm) about the origin, triangles of size ~h (gdim 3).

    The sphere (gmsh OCC ``addSphere``) is cut by the three coordinate planes
    into eight octant patches, so the great circles x = 0, y = 0, z = 0 are
    mesh edges and the six points (+-R, 0, 0), (0, +-R, 0), (0, 0, +-R) are
    mesh vertices (where rigid-body modes can be removed by point constraints
    compatible with a spherically symmetric deformation). Only the surface
    is meshed. Physical group: surface ``sheet``.
    """
    import math

    _check_radius_and_size(radius, h)
    with gmsh_session("sphere", comm) as gmsh:
        if comm.rank == 0:
            occ = gmsh.model.occ
            ball = occ.addSphere(0.0, 0.0, 0.0, radius)
            L = 1.5 * radius
            planes = []
            for axis in ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)):
                r = occ.addRectangle(-L, -L, 0.0, 2 * L, 2 * L)
                if any(axis):
                    occ.rotate([(2, r)], 0.0, 0.0, 0.0, *axis, math.pi / 2)
                planes.append((2, r))
            occ.fragment([(3, ball)], planes)
            occ.synchronize()
            model = gmsh.model
            patches = model.getBoundary(model.getEntities(3), combined=True, oriented=False)
            keep = {2: {t for _, t in patches}}
            keep[1] = {abs(t) for _, t in model.getBoundary(patches, combined=False, oriented=False)}
            keep[0] = {abs(t) for _, t in model.getBoundary([(1, c) for c in keep[1]], combined=False,
                                                            oriented=False)}
            model.removeEntities(model.getEntities(3))
            for d in (2, 1, 0):
                drop = [(d, t) for _, t in model.getEntities(d) if t not in keep[d]]
                if drop:
                    model.removeEntities(drop)
            model.setPhysicalName(2, model.addPhysicalGroup(2, sorted(keep[2])), "sheet")
            gmsh.option.setNumber("Mesh.CharacteristicLengthMin", h)
            gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
            gmsh.option.setNumber("Mesh.Algorithm", 6)
            model.mesh.generate(2)
            if order > 1:
                model.mesh.setOrder(order)
        names = _physical_names(gmsh, comm, 2)
        mesh, ct, ft = compat.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3)
    return MeshData(mesh, ct, ft, names)


#: the shapes of a chamber (``chamber_sheet``)
CHAMBER_SHAPES = ("rectangle", "disc")


def chamber_sheet(bounds, inset, h: float, comm=MPI.COMM_WORLD, far_size: float | None = None,
                  near: float = 60.0, far: float = 150.0, shape: str = "rectangle") -> MeshData:
    """A flat sheet, the rectangle ``bounds`` = (xmin, xmax, ymin, ymax) or (``shape = "disc"``)
    the disc inscribed in that square, with an embedded region.

    ``inset``: a closed outline (n, 2) strictly inside the sheet (not repeated at the end),
    the boundary of the embedded region (e.g. the preform), meshed conformingly (a spline
    through the points). Triangles of size ``h`` within ``near`` mm of the inset, growing
    linearly to ``far_size`` (default 2.5 h) at ``far`` mm; size h all over the inset. Physical groups: surfaces
    ``inset`` and ``outer``, curves ``rim`` (the sheet's boundary) and ``inset_boundary``. Raises
    ``ValueError`` for bounds that are not a rectangle (for a disc: a square), an inset not inside
    the sheet, a ``shape`` not in ``CHAMBER_SHAPES`` or h <= 0.
    """
    import numpy as np

    xmin, xmax, ymin, ymax = (float(b) for b in bounds)
    pts = np.asarray(inset, dtype=float)
    if shape not in CHAMBER_SHAPES:
        raise ValueError(f"chamber_sheet: shape must be one of {CHAMBER_SHAPES}, got {shape!r}")
    if not (xmax > xmin and ymax > ymin):
        raise ValueError(f"chamber_sheet: bounds must be (xmin, xmax, ymin, ymax) with positive sides, got {bounds}")
    if shape == "disc" and not abs((xmax - xmin) - (ymax - ymin)) <= 1e-9 * (xmax - xmin):
        raise ValueError(f"chamber_sheet: a disc chamber needs square bounds, got {bounds}")
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise ValueError("chamber_sheet: inset must be an (n >= 3, 2) array of outline points")
    cx, cy, radius = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax), 0.5 * (xmax - xmin)
    if shape == "disc":
        if not np.hypot(pts[:, 0] - cx, pts[:, 1] - cy).max() < radius:
            raise ValueError("chamber_sheet: the inset outline must lie strictly inside the disc")
    elif not (pts[:, 0].min() > xmin and pts[:, 0].max() < xmax and pts[:, 1].min() > ymin
              and pts[:, 1].max() < ymax):
        raise ValueError("chamber_sheet: the inset outline must lie strictly inside the rectangle")
    if not h > 0:
        raise ValueError(f"h must be positive, got {h!r}")
    far_size = 2.5 * h if far_size is None else float(far_size)
    with gmsh_session("chamber", comm) as gmsh:
        if comm.rank == 0:
            occ = gmsh.model.occ
            rect = occ.addRectangle(xmin, ymin, 0.0, xmax - xmin, ymax - ymin) if shape == "rectangle" \
                else occ.addDisk(cx, cy, 0.0, radius, radius)
            ptags = [occ.addPoint(x, y, 0.0) for x, y in pts]
            curve = occ.addSpline(ptags + [ptags[0]])
            region = occ.addPlaneSurface([occ.addCurveLoop([curve])])
            occ.fragment([(2, rect)], [(2, region)])
            occ.synchronize()
            surfs = [t for _, t in gmsh.model.getEntities(2)]
            inner = min(surfs, key=lambda t: occ.getMass(2, t))
            outer = [t for t in surfs if t != inner]
            inner_curves = [abs(t) for _, t in gmsh.model.getBoundary([(2, inner)], oriented=False)]
            all_curves = {abs(t) for _, t in gmsh.model.getBoundary([(2, t) for t in outer], combined=False,
                                                                    oriented=False)}
            rim = sorted(all_curves - set(inner_curves))
            model = gmsh.model
            model.setPhysicalName(2, model.addPhysicalGroup(2, [inner]), "inset")
            model.setPhysicalName(2, model.addPhysicalGroup(2, outer), "outer")
            model.setPhysicalName(1, model.addPhysicalGroup(1, rim), "rim")
            model.setPhysicalName(1, model.addPhysicalGroup(1, inner_curves), "inset_boundary")
            f = model.mesh.field
            dist = f.add("Distance")
            f.setNumbers(dist, "CurvesList", inner_curves)
            f.setNumber(dist, "NumPointsPerCurve", max(200, int(4 * len(pts))))
            grow = f.add("Threshold")
            f.setNumber(grow, "InField", dist)
            f.setNumber(grow, "SizeMin", h)
            f.setNumber(grow, "SizeMax", far_size)
            f.setNumber(grow, "DistMin", near)
            f.setNumber(grow, "DistMax", far)
            const = f.add("MathEval")
            f.setString(const, "F", repr(float(h)))
            inside = f.add("Restrict")  # size h all over the inset, however far from its boundary
            f.setNumber(inside, "InField", const)
            f.setNumbers(inside, "SurfacesList", [inner])
            size = f.add("Min")
            f.setNumbers(size, "FieldsList", [grow, inside])
            f.setAsBackgroundMesh(size)
            gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
            gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
            gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
            gmsh.option.setNumber("Mesh.Algorithm", 6)
            model.mesh.generate(2)
        names = {**_physical_names(gmsh, comm, 2), **_physical_names(gmsh, comm, 1)}
        mesh, ct, ft = compat.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0, gdim=2)
    return MeshData(mesh, ct, ft, names)
