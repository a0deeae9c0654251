"""The page's HTML: sections, tables, and images embedded as base64 data URIs (nothing is fetched)."""
from __future__ import annotations

import base64
import html
import io
from dataclasses import dataclass, field
from pathlib import Path

STYLE = """
body { font-family: system-ui, sans-serif; margin: 0 auto; max-width: 1200px; padding: 0 1.5em 3em; color: #222; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 2px solid #3a6ea5; padding-top: 0.8em; }
table { border-collapse: collapse; margin: 0.6em 0; } td, th { border: 1px solid #ccc; padding: 0.2em 0.6em; }
th { background: #eef2f7; text-align: left; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; height: auto; display: block; margin: 0.6em 0; }
p.skipped { color: #777; font-style: italic; } .failed { color: #b00020; } .ok { color: #1b7f3b; }
ul.warnings li { color: #8a5a00; }
"""


@dataclass
class Section:
    """One titled part of the page: HTML `body`, or `skipped` (the reason it has none); `scripts` are
    JavaScript sources it needs in the page's head (each included once)."""
    title: str
    body: str = ""
    skipped: str | None = None
    scripts: tuple[str, ...] = field(default_factory=tuple)


def esc(value) -> str:
    return html.escape(str(value))


def figure_img(fig, alt: str, dpi: int = 100) -> str:
    """A matplotlib figure as an <img> with a PNG data URI."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return _img(buffer.getvalue(), alt)


def png_img(path: Path, alt: str) -> str:
    """A PNG file as an <img> with a data URI."""
    return _img(Path(path).read_bytes(), alt)


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{esc(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def table(header: list[str], rows: list[list]) -> str:
    """An HTML table; floats to 3 significant digits (whole numbers from 1000), right-aligned numbers."""
    def cell(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"<td>{esc(v)}</td>"
        text = f"{v:.0f}" if isinstance(v, float) and abs(v) >= 1000 else f"{v:.3g}" if isinstance(v, float) else v
        return f'<td class="num">{text}</td>'
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(cell(v) for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def render(title: str, sections: list[Section]) -> str:
    """The whole page: a heading, a table of contents and every section in order."""
    scripts = dict.fromkeys(s for section in sections for s in section.scripts)
    head = "".join(f"<script>{s}</script>" for s in scripts)
    toc = "".join(f'<li><a href="#s{k}">{esc(s.title)}</a></li>' for k, s in enumerate(sections))
    parts = []
    for k, s in enumerate(sections):
        content = f'<p class="skipped">{esc(s.skipped)}</p>' if s.skipped else s.body
        parts.append(f'<section id="s{k}"><h2>{esc(s.title)}</h2>{content}</section>')
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>'
            f"<style>{STYLE}</style>{head}</head><body><h1>{esc(title)}</h1><ul>{toc}</ul>"
            + "".join(parts) + "</body></html>\n")
