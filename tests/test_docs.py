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


def _commands(text: str) -> list[str]:
    """The command lines of a page's fenced code blocks: continuation lines (``\\``) joined,
    ``#`` comments dropped, white space collapsed."""
    out = []
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.M | re.S):
        joined = re.sub(r"\\\n", " ", block)
        for line in joined.splitlines():
            line = re.sub(r"\s+#.*$", "", line)
            if line.strip():
                out.append(" ".join(line.split()))
    return out


def test_every_shipped_checkpoint_s_command_is_the_one_the_docs_give():
    """README.md (and docs/trainers.md for PPO, the TOML's own header) quote, verbatim, the
    command that tests/test_regenerate_checkpoints.py runs to regenerate each shipped
    checkpoint (hmrcs_marl.checkpoints.REGENERATE), and name the run file that is it."""
    from hmrcs_marl.checkpoints import PPO_PAPER_SIM, PPO_PAPER_SIM_CONFIG, REGENERATE

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    pages = {"README.md": readme}
    for name, (command, made) in REGENERATE.items():
        assert command in _commands(readme), f"README.md does not give {name}'s command"
        assert made in readme, f"README.md does not say {name} is {made}"
        # no other command there trains into the same run folder
        folder = command.split("--out ", 1)[1].split()[0]
        others = [c for c in _commands(readme) if c.startswith("hmrcs train")
                  and f"--out {folder}" in c and c != command]
        assert not others, others
    trainers = (ROOT / "docs" / "trainers.md").read_text(encoding="utf-8")
    pages["docs/trainers.md"] = trainers
    assert REGENERATE[PPO_PAPER_SIM][0] in _commands(trainers)
    toml = (ROOT / "hmrcs_marl" / "checkpoints" / PPO_PAPER_SIM_CONFIG).read_text()
    header = " ".join(ln.lstrip("# ") for ln in toml.splitlines() if ln.startswith("#"))
    assert REGENERATE[PPO_PAPER_SIM][0] in " ".join(header.split())
    for page, text in pages.items():  # and a shipped one's command given inline is the same
        for inline in re.findall(r"`(hmrcs train [^`]*)`", text.replace("\n", " ")):
            if "ppo_paper_sim.toml" in inline or "--stagger-starts" in inline:
                said = " ".join(inline.split())  # (the whole command, or its start)
                assert any(c.startswith(said) for c, _ in REGENERATE.values()), (page, said)
