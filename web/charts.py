"""Live MPC charts: bounded buffers of telemetry, one per (cell, job), and the uPlot data
tuples drawn from one of them.

Pure numpy, no viser: the dashboard assigns ``chart.data = buffer.chart(name)`` each refresh.
Every cell's control worker publishes on ``pushpick/<cell>/control/telemetry``; the store keeps
each cell's jobs apart so the charts show the selected cell's job and never a mix.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from server import protocol as P

# Contact mode as a number for the step chart: sticking in the middle, sliding left/right above
# and below (the order of the seed's mode family ST, SL, SR).
MODE_LEVEL: dict[str, float] = {"SR": -1.0, "ST": 0.0, "SL": 1.0}
FAMILIES = ("ST", "SL", "SR")


@dataclass(frozen=True)
class ChartSpec:
    """One chart: title and the labels of its y series (x is always time in s)."""

    title: str
    labels: tuple[str, ...]


CHARTS: dict[str, ChartSpec] = {
    "x": ChartSpec("x (m)", ("x", "x ref")),
    "y": ChartSpec("y (m)", ("y", "y ref")),
    "theta": ChartSpec("θ (rad)", ("θ", "θ ref")),
    "py": ChartSpec("p_y (m)", ("p_y", "p_y ref")),
    "u": ChartSpec("u (m/s)", ("u_n", "u_t")),
    "mode": ChartSpec("mode (SR=-1, ST=0, SL=1)", ("mode",)),
    "costs": ChartSpec("family costs", tuple(f"J {f}" for f in FAMILIES)),
    "solve": ChartSpec("solve time (ms)", ("solve",)),
}


def step_series(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A piecewise-constant series as points uPlot draws as steps: each value holds until the
    next sample (uPlot's own stepped paths need a JS callback, which viser cannot send)."""
    if len(t) < 2:
        return t.astype(float), v.astype(float)
    tt = np.repeat(t, 2)[1:]
    vv = np.repeat(v, 2)[:-1]
    return tt.astype(float), vv.astype(float)


class TelemetryBuffer:
    """The last ``maxlen`` telemetry messages of one job, in arrival order."""

    def __init__(self, maxlen: int = 600) -> None:
        self._msgs: deque[P.TelemetryMsg] = deque(maxlen=maxlen)
        self.job_id: str | None = None

    def __len__(self) -> int:
        return len(self._msgs)

    def clear(self, job_id: str | None = None) -> None:
        self._msgs.clear()
        self.job_id = job_id

    def append(self, msg: P.TelemetryMsg) -> bool:
        """Add ``msg``; a message of another job starts a new buffer. Out-of-order or repeated
        sequence numbers are dropped (False)."""
        if msg.job_id != self.job_id:
            self.clear(msg.job_id)
        if self._msgs and msg.seq <= self._msgs[-1].seq:
            return False
        self._msgs.append(msg)
        return True

    @property
    def last(self) -> P.TelemetryMsg | None:
        return self._msgs[-1] if self._msgs else None

    def chart(self, name: str) -> tuple[np.ndarray, ...]:
        """uPlot data (t, y1, y2, …) of chart ``name`` (see ``CHARTS``); NaN marks a gap."""
        if name not in CHARTS:
            raise KeyError(f"no chart {name!r} (have {sorted(CHARTS)})")
        msgs = list(self._msgs)
        if len(msgs) < 2:
            # uPlot keeps the x range of its first data; a unit span with gaps draws nothing
            # yet keeps the chart's zoom logic sane until telemetry arrives.
            n = len(CHARTS[name].labels)
            return (np.array([0.0, 1.0]), *(np.full(2, np.nan) for _ in range(n)))
        t = np.array([m.t_s for m in msgs], dtype=float)
        if name in ("x", "y", "theta", "py"):
            i = ("x", "y", "theta", "py").index(name)
            return t, _col([m.x for m in msgs], i), _col([m.x_ref for m in msgs], i)
        if name == "u":
            return t, _col([m.u for m in msgs], 0), _col([m.u for m in msgs], 1)
        if name == "mode":
            return step_series(t, np.array([MODE_LEVEL[m.mode] for m in msgs], dtype=float))
        if name == "costs":
            return (
                t,
                *(np.array([_num(m.costs.get(f)) for m in msgs], dtype=float) for f in FAMILIES),
            )
        return t, np.array([m.solve_ms for m in msgs], dtype=float)


def _num(v: float | None) -> float:
    # An infeasible family has no cost: a gap in the chart, not a zero.
    return float("nan") if v is None else float(v)


def _col(rows: Sequence[Sequence[float | None]], i: int) -> np.ndarray:
    # A value the worker did not measure (null) or did not send is a gap.
    return np.array(
        [r[i] if len(r) > i and r[i] is not None else np.nan for r in rows], dtype=float
    )


class TelemetryStore:
    """Telemetry buffers keyed by (cell, job), the ``jobs`` most recently fed kept."""

    def __init__(self, maxlen: int = 600, jobs: int = 8) -> None:
        self._maxlen = maxlen
        self._jobs = jobs
        self._buffers: OrderedDict[tuple[str, str], TelemetryBuffer] = OrderedDict()

    def add(self, cell: str, msg: P.TelemetryMsg) -> bool:
        """File ``msg`` under its cell and job; False for an out-of-order or repeated one."""
        k = (cell, msg.job_id)
        buf = self._buffers.get(k)
        if buf is None:
            buf = self._buffers[k] = TelemetryBuffer(self._maxlen)
            while len(self._buffers) > self._jobs:
                self._buffers.popitem(last=False)
        self._buffers.move_to_end(k)
        return buf.append(msg)

    def get(self, cell: str, job_id: str | None) -> TelemetryBuffer | None:
        """The buffer of ``job_id`` in ``cell`` (None: nothing received for it)."""
        return None if job_id is None else self._buffers.get((cell, job_id))
