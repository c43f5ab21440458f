"""The README and docs stand alone and agree with the code they describe."""

from __future__ import annotations

import re
from pathlib import Path

from hmrcs_marl.metrics import METRICS

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_metric_table_lists_every_metric_with_its_unit():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    rows = dict(re.findall(r"^\| `(\w+)` \| ([^|]+?) \|", readme, flags=re.M))
    for m in METRICS:
        assert m.name in rows, f"README metric table lacks {m.name}"
        assert rows[m.name] == (m.unit or "–"), f"README: unit of {m.name}"


def test_no_file_cites_a_design_document_outside_the_repository():
    cited = []
    for path in ROOT.rglob("*"):
        if (path.suffix not in {".py", ".toml", ".md", ".cfg"} or ".venv" in path.parts
                or path.name == Path(__file__).name):
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        if re.search(r"\bDESIGN\.md\b|\.\./shared", text):
            cited.append(str(path.relative_to(ROOT)))
    assert not cited, f"cite docs/design.md (in the repository) instead: {cited}"
