"""Every Python snippet of README.md and docs/*.md runs.

Each ```python fence runs on its own, in a fresh interpreter, in an empty temporary folder (so
the files a snippet writes land there), within a time limit. A snippet that must not run here
(a training of hours, a cluster) is marked in its page by the line
``<!-- snippet: no-run, REASON -->`` just before the fence; the reason is required, and the
page's text is where a reader sees it.
"""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from helpers import ROOT

PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
FENCE = re.compile(r"^```python\n(.*?)^```", flags=re.M | re.S)
NO_RUN = re.compile(r"<!-- snippet: no-run(?:,\s*(?P<reason>[^>]*?))?\s*-->\s*\n\s*\Z")
TIMEOUT_S = 180


def snippets() -> list[tuple[str, str, str | None]]:
    """(where, code, the no-run marker's reason or None) of every Python fence of the pages;
    a marker without a reason gives the reason ``""``."""
    out = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for match in FENCE.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            marker = NO_RUN.search(text[:match.start()])
            reason = None if marker is None else (marker.group("reason") or "").strip()
            out.append((f"{page.relative_to(ROOT)}:{line}", match.group(1), reason))
    return out


SNIPPETS = snippets()


def test_the_pages_have_snippets_and_few_are_not_run():
    assert len(SNIPPETS) >= 10
    skipped = [where for where, _, reason in SNIPPETS if reason is not None]
    assert len(skipped) <= len(SNIPPETS) // 3, skipped


@pytest.mark.parametrize("where, code, reason", SNIPPETS, ids=[s[0] for s in SNIPPETS])
def test_the_snippet_runs(where, code, reason, tmp_path):
    if reason is not None:
        assert reason, f"{where}: a no-run snippet must say why (<!-- snippet: no-run, WHY -->)"
        pytest.skip(f"{where}: not run: {reason}")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, f"{where} failed:\n{proc.stderr[-3000:]}"
