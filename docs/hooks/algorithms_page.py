"""MkDocs hook: fill the registered-algorithms page from the registry at build time.

The marker ``<!-- registered-algorithms -->`` in a page is replaced by one section per
registered algorithm with its summary, source, applicability and parameters (type, bounds and
meaning, from each parameter field's declaration): the same data as ``coalform algorithms
--json`` (``get(name).describe()`` for every ``available()`` name), so the page cannot drift
from the code.
"""

from __future__ import annotations

import json
from typing import Any

MARKER = "<!-- registered-algorithms -->"


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _default(value: Any) -> str:
    return "`" + json.dumps(value) + "`"


def render() -> str:
    """The Markdown that replaces the marker."""
    from coalform.algorithms import available, get

    lines: list[str] = []
    names = available()
    lines.append("| algorithm | source | applies to |")
    lines.append("| --- | --- | --- |")
    for name in names:
        d = get(name).describe()
        lines.append(f"| [`{name}`](#{name}) | {_cell(d['source'])} | {_cell(d['applies_to'])} |")
    for name in names:
        d = get(name).describe()
        lines += ["", f"## `{name}` {{ #{name} }}", "", _cell(d["summary"]), ""]
        lines += [f"*Source:* {_cell(d['source'])}.  ", f"*Applies to:* {_cell(d['applies_to'])}."]
        params = d["params"]
        lines.append("")
        if not params:
            lines.append("No parameters.")
            continue
        lines += ["| parameter | default | type | meaning |", "| --- | --- | --- | --- |"]
        for pname, p in params.items():
            # the bounds and the doc line are the field's own metadata (coalform.algorithms.params)
            kind = p["type"] + (f", {p['bounds']}" if p.get("bounds") else "")
            lines.append(
                f"| `{pname}` | {_default(p['default'])} | {_cell(kind)} | {_cell(p['doc'])} |"
            )
    return "\n".join(lines) + "\n"


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    if MARKER in markdown:
        return markdown.replace(MARKER, render())
    return markdown
