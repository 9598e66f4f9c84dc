"""The *Plan awaiting approval* panel: what a plan must pass before Approve is enabled, the
figures an operator decides on, the outcome band as the spread of the predicted final poses
(and the success fraction with its interval), and Approve / Reject.

Approve, Reject (and the execution panel's Cancel) act on the job that was on screen when the
button was pressed: its id travels with the click. A stale page can still send a click for a
flagged plan: the panel re-checks before it calls the API.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from server import protocol as P
from web.client import JobView, parse_plan
from web.scene import SceneView
from web.state import Shared, operator, set_text


@dataclass(frozen=True)
class PlanCheck:
    """Whether a waiting plan may be approved, the reason if not, and the figures to show."""

    ok: bool
    reason: str
    figures: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class BandSpread:
    """Where the Monte-Carlo runs of a push end, against the plan's target (SI units)."""

    runs: int
    median_m: float  # median distance of a run's final position from the target
    worst_m: float
    worst_rad: float  # largest heading error of a final pose (wrapped to ±π)


def band_spread(band: P.OutcomeBand, target: P.Pose2D) -> BandSpread | None:
    """The spread of the band's final poses around ``target`` (None without trajectories)."""
    finals = [tr[-1] for tr in band.trajectories if tr]
    if not finals:
        return None
    d = np.hypot([f.x - target.x for f in finals], [f.y - target.y for f in finals])
    dth = np.array([f.theta - target.theta for f in finals])
    dth = np.abs((dth + math.pi) % (2.0 * math.pi) - math.pi)
    return BandSpread(len(finals), float(np.median(d)), float(d.max()), float(dth.max()))


def success_interval(band: P.OutcomeBand) -> tuple[float, float] | None:
    """The band's interval on its success fraction, when the planner states one."""
    iv = getattr(band, "success_interval", None)
    if iv is None:
        return None
    lo, hi = (float(v) for v in (iv if isinstance(iv, list | tuple) else (iv.lo, iv.hi)))
    return lo, hi


def band_figures(push: P.PushPlanMsg) -> list[tuple[str, str]]:
    """The outcome band in words: success fraction (with its interval) and the final spread."""
    band = push.band
    if band is None:
        return []
    s = f"{band.success_fraction:.0%} of {band.runs} runs"
    iv = success_interval(band)
    if iv is not None:
        s += f" (interval {iv[0]:.0%}–{iv[1]:.0%})"
    figs = [("predicted success", s)]
    spread = band_spread(band, push.target)
    if spread is not None:
        figs.append(
            (
                "final poses vs target",
                f"median {spread.median_m * 1e3:.1f} mm, worst {spread.worst_m * 1e3:.1f} mm "
                f"and {math.degrees(spread.worst_rad):.1f}° over {spread.runs} runs",
            )
        )
    if band.collides_with:
        figs.append(("may collide with", ", ".join(band.collides_with)))
    return figs


def check_plan(plan: Any) -> PlanCheck:
    """Checks a plan must pass before Approve is enabled (a flagged plan says why)."""
    figs: list[tuple[str, str]] = []
    if plan is None:
        return PlanCheck(False, "no plan attached to the job", ())
    if isinstance(plan, P.PickPlanMsg):
        g = plan.grasp
        figs.append(("target", plan.target_id))
        feasible = sum(c.feasible for c in g.candidates)
        figs.append(("grasp candidates feasible", f"{feasible} / {len(g.candidates)}"))
        if g.chosen is not None and 0 <= g.chosen < len(g.candidates):
            c = g.candidates[g.chosen]
            figs.append(
                (
                    "chosen grasp",
                    f"az {math.degrees(c.azimuth_rad):.0f}°, clearance "
                    + ("n/a" if c.clearance_m is None else f"{c.clearance_m * 1e3:.1f} mm"),
                )
            )
        if plan.push is not None:
            sub = check_plan(plan.push)
            return PlanCheck(
                sub.ok and plan.success,
                sub.reason if not sub.ok else plan.reason,
                tuple(figs) + sub.figures,
            )
        if not plan.success:
            return PlanCheck(False, plan.reason or "planner reported failure", tuple(figs))
        if g.chosen is None:
            return PlanCheck(False, g.reason or "no feasible grasp and no push", tuple(figs))
        return PlanCheck(True, "", tuple(figs))
    if isinstance(plan, P.PushPlanMsg):
        figs.append(("push", f"{plan.object_id}"))
        figs.extend(band_figures(plan))
        figs.append(("push length", f"{plan.push_length_m * 100:.1f} cm"))
        figs.append(("expected duration", f"{plan.expected_duration_s:.1f} s"))
        if plan.flagged:
            reason = f"flagged: {plan.flag_reason or 'no reason given'}"
            return PlanCheck(False, reason, tuple(figs))
        if not plan.success:
            return PlanCheck(False, plan.reason or "planner reported failure", tuple(figs))
        return PlanCheck(True, "", tuple(figs))
    if isinstance(plan, P.GraspPlanMsg):
        feasible = sum(c.feasible for c in plan.candidates)
        figs.append(("grasp candidates feasible", f"{feasible} / {len(plan.candidates)}"))
        if not plan.success or plan.chosen is None:
            return PlanCheck(False, plan.reason or "no feasible grasp", tuple(figs))
        if plan.width_m is not None:
            figs.append(("grasp width", f"{plan.width_m * 100:.1f} cm"))
        return PlanCheck(True, "", tuple(figs))
    success = bool(getattr(plan, "success", False))
    inner = getattr(plan, "plan", None)
    if isinstance(inner, dict):
        figs.append(("steps", str(len(inner.get("steps", [])))))
    reason = "" if success else str(getattr(plan, "reason", "planner reported failure"))
    return PlanCheck(success, reason, tuple(figs))


