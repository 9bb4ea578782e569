"""The page's building blocks: tables of pre-formatted cells, figures as ``data:`` URIs,
docstrings as HTML, and the small formatting helpers several sections share."""

from __future__ import annotations

import base64
import importlib
import inspect
import re
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from markupsafe import Markup

from coalform.analysis.plots import (
    FigureFiles,
)
from coalform.analysis.tables import (
    fmt_number,
)
from coalform.analysis.viability import Verdict


def _doc(module: str) -> str:
    return inspect.cleandoc(importlib.import_module(module).__doc__ or "")


_ROLE = re.compile(r":(?:py:)?[a-z]+:`~?([^`]+)`")


def rst_to_html(text: str) -> Markup:
    """reStructuredText (a docstring) as an HTML fragment, rendered by docutils.

    Sphinx roles (``:func:`x```), which plain docutils does not know, become literals; docutils
    escapes the text itself, and its messages are suppressed (a docstring is not a document).

    Examples
    --------
    >>> print(rst_to_html("Uses ``rng`` and :data:`HEADER_BYTES` <b>."))
    <p>Uses <span class="docutils literal">rng</span> and
    <span class="docutils literal">HEADER_BYTES</span> &lt;b&gt;.</p>
    """
    from docutils.core import publish_parts
    from docutils.writers.html5_polyglot import Writer

    source = _ROLE.sub(lambda m: f"``{m.group(1)}``", text)
    # a Writer instance works on every supported docutils; writer_name= is deprecated (0.22)
    parts = publish_parts(
        source,
        writer=Writer(),
        settings_overrides={
            "report_level": 5,
            "halt_level": 5,
            "raw_enabled": False,
            "file_insertion_enabled": False,
            "syntax_highlight": "none",
            "math_output": "HTML",
            "embed_stylesheet": False,
        },
    )
    return Markup(parts["body"])  # docutils escaped the text; raw HTML is disabled


def _unique(frame: pd.DataFrame, column: str) -> list[Any]:
    if column not in frame.columns:
        return []
    return sorted({v for v in frame[column].dropna().tolist() if v != ""}, key=str)


def _fmt_bytes(n: Any) -> str:
    v = float(n)
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if v >= size:
            return f"{v / size:g} {unit}"
    return f"{v:g} B"


@dataclass(frozen=True)
class Cell:
    """One table cell: its text, an optional sort key (``data-sort``) and CSS class."""

    text: str
    sort: str | None = None
    css: str = ""
    href: str = ""
    """An in-page link (``#anchor``) around the text."""


@dataclass(frozen=True)
class Column:
    name: str
    numeric: bool = False


@dataclass(frozen=True)
class Filter:
    """A select above a table: rows whose cell in column ``index`` has the chosen text."""

    label: str
    index: int
    values: tuple[str, ...]


@dataclass(frozen=True)
class Table:
    id: str
    caption: str
    columns: tuple[Column, ...]
    rows: tuple[tuple[Cell, ...], ...]
    filters: tuple[Filter, ...] = ()


_FILTERABLE = ("algorithm", "composition", "robots", "percent tasks", "metric", "variable")


def _sort_key(value: Any) -> str | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float | np.integer | np.floating):
        v = float(value)
        return None if np.isnan(v) else repr(v)
    return None


def _text(value: Any, fmt: Callable[[Any], str] | None) -> str:
    if fmt is not None:
        return fmt(value)
    if isinstance(value, float | np.floating):
        return fmt_number(value, 4)
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "–"
    return str(value)


def _table(
    frame: pd.DataFrame,
    *,
    id: str,
    caption: str = "",
    formatters: Mapping[str, Callable[[Any], str]] | None = None,
    classes: Callable[[str, Any], str] | None = None,
    numeric: Iterable[str] = (),
    wrap: Iterable[str] = (),
    sort_by: Mapping[str, str] | None = None,
    filters: Iterable[str] = _FILTERABLE,
) -> Table:
    """A :class:`Table` from a frame: numbers keep their value as sort key, text is formatted.

    ``sort_by`` maps a shown column to a hidden column of ``frame`` holding its sort key.
    """
    formatters = formatters or {}
    sort_by = sort_by or {}
    numeric, wrap = set(numeric), set(wrap)
    shown = [c for c in frame.columns if c not in set(sort_by.values())]
    rows = []
    for rec in frame.to_dict("records"):
        cells = []
        for c in shown:
            v = rec[c]
            css = [classes(c, v)] if classes else []
            if c in numeric:
                css.append("num")
            if c in wrap:
                css.append("wrap")
            key = _sort_key(rec[sort_by[c]]) if c in sort_by else _sort_key(v)
            cells.append(Cell(_text(v, formatters.get(c)), key, " ".join(x for x in css if x)))
        rows.append(tuple(cells))
    wanted = set(filters)
    flt = []
    for i, c in enumerate(shown):
        if c in wanted:
            values = sorted({r[i].text for r in rows}, key=_natural)
            if len(values) > 1:
                flt.append(Filter(c, i, tuple(values)))
    cols = tuple(Column(str(c), c in numeric) for c in shown)
    return Table(id, caption, cols, tuple(rows), tuple(flt))


def _natural(text: str) -> tuple[Any, ...]:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))


def _keys_display(cells: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "algorithm": cells["algorithm"].to_numpy(),
            "composition": [
                f"S={s}, k={k}"
                for s, k in zip(cells["service_types"], cells["services_per_robot"], strict=True)
            ],
            "robots": cells["robots"].to_numpy(),
            "percent tasks": [f"{p:g} %" for p in cells["percent_tasks"]],
            "_pct": cells["percent_tasks"].to_numpy(float),
        }
    )


def _cell_order(cells: pd.DataFrame) -> pd.DataFrame:
    return cells.sort_values(
        ["algorithm", "service_types", "services_per_robot", "robots", "percent_tasks"]
    ).reset_index(drop=True)


def _verdict_class(_: str, value: Any) -> str:
    return {
        Verdict.MET.value: "met",
        Verdict.CLOSE.value: "close",
        Verdict.NOT_MET.value: "not-met",
        Verdict.INVALID.value: "invalid",
    }.get(str(value), "")


@dataclass(frozen=True)
class _Figure:
    name: str
    title: str
    uri: str
    width: int
    height: int
    caption: str = ""
    note: str = ""


def _png_size(png: bytes) -> tuple[int, int]:
    width, height = struct.unpack(">II", png[16:24])
    return int(width), int(height)


def _figure(fig: FigureFiles, caption: str = "") -> _Figure:
    w, h = _png_size(fig.png)
    uri = "data:image/png;base64," + base64.b64encode(fig.png).decode("ascii")
    return _Figure(fig.name, fig.title, uri, w, h, caption, fig.note)


def _inline_code(text: str) -> Markup:
    """Plain text with ``code`` spans in single backquotes, as escaped HTML.

    Examples
    --------
    >>> str(_inline_code("`grape` <b>"))
    '<code>grape</code> &lt;b&gt;'
    """
    parts = str(Markup.escape(text)).split("`")
    out = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    return Markup(out)  # every part was escaped above
