"""The reproduction report: one HTML file and one markdown file from the same content.

``report.html`` is self-contained: every figure is embedded as a base64 PNG, so the one file
can be mailed or opened anywhere. ``report.md`` links its figures, written beside it into
``report_figures/NAME.png``. A :class:`Report` holds the content (sections of text, tables and
figures, in order); :func:`write_report` checks every output path before writing any
(:func:`~hmrcs_marl.fileio.check_output`: an existing file is replaced only with ``force``)
and writes each atomically.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

from hmrcs_marl.fileio import atomic_write, check_output

__all__ = ["Table", "ReportFigure", "Section", "Report", "write_report", "FIGURE_DIR"]

#: The folder, beside ``report.md``, that holds its figures.
FIGURE_DIR = "report_figures"


@dataclass(frozen=True)
class Table:
    """A table: a header row and rows of cell texts (the same length as the header)."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]

    def __post_init__(self) -> None:
        for n, row in enumerate(self.rows):
            if len(row) != len(self.header):
                raise ValueError(f"table row {n}: {len(row)} cells, expected "
                                 f"{len(self.header)} (one per column)")


@dataclass(frozen=True)
class ReportFigure:
    """A figure of the report: ``name`` is its file stem (``[a-z0-9_-]``), ``png`` its bytes."""

    name: str
    caption: str
    png: bytes

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name):
            raise ValueError(f"figure name {self.name!r}: expected letters, digits, _ and -")
        if not self.png.startswith(b"\x89PNG"):
            raise ValueError(f"figure {self.name}: expected PNG bytes")


@dataclass
class Section:
    """A heading, then paragraphs, bullet items, tables and figures, in that order."""

    title: str
    paragraphs: list[str] = field(default_factory=list)
    bullets: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[ReportFigure] = field(default_factory=list)


@dataclass
class Report:
    """The whole report: a title, an introduction and its sections."""

    title: str
    intro: list[str] = field(default_factory=list)
    sections: list[Section] = field(default_factory=list)

    def figures(self) -> list[ReportFigure]:
        """Every figure, in order."""
        return [f for s in self.sections for f in s.figures]

    def to_markdown(self) -> str:
        """The markdown text; figures are linked as ``report_figures/NAME.png``."""
        out = [f"# {self.title}", ""]
        out += [p + "\n" for p in self.intro]
        for s in self.sections:
            out += [f"## {s.title}", ""]
            out += [p + "\n" for p in s.paragraphs]
            if s.bullets:
                out += [f"- {b}" for b in s.bullets] + [""]
            for t in s.tables:
                out.append("| " + " | ".join(_md_cell(c) for c in t.header) + " |")
                out.append("|" + "---|" * len(t.header))
                out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in t.rows]
                out.append("")
            for f in s.figures:
                out += [f"![{f.caption}]({FIGURE_DIR}/{f.name}.png)", "", f"*{f.caption}*", ""]
        return "\n".join(out).rstrip() + "\n"

    def to_html(self) -> str:
        """One self-contained HTML page; figures embedded as base64 PNG ``<img>`` s."""
        e = html.escape
        out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
               f"<title>{e(self.title)}</title>", f"<style>{_CSS}</style></head><body>",
               f"<h1>{e(self.title)}</h1>"]
        out += [f"<p>{e(p)}</p>" for p in self.intro]
        for s in self.sections:
            out.append(f"<h2>{e(s.title)}</h2>")
            out += [f"<p>{e(p)}</p>" for p in s.paragraphs]
            if s.bullets:
                out.append("<ul>" + "".join(f"<li>{e(b)}</li>" for b in s.bullets) + "</ul>")
            for t in s.tables:
                out.append("<table><thead><tr>" + "".join(f"<th>{e(c)}</th>" for c in t.header)
                           + "</tr></thead><tbody>")
                out += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>"
                        for row in t.rows]
                out.append("</tbody></table>")
            for f in s.figures:
                data = base64.b64encode(f.png).decode("ascii")
                out.append(f'<figure id="{f.name}"><img alt="{e(f.caption)}" '
                           f'src="data:image/png;base64,{data}"><figcaption>{e(f.caption)}'
                           "</figcaption></figure>")
        out.append("</body></html>")
        return "\n".join(out) + "\n"


_CSS = ("body{font-family:sans-serif;max-width:1500px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:3px 8px;text-align:right}td:first-child,th:first-child{text-align:left}"
        "figure{margin:1.5em 0}img{max-width:100%}figcaption{font-style:italic}")


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def write_report(report: Report, out: str | Path, *, force: bool = False,
                 stem: str = "report") -> list[Path]:
    """Write ``OUT/STEM.html``, ``OUT/STEM.md`` and ``OUT/report_figures/NAME.png``; returns
    the paths written (HTML first, then markdown, then the figures).

    Raises:
        OutputError: a path must not be written (all are checked before the first write).
        ValueError: two figures with one name.
    """
    out = Path(out)
    names = [f.name for f in report.figures()]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"report: figure name(s) used twice: {', '.join(twice)}")
    (out / FIGURE_DIR).mkdir(parents=True, exist_ok=True)
    files = {out / f"{stem}.html": report.to_html(), out / f"{stem}.md": report.to_markdown()}
    files.update({out / FIGURE_DIR / f"{f.name}.png": f.png for f in report.figures()})
    for path in files:
        check_output(path, force=force, what="report")
    for path, data in files.items():
        atomic_write(path, data)
    return list(files)
