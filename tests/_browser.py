"""Chromium for the browser tests (the live page, the HTML reports): one way to find and
launch it.

Debian's ``/usr/bin/chromium`` (or ``PIEZODOB_CHROMIUM``) through playwright's
``executable_path``.  Without it, or without playwright, a test is skipped, except under
CI (the ``CI`` environment variable set, as ``.ci/run`` sets it), where it fails: CI
installs the browser.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

#: Chromium's flags on this machine: no sandbox (root), no GPU, and none of the
#: background connections a closed network refuses
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def chromium_path() -> str | None:
    """The Chromium executable, or ``None``."""
    return os.environ.get("PIEZODOB_CHROMIUM") or shutil.which("chromium") \
        or ("/usr/bin/chromium" if Path("/usr/bin/chromium").is_file() else None)


def launch_chromium() -> Iterator[Any]:
    """A generator for a module fixture: yields a launched playwright ``Browser``."""
    exe = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:  # pragma: no cover - a dev dependency
        sync_playwright = None
    if exe is None or sync_playwright is None:
        why = "no chromium" if exe is None else "playwright is not installed"
        if os.environ.get("CI"):
            pytest.fail(f"browser tests need Chromium and playwright under CI: {why}")
        pytest.skip(why)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
