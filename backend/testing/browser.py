"""Real Chromium for the browser tests: the Debian package, driven by playwright (never
``playwright install``), with the flags that render viser's WebGL in software here
(``docs/viewer.md``; playwright adds ``--headless`` and a fresh profile folder)."""

from __future__ import annotations

import contextlib
import shutil

__all__ = ["CHROMIUM", "FLAGS", "chromium_browser"]

#: the browser's path, None where it is not installed (``apt-get install -y chromium``)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--no-sandbox", "--disable-gpu", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
]  # fmt: skip


@contextlib.contextmanager
def chromium_browser(extra_flags: tuple[str, ...] = ()):
    """A launched headless Chromium (a playwright ``Browser``), closed at the end."""
    from playwright.sync_api import sync_playwright

    if CHROMIUM is None:
        raise RuntimeError("chromium is not installed (apt-get install -y chromium)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[*FLAGS, *extra_flags], headless=True)
        try:
            yield browser
        finally:
            browser.close()
