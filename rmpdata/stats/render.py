"""Render a completeness report as Markdown (images linked) and as one self-contained HTML page.

The report is a list of :class:`Section` values; both renderings show the same text, tables and plots.
The HTML page embeds every PNG as a base64 ``data:`` URI and carries its own CSS, so it can be mailed or
attached as one file and opens with no network access.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl


@dataclass(frozen=True)
class TableBlock:
    """A table shown in the report; ``name`` is its file stem under ``tables/`` (and its HTML id)."""

    name: str
    caption: str
    frame: pl.DataFrame
    total_rows: int | None = None  # rows of the full table when ``frame`` shows only the first ones


@dataclass(frozen=True)
class ImageBlock:
    """A PNG plot; ``path`` is relative to the report directory."""

    name: str
    caption: str
    path: Path


@dataclass(frozen=True)
class Section:
    """One section of a report: a heading, its paragraphs, then its tables and images in order."""

    title: str
    paragraphs: Sequence[str] = ()
    blocks: Sequence[TableBlock | ImageBlock] = field(default_factory=tuple)


def _is_share(column: str) -> bool:
    return column.endswith(("_share", "%")) or "fraction" in column or column in ("share", "never")


def format_value(column: str, value: Any) -> str:
    """A cell as text: shares and fractions in %, other floats to 3 decimals, null as an en dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        if _is_share(column) or column.startswith("observed_fraction"):
            return f"{100.0 * value:.1f}%"
        return f"{value:.3f}"
    if isinstance(value, int):
        return f"{value:,}" if abs(value) >= 10000 else str(value)
    return str(value)


def _rows(frame: pl.DataFrame) -> list[list[str]]:
    columns = frame.columns
    return [[format_value(c, v) for c, v in zip(columns, row)] for row in frame.iter_rows()]


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def render_markdown(title: str, sections: Sequence[Section]) -> str:
    """The report as Markdown: GitHub tables, images linked by relative path."""
    lines = [f"# {title}", ""]
    for section in sections:
        lines += [f"## {section.title}", ""]
        for paragraph in section.paragraphs:
            lines += [paragraph, ""]
        for block in section.blocks:
            if isinstance(block, ImageBlock):
                lines += [f"![{block.caption}]({block.path.as_posix()})", "", f"*{block.caption}*", ""]
                continue
            lines += [f"**{block.caption}** (`tables/{block.name}.csv`)", ""]
            if block.frame.height == 0:
                lines += ["(no rows)", ""]
                continue
            lines.append("| " + " | ".join(_md_escape(c) for c in block.frame.columns) + " |")
            lines.append("|" + "|".join("---" for _ in block.frame.columns) + "|")
            lines += ["| " + " | ".join(_md_escape(v) for v in row) + " |" for row in _rows(block.frame)]
            if block.total_rows is not None and block.total_rows > block.frame.height:
                lines.append("")
                lines.append(
                    f"(first {block.frame.height} of {block.total_rows:,} rows; the file has them all)"
                )
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2rem auto; max-width: 1500px;
       padding: 0 1rem; color: #222; line-height: 1.45; }
h1 { border-bottom: 2px solid #444; padding-bottom: .3rem; }
h2 { margin-top: 2.2rem; border-bottom: 1px solid #ccc; padding-bottom: .2rem; }
table.stats { border-collapse: collapse; margin: .6rem 0 1.4rem; font-size: .85rem; }
table.stats caption { caption-side: top; text-align: left; font-weight: 600; padding-bottom: .3rem; }
table.stats th, table.stats td { border: 1px solid #ccc; padding: .2rem .5rem; text-align: right; }
table.stats th { background: #f0f0f0; max-width: 7.5rem; overflow-wrap: anywhere; vertical-align: bottom; }
table.stats td.text { text-align: left; }
table.stats tr:nth-child(even) td { background: #fafafa; }
div.scroll { overflow-x: auto; }
figure { margin: 1rem 0 2rem; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: .85rem; color: #555; }
p.note { font-size: .85rem; color: #555; }
"""


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def render_html(title: str, sections: Sequence[Section], report_dir: Path) -> str:
    """The report as one HTML page with its CSS inline and every image embedded as a data URI.

    Args:
        title: the page's title and first heading.
        sections: the report's sections, in order.
        report_dir: the directory image paths are relative to (read to embed the PNG bytes).
    """
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    for section in sections:
        out.append(f"<section><h2>{html.escape(section.title)}</h2>")
        for paragraph in section.paragraphs:
            out.append(f"<p>{html.escape(paragraph)}</p>")
        for block in section.blocks:
            if isinstance(block, ImageBlock):
                out.append(
                    f'<figure><img id="plot-{html.escape(block.name)}" alt="{html.escape(block.caption)}" '
                    f'src="{_data_uri(report_dir / block.path)}">'
                    f"<figcaption>{html.escape(block.caption)}</figcaption></figure>"
                )
                continue
            out.append('<div class="scroll">')
            out.append(
                f'<table class="stats" id="table-{html.escape(block.name)}" data-rows="{block.frame.height}">'
            )
            out.append(
                f"<caption>{html.escape(block.caption)} "
                f'<span class="note">(tables/{html.escape(block.name)}.csv)</span></caption>'
            )
            # Headers break after underscores, so a wide table fits the page instead of scrolling.
            out.append(
                "<thead><tr>"
                + "".join(f"<th>{html.escape(c).replace('_', '_<wbr>')}</th>" for c in block.frame.columns)
            )
            out.append("</tr></thead><tbody>")
            text_columns = {c for c, t in block.frame.schema.items() if t in (pl.String, pl.Boolean)}
            for row in _rows(block.frame):
                cells = [
                    f'<td class="text">{html.escape(v)}</td>'
                    if c in text_columns
                    else f"<td>{html.escape(v)}</td>"
                    for c, v in zip(block.frame.columns, row)
                ]
                out.append("<tr>" + "".join(cells) + "</tr>")
            if block.frame.height == 0:
                out.append(f'<tr><td colspan="{max(1, block.frame.width)}">(no rows)</td></tr>')
            out.append("</tbody></table></div>")
            if block.total_rows is not None and block.total_rows > block.frame.height:
                out.append(
                    f'<p class="note">First {block.frame.height} of {block.total_rows:,} rows; '
                    f"tables/{html.escape(block.name)}.parquet has them all.</p>"
                )
        out.append("</section>")
    out += ["</body>", "</html>"]
    return "\n".join(out) + "\n"
