"""Structured logs: one JSON object a line on stderr, from every pushpick process.

Each record carries the process role (``worker``: orchestrator, cell, control, perception,
dashboard, launcher), the ``cell`` and, while a job runs, its ``job_id``. The job id travels in a
context variable so that code deep in a job thread logs it without passing it around;
``extra={"job_id": ...}`` on a single call wins over the context.

    setup_logging("control", cell="cell0")
    with job_context("job-1"):
        log.info("push started")
        # {"ts": ..., "level": "INFO", "worker": "control", "cell": "cell0", "job_id": "job-1", ...}
"""

from __future__ import annotations

import contextvars
import json
import logging
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TextIO

_JOB_ID: contextvars.ContextVar[str | None] = contextvars.ContextVar(
    "pushpick_job_id", default=None
)
_CELL: contextvars.ContextVar[str | None] = contextvars.ContextVar("pushpick_cell", default=None)

# Attributes every LogRecord has; anything else a caller passed through ``extra`` is logged too.
_STANDARD = set(vars(logging.LogRecord("x", 0, "x", 0, "x", None, None))) | {
    "message",
    "asctime",
    "color_message",
}


class JsonFormatter(logging.Formatter):
    """Format a record as one JSON line with the process identity and the current job."""

    def __init__(self, worker: str, cell: str | None) -> None:
        super().__init__()
        self.worker = worker
        self.cell = cell

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
            "worker": getattr(record, "worker", self.worker),
            "cell": getattr(record, "cell", None) or _CELL.get() or self.cell,
            "job_id": getattr(record, "job_id", None) or _JOB_ID.get(),
        }
        for k, v in vars(record).items():
            if k not in _STANDARD and k not in out:
                out[k] = v
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


def setup_logging(
    worker: str, cell: str | None = None, level: str = "INFO", stream: TextIO | None = None
) -> None:
    """Route the root logger to one JSON line per record on ``stream`` (stderr by default).

    Call once at the start of a process (each spawned child calls it again: handlers do not
    survive ``spawn``). Replaces handlers set before, so calling twice does not double lines.
    """
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonFormatter(worker, cell))
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(level.upper())
    # uvicorn installs its own handlers on its loggers; let them propagate to ours instead.
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        lg = logging.getLogger(name)
        lg.handlers = []
        lg.propagate = True
    # One line per HTTP request of our own clients (launcher readiness polls) is noise.
    logging.getLogger("httpx").setLevel(max(logging.WARNING, root.level))


@contextmanager
def job_context(job_id: str, cell: str | None = None) -> Iterator[None]:
    """Tag every log record emitted in this context (thread / task) with ``job_id`` and, in a
    process that serves several cells (the orchestrator), the job's ``cell``."""
    token = _JOB_ID.set(job_id)
    ctoken = _CELL.set(cell) if cell is not None else None
    try:
        yield
    finally:
        _JOB_ID.reset(token)
        if ctoken is not None:
            _CELL.reset(ctoken)
