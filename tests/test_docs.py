"""The README and docs stand alone and agree with the code they describe.

The README is the front page (at most 150 lines); the details live in docs/ (the site
``mkdocs.yml`` builds): the metric table in docs/metrics.md, the shipped checkpoints' commands
in docs/reproduction.md, the benchmark table in both the README and docs/benchmarks.md. The
Python snippets of every page run in tests/test_snippets.py.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from helpers import ROOT

from hmrcs_marl.metrics import METRICS

README = ROOT / "README.md"
DOCS = ROOT / "docs"
# where the package's folders install (setup.cfg's package_dir)
PACKAGE_DIRS = {"hmrcs_marl": "hmrcs_marl", "agents": "hmrcs_marl.agents",
                "envs": "hmrcs_marl.envs", "human_models": "hmrcs_marl.human_models",
                "eval": "hmrcs_marl.eval"}


def test_the_metric_table_lists_every_metric_with_its_unit():
    """docs/metrics.md (moved there from the README) has one row per metric, with its unit."""
    page = (DOCS / "metrics.md").read_text(encoding="utf-8")
    rows = dict(re.findall(r"^\| `(\w+)` \| ([^|]+?) \|", page, flags=re.M))
    for m in METRICS:
        assert m.name in rows, f"docs/metrics.md's metric table lacks {m.name}"
        assert rows[m.name] == (m.unit or "–"), f"docs/metrics.md: unit of {m.name}"


def test_no_file_cites_a_design_document_outside_the_repository():
    cited = []
    for path in ROOT.rglob("*"):
        if (path.suffix not in {".py", ".toml", ".md", ".cfg", ".yml"} or ".venv" in path.parts
                or "build" in path.parts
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
    """docs/reproduction.md (the README's former "Reproduction" section; docs/trainers.md for
    PPO, the TOML's own header) quotes, verbatim, the command that
    tests/agents/test_regenerate_checkpoints.py runs to regenerate each shipped checkpoint
    (hmrcs_marl.checkpoints.REGENERATE), and names the run file that is it."""
    from hmrcs_marl.checkpoints import PPO_PAPER_SIM, PPO_PAPER_SIM_CONFIG, REGENERATE

    reproduction = (DOCS / "reproduction.md").read_text(encoding="utf-8")
    pages = {"docs/reproduction.md": reproduction}
    for name, (command, made) in REGENERATE.items():
        assert command in _commands(reproduction), f"docs/reproduction.md lacks {name}'s command"
        assert made in reproduction, f"docs/reproduction.md does not say {name} is {made}"
        # no other command there trains into the same run folder
        folder = command.split("--out ", 1)[1].split()[0]
        others = [c for c in _commands(reproduction) if c.startswith("hmrcs train")
                  and "--out " in c and c.split("--out ", 1)[1].split()[0] == folder
                  and c != command]
        assert not others, others
    trainers = (DOCS / "trainers.md").read_text(encoding="utf-8")
    pages["docs/trainers.md"] = trainers
    assert REGENERATE[PPO_PAPER_SIM][0] in _commands(trainers)
    toml = (ROOT / "hmrcs_marl" / "checkpoints" / PPO_PAPER_SIM_CONFIG).read_text()
    header = " ".join(ln.lstrip("# ") for ln in toml.splitlines() if ln.startswith("#"))
    assert REGENERATE[PPO_PAPER_SIM][0] in " ".join(header.split())
    pages["README.md"] = README.read_text(encoding="utf-8")
    for page in sorted(DOCS.glob("*.md")):
        pages.setdefault(f"docs/{page.name}", page.read_text(encoding="utf-8"))
    for page, text in pages.items():  # and a shipped one's command given inline is the same
        for inline in re.findall(r"`(hmrcs train [^`]*)`", text.replace("\n", " ")):
            if "ppo_paper_sim.toml" in inline or "--stagger-starts" in inline:
                said = " ".join(inline.split())  # (the whole command, or its start)
                assert any(c.startswith(said) for c, _ in REGENERATE.values()), (page, said)


def test_the_readme_is_a_front_page():
    """At most 150 lines; install, the two commands, a quickstart, the env card, the folder
    map, the commands, the benchmarks, a BibTeX citation of the paper, the licence."""
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 150, len(text.splitlines())
    for heading in ("## Install", "## Quickstart", "## The environment", "## What is where",
                    "## Commands", "## Benchmarks", "## Citation", "## Licence"):
        assert f"\n{heading}" in text, heading
    assert "make test" in text and "make reproduce" in text
    bibtex = re.search(r"```bibtex\n(.*?)```", text, flags=re.S)
    assert bibtex and "10.1631/FITEE.2100280" in bibtex.group(1)
    assert "Huang, Jie and Mo, Zhibin and Zhang, Zhenyi and Chen, Yutao" in bibtex.group(1)
    licence = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert licence.startswith("MIT License") and "hmrcs-marl contributors" in licence
    assert re.search(r"^license = MIT$", (ROOT / "setup.cfg").read_text(), flags=re.M)


def test_the_readme_s_links_lead_to_files_of_the_repository():
    text = README.read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    local = [link for link in links if "://" not in link]
    assert local
    missing = [link for link in local if not (ROOT / link).exists()]
    assert not missing, missing


def test_the_readme_lists_every_hmrcs_command_with_its_docs_page():
    """One row per subcommand of ``hmrcs --help``, each linking a page of docs/ that exists
    and names the command."""
    out = subprocess.run([sys.executable, "-m", "hmrcs_marl.cli", "--help"],
                         capture_output=True, text=True, check=True).stdout
    commands = re.search(r"\{([\w,]+)\}", out).group(1).split(",")
    rows = dict(re.findall(r"^\| `hmrcs (\w+)` \|.*\]\((docs/[\w/]+\.md)\) \|$",
                           README.read_text(encoding="utf-8"), flags=re.M))
    assert sorted(rows) == sorted(commands), (sorted(rows), sorted(commands))
    for command, page in rows.items():
        assert f"hmrcs {command}" in (ROOT / page).read_text(encoding="utf-8"), (command, page)


def _table(text: str, header: str) -> list[str]:
    start = text.index(header)
    return text[start:text.index("\n\n", start)].splitlines()


def test_the_benchmark_table_is_one_and_the_same_in_the_readme_and_its_page():
    """The README's table holds the latest measurement of each benchmark, once (the history is
    CHANGELOG.md's), and equals docs/benchmarks.md's."""
    header = "| command | ours | peer (same run) | ratio | goal | commit |"
    readme = _table(README.read_text(encoding="utf-8"), header)
    assert readme == _table((DOCS / "benchmarks.md").read_text(encoding="utf-8"), header)
    names = [row.split("|")[1].strip() for row in readme[2:]]
    assert len(names) == len(set(names)) >= 10, names
    assert all(re.fullmatch(r"[0-9a-f]{7}", row.split("|")[6].strip()) for row in readme[2:])
    changelog = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    assert re.findall(r"^## \d{4}-\d{2}-\d{2}$", changelog, flags=re.M)
    for row in readme[2:]:
        assert row.split("|")[6].strip() in changelog, row


def test_the_benchmark_table_states_the_goals_the_benchmarks_print():
    """Each row's goals are the ``GOALS`` of its benchmark (the table the printouts read), and
    every goal is in the table."""
    from hmrcs_marl.eval.bench.common import GOALS

    header = "| command | ours | peer (same run) | ratio | goal | commit |"
    stated: dict[str, set[str]] = {}
    for row in _table(README.read_text(encoding="utf-8"), header)[2:]:
        bench = re.match(r"`bench (\w+)", row.split("|")[1].strip()).group(1)
        cells = row.split("|")[5].strip()
        if cells != "—":
            stated.setdefault(bench, set()).update(cells.split("; "))
    goals: dict[str, set[str]] = {}
    for goal in GOALS.values():
        goals.setdefault(goal.benchmark, set()).add(goal.cell)
    assert stated == goals


def _modules() -> set[str]:
    """Every module of the package, from its folders (not ``__main__``: ``python -m``)."""
    found = set()
    for folder, package in PACKAGE_DIRS.items():
        for path in (ROOT / folder).rglob("*.py"):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            if "__pycache__" in path.parts or parts[-1] == "__main__":
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found.add(".".join((package, *parts)))
    return found


def test_every_module_has_its_api_reference():
    """Each module appears in a ``::: module`` block of docs/api/*.md (mkdocstrings renders its
    docstrings there), and each block names a module that exists."""
    listed = set()
    for page in (DOCS / "api").glob("*.md"):
        listed |= set(re.findall(r"^::: ([\w.]+)$", page.read_text(encoding="utf-8"), flags=re.M))
    modules = _modules()
    assert not modules - listed, f"add to docs/api/: {sorted(modules - listed)}"
    assert not listed - modules, f"no such module: {sorted(listed - modules)}"


def test_the_site_s_nav_covers_every_page():
    config = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    nav = set(re.findall(r"^\s+- (?:[^:\n]+: )?([\w/]+\.md)$", config, flags=re.M))
    pages = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")}
    assert nav == pages, (sorted(pages - nav), sorted(nav - pages))
    assert "paths: [build/layers]" in config


def test_every_test_file_the_docs_cite_exists():
    """The README, docs/ and the tests themselves cite test files by path (tests/ mirrors the
    package's folders): each cited ``tests/….py`` is there."""
    pages = [README, *sorted(DOCS.rglob("*.md")), *sorted((ROOT / "tests").rglob("*.py"))]
    missing = []
    for page in pages:
        for cited in re.findall(r"\btests/[\w/]+\.py\b", page.read_text(encoding="utf-8")):
            if not (ROOT / cited).is_file():
                missing.append(f"{page.relative_to(ROOT)}: {cited}")
    assert not missing, "\n".join(missing)
