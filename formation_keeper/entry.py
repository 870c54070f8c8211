"""
The one entry wrapper every ``main`` runs through: BLAS limit, exit codes and Ctrl-C.

Every executable of the package (the ``formation-keeper`` command and its sub-commands run
alone, the nodes, the launcher) calls :func:`run_entry`, so they all

- run numpy and scipy on one BLAS thread (:mod:`formation_keeper.blas`: faster for small
  matrices, and what makes ``replay`` reproduce a run to the bit);
- turn a user's mistake (:class:`~formation_keeper.core.errors.FormationKeeperError`) into one
  line on stderr and :data:`EXIT_USER_ERROR`, never a traceback;
- turn Ctrl-C into one line and :data:`EXIT_INTERRUPTED`.

It imports nothing of the package but :mod:`formation_keeper.blas` and the error types, so any
module may use it.
"""

from __future__ import annotations

import sys
from typing import Any, Callable, Sequence

from formation_keeper.blas import limit_blas_threads
from formation_keeper.core.errors import FormationKeeperError

EXIT_OK = 0
# Something failed at run time (a node died, a benchmark could not run).
EXIT_FAILURE = 1
# Bad parameters, bad files, bad options: the message says what to change.
EXIT_USER_ERROR = 2
# Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130


def run_entry(name: str, body: Callable[[], int | None]) -> int:
    """
    Run ``body`` as the main of the executable ``name``; return the process exit code.

    ``body`` returns its exit code (``None`` counts as 0). A
    :class:`~formation_keeper.core.errors.FormationKeeperError` becomes
    ``'<name>: error: <message>'`` on stderr and :data:`EXIT_USER_ERROR`; ``KeyboardInterrupt``
    becomes ``'<name>: interrupted'`` and :data:`EXIT_INTERRUPTED`.
    """
    limit_blas_threads()
    try:
        return int(body() or EXIT_OK)
    except FormationKeeperError as exc:
        print(f'{name}: error: {exc}', file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f'{name}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED


def run_subcommand(command: str, register: Callable[[Any], None],
                   argv: Sequence[str] | None = None) -> int:
    """
    Run one ``formation-keeper`` sub-command alone (``python -m formation_keeper.bench``).

    ``register(subparsers)`` is the module's own parser registration, the same one the
    ``formation-keeper`` command calls, so both spell the options alike; ``argv`` defaults to
    ``sys.argv[1:]``.
    """
    import argparse

    parser = argparse.ArgumentParser(prog='formation-keeper')
    sub = parser.add_subparsers(dest='command', required=True)
    register(sub)
    args = parser.parse_args([command, *(sys.argv[1:] if argv is None else argv)])
    return run_entry(f'formation-keeper {command}', lambda: args.func(args))
