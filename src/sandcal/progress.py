"""Progress bars for long work (tqdm, with ETA), silenced when not on a terminal
or when ``SANDCAL_NO_PROGRESS=1``."""

from __future__ import annotations

import os
import sys


def progress(iterable=None, *, total=None, desc=None, unit="it", disable=None, **kw):
    """Return a tqdm progress bar (with ETA) over *iterable*."""
    from tqdm.auto import tqdm

    if disable is None:
        disable = os.environ.get("SANDCAL_NO_PROGRESS") == "1" or not sys.stderr.isatty()
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=disable, leave=False, **kw)
