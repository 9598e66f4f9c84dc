"""The *Jobs and workers* panel: liveliness of the workers, the job list with recordings, the
recording download (through the dashboard, so the browser needs no API key), the activity log,
and the notification every browser gets when a job ends."""

from __future__ import annotations

from typing import Any

import viser

from server import protocol as P
from web.client import JobView
from web.state import Shared, set_text, set_value, short


def workers_from(body: Any) -> list[tuple[str, str, str]]:
    """(cell, role, id) of every live worker in a ``GET /workers`` body (list, map or keys)."""
    out: list[tuple[str, str, str]] = []

    def walk(v: Any) -> None:
        if isinstance(v, str):
            t = P.parse_alive_key(v)
            if t:
                out.append(t)
        elif isinstance(v, dict):
            if "cell" in v and "role" in v:
                if v.get("alive", True):
                    out.append(
                        (str(v["cell"]), str(v["role"]), str(v.get("id", v.get("ident", ""))))
                    )
            else:
                for x in v.values():
                    walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)

    walk(body)
    return sorted(set(out))


def workers_md(workers: list[tuple[str, str, str]], error: str) -> str:
    """The workers' presence, grouped by cell."""
    if error:
        return f"Workers: unknown ({error})"
    if not workers:
        return "Workers: **none alive**"
    by_cell: dict[str, list[str]] = {}
    for c, r, i in workers:
        by_cell.setdefault(c, []).append(f"{r}" + (f" `{i}`" if i else ""))
    return "**Workers (liveliness)**\n\n" + "\n\n".join(
        f"- {c}: {', '.join(v)}" for c, v in sorted(by_cell.items())
    )


class JobsPanel:
    """Workers, the job table, Download recording and the activity list."""

    def __init__(self, sh: Shared) -> None:
        self.sh = sh
        self._states: dict[str, str] = {}  # job -> state last seen (to notice a job ending)
        gui = sh.server.gui
        with gui.add_folder("Jobs and workers"):
            self.workers_md = gui.add_markdown("Workers: unknown")
            self.jobs_md = gui.add_markdown("No jobs yet.")
            self.job_dd = gui.add_dropdown("Job", options=("-",))
            self.download_btn = gui.add_button("Download recording", icon=viser.Icon.DOWNLOAD)
            self.download_btn.on_click(
                lambda ev: sh.enqueue("download", self.job_dd.value, ev.client_id)
            )
            self.activity_md = gui.add_markdown("")
        sh.on("download", self._download)
        sh.on_activity = self._render_activity

    def render_workers(self, workers: list[tuple[str, str, str]], error: str) -> None:
        set_text(self.workers_md, workers_md(workers, error))

    def render(self) -> None:
        """The job table and the job chooser (newest first)."""
        sh = self.sh
        listed = sh.jobs[: sh.cfg.max_jobs_listed]
        if not listed:
            set_text(self.jobs_md, "No jobs yet.")
        else:
            rows = [
                "| job | kind | target | state | reason | recording |",
                "|---|---|---|---|---|---|",
            ]
            for j in listed:
                # The REST link needs the X-API-Key header (scripts, curl); browsers use the
                # Download recording button, which fetches it through the dashboard.
                rec = f"[mcap]({sh.api.recording_url(j.id)})" if j.terminal else ""
                rows.append(
                    f"| `{j.id}` | {j.kind} | {j.target} | **{j.state}**"
                    f" | {short(j.reason)} | {rec} |"
                )
            set_text(self.jobs_md, "\n".join(rows))
        opts = tuple(j.id for j in listed) or ("-",)
        if tuple(self.job_dd.options) != opts:
            keep = self.job_dd.value
            self.job_dd.options = opts
            if keep in opts:
                set_value(self.job_dd, keep)

    def ended(self) -> list[JobView]:
        """The jobs that reached a terminal state since the last call, each notified once to
        every browser with its reason (call after ``render``: the table is never stale)."""
        out = []
        for j in self.sh.jobs:
            before = self._states.get(j.id)
            if before is not None and before != j.state and j.terminal:
                color = (
                    "green"
                    if j.state == "succeeded"
                    else ("yellow" if j.state in ("cancelled", "rejected") else "red")
                )
                self.sh.notify(
                    f"Job {j.id} {j.state}", j.reason or j.state, None, color=color, seconds=10
                )
                out.append(j)
            self._states[j.id] = j.state
        return out

    def _render_activity(self, activity: list[str]) -> None:
        set_text(self.activity_md, "**Activity**\n\n" + "\n\n".join(f"- {a}" for a in activity))

    def _download(self, job_id: Any, client_id: int | None) -> None:
        if not job_id or job_id == "-":
            self.sh.notify("No recording", "choose a job first", client_id)
            return
        res = self.sh.api.recording(str(job_id))
        if not res.ok or not res.data:
            self.sh.notify("Recording not available", res.error or "empty file", client_id)
            return
        c = self.sh.server.get_clients().get(client_id) if client_id is not None else None
        if c is not None:
            c.send_file_download(f"{job_id}.mcap", res.data)
