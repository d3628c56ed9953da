"""The mesh partition is a function of the mesh alone, not of the machine's load.

PT-SCOTCH, dolfinx's default partitioner on both Debians, partitions with threads unless
SCOTCH_PTHREAD_NUMBER = 1, which ``import fenform`` sets (a value the user set wins). With
threads the same disc (radius 60 mm, h = 4 mm) built on 2 ranks came out in 3 different
partitions in the first 4 builds of one process, and in 2 different ones in 3 separate runs;
with one thread it came out in the same partition every time, alone and beside busy processes
(session 15). A different partition changes round-off, and with it the answer of a run
whose path is sensitive. The race shows only now and then, so only the setting is tested.
"""

from __future__ import annotations

import os
import subprocess
import sys


def test_importing_fenform_asks_scotch_for_one_thread():
    import fenform  # noqa: F401

    assert os.environ["SCOTCH_PTHREAD_NUMBER"] == "1"


def test_a_users_setting_wins():
    env = {**os.environ, "SCOTCH_PTHREAD_NUMBER": "2"}
    out = subprocess.run([sys.executable, "-c", "import fenform, os; print(os.environ['SCOTCH_PTHREAD_NUMBER'])"],
                         env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "2"
