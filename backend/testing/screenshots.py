"""Pixel checks of browser screenshots of the skeleton (the 3D view's pages, the web pages
that draw it): is something drawn, and are both sides of the body in it."""

from __future__ import annotations

import io

import numpy as np

__all__ = ["colour_counts"]


def colour_counts(png: bytes, top_rows: int = 0) -> dict:
    """Pixel statistics of a PNG screenshot below its first ``top_rows`` rows (overlays left out).

    Returns
    -------
    dict
        ``std``: spread of the grey levels (a blank page has about 0); ``left_blue`` and
        ``right_orange``: how many pixels have the colours of the skeleton's left (blue) and
        right (orange) sides; ``pixels``: how many pixels were looked at.
    """
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)[top_rows:]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return {
        "std": float(img.mean(axis=-1).std()),
        "left_blue": int(np.sum((b > r + 60) & (b > g + 25))),
        "right_orange": int(np.sum((r > b + 70) & (r > g + 25))),
        "pixels": int(r.size),
    }
