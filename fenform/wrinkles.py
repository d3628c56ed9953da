"""Shape measures of a formed sheet: wrinkles, folds and the footprint (numpy, on a gathered
triangle surface: ``post.gather_surface``'s points and triangles, on rank 0).

* ``smoothed(points, triangles, length)``: the surface with its features shorter than ``length``
  removed, by k = ceil((length / h)^2) sweeps of Laplacian smoothing (x <- x + 1/2 (mean of the
  neighbours - x); the rim's vertices take their rim neighbours only, so the rim is smoothed
  along itself), h the mean edge length: the diffusion of k sweeps spreads over about
  h sqrt(k) = length.
* ``deviation(points, triangles, length)``: the out-of-plane deviation of every vertex from that
  smoothed surface, ((I - S)^2 x) . n_s (mm), S the smoothing, n_s the smoothed surface's
  area-weighted vertex normal. Smoothing moves a curved surface inwards by about
  kappa length^2 / 4 (a bowl of curvature kappa); that offset is itself smooth, so the second
  pass of I - S removes it (to the curvature's variation over ``length``), while a feature
  shorter than ``length``, which S removes, passes both whole.
* ``wrinkles(points, triangles, dev, threshold, holders)``: the crests, connected sets of
  vertices with dev > ``threshold``; per crest its height and its angle about the z axis, and
  that angle's distance from the nearest holder (deg); the amplitude max dev - min dev (peak to
  valley); folds, the triangles whose normal turns against the smoothed one (n . n_s < 0).
* ``footprint_modes(points, rim, modes)``: the rim's top-view radius r(theta) about the z axis
  and its Fourier amplitudes |c_m| / c_0 (c_m the m-th coefficient of r(theta), integrated by the
  trapezoidal rule over the rim's vertices in angle): a circle gives 0 for every m >= 1, a
  square footprint a fourth mode.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def _edges(triangles):
    t = np.asarray(triangles, dtype=np.int64)
    e = np.sort(np.vstack([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    return edges, edges[counts == 1]  # all edges, the boundary's


def rim_vertices(triangles) -> np.ndarray:
    """The vertices on the surface's boundary (sorted indices)."""
    return np.unique(_edges(triangles)[1])


