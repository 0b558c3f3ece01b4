"""A comparison report assembled block by block, written as Markdown or self-contained HTML.

``Report`` keeps an ordered list of blocks (headings, paragraphs, tables, figures, code,
key-value lists) and renders them twice:

- :meth:`Report.write_markdown`: GitHub-flavoured Markdown; figures are linked by a path
  relative to the Markdown file, so the folder can be moved as a whole.
- :meth:`Report.write_html`: one HTML file with the PNGs embedded as base64 ``data:`` URIs
  and a small inline style sheet; it can be mailed or archived alone.

Both are written atomically (:mod:`casapeak.atomic`). All user text is escaped: control and
bidirectional characters (U+202E and the like, which would reorder what a reader sees) are spelled
out as ``\\uXXXX`` (:func:`casapeak.safe_names.visible_text`) in both; in HTML then with
:func:`html.escape`; in Markdown ``<`` and ``&`` (which could start raw HTML) are written as
entities, Markdown syntax characters (emphasis, code, links, block markers at a line start) get
a backslash, and ``|`` is escaped inside table cells. The HTML output is
also well-formed XML (void elements closed), which the tests use to check its structure.

Example
-------
>>> rep = Report("Peak filter design, x axis")
>>> rep.heading("Result", 2)
>>> rep.table(["solver", "alpha", "rho"], [["NLP", 941113.0, 0.0065], ["CCCP", 938000.0, 0.0064]])
>>> md = rep.to_markdown()
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from casapeak.atomic import atomic_write_text
from casapeak.safe_names import visible_text
from casapeak.exceptions import DataError, ResultsError
from casapeak.report.numbers import Formatted

__all__ = ["Report", "format_value", "PAPER_TABLE1", "PAPER_FIGURES"]

_CSS = """
.verdict { border: 2px solid; border-radius: 4px; padding: .6rem .9rem; margin: 1rem 0; font-weight: 600; }
.verdict.good { border-color: #009E73; background: #e8f6f1; color: #00573f; }
.verdict.bad { border-color: #C00000; background: #fdeaea; color: #8b0000; }
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; max-width: 62rem;
       margin: 2rem auto; padding: 0 1rem; color: #1d1d1f; line-height: 1.45; }
h1 { border-bottom: 2px solid #D55E00; padding-bottom: .3rem; }
h2 { border-bottom: 1px solid #ddd; padding-bottom: .2rem; margin-top: 2rem; }
table { border-collapse: collapse; margin: .8rem 0; font-size: .92rem; }
caption { caption-side: top; text-align: left; font-weight: 600; padding-bottom: .3rem; }
th, td { border: 1px solid #ccc; padding: .25rem .6rem; }
th { background: #f2f2f2; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; font-family: ui-monospace, Menlo, monospace;
         white-space: nowrap; }
tr:nth-child(even) td { background: #fafafa; }
table.kv th { background: #f7f7f7; font-weight: 600; }
figure { margin: 1.2rem 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figure a { display: inline-block; max-width: 100%; }
div.summary { border: 2px solid #0072B2; border-radius: 6px; padding: .2rem 1rem .6rem; margin: 1rem 0;
              background: #f4f9fd; }
div.summary table { width: 100%; }
div.summary th { width: 14rem; }
table { max-width: 100%; }
td, th { overflow-wrap: break-word; }
figcaption { font-size: .9rem; color: #444; margin-top: .3rem; }
pre { background: #f6f8fa; padding: .7rem; overflow-x: auto; font-size: .85rem; border-radius: 4px; }
"""

_MIME = ((b"\x89PNG\r\n\x1a\n", "image/png"), (b"\xff\xd8\xff", "image/jpeg"))


def format_value(value: Any, floatfmt: str = ".4g") -> str:
    """One table cell as text: floats with ``floatfmt``, ints exactly, None as an em dash.

    numpy scalars are treated as the Python numbers they hold; complex numbers are written as
    ``a+bj`` with both parts formatted; bools as ``yes``/``no``; anything else with ``str``.

    Parameters
    ----------
    value : object
        The cell's value.
    floatfmt : str
        Format spec of real numbers and of both parts of complex ones (e.g. ``'.4g'``).
    """
    if value is None:
        return "—"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if bool(value) else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return format(v, floatfmt)
    if isinstance(value, (complex, np.complexfloating)):
        c = complex(value)
        im = format(abs(c.imag), floatfmt)
        return f"{format(c.real, floatfmt)}{'-' if c.imag < 0 else '+'}{im}j"
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return format_value(value.item(), floatfmt)
    return str(value)


# Inline Markdown syntax that user text must not trigger: emphasis, code spans, links.
_MD_INLINE = re.compile(r"([\\`*_\[\]])")
# Block syntax at the start of a line: headings, quotes, lists, setext underlines, numbered lists.
_MD_LINE_START = re.compile(r"^(\s*)([#>+\-=])")
_MD_NUMBERED = re.compile(r"^(\s*\d+)([.)])(\s|$)")


def _md_inline(text: str) -> str:
    """User text for inline Markdown: no raw HTML (``<script>`` -> ``&lt;script&gt;``), no emphasis."""
    # '&' and '<' are all that raw HTML needs; '>' only matters at a line start (handled there)
    escaped = visible_text(text).replace("&", "&amp;").replace("<", "&lt;")
    return _MD_INLINE.sub(r"\\\1", escaped)


def _md_text(text: str) -> str:
    """User text for a Markdown block: inline escapes plus block markers at line starts."""
    lines = []
    for line in _md_inline(text).split("\n"):
        line = _MD_LINE_START.sub(r"\1\\\2", line)
        lines.append(_MD_NUMBERED.sub(r"\1\\\2\3", line))
    return "\n".join(lines)


def _md_cell(text: str) -> str:
    return _md_inline(text).replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


@dataclass
class _Block:
    kind: str
    data: dict = field(default_factory=dict)


class Report:
    """A report built block by block; render with :meth:`to_markdown` / :meth:`to_html`.

    Parameters
    ----------
    title : str
        Document title (the level-1 heading and the HTML ``<title>``).

    Tables and figures are numbered in the order they are added ("Table 1", "Figure 1").
    """

    def __init__(self, title: str):
        if not isinstance(title, str) or not title.strip():
            raise DataError(f"report title must be a non-empty string; got {title!r}")
        self.title = title
        self._blocks: list[_Block] = []
        self._n_tables = 0
        self._n_figures = 0

    # --- building -------------------------------------------------------------------------
    def heading(self, text: str, level: int = 2) -> Report:
        """A section heading.

        Parameters
        ----------
        text : str
            The heading, on one line.
        level : int
            1..6 (1 is the title's level).
        """
        if not isinstance(level, int) or isinstance(level, bool) or not 1 <= level <= 6:
            raise DataError(f"heading level must be an integer from 1 to 6; got {level!r}")
        self._blocks.append(_Block("heading", {"text": _one_line(text), "level": level}))
        return self

    def paragraph(self, text: str) -> Report:
        """A paragraph of plain text (no markup is interpreted; it is escaped).

        Parameters
        ----------
        text : str
            The paragraph.
        """
        self._blocks.append(_Block("paragraph", {"text": str(text)}))
        return self

    def table(self, headers: Sequence[Any], rows: Sequence[Sequence[Any]], caption: str | None = None,
              floatfmt: str = ".4g") -> Report:
        """A table, numbered in the order tables are added.

        Parameters
        ----------
        headers : sequence
            Column headers (written with ``str``).
        rows : sequence of sequences
            Every row has ``len(headers)`` cells; numbers are right-aligned.
        caption : str, optional
            Written after "Table N.".
        floatfmt : str
            Format spec of the numbers, such as ``'.4g'`` or ``'.3e'`` (checked here, so a bad
            spec fails when the table is added rather than when the report is written).
        """
        headers = [str(h) for h in headers]
        if not headers:
            raise DataError("table needs at least one header")
        try:
            format(1.5, floatfmt)
        except (ValueError, TypeError) as err:
            raise DataError(f"floatfmt must be a float format spec like '.4g'; got {floatfmt!r}") from err
        if isinstance(rows, (str, bytes)) or not isinstance(rows, (Sequence, np.ndarray)):
            raise DataError(f"table rows must be a sequence of rows; got {type(rows).__name__}")
        bad = [i for i, r in enumerate(rows) if isinstance(r, (str, bytes)) or len(r) != len(headers)]
        if bad:
            raise DataError(f"table rows {bad} do not have {len(headers)} cells (headers {headers}); "
                            f"got lengths {[len(rows[i]) for i in bad]}")
        cells = [[format_value(v, floatfmt) for v in r] for r in rows]
        numeric = [[(isinstance(v, (int, float, complex, np.number)) and not isinstance(v, (bool, np.bool_)))
                    or isinstance(v, Formatted) for v in r] for r in rows]
        self._n_tables += 1
        self._blocks.append(_Block("table", {"headers": headers, "cells": cells, "numeric": numeric,
                                             "caption": None if caption is None else _one_line(caption),
                                             "number": self._n_tables}))
        return self

    def figure(self, path: str | os.PathLike, caption: str, width_in: float | None = None,
               min_text_pt: float | None = None) -> Report:
        """A figure file (PNG or JPEG) with a caption; the file must exist now and when written.

        Parameters
        ----------
        path : str or PathLike
            The image file.
        caption : str
            Written after "Figure N.".
        width_in : float, optional
            The figure's drawn width, inches: the HTML shows it at 96 px per inch (its drawn
            size, so its text has its point size), never wider than the column, and links it to
            the full-resolution file.
        min_text_pt : float, optional
            Its smallest text, pt, kept as a ``data-`` attribute so that a browser test can check
            the text size as rendered.
        """
        p = Path(path)
        if not p.is_file():
            raise ResultsError(f"figure file {str(p)!r} does not exist; expected a PNG written before adding it")
        self._n_figures += 1
        self._blocks.append(_Block("figure", {"path": p.resolve(), "caption": _one_line(caption),
                                              "number": self._n_figures, "width_in": width_in,
                                              "min_text_pt": min_text_pt}))
        return self

    def summary(self, items: Sequence[tuple[str, str]], caption: str | None = None) -> Report:
        """A framed box of name-value lines (the report's summary at a glance).

        Parameters
        ----------
        items : sequence of (str, str)
            Name and value of each line, as text.
        caption : str, optional
            The box's heading.
        """
        rows = [(_one_line(k), _one_line(v)) for k, v in items]
        self._blocks.append(_Block("summary", {"items": rows, "caption": None if caption is None else _one_line(caption)}))
        return self

    def verdict(self, text: str, good: bool) -> Report:
        """A verdict box: green when ``good``, red otherwise (plain text, escaped).

        Parameters
        ----------
        text : str
            The verdict, with its numbers.
        good : bool
            Whether it is a success.
        """
        self._blocks.append(_Block("verdict", {"text": str(text), "good": bool(good)}))
        return self

    def code(self, text: str, language: str = "") -> Report:
        """A preformatted block (configuration, command line, log).

        Parameters
        ----------
        text : str
            The block's text, kept as it is.
        language : str
            A plain word naming its language for highlighting (``'toml'``), or ''.
        """
        if not re.fullmatch(r"[A-Za-z0-9_+-]*", language):
            raise DataError(f"code language must be a plain word like 'toml'; got {language!r}")
        self._blocks.append(_Block("code", {"text": str(text), "language": language}))
        return self

    def key_values(self, mapping: Mapping[str, Any], caption: str | None = None, floatfmt: str = ".6g") -> Report:
        """A two-column list of names and values (provenance, settings).

        Parameters
        ----------
        mapping : mapping
            Names and values; nested mappings and sequences are written as compact JSON.
        caption : str, optional
            The table's caption.
        floatfmt : str
            Format spec of the numbers (see :func:`format_value`).
        """
        if not isinstance(mapping, Mapping):
            raise DataError(f"key_values expects a mapping; got {type(mapping).__name__}")
        try:
            format(1.5, floatfmt)
        except (ValueError, TypeError) as err:
            raise DataError(f"floatfmt must be a float format spec like '.6g'; got {floatfmt!r}") from err
        items = []
        for k, v in mapping.items():
            if isinstance(v, (Mapping, list, tuple)) or (isinstance(v, np.ndarray) and v.ndim > 0):
                text = json.dumps(v, default=_json_default, ensure_ascii=False)
            else:
                text = format_value(v, floatfmt)
            items.append((str(k), text))
        self._blocks.append(_Block("kv", {"items": items, "caption": None if caption is None else _one_line(caption)}))
        return self

    # --- Markdown -------------------------------------------------------------------------
    def to_markdown(self, base_dir: str | os.PathLike | None = None) -> str:
        """The report as Markdown.

        Parameters
        ----------
        base_dir : str or PathLike, optional
            The folder figure links are relative to (default: the working directory).
        """
        base = Path(base_dir).resolve() if base_dir is not None else Path.cwd().resolve()
        out = [f"# {_md_inline(_one_line(self.title))}", ""]
        for b in self._blocks:
            d = b.data
            if b.kind == "heading":
                out += [f"{'#' * d['level']} {_md_inline(d['text'])}", ""]
            elif b.kind == "paragraph":
                out += [_md_text(d["text"]), ""]
            elif b.kind == "table":
                if d["caption"] is not None:
                    out += [f"**Table {d['number']}.** {_md_inline(d['caption'])}", ""]
                out.append("| " + " | ".join(_md_cell(h) for h in d["headers"]) + " |")
                align = ["---:" if any(r[j] for r in d["numeric"]) else "---" for j in range(len(d["headers"]))]
                out.append("| " + " | ".join(align) + " |")
                for row in d["cells"]:
                    out.append("| " + " | ".join(_md_cell(c) for c in row) + " |")
                out.append("")
            elif b.kind == "figure":
                rel = quote(os.path.relpath(d["path"], base).replace(os.sep, "/"), safe="/._-~")
                out += [f"![Figure {d['number']}]({rel})", "",
                        f"*Figure {d['number']}.* {_md_inline(d['caption'])}", ""]
            elif b.kind == "verdict":
                out += [f"> **{'' if d['good'] else 'WARNING: '}{_md_inline(_one_line(d['text']))}**", ""]
            elif b.kind == "code":
                text = d["text"]
                longest = max((len(m) for m in re.findall(r"`+", text)), default=0)
                fence = "`" * max(3, longest + 1)
                out += [fence + d["language"], text.rstrip("\n"), fence, ""]
            elif b.kind in ("kv", "summary"):
                if d["caption"] is not None:
                    out += [f"**{_md_inline(d['caption'])}**", ""]
                out += ["| name | value |", "| --- | --- |"]
                out += [f"| {_md_cell(k)} | {_md_cell(v)} |" for k, v in d["items"]]
                out.append("")
        return "\n".join(out).rstrip("\n") + "\n"

    def write_markdown(self, path: str | os.PathLike) -> Path:
        """Write the Markdown report atomically; figure links are relative to its folder.

        Parameters
        ----------
        path : str or PathLike
            The ``.md`` file.
        """
        p = Path(path)
        self._check_figures()
        return atomic_write_text(p, self.to_markdown(base_dir=p.parent))

    # --- HTML -----------------------------------------------------------------------------
    def to_html(self, base_dir: str | os.PathLike | None = None) -> str:
        """The report as one self-contained HTML document (figures embedded as base64).

        Parameters
        ----------
        base_dir : str or PathLike, optional
            The folder the HTML is written to: each figure also links to its PNG by a path
            relative to it, to open it at full resolution beside the report (None: no links).
        """
        def e(text) -> str:  # every control and bidi character spelled out, then HTML-escaped
            return html.escape(visible_text(text))

        base = Path(base_dir).resolve() if base_dir is not None else None
        out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8" />',
               '<meta name="viewport" content="width=device-width, initial-scale=1" />',
               f"<title>{e(_one_line(self.title))}</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
               f"<h1>{e(_one_line(self.title))}</h1>"]
        for b in self._blocks:
            d = b.data
            if b.kind == "heading":
                out.append(f"<h{d['level']}>{e(d['text'])}</h{d['level']}>")
            elif b.kind == "paragraph":
                out.append(f"<p>{e(d['text'])}</p>")
            elif b.kind == "table":
                out.append("<table>")
                if d["caption"] is not None:
                    out.append(f"<caption>Table {d['number']}. {e(d['caption'])}</caption>")
                out.append("<thead><tr>" + "".join(f"<th>{e(h)}</th>" for h in d["headers"]) + "</tr></thead>")
                out.append("<tbody>")
                for row, num in zip(d["cells"], d["numeric"]):
                    tds = "".join(f'<td class="num">{e(c)}</td>' if isnum else f"<td>{e(c)}</td>"
                                  for c, isnum in zip(row, num))
                    out.append(f"<tr>{tds}</tr>")
                out.append("</tbody></table>")
            elif b.kind == "figure":
                data = _read_image(d["path"])
                mime = _mime(data, d["path"])
                src = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
                attrs = ""
                if d.get("width_in"):
                    attrs += f' width="{round(96 * d["width_in"])}" data-width-in="{d["width_in"]:.4g}"'
                if d.get("min_text_pt"):
                    attrs += f' data-min-text-pt="{d["min_text_pt"]:.4g}"'
                img = f'<img src="{src}" alt="Figure {d["number"]}"{attrs} />'
                if base is not None:
                    rel = quote(os.path.relpath(d["path"], base).replace(os.sep, "/"), safe="/._-~")
                    img = f'<a href="{rel}" title="open the full-resolution figure">{img}</a>'
                out.append(f"<figure>{img}<figcaption>Figure {d['number']}. {e(d['caption'])}</figcaption></figure>")
            elif b.kind == "verdict":
                out.append(f'<div class="verdict {"good" if d["good"] else "bad"}">{e(d["text"])}</div>')
            elif b.kind == "code":
                cls = f' class="language-{d["language"]}"' if d["language"] else ""
                out.append(f"<pre><code{cls}>{e(d['text'])}</code></pre>")
            elif b.kind in ("summary", "kv"):
                out += _key_value_html(d["caption"], d["items"], e, summary=b.kind == "summary")
        out += ["</body>", "</html>"]
        return "\n".join(out) + "\n"

    def write_html(self, path: str | os.PathLike) -> Path:
        """Write the self-contained HTML report atomically.

        Parameters
        ----------
        path : str or PathLike
            The ``.html`` file; figure links are relative to its folder.
        """
        self._check_figures()
        return atomic_write_text(path, self.to_html(base_dir=Path(path).parent))

    # --- helpers --------------------------------------------------------------------------
    def _check_figures(self) -> None:
        missing = [str(b.data["path"]) for b in self._blocks if b.kind == "figure" and not b.data["path"].is_file()]
        if missing:
            raise ResultsError(f"figure files disappeared before the report was written: {missing}")


def _key_value_html(caption: str | None, items: Sequence[tuple[str, str]], escape, summary: bool) -> list[str]:
    """HTML lines of a key/value table: a summary box (caption as its heading) or a plain table.

    Parameters
    ----------
    caption : str or None
        Heading of a summary, caption of a plain table; None for none.
    items : sequence of (str, str)
        The rows, key then value, already formatted.
    escape : callable
        HTML escaping of text.
    summary : bool
        True: the report's summary box (``<div class="summary">``).
    """
    rows = [f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in items]
    if summary:
        title = [] if caption is None else [f"<h2>{escape(caption)}</h2>"]
        return ['<div class="summary">', *title, '<table class="kv"><tbody>', *rows, "</tbody></table></div>"]
    title = [] if caption is None else [f"<caption>{escape(caption)}</caption>"]
    return ['<table class="kv">', *title, "<tbody>", *rows, "</tbody></table>"]


def _read_image(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise ResultsError(f"cannot read figure {str(path)!r}: {err.strerror or err}") from err


def _mime(data: bytes, path: Path) -> str:
    for magic, mime in _MIME:
        if data.startswith(magic):
            return mime
    raise ResultsError(f"figure {str(path)!r} is not a PNG or JPEG file (first bytes {data[:8]!r})")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


# --- the paper's numbers, beside ours in the study report ---------------------------------------
#: Paper Table 1 (peak-to-peak error in the constant-velocity region; m or rad). The x value with
#: the filter is missing from the extracted text; the paper states a reduction of about 37 %.
PAPER_TABLE1 = {
    "x": {"unit": "m", "before": 4.65e-6, "after": None},
    "y": {"unit": "m", "before": 8.74e-7, "after": 8.85e-7},
    "theta_z": {"unit": "rad", "before": 8.48e-7, "after": 8.48e-7},
    "z": {"unit": "m", "before": 6.85e-6, "after": 6.86e-6},
    "theta_x": {"unit": "rad", "before": 1.16e-6, "after": 1.15e-6},
    "theta_y": {"unit": "rad", "before": 1.06e-5, "after": 1.06e-5},
}

#: What the paper reports for each figure (section 4), to put beside our version of it.
PAPER_FIGURES = {
    5: "Paper Fig. 5: Nyquist diagram of L_x with the initial peak filter (rho = 1e-6, eta = 0), margin circle "
       "for 4 dB / 20 deg and Gershgorin bands for f_c/2 <= f < 2 f_c; the conditions hold without the filter.",
    6: "Paper Fig. 6: |S_x| and 1/|W_S| of the initial condition (alpha searched in [1e5, 1e7]).",
    7: "Paper Fig. 7: Nyquist diagram with the optimal filter (rho = 0.0065, eta = 0, alpha = 941113); "
       "the robust stability conditions are satisfied.",
    8: "Paper Fig. 8: |S_x| with the optimal filter: the controller gain at the disturbance peak (6.67 Hz) is "
       "high and |S_x| is low there.",
    9: "Paper Fig. 9: e_x(t) without and with the filter in the constant-velocity region: the peak-to-peak "
       "error is reduced (about 37 %, Table 1).",
    10: "Paper Fig. 10: power spectra of e_x without and with the filter: the error around 6.67 Hz, the peak "
        "of the spectrum, is reduced.",
}
