"""Tool, wall and self-contact of a P1 triangle sheet as one node-wise term: ``NodalContacts``.

    R_n(u; v) = - int (f + K (u - u_k)) . v dA     (the vertex rule),

f (MPa, per unit reference area) the sum of the contacts' nodal forces and K = df/du (MPa/mm) the
sum of their node-wise tangents, both from the contacts' last ``update``
(``PenaltyContact.nodal_terms``, ``SelfContact.nodal_terms``), u_k the displacement then. With the
vertex rule each contact's own form is node-wise already, so the sum is the same residual and
tangent as the contacts' own terms added (to round-off); the one term carries 15 numbers per node
(f, K and u_k) whatever the number of contacts. It is exact at u = u_k only.
"""

from __future__ import annotations

import dolfinx.fem
import numpy as np
import ufl

from .. import compat
from ..kinematics import vertex_dx
from .base import _node_map
from .penalty import PenaltyContact
from .self_contact import SelfContact


class NodalContacts:
    """Tool, wall and self-contact of a P1 triangle sheet as one node-wise term of the residual,

        - int (f + K (u - u_k)) . v dA   (vertex rule),

    f = sum of the contacts' nodal forces per area and K their node-wise tangents
    (``PenaltyContact.nodal_terms``, ``SelfContact.nodal_terms``), u_k the
    displacement at the last ``update``. With the vertex rule each contact's own form is node-wise
    already, so the sum is the same residual and tangent (to round-off), but one term packs 15
    numbers per node instead of each contact its own, and the penalty ramp (a softplus: an
    exponential and a logarithm at every vertex of every cell, for every contact) is evaluated
    once per node in NumPy, not in the kernels.
    A ``SelfContact``'s pair coupling still goes in through its ``add_jacobian``.

    ``update(u)`` refreshes every contact at u and then the sums (call it where each contact's
    ``update`` would be called: before every assembly). The term is exact at u = u_k only (a plane's
    closed-form gap, exact at any u in ``PenaltyContact.residual``, is linearised here too), and a
    contact's ``stiffness`` or ``smoothing`` changed acts from the next ``update``.
    """

    def __init__(self, contacts, self_contact=None):
        self.contacts = list(contacts)
        if not all(isinstance(c, PenaltyContact) for c in self.contacts):
            raise ValueError(f"NodalContacts: contacts must be PenaltyContact, got {self.contacts!r}")
        if self_contact is not None and not isinstance(self_contact, SelfContact):
            raise ValueError(f"NodalContacts: self_contact must be a SelfContact or None, got {self_contact!r}")
        self.self_contact = self_contact
        bodies = self.contacts + ([self_contact] if self_contact is not None else [])
        if not bodies:
            raise ValueError("NodalContacts needs at least one contact")
        sheet = bodies[0].sheet
        if any(b.sheet is not sheet for b in bodies):
            raise ValueError("NodalContacts: all contacts must be on one sheet")
        if sheet.degree != 1 or compat.cell_type_name(sheet.mesh) != "triangle":
            raise ValueError("NodalContacts: P1 triangle sheets only (node-wise contact forms)")
        self.sheet, self.u = sheet, sheet.u
        V = sheet.V
        self.dx = vertex_dx(sheet.mesh)
        self.force = dolfinx.fem.Function(V, name="contact_force")
        self.stiffness_matrix = dolfinx.fem.Function(compat.function_space(sheet.mesh, "Lagrange", 1, (9,)),
                                                     name="contact_stiffness")
        self.u_k = dolfinx.fem.Function(V, name="u_at_nodal_contact_update")
        self._to_q9 = _node_map(V, self.stiffness_matrix.function_space)
        # node i of a contact's spaces is node m[i] of V (a PenaltyContact numbers the nodes of its
        # gap, normal and normal-gradient spaces alike)
        self._maps = [_node_map(c.gap.function_space, V) for c in self.contacts]
        self.update(self.u)

    def update(self, u=None):
        """Refresh every contact at u (the sheet's displacement), then the summed f and K; u_k = u."""
        u = self.u if u is None else u
        for c in self.contacts:
            c.update(u)
        if self.self_contact is not None:
            self.self_contact.update(u)
        self.refresh()

    def refresh(self):
        """The summed f and K from the contacts' last updates (u_k = the sheet's displacement now)."""
        self.u_k.x.array[:] = self.u.x.array
        nloc = len(self.u.x.array) // 3
        f = np.zeros((nloc, 3))
        K = np.zeros((nloc, 9))
        for c, to_v in zip(self.contacts, self._maps):
            on, fc, Kc = c.nodal_terms()  # by the contact's own node numbering
            idx = to_v[on]
            f[idx] += fc
            K[idx] += Kc.reshape(-1, 9)
        if self.self_contact is not None:
            on, fc, Kc = self.self_contact.nodal_terms()  # by the nodes of V, the sheet's space
            f[on] += fc
            K[on] += Kc.reshape(-1, 9)
        self.force.x.array[:] = f.reshape(-1)
        self.stiffness_matrix.x.array.reshape(-1, 9)[self._to_q9] = K

    def residual(self, v):
        """The term to add to R(u; v): - int (f + K (u - u_k)) . v dA (exact at u = u_k)."""
        Km = ufl.as_matrix([[self.stiffness_matrix[3 * a + b] for b in range(3)] for a in range(3)])
        return -ufl.dot(self.force + ufl.dot(Km, self.u - self.u_k), v) * self.dx
