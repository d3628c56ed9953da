"""fenform: forming and un-forming of fibre-steered composite preforms with FEniCSx."""

import os as _os

__version__ = "0.1.0"

# PT-SCOTCH (dolfinx's default mesh partitioner on both Debians) partitions with threads, and
# its answer then depends on the machine's load: two `mpirun -n 2` runs of the same input got
# different partitions, hence different round-off and, in a chattering contact state, different
# answers. One thread makes the partition a function of the mesh alone. Read by SCOTCH at
# every call; a value set by the user wins.
_os.environ.setdefault("SCOTCH_PTHREAD_NUMBER", "1")
