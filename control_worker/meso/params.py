"""Seed defaults and the frozen parameter dataclasses of the meso-scale model.

Internal units of this package: micrometres, seconds, micronewtons, radians (1 N·s/m equals
1 µN·s/µm, so the seed's damping numbers carry over unchanged). Public entry points take and
return SI (metres, radians) and convert here, at the edge.

Frames: world W (x right, y up; the DTP is actuated along x), part P with its x axis along the
part's SHORT side and its y axis along the LONG side, so θ = 0 is the "upright" part of the
seed's Fig. 5 (long edge facing the DTP) and θ = π/2 the part lying in the horizontal slot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

UM_PER_M = 1e6

# --- seed values (section III, IV-A, V-A), in one place -------------------------------------
PART_LENGTH_UM = 1616.0  # long side (part y)
PART_WIDTH_UM = 837.0  # short side (part x)
E_X = 160.89  # N·s/m == µN·s/µm
E_Y = 160.89
# The seed's "60.64 N·m·s" lost its µ sign: 60.64 µN·m·s = 60.64e6 µN·µm·s,
# ρ = sqrt(e_θ/e_x) ≈ 614 µm
E_THETA = 60.64e6  # µN·µm·s
MU_NOMINAL = 0.30
MU_INTERVAL = (0.24, 0.36)  # the seed's "0.3 ± 0.36" read as an interval around 0.30
PROBE_SPEEDS_UM_S = (140.0, 75.0, 7.4)  # the three DTP speeds of section III
SENSE_POS_UM = 5.0  # ±, position (one 5.26 µm pixel)
SENSE_THETA_RAD = math.radians(0.3)  # ±, orientation
ACTUATION_UM = 5.0  # ±, probe position relative to the part
DAMPING_REL = 0.10  # E within ±10 %
# Not given numerically by the seed (Fig. 4 only draws them): our choices, configurable.
DTP_TIP_SPACING_UM = 600.0  # distance between the two DTP tips (fits the 837 µm short edge)
DTP_MISALIGN_MAX_RAD = math.radians(0.5)  # ± bound of the tip-line angle α (unequal tips)
WALL_MU = 0.30  # slot wall – part friction (a wall contact means failure anyway)


@dataclass(frozen=True)
class PartGeometry:
    """Rectangle half-extents: ``hx`` along part x (short side), ``hy`` along part y (long)."""

    hx: float = PART_WIDTH_UM / 2.0
    hy: float = PART_LENGTH_UM / 2.0


@dataclass(frozen=True)
class MesoParams:
    """One world's physical parameters (nominal by default)."""

    e_x: float = E_X
    e_y: float = E_Y
    e_theta: float = E_THETA
    mu: float = MU_NOMINAL  # probe–part Coulomb coefficient
    wall_mu: float = WALL_MU
    misalign: float = 0.0  # DTP tip-line angle α [rad]
    tip_spacing: float = DTP_TIP_SPACING_UM
    part: PartGeometry = field(default_factory=PartGeometry)

    @property
    def rho2(self) -> float:
        return self.e_theta / self.e_x

    def with_(self, **kw: float) -> MesoParams:
        return replace(self, **kw)  # type: ignore[arg-type]


@dataclass(frozen=True)
class MesoUncertainty:
    """The three bounded uncertainties of section III (all ± half-widths, µm and rad)."""

    sense_pos: float = SENSE_POS_UM
    sense_theta: float = SENSE_THETA_RAD
    actuation: float = ACTUATION_UM
    mu_lo: float = MU_INTERVAL[0]
    mu_hi: float = MU_INTERVAL[1]
    damping_rel: float = DAMPING_REL
    misalign: float = DTP_MISALIGN_MAX_RAD

    def check(self) -> str | None:
        """Reason the bounds are impossible, or None."""
        if not (0.0 <= self.mu_lo <= self.mu_hi):
            return f"impossible friction interval [{self.mu_lo}, {self.mu_hi}] (need 0 <= lo <= hi)"
        if not (0.0 <= self.damping_rel < 1.0):
            return f"damping uncertainty must be in [0, 1), got {self.damping_rel}"
        for name in ("sense_pos", "sense_theta", "actuation", "misalign"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                return f"uncertainty bound {name} must be finite and >= 0, got {v}"
        return None

    @classmethod
    def from_si(
        cls,
        sense_pos_m: float = SENSE_POS_UM / UM_PER_M,
        sense_theta_rad: float = SENSE_THETA_RAD,
        actuation_m: float = ACTUATION_UM / UM_PER_M,
        mu: tuple[float, float] = MU_INTERVAL,
        damping_rel: float = DAMPING_REL,
        misalign_rad: float = DTP_MISALIGN_MAX_RAD,
    ) -> MesoUncertainty:
        return cls(
            sense_pos_m * UM_PER_M,
            sense_theta_rad,
            actuation_m * UM_PER_M,
            mu[0],
            mu[1],
            damping_rel,
            misalign_rad,
        )
