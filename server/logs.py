"""Logs of every pushpick process on stderr: readable lines on a terminal, JSON lines otherwise.

Each record carries the process role (``worker``: orchestrator, cell, control, perception,
dashboard, launcher), the ``cell`` and, while a job runs, its ``job_id``. The job id travels in a
context variable so that code deep in a job thread logs it without passing it around;
``extra={"job_id": ...}`` on a single call wins over the context.

The format is ``auto`` by default: text when the stream is a terminal (a person reads it, next
to ``pushpick up``'s banner), one JSON object a line otherwise (a log collector reads it);
``--log-format json|text`` or ``[logging] format`` forces one.

    setup_logging("control", cell="cell0")
    with job_context("job-1"):
        log.info("push started")
        # text: 12:03:04.567 INFO    control@cell0 job-1 pushpick.x: push started
        # JSON: {"ts": ..., "level": "INFO", "worker": "control", "cell": "cell0", "job_id": ...}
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


LOG_FORMATS = ("auto", "text", "json")


class _Formatter(logging.Formatter):
    """The fields both formats show: process identity, current job, and the caller's extras."""

    def __init__(self, worker: str, cell: str | None) -> None:
        super().__init__()
        self.worker = worker
        self.cell = cell

    def fields(self, record: logging.LogRecord) -> tuple[dict[str, Any], dict[str, Any]]:
        """The standard fields of ``record`` and the extras a caller passed."""
        std: dict[str, Any] = {
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
            "worker": getattr(record, "worker", self.worker),
            "cell": getattr(record, "cell", None) or _CELL.get() or self.cell,
            "job_id": getattr(record, "job_id", None) or _JOB_ID.get(),
        }
        extra = {k: v for k, v in vars(record).items() if k not in _STANDARD and k not in std}
        return std, extra


class JsonFormatter(_Formatter):
    """Format a record as one JSON line with the process identity and the current job."""

    def format(self, record: logging.LogRecord) -> str:
        std, extra = self.fields(record)
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
        out = {"ts": f"{ts}.{int(record.msecs):03d}Z", **std}
        for k, v in extra.items():
            out.setdefault(k, v)
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


class TextFormatter(_Formatter):
    """Format a record as one short line: time, level, who, job, logger, message, extras."""

    def format(self, record: logging.LogRecord) -> str:
        std, extra = self.fields(record)
        ts = time.strftime("%H:%M:%S", time.localtime(record.created))
        who = std["worker"] + (f"@{std['cell']}" if std["cell"] else "")
        parts = [f"{ts}.{int(record.msecs):03d}", f"{std['level']:<7}", who]
        if std["job_id"]:
            parts.append(str(std["job_id"]))
        parts.append(f"{std['logger']}: {std['msg']}")
        parts += [f"{k}={v}" for k, v in extra.items()]
        line = " ".join(parts)
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


def resolve_format(fmt: str | None, stream: TextIO) -> str:
    """``text`` or ``json``: ``auto`` (or None) is text on a terminal, JSON otherwise."""
    if fmt in (None, "auto"):
        isatty = getattr(stream, "isatty", None)
        return "text" if isatty is not None and isatty() else "json"
    if fmt not in LOG_FORMATS:
        raise ValueError(f"log format must be one of {', '.join(LOG_FORMATS)}, got {fmt!r}")
    return fmt


def setup_logging(
    worker: str,
    cell: str | None = None,
    level: str = "INFO",
    stream: TextIO | None = None,
    fmt: str | None = "auto",
) -> None:
    """Route the root logger to one line per record on ``stream`` (stderr by default).

    ``fmt`` is ``auto`` (text on a terminal, JSON otherwise), ``text`` or ``json``. Call once at
    the start of a process (each spawned child calls it again: handlers do not survive
    ``spawn``). Replaces handlers set before, so calling twice does not double lines.
    """
    out = stream or sys.stderr
    formatter = TextFormatter if resolve_format(fmt, out) == "text" else JsonFormatter
    handler = logging.StreamHandler(out)
    handler.setFormatter(formatter(worker, cell))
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
    """Tag every log record emitted in this context (thread / task) with ``job_id``.

    In a process that serves several cells (the orchestrator), also with the job's ``cell``.
    """
    token = _JOB_ID.set(job_id)
    ctoken = _CELL.set(cell) if cell is not None else None
    try:
        yield
    finally:
        _JOB_ID.reset(token)
        if ctoken is not None:
            _CELL.reset(ctoken)
