"""Uncertain meso-scale worlds: the truth behind what the planner sees.

A world draws its parameters uniformly from a box: by default the very box the planner certified
its robust plan for (seed 000 §III: μ in its interval, each damping coefficient within ±10 %, the
DTP tip-line angle α within its bound), or that box scaled (``scale_bounds``). It keeps the TRUE
start of the part hidden (the planner gets the sensed start: truth plus a bounded sensing error)
and adds an actuation error to every probe placement. Plans run open-loop on the true state,
integrated by default with the planner's own quasi-static LCP stepper (``control_worker.meso``)
at the planner's step, so inside the certified box a success is the model agreeing with itself;
``INTEGRATORS`` also offers the same stepper 4× finer and penalty (compliant) contacts instead
of the LCP. Collisions are wall or slot-corner contacts that carry force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_worker.meso.mechanics import (
    ADAPT_TOL_UM,
    Contact,
    Probe,
    Trajectory,
    Wall,
    _wall_arrays,
    _wrench_rows,
    admittance,
    tip_contacts,
    wall_contacts,
)
from control_worker.meso.params import UM_PER_M, MesoParams, MesoUncertainty
from control_worker.meso.planner import MesoPlan, MesoTask
from control_worker.meso.primitives import PushStep, probes_for, run_step


@dataclass(frozen=True)
class MesoWorld:
    params: MesoParams
    sense_err: tuple[float, float, float]  # sensed − true start (µm, µm, rad)
    dtp_err: tuple[tuple[float, float], ...]  # per plan step, probe placement error (µm)
    stp_err: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class MesoOutcome:
    success: bool
    reason: str
    final: tuple[float, float, float]  # true final pose (µm, µm, rad)
    collision: bool
    trajectories: tuple[Trajectory, ...] = ()


def draw_world(
    rng: np.random.Generator,
    nominal: MesoParams,
    bounds: MesoUncertainty,
    n_steps: int,
    mu_interval: tuple[float, float] | None = None,
) -> MesoWorld:
    """One world, uniformly inside the bounds (``mu_interval`` overrides the bounds' μ)."""
    lo, hi = mu_interval if mu_interval is not None else (bounds.mu_lo, bounds.mu_hi)
    r = bounds.damping_rel
    f = rng.uniform(1 - r, 1 + r, size=3)
    params = nominal.with_(
        mu=float(rng.uniform(lo, hi)),
        e_x=nominal.e_x * f[0],
        e_y=nominal.e_y * f[1],
        e_theta=nominal.e_theta * f[2],
        misalign=float(rng.uniform(-bounds.misalign, bounds.misalign)),
    )
    s = bounds.sense_pos
    sense = (
        float(rng.uniform(-s, s)),
        float(rng.uniform(-s, s)),
        float(rng.uniform(-bounds.sense_theta, bounds.sense_theta)),
    )
    c = bounds.actuation
    dtp = tuple((float(a), float(b)) for a, b in rng.uniform(-c, c, size=(n_steps, 2)))
    stp = tuple((float(a), float(b)) for a, b in rng.uniform(-c, c, size=(n_steps, 2)))
    return MesoWorld(params, sense, dtp, stp)


def execute(
    plan: MesoPlan,
    world: MesoWorld,
    step_um: float = 4.0,
    keep: bool = False,
    integrator: str = "rigid",
) -> MesoOutcome:
    """Run ``plan`` open-loop in ``world``: the plan was made from the sensed start, the part
    really starts at sensed − sensing error. ``integrator`` is one of ``INTEGRATORS``: the
    planner's own stepper (``rigid``), the same at a 4× finer step, or penalty contacts."""
    task: MesoTask = plan.task
    sensed = np.array([task.start[0] * UM_PER_M, task.start[1] * UM_PER_M, task.start[2]])
    q = sensed - np.array(world.sense_err)
    tol_p = task.tol_position * UM_PER_M
    walls = task.slot.walls(world.params, tol_p)
    corners = task.slot.corners(world.params)
    trs = []
    collision = False
    for k, step in enumerate(plan.steps):
        tr = _integrate(
            integrator,
            q,
            step,
            world.params,
            walls,
            corners,
            np.array(world.dtp_err[k]),
            np.array(world.stp_err[k]),
            step_um,
        )
        if keep:
            trs.append(tr)
        collision = collision or tr.wall_force > 0
        q = tr.q_final
        if not tr.success:
            return MesoOutcome(
                False,
                f"step {k + 1} ({step.primitive}): {tr.reason}",
                tuple(q),
                collision,
                tuple(trs),
            )
    goal = np.array([task.goal[0] * UM_PER_M, task.goal[1] * UM_PER_M, task.goal[2]])
    dpos = max(abs(q[0] - goal[0]), abs(q[1] - goal[1]))
    dth = abs(math.remainder(q[2] - goal[2], math.pi))
    if collision:
        return MesoOutcome(False, "collision with the slot walls", tuple(q), True, tuple(trs))
    if dpos > tol_p or dth > task.tol_theta:
        return MesoOutcome(
            False,
            f"outside tolerance: {dpos:.1f} µm, {math.degrees(dth):.2f}°",
            tuple(q),
            False,
            tuple(trs),
        )
    return MesoOutcome(True, "inside the slot tolerances", tuple(q), False, tuple(trs))


def run_trials(
    plan: MesoPlan,
    n: int,
    seed: int,
    step_um: float = 4.0,
    mu_interval: tuple[float, float] | None = None,
    bounds: MesoUncertainty | None = None,
    integrator: str = "rigid",
) -> list[MesoOutcome]:
    """``n`` seeded worlds around the plan's nominal parameters, drawn in ``bounds`` (default the
    box the plan was certified for), integrated with ``integrator``."""
    rng = np.random.default_rng(seed)
    box = bounds if bounds is not None else plan.bounds
    out = []
    for _ in range(n):
        w = draw_world(rng, plan.params, box, len(plan.steps), mu_interval)
        out.append(execute(plan, w, step_um, integrator=integrator))
    return out


# --- scaled boxes and independent integration -----------------------------------------------------


def scale_bounds(bounds: MesoUncertainty, scale: float, mu_nominal: float) -> MesoUncertainty:
    """The box ``scale`` × as wide as ``bounds``: every ± half-width times ``scale``, the μ interval
    about ``mu_nominal`` (clipped at 0), E's relative spread (kept below 1)."""
    # written as growth of the certified ends so that scale 1 gives the certified box bit for bit
    lo = max(0.0, bounds.mu_lo - (scale - 1.0) * (mu_nominal - bounds.mu_lo))
    hi = bounds.mu_hi + (scale - 1.0) * (bounds.mu_hi - mu_nominal)
    return MesoUncertainty(
        bounds.sense_pos * scale,
        bounds.sense_theta * scale,
        bounds.actuation * scale,
        lo,
        hi,
        min(bounds.damping_rel * scale, 0.95),
        bounds.misalign * scale,
    )


@dataclass(frozen=True)
class CompliantContact:
    """A penalty contact law in place of the LCP's rigid complementarity.

    Normal force ``k·penetration`` (µN/µm), friction regularised Coulomb: viscous with slope
    μ·f_n/``v_slip`` below the slip speed ``v_slip`` (µm/s), μ·f_n above it. The defaults are
    stiff: at the seed's largest push force (e_x · 140 µm/s ≈ 2.3e4 µN) a tip sinks ~0.2 µm.
    """

    k: float = 1.0e5
    v_slip: float = 0.05
    step_um: float = 4.0  # probe travel per (fixed) time step


def _compliant_velocity(
    cts: list[Contact], q: np.ndarray, params: MesoParams, h: float, law: CompliantContact
) -> tuple[np.ndarray, np.ndarray]:
    """Part twist over one step and the normal forces (µN), linearly implicit in the springs.

    Each contact is off, sticking (linear friction) or sliding (±μ f_n); the set is iterated until
    it is consistent, with the sticking slope taken from the previous iterate's f_n.
    """
    m = len(cts)
    E = np.linalg.inv(admittance(q, params))
    if m == 0:
        return np.zeros(3), np.zeros(0)
    N, T = _wrench_rows(cts, q[:2])
    un = np.array([N[j, :2] @ ct.u for j, ct in enumerate(cts)])
    ut = np.array([T[j, :2] @ ct.u for j, ct in enumerate(cts)])
    pen = np.array([-ct.gap for ct in cts])
    mus = np.array([ct.mu for ct in cts])
    k, hk = law.k, law.k * h
    f0 = k * pen + hk * un  # f_n = f0 − h k N v: the penetration at the end of the step
    on = f0 > 0.0
    mode = np.zeros(m)  # 0 stick, ±1 sliding with slip sign
    fn_prev = np.maximum(f0, 0.0)
    v = np.zeros(3)
    fn = np.zeros(m)
    for _ in range(30):
        # E v = Σ f_n Nᵀ + f_t Tᵀ with f_n = f0 − h k N v and f_t linear (stick) or ∓μ f_n (slide)
        w_n = np.where(on, hk, 0.0)
        c_t = np.where(on & (mode == 0.0), mus * fn_prev / law.v_slip, 0.0)
        s_t = np.where(on, mode * mus, 0.0)
        f_on = np.where(on, f0, 0.0)
        A = E + (N.T * w_n) @ N + (T.T * c_t) @ T - (T.T * (s_t * hk)) @ N
        b = N.T @ f_on + T.T @ (c_t * ut) - T.T @ (s_t * f_on)
        v = np.linalg.solve(A, b)
        fn = f0 - hk * (N @ v)
        vt = T @ v - ut
        new_on = on & (fn > 0.0)
        new_mode = np.where(np.abs(vt) <= law.v_slip, 0.0, np.sign(vt))
        # a sliding contact keeps its sign while it still slides that way (no chatter)
        new_mode = np.where((mode != 0.0) & (mode * vt > 0.0), mode, new_mode)
        fn_on = np.where(new_on, np.maximum(fn, 0.0), 0.0)
        steady = float(np.abs(fn_on - fn_prev).max()) <= 1e-6 * (1.0 + float(fn_on.max()))
        if steady and (new_on == on).all() and (new_mode == mode).all():
            break
        on, mode, fn_prev = new_on, new_mode, fn_on
    return v, np.where(on, np.maximum(fn, 0.0), 0.0)


def simulate_compliant(
    q0: np.ndarray,
    probes: tuple[Probe, ...],
    duration: float,
    params: MesoParams,
    walls: tuple[Wall, ...] = (),
    corners: tuple[tuple[float, float], ...] = (),
    law: CompliantContact = CompliantContact(),
) -> Trajectory:
    """The same push as ``mechanics.simulate`` with penalty contacts and a fixed small step.

    Same part, viscous support, probes, walls, corners and friction coefficients; no LCP, no
    adaptive step. Any positive normal force at a wall or slot corner counts as a collision.
    """
    q = np.array(q0, dtype=float)
    vmax = max([math.hypot(*p.u) for p in probes] + [0.0])
    if duration <= 0.0 or vmax == 0.0:
        return Trajectory(True, "no motion", np.zeros(1), q[None, :].copy(), ((),), 0.0)
    n = max(1, math.ceil(duration * vmax / law.step_um))
    h = duration / n
    U = [np.array(p.u, float) for p in probes]
    zero2 = np.zeros(2)
    reach = 2.0 * h * vmax + 1.0
    wall_arrays = _wall_arrays(walls)
    ts, qs = [0.0], [q.copy()]
    modes_log: list[tuple[tuple[str, str], ...]] = [()]
    wall_force, min_gap = 0.0, math.inf
    for i in range(n):
        t = i * h
        cts: list[Contact] = []
        for p, u in zip(probes, U, strict=True):
            tip = (p.p0[0] + p.u[0] * t, p.p0[1] + p.u[1] * t)
            cts += tip_contacts(q, tip, u, p.mu, params.part, reach, p.label)
        n_probe = len(cts)
        for j, corner in enumerate(corners):
            cts += tip_contacts(q, corner, zero2, params.wall_mu, params.part, reach, f"corner{j}")
        cts += wall_contacts(q, walls, params.wall_mu, params.part, reach, wall_arrays)
        v, fn = _compliant_velocity(cts, q, params, h, law)
        if not np.all(np.isfinite(v)):
            return Trajectory(
                False,
                "compliant step diverged",
                np.array(ts),
                np.array(qs),
                tuple(modes_log),
                wall_force,
                min_gap,
            )
        for j in range(n_probe, len(cts)):
            min_gap = min(min_gap, cts[j].gap)
            wall_force = max(wall_force, float(fn[j]))
        q = q + h * v
        ts.append(t + h)
        qs.append(q)
        modes_log.append(
            tuple((ct.label, "touch") for ct, f in zip(cts, fn, strict=True) if f > 0.0)
        )
    return Trajectory(
        True, "done", np.array(ts), np.array(qs), tuple(modes_log), wall_force, min_gap
    )


# how a world's pushes are integrated: the planner's own stepper, the same 4× finer, or penalty
# contacts (a different contact model, not only a different step)
INTEGRATORS = ("rigid", "fine_step", "compliant")


def _integrate(
    integrator: str,
    q: np.ndarray,
    step: PushStep,
    params: MesoParams,
    walls: tuple[Wall, ...],
    corners: tuple[tuple[float, float], ...],
    dtp_err: np.ndarray,
    stp_err: np.ndarray,
    step_um: float,
) -> Trajectory:
    if integrator == "rigid":
        return run_step(q, step, params, walls, corners, dtp_err, stp_err, step_um=step_um)
    if integrator == "fine_step":
        return run_step(
            q,
            step,
            params,
            walls,
            corners,
            dtp_err,
            stp_err,
            step_um=step_um / 4.0,
            tol_um=ADAPT_TOL_UM / 4.0,
        )
    if integrator == "compliant":
        probes = probes_for(step, params, dtp_err, stp_err)
        return simulate_compliant(q, probes, step.duration, params, walls, corners)
    raise ValueError(f"unknown integrator {integrator!r} (one of {', '.join(INTEGRATORS)})")