def push_of(plan: Any) -> P.PushPlanMsg | None:
    """The push of a pick or push plan (None for anything else)."""
    if isinstance(plan, P.PickPlanMsg):
        return plan.push
    return plan if isinstance(plan, P.PushPlanMsg) else None


class PlanPanel:
    """The waiting plan's figures and verdict, its drawing in 3D, Approve and Reject."""

    def __init__(self, sh: Shared, view: SceneView) -> None:
        self.sh = sh
        self.view = view
        self._key: Any = None  # (job, state, plan) last drawn
        gui = sh.server.gui
        self.folder = gui.add_folder("Plan awaiting approval")
        with self.folder:
            self.md = gui.add_markdown("No plan is waiting.")
            self.approve_btn = gui.add_button(
                "Approve", color="green", icon=viser.Icon.CHECK, disabled=True
            )
            # The job id on screen when the button was pressed travels with the click, so a job
            # that became the focus in between is never approved by mistake.
            self.approve_btn.on_click(lambda ev: sh.enqueue("approve", sh.shown_job, ev.client_id))
            self.reject_btn = gui.add_button(
                "Reject", color="orange", icon=viser.Icon.X, disabled=True
            )
            self.reject_btn.on_click(lambda ev: sh.enqueue("reject", sh.shown_job, ev.client_id))
        for kind in ("approve", "reject", "cancel"):
            sh.on(kind, functools.partial(self.transition, kind))

    def reset(self) -> None:
        """Redraw on the next render (another cell was chosen)."""
        self._key = None

    def set_enabled(self, approve: bool, reject: bool) -> None:
        for btn, on in ((self.approve_btn, approve), (self.reject_btn, reject)):
            if btn.disabled == on:
                btn.disabled = not on

    def render(self, job: JobView | None) -> bool:
        """Show ``job``'s plan; True when it is a new job (its live overlays must go)."""
        if job is None:
            set_text(self.md, "No plan is waiting.")
            self.set_enabled(False, False)
            new = self._key is not None
            self._key = None
            return new
        plan = parse_plan(job.plan)
        key = (job.id, job.state, json.dumps(job.plan, sort_keys=True) if job.plan else None)
        new = self._key is None or self._key[0] != job.id
        if key != self._key:
            self._key = key
            if job.waiting or job.state == "executing":
                self.view.show_plan(plan)
            elif job.terminal:
                self.view.clear_plan()
        if job.waiting:
            chk = check_plan(plan)
            figs = "\n".join(f"- **{k}**: {v}" for k, v in chk.figures)
            verdict = "passed its checks" if chk.ok else f"**cannot be approved**: {chk.reason}"
            set_text(
                self.md,
                f"Job `{job.id}` ({job.kind} {job.target}) waits for approval — {verdict}"
                f"\n\n{figs}",
            )
            self.set_enabled(chk.ok, True)
        else:
            set_text(
                self.md, "No plan is waiting." if job.terminal else f"Job `{job.id}`: {job.state}"
            )
            self.set_enabled(False, False)
        return new

    def transition(self, kind: str, job_id: Any, client_id: int | None) -> None:
        """Approve, reject or cancel the job that was on screen when the button was pressed."""
        sh = self.sh
        job = sh.focus if sh.focus is not None and sh.focus.id == job_id else None
        if job is None:
            why = "the job on screen changed; look again" if job_id else "no job selected"
            sh.notify(f"Cannot {kind}", why, client_id)
            return
        if kind == "approve" and job.waiting and not (chk := check_plan(parse_plan(job.plan))).ok:
            # The button is disabled for such a plan, but a stale page can still send the click.
            sh.notify(f"Cannot approve job {job.id}", chk.reason, client_id)
            sh.audit("approve refused", client_id, f"job {job.id}: {chk.reason}", None, job.id)
            return
        res = sh.api.transition(job.id, kind, operator(client_id))
        sh.audit(kind, client_id, f"job {job.id}", res, job_id=job.id)
        if res.ok:
            sh.notify(
                f"{kind.capitalize()}d" if kind != "cancel" else "Cancelled",
                f"job {job.id}",
                client_id,
                color="green" if kind == "approve" else "yellow",
                seconds=4,
            )
        elif res.status == 409:
            sh.notify(
                f"Cannot {kind} job {job.id}", f"it is no longer waiting ({res.error})", client_id
            )
        else:
            sh.notify(f"{kind.capitalize()} failed", res.error, client_id)
        sh.next_poll = 0.0
