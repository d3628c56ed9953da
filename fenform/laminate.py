"""A stack of viscous UD thermoplastic plies on one sheet: ``PlyStack``.

A laminate of n plies at angles theta_k (degrees, from the x axis of a flat blank) whose plies
are *tied* (no inter-ply slip) moves as one mid-surface u; each ply keeps its own fibre
a0_k = (cos theta_k, sin theta_k). Per unit reference area the incremental potential of a step
of dt from u_n is the sum of the plies' (``materials.ViscousFibreFluid``, docs/design.md
section 3.5),

    Pi_m = sum_k t [dt phi(D; a_k) + E_fibre/2 (a0_k.E.a0_k)^2],

and the bending energy is the sum of the plies' orthotropic bending, each about its own
mid-surface (``bending.OrthotropicBending`` with a0_k; D = Q t^3/12 of one ply):

    Pi_b = sum_k W_b(K; a0_k).

That is the bending of a stack whose plies slide over each other in bending (a viscous film
between them carries no bending shear over a forming's time scale), not the tied laminate's
classical D = sum Q_k (z_k^3 - z_(k-1)^3)/3, which for four plies would be 16 times stiffer.
The tied membrane is the opposite limit: a quasi-isotropic stack tied in its plane can only
form by fibre strain (it locks), a cross-ply one shears as a viscous pin-jointed net.

Units: mm, N, MPa, s. Raises ValueError for an empty or non-finite list of angles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import ufl

from .bending import OrthotropicBending
from .materials import ViscousFibreFluid


def _angles(angles) -> tuple[float, ...]:
    try:
        a = tuple(float(x) for x in np.atleast_1d(angles))
    except (TypeError, ValueError):
        raise ValueError(f"angles must be a list of numbers (degrees), got {angles!r}") from None
    if not a or not all(np.isfinite(a)):
        raise ValueError(f"angles must be a non-empty list of finite numbers (degrees), got {angles!r}")
    return a


@dataclass
class PlyStack:
    """Tied plies at ``angles`` (degrees) of one ``membrane`` law and ply ``bending``.

    ``membrane``: ``ViscousFibreFluid`` (its thickness is the ply's); ``bending``:
    ``OrthotropicBending`` of one ply in its fibre frame (default Haanappel et al.'s E1 = 25,
    E2 = 12.5, G12 = 10 MPa, nu12 = 0.32 at the membrane's ply thickness)."""

    angles: tuple = (0.0, 90.0)
    membrane: ViscousFibreFluid = field(default_factory=ViscousFibreFluid)
    bending: OrthotropicBending | None = None

    def __post_init__(self):
        self.angles = _angles(self.angles)
        if self.bending is None:
            self.bending = OrthotropicBending.from_plies(E1=25.0, E2=12.5, G12=10.0, nu12=0.32,
                                                         thickness=self.membrane.thickness)

    @property
    def thickness(self) -> float:
        """The stack's thickness (mm)."""
        return len(self.angles) * self.membrane.thickness

    @staticmethod
    def fibre(angle_deg: float):
        """a0 of a ply at ``angle_deg`` from the x axis, as a UFL 2-vector (flat blank)."""
        a = np.radians(angle_deg)
        return ufl.as_vector([float(np.cos(a)), float(np.sin(a))])

    def _fibres(self, plies):
        plies = range(len(self.angles)) if plies is None else plies
        return [self.fibre(self.angles[k]) for k in plies]

    def membrane_energy(self, sheet, u_n, dt, u=None, plies=None):
        """Pi_m per unit reference area (UFL) for a step of ``dt`` from ``u_n``: of the plies of the
        indices ``plies`` (default all; one, for a stack whose plies move apart)."""
        return self.membrane.energy(sheet, u_n, dt, u=u, fibre=self._fibres(plies))

    def bending_form(self, sheet, u=None, region=None, plies=None):
        """Pi_b as a UFL form (cells and facets; ``bending.OrthotropicBending.energy_form``) of the
        plies of the indices ``plies`` (default all)."""
        return self.bending.energy_form(sheet, u=u, region=region, fibre=self._fibres(plies))

    def ply_kinematics(self, sheet, angle_deg: float, u=None):
        """(fibre direction in 3D, intra-ply shear angle (rad), fibre strain) of the ply at
        ``angle_deg`` as UFL: a = F a0/|F a0|, gamma = pi/2 - angle(F a0, F b0), |F a0| - 1."""
        F = sheet.F(u)
        a0 = self.fibre(angle_deg)
        b0 = ufl.as_vector([-a0[1], a0[0]])
        fa, fb = F * a0, F * b0
        la, lb = ufl.sqrt(ufl.dot(fa, fa)), ufl.sqrt(ufl.dot(fb, fb))
        cos = ufl.max_value(ufl.min_value(ufl.dot(fa, fb) / (la * lb), 1.0), -1.0)
        return fa / la, np.pi / 2 - ufl.acos(cos), la - 1.0