def _adjacency(n, edges):
    i, j = edges.T
    A = sp.coo_matrix((np.ones(2 * len(edges)), (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    return A


def smoothed(points, triangles, length: float, spacing_of=None) -> np.ndarray:
    """The points (or any vertex field) of the surface smoothed over ``length`` (mm); see the
    module docstring. ``spacing_of``: the points whose edges give h (default ``points``)."""
    x = np.asarray(points, dtype=float).copy()
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"smoothing length must be positive (mm), got {length!r}")
    edges, rim_edges = _edges(triangles)
    ref = x if spacing_of is None else np.asarray(spacing_of, dtype=float)
    h = float(np.mean(np.linalg.norm(ref[edges[:, 0]] - ref[edges[:, 1]], axis=1)))
    sweeps = int(np.ceil((length / h) ** 2))
    n = len(x)
    A = _adjacency(n, edges)
    rim = np.unique(rim_edges)
    A_rim = _adjacency(n, rim_edges)
    on_rim = np.zeros(n, bool)
    on_rim[rim] = True
    A = sp.diags((~on_rim).astype(float)) @ A + sp.diags(on_rim.astype(float)) @ A_rim
    deg = np.asarray(A.sum(axis=1)).ravel()
    M = sp.diags(1.0 / np.maximum(deg, 1.0)) @ A
    for _ in range(sweeps):
        x = 0.5 * x + 0.5 * (M @ x)
    return x


def vertex_normals(points, triangles) -> np.ndarray:
    """Area-weighted unit vertex normals (n, 3) of a triangle surface."""
    x, t = np.asarray(points, dtype=float), np.asarray(triangles, dtype=np.int64)
    fn = np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]])
    vn = np.zeros_like(x)
    for k in range(3):
        np.add.at(vn, t[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def deviation(points, triangles, length: float) -> tuple[np.ndarray, np.ndarray]:
    """(dev (n,), smoothed points (n, 3)): the signed out-of-plane deviation (mm) of every vertex
    from the surface smoothed over ``length``."""
    x = np.asarray(points, dtype=float)
    xs = smoothed(x, triangles, length)
    rough = x - xs
    rough = rough - smoothed(rough, triangles, length, spacing_of=x)
    return np.einsum("ij,ij->i", rough, vertex_normals(xs, triangles)), xs


def _angle_deg(x):
    return np.degrees(np.arctan2(x[..., 1], x[..., 0])) % 360.0


def wrinkles(points, triangles, dev, threshold: float, holders=(), smoothed_points=None) -> dict:
    """The crests above ``threshold`` (mm) and the folds; see the module docstring. ``holders``:
    the holders' angles about the z axis (deg); ``smoothed_points``: for the folds."""
    x, t, dev = np.asarray(points, dtype=float), np.asarray(triangles, dtype=np.int64), np.asarray(dev, dtype=float)
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"wrinkle threshold must be positive (mm), got {threshold!r}")
    edges, _ = _edges(t)
    up = dev > threshold
    keep = up[edges[:, 0]] & up[edges[:, 1]]
    A = _adjacency(len(x), edges[keep])
    _, label = connected_components(A, directed=False)
    crests = []
    holders = np.asarray(holders, dtype=float)
    for lab in np.unique(label[up]):
        ids = np.flatnonzero(up & (label == lab))
        top = ids[np.argmax(dev[ids])]
        angle = float(_angle_deg(x[top]))
        crest = {"height_mm": float(dev[top]), "angle_deg": angle, "radius_mm": float(np.hypot(*x[top, :2])),
                 "vertices": int(len(ids))}
        if holders.size:
            d = np.abs((angle - holders + 180.0) % 360.0 - 180.0)
            crest["from_holder_deg"] = float(d.min())
        crests.append(crest)
    crests.sort(key=lambda c: c["angle_deg"])
    folds = 0
    if smoothed_points is not None:
        xs = np.asarray(smoothed_points, dtype=float)
        fn = np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]])
        fs = np.cross(xs[t[:, 1]] - xs[t[:, 0]], xs[t[:, 2]] - xs[t[:, 0]])
        folds = int(np.sum(np.einsum("ij,ij->i", fn, fs) < 0))
    return {"count": len(crests), "amplitude_mm": float(dev.max() - dev.min()) if len(dev) else 0.0,
            "max_mm": float(dev.max()) if len(dev) else 0.0, "threshold_mm": float(threshold),
            "folded_triangles": folds, "crests": crests}


def footprint_modes(points, rim, modes=(1, 2, 3, 4, 8)) -> dict:
    """The rim's top-view radius r(theta) and its Fourier amplitudes; see the module docstring.
    Returns mean, min and max radius (mm) and ``mode_<m>`` = |c_m| / c_0."""
    x = np.asarray(points, dtype=float)[np.asarray(rim)]
    th = np.arctan2(x[:, 1], x[:, 0])
    r = np.hypot(x[:, 0], x[:, 1])
    order = np.argsort(th)
    th, r = th[order], r[order]
    # periodic trapezoid: each vertex weighs half the angles to its neighbours
    gaps = np.diff(np.r_[th, th[0] + 2 * np.pi])
    w = 0.5 * (gaps + np.roll(gaps, 1))
    c0 = float(np.sum(w * r) / (2 * np.pi))
    out = {"mean_radius_mm": c0, "min_radius_mm": float(r.min()), "max_radius_mm": float(r.max())}
    for m in modes:
        cm = np.sum(w * r * np.exp(-1j * m * th)) / np.pi  # the amplitude of cos(m theta - phase)
        out[f"mode_{m}"] = float(abs(cm) / c0)
    return out
