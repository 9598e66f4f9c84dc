"""Motion primitives of seed 000 §IV: probe placement, one open-loop push, properties.

A primitive's input is the seed's u = (d2, v_p, t_p): d2 the world-y offset of the DTP's top tip
from the (sensed or predicted) part centre, v_p one of the three probe speeds, t_p the duration.
The DTP pushes along −x; its bottom tip sits ``tip_spacing`` below the top one, on a line turned
by the misalignment α (unequal tips, Fig. 4 right). The STP is held in place.

Properties are characteristic functions over simulated trajectories (1 = the trajectory has
it), plus the seed's closed-form sufficient conditions at the initial point (Lemmas 1–3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_worker.meso.mechanics import (
    ADAPT_TOL_UM,
    SEPARATE,
    STICK,
    Probe,
    Trajectory,
    Wall,
    part_vertices,
    rot,
    simulate,
)
from control_worker.meso.params import MesoParams, PartGeometry

STANDOFF_UM = 25.0  # probes start this far from the predicted part (> sensing + actuation error)


@dataclass(frozen=True)
class PushStep:
    """One open-loop push of a plan (µm, s, rad internally; ``as_dict`` gives SI)."""

    primitive: str  # "y-translation", "rotation", "x-translation"
    phase: str  # "tilt", "to-two-contact", "rotate", "insert"
    dtp_top: tuple[float, float]  # start of the DTP top tip, world µm
    stp: tuple[float, float] | None  # held single-tip probe, world µm
    speed: float  # v_p, µm/s (DTP moves along −x)
    duration: float  # t_p, s
    d2: float  # top-tip offset from the predicted part centre, µm
    predicted: tuple[float, float, float]  # nominal configuration after the push

    def as_dict(self, params: MesoParams) -> dict:
        top = np.array(self.dtp_top)
        bottom = dtp_bottom(top, params)
        travel = self.speed * self.duration
        return {
            "primitive": self.primitive,
            "phase": self.phase,
            "inputs": {
                "d2_m": self.d2 * 1e-6,
                "v_p_m_s": self.speed * 1e-6,
                "t_p_s": self.duration,
            },
            "probes": {
                "dtp_tips_start_m": [
                    [top[0] * 1e-6, top[1] * 1e-6],
                    [bottom[0] * 1e-6, bottom[1] * 1e-6],
                ],
                "dtp_tips_end_m": [
                    [(top[0] - travel) * 1e-6, top[1] * 1e-6],
                    [(bottom[0] - travel) * 1e-6, bottom[1] * 1e-6],
                ],
                "stp_m": None if self.stp is None else [self.stp[0] * 1e-6, self.stp[1] * 1e-6],
            },
            "predicted_X_WP": {
                "x_m": self.predicted[0] * 1e-6,
                "y_m": self.predicted[1] * 1e-6,
                "theta_rad": self.predicted[2],
            },
        }


def dtp_bottom(top: np.ndarray, params: MesoParams) -> np.ndarray:
    """The dual-tip probe's bottom tip: ``tip_spacing`` below ``top``, tilted by misalignment."""
    a = params.misalign
    return np.asarray(top, float) + params.tip_spacing * np.array([math.sin(a), -math.cos(a)])


def boundary_x(q: np.ndarray, y: float, part: PartGeometry) -> float | None:
    """Largest x of the part's outline on the horizontal line at height y (None if it misses)."""
    V = part_vertices(q, part)
    xs = []
    for i in range(4):
        (x1, y1), (x2, y2) = V[i], V[(i + 1) % 4]
        if (y1 - y) * (y2 - y) <= 0.0 and y1 != y2:
            xs.append(x1 + (y - y1) * (x2 - x1) / (y2 - y1))
    return max(xs) if xs else None


def dtp_start(
    q_hat: np.ndarray, d2: float, params: MesoParams, standoff: float = STANDOFF_UM
) -> np.ndarray:
    """Top-tip start so that the nearer tip is ``standoff`` from the predicted part.

    Nominal α = 0.
    """
    top_y = q_hat[1] + d2
    nominal = params.with_(misalign=0.0)
    xs = []
    for y_off in (0.0, -params.tip_spacing):
        bx = boundary_x(q_hat, top_y + y_off, params.part)
        if bx is not None:
            xs.append(bx)
    x_face = max(xs) if xs else float(part_vertices(q_hat, params.part)[:, 0].max())
    del nominal
    return np.array([x_face + standoff, top_y])


def probes_for(
    step: PushStep,
    params: MesoParams,
    dtp_err: np.ndarray | None = None,
    stp_err: np.ndarray | None = None,
) -> tuple[Probe, ...]:
    """The probes that execute ``step`` in a world with parameters ``params``.

    The actuation errors, if given, offset the tips.
    """
    top = np.array(step.dtp_top, float) + (dtp_err if dtp_err is not None else 0.0)
    bottom = dtp_bottom(top, params)
    u = (-step.speed, 0.0)
    out = [
        Probe((top[0], top[1]), u, params.mu, "dtp_top"),
        Probe((bottom[0], bottom[1]), u, params.mu, "dtp_bottom"),
    ]
    if step.stp is not None:
        s = np.array(step.stp, float) + (stp_err if stp_err is not None else 0.0)
        out.append(Probe((s[0], s[1]), (0.0, 0.0), params.mu, "stp"))
    return tuple(out)


