"""A CLI's ``main(argv)`` called in this process, read as a fresh process would be: its exit
status, stdout and stderr (the warnings Python would print there included). Saves the 1.5 to
3 s of imports a ``python -m deva_ros.cli.X`` pays; each CLI keeps one fresh-process test."""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

# what Python's default warning filters leave off stderr (outside __main__)
SILENT = (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning)


class Completed(NamedTuple):
    """What subprocess.run(..., capture_output=True, text=True) reports of a command."""

    returncode: int
    stdout: str
    stderr: str


def call(main: Callable[[Sequence[str]], int], *args: str | Path) -> Completed:
    """``main(ARGS)`` with stdout and stderr captured; an argparse exit (SystemExit) is its
    status; a warning is on stderr as the default filters of a fresh process would show it."""
    out, err = io.StringIO(), io.StringIO()
    with (
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        warnings.catch_warnings(record=True) as caught,
    ):
        warnings.simplefilter("default")
        for category in SILENT:
            warnings.filterwarnings("ignore", category=category)
        try:
            status = main([str(arg) for arg in args])
        except SystemExit as done:
            status = done.code if isinstance(done.code, int) else int(done.code is not None)
    shown = "".join(
        warnings.formatwarning(w.message, w.category, w.filename, w.lineno, w.line) for w in caught
    )
    return Completed(status, out.getvalue(), err.getvalue() + shown)
