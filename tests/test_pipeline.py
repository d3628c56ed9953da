"""The scene ``twisted-plate-pipeline``: its input checks, and the scene end to end at a coarse
mesh (the UD surrogate's forming, the un-forming through it, the kinematic baseline formed, the
un-forming through the baseline's forming, the steered first pass and up to two corrections),
each stage's output in its folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fenform.config import ConfigError
from fenform.scenes import load, run


@pytest.mark.parametrize("kw, match", [
    ({"kinematic_baseline": "false"}, "parameter 'kinematic_baseline': false needs surrogate=ud"),
    ({"surrogate": "flat"}, "parameter 'surrogate'"),
    ({"courses": 17}, "parameter 'courses'"),
    ({"chamber": "200,400"}, "parameter 'chamber'"),
])
def test_pipeline_refuses_bad_input(kw, match):
    with pytest.raises(ConfigError, match=match):
        load("twisted-plate-pipeline", [f"{k}={v}" for k, v in kw.items()])


def test_pipeline_accepts_the_ud_surrogate_without_the_baseline():
    _, v = load("twisted-plate-pipeline", ["surrogate=ud", "kinematic_baseline=false"])
    assert v["surrogate"] == "ud" and not v["kinematic_baseline"]


@pytest.mark.slow
def test_pipeline_first_pass_and_correction(tmp_path_factory, comm):
    """At h = 16 mm (design_h 8 mm), two CTS courses, the first pass un-formed through the
    kinematic baseline's forming (the default surrogate): the first pass forms within 5 deg of
    the design over 90 % of the part with a p95 under half the UD surrogate's (measured 99 %,
    3.37 against 15.79 deg), and nearer the design than the kinematic baseline it was un-formed
    through, in the mean and at the p95 (measured 0.96 against 2.12 and 3.37 against 5.29 deg;
    through the UD surrogate the first pass was 1.95 and 4.38 deg); the baseline itself is over
    90 % under 5 deg (94 %); the CTS floor of the first pass (the two courses' tows against the
    flat fibres that would form onto the design) is under 3 deg at the p95 (measured 2.28); the
    corrections stay within 5 deg over 90 % of the part; the loop stops when the p95 does not
    improve by the tolerance or after max_iterations and keeps the best pass; every stage
    completed, in its own folder. Each run's deviation distribution is the inverse of its
    area-weighted CDF: non-decreasing, from 0 to the max, through the p95 and the median. (The
    correction's convergence is tested on a map with a known fixed point, test_unforming.py; here,
    with two courses near their floor, no correction need improve on the first pass: measured
    p95 3.37 -> 3.20 -> 3.60 deg, the mean 0.96 -> 1.10 -> 1.02 deg.)"""
    out = comm.bcast(str(tmp_path_factory.mktemp("pipeline")) if comm.rank == 0 else None, root=0)
    s = run("twisted-plate-pipeline", out, comm=comm, h=16.0, design_h=8.0, max_iterations=2, courses=2,
            pictures=False)
    assert s["status"] == "completed"
    assert all(st["status"] == "completed" for st in s["stages"].values())
    first, ud, kinematic = s["passes"][0], s["surrogate"], s["kinematic"]
    assert first["unformed_through"] == "kinematic" and first["preform"] == "kinematic_unforming"
    assert first["below_5"] > 0.9 and first["p95_deg"] < 0.5 * ud["p95_deg"], (first, ud)
    assert first["mean_deg"] < kinematic["mean_deg"] and first["p95_deg"] < kinematic["p95_deg"], (first, kinematic)
    assert kinematic["below_5"] > 0.9 and kinematic["p95_deg"] < 0.5 * ud["p95_deg"], (kinematic, ud)
    assert all(r["below_5"] > 0.9 for r in s["passes"][1:])
    gains = [a["p95_deg"] - b["p95_deg"] for a, b in zip(s["passes"], s["passes"][1:])]
    assert all(g >= 0.1 for g in gains[:-1]) and (gains[-1] < 0.1 or len(gains) == 2), gains
    assert s["best"]["p95_deg"] == min(p["p95_deg"] for p in s["passes"])
    for r in s["passes"]:  # the CTS floor: the tows against the flat fibres that would form onto the design
        assert 0 < r["cts_floor_deg"]["p95"] < r["cts_floor_deg"]["max"] < 90
    assert first["cts_floor_deg"]["p95"] < 3.0
    for r in (ud, kinematic, *s["passes"]):
        q, f = np.array(r["cdf_deg"]), np.array(r["cdf_area_fraction"])
        assert np.all(np.diff(q) >= 0) and q[0] >= 0 and q[-1] == r["max_deg"]
        assert q[np.argmin(np.abs(f - 0.95))] == r["p95_deg"] and q[np.argmin(np.abs(f - 0.5))] == r["median_deg"]
    if comm.rank == 0:
        for name in ("surrogate", "unforming", "kinematic_preform", "kinematic", "kinematic_unforming", "pass0",
                     "correction1", "preform1", "pass1"):
            assert (Path(out) / name / "summary.json").exists(), name


@pytest.mark.slow
@pytest.mark.serial
def test_a_failed_correction_ends_the_loop_and_keeps_the_passes(tmp_path, monkeypatch):
    """A correction whose forming fails (a SolverError, injected here into the first
    correction's forming) ends the loop: the scene completes with the passes before it, the
    failed stage is recorded as failed (its own summary too), ``loop_stopped`` names the
    correction and the error, and the best pass is among the passes that completed."""
    from fenform.scenes.twisted_plate_forming import TwistedPlateForming
    from fenform.solvers import SolverError

    form = TwistedPlateForming.run

    def form_or_fail(v, out):
        if str(v["preform"]).endswith("preform1"):
            raise SolverError("no static equilibrium found (injected)")
        return form(v, out)

    monkeypatch.setattr(TwistedPlateForming, "run", staticmethod(form_or_fail))
    s = run("twisted-plate-pipeline", tmp_path, h=16.0, design_h=8.0, max_iterations=2, courses=1, surrogate="ud",
            kinematic_baseline=False, pictures=False)
    assert s["status"] == "completed"
    assert s["stages"]["pass1"]["status"] == "failed" and s["stages"]["correction1"]["status"] == "completed"
    assert "correction 1" in s["loop_stopped"] and "(injected)" in s["loop_stopped"]
    assert [p["stage"] for p in s["passes"]] == ["pass0"] and s["best"]["stage"] == "pass0"
    assert json.loads((tmp_path / "pass1" / "summary.json").read_text())["status"] == "failed"
    assert "pass2" not in s["stages"]
