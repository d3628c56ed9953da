"""The fenform command and scene input: bad input is refused before any solve, naming the key."""

import json
import pathlib

import pytest
from mpi4py import MPI

from fenform import cli, scenes
from fenform.config import ConfigError


def _shared_tmp(tmp_path):
    return pathlib.Path(MPI.COMM_WORLD.bcast(str(tmp_path) if MPI.COMM_WORLD.rank == 0 else None))


def test_list_shows_parameters_with_units_and_defaults(capsys):
    assert cli.main(["list"]) == 0
    text = capsys.readouterr().out
    if MPI.COMM_WORLD.rank == 0:
        assert "inflation" in text
        assert "pressure" in text and "[MPa]" in text and "0.004" in text
        assert "h " in text and "[mm]" in text


@pytest.mark.parametrize("override, key", [
    ("h=abc", "'h'"),            # wrong type
    ("h=-1", "'h'"),             # out of range
    ("hh=1", "'hh'"),            # unknown key
    ("degree=3", "'degree'"),    # not a choice
    ("pressure=inf", "'pressure'"),
    ("pictures=maybe", "'pictures'"),
    ("radius", "key=value"),     # malformed
])
def test_bad_override_is_refused_naming_the_key(override, key, capsys, tmp_path):
    out = _shared_tmp(tmp_path) / "never"
    assert cli.main(["run", "inflation", "--set", override, "--out", str(out)]) == 2
    if MPI.COMM_WORLD.rank == 0:
        assert key in capsys.readouterr().err
    assert not out.exists()  # refused before anything was made


def test_unknown_key_suggests_the_close_one():
    with pytest.raises(ConfigError, match="did you mean 'pressure'"):
        scenes.load("inflation", ["presure=0.1"])


def test_unknown_scene():
    with pytest.raises(ConfigError, match="unknown scene 'nope'"):
        scenes.load("nope")


def test_ogden_parameters_checked_before_solve():
    with pytest.raises(ConfigError, match="alpha"):
        scenes.load("inflation", ["mu=0.1,0.2", "alpha=2"])
    with pytest.raises(ConfigError, match="alpha"):
        scenes.load("inflation", ["alpha=0,1"])


def _write(path, text):
    if MPI.COMM_WORLD.rank == 0:
        path.write_text(text)
    MPI.COMM_WORLD.Barrier()


def test_toml_scene_file(tmp_path):
    d = _shared_tmp(tmp_path)
    good = d / "good.toml"
    _write(good, 'scene = "inflation"\n[parameters]\nh = 3.0\nmu = [0.15, 0.001]\n')
    cls, v = scenes.load(str(good), ["pressure=0.002"])
    assert cls.name == "inflation" and v["h"] == 3.0 and v["mu"] == (0.15, 0.001) and v["pressure"] == 0.002
    bad_key = d / "bad_key.toml"
    _write(bad_key, 'scene = "inflation"\n[parameters]\nthicknes = 1.0\n')
    with pytest.raises(ConfigError, match="'thicknes'.*did you mean 'thickness'"):
        scenes.load(str(bad_key))
    bad_type = d / "bad_type.toml"
    _write(bad_type, 'scene = "inflation"\n[parameters]\nh = "fine"\n')
    with pytest.raises(ConfigError, match="'h' \\(from scene file\\)"):
        scenes.load(str(bad_type))
    no_scene = d / "no_scene.toml"
    _write(no_scene, '[parameters]\nh = 1.0\n')
    with pytest.raises(ConfigError, match="'scene'"):
        scenes.load(str(no_scene))
    broken = d / "broken.toml"
    _write(broken, 'scene = "inflation"\n[parameters\n')
    with pytest.raises(ConfigError, match="not valid TOML"):
        scenes.load(str(broken))
    with pytest.raises(ConfigError, match="does not exist"):
        scenes.load(str(d / "missing.toml"))


