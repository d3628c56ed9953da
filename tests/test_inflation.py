"""The inflation scene against the axisymmetric membrane equations (shooting, scipy).

The finite element apex height at every converged load step is compared with
``fenform.reference.inflation_apex``, an independent solution of the
Yang-Feng axisymmetric membrane equations; the error must fall at the rate of
linear elements (second order in h) and be below 0.05 % at h = 1 mm.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

from fenform import reference, scenes

COARSE = (8.0, 4.0, 2.0)


def _run(tmp_root, h, **kw):
    comm = MPI.COMM_WORLD
    folder = comm.bcast(str(tmp_root / f"h{h}") if comm.rank == 0 else None)
    return scenes.run("inflation", folder, h=h, fields=False, pictures=False, **kw)


@pytest.fixture(scope="module")
def tmp_root(tmp_path_factory):
    comm = MPI.COMM_WORLD
    path = tmp_path_factory.mktemp("inflation") if comm.rank == 0 else None
    import pathlib

    return pathlib.Path(comm.bcast(str(path) if path else None))


@pytest.fixture(scope="module")
def coarse_runs(tmp_root):
    return {h: _run(tmp_root, h) for h in COARSE}


def _apex_errors(summary):
    p = np.array([s["pressure_MPa"] for s in summary["steps"]])
    apex = np.array([s["apex_mm"] for s in summary["steps"]])
    ref = reference.inflation_apex(p)
    return p, (apex - ref) / ref


def test_summary_contents(coarse_runs):
    s = coarse_runs[4.0]
    assert s["h"] == 4.0 and s["dofs"] > 0 and s["status"] == "completed"
    assert s["steps"][-1]["pressure_MPa"] == pytest.approx(0.004, rel=1e-12)
    pressures = [st["pressure_MPa"] for st in s["steps"]]
    assert pressures == sorted(pressures) and len(pressures) >= 2
    assert all(st["newton_iterations"] > 0 for st in s["steps"])


def test_apex_every_step_close_to_ode(coarse_runs):
    """Every converged step at h = 2 mm within 0.1 % of the ODE (measured: 0.05 %)."""
    p, err = _apex_errors(coarse_runs[2.0])
    assert np.all(np.abs(err) < 1e-3), err


def test_apex_converges_at_second_order(coarse_runs):
    """Observed rate of the final apex error in h, fitted on log-log (measured ~1.9)."""
    hs = np.array(COARSE)
    errs = np.array([abs(_apex_errors(coarse_runs[h])[1][-1]) for h in COARSE])
    rate = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 1.6 < rate < 2.6, (rate, errs)
    assert errs[-1] < errs[0] / 8


@pytest.mark.slow
def test_apex_target_at_1mm(tmp_root):
    """The accuracy target: at h = 1 mm the apex error is below 0.05 % (measured 0.017 %)."""
    s = _run(tmp_root, 1.0)
    p, err = _apex_errors(s)
    assert abs(err[-1]) < 5e-4, err


@pytest.mark.serial
def test_two_ranks_give_the_same_results(coarse_runs, tmp_path):
    """`mpirun -n 2 fenform run inflation` reproduces the serial apex history to 1e-8."""
    out = tmp_path / "mpi"
    cmd = ["mpirun", "-n", "2", sys.executable, "-m", "fenform", "-q", "run", "inflation",
           "--set", "h=4", "--set", "fields=false", "--set", "pictures=false", "--out", str(out)]
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "OMPI_MCA_rmaps_base_oversubscribe": "1"}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr
    par = json.loads((out / "summary.json").read_text())
    ser = coarse_runs[4.0]
    assert par["ranks"] == 2 and par["dofs"] == ser["dofs"]
    assert [s["pressure_MPa"] for s in par["steps"]] == pytest.approx([s["pressure_MPa"] for s in ser["steps"]])
    assert [s["apex_mm"] for s in par["steps"]] == pytest.approx([s["apex_mm"] for s in ser["steps"]], rel=1e-8)
