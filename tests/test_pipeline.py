"""The scene ``twisted-plate-pipeline`` end to end at a coarse mesh: surrogate forming,
un-forming, the steered first pass and one correction, each stage's output in its folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from fenform.scenes import run


@pytest.mark.slow
def test_pipeline_first_pass_and_correction(tmp_path_factory, comm):
    """At h = 16 mm (design_h 8 mm): the first pass forms within 5 deg of the design over 90 %
    of the part with a p95 under half the surrogate's; the correction, a least-squares CTS
    projection of the design pulled back through the first pass, lowers the mean deviation
    (measured 2.25 -> 1.39 deg); the loop stops when the p95 does not improve by the tolerance
    (measured 4.79 -> 5.08 deg: what CTS cannot lay across the chord stays) or after
    max_iterations; every stage completed, in its own folder."""
    out = comm.bcast(str(tmp_path_factory.mktemp("pipeline")) if comm.rank == 0 else None, root=0)
    s = run("twisted-plate-pipeline", out, comm=comm, h=16.0, design_h=8.0, max_iterations=2, pictures=False)
    assert s["status"] == "completed"
    assert all(st["status"] == "completed" for st in s["stages"].values())
    first, ud = s["passes"][0], s["surrogate"]
    assert first["below_5"] > 0.9 and first["p95_deg"] < 0.5 * ud["p95_deg"], (first, ud)
    second = s["passes"][1]
    assert second["mean_deg"] < first["mean_deg"], (first, second)
    gain = first["p95_deg"] - second["p95_deg"]
    assert len(s["passes"]) == (2 if gain < 0.1 else 3)
    assert s["best"]["p95_deg"] == min(p["p95_deg"] for p in s["passes"])
    if comm.rank == 0:
        for name in ("surrogate", "unforming", "pass0", "correction1", "preform1", "pass1"):
            assert (Path(out) / name / "summary.json").exists(), name
