"""What the contact terms share: checks of their parameters, the penalty stiffness, the refresh
prologue x = X + u, and maps between the node numberings of spaces on one mesh.

* Parameters are checked once, with their units in the message (``_check_number``): a penalty
  stiffness k > 0 in N/mm^3 (= MPa/mm), lengths in mm.
* ``_Penalty``: the penalty stiffness k of a contact is a dolfinx Constant ``_k`` in its forms; the
  property ``stiffness`` checks a new value, which acts from the next assembly (no new forms).
* ``_positions_at(contact, u)``: a contact's refresh evaluates the current positions x = X + u (mm)
  of the sheet's nodes, X the reference positions (a flat sheet: X3 = 0) and u the sheet's
  displacement, and stores u_k = u, the state at which the linearised contact terms are exact.
  Where the contact's point space numbers its nodes as the displacement does, x = X + u node by
  node, with no interpolation (``_reference_nodes``).
* ``_node_map(V, W)``: the index array m with node i of V node m[i] of W, for two Lagrange spaces
  of one degree on one mesh with different block sizes (a nodal force and its 3 x 3 tangent).
"""

from __future__ import annotations

import math

import numpy as np

from .. import compat


def _check_number(name: str, value, unit: str, positive: bool) -> float:
    """float(value), finite and > 0 (``positive``) or >= 0; a ValueError naming ``name`` otherwise."""
    bound = "positive" if positive else "non-negative"
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a {bound} number ({unit}), got {value!r}") from None
    if not (math.isfinite(x) and (x > 0 if positive else x >= 0)):
        raise ValueError(f"{name} must be {bound} and finite ({unit}), got {value!r}")
    return x


def _check_stiffness(stiffness) -> float:
    return _check_number("contact stiffness", stiffness, "N/mm^3", positive=True)


def _positions_at(contact, u):
    """A contact's refresh prologue: u (default the sheet's) must be the sheet's displacement;
    stores u_k = u and returns the current node positions (n, 3) in ``contact.points``."""
    u = contact.u if u is None else u
    if u is not contact.u:
        raise ValueError(f"{type(contact).__name__}.update: u must be the sheet's displacement Function")
    contact.u_k.x.array[:] = u.x.array
    X = getattr(contact, "_nodes_X", None)
    if X is None:
        contact._nodes_X = X = _reference_nodes(contact.sheet, contact.points.function_space)
    if X is False:
        contact.points.interpolate(contact._position)
    else:  # x = X + u at the nodes: no interpolation (6 per Newton iterate in the forming scene)
        np.add(X, u.x.array, out=contact.points.x.array)
    return contact.points.x.array.reshape(-1, 3)


def _reference_nodes(sheet, V):
    """The reference positions X of the nodes of V (flat: z = 0), as V's array, when V numbers its
    nodes as the sheet's displacement does (then x = X + u node by node); else False."""
    W = sheet.V
    if V.dofmap.index_map_bs != 3 or V.dofmap.index_map_bs != W.dofmap.index_map_bs or \
            V.dofmap.index_map.size_local != W.dofmap.index_map.size_local or \
            V.dofmap.index_map.num_ghosts != W.dofmap.index_map.num_ghosts or \
            not np.array_equal(compat.dofmap_array(V), compat.dofmap_array(W)):
        return False
    n = W.dofmap.index_map.size_local + W.dofmap.index_map.num_ghosts
    # (n, 3) padded with zeros for a flat (gdim 2) mesh: the flat sheet's X = (X1, X2, 0)
    return np.array(W.tabulate_dof_coordinates()[:n], dtype=float).reshape(-1)


class _Penalty:
    """The penalty stiffness k (N/mm^3) of a contact, a Constant ``_k`` in its forms: the property
    ``stiffness`` checks a new value and tells the contact (``_stiffness_changed``)."""

    @property
    def stiffness(self) -> float:
        return float(self._k.value)

    @stiffness.setter
    def stiffness(self, value):
        self._k.value = _check_stiffness(value)
        self._stiffness_changed()

    def _stiffness_changed(self):
        pass


def _node_map(V, W):
    """Index array m with node i of V (a block of its dofs, ghosts included) node m[i] of W (the same
    mesh and degree, another block size)."""
    vd, wd = compat.dofmap_array(V), compat.dofmap_array(W)
    m = np.full(V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts, -1, dtype=np.int64)
    m[vd.ravel()] = wd.ravel()
    if np.any(m < 0):
        raise ValueError("_node_map: a node of V is in no cell")
    return m
