"""A user's mould from a triangulated surface or a CAD file: ``MeshedMould``, ``read_mould``.

The forming stages (``fenform.forming``) need of a mould: its height z = T(x, y) and gradient over
the chamber (the tool), the region label of a point (part or not), the part's surface below a
formed point (distance and fibre angle), a quadrature on the part (coverage), the chamber and a
default preform outline. ``TwistedPlate`` answers them analytically; ``MeshedMould`` answers them
for a triangulated mould:

* **the height** is a ``tools.FittedHeight`` (moving least-squares quadratics) of the mould's
  upward-facing vertices, tabulated in a ``tools.HermiteTable``: a C1 surface with its exact
  gradient, which a contact's Newton iteration can follow (the facets' normals jump from
  triangle to triangle). Triangles longer than ``fit_spacing`` (a CAD export's large flat facets)
  are sampled at that spacing; beyond the mould's own x-y extent the floor (its lowest point, or
  ``floor``) is sampled. Accuracy against the analytic twisted plate meshed at h (docs/
  verification.md): O(h^3) in height and O(h^2) in normal where the surface is smooth,
  O([kappa] h^2) and O([kappa] h) within two mesh sizes of a seam where its curvature jumps by
  [kappa].
* **the part** is a set of the mould's triangles (a named group) or a second surface lying on the
  mould; a point is on the part when its x-y projection falls in a part triangle's.

Refused, naming the file and what is wrong (ValueError): a file that cannot be read or holds no
triangles; no part (the group missing or empty); a part or mould that is not a height field
over (x, y) -- triangles facing down or standing vertical in the part, or vertices farther from
the fitted height than ``max_residual`` (an overhang, an undercut, a wall); a part not lying on
the mould.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from .mould import FLOOR, OUTSIDE, PART
from .tools import FittedHeight, HermiteTable
from .tools.mesh_tool import _edges, _orient, _weld

#: the label of the mould outside its part (``evaluate``; the twisted plate's regions are finer)
REST = FLOOR
#: the smallest n_z of a part triangle (its slope at most 89.4 deg: a graph under the diaphragm)
MIN_PART_NZ = 0.01
#: the fit's support radius, in sample spacings (about 14 points within it on a triangulation)
FIT_RADIUS = 2.0
#: the most floor samples a mould's fit takes (``fit_spacing`` against the chamber's size)
MAX_SAMPLES = 4_000_000
#: mm beyond the chamber covered by the height table (a sheet pressed past a wall)
TABLE_MARGIN = 10.0


def _triangle_geometry(P, T):
    """Corners (3 x (n, 3)), longest edge (n,), unit normals (n, 3), areas (n,)."""
    A, B, C = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    cr = np.cross(B - A, C - A)
    area2 = np.linalg.norm(cr, axis=1)
    edge = np.max(np.stack([np.linalg.norm(B - A, axis=1), np.linalg.norm(C - B, axis=1),
                            np.linalg.norm(A - C, axis=1)]), axis=0)
    return (A, B, C), edge, cr / np.maximum(area2, 1e-300)[:, None], 0.5 * area2


def subdivide(P, T, spacing: float):
    """Each triangle cut into m^2 similar ones, m = ceil(longest edge / spacing): the new interior
    points (k, 3) (on the facets; the vertices excluded) and the sub-triangles' centroids (j, 3)
    and areas (j,)."""
    (A, B, C), edge, _, area = _triangle_geometry(P, T)
    m_all = np.maximum(1, np.ceil(edge / spacing - 1e-9).astype(np.int64))
    points, centres, weights = [], [], []
    for m in np.unique(m_all):
        sel = np.flatnonzero(m_all == m)
        i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
        # the lattice points but the three corners (points on shared edges come twice: merged below)
        inner = (i + j <= m) & ~(((i == 0) | (i == m)) & ((j == 0) | (j == m - i)))
        a, b = i[inner] / m, j[inner] / m
        if len(a):
            points.append((A[sel, None] * (1 - a - b)[None, :, None] + B[sel, None] * a[None, :, None]
                           + C[sel, None] * b[None, :, None]).reshape(-1, 3))
        # the sub-triangles' centroids: upward (i, j) with i + j <= m - 1, downward i + j <= m - 2
        up = (i + j <= m - 1)
        au, bu = (i[up] + 1 / 3) / m, (j[up] + 1 / 3) / m
        dn = (i + j <= m - 2)
        ad, bd = (i[dn] + 2 / 3) / m, (j[dn] + 2 / 3) / m
        a, b = np.concatenate([au, ad]), np.concatenate([bu, bd])
        centres.append((A[sel, None] * (1 - a - b)[None, :, None] + B[sel, None] * a[None, :, None]
                        + C[sel, None] * b[None, :, None]).reshape(-1, 3))
        weights.append(np.repeat(area[sel] / (m * m), len(a)))
    cat = lambda v, w: np.concatenate(v) if v else np.zeros((0,) + w)  # noqa: E731
    new = cat(points, (3,))
    if len(new):
        scale = 1e-9 * max(float(np.ptp(P, axis=0).max()), 1.0)
        new = new[np.unique(np.round(new / scale).astype(np.int64), axis=0, return_index=True)[1]]
    return new, cat(centres, (3,)), cat(weights, ())


class MeshedMould:
    """A mould given by a triangulated surface (mm), with its part: what ``fenform.forming`` needs
    of a mould (the module docstring), like ``TwistedPlate``.

    points (n, 3), triangles (m, 3): the mould's surface (any orientation; a closed solid's top
    faces are used); part: a bool mask over the triangles, or a second surface (points,
    triangles) lying on the mould. chamber_margin: the chamber is the mould's x-y bounding box
    grown by this (mm). floor: the floor's height beyond the mould (default its lowest point), sampled
    farther than the fit's radius from the mould (a mould standing above the floor gets a wall
    at its edge, rounded outside it). table: the height table's spacing (mm). fit_spacing: s, the
    fit's radius is ``FIT_RADIUS`` s, and triangles with an edge longer than that radius are
    sampled at spacing s (default: the median edge of the upward faces, at most 5 % of the
    mould's extent). max_residual: the largest distance of a vertex from the fitted height
    (default 0.1 mm + s / 4: a coarse mesh of a crease is rounded by the fit). reference: the
    direction in the x-y plane the fibre angle is measured from (``surface_frame``; the twisted
    plate's span is y). name: for messages (the file). comm: the table is built over its ranks;
    every rank holds the whole mould.

    Attributes: ``table`` (the ``HermiteTable`` a ``GraphTool`` takes), ``fit``, ``chamber_bounds``,
    ``floor``, ``fit_residual_max`` (mm: the largest distance of an upward vertex from the fit, a
    check of the height field, not the tool's accuracy), ``edge_height`` (mm: the highest point of
    the mould's edge above the floor, the wall the fit rounds outside it), ``fit_spacing`` (mm),
    ``vertices``, ``triangles``, ``part_points``, ``part_triangles``, ``median_edge``.
    """

    def __init__(self, points, triangles, part, name: str = "mould", chamber_margin: float = 0.0,
                 floor: float | None = None, table: float = 0.5, fit_spacing: float | None = None,
                 max_residual: float | None = None, reference=(0.0, 1.0), comm=None):
        comm = MPI.COMM_SELF if comm is None else comm
        self.name = name

        def positive(value, what, zero=False):
            v = float(value)
            if not (math.isfinite(v) and (v >= 0 if zero else v > 0)):
                raise ValueError(f"{name}: {what} = {value!r} must be a {'length >= 0' if zero else 'positive length'}"
                                 " (mm)")
            return v

        P0 = np.asarray(points, dtype=float)
        if P0.ndim != 2 or P0.shape[1] != 3 or not np.all(np.isfinite(P0)):
            raise ValueError(f"{name}: the mould's points must be finite (n, 3) coordinates, got shape {P0.shape}"
                             + ("" if P0.ndim != 2 or np.all(np.isfinite(P0)) else " with NaN or inf"))
        P, T = _weld(P0, np.asarray(triangles, dtype=np.int64), 1e-9)
        if len(T) == 0:
            raise ValueError(f"{name}: the mould has no triangles")
        T = _orient(P, T, _edges(T)[1], np.array([0.0, 0.0, 1.0]))
        (_, _, _), edge, normal, area = _triangle_geometry(P, T)
        top = normal[:, 2] > 1e-6  # the faces seen from above (an open surface is oriented up)
        if not np.any(top):
            raise ValueError(f"{name}: no triangle of the mould faces up")
        # the part: triangles of the mould, or a surface of its own
        if isinstance(part, (tuple, list)):
            Q, U = _weld(np.asarray(part[0], dtype=float), np.asarray(part[1], dtype=np.int64), 1e-9)
            if len(U) == 0:
                raise ValueError(f"{name}: the part has no triangles")
            if not np.all(np.isfinite(Q)):
                raise ValueError(f"{name}: the part has NaN or inf coordinates")
            U = _orient(Q, U, _edges(U)[1], np.array([0.0, 0.0, 1.0]))
        else:
            mask = np.asarray(part, dtype=bool)
            if mask.shape != (len(T),):
                raise ValueError(f"{name}: the part mask has {mask.size} entries for {len(T)} triangles")
            if not mask.any():
                raise ValueError(f"{name}: the part has no triangles")
            used = np.unique(T[mask])
            remap = np.full(len(P), -1, dtype=np.int64)
            remap[used] = np.arange(len(used))
            Q, U = P[used], remap[T[mask]]
        _, _, pn, parea = _triangle_geometry(Q, U)
        if pn[:, 2].min() < MIN_PART_NZ:
            i = int(np.argmin(pn[:, 2]))
            c = Q[U[i]].mean(axis=0)
            raise ValueError(f"{name}: the part is not a height field under the diaphragm: a triangle at "
                             f"({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) mm faces {'down' if pn[i, 2] < 0 else 'sideways'} "
                             f"(n_z = {pn[i, 2]:.3g})")
        self.part_points, self.part_triangles = Q, U
        # the chamber and the floor
        Pt = P[np.unique(T[top])]
        m = positive(chamber_margin, "chamber_margin", zero=True)
        lo, hi = Pt[:, :2].min(axis=0) - m, Pt[:, :2].max(axis=0) + m
        self.chamber_bounds = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
        self.chamber_shape = "rectangle"  # (forming.build_stack)
        self.floor = float(P[:, 2].min()) if floor is None else float(floor)
        if not math.isfinite(self.floor):
            raise ValueError(f"{name}: floor = {floor!r} must be a height (mm)")
        # the sample spacing: the median edge, but at most 5 % of the mould's extent (a CAD block
        # of twelve triangles has a median edge of its own size)
        extent = float(np.ptp(Pt[:, :2], axis=0).max())
        median = float(np.median(edge[top]))
        s = min(median, extent / 20) if fit_spacing is None else positive(fit_spacing, "fit_spacing")
        b = TABLE_MARGIN + 3 * FIT_RADIUS * s
        count = ((hi[0] - lo[0] + 2 * b) / s + 1) * ((hi[1] - lo[1] + 2 * b) / s + 1)
        if count > MAX_SAMPLES:
            raise ValueError(f"{name}: fit_spacing = {s:.3g} mm over the {hi[0] - lo[0]:.4g} x {hi[1] - lo[1]:.4g} "
                             f"mm chamber needs {count:.3g} floor samples, more than {MAX_SAMPLES:.3g}")
        # points on the facets carry the chord error: only facets longer than the fit's radius
        # (a CAD export's large flat ones), which would leave it too few points, are sampled
        (_, _, _), top_edge, _, _ = _triangle_geometry(P, T[top])
        extra, _, _ = subdivide(P, T[top][top_edge > FIT_RADIUS * s], s)
        # the floor beyond the mould: a grid of spacing s farther than the fit's radius from the
        # faces' x-y projection, so that the fit over the mould sees the mould alone (a mould standing
        # above the floor has a wall at its edge, rounded outside it)
        gx = np.arange(lo[0] - b, hi[0] + b + s, s)
        gy = np.arange(lo[1] - b, hi[1] + b + s, s)
        G = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        far = self._outside_projection(G, P, T[top], FIT_RADIUS * s)
        floor_points = np.column_stack([G[far], np.full(int(far.sum()), self.floor)])
        self.fit = FittedHeight(np.vstack([Pt, extra, floor_points]), radius=FIT_RADIUS * s)
        # the mould a height field: every upward vertex on the fitted height
        res = self.fit.residual()[: len(Pt)]
        tol = 0.1 + 0.25 * s if max_residual is None else positive(max_residual, "max_residual")
        if np.abs(res).max() > tol:
            i = int(np.argmax(np.abs(res)))
            raise ValueError(f"{name}: the mould is not a height field over (x, y) (an overhang, an undercut or a "
                             f"wall): the vertex at ({Pt[i, 0]:.4g}, {Pt[i, 1]:.4g}, {Pt[i, 2]:.4g}) mm lies "
                             f"{abs(res[i]):.3g} mm from the surface fitted to its neighbours (at most {tol:.3g} mm)")
        self.fit_residual_max = float(np.abs(res).max())
        # the tallest wall at the mould's edge: its boundary's height above the floor
        edges, tri_edges = _edges(T[top])
        boundary = np.unique(edges[np.bincount(tri_edges.ravel(), minlength=len(edges)) == 1])
        self.edge_height = float(np.max(P[boundary, 2]) - self.floor) if len(boundary) else 0.0
        xmin, xmax, ymin, ymax = self.chamber_bounds
        self.table = HermiteTable(self.fit, (xmin - TABLE_MARGIN, xmax + TABLE_MARGIN, ymin - TABLE_MARGIN,
                                             ymax + TABLE_MARGIN), positive(table, "table"), comm=comm,
                                  gradient="differences")
        off = self.table(Q[:, 0], Q[:, 1])[0] - Q[:, 2]
        if np.abs(off).max() > tol + 0.01 * s:
            i = int(np.argmax(np.abs(off)))
            raise ValueError(f"{name}: the part does not lie on the mould: its vertex at ({Q[i, 0]:.4g}, "
                             f"{Q[i, 1]:.4g}, {Q[i, 2]:.4g}) mm is {abs(off[i]):.3g} mm from it")
        r = np.asarray(reference, dtype=float).reshape(-1)
        if not (r.shape == (2,) and np.all(np.isfinite(r)) and np.linalg.norm(r) > 0):
            raise ValueError(f"{name}: reference = {reference!r} must be a direction (x, y)")
        self.reference = np.array([r[0], r[1], 0.0]) / np.linalg.norm(r)
        from matplotlib.tri import Triangulation

        try:
            self._finder = Triangulation(Q[:, 0], Q[:, 1], U).get_trifinder()
        except (ValueError, RuntimeError) as err:
            raise ValueError(f"{name}: the part's triangles overlap in the x-y plane (not a height field): "
                             f"{err}") from err
        self.vertices, self.triangles, self.median_edge, self.fit_spacing = P, T, median, s
        self.part_area_ = float(parea.sum())

    @classmethod
    def from_twisted_plate(cls, plate, h: float, comm=MPI.COMM_WORLD, **kw) -> "MeshedMould":
        """The twisted plate through its gmsh mesh at size h (mm; meshed on rank 0): the mould a
        user's mesh of it would give, to measure the meshed path against the analytic one."""
        data = twisted_plate_surface(plate, h) if comm.rank == 0 else None
        P, T, mask = comm.bcast(data, root=0)
        return cls(P, T, mask, name=f"twisted plate meshed at {h:g} mm", comm=comm, **kw)

    @staticmethod
    def _outside_projection(G, P, T, d):
        """Which x-y points (k, 2) are farther than d from the x-y projection of the triangles."""
        from .tools import MeshTool

        flat = np.column_stack([P[:, :2], np.zeros(len(P))])
        tool = MeshTool(flat, T, orientation=None)
        dist = np.abs(tool.gap(np.column_stack([G, np.zeros(len(G))])))
        return dist > d

    # ------------------------------------------------------------------ what forming asks
    def evaluate(self, x, y, gradient: bool = False):
        """(z, label) or (z, label, grad) at arrays x, y (mm), as ``TwistedPlate.evaluate``: the fitted
        height z (mm, shape of x), labels PART, REST (the rest of the mould and the floor), OUTSIDE
        beyond the chamber (int32), grad z (shape + (2,))."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        z, g = self.table(x, y)
        label = np.where(self._finder(x.ravel(), y.ravel()) >= 0, PART, REST).reshape(x.shape).astype(np.int32)
        xmin, xmax, ymin, ymax = self.chamber_bounds
        label[(x < xmin) | (x > xmax) | (y < ymin) | (y > ymax)] = OUTSIDE
        return (z, label, g) if gradient else (z, label)

    def height(self, x, y):
        """z = T(x, y) (mm, the shape of x), the fitted height at arrays x, y (mm)."""
        return self.table(x, y)[0]

    def surface_frame(self, points):
        """The mould below points (n, 3): its point X = (x, y, T(x, y)), upward unit normal n and the
        unit tangent t along ``reference`` (projected on the tangent plane): the fibre angle is
        measured from t about n (``forming.fibre_angle_deg``)."""
        x = np.asarray(points, dtype=float)
        z, g = self.table(x[:, 0], x[:, 1])
        n = np.column_stack([-g, np.ones(len(z))])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        t = self.reference - (n @ self.reference)[:, None] * n
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        return np.column_stack([x[:, :2], z]), n, t

    def part_quadrature(self, n: int = 48):
        """Points on the part (k, 3) and their areas (k,): the part's triangles cut to about 1/n of
        the part's extent (the centroid rule)."""
        ext = float(np.ptp(self.part_points[:, :2], axis=0).max())
        _, c, w = subdivide(self.part_points, self.part_triangles, max(ext / n, 1e-6))
        return c, w

    def part_area(self, n: int = 48) -> float:
        """The part's area (mm^2), the sum of its triangles' (``n``: for ``TwistedPlate``'s signature)."""
        return self.part_area_

    def outline(self, which: str = "part", n: int | None = None) -> np.ndarray:
        """The part's outline in the x-y plane (k, 2), the longest boundary loop of its triangles."""
        if which != "part":
            raise ValueError(f"outline: a meshed mould has only the part's outline, got {which!r}")
        edges, tri_edges = _edges(self.part_triangles)
        count = np.bincount(tri_edges.ravel(), minlength=len(edges))
        bnd = edges[count == 1]
        nxt = {}
        for a, b in bnd:
            nxt.setdefault(a, []).append(b)
            nxt.setdefault(b, []).append(a)
        loops, seen = [], set()
        for start in nxt:
            if start in seen:
                continue
            loop, prev, cur = [start], None, start
            seen.add(start)
            while True:
                cand = [v for v in nxt[cur] if v != prev and v not in seen]
                if not cand:
                    break
                prev, cur = cur, cand[0]
                seen.add(cur)
                loop.append(cur)
            loops.append(loop)
        loop = max(loops, key=len)
        return self.part_points[loop, :2]

    def preform_outline(self, margin: float, spacing: float = 4.0) -> np.ndarray:
        """The default flat preform (closed, counter-clockwise, not repeated): the convex hull of the
        part's x-y projection grown by ``margin`` mm (its corners rounded by arcs), resampled at
        about ``spacing`` mm along its length (the chamber mesh runs a spline through the points:
        close ones would make it wiggle)."""
        from scipy.spatial import ConvexHull

        xy = self.part_points[:, :2]
        a = np.linspace(0, 2 * math.pi, 32, endpoint=False)
        ring = xy[ConvexHull(xy).vertices][:, None, :] + margin * np.stack([np.cos(a), np.sin(a)], -1)[None]
        pts = ring.reshape(-1, 2) if margin > 0 else xy[ConvexHull(xy).vertices]
        pts = pts[ConvexHull(pts).vertices]
        # each hull edge cut into pieces of at most ``spacing``, its corners kept; corners closer than
        # spacing / 4 to the last one kept merged (the arcs' points)
        out = []
        for a, b in zip(pts, np.roll(pts, -1, axis=0)):
            if out and np.linalg.norm(a - out[-1]) < spacing / 4:
                continue
            k = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
            out.extend(a + (b - a) * (np.arange(k)[:, None] / k))
        return np.array(out)


# ---------------------------------------------------------------------------------- files
def twisted_plate_surface(plate, h: float):
    """(points (n, 3), triangles (m, 3), part mask (m,)) of the twisted plate's gmsh mesh at size h
    (mm), meshed on the calling rank alone: the surface a user's mesh of the mould would be."""
    from . import compat

    md = plate.build(MPI.COMM_SELF, h)
    T = compat.geometry_dofmap(md.mesh)[:, :3].copy()
    mask = np.zeros(len(T), dtype=bool)
    mask[md.cell_tags.indices[md.cell_tags.values == md.names["part"]]] = True
    return md.mesh.geometry.x.copy(), T, mask


def write_stl_pair(folder, points, triangles, part) -> tuple[Path, Path]:
    """A mould as a user would hand it in: ``mould.stl`` (all triangles) and ``part.stl`` (those of
    the bool mask ``part``, its vertices renumbered), binary STL in ``folder``; the paths. Serial."""
    import meshio

    folder = Path(folder)
    meshio.write(folder / "mould.stl", meshio.Mesh(points, [("triangle", triangles)]), binary=True)
    used = np.unique(triangles[part])
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    meshio.write(folder / "part.stl", meshio.Mesh(points[used], [("triangle", remap[triangles[part]])]),
                 binary=True)
    return folder / "mould.stl", folder / "part.stl"


def _read_surface(path):
    """(points, triangles) of a surface file meshio reads (quadrilaterals split in two), on the
    calling rank."""
    import meshio

    m = meshio.read(path)
    tris = []
    for c in m.cells:
        if c.type == "triangle":
            tris.append(c.data)
        elif c.type == "quad":
            tris += [c.data[:, [0, 1, 2]], c.data[:, [0, 2, 3]]]
    if not tris:
        kinds = ", ".join(c.type for c in m.cells) or "none"
        raise ValueError(f"no triangles or quadrilaterals (cells: {kinds})")
    P = np.asarray(m.points, dtype=float)
    if P.shape[1] == 2:
        P = np.column_stack([P, np.zeros(len(P))])
    return P, np.vstack(tris).astype(np.int64)


def _gmsh_surface(path, h: float, part_name: str):
    """(points, triangles, part mask) of a .msh (its 2D physical group ``part_name``) or a STEP/IGES
    file (its surfaces labelled ``part_name``, ``mould._label_match``; meshed at size h)."""
    from .meshing import gmsh_session
    from .mould import _label_match

    cad = path.suffix.lower() in (".step", ".stp", ".iges", ".igs")
    with gmsh_session("mould", MPI.COMM_SELF) as g:
        if cad:
            g.option.setNumber("Geometry.OCCImportLabels", 1)
            g.model.occ.importShapes(str(path))
            g.model.occ.synchronize()
            part_tags = [t for d, t in g.model.getEntities(2)
                         if _label_match(g.model.getEntityName(d, t), (part_name,)) is not None]
            labels = sorted({g.model.getEntityName(d, t) for d, t in g.model.getEntities(2)} - {""})
            g.option.setNumber("Mesh.MeshSizeMax", h)
            g.option.setNumber("Mesh.MeshSizeMin", 0.0)
            g.model.mesh.generate(2)
        else:
            g.merge(str(path))
            names = {g.model.getPhysicalName(d, t): t for d, t in g.model.getPhysicalGroups(2)}
            part_tags = [int(e) for e in g.model.getEntitiesForPhysicalGroup(2, names[part_name])] \
                if part_name in names else []
            labels = sorted(names)
        tags, xyz, _ = g.model.mesh.getNodes()
        P = np.asarray(xyz).reshape(-1, 3)
        pos = np.full(int(np.max(tags)) + 1, -1, np.int64)
        pos[np.asarray(tags, np.int64)] = np.arange(len(tags))
        tris, mask = [], []
        for _, s in g.model.getEntities(2):
            for et, nodes in zip(*g.model.mesh.getElements(2, s)[::2]):
                props = g.model.mesh.getElementProperties(et)
                nn, corners = props[3], props[5]
                e = pos[np.asarray(nodes, np.int64).reshape(-1, nn)]
                t = e[:, :3] if corners == 3 else np.concatenate([e[:, [0, 1, 2]], e[:, [0, 2, 3]]])
                tris.append(t)
                mask.append(np.full(len(t), s in part_tags))
    if not tris:
        raise ValueError("no surface triangles")
    if not part_tags:
        raise ValueError(f"no surface named '{part_name}' (found: {', '.join(labels) or 'none'})")
    return P, np.vstack(tris), np.concatenate(mask)


def read_mould(path, part: str = "part", h: float = 4.0, comm=MPI.COMM_WORLD, **kw) -> MeshedMould:
    """A ``MeshedMould`` from a file: STEP or IGES (the part: the surfaces labelled ``part``; meshed
    with gmsh at size ``h`` mm, which only these take), gmsh ``.msh`` (the part: the 2D physical group ``part``), or any
    surface meshio reads (STL, OBJ, PLY, VTU, ...: the part is then a second such file, ``part`` its
    path). Rank 0 reads, every rank gets the mould. ``kw``: ``MeshedMould``'s options. Raises
    ValueError naming the file and what is wrong."""
    path = Path(path)
    if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0):
        raise ValueError(f"mould '{path}': the mesh size h = {h!r} must be a positive length (mm)")
    data, err = None, None
    if comm.rank == 0:
        try:
            if not path.is_file():
                raise ValueError("no such file")
            if path.suffix.lower() in (".msh", ".step", ".stp", ".iges", ".igs"):
                P, T, mask = _gmsh_surface(path, float(h), part)
                data = (P, T, mask)
            else:
                P, T = _read_surface(path)
                part_path = Path(part)
                if part == "part" or part_path.suffix == "":
                    raise ValueError(f"a {path.suffix or 'plain'} file has no named surfaces: give the part as a "
                                     "second surface file (part = FILE)")
                if not part_path.is_file():
                    raise ValueError(f"the part file '{part}': no such file")
                try:
                    Q, U = _read_surface(part_path)
                except Exception as e:
                    raise ValueError(f"the part file '{part}': {e}") from e
                data = (P, T, (Q, U))
        except Exception as e:  # reported on every rank
            err = str(e) or type(e).__name__
    data, err = comm.bcast((data, err), root=0)
    if err is not None:
        raise ValueError(f"mould '{path}': {err}")
    return MeshedMould(data[0], data[1], data[2], name=f"mould '{path}'", comm=comm, **kw)


__all__ = ["MeshedMould", "read_mould", "subdivide", "twisted_plate_surface", "write_stl_pair", "REST"]
