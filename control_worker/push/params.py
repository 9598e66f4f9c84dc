"""Parameters of the pushing controller: the seed's Table 4, in one place.

Every default below is the value of Table 4 of seed 001 unless its comment says otherwise.
Override with ``dataclasses.replace(PushControlParams(), H=35, ...)`` or
``PushControlParams.from_mapping({...})`` (config files, CLI flags).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

from control_worker.push.pusher_slider import PusherSlider

TABLE4_W: tuple[float, float, float, float] = (10.0, 10.0, 0.05, 0.1)  # the seed's W
TABLE4_MU_P = 0.19  # the seed's pusher–slider friction μ_sp (the juice brick's nominal)


@dataclass(frozen=True)
class PushControlParams:
    # --- dynamic model (Table 4): slider a × b (m), mass (kg), μ_ss, μ_sp
    a: float = 0.062
    b: float = 0.082
    mass: float = 0.287
    mu_g: float = 0.32
    # μ_sp: a lower bound of the brick's, not Table 4's 0.19 (not in the seed). The motion cone
    # the MPC plans sticking in must not be wider than the plant's: where it was (c × 1.3, or
    # the MuJoCo brick, whose cones at p_y = 0 are 0.27 and 0.24 against the model's 0.43 at
    # 0.19), two in five sticking commands slid and each drift cost a slide back. Measured
    # on `proposed`, tracker, seeds 0–19, at 0.14 / 0.19: model plant 18 / 17 of 20, MuJoCo
    # 17 / 12, c × 1.3 19 / 6 (docs/control.md)
    mu_p: float = 0.14
    c: float | None = None  # limit-surface constant; None → exact uniform-pressure value
    # --- controller (Table 4)
    Ts: float = 0.050  # control period (s)
    d: int = 3  # delay to compensate, in periods (0 = no compensation)
    H: int = 20  # horizon
    H_m: int = 3  # steps the sliding families keep their sliding mode, family (9)
    epsilon: float = 0.001  # Algorithm 1: cost bonus of the previous mode (0 = off)
    u_n_min: float = 0.001  # m/s, u_xm
    u_n_max: float = 0.02  # m/s, u_xM
    u_t_min: float = -0.05  # m/s, u_ym
    u_t_max: float = 0.05  # m/s, u_yM
    lam: float = 0.75  # |p_y| ≤ λ b/2
    u_nom: tuple[float, float] = (0.005, 0.0)  # ū (m/s)
    # W: Table 4's 10 diag(1, 1, 0.005, 0.01) (``TABLE4_W``) with the along-track weight 5 instead
    # of 10 (our choice). Along-track error is timing, not path: charged like the lateral error,
    # it held the push back to the clock after a shove instead of closing the lateral error.
    # 3 recovers faster still but corrects the straight push's drift more often on MuJoCo with
    # the tracker (up to 7 switches after 2 s against 1 at 5; docs/control.md)
    W: tuple[float, float, float, float] = (5.0, 10.0, 0.05, 0.1)
    W_H: tuple[float, float, float, float] = (600.0, 600.0, 6.0, 0.0)  # 200 diag(3,3,0.03,0)
    R: tuple[float, float] = (10.0, 10.0)  # 10 diag(1,1)
    # --- not in Table 4 (our choices; see docs/control.md)
    # W_H ← the DARE cost-to-go of the sticking model with Table 4's own W and R (the reference
    # note's recommendation; False = Table 4's diagonal W_H). It tells the 1 s horizon what a
    # lateral error costs later: shoves recovered in ~5 s instead of never, off-axis pushes end
    # 1–4 mm from the target instead of 4–16 mm (docs/control.md).
    riccati_terminal: bool = True
    # …and its p_y entry, which the DARE cannot give (p_y is uncontrollable while sticking):
    # the offset left at the horizon's end keeps turning the slider, so it has a price. With
    # Table 4's 0, slides end with p_y on the far side and the slider drifts into the next
    # correction; 50 was the best of 20/30/50/100 over seeds 0–9 (docs/control.md).
    riccati_py_weight: float = 50.0
    # Algorithm 1's ε for a sliding mode only while the slide carries the contact toward the
    # face centre (False = the seed's: always). Held past the centre, a slide ended with p_y
    # ~1.5 mm on the far side, and the heading offset that needs drove the next correction:
    # `proposed` ≤ 4 switches on 77 of 80 seeds instead of 71 (docs/control.md).
    eps_toward_centre: bool = True
    cone_margin: float = 0.0005  # m/s: sliding families stay this far outside the cone (10 % of ū)
    alpha: float = math.radians(5.0)  # rad/s, angular speed of rotation references (seed §5.3)
    predictor_substeps: int = 5  # RK4 steps per period in the delay predictor
    # Pose filter gain K ∈ (0, 1]: x̂ = x̂⁻ + K (z − x̂⁻), x̂⁻ the model prediction with the
    # command executed during the last period. 1 = raw measurements, filter off (the seed);
    # 0.15 keeps the MPC from answering 1 mm / 0.5° tracker noise with input jitter.
    pose_filter_gain: float = 0.15
    # …and the gain for p_y, lower because the model predicts p_y best (constant while
    # sticking) while its measurement carries the whole tracker noise: at the pose gain, the
    # noise in p̂_y alone triggered needless slides (docs/control.md).
    contact_filter_gain: float = 0.05
    # m: an innovation in x, y or p_y beyond this on two periods in a row is a real jump (a
    # shove; 5σ of a 1 mm tracker, and one outlier is not enough): the measurement is taken
    # as it is, so the low gains do not slow the recovery.
    filter_jump: float = 0.005
    # m: a translation starting within this of its planned line follows that line (from the
    # slider's projection) instead of re-aiming at its end point from where the slider is
    # (§3.4): a rotation moves a point-pushed slider 2–3 cm, and re-aiming would leave the
    # final heading 13–20° off the planned Θ. 0 = the seed's re-anchoring always.
    line_hold: float = 0.03
    # rad: a change of direction up to this is not split into a pure rotation (§3.4); the MPC
    # takes it as a heading error of the next line. A point pusher cannot turn a slider in
    # place: a 40° turn moves it 2–3 cm, which ruins pushes to close targets; with the Riccati
    # terminal cost the controller steers through such errors itself (docs/control.md).
    min_turn: float = math.radians(50.0)
    # m: a pure rotation between two lines becomes an arc of this radius tangent to both,
    # tracked by path following (0 = the seed's rotation in place). A point pusher cannot turn
    # a slider in place: the seed's 63° rotation carried the brick 60–70 mm along an arc of
    # radius ≈ c²/|p_y| and left it ~40 mm beside the last line, which was then re-aimed at
    # P2 33–39° off Θ. 60 mm is above the tightest sticking turn of the MuJoCo brick
    # (c ≈ 40 mm, |p_y| ≤ λ b/2: c²/|p_y| ≈ 52 mm) (docs/control.md).
    turn_radius: float = 0.06
    # m: the slider's lead on the reference's clock, as the MPC sees it, is capped at this
    # (not in the seed; inf = the seed's clock). Held to its clock, a slider ahead of it (after
    # a shove, or a fast correction) was slowed to u_n_min for seconds, and a slow push cannot
    # steer: its turn rate scales with v_n. The split table's first shove then took 6.05–8.80 s
    # to come back under 5 mm, 4.40–4.50 s capped. A lag is left whole: capped too, the model
    # plant's straight push met its target on 14 of 20 seeds instead of 18. The price: faster
    # recoveries leave identification fewer slides to read μ_p from (docs/control.md).
    max_lead: float = 0.006
    goal_tol: float = 0.001  # m: a translation ends this short of its end point
    rot_tol: float = math.radians(1.0)  # rad: a rotation ends within this of its target
    # a translation ends only on its line and heading too: within end_lateral_tol (m) of the
    # line and end_heading_tol (rad) of its direction; beyond, the line is extended by
    # end_overshoot (m) to correct, and a last segment still beyond there is "goal_missed".
    # Tighter than the 5 mm / 3° a scenario is judged by, since they act on the estimate.
    end_lateral_tol: float = 0.003
    end_heading_tol: float = math.radians(2.0)
    end_overshoot: float = 0.003
    timeout_factor: float = 2.0  # a segment times out after factor × nominal duration + slack
    timeout_slack: float = 5.0  # s

    # --- online identification (control_worker/push/identification.py; not in the seed)
    # estimate c, μ_p and the centre-of-friction offset during a push (on by default: it
    # brings back the split table's and the MuJoCo corners' shoves, and straight pushes meet
    # their target as often as without it: `proposed`, seeds 0–19, on / off, model plant
    # 18 / 18, c × 1.3 19 / 19, MuJoCo 17 / 17; docs/control.md weighs the report's rows)
    identify: bool = True
    ident_window: int = 10  # periods per posterior update of c and o_y, and of μ_p
    ident_c_bounds: tuple[float, float] = (0.5, 3.0)  # c within these × the uniform-pressure c
    ident_mu_grid: tuple[float, float, float] = (0.05, 0.8, 31)  # μ_p candidates (lo, hi, n)
    # rad over ident_window periods: a commanded turn beyond this counts as c's excitation
    ident_min_dtheta: float = math.radians(1.0)
    # m: a period informs μ_p when the slips its candidates predict spread beyond this
    ident_min_slip_spread: float = 0.0001
    # the tracker's heading error as the heading tracks model it, measured in closed loop on
    # MuJoCo `proposed` (tracker, seed 1) at 192 × 144: 0.79° sd with a lag-1 correlation of
    # 0.4, counted as white of (1 + ρ)/(1 − ρ) its variance, and a slow part that does not
    # average out (the mean over 160 frames still 0.32° sd). The sim cell's 320 × 240 stream
    # is less noisy (0.62° sd, ρ 0.21, slow 0.14°; p_y 0.26 mm sd against 0.71): these bounds,
    # and ident_py_sigma's, stay on the safe side of it
    ident_heading_white: float = math.radians(1.07)  # rad, 1σ
    ident_heading_slow: float = math.radians(0.35)  # rad, 1σ
    ident_heading_slow_tau: float = 10.0  # s, its correlation time
    ident_offset_memory: float = 20.0  # s: older heading tracks fade with this time constant
    # periods at a track's start that only settle its filter: after a slide the pusher still
    # moves along the face for a few periods (the delay, the drive), which the commands do not
    # say; counted, the split table's `proposed` switched 8–15 times after 2 s, 7–9 without
    ident_settle: int = 6
    ident_py_sigma: float = 0.001  # m, the tracker's position noise (1σ)
    # an estimate is adopted when it is clear of the value in use by this many of its own σ…
    ident_adopt_sigmas: float = 2.0
    # …the offset in use then moves to the near edge of that band, when it lies more than this
    # outside it. A floor on the gap instead (2 mm) left the offset in use stuck up to 2 mm
    # off an estimate sure to 0.4 mm, for the rest of the push, and adopted a heading drift
    # read early as 2.7 ± 1.0 mm on the model plant with c × 1.3 (18 of 20 seeds meet the
    # straight-push target with this rule, 17 with the floor; docs/control.md)
    ident_offset_step: float = 0.001  # m
    ident_min_change: float = 0.02  # …and c and μ_p by this relative change
    # the identified c and μ_p go to the pose filter and the delay predictor (the state the
    # MPC starts from). Off: on MuJoCo `proposed` (tracker, seeds 0–4, Table 4's μ_sp) adopting
    # them took the runs from 1 switch after 2 s to 1–9, each change of c or μ_p a correction
    # (docs/control.md); c is still estimated, since the offset is fitted jointly with it.
    ident_adopt_model: bool = False
    # …and True also writes them into the QPs. Measured on MuJoCo corners (Table 4's μ_sp): a
    # larger c in the QPs makes the MPC's recoveries slower (seed 0's shoves 14.65 s, 12.2 s
    # with the QPs updated, 4.9 s and 4.6 s without; docs/control.md). o_y enters both.
    ident_mpc: bool = False

    def __post_init__(self) -> None:
        problems = []
        if self.Ts <= 0:
            problems.append("Ts must be > 0")
        if self.d < 0:
            problems.append("d must be >= 0")
        if self.H < 2:
            problems.append("H must be >= 2")
        if not 1 <= self.H_m <= self.H:
            problems.append("H_m must be in [1, H]")
        if self.epsilon < 0:
            problems.append("epsilon must be >= 0")
        if not (0 < self.u_n_min < self.u_n_max):
            problems.append("need 0 < u_n_min < u_n_max")
        if not self.u_t_min < self.u_t_max:
            problems.append("need u_t_min < u_t_max")
        if not self.u_n_min <= self.u_nom[0] <= self.u_n_max:
            problems.append("u_nom[0] must lie within [u_n_min, u_n_max]")
        if not 0 < self.lam <= 1:
            problems.append("lam must be in (0, 1]")
        if self.alpha <= 0:
            problems.append("alpha must be > 0")
        if not 0 <= self.min_turn < math.pi:
            problems.append("min_turn must be in [0, π)")
        if self.turn_radius < 0:
            problems.append("turn_radius must be >= 0")
        if self.line_hold < 0:
            problems.append("line_hold must be >= 0")
        if self.riccati_py_weight < 0:
            problems.append("riccati_py_weight must be >= 0")
        if not 0 < self.pose_filter_gain <= 1:
            problems.append("pose_filter_gain must be in (0, 1]")
        if not 0 < self.contact_filter_gain <= 1:
            problems.append("contact_filter_gain must be in (0, 1]")
        if min(self.end_lateral_tol, self.end_heading_tol) <= 0 or self.end_overshoot < 0:
            problems.append("need end_lateral_tol, end_heading_tol > 0 and end_overshoot >= 0")
        if self.ident_window < 2:
            problems.append("ident_window must be >= 2")
        if (
            min(
                self.ident_heading_white,
                self.ident_heading_slow_tau,
                self.ident_offset_memory,
                self.ident_py_sigma,
            )
            <= 0
        ):
            problems.append(
                "ident_heading_white, ident_heading_slow_tau, ident_offset_memory, "
                "ident_py_sigma must be > 0"
            )
        if self.ident_heading_slow < 0 or self.ident_settle < 0 or self.ident_adopt_sigmas < 0:
            problems.append("ident_heading_slow, ident_settle, ident_adopt_sigmas must be >= 0")
        if self.ident_mpc and not self.ident_adopt_model:
            problems.append("ident_mpc needs ident_adopt_model")
        lo, hi = self.ident_c_bounds
        if not 0 < lo < 1 < hi:
            problems.append("ident_c_bounds must satisfy 0 < lo < 1 < hi")
        mlo, mhi, mn = self.ident_mu_grid
        if not (0 < mlo < mhi and mn >= 2):
            problems.append("ident_mu_grid must be (lo, hi, n) with 0 < lo < hi, n >= 2")
        if not self.max_lead >= 0:
            problems.append("max_lead must be >= 0")
        if self.filter_jump <= 0:
            problems.append("filter_jump must be > 0")
        if problems:
            raise ValueError("; ".join(problems))

    def model(self) -> PusherSlider:
        return PusherSlider(self.a, self.b, self.mu_p, c=self.c)

    @classmethod
    def from_strings(cls, pairs: Sequence[str]) -> PushControlParams:
        """Defaults overridden by ``KEY=VALUE`` strings (CLI ``--set``); ``a,b,c`` is a tuple,
        ``none`` is None. Raises ValueError with a one-line reason."""
        kinds = {f.name: type(getattr(cls(), f.name)) for f in fields(cls)}
        values: dict[str, Any] = {}
        for pair in pairs:
            key, sep, text = pair.partition("=")
            key = key.strip()
            if not sep or key not in kinds:
                raise ValueError(
                    f"bad override {pair!r}: expected KEY=VALUE with KEY one of {', '.join(kinds)}"
                )
            try:
                if text.strip().lower() == "none":
                    values[key] = None
                elif "," in text:
                    values[key] = tuple(float(v) for v in text.split(","))
                elif kinds[key] is bool:
                    if text.strip().lower() not in ("true", "false", "1", "0"):
                        raise ValueError("expected true or false")
                    values[key] = text.strip().lower() in ("true", "1")
                elif kinds[key] is int:
                    values[key] = int(text)
                else:
                    values[key] = float(text)
            except ValueError as exc:
                raise ValueError(f"bad value in {pair!r}: {exc}") from exc
        return cls.from_mapping(values)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> PushControlParams:
        """Defaults overridden by `values` (unknown keys are an error)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown push-control parameters: {', '.join(unknown)}")
        conv = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        return replace(cls(), **conv)  # type: ignore[arg-type]
