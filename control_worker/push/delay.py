"""Explicit delay compensation (seed 001 §3.3): a FIFO of the commands in flight + a predictor.

Timing convention (the one the plant in ``sim/pusher_plant.py`` implements): the command
computed at period k is executed during period k + d. So at period k, after measuring
x(k), the commands still to be executed before the new one are exactly the last d commands,
u(k−d) … u(k−1), oldest first. The predictor integrates those, with the nonlinear model
and as world-frame pusher velocities held over each period (as a robot executes them),
from the measured state to obtain x̂(k+d | k). The new command u(k) is then pushed and the
oldest one drops out: the buffer always holds d entries.

(The reference code integrated the command already executed and missed the newest one,
an off-by-one; see the reference note §4.2. ``tests/test_delay.py`` checks the arithmetic
against a delayed plant: with a perfect model the prediction is exact.)
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from control_worker.push.pusher_slider import PusherSlider

Array = NDArray[np.float64]


class DelayCompensator:
    """FIFO of the d world-frame pusher velocities in flight (each with whether it was a
    commanded slide, for the identifier), and the d-step predictor."""

    def __init__(
        self,
        model: PusherSlider,
        d: int,
        Ts: float,
        substeps: int = 5,
        initial: Iterable[Iterable[float]] | None = None,
    ):
        if d < 0:
            raise ValueError(f"delay must be >= 0 periods, got {d}")
        self.model, self.d, self.Ts, self.substeps = model, int(d), float(Ts), int(substeps)
        self.buffer: deque[tuple[Array, bool]] = deque(maxlen=max(self.d, 1))
        self.executing_slide = False  # whether the command push() returned last is a slide
        self.reset(initial)

    def reset(self, initial: Iterable[Iterable[float]] | None = None) -> None:
        """Fill the buffer with `initial` (oldest first) or with zeros (robot at rest)."""
        self.buffer.clear()
        self.executing_slide = False
        items = [np.asarray(v, dtype=float) for v in initial] if initial is not None else []
        if self.d and items and len(items) != self.d:
            raise ValueError(f"need {self.d} initial commands, got {len(items)}")
        for i in range(self.d):
            self.buffer.append((items[i] if items else np.zeros(2), False))

    @property
    def in_flight(self) -> list[Array]:
        """Commands still to be executed, oldest first (length d)."""
        return [v for v, _ in self.buffer] if self.d else []

    def predict(self, x_measured, model: PusherSlider | None = None) -> Array:
        """x̂(k+d | k): the measured world state pushed through the d commands in flight."""
        m = model if model is not None else self.model
        x = np.asarray(x_measured, dtype=float).copy()
        for v_WP in self.in_flight:
            x = m.integrate(x, v_WP, self.Ts, self.substeps, world=True)
        return x

    def push(self, v_WP, slide: bool = False) -> Array:
        """Record the command just sent (executed d periods from now) and whether it is a
        commanded slide.

        Returns the command that runs during the coming period: the oldest one, which
        leaves the buffer now (the new one itself when d = 0); ``executing_slide`` is its flag.
        """
        v = np.asarray(v_WP, dtype=float).copy()
        if not self.d:
            self.executing_slide = bool(slide)
            return v
        oldest, self.executing_slide = self.buffer[0]
        self.buffer.append((v, bool(slide)))  # maxlen drops the oldest
        return oldest.copy()


class MeasurementAge:
    """The commands that ran in past periods, to carry a stamped measurement to the present.

    ``record(v, slide)`` is called once per period with the command that runs during it (the
    delay line's output, ``DelayCompensator.push``) and whether it is a commanded slide.
    ``advance(x, age_s)`` integrates the model from the state measured ``age_s`` ago through
    the ``round(age_s / Ts)`` commands that ran since; ``ran(n)`` is the command (and its slide
    flag) that ran in the period ending n periods ago."""

    def __init__(self, model: PusherSlider, Ts: float, substeps: int = 5, keep: int = 40) -> None:
        self.model, self.Ts, self.substeps = model, float(Ts), int(substeps)
        self._ran: deque[tuple[Array, bool]] = deque(maxlen=keep)
        self.last_age_periods = 0

    def reset(self) -> None:
        """Forget every command (a new push, the robot at rest)."""
        self._ran.clear()
        self.last_age_periods = 0

    def periods(self, age_s: float) -> int:
        return max(0, int(round(age_s / self.Ts)))

    def advance(self, x: Array, age_s: float) -> Array:
        n = min(self.periods(age_s), len(self._ran))
        self.last_age_periods = n
        x = np.asarray(x, float).copy()
        for v, _ in list(self._ran)[len(self._ran) - n :]:
            x = self.model.integrate(x, v, self.Ts, self.substeps, world=True)
        return x

    def ran(self, n: int) -> tuple[Array, bool] | None:
        """The command and slide flag of the period ending n periods ago (None if not kept)."""
        return self._ran[-1 - n] if 0 <= n < len(self._ran) else None

    def record(self, v_WP: Array, slide: bool = False) -> None:
        self._ran.append((np.asarray(v_WP, float).copy(), bool(slide)))
