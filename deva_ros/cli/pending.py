"""Placeholders for the executables that are not built yet.

Each one already answers ``--help`` with what it will do, so the package layout, the entry
points and ``ros2 run`` can be tested now; run for real it says which issue tracks it and
exits with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

#: Exit status of a placeholder run without ``--help``.
NOT_BUILT_STATUS = 2

PendingMain = Callable[[Sequence[str] | None], NoReturn]


def _pending(name: str, description: str, issue: int) -> PendingMain:
    """Build the ``main`` of a not-yet-built executable.

    Args:
        name: executable name, as in ``ros2 run deva_ros <name>``.
        description: one line saying what the executable will do (shown by ``--help``).
        issue: number of the issue that tracks building it.

    Returns:
        A function taking ``argv`` (``None`` means ``sys.argv[1:]``) that never returns: it
        exits 0 after printing help for ``-h``/``--help``, otherwise prints one line to stderr
        and exits with :data:`NOT_BUILT_STATUS`.
    """

    def main(argv: Sequence[str] | None = None) -> NoReturn:
        parser = argparse.ArgumentParser(prog=name, description=description)
        parser.parse_known_args(argv)  # exits 0 on --help; other arguments are ignored
        print(f"deva_ros {name}: not built yet (tracked in issue #{issue})", file=sys.stderr)
        raise SystemExit(NOT_BUILT_STATUS)

    main.__name__ = main.__qualname__ = name
    main.__doc__ = f"{description} (not built yet, issue #{issue})."
    return main


analyze = _pending(
    "analyze",
    "Computes tracking and stiffness metrics and plots from a recorded bag",
    5,
)
replay = _pending(
    "replay",
    "Publishes the messages of a recorded bag again with their original timing",
    5,
)
rerun = _pending(
    "rerun",
    "Runs a recorded bag's reference through the simulator again and compares the results",
    5,
)
