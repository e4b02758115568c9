"""The DEM settings of a user's TOML file (``--model-config``)."""

from __future__ import annotations

import os
from pathlib import Path

PathLike = str | os.PathLike


def model_config(path: PathLike | None, preset: str, base: dict) -> dict:
    """The DEM settings of the TOML file *path* (keys of ``sandcal/dem/defaults.toml``)
    with *base* on top; ``None``: *base* alone. A bad file, key or value is an
    ``InputError`` naming the file."""
    import tomllib

    from ..dem import config as cf
    from ..errors import InputError

    if path is None:
        return base
    try:  # the checks, with the file named in the message
        cf.resolve(preset, path)
    except InputError as exc:
        if exc.file is not None:
            raise
        raise InputError(exc.message, file=path, value=exc.value) from None
    user = tomllib.loads(Path(path).read_text())
    return user | {sec: {**user.get(sec, {}), **values} for sec, values in base.items()}
