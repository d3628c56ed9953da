"""The scene ``twisted-plate-pipeline`` end to end at a coarse mesh: surrogate forming,
un-forming, the steered first pass and one correction, each stage's output in its folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fenform.scenes import run


@pytest.mark.slow
def test_pipeline_first_pass_and_correction(tmp_path_factory, comm):
    """At h = 16 mm (design_h 8 mm), two CTS courses: the first pass forms within 5 deg of the
    design over 90 % of the part with a p95 under half the surrogate's (measured 97 %, 4.38
    against 15.79 deg); the kinematic un-drape's trajectories, formed the same way, do too
    (measured 94 %, 5.29 deg); the CTS floor of the first pass (the two courses' tows against the
    flat fibres that would form onto the design) is under 3 deg at the p95 (measured 2.43; one
    course: 4.9 at 8 mm); the correction, a least-squares CTS projection of the design pulled
    back through the first pass, course by course, lowers the mean deviation (measured 1.95 ->
    0.88 deg); the loop stops when the p95 does not improve by the tolerance or after
    max_iterations; every stage completed, in its own folder. Each run's deviation distribution
    is the inverse of its area-weighted CDF: non-decreasing, from 0 to the max, through the p95
    and the median."""
    out = comm.bcast(str(tmp_path_factory.mktemp("pipeline")) if comm.rank == 0 else None, root=0)
    s = run("twisted-plate-pipeline", out, comm=comm, h=16.0, design_h=8.0, max_iterations=2, courses=2,
            pictures=False)
    assert s["status"] == "completed"
    assert all(st["status"] == "completed" for st in s["stages"].values())
    first, ud, kinematic = s["passes"][0], s["surrogate"], s["kinematic"]
    assert first["below_5"] > 0.9 and first["p95_deg"] < 0.5 * ud["p95_deg"], (first, ud)
    assert kinematic["below_5"] > 0.9 and kinematic["p95_deg"] < 0.5 * ud["p95_deg"], (kinematic, ud)
    second = s["passes"][1]
    assert second["mean_deg"] < first["mean_deg"], (first, second)
    gain = first["p95_deg"] - second["p95_deg"]
    assert len(s["passes"]) == (2 if gain < 0.1 else 3)
    assert s["best"]["p95_deg"] == min(p["p95_deg"] for p in s["passes"])
    for r in s["passes"]:  # the CTS floor: the tows against the flat fibres that would form onto the design
        assert 0 < r["cts_floor_deg"]["p95"] < r["cts_floor_deg"]["max"] < 90
    assert first["cts_floor_deg"]["p95"] < 3.0
    for r in (ud, kinematic, *s["passes"]):
        q, f = np.array(r["cdf_deg"]), np.array(r["cdf_area_fraction"])
        assert np.all(np.diff(q) >= 0) and q[0] >= 0 and q[-1] == r["max_deg"]
        assert q[np.argmin(np.abs(f - 0.95))] == r["p95_deg"] and q[np.argmin(np.abs(f - 0.5))] == r["median_deg"]
    if comm.rank == 0:
        for name in ("surrogate", "unforming", "pass0", "kinematic_preform", "kinematic", "correction1", "preform1",
                     "pass1"):
            assert (Path(out) / name / "summary.json").exists(), name
