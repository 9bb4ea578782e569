"""Print one of the README's two quick-start commands, so that ``.ci/run`` runs it verbatim.

The quick start is the first fenced ``bash`` block under the ``## Quick start`` heading of
``README.md``: exactly two lines, the demo (``coalform demo``) and the test suite
(``python -m pytest``). ``tests/test_ci.py`` holds the README to that shape.

Usage: ``python .ci/readme.py demo|test``
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

_BLOCK = re.compile(r"^## Quick start\n.*?^```bash\n(?P<body>.*?)^```", re.DOTALL | re.MULTILINE)


def quick_start(readme: Path) -> dict[str, str]:
    """The quick start's commands by role: ``{"demo": ..., "test": ...}``."""
    text = readme.read_text(encoding="utf-8")
    m = _BLOCK.search(text)
    if m is None:
        raise SystemExit(f"{readme}: no ```bash block under '## Quick start'")
    lines = [line for line in m.group("body").splitlines() if line.strip()]
    if len(lines) != 2:
        raise SystemExit(f"{readme}: the quick start has {len(lines)} commands, not 2")
    roles = {
        "demo": [c for c in lines if "coalform demo" in c],
        "test": [c for c in lines if "python -m pytest" in c],
    }
    for role, found in roles.items():
        if len(found) != 1:
            raise SystemExit(f"{readme}: the quick start needs exactly one {role} command")
    return {role: found[0] for role, found in roles.items()}


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in ("demo", "test"):
        raise SystemExit("usage: python .ci/readme.py demo|test")
    print(quick_start(Path(__file__).resolve().parents[1] / "README.md")[sys.argv[1]])
