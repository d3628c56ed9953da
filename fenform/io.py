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
import zipfile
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


def on_rank0(comm, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` on rank 0 of ``comm``: its result there (None on the other ranks).
    An exception it raises is raised on every rank (broadcast), so that no rank is left waiting
    in a collective call for one that failed. Collective."""
    result, err = None, None
    if comm.rank == 0:
        try:
            result = fn(*args, **kwargs)
        except Exception as e:  # handed to every rank
            err = e
    err = comm.bcast(err, root=0)
    if err is not None:
        raise err
    return result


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

    def write_displaced(self, name: str, u, functions) -> Path:
        """``name``.xdmf (with its .h5): the mesh of the P1 displacement u moved to X + u, and the
        Functions (DG0 or P1 on that mesh) on it, for ParaView (collective; the mesh's geometry
        is restored afterwards). Raises ValueError for a u that is not P1 on a P1 geometry."""
        from dolfinx.io import XDMFFile

        from . import compat

        mesh = u.function_space.mesh
        x = mesh.geometry.x
        g, vd = compat.geometry_dofmap(mesh), compat.dofmap_array(u.function_space)
        if g.shape != vd.shape or u.function_space.dofmap.index_map_bs != 3 or g.shape[1] != 3:
            raise ValueError(f"write_displaced: u must be a P1 3-vector on a P1 triangle mesh (cells of "
                             f"{vd.shape[1]} dofs of {u.function_space.dofmap.index_map_bs}, {g.shape[1]} nodes)")
        node = np.empty(len(x), dtype=np.int64)
        node[g.ravel()] = vd.ravel()
        path = self.path(f"{name}.xdmf")
        saved = x.copy()
        try:
            x[:, :3] += u.x.array.reshape(-1, 3)[node]
            with XDMFFile(self.comm, str(path), "w") as f:
                f.write_mesh(mesh)
                for fn in functions:
                    f.write_function(fn)
        finally:
            x[:] = saved
        return path

    def write_surface(self, stem: str, points, triangles, cell_data: dict | None = None,
                      formats=("vtu", "stl")) -> list[Path]:
        """A triangulated surface (rank 0's arrays, e.g. from ``post.gather_surface``) as
        ``stem``.vtu (ParaView; with ``cell_data``) and ``stem``.stl (CAD; the triangles only),
        through meshio; collective (rank 0 writes). Returns the paths written."""
        paths = [self.path(f"{stem}.{fmt}") for fmt in formats]

        def write():
            import meshio

            data = {k: [np.asarray(v, dtype=float)] for k, v in (cell_data or {}).items()}
            for path, fmt in zip(paths, formats):
                mesh = meshio.Mesh(np.asarray(points, dtype=float), [("triangle", np.asarray(triangles))],
                                   cell_data=data if fmt != "stl" else {})
                extra = {"binary": True} if fmt == "stl" else {}
                meshio.write(path, mesh, file_format=fmt, **extra)
        on_rank0(self.comm, write)
        return paths

    def write_dxf(self, name: str, layers: dict) -> Path:
        """Flat polylines as an ASCII DXF (R12, AC1009: POLYLINE entities, in mm) that cutting tables
        and CAD read: ``layers`` maps a layer name to a list of polylines (k, 2 or 3; the z values are
        dropped); a polyline whose ends coincide is written closed. Collective (rank 0 writes)."""
        path = self.path(name)

        def write():
            out = ["0", "SECTION", "2", "HEADER", "9", "$ACADVER", "1", "AC1009", "0", "ENDSEC",
                   "0", "SECTION", "2", "ENTITIES"]
            for layer, lines in layers.items():
                for line in lines:
                    p = np.asarray(line, dtype=float)[:, :2]
                    if len(p) < 2:
                        continue
                    closed = len(p) > 2 and np.allclose(p[0], p[-1])
                    if closed:
                        p = p[:-1]
                    out += ["0", "POLYLINE", "8", layer, "66", "1", "10", "0.0", "20", "0.0", "30", "0.0",
                            "70", "1" if closed else "0"]
                    for x, y in p:
                        out += ["0", "VERTEX", "8", layer, "10", f"{x:.6f}", "20", f"{y:.6f}", "30", "0.0"]
                    out += ["0", "SEQEND", "8", layer]
            out += ["0", "ENDSEC", "0", "EOF"]
            path.write_text("\n".join(out) + "\n")
        on_rank0(self.comm, write)
        return path

    def write_csv(self, name: str, header: list[str], rows):
        """Rows of numbers and text as ``name`` (CSV with a header line); collective (rank 0 writes)."""
        def write():
            with open(self.path(name), "w") as f:
                f.write(",".join(header) + "\n")
                for r in rows:
                    f.write(",".join(f"{v:.10g}" if isinstance(v, float) else str(v) for v in r) + "\n")
        on_rank0(self.comm, write)


class HistoryError(ValueError):
    """A history file that is missing, truncated, corrupt or does not match what it is applied to."""


class BinaryHistory:
    """A field's history in one binary file: ``name``.bin (frames) + ``name``.json (layout).

    Each ``append(t, values, **info)`` (values: an (n, bs) array on rank 0, e.g. from
    ``post.gather_vertex_values``, ordered by the mesh's input node index so that the file does not
    depend on the number of ranks) appends one float64 frame to the .bin file and rewrites the
    small .json header (frame count and shape, per frame its time ``t`` and the ``info``, e.g. the
    pressure), so a run that stops keeps every frame written. ``set_mesh(points, triangles)``
    stores the reference mesh the frames live on (``name``.mesh.npz: node coordinates in input
    order, cells), so that the history can be applied on a machine that meshes differently.
    ``read_history(path)`` maps the whole history back. Collective (rank 0 writes).
    """

    def __init__(self, out: RunOutput, name: str, description: str = ""):
        self.out, self.name, self.description = out, name, description
        self.bin = out.path(f"{name}.bin")
        self.header = out.path(f"{name}.json")
        self.mesh_file = out.path(f"{name}.mesh.npz")
        self.times: list[float] = []
        self.frames: list[dict] = []
        self.shape = None
        self.write_time = 0.0
        self._mesh = None
        if out.comm.rank == 0:
            for f in (self.bin, self.mesh_file):
                if f.exists():
                    f.unlink()

    def set_mesh(self, points, triangles):
        """The frames' reference mesh (rank 0's arrays: points (n, 3) in input node order,
        triangles (m, 3) into them); written at once. Collective."""
        def write():
            p = np.ascontiguousarray(points, dtype="<f8")
            t = np.ascontiguousarray(triangles, dtype="<i8")
            np.savez(self.mesh_file, points=p, triangles=t)
            self._mesh = {"file": self.mesh_file.name, "nodes": int(len(p)), "cells": int(len(t))}
            self._write_header()
        on_rank0(self.out.comm, write)

    def append(self, t: float, values, **info):
        start = time.perf_counter()

        def write():
            a = np.ascontiguousarray(values, dtype="<f8")
            if self.shape is None:
                self.shape = a.shape
            elif a.shape != self.shape:
                raise ValueError(f"BinaryHistory {self.name}: frame shape {a.shape} != {self.shape}")
            if self._mesh is not None and a.shape[0] != self._mesh["nodes"]:
                raise ValueError(f"BinaryHistory {self.name}: a frame of {a.shape[0]} nodes on a mesh of "
                                 f"{self._mesh['nodes']} (a mesh with nodes no cell uses?)")
            with open(self.bin, "ab") as f:
                a.tofile(f)
            self.times.append(float(t))
            self.frames.append({"t": float(t), **{k: _jsonable(v) for k, v in info.items()}})
            self._write_header()
        on_rank0(self.out.comm, write)
        self.write_time += time.perf_counter() - start

    def _write_header(self):
        tmp = self.header.with_suffix(".json.tmp")
        tmp.write_text(json.dumps({"description": self.description, "dtype": "<f8",
                                   "frame_shape": list(self.shape) if self.shape is not None else None,
                                   "n_frames": len(self.times), "times": self.times, "frames": self.frames,
                                   "binary": self.bin.name, "mesh": self._mesh}, indent=1) + "\n")
        os.replace(tmp, self.header)


def _history_files(path):
    path = Path(path)
    header = path.with_suffix(".json") if path.suffix in (".bin", ".json") else Path(f"{path}.json")
    if path.name.endswith(".mesh.npz"):
        header = path.with_name(path.name[: -len(".mesh.npz")] + ".json")
    if not header.exists():
        raise HistoryError(f"history '{header}' does not exist")
    try:
        meta = json.loads(header.read_text())
        meta["dtype"], meta["frame_shape"], meta["binary"]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise HistoryError(f"history header '{header}' is not a fenform history ({err})") from err
    return header, meta


def check_history(path) -> dict:
    """The header of a ``BinaryHistory`` after checking, without reading the frames, that its
    frames file holds every frame the header lists and that its reference mesh (if any) reads
    and matches them. Raises ``HistoryError`` naming the file."""
    header, meta = _history_files(path)
    binary = header.with_name(meta["binary"])
    if not binary.exists():
        raise HistoryError(f"history '{header}': its frames '{binary}' do not exist")
    shape = tuple(meta["frame_shape"] or ())
    size = len(meta["times"]) * int(np.prod(shape)) if shape else 0
    have = binary.stat().st_size // np.dtype(meta["dtype"]).itemsize
    if have < size:
        raise HistoryError(f"history '{binary}' is truncated: {have} values for {len(meta['times'])} frames "
                           f"of shape {shape} ({size} values)")
    if meta.get("mesh"):
        read_history_mesh(header)
    return meta


def read_history(path):
    """(times, frames) of a ``BinaryHistory``: ``path`` is its .json or .bin; frames
    (n_frames, n, bs). Raises ``HistoryError`` naming the file when it is missing,
    not a history, or holds fewer frames than its header says (a truncated file)."""
    header, meta = _history_files(path)
    binary = header.with_name(meta["binary"])
    if not binary.exists():
        raise HistoryError(f"history '{header}': its frames '{binary}' do not exist")
    n = len(meta["times"])
    shape = tuple(meta["frame_shape"] or ())
    size = n * int(np.prod(shape)) if shape else 0
    have = binary.stat().st_size // np.dtype(meta["dtype"]).itemsize
    if have < size:
        raise HistoryError(f"history '{binary}' is truncated: {have} values for {n} frames of shape {shape} "
                           f"({size} values)")
    frames = np.fromfile(binary, dtype=meta["dtype"], count=size)
    return np.asarray(meta["times"]), frames.reshape((n,) + shape)


def read_history_mesh(path):
    """(points (n, 3), triangles (m, 3)) of a ``BinaryHistory``'s reference mesh (``set_mesh``), in
    the frames' node order. Raises ``HistoryError`` naming the file when the history has no mesh,
    the mesh file is missing or corrupt, or its node count differs from the frames'."""
    header, meta = _history_files(path)
    info = meta.get("mesh")
    if not info:
        raise HistoryError(f"history '{header}' stores no reference mesh")
    mesh_file = header.with_name(info["file"])
    try:
        with np.load(mesh_file) as data:
            points, triangles = np.asarray(data["points"]), np.asarray(data["triangles"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise HistoryError(f"history mesh '{mesh_file}' cannot be read ({err})") from err
    shape = meta["frame_shape"]
    if shape is not None and shape[0] != len(points):
        raise HistoryError(f"history mesh '{mesh_file}' has {len(points)} nodes, the frames of '{header}' "
                           f"{shape[0]}")
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(points)):
        raise HistoryError(f"history mesh '{mesh_file}': its cells refer to nodes it does not have")
    return points, triangles


def read_history_frames(path) -> list[dict]:
    """The per-frame records of a ``BinaryHistory`` header (time ``t`` and the ``info`` given to
    ``append``, e.g. the pressure), in frame order."""
    _, meta = _history_files(path)
    return meta.get("frames") or [{"t": t} for t in meta["times"]]
