"""The output folder of a run: summary.json, fields for ParaView, pictures.

Everything is written as the run goes, so that a run that fails later loses
nothing that converged: the summary is rewritten (atomically, on rank 0) at
every converged step, and each field time series is appended to its XDMF/HDF5
file step by step, collectively on all ranks.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import resource
import time
from pathlib import Path

import dolfinx
import numpy as np
from mpi4py import MPI

from . import __version__


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    return x


class RunOutput:
    """One run's output folder and its ``summary.json``.

    The folder is created (with its parents) on rank 0; one that cannot be created or written
    raises ``ConfigError`` naming it, on every rank, before any work.

    >>> out = RunOutput("results/inflation")
    >>> with out.stage("mesh"): ...
    >>> out.summary["h"] = 2.0; out.write_summary()
    """

    def __init__(self, folder, comm=MPI.COMM_WORLD):
        self.folder = Path(folder)
        self.comm = comm
        problem = None
        if comm.rank == 0:  # created and shown writable before any work, or refused
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                probe = self.folder / ".fenform-write-test"
                probe.write_text("")
                probe.unlink()
            except OSError as err:
                problem = err.strerror or str(err)
        problem = comm.bcast(problem, root=0)
        if problem is not None:
            from .config import ConfigError

            raise ConfigError(f"output folder '{self.folder}' cannot be created or written: {problem}")
        self.summary: dict = {
            "fenform_version": __version__,
            "dolfinx_version": dolfinx.__version__,
            "python": platform.python_version(),
            "ranks": comm.size,
            "status": "running",
            "wall_time_s": {},
        }
        self._xdmf_started: set[str] = set()

    def path(self, name: str) -> Path:
        return self.folder / name

    @contextlib.contextmanager
    def stage(self, name: str):
        """Time a stage (max over ranks) into summary['wall_time_s'][name]."""
        self.comm.Barrier()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = self.comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
            self.summary["wall_time_s"][name] = self.summary["wall_time_s"].get(name, 0.0) + dt

    def write_summary(self, collective: bool = True):
        """Write summary.json (collective: also records the peak memory over ranks).

        ``collective=False``: rank 0 writes what it has, no communication (after an interrupt,
        when the other ranks may be anywhere)."""
        if collective:
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB -> MB on Linux
            self.summary["peak_memory_MB_per_rank"] = self.comm.allreduce(peak, op=MPI.MAX)
        if self.comm.rank == 0:
            tmp = self.path("summary.json.tmp")
            tmp.write_text(json.dumps(_jsonable(self.summary), indent=2) + "\n")
            os.replace(tmp, self.path("summary.json"))
        if collective:
            self.comm.Barrier()

    def write_fields(self, name: str, functions, t: float):
        """Append first-order Lagrange Functions at time t to ``name``.xdmf (collective)."""
        from dolfinx.io import XDMFFile

        path = self.path(f"{name}.xdmf")
        mesh = functions[0].function_space.mesh
        if name not in self._xdmf_started:
            with XDMFFile(self.comm, str(path), "w") as f:
                f.write_mesh(mesh)
            self._xdmf_started.add(name)
        with XDMFFile(self.comm, str(path), "a") as f:
            for fn in functions:
                f.write_function(fn, float(t))

    def write_surface(self, stem: str, points, triangles, cell_data: dict | None = None,
                      formats=("vtu", "stl")) -> list[Path]:
        """A triangulated surface (rank 0's arrays, e.g. from ``post.gather_surface``) as
        ``stem``.vtu (ParaView; with ``cell_data``) and ``stem``.stl (CAD; the triangles only),
        through meshio; collective (rank 0 writes). Returns the paths written."""
        paths = [self.path(f"{stem}.{fmt}") for fmt in formats]
        if self.comm.rank == 0:
            import meshio

            data = {k: [np.asarray(v, dtype=float)] for k, v in (cell_data or {}).items()}
            for path, fmt in zip(paths, formats):
                mesh = meshio.Mesh(np.asarray(points, dtype=float), [("triangle", np.asarray(triangles))],
                                   cell_data=data if fmt != "stl" else {})
                extra = {"binary": True} if fmt == "stl" else {}
                meshio.write(path, mesh, file_format=fmt, **extra)
        self.comm.Barrier()
        return paths

    def write_csv(self, name: str, header: list[str], rows):
        if self.comm.rank == 0:
            with open(self.path(name), "w") as f:
                f.write(",".join(header) + "\n")
                for r in rows:
                    f.write(",".join(f"{v:.10g}" if isinstance(v, float) else str(v) for v in r) + "\n")
        self.comm.Barrier()


class BinaryHistory:
    """A field's history in one binary file: ``name``.bin (frames) + ``name``.json (layout).

    Each ``append(t, values)`` (values: an (n, bs) array on rank 0, e.g. from
    ``post.gather_vertex_values``, ordered by the mesh's input node index so that
    the file does not depend on the number of ranks) appends one float64 frame
    to the .bin file and rewrites the small .json header (times, shape), so a
    run that stops keeps every frame written. ``read_history(path)`` maps the
    whole history back as an (n_frames, n, bs) array. Collective (rank 0 writes).
    """

    def __init__(self, out: RunOutput, name: str, description: str = ""):
        self.out, self.name, self.description = out, name, description
        self.bin = out.path(f"{name}.bin")
        self.header = out.path(f"{name}.json")
        self.times: list[float] = []
        self.shape = None
        self.write_time = 0.0
        if out.comm.rank == 0 and self.bin.exists():
            self.bin.unlink()

    def append(self, t: float, values):
        start = time.perf_counter()
        if self.out.comm.rank == 0:
            a = np.ascontiguousarray(values, dtype="<f8")
            if self.shape is None:
                self.shape = a.shape
            elif a.shape != self.shape:
                raise ValueError(f"BinaryHistory {self.name}: frame shape {a.shape} != {self.shape}")
            with open(self.bin, "ab") as f:
                a.tofile(f)
            self.times.append(float(t))
            tmp = self.header.with_suffix(".json.tmp")
            tmp.write_text(json.dumps({"description": self.description, "dtype": "<f8",
                                       "frame_shape": list(self.shape), "times": self.times,
                                       "binary": self.bin.name}, indent=1) + "\n")
            os.replace(tmp, self.header)
        self.out.comm.Barrier()
        self.write_time += time.perf_counter() - start


def read_history(path):
    """(times, frames) of a ``BinaryHistory``: ``path`` is its .json or .bin; frames (n_frames, n, bs)."""
    path = Path(path)
    header = path.with_suffix(".json")
    meta = json.loads(header.read_text())
    frames = np.fromfile(header.with_name(meta["binary"]), dtype=meta["dtype"])
    shape = tuple(meta["frame_shape"])
    n = len(meta["times"])
    return np.asarray(meta["times"]), frames[: n * int(np.prod(shape))].reshape((n,) + shape)
