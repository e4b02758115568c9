"""Session folders: find, read and write them, and write a whole reconstructed campaign."""

from __future__ import annotations

from pathlib import Path

from ...errors import InputError
from ..checksum import sha256_bytes
from .records import (
    REGULATOR_FILE,
    SESSION_FILE,
    SESSION_FILES,
    TACHOMETER_FILE,
    Readings,
    SessionLog,
    SessionMeta,
    Steps,
)
from .regulator import format_regulator, parse_regulator
from .session import format_session_toml, parse_session_toml
from .tachometer import format_tachometer, parse_tachometer


def find_sessions(raw_dir) -> list[Path]:
    """Session folders of *raw_dir*: every sub-folder not starting with ``.``, sorted.

    Raises
    ------
    InputError
        If *raw_dir* is not a folder, holds no session, or a sub-folder lacks one
        of the three files.
    """
    raw_dir = Path(raw_dir)
    if not raw_dir.is_dir():
        raise InputError("not a folder of lab-log sessions", file=raw_dir)
    folders = sorted(p for p in raw_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
    for f in folders:
        for name in SESSION_FILES:
            if not (f / name).is_file():
                raise InputError(f"session folder lacks {name}", file=f / name)
    if not folders:
        raise InputError(
            "holds no session folder (each needs session.toml, regulator.csv, tachometer.csv)",
            file=raw_dir,
        )
    return folders


def _read(path: Path) -> tuple[bytes, str]:
    data = path.read_bytes()
    return data, sha256_bytes(data)


def read_session(folder, *, readings: bool = True, display=None) -> SessionLog:
    """Read and check one session folder.

    Parameters
    ----------
    folder : path
        The session folder.
    readings : bool
        Also read and hash ``tachometer.csv`` (the large file). Without it the
        file is not opened (``readings`` is None and its hash is missing).
    display : path, optional
        How to name the folder in messages (default: *folder* as given).
    """
    folder = Path(folder)
    shown = Path(display) if display is not None else folder
    sha = {}
    data, sha[SESSION_FILE] = _read(folder / SESSION_FILE)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError("not UTF-8 text", file=shown / SESSION_FILE, line=line) from None
    meta = parse_session_toml(text, file=shown / SESSION_FILE)
    data, sha[REGULATOR_FILE] = _read(folder / REGULATOR_FILE)
    steps = parse_regulator(data, file=shown / REGULATOR_FILE)
    rd = None
    if readings:
        data, sha[TACHOMETER_FILE] = _read(folder / TACHOMETER_FILE)
        rd = parse_tachometer(data, file=shown / TACHOMETER_FILE, rpm_max=meta.rpm_max)
    return SessionLog(folder=folder, meta=meta, steps=steps, readings=rd, sha256=sha)


def write_session(folder, meta: SessionMeta, steps: Steps, readings: Readings) -> Path:
    """Write one session folder (used by ``sandcal synth``; never on raw data)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SESSION_FILE).write_text(format_session_toml(meta))
    (folder / REGULATOR_FILE).write_text(format_regulator(steps))
    (folder / TACHOMETER_FILE).write_text(format_tachometer(readings))
    return folder


SYNTH_MARKER = "RECONSTRUCTED"


def write_campaign(dest, sessions, readme: str, *, force: bool = False) -> Path:
    """Write reconstructed session folders and a README.md as folder *dest*.

    The folder is built next to *dest* and swapped in at the end, so a failure
    leaves a previous *dest* as it was. An existing *dest* is replaced only
    when it is empty or was itself written by this function (its README.md
    says ``RECONSTRUCTED``), or with ``force=True``: lab data are never
    overwritten by accident.

    Parameters
    ----------
    sessions : iterable
        Objects with ``name``, ``meta``, ``steps`` and ``readings``.
    """
    import shutil
    import tempfile

    dest = Path(dest)
    if dest.exists() and not force:
        entries = [p for p in dest.iterdir() if not p.name.startswith(".")]
        readme_path = dest / "README.md"
        ours = readme_path.is_file() and SYNTH_MARKER in readme_path.read_text(errors="replace")
        if entries and not ours:
            raise InputError(
                "folder holds files not written by sandcal synth; refusing to replace it "
                "(use --force, or choose another folder)",
                file=dest,
            )
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        from ...progress import progress

        for s in progress(list(sessions), desc="writing sessions", unit="session"):
            write_session(tmp / s.name, s.meta, s.steps, s.readings)
        (tmp / "README.md").write_text(readme)
        old = None
        if dest.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old.", dir=dest.parent))
            old.rmdir()
            dest.rename(old)
        tmp.rename(dest)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest
