"""The mesh partition depends on the mesh and the number of ranks only, not on the machine's load.

PT-SCOTCH, dolfinx's default partitioner on both Debians, partitions with threads unless
SCOTCH_PTHREAD_NUMBER = 1, which ``import fenform`` sets (a value the user set wins). With
threads, a disc of radius 60 mm at h = 4 mm built 4 times in one process on 2 ranks came out
in 3 different partitions, and the disc of the membrane pressed onto a sphere in 3 different
ones in 5 separate runs; with one thread every build gave the same partition, alone and beside
busy processes. A different partition changes round-off, and with it the answer of a run
whose path is sensitive. The race shows only now and then, so only the setting is tested.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

#: the environment of an MPI rank: a child Python that saw it could try to join the job
_MPI_PREFIXES = ("OMPI_", "PMIX_", "PMI_", "HYDRA_", "MPI_")


@pytest.mark.parametrize("given, expected", [(None, "1"), ("2", "2")])
def test_importing_fenform_asks_scotch_for_one_thread_unless_told_otherwise(given, expected):
    env = {k: v for k, v in os.environ.items() if not k.startswith(_MPI_PREFIXES) and k != "SCOTCH_PTHREAD_NUMBER"}
    if given is not None:
        env["SCOTCH_PTHREAD_NUMBER"] = given
    out = subprocess.run([sys.executable, "-c", "import os, fenform; print(os.environ['SCOTCH_PTHREAD_NUMBER'])"],
                         env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == expected
