"""The command line's two consoles and its one way to fail (shared by every sub-command).

Human output goes to ``out`` (stdout), messages and errors to ``err`` (stderr); ``fail`` prints
an error with its text escaped (so ``[0, 1]`` in a JSON path is not taken for markup) and exits.
"""

from __future__ import annotations

from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape

__all__ = ["err", "fail", "out"]

out = Console(highlight=False)
err = Console(stderr=True, highlight=False)


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code`` (2: bad input)."""
    err.print(f"[bold red]error:[/] {escape(message)}", markup=True, soft_wrap=True)
    raise typer.Exit(code)
