"""fenform: forming and un-forming of fibre-steered composite preforms with FEniCSx."""

import os as _os

__version__ = "0.1.0"

# PT-SCOTCH (dolfinx's default mesh partitioner on both Debians) partitions with threads, and
# its answer then changed from run to run of the same input on 2 ranks. With one thread the
# partition depends on the mesh and the number of ranks only. SCOTCH reads the variable at every
# call, so this covers every mesh built after `import fenform` (not those built before). The
# setting is process-wide and reaches child processes; a value the user set wins.
_os.environ.setdefault("SCOTCH_PTHREAD_NUMBER", "1")
