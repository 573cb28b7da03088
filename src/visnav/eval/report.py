"""A small, self-contained HTML report: sections of text, metric tables, tables and images.

A :class:`Report` is a list of :class:`Section` objects, rendered in order. Each capability can
build its own section(s) and hand them over (:meth:`Report.add`, :meth:`Report.extend`), or add
to the report directly (:meth:`Report.add_section` then ``add_metrics`` ...). The state is plain
data (:meth:`Report.to_dict` / :meth:`Report.from_dict`), so a report can be saved as JSON, more
sections appended by a later run, and rendered again. All text is HTML-escaped; images are linked
by paths relative to the report's folder; the CSS is inline.

The page opens with a **summary**: for each section its headline figures beside their baseline and
band or target, with values outside their band (or worse than their baseline) flagged. Headlines
are added with :meth:`Section.add_headline`, and are also taken from the section's metric tables
for the keys in :data:`HEADLINE_KEYS`. Then come the sections, each with its text and plots first
and its tables after; a table longer than :data:`FOLD_ROWS` rows is folded (``<details>``).
"""

from __future__ import annotations

import html
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from visnav.io import atomic_write_text

__all__ = ["FOLD_ROWS", "HEADLINE_KEYS", "Report", "Section", "format_value"]

#: Tables with more rows than this are folded in the HTML.
FOLD_ROWS = 12

