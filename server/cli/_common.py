"""Shared CLI plumbing: one-line errors (exit 2), JSON on stdout, progress on stderr."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, NoReturn, TypeVar

T = TypeVar("T")


class CliError(Exception):
    """Bad input detected by a command: printed as one line, exit code 2."""


SHARED_ENV = "PUSHPICK_SHARED"


def shared_dir() -> Path:
    """The project's shared folder (seeds, reference, data): ``$PUSHPICK_SHARED`` when set, else
    ``../shared`` beside the checkout, as ``DESIGN.md`` lays it out. It may not exist."""
    checkout = Path(__file__).resolve().parents[2]
    return Path(os.environ.get(SHARED_ENV) or checkout.parent / "shared")


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports bad arguments as one line on stderr and exits with 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``prog: error: message`` as one line (a newline in an argument is escaped)."""
        one = message.replace("\r", "\\r").replace("\n", "\\n")
        self.exit(2, f"{self.prog}: error: {one}\n")


class Groups:
    """Named subcommand groups (``sim``, ``bench`` …) that area modules add commands to."""

    def __init__(self, top: argparse._SubParsersAction) -> None:
        self._top = top
        self._subs: dict[str, argparse._SubParsersAction] = {}

    def group(self, name: str, help_text: str) -> argparse._SubParsersAction:
        if name not in self._subs:
            p = self._top.add_parser(name, help=_escape(help_text), description=help_text)
            self._subs[name] = p.add_subparsers(
                dest=f"{name}_command", metavar="WHAT", required=True
            )
        return self._subs[name]

    def command(
        self,
        group: str | None,
        name: str,
        help_text: str,
        handler: Callable[[argparse.Namespace], int | None],
    ) -> argparse.ArgumentParser:
        """Add ``pushpick [group] name``; ``handler(args)`` returns the exit code."""
        subs = self._top if group is None else self._subs[group]
        p = subs.add_parser(name, help=_escape(help_text), description=help_text)
        p.set_defaults(handler=handler)
        return p


def _escape(help_text: str) -> str:
    """argparse %-formats a choice's help (not its description): keep a literal '%' literal."""
    return help_text.replace("%", "%%")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None  # JSON has no NaN/inf
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return _jsonable(obj.tolist())
    return obj


def emit_json(obj: Any) -> None:
    """Print one JSON object on stdout (the only thing a ``--json`` command prints there)."""
    sys.stdout.write(json.dumps(_jsonable(obj), sort_keys=False) + "\n")
    sys.stdout.flush()


def write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable(obj), indent=2) + "\n")


def info(msg: str) -> None:
    """Human-readable progress goes to stderr, never stdout."""
    print(msg, file=sys.stderr, flush=True)


def progress(it: Iterable[T], desc: str, total: int | None = None) -> Iterator[T]:
    from tqdm import tqdm

    yield from tqdm(it, desc=desc, total=total, file=sys.stderr, leave=False, dynamic_ncols=True)


def check_camera_scale(scale: float) -> float:
    """``--camera-scale``: an image of ``scale`` × the 640 × 480 sensor, within [0.2, 1]."""
    if not 0.2 <= scale <= 1.0:
        raise CliError("--camera-scale must be in [0.2, 1]")
    return scale


def out_dir(path: str | Path) -> Path:
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot create output folder {p}: {exc.strerror}") from exc
    return p


def add_out_and_json(p: argparse.ArgumentParser, default_out: str, prints: str) -> None:
    """``--out DIR`` (default ``default_out``) and ``--json`` (print ``prints`` as one JSON
    object on stdout), the pair every experiment command takes."""
    p.add_argument(
        "--out", default=default_out, metavar="DIR", help=f"output folder (default {default_out})"
    )
    p.add_argument(
        "--json", action="store_true", help=f"print {prints} as one JSON object on stdout"
    )


def add_log_format(p: argparse.ArgumentParser, top: bool = False) -> None:
    """``--log-format`` on ``p``: on the top-level parser, and again on a command.

    A command's flag is SUPPRESSed when absent, so ``pushpick --log-format json up`` keeps the
    top-level value instead of the command resetting it to its default.
    """
    from server.logs import LOG_FORMATS

    p.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default=None if top else argparse.SUPPRESS,
        help="log lines on stderr: auto (text on a terminal, JSON otherwise), text or json "
        "(logging.format)",
    )
