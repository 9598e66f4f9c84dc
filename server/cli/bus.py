"""CLI commands of this area (registered into the shared groups)."""

from __future__ import annotations

from server.cli._common import Groups


def register(groups: Groups) -> None:
    """Add this area's commands to `groups` (filled by the area's issue)."""