#: metric key -> (label, key of its baseline, key of its band ``[lo, hi]``, lower is better)
HEADLINE_KEYS: dict[str, tuple[str, str | None, str | None, bool]] = {
    "ate_rmse_m": ("ATE RMSE [m]", "ate_rmse_odometry_m", None, True),
    "final_heading_error_deg": ("final heading error [deg]", "final_heading_error_odometry_deg", None, True),
    "landmark_rmse_m": ("landmark RMSE [m]", None, None, True),
    "nees_mean": ("NEES, time average", None, "nees_band", True),
    "nis_mean": ("NIS, time average", None, "nis_band", True),
    "success_rate": ("success rate", "success_rate_all_extractors", None, False),
    "precision": ("precision", None, None, False),
    "recall": ("recall", None, None, False),
    "f1": ("F1", None, None, False),
    "aa10": ("AA@10 [%]", None, None, False),
    "bad1_pct": ("bad-1 [%]", None, None, True),
    "realtime_factor": ("real-time factor", None, None, False),
}

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 60em; padding: 0 1em; color: #222; line-height: 1.45; }
h1 { border-bottom: 2px solid #444; padding-bottom: .2em; }
h2 { border-bottom: 1px solid #bbb; padding-bottom: .15em; margin-top: 1.8em; }
p.text { white-space: pre-wrap; }
table { border-collapse: collapse; margin: .8em 0; }
th, td { border: 1px solid #ccc; padding: .25em .7em; text-align: left; }
th { background: #f0f0f0; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 1em 0; }
table.summary td.flag { color: #b00020; font-weight: bold; }
details { margin: .6em 0; }
summary { cursor: pointer; color: #333; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { color: #555; font-size: .92em; }
"""


def format_value(value: Any) -> str:
    """Text for a table cell: floats with 6 significant digits, arrays as lists, others as ``str``."""
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return f"{float(value):.6g}"
    if isinstance(value, np.ndarray):
        return format_value(value.tolist())
    if isinstance(value, list | tuple):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


@dataclass
class Section:
    """A titled part of a report: an ordered list of blocks (text, metrics, table, image)."""

    title: str
    blocks: list[dict[str, Any]] = field(default_factory=list)

    def add_text(self, text: str) -> Section:
        self.blocks.append({"kind": "text", "text": str(text)})
        return self

    def add_metrics(self, metrics: Mapping[str, Any], caption: str | None = None) -> Section:
        """A two-column table ``name | value`` (nested mappings are flattened as ``a.b``)."""
        rows = [[k, format_value(v)] for k, v in _flatten(metrics)]
        self.blocks.append({"kind": "table", "headers": ["metric", "value"], "rows": rows,
                            "caption": caption})
        return self

    def add_table(self, headers: Sequence[str], rows: Iterable[Sequence[Any]],
                  caption: str | None = None) -> Section:
        h = [str(x) for x in headers]
        r = [[format_value(c) for c in row] for row in rows]
        bad = [k for k, row in enumerate(r) if len(row) != len(h)]
        if bad:
            raise ValueError(f"table row {bad[0]} has {len(r[bad[0]])} cells, headers have {len(h)}")
        self.blocks.append({"kind": "table", "headers": h, "rows": r, "caption": caption})
        return self

    def add_headline(
        self,
        label: str,
        value: float,
        *,
        baseline: float | None = None,
        band: Sequence[float] | None = None,
        target: str | None = None,
        lower_is_better: bool = True,
    ) -> Section:
        """A headline figure for the report's summary (not shown in the section itself).

        ``baseline`` is what the method is compared with (e.g. dead reckoning); ``band`` an interval
        the value should lie in (e.g. a chi-square band); ``target`` a text such as ``"<= 0.5"``.
        """
        self.blocks.append({
            "kind": "headline", "label": str(label), "value": float(value),
            "baseline": None if baseline is None else float(baseline),
            "band": None if band is None else [float(band[0]), float(band[1])],
            "target": target, "lower_is_better": bool(lower_is_better),
        })
        return self

    def headlines(self) -> list[dict[str, Any]]:
        """The explicit headlines, then those found in the metric tables (:data:`HEADLINE_KEYS`)."""
        found = [b for b in self.blocks if b["kind"] == "headline"]
        labels = {b["label"] for b in found}
        for block in self.blocks:
            if block["kind"] != "table" or block["headers"] != ["metric", "value"]:
                continue
            values = {row[0]: row[1] for row in block["rows"]}
            for key, text in values.items():
                leaf = key.rsplit(".", 1)[-1]
                if leaf not in HEADLINE_KEYS:
                    continue
                label, base_key, band_key, lower = HEADLINE_KEYS[leaf]
                prefix = key[: len(key) - len(leaf)]
                value = _as_float(text)
                if value is None or label in labels:
                    continue
                labels.add(label)
                found.append({
                    "kind": "headline", "label": label, "value": value,
                    "baseline": _as_float(values.get(prefix + base_key)) if base_key else None,
                    "band": _as_band(values.get(prefix + band_key)) if band_key else None,
                    "target": None, "lower_is_better": lower,
                })
        return found

    def add_image(self, path: str | Path, caption: str | None = None) -> Section:
        """Link an image by its path relative to the report's folder (absolute paths are refused)."""
        p = PurePath(path)
        if p.is_absolute():
            raise ValueError(f"image path {str(path)!r} must be relative to the report folder")
        self.blocks.append({"kind": "image", "src": p.as_posix(), "caption": caption})
        return self

    def to_html(self) -> str:
        """Text and plots first, then tables (long ones folded); headlines go to the summary."""
        parts = [f"<section>\n<h2>{html.escape(self.title)}</h2>"] if self.title else ["<section>"]
        order = {"text": 0, "image": 1, "table": 2}
        shown = [b for b in self.blocks if b["kind"] != "headline"]
        for block in sorted(shown, key=lambda b: order[b["kind"]]):
            parts.append(_render_block(block))
        parts.append("</section>")
        return "\n".join(parts)


def _as_float(text: Any) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) else None


def _as_band(text: Any) -> list[float] | None:
    if not isinstance(text, str) or not text.startswith("["):
        return None
    parts = [_as_float(p) for p in text.strip("[]").split(",")]
    return [parts[0], parts[1]] if len(parts) == 2 and None not in parts else None  # type: ignore[list-item]


def headline_flag(headline: Mapping[str, Any]) -> str:
    """Why a headline needs a look ("" when it does not): outside its band, or worse than its baseline."""
    value, band, baseline = headline["value"], headline.get("band"), headline.get("baseline")
    if band is not None and not band[0] <= value <= band[1]:
        side = "below" if value < band[0] else "above"
        return f"{side} its band [{format_value(band[0])}, {format_value(band[1])}]"
    if baseline is not None:
        worse = value > baseline if headline.get("lower_is_better", True) else value < baseline
        if worse:
            return "worse than its baseline"
    return ""


def _flatten(metrics: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in metrics.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.extend(_flatten(v, name + "."))
        else:
            out.append((name, v))
    return out


def _render_block(block: dict[str, Any]) -> str:
    esc = html.escape
    kind = block["kind"]
    if kind == "text":
        return f'<p class="text">{esc(block["text"])}</p>'
    if kind == "image":
        src = esc(block["src"], quote=True)
        cap = block.get("caption")
        alt = esc(cap if cap else block["src"], quote=True)
        fig = f'<figure><img src="{src}" alt="{alt}">'
        if cap:
            fig += f"<figcaption>{esc(cap)}</figcaption>"
        return fig + "</figure>"
    if kind == "table":
        lines = ["<table>"]
        folded = len(block["rows"]) > FOLD_ROWS
        if block.get("caption"):
            lines.append(f"<caption>{esc(block['caption'])}</caption>")
        lines.append("<tr>" + "".join(f"<th>{esc(h)}</th>" for h in block["headers"]) + "</tr>")
        for row in block["rows"]:
            cells = "".join(
                f'<td class="num">{esc(c)}</td>' if _looks_numeric(c) else f"<td>{esc(c)}</td>" for c in row
            )
            lines.append(f"<tr>{cells}</tr>")
        lines.append("</table>")
        table = "\n".join(lines)
        if folded:
            default = "all metrics" if block["headers"] == ["metric", "value"] else "table"
            what = esc(block.get("caption") or default)
            table = f"<details><summary>{what} ({len(block['rows'])} rows)</summary>\n{table}\n</details>"
        return table
    raise ValueError(f"unknown report block kind {kind!r}")


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


class Report:
    """An HTML report built from sections, rendered in the order they were added.

    Methods ``add_metrics``, ``add_table``, ``add_image`` and ``add_text`` add to the last section
    (an untitled one is created if there is none) and return the report, so calls chain.

    Examples
    --------
    >>> r = Report("Run 3")
    >>> _ = r.add_section("Localisation", "EKF on the rough map").add_metrics({"ate_rmse_m": 0.12})
    >>> "<h2>Localisation</h2>" in r.to_html()
    True
    """

    def __init__(self, title: str) -> None:
        self.title = title
        self.sections: list[Section] = []

    # -- building
    def add_section(self, title: str, text: str | None = None) -> Report:
        """Start a new section (appended after the existing ones), optionally with a paragraph."""
        section = Section(title)
        if text is not None:
            section.add_text(text)
        self.sections.append(section)
        return self

    def add(self, section: Section) -> Report:
        """Append a section built elsewhere (e.g. by one capability's evaluation)."""
        self.sections.append(section)
        return self

    def extend(self, sections: Report | Iterable[Section]) -> Report:
        """Append several sections, or all the sections of another report, in order."""
        self.sections.extend(list(sections.sections if isinstance(sections, Report) else sections))
        return self

    @property
    def current(self) -> Section:
        """The last section; an untitled one is created if the report has none."""
        if not self.sections:
            self.sections.append(Section(""))
        return self.sections[-1]

    def add_text(self, text: str) -> Report:
        self.current.add_text(text)
        return self

    def add_metrics(self, metrics: Mapping[str, Any], caption: str | None = None) -> Report:
        self.current.add_metrics(metrics, caption)
        return self

    def add_table(self, headers: Sequence[str], rows: Iterable[Sequence[Any]],
                  caption: str | None = None) -> Report:
        self.current.add_table(headers, rows, caption)
        return self

    def add_image(self, path: str | Path, caption: str | None = None) -> Report:
        self.current.add_image(path, caption)
        return self

    def add_headline(self, label: str, value: float, **kwargs: Any) -> Report:
        """:meth:`Section.add_headline` on the last section."""
        self.current.add_headline(label, value, **kwargs)
        return self

    # -- state
    def to_dict(self) -> dict[str, Any]:
        """Plain-data state (JSON-ready) to save beside the HTML and continue later."""
        sections = [{"title": s.title, "blocks": [dict(b) for b in s.blocks]} for s in self.sections]
        return {"title": self.title, "sections": sections}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Report:
        report = cls(str(data["title"]))
        for s in data.get("sections", []):
            report.add(Section(str(s["title"]), [dict(b) for b in s.get("blocks", [])]))
        return report

    # -- output
    def summary_rows(self) -> list[list[str]]:
        """``[section, figure, value, baseline, band or target, flag]`` for every headline."""
        rows = []
        for section in self.sections:
            for h in section.headlines():
                bound = (
                    f"[{format_value(h['band'][0])}, {format_value(h['band'][1])}]" if h.get("band")
                    else h.get("target") or ""
                )
                baseline = "" if h.get("baseline") is None else format_value(h["baseline"])
                rows.append([section.title, h["label"], format_value(h["value"]), baseline, bound,
                             headline_flag(h)])
        return rows

    def _summary_html(self) -> str:
        rows = self.summary_rows()
        if not rows:
            return ""
        esc = html.escape
        lines = ['<section>\n<h2>Summary</h2>\n<table class="summary">',
                 "<tr><th>section</th><th>figure</th><th>value</th><th>baseline</th>"
                 "<th>band / target</th><th>check</th></tr>"]
        for row in rows:
            cells = "".join(
                f'<td class="num">{esc(c)}</td>' if _looks_numeric(c) else f"<td>{esc(c)}</td>"
                for c in row[:5]
            )
            flag = row[5]
            cells += f'<td class="flag">{esc(flag)}</td>' if flag else "<td>ok</td>"
            lines.append(f"<tr>{cells}</tr>")
        lines.append("</table>\n</section>")
        return "\n".join(lines)

    def to_html(self) -> str:
        body = self._summary_html() + "\n" + "\n".join(s.to_html() for s in self.sections)
        title = html.escape(self.title)
        return (
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{title}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
            f"<h1>{title}</h1>\n{body}\n</body>\n</html>\n"
        )

    def write(self, path: str | Path) -> Path:
        """Write the HTML to ``path`` atomically; image paths are relative to its folder."""
        return atomic_write_text(path, self.to_html())
