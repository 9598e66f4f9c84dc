"""The meso-scale assembly panel: an ``assemble`` job's plan (peg, slot, probes, path, goal)
drawn 100× beside the table, with a step slider and *Play steps*."""

from __future__ import annotations

from typing import Any

import viser

from web.client import JobView
from web.scene import SceneView
from web.state import Shared, client_of, set_text, set_value

PLAY_PERIOD_S = 0.6  # one push per step of the playback


class MesoPanel:
    """Playback of the shown assembly plan."""

    def __init__(self, sh: Shared, view: SceneView) -> None:
        self.sh = sh
        self.view = view
        self.step = 0
        self.playing = False
        self._plan: dict[str, Any] | None = None
        self._key: Any = None
        gui = sh.server.gui
        self.folder = gui.add_folder("Meso-scale assembly", visible=False)
        with self.folder:
            self.md = gui.add_markdown("")
            self.slider = gui.add_slider("Step", min=0, max=1, step=1, initial_value=0)
            self.slider.on_update(
                lambda ev: sh.enqueue("meso_step", ev.target.value, client_of(ev))
            )
            self.play_btn = gui.add_button("Play steps", icon=viser.Icon.PLAYER_PLAY)
            self.play_btn.on_click(lambda ev: sh.enqueue("meso_play", None, ev.client_id))
        sh.on("meso_step", self._on_step)
        sh.on("meso_play", self._on_play)

    def render(self, job: JobView | None, plan: Any) -> None:
        """Show ``job``'s assembly plan from its start (hidden for any other job)."""
        key = (job.id, job.state, job.plan is not None) if job is not None else None
        if key == self._key:
            return
        self._key = key
        d = None
        if job is not None and job.kind == "assemble":
            inner = getattr(plan, "plan", None)
            d = inner if isinstance(inner, dict) else job.plan
        if d is None:
            self.folder.visible = False
            return
        self._plan = d
        self.folder.visible = True
        self.step = 0
        self._draw()

    def tick(self) -> None:
        """One playback step (the consumer loop calls it every ``PLAY_PERIOD_S`` while playing)."""
        if self.step >= self.slider.max:
            self.playing = False
            return
        self.step += 1
        set_value(self.slider, self.step)  # fires meso_step -> draw

    def _draw(self) -> None:
        if self._plan is None:
            return
        n = self.view.show_meso(self._plan, self.step)
        if self.slider.max != max(n, 1):
            self.slider.max = max(n, 1)
        steps = self._plan.get("steps") or []
        k = self.step
        what = (
            "start"
            if k == 0 or k > len(steps)
            else f"push {k}: {steps[k - 1].get('primitive', '')} ({steps[k - 1].get('phase', '')})"
        )
        set_text(
            self.md,
            f"{n} pushes, drawn ×{self.view.style.meso_scale:g} beside the table; showing {what}",
        )

    def _on_step(self, value: Any, _client: int | None) -> None:
        self.step = int(value)
        self._draw()

    def _on_play(self, _arg: Any, _client: int | None) -> None:
        self.playing = not self.playing
        if self.playing and self.step >= self.slider.max:
            self.step = 0
