"""Every HTML report rendered in a real browser (Chromium through playwright).

Each report is made once for the module, by its command on its shortest settings
(``reproduce --quick``, ``tune`` with one population, ``montecarlo`` with a few
samples, ``learn`` with one iteration, ``analyze``; ``simulate --plot`` writes PNGs, no HTML), then
loaded in Chromium: no console error, every image decoded (``naturalWidth > 0``), no
text clipped (no element hiding overflow whose content is larger than its box), and
the page no wider than the window (a wide table scrolls inside its wrapper).

Chromium: Debian's ``/usr/bin/chromium`` (or ``PIEZODOB_CHROMIUM``).  Without it the
tests are skipped, except under CI (the ``CI`` environment variable set), where a
missing browser fails them: ``.ci/run`` installs it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from piezodob.cli import main
from tests._browser import launch_chromium

#: a laptop-sized window: the reports' 1100 px column and its tables must fit or scroll
VIEWPORT = {"width": 1024, "height": 768}
NARROW = {"width": 640, "height": 768}


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    yield from launch_chromium()


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each command's report.html, made once (as cheaply as the commands allow)."""
    root = tmp_path_factory.mktemp("reports")
    runs = {
        "reproduce": (["reproduce", "--quick", "--out", str(root / "rep")],
                      root / "rep" / "report.html"),
        "tune": (["tune", "sine", "--quick", "--controller", "adrc1-ff", "--budget", "20",
                  "--out", str(root / "tune")], root / "tune" / "report.html"),
        "montecarlo": (["montecarlo", "sine", "--quick", "--controller", "mdob-smc1",
                        "--n", "8", "--spread", "default", "--workers", "1",
                        "--out", str(root / "mc")], root / "mc" / "montecarlo.html"),
        "learn": (["learn", "triangle", "--quick", "--controller", "mdob-smc1",
                   "--iterations", "1", "--out", str(root / "learn")],
                  root / "learn" / "report.html"),
        "analyze": (["analyze", "sine", "--controller", "mdob-smc1", "--out",
                     str(root / "analyze")], root / "analyze" / "report.html"),
    }
    out = {}
    for name, (argv, path) in runs.items():
        assert main(argv) == 0, name
        assert path.is_file(), name
        out[name] = path
    return out


_CLIPPED_JS = """() => {
  const bad = [];
  const hides = v => v === 'hidden' || v === 'clip';
  for (const el of document.querySelectorAll('body *')) {
    const cs = getComputedStyle(el);
    if (!(hides(cs.overflowX) || hides(cs.overflowY) || cs.textOverflow === 'ellipsis'))
      continue;
    if (el.scrollWidth > el.clientWidth + 1 || el.scrollHeight > el.clientHeight + 1)
      bad.push(el.tagName + ': ' + (el.textContent || '').slice(0, 80));
  }
  // a table wider than its column must sit in a wrapper that scrolls
  for (const t of document.querySelectorAll('table')) {
    const p = t.parentElement;
    const scrolls = ['auto', 'scroll'].includes(getComputedStyle(p).overflowX);
    if (t.getBoundingClientRect().width > p.clientWidth + 1 && !scrolls)
      bad.push('TABLE cut: ' + (t.textContent || '').slice(0, 80));
  }
  const doc = document.documentElement;
  if (doc.scrollWidth > window.innerWidth + 1)
    bad.push('page wider than the window: ' + doc.scrollWidth + ' > ' + window.innerWidth);
  return bad;
}"""

_IMAGES_JS = """() => Array.from(document.images).map(
  i => [i.alt, i.complete && i.naturalWidth > 0])"""


@pytest.mark.parametrize("name", ["reproduce", "tune", "montecarlo", "learn", "analyze"])
def test_report_renders_cleanly(name: str, browser: Any, reports: dict[str, Path]) -> None:
    page = browser.new_page(viewport=VIEWPORT)
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(reports[name].as_uri(), wait_until="load")
        images = page.evaluate(_IMAGES_JS)
        clipped = page.evaluate(_CLIPPED_JS)
        page.set_viewport_size(NARROW)  # a half-screen window: tables scroll, text wraps
        clipped_narrow = page.evaluate(_CLIPPED_JS)
    finally:
        page.close()
    assert errors == []
    assert images, f"{name}: no figure"
    assert [alt for alt, ok in images if not ok] == []
    assert clipped == []
    assert clipped_narrow == []


def test_reproduce_report_says_what_holds(browser: Any, reports: dict[str, Path]) -> None:
    """The claims section is there, each claim with a verdict; best cells are marked."""
    page = browser.new_page(viewport=VIEWPORT)
    try:
        page.goto(reports["reproduce"].as_uri(), wait_until="load")
        verdicts = page.locator(".claim .verdict").all_inner_texts()
        best = page.locator("td.best").count()
    finally:
        page.close()
    assert len(verdicts) >= 8
    assert set(verdicts) <= {"holds in this run", "does NOT hold in this run",
                             "not measured in this run"}
    assert best > 0


def test_the_clipping_check_sees_clipped_text_and_a_cut_table(browser: Any) -> None:
    """The check itself: a box hiding its overflowing text and a table wider than its
    unscrolled parent are both found; the same table in the reports' wrapper is not."""
    wide = "<table><tr>" + "<td style='white-space:nowrap'>a long cell</td>" * 40 + "</tr></table>"
    page = browser.new_page(viewport=VIEWPORT)
    try:
        page.set_content("<div style='width:80px;overflow:hidden;white-space:nowrap'>"
                         "a text longer than its box</div><div style='overflow:hidden'>"
                         f"{wide}</div>")
        bad = page.evaluate(_CLIPPED_JS)
        page.set_content(f"<div style='overflow-x:auto'>{wide}</div>")
        ok = page.evaluate(_CLIPPED_JS)
    finally:
        page.close()
    assert any(b.startswith("DIV: a text longer") for b in bad)
    assert any(b.startswith("TABLE cut") for b in bad)
    assert ok == []
