"""Shortened Newton steps near the tool: ``PenetrationLimit``.

A node off the tool carries no contact force and no contact stiffness, so a Newton step moves it as
if the tool were not there: a soft sheet's first step of a load increment can throw its nodes deep
into the tool, and Newton then spends iterations pulling them back. ``PenetrationLimit`` is a step
filter for ``NonlinearProblem(step_limiter=...)``: a node i whose linearised gap would fall more
than ``depth`` (mm) below min(g_i, 0),

    g_i + s d_i . du_i  <  min(g_i, 0) - depth,

has its whole update du_i (all ``block_size`` components) scaled by

    f_i = (min(g_i, 0) - depth - g_i) / (s d_i . du_i)   in (0, 1)

to reach that depth, node by node (the others' are left alone; over several contacts the
smallest f_i; ``PenaltyContact.step_factors``). s is the ``scale`` of the step: how far the point
where ``update`` evaluates moves per unit of du. d is ``direction``, the gap's gradient where it is
linearised (P1: within 30 eps of the tool) and the normal n elsewhere; so a node far off a tool
whose gap is not a distance (``GraphTool``) lands near the depth, not exactly at it. Near
convergence the updates are far shorter than ``depth`` and nothing is changed: the converged
state is the plain method's.
"""

from __future__ import annotations

import numpy as np

from .base import _check_number
from .penalty import PenaltyContact


class PenetrationLimit:
    """A Newton step filter (``NonlinearProblem(step_limiter=...)``, module docstring): no node of
    the sheet moves more than ``depth`` (mm) deeper into the tool of any of ``contacts`` in one
    Newton step, by its linearised gap; a node that would has its whole update scaled down.

    ``block_size``: components of the unknown per node, the first three the sheet's displacement
    (3; 6 for ``LayeredSheet``'s (u, w), whose slip w is then scaled with its node); the unknown
    must number its nodes as the contacts' sheet does. ``limited`` counts the shortened node
    updates, ``limited_iterations`` the Newton iterations with one (this rank's).
    """

    def __init__(self, contacts, depth: float, block_size: int = 3):
        contacts = list(contacts)
        if not contacts or not all(isinstance(c, PenaltyContact) for c in contacts):
            raise ValueError(f"PenetrationLimit needs one or more PenaltyContact, got {contacts!r}")
        if len({c.num_owned for c in contacts}) != 1:
            raise ValueError("PenetrationLimit: the contacts must be on one sheet")
        self.depth = _check_number("penetration limit depth", depth, "mm", positive=True)
        if block_size not in (3, 6):
            raise ValueError(f"block_size must be 3 or 6, got {block_size!r}")
        self.contacts, self.block_size = contacts, block_size
        self.limited = 0
        self.limited_iterations = 0

    def __call__(self, du: np.ndarray, scale: float = 1.0) -> bool:
        """Shorten du (this rank's owned entries of the update, changed in place); whether it did."""
        n = self.contacts[0].num_owned
        if du.size != n * self.block_size:
            raise ValueError(f"PenetrationLimit: the update has {du.size} owned entries, the contacts' sheet "
                             f"{n} nodes of {self.block_size}")
        if not du.flags.c_contiguous:  # a reshaped copy would lose the edit
            raise ValueError("PenetrationLimit: the update must be a contiguous array (it is changed in place)")
        nodes = du.reshape(n, self.block_size)
        f = np.ones(n)
        for c in self.contacts:
            np.minimum(f, c.step_factors(nodes[:, :3], self.depth, scale), out=f)
        short = np.flatnonzero(f < 1.0)
        if len(short) == 0:
            return False
        nodes[short] *= f[short, None]
        self.limited += len(short)
        self.limited_iterations += 1
        return True
