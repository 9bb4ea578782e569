"""Check that the environment holds exactly the pinned floors (``name==X`` lines of a file).

Usage: ``python .ci/floors_check.py floors.txt``; prints each pin with the installed version
and exits 1 if any differs (a pin pip ignored would make the floors run test something else).
"""

from __future__ import annotations

import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from packaging.version import Version


def main(path: Path) -> int:
    bad = 0
    for line in path.read_text(encoding="utf-8").split():
        name, pinned = line.split("==")
        try:
            got = version(name)
        except PackageNotFoundError:
            got = "not installed"
        ok = got != "not installed" and Version(got) == Version(pinned)
        bad += not ok
        print(f"    {name:<16} {pinned:<10} {'ok' if ok else 'INSTALLED ' + got}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1])))
