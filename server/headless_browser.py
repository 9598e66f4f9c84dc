"""The dashboard in a headless browser: Debian's ``chromium-headless-shell`` driven by Playwright,
and CPU burners to load the machine (the browser tests and ``pushpick bench estop-browser``).

Playwright's Python package (a dev dependency) drives the Chromium that
``scripts/install-system-deps.sh`` installs, through ``executable_path``: no browser download.
Without a GPU, WebGL runs in software (SwiftShader).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

SIZE = (1280, 800)


def chromium_binary() -> str | None:
    """The real binary of Debian's ``chromium-headless-shell`` (``/usr/bin``'s is a wrapper)."""
    try:
        files = subprocess.run(
            ["dpkg", "-L", "chromium-headless-shell"], capture_output=True, text=True, timeout=30
        ).stdout.split()
    except (OSError, subprocess.SubprocessError):
        files = []
    for f in files:
        if f.endswith("/chromium-headless-shell") and "/lib/" in f and os.access(f, os.X_OK):
            return f
    return shutil.which("chromium-headless-shell")


CHROMIUM = chromium_binary() or "/usr/lib/chromium/chromium-headless-shell"


class Chromium:
    """One headless Chromium page (empty profile, loopback only) driven by Playwright."""

    def __init__(self, profile: Path, log: Path) -> None:
        from playwright.sync_api import sync_playwright

        profile.mkdir(parents=True, exist_ok=True)
        self._log = log
        self._pw = sync_playwright().start()
        try:
            self.context = self._pw.chromium.launch_persistent_context(
                str(profile),
                executable_path=CHROMIUM,
                headless=True,
                viewport={"width": SIZE[0], "height": SIZE[1]},
                args=[
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-quic",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--use-angle=swiftshader",
                    "--enable-unsafe-swiftshader",
                ],
                timeout=120_000,  # a cold start on a loaded 2-core machine
            )
            self.context.set_default_timeout(120_000)  # software WebGL on a loaded machine
            self.page = self.context.pages[0] if self.context.pages else self.context.new_page()
            self.console: list[str] = []
            self.page.on("console", lambda m: self.console.append(m.text))
        except BaseException:
            self._pw.stop()
            raise

    def close(self) -> None:
        try:
            self._log.write_text("\n".join(self.console))
            self.context.close()
        finally:
            self._pw.stop()

    def goto(self, url: str) -> None:
        self.page.goto(url, wait_until="domcontentloaded")

    def text(self) -> str:
        return str(self.page.evaluate("document.body ? document.body.innerText : ''") or "")

    def _button(self, label: str) -> Any:
        return self.page.get_by_role("button", name=label, exact=True)

    def click_button(self, label: str) -> bool:
        """Click the enabled page button whose text is ``label`` (False if none)."""
        b = self._button(label)
        if b.count() == 0 or not b.first.is_enabled():
            return False
        b.first.click()
        return True

    def button_enabled(self, label: str) -> bool:
        b = self._button(label)
        return b.count() > 0 and b.first.is_enabled()

    def button_center(self, label: str) -> tuple[float, float]:
        box = self._button(label).first.bounding_box()
        assert box is not None, f"button {label!r} is not on screen"
        return box["x"] + box["width"] / 2.0, box["y"] + box["height"] / 2.0

    def dismiss_notifications(self) -> int:
        """Close every notification (the software-WebGL toast would hide part of the scene)."""
        return int(
            self.page.evaluate(
                "(() => { const b = [...document.querySelectorAll('[role=alert] button')];"
                " b.forEach(x => x.click()); return b.length; })()"
            )
            or 0
        )

    def screenshot(self, path: Path) -> np.ndarray:
        """A screenshot of the page, saved to ``path``, as RGB."""
        import cv2

        png = self.page.screenshot(path=str(path))
        img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None
        return img[:, :, ::-1]  # RGB


BURN = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    pass\n"


def burners(n: int, seconds: float) -> list[subprocess.Popen[bytes]]:
    """``n`` busy-loop processes that end by themselves after ``seconds``."""
    return [subprocess.Popen([sys.executable, "-c", BURN.format(s=seconds)]) for _ in range(n)]
