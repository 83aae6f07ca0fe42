"""The frame every CLI shares: the ``--set KEY=VALUE`` option, the exit codes, and ``main``,
which parses the command line into the CLI's typed arguments, runs it and turns an error into
one line on stderr and its exit code. Light on purpose (no numpy, rclpy, ...): ``--help`` of
every executable imports it."""

from __future__ import annotations

import argparse
import enum
import gc
import sys
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from deva_ros.errors import ConfigError, DevaError

A = TypeVar("A")

# (error types, exit code) in order, the first that matches wins
Errors = Sequence[tuple[type[BaseException] | tuple[type[BaseException], ...], int]]


class Exit(enum.IntEnum):
    """Exit codes of the deva_ros executables."""

    OK = 0  # done
    FAILED = 1  # the work failed (a damaged bag, a fit or a cluster that failed, ...)
    USAGE = 2  # a user mistake: bad option or value, no such file, invalid parameter
    INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)


USAGE_ERRORS: Errors = (((DevaError, OSError), Exit.USAGE),)


class UsageError(ConfigError):
    """A bad combination of options: reported as argparse does (usage, then the line), exit 2."""


def add_set(parser: argparse.ArgumentParser, help: str) -> None:
    """The repeatable ``--set KEY=VALUE`` option (into ``overrides``, a list of the texts)."""
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=help
    )


def overrides(texts: Sequence[str]) -> dict[str, Any]:
    """``--set`` texts as {dotted key: value} (values in YAML syntax); ConfigError if bad."""
    from deva_ros.params import parse_override

    return dict(map(parse_override, texts))


def one_line(err: BaseException) -> str:
    """The error's message on one line (its type's name if it has none)."""
    return " ".join(str(err).split()) or type(err).__name__


def main(
    parser: argparse.ArgumentParser,
    arguments: Callable[..., A],
    run: Callable[[A], int],
    argv: Sequence[str] | None = None,
    *,
    errors: Callable[[], Errors] = lambda: USAGE_ERRORS,
    interrupted: str | None = None,
) -> int:
    """Parse ``argv`` into ``arguments(**options)`` (the CLI's typed arguments; a UsageError
    there or in ``run`` is reported as argparse does), call ``run`` and return its exit code.
    An error matching ``errors()`` (called only then, so it may import lazily) is printed as
    ``prog: error: message`` on one line and returns its code; any other propagates. On
    Ctrl-C: with ``interrupted``, that line on stderr (none if empty) and Exit.INTERRUPTED;
    without, KeyboardInterrupt propagates (Python's own report and status). Called with
    ``argv`` None (a console script: the process ends next), the objects left are frozen out
    of the garbage collector, whose collections at exit would walk every object numba and
    matplotlib made: 0.3-0.4 s of a 2 s ``rerun`` (files are closed before, by ``run``)."""
    try:
        return _main(parser, arguments, run, argv, errors, interrupted)
    finally:
        if argv is None:
            gc.freeze()


def _main(
    parser: argparse.ArgumentParser, arguments: Callable[..., A], run: Callable[[A], int],
    argv: Sequence[str] | None, errors: Callable[[], Errors], interrupted: str | None,
) -> int:  # fmt: skip
    options = vars(parser.parse_args(argv))
    try:
        return run(arguments(**options))
    except UsageError as err:
        parser.error(one_line(err))
    except KeyboardInterrupt:
        if interrupted is None:
            raise
        if interrupted:
            print(interrupted, file=sys.stderr)
        return Exit.INTERRUPTED
    except Exception as err:
        for types, status in errors():
            if isinstance(err, types):
                print(f"{parser.prog}: error: {one_line(err)}", file=sys.stderr)
                return status
        raise
