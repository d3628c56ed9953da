"""The fibre-deviation measures (``forming.tangent_angle_deg``, ``top_view_angle_deg``,
``post.weighted_stats``) on fields whose answer is known, and the steered preform's inputs."""

from __future__ import annotations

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
    """Two values with weights 3 and 1: the mean, the fractions below, the median and p95 of the
    weighted distribution (the smallest value whose cumulative weight reaches the fraction); a
    value of no weight does not count, however large; a large sample's p95 is NumPy's."""
    s = post.weighted_stats([1.0, 5.0], [3.0, 1.0], below=(2.0, 5.0))
    assert s["mean"] == pytest.approx(2.0) and s["max"] == 5.0
    assert s["below_2"] == pytest.approx(0.75) and s["below_5"] == pytest.approx(0.75)
    assert s["median"] == 1.0 and s["p95"] == 5.0
    assert post.weighted_percentile([0.0, 1.0, 100.0], [1.0, 1.0, 0.0], 95.0) == 1.0
    assert post.weighted_percentile([0.0, 10.0], [0.9, 0.1], 50.0) == 0.0
    v = np.random.default_rng(1).normal(size=20001)
    assert post.weighted_percentile(v, np.ones_like(v), 95.0) == pytest.approx(np.percentile(v, 95.0), abs=1e-3)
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
