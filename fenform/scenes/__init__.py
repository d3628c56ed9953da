"""Built-in scenes. A scene declares its parameters and composes the library's pieces."""

from __future__ import annotations

from ..config import ConfigError, Param, check_sections, read_scene_file, resolve
from .dome_thermoforming import DomeThermoforming
from .forming import Forming
from .inflation import Inflation
from .twisted_plate_design import TwistedPlateDesign
from .twisted_plate_forming import TwistedPlateForming
from .twisted_plate_pipeline import TwistedPlatePipeline
from .twisted_plate_unforming import TwistedPlateUnforming

SCENES = {cls.name: cls for cls in (Inflation, TwistedPlateDesign, TwistedPlateForming, TwistedPlateUnforming,
                                    TwistedPlatePipeline, Forming, DomeThermoforming)}


def get(name: str):
    try:
        return SCENES[name]
    except KeyError:
        raise ConfigError(f"unknown scene '{name}'; built-in scenes: {', '.join(SCENES)}") from None


def load(scene_or_file: str, overrides: list[str] | None = None):
    """(scene class, checked parameter dict) from a scene name or a TOML file, plus overrides."""
    sections = {}
    if scene_or_file.endswith(".toml"):
        name, file_values, sections = read_scene_file(scene_or_file)
    else:
        name, file_values = scene_or_file, {}
    cls = get(name)
    check_sections(cls.params, sections, f"scene file {scene_or_file!r}: ")
    values = resolve(cls.params, file_values, overrides)
    cls.check(values)
    return cls, values


def run(name: str, out_dir, comm=None, **values) -> dict:
    """Run a built-in scene from Python: ``run("inflation", "results/x", h=1.0)``.

    Parameters are checked exactly as on the command line; returns the summary.
    """
    from mpi4py import MPI

    from ..io import RunOutput

    cls, checked = load(name, [f"{k}={_as_text(v)}" for k, v in values.items()])
    return execute(cls, checked, RunOutput(out_dir, comm or MPI.COMM_WORLD))


def execute(cls, values: dict, out) -> dict:
    """Run a scene class with checked values into ``out``; the summary's status says how it ended.

    Any exception of the run (a ``SolverError``, a PETSc error, anything else) is recorded as
    status "failed" with its message in ``summary["error"]`` (prefixed with the exception's type
    unless it is a ``SolverError``) and its traceback in ``error.log`` in the output folder, and
    raised again; an interrupt (``KeyboardInterrupt``: Ctrl-C, or SIGTERM under the ``fenform``
    command) as status "interrupted", written by rank 0 alone.
    """
    import traceback

    from ..solvers import SolverError

    try:
        with out.stage("total"):
            cls.run(values, out)
    except Exception as err:
        out.summary["status"] = "failed"
        out.summary["error"] = str(err) if isinstance(err, SolverError) else f"{type(err).__name__}: {err}"
        out.summary["error_log"] = "error.log"
        if out.comm.rank == 0:
            out.path("error.log").write_text("".join(traceback.format_exception(err)))
        out.write_summary()
        raise
    except KeyboardInterrupt:
        out.summary["status"] = "interrupted"
        out.summary["error"] = "interrupted (Ctrl-C or SIGTERM); the converged steps are written"
        out.write_summary(collective=False)
        raise
    out.summary["status"] = "completed"
    out.write_summary()
    return out.summary


def _as_text(v) -> str:
    if isinstance(v, (list, tuple)):
        return ",".join(repr(float(x)) for x in v)
    return str(v)


__all__ = ["SCENES", "get", "load", "run", "execute", "Param", "ConfigError"]