def run_step(
    q: np.ndarray,
    step: PushStep,
    params: MesoParams,
    walls: tuple[Wall, ...] = (),
    corners: tuple[tuple[float, float], ...] = (),
    dtp_err: np.ndarray | None = None,
    stp_err: np.ndarray | None = None,
    step_um: float = 4.0,
    tol_um: float = ADAPT_TOL_UM,
) -> Trajectory:
    """Simulate one push ``step`` from ``q`` in a world with ``params`` (and actuation errors)."""
    return simulate(
        q,
        probes_for(step, params, dtp_err, stp_err),
        step.duration,
        params,
        walls,
        corners,
        step_um,
        tol_um,
    )


# --- properties: characteristic functions over trajectories -----------------------------------


def touching(tr: Trajectory) -> list[dict[str, str]]:
    """Per step: probe name -> mode of its touching contacts (faces merged)."""
    out = []
    for modes in tr.modes[1:]:
        d: dict[str, str] = {}
        for label, mode in modes:
            probe = label.split(":")[0]
            if mode != SEPARATE:
                d[probe] = mode if probe not in d or d[probe] == mode else "mixed"
        out.append(d)
    return out


def first_two_point_step(tr: Trajectory) -> int | None:
    """Index (into ``touching(tr)``) of the first step where both DTP tips touch, if any."""
    return next((i for i, d in enumerate(touching(tr)) if len(d) == 2), None)


def chi_one_point_sticking(tr: Trajectory, tip: str, sense: int) -> bool:
    """Lemma 1 property: only ``tip`` touches, it sticks, the part turns with sign ``sense``."""
    if not tr.success:
        return False
    touched = False
    for d in touching(tr):
        if not d:
            continue
        if set(d) != {tip} or d[tip] != STICK:
            return False
        touched = True
    dth = tr.q_final[2] - tr.q[0][2]
    return touched and sense * dth > 0.0


def chi_to_two_contact(tr: Trajectory, first: str = "dtp_top") -> bool:
    """Lemma 3 property t².

    One-point sticking on ``first`` followed by two-point sticking to the end.
    """
    if not tr.success:
        return False
    phase = 0  # 0 = no contact yet, 1 = one-point, 2 = two-point
    for d in touching(tr):
        if not d:
            if phase > 0:
                return False  # contact lost
            continue
        keys = set(d)
        if keys == {first} and d[first] == STICK and phase <= 1:
            phase = 1
        elif keys == {"dtp_top", "dtp_bottom"} and all(m == STICK for m in d.values()):
            phase = 2
        else:
            return False
    return phase == 2


def chi_ends_flush(tr: Trajectory) -> bool:
    """Insertion property: contact is never lost once made, and two-point sticking, once
    reached, lasts to the end (a one-point phase may slide: the flush still sets θ = α)."""
    if not tr.success:
        return False
    touched = flush = False
    for d in touching(tr):
        if not d:
            if touched:
                return False
            continue
        touched = True
        if not set(d) <= {"dtp_top", "dtp_bottom"}:
            return False
        both = len(d) == 2 and all(m == STICK for m in d.values())
        if flush and not both:
            return False
        flush = flush or both
    return flush


def chi_two_point_sticking(tr: Trajectory) -> bool:
    """Lemma 2 property: once both tips touch they stick, and nothing else touches."""
    if not tr.success:
        return False
    both = False
    for d in touching(tr):
        if not d:
            continue
        if not set(d) <= {"dtp_top", "dtp_bottom"} or any(m != STICK for m in d.values()):
            return False
        both = both or len(d) == 2
    return both


def final_flush(tr: Trajectory) -> bool:
    """The push ends with both DTP tips sticking on the part (orientation set by the tip line)."""
    if not tr.success:
        return False
    d = touching(tr)[-1] if len(tr.modes) > 1 else {}
    return d.get("dtp_top") == STICK and d.get("dtp_bottom") == STICK


# --- closed-form sufficient conditions (initial point) --------------------------------------------


def sticking_ratio(
    q: np.ndarray, p_contact: np.ndarray, normal: np.ndarray, push: np.ndarray, params: MesoParams
) -> tuple[float, float]:
    """(λ_n, |λ_t|/λ_n) of a single sticking contact that moves the contact point at ``push``.

    Closed form v = A Jᵀ (J A Jᵀ)⁻¹ u (note §2.5); the contact sticks iff λ_n > 0 and the ratio
    ≤ μ. Condition (1) of Lemma 1 is this inequality written out for a push along x.
    """
    from control_worker.meso.mechanics import admittance

    r = np.asarray(p_contact, float) - q[:2]
    J = np.array([[1.0, 0.0, -r[1]], [0.0, 1.0, r[0]]])
    A = admittance(q, params)
    f = np.linalg.solve(J @ A @ J.T, np.asarray(push, float))
    n = np.asarray(normal, float)
    t = np.array([-n[1], n[0]])
    fn, ft = float(f @ n), float(f @ t)
    return fn, (abs(ft) / fn if fn > 0 else math.inf)


def lemma1_condition(q: np.ndarray, d2: float, params: MesoParams, speed: float = 1.0) -> bool:
    """Lemma 1 (1): the DTP top tip at world offset d2 on the right face sticks at the start."""
    y = q[1] + d2
    bx = boundary_x(q, y, params.part)
    if bx is None:
        return False
    R = rot(q[2])
    n = -(R @ np.array([1.0, 0.0]))  # right long face, normal into the part
    fn, ratio = sticking_ratio(q, np.array([bx, y]), n, np.array([-speed, 0.0]), params)
    return fn > 0 and ratio <= params.mu


def lemma3_condition(params: MesoParams, d_lever: float) -> bool:
    """Lemma 3 (8), our reading: the tip-line misalignment must keep the first-touching tip
    first (|tan α| below the part's lever ratio) and inside the friction cone (|tan α| < μ)."""
    ta = abs(math.tan(params.misalign))
    return ta < params.mu and ta * params.tip_spacing < max(d_lever, 0.0)
