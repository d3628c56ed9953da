"""Contact of a sheet: with rigid tools, with itself, and friction.

Units: mm, N, MPa; a penalty stiffness k in N/mm^3 (= MPa/mm); pressures and tractions per unit
*reference* area. Every term is a piece of the residual R(u; v) = dPi/du . v - loads: the
negative virtual work of a contact force f, - int f . v dA, in UFL with its tangent (``ufl.derivative``
of the term, or the term's own ``jacobian``).

Modules
-------
``penalty``       ``PenaltyContact``: frictionless penalty contact p_c = k <-g> with a rigid tool;
                  ``all_checks``.
``step_limit``    ``PenetrationLimit``: a Newton step filter that keeps nodes from diving into a tool.
``self_contact``  ``SelfContact``: a node-to-node penalty between non-neighbouring nodes of one sheet.
``nodal``         ``NodalContacts``: the tool, wall and self-contact of a P1 sheet as one node-wise term.
``ply_interface`` ``PlyInterface``: node-to-surface contact, adhesion and viscous friction between two
                  plies of a stack that slide over each other by tens of mm.
``friction``      ``CoulombFriction``: regularised Coulomb friction (return mapping) with slip history;
                  ``ViscousFriction``: the viscous friction of a resin film, t = -(eta/film) v_T.
``base``          what they share: parameter checks, the penalty stiffness property, the refresh
                  prologue x = X + u, node maps between spaces.

The modules import one way: ``base`` <- ``penalty`` <- ``step_limit``; ``base`` <- ``self_contact``;
``penalty``, ``self_contact`` <- ``nodal``; ``base`` <- ``friction``; ``base``, ``self_contact`` <-
``ply_interface``. None imports ``fenform.tools``:
a tool is any object with ``query`` and ``linearisation`` (``fenform.tools.RigidTool``).
"""

from .friction import CoulombFriction, ViscousFriction
from .nodal import NodalContacts
from .penalty import PenaltyContact, all_checks
from .ply_interface import PlyInterface
from .self_contact import SelfContact
from .step_limit import PenetrationLimit

# the private helpers, importable from the package too (the tests import ``_positions_at``)
from .base import _check_number, _check_stiffness, _node_map, _Penalty, _positions_at, _reference_nodes  # noqa: F401
from .friction import _check_nonnegative, _check_slip_length  # noqa: F401
from .self_contact import _ramp  # noqa: F401

__all__ = ["PenaltyContact", "PenetrationLimit", "PlyInterface", "SelfContact", "NodalContacts", "CoulombFriction", "ViscousFriction",
           "all_checks"]
