"""Screenshots of the pages: to the test's folder always, and to ``docs/img`` (the images
``docs/pages.md`` shows) only with ``IMUCAP_UPDATE_DOC_IMAGES=1``, so a plain run never writes
into the repository."""

from __future__ import annotations

import os
from pathlib import Path

DOCS_IMG = Path(__file__).resolve().parents[2] / "docs" / "img"


def shot(pg, out: Path, name: str, *, full_page=True, locator=None) -> bytes:
    """A PNG of the page ``pg`` (the whole page, or its viewport with ``full_page=False``), or of
    ``locator`` alone, written as ``out / <name>.png`` (and ``docs/img/<name>.png``, above)."""
    png = (locator or pg).screenshot(**({"full_page": full_page} if locator is None else {}))
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / f"{name}.png").write_bytes(png)
    if os.environ.get("IMUCAP_UPDATE_DOC_IMAGES"):
        DOCS_IMG.mkdir(parents=True, exist_ok=True)
        (DOCS_IMG / f"{name}.png").write_bytes(png)
    return png
