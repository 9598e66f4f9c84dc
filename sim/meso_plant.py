"""Uncertain meso-scale worlds: the truth behind what the planner sees.

A world draws its parameters from the bounds of seed 000 §III (μ in its interval, each damping
coefficient within ±10 %, the DTP tip-line angle α within its bound), keeps the TRUE start of
the part hidden (the planner gets the sensed start: truth plus a bounded sensing error) and adds
an actuation error to every probe placement. Plans run open-loop on the true state through the
same quasi-static LCP mechanics the planner predicts with (``control_worker.meso``); collisions
are wall or slot-corner contacts that carry force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_worker.meso.mechanics import Trajectory
from control_worker.meso.params import UM_PER_M, MesoParams, MesoUncertainty
from control_worker.meso.planner import MesoPlan, MesoTask
from control_worker.meso.primitives import run_step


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
    plan: MesoPlan, world: MesoWorld, step_um: float = 4.0, keep: bool = False
) -> MesoOutcome:
    """Run ``plan`` open-loop in ``world``: the plan was made from the sensed start, the part
    really starts at sensed − sensing error."""
    task: MesoTask = plan.task
    sensed = np.array([task.start[0] * UM_PER_M, task.start[1] * UM_PER_M, task.start[2]])
    q = sensed - np.array(world.sense_err)
    tol_p = task.tol_position * UM_PER_M
    walls = task.slot.walls(world.params, tol_p)
    corners = task.slot.corners(world.params)
    trs = []
    collision = False
    for k, step in enumerate(plan.steps):
        tr = run_step(
            q,
            step,
            world.params,
            walls,
            corners,
            np.array(world.dtp_err[k]),
            np.array(world.stp_err[k]),
            step_um=step_um,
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
) -> list[MesoOutcome]:
    """``n`` seeded worlds around the plan's nominal parameters and bounds."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        w = draw_world(rng, plan.params, plan.bounds, len(plan.steps), mu_interval)
        out.append(execute(plan, w, step_um))
    return out
