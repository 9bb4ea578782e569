"""Print a pip constraints file that pins every declared lower bound of pyproject.toml.

Each ``name>=X`` of ``[project].dependencies`` and of the extras named on the command line
(default: ``test``) becomes ``name==X``, so ``pip install -c floors.txt ".[test]"`` installs the
oldest releases the project claims to support. Extras of a dependency (``dask[distributed]``)
are kept on the pin; requirements without a ``>=`` bound are left out (pip resolves them).

Usage: ``python .ci/floors.py [EXTRA ...] > floors.txt``
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

_REQ = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)(\[[^\]]*\])?\s*(.*)$")


def floors(pyproject: Path, extras: list[str]) -> list[str]:
    """The ``name==bound`` pins of the declared ``>=`` bounds, in declaration order."""
    project = tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]
    reqs = list(project.get("dependencies", []))
    optional = project.get("optional-dependencies", {})
    for extra in extras:
        if extra not in optional:
            raise SystemExit(f"{pyproject}: [project.optional-dependencies] has no {extra!r}")
        reqs += [r for r in optional[extra] if not r.startswith(project["name"])]
    pins: dict[str, str] = {}
    for req in reqs:
        m = _REQ.match(req.split(";")[0])
        if m is None:
            raise SystemExit(f"{pyproject}: cannot parse requirement {req!r}")
        name, spec = m.group(1).lower(), m.group(3)
        bound = re.search(r">=\s*([^,\s]+)", spec)
        if bound:
            pins[name] = f"{name}=={bound.group(1)}"
    return list(pins.values())


if __name__ == "__main__":
    root = Path(__file__).resolve().parents[1]
    print("\n".join(floors(root / "pyproject.toml", sys.argv[1:] or ["test"])))