def test_run_writes_the_output_folder(tmp_path):
    out = _shared_tmp(tmp_path) / "run"
    assert cli.main(["-q", "run", "inflation", "--set", "h=8", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["h"] == 8.0 and s["dofs"] > 0
    assert {"mesh", "compile", "solve", "total"} <= set(s["wall_time_s"])
    assert all("newton_iterations" in st for st in s["steps"])
    # the run's answer: the apex against the shooting solution of the axisymmetric membrane at the
    # final pressure (measured 0.854 % at h = 8 mm, as the inflation demo's)
    from fenform import reference

    last = s["steps"][-1]
    exact = reference.inflation_apex([last["pressure_MPa"]])[0]
    assert last["pressure_MPa"] == 0.004 and abs(last["apex_mm"] - exact) / exact < 0.012
    assert (out / "inflation.xdmf").exists() and (out / "inflation.h5").exists()
    assert (out / "inflation_stretch.png").stat().st_size > 10_000


def test_failed_solve_keeps_converged_steps(tmp_path):
    """A neo-Hookean disc has a pressure maximum (0.0057021 MPa for these moduli, from the
    shooting solution): asked for 0.008 MPa the load stepping must stop with an error
    naming the load level, with the converged steps already in summary.json."""
    out = _shared_tmp(tmp_path) / "fail"
    code = cli.main(["-q", "run", "inflation", "--set", "h=8", "--set", "mu=0.1517", "--set", "alpha=2",
                     "--set", "pressure=0.008", "--set", "pictures=false", "--out", str(out)])
    assert code == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed"
    assert "load stepping failed at p = " in s["error"]
    assert len(s["steps"]) >= 1
    # the coarse (h = 8 mm) mesh is slightly stiff: its limit load lies 2 % above the exact one
    p_reached = max(st["pressure_MPa"] for st in s["steps"])
    assert 0.0057021 * 0.95 < p_reached < 0.0057021 * 1.03
    assert (out / "inflation.xdmf").exists()


class _Interrupted:
    """A scene that is interrupted (Ctrl-C) in the middle of its run."""
    name = "interrupted-test"
    params = []

    @staticmethod
    def check(values):
        pass

    @staticmethod
    def run(values, out):
        out.summary["steps"] = [{"converged": 1}]
        out.write_summary()
        raise KeyboardInterrupt


def test_interrupted_run_is_recorded(tmp_path):
    """An interrupt leaves summary.json with status "interrupted" (written by rank 0 alone, no
    collectives) and the converged steps, and is raised again."""
    from fenform import scenes
    from fenform.io import RunOutput

    out = RunOutput(_shared_tmp(tmp_path) / "interrupted", MPI.COMM_WORLD)
    with pytest.raises(KeyboardInterrupt):
        scenes.execute(_Interrupted, {}, out)
    MPI.COMM_WORLD.Barrier()
    s = json.loads((out.folder / "summary.json").read_text())
    assert s["status"] == "interrupted" and "interrupted" in s["error"] and s["steps"] == [{"converged": 1}]


def test_sigterm_handler_raises_an_interrupt():
    with pytest.raises(KeyboardInterrupt):
        cli._interrupt(15, None)


def test_output_folder_that_cannot_be_written_is_refused(capsys):
    """An output folder that cannot be created is refused before any work (exit status 2), the
    message naming it."""
    assert cli.main(["-q", "run", "inflation", "--out", "/proc/fenform-cannot-write"]) == 2
    if MPI.COMM_WORLD.rank == 0:
        assert "output folder '/proc/fenform-cannot-write' cannot be created or written" in capsys.readouterr().err


class _Broken:
    """A scene whose run raises an error that is not a solver's (a bug, say) after one step."""
    name = "broken-test"
    params = []
    description = "raises after one step"

    @staticmethod
    def check(values):
        pass

    @staticmethod
    def run(values, out):
        out.summary["steps"] = [{"converged": 1}]
        out.write_summary()
        raise ValueError("an error that is not a solver's")


def test_any_error_of_a_run_is_a_failure(tmp_path, monkeypatch, capsys):
    """An exception of any kind ends the run as a failure: exit status 1, a short message naming
    the error and the folder (no traceback on the screen), summary.json status "failed" with the
    error and the converged steps, the traceback in error.log."""
    from fenform import scenes

    monkeypatch.setitem(scenes.SCENES, _Broken.name, _Broken)
    out = _shared_tmp(tmp_path) / "broken"
    assert cli.main(["-q", "run", _Broken.name, "--out", str(out)]) == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["error"] == "ValueError: an error that is not a solver's"
    assert s["steps"] == [{"converged": 1}]
    assert "Traceback" in (out / "error.log").read_text()
    if MPI.COMM_WORLD.rank == 0:
        err = capsys.readouterr().err
        assert "fenform: the run failed: ValueError" in err and "Traceback" not in err and str(out) in err


def test_progress_shown_and_compiler_lines_not(capsys):
    """The command's logging: fenform's progress at INFO (``-v``: DEBUG, Newton iterations; ``-q``:
    warnings only); the form compiler's build lines, which setuptools logs at INFO on the root
    logger after raising its level, are not shown: the root logger's handlers pass warnings only."""
    import logging

    root, log = logging.getLogger(), logging.getLogger("fenform")
    level = root.level
    try:
        cli._configure_logging(quiet=False, verbose=False)
        root.setLevel(logging.INFO)  # what setuptools does while it builds
        logging.info("x86_64-linux-gnu-gcc -c libffcx_forms.c")
        log.info("forming step 1")
        log.debug("Newton 1")
        err = capsys.readouterr().err
        assert "gcc" not in err and "forming step 1" in err and "Newton 1" not in err
        assert root.handlers and all(h.level == logging.WARNING for h in root.handlers)
        cli._configure_logging(quiet=False, verbose=True)
        log.debug("Newton 2")
        cli._configure_logging(quiet=True, verbose=False)
        log.info("forming step 2")
        err = capsys.readouterr().err
        assert "Newton 2" in err and "forming step 2" not in err
        assert sum(isinstance(h, cli._StderrHandler) for h in log.handlers) == 1
    finally:
        root.setLevel(level)


def test_parameters_listed_and_given_by_section(tmp_path, capsys):
    """The forming scene's parameters are listed under their sections, every one in a section;
    a TOML file may give them in [parameters.<section>] tables, and a parameter given twice is
    refused."""
    from fenform import scenes

    cls = scenes.get("twisted-plate-forming")
    assert all(p.section for p in cls.params)
    assert cli.main(["list"]) == 0
    if MPI.COMM_WORLD.rank == 0:
        text = capsys.readouterr().out
        assert text.index("  [preform]") < text.index("  E1 ") < text.index("  [loading]")
    d = _shared_tmp(tmp_path)
    f = d / "sections.toml"
    _write(f, 'scene = "twisted-plate-forming"\n[parameters]\nh = 16.0\n[parameters.preform]\nE1 = 150.0\n'
              '[parameters.output]\npictures = false\n')
    _, v = scenes.load(str(f))
    assert (v["h"], v["E1"], v["pictures"]) == (16.0, 150.0, False)
    g = d / "twice.toml"
    _write(g, 'scene = "twisted-plate-forming"\n[parameters]\nE1 = 140.0\n[parameters.preform]\nE1 = 150.0\n')
    with pytest.raises(ConfigError, match="'E1' is given twice"):
        scenes.load(str(g))
    w = d / "wrong.toml"
    _write(w, 'scene = "twisted-plate-forming"\n[parameters.prefrom]\nE1 = 150.0\n')
    with pytest.raises(ConfigError, match="'E1' is given in section 'prefrom'; its section is preform"):
        scenes.load(str(w))
