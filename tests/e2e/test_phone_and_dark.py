"""The pages on a phone and in dark mode, in a real headless Chromium against a real
``imucap serve`` (no demo suit: one short take written beforehand).

- the joint-angles page is in the menu and fits a 390 px wide phone (no sideways scroll);
- with the system in dark mode (Chromium's ``prefers-color-scheme`` emulation) every page of the
  menu is dark, with readable text (contrast 4.5:1 or more); in light mode they stay light.

Needs the Debian ``chromium`` package and the Python ``playwright`` package; skipped otherwise."""

from __future__ import annotations

import re

import pytest

from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from backend.testing.browser import CHROMIUM, chromium_browser
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.server_harness import running_server

pytest.importorskip(
    "playwright.sync_api", reason="the playwright package is not installed (pip install playwright)"
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)"
)

PHONE = {"width": 390, "height": 844}
#: the pages whose own colours are checked (the 3D pages only frame viser's view)
PAGES = (
    "index.html",
    "wizard.html",
    "record.html",
    "sessions.html",
    "traces.html",
    "streams.html",
    "angles.html",
)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    sessions = tmp_path_factory.mktemp("phone") / "sessions"
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=3), segments=BODY_SEGMENTS)
    write_session(sessions, suit, seconds=4.0, name="a take with a rather long name for a phone")
    with running_server(sessions, demo=False, samples=False) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser():
    with chromium_browser() as b:
        yield b


def _rgb(css: str) -> tuple[float, ...]:
    return tuple(float(v) for v in re.findall(r"[\d.]+", css)[:3])


def _luminance(css: str) -> float:
    """WCAG relative luminance of a computed ``rgb(...)`` colour."""
    c = [v / 255 for v in _rgb(css)]
    c = [v / 12.92 if v <= 0.03928 else ((v + 0.055) / 1.055) ** 2.4 for v in c]
    return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]


def _contrast(a: str, b: str) -> float:
    hi, lo = sorted((_luminance(a), _luminance(b)), reverse=True)
    return (hi + 0.05) / (lo + 0.05)


COLOURS = """() => {
  const s = e => e && getComputedStyle(e);
  const card = document.querySelector('.card'), b = s(document.body);
  return { bg: b.backgroundColor, ink: b.color,
           card: card ? s(card).backgroundColor : null, cardInk: card ? s(card).color : null,
           muted: document.querySelector('.muted') ? s(document.querySelector('.muted')).color : null };
}"""


def test_the_joint_angles_page_is_in_the_menu_and_fits_a_phone(server, browser):
    ctx = browser.new_context(viewport=PHONE)
    page = ctx.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{server.base}/sessions.html")
    page.click("header.top nav a[href='angles.html']")
    page.wait_for_selector("body[data-loaded]", timeout=60000)
    assert page.url.endswith("angles.html") or "angles.html?" in page.url
    assert page.locator("header.top nav a.here").inner_text() == "Joint angles"
    width = page.evaluate("() => [document.documentElement.scrollWidth, window.innerWidth]")
    print(f"joint-angles page at 390 px: content {width[0]} px wide in a {width[1]} px window")
    assert width[0] <= width[1], f"scrolls sideways: {width[0]} px of content in {width[1]} px"
    assert not errors, errors
    ctx.close()


@pytest.mark.parametrize("scheme", ["dark", "light"])
def test_every_page_follows_the_systems_colour_scheme(server, browser, scheme):
    ctx = browser.new_context(viewport=PHONE)
    page = ctx.new_page()
    page.emulate_media(color_scheme=scheme)
    for name in PAGES:
        page.goto(f"{server.base}/{name}")
        page.wait_for_selector("header.top nav", timeout=20000)
        c = page.evaluate(COLOURS)
        bg = _luminance(c["bg"])
        print(f"{scheme} {name}: {c}")
        assert (bg < 0.05) if scheme == "dark" else (bg > 0.8), (name, c)
        assert _contrast(c["ink"], c["bg"]) >= 4.5, (name, c)
        if c["card"]:
            assert _contrast(c["cardInk"], c["card"]) >= 4.5, (name, c)
        if c["muted"] and c["card"]:
            assert _contrast(c["muted"], c["card"]) >= 4.5, (name, c)
    ctx.close()
