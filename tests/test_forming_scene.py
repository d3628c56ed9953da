"""The forming scene run whole: to its forming pressure at a coarse mesh, and a run that a PETSc
error stops, which must end as a failure with the last converged state reported."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fenform.io import read_history
from fenform.scenes import run
from fenform.solvers import NonlinearProblem, SolverError


def _folder(tmp_path_factory, comm, name):
    return comm.bcast(str(tmp_path_factory.mktemp(name)) if comm.rank == 0 else None, root=0)


@pytest.mark.slow
def test_forming_reaches_the_forming_pressure(formed_16mm, comm):
    """The main job at a coarse mesh: the ramp, the hold and the final static equilibria reach
    0.02 MPa; the preform lies on the part (covers all of it, within 0.5 mm of the offset surface,
    penetrating it by less than 0.1 mm); the diaphragm history ends in the final state; the mean
    fibre angle to the span is the h = 16 mm figure of docs/performance.md (10.43 deg, one mesh on
    both Debians: 10.4284 deg with dolfinx 0.5.2 and 0.9.0), within 0.05 deg."""
    folder, s = formed_16mm
    assert s["status"] == "completed"
    stages = [r["stage"] for r in s["steps"]]
    assert stages[0] == "dynamic" and stages[-1] == "equilibrium"
    assert s["steps"][-1]["net_pressure_MPa"] == pytest.approx(0.02, rel=1e-12)
    f = s["formed"]
    assert f["part_coverage"] == 1.0
    assert f["distance_to_part_max_mm"] < 0.5
    assert f["max_penetration_part_mm"] < 0.1
    assert f["fibre_angle_deg"]["mean"] == pytest.approx(10.428, abs=0.05)
    assert f["fibre_angle_deg"]["min"] < f["fibre_angle_deg"]["mean"] < f["fibre_angle_deg"]["max"] < 30.0
    if comm.rank == 0:
        t, frames = read_history(f"{folder}/diaphragm_history.json")
        assert t[-1] == pytest.approx(0.02, rel=1e-12) and np.all(np.isfinite(frames))


@pytest.mark.slow
def test_petsc_error_in_a_solve_ends_the_run_as_a_failure(tmp_path_factory, comm, monkeypatch):
    """A PETSc error inside a Newton solve, from the 20th tangent of the dynamic steps on (the
    factorisation package set to one that does not exist: every later factorisation raises): the
    steps are cut back, then the run ends as a failure. summary.json says "failed", names the
    PETSc error and the last converged step; the figures and pictures are those of that step, and
    the traceback is in error.log."""
    original = NonlinearProblem._jacobian
    count = {"n": 0}

    def jacobian(self, snes, x, A, P):
        original(self, snes, x, A, P)
        if self.prefix == "forming_dynamic_":
            count["n"] += 1
            if count["n"] == 20:
                pc = snes.getKSP().getPC()
                pc.reset()
                pc.setFactorSolverType("no-such-package")

    monkeypatch.setattr(NonlinearProblem, "_jacobian", jacobian)
    folder = _folder(tmp_path_factory, comm, "petsc_error")
    with pytest.raises(SolverError, match="forming failed after step .*PETSc error"):
        run("twisted-plate-forming", folder, comm=comm, h=16.0, fields=False)
    s = json.loads((Path(folder) / "summary.json").read_text())
    assert s["status"] == "failed" and "no-such-package" in s["error"]
    steps = len(s["steps"])
    assert steps > 0 and s["failed_after"]["step"] == steps and s["failed_after"]["stage"] == "dynamic"
    assert s["failed_after"]["net_pressure_MPa"] == s["steps"][-1]["net_pressure_MPa"] < 0.02
    assert s["formed"]["state"].startswith("the last converged step")
    assert s["formed"]["part_coverage"] > 0.0 and np.isfinite(s["formed"]["fibre_angle_deg"]["mean"])
    for name in ("formed_fibre_angle.png", "diaphragm_stretch.png"):
        assert (Path(folder) / name).stat().st_size > 10_000
    assert "Traceback" in (Path(folder) / "error.log").read_text()
