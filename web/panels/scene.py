"""The scene panel: the 3D view of the selected cell and *Pick a target*.

It draws the orchestrator's latest scene estimate (``GET /scene``), asks perception for one
when there is none yet and again whenever a job of the cell ends (a picked fruit must not stay
on the table), lets the operator choose a fruit (click or dropdown), submit a pick, refresh the
estimate, and show one depth frame of the cell as a point cloud (over the bus). With a sim
cell, an optional overlay (off by default) outlines the simulator's true footprints from
``pushpick/<cell>/sim/truth`` beside the estimated ones: the dashboard may read the truth, a
worker never does.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from server import protocol as P
from web.client import JobView
from web.scene import SceneView, camera_for, depth_to_points, fov_from_K, table_extent
from web.state import Shared, client_of, operator, set_value

_DTYPES = {"uint8": np.uint8, "uint16": np.uint16, "float32": np.float32, "float64": np.float64}


def frame_array(payload: bytes, a: P.ArrayHeader) -> np.ndarray:
    """One array of a ``cell/frame`` payload (raw little-endian, placed by its header)."""
    dt = np.dtype(_DTYPES[a.dtype]).newbyteorder("<")
    n = int(np.prod(a.shape)) * dt.itemsize
    return np.frombuffer(payload[a.offset : a.offset + n], dtype=dt).reshape(a.shape)


class ScenePanel:
    """The 3D view and the *Pick a target* folder."""

    def __init__(self, sh: Shared) -> None:
        self.sh = sh
        server = sh.server
        gui = server.gui
        self.view = SceneView(
            server.scene, sh.cfg.style, on_object_click=lambda i, c: sh.enqueue("select", i, c)
        )
        self._asked: set[str] = set()  # cells whose first estimate was asked for
        self._framed = False
        with gui.add_folder("Pick a target"):
            self.cell_dd = gui.add_dropdown("Cell", options=tuple(sh.cfg.cells) or ("cell0",))
            self.cell_dd.on_update(lambda ev: sh.enqueue("cell", ev.target.value, client_of(ev)))
            self.target_dd = gui.add_dropdown(
                "Target fruit",
                options=("auto",),
                initial_value="auto",
                hint="or click a fruit in the 3D view",
            )
            self.target_dd.on_update(
                lambda ev: sh.enqueue("select", ev.target.value, client_of(ev))
            )
            self.approval_dd = gui.add_dropdown(
                "Approval", options=("operator", "auto"), initial_value="operator"
            )
            self.submit_btn = gui.add_button("Submit pick job", color="blue", icon=viser.Icon.SEND)
            self.submit_btn.on_click(lambda ev: sh.enqueue("submit", None, ev.client_id))
            self.refresh_btn = gui.add_button(
                "Refresh scene",
                icon=viser.Icon.REFRESH,
                hint="ask perception for a new estimate (idle cell only)",
            )
            self.refresh_btn.on_click(lambda ev: sh.enqueue("refresh", None, ev.client_id))
            self.depth_cb = gui.add_checkbox(
                "Depth point cloud",
                initial_value=False,
                hint="one RGB-D frame from the cell over the bus, back-projected",
            )
            self.depth_cb.on_update(lambda ev: sh.enqueue("depth", ev.target.value, client_of(ev)))
            self.truth_cb = gui.add_checkbox(
                "Simulator truth",
                initial_value=False,
                hint="sim cells only: the true footprints (sim/truth) beside the estimated ones",
            )
            self.truth_cb.on_update(lambda ev: sh.enqueue("truth", ev.target.value, client_of(ev)))
        self.truth_inbox: Any = None  # sim/truth of every cell, when the dashboard is on the bus
        self.truth: dict[str, P.SimTruthMsg] = {}  # the newest truth per cell
        self._truth_drawn: tuple[str, float] | None = None
        self.truth_on = False  # the overlay as the checkbox last set it
        sh.cell = str(self.cell_dd.value)
        sh.on("select", self._select)
        sh.on("submit", self._submit)
        sh.on("refresh", lambda _a, c: self.refresh(c))
        sh.on("depth", lambda on, c: self._depth(bool(on), c))
        sh.on("truth", lambda on, c: self._truth(bool(on), c))

    # -- the simulator's truth -------------------------------------------------------------------
    def subscribe_truth(self, bus: Any) -> None:
        """Every sim cell's truth into an inbox (the callback only enqueues)."""
        self.truth_inbox = bus.inbox()
        bus.subscribe(P.sim_truth_key("*"), self.truth_inbox, "truth")

    def drain_truth(self) -> None:
        """Keep the newest truth per cell; redraw the overlay when it is on and changed."""
        if self.truth_inbox is not None:
            for item in self.truth_inbox.drain():
                try:
                    msg = P.decode(P.SimTruthMsg, item.payload)
                except (ValueError, P.SchemaMismatch):
                    continue
                self.truth[msg.cell] = msg
        if not self.truth_on:
            return
        got = self.truth.get(self.sh.cell)
        drawn = (self.sh.cell, got.t_s if got is not None else -1.0)
        if got is not None and drawn != self._truth_drawn:
            self._truth_drawn = drawn
            self.view.show_truth(got)

    def _truth(self, on: bool, client_id: int | None) -> None:
        self.truth_on, self._truth_drawn = on, None
        if not on:
            self.view.show_truth(None)
            return
        if self.truth_inbox is None:
            self.sh.notify("No truth", "the dashboard is not on the bus", client_id)
        self.drain_truth()

    # -- polling ---------------------------------------------------------------------------------
    def set_cells(self, cells: list[str]) -> None:
        if tuple(cells) != tuple(self.cell_dd.options):
            self.cell_dd.options = tuple(cells)

    def poll(self) -> None:
        """Draw the selected cell's latest estimate; ask for the first one once per cell."""
        cell = self.sh.cell
        sc = self.sh.api.scene(cell)
        if sc.ok and sc.data is None and cell not in self._asked:
            # No estimate yet (404): ask perception once instead of waiting for a job.
            self._asked.add(cell)
            sc = self.sh.api.scene(cell, refresh=True)
        if sc.ok and sc.data is not None:
            self.apply(sc.data)

    def job_ended(self, job: JobView) -> None:
        """A job changed the table: draw a fresh estimate of its cell if it is on screen."""
        if job.cell in ("", self.sh.cell):
            self.refresh(None, quiet=True)

    def refresh(self, client_id: int | None, quiet: bool = False) -> None:
        """Ask perception for a new estimate of the selected cell (the cell must be idle)."""
        res = self.sh.api.scene(self.sh.cell, refresh=True)
        if not res.ok:
            if not quiet:
                self.sh.notify("Scene not refreshed", res.error, client_id)
        elif res.data is not None:
            self.apply(res.data)

    def apply(self, est: P.SceneEstimateMsg) -> None:
        """Draw ``est``; frame the first table seen; keep the fruit chooser in step."""
        if not self.view.show_scene(est):
            return
        if not self._framed and est.objects:
            # Frame the first table we see, for browsers already open and for new ones.
            self._framed = True
            pos, look = camera_for(*table_extent(est.objects, 0.08, 0.3))  # the objects only
            server = self.sh.server
            server.initial_camera.position = pos
            server.initial_camera.look_at = look
            for c in server.get_clients().values():
                c.camera.position = pos
                c.camera.look_at = look
        opts = ("auto", *self.view.fruit_ids())
        if tuple(self.target_dd.options) != opts:
            keep = self.target_dd.value
            self.target_dd.options = opts
            if keep in opts:
                set_value(self.target_dd, keep)
        if self.view.selected and self.view.selected not in opts:
            self.view.select(None)

    # -- actions -----------------------------------------------------------------------------------
    def _select(self, ident: Any, client_id: int | None) -> None:
        if ident != "auto" and ident not in self.view.fruit_ids():
            self.sh.notify("Not a fruit", f"{ident} cannot be picked", None)
            return
        self.view.select(None if ident == "auto" else str(ident))
        if self.target_dd.value != ident:
            set_value(self.target_dd, ident)  # fires on_update again (client None): a no-op

    def _submit(self, _arg: Any, client_id: int | None) -> None:
        target = str(self.target_dd.value)
        cell = self.sh.cell
        res = self.sh.api.submit_pick(cell, target, self.approval_dd.value, operator(client_id))
        self.sh.audit("submit pick", client_id, f"target {target} in {cell}", res)
        if res.ok:
            self.sh.notify(
                "Job submitted",
                f"pick {target}: job {res.data.id}",
                client_id,
                color="blue",
                seconds=4,
            )
            self.sh.next_poll = 0.0
        else:
            self.sh.notify("Submit failed", res.error, client_id)

    def _depth(self, on: bool, client_id: int | None) -> None:
        """Show (or hide) the depth point cloud of one frame of the selected cell."""
        if not on:
            self.view.show_points(None)
            return
        if self.sh.bus is None:
            self.sh.notify("No depth frame", "the dashboard is not on the bus", client_id)
            return
        try:
            payload, attachment = self.sh.bus.request_raw(
                P.key(self.sh.cell, "cell", P.CELL_FRAME), None, timeout_s=5.0
            )
            if attachment is None:
                raise ValueError("the frame reply has no header")
            header = P.decode(P.FrameHeader, attachment)
            arrays = {a.encoding: a for a in header.arrays}
            if "depth_m_f32" not in arrays:
                raise ValueError(f"the frame has no depth (encodings {sorted(arrays)})")
            depth = frame_array(payload, arrays["depth_m_f32"])
            rgb = frame_array(payload, arrays["rgb8"]) if "rgb8" in arrays else None
            K = np.asarray(header.K, float)
            pts, cols = depth_to_points(depth, K, header.X_WC, stride=4, rgb=rgb)
        except Exception as exc:  # a malformed or missing frame is shown, never raised
            self.sh.notify("No depth frame", f"{type(exc).__name__}: {exc}", client_id)
            set_value(self.depth_cb, False)
            return
        self.view.set_intrinsics(*fov_from_K(K, depth.shape[1], depth.shape[0]))
        self.view.show_points(pts, cols)
