"""The forming scene (``twisted-plate-forming``): its input checks, and the scene run whole.

* at its defaults at h = 16 mm: the forming pressure reached, the preform on the part (covering
  it, close to it, barely penetrating it), the mean fibre angle of docs/performance.md;
* a run that a PETSc error stops, and one that breaks a penetration bound, end as failures with
  the last converged state reported;
* bad input refused naming the key; the defaults accepted;
* coarse runs to 0.004 MPa: the quasi-static driver through volume control; the dynamic driver
  ends at the quasi-static state (the contact smoothing narrowed on the way); the ``coulomb``
  interface with a friction that sticks ends at the tied stack's state, with a low one it slips;
  preform bending on a P2 stack ends at the P1 tied state to discretisation error.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fenform import forming
from fenform.config import ConfigError
from fenform.io import read_history
from fenform.mould import TwistedPlate
from fenform.scenes import load, run
from fenform.solvers import NonlinearProblem, SolverError


def _folder(tmp_path_factory, comm, name):
    return comm.bcast(str(tmp_path_factory.mktemp(name)) if comm.rank == 0 else None, root=0)


@pytest.mark.slow
def test_forming_reaches_the_forming_pressure(formed_16mm, comm):
    """The main job at a coarse mesh: the ramp, the hold and the final static equilibria reach
    0.02 MPa; the preform lies on the part (covers all of it, within 0.5 mm of the offset surface,
    penetrating it by less than 0.1 mm); the diaphragm history ends in the final state; the
    area-weighted mean fibre angle to the span is the P1 h = 16 mm figure of docs/performance.md
    (10.558 deg; one mesh on both Debians, whose runs took the same steps), within 0.05 deg."""
    folder, s = formed_16mm
    assert s["status"] == "completed"
    stages = [r["stage"] for r in s["steps"]]
    assert stages[0] == "dynamic" and stages[-1] == "equilibrium"
    assert s["steps"][-1]["net_pressure_MPa"] == pytest.approx(0.02, rel=1e-12)
    f = s["formed"]
    assert f["part_coverage"] == 1.0
    assert f["distance_to_part_max_mm"] < 0.5
    assert f["max_penetration_part_mm"] < 0.1
    assert f["fibre_angle_deg"]["mean"] == pytest.approx(10.558, abs=0.05)
    assert f["fibre_angle_deg"]["min"] < f["fibre_angle_deg"]["mean"] < f["fibre_angle_deg"]["max"] < 30.0
    if comm.rank == 0:
        t, frames = read_history(f"{folder}/diaphragm_history.json")
        assert t[-1] == pytest.approx(0.02, rel=1e-12) and np.all(np.isfinite(frames))


#: the formed preform of a P2 stack at h = 8 mm, `fenform run twisted-plate-forming --set h=8
#: --set degree=2` (0.02 MPa, 29 088 dofs, 311 s serially): its vertices, triangles and per-cell
#: fibre directions (float32), the reference of the defaults' accuracy (docs/performance.md, section 17)
P2_8MM = Path(__file__).parent / "data" / "formed_p2_8mm.npz"


@pytest.mark.slow
def test_the_defaults_form_the_fibre_field_of_a_finer_mesh(formed_16mm, tmp_path_factory, comm):
    """The scene at its defaults (a P2 stack at h = 16 mm) against the P2 stack at 8 mm, cell by
    cell over the part (``forming.fibre_field_difference``): the fibre field's difference has an
    rms under 0.8 deg and a 95th percentile under 1.5 deg (measured 0.52 and 1.12 deg); the P1
    stack at 16 mm is several degrees off (measured p95 8.0 deg): the comparison tells them apart."""
    folder = _folder(tmp_path_factory, comm, "defaults")
    s = run("twisted-plate-forming", folder, comm=comm, pictures=False, fields=False)
    assert s["parameters"]["h"] == 16.0 and s["parameters"]["degree"] == 2 and s["status"] == "completed"
    if comm.rank == 0:
        z = np.load(P2_8MM)
        reference = (z["points"].astype(float), z["triangles"], z["fibres"].astype(float))
        plate = TwistedPlate()
        d = forming.fibre_field_difference(plate, forming.read_formed_preform(folder), reference)
        assert d["rms"] < 0.8 and d["p95"] < 1.5, d
        p1 = forming.fibre_field_difference(plate, forming.read_formed_preform(formed_16mm[0]), reference)
        assert p1["p95"] > 4.0, p1


@pytest.mark.slow
def test_petsc_error_in_a_solve_ends_the_run_as_a_failure(tmp_path_factory, comm, monkeypatch):
    """A PETSc error inside a Newton solve, from the 20th tangent of the dynamic steps on (the
    factorisation package set to one that does not exist: every later factorisation raises): the
    steps are cut back, then the run ends as a failure. summary.json says "failed", names the
    PETSc error and the last converged step; the figures and pictures are those of that step, and
    the traceback is in error.log."""
    from_tangent = 20
    original = NonlinearProblem._jacobian
    count = {"n": 0}

    def jacobian(self, snes, x, A, P):
        original(self, snes, x, A, P)
        if self.prefix == "forming_dynamic_":
            count["n"] += 1
            if count["n"] == from_tangent:
                pc = snes.getKSP().getPC()
                pc.reset()
                pc.setType("lu")  # (on more ranks the default is every rank's own LU: ``parallel_lu``)
                pc.setFactorSolverType("no-such-package")

    monkeypatch.setattr(NonlinearProblem, "_jacobian", jacobian)
    folder = _folder(tmp_path_factory, comm, "petsc_error")
    with pytest.raises(SolverError, match="forming failed after step .*PETSc error"):
        run("twisted-plate-forming", folder, comm=comm, h=16.0, degree=1, fields=False)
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


@pytest.mark.slow
def test_failure_before_the_first_step_reports_the_start(tmp_path_factory, comm, monkeypatch):
    """Every time step failing (a scripted SolverError): no step converges, and the run still ends
    as its failure promises: status "failed" after step 0 ("start", 0 MPa), the start's figures
    and pictures, the diaphragm history holding the flat start."""
    from fenform.dynamics import Dynamic

    def failing_step(self, dt=None):
        raise SolverError("scripted failure")

    monkeypatch.setattr(Dynamic, "step", failing_step)
    folder = _folder(tmp_path_factory, comm, "fails_at_once")
    with pytest.raises(SolverError, match=r"forming failed after step 0 \(start, net pressure 0 MPa\).*scripted"):
        run("twisted-plate-forming", folder, comm=comm, h=16.0, degree=1, fields=False)
    s = json.loads((Path(folder) / "summary.json").read_text())
    assert s["status"] == "failed" and s["steps"] == [] and s["failed_after"]["step"] == 0
    assert s["formed"]["state"].startswith("the last converged step") and s["diaphragm_history"]["frames"] == 1
    for name in ("formed_fibre_angle.png", "diaphragm_stretch.png"):
        assert (Path(folder) / name).stat().st_size > 10_000


# ------------------------------------------------------------------------------------ input checks

def _values(**kw):
    return load("twisted-plate-forming", [f"{k}={v}" for k, v in kw.items()])


@pytest.mark.parametrize("kw, match", [
    ({"forming_pressure": 0.2}, "forming_pressure"),
    ({"preform_margin": 30.0}, "preform_margin"),
    ({"preform_margin": 23.0}, "corners"),
    ({"chamber": "400"}, "parameter 'chamber': expected two sides"),
    ({"chamber": "200,400"}, "parameter 'chamber': .*do not fit in the chamber"),
    ({"volume_control_to": 0.001}, "volume_control_to"),
    ({"interface": "coulomb", "driver": "quasi-static", "degree": 1}, "interface"),
    ({"interface": "coulomb"}, "set degree = 1 with interface = coulomb"),
    ({"interface": "friction"}, "interface"),
    ({"slip_length": 0.0}, "slip_length"),
    ({"driver": "explicit"}, "driver"),
    ({"alpha": "3.0"}, "diaphragm material"),
    ({"E1": -1.0}, "E1"),
    ({"wrinkling": "tension"}, "wrinkling"),
    ({"bending": True, "degree": 1}, "degree = 2"),
    ({"degree": 2, "interface": "coulomb"}, "interface = tied"),
    ({"degree": 3}, "degree"),
    ({"bending_E1": 0.0}, "bending_E1"),
    ({"tool_table": -0.5}, "tool_table"),
    ({"tool_table": 0.01}, "tool_table"),
    ({"newton_stagnation": 2}, "newton_stagnation"),
    ({"newton_stagnation": -1}, "newton_stagnation"),
    ({"contact_step_limit": -0.1}, "contact_step_limit"),
    ({"step_cooldown": -1}, "step_cooldown"),
    ({"ramp_smoothing": 0.1, "contact_smoothing": 0.0}, "ramp_smoothing"),
])
def test_forming_scene_refuses_bad_input(kw, match):
    with pytest.raises(ConfigError, match=match):
        _values(**kw)


def test_forming_scene_defaults_accepted():
    _, v = _values()
    assert v["forming_pressure"] == 0.02 and v["interface"] == "tied"
    # ramp_smoothing is the dynamic driver's: the quasi-static driver takes a plain penalty ramp
    _, v = _values(driver="quasi-static", contact_smoothing=0.0)
    assert v["ramp_smoothing"] > 0 and v["contact_smoothing"] == 0.0


# ------------------------------------------------------------------------ coarse runs to 0.004 MPa

def _coarse_forming(tmp_path_factory, comm, **kw):
    """A forming run to 0.004 MPa at h = 16 mm, on a P1 stack unless ``degree`` is given."""
    folder = _folder(tmp_path_factory, comm, "forming")
    return folder, run("twisted-plate-forming", folder, comm=comm, h=16.0, forming_pressure=0.004,
                       pictures=False, fields=False, **{"degree": 1, **kw})


@pytest.fixture(scope="module")
def coarse_quasi_static(tmp_path_factory, comm):
    return _coarse_forming(tmp_path_factory, comm, driver="quasi-static")


@pytest.mark.slow
def test_forming_scene_runs_through_volume_control(coarse_quasi_static, comm):
    """A coarse forming run to 0.004 MPa: pressure control, then volume control past the
    soft range; every step converged, the history file reads back, the figures are finite."""
    folder, s = coarse_quasi_static
    assert s["status"] == "completed"
    stages = [r["stage"] for r in s["steps"]]
    assert stages[0] == "pressure" and "volume" in stages
    assert s["steps"][-1]["net_pressure_MPa"] == pytest.approx(0.004, rel=1e-6)
    p = [r["net_pressure_MPa"] for r in s["steps"]]
    assert all(b > a for a, b in zip(p, p[1:]))  # monotone loading
    if comm.rank == 0:
        t, frames = read_history(f"{folder}/diaphragm_history.json")
        # frame 0 the flat start, then one per step
        assert len(t) == len(s["steps"]) + 1 and frames.shape[1:] == (s["dofs"]["stack (diaphragms + preform, tied)"] // 3, 3)
        assert np.all(np.isfinite(frames))
    f = s["formed"]
    assert f["max_penetration_mm"] < 0.1
    assert np.isfinite(f["fibre_angle_deg"]["mean"])
    assert f["part_coverage"] == 1.0  # the preform (10 mm beyond the part's edges) covers all of it


COARSE_DYNAMIC = dict(driver="dynamic", time_steps=10, ramp_time=0.1, hold_time=0.02)


@pytest.fixture(scope="module")
def coarse_dynamic(tmp_path_factory, comm):
    return _coarse_forming(tmp_path_factory, comm, **COARSE_DYNAMIC)


@pytest.mark.slow
def test_forming_repeats_itself(coarse_dynamic, tmp_path_factory, comm):
    """The same input on the same ranks takes the same steps and ends in the same state, to the
    last bit: a second run of the coarse dynamic forming (16 mm to 0.004 MPa) against the first,
    step by step (stage, pressure, Newton iterations, cut-backs, kinetic energy, enclosed volume)
    and in every stored frame of the diaphragms (on more ranks the LU is every rank's own MUMPS,
    ``solvers.parallel_lu``: MUMPS's parallel factorisation did not repeat its last bits)."""
    folder, first = coarse_dynamic
    again_folder = _folder(tmp_path_factory, comm, "again")
    again = run("twisted-plate-forming", again_folder, comm=comm, h=16.0, degree=1, forming_pressure=0.004,
                pictures=False, fields=False, **COARSE_DYNAMIC)
    keys = ("stage", "net_pressure_MPa", "newton_iterations", "cutbacks", "kinetic_energy_mJ", "enclosed_volume_mm3")
    assert [[r.get(k) for k in keys] for r in again["steps"]] == [[r.get(k) for k in keys] for r in first["steps"]]
    assert again["formed"]["fibre_angle_deg"] == first["formed"]["fibre_angle_deg"]
    if comm.rank == 0:
        _, a = read_history(f"{folder}/diaphragm_history.json")
        _, b = read_history(f"{again_folder}/diaphragm_history.json")
        assert np.array_equal(a, b)


@pytest.mark.slow
def test_forming_scene_dynamic_driver_ends_at_the_quasi_static_state(coarse_dynamic, coarse_quasi_static, comm):
    """The dynamic driver (pressure ramped over 10 steps, generalized-alpha, mass damping, then
    ``QuasiStatic.equilibrate``) ends at the static equilibrium the quasi-static driver reaches
    at 0.004 MPa: the same enclosed volume and conformity, whatever inertia did on the way."""
    _, qs = coarse_quasi_static
    _, dyn = coarse_dynamic
    assert dyn["status"] == "completed"
    stages = [r["stage"] for r in dyn["steps"]]
    n, m, k = stages.count("dynamic"), stages.count("hold"), stages.count("equilibrium")
    assert n >= 10 and m >= 2 and stages == ["dynamic"] * n + ["hold"] * m + ["equilibrium"] * k
    # the contacts' smoothing: ramp_smoothing through the ramp and hold, then one equilibrium per
    # smoothing length, narrowed by factors of at most 4 to contact_smoothing
    eps_ramp, eps_end = dyn["parameters"]["ramp_smoothing"], dyn["parameters"]["contact_smoothing"]
    assert eps_ramp > eps_end > 0  # (the defaults: the continuation is what this test checks)
    assert all(r["contact_smoothing_mm"] == pytest.approx(eps_ramp, rel=1e-12) for r in dyn["steps"][:n + m])
    eps = [r["contact_smoothing_mm"] for r in dyn["steps"][n + m:]]
    assert eps[-1] == pytest.approx(eps_end, rel=1e-12)
    # the fewest equal factors of at most 4: (0.1 / 0.02)^(1/2) = 2.24 at the defaults
    ratio = eps_ramp / eps_end
    assert ratio ** (1 / k) <= 4.0 * (1 + 1e-12) and (k == 1 or ratio ** (1 / (k - 1)) > 4.0)
    assert all(a / b == pytest.approx(ratio ** (1 / k), rel=1e-9) for a, b in zip([eps_ramp] + eps, eps))
    times = [r["time_s"] for r in dyn["steps"][:n + m]]
    assert all(b > a for a, b in zip(times, times[1:]))
    assert times[n - 1] == pytest.approx(0.1, rel=1e-12) and times[-1] == pytest.approx(0.12, rel=1e-12)
    assert all(r["net_pressure_MPa"] == pytest.approx(0.004, rel=1e-12) for r in dyn["steps"][n:])
    assert all(np.isfinite(r["kinetic_energy_mJ"]) and r["kinetic_energy_mJ"] >= 0 for r in dyn["steps"][:n + m])
    end_q, end_d = qs["steps"][-1], dyn["steps"][-1]
    assert end_d["net_pressure_MPa"] == pytest.approx(0.004, rel=1e-12)
    assert end_d["enclosed_volume_mm3"] == pytest.approx(end_q["enclosed_volume_mm3"], rel=1e-6)
    for key in ("distance_to_part_max_mm", "distance_to_part_mean_mm", "max_penetration_mm"):
        assert dyn["formed"][key] == pytest.approx(qs["formed"][key], rel=1e-4, abs=1e-6), key


@pytest.mark.slow
def test_forming_failure_keeps_the_last_converged_state(tmp_path_factory, comm):
    """A run that fails (here: a penetration bound of 1 um that contact breaks) reports status
    "failed", keeps its converged steps, and still writes the figures and pictures of the last
    converged state, marked as such."""
    folder = _folder(tmp_path_factory, comm, "failing")
    with pytest.raises(SolverError, match="penetrat"):
        run("twisted-plate-forming", folder, comm=comm, h=16.0, degree=1, forming_pressure=0.004, driver="dynamic",
            time_steps=10, ramp_time=0.1, hold_time=0.0, max_penetration=1e-3, fields=False,
            ramp_smoothing=0.0)  # (the sharp ramp: the bound breaks within the first steps)
    s = json.loads((Path(folder) / "summary.json").read_text())
    assert s["status"] == "failed" and "penetrat" in s["error"]
    assert 0 < len(s["steps"]) < 10 and s["steps"][-1]["stage"] == "dynamic"
    assert s["formed"]["state"].startswith("the last converged step")
    assert s["formed"]["max_penetration_mm"] <= 1e-3  # the last converged state passed the check
    # the figures are the last converged step's: its pressure, and the stored history ends there
    if comm.rank == 0:
        t, frames = read_history(f"{folder}/diaphragm_history.json")
        assert len(t) == len(s["steps"]) + 1 and np.all(np.isfinite(frames))
    assert s["steps"][-1]["net_pressure_MPa"] < 0.004 * 0.5
    for name in ("formed_fibre_angle.png", "diaphragm_stretch.png"):
        assert (Path(folder) / name).stat().st_size > 10_000


@pytest.mark.slow
def test_coulomb_interface_sticking_is_the_tied_stack(tmp_path_factory, coarse_dynamic, comm):
    """The ``coulomb`` interface (the preform's slip w a second field) with a friction so high that
    the preform sticks (stick stiffness mu 2 p_c / l = 4000 N/mm^3) ends where the tied stack does;
    with a low friction the preform slips, and the slip is reported."""
    _, tied = coarse_dynamic
    runs = {mu: _coarse_forming(tmp_path_factory, comm, interface="coulomb", friction=mu, **COARSE_DYNAMIC)[1]
            for mu in (1000.0, 0.02)}
    stuck = runs[1000.0]
    assert stuck["status"] == "completed" and set(stuck["dofs"]) == {"stack (diaphragms)", "preform slip (coulomb)"}
    assert stuck["steps"][-1]["enclosed_volume_mm3"] == pytest.approx(tied["steps"][-1]["enclosed_volume_mm3"],
                                                                     rel=1e-4)
    for key in ("distance_to_part_max_mm", "distance_to_part_mean_mm"):
        assert stuck["formed"][key] == pytest.approx(tied["formed"][key], rel=1e-3, abs=1e-4), key
    assert stuck["formed"]["fibre_angle_deg"]["mean"] == pytest.approx(tied["formed"]["fibre_angle_deg"]["mean"],
                                                                      abs=0.02)
    slips = {mu: r["formed"]["preform_slip"]["max_mm"] for mu, r in runs.items()}
    assert slips[1000.0] < 1e-3 < slips[0.02], slips
    assert all("preform_slip_max_mm" in r for r in runs[0.02]["steps"])


@pytest.mark.slow
def test_forming_with_preform_bending_on_the_p2_stack(tmp_path_factory, coarse_dynamic, comm):
    """``bending=true`` (with ``degree=2``, self-contact at the vertices): the preform's C0-IP bending on its region of a P2 stack
    (``OrthotropicBending.energy_form(region=)``, tested in test_bending.py) runs to 0.004 MPa and ends
    at the P1 tied stack's state to discretisation error: enclosed volume within 2 % (measured 1.05 %),
    mean fibre angle within 0.5 deg (measured -0.25 deg). The bending energy is reported (the term's
    own effect on the state is ~1e-5 deg: README)."""
    _, p1 = coarse_dynamic
    _, s = _coarse_forming(tmp_path_factory, comm, degree=2, bending=True, **COARSE_DYNAMIC)  # self-contact on
    assert s["status"] == "completed"
    key = "stack (diaphragms + preform, tied)"
    assert s["dofs"][key] > 3.5 * p1["dofs"][key]  # P2: vertices and edges
    assert s["steps"][-1]["enclosed_volume_mm3"] == pytest.approx(p1["steps"][-1]["enclosed_volume_mm3"], rel=0.02)
    assert s["formed"]["fibre_angle_deg"]["mean"] == pytest.approx(p1["formed"]["fibre_angle_deg"]["mean"], abs=0.5)
    assert s["formed"]["max_penetration_part_mm"] < 0.1
    assert s["formed"]["preform_bending_energy_mJ"] > 0  # the bending term is in the run


def test_the_chamber_parameter_moves_the_walls():
    """``chamber`` sizes the rectangle the diaphragms are clamped on: the lower chamber's walls
    stand at its edges, centred where the default's are (on the part's top view)."""
    from fenform.scenes.twisted_plate_forming import TwistedPlateForming

    default = forming.chamber_walls(TwistedPlate())
    wide = forming.chamber_walls(TwistedPlateForming.plate(_values(chamber="440,380")[1]))
    x = [float(w.point[0]) for w in wide if w.name.startswith("wall x")]
    y = [float(w.point[1]) for w in wide if w.name.startswith("wall y")]
    assert x[1] - x[0] == pytest.approx(440.0) and y[1] - y[0] == pytest.approx(380.0)
    for a, b in zip(default, wide):
        assert a.name == b.name and np.allclose(a.normal, b.normal)
        i = 0 if a.name.startswith("wall x") else 1
        shift = {"wall x-": -20.0, "wall x+": 20.0, "wall y-": 10.0, "wall y+": -10.0}[a.name]
        assert float(b.point[i]) == pytest.approx(float(a.point[i]) + shift)
