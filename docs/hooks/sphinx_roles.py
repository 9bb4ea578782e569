"""Griffe extension: turn the Sphinx roles of coalform's docstrings into mkdocstrings links.

coalform's docstrings are numpydoc with Sphinx roles (``:func:`solve```, ``:class:`~x.Y```),
because the report renders some module docstrings with docutils. mkdocstrings renders Markdown,
so each role becomes a cross-reference ``[`solve`][coalform.pipeline.solve]`` when its target
resolves to a public object of the package (autorefs then links it, and ``mkdocs build
--strict`` fails if the page that should hold it does not), and plain code otherwise
(private names, third-party objects). A reStructuredText literal block (a paragraph ending in
``::`` followed by an indented block) becomes a fenced code block.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(mod|func|class|meth|attr|data|exc|obj|const):`(~?)([^`]+?)`")
_TITLED = re.compile(r"(.+?)\s*<([^>]+)>$")


def _public(path: str) -> bool:
    return not any(part.startswith("_") for part in path.split("."))


class SphinxRoles(griffe.Extension):
    """Rewrite ``:role:`target``` in every docstring of the loaded package."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        collection = loader.modules_collection
        for obj in _walk(pkg):
            if obj.docstring is None or ":" not in obj.docstring.value:
                continue
            obj.docstring.value = _literal_blocks(obj.docstring.value)
            obj.docstring.value = _ROLE.sub(
                lambda m, obj=obj: _link(obj, collection, m.group(2), m.group(3).strip()),
                obj.docstring.value,
            )


def _literal_blocks(text: str) -> str:
    """``para::`` + blank line + indented block -> ``para:`` + a fenced block (dedented)."""
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.rstrip().endswith("::") and i + 2 < len(lines) and not lines[i + 1].strip():
            indent = len(line) - len(line.lstrip())
            j = i + 2
            block: list[str] = []
            while j < len(lines) and (
                not lines[j].strip() or len(lines[j]) - len(lines[j].lstrip()) > indent
            ):
                block.append(lines[j])
                j += 1
            while block and not block[-1].strip():
                block.pop()
                j -= 1
            if block:
                strip = min(len(b) - len(b.lstrip()) for b in block if b.strip())
                head = line.rstrip()[:-2].rstrip()
                pad = " " * indent
                out.append(head + ":" if head.strip() else "")
                out += ["", pad + "```", *(pad + b[strip:] for b in block), pad + "```"]
                i = j
                continue
        out.append(line)
        i += 1
    return "\n".join(out)


def _walk(obj: griffe.Object) -> Any:
    yield obj
    for member in obj.members.values():
        if member.is_alias:
            continue
        yield from _walk(member)  # type: ignore[arg-type]


def _link(obj: griffe.Object, collection: Any, tilde: str, target: str) -> str:
    titled = _TITLED.match(target)
    if titled:
        shown, name, suffix = titled.group(1), titled.group(2).strip(), ""
    else:
        name = target.rstrip("()")
        shown = name.rsplit(".", 1)[-1] if tilde else name
        suffix = "()" if target.endswith("()") else ""
    path = _resolve(obj, collection, name)
    if path is None or not _public(path):
        return f"`{shown}{suffix}`"
    return f"[`{shown}{suffix}`][{path}]"


def _resolve(obj: griffe.Object, collection: Any, name: str) -> str | None:
    if name.startswith("coalform"):
        try:
            found = collection.get_member(name)
        except (KeyError, ValueError, AttributeError):
            return None
        return _final(found)
    scope: griffe.Object | None = obj
    while scope is not None:
        try:
            return _final(collection.get_member(scope.resolve(name.split(".")[0]))) + (
                "." + name.split(".", 1)[1] if "." in name else ""
            )
        except (griffe.NameResolutionError, KeyError, ValueError, AttributeError):
            scope = scope.parent
    return None


def _final(found: Any) -> str:
    """The canonical path of an object (through re-exports), where its docs are rendered."""
    try:
        return str(found.final_target.path) if found.is_alias else str(found.path)
    except griffe.AliasResolutionError:
        return str(found.path)
