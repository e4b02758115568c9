"""Exceptions that the CLI turns into clear messages and exit codes.

* :class:`InputError` -> exit 2: bad usage or bad input. The message names the
  file, the line and the offending value: ``file:line: what is wrong (value)``.
* :class:`WorkError` -> exit 1: the input was fine but the work failed.
* :class:`Interrupted` -> exit 130, like Ctrl-C: the work was stopped from
  outside and resumes when the command is run again.
"""

from __future__ import annotations

import os


class SandcalError(Exception):
    """Base class of every error sandcal reports without a traceback."""

    exit_code = 1


class InputError(SandcalError):
    """Bad input or usage. Formats as ``file:line: message (value)``."""

    exit_code = 2

    def __init__(self, message: str, *, file=None, line: int | None = None, value=None):
        self.message = message
        self.file = os.fspath(file) if file is not None else None
        self.line = line
        self.value = value
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.file is not None:
            where = self.file
            if self.line is not None:
                where += f":{self.line}"
            where += ": "
        tail = f" ({self.value!r})" if self.value is not None else ""
        return f"{where}{self.message}{tail}"


class WorkError(SandcalError):
    """The work itself failed (a simulation crashed, a fit diverged...)."""

    exit_code = 1


class Interrupted(KeyboardInterrupt):
    """Work stopped from outside (a LAMMPS process killed, a timeout, a lost Dask
    worker). Handled like Ctrl-C: finished work is kept, exit 130, and running
    the same command again resumes. The message says what was stopped."""
