"""Headless Chromium on the dashboard, for ``tawe bench estop`` and the browser tests: Debian's
``chromium`` through Playwright (Playwright cannot download its own browser here), with software
WebGL for the 3D view (there is no GPU), and the sign-in every page starts with."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from tawe_engine.errors import TaweError

__all__ = ["chromium_path", "launch", "sign_in"]

CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]


def chromium_path() -> str:
    path = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
    if path is None:
        raise TaweError("this needs Debian's chromium (make browser installs it)")
    return path


def launch(playwright: Any) -> Any:
    """A headless Chromium from a running ``sync_playwright()``."""
    return playwright.chromium.launch(executable_path=chromium_path(), headless=True, args=CHROMIUM_ARGS)


def sign_in(page: Any, base_url: str, token: str) -> None:
    """Sign in on the login page with ``token``; returns once the header names the caller."""
    from playwright.sync_api import expect

    page.goto(f"{base_url}/ui/")
    page.get_by_test_id("token").fill(token)
    page.get_by_test_id("login").click()
    expect(page.locator("#who")).to_contain_text("(")
