"""Build hook: record the git commit a wheel was built from (for results provenance).

Everything else about the package is declared in pyproject.toml.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithCommit(build_py):
    """``build_py`` that writes ``coalform/_build_commit.txt`` when built from a git checkout."""

    def run(self) -> None:
        super().run()
        try:
            res = subprocess.run(
                ["git", "rev-parse", "HEAD"],
                cwd=Path(__file__).parent,
                capture_output=True,
                text=True,
                timeout=10,
            )
            commit = res.stdout.strip() if res.returncode == 0 else ""
        except (OSError, subprocess.SubprocessError):
            commit = ""
        if len(commit) == 40:
            target = Path(self.build_lib) / "coalform" / "_build_commit.txt"
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(commit + "\n", encoding="ascii")


setup(cmdclass={"build_py": BuildPyWithCommit})
