"""Shared pytest configuration of the fenform test suite.

* the markers ``slow`` and ``serial`` are registered in pyproject.toml;
* under ``mpirun -n 2`` the automatic garbage collector is off, and garbage is
  collected after every test on all ranks together (then a barrier): PETSc/dolfinx
  objects have collective destructors, and a collection that a rank's own
  allocations triggered mid-test hung the other rank (Debian 13, dolfinx 0.9:
  ``test_contact.py`` on 2 ranks);
* a few fixtures shared by the whole run (communicator, a small flat mesh, the 16 mm forming run).
"""

from __future__ import annotations

import gc

import pytest
from mpi4py import MPI

# pytest's name for the widest fixture scope: built once, shared by every test of the run
WHOLE_RUN = "session"


def pytest_configure(config):
    comm = MPI.COMM_WORLD
    if comm.size > 1:
        gc.disable()  # collected after every test, together (_collective_teardown)
    if comm.size > 1 and not config.option.basetemp:
        # one temporary root per rank: ranks must not clean up each other's folders
        import tempfile

        config.option.basetemp = tempfile.mkdtemp(prefix=f"pytest-rank{comm.rank}-")


def pytest_collection_modifyitems(config, items):
    """Skip tests marked ``serial`` when running on more than one rank."""
    if MPI.COMM_WORLD.size == 1:
        return
    skip = pytest.mark.skip(reason="serial: test meaningful on one rank only")
    for item in items:
        if "serial" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _collective_teardown():
    """After each test: free collective objects on all ranks together."""
    yield
    gc.collect()
    MPI.COMM_WORLD.Barrier()


@pytest.fixture(scope=WHOLE_RUN)
def comm():
    return MPI.COMM_WORLD


@pytest.fixture(scope=WHOLE_RUN)
def unit_square(comm):
    """A flat 2x2 unit-square triangle mesh (area 1), enough for homogeneous states."""
    import dolfinx.mesh

    return dolfinx.mesh.create_unit_square(comm, 2, 2)


@pytest.fixture(scope=WHOLE_RUN)
def formed_16mm(tmp_path_factory, comm):
    """(folder, summary) of the forming scene at its defaults (dynamic driver, tied interface,
    0.02 MPa) but on a P1 stack (degree = 1) at h = 16 mm, without pictures and fields: the fast
    forming shared by the forming and un-forming tests."""
    from fenform.scenes import run

    folder = comm.bcast(str(tmp_path_factory.mktemp("formed16")) if comm.rank == 0 else None, root=0)
    return folder, run("twisted-plate-forming", folder, comm=comm, h=16.0, degree=1, pictures=False,
                       fields=False)

