"""The ``fenform`` command.

    fenform list                                   scenes and their parameters
    fenform run SCENE [--set key=value ...] [--out DIR]

SCENE is a built-in scene name or a TOML scene file (see fenform.config).
Exit status: 0 on success, 2 for bad input (refused before any solve),
1 when a solve fails (the output folder keeps every converged step), 130 when
interrupted (Ctrl-C or SIGTERM; summary.json status "interrupted").
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from mpi4py import MPI


def _format_value(v):
    if isinstance(v, tuple):
        return ",".join(f"{x:g}" for x in v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v).lower() if isinstance(v, bool) else str(v)


def cmd_list(args) -> int:
    from . import scenes

    if MPI.COMM_WORLD.rank == 0:
        for name, cls in scenes.SCENES.items():
            print(f"{name}: {cls.description}")
            sections: dict[str, list] = {}
            for p in cls.params:
                sections.setdefault(p.section, []).append(p)
            for section, params in sections.items():
                if section:
                    print(f"  [{section}]")
                for p in params:
                    unit = f" [{p.unit}]" if p.unit else ""
                    choices = f" (one of: {', '.join(map(str, p.choices))})" if p.choices else ""
                    print(f"  {p.name:<14} = {_format_value(p.default):<22}{unit:<8} {p.help}{choices}")
    return 0


def cmd_run(args) -> int:
    from . import scenes
    from .config import ConfigError
    from .io import RunOutput
    from .solvers import SolverError

    comm = MPI.COMM_WORLD
    log = logging.getLogger("fenform")
    try:
        cls, values = scenes.load(args.scene, args.set)
    except ConfigError as err:
        if comm.rank == 0:
            print(f"fenform: {err}", file=sys.stderr)
        return 2
    try:
        out = RunOutput(args.out or f"results/{cls.name}", comm)
    except ConfigError as err:
        if comm.rank == 0:
            print(f"fenform: {err}", file=sys.stderr)
        return 2
    log.info("fenform: scene %s on %d rank(s), output in %s", cls.name, comm.size, out.folder)
    previous = signal.signal(signal.SIGTERM, _interrupt)  # a kill is recorded like Ctrl-C
    try:
        scenes.execute(cls, values, out)
    except SolverError as err:
        if comm.rank == 0:
            print(f"fenform: the solve failed: {err}\n  every converged step is in {out.folder}", file=sys.stderr)
        return 1
    except Exception as err:  # not a solver's failure: a PETSc error outside a solve, or a bug
        if comm.rank == 0:
            print(f"fenform: the run failed: {type(err).__name__}: {err}\n  every converged step is in "
                  f"{out.folder}; the traceback is in {out.path('error.log')}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if comm.rank == 0:
            print(f"fenform: interrupted; every converged step is in {out.folder}", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    log.info("fenform: done in %.1f s; summary in %s", out.summary["wall_time_s"]["total"], out.path("summary.json"))
    return 0


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


class _StderrHandler(logging.StreamHandler):
    """A handler on whatever ``sys.stderr`` is when a record is emitted (not when it was made)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass


def _configure_logging(quiet: bool, verbose: bool):
    """fenform's progress on stderr (INFO: stages and steps; ``verbose``: every Newton iteration;
    ``quiet``: warnings only); other libraries' warnings and errors only. The form compiler's
    build lines (setuptools logs them at INFO on the root logger, raising its level while it
    builds) are not shown."""
    fenform_log = logging.getLogger("fenform")
    if not any(isinstance(h, _StderrHandler) for h in fenform_log.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        fenform_log.addHandler(handler)
    fenform_log.propagate = False
    fenform_log.setLevel(logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO)
    logging.basicConfig(format="%(message)s")
    for handler in logging.getLogger().handlers:
        handler.setLevel(logging.WARNING)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="fenform", description="Forming and un-forming of composite preforms.")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    parser.add_argument("-v", "--verbose", action="store_true", help="also every Newton iteration")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the built-in scenes and their parameters")
    run = sub.add_parser("run", help="run a scene")
    run.add_argument("scene", help="built-in scene name or TOML scene file")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a parameter")
    run.add_argument("--out", default=None, help="output folder (default results/SCENE)")
    args = parser.parse_args(argv)
    _configure_logging(quiet=args.quiet or MPI.COMM_WORLD.rank != 0, verbose=args.verbose)
    return {"list": cmd_list, "run": cmd_run}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
