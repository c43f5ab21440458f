"""Fixtures that several test files use: ``browser`` (headless Chromium, the console's browser
tests) and ``trap`` (the trap scene of the console tests as a file). The helpers the tests
import are in ``tests/helpers/``; the scenes several tests read are in ``tests/data/``."""

import os
from pathlib import Path

import pytest
from helpers import scene
from hypothesis import settings

os.environ.setdefault("MPLBACKEND", "Agg")

# CI runs the property tests on a fixed example sequence (no flaky red builds); locally they
# explore new examples every run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium (Debian's ``chromium``: Playwright cannot download one here), one per
    test module. The browser tests skip where either is missing (``.ci/run`` installs it)."""
    import shutil

    sync_api = pytest.importorskip("playwright.sync_api")
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("needs Debian's chromium (.ci/run installs it)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


@pytest.fixture
def trap(tmp_path: Path) -> Path:
    """``tests/data/trap.toml`` (one robot in distress within a second) copied to the test's
    folder as ``trap.toml``."""
    path = tmp_path / "trap.toml"
    path.write_text(scene("trap"), encoding="utf-8")
    return path
