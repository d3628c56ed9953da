"""Run output of ``fenform.io``.

* ``io.BinaryHistory``: frames, their records and the reference mesh read back bit for bit; a
  truncated file, a mesh of another node count and a missing history are refused, naming the file.

Written by all ranks together, read back on rank 0: the file runs serially and under
``mpirun -n 2``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fenform.io import BinaryHistory, HistoryError, RunOutput, read_history, read_history_frames, read_history_mesh


def test_binary_history_round_trip(tmp_path_factory, comm):
    """Frames, their records and the reference mesh read back bit for bit; a truncated file, a
    mesh of another node count and a missing history are refused, naming the file."""
    folder = comm.bcast(str(tmp_path_factory.mktemp("history")) if comm.rank == 0 else None, root=0)
    out = RunOutput(folder, comm)
    hist = BinaryHistory(out, "h")
    points = np.random.default_rng(9).normal(size=(7, 3))
    triangles = np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6]])
    hist.set_mesh(points, triangles)
    frames = [np.random.default_rng(i).normal(size=(7, 3)) for i in range(4)]
    for i, f in enumerate(frames):
        hist.append(0.1 * i, f if comm.rank == 0 else None, step=i, stage="test")
    if comm.rank == 0:
        t, a = read_history(hist.header)
        assert np.array_equal(t, [0.0, 0.1, 0.2, 0.30000000000000004])
        assert np.array_equal(a, np.stack(frames))
        p, c = read_history_mesh(hist.header)
        assert np.array_equal(p, points) and np.array_equal(c, triangles)
        assert [r["step"] for r in read_history_frames(hist.header)] == [0, 1, 2, 3]
        # truncated: the last frame cut short
        data = hist.bin.read_bytes()
        hist.bin.write_bytes(data[:-8])
        with pytest.raises(HistoryError, match="h.bin' is truncated"):
            read_history(hist.header)
        hist.bin.write_bytes(data)
        np.savez(hist.mesh_file, points=points[:5], triangles=triangles[:1])
        with pytest.raises(HistoryError, match="has 5 nodes, the frames .* 7"):
            read_history_mesh(hist.header)
        with pytest.raises(HistoryError, match="does not exist"):
            read_history(Path(folder) / "missing.json")
    comm.Barrier()


def test_an_error_on_rank_0_is_raised_on_every_rank(comm):
    """``io.on_rank0``: the result on rank 0; an exception raised there is raised on every rank,
    so no rank waits in a collective call for one that failed."""
    from fenform.io import on_rank0

    assert on_rank0(comm, lambda: 42) == (42 if comm.rank == 0 else None)

    def fail():
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        on_rank0(comm, fail)
    comm.Barrier()

