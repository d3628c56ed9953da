"""Shape measures of a formed sheet (``fenform.wrinkles``) on surfaces of known shape.

* the footprint's Fourier modes of r(theta) = R (1 + e cos(4 theta)): mode 4 = e, the others 0;
* the deviation from the smoothed surface: a short wave on a plane is kept, whole (its amplitude),
  a bowl deeper than the wave is not a wrinkle (its deviation stays below a tenth of the wave's);
* the crests of a rim wave of n lobes: n wrinkles, their angles and their distance from holders,
  the amplitude peak to valley; folds: a triangle turned over is found;
* bad lengths and thresholds refused.

Numpy on rank 0's arrays: the same on every rank.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from fenform import wrinkles


def disc(R=100.0, rings=40, height=None):
    """A triangulated disc (points (n, 3), triangles), rings of vertices every R / rings."""
    pts = [[0.0, 0.0]]
    for k in range(1, rings + 1):
        r = R * k / rings
        n = 6 * k
        th = 2 * np.pi * np.arange(n) / n
        pts += list(np.c_[r * np.cos(th), r * np.sin(th)])
    p = np.asarray(pts)
    tri = Delaunay(p).simplices
    z = np.zeros(len(p)) if height is None else height(p[:, 0], p[:, 1])
    return np.c_[p, z], tri


def test_footprint_modes_of_a_lobed_rim():
    pts, tri = disc()
    rim = wrinkles.rim_vertices(tri)
    assert len(rim) == 240
    th = np.arctan2(pts[rim, 1], pts[rim, 0])
    e = 0.03
    moved = pts.copy()
    moved[rim, :2] *= (1 + e * np.cos(4 * th))[:, None]
    m = wrinkles.footprint_modes(moved, rim)
    assert m["mean_radius_mm"] == pytest.approx(100.0, rel=1e-12)
    assert m["mode_4"] == pytest.approx(e, rel=1e-9)
    for k in (1, 2, 3, 8):
        assert m[f"mode_{k}"] < 1e-12
    assert wrinkles.footprint_modes(pts, rim)["mode_4"] < 1e-12


def test_deviation_keeps_short_waves_and_smooths_long_ones():
    A, lam = 0.8, 10.0
    pts, tri = disc(height=lambda x, y: A * np.sin(2 * np.pi * x / lam))
    dev, _ = wrinkles.deviation(pts, tri, 30.0)
    inner = np.hypot(pts[:, 0], pts[:, 1]) < 60
    assert np.max(dev[inner]) == pytest.approx(A, rel=0.1)
    assert np.min(dev[inner]) == pytest.approx(-A, rel=0.1)
    bowl, tri = disc(height=lambda x, y: (x**2 + y**2) / 2000.0)  # 5 mm deep over the radius
    dev_b, _ = wrinkles.deviation(bowl, tri, 30.0)
    assert np.max(np.abs(dev_b[inner])) < 0.1 * A


def test_rim_wave_gives_its_crests_and_the_holders_angles():
    n, A = 6, 1.5
    pts, tri = disc(height=lambda x, y: A * np.cos(n * np.arctan2(y, x)) * (np.hypot(x, y) / 100.0) ** 4)
    dev, xs = wrinkles.deviation(pts, tri, 60.0)
    w = wrinkles.wrinkles(pts, tri, dev, 0.5, holders=(15.0, 105.0, 195.0, 285.0), smoothed_points=xs)
    assert w["count"] == n
    angles = np.array([c["angle_deg"] for c in w["crests"]])
    assert np.allclose(np.sort(angles), 60.0 * np.arange(n), atol=1.0)
    # crests at 0, 60, ... deg: 15 deg from the holders at 15 and 195 deg, 45 from 105 and 285
    assert sorted(round(c["from_holder_deg"]) for c in w["crests"]) == [15, 15, 15, 15, 45, 45]
    assert w["amplitude_mm"] == pytest.approx(2 * A, rel=0.15)
    assert w["folded_triangles"] == 0
    folded = pts.copy()
    t0 = tri[0]
    # turn one triangle over: swap the in-plane position of one vertex across the opposite edge
    a, b, c = folded[t0]
    mid = 0.5 * (b + c)
    folded[t0[0]] = a + 2.2 * (mid - a)
    assert wrinkles.wrinkles(folded, tri, dev, 0.5, smoothed_points=xs)["folded_triangles"] >= 1


def test_bad_lengths_and_thresholds_are_refused():
    pts, tri = disc(rings=4)
    with pytest.raises(ValueError, match="smoothing length"):
        wrinkles.deviation(pts, tri, 0.0)
    with pytest.raises(ValueError, match="threshold"):
        wrinkles.wrinkles(pts, tri, np.zeros(len(pts)), -1.0)
