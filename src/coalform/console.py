"""The command line's two consoles, its one way to fail, and its exit statuses.

Human output goes to ``out`` (stdout), messages and errors to ``err`` (stderr); ``fail`` prints
an error with its text escaped (so ``[0, 1]`` in a JSON path is not taken for markup) and exits.
The consoles are created on first use, so a command that prints nothing never imports rich.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NoReturn

import typer

if TYPE_CHECKING:
    from rich.console import Console

__all__ = [
    "EXIT_CODES_HELP",
    "EXIT_ERROR",
    "EXIT_INTERRUPTED",
    "EXIT_LIMIT",
    "EXIT_NOT_APPLICABLE",
    "EXIT_OK",
    "EXIT_USAGE",
    "MAX_WORKERS",
    "err",
    "fail",
    "out",
    "plural",
    "workers_option",
]

EXIT_OK = 0
"""Solved: the allocation is valid according to the independent checker."""
EXIT_ERROR = 1
"""An infeasible allocation, or the algorithm failed."""
EXIT_USAGE = 2
"""Bad input or usage: a file, an option or a value (the message says which and why)."""
EXIT_LIMIT = 3
"""The time or memory limit was reached."""
EXIT_NOT_APPLICABLE = 4
"""The algorithm does not apply to the problem."""
EXIT_INTERRUPTED = 130
"""Interrupted (SIGINT, Ctrl-C): 128 + 2, as shells report it. SIGTERM ends a run with 143
(128 + 15); neither leaves a partial output file (outputs are renamed into place whole)."""

EXIT_CODES_HELP = (
    "Exit status: 0 solved (the allocation is valid), 1 infeasible allocation or algorithm "
    "error, 2 bad input or usage, 3 time or memory limit reached, 4 algorithm not applicable; "
    "130 interrupted (Ctrl-C, SIGINT), 143 terminated (SIGTERM)."
)


class _LazyConsole:
    """A rich ``Console`` made on first use (importing rich costs start-up time)."""

    def __init__(self, **options: Any) -> None:
        self._options = options
        self._console: Console | None = None

    def __getattr__(self, name: str) -> Any:
        if self._console is None:
            from rich.console import Console

            self._console = Console(**self._options)
        return getattr(self._console, name)


out: Console = _LazyConsole(highlight=False)  # type: ignore[assignment]
err: Console = _LazyConsole(stderr=True, highlight=False)  # type: ignore[assignment]


def fail(message: str, code: int = EXIT_USAGE) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code`` (2: bad input)."""
    from rich.markup import escape

    err.print(f"[bold red]error:[/] {escape(message)}", markup=True, soft_wrap=True)
    raise typer.Exit(code)


def plural(count: int, singular: str, plural_form: str | None = None) -> str:
    """``"1 service type"``, ``"3 service types"``: a count and its noun, in English.

    Examples
    --------
    >>> plural(1, "service type"), plural(2, "service type"), plural(0, "run")
    ('1 service type', '2 service types', '0 runs')
    >>> plural(1, "process", "processes"), plural(4, "process", "processes")
    ('1 process', '4 processes')
    """
    word = singular if count == 1 else (plural_form or singular + "s")
    return f"{count} {word}"


MAX_WORKERS = 1024
"""The most local worker processes ``--workers`` accepts."""


def workers_option(what: str) -> Any:
    """The ``--workers``/``-w N`` option, 1..MAX_WORKERS; ``what`` begins its help text.

    For ``Annotated[int | None, workers_option("Worker processes")] = None`` (None: the
    number of cores).
    """
    return typer.Option(
        "--workers",
        "-w",
        metavar="N",
        min=1,
        max=MAX_WORKERS,
        help=f"{what}, 1..{MAX_WORKERS} (default: the number of cores).",
    )
