"""The fibre-deviation measures (``forming.tangent_angle_deg``, ``top_view_angle_deg``,
``post.weighted_stats``) on fields whose answer is known, and the steered preform's inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fenform import forming, post
from fenform.config import ConfigError
from fenform.scenes import load


def _frame(n, seed=0):
    """Random unit normals and a unit tangent of each."""
    rng = np.random.default_rng(seed)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    t = np.cross(nrm, rng.normal(size=(n, 3)))
    return nrm, t / np.linalg.norm(t, axis=1, keepdims=True)


def test_a_design_turned_by_three_degrees_deviates_by_three():
    """Fibres turned by 3 deg about the normal are 3 deg off in the tangent plane, whatever the
    frame; a fibre of the other sign is the same fibre; a component along the normal is ignored."""
    nrm, a = _frame(200)
    b = np.cos(np.radians(3.0)) * a + np.sin(np.radians(3.0)) * np.cross(nrm, a)
    assert np.allclose(forming.tangent_angle_deg(a, b, nrm), 3.0, atol=1e-10)
    assert np.allclose(forming.tangent_angle_deg(a, -b + 0.3 * nrm, nrm), 3.0, atol=1e-10)
    assert np.allclose(forming.tangent_angle_deg(a, a, nrm), 0.0, atol=1e-6)


@pytest.mark.parametrize("alpha", [0.0, 20.0, 50.0])
def test_top_view_on_a_tilted_plane(alpha):
    """On a plane tilted by alpha about the x axis, a fibre theta off the x axis in the plane is
    seen from above at theta_p, tan theta_p = tan theta cos alpha."""
    ca, sa = np.cos(np.radians(alpha)), np.sin(np.radians(alpha))
    theta = np.radians(np.linspace(1.0, 80.0, 40))
    a = np.tile([1.0, 0.0, 0.0], (len(theta), 1))
    b = np.column_stack([np.cos(theta), np.sin(theta) * ca, np.sin(theta) * sa])
    want = np.degrees(np.arctan(np.tan(theta) * ca))
    assert np.allclose(forming.top_view_angle_deg(a, b), want, atol=1e-10)
    nrm = np.tile([0.0, -sa, ca], (len(theta), 1))
    assert np.allclose(forming.tangent_angle_deg(a, b, nrm), np.degrees(theta), atol=1e-10)


def test_weighted_statistics():
    """Two values with weights 3 and 1: the mean, the rms, the fractions below, the median and p95 of the
    weighted distribution (the smallest value whose cumulative weight reaches the fraction); a
    value of no weight does not count, however large; a large sample's p95 is NumPy's."""
    s = post.weighted_stats([1.0, 5.0], [3.0, 1.0], below=(2.0, 5.0))
    assert s["mean"] == pytest.approx(2.0) and s["max"] == 5.0
    assert s["rms"] == pytest.approx(math.sqrt((3 * 1.0 + 25.0) / 4))
    assert s["below_2"] == pytest.approx(0.75) and s["below_5"] == pytest.approx(0.75)
    assert s["median"] == 1.0 and s["p95"] == 5.0
    assert post.weighted_percentile([0.0, 1.0, 100.0], [1.0, 1.0, 0.0], 95.0) == 1.0
    assert post.weighted_percentile([0.0, 10.0], [0.9, 0.1], 50.0) == 0.0
    v = np.random.default_rng(1).normal(size=20001)
    assert post.weighted_percentile(v, np.ones_like(v), 95.0) == pytest.approx(np.percentile(v, 95.0), abs=1e-3)
    q = np.arange(101.0)
    assert np.array_equal(post.weighted_percentile(v, np.abs(v), q),
                          [post.weighted_percentile(v, np.abs(v), p) for p in q])  # an array of q at once
    assert np.isnan(post.weighted_stats([1.0], [0.0])["p95"])
    with pytest.raises(ValueError, match="finite"):
        post.weighted_stats([np.nan], [1.0])


def test_a_steered_preform_needs_an_unforming_run(tmp_path):
    """A folder without an un-forming run's outline and trajectory, or with a malformed one, is
    refused before any work, naming the file."""
    with pytest.raises(ConfigError, match="outline.csv"):
        load("twisted-plate-forming", [f"preform={tmp_path}"])
    (tmp_path / "outline.csv").write_text("x_mm,y_mm\n0,0\n10,0\n10,10\n0,0\n")
    (tmp_path / "fibre_path.csv").write_text("x_mm,y_mm\n0,10\n0,5\n0,0\n")
    with pytest.raises(ConfigError, match="monotonically"):
        load("twisted-plate-forming", [f"preform={tmp_path}"])
    (tmp_path / "fibre_path.csv").write_text("x_mm,y_mm\n0,0\n1,nan\n")
    with pytest.raises(ConfigError, match="fibre_path.csv"):
        load("twisted-plate-forming", [f"preform={tmp_path}"])


def _part_patch(plate, n=24):
    """A triangulated patch of the part (vertices on it, (eta, s) grid inset from its edges) and
    each cell's span tangent and normal at its parameter midpoint."""
    e, s = np.meshgrid(np.linspace(0.05, 0.95, n), np.linspace(-0.4, 0.4, n), indexing="ij")
    s = s * plate.chord(e)
    P = plate.point(e.ravel(), s.ravel())
    k = np.arange(n * n).reshape(n, n)
    q = np.stack([k[:-1, :-1], k[1:, :-1], k[1:, 1:], k[:-1, 1:]], -1).reshape(-1, 4)
    T = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    em, sm = e.ravel()[T].mean(axis=1), s.ravel()[T].mean(axis=1)
    d = 1e-6
    span = plate.point(em + d, sm) - plate.point(em - d, sm)
    return P, T, span / np.linalg.norm(span, axis=1, keepdims=True), plate.normal(em, sm)


def test_a_formed_field_turned_by_three_degrees_differs_by_three(tmp_path):
    """Two formed fields on a patch of the part, the second's fibres turned by 3 deg about the
    part's normal: every statistic of their difference is 3 deg; a field against itself 0. The
    formed preform is read back from the file a forming run writes; a folder without one is
    refused, naming the file."""
    import meshio

    from fenform.mould import TwistedPlate

    plate = TwistedPlate()
    P, T, a, nrm = _part_patch(plate)
    b = np.cos(np.radians(3.0)) * a + np.sin(np.radians(3.0)) * np.cross(nrm, a)
    meshio.write(tmp_path / "formed_preform.vtu", meshio.Mesh(P, [("triangle", T)], cell_data={"fibre_direction": [b]}))
    turned = forming.read_formed_preform(tmp_path)
    d = forming.fibre_field_difference(plate, (P, T, a), turned)
    assert d["cells"] == len(T)
    for key in ("mean", "rms", "median", "p95", "max"):
        assert d[key] == pytest.approx(3.0, abs=1e-8), key
    assert forming.fibre_field_difference(plate, turned, turned)["max"] < 1e-6
    with pytest.raises(FileNotFoundError, match="formed_preform.vtu"):
        forming.read_formed_preform(tmp_path / "nothing")
